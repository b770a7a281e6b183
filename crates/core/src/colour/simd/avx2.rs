//! AVX2 kernels for the hot conversions on interleaved RGB: HSV and
//! Y'CbCr for 8-bit (16 pixels per step) and float32 (8 pixels per step),
//! XYZ / L*a*b* for float32 and 8-bit, the greys, normalised rgb, the
//! float kernels on 8-bit input (float output), the sRGB decode and
//! encode of float samples, and the reading and 16-bit encoding of the
//! 16-bit path.
//!
//! The `unsafe` in the crate's colour code lives here, in two forms,
//! each with its reason: calling a `#[target_feature]` function after the
//! CPU was checked at run time, and `Vec::set_len` after every element of
//! the output was written (outputs are not zeroed first: for 8-bit images
//! the zeroing alone costs as much as the conversion). Loads and stores go
//! through `bytemuck` casts of arrays, so no raw pointer is used.
//!
//! The float kernels perform the scalar path's operations in the same
//! order (no fused multiply-add), so their results are bit-identical to it;
//! the XYZ / L*a*b* kernel and the sRGB transfer are the exceptions (the
//! sRGB decode's power is a polynomial `log2` and `exp2`, the cube root
//! three Newton steps, none with a division: within 1e-5 of the scalar path
//! (the transfer alone within 1e-6), tested, and NaN, the infinities and
//! overflow as the scalar path gives them). 8-bit samples read as `v /
//! 255` ([`unit255`]) are the scalar path's values exactly.
//! The 8-bit kernels work on 0..255 values with the scale folded into the
//! coefficients; they agree with the scalar path except where a value is
//! within rounding noise of a half level (tested: at most 1 level).

use super::{F32Kernel, GreyKernel, LabKernel, U8Kernel};
use crate::colour::scalar::{Affine, Grey};
use std::arch::x86_64::*;
use std::mem::MaybeUninit;

/// Whether the kernels can run here.
pub(super) fn available() -> bool {
    is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")
}

// ---- 8-bit ----------------------------------------------------------------

/// pshufb masks gathering channel `ch` of 16 interleaved pixels from the
/// 16-byte vector `v` (0x80 = zero).
const fn deinterleave_mask(ch: usize, v: usize) -> [i8; 16] {
    let mut m = [-128i8; 16];
    let mut i = 0;
    while i < 16 {
        let s = 3 * i + ch;
        if s / 16 == v {
            m[i] = (s % 16) as i8;
        }
        i += 1;
    }
    m
}

/// pshufb masks placing channel `ch` into output vector `o`.
const fn interleave_mask(ch: usize, o: usize) -> [i8; 16] {
    let mut m = [-128i8; 16];
    let mut t = 0;
    while t < 16 {
        let j = 16 * o + t;
        if j % 3 == ch {
            m[t] = (j / 3) as i8;
        }
        t += 1;
    }
    m
}

const DE: [[[i8; 16]; 3]; 3] = {
    let mut m = [[[0i8; 16]; 3]; 3];
    let mut ch = 0;
    while ch < 3 {
        let mut v = 0;
        while v < 3 {
            m[ch][v] = deinterleave_mask(ch, v);
            v += 1;
        }
        ch += 1;
    }
    m
};

const IN: [[[i8; 16]; 3]; 3] = {
    let mut m = [[[0i8; 16]; 3]; 3];
    let mut ch = 0;
    while ch < 3 {
        let mut o = 0;
        while o < 3 {
            m[ch][o] = interleave_mask(ch, o);
            o += 1;
        }
        ch += 1;
    }
    m
};

#[inline]
#[target_feature(enable = "avx2,fma")]
fn mask128(m: [i8; 16]) -> __m128i {
    bytemuck::cast(m)
}

/// 16 bytes of `block` from `16 k`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn load16(block: &[u8; 96], k: usize) -> __m128i {
    let b: [u8; 16] = block[16 * k..16 * k + 16].try_into().unwrap_or([0; 16]);
    bytemuck::cast(b)
}

/// A pshufb mask in both 128-bit lanes.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn mask256(m: [i8; 16]) -> __m256i {
    let x = mask128(m);
    _mm256_set_m128i(x, x)
}

/// Channel `ch` of the pixels held in `v` (each lane: 16 pixels).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn gather_u8(v: &[__m256i; 3], ch: usize) -> __m256i {
    let a = _mm256_shuffle_epi8(v[0], mask256(DE[ch][0]));
    let b = _mm256_shuffle_epi8(v[1], mask256(DE[ch][1]));
    let c = _mm256_shuffle_epi8(v[2], mask256(DE[ch][2]));
    _mm256_or_si256(_mm256_or_si256(a, b), c)
}

/// Output vector `o` of the interleaved channels (lane 0: bytes 16o.., lane 1: 48 + 16o..).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn scatter_u8(ch: &[__m256i; 3], o: usize) -> [u8; 32] {
    let a = _mm256_shuffle_epi8(ch[0], mask256(IN[0][o]));
    let b = _mm256_shuffle_epi8(ch[1], mask256(IN[1][o]));
    let c = _mm256_shuffle_epi8(ch[2], mask256(IN[2][o]));
    bytemuck::cast(_mm256_or_si256(_mm256_or_si256(a, b), c))
}

/// 32 pixels -> three channel vectors (R, G, B order); lane 0 holds pixels
/// 0-15, lane 1 pixels 16-31.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn deinterleave_u8(block: &[u8; 96], bgr: bool) -> [__m256i; 3] {
    let v = [
        _mm256_set_m128i(load16(block, 3), load16(block, 0)),
        _mm256_set_m128i(load16(block, 4), load16(block, 1)),
        _mm256_set_m128i(load16(block, 5), load16(block, 2)),
    ];
    let (r, g, b) = (gather_u8(&v, 0), gather_u8(&v, 1), gather_u8(&v, 2));
    if bgr { [b, g, r] } else { [r, g, b] }
}

#[inline]
#[target_feature(enable = "avx2,fma")]
fn interleave_u8(ch: [__m256i; 3]) -> [u8; 96] {
    let mut out = [0u8; 96];
    for o in 0..3 {
        let x = scatter_u8(&ch, o);
        out[16 * o..16 * o + 16].copy_from_slice(&x[..16]);
        out[48 + 16 * o..64 + 16 * o].copy_from_slice(&x[16..]);
    }
    out
}

/// 32 bytes -> four vectors of 8 floats (pixels 0-7, 8-15, 16-23, 24-31).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn widen(x: __m256i) -> [__m256; 4] {
    let lo = _mm256_castsi256_si128(x);
    let hi = _mm256_extracti128_si256::<1>(x);
    [
        _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(lo)),
        _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(_mm_unpackhi_epi64(lo, lo))),
        _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(hi)),
        _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(_mm_unpackhi_epi64(hi, hi))),
    ]
}

/// `f32::round` (half away from zero): truncation of `x ± 0.49999997`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn round_away(x: __m256) -> __m256 {
    let sign = _mm256_and_ps(x, _mm256_set1_ps(-0.0));
    let half = _mm256_or_ps(sign, _mm256_set1_ps(0.499_999_97));
    _mm256_round_ps::<{ _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC }>(_mm256_add_ps(x, half))
}

/// Four vectors of 8 floats -> 32 bytes in pixel order (round to nearest,
/// saturated by the packs).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn narrow(v: [__m256; 4]) -> __m256i {
    let ab = _mm256_packus_epi32(_mm256_cvtps_epi32(v[0]), _mm256_cvtps_epi32(v[1]));
    let cd = _mm256_packus_epi32(_mm256_cvtps_epi32(v[2]), _mm256_cvtps_epi32(v[3]));
    // Dwords a0-3 b0-3 c0-3 d0-3 | a4-7 b4-7 c4-7 d4-7 -> pixel order.
    _mm256_permutevar8x32_epi32(_mm256_packus_epi16(ab, cd), idx([0, 4, 1, 5, 2, 6, 3, 7]))
}

/// `1 / x` from the 12-bit estimate and one Newton step (~23 bits).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn recip(x: __m256) -> __m256 {
    let r = _mm256_rcp_ps(x);
    // r (2 - x r)
    _mm256_mul_ps(r, _mm256_fnmadd_ps(x, r, _mm256_set1_ps(2.0)))
}

/// The HSV kernel's constants, broadcast once per task.
#[derive(Clone, Copy)]
struct HsvConst {
    hue_factor: __m256,
    period: __m256,
}

