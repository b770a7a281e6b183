//! Known-answer tests of the robust and non-Lambertian solvers on rendered
//! scenes with specular highlights and cast shadows.

#![allow(clippy::unwrap_used)]

#[path = "common/mod.rs"]
mod common;

use photoform::photometric::{
    ColourMode, Lights, Method, NormalMap, RenderOptions, Robust, Scene, Shape, SolveOptions,
    angular_error, error_stats, render, ring_lights, solve,
};

fn lights() -> Lights {
    // Two rings and the frontal light: 33 lights, as dense as a small capture.
    let mut dirs: Vec<[f64; 3]> = ring_lights(16, 30.0, true).unwrap().directions().to_vec();
    dirs.extend_from_slice(ring_lights(16, 60.0, false).unwrap().directions());
    Lights::new(&dirs).unwrap()
}

fn scene(specular: f32, shininess: f32, cast_shadows: bool) -> Scene {
    render(
        &lights(),
        &RenderOptions {
            height: 96,
            width: 96,
            shape: Shape::Bumps,
            cast_shadows,
            specular,
            shininess,
            bits: Some(16),
            ..Default::default()
        },
    )
    .unwrap()
}

/// The robust and non-Lambertian methods.
const ROBUST: [Method; 7] = [
    Method::Trimmed,
    Method::Cauchy,
    Method::L1,
    Method::Huber,
    Method::Tukey,
    Method::LowRank,
    Method::Lobes,
];

/// The methods that rank each pixel's observations (trimming, and the
/// IRLS methods started from it).
const RANKED: [Method; 5] = [
    Method::Trimmed,
    Method::Cauchy,
    Method::L1,
    Method::Huber,
    Method::Tukey,
];

fn run(scene: &Scene, method: Method) -> (NormalMap, f64) {
    run_with(
        scene,
        &SolveOptions {
            method,
            ..Default::default()
        },
    )
}

/// Solves inside the scene's mask; returns the result and its mean error.
fn run_with(scene: &Scene, opts: &SolveOptions) -> (NormalMap, f64) {
    let out = solve(
        scene.images.view(),
        &scene.lights,
        Some(scene.mask.view()),
        opts,
    )
    .unwrap();
    let mean = common::mean_error(&scene.normals, &out.normals, &scene.mask);
    (out, mean)
}

#[test]
fn every_robust_method_beats_least_squares_on_highlights_and_cast_shadows() {
    let scene = scene(1.0, 80.0, true);
    let (_, ls) = run(&scene, Method::LeastSquares);
    assert!(ls > 3.0, "the scene is too easy for least squares: {ls}");
    let mut report = format!("least-squares {ls:.3}");
    for method in ROBUST {
        let (out, e) = run(&scene, method);
        report += &format!(", {method} {e:.3}");
        assert_eq!(out.pixels_unsolved, 0, "{method}");
        // The stated margin: at least 40 % below the least-squares error
        // (30 % for low-rank, which wants more lights than these 33: see
        // low_rank_recovers_a_lambertian_stack_with_shadows_and_highlights).
        let margin = if method == Method::LowRank { 0.7 } else { 0.6 };
        assert!(
            e < margin * ls,
            "{method}: {e} vs least squares {ls} ({report})"
        );
    }
    eprintln!("{report}");
}

