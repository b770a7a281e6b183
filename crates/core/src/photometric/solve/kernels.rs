//! The per-pixel kernels: normal equations, the 3x3 solves, residuals and
//! the per-channel albedo, over the blocked buffers of a chunk.

use super::plan::*;
use super::*;

pub(super) const ZERO: [f32; LANES] = [0.0; LANES];

/// Lanes `at..at + LANES` of a buffer as an array (zeros past the end, which
/// the callers never reach).
#[inline(always)]
pub(super) fn lanes(x: &[f32], at: usize) -> &[f32; LANES] {
    x.get(at..at + LANES)
        .and_then(|s| s.try_into().ok())
        .unwrap_or(&ZERO)
}

/// Least squares in one pass: `b = Vᵀ i` and `Σ i²` accumulated in f64, so
/// the residual `Σ i² - gᵀ b` (exact for the least-squares `g`) keeps its
/// precision.
pub(super) fn least_squares(plan: &Plan, s: &mut Scratch, mp: usize) {
    fit(&mut s.acc64, 4 * mp);
    least_squares_kernel(&s.grey, &plan.coef64, mp, &mut s.acc64);
    least_squares_finish(plan, s, mp);
}

/// The per-pixel least-squares answers from the accumulators `acc64`.
pub(super) fn least_squares_finish(plan: &Plan, s: &mut Scratch, mp: usize) {
    let n = plan.n();
    for v in [&mut s.gx, &mut s.gy, &mut s.gz, &mut s.sq] {
        fit(v, mp);
    }
    fit(&mut s.ok, mp);
    fit(&mut s.count, mp);
    s.count.fill(n as f32);
    let acc = &s.acc64;
    for j in 0..mp {
        let b = Vector3::new(acc[j], acc[mp + j], acc[2 * mp + j]);
        let g = plan.gram_inv * b;
        let r = g.norm();
        let ok = r.is_finite() && r > 0.0;
        let sq = (acc[3 * mp + j] - g.dot(&b)).max(0.0) / n as f64;
        s.gx[j] = g[0] as f32;
        s.gy[j] = g[1] as f32;
        s.gz[j] = g[2] as f32;
        s.ok[j] = ok;
        s.sq[j] = sq.sqrt() as f32;
    }
}

/// `acc = [Σ v_x i | Σ v_y i | Σ v_z i | Σ i²]` per pixel in f64.
#[multiversion::multiversion(targets = "simd")]
pub(super) fn least_squares_kernel(grey: &[f32], coef: &[[f64; 4]], mp: usize, acc: &mut [f64]) {
    let n = coef.len();
    for b in 0..mp / LANES {
        let base = b * n * LANES;
        let mut a = [[0.0f64; LANES]; 4];
        for (k, c) in coef.iter().enumerate() {
            let x = lanes(grey, base + k * LANES);
            for q in 0..LANES {
                let xv = x[q] as f64;
                a[0][q] = c[0].mul_add(xv, a[0][q]);
                a[1][q] = c[1].mul_add(xv, a[1][q]);
                a[2][q] = c[2].mul_add(xv, a[2][q]);
                a[3][q] = xv.mul_add(xv, a[3][q]);
            }
        }
        for (r, row) in a.iter().enumerate() {
            let at = r * mp + b * LANES;
            if let Some(dst) = acc.get_mut(at..at + LANES) {
                dst.copy_from_slice(row);
            }
        }
    }
}

/// Accumulates `Σ w v vᵀ`, `Σ w i v` and the count of `w > 0`.
pub(super) fn accumulate(plan: &Plan, s: &mut Scratch, mp: usize) {
    fit(&mut s.acc, 10 * mp);
    if plan.method == Method::ShadowTrick {
        accumulate_shadow(&plan.v, &plan.vv, &s.grey, mp, &mut s.acc);
    } else {
        accumulate_flags(&plan.v, &plan.vv, &s.grey, &s.flags, mp, &mut s.acc);
    }
}

