//! The robust per-pixel solvers: rank trimming (order statistics) and IRLS
//! M-estimators (Cauchy, L1, Huber, Tukey's biweight) started from the
//! trimmed solution.
//!
//! `trimmed` ranks the observations of a block of [`LANES`] pixels at once
//! ([`ranks`]); the IRLS methods rank and start each pixel alone in
//! per-thread scratch (no allocation per pixel: partial selections at the
//! rank bounds). The weighted 3x3 normal equations (f64) of a block are
//! then accumulated in lanes ([`F8`]) in one pass over the lights: the
//! trimmed fit, and each IRLS step, where every lane stops on its own
//! convergence test. The final weights are left in the chunk's weight
//! buffer, so the per-channel albedo uses the same observations with the
//! same weights.

use super::f8::{F8, W};
use super::kernels::solve_sym3;
use super::plan::*;
use super::ranks;
use super::*;

// The lanes of a pixel block are the lanes of an `F8`.
const _: () = assert!(LANES == W);

/// Parameters of the robust methods ([`Method::Trimmed`], the IRLS methods
/// [`Method::Cauchy`], [`Method::L1`], [`Method::Huber`], [`Method::Tukey`],
/// and [`Method::Lobes`], [`Method::LowRank`]). Global defaults, not tuned
/// to one object.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Robust {
    /// Fraction of each pixel's observations dropped from the dark end
    /// (attached and cast shadows). Default 0.2. For `lobes` only its
    /// trimmed start: the lobe model has attached shadows itself.
    pub trim_dark: f32,
    /// Fraction dropped from the bright end (specular highlights) by
    /// `trimmed` (and `lobes`' trimmed start). Default 0.2. The IRLS
    /// methods do not drop the bright end: their weights decide.
    pub trim_bright: f32,
    /// IRLS: most reweighting steps per pixel. Default 50.
    pub max_iterations: usize,
    /// IRLS: a pixel has converged when `|Δg| <= tolerance |g|`. Default 1e-4.
    pub tolerance: f32,
    /// Cauchy: the scale `c` in units of the pixel's robust residual scale
    /// `σ = 1.4826 median |r|` of the trimmed fit. Default 2.385 (95 %
    /// efficiency under Gaussian noise). Also the weights of `lobes`.
    pub cauchy_c: f32,
    /// Huber: the corner `k` in units of `σ`. Default 1.345 (95 % efficiency
    /// under Gaussian noise).
    pub huber_k: f32,
    /// Tukey's biweight: the cut-off `c` in units of `σ`. Default 4.685
    /// (95 % efficiency under Gaussian noise).
    pub tukey_c: f32,
    /// `lobes`: extra starting normals, spread evenly on a cone around the
    /// trimmed solution; the fit with the lowest Cauchy loss wins (0: only
    /// the trimmed start). Default 6.
    pub lobe_starts: usize,
    /// `lobes`: the half-angle of that cone, radians. Default 0.12.
    pub lobe_spread: f32,
    /// `lobes`: passes of neighbour propagation after the per-pixel solve.
    /// In each pass every pixel restarts from its own and its four
    /// neighbours' normals of the previous pass and keeps the one whose fit
    /// has the lowest Cauchy loss (a better optimum of its own loss, not a
    /// smoothing: its observations alone decide). Default 0 (off): with the
    /// default profile pass it lowers the DiLiGenT five-object average from
    /// 7.16 to 7.00 degrees at 1.3x the time, as a second profile pass does
    /// at 1.4x (README, Robust photometric stereo).
    pub lobe_propagate: usize,
    /// `lobes`: passes with the object's diffuse profile after the
    /// propagation. Each fits one falloff `h(n · l)` shared by every pixel
    /// (the diffuse term becomes `s h(s)`; smooth, `h(1) = 1`) to the
    /// previous pass's fits, then refines every pixel with it from its own
    /// previous normal. It needs the whole object (one fit over every
    /// pixel), so chunked runs (`photoform.dask`) run without it. Default 1
    /// (0: off; the passes do not settle: each moves the profile on, and 2
    /// lowers the DiLiGenT five-object average from 7.16 to 7.00 degrees at
    /// 1.4x the time).
    pub lobe_profile: usize,
    /// `lobes`: fraction of each pixel's brightest non-zero observations
    /// left out of its trimmed start and of its fit (the sharp highlights
    /// the low-frequency lobes cannot follow). Default 0.1: the lobes model
    /// the broad part of the highlights, so `lobes` keeps more of them
    /// than `trimmed` (`trim_bright`, 0.2).
    pub lobe_bright: f32,
}

impl Default for Robust {
    fn default() -> Self {
        Robust {
            trim_dark: 0.2,
            trim_bright: 0.2,
            max_iterations: 50,
            tolerance: 1e-4,
            cauchy_c: 2.385,
            huber_k: 1.345,
            tukey_c: 4.685,
            lobe_starts: 6,
            lobe_spread: 0.12,
            lobe_propagate: 0,
            lobe_profile: 1,
            lobe_bright: 0.1,
        }
    }
}

