//! The SIMD paths of the hot conversions on contiguous 8-bit, 16-bit and
//! float32 images (HSV, HSL, Y'CbCr, opponent, the greys, normalised rgb,
//! the sRGB decode and encode, XYZ and L*a*b*; the inverses of HSV, HSL,
//! Y'CbCr, opponent, XYZ, L*a*b* and the sRGB transfer), strided images through
//! them in slabs copied to a contiguous buffer: the kernel descriptions, the choice
//! of level (AVX-512, AVX2, or the portable lane-blocked path), the output
//! buffers and the parallel dispatch. The kernels themselves are in
//! `portable.rs`, `avx2.rs` and `avx512.rs`, which depend on this module
//! only, not on each other.
//!
//! Every float path but XYZ / L*a*b* and the float sRGB decode / encode
//! performs the scalar reference's operations ([`super::scalar`]) in the
//! same order, so its results are bit-identical to it (XYZ / L*a*b*:
//! within 1e-5, see [`LabKernel`]; the sRGB transfer within 1e-6). 8-bit
//! input with float output (opponent, normalised rgb, scikit-image's float
//! forms), the greys and the 8-bit sRGB transfer read `v / 255` exactly as
//! the scalar path does and are bit-identical too; the other 8-bit kernels
//! work on 0..255 values (8-bit L*a*b* on the float kernel) and differ from
//! it by at most one level, at rounding ties. 16-bit input is read in
//! blocks as `v / 65535` exactly (or through a table of the scalar sRGB
//! decode / encode), run through the float kernels and, where the space has
//! a 16-bit form, encoded by the scalar path's rule: so bit-identical to the
//! scalar path, XYZ / L*a*b* within 1e-5 as for float input. The inverses
//! are bit-identical too, but for the vector sRGB encode that ends XYZ /
//! L*a*b* to sRGB (float within 1e-5, integer RGB one level apart at
//! rounding ties) and the float sRGB transfer (within 1e-6); the inverse
//! transfer of 8- and 16-bit samples is a table of the scalar values.
//!
//! The `unsafe` of the colour code is confined to these modules: calling a
//! `#[target_feature]` function after the CPU was checked at run time,
//! `Vec::set_len` after every element of an output was written, and the
//! huge-page hint on large outputs. Loads and stores go through `bytemuck`
//! casts of arrays.
#![allow(unsafe_code)]

/// Expands to the block loop over `$src` / `$dst` (blocks of `$n` samples,
/// the tail padded with zeros) with `$block` applied to each block, inline;
/// `$src => $n, $dst => $m`: blocks of `$n` input samples to `$m` outputs.
macro_rules! for_blocks {
    ($src:expr, $dst:expr, $n:expr, $zero:expr, |$s:ident| $block:expr) => {
        for_blocks!($src => $n, $dst => $n, $zero, |$s| $block)
    };
    ($src:expr => $n:expr, $dst:expr => $m:expr, $zero:expr, |$s:ident| $block:expr) => {{
        let mut sc = $src.chunks_exact($n);
        let mut dc = $dst.chunks_exact_mut($m);
        for (s, d) in (&mut sc).zip(&mut dc) {
            let Ok($s) = <&[_; $n]>::try_from(s) else {
                continue;
            };
            let out = $block;
            for (d, v) in d.iter_mut().zip(out) {
                d.write(v);
            }
        }
        let (s, d) = (sc.remainder(), dc.into_remainder());
        if !s.is_empty() {
            let mut padded = [$zero; $n];
            padded[..s.len()].copy_from_slice(s);
            let $s = &padded;
            let out = $block;
            for (d, v) in d.iter_mut().zip(out) {
                d.write(v);
            }
        }
    }};
}

/// Expands `$body` once per float-kernel variant with `$k` bound to a copy
/// of `$kernel` whose boolean choices are literals, so each expansion's loop
/// has its kernel's choices folded into constants. For the SIMD modules.
#[cfg(target_arch = "x86_64")]
macro_rules! per_f32_variant {
    ($kernel:expr, |$k:ident| $body:expr) => {{
        use super::F32Kernel as K;
        match *$kernel {
            K::Hsv {
                opencv: true,
                hue_scale,
            } => {
                let $k = K::Hsv {
                    opencv: true,
                    hue_scale,
                };
                $body
            }
            K::Hsv {
                opencv: false,
                hue_scale,
            } => {
                let $k = K::Hsv {
                    opencv: false,
                    hue_scale,
                };
                $body
            }
            K::Hsl {
                hls: true,
                hue_scale,
            } => {
                let $k = K::Hsl {
                    hls: true,
                    hue_scale,
                };
                $body
            }
            K::Hsl {
                hls: false,
                hue_scale,
            } => {
                let $k = K::Hsl {
                    hls: false,
                    hue_scale,
                };
                $body
            }
            K::Affine(a) => {
                let $k = K::Affine(a);
                $body
            }
        }
    }};
}

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
mod portable;

use super::scalar::{Affine, Grey, hue_period};
use super::{Conversion, Image, ImageView, ImageViewMut, Order, Preset, Space};
use crate::error::Result;
use ndarray::{Array3, ArrayView3, ArrayViewMut3, Axis};
use rayon::prelude::*;
use std::mem::MaybeUninit;

/// Pixels per parallel task of the x86 kernels.
#[cfg(target_arch = "x86_64")]
const TASK: usize = 16 * 2048;

#[derive(Debug, Clone, Copy)]
pub(super) enum Kernel {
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
pub(super) struct Encode {
    pub(super) top: f32,
    pub(super) scale: [f32; 3],
    pub(super) offset: [f32; 3],
    pub(super) hue_period: Option<f32>,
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
        Space::Opponent => Kernel::Affine(super::scalar::OPPONENT),
        _ => return Ok(None),
    }))
}

/// The XYZ / L*a*b* kernel for `conv` (float input, AVX-512 or AVX2).
#[cfg(target_arch = "x86_64")]
fn lab_kernel(conv: &Conversion) -> Option<LabKernel> {
    let lab = match conv.space {
        Space::Xyz => None,
        Space::Lab => Some((conv.white(), conv.lab_constants())),
        _ => return None,
    };
    (avx512::available() || avx2::available()).then_some(LabKernel {
        decode: conv.encoding() == super::Encoding::Srgb,
        xyz: super::scalar::XYZ_FROM_RGB,
        lab,
    })
}

/// The grey kernel for `conv` and the encoding of 8-bit input (`None`:
/// not grey, or no AVX2).
#[cfg(target_arch = "x86_64")]
fn grey_kernel(conv: &Conversion) -> Option<(GreyKernel, Option<f32>)> {
    let Space::Grey(kind) = conv.space else {
        return None;
    };
    let bgr = conv.order == Order::Bgr;
    let encode = match conv.integer_scale(255.0) {
        // The kernel's encoding is `round(x scale)` with a positive scale.
        Some((s, o)) if s[0] > 0.0 && o[0] == 0.0 => Some(s[0]),
        Some(_) => return None,
        None => None,
    };
    avx2::available().then_some((GreyKernel { kind, bgr }, encode))
}

/// `Some(encode)` for the sRGB transfer conversions (decode to linear RGB,
/// or encode from it).
#[cfg(target_arch = "x86_64")]
fn tone(conv: &Conversion) -> Option<bool> {
    match conv.space {
        Space::LinearRgb => Some(false),
        Space::Srgb => Some(true),
        _ => None,
    }
}

