//! AVX-512 (F, BW, VBMI) kernels on interleaved RGB: 8-bit HSV, HSL and
//! Y'CbCr, 64 pixels per step, and float32 HSV, HSL and Y'CbCr, 16 pixels
//! per step.
//!
//! The float kernels are the AVX2 ones on 16 lanes: the scalar path's
//! operations in its order, no fused multiply-add, so bit-identical to it.
//!
//! The work per step: three 64-byte loads, the channels separated by two
//! two-source byte permutes each (`vpermt2b`), max / min / chroma and the
//! hue-sector masks on 64 bytes at once, then 16-lane float arithmetic for
//! the divisions (one reciprocal per pixel, of `v · d`), the results packed
//! back with saturation and interleaved by two permutes per output vector.
//! The exact rationals are rounded half up exactly (see [`round_pos`]), so
//! the kernels agree with the scalar path (which rounds float values of
//! `v / 255`) except at rounding ties, by one level (tested on all 2^24
//! colours).
//!
//! Outputs of [`STREAM_MIN`] bytes and more are written with non-temporal
//! full-line stores. The `unsafe` here: those stores (raw pointers into the
//! destination step, 64-byte aligned by the head split of `steps!`), the
//! call of a `#[target_feature]` function after the CPU was checked (by the
//! caller) and the uninitialised output; loads and ordinary stores are
//! `bytemuck` casts.

use super::{F32Kernel, LabKernel, U8Kernel};
use crate::colour::scalar::Affine;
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

/// Two-source permute index pairs (`vpermt2b` / `vpermt2ps` over vectors
/// of `L` lanes) that gather channel `ch` of `L` interleaved pixels from
/// three vectors: the first from vectors 0 and 1, the second from that
/// result and vector 2.
const fn gather_index<const L: usize>(ch: usize) -> [[u32; L]; 2] {
    let mut first = [0u32; L];
    let mut second = [0u32; L];
    let mut i = 0;
    while i < L {
        let p = 3 * i + ch;
        if p < 2 * L {
            first[i] = p as u32;
            second[i] = i as u32;
        } else {
            second[i] = (p - L) as u32;
        }
        i += 1;
    }
    [first, second]
}

/// The same indices as bytes (for `vpermt2b`, `L <= 128`).
const fn bytes_of<const L: usize>(m: [[u32; L]; 2]) -> [[u8; L]; 2] {
    let mut out = [[0u8; L]; 2];
    let mut k = 0;
    while k < 2 * L {
        out[k / L][k % L] = m[k / L][k % L] as u8;
        k += 1;
    }
    out
}

/// The byte where [`pack`] leaves pixel `p` of a 64-pixel step.
const fn packed_position(p: usize) -> usize {
    // Quarter q (dwords of pixels 16q..), 128-bit lane l, element e.
    let (q, l, e) = (p / 16, (p % 16) / 4, p % 4);
    16 * l + 4 * q + e
}