impl Robust {
    /// Checks the parameters: fractions (`lobe_bright` too) in `[0, 1)` with `trim_dark +
    /// trim_bright < 1`, `max_iterations >= 1`, `tolerance`, `cauchy_c`,
    /// `huber_k` and `tukey_c` finite and `> 0`, `lobe_starts <= 64`,
    /// `lobe_spread` in `[0, 1.5]`, `lobe_propagate <= 16`.
    ///
    /// # Errors
    /// [`Error::Parameter`] naming the parameter and value.
    pub fn check(&self) -> Result<()> {
        for (name, v) in [
            ("trim_dark", self.trim_dark),
            ("trim_bright", self.trim_bright),
            ("lobe_bright", self.lobe_bright),
        ] {
            if !(v.is_finite() && (0.0..1.0).contains(&v)) {
                return Err(Error::parameter(
                    name,
                    format!("{v}: expected a fraction in [0, 1)"),
                ));
            }
        }
        // Each bright cut leaves something above the dark one.
        for (name, v) in [
            ("trim_bright", self.trim_bright),
            ("lobe_bright", self.lobe_bright),
        ] {
            if !(self.trim_dark + v < 1.0) {
                return Err(Error::parameter(
                    name,
                    format!(
                        "{v}: trim_dark + {name} must be below 1 (trim_dark is {})",
                        self.trim_dark
                    ),
                ));
            }
        }
        if self.max_iterations == 0 {
            return Err(Error::parameter("max_iterations", "0: expected at least 1"));
        }
        if !(self.lobe_spread.is_finite() && (0.0..=1.5).contains(&self.lobe_spread)) {
            return Err(Error::parameter(
                "lobe_spread",
                format!("{}: expected radians in [0, 1.5]", self.lobe_spread),
            ));
        }
        if self.lobe_propagate > 16 {
            return Err(Error::parameter(
                "lobe_propagate",
                format!("{}: expected at most 16 passes", self.lobe_propagate),
            ));
        }
        if self.lobe_profile > 8 {
            return Err(Error::parameter(
                "lobe_profile",
                format!("{}: expected at most 8 passes", self.lobe_profile),
            ));
        }
        if self.lobe_starts > 64 {
            return Err(Error::parameter(
                "lobe_starts",
                format!("{}: expected at most 64", self.lobe_starts),
            ));
        }
        for (name, v) in [
            ("tolerance", self.tolerance),
            ("cauchy_c", self.cauchy_c),
            ("huber_k", self.huber_k),
            ("tukey_c", self.tukey_c),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::parameter(
                    name,
                    format!("{v}: expected a finite number > 0"),
                ));
            }
        }
        Ok(())
    }

    /// The ranks kept by trimming among `n` observations: `lo..hi`, at least
    /// three (or all, if fewer) whatever the fractions.
    pub(super) fn ranks(&self, n: usize, bright: bool) -> (usize, usize) {
        let lo = ((self.trim_dark as f64 * n as f64).floor() as usize).min(n);
        let cut = if bright {
            (self.trim_bright as f64 * n as f64).floor() as usize
        } else {
            0
        };
        let hi = n.saturating_sub(cut).max(lo);
        let keep = (hi - lo).max(n.min(3));
        let lo = lo.min(n - keep);
        (lo, lo + keep)
    }
}

/// Gaussian consistency factor of the median absolute deviation.
pub(super) const MAD: f64 = 1.4826;

/// Smallest residual scale, relative to the pixel's mean intensity (keeps
/// noise-free pixels from dividing by zero).
pub(super) const MIN_SCALE: f64 = 1e-6;

/// Per-pixel scratch of the robust solvers, reused across pixels.
#[derive(Default)]
pub(super) struct Pixel {
    pub(super) obs: Vec<f32>,
    order: Vec<u32>,
    keys: Vec<u64>,
    /// `trimmed`: each light's order-preserving bits of the block's lanes,
    /// their ranks, and the AVX-512 kernel's doubled bits.
    bits: Vec<[i32; LANES]>,
    rank: Vec<[i32; LANES]>,
    pairs: Vec<[i32; 2 * LANES]>,
    /// Each light's lanes of the block that take part (1 / 0): the IRLS
    /// candidates, or `trimmed`'s kept observations; and the IRLS lanes'
    /// final weights.
    lane_cand: Vec<F8>,
    lane_w: Vec<F8>,
    pub(super) w: Vec<f64>,
    pub(super) cand: Vec<bool>,
    pub(super) r: Vec<f64>,
    /// The candidates' indices.
    pub(super) idx: Vec<u32>,
    tmp: Vec<f64>,
    /// The scratch of `lobes`.
    pub(super) fit: super::lobes::Fit,
}

