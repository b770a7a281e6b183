//! Intrinsic images: compose, recolour, decompose, LMSE.

use crate::convert::{Input, View, mask_owned, squeeze_channel};
use crate::error::{ParameterError, core};
use crate::photometric::make_lights;
use ndarray::{Array3, ArrayView3, CowArray, IxDyn};
use numpy::IntoPyArray;
use photoform::intrinsic::{self as ii, RetinexOptions};
use photoform::photometric::{Method, SolveOptions};
use pyo3::prelude::*;

/// `(h, w)` or `(h, w, c)` as a 3-d view.
fn image3<'b>(a: &'b CowArray<'_, f32, IxDyn>, what: &str) -> PyResult<ArrayView3<'b, f32>> {
    core(photoform::samples::image(&a.view(), what))
}

/// New albedo, the replaced colour, the recomposed image.
type Recoloured = (Array3<f32>, [f32; 3], Option<Array3<f32>>);

/// The precision of an input: 8, 16 or 32 (float).
fn bits(v: &View<'_>) -> u8 {
    match v {
        View::U8(_) => 8,
        View::U16(_) => 16,
        _ => 32,
    }
}

fn out_array<'py>(py: Python<'py>, a: Array3<f32>, bits: u8) -> Bound<'py, PyAny> {
    let a = squeeze_channel(a);
    match bits {
        8 => a
            .mapv(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
            .into_pyarray(py)
            .into_any(),
        16 => a
            .mapv(|v| (v.clamp(0.0, 1.0) * 65535.0).round() as u16)
            .into_pyarray(py)
            .into_any(),
        _ => a.into_pyarray(py).into_any(),
    }
}

/// ``albedo * shading`` per channel (a grey shading times an RGB albedo).
///
/// Args:
///     albedo: ``(h, w, 3)`` or ``(h, w)``; uint8 / uint16 (scaled by their
///         maximum), float32 or float64.
///     shading: ``(h, w)``, ``(h, w, 1)`` or the albedo's channels.
///     dtype: output type; default the inputs' precision (the wider integer
///         type if both are integers, float32 if either is float).
///
/// Returns:
///     The image; integer outputs are rounded and clipped to the type's range.
#[pyfunction]
#[pyo3(signature = (albedo, shading, *, dtype = None))]
pub fn compose<'py>(
    py: Python<'py>,
    albedo: &Bound<'py, PyAny>,
    shading: &Bound<'py, PyAny>,
    dtype: Option<&str>,
) -> PyResult<Bound<'py, PyAny>> {
    let (ai, si) = (
        Input::extract(albedo, "albedo")?,
        Input::extract(shading, "shading")?,
    );
    let (av, sv) = (ai.view(), si.view());
    let b = match dtype {
        None if bits(&av) == 32 || bits(&sv) == 32 => 32,
        None => bits(&av).max(bits(&sv)),
        Some("uint8") => 8,
        Some("uint16") => 16,
        Some("float32") => 32,
        Some(d) => {
            // As `correct`: an output type photoform does not write.
            return Err(crate::error::DTypeError::new_err(format!(
                "dtype: {d:?}; expected uint8, uint16 or float32"
            )));
        }
    };
    let out = crate::pool::detach(py, || -> PyResult<Array3<f32>> {
        let (af, sf) = (core(av.floats("albedo"))?, core(sv.floats("shading"))?);
        core(ii::compose(image3(&af, "albedo")?, image3(&sf, "shading")?))
    })?;
    Ok(out_array(py, out, b))
}

/// The material's colour in an albedo image: the most frequent colour
/// inside the mask (default: where the albedo is not black), refined to the
/// mean of the pixels within one 8-bit level of it.
///
/// Returns:
///     RGB in [0, 1] units, float64 ``(3,)``.
#[pyfunction]
#[pyo3(signature = (albedo, *, mask = None))]
pub fn dominant_colour<'py>(
    py: Python<'py>,
    albedo: &Bound<'py, PyAny>,
    mask: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let ai = Input::extract(albedo, "albedo")?;
    let av = ai.view();
    let m = mask.map(|m| mask_owned(m, "mask")).transpose()?;
    let c = crate::pool::detach(py, || -> PyResult<[f32; 3]> {
        let af = core(av.floats("albedo"))?;
        core(ii::dominant_colour(
            image3(&af, "albedo")?,
            m.as_ref().map(|m| m.view()),
        ))
    })?;
    Ok(ndarray::arr1(&c.map(f64::from)).into_pyarray(py).into_any())
}

