//! Reading images as linear f32, faithfully.
//!
//! 8-bit values are divided by 255, 16-bit values by 65535 (16-bit data keeps
//! its 16 bits of precision), float EXR values are kept as stored. Alpha is
//! dropped. sRGB decoding to linear is off unless asked for.

use crate::error::{Error, Result};
use image::{DynamicImage, ImageReader};
use ndarray::{Array2, Array3, ArrayView3};
use std::path::Path;
use std::sync::OnceLock;

/// How to read an image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReadOptions {
    /// Decode sRGB-encoded values to linear light (IEC 61966-2-1).
    pub srgb: bool,
}

/// A decoded image.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedImage {
    /// `(h, w, c)`, c = 1 or 3, linear f32.
    pub data: Array3<f32>,
    /// Bits per sample in the file (8, 16 or 32 for float).
    pub bits: u8,
}

pub use crate::standards::{linear_to_srgb, srgb_to_linear};

fn lut8(srgb: bool) -> &'static [f32; 256] {
    static LINEAR: OnceLock<[f32; 256]> = OnceLock::new();
    static SRGB: OnceLock<[f32; 256]> = OnceLock::new();
    let make = |s: bool| {
        let mut t = [0.0f32; 256];
        for (i, v) in t.iter_mut().enumerate() {
            let x = i as f32 / 255.0;
            *v = if s { srgb_to_linear(x) } else { x };
        }
        t
    };
    if srgb {
        SRGB.get_or_init(|| make(true))
    } else {
        LINEAR.get_or_init(|| make(false))
    }
}

fn lut16_srgb() -> &'static [f32] {
    static T: OnceLock<Vec<f32>> = OnceLock::new();
    T.get_or_init(|| {
        (0..=65535u32)
            .map(|i| srgb_to_linear(i as f32 / 65535.0))
            .collect()
    })
}

/// What an image file's header says, read without decoding the pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageInfo {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Channels as [`read_image`] returns them (1 or 3).
    pub channels: usize,
    /// Bytes the decoder needs for the file's own pixel format.
    pub native_bytes: u64,
    /// Bits per sample in the file (8, 16, or 32 for float).
    pub bits: u8,
}

impl ImageInfo {
    /// Bytes of the decoded `f32` image.
    pub fn decoded_bytes(&self) -> u128 {
        crate::limits::bytes_of(&[self.width, self.height, self.channels], 4)
    }
}

/// Reads the header of an image file and checks it against the limits
/// ([`crate::limits`]): at most 65535 pixels a side, and decoding it must
/// fit in the memory limit.
///
/// # Errors
/// [`Error::Io`] if the file cannot be opened; [`Error::Format`] if the
/// header cannot be decoded; [`Error::TooLarge`] over the limits.
pub fn read_image_info(path: &Path) -> Result<ImageInfo> {
    let info = if is_exr(path)? {
        let meta = exr::meta::MetaData::read_from_file(path, false)
            .map_err(|e| Error::format(path, format!("cannot decode EXR header: {e}")))?;
        exr_info(&meta, path)?
    } else {
        let decoder = decoder(path)?;
        image_info(&decoder)
    };
    check_info(path, &info)?;
    Ok(info)
}

fn exr_info(meta: &exr::meta::MetaData, path: &Path) -> Result<ImageInfo> {
    let header = meta
        .headers
        .first()
        .ok_or_else(|| Error::format(path, "EXR file without a layer"))?;
    let (w, h) = (header.layer_size.width(), header.layer_size.height());
    let n = header.channels.list.len();
    Ok(ImageInfo {
        width: w,
        height: h,
        channels: if n >= 3 { 3 } else { 1 },
        native_bytes: crate::limits::bytes_of(&[w, h, n.max(1)], 4).min(u64::MAX as u128) as u64,
        bits: 32,
    })
}

fn image_info(decoder: &impl image::ImageDecoder) -> ImageInfo {
    let (w, h) = decoder.dimensions();
    let ct = decoder.color_type();
    ImageInfo {
        width: w as usize,
        height: h as usize,
        channels: if ct.has_color() { 3 } else { 1 },
        native_bytes: decoder.total_bytes(),
        bits: match ct.bytes_per_pixel() / ct.channel_count().max(1) {
            1 => 8,
            2 => 16,
            _ => 32,
        },
    }
}

fn check_info(path: &Path, info: &ImageInfo) -> Result<()> {
    if info.width == 0 || info.height == 0 {
        return Err(Error::format(
            path,
            format!("the image is empty ({}x{} pixels)", info.width, info.height),
        ));
    }
    let what = path.display().to_string();
    crate::limits::check_dimensions(&what, info.width, info.height)?;
    crate::limits::check_memory(&what, info.decoded_bytes() + info.native_bytes as u128)
}

