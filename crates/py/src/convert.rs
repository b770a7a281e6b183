//! numpy in: borrowed views where the dtype allows (float32, bool), scaled
//! copies otherwise. Integer images are divided by their type's maximum
//! (uint8 by 255, uint16 by 65535); float64 is cast to float32.

use crate::error::{DTypeError, ShapeError};
use ndarray::{
    Array2, ArrayD, ArrayView2, ArrayView4, ArrayViewD, Axis, CowArray, Ix2, Ix4, IxDyn,
};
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
    if v.is_instance_of::<PyBool>() || !v.is_instance_of::<PyInt>() {
        return Err(pyo3::exceptions::PyTypeError::new_err(format!(
            "{name}: expected an int, got {}",
            v.get_type().name()?
        )));
    }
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

/// The views of an [`Input`]: `Send`, so they cross into `py.detach`.
pub enum View<'a> {
    F32(ArrayViewD<'a, f32>),
    F64(ArrayViewD<'a, f64>),
    U8(ArrayViewD<'a, u8>),
    U16(ArrayViewD<'a, u16>),
    Bool(ArrayViewD<'a, bool>),
}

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
        let dtype = untyped.dtype();
        let is = |d: Bound<'py, numpy::PyArrayDescr>| dtype.is_equiv_to(&d);
        let name = || dtype.to_string();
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
                "{what}: dtype {} is not supported; expected uint8, uint16, float32 or float64",
                name()
            )))
        }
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

impl<'a> View<'a> {
    /// As float32: borrowed for float32, converted (integers scaled by their
    /// maximum) otherwise. Booleans are rejected for intensity data.
    pub fn floats(&self, what: &str) -> PyResult<CowArray<'_, f32, IxDyn>> {
        Ok(match self {
            View::F32(a) => CowArray::from(a.view()),
            View::F64(a) => CowArray::from(a.mapv(|v| v as f32)),
            View::U8(a) => CowArray::from(a.mapv(|v| v as f32 / 255.0)),
            View::U16(a) => CowArray::from(a.mapv(|v| v as f32 / 65535.0)),
            View::Bool(_) => {
                return Err(DTypeError::new_err(format!(
                    "{what}: dtype bool is not supported; expected uint8, uint16, float32 or float64"
                )));
            }
        })
    }

    /// As float64 (for small inputs such as lights, kept at full precision).
    pub fn doubles(&self, what: &str) -> PyResult<ArrayD<f64>> {
        Ok(match self {
            View::F32(a) => a.mapv(f64::from),
            View::F64(a) => a.to_owned(),
            View::U8(a) => a.mapv(f64::from),
            View::U16(a) => a.mapv(f64::from),
            View::Bool(_) => {
                return Err(DTypeError::new_err(format!(
                    "{what}: dtype bool is not supported; expected a float or integer array"
                )));
            }
        })
    }

    /// As a mask: bool borrowed, numbers `!= 0`.
    pub fn mask(&self) -> CowArray<'_, bool, IxDyn> {
        match self {
            View::Bool(a) => CowArray::from(a.view()),
            View::F32(a) => CowArray::from(a.mapv(|v| v != 0.0)),
            View::F64(a) => CowArray::from(a.mapv(|v| v != 0.0)),
            View::U8(a) => CowArray::from(a.mapv(|v| v != 0)),
            View::U16(a) => CowArray::from(a.mapv(|v| v != 0)),
        }
    }
}

/// Formats a shape like numpy: `(2, 3)`.
pub fn shape_str(shape: &[usize]) -> String {
    match shape {
        [one] => format!("({one},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// Checks that no dimension is zero.
pub fn non_empty(shape: &[usize], what: &str, expected: &str) -> PyResult<()> {
    if shape.contains(&0) {
        return Err(ShapeError::new_err(format!(
            "{what}: expected a non-empty {expected} array, got shape {}",
            shape_str(shape)
        )));
    }
    Ok(())
}

/// An image stack `(n, h, w)` or `(n, h, w, 1 | 3)` as a 4-d view.
pub fn stack_view<'b>(
    a: &'b CowArray<'_, f32, IxDyn>,
    what: &str,
) -> PyResult<ArrayView4<'b, f32>> {
    let v = a.view();
    let shape = v.shape().to_vec();
    let four = match v.ndim() {
        3 => v.insert_axis(Axis(3)),
        4 if matches!(shape[3], 1 | 3) => v,
        _ => {
            return Err(ShapeError::new_err(format!(
                "{what}: expected an (n, h, w) or (n, h, w, 3) array, got shape {}",
                shape_str(&shape)
            )));
        }
    };
    non_empty(&shape, what, "(n, h, w[, 3])")?;
    four.into_dimensionality::<Ix4>()
        .map_err(|e| ShapeError::new_err(format!("{what}: {e}")))
}

/// A 2-d view with the given name.
pub fn view2<'b, T>(
    a: &'b CowArray<'_, T, IxDyn>,
    what: &str,
    expected: &str,
) -> PyResult<ArrayView2<'b, T>> {
    let v = a.view();
    let shape = v.shape().to_vec();
    let v2 = v.into_dimensionality::<Ix2>().map_err(|_| {
        ShapeError::new_err(format!(
            "{what}: expected an {expected} array, got shape {}",
            shape_str(&shape)
        ))
    })?;
    Ok(v2)
}

/// Light directions `(n, 3)` as rows of f64.
pub fn lights_rows(obj: &Bound<'_, PyAny>) -> PyResult<Vec<[f64; 3]>> {
    let input = Input::extract(obj, "lights")?;
    let view = input.view();
    let f = view.doubles("lights")?;
    let shape = f.shape().to_vec();
    if f.ndim() != 2 || shape[1] != 3 {
        return Err(ShapeError::new_err(format!(
            "lights: expected an (n, 3) array, got shape {}",
            shape_str(&shape)
        )));
    }
    Ok(f.outer_iter().map(|r| [r[0], r[1], r[2]]).collect())
}

/// Per-light intensities: `(n,)` or `(n, 1)` grey, `(n, 3)` RGB.
pub fn intensity_rows(obj: &Bound<'_, PyAny>) -> PyResult<Vec<Vec<f64>>> {
    let input = Input::extract(obj, "intensities")?;
    let view = input.view();
    let f = view.doubles("intensities")?;
    let shape = f.shape().to_vec();
    match (f.ndim(), shape.get(1)) {
        (1, _) => Ok(f.iter().map(|&v| vec![v]).collect()),
        (2, Some(1 | 3)) => Ok(f
            .outer_iter()
            .map(|r| r.iter().copied().collect())
            .collect()),
        _ => Err(ShapeError::new_err(format!(
            "intensities: expected an (n,), (n, 1) or (n, 3) array, got shape {}",
            shape_str(&shape)
        ))),
    }
}

/// An owned 2-d bool array from any mask input.
pub fn mask_owned(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Array2<bool>> {
    let input = Input::extract(obj, what)?;
    let view = input.view();
    let m = view.mask();
    Ok(view2(&m, what, "(h, w)")?.to_owned())
}

/// Drops the channel axis of `(h, w, 1)` data.
pub fn squeeze_channel(a: ndarray::Array3<f32>) -> ArrayD<f32> {
    if a.dim().2 == 1 {
        a.index_axis_move(Axis(2), 0).into_dyn()
    } else {
        a.into_dyn()
    }
}
