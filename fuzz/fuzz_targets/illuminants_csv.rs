#![no_main]
//! Fuzz target `illuminants_csv`: see `../harness.rs`.

#[path = "../harness.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::illuminants_csv(data));
