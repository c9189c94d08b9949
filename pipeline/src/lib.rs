//! The larc pipeline: everything that moves data between stages and the `larc` command.
//!
//! Stages (in `stages/`) are pure computations; this crate reads recordings
//! ([`mcap_source`]), writes and reads the Parquet tables that connect stages ([`tables`]),
//! and implements each command of the `larc` program.

pub mod bench;
pub mod decode;
pub mod demo;
pub mod frontend;
pub mod inspect;
pub mod interrupt;
pub mod kidnap;
pub mod localise;
pub mod mcap_source;
pub mod progress;
pub mod report;
pub mod run_folder;
pub mod runner;
pub mod spill;
pub mod tables;
pub mod vocabulary;
#[cfg(feature = "zenoh")]
pub mod zenoh;
