//! A non-Lambertian per-pixel model: isotropic, low-frequency reflectance as
//! a diffuse term plus a non-negative mix of fixed lobes in the half-vector
//! angle,
//!
//! `i_k = max(0, n · l_k) (c_0 + Σ_j c_j (n · h_k)^{e_j})`, `c >= 0`,
//!
//! with `h_k` the half vector of the light and the (orthographic) view
//! direction `(0, 0, 1)`. For a fixed normal the coefficients are a small
//! non-negative least-squares problem, solved exactly over the subsets of
//! active coefficients; the normal is refined by damped Gauss-Newton steps
//! in its tangent plane (two unknowns), alternating with the coefficients,
//! under Cauchy weights that discount cast shadows, inter-reflections and
//! sharp highlights the low-frequency model cannot follow. The fit uses each
//! pixel's non-zero observations below the bright cut (`trim_bright`); it
//! starts from the rank-trimmed Lambertian solution, from starts on a cone
//! around it and from the Lambertian fit on the fit's observations, and the
//! start with the lowest Cauchy loss wins.

use super::plan::Plan;
use super::robust::{MIN_SCALE, Pixel};
use nalgebra::Vector3;

/// The lobes' exponents `e_j` (widths from broad to a sharp sheen).
/// (`basis` and `brdf` expand these powers by squaring.)
pub(super) const EXPONENTS: [i32; 3] = [4, 16, 64];

/// Coefficients: the diffuse term and one per lobe.
const M: usize = 1 + EXPONENTS.len();

/// Most alternations of coefficients and normal per pixel.
const OUTER: usize = 30;

/// Alternations per start when several starts compete (the winner then
/// gets [`OUTER`]).
const SCOUT: usize = 3;

/// The normal has converged when its step is below this (radians).
const STEP: f64 = 1e-4;

/// Refines a pixel's normal from `g0` (the trimmed solution), the starts on
/// a cone around it and `g1` (the Lambertian fit on the fit's observations);
/// returns `(g, rms)` with `g = c_0 n`, the weights in `px.w`.
pub(super) fn refine(
    plan: &Plan,
    px: &mut Pixel,
    g0: Vector3<f64>,
    g1: Option<Vector3<f64>>,
    sigma0: f64,
) -> Option<(Vector3<f64>, f64)> {
    let starts = plan.robust.lobe_starts;
    let spread = plan.robust.lobe_spread as f64;
    let n0 = g0.normalize();
    let (t1, t2) = tangents(&n0);
    let mut best: Option<(f64, Vector3<f64>, [f64; M])> = None;
    for s in 0..=starts + 1 {
        let start = if s == 0 {
            n0
        } else if s == starts + 1 {
            match g1 {
                Some(g) => g.normalize(),
                None => break,
            }
        } else {
            let a = std::f64::consts::TAU * (s - 1) as f64 / starts as f64;
            (n0 + (t1 * a.cos() + t2 * a.sin()) * spread).normalize()
        };
        let iters = if starts == 0 { OUTER } else { SCOUT };
        if let Some((n, c)) = refine_from(plan, px, start, sigma0, iters) {
            let loss = cauchy_loss(plan, px, &n, &c, sigma0);
            if best.is_none_or(|b| loss < b.0) {
                best = Some((loss, n, c));
            }
        }
    }
    let (_, mut n, mut c) = best?;
    if starts > 0 {
        // The winner, refined to convergence.
        (n, c) = refine_from(plan, px, n, sigma0, OUTER).unwrap_or((n, c));
    }
    cauchy_loss(plan, px, &n, &c, sigma0);
    finish(plan, px, n, c)
}

/// The Cauchy loss of the model `(n, c)`; leaves its weights in `px.w`.
fn cauchy_loss(plan: &Plan, px: &mut Pixel, n: &Vector3<f64>, c: &[f64; M], sigma: f64) -> f64 {
    let cc = plan.robust.cauchy_c as f64;
    model_residuals(plan, px, n, c);
    let mut loss = 0.0;
    for t in 0..px.idx.len() {
        let k = px.idx[t] as usize;
        let u = px.r[k] / (sigma * cc);
        loss += (1.0 + u * u).ln();
        px.w[k] = 1.0 / (1.0 + u * u);
    }
    loss
}

