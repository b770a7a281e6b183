//! The least-squares accumulation of up to eight float32 images at once with x86
//! intrinsics (AVX-512 or AVX2 + FMA): `ls_accumulate_body` of
//! [`super::plan`] for `G` images of `f32`, the same operations in the
//! same order (the same bits), sixteen pixels a step, with a software
//! prefetch of every image's row [`AHEAD`] samples on.
//!
//! Why: the loop streams eight rows at once, and with only the hardware
//! prefetcher it waited on their loads (most of its samples sat on the
//! instructions after them). The autovectorised loop has no place for a
//! prefetch: blocking it to make one cost more than the prefetch gave.
//! Measured on a 2-core Zen 5 (criterion, 512x612x96, medians of five or
//! six alternated runs): AVX-512 4.6 -> 4.0 ms in a quiet spell, 8.9 -> 8.1
//! and 7.8 -> 7.1 in two loaded ones; AVX2 (both sides built without AVX-512) 7.9 -> 6.7 ms.
//! The same kernels without the prefetch were slower than the
//! autovectorised loop. AVX-512 does a span's first and last pixels in
//! masked steps, AVX2 leaves them to the scalar body: 4 % of the solve's
//! time went there (with a chunk's rows as one span), and the criterion
//! figure went from 5.2-6.3 to 4.3-4.9 ms with the merged span and the
//! masked steps (four alternated runs).
//!
//! The `unsafe` here: the loads and stores through raw pointers (each step
//! within the slices' common length, computed here; a masked step touches
//! only its lanes inside it, and a masked-off lane's load does not fault),
//! the prefetches (hints:
//! they read nothing and cannot fault, whatever the address) and the calls
//! of the target-feature kernels after the CPU was checked.
#![allow(unsafe_code)]

use std::arch::x86_64::*;

/// Samples ahead of the current step that each row's prefetch asks for
/// (1.5 KB of float32; 256 and 512 did no better in alternated runs, 128
/// worse).
const AHEAD: usize = 384;

/// A kernel: AVX-512 or AVX2 + FMA.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Level {
    Avx512,
    Avx2,
}

impl Level {
    /// Whether this processor runs the kernel.
    pub(super) fn available(self) -> bool {
        match self {
            Level::Avx512 => is_x86_feature_detected!("avx512f"),
            Level::Avx2 => is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
        }
    }

    /// The widest kernel this processor runs.
    pub(super) fn best() -> Option<Level> {
        [Level::Avx512, Level::Avx2]
            .into_iter()
            .find(|l| l.available())
    }
}

/// `a_r += c_qr · x_q` (r < 3) and `a_3 += x_q²` per pixel, for the `G`
/// images `q` in order, `x = clamp(v · factor, 0, clip)` (NaN kept), over
/// the pixels `start..end` it returns, sixteen a step. When all rows share
/// their offset in a cache line (a stack's images do when `h * w` is a
/// multiple of 16), the whole steps start where the rows reach the next
/// line, so that no sample load straddles two lines. AVX-512 does the
/// pixels before and after them in masked steps (it returns `(0, len)`);
/// AVX2 leaves them, and fewer than 16 after the head, to the caller's
/// scalar body (`(0, 0)` when no whole step fits). `(0, 0)` also where the
/// processor lacks `level`'s features.
pub(super) fn accumulate<const G: usize>(
    level: Level,
    src: [&[f32]; G],
    factor: [f32; G],
    clip: f32,
    c: &[[f64; 4]; G],
    acc: (&mut [f64], &mut [f64], &mut [f64], &mut [f64]),
) -> (usize, usize) {
    if !level.available() {
        return (0, 0);
    }
    let len = super::plan::common_len(&src, [&*acc.0, &*acc.1, &*acc.2, &*acc.3]);
    let offset = src[0].as_ptr() as usize % 64;
    let shared = src.iter().all(|s| s.as_ptr() as usize % 64 == offset);
    let head = if shared {
        ((64 - offset) % 64 / 4).min(len)
    } else {
        0
    };
    let steps = (len - head) / 16;
    let (start, end) = match level {
        Level::Avx512 if len > 0 => (0, len),
        _ if steps == 0 => return (0, 0),
        _ => (head, head + 16 * steps),
    };
    let src = src.map(|s| s[start..end].as_ptr());
    let a = [
        acc.0[start..end].as_mut_ptr(),
        acc.1[start..end].as_mut_ptr(),
        acc.2[start..end].as_mut_ptr(),
        acc.3[start..end].as_mut_ptr(),
    ];
    // SAFETY: the features were checked above; every pointer is valid for
    // the `end - start` elements of its subslice: `16 * steps` pixels from
    // `head` (AVX2), or `len` from 0 (AVX-512).
    unsafe {
        match level {
            Level::Avx512 => kernel512(src, factor, clip, c, a, head, len),
            Level::Avx2 => kernel256(src, factor, clip, c, a, steps),
        }
    }
    (start, end)
}