/// The samples of a contiguous image the sRGB transfer's and normalised
/// rgb's fast paths take.
#[cfg(target_arch = "x86_64")]
enum ToneSrc<'a> {
    U8(&'a [u8]),
    F32(&'a [f32]),
}

/// Contiguous 8-bit (by a table of the scalar values) or float (AVX2)
/// samples, if a fast path applies.
#[cfg(target_arch = "x86_64")]
fn tone_src<'a>(image: &'a ImageView<'_>) -> Option<ToneSrc<'a>> {
    match image {
        ImageView::U8(a) => a.as_slice().map(ToneSrc::U8),
        ImageView::F32(a) if avx2::available() => a.as_slice().map(ToneSrc::F32),
        _ => None,
    }
}

/// The sRGB decode or encode of `src` into every element of `dst` (its
/// length), channels in RGB order.
#[cfg(target_arch = "x86_64")]
fn tone_fill(src: &ToneSrc<'_>, dst: &mut [MaybeUninit<f32>], encode: bool, bgr: bool) {
    match *src {
        ToneSrc::U8(src) => {
            let f = if encode {
                crate::colour::scalar::srgb_encode
            } else {
                crate::colour::scalar::srgb_decode
            };
            let table: [f32; 256] = std::array::from_fn(|v| f(v as f32 / 255.0));
            dst.par_chunks_mut(3 * TASK)
                .zip(src.par_chunks(3 * TASK))
                .for_each(|(d, s)| {
                    for (d, s) in d.chunks_exact_mut(3).zip(s.chunks_exact(3)) {
                        let p = [s[0], s[1], s[2]].map(|v| table[usize::from(v)]);
                        let p = if bgr { [p[2], p[1], p[0]] } else { p };
                        for (d, v) in d.iter_mut().zip(p) {
                            d.write(v);
                        }
                    }
                });
        }
        ToneSrc::F32(src) => {
            dst.par_chunks_mut(3 * TASK)
                .zip(src.par_chunks(3 * TASK))
                // SAFETY: `tone_src` checked `avx2::available()`.
                .for_each(|(d, s)| unsafe { avx2::task_tone(s, d, encode, bgr) });
        }
    }
}

/// Normalised rgb of `src` into every element of `dst` (call only when
/// `avx2::available()`).
#[cfg(target_arch = "x86_64")]
fn normalised_fill(src: &ToneSrc<'_>, dst: &mut [MaybeUninit<f32>], bgr: bool) {
    match *src {
        ToneSrc::U8(src) => dst
            .par_chunks_mut(3 * TASK)
            .zip(src.par_chunks(3 * TASK))
            // SAFETY: the caller checked `avx2::available()`.
            .for_each(|(d, s)| unsafe { avx2::task_normalised_u8(s, d, bgr) }),
        ToneSrc::F32(src) => dst
            .par_chunks_mut(3 * TASK)
            .zip(src.par_chunks(3 * TASK))
            // SAFETY: as above.
            .for_each(|(d, s)| unsafe { avx2::task_normalised(s, d, bgr) }),
    }
}

/// The float step of the 16-bit path: one of the float path's kernels,
/// run on a block of samples already read by a [`Unit16`].
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy)]
enum FloatStep {
    Kernel(F32Kernel, Level),
    Lab(LabKernel),
    Grey(GreyKernel),
    Normalised,
    /// The samples as read (the sRGB transfer, read by a table).
    Identity,
}

/// How the 16-bit path reads a sample: `v / 65535` (the scalar path's
/// value), or a table of the scalar path's sRGB decode or encode of it
/// (exact, and cheaper than the kernel's powers).
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy)]
enum Unit16 {
    Scaled,
    Table(&'static [f32; 65536]),
}

/// The scalar sRGB decode (or encode) of `v / 65535` for every 16-bit `v`,
/// made once per process (256 KB each).
#[cfg(target_arch = "x86_64")]
fn transfer16(encode: bool) -> &'static [f32; 65536] {
    use std::sync::OnceLock;
    static TABLES: [OnceLock<Box<[f32; 65536]>>; 2] = [OnceLock::new(), OnceLock::new()];
    TABLES[usize::from(encode)].get_or_init(|| {
        let f = if encode {
            crate::colour::scalar::srgb_encode
        } else {
            crate::colour::scalar::srgb_decode
        };
        let v: Vec<f32> = (0..=u16::MAX).map(|v| f(f32::from(v) / 65535.0)).collect();
        v.into_boxed_slice()
            .try_into()
            .unwrap_or_else(|_| unreachable!("65536 values"))
    })
}

