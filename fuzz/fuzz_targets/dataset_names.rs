#![no_main]
//! Fuzz target `dataset_names`: see `../harness.rs`.

#[path = "../harness.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::dataset_names(data));