/// Asks for the line `AHEAD` samples past step `t` of every row.
#[inline(always)]
fn prefetch<const G: usize>(src: &[*const f32; G], t: usize) {
    for p in src {
        // SAFETY: a prefetch is a hint; it reads no memory and cannot fault.
        unsafe { _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(t + AHEAD).cast::<i8>()) };
    }
}

/// Pixels `0..len` sixteen a step in two halves of eight f64 lanes: a
/// masked step for the `head` pixels before the first whole step (if
/// any), whole steps, a masked step for the rest.
#[target_feature(enable = "avx512f")]
unsafe fn kernel512<const G: usize>(
    src: [*const f32; G],
    factor: [f32; G],
    clip: f32,
    c: &[[f64; 4]; G],
    a: [*mut f64; 4],
    head: usize,
    len: usize,
) {
    let k = Kernel512 {
        src,
        f: factor.map(|v| _mm512_set1_ps(v)),
        top: _mm512_set1_ps(clip),
        c,
        a,
    };
    let mut t = 0;
    if head > 0 {
        // SAFETY: the lanes of `0..head` (head < 16, <= len) alone are read
        // and written; a masked-off lane's load does not fault.
        unsafe { k.step::<true>(0, ((1u32 << head) - 1) as u16) };
        t = head;
    }
    while t + 16 <= len {
        prefetch(&k.src, t);
        // SAFETY: `t + 16 <= len`, within every slice.
        unsafe { k.step::<false>(t, u16::MAX) };
        t += 16;
    }
    if t < len {
        // SAFETY: the lanes of `t..len` (fewer than 16) alone.
        unsafe { k.step::<true>(t, ((1u32 << (len - t)) - 1) as u16) };
    }
}

/// The operands of [`kernel512`].
struct Kernel512<'a, const G: usize> {
    src: [*const f32; G],
    f: [__m512; G],
    top: __m512,
    c: &'a [[f64; 4]; G],
    a: [*mut f64; 4],
}

