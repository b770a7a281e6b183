//! Per-pixel colour formulas on `[0, 1]`-scaled values.
//!
//! Every function is total: no NaN for finite input (black, grey, negative
//! or above-one values included). Where a quantity is undefined its value is
//! documented: hue of a grey is 0, saturation of black is 0, the
//! chromaticity of black is (1/3, 1/3, 1/3).

use super::types::{Conversion, Encoding, Image, ImageView, Order, Preset, Space};
use crate::error::{Error, Result};
use ndarray::{Array3, Axis};
use rayon::prelude::*;
use std::f32::consts::FRAC_1_SQRT_2;

const SQRT_3: f32 = 1.732_050_8;
const SQRT_6: f32 = 2.449_489_8;

/// Hue in degrees [0, 360) from the max/min decomposition, OpenCV's formula:
/// red-major `60 (g - b)/d`, green-major `120 + 60 (b - r)/d`, blue-major
/// `240 + 60 (r - g)/d`; 0 when `d = 0`.
#[inline(always)]
pub fn hue(r: f32, g: f32, b: f32, max: f32, d: f32) -> f32 {
    if d <= 0.0 {
        return 0.0;
    }
    let k = 60.0 / d;
    let h = if max == r {
        (g - b) * k
    } else if max == g {
        (b - r) * k + 120.0
    } else {
        (r - g) * k + 240.0
    };
    if h < 0.0 {
        h + 360.0
    } else if h >= 360.0 {
        h - 360.0
    } else {
        h
    }
}

/// RGB -> HSV: hue degrees [0, 360), saturation `(max - min)/max` (0 when
/// max <= 0), value = max.
#[inline(always)]
pub fn hsv_from_rgb(r: f32, g: f32, b: f32) -> [f32; 3] {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    let s = if max > 0.0 { d / max } else { 0.0 };
    [hue(r, g, b, max, d), s, max]
}

/// RGB -> HSV exactly as OpenCV's float `cvtColor` computes it, with
/// `FLT_EPSILON` guards: `s = d / (|v| + ε)`, hue factor `60 / (d + ε)`.
#[inline(always)]
pub fn hsv_from_rgb_opencv(r: f32, g: f32, b: f32) -> [f32; 3] {
    let v = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = v - min;
    let s = d / (v.abs() + f32::EPSILON);
    let k = 60.0 / (d + f32::EPSILON);
    let mut h = if v == r {
        (g - b) * k
    } else if v == g {
        (b - r) * k + 120.0
    } else {
        (r - g) * k + 240.0
    };
    if h < 0.0 {
        h += 360.0;
    }
    [h, s, v]
}

/// HSV (hue degrees) -> RGB.
#[inline(always)]
pub fn rgb_from_hsv(h: f32, s: f32, v: f32) -> [f32; 3] {
    let h = h.rem_euclid(360.0) / 60.0;
    let i = (h.floor() as i32).rem_euclid(6);
    let f = h - h.floor();
    let p = v * (1.0 - s);
    let q = v * (1.0 - s * f);
    let t = v * (1.0 - s * (1.0 - f));
    match i {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    }
}

/// RGB -> HSL: hue degrees, saturation `d / (1 - |2L - 1|)` (0 when
/// undefined), lightness `(max + min)/2`. Returned as `[h, s, l]`.
#[inline(always)]
pub fn hsl_from_rgb(r: f32, g: f32, b: f32) -> [f32; 3] {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    let l = 0.5 * (max + min);
    let denom = if l < 0.5 { max + min } else { 2.0 - max - min };
    let s = if d > 0.0 && denom > 0.0 {
        d / denom
    } else {
        0.0
    };
    [hue(r, g, b, max, d), s, l]
}

/// HSL `[h, s, l]` -> RGB.
#[inline(always)]
pub fn rgb_from_hsl(h: f32, s: f32, l: f32) -> [f32; 3] {
    let c = (1.0 - (2.0 * l - 1.0).abs()) * s;
    let hp = h.rem_euclid(360.0) / 60.0;
    let x = c * (1.0 - ((hp % 2.0) - 1.0).abs());
    let m = l - 0.5 * c;
    let [r, g, b] = match (hp.floor() as i32).rem_euclid(6) {
        0 => [c, x, 0.0],
        1 => [x, c, 0.0],
        2 => [0.0, c, x],
        3 => [0.0, x, c],
        4 => [x, 0.0, c],
        _ => [c, 0.0, x],
    };
    [r + m, g + m, b + m]
}

