//! Every SIMD path against the scalar reference: bit-identical floats,
//! 8-bit within one level at rounding ties, every preset, order, length
//! and alignment.

#![allow(clippy::unwrap_used)]

use super::*;
use crate::colour::{Encoding, Image};

/// The scalar path, bypassing the fast one.
fn slow(image: ImageView<'_>, conv: &Conversion) -> Image {
    crate::colour::scalar::convert(image, conv).unwrap()
}

fn lattice(step: usize) -> (Array3<u8>, Array3<f32>) {
    // An 8-bit colour lattice plus greys, blacks and an odd tail.
    let k = 255 / step + 1;
    let n = k * k * k;
    let extra = [0u8, 255, 128, 7, 7, 7, 255];
    let a8 = Array3::from_shape_fn((1, n + extra.len(), 3), |(_, i, c)| {
        if i >= n {
            extra[i - n]
        } else {
            ((i / [1, k, k * k][c] % k) * step).min(255) as u8
        }
    });
    let mut af = a8.mapv(|v| v as f32 / 255.0);
    af[[0, 5, 0]] = -0.25;
    af[[0, 6, 2]] = 1.5;
    (a8, af)
}

fn conversions() -> Vec<Conversion> {
    let mut v = Vec::new();
    for space in ["hsv", "hsl", "ycbcr", "ycbcr-709", "opponent"] {
        for preset in [Preset::Default, Preset::OpenCv, Preset::Skimage] {
            for order in [Order::Rgb, Order::Bgr] {
                v.push(Conversion {
                    space: space.parse().unwrap(),
                    preset,
                    order,
                    encoding: None,
                });
            }
        }
    }
    v
}

