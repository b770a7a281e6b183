//! Tests on the real, public data in `../shared/data` (see its README).
//!
//! The folder is found through `PHOTOFORM_DATA` (default `../shared/data`
//! beside the project). When it is missing the tests fail if `CI` is set,
//! and are skipped with a message otherwise.

#![allow(clippy::unwrap_used)]

mod common;
use common::data_dir;

use assert_cmd::Command;
use ndarray::Array3;
use photoform::io::{LoadOptions, ReadOptions, load_dataset, read_image, read_mat_variable};
use photoform::photometric::{Method, SolveOptions, angular_error, error_stats, solve_stack};
use std::path::{Path, PathBuf};

fn ball(data: &Path) -> PathBuf {
    data.join("diligent/ballPNG")
}

#[test]
fn diligent_ball_least_squares_scores_the_published_figure() {
    let Some(data) = data_dir() else { return };
    let ds = load_dataset(&ball(&data), &LoadOptions::default()).unwrap();
    assert_eq!(ds.images.dim(), (96, 512, 612, 3));
    assert_eq!(ds.bits, 16);
    let mask = ds.mask.clone().unwrap();
    assert_eq!(mask.iter().filter(|&&m| m).count(), 15_791);
    let gt = ds.normals_gt.clone().unwrap();
    // Least squares with the given lights, scored against the truth.
    let score = |lights: &photoform::photometric::Lights| {
        let out = solve_stack(
            &ds.images,
            lights,
            Some(mask.view()),
            &SolveOptions::default(),
        )
        .unwrap();
        let err = angular_error(out.normals.view(), gt.view(), Some(mask.view())).unwrap();
        error_stats(err.iter()).unwrap()
    };
    let stats = score(&ds.lights);
    assert_eq!(stats.count, 15_791);
    assert!((4.0..=4.3).contains(&stats.mean), "mean {}", stats.mean);

    // Skipping the intensity division costs a lot (README: 16.7).
    let e2 = score(&photoform::photometric::Lights::new(ds.lights.directions()).unwrap());
    assert!(
        (16.0..17.5).contains(&e2.mean),
        "without intensities {}",
        e2.mean
    );
}

#[test]
fn diligent_official_l2_baseline_scores_4_10_with_our_metric() {
    // Checks the MAT reader and the metric against the benchmark's own figure.
    let Some(data) = data_dir() else { return };
    let dir = ball(&data);
    let l2 = read_mat_variable(&dir.join("Normal_L2_baseline.mat"), "Normal_L2").unwrap();
    let gt = read_mat_variable(&dir.join("Normal_gt.mat"), "Normal_gt").unwrap();
    assert_eq!(gt.dims, vec![512, 612, 3]);
    let to3 = |m: &photoform::io::MatArray| {
        Array3::from_shape_fn((512, 612, 3), |(r, c, k)| m.at(&[r, c, k]) as f32)
    };
    let mask = photoform::io::read_mask(&dir.join("mask.png")).unwrap();
    let err = angular_error(to3(&l2).view(), to3(&gt).view(), Some(mask.view())).unwrap();
    let stats = error_stats(err.iter()).unwrap();
    assert!(
        (stats.mean - 4.10).abs() < 0.01,
        "official L2 {}",
        stats.mean
    );
}