/// Solves every pixel of the chunk with the plan's robust method: each
/// pixel ranked and started alone, the IRLS iterations of a block of
/// [`LANES`] pixels in lanes ([`irls_lanes`]).
pub(super) fn robust(plan: &Plan, s: &mut Scratch, mp: usize) {
    let n = plan.n();
    for v in [&mut s.gx, &mut s.gy, &mut s.gz, &mut s.count, &mut s.sq] {
        fit(v, mp);
    }
    fit(&mut s.ok, mp);
    fit(&mut s.flags, n * mp);
    let Scratch {
        pixels,
        r0,
        grey,
        flags,
        gx,
        gy,
        gz,
        count,
        ok,
        sq,
        pixel: px,
        ..
    } = s;
    let mut out = Answers {
        gx,
        gy,
        gz,
        count,
        ok,
        sq,
    };
    for buf in [&mut px.w, &mut px.r] {
        fit(buf, n);
    }
    fit(&mut px.obs, n);
    fit(&mut px.cand, n);
    fit(&mut px.lane_cand, n);
    fit(&mut px.lane_w, n);
    if plan.method == Method::Trimmed {
        for b in 0..mp / LANES {
            trimmed_block(plan, px, pixels, grey, flags, &mut out, b);
        }
        return;
    }
    for b in 0..mp / LANES {
        // Lanes waiting for their IRLS: the trimmed start and 1 / σ.
        let mut lanes = IrlsLanes::default();
        px.lane_cand.fill(F8::default());
        for q in 0..LANES {
            let j = b * LANES + q;
            let result = if pixels[j].1 == PADDING {
                px.w.fill(0.0);
                None
            } else {
                for k in 0..n {
                    px.obs[k] = grey[at(n, k, j)];
                }
                let (dr, col) = pixels[j];
                let (starts, len) = prior_starts(plan, plan.row0 + *r0 + dr, col);
                match solve_pixel(plan, px, &starts[..len]) {
                    Solved::Done(result) => result,
                    Solved::Irls(g, sigma) => {
                        for k in 0..n {
                            px.lane_cand[k].0[q] = if px.cand[k] { 1.0 } else { 0.0 };
                        }
                        for e in 0..3 {
                            lanes.g[e].0[q] = g[e];
                        }
                        lanes.inv.0[q] = 1.0 / sigma;
                        lanes.active[q] = true;
                        lanes.used[q] = px.cand.iter().filter(|&&c| c).count();
                        continue;
                    }
                }
            };
            for k in 0..n {
                flags[at(n, k, j)] = px.w[k] as f32;
            }
            out.set(j, result, &px.w);
        }
        if !lanes.active.iter().any(|&a| a) {
            continue;
        }
        let block = &grey[b * n * LANES..(b + 1) * n * LANES];
        let (num, den) = irls_lanes(plan, block, &px.lane_cand, &mut lanes, &mut px.lane_w);
        for q in 0..LANES {
            if !lanes.active[q] {
                continue;
            }
            let j = b * LANES + q;
            for k in 0..n {
                flags[at(n, k, j)] = px.lane_w[k].0[q] as f32;
            }
            let g = Vector3::new(lanes.g[0].0[q], lanes.g[1].0[q], lanes.g[2].0[q]);
            let rms = if den.0[q] > 0.0 {
                (num.0[q] / den.0[q]).sqrt()
            } else {
                f64::NAN
            };
            out.set(j, Some((g, lanes.used[q], rms)), &px.w);
        }
    }
    if plan.collect_profile {
        let share = std::mem::take(&mut px.fit.sums);
        plan.profile_sums
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .add(&share);
    }
}

/// `trimmed` on block `b`: each pixel's kept ranks ([`trimmed_ranks`], all
/// lanes at once), then the least squares of the kept observations of every
/// lane in one pass over the lights.
fn trimmed_block(
    plan: &Plan,
    px: &mut Pixel,
    pixels: &[(usize, usize)],
    grey: &[f32],
    flags: &mut [f32],
    out: &mut Answers,
    b: usize,
) {
    let n = plan.n();
    let block = &grey[b * n * LANES..(b + 1) * n * LANES];
    let mut live = [false; LANES];
    for (q, l) in live.iter_mut().enumerate() {
        *l = pixels[b * LANES + q].1 != PADDING;
    }
    let kept = trimmed_ranks(&plan.robust, block, live, px);
    let flags = &mut flags[b * n * LANES..(b + 1) * n * LANES];
    let answers = trimmed_lanes(plan, block, &px.lane_cand, flags);
    for q in 0..LANES {
        let j = b * LANES + q;
        match answers[q] {
            Some((g, rms)) => out.set(j, Some((g, kept[q], rms)), &[]),
            None => {
                out.set(j, None, &[]);
                out.count[j] = kept[q] as f32;
            }
        }
    }
}

/// `trimmed`'s kept observations of each live lane of a block (`block`:
/// the intensities `[light][lane]`) as 1 / 0 in `cand`, and how many each
/// lane keeps. Exact zeros (attached shadows, values below the
/// quantisation) and negatives are never kept; the fractions
/// ([`Robust::ranks`]) are of the rest. The order is that of the values'
/// order-preserving bits, ties broken by index (deterministic, every rank
/// distinct). With AVX2 the ranks are counted in lanes
/// ([`ranks::count`]: `n²` comparisons of eight lanes, no branch),
/// elsewhere by two partial selections per pixel (the same kept sets; the
/// selections' branches are unpredictable, and they were most of
/// `trimmed`'s time).
fn trimmed_ranks(
    robust: &Robust,
    block: &[f32],
    live: [bool; LANES],
    px: &mut Pixel,
) -> [usize; LANES] {
    if ranks::available() {
        kept_by_counts(robust, block, live, px)
    } else {
        kept_by_selection(robust, block, live, px)
    }
}

