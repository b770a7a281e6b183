//! Angular error against ground-truth normals.

use crate::error::Result;
use ndarray::{Array2, ArrayView2, ArrayView3};
use serde::Serialize;

/// Per-pixel angle in degrees between `normals` and `normals_gt` (both
/// `(h, w, 3)`, normalised here), `acos(clamp(n · n_gt, -1, 1))`. NaN outside
/// `mask` and wherever either normal is not finite or zero.
///
/// # Errors
/// [`Error::Shape`] if the shapes differ or are not `(h, w, 3)`.
///
/// # Examples
/// ```
/// use photoform::photometric::angular_error;
/// use ndarray::Array3;
/// let a = Array3::from_shape_fn((1, 1, 3), |(_, _, c)| [0.0f32, 0.0, 1.0][c]);
/// let b = Array3::from_shape_fn((1, 1, 3), |(_, _, c)| [1.0f32, 0.0, 1.0][c]);
/// let e = angular_error(a.view(), b.view(), None).unwrap();
/// assert!((e[[0, 0]] - 45.0).abs() < 1e-4);
/// ```
pub fn angular_error(
    normals: ArrayView3<'_, f32>,
    normals_gt: ArrayView3<'_, f32>,
    mask: Option<ArrayView2<'_, bool>>,
) -> Result<Array2<f32>> {
    let (h, w) = crate::check::vectors(&normals, "normals")?;
    crate::check::same_shape(
        normals.shape(),
        normals_gt.shape(),
        "normals_gt",
        "the normals'",
    )?;
    crate::check::mask(mask.as_ref(), h, w, "the normals'")?;
    Ok(Array2::from_shape_fn((h, w), |(r, col)| {
        if mask.as_ref().is_some_and(|m| !m[[r, col]]) {
            return f32::NAN;
        }
        let a = [
            normals[[r, col, 0]],
            normals[[r, col, 1]],
            normals[[r, col, 2]],
        ]
        .map(f64::from);
        let b = [
            normals_gt[[r, col, 0]],
            normals_gt[[r, col, 1]],
            normals_gt[[r, col, 2]],
        ]
        .map(f64::from);
        let na = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
        let nb = (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
        if !(na > 0.0 && nb > 0.0 && na.is_finite() && nb.is_finite()) {
            return f32::NAN;
        }
        let d = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) / (na * nb);
        d.clamp(-1.0, 1.0).acos().to_degrees() as f32
    }))
}

/// Per-pixel angle in degrees as benchmarks score it (DiLiGenT's official
/// evaluation): like [`angular_error`], but every pixel inside `mask`
/// counts: where the ground truth or the estimate is zero-length or not
/// finite (an unknown truth, an unsolved pixel) the error is 90 degrees, the
/// angle the official `acos(n · n_gt)` gives a zero vector. NaN outside
/// `mask` only.
///
/// # Errors
/// [`Error::Shape`] if the shapes differ or are not `(h, w, 3)`.
pub fn benchmark_error(
    normals: ArrayView3<'_, f32>,
    normals_gt: ArrayView3<'_, f32>,
    mask: Option<ArrayView2<'_, bool>>,
) -> Result<Array2<f32>> {
    let mut e = angular_error(normals, normals_gt, mask)?;
    for ((r, c), v) in e.indexed_iter_mut() {
        if v.is_nan() && mask.as_ref().is_none_or(|m| m[[r, c]]) {
            *v = 90.0;
        }
    }
    Ok(e)
}

/// Summary statistics of an error map.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorStats {
    /// Mean.
    pub mean: f64,
    /// Median (mean of the two middle values for an even count).
    pub median: f64,
    /// 90th percentile (nearest rank).
    pub p90: f64,
    /// Largest value.
    pub max: f64,
    /// Number of finite values.
    pub count: usize,
}

/// Statistics over the finite values of `errors`; `None` if there are none.
pub fn error_stats<'a>(errors: impl IntoIterator<Item = &'a f32>) -> Option<ErrorStats> {
    let mut v: Vec<f64> = errors
        .into_iter()
        .filter(|e| e.is_finite())
        .map(|&e| e as f64)
        .collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let median = if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    };
    let p90 = v[((0.9 * n as f64).ceil() as usize).clamp(1, n) - 1];
    Some(ErrorStats {
        mean: v.iter().sum::<f64>() / n as f64,
        median,
        p90,
        max: v[n - 1],
        count: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array3;

    #[test]
    fn stats() {
        let s = error_stats(&[3.0f32, 1.0, f32::NAN, 2.0, 10.0]).unwrap();
        assert_eq!(s.count, 4);
        assert!((s.mean - 4.0).abs() < 1e-12);
        assert!((s.median - 2.5).abs() < 1e-12);
        assert_eq!(s.max, 10.0);
        assert!(error_stats(&[f32::NAN]).is_none());
    }

    #[test]
    fn errors_and_mask() {
        let a = Array3::from_shape_fn((2, 2, 3), |(_, _, c)| [0.0f32, 0.0, 2.0][c]);
        let mut b = a.clone();
        b[[0, 1, 0]] = 2.0;
        b[[1, 0, 0]] = f32::NAN;
        let mut m = Array2::from_elem((2, 2), true);
        m[[1, 1]] = false;
        let e = angular_error(a.view(), b.view(), Some(m.view())).unwrap();
        assert!(e[[0, 0]].abs() < 1e-6);
        assert!((e[[0, 1]] - 45.0).abs() < 1e-4);
        assert!(e[[1, 0]].is_nan() && e[[1, 1]].is_nan());
        let c = Array3::<f32>::zeros((2, 3, 3));
        assert!(angular_error(a.view(), c.view(), None).is_err());

        // The benchmark's rule: unknown truth and unsolved pixels are 90 deg.
        let mut est = a.clone();
        est[[0, 0, 2]] = f32::NAN;
        let mut gt = a.clone();
        gt.slice_mut(ndarray::s![0, 1, ..]).fill(0.0);
        let e = benchmark_error(est.view(), gt.view(), Some(m.view())).unwrap();
        assert_eq!(e[[0, 0]], 90.0);
        assert_eq!(e[[0, 1]], 90.0);
        assert!(e[[1, 0]].abs() < 1e-6);
        assert!(e[[1, 1]].is_nan());
    }
}