#[cfg(target_arch = "x86_64")]
impl Unit16 {
    /// `src` read into `dst` (its length).
    fn read(&self, src: &[u16], dst: &mut [f32]) {
        match self {
            // SAFETY: a `Unit16` is made only after AVX2 was checked.
            Unit16::Scaled => unsafe { avx2::task_unit16(src, as_uninit(dst)) },
            Unit16::Table(t) => {
                for (d, &v) in dst.iter_mut().zip(src) {
                    *d = t[usize::from(v)];
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
impl FloatStep {
    /// The reading and the step for `conv` (`None`: no float kernel, or no
    /// AVX2).
    fn for_conv(conv: &Conversion) -> Result<Option<(Unit16, FloatStep)>> {
        if !avx2::available() {
            return Ok(None);
        }
        let scaled = |step| Ok(Some((Unit16::Scaled, step)));
        if conv.space == Space::NormalisedRgb {
            scaled(FloatStep::Normalised)
        } else if let Some(encode) = tone(conv) {
            Ok(Some((
                Unit16::Table(transfer16(encode)),
                FloatStep::Identity,
            )))
        } else if let Some((k, _)) = grey_kernel(conv) {
            scaled(FloatStep::Grey(k))
        } else if let Some(k) = lab_kernel(conv) {
            // The sRGB decode, if any, by the table (as for 8-bit input).
            let unit = match k.decode {
                true => Unit16::Table(transfer16(false)),
                false => Unit16::Scaled,
            };
            let k = LabKernel { decode: false, ..k };
            Ok(Some((unit, FloatStep::Lab(k))))
        } else if let Some(k) = kernel_for(conv)? {
            scaled(FloatStep::Kernel(f32_kernel(&k), Level::best()))
        } else {
            Ok(None)
        }
    }

    fn channels(&self) -> usize {
        match self {
            FloatStep::Grey(_) => 1,
            _ => 3,
        }
    }

    /// Runs the step on `src` (RGB samples) into `dst` (`channels()` per
    /// pixel).
    ///
    /// # Safety
    /// Only as made by [`FloatStep::for_conv`] on this CPU (it checked the
    /// features).
    unsafe fn run(&self, src: &[f32], dst: &mut [MaybeUninit<f32>], bgr: bool) {
        // SAFETY (all arms): `for_conv` checked AVX2, `Level::best()` and
        // `lab_kernel` the wider level's features.
        unsafe {
            match *self {
                FloatStep::Kernel(k, Level::Avx2) => avx2::task_f32(src, dst, &k, bgr),
                FloatStep::Kernel(k, Level::Avx512) => avx512::task_f32(src, dst, &k, bgr, false),
                FloatStep::Lab(k) if avx512::available() => {
                    avx512::task_lab(src, dst, &k, bgr, false)
                }
                FloatStep::Lab(k) => avx2::task_lab(src, dst, &k, bgr),
                FloatStep::Grey(k) => avx2::task_grey_f32(src, dst, &k),
                FloatStep::Normalised => avx2::task_normalised(src, dst, bgr),
                FloatStep::Identity => {
                    for (d, s) in dst.chunks_exact_mut(3).zip(src.chunks_exact(3)) {
                        let p = if bgr {
                            [s[2], s[1], s[0]]
                        } else {
                            [s[0], s[1], s[2]]
                        };
                        for (d, v) in d.iter_mut().zip(p) {
                            d.write(v);
                        }
                    }
                }
            }
        }
    }
}

/// Pixels per block of the 16-bit path's float buffers (two of 12 KB on
/// each thread's stack).
#[cfg(target_arch = "x86_64")]
const BLOCK16: usize = 1024;

/// A 16-bit encoding: scale and offset, and whether channel 0 is a hue.
#[cfg(target_arch = "x86_64")]
type Encode16 = (([f32; 3], [f32; 3]), bool);

/// The 16-bit encoding of `conv` (`None`: float output). `Err(())`: a hue
/// period the encoder does not do, 65536 being the only one of 16-bit
/// output (the scalar path then).
#[cfg(target_arch = "x86_64")]
fn encode16(conv: &Conversion) -> std::result::Result<Option<Encode16>, ()> {
    let Some((s, o)) = conv.integer_scale(65535.0) else {
        return Ok(None);
    };
    let hue = matches!(conv.space, Space::Hsv | Space::Hsl);
    if hue && hue_period(s[0], 65535.0) != 65536.0 {
        return Err(());
    }
    Ok(Some(((s, o), hue)))
}

/// 16-bit RGB `src` through `step` into every element of `dst` (float
/// output, `step.channels()` per pixel): each block read as `v / 65535`
/// (the scalar path's values), then the float kernel.
#[cfg(target_arch = "x86_64")]
fn fill_u16_f32(
    src: &[u16],
    dst: &mut [MaybeUninit<f32>],
    (unit16, step): &(Unit16, FloatStep),
    bgr: bool,
) {
    let c = step.channels();
    dst.par_chunks_mut(c * TASK)
        .zip(src.par_chunks(3 * TASK))
        .for_each(|(d, s)| {
            let mut unit = [0.0f32; 3 * BLOCK16];
            for (d, s) in d.chunks_mut(c * BLOCK16).zip(s.chunks(3 * BLOCK16)) {
                let u = &mut unit[..s.len()];
                unit16.read(s, u);
                // SAFETY: `step` exists, so AVX2 was checked.
                unsafe { step.run(u, d, bgr) };
            }
        });
}

/// As [`fill_u16_f32`] to 16-bit output, the float results encoded as the
/// scalar path does.
#[cfg(target_arch = "x86_64")]
fn fill_u16(
    src: &[u16],
    dst: &mut [MaybeUninit<u16>],
    (unit16, step): &(Unit16, FloatStep),
    bgr: bool,
    (enc, hue): Encode16,
) {
    let c = step.channels();
    dst.par_chunks_mut(c * TASK)
        .zip(src.par_chunks(3 * TASK))
        .for_each(|(d, s)| {
            let (mut unit, mut out) = ([0.0f32; 3 * BLOCK16], [0.0f32; 3 * BLOCK16]);
            for (d, s) in d.chunks_mut(c * BLOCK16).zip(s.chunks(3 * BLOCK16)) {
                let (u, o) = (&mut unit[..s.len()], &mut out[..d.len()]);
                unit16.read(s, u);
                // SAFETY: `step` exists, so AVX2 was checked.
                unsafe {
                    step.run(u, as_uninit(o), bgr);
                    avx2::task_encode16(o, d, c, enc, hue);
                }
            }
        });
}

/// 16-bit contiguous `image` through the float kernels (`None`: not
/// 16-bit, not contiguous, or no kernel).
#[cfg(target_arch = "x86_64")]
fn convert_u16(image: &ImageView<'_>, conv: &Conversion) -> Result<Option<Image>> {
    let Some(U16Plan {
        src,
        step,
        enc,
        h,
        w,
    }) = U16Plan::new(image, conv)?
    else {
        return Ok(None);
    };
    let (c, bgr) = (step.1.channels(), conv.order == Order::Bgr);
    fn shaped_c<T>(v: Vec<T>, h: usize, w: usize, c: usize) -> Array3<T> {
        Array3::from_shape_vec((h, w, c), v).unwrap_or_else(|_| unreachable!("length is h * w * c"))
    }
    let n = h * w * c;
    Ok(Some(match enc {
        Some(e) => Image::U16(shaped_c(
            filled(n, |d| fill_u16(src, d, &step, bgr, e)),
            h,
            w,
            c,
        )),
        None => Image::F32(shaped_c(
            filled(n, |d| fill_u16_f32(src, d, &step, bgr)),
            h,
            w,
            c,
        )),
    }))
}

/// What both 16-bit entry points need: the samples, the reading and the
/// step, the encoding (`None`: float output) and the size.
#[cfg(target_arch = "x86_64")]
struct U16Plan<'a> {
    src: &'a [u16],
    step: (Unit16, FloatStep),
    enc: Option<Encode16>,
    h: usize,
    w: usize,
}

#[cfg(target_arch = "x86_64")]
impl<'a> U16Plan<'a> {
    /// `None`: not 16-bit, not contiguous, or no kernel.
    fn new(image: &'a ImageView<'_>, conv: &Conversion) -> Result<Option<Self>> {
        let ImageView::U16(a) = image else {
            return Ok(None);
        };
        let (Some(src), Some(step), Ok(enc)) =
            (a.as_slice(), FloatStep::for_conv(conv)?, encode16(conv))
        else {
            return Ok(None);
        };
        let (h, w, _) = a.dim();
        Ok(Some(U16Plan {
            src,
            step,
            enc,
            h,
            w,
        }))
    }
}

/// As [`convert_u16`] into `out` (`None`: no 16-bit fast path; `Some(false)`:
/// one, but `out` is not contiguous or not of the shape and type it gives).
#[cfg(target_arch = "x86_64")]
fn convert_u16_into(
    image: &ImageView<'_>,
    conv: &Conversion,
    out: &mut ImageViewMut<'_>,
) -> Result<Option<bool>> {
    let Some(U16Plan {
        src,
        step,
        enc,
        h,
        w,
    }) = U16Plan::new(image, conv)?
    else {
        return Ok(None);
    };
    if out.dim() != (h, w, step.1.channels()) {
        return Ok(Some(false));
    }
    let bgr = conv.order == Order::Bgr;
    Ok(Some(match (out, enc) {
        (ImageViewMut::U16(o), Some(e)) => o.as_slice_mut().is_some_and(|d| {
            fill_u16(src, as_uninit(d), &step, bgr, e);
            true
        }),
        (ImageViewMut::F32(o), None) => o.as_slice_mut().is_some_and(|d| {
            fill_u16_f32(src, as_uninit(d), &step, bgr);
            true
        }),
        _ => false,
    }))
}

/// `Some` when a fast path applies.
pub(super) fn convert(image: &ImageView<'_>, conv: &Conversion) -> Result<Option<Image>> {
    #[cfg(target_arch = "x86_64")]
    if let Some(out) = convert_u16(image, conv)? {
        return Ok(Some(out));
    }
    let bgr = conv.order == Order::Bgr;
    let (h, w, _) = image.dim();
    #[cfg(target_arch = "x86_64")]
    if conv.space == Space::NormalisedRgb
        && avx2::available()
        && let Some(src) = tone_src(image)
    {
        let out = filled(h * w * 3, |d| normalised_fill(&src, d, bgr));
        return Ok(Some(Image::F32(shaped(out, h, w))));
    }
    #[cfg(target_arch = "x86_64")]
    if let (Some(encode), Some(src)) = (tone(conv), tone_src(image)) {
        let out = filled(h * w * 3, |d| tone_fill(&src, d, encode, bgr));
        return Ok(Some(Image::F32(shaped(out, h, w))));
    }
    #[cfg(target_arch = "x86_64")]
    if let Some((k, encode)) = grey_kernel(conv) {
        return Ok(run_grey(image, &k, encode));
    }
    #[cfg(target_arch = "x86_64")]
    if let (ImageView::F32(a), Some(k)) = (image, lab_kernel(conv))
        && let Some(src) = a.as_slice()
    {
        let out = run_lab(src, &k, bgr);
        return Ok(Some(Image::F32(shaped(out, h, w))));
    }
    #[cfg(target_arch = "x86_64")]
    if let (ImageView::U8(a), Some(k)) = (image, lab_kernel(conv))
        && avx2::available()
        && let Some(src) = a.as_slice()
    {
        let out = match conv.integer_scale(255.0) {
            Some(e) => Image::U8(shaped(
                filled(src.len(), |d| fill_lab_u8(src, d, &k, bgr, e)),
                h,
                w,
            )),
            None => Image::F32(shaped(
                filled(src.len(), |d| fill_lab_u8_f32(src, d, &k, bgr)),
                h,
                w,
            )),
        };
        return Ok(Some(out));
    }
    let Some(kernel) = kernel_for(conv)? else {
        return Ok(None);
    };
    #[cfg(target_arch = "x86_64")]
    if avx2::available()
        && let Some(out) = simd_convert(image, conv, &kernel, bgr, (h, w), Level::best())
    {
        return Ok(Some(out));
    }
    Ok(portable::portable(image, conv, &kernel, bgr, h, w))
}

/// `true` when a fast path wrote `out`: both contiguous, of one shape, and
/// `out` of the element type [`convert`] would return.
pub(super) fn convert_into(
    image: &ImageView<'_>,
    conv: &Conversion,
    out: &mut ImageViewMut<'_>,
) -> Result<bool> {
    #[cfg(target_arch = "x86_64")]
    if let Some(written) = convert_u16_into(image, conv, out)? {
        return Ok(written);
    }
    #[cfg(target_arch = "x86_64")]
    if let Some((k, encode)) = grey_kernel(conv) {
        let (h, w, _) = image.dim();
        return Ok(out.dim() == (h, w, 1) && run_grey_into(image, out, &k, encode));
    }
    if image.dim() != out.dim() {
        return Ok(false);
    }
    let bgr = conv.order == Order::Bgr;
    #[cfg(target_arch = "x86_64")]
    if let (Space::NormalisedRgb, true, Some(src), ImageViewMut::F32(o)) =
        (conv.space, avx2::available(), tone_src(image), &mut *out)
    {
        let Some(dst) = o.as_slice_mut() else {
            return Ok(false);
        };
        normalised_fill(&src, as_uninit(dst), bgr);
        return Ok(true);
    }
    #[cfg(target_arch = "x86_64")]
    if let (Some(encode), Some(src), ImageViewMut::F32(o)) =
        (tone(conv), tone_src(image), &mut *out)
    {
        let Some(dst) = o.as_slice_mut() else {
            return Ok(false);
        };
        tone_fill(&src, as_uninit(dst), encode, bgr);
        return Ok(true);
    }
    #[cfg(target_arch = "x86_64")]
    if let (ImageView::F32(a), ImageViewMut::F32(o), Some(k)) = (image, &mut *out, lab_kernel(conv))
        && let (Some(src), Some(dst)) = (a.as_slice(), o.as_slice_mut())
    {
        run_lab_into(src, dst, &k, bgr);
        return Ok(true);
    }
    #[cfg(target_arch = "x86_64")]
    if let (ImageView::U8(a), Some(k)) = (image, lab_kernel(conv))
        && avx2::available()
        && let Some(src) = a.as_slice()
    {
        match (&mut *out, conv.integer_scale(255.0)) {
            (ImageViewMut::U8(o), Some(e)) => {
                let Some(dst) = o.as_slice_mut() else {
                    return Ok(false);
                };
                fill_lab_u8(src, as_uninit(dst), &k, bgr, e);
            }
            (ImageViewMut::F32(o), None) => {
                let Some(dst) = o.as_slice_mut() else {
                    return Ok(false);
                };
                fill_lab_u8_f32(src, as_uninit(dst), &k, bgr);
            }
            _ => return Ok(false),
        }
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
            if avx2::available() {
                let level = Level::best();
                run_f32_into(src, dst, &f32_kernel(&kernel), bgr, level);
                return Ok(true);
            }
            portable::portable_f32(src, dst, &kernel, bgr)
        }
        (ImageView::U8(a), ImageViewMut::U8(o)) => {
            let (Some(src), Some(dst)) = (a.as_slice(), o.as_slice_mut()) else {
                return Ok(false);
            };
            #[cfg(target_arch = "x86_64")]
            if avx2::available()
                && let Some(k) = u8_kernel(conv, &kernel)
            {
                let level = Level::best();
                run_u8_into(src, dst, &k, bgr, level);
                return Ok(true);
            }
            portable::portable_u8(src, dst, conv, &kernel, bgr)
        }
        #[cfg(target_arch = "x86_64")]
        (ImageView::U8(a), ImageViewMut::F32(o)) if avx2::available() => {
            let (Some(src), Some(dst)) = (a.as_slice(), o.as_slice_mut()) else {
                return Ok(false);
            };
            if conv.integer_scale(255.0).is_some() {
                return Ok(false);
            }
            fill_u8_f32(src, as_uninit(dst), &f32_kernel(&kernel), bgr);
            Some(())
        }
        _ => None,
    };
    Ok(written.is_some())
}

/// The inverse step of [`convert_back`]'s fast path (float in, float RGB
/// out in the output order).
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy)]
enum InverseStep {
    Hue(avx2::HueInverse),
    /// The inverse transform, its rows in the output order.
    Affine(Affine),
    /// The sRGB transfer (`true`: encode).
    Tone(bool),
    /// XYZ or L*a*b* to RGB, the matrix's rows in the output order.
    Lab(avx2::LabInverse),
}

#[cfg(target_arch = "x86_64")]
impl InverseStep {
    /// The step for `conv` (`None`: no inverse kernel, or no AVX2; the
    /// sRGB transfer for float input only, integer input taking
    /// [`tone_back_int`]'s tables).
    fn for_conv(conv: &Conversion, float_input: bool) -> Result<Option<InverseStep>> {
        if !avx2::available() {
            return Ok(None);
        }
        let hue_scale = if conv.preset == Preset::Skimage {
            360.0
        } else {
            1.0
        };
        // Output B G R: the rows of R and B swapped (each output channel
        // computed by the same operations).
        let rows = |mut a: Affine| {
            if conv.order == Order::Bgr {
                a.m.swap(0, 2);
                a.offset.swap(0, 2);
            }
            a
        };
        Ok(Some(match conv.space {
            Space::Hsv => InverseStep::Hue(avx2::HueInverse {
                hsl: false,
                hls: false,
                hue_scale,
            }),
            Space::Hsl => InverseStep::Hue(avx2::HueInverse {
                hsl: true,
                hls: conv.preset == Preset::OpenCv,
                hue_scale,
            }),
            Space::YCbCr { .. } => InverseStep::Affine(rows(conv.ycbcr_affine()?.inverse())),
            Space::Opponent => InverseStep::Affine(rows(super::scalar::OPPONENT.inverse())),
            Space::LinearRgb if float_input => InverseStep::Tone(true),
            Space::Srgb if float_input => InverseStep::Tone(false),
            Space::Xyz | Space::Lab => InverseStep::Lab(avx2::LabInverse {
                lab: (conv.space == Space::Lab).then(|| (conv.white(), conv.lab_constants())),
                rgb: rows(super::scalar::XYZ_FROM_RGB.inverse()),
                encode: conv.encoding() == super::Encoding::Srgb,
            }),
            _ => return Ok(None),
        }))
    }