/// An affine 3x3 colour transform `out = M in + offset`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Affine {
    /// Row-major matrix.
    pub m: [[f32; 3]; 3],
    /// Added after the product.
    pub offset: [f32; 3],
}

impl Affine {
    /// Applies the transform.
    #[inline(always)]
    pub fn apply(&self, v: [f32; 3]) -> [f32; 3] {
        let m = &self.m;
        [
            m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2] + self.offset[0],
            m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2] + self.offset[1],
            m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2] + self.offset[2],
        ]
    }

    /// The inverse transform (in f64, then rounded).
    pub fn inverse(&self) -> Affine {
        let a = nalgebra::Matrix3::from_fn(|i, j| self.m[i][j] as f64);
        let inv = a.try_inverse().unwrap_or_else(nalgebra::Matrix3::identity);
        let o = nalgebra::Vector3::new(
            self.offset[0] as f64,
            self.offset[1] as f64,
            self.offset[2] as f64,
        );
        let off = -(inv * o);
        Affine {
            m: [0, 1, 2].map(|i| [0, 1, 2].map(|j| inv[(i, j)] as f32)),
            offset: [off[0] as f32, off[1] as f32, off[2] as f32],
        }
    }

    /// Output rows reordered (e.g. Y Cb Cr -> Y Cr Cb).
    pub fn reorder(&self, order: [usize; 3]) -> Affine {
        Affine {
            m: order.map(|i| self.m[i]),
            offset: order.map(|i| self.offset[i]),
        }
    }

    /// The product `self ∘ other` (apply `other` first).
    pub fn after(&self, other: &Affine) -> Affine {
        let mut m = [[0.0f32; 3]; 3];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..3).map(|k| self.m[i][k] * other.m[k][j]).sum();
            }
        }
        let o = self.apply(other.offset);
        Affine { m, offset: o }
    }
}

/// The opponent space: `O1 = (R - G)/√2`, `O2 = (R + G - 2B)/√6`,
/// `O3 = (R + G + B)/√3` (orthonormal, signed).
pub const OPPONENT: Affine = Affine {
    m: [
        [FRAC_1_SQRT_2, -FRAC_1_SQRT_2, 0.0],
        [1.0 / SQRT_6, 1.0 / SQRT_6, -2.0 / SQRT_6],
        [1.0 / SQRT_3, 1.0 / SQRT_3, 1.0 / SQRT_3],
    ],
    offset: [0.0; 3],
};

/// Y'CbCr from luma weights `kr`, `kb`: full range (JPEG, offset ½) or
/// studio range (Y' 16..235, Cb/Cr 16..240 of 255, chroma offset 128/255),
/// in [0, 1] units, order Y Cb Cr.
pub fn ycbcr(kr: f32, kb: f32, studio: bool) -> Affine {
    let kg = 1.0 - kr - kb;
    let (ys, cs, y0, c0) = if studio {
        (219.0 / 255.0, 224.0 / 255.0, 16.0 / 255.0, 128.0 / 255.0)
    } else {
        (1.0, 1.0, 0.0, 0.5)
    };
    let cb = [-0.5 * kr / (1.0 - kb), -0.5 * kg / (1.0 - kb), 0.5];
    let cr = [0.5, -0.5 * kg / (1.0 - kr), -0.5 * kb / (1.0 - kr)];
    Affine {
        m: [
            [kr * ys, kg * ys, kb * ys],
            cb.map(|v| v * cs),
            cr.map(|v| v * cs),
        ],
        offset: [y0, c0, c0],
    }
}