/// The weighted normal equations into `acc[q * mp + j]`: weight `i²`
/// (shadow trick) or, with `FLAGS`, the 0/1 flags.
#[inline(always)]
pub(super) fn accumulate_weighted<const FLAGS: bool>(
    v: &[[f32; 3]],
    vv: &[[f32; 6]],
    grey: &[f32],
    flags: &[f32],
    mp: usize,
    acc: &mut [f32],
) {
    let n = v.len();
    for b in 0..mp / LANES {
        let base = b * n * LANES;
        let mut a = [[0.0f32; LANES]; 10];
        for (k, (vk, vvk)) in v.iter().zip(vv).enumerate() {
            let x = lanes(grey, base + k * LANES);
            let f = if FLAGS {
                lanes(flags, base + k * LANES)
            } else {
                &ZERO
            };
            for q in 0..LANES {
                let w = if FLAGS { f[q] } else { x[q] * x[q] };
                for c in 0..6 {
                    a[c][q] = w.mul_add(vvk[c], a[c][q]);
                }
                let wi = w * x[q];
                for c in 0..3 {
                    a[6 + c][q] = wi.mul_add(vk[c], a[6 + c][q]);
                }
                a[9][q] += if w > 0.0 { 1.0 } else { 0.0 };
            }
        }
        for (r, row) in a.iter().enumerate() {
            let at = r * mp + b * LANES;
            if let Some(dst) = acc.get_mut(at..at + LANES) {
                dst.copy_from_slice(row);
            }
        }
    }
}

#[multiversion::multiversion(targets = "simd")]
pub(super) fn accumulate_shadow(
    v: &[[f32; 3]],
    vv: &[[f32; 6]],
    grey: &[f32],
    mp: usize,
    acc: &mut [f32],
) {
    accumulate_weighted::<false>(v, vv, grey, &[], mp, acc);
}

#[multiversion::multiversion(targets = "simd")]
pub(super) fn accumulate_flags(
    v: &[[f32; 3]],
    vv: &[[f32; 6]],
    grey: &[f32],
    flags: &[f32],
    mp: usize,
    acc: &mut [f32],
) {
    accumulate_weighted::<true>(v, vv, grey, flags, mp, acc);
}

/// Turns the accumulated normal equations into `g` per pixel.
pub(super) fn solve_pixels(_plan: &Plan, s: &mut Scratch, mp: usize) {
    for v in [&mut s.gx, &mut s.gy, &mut s.gz, &mut s.count] {
        fit(v, mp);
    }
    fit(&mut s.ok, mp);
    let acc = &s.acc;
    for j in 0..mp {
        let q = |i: usize| acc[i * mp + j] as f64;
        let a = Matrix3::new(q(0), q(1), q(2), q(1), q(3), q(4), q(2), q(4), q(5));
        let b = Vector3::new(q(6), q(7), q(8));
        let g = solve_sym3(&a, &b).filter(|g| {
            let r = g.norm();
            r.is_finite() && r > 0.0
        });
        s.count[j] = acc[9 * mp + j];
        let (x, y, z, ok) = match g {
            Some(g) => (g[0] as f32, g[1] as f32, g[2] as f32, true),
            None => (0.0, 0.0, 0.0, false),
        };
        s.gx[j] = x;
        s.gy[j] = y;
        s.gz[j] = z;
        s.ok[j] = ok;
    }
}

/// Solves a symmetric positive-definite 3x3 system, or `None` if it is
/// (numerically) singular: `det(A) <= SINGULAR (tr A / 3)³`. Explicit
/// adjugate in f64, no allocation.
pub(crate) fn solve_sym3(a: &Matrix3<f64>, b: &Vector3<f64>) -> Option<Vector3<f64>> {
    let (a00, a01, a02, a11, a12, a22) = (
        a[(0, 0)],
        a[(0, 1)],
        a[(0, 2)],
        a[(1, 1)],
        a[(1, 2)],
        a[(2, 2)],
    );
    let c00 = a11 * a22 - a12 * a12;
    let c01 = a02 * a12 - a01 * a22;
    let c02 = a01 * a12 - a02 * a11;
    let det = a00 * c00 + a01 * c01 + a02 * c02;
    let tr = (a00 + a11 + a22) / 3.0;
    if !(tr > 0.0 && det > SINGULAR * tr * tr * tr) {
        return None;
    }
    let c11 = a00 * a22 - a02 * a02;
    let c12 = a01 * a02 - a00 * a12;
    let c22 = a00 * a11 - a01 * a01;
    let inv = 1.0 / det;
    Some(Vector3::new(
        (c00 * b[0] + c01 * b[1] + c02 * b[2]) * inv,
        (c01 * b[0] + c11 * b[1] + c12 * b[2]) * inv,
        (c02 * b[0] + c12 * b[1] + c22 * b[2]) * inv,
    ))
}