    /// # Safety
    /// Only as made by [`InverseStep::for_conv`] on this CPU.
    unsafe fn run(&self, src: &[f32], dst: &mut [MaybeUninit<f32>], bgr: bool) {
        // SAFETY (all arms): `for_conv` checked AVX2.
        unsafe {
            match self {
                InverseStep::Hue(k) => avx2::task_hue_inverse(src, dst, k, bgr),
                InverseStep::Affine(a) => avx2::task_f32(src, dst, &F32Kernel::Affine(*a), false),
                InverseStep::Tone(encode) => avx2::task_tone(src, dst, *encode, bgr),
                InverseStep::Lab(k) => avx2::task_lab_inverse(src, dst, k),
            }
        }
    }
}

/// The inverse conversion of a contiguous image on the vector kernels
/// (`None`: no fast path): the scalar path's operations (integer input
/// read as `(v - offset) / scale`, or `v / top`; integer output
/// `(x top).round()` clamped), so its values bit for bit, but for the
/// vector sRGB transfer: the float inverse of `linear` / `srgb` within
/// 1e-6 as forward, XYZ / L*a*b* to sRGB within 1e-5 (integer RGB one
/// level apart at rounding ties).
pub(super) fn convert_back(image: &ImageView<'_>, conv: &Conversion) -> Result<Option<Image>> {
    #[cfg(target_arch = "x86_64")]
    {
        if let Some(out) = tone_back_int(image, conv) {
            return Ok(Some(out));
        }
        let float = matches!(image, ImageView::F32(_));
        let Some(step) = InverseStep::for_conv(conv, float)? else {
            return Ok(None);
        };
        let bgr = conv.order == Order::Bgr;
        let (h, w, _) = image.dim();
        let n = h * w * 3;
        let decode = |t: f32| conv.integer_scale(t).unwrap_or(([t; 3], [0.0; 3]));
        Ok(match image {
            ImageView::F32(a) => a.as_slice().map(|src| {
                let out = filled(n, |d| {
                    d.par_chunks_mut(3 * TASK)
                        .zip(src.par_chunks(3 * TASK))
                        // SAFETY: `step` exists.
                        .for_each(|(d, s)| unsafe { step.run(s, d, bgr) })
                });
                Image::F32(shaped(out, h, w))
            }),
            ImageView::U8(a) => a.as_slice().map(|src| {
                let out = filled(n, |d| {
                    // SAFETY: `step` exists, so AVX2 was checked.
                    back_int(src, d, &step, bgr, decode(255.0), |o, d| unsafe {
                        avx2::task_encode8(o, d)
                    })
                });
                Image::U8(shaped(out, h, w))
            }),
            ImageView::U16(a) => a.as_slice().map(|src| {
                let out = filled(n, |d| {
                    // SAFETY: as above. `x 65535 + 0` is `x 65535` but for the
                    // sign of a zero, which the encoding drops.
                    back_int(src, d, &step, bgr, decode(65535.0), |o, d| unsafe {
                        avx2::task_encode16(o, d, 3, ([65535.0; 3], [0.0; 3]), false)
                    })
                });
                Image::U16(shaped(out, h, w))
            }),
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (image, conv);
        Ok(None)
    }
}

/// The inverse of `linear` or `srgb` (the sRGB encode or decode) on
/// contiguous 8- or 16-bit samples (`None`: another space, float or
/// strided input). Each output sample is a function of one input sample,
/// so it is looked up in a table of the scalar path's value for each of
/// the 256 or 65536 (`v / top`, the transfer, `(x top).round()` clamped):
/// bit-identical, and no vector code.
#[cfg(target_arch = "x86_64")]
fn tone_back_int(image: &ImageView<'_>, conv: &Conversion) -> Option<Image> {
    use super::scalar::{srgb_decode, srgb_encode};
    let f: fn(f32) -> f32 = match conv.space {
        Space::LinearRgb => srgb_encode,
        Space::Srgb => srgb_decode,
        _ => return None,
    };
    let bgr = conv.order == Order::Bgr;
    let (h, w, _) = image.dim();
    match image {
        ImageView::U8(a) => {
            let src = a.as_slice()?;
            let table: [u8; 256] = std::array::from_fn(|v| {
                (f(v as f32 / 255.0) * 255.0).round().clamp(0.0, 255.0) as u8
            });
            Some(Image::U8(shaped(looked_up(src, &table, bgr), h, w)))
        }
        ImageView::U16(a) => {
            let src = a.as_slice()?;
            // The scalar transfer of every `v / 65535`, made once per process.
            let unit = transfer16(conv.space == Space::LinearRgb);
            let table: Vec<u16> = unit
                .iter()
                .map(|x| (x * 65535.0).round().clamp(0.0, 65535.0) as u16)
                .collect();
            Some(Image::U16(shaped(looked_up(src, &table, bgr), h, w)))
        }
        ImageView::F32(_) => None,
    }
}

/// Interleaved RGB `src` mapped sample by sample through `table` (`bgr`:
/// each pixel's first and last samples swapped, as the scalar path swaps
/// its output).
#[cfg(target_arch = "x86_64")]
fn looked_up<T: Copy + Send + Sync + Into<usize>>(src: &[T], table: &[T], bgr: bool) -> Vec<T> {
    filled(src.len(), |d| {
        d.par_chunks_mut(3 * TASK)
            .zip(src.par_chunks(3 * TASK))
            .for_each(|(d, s)| {
                for (d, s) in d.chunks_exact_mut(3).zip(s.chunks_exact(3)) {
                    let [a, b, c] = [s[0], s[1], s[2]].map(|v| table[v.into()]);
                    let px = if bgr { [c, b, a] } else { [a, b, c] };
                    for (d, v) in d.iter_mut().zip(px) {
                        d.write(v);
                    }
                }
            })
    })
}

/// [`convert_back`] of a strided (not contiguous) image: a contiguous copy
/// on the fast path, when one-pixel probe shows it has one (`None`:
/// contiguous, empty, or no fast path). The copy costs a fraction of the
/// per-pixel path, and the results are those of the copy, bit for bit.
pub(super) fn convert_back_strided(
    image: &ImageView<'_>,
    conv: &Conversion,
) -> Result<Option<Image>> {
    fn copied<T: Copy>(
        a: &ArrayView3<'_, T>,
        wrap: for<'x> fn(ArrayView3<'x, T>) -> ImageView<'x>,
        conv: &Conversion,
    ) -> Result<Option<Image>> {
        let (h, w, _) = a.dim();
        if a.as_slice().is_some() || h == 0 || w == 0 {
            return Ok(None);
        }
        if convert_back(&wrap(first_pixel(a).view()), conv)?.is_none() {
            return Ok(None);
        }
        let mut buf: Vec<T> = Vec::with_capacity(a.len());
        gather_rows(a, &mut buf);
        let copy = ArrayView3::from_shape(a.dim(), &buf[..])
            .unwrap_or_else(|_| unreachable!("the image's own shape"));
        convert_back(&wrap(copy), conv)
    }
    match image {
        ImageView::U8(a) => copied(a, |v| ImageView::U8(v), conv),
        ImageView::U16(a) => copied(a, |v| ImageView::U16(v), conv),
        ImageView::F32(a) => copied(a, |v| ImageView::F32(v), conv),
    }
}

/// Integer `src` through `step` into `dst`, in blocks: the float form, the
/// inverse, then `encode`.
#[cfg(target_arch = "x86_64")]
fn back_int<T: Copy + Default + Into<f32> + Sync, O: Send>(
    src: &[T],
    dst: &mut [MaybeUninit<O>],
    step: &InverseStep,
    bgr: bool,
    decode: ([f32; 3], [f32; 3]),
    encode: impl Fn(&[f32], &mut [MaybeUninit<O>]) + Sync,
) {
    dst.par_chunks_mut(3 * TASK)
        .zip(src.par_chunks(3 * TASK))
        .for_each(|(d, s)| {
            let (mut unit, mut out) = ([0.0f32; 3 * BLOCK16], [0.0f32; 3 * BLOCK16]);
            for (d, s) in d.chunks_mut(3 * BLOCK16).zip(s.chunks(3 * BLOCK16)) {
                let (u, o) = (&mut unit[..s.len()], &mut out[..s.len()]);
                // SAFETY: `step` exists, so AVX2 was checked.
                unsafe {
                    avx2::task_int_to_float(s, as_uninit(u), decode);
                    step.run(u, as_uninit(o), bgr);
                }
                encode(o, d);
            }
        });
}

/// A strided (not contiguous) image on the fast paths: slabs of rows, each
/// copied into a contiguous buffer and converted into its rows of a new
/// contiguous output (`None`: contiguous, empty, or no fast path for this
/// conversion).
pub(super) fn convert_strided(image: &ImageView<'_>, conv: &Conversion) -> Result<Option<Image>> {
    match image {
        ImageView::U8(a) => strided(a, |v| ImageView::U8(v), conv),
        ImageView::U16(a) => strided(a, |v| ImageView::U16(v), conv),
        ImageView::F32(a) => strided(a, |v| ImageView::F32(v), conv),
    }
}

/// The first pixel of `a` as a contiguous `(1, 1, c)` image: the strided
/// paths' probe (`as_standard_layout`: `to_owned` would keep a reversed
/// stride).
fn first_pixel<T: Copy>(a: &ArrayView3<'_, T>) -> Array3<T> {
    a.slice(ndarray::s![..1, ..1, ..])
        .as_standard_layout()
        .into_owned()
}

/// `a`'s samples appended to `buf` in row-major order, rows of contiguous
/// pixels (a crop) copied as slices.
fn gather_rows<T: Copy>(a: &ArrayView3<'_, T>, buf: &mut Vec<T>) {
    for row in a.outer_iter() {
        match row.as_slice() {
            Some(r) => buf.extend_from_slice(r),
            None => buf.extend(row.iter().copied()),
        }
    }
}

/// Pixels per slab of [`convert_strided`] (about one kernel task).
const SLAB: usize = 32 * 1024;

fn strided<T: Copy + Send + Sync>(
    a: &ArrayView3<'_, T>,
    wrap: for<'x> fn(ArrayView3<'x, T>) -> ImageView<'x>,
    conv: &Conversion,
) -> Result<Option<Image>> {
    let (h, w, _) = a.dim();
    if a.as_slice().is_some() || h == 0 || w == 0 {
        return Ok(None);
    }
    // The output's type and channels: the fast path's on one pixel.
    let Some(probe) = convert(&wrap(first_pixel(a).view()), conv)? else {
        return Ok(None);
    };
    let slabs = Slabs {
        src: a,
        wrap,
        conv,
        rows: (SLAB / w).clamp(1, h),
        channels: probe.dim().2,
    };
    Ok(match probe {
        Image::U8(_) => slabs.run(|v| ImageViewMut::U8(v))?.map(Image::U8),
        Image::U16(_) => slabs.run(|v| ImageViewMut::U16(v))?.map(Image::U16),
        Image::F32(_) => slabs.run(|v| ImageViewMut::F32(v))?.map(Image::F32),
    })
}

/// The strided path's work: `src` in slabs of `rows` rows.
struct Slabs<'a, 'v, T> {
    src: &'a ArrayView3<'v, T>,
    wrap: for<'x> fn(ArrayView3<'x, T>) -> ImageView<'x>,
    conv: &'a Conversion,
    rows: usize,
    channels: usize,
}

