//! Colour spaces with one convention table (see the README), three presets
//! and explicit channel order.
//!
//! Values are handled in `[0, 1]` units (8-bit / 255, 16-bit / 65535) and
//! written back per the output type. [`convert`] goes from RGB (or BGR) to a
//! space; [`convert_back`] from a space to RGB (or BGR) where an inverse
//! exists.

/// Expands to the block loop over `$src` / `$dst` (blocks of `$n` samples,
/// the tail padded with zeros) with `$block` applied to each block, inline.
macro_rules! for_blocks {
    ($src:expr, $dst:expr, $n:expr, $zero:expr, |$s:ident| $block:expr) => {{
        let mut sc = $src.chunks_exact($n);
        let mut dc = $dst.chunks_exact_mut($n);
        for (s, d) in (&mut sc).zip(&mut dc) {
            let Ok($s) = <&[_; $n]>::try_from(s) else {
                continue;
            };
            let out = $block;
            for (d, v) in d.iter_mut().zip(out) {
                d.write(v);
            }
        }
        let (s, d) = (sc.remainder(), dc.into_remainder());
        if !s.is_empty() {
            let mut padded = [$zero; $n];
            padded[..s.len()].copy_from_slice(s);
            let $s = &padded;
            let out = $block;
            for (d, v) in d.iter_mut().zip(out) {
                d.write(v);
            }
        }
    }};
}

/// Expands `$body` once per float-kernel variant with `$k` bound to a copy
/// of `$kernel` whose boolean choices are literals, so each expansion's loop
/// has its kernel's choices folded into constants. For the SIMD modules.
#[cfg(target_arch = "x86_64")]
macro_rules! per_f32_variant {
    ($kernel:expr, |$k:ident| $body:expr) => {{
        use super::avx2::F32Kernel as K;
        match *$kernel {
            K::Hsv {
                opencv: true,
                hue_scale,
            } => {
                let $k = K::Hsv {
                    opencv: true,
                    hue_scale,
                };
                $body
            }
            K::Hsv {
                opencv: false,
                hue_scale,
            } => {
                let $k = K::Hsv {
                    opencv: false,
                    hue_scale,
                };
                $body
            }
            K::Hsl {
                hls: true,
                hue_scale,
            } => {
                let $k = K::Hsl {
                    hls: true,
                    hue_scale,
                };
                $body
            }
            K::Hsl {
                hls: false,
                hue_scale,
            } => {
                let $k = K::Hsl {
                    hls: false,
                    hue_scale,
                };
                $body
            }
            K::Affine(a) => {
                let $k = K::Affine(a);
                $body
            }
        }
    }};
}

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
mod fast;
pub mod spaces;

use crate::error::{Error, Result};
use ndarray::{Array3, ArrayView3, ArrayViewMut3, Axis};
use rayon::prelude::*;
use spaces::{Affine, D65, D65_OPENCV, Grey, White};
use std::fmt;
use std::str::FromStr;

/// Luma standards for Y'CbCr.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Standard {
    /// ITU-R BT.601 (`Kr = 0.299`, `Kb = 0.114`).
    Bt601,
    /// ITU-R BT.709 (`Kr = 0.2126`, `Kb = 0.0722`).
    Bt709,
}

/// Y'CbCr quantisation range.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Range {
    /// 0..255 for every channel, chroma offset 128 (JPEG).
    Full,
    /// Y' 16..235, Cb/Cr 16..240 (video).
    Studio,
}

/// A target (or source) colour space.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum Space {
    /// Hue, saturation, value.
    Hsv,
    /// Hue, saturation, lightness (OpenCV's HLS order with the `opencv` preset).
    Hsl,
    /// Y'CbCr; `None` fields take the preset's default (BT.601; full, or studio for `skimage`).
    YCbCr {
        /// Luma weights.
        standard: Option<Standard>,
        /// Quantisation range.
        range: Option<Range>,
    },
    /// The opponent space O1, O2, O3.
    Opponent,
    /// Chromaticity r, g, b = R, G, B / (R + G + B).
    NormalisedRgb,
    /// One grey channel.
    Grey(Grey),
    /// sRGB-encoded values decoded to linear light.
    LinearRgb,
    /// Linear values encoded as sRGB.
    Srgb,
    /// CIE XYZ (D65) from linear RGB (sRGB primaries).
    Xyz,
    /// CIE L*a*b* (D65) from linear RGB.
    Lab,
}

