//! Photometric stereo, integrability, integration, rendering, evaluation.

use crate::convert::{Input, View, count, intensity_rows, lights_rows, squeeze_channel};
use crate::error::{ParameterError, ShapeError, core};
use ndarray::{Array2, Axis};
use numpy::IntoPyArray;
use photoform::integrate::{
    Camera, Gradients, IntegrateOptions, Intrinsics, depth_from_gradients, depth_from_normals,
};
use photoform::photometric::{
    self as ps, Albedo, ColourMode, Lights, Method, RenderOptions, Robust, Shape, SolveOptions,
};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

/// The result of :func:`photometric_stereo`.
#[pyclass(frozen, module = "photoform")]
pub struct NormalMap {
    /// Albedo, ``(h, w)`` (grey) or ``(h, w, 3)`` (``colour="per-channel"``), NaN where unsolved.
    #[pyo3(get)]
    albedo: Py<PyAny>,
    /// Unit normals ``(h, w, 3)``, x right, y up, z towards the camera; NaN where unsolved.
    #[pyo3(get)]
    normals: Py<PyAny>,
    /// ``(h, w)`` bool: pixel solved.
    #[pyo3(get)]
    mask: Py<PyAny>,
    /// ``(h, w)`` uint16: observations used.
    #[pyo3(get)]
    lights_used: Py<PyAny>,
    /// ``(h, w)`` float32: RMS residual over the observations used.
    #[pyo3(get)]
    residual: Py<PyAny>,
    /// Number of pixels solved.
    #[pyo3(get)]
    pixels_solved: usize,
    /// Pixels inside the input mask that could not be solved.
    #[pyo3(get)]
    pixels_unsolved: usize,
    /// ``lobes`` with ``lobe_profile``: the fitted diffuse profile ``h`` at
    /// ``n·l = j / 8``, ``j = 0..8`` (``h(1) = 1``); ``None`` otherwise.
    #[pyo3(get)]
    diffuse_profile: Option<Vec<f64>>,
}

#[pymethods]
impl NormalMap {
    fn __repr__(&self) -> String {
        format!(
            "NormalMap(pixels_solved={}, pixels_unsolved={})",
            self.pixels_solved, self.pixels_unsolved
        )
    }
}

fn parse<T: std::str::FromStr<Err = photoform::Error>>(s: &str) -> PyResult<T> {
    core(s.parse::<T>())
}

/// The canonical name of a solve method (``kind="method"``) or colour mode
/// (``kind="colour"``) given any of its accepted spellings, for
/// ``photoform.dask`` (which treats some methods apart).
///
/// Raises:
///     ParameterError: an unknown name (listing the accepted ones) or kind.
#[pyfunction]
pub fn _canonical_name(kind: &str, name: &str) -> PyResult<&'static str> {
    match kind {
        "method" => Ok(parse::<Method>(name)?.name()),
        "colour" => Ok(parse::<ColourMode>(name)?.name()),
        _ => Err(ParameterError::new_err(format!(
            "kind: {kind:?}; expected \"method\" or \"colour\""
        ))),
    }
}

/// Builds validated lights from array-likes.
pub fn make_lights(
    lights: &Bound<'_, PyAny>,
    intensities: Option<&Bound<'_, PyAny>>,
) -> PyResult<Lights> {
    let rows = lights_rows(lights)?;
    let mut l = core(Lights::new(&rows))?;
    if let Some(e) = intensities {
        let e = intensity_rows(e)?;
        l = core(l.with_intensities(&e))?;
    }
    Ok(l)
}

