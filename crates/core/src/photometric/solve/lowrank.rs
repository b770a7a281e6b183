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
use faer::{Mat, Side};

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
        crate::limits::bytes_of(&[5, n, p], 8),
    )?;
    // D and Ω, a column per pixel.
    let mut d = Mat::<f64>::zeros(n, p);
    let mut omega = vec![false; n * p];
    let mut order: Vec<u32> = Vec::with_capacity(n);
    for (j, &(r, c)) in pixels.iter().enumerate() {
        for k in 0..n {
            d[(k, j)] = plan.grey_at(images, k, r, c) as f64;
        }
        order.clear();
        order.extend(0..n as u32);
        order.sort_unstable_by(|&a, &b| d[(a as usize, j)].total_cmp(&d[(b as usize, j)]));
        let zeros = order
            .iter()
            .take_while(|&&k| !(d[(k as usize, j)] > 0.0))
            .count();
        let lo = plan.robust.ranks(n - zeros, false).0 + zeros;
        for &k in &order[lo..] {
            omega[j * n + k as usize] = true;
        }
    }
    let (a, _) = recover(&d, &omega)?;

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
            bv += v * a[(k, j)];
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
            let e = s * rho - d[(k, j)];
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

/// The inexact augmented-Lagrangian iteration; returns the low-rank `A` and
/// the sparse errors `E` (exactly zero where an observed entry is an inlier).
fn recover(d: &Mat<f64>, omega: &[bool]) -> Result<(Mat<f64>, Mat<f64>)> {
    let (n, p) = (d.nrows(), d.ncols());
    let lambda = 1.0 / (n.max(p) as f64).sqrt();
    let norm_d = d.norm_l2();
    if !(norm_d > 0.0) {
        return Ok((Mat::zeros(n, p), Mat::zeros(n, p)));
    }
    let spectral = top_singular_value(d)?;
    let mut mu = 1.25 / spectral;
    let mu_max = mu * 1e7;
    let mut y = Mat::<f64>::zeros(n, p);
    let mut e = Mat::<f64>::zeros(n, p);
    let mut x = Mat::<f64>::zeros(n, p);
    let mut a = Mat::<f64>::zeros(n, p);
    for _ in 0..MAX_ITERATIONS {
        for j in 0..p {
            for k in 0..n {
                x[(k, j)] = d[(k, j)] - e[(k, j)] + y[(k, j)] / mu;
            }
        }
        a = svt(&x, 1.0 / mu)?;
        let mut err = 0.0;
        for j in 0..p {
            for k in 0..n {
                let t = d[(k, j)] - a[(k, j)];
                if omega[j * n + k] {
                    let u = t + y[(k, j)] / mu;
                    let s = lambda / mu;
                    let ev = u.signum() * (u.abs() - s).max(0.0);
                    e[(k, j)] = ev;
                    let z = t - ev;
                    y[(k, j)] += mu * z;
                    err += z * z;
                } else {
                    // Missing: the error takes whatever A leaves.
                    e[(k, j)] = t;
                }
            }
        }
        mu = (mu * RHO).min(mu_max);
        if err.sqrt() <= TOL * norm_d {
            break;
        }
    }
    Ok((a, e))
}

/// The largest singular value of `d`.
fn top_singular_value(d: &Mat<f64>) -> Result<f64> {
    let g = d * d.transpose();
    let eig = g
        .self_adjoint_eigen(Side::Lower)
        .map_err(|e| Error::parameter("images", format!("low-rank solve: {e:?}")))?;
    let s = eig.S().column_vector();
    let top = (0..s.nrows()).map(|i| s[i]).fold(0.0, f64::max);
    Ok(top.max(0.0).sqrt().max(f64::MIN_POSITIVE))
}

/// Singular-value thresholding: `U max(Σ - τ, 0) Vᵀ` of `x`, through the
/// eigen-decomposition of `x xᵀ`: `U f(Σ) Uᵀ x` with `f(σ) = max(σ - τ, 0)/σ`.
fn svt(x: &Mat<f64>, tau: f64) -> Result<Mat<f64>> {
    let n = x.nrows();
    let g = x * x.transpose();
    let eig = g
        .self_adjoint_eigen(Side::Lower)
        .map_err(|e| Error::parameter("images", format!("low-rank solve: {e:?}")))?;
    let (u, s) = (eig.U(), eig.S().column_vector());
    let mut us = Mat::<f64>::zeros(n, n);
    for i in 0..n {
        let sigma = s[i].max(0.0).sqrt();
        let f = if sigma > tau {
            (sigma - tau) / sigma
        } else {
            0.0
        };
        for k in 0..n {
            us[(k, i)] = u[(k, i)] * f;
        }
    }
    let w = &us * u.transpose();
    Ok(&w * x)
}
