//! Surface gradients from normals and the integrability check.
//!
//! Frame: x to the image right, y to the image top, z towards the camera. For
//! a height field `z(x, y)` the normal is `(-∂z/∂x, -∂z/∂y, 1) / ‖·‖`, so
//! `p = ∂z/∂x = -nx/nz` and `q = ∂z/∂y = -ny/nz`. Rows grow downwards, so a
//! step of one row is a step of -1 in y.

use crate::error::{Error, Result};
use ndarray::{Array2, ArrayView2, ArrayView3, Zip};

/// Normals with `nz` below this are treated as invalid: their gradient would
/// exceed 1000 (an 89.94 degree slope).
pub const MIN_NZ: f32 = 1e-3;

/// The exercise's integrability threshold on the squared error.
pub const DEFAULT_INTEGRABILITY_THRESHOLD: f32 = 0.005;

/// Gradients `p = ∂z/∂x`, `q = ∂z/∂y` (y up), in height units per pixel; NaN
/// where no valid normal is.
#[derive(Debug, Clone, PartialEq)]
pub struct Gradients {
    /// `∂z/∂x`, `(h, w)`.
    pub p: Array2<f32>,
    /// `∂z/∂y` with y towards the image top, `(h, w)`.
    pub q: Array2<f32>,
}

impl Gradients {
    /// Checks that `p` and `q` have the same shape.
    ///
    /// # Errors
    /// [`Error::Shape`] if they differ.
    pub fn new(p: Array2<f32>, q: Array2<f32>) -> Result<Self> {
        if p.dim() != q.dim() {
            return Err(Error::shape(
                "q",
                format!("the shape of p {:?}", p.shape()),
                format!("{:?}", q.shape()),
            ));
        }
        Ok(Gradients { p, q })
    }

    /// The valid pixels: both gradients finite.
    pub fn valid(&self) -> Array2<bool> {
        Zip::from(&self.p)
            .and(&self.q)
            .map_collect(|p, q| p.is_finite() && q.is_finite())
    }

    /// `(h, w)`.
    pub fn dim(&self) -> (usize, usize) {
        self.p.dim()
    }
}

/// Gradients from unit normals `(h, w, 3)`. Pixels outside `mask`, with a
/// non-finite normal or with `nz < MIN_NZ` are NaN.
///
/// # Errors
/// [`Error::Shape`] if `normals` is not `(h, w, 3)` or `mask` is not `(h, w)`.
///
/// # Examples
/// ```
/// use photoform::integrate::gradients_from_normals;
/// use ndarray::Array3;
/// // A plane z = 0.5 x: normal (-0.5, 0, 1) / |.|.
/// let n = Array3::from_shape_fn((2, 2, 3), |(_, _, c)| [-0.5f32, 0.0, 1.0][c] / 1.25f32.sqrt());
/// let g = gradients_from_normals(n.view(), None).unwrap();
/// assert!((g.p[[0, 0]] - 0.5).abs() < 1e-6 && g.q[[0, 0]].abs() < 1e-6);
/// ```
pub fn gradients_from_normals(
    normals: ArrayView3<'_, f32>,
    mask: Option<ArrayView2<'_, bool>>,
) -> Result<Gradients> {
    let (h, w) = crate::check::vectors(&normals, "normals")?;
    crate::check::mask(mask.as_ref(), h, w, "the normals'")?;
    let mut p = Array2::from_elem((h, w), f32::NAN);
    let mut q = Array2::from_elem((h, w), f32::NAN);
    for r in 0..h {
        for col in 0..w {
            if mask.as_ref().is_some_and(|m| !m[[r, col]]) {
                continue;
            }
            let (nx, ny, nz) = (
                normals[[r, col, 0]],
                normals[[r, col, 1]],
                normals[[r, col, 2]],
            );
            if nx.is_finite() && ny.is_finite() && nz.is_finite() && nz >= MIN_NZ {
                p[[r, col]] = -nx / nz;
                q[[r, col]] = -ny / nz;
            }
        }
    }
    Ok(Gradients { p, q })
}

/// The integrability check's result.
#[derive(Debug, Clone)]
pub struct Integrability {
    /// `SE = (∂p/∂y - ∂q/∂x)²` per pixel; NaN where it cannot be computed.
    pub se: Array2<f32>,
    /// Pixels with `SE > threshold`.
    pub outliers: usize,
    /// Pixels where SE was computed.
    pub evaluated: usize,
    /// The threshold used.
    pub threshold: f32,
}

