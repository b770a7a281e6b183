//! End-to-end tests of the `photoform` binary: render, ps, demo, and every
//! bad input giving one clear error line and no partial output.

#![allow(clippy::unwrap_used)]

use assert_cmd::Command;
use photoform::io::{ReadOptions, read_image};
use predicates::prelude::PredicateBooleanExt;
use std::path::{Path, PathBuf};

fn cli() -> Command {
    Command::cargo_bin("photoform").unwrap()
}

/// Renders a small generic dataset into `dir`.
fn render_to(dir: &Path, extra: &[&str]) {
    cli()
        .args(["render", "--size", "48x40", "--lights", "6", "-o"])
        .arg(dir)
        .args(extra)
        .assert()
        .success();
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// Runs `ps` on `dataset`, expects exit 1 with one error line containing every
/// `needles`, and no output for the dataset.
fn expect_failure(dataset: &Path, needles: &[&str]) {
    let out = tempfile::tempdir().unwrap();
    let assert = cli()
        .arg("ps")
        .arg(dataset)
        .arg("-o")
        .arg(out.path())
        .arg("--quiet")
        .assert()
        .code(1);
    let stderr = String::from_utf8_lossy(&assert.get_output().stderr).into_owned();
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "one error line expected, got:\n{stderr}");
    assert!(lines[0].starts_with("photoform: error: "), "{stderr}");
    for n in needles {
        assert!(lines[0].contains(n), "{n:?} not in {stderr:?}");
    }
    let name = dataset.file_name().unwrap();
    assert!(
        !out.path().join(name).exists(),
        "partial output left behind"
    );
    let leftovers: Vec<PathBuf> = std::fs::read_dir(out.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert!(leftovers.is_empty(), "left behind: {leftovers:?}");
}

#[test]
fn render_then_ps_recovers_the_sphere() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("sphere");
    render_to(&data, &["--bits", "16"]);
    for f in ["001.png", "lights.txt", "mask.png", "normals_gt.png"] {
        assert!(data.join(f).is_file(), "{f}");
    }
    let out = tmp.path().join("out");
    cli()
        .arg("ps")
        .arg(&data)
        .args(["-o"])
        .arg(&out)
        .args(["--method", "threshold", "--integrate", "column", "--quiet"])
        .assert()
        .success()
        .stdout(predicates::str::contains("sphere:"));
    let s = summary(&out.join("sphere"));
    for key in [
        "images",
        "width",
        "height",
        "method",
        "pixels_solved",
        "integrability_outliers",
        "timings_ms",
    ] {
        assert!(!s[key].is_null(), "{key}");
    }
    assert_eq!(s["images"], 7);
    assert_eq!(s["width"], 48);
    assert_eq!(s["height"], 40);
    assert_eq!(s["method"], "threshold");
    assert_eq!(s["integration"], "column");
    let mean = s["angular_error_deg"]["mean"].as_f64().unwrap();
    assert!(mean < 0.5, "mean error {mean}");
    // normals.png is 16-bit RGB (n + 1) / 2, y up: the top of the sphere has G > 0.5.
    let n = read_image(&out.join("sphere/normals.png"), &ReadOptions::default()).unwrap();
    assert_eq!((n.bits, n.data.dim()), (16, (40, 48, 3)));
    assert!(n.data[[8, 24, 1]] > 0.7, "{}", n.data[[8, 24, 1]]);
    let d = read_image(&out.join("sphere/depth.exr"), &ReadOptions::default()).unwrap();
    assert_eq!(d.data.dim(), (40, 48, 1));
    assert!(d.data[[0, 0, 0]].is_nan() && d.data[[20, 24, 0]].is_finite());
}

#[test]
fn directx_flag_flips_green() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("s");
    render_to(&data, &[]);
    let out = tmp.path().join("out");
    cli()
        .arg("ps")
        .arg(&data)
        .arg("-o")
        .arg(&out)
        .args(["--directx", "-q"])
        .assert()
        .success();
    let n = read_image(&out.join("s/normals.png"), &ReadOptions::default()).unwrap();
    assert!(n.data[[8, 24, 1]] < 0.3);
    assert_eq!(summary(&out.join("s"))["normal_map"], "directx");
}

#[test]
fn batch_reports_failures_and_finishes_the_rest() {
    let tmp = tempfile::tempdir().unwrap();
    let good = tmp.path().join("good");
    render_to(&good, &[]);
    let missing = tmp.path().join("missing");
    let out = tmp.path().join("out");
    let a = cli()
        .arg("ps")
        .arg(&missing)
        .arg(&good)
        .arg("-o")
        .arg(&out)
        .arg("-q")
        .assert()
        .code(1);
    let stderr = String::from_utf8_lossy(&a.get_output().stderr).into_owned();
    assert!(
        stderr.contains("missing") && stderr.contains("no such folder"),
        "{stderr}"
    );
    assert!(out.join("good/summary.json").is_file());
    assert!(!out.join("missing").exists());
}

#[test]
fn usage_errors_exit_2() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("d");
    render_to(&data, &[]);
    for (flag, value, needle) in [
        ("--method", "magic", "unknown method"),
        ("--integrate", "spiral", "unknown integration"),
        ("--saturation", "-1", "--saturation"),
        ("--layout", "nope", "unknown layout"),
        ("--light-z", "0", "--light-z"),
    ] {
        let a = cli()
            .arg("ps")
            .arg(&data)
            .args(["-o"])
            .arg(tmp.path().join("o"))
            .arg(format!("{flag}={value}"))
            .assert()
            .code(2);
        let stderr = String::from_utf8_lossy(&a.get_output().stderr).into_owned();
        assert!(stderr.contains(needle), "{flag} {value}: {stderr}");
    }
    assert!(!tmp.path().join("o").exists());
    cli()
        .args(["render", "--size", "0", "-o"])
        .arg(tmp.path().join("r"))
        .assert()
        .code(2);
}

#[test]
fn demo_runs_and_reports_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let a = cli()
        .arg("demo")
        .arg("-o")
        .arg(tmp.path())
        .assert()
        .success();
    let stdout = String::from_utf8_lossy(&a.get_output().stdout).into_owned();
    assert!(
        stdout.contains("threshold") && stdout.contains("mean angular error"),
        "{stdout}"
    );
    let s = summary(&tmp.path().join("results/threshold"));
    assert!(s["angular_error_deg"]["mean"].as_f64().unwrap() < 0.05);
    assert!(tmp.path().join("results/threshold/mesh.ply").is_file());
}

// ---- bad inputs ----------------------------------------------------------

/// A generic dataset written by hand: three or more 8x6 grey PNGs and lights.txt.
fn handmade(dir: &Path, lights: &str, sizes: &[(u32, u32)]) {
    std::fs::create_dir_all(dir).unwrap();
    for (k, &(w, h)) in sizes.iter().enumerate() {
        let img = image::GrayImage::from_pixel(w, h, image::Luma([100 + 10 * k as u8]));
        img.save(dir.join(format!("{k}.png"))).unwrap();
    }
    std::fs::write(dir.join("lights.txt"), lights).unwrap();
}

