#![no_main]
//! Fuzz target `ffcc_model`: see `../harness.rs`.

#[path = "../harness.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::ffcc_model(data));