/// The official DiLiGenT least-squares recipe (divide by 65535 or 255 and by
/// the light's RGB intensity, clamp at 0, BT.601 grey, clip at 1, every
/// light; zero-length truth counts as 90 degrees) reproduces the published
/// and the data README's figures to 0.01 degrees: the default of `ps` on
/// DiLiGenT folders.
#[test]
fn the_official_l2_recipe_reproduces_every_published_figure() {
    use photoform::photometric::benchmark_error;
    let Some(data) = data_dir() else { return };
    let figures = [
        ("diligent/ballPNG", 4.10),
        ("diligent/bearPNG", 8.39),
        ("diligent-crop/ballPNG", 4.41),
        ("diligent-crop/bearPNG", 8.53),
        ("diligent-crop/buddhaPNG", 14.90),
        ("diligent-crop/cowPNG", 26.67),
        ("diligent-crop/gobletPNG", 18.56),
    ];
    for (folder, want) in figures {
        let ds = load_dataset(&data.join(folder), &LoadOptions::default()).unwrap();
        let opts = SolveOptions {
            clip: ds.layout.default_clip(),
            ..Default::default()
        };
        assert_eq!(opts.clip, Some(1.0), "{folder}");
        let mask = ds.mask.as_ref().map(|m| m.view());
        let out = solve_stack(&ds.images, &ds.lights, mask, &opts).unwrap();
        let gt = ds.normals_gt.as_ref().unwrap();
        let err = benchmark_error(out.normals.view(), gt.view(), mask).unwrap();
        let mean = error_stats(err.iter()).unwrap().mean;
        assert!((mean - want).abs() < 0.01, "{folder}: {mean:.4} vs {want}");
        // Without the clip the figure is off (the ball: 4.17).
        if folder == "diligent/ballPNG" {
            let plain = solve_stack(
                &ds.images,
                &ds.lights,
                ds.mask.as_ref().map(|m| m.view()),
                &SolveOptions::default(),
            )
            .unwrap();
            let e = benchmark_error(
                plain.normals.view(),
                gt.view(),
                ds.mask.as_ref().map(|m| m.view()),
            )
            .unwrap();
            let m = error_stats(e.iter()).unwrap().mean;
            assert!(m > 4.12, "unclipped {m}");
        }
    }
}

/// Semi-calibrated: DiLiGenT ball and bear with `light_intensities.txt`
/// left out score the calibrated figures within 0.2 degrees once the
/// intensities are estimated from the images, and far worse without.
#[test]
fn estimated_intensities_reach_the_calibrated_figures() {
    use photoform::photometric::{Lights, benchmark_error, estimate_intensities};
    let Some(data) = data_dir() else { return };
    for (folder, want, without) in [("ballPNG", 4.10, 15.0), ("bearPNG", 8.39, 15.0)] {
        let src = data.join("diligent").join(folder);
        let tmp = tempfile::tempdir().unwrap();
        for entry in std::fs::read_dir(&src).unwrap() {
            let entry = entry.unwrap();
            if entry.file_name() != "light_intensities.txt" {
                std::os::unix::fs::symlink(entry.path(), tmp.path().join(entry.file_name()))
                    .unwrap();
            }
        }
        let ds = load_dataset(tmp.path(), &LoadOptions::default()).unwrap();
        assert!(ds.lights.intensities().is_none());
        let mask = ds.mask.as_ref().map(|m| m.view());
        let gt = ds.normals_gt.as_ref().unwrap();
        let opts = SolveOptions {
            clip: ds.layout.default_clip(),
            ..Default::default()
        };
        let score = |lights: &Lights| {
            let out = solve_stack(&ds.images, lights, mask, &opts).unwrap();
            let e = benchmark_error(out.normals.view(), gt.view(), mask).unwrap();
            error_stats(e.iter()).unwrap().mean
        };
        let plain = score(&ds.lights);
        assert!(plain > without, "{folder} without intensities: {plain:.3}");
        let e = estimate_intensities(&ds.images, &ds.lights, mask).unwrap();
        let rows: Vec<Vec<f64>> = e.iter().map(|r| r.to_vec()).collect();
        let lights = Lights::new(ds.lights.directions())
            .unwrap()
            .with_intensities(&rows)
            .unwrap();
        let est = score(&lights);
        eprintln!(
            "{folder}: {plain:.3} without intensities, {est:.3} estimated (calibrated {want})"
        );
        assert!((est - want).abs() < 0.2, "{folder}: {est:.3} vs {want}");
    }
}

#[test]
fn ball_images_decode_as_16_bit() {
    let Some(data) = data_dir() else { return };
    let img = read_image(&ball(&data).join("001.png"), &ReadOptions::default()).unwrap();
    assert_eq!(img.bits, 16);
    // Values that 8 bits could not hold exist.
    let fine = img
        .data
        .iter()
        .filter(|v| ((**v * 255.0) - (**v * 255.0).round()).abs() > 1e-3)
        .count();
    assert!(fine > 1000, "only {fine} values off the 8-bit grid");
}

