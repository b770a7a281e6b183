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
pub const BT601: [f32; 3] = [0.299, 0.587, 0.114];

/// A 3x3 system is treated as singular when `det(A) <= SINGULAR * (tr(A)/3)³`,
/// i.e. when its eigenvalues are very unequal (condition number beyond ~1e6)
/// or fewer than three independent lights remain.
pub const SINGULAR: f64 = 1e-6;

/// Pixels per chunk of work (about 1,000 pixels x n lights of f32 stay in L2).
const CHUNK_PIXELS: usize = 1024;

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
                format!("unknown method {s:?}; expected one of least-squares, shadow-trick, threshold"),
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
    if let Some(m) = mask
        && m.dim() != (h, w)
    {
        return Err(Error::shape(
            "mask",
            format!("the images' size ({h}, {w})"),
            format!("{:?}", m.shape()),
        ));
    }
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
    let (n, h, w, c) = check_inputs(&images, lights, mask.as_ref())?;
    if let Some(s) = opts.saturation
        && s.is_nan()
    {
        return Err(Error::parameter("saturation", "is NaN"));
    }
    if !opts.shadow_threshold.is_finite() {
        return Err(Error::parameter(
            "shadow_threshold",
            format!("{} is not finite", opts.shadow_threshold),
        ));
    }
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
            || Scratch::new(n, rows_per_chunk * w, albedo_channels),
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
    let shape_err = |e: ndarray::ShapeError| Error::shape("output", "consistent sizes", e.to_string());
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
    /// `1 / e_kc`, per light and channel (1 where no intensities are given).
    inv: Vec<[f32; 3]>,
    /// `1 / Σ_c w_c e_kc` for grey input.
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
        let ones = vec![[1.0f64; 3]; n];
        let e = lights.intensities().unwrap_or(&ones);
        let weights = opts.grey_weights;
        let inv = e
            .iter()
            .map(|e| [(1.0 / e[0]) as f32, (1.0 / e[1]) as f32, (1.0 / e[2]) as f32])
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
            per_channel: opts.colour == ColourMode::PerChannel,
            v,
            vv,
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

    fn needs_weights(&self) -> bool {
        self.method == Method::Threshold
    }
}

/// Per-thread buffers, sized for one chunk, reused across chunks.
struct Scratch {
    /// Active pixel positions of the chunk: (row offset, column).
    pixels: Vec<(usize, usize)>,
    /// Grey intensities after the light-intensity division, `[k * m + j]`.
    grey: Vec<f32>,
    /// 0/1 weights for `threshold`, `[k * m + j]`.
    flags: Vec<f32>,
    /// Per-channel intensities for the per-channel albedo, `[(c * n + k) * m + j]`.
    chan: Vec<f32>,
    /// Normal-equation accumulators: a00 a01 a02 a11 a12 a22 b0 b1 b2, `[q * m + j]`.
    acc: Vec<f32>,
    count: Vec<u16>,
    g: Vec<[f32; 3]>,
    ok: Vec<bool>,
    sq: Vec<f32>,
}

