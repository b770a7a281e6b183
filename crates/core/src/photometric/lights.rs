//! Light directions and intensities, validated before any work.
//!
//! Directions point from the surface towards the light, in the frame x right,
//! y up (image top), z towards the camera.

use crate::error::{Error, Result};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use ndarray::{Array2, ArrayView2};

/// Minimum number of lights for a unique normal.
pub const MIN_LIGHTS: usize = 3;

/// The lights are rejected as coplanar when the smallest eigenvalue of
/// `VᵀV` is below this fraction of the largest (a condition number of 1e6
/// for `VᵀV`, 1e3 for `V`): beyond that the solve amplifies noise a
/// thousand-fold.
pub const COPLANAR_TOLERANCE: f64 = 1e-6;

/// Validated lights: unit directions and optional per-light intensities.
#[derive(Debug, Clone, PartialEq)]
pub struct Lights {
    directions: Vec<[f64; 3]>,
    intensities: Option<Vec<[f64; 3]>>,
}

/// Each direction as a unit vector (unit ones kept bit for bit, so
/// validating twice changes nothing), whatever their count and geometry:
/// what [`Lights::new`] checks of each row, for callers that fit each light
/// on its own (the matte intensities).
///
/// # Errors
/// [`Error::Lights`] naming a row (from 1) that is not finite or is zero.
pub fn unit_directions(directions: &[[f64; 3]]) -> Result<Vec<[f64; 3]>> {
    let mut out = Vec::with_capacity(directions.len());
    for (i, d) in directions.iter().enumerate() {
        if d.iter().any(|v| !v.is_finite()) {
            return Err(Error::Lights(format!(
                "light {} has a non-finite direction {:?}",
                i + 1,
                d
            )));
        }
        let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if norm <= f64::EPSILON {
            return Err(Error::Lights(format!(
                "light {} has a zero direction {:?}",
                i + 1,
                d
            )));
        }
        if (norm - 1.0).abs() <= 4.0 * f64::EPSILON {
            out.push(*d);
        } else {
            out.push([d[0] / norm, d[1] / norm, d[2] / norm]);
        }
    }
    Ok(out)
}