const GOOD_LIGHTS: &str = "0.png 0 0 1\n1.png 0.5 0 1\n2.png 0 0.5 1\n";

#[test]
fn handmade_good_dataset_works() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("ok");
    handmade(&d, GOOD_LIGHTS, &[(8, 6); 3]);
    let out = tmp.path().join("out");
    cli()
        .arg("ps")
        .arg(&d)
        .arg("-o")
        .arg(&out)
        .arg("-q")
        .assert()
        .success();
    assert_eq!(summary(&out.join("ok"))["pixels_solved"], 48);
}

#[test]
fn empty_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("empty");
    std::fs::create_dir(&d).unwrap();
    expect_failure(&d, &["empty", "folder is empty"]);
}

#[test]
fn images_of_different_sizes() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("sizes");
    handmade(&d, GOOD_LIGHTS, &[(8, 6), (8, 6), (9, 6)]);
    expect_failure(&d, &["2.png", "9x6", "8x6"]);
}

#[test]
fn truncated_image() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("trunc");
    handmade(&d, GOOD_LIGHTS, &[(8, 6); 3]);
    let p = d.join("1.png");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    expect_failure(&d, &["1.png", "cannot decode"]);
}

#[test]
fn unreadable_image() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("garbage");
    handmade(&d, GOOD_LIGHTS, &[(8, 6); 3]);
    std::fs::write(d.join("2.png"), b"this is not an image").unwrap();
    expect_failure(&d, &["2.png", "cannot decode"]);
}

#[test]
fn listed_image_missing() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("gone");
    handmade(&d, GOOD_LIGHTS, &[(8, 6); 3]);
    std::fs::remove_file(d.join("1.png")).unwrap();
    expect_failure(&d, &["1.png", "No such file"]);
}

#[test]
fn fewer_than_three_images() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("two");
    handmade(&d, "0.png 0 0 1\n1.png 0.5 0 1\n", &[(8, 6); 2]);
    expect_failure(&d, &["lights.txt", "at least 3 lights, got 2"]);
}

#[test]
fn lights_count_differs_from_images() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("count");
    handmade(&d, GOOD_LIGHTS, &[(8, 6); 4]);
    expect_failure(&d, &["lights.txt", "lists 3 images", "3.png"]);
    // DiLiGenT layout: rows of light_directions.txt vs filenames.txt.
    let d = tmp.path().join("dili");
    handmade(&d, "", &[(8, 6); 3]);
    std::fs::remove_file(d.join("lights.txt")).unwrap();
    std::fs::write(d.join("filenames.txt"), "0.png\n1.png\n2.png\n").unwrap();
    std::fs::write(d.join("light_directions.txt"), "0 0 1\n0.5 0 1\n").unwrap();
    expect_failure(
        &d,
        &["light_directions.txt", "2 light directions", "3 images"],
    );
}

#[test]
fn coplanar_lights() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("coplanar");
    handmade(
        &d,
        "0.png 1 0 1\n1.png 0 1 1\n2.png 1 1 2\n3.png 2 1 3\n",
        &[(8, 6); 4],
    );
    expect_failure(&d, &["lights.txt", "coplanar"]);
}

#[test]
fn nan_in_lights() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("nan");
    handmade(
        &d,
        "0.png 0 0 1\n# a comment\n1.png nan 0 1\n2.png 0 0.5 1\n",
        &[(8, 6); 3],
    );
    expect_failure(&d, &["lights.txt", "line 3", "not finite"]);
}

#[test]
fn malformed_lights_line() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("malformed");
    handmade(
        &d,
        "0.png 0 0 1\n1.png 0.5 0 1\n\n2.png 0 0.5\n",
        &[(8, 6); 3],
    );
    expect_failure(&d, &["lights.txt", "line 4", "got 3 fields"]);
    let d = tmp.path().join("word");
    handmade(
        &d,
        "0.png 0 0 1\n1.png 0.5 zero 1\n2.png 0 0.5 1\n",
        &[(8, 6); 3],
    );
    expect_failure(&d, &["lights.txt", "line 2", "\"zero\" is not a number"]);
}

#[test]
fn mask_of_the_wrong_size() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("mask");
    handmade(&d, GOOD_LIGHTS, &[(8, 6); 3]);
    image::GrayImage::from_pixel(7, 6, image::Luma([255]))
        .save(d.join("mask.png"))
        .unwrap();
    expect_failure(&d, &["mask.png", "8x6", "7x6"]);
}

#[test]
fn empty_mask() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("emptymask");
    handmade(&d, GOOD_LIGHTS, &[(8, 6); 3]);
    image::GrayImage::from_pixel(8, 6, image::Luma([0]))
        .save(d.join("mask.png"))
        .unwrap();
    expect_failure(&d, &["mask.png", "empty"]);
}

// ---- integrate -----------------------------------------------------------

#[test]
fn integrate_a_rendered_normal_map() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("s");
    render_to(&data, &["--shape", "sphere"]);
    let out = tmp.path().join("depth");
    cli()
        .arg("integrate")
        .arg(data.join("normals_gt.png"))
        .arg("--mask")
        .arg(data.join("mask.png"))
        .args(["-m", "discontinuity", "-o"])
        .arg(&out)
        .assert()
        .success()
        .stdout(predicates::str::contains("1 component(s)"));
    for f in [
        "depth.exr",
        "depth.png",
        "mesh.ply",
        "mesh.obj",
        "summary.json",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let s = summary(&out);
    assert_eq!(s["method"], "discontinuity");
    assert_eq!(s["camera"]["model"], "orthographic");
    let d = read_image(&out.join("depth.exr"), &ReadOptions::default())
        .unwrap()
        .data;
    // The sphere's centre is its highest point.
    let centre = d[[20, 24, 0]];
    assert!(
        d.iter()
            .filter(|v| v.is_finite())
            .all(|&v| v <= centre + 1e-3)
    );
    assert!(d[[0, 0, 0]].is_nan());
    // Perspective needs four intrinsics.
    cli()
        .arg("integrate")
        .arg(data.join("normals_gt.png"))
        .args(["--intrinsics", "500,500,24", "-o"])
        .arg(tmp.path().join("bad"))
        .assert()
        .code(2)
        .stderr(predicates::str::contains("fx,fy,cx,cy"));
    // A mask of the wrong size.
    image::GrayImage::from_pixel(5, 5, image::Luma([255]))
        .save(tmp.path().join("m.png"))
        .unwrap();
    cli()
        .arg("integrate")
        .arg(data.join("normals_gt.png"))
        .arg("--mask")
        .arg(tmp.path().join("m.png"))
        .arg("-o")
        .arg(tmp.path().join("bad"))
        .assert()
        .code(2)
        .stderr(predicates::str::contains("5x5"));
    assert!(!tmp.path().join("bad").exists());
}

