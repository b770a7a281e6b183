//! A Lambertian renderer for synthetic scenes with known truth.
//!
//! `i_k = ρ e_k max(0, n · v_k)` (attached shadows), optionally zero where the
//! surface itself blocks the light (cast shadows), optionally with Gaussian
//! noise and 8- or 16-bit quantisation. Orthographic camera looking down -z,
//! one unit of depth per pixel.

use crate::error::{Error, Result};
use crate::photometric::lights::Lights;
use crate::rng::Rng;
use ndarray::{Array2, Array3, Array4};
use rayon::prelude::*;
use std::str::FromStr;

/// The surface to render.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Shape {
    /// A sphere centred in the image; `radius` as a fraction of half the
    /// smaller image side. Outside the disc is background (mask false).
    Sphere {
        /// Radius / (min(h, w) / 2), in (0, 1].
        radius: f32,
    },
    /// A smooth surface of Gaussian bumps and dents on the full rectangle
    /// (slopes up to ~1.3).
    Bumps,
    /// A height field `(h, w)` in pixel units (row 0 at the top); normals
    /// from central differences.
    HeightField(Array2<f32>),
}

impl Shape {
    /// Parses `sphere` or `bumps`.
    ///
    /// # Errors
    /// [`Error::Parameter`] for another name.
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "sphere" => Ok(Shape::Sphere { radius: 0.8 }),
            "bumps" => Ok(Shape::Bumps),
            _ => Err(Error::parameter(
                "shape",
                format!("unknown shape {name:?}; expected sphere or bumps"),
            )),
        }
    }
}

/// Albedo of the rendered surface.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum Albedo {
    /// Grey, constant: one-channel images.
    Constant(f32),
    /// A grey checkerboard of `cell`-pixel squares alternating `a` and `b`.
    Checker {
        /// Square size in pixels.
        cell: usize,
        /// First value.
        a: f32,
        /// Second value.
        b: f32,
    },
    /// Constant RGB: three-channel images.
    Rgb([f32; 3]),
    /// An RGB checkerboard.
    RgbChecker {
        /// Square size in pixels.
        cell: usize,
        /// First colour.
        a: [f32; 3],
        /// Second colour.
        b: [f32; 3],
    },
}

/// The default checkerboard of [`Albedo`]'s `checker` pattern.
pub const CHECKER: Albedo = Albedo::Checker {
    cell: 16,
    a: 0.85,
    b: 0.45,
};

impl FromStr for Albedo {
    type Err = Error;
    /// `0.8` (grey), `r,g,b`, or `checker`: values finite and `>= 0`.
    fn from_str(s: &str) -> Result<Self> {
        if s.trim().eq_ignore_ascii_case("checker") {
            return Ok(CHECKER);
        }
        let bad = |why: &str| Error::parameter("albedo", format!("{s:?}: {why}"));
        let vals: Vec<f32> = s
            .split(',')
            .map(|v| v.trim().parse::<f32>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| bad("expected a number, r,g,b or checker"))?;
        let albedo = match vals.as_slice() {
            [v] => Albedo::Constant(*v),
            [r, g, b] => Albedo::Rgb([*r, *g, *b]),
            _ => return Err(bad("expected 1 or 3 values")),
        };
        albedo.check()?;
        Ok(albedo)
    }
}

impl Albedo {
    /// Checks the values: finite and `>= 0`, a cell of at least one pixel.
    ///
    /// # Errors
    /// [`Error::Parameter`] naming the albedo.
    pub fn check(&self) -> Result<()> {
        let (vals, cell): (Vec<f32>, usize) = match *self {
            Albedo::Constant(v) => (vec![v], 1),
            Albedo::Checker { cell, a, b } => (vec![a, b], cell),
            Albedo::Rgb(c) => (c.to_vec(), 1),
            Albedo::RgbChecker { cell, a, b } => ([a, b].concat(), cell),
        };
        if vals.iter().any(|v| !(v.is_finite() && *v >= 0.0)) || cell == 0 {
            return Err(Error::parameter(
                "albedo",
                format!("{self:?}: values must be finite and >= 0, cells at least 1 pixel"),
            ));
        }
        Ok(())
    }

    fn channels(&self) -> usize {
        match self {
            Albedo::Constant(_) | Albedo::Checker { .. } => 1,
            Albedo::Rgb(_) | Albedo::RgbChecker { .. } => 3,
        }
    }

