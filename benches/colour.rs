//! Criterion benches of the colour conversions at 3840x2160.

#![allow(clippy::unwrap_used)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use ndarray::Array3;
use photoform::colour::{
    Conversion, Encoding, Image, ImageView, Order, Preset, convert, convert_back,
};
use std::hint::black_box;

fn bench_colour(c: &mut Criterion) {
    let (h, w) = (2160, 3840);
    let img8 = Array3::from_shape_fn((h, w, 3), |(r, x, k)| {
        ((r * 7 + x * 13 + k * 101) % 256) as u8
    });
    let img32 = img8.mapv(|v| v as f32 / 255.0);
    let img16 = Array3::from_shape_fn((h, w, 3), |(r, x, k)| {
        ((r * 7919 + x * 104_729 + k * 15_485_863) % 65536) as u16
    });
    let mut g = c.benchmark_group("colour/3840x2160");
    g.throughput(Throughput::Elements((h * w) as u64));
    g.sample_size(20);
    for (space, preset) in [
        ("hsv", Preset::OpenCv),
        ("hsv", Preset::Default),
        ("ycbcr", Preset::OpenCv),
        ("hsl", Preset::OpenCv),
        ("grey-bt601", Preset::Default),
        ("grey-lightness", Preset::Default),
        ("lab", Preset::OpenCv),
        ("linear", Preset::Default),
        ("srgb", Preset::Default),
        ("opponent", Preset::Default),
        ("normalised-rgb", Preset::Default),
        ("hsv", Preset::Skimage),
    ] {
        let conv = Conversion {
            space: space.parse().unwrap(),
            preset,
            order: Order::Rgb,
            encoding: None,
        };
        g.bench_function(format!("{space}-{preset:?}-u8"), |b| {
            b.iter(|| black_box(convert(ImageView::U8(img8.view()), &conv).unwrap()))
        });
        g.bench_function(format!("{space}-{preset:?}-f32"), |b| {
            b.iter(|| black_box(convert(ImageView::F32(img32.view()), &conv).unwrap()))
        });
        g.bench_function(format!("{space}-{preset:?}-u16"), |b| {
            b.iter(|| black_box(convert(ImageView::U16(img16.view()), &conv).unwrap()))
        });
    }
    // L*a*b* and XYZ from sRGB-encoded floats (the decode's power and the
    // cube root: the costly float conversions).
    for space in ["lab", "xyz"] {
        let conv = Conversion {
            space: space.parse().unwrap(),
            preset: Preset::Default,
            order: Order::Rgb,
            encoding: Some(Encoding::Srgb),
        };
        g.bench_function(format!("{space}-srgb-f32"), |b| {
            b.iter(|| black_box(convert(ImageView::F32(img32.view()), &conv).unwrap()))
        });
    }
    // The inverse conversions, from each space's own output.
    for (space, preset) in [
        ("hsv", Preset::OpenCv),
        ("hsl", Preset::OpenCv),
        ("ycbcr", Preset::OpenCv),
        ("opponent", Preset::Default),
        ("lab", Preset::OpenCv),
        ("xyz", Preset::Default),
        ("linear", Preset::Default),
    ] {
        let conv = Conversion {
            space: space.parse().unwrap(),
            preset,
            order: Order::Rgb,
            encoding: None,
        };
        let (a8, a32) = (
            convert(ImageView::U8(img8.view()), &conv).unwrap(),
            convert(ImageView::F32(img32.view()), &conv).unwrap(),
        );
        if let Image::U8(a) = &a8 {
            g.bench_function(format!("back-{space}-{preset:?}-u8"), |b| {
                b.iter(|| black_box(convert_back(ImageView::U8(a.view()), &conv).unwrap()))
            });
        }
        if let Image::F32(a) = &a32 {
            g.bench_function(format!("back-{space}-{preset:?}-f32"), |b| {
                b.iter(|| black_box(convert_back(ImageView::F32(a.view()), &conv).unwrap()))
            });
        }
    }
    // 8-bit samples taken as linear RGB, back to sRGB (the table path).
    let linear = Conversion {
        space: "linear".parse().unwrap(),
        preset: Preset::Default,
        order: Order::Rgb,
        encoding: None,
    };
    g.bench_function("back-linear-Default-u8", |b| {
        b.iter(|| black_box(convert_back(ImageView::U8(img8.view()), &linear).unwrap()))
    });
    // A 4K crop of a larger image (rows of contiguous pixels, the whole not
    // contiguous): the strided path's slabs.
    let big8 = Array3::from_shape_fn((h + 40, w + 60, 3), |(r, x, k)| {
        ((r * 7 + x * 13 + k * 101) % 256) as u8
    });
    let big32 = big8.mapv(|v| v as f32 / 255.0);
    let crop = ndarray::s![20..20 + h, 30..30 + w, ..];
    for (space, preset) in [
        ("grey-bt601", Preset::Default),
        ("hsv", Preset::OpenCv),
        ("ycbcr", Preset::OpenCv),
    ] {
        let conv = Conversion {
            space: space.parse().unwrap(),
            preset,
            order: Order::Rgb,
            encoding: None,
        };
        g.bench_function(format!("{space}-{preset:?}-u8-crop"), |b| {
            b.iter(|| black_box(convert(ImageView::U8(big8.slice(crop)), &conv).unwrap()))
        });
        g.bench_function(format!("{space}-{preset:?}-f32-crop"), |b| {
            b.iter(|| black_box(convert(ImageView::F32(big32.slice(crop)), &conv).unwrap()))
        });
    }
    g.finish();
}

/// FFCC with the built-in model: one 64x64 thumbnail, one 4K frame.
fn bench_ffcc(c: &mut Criterion) {
    use photoform::constancy::{EstimateOptions, ffcc::Model};
    let model = Model::builtin().unwrap();
    let opts = EstimateOptions::default();
    let scene = |h: usize, w: usize| {
        Array3::from_shape_fn((h, w, 3), |(r, x, k)| {
            let t = ((r / 4 * 7 + x / 4 * 13 + k * 101) % 97) as f32 / 97.0;
            [0.3f32, 0.6, 0.4][k] * (0.05 + 0.8 * t)
        })
    };
    let small = scene(64, 64);
    let big = scene(2160, 3840);
    let mut g = c.benchmark_group("constancy/ffcc");
    g.sample_size(20);
    g.bench_function("estimate-64x64", |b| {
        b.iter(|| black_box(model.estimate(small.view(), &opts).unwrap()))
    });
    g.bench_function("estimate-3840x2160", |b| {
        b.iter(|| black_box(model.estimate(big.view(), &opts).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, bench_colour, bench_ffcc);
criterion_main!(benches);
