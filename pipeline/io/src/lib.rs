//! larc's I/O layer: everything that opens a file. Stages (`stages/`) and kernels never do;
//! they read and write through this crate.
//!
//! - [`tables`]: the Parquet tables that connect stages (schema checked on every read,
//!   provenance in every file, atomic writes), and the Arrow IPC shard files of distributed
//!   runs. The one place a table is opened, so another store (an object store) can come here
//!   without touching a stage.
//! - [`run_folder`]: run folders, their manifest and lock.
//! - [`names`]: file names made from names users choose, distinct for distinct names.
//! - [`progress`]: progress bars and notes on stderr.
//! - [`interrupt`]: what SIGINT, SIGTERM and SIGHUP clean up.

pub mod interrupt;
pub mod names;
pub mod progress;
pub mod run_folder;
pub mod tables;
