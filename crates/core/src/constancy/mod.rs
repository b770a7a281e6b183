//! Colour constancy: the statistics-based family of van de Weijer, Gevers &
//! Gijsenij, "Edge-based color constancy", IEEE TIP 2007:
//!
//! ```text
//! e_c ∝ ( Σ_x | ∂ⁿ f_c,σ / ∂xⁿ |^p )^(1/p)
//! ```
//!
//! with `f_σ` the image smoothed by a Gaussian of standard deviation σ,
//! `|∂ⁿ f|` the Frobenius norm of its n-th order derivatives (n = 1:
//! `√(fx² + fy²)`; n = 2: `√(fxx² + 2 fxy² + fyy²)`), and p = ∞ the maximum.
//!
//! | method | n | p | σ |
//! |---|---|---|---|
//! | Grey-World | 0 | 1 | 0 |
//! | White-Patch (max-RGB) | 0 | ∞ (or a top percentile) | 0 |
//! | Shades-of-Grey | 0 | p (6) | 0 |
//! | General Grey-World | 0 | p (6) | σ (2) |
//! | Grey-Edge 1st order | 1 | p (6) | σ (2) |
//! | Grey-Edge 2nd order | 2 | p (6) | σ (2) |
//!
//! Estimates are unit RGB vectors, separate from the correction
//! ([`correct`], a von Kries diagonal). Saturated pixels (any channel at or
//! above [`EstimateOptions::saturation`]) and black pixels (every channel at
//! or below [`EstimateOptions::black`]) are excluded, and for σ > 0 or n > 0
//! so is every pixel whose filter support reaches one of them.

mod evaluate;
mod filter;

pub use crate::io::constancy_set::{ConstancySet, Item, load_constancy_set, read_item};
pub use evaluate::{AngularStats, MethodResult, evaluate, recovery_error, recovery_stats};

use crate::error::{Error, Result};
use ndarray::{Array2, Array3, ArrayView3, Axis, Zip};
use rayon::prelude::*;
use serde::Serialize;
use std::fmt;
use std::str::FromStr;

/// Pixels with any channel at or above this are excluded from estimation
/// (the cc2018 protocol drops max channel >= 0.95).
pub const DEFAULT_SATURATION: f32 = 0.95;

/// Pixels with every channel at or below this are excluded as black.
pub const DEFAULT_BLACK: f32 = 0.0;

/// A member of the Grey-World family.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[non_exhaustive]
pub enum Method {
    /// Mean of each channel.
    GreyWorld,
    /// Maximum of each channel, or its `percentile` (e.g. 99) when given.
    WhitePatch {
        /// Top percentile in (0, 100], `None` for the maximum.
        percentile: Option<f64>,
    },
    /// Minkowski p-norm of each channel.
    ShadesOfGrey {
        /// The norm (>= 1).
        p: f64,
    },
    /// p-norm of the Gaussian-smoothed channels.
    GeneralGreyWorld {
        /// The norm.
        p: f64,
        /// Gaussian standard deviation in pixels.
        sigma: f64,
    },
    /// p-norm of the Gaussian derivatives of order 1 or 2.
    GreyEdge {
        /// 1 or 2.
        order: u8,
        /// The norm; `f64::INFINITY` for the maximum.
        p: f64,
        /// Gaussian standard deviation in pixels.
        sigma: f64,
    },
}

impl Method {
    /// The family with its default parameters, in a fixed order.
    pub fn all() -> Vec<Method> {
        vec![
            Method::GreyWorld,
            Method::WhitePatch { percentile: None },
            Method::ShadesOfGrey { p: 6.0 },
            Method::GeneralGreyWorld { p: 6.0, sigma: 2.0 },
            Method::GreyEdge {
                order: 1,
                p: 6.0,
                sigma: 2.0,
            },
            Method::GreyEdge {
                order: 2,
                p: 6.0,
                sigma: 2.0,
            },
        ]
    }