/// [`trimmed_ranks`] by the ranks counted in lanes ([`ranks::count`]).
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma",
))]
fn kept_by_counts(
    robust: &Robust,
    block: &[f32],
    live: [bool; LANES],
    px: &mut Pixel,
) -> [usize; LANES] {
    let n = block.len() / LANES;
    let mut kept = [0usize; LANES];
    // The bits as signed integers in the same order (`ranks::count`
    // compares signed), and each lane's non-zero observations.
    let zero = signed_order_bits(0.0);
    px.bits.clear();
    px.bits.extend(block.chunks_exact(LANES).map(|c| {
        let mut b = [0i32; LANES];
        for q in 0..LANES {
            b[q] = signed_order_bits(c[q]);
        }
        b
    }));
    let mut nonzero = [0usize; LANES];
    for b in &px.bits {
        for q in 0..LANES {
            nonzero[q] += (b[q] > zero) as usize;
        }
    }
    ranks::count(&px.bits, &mut px.rank, &mut px.pairs);
    // Each lane's kept ranks among all `n`: its zeros come first.
    let (mut lo, mut hi) = ([0i32; LANES], [0i32; LANES]);
    for q in 0..LANES {
        if live[q] {
            let (l, h) = robust.ranks(nonzero[q], true);
            let zeros = n - nonzero[q];
            (lo[q], hi[q]) = ((l + zeros) as i32, (h + zeros) as i32);
            kept[q] = h - l;
        }
    }
    px.lane_cand.clear();
    px.lane_cand.extend(px.rank.iter().map(|r| {
        let mut c = F8::default();
        for q in 0..LANES {
            c.0[q] = if r[q] >= lo[q] && r[q] < hi[q] {
                1.0
            } else {
                0.0
            };
        }
        c
    }));
    kept
}

/// [`trimmed_ranks`] by two partial selections per pixel.
fn kept_by_selection(
    robust: &Robust,
    block: &[f32],
    live: [bool; LANES],
    px: &mut Pixel,
) -> [usize; LANES] {
    let n = block.len() / LANES;
    px.lane_cand.clear();
    px.lane_cand.resize(n, F8::default());
    let mut kept = [0usize; LANES];
    let zero = order_bits(0.0);
    for q in 0..LANES {
        if !live[q] {
            continue;
        }
        // Integer keys: the value's order-preserving bits above the index.
        px.keys.resize(n, 0);
        let mut m = 0;
        for k in 0..n {
            // Branch-free: every key is written, the non-zero ones kept.
            let bits = order_bits(block[k * LANES + q]);
            px.keys[m] = ((bits as u64) << 32) | k as u64;
            m += (bits > zero) as usize;
        }
        px.keys.truncate(m);
        let (lo, hi) = robust.ranks(m, true);
        if lo > 0 && lo < m {
            px.keys.select_nth_unstable(lo);
        }
        if hi > lo && hi < m {
            px.keys[lo..].select_nth_unstable(hi - lo);
        }
        for &key in &px.keys[lo..hi] {
            px.lane_cand[key as u32 as usize].0[q] = 1.0;
        }
        kept[q] = hi - lo;
    }
    kept
}

/// [`order_bits`] as a signed integer in the same order (branch-free: a
/// negative value's bits below the sign flipped).
#[inline(always)]
fn signed_order_bits(v: f32) -> i32 {
    let s = v.to_bits() as i32;
    s ^ (((s >> 31) as u32) >> 1) as i32
}

/// The least squares of each lane's observations of weight 1 in `w`
/// (`block`: the intensities `[light][lane]`; `w`: 0 / 1 per light and
/// lane), the weights into `flags`: `Some((g, RMS residual))`, `None` if
/// singular or zero.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma",
    "x86_64+sse4.1",
    "aarch64+neon"
))]
fn trimmed_lanes(
    plan: &Plan,
    block: &[f32],
    w: &[F8],
    flags: &mut [f32],
) -> [Option<(Vector3<f64>, f64)>; LANES] {
    let n = plan.n();
    let (mut a, mut rhs) = ([F8::default(); 6], [F8::default(); 3]);
    for k in 0..n {
        let wk = w[k];
        // The intensity selected, not multiplied, by the weight: a value
        // outside the kept ranks may be infinite or NaN (0 x inf is NaN).
        let i = lanes_f64(block, k).where_positive(wk);
        for (f, &wq) in flags[k * LANES..(k + 1) * LANES].iter_mut().zip(&wk.0) {
            *f = wq as f32;
        }
        let (vv, v) = (&plan.vv_wide[k], &plan.v_wide[k]);
        for e in 0..6 {
            a[e] += wk * vv[e];
        }
        let wi = wk * i;
        for e in 0..3 {
            rhs[e] += wi * v[e];
        }
    }
    let mut g = [None; LANES];
    let mut gl = [F8::default(); 3];
    for q in 0..LANES {
        g[q] = solve_normal(&a.map(|v| v.0[q]), &rhs.map(|v| v.0[q]));
        if let Some(gq) = g[q] {
            for e in 0..3 {
                gl[e].0[q] = gq[e];
            }
        }
    }
    // The RMS residual of the kept observations.
    let (mut num, mut den) = (F8::default(), F8::default());
    for k in 0..n {
        let i = lanes_f64(block, k).where_positive(w[k]);
        let v = &plan.v_wide[k];
        let r = gl[0] * v[0] + gl[1] * v[1] + gl[2] * v[2] - i;
        num += w[k] * r * r;
        den += w[k];
    }
    let mut answers = [None; LANES];
    for q in 0..LANES {
        answers[q] = g[q].map(|g| (g, (num.0[q] / den.0[q]).sqrt()));
    }
    answers
}

