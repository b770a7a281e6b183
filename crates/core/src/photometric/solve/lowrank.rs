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
/// `X` is the previous `A` and needs no update; the multipliers `Y` are kept
/// (and change) only on observed entries, and the sparse errors `E` are not
/// kept at all (the next `X` is `D - E + Y/μ`, so `D - E` is read back from
/// it at the end).
///
/// An iteration is one pass over `X` for `F U_rᵀ X` and one fused pass over
/// blocks of pixel columns that stay in cache: the block of `A = U_r (F
/// U_rᵀ X)`, the updates of `E` and `Y`, the error, the next `X` and that
/// block's share of the next Gram matrix `X Xᵀ` (summed in double
/// precision). Norms and the `n x n` eigen-decomposition are in double
/// precision.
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
    // The Gram matrix of the first X (all of D) gives the spectral norm too.
    let mut gram = gram_of(MatRef::from_column_major_slice(xa, n, p));
    let mut eig = eigen(&gram)?;
    let spectral = {
        let s = eig.S().column_vector();
        let top = (0..s.nrows()).map(|i| s[i]).fold(0.0, f64::max);
        top.max(0.0).sqrt().max(f64::MIN_POSITIVE)
    };
    let mut mu = 1.25 / spectral;
    let mu_max = mu * 1e7;
    let mut y = crate::limits::try_vec_par("the low-rank solve", n * p, 0.0f32)?;
    let mut next = (1.0 / mu) as f32;
    for iteration in 0..MAX_ITERATIONS {
        if iteration > 0 {
            eig = eigen(&gram)?;
        }
        let inv = 1.0 / mu;
        let r = svt.threshold(&eig, inv);
        svt.project(MatRef::from_column_major_slice(xa, n, p), r);
        next = (1.0 / (mu * RHO).min(mu_max)) as f32;
        let step = Step {
            inv: inv as f32,
            shrink: (lambda * inv) as f32,
            mu: mu as f32,
            next,
        };
        let (err, g) = svt.fused(d, xa, &mut y, n, r, step);
        gram = g;
        mu = (mu * RHO).min(mu_max);
        if err.sqrt() <= TOL * norm_d {
            break;
        }
    }
    // The observed entries of A are D - E, which meets the constraint
    // exactly (the iteration's A misses it by its last Z, below TOL): the
    // last pass left D - E + Y/μ there.
    xa.par_chunks_mut(n)
        .zip(d.par_chunks(n).zip(y.par_chunks(n)))
        .for_each(|(a, (d, y))| {
            for k in 0..n {
                if !d[k].is_nan() {
                    a[k] -= y[k] * next;
                }
            }
        });
    Ok(())
}

/// Pixel columns per block of the fused pass (a block of `X`, `D` and `Y`
/// is 3 x 96 KB at 96 lights: within a core's L2 cache).
const BLOCK_COLUMNS: usize = 256;

/// The scalars of one iteration's elementwise update.
#[derive(Clone, Copy)]
struct Step {
    /// `1/μ`.
    inv: f32,
    /// The shrinkage `λ/μ`.
    shrink: f32,
    mu: f32,
    /// `1/μ` of the next iteration.
    next: f32,
}

/// The elementwise update of a block whose `a` holds the iteration's `A`:
/// on each observed entry (`d` not NaN) `E = shrink(D - A + Y/μ, λ/μ)`,
/// `Z = D - A - E`, `Y += μ Z`, and `a` becomes the next `X = D - E +
/// Y/μ'`; missing entries keep their `A` (their next `X`) and `Y` (0).
/// Returns `Σ Z²` over the observed entries. Branch-free, so that it runs
/// in SIMD lanes.
#[multiversion::multiversion(targets = "simd")]
fn update_block(d: &[f32], a: &mut [f32], y: &mut [f32], k: Step) -> f64 {
    const L: usize = 16;
    #[inline(always)]
    fn one(d: f32, a: &mut f32, y: &mut f32, k: Step) -> f32 {
        let t = d - *a;
        let u = t + *y * k.inv;
        let ev = (u.abs() - k.shrink).max(0.0).copysign(u);
        let z = t - ev;
        let yk = *y + k.mu * z;
        let observed = !d.is_nan();
        *y = if observed { yk } else { *y };
        *a = if observed { d - ev + yk * k.next } else { *a };
        if observed { z } else { 0.0 }
    }
    let mut total = 0.0f64;
    // Lane sums in single precision over at most 64 vectors, then double.
    for ((d, a), y) in d
        .chunks(64 * L)
        .zip(a.chunks_mut(64 * L))
        .zip(y.chunks_mut(64 * L))
    {
        let mut lanes = [0.0f32; L];
        let mut dv = d.chunks_exact(L);
        let mut av = a.chunks_exact_mut(L);
        let mut yv = y.chunks_exact_mut(L);
        for ((d, a), y) in dv.by_ref().zip(av.by_ref()).zip(yv.by_ref()) {
            for j in 0..L {
                let z = one(d[j], &mut a[j], &mut y[j], k);
                lanes[j] += z * z;
            }
        }
        for ((&d, a), y) in dv
            .remainder()
            .iter()
            .zip(av.into_remainder())
            .zip(yv.into_remainder())
        {
            let z = one(d, a, y, k);
            lanes[0] += z * z;
        }
        total += lanes.iter().map(|&v| v as f64).sum::<f64>();
    }
    total
}