/// Replaces the material's colour: inside the mask every albedo channel is
/// scaled by ``colour / dominant`` (clamped to [0, 1]).
///
/// Args:
///     albedo: ``(h, w, 3)``, any accepted dtype.
///     colour: the new RGB in [0, 1] units.
///     shading: if given, also returns the recomposed image.
///     mask: the object (default: where the albedo is not black).
///
/// Returns:
///     ``(new_albedo, old_colour)``, or ``(new_albedo, old_colour, image)``
///     with ``shading``; arrays in the albedo's dtype.
#[pyfunction]
#[pyo3(signature = (albedo, colour, *, shading = None, mask = None))]
pub fn recolour<'py>(
    py: Python<'py>,
    albedo: &Bound<'py, PyAny>,
    colour: [f64; 3],
    shading: Option<&Bound<'py, PyAny>>,
    mask: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let ai = Input::extract(albedo, "albedo")?;
    let av = ai.view();
    let si = shading.map(|s| Input::extract(s, "shading")).transpose()?;
    let sv = si.as_ref().map(|s| s.view());
    let m = mask.map(|m| mask_owned(m, "mask")).transpose()?;
    let b = bits(&av);
    let new = colour.map(|v| v as f32);
    let (albedo, old, image) = crate::pool::detach(py, || -> PyResult<Recoloured> {
        let af = core(av.floats("albedo"))?;
        let (a, old) = core(ii::recolour(
            image3(&af, "albedo")?,
            m.as_ref().map(|m| m.view()),
            new,
        ))?;
        let image = match &sv {
            Some(s) => {
                let sf = core(s.floats("shading"))?;
                Some(core(ii::compose(a.view(), image3(&sf, "shading")?))?)
            }
            None => None,
        };
        Ok((a, old, image))
    })?;
    let old = ndarray::arr1(&old.map(f64::from))
        .into_pyarray(py)
        .into_any();
    let a = out_array(py, albedo, b);
    Ok(match image {
        Some(i) => (a, old, out_array(py, i, b)).into_pyobject(py)?.into_any(),
        None => (a, old).into_pyobject(py)?.into_any(),
    })
}

