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

mod correct;
mod estimate;
mod evaluate;
pub mod ffcc;
pub(crate) mod filter;
mod grey_pixel;
mod u8;

pub use crate::io::constancy_set::{ConstancySet, Item, load_constancy_set, read_item, read_rgb};
pub use correct::{Correction, EXERCISE_TARGET, apply_gains, correct, gains};
pub use estimate::estimate;
pub use evaluate::{AngularStats, MethodResult, evaluate, recovery_error, recovery_stats};
pub use u8::{
    OutputType, apply_gains_u8, correct_samples, estimate_grey_world_u8, estimate_samples,
};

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
    /// Grey pixels (the Grayness Index of Qian et al., CVPR 2019, after
    /// Yang et al., CVPR 2015): the pixels whose log-image Laplacian of
    /// Gaussian is the same in every channel (grey surfaces, whatever the
    /// light), the `percent` greyest of them averaged.
    GreyPixel {
        /// Percent of the usable pixels kept as grey, in (0, 100].
        percent: f64,
        /// Gaussian standard deviation of the Laplacian, pixels.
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
            Method::GreyPixel {
                percent: grey_pixel::DEFAULT_PERCENT,
                sigma: grey_pixel::DEFAULT_SIGMA,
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
            Method::GreyPixel { sigma, .. } => (2, 1.0, sigma),
        }
    }

    /// Canonical name (`grey-world`, `white-patch`, `shades-of-grey`,
    /// `general-grey-world`, `grey-edge-1`, `grey-edge-2`, `grey-pixel`).
    pub fn name(&self) -> &'static str {
        match self {
            Method::GreyWorld => "grey-world",
            Method::WhitePatch { .. } => "white-patch",
            Method::ShadesOfGrey { .. } => "shades-of-grey",
            Method::GeneralGreyWorld { .. } => "general-grey-world",
            Method::GreyEdge { order: 1, .. } => "grey-edge-1",
            Method::GreyEdge { .. } => "grey-edge-2",
            Method::GreyPixel { .. } => "grey-pixel",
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
            Method::GreyPixel { percent, sigma } => {
                format!("grey-pixel({percent}%,sigma={sigma})")
            }
        }
    }

    /// A method by name with optional parameters (`None` = default);
    /// `percentile` is White-Patch's top percentile and Grey-Pixel's
    /// percent of grey pixels.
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
            "grey-pixel" | "gray-pixel" | "grayness-index" | "greyness-index" | "gi" => {
                Method::GreyPixel {
                    percent: percentile.unwrap_or(grey_pixel::DEFAULT_PERCENT),
                    sigma: sigma.unwrap_or(grey_pixel::DEFAULT_SIGMA),
                }
            }
            _ => {
                return Err(Error::parameter(
                    "method",
                    format!(
                        "unknown constancy method {name:?}; expected grey-world, white-patch, shades-of-grey, \
                         general-grey-world, grey-edge-1, grey-edge-2, grey-pixel or ffcc"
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
        if let Method::GreyPixel { percent, sigma } = *self
            && !(percent > 0.0 && percent <= 100.0 && sigma > 0.0)
        {
            return Err(Error::parameter(
                "percentile",
                format!(
                    "grey-pixel keeps {percent}% of the pixels at sigma {sigma}: expected a percent in (0, 100] and sigma > 0"
                ),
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

/// An illuminant estimator: a learning-free [`Method`] or a trained FFCC
/// model.
#[derive(Debug, Clone)]
pub enum Estimator {
    /// A statistics (or grey-pixel) method.
    Statistic(Method),
    /// A trained FFCC model, with the label reports give it.
    Ffcc {
        /// The model.
        model: std::sync::Arc<ffcc::Model>,
        /// E.g. `ffcc(built-in)`.
        label: String,
    },
}

impl Estimator {
    /// FFCC with the built-in model.
    ///
    /// # Errors
    /// As [`ffcc::Model::builtin`].
    pub fn ffcc_builtin() -> Result<Estimator> {
        Ok(Estimator::Ffcc {
            model: ffcc::Model::builtin()?,
            label: "ffcc(built-in)".into(),
        })
    }

    /// FFCC with the model file `path`.
    ///
    /// # Errors
    /// As [`ffcc::Model::read`].
    pub fn ffcc_file(path: &std::path::Path) -> Result<Estimator> {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| path.display().to_string());
        Ok(Estimator::Ffcc {
            model: std::sync::Arc::new(ffcc::Model::read(path)?),
            label: format!("ffcc({name})"),
        })
    }

    /// The unit RGB illuminant of a linear RGB image.
    ///
    /// # Errors
    /// As [`estimate`] / [`ffcc::Model::estimate`].
    pub fn estimate(&self, image: ArrayView3<'_, f32>, opts: &EstimateOptions) -> Result<[f64; 3]> {
        match self {
            Estimator::Statistic(m) => estimate(image, m, opts),
            Estimator::Ffcc { model, .. } => model.estimate(image, opts).map(|e| e.rgb),
        }
    }

    /// The label of reports.
    pub fn label(&self) -> String {
        match self {
            Estimator::Statistic(m) => m.label(),
            Estimator::Ffcc { label, .. } => label.clone(),
        }
    }
}

impl From<Method> for Estimator {
    fn from(m: Method) -> Self {
        Estimator::Statistic(m)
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

impl EstimateOptions {
    /// Checks the options (the CLI and Python both call this, and
    /// [`estimate`] does): `0 <= black < saturation`, both finite.
    ///
    /// # Errors
    /// [`Error::Parameter`] naming both values.
    pub fn check(&self) -> Result<()> {
        let (s, b) = (self.saturation, self.black);
        if !(s.is_finite() && b.is_finite() && b >= 0.0 && b < s) {
            return Err(Error::parameter(
                "saturation",
                format!("{s} and black {b}: expected 0 <= black < saturation"),
            ));
        }
        Ok(())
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

pub(crate) fn check_image(image: &ArrayView3<'_, f32>) -> Result<()> {
    crate::check::rgb(image, "image").map(|_| ())
}

/// Normalises to unit length.
pub(crate) fn unit(e: [f64; 3]) -> Result<[f64; 3]> {
    let n = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
    if !(n > 0.0 && n.is_finite()) {
        return Err(Error::Empty(format!(
            "image: the estimate {e:?} is zero: the usable pixels carry no signal for this method"
        )));
    }
    Ok(e.map(|v| v / n))
}

/// An `(h, w, 3)` output made row by row in parallel: `row(out, in)` gets
/// each output row and the input row as contiguous interleaved slices (a
/// strided input row is copied first).
pub(crate) fn per_row<I, O>(
    image: ArrayView3<'_, I>,
    row: impl Fn(&mut [O], &[I]) + Sync,
) -> Array3<O>
where
    I: Copy + Send + Sync,
    O: Copy + Default + Send + Sync,
{
    let (h, w, _) = image.dim();
    let mut out = Array3::<O>::from_elem((h, w, 3), O::default());
    out.axis_iter_mut(Axis(0))
        .into_par_iter()
        .zip(image.axis_iter(Axis(0)).into_par_iter())
        .for_each(|(mut o, i)| {
            let Some(os) = o.as_slice_mut() else { return };
            match i.as_slice() {
                Some(is) => row(os, is),
                None => row(os, &i.iter().copied().collect::<Vec<I>>()),
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array3;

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
        let white_patch = |percentile| {
            estimate(
                img.view(),
                &Method::WhitePatch { percentile },
                &EstimateOptions::default(),
            )
            .unwrap()
        };
        assert!(angle(white_patch(None), [0.8, 0.7, 0.5]) < 1e-4);
        // The 99th percentile still sees it (9 of 400 pixels); the 90th does not.
        assert!(angle(white_patch(Some(99.0)), [0.8, 0.7, 0.5]) < 1e-4);
        let e = white_patch(Some(90.0));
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