/// HSV (or, with `hsl`, HSL) of 8 pixels in 0..255 units: H rounded and
/// wrapped, S unrounded, V unrounded (L rounded half up).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn hsv8(c: &HsvConst, r: __m256, g: __m256, b: __m256, hsl: bool) -> [__m256; 3] {
    let mx = _mm256_max_ps(_mm256_max_ps(r, g), b);
    let mn = _mm256_min_ps(_mm256_min_ps(r, g), b);
    let d = _mm256_sub_ps(mx, mn);
    let zero = _mm256_setzero_ps();
    let one = _mm256_set1_ps(1.0);
    let some = _mm256_cmp_ps::<_CMP_GT_OQ>(d, zero);
    // S = 255 d / v (HSV) or 255 d / min(sum, 510 - sum) (HSL, sum = max + min);
    // 0 where d = 0 (the denominator is clamped to 1 there). The hue factor 60 / d.
    let sum = _mm256_add_ps(mx, mn);
    let denom = if hsl {
        _mm256_min_ps(sum, _mm256_sub_ps(_mm256_set1_ps(510.0), sum))
    } else {
        mx
    };
    let s = _mm256_mul_ps(
        _mm256_mul_ps(d, _mm256_set1_ps(255.0)),
        recip(_mm256_max_ps(denom, one)),
    );
    let k60 = _mm256_mul_ps(_mm256_set1_ps(60.0), recip(_mm256_max_ps(d, one)));
    let gb = _mm256_mul_ps(_mm256_sub_ps(g, b), k60);
    let br = _mm256_fmadd_ps(_mm256_sub_ps(b, r), k60, _mm256_set1_ps(120.0));
    let rg = _mm256_fmadd_ps(_mm256_sub_ps(r, g), k60, _mm256_set1_ps(240.0));
    let is_r = _mm256_cmp_ps::<_CMP_EQ_OQ>(mx, r);
    let is_g = _mm256_cmp_ps::<_CMP_EQ_OQ>(mx, g);
    let raw = _mm256_blendv_ps(_mm256_blendv_ps(rg, br, is_g), gb, is_r);
    let neg = _mm256_cmp_ps::<_CMP_LT_OQ>(raw, zero);
    let h = _mm256_blendv_ps(raw, _mm256_add_ps(raw, _mm256_set1_ps(360.0)), neg);
    let h = _mm256_and_ps(h, some);
    let hq = round_away(_mm256_mul_ps(h, c.hue_factor));
    let wrap = _mm256_cmp_ps::<_CMP_GE_OQ>(hq, c.period);
    let third = if hsl {
        round_away(_mm256_mul_ps(sum, _mm256_set1_ps(0.5)))
    } else {
        mx
    };
    [
        _mm256_blendv_ps(hq, _mm256_sub_ps(hq, c.period), wrap),
        s,
        third,
    ]
}

/// HSV (`mode` 0), HSL (1) or HLS (2) of 32 pixels.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn block_hsv(block: &[u8; 96], bgr: bool, c: &HsvConst, mode: u8) -> [u8; 96] {
    let ch = deinterleave_u8(block, bgr);
    let (r, g, b) = (widen(ch[0]), widen(ch[1]), widen(ch[2]));
    let hsl = mode != 0;
    let q = [
        hsv8(c, r[0], g[0], b[0], hsl),
        hsv8(c, r[1], g[1], b[1], hsl),
        hsv8(c, r[2], g[2], b[2], hsl),
        hsv8(c, r[3], g[3], b[3], hsl),
    ];
    let out = [0, 1, 2].map(|k| narrow([q[0][k], q[1][k], q[2][k], q[3][k]]));
    if mode == 2 {
        interleave_u8([out[0], out[2], out[1]])
    } else {
        interleave_u8(out)
    }
}

#[target_feature(enable = "avx2,fma")]
pub(super) fn task_u8(src: &[u8], dst: &mut [MaybeUninit<u8>], k: &U8Kernel, bgr: bool) {
    match *k {
        U8Kernel::Hsv { hue_factor, period } => {
            let c = HsvConst {
                hue_factor: _mm256_set1_ps(hue_factor),
                period: _mm256_set1_ps(period),
            };
            for_blocks!(src, dst, 96, 0u8, |s| block_hsv(s, bgr, &c, 0));
        }
        U8Kernel::Hsl {
            hue_factor,
            period,
            hls,
        } => {
            let c = HsvConst {
                hue_factor: _mm256_set1_ps(hue_factor),
                period: _mm256_set1_ps(period),
            };
            if hls {
                for_blocks!(src, dst, 96, 0u8, |s| block_hsv(s, bgr, &c, 2));
            } else {
                for_blocks!(src, dst, 96, 0u8, |s| block_hsv(s, bgr, &c, 1));
            }
        }
        U8Kernel::Affine { m, o } => {
            for_blocks!(src, dst, 96, 0u8, |s| block_affine(s, bgr, &m, &o));
        }
    }
}

/// The affine map of 32 pixels (FMA in float, 0..255 units).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn block_affine(block: &[u8; 96], bgr: bool, m: &[[f32; 3]; 3], o: &[f32; 3]) -> [u8; 96] {
    let ch = deinterleave_u8(block, bgr);
    let (r, g, b) = (widen(ch[0]), widen(ch[1]), widen(ch[2]));
    let mut out = [_mm256_setzero_si256(); 3];
    for (j, slot) in out.iter_mut().enumerate() {
        let mut v = [_mm256_setzero_ps(); 4];
        for (q, x) in v.iter_mut().enumerate() {
            let acc = _mm256_fmadd_ps(_mm256_set1_ps(m[j][0]), r[q], _mm256_set1_ps(o[j]));
            let acc = _mm256_fmadd_ps(_mm256_set1_ps(m[j][1]), g[q], acc);
            *x = _mm256_fmadd_ps(_mm256_set1_ps(m[j][2]), b[q], acc);
        }
        *slot = narrow(v);
    }
    interleave_u8(out)
}

// ---- float32 --------------------------------------------------------------

#[inline]
#[target_feature(enable = "avx2,fma")]
fn idx(v: [i32; 8]) -> __m256i {
    bytemuck::cast(v)
}

#[inline]
#[target_feature(enable = "avx2,fma")]
fn load8(block: &[f32; 24], k: usize) -> __m256 {
    let b: [f32; 8] = block[8 * k..8 * k + 8].try_into().unwrap_or([0.0; 8]);
    bytemuck::cast(b)
}

/// The same lane permutation of three vectors.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn perm3(v: &[__m256; 3], i: [i32; 8]) -> [__m256; 3] {
    let i = idx(i);
    [
        _mm256_permutevar8x32_ps(v[0], i),
        _mm256_permutevar8x32_ps(v[1], i),
        _mm256_permutevar8x32_ps(v[2], i),
    ]
}

/// 8 interleaved pixels -> R, G, B vectors.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn deinterleave_f32(block: &[f32; 24]) -> [__m256; 3] {
    let v = [load8(block, 0), load8(block, 1), load8(block, 2)];
    // Lane i of channel ch sits at position (3i + ch) % 8 of vector (3i + ch) / 8.
    let r = perm3(&v, [0, 3, 6, 1, 4, 7, 2, 5]);
    let g = perm3(&v, [1, 4, 7, 2, 5, 0, 3, 6]);
    let b = perm3(&v, [2, 5, 0, 3, 6, 1, 4, 7]);
    [
        _mm256_blend_ps::<0xC0>(_mm256_blend_ps::<0x38>(r[0], r[1]), r[2]),
        _mm256_blend_ps::<0xE0>(_mm256_blend_ps::<0x18>(g[0], g[1]), g[2]),
        _mm256_blend_ps::<0xE0>(_mm256_blend_ps::<0x1C>(b[0], b[1]), b[2]),
    ]
}

#[inline]
#[target_feature(enable = "avx2,fma")]
fn interleave_f32(ch: [__m256; 3]) -> [f32; 24] {
    // Output lane t of vector o is channel (8o + t) % 3 of pixel (8o + t) / 3.
    let o0 = perm3(&ch, [0, 0, 0, 1, 1, 1, 2, 2]);
    let o1 = perm3(&ch, [2, 3, 3, 3, 4, 4, 4, 5]);
    let o2 = perm3(&ch, [5, 5, 6, 6, 6, 7, 7, 7]);
    let v = [
        _mm256_blend_ps::<0x24>(_mm256_blend_ps::<0x92>(o0[0], o0[1]), o0[2]),
        _mm256_blend_ps::<0x49>(_mm256_blend_ps::<0x24>(o1[0], o1[1]), o1[2]),
        _mm256_blend_ps::<0x92>(_mm256_blend_ps::<0x49>(o2[0], o2[1]), o2[2]),
    ];
    bytemuck::cast(v.map(bytemuck::cast::<__m256, [f32; 8]>))
}

