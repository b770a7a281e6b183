//! Light calibration from spheres.
//!
//! - **Directions from a mirror (chrome) sphere.** The sphere's outline is
//!   fitted to its mask (centre and radius, sub-pixel); in each image the
//!   highlight is located to sub-pixel precision; the sphere's normal there,
//!   `n`, reflects the viewing direction `v = (0, 0, 1)` (orthographic camera
//!   on the z axis) into the light: **`l = 2 (n · v) n - v`**. (Returning `n`
//!   itself, the halfway vector, is the classic mistake: it halves every
//!   light's angle from the camera.)
//! - **Relative intensities from a matte (Lambertian) sphere or plane**
//!   under the same lights: with the directions known, each image's
//!   intensity is the least-squares scale of `max(0, n · l)` over the lit
//!   pixels, normalised to a mean of 1.
//!
//! Pixel coordinates: `x` = column, `y` = row, pixel centres at integers
//! (the top-left pixel's centre is `(0, 0)`); directions in photoform's frame
//! (x right, y up, z towards the camera).

use crate::error::{Error, Result};
use ndarray::{Array2, ArrayView2, ArrayView4, Axis};
use rayon::prelude::*;

/// A circle in pixel coordinates.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Circle {
    /// Centre column.
    pub cx: f64,
    /// Centre row.
    pub cy: f64,
    /// Radius, pixels.
    pub radius: f64,
}

impl Circle {
    /// The sphere's unit normal seen at pixel `(x, y)` (y up), if inside.
    pub fn normal_at(&self, x: f64, y: f64) -> Option<[f64; 3]> {
        let (nx, ny) = ((x - self.cx) / self.radius, (self.cy - y) / self.radius);
        let q = 1.0 - nx * nx - ny * ny;
        (q >= 0.0).then(|| [nx, ny, q.sqrt()])
    }
}

/// Fits a circle to the outline of a disc-shaped mask: the midpoints of
/// the pixel edges between the mask and the outside (edges on the image
/// border excluded, so a sphere cut by the frame still fits), by algebraic
/// least squares (Kåsa) refined by Gauss-Newton on the geometric distance.
///
/// # Errors
/// [`Error::Parameter`] (`mask`) for a mask with fewer than 20 outline
/// edges or one that is not a disc (RMS distance of the outline from the
/// fitted circle above 5 % of the radius, or the mask covering under 80 %
/// or over 120 % of the circle's area inside the image).
pub fn fit_circle(mask: ArrayView2<'_, bool>) -> Result<Circle> {
    let (h, w) = mask.dim();
    let mut pts = Vec::new();
    for r in 0..h {
        for c in 0..w {
            if !mask[[r, c]] {
                continue;
            }
            let (x, y) = (c as f64, r as f64);
            if c > 0 && !mask[[r, c - 1]] {
                pts.push((x - 0.5, y));
            }
            if c + 1 < w && !mask[[r, c + 1]] {
                pts.push((x + 0.5, y));
            }
            if r > 0 && !mask[[r - 1, c]] {
                pts.push((x, y - 0.5));
            }
            if r + 1 < h && !mask[[r + 1, c]] {
                pts.push((x, y + 0.5));
            }
        }
    }
    if pts.len() < 20 {
        return Err(Error::parameter(
            "mask",
            format!(
                "the sphere mask has {} outline edges; expected a disc of a few pixels' radius at least",
                pts.len()
            ),
        ));
    }
    // Kåsa: x² + y² + D x + E y + F = 0, centred for conditioning.
    let n = pts.len() as f64;
    let (mx, my) = pts
        .iter()
        .fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    let mut b = nalgebra::Vector3::<f64>::zeros();
    for &(x, y) in &pts {
        let (x, y) = (x - mx, y - my);
        let row = nalgebra::Vector3::new(x, y, 1.0);
        m += row * row.transpose();
        b -= row * (x * x + y * y);
    }
    let sol = m
        .lu()
        .solve(&b)
        .ok_or_else(|| Error::parameter("mask", "the sphere outline is degenerate (a line?)"))?;
    let (mut cx, mut cy) = (-sol[0] / 2.0, -sol[1] / 2.0);
    let r2 = cx * cx + cy * cy - sol[2];
    if !(r2 > 0.0) {
        return Err(Error::parameter(
            "mask",
            "the sphere outline fits no circle",
        ));
    }
    let mut rad = r2.sqrt();
    // Gauss-Newton on Σ (|p - c| - r)².
    for _ in 0..20 {
        let mut jtj = nalgebra::Matrix3::<f64>::zeros();
        let mut jtr = nalgebra::Vector3::<f64>::zeros();
        for &(x, y) in &pts {
            let (dx, dy) = (x - mx - cx, y - my - cy);
            let d = (dx * dx + dy * dy).sqrt().max(1e-12);
            let j = nalgebra::Vector3::new(-dx / d, -dy / d, -1.0);
            let res = d - rad;
            jtj += j * j.transpose();
            jtr += j * res;
        }
        let Some(step) = jtj.lu().solve(&(-jtr)) else {
            break;
        };
        cx += step[0];
        cy += step[1];
        rad += step[2];
        if step.norm() < 1e-9 {
            break;
        }
    }
    let circle = Circle {
        cx: cx + mx,
        cy: cy + my,
        radius: rad,
    };
    let rms = (pts
        .iter()
        .map(|&(x, y)| {
            let d = ((x - circle.cx).powi(2) + (y - circle.cy).powi(2)).sqrt() - circle.radius;
            d * d
        })
        .sum::<f64>()
        / n)
        .sqrt();
    if !(circle.radius > 2.0) || rms > 0.05 * circle.radius {
        return Err(Error::parameter(
            "mask",
            format!(
                "the sphere mask is not a disc: its outline is {rms:.1} px RMS from the best circle (radius {:.1} px)",
                circle.radius
            ),
        ));
    }
    // Area check against the disc's part inside the image.
    let (mut inside, mut masked) = (0usize, 0usize);
    for r in 0..h {
        for c in 0..w {
            let d2 = (c as f64 - circle.cx).powi(2) + (r as f64 - circle.cy).powi(2);
            inside += usize::from(d2 <= circle.radius * circle.radius);
            masked += usize::from(mask[[r, c]]);
        }
    }
    let ratio = masked as f64 / inside.max(1) as f64;
    if !(0.8..=1.2).contains(&ratio) {
        return Err(Error::parameter(
            "mask",
            format!(
                "the sphere mask covers {:.0} % of its fitted circle's area; expected one filled disc",
                ratio * 100.0
            ),
        ));
    }
    Ok(circle)
}