impl Lights {
    /// Validates `directions` (n x 3): every row finite and non-zero (each is
    /// normalised), at least [`MIN_LIGHTS`] rows, rank 3.
    ///
    /// # Errors
    /// [`Error::Lights`] naming the offending row or the rank problem.
    ///
    /// # Examples
    /// ```
    /// use photoform::photometric::Lights;
    /// let l = Lights::new(&[[0.0, 0.0, 2.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]]).unwrap();
    /// assert!((l.directions()[0][2] - 1.0).abs() < 1e-12);
    /// assert!(Lights::new(&[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]]).is_err());
    /// ```
    pub fn new(directions: &[[f64; 3]]) -> Result<Self> {
        let out = unit_directions(directions)?;
        if out.len() < MIN_LIGHTS {
            return Err(Error::Lights(format!(
                "need at least {MIN_LIGHTS} lights, got {}",
                out.len()
            )));
        }
        let gram = gram(&out, None);
        let eig = SymmetricEigen::new(gram);
        let (lo, hi) = eig
            .eigenvalues
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(lo, hi), &e| {
                (lo.min(e), hi.max(e))
            });
        if lo <= COPLANAR_TOLERANCE * hi {
            return Err(Error::Lights(format!(
                "the {} light directions are coplanar (rank < 3): smallest/largest eigenvalue of VᵀV is {:.2e}",
                out.len(),
                lo / hi
            )));
        }
        Ok(Lights {
            directions: out,
            intensities: None,
        })
    }

    /// Validates an n x 3 array of directions (see [`Lights::new`]).
    ///
    /// # Errors
    /// [`Error::Shape`] if the array is not n x 3, else as [`Lights::new`].
    pub fn from_array(directions: ArrayView2<'_, f32>) -> Result<Self> {
        if directions.ncols() != 3 {
            return Err(Error::shape(
                "lights",
                "an (n, 3) array",
                format!("{:?}", directions.shape()),
            ));
        }
        let rows: Vec<[f64; 3]> = directions
            .rows()
            .into_iter()
            .map(|r| [r[0] as f64, r[1] as f64, r[2] as f64])
            .collect();
        Self::new(&rows)
    }

    /// The lights `indices` (in that order), with their intensities.
    ///
    /// # Errors
    /// [`Error::Lights`] for an index out of range, or lights that are too
    /// few or coplanar.
    pub fn subset(&self, indices: &[usize]) -> Result<Self> {
        if let Some(&k) = indices.iter().find(|&&k| k >= self.len()) {
            return Err(Error::Lights(format!(
                "image index {k} is out of range: there are {} images (0 to {})",
                self.len(),
                self.len().saturating_sub(1)
            )));
        }
        let dirs: Vec<[f64; 3]> = indices.iter().map(|&k| self.directions[k]).collect();
        let mut l = Lights::new(&dirs)?;
        if let Some(e) = &self.intensities {
            let rows: Vec<Vec<f64>> = indices.iter().map(|&k| e[k].to_vec()).collect();
            l = l.with_intensities(&rows)?;
        }
        Ok(l)
    }

    /// `n` of the lights spread evenly over their directions, by
    /// farthest-point sampling: the light nearest the mean direction first,
    /// then each time the one farthest (in angle) from those chosen (ties to
    /// the lower index). Returns the indices in the order chosen.
    ///
    /// # Errors
    /// [`Error::Lights`] when `n` is below 3 or above the number of lights.
    pub fn spread(&self, n: usize) -> Result<Vec<usize>> {
        let total = self.len();
        if n < MIN_LIGHTS || n > total {
            return Err(Error::Lights(format!(
                "cannot spread {n} lights: expected {MIN_LIGHTS} to {total} (the images there are)"
            )));
        }
        let unit = |k: usize| self.direction(k).normalize();
        let mean: Vector3<f64> = (0..total).map(unit).sum::<Vector3<f64>>();
        let first = (0..total)
            .max_by(|&a, &b| {
                unit(a)
                    .dot(&mean)
                    .total_cmp(&unit(b).dot(&mean))
                    .then(b.cmp(&a))
            })
            .unwrap_or(0);
        let mut chosen = vec![first];
        // Cosine to the nearest chosen light, per light.
        let mut nearest: Vec<f64> = (0..total).map(|k| unit(k).dot(&unit(first))).collect();
        while chosen.len() < n {
            let next = (0..total)
                .filter(|k| !chosen.contains(k))
                .min_by(|&a, &b| nearest[a].total_cmp(&nearest[b]).then(a.cmp(&b)))
                .expect("fewer chosen than lights");
            chosen.push(next);
            let u = unit(next);
            for (k, c) in nearest.iter_mut().enumerate() {
                *c = c.max(unit(k).dot(&u));
            }
        }
        Ok(chosen)
    }

    /// Sets per-light intensities: one row per light with 1 (grey) or 3 (RGB)
    /// values, each finite and > 0. Images are divided by them before solving.
    ///
    /// # Errors
    /// [`Error::Lights`] for a wrong count or a non-positive value.
    pub fn with_intensities(mut self, intensities: &[Vec<f64>]) -> Result<Self> {
        if intensities.len() != self.directions.len() {
            return Err(Error::Lights(format!(
                "{} intensities for {} lights",
                intensities.len(),
                self.directions.len()
            )));
        }
        let mut out = Vec::with_capacity(intensities.len());
        for (i, row) in intensities.iter().enumerate() {
            let rgb = match row.as_slice() {
                [v] => [*v, *v, *v],
                [r, g, b] => [*r, *g, *b],
                _ => {
                    return Err(Error::Lights(format!(
                        "light {}: expected 1 or 3 intensities, got {}",
                        i + 1,
                        row.len()
                    )));
                }
            };
            if rgb.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(Error::Lights(format!(
                    "light {}: intensity {:?} is not a finite positive number",
                    i + 1,
                    row
                )));
            }
            out.push(rgb);
        }
        self.intensities = Some(out);
        Ok(self)
    }

    /// Number of lights.
    pub fn len(&self) -> usize {
        self.directions.len()
    }

    /// Always false: validated lights hold at least three.
    pub fn is_empty(&self) -> bool {
        self.directions.is_empty()
    }

    /// Unit directions.
    pub fn directions(&self) -> &[[f64; 3]] {
        &self.directions
    }

    /// Per-light RGB intensities, if set.
    pub fn intensities(&self) -> Option<&[[f64; 3]]> {
        self.intensities.as_deref()
    }

    /// The directions as an n x 3 array.
    pub fn to_array(&self) -> Array2<f32> {
        Array2::from_shape_fn((self.len(), 3), |(i, j)| self.directions[i][j] as f32)
    }

    /// Light `k` as a vector.
    pub fn direction(&self, k: usize) -> Vector3<f64> {
        let d = self.directions[k];
        Vector3::new(d[0], d[1], d[2])
    }
}