impl<const G: usize> Kernel512<'_, G> {
    /// The sixteen pixels `t..t + 16`, or (`MASKED`) those of `mask`'s lanes.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn step<const MASKED: bool>(&self, t: usize, mask: u16) {
        let (ml, mh) = (mask as u8, (mask >> 8) as u8);
        // SAFETY (this block): the caller's; masked lanes are neither read
        // nor written.
        unsafe {
            let mut lo = [_mm512_setzero_pd(); 4];
            let mut hi = [_mm512_setzero_pd(); 4];
            // (`wrapping_add`: a masked step's upper half may start past
            // the slices' end; none of its lanes is then touched.)
            for r in 0..4 {
                let p = self.a[r].wrapping_add(t);
                if MASKED {
                    lo[r] = _mm512_maskz_loadu_pd(ml, p);
                    hi[r] = _mm512_maskz_loadu_pd(mh, p.wrapping_add(8));
                } else {
                    lo[r] = _mm512_loadu_pd(p);
                    hi[r] = _mm512_loadu_pd(p.wrapping_add(8));
                }
            }
            let zero = _mm512_setzero_ps();
            for q in 0..G {
                let p = self.src[q].wrapping_add(t);
                let v = if MASKED {
                    _mm512_maskz_loadu_ps(mask, p)
                } else {
                    _mm512_loadu_ps(p)
                };
                let v = _mm512_mul_ps(v, self.f[q]);
                // max(0, v) then min(clip, v): both return their second
                // operand for a NaN and for equal values, which is the
                // scalar clamp's answer (NaN and -0 pass through).
                let v = _mm512_min_ps(self.top, _mm512_max_ps(zero, v));
                let xl = _mm512_cvtps_pd(_mm512_castps512_ps256(v));
                let xh = _mm512_cvtps_pd(_mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(
                    _mm512_castps_pd(v),
                )));
                for r in 0..3 {
                    let cr = _mm512_set1_pd(self.c[q][r]);
                    lo[r] = _mm512_fmadd_pd(cr, xl, lo[r]);
                    hi[r] = _mm512_fmadd_pd(cr, xh, hi[r]);
                }
                lo[3] = _mm512_fmadd_pd(xl, xl, lo[3]);
                hi[3] = _mm512_fmadd_pd(xh, xh, hi[3]);
            }
            for r in 0..4 {
                let p = self.a[r].wrapping_add(t);
                if MASKED {
                    _mm512_mask_storeu_pd(p, ml, lo[r]);
                    _mm512_mask_storeu_pd(p.wrapping_add(8), mh, hi[r]);
                } else {
                    _mm512_storeu_pd(p, lo[r]);
                    _mm512_storeu_pd(p.wrapping_add(8), hi[r]);
                }
            }
        }
    }
}

/// Sixteen pixels a step in two halves of eight, each as two vectors of
/// four f64 lanes.
#[target_feature(enable = "avx2,fma")]
unsafe fn kernel256<const G: usize>(
    src: [*const f32; G],
    factor: [f32; G],
    clip: f32,
    c: &[[f64; 4]; G],
    a: [*mut f64; 4],
    steps: usize,
) {
    let zero = _mm256_setzero_ps();
    let top = _mm256_set1_ps(clip);
    for t in (0..16 * steps).step_by(16) {
        prefetch(&src, t);
        for h in [t, t + 8] {
            // SAFETY (this block): `h + 8 <= 16 * steps`, within every slice.
            unsafe {
                let mut lo = [_mm256_setzero_pd(); 4];
                let mut hi = [_mm256_setzero_pd(); 4];
                for r in 0..4 {
                    lo[r] = _mm256_loadu_pd(a[r].add(h));
                    hi[r] = _mm256_loadu_pd(a[r].add(h + 4));
                }
                for q in 0..G {
                    let v =
                        _mm256_mul_ps(_mm256_loadu_ps(src[q].add(h)), _mm256_set1_ps(factor[q]));
                    let v = _mm256_min_ps(top, _mm256_max_ps(zero, v));
                    let xl = _mm256_cvtps_pd(_mm256_castps256_ps128(v));
                    let xh = _mm256_cvtps_pd(_mm256_extractf128_ps::<1>(v));
                    for r in 0..3 {
                        let cr = _mm256_set1_pd(c[q][r]);
                        lo[r] = _mm256_fmadd_pd(cr, xl, lo[r]);
                        hi[r] = _mm256_fmadd_pd(cr, xh, hi[r]);
                    }
                    lo[3] = _mm256_fmadd_pd(xl, xl, lo[3]);
                    hi[3] = _mm256_fmadd_pd(xh, xh, hi[3]);
                }
                for r in 0..4 {
                    _mm256_storeu_pd(a[r].add(h), lo[r]);
                    _mm256_storeu_pd(a[r].add(h + 4), hi[r]);
                }
            }
        }
    }
}
