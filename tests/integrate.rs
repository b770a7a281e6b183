//! Integrators on analytic surfaces with exact normals: RMS depth error after
//! removing the best constant offset, per method, with the tolerances stated
//! here. `cargo test --release --test integrate -- --nocapture` prints the
//! table.

#![allow(clippy::unwrap_used)]

#[path = "common/mod.rs"]
mod common;

use ndarray::{Array2, Array3};
use photoform::integrate::{Camera, IntegrateOptions, Integration, Intrinsics, depth_from_normals};

/// Normals of a height field given its analytic gradient, x = column, y = -row.
fn normals_from(h: usize, w: usize, grad: impl Fn(f64, f64) -> (f64, f64)) -> Array3<f32> {
    let mut n = Array3::zeros((h, w, 3));
    for r in 0..h {
        for c in 0..w {
            let (zx, zy) = grad(c as f64, -(r as f64));
            let l = (zx * zx + zy * zy + 1.0).sqrt();
            n[[r, c, 0]] = (-zx / l) as f32;
            n[[r, c, 1]] = (-zy / l) as f32;
            n[[r, c, 2]] = (1.0 / l) as f32;
        }
    }
    n
}

fn rms_after_offset(z: &Array2<f32>, truth: &Array2<f64>, mask: &Array2<bool>) -> f64 {
    let pairs: Vec<(f64, f64)> = z
        .indexed_iter()
        .filter(|((r, c), v)| mask[[*r, *c]] && v.is_finite() && truth[[*r, *c]].is_finite())
        .map(|((r, c), v)| (*v as f64, truth[[r, c]]))
        .collect();
    common::rms_after_offset(&pairs)
}

fn run(normals: &Array3<f32>, mask: &Array2<bool>, method: Integration) -> Array2<f32> {
    depth_from_normals(
        normals.view(),
        Some(mask.view()),
        &IntegrateOptions::with_method(method),
    )
    .unwrap()
    .depth
}

/// Runs every method, prints the table, returns the RMS per method.
fn table(
    name: &str,
    normals: &Array3<f32>,
    mask: &Array2<bool>,
    truth: &Array2<f64>,
) -> Vec<(Integration, f64)> {
    let out: Vec<(Integration, f64)> = Integration::ALL
        .iter()
        .map(|&m| (m, rms_after_offset(&run(normals, mask, m), truth, mask)))
        .collect();
    let row: Vec<String> = out
        .iter()
        .map(|(m, e)| format!("{}={:.4}", m.name(), e))
        .collect();
    eprintln!("{name}: RMS {}", row.join(" "));
    out
}

fn get(t: &[(Integration, f64)], m: Integration) -> f64 {
    t.iter().find(|(x, _)| *x == m).unwrap().1
}

#[test]
fn gaussian_bumps_on_a_rectangle() {
    let (h, w) = (96, 128);
    let bumps = [
        (40.0, -30.0, 12.0, 8.0),
        (90.0, -60.0, 16.0, -6.0),
        (70.0, -20.0, 9.0, 4.0),
    ];
    let f = |x: f64, y: f64| {
        bumps
            .iter()
            .map(|&(cx, cy, s, a)| {
                a * (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * s * s)).exp()
            })
            .sum::<f64>()
    };
    let g = |x: f64, y: f64| {
        bumps.iter().fold((0.0, 0.0), |(gx, gy), &(cx, cy, s, a)| {
            let e = a * (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * s * s)).exp();
            (gx - e * (x - cx) / (s * s), gy - e * (y - cy) / (s * s))
        })
    };
    let n = normals_from(h, w, g);
    let truth = Array2::from_shape_fn((h, w), |(r, c)| f(c as f64, -(r as f64)));
    let mask = Array2::from_elem((h, w), true);
    let t = table("bumps", &n, &mask, &truth);
    // Heights up to 8 px. Tolerances: least squares within 0.02 px, paths 0.05, Fourier 0.15
    // (periodic: the bumps do not vanish at the border).
    for (m, tol) in [
        (Integration::Poisson, 0.02),
        (Integration::Masked, 0.02),
        (Integration::Discontinuity, 0.05),
        (Integration::Average, 0.05),
        (Integration::FrankotChellappa, 0.15),
    ] {
        assert!(get(&t, m) < tol, "{m}: {}", get(&t, m));
    }
    // On a full rectangle the DCT and the sparse solver solve the same system.
    let a = run(&n, &mask, Integration::Poisson);
    let b = run(&n, &mask, Integration::Masked);
    let diff = a
        .iter()
        .zip(b.iter())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(diff < 1e-3, "poisson vs masked {diff}");
}