/// `VᵀV` (optionally restricted to the lights where `used[k]`).
pub(crate) fn gram(dirs: &[[f64; 3]], used: Option<&[bool]>) -> Matrix3<f64> {
    let mut m = Matrix3::zeros();
    for (k, d) in dirs.iter().enumerate() {
        if used.is_some_and(|u| !u[k]) {
            continue;
        }
        let v = Vector3::new(d[0], d[1], d[2]);
        m += v * v.transpose();
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalises_and_validates() {
        let l = Lights::new(&[[0.0, 0.0, 3.0], [2.0, 0.0, 2.0], [0.0, -1.0, 1.0]]).unwrap();
        for d in l.directions() {
            let n: f64 = d.iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn rejects_bad_rows() {
        let e = Lights::new(&[[0.0, 0.0, 1.0], [f64::NAN, 0.0, 1.0], [0.0, 1.0, 1.0]]).unwrap_err();
        assert!(e.to_string().contains("light 2"), "{e}");
        let e = Lights::new(&[[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 1.0, 1.0]]).unwrap_err();
        assert!(e.to_string().contains("zero direction"), "{e}");
        let e = Lights::new(&[[0.0, 0.0, 1.0], [f64::INFINITY, 0.0, 1.0], [0.0, 1.0, 1.0]])
            .unwrap_err();
        assert!(e.to_string().contains("non-finite"), "{e}");
        let e = Lights::new(&[[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]]).unwrap_err();
        assert!(e.to_string().contains("at least 3"), "{e}");
    }

    #[test]
    fn rejects_coplanar() {
        // Four lights on a cone would be fine; four in one plane through the origin are not.
        let e = Lights::new(&[
            [1.0, 0.0, 1.0],
            [0.0, 1.0, 1.0],
            [1.0, 1.0, 2.0],
            [2.0, 1.0, 3.0],
        ])
        .unwrap_err();
        assert!(e.to_string().contains("coplanar"), "{e}");
    }

    #[test]
    fn intensities_checked() {
        let l = Lights::new(&[[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]]).unwrap();
        assert!(l.clone().with_intensities(&[vec![1.0], vec![2.0]]).is_err());
        assert!(
            l.clone()
                .with_intensities(&[vec![1.0], vec![0.0], vec![1.0]])
                .is_err()
        );
        assert!(
            l.clone()
                .with_intensities(&[vec![1.0, 2.0], vec![1.0], vec![1.0]])
                .is_err()
        );
        let l = l
            .with_intensities(&[vec![1.0], vec![2.0, 3.0, 4.0], vec![1.0]])
            .unwrap();
        assert_eq!(l.intensities().unwrap()[1], [2.0, 3.0, 4.0]);
    }
}