fn refine_from(
    plan: &Plan,
    px: &mut Pixel,
    n0: Vector3<f64>,
    sigma0: f64,
    iterations: usize,
) -> Option<(Vector3<f64>, [f64; M])> {
    let mut n = n0.normalize();
    let sigma = sigma0;
    let cc = plan.robust.cauchy_c as f64;
    // Start: unit weights on the candidates, coefficients for the start normal.
    px.w.fill(0.0);
    for t in 0..px.idx.len() {
        px.w[px.idx[t] as usize] = 1.0;
    }
    let mut c = coefficients(plan, px, &n)?;
    let mut damping = 1e-3;
    for _ in 0..iterations {
        // Cauchy weights from the current residuals.
        model_residuals(plan, px, &n, &c);
        for t in 0..px.idx.len() {
            let k = px.idx[t] as usize;
            let u = px.r[k] / sigma;
            px.w[k] = 1.0 / (1.0 + (u / cc) * (u / cc));
        }
        c = coefficients(plan, px, &n).unwrap_or(c);
        let cost = weighted_cost(plan, px, &n, &c);
        // Gauss-Newton on the normal in its tangent plane.
        let (t1, t2) = tangents(&n);
        let (mut a11, mut a12, mut a22, mut b1, mut b2) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for &k in &px.idx {
            let k = k as usize;
            let w = px.w[k];
            let Some((model, grad)) = model_grad(plan, &n, &c, k) else {
                continue;
            };
            let r = model - plan_obs(px, k);
            let (j1, j2) = (grad.dot(&t1), grad.dot(&t2));
            a11 += w * j1 * j1;
            a12 += w * j1 * j2;
            a22 += w * j2 * j2;
            b1 -= w * j1 * r;
            b2 -= w * j2 * r;
        }
        let mut accepted = false;
        for _ in 0..8 {
            let d = damping * (a11 + a22).max(1e-300) * 0.5;
            let (m11, m22) = (a11 + d, a22 + d);
            let det = m11 * m22 - a12 * a12;
            if !(det > 0.0) {
                damping *= 10.0;
                continue;
            }
            let d1 = (m22 * b1 - a12 * b2) / det;
            let d2 = (m11 * b2 - a12 * b1) / det;
            let trial = (n + t1 * d1 + t2 * d2).normalize();
            if !trial.iter().all(|v| v.is_finite()) {
                damping *= 10.0;
                continue;
            }
            if weighted_cost(plan, px, &trial, &c) <= cost {
                let step = (trial - n).norm();
                n = trial;
                damping = (damping * 0.3).max(1e-9);
                accepted = true;
                if step < STEP {
                    return Some((n, c));
                }
                break;
            }
            damping *= 10.0;
        }
        if !accepted {
            break;
        }
    }
    Some((n, c))
}

fn finish(
    plan: &Plan,
    px: &mut Pixel,
    n: Vector3<f64>,
    c: [f64; M],
) -> Option<(Vector3<f64>, f64)> {
    let cost = weighted_cost(plan, px, &n, &c);
    let wsum: f64 = px.w.iter().sum();
    let mean = px.obs.iter().map(|&v| v as f64).sum::<f64>() / plan.n() as f64;
    let albedo = c[0].max(MIN_SCALE * mean.abs().max(f64::MIN_POSITIVE));
    let rms = if wsum > 0.0 {
        (cost / wsum).sqrt()
    } else {
        f64::NAN
    };
    n.iter().all(|v| v.is_finite()).then_some((n * albedo, rms))
}

#[inline(always)]
fn light(plan: &Plan, k: usize) -> Vector3<f64> {
    plan.l64[k]
}

#[inline(always)]
fn plan_obs(px: &Pixel, k: usize) -> f64 {
    px.obs[k] as f64
}

/// `ρ(x)` and `dρ/dx` for the coefficients `c`.
#[inline(always)]
fn brdf(c: &[f64; M], x: f64) -> (f64, f64) {
    let x2 = x * x;
    let x3 = x2 * x;
    let x4 = x2 * x2;
    let x15 = x4 * x4 * x4 * x3;
    let x16 = x15 * x;
    let x63 = x16 * x16 * x16 * x15;
    let rho = c[0] + c[1] * x4 + c[2] * x16 + c[3] * x63 * x;
    let d = 4.0 * c[1] * x3 + 16.0 * c[2] * x15 + 64.0 * c[3] * x63;
    (rho, d)
}

/// The model's value and gradient in `n` at observation `k` (`None` in
/// attached shadow, where both are zero).
#[inline(always)]
fn model_grad(
    plan: &Plan,
    n: &Vector3<f64>,
    c: &[f64; M],
    k: usize,
) -> Option<(f64, Vector3<f64>)> {
    let l = light(plan, k);
    let h = plan.half[k];
    let s = n.dot(&l);
    if s <= 0.0 {
        return None;
    }
    let x = n.dot(&h).clamp(0.0, 1.0);
    {
        let (rho, drho) = brdf(c, x);
        Some((s * rho, l * rho + h * (s * drho)))
    }
}

