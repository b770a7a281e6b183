//! Colour constancy: estimate, correct, evaluate.

use crate::convert::Input;
use crate::error::core;
use numpy::IntoPyArray;
use photoform::colour::Image;
use photoform::constancy::{
    self as cc, Correction, EstimateOptions, Estimator, Method, OutputType,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Estimates the illuminant colour of a linear RGB image ``(h, w, 3)``.
///
/// Args:
///     image: uint8 / uint16 (scaled by their maximum), float32 or float64.
///     method: ``"grey-world"``, ``"white-patch"``, ``"shades-of-grey"``,
///         ``"general-grey-world"``, ``"grey-edge-1"``, ``"grey-edge-2"``,
///         ``"grey-pixel"`` or ``"ffcc"``.
///     p, sigma, percentile: the method's parameters (defaults: p = 6,
///         sigma = 2, the maximum for White-Patch; grey-pixel: percentile is
///         the percent of grey pixels, 1, and sigma 1).
///     model: ffcc's model file (default: the built-in model).
///     saturation: pixels with any channel at or above it are excluded.
///     black: pixels with every channel at or below it are excluded.
///
/// Returns:
///     The unit RGB illuminant, float64 ``(3,)``.
///
/// Raises:
///     PhotoformError when no pixel is usable; ShapeError, DTypeError, ParameterError.
#[pyfunction]
#[pyo3(signature = (image, method = "grey-world", *, p = None, sigma = None, percentile = None, saturation = 0.95, black = 0.0, model = None))]
#[allow(clippy::too_many_arguments)]
pub fn estimate_illuminant<'py>(
    py: Python<'py>,
    image: &Bound<'py, PyAny>,
    method: &str,
    p: Option<f64>,
    sigma: Option<f64>,
    percentile: Option<f64>,
    saturation: f32,
    black: f32,
    model: Option<std::path::PathBuf>,
) -> PyResult<Bound<'py, PyAny>> {
    let opts = EstimateOptions { saturation, black };
    if method.eq_ignore_ascii_case("ffcc") {
        let e = ffcc_details(py, image, model.as_deref(), opts)?;
        return Ok(ndarray::arr1(&e.rgb).into_pyarray(py).into_any());
    }
    if model.is_some() {
        return Err(crate::error::ParameterError::new_err(format!(
            "model: only method=\"ffcc\" takes a model, method is {method:?}"
        )));
    }
    let m = core(Method::from_parts(method, p, sigma, percentile))?;
    let input = Input::extract(image, "image")?;
    let view = input.view();
    let e = crate::pool::detach(py, || core(cc::estimate_samples(&view, &m, &opts)))?;
    Ok(ndarray::arr1(&e).into_pyarray(py).into_any())
}

fn ffcc_model(path: Option<&std::path::Path>) -> PyResult<std::sync::Arc<cc::ffcc::Model>> {
    core(match path {
        Some(p) => cc::ffcc::Model::read(p).map(std::sync::Arc::new),
        None => cc::ffcc::Model::builtin(),
    })
}

fn ffcc_details(
    py: Python<'_>,
    image: &Bound<'_, PyAny>,
    model: Option<&std::path::Path>,
    opts: EstimateOptions,
) -> PyResult<cc::ffcc::Estimate> {
    let m = ffcc_model(model)?;
    let input = Input::extract(image, "image")?;
    let view = input.view();
    crate::pool::detach(py, || {
        core((|| {
            let f = view.floats("image")?;
            let v = photoform::samples::three(&f.view(), "image", "RGB")?;
            m.estimate(v, &opts)
        })())
    })
}

/// FFCC's estimate with its confidence.
///
/// Args:
///     image: ``(h, w, 3)`` linear RGB, any accepted dtype.
///     model: a model file from ``photoform constancy train`` (default: the
///         built-in model, trained on the Gehler-Shi thumbnails).
///     saturation, black: the pixel rule, as in ``estimate_illuminant``.
///
/// Returns:
///     ``{"illuminant": (3,) unit RGB, "log_chroma": (ln(g/r), ln(g/b)),
///     "covariance": 2x2 (log-chroma units squared), "uncertainty": degrees
///     (one standard deviation along the widest direction)}``.
#[pyfunction]
#[pyo3(signature = (image, model = None, *, saturation = 0.95, black = 0.0))]
pub fn ffcc_estimate<'py>(
    py: Python<'py>,
    image: &Bound<'py, PyAny>,
    model: Option<std::path::PathBuf>,
    saturation: f32,
    black: f32,
) -> PyResult<Bound<'py, PyDict>> {
    let e = ffcc_details(
        py,
        image,
        model.as_deref(),
        EstimateOptions { saturation, black },
    )?;
    let d = PyDict::new(py);
    d.set_item("illuminant", ndarray::arr1(&e.rgb).into_pyarray(py))?;
    d.set_item("log_chroma", e.uv)?;
    d.set_item("covariance", e.covariance)?;
    d.set_item("uncertainty", e.uncertainty)?;
    Ok(d)
}