/// Light `k`'s intensities of a block (`[light][lane]`) in f64.
#[inline(always)]
fn lanes_f64(block: &[f32], k: usize) -> F8 {
    let mut i = F8::default();
    for (o, &x) in i.0.iter_mut().zip(&block[k * LANES..(k + 1) * LANES]) {
        *o = x as f64;
    }
    i
}

/// The chunk's per-pixel answers.
struct Answers<'a> {
    gx: &'a mut [f32],
    gy: &'a mut [f32],
    gz: &'a mut [f32],
    count: &'a mut [f32],
    ok: &'a mut [bool],
    sq: &'a mut [f32],
}

impl Answers<'_> {
    /// Pixel `j`'s answer: `Some((g, observations used, RMS residual))`,
    /// or unsolved (the observations with a weight in `w` counted).
    fn set(&mut self, j: usize, result: Option<(Vector3<f64>, usize, f64)>, w: &[f64]) {
        match result {
            Some((g, count, rms)) => {
                self.gx[j] = g[0] as f32;
                self.gy[j] = g[1] as f32;
                self.gz[j] = g[2] as f32;
                self.ok[j] = true;
                self.count[j] = count as f32;
                self.sq[j] = rms as f32;
            }
            None => {
                self.gx[j] = 0.0;
                self.gy[j] = 0.0;
                self.gz[j] = 0.0;
                self.ok[j] = false;
                self.count[j] = w.iter().filter(|&&w| w > 0.0).count() as f32;
                self.sq[j] = f32::NAN;
            }
        }
    }
}

/// A block's pixels waiting for their IRLS: `g` (the trimmed start, then
/// the answer), `1 / σ`, which lanes take part, and their candidates'
/// count.
#[derive(Default)]
struct IrlsLanes {
    g: [F8; 3],
    inv: F8,
    active: [bool; LANES],
    used: [usize; LANES],
}

/// What [`solve_pixel`] leaves: an answer, or an IRLS to run from `g` with
/// the residual scale `σ` (the candidates in `px.cand`).
enum Solved {
    Done(Option<(Vector3<f64>, usize, f64)>),
    Irls(Vector3<f64>, f64),
}

/// `lobes`' second pass: the first pass's normals at the pixel and its four
/// neighbours (those solved).
fn prior_starts(plan: &Plan, r: usize, c: usize) -> ([Vector3<f64>; 5], usize) {
    let mut out = [Vector3::zeros(); 5];
    let mut len = 0;
    let Some((map, w)) = &plan.prior else {
        return (out, 0);
    };
    let (w, h) = (*w, map.len() / 3 / *w);
    let cells = [
        (r as isize, c as isize),
        (r as isize - 1, c as isize),
        (r as isize + 1, c as isize),
        (r as isize, c as isize - 1),
        (r as isize, c as isize + 1),
    ];
    // A profile pass refines each pixel from its own normal only.
    let cells = if plan.profile.is_some() {
        &cells[..1]
    } else {
        &cells[..]
    };
    for &(rr, cc) in cells {
        if rr < 0 || cc < 0 || rr as usize >= h || cc as usize >= w {
            continue;
        }
        let p = (rr as usize * w + cc as usize) * 3;
        let v = Vector3::new(map[p] as f64, map[p + 1] as f64, map[p + 2] as f64);
        if v.iter().all(|x| x.is_finite()) && v.norm() > 0.5 {
            out[len] = v;
            len += 1;
        }
    }
    (out, len)
}

