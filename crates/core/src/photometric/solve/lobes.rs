//! A non-Lambertian per-pixel model: isotropic, low-frequency reflectance as
//! a diffuse term, a term that makes the diffuse fall off faster than the
//! cosine (rough and dusty surfaces, subsurface scattering: a function of
//! the incident angle alone), and a non-negative mix of fixed lobes in the
//! half-vector angle,
//!
//! `i_k = max(0, n · l_k) (c_0 + c_1 (n · l_k)^p + Σ_j c_j (n · h_k)^{e_j})`,
//! `c >= 0`, `p =` [`DIFFUSE_POWER`],
//!
//! with `h_k` the half vector of the light and the (orthographic) view
//! direction `(0, 0, 1)`: a bivariate function of `n · l` and `n · h`, as in
//! the isotropic low-frequency models of Shi et al. 2014 and Ikehata & Aizawa
//! 2014. On DiLiGenT the falloff term takes the normals' tilt bias away (a
//! Lambertian fit of a surface that darkens faster than the cosine tilts the
//! normals outwards: 2 degrees at 30 to 60 degrees of tilt on the ball). For a fixed normal the coefficients are a small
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

/// The lobes' exponents `e_j` (a broad sheen and a sharper one).
/// ([`Block::eval`] expands these powers by squaring.)
pub(super) const EXPONENTS: [i32; 2] = [16, 64];

/// The power `p` of the falloff term `(n · l)^p`. (Measured on DiLiGenT:
/// 3 to 8 all do about as well; 4 is in the middle of that plateau.)
pub(super) const DIFFUSE_POWER: i32 = 4;

/// Lobes.
const L: usize = EXPONENTS.len();

/// Coefficients: the diffuse term, the falloff term and one per lobe.
const M: usize = 2 + L;

/// Most alternations of coefficients and normal per pixel.
const OUTER: usize = 30;

/// Alternations per start when several starts compete (the winner then
/// gets [`OUTER`]).
const SCOUT: usize = 3;

/// The normal has converged when its step is below this (radians).
const STEP: f64 = 1e-4;

// The fit's loops run over blocks of `W` observations in `F8` lanes, with
// `W` independent partial sums (lane `q` sums the observations `q, q + W,
// ...`), so that they vectorise, and their results do not depend on the
// instruction set.
use super::f8::{F8, W};

/// Per-thread scratch of the fit, reused across pixels: the fit's
/// observations gathered in blocks of [`W`] (the last padded with
/// observations of zero light and intensity, which add nothing to any sum
/// and have weight 1, a factor 1 in the loss), the weights, and the model's
/// basis at the current and at the trial normal.
#[derive(Default)]
pub(super) struct Fit {
    /// The number of real observations.
    m: usize,
    obs: Vec<Obs>,
    w: Vec<F8>,
    cur: Basis,
    trial: Basis,
    /// The object's diffuse profile, when the plan has one.
    profile: Option<Profile>,
    /// This thread's share of the sums of the next profile fit.
    pub(super) sums: ProfileSums,
}

/// A block of the fit's observations: light directions, half vectors and
/// intensities.
#[derive(Clone, Copy, Default)]
struct Obs {
    l: [F8; 3],
    h: [F8; 3],
    i: F8,
}

impl Fit {
    /// The weight of observation `t`.
    #[inline(always)]
    fn w_at(&self, t: usize) -> f64 {
        self.w[t / W].0[t % W]
    }
}

/// Knots of the diffuse profile `h`, evenly spaced on `s = n · l` in
/// `[0, 1]`.
pub(super) const KNOTS: usize = 9;

/// Smoothness of the profile: the weight of its squared second differences
/// per observation of the fit (the data term of one observation is about
/// `s² hat²`, at most 1). Strong enough that the profile is close to a
/// line in `s` where the data are sparse, weak enough that a falloff
/// concentrated near the terminator shows.
const PROFILE_SMOOTHNESS: f64 = 0.025;

/// Bounds of `h` (which is 1 at `s = 1`).
const PROFILE_RANGE: (f64, f64) = (0.05, 4.0);