    fn at(&self, r: usize, c: usize, ch: usize) -> f32 {
        let odd = |cell: usize| ((r / cell.max(1)) + (c / cell.max(1))) % 2 == 1;
        match *self {
            Albedo::Constant(v) => v,
            Albedo::Checker { cell, a, b } => {
                if odd(cell) {
                    b
                } else {
                    a
                }
            }
            Albedo::Rgb(v) => v[ch],
            Albedo::RgbChecker { cell, a, b } => {
                if odd(cell) {
                    b[ch]
                } else {
                    a[ch]
                }
            }
        }
    }
}

/// Options of [`render`].
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOptions {
    /// Image height in pixels.
    pub height: usize,
    /// Image width in pixels.
    pub width: usize,
    /// The surface.
    pub shape: Shape,
    /// The albedo.
    pub albedo: Albedo,
    /// Zero the pixels whose light the surface itself blocks.
    pub cast_shadows: bool,
    /// Standard deviation of additive Gaussian noise (0: none).
    pub noise: f32,
    /// Seed of the noise.
    pub seed: u64,
    /// Quantise to 8 or 16 bits (values clipped to [0, 1]); `None` keeps floats.
    pub bits: Option<u8>,
    /// A white Blinn-Phong specular lobe in the reflectance (lit pixels
    /// only): the image is `(albedo + specular (n · h)^shininess) (n · l)`
    /// times the light's intensity, `h` the half vector of the light and the
    /// view `(0, 0, 1)` (the physically based form: BRDF times cosine).
    /// Default 0 (Lambertian).
    pub specular: f32,
    /// The lobe's exponent. Default 50.
    pub shininess: f32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            height: 128,
            width: 128,
            shape: Shape::Sphere { radius: 0.8 },
            albedo: Albedo::Constant(0.8),
            cast_shadows: false,
            noise: 0.0,
            seed: 1,
            bits: None,
            specular: 0.0,
            shininess: 50.0,
        }
    }
}

/// A rendered scene and its ground truth.
#[derive(Debug, Clone)]
pub struct Scene {
    /// `(n, h, w, c)` images.
    pub images: Array4<f32>,
    /// Unit normals `(h, w, 3)`, NaN outside the mask.
    pub normals: Array3<f32>,
    /// Height in pixels `(h, w)`, NaN outside the mask.
    pub depth: Array2<f32>,
    /// The object.
    pub mask: Array2<bool>,
    /// Albedo `(h, w, c)`.
    pub albedo: Array3<f32>,
    /// The lights used.
    pub lights: Lights,
}

