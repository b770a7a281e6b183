//! The plan of a solve (lights and options precomputed) and the chunk
//! pipeline: gather the masked pixels of a chunk of rows into a blocked
//! buffer, run the method's kernels, scatter the results.

use super::kernels::*;
use super::*;
use std::array::from_fn;

/// Everything about the lights and options the kernels need, precomputed.
pub(super) struct Plan {
    pub(super) method: Method,
    pub(super) channels: usize,
    pub(super) per_channel: bool,
    /// Light directions as f32.
    pub(super) v: Vec<[f32; 3]>,
    /// Outer products `v vᵀ` (xx, xy, xz, yy, yz, zz) per light.
    pub(super) vv: Vec<[f32; 6]>,
    /// `v` widened to f64 (the robust methods' f64 sums).
    pub(super) v_wide: Vec<[f64; 3]>,
    /// `vv` widened to f64 (likewise).
    pub(super) vv_wide: Vec<[f64; 6]>,
    /// `(vx, vy, vz, 1)` as f64 for the least-squares kernel.
    pub(super) coef64: Vec<[f64; 4]>,
    /// `1 / e_kc`, per light and channel (1 where no intensities are given).
    pub(super) inv: Vec<[f32; 3]>,
    /// `1 / Σ_c w_c e_kc / Σ_c w_c` for grey input.
    pub(super) inv_grey: Vec<f32>,
    /// Grey weights.
    pub(super) weights: [f32; 3],
    pub(super) shadow: f32,
    pub(super) saturation: f32,
    /// `(VᵀV)⁻¹` for least squares.
    pub(super) gram_inv: Matrix3<f64>,
    /// The grey clip level (infinite for none).
    pub(super) clip: f32,
    /// Parameters of the robust methods.
    pub(super) robust: super::Robust,
    /// Half vectors of the lights and the view `(0, 0, 1)`.
    pub(super) half: Vec<nalgebra::Vector3<f64>>,
    /// Light directions as f64 vectors.
    pub(super) l64: Vec<nalgebra::Vector3<f64>>,
    /// `lobes`' second pass: the first pass's normal map (`h x w x 3`, NaN
    /// where unsolved) and its width; each pixel then starts from its own
    /// and its four neighbours' normals.
    pub(super) prior: Option<(Vec<f32>, usize)>,
    /// `lobes`: the object's diffuse profile (from the previous pass's
    /// fits), in place of the cosine.
    pub(super) profile: Option<super::lobes::Profile>,
    /// `lobes`: whether this pass sums its fits for the next profile.
    pub(super) collect_profile: bool,
    /// The sums of this pass (every chunk adds its share).
    pub(super) profile_sums: std::sync::Mutex<super::lobes::ProfileSums>,
    /// The image row of the source's row 0 (a band of a larger image): the
    /// prior is indexed by image rows.
    pub(super) row0: usize,
}

impl Plan {
    pub(super) fn new(lights: &Lights, channels: usize, opts: &SolveOptions) -> Self {
        let n = lights.len();
        let v: Vec<[f32; 3]> = lights
            .directions()
            .iter()
            .map(|d| [d[0] as f32, d[1] as f32, d[2] as f32])
            .collect();
        let vv: Vec<[f32; 6]> = v
            .iter()
            .map(|&[x, y, z]| [x * x, x * y, x * z, y * y, y * z, z * z])
            .collect();
        let v_wide = v.iter().map(|d| d.map(f64::from)).collect();
        let vv_wide = vv.iter().map(|d| d.map(f64::from)).collect();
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
            v_wide,
            vv_wide,
            coef64,
            inv,
            inv_grey,
            weights,
            shadow: opts.shadow_threshold,
            saturation: opts.saturation.unwrap_or(f32::INFINITY),
            gram_inv,
            clip: opts.clip.unwrap_or(f32::INFINITY),
            robust: opts.robust,
            half: lights
                .directions()
                .iter()
                .map(|d| (nalgebra::Vector3::from(*d) + nalgebra::Vector3::z()).normalize())
                .collect(),
            l64: lights
                .directions()
                .iter()
                .map(|d| nalgebra::Vector3::from(*d))
                .collect(),
            prior: None,
            profile: None,
            collect_profile: false,
            profile_sums: Default::default(),
            row0: 0,
        }
    }

    pub(super) fn n(&self) -> usize {
        self.v.len()
    }
}

/// Pixels per register block: the gathered intensities are stored
/// `[block][light][lane]`, so every kernel reads them sequentially and keeps
/// a block's accumulators in registers.
pub(super) const LANES: usize = 8;

/// The column of a padding lane.
pub(super) const PADDING: usize = usize::MAX;

/// Index of pixel `j`, light `k` in the blocked layout of `n` lights.
#[inline(always)]
pub(super) fn at(n: usize, k: usize, j: usize) -> usize {
    (j / LANES) * n * LANES + k * LANES + j % LANES
}

