//! The estimators: the pointwise pass (Grey-World, White-Patch,
//! Shades-of-Grey) and the filtered members (General Grey-World, Grey-Edge).

use super::*;
use crate::error::{Error, Result};
use ndarray::{ArrayView3, Axis};
use rayon::prelude::*;

/// Estimates the illuminant colour of a linear RGB image `(h, w, 3)` (any
/// strides): a unit RGB vector.
///
/// # Errors
/// [`Error::Shape`] for a non-RGB or empty image; [`Error::Empty`] when no
/// pixel is usable (all black or saturated) or the statistic is zero.
///
/// # Examples
/// ```
/// use photoform::constancy::{estimate, EstimateOptions, Method};
/// use ndarray::Array3;
/// // A grey world under a reddish light.
/// let img = Array3::from_shape_fn((4, 4, 3), |(r, c, ch)| [0.6f32, 0.4, 0.2][ch] * (0.5 + 0.1 * ((r + c) % 3) as f32));
/// let e = estimate(img.view(), &Method::GreyWorld, &EstimateOptions::default()).unwrap();
/// let want = [0.6, 0.4, 0.2].map(|v: f64| v / (0.56f64).sqrt());
/// assert!((0..3).all(|c| (e[c] - want[c]).abs() < 1e-4));
/// ```
pub fn estimate(
    image: ArrayView3<'_, f32>,
    method: &Method,
    opts: &EstimateOptions,
) -> Result<[f64; 3]> {
    check_image(&image)?;
    method.check()?;
    opts.check()?;
    if let Method::GreyPixel { percent, sigma } = *method {
        return super::grey_pixel::estimate(image, percent, sigma, opts);
    }
    let (n0, p0, s0) = method.parameters();
    if n0 == 0
        && s0 == 0.0
        && !matches!(
            method,
            Method::WhitePatch {
                percentile: Some(_)
            }
        )
    {
        return estimate_pointwise(image, p0, opts, method);
    }
    let mut valid = valid_pixels(image, opts);
    let (n, p, sigma) = method.parameters();
    if n > 0 || sigma > 0.0 {
        let radius = filter::radius(sigma) + n as usize;
        valid = filter::erode(&valid, radius);
    }
    if !valid.iter().any(|&v| v) {
        return Err(Error::Empty(format!(
            "image: no usable pixel (all {} pixels are black, at or below {}, or saturated, at or above {}{})",
            valid.len(),
            opts.black,
            opts.saturation,
            if n > 0 || sigma > 0.0 {
                ", or too close to such pixels for the filter"
            } else {
                ""
            }
        )));
    }
    let mut e = [0.0f64; 3];
    // The image's own scale, to tell a zero statistic from rounding noise.
    let scale = image
        .lanes(Axis(2))
        .into_iter()
        .zip(valid.iter())
        .filter(|(_, v)| **v)
        .map(|(px, _)| (px[0].abs() + px[1].abs() + px[2].abs()) as f64 / 3.0)
        .fold(0.0f64, f64::max);
    for (c, ec) in e.iter_mut().enumerate() {
        let chan = image.index_axis(Axis(2), c);
        *ec = if n == 0 && sigma == 0.0 {
            if let Method::WhitePatch {
                percentile: Some(q),
            } = *method
            {
                percentile_of(
                    chan.iter()
                        .zip(valid.iter())
                        .filter(|(_, v)| **v)
                        .map(|(x, _)| *x),
                    q,
                )
            } else {
                minkowski(
                    chan.iter()
                        .zip(valid.iter())
                        .filter(|(_, v)| **v)
                        .map(|(x, _)| x.abs()),
                    p,
                )
            }
        } else {
            let plane = chan.to_owned();
            let response = filter::response(&plane, n, sigma);
            minkowski(
                response
                    .iter()
                    .zip(valid.iter())
                    .filter(|(_, v)| **v)
                    .map(|(x, _)| *x),
                p,
            )
        };
    }
    if e.iter().all(|&v| v <= 1e-5 * scale) {
        return Err(Error::Empty(format!(
            "image: the estimate {e:?} is zero: the usable pixels carry no signal for {method} (no edges?)"
        )));
    }
    unit(e)
}

