//! Gaussian derivative filtering and mask erosion for the Grey-Edge family.
//!
//! Kernels are sampled on `[-R, R]`, `R = ceil(3σ)`: `g(x) ∝ exp(-x²/2σ²)`
//! (sum 1), `g'(x) ∝ -x/σ² g(x)` scaled to give 1 on `x`, `g''(x) ∝
//! (x² - σ²)/σ⁴ g(x)` shifted to sum 0 and scaled to give 2 on `x²`. With σ = 0
//! the derivatives are central differences `[-½, 0, ½]` and `[1, -2, 1]`.
//! Borders are reflected about the edge (`d c b a | a b c d | d c b a`).

use ndarray::{Array2, Axis};
use rayon::prelude::*;

/// The kernel half-width for σ.
pub(super) fn radius(sigma: f64) -> usize {
    if sigma > 0.0 {
        (3.0 * sigma).ceil() as usize
    } else {
        1
    }
}

fn kernel(sigma: f64, order: u8) -> Vec<f32> {
    if sigma == 0.0 {
        return match order {
            0 => vec![0.0, 1.0, 0.0],
            1 => vec![-0.5, 0.0, 0.5],
            _ => vec![1.0, -2.0, 1.0],
        };
    }
    let r = radius(sigma) as i64;
    let s2 = sigma * sigma;
    let g: Vec<f64> = (-r..=r)
        .map(|x| (-((x * x) as f64) / (2.0 * s2)).exp())
        .collect();
    let sum: f64 = g.iter().sum();
    let xs: Vec<f64> = (-r..=r).map(|x| x as f64).collect();
    let mut k: Vec<f64> = xs
        .iter()
        .zip(&g)
        .map(|(&x, &gv)| {
            let gv = gv / sum;
            match order {
                0 => gv,
                1 => -x / s2 * gv,
                _ => (x * x - s2) / (s2 * s2) * gv,
            }
        })
        .collect();
    // Make the sampled kernels exact on polynomials: g'' sums to 0, and
    // g' (g'') gives 1 (2) on x (x²).
    if order == 2 {
        let m = k.iter().sum::<f64>() / k.len() as f64;
        k.iter_mut().for_each(|v| *v -= m);
        let s: f64 = xs.iter().zip(&k).map(|(x, v)| x * x * v).sum::<f64>() / 2.0;
        k.iter_mut().for_each(|v| *v /= s);
    } else if order == 1 {
        let s: f64 = xs.iter().zip(&k).map(|(x, v)| x * v).sum();
        k.iter_mut().for_each(|v| *v /= s);
    }
    k.into_iter().map(|v| v as f32).collect()
}

/// Reflects index `i` (possibly out of range) into `0..n`.
fn reflect(i: i64, n: i64) -> usize {
    let period = 2 * n;
    let mut j = i.rem_euclid(period);
    if j >= n {
        j = period - 1 - j;
    }
    j as usize
}

/// Correlates every row (`axis = 1`) or column (`axis = 0`) with `k`.
fn correlate(a: &Array2<f32>, k: &[f32], axis: usize) -> Array2<f32> {
    let (h, w) = a.dim();
    let r = (k.len() / 2) as i64;
    let src = if axis == 1 {
        a.to_owned()
    } else {
        a.t().as_standard_layout().to_owned()
    };
    let (rows, len) = src.dim();
    let mut out = Array2::<f32>::zeros((rows, len));
    out.axis_iter_mut(Axis(0))
        .into_par_iter()
        .zip(src.axis_iter(Axis(0)).into_par_iter())
        .for_each(|(mut o, s)| {
            let n = len as i64;
            for i in 0..len {
                let mut acc = 0.0f32;
                for (t, &kv) in k.iter().enumerate() {
                    let j = i as i64 + t as i64 - r;
                    let idx = if j >= 0 && j < n {
                        j as usize
                    } else {
                        reflect(j, n)
                    };
                    acc += kv * s[idx];
                }
                o[i] = acc;
            }
        });
    if axis == 1 {
        out
    } else {
        let t = out.t().as_standard_layout().to_owned();
        debug_assert_eq!(t.dim(), (h, w));
        t
    }
}

/// `f` smoothed by the Gaussian of `sigma` (borders reflected).
pub(crate) fn smooth(f: &Array2<f32>, sigma: f64) -> Array2<f32> {
    let k0 = kernel(sigma, 0);
    correlate(&correlate(f, &k0, 1), &k0, 0)
}

