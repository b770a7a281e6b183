//! Integration along paths (the exercise's column-major, row-major and average).
//!
//! Each step uses the trapezoid rule on the two pixels' gradients. Steps down
//! a column subtract `q`, since y points to the image top.

use crate::integrate::Gradients;
use ndarray::{Array2, Axis};
use rayon::prelude::*;

fn grad(g: &Array2<f32>, valid: &Array2<bool>, r: usize, c: usize) -> f32 {
    if valid[[r, c]] { g[[r, c]] } else { 0.0 }
}

/// Down the first column with `q`, then along each row with `p`.
pub(super) fn column(g: &Gradients, valid: &Array2<bool>) -> Array2<f32> {
    let (h, w) = g.dim();
    let mut z = Array2::<f32>::zeros((h, w));
    for r in 1..h {
        let step = 0.5 * (grad(&g.q, valid, r - 1, 0) + grad(&g.q, valid, r, 0));
        z[[r, 0]] = z[[r - 1, 0]] - step;
    }
    z.axis_iter_mut(Axis(0))
        .into_par_iter()
        .enumerate()
        .for_each(|(r, mut row)| {
            for c in 1..w {
                let step = 0.5 * (grad(&g.p, valid, r, c - 1) + grad(&g.p, valid, r, c));
                row[c] = row[c - 1] + step;
            }
        });
    z
}

/// Along the first row with `p`, then down each column with `q`.
pub(super) fn row(g: &Gradients, valid: &Array2<bool>) -> Array2<f32> {
    let (h, w) = g.dim();
    let mut z = Array2::<f32>::zeros((h, w));
    for c in 1..w {
        let step = 0.5 * (grad(&g.p, valid, 0, c - 1) + grad(&g.p, valid, 0, c));
        z[[0, c]] = z[[0, c - 1]] + step;
    }
    for r in 1..h {
        for c in 0..w {
            let step = 0.5 * (grad(&g.q, valid, r - 1, c) + grad(&g.q, valid, r, c));
            z[[r, c]] = z[[r - 1, c]] - step;
        }
    }
    z
}

#[cfg(test)]
mod tests {
    use super::super::*;

    /// z = 0.002 (x - 20)² - 0.003 x y + 0.001 y², x = column, y = -row.
    fn quadratic(h: usize, w: usize) -> (Array2<f32>, Gradients) {
        let f = |x: f32, y: f32| 0.002 * (x - 20.0).powi(2) - 0.003 * x * y + 0.001 * y * y;
        let z = Array2::from_shape_fn((h, w), |(r, c)| f(c as f32, -(r as f32)));
        let p = Array2::from_shape_fn((h, w), |(r, c)| {
            let (x, y) = (c as f32, -(r as f32));
            0.004 * (x - 20.0) - 0.003 * y
        });
        let q = Array2::from_shape_fn((h, w), |(r, c)| {
            let (x, y) = (c as f32, -(r as f32));
            -0.003 * x + 0.002 * y
        });
        (z, Gradients::new(p, q).unwrap())
    }

    #[test]
    fn quadratic_integrates_exactly() {
        // The trapezoid rule is exact for quadratics.
        let (truth, g) = quadratic(30, 40);
        for method in Integration::ALL {
            let opts = IntegrateOptions::with_method(method);
            let z = depth_from_gradients(&g, None, &opts).unwrap();
            let mean = truth.mean().unwrap();
            let err = z
                .iter()
                .zip(truth.iter())
                .map(|(a, b)| (a - (b - mean)).abs())
                .fold(0.0f32, f32::max);
            // Periodic Frankot-Chellappa bends at the border (tested on periodic-friendly surfaces).
            if method == Integration::FrankotChellappa {
                continue;
            }
            // The discontinuity method stops its inner solves early (cg_tolerance).
            let tol = if method == Integration::Discontinuity {
                5e-3
            } else {
                1e-3
            };
            assert!(err < tol, "{method}: max error {err}");
        }
    }

    #[test]
    fn mask_and_pitch() {
        let (_, g) = quadratic(10, 10);
        let mut mask = Array2::from_elem((10, 10), true);
        mask[[4, 4]] = false;
        let opts = IntegrateOptions {
            camera: Camera::Orthographic { pixel_pitch: 2.0 },
            ..Default::default()
        };
        let z = depth_from_gradients(&g, Some(mask.view()), &opts).unwrap();
        assert!(z[[4, 4]].is_nan());
        let z1 = depth_from_gradients(&g, Some(mask.view()), &IntegrateOptions::default()).unwrap();
        assert!((z[[0, 0]] - 2.0 * z1[[0, 0]]).abs() < 1e-4);
        let empty = Array2::from_elem((10, 10), false);
        assert!(depth_from_gradients(&g, Some(empty.view()), &opts).is_err());
        assert!(
            depth_from_gradients(&g, Some(Array2::from_elem((3, 3), true).view()), &opts).is_err()
        );
    }
}
