//! Known-answer tests on rendered scenes: the solve gives back the normals
//! it was rendered with, gradients integrate back to the surface, analytic
//! surfaces are integrable.

#![allow(clippy::unwrap_used)]

#[path = "common/mod.rs"]
mod common;

use ndarray::{Array2, Zip};
use photoform::integrate::{
    IntegrateOptions, Integration, depth_from_gradients, gradients_from_normals, integrability,
};
use photoform::photometric::{
    Albedo, Lights, Method, RenderOptions, Scene, Shape, SolveOptions, angular_error, error_stats,
    render, ring_lights, solve,
};

fn solve_with(scene: &Scene, method: Method) -> photoform::photometric::NormalMap {
    let opts = SolveOptions {
        method,
        ..Default::default()
    };
    solve(
        scene.images.view(),
        &scene.lights,
        Some(scene.mask.view()),
        &opts,
    )
    .unwrap()
}

fn mean_error(scene: &Scene, normals: &ndarray::Array3<f32>, mask: &Array2<bool>) -> f64 {
    common::mean_error(&scene.normals, normals, mask)
}

#[test]
fn sphere_without_shadows_least_squares_within_0_01_deg() {
    let lights = ring_lights(8, 55.0, true).unwrap();
    let scene = render(
        &lights,
        &RenderOptions {
            height: 160,
            width: 160,
            ..Default::default()
        },
    )
    .unwrap();
    // The pixels every light reaches: no attached shadow.
    let mut lit = scene.mask.clone();
    for img in scene.images.outer_iter() {
        Zip::from(&mut lit)
            .and(img.index_axis(ndarray::Axis(2), 0))
            .for_each(|m, &v| *m &= v > 0.0);
    }
    let count = lit.iter().filter(|&&v| v).count();
    assert!(count > 5_000, "{count} fully lit pixels");
    let out = solve_with(&scene, Method::LeastSquares);
    let err = mean_error(&scene, &out.normals, &lit);
    assert!(err < 0.01, "least squares {err} deg");
    // Albedo too.
    let max_albedo_err = Zip::from(&out.albedo.index_axis(ndarray::Axis(2), 0))
        .and(&lit)
        .fold(
            0.0f32,
            |m, &a, &l| if l { m.max((a - 0.8).abs()) } else { m },
        );
    assert!(max_albedo_err < 1e-4, "{max_albedo_err}");
}

#[test]
fn attached_shadows_threshold_within_0_1_deg_where_least_squares_is_not() {
    let lights = ring_lights(12, 35.0, true).unwrap();
    let scene = render(
        &lights,
        &RenderOptions {
            height: 160,
            width: 160,
            ..Default::default()
        },
    )
    .unwrap();
    let thr = solve_with(&scene, Method::Threshold);
    let ls = solve_with(&scene, Method::LeastSquares);
    let st = solve_with(&scene, Method::ShadowTrick);
    // Compare on the pixels threshold solved (>= 3 lights lit): almost the whole disc.
    let solved = thr.mask.clone();
    assert!(thr.pixels_solved as f64 > 0.97 * scene.mask.iter().filter(|&&m| m).count() as f64);
    let e_thr = mean_error(&scene, &thr.normals, &solved);
    let e_ls = mean_error(&scene, &ls.normals, &solved);
    let e_st = mean_error(&scene, &st.normals, &solved);
    assert!(e_thr < 0.1, "threshold {e_thr}");
    assert!(e_st < 0.1, "shadow trick {e_st}");
    assert!(
        e_ls > 1.0,
        "least squares {e_ls} should suffer from the shadows"
    );
}

#[test]
fn quantised_noisy_render_stays_close() {
    let lights = ring_lights(12, 45.0, true).unwrap();
    let opts = RenderOptions {
        height: 128,
        width: 128,
        bits: Some(16),
        noise: 0.002,
        albedo: Albedo::Checker {
            cell: 16,
            a: 0.9,
            b: 0.4,
        },
        ..Default::default()
    };
    let scene = render(&lights, &opts).unwrap();
    // Noise lifts shadowed pixels above 0: a threshold of 5 sigma drops them.
    let o = SolveOptions {
        method: Method::Threshold,
        shadow_threshold: 0.01,
        ..Default::default()
    };
    let thr = solve(
        scene.images.view(),
        &scene.lights,
        Some(scene.mask.view()),
        &o,
    )
    .unwrap();
    let e = angular_error(
        thr.normals.view(),
        scene.normals.view(),
        Some(thr.mask.view()),
    )
    .unwrap();
    let stats = error_stats(e.iter()).unwrap();
    assert!(stats.median < 0.5 && stats.mean < 1.0, "{stats:?}");
    // 8-bit quantisation without noise.
    let scene = render(
        &lights,
        &RenderOptions {
            bits: Some(8),
            noise: 0.0,
            ..opts
        },
    )
    .unwrap();
    let thr = solve_with(&scene, Method::Threshold);
    let err = mean_error(&scene, &thr.normals, &thr.mask);
    assert!(err < 1.0, "{err}");
}