/// A located highlight.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Highlight {
    /// Column, sub-pixel.
    pub x: f64,
    /// Row, sub-pixel.
    pub y: f64,
    /// Pixels in the highlight's blob.
    pub pixels: usize,
    /// Its peak value (grey).
    pub peak: f32,
}

/// The part of the sphere searched for highlights: within this fraction of
/// the radius (the rim's mask edge and grazing reflections are left out).
pub const SEARCH_RADIUS: f64 = 0.97;

/// Locates the highlight of a mirror sphere in one grey image: the image is
/// smoothed (Gaussian, σ = 1 px) so that isolated bright pixels lose to a
/// blob; the pixels on the sphere (within [`SEARCH_RADIUS`] of the fitted
/// circle, inside the mask) above halfway from the sphere's median to the
/// smoothed peak form blobs (8-connected); the blob with the largest mass
/// above that level wins, and its centre is the centroid of the raw values
/// above the level (a saturated blob: its centre of area).
///
/// # Errors
/// [`Error::Parameter`] (`image`) when the sphere shows no highlight (flat,
/// or no pixel on it).
pub fn find_highlight(
    grey: ArrayView2<'_, f32>,
    mask: ArrayView2<'_, bool>,
    circle: &Circle,
) -> Result<Highlight> {
    let (h, w) = grey.dim();
    let on = |r: usize, c: usize| {
        let d2 = (c as f64 - circle.cx).powi(2) + (r as f64 - circle.cy).powi(2);
        mask[[r, c]] && d2 <= (SEARCH_RADIUS * circle.radius).powi(2)
    };
    let smooth = crate::constancy::filter::smooth(&grey.to_owned(), 1.0);
    let mut values: Vec<f32> = Vec::new();
    let mut peak = f32::NEG_INFINITY;
    for r in 0..h {
        for c in 0..w {
            if on(r, c) && smooth[[r, c]].is_finite() {
                values.push(smooth[[r, c]]);
                peak = peak.max(smooth[[r, c]]);
            }
        }
    }
    if values.is_empty() {
        return Err(Error::parameter(
            "image",
            "no pixel of the sphere to search",
        ));
    }
    let mid = values.len() / 2;
    let median = *values.select_nth_unstable_by(mid, f32::total_cmp).1;
    if !(peak > median && peak > 0.0) {
        return Err(Error::parameter(
            "image",
            format!("the sphere shows no highlight (flat at {median})"),
        ));
    }
    let level = median + 0.5 * (peak - median);
    // Blobs above the level (8-connected); the heaviest wins.
    let above = Array2::from_shape_fn((h, w), |(r, c)| on(r, c) && smooth[[r, c]] >= level);
    let (labels, sizes) = super::mask::components(&above, true);
    let mut mass = vec![0.0f64; sizes.len()];
    for ((r, c), &l) in labels.indexed_iter() {
        if l > 0 {
            mass[l as usize - 1] += (smooth[[r, c]] - level) as f64;
        }
    }
    let best = (0..mass.len())
        .reduce(|a, b| if mass[b] > mass[a] { b } else { a })
        .ok_or_else(|| Error::parameter("image", "no highlight found"))?;
    let blob: Vec<(usize, usize)> = labels
        .indexed_iter()
        .filter(|&(_, &l)| l as usize == best + 1)
        .map(|(p, _)| p)
        .collect();
    let (mut sw, mut sx, mut sy, mut top) = (0.0f64, 0.0f64, 0.0f64, f32::NEG_INFINITY);
    for &(r, c) in &blob {
        let v = grey[[r, c]];
        top = top.max(v);
        let wgt = (v - level).max(0.0) as f64;
        sw += wgt;
        sx += wgt * c as f64;
        sy += wgt * r as f64;
    }
    let (x, y) = if sw > 0.0 {
        (sx / sw, sy / sw)
    } else {
        let k = blob.len() as f64;
        (
            blob.iter().map(|p| p.1 as f64).sum::<f64>() / k,
            blob.iter().map(|p| p.0 as f64).sum::<f64>() / k,
        )
    };
    Ok(Highlight {
        x,
        y,
        pixels: blob.len(),
        peak: top,
    })
}