/// RMS residual over the observations used (weight > 0), into `s.sq`.
pub(super) fn residuals(plan: &Plan, s: &mut Scratch, mp: usize) {
    fit(&mut s.sq, mp);
    let g = (&s.gx[..mp], &s.gy[..mp], &s.gz[..mp]);
    if plan.method == Method::ShadowTrick {
        residual_lit(&plan.v, &s.grey, g, &mut s.sq);
    } else {
        residual_flags(&plan.v, &s.grey, &s.flags, g, &mut s.sq);
    }
    for j in 0..mp {
        s.sq[j] = (s.sq[j] / s.count[j].max(1.0)).sqrt();
    }
}

pub(super) type G<'a> = (&'a [f32], &'a [f32], &'a [f32]);

/// `sq[j] = Σ_k u (v_k · g_j - i_kj)²` with `u` = 1 where `i > 0` or, with
/// `FLAGS`, the 0/1 flags.
#[inline(always)]
pub(super) fn add_residual<const FLAGS: bool>(
    v: &[[f32; 3]],
    grey: &[f32],
    flags: &[f32],
    g: G<'_>,
    sq: &mut [f32],
) {
    let n = v.len();
    for b in 0..sq.len() / LANES {
        let base = b * n * LANES;
        let (gx, gy, gz) = (
            *lanes(g.0, b * LANES),
            *lanes(g.1, b * LANES),
            *lanes(g.2, b * LANES),
        );
        let mut acc = [0.0f32; LANES];
        for (k, &[vx, vy, vz]) in v.iter().enumerate() {
            let x = lanes(grey, base + k * LANES);
            let f = if FLAGS {
                lanes(flags, base + k * LANES)
            } else {
                &ZERO
            };
            for q in 0..LANES {
                let r = vx.mul_add(gx[q], vy.mul_add(gy[q], vz * gz[q])) - x[q];
                let u = if FLAGS {
                    f[q]
                } else if x[q] > 0.0 {
                    1.0
                } else {
                    0.0
                };
                acc[q] = (u * r).mul_add(r, acc[q]);
            }
        }
        if let Some(dst) = sq.get_mut(b * LANES..(b + 1) * LANES) {
            dst.copy_from_slice(&acc);
        }
    }
}

#[multiversion::multiversion(targets = "simd")]
pub(super) fn residual_lit<'a>(v: &[[f32; 3]], grey: &[f32], g: G<'a>, sq: &mut [f32]) {
    add_residual::<false>(v, grey, &[], g, sq);
}

#[multiversion::multiversion(targets = "simd")]
pub(super) fn residual_flags<'a>(
    v: &[[f32; 3]],
    grey: &[f32],
    flags: &[f32],
    g: G<'a>,
    sq: &mut [f32],
) {
    add_residual::<true>(v, grey, flags, g, sq);
}

/// Per-channel albedo given the solved normals (see [`ColourMode::PerChannel`]):
/// `ρ_c = Σ w s_k i_ck / Σ w s_k²`, into `s.acc[j * 3 + c]`.
pub(super) fn per_channel_albedo(plan: &Plan, s: &mut Scratch, mp: usize) {
    let n = plan.n();
    let mut out = vec![f32::NAN; 3 * mp];
    for j in 0..mp {
        if !s.ok[j] {
            continue;
        }
        let (x, y, z) = (s.gx[j], s.gy[j], s.gz[j]);
        let rho = (x * x + y * y + z * z).sqrt();
        let nrm = [x / rho, y / rho, z / rho];
        let (mut num, mut den) = ([0.0f32; 3], 0.0f32);
        for k in 0..n {
            let idx = at(n, k, j);
            // Threshold flags are 0/1; the robust methods leave their
            // final weights in the same buffer.
            let wgt = match plan.method {
                Method::LeastSquares => 1.0,
                Method::ShadowTrick => {
                    if s.grey[idx] > 0.0 {
                        1.0
                    } else {
                        0.0
                    }
                }
                _ => s.flags[idx],
            };
            if wgt == 0.0 {
                continue;
            }
            let [vx, vy, vz] = plan.v[k];
            let sh = vx * nrm[0] + vy * nrm[1] + vz * nrm[2];
            den += wgt * sh * sh;
            for (ch, nu) in num.iter_mut().enumerate() {
                *nu += wgt * sh * s.chan[ch * n * mp + idx];
            }
        }
        for ch in 0..3 {
            out[j * 3 + ch] = if den > 0.0 { num[ch] / den } else { f32::NAN };
        }
    }
    fit(&mut s.acc, 3 * mp);
    s.acc[..3 * mp].copy_from_slice(&out);
}