/// Per-thread buffers, sized for one chunk, reused across chunks.
#[derive(Default)]
pub(super) struct Scratch {
    /// Active pixel positions of the chunk: (row offset, column). Empty
    /// for a span [`merge_rows`] made (its pixels are the output's, in order).
    pub(super) pixels: Vec<(usize, usize)>,
    /// The chunk's first row.
    pub(super) r0: usize,
    /// Runs of active pixels on one image row: (absolute row, first j, end j,
    /// whole row); or the one span of [`merge_rows`], `span_rows` whole rows
    /// from the row given.
    pub(super) spans: Vec<(usize, usize, usize, bool)>,
    /// Image rows per span of the grey least squares: 1, or the chunk's
    /// rows when [`merge_rows`] made them one span.
    pub(super) span_rows: usize,
    /// Grey intensities after the light-intensity division, blocked layout.
    pub(super) grey: Vec<f32>,
    /// 0/1 weights for `threshold`, blocked layout.
    pub(super) flags: Vec<f32>,
    /// Per-channel intensities for the per-channel albedo: three blocked buffers.
    pub(super) chan: Vec<f32>,
    /// f32 accumulators `[q][j]`: a00 a01 a02 a11 a12 a22 b0 b1 b2 count.
    pub(super) acc: Vec<f32>,
    /// Least-squares accumulators in f64 `[q][j]`: b0 b1 b2 Σi².
    pub(super) acc64: Vec<f64>,
    pub(super) gx: Vec<f32>,
    pub(super) gy: Vec<f32>,
    pub(super) gz: Vec<f32>,
    pub(super) count: Vec<f32>,
    pub(super) ok: Vec<bool>,
    pub(super) sq: Vec<f32>,
    /// Per-pixel scratch of the robust methods.
    pub(super) pixel: super::robust::Pixel,
}

thread_local! {
    /// Each thread's chunk buffers, kept between chunks and between calls:
    /// concurrent solves (Python threads, Dask's threaded scheduler) then
    /// neither allocate nor fault in fresh pages per chunk, which is where
    /// they used to contend (`mmap`/`munmap` serialise page faults).
    /// Boxed: thread-locals of a Python extension live in the static TLS
    /// block that glibc reserves for `dlopen`ed libraries (under 2 KB);
    /// the scratch itself (dozens of buffers) does not fit there ("cannot
    /// allocate memory in static TLS block" on import).
    static SCRATCH: std::cell::RefCell<Box<Scratch>> = std::cell::RefCell::new(Box::default());
}

/// Runs `f` with this thread's [`Scratch`] (a fresh one if it is in use:
/// never, unless a kernel itself waits on rayon work).
pub(super) fn with_scratch<R>(f: impl FnOnce(&mut Scratch) -> R) -> R {
    SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut s) => f(&mut s),
        Err(_) => f(&mut Scratch::default()),
    })
}

/// Resizes without caring about old contents (every slot is rewritten).
pub(super) fn fit<T: Clone + Default>(v: &mut Vec<T>, len: usize) {
    if v.len() != len {
        v.resize(len, T::default());
    }
}

pub(super) struct ChunkOut<'a> {
    pub(super) normals: &'a mut [f32],
    pub(super) albedo: &'a mut [f32],
    pub(super) solved: &'a mut [bool],
    pub(super) used: &'a mut [u16],
    pub(super) residual: &'a mut [f32],
}

