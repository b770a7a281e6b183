//! numpy in: borrowed views where the dtype allows (float32, bool), scaled
//! copies otherwise. Integer images are divided by their type's maximum
//! (uint8 by 255, uint16 by 65535); float64 is cast to float32.

use crate::error::{DTypeError, core};
use ndarray::{Array2, ArrayD, Axis};
use numpy::{
    PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;

/// A non-negative integer argument: a negative or huge value raises
/// `ParameterError` naming the argument (not pyo3's `OverflowError`); a
/// non-integer raises `TypeError`.
pub fn count(v: &Bound<'_, PyAny>, name: &str) -> PyResult<usize> {
    use pyo3::types::{PyBool, PyInt};
    let not_int = || -> PyResult<PyErr> {
        Ok(pyo3::exceptions::PyTypeError::new_err(format!(
            "{name}: expected an int, got {}",
            v.get_type().name()?
        )))
    };
    // Python ints and integer-like objects (numpy integers: `__index__`),
    // not bools.
    if v.is_instance_of::<PyBool>() || v.get_type().name()? == "bool" {
        return Err(not_int()?);
    }
    let owned;
    let v = if v.is_instance_of::<PyInt>() {
        v
    } else {
        match v.call_method0("__index__") {
            Ok(i) if i.is_instance_of::<PyInt>() => {
                owned = i;
                &owned
            }
            _ => return Err(not_int()?),
        }
    };
    match v.extract::<i64>() {
        Ok(n) if n >= 0 => usize::try_from(n).map_err(|_| {
            crate::error::ParameterError::new_err(format!("{name}: {n} is too large"))
        }),
        Ok(n) => Err(crate::error::ParameterError::new_err(format!(
            "{name}: {n} must be >= 0"
        ))),
        Err(_) => Err(crate::error::ParameterError::new_err(format!(
            "{name}: {v} is out of range"
        ))),
    }
}

/// A numpy array of one of the accepted dtypes, borrowed.
pub enum Input<'py> {
    F32(PyReadonlyArrayDyn<'py, f32>),
    F64(PyReadonlyArrayDyn<'py, f64>),
    U8(PyReadonlyArrayDyn<'py, u8>),
    U16(PyReadonlyArrayDyn<'py, u16>),
    Bool(PyReadonlyArrayDyn<'py, bool>),
}

/// The views of an [`Input`]: core's [`Samples`], `Send`, so they cross
/// into `py.detach`. Intensity scaling, masks and shape checks are core's.
pub use photoform::samples::Samples as View;

impl<'py> Input<'py> {
    /// Extracts `obj` (any array-like: lists go through `numpy.asarray`).
    pub fn extract(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Self> {
        let py = obj.py();
        let arr: Bound<'py, PyAny> = if obj.cast::<PyUntypedArray>().is_ok() {
            obj.clone()
        } else {
            py.import("numpy")?.call_method1("asarray", (obj,))?
        };
        let untyped = arr.cast::<PyUntypedArray>().map_err(|_| {
            DTypeError::new_err(format!("{what}: expected a numpy array or array-like"))
        })?;
        // A misaligned array (`np.frombuffer(b, np.uint16, offset=1)`) is
        // copied first: its elements cannot be borrowed as a Rust slice.
        let (arr, untyped) = if untyped.is_aligned() {
            (arr.clone(), untyped.clone())
        } else {
            let copy = arr.call_method0("copy")?;
            let u = copy.cast::<PyUntypedArray>()?.clone();
            (copy, u)
        };
        let dtype = untyped.dtype();
        let is = |d: Bound<'py, numpy::PyArrayDescr>| dtype.is_equiv_to(&d);
        let name = || dtype.to_string();
        // An array that is not read in place (float64, or strided: a
        // broadcast view can stand for far more than memory) is copied
        // into float32: checked against the memory limit before, so a
        // huge one raises TooLargeError instead of aborting the process.
        // (C-ordered float32, bool, uint8 and uint16 are read in place
        // where the core can, e.g. the solve's stack.)
        let borrowed = untyped.is_c_contiguous()
            && (is(numpy::dtype::<f32>(py))
                || is(numpy::dtype::<bool>(py))
                || is(numpy::dtype::<u8>(py))
                || is(numpy::dtype::<u16>(py)));
        if !borrowed {
            core(photoform::limits::check_memory(
                &format!(
                    "{what} (a {:?} {} array, copied to float32)",
                    untyped.shape(),
                    name()
                ),
                photoform::limits::bytes_of(untyped.shape(), 4),
            ))?;
        }
        if is(numpy::dtype::<f32>(py)) {
            Ok(Input::F32(arr.cast::<PyArrayDyn<f32>>()?.readonly()))
        } else if is(numpy::dtype::<f64>(py)) {
            Ok(Input::F64(arr.cast::<PyArrayDyn<f64>>()?.readonly()))
        } else if is(numpy::dtype::<u8>(py)) {
            Ok(Input::U8(arr.cast::<PyArrayDyn<u8>>()?.readonly()))
        } else if is(numpy::dtype::<u16>(py)) {
            Ok(Input::U16(arr.cast::<PyArrayDyn<u16>>()?.readonly()))
        } else if is(numpy::dtype::<bool>(py)) {
            Ok(Input::Bool(arr.cast::<PyArrayDyn<bool>>()?.readonly()))
        } else {
            Err(DTypeError::new_err(format!(
                "{what}: dtype {} is not supported; expected bool, uint8, uint16, float32 or float64",
                name()
            )))
        }
    }

    /// A mask: as [`Input::extract`] for the dtypes it reads (bool,
    /// uint8, uint16, float32, float64, native byte order); any other
    /// numeric array (numpy's default int64, int32, float16, a
    /// byte-swapped one, ...) is taken as `!= 0`, one bool byte a pixel,
    /// that copy checked against the memory limit before it is made.
    pub fn extract_mask(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Self> {
        let py = obj.py();
        let np = py.import("numpy")?;
        let arr = np.call_method1("asarray", (obj,))?;
        let dt = arr.getattr("dtype")?;
        let kind: String = dt.getattr("kind")?.extract()?;
        let size: usize = dt.getattr("itemsize")?.extract()?;
        let native: bool = dt.getattr("isnative")?.extract()?;
        let read = kind == "b"
            || native
                && ((kind == "u" && (size == 1 || size == 2))
                    || (kind == "f" && (size == 4 || size == 8)));
        if !read && "iufc".contains(kind.as_str()) && kind.len() == 1 {
            let shape: Vec<usize> = arr.getattr("shape")?.extract()?;
            core(photoform::limits::check_memory(
                &format!("{what} (a {shape:?} {dt} array, compared with 0)"),
                photoform::limits::bytes_of(&shape, 1),
            ))?;
            let b = np.call_method1("not_equal", (arr, 0))?;
            return Input::extract(&b, what);
        }
        Input::extract(&arr, what)
    }

    /// The borrowed view.
    pub fn view(&self) -> View<'_> {
        match self {
            Input::F32(a) => View::F32(a.as_array()),
            Input::F64(a) => View::F64(a.as_array()),
            Input::U8(a) => View::U8(a.as_array()),
            Input::U16(a) => View::U16(a.as_array()),
            Input::Bool(a) => View::Bool(a.as_array()),
        }
    }
}

/// Light directions `(n, 3)` as rows of f64.
pub fn lights_rows(obj: &Bound<'_, PyAny>) -> PyResult<Vec<[f64; 3]>> {
    core(Input::extract(obj, "lights")?.view().rows3("lights"))
}

/// Per-light intensities: `(n,)` or `(n, 1)` grey, `(n, 3)` RGB.
pub fn intensity_rows(obj: &Bound<'_, PyAny>) -> PyResult<Vec<Vec<f64>>> {
    core(
        Input::extract(obj, "intensities")?
            .view()
            .intensity_rows("intensities"),
    )
}

/// An owned 2-d bool array from any mask input.
pub fn mask_owned(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Array2<bool>> {
    core(Input::extract_mask(obj, what)?.view().mask2(what))
}

/// Drops the channel axis of `(h, w, 1)` data.
pub fn squeeze_channel(a: ndarray::Array3<f32>) -> ArrayD<f32> {
    if a.dim().2 == 1 {
        a.index_axis_move(Axis(2), 0).into_dyn()
    } else {
        a.into_dyn()
    }
}
