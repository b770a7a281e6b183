//! Recovery angular error and the statistics colour-constancy papers report.

use crate::error::{Error, Result};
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
