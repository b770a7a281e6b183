//! Colour spaces with one convention table (see the README), three presets
//! and explicit channel order.
//!
//! Values are handled in `[0, 1]` units (8-bit / 255, 16-bit / 65535) and
//! written back per the output type. [`convert`] goes from RGB (or BGR) to a
//! space; [`convert_back`] from a space to RGB (or BGR) where an inverse
//! exists.
mod route;
pub mod scalar;
mod simd;
mod types;

pub use route::{Route, RouteOptions};
pub use scalar::{Grey, LabConstants, White};
pub use types::*;

use crate::error::{Error, Result};
use ndarray::{Array3, Axis};
use rayon::prelude::*;
use scalar::inverse;

fn check(img: &ImageView<'_>, channels: usize, what: &str) -> Result<()> {
    let (_, _, c) = img.dim();
    if c != channels {
        return Err(Error::shape(
            "image",
            format!("(h, w, {channels}) {what}"),
            format!("{:?} channels", c),
        ));
    }
    Ok(())
}

/// Converts an RGB (or BGR) image to `conv.space`.
///
/// Integer input gives integer output where the space has an integer form
/// (HSV, HSL, Y'CbCr, grey; OpenCV's 8-bit Lab), float32 otherwise; float
/// input gives float output. Empty images give empty outputs.
///
/// # Errors
/// [`Error::Shape`] if the image does not have 3 channels.
///
/// # Examples
/// ```
/// use photoform::colour::{convert, Conversion, Image, ImageView, Space};
/// use ndarray::Array3;
/// let red = Array3::from_shape_fn((1, 1, 3), |(_, _, c)| [1.0f32, 0.0, 0.0][c]);
/// let Image::F32(hsv) = convert(ImageView::F32(red.view()), &Conversion::to(Space::Hsv)).unwrap() else { panic!() };
/// assert_eq!(hsv.as_slice().unwrap(), &[0.0, 1.0, 1.0]);
/// ```
pub fn convert(image: ImageView<'_>, conv: &Conversion) -> Result<Image> {
    check(&image, 3, "RGB image")?;
    if let Some(out) = simd::convert(&image, conv)? {
        return Ok(out);
    }
    if let Some(out) = simd::convert_strided(&image, conv)? {
        return Ok(out);
    }
    scalar::convert(image, conv)
}

/// As [`convert`], writing into `out`, which must have the shape and the
/// element type [`convert`] returns for this input (`(h, w, 1)` for grey).
/// Contiguous images on the SIMD paths are written in place with no
/// allocation (as OpenCV's `dst` argument); other cases are converted and
/// copied.
///
/// # Errors
/// As [`convert`]; [`Error::Shape`] if `out` has another shape,
/// [`Error::DType`] if it has the shape and another element type (naming
/// both).
///
/// # Examples
/// ```
/// use photoform::colour::{convert_into, Conversion, ImageView, ImageViewMut, Space};
/// use ndarray::Array3;
/// let red = Array3::from_shape_fn((1, 1, 3), |(_, _, c)| [255u8, 0, 0][c]);
/// let mut hsv = Array3::<u8>::zeros((1, 1, 3));
/// convert_into(ImageView::U8(red.view()), &Conversion::to(Space::Hsv), ImageViewMut::U8(hsv.view_mut())).unwrap();
/// assert_eq!(hsv.as_slice().unwrap(), &[0, 255, 255]);
/// ```
pub fn convert_into(
    image: ImageView<'_>,
    conv: &Conversion,
    mut out: ImageViewMut<'_>,
) -> Result<()> {
    check(&image, 3, "RGB image")?;
    if simd::convert_into(&image, conv, &mut out)? {
        return Ok(());
    }
    copy_into(&convert(image, conv)?, out)
}

/// Copies `image` into `out`, which must have its shape and element type.
///
/// # Errors
/// [`Error::Shape`] if `out` has another shape, [`Error::DType`] if it has
/// the shape but another element type (naming both).
pub fn copy_into(image: &Image, mut out: ImageViewMut<'_>) -> Result<()> {
    let ((oh, ow, oc), odt) = (out.dim(), out.dtype());
    let (h, w, c) = image.dim();
    let mismatch = || Error::DType {
        what: "out".into(),
        message: format!(
            "expected ({h}, {w}, {c}) {}, got ({oh}, {ow}, {oc}) {odt}",
            image.dtype()
        ),
    };
    if image.dim() != out.dim() {
        return Err(Error::shape(
            "out",
            format!("({h}, {w}, {c}) {}", image.dtype()),
            format!("({oh}, {ow}, {oc}) {odt}"),
        ));
    }
    match (image, &mut out) {
        (Image::U8(g), ImageViewMut::U8(o)) => o.assign(g),
        (Image::U16(g), ImageViewMut::U16(o)) => o.assign(g),
        (Image::F32(g), ImageViewMut::F32(o)) => o.assign(g),
        _ => return Err(mismatch()),
    }
    Ok(())
}