/// The basis `max(0, n · l) [1, x^e_1, ...]` of observation `k`.
#[inline(always)]
fn basis(plan: &Plan, n: &Vector3<f64>, k: usize) -> [f64; M] {
    let s = n.dot(&light(plan, k)).max(0.0);
    let x = n.dot(&plan.half[k]).clamp(0.0, 1.0);
    let mut a = [0.0; M];
    a[0] = s;
    // x^4, x^16, x^64 by squaring.
    let x2 = x * x;
    let x4 = x2 * x2;
    let x16 = x4 * x4 * x4 * x4;
    let x64 = x16 * x16 * x16 * x16;
    a[1] = s * x4;
    a[2] = s * x16;
    a[3] = s * x64;
    a
}

fn model_residuals(plan: &Plan, px: &mut Pixel, n: &Vector3<f64>, c: &[f64; M]) {
    for t in 0..px.idx.len() {
        let k = px.idx[t] as usize;
        let a = basis(plan, n, k);
        let model: f64 = a.iter().zip(c).map(|(a, c)| a * c).sum();
        px.r[k] = model - px.obs[k] as f64;
    }
}

fn weighted_cost(plan: &Plan, px: &Pixel, n: &Vector3<f64>, c: &[f64; M]) -> f64 {
    let mut cost = 0.0;
    for &k in &px.idx {
        let k = k as usize;
        let w = px.w[k];
        let a = basis(plan, n, k);
        let model: f64 = a.iter().zip(c).map(|(a, c)| a * c).sum();
        let r = model - px.obs[k] as f64;
        cost += w * r * r;
    }
    cost
}

/// Weighted non-negative least squares for the coefficients at normal `n`:
/// every subset of free coefficients is solved (at most 2^M small Cholesky
/// solves) and the feasible one with the lowest cost kept.
fn coefficients(plan: &Plan, px: &Pixel, n: &Vector3<f64>) -> Option<[f64; M]> {
    let m = M;
    let mut g = [[0.0f64; M]; M];
    let mut f = [0.0f64; M];
    for &k in &px.idx {
        let k = k as usize;
        let w = px.w[k];
        let a = basis(plan, n, k);
        let i = px.obs[k] as f64;
        for p in 0..m {
            f[p] += w * a[p] * i;
            for q in p..m {
                g[p][q] += w * a[p] * a[q];
            }
        }
    }
    let scale = (0..m).map(|p| g[p][p]).fold(0.0, f64::max);
    if !(scale > 0.0) {
        return None;
    }
    let (mut best, mut best_gain) = (None, 0.0);
    for set in 1u32..(1 << m) {
        let (mut free, mut len) = ([0usize; M], 0);
        for p in 0..m {
            if set & (1 << p) != 0 {
                free[len] = p;
                len += 1;
            }
        }
        let free = &free[..len];
        let Some(sol) = cholesky_solve(&g, &f, free, scale) else {
            continue;
        };
        if sol.iter().take(free.len()).any(|&v| v < 0.0) {
            continue;
        }
        // Cost = iᵀWi - cᵀf at the subset's optimum: the largest cᵀf wins.
        let gain: f64 = free.iter().zip(&sol).map(|(&p, &v)| v * f[p]).sum();
        if gain > best_gain {
            let mut c = [0.0; M];
            for (&p, &v) in free.iter().zip(&sol) {
                c[p] = v;
            }
            best = Some(c);
            best_gain = gain;
        }
    }
    best
}

/// Solves the sub-system of `g` (upper triangle) on `free` by Cholesky.
fn cholesky_solve(g: &[[f64; M]; M], f: &[f64; M], free: &[usize], scale: f64) -> Option<[f64; M]> {
    let m = free.len();
    let mut l = [[0.0f64; M]; M];
    for i in 0..m {
        for j in 0..=i {
            let (p, q) = (free[j].min(free[i]), free[j].max(free[i]));
            let mut s = g[p][q];
            for t in 0..j {
                s -= l[i][t] * l[j][t];
            }
            if i == j {
                if !(s > 1e-10 * scale) {
                    return None;
                }
                l[i][i] = s.sqrt();
            } else {
                l[i][j] = s / l[j][j];
            }
        }
    }
    let mut y = [0.0f64; M];
    for i in 0..m {
        let mut s = f[free[i]];
        for t in 0..i {
            s -= l[i][t] * y[t];
        }
        y[i] = s / l[i][i];
    }
    let mut x = [0.0f64; M];
    for i in (0..m).rev() {
        let mut s = y[i];
        for t in i + 1..m {
            s -= l[t][i] * x[t];
        }
        x[i] = s / l[i][i];
    }
    Some(x)
}

/// Two unit vectors spanning the tangent plane of `n`.
fn tangents(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let a = if n[0].abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let t1 = n.cross(&a).normalize();
    (t1, n.cross(&t1))
}