fn run(
    image: &ImageView<'_>,
    conv: &Conversion,
    f: fn(&ImageView<'_>, &Conversion, &Kernel, bool, usize, usize) -> Option<Image>,
) -> Option<Image> {
    let kernel = kernel_for(conv).unwrap().unwrap();
    let (h, w, _) = image.dim();
    f(image, conv, &kernel, conv.order == Order::Bgr, h, w)
}

#[test]
fn portable_path_equals_the_scalar_path() {
    let (a8, af) = lattice(12);
    for conv in conversions() {
        let f = ImageView::F32(af.view());
        if let Some(out) = run(&f, &conv, portable::portable) {
            assert_eq!(out, slow(f, &conv), "{conv:?} f32");
        }
        let u = ImageView::U8(a8.view());
        if let Some(out) = run(&u, &conv, portable::portable) {
            assert_eq!(out, slow(u, &conv), "{conv:?} u8");
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[test]
fn avx2_path_agrees_with_the_scalar_path() {
    if !avx2::available() {
        eprintln!("skipping: no AVX2 here");
        return;
    }
    simd_agrees(Level::Avx2, "AVX2");
}

#[cfg(target_arch = "x86_64")]
#[test]
fn avx512_path_agrees_with_the_scalar_path() {
    if !avx512::available() {
        eprintln!("skipping: no AVX-512 here");
        return;
    }
    simd_agrees(Level::Avx512, "AVX-512");
}

/// Every XYZ / L*a*b* kernel this processor can run (AVX2, and AVX-512
/// where present), each called directly on the whole of `image` (which
/// `convert` would send to the best one only), with its name.
#[cfg(target_arch = "x86_64")]
fn lab_kernels(image: &Array3<f32>, conv: &Conversion) -> Vec<(&'static str, Vec<f32>)> {
    use std::mem::MaybeUninit;
    let src = image.as_slice().unwrap();
    let kernel = lab_kernel(conv).unwrap();
    let bgr = conv.order == Order::Bgr;
    let mut out = Vec::new();
    for level in ["AVX2", "AVX-512"] {
        let mut dst = vec![MaybeUninit::<f32>::uninit(); src.len()];
        if level == "AVX2" && avx2::available() {
            // SAFETY: `avx2::available()` was checked.
            unsafe { avx2::task_lab(src, &mut dst, &kernel, bgr) }
        } else if level == "AVX-512" && avx512::available() {
            // SAFETY: `avx512::available()` was checked.
            unsafe { avx512::task_lab(src, &mut dst, &kernel, bgr, false) }
        } else {
            continue;
        }
        // SAFETY: the kernels write every element of `dst`.
        out.push((
            level,
            dst.into_iter()
                .map(|v| unsafe { v.assume_init() })
                .collect(),
        ));
    }
    out
}

/// The vector XYZ / L*a*b* kernels against the scalar formulas, every
/// preset, encoding and order, on a lattice with out-of-range values.
#[cfg(target_arch = "x86_64")]
#[test]
fn lab_path_is_within_1e5_of_the_scalar_path() {
    if !(avx512::available() || avx2::available()) {
        eprintln!("skipping: neither AVX-512 nor AVX2 here");
        return;
    }
    let (_, f) = lattice(5);
    let mut f = f;
    // Negative, above-one and tiny values.
    for (i, v) in f.iter_mut().enumerate().step_by(97) {
        *v = [-0.3, 1.7, 1e-6, -1e-6, 0.0404, 0.0405][i % 6];
    }
    for space in ["xyz", "lab"] {
        for preset in [Preset::Default, Preset::OpenCv, Preset::Skimage] {
            for encoding in [None, Some(Encoding::Linear), Some(Encoding::Srgb)] {
                for order in [Order::Rgb, Order::Bgr] {
                    let conv = Conversion {
                        space: space.parse().unwrap(),
                        preset,
                        order,
                        encoding,
                    };
                    let Image::F32(want) = slow(ImageView::F32(f.view()), &conv) else {
                        panic!("{conv:?}: no float output")
                    };
                    for (level, fast) in lab_kernels(&f, &conv) {
                        let mut worst = 0.0f32;
                        for (x, y) in fast.iter().zip(want.iter()) {
                            // Relative to the channel's scale (L: 100, XYZ: 1).
                            let scale = if space == "lab" { 100.0 } else { 1.0 };
                            let e = (x - y).abs() / y.abs().max(scale);
                            assert!(e.is_finite(), "{level} {conv:?}: {x} vs {y}");
                            worst = worst.max(e);
                        }
                        assert!(worst < 1e-5, "{level} {conv:?}: worst {worst}");
                        eprintln!("{level} {space} {preset:?} {encoding:?}: worst {worst:.2e}");
                    }
                }
            }
        }
    }
}

/// The vector XYZ / L*a*b* path on NaN, the infinities and values whose
/// powers overflow: the scalar path's NaN and infinities, lane for lane
/// (the AVX2 kernel turned NaN and +inf into 2^127-sized numbers once),
/// every kernel this processor can run.
#[cfg(target_arch = "x86_64")]
#[test]
fn lab_path_keeps_nan_infinity_and_overflow() {
    if !(avx512::available() || avx2::available()) {
        eprintln!("skipping: neither AVX-512 nor AVX2 here");
        return;
    }
    let special = [
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        1e30,
        -1e30,
        3e38,
        f32::MAX,
        2e16,
        // Decoded into the last binade below overflow, 2^127..2^128.
        1e16,
        -5e15,
        0.5,
        0.0,
    ];
    // Every pair of specials in two channels, the third 0.5, every order.
    let mut px = Vec::new();
    for a in special {
        for b in special {
            px.extend([a, b, 0.5, 0.5, a, b, b, 0.5, a]);
        }
    }
    let n = px.len() / 3;
    let f = ndarray::Array3::from_shape_vec((1, n, 3), px).unwrap();
    for space in ["xyz", "lab"] {
        for preset in [Preset::Default, Preset::OpenCv, Preset::Skimage] {
            for encoding in [None, Some(Encoding::Srgb)] {
                let conv = Conversion {
                    space: space.parse().unwrap(),
                    preset,
                    order: Order::Rgb,
                    encoding,
                };
                let Image::F32(want) = slow(ImageView::F32(f.view()), &conv) else {
                    panic!("{conv:?}: no float output")
                };
                for (level, fast) in lab_kernels(&f, &conv) {
                    for (i, (x, y)) in fast.iter().zip(want.iter()).enumerate() {
                        let input = &f.as_slice().unwrap()[3 * (i / 3)..3 * (i / 3) + 3];
                        // Finite values: finite and close (their accuracy is the test
                        // above's; a and b of huge inputs are differences of two roots
                        // near 1e10, and the AVX-512 cube root, through log2 / exp2, is
                        // ~2e-6 relative there).
                        let same = if y.is_finite() {
                            x.is_finite() && (x - y).abs() <= 1e-3 * y.abs().max(100.0)
                        } else {
                            x.is_nan() == y.is_nan() && (y.is_nan() || x == y)
                        };
                        assert!(
                            same,
                            "{level} {conv:?}: pixel {input:?}: {x} vs the scalar {y}"
                        );
                    }
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
fn simd_agrees(at: Level, level: &str) {
    let f = |image: &ImageView<'_>, conv: &Conversion| {
        let kernel = kernel_for(conv).unwrap().unwrap();
        let (h, w, _) = image.dim();
        simd_convert(image, conv, &kernel, conv.order == Order::Bgr, (h, w), at)
    };
    // Every 8-bit colour (2^24 pixels) for the 8-bit kernels; a float
    // lattice of 2^21 pixels (25 MB: the streamed-store path).
    let (a8, _) = lattice(1);
    let (small8, smallf) = lattice(12);
    let (_, bigf) = lattice(2);
    for conv in conversions() {
        // Float: bit-identical.
        for img in [&smallf, &bigf] {
            let f32v = ImageView::F32(img.view());
            assert!(
                f(&f32v, &conv).unwrap() == slow(f32v, &conv),
                "{level} {conv:?} f32, {} pixels",
                img.len() / 3
            );
        }
        let u = ImageView::U8(small8.view());
        let fast = f(&u, &conv);
        if let Some(Image::F32(fast)) = &fast {
            // No 8-bit form: float output, bit-identical (every colour too).
            assert!(
                *fast == slow(u, &conv).to_f32(),
                "{level} {conv:?} u8 -> f32"
            );
            let all = ImageView::U8(a8.view());
            let (Some(Image::F32(x)), Image::F32(y)) = (f(&all, &conv), slow(all, &conv)) else {
                panic!("{conv:?}: float outputs expected")
            };
            assert!(x == y, "{level} {conv:?} u8 -> f32, every colour");
            continue;
        }
        let Some(Image::U8(fast)) = fast else {
            continue;
        };
        // The small lattice in both orders: one level at most.
        let Image::U8(want) = slow(u, &conv) else {
            panic!("{conv:?}: no 8-bit output")
        };
        for (i, (x, y)) in fast.iter().zip(want.iter()).enumerate() {
            let d = (*x as i32 - *y as i32).abs();
            let hue_wrap = i % 3 == 0 && matches!(conv.space, Space::Hsv | Space::Hsl) && d >= 179;
            assert!(
                d <= 1 || hue_wrap,
                "{level} {conv:?}: sample {i}: {x} vs {y}"
            );
        }
        if conv.order == Order::Bgr {
            continue;
        }
        // 8-bit: within one level, and only at rounding ties (the kernels work on
        // exact 0..255 values, the scalar path on v / 255).
        let u = ImageView::U8(a8.view());
        let (Some(Image::U8(fast)), Image::U8(want)) = (f(&u, &conv), slow(u, &conv)) else {
            panic!("{conv:?}: no 8-bit output")
        };
        let mut differ = 0usize;
        for (i, (x, y)) in fast.iter().zip(want.iter()).enumerate() {
            let d = (*x as i32 - *y as i32).abs();
            let hue_wrap = i % 3 == 0 && matches!(conv.space, Space::Hsv | Space::Hsl) && d >= 179;
            assert!(
                d <= 1 || hue_wrap,
                "{level} {conv:?}: sample {i}: {x} vs {y}"
            );
            differ += usize::from(d != 0);
        }
        assert!(
            differ * 100 < fast.len(),
            "{level} {conv:?}: {differ} samples differ"
        );
        eprintln!(
            "{level} {:?} {:?} u8: {differ} of {} samples differ by one level",
            conv.space,
            conv.preset,
            fast.len()
        );
    }
}

/// Equal images, bit for bit (the signs of zeros too), NaN as NaN (which
/// NaN operand's payload an operation keeps is left open by Rust, and the
/// compiler may swap the operands of an addition).
fn same_grey(a: &Image, b: &Image) -> bool {
    match (a, b) {
        (Image::U8(x), Image::U8(y)) => x == y,
        (Image::F32(x), Image::F32(y)) => {
            x.dim() == y.dim()
                && x.iter()
                    .zip(y)
                    .all(|(a, b)| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()))
        }
        _ => false,
    }
}

#[cfg(target_arch = "x86_64")]
#[test]
fn grey_kernel_gives_the_scalar_values() {
    if !avx2::available() {
        eprintln!("skipping: no AVX2 here");
        return;
    }
    // Every 8-bit colour; floats with the lattice, out-of-range values and
    // non-finite ones, an odd tail (not a multiple of the 32-pixel step).
    let (a8, _) = lattice(1);
    let (_, mut af) = lattice(3);
    let odd = [
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        -0.0,
        0.0,
        -3.5,
        1e30,
        -0.0,
    ];
    for (i, v) in odd.iter().enumerate() {
        for c in 0..3 {
            af[[0, 100 + 7 * i + c, c]] = *v;
            af[[0, 300 + 3 * i, c]] = odd[(i + c) % odd.len()];
        }
    }
    // Zeros of every sign pattern (the max / min of ±0 keeps an operand).
    for i in 0..8 {
        for c in 0..3 {
            af[[0, 400 + i, c]] = if i >> c & 1 == 1 { -0.0 } else { 0.0 };
        }
    }
    for kind in Grey::ALL {
        for preset in [Preset::Default, Preset::OpenCv, Preset::Skimage] {
            for order in [Order::Rgb, Order::Bgr] {
                let conv = Conversion {
                    space: Space::Grey(kind),
                    preset,
                    order,
                    encoding: None,
                };
                for image in [ImageView::U8(a8.view()), ImageView::F32(af.view())] {
                    let fast = convert(&image, &conv).unwrap().unwrap();
                    let want = slow(image, &conv);
                    assert!(same_grey(&fast, &want), "{conv:?} {:?}", image.top());
                    // Into a caller's buffer: the same.
                    let (h, w, _) = image.dim();
                    let mut o8 = Array3::<u8>::zeros((h, w, 1));
                    let mut of = Array3::<f32>::zeros((h, w, 1));
                    let mut out = match want {
                        Image::U8(_) => ImageViewMut::U8(o8.view_mut()),
                        _ => ImageViewMut::F32(of.view_mut()),
                    };
                    assert!(convert_into(&image, &conv, &mut out).unwrap());
                    let out = match want {
                        Image::U8(_) => Image::U8(o8),
                        _ => Image::F32(of),
                    };
                    assert!(same_grey(&out, &fast), "{conv:?} {:?} into", image.top());
                }
            }
        }
    }
}

/// The XYZ / L*a*b* kernel on 8-bit input against the scalar path, every
/// 8-bit colour: float outputs within 1e-5 (as on float input), OpenCV's
/// 8-bit L*a*b* within one level and only at rounding ties; into a
/// caller's buffer the same.
#[cfg(target_arch = "x86_64")]
#[test]
fn lab_kernel_on_8bit_input_agrees_with_the_scalar_path() {
    if !avx2::available() {
        eprintln!("skipping: no AVX2 here");
        return;
    }
    let (all, _) = lattice(1);
    let (small, _) = lattice(7);
    for space in ["xyz", "lab"] {
        for preset in [Preset::Default, Preset::OpenCv, Preset::Skimage] {
            for encoding in [None, Some(Encoding::Linear), Some(Encoding::Srgb)] {
                for order in [Order::Rgb, Order::Bgr] {
                    let conv = Conversion {
                        space: space.parse().unwrap(),
                        preset,
                        order,
                        encoding,
                    };
                    // Every colour for the 8-bit output (one order); a smaller
                    // lattice otherwise (the float kernel's own test is finer).
                    let every = order == Order::Rgb && preset == Preset::OpenCv && space == "lab";
                    let image = if every { &all } else { &small };
                    let u = ImageView::U8(image.view());
                    let fast = convert(&u, &conv).unwrap().unwrap();
                    let (h, w, _) = image.dim();
                    match (&fast, slow(u, &conv)) {
                        (Image::F32(x), Image::F32(y)) => {
                            let scale = if space == "lab" { 100.0 } else { 1.0 };
                            let worst = x
                                .iter()
                                .zip(&y)
                                .map(|(a, b)| (a - b).abs() / b.abs().max(scale))
                                .fold(0.0f32, f32::max);
                            assert!(worst < 1e-5, "{conv:?}: worst {worst}");
                            let mut o = Array3::<f32>::zeros((h, w, 3));
                            assert!(
                                convert_into(&u, &conv, &mut ImageViewMut::F32(o.view_mut()))
                                    .unwrap()
                            );
                            assert!(o == *x, "{conv:?}: into");
                        }
                        (Image::U8(x), Image::U8(y)) => {
                            let mut differ = 0usize;
                            for (i, (a, b)) in x.iter().zip(&y).enumerate() {
                                let d = (i32::from(*a) - i32::from(*b)).abs();
                                assert!(d <= 1, "{conv:?}: sample {i}: {a} vs {b}");
                                differ += usize::from(d != 0);
                            }
                            assert!(differ * 1000 < x.len(), "{conv:?}: {differ} samples differ");
                            eprintln!(
                                "{conv:?}: {differ} of {} samples differ by one level",
                                x.len()
                            );
                            let mut o = Array3::<u8>::zeros((h, w, 3));
                            assert!(
                                convert_into(&u, &conv, &mut ImageViewMut::U8(o.view_mut()))
                                    .unwrap()
                            );
                            assert!(o == *x, "{conv:?}: into");
                        }
                        _ => panic!("{conv:?}: output types differ"),
                    }
                }
            }
        }
    }
}

/// The kernels' division-free `v / 255` is the division for every 8-bit value.
#[cfg(target_arch = "x86_64")]
#[test]
fn unit255_is_the_division() {
    if !avx2::available() {
        eprintln!("skipping: no AVX2 here");
        return;
    }
    for v in 0..32 {
        let x: [f32; 8] = std::array::from_fn(|i| (8 * v + i) as f32);
        // SAFETY: `avx2::available()` was checked.
        let q: [f32; 8] = unsafe { avx2_unit255(x) };
        for (a, b) in x.iter().zip(q) {
            assert_eq!((a / 255.0).to_bits(), b.to_bits(), "{a} / 255");
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn avx2_unit255(x: [f32; 8]) -> [f32; 8] {
    bytemuck::cast(avx2::unit255(bytemuck::cast(x)))
}

/// The sRGB decode and encode, and normalised rgb: 8-bit input
/// bit-identical to the scalar path (a table of its values; `v / 255`);
/// float input (normalised rgb: bit-identical) within 1e-6 of the scalar
/// formula relative to max(|value|, 1), with NaN, the infinities and the
/// signs of the scalar path, both orders; into a caller's buffer the same.
#[cfg(target_arch = "x86_64")]
#[test]
fn srgb_transfer_fast_paths_agree_with_the_scalar_path() {
    let (a8, mut af) = lattice(3);
    let odd = [
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        -0.0,
        0.0,
        1e-40,
        -1e-40,
        0.003_130_8,
        0.003_130_9,
        0.040_45,
        0.040_450_1,
        -0.5,
        -2.0,
        1.0,
        7.5,
        1e30,
        -1e30,
        f32::MAX,
    ];
    for (i, v) in af.iter_mut().enumerate().step_by(7) {
        *v = odd[(i / 7) % odd.len()];
    }
    for space in ["linear", "srgb", "normalised-rgb"] {
        for order in [Order::Rgb, Order::Bgr] {
            let conv = Conversion {
                space: space.parse().unwrap(),
                preset: Preset::Default,
                order,
                encoding: None,
            };
            let u = ImageView::U8(a8.view());
            let (Some(Image::F32(fast)), Image::F32(want)) =
                (convert(&u, &conv).unwrap(), slow(u, &conv))
            else {
                panic!("{conv:?}: float outputs expected")
            };
            assert!(
                fast.iter()
                    .zip(&want)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{conv:?} u8"
            );
            if !avx2::available() {
                continue;
            }
            let f = ImageView::F32(af.view());
            let (Some(Image::F32(fast)), Image::F32(want)) =
                (convert(&f, &conv).unwrap(), slow(f, &conv))
            else {
                panic!("{conv:?}: float outputs expected")
            };
            if space == "normalised-rgb" {
                // Bit-identical: true divisions in the scalar order.
                assert!(
                    fast.iter()
                        .zip(&want)
                        .all(|(a, b)| a.to_bits() == b.to_bits()),
                    "{conv:?}"
                );
                continue;
            }
            let mut worst = 0.0f32;
            for (i, (a, b)) in fast.iter().zip(&want).enumerate() {
                if !b.is_finite() || !a.is_finite() {
                    assert!(
                        a.to_bits() == b.to_bits(),
                        "{conv:?}: sample {i}: {a} vs {b}"
                    );
                    continue;
                }
                assert!(
                    a.is_sign_negative() == b.is_sign_negative(),
                    "{conv:?}: sample {i}: {a} vs {b}"
                );
                worst = worst.max((a - b).abs() / b.abs().max(1.0));
            }
            assert!(worst < 1e-6, "{conv:?}: worst {worst}");
            eprintln!("{conv:?}: worst {worst:.2e}");
            let (h, w, _) = af.dim();
            let mut o = Array3::<f32>::zeros((h, w, 3));
            assert!(convert_into(&f, &conv, &mut ImageViewMut::F32(o.view_mut())).unwrap());
            assert!(
                o.iter().zip(&fast).all(|(a, b)| a.to_bits() == b.to_bits()),
                "{conv:?}: into"
            );
        }
    }
}

/// A space by name, and `ycbcr-studio` (no name of its own).
fn space_of(name: &str) -> Space {
    match name {
        "ycbcr-studio" => Space::YCbCr {
            standard: None,
            range: Some(crate::colour::Range::Studio),
        },
        _ => name.parse().unwrap(),
    }
}

/// The kernels' division-free `v / 65535` is the division for every 16-bit
/// value.
#[cfg(target_arch = "x86_64")]
#[test]
fn unit65535_is_the_division() {
    if !avx2::available() {
        eprintln!("skipping: no AVX2 here");
        return;
    }
    let v: Vec<u16> = (0..=u16::MAX).collect();
    let mut q = vec![0.0f32; v.len()];
    // SAFETY: `avx2::available()` was checked.
    unsafe { avx2::task_unit16(&v, level::as_uninit(&mut q)) };
    for (a, b) in v.iter().zip(q) {
        let want = f32::from(*a) / 65535.0;
        assert_eq!(want.to_bits(), b.to_bits(), "{a} / 65535");
    }
}

/// 16-bit RGB: every conversion with a float kernel against the scalar
/// path, in both orders and every preset: integer outputs (HSV, HSL,
/// Y'CbCr, grey, 16 bits) equal, float outputs bit-identical (the sRGB
/// transfer too: a table of the scalar values), except XYZ / L*a*b* (within
/// 1e-5, as for float input); into a caller's buffer the same values, and a
/// buffer of the wrong type refused.
#[cfg(target_arch = "x86_64")]
#[test]
fn u16_path_agrees_with_the_scalar_path() {
    if !avx2::available() {
        eprintln!("skipping: no AVX2 here");
        return;
    }
    // A lattice of 16-bit colours with the extremes, the grey axis, values
    // one step from each other, and an odd tail.
    let levels = [
        0u16, 1, 2, 255, 256, 4095, 21845, 32767, 32768, 43690, 65279, 65533, 65534, 65535,
    ];
    let k = levels.len();
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    // Past two kernel tasks, so the tasks' seams are crossed (grey: 1 channel).
    let n = k * k * k + 2 * TASK + 3001;
    let img = Array3::from_shape_fn((1, n, 3), |(_, i, c)| {
        if i < k * k * k {
            levels[i / [1, k, k * k][c] % k]
        } else {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng >> 48) as u16
        }
    });
    let u = ImageView::U16(img.view());
    let spaces = [
        "hsv",
        "hsl",
        "ycbcr",
        "ycbcr-709",
        "opponent",
        "normalised-rgb",
        "linear",
        "srgb",
        "xyz",
        "lab",
        "ycbcr-studio",
        "grey",
        "grey-lightness",
        "grey-average",
        "grey-luminosity",
        "grey-bt709",
    ];
    let mut checked = 0;
    for space in spaces {
        for preset in [Preset::Default, Preset::OpenCv, Preset::Skimage] {
            for order in [Order::Rgb, Order::Bgr] {
                for encoding in [None, Some(Encoding::Linear), Some(Encoding::Srgb)] {
                    if encoding.is_some() && !matches!(space, "xyz" | "lab") {
                        continue;
                    }
                    let conv = Conversion {
                        space: space_of(space),
                        preset,
                        order,
                        encoding,
                    };
                    let fast = convert(&u, &conv)
                        .unwrap()
                        .unwrap_or_else(|| panic!("{conv:?}: no fast path"));
                    let want = slow(u, &conv);
                    let scale = if space == "lab" { 100.0 } else { 1.0 };
                    let tolerance = match space {
                        "xyz" | "lab" => 1e-5,
                        _ => 0.0,
                    };
                    match (&fast, &want) {
                        (Image::U16(a), Image::U16(b)) => assert_eq!(a, b, "{conv:?}"),
                        (Image::F32(a), Image::F32(b)) if tolerance == 0.0 => {
                            assert_eq!(a.dim(), b.dim(), "{conv:?}");
                            assert!(
                                a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits()),
                                "{conv:?}"
                            );
                        }
                        (Image::F32(a), Image::F32(b)) => {
                            assert_eq!(a.dim(), b.dim(), "{conv:?}");
                            let worst = a
                                .iter()
                                .zip(b)
                                // Relative to the space's scale (L*a*b*: L's 100; XYZ: 1).
                                .map(|(x, y)| {
                                    let e = (x - y).abs() / y.abs().max(scale);
                                    assert!(e.is_finite(), "{conv:?}: {x} vs {y}");
                                    e
                                })
                                .fold(0.0f32, f32::max);
                            assert!(worst <= tolerance, "{conv:?}: worst {worst}");
                        }
                        _ => panic!("{conv:?}: {} against {}", fast.dtype(), want.dim().2),
                    }
                    // Into a caller's buffer: the same values; the other type refused.
                    let (h, w, c) = fast.dim();
                    match &fast {
                        Image::U16(a) => {
                            let mut o = Array3::<u16>::zeros((h, w, c));
                            assert!(
                                convert_into(&u, &conv, &mut ImageViewMut::U16(o.view_mut()))
                                    .unwrap()
                            );
                            assert_eq!(&o, a, "{conv:?}: into");
                            let mut f = Array3::<f32>::zeros((h, w, c));
                            assert!(
                                !convert_into(&u, &conv, &mut ImageViewMut::F32(f.view_mut()))
                                    .unwrap()
                            );
                        }
                        Image::F32(a) => {
                            let mut o = Array3::<f32>::zeros((h, w, c));
                            assert!(
                                convert_into(&u, &conv, &mut ImageViewMut::F32(o.view_mut()))
                                    .unwrap()
                            );
                            assert!(
                                o.iter().zip(a).all(|(x, y)| x.to_bits() == y.to_bits()),
                                "{conv:?}: into"
                            );
                            let mut i = Array3::<u16>::zeros((h, w, c));
                            assert!(
                                !convert_into(&u, &conv, &mut ImageViewMut::U16(i.view_mut()))
                                    .unwrap()
                            );
                        }
                        Image::U8(_) => panic!("{conv:?}: 8-bit output from 16-bit input"),
                    }
                    checked += 1;
                }
            }
        }
    }
    assert!(checked >= 96, "{checked} conversions checked");
}

/// The inverse conversions' fast path against the scalar one, every
/// invertible space with an inverse kernel, preset and order: 8- and
/// 16-bit input (the spaces' integer forms, or `v / top`) to integer RGB
/// equal; float input (forward outputs plus hues outside [0, 360), NaN,
/// infinities, negative and large values, which take the per-pixel
/// formula) bit-identical; but the vector sRGB transfer: the float inverse
/// of `linear` / `srgb` within 1e-6, XYZ / L*a*b* to sRGB within 1e-5 and
/// integer RGB one level apart at rounding ties.
#[cfg(target_arch = "x86_64")]
#[test]
fn inverse_fast_path_agrees_with_the_scalar_path() {
    if !avx2::available() {
        eprintln!("skipping: no AVX2 here");
        return;
    }
    let (a8, af) = lattice(3);
    let a16 = Array3::from_shape_fn((1, 2 * TASK + 77, 3), |(_, i, c)| {
        ((i * 7919 + c * 104_729) % 65536) as u16
    });
    let odd = [
        -30.0f32,
        360.0,
        725.5,
        -0.0,
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        1e30,
        -2.0,
        1.5,
        0.5,
        359.999_97,
    ];
    // `levels`: integer samples may differ by that many levels (at rounding
    // ties of the vector sRGB encode); at most one sample in a thousand may
    // (seen: 9 of 1,908,189 8-bit samples, 133 of 196,839 16-bit; the
    // AVX2 kernel on any processor, so the same counts everywhere).
    let same = |a: &Image, b: &Image, tol: f32, levels: i32| match (a, b) {
        (Image::U8(x), Image::U8(y)) => near_levels(x, y, levels),
        (Image::U16(x), Image::U16(y)) => near_levels(x, y, levels),
        (Image::F32(x), Image::F32(y)) => {
            x.dim() == y.dim()
                && x.iter().zip(y).all(|(p, q)| {
                    p.to_bits() == q.to_bits()
                        || (p.is_nan() && q.is_nan())
                        || (tol > 0.0 && (p - q).abs() <= tol * q.abs().max(1.0))
                })
        }
        _ => false,
    };
    let mut checked = 0;
    for space in [
        "hsv",
        "hsl",
        "ycbcr",
        "ycbcr-709",
        "ycbcr-studio",
        "opponent",
        "linear",
        "srgb",
        "xyz",
        "lab",
    ] {
        for preset in [Preset::Default, Preset::OpenCv, Preset::Skimage] {
            for order in [Order::Rgb, Order::Bgr] {
                for encoding in [None, Some(Encoding::Linear), Some(Encoding::Srgb)] {
                    let lab = matches!(space, "xyz" | "lab");
                    if encoding.is_some() && !lab {
                        continue;
                    }
                    let conv = Conversion {
                        space: space_of(space),
                        preset,
                        order,
                        encoding,
                    };
                    // The vector sRGB transfer: the float inverse of `linear` /
                    // `srgb` within 1e-6, XYZ / L*a*b* to sRGB within 1e-5 (as
                    // forward; 1.2e-6 seen on an XYZ of 1e30).
                    let encodes = lab && conv.encoding() == Encoding::Srgb;
                    let tol = match space {
                        "linear" | "srgb" => 1e-6,
                        _ if encodes => 1e-5,
                        _ => 0.0,
                    };
                    let back = |img: ImageView<'_>| {
                        (
                            convert_back(&img, &conv).unwrap().unwrap_or_else(|| {
                                panic!("{conv:?} {:?}: no fast path", img.dim())
                            }),
                            crate::colour::convert_back_scalar(img, &conv).unwrap(),
                        )
                    };
                    for img in [ImageView::U8(a8.view()), ImageView::U16(a16.view())] {
                        let (fast, want) = back(img);
                        let levels = i32::from(encodes);
                        assert!(same(&fast, &want, 0.0, levels), "{conv:?} {}", want.dtype());
                    }
                    // Float input: the forward conversion's output, with odd values mixed in.
                    let Image::F32(mut f) =
                        crate::colour::convert(ImageView::F32(af.view()), &conv).unwrap()
                    else {
                        panic!("{conv:?}: float forward output expected")
                    };
                    for (i, v) in f.iter_mut().enumerate().step_by(5) {
                        *v = odd[(i / 5) % odd.len()];
                    }
                    let (fast, want) = back(ImageView::F32(f.view()));
                    assert!(same(&fast, &want, tol, 0), "{conv:?} f32");
                    checked += 1;
                }
            }
        }
    }
    // 8 spaces x 3 presets x 2 orders, XYZ and L*a*b* in 3 encodings each.
    assert_eq!(checked, 8 * 6 + 2 * 6 * 3);
}

/// Equal integer images, or (`levels > 0`) no sample more than `levels`
/// apart and at most one in a thousand apart at all.
fn near_levels<T: Copy + Into<i32>>(x: &Array3<T>, y: &Array3<T>, levels: i32) -> bool {
    if x.dim() != y.dim() {
        return false;
    }
    let diff: Vec<i32> = x
        .iter()
        .zip(y)
        .map(|(a, b)| ((*a).into() - (*b).into()).abs())
        .filter(|d| *d > 0)
        .collect();
    diff.iter().all(|d| *d <= levels) && diff.len() * 1000 <= x.len()
}
