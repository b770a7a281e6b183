//! SIMD fast paths for the hot conversions: HSV and Y'CbCr on contiguous
//! 8-bit and float32 images.
//!
//! The pixels are taken [`L`] at a time into per-channel lane arrays, the
//! formula runs branch-free over the lanes (so the compiler emits AVX2 /
//! SSE code, selected at run time by `multiversion`), and the lanes are
//! written back interleaved. Every operation is the one the scalar path in
//! [`super::spaces`] performs, in the same order, so both paths give
//! bit-identical results (checked by the tests below).

use super::spaces::Affine;
use super::{Conversion, Image, ImageView, ImageViewMut, Order, Preset, Space};
use crate::error::Result;
use ndarray::Array3;
use rayon::prelude::*;

/// Pixels per lane block.
const L: usize = 16;
/// Pixels per parallel task.
const TASK: usize = L * 2048;

type Lanes = [f32; L];

#[derive(Debug, Clone, Copy)]
enum Kernel {
    /// HSV; `opencv`: OpenCV's ε-guarded formula; hue multiplied by `hue_scale`.
    Hsv { opencv: bool, hue_scale: f32 },
    /// HSL; `hls`: OpenCV's H L S order; hue multiplied by `hue_scale`
    /// (float only, AVX2 only: other paths take the scalar formulas).
    Hsl { hls: bool, hue_scale: f32 },
    /// An affine transform (Y'CbCr).
    Affine(Affine),
}

/// Integer output: `round(x * scale[c] + offset[c])`, hue wrapped by `period`,
/// the rest clamped to `0..=top`.
#[derive(Debug, Clone, Copy)]
struct Encode {
    top: f32,
    scale: [f32; 3],
    offset: [f32; 3],
    hue_period: Option<f32>,
}

/// The kernel for `conv`, if it has one.
fn kernel_for(conv: &Conversion) -> Result<Option<Kernel>> {
    let hue_scale = if conv.preset == Preset::Skimage {
        1.0 / 360.0
    } else {
        1.0
    };
    Ok(Some(match conv.space {
        Space::Hsv => Kernel::Hsv {
            opencv: conv.preset == Preset::OpenCv,
            hue_scale,
        },
        Space::Hsl => Kernel::Hsl {
            hls: conv.preset == Preset::OpenCv,
            hue_scale,
        },
        Space::YCbCr { .. } => Kernel::Affine(conv.ycbcr_affine()?),
        _ => return Ok(None),
    }))
}

/// The XYZ / L*a*b* kernel for `conv` (float input, AVX-512 only).
#[cfg(target_arch = "x86_64")]
fn lab_kernel(conv: &Conversion) -> Option<super::avx512::LabKernel> {
    let lab = match conv.space {
        Space::Xyz => None,
        Space::Lab => Some((conv.white(), conv.lab_constants())),
        _ => return None,
    };
    super::avx512::available().then_some(super::avx512::LabKernel {
        decode: conv.encoding() == super::Encoding::Srgb,
        xyz: super::spaces::XYZ_FROM_RGB,
        lab,
    })
}

/// `Some` when a fast path applies.
pub(super) fn convert(image: &ImageView<'_>, conv: &Conversion) -> Result<Option<Image>> {
    let bgr = conv.order == Order::Bgr;
    let (h, w, _) = image.dim();
    #[cfg(target_arch = "x86_64")]
    if let (ImageView::F32(a), Some(k)) = (image, lab_kernel(conv))
        && let Some(src) = a.as_slice()
    {
        let out = super::avx2::run_lab(src, &k, bgr);
        return Ok(Some(Image::F32(shaped(out, h, w))));
    }
    let Some(kernel) = kernel_for(conv)? else {
        return Ok(None);
    };
    #[cfg(target_arch = "x86_64")]
    if super::avx2::available()
        && let Some(out) = avx2_convert(image, conv, &kernel, bgr, h, w)
    {
        return Ok(Some(out));
    }
    Ok(portable(image, conv, &kernel, bgr, h, w))
}