    /// `(n, p, σ)` of the general formula.
    pub fn parameters(&self) -> (u8, f64, f64) {
        match *self {
            Method::GreyWorld => (0, 1.0, 0.0),
            Method::WhitePatch { .. } => (0, f64::INFINITY, 0.0),
            Method::ShadesOfGrey { p } => (0, p, 0.0),
            Method::GeneralGreyWorld { p, sigma } => (0, p, sigma),
            Method::GreyEdge { order, p, sigma } => (order, p, sigma),
        }
    }

    /// Canonical name (`grey-world`, `white-patch`, `shades-of-grey`,
    /// `general-grey-world`, `grey-edge-1`, `grey-edge-2`).
    pub fn name(&self) -> &'static str {
        match self {
            Method::GreyWorld => "grey-world",
            Method::WhitePatch { .. } => "white-patch",
            Method::ShadesOfGrey { .. } => "shades-of-grey",
            Method::GeneralGreyWorld { .. } => "general-grey-world",
            Method::GreyEdge { order: 1, .. } => "grey-edge-1",
            Method::GreyEdge { .. } => "grey-edge-2",
        }
    }

    /// Name with parameters, e.g. `shades-of-grey(p=6)`.
    pub fn label(&self) -> String {
        match *self {
            Method::GreyWorld => "grey-world".into(),
            Method::WhitePatch { percentile: None } => "white-patch(max)".into(),
            Method::WhitePatch {
                percentile: Some(q),
            } => format!("white-patch(top {q}%)"),
            Method::ShadesOfGrey { p } => format!("shades-of-grey(p={p})"),
            Method::GeneralGreyWorld { p, sigma } => {
                format!("general-grey-world(p={p},sigma={sigma})")
            }
            Method::GreyEdge { order, p, sigma } => {
                format!("grey-edge-{order}(p={p},sigma={sigma})")
            }
        }
    }

    /// A method by name with optional parameters (`None` = default).
    ///
    /// # Errors
    /// [`Error::Parameter`] for an unknown name or parameters out of range.
    pub fn from_parts(
        name: &str,
        p: Option<f64>,
        sigma: Option<f64>,
        percentile: Option<f64>,
    ) -> Result<Self> {
        let m = match name.to_ascii_lowercase().replace('_', "-").as_str() {
            "grey-world" | "gray-world" | "gw" => Method::GreyWorld,
            "white-patch" | "max-rgb" | "wp" => Method::WhitePatch { percentile },
            "shades-of-grey" | "shades-of-gray" | "sog" => Method::ShadesOfGrey {
                p: p.unwrap_or(6.0),
            },
            "general-grey-world" | "general-gray-world" | "ggw" => Method::GeneralGreyWorld {
                p: p.unwrap_or(6.0),
                sigma: sigma.unwrap_or(2.0),
            },
            "grey-edge" | "grey-edge-1" | "gray-edge" | "gray-edge-1" | "ge1" => Method::GreyEdge {
                order: 1,
                p: p.unwrap_or(6.0),
                sigma: sigma.unwrap_or(2.0),
            },
            "grey-edge-2" | "gray-edge-2" | "ge2" => Method::GreyEdge {
                order: 2,
                p: p.unwrap_or(6.0),
                sigma: sigma.unwrap_or(2.0),
            },
            _ => {
                return Err(Error::parameter(
                    "method",
                    format!(
                        "unknown constancy method {name:?}; expected grey-world, white-patch, shades-of-grey, \
                         general-grey-world, grey-edge-1 or grey-edge-2"
                    ),
                ));
            }
        };
        m.check()?;
        Ok(m)
    }

    fn check(&self) -> Result<()> {
        let (n, p, sigma) = self.parameters();
        if !(p >= 1.0) {
            return Err(Error::parameter(
                "p",
                format!("{p} must be >= 1 (or infinite)"),
            ));
        }
        if !(sigma >= 0.0 && sigma.is_finite() && sigma <= 50.0) {
            return Err(Error::parameter(
                "sigma",
                format!("{sigma} must be in [0, 50]"),
            ));
        }
        if n > 2 {
            return Err(Error::parameter(
                "order",
                format!("{n}; expected 0, 1 or 2"),
            ));
        }
        if let Method::WhitePatch {
            percentile: Some(q),
        } = *self
            && !(q > 0.0 && q <= 100.0)
        {
            return Err(Error::parameter(
                "percentile",
                format!("{q} must be in (0, 100]"),
            ));
        }
        Ok(())
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.label())
    }
}