#[allow(clippy::too_many_arguments)]
pub(super) fn solve_chunk<S: Source + ?Sized>(
    plan: &Plan,
    images: &S,
    mask: Option<&ArrayView2<'_, bool>>,
    r0: usize,
    r1: usize,
    w: usize,
    s: &mut Scratch,
    out: ChunkOut<'_>,
) {
    s.pixels.clear();
    s.spans.clear();
    s.span_rows = 1;
    s.r0 = r0;
    if plan.method == Method::LeastSquares
        && !plan.per_channel
        && plan.channels == 1
        && mask.is_none()
        && merge_rows(plan, images, r0, r1, w, s)
    {
        // Grey least squares of whole rows held contiguously: one span of
        // the chunk's pixels in output order (no pixel list).
        let mp = (r1 - r0) * w;
        least_squares_direct(plan, images, s, mp);
        least_squares_write(plan, s, mp, w, out);
        return;
    }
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
    if plan.method == Method::LeastSquares && !plan.per_channel {
        // Least squares with a grey albedo: the accumulators `[b | Σi²]`,
        // straight from the rows for a grey stack (no blocked copy: one pass
        // over the rows) or from the gathered grey of an RGB one; the
        // answers go from them straight to the outputs.
        if plan.channels == 1 {
            least_squares_direct(plan, images, s, mp);
        } else {
            gather(plan, images, s, mp);
            fit(&mut s.acc64, 4 * mp);
            least_squares_kernel(&s.grey, &plan.coef64, mp, &mut s.acc64);
        }
        least_squares_write(plan, s, mp, w, out);
        return;
    } else if plan.method == Method::LeastSquares {
        gather(plan, images, s, mp);
        least_squares(plan, s, mp);
    } else if plan.method.is_robust() {
        gather(plan, images, s, mp);
        super::robust::robust(plan, s, mp);
    } else {
        gather(plan, images, s, mp);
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

impl Plan {
    /// The grey observation of light `k` at pixel `(r, c)`, as the gather
    /// computes it (intensity division, clamp at 0, grey, clip).
    pub(super) fn grey_at<S: Source + ?Sized>(
        &self,
        images: &S,
        k: usize,
        r: usize,
        c: usize,
    ) -> f32 {
        if self.channels == 1 {
            return clamp_grey(images.value(k, r, c, 0) * self.inv_grey[k], self.clip);
        }
        let inv = self.inv[k];
        let wt = self.weights;
        let pos = |ch: usize| clamp_grey(images.value(k, r, c, ch) * inv[ch], f32::INFINITY);
        clamp_grey(wt[0] * pos(0) + wt[1] * pos(1) + wt[2] * pos(2), self.clip)
    }
}

/// Clamps a grey value into `[0, clip]`; NaN stays NaN (the pixel is then
/// unsolved).
#[inline(always)]
pub(super) fn clamp_grey(v: f32, clip: f32) -> f32 {
    // Two selects one after the other: for `clip > 0` (the options check
    // it; else infinity) the same answers as `if v < 0 {0} else if v > clip
    // {clip} else {v}`, bit for bit (-0 and NaN pass through both), but
    // each compiles to one max / min instruction, where the nested form took
    // a compare, a blend and two masks.
    let v = if v < 0.0 { 0.0 } else { v };
    if v > clip { clip } else { v }
}

/// Writes `value(t)` for pixels `j0 + t`, `t < len`, of light `k` into a
/// blocked buffer; `j0` starts a block and the lanes past `len` get 0.
#[inline(always)]
pub(super) fn scatter(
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

/// [`scatter`] of `unit(src[t]) * scale`: the contiguous grey fast path.
#[multiversion::multiversion(targets = "simd")]
pub(super) fn scatter_scaled<T: Sample>(
    buf: &mut [f32],
    n: usize,
    k: usize,
    j0: usize,
    src: &[T],
    scale: f32,
    clip: f32,
) {
    let stride = n * LANES;
    let start = (j0 / LANES) * stride + k * LANES;
    let mut blocks = src.chunks_exact(LANES);
    for (bi, x) in blocks.by_ref().enumerate() {
        let base = start + bi * stride;
        if let Some(dst) = buf.get_mut(base..base + LANES) {
            for (d, &v) in dst.iter_mut().zip(x) {
                *d = clamp_grey(v.unit() * scale, clip);
            }
        }
    }
    let tail = blocks.remainder();
    if !tail.is_empty() {
        let base = start + (src.len() / LANES) * stride;
        if let Some(dst) = buf.get_mut(base..base + LANES) {
            dst.fill(0.0);
            for (d, &v) in dst.iter_mut().zip(tail) {
                *d = clamp_grey(v.unit() * scale, clip);
            }
        }
    }
}

/// [`scatter`] of the 0/1 threshold flags of contiguous grey values
/// (`unit(src[t])`).
#[multiversion::multiversion(targets = "simd")]
pub(super) fn scatter_flags<T: Sample>(
    buf: &mut [f32],
    n: usize,
    k: usize,
    j0: usize,
    src: &[T],
    (shadow, saturation): (f32, f32),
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
                let v = v.unit();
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
pub(super) fn gather<S: Source + ?Sized>(plan: &Plan, images: &S, s: &mut Scratch, mp: usize) {
    let n = plan.n();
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
    // A packed source's row holds exactly the row's masked pixels, which
    // are the span's pixels, in order.
    let packed = images.packed().is_some();
    for k in 0..n {
        for &(r, j0, j1, full) in &s.spans {
            let cols = &s.pixels[j0..j1];
            let dense = full || packed;
            match images.row(k, r) {
                Row::F32(sl) => gather_row(plan, &mut bufs, k, j0, cols, dense, sl, thresholds),
                Row::U16(sl) => gather_row(plan, &mut bufs, k, j0, cols, dense, sl, thresholds),
                Row::U8(sl) => gather_row(plan, &mut bufs, k, j0, cols, dense, sl, thresholds),
                Row::View(row) => fill_span(plan, &mut bufs, k, j0, j1 - j0, |t, ch| {
                    row[[cols[t].1, ch]]
                }),
            }
        }
    }
}

/// Gathers one span of light `k` from a contiguous row: pixel `t` of the
/// span is at `t` (`dense`: a whole row, or a packed one) or at its column.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn gather_row<T: Sample>(
    plan: &Plan,
    bufs: &mut Bufs<'_>,
    k: usize,
    j0: usize,
    cols: &[(usize, usize)],
    dense: bool,
    sl: &[T],
    thresholds: bool,
) {
    let n = plan.n();
    let c = plan.channels;
    let len = cols.len();
    match (dense, c) {
        (true, 1) => {
            scatter_scaled(bufs.grey, n, k, j0, &sl[..len], plan.inv_grey[k], plan.clip);
            if thresholds {
                let levels = (plan.shadow, plan.saturation);
                scatter_flags(bufs.flags, n, k, j0, &sl[..len], levels);
            }
        }
        (true, _) => fill_span(plan, bufs, k, j0, len, |t, ch| sl[t * c + ch].unit()),
        (false, _) => fill_span(plan, bufs, k, j0, len, |t, ch| {
            sl[cols[t].1 * c + ch].unit()
        }),
    }
}

/// The gather's destination buffers.
pub(super) struct Bufs<'a> {
    pub(super) grey: &'a mut [f32],
    pub(super) flags: &'a mut [f32],
    pub(super) chan: &'a mut [f32],
    pub(super) mp: usize,
}

/// Fills one span of light `k` from `get(t, channel)`.
#[inline(always)]
pub(super) fn fill_span(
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
    let clip = plan.clip;
    if plan.channels == 1 {
        let ig = plan.inv_grey[k];
        scatter(b.grey, n, k, j0, len, |t| clamp_grey(get(t, 0) * ig, clip));
    } else {
        let pos = |v: f32| clamp_grey(v, f32::INFINITY);
        scatter(b.grey, n, k, j0, len, |t| {
            let (r, g, bl) = (
                pos(get(t, 0) * inv[0]),
                pos(get(t, 1) * inv[1]),
                pos(get(t, 2) * inv[2]),
            );
            clamp_grey(wt[0] * r + wt[1] * g + wt[2] * bl, clip)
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
            scatter(buf, n, k, j0, len, |t| {
                clamp_grey(get(t, ch) * inv[ch], f32::INFINITY)
            });
        }
    }
}

/// Makes the chunk's whole rows `r0..r1` one span (`s.span_rows` rows,
/// accumulators indexed by the output pixel, no padding between rows) if
/// the source holds every image's rows contiguously and unpacked; `false`
/// (nothing changed) otherwise. One span instead of one per row: the x86
/// kernels' scalar head and tail (up to a cache line's alignment, the last
/// partial step) and the answers' last partial block run once a chunk, not
/// once a row. At 612 pixels a row, 2.5 % of the pixels went through the
/// scalar body: 8 % of a 512x612x96 solve's time. Nor is the chunk's
/// pixel list built (4 % of the time).
fn merge_rows<S: Source + ?Sized>(
    plan: &Plan,
    images: &S,
    r0: usize,
    r1: usize,
    w: usize,
    s: &mut Scratch,
) -> bool {
    if r1 <= r0 || images.packed().is_some() {
        return false;
    }
    let len = (r1 - r0) * w;
    let whole = |k: usize| match images.rows(k, r0, r1) {
        Some(Row::F32(x)) => x.len() == len,
        Some(Row::U16(x)) => x.len() == len,
        Some(Row::U8(x)) => x.len() == len,
        _ => false,
    };
    if !(0..plan.n()).all(whole) {
        return false;
    }
    s.spans.clear();
    s.spans.push((r0, 0, len, true));
    s.span_rows = r1 - r0;
    true
}

/// Grey least squares straight from the rows: for each image, its row
/// spans are read once, in order, and `b = Vᵀ i` and `Σ i²` accumulated per
/// pixel in f64 (`acc64[q * mp + j]`, as [`least_squares_kernel`] leaves
/// them, with the same operations in the same order: the same bits). No
/// blocked copy of the chunk is made, so the stack is read once from
/// memory, at its stored precision. After [`merge_rows`] the one span is
/// the chunk's whole rows and `j` the pixel's place in them (no padding
/// between rows, `mp` the chunk's pixels).
pub(super) fn least_squares_direct<S: Source + ?Sized>(
    plan: &Plan,
    images: &S,
    s: &mut Scratch,
    mp: usize,
) {
    let n = plan.n();
    fit(&mut s.acc64, 4 * mp);
    s.acc64.fill(0.0);
    let packed = images.packed().is_some();
    let (a0, rest) = s.acc64.split_at_mut(mp);
    let (a1, rest) = rest.split_at_mut(mp);
    let (a2, a3) = rest.split_at_mut(mp);
    let mut tmp: Vec<f32> = Vec::new();
    // Eight images per pass over a span (then four, then the last one to three):
    // the accumulators are read and written once per eight observations,
    // and eight rows stream at once (the FMAs stay in image order, so the
    // bits do not depend on the grouping). Eight against four, alternated
    // criterion runs: 0.3-1.2 ms faster in 7 of 9 pairs at 512x612x96.
    let mut k = 0;
    while k < n {
        let group = match n - k {
            8.. => 8,
            4..=7 => 4,
            r => r,
        };
        let rows = s.span_rows;
        let row_of = |kk: usize, r: usize| match rows {
            0 | 1 => images.row(kk, r),
            // `merge_rows` checked that every image has them, whole.
            _ => images.rows(kk, r, r + rows).unwrap_or(Row::F32(&[])),
        };
        for &(r, j0, j1, full) in &s.spans {
            let len = j1 - j0;
            // (A merged span has no pixel list; it is dense, and the
            // columns are read only for a sparse one.)
            debug_assert!(rows > 1 || s.pixels.len() >= j1);
            let cols = s.pixels.get(j0..j1).unwrap_or(&[]);
            let mut acc = (
                &mut a0[j0..j1],
                &mut a1[j0..j1],
                &mut a2[j0..j1],
                &mut a3[j0..j1],
            );
            let dense = full || packed;
            if dense {
                let rows = |q| row_of(k + q, r);
                let done = match group {
                    8 => dense_group::<8>(plan, from_fn(rows), k, len, &mut acc),
                    4 => dense_group::<4>(plan, from_fn(rows), k, len, &mut acc),
                    3 => dense_group::<3>(plan, from_fn(rows), k, len, &mut acc),
                    2 => dense_group::<2>(plan, from_fn(rows), k, len, &mut acc),
                    _ => dense_group::<1>(plan, from_fn(rows), k, len, &mut acc),
                };
                if done {
                    continue;
                }
            }
            for kk in k..k + group {
                let c = plan.coef64[kk];
                let factor = plan.inv_grey[kk];
                let acc = (&mut *acc.0, &mut *acc.1, &mut *acc.2, &mut *acc.3);
                match row_of(kk, r) {
                    Row::F32(sl) if dense => ls_accumulate(&sl[..len], factor, plan.clip, c, acc),
                    Row::U16(sl) if dense => ls_accumulate(&sl[..len], factor, plan.clip, c, acc),
                    Row::U8(sl) if dense => ls_accumulate(&sl[..len], factor, plan.clip, c, acc),
                    row => {
                        tmp.clear();
                        tmp.extend(cols.iter().map(|&(_, col)| match row {
                            Row::F32(sl) => sl[col].unit(),
                            Row::U16(sl) => sl[col].unit(),
                            Row::U8(sl) => sl[col].unit(),
                            Row::View(v) => v[[col, 0]],
                        }));
                        ls_accumulate(&tmp, factor, plan.clip, c, acc);
                    }
                }
            }
        }
        k += group;
    }
}

/// Pixels per block of [`ls_answers`].
const ANSWER_BLOCK: usize = 16;

/// A block of least-squares answers: unit normal, albedo, RMS residual,
/// solved.
#[derive(Default)]
struct Answers {
    n: [[f32; ANSWER_BLOCK]; 3],
    rho: [f32; ANSWER_BLOCK],
    rms: [f32; ANSWER_BLOCK],
    ok: [bool; ANSWER_BLOCK],
}

/// The least-squares answers of one block of accumulators `[b0 b1 b2 Σi²]`
/// (zeros past the end: unsolved): `g = M b`, solved when `|g|` is finite
/// and positive, residual `Σ i² - gᵀ b`. The arithmetic of
/// [`least_squares_finish`] and the output loop of [`solve_chunk`] (the
/// same bits), over fixed-size arrays so that it vectorises.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma",
    "x86_64+sse4.1",
    "aarch64+neon"
))]
fn ls_answers(m: &[[f64; 3]; 3], nf: f64, acc: &[[f64; ANSWER_BLOCK]; 4], out: &mut Answers) {
    ls_answers_body(m, nf, acc, out);
}

