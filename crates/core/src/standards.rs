//! The constants and curves of the standards photoform follows, in one
//! place: the luma weights of ITU-R BT.601 and BT.709 and the sRGB transfer
//! function of IEC 61966-2-1. Every module (colour spaces, the readers, the
//! photometric grey, the constancy correction) uses these.

/// BT.601 luma weights of R, G, B (OpenCV's `RGB2GRAY`, the grey of the
/// photometric solve).
pub const BT601: [f32; 3] = [0.299, 0.587, 0.114];

/// BT.709 luma weights of R, G, B (the luminance of linear sRGB).
pub const BT709: [f32; 3] = [0.2126, 0.7152, 0.0722];

/// The sRGB transfer function's inverse: encoded `v` to linear light,
/// extended to negative values by symmetry (`f(-v) = -f(v)`).
#[inline(always)]
pub fn srgb_to_linear(v: f32) -> f32 {
    let a = v.abs();
    let l = if a <= 0.04045 {
        a / 12.92
    } else {
        ((a + 0.055) / 1.055).powf(2.4)
    };
    l.copysign(v)
}

/// Linear light to sRGB-encoded, the inverse of [`srgb_to_linear`] (also
/// odd-symmetric).
#[inline(always)]
pub fn linear_to_srgb(v: f32) -> f32 {
    let a = v.abs();
    let e = if a <= 0.003_130_8 {
        a * 12.92
    } else {
        1.055 * a.powf(1.0 / 2.4) - 0.055
    };
    e.copysign(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transfer_round_trips_and_is_odd() {
        for i in 0..=100 {
            let v = i as f32 / 100.0;
            assert!((linear_to_srgb(srgb_to_linear(v)) - v).abs() < 1e-5);
            assert_eq!(srgb_to_linear(-v), -srgb_to_linear(v));
        }
        assert!((srgb_to_linear(0.5) - 0.214_041).abs() < 1e-5);
        assert!((BT601.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!((BT709.iter().sum::<f32>() - 1.0).abs() < 1e-6);
    }
}
