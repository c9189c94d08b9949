//! larc's stage kernels: each stage's work on one batch, the provenance of the table it
//! writes and the batch sizes that decide the table's bytes, and the stage commands over whole
//! tables built from them. Every path that runs a stage (a local run, `larc stage`, the
//! single-stage commands, a Ray task, a Zenoh node, live localisation) calls these.
//!
//! - [`decode`]: recordings and image folders into a frames table.
//! - [`frontend`]: keypoints and histograms of batches of frames.
//! - [`vocabulary`]: training a vocabulary, words of descriptors.
//! - [`localise`]: the location index, scores, the filter, metrics (LA-R and LA-RC).
//! - [`kidnap`]: the thesis' kidnapping experiment.
//! - [`inspect`]: what a file is.
//! - [`bench`]: `larc bench frontend`.

pub mod bench;
pub mod decode;
pub mod frontend;
pub mod inspect;
pub mod kidnap;
pub mod localise;
pub mod vocabulary;