/// The body of [`ls_answers`], inlined into its callers' target features.
#[inline(always)]
fn ls_answers_body(m: &[[f64; 3]; 3], nf: f64, acc: &[[f64; ANSWER_BLOCK]; 4], out: &mut Answers) {
    for t in 0..ANSWER_BLOCK {
        let b = [acc[0][t], acc[1][t], acc[2][t]];
        let g = [
            m[0][0] * b[0] + m[0][1] * b[1] + m[0][2] * b[2],
            m[1][0] * b[0] + m[1][1] * b[1] + m[1][2] * b[2],
            m[2][0] * b[0] + m[2][1] * b[1] + m[2][2] * b[2],
        ];
        let ns = g[0] * g[0] + g[1] * g[1] + g[2] * g[2];
        let ok = ns.is_finite() && ns > 0.0;
        let sq = (acc[3][t] - (g[0] * b[0] + g[1] * b[1] + g[2] * b[2])).max(0.0) / nf;
        let (x, y, z) = (g[0] as f32, g[1] as f32, g[2] as f32);
        let rho = (x * x + y * y + z * z).sqrt();
        // An unsolved pixel gets the outputs' fill (NaN), as before.
        let or_nan = |v: f32| if ok { v } else { f32::NAN };
        out.ok[t] = ok;
        out.n[0][t] = or_nan(x / rho);
        out.n[1][t] = or_nan(y / rho);
        out.n[2][t] = or_nan(z / rho);
        out.rho[t] = or_nan(rho);
        out.rms[t] = or_nan(sq.sqrt() as f32);
    }
}

