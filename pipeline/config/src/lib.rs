//! What a run is, resolved once: its pipeline file (inputs, roles, ground truth, the profile
//! and every stage's parameters, with `--set` applied and every check made) and its plan (the
//! artifacts it makes, in order, each with its stage, parameters and inputs, which its key
//! covers). Every engine, the report and the Zenoh nodes read a run from here.
//!
//! - [`pipeline_file`]: pipeline files, `--set`, the profiles' defaults and checks.
//! - [`plan`]: the artifacts of a pipeline, per profile.
//! - [`Error`]: what is wrong with a pipeline file, and where.

mod error;
pub mod pipeline_file;
pub mod plan;

pub use error::{Error, Result};
pub use pipeline_file::*;