/// The analytic normal of the exercise sphere at pixel (r, c), if inside `frac` of the radius.
fn exercise_sphere_normal(r: usize, c: usize, frac: f64) -> Option<[f64; 3]> {
    let (cx, cy, rad) = (255.5, 255.5, 199.0);
    let (x, y) = ((c as f64 - cx) / rad, (cy - r as f64) / rad);
    let d2 = x * x + y * y;
    (d2 < frac * frac).then(|| [x, y, (1.0 - d2).sqrt()])
}

fn median_error_on_disc(normals: &Array3<f32>, frac: f64) -> f64 {
    let mut errs = Vec::new();
    for r in 0..512 {
        for c in 0..512 {
            if let Some(t) = exercise_sphere_normal(r, c, frac) {
                let n = [normals[[r, c, 0]], normals[[r, c, 1]], normals[[r, c, 2]]].map(f64::from);
                let d: f64 = (0..3).map(|k| n[k] * t[k]).sum();
                errs.push(if d.is_finite() {
                    d.clamp(-1.0, 1.0).acos().to_degrees()
                } else {
                    180.0
                });
            }
        }
    }
    errs.sort_by(f64::total_cmp);
    errs[errs.len() / 2]
}

#[test]
fn sphere_gray25_srgb_threshold_matches_the_analytic_sphere() {
    let Some(data) = data_dir() else { return };
    let opts = LoadOptions {
        srgb: true,
        light_z: 1.25,
        ..Default::default()
    };
    let ds = load_dataset(&data.join("cv1/SphereGray25"), &opts).unwrap();
    assert_eq!(
        ds.images.dim(),
        (25, 512, 512, 1),
        "grey stored as RGB is read as grey"
    );
    let solve_opts = SolveOptions {
        method: Method::Threshold,
        ..Default::default()
    };
    let out = solve_stack(&ds.images, &ds.lights, None, &solve_opts).unwrap();
    let med = median_error_on_disc(&out.normals, 0.7);
    assert!(med < 1.5, "median {med}");

    // The exercise's convention (values as stored, z = 0.5) is ~20 degrees off.
    let ds = load_dataset(&data.join("cv1/SphereGray25"), &LoadOptions::default()).unwrap();
    let out = solve_stack(&ds.images, &ds.lights, None, &solve_opts).unwrap();
    let med_raw = median_error_on_disc(&out.normals, 0.7);
    assert!(med_raw > 10.0, "raw median {med_raw}");
}

#[test]
fn exercise_and_yale_lights_follow_the_frame() {
    let Some(data) = data_dir() else { return };
    // Exercise: a positive X lights the image's right side.
    let ds = load_dataset(&data.join("cv1/SphereGray5"), &LoadOptions::default()).unwrap();
    let k = ds
        .names
        .iter()
        .position(|n| n == "Sphere_1.0_1.0.png")
        .unwrap();
    let all = ds.images.to_array().unwrap();
    let img = all.index_axis(ndarray::Axis(0), k);
    let half = |right: bool, top: bool| -> f32 {
        let mut s = 0.0;
        for r in 0..512 {
            for c in 0..512 {
                if (c >= 256) == right && (r < 256) == top {
                    s += img[[r, c, 0]];
                }
            }
        }
        s
    };
    assert!(half(true, true) > 2.0 * half(false, false));
    let d = ds.lights.directions()[k];
    assert!(d[0] > 0.0 && d[1] > 0.0);
    // The recovered sphere has nx > 0 on its right and ny > 0 at its top
    // (smaller than the truth with the exercise's z = 0.5, but with the right signs).
    let out = solve_stack(&ds.images, &ds.lights, None, &SolveOptions::default()).unwrap();
    assert!(out.normals[[256, 400, 0]] > 0.2 && out.normals[[120, 256, 1]] > 0.2);
    assert!(out.normals[[256, 100, 0]] < -0.2 && out.normals[[400, 256, 1]] < -0.2);

    // Yale B: a positive azimuth lights the image's left side.
    let ds = load_dataset(&data.join("cv1/yaleB02"), &LoadOptions::default()).unwrap();
    assert_eq!(ds.images.dim(), (64, 192, 168, 1));
    let k = ds
        .names
        .iter()
        .position(|n| n.contains("A+050E+00"))
        .unwrap();
    let all = ds.images.to_array().unwrap();
    let img = all.index_axis(ndarray::Axis(0), k);
    let (mut left, mut right) = (0.0, 0.0);
    for r in 0..192 {
        for c in 0..168 {
            if c < 84 {
                left += img[[r, c, 0]];
            } else {
                right += img[[r, c, 0]];
            }
        }
    }
    assert!(left > 1.5 * right, "left {left} right {right}");
    assert!(ds.lights.directions()[k][0] < -0.5);
    // Ambient subtracted and clipped: no negative value.
    assert!(ds.images.to_array().unwrap().iter().all(|&v| v >= 0.0));
}

