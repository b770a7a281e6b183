//! Semi-calibrated photometric stereo: the lights' directions are known,
//! their intensities are not (Cho, Matsushita, Tai & Kweon, "Semi-calibrated
//! photometric stereo", TPAMI 2018).
//!
//! With `f_k = 1 / e_k`, a Lambertian pixel's observations `i_p` satisfy
//! `diag(i_p) f = L b_p`: `diag(i_p) f` lies in the column space of the
//! light matrix `L` (`n x 3`). With `Q = I - L L⁺` the projection onto its
//! complement, `f` minimises `Σ_p ‖Q diag(i_p) f‖² = fᵀ (Q ∘ G) f`, where
//! `G = Σ_p i_p i_pᵀ` is the observations' Gram matrix and `∘` the
//! elementwise product: `f` is the eigenvector of the smallest eigenvalue of
//! the `n x n` matrix `Q ∘ G` (the linear solution), computed over the
//! pixels lit and unclipped in every image. Shadows then enter through an
//! alternating refinement on every masked pixel: the pseudo-normals
//! `b_p` by least squares on each pixel's lit observations divided by
//! `e`, then each `e_k` by least squares on the lit observations with
//! `l_k · b_p > 0`, until no intensity changes by more than 1e-6.
//!
//! Intensities are found per channel, up to one scale per channel: they
//! are normalised to a mean of 1.

use super::stack::Source;
use crate::error::{Error, Result};
use crate::photometric::lights::Lights;
use faer::Mat;
use nalgebra::{Matrix3, Vector3};
use ndarray::ArrayView2;
use rayon::prelude::*;

/// Observations at or below this are shadowed (not used).
pub const SHADOW_LEVEL: f32 = 1e-3;
/// Observations at or above this are clipped (not used).
pub const CLIP_LEVEL: f32 = 0.99;
/// Most alternating refinement steps.
const MAX_STEPS: usize = 100;
/// The refinement stops when no intensity changes by more than this (relative).
const TOLERANCE: f64 = 1e-6;
/// At most this many pixels (evenly strided) are used.
const MAX_PIXELS: usize = 200_000;

/// Estimates each light's intensity from the images `(n, h, w, c)` and the
/// known directions, per channel (grey images: three equal columns),
/// normalised to a mean of 1 per channel.
///
/// # Errors
/// [`Error::Shape`] for a light count or mask that does not match;
/// [`Error::Parameter`] (`images`) when fewer than 10 masked pixels have
/// three or more usable observations, or an image has no usable
/// observation (its intensity cannot be measured), naming it by index.
pub fn estimate_intensities<S: Source + ?Sized>(
    images: &S,
    lights: &Lights,
    mask: Option<ArrayView2<'_, bool>>,
) -> Result<Vec<[f64; 3]>> {
    let (n, h, w, c) = images.dims();
    if lights.len() != n {
        return Err(Error::shape(
            "lights",
            format!("one per image ({n})"),
            lights.len().to_string(),
        ));
    }
    if let Some(m) = &mask
        && m.dim() != (h, w)
    {
        return Err(Error::shape(
            "mask",
            format!("the images' size {w}x{h}"),
            format!("{}x{}", m.ncols(), m.nrows()),
        ));
    }
    let mut pixels: Vec<(usize, usize)> = (0..h)
        .flat_map(|r| (0..w).map(move |col| (r, col)))
        .filter(|&(r, col)| mask.as_ref().is_none_or(|m| m[[r, col]]))
        .collect();
    if pixels.len() > MAX_PIXELS {
        let step = pixels.len().div_ceil(MAX_PIXELS);
        pixels = pixels.into_iter().step_by(step).collect();
    }
    let dirs: Vec<Vector3<f64>> = (0..n).map(|k| lights.direction(k)).collect();
    let mut out = vec![[1.0f64; 3]; n];
    for ch in 0..c.min(3) {
        // Each pixel's observations, contiguous (pixel-major).
        let mut data = crate::limits::try_vec("the intensity estimate", pixels.len() * n, 0.0f32)?;
        data.par_chunks_mut(n)
            .zip(pixels.par_iter())
            .for_each(|(row, &(r, col))| {
                for (k, v) in row.iter_mut().enumerate() {
                    *v = images.value(k, r, col, ch);
                }
            });
        let mut e = linear_solution(n, &data, &dirs).unwrap_or_else(|| vec![1.0; n]);
        refine(&mut e, &data, &dirs)?;
        for k in 0..n {
            out[k][ch] = e[k];
        }
    }
    if c == 1 {
        for row in &mut out {
            *row = [row[0]; 3];
        }
    }
    Ok(out)
}

/// The linear solution over the pixels usable in every image, or `None`
/// when there are too few of them or it is not all positive.
fn linear_solution(n: usize, data: &[f32], dirs: &[Vector3<f64>]) -> Option<Vec<f64>> {
    let full: Vec<&[f32]> = data
        .chunks(n)
        .filter(|row| row.iter().all(|v| (SHADOW_LEVEL..CLIP_LEVEL).contains(v)))
        .collect();
    if full.len() < 3 * n {
        return None;
    }
    let x = Mat::<f64>::from_fn(n, full.len(), |k, j| full[j][k] as f64);
    let g = &x * x.transpose();
    // Q = I - L (LᵀL)⁻¹ Lᵀ.
    let mut ltl = Matrix3::zeros();
    for d in dirs {
        ltl += d * d.transpose();
    }
    let inv = ltl.try_inverse()?;
    let a = Mat::<f64>::from_fn(n, n, |i, j| {
        let q = f64::from(u8::from(i == j)) - (dirs[i].transpose() * inv * dirs[j])[0];
        q * g[(i, j)]
    });
    let eig = a.self_adjoint_eigen(faer::Side::Lower).ok()?;
    let s = eig.S().column_vector();
    let smallest = (0..n).min_by(|&i, &j| s[i].total_cmp(&s[j]))?;
    let u = eig.U();
    let mut f: Vec<f64> = (0..n).map(|k| u[(k, smallest)]).collect();
    if f.iter().sum::<f64>() < 0.0 {
        f.iter_mut().for_each(|v| *v = -*v);
    }
    if !f.iter().all(|v| *v > 0.0 && v.is_finite()) {
        return None;
    }
    let mut e: Vec<f64> = f.iter().map(|v| 1.0 / v).collect();
    normalise(&mut e);
    Some(e)
}

