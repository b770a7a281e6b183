//! Masked least-squares integration with a free boundary.
//!
//! Minimises `Σ (one-sided difference - gradient)²` over the four one-sided
//! equations of every pixel inside the mask (equivalently: forward
//! differences with the two pixels' gradients averaged onto each edge). The
//! normal equations are a weighted graph Laplacian of the mask; each
//! connected component is fixed by pinning its first pixel (which changes
//! nothing but the free constant) and the whole block-diagonal system is
//! factored once with faer's sparse Cholesky.

use super::system::{NONE, Normal, System};
use crate::error::{Error, Result};
use faer::Side;
use faer::linalg::solvers::Solve;
use faer::sparse::{SparseColMat, Triplet};
use ndarray::Array2;

/// Solves the unweighted system; returns the field and the component count.
pub(super) fn masked_least_squares(s: &System) -> Result<(Array2<f64>, usize)> {
    let n = s.len();
    let ne = Normal::assemble(s, &vec![[1.0; 4]; n]);
    let x = solve_direct(s, &ne)?;
    Ok((s.to_image(&x), s.components))
}

/// Solves `L x = rhs` for the assembled Laplacian with one pinned pixel per component.
pub(super) fn solve_direct(s: &System, ne: &Normal) -> Result<Vec<f64>> {
    let n = s.len();
    let mean_diag = ne.diag.iter().sum::<f64>() / n as f64;
    let pin = if mean_diag > 0.0 { mean_diag } else { 1.0 };
    let mut pinned = vec![false; s.components];
    let mut trips = Vec::with_capacity(3 * n);
    for i in 0..n {
        let mut d = ne.diag[i];
        let comp = s.label[i] as usize;
        if !pinned[comp] {
            pinned[comp] = true;
            d += pin;
        }
        trips.push(Triplet::new(i, i, d));
        if s.right[i] != NONE && ne.wr[i] != 0.0 {
            let j = s.right[i] as usize;
            trips.push(Triplet::new(i.max(j), i.min(j), -ne.wr[i]));
        }
        if s.down[i] != NONE && ne.wd[i] != 0.0 {
            let j = s.down[i] as usize;
            trips.push(Triplet::new(i.max(j), i.min(j), -ne.wd[i]));
        }
    }
    let m = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &trips)
        .map_err(|e| Error::parameter("integrate", format!("cannot build the sparse system: {e:?}")))?;
    let llt = m
        .sp_cholesky(Side::Lower)
        .map_err(|e| Error::parameter("integrate", format!("sparse Cholesky failed: {e:?}")))?;
    let mut b = faer::Mat::<f64>::from_fn(n, 1, |i, _| ne.rhs[i]);
    llt.solve_in_place(&mut b);
    Ok((0..n).map(|i| b[(i, 0)]).collect())
}
