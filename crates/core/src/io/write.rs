//! Writers: PNG (8/16-bit), EXR (float), colour-mapped pictures.
//!
//! Every writer writes to a temporary file beside the target and renames it,
//! so an interrupted run never leaves a half-written file.

use crate::error::{Error, Result};
use ndarray::{ArrayView2, ArrayView3};
use std::path::{Path, PathBuf};

/// Writes through a temporary file in the same folder, renamed on success.
///
/// # Errors
/// [`Error::Io`] naming `path`, or whatever `write` returns.
pub fn atomic_write(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let tmp: PathBuf = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let result =
        write(&tmp).and_then(|()| std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e)));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// `v` clipped to [0, 1] and scaled to `0..=top`, rounded half up (NaN: 0).
/// In f64 and by truncation, which rounds exactly as `round` for these
/// non-negative values and is one instruction (`round` is a libm call on
/// baseline x86-64).
#[inline]
fn quantise(v: f32, top: f64) -> u32 {
    if v.is_finite() {
        (f64::from(v.clamp(0.0, 1.0)) * top + 0.5) as u32
    } else {
        0
    }
}

/// Encodes `pixels` (native-endian samples) as a PNG into `path` (through
/// a temporary file), at the image crate's default settings (its `Fast`
/// deflate and adaptive row filters), with the buffer's length checked
/// first (the encoder panics on a wrong length).
fn encode_png(
    path: &Path,
    pixels: &[u8],
    (w, h): (usize, usize),
    color: image::ExtendedColorType,
) -> Result<()> {
    use image::ImageEncoder;
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    // Checked here, so that what the encoder still reports is the file's
    // I/O (the image crate reports every PNG encoding error as one).
    if w == 0 || h == 0 || w > u32::MAX as usize || h > u32::MAX as usize {
        return Err(Error::parameter(
            "png",
            format!(
                "a {w}x{h} picture: expected 1 to {} pixels a side",
                u32::MAX
            ),
        ));
    }
    let want = w * h * usize::from(color.bits_per_pixel()) / 8;
    if pixels.len() != want {
        return Err(Error::parameter(
            "png",
            format!(
                "{} bytes for a {w}x{h} {color:?} picture; expected {want}",
                pixels.len()
            ),
        ));
    }
    atomic_write(path, |tmp| {
        let file = std::fs::File::create(tmp).map_err(|e| Error::io(path, e))?;
        let mut out = std::io::BufWriter::new(file);
        PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive)
            .write_image(pixels, w as u32, h as u32, color)
            .map_err(|e| match e {
                // Disk full, quota, a vanished folder: an I/O error of the file.
                image::ImageError::IoError(io) => Error::io(path, io),
                e => Error::format(path, format!("cannot write PNG: {e}")),
            })?;
        std::io::Write::flush(&mut out).map_err(|e| Error::io(path, e))
    })
}

/// Writes `(h, w, c)` data in [0, 1] (c = 1 or 3) as an 8- or 16-bit PNG;
/// values are clipped, NaN becomes 0.
///
/// # Errors
/// [`Error::Parameter`] for other channel counts or bit depths; [`Error::Io`].
pub fn write_png(path: &Path, data: ArrayView3<'_, f32>, bits: u8) -> Result<()> {
    let (h, w, c) = data.dim();
    let color = match (c, bits) {
        (1, 8) => image::ExtendedColorType::L8,
        (3, 8) => image::ExtendedColorType::Rgb8,
        (1, 16) => image::ExtendedColorType::L16,
        (3, 16) => image::ExtendedColorType::Rgb16,
        _ => {
            return Err(Error::parameter(
                "png",
                format!(
                    "cannot write {c} channels at {bits} bits; expected 1 or 3 channels, 8 or 16 bits"
                ),
            ));
        }
    };
    let bytes: Vec<u8> = if bits == 8 {
        data.iter().map(|&v| quantise(v, 255.0) as u8).collect()
    } else {
        // Sized once (a `flat_map` collect grows the vector as it goes).
        let mut bytes = vec![0u8; data.len() * 2];
        for (o, &v) in bytes.chunks_exact_mut(2).zip(data.iter()) {
            o.copy_from_slice(&(quantise(v, 65535.0) as u16).to_ne_bytes());
        }
        bytes
    };
    encode_png(path, &bytes, (w, h), color)
}