/// The fewest fit observations for a profile (fewer: none is fitted and
/// the diffuse term stays the cosine).
const PROFILE_MIN_OBSERVATIONS: u64 = 1000;

/// The object's diffuse profile: the diffuse term is `s h(s)` in place of
/// the cosine `s`, with `h` piecewise linear between [`KNOTS`] knots and
/// `h(1) = 1` (so the albedo is the brightness at normal incidence). Fitted
/// over every pixel of the object at once (one material's falloff shared
/// by all its pixels: per pixel, a free falloff trades off against the
/// normal's tilt).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Profile {
    /// `h` at the knots `s = j / (KNOTS - 1)`.
    pub h: [f64; KNOTS],
}

impl Profile {
    /// `(h(s), h(s) + s h'(s))`: the profile and the derivative of `s h(s)`
    /// (the reference of [`Profile::at8`]).
    #[cfg(test)]
    fn at(&self, s: f64) -> (f64, f64) {
        let (j, u) = knot(s);
        let slope = (self.h[j + 1] - self.h[j]) * (KNOTS - 1) as f64;
        let h = self.h[j] + u * (self.h[j + 1] - self.h[j]);
        (h, h + s * slope)
    }
}

impl Profile {
    /// [`Profile::at`] of each lane (the same arithmetic; the knots'
    /// values picked by comparisons instead of an index, so that it
    /// vectorises).
    #[inline(always)]
    fn at8(&self, s: F8) -> (F8, F8) {
        let x = s.clamp01() * (KNOTS - 1) as f64;
        let j = x.map(|v| v.floor().min((KNOTS - 2) as f64));
        let (mut h0, mut h1) = (F8::splat(self.h[0]), F8::splat(self.h[1]));
        for k in 1..KNOTS - 1 {
            let at = j - (k as f64 - 0.5);
            h0 = F8::splat(self.h[k]).where_positive(at) + h0.where_positive(-at);
            h1 = F8::splat(self.h[k + 1]).where_positive(at) + h1.where_positive(-at);
        }
        let u = x - j;
        let slope = (h1 - h0) * (KNOTS - 1) as f64;
        let h = h0 + u * (h1 - h0);
        (h, h + s * slope)
    }
}

/// The segment of `s` and the position in it.
#[inline(always)]
fn knot(s: f64) -> (usize, f64) {
    let x = s.clamp(0.0, 1.0) * (KNOTS - 1) as f64;
    let j = (x as usize).min(KNOTS - 2);
    (j, x - j as f64)
}

/// Fixed-point units of [`ProfileSums`].
const SUM_SCALE: f64 = (1u64 << 32) as f64;

/// The normal equations of a profile fit, `Σ w a aᵀ` (tridiagonal: each
/// observation touches two neighbouring knots) and `Σ w a y`, in fixed
/// point: integer sums do not depend on the order of addition, so the
/// profile is the same whatever the threads, chunks or bands.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ProfileSums {
    diag: [i128; KNOTS],
    off: [i128; KNOTS - 1],
    rhs: [i128; KNOTS],
    count: u64,
}

#[inline(always)]
fn fixed(v: f64) -> i128 {
    // A saturating cast; the weights keep every term far inside (and
    // within i64, whose conversion is one instruction, not a call).
    let x = (v * SUM_SCALE).round();
    if x.abs() < 9.0e18 {
        x as i64 as i128
    } else {
        x as i128
    }
}

impl ProfileSums {
    /// Adds another share.
    pub fn add(&mut self, o: &ProfileSums) {
        for j in 0..KNOTS {
            self.diag[j] += o.diag[j];
            self.rhs[j] += o.rhs[j];
        }
        for j in 0..KNOTS - 1 {
            self.off[j] += o.off[j];
        }
        self.count += o.count;
    }

