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
//! solution of the recovered `A` on the observed entries, where `A = D - E`.

use super::plan::{ChunkOut, Plan};
use super::*;
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par, Side};
use rayon::prelude::*;

/// Most augmented-Lagrangian iterations.
const MAX_ITERATIONS: usize = 300;
/// Stop when `‖P_Ω(D - A - E)‖_F <= TOL ‖D‖_F`.
const TOL: f64 = 1e-6;
/// Fewest pixels per block of the Gram product.
const GRAM_BLOCK_MIN: usize = 4096;
/// Growth of the penalty per iteration.
const RHO: f64 = 1.5;

/// The low-rank solve of every masked pixel, written into the output
/// buffers of [`solve`].
pub(super) fn solve_low_rank<S: Source + ?Sized>(
    plan: &Plan,
    images: &S,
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
    let h = images.dims().1;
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
        crate::limits::bytes_of(&[5, n, p], 4),
    )?;
    // D, a column per pixel, with the missing entries (outside Ω) NaN; and
    // the iteration's first X, which is all of D.
    let mut d = crate::limits::try_vec("the low-rank solve", n * p, 0.0f32)?;
    let mut xa = crate::limits::try_vec("the low-rank solve", n * p, 0.0f32)?;
    d.par_chunks_mut(n)
        .zip(xa.par_chunks_mut(n))
        .zip(pixels.par_iter())
        .for_each_init(
            || Vec::<u32>::with_capacity(n),
            |order, ((d, x), &(r, c))| {
                for k in 0..n {
                    x[k] = plan.grey_at(images, k, r, c);
                }
                order.clear();
                order.extend(0..n as u32);
                order.sort_unstable_by(|&a, &b| x[a as usize].total_cmp(&x[b as usize]));
                let zeros = order
                    .iter()
                    .take_while(|&&k| !(x[k as usize] > 0.0))
                    .count();
                let lo = plan.robust.ranks(n - zeros, false).0 + zeros;
                d.fill(f32::NAN);
                for &k in &order[lo..] {
                    d[k as usize] = x[k as usize];
                }
            },
        );
    recover(&d, &mut xa, n, p)?;
    // Normals from the recovered columns (in parallel), then written out.
    let fits: Vec<Fitted> = pixels
        .par_iter()
        .zip(d.par_chunks(n).zip(xa.par_chunks(n)))
        .map(|(&(r, c), (d, a))| fit_column(plan, images, r, c, d, a))
        .collect();
    for (&(r, c), f) in pixels.iter().zip(&fits) {
        let px = r * w + c;
        used[px] = f.count.min(u16::MAX as usize) as u16;
        let Some((nrm, rho, rms, rgb)) = f.fit else {
            continue;
        };
        normals[px * 3..px * 3 + 3].copy_from_slice(&nrm);
        if plan.per_channel {
            albedo[px * 3..px * 3 + 3].copy_from_slice(&rgb);
        } else {
            albedo[px] = rho;
        }
        solved[px] = true;
        residual[px] = rms;
    }
    Ok(())
}

/// One pixel's result: its observed count and, when solved, its normal,
/// grey albedo, residual RMS and colour albedo.
struct Fitted {
    count: usize,
    fit: Option<([f32; 3], f32, f32, [f32; 3])>,
}

/// Least squares on the recovered values `a` of the observed entries of a
/// pixel column `d` (NaN where missing): the completed entries carry no
/// measurement, and a structured missing pattern (attached shadows) need
/// not complete to the truth. The residual is over the observed entries.
fn fit_column<S: Source + ?Sized>(
    plan: &Plan,
    images: &S,
    r: usize,
    c: usize,
    d: &[f32],
    a: &[f32],
) -> Fitted {
    let n = d.len();
    let (mut m, mut bv) = (Matrix3::zeros(), Vector3::zeros());
    let mut count = 0;
    for k in 0..n {
        if d[k].is_nan() {
            continue;
        }
        count += 1;
        let v = plan.v[k];
        let v = Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64);
        m += v * v.transpose();
        bv += v * a[k] as f64;
    }
    let none = Fitted { count, fit: None };
    let Some(g) = super::kernels::solve_sym3(&m, &bv) else {
        return none;
    };
    let rho = g.norm();
    if !(rho.is_finite() && rho > 0.0) {
        return none;
    }
    let nrm = g / rho;
    let (mut sq, mut num, mut den) = (0.0, [0.0f64; 3], 0.0);
    for k in 0..n {
        if d[k].is_nan() {
            continue;
        }
        let v = plan.v[k];
        let s = v[0] as f64 * nrm[0] + v[1] as f64 * nrm[1] + v[2] as f64 * nrm[2];
        let e = s * rho - d[k] as f64;
        sq += e * e;
        if plan.per_channel {
            den += s * s;
            for (ch, nu) in num.iter_mut().enumerate() {
                let i = images.value(k, r, c, ch) * plan.inv[k][ch];
                *nu += s * super::plan::clamp_grey(i, f32::INFINITY) as f64;
            }
        }
    }
    let rgb = num.map(|v| {
        if den > 0.0 {
            (v / den) as f32
        } else {
            f32::NAN
        }
    });
    let rms = (sq / count.max(1) as f64).sqrt() as f32;
    Fitted {
        count,
        fit: Some((
            [nrm[0] as f32, nrm[1] as f32, nrm[2] as f32],
            rho as f32,
            rms,
            rgb,
        )),
    }
}