#[test]
fn robust_methods_are_exact_on_lambertian_pixels_without_shadows() {
    let mut dirs: Vec<[f64; 3]> = ring_lights(12, 60.0, true).unwrap().directions().to_vec();
    dirs.extend_from_slice(ring_lights(12, 75.0, false).unwrap().directions());
    let scene = render(
        &Lights::new(&dirs).unwrap(),
        &RenderOptions {
            height: 64,
            width: 64,
            shape: Shape::Sphere { radius: 0.6 },
            ..Default::default()
        },
    )
    .unwrap();
    // The pixels every light reaches.
    let lit = ndarray::Zip::from(&scene.mask)
        .and(
            &scene
                .images
                .map_axis(ndarray::Axis(0), |v| v.iter().all(|x| *x > 0.0))
                .index_axis(ndarray::Axis(2), 0),
        )
        .map_collect(|&m, &l| m && l);
    assert!(lit.iter().filter(|&&v| v).count() > 500);
    for method in RANKED.into_iter().chain([Method::Lobes]) {
        let (out, _) = run(&scene, method);
        let e = angular_error(out.normals.view(), scene.normals.view(), Some(lit.view())).unwrap();
        let s = error_stats(e.iter()).unwrap();
        let a = out.albedo.index_axis(ndarray::Axis(2), 0);
        let worst = ndarray::Zip::from(&a).and(&lit).fold(0.0f32, |m, &v, &l| {
            if l { m.max((v - 0.8).abs()) } else { m }
        });
        assert!(s.max < 0.05, "{method}: max {} deg", s.max);
        assert!(worst < 1e-3, "{method}: albedo off by {worst}");
    }
}

#[test]
fn lobes_follows_a_broad_specular_lobe_the_lambertian_methods_cannot() {
    // A broad lobe on every lit observation: no trimming removes it.
    let scene = scene(0.5, 8.0, false);
    let (_, trimmed) = run(&scene, Method::Trimmed);
    let (_, lobes) = run(&scene, Method::Lobes);
    assert!(lobes < 0.5 * trimmed, "lobes {lobes} vs trimmed {trimmed}");
}

#[test]
fn per_channel_albedo_uses_the_robust_weights() {
    let lights = lights();
    let rho = [0.7f32, 0.4, 0.2];
    let scene = render(
        &lights,
        &RenderOptions {
            height: 48,
            width: 48,
            shape: Shape::Sphere { radius: 0.7 },
            albedo: photoform::photometric::Albedo::Rgb(rho),
            specular: 0.8,
            shininess: 60.0,
            ..Default::default()
        },
    )
    .unwrap();
    for method in ROBUST {
        if method == Method::L1 {
            continue;
        }
        let opts = SolveOptions {
            method,
            colour: ColourMode::PerChannel,
            ..Default::default()
        };
        let (out, _) = run_with(&scene, &opts);
        for c in 0..3 {
            let vals: Vec<f32> = ndarray::Zip::from(&out.albedo.index_axis(ndarray::Axis(2), c))
                .and(&out.mask)
                .fold(Vec::new(), |mut v, &a, &m| {
                    if m {
                        v.push(a);
                    }
                    v
                });
            let mut sorted = vals.clone();
            sorted.sort_by(f32::total_cmp);
            let median = sorted[sorted.len() / 2];
            assert!(
                (median - rho[c]).abs() < 0.03 * rho[c] + 0.005,
                "{method} channel {c}: {median} vs {}",
                rho[c]
            );
        }
    }
}

#[test]
fn robust_parameters_are_checked_before_any_work() {
    let scene = scene(0.0, 1.0, false);
    let bad = SolveOptions {
        method: Method::Trimmed,
        robust: Robust {
            trim_dark: 0.6,
            trim_bright: 0.5,
            ..Default::default()
        },
        ..Default::default()
    };
    let e = solve(scene.images.view(), &scene.lights, None, &bad).unwrap_err();
    assert!(e.to_string().contains("trim_bright"), "{e}");
    for lobe_bright in [1.0, -0.1, f32::NAN, 0.85] {
        let bad = SolveOptions {
            method: Method::Lobes,
            robust: Robust {
                lobe_bright,
                ..Default::default()
            },
            ..Default::default()
        };
        let e = solve(scene.images.view(), &scene.lights, None, &bad).unwrap_err();
        assert!(e.to_string().contains("lobe_bright"), "{lobe_bright}: {e}");
    }
    let bad = SolveOptions {
        clip: Some(0.0),
        ..Default::default()
    };
    let e = solve(scene.images.view(), &scene.lights, None, &bad).unwrap_err();
    assert!(e.to_string().contains("clip"), "{e}");
}