/// The decoder of a non-EXR image, its format guessed from the content,
/// with the decoder's own limits raised to ours.
fn decoder(path: &Path) -> Result<impl image::ImageDecoder> {
    let mut reader = ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?;
    reader.limits(decoder_limits());
    reader.into_decoder().map_err(|e| decode_error(path, e))
}

/// The image crate's limits raised to ours (its default caps decoding at
/// 512 MiB). The sides are left to [`check_info`], which says what the
/// size is and what is accepted (the decoder would say only "Image size
/// exceeds limit"); the decoder's allocations stay capped.
fn decoder_limits() -> image::Limits {
    let mut limits = image::Limits::default();
    limits.max_image_width = None;
    limits.max_image_height = None;
    limits.max_alloc = Some(crate::limits::max_memory());
    limits
}

fn decode_error(path: &Path, e: image::ImageError) -> Error {
    match e {
        image::ImageError::IoError(io) if io.kind() != std::io::ErrorKind::UnexpectedEof => {
            Error::io(path, io)
        }
        image::ImageError::Limits(l) => Error::TooLarge {
            what: path.display().to_string(),
            message: format!("the decoder's limits: {l}"),
        },
        e => Error::format(path, format!("cannot decode image: {e}")),
    }
}

/// Reads an image file (PNG, JPEG, PGM/PPM, TIFF, TGA, EXR, ...) as linear
/// f32. The header is checked against the limits before any pixel is
/// decoded (see [`read_image_info`]).
///
/// # Errors
/// [`Error::Io`] if the file cannot be opened; [`Error::Format`] if it cannot
/// be decoded (naming the file and the decoder's reason); [`Error::TooLarge`]
/// for a header over the limits.
pub fn read_image(path: &Path, opts: &ReadOptions) -> Result<DecodedImage> {
    // The header first, so a file that claims a huge size is refused
    // before anything is read or allocated.
    read_image_info(path)?;
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    decode_image(&bytes, path, opts)
}

/// Decodes an image file held in memory (format from the content), exactly
/// as [`read_image`] reads it from disk; `path` names it in errors.
///
/// # Errors
/// As [`read_image`].
pub fn decode_image(bytes: &[u8], path: &Path, opts: &ReadOptions) -> Result<DecodedImage> {
    if bytes.starts_with(&EXR_MAGIC) {
        let meta = exr::meta::MetaData::read_from_buffered(std::io::Cursor::new(bytes), false)
            .map_err(|e| Error::format(path, format!("cannot decode EXR header: {e}")))?;
        check_info(path, &exr_info(&meta, path)?)?;
        let mut img = decode_exr(bytes, path)?;
        if opts.srgb {
            img.data.mapv_inplace(srgb_to_linear);
        }
        return Ok(img);
    }
    Ok(from_dynamic(decode_dynamic(bytes, path)?, opts.srgb))
}

/// Decodes a non-EXR image held in memory (format from the content, or
/// from the extension for TGA), its header checked against the limits.
fn decode_dynamic(bytes: &[u8], path: &Path) -> Result<DynamicImage> {
    let mut reader = ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?;
    if reader.format().is_none()
        && let Ok(format) = image::ImageFormat::from_path(path)
    {
        // TGA has no signature: its extension names it.
        reader.set_format(format);
    }
    reader.limits(decoder_limits());
    let decoder = reader.into_decoder().map_err(|e| decode_error(path, e))?;
    check_info(path, &image_info(&decoder))?;
    DynamicImage::from_decoder(decoder).map_err(|e| decode_error(path, e))
}

/// Samples of a decoded image at the precision of the file: what a
/// [`crate::photometric::Stack`] keeps.
#[derive(Debug, Clone, PartialEq)]
pub enum NativeSamples {
    /// 8-bit samples.
    U8(Vec<u8>),
    /// 16-bit samples.
    U16(Vec<u16>),
    /// Linear float samples (float files, and anything decoded from sRGB).
    F32(Vec<f32>),
}

/// A decoded image at the precision of the file, `[row][column][channel]`
/// with `channels` 1 or 3 (alpha dropped).
#[derive(Debug, Clone, PartialEq)]
pub struct NativeImage {
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
    /// 1 or 3.
    pub channels: usize,
    /// The samples.
    pub samples: NativeSamples,
}