/// Recovers albedo and normals from images under known lights.
///
/// Args:
///     images: ``(n, h, w)`` grey or ``(n, h, w, 3)`` RGB, uint8 / uint16
///         (scaled by 255 / 65535), float32 (not copied) or float64; linear.
///     lights: ``(n, 3)`` directions from the surface towards the light
///         (normalised here), x right, y up, z towards the camera.
///     mask: optional ``(h, w)`` bool (or numeric, non-zero inside).
///     method: ``"least-squares"``, ``"shadow-trick"`` or ``"threshold"``.
///     shadow_threshold: ``threshold`` drops observations at or below it.
///     saturation: ``threshold`` drops observations with any channel at or
///         above it; ``None`` keeps them.
///     intensities: optional per-light intensities ``(n,)`` or ``(n, 3)``;
///         the images are divided by them.
///     colour: ``"grey"`` (BT.601 grey) or ``"per-channel"`` (RGB albedo).
///     clip: clip the grey (after the intensity division) at this level;
///         DiLiGenT's official recipe uses ``clip=1.0``. ``None``: no clip.
///     trim_dark, trim_bright: the robust methods' fractions of each pixel's
///         darkest and brightest observations dropped (defaults 0.2, 0.2;
///         ``lobes`` uses ``lobe_bright`` for the bright end).
///     max_iterations, tolerance: the IRLS methods (``cauchy``, ``l1``,
///         ``huber``, ``tukey``).
///     cauchy_c, huber_k, tukey_c: the scales of the Cauchy, Huber and Tukey
///         weights in units of each pixel's robust residual scale (defaults
///         2.385, 1.345, 4.685; ``cauchy_c`` also weights ``lobes``).
///     lobe_starts, lobe_spread: ``lobes``' extra starting normals and the
///         half-angle (radians) of their cone.
///     lobe_propagate: ``lobes``' passes in which every pixel also restarts
///         from its neighbours' normals (default 0: off).
///     lobe_profile: ``lobes``' passes with the object's diffuse profile:
///         one falloff of ``n·l`` shared by every pixel, fitted to the
///         previous pass, then every pixel refined with it (default 1; 0:
///         off; 2 lowers the DiLiGenT five-object average from 7.16 to
///         7.00 at 1.4x the time). Not available per chunk:
///         ``photoform.dask`` runs ``lobes`` with ``lobe_profile=0``.
///     lobe_bright: ``lobes``' fraction of each pixel's brightest
///         observations left out of its start and its fit (default 0.1).
///
/// Methods: ``least-squares``, ``shadow-trick``, ``threshold``, ``trimmed``,
/// ``cauchy``, ``l1``, ``huber``, ``tukey``, ``low-rank``, ``lobes``
/// (non-Lambertian); see the README. :func:`reject_images` picks the
/// images worth solving first.
///
/// Returns:
///     NormalMap with ``albedo``, ``normals``, ``mask``, ``lights_used``, ``residual``.
///
/// Raises:
///     ShapeError, DTypeError, LightsError, ParameterError.
#[pyfunction]
#[pyo3(
    signature = (images, lights, *, mask = None, method = "least-squares", shadow_threshold = 0.0, saturation = Some(1.0), intensities = None, colour = "grey", clip = None, trim_dark = None, trim_bright = None, max_iterations = None, tolerance = None, cauchy_c = None, huber_k = None, tukey_c = None, lobe_starts = None, lobe_spread = None, lobe_propagate = None, lobe_profile = None, lobe_bright = None),
    text_signature = "(images, lights, *, mask=None, method='least-squares', shadow_threshold=0.0, saturation=1.0, intensities=None, colour='grey', clip=None, trim_dark=0.2, trim_bright=0.2, max_iterations=50, tolerance=1e-4, cauchy_c=2.385, huber_k=1.345, tukey_c=4.685, lobe_starts=6, lobe_spread=0.12, lobe_propagate=0, lobe_profile=1, lobe_bright=0.1)"
)]
#[allow(clippy::too_many_arguments)]
pub fn photometric_stereo(
    py: Python<'_>,
    images: &Bound<'_, PyAny>,
    lights: &Bound<'_, PyAny>,
    mask: Option<&Bound<'_, PyAny>>,
    method: &str,
    shadow_threshold: f32,
    saturation: Option<f32>,
    intensities: Option<&Bound<'_, PyAny>>,
    colour: &str,
    clip: Option<f32>,
    trim_dark: Option<f32>,
    trim_bright: Option<f32>,
    max_iterations: Option<&Bound<'_, PyAny>>,
    tolerance: Option<f32>,
    cauchy_c: Option<f32>,
    huber_k: Option<f32>,
    tukey_c: Option<f32>,
    lobe_starts: Option<&Bound<'_, PyAny>>,
    lobe_spread: Option<f32>,
    lobe_propagate: Option<&Bound<'_, PyAny>>,
    lobe_profile: Option<&Bound<'_, PyAny>>,
    lobe_bright: Option<f32>,
) -> PyResult<NormalMap> {
    let d = Robust::default();
    let robust = Robust {
        trim_dark: trim_dark.unwrap_or(d.trim_dark),
        trim_bright: trim_bright.unwrap_or(d.trim_bright),
        max_iterations: max_iterations
            .map_or(Ok(d.max_iterations), |v| count(v, "max_iterations"))?,
        tolerance: tolerance.unwrap_or(d.tolerance),
        cauchy_c: cauchy_c.unwrap_or(d.cauchy_c),
        huber_k: huber_k.unwrap_or(d.huber_k),
        tukey_c: tukey_c.unwrap_or(d.tukey_c),
        lobe_starts: lobe_starts.map_or(Ok(d.lobe_starts), |v| count(v, "lobe_starts"))?,
        lobe_spread: lobe_spread.unwrap_or(d.lobe_spread),
        lobe_propagate: lobe_propagate
            .map_or(Ok(d.lobe_propagate), |v| count(v, "lobe_propagate"))?,
        lobe_profile: lobe_profile.map_or(Ok(d.lobe_profile), |v| count(v, "lobe_profile"))?,
        lobe_bright: lobe_bright.unwrap_or(d.lobe_bright),
    };
    let opts = SolveOptions {
        method: parse::<Method>(method)?,
        shadow_threshold,
        saturation,
        colour: parse::<ColourMode>(colour)?,
        clip,
        robust,
        ..Default::default()
    };
    core(opts.check())?;
    let input = Input::extract(images, "images")?;
    let lights = make_lights(lights, intensities)?;
    let mask_input = mask.map(|m| Input::extract_mask(m, "mask")).transpose()?;
    let view = input.view();
    let mask_view = mask_input.as_ref().map(|m| m.view());
    let out = crate::pool::detach(py, || {
        solve_images(&view, mask_view.as_ref(), &lights, &opts)
    })?;
    Ok(NormalMap {
        albedo: squeeze_channel(out.albedo)
            .into_pyarray(py)
            .into_any()
            .unbind(),
        normals: out.normals.into_pyarray(py).into_any().unbind(),
        mask: out.mask.into_pyarray(py).into_any().unbind(),
        lights_used: out.lights_used.into_pyarray(py).into_any().unbind(),
        residual: out.residual.into_pyarray(py).into_any().unbind(),
        pixels_solved: out.pixels_solved,
        pixels_unsolved: out.pixels_unsolved,
        diffuse_profile: out.diffuse_profile,
    })
}