impl Scratch {
    fn new(n: usize, m: usize, albedo_channels: usize) -> Self {
        Scratch {
            pixels: Vec::with_capacity(m),
            grey: Vec::with_capacity(n * m),
            flags: Vec::new(),
            chan: Vec::with_capacity(if albedo_channels > 1 { 3 * n * m } else { 0 }),
            acc: Vec::with_capacity(9 * m),
            count: Vec::with_capacity(m),
            g: Vec::with_capacity(m),
            ok: Vec::with_capacity(m),
            sq: Vec::with_capacity(m),
        }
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
    for r in r0..r1 {
        for col in 0..w {
            if mask.is_none_or(|m| m[[r, col]]) {
                s.pixels.push((r - r0, col));
            }
        }
    }
    let m = s.pixels.len();
    if m == 0 {
        return;
    }
    gather(plan, images, r0, s);
    accumulate(plan, s, m);
    solve_pixels(plan, s, m);
    residuals(plan, s, m);

    let ca = if plan.per_channel { plan.channels } else { 1 };
    for j in 0..m {
        let (dr, col) = s.pixels[j];
        let p = dr * w + col;
        out.used[p] = s.count[j];
        if !s.ok[j] {
            continue;
        }
        let g = s.g[j];
        let rho = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
        out.normals[p * 3] = g[0] / rho;
        out.normals[p * 3 + 1] = g[1] / rho;
        out.normals[p * 3 + 2] = g[2] / rho;
        out.solved[p] = true;
        out.residual[p] = s.sq[j];
        if ca == 1 {
            out.albedo[p] = rho;
        }
    }
    if ca > 1 {
        per_channel_albedo(plan, s, m, w, out.albedo);
    }
}

/// Copies the chunk's active pixels of every image into the SoA buffers.
fn gather(plan: &Plan, images: &ArrayView4<'_, f32>, r0: usize, s: &mut Scratch) {
    let n = plan.n();
    let m = s.pixels.len();
    let c = plan.channels;
    s.grey.clear();
    s.grey.resize(n * m, 0.0);
    let thresholds = plan.needs_weights();
    if thresholds {
        s.flags.clear();
        s.flags.resize(n * m, 0.0);
    }
    let keep_channels = plan.per_channel && c == 3;
    if keep_channels {
        s.chan.clear();
        s.chan.resize(3 * n * m, 0.0);
    }
    let wt = plan.weights;
    for k in 0..n {
        let img = images.index_axis(Axis(0), k);
        let grey = &mut s.grey[k * m..(k + 1) * m];
        let inv = plan.inv[k];
        let inv_grey = plan.inv_grey[k];
        let mut row_idx = usize::MAX;
        let mut row = img.index_axis(Axis(0), r0);
        for (j, &(dr, col)) in s.pixels.iter().enumerate() {
            if dr != row_idx {
                row_idx = dr;
                row = img.index_axis(Axis(0), r0 + dr);
            }
            let (value, raw_grey, raw_max) = if c == 1 {
                let v = row[[col, 0]];
                (v * inv_grey, v, v)
            } else {
                let (r, g, b) = (row[[col, 0]], row[[col, 1]], row[[col, 2]]);
                if keep_channels {
                    s.chan[k * m + j] = r * inv[0];
                    s.chan[(n + k) * m + j] = g * inv[1];
                    s.chan[(2 * n + k) * m + j] = b * inv[2];
                }
                (
                    wt[0] * r * inv[0] + wt[1] * g * inv[1] + wt[2] * b * inv[2],
                    wt[0] * r + wt[1] * g + wt[2] * b,
                    r.max(g).max(b),
                )
            };
            grey[j] = value;
            if thresholds {
                let keep = raw_grey > plan.shadow && raw_max < plan.saturation;
                s.flags[k * m + j] = if keep { 1.0 } else { 0.0 };
            }
        }
    }
}

/// Streams over the lights once, accumulating `Σ w v vᵀ` and `Σ w i v`.
fn accumulate(plan: &Plan, s: &mut Scratch, m: usize) {
    let n = plan.n();
    s.acc.clear();
    s.acc.resize(9 * m, 0.0);
    s.count.clear();
    s.count.resize(m, 0);
    let (a, b) = s.acc.split_at_mut(6 * m);
    let (a00, rest) = a.split_at_mut(m);
    let (a01, rest) = rest.split_at_mut(m);
    let (a02, rest) = rest.split_at_mut(m);
    let (a11, rest) = rest.split_at_mut(m);
    let (a12, a22) = rest.split_at_mut(m);
    let (b0, rest) = b.split_at_mut(m);
    let (b1, b2) = rest.split_at_mut(m);
    match plan.method {
        Method::LeastSquares => {
            for k in 0..n {
                let [vx, vy, vz] = plan.v[k];
                let i = &s.grey[k * m..(k + 1) * m];
                for j in 0..m {
                    b0[j] += vx * i[j];
                    b1[j] += vy * i[j];
                    b2[j] += vz * i[j];
                }
            }
            s.count.fill(n.min(u16::MAX as usize) as u16);
        }
        Method::ShadowTrick | Method::Threshold => {
            let shadow = plan.method == Method::ShadowTrick;
            for k in 0..n {
                let [vx, vy, vz] = plan.v[k];
                let [xx, xy, xz, yy, yz, zz] = plan.vv[k];
                let i = &s.grey[k * m..(k + 1) * m];
                let f = if shadow { i } else { &s.flags[k * m..(k + 1) * m] };
                for j in 0..m {
                    let wgt = if shadow { i[j] * i[j] } else { f[j] };
                    a00[j] += wgt * xx;
                    a01[j] += wgt * xy;
                    a02[j] += wgt * xz;
                    a11[j] += wgt * yy;
                    a12[j] += wgt * yz;
                    a22[j] += wgt * zz;
                    let wi = wgt * i[j];
                    b0[j] += wi * vx;
                    b1[j] += wi * vy;
                    b2[j] += wi * vz;
                    s.count[j] += u16::from(wgt > 0.0);
                }
            }
        }
    }
}

/// Turns the accumulated normal equations into `g` per pixel.
fn solve_pixels(plan: &Plan, s: &mut Scratch, m: usize) {
    s.g.clear();
    s.ok.clear();
    let acc = &s.acc;
    for j in 0..m {
        let b = Vector3::new(
            acc[6 * m + j] as f64,
            acc[7 * m + j] as f64,
            acc[8 * m + j] as f64,
        );
        let g = match plan.method {
            Method::LeastSquares => Some(plan.gram_inv * b),
            _ => {
                let q = |i: usize| acc[i * m + j] as f64;
                let a = Matrix3::new(q(0), q(1), q(2), q(1), q(3), q(4), q(2), q(4), q(5));
                solve_sym3(&a, &b)
            }
        };
        let g = g.filter(|g| {
            let r = g.norm();
            r.is_finite() && r > 0.0
        });
        match g {
            Some(g) => {
                s.g.push([g[0] as f32, g[1] as f32, g[2] as f32]);
                s.ok.push(true);
            }
            None => {
                s.g.push([f32::NAN; 3]);
                s.ok.push(false);
            }
        }
    }
}

/// Solves a symmetric positive-definite 3x3 system, or `None` if it is
/// (numerically) singular.
pub(crate) fn solve_sym3(a: &Matrix3<f64>, b: &Vector3<f64>) -> Option<Vector3<f64>> {
    let tr = a.trace() / 3.0;
    let det = a.determinant();
    if !(tr > 0.0 && det > SINGULAR * tr * tr * tr) {
        return None;
    }
    a.cholesky().map(|c| c.solve(b))
}

/// RMS residual over the observations used, into `s.sq`.
fn residuals(plan: &Plan, s: &mut Scratch, m: usize) {
    let n = plan.n();
    s.sq.clear();
    s.sq.resize(m, 0.0);
    for k in 0..n {
        let [vx, vy, vz] = plan.v[k];
        let i = &s.grey[k * m..(k + 1) * m];
        match plan.method {
            Method::LeastSquares => {
                for j in 0..m {
                    let g = s.g[j];
                    let r = vx * g[0] + vy * g[1] + vz * g[2] - i[j];
                    s.sq[j] += r * r;
                }
            }
            Method::ShadowTrick => {
                for j in 0..m {
                    let g = s.g[j];
                    let r = vx * g[0] + vy * g[1] + vz * g[2] - i[j];
                    s.sq[j] += if i[j] > 0.0 { r * r } else { 0.0 };
                }
            }
            Method::Threshold => {
                let f = &s.flags[k * m..(k + 1) * m];
                for j in 0..m {
                    let g = s.g[j];
                    let r = vx * g[0] + vy * g[1] + vz * g[2] - i[j];
                    s.sq[j] += f[j] * r * r;
                }
            }
        }
    }
    for j in 0..m {
        s.sq[j] = (s.sq[j] / f32::from(s.count[j].max(1))).sqrt();
    }
}

/// Per-channel albedo given the solved normals (see [`ColourMode::PerChannel`]).
fn per_channel_albedo(plan: &Plan, s: &mut Scratch, m: usize, w: usize, albedo: &mut [f32]) {
    let n = plan.n();
    let c = plan.channels;
    for j in 0..m {
        if !s.ok[j] {
            continue;
        }
        let g = s.g[j];
        let rho = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
        let nrm = [g[0] / rho, g[1] / rho, g[2] / rho];
        let mut num = [0.0f32; 3];
        let mut den = 0.0f32;
        for k in 0..n {
            let wgt = match plan.method {
                Method::LeastSquares => 1.0,
                Method::ShadowTrick => {
                    if s.grey[k * m + j] > 0.0 {
                        1.0
                    } else {
                        0.0
                    }
                }
                Method::Threshold => s.flags[k * m + j],
            };
            if wgt == 0.0 {
                continue;
            }
            let [vx, vy, vz] = plan.v[k];
            let sh = vx * nrm[0] + vy * nrm[1] + vz * nrm[2];
            den += sh * sh;
            for (ch, nu) in num.iter_mut().enumerate().take(c) {
                let i = if c == 3 {
                    s.chan[(ch * n + k) * m + j]
                } else {
                    s.grey[k * m + j]
                };
                *nu += sh * i;
            }
        }
        let (dr, col) = s.pixels[j];
        let p = dr * w + col;
        for ch in 0..c {
            albedo[p * c + ch] = if den > 0.0 { num[ch] / den } else { f32::NAN };
        }
    }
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
                    assert!((out.normals[[0, j, a]] as f64 - t[a]).abs() < 1e-5, "{method}");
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
        let e = solve(images.view(), &lights, Some(bad.view()), &SolveOptions::default()).unwrap_err();
        assert!(e.to_string().starts_with("mask:"), "{e}");
        let images4 = Array4::<f32>::ones((4, 2, 3, 1));
        let e = solve(images4.view(), &lights, None, &SolveOptions::default()).unwrap_err();
        assert!(e.to_string().contains("5 images") || e.to_string().contains("4 images"), "{e}");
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
            .map(|j| [(j as f64 * 0.37).sin() * 0.4, (j as f64 * 0.71).cos() * 0.4, 1.0])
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

}
