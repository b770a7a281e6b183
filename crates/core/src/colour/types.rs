//! The conversion types: spaces, presets, channel order, encodings, the
//! conversion itself and the image views it reads and writes.

use super::scalar::{self, Affine, D65, D65_OPENCV, Grey, White};
use crate::error::{Error, Result};
use ndarray::{Array3, ArrayView3, ArrayViewMut3};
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

named_enum!(Standard, "standard", "standard", {
    Bt601 => "601" | "bt601" | "bt.601" | "bt-601",
    Bt709 => "709" | "bt709" | "bt.709" | "bt-709",
});

named_enum!(Range, "range", "range", {
    Full => "full",
    Studio => "studio" | "limited",
});

named_enum!(Preset, "preset", "preset", {
    Default => "default" | "photoform",
    OpenCv => "opencv" | "cv2",
    Skimage => "skimage" | "scikit-image",
});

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

named_enum!(Encoding, "encoding", "encoding", {
    Linear => "linear",
    Srgb => "srgb",
});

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

    pub(crate) fn encoding(&self) -> Encoding {
        self.encoding.unwrap_or(match (self.preset, self.space) {
            (Preset::Skimage, _) | (Preset::OpenCv, Space::Lab) => Encoding::Srgb,
            _ => Encoding::Linear,
        })
    }

    pub(crate) fn white(&self) -> White {
        if self.preset == Preset::OpenCv {
            D65_OPENCV
        } else {
            D65
        }
    }

    pub(crate) fn lab_constants(&self) -> scalar::LabConstants {
        if self.preset == Preset::Default {
            scalar::LAB_EXACT
        } else {
            scalar::LAB_ROUNDED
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

    pub(crate) fn studio(&self) -> bool {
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
    pub(crate) fn ycbcr_affine(&self) -> Result<Affine> {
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
            (Preset::OpenCv, Standard::Bt601, Range::Full) => scalar::ycbcr_opencv(),
            (Preset::Skimage, Standard::Bt601, Range::Studio) => scalar::YCBCR_SKIMAGE,
            (Preset::Skimage, _, _) => {
                // scikit-image's 0..255 float scale.
                let a = scalar::ycbcr(kr, kb, range == Range::Studio);
                Affine {
                    m: a.m.map(|r| r.map(|v| v * 255.0)),
                    offset: a.offset.map(|v| v * 255.0),
                }
            }
            _ => scalar::ycbcr(kr, kb, range == Range::Studio),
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
    pub(crate) fn integer_scale(&self, top: f32) -> Option<([f32; 3], [f32; 3])> {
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

    pub(crate) fn dtype(&self) -> &'static str {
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
    pub(crate) fn dtype(&self) -> &'static str {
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
    pub(crate) fn dim(&self) -> (usize, usize, usize) {
        match self {
            ImageView::U8(a) => a.dim(),
            ImageView::U16(a) => a.dim(),
            ImageView::F32(a) => a.dim(),
        }
    }

    pub(crate) fn top(&self) -> Option<f32> {
        match self {
            ImageView::U8(_) => Some(255.0),
            ImageView::U16(_) => Some(65535.0),
            ImageView::F32(_) => None,
        }
    }
}
