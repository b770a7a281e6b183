//! 16-bit PNG decoding of a real stack: the image crate's decoder (the png
//! crate, what photoform reads with) against zune-png, one image and the
//! whole stack in parallel, on the DiLiGenT ball (96 RGB 16-bit PNGs of
//! 612x512). `cargo bench --bench decode` (needs `../shared/data`, or
//! `PHOTOFORM_DATA`).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rayon::prelude::*;
use std::path::PathBuf;

fn files() -> Option<Vec<Vec<u8>>> {
    let root = std::env::var_os("PHOTOFORM_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"));
    let dir = root.join("diligent/ballPNG");
    let mut names: Vec<PathBuf> = std::fs::read_dir(&dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|x| x == "png")
                && p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with('0'))
        })
        .collect();
    names.sort();
    Some(names.iter().filter_map(|p| std::fs::read(p).ok()).collect())
}

fn with_image(bytes: &[u8]) -> usize {
    let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
        .map(|i| i.into_rgb16().into_raw().len());
    img.unwrap_or(0)
}

fn with_zune(bytes: &[u8]) -> usize {
    let mut d = zune_png::PngDecoder::new(bytes);
    match d.decode() {
        Ok(zune_core::result::DecodingResult::U16(v)) => v.len(),
        Ok(zune_core::result::DecodingResult::U8(v)) => v.len(),
        _ => 0,
    }
}

fn bench(c: &mut Criterion) {
    let Some(files) = files() else {
        eprintln!("decode bench: ../shared/data/diligent/ballPNG not found; skipped");
        return;
    };
    if files.is_empty() {
        eprintln!("decode bench: no PNG files found; skipped");
        return;
    }
    assert_eq!(
        with_image(&files[0]),
        with_zune(&files[0]),
        "the decoders disagree on the size"
    );
    let mut g = c.benchmark_group("png16/ball");
    g.sample_size(10);
    g.throughput(Throughput::Bytes((612 * 512 * 6) as u64));
    g.bench_function("one image: image (png crate)", |b| {
        b.iter(|| with_image(&files[0]))
    });
    g.bench_function("one image: zune-png", |b| b.iter(|| with_zune(&files[0])));
    g.throughput(Throughput::Bytes((612 * 512 * 6 * files.len()) as u64));
    g.bench_function("96 images in parallel: image (png crate)", |b| {
        b.iter(|| files.par_iter().map(|f| with_image(f)).sum::<usize>())
    });
    g.bench_function("96 images in parallel: zune-png", |b| {
        b.iter(|| files.par_iter().map(|f| with_zune(f)).sum::<usize>())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