/// Solves `images` at their stored precision: a C-ordered uint8 or uint16
/// array is read in place, scaled in the solve's chunks (no float copy of
/// the stack; the same bits as the float copy would give); other arrays go
/// through their float view. The images are checked before the mask, as
/// on the float path.
fn solve_images(
    images: &View<'_>,
    mask: Option<&View<'_>>,
    lights: &Lights,
    opts: &SolveOptions,
) -> PyResult<ps::NormalMap> {
    fn stored<T: ps::Sample>(
        a: &ndarray::ArrayViewD<'_, T>,
        mask: Option<&View<'_>>,
        lights: &Lights,
        opts: &SolveOptions,
    ) -> Option<PyResult<ps::NormalMap>> {
        let four = match photoform::samples::stack(a, "images") {
            Ok(v) => v,
            Err(e) => return Some(core(Err(e))),
        };
        let view = ps::StoredView::new(four)?;
        Some(with_mask(mask, |m| {
            ps::solve_stored(&view, lights, m, opts)
        }))
    }
    let done = match images {
        View::U8(a) => stored(a, mask, lights, opts),
        View::U16(a) => stored(a, mask, lights, opts),
        _ => None,
    };
    match done {
        Some(r) => r,
        None => on_stack(images, mask, |stack, mask| {
            ps::solve(stack, lights, mask, opts)
        }),
    }
}

/// Runs `f` on the image stack `(n, h, w, c)` as float32 (converted per the
/// samples rule) and the optional `(h, w)` mask, with the shape errors of
/// both named as the arguments.
fn on_stack<T>(
    images: &View<'_>,
    mask: Option<&View<'_>>,
    f: impl FnOnce(
        ndarray::ArrayView4<'_, f32>,
        Option<ndarray::ArrayView2<'_, bool>>,
    ) -> photoform::Result<T>,
) -> PyResult<T> {
    let floats = core(images.floats("images"))?;
    let stack = core(photoform::samples::stack(&floats.view(), "images"))?;
    with_mask(mask, |m| f(stack, m))
}

/// Runs `f` on the optional mask as an `(h, w)` bool view (numbers `!= 0`),
/// its shape error naming the argument.
fn with_mask<T>(
    mask: Option<&View<'_>>,
    f: impl FnOnce(Option<ndarray::ArrayView2<'_, bool>>) -> photoform::Result<T>,
) -> PyResult<T> {
    let mask_cow = mask.map(|m| m.mask());
    let mask2 = mask_cow
        .as_ref()
        .map(|m| core(photoform::samples::plane(&m.view(), "mask", "(h, w)")))
        .transpose()?;
    core(f(mask2))
}

/// Which images to solve: drops the lights at or behind the surface plane
/// (``z <= min_light_z``) and the images whose lit fraction (any channel
/// above 0, inside the mask) is below ``min_lit_fraction``.
///
/// Args:
///     images: ``(n, h, w)`` or ``(n, h, w, c)`` stack, as for
///         :func:`photometric_stereo`.
///     lights: ``(n, 3)`` directions.
///     mask: optional ``(h, w)`` mask.
///     min_light_z: lights with ``z`` at or below this are dropped
///         (default 0.0; in ``[-1, 1)``).
///     min_lit_fraction: in ``[0, 1]``, default 0.01.
///
/// Returns:
///     ``(kept, dropped)``: the kept indices in order, and ``(index,
///     reason)`` for every dropped image; ``images[kept]`` and
///     ``lights[kept]`` go to :func:`photometric_stereo`.
///
/// Raises:
///     ShapeError (fewer than three images would remain), DTypeError,
///     LightsError, ParameterError.
#[pyfunction]
#[pyo3(signature = (images, lights, *, mask = None, min_light_z = 0.0, min_lit_fraction = 0.01))]
#[allow(clippy::type_complexity)]
pub fn reject_images(
    py: Python<'_>,
    images: &Bound<'_, PyAny>,
    lights: &Bound<'_, PyAny>,
    mask: Option<&Bound<'_, PyAny>>,
    min_light_z: f64,
    min_lit_fraction: f64,
) -> PyResult<(Vec<usize>, Vec<(usize, String)>)> {
    let opts = ps::RejectOptions {
        min_light_z,
        min_lit_fraction,
    };
    core(opts.check())?;
    let input = Input::extract(images, "images")?;
    let lights = make_lights(lights, None)?;
    let mask_input = mask.map(|m| Input::extract_mask(m, "mask")).transpose()?;
    let view = input.view();
    let mask_view = mask_input.as_ref().map(|m| m.view());
    let r = crate::pool::detach(py, || {
        on_stack(&view, mask_view.as_ref(), |stack, mask| {
            ps::reject_images(&stack, &lights, mask, &opts)
        })
    })?;
    Ok((r.kept, r.dropped))
}

/// The result of :func:`integrability`.
#[pyclass(frozen, module = "photoform")]
pub struct Integrability {
    /// ``(h, w)`` float32: ``p = dz/dx = -nx/nz`` (x right); NaN where invalid.
    #[pyo3(get)]
    p: Py<PyAny>,
    /// ``(h, w)`` float32: ``q = dz/dy = -ny/nz`` (y up); NaN where invalid.
    #[pyo3(get)]
    q: Py<PyAny>,
    /// ``(h, w)`` float32: ``(dp/dy - dq/dx)²``; NaN where not computable.
    #[pyo3(get)]
    se: Py<PyAny>,
    /// Pixels with ``se > threshold``.
    #[pyo3(get)]
    outliers: usize,
    /// Pixels where ``se`` was computed.
    #[pyo3(get)]
    evaluated: usize,
    /// The threshold used.
    #[pyo3(get)]
    threshold: f32,
}

#[pymethods]
impl Integrability {
    fn __repr__(&self) -> String {
        format!(
            "Integrability(outliers={}, evaluated={}, threshold={})",
            self.outliers, self.evaluated, self.threshold
        )
    }
}

fn normals_view<'b>(
    a: &'b ndarray::CowArray<'_, f32, ndarray::IxDyn>,
    what: &str,
) -> PyResult<ndarray::ArrayView3<'b, f32>> {
    core(photoform::samples::three(&a.view(), what, ""))
}

