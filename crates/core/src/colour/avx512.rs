//! AVX-512 (F, BW, VBMI) kernels for 8-bit HSV and Y'CbCr on interleaved
//! RGB, 64 pixels per step.
//!
//! The work per step: three 64-byte loads, the channels separated by two
//! two-source byte permutes each (`vpermt2b`), max / min / chroma and the
//! hue-sector masks on 64 bytes at once, then 16-lane float arithmetic for
//! the divisions (one reciprocal per pixel, of `v · d`), the results packed
//! back with saturation and interleaved by two permutes per output vector.
//! The same float formulas as the AVX2 kernels, so both agree with the
//! scalar path to one level at rounding ties (tested on all 2^24 colours).
//!
//! As in [`super::avx2`], the only `unsafe` is the call of a
//! `#[target_feature]` function after the CPU was checked (by the caller)
//! and the uninitialised output; loads and stores are `bytemuck` casts.
#![allow(unsafe_code)]

use super::avx2::U8Kernel;
use std::arch::x86_64::*;
use std::mem::MaybeUninit;

/// Whether the kernels can run here.
pub(super) fn available() -> bool {
    is_x86_feature_detected!("avx512f")
        && is_x86_feature_detected!("avx512bw")
        && is_x86_feature_detected!("avx512vbmi")
}

/// Pixels per step.
const N: usize = 64;
/// Bytes per step.
const B: usize = 3 * N;

/// `vpermt2b` index pairs that gather channel `ch` of 64 interleaved pixels
/// from three 64-byte vectors: the first from vectors 0 and 1, the second
/// from that result and vector 2.
const fn gather_index(ch: usize) -> [[u8; 64]; 2] {
    let mut first = [0u8; 64];
    let mut second = [0u8; 64];
    let mut i = 0;
    while i < 64 {
        let p = 3 * i + ch;
        if p < 128 {
            first[i] = p as u8;
            second[i] = i as u8;
        } else {
            second[i] = (64 + p - 128) as u8;
        }
        i += 1;
    }
    [first, second]
}

/// The byte where [`pack`] leaves pixel `p` of a 64-pixel step.
const fn packed_position(p: usize) -> usize {
    // Quarter q (dwords of pixels 16q..), 128-bit lane l, element e.
    let (q, l, e) = (p / 16, (p % 16) / 4, p % 4);
    16 * l + 4 * q + e
}

/// `vpermt2b` index pairs building output vector `o` (bytes 64o..64o+63 of
/// the interleaved step) from channels 0 and 1 (positions per `packed0`,
/// `packed1`), then channel 2 (positions per `packed2`).
const fn scatter_index(o: usize, packed: [bool; 3]) -> [[u8; 64]; 2] {
    let mut first = [0u8; 64];
    let mut second = [0u8; 64];
    let mut t = 0;
    while t < 64 {
        let j = 64 * o + t;
        let (i, ch) = (j / 3, j % 3);
        let at = if packed[ch] { packed_position(i) } else { i };
        if ch == 2 {
            second[t] = (64 + at) as u8;
        } else {
            first[t] = (at + 64 * ch) as u8;
            second[t] = t as u8;
        }
        t += 1;
    }
    [first, second]
}

/// `vpermb` indices putting bytes 16q..16q+15 into the low byte of each dword.
const fn widen_index(q: usize) -> [u8; 64] {
    let mut m = [0u8; 64];
    let mut j = 0;
    while j < 16 {
        m[4 * j] = (16 * q + j) as u8;
        j += 1;
    }
    m
}

const GATHER: [[[u8; 64]; 2]; 3] = [gather_index(0), gather_index(1), gather_index(2)];
/// HSV: H and S packed, V in pixel order.
const SCATTER_HSV: [[[u8; 64]; 2]; 3] = [
    scatter_index(0, [true, true, false]),
    scatter_index(1, [true, true, false]),
    scatter_index(2, [true, true, false]),
];
/// Affine maps: all three channels packed.
const SCATTER_PACKED: [[[u8; 64]; 2]; 3] = [
    scatter_index(0, [true; 3]),
    scatter_index(1, [true; 3]),
    scatter_index(2, [true; 3]),
];
const WIDEN: [[u8; 64]; 4] = [widen_index(0), widen_index(1), widen_index(2), widen_index(3)];
/// Every fourth byte: the low bytes of the dwords.
const LOW_BYTES: __mmask64 = 0x1111_1111_1111_1111;

