//! Synthetic intrinsic-image scenes with known truth: a piecewise-constant
//! coloured albedo (Voronoi cells) on a smooth Lambertian surface.

use crate::error::Result;
use crate::photometric::Lights;
use crate::rng::Rng;
use ndarray::{Array3, Array4};

/// A rendered scene: `images[i] = albedo × shadings[i]`.
#[derive(Debug, Clone)]
pub struct IntrinsicScene {
    /// `(n, h, w, 3)`.
    pub images: Array4<f32>,
    /// `(h, w, 3)`, piecewise constant.
    pub albedo: Array3<f32>,
    /// `(n, h, w)`: `ambient + (1 - ambient) max(0, n · l_i)`.
    pub shadings: Array3<f32>,
    /// Unit normals `(h, w, 3)`.
    pub normals: Array3<f32>,
    /// The lights.
    pub lights: Lights,
}

/// Renders `h x w` with `cells` albedo patches (random colours in
/// [0.15, 0.95]) on a height field of broad bumps, lit from `lights`
/// (`ambient` added to every shading).
///
/// # Errors
/// Never for valid sizes; kept fallible for the lights' validation.
pub fn intrinsic_scene(
    h: usize,
    w: usize,
    cells: usize,
    lights: &Lights,
    ambient: f32,
    seed: u64,
) -> Result<IntrinsicScene> {
    let mut rng = Rng::new(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let seeds: Vec<(f32, f32, [f32; 3])> = (0..cells.max(1))
        .map(|_| {
            let (y, x) = (rng.next_f32() * h as f32, rng.next_f32() * w as f32);
            (y, x, [0, 1, 2].map(|_| 0.15 + 0.8 * rng.next_f32()))
        })
        .collect();
    let albedo = Array3::from_shape_fn((h, w, 3), |(r, x, k)| {
        let nearest = seeds
            .iter()
            .min_by(|a, b| {
                let da = (a.0 - r as f32).powi(2) + (a.1 - x as f32).powi(2);
                let db = (b.0 - r as f32).powi(2) + (b.1 - x as f32).powi(2);
                da.total_cmp(&db)
            })
            .map(|s| s.2[k]);
        nearest.unwrap_or(0.5)
    });
    // Broad Gaussian bumps: z = Σ a exp(-|x - c|² / 2s²).
    let scale = h.min(w).max(1) as f32;
    let bumps: Vec<(f32, f32, f32, f32)> = (0..6)
        .map(|_| {
            (
                rng.next_f32() * h as f32,
                rng.next_f32() * w as f32,
                (0.08 + 0.1 * rng.next_f32()) * scale,
                (0.1 + 0.1 * rng.next_f32()) * scale,
            )
        })
        .collect();
    let grad = |r: f32, x: f32| -> (f32, f32) {
        // (dz/dx, dz/dy) with y up (rows down).
        let (mut p, mut q) = (0.0, 0.0);
        for &(cy, cx, a, s) in &bumps {
            let e = a * (-((r - cy).powi(2) + (x - cx).powi(2)) / (2.0 * s * s)).exp();
            p += -e * (x - cx) / (s * s);
            q += e * (r - cy) / (s * s);
        }
        (p, q)
    };
    let mut normals = Array3::<f32>::zeros((h, w, 3));
    for r in 0..h {
        for x in 0..w {
            let (p, q) = grad(r as f32, x as f32);
            let n = (p * p + q * q + 1.0).sqrt();
            normals[[r, x, 0]] = -p / n;
            normals[[r, x, 1]] = -q / n;
            normals[[r, x, 2]] = 1.0 / n;
        }
    }
    let dirs = lights.directions();
    let n = dirs.len();
    let shadings = Array3::from_shape_fn((n, h, w), |(i, r, x)| {
        let l = dirs[i];
        let d = normals[[r, x, 0]] as f64 * l[0]
            + normals[[r, x, 1]] as f64 * l[1]
            + normals[[r, x, 2]] as f64 * l[2];
        ambient + (1.0 - ambient) * d.max(0.0) as f32
    });
    let images = Array4::from_shape_fn((n, h, w, 3), |(i, r, x, k)| {
        albedo[[r, x, k]] * shadings[[i, r, x]]
    });
    Ok(IntrinsicScene {
        images,
        albedo,
        shadings,
        normals,
        lights: lights.clone(),
    })
}