/// Permute index pairs building output vector `o` (lanes `L o..L o + L` of
/// the interleaved step) from channels 0 and 1, then channel 2; a channel
/// marked `packed` holds pixel `p` at [`packed_position`]`(p)` (8-bit steps
/// only), the others in pixel order.
const fn scatter_index<const L: usize>(o: usize, packed: [bool; 3]) -> [[u32; L]; 2] {
    let mut first = [0u32; L];
    let mut second = [0u32; L];
    let mut t = 0;
    while t < L {
        let j = L * o + t;
        let (i, ch) = (j / 3, j % 3);
        let at = if packed[ch] { packed_position(i) } else { i };
        if ch == 2 {
            second[t] = (L + at) as u32;
        } else {
            first[t] = (at + L * ch) as u32;
            second[t] = t as u32;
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

/// The three channels' index pairs.
const fn gather_table<const L: usize>() -> [[[u32; L]; 2]; 3] {
    [gather_index(0), gather_index(1), gather_index(2)]
}

/// The three output vectors' index pairs.
const fn scatter_table<const L: usize>(packed: [bool; 3]) -> [[[u32; L]; 2]; 3] {
    [
        scatter_index(0, packed),
        scatter_index(1, packed),
        scatter_index(2, packed),
    ]
}

/// A table as bytes.
const fn table_bytes(t: [[[u32; 64]; 2]; 3]) -> [[[u8; 64]; 2]; 3] {
    [bytes_of(t[0]), bytes_of(t[1]), bytes_of(t[2])]
}

const GATHER: [[[u8; 64]; 2]; 3] = table_bytes(gather_table::<64>());
/// HSV and HSL: H and S packed, V or L in pixel order.
const SCATTER_HSV: [[[u8; 64]; 2]; 3] = table_bytes(scatter_table([true, true, false]));
/// HLS: H and S packed, L (the middle channel) in pixel order.
const SCATTER_HLS: [[[u8; 64]; 2]; 3] = table_bytes(scatter_table([true, false, true]));
/// Affine maps: all three channels packed.
const SCATTER_PACKED: [[[u8; 64]; 2]; 3] = table_bytes(scatter_table([true; 3]));
const WIDEN: [[u8; 64]; 4] = [
    widen_index(0),
    widen_index(1),
    widen_index(2),
    widen_index(3),
];
/// Every fourth byte: the low bytes of the dwords.
const LOW_BYTES: __mmask64 = 0x1111_1111_1111_1111;

/// Outputs of at least this many bytes are written with non-temporal
/// (cache-bypassing) full-line stores: they do not fit in the caches, and
/// streaming them saves the read-for-ownership of every line (measured here:
/// a 100 MB write 7.4 ms with ordinary stores, 2.6 ms streamed).
pub(super) const STREAM_MIN: usize = 16 << 20;

/// Elements (a multiple of 3, at most `len`) before the first 64-byte
/// boundary at or after `addr`, for elements of `size` bytes.
fn head_len(addr: usize, size: usize, len: usize) -> usize {
    (0..64)
        .map(|p| 3 * p)
        .find(|&e| (addr + e * size).is_multiple_of(64))
        .unwrap_or(len)
        .min(len)
}

/// One task's loop: `$step` maps a block of `$n` samples to three output
/// vectors. With `$stream`, blocks go out by non-temporal stores (`$nt`)
/// after a head of ordinary stores up to the first 64-byte boundary of
/// `$dst`; the padded tail, and everything without `$stream`, by ordinary
/// stores of `$arr` of the vectors.
macro_rules! steps {
    ($src:expr, $dst:expr, $n:expr, $zero:expr, $stream:expr, $arr:ident, $nt:ident, |$s:ident| $step:expr) => {{
        let (src, dst) = ($src, $dst);
        let size = std::mem::size_of_val(&$zero);
        let head = if $stream {
            head_len(dst.as_ptr() as usize, size, src.len())
        } else {
            src.len()
        };
        let (hs, rs) = src.split_at(head);
        let (hd, rd) = dst.split_at_mut(head);
        for_blocks!(hs, hd, $n, $zero, |$s| $arr($step));
        let mut sc = rs.chunks_exact($n);
        let mut dc = rd.chunks_exact_mut($n);
        for (s, d) in (&mut sc).zip(&mut dc) {
            let (Ok($s), Ok(d)) = (<&[_; $n]>::try_from(s), <&mut [_; $n]>::try_from(d)) else {
                continue;
            };
            $nt(d, $step);
        }
        // Non-temporal stores are weakly ordered: fence them before the task ends.
        _mm_sfence();
        let (ts, td) = (sc.remainder(), dc.into_remainder());
        for_blocks!(ts, td, $n, $zero, |$s| $arr($step));
    }};
}

/// Three vectors as the bytes of one 8-bit step.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn bytes(v: [__m512i; 3]) -> [u8; B] {
    bytemuck::cast(v.map(bytemuck::cast::<__m512i, [u8; 64]>))
}

/// Three vectors as the floats of one float step.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn floats(v: [__m512; 3]) -> [f32; F] {
    bytemuck::cast(v.map(bytemuck::cast::<__m512, [f32; 16]>))
}

/// Non-temporal stores of one 8-bit step to a 64-byte-aligned `dst`.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn stream_u8(dst: &mut [MaybeUninit<u8>; B], v: [__m512i; 3]) {
    let p = dst.as_mut_ptr().cast::<__m512i>();
    debug_assert_eq!(p as usize % 64, 0);
    for (k, x) in v.into_iter().enumerate() {
        // SAFETY: vector k covers bytes 64k..64k + 64 of `dst`, inside it, and
        // `p` is 64-byte aligned (the head split of `steps!` put it there).
        unsafe { _mm512_stream_si512(p.add(k), x) };
    }
}

