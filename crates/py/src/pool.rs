//! The worker threads of every call: rayon's global pool, or the pool that
//! `set_num_threads` (or `PHOTOFORM_NUM_THREADS` at import) asked for.
//!
//! One pool serves every call from every Python thread: concurrent calls
//! queue their chunks on the same workers (no per-call pool, no lock held
//! while computing). `set_num_threads` swaps in a new pool for the calls
//! that start after it; calls already running finish on the old one.

use pyo3::prelude::*;
use std::sync::{Arc, RwLock};

/// `None`: rayon's global pool.
static POOL: RwLock<Option<Arc<rayon::ThreadPool>>> = RwLock::new(None);

/// The environment variable read at import.
pub const ENV: &str = "PHOTOFORM_NUM_THREADS";

fn current() -> Option<Arc<rayon::ThreadPool>> {
    POOL.read()
        .map(|p| p.clone())
        .unwrap_or_else(|e| e.into_inner().clone())
}

fn build(n: usize) -> PyResult<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .thread_name(|i| format!("photoform-{i}"))
        .build()
        .map_err(|e| {
            pyo3::exceptions::PyRuntimeError::new_err(format!("cannot start {n} threads: {e}"))
        })
}

fn replace(pool: Option<rayon::ThreadPool>) {
    let mut slot = POOL.write().unwrap_or_else(|e| e.into_inner());
    *slot = pool.map(Arc::new);
}

/// Runs `f` with the GIL released, on photoform's worker threads.
pub fn detach<T: Send>(py: Python<'_>, f: impl FnOnce() -> T + Send) -> T {
    match current() {
        Some(pool) => py.detach(|| pool.install(f)),
        None => py.detach(f),
    }
}

/// Parses a thread count (`what` names its source in errors).
fn parse_count(text: &str, what: &str) -> PyResult<usize> {
    match text.trim().parse::<usize>() {
        Ok(n) if (1..=crate::MAX_THREADS).contains(&n) => Ok(n),
        _ => Err(crate::error::ParameterError::new_err(format!(
            "{what}={text:?}: expected a whole number of threads from 1 to {}",
            crate::MAX_THREADS
        ))),
    }
}

/// Applies `PHOTOFORM_NUM_THREADS` (at import; unset or empty: rayon's
/// default, one thread per core, or `RAYON_NUM_THREADS`).
pub fn init_from_env() -> PyResult<()> {
    match std::env::var(ENV) {
        Ok(v) if !v.trim().is_empty() => {
            let n = parse_count(&v, ENV)?;
            replace(Some(build(n)?));
            Ok(())
        }
        _ => Ok(()),
    }
}

/// Sets the number of worker threads of every photoform call that starts
/// after this one (all Python threads share them). ``None`` returns to the
/// default: one per core (``RAYON_NUM_THREADS`` if set).
///
/// Under Dask's threaded scheduler (the default for dask arrays) each task
/// already runs on its own thread: give photoform the cores
/// (``set_num_threads(os.cpu_count())``, the default) and Dask several
/// threads, or run Dask with one thread per worker; do not multiply the
/// two. ``PHOTOFORM_NUM_THREADS`` sets the same at import.
///
/// Raises:
///     ParameterError: ``n`` is not in 1 to 1024 (as ``--jobs``).
#[pyfunction]
#[pyo3(signature = (n))]
pub fn set_num_threads(n: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
    match n {
        None => {
            replace(None);
            Ok(())
        }
        Some(v) => {
            let k = crate::convert::count(v, "n")?;
            let k = parse_count(&k.to_string(), "n")?;
            replace(Some(build(k)?));
            Ok(())
        }
    }
}

/// The number of worker threads photoform calls use now.
#[pyfunction]
pub fn get_num_threads() -> usize {
    match current() {
        Some(pool) => pool.current_num_threads(),
        None => rayon::current_num_threads(),
    }
}