/// Gradients ``p = -nx/nz``, ``q = -ny/nz`` and the integrability error
/// ``(dp/dy - dq/dx)²`` (y towards the image top) of a normal map.
///
/// Args:
///     normals: ``(h, w, 3)`` unit normals (float32 or float64).
///     mask: optional ``(h, w)`` mask.
///     threshold: pixels with a squared error above it are outliers.
#[pyfunction]
#[pyo3(signature = (normals, *, mask = None, threshold = 0.005))]
pub fn integrability(
    py: Python<'_>,
    normals: &Bound<'_, PyAny>,
    mask: Option<&Bound<'_, PyAny>>,
    threshold: f32,
) -> PyResult<Integrability> {
    let input = Input::extract(normals, "normals")?;
    let mask_input = mask.map(|m| Input::extract_mask(m, "mask")).transpose()?;
    let view = input.view();
    let mask_view = mask_input.as_ref().map(|m| m.view());
    let (g, res) = crate::pool::detach(py, || -> PyResult<_> {
        let f = core(view.floats("normals"))?;
        let n = normals_view(&f, "normals")?;
        let mask_cow = mask_view.as_ref().map(|m| m.mask());
        let m = mask_cow
            .as_ref()
            .map(|m| core(photoform::samples::plane(&m.view(), "mask", "(h, w)")))
            .transpose()?;
        let g = core(photoform::integrate::gradients_from_normals(n, m))?;
        let res = core(photoform::integrate::integrability(&g, threshold))?;
        Ok((g, res))
    })?;
    Ok(Integrability {
        p: g.p.into_pyarray(py).into_any().unbind(),
        q: g.q.into_pyarray(py).into_any().unbind(),
        se: res.se.into_pyarray(py).into_any().unbind(),
        outliers: res.outliers,
        evaluated: res.evaluated,
        threshold: res.threshold,
    })
}

/// Integrates a normal map ``(h, w, 3)`` or gradients ``(p, q)`` into a
/// depth map ``(h, w)`` float32, NaN outside the mask.
///
/// Orthographic (default): height towards the camera in pixel units times
/// ``pixel_pitch``, zero mean. Perspective (``intrinsics=(fx, fy, cx, cy)``,
/// normals only): depth along the optical axis, up to scale (geometric mean 1).
///
/// Args:
///     data: normals ``(h, w, 3)``, or a tuple ``(p, q)`` of ``(h, w)``
///         gradients (``p = dz/dx``, ``q = dz/dy`` with y up).
///     method: ``"column"``, ``"row"``, ``"average"``, ``"frankot-chellappa"``,
///         ``"poisson"``, ``"masked"`` or ``"discontinuity"``.
///     mask: optional ``(h, w)`` mask.
///     pixel_pitch: orthographic pixel size in depth units.
///     intrinsics: ``(fx, fy, cx, cy)`` for a perspective camera.
///     k: sharpness of the discontinuity method's weights.
#[pyfunction]
#[pyo3(signature = (data, *, method = "average", mask = None, pixel_pitch = 1.0, intrinsics = None, k = 2.0))]
pub fn integrate<'py>(
    py: Python<'py>,
    data: &Bound<'py, PyAny>,
    method: &str,
    mask: Option<&Bound<'py, PyAny>>,
    pixel_pitch: f64,
    intrinsics: Option<(f64, f64, f64, f64)>,
    k: f64,
) -> PyResult<Bound<'py, PyAny>> {
    let camera = match intrinsics {
        Some((fx, fy, cx, cy)) => Camera::Perspective(core(Intrinsics::from_matrix([
            [fx, 0.0, cx],
            [0.0, fy, cy],
            [0.0, 0.0, 1.0],
        ]))?),
        None => Camera::Orthographic { pixel_pitch },
    };
    let opts = IntegrateOptions {
        method: parse(method)?,
        camera,
        k,
        ..Default::default()
    };
    let mask = mask
        .map(|m| crate::convert::mask_owned(m, "mask"))
        .transpose()?;
    let depth = if let Ok(t) = data.cast::<PyTuple>() {
        if t.len() != 2 {
            return Err(ShapeError::new_err(format!(
                "data: expected normals (h, w, 3) or a tuple (p, q), got a tuple of {}",
                t.len()
            )));
        }
        let grad = |i: usize, what: &str| -> PyResult<Array2<f32>> {
            let item = t.get_item(i)?;
            let input = Input::extract(&item, what)?;
            let v = input.view();
            let f = core(v.floats(what))?;
            core(photoform::samples::non_empty(f.shape(), what, "(h, w)"))?;
            Ok(core(photoform::samples::plane(&f.view(), what, "(h, w)"))?.to_owned())
        };
        let g = core(Gradients::new(grad(0, "p")?, grad(1, "q")?))?;
        crate::pool::detach(py, || {
            core(depth_from_gradients(
                &g,
                mask.as_ref().map(|m| m.view()),
                &opts,
            ))
        })?
    } else {
        let input = Input::extract(data, "normals")?;
        let v = input.view();
        crate::pool::detach(py, || -> PyResult<Array2<f32>> {
            let f = core(v.floats("normals"))?;
            let n = normals_view(&f, "normals")?;
            Ok(core(depth_from_normals(
                n,
                mask.as_ref().map(|m| m.view()),
                &opts,
            ))?
            .depth)
        })?
    };
    Ok(depth.into_pyarray(py).into_any())
}