/// Non-temporal stores of one float step to a 64-byte-aligned `dst`.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn stream_f32(dst: &mut [MaybeUninit<f32>; F], v: [__m512; 3]) {
    let p = dst.as_mut_ptr().cast::<f32>();
    debug_assert_eq!(p as usize % 64, 0);
    for (k, x) in v.into_iter().enumerate() {
        // SAFETY: as in `stream_u8`: floats 16k..16k + 16 of `dst`, aligned.
        unsafe { _mm512_stream_ps(p.add(16 * k), x) };
    }
}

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

/// The interleaved step (three 64-byte vectors) from three channel vectors
/// laid out per `scatter`.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn interleave(ch: [__m512i; 3], scatter: &[[[u8; 64]; 2]; 3]) -> [__m512i; 3] {
    scatter.map(|idx| {
        let t = _mm512_permutex2var_epi8(ch[0], vec(idx[0]), ch[1]);
        _mm512_permutex2var_epi8(t, vec(idx[1]), ch[2])
    })
}

/// Bytes 16q..16q+15 of `x` as 16 floats.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn widen(x: __m512i, q: usize, low: __mmask64) -> __m512i {
    _mm512_maskz_permutexvar_epi8(low, vec(WIDEN[q]), x)
}

/// [`LOW_BYTES`] hidden from the optimiser: with the constant in sight LLVM
/// turns each zero-masked permute into a permute and an `and` (16 more
/// instructions per 8-bit HSV step).
fn low_bytes() -> __mmask64 {
    std::hint::black_box(LOW_BYTES)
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

/// The HSV kernel's constants, broadcast once per task.
#[derive(Clone, Copy)]
struct HsvConst {
    k_hue: __m512,
    green: __m512,
    blue: __m512,
    full: __m512,
    period: __m512i,
    low: __mmask64,
}

impl HsvConst {
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
    fn new(hue_factor: f32, period: f32) -> Self {
        HsvConst {
            k_hue: _mm512_set1_ps(60.0 * hue_factor / 255.0),
            green: _mm512_set1_ps(120.0 * hue_factor),
            blue: _mm512_set1_ps(240.0 * hue_factor),
            full: _mm512_set1_ps(360.0 * hue_factor),
            period: _mm512_set1_epi32(period as i32),
            low: low_bytes(),
        }
    }
}

/// HSV of one step (`&[u8; B]` -> three vectors): V = max, S = 255 d / V,
/// H = the sector's hue in degrees times the hue factor, wrapped at the
/// period. A macro, not a function: as a function LLVM keeps it out of
/// line (it has three call sites in `steps!`), and the call per step with
/// its results through memory costs a third of the time.
macro_rules! block_hsv {
    ($block:expr, $bgr:expr, $c:expr, $mode:expr) => {{
        let c: &HsvConst = $c;
        // 0: HSV; 1: HSL; 2: HLS (a constant at each expansion).
        let mode: u8 = $mode;
        let [r, g, b] = deinterleave($block, $bgr);
        let v = _mm512_max_epu8(_mm512_max_epu8(r, g), b);
        let mn = _mm512_min_epu8(_mm512_min_epu8(r, g), b);
        let d = _mm512_sub_epi8(v, mn);
        let is_r = _mm512_cmpeq_epu8_mask(v, r);
        let is_g = _mm512_cmpeq_epu8_mask(v, g) & !is_r;
        // The hue's difference a - c: red sector g - b, green b - r, blue r - g.
        let a = _mm512_mask_blend_epi8(is_r, _mm512_mask_blend_epi8(is_g, r, b), g);
        let cc = _mm512_mask_blend_epi8(is_r, _mm512_mask_blend_epi8(is_g, g, r), b);
        let mut hq = [_mm512_setzero_si512(); 4];
        let mut sq = [_mm512_setzero_si512(); 4];
        for q in 0..4 {
            let vf = _mm512_cvtepi32_ps(widen(v, q, c.low));
            let df = _mm512_cvtepi32_ps(widen(d, q, c.low));
            let nf = _mm512_cvtepi32_ps(_mm512_sub_epi32(widen(a, q, c.low), widen(cc, q, c.low)));
            // S's denominator: V, or for HSL min(sum, 510 - sum) with sum = max + min
            // = 2v - d (exact integers in float).
            let vf = if mode == 0 {
                vf
            } else {
                let sum = _mm512_sub_ps(_mm512_add_ps(vf, vf), df);
                _mm512_min_ps(sum, _mm512_sub_ps(_mm512_set1_ps(510.0), sum))
            };
            // 255 / (vf d) from the 14-bit estimate and one Newton step (~28 bits);
            // at d = 0 the numerators below are 0 too.
            let vd = _mm512_max_ps(_mm512_mul_ps(vf, df), _mm512_set1_ps(1.0));
            let e = _mm512_rcp14_ps(vd);
            let inv = _mm512_mul_ps(
                _mm512_mul_ps(e, _mm512_set1_ps(255.0)),
                _mm512_fnmadd_ps(vd, e, _mm512_set1_ps(2.0)),
            );
            let s = _mm512_mul_ps(_mm512_mul_ps(df, df), inv);
            let sector = _mm512_maskz_mov_ps(
                !quarter(is_r, q),
                _mm512_mask_blend_ps(quarter(is_g, q), c.blue, c.green),
            );
            let h = _mm512_fmadd_ps(_mm512_mul_ps(nf, vf), _mm512_mul_ps(inv, c.k_hue), sector);
            let neg = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(h, _mm512_setzero_ps());
            let h = round_pos(_mm512_mask_add_ps(h, neg, h, c.full));
            let wrap = _mm512_cmpge_epi32_mask(h, c.period);
            hq[q] = _mm512_mask_sub_epi32(h, wrap, h, c.period);
            sq[q] = round_pos(s);
        }
        match mode {
            0 => interleave([pack(hq), pack(sq), v], &SCATTER_HSV),
            // L = (max + min) / 2 rounded half up, on bytes.
            1 => interleave([pack(hq), pack(sq), _mm512_avg_epu8(v, mn)], &SCATTER_HSV),
            _ => interleave([pack(hq), _mm512_avg_epu8(v, mn), pack(sq)], &SCATTER_HLS),
        }
    }};
}

/// `m · rgb + o` of one step (0..255 units, rounded to nearest, saturated).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn block_affine(
    block: &[u8; B],
    bgr: bool,
    m: &[[f32; 3]; 3],
    o: &[f32; 3],
    low: __mmask64,
) -> [__m512i; 3] {
    let [r, g, b] = deinterleave(block, bgr);
    let mut rows = [[_mm512_setzero_si512(); 4]; 3];
    for q in 0..4 {
        let rf = _mm512_cvtepi32_ps(widen(r, q, low));
        let gf = _mm512_cvtepi32_ps(widen(g, q, low));
        let bf = _mm512_cvtepi32_ps(widen(b, q, low));
        for (j, row) in rows.iter_mut().enumerate() {
            let acc = _mm512_fmadd_ps(_mm512_set1_ps(m[j][0]), rf, _mm512_set1_ps(o[j]));
            let acc = _mm512_fmadd_ps(_mm512_set1_ps(m[j][1]), gf, acc);
            row[q] = _mm512_cvtps_epi32(_mm512_fmadd_ps(_mm512_set1_ps(m[j][2]), bf, acc));
        }
    }
    interleave(
        [pack(rows[0]), pack(rows[1]), pack(rows[2])],
        &SCATTER_PACKED,
    )
}