/// The hue before the wrap: red-, green- or blue-major branch with the factor `k60`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn hue_raw(r: __m256, g: __m256, b: __m256, max: __m256, k60: __m256) -> __m256 {
    let rg = _mm256_add_ps(
        _mm256_mul_ps(_mm256_sub_ps(r, g), k60),
        _mm256_set1_ps(240.0),
    );
    let br = _mm256_add_ps(
        _mm256_mul_ps(_mm256_sub_ps(b, r), k60),
        _mm256_set1_ps(120.0),
    );
    let gb = _mm256_mul_ps(_mm256_sub_ps(g, b), k60);
    let is_r = _mm256_cmp_ps::<_CMP_EQ_OQ>(max, r);
    let is_g = _mm256_cmp_ps::<_CMP_EQ_OQ>(max, g);
    _mm256_blendv_ps(_mm256_blendv_ps(rg, br, is_g), gb, is_r)
}

/// `spaces::hue`: degrees in [0, 360), 0 where `d <= 0`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn hue_exact(r: __m256, g: __m256, b: __m256, max: __m256, d: __m256) -> __m256 {
    let zero = _mm256_setzero_ps();
    let c360 = _mm256_set1_ps(360.0);
    let raw = hue_raw(r, g, b, max, _mm256_div_ps(_mm256_set1_ps(60.0), d));
    let neg = _mm256_cmp_ps::<_CMP_LT_OQ>(raw, zero);
    let over = _mm256_andnot_ps(neg, _mm256_cmp_ps::<_CMP_GE_OQ>(raw, c360));
    let hue = _mm256_blendv_ps(raw, _mm256_add_ps(raw, c360), neg);
    let hue = _mm256_blendv_ps(hue, _mm256_sub_ps(raw, c360), over);
    _mm256_and_ps(hue, _mm256_cmp_ps::<_CMP_GT_OQ>(d, zero))
}

/// Row `j` of an affine map, as the scalar `Affine::apply` computes it.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn affine_row(a: &Affine, j: usize, r: __m256, g: __m256, b: __m256) -> __m256 {
    let t = _mm256_add_ps(
        _mm256_add_ps(
            _mm256_mul_ps(_mm256_set1_ps(a.m[j][0]), r),
            _mm256_mul_ps(_mm256_set1_ps(a.m[j][1]), g),
        ),
        _mm256_mul_ps(_mm256_set1_ps(a.m[j][2]), b),
    );
    _mm256_add_ps(t, _mm256_set1_ps(a.offset[j]))
}

#[inline]
#[target_feature(enable = "avx2,fma")]
fn kernel_f32(k: &F32Kernel, [r, g, b]: [__m256; 3]) -> [__m256; 3] {
    match *k {
        F32Kernel::Hsv { opencv, hue_scale } => {
            let zero = _mm256_setzero_ps();
            let max = _mm256_max_ps(_mm256_max_ps(r, g), b);
            let min = _mm256_min_ps(_mm256_min_ps(r, g), b);
            let d = _mm256_sub_ps(max, min);
            if !opencv {
                let pos = _mm256_cmp_ps::<_CMP_GT_OQ>(max, zero);
                let sat = _mm256_and_ps(_mm256_div_ps(d, max), pos);
                let hue = hue_exact(r, g, b, max, d);
                return [_mm256_mul_ps(hue, _mm256_set1_ps(hue_scale)), sat, max];
            }
            let eps = _mm256_set1_ps(f32::EPSILON);
            let abs = _mm256_andnot_ps(_mm256_set1_ps(-0.0), max);
            let k60 = _mm256_div_ps(_mm256_set1_ps(60.0), _mm256_add_ps(d, eps));
            let sat = _mm256_div_ps(d, _mm256_add_ps(abs, eps));
            let raw = hue_raw(r, g, b, max, k60);
            let neg = _mm256_cmp_ps::<_CMP_LT_OQ>(raw, zero);
            let hue = _mm256_blendv_ps(raw, _mm256_add_ps(raw, _mm256_set1_ps(360.0)), neg);
            [_mm256_mul_ps(hue, _mm256_set1_ps(hue_scale)), sat, max]
        }
        F32Kernel::Hsl { hls, hue_scale } => {
            let zero = _mm256_setzero_ps();
            let max = _mm256_max_ps(_mm256_max_ps(r, g), b);
            let min = _mm256_min_ps(_mm256_min_ps(r, g), b);
            let d = _mm256_sub_ps(max, min);
            let sum = _mm256_add_ps(max, min);
            let l = _mm256_mul_ps(_mm256_set1_ps(0.5), sum);
            let dark = _mm256_cmp_ps::<_CMP_LT_OQ>(l, _mm256_set1_ps(0.5));
            let denom = _mm256_blendv_ps(
                _mm256_sub_ps(_mm256_sub_ps(_mm256_set1_ps(2.0), max), min),
                sum,
                dark,
            );
            let ok = _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_GT_OQ>(d, zero),
                _mm256_cmp_ps::<_CMP_GT_OQ>(denom, zero),
            );
            let s = _mm256_and_ps(_mm256_div_ps(d, denom), ok);
            let hue = hue_exact(r, g, b, max, d);
            if hls {
                [hue, l, s]
            } else {
                [_mm256_mul_ps(hue, _mm256_set1_ps(hue_scale)), s, l]
            }
        }
        F32Kernel::Affine(a) => [
            affine_row(&a, 0, r, g, b),
            affine_row(&a, 1, r, g, b),
            affine_row(&a, 2, r, g, b),
        ],
    }
}

#[inline]
#[target_feature(enable = "avx2,fma")]
fn block_f32(block: &[f32; 24], k: &F32Kernel, bgr: bool) -> [f32; 24] {
    let mut ch = deinterleave_f32(block);
    if bgr {
        ch.swap(0, 2);
    }
    interleave_f32(kernel_f32(k, ch))
}

#[target_feature(enable = "avx2,fma")]
pub(super) fn task_f32(src: &[f32], dst: &mut [MaybeUninit<f32>], k: &F32Kernel, bgr: bool) {
    per_f32_variant!(k, |k| for_blocks!(src, dst, 24, 0.0f32, |s| block_f32(
        s, &k, bgr
    )));
}

/// One task of a float kernel on 8-bit RGB (`v / 255`, the scalar path's
/// values, then the float kernel's operations: the scalar results bit for
/// bit), 8 pixels per step: the conversions without an 8-bit form
/// (opponent, scikit-image's float outputs).
#[target_feature(enable = "avx2,fma")]
pub(super) fn task_u8_f32(src: &[u8], dst: &mut [MaybeUninit<f32>], k: &F32Kernel, bgr: bool) {
    per_f32_variant!(k, |k| for_blocks!(src, dst, 24, 0u8, |s| {
        let unit: [__m256; 3] = units(bytemuck::cast_ref(s));
        block_f32(&bytemuck::cast(unit), &k, bgr)
    }));
}

/// `scalar::normalised_rgb` of eight pixels: each channel over the sum
/// (true divisions, as the scalar path), a third each where the sum is 0,
/// infinite or NaN.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn normalised8([r, g, b]: [__m256; 3]) -> [__m256; 3] {
    let s = _mm256_add_ps(_mm256_add_ps(r, g), b);
    let a = _mm256_andnot_ps(_mm256_set1_ps(-0.0), s);
    // s != 0 and finite: 0 < |s| < inf (false for NaN).
    let ok = _mm256_and_ps(
        _mm256_cmp_ps::<_CMP_GT_OQ>(a, _mm256_setzero_ps()),
        _mm256_cmp_ps::<_CMP_LT_OQ>(a, _mm256_set1_ps(f32::INFINITY)),
    );
    let third = _mm256_set1_ps(1.0 / 3.0);
    [r, g, b].map(|c| _mm256_blendv_ps(third, _mm256_div_ps(c, s), ok))
}

