#![no_main]
//! Fuzz target `camera_txt`: see `../harness.rs`.

#[path = "../harness.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::camera_txt(data));