/// One task: `kernel` over `src` into `dst` (the same length, a multiple
/// of 3); `stream`: store with non-temporal stores.
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
pub(super) fn task_u8(
    src: &[u8],
    dst: &mut [MaybeUninit<u8>],
    kernel: &U8Kernel,
    bgr: bool,
    stream: bool,
) {
    match *kernel {
        U8Kernel::Hsv { hue_factor, period } => {
            let c = HsvConst::new(hue_factor, period);
            steps!(src, dst, B, 0u8, stream, bytes, stream_u8, |s| block_hsv!(
                s, bgr, &c, 0
            ));
        }
        U8Kernel::Hsl {
            hue_factor,
            period,
            hls,
        } => {
            let c = HsvConst::new(hue_factor, period);
            if hls {
                steps!(src, dst, B, 0u8, stream, bytes, stream_u8, |s| block_hsv!(
                    s, bgr, &c, 2
                ));
            } else {
                steps!(src, dst, B, 0u8, stream, bytes, stream_u8, |s| block_hsv!(
                    s, bgr, &c, 1
                ));
            }
        }
        U8Kernel::Affine { m, o } => {
            let low = low_bytes();
            steps!(
                src,
                dst,
                B,
                0u8,
                stream,
                bytes,
                stream_u8,
                |s| block_affine(s, bgr, &m, &o, low)
            );
        }
    }
}