/// One pixel of the IRLS methods (ranked, its trimmed start and residual
/// scale: the IRLS itself runs in lanes) or of `lobes` (solved here):
/// `Done(Some((g, observations used, weighted RMS residual)))` with the
/// final weights in `px.w`. `starts`: `lobes`' second-pass starts.
fn solve_pixel(plan: &Plan, px: &mut Pixel, starts: &[Vector3<f64>]) -> Solved {
    let n = plan.n();
    // Rank by integer keys: the value's order-preserving bits above the
    // index (ties broken by index, so the ranks are deterministic and every
    // key distinct).
    px.keys.clear();
    px.keys.extend(
        px.obs
            .iter()
            .enumerate()
            .map(|(k, &v)| ((order_bits(v) as u64) << 32) | k as u64),
    );
    // Exact zeros (attached shadows, values below the quantisation) are
    // never used; the fractions are of the remaining observations.
    let zero = order_bits(0.0) as u64;
    let zeros = px.keys.iter().filter(|&&key| key >> 32 <= zero).count();
    // `lobes` has its own bright cut, for its trimmed start and its fit.
    let robust = if plan.method == Method::Lobes {
        Robust {
            trim_bright: plan.robust.lobe_bright,
            ..plan.robust
        }
    } else {
        plan.robust
    };
    let (lo, hi) = robust.ranks(n - zeros, true);
    let (lo, hi) = (lo + zeros, hi + zeros);
    let lo_irls = robust.ranks(n - zeros, false).0 + zeros;
    // `lobes` fits every non-zero observation below the bright cut.
    let hi_fit = Robust {
        trim_dark: 0.0,
        ..robust
    }
    .ranks(n - zeros, true)
    .1 + zeros;
    // Only the rank ranges are used: partial selections at their bounds
    // (O(n) each) instead of a full sort, and only at the bounds the
    // method reads (IRLS: the trimmed start's ranks and the candidates
    // above the dark cut; lobes: also the zeros and its own bright cut).
    let mut all = [lo, hi, lo_irls, zeros, hi_fit];
    let cuts = match plan.method {
        Method::Lobes => &mut all[..],
        _ => &mut all[..3],
    };
    cuts.sort_unstable();
    let mut start = 0;
    for &cut in cuts.iter() {
        if cut > start && cut < n {
            px.keys[start..].select_nth_unstable(cut - start);
        }
        start = start.max(cut);
    }
    px.order.clear();
    px.order.extend(px.keys.iter().map(|&key| key as u32));
    px.w.fill(0.0);
    for &k in &px.order[lo..hi] {
        px.w[k as usize] = 1.0;
    }
    let Some(g) = subset_solve(plan, &px.obs, &px.order[lo..hi]) else {
        return Solved::Done(None);
    };

    // IRLS over the observations above the dark cut.
    px.cand.fill(false);
    for &k in &px.order[lo_irls..] {
        px.cand[k as usize] = true;
    }
    residuals(plan, &px.obs, &g, &mut px.r);
    // Robust scale of the trimmed fit's residuals.
    px.tmp.clear();
    px.tmp
        .extend((0..n).filter(|&k| px.w[k] > 0.0).map(|k| px.r[k].abs()));
    let mid = px.tmp.len() / 2;
    let (_, med, _) = px.tmp.select_nth_unstable_by(mid, f64::total_cmp);
    let mean = px.obs.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
    let sigma = (MAD * *med).max(MIN_SCALE * mean.abs().max(f64::MIN_POSITIVE));
    if plan.method == Method::Lobes {
        // The fit's observations: every non-zero one below the bright cut.
        // The dark end stays (the model has attached shadows, and the
        // Cauchy weights discount cast ones); the bright cut keeps the fit
        // to the low-frequency part of the reflectance.
        let hi = hi_fit;
        px.cand.fill(false);
        px.idx.clear();
        px.w.fill(0.0);
        for &k in &px.order[zeros..hi] {
            px.cand[k as usize] = true;
            px.idx.push(k);
            px.w[k as usize] = 1.0;
        }
        // A second start: the Lambertian fit on those observations.
        let lambertian = subset_solve(plan, &px.obs, &px.order[zeros..hi]);
        let Some((g, rms)) = super::lobes::refine(plan, px, g, lambertian, starts, sigma) else {
            return Solved::Done(None);
        };
        let used = px.cand.iter().filter(|&&c| c).count();
        return Solved::Done(Some((g, used, rms)));
    }
    Solved::Irls(g, sigma)
}

/// The IRLS iterations of a block's active lanes ([`LANES`] pixels; `grey`
/// the block's intensities `[light][lane]`, `cand` each light's candidate
/// lanes as 1 / 0) from `lanes.g`, with the method's weight `weight(r / σ)`
/// over the candidates: each step one pass over the lights accumulates
/// every lane's normal equations. A lane stops when `|Δg| <= tolerance
/// |g|`, after `max_iterations`, or when its weighted system becomes
/// singular (keeping its last `g`), as the per-pixel iteration did; the
/// others go on. Leaves the answers in `lanes.g` and the final weights (of
/// the last step's pass) in `w`; returns each lane's `Σ w r²` and `Σ w`
/// at its answer.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma",
    "x86_64+sse4.1",
    "aarch64+neon"
))]
fn irls_lanes(
    plan: &Plan,
    grey: &[f32],
    cand: &[F8],
    lanes: &mut IrlsLanes,
    w: &mut [F8],
) -> (F8, F8) {
    let c = match plan.method {
        Method::Huber => plan.robust.huber_k,
        Method::Tukey => plan.robust.tukey_c,
        _ => plan.robust.cauchy_c,
    } as f64;
    let ci = 1.0 / c;
    match plan.method {
        Method::Cauchy => irls_steps(plan, grey, cand, lanes, w, |u| {
            let t = u * ci;
            F8::splat(1.0) / (t * t + 1.0)
        }),
        Method::Huber => irls_steps(plan, grey, cand, lanes, w, |u| {
            (F8::splat(c) / u.map(f64::abs)).map(|v| v.min(1.0))
        }),
        Method::Tukey => irls_steps(plan, grey, cand, lanes, w, |u| {
            let t = u * ci;
            let q = F8::splat(1.0) - t * t;
            (q * q).where_positive(q)
        }),
        _ => irls_steps(plan, grey, cand, lanes, w, |u| {
            F8::splat(1.0) / u.map(|v| v.abs().max(1e-3))
        }),
    }
}

/// The light `k` of a block: its direction and the lanes' intensities.
#[inline(always)]
fn light(plan: &Plan, grey: &[f32], k: usize) -> ([f64; 3], F8) {
    (plan.v_wide[k], lanes_f64(grey, k))
}