/// One task of normalised rgb on float RGB (8 pixels per step).
#[target_feature(enable = "avx2,fma")]
pub(super) fn task_normalised(src: &[f32], dst: &mut [MaybeUninit<f32>], bgr: bool) {
    for_blocks!(src, dst, 24, 0.0f32, |s| {
        let mut ch = deinterleave_f32(s);
        if bgr {
            ch.swap(0, 2);
        }
        interleave_f32(normalised8(ch))
    });
}

/// As [`task_normalised`] on 8-bit RGB (`v / 255`, the scalar values).
#[target_feature(enable = "avx2,fma")]
pub(super) fn task_normalised_u8(src: &[u8], dst: &mut [MaybeUninit<f32>], bgr: bool) {
    for_blocks!(src, dst, 24, 0u8, |s| {
        let unit: [__m256; 3] = units(bytemuck::cast_ref(s));
        let mut ch = deinterleave_f32(&bytemuck::cast(unit));
        if bgr {
            ch.swap(0, 2);
        }
        interleave_f32(normalised8(ch))
    });
}

// ---- XYZ / L*a*b* ---------------------------------------------------------

/// Vectors the XYZ / L*a*b* kernel works on at once: two steps of eight
/// pixels, three channels each.
const LAB_N: usize = 6;

/// `LAB_N` vectors.
type V = [__m256; LAB_N];

/// `[$e for $i in 0..LAB_N]`, written as a loop over a short body, so that
/// each operation of the kernel is issued for all six vectors before the
/// next one: six independent chains of dependent operations in flight at
/// once. (The same code as one long chain per vector, inside one loop or
/// through `array::map`'s closures, ran the chains one after another: 1.9x
/// slower on the first Zen.)
macro_rules! each {
    (|$i:ident| $e:expr) => {
        each!(_mm256_setzero_ps(), |$i| $e)
    };
    // Integer vectors: `each!(_mm256_setzero_si256(), |i| ...)`.
    ($zero:expr, |$i:ident| $e:expr) => {{
        let mut out = [$zero; LAB_N];
        for $i in 0..LAB_N {
            out[$i] = $e;
        }
        out
    }};
}
/// The polynomial `c[0] x^(d) + ... + c[d]` (highest power first, `d` up
/// to 7) by Estrin's scheme: pairs `c[k] x + c[k+1]`, combined with `x²`
/// and `x⁴`, three multiply-adds deep where Horner's rule is `d`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn estrin<const D: usize>(c: &[f32; D], x: V) -> V {
    const { assert!(D <= 8, "estrin: degree 7 at most") };
    // Coefficients lowest power first, padded with zeros to degree 7.
    let mut a = [0.0f32; 8];
    for (k, v) in c.iter().rev().enumerate() {
        a[k] = *v;
    }
    let [a0, a1, a2, a3, a4, a5, a6, a7] = a.map(|v| _mm256_set1_ps(v));
    let x2 = each!(|i| _mm256_mul_ps(x[i], x[i]));
    let x4 = each!(|i| _mm256_mul_ps(x2[i], x2[i]));
    let p01 = each!(|i| _mm256_fmadd_ps(a1, x[i], a0));
    let p23 = each!(|i| _mm256_fmadd_ps(a3, x[i], a2));
    let p45 = each!(|i| _mm256_fmadd_ps(a5, x[i], a4));
    let p67 = each!(|i| _mm256_fmadd_ps(a7, x[i], a6));
    let lo = each!(|i| _mm256_fmadd_ps(p23[i], x2[i], p01[i]));
    let hi = each!(|i| _mm256_fmadd_ps(p67[i], x2[i], p45[i]));
    each!(|i| _mm256_fmadd_ps(hi[i], x4[i], lo[i]))
}

/// `log2 x` for normal `x > 0` (here the sRGB decode's `y >= 0.052`; 0 and
/// subnormals give about -127; NaN stays NaN; `+inf` gives 128, which
/// [`exp2`] of any multiple above 1 turns back into `+inf`): the exponent
/// and the mantissa `m` in [√½, √2) from the bits, then `log2 m = (m - 1)
/// P(m - 1)` with a degree-7 polynomial fitted (least squares, reweighted
/// towards minimax) to `log2(1 + x) / x` on [√½ - 1, √2 - 1] (6e-8
/// absolute in exact arithmetic, 1.2e-7 evaluated in f32). No division (the
/// `atanh` form's division was the longest step on processors that split
/// 256-bit operations).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn log2(x: V) -> V {
    const P: [f32; 8] = [
        -0.145_746_26,
        0.236_890_93,
        -0.250_068_6,
        0.286_707_34,
        -0.360_087_25,
        0.480_939_45,
        -0.721_357_17,
        1.442_694_8,
    ];
    let bits = each!(_mm256_setzero_si256(), |i| _mm256_castps_si256(x[i]));
    // The exponent of x / √½, so that the mantissa left is in [√½, √2).
    let sqrt_half = _mm256_set1_epi32(0x3f35_04f3);
    let e = each!(_mm256_setzero_si256(), |i| _mm256_srai_epi32::<23>(
        _mm256_sub_epi32(bits[i], sqrt_half)
    ));
    let one = _mm256_set1_ps(1.0);
    let t = each!(|i| _mm256_sub_ps(
        _mm256_castsi256_ps(_mm256_sub_epi32(bits[i], _mm256_slli_epi32::<23>(e[i]))),
        one
    ));
    let p = estrin(&P, t);
    let r = each!(|i| _mm256_fmadd_ps(p[i], t[i], _mm256_cvtepi32_ps(e[i])));
    each!(|i| _mm256_blendv_ps(r[i], x[i], _mm256_cmp_ps::<_CMP_UNORD_Q>(x[i], x[i])))
}

/// `2^t` for `t >= -125` (below: `2^-125`), `+inf` from 128 up, NaN for
/// NaN: `2^n` for the nearest integer `n` (built in the exponent bits, as
/// `2^(n-1) 2` so that `n = 128` stays in range) times `2^f`, |f| <= ½, by
/// a degree-6 polynomial fitted as [`log2`]'s (2e-8 relative in exact
/// arithmetic, 1.7e-7 evaluated in f32).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn exp2(t: V) -> V {
    const P: [f32; 7] = [
        1.534_580_7e-4,
        1.339_993_1e-3,
        9.618_489e-3,
        5.550_328_6e-2,
        2.402_264_6e-1,
        std::f32::consts::LN_2,
        1.0,
    ];
    let (hi, lo) = (_mm256_set1_ps(129.0), _mm256_set1_ps(-125.0));
    let c = each!(|i| _mm256_max_ps(_mm256_min_ps(t[i], hi), lo));
    let n = each!(|i| _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(c[i]));
    let f = each!(|i| _mm256_sub_ps(c[i], n[i]));
    let p = estrin(&P, f);
    // n - 1 in [-126, 128]: 128 is the bits of +inf.
    let bias = _mm256_set1_epi32(126);
    let scale = each!(
        |i| _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(
            _mm256_cvtps_epi32(n[i]),
            bias
        )))
    );
    let two = _mm256_set1_ps(2.0);
    let r = each!(|i| _mm256_mul_ps(_mm256_mul_ps(p[i], scale[i]), two));
    each!(|i| _mm256_blendv_ps(r[i], t[i], _mm256_cmp_ps::<_CMP_UNORD_Q>(t[i], t[i])))
}

/// [`crate::colour::scalar::srgb_decode`] on `LAB_N` vectors.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn srgb_decode(v: V) -> V {
    let sign = _mm256_set1_ps(-0.0);
    let a = each!(|i| _mm256_andnot_ps(sign, v[i]));
    let (offset, scale) = (_mm256_set1_ps(0.055), _mm256_set1_ps(1.0 / 1.055));
    let y = each!(|i| _mm256_mul_ps(_mm256_add_ps(a[i], offset), scale));
    let l = log2(y);
    let gamma = _mm256_set1_ps(2.4);
    let pow = exp2(each!(|i| _mm256_mul_ps(l[i], gamma)));
    let (slope, knee) = (_mm256_set1_ps(1.0 / 12.92), _mm256_set1_ps(0.04045));
    each!(|i| {
        let lin = _mm256_mul_ps(a[i], slope);
        let low = _mm256_cmp_ps::<_CMP_LE_OQ>(a[i], knee);
        _mm256_or_ps(
            _mm256_blendv_ps(pow[i], lin, low),
            _mm256_and_ps(sign, v[i]),
        )
    })
}

