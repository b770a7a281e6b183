//! A conversion between what an image holds and a target, either way:
//! RGB or BGR to a space (forward), a space back to RGB or BGR, one space
//! to another (back to RGB, then forward), or RGB <-> BGR (a channel swap).
//! The front ends name `source` and `to` and call [`Route::run`]; the
//! choice of steps, the dtype dispatch and the fast paths are here.

use super::{
    Conversion, Encoding, Image, ImageView, ImageViewMut, Order, Preset, Range, Space, Standard,
    convert, convert_back, convert_into, copy_into,
};
use crate::error::{Error, Result};
use crate::samples::Samples;
use ndarray::{Array3, ArrayView3, Axis};

/// The options shared by both steps of a route.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RouteOptions {
    /// The conventions.
    pub preset: Preset,
    /// Y'CbCr luma weights (`None`: the preset's).
    pub standard: Option<Standard>,
    /// Y'CbCr range (`None`: the preset's).
    pub range: Option<Range>,
    /// XYZ / Lab: the RGB side's encoding (`None`: the preset's).
    pub encoding: Option<Encoding>,
}

/// The steps from `source` to `to`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Route {
    /// RGB and BGR: the channels as they are, or reversed.
    Order {
        /// Reverse the channels.
        swap: bool,
    },
    /// Back to RGB (or BGR) from a space, then forward to another, either optional.
    Steps {
        /// From the source space to RGB.
        back: Option<Conversion>,
        /// From RGB to the target space.
        forward: Option<Conversion>,
    },
}

fn order_of(s: &str) -> Option<Order> {
    match s.to_ascii_lowercase().as_str() {
        "rgb" => Some(Order::Rgb),
        "bgr" => Some(Order::Bgr),
        _ => None,
    }
}

impl Route {
    /// The route from `source` to `to` (each `rgb`, `bgr` or a space name);
    /// errors name the argument (`source` or `to`).
    ///
    /// # Errors
    /// [`Error::Parameter`] for an unknown space, or a `source` space with
    /// no inverse.
    pub fn new(source: &str, to: &str, opts: &RouteOptions) -> Result<Route> {
        let space = |name: &str, arg: &str| -> Result<Space> {
            let mut s: Space = name.parse::<Space>().map_err(|e| e.renamed("space", arg))?;
            if let Space::YCbCr { standard, range } = &mut s {
                *standard = opts.standard.or(*standard);
                *range = opts.range.or(*range);
            }
            Ok(s)
        };
        let conv = |space: Space, order: Order| Conversion {
            space,
            preset: opts.preset,
            order,
            encoding: opts.encoding,
        };
        let back_from = |s: Space, order: Order| -> Result<Conversion> {
            if !s.invertible() {
                return Err(Error::parameter(
                    "source",
                    format!("{s} has no inverse (it drops information)"),
                ));
            }
            Ok(conv(s, order))
        };
        Ok(match (order_of(source), order_of(to)) {
            (Some(a), Some(b)) => Route::Order { swap: a != b },
            (Some(o), None) => Route::Steps {
                back: None,
                forward: Some(conv(space(to, "to")?, o)),
            },
            (None, Some(o)) => Route::Steps {
                back: Some(back_from(space(source, "source")?, o)?),
                forward: None,
            },
            (None, None) => Route::Steps {
                back: Some(back_from(space(source, "source")?, Order::Rgb)?),
                forward: Some(conv(space(to, "to")?, Order::Rgb)),
            },
        })
    }

    /// Runs the route on `image`: a new image, or `None` when written into
    /// `out` (which must have the result's shape and element type).
    ///
    /// # Errors
    /// As [`convert`], [`convert_back`] and [`convert_into`].
    pub fn run(
        &self,
        image: ImageView<'_>,
        out: Option<ImageViewMut<'_>>,
    ) -> Result<Option<Image>> {
        match *self {
            Route::Order { swap } => {
                let img = swapped(image, swap)?;
                match out {
                    Some(o) => copy_into(&img, o).map(|()| None),
                    None => Ok(Some(img)),
                }
            }
            Route::Steps { back, forward } => {
                let cur = back.map(|b| convert_back(image, &b)).transpose()?;
                let Some(f) = forward else {
                    return match (out, cur) {
                        (Some(o), Some(c)) => copy_into(&c, o).map(|()| None),
                        (_, c) => Ok(c),
                    };
                };
                let step = |src: ImageView<'_>, out: Option<ImageViewMut<'_>>| match out {
                    None => convert(src, &f).map(Some),
                    Some(o) => convert_into(src, &f, o).map(|()| None),
                };
                match &cur {
                    Some(Image::U8(a)) => step(ImageView::U8(a.view()), out),
                    Some(Image::U16(a)) => step(ImageView::U16(a.view()), out),
                    Some(Image::F32(a)) => step(ImageView::F32(a.view()), out),
                    None => step(image, out),
                }
            }
        }
    }