/// Corrects an image with a von Kries diagonal.
///
/// Args:
///     image: ``(h, w, 3)`` linear RGB, any accepted dtype.
///     illuminant: the estimate (any scale); required for ``form="neutral"``.
///     form: ``"neutral"`` (the illuminant becomes grey of its own BT.709
///         luminance) or ``"exercise"`` (every channel's mean over the image
///         becomes 128/255; the illuminant is not used).
///     clip: clip to [0, 1] (off: float output keeps values above 1).
///     dtype: ``None`` or ``"float32"`` (float32 output), ``"uint8"`` or
///         ``"uint16"`` (rounded, hence clipped); another name is a
///         ``DTypeError``.
#[pyfunction]
#[pyo3(signature = (image, illuminant = None, *, form = "neutral", clip = false, dtype = None))]
pub fn correct<'py>(
    py: Python<'py>,
    image: &Bound<'py, PyAny>,
    illuminant: Option<[f64; 3]>,
    form: &str,
    clip: bool,
    dtype: Option<&str>,
) -> PyResult<Bound<'py, PyAny>> {
    let form: Correction = core(form.parse())?;
    let e = match (illuminant, form) {
        (Some(e), _) => e,
        (None, Correction::TargetMean { .. }) => [1.0, 1.0, 1.0],
        (None, _) => {
            return Err(crate::error::ParameterError::new_err(
                "illuminant: required for form=\"neutral\"",
            ));
        }
    };
    let output = match dtype {
        None => OutputType::F32,
        Some(d) => core(d.parse())?,
    };
    let input = Input::extract(image, "image")?;
    let view = input.view();
    let out = crate::pool::detach(py, || {
        core(cc::correct_samples(&view, e, &form, clip, output))
    })?;
    Ok(match out {
        Image::F32(a) => a.into_pyarray(py).into_any(),
        Image::U8(a) => a.into_pyarray(py).into_any(),
        Image::U16(a) => a.into_pyarray(py).into_any(),
    })
}

/// The recovery angular error in degrees between two illuminants.
#[pyfunction]
pub fn recovery_error(estimate: [f64; 3], truth: [f64; 3]) -> PyResult<f64> {
    core(cc::recovery_error(estimate, truth))
}