fn rms_after_offset(z: &Array2<f32>, truth: &Array2<f32>, mask: &Array2<bool>) -> f64 {
    let pairs: Vec<(f64, f64)> =
        Zip::from(z)
            .and(truth)
            .and(mask)
            .fold(Vec::new(), |mut v, &a, &b, &m| {
                if m && a.is_finite() && b.is_finite() {
                    v.push((a as f64, b as f64));
                }
                v
            });
    common::rms_after_offset(&pairs)
}

#[test]
fn smooth_surface_normals_integrate_back() {
    let lights = ring_lights(12, 45.0, true).unwrap();
    let scene = render(
        &lights,
        &RenderOptions {
            height: 128,
            width: 128,
            shape: Shape::Bumps,
            ..Default::default()
        },
    )
    .unwrap();
    let zmax = scene.depth.iter().fold(0.0f32, |a, &b| a.max(b.abs()));
    // From the true normals and from the solved ones.
    let out = solve_with(&scene, Method::Threshold);
    for (name, normals) in [("truth", &scene.normals), ("solved", &out.normals)] {
        let g = gradients_from_normals(normals.view(), None).unwrap();
        for method in Integration::ALL {
            let z = depth_from_gradients(
                &g,
                None,
                &IntegrateOptions {
                    method,
                    ..Default::default()
                },
            )
            .unwrap();
            let rms = rms_after_offset(&z, &scene.depth, &scene.mask);
            // Bumps of ~15 px height: within 0.05 px, but periodic
            // Frankot-Chellappa, which bends where the surface meets the border.
            let tol = if method == Integration::FrankotChellappa {
                0.5
            } else {
                0.05
            };
            assert!(
                rms < tol,
                "{name} {method}: RMS {rms} px (height range {zmax})"
            );
        }
    }
}

#[test]
fn analytic_surface_has_zero_integrability_error() {
    let lights = ring_lights(6, 45.0, true).unwrap();
    let scene = render(
        &lights,
        &RenderOptions {
            height: 128,
            width: 128,
            shape: Shape::Bumps,
            ..Default::default()
        },
    )
    .unwrap();
    let g = gradients_from_normals(scene.normals.view(), None).unwrap();
    let res = integrability(&g, 0.005).unwrap();
    assert_eq!(res.outliers, 0);
    let max = res.se.iter().fold(0.0f32, |a, &b| a.max(b));
    assert!(max < 1e-4, "max SE {max}");
    // A sphere's disc is integrable too, except right at the limb.
    let sphere = render(
        &lights,
        &RenderOptions {
            height: 128,
            width: 128,
            ..Default::default()
        },
    )
    .unwrap();
    let g = gradients_from_normals(sphere.normals.view(), Some(sphere.mask.view())).unwrap();
    let res = integrability(&g, 0.005).unwrap();
    let inner = Zip::indexed(&res.se).fold(0.0f32, |m, (r, c), &v| {
        let (x, y) = (c as f32 - 63.5, r as f32 - 63.5);
        if (x * x + y * y).sqrt() < 0.7 * 51.2 {
            m.max(v)
        } else {
            m
        }
    });
    assert!(inner < 1e-6, "inner SE {inner}");
}

#[test]
fn light_intensities_are_divided_out() {
    let dirs: Vec<[f64; 3]> = ring_lights(8, 50.0, true).unwrap().directions().to_vec();
    let e: Vec<Vec<f64>> = (0..dirs.len())
        .map(|k| vec![0.5 + 0.2 * k as f64, 1.0, 2.0 - 0.1 * k as f64])
        .collect();
    let lights = Lights::new(&dirs).unwrap().with_intensities(&e).unwrap();
    let opts = RenderOptions {
        height: 96,
        width: 96,
        albedo: Albedo::Rgb([0.7, 0.5, 0.3]),
        ..Default::default()
    };
    let scene = render(&lights, &opts).unwrap();
    for colour in [
        photoform::photometric::ColourMode::Grey,
        photoform::photometric::ColourMode::PerChannel,
    ] {
        let o = SolveOptions {
            method: Method::Threshold,
            colour,
            ..Default::default()
        };
        let out = solve(scene.images.view(), &lights, Some(scene.mask.view()), &o).unwrap();
        assert!(mean_error(&scene, &out.normals, &out.mask) < 0.01);
        if colour == photoform::photometric::ColourMode::PerChannel {
            let (r, c) = (48, 48);
            for (ch, want) in [0.7f32, 0.5, 0.3].iter().enumerate() {
                assert!((out.albedo[[r, c, ch]] - want).abs() < 1e-4);
            }
        }
    }
}
