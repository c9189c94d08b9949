//! larc's ingestion: what turns a robot's recordings into the `frames` table every stage reads
//! (the decode stage of the thesis' pipeline, §2.1). The pixels are the decode stage crate's
//! (`larc-decode`); this crate finds the images: in MCAP recordings, read as a stream one
//! chunk at a time and checked record by record before the `mcap` crate sees them, and in
//! image folders, in natural order.
//!
//! - [`mcap_source`]: MCAP recordings as a stream of image messages, their summary.
//! - [`decode`]: recordings and image folders into a frames table (`larc decode`, the run's
//!   decode nodes, `larc node decode`); its errors are [`Error`].

pub mod decode;
mod error;
pub mod mcap_source;

pub use error::{Error, ImageTopic, Result};