/// Evaluates methods on a dataset folder (cc2018 layout, or images plus a
/// CSV of ``file,r,g,b``).
///
/// Args:
///     path: the folder.
///     methods: ``"all"`` (every learning-free method), one name, or a list
///         of names (default parameters) or of ``(name, {"p": ...,
///         "sigma": ..., "percentile": ...})``; ``"ffcc"`` is the FFCC model.
///         A ``("ffcc", {})`` pair is ffcc too (it takes no parameters).
///     saturation: pixels with any channel at or above it are excluded
///         (default 0.95).
///     black: pixels with every channel at or below it are excluded
///         (default 0).
///     srgb: decode the images from sRGB to linear first (default: values
///         as stored).
///     model: ffcc's model file (default: the built-in model); only with
///         ``ffcc`` among the methods.
///
/// Raises:
///     ParameterError: an unknown method or parameter, ``saturation`` /
///         ``black`` out of their domain, or a model without ``ffcc``.
///     DatasetError: the folder is no dataset, or a method estimated no
///         image.
///
/// Returns:
///     A dict ``{label: {"mean", "median", "trimean", "best25", "worst25",
///     "max", "count", "images": [(name, estimate, error), ...],
///     "failures": [(name, reason), ...]}}``: an image a method cannot
///     estimate (unreadable, no usable pixel) is listed in its
///     ``failures`` and left out of its statistics (``count``); a method
///     that estimates no image raises ``DatasetError``.
#[pyfunction]
#[pyo3(signature = (path, methods = None, *, saturation = 0.95, black = 0.0, srgb = false, model = None))]
pub fn evaluate<'py>(
    py: Python<'py>,
    path: std::path::PathBuf,
    methods: Option<&Bound<'py, PyAny>>,
    saturation: f32,
    black: f32,
    srgb: bool,
    model: Option<std::path::PathBuf>,
) -> PyResult<Bound<'py, PyDict>> {
    // The options first: before the model or any image is read.
    let opts = EstimateOptions { saturation, black };
    core(opts.check())?;
    let by_name = |name: &str| -> PyResult<Estimator> {
        if name.eq_ignore_ascii_case("ffcc") {
            core(match &model {
                Some(p) => Estimator::ffcc_file(p),
                None => Estimator::ffcc_builtin(),
            })
        } else {
            Ok(core(name.parse::<Method>())?.into())
        }
    };
    let ms: Vec<Estimator> = match methods {
        None => Method::all().into_iter().map(Estimator::from).collect(),
        Some(m) if m.extract::<String>().is_ok_and(|s| s == "all") => {
            Method::all().into_iter().map(Estimator::from).collect()
        }
        Some(m) if m.extract::<String>().is_ok() => vec![by_name(&m.extract::<String>()?)?],
        Some(m) => {
            // A list, a tuple or any other sequence (not a str: above); a
            // dict or a set would iterate its keys, unordered, and drop
            // the parameters: refused.
            if m.is_instance_of::<PyDict>()
                || m.is_instance_of::<pyo3::types::PySet>()
                || m.is_instance_of::<pyo3::types::PyFrozenSet>()
            {
                return Err(crate::error::ParameterError::new_err(
                    "methods: expected \"all\", a name or a sequence of names and (name, {parameters}) pairs, \
                     not a dict or a set",
                ));
            }
            let items: Vec<Bound<'py, PyAny>> = m
                .try_iter()
                .and_then(|it| it.collect::<PyResult<Vec<_>>>())
                .map_err(|_| {
                    crate::error::ParameterError::new_err(
                        "methods: expected \"all\", a name or a sequence of names",
                    )
                })?;
            let mut out = Vec::new();
            for item in items {
                if let Ok(name) = item.extract::<String>() {
                    out.push(by_name(&name)?);
                } else {
                    let (name, params): (String, Bound<'py, PyDict>) =
                        item.extract().map_err(|_| {
                            crate::error::ParameterError::new_err(format!(
                                "methods: expected a name or a (name, {{parameters}}) pair, got {item}"
                            ))
                        })?;
                    if name.eq_ignore_ascii_case("ffcc") {
                        if !params.is_empty() {
                            return Err(crate::error::ParameterError::new_err(
                                "methods: ffcc takes no parameters (its model holds them)",
                            ));
                        }
                        out.push(by_name(&name)?);
                        continue;
                    }
                    for key in params.keys() {
                        let k: String = key.extract()?;
                        if !["p", "sigma", "percentile"].contains(&k.as_str()) {
                            return Err(crate::error::ParameterError::new_err(format!(
                                "methods: unknown parameter {k:?} of {name}; expected p, sigma or percentile"
                            )));
                        }
                    }
                    let get = |k: &str| -> PyResult<Option<f64>> {
                        Ok(match params.get_item(k)? {
                            Some(v) => Some(v.extract::<f64>()?),
                            None => None,
                        })
                    };
                    out.push(
                        core(Method::from_parts(
                            &name,
                            get("p")?,
                            get("sigma")?,
                            get("percentile")?,
                        ))?
                        .into(),
                    );
                }
            }
            out
        }
    };
    if model.is_some() && !ms.iter().any(|m| matches!(m, Estimator::Ffcc { .. })) {
        return Err(crate::error::ParameterError::new_err(
            "model: only the ffcc method takes a model, and methods has no ffcc",
        ));
    }
    let results = crate::pool::detach(py, || {
        core(cc::load_constancy_set(&path).and_then(|set| cc::evaluate(&set, &ms, &opts, srgb)))
    })?;
    let d = PyDict::new(py);
    for r in results {
        let m = PyDict::new(py);
        let s = r.stats;
        m.set_item("mean", s.mean)?;
        m.set_item("median", s.median)?;
        m.set_item("trimean", s.trimean)?;
        m.set_item("best25", s.best25)?;
        m.set_item("worst25", s.worst25)?;
        m.set_item("max", s.max)?;
        m.set_item("count", s.count)?;
        m.set_item("images", r.images)?;
        m.set_item("failures", r.failures)?;
        d.set_item(r.method, m)?;
    }
    Ok(d)
}
