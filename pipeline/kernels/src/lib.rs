//! larc's stage kernels: each stage's work on one batch, the provenance of the table it
//! writes and the batch sizes that decide the table's bytes, and the stage commands over whole
//! tables built from them (decoding recordings is `larc-ingest`'s). Every path that runs a stage (a local run, `larc stage`, the
//! single-stage commands, a Ray task, a Zenoh node, live localisation) calls these.
//!
//! - [`keypoints`], [`histograms`]: the vision front end over batches of frames.
//! - [`vocabulary`]: training a vocabulary, words of descriptors.
//! - [`global`]: the whole-image channel (shift-HOG, or the SAD thumbnail baseline) and its scores.
//! - [`fusion`]: the fused profile's observation (both channels, a weight learned from the queries).
//! - [`index`], [`score`], [`filter`], [`metrics`]: LA-R and LA-RC over tables.
//! - [`stage`]: the one list of stages ([`stage::StageId`]).
//! - [`batches`]: the batch sizes that decide tables' bytes.
//! - [`kidnap`]: the thesis' kidnapping experiment.
//! - [`inspect`]: what a file is.
//! - [`spill`]: on-disk sorting for the metrics (the ROC's scored pairs).
//! - [`bench`]: `larc bench frontend`.
//! - [`Error`]: the one error type of them all.

pub mod batches;
pub mod bench;
mod error;
pub mod filter;
pub mod fusion;
pub mod global;
pub mod histograms;
pub mod index;
pub mod inspect;
pub mod keypoints;
pub mod kidnap;
pub mod metrics;
pub mod score;
pub mod sequence;
pub mod spill;
pub mod stage;
pub mod vocabulary;

pub use error::{Error, Result};