    /// The smoothed least-squares profile, `h(1) = 1`, or `None` when there
    /// are too few observations or the system is singular.
    pub fn fit(&self) -> Option<Profile> {
        if self.count < PROFILE_MIN_OBSERVATIONS {
            return None;
        }
        let mut a = nalgebra::SMatrix::<f64, KNOTS, KNOTS>::zeros();
        let mut b = nalgebra::SVector::<f64, KNOTS>::zeros();
        for j in 0..KNOTS {
            a[(j, j)] = self.diag[j] as f64 / SUM_SCALE;
            b[j] = self.rhs[j] as f64 / SUM_SCALE;
        }
        for j in 0..KNOTS - 1 {
            let v = self.off[j] as f64 / SUM_SCALE;
            a[(j, j + 1)] = v;
            a[(j + 1, j)] = v;
        }
        // Second differences, weighted per observation.
        let mu = PROFILE_SMOOTHNESS * self.count as f64;
        for j in 0..KNOTS - 2 {
            let d = [1.0, -2.0, 1.0];
            for p in 0..3 {
                for q in 0..3 {
                    a[(j + p, j + q)] += mu * d[p] * d[q];
                }
            }
        }
        let x = a.cholesky()?.solve(&b);
        let top = x[KNOTS - 1];
        if !(top.is_finite() && top > 0.0) {
            return None;
        }
        let mut h = [0.0; KNOTS];
        for j in 0..KNOTS {
            let v = x[j] / top;
            if !v.is_finite() {
                return None;
            }
            h[j] = v.clamp(PROFILE_RANGE.0, PROFILE_RANGE.1);
        }
        Some(Profile { h })
    }
}

/// The basis of the model at one normal, per observation (zero where the
/// light is behind the surface, `s = n · l <= 0`: model and gradient are
/// zero there): `s`, the diffuse term `a0 = s h(s)` (`s` without a
/// profile), `dp = h(s) + s h'(s)` (1 without a profile), the powers
/// `p = [s^p, x^e_1, x^e_2]` (`x = n · h`; the other terms are `s p`), and
/// the lobes' derivatives `d = e_j x^(e_j - 1)`.
#[derive(Clone, Copy, Default)]
struct Block {
    s: F8,
    a0: F8,
    dp: F8,
    p: [F8; 3],
    d: [F8; L],
}

#[derive(Default)]
struct Basis {
    b: Vec<Block>,
}

impl Block {
    /// The block's basis at `n`.
    #[inline(always)]
    fn eval(&mut self, o: &Obs, n: &[f64; 3], profile: Option<&Profile>) {
        let s = o.l[0] * n[0] + o.l[1] * n[1] + o.l[2] * n[2];
        let x = (o.h[0] * n[0] + o.h[1] * n[1] + o.h[2] * n[2]).clamp01();
        let x2 = x * x;
        let x3 = x2 * x;
        let x4 = x2 * x2;
        let x15 = x4 * x4 * x4 * x3;
        let x16 = x15 * x;
        let x63 = x16 * x16 * x16 * x15;
        let s2 = s * s;
        let (hs, dp) = match profile {
            Some(p) => p.at8(s),
            None => (F8::splat(1.0), F8::splat(1.0)),
        };
        // Branch-free: the unlit lanes are zeroed.
        self.s = s.where_positive(s);
        self.a0 = (s * hs).where_positive(s);
        self.dp = dp.where_positive(s);
        self.p = [
            (s2 * s2).where_positive(s),
            x16.where_positive(s),
            (x63 * x).where_positive(s),
        ];
        self.d = [
            (x15 * 16.0).where_positive(s),
            (x63 * 64.0).where_positive(s),
        ];
    }

    /// The model `a0 c0 + s (p · c[1..])`.
    #[inline(always)]
    fn model(&self, c: &[f64; M]) -> F8 {
        self.a0 * c[0] + self.s * (self.p[0] * c[1] + self.p[1] * c[2] + self.p[2] * c[3])
    }

    /// The basis terms `[a0, s p]`.
    #[inline(always)]
    fn terms(&self) -> [F8; M] {
        [
            self.a0,
            self.s * self.p[0],
            self.s * self.p[1],
            self.s * self.p[2],
        ]
    }
}

