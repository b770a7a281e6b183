//! Image rejection before a solve (Yale B and real captures): lights at or
//! behind the surface plane, and images where almost nothing is lit.

use super::stack::Source;
use crate::error::{Error, Result};
use crate::photometric::lights::{Lights, MIN_LIGHTS};
use ndarray::{Array4, ArrayView2, ArrayView4, Axis};

/// Options of [`reject_images`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RejectOptions {
    /// Drop lights with `z <=` this (0: at or behind the image plane).
    pub min_light_z: f64,
    /// Drop images whose fraction of lit pixels (any channel above 0,
    /// inside the mask) is below this. Default 0.01.
    pub min_lit_fraction: f64,
}

impl Default for RejectOptions {
    fn default() -> Self {
        RejectOptions {
            min_light_z: 0.0,
            min_lit_fraction: 0.01,
        }
    }
}

impl RejectOptions {
    /// Checks the options: `min_lit_fraction` in `[0, 1]`, `min_light_z` in
    /// `[-1, 1)` (the CLI calls this too).
    ///
    /// # Errors
    /// [`Error::Parameter`] naming the option and value.
    pub fn check(&self) -> Result<()> {
        let f = self.min_lit_fraction;
        if !(f.is_finite() && (0.0..=1.0).contains(&f)) {
            return Err(Error::parameter(
                "min_lit_fraction",
                format!("{f}: expected a fraction in [0, 1]"),
            ));
        }
        let z = self.min_light_z;
        if !(z.is_finite() && (-1.0..1.0).contains(&z)) {
            return Err(Error::parameter(
                "min_light_z",
                format!("{z}: expected a number in [-1, 1)"),
            ));
        }
        Ok(())
    }
}

/// What [`reject_images`] decided.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    /// Indices of the images kept, in order.
    pub kept: Vec<usize>,
    /// Indices of the images dropped, with the reason.
    pub dropped: Vec<(usize, String)>,
}

/// Decides which images to keep.
///
/// # Errors
/// [`Error::Parameter`] for options out of range (`min_lit_fraction` in
/// `[0, 1]`, `min_light_z` in `[-1, 1)`), [`Error::Shape`] when fewer than
/// three images would remain.
pub fn reject_images<S: Source + ?Sized>(
    images: &S,
    lights: &Lights,
    mask: Option<ArrayView2<'_, bool>>,
    opts: &RejectOptions,
) -> Result<Rejection> {
    opts.check()?;
    let f = opts.min_lit_fraction;
    let z = opts.min_light_z;
    let (n, h, w, c) = images.dims();
    super::solve::check_inputs(images, lights, mask.as_ref())?;
    let inside = mask.map_or(h * w, |m| m.iter().filter(|&&v| v).count());
    let (mut kept, mut dropped) = (Vec::new(), Vec::new());
    for k in 0..n {
        let lz = lights.directions()[k][2];
        if lz <= z {
            dropped.push((k, format!("light z {lz:.3} at or behind the surface plane")));
            continue;
        }
        let mut lit = 0usize;
        for r in 0..h {
            for col in 0..w {
                if mask.is_some_and(|m| !m[[r, col]]) {
                    continue;
                }
                if (0..c).any(|ch| images.value(k, r, col, ch) > 0.0) {
                    lit += 1;
                }
            }
        }
        let frac = lit as f64 / inside.max(1) as f64;
        if frac < f {
            dropped.push((k, format!("lit fraction {frac:.4} below {f}")));
            continue;
        }
        kept.push(k);
    }
    if kept.len() < MIN_LIGHTS {
        return Err(Error::shape(
            "images",
            format!("at least {MIN_LIGHTS} images left after rejection"),
            format!("{} of {n}", kept.len()),
        ));
    }
    Ok(Rejection { kept, dropped })
}

impl Rejection {
    /// The kept images and their lights.
    ///
    /// # Errors
    /// As [`Lights::new`] for the kept directions (e.g. coplanar).
    pub fn apply(
        &self,
        images: ArrayView4<'_, f32>,
        lights: &Lights,
    ) -> Result<(Array4<f32>, Lights)> {
        Ok((
            images.select(Axis(0), &self.kept),
            lights.subset(&self.kept)?,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drops_lights_behind_and_dark_images() {
        let lights = Lights::new(&[
            [0.0, 0.0, 1.0],
            [0.6, 0.0, 0.8],
            [0.0, 0.6, 0.8],
            [-0.6, 0.0, 0.8],
            [1.0, 0.0, -0.1],
        ])
        .unwrap();
        let mut images = Array4::<f32>::from_elem((5, 4, 5, 1), 0.5);
        images.index_axis_mut(Axis(0), 3).fill(0.0);
        images[[3, 0, 0, 0]] = 0.5; // 1 of 20 pixels lit
        let r = reject_images(&images.view(), &lights, None, &RejectOptions::default()).unwrap();
        assert_eq!(r.kept, vec![0, 1, 2, 3]);
        assert_eq!(r.dropped.len(), 1);
        assert!(r.dropped[0].1.contains("behind"), "{:?}", r.dropped);
        let strict = RejectOptions {
            min_lit_fraction: 0.1,
            ..Default::default()
        };
        let r = reject_images(&images.view(), &lights, None, &strict).unwrap();
        assert_eq!(r.kept, vec![0, 1, 2]);
        assert!(r.dropped[0].1.contains("lit fraction"), "{:?}", r.dropped);
        let (kept, l) = r.apply(images.view(), &lights).unwrap();
        assert_eq!(kept.dim().0, 3);
        assert_eq!(l.len(), 3);
        let none = RejectOptions {
            min_lit_fraction: 1.0,
            ..Default::default()
        };
        images.index_axis_mut(Axis(0), 1).fill(0.0);
        images[[1, 0, 0, 0]] = 0.5;
        let e = reject_images(&images.view(), &lights, None, &strict).unwrap_err();
        assert!(e.to_string().contains("after rejection"), "{e}");
        assert!(reject_images(&images.view(), &lights, None, &none).is_err());
        let bad = RejectOptions {
            min_lit_fraction: 2.0,
            ..Default::default()
        };
        assert!(
            reject_images(&images.view(), &lights, None, &bad)
                .unwrap_err()
                .to_string()
                .contains("min_lit_fraction")
        );
    }
}
