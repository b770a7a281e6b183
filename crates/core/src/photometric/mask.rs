//! The automatic object mask of a stack that has none.
//!
//! 1. The per-pixel maximum over the images (grey: the channel mean), so a
//!    pixel lit by any light counts.
//! 2. A threshold at half ([`LEVEL`]) of Otsu's split of those maxima (256
//!    bins over `[0, p99.5]`), at least [`MIN_LEVEL`] of the 99.5th
//!    percentile. Otsu separates the lit object from the background, which
//!    in real captures is not black (a backdrop the lamps also reach: up to
//!    16 % of the object's brightness in DiLiGenT and the UW capture); half
//!    of it keeps the object's dim rim and dark-albedo parts, which Otsu's
//!    split itself cuts.
//! 3. The 8-connected components above it, kept when at least
//!    [`MIN_COMPONENT`] of the largest one's area (an object in several
//!    pieces stays whole, specks go).
//! 4. Holes filled: background regions that do not reach the image border.

use super::stack::Source;
use crate::error::{Error, Result};
use ndarray::Array2;
use rayon::prelude::*;

/// The threshold, as a fraction of Otsu's split of the per-pixel maxima.
pub const LEVEL: f32 = 0.5;
/// The threshold is at least this fraction of the maxima's 99.5th percentile.
pub const MIN_LEVEL: f32 = 0.02;
/// Components smaller than this fraction of the largest are dropped.
pub const MIN_COMPONENT: f64 = 0.1;

/// The automatic mask of a stack `(n, h, w, c)` and the threshold used.
///
/// # Errors
/// [`Error::Empty`] for an empty stack; [`Error::Parameter`] (`images`)
/// when the images are black (nothing to find). Maxima that are the same
/// everywhere (an object filling the frame) give the whole frame.
pub fn auto_mask<S: Source + ?Sized>(images: &S) -> Result<(Array2<bool>, f32)> {
    let (n, h, w, c) = images.dims();
    if n == 0 || h == 0 || w == 0 || c == 0 {
        return Err(Error::Empty("no images to mask".into()));
    }
    let mut max = Array2::<f32>::zeros((h, w));
    max.as_slice_mut()
        .unwrap_or(&mut [])
        .par_chunks_mut(w)
        .enumerate()
        .for_each(|(r, row)| {
            for k in 0..n {
                for (col, m) in row.iter_mut().enumerate() {
                    let g = (0..c).map(|ch| images.value(k, r, col, ch)).sum::<f32>() / c as f32;
                    if g.is_finite() && g > *m {
                        *m = g;
                    }
                }
            }
        });
    auto_mask_of_max(&max)
}

/// The automatic mask from the per-pixel maxima over the images (grey:
/// the channel mean), e.g. accumulated while staging a large stack.
///
/// # Errors
/// As [`auto_mask`].
pub fn auto_mask_of_max(max: &Array2<f32>) -> Result<(Array2<bool>, f32)> {
    if max.is_empty() {
        return Err(Error::Empty("no images to mask".into()));
    }
    let (h, w) = max.dim();
    let mut sorted: Vec<f32> = max.iter().copied().collect();
    let at = ((sorted.len() - 1) as f64 * 0.995).round() as usize;
    let top = *sorted.select_nth_unstable_by(at, f32::total_cmp).1;
    if !(top > 0.0) {
        return Err(Error::parameter(
            "images",
            "cannot find the object for an automatic mask: the images are black",
        ));
    }
    let level = (LEVEL * otsu(max, top)).max(MIN_LEVEL) * top;
    let above = max.mapv(|v| v > level);
    // Components of the foreground.
    let (labels, sizes) = components(&above, true);
    let largest = sizes.iter().copied().max().unwrap_or(0);
    if largest == 0 {
        return Err(Error::parameter(
            "images",
            "cannot find the object for an automatic mask: no pixel stands out",
        ));
    }
    let keep: Vec<bool> = sizes
        .iter()
        .map(|&s| s as f64 >= MIN_COMPONENT * largest as f64)
        .collect();
    let mut mask = Array2::from_shape_fn((h, w), |(r, col)| {
        labels[[r, col]] > 0 && keep[labels[[r, col]] as usize - 1]
    });
    // Holes: background components (4-connected) away from the border.
    let background = mask.mapv(|v| !v);
    let (blabels, bsizes) = components(&background, false);
    let mut touches = vec![false; bsizes.len()];
    for r in 0..h {
        for col in 0..w {
            if (r == 0 || col == 0 || r == h - 1 || col == w - 1) && blabels[[r, col]] > 0 {
                touches[blabels[[r, col]] as usize - 1] = true;
            }
        }
    }
    for r in 0..h {
        for col in 0..w {
            let l = blabels[[r, col]];
            if l > 0 && !touches[l as usize - 1] {
                mask[[r, col]] = true;
            }
        }
    }
    Ok((mask, level))
}