/// The least-squares answers (grey albedo) of a chunk, from the
/// accumulators `acc64` straight into the outputs (as a scalar loop through the
/// per-pixel buffers this was a fifth of the solve): a whole row, or a
/// chunk of whole rows, through [`ls_write_run`]; the masked pixels of a
/// partial row block by block, scattered to their columns.
fn least_squares_write(plan: &Plan, s: &Scratch, mp: usize, w: usize, out: ChunkOut<'_>) {
    let n = plan.n();
    let used = n.min(u16::MAX as usize) as u16;
    let nf = n as f64;
    let acc = &s.acc64[..4 * mp];
    let m = plan.gram_inv;
    let m = [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ];
    let mut block = [[0.0f64; ANSWER_BLOCK]; 4];
    let mut ans = Answers::default();
    for &(r, j0, j1, full) in &s.spans {
        let row = (r - s.r0) * w;
        if full {
            let (p0, p1) = (row, row + j1 - j0);
            ls_write_run(
                &m,
                nf,
                used,
                from_fn(|q| &acc[q * mp + j0..q * mp + j1]),
                ChunkOut {
                    normals: &mut out.normals[p0 * 3..p1 * 3],
                    albedo: &mut out.albedo[p0..p1],
                    solved: &mut out.solved[p0..p1],
                    used: &mut out.used[p0..p1],
                    residual: &mut out.residual[p0..p1],
                },
            );
            continue;
        }
        for b0 in (j0..j1).step_by(ANSWER_BLOCK) {
            let len = (j1 - b0).min(ANSWER_BLOCK);
            for (q, dst) in block.iter_mut().enumerate() {
                load_block(dst, &acc[q * mp + b0..q * mp + b0 + len]);
            }
            ls_answers(&m, nf, &block, &mut ans);
            for t in 0..len {
                let p = row + s.pixels[b0 + t].1;
                out.used[p] = used;
                out.normals[p * 3] = ans.n[0][t];
                out.normals[p * 3 + 1] = ans.n[1][t];
                out.normals[p * 3 + 2] = ans.n[2][t];
                out.albedo[p] = ans.rho[t];
                out.residual[p] = ans.rms[t];
                out.solved[p] = ans.ok[t];
            }
        }
    }
}