#[test]
fn ps_with_a_masked_integrator() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("s");
    render_to(&data, &[]);
    let out = tmp.path().join("out");
    cli()
        .arg("ps")
        .arg(&data)
        .arg("-o")
        .arg(&out)
        .args(["--integrate", "masked", "--method", "threshold", "-q"])
        .assert()
        .success();
    let s = summary(&out.join("s"));
    assert_eq!(s["integration"], "masked");
    assert!(out.join("s/mesh.obj").is_file() && out.join("s/depth.png").is_file());
}

// ---- constancy -------------------------------------------------------------

#[test]
fn constancy_correct_and_evaluate() {
    let tmp = tempfile::tempdir().unwrap();
    // A grey world under a warm light, and a broken file.
    let img = image::RgbImage::from_fn(40, 30, |x, y| {
        let v = ((x * 7 + y * 13) % 100) as f32 / 100.0 * 0.8 + 0.1;
        image::Rgb([(v * 200.0) as u8, (v * 150.0) as u8, (v * 100.0) as u8])
    });
    let good = tmp.path().join("warm.png");
    img.save(&good).unwrap();
    let bad = tmp.path().join("broken.png");
    std::fs::write(&bad, b"nope").unwrap();
    let out = tmp.path().join("out");
    let a = cli()
        .args(["constancy", "correct"])
        .arg(&good)
        .arg(&bad)
        .arg("-o")
        .arg(&out)
        .args(["--method", "grey-world", "-q"])
        .assert()
        .code(1);
    let stdout = String::from_utf8_lossy(&a.get_output().stdout).into_owned();
    let stderr = String::from_utf8_lossy(&a.get_output().stderr).into_owned();
    assert!(stdout.contains("warm.png: illuminant"), "{stdout}");
    assert!(
        stderr.contains("broken.png") && stderr.contains("cannot decode"),
        "{stderr}"
    );
    for f in [
        "warm_corrected.exr",
        "warm_corrected.png",
        "warm_before_after.png",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let c = read_image(&out.join("warm_corrected.exr"), &ReadOptions::default())
        .unwrap()
        .data;
    let means: Vec<f32> = (0..3)
        .map(|k| c.index_axis(ndarray::Axis(2), k).mean().unwrap())
        .collect();
    assert!((means[0] - means[2]).abs() < 0.01 * means[0], "{means:?}");

    // A generic dataset: images plus illuminants.csv.
    let ds = tmp.path().join("set");
    std::fs::create_dir(&ds).unwrap();
    img.save(ds.join("a.png")).unwrap();
    image::RgbImage::from_fn(20, 20, |x, y| {
        image::Rgb([(50 + x * 5) as u8, (40 + y * 4) as u8, 60])
    })
    .save(ds.join("b.png"))
    .unwrap();
    std::fs::write(
        ds.join("illuminants.csv"),
        "file,r,g,b\na.png,0.5,0.375,0.25\nb.png,1,1,1\n",
    )
    .unwrap();
    let json = tmp.path().join("r.json");
    let a = cli()
        .args(["constancy", "evaluate"])
        .arg(&ds)
        .args(["--method", "all", "--json"])
        .arg(&json)
        .assert()
        .success();
    let stdout = String::from_utf8_lossy(&a.get_output().stdout).into_owned();
    assert!(
        stdout.contains("generic layout, 2 images") && stdout.contains("shades-of-grey(p=6)"),
        "{stdout}"
    );
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    // The statistics family and grey-pixel.
    assert_eq!(j["methods"].as_array().unwrap().len(), 7);
    assert!(j["methods"][0]["stats"]["mean"].as_f64().unwrap() >= 0.0);
    // A malformed CSV line is reported with its line number.
    std::fs::write(ds.join("illuminants.csv"), "a.png,0.5,0.375\n").unwrap();
    cli()
        .args(["constancy", "evaluate"])
        .arg(&ds)
        .assert()
        .code(2)
        .stderr(predicates::str::contains("line 1"));
    // A fully black image is an error, not NaN.
    let black = tmp.path().join("black.png");
    image::RgbImage::new(8, 8).save(&black).unwrap();
    cli()
        .args(["constancy", "correct"])
        .arg(&black)
        .arg("-o")
        .arg(&out)
        .arg("-q")
        .assert()
        .code(1)
        .stderr(predicates::str::contains("no usable pixel"));
}

/// A generic constancy set: textured greenish scenes under known lights.
fn constancy_set(dir: &Path, count: u32) {
    std::fs::create_dir_all(dir).unwrap();
    let mut csv = String::from("file,r,g,b\n");
    let mut s = 99u64;
    let mut rnd = move || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64) / (1u64 << 53) as f64
    };
    for i in 0..count {
        let light = [0.4 + 0.6 * rnd(), 1.0, 0.3 + 0.7 * rnd()];
        let img = image::RgbImage::from_fn(24, 24, |_, _| {
            let base = [0.35 + 0.3 * rnd(), 0.6 + 0.3 * rnd(), 0.2 + 0.3 * rnd()];
            let shade = 0.3 + 0.6 * rnd();
            image::Rgb([0, 1, 2].map(|c| (base[c] * light[c] * shade * 230.0) as u8 + 1))
        });
        img.save(dir.join(format!("s{i:02}.png"))).unwrap();
        csv += &format!("s{i:02}.png,{},{},{}\n", light[0], light[1], light[2]);
    }
    std::fs::write(dir.join("illuminants.csv"), csv).unwrap();
}

#[test]
fn a_fold_file_names_the_dataset_of_images_that_share_a_name() {
    let tmp = tempfile::tempdir().unwrap();
    let (canon, nikon) = (tmp.path().join("canon"), tmp.path().join("nikon"));
    // Both folders hold s00..s05.
    constancy_set(&canon, 6);
    constancy_set(&nikon, 6);
    let split = tmp.path().join("split.csv");
    let mut text = String::from("file,fold\n");
    for i in 0..6 {
        text += &format!("canon/s{i:02}.png,{}\n", i % 2 + 1);
        text += &format!("photos/nikon/s{i:02}.png,{}\n", (i + 1) % 2 + 1);
    }
    std::fs::write(&split, &text).unwrap();
    let (model, report) = (tmp.path().join("m.pfcc"), tmp.path().join("cv.json"));
    let train = |file: &Path| {
        let mut c = cli();
        c.args(["constancy", "train"])
            .arg(&canon)
            .arg(&nikon)
            .arg("-o")
            .arg(&model)
            .args(["--bins", "32", "--bin-size", "0.0625", "--fold-file"])
            .arg(file)
            .arg("--report")
            .arg(&report);
        c
    };
    train(&split).assert().success();
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let per: Vec<(String, u64)> = r["per_image"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                p["name"].as_str().unwrap().to_string(),
                p["fold"].as_u64().unwrap(),
            )
        })
        .collect();
    let want: Vec<(String, u64)> = (0..12)
        .map(|i| {
            let (folder, k) = if i < 6 {
                ("canon", i)
            } else {
                ("nikon", i - 6)
            };
            (
                format!("{folder}/s{k:02}.png"),
                ((k + u64::from(i >= 6)) % 2),
            )
        })
        .collect();
    assert_eq!(per, want);
    // Bare names cannot tell the two apart: refused, with the way out.
    let bare = tmp.path().join("bare.csv");
    std::fs::write(
        &bare,
        (0..6)
            .map(|i| format!("s{i:02},{}\n", i % 2))
            .collect::<String>(),
    )
    .unwrap();
    std::fs::remove_file(&model).unwrap();
    std::fs::remove_file(&report).unwrap();
    train(&bare).assert().code(2).stderr(
        predicates::str::contains("bare.csv: line 1: s00 matches 2 images (canon/s00, nikon/s00)")
            .and(predicates::str::contains("as canon/s00")),
    );
    assert!(!model.exists() && !report.exists());
    // A pipe or a device as the fold file: refused at once (reading would
    // wait for a writer, or never end).
    let fifo = tmp.path().join("split.fifo");
    assert!(
        std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    for file in [fifo.as_path(), Path::new("/dev/zero")] {
        train(file)
            .timeout(std::time::Duration::from_secs(60))
            .assert()
            .code(2)
            .stderr(predicates::str::contains("not a regular file"));
        assert!(!model.exists() && !report.exists());
    }
}