fn cli() -> Command {
    Command::cargo_bin("photoform").unwrap()
}

/// The horizontal roughness of a depth map: the mean absolute second
/// difference along rows (path-integration stripes make it large).
fn roughness(depth: &Path) -> f64 {
    let d = photoform::io::read_image(depth, &ReadOptions::default())
        .unwrap()
        .data;
    let (h, w, _) = d.dim();
    let (mut sum, mut count) = (0.0f64, 0usize);
    for r in 0..h {
        for c in 1..w - 1 {
            let v = d[[r, c - 1, 0]] - 2.0 * d[[r, c, 0]] + d[[r, c + 1, 0]];
            if v.is_finite() {
                sum += v.abs() as f64;
                count += 1;
            }
        }
    }
    sum / count.max(1) as f64
}

/// `ps` defaults to masked integration, which gives a face without the
/// stripes of the exercise's path sums; `--preset exercise` is the course's
/// behaviour (least squares, average integration) exactly.
#[test]
fn default_integration_is_masked_and_the_exercise_preset_reproduces_the_course() {
    let Some(data) = data_dir() else { return };
    let out = tempfile::tempdir().unwrap();
    let face = data.join("cv1/yaleB02");
    for (name, extra) in [
        ("default", vec![]),
        ("exercise", vec!["--preset", "exercise"]),
        (
            "explicit",
            vec![
                "--method",
                "least-squares",
                "--integrate",
                "average",
                "--light-z",
                "0.5",
            ],
        ),
    ] {
        cli()
            .arg("ps")
            .arg(&face)
            .arg("-o")
            .arg(out.path().join(name))
            .args(extra)
            .arg("--quiet")
            .assert()
            .success();
    }
    let summary = |name: &str| -> serde_json::Value {
        let p = out.path().join(name).join("yaleB02/summary.json");
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    assert_eq!(summary("default")["integration"], "masked");
    assert_eq!(summary("exercise")["integration"], "average");
    assert_eq!(summary("exercise")["method"], "least-squares");
    let depth =
        |name: &str| std::fs::read(out.path().join(name).join("yaleB02/depth.exr")).unwrap();
    assert_eq!(
        depth("exercise"),
        depth("explicit"),
        "--preset exercise is the course's run"
    );
    let (clean, striped) = (
        roughness(&out.path().join("default/yaleB02/depth.exr")),
        roughness(&out.path().join("exercise/yaleB02/depth.exr")),
    );
    eprintln!("yaleB02 depth roughness: masked {clean:.4}, exercise {striped:.4}");
    assert!(clean < 0.5 * striped, "masked {clean} vs average {striped}");
    assert!(out.path().join("default/yaleB02/mesh.ply").is_file());
    cli()
        .args(["ps", "--preset", "course", "-o"])
        .arg(out.path().join("bad"))
        .arg(&face)
        .assert()
        .code(2)
        .stderr(predicates::str::contains("expected default or exercise"));
}

/// UW capture: the automatic mask agrees with the capture's own masks,
/// and `--mask auto` writes the mask it used.
#[test]
fn automatic_masks_agree_with_the_uw_masks() {
    use photoform::photometric::auto_mask;
    let Some(data) = data_dir() else { return };
    let uw = data.join("uw-psm");
    for obj in ["buddha", "cat", "gray", "horse", "owl", "rock"] {
        let dir = uw.join(obj);
        let names = photoform::io::stack_files(&dir).unwrap();
        let paths: Vec<PathBuf> = names.iter().map(|n| dir.join(n)).collect();
        let (images, _) = photoform::io::load_stack(&paths, &ReadOptions::default()).unwrap();
        let own = photoform::io::read_mask(&dir.join(format!("{obj}.mask.tga"))).unwrap();
        let (mask, _) = auto_mask(&images.view()).unwrap();
        let inter = mask
            .iter()
            .zip(own.iter())
            .filter(|(a, b)| **a && **b)
            .count();
        let union = mask
            .iter()
            .zip(own.iter())
            .filter(|(a, b)| **a || **b)
            .count();
        let iou = inter as f64 / union as f64;
        eprintln!("{obj}: automatic mask IoU with the capture's mask {iou:.3}");
        assert!(iou > 0.85, "{obj}: IoU {iou:.3}");
    }
}

#[test]
fn exercise_sets_run_through_the_cli() {
    let Some(data) = data_dir() else { return };
    let out = tempfile::tempdir().unwrap();
    let sets = [
        "cv1/SphereGray5",
        "cv1/SphereGray25",
        "cv1/MonkeyGray",
        "cv1/yaleB02",
        "diligent/ballPNG",
    ];
    let mut cmd = cli();
    cmd.arg("ps")
        .args(sets.iter().map(|s| data.join(s)))
        .arg("-o")
        .arg(out.path())
        .arg("--quiet");
    cmd.assert().success();
    for (set, images, min_solved) in [
        ("SphereGray5", 5, 120_000),
        ("SphereGray25", 25, 120_000),
        ("MonkeyGray", 121, 90_000),
        ("yaleB02", 64, 30_000),
        ("ballPNG", 96, 15_791),
    ] {
        let dir = out.path().join(set);
        for f in [
            "albedo.png",
            "normals.png",
            "normals.exr",
            "depth.exr",
            "mesh.ply",
            "integrability.png",
            "summary.json",
        ] {
            assert!(dir.join(f).is_file(), "{set}/{f} missing");
        }
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(s["images"], images, "{set}");
        assert!(
            s["pixels_solved"].as_u64().unwrap() >= min_solved,
            "{set}: {}",
            s["pixels_solved"]
        );
        assert!(s["timings_ms"]["total"].as_f64().unwrap() > 0.0);
        assert!(s["integrability_outliers"].is_u64());
    }
    // The ball has ground truth, and the CLI's score is the library's.
    let s: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.path().join("ballPNG/summary.json")).unwrap(),
    )
    .unwrap();
    let mean = s["angular_error_deg"]["mean"].as_f64().unwrap();
    // The official recipe is the DiLiGenT default: 4.10 exactly.
    assert!((mean - 4.10).abs() < 0.01, "{mean}");
    assert_eq!(s["clip"], 1.0);
    // Ground truth gives an angular-error picture, listed in the summary;
    // datasets without it have none.
    assert!(out.path().join("ballPNG/error.png").is_file());
    assert!(
        s["outputs"]
            .as_array()
            .unwrap()
            .iter()
            .any(|v| v == "error.png")
    );
    assert!(!out.path().join("MonkeyGray/error.png").exists());
    // 16-bit outputs stay 16-bit.
    let albedo = read_image(
        &out.path().join("ballPNG/albedo.png"),
        &ReadOptions::default(),
    )
    .unwrap();
    assert_eq!(albedo.bits, 16);
}