fn normalise(e: &mut [f64]) {
    let mean = e.iter().sum::<f64>() / e.len() as f64;
    e.iter_mut().for_each(|v| *v /= mean);
}

/// Alternating least squares over every pixel, shadows and clipping left out.
fn refine(e: &mut [f64], data: &[f32], dirs: &[Vector3<f64>]) -> Result<()> {
    let n = e.len();
    let usable = |v: f32| (SHADOW_LEVEL..CLIP_LEVEL).contains(&v);
    // Which observations a pixel uses does not change between steps, nor
    // does the inverse of its 3x3 normal matrix: computed once.
    let inverses: Vec<Option<Matrix3<f64>>> = data
        .par_chunks(n)
        .map(|row| {
            let (mut m, mut count) = (Matrix3::zeros(), 0);
            for k in 0..n {
                if usable(row[k]) {
                    m += dirs[k] * dirs[k].transpose();
                    count += 1;
                }
            }
            (count >= 3).then(|| m.try_inverse()).flatten()
        })
        .collect();
    let solved = inverses.iter().filter(|m| m.is_some()).count();
    if solved < 10 {
        return Err(Error::parameter(
            "images",
            format!(
                "cannot estimate the light intensities: only {solved} pixels have three or more usable observations"
            ),
        ));
    }
    // One alternating step: the intensities that best explain the images
    // given the pseudo-normals fitted with `e`.
    let step = |e: &[f64]| -> Result<Vec<f64>> {
        // b_p from each pixel's usable observations divided by e; then the
        // sums of i (l·b) and (l·b)² per light.
        let zero = || (vec![0.0f64; n], vec![0.0f64; n]);
        let (num, den) = data
            .par_chunks(n)
            .zip(inverses.par_iter())
            .fold(zero, |(mut num, mut den), (row, inv)| {
                let Some(inv) = inv else {
                    return (num, den);
                };
                let mut rhs = Vector3::zeros();
                for k in 0..n {
                    let v = row[k];
                    if usable(v) {
                        rhs += dirs[k] * (v as f64 / e[k]);
                    }
                }
                let b = inv * rhs;
                for k in 0..n {
                    let v = row[k];
                    let s = dirs[k].dot(&b);
                    if usable(v) && s > 0.0 {
                        num[k] += v as f64 * s;
                        den[k] += s * s;
                    }
                }
                (num, den)
            })
            .reduce(zero, |a, b| {
                (
                    a.0.iter().zip(&b.0).map(|(x, y)| x + y).collect(),
                    a.1.iter().zip(&b.1).map(|(x, y)| x + y).collect(),
                )
            });
        if let Some(k) = (0..n).find(|&k| !(num[k] > 0.0 && den[k] > 0.0)) {
            return Err(Error::parameter(
                "images",
                format!("cannot estimate the intensity of image {k}: no lit, unclipped pixel"),
            ));
        }
        let mut next: Vec<f64> = (0..n).map(|k| num[k] / den[k]).collect();
        normalise(&mut next);
        Ok(next)
    };
    // The steps converge linearly (slowly: ~0.9 per step on DiLiGenT), so
    // they are accelerated by SQUAREM (Varadhan & Roland 2008) in log space,
    // which keeps the intensities positive.
    let change = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x / y - 1.0).abs())
            .fold(0.0, f64::max)
    };
    for _ in 0..MAX_STEPS / 3 {
        let e1 = step(e)?;
        let e2 = step(&e1)?;
        if change(&e2, &e1) < TOLERANCE {
            e.copy_from_slice(&e2);
            return Ok(());
        }
        let (mut rr, mut vv) = (0.0, 0.0);
        for k in 0..n {
            let (y0, y1, y2) = (e[k].ln(), e1[k].ln(), e2[k].ln());
            let (r, v) = (y1 - y0, y2 - 2.0 * y1 + y0);
            rr += r * r;
            vv += v * v;
        }
        let alpha = if vv > 0.0 { -(rr / vv).sqrt() } else { -1.0 }.min(-1.0);
        let mut trial: Vec<f64> = (0..n)
            .map(|k| {
                let (y0, y1, y2) = (e[k].ln(), e1[k].ln(), e2[k].ln());
                let (r, v) = (y1 - y0, y2 - 2.0 * y1 + y0);
                (y0 - 2.0 * alpha * r + alpha * alpha * v).exp()
            })
            .collect();
        if trial.iter().all(|v| v.is_finite() && *v > 0.0) {
            normalise(&mut trial);
            match step(&trial) {
                Ok(t) => e.copy_from_slice(&t),
                Err(_) => e.copy_from_slice(&e2),
            }
        } else {
            e.copy_from_slice(&e2);
        }
    }
    Ok(())
}
