//! Low rank plus sparse errors (Wu et al. 2010, "Robust photometric stereo
//! via low-rank matrix completion and recovery"): the masked pixels' grey
//! observations form `D` (`n` lights x `P` pixels), a Lambertian object
//! makes it rank 3, and shadows and highlights are missing or sparse:
//!
//! `min ‖A‖_* + λ ‖E‖_1` subject to `P_Ω(D) = P_Ω(A + E)`,
//!
//! with `Ω` each pixel's observations above the dark cut (the darkest
//! [`Robust::trim_dark`](super::Robust) of those above 0 are missing) and
//! `λ = 1/√max(n, P)`, solved by the inexact augmented-Lagrangian iteration
//! (Lin, Chen & Ma 2010). The singular-value thresholding works through the
//! `n x n` Gram matrix `X Xᵀ` and its eigen-decomposition (faer), so an
//! iteration costs two `n x n x P` products. The normals are the least-squares
//! solution of the recovered `A` on the observed entries.

use super::plan::{ChunkOut, Plan};
use super::*;
use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::{Accum, Mat, MatMut, MatRef, Side};
use rayon::prelude::*;

/// Most augmented-Lagrangian iterations.
const MAX_ITERATIONS: usize = 300;
/// Stop when `‖P_Ω(D - A - E)‖_F <= TOL ‖D‖_F`.
const TOL: f64 = 1e-6;
/// Growth of the penalty per iteration.
const RHO: f64 = 1.5;

/// The low-rank solve of every masked pixel, written into the output
/// buffers of [`solve`].
pub(super) fn solve_low_rank(
    plan: &Plan,
    images: &ArrayView4<'_, f32>,
    mask: Option<&ArrayView2<'_, bool>>,
    w: usize,
    out: ChunkOut<'_>,
) -> Result<()> {
    let ChunkOut {
        normals,
        albedo,
        solved,
        used,
        residual,
    } = out;
    let n = plan.n();
    let h = images.dim().1;
    let pixels: Vec<(usize, usize)> = (0..h)
        .flat_map(|r| (0..w).map(move |c| (r, c)))
        .filter(|&(r, c)| mask.is_none_or(|m| m[[r, c]]))
        .collect();
    let p = pixels.len();
    if p == 0 {
        return Ok(());
    }
    crate::limits::check_memory(
        &format!("the low-rank solve of {p} pixels x {n} lights"),
        crate::limits::bytes_of(&[4, n, p], 8),
    )?;
    // D, a column per pixel, with the missing entries (outside Ω) NaN; and
    // the iteration's first X, which is all of D.
    let mut d = crate::limits::try_vec("the low-rank solve", n * p, 0.0f64)?;
    let mut xa = crate::limits::try_vec("the low-rank solve", n * p, 0.0f64)?;
    d.par_chunks_mut(n)
        .zip(xa.par_chunks_mut(n))
        .zip(pixels.par_iter())
        .for_each_init(
            || Vec::<u32>::with_capacity(n),
            |order, ((d, x), &(r, c))| {
                for k in 0..n {
                    x[k] = plan.grey_at(images, k, r, c) as f64;
                }
                order.clear();
                order.extend(0..n as u32);
                order.sort_unstable_by(|&a, &b| x[a as usize].total_cmp(&x[b as usize]));
                let zeros = order
                    .iter()
                    .take_while(|&&k| !(x[k as usize] > 0.0))
                    .count();
                let lo = plan.robust.ranks(n - zeros, false).0 + zeros;
                d.fill(f64::NAN);
                for &k in &order[lo..] {
                    d[k as usize] = x[k as usize];
                }
            },
        );
    recover(&d, &mut xa, n, p)?;
    let omega: Vec<bool> = d.iter().map(|v| !v.is_nan()).collect();
    let d = |k: usize, j: usize| d[j * n + k];
    let a = |k: usize, j: usize| xa[j * n + k];

    // Normals from the recovered columns; residuals over Ω.
    for (j, &(r, c)) in pixels.iter().enumerate() {
        let px = r * w + c;
        // Least squares on the recovered values of the observed entries:
        // the completed ones carry no measurement, and a structured missing
        // pattern (attached shadows) need not complete to the truth.
        let (mut m, mut bv) = (Matrix3::zeros(), Vector3::zeros());
        for k in 0..n {
            if !omega[j * n + k] {
                continue;
            }
            let v = plan.v[k];
            let v = Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64);
            m += v * v.transpose();
            bv += v * a(k, j);
        }
        let g = super::kernels::solve_sym3(&m, &bv);
        let count = omega[j * n..(j + 1) * n].iter().filter(|&&o| o).count();
        used[px] = count.min(u16::MAX as usize) as u16;
        let Some(g) = g else {
            continue;
        };
        let rho = g.norm();
        if !(rho.is_finite() && rho > 0.0) {
            continue;
        }
        let nrm = g / rho;
        let (mut sq, mut num, mut den) = (0.0, [0.0f64; 3], 0.0);
        for k in 0..n {
            if !omega[j * n + k] {
                continue;
            }
            let v = plan.v[k];
            let s = v[0] as f64 * nrm[0] + v[1] as f64 * nrm[1] + v[2] as f64 * nrm[2];
            let e = s * rho - d(k, j);
            sq += e * e;
            if plan.per_channel {
                den += s * s;
                for (ch, nu) in num.iter_mut().enumerate() {
                    let i = images[[k, r, c, ch]] * plan.inv[k][ch];
                    *nu += s * super::plan::clamp_grey(i, f32::INFINITY) as f64;
                }
            }
        }
        for q in 0..3 {
            normals[px * 3 + q] = nrm[q] as f32;
        }
        if plan.per_channel {
            for ch in 0..3 {
                albedo[px * 3 + ch] = if den > 0.0 {
                    (num[ch] / den) as f32
                } else {
                    f32::NAN
                };
            }
        } else {
            albedo[px] = rho as f32;
        }
        solved[px] = true;
        residual[px] = (sq / count.max(1) as f64).sqrt() as f32;
    }
    Ok(())
}