impl FromStr for Method {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Method::from_parts(s, None, None, None)
    }
}

/// Options of [`estimate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimateOptions {
    /// Exclude pixels with any channel `>=` this.
    pub saturation: f32,
    /// Exclude pixels with every channel `<=` this.
    pub black: f32,
}

impl Default for EstimateOptions {
    fn default() -> Self {
        EstimateOptions {
            saturation: DEFAULT_SATURATION,
            black: DEFAULT_BLACK,
        }
    }
}

/// The pixels used for estimation: not saturated, not black.
pub fn valid_pixels(image: ArrayView3<'_, f32>, opts: &EstimateOptions) -> Array2<bool> {
    Zip::from(image.lanes(Axis(2))).par_map_collect(|px| {
        let (r, g, b) = (px[0], px[1], px[2]);
        let max = r.max(g).max(b);
        max < opts.saturation && max > opts.black && r.is_finite() && g.is_finite() && b.is_finite()
    })
}

fn check_image(image: &ArrayView3<'_, f32>) -> Result<()> {
    crate::check::rgb(image, "image").map(|_| ())
}

/// Normalises to unit length.
fn unit(e: [f64; 3]) -> Result<[f64; 3]> {
    let n = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
    if !(n > 0.0 && n.is_finite()) {
        return Err(Error::Empty(format!(
            "image: the estimate {e:?} is zero: the usable pixels carry no signal for this method"
        )));
    }
    Ok(e.map(|v| v / n))
}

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

/// Grey-World on 8-bit data without conversion: the channel means over the
/// usable pixels (thresholds in [0, 1] units, applied as 8-bit levels).
///
/// # Errors
/// As [`estimate`].
pub fn estimate_grey_world_u8(
    image: ArrayView3<'_, u8>,
    opts: &EstimateOptions,
) -> Result<[f64; 3]> {
    let (h, w, c) = image.dim();
    if c != 3 || h == 0 || w == 0 {
        return Err(Error::shape(
            "image",
            "a non-empty (h, w, 3) RGB image",
            format!("{:?}", image.shape()),
        ));
    }
    let sat = (opts.saturation * 255.0).ceil().clamp(0.0, 256.0) as u16;
    let black = (opts.black * 255.0).floor().clamp(-1.0, 255.0) as i16;
    let sums = image
        .axis_iter(Axis(0))
        .into_par_iter()
        .map(|row| {
            let mut s = [0u64; 4];
            match row.as_slice() {
                Some(sl) => sum_rgb_u8(sl, sat, black, &mut s),
                None => {
                    let v: Vec<u8> = row.iter().copied().collect();
                    sum_rgb_u8(&v, sat, black, &mut s);
                }
            }
            s
        })
        .reduce(
            || [0u64; 4],
            |a, b| [a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3]],
        );
    if sums[3] == 0 {
        return Err(Error::Empty(format!(
            "image: no usable pixel (all {} pixels are black or saturated)",
            h * w
        )));
    }
    unit([sums[0] as f64, sums[1] as f64, sums[2] as f64])
}

#[multiversion::multiversion(targets = "simd")]
fn sum_rgb_u8(px: &[u8], sat: u16, black: i16, out: &mut [u64; 4]) {
    let (mut r, mut g, mut b, mut n) = (0u32, 0u32, 0u32, 0u32);
    for chunk in px.chunks(3 * 4096) {
        for p in chunk.chunks_exact(3) {
            let m = p[0].max(p[1]).max(p[2]);
            let ok = ((m as u16) < sat && (m as i16) > black) as u32;
            r += ok * p[0] as u32;
            g += ok * p[1] as u32;
            b += ok * p[2] as u32;
            n += ok;
        }
        out[0] += r as u64;
        out[1] += g as u64;
        out[2] += b as u64;
        out[3] += n as u64;
        (r, g, b, n) = (0, 0, 0, 0);
    }
}