/// Per-pixel angle in degrees between two normal maps ``(h, w, 3)``
/// (normalised here), NaN outside ``mask`` and where either is invalid.
#[pyfunction]
#[pyo3(signature = (normals, normals_gt, mask = None))]
pub fn angular_error<'py>(
    py: Python<'py>,
    normals: &Bound<'py, PyAny>,
    normals_gt: &Bound<'py, PyAny>,
    mask: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let a = Input::extract(normals, "normals")?;
    let b = Input::extract(normals_gt, "normals_gt")?;
    let mask_input = mask.map(|m| Input::extract_mask(m, "mask")).transpose()?;
    let (va, vb) = (a.view(), b.view());
    let mask_view = mask_input.as_ref().map(|m| m.view());
    let e = crate::pool::detach(py, || -> PyResult<Array2<f32>> {
        let (fa, fb) = (core(va.floats("normals"))?, core(vb.floats("normals_gt"))?);
        let mask_cow = mask_view.as_ref().map(|m| m.mask());
        let m = mask_cow
            .as_ref()
            .map(|m| core(photoform::samples::plane(&m.view(), "mask", "(h, w)")))
            .transpose()?;
        core(ps::angular_error(
            normals_view(&fa, "normals")?,
            normals_view(&fb, "normals_gt")?,
            m,
        ))
    })?;
    Ok(e.into_pyarray(py).into_any())
}

/// Statistics of an error map over its finite values: a dict with
/// ``mean``, ``median``, ``p90``, ``max`` and ``count``.
///
/// Raises:
///     PhotoformError if no value is finite.
#[pyfunction]
pub fn error_stats<'py>(
    py: Python<'py>,
    errors: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    let input = Input::extract(errors, "errors")?;
    let v = input.view();
    let f = core(v.floats("errors"))?;
    let s = ps::error_stats(f.iter())
        .ok_or_else(|| crate::error::PhotoformError::new_err("errors: no finite value"))?;
    let d = PyDict::new(py);
    d.set_item("mean", s.mean)?;
    d.set_item("median", s.median)?;
    d.set_item("p90", s.p90)?;
    d.set_item("max", s.max)?;
    d.set_item("count", s.count)?;
    Ok(d)
}

/// A rendered scene: images and the ground truth.
#[pyclass(frozen, module = "photoform")]
pub struct Scene {
    /// ``(n, h, w)`` grey or ``(n, h, w, 3)`` RGB float32 images.
    #[pyo3(get)]
    images: Py<PyAny>,
    /// ``(h, w, 3)`` unit normals, NaN outside the mask.
    #[pyo3(get)]
    normals: Py<PyAny>,
    /// ``(h, w)`` height in pixels, NaN outside the mask.
    #[pyo3(get)]
    depth: Py<PyAny>,
    /// ``(h, w)`` bool object mask.
    #[pyo3(get)]
    mask: Py<PyAny>,
    /// ``(h, w)`` or ``(h, w, 3)`` albedo.
    #[pyo3(get)]
    albedo: Py<PyAny>,
    /// ``(n, 3)`` unit light directions (float64).
    #[pyo3(get)]
    lights: Py<PyAny>,
}

#[pymethods]
impl Scene {
    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let shape = self.images.bind(py).getattr("shape")?;
        Ok(format!("Scene(images.shape={shape})"))
    }
}

fn parse_size(size: &Bound<'_, PyAny>) -> PyResult<(usize, usize)> {
    if let Ok((h, w)) = size.extract::<(Bound<'_, PyAny>, Bound<'_, PyAny>)>() {
        return Ok((count(&h, "size")?, count(&w, "size")?));
    }
    // One int (or numpy integer) for a square; `count` words the refusal
    // of anything else (a TypeError for a float or a bool, as for the
    // other counts).
    let s = count(size, "size").map_err(|e| {
        if e.is_instance_of::<pyo3::exceptions::PyTypeError>(size.py()) {
            pyo3::exceptions::PyTypeError::new_err(format!(
                "size: expected an int or a (height, width) pair of ints, got {}",
                size.get_type()
                    .name()
                    .map(|n| n.to_string())
                    .unwrap_or_default()
            ))
        } else {
            e
        }
    })?;
    Ok((s, s))
}