impl Space {
    /// Canonical name.
    pub fn name(&self) -> String {
        match self {
            Space::Hsv => "hsv".into(),
            Space::Hsl => "hsl".into(),
            Space::YCbCr { .. } => "ycbcr".into(),
            Space::Opponent => "opponent".into(),
            Space::NormalisedRgb => "normalised-rgb".into(),
            Space::Grey(g) => g.name().into(),
            Space::LinearRgb => "linear".into(),
            Space::Srgb => "srgb".into(),
            Space::Xyz => "xyz".into(),
            Space::Lab => "lab".into(),
        }
    }

    /// Whether [`convert_back`] exists for the space.
    pub fn invertible(&self) -> bool {
        !matches!(self, Space::NormalisedRgb | Space::Grey(_))
    }
}

impl FromStr for Space {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        let l = s.to_ascii_lowercase().replace('_', "-");
        Ok(match l.as_str() {
            "hsv" => Space::Hsv,
            "hsl" | "hls" => Space::Hsl,
            "ycbcr" | "ycrcb" | "ycc" => Space::YCbCr {
                standard: None,
                range: None,
            },
            "ycbcr-601" | "bt601" => Space::YCbCr {
                standard: Some(Standard::Bt601),
                range: None,
            },
            "ycbcr-709" | "bt709" => Space::YCbCr {
                standard: Some(Standard::Bt709),
                range: None,
            },
            "opponent" => Space::Opponent,
            "normalised-rgb" | "normalized-rgb" | "rgb-normalised" | "chromaticity" => {
                Space::NormalisedRgb
            }
            "grey" | "gray" | "grey-bt601" | "gray-bt601" => Space::Grey(Grey::Bt601),
            "grey-lightness" | "gray-lightness" | "lightness" => Space::Grey(Grey::Lightness),
            "grey-average" | "gray-average" | "average" => Space::Grey(Grey::Average),
            "grey-luminosity" | "gray-luminosity" | "luminosity" => Space::Grey(Grey::Luminosity),
            "grey-bt709" | "gray-bt709" => Space::Grey(Grey::Bt709),
            "linear" | "linear-rgb" => Space::LinearRgb,
            "srgb" => Space::Srgb,
            "xyz" => Space::Xyz,
            "lab" => Space::Lab,
            _ => {
                return Err(Error::parameter(
                    "space",
                    format!(
                        "{s:?}: unknown colour space; expected hsv, hsl, ycbcr, ycbcr-709, opponent, normalised-rgb, \
                         grey, grey-lightness, grey-average, grey-luminosity, grey-bt709, linear, srgb, xyz or lab"
                    ),
                ));
            }
        })
    }
}

impl fmt::Display for Space {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.name())
    }
}

/// Conventions that match a library users already trust.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Preset {
    /// photoform's: hue in degrees (float) or over the type's full range
    /// (integers); Y Cb Cr order, full range; channel order H S V / H S L.
    #[default]
    Default,
    /// OpenCV's `cvtColor`: 8-bit hue 0..179, float hue 0..360; HLS order;
    /// YCrCb order with its rounded constants; Lab from sRGB.
    OpenCv,
    /// scikit-image: hue in [0, 1]; floats out; Y Cb Cr studio range on
    /// the 0..255 scale; XYZ and Lab from sRGB.
    Skimage,
}

impl FromStr for Preset {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "default" | "photoform" => Ok(Preset::Default),
            "opencv" | "cv2" => Ok(Preset::OpenCv),
            "skimage" | "scikit-image" => Ok(Preset::Skimage),
            _ => Err(Error::parameter(
                "preset",
                format!("unknown preset {s:?}; expected default, opencv or skimage"),
            )),
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Preset::Default => "default",
            Preset::OpenCv => "opencv",
            Preset::Skimage => "skimage",
        })
    }
}

/// Channel order of RGB data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Order {
    /// R, G, B.
    #[default]
    Rgb,
    /// B, G, R (OpenCV's).
    Bgr,
}

/// How RGB values relate to light, for XYZ and Lab.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// Linear light.
    Linear,
    /// sRGB-encoded: decoded first.
    Srgb,
}

/// A fully specified conversion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conversion {
    /// The colour space.
    pub space: Space,
    /// Conventions.
    pub preset: Preset,
    /// Order of the RGB side.
    pub order: Order,
    /// For XYZ and Lab: how the RGB side is encoded (`None`: the preset's
    /// default — linear, but sRGB for OpenCV's Lab and scikit-image).
    pub encoding: Option<Encoding>,
}

impl Conversion {
    /// A conversion with the default preset, RGB order.
    pub fn to(space: Space) -> Self {
        Conversion {
            space,
            preset: Preset::Default,
            order: Order::Rgb,
            encoding: None,
        }
    }