/// A block of accumulators from `src` (at most [`ANSWER_BLOCK`]; zeros
/// past its end). A whole block is a fixed-size copy (a `memcpy` call per
/// block and accumulator otherwise: 2 % of the solve).
#[inline(always)]
fn load_block(dst: &mut [f64; ANSWER_BLOCK], src: &[f64]) {
    match <&[f64; ANSWER_BLOCK]>::try_from(src) {
        Ok(whole) => *dst = *whole,
        Err(_) => {
            let len = src.len().min(ANSWER_BLOCK);
            dst[..len].copy_from_slice(&src[..len]);
            dst[len..].fill(0.0);
        }
    }
}

/// `dst` from the first `dst.len()` (at most [`ANSWER_BLOCK`]) of `src`;
/// a whole block as a fixed-size copy.
#[inline(always)]
fn put_block<T: Copy>(dst: &mut [T], src: &[T; ANSWER_BLOCK]) {
    match <&mut [T; ANSWER_BLOCK]>::try_from(&mut *dst) {
        Ok(whole) => *whole = *src,
        Err(_) => {
            let len = dst.len().min(ANSWER_BLOCK);
            dst[..len].copy_from_slice(&src[..len]);
        }
    }
}

/// The least-squares answers of a run of pixels whose outputs are
/// contiguous (a whole row, or a chunk of whole rows), from its
/// accumulators `acc` (`[b0 b1 b2 Σi²]`), block by block in place. One
/// compiled loop for the run, at the processor's widest instructions (a
/// call of the dispatched [`ls_answers`] per block of 16, with the writes
/// compiled for the baseline, were 15 % of a 512x612x96 solve).
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma",
    "x86_64+sse4.1",
    "aarch64+neon"
))]
fn ls_write_run<'a>(m: &[[f64; 3]; 3], nf: f64, used: u16, acc: [&[f64]; 4], out: ChunkOut<'a>) {
    let len = acc
        .iter()
        .map(|a| a.len())
        .chain([
            out.normals.len() / 3,
            out.albedo.len(),
            out.solved.len(),
            out.used.len(),
            out.residual.len(),
        ])
        .min()
        .unwrap_or(0);
    let mut block = [[0.0f64; ANSWER_BLOCK]; 4];
    let mut ans = Answers::default();
    for b0 in (0..len).step_by(ANSWER_BLOCK) {
        let b1 = (b0 + ANSWER_BLOCK).min(len);
        for (dst, a) in block.iter_mut().zip(&acc) {
            load_block(dst, &a[b0..b1]);
        }
        ls_answers_body(m, nf, &block, &mut ans);
        let mut nrm = [0.0f32; 3 * ANSWER_BLOCK];
        for (t, v) in nrm.chunks_exact_mut(3).enumerate() {
            v[0] = ans.n[0][t];
            v[1] = ans.n[1][t];
            v[2] = ans.n[2][t];
        }
        let dst = &mut out.normals[b0 * 3..b1 * 3];
        match <&mut [f32; 3 * ANSWER_BLOCK]>::try_from(&mut *dst) {
            Ok(whole) => *whole = nrm,
            Err(_) => dst.copy_from_slice(&nrm[..(b1 - b0) * 3]),
        }
        put_block(&mut out.albedo[b0..b1], &ans.rho);
        put_block(&mut out.residual[b0..b1], &ans.rms);
        put_block(&mut out.solved[b0..b1], &ans.ok);
        out.used[b0..b1].fill(used);
    }
}

/// [`ls_accumulate_group`] of images `k..k + G` over their spans `rows`
/// when these are contiguous and of one sample type; `false` (nothing done)
/// otherwise.
fn dense_group<const G: usize>(
    plan: &Plan,
    rows: [Row<'_>; G],
    k: usize,
    len: usize,
    acc: &mut (&mut [f64], &mut [f64], &mut [f64], &mut [f64]),
) -> bool {
    let c: [[f64; 4]; G] = std::array::from_fn(|q| plan.coef64[k + q]);
    let f: [f32; G] = std::array::from_fn(|q| plan.inv_grey[k + q]);
    macro_rules! typed {
        ($variant:ident, $t:ty) => {
            if rows.iter().all(|x| matches!(x, Row::$variant(_))) {
                let src: [&[$t]; G] = std::array::from_fn(|q| match &rows[q] {
                    Row::$variant(x) => &x[..len],
                    _ => &[],
                });
                ls_accumulate_group(&src, &f, plan.clip, &c, acc);
                return true;
            }
        };
    }
    // Float32 rows: the x86 kernel (a software prefetch in the loop).
    #[cfg(target_arch = "x86_64")]
    if let Some(level) = super::ls_x86::Level::best()
        && let Some(src) = f32_rows(&rows, len)
    {
        accumulate_f32(level, src, f, plan.clip, &c, acc);
        return true;
    }
    typed!(F32, f32);
    typed!(U16, u16);
    typed!(U8, u8);
    false
}

/// [`ls_accumulate_group`] of float32 rows: the x86 kernel `level`, the
/// scalar body for the pixels it leaves (the same bits).
#[cfg(target_arch = "x86_64")]
fn accumulate_f32<const G: usize>(
    level: super::ls_x86::Level,
    src: [&[f32]; G],
    factor: [f32; G],
    clip: f32,
    c: &[[f64; 4]; G],
    acc: &mut (&mut [f64], &mut [f64], &mut [f64], &mut [f64]),
) {
    let len = common_len(&src, [&*acc.0, &*acc.1, &*acc.2, &*acc.3]);
    let (start, end) = super::ls_x86::accumulate(
        level,
        src,
        factor,
        clip,
        c,
        (&mut *acc.0, &mut *acc.1, &mut *acc.2, &mut *acc.3),
    );
    for (a, b) in [(0, start), (end, len)] {
        if b > a {
            ls_accumulate_group(
                &src.map(|x| &x[a..b]),
                &factor,
                clip,
                c,
                &mut (
                    &mut acc.0[a..b],
                    &mut acc.1[a..b],
                    &mut acc.2[a..b],
                    &mut acc.3[a..b],
                ),
            );
        }
    }
}

/// The pixels a group's accumulation covers: the shortest of its rows and
/// its four accumulators.
pub(super) fn common_len<T>(src: &[&[T]], acc: [&[f64]; 4]) -> usize {
    let len = acc.iter().map(|a| a.len()).min().unwrap_or(0);
    src.iter().fold(len, |l, s| l.min(s.len()))
}

/// The first `len` samples of the rows, if all of them are float32 rows.
#[cfg(target_arch = "x86_64")]
fn f32_rows<'a, const G: usize>(rows: &[Row<'a>; G], len: usize) -> Option<[&'a [f32]; G]> {
    let mut out: [&[f32]; G] = [&[]; G];
    for (o, r) in out.iter_mut().zip(rows) {
        match r {
            Row::F32(x) => *o = x.get(..len)?,
            _ => return None,
        }
    }
    Some(out)
}

