//! One file per command: each turns its arguments into a core
//! configuration once, then runs.

pub(crate) mod benchmark;
pub(crate) mod calibrate;
pub(crate) mod colour;
pub(crate) mod constancy;
pub(crate) mod integrate;
pub(crate) mod intrinsic;
pub(crate) mod ps;
pub(crate) mod render;