/// Otsu's threshold of `values` as a fraction of `top` (256 bins over
/// `[0, top]`, values above `top` in the last).
fn otsu(values: &Array2<f32>, top: f32) -> f32 {
    let bins = 256usize;
    let mut hist = vec![0f64; bins];
    for &v in values {
        let b = ((v / top) * (bins as f32 - 1.0)).clamp(0.0, bins as f32 - 1.0) as usize;
        hist[b] += 1.0;
    }
    let total: f64 = hist.iter().sum();
    let sum_all: f64 = hist.iter().enumerate().map(|(i, c)| i as f64 * c).sum();
    let (mut w0, mut sum0, mut best, mut best_t) = (0.0, 0.0, -1.0, 0usize);
    for (t, &count) in hist.iter().enumerate() {
        w0 += count;
        sum0 += t as f64 * count;
        let w1 = total - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let (m0, m1) = (sum0 / w0, (sum_all - sum0) / w1);
        let between = w0 * w1 * (m0 - m1) * (m0 - m1);
        if between > best {
            best = between;
            best_t = t;
        }
    }
    (best_t as f32 + 0.5) / (bins as f32 - 1.0)
}

/// Labels (1-based, 0 = not in the set) and sizes of the connected
/// components of `set` (8-connected if `eight`, else 4-connected).
pub(super) fn components(set: &Array2<bool>, eight: bool) -> (Array2<u32>, Vec<usize>) {
    let (h, w) = set.dim();
    let mut labels = Array2::<u32>::zeros((h, w));
    let mut sizes = Vec::new();
    let mut stack = Vec::new();
    let steps: &[(i64, i64)] = if eight {
        &[
            (-1, -1),
            (-1, 0),
            (-1, 1),
            (0, -1),
            (0, 1),
            (1, -1),
            (1, 0),
            (1, 1),
        ]
    } else {
        &[(-1, 0), (1, 0), (0, -1), (0, 1)]
    };
    for r0 in 0..h {
        for c0 in 0..w {
            if !set[[r0, c0]] || labels[[r0, c0]] != 0 {
                continue;
            }
            let id = sizes.len() as u32 + 1;
            labels[[r0, c0]] = id;
            stack.push((r0, c0));
            let mut size = 0;
            while let Some((r, c)) = stack.pop() {
                size += 1;
                for &(dr, dc) in steps {
                    let (rr, cc) = (r as i64 + dr, c as i64 + dc);
                    if rr < 0 || cc < 0 || rr >= h as i64 || cc >= w as i64 {
                        continue;
                    }
                    let (rr, cc) = (rr as usize, cc as usize);
                    if set[[rr, cc]] && labels[[rr, cc]] == 0 {
                        labels[[rr, cc]] = id;
                        stack.push((rr, cc));
                    }
                }
            }
            sizes.push(size);
        }
    }
    (labels, sizes)
}