/// The inexact augmented-Lagrangian iteration. `d` holds the observations
/// with the missing entries NaN; `xa` holds the first `X` (all of `D`) and
/// receives the low-rank `A` (both column-major, `n x P`, single precision:
/// the data are, and half the memory traffic and twice the SIMD width of
/// the `n x n x P` products are what the iteration's time is). `X` and `A`
/// share that buffer: a missing entry's error is whatever `A` leaves, so its
/// `X` is the previous `A` and needs no update; the sparse errors `E` and
/// the multipliers `Y` are kept (and change) only on observed entries. The
/// elementwise updates run in parallel over pixel columns, the update of
/// `E` and `Y` fused with the next iteration's `X`. Norms and the `n x n`
/// eigen-decomposition are in double precision.
fn recover(d: &[f32], xa: &mut [f32], n: usize, p: usize) -> Result<()> {
    let lambda = 1.0 / (n.max(p) as f64).sqrt();
    // ‖D‖_F of every entry, observed or not (xa holds all of D now).
    let norm_d = xa
        .par_chunks(n)
        .map(|x| x.iter().map(|&v| v as f64 * v as f64).sum::<f64>())
        .sum::<f64>()
        .sqrt();
    if !(norm_d > 0.0) {
        xa.fill(0.0);
        return Ok(());
    }
    let mut svt = Svt::new(n, p)?;
    let spectral = svt.top_singular_value(MatRef::from_column_major_slice(xa, n, p))?;
    let mut mu = 1.25 / spectral;
    let mu_max = mu * 1e7;
    let mut y = crate::limits::try_vec("the low-rank solve", n * p, 0.0f32)?;
    let mut e = crate::limits::try_vec("the low-rank solve", n * p, 0.0f32)?;
    for _ in 0..MAX_ITERATIONS {
        let inv = 1.0 / mu;
        svt.apply(MatMut::from_column_major_slice_mut(xa, n, p), inv)?;
        let s = (lambda * inv) as f32;
        let (mu32, next) = (mu as f32, (1.0 / (mu * RHO).min(mu_max)) as f32);
        // E and Y from A; the error; and, in the same pass, the next X.
        let err: f64 = e
            .par_chunks_mut(n)
            .zip(y.par_chunks_mut(n))
            .zip(d.par_chunks(n).zip(xa.par_chunks_mut(n)))
            .map(|((e, y), (d, a))| {
                let mut err = 0.0f64;
                for k in 0..n {
                    if d[k].is_nan() {
                        continue;
                    }
                    let t = d[k] - a[k];
                    let u = t + y[k] * inv as f32;
                    let ev = u.signum() * (u.abs() - s).max(0.0);
                    let z = t - ev;
                    let yk = y[k] + mu32 * z;
                    e[k] = ev;
                    y[k] = yk;
                    err += z as f64 * z as f64;
                    // The next X (undone below when the iteration stops).
                    a[k] = d[k] - ev + yk * next;
                }
                err
            })
            .sum();
        mu = (mu * RHO).min(mu_max);
        if err.sqrt() <= TOL * norm_d {
            break;
        }
    }
    // The observed entries of A are D - E, which meets the constraint
    // exactly (the iteration's A misses it by its last Z, below TOL).
    xa.par_chunks_mut(n)
        .zip(d.par_chunks(n).zip(e.par_chunks(n)))
        .for_each(|(a, (d, e))| {
            for k in 0..n {
                if !d[k].is_nan() {
                    a[k] = d[k] - e[k];
                }
            }
        });
    Ok(())
}

