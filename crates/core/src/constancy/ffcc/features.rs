//! The model's input: wrapped log-chroma histograms of an image and of its
//! local-absolute-deviation ("edge") image, on a working-size thumbnail.

use super::Geometry;
use crate::constancy::EstimateOptions;
use crate::error::{Error, Result};
use ndarray::{Array3, ArrayView3};
use rayon::prelude::*;

/// The features, in this order.
pub const FEATURES: [&str; 2] = ["pixels", "edges"];

/// `image` box-averaged so that its longer side is about `size` pixels
/// (factor `k = round(max(h, w) / size)`, none when `k <= 1`). A block's
/// value is the mean of its usable pixels (not saturated, finite); a block
/// with fewer than half of its pixels usable is marked unusable by setting
/// it to `f32::INFINITY` in every channel.
pub(crate) fn thumbnail(
    image: ArrayView3<'_, f32>,
    size: usize,
    opts: &EstimateOptions,
) -> Option<Array3<f32>> {
    let (h, w, _) = image.dim();
    let k = ((h.max(w) as f64 / size.max(1) as f64).round() as usize).max(1);
    if k <= 1 {
        return None;
    }
    let (th, tw) = (h.div_ceil(k), w.div_ceil(k));
    let mut out = Array3::<f32>::zeros((th, tw, 3));
    out.outer_iter_mut()
        .into_par_iter()
        .enumerate()
        .for_each(|(tr, mut row)| {
            let mut acc = vec![[0.0f64; 4]; tw];
            let mut total = vec![0usize; tw];
            for r in tr * k..((tr + 1) * k).min(h) {
                for c in 0..w {
                    let px = [image[[r, c, 0]], image[[r, c, 1]], image[[r, c, 2]]];
                    let tc = c / k;
                    total[tc] += 1;
                    let m = px[0].max(px[1]).max(px[2]);
                    if m < opts.saturation && px.iter().all(|v| v.is_finite()) {
                        let a = &mut acc[tc];
                        a[0] += px[0] as f64;
                        a[1] += px[1] as f64;
                        a[2] += px[2] as f64;
                        a[3] += 1.0;
                    }
                }
            }
            for tc in 0..tw {
                let a = acc[tc];
                let usable = a[3] > 0.0 && 2.0 * a[3] >= total[tc] as f64;
                for ch in 0..3 {
                    row[[tc, ch]] = if usable {
                        (a[ch] / a[3]) as f32
                    } else {
                        f32::INFINITY
                    };
                }
            }
        });
    Some(out)
}

/// Splats `(u, v)` bilinearly into the wrapped `n x n` histogram (`n` a
/// power of two, so the wrap is a mask).
#[inline]
fn splat(hist: &mut [f64], g: &Geometry, u: f64, v: f64, weight: f64) {
    let mask = g.bins as i64 - 1;
    let inv = 1.0 / g.bin_size;
    let fu = (u - g.origin[0]) * inv;
    let fv = (v - g.origin[1]) * inv;
    if !(fu.abs() < 1e15 && fv.abs() < 1e15) {
        return;
    }
    let (iu, iv) = (fu.floor(), fv.floor());
    let (tu, tv) = (fu - iu, fv - iv);
    let (iu, iv) = (iu as i64, iv as i64);
    let n = g.bins;
    let (i0, i1) = ((iu & mask) as usize * n, ((iu + 1) & mask) as usize * n);
    let (j0, j1) = ((iv & mask) as usize, ((iv + 1) & mask) as usize);
    let (a, b) = (weight * (1.0 - tu), weight * tu);
    hist[i0 + j0] += a * (1.0 - tv);
    hist[i0 + j1] += a * tv;
    hist[i1 + j0] += b * (1.0 - tv);
    hist[i1 + j1] += b * tv;
}

/// `(u, v) = (ln(g / r), ln(g / b))` of an RGB triple with every channel
/// positive.
#[inline]
pub(crate) fn log_chroma(px: [f64; 3]) -> Option<[f64; 2]> {
    if px.iter().all(|&v| v > 0.0 && v.is_finite()) {
        Some([(px[1] / px[0]).ln(), (px[1] / px[2]).ln()])
    } else {
        None
    }
}