#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn vec(bytes: [u8; 64]) -> __m512i {
    bytemuck::cast(bytes)
}

/// Channels R, G, B of the 64 pixels of `block`.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn deinterleave(block: &[u8; B], bgr: bool) -> [__m512i; 3] {
    let part = |k: usize| -> __m512i {
        let b: [u8; 64] = block[64 * k..64 * k + 64].try_into().unwrap_or([0; 64]);
        vec(b)
    };
    let v = [part(0), part(1), part(2)];
    let ch = |c: usize| {
        let t = _mm512_permutex2var_epi8(v[0], vec(GATHER[c][0]), v[1]);
        _mm512_permutex2var_epi8(t, vec(GATHER[c][1]), v[2])
    };
    let (r, g, b) = (ch(0), ch(1), ch(2));
    if bgr { [b, g, r] } else { [r, g, b] }
}

/// The interleaved step from three channel vectors laid out per `scatter`.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn interleave(ch: [__m512i; 3], scatter: &[[[u8; 64]; 2]; 3]) -> [u8; B] {
    let mut out = [0u8; B];
    for (o, idx) in scatter.iter().enumerate() {
        let t = _mm512_permutex2var_epi8(ch[0], vec(idx[0]), ch[1]);
        let x: [u8; 64] = bytemuck::cast(_mm512_permutex2var_epi8(t, vec(idx[1]), ch[2]));
        out[64 * o..64 * o + 64].copy_from_slice(&x);
    }
    out
}

/// Bytes 16q..16q+15 of `x` as 16 floats.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn widen(x: __m512i, q: usize) -> __m512i {
    _mm512_maskz_permutexvar_epi8(LOW_BYTES, vec(WIDEN[q]), x)
}

/// Four vectors of 16 dwords -> 64 bytes, saturated to 0..255, pixel `p` at
/// byte [`packed_position`]`(p)`.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn pack(q: [__m512i; 4]) -> __m512i {
    let ab = _mm512_packs_epi32(q[0], q[1]);
    let cd = _mm512_packs_epi32(q[2], q[3]);
    _mm512_packus_epi16(ab, cd)
}

/// Rounds `x >= 0`, half up, as dwords, for `x` a rational `n / m` with
/// `m <= 765` computed to ~1e-6 relative: such a value is either a tie or
/// at least 1 / 1530 from one, so truncating `x + 1/2 + 2^-12` rounds the
/// exact fraction correctly (ties up, as OpenCV's integer formulas do),
/// where `f32::round` of the float value would go either way at a tie.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn round_pos(x: __m512) -> __m512i {
    _mm512_cvttps_epi32(_mm512_add_ps(x, _mm512_set1_ps(0.5 + 1.0 / 4096.0)))
}

/// The low 16 bits of a 64-bit mask from bit `16 q`.
#[inline]
fn quarter(m: __mmask64, q: usize) -> __mmask16 {
    (m >> (16 * q)) as __mmask16
}