impl<T: Copy + Send + Sync> Slabs<'_, '_, T> {
    /// A new `(h, w, channels)` output of `O`, each slab copied into a
    /// contiguous buffer and converted into its rows (`None`: a slab had no
    /// fast path, which the probe rules out; the scalar path then).
    fn run<O: Copy + Default + Send + Sync>(
        &self,
        out: for<'x> fn(ArrayViewMut3<'x, O>) -> ImageViewMut<'x>,
    ) -> Result<Option<Array3<O>>> {
        let (h, w, _) = self.src.dim();
        let c = self.channels;
        let len = h * w * c;
        #[cfg(target_arch = "x86_64")]
        let mut v: Vec<O> = output(len);
        #[cfg(not(target_arch = "x86_64"))]
        let mut v: Vec<O> = Vec::with_capacity(len);
        let all = v.spare_capacity_mut()[..len]
            .par_chunks_mut(self.rows * w * c)
            .zip(
                self.src
                    .axis_chunks_iter(Axis(0), self.rows)
                    .into_par_iter(),
            )
            .map_init(Vec::new, |buf: &mut Vec<T>, (d, s)| {
                buf.clear();
                gather_rows(&s, buf);
                let src = ArrayView3::from_shape(s.dim(), &buf[..])
                    .unwrap_or_else(|_| unreachable!("the slab's own shape"));
                // The slab's rows of the output, initialised first (in
                // cache: the conversion then writes them again).
                for x in d.iter_mut() {
                    x.write(O::default());
                }
                // SAFETY: every element of `d` was written just above.
                let d = unsafe { &mut *(d as *mut [MaybeUninit<O>] as *mut [O]) };
                let dst = ArrayViewMut3::from_shape((s.dim().0, w, c), d)
                    .unwrap_or_else(|_| unreachable!("rows * w * c elements"));
                convert_into(&(self.wrap)(src), self.conv, &mut out(dst))
            })
            .try_reduce(|| true, |x, y| Ok(x && y))?;
        if !all {
            return Ok(None);
        }
        // SAFETY: every slab ran (none failed), and each initialised its
        // chunk; the chunks cover the first `len` elements.
        unsafe { v.set_len(len) };
        Ok(Some(
            Array3::from_shape_vec((h, w, c), v).unwrap_or_else(|_| unreachable!("h * w * c")),
        ))
    }
}