#[inline(always)]
fn irls_steps(
    plan: &Plan,
    grey: &[f32],
    cand: &[F8],
    lanes: &mut IrlsLanes,
    w: &mut [F8],
    weight: impl Fn(F8) -> F8,
) -> (F8, F8) {
    let n = plan.n();
    let tol = plan.robust.tolerance as f64;
    let mut active = lanes.active;
    // The `g` each lane's final weights come from.
    let mut gw = lanes.g;
    for _ in 0..plan.robust.max_iterations {
        let g = lanes.g;
        let (mut a, mut b) = ([F8::default(); 6], [F8::default(); 3]);
        for k in 0..n {
            // Non-candidates' intensities selected away (they may be
            // infinite or NaN: 0 x inf is NaN).
            let ([x, y, z], i) = light(plan, grey, k);
            let i = i.where_positive(cand[k]);
            let r = g[0] * x + g[1] * y + g[2] * z - i;
            let wk = weight(r * lanes.inv).where_positive(cand[k]);
            let (wx, wy, wz) = (wk * x, wk * y, wk * z);
            a[0] += wx * x;
            a[1] += wx * y;
            a[2] += wx * z;
            a[3] += wy * y;
            a[4] += wy * z;
            a[5] += wz * z;
            b[0] += wx * i;
            b[1] += wy * i;
            b[2] += wz * i;
        }
        for q in 0..LANES {
            if !active[q] {
                continue;
            }
            let gq = Vector3::new(g[0].0[q], g[1].0[q], g[2].0[q]);
            for e in 0..3 {
                gw[e].0[q] = gq[e];
            }
            let Some(next) = solve_normal(&a.map(|v| v.0[q]), &b.map(|v| v.0[q])) else {
                active[q] = false;
                continue;
            };
            for e in 0..3 {
                lanes.g[e].0[q] = next[e];
            }
            if (next - gq).norm() <= tol * next.norm() {
                active[q] = false;
            }
        }
        if !active.iter().any(|&a| a) {
            break;
        }
    }
    // The final weights, and the weighted residuals at the answers.
    let g = lanes.g;
    let (mut num, mut den) = (F8::default(), F8::default());
    for k in 0..n {
        let ([x, y, z], i) = light(plan, grey, k);
        let i = i.where_positive(cand[k]);
        let rw = gw[0] * x + gw[1] * y + gw[2] * z - i;
        let wk = weight(rw * lanes.inv).where_positive(cand[k]);
        w[k] = wk;
        let r = g[0] * x + g[1] * y + g[2] * z - i;
        num += wk * r * r;
        den += wk;
    }
    (num, den)
}

/// The solution of the normal equations `[a] g = b` (`a` the upper triangle
/// xx xy xz yy yz zz), or `None` if singular or zero.
#[inline(always)]
fn solve_normal(a: &[f64; 6], b: &[f64; 3]) -> Option<Vector3<f64>> {
    let m = Matrix3::new(a[0], a[1], a[2], a[1], a[3], a[4], a[2], a[4], a[5]);
    solve_sym3(&m, &Vector3::from(*b)).filter(|g| {
        let r = g.norm();
        r.is_finite() && r > 0.0
    })
}

/// The bits of `v` as an unsigned integer in the order of `f32::total_cmp`.
#[inline(always)]
fn order_bits(v: f32) -> u32 {
    let b = v.to_bits();
    if b >> 31 == 1 { !b } else { b | 0x8000_0000 }
}

/// `argmin_g Σ_{k ∈ keep} (v_k · g - i_k)²` (the observations of `keep`
/// only, gathered: no pass over the others), or `None` if singular or zero.
fn subset_solve(plan: &Plan, obs: &[f32], keep: &[u32]) -> Option<Vector3<f64>> {
    let (mut a, mut b) = ([0.0f64; 6], [0.0f64; 3]);
    for &k in keep {
        let k = k as usize;
        for (acc, &x) in a.iter_mut().zip(&plan.vv_wide[k]) {
            *acc += x;
        }
        let i = obs[k] as f64;
        for (acc, &x) in b.iter_mut().zip(&plan.v_wide[k]) {
            *acc += i * x;
        }
    }
    solve_normal(&a, &b)
}

