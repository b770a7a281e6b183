//! The `photoform._photoform` extension module: a thin layer that converts
//! numpy arrays, calls the core with the GIL released, and converts back.

mod batch;
mod colour;
mod constancy;
mod convert;
mod error;
mod intrinsic;
mod io;
mod photometric;
mod pool;

/// The most threads `set_num_threads` / `PHOTOFORM_NUM_THREADS` accept.
pub const MAX_THREADS: usize = photoform::limits::MAX_THREADS;

use pyo3::prelude::*;

/// The extension's allocator (every Rust allocation, including the arrays
/// handed to numpy, which numpy frees through it): mimalloc keeps freed
/// memory mapped for a short while (10 ms) and reuses it, so a loop that
/// converts one 4K frame after another writes into warm pages instead of
/// having the kernel fault in and zero 100 MB of fresh ones per call (glibc
/// malloc returns blocks over 32 MB to the system at once). Measured with
/// `benches/compare_colour.py`: float HSV 17.5 ms -> 8.5 ms per 4K frame.
///
/// Built with mimalloc's `no_thp` feature: it does not `madvise` the memory
/// it maps for transparent huge pages (which matters where THP is in
/// `madvise` mode, the common default; `always` gives huge pages anyway).
/// With huge pages, the first call on a new thread (a new mimalloc heap)
/// faulted in and zeroed 2 MiB pages for its outputs: four Python threads
/// calling `photometric_stereo` at once spent a quarter of their time in the
/// kernel's page clearing and took 1.5-3x as long as the same calls in
/// sequence for the first repetitions after an idle moment
/// (`benches/concurrency.py`); with 4 KiB pages only the pages written are
/// faulted in. THP stays on for the rest of the process (numpy included).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Image formation: photometric stereo, integration, colour, constancy.
#[pymodule]
fn _photoform(m: &Bound<'_, PyModule>) -> PyResult<()> {
    error::register(m)?;
    pool::init_from_env()?;
    m.add_function(wrap_pyfunction!(pool::set_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(pool::get_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(batch::ps_task, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<photometric::NormalMap>()?;
    m.add_class::<photometric::Integrability>()?;
    m.add_class::<photometric::Scene>()?;
    m.add_class::<io::Dataset>()?;
    m.add_function(wrap_pyfunction!(photometric::photometric_stereo, m)?)?;
    m.add_function(wrap_pyfunction!(photometric::_canonical_name, m)?)?;
    m.add_function(wrap_pyfunction!(photometric::reject_images, m)?)?;
    m.add_function(wrap_pyfunction!(photometric::calibrate_lights, m)?)?;
    m.add_function(wrap_pyfunction!(photometric::matte_intensities, m)?)?;
    m.add_function(wrap_pyfunction!(photometric::estimate_intensities, m)?)?;
    m.add_function(wrap_pyfunction!(photometric::auto_mask, m)?)?;
    m.add_function(wrap_pyfunction!(photometric::spread_lights, m)?)?;
    m.add_function(wrap_pyfunction!(photometric::render_mirror_sphere, m)?)?;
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
    m.add_function(wrap_pyfunction!(constancy::ffcc_estimate, m)?)?;
    m.add_function(wrap_pyfunction!(constancy::correct, m)?)?;
    m.add_function(wrap_pyfunction!(constancy::recovery_error, m)?)?;
    m.add_function(wrap_pyfunction!(constancy::evaluate, m)?)?;
    // The one list of exported names: everything registered above.
    let mut names: Vec<String> = m
        .dict()
        .keys()
        .iter()
        .map(|k| k.extract::<String>())
        .collect::<PyResult<_>>()?;
    names.retain(|n| !n.starts_with('_') || n == "__version__");
    names.sort();
    m.add("__all__", names)?;
    Ok(())
}