/// Splits images into albedo and shading.
///
/// Args:
///     images: ``retinex``: one image ``(h, w, 3)``; ``weiss`` and ``ps``: a
///         stack ``(n, h, w[, 3])``. Linear intensities, any accepted dtype.
///     method: ``"retinex"`` (Colour Retinex, Grosse et al. 2009),
///         ``"weiss"`` (median of log-derivatives over the stack, Weiss
///         2001) or ``"ps"`` (photometric stereo; needs ``lights``).
///     mask: ``(h, w)``; outside it albedo and shading are 0.
///     grey_threshold, chroma_threshold: Retinex's classification thresholds.
///     log_floor: values at or below it are raised to it before the log.
///     lights, intensities: for ``ps``.
///
/// Returns:
///     ``(albedo, shading)``: albedo float32 ``(h, w, c)``; shading float32
///     ``(h, w)`` (retinex) or ``(n, h, w)``, maximum 1 in the mask (ps: the
///     physical ``max(0, n . l)``).
#[pyfunction]
#[pyo3(signature = (images, method = "retinex", *, mask = None, grey_threshold = None, chroma_threshold = None, log_floor = 1e-4, lights = None, intensities = None))]
#[allow(clippy::too_many_arguments)]
pub fn decompose<'py>(
    py: Python<'py>,
    images: &Bound<'py, PyAny>,
    method: &str,
    mask: Option<&Bound<'py, PyAny>>,
    grey_threshold: Option<f32>,
    chroma_threshold: Option<f32>,
    log_floor: f32,
    lights: Option<&Bound<'py, PyAny>>,
    intensities: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let input = Input::extract(images, "images")?;
    let view = input.view();
    let m = mask.map(|m| mask_owned(m, "mask")).transpose()?;
    let defaults = RetinexOptions::default();
    let opts = RetinexOptions {
        grey_threshold: grey_threshold.unwrap_or(defaults.grey_threshold),
        chroma_threshold: chroma_threshold.unwrap_or(defaults.chroma_threshold),
        log_floor,
    };
    let method: ii::DecompositionMethod = core(method.parse())?;
    let lights = match (method, lights) {
        (ii::DecompositionMethod::PhotometricStereo, Some(l)) => Some(make_lights(l, intensities)?),
        (ii::DecompositionMethod::PhotometricStereo, None) => {
            return Err(ParameterError::new_err("method 'ps' needs lights="));
        }
        _ => None,
    };
    let d = crate::pool::detach(py, || -> PyResult<ii::Decomposition> {
        let f = core(view.floats("images"))?;
        let mv = m.as_ref().map(|m| m.view());
        match (method, &lights) {
            (ii::DecompositionMethod::Retinex, _) => {
                core(ii::retinex(image3(&f, "images")?, mv, &opts))
            }
            (ii::DecompositionMethod::Weiss, _) => core(ii::weiss(
                core(photoform::samples::stack(&f.view(), "images"))?,
                mv,
                log_floor,
            )),
            (_, Some(l)) => {
                let o = SolveOptions {
                    method: Method::Threshold,
                    ..Default::default()
                };
                core(ii::from_photometric_stereo(
                    core(photoform::samples::stack(&f.view(), "images"))?,
                    l,
                    mv,
                    &o,
                ))
            }
            _ => Err(ParameterError::new_err("method 'ps' needs lights=")),
        }
    })?;
    let albedo = d.albedo.into_pyarray(py).into_any();
    let shading = d.shading.into_pyarray(py).into_any();
    Ok((albedo, shading).into_pyobject(py)?.into_any())
}

/// The MIT Intrinsic Images local mean squared error (Grosse et al. 2009).
///
/// Per ``window`` x ``window`` window stepped by ``step`` and per channel,
/// the squared error after the optimal scale ``alpha = sum(c e) / sum(e^2)``
/// (0 if ``sum(e^2) <= 1e-5``), summed and divided by the windows' sum of
/// ``c^2`` under the mask. 0 for a perfect (or rescaled) estimate, 1 for an
/// all-zero one.
///
/// Args:
///     correct, estimate: ``(h, w)`` or ``(h, w, c)``, the same shape.
///     mask: ``(h, w)`` (default: everything).
#[pyfunction]
#[pyo3(
    signature = (correct, estimate, *, mask = None, window = None, step = None),
    text_signature = "(correct, estimate, *, mask=None, window=20, step=10)"
)]
pub fn lmse<'py>(
    py: Python<'py>,
    correct: &Bound<'py, PyAny>,
    estimate: &Bound<'py, PyAny>,
    mask: Option<&Bound<'py, PyAny>>,
    window: Option<&Bound<'py, PyAny>>,
    step: Option<&Bound<'py, PyAny>>,
) -> PyResult<f64> {
    let window = window.map_or(Ok(20), |v| crate::convert::count(v, "window"))?;
    let step = step.map_or(Ok(10), |v| crate::convert::count(v, "step"))?;
    let (ci, ei) = (
        Input::extract(correct, "correct")?,
        Input::extract(estimate, "estimate")?,
    );
    let (cv, ev) = (ci.view(), ei.view());
    let m = mask.map(|m| mask_owned(m, "mask")).transpose()?;
    crate::pool::detach(py, || -> PyResult<f64> {
        let (cf, ef) = (core(cv.floats("correct"))?, core(ev.floats("estimate"))?);
        core(ii::lmse(
            image3(&cf, "correct")?,
            image3(&ef, "estimate")?,
            m.as_ref().map(|m| m.view()),
            window,
            step,
        ))
    })
}
