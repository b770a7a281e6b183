//! Frankot & Chellappa, "A method for enforcing integrability in shape from
//! shading algorithms", PAMI 1988: the least-squares projection of the
//! gradient field onto integrable fields in the Fourier basis,
//! `Z(ω) = -i (ωᵤ P(ω) + ω_v Q(ω)) / (ωᵤ² + ω_v²)`. The image is treated as
//! periodic, so surfaces that do not wrap around bend near the border;
//! gradients outside the mask count as 0.

use super::poisson::transpose;
use crate::integrate::Gradients;
use ndarray::Array2;
use rayon::prelude::*;
use rustfft::FftPlanner;
use rustfft::num_complex::Complex;

fn fft_rows(data: &mut [Complex<f64>], w: usize, inverse: bool) {
    let mut planner = FftPlanner::new();
    let plan = if inverse {
        planner.plan_fft_inverse(w)
    } else {
        planner.plan_fft_forward(w)
    };
    let len = plan.get_inplace_scratch_len();
    data.par_chunks_mut(w).for_each_init(
        || vec![Complex::new(0.0, 0.0); len],
        |scratch, row| plan.process_with_scratch(row, scratch),
    );
}

fn fft2(data: &mut Vec<Complex<f64>>, h: usize, w: usize, inverse: bool) {
    fft_rows(data, w, inverse);
    let mut t = transpose(data, h, w);
    fft_rows(&mut t, h, inverse);
    *data = transpose(&t, w, h);
}

/// Angular frequency of bin `k` of `n`, in (-π, π].
fn omega(k: usize, n: usize) -> f64 {
    let k = k as f64;
    let n = n as f64;
    let f = if k <= n / 2.0 { k } else { k - n };
    2.0 * std::f64::consts::PI * f / n
}

/// The Frankot-Chellappa surface, in the gradients' units.
pub(super) fn frankot_chellappa(g: &Gradients, mask: &Array2<bool>) -> Array2<f64> {
    let (h, w) = g.dim();
    let value = |a: &Array2<f32>, r: usize, c: usize, sign: f64| {
        let v = a[[r, c]] as f64;
        Complex::new(
            if mask[[r, c]] && v.is_finite() {
                sign * v
            } else {
                0.0
            },
            0.0,
        )
    };
    // Derivatives along the image axes: u = column (p), v = row (-q).
    let mut pu: Vec<Complex<f64>> = (0..h * w).map(|i| value(&g.p, i / w, i % w, 1.0)).collect();
    let mut pv: Vec<Complex<f64>> = (0..h * w)
        .map(|i| value(&g.q, i / w, i % w, -1.0))
        .collect();
    fft2(&mut pu, h, w, false);
    fft2(&mut pv, h, w, false);
    let mut z: Vec<Complex<f64>> = (0..h * w)
        .into_par_iter()
        .map(|i| {
            let (l, k) = (i / w, i % w);
            let (wu, wv) = (omega(k, w), omega(l, h));
            let d = wu * wu + wv * wv;
            if d == 0.0 {
                Complex::new(0.0, 0.0)
            } else {
                (pu[i] * wu + pv[i] * wv) * Complex::new(0.0, -1.0) / d
            }
        })
        .collect();
    fft2(&mut z, h, w, true);
    let n = (h * w) as f64;
    Array2::from_shape_fn((h, w), |(r, c)| z[r * w + c].re / n)
}
