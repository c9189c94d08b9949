//! Fuzz target: see [`larc_fuzz::mcap_source`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| larc_fuzz::mcap_source(data));