/// [`crate::colour::scalar::srgb_encode`] on `LAB_N` vectors (+inf stays
/// +inf: [`log2`] makes 128 of it).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn srgb_encode(v: V) -> V {
    let sign = _mm256_set1_ps(-0.0);
    let a = each!(|i| _mm256_andnot_ps(sign, v[i]));
    let l = log2(a);
    let inv_gamma = _mm256_set1_ps(1.0 / 2.4);
    let pow = exp2(each!(|i| _mm256_mul_ps(l[i], inv_gamma)));
    let (scale, offset) = (_mm256_set1_ps(1.055), _mm256_set1_ps(0.055));
    let (slope, knee) = (_mm256_set1_ps(12.92), _mm256_set1_ps(0.003_130_8));
    let inf = _mm256_set1_ps(f32::INFINITY);
    each!(|i| {
        let curve = _mm256_fmsub_ps(pow[i], scale, offset);
        let curve = _mm256_blendv_ps(curve, inf, _mm256_cmp_ps::<_CMP_EQ_OQ>(a[i], inf));
        let lin = _mm256_mul_ps(a[i], slope);
        let low = _mm256_cmp_ps::<_CMP_LE_OQ>(a[i], knee);
        _mm256_or_ps(_mm256_blendv_ps(curve, lin, low), _mm256_and_ps(sign, v[i]))
    })
}

/// One task of the sRGB decode (`encode == false`) or encode of every
/// float sample (16 pixels per step; `bgr`: the output's channels in RGB
/// order, as the scalar path writes them).
#[target_feature(enable = "avx2,fma")]
pub(super) fn task_tone(src: &[f32], dst: &mut [MaybeUninit<f32>], encode: bool, bgr: bool) {
    for_blocks!(src, dst, 48, 0.0f32, |s| {
        let v: V = bytemuck::cast(*s);
        let v = if encode {
            srgb_encode(v)
        } else {
            srgb_decode(v)
        };
        let mut out = bytemuck::cast::<V, [f32; 48]>(v);
        if bgr {
            for p in out.chunks_exact_mut(3) {
                p.swap(0, 2);
            }
        }
        out
    });
}

/// The cube root of normal `t > 0` (`+inf` stays `+inf`; 0, subnormal,
/// negative and NaN `t` give garbage, which [`kernel_lab`] never keeps:
/// they take the line below ε): `r = t^(-1/3)` from the bits (`K - bits /
/// 3`, up to 8 % off), three Newton steps `r <- r (4 - t r³) / 3` (no
/// division), then `y = t r²` and one Newton step on `y` itself, `y + (t -
/// y³) r² / 3`, which takes it from 9e-7 to 8e-8 relative of the exact
/// root (`f32::cbrt`: 6e-8), measured over [ε, f32::MAX].
#[inline]
#[target_feature(enable = "avx2,fma")]
fn cbrt(t: V) -> V {
    // The bits of 1.0, times 4/3: the magic constant of the bit estimate.
    let k = _mm256_set1_ps(4.0 / 3.0 * 1_065_353_216.0);
    let third = _mm256_set1_ps(1.0 / 3.0);
    let mut r = each!(|i| _mm256_castsi256_ps(_mm256_cvtps_epi32(_mm256_fnmadd_ps(
        _mm256_cvtepi32_ps(_mm256_castps_si256(t[i])),
        third,
        k
    ))));
    let four = _mm256_set1_ps(4.0);
    for _ in 0..3 {
        // t r times r², not t times r³: r³ is subnormal for t above ~8e37,
        // which a flush-to-zero mode (set by some libraries in a process)
        // would make 0.
        let tr = each!(|i| _mm256_mul_ps(t[i], r[i]));
        let r2 = each!(|i| _mm256_mul_ps(r[i], r[i]));
        let f = each!(|i| _mm256_fnmadd_ps(tr[i], r2[i], four));
        r = each!(|i| _mm256_mul_ps(_mm256_mul_ps(r[i], f[i]), third));
    }
    let r2 = each!(|i| _mm256_mul_ps(r[i], r[i]));
    let y = each!(|i| _mm256_mul_ps(t[i], r2[i]));
    let residual = each!(|i| _mm256_fnmadd_ps(_mm256_mul_ps(y[i], y[i]), y[i], t[i]));
    let inf = _mm256_set1_ps(f32::INFINITY);
    each!(|i| {
        let root = _mm256_fmadd_ps(residual[i], _mm256_mul_ps(r2[i], third), y[i]);
        // +inf: the step's inf - inf is NaN.
        _mm256_blendv_ps(root, t[i], _mm256_cmp_ps::<_CMP_EQ_OQ>(t[i], inf))
    })
}

/// The XYZ / L*a*b* kernel on two steps of eight pixels, `[R, G, B, R, G,
/// B]`. `inv_white` is `1 / white`, once per task.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn kernel_lab(k: &LabKernel, inv_white: [f32; 3], px: V) -> V {
    let px = if k.decode { srgb_decode(px) } else { px };
    let xyz = each!(|i| {
        let p = i - i % 3;
        affine_row(&k.xyz, i % 3, px[p], px[p + 1], px[p + 2])
    });
    let Some((_, lk)) = &k.lab else {
        return xyz;
    };
    let t = each!(|i| _mm256_mul_ps(xyz[i], _mm256_set1_ps(inv_white[i % 3])));
    let root = cbrt(t);
    // f(t): the cube root above ε, the line below (NaN: the line, so NaN).
    let (slope, offset) = (_mm256_set1_ps(lk.slope), _mm256_set1_ps(16.0 / 116.0));
    let epsilon = _mm256_set1_ps(lk.epsilon);
    let f = each!(|i| _mm256_blendv_ps(
        _mm256_fmadd_ps(slope, t[i], offset),
        root[i],
        _mm256_cmp_ps::<_CMP_GT_OQ>(t[i], epsilon)
    ));
    each!(|i| {
        let p = i - i % 3;
        let (fx, fy, fz) = (f[p], f[p + 1], f[p + 2]);
        match i % 3 {
            0 => _mm256_fmsub_ps(_mm256_set1_ps(116.0), fy, _mm256_set1_ps(16.0)),
            1 => _mm256_mul_ps(_mm256_set1_ps(500.0), _mm256_sub_ps(fx, fy)),
            _ => _mm256_mul_ps(_mm256_set1_ps(200.0), _mm256_sub_ps(fy, fz)),
        }
    })
}

/// One task of the XYZ / L*a*b* kernel (16 pixels per step).
#[target_feature(enable = "avx2,fma")]
pub(super) fn task_lab(src: &[f32], dst: &mut [MaybeUninit<f32>], k: &LabKernel, bgr: bool) {
    let k = *k;
    let inv_white = inverse_white(&k);
    for_blocks!(src, dst, 48, 0.0f32, |s| {
        let [a, b] = bytemuck::cast_ref::<[f32; 48], [[f32; 24]; 2]>(s);
        let [mut p, mut q] = [deinterleave_f32(a), deinterleave_f32(b)];
        if bgr {
            p.swap(0, 2);
            q.swap(0, 2);
        }
        let v = kernel_lab(&k, inv_white, [p[0], p[1], p[2], q[0], q[1], q[2]]);
        bytemuck::cast::<[[f32; 24]; 2], [f32; 48]>([
            interleave_f32([v[0], v[1], v[2]]),
            interleave_f32([v[3], v[4], v[5]]),
        ])
    });
}

/// How the 8-bit XYZ / L*a*b* kernel reads a sample `v`: `v / 255`, or
/// the sRGB decode of it looked up (the scalar path's values; the kernel
/// then has its own decode off).
#[derive(Clone, Copy)]
pub(super) enum Unit8<'a> {
    Linear,
    Decoded(&'a [f32; 256]),
}