/// `x xᵀ` in double precision, for the first `X`: split over blocks of
/// pixels (the inner dimension is the long one and the output small), each
/// block's partial computed sequentially and summed.
fn gram_of(x: MatRef<'_, f32>) -> Mat<f64> {
    let (n, p) = (x.nrows(), x.ncols());
    let blocks = (2 * rayon::current_num_threads()).clamp(1, p.div_ceil(GRAM_BLOCK_MIN).max(1));
    let step = p.div_ceil(blocks);
    (0..blocks)
        .into_par_iter()
        .map(|b| {
            let (lo, hi) = (b * step, ((b + 1) * step).min(p));
            let mut g = Mat::<f32>::zeros(n, n);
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
            Mat::<f64>::from_fn(n, n, |i, j| g[(i, j)] as f64)
        })
        .reduce(|| Mat::<f64>::zeros(n, n), |a, b| a + b)
}

/// The eigen-decomposition of a Gram matrix.
fn eigen(gram: &Mat<f64>) -> Result<faer::linalg::solvers::SelfAdjointEigen<f64>> {
    gram.self_adjoint_eigen(Side::Lower)
        .map_err(|e| Error::parameter("images", format!("low-rank solve: {e:?}")))
}

/// Singular-value thresholding `U max(Σ - τ, 0) Vᵀ` of `x`, through the
/// eigen-decomposition of the Gram matrix `x xᵀ`: with the `r`
/// eigenvectors `U_r` whose singular values exceed `τ`, the result is
/// `U_r F U_rᵀ x`, `F = diag(max(σ - τ, 0) / σ)`: two `r x n x P` products
/// instead of one `n x n x P`, the second one block by block in the fused
/// pass.
struct Svt {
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
            ur: Mat::zeros(n, 0),
            urf: Mat::zeros(n, 0),
            b,
        })
    }

    /// `U_r` and `U_r F` for the threshold `tau`; returns `r`.
    fn threshold(&mut self, eig: &faer::linalg::solvers::SelfAdjointEigen<f64>, tau: f64) -> usize {
        let (u, s) = (eig.U(), eig.S().column_vector());
        let n = u.nrows();
        let keep: Vec<(usize, f32)> = (0..n)
            .filter_map(|i| {
                let sigma = s[i].max(0.0).sqrt();
                (sigma > tau).then(|| (i, ((sigma - tau) / sigma) as f32))
            })
            .collect();
        let r = keep.len();
        self.ur.resize_with(n, r, |_, _| 0.0);
        self.urf.resize_with(n, r, |_, _| 0.0);
        for (c, &(i, f)) in keep.iter().enumerate() {
            for k in 0..n {
                self.ur[(k, c)] = u[(k, i)] as f32;
                self.urf[(k, c)] = u[(k, i)] as f32 * f;
            }
        }
        r
    }

    /// `B = F U_rᵀ x` (`r x P`).
    fn project(&mut self, x: MatRef<'_, f32>, r: usize) {
        if r == 0 {
            return;
        }
        let p = x.ncols();
        if self.b.len() < r * p {
            // Within the capacity reserved in `new`: only the new pages are
            // touched.
            self.b.resize(r * p, 0.0);
        }
        let b = MatMut::from_column_major_slice_mut(&mut self.b[..r * p], r, p);
        matmul(
            b,
            Accum::Replace,
            self.urf.transpose(),
            x,
            1.0,
            faer::get_global_parallelism(),
        );
    }

    /// The fused pass (see [`recover`]): `xa` becomes the next `X`, `y` the
    /// new multipliers. Returns `‖P_Ω(Z)‖²` and the next Gram matrix.
    fn fused(
        &self,
        d: &[f32],
        xa: &mut [f32],
        y: &mut [f32],
        n: usize,
        r: usize,
        step: Step,
    ) -> (f64, Mat<f64>) {
        let p = xa.len() / n;
        let b = MatRef::from_column_major_slice(&self.b[..r * p], r, p);
        let chunk = n * BLOCK_COLUMNS;
        let zero = || (0.0f64, Mat::<f64>::zeros(n, n), Mat::<f32>::zeros(n, n));
        let (err, gram, _) = xa
            .par_chunks_mut(chunk)
            .zip(d.par_chunks(chunk).zip(y.par_chunks_mut(chunk)))
            .enumerate()
            .fold(zero, |(err, mut gram, mut part), (i, (a, (d, y)))| {
                let cols = a.len() / n;
                let mut am = MatMut::from_column_major_slice_mut(a, n, cols);
                if r == 0 {
                    am.fill(0.0);
                } else {
                    matmul(
                        am.as_mut(),
                        Accum::Replace,
                        self.ur.as_ref(),
                        b.subcols(i * BLOCK_COLUMNS, cols),
                        1.0,
                        Par::Seq,
                    );
                }
                let e = update_block(d, a, y, step);
                let x = MatRef::from_column_major_slice(a, n, cols);
                matmul(
                    part.as_mut(),
                    Accum::Replace,
                    x,
                    x.transpose(),
                    1.0,
                    Par::Seq,
                );
                for j in 0..n {
                    for i in 0..n {
                        gram[(i, j)] += part[(i, j)] as f64;
                    }
                }
                (err + e, gram, part)
            })
            .reduce(zero, |a, b| (a.0 + b.0, a.1 + b.1, a.2));
        (err, gram)
    }
}
