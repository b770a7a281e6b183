//! The pixel-parallel normal solve.
//!
//! Lambertian image formation: `i_k = ρ max(0, n · v_k)` for unit light
//! directions `v_k`. With `g = ρ n` every method solves a weighted least-squares
//! problem `min Σ_k w_k (v_k · g - i_k)²` per pixel:
//!
//! | method | weights `w_k` | system |
//! |---|---|---|
//! | `least-squares` | 1 | `g = (VᵀV)⁻¹ Vᵀ i`, one matrix for every pixel |
//! | `shadow-trick` | `i_k²` (Forsyth & Ponce: `diag(i) V g = diag(i) i`) | 3x3 per pixel |
//! | `threshold` | 1 if `shadow < i_k < saturation`, else 0 | 3x3 per pixel |
//! | `trimmed` | 1 for the pixel's observations ranked between the dark and bright cuts ([`Robust`]) | 3x3 per pixel |
//! | `cauchy`, `l1` | IRLS weights of the M-estimator, started from `trimmed` | 3x3 per pixel, iterated |
//!
//! Before any method the images are divided by the lights' intensities and
//! clamped at 0, converted to grey, and the grey clipped at
//! [`SolveOptions::clip`] if set (DiLiGenT's official recipe clips at 1).
//!
//! The work is split into chunks of image rows processed in parallel with
//! rayon; each chunk gathers the pixels inside the mask of all `n` images into
//! a small structure-of-arrays buffer (reused per thread, no per-pixel
//! allocation) and streams over the lights once to accumulate the normal
//! equations, then once more for the residual.

mod f8;
mod kernels;
mod lobes;
mod lowrank;
#[cfg(target_arch = "x86_64")]
mod ls_x86;
mod plan;
mod ranks;
mod robust;

pub use robust::Robust;

use crate::error::{Error, Result};
use crate::photometric::lights::Lights;
use crate::photometric::stack::{Row, Sample, Source, Stack, StoredView};
use nalgebra::{Matrix3, Vector3};
use ndarray::{Array2, Array3, ArrayView2, ArrayView4};
use plan::{ChunkOut, Plan, solve_chunk, with_scratch};
use rayon::prelude::*;

/// ITU-R BT.601 luma weights (R, G, B), what OpenCV's `COLOR_RGB2GRAY` uses.
pub use crate::standards::BT601;

/// A 3x3 system is treated as singular when `det(A) <= SINGULAR * (tr(A)/3)³`,
/// i.e. when its eigenvalues are very unequal (condition number beyond ~1e6)
/// or fewer than three independent lights remain.
pub const SINGULAR: f64 = 1e-6;

/// Pixels per chunk of work (about 1,000 pixels x n lights of f32 stay in L2).
const CHUNK_PIXELS: usize = 2048;

/// How the normals are solved per pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub enum Method {
    /// Ordinary least squares over every light.
    #[default]
    LeastSquares,
    /// Forsyth & Ponce's shadow trick: each equation weighted by the pixel's
    /// own intensity, so shadowed (zero) observations drop out.
    ShadowTrick,
    /// Drop observations at or below the shadow threshold or at or above the
    /// saturation level; least squares on the rest.
    Threshold,
    /// Per-pixel rank trimming (order statistics): drop each pixel's darkest
    /// [`Robust::trim_dark`] and brightest [`Robust::trim_bright`] fractions
    /// of observations (shadows and highlights), least squares on the rest.
    Trimmed,
    /// IRLS with Cauchy weights `1 / (1 + (r / (c σ))²)` ([`Robust::cauchy_c`];
    /// `σ` the pixel's robust residual scale), started from `trimmed`, over
    /// the observations above the dark cut.
    Cauchy,
    /// IRLS for the least absolute deviations (weights `1 / max(|r|, δ)`),
    /// started from `trimmed`, over the observations above the dark cut.
    L1,
    /// IRLS with Huber weights `min(1, k σ / |r|)` ([`Robust::huber_k`]):
    /// quadratic for small residuals, linear for large ones; as `cauchy`
    /// otherwise.
    Huber,
    /// IRLS with Tukey's biweight `(1 - (r / (c σ))²)²` inside `c σ`, zero
    /// outside ([`Robust::tukey_c`]): redescending, so gross outliers
    /// (highlights, cast shadows) get no weight at all; as `cauchy`
    /// otherwise.
    Tukey,
    /// Non-Lambertian: isotropic low-frequency reflectance, a diffuse term,
    /// a falloff term `(n · l)^4` and non-negative lobes `(n · h)^e` in the
    /// half-vector angle, the
    /// normal refined per pixel under Cauchy weights from `trimmed` (and
    /// other starts), then [`Robust::lobe_propagate`] passes in which each
    /// pixel also tries its neighbours' normals.
    Lobes,
    /// Low rank plus sparse errors (Wu et al. 2010): the stack as a rank-3
    /// matrix plus sparse errors, the dark observations missing, recovered by
    /// an augmented-Lagrangian iteration over all masked pixels at once;
    /// then least squares on the recovered observations.
    LowRank,
}

impl Method {
    /// Every method, for help texts and loops.
    pub const ALL: [Method; 10] = [
        Method::LeastSquares,
        Method::ShadowTrick,
        Method::Threshold,
        Method::Trimmed,
        Method::Cauchy,
        Method::L1,
        Method::Huber,
        Method::Tukey,
        Method::LowRank,
        Method::Lobes,
    ];

