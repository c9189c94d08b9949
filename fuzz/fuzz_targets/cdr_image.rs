//! Fuzz target: see [`larc_fuzz::cdr_image`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| larc_fuzz::cdr_image(data));