/// [`ls_accumulate`] of a group of images at once (eight or four; any
/// other count one at a time), in image order. AVX-512 (eight f64 lanes)
/// where present. On x86-64 with AVX2, float32 rows go through the kernels
/// of `ls_x86` instead, which give these bits; this loop does the AVX2
/// kernel's head and tail (AVX-512's does its own) and the 8- and 16-bit
/// rows.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma",
    "x86_64+sse4.1",
    "aarch64+neon"
))]
fn ls_accumulate_group<T: Sample>(
    src: &[&[T]],
    factor: &[f32],
    clip: f32,
    c: &[[f64; 4]],
    acc: &mut (&mut [f64], &mut [f64], &mut [f64], &mut [f64]),
) {
    if let (Ok(s), Ok(f), Ok(c)) = (src.try_into(), factor.try_into(), c.try_into()) {
        let (s, f, c): ([&[T]; 8], [f32; 8], [[f64; 4]; 8]) = (s, f, c);
        ls_accumulate_body(s, f, clip, c, acc);
    } else if let (Ok(s), Ok(f), Ok(c)) = (src.try_into(), factor.try_into(), c.try_into()) {
        let (s, f, c): ([&[T]; 4], [f32; 4], [[f64; 4]; 4]) = (s, f, c);
        ls_accumulate_body(s, f, clip, c, acc);
    } else {
        for q in 0..src.len().min(factor.len()).min(c.len()) {
            ls_accumulate_body([src[q]], [factor[q]], clip, [c[q]], acc);
        }
    }
}

/// The body of [`ls_accumulate_group`] for `G` images.
#[inline(always)]
fn ls_accumulate_body<T: Sample, const G: usize>(
    src: [&[T]; G],
    factor: [f32; G],
    clip: f32,
    c: [[f64; 4]; G],
    acc: &mut (&mut [f64], &mut [f64], &mut [f64], &mut [f64]),
) {
    let (a0, a1, a2, a3) = (&mut *acc.0, &mut *acc.1, &mut *acc.2, &mut *acc.3);
    let len = common_len(&src, [&*a0, &*a1, &*a2, &*a3]);
    let src = src.map(|s| &s[..len]);
    let (a0, a1, a2, a3) = (
        &mut a0[..len],
        &mut a1[..len],
        &mut a2[..len],
        &mut a3[..len],
    );
    for t in 0..len {
        let mut x = [0.0f64; G];
        for q in 0..G {
            x[q] = f64::from(clamp_grey(src[q][t].unit() * factor[q], clip));
        }
        let (mut b0, mut b1, mut b2, mut b3) = (a0[t], a1[t], a2[t], a3[t]);
        for q in 0..G {
            b0 = c[q][0].mul_add(x[q], b0);
            b1 = c[q][1].mul_add(x[q], b1);
            b2 = c[q][2].mul_add(x[q], b2);
            b3 = x[q].mul_add(x[q], b3);
        }
        a0[t] = b0;
        a1[t] = b1;
        a2[t] = b2;
        a3[t] = b3;
    }
}