    /// Whether integer input gives integer output (HSV, HSL, Y'CbCr and
    /// grey, except with the `skimage` preset; OpenCV's 8-bit Lab).
    pub fn integer_form(&self, bits: u8) -> bool {
        self.integer_scale(if bits == 8 { 255.0 } else { 65535.0 })
            .is_some()
    }

    fn encoding(&self) -> Encoding {
        self.encoding.unwrap_or(match (self.preset, self.space) {
            (Preset::Skimage, _) | (Preset::OpenCv, Space::Lab) => Encoding::Srgb,
            _ => Encoding::Linear,
        })
    }

    fn white(&self) -> White {
        if self.preset == Preset::OpenCv {
            D65_OPENCV
        } else {
            D65
        }
    }

    fn lab_constants(&self) -> spaces::LabConstants {
        if self.preset == Preset::Default {
            spaces::LAB_EXACT
        } else {
            spaces::LAB_ROUNDED
        }
    }

    /// Names of the output channels.
    pub fn channel_names(&self) -> Vec<&'static str> {
        match self.space {
            Space::Hsv => vec!["H", "S", "V"],
            Space::Hsl if self.preset == Preset::OpenCv => vec!["H", "L", "S"],
            Space::Hsl => vec!["H", "S", "L"],
            Space::YCbCr { .. } if self.preset == Preset::OpenCv => vec!["Y", "Cr", "Cb"],
            Space::YCbCr { .. } => vec!["Y", "Cb", "Cr"],
            Space::Opponent => vec!["O1", "O2", "O3"],
            Space::NormalisedRgb => vec!["r", "g", "b"],
            Space::Grey(_) => vec!["grey"],
            Space::LinearRgb | Space::Srgb => vec!["R", "G", "B"],
            Space::Xyz => vec!["X", "Y", "Z"],
            Space::Lab => vec!["L", "a", "b"],
        }
    }

    fn studio(&self) -> bool {
        match self.space {
            Space::YCbCr { range, .. } => {
                range.unwrap_or(if self.preset == Preset::Skimage {
                    Range::Studio
                } else {
                    Range::Full
                }) == Range::Studio
            }
            _ => false,
        }
    }

    /// The Y'CbCr transform (0..1 RGB to the float representation), in output order.
    fn ycbcr_affine(&self) -> Result<Affine> {
        let Space::YCbCr { standard, range } = self.space else {
            return Err(Error::parameter("space", "not Y'CbCr"));
        };
        let standard = standard.unwrap_or(Standard::Bt601);
        let range = range.unwrap_or(if self.preset == Preset::Skimage {
            Range::Studio
        } else {
            Range::Full
        });
        let (kr, kb) = match standard {
            Standard::Bt601 => (crate::standards::BT601[0], crate::standards::BT601[2]),
            Standard::Bt709 => (crate::standards::BT709[0], crate::standards::BT709[2]),
        };
        let a = match (self.preset, standard, range) {
            (Preset::OpenCv, Standard::Bt601, Range::Full) => spaces::ycbcr_opencv(),
            (Preset::Skimage, Standard::Bt601, Range::Studio) => spaces::YCBCR_SKIMAGE,
            (Preset::Skimage, _, _) => {
                // scikit-image's 0..255 float scale.
                let a = spaces::ycbcr(kr, kb, range == Range::Studio);
                Affine {
                    m: a.m.map(|r| r.map(|v| v * 255.0)),
                    offset: a.offset.map(|v| v * 255.0),
                }
            }
            _ => spaces::ycbcr(kr, kb, range == Range::Studio),
        };
        Ok(if self.preset == Preset::OpenCv {
            a.reorder([0, 2, 1])
        } else {
            a
        })
    }

    /// How the float representation maps to an integer type of maximum
    /// `top`: value = float * scale[c] (+ the hue's wrap), or `None` if the
    /// space has no integer form here (floats come out).
    fn integer_scale(&self, top: f32) -> Option<([f32; 3], [f32; 3])> {
        let eight = top == 255.0;
        match (self.space, self.preset) {
            (_, Preset::Skimage) => None,
            (Space::Hsv | Space::Hsl, Preset::OpenCv) if eight => Some(([0.5, top, top], [0.0; 3])),
            (Space::Hsv | Space::Hsl, _) => Some(([(top + 1.0) / 360.0, top, top], [0.0; 3])),
            // Full range: the chroma offset ½ becomes 128 (8-bit) / 32768 (16-bit).
            (Space::YCbCr { .. }, _) if !self.studio() => Some(([top; 3], [0.0, 0.5, 0.5])),
            (Space::YCbCr { .. }, _) | (Space::Grey(_), _) => Some(([top; 3], [0.0; 3])),
            // OpenCV's 8-bit Lab: L * 255/100, a + 128, b + 128.
            (Space::Lab, Preset::OpenCv) if eight => {
                Some(([255.0 / 100.0, 1.0, 1.0], [0.0, 128.0, 128.0]))
            }
            _ => None,
        }
    }
}

