//! Colour-space conversions.

use crate::convert::Input;
use crate::error::{DTypeError, ParameterError, ShapeError, core};
use ndarray::Ix3;
use numpy::{
    IntoPyArray, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadwriteArrayDyn,
    PyUntypedArray, PyUntypedArrayMethods,
};
use photoform::colour::{Image, ImageViewMut, Route, RouteOptions};
use pyo3::prelude::*;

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
    let opts = RouteOptions {
        preset: core(preset.parse())?,
        standard: standard.map(|s| core(s.parse())).transpose()?,
        range: range.map(|s| core(s.parse())).transpose()?,
        encoding: encoding.map(|s| core(s.parse())).transpose()?,
    };
    let route = core(Route::new(source, to, &opts))?;
    let input = Input::extract(image, "image")?;
    let mut dst = out.map(Output::extract).transpose()?;
    let dst_view = dst.as_mut().map(Output::view).transpose()?;
    let view = input.view();
    let result = crate::pool::detach(py, || core(route.run_samples(&view, dst_view)))?;
    Ok(match (result, out) {
        (None, Some(o)) => o.clone(),
        (Some(Image::U8(a)), _) => squeeze(a).into_pyarray(py).into_any(),
        (Some(Image::U16(a)), _) => squeeze(a).into_pyarray(py).into_any(),
        (Some(Image::F32(a)), _) => squeeze(a).into_pyarray(py).into_any(),
        (None, None) => {
            return Err(ParameterError::new_err("nothing to convert"));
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
                    photoform::samples::shape_str(&shape)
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

/// Grey outputs come out `(h, w)`.
fn squeeze<T: Clone>(a: ndarray::Array3<T>) -> ndarray::ArrayD<T> {
    if a.dim().2 == 1 {
        a.index_axis_move(ndarray::Axis(2), 0).into_dyn()
    } else {
        a.into_dyn()
    }
}
