//! Exceptions: one class per kind of core error, all below `PhotoformError`
//! (itself a `ValueError`). Missing files raise `FileNotFoundError`, other
//! I/O problems `OSError`.

// `create_exception!` expands to the type-object boilerplate, which uses unsafe.
#![allow(unsafe_code)]

use pyo3::exceptions::{PyFileNotFoundError, PyMemoryError, PyOSError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple, PyType};

pyo3::create_exception!(
    photoform,
    PhotoformError,
    PyValueError,
    "Base of every photoform error (a ValueError)."
);
pyo3::create_exception!(
    photoform,
    ShapeError,
    PhotoformError,
    "An array has the wrong number of dimensions, the wrong size, or is empty."
);
pyo3::create_exception!(
    photoform,
    LightsError,
    PhotoformError,
    "Light directions or intensities are unusable: too few, coplanar, zero, NaN or infinite."
);
pyo3::create_exception!(
    photoform,
    ParameterError,
    PhotoformError,
    "A parameter (method name, threshold, size ...) is out of its domain."
);
pyo3::create_exception!(
    photoform,
    DatasetError,
    PhotoformError,
    "A dataset folder or one of its files cannot be used (layout, light files, decoding)."
);

static TOO_LARGE: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static DTYPE: PyOnceLock<Py<PyType>> = PyOnceLock::new();

/// An exception class below `PhotoformError` and a builtin `second` base,
/// made with `type(...)` (the exception macro takes one base).
fn dual_type<'py>(
    py: Python<'py>,
    cell: &'static PyOnceLock<Py<PyType>>,
    name: &str,
    second: Bound<'py, PyType>,
    doc: &str,
) -> PyResult<&'py Bound<'py, PyType>> {
    cell.get_or_try_init(py, || -> PyResult<Py<PyType>> {
        let bases = PyTuple::new(
            py,
            [
                py.get_type::<PhotoformError>().into_any(),
                second.into_any(),
            ],
        )?;
        let ns = PyDict::new(py);
        ns.set_item("__module__", "photoform")?;
        ns.set_item("__doc__", doc)?;
        let ty = py
            .get_type::<PyType>()
            .call1((name, bases, ns))?
            .cast_into::<PyType>()?;
        Ok(ty.unbind())
    })
    .map(|t| t.bind(py))
}

/// `TooLargeError(PhotoformError, MemoryError)`: a request or file over the
/// memory limits (as numpy raises MemoryError for arrays it cannot allocate).
pub fn too_large_error(py: Python<'_>) -> PyResult<&Bound<'_, PyType>> {
    dual_type(
        py,
        &TOO_LARGE,
        "TooLargeError",
        py.get_type::<PyMemoryError>(),
        "A request or file would allocate more than the limits allow \
         (PHOTOFORM_MAX_MEMORY); a PhotoformError and a MemoryError.",
    )
}

/// `DTypeError(PhotoformError, TypeError)`: an array of a dtype photoform
/// does not accept; a `TypeError` as numpy raises for wrong dtypes.
pub fn dtype_error(py: Python<'_>) -> PyResult<&Bound<'_, PyType>> {
    dual_type(
        py,
        &DTYPE,
        "DTypeError",
        py.get_type::<PyTypeError>(),
        "An array has a dtype photoform does not accept (uint8, uint16, float32, \
         float64; bool for masks); a PhotoformError and a TypeError.",
    )
}

/// Raising a [`dtype_error`] where a `create_exception!` class would be used.
pub struct DTypeError;

impl DTypeError {
    /// The exception with `msg`.
    pub fn new_err(msg: impl Into<String>) -> PyErr {
        let msg = msg.into();
        Python::attach(|py| match dtype_error(py) {
            Ok(ty) => PyErr::from_type(ty.clone(), msg),
            Err(e) => e,
        })
    }
}

/// A core error on its way to Python.
pub struct PyPhotoformError(photoform::Error);

impl From<photoform::Error> for PyPhotoformError {
    fn from(e: photoform::Error) -> Self {
        PyPhotoformError(e)
    }
}

impl From<PyPhotoformError> for PyErr {
    fn from(e: PyPhotoformError) -> PyErr {
        use photoform::Error as E;
        let msg = e.0.to_string();
        match &e.0 {
            E::Shape { .. } => ShapeError::new_err(msg),
            E::Lights(_) => LightsError::new_err(msg),
            E::Parameter { .. } => ParameterError::new_err(msg),
            E::Dataset { .. } | E::Format { .. } => DatasetError::new_err(msg),
            E::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
                PyFileNotFoundError::new_err(msg)
            }
            E::Io { .. } => PyOSError::new_err(msg),
            E::DType { .. } => DTypeError::new_err(msg),
            E::TooLarge { .. } => Python::attach(|py| match too_large_error(py) {
                Ok(ty) => PyErr::from_type(ty.clone(), msg),
                Err(e) => e,
            }),
            _ => PhotoformError::new_err(msg),
        }
    }
}

/// Converts a core result.
pub fn core<T>(r: photoform::Result<T>) -> PyResult<T> {
    r.map_err(|e| PyErr::from(PyPhotoformError(e)))
}

/// Registers the exception classes on the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("PhotoformError", py.get_type::<PhotoformError>())?;
    m.add("ShapeError", py.get_type::<ShapeError>())?;
    m.add("DTypeError", dtype_error(py)?)?;
    m.add("LightsError", py.get_type::<LightsError>())?;
    m.add("ParameterError", py.get_type::<ParameterError>())?;
    m.add("DatasetError", py.get_type::<DatasetError>())?;
    m.add("TooLargeError", too_large_error(py)?)?;
    Ok(())
}
