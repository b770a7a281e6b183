//! Grey pixels: the Grayness Index (Qian, Kämäräinen, Nikkanen & Matas,
//! "On finding gray pixels", CVPR 2019), after Yang, Gao & Li, "Efficient
//! illuminant estimation for color constancy using grey pixels", CVPR 2015.
//! Written from the papers' formulas.
//!
//! Under a Lambertian model `I_c(x) = e_c s(x)` on a grey surface, so
//! `ln I_c = ln e_c + ln s(x)` and the Laplacian of Gaussian `Δ_σ` of the log
//! image is the same in every channel, whatever the illuminant `e`. With the
//! luminance `L = R + G + B` (`Δ_σ ln L = Δ_σ ln s` there too), a pixel's
//! greyness is
//!
//! ```text
//! GI(x) = √(Σ_c (Δ_σ ln I_c - Δ_σ ln L)²) / |Δ_σ ln L|
//! ```
//!
//! (0 for grey; divided by the local contrast so flat, untextured patches,
//! where every Laplacian vanishes, do not pass as grey: pixels whose
//! `|Δ_σ ln L|` is below [`MIN_CONTRAST`] are skipped). The `percent`
//! smallest-GI usable pixels are summed (brighter grey pixels weigh more)
//! and the sum, normalised, is the illuminant.

use super::{EstimateOptions, filter, unit, valid_pixels};
use crate::error::{Error, Result};
use ndarray::{Array2, ArrayView3, Axis};

/// Default percent of the usable pixels taken as grey.
pub const DEFAULT_PERCENT: f64 = 1.0;

/// Default σ of the Laplacian of Gaussian (pixels).
pub const DEFAULT_SIGMA: f64 = 1.0;

/// Pixels with `|Δ_σ ln L|` below this carry no contrast to judge by.
pub const MIN_CONTRAST: f32 = 1e-3;

pub(super) fn estimate(
    image: ArrayView3<'_, f32>,
    percent: f64,
    sigma: f64,
    opts: &EstimateOptions,
) -> Result<[f64; 3]> {
    let (h, w, _) = image.dim();
    let mut valid = valid_pixels(image, opts);
    // Logs need every channel positive.
    for ((r, c), v) in valid.indexed_iter_mut() {
        *v = *v && (0..3).all(|ch| image[[r, c, ch]] > 0.0);
    }
    let valid = filter::erode(&valid, filter::radius(sigma) + 1);
    let floor = |v: f32| v.max(1e-6).ln();
    let log = |c: usize| -> Array2<f32> { image.index_axis(Axis(2), c).mapv(floor) };
    let lum = Array2::from_shape_fn((h, w), |(r, c)| {
        floor(image[[r, c, 0]] + image[[r, c, 1]] + image[[r, c, 2]])
    });
    let dl = filter::laplacian(&lum, sigma);
    let dc: Vec<Array2<f32>> = (0..3).map(|c| filter::laplacian(&log(c), sigma)).collect();
    let mut scored: Vec<(f32, usize)> = Vec::new();
    for r in 0..h {
        for c in 0..w {
            let l = dl[[r, c]];
            if !valid[[r, c]] || !(l.abs() >= MIN_CONTRAST) {
                continue;
            }
            let s: f32 = dc.iter().map(|d| (d[[r, c]] - l).powi(2)).sum();
            let gi = s.sqrt() / l.abs();
            if gi.is_finite() {
                scored.push((gi, r * w + c));
            }
        }
    }
    if scored.is_empty() {
        return Err(Error::Empty(format!(
            "image: no usable pixel for grey-pixel ({} pixels; none unsaturated, positive in every channel \
             and with local contrast |LoG ln L| >= {MIN_CONTRAST})",
            h * w
        )));
    }
    let keep = ((scored.len() as f64 * percent / 100.0).ceil() as usize).clamp(1, scored.len());
    // Ties broken by position, so the result never depends on the sort.
    scored.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut e = [0.0f64; 3];
    for &(_, k) in &scored[..keep] {
        let (r, c) = (k / w, k % w);
        for ch in 0..3 {
            e[ch] += image[[r, c, ch]] as f64;
        }
    }
    unit(e)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array3;

    #[test]
    fn finds_the_grey_surface_under_a_coloured_light() {
        // Left half: a grey surface whose lightness varies; right half: a
        // green one whose chroma varies too (a texture per channel).
        // Grey-World is pulled to green; grey pixels find the light.
        let light = [0.8f32, 0.55, 0.3];
        let img = Array3::from_shape_fn((32, 32, 3), |(r, c, ch)| {
            let tex = |k: usize| 0.4 + 0.3 * (((r * 7 + c * 3 + k * (r + 2 * c)) % 5) as f32 / 5.0);
            let refl = if c < 16 {
                0.5 * tex(0)
            } else {
                [0.1, 0.9, 0.2][ch] * tex(ch + 1)
            };
            light[ch] * refl
        });
        let o = EstimateOptions::default();
        let e = estimate(img.view(), 5.0, 1.0, &o).unwrap();
        let err = crate::constancy::recovery_error(e, light.map(f64::from)).unwrap();
        assert!(err < 0.5, "{err} deg: {e:?}");
        let gw = crate::constancy::estimate(img.view(), &crate::constancy::Method::GreyWorld, &o)
            .unwrap();
        assert!(crate::constancy::recovery_error(gw, light.map(f64::from)).unwrap() > 5.0);
        // A flat image has no contrast: a clear error.
        let flat = Array3::from_elem((16, 16, 3), 0.5f32);
        assert!(
            estimate(flat.view(), 1.0, 1.0, &o)
                .unwrap_err()
                .to_string()
                .contains("contrast")
        );
    }
}
