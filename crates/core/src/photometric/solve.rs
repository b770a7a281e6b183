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
//!
//! The work is split into chunks of image rows processed in parallel with
//! rayon; each chunk gathers the pixels inside the mask of all `n` images into
//! a small structure-of-arrays buffer (reused per thread, no per-pixel
//! allocation) and streams over the lights once to accumulate the normal
//! equations, then once more for the residual.

use crate::error::{Error, Result};
use crate::photometric::lights::Lights;
use nalgebra::{Matrix3, Vector3};
use ndarray::{Array2, Array3, ArrayView2, ArrayView4, Axis};
use rayon::prelude::*;
use std::fmt;
use std::str::FromStr;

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
}

impl Method {
    /// Every method, for help texts and loops.
    pub const ALL: [Method; 3] = [Method::LeastSquares, Method::ShadowTrick, Method::Threshold];

    /// The canonical name (`least-squares`, `shadow-trick`, `threshold`).
    pub fn name(self) -> &'static str {
        match self {
            Method::LeastSquares => "least-squares",
            Method::ShadowTrick => "shadow-trick",
            Method::Threshold => "threshold",
        }
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Method {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().replace('_', "-").as_str() {
            "least-squares" | "ls" | "l2" => Ok(Method::LeastSquares),
            "shadow-trick" | "shadow" => Ok(Method::ShadowTrick),
            "threshold" => Ok(Method::Threshold),
            _ => Err(Error::parameter(
                "method",
                format!(
                    "unknown method {s:?}; expected one of least-squares, shadow-trick, threshold"
                ),
            )),
        }
    }
}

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