#[test]
fn constancy_train_cross_validates_over_the_folds_of_a_fold_file() {
    let tmp = tempfile::tempdir().unwrap();
    let train = tmp.path().join("train");
    constancy_set(&train, 12);
    let small = ["--bins", "32", "--bin-size", "0.0625"];
    // A published split's layout: more columns, a header, rows for images
    // that are not here, labels 1-based.
    let split = tmp.path().join("split.csv");
    let mut text = String::from("File,R,G,B,Fold\n");
    for i in 0..14 {
        text += &format!("s{i:02}.tiff,0.3,0.4,0.3,{}\n", i % 3 + 1);
    }
    std::fs::write(&split, &text).unwrap();
    let (model, report) = (tmp.path().join("m.pfcc"), tmp.path().join("cv.json"));
    let a = cli()
        .args(["constancy", "train"])
        .arg(&train)
        .arg("-o")
        .arg(&model)
        .args(small)
        .arg("--fold-file")
        .arg(&split)
        .arg("--report")
        .arg(&report)
        .assert()
        .success();
    let stdout = String::from_utf8_lossy(&a.get_output().stdout).into_owned();
    assert!(
        stdout.contains("3-fold cross-validation (folds 1, 2, 3 from")
            && stdout.contains("where 2 other names match no image here"),
        "{stdout}"
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["fold_rule"], "file");
    assert_eq!(r["folds"], 3);
    assert_eq!(r["fold_labels"], serde_json::json!(["1", "2", "3"]));
    assert_eq!(r["fold_file"], split.display().to_string());
    let folds: Vec<u64> = r["per_image"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["fold"].as_u64().unwrap())
        .collect();
    assert_eq!(folds, (0..12).map(|i| i % 3).collect::<Vec<u64>>());
    // A fold count that disagrees with the file, a fold rule beside it, an
    // image the file leaves out, the file as the output: refused, nothing written.
    let out = tmp.path().join("n.pfcc");
    let run = |extra: &[&str], file: &Path, o: &Path| {
        cli()
            .args(["constancy", "train"])
            .arg(&train)
            .arg("-o")
            .arg(o)
            .args(small)
            .arg("--fold-file")
            .arg(file)
            .args(extra)
            .assert()
            .code(2)
    };
    run(&["--folds", "2"], &split, &out).stderr(
        predicates::str::contains("--folds 2")
            .and(predicates::str::contains("holds 3 folds (1, 2, 3)")),
    );
    run(&["--fold-rule", "interleaved"], &split, &out)
        .stderr(predicates::str::contains("--fold-rule"));
    let short = tmp.path().join("short.csv");
    std::fs::write(&short, "s00,1\ns01,2\n").unwrap();
    run(&[], &short, &out).stderr(predicates::str::contains("short.csv").and(
        predicates::str::contains("no fold for 10 of the 12 images: s02, s03"),
    ));
    // A fold whose complement cannot train; a file that is not UTF-8.
    let lopsided = tmp.path().join("lopsided.csv");
    std::fs::write(
        &lopsided,
        (0..12)
            .map(|i| format!("s{i:02},{}\n", 1 + (i == 0) as u8))
            .collect::<String>(),
    )
    .unwrap();
    run(&[], &lopsided, &out).stderr(predicates::str::contains(
        "lopsided.csv: fold 1 holds 11 of the 12 images: the other folds leave 1 to train on",
    ));
    let latin = tmp.path().join("latin.csv");
    std::fs::write(&latin, b"s00,1\ns\xe901,2\n").unwrap();
    run(&[], &latin, &out).stderr(
        predicates::str::contains("latin.csv")
            .and(predicates::str::contains("line 2: not UTF-8 text")),
    );
    assert!(!out.exists());
    run(&["--force"], &split, &split).stderr(predicates::str::contains("split.csv"));
    assert_eq!(std::fs::read_to_string(&split).unwrap(), text);
}