    /// Whether the method works on each pixel's ranked observations.
    pub fn is_robust(self) -> bool {
        matches!(
            self,
            Method::Trimmed
                | Method::Cauchy
                | Method::L1
                | Method::Huber
                | Method::Tukey
                | Method::Lobes
                | Method::LowRank
        )
    }
}

named_enum!(Method, "method", "method", {
    LeastSquares => "least-squares" | "ls" | "l2",
    ShadowTrick => "shadow-trick" | "shadow",
    Threshold => "threshold",
    Trimmed => "trimmed" | "trim" | "rank-trimming",
    Cauchy => "cauchy" | "irls-cauchy",
    L1 => "l1" | "irls-l1" | "lad",
    Huber => "huber" | "irls-huber",
    Tukey => "tukey" | "irls-tukey" | "biweight",
    Lobes => "lobes" | "non-lambertian",
    LowRank => "low-rank" | "rpca" | "wu",
});

/// What to do with colour (3-channel) images.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub enum ColourMode {
    /// Convert to grey with [`SolveOptions::grey_weights`]; one albedo channel.
    #[default]
    Grey,
    /// Normals from the grey solve, then a per-channel albedo
    /// `ρ_c = Σ w s_k i_ck / Σ w s_k²` with the shading `s_k = n · v_k` over the
    /// observations the solve used. Input with one channel gives one channel.
    PerChannel,
}

named_enum!(ColourMode, "colour", "colour mode", {
    Grey => "grey" | "gray",
    PerChannel => "per-channel" | "rgb" | "colour" | "color",
});

/// Options of [`solve`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveOptions {
    /// The per-pixel method.
    pub method: Method,
    /// `threshold` drops observations `<=` this (in the images' units, before
    /// the division by the light intensity). Default 0: exact zeros, i.e.
    /// attached shadows.
    pub shadow_threshold: f32,
    /// `threshold` drops observations with any channel `>=` this; `None`
    /// keeps them. Default `Some(1.0)`, the clipping level of integer images.
    pub saturation: Option<f32>,
    /// Weights of R, G, B for the grey conversion; default [`BT601`].
    pub grey_weights: [f32; 3],
    /// Grey or per-channel albedo.
    pub colour: ColourMode,
    /// Clip the grey intensities (after the division by the lights'
    /// intensities) at this value; `None` (default) does not clip. The
    /// official DiLiGenT recipe clips at 1.
    pub clip: Option<f32>,
    /// Parameters of the robust methods.
    pub robust: Robust,
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions {
            method: Method::LeastSquares,
            shadow_threshold: 0.0,
            saturation: Some(1.0),
            grey_weights: BT601,
            colour: ColourMode::Grey,
            clip: None,
            robust: Robust::default(),
        }
    }
}

impl SolveOptions {
    /// Checks the options (the CLI and Python both call this, and
    /// [`solve`] does): `shadow_threshold` finite and `>= 0`, `saturation`
    /// (if any) above it, grey weights finite, `>= 0`, not all zero.
    ///
    /// # Errors
    /// [`Error::Parameter`] naming the option and value.
    pub fn check(&self) -> Result<()> {
        let t = self.shadow_threshold;
        if !(t.is_finite() && t >= 0.0) {
            return Err(Error::parameter(
                "shadow_threshold",
                format!("{t}: expected a finite number >= 0"),
            ));
        }
        if let Some(s) = self.saturation
            && !(s > t)
        {
            return Err(Error::parameter(
                "saturation",
                format!("{s}: expected a number above shadow_threshold ({t}), or none"),
            ));
        }
        let g = self.grey_weights;
        if g.iter().any(|v| !(v.is_finite() && *v >= 0.0)) || g.iter().sum::<f32>() <= 0.0 {
            return Err(Error::parameter(
                "grey_weights",
                format!("{g:?}: expected finite weights >= 0, not all zero"),
            ));
        }
        if let Some(c) = self.clip
            && !(c.is_finite() && c > 0.0)
        {
            return Err(Error::parameter(
                "clip",
                format!("{c}: expected a finite number > 0, or none"),
            ));
        }
        self.robust.check()
    }
}

/// The result of [`solve`]. Arrays are indexed `[row, column, ...]`, row 0 at
/// the image top.
#[derive(Debug, Clone)]
pub struct NormalMap {
    /// Unit normals `(h, w, 3)` in the frame x right, y up, z towards the
    /// camera; NaN where unsolved.
    pub normals: Array3<f32>,
    /// Albedo `(h, w, 1)` (grey) or `(h, w, 3)` (per channel); NaN where unsolved.
    pub albedo: Array3<f32>,
    /// True where the pixel was solved.
    pub mask: Array2<bool>,
    /// Observations that entered the solve.
    pub lights_used: Array2<u16>,
    /// RMS of `v_k · g - i_k` over the observations used; NaN where unsolved.
    pub residual: Array2<f32>,
    /// Pixels solved.
    pub pixels_solved: usize,
    /// Pixels inside the input mask that could not be solved.
    pub pixels_unsolved: usize,
    /// `lobes` with profile passes: the object's diffuse profile `h` at
    /// `s = n · l = j / 8`, `j = 0..=8` (`h(1) = 1`; the diffuse term is
    /// `albedo s h(s)`); `None` otherwise.
    pub diffuse_profile: Option<Vec<f64>>,
}

impl NormalMap {
    /// Height of the maps.
    pub fn height(&self) -> usize {
        self.mask.nrows()
    }
    /// Width of the maps.
    pub fn width(&self) -> usize {
        self.mask.ncols()
    }
}

