//! Intrinsic images on synthetic scenes with known truth: LMSE of every
//! decomposition against the trivial baselines, and bad input.

#![allow(clippy::unwrap_used)]

use ndarray::{Array2, Array3, Axis, s};
use photoform::intrinsic::{
    RetinexOptions, compose, dominant_colour, from_photometric_stereo, intrinsic_scene, lmse_score,
    recolour, retinex, weiss,
};
use photoform::photometric::{Lights, Method, SolveOptions};

fn lights() -> Lights {
    Lights::new(&[
        [0.0, 0.0, 1.0],
        [0.5, 0.3, 1.0],
        [-0.4, 0.4, 1.0],
        [0.3, -0.5, 1.0],
        [-0.5, -0.2, 1.0],
        [0.1, 0.6, 1.0],
    ])
    .unwrap()
}

fn grey(a: &Array3<f32>) -> Array3<f32> {
    a.mean_axis(Axis(2)).unwrap().insert_axis(Axis(2))
}

fn score(
    truth_s: &Array2<f32>,
    truth_a: &Array3<f32>,
    est_s: &Array2<f32>,
    est_a: &Array3<f32>,
) -> f64 {
    let ts = truth_s.view().insert_axis(Axis(2));
    let es = est_s.view().insert_axis(Axis(2));
    lmse_score(ts, es, truth_a.view(), est_a.view(), None).unwrap()
}

#[test]
fn decompositions_beat_the_baselines() {
    for noise in [0.0f32, 0.01] {
        decompositions_beat_the_baselines_at(noise);
    }
}