/// OpenCV's YCrCb (BT.601 full range) with its rounded constants
/// `Cr = 0.713 (R - Y) + ½`, `Cb = 0.564 (B - Y) + ½`, in the order Y Cb Cr.
pub fn ycbcr_opencv() -> Affine {
    let [kr, kg, kb] = crate::standards::BT601;
    Affine {
        m: [
            [kr, kg, kb],
            [-0.564 * kr, -0.564 * kg, 0.564 * (1.0 - kb)],
            [0.713 * (1.0 - kr), -0.713 * kg, -0.713 * kb],
        ],
        offset: [0.0, 0.5, 0.5],
    }
}

/// scikit-image's `rgb2ycbcr`: studio range on the 0..255 scale (Y 16..235,
/// Cb/Cr 16..240) as floats, order Y Cb Cr.
pub const YCBCR_SKIMAGE: Affine = Affine {
    m: [
        [65.481, 128.553, 24.966],
        [-37.797, -74.203, 112.0],
        [112.0, -93.786, -18.214],
    ],
    offset: [16.0, 128.0, 128.0],
};

/// Linear RGB -> CIE XYZ with the sRGB primaries and a D65 white
/// (IEC 61966-2-1 matrix, as OpenCV and scikit-image use it).
pub const XYZ_FROM_RGB: Affine = Affine {
    m: [
        [0.412453, 0.357580, 0.180423],
        [0.212671, 0.715160, 0.072169],
        [0.019334, 0.119193, 0.950227],
    ],
    offset: [0.0; 3],
};

/// A reference white (X, Y, Z).
pub type White = [f32; 3];

/// D65, 2-degree observer (CIE 15; scikit-image's value).
pub const D65: White = [0.95047, 1.0, 1.08883];

/// D65 as OpenCV's Lab conversion uses it.
pub const D65_OPENCV: White = [0.950456, 1.0, 1.088754];

/// The constants of the L*a*b* companding: the exact CIE ones
/// (`ε = 216/24389`, `κ = 24389/27`), or the rounded ones OpenCV and
/// scikit-image use (`ε = 0.008856`, slope 7.787).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LabConstants {
    /// Threshold on `t = X/Xn`.
    pub epsilon: f32,
    /// Slope of the linear part: `f = slope t + 16/116`.
    pub slope: f32,
}

/// The exact CIE constants.
pub const LAB_EXACT: LabConstants = LabConstants {
    epsilon: 216.0 / 24389.0,
    slope: 24389.0 / 27.0 / 116.0,
};

/// The rounded constants of OpenCV and scikit-image.
pub const LAB_ROUNDED: LabConstants = LabConstants {
    epsilon: 0.008856,
    slope: 7.787,
};

#[inline(always)]
fn lab_f(t: f32, k: &LabConstants) -> f32 {
    if t > k.epsilon {
        t.cbrt()
    } else {
        k.slope * t + 16.0 / 116.0
    }
}

#[inline(always)]
fn lab_f_inv(f: f32, k: &LabConstants) -> f32 {
    let t3 = f * f * f;
    if t3 > k.epsilon {
        t3
    } else {
        (f - 16.0 / 116.0) / k.slope
    }
}

/// XYZ -> CIE L*a*b* (L in [0, 100]).
#[inline(always)]
pub fn lab_from_xyz(xyz: [f32; 3], white: &White, k: &LabConstants) -> [f32; 3] {
    let fx = lab_f(xyz[0] / white[0], k);
    let fy = lab_f(xyz[1] / white[1], k);
    let fz = lab_f(xyz[2] / white[2], k);
    // L from the same companding (116 f(Y) - 16), as both libraries compute it.
    [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
}

/// CIE L*a*b* -> XYZ.
#[inline(always)]
pub fn xyz_from_lab(lab: [f32; 3], white: &White, k: &LabConstants) -> [f32; 3] {
    let fy = (lab[0] + 16.0) / 116.0;
    let fx = fy + lab[1] / 500.0;
    let fz = fy - lab[2] / 200.0;
    [
        lab_f_inv(fx, k) * white[0],
        lab_f_inv(fy, k) * white[1],
        lab_f_inv(fz, k) * white[2],
    ]
}

/// Chromaticity `(R, G, B) / (R + G + B)`; (1/3, 1/3, 1/3) where the sum is 0.
#[inline(always)]
pub fn normalised_rgb(r: f32, g: f32, b: f32) -> [f32; 3] {
    let s = r + g + b;
    if s != 0.0 && s.is_finite() {
        [r / s, g / s, b / s]
    } else {
        [1.0 / 3.0; 3]
    }
}

pub use crate::standards::{linear_to_srgb as srgb_encode, srgb_to_linear as srgb_decode};

/// `w · v`.
#[inline(always)]
fn dot(w: [f32; 3], v: [f32; 3]) -> f32 {
    w[0] * v[0] + w[1] * v[1] + w[2] * v[2]
}

/// Grey conversions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Grey {
    /// `(max + min) / 2`.
    Lightness,
    /// `(R + G + B) / 3`.
    Average,
    /// `0.21 R + 0.72 G + 0.07 B`.
    Luminosity,
    /// ITU-R BT.601: `0.299 R + 0.587 G + 0.114 B` (OpenCV's `RGB2GRAY`).
    Bt601,
    /// ITU-R BT.709: `0.2126 R + 0.7152 G + 0.0722 B`.
    Bt709,
}