/// Checks the shapes of a solve's inputs; returns `(n, h, w, c)`.
pub(crate) fn check_inputs<S: Source + ?Sized>(
    images: &S,
    lights: &Lights,
    mask: Option<&ArrayView2<'_, bool>>,
) -> Result<(usize, usize, usize, usize)> {
    let (n, h, w, c) = images.dims();
    if n == 0 || h == 0 || w == 0 {
        return Err(Error::shape(
            "images",
            "a non-empty (n, h, w[, c]) stack",
            format!("{:?}", [n, h, w, c]),
        ));
    }
    if c != 1 && c != 3 {
        return Err(Error::shape(
            "images",
            "1 (grey) or 3 (RGB) channels",
            format!("{c} channels"),
        ));
    }
    if n != lights.len() {
        return Err(Error::shape(
            "lights",
            format!("one light per image ({n} images)"),
            format!("{} lights", lights.len()),
        ));
    }
    crate::check::mask(mask, h, w, "the images'")?;
    Ok((n, h, w, c))
}

/// Solves for albedo and normals at every pixel.
///
/// `images` is `(n, h, w, c)` with `c` = 1 or 3, linear intensities (any
/// strides). `mask` (`(h, w)`, optional) limits the pixels solved.
///
/// # Errors
/// [`Error::Shape`] for inconsistent shapes (image count vs lights, mask size,
/// channels), before any work. Unsolvable pixels are not errors: they are NaN
/// with `mask = false` and counted in [`NormalMap::pixels_unsolved`].
///
/// # Examples
/// ```
/// use photoform::photometric::{solve, Lights, SolveOptions};
/// use ndarray::Array4;
/// let lights = Lights::new(&[[0.0, 0.0, 1.0], [0.6, 0.0, 0.8], [0.0, 0.6, 0.8]]).unwrap();
/// // A flat patch facing the camera, albedo 0.5.
/// let images = Array4::from_shape_fn((3, 2, 2, 1), |(k, ..)| [0.5, 0.4, 0.4][k]);
/// let out = solve(images.view(), &lights, None, &SolveOptions::default()).unwrap();
/// assert!((out.normals[[0, 0, 2]] - 1.0).abs() < 1e-5);
/// assert!((out.albedo[[1, 1, 0]] - 0.5).abs() < 1e-5);
/// ```
pub fn solve(
    images: ArrayView4<'_, f32>,
    lights: &Lights,
    mask: Option<ArrayView2<'_, bool>>,
    opts: &SolveOptions,
) -> Result<NormalMap> {
    solve_source(&images, lights, mask, opts)
}

/// [`solve`] on a borrowed stack at its stored precision ([`StoredView`]):
/// `u8` and `u16` samples are scaled (`v / 255`, `v / 65535`) in the
/// solve's chunks, with no float copy of the stack.
///
/// # Errors
/// As [`solve`].
pub fn solve_stored<T: Sample>(
    images: &StoredView<'_, T>,
    lights: &Lights,
    mask: Option<ArrayView2<'_, bool>>,
    opts: &SolveOptions,
) -> Result<NormalMap> {
    solve_source(images, lights, mask, opts)
}

/// [`solve`] on a [`Stack`] at its stored precision. A stack that holds
/// only a mask's pixels is solved on that mask (`mask` is then `None` or
/// the same mask).
///
/// # Errors
/// As [`solve`]; [`Error::Shape`] for a `mask` other than a packed stack's.
pub fn solve_stack(
    stack: &Stack,
    lights: &Lights,
    mask: Option<ArrayView2<'_, bool>>,
    opts: &SolveOptions,
) -> Result<NormalMap> {
    if stack.is_unread() {
        return Err(Error::parameter(
            "images",
            "the stack holds no samples: its dataset was loaded without its images",
        ));
    }
    let mask = match (stack.mask(), mask) {
        (Some(m), None) => Some(m.view()),
        (Some(m), Some(g)) if m.view() == g => Some(g),
        (Some(_), Some(_)) => {
            return Err(Error::shape(
                "mask",
                "the mask the stack was read with",
                "another mask",
            ));
        }
        (None, g) => g,
    };
    solve_source(stack, lights, mask, opts)
}

/// [`solve`] on any [`Source`].
pub(crate) fn solve_source<S: Source + ?Sized>(
    images: &S,
    lights: &Lights,
    mask: Option<ArrayView2<'_, bool>>,
    opts: &SolveOptions,
) -> Result<NormalMap> {
    opts.check()?;
    let (_, h, w, c) = check_inputs(images, lights, mask.as_ref())?;
    let albedo_channels = match opts.colour {
        ColourMode::Grey => 1,
        ColourMode::PerChannel => c,
    };
    let plan = Plan::new(lights, c, opts);

    let mut out = Outputs::new(h, w, albedo_channels)?;
    let mut profile = None;
    if opts.method == Method::LowRank {
        let chunk = out.chunk(0, h, w, albedo_channels);
        lowrank::solve_low_rank(&plan, images, mask.as_ref(), w, chunk)?;
    } else {
        let mut plan = plan;
        for pass in 0..passes(opts) {
            out.start_pass(&mut plan, w, pass);
            run_pass(
                &plan,
                images,
                mask.as_ref(),
                w,
                out.chunk(0, h, w, albedo_channels),
            );
        }
        profile = plan.profile;
    }
    out.finish(h, w, albedo_channels, mask, profile)
}