fn decompositions_beat_the_baselines_at(noise: f32) {
    let mut scene = intrinsic_scene(96, 128, 14, &lights(), 0.15, 7).unwrap();
    // Deterministic multiplicative noise of relative size `noise` (uniform).
    let mut state = 12345u32;
    scene.images.mapv_inplace(|v| {
        state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        v * (1.0 + noise * ((state >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0) * 1.732)
    });
    let image = scene.images.index_axis(Axis(0), 1).to_owned();
    let truth_s = scene.shadings.index_axis(Axis(0), 1).to_owned();
    let truth_a = &scene.albedo;
    // Baselines: everything shading (albedo constant), everything albedo.
    let all_shading = score(
        &truth_s,
        truth_a,
        &grey(&image).index_axis(Axis(2), 0).to_owned(),
        &Array3::ones(image.dim()),
    );
    let all_albedo = score(&truth_s, truth_a, &Array2::ones(truth_s.dim()), &image);
    let r = retinex(image.view(), None, &RetinexOptions::default()).unwrap();
    let rs = r.shading.into_dimensionality::<ndarray::Ix2>().unwrap();
    let retinex_score = score(&truth_s, truth_a, &rs, &r.albedo);
    // Weiss on the whole stack, scored on the same image.
    let wd = weiss(scene.images.view(), None, 1e-4).unwrap();
    let ws = wd.shading.into_dimensionality::<ndarray::Ix3>().unwrap();
    let weiss_score = score(
        &truth_s,
        truth_a,
        &ws.index_axis(Axis(0), 1).to_owned(),
        &wd.albedo,
    );
    println!(
        "noise {noise}: LMSE score (0.5 shading + 0.5 albedo): all-shading {all_shading:.2e}, all-albedo {all_albedo:.2e}, retinex {retinex_score:.2e}, weiss {weiss_score:.2e}"
    );
    let best_baseline = all_shading.min(all_albedo);
    assert!(
        retinex_score < 0.1 * best_baseline,
        "{retinex_score} vs {best_baseline}"
    );
    assert!(
        weiss_score < 0.5 * best_baseline,
        "{weiss_score} vs {best_baseline}"
    );
    // The product is the image again (up to the log floor).
    let back = compose(r.albedo.view(), rs.view().insert_axis(Axis(2))).unwrap();
    let err = (&back - &image).iter().fold(0.0f32, |m, v| m.max(v.abs()));
    assert!(err < 1e-4, "{err}");
}

#[test]
fn photometric_stereo_decomposition_is_near_exact() {
    let scene = intrinsic_scene(64, 80, 10, &lights(), 0.0, 3).unwrap();
    let d = from_photometric_stereo(
        scene.images.view(),
        &scene.lights,
        None,
        &SolveOptions {
            method: Method::Threshold,
            ..Default::default()
        },
    )
    .unwrap();
    let sh = d.shading.into_dimensionality::<ndarray::Ix3>().unwrap();
    let mut worst = 0.0f64;
    for i in 0..scene.lights.len() {
        let sc = score(
            &scene.shadings.index_axis(Axis(0), i).to_owned(),
            &scene.albedo,
            &sh.index_axis(Axis(0), i).to_owned(),
            &d.albedo,
        );
        worst = worst.max(sc);
    }
    println!(
        "photometric-stereo decomposition: worst LMSE score over {} images {worst:.2e}",
        scene.lights.len()
    );
    assert!(worst < 1e-4, "{worst}");
}

#[test]
fn recolour_finds_and_replaces_the_material() {
    let scene = intrinsic_scene(40, 50, 1, &lights(), 0.1, 11).unwrap();
    let mut albedo = scene.albedo.clone();
    albedo.slice_mut(s![..5, .., ..]).fill(0.0); // background
    let truth = [
        scene.albedo[[20, 20, 0]],
        scene.albedo[[20, 20, 1]],
        scene.albedo[[20, 20, 2]],
    ];
    let c = dominant_colour(albedo.view(), None).unwrap();
    for k in 0..3 {
        assert!((c[k] - truth[k]).abs() < 1e-6, "{c:?} {truth:?}");
    }
    // Pixels that are not finite (an EXR may hold them) are no colour:
    // infinity quantises to 255 and NaN to 0, the lattice levels of a
    // material at 1 and 0, so they would join its mean.
    let mut holes = Array3::<f32>::zeros((10, 10, 3));
    holes.slice_mut(s![.., .., 0]).fill(1.0);
    holes.slice_mut(s![.., .., 1]).fill(0.5);
    holes[[2, 3, 0]] = f32::INFINITY;
    holes[[4, 5, 2]] = f32::NAN;
    assert_eq!(
        dominant_colour(holes.view(), None).unwrap(),
        [1.0, 0.5, 0.0]
    );
    let (green, old) = recolour(albedo.view(), None, [0.0, 1.0, 0.0]).unwrap();
    assert_eq!(old, c);
    assert_eq!(green[[20, 20, 0]], 0.0);
    assert_eq!(green[[20, 20, 1]], 1.0);
    assert_eq!(green[[2, 2, 1]], 0.0); // background untouched
}

#[test]
fn bad_inputs_are_clear_errors() {
    let a = Array3::<f32>::ones((10, 12, 3));
    let e = compose(a.view(), Array3::<f32>::ones((10, 11, 1)).view())
        .unwrap_err()
        .to_string();
    assert!(e.contains("10x11") && e.contains("10x12"), "{e}");
    assert!(compose(a.view(), Array3::<f32>::ones((10, 12, 2)).view()).is_err());
    // Zero and negative intensities: raised to the floor and counted, no NaN.
    let mut img = Array3::<f32>::from_elem((30, 30, 3), 0.5);
    img[[3, 3, 0]] = 0.0;
    img[[4, 4, 1]] = -1.0;
    img[[5, 5, 2]] = f32::NAN;
    let r = retinex(img.view(), None, &RetinexOptions::default()).unwrap();
    assert_eq!(r.clamped, 3);
    assert!(r.albedo.iter().all(|v| v.is_finite()) && r.shading.iter().all(|v| v.is_finite()));
    // Empty masks and black albedos.
    let none = Array2::from_elem((30, 30), false);
    let e = retinex(img.view(), Some(none.view()), &RetinexOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("mask selects no pixel"), "{e}");
    let e = dominant_colour(Array3::<f32>::zeros((4, 4, 3)).view(), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no pixel"), "{e}");
    assert!(recolour(a.view(), None, [f32::NAN, 0.0, 0.0]).is_err());
    let bad = RetinexOptions {
        log_floor: 0.0,
        ..Default::default()
    };
    assert!(retinex(img.view(), None, &bad).is_err());
    assert!(weiss(img.view().insert_axis(Axis(0)), None, 1e-4).is_err()); // one image
}