impl Grey {
    /// Every variant, for contact sheets.
    pub const ALL: [Grey; 5] = [
        Grey::Lightness,
        Grey::Average,
        Grey::Luminosity,
        Grey::Bt601,
        Grey::Bt709,
    ];

    /// Name.
    pub fn name(self) -> &'static str {
        match self {
            Grey::Lightness => "grey-lightness",
            Grey::Average => "grey-average",
            Grey::Luminosity => "grey-luminosity",
            Grey::Bt601 => "grey-bt601",
            Grey::Bt709 => "grey-bt709",
        }
    }

    /// The grey value.
    #[inline(always)]
    pub fn apply(self, r: f32, g: f32, b: f32) -> f32 {
        match self {
            Grey::Lightness => 0.5 * (r.max(g).max(b) + r.min(g).min(b)),
            Grey::Average => (r + g + b) / 3.0,
            Grey::Luminosity => 0.21 * r + 0.72 * g + 0.07 * b,
            Grey::Bt601 => dot(crate::standards::BT601, [r, g, b]),
            Grey::Bt709 => dot(crate::standards::BT709, [r, g, b]),
        }
    }
}

// ---- The per-pixel reference path of every conversion --------------------

/// The hue's wrap of an integer form with hue factor `scale` and maximum
/// `top`: OpenCV's 8-bit hue (H / 2) wraps at 180, the others at `top + 1`.
pub(crate) fn hue_period(scale: f32, top: f32) -> f32 {
    if scale == 0.5 { 180.0 } else { top + 1.0 }
}

pub(crate) type PixelFn = Box<dyn Fn([f32; 3]) -> [f32; 3] + Send + Sync>;

/// Integer output: the type's maximum, then per-channel scale and offset.
pub(crate) type IntegerOut = (f32, ([f32; 3], [f32; 3]));

/// The per-pixel path of [`super::convert`], for every input and space.
pub(crate) fn convert(image: ImageView<'_>, conv: &Conversion) -> Result<Image> {
    let scale = image
        .top()
        .and_then(|t| conv.integer_scale(t).map(|s| (t, s)));
    if let Space::Grey(kind) = conv.space {
        return Ok(drive_grey(image, conv.order, kind, scale));
    }
    // 8-bit samples sRGB-decoded by a table of the 256 values (the same
    // values: the decode is a function of the sample alone).
    let decode8 = matches!(image, ImageView::U8(_)) && decodes_input(conv);
    let f = forward(conv, decode8)?;
    let hue = matches!(conv.space, Space::Hsv | Space::Hsl);
    Ok(drive(image, conv.order, 3, &f, scale, hue, decode8))
}

/// Whether the forward conversion begins with the sRGB decode of each sample.
fn decodes_input(conv: &Conversion) -> bool {
    match conv.space {
        Space::LinearRgb => true,
        Space::Xyz | Space::Lab => conv.encoding() == Encoding::Srgb,
        _ => false,
    }
}

