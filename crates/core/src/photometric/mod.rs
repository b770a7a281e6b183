//! Photometric stereo: lights, the per-pixel solve, the synthetic renderer
//! and the evaluation against ground truth. Gradients and the
//! integrability check live in [`crate::integrate`].

mod evaluate;
mod lights;
mod reject;
mod render;
mod solve;

pub use evaluate::{ErrorStats, angular_error, benchmark_error, error_stats};
pub use lights::{COPLANAR_TOLERANCE, Lights, MIN_LIGHTS};
pub use reject::{RejectOptions, Rejection, reject_images};
pub use render::{Albedo, RenderOptions, Scene, Shape, render, ring_lights};
pub use solve::{BT601, ColourMode, Method, NormalMap, Robust, SINGULAR, SolveOptions, solve};