fn residuals(plan: &Plan, obs: &[f32], g: &Vector3<f64>, r: &mut [f64]) {
    for ((rk, &i), v) in r.iter_mut().zip(obs).zip(&plan.v_wide) {
        *rk = v[0] * g[0] + v[1] * g[1] + v[2] * g[2] - i as f64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The ranks counted in lanes keep what the partial selections keep,
    /// with each kernel this machine has (AVX2; AVX-512 too if present):
    /// ties (few distinct values), zeros of both signs, negatives,
    /// infinities and NaNs of both signs, dead lanes, lanes with no or one
    /// usable observation, lengths 1 to 130.
    #[test]
    fn the_lane_ranks_keep_what_the_selections_keep() {
        if !ranks::available() {
            eprintln!("no AVX2 here: the lane ranks are not used, not tested");
            return;
        }
        let values = [
            0.0f32,
            -0.0,
            0.25,
            0.5,
            0.5,
            1.0,
            -1.0,
            3.0,
            1e-40,
            f32::INFINITY,
            f32::NAN,
            -f32::NAN,
            f32::NEG_INFINITY,
        ];
        let mut next = ranks::xorshift(0x2545_f491_4f6c_dd1d);
        let mut cases = Vec::new();
        // Short stacks, one kind of lane each: all zero, one usable, all
        // tied, rising, falling, alternate zeros, -0.0s, a NaN.
        for n in 1..=6 {
            let block: Vec<f32> = (0..n * LANES)
                .map(|i| {
                    let (k, q) = (i / LANES, i % LANES);
                    match q {
                        0 => 0.0,
                        1 if k == n - 1 => 2.0,
                        1 => -1.0,
                        2 => 1.0,
                        3 => k as f32 + 1.0,
                        4 => (n - k) as f32,
                        5 if k % 2 == 0 => 0.0,
                        5 => k as f32,
                        6 if k % 2 == 1 => -0.0,
                        6 => 0.5,
                        _ if k == 0 => f32::NAN,
                        _ => k as f32,
                    }
                })
                .collect();
            cases.push((block, [true; LANES], Robust::default()));
        }
        for case in 0..400 {
            let n = 1 + (next() % 130) as usize;
            let distinct = 1 + (next() % values.len() as u64) as usize;
            let block: Vec<f32> = (0..n * LANES)
                .map(|_| {
                    let r = next();
                    if r.is_multiple_of(3) {
                        values[(r >> 8) as usize % distinct]
                    } else {
                        (r >> 40) as f32 / 1024.0 - 2.0
                    }
                })
                .collect();
            let mut live = [true; LANES];
            live[(next() % LANES as u64) as usize] = case % 2 == 0;
            let robust = Robust {
                trim_dark: (next() % 5) as f32 / 10.0,
                trim_bright: (next() % 5) as f32 / 10.0,
                ..Robust::default()
            };
            cases.push((block, live, robust));
        }
        let (mut a, mut b) = (Pixel::default(), Pixel::default());
        for (case, (block, live, robust)) in cases.iter().enumerate() {
            let n = block.len() / LANES;
            let selected = kept_by_selection(robust, block, *live, &mut b);
            for avx2 in [true, false] {
                ranks::FORCE_AVX2.with(|f| f.set(avx2));
                let counted = kept_by_counts(robust, block, *live, &mut a);
                assert_eq!(counted, selected, "case {case}: n {n} avx2 {avx2}");
                assert_eq!(a.lane_cand, b.lane_cand, "case {case}: n {n} avx2 {avx2}");
                for q in 0..LANES {
                    let marked = a.lane_cand.iter().filter(|c| c.0[q] > 0.0).count();
                    assert_eq!(marked, counted[q], "case {case}: lane {q}");
                }
            }
            ranks::FORCE_AVX2.with(|f| f.set(false));
            // The short stacks: what each kind of lane keeps.
            if case < 6 {
                assert_eq!(selected[0], 0, "all zero, n {n}");
                assert_eq!(selected[1], 1, "one usable, n {n}");
                assert_eq!(
                    selected[2],
                    robust.ranks(n, true).1 - robust.ranks(n, true).0
                );
            }
        }
    }

    #[test]
    fn order_bits_sort_as_total_cmp() {
        let mut v = [
            3.5f32,
            -0.0,
            0.0,
            -2.0,
            1e-40,
            f32::INFINITY,
            -1e-40,
            7.0,
            0.25,
        ];
        let mut by_bits = v;
        by_bits.sort_by_key(|&x| order_bits(x));
        v.sort_by(f32::total_cmp);
        assert_eq!(v.map(f32::to_bits), by_bits.map(f32::to_bits));
        for x in v
            .into_iter()
            .chain([f32::NAN, -f32::NAN, f32::NEG_INFINITY, -0.0])
        {
            assert_eq!(
                signed_order_bits(x),
                (order_bits(x) ^ 0x8000_0000) as i32,
                "{x}"
            );
        }
    }

    #[test]
    fn ranks_keep_at_least_three() {
        let r = Robust::default();
        assert_eq!(r.ranks(96, true), (19, 77));
        assert_eq!(r.ranks(96, false), (19, 96));
        assert_eq!(r.ranks(5, true), (1, 4));
        assert_eq!(r.ranks(3, true), (0, 3));
        let heavy = Robust {
            trim_dark: 0.6,
            trim_bright: 0.39,
            ..Default::default()
        };
        assert_eq!(heavy.ranks(10, true), (6, 9));
        assert_eq!(heavy.ranks(2, true), (0, 2));
    }

    #[test]
    fn check_names_the_parameter() {
        let bad = Robust {
            trim_dark: 0.7,
            trim_bright: 0.3,
            ..Default::default()
        };
        assert!(bad.check().unwrap_err().to_string().contains("trim_bright"));
        let bad = Robust {
            trim_dark: -0.1,
            ..Default::default()
        };
        assert!(bad.check().unwrap_err().to_string().contains("trim_dark"));
        let bad = Robust {
            max_iterations: 0,
            ..Default::default()
        };
        assert!(
            bad.check()
                .unwrap_err()
                .to_string()
                .contains("max_iterations")
        );
        let bad = Robust {
            cauchy_c: f32::NAN,
            ..Default::default()
        };
        assert!(bad.check().unwrap_err().to_string().contains("cauchy_c"));
        assert!(Robust::default().check().is_ok());
    }
}
