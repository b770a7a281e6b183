//! The ranks of a block's observations counted in lanes (`trimmed`): for
//! every observation `k` of each of the eight lanes, its rank in the lane
//! under the order of the (signed, order-preserving) bits with ties broken
//! by index. `n²` comparisons of eight lanes and no branch, where a partial
//! selection per pixel spends its time in mispredicted branches.
//!
//! Two kernels: AVX2 (one observation's eight lanes per vector) and
//! AVX-512 (two observations per vector against each other observation
//! stored twice: half the instructions). Integer counts, so both give the
//! same ranks. The `unsafe` here is the two calls of a `#[target_feature]`
//! kernel, each after the CPU was checked at run time; loads and stores are
//! `bytemuck` casts of arrays (no raw pointer).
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
/// [b_j < b_k]`, every rank of a lane distinct. `pairs` is scratch (the
/// AVX-512 kernel's doubled observations).
///
/// # Panics
/// If [`available`] is false (a caller checks it first).
pub(super) fn count(
    bits: &[[i32; LANES]],
    rank: &mut Vec<[i32; LANES]>,
    pairs: &mut Vec<[i32; 2 * LANES]>,
) {
    rank.clear();
    rank.resize(bits.len(), [0; LANES]);
    #[cfg(target_arch = "x86_64")]
    if avx512::available() && !forced_avx2() {
        // SAFETY: AVX-512F is present (checked just now).
        unsafe { avx512::count(bits, rank, pairs) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if available() {
        // SAFETY: AVX2 is present (checked just now).
        unsafe { avx2::count(bits, rank) };
        return;
    }
    let _ = pairs;
    panic!("ranks::count needs AVX2: check ranks::available() first");
}

/// Tests run the AVX2 kernel on an AVX-512 machine too.
#[cfg(test)]
fn forced_avx2() -> bool {
    FORCE_AVX2.with(std::cell::Cell::get)
}

#[cfg(all(not(test), target_arch = "x86_64"))]
#[inline(always)]
fn forced_avx2() -> bool {
    false
}

#[cfg(test)]
thread_local! {
    pub(super) static FORCE_AVX2: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// The tests' pseudo-random numbers (xorshift64, from a non-zero seed).
#[cfg(test)]
pub(super) fn xorshift(mut state: u64) -> impl FnMut() -> u64 {
    move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::LANES;
    use std::arch::x86_64::*;

    /// Whether the kernel can run here.
    pub(super) fn available() -> bool {
        is_x86_feature_detected!("avx512f")
    }

    /// Observations `k` and `k + 1` of every lane in one vector (the
    /// low and the high eight lanes) against observation `j` stored twice:
    /// `j` in `0..=k` counts where `b_j > b_k*` (for `k` itself `b_k > b_k`
    /// is false; for `k + 1` it is before), `j` in `k + 1..n` where `b_k* >
    /// b_j` (likewise). One comparison into a mask and one masked addition
    /// of sixteen lanes per `j`.
    #[target_feature(enable = "avx512f")]
    pub(super) fn count(
        bits: &[[i32; LANES]],
        rank: &mut [[i32; LANES]],
        pairs: &mut Vec<[i32; 2 * LANES]>,
    ) {
        let n = bits.len();
        pairs.clear();
        pairs.extend(bits.iter().map(|b| {
            let half: __m256i = bytemuck::cast(*b);
            bytemuck::cast::<__m512i, [i32; 2 * LANES]>(_mm512_broadcast_i64x4(half))
        }));
        let ones = _mm512_set1_epi32(1);
        let mut k = 0;
        while k < n {
            // The last observation of an odd `n` pairs with itself; its
            // second copy is not stored.
            let k1 = (k + 1).min(n - 1);
            let (lo, hi): (__m256i, __m256i) = (bytemuck::cast(bits[k]), bytemuck::cast(bits[k1]));
            let bk = _mm512_inserti64x4::<1>(_mm512_castsi256_si512(lo), hi);
            let (mut a0, mut a1) = (_mm512_setzero_si512(), _mm512_setzero_si512());
            let mut two = pairs[..=k].chunks_exact(2);
            for p in &mut two {
                let m0 = _mm512_cmpgt_epi32_mask(bytemuck::cast(p[0]), bk);
                let m1 = _mm512_cmpgt_epi32_mask(bytemuck::cast(p[1]), bk);
                a0 = _mm512_mask_add_epi32(a0, m0, a0, ones);
                a1 = _mm512_mask_add_epi32(a1, m1, a1, ones);
            }
            for p in two.remainder() {
                let m = _mm512_cmpgt_epi32_mask(bytemuck::cast(*p), bk);
                a0 = _mm512_mask_add_epi32(a0, m, a0, ones);
            }
            let (mut c0, mut c1) = (_mm512_setzero_si512(), _mm512_setzero_si512());
            let mut two = pairs[k + 1..].chunks_exact(2);
            for p in &mut two {
                let m0 = _mm512_cmpgt_epi32_mask(bk, bytemuck::cast(p[0]));
                let m1 = _mm512_cmpgt_epi32_mask(bk, bytemuck::cast(p[1]));
                c0 = _mm512_mask_add_epi32(c0, m0, c0, ones);
                c1 = _mm512_mask_add_epi32(c1, m1, c1, ones);
            }
            for p in two.remainder() {
                let m = _mm512_cmpgt_epi32_mask(bk, bytemuck::cast(*p));
                c0 = _mm512_mask_add_epi32(c0, m, c0, ones);
            }
            // rank = k* - #greater before + #less after.
            let mut base = [k as i32; 2 * LANES];
            base[LANES..].fill(k1 as i32);
            let greater = _mm512_add_epi32(a0, a1);
            let less = _mm512_add_epi32(c0, c1);
            let r: [i32; 2 * LANES] = bytemuck::cast(_mm512_add_epi32(
                _mm512_sub_epi32(bytemuck::cast(base), greater),
                less,
            ));
            rank[k].copy_from_slice(&r[..LANES]);
            if k1 > k {
                rank[k1].copy_from_slice(&r[LANES..]);
            }
            k += 2;
        }
    }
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
        debug_assert_eq!(rank.len(), bits.len());
        for (k, out) in rank.iter_mut().enumerate() {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The kernels this machine has (AVX2; AVX-512 too if present) give
    /// every observation its rank by the definition (ties by index), for
    /// odd and even lengths and many ties.
    #[test]
    fn the_kernels_count_the_ranks() {
        if !available() {
            eprintln!("no AVX2 here: the rank kernels are not used, not tested");
            return;
        }
        #[cfg(target_arch = "x86_64")]
        let kernels: &[bool] = if avx512::available() {
            &[false, true]
        } else {
            eprintln!("no AVX-512 here: only the AVX2 kernel is tested");
            &[true]
        };
        #[cfg(not(target_arch = "x86_64"))]
        let kernels: &[bool] = &[];
        let mut next = xorshift(0x9e37_79b9_7f4a_7c15);
        let (mut rank, mut pairs) = (Vec::new(), Vec::new());
        for case in 0..200 {
            let n = 1 + (next() % 140) as usize;
            let spread = [3u64, 50, u32::MAX as u64][case % 3];
            let bits: Vec<[i32; LANES]> = (0..n)
                .map(|_| std::array::from_fn(|_| (next() % spread) as u32 as i32 ^ i32::MIN))
                .collect();
            for &avx2 in kernels {
                FORCE_AVX2.with(|f| f.set(avx2));
                count(&bits, &mut rank, &mut pairs);
                for k in 0..n {
                    for q in 0..LANES {
                        let want = (0..n)
                            .filter(|&j| {
                                bits[j][q] < bits[k][q] || (bits[j][q] == bits[k][q] && j < k)
                            })
                            .count() as i32;
                        assert_eq!(
                            rank[k][q], want,
                            "case {case} n {n} avx2 {avx2} k {k} q {q}"
                        );
                    }
                }
            }
            FORCE_AVX2.with(|f| f.set(false));
        }
    }
}