/// Reads an image as [`read_image`] does, but keeps 8- and 16-bit samples
/// as integers (sRGB decoding, when asked for, gives floats).
///
/// # Errors
/// As [`read_image`].
pub fn read_image_native(path: &Path, opts: &ReadOptions) -> Result<NativeImage> {
    read_image_info(path)?;
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    decode_native(&bytes, path, opts)
}

/// Decodes an image file held in memory as [`read_image_native`] reads it
/// from disk; `path` names it in errors.
pub(crate) fn decode_native(bytes: &[u8], path: &Path, opts: &ReadOptions) -> Result<NativeImage> {
    let floats = |img: DecodedImage| {
        let (h, w, c) = img.data.dim();
        NativeImage {
            width: w,
            height: h,
            channels: c,
            samples: NativeSamples::F32(img.data.into_raw_vec_and_offset().0),
        }
    };
    if opts.srgb || bytes.starts_with(&EXR_MAGIC) {
        return decode_image(bytes, path, opts).map(floats);
    }
    let img = decode_dynamic(bytes, path)?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    fn drop_alpha<T: Copy>(raw: Vec<T>, c_in: usize, c_out: usize) -> Vec<T> {
        if c_in == c_out {
            return raw;
        }
        raw.chunks_exact(c_in)
            .flat_map(|p| p[..c_out].iter().copied())
            .collect()
    }
    let (channels, samples) = match img {
        DynamicImage::ImageLuma8(b) => (1, NativeSamples::U8(b.into_raw())),
        DynamicImage::ImageLumaA8(b) => (1, NativeSamples::U8(drop_alpha(b.into_raw(), 2, 1))),
        DynamicImage::ImageRgb8(b) => (3, NativeSamples::U8(b.into_raw())),
        DynamicImage::ImageRgba8(b) => (3, NativeSamples::U8(drop_alpha(b.into_raw(), 4, 3))),
        DynamicImage::ImageLuma16(b) => (1, NativeSamples::U16(b.into_raw())),
        DynamicImage::ImageLumaA16(b) => (1, NativeSamples::U16(drop_alpha(b.into_raw(), 2, 1))),
        DynamicImage::ImageRgb16(b) => (3, NativeSamples::U16(b.into_raw())),
        DynamicImage::ImageRgba16(b) => (3, NativeSamples::U16(drop_alpha(b.into_raw(), 4, 3))),
        other => return Ok(floats(from_dynamic(other, false))),
    };
    Ok(NativeImage {
        width: w,
        height: h,
        channels,
        samples,
    })
}

/// The first four bytes of an OpenEXR file.
const EXR_MAGIC: [u8; 4] = [0x76, 0x2f, 0x31, 0x01];

fn is_exr(path: &Path) -> Result<bool> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut magic = [0u8; 4];
    let n = f.read(&mut magic).map_err(|e| Error::io(path, e))?;
    Ok(n == 4 && magic == EXR_MAGIC)
}

fn from_dynamic(img: DynamicImage, srgb: bool) -> DecodedImage {
    let (w, h) = (img.width() as usize, img.height() as usize);
    // The first `c_out` of every `c_in` samples, through `f`, as (h, w, c_out).
    fn shaped<T: Copy>(
        raw: &[T],
        (h, w): (usize, usize),
        c_in: usize,
        c_out: usize,
        f: impl Fn(T) -> f32,
    ) -> Array3<f32> {
        let v: Vec<f32> = if c_in == c_out {
            raw.iter().map(|&x| f(x)).collect()
        } else {
            raw.chunks_exact(c_in)
                .flat_map(|p| p[..c_out].iter().map(|&x| f(x)))
                .collect()
        };
        Array3::from_shape_vec((h, w, c_out), v)
            .expect("the image crate's buffer holds width x height x channels samples")
    }
    let eight = |raw: &[u8], c_in: usize, c_out: usize| {
        let t = lut8(srgb);
        shaped(raw, (h, w), c_in, c_out, |b| t[b as usize])
    };
    let sixteen = |raw: &[u16], c_in: usize, c_out: usize| {
        if srgb {
            let t = lut16_srgb();
            shaped(raw, (h, w), c_in, c_out, |v| t[v as usize])
        } else {
            shaped(raw, (h, w), c_in, c_out, |v| v as f32 / 65535.0)
        }
    };
    let float = |raw: &[f32], c_in: usize| {
        shaped(raw, (h, w), c_in, 3, |v| {
            if srgb { srgb_to_linear(v) } else { v }
        })
    };
    let (data, bits) = match img {
        DynamicImage::ImageLuma8(b) => (eight(b.as_raw(), 1, 1), 8),
        DynamicImage::ImageLumaA8(b) => (eight(b.as_raw(), 2, 1), 8),
        DynamicImage::ImageRgb8(b) => (eight(b.as_raw(), 3, 3), 8),
        DynamicImage::ImageRgba8(b) => (eight(b.as_raw(), 4, 3), 8),
        DynamicImage::ImageLuma16(b) => (sixteen(b.as_raw(), 1, 1), 16),
        DynamicImage::ImageLumaA16(b) => (sixteen(b.as_raw(), 2, 1), 16),
        DynamicImage::ImageRgb16(b) => (sixteen(b.as_raw(), 3, 3), 16),
        DynamicImage::ImageRgba16(b) => (sixteen(b.as_raw(), 4, 3), 16),
        DynamicImage::ImageRgb32F(b) => (float(b.as_raw(), 3), 32),
        DynamicImage::ImageRgba32F(b) => (float(b.as_raw(), 4), 32),
        other => {
            // Future formats: go through 32-bit float RGB.
            let b = other.to_rgb32f();
            (float(b.as_raw(), 3), 32)
        }
    };
    DecodedImage { data, bits }
}

