//! The ranks of a block's observations counted in lanes (`trimmed`): for
//! every observation `k` of each of the eight lanes, its rank in the lane
//! under the order of the (signed, order-preserving) bits with ties broken
//! by index. `n²` comparisons of eight lanes and no branch, where a partial
//! selection per pixel spends its time in mispredicted branches.
//!
//! The `unsafe` here is the one call of the `#[target_feature]` kernel
//! after the CPU was checked at run time; loads and stores are `bytemuck`
//! casts of arrays (no raw pointer).
#![allow(unsafe_code)]

use super::plan::LANES;

/// Whether [`count`] can run here (x86-64 with AVX2).
pub(super) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Each observation's rank in its lane (`bits`: `[light][lane]`) into
/// `rank` (resized to `bits.len()`): `Σ_{j<k} [b_j <= b_k] + Σ_{j>k}
/// [b_j < b_k]`, every rank of a lane distinct.
///
/// # Panics
/// If [`available`] is false (a caller checks it first).
pub(super) fn count(bits: &[[i32; LANES]], rank: &mut Vec<[i32; LANES]>) {
    rank.clear();
    rank.resize(bits.len(), [0; LANES]);
    #[cfg(target_arch = "x86_64")]
    if available() {
        // SAFETY: AVX2 is present (checked just now).
        unsafe { avx2::count(bits, rank) };
        return;
    }
    panic!("ranks::count needs AVX2: check ranks::available() first");
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::LANES;
    use std::arch::x86_64::*;

    const _: () = assert!(LANES == 8);

    /// One lane set as a vector.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn load(b: &[i32; LANES]) -> __m256i {
        bytemuck::cast(*b)
    }

    /// `k - #{j < k: b_j > b_k} + #{j > k: b_k > b_j}` per lane, with one
    /// signed comparison and one addition of eight lanes per pair (the
    /// comparisons give -1 where true: the sums hold minus the counts), in
    /// two chains.
    #[target_feature(enable = "avx2")]
    pub(super) fn count(bits: &[[i32; LANES]], rank: &mut [[i32; LANES]]) {
        for (k, out) in rank.iter_mut().enumerate().take(bits.len()) {
            let bk = load(&bits[k]);
            let (mut a0, mut a1) = (_mm256_setzero_si256(), _mm256_setzero_si256());
            let mut pairs = bits[..k].chunks_exact(2);
            for p in &mut pairs {
                a0 = _mm256_add_epi32(a0, _mm256_cmpgt_epi32(load(&p[0]), bk));
                a1 = _mm256_add_epi32(a1, _mm256_cmpgt_epi32(load(&p[1]), bk));
            }
            for b in pairs.remainder() {
                a0 = _mm256_add_epi32(a0, _mm256_cmpgt_epi32(load(b), bk));
            }
            let (mut c0, mut c1) = (_mm256_setzero_si256(), _mm256_setzero_si256());
            let mut pairs = bits[k + 1..].chunks_exact(2);
            for p in &mut pairs {
                c0 = _mm256_add_epi32(c0, _mm256_cmpgt_epi32(bk, load(&p[0])));
                c1 = _mm256_add_epi32(c1, _mm256_cmpgt_epi32(bk, load(&p[1])));
            }
            for b in pairs.remainder() {
                c0 = _mm256_add_epi32(c0, _mm256_cmpgt_epi32(bk, load(b)));
            }
            let before = _mm256_add_epi32(a0, a1);
            let after = _mm256_add_epi32(c0, c1);
            let r = _mm256_sub_epi32(_mm256_add_epi32(_mm256_set1_epi32(k as i32), before), after);
            *out = bytemuck::cast(r);
        }
    }
}