#[test]
fn constancy_train_estimate_correct_evaluate_with_ffcc() {
    let tmp = tempfile::tempdir().unwrap();
    let (train, test) = (tmp.path().join("train"), tmp.path().join("test"));
    constancy_set(&train, 30);
    constancy_set(&test, 6);
    let model = tmp.path().join("m.pfcc");
    let report = tmp.path().join("cv.json");
    let small = ["--bins", "32", "--bin-size", "0.0625"];
    let a = cli()
        .args(["constancy", "train"])
        .arg(&train)
        .arg("-o")
        .arg(&model)
        .args(small)
        .args(["--folds", "3", "--report"])
        .arg(&report)
        .assert()
        .success();
    let stdout = String::from_utf8_lossy(&a.get_output().stdout).into_owned();
    assert!(
        stdout.contains("3-fold cross-validation") && stdout.contains("trained on 30 images"),
        "{stdout}"
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["per_image"].as_array().unwrap().len(), 30);
    assert!(r["stats"]["mean"].as_f64().unwrap() < 2.0, "{}", r["stats"]);
    // The same command twice gives the same bytes; the output is not replaced without --force.
    let again = tmp.path().join("m2.pfcc");
    cli()
        .args(["constancy", "train"])
        .arg(&train)
        .arg("-o")
        .arg(&again)
        .args(small)
        .assert()
        .success();
    assert_eq!(
        std::fs::read(&model).unwrap(),
        std::fs::read(&again).unwrap()
    );
    cli()
        .args(["constancy", "train"])
        .arg(&train)
        .arg("-o")
        .arg(&model)
        .assert()
        .code(2)
        .stderr(predicates::str::contains("--force"));
    // The gain map's options: recorded in the model's command and options;
    // out of range, the right flag is named and nothing is written.
    let gain = tmp.path().join("g.pfcc");
    cli()
        .args(["constancy", "train"])
        .arg(&train)
        .arg("-o")
        .arg(&gain)
        .args(small)
        .args([
            "--gain-tv",
            "2",
            "--gain-l2",
            "0.5",
            "--gain-iterations",
            "7",
        ])
        .assert()
        .success();
    let g = photoform::constancy::ffcc::Model::read(&gain).unwrap();
    let t = &g.info().training;
    assert_eq!(
        (
            t.options.gain_tv,
            t.options.gain_l2,
            t.options.gain_iterations
        ),
        (2.0, 0.5, 7)
    );
    assert!(t.gain_iterations > 0 && t.gain_iterations <= 7, "{t:?}");
    assert!(
        t.command
            .contains("--gain-tv 2 --gain-l2 0.5 --gain-iterations 7"),
        "{}",
        t.command
    );
    for (flag, value) in [
        ("--gain-iterations", "200000"),
        ("--gain-l2", "0"),
        ("--gain-tv", "-1"),
    ] {
        let bad = tmp.path().join("bad.pfcc");
        cli()
            .args(["constancy", "train"])
            .arg(&train)
            .arg("-o")
            .arg(&bad)
            .arg(format!("{flag}={value}"))
            .assert()
            .code(2)
            .stderr(predicates::str::contains(flag));
        assert!(!bad.exists());
    }
    // Estimate, with the confidence, as JSON.
    let json = tmp.path().join("e.json");
    cli()
        .args(["constancy", "estimate"])
        .arg(test.join("s00.png"))
        .arg(test.join("s01.png"))
        .args(["--method", "ffcc,grey-world", "--model"])
        .arg(&model)
        .arg("--json")
        .arg(&json)
        .assert()
        .success()
        .stdout(predicates::str::contains("ffcc(m.pfcc) illuminant"));
    let e: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = e["estimates"].as_array().unwrap();
    assert_eq!(rows.len(), 4);
    assert!(rows[0]["uncertainty"].as_f64().unwrap() > 0.0);
    // An image that cannot be read: one failure record per method (with
    // the method, as the README's schema has it), the others go on, exit 1.
    let missing = tmp.path().join("missing.png");
    cli()
        .args(["constancy", "estimate"])
        .arg(test.join("s00.png"))
        .arg(&missing)
        .arg(test.join("s01.png"))
        .args(["--method", "ffcc,grey-world", "--model"])
        .arg(&model)
        .arg("--json")
        .arg(&json)
        .arg("--force")
        .assert()
        .code(1)
        .stderr(
            predicates::str::contains("photoform: error: ")
                .and(predicates::str::contains("missing.png")),
        );
    let e: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = e["estimates"].as_array().unwrap();
    assert_eq!(rows.len(), 6);
    for (row, method) in rows[2..4].iter().zip(["ffcc(m.pfcc)", "grey-world"]) {
        assert_eq!(row["image"], missing.display().to_string());
        assert_eq!(row["method"], method);
        assert!(
            row["error"].as_str().unwrap().contains("missing.png"),
            "{row}"
        );
        assert!(row.get("illuminant").is_none());
    }
    assert!(rows[4]["illuminant"].is_array() && rows[5]["illuminant"].is_array());
    // Evaluate on held-out scenes: ffcc beats grey-world by far.
    let ej = tmp.path().join("ev.json");
    cli()
        .args(["constancy", "evaluate"])
        .arg(&test)
        .args(["--method", "grey-world,ffcc", "--model"])
        .arg(&model)
        .arg("--json")
        .arg(&ej)
        .assert()
        .success();
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&ej).unwrap()).unwrap();
    let (gw, ff) = (
        v["methods"][0]["stats"]["mean"].as_f64().unwrap(),
        v["methods"][1]["stats"]["mean"].as_f64().unwrap(),
    );
    assert!(ff < 1.5 && gw > 4.0 * ff, "grey-world {gw}, ffcc {ff}");
    // Correct with it.
    let out = tmp.path().join("out");
    cli()
        .args(["constancy", "correct"])
        .arg(test.join("s02.png"))
        .args(["--method", "ffcc", "--model"])
        .arg(&model)
        .arg("-o")
        .arg(&out)
        .arg("-q")
        .assert()
        .success();
    assert!(out.join("s02_corrected.png").is_file());
    // The built-in model needs no --model.
    cli()
        .args(["constancy", "estimate"])
        .arg(test.join("s00.png"))
        .args(["--method", "ffcc"])
        .assert()
        .success()
        .stdout(predicates::str::contains("ffcc(built-in)"));
    // Bad models and misuse are clear errors.
    let junk = tmp.path().join("junk.pfcc");
    std::fs::write(&junk, b"hello").unwrap();
    cli()
        .args(["constancy", "estimate"])
        .arg(test.join("s00.png"))
        .args(["--method", "ffcc", "--model"])
        .arg(&junk)
        .assert()
        .failure()
        .stderr(predicates::prelude::PredicateBooleanExt::and(
            predicates::str::contains("junk.pfcc"),
            predicates::str::contains("not a photoform FFCC model"),
        ));
    let mut cut = std::fs::read(&model).unwrap();
    cut.truncate(cut.len() - 100);
    std::fs::write(&junk, &cut).unwrap();
    cli()
        .args(["constancy", "estimate"])
        .arg(test.join("s00.png"))
        .args(["--method", "ffcc", "--model"])
        .arg(&junk)
        .assert()
        .failure()
        .stderr(predicates::str::contains("checksum"));
    cli()
        .args(["constancy", "estimate"])
        .arg(test.join("s00.png"))
        .args(["--method", "grey-world", "--model"])
        .arg(&model)
        .assert()
        .failure()
        .stderr(predicates::str::contains(
            "--model is the model of --method ffcc",
        ));
    cli()
        .args(["constancy", "train"])
        .arg(&train)
        .arg("-o")
        .arg(tmp.path().join("x.pfcc"))
        .args(["--bins", "48"])
        .assert()
        .failure()
        .stderr(predicates::str::contains("--bins"));
    assert!(
        !tmp.path().join("x.pfcc").exists(),
        "a refused training wrote its output"
    );
}

// ---- colour ----------------------------------------------------------------

