//! Recovery angular error and the statistics colour-constancy papers report.

use super::{EstimateOptions, Estimator};
use crate::error::{Error, Result};
use crate::io::constancy_set::{ConstancySet, read_item};
use ndarray::Array3;
use rayon::prelude::*;
use serde::Serialize;

/// Angle in degrees between an estimated and a true illuminant (any scale).
///
/// # Errors
/// [`Error::Parameter`] if either vector is zero or not finite.
pub fn recovery_error(estimate: [f64; 3], truth: [f64; 3]) -> Result<f64> {
    let n = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let (a, b) = (n(estimate), n(truth));
    if !(a > 0.0 && b > 0.0 && a.is_finite() && b.is_finite()) {
        return Err(Error::parameter(
            "illuminant",
            format!("cannot measure the angle between {estimate:?} and {truth:?}"),
        ));
    }
    let d = (0..3).map(|c| estimate[c] * truth[c]).sum::<f64>() / (a * b);
    Ok(d.clamp(-1.0, 1.0).acos().to_degrees())
}

/// Summary of recovery errors over a dataset (degrees).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AngularStats {
    /// Mean.
    pub mean: f64,
    /// Median (quartiles interpolate linearly, as numpy's default).
    pub median: f64,
    /// Tri-mean `(Q1 + 2 Q2 + Q3) / 4`.
    pub trimean: f64,
    /// Mean of the best `round(n / 4)` (at least 1).
    pub best25: f64,
    /// Mean of the worst `round(n / 4)` (at least 1).
    pub worst25: f64,
    /// Largest.
    pub max: f64,
    /// Number of images.
    pub count: usize,
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    let f = pos - lo as f64;
    sorted[lo] * (1.0 - f) + sorted[hi] * f
}

/// The statistics of a list of errors; `None` if it is empty.
pub fn recovery_stats(errors: &[f64]) -> Option<AngularStats> {
    let mut v: Vec<f64> = errors.iter().copied().filter(|e| e.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let k = ((n as f64 / 4.0).round() as usize).max(1);
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    let (q1, q2, q3) = (quantile(&v, 0.25), quantile(&v, 0.5), quantile(&v, 0.75));
    Some(AngularStats {
        mean: mean(&v),
        median: q2,
        trimean: (q1 + 2.0 * q2 + q3) / 4.0,
        best25: mean(&v[..k]),
        worst25: mean(&v[n - k..]),
        max: v[n - 1],
        count: n,
    })
}

/// One method's results over a dataset.
#[derive(Debug, Clone, Serialize)]
pub struct MethodResult {
    /// The method with its parameters.
    pub method: String,
    /// Statistics of the recovery errors (degrees).
    pub stats: AngularStats,
    /// Per image: name, estimate, error (degrees).
    pub images: Vec<(String, [f64; 3], f64)>,
    /// The images this method could not estimate (unreadable, or no usable
    /// pixel): name and reason. They are not in `stats`.
    pub failures: Vec<(String, String)>,
}

/// One image's name, estimate and error (degrees).
type Measured = (String, [f64; 3], f64);

/// Estimates every image with every estimator and measures against the
/// truth. Images are read once and processed in parallel. An image that
/// cannot be read or estimated is listed in that method's
/// [`MethodResult::failures`] and left out of its statistics; the others
/// are measured.
///
/// # Errors
/// A method that estimates no image at all (naming the first failure).
pub fn evaluate(
    set: &ConstancySet,
    methods: &[Estimator],
    opts: &EstimateOptions,
    srgb: bool,
) -> Result<Vec<MethodResult>> {
    // Options out of their domain are the caller's error, not every
    // image's failure.
    opts.check()?;
    let images: Vec<std::result::Result<Array3<f32>, String>> = set
        .items
        .par_iter()
        .map(|it| read_item(it, srgb).map_err(|e| e.to_string()))
        .collect();
    methods
        .iter()
        .map(|m| {
            let per: Vec<std::result::Result<Measured, (String, String)>> = set
                .items
                .par_iter()
                .zip(images.par_iter())
                .map(|(it, img)| {
                    let fail = |msg: String| (it.name.clone(), msg);
                    let img = img.as_ref().map_err(|e| fail(e.clone()))?;
                    let e = m
                        .estimate(img.view(), opts)
                        .map_err(|err| fail(format!("{}: {err}", it.path.display())))?;
                    let err = recovery_error(e, it.truth)
                        .map_err(|err| fail(format!("{}: {err}", it.path.display())))?;
                    Ok((it.name.clone(), e, err))
                })
                .collect();
            let (ok, failed): (Vec<_>, Vec<_>) = per.into_iter().partition(|r| r.is_ok());
            let images: Vec<Measured> = ok.into_iter().flatten().collect();
            let failures: Vec<(String, String)> =
                failed.into_iter().filter_map(|r| r.err()).collect();
            let errs: Vec<f64> = images.iter().map(|p| p.2).collect();
            let stats = recovery_stats(&errs).ok_or_else(|| {
                let first = failures
                    .first()
                    .map_or_else(|| "no image".to_string(), |(n, e)| format!("{n}: {e}"));
                Error::dataset(
                    &set.path,
                    format!("{}: no image could be estimated ({first})", m.label()),
                )
            })?;
            Ok(MethodResult {
                method: m.label(),
                stats,
                images,
                failures,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_and_stats() {
        assert!((recovery_error([1.0, 0.0, 0.0], [1.0, 1.0, 0.0]).unwrap() - 45.0).abs() < 1e-9);
        assert!(recovery_error([2.0, 2.0, 2.0], [1.0, 1.0, 1.0]).unwrap() < 1e-6);
        assert!(recovery_error([0.0; 3], [1.0; 3]).is_err());
        let s = recovery_stats(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]).unwrap();
        assert!((s.median - 4.5).abs() < 1e-12);
        assert!((s.trimean - (2.75 + 9.0 + 6.25) / 4.0).abs() < 1e-12);
        assert!((s.best25 - 1.5).abs() < 1e-12 && (s.worst25 - 7.5).abs() < 1e-12);
        assert!(recovery_stats(&[]).is_none());
    }
}
