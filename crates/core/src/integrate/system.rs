//! The one-sided difference equations shared by the integrators.
//!
//! Every valid pixel `i` (row `v`, column `u`, rows growing downwards) owns
//! up to four equations, one per neighbour inside the mask:
//!
//! ```text
//! forward u:  cu_i (z[v, u+1] - z_i) = tu_i      backward u: cu_i (z_i - z[v, u-1]) = tu_i
//! forward v:  cv_i (z[v+1, u] - z_i) = tv_i      backward v: cv_i (z_i - z[v-1, u]) = tv_i
//! ```
//!
//! In the *gradient* form `c = 1` and `t` is the gradient along the image
//! axis; in the *normal* form of Cao et al. (2022) the equations are
//! multiplied by the normal's `nz` (orthographic) or the perspective
//! denominator, so grazing normals get small weights instead of huge
//! gradients.
//!
//! Orthographic, height `z` towards the camera, pitch `s`:
//! `∂z/∂u = -nx/nz · s`, `∂z/∂v = ny/nz · s` (y up, v down).
//! Perspective, `z̃ = log Z` with `Z` along the optical axis, pixel `(u, v)`:
//! with `D = nz - nx (u - cx)/fx + ny (v - cy)/fy`,
//! `∂z̃/∂u = (nx/fx)/D`, `∂z̃/∂v = -(ny/fy)/D` (the surface faces the camera
//! where `D > 0`). Derivation: a point is `Z r(u, v)` with
//! `r = ((u-cx)/fx, (v-cy)/fy, 1)` in camera coordinates (y down, z
//! forward), the normal there is `N = (nx, -ny, -nz)`, and `N · ∂(Z r)/∂u = 0`.

use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::integrate::{Gradients, MIN_NZ};
use ndarray::{Array2, ArrayView2, ArrayView3, Axis, Zip};
use rayon::prelude::*;

/// Which multiplier the equations carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Form {
    /// `c = 1`: the targets are gradients.
    Gradient,
    /// `c = nz` (or the perspective denominator times f).
    Normal,
}

/// "No neighbour".
pub(crate) const NONE: u32 = u32::MAX;

/// The equations on the valid pixels, compactly indexed.
pub(crate) struct System {
    pub h: usize,
    pub w: usize,
    /// (row, column) of each unknown.
    pub pos: Vec<(usize, usize)>,
    pub right: Vec<u32>,
    pub left: Vec<u32>,
    pub down: Vec<u32>,
    pub up: Vec<u32>,
    pub cu: Vec<f64>,
    pub cv: Vec<f64>,
    pub tu: Vec<f64>,
    pub tv: Vec<f64>,
    /// Connected component of each unknown, and their count.
    pub label: Vec<u32>,
    pub components: usize,
}