#[test]
fn colour_convert_writes_outputs_and_round_trips() {
    let tmp = tempfile::tempdir().unwrap();
    let img = image::RgbImage::from_fn(37, 23, |x, y| {
        image::Rgb([(x * 7) as u8, (y * 11) as u8, ((x * y) % 256) as u8])
    });
    let good = tmp.path().join("pic.png");
    img.save(&good).unwrap();
    let bad = tmp.path().join("broken.png");
    std::fs::write(&bad, b"nope").unwrap();
    let out = tmp.path().join("out");
    let a = cli()
        .args(["colour", "convert"])
        .arg(&good)
        .arg(&bad)
        .args(["--to", "hsv", "-q", "-o"])
        .arg(&out)
        .assert()
        .code(1);
    let stderr = String::from_utf8_lossy(&a.get_output().stderr).into_owned();
    assert!(
        stderr.contains("broken.png") && stderr.contains("cannot decode"),
        "{stderr}"
    );
    for f in [
        "pic_hsv.png",
        "pic_hsv_H.png",
        "pic_hsv_S.png",
        "pic_hsv_V.png",
        "pic_hsv_sheet.png",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    // The converted file is 16-bit; V is max(R, G, B).
    let hsv = read_image(&out.join("pic_hsv.png"), &ReadOptions::default()).unwrap();
    assert_eq!(hsv.bits, 16);
    let p = img.get_pixel(20, 10).0;
    let v = *p.iter().max().unwrap() as f32 / 255.0;
    assert!((hsv.data[[10, 20, 2]] - v).abs() < 1e-4);
    // The sheet holds the original and three channel tiles side by side.
    let sheet = image::open(out.join("pic_hsv_sheet.png")).unwrap();
    assert!(sheet.width() > 4 * 37 && sheet.height() > 23);
    // Back to RGB from the 16-bit HSV file: within one 8-bit level.
    let back = tmp.path().join("back");
    cli()
        .args(["colour", "convert"])
        .arg(out.join("pic_hsv.png"))
        .args(["--from", "hsv", "--to", "rgb", "-o"])
        .arg(&back)
        .assert()
        .success();
    let rgb = read_image(&back.join("pic_hsv_rgb.png"), &ReadOptions::default()).unwrap();
    let orig = read_image(&good, &ReadOptions::default()).unwrap();
    let err = rgb
        .data
        .iter()
        .zip(orig.data.iter())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(err <= 1.0 / 255.0, "{err}");
    // The 16-bit files of spaces without an integer form (their float form
    // in [0, 1]) go back too: linear, and scikit-image's HSV (hue 0..1).
    for (space, preset) in [
        ("linear", "default"),
        ("srgb", "default"),
        ("hsv", "skimage"),
    ] {
        let (fwd, bk) = (
            tmp.path().join(format!("f-{space}")),
            tmp.path().join(format!("b-{space}")),
        );
        cli()
            .args(["colour", "convert"])
            .arg(&good)
            .args(["--to", space, "--preset", preset, "--no-sheet", "-o"])
            .arg(&fwd)
            .assert()
            .success();
        let file = fwd.join(format!("pic_{space}.png"));
        assert_eq!(
            read_image(&file, &ReadOptions::default()).unwrap().bits,
            16,
            "{space}"
        );
        cli()
            .args(["colour", "convert"])
            .arg(&file)
            .args(["--from", space, "--preset", preset, "--to", "rgb", "-o"])
            .arg(&bk)
            .assert()
            .success();
        let rgb = read_image(
            &bk.join(format!("pic_{space}_rgb.png")),
            &ReadOptions::default(),
        )
        .unwrap();
        let err = rgb
            .data
            .iter()
            .zip(orig.data.iter())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(rgb.bits == 16 && err <= 1.0 / 255.0, "{space}: {err}");
    }
    // Signed spaces go to EXR; the grey variants side by side.
    cli()
        .args(["colour", "convert"])
        .arg(&good)
        .args(["--to", "opponent", "-o"])
        .arg(&out)
        .assert()
        .success();
    assert!(out.join("pic_opponent.exr").is_file());
    cli()
        .args(["colour", "convert"])
        .arg(&good)
        .args(["--to", "greys", "-o"])
        .arg(&out)
        .assert()
        .success();
    for g in ["lightness", "average", "luminosity", "bt601", "bt709"] {
        assert!(out.join(format!("pic_grey-{g}.png")).is_file(), "{g}");
    }
    assert!(out.join("pic_greys_sheet.png").is_file());
    // Usage errors: exit 2 with the reason.
    for (args, needle) in [
        (vec!["--to", "cmyk"], "unknown colour space"),
        (vec!["--from", "grey", "--to", "rgb"], "no inverse"),
        (vec!["--to", "hsv", "--preset", "matlab"], "preset"),
        (vec!["--from", "hsv", "--to", "lab"], "one side must be rgb"),
    ] {
        cli()
            .args(["colour", "convert"])
            .arg(&good)
            .args(&args)
            .arg("-o")
            .arg(&out)
            .assert()
            .code(2)
            .stderr(predicates::str::contains(needle));
    }
}

// ---- intrinsic -------------------------------------------------------------

#[test]
fn intrinsic_compose_recolour_decompose() {
    let tmp = tempfile::tempdir().unwrap();
    // Two colour patches under a smooth shading.
    let albedo = image::RgbImage::from_fn(60, 40, |x, _| {
        if x < 30 {
            image::Rgb([200, 100, 50])
        } else {
            image::Rgb([40, 90, 200])
        }
    });
    let shading = image::GrayImage::from_fn(60, 40, |x, y| {
        image::Luma([(120.0 + 100.0 * ((x + y) as f32 / 100.0)) as u8])
    });
    let (a, s) = (tmp.path().join("a.png"), tmp.path().join("s.png"));
    albedo.save(&a).unwrap();
    shading.save(&s).unwrap();
    let out = tmp.path().join("img.png");
    cli()
        .args(["intrinsic", "compose", "--albedo"])
        .arg(&a)
        .arg("--shading")
        .arg(&s)
        .arg("-o")
        .arg(&out)
        .assert()
        .success();
    let img = read_image(&out, &ReadOptions::default()).unwrap();
    assert_eq!(img.bits, 8);
    let want = 200.0 / 255.0 * (shading.get_pixel(5, 5).0[0] as f32 / 255.0);
    assert!((img.data[[5, 5, 0]] - want).abs() <= 0.5 / 255.0 + 1e-6);
    // The dominant colour is the larger patch (ties: deterministic).
    let rec = tmp.path().join("rec");
    let o = cli()
        .args(["intrinsic", "recolour", "--albedo"])
        .arg(&a)
        .arg("--shading")
        .arg(&s)
        .args(["--colour", "0,255,0", "-o"])
        .arg(&rec)
        .assert()
        .success();
    assert!(String::from_utf8_lossy(&o.get_output().stdout).contains("material colour"));
    for f in [
        "recoloured.png",
        "side_by_side.png",
        "albedo_recoloured.png",
    ] {
        assert!(rec.join(f).is_file(), "{f}");
    }
    // Retinex on the composed image: albedo and shading files.
    let dec = tmp.path().join("dec");
    cli()
        .args(["intrinsic", "decompose"])
        .arg(&out)
        .arg("-o")
        .arg(&dec)
        .assert()
        .success();
    for f in ["img_albedo.exr", "img_albedo.png", "img_shading.png"] {
        assert!(dec.join(f).is_file(), "{f}");
    }
    // Bad input: sizes differ; colour out of range; weiss with one image.
    let small = tmp.path().join("small.png");
    image::GrayImage::new(10, 10).save(&small).unwrap();
    cli()
        .args(["intrinsic", "compose", "--albedo"])
        .arg(&a)
        .arg("--shading")
        .arg(&small)
        .arg("-o")
        .arg(tmp.path().join("x.png"))
        .assert()
        .code(2)
        .stderr(predicates::str::contains("10x10"));
    assert!(!tmp.path().join("x.png").exists());
    // An output named for another format is refused before anything is
    // written (it used to get PNG bytes under a .jpg name).
    for name in ["x.jpg", "x.PNG.tif", "x"] {
        cli()
            .args(["intrinsic", "compose", "--albedo"])
            .arg(&a)
            .arg("--shading")
            .arg(&s)
            .arg("-o")
            .arg(tmp.path().join(name))
            .assert()
            .code(2)
            .stderr(predicates::str::contains(".png (8 or 16 bits) or .exr"));
        assert!(!tmp.path().join(name).exists(), "{name}");
    }
    cli()
        .args(["intrinsic", "recolour", "--albedo"])
        .arg(&a)
        .arg("--shading")
        .arg(&s)
        .args(["--colour", "0,300,0", "-o"])
        .arg(&rec)
        .assert()
        .code(2)
        .stderr(predicates::str::contains("0..255"));
    cli()
        .args(["intrinsic", "decompose", "--method", "weiss"])
        .arg(&out)
        .arg("-o")
        .arg(&dec)
        .assert()
        .code(2)
        .stderr(predicates::str::contains("at least 2"));
}

#[test]
fn a_closed_stdout_ends_quietly() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("d");
    render_to(&data, &[]);
    let other = tmp.path().join("e");
    render_to(&other, &[]);
    let out = tmp.path().join("out");
    let mut child = std::process::Command::new(assert_cmd::cargo::cargo_bin("photoform"))
        .arg("ps")
        .arg(&data)
        .arg(&other)
        .arg("-o")
        .arg(&out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take()); // as `| head -0`
    let done = child.wait_with_output().unwrap();
    assert!(done.status.success(), "{:?}", done.status);
    assert!(
        done.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    assert!(out.join("d/summary.json").is_file() && out.join("e/summary.json").is_file());
}

#[test]
fn benchmark_scores_methods_and_writes_its_tables() {
    let d = tempfile::tempdir().unwrap();
    let render = |dir: &Path, extra: &[&str]| {
        cli()
            .args([
                "render",
                "--size",
                "64",
                "--lights",
                "16",
                "--elevation",
                "40",
                "-q",
                "-o",
            ])
            .arg(dir)
            .args(extra)
            .assert()
            .success();
    };
    let scene = d.path().join("shiny");
    render(&scene, &["--specular", "0.8", "--shininess", "60"]);
    let plain = d.path().join("plain");
    render(&plain, &[]);
    // A folder without ground truth: reported, the rest benchmarked (exit 1).
    let bare = d.path().join("bare");
    render(&bare, &[]);
    std::fs::remove_file(bare.join("normals_gt.png")).unwrap();
    let out = d.path().join("bench");
    let a = cli()
        .arg("benchmark")
        .args([&scene, &plain, &bare])
        .args([
            "--method",
            "least-squares,trimmed",
            "--method",
            "lobes",
            "-o",
        ])
        .arg(&out)
        .assert()
        .code(1);
    let stdout = String::from_utf8_lossy(&a.get_output().stdout).into_owned();
    let stderr = String::from_utf8_lossy(&a.get_output().stderr).into_owned();
    assert!(
        stderr.contains("bare") && stderr.contains("ground-truth"),
        "{stderr}"
    );
    assert!(
        stdout.contains("| shiny |") && stdout.contains("**average**"),
        "{stdout}"
    );
    let md = std::fs::read_to_string(out.join("benchmark.md")).unwrap();
    assert!(stdout.starts_with(md.trim()), "{stdout}");
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("benchmark.json")).unwrap())
            .unwrap();
    let results = j["results"].as_array().unwrap();
    assert_eq!(results.len(), 6);
    let get = |ds: &str, m: &str| {
        results
            .iter()
            .find(|r| r["dataset"] == ds && r["method"] == m)
            .unwrap()
    };
    for r in results {
        for k in ["mean", "median", "seconds"] {
            assert!(r[k].as_f64().unwrap() >= 0.0, "{r}");
        }
    }
    // Lambertian with attached shadows: the robust methods are near exact;
    // the shiny scene separates them further.
    assert!(get("plain", "trimmed")["mean"].as_f64().unwrap() < 0.1);
    let ls = get("shiny", "least-squares")["mean"].as_f64().unwrap();
    let lobes = get("shiny", "lobes")["mean"].as_f64().unwrap();
    assert!(lobes < 0.5 * ls, "lobes {lobes} vs least squares {ls}");
    assert_eq!(j["failed"][0][0], "bare");
    for m in ["least-squares", "trimmed", "lobes"] {
        let p = out.join("shiny").join(format!("{m}-error.png"));
        let img = read_image(&p, &ReadOptions::default()).unwrap();
        // The picture and its scale bar beside it.
        assert!(img.data.dim().1 > 48, "{}", p.display());
    }
    // Unknown methods are usage errors naming the flag.
    let a = cli()
        .arg("benchmark")
        .arg(&plain)
        .args(["--method", "magic", "-o"])
        .arg(d.path().join("b2"))
        .assert()
        .code(2);
    let err = String::from_utf8_lossy(&a.get_output().stderr).into_owned();
    assert!(err.contains("--method") && err.contains("magic"), "{err}");
    assert!(!d.path().join("b2").exists());
}

