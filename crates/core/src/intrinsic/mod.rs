//! Intrinsic images: `image = albedo × shading`.
//!
//! [`compose`] multiplies the two (per channel, a grey shading times an RGB
//! albedo), [`dominant_colour`] and [`recolour`] replace a material's
//! colour, and three decompositions split images into albedo and shading:
//! [`retinex`] (Colour Retinex after Grosse et al. 2009, one image),
//! [`weiss`] (Weiss 2001, a stack under varying light) and
//! [`from_photometric_stereo`]. [`lmse`] and [`lmse_score`] are the MIT
//! Intrinsic Images metric.
//!
//! Images are `(h, w, c)` float32 in linear units; shadings are `(h, w)`.

mod lmse;
mod synthetic;

pub use lmse::{LMSE_STEP, LMSE_WINDOW, lmse, lmse_score};
pub use synthetic::{IntrinsicScene, intrinsic_scene};

use crate::error::{Error, Result};
use crate::integrate::solve_edges;
use crate::photometric::{ColourMode, Lights, SolveOptions, solve};
use ndarray::{Array2, Array3, ArrayView2, ArrayView3, ArrayView4, Axis, Zip};
use rayon::prelude::*;

/// Values at or below this are raised to it before a logarithm.
pub const DEFAULT_LOG_FLOOR: f32 = 1e-4;

fn same_size(what: &str, a: (usize, usize), b: (usize, usize)) -> Result<()> {
    if a != b {
        return Err(Error::shape(
            what,
            format!("{}x{} (h x w) like the first input", a.0, a.1),
            format!("{}x{}", b.0, b.1),
        ));
    }
    Ok(())
}

/// `albedo × shading` per channel: `albedo` `(h, w, 1 | 3)`, `shading`
/// `(h, w, 1)` (grey, applied to every channel) or the albedo's channels.
///
/// # Errors
/// [`Error::Shape`] for different sizes or channel counts.
pub fn compose(albedo: ArrayView3<'_, f32>, shading: ArrayView3<'_, f32>) -> Result<Array3<f32>> {
    let (h, w, ca) = albedo.dim();
    let (hs, ws, cs) = shading.dim();
    same_size("shading", (h, w), (hs, ws))?;
    if !(ca == 1 || ca == 3) {
        return Err(Error::shape("albedo", "1 or 3 channels", format!("{ca}")));
    }
    if !(cs == 1 || cs == ca) {
        return Err(Error::shape(
            "shading",
            format!("1 or {ca} channels (the albedo's)"),
            format!("{cs}"),
        ));
    }
    let c = ca.max(cs);
    let mut out = Array3::<f32>::zeros((h, w, c));
    Zip::indexed(&mut out).par_for_each(|(r, x, k), o| {
        *o = albedo[[r, x, k.min(ca - 1)]] * shading[[r, x, k.min(cs - 1)]];
    });
    Ok(out)
}

/// Mean and maximum absolute difference, in the images' units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Difference {
    /// Mean over every sample.
    pub mean: f64,
    /// Largest.
    pub max: f64,
}

/// The reconstruction error of `a` against `b` (same shape).
///
/// # Errors
/// [`Error::Shape`] if the shapes differ; [`Error::Empty`] for empty images.
pub fn difference(a: ArrayView3<'_, f32>, b: ArrayView3<'_, f32>) -> Result<Difference> {
    if a.dim() != b.dim() {
        return Err(Error::shape(
            "original",
            format!("{:?} like the composition", a.dim()),
            format!("{:?}", b.dim()),
        ));
    }
    if a.is_empty() {
        return Err(Error::Empty("the images have no pixels".into()));
    }
    let (sum, max) = Zip::from(&a)
        .and(&b)
        .fold((0.0f64, 0.0f64), |(s, m), &x, &y| {
            let d = (x as f64 - y as f64).abs();
            (s + d, m.max(d))
        });
    Ok(Difference {
        mean: sum / a.len() as f64,
        max,
    })
}

/// The object mask of an albedo image: where any channel is above 0.
pub fn albedo_mask(albedo: ArrayView3<'_, f32>) -> Array2<bool> {
    albedo.map_axis(Axis(2), |px| px.iter().any(|&v| v > 0.0))
}