/// Converts from `conv.space` back to RGB (or BGR).
///
/// Integer input is read in the same integer form [`convert`] writes; the
/// output is integer RGB for integer input, float otherwise.
///
/// # Errors
/// [`Error::Parameter`] for spaces without an inverse (grey, normalised
/// rgb); [`Error::Shape`] for a wrong channel count.
pub fn convert_back(image: ImageView<'_>, conv: &Conversion) -> Result<Image> {
    if !conv.space.invertible() {
        return Err(Error::parameter(
            "source",
            format!("{} has no inverse (it drops information)", conv.space),
        ));
    }
    check(&image, 3, &format!("{} image", conv.space))?;
    // Integer samples of a space without an integer form are read as
    // `v / top`, its float form in [0, 1]; L*a*b* (L to 100, a and b
    // signed) has none there but OpenCV's 8-bit one.
    if let (Space::Lab, Some(top)) = (conv.space, image.top())
        && conv.integer_scale(top).is_none()
    {
        return Err(Error::DType {
            what: "image".into(),
            message: format!(
                "{}-bit L*a*b* with the {} preset: it has no integer form (L runs to 100, a and b are signed); \
                 expected float32 values, or 8-bit with the opencv preset (L 255/100, a and b + 128)",
                if top == 255.0 { 8 } else { 16 },
                conv.preset
            ),
        });
    }
    if let Some(out) = simd::convert_back(&image, conv)? {
        return Ok(out);
    }
    if let Some(out) = simd::convert_back_strided(&image, conv)? {
        return Ok(out);
    }
    convert_back_scalar(image, conv)
}