/// The inexact augmented-Lagrangian iteration. `d` holds the observations
/// with the missing entries NaN; `xa` holds the first `X` (all of `D`) and
/// receives the low-rank `A` (both column-major, `n x P`). `X` and `A` share
/// that buffer: a missing entry's error is whatever `A` leaves, so its `X`
/// is the previous `A` and needs no update; the sparse errors `E` and the
/// multipliers `Y` are kept (and change) only on observed entries. The
/// elementwise updates run in parallel over pixel columns.
fn recover(d: &[f64], xa: &mut [f64], n: usize, p: usize) -> Result<()> {
    let lambda = 1.0 / (n.max(p) as f64).sqrt();
    // ‖D‖_F of every entry, observed or not (xa holds all of D now).
    let norm_d = xa.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(norm_d > 0.0) {
        xa.fill(0.0);
        return Ok(());
    }
    let spectral = top_singular_value(MatRef::from_column_major_slice(xa, n, p))?;
    let mut mu = 1.25 / spectral;
    let mu_max = mu * 1e7;
    let mut y = crate::limits::try_vec("the low-rank solve", n * p, 0.0f64)?;
    let mut e = crate::limits::try_vec("the low-rank solve", n * p, 0.0f64)?;
    let mut svt = Svt::new(n);
    for it in 0..MAX_ITERATIONS {
        let inv = 1.0 / mu;
        if it > 0 {
            xa.par_chunks_mut(n)
                .zip(d.par_chunks(n))
                .zip(e.par_chunks(n).zip(y.par_chunks(n)))
                .for_each(|((x, d), (e, y))| {
                    for k in 0..n {
                        if !d[k].is_nan() {
                            x[k] = d[k] - e[k] + y[k] * inv;
                        }
                    }
                });
        }
        svt.apply(MatMut::from_column_major_slice_mut(xa, n, p), inv)?;
        let s = lambda * inv;
        let err: f64 = e
            .par_chunks_mut(n)
            .zip(y.par_chunks_mut(n))
            .zip(d.par_chunks(n).zip(xa.par_chunks(n)))
            .map(|((e, y), (d, a))| {
                let mut err = 0.0;
                for k in 0..n {
                    if d[k].is_nan() {
                        continue;
                    }
                    let t = d[k] - a[k];
                    let u = t + y[k] * inv;
                    let ev = u.signum() * (u.abs() - s).max(0.0);
                    e[k] = ev;
                    let z = t - ev;
                    y[k] += mu * z;
                    err += z * z;
                }
                err
            })
            .sum();
        mu = (mu * RHO).min(mu_max);
        if err.sqrt() <= TOL * norm_d {
            break;
        }
    }
    Ok(())
}