/// `true` when a fast path wrote `out`: both contiguous, of one shape, and
/// `out` of the element type [`convert`] would return.
pub(super) fn convert_into(
    image: &ImageView<'_>,
    conv: &Conversion,
    out: &mut ImageViewMut<'_>,
) -> Result<bool> {
    if image.dim() != out.dim() {
        return Ok(false);
    }
    let bgr = conv.order == Order::Bgr;
    #[cfg(target_arch = "x86_64")]
    if let (ImageView::F32(a), ImageViewMut::F32(o), Some(k)) = (image, &mut *out, lab_kernel(conv))
        && let (Some(src), Some(dst)) = (a.as_slice(), o.as_slice_mut())
    {
        super::avx2::run_lab_into(src, dst, &k, bgr);
        return Ok(true);
    }
    let Some(kernel) = kernel_for(conv)? else {
        return Ok(false);
    };
    let written = match (image, out) {
        (ImageView::F32(a), ImageViewMut::F32(o)) => {
            let (Some(src), Some(dst)) = (a.as_slice(), o.as_slice_mut()) else {
                return Ok(false);
            };
            #[cfg(target_arch = "x86_64")]
            if super::avx2::available() {
                let level = super::avx2::Level::best();
                super::avx2::run_f32_into(src, dst, &f32_kernel(&kernel), bgr, level);
                return Ok(true);
            }
            portable_f32(src, dst, &kernel, bgr)
        }
        (ImageView::U8(a), ImageViewMut::U8(o)) => {
            let (Some(src), Some(dst)) = (a.as_slice(), o.as_slice_mut()) else {
                return Ok(false);
            };
            #[cfg(target_arch = "x86_64")]
            if super::avx2::available()
                && let Some(k) = u8_kernel(conv, &kernel)
            {
                let level = super::avx2::Level::best();
                super::avx2::run_u8_into(src, dst, &k, bgr, level);
                return Ok(true);
            }
            portable_u8(src, dst, conv, &kernel, bgr)
        }
        _ => None,
    };
    Ok(written.is_some())
}

/// The portable float path into `dst` (`None`: no portable kernel).
fn portable_f32(src: &[f32], dst: &mut [f32], kernel: &Kernel, bgr: bool) -> Option<()> {
    if matches!(kernel, Kernel::Hsl { .. }) {
        return None;
    }
    dst.par_chunks_mut(3 * TASK)
        .zip(src.par_chunks(3 * TASK))
        .for_each(|(d, s)| run_f32(s, d, kernel, bgr));
    Some(())
}

/// The portable 8-bit path into `dst` (`None`: no portable kernel or no integer form).
fn portable_u8(
    src: &[u8],
    dst: &mut [u8],
    conv: &Conversion,
    kernel: &Kernel,
    bgr: bool,
) -> Option<()> {
    if matches!(kernel, Kernel::Hsl { .. }) {
        return None;
    }
    let (scale, offset) = conv.integer_scale(255.0)?;
    let hue_period =
        matches!(kernel, Kernel::Hsv { .. }).then_some(super::hue_period(scale[0], 255.0));
    let enc = Encode {
        top: 255.0,
        scale,
        offset,
        hue_period,
    };
    dst.par_chunks_mut(3 * TASK)
        .zip(src.par_chunks(3 * TASK))
        .for_each(|(d, s)| run_u8(s, d, kernel, &enc, bgr));
    Some(())
}

/// The portable lane-blocked path (`None`: not contiguous, or no integer form).
fn portable(
    image: &ImageView<'_>,
    conv: &Conversion,
    kernel: &Kernel,
    bgr: bool,
    h: usize,
    w: usize,
) -> Option<Image> {
    match image {
        ImageView::F32(a) => {
            let src = a.as_slice()?;
            let mut out = vec![0.0f32; src.len()];
            portable_f32(src, &mut out, kernel, bgr)?;
            Some(Image::F32(shaped(out, h, w)))
        }
        ImageView::U8(a) => {
            let src = a.as_slice()?;
            let mut out = vec![0u8; src.len()];
            portable_u8(src, &mut out, conv, kernel, bgr)?;
            Some(Image::U8(shaped(out, h, w)))
        }
        ImageView::U16(_) => None,
    }
}