/// 32 pixels of 8-bit RGB through [`kernel_lab`] on `v / 255` (or its
/// decode, per `unit`): twelve vectors of interleaved outputs (pixel
/// order, three samples a pixel).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn lab_block_u8(
    block: &[u8; 96],
    k: &LabKernel,
    inv_white: [f32; 3],
    bgr: bool,
    unit: Unit8<'_>,
) -> [__m256; 12] {
    let unit: [__m256; 12] = match unit {
        Unit8::Decoded(table) => {
            bytemuck::cast::<[f32; 96], _>(std::array::from_fn(|i| table[usize::from(block[i])]))
        }
        Unit8::Linear => units(bytemuck::cast_ref(block)),
    };
    let mut out = [_mm256_setzero_ps(); 12];
    for step in 0..2 {
        let part = |p: usize| -> [f32; 24] {
            let v = [unit[3 * p], unit[3 * p + 1], unit[3 * p + 2]];
            bytemuck::cast(v)
        };
        let [mut p, mut q] = [
            deinterleave_f32(&part(2 * step)),
            deinterleave_f32(&part(2 * step + 1)),
        ];
        if bgr {
            p.swap(0, 2);
            q.swap(0, 2);
        }
        let v = kernel_lab(k, inv_white, [p[0], p[1], p[2], q[0], q[1], q[2]]);
        for (h, px) in [[v[0], v[1], v[2]], [v[3], v[4], v[5]]]
            .into_iter()
            .enumerate()
        {
            let o: [__m256; 3] = bytemuck::cast(interleave_f32(px));
            out[6 * step + 3 * h..6 * step + 3 * h + 3].copy_from_slice(&o);
        }
    }
    out
}

/// `1 / white` of the kernel's L*a*b* (ones for XYZ).
fn inverse_white(k: &LabKernel) -> [f32; 3] {
    match &k.lab {
        Some((w, _)) => w.map(|c| 1.0 / c),
        None => [1.0; 3],
    }
}

/// One task of the XYZ / L*a*b* kernel on 8-bit RGB (32 pixels per step)
/// to float.
#[target_feature(enable = "avx2,fma")]
pub(super) fn task_lab_u8_f32(
    src: &[u8],
    dst: &mut [MaybeUninit<f32>],
    k: &LabKernel,
    bgr: bool,
    unit: Unit8<'_>,
) {
    let k = *k;
    let inv_white = inverse_white(&k);
    for_blocks!(src, dst, 96, 0u8, |s| {
        bytemuck::cast::<[__m256; 12], [f32; 96]>(lab_block_u8(s, &k, inv_white, bgr, unit))
    });
}

/// As [`task_lab_u8_f32`] to 8-bit samples, `round(x scale[c] + offset[c])`
/// clamped to 0..255 (OpenCV's 8-bit L*a*b*).
#[target_feature(enable = "avx2,fma")]
pub(super) fn task_lab_u8(
    src: &[u8],
    dst: &mut [MaybeUninit<u8>],
    k: &LabKernel,
    bgr: bool,
    unit: Unit8<'_>,
    (scale, offset): ([f32; 3], [f32; 3]),
) {
    let k = *k;
    let inv_white = inverse_white(&k);
    // Lane t of interleaved vector j holds channel (8 j + t) % 3: three patterns.
    let pattern = |c: [f32; 3], j: usize| -> __m256 {
        bytemuck::cast::<[f32; 8], __m256>(std::array::from_fn(|t| c[(8 * j + t) % 3]))
    };
    let s = [0, 1, 2].map(|j| pattern(scale, j));
    let o = [0, 1, 2].map(|j| pattern(offset, j));
    let (zero, top) = (_mm256_setzero_ps(), _mm256_set1_ps(255.0));
    for_blocks!(src, dst, 96, 0u8, |b| {
        let v = lab_block_u8(b, &k, inv_white, bgr, unit);
        let e: [__m256; 12] = std::array::from_fn(|j| {
            let x = round_half_away(_mm256_add_ps(_mm256_mul_ps(v[j], s[j % 3]), o[j % 3]));
            _mm256_min_ps(_mm256_max_ps(x, zero), top)
        });
        // Whole numbers in 0..255: the conversions and the packs are exact.
        let q: [[u8; 32]; 3] = std::array::from_fn(|i| {
            bytemuck::cast(narrow([e[4 * i], e[4 * i + 1], e[4 * i + 2], e[4 * i + 3]]))
        });
        bytemuck::cast::<[[u8; 32]; 3], [u8; 96]>(q)
    });
}

// ---- grey -----------------------------------------------------------------

/// `f32::max(a, b)` as LLVM lowers it on x86: `b` where `a` is NaN, else
/// `maxps(b, a)`, which gives `a` where `b` is NaN or the two are equal
/// (zeros of either sign: `a`).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn max_num(a: __m256, b: __m256) -> __m256 {
    _mm256_blendv_ps(_mm256_max_ps(b, a), b, _mm256_cmp_ps::<_CMP_UNORD_Q>(a, a))
}

/// `f32::min(a, b)`, as [`max_num`].
#[inline]
#[target_feature(enable = "avx2,fma")]
fn min_num(a: __m256, b: __m256) -> __m256 {
    _mm256_blendv_ps(_mm256_min_ps(b, a), b, _mm256_cmp_ps::<_CMP_UNORD_Q>(a, a))
}

/// [`Grey::apply`] of eight pixels, its operations in its order (`NAN`:
/// the input may hold NaN, which `f32::max` and `min` step over).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn grey8<const NAN: bool>(kind: Grey, [r, g, b]: [__m256; 3]) -> __m256 {
    let max_num = |a, b| {
        if NAN {
            max_num(a, b)
        } else {
            _mm256_max_ps(b, a)
        }
    };
    let min_num = |a, b| {
        if NAN {
            min_num(a, b)
        } else {
            _mm256_min_ps(b, a)
        }
    };
    let mul = |w: f32, x: __m256| _mm256_mul_ps(_mm256_set1_ps(w), x);
    let dot = |w: [f32; 3]| _mm256_add_ps(_mm256_add_ps(mul(w[0], r), mul(w[1], g)), mul(w[2], b));
    match kind {
        Grey::Lightness => {
            let max = max_num(max_num(r, g), b);
            let min = min_num(min_num(r, g), b);
            mul(0.5, _mm256_add_ps(max, min))
        }
        Grey::Average => _mm256_div_ps(_mm256_add_ps(_mm256_add_ps(r, g), b), _mm256_set1_ps(3.0)),
        Grey::Luminosity => dot([0.21, 0.72, 0.07]),
        Grey::Bt601 => dot(crate::standards::BT601),
        Grey::Bt709 => dot(crate::standards::BT709),
    }
}

/// `scalar::round_half_away` (`f32::round`): truncation, then the half step.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn round_half_away(x: __m256) -> __m256 {
    let t = _mm256_round_ps::<{ _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC }>(x);
    let d = _mm256_sub_ps(x, t);
    let one = _mm256_set1_ps(1.0);
    let up = _mm256_and_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(d, _mm256_set1_ps(0.5)), one);
    let down = _mm256_and_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(d, _mm256_set1_ps(-0.5)), one);
    _mm256_sub_ps(_mm256_add_ps(t, up), down)
}

/// `v / 255` of whole numbers 0..255, correctly rounded (the scalar path's
/// values, tested for all 256) without a division: the product with the
/// rounded reciprocal, then one correction by its exact remainder.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(super) fn unit255(v: __m256) -> __m256 {
    let r = _mm256_set1_ps(1.0 / 255.0);
    let q = _mm256_mul_ps(v, r);
    let rem = _mm256_fnmadd_ps(q, _mm256_set1_ps(255.0), v);
    _mm256_fmadd_ps(rem, r, q)
}

/// Each run of eight bytes as eight floats `v / 255` ([`unit255`]), in
/// sample order.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn units<const N: usize>(bytes: &[[u8; 8]; N]) -> [__m256; N] {
    std::array::from_fn(|j| {
        let x = _mm_cvtsi64_si128(i64::from_le_bytes(bytes[j]));
        unit255(_mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(x)))
    })
}

/// Grey of 8-bit RGB: 32 pixels (as `v / 255`, the scalar path's values)
/// to 32 grey values.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn grey_block_u8(block: &[u8; 96], k: &GreyKernel) -> [[f32; 8]; 4] {
    let ch = deinterleave_u8(block, k.bgr);
    let (r, g, b) = (widen(ch[0]), widen(ch[1]), widen(ch[2]));
    let unit = |x: __m256| unit255(x);
    let mut out = [[0.0; 8]; 4];
    for (q, o) in out.iter_mut().enumerate() {
        let y = grey8::<false>(k.kind, [unit(r[q]), unit(g[q]), unit(b[q])]);
        *o = bytemuck::cast(y);
    }
    out
}