/// Decodes the first layer of an EXR file held in `bytes`: R, G, B
/// channels, or a single channel of any name (Y, Z, depth ...).
fn decode_exr(bytes: &[u8], path: &Path) -> Result<DecodedImage> {
    use exr::prelude::*;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(std::io::Cursor::new(bytes))
        .map_err(|e| crate::Error::format(path, format!("cannot decode EXR: {e}")))?;
    let layer = &image.layer_data;
    let (w, h) = (layer.size.width(), layer.size.height());
    if w == 0 || h == 0 {
        return Err(crate::Error::format(path, "EXR layer of zero size"));
    }
    let channels = &layer.channel_data.list;
    let find = |name: &str| channels.iter().find(|c| c.name.eq_case_insensitive(name));
    let picked: Vec<&AnyChannel<FlatSamples>> = match (find("R"), find("G"), find("B")) {
        (Some(r), Some(g), Some(b)) => vec![r, g, b],
        _ if channels.len() == 1 => vec![&channels[0]],
        _ => match find("Y").or_else(|| find("Z")) {
            Some(c) => vec![c],
            None => {
                let names: Vec<String> = channels.iter().map(|c| c.name.to_string()).collect();
                return Err(crate::Error::format(
                    path,
                    format!("EXR channels {names:?}: expected R, G, B or a single channel"),
                ));
            }
        },
    };
    let c = picked.len();
    let mut data: Array3<f32> = crate::limits::try_zeros(&path.display().to_string(), (h, w, c))?;
    for (ch, chan) in picked.iter().enumerate() {
        if chan.sample_data.len() != w * h {
            return Err(crate::Error::format(
                path,
                format!(
                    "EXR channel {} holds {} samples for a {w}x{h} layer",
                    chan.name,
                    chan.sample_data.len()
                ),
            ));
        }
        for (dst, v) in data
            .index_axis_mut(ndarray::Axis(2), ch)
            .iter_mut()
            .zip(chan.sample_data.values_as_f32())
        {
            *dst = v;
        }
    }
    Ok(DecodedImage { data, bits: 32 })
}

/// Reads a mask: any image, a pixel is inside where any channel is > 0.
///
/// # Errors
/// As [`read_image`].
pub fn read_mask(path: &Path) -> Result<Array2<bool>> {
    let img = read_image(path, &ReadOptions::default())?;
    Ok(img
        .data
        .map_axis(ndarray::Axis(2), |p| p.iter().any(|&v| v > 0.0)))
}

/// Reads a normal map: an EXR with the normals as stored, or an integer
/// image encoding `(n + 1) / 2`. Pixels whose decoded length is not within
/// 0.1 of 1 (e.g. a black background) are NaN; the rest are normalised.
/// `directx` flips y (a y-down map).
///
/// # Errors
/// As [`read_image`]; [`Error::Format`] for an image without 3 channels,
/// or one in which no pixel is a unit normal (saying what lengths it holds).
pub fn read_normal_map(path: &Path, directx: bool) -> Result<Array3<f32>> {
    normal_map(path, directx, true)
}

/// [`read_normal_map`] for a ground truth, which is optional: a map with no
/// unit-length pixel reads as all NaN (scored as missing), not an error.
///
/// # Errors
/// As [`read_image`]; [`Error::Format`] for an image without 3 channels.
pub fn read_normal_map_lenient(path: &Path, directx: bool) -> Result<Array3<f32>> {
    normal_map(path, directx, false)
}