#[test]
fn sphere_cap_on_a_disc() {
    let (h, w, rad) = (101, 101, 45.0);
    let (cx, cy) = (50.0, -50.0);
    let inside =
        |x: f64, y: f64| (x - cx).powi(2) + (y - cy).powi(2) < (0.9 * rad) * (0.9f64 * rad);
    let z = |x: f64, y: f64| {
        (rad * rad - (x - cx).powi(2) - (y - cy).powi(2))
            .max(0.0)
            .sqrt()
    };
    let n = normals_from(h, w, |x, y| {
        let zz = z(x, y).max(1e-3);
        (-(x - cx) / zz, -(y - cy) / zz)
    });
    let mask = Array2::from_shape_fn((h, w), |(r, c)| inside(c as f64, -(r as f64)));
    let truth = Array2::from_shape_fn((h, w), |(r, c)| z(c as f64, -(r as f64)));
    let t = table("sphere cap on disc", &n, &mask, &truth);
    // Cap height ~25 px with slopes up to 2: the mask-aware methods within 0.1 px.
    assert!(get(&t, Integration::Masked) < 0.1, "{t:?}");
    assert!(get(&t, Integration::Discontinuity) < 0.1, "{t:?}");
    // The rectangle methods see gradients 0 outside the disc and bend.
    assert!(
        get(&t, Integration::Poisson) > 5.0 * get(&t, Integration::Masked),
        "{t:?}"
    );
}

#[test]
fn tilted_plane_on_an_l_shaped_mask() {
    let (h, w) = (80, 80);
    let (a, b) = (0.4, -0.25);
    let n = normals_from(h, w, |_, _| (a, b));
    let mask = Array2::from_shape_fn((h, w), |(r, c)| r >= 40 || c < 30);
    let truth = Array2::from_shape_fn((h, w), |(r, c)| a * c as f64 - b * r as f64);
    let t = table("plane on L", &n, &mask, &truth);
    assert!(get(&t, Integration::Masked) < 1e-3, "{t:?}");
    assert!(get(&t, Integration::Discontinuity) < 0.01, "{t:?}");
    assert!(get(&t, Integration::Poisson) > 1.0, "{t:?}");
    assert!(get(&t, Integration::FrankotChellappa) > 1.0, "{t:?}");
    // Two separate components are each integrated on their own.
    let mut two = Array2::from_elem((h, w), false);
    for r in 0..h {
        for c in 0..w {
            two[[r, c]] = !(30..=40).contains(&c);
        }
    }
    let s = depth_from_normals(
        n.view(),
        Some(two.view()),
        &IntegrateOptions::with_method(Integration::Masked),
    )
    .unwrap();
    assert_eq!(s.components, 2);
    let z = &s.depth;
    // Within each component the plane is exact.
    for (c0, c1) in [(0, 29), (41, 79)] {
        let d = (z[[10, c1]] - z[[10, c0]]) as f64;
        assert!((d - a * (c1 - c0) as f64).abs() < 1e-3, "{d}");
    }
}

/// A crack: the right half rises away from the left half towards the top
/// (step height 40 px at the top row, 0 from row 60 down), joined below.
/// (With k = 2 the method needs jumps of several pixel footprints; a
/// 10 px crack smeared over 48 px stays below its threshold.) The
/// normals on either side are smooth; the step is visible only because the
/// two sides are connected at the bottom.
#[test]
fn step_discontinuity_is_kept_by_the_discontinuity_method() {
    let (h, w, top, end) = (96, 96, 40.0, 60.0);
    let step = |r: f64| top * ((end - r) / end).max(0.0);
    let truth = Array2::from_shape_fn((h, w), |(r, c)| if c >= 48 { step(r as f64) } else { 0.0 });
    // dz/dy = -dz/drow = top / end on the rising side above the crack's end.
    let n = normals_from(h, w, |x, y| {
        if x >= 48.0 && -y < end {
            (0.0, top / end)
        } else {
            (0.0, 0.0)
        }
    });
    let mask = Array2::from_elem((h, w), true);
    let t = table("crack (step)", &n, &mask, &truth);
    let (ls, bini) = (
        get(&t, Integration::Masked),
        get(&t, Integration::Discontinuity),
    );
    assert!(bini < 0.25 * ls, "discontinuity {bini} vs masked {ls}");
    let jump = |z: &Array2<f32>| (z[[10, 50]] - z[[10, 45]]) as f64;
    let (kept, smeared) = (
        jump(&run(&n, &mask, Integration::Discontinuity)),
        jump(&run(&n, &mask, Integration::Masked)),
    );
    let want = step(10.0);
    eprintln!("crack at row 10: true step {want:.2}, discontinuity {kept:.2}, masked {smeared:.2}");
    assert!((kept - want).abs() < 0.1 * want, "kept {kept} of {want}");
    assert!(
        (smeared - want).abs() > 0.3 * want,
        "masked {smeared} of {want}"
    );
}

