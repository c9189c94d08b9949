//! Fuzz target: see [`larc_fuzz::pixels`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| larc_fuzz::pixels(data));