/// The light reflected by a mirror sphere's normal `n` towards the camera
/// `v = (0, 0, 1)`: `l = 2 (n · v) n - v` (unit length).
pub fn reflect_view(n: [f64; 3]) -> [f64; 3] {
    let l = [
        2.0 * n[2] * n[0],
        2.0 * n[2] * n[1],
        2.0 * n[2] * n[2] - 1.0,
    ];
    let len = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
    [l[0] / len, l[1] / len, l[2] / len]
}

/// The calibration of one mirror-sphere stack.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SphereCalibration {
    /// The sphere's outline.
    pub circle: Circle,
    /// The highlight of each image.
    pub highlights: Vec<Highlight>,
    /// The light direction of each image.
    pub directions: Vec<[f64; 3]>,
}

/// Light directions from a mirror-sphere stack `(n, h, w, c)` (colour is
/// averaged to grey) and its mask: [`fit_circle`], [`find_highlight`] per
/// image (in parallel), [`reflect_view`] of the normal there.
///
/// # Errors
/// [`Error::Shape`] for a mask of another size; the errors of
/// [`fit_circle`]; [`Error::Parameter`] naming the image index when its
/// highlight is not found.
pub fn calibrate_mirror_sphere(
    images: ArrayView4<'_, f32>,
    mask: ArrayView2<'_, bool>,
) -> Result<SphereCalibration> {
    let (n, h, w, c) = images.dim();
    if mask.dim() != (h, w) {
        return Err(Error::shape(
            "sphere mask",
            format!("the images' size {w}x{h}"),
            format!("{}x{}", mask.ncols(), mask.nrows()),
        ));
    }
    if n == 0 || c == 0 {
        return Err(Error::Empty("no sphere images".into()));
    }
    let circle = fit_circle(mask)?;
    let highlights: Vec<Highlight> = (0..n)
        .into_par_iter()
        .map(|k| {
            let img = images.index_axis(Axis(0), k);
            let grey = img.map_axis(Axis(2), |px| px.sum() / c as f32);
            find_highlight(grey.view(), mask, &circle)
                .map_err(|e| Error::parameter("images", format!("sphere image {k}: {e}")))
        })
        .collect::<Result<_>>()?;
    let directions = highlights
        .iter()
        .enumerate()
        .map(|(k, hl)| {
            let nrm = circle.normal_at(hl.x, hl.y).ok_or_else(|| {
                Error::parameter(
                    "images",
                    format!(
                        "sphere image {k}: the highlight at ({:.1}, {:.1}) is outside the fitted sphere",
                        hl.x, hl.y
                    ),
                )
            })?;
            Ok(reflect_view(nrm))
        })
        .collect::<Result<_>>()?;
    Ok(SphereCalibration {
        circle,
        highlights,
        directions,
    })
}