impl Basis {
    /// The basis at `n` of every observation.
    #[inline(always)]
    fn eval(&mut self, obs: &[Obs], n: &Vector3<f64>, profile: Option<&Profile>) {
        self.b.resize(obs.len(), Block::default());
        let n = [n[0], n[1], n[2]];
        for (b, o) in self.b.iter_mut().zip(obs) {
            b.eval(o, &n, profile);
        }
    }

    /// The basis at `n`, and `Σ w (model - i)²` with the coefficients `c`.
    #[inline(always)]
    fn eval_cost(
        &mut self,
        obs: &[Obs],
        w: &[F8],
        n: &Vector3<f64>,
        profile: Option<&Profile>,
        c: &[f64; M],
    ) -> f64 {
        self.b.resize(obs.len(), Block::default());
        let n = [n[0], n[1], n[2]];
        let mut cost = F8::default();
        for ((b, o), &w) in self.b.iter_mut().zip(obs).zip(w) {
            b.eval(o, &n, profile);
            let r = b.model(c) - o.i;
            cost += w * r * r;
        }
        cost.sum()
    }
}

/// Refines a pixel's normal from `g0` (the trimmed solution), the starts on
/// a cone around it and `g1` (the Lambertian fit on the fit's observations,
/// `px.idx`); returns `(g, rms)` with `g = c_0 n`, the final weights in
/// `px.w`.
pub(super) fn refine(
    plan: &Plan,
    px: &mut Pixel,
    g0: Vector3<f64>,
    g1: Option<Vector3<f64>>,
    prior: &[Vector3<f64>],
    sigma0: f64,
) -> Option<(Vector3<f64>, f64)> {
    let fit = &mut px.fit;
    let m = px.idx.len();
    fit.m = m;
    fit.obs.clear();
    fit.obs.resize(m.div_ceil(W), Obs::default());
    for (t, &k) in px.idx.iter().enumerate() {
        let k = k as usize;
        let (l, h) = (plan.l64[k], plan.half[k]);
        let (o, q) = (&mut fit.obs[t / W], t % W);
        for e in 0..3 {
            o.l[e].0[q] = l[e];
            o.h[e].0[q] = h[e];
        }
        o.i.0[q] = px.obs[k] as f64;
    }
    fit.w.resize(fit.obs.len(), F8::default());
    fit.profile = plan.profile;
    let starts = plan.robust.lobe_starts;
    let spread = plan.robust.lobe_spread as f64;
    let cc = plan.robust.cauchy_c as f64;
    let n0 = g0.normalize();
    let (t1, t2) = tangents(&n0);
    let mut best: Option<(f64, Vector3<f64>, [f64; M])> = None;
    // The second pass: the pixel's and its neighbours' first-pass normals.
    // (`refine_from` leaves the basis of its answer in `fit.cur`.)
    for &start in prior {
        if let Some((n, c)) = refine_from(fit, start, sigma0, cc, SCOUT) {
            let loss = cauchy_loss(fit, None, &c, sigma0, cc);
            if best.is_none_or(|b| loss < b.0) {
                best = Some((loss, n, c));
            }
        }
    }
    let first = prior.is_empty();
    for s in 0..=starts + 1 {
        if !first {
            break;
        }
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
        let iters = if starts == 0 && g1.is_none() {
            OUTER
        } else {
            SCOUT
        };
        if let Some((n, c)) = refine_from(fit, start, sigma0, cc, iters) {
            let loss = cauchy_loss(fit, None, &c, sigma0, cc);
            if best.is_none_or(|b| loss < b.0) {
                best = Some((loss, n, c));
            }
        }
    }
    let (_, mut n, mut c) = best?;
    if starts > 0 || g1.is_some() || !first {
        // The winner, refined to convergence.
        (n, c) = refine_from(fit, n, sigma0, cc, OUTER).unwrap_or((n, c));
    }
    cauchy_loss(fit, Some(&n), &c, sigma0, cc);
    if plan.collect_profile {
        accumulate_profile(fit, &c);
    }
    // The final weights, back in the pixel's observation order, and the
    // weighted cost of the real observations.
    px.w.fill(0.0);
    let (mut cost, mut wsum) = (0.0, 0.0);
    for (t, &k) in px.idx.iter().enumerate() {
        let w = fit.w_at(t);
        px.w[k as usize] = w;
        let (b, q) = (&fit.cur.b[t / W], t % W);
        let r = b.model(&c).0[q] - fit.obs[t / W].i.0[q];
        cost += w * r * r;
        wsum += w;
    }
    let mean = px.obs.iter().map(|&v| v as f64).sum::<f64>() / plan.n() as f64;
    let albedo = c[0].max(MIN_SCALE * mean.abs().max(f64::MIN_POSITIVE));
    let rms = if wsum > 0.0 {
        (cost / wsum).sqrt()
    } else {
        f64::NAN
    };
    n.iter().all(|v| v.is_finite()).then_some((n * albedo, rms))
}