/// The SIMD form of a float kernel.
#[cfg(target_arch = "x86_64")]
fn f32_kernel(kernel: &Kernel) -> F32Kernel {
    match *kernel {
        Kernel::Hsv { opencv, hue_scale } => F32Kernel::Hsv { opencv, hue_scale },
        Kernel::Hsl { hls, hue_scale } => F32Kernel::Hsl { hls, hue_scale },
        Kernel::Affine(a) => F32Kernel::Affine(a),
    }
}

/// The SIMD form of an 8-bit kernel, the output scale folded in (`None`:
/// no integer form, or no 8-bit kernel).
#[cfg(target_arch = "x86_64")]
fn u8_kernel(conv: &Conversion, kernel: &Kernel) -> Option<U8Kernel> {
    let (scale, offset) = conv.integer_scale(255.0)?;
    Some(match *kernel {
        Kernel::Hsv { .. } => U8Kernel::Hsv {
            hue_factor: scale[0],
            period: hue_period(scale[0], 255.0),
        },
        Kernel::Hsl { hls, .. } => U8Kernel::Hsl {
            hue_factor: scale[0],
            period: hue_period(scale[0], 255.0),
            hls,
        },
        Kernel::Affine(a) => U8Kernel::Affine {
            m: [0, 1, 2].map(|c| a.m[c].map(|v| v * scale[c] / 255.0)),
            o: [0, 1, 2].map(|c| a.offset[c] * scale[c] + offset[c]),
        },
    })
}

/// The SIMD kernels for contiguous images at `level` (`None`: not
/// contiguous, or no integer form).
#[cfg(target_arch = "x86_64")]
fn simd_convert(
    image: &ImageView<'_>,
    conv: &Conversion,
    kernel: &Kernel,
    bgr: bool,
    (h, w): (usize, usize),
    level: Level,
) -> Option<Image> {
    match image {
        ImageView::F32(a) => {
            let src = a.as_slice()?;
            let k = f32_kernel(kernel);
            Some(Image::F32(shaped(run_f32(src, &k, bgr, level), h, w)))
        }
        ImageView::U8(a) => {
            let src = a.as_slice()?;
            let Some(k) = u8_kernel(conv, kernel) else {
                // No 8-bit form: float output.
                let k = f32_kernel(kernel);
                return Some(Image::F32(shaped(
                    filled(src.len(), |d| fill_u8_f32(src, d, &k, bgr)),
                    h,
                    w,
                )));
            };
            Some(Image::U8(shaped(run_u8(src, &k, bgr, level), h, w)))
        }
        ImageView::U16(_) => None,
    }
}

fn grey_shaped<T>(v: Vec<T>, h: usize, w: usize) -> Array3<T> {
    Array3::from_shape_vec((h, w, 1), v).unwrap_or_else(|_| unreachable!("length is h * w"))
}

pub(super) fn shaped<T>(v: Vec<T>, h: usize, w: usize) -> Array3<T> {
    Array3::from_shape_vec((h, w, 3), v).unwrap_or_else(|_| unreachable!("length is h * w * 3"))
}

