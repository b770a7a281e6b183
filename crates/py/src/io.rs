//! Datasets from disk.

use crate::error::core;
use crate::photometric::{directions_array, intensities_array};
use ndarray::Axis;
use numpy::IntoPyArray;
use photoform::io::{Layout, LoadOptions, load_dataset as core_load};
use pyo3::prelude::*;
use std::path::PathBuf;

/// A photometric-stereo dataset loaded by :func:`load_dataset`.
#[pyclass(frozen, module = "photoform")]
pub struct Dataset {
    /// Folder name.
    #[pyo3(get)]
    name: String,
    /// Folder path.
    #[pyo3(get)]
    path: String,
    /// Detected or forced layout.
    #[pyo3(get)]
    layout: String,
    /// ``(n, h, w)`` grey or ``(n, h, w, 3)`` RGB float32 linear images.
    #[pyo3(get)]
    images: Py<PyAny>,
    /// ``(n, 3)`` unit light directions (float64).
    #[pyo3(get)]
    lights: Py<PyAny>,
    /// ``(n, 3)`` per-light RGB intensities (float64), or None.
    #[pyo3(get)]
    intensities: Py<PyAny>,
    /// ``(h, w)`` bool mask, or None.
    #[pyo3(get)]
    mask: Py<PyAny>,
    /// Image file names in the order of the images.
    #[pyo3(get)]
    names: Vec<String>,
    /// ``(h, w, 3)`` ground-truth normals (NaN where unknown), or None.
    #[pyo3(get)]
    normals_gt: Py<PyAny>,
    /// Bits per sample of the files (8, 16, 32).
    #[pyo3(get)]
    bits: u8,
}

#[pymethods]
impl Dataset {
    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let shape = self.images.bind(py).getattr("shape")?;
        Ok(format!(
            "Dataset(name={:?}, layout={:?}, images.shape={shape})",
            self.name, self.layout
        ))
    }
}

/// Loads a dataset folder: the generic layout (``lights.txt``), DiLiGenT,
/// the exercise sets (``Name_X_Y.png``) or Yale B — detected, or forced
/// with ``layout``.
///
/// Args:
///     path: the folder.
///     layout: ``"auto"``, ``"generic"``, ``"diligent"``, ``"exercise"`` or ``"yale"``.
///     lights: a lights file (``lights.txt`` format, e.g. from
///         ``calibrate_lights``) for a folder of any layout; its names are
///         matched to the images by name, or else by the number in the name.
///     srgb: decode sRGB to linear (default: values as stored).
///     light_z: z of the exercise layout's light ``[X, Y, z]``.
///     subtract_ambient: Yale B: subtract the ambient image, clip at 0.
///     directx: ground-truth normal maps are y-down.
///
/// Raises:
///     FileNotFoundError, DatasetError, ShapeError, LightsError;
///     ParameterError for an unknown ``layout`` or a ``light_z`` that is not
///     finite and positive.
#[pyfunction]
#[pyo3(signature = (path, layout = "auto", *, lights = None, srgb = false, light_z = 0.5, subtract_ambient = true, directx = false))]
#[allow(clippy::too_many_arguments)]
pub fn load_dataset(
    py: Python<'_>,
    path: PathBuf,
    layout: &str,
    lights: Option<PathBuf>,
    srgb: bool,
    light_z: f64,
    subtract_ambient: bool,
    directx: bool,
) -> PyResult<Dataset> {
    let layout = match layout {
        "auto" => None,
        l => Some(core(l.parse::<Layout>())?),
    };
    let opts = LoadOptions {
        layout,
        lights,
        srgb,
        light_z,
        subtract_ambient,
        directx,
        ..Default::default()
    };
    let (ds, images) = crate::pool::detach(py, || -> PyResult<_> {
        let ds = core(core_load(&path, &opts))?;
        let images = core(ds.images.to_array())?;
        Ok((ds, images))
    })?;
    let images = if images.dim().3 == 1 {
        images.index_axis_move(Axis(3), 0).into_dyn()
    } else {
        images.into_dyn()
    };
    let none = || py.None();
    Ok(Dataset {
        name: ds.name,
        path: ds.path.display().to_string(),
        layout: ds.layout.to_string(),
        images: images.into_pyarray(py).into_any().unbind(),
        lights: directions_array(&ds.lights)
            .into_pyarray(py)
            .into_any()
            .unbind(),
        intensities: intensities_array(&ds.lights)
            .map_or_else(none, |a| a.into_pyarray(py).into_any().unbind()),
        mask: ds
            .mask
            .map_or_else(none, |m| m.into_pyarray(py).into_any().unbind()),
        names: ds.names,
        normals_gt: ds
            .normals_gt
            .map_or_else(none, |n| n.into_pyarray(py).into_any().unbind()),
        bits: ds.bits,
    })
}