/// HSV of one step: V = max, S = 255 d / V, H = the sector's hue in
/// degrees times `hue_factor`, wrapped at `period`.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn block_hsv(block: &[u8; B], bgr: bool, hue_factor: f32, period: i32) -> [u8; B] {
    let [r, g, b] = deinterleave(block, bgr);
    let v = _mm512_max_epu8(_mm512_max_epu8(r, g), b);
    let d = _mm512_sub_epi8(v, _mm512_min_epu8(_mm512_min_epu8(r, g), b));
    let is_r = _mm512_cmpeq_epu8_mask(v, r);
    let is_g = _mm512_cmpeq_epu8_mask(v, g) & !is_r;
    // The hue's difference a - c: red sector g - b, green b - r, blue r - g.
    let a = _mm512_mask_blend_epi8(is_r, _mm512_mask_blend_epi8(is_g, r, b), g);
    let c = _mm512_mask_blend_epi8(is_r, _mm512_mask_blend_epi8(is_g, g, r), b);
    let one = _mm512_set1_ps(1.0);
    let two = _mm512_set1_ps(2.0);
    let k255 = _mm512_set1_ps(255.0);
    let k_hue = _mm512_set1_ps(60.0 * hue_factor / 255.0);
    let green = _mm512_set1_ps(120.0 * hue_factor);
    let blue = _mm512_set1_ps(240.0 * hue_factor);
    let full = _mm512_set1_ps(360.0 * hue_factor);
    let period = _mm512_set1_epi32(period);
    let mut hq = [_mm512_setzero_si512(); 4];
    let mut sq = [_mm512_setzero_si512(); 4];
    for q in 0..4 {
        let vf = _mm512_cvtepi32_ps(widen(v, q));
        let df = _mm512_cvtepi32_ps(widen(d, q));
        let nf = _mm512_cvtepi32_ps(_mm512_sub_epi32(widen(a, q), widen(c, q)));
        // 255 / (v d) from the 14-bit estimate and one Newton step (~28 bits);
        // at d = 0 the numerators below are 0 too.
        let vd = _mm512_max_ps(_mm512_mul_ps(vf, df), one);
        let e = _mm512_rcp14_ps(vd);
        let inv = _mm512_mul_ps(_mm512_mul_ps(e, k255), _mm512_fnmadd_ps(vd, e, two));
        let s = _mm512_mul_ps(_mm512_mul_ps(df, df), inv);
        let sector = _mm512_maskz_mov_ps(
            !quarter(is_r, q),
            _mm512_mask_blend_ps(quarter(is_g, q), blue, green),
        );
        let h = _mm512_fmadd_ps(
            _mm512_mul_ps(nf, vf),
            _mm512_mul_ps(inv, k_hue),
            sector,
        );
        let neg = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(h, _mm512_setzero_ps());
        let h = round_pos(_mm512_mask_add_ps(h, neg, h, full));
        let wrap = _mm512_cmpge_epi32_mask(h, period);
        hq[q] = _mm512_mask_sub_epi32(h, wrap, h, period);
        sq[q] = round_pos(s);
    }
    interleave([pack(hq), pack(sq), v], &SCATTER_HSV)
}

/// `m · rgb + o` of one step (0..255 units, rounded to nearest, saturated).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn block_affine(block: &[u8; B], bgr: bool, m: &[[f32; 3]; 3], o: &[f32; 3]) -> [u8; B] {
    let [r, g, b] = deinterleave(block, bgr);
    let mut rows = [[_mm512_setzero_si512(); 4]; 3];
    for q in 0..4 {
        let rf = _mm512_cvtepi32_ps(widen(r, q));
        let gf = _mm512_cvtepi32_ps(widen(g, q));
        let bf = _mm512_cvtepi32_ps(widen(b, q));
        for (j, row) in rows.iter_mut().enumerate() {
            let acc = _mm512_fmadd_ps(_mm512_set1_ps(m[j][0]), rf, _mm512_set1_ps(o[j]));
            let acc = _mm512_fmadd_ps(_mm512_set1_ps(m[j][1]), gf, acc);
            row[q] = _mm512_cvtps_epi32(_mm512_fmadd_ps(_mm512_set1_ps(m[j][2]), bf, acc));
        }
    }
    interleave([pack(rows[0]), pack(rows[1]), pack(rows[2])], &SCATTER_PACKED)
}

/// One task: `kernel` over `src` into `dst` (the same length, a multiple of 3).
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
pub(super) fn task_u8(src: &[u8], dst: &mut [MaybeUninit<u8>], kernel: &U8Kernel, bgr: bool) {
    match *kernel {
        U8Kernel::Hsv { hue_factor, period } => {
            let period = period as i32;
            for_blocks!(src, dst, B, 0u8, |s| block_hsv(s, bgr, hue_factor, period));
        }
        U8Kernel::Affine { m, o } => {
            for_blocks!(src, dst, B, 0u8, |s| block_affine(s, bgr, &m, &o));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn permutation_tables_are_consistent() {
        // Gather: channel c, pixel i comes from byte 3i + c.
        for c in 0..3 {
            for i in 0..64 {
                let p = 3 * i + c;
                let [f, s] = GATHER[c];
                let from = if s[i] >= 64 {
                    128 + (s[i] - 64) as usize
                } else {
                    f[s[i] as usize] as usize
                };
                assert_eq!(from, p);
            }
        }
        // The packed positions are a permutation of 0..64.
        let mut seen = [false; 64];
        for p in 0..64 {
            seen[packed_position(p)] = true;
        }
        assert!(seen.iter().all(|&x| x));
    }
}
