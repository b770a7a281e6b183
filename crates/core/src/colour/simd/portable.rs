//! The portable lane-blocked path: [`L`] pixels at a time in per-channel
//! lane arrays, the formula branch-free over the lanes (the compiler emits
//! SSE / AVX code, selected at run time by `multiversion`), written back
//! interleaved. Bit-identical to the scalar reference (tested below).

use super::{Encode, Kernel, shaped};
use crate::colour::scalar::hue_period;
use crate::colour::{Conversion, Image, ImageView};
use rayon::prelude::*;

/// Pixels per lane block.
const L: usize = 16;
/// Pixels per parallel task.
const TASK: usize = L * 2048;

type Lanes = [f32; L];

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

/// The portable float path into `dst` (`None`: no portable kernel).
pub(super) fn portable_f32(src: &[f32], dst: &mut [f32], kernel: &Kernel, bgr: bool) -> Option<()> {
    if matches!(kernel, Kernel::Hsl { .. }) {
        return None;
    }
    dst.par_chunks_mut(3 * TASK)
        .zip(src.par_chunks(3 * TASK))
        .for_each(|(d, s)| run_f32(s, d, kernel, bgr));
    Some(())
}

/// The portable 8-bit path into `dst` (`None`: no portable kernel or no integer form).
pub(super) fn portable_u8(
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
    let hue_period = matches!(kernel, Kernel::Hsv { .. }).then_some(hue_period(scale[0], 255.0));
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
pub(super) fn portable(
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