/// One task of the grey kernel on 8-bit RGB `src` (32 pixels per step)
/// to 8-bit grey, `round(x scale)` (`scale` > 0: the grey of 8-bit input is
/// a number >= 0, so the rounding's half step is only up and the clamp only
/// at 255, which the packs do).
#[target_feature(enable = "avx2,fma")]
pub(super) fn task_grey_u8(src: &[u8], dst: &mut [MaybeUninit<u8>], k: &GreyKernel, scale: f32) {
    let scale = _mm256_set1_ps(scale);
    let (half, one) = (_mm256_set1_ps(0.5), _mm256_set1_ps(1.0));
    for_blocks!(src => 96, dst => 32, 0u8, |s| {
        let y = grey_block_u8(s, k).map(|v| {
            let x = _mm256_mul_ps(bytemuck::cast(v), scale);
            let t = _mm256_round_ps::<{ _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC }>(x);
            let up = _mm256_and_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(_mm256_sub_ps(x, t), half), one);
            _mm256_add_ps(t, up)
        });
        // Whole numbers >= 0: the conversion is exact, the packs saturate at 255.
        bytemuck::cast::<__m256i, [u8; 32]>(narrow(y))
    });
}

/// As [`task_grey_u8`] to float grey.
#[target_feature(enable = "avx2,fma")]
pub(super) fn task_grey_u8_f32(src: &[u8], dst: &mut [MaybeUninit<f32>], k: &GreyKernel) {
    for_blocks!(src => 96, dst => 32, 0u8, |s| {
        bytemuck::cast::<[[f32; 8]; 4], [f32; 32]>(grey_block_u8(s, k))
    });
}

/// One task of the grey kernel on float RGB `src` (8 pixels per step).
#[target_feature(enable = "avx2,fma")]
pub(super) fn task_grey_f32(src: &[f32], dst: &mut [MaybeUninit<f32>], k: &GreyKernel) {
    for_blocks!(src => 24, dst => 8, 0.0f32, |s| {
        let mut ch = deinterleave_f32(s);
        if k.bgr {
            ch.swap(0, 2);
        }
        bytemuck::cast::<__m256, [f32; 8]>(grey8::<true>(k.kind, ch))
    });
}

// ---- 16-bit ---------------------------------------------------------------

/// `v / 65535` of whole numbers 0..65535, correctly rounded (the scalar
/// path's values, tested for all 65536) without a division, as
/// [`unit255`].
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(super) fn unit65535(v: __m256) -> __m256 {
    let r = _mm256_set1_ps(1.0 / 65535.0);
    let q = _mm256_mul_ps(v, r);
    let rem = _mm256_fnmadd_ps(q, _mm256_set1_ps(65535.0), v);
    _mm256_fmadd_ps(rem, r, q)
}

/// 16-bit samples as floats `v / 65535` ([`unit65535`]), `src` into `dst`
/// (its length), 8 samples per step.
#[target_feature(enable = "avx2,fma")]
pub(super) fn task_unit16(src: &[u16], dst: &mut [MaybeUninit<f32>]) {
    for_blocks!(src, dst, 8, 0u16, |s| {
        let x: __m128i = bytemuck::cast(*s);
        let v = _mm256_cvtepi32_ps(_mm256_cvtepu16_epi32(x));
        bytemuck::cast::<__m256, [f32; 8]>(unit65535(v))
    });
}

/// Per-channel constants `a` laid out for 24 samples interleaved in
/// `channels` (1 or 3) channels: lane i of vector j holds channel
/// (8 j + i) mod `channels`'s.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn per_lane(a: [f32; 3], channels: usize) -> [__m256; 3] {
    std::array::from_fn(|j| {
        bytemuck::cast(std::array::from_fn::<f32, 8, _>(|i| {
            a[(8 * j + i) % channels]
        }))
    })
}

/// The scalar path's 16-bit encoding of float samples interleaved in
/// `channels` (1 or 3) channels: `round_half_away(x scale[k] + offset[k])`
/// for channel `k`, then channel 0 wrapped at 65536 when `hue` (the
/// `rem_euclid` of a whole number by a power of two, exact), everything
/// else clamped to 0..65535 (NaN to 0, as the scalar path's `as u16`); 24
/// samples per step.
#[target_feature(enable = "avx2,fma")]
pub(super) fn task_encode16(
    src: &[f32],
    dst: &mut [MaybeUninit<u16>],
    channels: usize,
    (scale, offset): ([f32; 3], [f32; 3]),
    hue: bool,
) {
    let per_lane = |a| per_lane(a, channels);
    let all = f32::from_bits(u32::MAX);
    let (s, o) = (per_lane(scale), per_lane(offset));
    let wrap = per_lane([if hue { all } else { 0.0 }, 0.0, 0.0]);
    let (zero, top) = (_mm256_setzero_ps(), _mm256_set1_ps(65535.0));
    let (period, inv) = (_mm256_set1_ps(65536.0), _mm256_set1_ps(1.0 / 65536.0));
    for_blocks!(src, dst, 24, 0.0f32, |blk| {
        let v: [__m256; 3] = bytemuck::cast(*blk);
        let q: [__m256i; 3] = std::array::from_fn(|j| {
            let x = round_half_away(_mm256_add_ps(_mm256_mul_ps(v[j], s[j]), o[j]));
            let below = _mm256_mul_ps(_mm256_floor_ps(_mm256_mul_ps(x, inv)), period);
            let wrapped = _mm256_sub_ps(x, below);
            // `maxps` gives its second operand where the first is NaN.
            let clamped = _mm256_min_ps(_mm256_max_ps(x, zero), top);
            _mm256_cvttps_epi32(_mm256_blendv_ps(clamped, wrapped, wrap[j]))
        });
        // Dwords to words (saturating: NaN's 0x80000000 becomes 0), back
        // in sample order.
        let ab = _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_packus_epi32(q[0], q[1]));
        let c = _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_packus_epi32(q[2], q[2]));
        let (ab, c): ([u16; 16], [u16; 16]) = (bytemuck::cast(ab), bytemuck::cast(c));
        std::array::from_fn::<u16, 24, _>(|i| if i < 16 { ab[i] } else { c[i - 16] })
    });
}

// ---- Inverse conversions ----------------------------------------------------

/// The inverse of HSV or HSL (`hsl`; `hls`: OpenCV's H L S order), the
/// hue first multiplied by `hue_scale` (scikit-image's 0..1 hue: 360).
#[derive(Debug, Clone, Copy)]
pub(super) struct HueInverse {
    pub hsl: bool,
    pub hls: bool,
    pub hue_scale: f32,
}

/// Of eight pixels `[h, a, b]`: `scalar::rgb_from_hsv` / `rgb_from_hsl`,
/// their operations in their order, where every hue is in `[0, 360)` (the
/// wrap then leaves it as it is); `None` otherwise (the caller takes the
/// scalar formula for the eight).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn hue_inverse8(k: &HueInverse, [h, a, b]: [__m256; 3]) -> Option<[__m256; 3]> {
    let h = if k.hls {
        h
    } else {
        _mm256_mul_ps(h, _mm256_set1_ps(k.hue_scale))
    };
    let inside = _mm256_and_ps(
        _mm256_cmp_ps::<_CMP_GE_OQ>(h, _mm256_setzero_ps()),
        _mm256_cmp_ps::<_CMP_LT_OQ>(h, _mm256_set1_ps(360.0)),
    );
    if _mm256_movemask_ps(inside) != 0xFF {
        return None;
    }
    let one = _mm256_set1_ps(1.0);
    let hp = _mm256_div_ps(h, _mm256_set1_ps(60.0));
    let fl = _mm256_floor_ps(hp);
    // `floor as i32` then `rem_euclid(6)`: 0..=6 here, 6 meaning 0.
    let i = _mm256_cvttps_epi32(fl);
    let six = _mm256_set1_epi32(6);
    let i = _mm256_andnot_si256(_mm256_cmpeq_epi32(i, six), i);
    let is = |n: i32| _mm256_castsi256_ps(_mm256_cmpeq_epi32(i, _mm256_set1_epi32(n)));
    // Per sector (0..5) the value of each output channel.
    let pick = |v: [__m256; 6]| {
        let mut out = v[5];
        for (n, x) in v.iter().enumerate().take(5) {
            out = _mm256_blendv_ps(out, *x, is(n as i32));
        }
        out
    };
    if !k.hsl {
        let (s, v) = (a, b);
        let f = _mm256_sub_ps(hp, fl);
        let p = _mm256_mul_ps(v, _mm256_sub_ps(one, s));
        let q = _mm256_mul_ps(v, _mm256_sub_ps(one, _mm256_mul_ps(s, f)));
        let t = _mm256_mul_ps(
            v,
            _mm256_sub_ps(one, _mm256_mul_ps(s, _mm256_sub_ps(one, f))),
        );
        return Some([
            pick([v, q, p, p, t, v]),
            pick([t, v, v, q, p, p]),
            pick([p, p, t, v, v, q]),
        ]);
    }
    let (s, l) = if k.hls { (b, a) } else { (a, b) };
    let sign = _mm256_set1_ps(-0.0);
    let abs = |x: __m256| _mm256_andnot_ps(sign, x);
    let two = _mm256_set1_ps(2.0);
    let c = _mm256_mul_ps(
        _mm256_sub_ps(one, abs(_mm256_sub_ps(_mm256_mul_ps(two, l), one))),
        s,
    );
    // `hp % 2` of 0 <= hp < 6: hp - 2 trunc(hp / 2), exact.
    let rem = _mm256_sub_ps(
        hp,
        _mm256_mul_ps(
            two,
            _mm256_round_ps::<{ _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC }>(_mm256_mul_ps(
                hp,
                _mm256_set1_ps(0.5),
            )),
        ),
    );
    let x = _mm256_mul_ps(c, _mm256_sub_ps(one, abs(_mm256_sub_ps(rem, one))));
    let m = _mm256_sub_ps(l, _mm256_mul_ps(_mm256_set1_ps(0.5), c));
    let z = _mm256_setzero_ps();
    Some([
        _mm256_add_ps(pick([c, x, z, z, x, c]), m),
        _mm256_add_ps(pick([x, c, c, x, z, z]), m),
        _mm256_add_ps(pick([z, z, x, c, c, x]), m),
    ])
}

