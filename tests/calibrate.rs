//! Light calibration from spheres on rendered scenes with known lights.

use ndarray::{Array2, Axis};
use photoform::photometric::{
    Lights, MatteShape, MirrorSphereOptions, RenderOptions, Shape, calibrate_mirror_sphere,
    fit_circle, matte_intensities, render, render_mirror_sphere,
};

/// A small deterministic generator (SplitMix64) in [0, 1).
struct Gen(u64);
impl Gen {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// `n` lights at random azimuths and elevations in [20, 80] degrees.
fn random_lights(n: usize, seed: u64) -> Vec<[f64; 3]> {
    let mut g = Gen(seed);
    (0..n)
        .map(|_| {
            let az = g.next() * std::f64::consts::TAU;
            let el = (20.0 + 60.0 * g.next()).to_radians();
            [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()]
        })
        .collect()
}

fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    let d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let (la, lb) = (
        (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt(),
        (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt(),
    );
    (d / (la * lb)).clamp(-1.0, 1.0).acos().to_degrees()
}

#[test]
fn mirror_sphere_gives_the_lights_within_a_third_of_a_degree() {
    let truth = random_lights(20, 7);
    let lights = Lights::new(&truth).unwrap();
    let opts = MirrorSphereOptions {
        height: 240,
        width: 260,
        centre: Some((131.3, 117.6)),
        radius: 95.4,
        ..Default::default()
    };
    let (mut images, mask) = render_mirror_sphere(&lights, &opts).unwrap();
    // Stray bright pixels (dust, hot pixels) on the sphere in every image.
    let mut g = Gen(99);
    for mut img in images.outer_iter_mut() {
        for _ in 0..6 {
            let (r, c) = (
                (70.0 + 90.0 * g.next()) as usize,
                (85.0 + 90.0 * g.next()) as usize,
            );
            img[[r, c, 0]] = 1.0;
        }
    }
    // The highlights are saturated blobs, as in real captures.
    assert!(
        images
            .outer_iter()
            .all(|im| im.iter().filter(|&&v| v >= 1.0).count() > 6)
    );
    let cal = calibrate_mirror_sphere(images.view(), mask.view()).unwrap();
    assert!((cal.circle.cx - 131.3).abs() < 0.1, "{:?}", cal.circle);
    assert!((cal.circle.cy - 117.6).abs() < 0.1, "{:?}", cal.circle);
    assert!((cal.circle.radius - 95.4).abs() < 0.2, "{:?}", cal.circle);
    let errs: Vec<f64> = cal
        .directions
        .iter()
        .zip(&truth)
        .map(|(a, b)| angle_deg(*a, *b))
        .collect();
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    let max = errs.iter().cloned().fold(0.0, f64::max);
    eprintln!("mirror sphere, 20 lights: mean error {mean:.3} deg, max {max:.3} deg");
    assert!(mean < 0.3, "mean error {mean:.3} deg: {errs:?}");
    assert!(max < 0.8, "max error {max:.3} deg: {errs:?}");
}

#[test]
fn the_light_is_the_reflection_not_the_sphere_normal() {
    // A light 30 degrees above the horizon, to the right: the highlight's
    // normal is halfway (60 degrees from the camera), the light 60 degrees
    // from it again.
    let l = [30f64.to_radians().cos(), 0.0, 30f64.to_radians().sin()];
    let lights = Lights::new(&[l, [0.0, 0.3, 1.0], [-0.3, 0.0, 1.0]]).unwrap();
    let (images, mask) = render_mirror_sphere(&lights, &MirrorSphereOptions::default()).unwrap();
    let cal = calibrate_mirror_sphere(images.view(), mask.view()).unwrap();
    assert!(
        angle_deg(cal.directions[0], l) < 0.3,
        "{:?}",
        cal.directions[0]
    );
    // The highlight sits right of the centre (x right) at sin(30 deg) of the radius.
    let hl = cal.highlights[0];
    let expect = 30f64.to_radians().sin() * 100.0;
    assert!((hl.x - cal.circle.cx - expect).abs() < 0.5, "{hl:?}");
    // y up: a light from above puts the highlight above the centre (smaller row).
    assert!(cal.highlights[1].y < cal.circle.cy - 5.0);
}

#[test]
fn matte_sphere_gives_relative_intensities_within_one_percent() {
    let truth = random_lights(20, 11);
    let mut g = Gen(5);
    let e: Vec<Vec<f64>> = (0..20)
        .map(|_| {
            let v = 0.5 + g.next();
            vec![v, v * (0.8 + 0.4 * g.next()), v * (0.8 + 0.4 * g.next())]
        })
        .collect();
    let lights = Lights::new(&truth).unwrap().with_intensities(&e).unwrap();
    let scene = render(
        &lights,
        &RenderOptions {
            height: 200,
            width: 200,
            shape: Shape::Sphere { radius: 0.9 },
            albedo: photoform::photometric::Albedo::Rgb([0.6, 0.5, 0.4]),
            ..Default::default()
        },
    )
    .unwrap();
    // Directions as a mirror sphere calibrates them.
    let (mirror, mmask) = render_mirror_sphere(
        &Lights::new(&truth).unwrap(),
        &MirrorSphereOptions::default(),
    )
    .unwrap();
    let cal = calibrate_mirror_sphere(mirror.view(), mmask.view()).unwrap();
    let est = matte_intensities(
        scene.images.view(),
        scene.mask.view(),
        &cal.directions,
        MatteShape::Sphere,
    )
    .unwrap();
    for ch in 0..3 {
        let mean = e.iter().map(|v| v[ch]).sum::<f64>() / 20.0;
        for (k, (a, b)) in est.iter().zip(&e).enumerate() {
            let rel = a[ch] / (b[ch] / mean) - 1.0;
            assert!(
                rel.abs() < 0.01,
                "light {k} channel {ch}: {} vs {}",
                a[ch],
                b[ch] / mean
            );
        }
    }
}

#[test]
fn bad_spheres_are_clear_errors() {
    let lights = Lights::new(&random_lights(4, 3)).unwrap();
    let (images, mask) = render_mirror_sphere(&lights, &MirrorSphereOptions::default()).unwrap();
    // Empty mask, a square, a ring.
    let empty = Array2::from_elem(mask.dim(), false);
    let e = calibrate_mirror_sphere(images.view(), empty.view()).unwrap_err();
    assert!(e.to_string().contains("outline"), "{e}");
    let square = Array2::from_shape_fn(mask.dim(), |(r, c)| {
        (40..200).contains(&r) && (40..200).contains(&c)
    });
    let e = fit_circle(square.view()).unwrap_err();
    assert!(e.to_string().contains("not a disc"), "{e}");
    // A mask of another size.
    let small = Array2::from_elem((10, 10), true);
    assert!(calibrate_mirror_sphere(images.view(), small.view()).is_err());
    // A flat image: no highlight, named by its index.
    let mut flat = images.clone();
    flat.index_axis_mut(Axis(0), 2).fill(0.2);
    let e = calibrate_mirror_sphere(flat.view(), mask.view()).unwrap_err();
    assert!(e.to_string().contains("sphere image 2"), "{e}");
}

#[test]
fn intensities_are_estimated_from_the_images_alone() {
    use photoform::photometric::{SolveOptions, estimate_intensities, solve};
    // Bumps with cast and attached shadows, 24 lights of random intensity.
    let truth = random_lights(24, 21);
    let mut g = Gen(8);
    let e: Vec<Vec<f64>> = (0..24).map(|_| vec![0.4 + 1.2 * g.next()]).collect();
    let lights = Lights::new(&truth).unwrap().with_intensities(&e).unwrap();
    let scene = render(
        &lights,
        &RenderOptions {
            height: 96,
            width: 96,
            shape: Shape::Bumps,
            cast_shadows: true,
            ..Default::default()
        },
    )
    .unwrap();
    let bare = Lights::new(&truth).unwrap();
    let est = estimate_intensities(&scene.images.view(), &bare, None).unwrap();
    let mean = e.iter().map(|v| v[0]).sum::<f64>() / 24.0;
    for (k, (a, b)) in est.iter().zip(&e).enumerate() {
        assert!(
            (a[0] / (b[0] / mean) - 1.0).abs() < 0.005,
            "light {k}: {} vs {}",
            a[0],
            b[0] / mean
        );
        assert_eq!(a[0], a[2]);
    }
    // And the normals come back as with the true intensities.
    let rows: Vec<Vec<f64>> = est.iter().map(|r| vec![r[0]]).collect();
    let out = solve(
        scene.images.view(),
        &bare.clone().with_intensities(&rows).unwrap(),
        Some(scene.mask.view()),
        &SolveOptions::default(),
    )
    .unwrap();
    let truth_out = solve(
        scene.images.view(),
        &lights,
        Some(scene.mask.view()),
        &SolveOptions::default(),
    )
    .unwrap();
    let diff = out
        .normals
        .iter()
        .zip(truth_out.normals.iter())
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(diff < 1e-3, "{diff}");
    // Wrong counts are errors.
    let few = Lights::new(&truth[..5]).unwrap();
    assert!(estimate_intensities(&scene.images.view(), &few, None).is_err());
}

#[test]
fn automatic_mask_finds_the_object_and_fills_its_holes() {
    use photoform::photometric::auto_mask;
    let lights = Lights::new(&random_lights(8, 2)).unwrap();
    let scene = render(
        &lights,
        &RenderOptions {
            height: 120,
            width: 140,
            shape: Shape::Sphere { radius: 0.8 },
            ..Default::default()
        },
    )
    .unwrap();
    let mut images = scene.images.clone();
    // A black hole in the object (a dark mark) and a speck in the background.
    for mut img in images.outer_iter_mut() {
        for r in 55..62 {
            for c in 65..72 {
                img[[r, c, 0]] = 0.0;
            }
        }
        img[[3, 3, 0]] = 0.9;
    }
    let (mask, level) = auto_mask(&images.view()).unwrap();
    assert!(level > 0.0);
    let diff = mask
        .iter()
        .zip(scene.mask.iter())
        .filter(|(a, b)| a != b)
        .count();
    let area = scene.mask.iter().filter(|&&v| v).count();
    // Only grazing rim pixels (shading under 5 % in every image) may differ.
    assert!((diff as f64) < 0.03 * area as f64, "{diff} of {area}");
    assert!(mask[[58, 68]], "the hole is filled");
    assert!(!mask[[3, 3]], "the speck is dropped");
    let black = ndarray::Array4::<f32>::zeros((3, 10, 10, 1));
    assert!(
        auto_mask(&black.view())
            .unwrap_err()
            .to_string()
            .contains("black")
    );
}

#[test]
fn matte_plane_gives_relative_intensities() {
    // A flat grey card facing the camera: i_k = ρ e_k l_z.
    let truth = random_lights(12, 31);
    let mut g = Gen(4);
    let e: Vec<f64> = (0..12).map(|_| 0.5 + g.next()).collect();
    let images = ndarray::Array4::from_shape_fn((12, 30, 40, 1), |(k, _, _, _)| {
        (0.4 * e[k] * truth[k][2]) as f32
    });
    let mask = Array2::from_elem((30, 40), true);
    let est = matte_intensities(images.view(), mask.view(), &truth, MatteShape::Plane).unwrap();
    let mean = e.iter().sum::<f64>() / 12.0;
    for (a, b) in est.iter().zip(&e) {
        assert!(
            (a[0] / (b / mean) - 1.0).abs() < 1e-4,
            "{} vs {}",
            a[0],
            b / mean
        );
    }
}
