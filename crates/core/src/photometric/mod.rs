//! Photometric stereo: lights, the per-pixel solve, the synthetic renderer
//! and the evaluation against ground truth. Gradients and the
//! integrability check live in [`crate::integrate`].

mod evaluate;
mod lights;
mod render;
mod solve;

pub use evaluate::{ErrorStats, angular_error, benchmark_error, error_stats};
pub use lights::{COPLANAR_TOLERANCE, Lights, MIN_LIGHTS};
pub use render::{Albedo, RenderOptions, Scene, Shape, render, ring_lights};
pub use solve::{BT601, ColourMode, Method, NormalMap, Robust, SINGULAR, SolveOptions, solve};