fn resolve_mask(
    albedo: ArrayView3<'_, f32>,
    mask: Option<ArrayView2<'_, bool>>,
) -> Result<Array2<bool>> {
    let (h, w, _) = albedo.dim();
    let m = match mask {
        Some(m) => {
            same_size("mask", (h, w), m.dim())?;
            m.to_owned()
        }
        None => albedo_mask(albedo),
    };
    if !m.iter().any(|&v| v) {
        return Err(Error::Empty(
            "the mask selects no pixel (an all-black albedo has no object)".into(),
        ));
    }
    Ok(m)
}

/// The material's colour: the most frequent colour inside the mask (default:
/// where the albedo is not black), found on an 8-bit lattice and refined to
/// the mean of the pixels within one level of it. RGB in the albedo's units;
/// pixels that are not finite (NaN, infinity) are left out.
///
/// # Errors
/// [`Error::Shape`] for a non-RGB albedo or a mask of another size;
/// [`Error::Empty`] if the mask selects nothing.
pub fn dominant_colour(
    albedo: ArrayView3<'_, f32>,
    mask: Option<ArrayView2<'_, bool>>,
) -> Result<[f32; 3]> {
    if albedo.dim().2 != 3 {
        return Err(Error::shape(
            "albedo",
            "3 channels (RGB)",
            format!("{}", albedo.dim().2),
        ));
    }
    let m = resolve_mask(albedo, mask)?;
    let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u32;
    let mut counts = std::collections::HashMap::<u32, usize>::new();
    Zip::from(albedo.lanes(Axis(2)))
        .and(&m)
        .for_each(|px, &inside| {
            // A NaN or infinite pixel is no colour (an EXR may hold them).
            if inside && px.iter().all(|v| v.is_finite()) {
                *counts
                    .entry(q(px[0]) << 16 | q(px[1]) << 8 | q(px[2]))
                    .or_insert(0) += 1;
            }
        });
    // Most frequent; ties to the smaller key so the result is deterministic.
    let (&key, _) = counts
        .iter()
        .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0)))
        .ok_or_else(|| Error::Empty("no finite pixel inside the mask".into()))?;
    let mode = [key >> 16, (key >> 8) & 255, key & 255];
    let mut sum = [0.0f64; 3];
    let mut n = 0usize;
    Zip::from(albedo.lanes(Axis(2)))
        .and(&m)
        .for_each(|px, &inside| {
            if inside
                && px.iter().all(|v| v.is_finite())
                && (0..3).all(|c| q(px[c]).abs_diff(mode[c]) <= 1)
            {
                for c in 0..3 {
                    sum[c] += px[c] as f64;
                }
                n += 1;
            }
        });
    Ok(sum.map(|s| (s / n.max(1) as f64) as f32))
}

/// Recolours the material: inside the mask every albedo channel is scaled
/// by `new / dominant` (so texture and shading of the material survive;
/// where the dominant channel is 0 the new value is set), clamped to
/// [0, 1]. Returns the new albedo and the dominant colour it replaced.
///
/// # Errors
/// As [`dominant_colour`]; [`Error::Parameter`] for a non-finite or negative colour.
pub fn recolour(
    albedo: ArrayView3<'_, f32>,
    mask: Option<ArrayView2<'_, bool>>,
    new: [f32; 3],
) -> Result<(Array3<f32>, [f32; 3])> {
    if new.iter().any(|v| !v.is_finite() || *v < 0.0) {
        return Err(Error::parameter(
            "colour",
            format!("{new:?}: expected finite values >= 0"),
        ));
    }
    let old = dominant_colour(albedo, mask)?;
    let m = resolve_mask(albedo, mask)?;
    let mut out = albedo.to_owned();
    Zip::from(out.lanes_mut(Axis(2)))
        .and(&m)
        .par_for_each(|mut px, &inside| {
            if inside {
                for c in 0..3 {
                    px[c] = if old[c] > 0.0 {
                        px[c] * new[c] / old[c]
                    } else {
                        new[c]
                    }
                    .clamp(0.0, 1.0);
                }
            }
        });
    Ok((out, old))
}

/// A decomposition method (`retinex`, `weiss`, `ps`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecompositionMethod {
    /// Colour Retinex on one image ([`retinex`]).
    Retinex,
    /// Weiss's median of log-derivatives over a stack ([`weiss`]).
    Weiss,
    /// Photometric stereo on a stack with known lights ([`from_photometric_stereo`]).
    PhotometricStereo,
}

