//! The CLI's `ps` as a task: what `photoform.dask.process` runs per dataset.

use pyo3::prelude::*;

/// Runs ``photoform ps ARGS...`` on one dataset, exactly as the command
/// does (the same outputs, ``summary.json`` and ``index.html``), holding
/// the output folder only while it checks and commits the result, so that
/// tasks on several workers can share one output folder.
///
/// Args:
///     argv: the command's arguments without the program name:
///         ``["ps", dataset, "-o", out, *options]``.
///
/// Returns:
///     The text of the dataset's ``summary.json``.
///
/// Raises:
///     PhotoformError: a usage error or the dataset's failure, with the
///         command's message.
#[pyfunction]
pub fn ps_task(py: Python<'_>, argv: Vec<String>) -> PyResult<String> {
    crate::pool::detach(py, || photoform_cli::ps_task(&argv))
        .map_err(|e| crate::error::PhotoformError::new_err(photoform_cli::error_line(None, &e)))
}
