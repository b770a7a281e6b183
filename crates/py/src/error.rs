//! Exceptions: one class per kind of core error, all below `PhotoformError`
//! (itself a `ValueError`). Missing files raise `FileNotFoundError`, other
//! I/O problems `OSError`.

// `create_exception!` expands to the type-object boilerplate, which uses unsafe.
#![allow(unsafe_code)]

use pyo3::exceptions::{PyFileNotFoundError, PyMemoryError, PyOSError, PyValueError};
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
    DTypeError,
    PhotoformError,
    "An array has a dtype photoform does not accept (uint8, uint16, float32, float64; bool for masks)."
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

/// `TooLargeError(PhotoformError, MemoryError)`: a request or file over the
/// memory limits (as numpy raises MemoryError for arrays it cannot allocate).
/// Made with `type(...)`, since the exception macro takes one base.
pub fn too_large_error(py: Python<'_>) -> PyResult<&Bound<'_, PyType>> {
    TOO_LARGE
        .get_or_try_init(py, || -> PyResult<Py<PyType>> {
            let bases = PyTuple::new(
                py,
                [
                    py.get_type::<PhotoformError>().into_any(),
                    py.get_type::<PyMemoryError>().into_any(),
                ],
            )?;
            let ns = PyDict::new(py);
            ns.set_item("__module__", "photoform")?;
            ns.set_item(
                "__doc__",
                "A request or file would allocate more than the limits allow \
                 (PHOTOFORM_MAX_MEMORY); a PhotoformError and a MemoryError.",
            )?;
            let ty = py
                .get_type::<PyType>()
                .call1(("TooLargeError", bases, ns))?
                .cast_into::<PyType>()?;
            Ok(ty.unbind())
        })
        .map(|t| t.bind(py))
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
    m.add("DTypeError", py.get_type::<DTypeError>())?;
    m.add("LightsError", py.get_type::<LightsError>())?;
    m.add("ParameterError", py.get_type::<ParameterError>())?;
    m.add("DatasetError", py.get_type::<DatasetError>())?;
    m.add("TooLargeError", too_large_error(py)?)?;
    Ok(())
}