/// The SIMD kernels for contiguous images at the widest level this CPU has
/// (`None`: not contiguous, or no integer form).
#[cfg(target_arch = "x86_64")]
fn avx2_convert(
    image: &ImageView<'_>,
    conv: &Conversion,
    kernel: &Kernel,
    bgr: bool,
    h: usize,
    w: usize,
) -> Option<Image> {
    simd_convert(image, conv, kernel, bgr, (h, w), super::avx2::Level::best())
}

/// The SIMD form of a float kernel.
#[cfg(target_arch = "x86_64")]
fn f32_kernel(kernel: &Kernel) -> super::avx2::F32Kernel {
    use super::avx2::F32Kernel;
    match *kernel {
        Kernel::Hsv { opencv, hue_scale } => F32Kernel::Hsv { opencv, hue_scale },
        Kernel::Hsl { hls, hue_scale } => F32Kernel::Hsl { hls, hue_scale },
        Kernel::Affine(a) => F32Kernel::Affine(a),
    }
}

/// The SIMD form of an 8-bit kernel, the output scale folded in (`None`:
/// no integer form, or no 8-bit kernel).
#[cfg(target_arch = "x86_64")]
fn u8_kernel(conv: &Conversion, kernel: &Kernel) -> Option<super::avx2::U8Kernel> {
    use super::avx2::U8Kernel;
    let (scale, offset) = conv.integer_scale(255.0)?;
    Some(match *kernel {
        Kernel::Hsv { .. } => U8Kernel::Hsv {
            hue_factor: scale[0],
            period: super::hue_period(scale[0], 255.0),
        },
        Kernel::Hsl { hls, .. } => U8Kernel::Hsl {
            hue_factor: scale[0],
            period: super::hue_period(scale[0], 255.0),
            hls,
        },
        Kernel::Affine(a) => U8Kernel::Affine {
            m: [0, 1, 2].map(|c| a.m[c].map(|v| v * scale[c] / 255.0)),
            o: [0, 1, 2].map(|c| a.offset[c] * scale[c] + offset[c]),
        },
    })
}

/// As [`avx2_convert`] at `level`.
#[cfg(target_arch = "x86_64")]
fn simd_convert(
    image: &ImageView<'_>,
    conv: &Conversion,
    kernel: &Kernel,
    bgr: bool,
    (h, w): (usize, usize),
    level: super::avx2::Level,
) -> Option<Image> {
    use super::avx2::{run_f32, run_u8};
    match image {
        ImageView::F32(a) => {
            let src = a.as_slice()?;
            let k = f32_kernel(kernel);
            Some(Image::F32(shaped(run_f32(src, &k, bgr, level), h, w)))
        }
        ImageView::U8(a) => {
            let src = a.as_slice()?;
            let k = u8_kernel(conv, kernel)?;
            Some(Image::U8(shaped(run_u8(src, &k, bgr, level), h, w)))
        }
        ImageView::U16(_) => None,
    }
}

fn shaped<T>(v: Vec<T>, h: usize, w: usize) -> Array3<T> {
    Array3::from_shape_vec((h, w, 3), v).unwrap_or_else(|_| unreachable!("length is h * w * 3"))
}

