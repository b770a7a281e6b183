//! Photometric stereo: lights and their calibration from spheres, the
//! per-pixel solve, the synthetic renderer and the evaluation against
//! ground truth. Gradients and the
//! integrability check live in [`crate::integrate`].

mod calibrate;
mod evaluate;
mod intensities;
mod lights;
mod mask;
mod reject;
mod render;
mod solve;
mod stack;

pub use calibrate::{
    Circle, Highlight, MATTE_MIN_SHADING, MatteShape, SEARCH_RADIUS, SphereCalibration,
    calibrate_mirror_sphere, find_highlight, fit_circle, matte_intensities, reflect_view,
};
pub use evaluate::{ErrorStats, angular_error, benchmark_error, error_stats};
pub use intensities::estimate_intensities;
pub use lights::{COPLANAR_TOLERANCE, Lights, MIN_LIGHTS, unit_directions};
pub use mask::{
    LEVEL as AUTO_MASK_LEVEL, MIN_COMPONENT, MIN_LEVEL as AUTO_MASK_MIN_LEVEL, auto_mask,
    auto_mask_of_max,
};
pub use reject::{RejectOptions, Rejection, reject_images};
pub use render::{
    Albedo, MirrorSphereOptions, RenderOptions, Scene, Shape, render, render_mirror_sphere,
    ring_lights,
};
pub use solve::{
    BT601, ColourMode, Method, NormalMap, Robust, SINGULAR, SolveOptions, solve, solve_bands,
    solve_stack, solve_stored,
};
pub use stack::{Row, Sample, Source, Stack, Store, StoredView};