/// RGB in [0, 1] (RGB order) -> the float representation (hue in degrees
/// for the default and OpenCV presets). With `decoded`, the input has been
/// sRGB-decoded already where the conversion starts with the decode
/// ([`decodes_input`]).
fn forward(conv: &Conversion, decoded: bool) -> Result<PixelFn> {
    let preset = conv.preset;
    let decode = conv.encoding() == Encoding::Srgb && !decoded;
    let white = conv.white();
    let lk = conv.lab_constants();
    let hue_scale = if preset == Preset::Skimage {
        1.0 / 360.0
    } else {
        1.0
    };
    Ok(match conv.space {
        Space::Hsv if preset == Preset::OpenCv => {
            Box::new(|[r, g, b]| hsv_from_rgb_opencv(r, g, b))
        }
        Space::Hsv => Box::new(move |[r, g, b]| {
            let [h, s, v] = hsv_from_rgb(r, g, b);
            [h * hue_scale, s, v]
        }),
        Space::Hsl => {
            let hls = preset == Preset::OpenCv;
            Box::new(move |[r, g, b]| {
                let [h, s, l] = hsl_from_rgb(r, g, b);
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
        Space::Opponent => Box::new(|v| OPPONENT.apply(v)),
        Space::NormalisedRgb => Box::new(|[r, g, b]| normalised_rgb(r, g, b)),
        Space::Grey(kind) => Box::new(move |[r, g, b]| [kind.apply(r, g, b), 0.0, 0.0]),
        Space::LinearRgb if decoded => Box::new(|v| v),
        Space::LinearRgb => Box::new(|v| v.map(srgb_decode)),
        Space::Srgb => Box::new(|v| v.map(srgb_encode)),
        Space::Xyz => Box::new(move |v| {
            let v = if decode { v.map(srgb_decode) } else { v };
            XYZ_FROM_RGB.apply(v)
        }),
        Space::Lab => Box::new(move |v| {
            let v = if decode { v.map(srgb_decode) } else { v };
            lab_from_xyz(XYZ_FROM_RGB.apply(v), &white, &lk)
        }),
    })
}

/// The float representation -> RGB in [0, 1] (RGB order).
pub(crate) fn inverse(conv: &Conversion) -> Result<PixelFn> {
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
        Space::Hsv => Box::new(move |[h, s, v]| rgb_from_hsv(h * hue_scale, s, v)),
        Space::Hsl => {
            let hls = preset == Preset::OpenCv;
            Box::new(move |[h, a, b]| {
                if hls {
                    rgb_from_hsl(h, b, a)
                } else {
                    rgb_from_hsl(h * hue_scale, a, b)
                }
            })
        }
        Space::YCbCr { .. } => {
            let a = conv.ycbcr_affine()?.inverse();
            Box::new(move |v| a.apply(v))
        }
        Space::Opponent => Box::new(|v| OPPONENT.inverse().apply(v)),
        Space::LinearRgb => Box::new(|v| v.map(srgb_encode)),
        Space::Srgb => Box::new(|v| v.map(srgb_decode)),
        Space::Xyz => {
            let m = XYZ_FROM_RGB.inverse();
            Box::new(move |v| {
                let rgb = m.apply(v);
                if encode { rgb.map(srgb_encode) } else { rgb }
            })
        }
        Space::Lab => {
            let m = XYZ_FROM_RGB.inverse();
            Box::new(move |v| {
                let rgb = m.apply(xyz_from_lab(v, &white, &lk));
                if encode { rgb.map(srgb_encode) } else { rgb }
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
/// `t` with per-channel factors) or as float. Each output sample is made
/// in one step, straight into the output's type: a row of contiguous
/// input is read as a slice (other layouts element by element). With
/// `decode8`, 8-bit samples are read sRGB-decoded (`f` then starts
/// after the decode).
pub(crate) fn drive(
    image: ImageView<'_>,
    order: Order,
    out_c: usize,
    f: &PixelFn,
    scale: Option<IntegerOut>,
    hue: bool,
    decode8: bool,
) -> Image {
    let bgr = order == Order::Bgr;
    let lut = if decode8 {
        unit8().map(srgb_decode)
    } else {
        unit8()
    };
    let Some((t, (s, off))) = scale else {
        let write = |v: [f32; 3], o: &mut [f32]| o.copy_from_slice(&f(v)[..out_c]);
        return Image::F32(match image {
            ImageView::U8(a) => rows(a, |x| lut[usize::from(x)], bgr, out_c, write),
            ImageView::U16(a) => rows(a, |x| x as f32 / 65535.0, bgr, out_c, write),
            ImageView::F32(a) => rows(a, |x| x, bgr, out_c, write),
        });
    };
    // Hue wraps around (the circle), the rest saturates.
    let period = hue_period(s[0], t);
    let enc = move |x: f32, k: usize| -> f32 {
        let v = round_half_away(x * s[k] + off[k]);
        if k == 0 && hue {
            v.rem_euclid(period)
        } else {
            v.clamp(0.0, t)
        }
    };
    // `as` saturates (and makes NaN 0), as the values are already in range.
    let encode = |v: [f32; 3], o: &mut [f32]| {
        let y = f(v);
        for k in 0..out_c {
            o[k] = enc(y[k], k);
        }
    };
    macro_rules! integer {
        ($ty:ty, $variant:ident) => {{
            let write = |v: [f32; 3], o: &mut [$ty]| {
                let mut q = [0.0f32; 3];
                encode(v, &mut q[..out_c]);
                for k in 0..out_c {
                    o[k] = q[k] as $ty;
                }
            };
            Image::$variant(match image {
                ImageView::U8(a) => rows(a, |x| lut[usize::from(x)], bgr, out_c, write),
                ImageView::U16(a) => rows(a, |x| x as f32 / 65535.0, bgr, out_c, write),
                ImageView::F32(a) => rows(a, |x| x, bgr, out_c, write),
            })
        }};
    }
    if t == 255.0 {
        integer!(u8, U8)
    } else {
        integer!(u16, U16)
    }
}

/// [`drive`] for the grey conversions, with the grey formula known at
/// compile time (through [`PixelFn`] the per-pixel call cost more than the
/// arithmetic): the same values.
pub(crate) fn drive_grey(
    image: ImageView<'_>,
    order: Order,
    kind: Grey,
    scale: Option<IntegerOut>,
) -> Image {
    macro_rules! with {
        ($k:expr) => {
            grey_as(image, order, |[r, g, b]: [f32; 3]| $k.apply(r, g, b), scale)
        };
    }
    match kind {
        Grey::Lightness => with!(Grey::Lightness),
        Grey::Average => with!(Grey::Average),
        Grey::Luminosity => with!(Grey::Luminosity),
        Grey::Bt601 => with!(Grey::Bt601),
        Grey::Bt709 => with!(Grey::Bt709),
    }
}

fn grey_as(
    image: ImageView<'_>,
    order: Order,
    grey: impl Fn([f32; 3]) -> f32 + Sync,
    scale: Option<IntegerOut>,
) -> Image {
    let bgr = order == Order::Bgr;
    let lut = unit8();
    macro_rules! each_input {
        ($write:expr) => {
            match image {
                ImageView::U8(a) => rows(a, |x| lut[usize::from(x)], bgr, 1, $write),
                ImageView::U16(a) => rows(a, |x| x as f32 / 65535.0, bgr, 1, $write),
                ImageView::F32(a) => rows(a, |x| x, bgr, 1, $write),
            }
        };
    }
    let Some((t, (s, off))) = scale else {
        return Image::F32(each_input!(|v, o: &mut [f32]| o[0] = grey(v)));
    };
    // As `drive`'s encoding of channel 0 (grey has no hue).
    let (s0, off0) = (s[0], off[0]);
    let enc = move |x: f32| round_half_away(x * s0 + off0).clamp(0.0, t);
    if t == 255.0 {
        Image::U8(each_input!(|v, o: &mut [u8]| o[0] = enc(grey(v)) as u8))
    } else {
        Image::U16(each_input!(|v, o: &mut [u16]| o[0] = enc(grey(v)) as u16))
    }
}

/// `x.round()` (half away from zero) without the C library's `roundf`,
/// which the baseline x86-64 target calls out of line (no SSE4.1 `roundss`):
/// truncation by a conversion to `i32`, then the half step. The same value
/// for every `x`, except that it may give +0 where `roundf` gives -0 (the
/// callers convert to integers).
#[inline(always)]
pub(crate) fn round_half_away(x: f32) -> f32 {
    // Above 2^23 every float is an integer (and NaN, inf stay as they are).
    if !(x.abs() < 8_388_608.0) {
        return x;
    }
    let t = x as i32 as f32;
    let d = x - t;
    // Without branches: on random data they are mispredicted half the time.
    t + f32::from(u8::from(d >= 0.5)) - f32::from(u8::from(d <= -0.5))
}

/// `v as f32 / 255.0` of every 8-bit value: the scalar path's division,
/// looked up (three divisions a pixel cost more than the conversion).
fn unit8() -> [f32; 256] {
    std::array::from_fn(|v| v as f32 / 255.0)
}

/// The per-pixel loop of [`drive`]: `write(rgb, out_pixel)` for every
/// pixel of `image`, its samples made [0, 1] floats by `unit` (channels
/// reversed for BGR), rows in parallel.
fn rows<T, O>(
    image: ndarray::ArrayView3<'_, T>,
    unit: impl Fn(T) -> f32 + Sync,
    bgr: bool,
    out_c: usize,
    write: impl Fn([f32; 3], &mut [O]) + Sync,
) -> Array3<O>
where
    T: Copy + Sync,
    O: Copy + Default + Send + Sync,
{
    let (h, w, _) = image.dim();
    let mut out = Array3::<O>::default((h, w, out_c));
    let read = |p: [T; 3]| {
        let mut v = p.map(&unit);
        if bgr {
            v.swap(0, 2);
        }
        v
    };
    out.axis_iter_mut(Axis(0))
        .into_par_iter()
        .enumerate()
        .for_each(|(r, mut row)| {
            let src = image.index_axis(Axis(0), r);
            match (src.as_slice(), row.as_slice_mut()) {
                (Some(src), Some(dst)) => {
                    for (p, o) in src.chunks_exact(3).zip(dst.chunks_exact_mut(out_c)) {
                        write(read([p[0], p[1], p[2]]), o);
                    }
                }
                _ => {
                    let mut o = [O::default(); 3];
                    for c in 0..w {
                        write(
                            read([src[[c, 0]], src[[c, 1]], src[[c, 2]]]),
                            &mut o[..out_c],
                        );
                        for k in 0..out_c {
                            row[[c, k]] = o[k];
                        }
                    }
                }
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The decode of 8-bit samples by table gives the values the float
    /// path gives for `v / 255` (every 8-bit value in each channel).
    #[test]
    fn decoded_8bit_samples_are_the_float_path_values() {
        let a8 = Array3::from_shape_fn((1, 256 * 3, 3), |(_, i, c)| {
            [i % 256, (i * 7 + 3) % 256, (i * 101 + 5) % 256][c] as u8
        });
        let af = a8.mapv(|v| v as f32 / 255.0);
        for (space, encoding) in [
            ("linear-rgb", None),
            ("xyz", Some(Encoding::Srgb)),
            ("lab", Some(Encoding::Srgb)),
            ("lab", None),
        ] {
            let conv = Conversion {
                space: space.parse().unwrap_or_else(|e| panic!("{space}: {e}")),
                preset: Preset::Default,
                order: Order::Bgr,
                encoding,
            };
            assert!(decodes_input(&conv) == (encoding.is_some() || space == "linear-rgb"));
            let by_table =
                convert(ImageView::U8(a8.view()), &conv).unwrap_or_else(|e| panic!("{e}"));
            let by_formula =
                convert(ImageView::F32(af.view()), &conv).unwrap_or_else(|e| panic!("{e}"));
            let (Image::F32(x), Image::F32(y)) = (by_table, by_formula) else {
                panic!("{space}: float outputs expected")
            };
            assert!(
                x.iter().zip(&y).all(|(a, b)| a.to_bits() == b.to_bits()),
                "{space}"
            );
        }
    }

    #[test]
    fn round_half_away_is_round() {
        let mut x = -70_000.0f32;
        while x < 70_000.0 {
            for v in [
                x,
                x + 0.5,
                x - 0.5,
                x + 0.499_999_97,
                x.next_up(),
                x.next_down(),
            ] {
                let (a, b) = (round_half_away(v), v.round());
                assert!(a == b, "{v}: {a} vs {b}");
            }
            x += 0.25;
        }
        for v in [
            f32::MAX,
            -f32::MAX,
            8_388_607.5,
            -8_388_607.5,
            1e-40,
            0.499_999_97,
            -0.5,
        ] {
            assert_eq!(round_half_away(v), v.round(), "{v}");
        }
        assert!(round_half_away(f32::NAN).is_nan());
        assert_eq!(round_half_away(f32::INFINITY), f32::INFINITY);
        assert_eq!(round_half_away(f32::NEG_INFINITY), f32::NEG_INFINITY);
    }

    #[test]
    fn hsv_and_hsl_round_trip_and_edges() {
        for &(r, g, b) in &[
            (0.2, 0.5, 0.9),
            (1.0, 0.0, 0.0),
            (0.3, 0.3, 0.3),
            (0.0, 0.0, 0.0),
            (1.0, 1.0, 1.0),
            (0.9, 0.1, 0.5),
        ] {
            let h = hsv_from_rgb(r, g, b);
            let back = rgb_from_hsv(h[0], h[1], h[2]);
            let l = hsl_from_rgb(r, g, b);
            let back2 = rgb_from_hsl(l[0], l[1], l[2]);
            for (a, z) in [r, g, b]
                .iter()
                .zip(back.iter().chain(back2.iter()).take(3))
            {
                assert!((a - z).abs() < 1e-6, "{r} {g} {b} -> {h:?} -> {back:?}");
            }
            for (a, z) in [r, g, b].iter().zip(back2.iter()) {
                assert!(
                    (a - z).abs() < 1e-6,
                    "hsl {r} {g} {b} -> {l:?} -> {back2:?}"
                );
            }
        }
        assert_eq!(hsv_from_rgb(0.4, 0.4, 0.4), [0.0, 0.0, 0.4]);
        assert_eq!(hsv_from_rgb(0.0, 0.0, 0.0), [0.0, 0.0, 0.0]);
        assert!(hsv_from_rgb(-0.5, 2.0, 0.1).iter().all(|v| v.is_finite()));
        assert!(hsl_from_rgb(-0.5, 2.0, 0.1).iter().all(|v| v.is_finite()));
        assert_eq!(normalised_rgb(0.0, 0.0, 0.0), [1.0 / 3.0; 3]);
    }

    #[test]
    fn affine_inverses() {
        for a in [
            OPPONENT,
            ycbcr(0.299, 0.114, false),
            ycbcr(0.2126, 0.0722, true),
            XYZ_FROM_RGB,
            YCBCR_SKIMAGE,
        ] {
            let v = [0.3, 0.6, 0.2];
            let back = a.inverse().apply(a.apply(v));
            for c in 0..3 {
                assert!((back[c] - v[c]).abs() < 1e-5);
            }
        }
        // JPEG full range: white is (1, ½, ½), black (0, ½, ½).
        let y = ycbcr(0.299, 0.114, false);
        let w = y.apply([1.0, 1.0, 1.0]);
        assert!(
            (w[0] - 1.0).abs() < 1e-6 && (w[1] - 0.5).abs() < 1e-6 && (w[2] - 0.5).abs() < 1e-6
        );
        let lab = lab_from_xyz(XYZ_FROM_RGB.apply([1.0, 1.0, 1.0]), &D65, &LAB_EXACT);
        assert!(
            (lab[0] - 100.0).abs() < 1e-2 && lab[1].abs() < 0.1 && lab[2].abs() < 0.1,
            "{lab:?}"
        );
        let x = xyz_from_lab(
            lab_from_xyz([0.2, 0.3, 0.4], &D65, &LAB_EXACT),
            &D65,
            &LAB_EXACT,
        );
        assert!((x[0] - 0.2).abs() < 1e-6 && (x[2] - 0.4).abs() < 1e-6);
        assert!((srgb_encode(srgb_decode(0.7)) - 0.7).abs() < 1e-6);
        assert!((srgb_decode(-0.5) + srgb_decode(0.5)).abs() < 1e-7);
    }
}