/// The kernel over one lane block; `[r, g, b]` in RGB order, in `[0, 1]` units.
#[inline(always)]
fn compute(k: &Kernel, [r, g, b]: &[Lanes; 3]) -> [Lanes; 3] {
    match *k {
        Kernel::Hsv { opencv, hue_scale } => {
            let mut h = [0.0f32; L];
            let mut s = [0.0f32; L];
            let mut max = [0.0f32; L];
            for i in 0..L {
                max[i] = r[i].max(g[i]).max(b[i]);
            }
            for i in 0..L {
                let min = r[i].min(g[i]).min(b[i]);
                let d = max[i] - min;
                let (k, sat) = if opencv {
                    (60.0 / (d + f32::EPSILON), d / (max[i].abs() + f32::EPSILON))
                } else {
                    (60.0 / d, if max[i] > 0.0 { d / max[i] } else { 0.0 })
                };
                let rg = (r[i] - g[i]) * k + 240.0;
                let br = (b[i] - r[i]) * k + 120.0;
                let gb = (g[i] - b[i]) * k;
                let raw = if max[i] == r[i] {
                    gb
                } else if max[i] == g[i] {
                    br
                } else {
                    rg
                };
                let mut hue = if raw < 0.0 {
                    raw + 360.0
                } else if !opencv && raw >= 360.0 {
                    raw - 360.0
                } else {
                    raw
                };
                if !opencv && d <= 0.0 {
                    hue = 0.0;
                }
                h[i] = hue * hue_scale;
                s[i] = sat;
            }
            [h, s, max]
        }
        // Never reaches the lanes (see `portable`): the scalar formulas.
        Kernel::Hsl { .. } => [*r, *g, *b],
        Kernel::Affine(a) => {
            let m = &a.m;
            let o = &a.offset;
            let mut out = [[0.0f32; L]; 3];
            for (j, row) in out.iter_mut().enumerate() {
                for i in 0..L {
                    row[i] = m[j][0] * r[i] + m[j][1] * g[i] + m[j][2] * b[i] + o[j];
                }
            }
            out
        }
    }
}

/// One block of `L` interleaved pixels (in `[0, 1]` units) to lanes.
#[inline(always)]
fn lanes(f: &[f32; 3 * L], bgr: bool) -> [Lanes; 3] {
    let mut rgb = [[0.0f32; L]; 3];
    for i in 0..L {
        rgb[0][i] = f[3 * i];
        rgb[1][i] = f[3 * i + 1];
        rgb[2][i] = f[3 * i + 2];
    }
    if bgr {
        rgb.swap(0, 2);
    }
    rgb
}

/// Splits `src` / `dst` into blocks of `3 L` samples (the tail padded with
/// zeros) and writes `f(block)` for each.
#[inline(always)]
fn each_block<T: Copy + Default>(
    src: &[T],
    dst: &mut [T],
    mut f: impl FnMut(&[T; 3 * L]) -> [T; 3 * L],
) {
    let mut sc = src.chunks_exact(3 * L);
    let mut dc = dst.chunks_exact_mut(3 * L);
    for (s, d) in (&mut sc).zip(&mut dc) {
        let s: &[T; 3 * L] = s.try_into().unwrap_or_else(|_| unreachable!());
        d.copy_from_slice(&f(s));
    }
    let (s, d) = (sc.remainder(), dc.into_remainder());
    if !s.is_empty() {
        let mut padded = [T::default(); 3 * L];
        padded[..s.len()].copy_from_slice(s);
        d.copy_from_slice(&f(&padded)[..d.len()]);
    }
}

#[multiversion::multiversion(targets = "simd")]
fn run_f32(src: &[f32], dst: &mut [f32], k: &Kernel, bgr: bool) {
    each_block(src, dst, |s| {
        let out = compute(k, &lanes(s, bgr));
        let mut d = [0.0f32; 3 * L];
        for i in 0..L {
            for c in 0..3 {
                d[3 * i + c] = out[c][i];
            }
        }
        d
    });
}

#[inline(always)]
fn encode_lanes(out: &[Lanes; 3], e: &Encode) -> [[u8; L]; 3] {
    let mut q = [[0u8; L]; 3];
    for c in 0..3 {
        let (sc, of) = (e.scale[c], e.offset[c]);
        match e.hue_period {
            // The hue is in [0, period] before the wrap.
            Some(p) if c == 0 => {
                for i in 0..L {
                    let v = (out[0][i] * sc + of).round();
                    q[0][i] = (if v >= p { v - p } else { v }) as u8;
                }
            }
            _ => {
                for i in 0..L {
                    q[c][i] = (out[c][i] * sc + of).round().clamp(0.0, e.top) as u8;
                }
            }
        }
    }
    q
}

#[multiversion::multiversion(targets = "simd")]
fn run_u8(src: &[u8], dst: &mut [u8], k: &Kernel, e: &Encode, bgr: bool) {
    each_block(src, dst, |s| {
        let mut f = [0.0f32; 3 * L];
        for j in 0..3 * L {
            f[j] = s[j] as f32 / 255.0;
        }
        let q = encode_lanes(&compute(k, &lanes(&f, bgr)), e);
        let mut d = [0u8; 3 * L];
        for i in 0..L {
            d[3 * i] = q[0][i];
            d[3 * i + 1] = q[1][i];
            d[3 * i + 2] = q[2][i];
        }
        d
    });
}

