//! Discontinuity-preserving integration: iteratively re-weighted least
//! squares on the one-sided equations, after Cao, Chen, Shi & Matsushita,
//! "Bilateral Normal Integration", ECCV 2022 (written from the paper).
//!
//! Each pixel's normal constrains its forward and its backward difference
//! along each axis (in the normal form `ñz ∂z + ñu = 0`, see `system`),
//! weighted `w₊ + w₋ = 1`. Starting from `w = ½` (plain least squares),
//! every step solves the weighted normal equations and sets
//! `w₊ = σ(k (d₋² - d₊²))`, `w₋ = 1 - w₊` from the one-sided differences
//! `d = ñz ∂± z`, so the side that crosses a depth jump loses its weight.
//! `k` (default 2) is the one parameter: larger keeps sharper, more
//! numerous jumps. The iteration stops when the energy changes by less than
//! `tolerance` (1e-4) or after `max_iterations` (150).
//!
//! The first step is solved exactly (sparse Cholesky): a well-defined start
//! that makes the result independent of rounding and thread count. Every
//! later step runs a Jacobi-preconditioned conjugate gradient, warm-started
//! from the previous depth and stopped at a loose relative residual (1e-3):
//! the authors report that exact solves in each step lead the iteration to
//! worse minima.

use super::IntegrateOptions;
use super::system::{NONE, Normal, System, differences, residuals};
use crate::error::Result;
use ndarray::Array2;
use rayon::prelude::*;

