//! The 8-bit paths (Grey-World and the correction on `u8` data without a
//! float copy) and the dispatch on the input's sample type that chooses
//! them.

use super::*;
use crate::error::{Error, Result};
use ndarray::{Array3, ArrayView3, Axis};
use rayon::prelude::*;

/// Grey-World on 8-bit data without conversion: the channel means over the
/// usable pixels (thresholds in [0, 1] units, applied as 8-bit levels).
///
/// # Errors
/// As [`estimate`].
pub fn estimate_grey_world_u8(
    image: ArrayView3<'_, u8>,
    opts: &EstimateOptions,
) -> Result<[f64; 3]> {
    opts.check()?;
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
    per_row(image, |os, is| {
        for (op, ip) in os.chunks_exact_mut(3).zip(is.chunks_exact(3)) {
            op[0] = lut[0][ip[0] as usize];
            op[1] = lut[1][ip[1] as usize];
            op[2] = lut[2][ip[2] as usize];
        }
    })
}

/// Estimates from any accepted sample type: 8-bit Grey-World without a
/// float copy, the rest through [`estimate`] on float32 intensities.
///
/// # Errors
/// As [`estimate`]; [`Error::DType`] for booleans; [`Error::Shape`] for
/// anything but a non-empty `(h, w, 3)` image.
pub fn estimate_samples(
    image: &crate::samples::Samples<'_>,
    method: &Method,
    opts: &EstimateOptions,
) -> Result<[f64; 3]> {
    use crate::samples::{Samples, three};
    if let (Samples::U8(a), Method::GreyWorld) = (image, method) {
        return estimate_grey_world_u8(three(a, "image", "RGB")?, opts);
    }
    let f = image.floats("image")?;
    estimate(three(&f.view(), "image", "RGB")?, method, opts)
}

/// The sample type of a corrected image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputType {
    /// float32 (clipped only if asked).
    F32,
    /// 8-bit, rounded (hence clipped).
    U8,
    /// 16-bit, rounded (hence clipped).
    U16,
}

impl std::str::FromStr for OutputType {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "float32" => Ok(OutputType::F32),
            "uint8" => Ok(OutputType::U8),
            "uint16" => Ok(OutputType::U16),
            _ => Err(crate::samples::dtype_error(
                "dtype",
                &format!("{s:?}"),
                "None, \"float32\", \"uint8\" or \"uint16\"",
            )),
        }
    }
}

/// Corrects an image of any accepted sample type (see [`correct`]):
/// 8-bit in and out never goes through floats for the neutral form.
///
/// # Errors
/// As [`gains`]; [`Error::DType`] or [`Error::Shape`] as [`estimate_samples`].
pub fn correct_samples(
    image: &crate::samples::Samples<'_>,
    illuminant: [f64; 3],
    form: &Correction,
    clip: bool,
    output: OutputType,
) -> Result<crate::colour::Image> {
    use crate::colour::Image;
    use crate::samples::{Samples, three};
    if let (OutputType::U8, Samples::U8(a), Correction::Neutral) = (output, image, form) {
        let rgb = three(a, "image", "RGB")?;
        let g = gains(Array3::<f32>::zeros((1, 1, 3)).view(), illuminant, form)?;
        return Ok(Image::U8(apply_gains_u8(rgb, g)));
    }
    let f = image.floats("image")?;
    let rgb = three(&f.view(), "image", "RGB")?;
    let g = gains(rgb, illuminant, form)?;
    Ok(match (output, image) {
        (OutputType::U8, Samples::U8(a)) => Image::U8(apply_gains_u8(three(a, "image", "RGB")?, g)),
        (OutputType::U8, _) => {
            Image::U8(apply_gains(rgb, g, true).mapv(|v| (v * 255.0).round() as u8))
        }
        (OutputType::U16, _) => {
            Image::U16(apply_gains(rgb, g, true).mapv(|v| (v * 65535.0).round() as u16))
        }
        (OutputType::F32, _) => Image::F32(apply_gains(rgb, g, clip)),
    })
}
