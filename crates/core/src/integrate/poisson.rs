//! Least squares on the full rectangle with a Neumann boundary, by the
//! discrete cosine transform (Simchony, Chellappa & Shao, "Direct analytical
//! methods for solving Poisson equations in computer vision problems",
//! PAMI 1990).
//!
//! The normal equations of forward differences with the two pixels'
//! gradients averaged onto each edge are `2 (Lₓ ⊕ L_y) z = b`, where `L` is
//! the 1-d Laplacian with a free (Neumann) boundary. Its eigenvectors are the
//! DCT-II basis with eigenvalues `2 - 2 cos(πk/N)`, so one forward 2-d DCT,
//! a division and one inverse DCT solve it exactly — the same solution as the
//! masked sparse solver on a full mask. Gradients outside the mask count as 0.

use crate::integrate::Gradients;
use ndarray::{Array2, ArrayView2};
use rayon::prelude::*;
use rustdct::DctPlanner;

/// The transforms run in f32: depth errors stay around 1e-6 of the range,
/// and twice the SIMD lanes.
type F = f32;

/// Row-major transpose of an `h x w` buffer into `w x h`.
pub(super) fn transpose<T: Copy + Send + Sync + Default>(data: &[T], h: usize, w: usize) -> Vec<T> {
    let mut out = vec![T::default(); h * w];
    const B: usize = 32;
    out.par_chunks_mut(h * B)
        .enumerate()
        .for_each(|(cb, block)| {
            let c0 = cb * B;
            let c1 = (c0 + B).min(w);
            for r0 in (0..h).step_by(B) {
                let r1 = (r0 + B).min(h);
                for c in c0..c1 {
                    for r in r0..r1 {
                        block[(c - c0) * h + r] = data[r * w + c];
                    }
                }
            }
        });
    out
}

/// A DCT-II/III plan: through rustfft's SIMD FFT (Makhoul's algorithm) when
/// the size is large enough for that to pay, else rustdct's own planner.
fn dct_plan(n: usize) -> std::sync::Arc<dyn rustdct::TransformType2And3<F>> {
    if n >= 64 {
        let fft = rustfft::FftPlanner::<F>::new().plan_fft_forward(n);
        std::sync::Arc::new(rustdct::algorithm::Type2And3ConvertToFft::new(fft))
    } else {
        DctPlanner::<F>::new().plan_dct2(n)
    }
}

/// The DCT Poisson solution, in the gradients' units (0-mean not applied):
/// the per-pixel gradients averaged onto the grid edges, then [`solve_edges`].
pub(super) fn poisson_dct_f32(g: &Gradients, mask: &Array2<bool>) -> Array2<f32> {
    let (h, w) = g.dim();
    let val = |a: &Array2<f32>, r: usize, c: usize| -> F {
        let v = a[[r, c]];
        if mask[[r, c]] && v.is_finite() {
            v as F
        } else {
            0.0
        }
    };
    let ex = Array2::from_shape_fn((h, w.saturating_sub(1)), |(r, c)| {
        0.5 * (val(&g.p, r, c) + val(&g.p, r, c + 1))
    });
    // Down a row is -y: the target along columns is -q.
    let ey = Array2::from_shape_fn((h.saturating_sub(1), w), |(r, c)| {
        -0.5 * (val(&g.q, r, c) + val(&g.q, r + 1, c))
    });
    solve_edges(ex.view(), ey.view())
}

/// Least squares on the grid edges with a free (Neumann) boundary:
/// `x` minimising `Σ (x[r, c+1] - x[r, c] - ex[r, c])² + Σ (x[r+1, c] -
/// x[r, c] - ey[r, c])²` (rows downwards), solved exactly by the discrete
/// cosine transform; `ex` is `(h, w - 1)`, `ey` is `(h - 1, w)`. The mean of
/// `x` is 0 up to rounding.
///
/// Passes: right-hand side `Dᵀ e` (rows in parallel), forward DCT of the
/// rows, transpose, then per column: forward DCT, division by the
/// eigenvalues and inverse DCT in one go, transpose back, inverse DCT of the
/// rows with the normalisation.
pub(crate) fn solve_edges(ex: ArrayView2<'_, F>, ey: ArrayView2<'_, F>) -> Array2<F> {
    let h = ex.dim().0;
    let w = ey.dim().1;
    if h == 0 || w == 0 {
        return Array2::zeros((h, w));
    }
    let (row2, row3) = (dct_plan(w), dct_plan(w));
    let (col2, col3) = (dct_plan(h), dct_plan(h));
    let scratch_w = row2.get_scratch_len().max(row3.get_scratch_len());
    let scratch_h = col2.get_scratch_len().max(col3.get_scratch_len());
    let mut b: Vec<F> = vec![0.0; h * w];
    b.par_chunks_mut(w).enumerate().for_each_init(
        || vec![0.0 as F; scratch_w],
        |scratch, (r, row)| {
            for c in 0..w {
                let mut v = 0.0;
                if c + 1 < w {
                    v -= ex[[r, c]];
                }
                if c > 0 {
                    v += ex[[r, c - 1]];
                }
                row[c] = v;
            }
            if r + 1 < h {
                for c in 0..w {
                    row[c] -= ey[[r, c]];
                }
            }
            if r > 0 {
                for c in 0..w {
                    row[c] += ey[[r - 1, c]];
                }
            }
            row2.process_dct2_with_scratch(row, scratch);
        },
    );
    let mut t = transpose(&b, h, w);
    let lx: Vec<F> = (0..w)
        .map(|k| (2.0 - 2.0 * (std::f64::consts::PI * k as f64 / w as f64).cos()) as F)
        .collect();
    let ly: Vec<F> = (0..h)
        .map(|l| (2.0 - 2.0 * (std::f64::consts::PI * l as f64 / h as f64).cos()) as F)
        .collect();
    t.par_chunks_mut(h).enumerate().for_each_init(
        || vec![0.0 as F; scratch_h],
        |scratch, (k, col)| {
            col2.process_dct2_with_scratch(col, scratch);
            for (l, v) in col.iter_mut().enumerate() {
                let e = lx[k] + ly[l];
                *v = if e > 0.0 { *v / e } else { 0.0 };
            }
            col3.process_dct3_with_scratch(col, scratch);
        },
    );
    let mut z = transpose(&t, w, h);
    // DCT-III(DCT-II(x)) = N/2 x along each axis.
    let scale = (4.0 / (w as f64 * h as f64)) as F;
    z.par_chunks_mut(w).for_each_init(
        || vec![0.0 as F; scratch_w],
        |scratch, row| {
            row3.process_dct3_with_scratch(row, scratch);
            row.iter_mut().for_each(|v| *v *= scale);
        },
    );
    Array2::from_shape_vec((h, w), z).unwrap_or_else(|_| Array2::zeros((h, w)))
}

/// [`poisson_dct_f32`] as f64.
pub(super) fn poisson_dct(g: &Gradients, mask: &Array2<bool>) -> Array2<f64> {
    poisson_dct_f32(g, mask).mapv(f64::from)
}