    /// As [`run`](Route::run) on any accepted sample type: 8- and 16-bit
    /// kept as integers, `f64` as `f32`; `(h, w, 3)` named `image`.
    ///
    /// # Errors
    /// [`Error::Shape`] for another shape, [`Error::DType`] for booleans,
    /// and as [`run`](Route::run).
    pub fn run_samples(
        &self,
        image: &Samples<'_>,
        out: Option<ImageViewMut<'_>>,
    ) -> Result<Option<Image>> {
        fn three<'b, T>(a: &ndarray::ArrayViewD<'b, T>) -> Result<ndarray::ArrayView3<'b, T>> {
            a.clone().into_dimensionality().map_err(|_| {
                Error::shape(
                    "image",
                    "an (h, w, 3) array",
                    format!("shape {}", crate::samples::shape_str(a.shape())),
                )
            })
        }
        match image {
            Samples::U8(a) => self.run(ImageView::U8(three(a)?), out),
            Samples::U16(a) => self.run(ImageView::U16(three(a)?), out),
            other => {
                let f = other.floats("image")?;
                self.run(ImageView::F32(three(&f.view())?), out)
            }
        }
    }
}

/// The image with its channels reversed (`swap`) or as it is, owned.
fn swapped(image: ImageView<'_>, swap: bool) -> Result<Image> {
    fn rev<T: Clone>(a: ArrayView3<'_, T>, swap: bool) -> Array3<T> {
        let mut v = a;
        if swap {
            v.invert_axis(Axis(2));
        }
        v.as_standard_layout().into_owned()
    }
    let (_, _, c) = image.dim();
    if c != 3 {
        return Err(Error::shape(
            "image",
            "(h, w, 3) RGB image",
            format!("{c:?} channels"),
        ));
    }
    Ok(match image {
        ImageView::U8(a) => Image::U8(rev(a, swap)),
        ImageView::U16(a) => Image::U16(rev(a, swap)),
        ImageView::F32(a) => Image::F32(rev(a, swap)),
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn routes_choose_their_steps() {
        let o = RouteOptions::default();
        assert_eq!(
            Route::new("rgb", "bgr", &o).unwrap(),
            Route::Order { swap: true }
        );
        assert!(matches!(
            Route::new("hsv", "lab", &o).unwrap(),
            Route::Steps {
                back: Some(_),
                forward: Some(_)
            }
        ));
        let e = Route::new("cmyk", "rgb", &o).unwrap_err().to_string();
        assert!(e.starts_with("source: "), "{e}");
        let e = Route::new("rgb", "cmyk", &o).unwrap_err().to_string();
        assert!(e.starts_with("to: "), "{e}");
        assert!(Route::new("grey", "rgb", &o).is_err());
        let img = Array3::from_shape_fn((2, 2, 3), |(_, _, c)| c as u8);
        let Some(Image::U8(s)) = Route::new("rgb", "bgr", &o)
            .unwrap()
            .run(ImageView::U8(img.view()), None)
            .unwrap()
        else {
            panic!()
        };
        assert_eq!(s[[1, 1, 0]], 2);
        // hsv -> rgb -> hsv is the identity on exact values.
        let hsv = Array3::from_shape_fn((1, 1, 3), |(_, _, c)| [120.0f32, 1.0, 0.5][c]);
        let Some(Image::F32(back)) = Route::new("hsv", "hsv", &o)
            .unwrap()
            .run(ImageView::F32(hsv.view()), None)
            .unwrap()
        else {
            panic!()
        };
        assert!((back[[0, 0, 0]] - 120.0).abs() < 1e-4);
    }
}
