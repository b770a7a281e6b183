//! Photometric stereo: lights, the per-pixel solve, integrability, the
//! synthetic renderer and the evaluation against ground truth.

mod evaluate;
mod integrability;
mod lights;
mod render;
mod solve;

pub use evaluate::{ErrorStats, angular_error, error_stats};
pub use integrability::{
    DEFAULT_INTEGRABILITY_THRESHOLD, Gradients, Integrability, MIN_NZ, gradients_from_normals,
    integrability,
};
pub use lights::{COPLANAR_TOLERANCE, Lights, MIN_LIGHTS};
pub use render::{Albedo, RenderOptions, Scene, Shape, render, ring_lights};
pub use solve::{BT601, ColourMode, Method, NormalMap, SINGULAR, SolveOptions, solve};