named_enum!(DecompositionMethod, "method", "decomposition method", {
    Retinex => "retinex",
    Weiss => "weiss",
    PhotometricStereo => "ps" | "photometric-stereo",
});

/// An albedo and a shading.
#[derive(Debug, Clone, PartialEq)]
pub struct Decomposition {
    /// `(h, w, c)`; 0 outside the mask.
    pub albedo: Array3<f32>,
    /// `(h, w)`, or `(n, h, w)` stacked for the multi-image methods; 0
    /// outside the mask. Normalised to a maximum of 1 inside the mask.
    pub shading: ndarray::ArrayD<f32>,
    /// Samples raised to the log floor before the logarithm.
    pub clamped: usize,
}

/// Colour Retinex thresholds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetinexOptions {
    /// A log-grey step larger than this (in magnitude) is reflectance.
    pub grey_threshold: f32,
    /// A chromaticity step (Euclidean, normalised rgb) larger than this is reflectance.
    pub chroma_threshold: f32,
    /// Values at or below this are raised to it before the log.
    pub log_floor: f32,
}

impl Default for RetinexOptions {
    fn default() -> Self {
        RetinexOptions {
            grey_threshold: 0.3,
            chroma_threshold: 0.02,
            log_floor: DEFAULT_LOG_FLOOR,
        }
    }
}

fn check_floor(floor: f32) -> Result<()> {
    if !(floor > 0.0 && floor.is_finite()) {
        return Err(Error::parameter(
            "log_floor",
            format!("{floor}: expected a positive number"),
        ));
    }
    Ok(())
}

/// The log of the grey (channel mean) and the chromaticity per pixel, with
/// the floor applied; returns the count of raised samples too.
fn log_grey_chroma(image: ArrayView3<'_, f32>, floor: f32) -> (Array2<f32>, Array3<f32>, usize) {
    let (h, w, c) = image.dim();
    let mut lg = Array2::<f32>::zeros((h, w));
    let mut ch = Array3::<f32>::zeros((h, w, c));
    let clamped: usize = Zip::from(&mut lg)
        .and(ch.lanes_mut(Axis(2)))
        .and(image.lanes(Axis(2)))
        .par_fold(
            || 0usize,
            |n, g, mut chroma, px| {
                let mut raised = 0;
                let mut sum = 0.0f32;
                for k in 0..c {
                    let v = if px[k].is_finite() && px[k] > floor {
                        px[k]
                    } else {
                        raised += 1;
                        floor
                    };
                    chroma[k] = v;
                    sum += v;
                }
                *g = (sum / c as f32).ln();
                chroma.mapv_inplace(|v| v / sum);
                n + raised
            },
            |a, b| a + b,
        );
    (lg, ch, clamped)
}

/// Shading from the log-grey image and the integrated log reflectance,
/// normalised to a maximum of 1 in the mask; albedo = image / shading.
fn finish(
    image: ArrayView3<'_, f32>,
    lg: &Array2<f32>,
    log_r: &Array2<f32>,
    mask: &Array2<bool>,
    floor: f32,
) -> (Array3<f32>, Array2<f32>) {
    let mut log_s = lg - log_r;
    let top =
        Zip::from(&log_s).and(mask).fold(
            f32::NEG_INFINITY,
            |m, &v, &inside| if inside { m.max(v) } else { m },
        );
    log_s.mapv_inplace(|v| v - top);
    let shading = Zip::from(&log_s)
        .and(mask)
        .map_collect(|&v, &m| if m { v.exp() } else { 0.0 });
    let mut albedo = image.to_owned();
    Zip::from(albedo.lanes_mut(Axis(2)))
        .and(&shading)
        .and(mask)
        .par_for_each(|mut px, &s, &m| {
            px.mapv_inplace(|v| if m { v.max(floor) / s } else { 0.0 });
        });
    (albedo, shading)
}

/// Forward differences of `a` between pixels both inside `mask`, passed
/// through `keep(edge)` (0 where it says no): `(h, w - 1)` and `(h - 1, w)`.
fn edges(
    a: &Array2<f32>,
    mask: &Array2<bool>,
    keep: impl Fn((usize, usize), (usize, usize)) -> bool + Sync,
) -> (Array2<f32>, Array2<f32>) {
    let (h, w) = a.dim();
    let f = |p: (usize, usize), q: (usize, usize)| -> f32 {
        if mask[p] && mask[q] && keep(p, q) {
            a[q] - a[p]
        } else {
            0.0
        }
    };
    let ex = Array2::from_shape_fn((h, w.saturating_sub(1)), |(r, c)| f((r, c), (r, c + 1)));
    let ey = Array2::from_shape_fn((h.saturating_sub(1), w), |(r, c)| f((r, c), (r + 1, c)));
    (ex, ey)
}

