//! The report's one error type: why `larc report RUN` could not write the report.
//!
//! Every message names the run folder, file or option it is about and, where there is a
//! choice, what would be accepted. A wrapped error (an I/O error, a table's or a stage's) is
//! the variant's source, so that printing the chain (`{:#}` once the binary holds it as an
//! `anyhow::Error`) reads `RUN/metrics.json: cannot read: <the I/O error>`.

use std::path::PathBuf;

/// `Result` with the report [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can keep a report from being written.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    // The run folder.
    /// The folder does not exist.
    #[error(
        "{}: not a run folder (no such folder); give the folder `larc run --out` wrote",
        path.display()
    )]
    NoSuchFolder { path: PathBuf },
    /// The folder has no readable larc manifest; the source says why.
    #[error("{}: `larc report` needs a run folder written by `larc run`", path.display())]
    NotRunFolder {
        path: PathBuf,
        #[source]
        source: larc_io::run_folder::Error,
    },
    /// A file the report reads does not match the manifest's record of it (edited, truncated
    /// or lost). The message is the check's, with how to remake the run after it.
    #[error("{problem}; {hint}")]
    Unverified {
        /// The manifest check's error (its message is part of this one; it has no source).
        problem: larc_io::run_folder::Error,
        /// How to remake the run.
        hint: String,
    },
    /// The manifest records the metrics without the content of `metrics.json`.
    #[error(
        "{}: the manifest records the metrics without the content of metrics.json (a folder made by an earlier larc), so it cannot be checked; {hint}",
        path.display()
    )]
    MetricsJsonUnrecorded { path: PathBuf, hint: String },
    /// A folder of the run that cannot be listed.
    #[error("{}: cannot list", path.display())]
    List {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file of the run that cannot be read.
    #[error("{}: cannot read", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `metrics.json` that is not larc's.
    #[error(
        "{}: not larc metrics (expected {{\"lar\": {{…}}, \"larc\": {{…}}, \"kidnap\": …}})",
        path.display()
    )]
    NotMetrics {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// A table of the run that cannot be read, or does not hold what its schema says.
    #[error(transparent)]
    Table(#[from] larc_io::tables::TableError),
    /// A table's metadata or rows that are not larc's.
    #[error(transparent)]
    Schema(#[from] larc_schemas::SchemaError),
    /// The run's `pipeline.toml`.
    #[error(transparent)]
    Pipeline(#[from] larc_config::Error),
    /// A scores table, or the filter model of a posteriors table, as `larc_kernels` reads
    /// them (its messages name the file).
    #[error(transparent)]
    Kernels(#[from] larc_kernels::Error),
    /// Kidnap scores without their query groups.
    #[error(
        "{}: kidnap scores without query groups (no larc.queries)",
        path.display()
    )]
    KidnapWithoutGroups { path: PathBuf },
    /// A posteriors table without its location catalogue.
    #[error("{}: no larc.locations metadata", path.display())]
    NoLocations { path: PathBuf },
    /// A query traversal's scores that do not form query sequences.
    #[error("{query}: scores")]
    Sequences {
        query: String,
        #[source]
        source: larc_hmm::Error,
    },
    /// The ground truth of a kidnap partition, rebuilt from the labels.
    #[error(transparent)]
    Metrics(#[from] larc_metrics::retrieval::Error),
    /// A frame whose pixels do not decode.
    #[error("{origin}: {traversal} frame {frame}")]
    Frame {
        origin: String,
        traversal: String,
        frame: u32,
        /// Boxed: the schema error is large, and this variant is rare.
        #[source]
        source: Box<larc_schemas::SchemaError>,
    },

    // The options.
    /// `--query` names a traversal with neither scores nor posteriors.
    #[error(
        "--query {query}: the run has no scores or posteriors of that traversal (it has: {known})"
    )]
    UnknownQuery {
        query: String,
        /// The traversals that have them, comma-separated (`none` when there are none).
        known: String,
    },
    /// `--start` past the query traversal's last frame.
    #[error(
        "--start {start}: {query} has {frames} query frames (0..={})",
        frames.saturating_sub(1)
    )]
    StartOutOfRange {
        start: u32,
        query: String,
        frames: u32,
    },

    // Re-running the filter.
    /// The HMM filter cannot be set up with the posteriors' parameters.
    #[error("setting up the HMM filter")]
    FilterSetup(#[source] larc_hmm::Error),
    /// A step of the filter failed.
    #[error("filtering {traversal} frame {frame}")]
    FilterStep {
        traversal: String,
        frame: usize,
        #[source]
        source: larc_hmm::Error,
    },

    // Drawing and writing.
    /// The embedded font does not load.
    #[error("the embedded DejaVu Sans font could not be loaded (a larc build defect)")]
    Font,
    /// Plotters failed to draw (its error carries only a message).
    #[error("drawing a figure: {0}")]
    Draw(String),
    /// A picture whose buffer does not match its size.
    #[error("a picture buffer of the wrong size (a larc defect)")]
    PictureBuffer,
    /// A figure that does not encode as PNG.
    #[error("encoding a PNG")]
    EncodePng(#[source] image::ImageError),
    /// `report/` cannot be made.
    #[error("{}: cannot create", path.display())]
    Create {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A figure, `report.md` or `index.html` that cannot be written (the message names it).
    #[error(transparent)]
    Write(larc_io::run_folder::Error),
    /// A figure of an earlier report that cannot be removed.
    #[error("{}: cannot remove a stale figure", path.display())]
    RemoveStale {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}
