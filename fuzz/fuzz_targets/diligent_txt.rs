#![no_main]
//! Fuzz target `diligent_txt`: see `../harness.rs`.

#[path = "../harness.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::diligent_txt(data));