/// How to apply the von Kries correction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[non_exhaustive]
pub enum Correction {
    /// Map the illuminant to a neutral grey of the same luminance (BT.709
    /// weights): gain `g_c = Y(e) / e_c`.
    Neutral,
    /// The exercise's form: scale each channel so its mean over the whole
    /// image becomes `target` (128/255 for 8-bit data in [0, 1] units). The
    /// illuminant is not used.
    TargetMean {
        /// The mean every channel gets.
        target: f32,
    },
}

/// The exercise's target: 128 of 255.
pub const EXERCISE_TARGET: f32 = 128.0 / 255.0;

/// BT.709 luminance weights.
const LUMA: [f32; 3] = crate::standards::BT709;

impl FromStr for Correction {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "neutral" => Ok(Correction::Neutral),
            "exercise" | "mean-128" => Ok(Correction::TargetMean {
                target: EXERCISE_TARGET,
            }),
            _ => Err(Error::parameter(
                "form",
                format!("unknown correction {s:?}; expected neutral or exercise"),
            )),
        }
    }
}

/// The per-channel gains of a correction.
///
/// # Errors
/// [`Error::Parameter`] for a non-positive or non-finite illuminant;
/// [`Error::Empty`] for a channel whose mean is zero in the exercise form.
pub fn gains(
    image: ArrayView3<'_, f32>,
    illuminant: [f64; 3],
    form: &Correction,
) -> Result<[f32; 3]> {
    check_image(&image)?;
    match *form {
        Correction::Neutral => {
            if illuminant.iter().any(|&v| !(v > 0.0 && v.is_finite())) {
                return Err(Error::parameter(
                    "illuminant",
                    format!("{illuminant:?}: every component must be positive and finite"),
                ));
            }
            let y: f64 = (0..3).map(|c| LUMA[c] as f64 * illuminant[c]).sum();
            Ok([0, 1, 2].map(|c| (y / illuminant[c]) as f32))
        }
        Correction::TargetMean { target } => {
            let n = (image.dim().0 * image.dim().1) as f64;
            let mut g = [0.0f32; 3];
            for (c, gc) in g.iter_mut().enumerate() {
                let mean = image
                    .index_axis(Axis(2), c)
                    .iter()
                    .map(|&v| v as f64)
                    .sum::<f64>()
                    / n;
                if !(mean > 0.0) {
                    return Err(Error::Empty(format!(
                        "image: channel {c} has mean {mean}; cannot scale it to {target}"
                    )));
                }
                *gc = (target as f64 / mean) as f32;
            }
            Ok(g)
        }
    }
}

/// Applies per-channel gains; with `clip`, values end in [0, 1].
pub fn apply_gains(image: ArrayView3<'_, f32>, gains: [f32; 3], clip: bool) -> Array3<f32> {
    let (h, w, _) = image.dim();
    let mut out = Array3::<f32>::zeros((h, w, 3));
    out.axis_iter_mut(Axis(0))
        .into_par_iter()
        .zip(image.axis_iter(Axis(0)).into_par_iter())
        .for_each(|(mut o, i)| match (o.as_slice_mut(), i.as_slice()) {
            (Some(os), Some(is)) => gains_row(os, is, gains, clip),
            (Some(os), None) => {
                let v: Vec<f32> = i.iter().copied().collect();
                gains_row(os, &v, gains, clip);
            }
            _ => {}
        });
    out
}