impl FromStr for ColourMode {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().replace('_', "-").as_str() {
            "grey" | "gray" => Ok(ColourMode::Grey),
            "per-channel" | "rgb" | "colour" | "color" => Ok(ColourMode::PerChannel),
            _ => Err(Error::parameter(
                "colour",
                format!("unknown colour mode {s:?}; expected grey or per-channel"),
            )),
        }
    }
}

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
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions {
            method: Method::LeastSquares,
            shadow_threshold: 0.0,
            saturation: Some(1.0),
            grey_weights: BT601,
            colour: ColourMode::Grey,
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
        Ok(())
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
pub(crate) fn check_inputs(
    images: &ArrayView4<'_, f32>,
    lights: &Lights,
    mask: Option<&ArrayView2<'_, bool>>,
) -> Result<(usize, usize, usize, usize)> {
    let (n, h, w, c) = images.dim();
    if n == 0 || h == 0 || w == 0 {
        return Err(Error::shape(
            "images",
            "a non-empty (n, h, w[, c]) stack",
            format!("{:?}", images.shape()),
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
    opts.check()?;
    let (_, h, w, c) = check_inputs(&images, lights, mask.as_ref())?;
    let albedo_channels = match opts.colour {
        ColourMode::Grey => 1,
        ColourMode::PerChannel => c,
    };
    let plan = Plan::new(lights, c, opts);

    let rows_per_chunk = (CHUNK_PIXELS / w).max(1);
    let mut normals = vec![f32::NAN; h * w * 3];
    let mut albedo = vec![f32::NAN; h * w * albedo_channels];
    let mut solved = vec![false; h * w];
    let mut used = vec![0u16; h * w];
    let mut residual = vec![f32::NAN; h * w];

    normals
        .par_chunks_mut(rows_per_chunk * w * 3)
        .zip(albedo.par_chunks_mut(rows_per_chunk * w * albedo_channels))
        .zip(solved.par_chunks_mut(rows_per_chunk * w))
        .zip(used.par_chunks_mut(rows_per_chunk * w))
        .zip(residual.par_chunks_mut(rows_per_chunk * w))
        .enumerate()
        .for_each_init(
            Scratch::default,
            |scratch, (chunk, ((((nrm, alb), ok), usd), res))| {
                let r0 = chunk * rows_per_chunk;
                let r1 = (r0 + rows_per_chunk).min(h);
                let out = ChunkOut {
                    normals: nrm,
                    albedo: alb,
                    solved: ok,
                    used: usd,
                    residual: res,
                };
                solve_chunk(&plan, &images, mask.as_ref(), r0, r1, w, scratch, out);
            },
        );

    let pixels_solved = solved.iter().filter(|&&s| s).count();
    let inside = match &mask {
        Some(m) => m.iter().filter(|&&v| v).count(),
        None => h * w,
    };
    let shape_err =
        |e: ndarray::ShapeError| Error::shape("output", "consistent sizes", e.to_string());
    Ok(NormalMap {
        normals: Array3::from_shape_vec((h, w, 3), normals).map_err(shape_err)?,
        albedo: Array3::from_shape_vec((h, w, albedo_channels), albedo).map_err(shape_err)?,
        mask: Array2::from_shape_vec((h, w), solved).map_err(shape_err)?,
        lights_used: Array2::from_shape_vec((h, w), used).map_err(shape_err)?,
        residual: Array2::from_shape_vec((h, w), residual).map_err(shape_err)?,
        pixels_solved,
        pixels_unsolved: inside - pixels_solved,
    })
}

/// Everything about the lights and options the kernels need, precomputed.
struct Plan {
    method: Method,
    channels: usize,
    per_channel: bool,
    /// Light directions as f32.
    v: Vec<[f32; 3]>,
    /// Outer products `v vᵀ` (xx, xy, xz, yy, yz, zz) per light.
    vv: Vec<[f32; 6]>,
    /// `(vx, vy, vz, 1)` as f64 for the least-squares kernel.
    coef64: Vec<[f64; 4]>,
    /// `1 / e_kc`, per light and channel (1 where no intensities are given).
    inv: Vec<[f32; 3]>,
    /// `1 / Σ_c w_c e_kc / Σ_c w_c` for grey input.
    inv_grey: Vec<f32>,
    /// Grey weights.
    weights: [f32; 3],
    shadow: f32,
    saturation: f32,
    /// `(VᵀV)⁻¹` for least squares.
    gram_inv: Matrix3<f64>,
}

impl Plan {
    fn new(lights: &Lights, channels: usize, opts: &SolveOptions) -> Self {
        let n = lights.len();
        let v: Vec<[f32; 3]> = lights
            .directions()
            .iter()
            .map(|d| [d[0] as f32, d[1] as f32, d[2] as f32])
            .collect();
        let vv = v
            .iter()
            .map(|&[x, y, z]| [x * x, x * y, x * z, y * y, y * z, z * z])
            .collect();
        let coef64 = lights
            .directions()
            .iter()
            .map(|d| [d[0], d[1], d[2], 1.0])
            .collect();
        let ones = vec![[1.0f64; 3]; n];
        let e = lights.intensities().unwrap_or(&ones);
        let weights = opts.grey_weights;
        let inv = e
            .iter()
            .map(|e| {
                [
                    (1.0 / e[0]) as f32,
                    (1.0 / e[1]) as f32,
                    (1.0 / e[2]) as f32,
                ]
            })
            .collect();
        let wsum: f64 = weights.iter().map(|&w| w as f64).sum();
        let inv_grey = e
            .iter()
            .map(|e| {
                let g: f64 = (0..3).map(|c| weights[c] as f64 * e[c]).sum::<f64>() / wsum;
                (1.0 / g) as f32
            })
            .collect();
        let gram = crate::photometric::lights::gram(lights.directions(), None);
        // Lights are validated to rank 3, so the inverse exists.
        let gram_inv = gram.try_inverse().unwrap_or_else(Matrix3::zeros);
        Plan {
            method: opts.method,
            channels,
            per_channel: opts.colour == ColourMode::PerChannel && channels == 3,
            v,
            vv,
            coef64,
            inv,
            inv_grey,
            weights,
            shadow: opts.shadow_threshold,
            saturation: opts.saturation.unwrap_or(f32::INFINITY),
            gram_inv,
        }
    }

    fn n(&self) -> usize {
        self.v.len()
    }
}

/// Pixels per register block: the gathered intensities are stored
/// `[block][light][lane]`, so every kernel reads them sequentially and keeps
/// a block's accumulators in registers.
const LANES: usize = 8;

/// The column of a padding lane.
const PADDING: usize = usize::MAX;

/// Index of pixel `j`, light `k` in the blocked layout of `n` lights.
#[inline(always)]
fn at(n: usize, k: usize, j: usize) -> usize {
    (j / LANES) * n * LANES + k * LANES + j % LANES
}

/// Per-thread buffers, sized for one chunk, reused across chunks.
#[derive(Default)]
struct Scratch {
    /// Active pixel positions of the chunk: (row offset, column).
    pixels: Vec<(usize, usize)>,
    /// Runs of active pixels on one image row: (absolute row, first j, end j, whole row).
    spans: Vec<(usize, usize, usize, bool)>,
    /// Grey intensities after the light-intensity division, blocked layout.
    grey: Vec<f32>,
    /// 0/1 weights for `threshold`, blocked layout.
    flags: Vec<f32>,
    /// Per-channel intensities for the per-channel albedo: three blocked buffers.
    chan: Vec<f32>,
    /// f32 accumulators `[q][j]`: a00 a01 a02 a11 a12 a22 b0 b1 b2 count.
    acc: Vec<f32>,
    /// Least-squares accumulators in f64 `[q][j]`: b0 b1 b2 Σi².
    acc64: Vec<f64>,
    gx: Vec<f32>,
    gy: Vec<f32>,
    gz: Vec<f32>,
    count: Vec<f32>,
    ok: Vec<bool>,
    sq: Vec<f32>,
}

/// Resizes without caring about old contents (every slot is rewritten).
fn fit<T: Clone + Default>(v: &mut Vec<T>, len: usize) {
    if v.len() != len {
        v.resize(len, T::default());
    }
}

struct ChunkOut<'a> {
    normals: &'a mut [f32],
    albedo: &'a mut [f32],
    solved: &'a mut [bool],
    used: &'a mut [u16],
    residual: &'a mut [f32],
}

#[allow(clippy::too_many_arguments)]
fn solve_chunk(
    plan: &Plan,
    images: &ArrayView4<'_, f32>,
    mask: Option<&ArrayView2<'_, bool>>,
    r0: usize,
    r1: usize,
    w: usize,
    s: &mut Scratch,
    out: ChunkOut<'_>,
) {
    s.pixels.clear();
    s.spans.clear();
    for r in r0..r1 {
        // Every row starts a new block; the padding lanes carry no pixel.
        let j0 = s.pixels.len();
        match mask {
            None => s.pixels.extend((0..w).map(|col| (r - r0, col))),
            Some(mk) => s
                .pixels
                .extend((0..w).filter(|&col| mk[[r, col]]).map(|col| (r - r0, col))),
        }
        let j1 = s.pixels.len();
        if j1 > j0 {
            s.spans.push((r, j0, j1, j1 - j0 == w));
            s.pixels.resize(j1.div_ceil(LANES) * LANES, (0, PADDING));
        }
    }
    let m = s.pixels.len();
    if m == 0 {
        return;
    }
    let mp = m;
    gather(plan, images, s, mp);
    if plan.method == Method::LeastSquares {
        least_squares(plan, s, mp);
    } else {
        accumulate(plan, s, mp);
        solve_pixels(plan, s, mp);
        residuals(plan, s, mp);
    }
    let per_channel = plan.per_channel;
    if per_channel {
        per_channel_albedo(plan, s, mp);
    }
    let ca = if per_channel { 3 } else { 1 };
    for j in 0..m {
        let (dr, col) = s.pixels[j];
        if col == PADDING {
            continue;
        }
        let p = dr * w + col;
        out.used[p] = s.count[j].min(u16::MAX as f32) as u16;
        if !s.ok[j] {
            continue;
        }
        let (x, y, z) = (s.gx[j], s.gy[j], s.gz[j]);
        let rho = (x * x + y * y + z * z).sqrt();
        out.normals[p * 3] = x / rho;
        out.normals[p * 3 + 1] = y / rho;
        out.normals[p * 3 + 2] = z / rho;
        out.solved[p] = true;
        out.residual[p] = s.sq[j];
        if per_channel {
            out.albedo[p * ca..p * ca + ca].copy_from_slice(&s.acc[j * 3..j * 3 + 3]);
        } else {
            out.albedo[p] = rho;
        }
    }
}

/// Writes `value(t)` for pixels `j0 + t`, `t < len`, of light `k` into a
/// blocked buffer; `j0` starts a block and the lanes past `len` get 0.
#[inline(always)]
fn scatter(
    buf: &mut [f32],
    n: usize,
    k: usize,
    j0: usize,
    len: usize,
    value: impl Fn(usize) -> f32,
) {
    for bi in 0..len.div_ceil(LANES) {
        let base = (j0 / LANES + bi) * n * LANES + k * LANES;
        let Some(dst) = buf.get_mut(base..base + LANES) else {
            continue;
        };
        let t0 = bi * LANES;
        if t0 + LANES <= len {
            for (q, d) in dst.iter_mut().enumerate() {
                *d = value(t0 + q);
            }
        } else {
            for (q, d) in dst.iter_mut().enumerate() {
                *d = if t0 + q < len { value(t0 + q) } else { 0.0 };
            }
        }
    }
}

/// [`scatter`] of `src[t] * scale`: the contiguous grey fast path.
#[multiversion::multiversion(targets = "simd")]
fn scatter_scaled(buf: &mut [f32], n: usize, k: usize, j0: usize, src: &[f32], scale: f32) {
    let stride = n * LANES;
    let start = (j0 / LANES) * stride + k * LANES;
    let mut blocks = src.chunks_exact(LANES);
    for (bi, x) in blocks.by_ref().enumerate() {
        let base = start + bi * stride;
        if let Some(dst) = buf.get_mut(base..base + LANES) {
            for (d, &v) in dst.iter_mut().zip(x) {
                *d = v * scale;
            }
        }
    }
    let tail = blocks.remainder();
    if !tail.is_empty() {
        let base = start + (src.len() / LANES) * stride;
        if let Some(dst) = buf.get_mut(base..base + LANES) {
            dst.fill(0.0);
            for (d, &v) in dst.iter_mut().zip(tail) {
                *d = v * scale;
            }
        }
    }
}

/// [`scatter`] of the 0/1 threshold flags of contiguous grey values.
#[multiversion::multiversion(targets = "simd")]
fn scatter_flags(
    buf: &mut [f32],
    n: usize,
    k: usize,
    j0: usize,
    src: &[f32],
    shadow: f32,
    saturation: f32,
) {
    let stride = n * LANES;
    let start = (j0 / LANES) * stride + k * LANES;
    for (bi, x) in src.chunks(LANES).enumerate() {
        let base = start + bi * stride;
        if let Some(dst) = buf.get_mut(base..base + LANES) {
            if x.len() < LANES {
                dst.fill(0.0);
            }
            for (d, &v) in dst.iter_mut().zip(x) {
                *d = if v > shadow && v < saturation {
                    1.0
                } else {
                    0.0
                };
            }
        }
    }
}

/// Copies the chunk's active pixels of every image into the blocked buffers.
fn gather(plan: &Plan, images: &ArrayView4<'_, f32>, s: &mut Scratch, mp: usize) {
    let n = plan.n();
    let c = plan.channels;
    let thresholds = plan.method == Method::Threshold;
    fit(&mut s.grey, n * mp);
    if thresholds {
        fit(&mut s.flags, n * mp);
    }
    if plan.per_channel {
        fit(&mut s.chan, 3 * n * mp);
    }
    let mut bufs = Bufs {
        grey: &mut s.grey,
        flags: &mut s.flags,
        chan: &mut s.chan,
        mp,
    };
    for k in 0..n {
        let img = images.index_axis(Axis(0), k);
        for &(r, j0, j1, full) in &s.spans {
            let row = img.index_axis(Axis(0), r);
            let cols = &s.pixels[j0..j1];
            match (row.as_slice(), full) {
                (Some(sl), true) if c == 1 => {
                    scatter_scaled(bufs.grey, n, k, j0, sl, plan.inv_grey[k]);
                    if thresholds {
                        scatter_flags(bufs.flags, n, k, j0, sl, plan.shadow, plan.saturation);
                    }
                }
                (Some(sl), true) => {
                    fill_span(plan, &mut bufs, k, j0, j1 - j0, |t, ch| sl[t * c + ch])
                }
                (Some(sl), false) => fill_span(plan, &mut bufs, k, j0, j1 - j0, |t, ch| {
                    sl[cols[t].1 * c + ch]
                }),
                (None, _) => fill_span(plan, &mut bufs, k, j0, j1 - j0, |t, ch| {
                    row[[cols[t].1, ch]]
                }),
            }
        }
    }
}

/// The gather's destination buffers.
struct Bufs<'a> {
    grey: &'a mut [f32],
    flags: &'a mut [f32],
    chan: &'a mut [f32],
    mp: usize,
}

/// Fills one span of light `k` from `get(t, channel)`.
#[inline(always)]
fn fill_span(
    plan: &Plan,
    b: &mut Bufs<'_>,
    k: usize,
    j0: usize,
    len: usize,
    get: impl Fn(usize, usize) -> f32,
) {
    let n = plan.n();
    let inv = plan.inv[k];
    let wt = plan.weights;
    if plan.channels == 1 {
        let ig = plan.inv_grey[k];
        scatter(b.grey, n, k, j0, len, |t| get(t, 0) * ig);
    } else {
        let (x, y, z) = (wt[0] * inv[0], wt[1] * inv[1], wt[2] * inv[2]);
        scatter(b.grey, n, k, j0, len, |t| {
            x * get(t, 0) + y * get(t, 1) + z * get(t, 2)
        });
    }
    if plan.method == Method::Threshold {
        let (shadow, sat) = (plan.shadow, plan.saturation);
        let keep = |grey: f32, max: f32| if grey > shadow && max < sat { 1.0 } else { 0.0 };
        if plan.channels == 1 {
            scatter(b.flags, n, k, j0, len, |t| {
                let v = get(t, 0);
                keep(v, v)
            });
        } else {
            scatter(b.flags, n, k, j0, len, |t| {
                let (r, g, bl) = (get(t, 0), get(t, 1), get(t, 2));
                keep(wt[0] * r + wt[1] * g + wt[2] * bl, r.max(g).max(bl))
            });
        }
    }
    if plan.per_channel {
        let mp = b.mp;
        for ch in 0..3 {
            let buf = &mut b.chan[ch * n * mp..(ch + 1) * n * mp];
            scatter(buf, n, k, j0, len, |t| get(t, ch) * inv[ch]);
        }
    }
}

const ZERO: [f32; LANES] = [0.0; LANES];

/// Lanes `at..at + LANES` of a buffer as an array (zeros past the end, which
/// the callers never reach).
#[inline(always)]
fn lanes(x: &[f32], at: usize) -> &[f32; LANES] {
    x.get(at..at + LANES)
        .and_then(|s| s.try_into().ok())
        .unwrap_or(&ZERO)
}

/// Least squares in one pass: `b = Vᵀ i` and `Σ i²` accumulated in f64, so
/// the residual `Σ i² - gᵀ b` (exact for the least-squares `g`) keeps its
/// precision.
fn least_squares(plan: &Plan, s: &mut Scratch, mp: usize) {
    let n = plan.n();
    fit(&mut s.acc64, 4 * mp);
    least_squares_kernel(&s.grey, &plan.coef64, mp, &mut s.acc64);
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
fn least_squares_kernel(grey: &[f32], coef: &[[f64; 4]], mp: usize, acc: &mut [f64]) {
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
fn accumulate(plan: &Plan, s: &mut Scratch, mp: usize) {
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
fn accumulate_weighted<const FLAGS: bool>(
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
fn accumulate_shadow(v: &[[f32; 3]], vv: &[[f32; 6]], grey: &[f32], mp: usize, acc: &mut [f32]) {
    accumulate_weighted::<false>(v, vv, grey, &[], mp, acc);
}

#[multiversion::multiversion(targets = "simd")]
fn accumulate_flags(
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
fn solve_pixels(_plan: &Plan, s: &mut Scratch, mp: usize) {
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
fn residuals(plan: &Plan, s: &mut Scratch, mp: usize) {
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

type G<'a> = (&'a [f32], &'a [f32], &'a [f32]);

/// `sq[j] = Σ_k u (v_k · g_j - i_kj)²` with `u` = 1 where `i > 0` or, with
/// `FLAGS`, the 0/1 flags.
#[inline(always)]
fn add_residual<const FLAGS: bool>(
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
fn residual_lit<'a>(v: &[[f32; 3]], grey: &[f32], g: G<'a>, sq: &mut [f32]) {
    add_residual::<false>(v, grey, &[], g, sq);
}

#[multiversion::multiversion(targets = "simd")]
fn residual_flags<'a>(v: &[[f32; 3]], grey: &[f32], flags: &[f32], g: G<'a>, sq: &mut [f32]) {
    add_residual::<true>(v, grey, flags, g, sq);
}

/// Per-channel albedo given the solved normals (see [`ColourMode::PerChannel`]):
/// `ρ_c = Σ w s_k i_ck / Σ w s_k²`, into `s.acc[j * 3 + c]`.
fn per_channel_albedo(plan: &Plan, s: &mut Scratch, mp: usize) {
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
            let wgt = match plan.method {
                Method::LeastSquares => 1.0,
                Method::ShadowTrick => {
                    if s.grey[idx] > 0.0 {
                        1.0
                    } else {
                        0.0
                    }
                }
                Method::Threshold => s.flags[idx],
            };
            if wgt == 0.0 {
                continue;
            }
            let [vx, vy, vz] = plan.v[k];
            let sh = vx * nrm[0] + vy * nrm[1] + vz * nrm[2];
            den += sh * sh;
            for (ch, nu) in num.iter_mut().enumerate() {
                *nu += sh * s.chan[ch * n * mp + idx];
            }
        }
        for ch in 0..3 {
            out[j * 3 + ch] = if den > 0.0 { num[ch] / den } else { f32::NAN };
        }
    }
    fit(&mut s.acc, 3 * mp);
    s.acc[..3 * mp].copy_from_slice(&out);
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array4, s};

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
        for method in Method::ALL {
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
        for method in Method::ALL {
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
                        Method::LeastSquares => 1.0,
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