/// Singular-value thresholding `U max(Σ - τ, 0) Vᵀ` of `x`, through the
/// eigen-decomposition of the Gram matrix `x xᵀ` (single precision
/// products, the `n x n` eigen-decomposition in double): with the
/// `r` eigenvectors `U_r` whose singular values exceed `τ`, the result is
/// `U_r F U_rᵀ x`, `F = diag(max(σ - τ, 0) / σ)`: two `r x n x P` products
/// instead of one `n x n x P`.
struct Svt {
    gram: Mat<f32>,
    ur: Mat<f32>,
    urf: Mat<f32>,
    /// `F U_rᵀ x`, `r x P` (grown to the largest `r` seen).
    b: Vec<f32>,
}

impl Svt {
    fn new(n: usize, p: usize) -> Result<Self> {
        let mut b = crate::limits::try_vec("the low-rank solve", 0, 0.0f32)?;
        b.try_reserve_exact(n * p).map_err(|_| Error::TooLarge {
            what: "the low-rank solve".into(),
            message: format!(
                "cannot allocate {}: out of memory",
                crate::limits::human(crate::limits::bytes_of(&[n, p], 4))
            ),
        })?;
        Ok(Svt {
            gram: Mat::zeros(n, n),
            ur: Mat::zeros(n, 0),
            urf: Mat::zeros(n, 0),
            b,
        })
    }

    /// The eigen-decomposition of `x xᵀ`.
    fn eigen(
        &mut self,
        x: MatRef<'_, f32>,
    ) -> Result<faer::linalg::solvers::SelfAdjointEigen<f64>> {
        let n = x.nrows();
        // The product's inner dimension is the long one (P) and its output
        // small, so it is split over blocks of pixels, each block's partial
        // Gram computed sequentially (faer's general kernel runs the full
        // square faster than its triangular one the lower half) and summed.
        let p = x.ncols();
        let blocks = (2 * rayon::current_num_threads()).clamp(1, p.div_ceil(GRAM_BLOCK_MIN).max(1));
        let step = p.div_ceil(blocks);
        let zero = || Mat::<f32>::zeros(n, n);
        let g = (0..blocks)
            .into_par_iter()
            .map(|b| {
                let (lo, hi) = (b * step, ((b + 1) * step).min(p));
                let mut g = zero();
                if lo < hi {
                    let xb = x.subcols(lo, hi - lo);
                    matmul(
                        g.as_mut(),
                        Accum::Replace,
                        xb,
                        xb.transpose(),
                        1.0,
                        Par::Seq,
                    );
                }
                g
            })
            .reduce(zero, |a, b| a + b);
        self.gram = g;
        let g = Mat::<f64>::from_fn(n, n, |i, j| self.gram[(i, j)] as f64);
        g.self_adjoint_eigen(Side::Lower)
            .map_err(|e| Error::parameter("images", format!("low-rank solve: {e:?}")))
    }

    /// The largest singular value of `x`.
    fn top_singular_value(&mut self, x: MatRef<'_, f32>) -> Result<f64> {
        let eig = self.eigen(x)?;
        let s = eig.S().column_vector();
        let top = (0..s.nrows()).map(|i| s[i]).fold(0.0, f64::max);
        Ok(top.max(0.0).sqrt().max(f64::MIN_POSITIVE))
    }

    /// Replaces `x` by its thresholded reconstruction.
    fn apply(&mut self, mut x: MatMut<'_, f32>, tau: f64) -> Result<()> {
        let (n, p) = (x.nrows(), x.ncols());
        let par = faer::get_global_parallelism();
        let eig = self.eigen(x.as_ref())?;
        let (u, s) = (eig.U(), eig.S().column_vector());
        let keep: Vec<(usize, f32)> = (0..n)
            .filter_map(|i| {
                let sigma = s[i].max(0.0).sqrt();
                (sigma > tau).then(|| (i, ((sigma - tau) / sigma) as f32))
            })
            .collect();
        let r = keep.len();
        if r == 0 {
            x.fill(0.0);
            return Ok(());
        }
        // U_r and U_r F.
        self.ur.resize_with(n, r, |_, _| 0.0);
        self.urf.resize_with(n, r, |_, _| 0.0);
        for (c, &(i, f)) in keep.iter().enumerate() {
            for k in 0..n {
                self.ur[(k, c)] = u[(k, i)] as f32;
                self.urf[(k, c)] = u[(k, i)] as f32 * f;
            }
        }
        if self.b.len() < r * p {
            // Within the capacity reserved in `new`: only the new pages are
            // touched.
            self.b.resize(r * p, 0.0);
        }
        let mut b = MatMut::from_column_major_slice_mut(&mut self.b[..r * p], r, p);
        matmul(
            b.as_mut(),
            Accum::Replace,
            self.urf.transpose(),
            x.as_ref(),
            1.0,
            par,
        );
        matmul(x, Accum::Replace, self.ur.as_ref(), b.as_ref(), 1.0, par);
        Ok(())
    }
}