/// The RGB (unit length) of log-chroma `(u, v)`.
pub(crate) fn rgb_of(uv: [f64; 2]) -> [f64; 3] {
    let e = [(-uv[0]).exp(), 1.0, (-uv[1]).exp()];
    let n = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
    e.map(|v| v / n)
}

/// The histograms of the features, each pixel weighted by its `R + G + B`
/// (an edge pixel by its deviations' sum), each summing to 1 (an edge histogram
/// with no usable pixel is all zero), computed on the working-size
/// thumbnail of `image`.
///
/// A pixel is usable when its largest channel is below
/// `opts.saturation`, its largest above `opts.black`, and every channel is
/// positive and finite; an edge pixel needs its 3x3 neighbourhood usable and
/// every channel of its deviation positive.
///
/// # Errors
/// [`Error::Empty`] when no pixel is usable.
pub(crate) fn histograms(
    image: ArrayView3<'_, f32>,
    g: &Geometry,
    working_size: usize,
    opts: &EstimateOptions,
) -> Result<Vec<Vec<f64>>> {
    let small = thumbnail(image, working_size, opts);
    let img = small.as_ref().map_or(image, |a| a.view());
    let (h, w, _) = img.dim();
    let n = g.bins;
    let usable = |r: usize, c: usize| -> Option<[f64; 3]> {
        let px = [
            img[[r, c, 0]] as f64,
            img[[r, c, 1]] as f64,
            img[[r, c, 2]] as f64,
        ];
        let m = px[0].max(px[1]).max(px[2]);
        (m < opts.saturation as f64 && m > opts.black as f64 && px.iter().all(|&v| v > 0.0))
            .then_some(px)
    };
    let mut ok = vec![None; h * w];
    for r in 0..h {
        for c in 0..w {
            ok[r * w + c] = usable(r, c);
        }
    }
    let mut pixels = vec![0.0f64; n * n];
    let mut count = 0.0;
    // Brightness weights: dark pixels' chroma is mostly noise.
    let weight = |px: &[f64; 3]| -> f64 { px[0] + px[1] + px[2] };
    for px in ok.iter().flatten() {
        if let Some(uv) = log_chroma(*px) {
            let wt = weight(px);
            splat(&mut pixels, g, uv[0], uv[1], wt);
            count += wt;
        }
    }
    if count == 0.0 {
        return Err(Error::Empty(format!(
            "image: no usable pixel for ffcc (all {} pixels of the {h}x{w} working image are black, \
             saturated at or above {}, or have a channel at zero)",
            h * w,
            opts.saturation
        )));
    }
    pixels.iter_mut().for_each(|v| *v /= count);
    let mut edges = vec![0.0f64; n * n];
    let mut ecount = 0.0;
    for r in 1..h.saturating_sub(1) {
        for c in 1..w.saturating_sub(1) {
            let Some(centre) = ok[r * w + c] else {
                continue;
            };
            let mut dev = [0.0f64; 3];
            let mut all = true;
            'nb: for dr in [-1i64, 0, 1] {
                for dc in [-1i64, 0, 1] {
                    if dr == 0 && dc == 0 {
                        continue;
                    }
                    let (rr, cc) = ((r as i64 + dr) as usize, (c as i64 + dc) as usize);
                    let Some(q) = ok[rr * w + cc] else {
                        all = false;
                        break 'nb;
                    };
                    for ch in 0..3 {
                        dev[ch] += (centre[ch] - q[ch]).abs();
                    }
                }
            }
            if all && let Some(uv) = log_chroma(dev) {
                let wt = weight(&dev);
                splat(&mut edges, g, uv[0], uv[1], wt);
                ecount += wt;
            }
        }
    }
    if ecount > 0.0 {
        edges.iter_mut().for_each(|v| *v /= ecount);
    }
    Ok(vec![pixels, edges])
}

/// The bilinear splat of one point (the soft target of the convex loss).
pub(crate) fn point(g: &Geometry, uv: [f64; 2]) -> Vec<f64> {
    let mut t = vec![0.0; g.bins * g.bins];
    splat(&mut t, g, uv[0], uv[1], 1.0);
    t
}