/// Renders `opts.shape` under `lights` (directions and optional intensities).
///
/// # Errors
/// [`Error::Parameter`] for an empty size, a bad radius, a height field of
/// another size, negative noise or bits other than 8 and 16.
///
/// # Examples
/// ```
/// use photoform::photometric::{render, Lights, RenderOptions};
/// let lights = Lights::new(&[[0.0, 0.0, 1.0], [0.5, 0.0, 1.0], [0.0, 0.5, 1.0]]).unwrap();
/// let scene = render(&lights, &RenderOptions { height: 32, width: 32, ..Default::default() }).unwrap();
/// assert_eq!(scene.images.dim(), (3, 32, 32, 1));
/// ```
pub fn render(lights: &Lights, opts: &RenderOptions) -> Result<Scene> {
    let (h, w) = (opts.height, opts.width);
    if h == 0 || w == 0 {
        return Err(Error::parameter("size", format!("{h}x{w} is empty")));
    }
    if !(opts.noise >= 0.0 && opts.noise.is_finite()) {
        return Err(Error::parameter(
            "noise",
            format!("{}: expected a finite number >= 0", opts.noise),
        ));
    }
    for (name, v) in [("specular", opts.specular), ("shininess", opts.shininess)] {
        if !(v >= 0.0 && v.is_finite()) {
            return Err(Error::parameter(
                name,
                format!("{v}: expected a finite number >= 0"),
            ));
        }
    }
    if let Some(b) = opts.bits
        && b != 8
        && b != 16
    {
        return Err(Error::parameter("bits", format!("{b}; expected 8 or 16")));
    }
    crate::limits::check_dimensions("size", w, h)?;
    let c = opts.albedo.channels();
    let n = lights.len();
    // The images, plus depth, normals, albedo and mask of the scene.
    crate::limits::check_memory(
        &format!("render of {n} images of {w}x{h}"),
        crate::limits::bytes_of(&[n + 2 * c + 5, h, w], 4),
    )?;
    opts.albedo.check()?;
    let (depth, normals, mask) = geometry(&opts.shape, h, w)?;
    let albedo = Array3::from_shape_fn((h, w, c), |(r, col, ch)| opts.albedo.at(r, col, ch));
    let ones = vec![[1.0f64; 3]; n];
    let e = lights.intensities().unwrap_or(&ones);
    let mut images: Array4<f32> = crate::limits::try_zeros("images", (n, h, w, c))?;
    let tiles = opts.cast_shadows.then(|| Tiles::new(&depth));
    images
        .outer_iter_mut()
        .into_par_iter()
        .enumerate()
        .for_each(|(k, mut img)| {
            let l = lights.directions()[k];
            let lf = [l[0] as f32, l[1] as f32, l[2] as f32];
            let hn = {
                let (x, y, z) = (lf[0], lf[1], lf[2] + 1.0);
                let len = (x * x + y * y + z * z).sqrt().max(f32::MIN_POSITIVE);
                [x / len, y / len, z / len]
            };
            let mut rng = Rng::new(
                opts.seed
                    .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                    .wrapping_add(k as u64),
            );
            for r in 0..h {
                for col in 0..w {
                    let shading = if mask[[r, col]] {
                        let s = normals[[r, col, 0]] * lf[0]
                            + normals[[r, col, 1]] * lf[1]
                            + normals[[r, col, 2]] * lf[2];
                        let lit = s > 0.0
                            && !tiles
                                .as_ref()
                                .is_some_and(|t| in_cast_shadow(&depth, t, &mask, r, col, lf));
                        if lit { s } else { 0.0 }
                    } else {
                        0.0
                    };
                    let spec = if shading > 0.0 && opts.specular > 0.0 {
                        let x = (normals[[r, col, 0]] * hn[0]
                            + normals[[r, col, 1]] * hn[1]
                            + normals[[r, col, 2]] * hn[2])
                            .max(0.0);
                        opts.specular * x.powf(opts.shininess)
                    } else {
                        0.0
                    };
                    for ch in 0..c {
                        let mut v = (albedo[[r, col, ch]] + spec) * shading * e[k][ch] as f32;
                        if opts.noise > 0.0 {
                            v += opts.noise * rng.gaussian();
                        }
                        if let Some(bits) = opts.bits {
                            let top = if bits == 8 { 255.0 } else { 65535.0 };
                            v = (v.clamp(0.0, 1.0) * top).round() / top;
                        }
                        img[[r, col, ch]] = v;
                    }
                }
            }
        });
    Ok(Scene {
        images,
        normals,
        depth,
        mask,
        albedo,
        lights: lights.clone(),
    })
}

type Geometry = (Array2<f32>, Array3<f32>, Array2<bool>);

fn geometry(shape: &Shape, h: usize, w: usize) -> Result<Geometry> {
    let mut depth = Array2::from_elem((h, w), f32::NAN);
    let mut normals = Array3::from_elem((h, w, 3), f32::NAN);
    let mut mask = Array2::from_elem((h, w), false);
    let (cx, cy) = ((w as f32 - 1.0) / 2.0, (h as f32 - 1.0) / 2.0);
    match shape {
        Shape::Sphere { radius } => {
            if !(*radius > 0.0 && *radius <= 1.0) {
                return Err(Error::parameter(
                    "radius",
                    format!("{radius}; expected (0, 1]"),
                ));
            }
            let rad = radius * (h.min(w) as f32) / 2.0;
            for r in 0..h {
                for c in 0..w {
                    let (x, y) = (c as f32 - cx, cy - r as f32);
                    let d2 = rad * rad - x * x - y * y;
                    if d2 > 0.0 {
                        let z = d2.sqrt();
                        depth[[r, c]] = z;
                        normals[[r, c, 0]] = x / rad;
                        normals[[r, c, 1]] = y / rad;
                        normals[[r, c, 2]] = z / rad;
                        mask[[r, c]] = true;
                    }
                }
            }
        }
        Shape::Bumps => {
            let s = h.min(w) as f32;
            // (centre x, centre y) as fractions of (w, h), sigma as a fraction
            // of the smaller side, amplitude in units of sigma.
            const BUMPS: [(f32, f32, f32, f32); 5] = [
                (0.30, 0.35, 0.12, 1.0),
                (0.70, 0.30, 0.09, -0.8),
                (0.55, 0.70, 0.15, 1.2),
                (0.20, 0.75, 0.07, 0.9),
                (0.80, 0.80, 0.08, -0.6),
            ];
            for r in 0..h {
                for c in 0..w {
                    let (x, y) = (c as f32, -(r as f32));
                    let (mut z, mut zx, mut zy) = (0.0f32, 0.0f32, 0.0f32);
                    for &(fx, fy, fs, fa) in &BUMPS {
                        let (bx, by, sig) = (fx * (w as f32 - 1.0), -fy * (h as f32 - 1.0), fs * s);
                        let amp = fa * sig;
                        let (dx, dy) = (x - bx, y - by);
                        let g = amp * (-(dx * dx + dy * dy) / (2.0 * sig * sig)).exp();
                        z += g;
                        zx += -g * dx / (sig * sig);
                        zy += -g * dy / (sig * sig);
                    }
                    set_from_gradient(&mut normals, &mut depth, &mut mask, r, c, z, zx, zy);
                }
            }
        }
        Shape::HeightField(z) => {
            if z.dim() != (h, w) {
                return Err(Error::shape(
                    "height field",
                    format!("the render size ({h}, {w})"),
                    format!("{:?}", z.shape()),
                ));
            }
            for r in 0..h {
                for c in 0..w {
                    let v = z[[r, c]];
                    if !v.is_finite() {
                        continue;
                    }
                    let at = |rr: usize, cc: usize| Some(z[[rr, cc]]).filter(|v| v.is_finite());
                    let zx = central(
                        (c > 0).then(|| at(r, c - 1)).flatten(),
                        v,
                        (c + 1 < w).then(|| at(r, c + 1)).flatten(),
                    );
                    // y is up: the row above (r - 1) is the +y neighbour.
                    let zy = central(
                        (r + 1 < h).then(|| at(r + 1, c)).flatten(),
                        v,
                        (r > 0).then(|| at(r - 1, c)).flatten(),
                    );
                    set_from_gradient(&mut normals, &mut depth, &mut mask, r, c, v, zx, zy);
                }
            }
        }
    }
    Ok((depth, normals, mask))
}