/// `a_q += c_q x` (q < 3) and `a_3 += x²` over a span, `x = clamp(unit(v) factor)`.
#[multiversion::multiversion(targets = "simd")]
fn ls_accumulate<T: Sample>(
    src: &[T],
    factor: f32,
    clip: f32,
    c: [f64; 4],
    (a0, a1, a2, a3): (&mut [f64], &mut [f64], &mut [f64], &mut [f64]),
) {
    for ((((&v, a0), a1), a2), a3) in src.iter().zip(a0).zip(a1).zip(a2).zip(a3) {
        let x = f64::from(clamp_grey(v.unit() * factor, clip));
        *a0 = c[0].mul_add(x, *a0);
        *a1 = c[1].mul_add(x, *a1);
        *a2 = c[2].mul_add(x, *a2);
        *a3 = x.mul_add(x, *a3);
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::super::ls_x86::Level;
    use super::*;

    /// The x86 kernels give the scalar body's bits: groups of 8, 4, 3 and 1
    /// rows, every start offset in a cache line, lengths around the
    /// 16-pixel step, rows that share their alignment and rows that do
    /// not, and the samples the clamp must pass as the scalar code does
    /// (NaN, -0, negatives, above the clip, ±inf, subnormals).
    #[test]
    fn the_x86_kernels_give_the_scalar_bits() {
        let levels: Vec<Level> = [Level::Avx512, Level::Avx2]
            .into_iter()
            .filter(|l| l.available())
            .collect();
        eprintln!("x86 least-squares kernels tested here: {levels:?}");
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        let special = [
            f32::NAN,
            -0.0,
            -0.25,
            3.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            1e-40,
        ];
        let data: Vec<f32> = (0..9 * STRIDE)
            .map(|i| {
                let u = rnd();
                if i % 37 == 0 {
                    special[(i / 37) % special.len()]
                } else {
                    1.2 * u
                }
            })
            .collect();
        let mut checked = 0;
        for &level in &levels {
            checked += check_group::<8>(level, &data);
            checked += check_group::<4>(level, &data);
            checked += check_group::<3>(level, &data);
            checked += check_group::<2>(level, &data);
            checked += check_group::<1>(level, &data);
        }
        // On x86-64 without AVX2 there is no kernel to compare; CI's
        // machines have had AVX2 at least, so there the test must not pass
        // on nothing.
        if std::env::var_os("CI").is_some() {
            assert!(!levels.is_empty(), "no x86 least-squares kernel runs here");
        }
        assert_eq!(checked, levels.len() * 5 * 2 * 17 * 10 * 2);
    }

    /// Floats between the test's rows.
    const STRIDE: usize = 4096 + 16;

    /// [`the_x86_kernels_give_the_scalar_bits`] for groups of `G` rows:
    /// the number of cases compared.
    fn check_group<const G: usize>(level: Level, data: &[f32]) -> usize {
        let factor: [f32; G] =
            std::array::from_fn(|q| [1.0, 0.5, 2.0, 1.25, 0.8, 1.0, 3.0, 0.9][q]);
        let c: [[f64; 4]; G] = std::array::from_fn(|q| {
            [
                0.1 * q as f64 - 0.3,
                0.37 - 0.05 * q as f64,
                0.6 + 0.01 * q as f64,
                1.0,
            ]
        });
        let mut checked = 0;
        for clip in [f32::INFINITY, 0.9] {
            for offset in 0..17 {
                for len in [0, 1, 15, 16, 17, 31, 33, 200, 612, 2048] {
                    for skew in [0, 1] {
                        // Row q starts at q * STRIDE (+ q * skew: not a
                        // shared alignment).
                        let src: [&[f32]; G] = std::array::from_fn(|q| {
                            let at = q * STRIDE + offset + q * skew;
                            &data[at..at + len]
                        });
                        // The kernel must have run on all whole steps after
                        // the head (else the scalar path alone would pass).
                        let shared = skew == 0 || G == 1;
                        let line = src[0].as_ptr() as usize % 64;
                        let head = if shared {
                            ((64 - line) % 64 / 4).min(len)
                        } else {
                            0
                        };
                        let want_steps = (len - head) / 16;
                        let (a, b) = {
                            let mut z = vec![0.0f64; 4 * len];
                            let (a0, r) = z.split_at_mut(len);
                            let (a1, r) = r.split_at_mut(len);
                            let (a2, a3) = r.split_at_mut(len);
                            super::super::ls_x86::accumulate(
                                level,
                                src,
                                factor,
                                clip,
                                &c,
                                (a0, a1, a2, a3),
                            )
                        };
                        if level == Level::Avx512 && len > 0 {
                            // Masked steps do the head and the tail too.
                            assert_eq!(
                                (a, b),
                                (0, len),
                                "{level:?} G {G} offset {offset} len {len} skew {skew}"
                            );
                        } else if level == Level::Avx2 && want_steps > 0 {
                            assert_eq!(
                                (a, b),
                                (head, head + 16 * want_steps),
                                "{level:?} G {G} offset {offset} len {len} skew {skew}"
                            );
                        } else {
                            assert_eq!((a, b), (0, 0));
                        }
                        let init: Vec<f64> = (0..4 * len).map(|i| i as f64 * 0.125).collect();
                        let mut want = init.clone();
                        let mut got = init;
                        {
                            let (a0, r) = want.split_at_mut(len);
                            let (a1, r) = r.split_at_mut(len);
                            let (a2, a3) = r.split_at_mut(len);
                            ls_accumulate_group(&src, &factor, clip, &c, &mut (a0, a1, a2, a3));
                        }
                        {
                            let (a0, r) = got.split_at_mut(len);
                            let (a1, r) = r.split_at_mut(len);
                            let (a2, a3) = r.split_at_mut(len);
                            accumulate_f32(level, src, factor, clip, &c, &mut (a0, a1, a2, a3));
                        }
                        for (i, (w, g)) in want.iter().zip(&got).enumerate() {
                            assert_eq!(
                                w.to_bits(),
                                g.to_bits(),
                                "{level:?} G {G} clip {clip} offset {offset} len {len} skew {skew} \
                                 accumulator {} pixel {}: {w} vs {g}",
                                i / len.max(1),
                                i % len.max(1)
                            );
                        }
                        checked += 1;
                    }
                }
            }
        }
        checked
    }
}
