//! The tables that cross larc's stage boundaries: their Arrow schemas, versions, provenance
//! metadata and validation.
//!
//! Every stage of larc reads and writes Arrow record batches whose schema is defined here and
//! nowhere else. A table is identified by a [`Table`] value; [`Table::schema`] is its Arrow
//! schema and [`Table::version`] the version written into every file. [`validate`] is called
//! on every read: a file whose columns are not the expected ones is rejected with a
//! [`SchemaError`] naming the file, the column, what was expected and what was found.
//!
//! Every file larc writes carries [`Provenance`] as key-value metadata: the table and schema
//! version, the stage that wrote it, its parameters, the content hashes of its inputs and the
//! larc version, so that a run folder explains itself and a rerun can tell whether an artifact
//! is still current.
//!
//! The data path is one direction:
//!
//! | table | written by | one row per |
//! |---|---|---|
//! | [`frames`] | decode | image |
//! | [`keypoints`] | keypoints | keypoint |
//! | [`descriptors`] | histograms | keypoint × channel |
//! | [`vocabulary`] | vocabulary train | cluster node |
//! | [`words`] | vocabulary assign | keypoint × channel |
//! | [`location_index`] | index | location |
//! | [`scores`] | score | (query, location) pair kept |
//! | [`posteriors`] | filter | query step of a filter run |
//! | [`truth`] | truth | query: its true locations in the map |
//! | [`metrics`] | metrics | metric value or curve point |
//!
//! [`columns`] has the typed column accessors the stages' Arrow adapters use, and [`pixels`]
//! turns a frame's stored bytes (JPEG, PNG or raw ROS encodings) into pixels.

pub mod budget;
pub mod columns;
pub mod descriptors;
mod error;
pub mod frames;
pub mod keypoints;
pub mod location_index;
pub mod metrics;
pub mod pixels;
pub mod posteriors;
mod provenance;
pub mod scores;
mod table;
pub mod truth;
pub mod vocabulary;
pub mod words;

pub use error::{Result, SchemaError};
pub use provenance::{InputIdentity, Provenance, TraversalCounts};
pub use table::{Table, validate};

/// The larc version written into every file's provenance.
pub const LARC_VERSION: &str = env!("CARGO_PKG_VERSION");
