//! # photoform
//!
//! Image formation: photometric stereo (albedo and normals from images under
//! known lights), integrability checks and surface integration, with the
//! readers and writers for the common dataset layouts.
//!
//! ## Conventions
//! - Arrays are row-major `[row, column, channel]`, row 0 at the image top;
//!   image stacks are `(n, h, w, c)`.
//! - Frame: x to the image right, y to the image top, z towards the camera.
//!   Light vectors point from the surface to the light.
//! - Intensities are linear; integer images are scaled by their type's
//!   maximum (255, 65535). sRGB decoding is an explicit option of the readers.
//!
//! ```
//! use photoform::photometric::{render, ring_lights, solve, angular_error, error_stats, RenderOptions, SolveOptions};
//! let lights = ring_lights(8, 50.0, true).unwrap();
//! let scene = render(&lights, &RenderOptions { height: 64, width: 64, ..Default::default() }).unwrap();
//! let opts = SolveOptions { method: photoform::photometric::Method::Threshold, ..Default::default() };
//! let out = solve(scene.images.view(), &lights, Some(scene.mask.view()), &opts).unwrap();
//! let err = angular_error(out.normals.view(), scene.normals.view(), Some(scene.mask.view())).unwrap();
//! assert!(error_stats(err.iter()).unwrap().mean < 0.01);
//! ```

#[macro_use]
mod names;

pub mod camera;
pub mod check;
pub mod colour;
pub mod constancy;
pub mod error;
pub mod integrate;
pub mod intrinsic;
pub mod io;
pub mod limits;
pub mod photometric;
pub mod rng;
pub mod samples;
pub mod standards;

pub use error::{Error, Result};
