//! The MIT Intrinsic Images metric (Grosse et al. 2009), exactly as its
//! reference definition: local, scale-invariant mean squared error.

use crate::error::{Error, Result};
use ndarray::{ArrayView2, ArrayView3, s};
use rayon::prelude::*;

/// Window size of the metric (pixels).
pub const LMSE_WINDOW: usize = 20;
/// Window step of the metric (pixels).
pub const LMSE_STEP: usize = 10;

/// Local mean squared error of `estimate` against `correct`, both
/// `(h, w, c)`: over every `window x window` window stepped by `step`
/// (top-left corners `0, step, ...` while the window fits), and per
/// channel, the squared error after the optimal scale
/// `α = Σ m c e / Σ m e²` (`α = 0` when `Σ m e² <= 1e-5`); the sum over
/// windows divided by the windows' sum of `m c²`.
///
/// 0 for identical inputs or any positive rescaling of the truth; 1 for an
/// all-zero estimate.
///
/// # Errors
/// [`Error::Shape`] for different shapes, a mask of another size or an
/// image smaller than one window; [`Error::Empty`] when the truth is zero
/// everywhere under the mask (the metric is undefined).
pub fn lmse(
    correct: ArrayView3<'_, f32>,
    estimate: ArrayView3<'_, f32>,
    mask: Option<ArrayView2<'_, bool>>,
    window: usize,
    step: usize,
) -> Result<f64> {
    crate::check::same_shape(correct.shape(), estimate.shape(), "estimate", "the truth's")?;
    let (h, w, c) = correct.dim();
    crate::check::mask(mask.as_ref(), h, w, "the images'")?;
    for (name, v) in [("window", window), ("step", step)] {
        if v == 0 {
            return Err(Error::parameter(name, "0: expected at least 1 pixel"));
        }
    }
    if h < window || w < window {
        return Err(Error::shape(
            "image",
            format!("at least {window}x{window} (one window)"),
            format!("{h}x{w}"),
        ));
    }
    let rows: Vec<usize> = (0..=h - window).step_by(step).collect();
    let (ssq, total) = rows
        .par_iter()
        .map(|&i| {
            let mut acc = (0.0f64, 0.0f64);
            for j in (0..=w - window).step_by(step) {
                let cw = correct.slice(s![i..i + window, j..j + window, ..]);
                let ew = estimate.slice(s![i..i + window, j..j + window, ..]);
                let inside = |r: usize, x: usize| mask.as_ref().is_none_or(|m| m[[i + r, j + x]]);
                for k in 0..c {
                    let (mut ce, mut ee, mut cc) = (0.0f64, 0.0f64, 0.0f64);
                    for r in 0..window {
                        for x in 0..window {
                            if inside(r, x) {
                                let (a, b) = (cw[[r, x, k]] as f64, ew[[r, x, k]] as f64);
                                ce += a * b;
                                ee += b * b;
                                cc += a * a;
                            }
                        }
                    }
                    let alpha = if ee > 1e-5 { ce / ee } else { 0.0 };
                    // Σ m (c - α e)², expanded exactly as a sum of squares.
                    let mut err = 0.0f64;
                    for r in 0..window {
                        for x in 0..window {
                            if inside(r, x) {
                                let d = cw[[r, x, k]] as f64 - alpha * ew[[r, x, k]] as f64;
                                err += d * d;
                            }
                        }
                    }
                    acc.0 += err;
                    acc.1 += cc;
                }
            }
            acc
        })
        .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
    if total <= 0.0 {
        return Err(Error::Empty(
            "the true image is zero everywhere under the mask".into(),
        ));
    }
    Ok(ssq / total)
}

/// The MIT score: `0.5 LMSE(shading) + 0.5 LMSE(albedo)` with the standard
/// 20 px windows stepped by 10 px.
///
/// # Errors
/// Those of [`lmse`].
pub fn lmse_score(
    true_shading: ArrayView3<'_, f32>,
    shading: ArrayView3<'_, f32>,
    true_albedo: ArrayView3<'_, f32>,
    albedo: ArrayView3<'_, f32>,
    mask: Option<ArrayView2<'_, bool>>,
) -> Result<f64> {
    let s = lmse(true_shading, shading, mask, LMSE_WINDOW, LMSE_STEP)?;
    let a = lmse(true_albedo, albedo, mask, LMSE_WINDOW, LMSE_STEP)?;
    Ok(0.5 * s + 0.5 * a)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array3;

    fn img(h: usize, w: usize, c: usize) -> Array3<f32> {
        Array3::from_shape_fn((h, w, c), |(r, x, k)| {
            0.1 + ((r * 31 + x * 17 + k * 7) % 50) as f32 / 60.0
        })
    }

    #[test]
    fn identical_rescaled_and_zero() {
        let a = img(47, 53, 3);
        assert_eq!(lmse(a.view(), a.view(), None, 20, 10).unwrap(), 0.0);
        for k in [0.01f32, 0.5, 3.0, 250.0] {
            let b = a.mapv(|v| v * k);
            assert!(
                lmse(a.view(), b.view(), None, 20, 10).unwrap() < 1e-12,
                "{k}"
            );
        }
        let z = Array3::<f32>::zeros(a.dim());
        assert!((lmse(a.view(), z.view(), None, 20, 10).unwrap() - 1.0).abs() < 1e-12);
        // A different image is neither 0 nor 1.
        let b = img(47, 53, 3).mapv(|v| 1.0 - v);
        let e = lmse(a.view(), b.view(), None, 20, 10).unwrap();
        assert!(e > 0.01 && e < 1.0, "{e}");
    }

    #[test]
    fn matches_a_direct_evaluation() {
        // 25 x 31 with window 20, step 10: corners (0, 0) and (0, 10) only.
        let a = img(25, 31, 1);
        let b = a.mapv(|v| v * v + 0.05);
        let mut ssq = 0.0f64;
        let mut tot = 0.0f64;
        for j in [0usize, 10] {
            let (mut ce, mut ee) = (0.0f64, 0.0f64);
            for r in 0..20 {
                for x in j..j + 20 {
                    ce += a[[r, x, 0]] as f64 * b[[r, x, 0]] as f64;
                    ee += (b[[r, x, 0]] as f64).powi(2);
                    tot += (a[[r, x, 0]] as f64).powi(2);
                }
            }
            let al = ce / ee;
            for r in 0..20 {
                for x in j..j + 20 {
                    ssq += (a[[r, x, 0]] as f64 - al * b[[r, x, 0]] as f64).powi(2);
                }
            }
        }
        let got = lmse(a.view(), b.view(), None, 20, 10).unwrap();
        assert!((got - ssq / tot).abs() < 1e-12, "{got} {}", ssq / tot);
    }

    #[test]
    fn errors() {
        let a = img(30, 30, 1);
        assert!(lmse(a.view(), img(30, 31, 1).view(), None, 20, 10).is_err());
        assert!(lmse(img(10, 30, 1).view(), img(10, 30, 1).view(), None, 20, 10).is_err());
        let z = Array3::<f32>::zeros((30, 30, 1));
        assert!(matches!(
            lmse(z.view(), a.view(), None, 20, 10),
            Err(Error::Empty(_))
        ));
        let m = ndarray::Array2::from_elem((30, 30), false);
        assert!(lmse(a.view(), a.view(), Some(m.view()), 20, 10).is_err());
    }
}