/// The x86 levels, kernel descriptions, buffers and parallel runners.
#[cfg(target_arch = "x86_64")]
mod level {
    use super::*;

    /// An 8-bit kernel: the output is `round(f(rgb))` per channel, saturated
    /// to 0..255 (the hue wrapped by its period instead).
    #[derive(Debug, Clone, Copy)]
    pub(super) enum U8Kernel {
        /// HSV; hue in degrees times `hue_factor`, wrapped at `period`.
        Hsv { hue_factor: f32, period: f32 },
        /// HSL (`hls`: OpenCV's H L S order), the hue as for HSV.
        Hsl {
            hue_factor: f32,
            period: f32,
            hls: bool,
        },
        /// `m · rgb + o` with `rgb` in 0..255 and the output scale folded in.
        Affine { m: [[f32; 3]; 3], o: [f32; 3] },
    }

    /// A float kernel.
    #[derive(Debug, Clone, Copy)]
    pub(super) enum F32Kernel {
        /// HSV exactly as `fast::compute` (OpenCV's ε-guarded variant or not).
        Hsv { opencv: bool, hue_scale: f32 },
        /// HSL exactly as `spaces::hsl_from_rgb` (`hls`: H L S order).
        Hsl { hls: bool, hue_scale: f32 },
        /// An affine transform, `m · rgb + o` as separate multiplies and adds.
        Affine(Affine),
    }

    /// A vector of `n` elements' capacity whose pages the kernel may back with
    /// transparent huge pages (as numpy does for its arrays): for a 100 MB
    /// output that turns ~25,000 page faults into ~50, which otherwise cost more
    /// than the conversion.
    pub(super) fn output<T>(n: usize) -> Vec<T> {
        let mut v: Vec<T> = Vec::with_capacity(n);
        #[cfg(target_os = "linux")]
        {
            let bytes = n * std::mem::size_of::<T>();
            if bytes >= 4 << 20 {
                let start = v.as_mut_ptr() as usize;
                // madvise wants page alignment: the whole pages inside the buffer.
                let page = 4096;
                let lo = start.div_ceil(page) * page;
                let hi = (start + bytes) / page * page;
                if hi > lo {
                    // SAFETY: [lo, hi) lies inside this vector's allocation; MADV_HUGEPAGE
                    // is only a hint and changes no contents or mappings we rely on.
                    unsafe { libc::madvise(lo as *mut libc::c_void, hi - lo, libc::MADV_HUGEPAGE) };
                }
            }
        }
        v
    }