#[cfg(test)]
mod tests {
    use super::super::{drive, forward};
    use super::*;

    /// The scalar path, bypassing the fast one.
    fn slow(image: ImageView<'_>, conv: &Conversion) -> Image {
        let f = forward(conv).unwrap();
        let scale = match image {
            ImageView::U8(_) => conv.integer_scale(255.0).map(|s| (255.0, s)),
            _ => None,
        };
        drive(
            image,
            conv.order,
            3,
            &f,
            scale,
            matches!(conv.space, Space::Hsv),
        )
    }

    fn lattice(step: usize) -> (Array3<u8>, Array3<f32>) {
        // An 8-bit colour lattice plus greys, blacks and an odd tail.
        let k = 255 / step + 1;
        let n = k * k * k;
        let extra = [0u8, 255, 128, 7, 7, 7, 255];
        let a8 = Array3::from_shape_fn((1, n + extra.len(), 3), |(_, i, c)| {
            if i >= n {
                extra[i - n]
            } else {
                ((i / [1, k, k * k][c] % k) * step).min(255) as u8
            }
        });
        let mut af = a8.mapv(|v| v as f32 / 255.0);
        af[[0, 5, 0]] = -0.25;
        af[[0, 6, 2]] = 1.5;
        (a8, af)
    }

    fn conversions() -> Vec<Conversion> {
        let mut v = Vec::new();
        for space in ["hsv", "hsl", "ycbcr", "ycbcr-709"] {
            for preset in [Preset::Default, Preset::OpenCv, Preset::Skimage] {
                for order in [Order::Rgb, Order::Bgr] {
                    v.push(Conversion {
                        space: space.parse().unwrap(),
                        preset,
                        order,
                        encoding: None,
                    });
                }
            }
        }
        v
    }