/// Colour Retinex (Grosse et al. 2009): a step of the log-grey image between
/// neighbours is reflectance when the log-grey step or the chromaticity step
/// exceeds its threshold, otherwise shading (dropped); the reflectance steps
/// are reintegrated by the DCT Poisson solver (least squares, free
/// boundary), and shading = image / reflectance (grey).
///
/// Samples at or below `log_floor` (zero, negative, NaN) are raised to it
/// before the log and counted in [`Decomposition::clamped`]. Steps that
/// touch a pixel outside the mask are dropped.
///
/// # Errors
/// [`Error::Shape`] for a mask of another size or more than 3 channels;
/// [`Error::Empty`] for an empty mask or image; [`Error::Parameter`] for bad thresholds.
pub fn retinex(
    image: ArrayView3<'_, f32>,
    mask: Option<ArrayView2<'_, bool>>,
    opts: &RetinexOptions,
) -> Result<Decomposition> {
    check_floor(opts.log_floor)?;
    for (name, t) in [
        ("grey_threshold", opts.grey_threshold),
        ("chroma_threshold", opts.chroma_threshold),
    ] {
        if !(t >= 0.0) {
            return Err(Error::parameter(
                name,
                format!("{t}: expected a number >= 0"),
            ));
        }
    }
    let (h, w, c) = image.dim();
    if !(1..=3).contains(&c) {
        return Err(Error::shape("image", "1 to 3 channels", format!("{c}")));
    }
    let mask = full_mask(h, w, mask)?;
    let (lg, chroma, clamped) = log_grey_chroma(image, opts.log_floor);
    let reflectance = |p: (usize, usize), q: (usize, usize)| -> bool {
        let dg = (lg[q] - lg[p]).abs();
        let dc = (0..c)
            .map(|k| (chroma[[q.0, q.1, k]] - chroma[[p.0, p.1, k]]).powi(2))
            .sum::<f32>()
            .sqrt();
        dg > opts.grey_threshold || dc > opts.chroma_threshold
    };
    let (ex, ey) = edges(&lg, &mask, reflectance);
    let log_r = solve_edges(ex.view(), ey.view());
    let (albedo, shading) = finish(image, &lg, &log_r, &mask, opts.log_floor);
    Ok(Decomposition {
        albedo,
        shading: shading.into_dyn(),
        clamped,
    })
}

fn full_mask(h: usize, w: usize, mask: Option<ArrayView2<'_, bool>>) -> Result<Array2<bool>> {
    if h == 0 || w == 0 {
        return Err(Error::Empty("the image has no pixels".into()));
    }
    let m = match mask {
        Some(m) => {
            same_size("mask", (h, w), m.dim())?;
            m.to_owned()
        }
        None => Array2::from_elem((h, w), true),
    };
    if !m.iter().any(|&v| v) {
        return Err(Error::Empty("the mask selects no pixel".into()));
    }
    Ok(m)
}