/// The shape of the matte target of [`matte_intensities`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MatteShape {
    /// A Lambertian sphere: its normals from the circle fitted to its mask.
    Sphere,
    /// A Lambertian plane facing the camera (normal `(0, 0, 1)`).
    Plane,
}

/// Observations with `n · l` below this are left out of the intensity fit
/// (attached shadows and grazing light).
pub const MATTE_MIN_SHADING: f64 = 0.1;

/// Relative light intensities from a matte (Lambertian) target under the
/// same lights: per image, `e_k = Σ I n·l / Σ (n·l)²` over the mask's
/// pixels with `n · l >=` [`MATTE_MIN_SHADING`] and `I` below 0.99 (not
/// clipped), then normalised so their mean is 1. Colour images give one
/// intensity per channel (`[r, g, b]`), grey ones the same value three
/// times.
///
/// The directions are taken as unit vectors ([`super::unit_directions`]:
/// any count and geometry, each light is fitted on its own).
///
/// # Errors
/// [`Error::Shape`] for a mask or light count that does not match;
/// [`Error::Lights`] for a direction that is not finite or is zero;
/// [`fit_circle`]'s errors for a sphere; [`Error::Parameter`] naming the
/// image for one with no usable pixel.
pub fn matte_intensities(
    images: ArrayView4<'_, f32>,
    mask: ArrayView2<'_, bool>,
    directions: &[[f64; 3]],
    shape: MatteShape,
) -> Result<Vec<[f64; 3]>> {
    let (n, h, w, c) = images.dim();
    if mask.dim() != (h, w) {
        return Err(Error::shape(
            "matte mask",
            format!("the images' size {w}x{h}"),
            format!("{}x{}", mask.ncols(), mask.nrows()),
        ));
    }
    if directions.len() != n {
        return Err(Error::shape(
            "light directions",
            format!("one per matte image ({n})"),
            directions.len().to_string(),
        ));
    }
    let directions = &super::unit_directions(directions)?;
    let circle = match shape {
        MatteShape::Sphere => Some(fit_circle(mask)?),
        MatteShape::Plane => None,
    };
    let normal = |r: usize, col: usize| match &circle {
        Some(ci) => ci.normal_at(col as f64, r as f64),
        None => Some([0.0, 0.0, 1.0]),
    };
    let mut out: Vec<[f64; 3]> = (0..n)
        .into_par_iter()
        .map(|k| {
            let l = directions[k];
            let (mut num, mut den) = ([0.0f64; 3], 0.0f64);
            let mut used = 0usize;
            for r in 0..h {
                for col in 0..w {
                    if !mask[[r, col]] {
                        continue;
                    }
                    let Some(nv) = normal(r, col) else { continue };
                    let s = nv[0] * l[0] + nv[1] * l[1] + nv[2] * l[2];
                    if s < MATTE_MIN_SHADING {
                        continue;
                    }
                    let px: Vec<f32> = (0..c).map(|ch| images[[k, r, col, ch]]).collect();
                    if px.iter().any(|v| !(v.is_finite() && *v < 0.99)) {
                        continue;
                    }
                    for ch in 0..3 {
                        num[ch] += s * px[ch.min(c - 1)] as f64;
                    }
                    den += s * s;
                    used += 1;
                }
            }
            if used == 0 || !(num.iter().all(|v| *v > 0.0)) {
                return Err(Error::parameter(
                    "images",
                    format!("matte image {k}: no lit, unclipped pixel to measure the light on"),
                ));
            }
            Ok(num.map(|v| v / den))
        })
        .collect::<Result<_>>()?;
    for ch in 0..3 {
        let mean = out.iter().map(|e| e[ch]).sum::<f64>() / n as f64;
        for e in &mut out {
            e[ch] /= mean;
        }
    }
    Ok(out)
}