fn normal_map(path: &Path, directx: bool, strict: bool) -> Result<Array3<f32>> {
    let img = read_image(path, &ReadOptions::default())?;
    if img.data.dim().2 != 3 {
        return Err(Error::format(path, "a normal map needs 3 channels (RGB)"));
    }
    let encoded = img.bits != 32;
    let mut n = img.data;
    let (mut valid, mut lo, mut hi) = (0usize, f32::INFINITY, 0.0f32);
    for mut px in n.lanes_mut(ndarray::Axis(2)) {
        let mut v = [px[0], px[1], px[2]];
        if encoded {
            v = v.map(|x| 2.0 * x - 1.0);
        }
        if directx {
            v[1] = -v[1];
        }
        let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let ok = len.is_finite() && (len - 1.0).abs() < 0.1;
        if ok {
            valid += 1;
        } else if len.is_finite() && len > 0.0 {
            lo = lo.min(len);
            hi = hi.max(len);
        }
        for ch in 0..3 {
            px[ch] = if ok { v[ch] / len } else { f32::NAN };
        }
    }
    if valid == 0 && strict {
        let seen = if lo <= hi {
            format!("its non-zero vectors have lengths {lo:.3} to {hi:.3}")
        } else {
            "it holds no finite non-zero vector".to_string()
        };
        return Err(Error::format(
            path,
            format!(
                "no pixel is a unit normal: {seen}; expected lengths within 0.1 of 1 ({})",
                if encoded {
                    "an integer normal map encodes (n + 1) / 2"
                } else {
                    "a float EXR holds the normals themselves"
                }
            ),
        ));
    }
    Ok(n)
}

/// Encodes normals `(h, w, 3)` for an integer normal map: `(n + 1) / 2`
/// per channel, 0 where unsolved (NaN); `directx` flips y first (a y-down
/// map, as [`read_normal_map`] reads back with the same flag). Returns the
/// encoded map and the normals in the map's frame.
pub fn encode_normal_map(
    normals: ArrayView3<'_, f32>,
    directx: bool,
) -> (Array3<f32>, Array3<f32>) {
    let mut n = normals.to_owned();
    if directx {
        n.index_axis_mut(ndarray::Axis(2), 1).mapv_inplace(|v| -v);
    }
    let encoded = n.mapv(|v| if v.is_finite() { (v + 1.0) / 2.0 } else { 0.0 });
    (encoded, n)
}

/// True if every pixel of `(h, w, 3)` data has R = G = B.
pub fn is_grey(data: ArrayView3<'_, f32>) -> bool {
    data.dim().2 == 3
        && data
            .outer_iter()
            .all(|row| row.outer_iter().all(|p| p[0] == p[1] && p[1] == p[2]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sixteen_bit_png_keeps_precision() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.png");
        let buf = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(3, 2, |x, y| {
            image::Luma([1000 + x as u16 + 7 * y as u16])
        });
        buf.save(&path).unwrap();
        let img = read_image(&path, &ReadOptions::default()).unwrap();
        assert_eq!(img.bits, 16);
        assert_eq!(img.data.dim(), (2, 3, 1));
        assert_eq!(img.data[[1, 2, 0]], 1009.0 / 65535.0);
        let s = read_image(&path, &ReadOptions { srgb: true }).unwrap();
        assert!((s.data[[1, 2, 0]] - srgb_to_linear(1009.0 / 65535.0)).abs() < 1e-7);
    }

    #[test]
    fn rgba8_drops_alpha() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.png");
        image::RgbaImage::from_pixel(2, 2, image::Rgba([255, 51, 0, 7]))
            .save(&path)
            .unwrap();
        let img = read_image(&path, &ReadOptions::default()).unwrap();
        assert_eq!(img.data.dim(), (2, 2, 3));
        assert_eq!(img.data[[0, 0, 1]], 0.2);
    }

    #[test]
    fn errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.png");
        let e = read_image(&missing, &ReadOptions::default()).unwrap_err();
        assert!(matches!(e, Error::Io { .. }) && e.to_string().contains("missing.png"));
        let bad = dir.path().join("bad.png");
        std::fs::write(&bad, b"\x89PNG\r\n\x1a\nnot really").unwrap();
        let e = read_image(&bad, &ReadOptions::default()).unwrap_err();
        assert!(
            matches!(e, Error::Format { .. }) && e.to_string().contains("bad.png"),
            "{e}"
        );
    }

    #[test]
    fn grey_detection() {
        let a = Array3::from_elem((2, 2, 3), 0.5f32);
        assert!(is_grey(a.view()));
        let mut b = a.clone();
        b[[1, 1, 2]] = 0.4;
        assert!(!is_grey(b.view()));
    }
}