/// One task of the HSV / HSL inverse on float samples (8 pixels per step),
/// RGB out (`bgr`: B G R).
#[target_feature(enable = "avx2,fma")]
pub(super) fn task_hue_inverse(
    src: &[f32],
    dst: &mut [MaybeUninit<f32>],
    k: &HueInverse,
    bgr: bool,
) {
    for_blocks!(src, dst, 24, 0.0f32, |s| {
        match hue_inverse8(k, deinterleave_f32(s)) {
            Some(mut ch) => {
                if bgr {
                    ch.swap(0, 2);
                }
                interleave_f32(ch)
            }
            None => {
                let mut o = [0.0f32; 24];
                for (o, p) in o.chunks_exact_mut(3).zip(s.chunks_exact(3)) {
                    let mut rgb = hue_inverse_scalar(k, [p[0], p[1], p[2]]);
                    if bgr {
                        rgb.swap(0, 2);
                    }
                    o.copy_from_slice(&rgb);
                }
                o
            }
        }
    });
}

/// `scalar::inverse`'s formula for HSV / HSL, one pixel.
fn hue_inverse_scalar(k: &HueInverse, [h, a, b]: [f32; 3]) -> [f32; 3] {
    use crate::colour::scalar::{rgb_from_hsl, rgb_from_hsv};
    match (k.hsl, k.hls) {
        (false, _) => rgb_from_hsv(h * k.hue_scale, a, b),
        (true, true) => rgb_from_hsl(h, b, a),
        (true, false) => rgb_from_hsl(h * k.hue_scale, a, b),
    }
}

/// Integer samples of an inverse conversion's input to its float form,
/// `(v - offset[k]) / scale[k]` for channel `k` (the scalar path's
/// operations), 24 samples per step.
#[target_feature(enable = "avx2,fma")]
pub(super) fn task_int_to_float<T: Copy + Default + Into<f32>>(
    src: &[T],
    dst: &mut [MaybeUninit<f32>],
    (scale, offset): ([f32; 3], [f32; 3]),
) {
    let (s, o) = (per_lane(scale, 3), per_lane(offset, 3));
    for_blocks!(src, dst, 24, T::default(), |blk| {
        let v: [f32; 24] = blk.map(Into::into);
        let v: [__m256; 3] = bytemuck::cast(v);
        let q: [__m256; 3] =
            std::array::from_fn(|j| _mm256_div_ps(_mm256_sub_ps(v[j], o[j]), s[j]));
        bytemuck::cast::<[__m256; 3], [f32; 24]>(q)
    });
}

/// Float RGB to 8-bit, `(x 255).round().clamp(0, 255) as u8` (NaN to 0),
/// 32 samples per step.
#[target_feature(enable = "avx2,fma")]
pub(super) fn task_encode8(src: &[f32], dst: &mut [MaybeUninit<u8>]) {
    let (zero, top) = (_mm256_setzero_ps(), _mm256_set1_ps(255.0));
    for_blocks!(src, dst, 32, 0.0f32, |blk| {
        let v: [__m256; 4] = bytemuck::cast(*blk);
        let q: [__m256; 4] = std::array::from_fn(|j| {
            let x = round_half_away(_mm256_mul_ps(v[j], top));
            // `maxps` gives its second operand where the first is NaN.
            _mm256_min_ps(_mm256_max_ps(x, zero), top)
        });
        // Whole numbers in 0..255: the conversions and the packs are exact.
        bytemuck::cast::<__m256i, [u8; 32]>(narrow(q))
    });
}

/// The inverse of XYZ, or of L*a*b* (`lab`: its white and companding
/// constants), to RGB: `rgb` (XYZ -> linear RGB, its rows in the output
/// order), then the sRGB encode when `encode`.
#[derive(Debug, Clone, Copy)]
pub(super) struct LabInverse {
    pub lab: Option<(
        crate::colour::scalar::White,
        crate::colour::scalar::LabConstants,
    )>,
    pub rgb: Affine,
    pub encode: bool,
}

/// [`LabInverse`] on two steps of eight pixels, `[L, a, b, L, a, b]` (or
/// X Y Z): `scalar::xyz_from_lab` and the matrix with the scalar path's
/// operations in its order (its divisions too), so bit-identical to it up
/// to the sRGB encode, which is [`srgb_encode`]'s (within 1e-5 of the
/// scalar path's result, tested; 8- and 16-bit RGB one level apart at
/// rounding ties).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn kernel_lab_inverse(k: &LabInverse, px: V) -> V {
    let set = _mm256_set1_ps;
    let xyz = match &k.lab {
        None => px,
        Some((white, lk)) => {
            // fy = (L + 16) / 116, fx = fy + a / 500, fz = fy - b / 200.
            let fy = [0, 3].map(|p| _mm256_div_ps(_mm256_add_ps(px[p], set(16.0)), set(116.0)));
            let f = each!(|i| {
                let fy = fy[i / 3];
                match i % 3 {
                    0 => _mm256_add_ps(fy, _mm256_div_ps(px[i + 1], set(500.0))),
                    1 => fy,
                    _ => _mm256_sub_ps(fy, _mm256_div_ps(px[i], set(200.0))),
                }
            });
            // f³ above ε, the line below (NaN: the line, so NaN); times the white.
            let (offset, slope, epsilon) = (set(16.0 / 116.0), set(lk.slope), set(lk.epsilon));
            each!(|i| {
                let cube = _mm256_mul_ps(_mm256_mul_ps(f[i], f[i]), f[i]);
                let line = _mm256_div_ps(_mm256_sub_ps(f[i], offset), slope);
                let t = _mm256_blendv_ps(line, cube, _mm256_cmp_ps::<_CMP_GT_OQ>(cube, epsilon));
                _mm256_mul_ps(t, set(white[i % 3]))
            })
        }
    };
    let rgb = each!(|i| {
        let p = i - i % 3;
        affine_row(&k.rgb, i % 3, xyz[p], xyz[p + 1], xyz[p + 2])
    });
    if k.encode { srgb_encode(rgb) } else { rgb }
}

/// One task of the XYZ / L*a*b* inverse on float samples (16 pixels per
/// step), RGB out in the order of `k.rgb`'s rows.
#[target_feature(enable = "avx2,fma")]
pub(super) fn task_lab_inverse(src: &[f32], dst: &mut [MaybeUninit<f32>], k: &LabInverse) {
    let k = *k;
    for_blocks!(src, dst, 48, 0.0f32, |s| {
        let [a, b] = bytemuck::cast_ref::<[f32; 48], [[f32; 24]; 2]>(s);
        let [p, q] = [deinterleave_f32(a), deinterleave_f32(b)];
        let v = kernel_lab_inverse(&k, [p[0], p[1], p[2], q[0], q[1], q[2]]);
        bytemuck::cast::<[[f32; 24]; 2], [f32; 48]>([
            interleave_f32([v[0], v[1], v[2]]),
            interleave_f32([v[3], v[4], v[5]]),
        ])
    });
}