/// The pointwise members (n = 0, σ = 0): a parallel pass over the rows
/// accumulating `Σ |v|^p` (or the maximum) of the usable pixels per channel.
/// For `p` other than 1 and ∞ a first pass finds each channel's maximum and
/// the powers are taken of `v / max` (in [0, 1]), so no `p` under- or
/// overflows: `e = max · (Σ (v / max)^p / N)^(1/p)`.
fn estimate_pointwise(
    image: ArrayView3<'_, f32>,
    p: f64,
    opts: &EstimateOptions,
    method: &Method,
) -> Result<[f64; 3]> {
    let (h, w, _) = image.dim();
    let pass = |p: f64, inv: [f32; 3]| -> [f64; 5] {
        image
            .axis_iter(Axis(0))
            .into_par_iter()
            .map(|row| {
                let mut a = [0.0f64; 5];
                match row.as_slice() {
                    Some(sl) => pointwise_row(sl, p, opts.saturation, opts.black, inv, &mut a),
                    None => {
                        let v: Vec<f32> = row.iter().copied().collect();
                        pointwise_row(&v, p, opts.saturation, opts.black, inv, &mut a);
                    }
                }
                a
            })
            .reduce(
                || [0.0f64; 5],
                |x, y| {
                    if p.is_infinite() {
                        [
                            x[0].max(y[0]),
                            x[1].max(y[1]),
                            x[2].max(y[2]),
                            x[3] + y[3],
                            x[4].max(y[4]),
                        ]
                    } else {
                        [
                            x[0] + y[0],
                            x[1] + y[1],
                            x[2] + y[2],
                            x[3] + y[3],
                            x[4].max(y[4]),
                        ]
                    }
                },
            )
    };
    let normalise = p != 1.0 && p.is_finite();
    let (acc, scale) = if normalise {
        let max = pass(f64::INFINITY, [1.0; 3]);
        let m = [max[0], max[1], max[2]];
        let inv = m.map(|v| if v > 0.0 { (1.0 / v) as f32 } else { 0.0 });
        (pass(p, inv), m)
    } else {
        (pass(p, [1.0; 3]), [1.0; 3])
    };
    if acc[3] == 0.0 {
        return Err(Error::Empty(format!(
            "image: no usable pixel (all {} pixels are black, at or below {}, or saturated, at or above {})",
            h * w,
            opts.black,
            opts.saturation
        )));
    }
    let e = if p.is_infinite() {
        [acc[0], acc[1], acc[2]]
    } else {
        [0, 1, 2].map(|c| scale[c] * (acc[c] / acc[3]).powf(1.0 / p))
    };
    if e.iter().all(|&v| v <= 1e-5 * acc[4]) {
        return Err(Error::Empty(format!(
            "image: the estimate {e:?} is zero: the usable pixels carry no signal for {method}"
        )));
    }
    unit(e)
}

/// One row of RGB triples: `a = [Σ|r·inv_r|^p, Σ|g·inv_g|^p, Σ|b·inv_b|^p,
/// count, max |v|]` (p = ∞: maxima of `|v|` instead of sums).
#[multiversion::multiversion(targets = "simd")]
fn pointwise_row(px: &[f32], p: f64, saturation: f32, black: f32, inv: [f32; 3], a: &mut [f64; 5]) {
    let ok = |q: &[f32]| {
        let m = q[0].max(q[1]).max(q[2]);
        m < saturation && m > black && q.iter().all(|v| v.is_finite())
    };
    if p.is_infinite() {
        for q in px.chunks_exact(3) {
            if ok(q) {
                for c in 0..3 {
                    a[c] = a[c].max(q[c].abs() as f64);
                }
                a[3] += 1.0;
                a[4] = a[4].max(q[0].abs().max(q[1].abs()).max(q[2].abs()) as f64);
            }
        }
        return;
    }
    // Blocks of f32 partial sums, flushed to f64.
    let ip = if p.fract() == 0.0 && p <= 16.0 {
        p as i32
    } else {
        0
    };
    for block in px.chunks(3 * 256) {
        let (mut s, mut n, mut mx) = ([0.0f32; 3], 0.0f32, 0.0f32);
        for q in block.chunks_exact(3) {
            let m = q[0].max(q[1]).max(q[2]);
            let keep = m < saturation && m > black;
            let f = if keep { 1.0f32 } else { 0.0 };
            for c in 0..3 {
                let v = if keep { q[c].abs() * inv[c] } else { 0.0 };
                s[c] += match ip {
                    1 => v,
                    0 => v.powf(p as f32),
                    k => v.powi(k),
                };
            }
            n += f;
            mx = mx.max(if keep { m.abs() } else { 0.0 });
        }
        for c in 0..3 {
            a[c] += s[c] as f64;
        }
        a[3] += n as f64;
        a[4] = a[4].max(mx as f64);
    }
    let _ = ok;
}

/// `(Σ x^p / N)^(1/p)` (p = ∞: max), the powers taken of `x / max x` so
/// that no `p` under- or overflows.
fn minkowski(values: impl Iterator<Item = f32>, p: f64) -> f64 {
    if p.is_infinite() {
        return values.fold(0.0f32, f32::max) as f64;
    }
    if p == 1.0 {
        let (mut sum, mut n) = (0.0f64, 0usize);
        for v in values {
            sum += v as f64;
            n += 1;
        }
        return sum / n.max(1) as f64;
    }
    let v: Vec<f32> = values.collect();
    let m = v.iter().fold(0.0f32, |a, &b| a.max(b.abs())) as f64;
    if !(m > 0.0) {
        return 0.0;
    }
    let sum: f64 = if p.fract() == 0.0 && p <= 16.0 {
        let k = p as i32;
        v.iter().map(|&x| (x as f64 / m).powi(k)).sum()
    } else {
        v.iter().map(|&x| (x as f64 / m).abs().powf(p)).sum()
    };
    m * (sum / v.len().max(1) as f64).powf(1.0 / p)
}

/// The `q`-th percentile (linear interpolation between order statistics).
fn percentile_of(values: impl Iterator<Item = f32>, q: f64) -> f64 {
    let mut v: Vec<f32> = values.collect();
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f32::total_cmp);
    let pos = q / 100.0 * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    let f = pos - lo as f64;
    v[lo] as f64 * (1.0 - f) + v[hi] as f64 * f
}