/// The largest singular value of `d`.
fn top_singular_value(d: MatRef<'_, f64>) -> Result<f64> {
    let g = d * d.transpose();
    let eig = g
        .self_adjoint_eigen(Side::Lower)
        .map_err(|e| Error::parameter("images", format!("low-rank solve: {e:?}")))?;
    let s = eig.S().column_vector();
    let top = (0..s.nrows()).map(|i| s[i]).fold(0.0, f64::max);
    Ok(top.max(0.0).sqrt().max(f64::MIN_POSITIVE))
}

/// Singular-value thresholding `U max(Σ - τ, 0) Vᵀ` of `x`, through the
/// eigen-decomposition of the Gram matrix `x xᵀ` (lower half only): with
/// the `r` eigenvectors `U_r` whose singular values exceed `τ`, the result
/// is `U_r F U_rᵀ x`, `F = diag(max(σ - τ, 0) / σ)`: two `r x n x P`
/// products instead of one `n x n x P`.
struct Svt {
    gram: Mat<f64>,
    ur: Mat<f64>,
    b: Mat<f64>,
}

impl Svt {
    fn new(n: usize) -> Self {
        Svt {
            gram: Mat::zeros(n, n),
            ur: Mat::zeros(n, 0),
            b: Mat::zeros(0, 0),
        }
    }

    /// Replaces `x` by its thresholded reconstruction.
    fn apply(&mut self, mut x: MatMut<'_, f64>, tau: f64) -> Result<()> {
        let (n, p) = (x.nrows(), x.ncols());
        let par = faer::get_global_parallelism();
        triangular::matmul(
            self.gram.as_mut(),
            BlockStructure::TriangularLower,
            Accum::Replace,
            x.as_ref(),
            BlockStructure::Rectangular,
            x.as_ref().transpose(),
            BlockStructure::Rectangular,
            1.0,
            par,
        );
        let eig = self
            .gram
            .self_adjoint_eigen(Side::Lower)
            .map_err(|e| Error::parameter("images", format!("low-rank solve: {e:?}")))?;
        let (u, s) = (eig.U(), eig.S().column_vector());
        let keep: Vec<(usize, f64)> = (0..n)
            .filter_map(|i| {
                let sigma = s[i].max(0.0).sqrt();
                (sigma > tau).then(|| (i, (sigma - tau) / sigma))
            })
            .collect();
        let r = keep.len();
        if r == 0 {
            x.fill(0.0);
            return Ok(());
        }
        self.ur.resize_with(n, r, |_, _| 0.0);
        for (c, &(i, _)) in keep.iter().enumerate() {
            for k in 0..n {
                self.ur[(k, c)] = u[(k, i)];
            }
        }
        self.b.resize_with(r, p, |_, _| 0.0);
        matmul(
            self.b.as_mut(),
            Accum::Replace,
            self.ur.transpose(),
            x.as_ref(),
            1.0,
            par,
        );
        for (c, &(_, f)) in keep.iter().enumerate() {
            for j in 0..p {
                self.b[(c, j)] *= f;
            }
        }
        matmul(
            x,
            Accum::Replace,
            self.ur.as_ref(),
            self.b.as_ref(),
            1.0,
            par,
        );
        Ok(())
    }
}