/// The squared integrability error `(∂p/∂y - ∂q/∂x)²` with central
/// differences (one-sided where a neighbour is missing), y towards the image
/// top; and the count of pixels above `threshold`.
///
/// # Errors
/// [`Error::Parameter`] if `threshold` is negative or NaN.
pub fn integrability(gradients: &Gradients, threshold: f32) -> Result<Integrability> {
    if !(threshold >= 0.0) {
        return Err(Error::parameter(
            "threshold",
            format!("{threshold} must be a non-negative number"),
        ));
    }
    let (h, w) = gradients.dim();
    let (p, q) = (&gradients.p, &gradients.q);
    let mut se = Array2::from_elem((h, w), f32::NAN);
    for r in 0..h {
        for c in 0..w {
            if !(p[[r, c]].is_finite() && q[[r, c]].is_finite()) {
                continue;
            }
            // ∂p/∂y: the row above (r - 1) is at larger y.
            let up = (r > 0).then(|| p[[r - 1, c]]).filter(|v| v.is_finite());
            let down = (r + 1 < h).then(|| p[[r + 1, c]]).filter(|v| v.is_finite());
            let dpdy = derivative(down, p[[r, c]], up);
            let left = (c > 0).then(|| q[[r, c - 1]]).filter(|v| v.is_finite());
            let right = (c + 1 < w).then(|| q[[r, c + 1]]).filter(|v| v.is_finite());
            let dqdx = derivative(left, q[[r, c]], right);
            if let (Some(a), Some(b)) = (dpdy, dqdx) {
                se[[r, c]] = (a - b) * (a - b);
            }
        }
    }
    let evaluated = se.iter().filter(|v| v.is_finite()).count();
    let outliers = se.iter().filter(|&&v| v > threshold).count();
    Ok(Integrability {
        se,
        outliers,
        evaluated,
        threshold,
    })
}

/// Derivative towards `plus` from samples at -1, 0, +1.
fn derivative(minus: Option<f32>, centre: f32, plus: Option<f32>) -> Option<f32> {
    match (minus, plus) {
        (Some(a), Some(b)) => Some((b - a) / 2.0),
        (None, Some(b)) => Some(b - centre),
        (Some(a), None) => Some(centre - a),
        (None, None) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array3;

    /// Normals of z = f(x, y) with analytic gradients, x = column, y = -row.
    fn normals_of(h: usize, w: usize, grad: impl Fn(f32, f32) -> (f32, f32)) -> Array3<f32> {
        let mut n = Array3::zeros((h, w, 3));
        for r in 0..h {
            for c in 0..w {
                let (zx, zy) = grad(c as f32, -(r as f32));
                let l = (zx * zx + zy * zy + 1.0).sqrt();
                n[[r, c, 0]] = -zx / l;
                n[[r, c, 1]] = -zy / l;
                n[[r, c, 2]] = 1.0 / l;
            }
        }
        n
    }

    #[test]
    fn gradient_signs_follow_the_frame() {
        // z grows to the right and to the image top: p > 0 and q > 0.
        let n = normals_of(4, 4, |_, _| (0.3, 0.2));
        let g = gradients_from_normals(n.view(), None).unwrap();
        assert!((g.p[[1, 1]] - 0.3).abs() < 1e-6);
        assert!((g.q[[1, 1]] - 0.2).abs() < 1e-6);
    }

    #[test]
    fn analytic_surface_is_integrable() {
        // z = 0.01 (x² + x y) + 0.02 y²: smooth, SE is ~0.
        let n = normals_of(32, 40, |x, y| (0.02 * x + 0.01 * y, 0.01 * x + 0.04 * y));
        let g = gradients_from_normals(n.view(), None).unwrap();
        let res = integrability(&g, DEFAULT_INTEGRABILITY_THRESHOLD).unwrap();
        assert_eq!(res.evaluated, 32 * 40);
        assert_eq!(res.outliers, 0);
        let max = res.se.iter().cloned().fold(0.0f32, f32::max);
        assert!(max < 1e-9, "max SE {max}");
    }

    #[test]
    fn non_integrable_field_is_flagged() {
        // p = -y, q = x: curl 2 everywhere, SE = 4.
        let g = Gradients::new(
            Array2::from_shape_fn((8, 8), |(r, _)| r as f32),
            Array2::from_shape_fn((8, 8), |(_, c)| c as f32),
        )
        .unwrap();
        let res = integrability(&g, 0.005).unwrap();
        assert_eq!(res.outliers, 64);
        assert!((res.se[[3, 3]] - 4.0).abs() < 1e-5);
    }

    #[test]
    fn invalid_normals_and_mask() {
        let mut n = normals_of(3, 3, |_, _| (0.0, 0.0));
        n[[0, 0, 2]] = 0.0;
        n[[1, 1, 0]] = f32::NAN;
        let mut mask = Array2::from_elem((3, 3), true);
        mask[[2, 2]] = false;
        let g = gradients_from_normals(n.view(), Some(mask.view())).unwrap();
        assert_eq!(g.valid().iter().filter(|&&v| v).count(), 6);
        assert!(
            gradients_from_normals(n.view(), Some(Array2::from_elem((2, 3), true).view())).is_err()
        );
        assert!(integrability(&g, -1.0).is_err());
    }
}