#[test]
fn the_grey_clip_caps_the_observations() {
    // Intensities above the clip are solved as if they were at the clip.
    let scene = scene(0.0, 1.0, false);
    let doubled = scene.images.mapv(|v| 2.0 * v);
    let opts = SolveOptions {
        clip: Some(1.0),
        ..Default::default()
    };
    let clipped = doubled.mapv(|v| v.min(1.0));
    let a = solve(
        doubled.view(),
        &scene.lights,
        Some(scene.mask.view()),
        &opts,
    )
    .unwrap();
    let b = solve(
        clipped.view(),
        &scene.lights,
        Some(scene.mask.view()),
        &SolveOptions::default(),
    )
    .unwrap();
    let diff = ndarray::Zip::from(&a.normals)
        .and(&b.normals)
        .fold(0.0f32, |m, &x, &y| {
            if x.is_finite() {
                m.max((x - y).abs())
            } else {
                m
            }
        });
    assert!(diff < 1e-5, "{diff}");
}

#[test]
fn low_rank_recovers_a_lambertian_stack_with_shadows_and_highlights() {
    // Wu et al.'s setting: many lights (97), attached shadows missing, sharp
    // highlights sparse.
    let mut dirs: Vec<[f64; 3]> = ring_lights(48, 45.0, true).unwrap().directions().to_vec();
    dirs.extend_from_slice(ring_lights(48, 70.0, false).unwrap().directions());
    let lights = Lights::new(&dirs).unwrap();
    let scene = |specular: f32| {
        render(
            &lights,
            &RenderOptions {
                height: 64,
                width: 64,
                shape: Shape::Sphere { radius: 0.8 },
                specular,
                shininess: 200.0,
                ..Default::default()
            },
        )
        .unwrap()
    };
    let (_, lambertian) = run(&scene(0.0), Method::LowRank);
    let shiny = scene(1.0);
    let (_, ls) = run(&shiny, Method::LeastSquares);
    let (out, lr) = run(&shiny, Method::LowRank);
    eprintln!("low-rank: Lambertian {lambertian:.3}, shiny {lr:.3} (least squares {ls:.3})");
    assert!(lambertian < 1.0, "{lambertian}");
    assert!(lr < 0.6 * ls, "{lr} vs {ls}");
    assert_eq!(out.pixels_unsolved, 0);
}