fn central(minus: Option<f32>, centre: f32, plus: Option<f32>) -> f32 {
    match (minus, plus) {
        (Some(a), Some(b)) => (b - a) / 2.0,
        (None, Some(b)) => b - centre,
        (Some(a), None) => centre - a,
        (None, None) => 0.0,
    }
}

#[allow(clippy::too_many_arguments)]
fn set_from_gradient(
    normals: &mut Array3<f32>,
    depth: &mut Array2<f32>,
    mask: &mut Array2<bool>,
    r: usize,
    c: usize,
    z: f32,
    zx: f32,
    zy: f32,
) {
    let l = (zx * zx + zy * zy + 1.0).sqrt();
    normals[[r, c, 0]] = -zx / l;
    normals[[r, c, 1]] = -zy / l;
    normals[[r, c, 2]] = 1.0 / l;
    depth[[r, c]] = z;
    mask[[r, c]] = true;
}

/// Pixels per side of a [`Tiles`] cell.
const TILE: usize = 8;

/// An upper bound of the height field's bilinear interpolation in each
/// `TILE x TILE` cell of pixels: a point whose floored row and column fall
/// in a cell interpolates between depths of rows and columns up to one past
/// the cell's, so each cell holds the largest finite depth of its pixels and
/// of the next row and column, plus a margin for the interpolation's
/// rounding. A ray above that bound cannot be blocked there, so the march
/// skips the interpolation (the answer is the same, in far fewer steps).
/// Also the largest finite depth of all, where the march stops.
struct Tiles {
    cols: usize,
    bound: Vec<f32>,
    zmax: f32,
}

impl Tiles {
    fn new(depth: &Array2<f32>) -> Tiles {
        let (h, w) = depth.dim();
        let (rows, cols) = (h.div_ceil(TILE), w.div_ceil(TILE));
        let finite = || depth.iter().filter(|v| v.is_finite());
        let zmax = finite().cloned().fold(f32::MIN, f32::max);
        // The interpolation is a convex combination computed in f32: it can
        // exceed its largest input by a few units in the last place of the
        // largest magnitude in play.
        let margin = finite().fold(0.0f32, |m, v| m.max(v.abs())) * 1e-5 + f32::MIN_POSITIVE;
        let mut bound = vec![f32::NEG_INFINITY; rows * cols];
        for (i, b) in bound.iter_mut().enumerate() {
            let (tr, tc) = (i / cols, i % cols);
            let (r0, r1) = (tr * TILE, ((tr + 1) * TILE).min(h - 1));
            let (c0, c1) = (tc * TILE, ((tc + 1) * TILE).min(w - 1));
            for r in r0..=r1 {
                for c in c0..=c1 {
                    let v = depth[[r, c]];
                    if v.is_finite() && v > *b {
                        *b = v;
                    }
                }
            }
            if b.is_finite() {
                *b += margin;
            }
        }
        Tiles { cols, bound, zmax }
    }

