//! The von Kries correction: gains from an illuminant, applied per channel.

use super::*;
use crate::error::{Error, Result};
use ndarray::{Array3, ArrayView3, Axis};
use serde::Serialize;
use std::str::FromStr;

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
    per_row(image, |os, is| gains_row(os, is, gains, clip))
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