#[test]
fn perspective_plane_and_sphere() {
    // Depth Z along the optical axis; normals from the 3-d surface.
    let k = Intrinsics {
        fx: 500.0,
        fy: 520.0,
        cx: 40.0,
        cy: 30.0,
    };
    let (h, w) = (60, 80);
    // A plane through (0, 0, 100) with camera-frame normal m: m · P = m · P0.
    let m = [0.2f64, -0.3, -1.0];
    let depth = |r: usize, c: usize| {
        let ray = [(c as f64 - k.cx) / k.fx, (r as f64 - k.cy) / k.fy, 1.0];
        let num = m[2] * 100.0;
        num / (m[0] * ray[0] + m[1] * ray[1] + m[2] * ray[2])
    };
    let len = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
    // Our frame: x right, y up, z towards the camera = (X, -Y, -Z).
    let n = Array3::from_shape_fn((h, w, 3), |(_, _, ch)| {
        ([m[0], -m[1], -m[2]][ch] / len) as f32
    });
    let mask = Array2::from_elem((h, w), true);
    let truth = Array2::from_shape_fn((h, w), |(r, c)| depth(r, c));
    for method in [
        Integration::Masked,
        Integration::Poisson,
        Integration::Discontinuity,
        Integration::Average,
    ] {
        let opts = IntegrateOptions {
            method,
            camera: Camera::Perspective(k),
            ..Default::default()
        };
        let s = depth_from_normals(n.view(), Some(mask.view()), &opts).unwrap();
        // Up to scale: compare log depths after the offset.
        let logz = s.depth.mapv(|v| v.ln());
        let rms = rms_after_offset(&logz, &truth.mapv(f64::ln), &mask);
        assert!(rms < 1e-4, "{method}: log-depth RMS {rms}");
    }
}

#[test]
fn bad_input_is_reported() {
    let n = normals_from(8, 8, |_, _| (0.1, 0.2));
    let empty = Array2::from_elem((8, 8), false);
    let e =
        depth_from_normals(n.view(), Some(empty.view()), &IntegrateOptions::default()).unwrap_err();
    assert!(e.to_string().contains("no valid pixel"), "{e}");
    let wrong = Array2::from_elem((7, 8), true);
    let e =
        depth_from_normals(n.view(), Some(wrong.view()), &IntegrateOptions::default()).unwrap_err();
    assert!(e.to_string().starts_with("mask:"), "{e}");
    // NaN and grazing normals leave the mask.
    let mut bad = n.clone();
    bad[[2, 2, 0]] = f32::NAN;
    bad[[3, 3, 2]] = 0.0;
    let s = depth_from_normals(
        bad.view(),
        None,
        &IntegrateOptions::with_method(Integration::Masked),
    )
    .unwrap();
    assert!(!s.mask[[2, 2]] && !s.mask[[3, 3]] && s.depth[[2, 2]].is_nan());
    assert_eq!(s.mask.iter().filter(|&&m| m).count(), 62);
    let opts = IntegrateOptions {
        camera: Camera::Orthographic { pixel_pitch: 0.0 },
        ..Default::default()
    };
    assert!(depth_from_normals(n.view(), None, &opts).is_err());
    let opts = IntegrateOptions {
        k: -1.0,
        ..Default::default()
    };
    assert!(depth_from_normals(n.view(), None, &opts).is_err());
    assert!(Intrinsics::from_matrix([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]]).is_err());
    assert!("spiral".parse::<Integration>().is_err());
}
