//! Colour-space conversions.

use crate::convert::{Input, View, shape_str};
use crate::error::{DTypeError, ParameterError, ShapeError, core};
use ndarray::Ix3;
use numpy::{
    IntoPyArray, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadwriteArrayDyn,
    PyUntypedArray, PyUntypedArrayMethods,
};
use photoform::colour::{
    self as col, Conversion, Encoding, Image, ImageView, ImageViewMut, Order, Preset, Range, Space,
    Standard,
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
///     out: a writeable array to write the result into (as OpenCV's ``dst``):
///         the shape and dtype the call would return, not sharing memory
///         with ``image``. C-contiguous images on the SIMD paths are then
///         converted with no allocation at all.
///
/// Returns:
///     The converted array: integer for integer input where the space has an
///     integer form (HSV, HSL, Y'CbCr, grey; OpenCV's 8-bit Lab), else float32.
///     With ``out``: ``out``.
#[pyfunction]
#[pyo3(signature = (image, to, source = "rgb", *, preset = "default", standard = None, range = None, encoding = None, out = None))]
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
    out: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let preset: Preset = core(preset.parse())?;
    let standard: Option<Standard> = standard.map(|s| core(s.parse())).transpose()?;
    let range: Option<Range> = range.map(|s| core(s.parse())).transpose()?;
    let encoding: Option<Encoding> = encoding.map(|s| core(s.parse())).transpose()?;
    let space_of = |name: &str, arg: &str| -> PyResult<Space> {
        let mut s: Space = core(name.parse::<Space>().map_err(|e| e.renamed("space", arg)))?;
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
        (Some(o), None) => (None, Some(conv(space_of(to, "to")?, o))),
        (None, Some(o)) => (Some(conv(space_of(source, "source")?, o)), None),
        (None, None) => (
            Some(conv(space_of(source, "source")?, Order::Rgb)),
            Some(conv(space_of(to, "to")?, Order::Rgb)),
        ),
        (Some(a), Some(b)) => {
            // RGB <-> BGR: a channel swap (a copy either way).
            let np = py.import("numpy")?;
            let arr = np.call_method1("asarray", (image,))?;
            let swapped = if a == b {
                arr
            } else {
                np.call_method1("flip", (arr, -1))?
            };
            if let Some(o) = out {
                // Writeable and of a supported dtype; then the swap's own shape and dtype.
                drop(Output::extract(o)?);
                let describe = |a: &Bound<'py, PyAny>| -> PyResult<String> {
                    Ok(format!("{} {}", a.getattr("shape")?, a.getattr("dtype")?))
                };
                let (want, got) = (describe(&swapped)?, describe(o)?);
                if want != got {
                    return Err(ShapeError::new_err(format!(
                        "out: expected {want}, got {got}"
                    )));
                }
                np.call_method1("copyto", (o, &swapped))?;
                return Ok(o.clone());
            }
            return np.call_method1("ascontiguousarray", (swapped,));
        }
    };
    let input = Input::extract(image, "image")?;
    let mut dst = out.map(Output::extract).transpose()?;
    let mut dst_view = dst.as_mut().map(Output::view).transpose()?;
    let view = input.view();
    let shape_err = |shape: &[usize]| {
        ShapeError::new_err(format!(
            "image: expected an (h, w, 3) array, got shape {}",
            shape_str(shape)
        ))
    };
    let out_given = dst_view.is_some();
    let result = py.detach(|| -> PyResult<Option<Image>> {
        let mut run = |img: ImageView<'_>| -> PyResult<Option<Image>> {
            let cur = match &back {
                Some(b) => Some(core(col::convert_back(img, b))?),
                None => None,
            };
            let Some(f) = &fwd else {
                // Back to RGB only.
                return match (dst_view.take(), cur) {
                    (Some(d), Some(c)) => core(col::copy_into(&c, d)).map(|()| None),
                    (_, c) => Ok(c),
                };
            };
            let d = dst_view.take();
            match &cur {
                Some(Image::U8(a)) => forward(ImageView::U8(a.view()), f, d),
                Some(Image::U16(a)) => forward(ImageView::U16(a.view()), f, d),
                Some(Image::F32(a)) => forward(ImageView::F32(a.view()), f, d),
                None => forward(img, f, d),
            }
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
    Ok(match (result, out) {
        (_, Some(o)) if out_given => o.clone(),
        (Some(Image::U8(a)), _) => squeeze(a).into_pyarray(py).into_any(),
        (Some(Image::U16(a)), _) => squeeze(a).into_pyarray(py).into_any(),
        (Some(Image::F32(a)), _) => squeeze(a).into_pyarray(py).into_any(),
        (None, _) => {
            return Err(crate::error::ParameterError::new_err("nothing to convert"));
        }
    })
}

/// The ``out`` array of [`convert`], borrowed for writing.
enum Output<'py> {
    U8(PyReadwriteArrayDyn<'py, u8>),
    U16(PyReadwriteArrayDyn<'py, u16>),
    F32(PyReadwriteArrayDyn<'py, f32>),
}

impl<'py> Output<'py> {
    fn extract(obj: &Bound<'py, PyAny>) -> PyResult<Self> {
        let untyped = obj.cast::<PyUntypedArray>().map_err(|_| {
            DTypeError::new_err("out: expected a numpy array (uint8, uint16 or float32)")
        })?;
        let py = obj.py();
        let dtype = untyped.dtype();
        let busy = |_| {
            ParameterError::new_err(
                "out: not writeable, or shares memory with image; pass a separate writeable array",
            )
        };
        if dtype.is_equiv_to(&numpy::dtype::<u8>(py)) {
            Ok(Output::U8(
                obj.cast::<PyArrayDyn<u8>>()?
                    .try_readwrite()
                    .map_err(busy)?,
            ))
        } else if dtype.is_equiv_to(&numpy::dtype::<u16>(py)) {
            Ok(Output::U16(
                obj.cast::<PyArrayDyn<u16>>()?
                    .try_readwrite()
                    .map_err(busy)?,
            ))
        } else if dtype.is_equiv_to(&numpy::dtype::<f32>(py)) {
            Ok(Output::F32(
                obj.cast::<PyArrayDyn<f32>>()?
                    .try_readwrite()
                    .map_err(busy)?,
            ))
        } else {
            Err(DTypeError::new_err(format!(
                "out: dtype {dtype} is not supported; expected uint8, uint16 or float32"
            )))
        }
    }

    /// The `(h, w, c)` view (`(h, w)` arrays, for grey, as `(h, w, 1)`).
    fn view(&mut self) -> PyResult<ImageViewMut<'_>> {
        fn three<T>(a: ndarray::ArrayViewMutD<'_, T>) -> PyResult<ndarray::ArrayViewMut3<'_, T>> {
            let shape = a.shape().to_vec();
            let a = if shape.len() == 2 {
                a.insert_axis(ndarray::Axis(2))
            } else {
                a
            };
            a.into_dimensionality::<Ix3>().map_err(|_| {
                ShapeError::new_err(format!(
                    "out: expected an (h, w, 3) or (h, w) array, got shape {}",
                    shape_str(&shape)
                ))
            })
        }
        Ok(match self {
            Output::U8(a) => ImageViewMut::U8(three(a.as_array_mut())?),
            Output::U16(a) => ImageViewMut::U16(three(a.as_array_mut())?),
            Output::F32(a) => ImageViewMut::F32(three(a.as_array_mut())?),
        })
    }
}

/// The forward step: a new image, or written into `out` (`None` returned).
fn forward(
    src: ImageView<'_>,
    conv: &Conversion,
    out: Option<ImageViewMut<'_>>,
) -> PyResult<Option<Image>> {
    match out {
        None => Ok(Some(core(col::convert(src, conv))?)),
        Some(d) => core(col::convert_into(src, conv, d)).map(|()| None),
    }
}

/// Grey outputs come out `(h, w)`.
fn squeeze<T: Clone>(a: ndarray::Array3<T>) -> ndarray::ArrayD<T> {
    if a.dim().2 == 1 {
        a.index_axis_move(ndarray::Axis(2), 0).into_dyn()
    } else {
        a.into_dyn()
    }
}
