//! Depth from gradients.
//!
//! Every integrator takes [`Gradients`] (`p = ∂z/∂x`, `q = ∂z/∂y`, y towards
//! the image top) and an optional mask, and returns a depth map in the same
//! units as the gradients times the pixel pitch, defined up to a constant
//! (shifted to zero mean over the valid pixels), NaN outside the mask.

mod paths;

use crate::error::{Error, Result};
use crate::photometric::Gradients;
use ndarray::{Array2, ArrayView2};
use std::fmt;
use std::str::FromStr;

/// How to integrate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub enum Integration {
    /// Down the first column with `q`, then along every row with `p`.
    Column,
    /// Along the first row with `p`, then down every column with `q`.
    Row,
    /// The mean of `Column` and `Row`.
    #[default]
    Average,
}

impl Integration {
    /// Every method.
    pub const ALL: [Integration; 3] = [Integration::Column, Integration::Row, Integration::Average];

    /// Canonical name.
    pub fn name(self) -> &'static str {
        match self {
            Integration::Column => "column",
            Integration::Row => "row",
            Integration::Average => "average",
        }
    }
}

impl fmt::Display for Integration {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Integration {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "column" | "col" => Ok(Integration::Column),
            "row" => Ok(Integration::Row),
            "average" | "avg" => Ok(Integration::Average),
            _ => Err(Error::parameter(
                "method",
                format!("unknown integration method {s:?}; expected one of column, row, average"),
            )),
        }
    }
}

/// Options shared by the integrators.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IntegrateOptions {
    /// The method.
    pub method: Integration,
    /// Size of a pixel in depth units (the gradients are per pixel, so depth
    /// is multiplied by this). Default 1: depth in pixels.
    pub pixel_pitch: f32,
}

impl Default for IntegrateOptions {
    fn default() -> Self {
        IntegrateOptions {
            method: Integration::default(),
            pixel_pitch: 1.0,
        }
    }
}

/// Integrates gradients into a depth map.
///
/// The mask (default: where both gradients are finite) selects the output
/// pixels; path methods treat gradients outside it as 0.
///
/// # Errors
/// [`Error::Shape`] for a mask of another size, [`Error::Empty`] if no pixel
/// is valid, [`Error::Parameter`] for a non-positive pixel pitch.
///
/// # Examples
/// ```
/// use photoform::integrate::{depth_from_gradients, IntegrateOptions};
/// use photoform::photometric::Gradients;
/// use ndarray::Array2;
/// // z = 2 x: p = 2, q = 0.
/// let g = Gradients::new(Array2::from_elem((4, 5), 2.0), Array2::zeros((4, 5))).unwrap();
/// let z = depth_from_gradients(&g, None, &IntegrateOptions::default()).unwrap();
/// assert!((z[[1, 3]] - z[[1, 2]] - 2.0).abs() < 1e-5);
/// ```
pub fn depth_from_gradients(
    gradients: &Gradients,
    mask: Option<ArrayView2<'_, bool>>,
    opts: &IntegrateOptions,
) -> Result<Array2<f32>> {
    let (h, w) = gradients.dim();
    if let Some(m) = &mask
        && m.dim() != (h, w)
    {
        return Err(Error::shape(
            "mask",
            format!("the gradients' size ({h}, {w})"),
            format!("{:?}", m.shape()),
        ));
    }
    if !(opts.pixel_pitch > 0.0 && opts.pixel_pitch.is_finite()) {
        return Err(Error::parameter(
            "pixel_pitch",
            format!("{} must be a positive number", opts.pixel_pitch),
        ));
    }
    let mut valid = gradients.valid();
    if let Some(m) = &mask {
        valid.zip_mut_with(m, |v, &m| *v &= m);
    }
    let count = valid.iter().filter(|&&v| v).count();
    if count == 0 {
        return Err(Error::Empty(
            "integrate: no pixel with valid gradients inside the mask".into(),
        ));
    }
    let mut z = match opts.method {
        Integration::Column => paths::column(gradients, &valid),
        Integration::Row => paths::row(gradients, &valid),
        Integration::Average => {
            let mut a = paths::column(gradients, &valid);
            let b = paths::row(gradients, &valid);
            a.zip_mut_with(&b, |a, &b| *a = 0.5 * (*a + b));
            a
        }
    };
    finish(&mut z, &valid, opts.pixel_pitch);
    Ok(z)
}

/// Scales by the pitch, shifts to zero mean over `valid`, NaN elsewhere.
pub(crate) fn finish(z: &mut Array2<f32>, valid: &Array2<bool>, pitch: f32) {
    let (mut sum, mut n) = (0.0f64, 0usize);
    for (v, &ok) in z.iter().zip(valid.iter()) {
        if ok {
            sum += *v as f64;
            n += 1;
        }
    }
    let mean = if n > 0 { (sum / n as f64) as f32 } else { 0.0 };
    z.zip_mut_with(valid, |v, &ok| {
        *v = if ok { (*v - mean) * pitch } else { f32::NAN };
    });
}