/// The result of [`bilateral`].
pub(super) struct Bilateral {
    pub z: Array2<f64>,
    pub components: usize,
    pub iterations: usize,
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// Runs the re-weighting.
pub(super) fn bilateral(s: &System, opts: &IntegrateOptions) -> Result<Bilateral> {
    let n = s.len();
    // Lone equations (one neighbour on an axis) carry the pixel's full weight.
    let half = |i: usize| -> [f64; 4] {
        let pair = |a: u32, b: u32| match (a != NONE, b != NONE) {
            (true, true) => (0.5, 0.5),
            (true, false) => (1.0, 0.0),
            (false, true) => (0.0, 1.0),
            (false, false) => (0.0, 0.0),
        };
        let (uf, ub) = pair(s.right[i], s.left[i]);
        let (vf, vb) = pair(s.down[i], s.up[i]);
        [uf, ub, vf, vb]
    };
    let mut w: Vec<[f64; 4]> = (0..n).map(half).collect();
    let mut z = vec![0.0f64; n];
    let mut energy_prev = f64::INFINITY;
    let mut iterations = 0;
    for it in 0..opts.max_iterations.max(1) {
        iterations = it + 1;
        let ne = Normal::assemble(s, &w);
        if it == 0 {
            // The first step (w = ½: plain least squares) exactly, by sparse Cholesky.
            z = super::sparse::solve_direct(s, &ne)?;
        } else {
            pcg(s, &ne, &mut z, opts.cg_tolerance, 10 * n.max(100));
        }
        // Energy under the weights just solved for.
        let energy: f64 = (0..n)
            .into_par_iter()
            .map(|i| {
                let r = residuals(s, &z, i);
                (0..4)
                    .map(|a| {
                        if r[a].is_finite() {
                            w[i][a] * r[a] * r[a]
                        } else {
                            0.0
                        }
                    })
                    .sum::<f64>()
            })
            .sum();
        // New weights from the one-sided differences scaled like the
        // equations (a missing side counts as a zero difference).
        w.par_iter_mut().enumerate().for_each(|(i, wi)| {
            let d = differences(s, &z, i).map(|v| if v.is_finite() { v } else { 0.0 });
            for (f, b) in [(0usize, 1usize), (2, 3)] {
                let wf = sigmoid(opts.k * (d[b] * d[b] - d[f] * d[f]));
                wi[f] = wf;
                wi[b] = 1.0 - wf;
            }
        });
        let change = (energy_prev - energy).abs() / energy_prev.max(f64::MIN_POSITIVE);
        energy_prev = energy;
        if it > 0 && change < opts.tolerance {
            break;
        }
    }
    Ok(Bilateral {
        z: s.to_image(&z),
        components: s.components,
        iterations,
    })
}

/// Cells per parallel chunk of the conjugate gradient.
const CG_CHUNK: usize = 16_384;

/// The weighted Laplacian on the mask's bounding box (plus a border of
/// one cell), stored as dense rows: the neighbours of cell `i` are `i ± 1`
/// and `i ± W`, edges leaving the mask have weight 0, so every loop is a
/// straight SIMD pass with no gathers or branches. f32 storage (the solve
/// stops at a relative residual of 1e-3, far above f32 rounding); dot
/// products are summed in f64 per block.
struct Grid {
    /// Row stride.
    w: usize,
    /// Cells.
    len: usize,
    /// Cell of each unknown.
    cell: Vec<usize>,
    diag: Vec<f32>,
    /// Weight of the edge from cell `i` to `i + 1` / `i + w`.
    wr: Vec<f32>,
    wd: Vec<f32>,
}

impl Grid {
    fn new(s: &System, ne: &Normal) -> Self {
        let (mut r0, mut r1, mut c0, mut c1) = (usize::MAX, 0, usize::MAX, 0);
        for &(r, c) in &s.pos {
            r0 = r0.min(r);
            r1 = r1.max(r);
            c0 = c0.min(c);
            c1 = c1.max(c);
        }
        let w = c1 - c0 + 3;
        let h = r1 - r0 + 3;
        let len = w * h;
        let cell: Vec<usize> = s
            .pos
            .iter()
            .map(|&(r, c)| (r - r0 + 1) * w + (c - c0 + 1))
            .collect();
        let (mut diag, mut wr, mut wd) = (vec![0.0f32; len], vec![0.0f32; len], vec![0.0f32; len]);
        for (i, &k) in cell.iter().enumerate() {
            diag[k] = ne.diag[i] as f32;
            wr[k] = ne.wr[i] as f32;
            wd[k] = ne.wd[i] as f32;
        }
        Grid {
            w,
            len,
            cell,
            diag,
            wr,
            wd,
        }
    }
}

/// `y = L x` for the cells `start..start + y.len()` (border rows left 0);
/// returns their part of `x · y`.
#[multiversion::multiversion(targets = "simd")]
fn grid_apply(g: &Grid, x: &[f32], y: &mut [f32], start: usize) -> f64 {
    let (w, n) = (g.w, g.len);
    let lo = start.max(w);
    let hi = (start + y.len()).min(n - w);
    if lo >= hi {
        return 0.0;
    }
    let xc = &x[lo..hi];
    let xr = &x[lo + 1..hi + 1];
    let xl = &x[lo - 1..hi - 1];
    let xd = &x[lo + w..hi + w];
    let xu = &x[lo - w..hi - w];
    let d = &g.diag[lo..hi];
    let wr = &g.wr[lo..hi];
    let wl = &g.wr[lo - 1..hi - 1];
    let wd = &g.wd[lo..hi];
    let wu = &g.wd[lo - w..hi - w];
    let out = &mut y[lo - start..hi - start];
    let m = out.len();
    let full = m - m % 8;
    // Eight lanes of partial sums over exact chunks of 8, so the loop vectorises.
    let mut part = [0.0f32; 8];
    let chunks = out[..full]
        .chunks_exact_mut(8)
        .zip(xc.chunks_exact(8))
        .zip(xr.chunks_exact(8).zip(xl.chunks_exact(8)))
        .zip(xd.chunks_exact(8).zip(xu.chunks_exact(8)))
        .zip(d.chunks_exact(8).zip(wr.chunks_exact(8)))
        .zip(
            wl.chunks_exact(8)
                .zip(wd.chunks_exact(8).zip(wu.chunks_exact(8))),
        );
    let mut total = 0.0f64;
    for (k, (((((o, c), (r, l)), (dn, up)), (dd, w_r)), (w_l, (w_d, w_u)))) in chunks.enumerate() {
        for q in 0..8 {
            let v = dd[q] * c[q] - w_r[q] * r[q] - w_l[q] * l[q] - w_d[q] * dn[q] - w_u[q] * up[q];
            o[q] = v;
            part[q] += c[q] * v;
        }
        if k % 128 == 127 {
            total += part.iter().map(|&v| v as f64).sum::<f64>();
            part = [0.0; 8];
        }
    }
    total += part.iter().map(|&v| v as f64).sum::<f64>();
    for i in full..m {
        let v = d[i] * xc[i] - wr[i] * xr[i] - wl[i] * xl[i] - wd[i] * xd[i] - wu[i] * xu[i];
        out[i] = v;
        total += (xc[i] * v) as f64;
    }
    total
}

/// `x += α p; r -= α ap; z = r · inv` (into `ap`); returns `(r · z, r · r)`.
#[multiversion::multiversion(targets = "simd")]
fn grid_update(
    alpha: f32,
    x: &mut [f32],
    r: &mut [f32],
    p: &[f32],
    ap: &mut [f32],
    inv: &[f32],
) -> (f64, f64) {
    let n = x
        .len()
        .min(r.len())
        .min(p.len())
        .min(ap.len())
        .min(inv.len());
    let (x, r, p, ap, inv) = (&mut x[..n], &mut r[..n], &p[..n], &mut ap[..n], &inv[..n]);
    let full = n - n % 8;
    let (mut rz, mut rr) = (0.0f64, 0.0f64);
    let (mut s1, mut s2) = ([0.0f32; 8], [0.0f32; 8]);
    let chunks = x[..full]
        .chunks_exact_mut(8)
        .zip(r[..full].chunks_exact_mut(8))
        .zip(ap[..full].chunks_exact_mut(8))
        .zip(p[..full].chunks_exact(8).zip(inv[..full].chunks_exact(8)));
    for (k, (((xs, rs), aps), (ps, iv))) in chunks.enumerate() {
        for q in 0..8 {
            xs[q] += alpha * ps[q];
            rs[q] -= alpha * aps[q];
            let z = rs[q] * iv[q];
            s1[q] += rs[q] * z;
            s2[q] += rs[q] * rs[q];
            aps[q] = z;
        }
        if k % 128 == 127 {
            rz += s1.iter().map(|&v| v as f64).sum::<f64>();
            rr += s2.iter().map(|&v| v as f64).sum::<f64>();
            s1 = [0.0; 8];
            s2 = [0.0; 8];
        }
    }
    rz += s1.iter().map(|&v| v as f64).sum::<f64>();
    rr += s2.iter().map(|&v| v as f64).sum::<f64>();
    for i in full..n {
        x[i] += alpha * p[i];
        r[i] -= alpha * ap[i];
        let z = r[i] * inv[i];
        rz += (r[i] * z) as f64;
        rr += (r[i] * r[i]) as f64;
        ap[i] = z;
    }
    (rz, rr)
}

/// `p = z + β p`.
#[multiversion::multiversion(targets = "simd")]
fn grid_direction(beta: f32, p: &mut [f32], z: &[f32]) {
    for (pi, zi) in p.iter_mut().zip(z) {
        *pi = zi + beta * *pi;
    }
}

/// Jacobi-preconditioned conjugate gradient from the initial `x`, until
/// `‖r‖ <= tol ‖b‖` or `max_iter` iterations; returns the iterations used.
/// Each pass is split into one chunk per thread, so every thread's part of
/// the vectors stays in its own cache.
pub(super) fn pcg(s: &System, ne: &Normal, x: &mut [f64], tol: f64, max_iter: usize) -> usize {
    let b_norm2: f64 = ne.rhs.iter().map(|v| v * v).sum();
    if b_norm2 == 0.0 {
        x.iter_mut().for_each(|v| *v = 0.0);
        return 0;
    }
    let g = Grid::new(s, ne);
    let inv: Vec<f32> = g
        .diag
        .iter()
        .map(|&d| if d > 0.0 { 1.0 / d } else { 0.0 })
        .collect();
    let stop = tol * tol * b_norm2;
    // A fixed chunk size keeps the sums, hence the result, independent of the thread count.
    let chunk = CG_CHUNK;
    let mut xg = vec![0.0f32; g.len];
    let mut r = vec![0.0f32; g.len];
    for (i, &k) in g.cell.iter().enumerate() {
        xg[k] = x[i] as f32;
        r[k] = ne.rhs[i] as f32;
    }
    let mut ap = vec![0.0f32; g.len];
    let mut p = vec![0.0f32; g.len];
    let apply = |v: &[f32], out: &mut [f32]| -> f64 {
        let parts: Vec<f64> = out
            .par_chunks_mut(chunk)
            .enumerate()
            .map(|(c, o)| grid_apply(&g, v, o, c * chunk))
            .collect();
        parts.iter().sum()
    };
    let used = rayon::scope(|_| {
        apply(&xg, &mut ap);
        let (mut rz, mut rr) = (0.0f64, 0.0f64);
        for k in 0..g.len {
            r[k] -= ap[k];
            p[k] = r[k] * inv[k];
            rz += (r[k] * p[k]) as f64;
            rr += (r[k] * r[k]) as f64;
        }
        for it in 0..max_iter {
            if rr <= stop {
                return it;
            }
            let pap = apply(&p, &mut ap);
            if !(pap > 0.0) {
                return it;
            }
            let alpha = (rz / pap) as f32;
            let parts: Vec<(f64, f64)> = xg
                .par_chunks_mut(chunk)
                .zip(r.par_chunks_mut(chunk))
                .zip(ap.par_chunks_mut(chunk))
                .zip(p.par_chunks(chunk))
                .zip(inv.par_chunks(chunk))
                .map(|((((xs, rs), aps), ps), iv)| grid_update(alpha, xs, rs, ps, aps, iv))
                .collect();
            let (rz_new, rr_new) = parts.iter().fold((0.0, 0.0), |u, v| (u.0 + v.0, u.1 + v.1));
            let beta = (rz_new / rz) as f32;
            rz = rz_new;
            rr = rr_new;
            p.par_chunks_mut(chunk)
                .zip(ap.par_chunks(chunk))
                .for_each(|(ps, zs)| grid_direction(beta, ps, zs));
        }
        max_iter
    });
    for (i, &k) in g.cell.iter().enumerate() {
        x[i] = xg[k] as f64;
    }
    used
}