/// The Laplacian of Gaussian `∂²f_σ/∂x² + ∂²f_σ/∂y²` (borders reflected).
pub(super) fn laplacian(f: &Array2<f32>, sigma: f64) -> Array2<f32> {
    let (k0, k2) = (kernel(sigma, 0), kernel(sigma, 2));
    let xx = correlate(&correlate(f, &k2, 1), &k0, 0);
    let yy = correlate(&correlate(f, &k0, 1), &k2, 0);
    xx + yy
}

/// `|∂ⁿ f_σ|` per pixel: the smoothed value (n = 0), the gradient magnitude
/// (n = 1) or the Frobenius norm of the Hessian (n = 2).
pub(super) fn response(f: &Array2<f32>, n: u8, sigma: f64) -> Array2<f32> {
    let k0 = kernel(sigma, 0);
    match n {
        0 => correlate(&correlate(f, &k0, 1), &k0, 0).mapv(f32::abs),
        1 => {
            let k1 = kernel(sigma, 1);
            let fx = correlate(&correlate(f, &k1, 1), &k0, 0);
            let fy = correlate(&correlate(f, &k0, 1), &k1, 0);
            ndarray::Zip::from(&fx)
                .and(&fy)
                .par_map_collect(|&a, &b| (a * a + b * b).sqrt())
        }
        _ => {
            let (k1, k2) = (kernel(sigma, 1), kernel(sigma, 2));
            let fxx = correlate(&correlate(f, &k2, 1), &k0, 0);
            let fyy = correlate(&correlate(f, &k0, 1), &k2, 0);
            let fxy = correlate(&correlate(f, &k1, 1), &k1, 0);
            ndarray::Zip::from(&fxx)
                .and(&fyy)
                .and(&fxy)
                .par_map_collect(|&a, &b, &c| (a * a + b * b + 2.0 * c * c).sqrt())
        }
    }
}

/// Keeps the pixels whose `(2r + 1)²` square neighbourhood (clipped to the
/// image) holds no excluded pixel.
pub(super) fn erode(valid: &Array2<bool>, r: usize) -> Array2<bool> {
    let (h, w) = valid.dim();
    // 2-d prefix sums of the excluded pixels.
    let mut s = vec![0u32; (h + 1) * (w + 1)];
    for y in 0..h {
        let mut row = 0u32;
        for x in 0..w {
            row += u32::from(!valid[[y, x]]);
            s[(y + 1) * (w + 1) + x + 1] = s[y * (w + 1) + x + 1] + row;
        }
    }
    Array2::from_shape_fn((h, w), |(y, x)| {
        let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
        let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
        let bad = s[y1 * (w + 1) + x1] + s[y0 * (w + 1) + x0]
            - s[y0 * (w + 1) + x1]
            - s[y1 * (w + 1) + x0];
        valid[[y, x]] && bad == 0
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernels_measure_derivatives() {
        // A ramp 2x + 3: first derivative 2, second 0, in the interior.
        let f = Array2::from_shape_fn((20, 30), |(_, c)| 2.0 * c as f32 + 3.0);
        for sigma in [0.0, 1.0, 2.0] {
            let g = response(&f, 1, sigma);
            assert!(
                (g[[10, 15]] - 2.0).abs() < 0.02,
                "sigma {sigma}: {}",
                g[[10, 15]]
            );
            let h = response(&f, 2, sigma);
            assert!(h[[10, 15]].abs() < 1e-3);
        }
        // A parabola x²: second derivative 2.
        let f = Array2::from_shape_fn((20, 30), |(_, c)| (c as f32 - 15.0).powi(2));
        let h = response(&f, 2, 1.0);
        assert!((h[[10, 15]] - 2.0).abs() < 0.05, "{}", h[[10, 15]]);
    }

    #[test]
    fn reflection_and_erosion() {
        assert_eq!(reflect(-1, 5), 0);
        assert_eq!(reflect(-2, 5), 1);
        assert_eq!(reflect(5, 5), 4);
        assert_eq!(reflect(6, 5), 3);
        let mut v = Array2::from_elem((7, 7), true);
        v[[3, 3]] = false;
        let e = erode(&v, 1);
        assert_eq!(e.iter().filter(|&&x| !x).count(), 9);
        assert!(e[[0, 0]] && !e[[2, 2]] && e[[1, 1]]);
    }
}