    /// The bound of the cell of the point whose floored row and column
    /// are `(r, c)`.
    #[inline]
    fn at(&self, r: usize, c: usize) -> f32 {
        self.bound[(r / TILE) * self.cols + c / TILE]
    }
}

/// Marches from the surface point towards the light over the height field;
/// true if the surface rises above the ray.
fn in_cast_shadow(
    depth: &Array2<f32>,
    tiles: &Tiles,
    mask: &Array2<bool>,
    r: usize,
    c: usize,
    l: [f32; 3],
) -> bool {
    let (h, w) = depth.dim();
    let horiz = (l[0] * l[0] + l[1] * l[1]).sqrt();
    if horiz < 1e-6 || l[2] <= 0.0 {
        return false;
    }
    // Image-space step of one pixel along the light (y up means rows decrease).
    let (dc, dr, dz) = (l[0] / horiz, -l[1] / horiz, l[2] / horiz);
    let z0 = depth[[r, c]];
    let mut t = 1.0f32;
    loop {
        let (fr, fc) = (r as f32 + dr * t, c as f32 + dc * t);
        let ray = z0 + dz * t;
        if ray > tiles.zmax || fr < 0.0 || fc < 0.0 || fr > (h - 1) as f32 || fc > (w - 1) as f32 {
            return false;
        }
        // fr, fc >= 0: truncation is the floor, and the fraction (exact)
        // rounds half away from zero as `round` does, without a libm call.
        let (r0, c0) = (fr as usize, fc as usize);
        let rr = r0 + usize::from(fr - r0 as f32 >= 0.5);
        let cc = c0 + usize::from(fc - c0 as f32 >= 0.5);
        // Above its tile's bound the ray cannot be blocked at this step.
        let below = ray + 1e-3 < tiles.at(r0, c0);
        #[cfg(test)]
        if !below {
            tests::SKIPPED.with(|n| n.set(n.get() + 1));
        }
        if below && mask[[rr, cc]] && bilinear(depth, fr, fc).is_some_and(|s| s > ray + 1e-3) {
            return true;
        }
        t += 0.5;
    }
}

fn bilinear(z: &Array2<f32>, r: f32, c: f32) -> Option<f32> {
    let (h, w) = z.dim();
    let (r0, c0) = (r.floor() as usize, c.floor() as usize);
    let (r1, c1) = ((r0 + 1).min(h - 1), (c0 + 1).min(w - 1));
    let (fr, fc) = (r - r0 as f32, c - c0 as f32);
    let v = (1.0 - fr) * ((1.0 - fc) * z[[r0, c0]] + fc * z[[r0, c1]])
        + fr * ((1.0 - fc) * z[[r1, c0]] + fc * z[[r1, c1]]);
    v.is_finite().then_some(v)
}

/// Lights on a cone around the viewing direction: `n` directions at
/// `elevation_deg` above the image plane, evenly spread in azimuth, plus one
/// from the camera direction when `with_frontal`.
pub fn ring_lights(n: usize, elevation_deg: f64, with_frontal: bool) -> Result<Lights> {
    // The frontal light is an image too: the stack must stay readable.
    let most = crate::limits::MAX_IMAGES - usize::from(with_frontal);
    if n > most {
        return Err(Error::TooLarge {
            what: "n_lights".into(),
            message: format!(
                "{n} lights{}; at most {} images are rendered (the most a stack may hold)",
                if with_frontal {
                    " and the frontal one"
                } else {
                    ""
                },
                crate::limits::MAX_IMAGES
            ),
        });
    }
    // At 90 degrees every ring light is the camera's direction: one
    // direction, no solve.
    if !(elevation_deg.is_finite() && elevation_deg > 0.0 && elevation_deg < 90.0) {
        return Err(Error::parameter(
            "elevation",
            format!(
                "{elevation_deg}: expected (0, 90) degrees (at 90 every light is the view direction)"
            ),
        ));
    }
    let mut dirs = Vec::with_capacity(n + 1);
    if with_frontal {
        dirs.push([0.0, 0.0, 1.0]);
    }
    let e = elevation_deg.to_radians();
    for k in 0..n {
        let a = std::f64::consts::TAU * k as f64 / n as f64;
        dirs.push([e.cos() * a.cos(), e.cos() * a.sin(), e.sin()]);
    }
    Lights::new(&dirs)
}