/// Weiss (2001): the reflectance's log-grey derivatives are the per-pixel
/// median of the stack's derivatives (images of one scene under varying
/// light); reintegrated with the DCT Poisson solver. Every image's shading
/// is its log-grey minus the reflectance (normalised so the brightest
/// shading of the stack is 1); the albedo colour is the per-channel median
/// of image / shading over the stack.
///
/// # Errors
/// [`Error::Shape`] for fewer than 2 images or a mask of another size;
/// [`Error::Empty`] for an empty mask; [`Error::Parameter`] for a bad floor.
pub fn weiss(
    images: ArrayView4<'_, f32>,
    mask: Option<ArrayView2<'_, bool>>,
    log_floor: f32,
) -> Result<Decomposition> {
    check_floor(log_floor)?;
    let (n, h, w, c) = images.dim();
    if n < 2 {
        return Err(Error::shape(
            "images",
            "a stack of at least 2 images",
            format!("{n}"),
        ));
    }
    let mask = full_mask(h, w, mask)?;
    let logs: Vec<(Array2<f32>, usize)> = (0..n)
        .into_par_iter()
        .map(|i| {
            let (lg, _, k) = log_grey_chroma(images.index_axis(Axis(0), i), log_floor);
            (lg, k)
        })
        .collect();
    let clamped = logs.iter().map(|(_, k)| k).sum();
    let median_edge = |p: (usize, usize), q: (usize, usize)| -> f32 {
        if !(mask[p] && mask[q]) {
            return 0.0;
        }
        let mut d: Vec<f32> = logs.iter().map(|(lg, _)| lg[q] - lg[p]).collect();
        median(&mut d)
    };
    let ex = Array2::from_shape_fn((h, w.saturating_sub(1)), |(r, x)| {
        median_edge((r, x), (r, x + 1))
    });
    let ey = Array2::from_shape_fn((h.saturating_sub(1), w), |(r, x)| {
        median_edge((r, x), (r + 1, x))
    });
    let log_r = solve_edges(ex.view(), ey.view());
    // One normalisation for the whole stack: the brightest shading is 1.
    let top =
        logs.iter()
            .map(|(lg, _)| {
                Zip::from(lg).and(&log_r).and(&mask).fold(
                    f32::NEG_INFINITY,
                    |m, &a, &b, &inside| {
                        if inside { m.max(a - b) } else { m }
                    },
                )
            })
            .fold(f32::NEG_INFINITY, f32::max);
    let mut shading = ndarray::Array3::<f32>::zeros((n, h, w));
    for (i, (lg, _)) in logs.iter().enumerate() {
        Zip::from(shading.index_axis_mut(Axis(0), i))
            .and(lg)
            .and(&log_r)
            .and(&mask)
            .for_each(|s, &a, &b, &m| *s = if m { (a - b - top).exp() } else { 0.0 });
    }
    let mut albedo = Array3::<f32>::zeros((h, w, c));
    Zip::indexed(&mut albedo).par_for_each(|(r, x, k), a| {
        if mask[[r, x]] {
            let mut v: Vec<f32> = (0..n)
                .map(|i| images[[i, r, x, k]].max(log_floor) / shading[[i, r, x]])
                .collect();
            *a = median(&mut v);
        }
    });
    Ok(Decomposition {
        albedo,
        shading: shading.into_dyn(),
        clamped,
    })
}

/// Median (mean of the middle two for an even count); NaN-free input.
fn median(v: &mut [f32]) -> f32 {
    v.sort_by(f32::total_cmp);
    let n = v.len();
    if n == 0 {
        0.0
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// From photometric stereo: the albedo of the solve (per channel: the
/// normals from the grey solve, then one albedo per channel, whatever
/// `opts.colour` says), and per image the shading `max(0, n · l_i)` times
/// the light's intensity (the mean of its RGB intensity if given).
/// Unsolved pixels get albedo and shading 0.
///
/// # Errors
/// Those of [`solve`].
pub fn from_photometric_stereo(
    images: ArrayView4<'_, f32>,
    lights: &Lights,
    mask: Option<ArrayView2<'_, bool>>,
    opts: &SolveOptions,
) -> Result<Decomposition> {
    let opts = SolveOptions {
        colour: ColourMode::PerChannel,
        ..*opts
    };
    let nm = solve(images, lights, mask, &opts)?;
    let (n, h, w, _) = images.dim();
    let mut shading = Array3::<f32>::zeros((n, h, w));
    let dirs = lights.directions();
    let gains: Vec<f32> = (0..n)
        .map(|i| {
            lights
                .intensities()
                .map_or(1.0, |t| ((t[i][0] + t[i][1] + t[i][2]) / 3.0) as f32)
        })
        .collect();
    shading
        .axis_iter_mut(Axis(0))
        .into_par_iter()
        .enumerate()
        .for_each(|(i, mut s)| {
            let l = dirs[i];
            Zip::indexed(&mut s).for_each(|(r, x), v| {
                if nm.mask[[r, x]] {
                    let d = nm.normals[[r, x, 0]] as f64 * l[0]
                        + nm.normals[[r, x, 1]] as f64 * l[1]
                        + nm.normals[[r, x, 2]] as f64 * l[2];
                    *v = d.max(0.0) as f32 * gains[i];
                }
            });
        });
    let albedo = nm.albedo.mapv(|v| if v.is_finite() { v } else { 0.0 });
    Ok(Decomposition {
        albedo,
        shading: shading.into_dyn(),
        clamped: 0,
    })
}