// ---- surface integration on DiLiGenT ground truth -----------------------

use photoform::integrate::{Camera, IntegrateOptions, Integration, Intrinsics, depth_from_normals};

/// MADE (mm) after scaling by median(gt / est), the protocol of Cao et al.
fn made(
    est: &ndarray::Array2<f32>,
    gt: &ndarray::ArrayD<f64>,
    mask: &ndarray::Array2<bool>,
) -> f64 {
    let mut pairs = Vec::new();
    for ((r, c), &e) in est.indexed_iter() {
        let g = gt[[r, c]];
        if mask[[r, c]] && e.is_finite() && g.is_finite() {
            pairs.push((e as f64, g));
        }
    }
    let mut ratios: Vec<f64> = pairs.iter().map(|(e, g)| g / e).collect();
    ratios.sort_by(f64::total_cmp);
    let s = ratios[ratios.len() / 2];
    pairs.iter().map(|(e, g)| (s * e - g).abs()).sum::<f64>() / pairs.len() as f64
}

fn k_matrix(path: &Path) -> Intrinsics {
    let v: Vec<f64> = std::fs::read_to_string(path)
        .unwrap()
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    Intrinsics::from_matrix([[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]).unwrap()
}

#[test]
fn diligent_depth_made_per_object_and_method() {
    let Some(data) = data_dir() else { return };
    // Bilateral normal integration (k = 2), Cao et al. 2022, and the README's
    // plain masked least squares (for bear, cow, harvest, pot1).
    let anchors = [
        ("bear", 0.334, 0.521),
        ("buddha", 1.098, 2.236),
        ("cow", 0.058, 0.167),
        ("harvest", 1.838, 1.992),
        ("pot1", 0.635, 3.052),
    ];
    for (obj, bini, plain) in anchors {
        let d = data.join("diligent-depth").join(obj);
        let n = photoform::io::read_normal_map(&d.join("normal_map.png"), false).unwrap();
        let m = photoform::io::read_mask(&d.join("mask.png")).unwrap();
        let gt = photoform::io::read_npy(&d.join("depth_gt.npy")).unwrap();
        let cam = Camera::Perspective(k_matrix(&d.join("K.txt")));
        let mut row = Vec::new();
        for method in Integration::ALL {
            let opts = IntegrateOptions {
                method,
                camera: cam,
                ..Default::default()
            };
            let s = depth_from_normals(n.view(), Some(m.view()), &opts).unwrap();
            let e = made(&s.depth, &gt, &m);
            row.push(format!("{}={e:.3}", method.name()));
            if method == Integration::Discontinuity {
                assert!(
                    e <= 1.1 * bini,
                    "{obj}: discontinuity MADE {e:.3} vs anchor {bini}"
                );
            }
            if method == Integration::Masked && obj != "buddha" && obj != "pot1" {
                assert!(
                    (e - plain).abs() < 0.01 * plain,
                    "{obj}: masked MADE {e:.3} vs reference {plain}"
                );
            }
        }
        eprintln!("{obj}: MADE mm {}", row.join(" "));
    }
}

#[test]
fn diligent_ball_ground_truth_integrates_to_a_sphere() {
    let Some(data) = data_dir() else { return };
    let dir = ball(&data);
    let gt = read_mat_variable(&dir.join("Normal_gt.mat"), "Normal_gt").unwrap();
    let n = Array3::from_shape_fn((512, 612, 3), |(r, c, k)| gt.at(&[r, c, k]) as f32);
    let mask = photoform::io::read_mask(&dir.join("mask.png")).unwrap();
    let s = depth_from_normals(
        n.view(),
        Some(mask.view()),
        &IntegrateOptions::with_method(Integration::Masked),
    )
    .unwrap();
    // Least-squares sphere fit: x² + y² + z² = 2 a x + 2 b y + 2 c z + d.
    let pts: Vec<[f64; 3]> = s
        .depth
        .indexed_iter()
        .filter(|(_, z)| z.is_finite())
        .map(|((r, c), &z)| [c as f64, -(r as f64), z as f64])
        .collect();
    let mut ata = nalgebra::Matrix4::<f64>::zeros();
    let mut atb = nalgebra::Vector4::<f64>::zeros();
    for p in &pts {
        let row = nalgebra::Vector4::new(2.0 * p[0], 2.0 * p[1], 2.0 * p[2], 1.0);
        ata += row * row.transpose();
        atb += row * (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
    }
    let sol = ata.lu().solve(&atb).unwrap();
    let (cx, cy, cz) = (sol[0], sol[1], sol[2]);
    let radius = (sol[3] + cx * cx + cy * cy + cz * cz).sqrt();
    let rms = (pts
        .iter()
        .map(|p| {
            (((p[0] - cx).powi(2) + (p[1] - cy).powi(2) + (p[2] - cz).powi(2)).sqrt() - radius)
                .powi(2)
        })
        .sum::<f64>()
        / pts.len() as f64)
        .sqrt();
    eprintln!(
        "DiLiGenT ball, integrated ground truth: sphere radius {radius:.2} px, RMS residual {rms:.3} px ({:.2}% of the radius)",
        100.0 * rms / radius
    );
    assert!(rms < 0.01 * radius, "rms {rms} radius {radius}");
    assert!(s.components >= 1);
}

// ---- colour constancy -----------------------------------------------------

#[test]
fn cc2018_statistics_per_method() {
    let Some(data) = data_dir() else { return };
    use photoform::constancy::{EstimateOptions, Method, evaluate, load_constancy_set};
    let set = load_constancy_set(&data.join("cc2018-dev")).unwrap();
    assert_eq!(set.layout, "cc2018");
    assert_eq!(set.items.len(), 86);
    let all: Vec<_> = Method::all().into_iter().map(Into::into).collect();
    let results = evaluate(&set, &all, &EstimateOptions::default(), false).unwrap();
    for r in &results {
        let s = r.stats;
        eprintln!(
            "{:44} mean {:5.2} median {:5.2} trimean {:5.2} best25 {:5.2} worst25 {:5.2} max {:5.2}",
            r.method, s.mean, s.median, s.trimean, s.best25, s.worst25, s.max
        );
    }
    let (gw, sog) = (&results[0].stats, &results[2].stats);
    assert!(
        sog.mean < gw.mean && sog.median < gw.median,
        "SoG {sog:?} vs GW {gw:?}"
    );
}

#[test]
fn reject_drops_yale_lights_behind_the_face_and_lists_them() {
    let Some(data) = data_dir() else { return };
    let out = tempfile::tempdir().unwrap();
    let run = |extra: &[&str], dir: &str| {
        Command::cargo_bin("photoform")
            .unwrap()
            .arg("ps")
            .arg(data.join("cv1/yaleB02"))
            .args(["--outputs", "normals-png", "-q", "-o"])
            .arg(out.path().join(dir))
            .args(extra)
            .assert()
            .success();
        let p = out.path().join(dir).join("yaleB02/summary.json");
        serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    let plain = run(&[], "a");
    assert_eq!(plain["dropped"].as_array().unwrap().len(), 0);
    let s = run(&["--reject"], "b");
    let dropped = s["dropped"].as_array().unwrap();
    // Yale B has 14 lights beyond 90 degrees of azimuth: z < 0.
    assert_eq!(dropped.len(), 14, "{dropped:?}");
    for d in dropped {
        assert!(d["reason"].as_str().unwrap().contains("behind"), "{d}");
        assert!(
            d["image"].as_str().unwrap().starts_with("yaleB02_P00A"),
            "{d}"
        );
    }
    assert_eq!(s["images"], 64);
    // A fraction out of range is a usage error naming the flag.
    let a = Command::cargo_bin("photoform")
        .unwrap()
        .arg("ps")
        .arg(data.join("cv1/yaleB02"))
        .args(["--reject", "--min-lit-fraction", "2", "-q", "-o"])
        .arg(out.path().join("c"))
        .assert()
        .code(2);
    let err = String::from_utf8_lossy(&a.get_output().stderr).into_owned();
    assert!(err.contains("--min-lit-fraction"), "{err}");
    assert!(!out.path().join("c").exists());
}