#[cfg(test)]
mod tests {
    use super::*;

    thread_local! {
        /// Steps of the march that skipped the interpolation (tests only).
        pub(super) static SKIPPED: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
    }

    /// The default scene at `size` x `size` with `shape`.
    fn square(size: usize, shape: Shape) -> RenderOptions {
        RenderOptions {
            height: size,
            width: size,
            shape,
            ..Default::default()
        }
    }

    #[test]
    fn sphere_geometry_and_shading() {
        let lights = ring_lights(6, 60.0, true).unwrap();
        let s = render(&lights, &square(64, RenderOptions::default().shape)).unwrap();
        // Centre pixel faces the camera: frontal light gives the albedo.
        let (r, c) = (32, 32);
        assert!(s.mask[[r, c]]);
        assert!(s.normals[[r, c, 2]] > 0.99);
        assert!((s.images[[0, r, c, 0]] - 0.8 * s.normals[[r, c, 2]]).abs() < 1e-6);
        // Corner is background.
        assert!(!s.mask[[0, 0]] && s.images[[0, 0, 0, 0]] == 0.0 && s.depth[[0, 0]].is_nan());
        // A pixel on the right has nx > 0 and one at the top ny > 0.
        assert!(s.normals[[32, 55, 0]] > 0.5);
        assert!(s.normals[[9, 32, 1]] > 0.5);
    }

    #[test]
    fn lights_straight_above_are_refused() {
        for e in [90.0, 0.0, -1.0, f64::NAN, 91.0] {
            let err = ring_lights(8, e, true).unwrap_err().to_string();
            assert!(err.contains("expected (0, 90) degrees"), "{e}: {err}");
        }
        assert!(ring_lights(8, 89.0, true).is_ok());
    }

    #[test]
    fn the_frontal_light_counts_towards_the_image_limit() {
        let most = crate::limits::MAX_IMAGES;
        assert_eq!(ring_lights(most, 45.0, false).unwrap().len(), most);
        assert_eq!(ring_lights(most - 1, 45.0, true).unwrap().len(), most);
        let e = ring_lights(most, 45.0, true).unwrap_err().to_string();
        assert!(
            e.contains("and the frontal one") && e.contains("100000"),
            "{e}"
        );
    }

    #[test]
    fn quantisation_and_noise() {
        let lights = ring_lights(4, 45.0, false).unwrap();
        let opts = RenderOptions {
            height: 16,
            width: 16,
            bits: Some(8),
            noise: 0.01,
            ..Default::default()
        };
        let s = render(&lights, &opts).unwrap();
        for v in s.images.iter() {
            let q = v * 255.0;
            assert!((q - q.round()).abs() < 1e-3 && (0.0..=1.0).contains(v));
        }
        let s2 = render(&lights, &opts).unwrap();
        assert_eq!(s.images, s2.images, "noise is seeded");
    }

    /// The march as it was before the tiles: every step interpolates.
    fn in_cast_shadow_every_step(
        depth: &Array2<f32>,
        zmax: f32,
        mask: &Array2<bool>,
        r: usize,
        c: usize,
        l: [f32; 3],
    ) -> bool {
        let (h, w) = depth.dim();
        let horiz = (l[0] * l[0] + l[1] * l[1]).sqrt();
        if horiz < 1e-6 || l[2] <= 0.0 {
            return false;
        }
        let (dc, dr, dz) = (l[0] / horiz, -l[1] / horiz, l[2] / horiz);
        let z0 = depth[[r, c]];
        let mut t = 1.0f32;
        loop {
            let (fr, fc) = (r as f32 + dr * t, c as f32 + dc * t);
            let ray = z0 + dz * t;
            if ray > zmax || fr < 0.0 || fc < 0.0 || fr > (h - 1) as f32 || fc > (w - 1) as f32 {
                return false;
            }
            let (rr, cc) = (fr.round() as usize, fc.round() as usize);
            if mask[[rr, cc]] && bilinear(depth, fr, fc).is_some_and(|s| s > ray + 1e-3) {
                return true;
            }
            t += 0.5;
        }
    }