/// Passes of a method: `lobes` solves each pixel, then re-solves it from
/// its own and its neighbours' previous answers (the propagation passes,
/// then the passes with the object's diffuse profile).
fn passes(opts: &SolveOptions) -> usize {
    if opts.method == Method::Lobes {
        1 + opts.robust.lobe_propagate + opts.robust.lobe_profile
    } else {
        1
    }
}

/// The full-frame output buffers of a solve.
struct Outputs {
    normals: Vec<f32>,
    albedo: Vec<f32>,
    solved: Vec<bool>,
    used: Vec<u16>,
    residual: Vec<f32>,
}

impl Outputs {
    fn new(h: usize, w: usize, ca: usize) -> Result<Self> {
        // Outputs larger than the caches (7 MB for 512x612) are filled in
        // parallel: a serial fill was a few percent of a least-squares solve,
        // on one core. Smaller ones are filled on this thread, so they are
        // still in its cache when the chunks write them (filled in parallel,
        // four concurrent small solves evicted each other's: 1.2x the time of
        // the same solves in sequence, against 1.0-1.1 filled here).
        const PARALLEL_FILL_BYTES: usize = 4 << 20;
        fn fill<T: Clone + Send + Sync>(what: &str, n: usize, v: T, par: bool) -> Result<Vec<T>> {
            if par {
                crate::limits::try_vec_par(what, n, v)
            } else {
                crate::limits::try_vec(what, n, v)
            }
        }
        let par = h * w * (19 + 4 * ca) >= PARALLEL_FILL_BYTES;
        Ok(Outputs {
            normals: fill("normals", h * w * 3, f32::NAN, par)?,
            albedo: fill("albedo", h * w * ca, f32::NAN, par)?,
            solved: fill("mask", h * w, false, par)?,
            used: fill("lights used", h * w, 0u16, par)?,
            residual: fill("residual", h * w, f32::NAN, par)?,
        })
    }

    /// Rows `r0..r1` of the outputs.
    fn chunk(&mut self, r0: usize, r1: usize, w: usize, ca: usize) -> ChunkOut<'_> {
        ChunkOut {
            normals: &mut self.normals[r0 * w * 3..r1 * w * 3],
            albedo: &mut self.albedo[r0 * w * ca..r1 * w * ca],
            solved: &mut self.solved[r0 * w..r1 * w],
            used: &mut self.used[r0 * w..r1 * w],
            residual: &mut self.residual[r0 * w..r1 * w],
        }
    }

    /// Before pass `pass`: `lobes` reads the previous pass's normals, and
    /// in its profile passes the profile fitted to the previous pass's fits.
    fn start_pass(&self, plan: &mut Plan, w: usize, pass: usize) {
        if plan.method != Method::Lobes {
            return;
        }
        if self.solved.iter().any(|&s| s) {
            plan.prior = Some((self.normals.clone(), w));
        }
        let sums = std::mem::take(
            &mut *plan
                .profile_sums
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner),
        );
        let first_profile = 1 + plan.robust.lobe_propagate;
        if pass >= first_profile
            && let Some(p) = sums.fit()
        {
            plan.profile = Some(p);
        }
        let last = first_profile + plan.robust.lobe_profile;
        plan.collect_profile = pass + 1 >= first_profile && pass + 1 < last;
    }

    fn finish(
        self,
        h: usize,
        w: usize,
        ca: usize,
        mask: Option<ArrayView2<'_, bool>>,
        profile: Option<lobes::Profile>,
    ) -> Result<NormalMap> {
        let pixels_solved = self.solved.iter().filter(|&&s| s).count();
        let inside = match &mask {
            Some(m) => m.iter().filter(|&&v| v).count(),
            None => h * w,
        };
        let shape_err =
            |e: ndarray::ShapeError| Error::shape("output", "consistent sizes", e.to_string());
        Ok(NormalMap {
            normals: Array3::from_shape_vec((h, w, 3), self.normals).map_err(shape_err)?,
            albedo: Array3::from_shape_vec((h, w, ca), self.albedo).map_err(shape_err)?,
            mask: Array2::from_shape_vec((h, w), self.solved).map_err(shape_err)?,
            lights_used: Array2::from_shape_vec((h, w), self.used).map_err(shape_err)?,
            residual: Array2::from_shape_vec((h, w), self.residual).map_err(shape_err)?,
            pixels_solved,
            pixels_unsolved: inside - pixels_solved,
            diffuse_profile: profile.map(|p| p.h.to_vec()),
        })
    }
}

/// One pass of a per-pixel method over the rows of `images` (a whole
/// image, or a band of one: `plan.row0` is its first row), in parallel
/// chunks of rows, into `out` (the same rows).
fn run_pass<S: Source + ?Sized>(
    plan: &Plan,
    images: &S,
    mask: Option<&ArrayView2<'_, bool>>,
    w: usize,
    out: ChunkOut<'_>,
) {
    let h = images.dims().1;
    let ca = out.albedo.len().checked_div(h * w).unwrap_or(1).max(1);
    let rows_per_chunk = (CHUNK_PIXELS / w).max(1);
    out.normals
        .par_chunks_mut(rows_per_chunk * w * 3)
        .zip(out.albedo.par_chunks_mut(rows_per_chunk * w * ca))
        .zip(out.solved.par_chunks_mut(rows_per_chunk * w))
        .zip(out.used.par_chunks_mut(rows_per_chunk * w))
        .zip(out.residual.par_chunks_mut(rows_per_chunk * w))
        .enumerate()
        .for_each(|(chunk, ((((nrm, alb), ok), usd), res))| {
            let r0 = chunk * rows_per_chunk;
            let r1 = (r0 + rows_per_chunk).min(h);
            let out = ChunkOut {
                normals: nrm,
                albedo: alb,
                solved: ok,
                used: usd,
                residual: res,
            };
            with_scratch(|scratch| solve_chunk(plan, images, mask, r0, r1, w, scratch, out));
        });
}

