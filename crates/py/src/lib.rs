//! The `photoform._photoform` extension module: a thin layer that converts
//! numpy arrays, calls the core with the GIL released, and converts back.

mod colour;
mod constancy;
mod convert;
mod error;
mod intrinsic;
mod io;
mod photometric;

use pyo3::prelude::*;

/// Image formation: photometric stereo, integration, colour, constancy.
#[pymodule]
fn _photoform(m: &Bound<'_, PyModule>) -> PyResult<()> {
    error::register(m)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<photometric::NormalMap>()?;
    m.add_class::<photometric::Integrability>()?;
    m.add_class::<photometric::Scene>()?;
    m.add_class::<io::Dataset>()?;
    m.add_function(wrap_pyfunction!(photometric::photometric_stereo, m)?)?;
    m.add_function(wrap_pyfunction!(photometric::integrability, m)?)?;
    m.add_function(wrap_pyfunction!(photometric::integrate, m)?)?;
    m.add_function(wrap_pyfunction!(photometric::angular_error, m)?)?;
    m.add_function(wrap_pyfunction!(photometric::error_stats, m)?)?;
    m.add_function(wrap_pyfunction!(photometric::render, m)?)?;
    m.add_function(wrap_pyfunction!(io::load_dataset, m)?)?;
    m.add_function(wrap_pyfunction!(colour::convert, m)?)?;
    m.add_function(wrap_pyfunction!(intrinsic::compose, m)?)?;
    m.add_function(wrap_pyfunction!(intrinsic::dominant_colour, m)?)?;
    m.add_function(wrap_pyfunction!(intrinsic::recolour, m)?)?;
    m.add_function(wrap_pyfunction!(intrinsic::decompose, m)?)?;
    m.add_function(wrap_pyfunction!(intrinsic::lmse, m)?)?;
    m.add_function(wrap_pyfunction!(constancy::estimate_illuminant, m)?)?;
    m.add_function(wrap_pyfunction!(constancy::correct, m)?)?;
    m.add_function(wrap_pyfunction!(constancy::recovery_error, m)?)?;
    m.add_function(wrap_pyfunction!(constancy::evaluate, m)?)?;
    Ok(())
}