    #[test]
    fn the_tiled_march_answers_as_every_step_does() {
        let (mut shadowed, mut steps) = (0, 0);
        // Thin and holed height fields: one row, one column, NaN holes.
        let ramp = |h: usize, w: usize| {
            Array2::from_shape_fn((h, w), |(r, c)| {
                if (r * 7 + c * 3) % 11 == 0 {
                    f32::NAN
                } else {
                    ((r + c) as f32 * 0.7).sin() * 4.0 - 1.0
                }
            })
        };
        let scenes = [
            (Shape::Bumps, 61, 68),
            (Shape::Sphere { radius: 0.8 }, 48, 55),
            (Shape::Bumps, 96, 103),
            (Shape::HeightField(ramp(1, 40)), 1, 40),
            (Shape::HeightField(ramp(40, 1)), 40, 1),
            (Shape::HeightField(ramp(37, 29)), 37, 29),
        ];
        for (shape, h, w) in scenes {
            let (depth, _, mask) = geometry(&shape, h, w).unwrap();
            let tiles = Tiles::new(&depth);
            let lights = ring_lights(13, 20.0, false).unwrap();
            for l in lights
                .directions()
                .iter()
                .chain(&[[0.7, 0.1, 0.05], [-0.2, -0.9, 0.4]])
            {
                let len = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
                let lf = [
                    (l[0] / len) as f32,
                    (l[1] / len) as f32,
                    (l[2] / len) as f32,
                ];
                for ((r, c), &m) in mask.indexed_iter() {
                    if !m {
                        continue;
                    }
                    let a = in_cast_shadow(&depth, &tiles, &mask, r, c, lf);
                    let b = in_cast_shadow_every_step(&depth, tiles.zmax, &mask, r, c, lf);
                    assert_eq!(a, b, "pixel ({r}, {c}) of {h}x{w}, light {lf:?}");
                    shadowed += usize::from(a);
                    steps += 1;
                }
            }
        }
        // Low lights over the bumps cast many shadows, and most steps skip
        // the interpolation: both branches of the march are tested.
        let skipped = SKIPPED.with(|n| n.get());
        assert!(shadowed > 1000, "{shadowed}");
        assert!(
            skipped > 10 * steps,
            "{skipped} steps skipped over {steps} marches"
        );
    }

    #[test]
    fn cast_shadows_darken_behind_a_bump() {
        let lights = Lights::new(&[[1.0, 0.0, 0.3], [0.0, 0.0, 1.0], [0.0, 1.0, 1.0]]).unwrap();
        let base = square(64, Shape::Bumps);
        let a = render(&lights, &base).unwrap();
        let b = render(
            &lights,
            &RenderOptions {
                cast_shadows: true,
                ..base
            },
        )
        .unwrap();
        let lit = |s: &Scene| {
            s.images
                .index_axis(ndarray::Axis(0), 0)
                .iter()
                .filter(|&&v| v > 0.0)
                .count()
        };
        assert!(lit(&b) < lit(&a));
        // The frontal light casts no shadow.
        assert_eq!(
            a.images.index_axis(ndarray::Axis(0), 1),
            b.images.index_axis(ndarray::Axis(0), 1)
        );
    }

    #[test]
    fn height_field_normals_match_bumps() {
        let lights = ring_lights(4, 45.0, false).unwrap();
        let bumps = render(&lights, &square(96, Shape::Bumps)).unwrap();
        let hf = render(
            &lights,
            &square(96, Shape::HeightField(bumps.depth.clone())),
        )
        .unwrap();
        let (r, c) = (40, 30);
        for a in 0..3 {
            assert!((bumps.normals[[r, c, a]] - hf.normals[[r, c, a]]).abs() < 0.01);
        }
    }

    #[test]
    fn bad_options() {
        let lights = ring_lights(4, 45.0, false).unwrap();
        for bad in [
            RenderOptions {
                height: 0,
                ..Default::default()
            },
            RenderOptions {
                bits: Some(12),
                ..Default::default()
            },
            RenderOptions {
                shape: Shape::Sphere { radius: 2.0 },
                ..Default::default()
            },
        ] {
            assert!(render(&lights, &bad).is_err(), "{bad:?}");
        }
        assert!(Shape::from_name("cube").is_err());
    }
}

/// Options of [`render_mirror_sphere`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MirrorSphereOptions {
    /// Image height.
    pub height: usize,
    /// Image width.
    pub width: usize,
    /// Sphere centre `(column, row)`; `None`: the image centre.
    pub centre: Option<(f64, f64)>,
    /// Sphere radius, pixels.
    pub radius: f64,
    /// Angular radius of each (disc) light, degrees.
    pub light_radius_deg: f64,
    /// Radiance of the light as reflected (values above 1 saturate: the
    /// highlight is a clipped blob, as in real captures).
    pub brightness: f32,
    /// The dim environment the sphere also reflects (a sky gradient).
    pub ambient: f32,
    /// Sub-samples per pixel side (anti-aliasing).
    pub supersample: usize,
}