/// Adds the pixel's final fit (basis in `fit.cur`, weights in `fit.w`) to
/// the profile sums: each observation's diffuse part, `(i - the other
/// terms) / c0`, against `s hat(s)`, under its Cauchy weight (divided by
/// the albedo, every pixel counts alike whatever its brightness).
fn accumulate_profile(fit: &mut Fit, c: &[f64; M]) {
    let c0 = c[0];
    if !(c0 > 0.0 && c0.is_finite()) {
        return;
    }
    for t in 0..fit.m {
        let (b, q) = (&fit.cur.b[t / W], t % W);
        let s = b.s.0[q];
        if b.a0.0[q] <= 0.0 {
            continue;
        }
        let a = b.terms().map(|v| v.0[q]);
        let y = (fit.obs[t / W].i.0[q] - (a[1] * c[1] + a[2] * c[2] + a[3] * c[3])) / c0;
        let w = fit.w_at(t);
        if !(y.is_finite() && w > 0.0) {
            continue;
        }
        let (j, u) = knot(s);
        let (x0, x1) = (s * (1.0 - u), s * u);
        let sums = &mut fit.sums;
        sums.diag[j] += fixed(w * x0 * x0);
        sums.diag[j + 1] += fixed(w * x1 * x1);
        sums.off[j] += fixed(w * x0 * x1);
        sums.rhs[j] += fixed(w * x0 * y);
        sums.rhs[j + 1] += fixed(w * x1 * y);
        sums.count += 1;
    }
}

/// Cauchy weights `1 / (1 + u²)` of the model `(n, c)` into `fit.w` (the
/// basis at `n` evaluated into `fit.cur` if `n` is given, else the one
/// there); returns the Cauchy loss.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma",
    "x86_64+sse4.1",
    "aarch64+neon"
))]
fn cauchy_loss(fit: &mut Fit, n: Option<&Vector3<f64>>, c: &[f64; M], sigma: f64, cc: f64) -> f64 {
    if let Some(n) = n {
        fit.cur.eval(&fit.obs, n, fit.profile.as_ref());
    }
    let scale = 1.0 / (sigma * cc);
    // Σ ln(1 + u²) = -Σ ln w, one logarithm per product of a block's
    // weights (each in (0, 1], so a product underflows only for absurd
    // residuals).
    let mut loss = 0.0;
    for ((b, o), w) in fit.cur.b.iter().zip(&fit.obs).zip(fit.w.iter_mut()) {
        let u = (b.model(c) - o.i) * scale;
        *w = F8::splat(1.0) / (u * u + 1.0);
        loss -= w.product().max(f64::MIN_POSITIVE).ln();
    }
    loss
}