fn parse_albedo(albedo: &Bound<'_, PyAny>) -> PyResult<Albedo> {
    if let Ok(s) = albedo.extract::<String>() {
        return core(s.parse::<Albedo>());
    }
    if let Ok(v) = albedo.extract::<f32>() {
        return Ok(Albedo::Constant(v));
    }
    if let Ok((r, g, b)) = albedo.extract::<(f32, f32, f32)>() {
        return Ok(Albedo::Rgb([r, g, b]));
    }
    Err(ParameterError::new_err(
        "albedo: expected a number, (r, g, b) or \"checker\"",
    ))
}

/// Renders a Lambertian scene with attached (and optionally cast) shadows.
///
/// Args:
///     shape: ``"sphere"`` or ``"bumps"``.
///     lights: ``(n, 3)`` directions; default: ``n_lights`` on a ring at
///         ``elevation`` degrees plus one frontal light.
///     size: ``int`` or ``(height, width)``.
///     albedo: a grey value, ``(r, g, b)`` or ``"checker"``.
///     cast_shadows, noise, seed, bits: see the Rust ``RenderOptions``;
///         ``bits`` is ``None``, 8 or 16.
///     intensities: optional per-light intensities multiplying the images.
///     specular, shininess: a white Blinn-Phong lobe in the reflectance:
///         images ``(albedo + specular * (n . h) ** shininess) * (n . l)``
///         (0: Lambertian).
#[pyfunction]
#[pyo3(
    signature = (shape = "sphere", *, lights = None, n_lights = None, elevation = 45.0, size = None, albedo = None, cast_shadows = false, noise = 0.0, seed = None, bits = None, intensities = None, specular = 0.0, shininess = 50.0),
    text_signature = "(shape='sphere', *, lights=None, n_lights=12, elevation=45.0, size=None, albedo=None, cast_shadows=False, noise=0.0, seed=1, bits=None, intensities=None, specular=0.0, shininess=50.0)"
)]
#[allow(clippy::too_many_arguments)]
pub fn render(
    py: Python<'_>,
    shape: &str,
    lights: Option<&Bound<'_, PyAny>>,
    n_lights: Option<&Bound<'_, PyAny>>,
    elevation: f64,
    size: Option<&Bound<'_, PyAny>>,
    albedo: Option<&Bound<'_, PyAny>>,
    cast_shadows: bool,
    noise: f32,
    seed: Option<&Bound<'_, PyAny>>,
    bits: Option<&Bound<'_, PyAny>>,
    intensities: Option<&Bound<'_, PyAny>>,
    specular: f32,
    shininess: f32,
) -> PyResult<Scene> {
    let n_lights = n_lights.map_or(Ok(12), |v| count(v, "n_lights"))?;
    // Any u64 (a count's i64 range and beyond); bools and floats refused
    // as for every count.
    let seed = match seed {
        None => 1,
        Some(v) => match count(v, "seed") {
            Ok(s) => s as u64,
            // A count's range is i64; above it, any int (or numpy
            // integer) to 2**64 - 1. `count` already refused bools and
            // non-integers (its TypeError stands for those).
            Err(e) if e.is_instance_of::<pyo3::exceptions::PyTypeError>(v.py()) => return Err(e),
            Err(e) => match v.call_method0("__index__").and_then(|i| i.extract::<u64>()) {
                Ok(s) => s,
                Err(_) => return Err(e),
            },
        },
    };
    let bits = bits
        .map(|b| {
            let b = count(b, "bits")?;
            u8::try_from(b)
                .map_err(|_| ParameterError::new_err(format!("bits: {b}; expected 8 or 16")))
        })
        .transpose()?;
    let lights = match lights {
        Some(l) => make_lights(l, intensities)?,
        None => {
            let mut l = core(ps::ring_lights(n_lights, elevation, true))?;
            if let Some(e) = intensities {
                l = core(l.with_intensities(&intensity_rows(e)?))?;
            }
            l
        }
    };
    let (height, width) = match size {
        Some(s) => parse_size(s)?,
        None => (128, 128),
    };
    let opts = RenderOptions {
        height,
        width,
        shape: core(Shape::from_name(shape))?,
        albedo: match albedo {
            Some(a) => parse_albedo(a)?,
            None => Albedo::Constant(0.8),
        },
        cast_shadows,
        noise,
        seed,
        bits,
        specular,
        shininess,
    };
    let s = crate::pool::detach(py, || core(ps::render(&lights, &opts)))?;
    let images = if s.images.dim().3 == 1 {
        s.images.index_axis_move(Axis(3), 0).into_dyn()
    } else {
        s.images.into_dyn()
    };
    Ok(Scene {
        images: images.into_pyarray(py).into_any().unbind(),
        normals: s.normals.into_pyarray(py).into_any().unbind(),
        depth: s.depth.into_pyarray(py).into_any().unbind(),
        mask: s.mask.into_pyarray(py).into_any().unbind(),
        albedo: squeeze_channel(s.albedo)
            .into_pyarray(py)
            .into_any()
            .unbind(),
        lights: directions_array(&s.lights)
            .into_pyarray(py)
            .into_any()
            .unbind(),
    })
}

/// `(n, 3)` intensities of validated lights (float64, as read), if any.
pub fn intensities_array(l: &Lights) -> Option<Array2<f64>> {
    l.intensities()
        .map(|e| Array2::from_shape_fn((e.len(), 3), |(i, j)| e[i][j]))
}