/// [`convert_back`]'s per-pixel reference path (of an invertible space,
/// 3 channels).
pub(crate) fn convert_back_scalar(image: ImageView<'_>, conv: &Conversion) -> Result<Image> {
    let inv = inverse(conv)?;
    let (h, w, _) = image.dim();
    let top = image.top();
    // Decode the integer representation to the float one, apply, encode RGB.
    let scale = top.and_then(|t| conv.integer_scale(t).map(|s| (t, s)));
    let mut out = Array3::<f32>::zeros((h, w, 3));
    let read = |r: usize, c: usize, ch: usize| -> f32 {
        match &image {
            ImageView::U8(a) => a[[r, c, ch]] as f32,
            ImageView::U16(a) => a[[r, c, ch]] as f32,
            ImageView::F32(a) => a[[r, c, ch]],
        }
    };
    out.axis_iter_mut(Axis(0))
        .into_par_iter()
        .enumerate()
        .for_each(|(r, mut row)| {
            for c in 0..w {
                let mut v = [read(r, c, 0), read(r, c, 1), read(r, c, 2)];
                match scale {
                    Some((_, (s, o))) => {
                        for k in 0..3 {
                            v[k] = (v[k] - o[k]) / s[k];
                        }
                    }
                    None => {
                        if let Some(t) = top {
                            v = v.map(|x| x / t);
                        }
                    }
                }
                let mut rgb = inv(v);
                if conv.order == Order::Bgr {
                    rgb.swap(0, 2);
                }
                for k in 0..3 {
                    row[[c, k]] = rgb[k];
                }
            }
        });
    Ok(match top {
        Some(255.0) => Image::U8(out.mapv(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8)),
        Some(_) => Image::U16(out.mapv(|v| (v * 65535.0).round().clamp(0.0, 65535.0) as u16)),
        None => Image::F32(out),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img() -> Array3<f32> {
        Array3::from_shape_fn((4, 5, 3), |(r, c, k)| ((r * 5 + c) * 3 + k) as f32 / 60.0)
    }

    /// Strided views (a crop, the channels reversed, rows and columns
    /// swapped, the rows reversed) convert to what their contiguous copies convert to, bit for
    /// bit, for every sample type, over several slabs of rows.
    #[test]
    fn strided_views_convert_as_their_contiguous_copies() {
        use ndarray::s;
        let (h, w) = (1400, 61);
        let f = Array3::from_shape_fn((h, w, 3), |(r, c, k)| {
            ((r * 131 + c * 71 + k * 29) % 1000) as f32 / 999.0
        });
        let b = f.mapv(|v| (v * 255.0) as u8);
        let d = f.mapv(|v| (v * 65535.0) as u16);
        let spaces = [
            "hsv",
            "hsl",
            "ycbcr",
            "opponent",
            "normalised-rgb",
            "grey",
            "grey-lightness",
            "linear",
            "srgb",
            "xyz",
            "lab",
        ];
        fn layouts<T: Clone>(a: &Array3<T>) -> Vec<(&'static str, ndarray::ArrayView3<'_, T>)> {
            vec![
                ("crop", a.slice(s![3..1390, 5..60, ..])),
                ("reversed", a.slice(s![.., .., ..;-1])),
                ("transposed", a.view().permuted_axes([1, 0, 2])),
                ("flipped", a.slice(s![..;-1, .., ..])),
            ]
        }
        for space in spaces {
            for (preset, order) in [
                (Preset::Default, Order::Rgb),
                (Preset::OpenCv, Order::Bgr),
                (Preset::Skimage, Order::Rgb),
            ] {
                let conv = Conversion {
                    space: space.parse().unwrap(),
                    preset,
                    order,
                    encoding: None,
                };
                let same = |a: &Image, b: &Image| match (a, b) {
                    (Image::U8(x), Image::U8(y)) => x == y,
                    (Image::U16(x), Image::U16(y)) => x == y,
                    (Image::F32(x), Image::F32(y)) => {
                        x.dim() == y.dim()
                            && x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits())
                    }
                    _ => false,
                };
                let check = |view: ImageView<'_>, copy: ImageView<'_>, what: &str| {
                    // On AVX2 every one of these has a fast path, which the
                    // strided view must take too (forward, and back for the
                    // spaces with an inverse).
                    // (Integer L*a*b* but OpenCV's 8-bit is refused, both ways.)
                    let refused = convert_back(copy, &conv).is_err();
                    assert_eq!(
                        convert_back(view, &conv).is_err(),
                        refused,
                        "{conv:?} {what}"
                    );
                    let back = conv.space.invertible() && !refused;
                    #[cfg(target_arch = "x86_64")]
                    if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                        let fast = simd::convert_strided(&view, &conv).unwrap();
                        assert!(fast.is_some(), "{conv:?} {what}: no strided fast path");
                        if back {
                            let fast = simd::convert_back_strided(&view, &conv).unwrap();
                            assert!(
                                fast.is_some(),
                                "{conv:?} {what}: no strided inverse fast path"
                            );
                        }
                    }
                    let (a, b) = (convert(view, &conv).unwrap(), convert(copy, &conv).unwrap());
                    assert!(same(&a, &b), "{conv:?} {what}");
                    if back {
                        let a = convert_back(view, &conv).unwrap();
                        let b = convert_back(copy, &conv).unwrap();
                        assert!(same(&a, &b), "{conv:?} {what} back");
                    }
                };
                for (what, v) in layouts(&b) {
                    let c = v.as_standard_layout();
                    check(ImageView::U8(v), ImageView::U8(c.view()), what);
                }
                for (what, v) in layouts(&d) {
                    let c = v.as_standard_layout();
                    check(ImageView::U16(v), ImageView::U16(c.view()), what);
                }
                for (what, v) in layouts(&f) {
                    let c = v.as_standard_layout();
                    check(ImageView::F32(v), ImageView::F32(c.view()), what);
                }
            }
        }
    }

    #[test]
    fn round_trips_in_float() {
        let a = img();
        for s in [
            "hsv",
            "hsl",
            "ycbcr",
            "ycbcr-709",
            "opponent",
            "linear",
            "srgb",
            "xyz",
            "lab",
        ] {
            for preset in [Preset::Default, Preset::OpenCv, Preset::Skimage] {
                for order in [Order::Rgb, Order::Bgr] {
                    let conv = Conversion {
                        space: s.parse().unwrap(),
                        preset,
                        order,
                        encoding: None,
                    };
                    let Image::F32(t) = convert(ImageView::F32(a.view()), &conv).unwrap() else {
                        panic!()
                    };
                    let Image::F32(b) = convert_back(ImageView::F32(t.view()), &conv).unwrap()
                    else {
                        panic!()
                    };
                    let err = a
                        .iter()
                        .zip(b.iter())
                        .map(|(x, y)| (x - y).abs())
                        .fold(0.0f32, f32::max);
                    assert!(err < 1e-5, "{s} {preset:?} {order:?}: {err}");
                }
            }
        }
    }

    #[test]
    fn eight_bit_hsv_round_trip_error() {
        let a = Array3::from_shape_fn((16, 16, 3), |(r, c, k)| ((r * 16 + c) * 7 + k * 50) as u8);
        for preset in [Preset::Default, Preset::OpenCv] {
            let conv = Conversion {
                space: Space::Hsv,
                preset,
                order: Order::Rgb,
                encoding: None,
            };
            let Image::U8(t) = convert(ImageView::U8(a.view()), &conv).unwrap() else {
                panic!()
            };
            let Image::U8(b) = convert_back(ImageView::U8(t.view()), &conv).unwrap() else {
                panic!()
            };
            let err = a
                .iter()
                .zip(b.iter())
                .map(|(x, y)| (*x as i32 - *y as i32).abs())
                .max()
                .unwrap();
            assert!(err <= 6, "{preset:?}: {err}");
        }
    }

    #[test]
    fn convert_into_equals_convert() {
        // 130 x 97 (tails on every path), 8-bit and float, fast and generic spaces.
        let f = Array3::from_shape_fn((130, 97, 3), |(r, c, k)| {
            ((r * 31 + c * 17 + k * 101) % 256) as f32 / 255.0
        });
        let u = f.mapv(|v| (v * 255.0).round() as u8);
        for space in ["hsv", "hsl", "ycbcr", "opponent", "lab", "grey"] {
            for preset in [Preset::Default, Preset::OpenCv] {
                let conv = Conversion {
                    space: space.parse().unwrap(),
                    preset,
                    order: Order::Bgr,
                    encoding: None,
                };
                for img in [ImageView::F32(f.view()), ImageView::U8(u.view())] {
                    let want = convert(img, &conv).unwrap();
                    let (h, w, c) = want.dim();
                    let got = match &want {
                        Image::U8(_) => {
                            let mut o = Array3::<u8>::from_elem((h, w, c), 7);
                            convert_into(img, &conv, ImageViewMut::U8(o.view_mut())).unwrap();
                            Image::U8(o)
                        }
                        Image::U16(_) => unreachable!(),
                        Image::F32(_) => {
                            let mut o = Array3::<f32>::from_elem((h, w, c), 7.0);
                            convert_into(img, &conv, ImageViewMut::F32(o.view_mut())).unwrap();
                            Image::F32(o)
                        }
                    };
                    assert_eq!(got, want, "{space} {preset:?}");
                }
            }
        }
        // A non-contiguous destination (every other column of a wider array).
        let conv = Conversion::to(Space::Hsv);
        let mut wide = Array3::<f32>::zeros((130, 194, 3));
        let mut view = wide.slice_mut(ndarray::s![.., ..;2, ..]);
        convert_into(
            ImageView::F32(f.view()),
            &conv,
            ImageViewMut::F32(view.view_mut()),
        )
        .unwrap();
        let Image::F32(want) = convert(ImageView::F32(f.view()), &conv).unwrap() else {
            panic!()
        };
        assert_eq!(view, want);
        // Wrong shape or element type: errors naming both.
        let mut small = Array3::<f32>::zeros((130, 96, 3));
        let e = convert_into(
            ImageView::F32(f.view()),
            &conv,
            ImageViewMut::F32(small.view_mut()),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("(130, 97, 3) float32") && e.contains("(130, 96, 3) float32"),
            "{e}"
        );
        let mut bytes = Array3::<u8>::zeros((130, 97, 3));
        let e = convert_into(
            ImageView::F32(f.view()),
            &conv,
            ImageViewMut::U8(bytes.view_mut()),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("float32") && e.contains("uint8"), "{e}");
    }

    #[test]
    fn shapes_and_errors() {
        let e = Array3::<f32>::zeros((0, 0, 3));
        let Image::F32(o) = convert(ImageView::F32(e.view()), &Conversion::to(Space::Hsv)).unwrap()
        else {
            panic!()
        };
        assert_eq!(o.dim(), (0, 0, 3));
        let two = Array3::<f32>::zeros((2, 2, 2));
        assert!(convert(ImageView::F32(two.view()), &Conversion::to(Space::Hsv)).is_err());
        let g = Conversion::to(Space::Grey(Grey::Bt601));
        let Image::F32(o) = convert(ImageView::F32(img().view()), &g).unwrap() else {
            panic!()
        };
        assert_eq!(o.dim(), (4, 5, 1));
        assert!(convert_back(ImageView::F32(img().view()), &g).is_err());
        // Integer L*a*b* exists only as OpenCV's 8-bit form.
        let b = img().mapv(|v| (v * 255.0) as u8);
        let w = b.mapv(u16::from);
        for preset in [Preset::Default, Preset::OpenCv, Preset::Skimage] {
            let lab = Conversion {
                preset,
                ..Conversion::to(Space::Lab)
            };
            let e8 = convert_back(ImageView::U8(b.view()), &lab);
            assert_eq!(e8.is_ok(), preset == Preset::OpenCv, "{preset:?}");
            let e16 = convert_back(ImageView::U16(w.view()), &lab).unwrap_err();
            assert!(
                matches!(e16, Error::DType { .. }) && e16.to_string().contains("16-bit L*a*b*"),
                "{e16}"
            );
            assert!(convert_back(ImageView::F32(img().view()), &lab).is_ok());
        }
        assert!("cmyk".parse::<Space>().is_err());
        assert!("matlab".parse::<Preset>().is_err());
    }
}