impl Default for MirrorSphereOptions {
    fn default() -> Self {
        MirrorSphereOptions {
            height: 256,
            width: 256,
            centre: None,
            radius: 100.0,
            light_radius_deg: 1.0,
            brightness: 4.0,
            ambient: 0.05,
            supersample: 4,
        }
    }
}

/// Renders a mirror (chrome) sphere under each light in turn: the pixel
/// sees the direction `r = 2 (n · v) n - v` (`v = (0, 0, 1)`, orthographic);
/// it is `brightness` where `r` falls within the light's disc and the
/// environment elsewhere, averaged over `supersample²` sub-pixels and
/// clipped at 1. Returns the `(n, h, w, 1)` images and the sphere's mask
/// (pixel centres inside it). Pixel centres at integer coordinates, y up in
/// the frame.
///
/// # Errors
/// [`Error::Parameter`] for an empty size, a radius that is not positive,
/// a light radius outside (0, 30] degrees, sub-samples outside 1 to 16, a
/// brightness or ambient that is not finite and >= 0, or a centre that is
/// not finite.
pub fn render_mirror_sphere(
    lights: &Lights,
    o: &MirrorSphereOptions,
) -> Result<(Array4<f32>, Array2<bool>)> {
    let (h, w) = (o.height, o.width);
    if h == 0 || w == 0 {
        return Err(Error::parameter("size", format!("{h}x{w} is empty")));
    }
    crate::limits::check_dimensions("size", w, h)?;
    if !(o.radius.is_finite() && o.radius > 0.0) {
        return Err(Error::parameter(
            "radius",
            format!("{}: expected > 0", o.radius),
        ));
    }
    if !(o.light_radius_deg > 0.0 && o.light_radius_deg <= 30.0) {
        return Err(Error::parameter(
            "light_radius_deg",
            format!("{}: expected (0, 30]", o.light_radius_deg),
        ));
    }
    if o.supersample == 0 || o.supersample > 16 {
        return Err(Error::parameter(
            "supersample",
            format!("{}: expected 1 to 16", o.supersample),
        ));
    }
    for (name, v) in [("brightness", o.brightness), ("ambient", o.ambient)] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(Error::parameter(
                name,
                format!("{v}: expected a finite value >= 0"),
            ));
        }
    }
    if let Some((x, y)) = o.centre
        && !(x.is_finite() && y.is_finite())
    {
        return Err(Error::parameter(
            "centre",
            format!("({x}, {y}): expected finite pixel coordinates"),
        ));
    }
    let n = lights.len();
    crate::limits::check_memory(
        &format!("render of {n} images of {w}x{h}"),
        crate::limits::bytes_of(&[n + 1, h, w], 4),
    )?;
    let (cx, cy) = o
        .centre
        .unwrap_or(((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0));
    let cos_light = o.light_radius_deg.to_radians().cos();
    let mask = Array2::from_shape_fn((h, w), |(r, c)| {
        (c as f64 - cx).powi(2) + (r as f64 - cy).powi(2) < o.radius * o.radius
    });
    let mut images: Array4<f32> = crate::limits::try_zeros("images", (n, h, w, 1))?;
    let s = o.supersample;
    images
        .outer_iter_mut()
        .into_par_iter()
        .enumerate()
        .for_each(|(k, mut img)| {
            let l = lights.directions()[k];
            for r in 0..h {
                for c in 0..w {
                    let mut acc = 0.0f32;
                    for i in 0..s {
                        for j in 0..s {
                            let x = c as f64 - 0.5 + (j as f64 + 0.5) / s as f64;
                            let y = r as f64 - 0.5 + (i as f64 + 0.5) / s as f64;
                            let (nx, ny) = ((x - cx) / o.radius, (cy - y) / o.radius);
                            let q = 1.0 - nx * nx - ny * ny;
                            if q < 0.0 {
                                continue;
                            }
                            let nz = q.sqrt();
                            let rf = [2.0 * nz * nx, 2.0 * nz * ny, 2.0 * nz * nz - 1.0];
                            let cos = rf[0] * l[0] + rf[1] * l[1] + rf[2] * l[2];
                            acc += if cos >= cos_light {
                                o.brightness
                            } else {
                                o.ambient * (0.5 + 0.5 * rf[1] as f32)
                            };
                        }
                    }
                    img[[r, c, 0]] = (acc / (s * s) as f32).min(1.0);
                }
            }
        });
    Ok((images, mask))
}