#[multiversion::multiversion(targets = "simd")]
fn gains_row(out: &mut [f32], px: &[f32], g: [f32; 3], clip: bool) {
    // Twelve values (four pixels) at a time with the gains repeated, so the
    // loop vectorises despite the interleaved channels.
    let g12 = [
        g[0], g[1], g[2], g[0], g[1], g[2], g[0], g[1], g[2], g[0], g[1], g[2],
    ];
    let full = px.len() - px.len() % 12;
    for (o, i) in out[..full]
        .chunks_exact_mut(12)
        .zip(px[..full].chunks_exact(12))
    {
        for k in 0..12 {
            let v = i[k] * g12[k];
            o[k] = if clip { v.clamp(0.0, 1.0) } else { v };
        }
    }
    for k in full..px.len().min(out.len()) {
        let v = px[k] * g[k % 3];
        out[k] = if clip { v.clamp(0.0, 1.0) } else { v };
    }
}

/// Corrects an image: [`gains`] then [`apply_gains`].
///
/// # Errors
/// As [`gains`].
pub fn correct(
    image: ArrayView3<'_, f32>,
    illuminant: [f64; 3],
    form: &Correction,
    clip: bool,
) -> Result<Array3<f32>> {
    let g = gains(image, illuminant, form)?;
    Ok(apply_gains(image, g, clip))
}