/// The weighted normal equations `Σ w a aᵀ` (upper triangle) and `Σ w i a`
/// of the coefficients at the basis in `fit.cur`; with `reweight = (c,
/// 1 / (σ c_c))` the Cauchy weights of the residuals of `c` are computed
/// first (into `fit.w`, in the same pass).
#[inline(always)]
fn normal_equations(
    fit: &mut Fit,
    reweight: Option<(&[f64; M], f64)>,
) -> ([[f64; M]; M], [f64; M]) {
    let mut gl = [F8::default(); M * (M + 1) / 2];
    let mut fl = [F8::default(); M];
    for ((b, o), w) in fit.cur.b.iter().zip(&fit.obs).zip(fit.w.iter_mut()) {
        if let Some((c, scale)) = reweight {
            let u = (b.model(c) - o.i) * scale;
            *w = F8::splat(1.0) / (u * u + 1.0);
        }
        let w = *w;
        let a = b.terms();
        let wi = w * o.i;
        let mut e = 0;
        for p in 0..M {
            let wa = w * a[p];
            fl[p] += a[p] * wi;
            for r in p..M {
                gl[e] += wa * a[r];
                e += 1;
            }
        }
    }
    let (mut g, mut f) = ([[0.0f64; M]; M], [0.0f64; M]);
    let mut e = 0;
    for p in 0..M {
        f[p] = fl[p].sum();
        for r in p..M {
            g[p][r] = gl[e].sum();
            e += 1;
        }
    }
    (g, f)
}

/// The Gauss-Newton normal equations of the normal in its tangent plane
/// `(t1, t2)` at the basis in `fit.cur` with the coefficients `c` and the
/// weights in `fit.w`: `[a11, a12, a22, b1, b2]`, and the weighted cost
/// `Σ w (model - i)²`.
#[inline(always)]
fn gauss_newton(fit: &Fit, c: &[f64; M], t1: &Vector3<f64>, t2: &Vector3<f64>) -> ([f64; 5], f64) {
    let mut acc = [F8::default(); 6];
    let p1 = (DIFFUSE_POWER + 1) as f64;
    for ((b, o), &w) in fit.cur.b.iter().zip(&fit.obs).zip(&fit.w) {
        // model = a0 c0 + s (c1 s^p + Σ c_j x^e_j): its gradient is
        // l (c0 dp + (p + 1) c1 s^p + Σ c_j x^e_j) + h s Σ c_j e_j
        // x^(e_j - 1), with dp = h + s h' the derivative of the diffuse
        // term s h(s) (1 without a profile). Zero where unlit.
        let lc = b.dp * c[0] + b.p[0] * (p1 * c[1]) + b.p[1] * c[2] + b.p[2] * c[3];
        let sd = b.s * (b.d[0] * c[2] + b.d[1] * c[3]);
        let r = b.model(c) - o.i;
        let grad = [
            o.l[0] * lc + o.h[0] * sd,
            o.l[1] * lc + o.h[1] * sd,
            o.l[2] * lc + o.h[2] * sd,
        ];
        let j1 = grad[0] * t1[0] + grad[1] * t1[1] + grad[2] * t1[2];
        let j2 = grad[0] * t2[0] + grad[1] * t2[1] + grad[2] * t2[2];
        let (wj1, wj2) = (w * j1, w * j2);
        acc[0] += wj1 * j1;
        acc[1] += wj1 * j2;
        acc[2] += wj2 * j2;
        acc[3] -= wj1 * r;
        acc[4] -= wj2 * r;
        acc[5] += w * r * r;
    }
    (
        [
            acc[0].sum(),
            acc[1].sum(),
            acc[2].sum(),
            acc[3].sum(),
            acc[4].sum(),
        ],
        acc[5].sum(),
    )
}