/// `--images` and `--spread` choose the images, listed in summary.json;
/// `--mask auto` writes the mask it used; bad lists are clear errors.
#[test]
fn image_subsets_and_automatic_masks() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("scene");
    cli()
        .args(["render", "--size", "48x40", "--lights", "20", "-o"])
        .arg(&data)
        .assert()
        .success();
    let out = tmp.path().join("out");
    let run = |name: &str, extra: &[&str]| {
        cli()
            .arg("ps")
            .arg(&data)
            .arg("-o")
            .arg(out.join(name))
            .args(extra)
            .arg("--quiet")
            .assert()
    };
    run("spread", &["--spread", "8"]).success();
    let s = summary(&out.join("spread/scene"));
    assert_eq!(s["images"], 8);
    let sel = s["selected"].as_array().unwrap();
    assert_eq!(sel.len(), 8);
    assert!(
        sel.iter()
            .all(|x| x["direction"].as_array().unwrap().len() == 3)
    );
    run("some", &["--images", "0-4,7"]).success();
    let s = summary(&out.join("some/scene"));
    assert_eq!(s["images"], 6);
    // 0-based indices: index 7 is the eighth image.
    assert_eq!(s["selected"][5]["image"], "008.png");
    // A rendered scene has its own mask; --mask auto replaces it and is written.
    assert_eq!(s["mask"], "dataset");
    run("auto", &["--mask", "auto"]).success();
    let s = summary(&out.join("auto/scene"));
    assert_eq!(s["mask"], "auto");
    assert!(out.join("auto/scene/mask.png").is_file());
    run("none", &["--mask", "none"]).success();
    assert_eq!(summary(&out.join("none/scene"))["mask"], "none");
    // Errors: out of range (the dataset fails), malformed lists (usage).
    run("bad1", &["--images", "0-2,99"])
        .code(1)
        .stderr(predicates::str::contains("index 99 is out of range"));
    for bad in ["3-1", "a,b", "1,1"] {
        run("bad2", &["--images", bad]).code(2);
    }
    run("bad3", &["--spread", "2"])
        .code(1)
        .stderr(predicates::str::contains("--spread 2"));
    run("bad4", &["--mask", "/no/such.png"])
        .code(2)
        .stderr(predicates::str::contains("--mask /no/such.png"));
}