/// `(n, 3)` unit directions as float64.
pub fn directions_array(l: &Lights) -> Array2<f64> {
    let d = l.directions();
    Array2::from_shape_fn((d.len(), 3), |(i, j)| d[i][j])
}

/// Light directions from a mirror (chrome) sphere: its outline fitted to
/// the mask (centre and radius), the highlight of each image located to
/// sub-pixel precision (the heaviest blob of the smoothed image, so a
/// saturated highlight and stray bright pixels are handled), and the
/// sphere's normal ``n`` there reflected: ``l = 2 (n . v) n - v`` with
/// ``v = (0, 0, 1)``.
///
/// Args:
///     images: ``(n, h, w)`` or ``(n, h, w, 3)`` sphere images, one per light.
///     mask: ``(h, w)`` the sphere's mask (a filled disc; it may be cut by
///         the image border).
///
/// Returns:
///     a dict: ``directions`` ``(n, 3)`` float64 unit vectors (x right, y up,
///     z towards the camera); ``centre`` ``(column, row)`` and ``radius`` in
///     pixels (pixel centres at integers, row 0 at the top); ``highlights``
///     ``(n, 2)`` ``(column, row)`` of each image's highlight.
///
/// Raises:
///     ParameterError (the mask is not a disc; an image shows no
///     highlight, naming its index), ShapeError, DTypeError.
#[pyfunction]
pub fn calibrate_lights<'py>(
    py: Python<'py>,
    images: &Bound<'py, PyAny>,
    mask: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    let input = Input::extract(images, "images")?;
    let mask_input = Input::extract_mask(mask, "mask")?;
    let view = input.view();
    let mask_view = mask_input.view();
    let cal = crate::pool::detach(py, || {
        on_stack(&view, Some(&mask_view), |stack, mask| {
            ps::calibrate_mirror_sphere(stack, mask.expect("mask given"))
        })
    })?;
    let n = cal.directions.len();
    let dirs = Array2::from_shape_fn((n, 3), |(k, i)| cal.directions[k][i]);
    let hl = Array2::from_shape_fn((n, 2), |(k, i)| {
        if i == 0 {
            cal.highlights[k].x
        } else {
            cal.highlights[k].y
        }
    });
    let d = PyDict::new(py);
    d.set_item("directions", dirs.into_pyarray(py))?;
    d.set_item("centre", (cal.circle.cx, cal.circle.cy))?;
    d.set_item("radius", cal.circle.radius)?;
    d.set_item("highlights", hl.into_pyarray(py))?;
    Ok(d)
}

/// Relative light intensities from a matte (Lambertian) sphere or plane
/// under lights of known direction: per image the least-squares scale of
/// ``max(0, n . l)`` over the lit (``n . l >= 0.1``), unclipped (``< 0.99``)
/// pixels of the mask, normalised to a mean of 1 per channel.
///
/// Args:
///     images: ``(n, h, w)`` or ``(n, h, w, 3)``, linear.
///     mask: ``(h, w)`` the target's mask.
///     directions: ``(n, 3)`` light directions (e.g. from
///         :func:`calibrate_lights`).
///     shape: ``"sphere"`` (normals from the mask's fitted outline) or
///         ``"plane"`` (facing the camera).
///
/// Returns:
///     ``(n, 3)`` float64 intensities (grey input: three equal columns).
///
/// Raises:
///     ParameterError, ShapeError, LightsError, DTypeError.
#[pyfunction]
#[pyo3(signature = (images, mask, directions, *, shape = "sphere"))]
pub fn matte_intensities<'py>(
    py: Python<'py>,
    images: &Bound<'py, PyAny>,
    mask: &Bound<'py, PyAny>,
    directions: &Bound<'py, PyAny>,
    shape: &str,
) -> PyResult<Bound<'py, numpy::PyArray2<f64>>> {
    let shape = match shape {
        "sphere" => ps::MatteShape::Sphere,
        "plane" => ps::MatteShape::Plane,
        s => {
            return Err(ParameterError::new_err(format!(
                "shape {s:?}: expected \"sphere\" or \"plane\""
            )));
        }
    };
    // Validated and normalised by the core (any count and geometry).
    let dirs = lights_rows(directions)?;
    let input = Input::extract(images, "images")?;
    let mask_input = Input::extract_mask(mask, "mask")?;
    let view = input.view();
    let mask_view = mask_input.view();
    let e = crate::pool::detach(py, || {
        on_stack(&view, Some(&mask_view), |stack, mask| {
            ps::matte_intensities(stack, mask.expect("mask given"), &dirs, shape)
        })
    })?;
    let n = e.len();
    Ok(Array2::from_shape_fn((n, 3), |(k, c)| e[k][c]).into_pyarray(py))
}