/// An image of one of the supported sample types.
#[derive(Debug, Clone, Copy)]
pub enum ImageView<'a> {
    /// 8-bit.
    U8(ArrayView3<'a, u8>),
    /// 16-bit.
    U16(ArrayView3<'a, u16>),
    /// Float.
    F32(ArrayView3<'a, f32>),
}

/// A mutable image view: the destination of [`convert_into`].
#[derive(Debug)]
pub enum ImageViewMut<'a> {
    /// 8-bit.
    U8(ArrayViewMut3<'a, u8>),
    /// 16-bit.
    U16(ArrayViewMut3<'a, u16>),
    /// Float.
    F32(ArrayViewMut3<'a, f32>),
}

impl ImageViewMut<'_> {
    /// `(h, w, c)`.
    pub fn dim(&self) -> (usize, usize, usize) {
        match self {
            ImageViewMut::U8(a) => a.dim(),
            ImageViewMut::U16(a) => a.dim(),
            ImageViewMut::F32(a) => a.dim(),
        }
    }

    fn dtype(&self) -> &'static str {
        match self {
            ImageViewMut::U8(_) => "uint8",
            ImageViewMut::U16(_) => "uint16",
            ImageViewMut::F32(_) => "float32",
        }
    }
}

/// An owned image.
#[derive(Debug, Clone, PartialEq)]
pub enum Image {
    /// 8-bit.
    U8(Array3<u8>),
    /// 16-bit.
    U16(Array3<u16>),
    /// Float.
    F32(Array3<f32>),
}

impl Image {
    fn dtype(&self) -> &'static str {
        match self {
            Image::U8(_) => "uint8",
            Image::U16(_) => "uint16",
            Image::F32(_) => "float32",
        }
    }

    /// `(h, w, c)`.
    pub fn dim(&self) -> (usize, usize, usize) {
        match self {
            Image::U8(a) => a.dim(),
            Image::U16(a) => a.dim(),
            Image::F32(a) => a.dim(),
        }
    }

    /// As float32 in the representation's own units (integers unscaled).
    pub fn to_f32(&self) -> Array3<f32> {
        match self {
            Image::U8(a) => a.mapv(f32::from),
            Image::U16(a) => a.mapv(f32::from),
            Image::F32(a) => a.clone(),
        }
    }
}

impl<'a> ImageView<'a> {
    fn dim(&self) -> (usize, usize, usize) {
        match self {
            ImageView::U8(a) => a.dim(),
            ImageView::U16(a) => a.dim(),
            ImageView::F32(a) => a.dim(),
        }
    }

    fn top(&self) -> Option<f32> {
        match self {
            ImageView::U8(_) => Some(255.0),
            ImageView::U16(_) => Some(65535.0),
            ImageView::F32(_) => None,
        }
    }
}

fn check(img: &ImageView<'_>, channels: usize, what: &str) -> Result<()> {
    let (_, _, c) = img.dim();
    if c != channels {
        return Err(Error::shape(
            "image",
            format!("(h, w, {channels}) {what}"),
            format!("{:?} channels", c),
        ));
    }
    Ok(())
}

/// Converts an RGB (or BGR) image to `conv.space`.
///
/// Integer input gives integer output where the space has an integer form
/// (HSV, HSL, Y'CbCr, grey; OpenCV's 8-bit Lab), float32 otherwise; float
/// input gives float output. Empty images give empty outputs.
///
/// # Errors
/// [`Error::Shape`] if the image does not have 3 channels.
///
/// # Examples
/// ```
/// use photoform::colour::{convert, Conversion, Image, ImageView, Space};
/// use ndarray::Array3;
/// let red = Array3::from_shape_fn((1, 1, 3), |(_, _, c)| [1.0f32, 0.0, 0.0][c]);
/// let Image::F32(hsv) = convert(ImageView::F32(red.view()), &Conversion::to(Space::Hsv)).unwrap() else { panic!() };
/// assert_eq!(hsv.as_slice().unwrap(), &[0.0, 1.0, 1.0]);
/// ```
pub fn convert(image: ImageView<'_>, conv: &Conversion) -> Result<Image> {
    check(&image, 3, "RGB image")?;
    if let Some(out) = fast::convert(&image, conv)? {
        return Ok(out);
    }
    let out_c = if matches!(conv.space, Space::Grey(_)) {
        1
    } else {
        3
    };
    let f = forward(conv)?;
    let scale = image
        .top()
        .and_then(|t| conv.integer_scale(t).map(|s| (t, s)));
    let hue = matches!(conv.space, Space::Hsv | Space::Hsl);
    Ok(drive(image, conv.order, out_c, &f, scale, hue))
}

/// As [`convert`], writing into `out`, which must have the shape and the
/// element type [`convert`] returns for this input (`(h, w, 1)` for grey).
/// Contiguous images on the SIMD paths are written in place with no
/// allocation (as OpenCV's `dst` argument); other cases are converted and
/// copied.
///
/// # Errors
/// As [`convert`]; [`Error::Shape`] if `out` has another shape or element
/// type (naming both).
///
/// # Examples
/// ```
/// use photoform::colour::{convert_into, Conversion, ImageView, ImageViewMut, Space};
/// use ndarray::Array3;
/// let red = Array3::from_shape_fn((1, 1, 3), |(_, _, c)| [255u8, 0, 0][c]);
/// let mut hsv = Array3::<u8>::zeros((1, 1, 3));
/// convert_into(ImageView::U8(red.view()), &Conversion::to(Space::Hsv), ImageViewMut::U8(hsv.view_mut())).unwrap();
/// assert_eq!(hsv.as_slice().unwrap(), &[0, 255, 255]);
/// ```
pub fn convert_into(
    image: ImageView<'_>,
    conv: &Conversion,
    mut out: ImageViewMut<'_>,
) -> Result<()> {
    check(&image, 3, "RGB image")?;
    if fast::convert_into(&image, conv, &mut out)? {
        return Ok(());
    }
    copy_into(&convert(image, conv)?, out)
}

/// Copies `image` into `out`, which must have its shape and element type.
///
/// # Errors
/// [`Error::Shape`] if `out` has another shape or element type (naming both).
pub fn copy_into(image: &Image, mut out: ImageViewMut<'_>) -> Result<()> {
    let ((oh, ow, oc), odt) = (out.dim(), out.dtype());
    let mismatch = || {
        let (h, w, c) = image.dim();
        Error::shape(
            "out",
            format!("({h}, {w}, {c}) {}", image.dtype()),
            format!("({oh}, {ow}, {oc}) {odt}"),
        )
    };
    if image.dim() != out.dim() {
        return Err(mismatch());
    }
    match (image, &mut out) {
        (Image::U8(g), ImageViewMut::U8(o)) => o.assign(g),
        (Image::U16(g), ImageViewMut::U16(o)) => o.assign(g),
        (Image::F32(g), ImageViewMut::F32(o)) => o.assign(g),
        _ => return Err(mismatch()),
    }
    Ok(())
}

/// Converts from `conv.space` back to RGB (or BGR).
///
/// Integer input is read in the same integer form [`convert`] writes; the
/// output is integer RGB for integer input, float otherwise.
///
/// # Errors
/// [`Error::Parameter`] for spaces without an inverse (grey, normalised
/// rgb); [`Error::Shape`] for a wrong channel count.
pub fn convert_back(image: ImageView<'_>, conv: &Conversion) -> Result<Image> {
    if !conv.space.invertible() {
        return Err(Error::parameter(
            "source",
            format!("{} has no inverse (it drops information)", conv.space),
        ));
    }
    check(&image, 3, &format!("{} image", conv.space))?;
    let inv = inverse(conv)?;
    let (h, w, _) = image.dim();
    let top = image.top();
    // Decode the integer representation to the float one, apply, encode RGB.
    let scale = top.and_then(|t| conv.integer_scale(t).map(|s| (t, s)));
    let mut out = Array3::<f32>::zeros((h, w, 3));
    let read = |r: usize, c: usize, ch: usize| -> f32 {
        match &image {
            ImageView::U8(a) => a[[r, c, ch]] as f32,
            ImageView::U16(a) => a[[r, c, ch]] as f32,
            ImageView::F32(a) => a[[r, c, ch]],
        }
    };
    out.axis_iter_mut(Axis(0))
        .into_par_iter()
        .enumerate()
        .for_each(|(r, mut row)| {
            for c in 0..w {
                let mut v = [read(r, c, 0), read(r, c, 1), read(r, c, 2)];
                match scale {
                    Some((_, (s, o))) => {
                        for k in 0..3 {
                            v[k] = (v[k] - o[k]) / s[k];
                        }
                    }
                    None => {
                        if let Some(t) = top {
                            v = v.map(|x| x / t);
                        }
                    }
                }
                let mut rgb = inv(v);
                if conv.order == Order::Bgr {
                    rgb.swap(0, 2);
                }
                for k in 0..3 {
                    row[[c, k]] = rgb[k];
                }
            }
        });
    Ok(match top {
        Some(255.0) => Image::U8(out.mapv(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8)),
        Some(_) => Image::U16(out.mapv(|v| (v * 65535.0).round().clamp(0.0, 65535.0) as u16)),
        None => Image::F32(out),
    })
}

/// The hue's wrap of an integer form with hue factor `scale` and maximum
/// `top`: OpenCV's 8-bit hue (H / 2) wraps at 180, the others at `top + 1`.
fn hue_period(scale: f32, top: f32) -> f32 {
    if scale == 0.5 { 180.0 } else { top + 1.0 }
}

type PixelFn = Box<dyn Fn([f32; 3]) -> [f32; 3] + Send + Sync>;

/// Integer output: the type's maximum, then per-channel scale and offset.
type IntegerOut = (f32, ([f32; 3], [f32; 3]));

/// RGB in [0, 1] (RGB order) -> the float representation (hue in degrees
/// for the default and OpenCV presets).
fn forward(conv: &Conversion) -> Result<PixelFn> {
    let preset = conv.preset;
    let decode = conv.encoding() == Encoding::Srgb;
    let white = conv.white();
    let lk = conv.lab_constants();
    let hue_scale = if preset == Preset::Skimage {
        1.0 / 360.0
    } else {
        1.0
    };
    Ok(match conv.space {
        Space::Hsv if preset == Preset::OpenCv => {
            Box::new(|[r, g, b]| spaces::hsv_from_rgb_opencv(r, g, b))
        }
        Space::Hsv => Box::new(move |[r, g, b]| {
            let [h, s, v] = spaces::hsv_from_rgb(r, g, b);
            [h * hue_scale, s, v]
        }),
        Space::Hsl => {
            let hls = preset == Preset::OpenCv;
            Box::new(move |[r, g, b]| {
                let [h, s, l] = spaces::hsl_from_rgb(r, g, b);
                if hls {
                    [h, l, s]
                } else {
                    [h * hue_scale, s, l]
                }
            })
        }
        Space::YCbCr { .. } => {
            let a = conv.ycbcr_affine()?;
            Box::new(move |v| a.apply(v))
        }
        Space::Opponent => Box::new(|v| spaces::OPPONENT.apply(v)),
        Space::NormalisedRgb => Box::new(|[r, g, b]| spaces::normalised_rgb(r, g, b)),
        Space::Grey(kind) => Box::new(move |[r, g, b]| [kind.apply(r, g, b), 0.0, 0.0]),
        Space::LinearRgb => Box::new(|v| v.map(spaces::srgb_decode)),
        Space::Srgb => Box::new(|v| v.map(spaces::srgb_encode)),
        Space::Xyz => Box::new(move |v| {
            let v = if decode {
                v.map(spaces::srgb_decode)
            } else {
                v
            };
            spaces::XYZ_FROM_RGB.apply(v)
        }),
        Space::Lab => Box::new(move |v| {
            let v = if decode {
                v.map(spaces::srgb_decode)
            } else {
                v
            };
            spaces::lab_from_xyz(spaces::XYZ_FROM_RGB.apply(v), &white, &lk)
        }),
    })
}

/// The float representation -> RGB in [0, 1] (RGB order).
fn inverse(conv: &Conversion) -> Result<PixelFn> {
    let preset = conv.preset;
    let encode = conv.encoding() == Encoding::Srgb;
    let white = conv.white();
    let lk = conv.lab_constants();
    let hue_scale = if preset == Preset::Skimage {
        360.0
    } else {
        1.0
    };
    Ok(match conv.space {
        Space::Hsv => Box::new(move |[h, s, v]| spaces::rgb_from_hsv(h * hue_scale, s, v)),
        Space::Hsl => {
            let hls = preset == Preset::OpenCv;
            Box::new(move |[h, a, b]| {
                if hls {
                    spaces::rgb_from_hsl(h, b, a)
                } else {
                    spaces::rgb_from_hsl(h * hue_scale, a, b)
                }
            })
        }
        Space::YCbCr { .. } => {
            let a = conv.ycbcr_affine()?.inverse();
            Box::new(move |v| a.apply(v))
        }
        Space::Opponent => Box::new(|v| spaces::OPPONENT.inverse().apply(v)),
        Space::LinearRgb => Box::new(|v| v.map(spaces::srgb_encode)),
        Space::Srgb => Box::new(|v| v.map(spaces::srgb_decode)),
        Space::Xyz => {
            let m = spaces::XYZ_FROM_RGB.inverse();
            Box::new(move |v| {
                let rgb = m.apply(v);
                if encode {
                    rgb.map(spaces::srgb_encode)
                } else {
                    rgb
                }
            })
        }
        Space::Lab => {
            let m = spaces::XYZ_FROM_RGB.inverse();
            Box::new(move |v| {
                let rgb = m.apply(spaces::xyz_from_lab(v, &white, &lk));
                if encode {
                    rgb.map(spaces::srgb_encode)
                } else {
                    rgb
                }
            })
        }
        Space::NormalisedRgb | Space::Grey(_) => {
            return Err(Error::parameter(
                "source",
                format!("{} has no inverse", conv.space),
            ));
        }
    })
}

/// Runs `f` over every pixel (rows in parallel), decoding the input to
/// [0, 1] RGB and encoding the output per `scale` (integer type of maximum
/// `t` with per-channel factors) or as float.
fn drive(
    image: ImageView<'_>,
    order: Order,
    out_c: usize,
    f: &PixelFn,
    scale: Option<IntegerOut>,
    hue: bool,
) -> Image {
    let (h, w, _) = image.dim();
    let mut out = Array3::<f32>::zeros((h, w, out_c));
    let bgr = order == Order::Bgr;
    out.axis_iter_mut(Axis(0))
        .into_par_iter()
        .enumerate()
        .for_each(|(r, mut row)| {
            for c in 0..w {
                let mut v = match &image {
                    ImageView::U8(a) => [0, 1, 2].map(|k| a[[r, c, k]] as f32 / 255.0),
                    ImageView::U16(a) => [0, 1, 2].map(|k| a[[r, c, k]] as f32 / 65535.0),
                    ImageView::F32(a) => [0, 1, 2].map(|k| a[[r, c, k]]),
                };
                if bgr {
                    v.swap(0, 2);
                }
                let o = f(v);
                for k in 0..out_c {
                    row[[c, k]] = o[k];
                }
            }
        });
    match scale {
        None => Image::F32(out),
        Some((t, (s, off))) => {
            // Hue wraps around (the circle), the rest saturates.
            let period = hue_period(s[0], t);
            let enc = |x: f32, k: usize| -> f32 {
                let v = (x * s[k] + off[k]).round();
                if k == 0 && hue {
                    v.rem_euclid(period)
                } else {
                    v.clamp(0.0, t)
                }
            };
            let mut q = Array3::<f32>::zeros((h, w, out_c));
            ndarray::Zip::indexed(&mut q)
                .and(&out)
                .par_for_each(|(_, _, k), d, &x| *d = enc(x, k));
            if t == 255.0 {
                Image::U8(q.mapv(|v| v as u8))
            } else {
                Image::U16(q.mapv(|v| v as u16))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img() -> Array3<f32> {
        Array3::from_shape_fn((4, 5, 3), |(r, c, k)| ((r * 5 + c) * 3 + k) as f32 / 60.0)
    }

    #[test]
    fn round_trips_in_float() {
        let a = img();
        for s in [
            "hsv",
            "hsl",
            "ycbcr",
            "ycbcr-709",
            "opponent",
            "linear",
            "srgb",
            "xyz",
            "lab",
        ] {
            for preset in [Preset::Default, Preset::OpenCv, Preset::Skimage] {
                for order in [Order::Rgb, Order::Bgr] {
                    let conv = Conversion {
                        space: s.parse().unwrap(),
                        preset,
                        order,
                        encoding: None,
                    };
                    let Image::F32(t) = convert(ImageView::F32(a.view()), &conv).unwrap() else {
                        panic!()
                    };
                    let Image::F32(b) = convert_back(ImageView::F32(t.view()), &conv).unwrap()
                    else {
                        panic!()
                    };
                    let err = a
                        .iter()
                        .zip(b.iter())
                        .map(|(x, y)| (x - y).abs())
                        .fold(0.0f32, f32::max);
                    assert!(err < 1e-5, "{s} {preset:?} {order:?}: {err}");
                }
            }
        }
    }

    #[test]
    fn eight_bit_hsv_round_trip_error() {
        let a = Array3::from_shape_fn((16, 16, 3), |(r, c, k)| ((r * 16 + c) * 7 + k * 50) as u8);
        for preset in [Preset::Default, Preset::OpenCv] {
            let conv = Conversion {
                space: Space::Hsv,
                preset,
                order: Order::Rgb,
                encoding: None,
            };
            let Image::U8(t) = convert(ImageView::U8(a.view()), &conv).unwrap() else {
                panic!()
            };
            let Image::U8(b) = convert_back(ImageView::U8(t.view()), &conv).unwrap() else {
                panic!()
            };
            let err = a
                .iter()
                .zip(b.iter())
                .map(|(x, y)| (*x as i32 - *y as i32).abs())
                .max()
                .unwrap();
            assert!(err <= 6, "{preset:?}: {err}");
        }
    }

    #[test]
    fn convert_into_equals_convert() {
        // 130 x 97 (tails on every path), 8-bit and float, fast and generic spaces.
        let f = Array3::from_shape_fn((130, 97, 3), |(r, c, k)| {
            ((r * 31 + c * 17 + k * 101) % 256) as f32 / 255.0
        });
        let u = f.mapv(|v| (v * 255.0).round() as u8);
        for space in ["hsv", "hsl", "ycbcr", "opponent", "lab", "grey"] {
            for preset in [Preset::Default, Preset::OpenCv] {
                let conv = Conversion {
                    space: space.parse().unwrap(),
                    preset,
                    order: Order::Bgr,
                    encoding: None,
                };
                for img in [ImageView::F32(f.view()), ImageView::U8(u.view())] {
                    let want = convert(img, &conv).unwrap();
                    let (h, w, c) = want.dim();
                    let got = match &want {
                        Image::U8(_) => {
                            let mut o = Array3::<u8>::from_elem((h, w, c), 7);
                            convert_into(img, &conv, ImageViewMut::U8(o.view_mut())).unwrap();
                            Image::U8(o)
                        }
                        Image::U16(_) => unreachable!(),
                        Image::F32(_) => {
                            let mut o = Array3::<f32>::from_elem((h, w, c), 7.0);
                            convert_into(img, &conv, ImageViewMut::F32(o.view_mut())).unwrap();
                            Image::F32(o)
                        }
                    };
                    assert_eq!(got, want, "{space} {preset:?}");
                }
            }
        }
        // A non-contiguous destination (every other column of a wider array).
        let conv = Conversion::to(Space::Hsv);
        let mut wide = Array3::<f32>::zeros((130, 194, 3));
        let mut view = wide.slice_mut(ndarray::s![.., ..;2, ..]);
        convert_into(
            ImageView::F32(f.view()),
            &conv,
            ImageViewMut::F32(view.view_mut()),
        )
        .unwrap();
        let Image::F32(want) = convert(ImageView::F32(f.view()), &conv).unwrap() else {
            panic!()
        };
        assert_eq!(view, want);
        // Wrong shape or element type: errors naming both.
        let mut small = Array3::<f32>::zeros((130, 96, 3));
        let e = convert_into(
            ImageView::F32(f.view()),
            &conv,
            ImageViewMut::F32(small.view_mut()),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("(130, 97, 3) float32") && e.contains("(130, 96, 3) float32"),
            "{e}"
        );
        let mut bytes = Array3::<u8>::zeros((130, 97, 3));
        let e = convert_into(
            ImageView::F32(f.view()),
            &conv,
            ImageViewMut::U8(bytes.view_mut()),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("float32") && e.contains("uint8"), "{e}");
    }

    #[test]
    fn shapes_and_errors() {
        let e = Array3::<f32>::zeros((0, 0, 3));
        let Image::F32(o) = convert(ImageView::F32(e.view()), &Conversion::to(Space::Hsv)).unwrap()
        else {
            panic!()
        };
        assert_eq!(o.dim(), (0, 0, 3));
        let two = Array3::<f32>::zeros((2, 2, 2));
        assert!(convert(ImageView::F32(two.view()), &Conversion::to(Space::Hsv)).is_err());
        let g = Conversion::to(Space::Grey(Grey::Bt601));
        let Image::F32(o) = convert(ImageView::F32(img().view()), &g).unwrap() else {
            panic!()
        };
        assert_eq!(o.dim(), (4, 5, 1));
        assert!(convert_back(ImageView::F32(img().view()), &g).is_err());
        assert!("cmyk".parse::<Space>().is_err());
        assert!("matlab".parse::<Preset>().is_err());
    }
}
