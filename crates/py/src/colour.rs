//! Colour-space conversions.

use crate::convert::{Input, View, shape_str};
use crate::error::{ShapeError, core};
use ndarray::Ix3;
use numpy::IntoPyArray;
use photoform::colour::{
    self as col, Conversion, Encoding, Image, ImageView, Order, Preset, Range, Space, Standard,
};
use pyo3::prelude::*;

fn order_of(s: &str) -> Option<Order> {
    match s.to_ascii_lowercase().as_str() {
        "rgb" => Some(Order::Rgb),
        "bgr" => Some(Order::Bgr),
        _ => None,
    }
}

/// Converts between RGB (or BGR) and a colour space, either way.
///
/// ``convert(rgb, to="hsv")`` goes forward; ``convert(hsv, to="rgb",
/// source="hsv")`` back; ``source`` and ``to`` may also both be spaces (through
/// RGB). See the README's table for every space's formula, channel order and
/// ranges per dtype.
///
/// Args:
///     image: ``(h, w, 3)`` uint8, uint16, float32 or float64 (as float32).
///     to: target: a space (``hsv``, ``hsl``, ``ycbcr``, ``ycbcr-709``,
///         ``opponent``, ``normalised-rgb``, ``grey``, ``grey-lightness``,
///         ``grey-average``, ``grey-luminosity``, ``grey-bt709``, ``linear``,
///         ``srgb``, ``xyz``, ``lab``) or ``rgb`` / ``bgr``.
///     source: ``rgb`` (default), ``bgr``, or the space the image is in.
///     preset: ``"default"``, ``"opencv"`` or ``"skimage"``.
///     standard: Y'CbCr luma weights, ``"601"`` or ``"709"``.
///     range: Y'CbCr range, ``"full"`` or ``"studio"``.
///     encoding: for XYZ/Lab, ``"linear"`` or ``"srgb"`` RGB.
///
/// Returns:
///     The converted array: integer for integer input where the space has an
///     integer form (HSV, HSL, Y'CbCr, grey; OpenCV's 8-bit Lab), else float32.
#[pyfunction]
#[pyo3(signature = (image, to, source = "rgb", *, preset = "default", standard = None, range = None, encoding = None))]
#[allow(clippy::too_many_arguments)]
pub fn convert<'py>(
    py: Python<'py>,
    image: &Bound<'py, PyAny>,
    to: &str,
    source: &str,
    preset: &str,
    standard: Option<&str>,
    range: Option<&str>,
    encoding: Option<&str>,
) -> PyResult<Bound<'py, PyAny>> {
    let preset: Preset = core(preset.parse())?;
    let standard = match standard {
        None => None,
        Some("601") | Some("bt601") => Some(Standard::Bt601),
        Some("709") | Some("bt709") => Some(Standard::Bt709),
        Some(s) => {
            return Err(crate::error::ParameterError::new_err(format!(
                "standard: {s:?}; expected 601 or 709"
            )));
        }
    };
    let range = match range {
        None => None,
        Some("full") => Some(Range::Full),
        Some("studio") => Some(Range::Studio),
        Some(s) => {
            return Err(crate::error::ParameterError::new_err(format!(
                "range: {s:?}; expected full or studio"
            )));
        }
    };
    let encoding = match encoding {
        None => None,
        Some("linear") => Some(Encoding::Linear),
        Some("srgb") => Some(Encoding::Srgb),
        Some(s) => {
            return Err(crate::error::ParameterError::new_err(format!(
                "encoding: {s:?}; expected linear or srgb"
            )));
        }
    };
    let space_of = |name: &str| -> PyResult<Space> {
        let mut s: Space = core(name.parse())?;
        if let Space::YCbCr {
            standard: st,
            range: rg,
        } = &mut s
        {
            *st = standard.or(*st);
            *rg = range.or(*rg);
        }
        Ok(s)
    };
    let conv = |space: Space, order: Order| Conversion {
        space,
        preset,
        order,
        encoding,
    };
    // The steps: back from a source space, forward to a target space.
    let (back, fwd) = match (order_of(source), order_of(to)) {
        (Some(o), None) => (None, Some(conv(space_of(to)?, o))),
        (None, Some(o)) => (Some(conv(space_of(source)?, o)), None),
        (None, None) => (
            Some(conv(space_of(source)?, Order::Rgb)),
            Some(conv(space_of(to)?, Order::Rgb)),
        ),
        (Some(a), Some(b)) => {
            // RGB <-> BGR: a channel swap (a copy either way).
            let np = py.import("numpy")?;
            let arr = np.call_method1("asarray", (image,))?;
            let out = if a == b {
                arr
            } else {
                np.call_method1("flip", (arr, -1))?
            };
            return np.call_method1("ascontiguousarray", (out,));
        }
    };
    let input = Input::extract(image, "image")?;
    let view = input.view();
    let shape_err = |shape: &[usize]| {
        ShapeError::new_err(format!(
            "image: expected an (h, w, 3) array, got shape {}",
            shape_str(shape)
        ))
    };
    let out = py.detach(|| -> PyResult<Image> {
        let run = |img: ImageView<'_>| -> PyResult<Image> {
            let mut cur: Option<Image> = None;
            if let Some(b) = &back {
                cur = Some(core(col::convert_back(img, b))?);
            }
            if let Some(f) = &fwd {
                cur = Some(match &cur {
                    Some(Image::U8(a)) => core(col::convert(ImageView::U8(a.view()), f))?,
                    Some(Image::U16(a)) => core(col::convert(ImageView::U16(a.view()), f))?,
                    Some(Image::F32(a)) => core(col::convert(ImageView::F32(a.view()), f))?,
                    None => core(col::convert(img, f))?,
                });
            }
            cur.ok_or_else(|| crate::error::ParameterError::new_err("nothing to convert"))
        };
        match &view {
            View::U8(a) => run(ImageView::U8(
                a.view()
                    .into_dimensionality::<Ix3>()
                    .map_err(|_| shape_err(a.shape()))?,
            )),
            View::U16(a) => run(ImageView::U16(
                a.view()
                    .into_dimensionality::<Ix3>()
                    .map_err(|_| shape_err(a.shape()))?,
            )),
            _ => {
                let f = view.floats("image")?;
                let v = f
                    .view()
                    .into_dimensionality::<Ix3>()
                    .map_err(|_| shape_err(f.shape()))?;
                run(ImageView::F32(v))
            }
        }
    })?;
    Ok(match out {
        Image::U8(a) => squeeze(a).into_pyarray(py).into_any(),
        Image::U16(a) => squeeze(a).into_pyarray(py).into_any(),
        Image::F32(a) => squeeze(a).into_pyarray(py).into_any(),
    })
}

/// Grey outputs come out `(h, w)`.
fn squeeze<T: Clone>(a: ndarray::Array3<T>) -> ndarray::ArrayD<T> {
    if a.dim().2 == 1 {
        a.index_axis_move(ndarray::Axis(2), 0).into_dyn()
    } else {
        a.into_dyn()
    }
}