/// Renders a mirror (chrome) sphere under each light in turn, for testing
/// :func:`calibrate_lights` on known lights: disc lights of
/// ``light_radius_deg`` reflected at ``brightness`` (above 1 they saturate)
/// over a dim environment, ``supersample`` x ``supersample`` sub-pixels.
///
/// Args:
///     lights: ``(n, 3)`` directions.
///     size: ``(h, w)``, default ``(256, 256)``.
///     centre: ``(column, row)`` of the sphere; default the image centre.
///     radius: pixels.
///
/// Returns:
///     ``(images, mask)``: ``(n, h, w)`` float32 and the ``(h, w)`` mask.
///
/// Raises:
///     ParameterError, LightsError.
#[pyfunction]
#[pyo3(
    signature = (lights, *, size = None, centre = None, radius = 100.0, light_radius_deg = 1.0, brightness = 4.0, ambient = 0.05, supersample = None),
    text_signature = "(lights, *, size=None, centre=None, radius=100.0, light_radius_deg=1.0, brightness=4.0, ambient=0.05, supersample=4)"
)]
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
pub fn render_mirror_sphere<'py>(
    py: Python<'py>,
    lights: &Bound<'py, PyAny>,
    size: Option<Bound<'py, PyAny>>,
    centre: Option<(f64, f64)>,
    radius: f64,
    light_radius_deg: f64,
    brightness: f32,
    ambient: f32,
    supersample: Option<Bound<'py, PyAny>>,
) -> PyResult<(Py<PyAny>, Py<PyAny>)> {
    let lights = make_lights(lights, None)?;
    let (height, width) = match size {
        Some(s) => parse_size(&s)?,
        None => (256, 256),
    };
    let supersample = match supersample {
        Some(v) => crate::convert::count(&v, "supersample")?,
        None => 4,
    };
    let opts = ps::MirrorSphereOptions {
        height,
        width,
        centre,
        radius,
        light_radius_deg,
        brightness,
        ambient,
        supersample,
    };
    let (images, mask) =
        crate::pool::detach(py, || core(ps::render_mirror_sphere(&lights, &opts)))?;
    let images = images.index_axis_move(Axis(3), 0);
    Ok((
        images.into_pyarray(py).into_any().unbind(),
        mask.into_pyarray(py).into_any().unbind(),
    ))
}

/// Semi-calibrated photometric stereo: each light's relative intensity from
/// the images when only the directions are known (Cho et al. 2018: the
/// linear solution from the pixels lit in every image, then alternating
/// least squares over every pixel with shadows and clipping left out).
///
/// Args:
///     images: ``(n, h, w)`` or ``(n, h, w, 3)``, linear, not divided by
///         any intensity.
///     lights: ``(n, 3)`` directions.
///     mask: optional ``(h, w)``.
///
/// Returns:
///     ``(n, 3)`` float64 intensities, mean 1 per channel (grey input: three
///     equal columns); pass them as ``intensities=`` to
///     :func:`photometric_stereo`.
///
/// Raises:
///     ParameterError (too few usable pixels, an image with none), ShapeError,
///     LightsError, DTypeError.
#[pyfunction]
#[pyo3(signature = (images, lights, *, mask = None))]
pub fn estimate_intensities<'py>(
    py: Python<'py>,
    images: &Bound<'py, PyAny>,
    lights: &Bound<'py, PyAny>,
    mask: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, numpy::PyArray2<f64>>> {
    let lights = make_lights(lights, None)?;
    let input = Input::extract(images, "images")?;
    let mask_input = mask.map(|m| Input::extract_mask(m, "mask")).transpose()?;
    let view = input.view();
    let mask_view = mask_input.as_ref().map(|m| m.view());
    let e = crate::pool::detach(py, || {
        on_stack(&view, mask_view.as_ref(), |stack, mask| {
            ps::estimate_intensities(&stack, &lights, mask)
        })
    })?;
    let n = e.len();
    Ok(Array2::from_shape_fn((n, 3), |(k, c)| e[k][c]).into_pyarray(py))
}

/// The automatic object mask of a stack without one (as ``ps --mask auto``):
/// the per-pixel maximum over the images, a threshold at half of Otsu's
/// split of those maxima (at least 2 % of their 99.5th percentile), the
/// 8-connected components of at least 10 % of the largest one's area, holes
/// filled.
///
/// Args:
///     images: ``(n, h, w)`` or ``(n, h, w, 3)``.
///
/// Returns:
///     ``(mask, level)``: the ``(h, w)`` bool mask and the threshold used.
///
/// Raises:
///     ParameterError (black images: nothing to find), DTypeError. Images
///     whose per-pixel maxima are the same everywhere (an object filling
///     the frame) give a mask of the whole frame.
#[pyfunction]
pub fn auto_mask(py: Python<'_>, images: &Bound<'_, PyAny>) -> PyResult<(Py<PyAny>, f32)> {
    let input = Input::extract(images, "images")?;
    let view = input.view();
    let (mask, level) = crate::pool::detach(py, || {
        on_stack(&view, None, |stack, _| ps::auto_mask(&stack))
    })?;
    Ok((mask.into_pyarray(py).into_any().unbind(), level))
}

/// ``n`` of the lights spread evenly over their directions (as
/// ``ps --spread``): farthest-point sampling, the light nearest the mean
/// direction first, then each time the one farthest in angle from those
/// chosen (ties to the lower index).
///
/// Args:
///     lights: ``(m, 3)`` directions.
///     n: how many to choose, 3 to ``m``.
///
/// Returns:
///     the chosen indices, in the order chosen: ``images[idx]``,
///     ``lights[idx]``.
///
/// Raises:
///     LightsError.
#[pyfunction]
pub fn spread_lights(lights: &Bound<'_, PyAny>, n: &Bound<'_, PyAny>) -> PyResult<Vec<usize>> {
    let n = count(n, "n")?;
    let lights = make_lights(lights, None)?;
    core(lights.spread(n))
}