    /// The instruction set the 8-bit kernels run with.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub(super) enum Level {
        /// AVX2 and FMA, 32 pixels per step.
        Avx2,
        /// AVX-512 F, BW and VBMI, 64 pixels per step.
        Avx512,
    }

    impl Level {
        /// The widest level this CPU runs (call only when [`available`]).
        pub(super) fn best() -> Level {
            if super::avx512::available() {
                Level::Avx512
            } else {
                Level::Avx2
            }
        }
    }

    /// A new vector of `len` elements, every one written by `fill`.
    pub(super) fn filled<T>(len: usize, fill: impl FnOnce(&mut [MaybeUninit<T>])) -> Vec<T> {
        let mut out: Vec<T> = output(len);
        fill(&mut out.spare_capacity_mut()[..len]);
        // SAFETY: every caller's `fill` writes all of the first `len` elements.
        unsafe { out.set_len(len) };
        out
    }

    /// Runs `kernel` over interleaved RGB `src` (length a multiple of 3) into a
    /// new vector of the same length. Call only when [`available`], and with
    /// [`Level::Avx512`] only when `avx512::available()`.
    pub(super) fn run_u8(src: &[u8], kernel: &U8Kernel, bgr: bool, level: Level) -> Vec<u8> {
        filled(src.len(), |d| fill_u8(src, d, kernel, bgr, level))
    }

    /// As [`run_u8`] into `dst` (the length of `src`).
    pub(super) fn run_u8_into(
        src: &[u8],
        dst: &mut [u8],
        kernel: &U8Kernel,
        bgr: bool,
        level: Level,
    ) {
        fill_u8(src, as_uninit(dst), kernel, bgr, level);
    }

    /// As [`run_u8`] for float32.
    pub(super) fn run_f32(src: &[f32], kernel: &F32Kernel, bgr: bool, level: Level) -> Vec<f32> {
        filled(src.len(), |d| fill_f32(src, d, kernel, bgr, level))
    }

    /// As [`run_f32`] into `dst` (the length of `src`).
    pub(super) fn run_f32_into(
        src: &[f32],
        dst: &mut [f32],
        kernel: &F32Kernel,
        bgr: bool,
        level: Level,
    ) {
        fill_f32(src, as_uninit(dst), kernel, bgr, level);
    }

    /// XYZ / L*a*b* of float RGB into a new vector (call only when
    /// `avx512::available()` or `avx2::available()`).
    pub(super) fn run_lab(src: &[f32], kernel: &LabKernel, bgr: bool) -> Vec<f32> {
        filled(src.len(), |d| fill_lab(src, d, kernel, bgr))
    }

    /// As [`run_lab`] into `dst` (the length of `src`).
    pub(super) fn run_lab_into(src: &[f32], dst: &mut [f32], kernel: &LabKernel, bgr: bool) {
        fill_lab(src, as_uninit(dst), kernel, bgr);
    }

    /// XYZ / L*a*b* of 8-bit RGB to 8-bit samples (`encode`: the scale and
    /// offset per channel), call only when `avx2::available()`.
    pub(super) fn fill_lab_u8(
        src: &[u8],
        dst: &mut [MaybeUninit<u8>],
        kernel: &LabKernel,
        bgr: bool,
        encode: ([f32; 3], [f32; 3]),
    ) {
        let (k, table) = decoded(kernel);
        let unit = unit8(&k, &table);
        dst.par_chunks_mut(3 * TASK)
            .zip(src.par_chunks(3 * TASK))
            // SAFETY: the caller checked `avx2::available()`.
            .for_each(|(d, s)| unsafe { super::avx2::task_lab_u8(s, d, &k, bgr, unit, encode) });
    }

    /// The kernel for 8-bit input: its sRGB decode replaced by a table of
    /// the scalar decode of the 256 values (exact, and cheaper than the
    /// kernel's powers).
    fn decoded(kernel: &LabKernel) -> (LabKernel, Option<[f32; 256]>) {
        let table = kernel
            .decode
            .then(|| std::array::from_fn(|v| crate::colour::scalar::srgb_decode(v as f32 / 255.0)));
        (
            LabKernel {
                decode: false,
                ..*kernel
            },
            table,
        )
    }

    fn unit8<'a>(k: &LabKernel, table: &'a Option<[f32; 256]>) -> super::avx2::Unit8<'a> {
        debug_assert!(!k.decode);
        match table {
            Some(t) => super::avx2::Unit8::Decoded(t),
            None => super::avx2::Unit8::Linear,
        }
    }

    /// As [`fill_lab_u8`] to float samples.
    pub(super) fn fill_lab_u8_f32(
        src: &[u8],
        dst: &mut [MaybeUninit<f32>],
        kernel: &LabKernel,
        bgr: bool,
    ) {
        let (k, table) = decoded(kernel);
        let unit = unit8(&k, &table);
        dst.par_chunks_mut(3 * TASK)
            .zip(src.par_chunks(3 * TASK))
            // SAFETY: the caller checked `avx2::available()`.
            .for_each(|(d, s)| unsafe { super::avx2::task_lab_u8_f32(s, d, &k, bgr, unit) });
    }

    fn fill_lab(src: &[f32], dst: &mut [MaybeUninit<f32>], kernel: &LabKernel, bgr: bool) {
        let stream = 4 * src.len() >= super::avx512::STREAM_MIN;
        let wide = super::avx512::available();
        dst.par_chunks_mut(3 * TASK)
            .zip(src.par_chunks(3 * TASK))
            .for_each(|(d, s)| {
                if wide {
                    // SAFETY: `avx512::available()` was checked.
                    unsafe { super::avx512::task_lab(s, d, kernel, bgr, stream) }
                } else {
                    // SAFETY: the caller checked `avx2::available()` (the
                    // kernel exists only when one of the two is).
                    unsafe { super::avx2::task_lab(s, d, kernel, bgr) }
                }
            });
    }

    /// An initialised slice seen as the kernels' destination type.
    pub(super) fn as_uninit<T>(s: &mut [T]) -> &mut [MaybeUninit<T>] {
        // SAFETY: `MaybeUninit<T>` has the layout of `T`; the slice is only
        // passed to `fill_*`, whose kernels write initialised values only, so it
        // stays initialised.
        unsafe { &mut *(s as *mut [T] as *mut [MaybeUninit<T>]) }
    }

    /// Writes every element of `dst` (the length of `src`) in parallel tasks.
    fn fill_u8(
        src: &[u8],
        dst: &mut [MaybeUninit<u8>],
        kernel: &U8Kernel,
        bgr: bool,
        level: Level,
    ) {
        let stream = src.len() >= super::avx512::STREAM_MIN;
        dst.par_chunks_mut(3 * TASK)
            .zip(src.par_chunks(3 * TASK))
            .for_each(|(d, s)| match level {
                // SAFETY: the caller checked the CPU has the level's features.
                Level::Avx2 => unsafe { super::avx2::task_u8(s, d, kernel, bgr) },
                // SAFETY: as above.
                Level::Avx512 => unsafe { super::avx512::task_u8(s, d, kernel, bgr, stream) },
            });
    }

    /// A float kernel on 8-bit input into every element of `dst` (call
    /// only when `avx2::available()`).
    pub(super) fn fill_u8_f32(
        src: &[u8],
        dst: &mut [MaybeUninit<f32>],
        kernel: &F32Kernel,
        bgr: bool,
    ) {
        dst.par_chunks_mut(3 * TASK)
            .zip(src.par_chunks(3 * TASK))
            // SAFETY: the caller checked `avx2::available()`.
            .for_each(|(d, s)| unsafe { super::avx2::task_u8_f32(s, d, kernel, bgr) });
    }

    /// As [`fill_u8`] for float32.
    fn fill_f32(
        src: &[f32],
        dst: &mut [MaybeUninit<f32>],
        kernel: &F32Kernel,
        bgr: bool,
        level: Level,
    ) {
        let stream = 4 * src.len() >= super::avx512::STREAM_MIN;
        dst.par_chunks_mut(3 * TASK)
            .zip(src.par_chunks(3 * TASK))
            .for_each(|(d, s)| match level {
                // SAFETY: the caller checked the CPU has the level's features.
                Level::Avx2 => unsafe { super::avx2::task_f32(s, d, kernel, bgr) },
                // SAFETY: as above.
                Level::Avx512 => unsafe { super::avx512::task_f32(s, d, kernel, bgr, stream) },
            });
    }

    /// A grey conversion: [`Grey::apply`]'s operations in its order, so
    /// the same values as the scalar path (8-bit input read as `v / 255`).
    #[derive(Debug, Clone, Copy)]
    pub(super) struct GreyKernel {
        pub kind: Grey,
        pub bgr: bool,
    }

    /// Grey of contiguous 8-bit or float RGB `image` (`None`: not
    /// contiguous, or 16-bit): 8-bit output for 8-bit input when `encode`
    /// (the scale of its one channel, > 0), float otherwise.
    pub(super) fn run_grey(
        image: &ImageView<'_>,
        k: &GreyKernel,
        encode: Option<f32>,
    ) -> Option<Image> {
        let (h, w, _) = image.dim();
        match (image, encode) {
            (ImageView::U8(a), Some(e)) => {
                let src = a.as_slice()?;
                Some(Image::U8(grey_shaped(
                    filled(h * w, |d| fill_grey_u8(src, d, k, e)),
                    h,
                    w,
                )))
            }
            (ImageView::U8(a), None) => {
                let src = a.as_slice()?;
                Some(Image::F32(grey_shaped(
                    filled(h * w, |d| fill_grey_u8_f32(src, d, k)),
                    h,
                    w,
                )))
            }
            (ImageView::F32(a), _) => {
                let src = a.as_slice()?;
                Some(Image::F32(grey_shaped(
                    filled(h * w, |d| fill_grey_f32(src, d, k)),
                    h,
                    w,
                )))
            }
            (ImageView::U16(_), _) => None,
        }
    }

    /// As [`run_grey`] into `out` (`false`: not contiguous, or not the
    /// element type [`run_grey`] gives).
    pub(super) fn run_grey_into(
        image: &ImageView<'_>,
        out: &mut ImageViewMut<'_>,
        k: &GreyKernel,
        encode: Option<f32>,
    ) -> bool {
        match (image, out, encode) {
            (ImageView::U8(a), ImageViewMut::U8(o), Some(e)) => {
                let (Some(src), Some(dst)) = (a.as_slice(), o.as_slice_mut()) else {
                    return false;
                };
                fill_grey_u8(src, as_uninit(dst), k, e);
            }
            (ImageView::U8(a), ImageViewMut::F32(o), None) => {
                let (Some(src), Some(dst)) = (a.as_slice(), o.as_slice_mut()) else {
                    return false;
                };
                fill_grey_u8_f32(src, as_uninit(dst), k);
            }
            (ImageView::F32(a), ImageViewMut::F32(o), _) => {
                let (Some(src), Some(dst)) = (a.as_slice(), o.as_slice_mut()) else {
                    return false;
                };
                fill_grey_f32(src, as_uninit(dst), k);
            }
            _ => return false,
        }
        true
    }

    fn fill_grey_u8(src: &[u8], dst: &mut [MaybeUninit<u8>], k: &GreyKernel, e: f32) {
        dst.par_chunks_mut(TASK)
            .zip(src.par_chunks(3 * TASK))
            // SAFETY: the caller checked `avx2::available()`.
            .for_each(|(d, s)| unsafe { super::avx2::task_grey_u8(s, d, k, e) });
    }

    fn fill_grey_u8_f32(src: &[u8], dst: &mut [MaybeUninit<f32>], k: &GreyKernel) {
        dst.par_chunks_mut(TASK)
            .zip(src.par_chunks(3 * TASK))
            // SAFETY: the caller checked `avx2::available()`.
            .for_each(|(d, s)| unsafe { super::avx2::task_grey_u8_f32(s, d, k) });
    }

    fn fill_grey_f32(src: &[f32], dst: &mut [MaybeUninit<f32>], k: &GreyKernel) {
        dst.par_chunks_mut(TASK)
            .zip(src.par_chunks(3 * TASK))
            // SAFETY: the caller checked `avx2::available()`.
            .for_each(|(d, s)| unsafe { super::avx2::task_grey_f32(s, d, k) });
    }

    /// Linear or sRGB-encoded float RGB -> CIE XYZ, or on to L*a*b*: the
    /// formulas of [`crate::colour::scalar`] with the powers (the sRGB decode's 2.4 and
    /// the cube root) from vector `log2` / `exp2` (AVX-512) or fitted
    /// polynomials and Newton steps (AVX2), relative error ~2e-7, so
    /// within ~1e-5 of the scalar path (tested), not bit-identical.
    #[derive(Debug, Clone, Copy)]
    pub(super) struct LabKernel {
        /// sRGB-decode the input first.
        pub decode: bool,
        /// Linear RGB -> XYZ.
        pub xyz: Affine,
        /// For L*a*b*: the white and the companding constants.
        pub lab: Option<(
            crate::colour::scalar::White,
            crate::colour::scalar::LabConstants,
        )>,
    }
}
#[cfg(target_arch = "x86_64")]
use level::*;

#[cfg(test)]
mod tests;