// ---- float32 --------------------------------------------------------------

/// Floats per step.
const F: usize = 48;

const GATHER_F32: [[[u32; 16]; 2]; 3] = gather_table::<16>();
const SCATTER_F32: [[[u32; 16]; 2]; 3] = scatter_table([false; 3]);

#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn idx16(v: [u32; 16]) -> __m512i {
    bytemuck::cast(v)
}

#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn deinterleave_f32(block: &[f32; F], bgr: bool) -> [__m512; 3] {
    let part = |k: usize| -> __m512 {
        let b: [f32; 16] = block[16 * k..16 * k + 16].try_into().unwrap_or([0.0; 16]);
        bytemuck::cast(b)
    };
    let v = [part(0), part(1), part(2)];
    let ch = |c: usize| {
        let t = _mm512_permutex2var_ps(v[0], idx16(GATHER_F32[c][0]), v[1]);
        _mm512_permutex2var_ps(t, idx16(GATHER_F32[c][1]), v[2])
    };
    let (r, g, b) = (ch(0), ch(1), ch(2));
    if bgr { [b, g, r] } else { [r, g, b] }
}

#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn interleave_f32(ch: [__m512; 3]) -> [__m512; 3] {
    SCATTER_F32.map(|idx| {
        let t = _mm512_permutex2var_ps(ch[0], idx16(idx[0]), ch[1]);
        _mm512_permutex2var_ps(t, idx16(idx[1]), ch[2])
    })
}

/// The hue before the wrap (as `avx2::hue_raw`).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn hue_raw(r: __m512, g: __m512, b: __m512, max: __m512, k60: __m512) -> __m512 {
    let rg = _mm512_add_ps(
        _mm512_mul_ps(_mm512_sub_ps(r, g), k60),
        _mm512_set1_ps(240.0),
    );
    let br = _mm512_add_ps(
        _mm512_mul_ps(_mm512_sub_ps(b, r), k60),
        _mm512_set1_ps(120.0),
    );
    let gb = _mm512_mul_ps(_mm512_sub_ps(g, b), k60);
    let is_r = _mm512_cmp_ps_mask::<_CMP_EQ_OQ>(max, r);
    let is_g = _mm512_cmp_ps_mask::<_CMP_EQ_OQ>(max, g);
    _mm512_mask_blend_ps(is_r, _mm512_mask_blend_ps(is_g, rg, br), gb)
}