    fn run(
        image: &ImageView<'_>,
        conv: &Conversion,
        f: fn(&ImageView<'_>, &Conversion, &Kernel, bool, usize, usize) -> Option<Image>,
    ) -> Option<Image> {
        let kernel = kernel_for(conv).unwrap().unwrap();
        let (h, w, _) = image.dim();
        f(image, conv, &kernel, conv.order == Order::Bgr, h, w)
    }

    #[test]
    fn portable_path_equals_the_scalar_path() {
        let (a8, af) = lattice(12);
        for conv in conversions() {
            let f = ImageView::F32(af.view());
            if let Some(out) = run(&f, &conv, portable) {
                assert_eq!(out, slow(f, &conv), "{conv:?} f32");
            }
            let u = ImageView::U8(a8.view());
            if let Some(out) = run(&u, &conv, portable) {
                assert_eq!(out, slow(u, &conv), "{conv:?} u8");
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_path_agrees_with_the_scalar_path() {
        if !crate::colour::avx2::available() {
            eprintln!("skipping: no AVX2 here");
            return;
        }
        simd_agrees(super::super::avx2::Level::Avx2, "AVX2");
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx512_path_agrees_with_the_scalar_path() {
        if !crate::colour::avx512::available() {
            eprintln!("skipping: no AVX-512 here");
            return;
        }
        simd_agrees(super::super::avx2::Level::Avx512, "AVX-512");
    }

    /// The vector XYZ / L*a*b* path against the scalar formulas, every
    /// preset, encoding and order, on a lattice with out-of-range values.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn lab_path_is_within_1e5_of_the_scalar_path() {
        if !crate::colour::avx512::available() {
            eprintln!("skipping: no AVX-512 here");
            return;
        }
        let (_, f) = lattice(5);
        let mut f = f;
        // Negative, above-one and tiny values.
        for (i, v) in f.iter_mut().enumerate().step_by(97) {
            *v = [-0.3, 1.7, 1e-6, -1e-6, 0.0404, 0.0405][i % 6];
        }
        for space in ["xyz", "lab"] {
            for preset in [Preset::Default, Preset::OpenCv, Preset::Skimage] {
                for encoding in [
                    None,
                    Some(super::super::Encoding::Linear),
                    Some(super::super::Encoding::Srgb),
                ] {
                    for order in [Order::Rgb, Order::Bgr] {
                        let conv = Conversion {
                            space: space.parse().unwrap(),
                            preset,
                            order,
                            encoding,
                        };
                        let img = ImageView::F32(f.view());
                        let (Some(Image::F32(fast)), Image::F32(want)) =
                            (convert(&img, &conv).unwrap(), slow(img, &conv))
                        else {
                            panic!("{conv:?}: no float output")
                        };
                        let mut worst = 0.0f32;
                        for (x, y) in fast.iter().zip(want.iter()) {
                            // Relative to the channel's scale (L: 100, XYZ: 1).
                            let scale = if space == "lab" { 100.0 } else { 1.0 };
                            let e = (x - y).abs() / y.abs().max(scale);
                            assert!(e.is_finite(), "{conv:?}: {x} vs {y}");
                            worst = worst.max(e);
                        }
                        assert!(worst < 1e-5, "{conv:?}: worst {worst}");
                        eprintln!("{space} {preset:?} {encoding:?}: worst {worst:.2e}");
                    }
                }
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    fn simd_agrees(at: super::super::avx2::Level, level: &str) {
        let f = |image: &ImageView<'_>, conv: &Conversion| {
            let kernel = kernel_for(conv).unwrap().unwrap();
            let (h, w, _) = image.dim();
            simd_convert(image, conv, &kernel, conv.order == Order::Bgr, (h, w), at)
        };
        // Every 8-bit colour (2^24 pixels) for the 8-bit kernels; a float
        // lattice of 2^21 pixels (25 MB: the streamed-store path).
        let (a8, _) = lattice(1);
        let (small8, smallf) = lattice(12);
        let (_, bigf) = lattice(2);
        for conv in conversions() {
            // Float: bit-identical.
            for img in [&smallf, &bigf] {
                let f32v = ImageView::F32(img.view());
                assert!(
                    f(&f32v, &conv).unwrap() == slow(f32v, &conv),
                    "{level} {conv:?} f32, {} pixels",
                    img.len() / 3
                );
            }
            let u = ImageView::U8(small8.view());
            let Some(Image::U8(fast)) = f(&u, &conv) else {
                continue;
            };
            // The small lattice in both orders: one level at most.
            let Image::U8(want) = slow(u, &conv) else {
                panic!("{conv:?}: no 8-bit output")
            };
            for (i, (x, y)) in fast.iter().zip(want.iter()).enumerate() {
                let d = (*x as i32 - *y as i32).abs();
                let hue_wrap =
                    i % 3 == 0 && matches!(conv.space, Space::Hsv | Space::Hsl) && d >= 179;
                assert!(
                    d <= 1 || hue_wrap,
                    "{level} {conv:?}: sample {i}: {x} vs {y}"
                );
            }
            if conv.order == Order::Bgr {
                continue;
            }
            // 8-bit: within one level, and only at rounding ties (the kernels work on
            // exact 0..255 values, the scalar path on v / 255).
            let u = ImageView::U8(a8.view());
            let (Some(Image::U8(fast)), Image::U8(want)) = (f(&u, &conv), slow(u, &conv)) else {
                panic!("{conv:?}: no 8-bit output")
            };
            let mut differ = 0usize;
            for (i, (x, y)) in fast.iter().zip(want.iter()).enumerate() {
                let d = (*x as i32 - *y as i32).abs();
                let hue_wrap =
                    i % 3 == 0 && matches!(conv.space, Space::Hsv | Space::Hsl) && d >= 179;
                assert!(
                    d <= 1 || hue_wrap,
                    "{level} {conv:?}: sample {i}: {x} vs {y}"
                );
                differ += usize::from(d != 0);
            }
            assert!(
                differ * 100 < fast.len(),
                "{level} {conv:?}: {differ} samples differ"
            );
            eprintln!(
                "{level} {:?} {:?} u8: {differ} of {} samples differ by one level",
                conv.space,
                conv.preset,
                fast.len()
            );
        }
    }
}
