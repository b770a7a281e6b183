//! Criterion benches of the normal solve at DiLiGenT size (512x612, 96 lights).

#![allow(clippy::unwrap_used)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use photoform::integrate::{
    IntegrateOptions, depth_from_gradients, gradients_from_normals, integrability,
};
use photoform::photometric::{
    Method, RenderOptions, Shape, SolveOptions, render, ring_lights, solve,
};
use std::hint::black_box;

fn scene(h: usize, w: usize, n: usize) -> photoform::photometric::Scene {
    let lights = ring_lights(n - 1, 50.0, true).unwrap();
    let opts = RenderOptions {
        height: h,
        width: w,
        shape: Shape::Bumps,
        ..Default::default()
    };
    render(&lights, &opts).unwrap()
}

fn bench_solve(c: &mut Criterion) {
    let (h, w, n) = (512, 612, 96);
    let s = scene(h, w, n);
    let mut g = c.benchmark_group("solve/512x612x96");
    g.throughput(Throughput::Elements((h * w) as u64));
    g.sample_size(20);
    for method in Method::ALL {
        let opts = SolveOptions {
            method,
            ..Default::default()
        };
        g.bench_function(method.name(), |b| {
            b.iter(|| solve(black_box(s.images.view()), &s.lights, None, &opts).unwrap())
        });
    }
    g.finish();
}

fn bench_integrability(c: &mut Criterion) {
    let (h, w) = (512, 612);
    let s = scene(h, w, 8);
    let mut g = c.benchmark_group("integrability/512x612");
    g.throughput(Throughput::Elements((h * w) as u64));
    g.bench_function("gradients+se", |b| {
        b.iter(|| {
            let gr = gradients_from_normals(black_box(s.normals.view()), None).unwrap();
            integrability(&gr, 0.005).unwrap()
        })
    });
    let gr = gradients_from_normals(s.normals.view(), None).unwrap();
    g.bench_function("path-average", |b| {
        b.iter(|| depth_from_gradients(black_box(&gr), None, &IntegrateOptions::default()).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench_solve, bench_integrability);
criterion_main!(benches);