/// `spaces::hue`: degrees in [0, 360), 0 where `d <= 0` (as `avx2::hue_exact`).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn hue_exact(r: __m512, g: __m512, b: __m512, max: __m512, d: __m512) -> __m512 {
    let zero = _mm512_setzero_ps();
    let c360 = _mm512_set1_ps(360.0);
    let raw = hue_raw(r, g, b, max, _mm512_div_ps(_mm512_set1_ps(60.0), d));
    let neg = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(raw, zero);
    let over = !neg & _mm512_cmp_ps_mask::<_CMP_GE_OQ>(raw, c360);
    let hue = _mm512_mask_blend_ps(neg, raw, _mm512_add_ps(raw, c360));
    let hue = _mm512_mask_blend_ps(over, hue, _mm512_sub_ps(raw, c360));
    _mm512_maskz_mov_ps(_mm512_cmp_ps_mask::<_CMP_GT_OQ>(d, zero), hue)
}

/// Row `j` of an affine map, as the scalar `Affine::apply` computes it.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn affine_row(a: &Affine, j: usize, r: __m512, g: __m512, b: __m512) -> __m512 {
    let t = _mm512_add_ps(
        _mm512_add_ps(
            _mm512_mul_ps(_mm512_set1_ps(a.m[j][0]), r),
            _mm512_mul_ps(_mm512_set1_ps(a.m[j][1]), g),
        ),
        _mm512_mul_ps(_mm512_set1_ps(a.m[j][2]), b),
    );
    _mm512_add_ps(t, _mm512_set1_ps(a.offset[j]))
}

#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn kernel_f32(k: &F32Kernel, [r, g, b]: [__m512; 3]) -> [__m512; 3] {
    match *k {
        F32Kernel::Hsv { opencv, hue_scale } => {
            let zero = _mm512_setzero_ps();
            let max = _mm512_max_ps(_mm512_max_ps(r, g), b);
            let min = _mm512_min_ps(_mm512_min_ps(r, g), b);
            let d = _mm512_sub_ps(max, min);
            if !opencv {
                let pos = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(max, zero);
                let sat = _mm512_maskz_mov_ps(pos, _mm512_div_ps(d, max));
                let hue = hue_exact(r, g, b, max, d);
                return [_mm512_mul_ps(hue, _mm512_set1_ps(hue_scale)), sat, max];
            }
            let eps = _mm512_set1_ps(f32::EPSILON);
            let k60 = _mm512_div_ps(_mm512_set1_ps(60.0), _mm512_add_ps(d, eps));
            let sat = _mm512_div_ps(d, _mm512_add_ps(_mm512_abs_ps(max), eps));
            let raw = hue_raw(r, g, b, max, k60);
            let neg = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(raw, zero);
            let hue = _mm512_mask_blend_ps(neg, raw, _mm512_add_ps(raw, _mm512_set1_ps(360.0)));
            [_mm512_mul_ps(hue, _mm512_set1_ps(hue_scale)), sat, max]
        }
        F32Kernel::Hsl { hls, hue_scale } => {
            let zero = _mm512_setzero_ps();
            let max = _mm512_max_ps(_mm512_max_ps(r, g), b);
            let min = _mm512_min_ps(_mm512_min_ps(r, g), b);
            let d = _mm512_sub_ps(max, min);
            let sum = _mm512_add_ps(max, min);
            let l = _mm512_mul_ps(_mm512_set1_ps(0.5), sum);
            let dark = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(l, _mm512_set1_ps(0.5));
            let denom = _mm512_mask_blend_ps(
                dark,
                _mm512_sub_ps(_mm512_sub_ps(_mm512_set1_ps(2.0), max), min),
                sum,
            );
            let ok = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(d, zero)
                & _mm512_cmp_ps_mask::<_CMP_GT_OQ>(denom, zero);
            let s = _mm512_maskz_mov_ps(ok, _mm512_div_ps(d, denom));
            let hue = hue_exact(r, g, b, max, d);
            if hls {
                [hue, l, s]
            } else {
                [_mm512_mul_ps(hue, _mm512_set1_ps(hue_scale)), s, l]
            }
        }
        F32Kernel::Affine(a) => [
            affine_row(&a, 0, r, g, b),
            affine_row(&a, 1, r, g, b),
            affine_row(&a, 2, r, g, b),
        ],
    }
}