/// [`solve`] of a stack too large for memory, band by band: `band(i)`
/// returns the stack of the rows `bands[i]` (every image), e.g. read back
/// from a staging file ([`crate::io::StagedStack`]). Only the band being
/// solved is in memory beside the full-frame outputs. The results are
/// those of [`solve`] on the whole stack, bit for bit: every method but
/// `low-rank` (which needs the whole matrix; refused) solves each pixel
/// from its own observations, and `lobes`' neighbour pass reads the
/// previous pass's full-frame normals.
///
/// # Errors
/// As [`solve`]; [`Error::Parameter`] for `low-rank`; the errors of `band`.
pub fn solve_bands(
    dims: (usize, usize, usize, usize),
    lights: &Lights,
    mask: Option<ArrayView2<'_, bool>>,
    opts: &SolveOptions,
    bands: &[(usize, usize)],
    mut band: impl FnMut(usize) -> Result<Stack>,
) -> Result<NormalMap> {
    opts.check()?;
    let (n, h, w, c) = dims;
    if opts.method == Method::LowRank {
        return Err(Error::parameter(
            "method",
            "low-rank solves the whole stack as one matrix and cannot run in bands: \
             give it the memory (no memory budget) or choose a per-pixel method",
        ));
    }
    if n != lights.len() {
        return Err(Error::shape(
            "lights",
            format!("one light per image ({n} images)"),
            format!("{} lights", lights.len()),
        ));
    }
    crate::check::mask(mask.as_ref(), h, w, "the images'")?;
    let ca = match opts.colour {
        ColourMode::Grey => 1,
        ColourMode::PerChannel => c,
    };
    let mut plan = Plan::new(lights, c, opts);
    let mut out = Outputs::new(h, w, ca)?;
    for pass in 0..passes(opts) {
        out.start_pass(&mut plan, w, pass);
        for (i, &(r0, r1)) in bands.iter().enumerate() {
            let stack = band(i)?;
            let (bn, bh, bw, bc) = stack.dim();
            if (bn, bh, bw, bc) != (n, r1 - r0, w, c) {
                return Err(Error::shape(
                    format!("band {i} (rows {r0}..{r1})"),
                    format!("{n}x{}x{w}x{c}", r1 - r0),
                    format!("{bn}x{bh}x{bw}x{bc}"),
                ));
            }
            plan.row0 = r0;
            let bmask = mask.as_ref().map(|m| m.slice(ndarray::s![r0..r1, ..]));
            run_pass(&plan, &stack, bmask.as_ref(), w, out.chunk(r0, r1, w, ca));
        }
        plan.row0 = 0;
    }
    out.finish(h, w, ca, mask, plan.profile)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array4, s};

    #[test]
    fn the_clamp_answers_as_the_nested_form_bit_for_bit() {
        let nested = |v: f32, clip: f32| {
            if v < 0.0 {
                0.0
            } else if v > clip {
                clip
            } else {
                v
            }
        };
        let values = [
            f32::NAN,
            -f32::NAN,
            0.0,
            -0.0,
            -1e-45,
            1e-45,
            0.5,
            1.0,
            1.0 + f32::EPSILON,
            -3.0,
            7.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MAX,
        ];
        for clip in [1.0, 1e-30, 0.75, f32::MAX, f32::INFINITY] {
            for v in values {
                let (a, b) = (plan::clamp_grey(v, clip), nested(v, clip));
                assert_eq!(a.to_bits(), b.to_bits(), "clamp({v}, {clip})");
            }
        }
    }

    fn lights5() -> Lights {
        Lights::new(&[
            [0.0, 0.0, 1.0],
            [0.5, 0.0, 1.0],
            [-0.5, 0.1, 1.0],
            [0.0, 0.5, 1.0],
            [0.1, -0.5, 1.0],
        ])
        .unwrap()
    }

    /// Renders pixels with the given normals and albedo under `lights`, no shadows.
    fn render_pixels(normals: &[[f64; 3]], albedo: f64, lights: &Lights) -> Array4<f32> {
        Array4::from_shape_fn((lights.len(), 1, normals.len(), 1), |(k, _, j, _)| {
            let l = lights.direction(k);
            let n = Vector3::from(normals[j]).normalize();
            (albedo * n.dot(&l)) as f32
        })
    }

    #[test]
    fn least_squares_recovers_tilted_normals() {
        let lights = lights5();
        let normals = [[0.1, 0.2, 1.0], [-0.3, 0.1, 1.0], [0.0, 0.0, 1.0]];
        let images = render_pixels(&normals, 0.7, &lights);
        // Low-rank works on the whole stack (a convex relaxation, not exact
        // on three pixels): tests/robust.rs checks it on real-sized scenes.
        for method in Method::ALL.into_iter().filter(|&m| m != Method::LowRank) {
            let opts = SolveOptions {
                method,
                ..Default::default()
            };
            let out = solve(images.view(), &lights, None, &opts).unwrap();
            assert_eq!(out.pixels_solved, 3, "{method}");
            for (j, n) in normals.iter().enumerate() {
                let t = Vector3::from(*n).normalize();
                for a in 0..3 {
                    assert!(
                        (out.normals[[0, j, a]] as f64 - t[a]).abs() < 1e-5,
                        "{method}"
                    );
                }
                assert!((out.albedo[[0, j, 0]] - 0.7).abs() < 1e-5, "{method}");
                assert!(out.residual[[0, j]] < 1e-5, "{method}");
            }
        }
    }

    #[test]
    fn dark_pixels_are_unsolved_not_errors() {
        let lights = lights5();
        let images = Array4::<f32>::zeros((5, 2, 3, 1));
        let out = solve(images.view(), &lights, None, &SolveOptions::default()).unwrap();
        assert_eq!(out.pixels_solved, 0);
        assert_eq!(out.pixels_unsolved, 6);
        assert!(out.normals.iter().all(|v| v.is_nan()));
        assert!(!out.mask.iter().any(|&m| m));
    }

    #[test]
    fn grey_least_squares_writes_whole_blocks_partial_rows_and_unsolved_pixels() {
        // 37 columns: two whole blocks of the answer kernel and a tail.
        let lights = lights5();
        let (h, w) = (3, 37);
        let normal = |r: usize, c: usize| {
            Vector3::new(0.02 * c as f64 - 0.35, 0.1 * r as f64 - 0.1, 1.0).normalize()
        };
        let mut images = Array4::from_shape_fn((lights.len(), h, w, 1), |(k, r, c, _)| {
            (0.6 * normal(r, c).dot(&lights.direction(k))) as f32
        });
        // Dark pixels: in a whole block of row 0 and in the masked row 1.
        images.slice_mut(s![.., 0, 20, ..]).fill(0.0);
        images.slice_mut(s![.., 1, 4, ..]).fill(0.0);
        let check = |out: &NormalMap, inside: &dyn Fn(usize, usize) -> bool| {
            for r in 0..h {
                for c in 0..w {
                    let dark = (r, c) == (0, 20) || (r, c) == (1, 4);
                    let at = format!("pixel ({r}, {c})");
                    if inside(r, c) && !dark {
                        assert!(out.mask[[r, c]], "{at}");
                        assert_eq!(out.lights_used[[r, c]], 5, "{at}");
                        assert!((out.albedo[[r, c, 0]] - 0.6).abs() < 1e-5, "{at}");
                        assert!(out.residual[[r, c]] < 1e-5, "{at}");
                        for a in 0..3 {
                            assert!(
                                (out.normals[[r, c, a]] as f64 - normal(r, c)[a]).abs() < 1e-5,
                                "{at}"
                            );
                        }
                    } else {
                        assert!(!out.mask[[r, c]], "{at}");
                        let used = if inside(r, c) { 5 } else { 0 };
                        assert_eq!(out.lights_used[[r, c]], used, "{at}");
                        assert!(
                            out.albedo[[r, c, 0]].is_nan() && out.residual[[r, c]].is_nan(),
                            "{at}"
                        );
                        assert!((0..3).all(|a| out.normals[[r, c, a]].is_nan()), "{at}");
                    }
                }
            }
        };
        let opts = SolveOptions::default();
        let out = solve(images.view(), &lights, None, &opts).unwrap();
        check(&out, &|_, _| true);
        assert_eq!((out.pixels_solved, out.pixels_unsolved), (h * w - 2, 2));
        // Row 0 whole, row 1 every other column, row 2 empty.
        let inside = |r: usize, c: usize| r == 0 || (r == 1 && c.is_multiple_of(2));
        let mask = ndarray::Array2::from_shape_fn((h, w), |(r, c)| inside(r, c));
        let out = solve(images.view(), &lights, Some(mask.view()), &opts).unwrap();
        check(&out, &inside);
        assert_eq!(out.pixels_unsolved, 2);
    }

    /// A chunk of whole rows solved as one span (no mask, a contiguous
    /// source) gives the bits of the row-by-row spans that an all-true mask
    /// makes, and of a strided view (no contiguous rows): 13 images (groups
    /// of 8, 4 and 1), widths whose chunks hold 1, 3 and 6 rows, odd values
    /// (negatives, above the clip, NaN, ±inf), float32 and 16-bit samples.
    #[test]
    fn merged_rows_give_the_row_by_row_bits() {
        let dirs: Vec<[f64; 3]> = (0..13)
            .map(|k| {
                let a = k as f64 * 0.48;
                [0.6 * a.cos(), 0.6 * a.sin(), 1.0]
            })
            .collect();
        let lights = Lights::new(&dirs).unwrap();
        let bits = |out: &NormalMap| {
            let f = |v: &f32| v.to_bits();
            (
                out.normals.iter().map(f).collect::<Vec<_>>(),
                out.albedo.iter().map(f).collect::<Vec<_>>(),
                out.residual.iter().map(f).collect::<Vec<_>>(),
                out.mask.clone(),
                out.lights_used.clone(),
            )
        };
        for (h, w) in [(3, 2100), (7, 612), (13, 300), (2, 5)] {
            let value = |k: usize, r: usize, c: usize| {
                let i = (k * 7919 + r * 104_729 + c * 15_485_863) % 1000;
                match i {
                    0 => f32::NAN,
                    1 => f32::INFINITY,
                    2 => -3.0,
                    3..=9 => 1.5,
                    _ => i as f32 / 1000.0,
                }
            };
            let images = Array4::from_shape_fn((13, h, w, 1), |(k, r, c, _)| value(k, r, c));
            let all = ndarray::Array2::from_elem((h, w), true);
            for clip in [None, Some(0.9)] {
                let opts = SolveOptions {
                    clip,
                    ..Default::default()
                };
                let at = format!("{h}x{w}, clip {clip:?}");
                let merged = solve(images.view(), &lights, None, &opts).unwrap();
                let rows = solve(images.view(), &lights, Some(all.view()), &opts).unwrap();
                assert_eq!(bits(&merged), bits(&rows), "{at}");
                assert!(merged.pixels_solved > 0, "{at}");
                // Columns stored reversed: a view with a negative column
                // stride, read row by row.
                let reversed =
                    Array4::from_shape_fn((13, h, w, 1), |(k, r, c, _)| value(k, r, w - 1 - c));
                let mut view = reversed.view();
                view.invert_axis(ndarray::Axis(2));
                assert!(view.as_slice().is_none() || w == 1);
                let strided = solve(view, &lights, None, &opts).unwrap();
                assert_eq!(bits(&merged), bits(&strided), "{at}, strided");
                // Every other image of a larger array: each image
                // contiguous, the stack not (its rows merge image by image).
                let spaced = Array4::from_shape_fn((26, h, w, 1), |(k, r, c, _)| {
                    if k % 2 == 0 { value(k / 2, r, c) } else { -1.0 }
                });
                let every = spaced.slice(s![..;2, .., .., ..]);
                assert!(every.as_slice().is_none());
                let spaced = solve(every, &lights, None, &opts).unwrap();
                assert_eq!(bits(&merged), bits(&spaced), "{at}, spaced images");
                // 16-bit samples, merged and row by row, borrowed and owned.
                let u16s: Vec<u16> = images
                    .iter()
                    .map(|&v| (v.clamp(0.0, 1.0) * 65535.0).round() as u16)
                    .collect();
                let stored =
                    StoredView::new(ndarray::ArrayView4::from_shape((13, h, w, 1), &u16s).unwrap())
                        .unwrap();
                let merged = solve_stored(&stored, &lights, None, &opts).unwrap();
                let rows = solve_stored(&stored, &lights, Some(all.view()), &opts).unwrap();
                let store = crate::photometric::stack::Store::U16(u16s.clone());
                let owned = solve_stack(
                    &Stack::new((13, h, w, 1), store).unwrap(),
                    &lights,
                    None,
                    &opts,
                )
                .unwrap();
                assert_eq!(bits(&merged), bits(&owned), "{at}, 16-bit stack");
                assert_eq!(bits(&merged), bits(&rows), "{at}, 16-bit");
            }
        }
    }

    #[test]
    fn intensities_divide_the_images() {
        let lights = lights5();
        let normals = [[0.2, -0.1, 1.0]];
        let mut images = render_pixels(&normals, 0.5, &lights);
        let e = [1.0, 2.0, 0.5, 3.0, 1.5];
        for k in 0..5 {
            images[[k, 0, 0, 0]] *= e[k] as f32;
        }
        let rows: Vec<Vec<f64>> = e.iter().map(|&v| vec![v]).collect();
        let lights = lights.with_intensities(&rows).unwrap();
        // Low-rank works on the whole stack (a convex relaxation, not exact
        // on three pixels): tests/robust.rs checks it on real-sized scenes.
        for method in Method::ALL.into_iter().filter(|&m| m != Method::LowRank) {
            let opts = SolveOptions {
                method,
                ..Default::default()
            };
            let out = solve(images.view(), &lights, None, &opts).unwrap();
            assert!((out.albedo[[0, 0, 0]] - 0.5).abs() < 1e-5, "{method}");
        }
    }

    #[test]
    fn mask_and_shape_errors() {
        let lights = lights5();
        let images = Array4::<f32>::ones((5, 2, 3, 1));
        let bad = Array2::from_elem((3, 2), true);
        let e = solve(
            images.view(),
            &lights,
            Some(bad.view()),
            &SolveOptions::default(),
        )
        .unwrap_err();
        assert!(e.to_string().starts_with("mask:"), "{e}");
        let images4 = Array4::<f32>::ones((4, 2, 3, 1));
        let e = solve(images4.view(), &lights, None, &SolveOptions::default()).unwrap_err();
        assert!(
            e.to_string().contains("5 images") || e.to_string().contains("4 images"),
            "{e}"
        );
        let empty = Array4::<f32>::ones((5, 0, 3, 1));
        assert!(solve(empty.view(), &lights, None, &SolveOptions::default()).is_err());
        let two = Array4::<f32>::ones((5, 2, 3, 2));
        assert!(solve(two.view(), &lights, None, &SolveOptions::default()).is_err());
    }

    #[test]
    fn threshold_with_too_few_lights_is_unsolved() {
        let lights = lights5();
        let mut images = Array4::<f32>::zeros((5, 1, 1, 1));
        images[[0, 0, 0, 0]] = 0.5;
        images[[1, 0, 0, 0]] = 0.4;
        let opts = SolveOptions {
            method: Method::Threshold,
            ..Default::default()
        };
        let out = solve(images.view(), &lights, None, &opts).unwrap();
        assert_eq!(out.pixels_unsolved, 1);
        assert_eq!(out.lights_used[[0, 0]], 2);
    }

    #[test]
    fn per_channel_albedo_and_zero_channel() {
        let lights = lights5();
        let n = Vector3::new(0.1, 0.3, 1.0).normalize();
        let rho = [0.8f32, 0.0, 0.3];
        let images = Array4::from_shape_fn((5, 1, 1, 3), |(k, _, _, c)| {
            rho[c] * lights.direction(k).dot(&n) as f32
        });
        let opts = SolveOptions {
            colour: ColourMode::PerChannel,
            ..Default::default()
        };
        let out = solve(images.view(), &lights, None, &opts).unwrap();
        for c in 0..3 {
            assert!((out.albedo[[0, 0, c]] - rho[c]).abs() < 1e-5);
        }
        assert!((out.normals[[0, 0, 1]] as f64 - n[1]).abs() < 1e-5);
    }

    #[test]
    fn strided_input_equals_contiguous() {
        let lights = lights5();
        let normals: Vec<[f64; 3]> = (0..20)
            .map(|j| {
                [
                    (j as f64 * 0.37).sin() * 0.4,
                    (j as f64 * 0.71).cos() * 0.4,
                    1.0,
                ]
            })
            .collect();
        let images = render_pixels(&normals, 0.6, &lights);
        // Same data in a strided (non-standard) view: every other column of a wider array.
        let mut big = Array4::<f32>::zeros((5, 1, 40, 2));
        big.slice_mut(s![.., .., ..;2, 0..1]).assign(&images);
        let view = big.slice(s![.., .., ..;2, 0..1]);
        assert!(!view.is_standard_layout());
        let a = solve(images.view(), &lights, None, &SolveOptions::default()).unwrap();
        let b = solve(view, &lights, None, &SolveOptions::default()).unwrap();
        assert_eq!(a.normals, b.normals);
    }

    /// The plain reference: per pixel, build the weighted system with
    /// nalgebra's dynamic matrices and solve it by SVD.
    fn reference(
        images: &Array4<f32>,
        lights: &Lights,
        opts: &SolveOptions,
    ) -> Vec<Option<[f64; 3]>> {
        let (n, h, w, _) = images.dim();
        let mut out = Vec::new();
        for r in 0..h {
            for c in 0..w {
                let (mut rows, mut rhs) = (Vec::new(), Vec::new());
                for k in 0..n {
                    let i = images[[k, r, c, 0]] as f64;
                    let wgt = match opts.method {
                        Method::ShadowTrick => i,
                        Method::Threshold => {
                            if i > opts.shadow_threshold as f64
                                && opts.saturation.is_none_or(|s| i < s as f64)
                            {
                                1.0
                            } else {
                                0.0
                            }
                        }
                        _ => 1.0,
                    };
                    if wgt == 0.0 {
                        continue;
                    }
                    let d = lights.directions()[k];
                    rows.extend_from_slice(&[wgt * d[0], wgt * d[1], wgt * d[2]]);
                    rhs.push(wgt * i);
                }
                let m = rhs.len();
                if m < 3 {
                    out.push(None);
                    continue;
                }
                let a = nalgebra::DMatrix::from_row_slice(m, 3, &rows);
                let b = nalgebra::DVector::from_vec(rhs);
                let svd = a.svd(true, true);
                // Compare only well-conditioned pixels: the fast path accumulates in f32.
                let sv = &svd.singular_values;
                if sv.max() > 30.0 * sv.min() {
                    out.push(Some([f64::NAN; 3]));
                    continue;
                }
                let g = svd.solve(&b, 1e-12).ok();
                out.push(g.filter(|g| g.norm() > 1e-9).map(|g| [g[0], g[1], g[2]]));
            }
        }
        out
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        #[test]
        fn fast_path_agrees_with_the_reference(
            seed in 0u64..1_000_000,
            n in 3usize..12,
            method in 0usize..3,
        ) {
            let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let mut rnd = || {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((state >> 33) as f64) / (1u64 << 31) as f64
            };
            let dirs: Vec<[f64; 3]> = (0..n).map(|_| [rnd() - 0.5, rnd() - 0.5, 0.3 + rnd()]).collect();
            let Ok(lights) = Lights::new(&dirs) else { return Ok(()) };
            // Random positive and zero intensities: not necessarily Lambertian.
            let images = Array4::from_shape_fn((n, 2, 3, 1), |_| {
                let v = rnd();
                if v < 0.2 { 0.0 } else { v as f32 }
            });
            let opts = SolveOptions { method: Method::ALL[method], shadow_threshold: 0.1, saturation: Some(0.95), ..Default::default() };
            let fast = solve(images.view(), &lights, None, &opts).unwrap();
            let slow = reference(&images, &lights, &opts);
            for (j, want) in slow.iter().enumerate() {
                let (r, c) = (j / 3, j % 3);
                match want {
                    Some(g) if g[0].is_nan() => {}
                    Some(g) if fast.mask[[r, c]] => {
                        let rho = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
                        let scale = 1e-3 * (1.0 + rho);
                        proptest::prop_assert!((fast.albedo[[r, c, 0]] as f64 - rho).abs() < scale, "albedo {} vs {rho}", fast.albedo[[r, c, 0]]);
                        for a in 0..3 {
                            proptest::prop_assert!((fast.normals[[r, c, a]] as f64 * rho - g[a]).abs() < scale);
                        }
                    }
                    // The fast path may refuse an ill-conditioned pixel the SVD still solves.
                    Some(_) => {}
                    None => proptest::prop_assert!(!fast.mask[[r, c]]),
                }
            }
        }
    }
}