/// Alternates Cauchy weights, coefficients and damped Gauss-Newton steps on
/// the normal from `n0`, at most `iterations` times; leaves the basis at
/// the returned normal in `fit.cur`.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma",
    "x86_64+sse4.1",
    "aarch64+neon"
))]
fn refine_from(
    fit: &mut Fit,
    n0: Vector3<f64>,
    sigma: f64,
    cc: f64,
    iterations: usize,
) -> Option<(Vector3<f64>, [f64; M])> {
    let mut n = n0.normalize();
    let scale = 1.0 / (sigma * cc);
    // Start: unit weights, coefficients for the start normal.
    fit.w.fill(F8::splat(1.0));
    fit.cur.eval(&fit.obs, &n, fit.profile.as_ref());
    let (g, f) = normal_equations(fit, None);
    let mut c = coefficients(&g, &f)?;
    let mut damping = 1e-3;
    for _ in 0..iterations {
        // Cauchy weights from the current residuals, then the coefficients.
        let (g, f) = normal_equations(fit, Some((&c, scale)));
        c = coefficients(&g, &f).unwrap_or(c);
        // Gauss-Newton on the normal in its tangent plane.
        let (t1, t2) = tangents(&n);
        let ([a11, a12, a22, b1, b2], cost) = gauss_newton(fit, &c, &t1, &t2);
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
            let trial_cost =
                fit.trial
                    .eval_cost(&fit.obs, &fit.w, &trial, fit.profile.as_ref(), &c);
            if trial_cost <= cost {
                let step = (trial - n).norm();
                n = trial;
                // The trial's basis is the next iteration's.
                std::mem::swap(&mut fit.cur, &mut fit.trial);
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

/// Weighted non-negative least squares for the coefficients from their
/// normal equations `g c = f` (upper triangle): the unconstrained solution
/// if it is feasible (then it is the optimum), else the active-set
/// solution ([`nnls`]). `None` when `g` is zero.
fn coefficients(g: &[[f64; M]; M], f: &[f64; M]) -> Option<[f64; M]> {
    let scale = (0..M).map(|p| g[p][p]).fold(0.0, f64::max);
    if !(scale > 0.0) {
        return None;
    }
    const ALL: [usize; M] = {
        let mut all = [0; M];
        let mut p = 0;
        while p < M {
            all[p] = p;
            p += 1;
        }
        all
    };
    if let Some(sol) = cholesky_solve(g, f, &ALL, scale)
        && sol.iter().all(|&v| v >= 0.0)
    {
        return Some(sol);
    }
    nnls(g, f, scale)
}

/// Non-negative least squares on the normal equations `g c = f` (`g`'s
/// upper triangle), by the active-set method of Lawson & Hanson (1974,
/// ch. 23): coefficients are freed one at a time, the one whose gradient
/// `f - g c` is largest first; a free coefficient that would turn negative
/// is stopped at zero on the way and bound again. `None` when no
/// coefficient can be positive. (With `g` positive definite this is the
/// optimum over every subset of free coefficients, which an enumeration of
/// the 2^M - 2 subsets found before at several times the cost.)
fn nnls(g: &[[f64; M]; M], f: &[f64; M], scale: f64) -> Option<[f64; M]> {
    let sym = |p: usize, q: usize| if p <= q { g[p][q] } else { g[q][p] };
    let tol = 1e-12 * f.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let mut c = [0.0f64; M];
    let mut free = [false; M];
    let mut barred = [false; M];
    for _ in 0..3 * M {
        let mut pick = None;
        let mut top = tol;
        for j in 0..M {
            if free[j] || barred[j] {
                continue;
            }
            let w = f[j] - (0..M).map(|q| sym(j, q) * c[q]).sum::<f64>();
            if w > top {
                top = w;
                pick = Some(j);
            }
        }
        let Some(j) = pick else { break };
        free[j] = true;
        for _ in 0..M {
            let (mut idx, mut len) = ([0usize; M], 0);
            for p in 0..M {
                if free[p] {
                    idx[len] = p;
                    len += 1;
                }
            }
            let idx = &idx[..len];
            let Some(z) = cholesky_solve(g, f, idx, scale) else {
                // Dependent on the free ones (a lobe no observation sees).
                free[j] = false;
                barred[j] = true;
                c[j] = 0.0;
                break;
            };
            if z[..len].iter().all(|&v| v > 0.0) {
                for (&p, &v) in idx.iter().zip(&z) {
                    c[p] = v;
                }
                break;
            }
            // Move towards z until the first free coefficient reaches 0.
            let mut alpha = 1.0f64;
            for (&p, &v) in idx.iter().zip(&z) {
                if v <= 0.0 {
                    let d = c[p] - v;
                    if d > 0.0 {
                        alpha = alpha.min(c[p] / d);
                    } else {
                        alpha = 0.0;
                    }
                }
            }
            for (&p, &v) in idx.iter().zip(&z) {
                c[p] += alpha * (v - c[p]);
                if c[p] <= 0.0 || (v <= 0.0 && c[p] <= 1e-15 * (1.0 + v.abs())) {
                    c[p] = 0.0;
                    free[p] = false;
                }
            }
        }
    }
    c.iter().any(|&v| v > 0.0).then_some(c)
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The optimum over every subset of free coefficients (the method this
    /// module used before the active set): the oracle of [`nnls`].
    fn by_subsets(g: &[[f64; M]; M], f: &[f64; M], scale: f64) -> Option<[f64; M]> {
        let (mut best, mut best_gain) = (None, 0.0);
        for set in 1u32..(1 << M) {
            let free: Vec<usize> = (0..M).filter(|p| set & (1 << p) != 0).collect();
            let Some(sol) = cholesky_solve(g, f, &free, scale) else {
                continue;
            };
            if sol.iter().take(free.len()).any(|&v| v < 0.0) {
                continue;
            }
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

    #[test]
    fn the_lane_profile_is_the_scalar_one() {
        let p = Profile {
            h: [0.3, 0.5, 0.55, 0.8, 0.7, 0.9, 1.2, 1.1, 1.0],
        };
        let mut rng = crate::rng::Rng::new(3);
        for _ in 0..2000 {
            let mut s = F8::default();
            for q in 0..W {
                // Inside, on the knots and outside [0, 1].
                s.0[q] = match rng.below(4) {
                    0 => rng.below(KNOTS) as f64 / (KNOTS - 1) as f64,
                    1 => rng.next_f32() as f64 * 1.4 - 0.2,
                    _ => rng.next_f32() as f64,
                };
            }
            let (h, dp) = p.at8(s);
            for q in 0..W {
                let (hq, dq) = p.at(s.0[q]);
                assert_eq!(
                    (h.0[q].to_bits(), dp.0[q].to_bits()),
                    (hq.to_bits(), dq.to_bits()),
                    "{}",
                    s.0[q]
                );
            }
        }
    }

    #[test]
    fn active_set_nnls_finds_the_best_subset_optimum() {
        let mut rng = crate::rng::Rng::new(7);
        let (mut checked, mut constrained) = (0, 0);
        for case in 0..20_000 {
            // Normal equations of a random design (some columns nearly
            // dependent, some targets negative) as the fits make them.
            let rows = 4 + rng.below(12);
            let mut g = [[0.0f64; M]; M];
            let mut f = [0.0f64; M];
            let near = case % 5 == 0;
            for _ in 0..rows {
                let mut a = [0.0f64; M];
                for v in a.iter_mut() {
                    *v = rng.next_f32() as f64;
                }
                if near {
                    a[3] = a[2] * 0.999 + 1e-3 * rng.next_f32() as f64;
                }
                let y = rng.gaussian() as f64;
                for p in 0..M {
                    f[p] += a[p] * y;
                    for q in p..M {
                        g[p][q] += a[p] * a[q];
                    }
                }
            }
            let scale = (0..M).map(|p| g[p][p]).fold(0.0, f64::max);
            let cost = |c: &[f64; M]| {
                // cᵀ G c - 2 cᵀ f (the part of the cost that depends on c).
                let mut v = 0.0;
                for p in 0..M {
                    for q in 0..M {
                        let gpq = if p <= q { g[p][q] } else { g[q][p] };
                        v += c[p] * gpq * c[q];
                    }
                    v -= 2.0 * c[p] * f[p];
                }
                v
            };
            let (ours, oracle) = (nnls(&g, &f, scale), by_subsets(&g, &f, scale));
            match (ours, oracle) {
                (Some(a), Some(b)) => {
                    assert!(a.iter().all(|&v| v >= 0.0), "{a:?}");
                    let (ca, cb) = (cost(&a), cost(&b));
                    assert!(
                        ca <= cb + 1e-9 * scale.max(1.0),
                        "case {case}: {ca} vs {cb}: {a:?} {b:?}"
                    );
                    if b.contains(&0.0) {
                        constrained += 1;
                    }
                    checked += 1;
                }
                (None, None) => {}
                (a, b) => panic!("case {case}: {a:?} vs {b:?}"),
            }
        }
        assert!(
            checked > 12_000 && constrained > 5_000,
            "{checked} {constrained}"
        );
    }
}
