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

use crate::photometric::Gradients;
use ndarray::Array2;
use rayon::prelude::*;
use rustdct::DctPlanner;

/// Applies `f` to every row of a row-major `h x w` buffer, in parallel.
pub(super) fn rows<T: Send>(data: &mut [T], w: usize, f: impl Fn(&mut [T]) + Sync + Send) {
    data.par_chunks_mut(w).for_each(f);
}

/// Row-major transpose of an `h x w` buffer into `w x h`.
pub(super) fn transpose<T: Copy + Send + Sync + Default>(data: &[T], h: usize, w: usize) -> Vec<T> {
    let mut out = vec![T::default(); h * w];
    const B: usize = 32;
    out.par_chunks_mut(h * B).enumerate().for_each(|(cb, block)| {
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

fn dct_rows(data: &mut [f64], w: usize, inverse: bool) {
    let mut planner = DctPlanner::new();
    let plan = if inverse { planner.plan_dct3(w) } else { planner.plan_dct2(w) };
    let scratch_len = plan.get_scratch_len();
    data.par_chunks_mut(w).for_each_init(
        || vec![0.0f64; scratch_len],
        |scratch, row| {
            if inverse {
                plan.process_dct3_with_scratch(row, scratch);
            } else {
                plan.process_dct2_with_scratch(row, scratch);
            }
        },
    );
}

/// The DCT Poisson solution, in the gradients' units (0-mean not applied).
pub(super) fn poisson_dct(g: &Gradients, mask: &Array2<bool>) -> Array2<f64> {
    let (h, w) = g.dim();
    let at = |a: &Array2<f32>, r: usize, c: usize| {
        let v = a[[r, c]] as f64;
        if mask[[r, c]] && v.is_finite() { v } else { 0.0 }
    };
    // Right-hand side of the normal equations (see `Normal::assemble`).
    let mut b = vec![0.0f64; h * w];
    for r in 0..h {
        for c in 0..w {
            if c + 1 < w {
                let s = at(&g.p, r, c) + at(&g.p, r, c + 1);
                b[r * w + c + 1] += s;
                b[r * w + c] -= s;
            }
            if r + 1 < h {
                // Down a row is -y: the target is -q.
                let s = -(at(&g.q, r, c) + at(&g.q, r + 1, c));
                b[(r + 1) * w + c] += s;
                b[r * w + c] -= s;
            }
        }
    }
    dct_rows(&mut b, w, false);
    let mut t = transpose(&b, h, w);
    dct_rows(&mut t, h, false);
    // t is now w x h: row = column frequency k, column = row frequency l.
    let lx: Vec<f64> = (0..w).map(|k| 2.0 - 2.0 * (std::f64::consts::PI * k as f64 / w as f64).cos()).collect();
    let ly: Vec<f64> = (0..h).map(|l| 2.0 - 2.0 * (std::f64::consts::PI * l as f64 / h as f64).cos()).collect();
    t.par_chunks_mut(h).enumerate().for_each(|(k, row)| {
        for (l, v) in row.iter_mut().enumerate() {
            let e = 2.0 * (lx[k] + ly[l]);
            *v = if e > 0.0 { *v / e } else { 0.0 };
        }
    });
    dct_rows(&mut t, h, true);
    let mut z = transpose(&t, w, h);
    dct_rows(&mut z, w, true);
    // DCT-III(DCT-II(x)) = N/2 x along each axis.
    let scale = 4.0 / (w as f64 * h as f64);
    rows(&mut z, w, |row| row.iter_mut().for_each(|v| *v *= scale));
    Array2::from_shape_vec((h, w), z).unwrap_or_else(|_| Array2::zeros((h, w)))
}
