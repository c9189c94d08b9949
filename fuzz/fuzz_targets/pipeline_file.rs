//! Fuzz target: see [`larc_fuzz::pipeline_file`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| larc_fuzz::pipeline_file(data));