/// One task of a float kernel (one loop per kernel variant, so its choices
/// fold into constants); `stream`: store with non-temporal stores.
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
pub(super) fn task_f32(
    src: &[f32],
    dst: &mut [MaybeUninit<f32>],
    k: &F32Kernel,
    bgr: bool,
    stream: bool,
) {
    per_f32_variant!(k, |k| steps!(
        src,
        dst,
        F,
        0.0f32,
        stream,
        floats,
        stream_f32,
        |s| interleave_f32(kernel_f32(&k, deinterleave_f32(s, bgr)))
    ));
}

// ---- float32 XYZ and L*a*b* ----------------------------------------------

/// `log2 x` for `x > 0` (`+inf` and NaN as they are): exponent and mantissa in [√½, √2), then
/// `ln m = 2 atanh((m - 1)/(m + 1))` by its series to s⁹ (|s| <= 0.172,
/// truncation 4e-10).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn log2(x: __m512) -> __m512 {
    let e = _mm512_getexp_ps(x);
    let m = _mm512_getmant_ps::<_MM_MANT_NORM_1_2, _MM_MANT_SIGN_SRC>(x);
    let big = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(m, _mm512_set1_ps(std::f32::consts::SQRT_2));
    let m = _mm512_mask_mul_ps(m, big, m, _mm512_set1_ps(0.5));
    let e = _mm512_mask_add_ps(e, big, e, _mm512_set1_ps(1.0));
    let one = _mm512_set1_ps(1.0);
    let den = _mm512_add_ps(m, one);
    let r = _mm512_rcp14_ps(den);
    let r = _mm512_mul_ps(r, _mm512_fnmadd_ps(den, r, _mm512_set1_ps(2.0)));
    let s = _mm512_mul_ps(_mm512_sub_ps(m, one), r);
    let s2 = _mm512_mul_ps(s, s);
    let p = _mm512_fmadd_ps(s2, _mm512_set1_ps(1.0 / 9.0), _mm512_set1_ps(1.0 / 7.0));
    let p = _mm512_fmadd_ps(p, s2, _mm512_set1_ps(1.0 / 5.0));
    let p = _mm512_fmadd_ps(p, s2, _mm512_set1_ps(1.0 / 3.0));
    let p = _mm512_fmadd_ps(p, s2, one);
    // log2 x = e + 2 s p / ln 2.
    let r = _mm512_fmadd_ps(
        _mm512_mul_ps(s, p),
        _mm512_set1_ps(2.0 * std::f32::consts::LOG2_E),
        e,
    );
    // +inf and NaN as they are (getexp / getmant give them too; this does
    // not depend on their special cases).
    let special = _mm512_cmp_ps_mask::<_CMP_NLT_UQ>(x, _mm512_set1_ps(f32::INFINITY));
    _mm512_mask_mov_ps(r, special, x)
}