/// The mean of the finite values of `z` inside `mask` (0 if none), in f64.
fn masked_mean<T: Copy + Into<f64> + Sync>(z: &Array2<T>, mask: &Array2<bool>) -> f64 {
    let (sum, n) = z
        .axis_iter(Axis(0))
        .into_par_iter()
        .zip(mask.axis_iter(Axis(0)))
        .map(|(zr, mr)| {
            zr.iter().zip(mr).fold((0.0f64, 0usize), |(s, k), (v, &m)| {
                let v: f64 = (*v).into();
                if m && v.is_finite() {
                    (s + v, k + 1)
                } else {
                    (s, k)
                }
            })
        })
        .reduce(|| (0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    if n > 0 { sum / n as f64 } else { 0.0 }
}

/// The integrated field to output units: NaN outside the mask; zero mean
/// (orthographic) or `exp` of the zero-mean log depth (perspective).
pub(crate) fn finish(z: &mut Array2<f64>, mask: &Array2<bool>, perspective: bool) -> Array2<f32> {
    let mean = masked_mean(z, mask);
    Zip::from(&*z).and(mask).par_map_collect(|&v, &m| {
        if !m {
            f32::NAN
        } else if perspective {
            (v - mean).exp() as f32
        } else {
            (v - mean) as f32
        }
    })
}

/// Orthographic [`finish`] of an f32 field, times `scale`.
pub(crate) fn finish_scaled(z: &Array2<f32>, mask: &Array2<bool>, scale: f32) -> Array2<f32> {
    let mean = masked_mean(z, mask) as f32;
    Zip::from(z)
        .and(mask)
        .par_map_collect(|&v, &m| if m { (v - mean) * scale } else { f32::NAN })
}

/// `(cu, cv, tu, tv)` of one pixel from its normal, or `None` if the normal
/// is invalid or faces away from the camera.
fn normal_equation(
    n: [f64; 3],
    r: usize,
    c: usize,
    camera: &Camera,
    form: Form,
) -> Option<[f32; 4]> {
    let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    if !(len.is_finite() && len > 0.0) {
        return None;
    }
    let [nx, ny, nz] = n.map(|v| v / len);
    let e = match *camera {
        Camera::Orthographic { pixel_pitch: s } => {
            if nz < MIN_NZ as f64 {
                return None;
            }
            match form {
                Form::Gradient => [1.0, 1.0, -nx / nz * s, ny / nz * s],
                Form::Normal => [nz, nz, -nx * s, ny * s],
            }
        }
        Camera::Perspective(k) => {
            let d = nz - nx * (c as f64 - k.cx) / k.fx + ny * (r as f64 - k.cy) / k.fy;
            if d < MIN_NZ as f64 {
                return None;
            }
            match form {
                Form::Gradient => [1.0, 1.0, nx / k.fx / d, -ny / k.fy / d],
                Form::Normal => [k.fx * d, k.fy * d, nx, -ny],
            }
        }
    };
    Some(e.map(|v| v as f32))
}

/// The per-pixel equation coefficients `(cu, cv, tu, tv)` (NaN where the
/// pixel is not valid): cheap to build; the rectangle methods need only this.
pub(crate) struct Equations {
    pub per: Array2<[f32; 4]>,
    pub mask: Array2<bool>,
    pub perspective: bool,
}

impl Equations {
    fn new(per: Array2<[f32; 4]>, perspective: bool) -> Result<Self> {
        let mask = Zip::from(&per).par_map_collect(|e| e[0].is_finite());
        if !mask.iter().any(|&m| m) {
            return Err(Error::Empty(
                "integrate: no valid pixel (the mask is empty, or every normal/gradient is NaN or faces away)".into(),
            ));
        }
        Ok(Equations {
            per,
            mask,
            perspective,
        })
    }

    /// The gradients `t / c` in the y-up convention, NaN outside the mask,
    /// for the rectangle methods (already in output units).
    pub fn gradients(&self) -> Gradients {
        let p = Zip::from(&self.per).par_map_collect(|e| e[2] / e[0]);
        let q = Zip::from(&self.per).par_map_collect(|e| -e[3] / e[1]);
        Gradients { p, q }
    }

    /// The integrated field to output units (see [`finish`]).
    pub fn finish(&self, z: &mut Array2<f64>) -> Array2<f32> {
        finish(z, &self.mask, self.perspective)
    }

    /// From orthographic gradients (`p`, `q` per pixel, y up).
    pub fn from_gradients(
        g: &Gradients,
        mask: Option<ArrayView2<'_, bool>>,
        pitch: f64,
    ) -> Result<Self> {
        let (h, w) = g.dim();
        crate::check::mask(mask.as_ref(), h, w, "the gradients'")?;
        let pitch = pitch as f32;
        let per = Zip::indexed(&g.p)
            .and(&g.q)
            .par_map_collect(|(r, c), &p, &q| {
                let inside = mask.as_ref().is_none_or(|m| m[[r, c]]);
                if inside && p.is_finite() && q.is_finite() {
                    [1.0, 1.0, p * pitch, -q * pitch]
                } else {
                    [f32::NAN; 4]
                }
            });
        Self::new(per, false)
    }

    /// From a normal map.
    pub fn from_normals(
        normals: ArrayView3<'_, f32>,
        mask: Option<ArrayView2<'_, bool>>,
        camera: &Camera,
        form: Form,
    ) -> Result<Self> {
        let (h, w) = crate::check::vectors(&normals, "normals")?;
        crate::check::mask(mask.as_ref(), h, w, "the normals'")?;
        let camera = *camera;
        let per: Vec<[f32; 4]> = (0..h * w)
            .into_par_iter()
            .map(|i| {
                let (r, c) = (i / w, i % w);
                if mask.as_ref().is_some_and(|m| !m[[r, c]]) {
                    return [f32::NAN; 4];
                }
                normal_equation(
                    [normals[[r, c, 0]], normals[[r, c, 1]], normals[[r, c, 2]]].map(f64::from),
                    r,
                    c,
                    &camera,
                    form,
                )
                .unwrap_or([f32::NAN; 4])
            })
            .collect();
        let per = Array2::from_shape_vec((h, w), per)
            .map_err(|e| Error::shape("normals", "(h, w, 3)", e.to_string()))?;
        Self::new(per, matches!(camera, Camera::Perspective(_)))
    }

    /// The compact system with neighbours and components, for the sparse methods.
    pub fn system(&self) -> Result<System> {
        System::build(&self.per)
    }
}

impl System {
    fn build(per: &Array2<[f32; 4]>) -> Result<Self> {
        let (h, w) = per.dim();
        let mask = per.mapv(|e| e[0].is_finite());
        let mut index = Array2::from_elem((h, w), NONE);
        let mut pos = Vec::new();
        for r in 0..h {
            for c in 0..w {
                if mask[[r, c]] {
                    index[[r, c]] = pos.len() as u32;
                    pos.push((r, c));
                }
            }
        }
        if pos.is_empty() {
            return Err(Error::Empty(
                "integrate: no valid pixel (the mask is empty, or every normal/gradient is NaN or faces away)".into(),
            ));
        }
        let n = pos.len();
        let (mut right, mut left, mut down, mut up) =
            (vec![NONE; n], vec![NONE; n], vec![NONE; n], vec![NONE; n]);
        let (mut cu, mut cv, mut tu, mut tv) =
            (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        for (i, &(r, c)) in pos.iter().enumerate() {
            if c + 1 < w {
                right[i] = index[[r, c + 1]];
            }
            if c > 0 {
                left[i] = index[[r, c - 1]];
            }
            if r + 1 < h {
                down[i] = index[[r + 1, c]];
            }
            if r > 0 {
                up[i] = index[[r - 1, c]];
            }
            let e = per[[r, c]].map(f64::from);
            (cu[i], cv[i], tu[i], tv[i]) = (e[0], e[1], e[2], e[3]);
        }
        // Connected components (4-neighbourhood), by flood fill.
        let mut label = vec![NONE; n];
        let mut components = 0usize;
        let mut stack = Vec::new();
        for start in 0..n {
            if label[start] != NONE {
                continue;
            }
            label[start] = components as u32;
            stack.push(start as u32);
            while let Some(i) = stack.pop() {
                let i = i as usize;
                for j in [right[i], left[i], down[i], up[i]] {
                    if j != NONE && label[j as usize] == NONE {
                        label[j as usize] = components as u32;
                        stack.push(j);
                    }
                }
            }
            components += 1;
        }
        Ok(System {
            h,
            w,
            pos,
            right,
            left,
            down,
            up,
            cu,
            cv,
            tu,
            tv,
            label,
            components,
        })
    }

    /// Number of unknowns.
    pub fn len(&self) -> usize {
        self.pos.len()
    }

    /// Scatters compact values into an image.
    pub fn to_image(&self, x: &[f64]) -> Array2<f64> {
        let mut z = Array2::from_elem((self.h, self.w), f64::NAN);
        for (i, &(r, c)) in self.pos.iter().enumerate() {
            z[[r, c]] = x[i];
        }
        z
    }
}

/// Edge weights and right-hand side of the normal equations for the
/// per-equation weights `w = [forward u, backward u, forward v, backward v]`.
pub(crate) struct Normal {
    /// Weight of the edge to the right / below neighbour (0 if none).
    pub wr: Vec<f64>,
    pub wd: Vec<f64>,
    /// Diagonal of the Laplacian-like matrix.
    pub diag: Vec<f64>,
    pub rhs: Vec<f64>,
}

impl Normal {
    pub fn assemble(s: &System, w: &[[f64; 4]]) -> Self {
        let n = s.len();
        let (mut wr, mut wd, mut diag, mut rhs) =
            (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        for i in 0..n {
            // The edge to the right (u) and the one below (v): the weights of
            // both pixels' one-sided equations on it, summed.
            for (neighbour, (fwd, bwd), c, t, out) in [
                (s.right[i], (0, 1), &s.cu, &s.tu, &mut wr),
                (s.down[i], (2, 3), &s.cv, &s.tv, &mut wd),
            ] {
                if neighbour == NONE {
                    continue;
                }
                let j = neighbour as usize;
                let we = w[i][fwd] * c[i] * c[i] + w[j][bwd] * c[j] * c[j];
                let se = w[i][fwd] * c[i] * t[i] + w[j][bwd] * c[j] * t[j];
                out[i] = we;
                diag[i] += we;
                diag[j] += we;
                rhs[j] += se;
                rhs[i] -= se;
            }
        }
        Normal { wr, wd, diag, rhs }
    }
}

/// The one-sided residuals `[forward u, backward u, forward v, backward v]`
/// of pixel `i` (NaN where the neighbour is missing).
pub(crate) fn residuals(s: &System, z: &[f64], i: usize) -> [f64; 4] {
    let at = |j: u32| if j == NONE { f64::NAN } else { z[j as usize] };
    [
        s.cu[i] * (at(s.right[i]) - z[i]) - s.tu[i],
        s.cu[i] * (z[i] - at(s.left[i])) - s.tu[i],
        s.cv[i] * (at(s.down[i]) - z[i]) - s.tv[i],
        s.cv[i] * (z[i] - at(s.up[i])) - s.tv[i],
    ]
}

/// The one-sided differences scaled by the equations' coefficients,
/// `[cu (z_r - z), cu (z - z_l), cv (z_d - z), cv (z - z_u)]` (NaN where the
/// neighbour is missing).
pub(crate) fn differences(s: &System, z: &[f64], i: usize) -> [f64; 4] {
    let at = |j: u32| if j == NONE { f64::NAN } else { z[j as usize] };
    [
        s.cu[i] * (at(s.right[i]) - z[i]),
        s.cu[i] * (z[i] - at(s.left[i])),
        s.cv[i] * (at(s.down[i]) - z[i]),
        s.cv[i] * (z[i] - at(s.up[i])),
    ]
}