/// Writes RGB 8-bit pixels (row-major, `w * h * 3` bytes) as a PNG.
///
/// # Errors
/// [`Error::Io`] / [`Error::Format`] naming the file.
pub fn write_rgb8(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<()> {
    encode_png(path, rgb, (width, height), image::ExtendedColorType::Rgb8)
}

/// Writes `(h, w, c)` float data as an EXR: channels R, G, B for c = 3, or
/// one channel named `single` for c = 1 (`Y` for grey, `Z` for depth).
///
/// # Errors
/// [`Error::Parameter`] for other channel counts; [`Error::Io`] / [`Error::Format`].
pub fn write_exr(path: &Path, data: ArrayView3<'_, f32>, single: &str) -> Result<()> {
    use exr::prelude::*;
    let (h, w, c) = data.dim();
    let plane = |ch: usize| -> Vec<f32> {
        let mut v = Vec::with_capacity(h * w);
        for r in 0..h {
            for col in 0..w {
                v.push(data[[r, col, ch]]);
            }
        }
        v
    };
    let list: Vec<AnyChannel<FlatSamples>> = match c {
        1 => vec![AnyChannel::new(single, FlatSamples::F32(plane(0)))],
        3 => {
            // Pixels are read from the view as the blocks are written: no
            // copy of the image (288 MB for a 24-megapixel normal map).
            let image = Image::from_encoded_channels(
                (w, h),
                Encoding::SMALL_LOSSLESS,
                SpecificChannels::rgb(|p: Vec2<usize>| {
                    let (x, y) = (p.x(), p.y());
                    (data[[y, x, 0]], data[[y, x, 1]], data[[y, x, 2]])
                }),
            );
            return atomic_write(path, |tmp| {
                image
                    .write()
                    .to_file(tmp)
                    .map_err(|e| exr_write_error(path, e))
            });
        }
        _ => {
            return Err(crate::Error::parameter(
                "exr",
                format!("cannot write {c} channels; expected 1 or 3"),
            ));
        }
    };
    let layer = Layer::new(
        (w, h),
        LayerAttributes::default(),
        Encoding::SMALL_LOSSLESS,
        AnyChannels::sort(SmallVec::from_vec(list)),
    );
    let image = Image::from_layer(layer);
    atomic_write(path, |tmp| {
        image
            .write()
            .to_file(tmp)
            .map_err(|e| exr_write_error(path, e))
    })
}

/// An EXR writer's error: an I/O error of the file (disk full, quota) as
/// such, anything else as a format error.
fn exr_write_error(path: &Path, e: exr::error::Error) -> crate::Error {
    match e {
        exr::error::Error::Io(io) => crate::Error::io(path, io),
        e => crate::Error::format(path, format!("cannot write EXR: {e}")),
    }
}

/// Writes a single-channel float map (depth) as an EXR channel `Z`.
///
/// # Errors
/// As [`write_exr`].
pub fn write_exr_depth(path: &Path, depth: ArrayView2<'_, f32>) -> Result<()> {
    write_exr(path, depth.insert_axis(ndarray::Axis(2)), "Z")
}

/// Maps `t` in [0, 1] (clamped; NaN as 0) to viridis, matplotlib's colour
/// map (the `colorous` crate's data).
pub fn colourmap(t: f32) -> [u8; 3] {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let c = colorous::VIRIDIS.eval_continuous(f64::from(t));
    [c.r, c.g, c.b]
}

/// Writes `values` through the colour map with `t = value / scale`;
/// non-finite pixels are black.
///
/// # Errors
/// As [`write_rgb8`].
pub fn write_colourmapped(path: &Path, values: ArrayView2<'_, f32>, scale: f32) -> Result<()> {
    let (h, w) = values.dim();
    let mut rgb = Vec::with_capacity(h * w * 3);
    for &v in values.iter() {
        if v.is_finite() {
            rgb.extend_from_slice(&colourmap(v / scale));
        } else {
            rgb.extend_from_slice(&[0, 0, 0]);
        }
    }
    write_rgb8(path, w, h, &rgb)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::image::{ReadOptions, read_image};
    use ndarray::{Array2, Array3};

    #[test]
    fn png16_and_exr_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let data =
            Array3::from_shape_fn((3, 4, 3), |(r, c, ch)| (r * 12 + c * 3 + ch) as f32 / 40.0);
        let p = dir.path().join("a.png");
        write_png(&p, data.view(), 16).unwrap();
        let back = read_image(&p, &ReadOptions::default()).unwrap();
        assert_eq!(back.bits, 16);
        for (a, b) in data.iter().zip(back.data.iter()) {
            assert!((a - b).abs() <= 0.5 / 65535.0 + 1e-7);
        }
        let e = dir.path().join("a.exr");
        write_exr(&e, data.view(), "Y").unwrap();
        assert_eq!(read_image(&e, &ReadOptions::default()).unwrap().data, data);
        let depth = Array2::from_shape_fn((3, 4), |(r, c)| {
            if r == c {
                f32::NAN
            } else {
                (r + c) as f32 * 1.5
            }
        });
        let d = dir.path().join("d.exr");
        write_exr_depth(&d, depth.view()).unwrap();
        let back = read_image(&d, &ReadOptions::default()).unwrap().data;
        assert_eq!(back.dim(), (3, 4, 1));
        assert!(back[[1, 1, 0]].is_nan() && back[[1, 2, 0]] == 4.5);
        // No temporary files are left behind.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 3);
    }

    #[test]
    fn colourmap_ends() {
        assert_eq!(colourmap(0.0), [68, 1, 84]);
        assert_eq!(colourmap(2.0), colourmap(1.0));
        assert_eq!(colourmap(f32::NAN), colourmap(0.0));
    }

    #[test]
    fn failed_write_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.png");
        let r = atomic_write(&p, |_| Err(Error::Empty("boom".into())));
        assert!(r.is_err());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