/// `2^t`: `2^n` times `e^(f ln 2)` for the nearest integer `n` and
/// |f| <= ½ (Taylor to the 7th power, truncation 6e-9); `+inf` for
/// `+inf`, 0 for `-inf`, NaN for NaN (set apart: `t - n` is NaN there).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn exp2(t: __m512) -> __m512 {
    let n = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(t);
    let u = _mm512_mul_ps(_mm512_sub_ps(t, n), _mm512_set1_ps(std::f32::consts::LN_2));
    let mut p = _mm512_set1_ps(1.0 / 5040.0);
    for c in [
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = _mm512_fmadd_ps(p, u, _mm512_set1_ps(c));
    }
    let r = _mm512_scalef_ps(p, n);
    // max(0, t) is t for NaN (the second operand), +inf and 0 for -inf.
    let special =
        _mm512_cmp_ps_mask::<_CMP_NLT_UQ>(_mm512_abs_ps(t), _mm512_set1_ps(f32::INFINITY));
    _mm512_mask_mov_ps(r, special, _mm512_max_ps(_mm512_setzero_ps(), t))
}

/// `x` with the sign of `sign`.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn copysign(x: __m512, sign: __m512) -> __m512 {
    let bit = _mm512_set1_epi32(i32::MIN);
    let s = _mm512_and_si512(_mm512_castps_si512(sign), bit);
    let m = _mm512_andnot_si512(bit, _mm512_castps_si512(x));
    _mm512_castsi512_ps(_mm512_or_si512(m, s))
}

/// [`crate::colour::scalar::srgb_decode`] on 16 lanes.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn srgb_decode(v: __m512) -> __m512 {
    let a = _mm512_abs_ps(v);
    let lin = _mm512_mul_ps(a, _mm512_set1_ps(1.0 / 12.92));
    let y = _mm512_mul_ps(
        _mm512_add_ps(a, _mm512_set1_ps(0.055)),
        _mm512_set1_ps(1.0 / 1.055),
    );
    let pow = exp2(_mm512_mul_ps(log2(y), _mm512_set1_ps(2.4)));
    let low = _mm512_cmp_ps_mask::<_CMP_LE_OQ>(a, _mm512_set1_ps(0.04045));
    copysign(_mm512_mask_blend_ps(low, pow, lin), v)
}

/// The L*a*b* companding `f(t)`: the cube root above ε, the line below.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn lab_f(t: __m512, k: &crate::colour::scalar::LabConstants) -> __m512 {
    let root = exp2(_mm512_mul_ps(log2(t), _mm512_set1_ps(1.0 / 3.0)));
    let line = _mm512_fmadd_ps(_mm512_set1_ps(k.slope), t, _mm512_set1_ps(16.0 / 116.0));
    let above = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(t, _mm512_set1_ps(k.epsilon));
    _mm512_mask_blend_ps(above, line, root)
}

#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn kernel_lab(k: &LabKernel, rgb: [__m512; 3]) -> [__m512; 3] {
    let [r, g, b] = if k.decode {
        rgb.map(|v| srgb_decode(v))
    } else {
        rgb
    };
    let xyz = [0, 1, 2].map(|j| affine_row(&k.xyz, j, r, g, b));
    let Some((white, lk)) = &k.lab else {
        return xyz;
    };
    let [fx, fy, fz] =
        [0, 1, 2].map(|j| lab_f(_mm512_mul_ps(xyz[j], _mm512_set1_ps(1.0 / white[j])), lk));
    [
        _mm512_fmsub_ps(_mm512_set1_ps(116.0), fy, _mm512_set1_ps(16.0)),
        _mm512_mul_ps(_mm512_set1_ps(500.0), _mm512_sub_ps(fx, fy)),
        _mm512_mul_ps(_mm512_set1_ps(200.0), _mm512_sub_ps(fy, fz)),
    ]
}

/// One task of the XYZ / L*a*b* kernel (`stream`: non-temporal stores).
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
pub(super) fn task_lab(
    src: &[f32],
    dst: &mut [MaybeUninit<f32>],
    k: &LabKernel,
    bgr: bool,
    stream: bool,
) {
    let k = *k;
    steps!(src, dst, F, 0.0f32, stream, floats, stream_f32, |s| {
        interleave_f32(kernel_lab(&k, deinterleave_f32(s, bgr)))
    });
}

#[cfg(test)]
#[path = "avx512_tests.rs"]
mod tests;
