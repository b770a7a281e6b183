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
use faer::sparse::{SparseColMat, Triplet};
use ndarray::Array2;

/// Solves the unweighted system; returns the field and the component count.
pub(super) fn masked_least_squares(s: &System) -> Result<(Array2<f64>, usize)> {
    let n = s.len();
    let ne = Normal::assemble(s, &vec![[1.0; 4]; n]);
    let x = solve_direct(s, &ne)?;
    Ok((s.to_image(&x), s.components))
}

/// Solves `L x = rhs` for the assembled Laplacian with one pinned pixel per
/// component, by sparse Cholesky with a nested-dissection ordering.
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
    let m = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &trips).map_err(|e| {
        Error::parameter(
            "integrate",
            format!("cannot build the sparse system: {e:?}"),
        )
    })?;
    Cholesky::new(&m, &nested_dissection(s))?.solve(&ne.rhs)
}

/// A sparse Cholesky factorisation with a given fill-reducing ordering.
struct Cholesky {
    symbolic: faer::sparse::linalg::cholesky::SymbolicCholesky<usize>,
    values: Vec<f64>,
}

impl Cholesky {
    /// Factors `m` (lower triangle given) with `order` (new position -> unknown).
    fn new(m: &SparseColMat<usize, f64>, order: &[usize]) -> Result<Self> {
        use dyn_stack::{MemBuffer, MemStack};
        use faer::sparse::linalg::cholesky::{SymmetricOrdering, factorize_symbolic_cholesky};
        let n = order.len();
        let fail = |what: &str, e: &dyn std::fmt::Debug| {
            Error::parameter("integrate", format!("sparse Cholesky {what} failed: {e:?}"))
        };
        let mut inverse = vec![0usize; n];
        for (k, &i) in order.iter().enumerate() {
            inverse[i] = k;
        }
        let perm = faer::perm::PermRef::new_checked(order, &inverse, n);
        let symbolic = factorize_symbolic_cholesky(
            m.symbolic(),
            Side::Lower,
            SymmetricOrdering::Custom(perm),
            // Supernodal: faer's automatic choice (by a flop ratio) took the
            // simplicial factorisation on masked grids, at twice the time
            // on the ball's 15,791 pixels (117-160 ms against 58-80 ms).
            faer::sparse::linalg::cholesky::CholeskySymbolicParams {
                supernodal_flop_ratio_threshold:
                    faer::sparse::linalg::SupernodalThreshold::FORCE_SUPERNODAL,
                ..Default::default()
            },
        )
        .map_err(|e| fail("ordering", &e))?;
        let par = faer::get_global_parallelism();
        let mut values = vec![0.0f64; symbolic.len_val()];
        let scratch = symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default());
        symbolic
            .factorize_numeric_llt::<f64>(
                &mut values,
                m.as_ref(),
                Side::Lower,
                Default::default(),
                par,
                MemStack::new(&mut MemBuffer::new(scratch)),
                Default::default(),
            )
            .map_err(|e| fail("factorisation", &e))?;
        Ok(Cholesky { symbolic, values })
    }

    /// `A⁻¹ b`.
    fn solve(&self, b: &[f64]) -> Result<Vec<f64>> {
        use dyn_stack::{MemBuffer, MemStack};
        use faer::sparse::linalg::cholesky::LltRef;
        let par = faer::get_global_parallelism();
        let mut x = faer::Mat::<f64>::from_fn(b.len(), 1, |i, _| b[i]);
        LltRef::<'_, usize, f64>::new(&self.symbolic, &self.values).solve_in_place_with_conj(
            faer::Conj::No,
            x.as_mut(),
            par,
            MemStack::new(&mut MemBuffer::new(
                self.symbolic.solve_in_place_scratch::<f64>(1, par),
            )),
        );
        Ok((0..b.len()).map(|i| x[(i, 0)]).collect())
    }
}

/// Nested dissection of the mask's grid: halve the bounding box along its
/// longer side, order both halves recursively, then the separating line.
/// On 5-point grids this gives the O(n log n) fill of George (1973), and
/// costs a scan of the box instead of a minimum-degree search.
pub(super) fn nested_dissection(s: &System) -> Vec<usize> {
    let mut index = vec![NONE; s.h * s.w];
    let (mut r0, mut r1, mut c0, mut c1) = (usize::MAX, 0, usize::MAX, 0);
    for (i, &(r, c)) in s.pos.iter().enumerate() {
        index[r * s.w + c] = i as u32;
        r0 = r0.min(r);
        r1 = r1.max(r + 1);
        c0 = c0.min(c);
        c1 = c1.max(c + 1);
    }
    let mut order = Vec::with_capacity(s.len());
    let mut stack = vec![(r0, r1, c0, c1, false)];
    // Iterative post-order: (region, separator pending).
    while let Some((a, b, c, d, sep)) = stack.pop() {
        if a >= b || c >= d {
            continue;
        }
        // A separator line, or a block small enough to take in row order.
        if sep || (b - a) * (d - c) <= 64 {
            for r in a..b {
                for col in c..d {
                    let i = index[r * s.w + col];
                    if i != NONE {
                        order.push(i as usize);
                    }
                }
            }
            continue;
        }
        if b - a >= d - c {
            let m = (a + b) / 2;
            stack.push((m, m + 1, c, d, true));
            stack.push((m + 1, b, c, d, false));
            stack.push((a, m, c, d, false));
        } else {
            let m = (c + d) / 2;
            stack.push((a, b, m, m + 1, true));
            stack.push((a, b, m + 1, d, false));
            stack.push((a, b, c, m, false));
        }
    }
    order
}