/// 8-bit correction through one lookup table per channel (rounded, clipped
/// to 0..=255 by nature of the output type).
pub fn apply_gains_u8(image: ArrayView3<'_, u8>, gains: [f32; 3]) -> Array3<u8> {
    let lut: [[u8; 256]; 3] = [0, 1, 2].map(|c| {
        let mut t = [0u8; 256];
        for (v, o) in t.iter_mut().enumerate() {
            *o = (v as f32 * gains[c]).round().clamp(0.0, 255.0) as u8;
        }
        t
    });
    let (h, w, _) = image.dim();
    let mut out = Array3::<u8>::zeros((h, w, 3));
    out.axis_iter_mut(Axis(0))
        .into_par_iter()
        .zip(image.axis_iter(Axis(0)).into_par_iter())
        .for_each(|(mut o, i)| match (o.as_slice_mut(), i.as_slice()) {
            (Some(os), Some(is)) => {
                for (op, ip) in os.chunks_exact_mut(3).zip(is.chunks_exact(3)) {
                    op[0] = lut[0][ip[0] as usize];
                    op[1] = lut[1][ip[1] as usize];
                    op[2] = lut[2][ip[2] as usize];
                }
            }
            _ => {
                Zip::from(o.lanes_mut(Axis(1)))
                    .and(i.lanes(Axis(1)))
                    .for_each(|mut op, ip| {
                        for c in 0..3 {
                            op[c] = lut[c][ip[c] as usize];
                        }
                    });
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene(h: usize, w: usize, light: [f32; 3]) -> Array3<f32> {
        // Random reflectances whose mean is grey (each channel's mean 0.5).
        let mut s = 12345u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 33) as f32) / (1u64 << 31) as f32
        };
        let mut a = Array3::from_shape_fn((h, w, 3), |_| rnd());
        // Make the means exactly 0.5 per channel.
        for c in 0..3 {
            let m = a.index_axis(Axis(2), c).mean().unwrap_or(0.5);
            a.index_axis_mut(Axis(2), c)
                .mapv_inplace(|v| v * 0.5 / m * light[c]);
        }
        a
    }

    fn angle(a: [f64; 3], b: [f64; 3]) -> f64 {
        recovery_error(a, b).unwrap_or(f64::NAN)
    }

    #[test]
    fn grey_world_recovers_a_known_light() {
        let light = [0.9f32, 0.6, 0.3];
        // Keep everything below saturation.
        let img = scene(64, 80, light).mapv(|v| v * 0.9);
        let e = estimate(
            img.view(),
            &Method::GreyWorld,
            &EstimateOptions {
                saturation: 2.0,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(angle(e, light.map(f64::from)) < 0.1, "{e:?}");
    }

    /// The Minkowski statistic in f64 by the plain formula, the reference
    /// for any p where it does not underflow.
    fn reference(img: &Array3<f32>, p: f64) -> [f64; 3] {
        let mut e = [0.0f64; 3];
        let mut n = 0.0;
        for px in img.lanes(Axis(2)) {
            let m = px[0].max(px[1]).max(px[2]);
            if m < 0.95 && m > 0.0 {
                for c in 0..3 {
                    e[c] += (px[c] as f64).powf(p);
                }
                n += 1.0;
            }
        }
        unit(e.map(|v| (v / n).powf(1.0 / p))).unwrap()
    }

    #[test]
    fn shades_of_grey_is_right_for_any_p() {
        let light = [0.9f32, 0.6, 0.3];
        let img = scene(24, 24, light).mapv(|v| v * 0.8);
        let opts = EstimateOptions::default();
        // Large p tends to White-Patch (the per-channel maxima).
        let wp = estimate(img.view(), &Method::WhitePatch { percentile: None }, &opts).unwrap();
        let big = estimate(img.view(), &Method::ShadesOfGrey { p: 1000.0 }, &opts).unwrap();
        let d = recovery_error(wp, big).unwrap();
        assert!(
            d < 0.5,
            "p = 1000 is {d} deg from White-Patch: {big:?} vs {wp:?}"
        );
        // Where the plain formula is exact, both paths agree with it.
        for p in [1.5, 2.0, 6.0, 13.0, 40.0] {
            let want = reference(&img, p);
            let sog = estimate(img.view(), &Method::ShadesOfGrey { p }, &opts).unwrap();
            assert!(
                recovery_error(want, sog).unwrap() < 1e-3,
                "p = {p}: {sog:?} vs {want:?}"
            );
            // The general (filtered) path with sigma = 0 through `minkowski`.
            let ggw = estimate(
                img.view(),
                &Method::GeneralGreyWorld { p, sigma: 0.0 },
                &opts,
            )
            .unwrap();
            assert!(recovery_error(want, ggw).unwrap() < 1e-3, "ggw p = {p}");
        }
        // A dim image: the same estimate as the bright one at p = 50 (the
        // powers of values near 0.004 underflow f32 without normalising).
        let dim = img.mapv(|v| v / 200.0);
        let a = estimate(img.view(), &Method::ShadesOfGrey { p: 50.0 }, &opts).unwrap();
        let b = estimate(dim.view(), &Method::ShadesOfGrey { p: 50.0 }, &opts).unwrap();
        assert!(recovery_error(a, b).unwrap() < 1e-3, "{a:?} vs {b:?}");
        let g = estimate(
            dim.view(),
            &Method::GreyEdge {
                order: 1,
                p: 400.0,
                sigma: 1.0,
            },
            &opts,
        )
        .unwrap();
        assert!(g.iter().all(|v| v.is_finite() && *v > 0.0), "{g:?}");
    }

    #[test]
    fn white_patch_finds_the_patch() {
        let mut img = Array3::from_elem((20, 20, 3), 0.1f32);
        for r in 5..8 {
            for c in 5..8 {
                img[[r, c, 0]] = 0.8;
                img[[r, c, 1]] = 0.7;
                img[[r, c, 2]] = 0.5;
            }
        }
        let e = estimate(
            img.view(),
            &Method::WhitePatch { percentile: None },
            &EstimateOptions::default(),
        )
        .unwrap();
        assert!(angle(e, [0.8, 0.7, 0.5]) < 1e-4);
        // The 99th percentile still sees it (9 of 400 pixels); the 90th does not.
        let e = estimate(
            img.view(),
            &Method::WhitePatch {
                percentile: Some(99.0),
            },
            &EstimateOptions::default(),
        )
        .unwrap();
        assert!(angle(e, [0.8, 0.7, 0.5]) < 1e-4);
        let e = estimate(
            img.view(),
            &Method::WhitePatch {
                percentile: Some(90.0),
            },
            &EstimateOptions::default(),
        )
        .unwrap();
        assert!(angle(e, [1.0, 1.0, 1.0]) < 1e-4);
    }

    #[test]
    fn grey_image_gives_the_neutral_illuminant() {
        let img = Array3::from_shape_fn((16, 16, 3), |(r, c, _)| {
            0.1 + 0.02 * ((r * 3 + c) % 20) as f32
        });
        for m in Method::all() {
            let e = estimate(img.view(), &m, &EstimateOptions::default()).unwrap();
            assert!(angle(e, [1.0, 1.0, 1.0]) < 1e-3, "{m}: {e:?}");
        }
    }

    #[test]
    fn unusable_images_are_errors() {
        let black = Array3::<f32>::zeros((8, 8, 3));
        let e = estimate(
            black.view(),
            &Method::GreyWorld,
            &EstimateOptions::default(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("no usable pixel"), "{e}");
        let sat = Array3::<f32>::ones((8, 8, 3));
        assert!(
            estimate(
                sat.view(),
                &Method::ShadesOfGrey { p: 6.0 },
                &EstimateOptions::default()
            )
            .is_err()
        );
        let flat = Array3::<f32>::from_elem((8, 8, 3), 0.5);
        // A flat image has no edges.
        let e = estimate(
            flat.view(),
            &Method::GreyEdge {
                order: 1,
                p: 6.0,
                sigma: 1.0,
            },
            &EstimateOptions::default(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("zero"), "{e}");
        assert!(
            estimate(
                Array3::<f32>::zeros((8, 8, 2)).view(),
                &Method::GreyWorld,
                &EstimateOptions::default()
            )
            .is_err()
        );
        assert!(Method::from_parts("shades-of-grey", Some(0.5), None, None).is_err());
        assert!("magic".parse::<Method>().is_err());
        assert!(
            estimate_grey_world_u8(
                ndarray::Array3::<u8>::zeros((4, 4, 3)).view(),
                &EstimateOptions::default()
            )
            .is_err()
        );
    }

    #[test]
    fn u8_path_equals_float_path() {
        let img = Array3::from_shape_fn((30, 40, 3), |(r, c, ch)| {
            ((r * 7 + c * 13 + ch * 29) % 256) as u8
        });
        let f = img.mapv(|v| v as f32 / 255.0);
        let a = estimate_grey_world_u8(img.view(), &EstimateOptions::default()).unwrap();
        let b = estimate(f.view(), &Method::GreyWorld, &EstimateOptions::default()).unwrap();
        assert!(angle(a, b) < 1e-6, "{a:?} {b:?}");
        let g = [1.2f32, 0.9, 1.05];
        let o = apply_gains_u8(img.view(), g);
        let of = apply_gains(f.view(), g, true);
        for (x, y) in o.iter().zip(of.iter()) {
            assert!((*x as f32 - y * 255.0).abs() <= 0.5 + 1e-3);
        }
    }

    #[test]
    fn corrections() {
        let light = [0.9f32, 0.6, 0.3];
        let img = scene(32, 32, light).mapv(|v| v * 0.5);
        let e = [0.9, 0.6, 0.3];
        let out = correct(img.view(), e, &Correction::Neutral, false).unwrap();
        // The illuminant colour becomes grey of the same luminance: channel means equal.
        let m: Vec<f32> = (0..3)
            .map(|c| out.index_axis(Axis(2), c).mean().unwrap())
            .collect();
        assert!(
            (m[0] - m[1]).abs() < 1e-4 && (m[1] - m[2]).abs() < 1e-4,
            "{m:?}"
        );
        let ex = correct(
            img.view(),
            e,
            &Correction::TargetMean {
                target: EXERCISE_TARGET,
            },
            false,
        )
        .unwrap();
        for c in 0..3 {
            assert!((ex.index_axis(Axis(2), c).mean().unwrap() * 255.0 - 128.0).abs() < 1e-3);
        }
        assert!(correct(img.view(), [0.0, 1.0, 1.0], &Correction::Neutral, false).is_err());
    }
}