#[test]
fn lobes_profile_learns_a_shared_diffuse_falloff() {
    // A Lambertian scene whose diffuse falls off towards grazing light
    // faster than the cosine (as a smooth dielectric's does, Fresnel
    // transmission): i = ρ s h(s), h(s) = 0.6 + 0.4 s, the same on every
    // pixel. A Lambertian fit tilts the normals outwards; lobes' per-pixel
    // falloff term takes part of it, the shared profile more.
    let base = scene(0.0, 1.0, false);
    let mut scene = base.clone();
    let l = scene.lights.directions().to_vec();
    for ((k, r, c, _), v) in scene.images.indexed_iter_mut() {
        let n = [
            base.normals[[r, c, 0]] as f64,
            base.normals[[r, c, 1]] as f64,
            base.normals[[r, c, 2]] as f64,
        ];
        if !base.mask[[r, c]] {
            continue;
        }
        let s = (n[0] * l[k][0] + n[1] * l[k][1] + n[2] * l[k][2]).max(0.0);
        *v = (base.albedo[[r, c, 0]] as f64 * s * (0.6 + 0.4 * s)) as f32;
    }
    let with = |profile: usize| {
        run_with(
            &scene,
            &SolveOptions {
                method: Method::Lobes,
                robust: Robust {
                    lobe_profile: profile,
                    ..Default::default()
                },
                ..Default::default()
            },
        )
    };
    let (_, ls) = run(&scene, Method::LeastSquares);
    let (_, plain) = with(0);
    let (out, profiled) = with(2);
    eprintln!("least squares {ls:.3}, lobes {plain:.3}, with the profile {profiled:.3}");
    assert!(ls > 1.0, "the falloff should bias least squares: {ls}");
    assert!(
        profiled < 0.5 * plain && profiled < 0.2,
        "profile {profiled} vs per-pixel falloff {plain} (least squares {ls})"
    );
    assert_eq!(out.pixels_unsolved, 0);
    // The profile falls towards grazing light (the per-pixel falloff term
    // takes part of the shape, so it is not the rendered h itself)...
    let h = out.diffuse_profile.clone().unwrap();
    assert_eq!(h.len(), 9);
    assert!(h[0] < 0.9 && h[0] < h[4] && h[8] == 1.0, "{h:?}");
    assert!(with(0).0.diffuse_profile.is_none());
    // ... and on the Lambertian scene it stays the cosine's, h = 1.
    let (flat, _) = run_with(
        &base,
        &SolveOptions {
            method: Method::Lobes,
            robust: Robust {
                lobe_profile: 2,
                ..Default::default()
            },
            ..Default::default()
        },
    );
    let hf = flat.diffuse_profile.unwrap();
    assert!(hf.iter().all(|v| (v - 1.0).abs() < 0.03), "{hf:?}");
    // Deterministic whatever the thread count (the profile's sums are
    // integers): one thread gives the same bits.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let (one, _) = pool.install(|| with(2));
    assert_eq!(one.normals, out.normals);
    assert_eq!(one.albedo, out.albedo);
}

#[test]
fn values_a_method_does_not_use_do_not_reach_its_fit() {
    // A non-finite value where a method does not look (-NaN sorts with the
    // zeros, which no method uses; +inf as a pixel's brightest, which
    // `trimmed` cuts) gives exactly the answer a finite value there gives.
    let scene = scene(0.6, 40.0, true);
    let (n, h, w, c) = scene.images.dim();
    let solve_on = |images: &ndarray::Array4<f32>, method: Method| {
        solve(
            images.view(),
            &scene.lights,
            Some(scene.mask.view()),
            &SolveOptions {
                method,
                ..Default::default()
            },
        )
        .unwrap()
    };
    let same = |a: &NormalMap, b: &NormalMap, what: &str| {
        assert_eq!(a.pixels_solved, b.pixels_solved, "{what}");
        assert_eq!(a.lights_used, b.lights_used, "{what}");
        let bits = |m: &NormalMap| m.normals.mapv(f32::to_bits);
        assert_eq!(bits(a), bits(b), "{what}");
    };
    let with_first = |v: f32| {
        let mut s = scene.images.clone();
        s.slice_mut(ndarray::s![0, .., .., ..]).fill(v);
        s
    };
    let (zero, nan) = (with_first(0.0), with_first(-f32::NAN));
    for method in RANKED {
        let a = solve_on(&zero, method);
        assert!(a.pixels_solved > 1000, "{method:?}");
        same(&a, &solve_on(&nan, method), &format!("{method:?}, -NaN"));
    }
    let (mut big, mut inf) = (scene.images.clone(), scene.images.clone());
    for y in 0..h {
        for x in 0..w {
            // `trimmed` cuts the brightest of five or more non-zero values.
            let lit = (0..n).filter(|&k| scene.images[[k, y, x, 0]] > 0.0).count();
            if lit < 5 {
                continue;
            }
            let k = (0..n)
                .max_by(|&a, &b| scene.images[[a, y, x, 0]].total_cmp(&scene.images[[b, y, x, 0]]))
                .unwrap();
            for ch in 0..c {
                big[[k, y, x, ch]] = 1e6;
                inf[[k, y, x, ch]] = f32::INFINITY;
            }
        }
    }
    same(
        &solve_on(&big, Method::Trimmed),
        &solve_on(&inf, Method::Trimmed),
        "trimmed, +inf",
    );
}