/// `--max-memory` below the in-memory need: staged, solved in bands, and
/// the same files bit for bit as the in-memory run.
#[test]
fn max_memory_bands_equal_the_in_memory_run() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("big");
    cli()
        .args([
            "render", "--shape", "bumps", "--size", "400x300", "--lights", "60", "-q", "-o",
        ])
        .arg(&data)
        .assert()
        .success();
    // "dataset": the render's mask.png, the stack staged packed to it.
    // lobes' profile passes (one by default): one profile from the sums
    // of every band; its neighbour pass reads the previous pass's normals.
    for (case, (method, mask, flags)) in [
        ("least-squares", "none", &[][..]),
        ("cauchy", "auto", &[]),
        ("lobes", "dataset", &["--lobe-propagate", "1"]),
        ("lobes", "none", &["--lobe-profile", "2"]),
    ]
    .into_iter()
    .enumerate()
    {
        let run = |name: &str, extra: &[&str]| -> PathBuf {
            let out = tmp.path().join(format!("{name}-{case}-{method}-{mask}"));
            cli()
                .arg("ps")
                .arg(&data)
                .args(["-q", "--method", method])
                .args(flags)
                .args(if mask == "dataset" {
                    vec![]
                } else {
                    vec!["--mask", mask]
                })
                .args(["--outputs", "normals-exr,albedo,error"])
                .args(extra)
                .arg("-o")
                .arg(&out)
                .assert()
                .success();
            out.join("big")
        };
        let a = run("memory", &[]);
        let b = run("bands", &["--max-memory", "12M"]);
        let (sa, sb) = (summary(&a), summary(&b));
        let note = sb["note"].as_str().unwrap_or("");
        assert!(note.contains("bands"), "{method} {mask}: not banded: {sb}");
        assert!(
            sa.get("note")
                .is_none_or(|n| !n.as_str().unwrap_or("").contains("bands"))
        );
        for f in ["normals.exr", "albedo.png", "error.png"] {
            assert_eq!(
                std::fs::read(a.join(f)).unwrap(),
                std::fs::read(b.join(f)).unwrap(),
                "{method} {mask}: {f} differs"
            );
        }
        for k in [
            "pixels_solved",
            "pixels_unsolved",
            "angular_error_deg",
            "mask",
            "mask_threshold",
            "diffuse_profile",
        ] {
            assert_eq!(sa[k], sb[k], "{method} {mask}: {k}");
        }
        assert_eq!(
            sa["diffuse_profile"].as_array().map(Vec::len),
            (method == "lobes").then_some(9),
            "{method} {mask}: {}",
            sa["diffuse_profile"]
        );
    }
    // low-rank cannot run in bands; a budget below the outputs is refused.
    for (extra, needle) in [
        (
            &["--method", "low-rank", "--max-memory", "12M"][..],
            "low-rank",
        ),
        (&["--max-memory", "5M"][..], "too small"),
        (&["--max-memory", "lots"][..], "--max-memory"),
        (&["--max-memory", "12M", "--reject"][..], "--reject"),
    ] {
        let out = tmp.path().join("refused");
        let assert = cli()
            .arg("ps")
            .arg(&data)
            .args(["-q", "--mask", "none"])
            .args(extra)
            .arg("-o")
            .arg(&out)
            .assert()
            .failure();
        let err = String::from_utf8_lossy(&assert.get_output().stderr).into_owned();
        assert!(err.contains(needle), "{extra:?}: {err}");
        assert!(!out.join("big").exists());
    }
}

#[test]
fn constancy_evaluate_measures_the_rest_when_one_image_fails() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("set");
    std::fs::create_dir(&ds).unwrap();
    for (name, k) in [("a.png", 0u32), ("b.png", 1), ("c.png", 2)] {
        image::RgbImage::from_fn(20, 20, |x, y| {
            image::Rgb([(40 + x * 5) as u8, (50 + y * 4) as u8, (60 + 30 * k) as u8])
        })
        .save(ds.join(name))
        .unwrap();
    }
    // All black: nothing to estimate from.
    image::RgbImage::new(20, 20)
        .save(ds.join("dark.png"))
        .unwrap();
    std::fs::write(
        ds.join("illuminants.csv"),
        "file,r,g,b\na.png,1,1,1\ndark.png,1,1,1\nb.png,0.5,1,0.8\nc.png,1,0.9,0.7\n",
    )
    .unwrap();
    let json = tmp.path().join("r.json");
    let out = cli()
        .args(["constancy", "evaluate"])
        .arg(&ds)
        .args(["--method", "grey-world,white-patch", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("dark.png") && stderr.contains("grey-world"),
        "{stderr}"
    );
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for m in j["methods"].as_array().unwrap() {
        assert_eq!(m["stats"]["count"], 3, "{m}");
        assert_eq!(m["images"].as_array().unwrap().len(), 3);
        let f = m["failures"].as_array().unwrap();
        assert_eq!(f.len(), 1);
        assert_eq!(f[0][0], "dark.png");
        assert!(f[0][1].as_str().unwrap().contains("dark.png"), "{f:?}");
    }
    // Training cannot leave the image out: it stops, naming the file.
    let model = tmp.path().join("m.pfcc");
    cli()
        .args(["constancy", "train"])
        .arg(&ds)
        .arg("-o")
        .arg(&model)
        .assert()
        .code(2)
        .stderr(predicates::prelude::PredicateBooleanExt::and(
            predicates::str::contains("dark.png"),
            predicates::str::contains("no usable pixel"),
        ));
    assert!(!model.exists());
}

#[test]
fn a_memory_limit_that_does_not_parse_is_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    let out = cli()
        .env("PHOTOFORM_MAX_MEMORY", "abc")
        .args(["render", "--size", "16", "--lights", "3", "-o"])
        .arg(tmp.path().join("r"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("PHOTOFORM_MAX_MEMORY=\"abc\"") && stderr.contains("4G"),
        "{stderr}"
    );
    assert!(!tmp.path().join("r").exists());
}

#[test]
fn more_worker_threads_than_cores_is_allowed_with_a_note() {
    let tmp = tempfile::tempdir().unwrap();
    let img = tmp.path().join("a.png");
    image::RgbImage::from_fn(8, 8, |x, y| image::Rgb([40 + x as u8, 60 + y as u8, 80]))
        .save(&img)
        .unwrap();
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let many = (4 * cores).min(1024).to_string();
    let a = cli()
        .args(["--jobs", &many, "constancy", "estimate"])
        .arg(&img)
        .assert()
        .success();
    let err = String::from_utf8_lossy(&a.get_output().stderr).into_owned();
    assert!(
        err.contains(&format!(
            "note: {many} worker threads for the {cores} hardware threads"
        )),
        "{err}"
    );
    // Within twice the cores: no note.
    let a = cli()
        .args(["--jobs", "1", "constancy", "estimate"])
        .arg(&img)
        .assert()
        .success();
    assert!(a.get_output().stderr.is_empty());
}
