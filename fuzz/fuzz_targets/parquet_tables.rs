//! Fuzz target: see [`larc_fuzz::parquet_tables`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| larc_fuzz::parquet_tables(data));
