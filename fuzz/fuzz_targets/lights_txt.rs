#![no_main]
//! Fuzz target `lights_txt`: see `../harness.rs`.

#[path = "../harness.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::lights_txt(data));
