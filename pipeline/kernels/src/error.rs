//! The kernels' one error type: why a stage's work on a batch, a stage command over whole
//! tables, `larc inspect` or `larc bench` failed.
//!
//! Every message names the table or file it is about (and the traversal, frame, column or
//! metadata key where there is one) and, where there is a choice, what would be accepted. A
//! wrapped error (an I/O error, JSON's message, a stage's check) is the variant's source, so
//! that printing the chain (`{:#}` once the binary holds it as an `anyhow::Error`) reads
//! `RUN/vocabulary.parquet: not a valid vocabulary: <the stage's message>`. The errors of a
//! table, a schema or a stage crate that need no more words are passed on as they are
//! (`#[error(transparent)]`): their messages name the file or the parameter themselves.

use std::path::PathBuf;

use larc_schemas::TraversalCounts;

/// `Result` with the kernels' [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can go wrong in a stage's kernels.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    // Errors of the crates below, passed on as they are.
    /// A table that cannot be read or written, or does not hold what its schema says. Boxed,
    /// as the schema's: they are the largest errors here, and every `Result` of the kernels
    /// carries the size of its largest.
    #[error(transparent)]
    Table(Box<larc_io::tables::TableError>),
    /// A table's metadata, rows or pixels that are not larc's.
    #[error(transparent)]
    Schema(Box<larc_schemas::SchemaError>),
    /// An MCAP recording that cannot be summarised.
    #[error(transparent)]
    Mcap(#[from] larc_ingest::mcap_source::McapError),
    /// A run folder's atomic write (its message names the file; its causes follow).
    #[error(transparent)]
    RunFolder(Box<larc_io::run_folder::Error>),
    // A stage crate's own error: a parameter check, or its work on rows it was given (its
    // message names the parameter or the row).
    #[error(transparent)]
    Keypoints(#[from] larc_keypoints::Error),
    #[error(transparent)]
    Histograms(#[from] larc_histograms::Error),
    #[error(transparent)]
    Clustering(#[from] larc_clustering::Error),
    #[error(transparent)]
    Tfidf(#[from] larc_tfidf::Error),
    #[error(transparent)]
    Global(#[from] larc_global::Error),
    #[error(transparent)]
    Hmm(#[from] larc_hmm::Error),
    #[error(transparent)]
    Retrieval(#[from] larc_metrics::retrieval::Error),
    #[error(transparent)]
    Route(#[from] larc_metrics::route::Error),
    /// Parameters or provenance that do not serialise to JSON (a larc bug).
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// An I/O error with no more to say than the operating system's (listing a folder
    /// `larc inspect` was given and reading its manifest, the scratch files of the on-disk
    /// sort and of `larc bench`).
    #[error(transparent)]
    Io(std::io::Error),
    /// An error while reading `origin` (a table, or a traversal of it), which the source
    /// says.
    #[error("{origin}")]
    In {
        origin: String,
        #[source]
        source: Box<Error>,
    },

    // Files.
    /// A file that cannot be read.
    #[error("{}: cannot read", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// An output folder that cannot be made.
    #[error("{}: cannot create", path.display())]
    Create {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    // The keypoints stage.
    /// The folder for `--draw` cannot be made.
    #[error("{}: cannot create the drawing folder", path.display())]
    CreateDrawingFolder {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A frame whose keypoints cannot be detected.
    #[error("{origin}: traversal {traversal}, frame {frame}")]
    KeypointsFrame {
        /// The frames table.
        origin: String,
        traversal: String,
        frame: u32,
        /// Boxed, as [`Error::GlobalFrame`]'s: the frame's place and the stage's error together
        /// would make every error of the kernels larger.
        #[source]
        source: Box<larc_keypoints::Error>,
    },
    /// A drawing whose pixels do not match its size (a larc bug).
    #[error("drawn image has the wrong size")]
    DrawnImageSize,
    /// A drawing that does not encode as PNG.
    #[error("{}: cannot encode", path.display())]
    EncodePng {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },

    // The histograms stage.
    /// A keypoint left over once every frame took its own: the keypoints table is not of
    /// these frames, or not in their order.
    #[error(
        "{origin}: keypoint {keypoint} of traversal {traversal} frame {frame} has no frame in {frames_origin} at its place (the keypoints table must come from these frames, in their order)"
    )]
    KeypointWithoutFrame {
        /// The keypoints table.
        origin: String,
        keypoint: u32,
        traversal: String,
        frame: u32,
        /// The frames table.
        frames_origin: String,
    },
    /// Frames whose descriptors cannot be computed.
    #[error("{origin}")]
    Describe {
        /// The frames and keypoints tables described.
        origin: String,
        #[source]
        source: larc_histograms::Error,
    },

    // The vocabulary and the words stage.
    /// A descriptor of another length than the channel's earlier ones.
    #[error(
        "{origin}: descriptors table, row {row} of a batch: channel `{channel}` has {found} values here but {expected} before; every descriptor of a channel must have the same length"
    )]
    DescriptorLength {
        origin: String,
        row: usize,
        channel: String,
        found: usize,
        expected: usize,
    },
    /// A descriptor value that is NaN or infinite.
    #[error("{origin}: descriptors table, channel `{channel}`: value {value} is not finite")]
    DescriptorNotFinite {
        origin: String,
        channel: String,
        value: f32,
    },
    /// A channel's vocabulary that cannot be trained.
    #[error("training channel `{channel}` ({descriptors} descriptors of {values} values)")]
    TrainChannel {
        channel: String,
        descriptors: usize,
        values: usize,
        #[source]
        source: larc_clustering::Error,
    },
    /// A vocabulary table whose `larc.method` is no method.
    #[error("{origin}: larc.method: {problem}")]
    VocabularyMethod {
        origin: String,
        /// The method's parse error: its message is part of this one, not a cause after it.
        problem: larc_clustering::Error,
    },
    /// A vocabulary table whose `larc.k` is not a number.
    #[error("{origin}: larc.k `{k}` is not a number")]
    VocabularyK {
        origin: String,
        k: String,
        #[source]
        source: std::num::ParseIntError,
    },
    /// A vocabulary table without `larc.k`.
    #[error(
        "{origin}: the vocabulary table has no larc.k metadata (the branching factor); it cannot be read"
    )]
    VocabularyWithoutK { origin: String },
    /// A vocabulary table whose nodes are not a vocabulary.
    #[error("{origin}: not a valid vocabulary")]
    NotVocabulary {
        origin: String,
        #[source]
        source: larc_clustering::Error,
    },
    /// Descriptors that cannot be assigned their words.
    #[error("{origin}")]
    Assign {
        /// The descriptors and the vocabulary applied.
        origin: String,
        #[source]
        source: larc_clustering::Error,
    },

    // The index and the scores.
    /// A traversal in two of the words tables given.
    #[error("{}: traversal `{traversal}` is also in another words table given", path.display())]
    TraversalTwice { path: PathBuf, traversal: String },
    /// The TF-IDF index cannot be built.
    #[error("building the location index")]
    BuildIndex(#[source] larc_tfidf::Error),
    /// A location index table without `larc.channels`.
    #[error("{origin}: no larc.channels metadata: the term encoding is unknown")]
    IndexWithoutChannels { origin: String },
    /// A location index table whose rows are not an index.
    #[error("{origin}: not a valid location index")]
    NotIndex {
        origin: String,
        #[source]
        source: larc_tfidf::Error,
    },
    /// Queries that cannot be scored.
    #[error("scoring")]
    Scoring(#[source] larc_tfidf::Error),
    /// Words that cannot be grouped into queries.
    #[error("grouping the queries")]
    GroupQueries(#[source] larc_tfidf::Error),
    /// A scores table without its location catalogue.
    #[error("{origin}: no larc.locations metadata: the scores do not say which locations exist")]
    ScoresWithoutLocations { origin: String },
    /// A scores or posteriors table without its location catalogue.
    #[error("{origin}: no larc.locations metadata")]
    NoLocations { origin: String },

    // The filter.
    /// The observations cannot be calibrated.
    #[error("calibrating the observations")]
    Calibrate(#[source] larc_hmm::Error),
    /// The HMM cannot be learned.
    #[error("learning the HMM")]
    Learn(#[source] larc_hmm::Error),
    /// Scores of query groups given to the filter.
    #[error(
        "{origin}: the scores are of query groups; the filter runs over query frames in time order (score with --query image)"
    )]
    FilterGroupQueries { origin: String },
    /// A posteriors table whose `larc.params` are not the HMM's.
    #[error("{origin}: the recorded parameters are not HMM parameters")]
    NotHmmParams {
        origin: String,
        #[source]
        source: serde_json::Error,
    },

    // The fusion of channels.
    /// A scores table whose rows go back in query order.
    #[error("{origin}: rows of {traversal} frame {frame} out of query order")]
    ScoresOutOfOrder {
        origin: String,
        traversal: String,
        frame: u32,
    },
    /// A score row of no location of the map, or with a score that is no observation.
    #[error(
        "location {location} score {score}: not a location of this map with a finite score ≥ 0"
    )]
    ChannelScore { location: u32, score: f64 },
    /// A zero among a whole-image channel's scores.
    #[error("a score of 0 is not a z-exp score (every location scores exp(z − z_max) > 0)")]
    ZeroZExpScore,
    /// A fusion of no channels.
    #[error("a fusion needs at least one channel")]
    NoFusionChannels,
    /// No channel of a fusion opened (a larc bug: the first one always does).
    #[error("no channel opened")]
    NoChannelOpened,
    /// A channel that does not score what the first one scores.
    #[error(
        "{table}: scores of another map or other query frames than {first} (every channel must score the same queries against the same locations)"
    )]
    FusionMismatch { table: String, first: String },
    /// A frame a whole-image channel has no scores of.
    #[error(
        "{table}: larc.traversals declares {frames} frames of {traversal}, but frame {frame} has no scores"
    )]
    FrameWithoutScores {
        table: String,
        frames: u32,
        traversal: String,
        frame: u32,
    },
    /// A query frame whose scores cannot be used.
    #[error("{origin}: {traversal} frame {frame}")]
    QueryFrame {
        /// The scores or query descriptors table.
        origin: String,
        traversal: String,
        frame: u32,
        #[source]
        source: Box<Error>,
    },
    /// The channels' exponents cannot be learned.
    #[error("learning the fusion's channel weights")]
    FusionWeights(#[source] larc_hmm::Error),

    // The whole-image channels.
    /// A frame whose pixels do not decode.
    #[error("{origin}: traversal {traversal}, frame {frame}")]
    FramePixels {
        /// The frames table.
        origin: String,
        traversal: String,
        frame: u32,
        /// Boxed: the schema error is large, and this variant is rare.
        #[source]
        source: Box<larc_schemas::SchemaError>,
    },
    /// A frame whose whole-image descriptor cannot be computed.
    #[error("{origin}: traversal {traversal}, frame {frame}")]
    GlobalFrame {
        /// The frames table.
        origin: String,
        traversal: String,
        frame: u32,
        /// Boxed: the frame's place and the stage's error together would make every error of
        /// the kernels larger.
        #[source]
        source: Box<larc_global::Error>,
    },
    /// A shift-HOG describer without its tables (a larc bug).
    #[error("a shift-HOG describer without its tables")]
    HogWithoutTables,
    /// A shift-HOG map without its describer (a larc bug).
    #[error("a shift-HOG map without its describer")]
    HogMapWithoutDescriber,
    /// A shortlist on a map of a channel it does not serve (a larc bug: the map builds none).
    #[error("a shortlist needs a shift-HOG or regional map")]
    ShortlistChannel,
    /// SeqSLAM's differences asked of a map of another channel.
    #[error("SeqSLAM's differences need a thumbnail map")]
    DifferencesNeedThumbnails,
    /// Reference descriptors not one per frame, in order.
    #[error(
        "global descriptors of {traversal}: frame {found} where frame {expected} was expected (one row per frame, in order)"
    )]
    GlobalFrameOrder {
        traversal: String,
        found: u32,
        expected: u32,
    },
    /// Query descriptors not one per frame, in order.
    #[error(
        "{origin}: {traversal} frame {found} where frame {expected} was expected (one row per frame, in order)"
    )]
    QueryFrameOrder {
        origin: String,
        traversal: String,
        found: u32,
        expected: u32,
    },
    /// A query table whose rows hold other frames than its `larc.traversals` declares.
    #[error("{origin}: larc.traversals declares {declared:?} frames, the rows hold {found:?}")]
    DeclaredFrames {
        origin: String,
        declared: TraversalCounts,
        found: TraversalCounts,
    },
    /// Descriptors of another stage than `global`.
    #[error(
        "{origin}: descriptors of stage `{stage}`, not global descriptors (`larc run` writes them to global/<traversal>.parquet)"
    )]
    NotGlobalDescriptors { origin: String, stage: String },
    /// Global descriptors whose `larc.params` are not the global stage's.
    #[error("{origin}: larc.params are not global parameters")]
    NotGlobalParams {
        origin: String,
        #[source]
        source: serde_json::Error,
    },
    /// Global descriptors made with other parameters than the ones given.
    #[error("{origin}: made with other global parameters ({recorded}) than these ({given})")]
    OtherGlobalParams {
        origin: String,
        /// The recorded parameters, as JSON.
        recorded: String,
        /// The parameters given, as JSON.
        given: String,
    },
    /// A SeqSLAM step of a query frame that fails.
    #[error("{traversal} frame {frame}")]
    SeqslamFrame {
        traversal: String,
        frame: usize,
        #[source]
        source: larc_global::Error,
    },

    // The kidnapping experiment.
    /// A label map line without a comma.
    #[error("{} line {line}: expected `traversal,label`", path.display())]
    LabelMapLine { path: PathBuf, line: usize },
    /// A partition's locations cannot be indexed.
    #[error("partition {partition}: indexing")]
    KidnapIndex {
        partition: String,
        #[source]
        source: larc_tfidf::Error,
    },
    /// A partition's queries cannot be grouped.
    #[error("partition {partition}: queries")]
    KidnapQueries {
        partition: String,
        #[source]
        source: larc_tfidf::Error,
    },
    /// Kidnap queries that are not groups.
    #[error("kidnapping needs grouped queries")]
    KidnapUngrouped,
    /// `--location image`: kidnapping needs groups of images.
    #[error("kidnapping compares groups of images: use --location group, window:N or time:S")]
    KidnapImages,

    // The ground truth and the metrics.
    /// Several reference traversals and no `--setting` to say which one a query follows.
    #[error(
        "the map has several reference traversals ({references}); say which one each query traversal follows with --setting QUERY=REFERENCE"
    )]
    SeveralReferences {
        /// The reference traversals, comma-separated.
        references: String,
    },
    /// A `--setting` without `=`.
    #[error("`{text}` is not QUERY=REFERENCE")]
    SettingSyntax { text: String },
    /// A table the ground truth is resolved against without its location catalogue.
    #[error("{origin}: no larc.locations metadata: the table does not say which locations exist")]
    TableWithoutLocations { origin: String },
    /// Label ground truth of image queries, which have no labels.
    #[error("label ground truth needs group queries (score with --query group)")]
    LabelsNeedGroups,
    /// A CSV of matches that cannot be read as one.
    #[error("{}", path.display())]
    MatchCsv {
        path: PathBuf,
        #[source]
        source: larc_metrics::retrieval::Error,
    },
    /// A match matrix image that cannot be read as one.
    #[error("{}: not a match matrix", path.display())]
    NotMatchMatrix {
        path: PathBuf,
        #[source]
        source: larc_metrics::retrieval::Error,
    },
    /// A match matrix with more (or fewer) than one query or reference traversal.
    #[error("a match matrix needs exactly one {role} traversal, found {found}")]
    MatchMatrixTraversals {
        /// `query` or `reference`.
        role: &'static str,
        found: usize,
    },
    /// A ground truth that does not resolve against the table's map and queries.
    #[error("{}", path.display())]
    ResolveTruth {
        /// The scores or posteriors table.
        path: PathBuf,
        #[source]
        source: larc_metrics::retrieval::Error,
    },
    /// A truth table without its metadata.
    #[error("{origin}: no larc.{} metadata", larc_schemas::truth::META_KEY)]
    TruthWithoutMeta { origin: String },
    /// The retrieval metrics of a scores table cannot be computed.
    #[error("{origin}")]
    RetrievalOf {
        /// The scores table.
        origin: String,
        #[source]
        source: larc_metrics::retrieval::Error,
    },
    /// The route metrics of a posteriors or scores table cannot be computed.
    #[error("{origin}")]
    RouteOf {
        /// The posteriors or scores table.
        origin: String,
        #[source]
        source: larc_metrics::route::Error,
    },

    // The on-disk sort of the metrics.
    /// No temporary file for the sort.
    #[error("a temporary file for sorting scores (TMPDIR)")]
    SortFile(#[source] std::io::Error),
    /// A sorted segment that cannot be written.
    #[error("sorting scores on disk (TMPDIR)")]
    SortWrite(#[source] std::io::Error),
    /// A sorted segment that cannot be read back.
    #[error("reading sorted scores back (TMPDIR)")]
    SortRead(#[source] std::io::Error),
    /// No temporary file for the ROC groups.
    #[error("a temporary file for ROC groups (TMPDIR)")]
    GroupsFile(#[source] std::io::Error),
    /// The ROC groups cannot be written.
    #[error("writing ROC groups (TMPDIR)")]
    GroupsWrite(#[source] std::io::Error),
    /// The ROC groups cannot be read back.
    #[error("reading ROC groups back (TMPDIR)")]
    GroupsRead(#[source] std::io::Error),

    // `larc inspect`.
    /// A path that cannot be opened.
    #[error("{}: cannot open", path.display())]
    Open {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file of no kind larc inspects.
    #[error("{}: neither an MCAP file, a Parquet file nor a folder; larc inspects those", path.display())]
    UnknownFileKind { path: PathBuf },
    /// A run folder's `manifest.json` that is not JSON.
    #[error("{}: not JSON", path.display())]
    ManifestNotJson {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },

    // `larc bench frontend`.
    /// A frame whose pixels do not decode.
    #[error("{origin}: frame {frame}")]
    BenchFrame {
        origin: String,
        frame: u32,
        /// Boxed: the schema error is large, and this variant is rare.
        #[source]
        source: Box<larc_schemas::SchemaError>,
    },
    /// A decoded frame whose pixels do not match its size (a larc bug).
    #[error("frame size")]
    BenchFrameSize,
    /// A grey image whose pixels do not match its size (a larc bug).
    #[error("grey image size")]
    BenchGreySize,
    /// A frames table with no frames.
    #[error("{origin}: no frames to measure")]
    NoFramesToMeasure { origin: String },
    /// The thread pool of the throughput measurement cannot be built.
    #[error(transparent)]
    ThreadPool(#[from] rayon::ThreadPoolBuildError),
    /// A grey image that cannot be saved for OpenCV.
    #[error(transparent)]
    SaveImage(image::ImageError),
    /// The OpenCV script that failed, with what it printed to stderr.
    #[error("the OpenCV reference failed: {stderr}")]
    OpencvFailed { stderr: String },
    /// The OpenCV script's output that is not JSON.
    #[error("the OpenCV reference printed no JSON")]
    OpencvNoJson(#[source] serde_json::Error),
    /// `--size` without `x`.
    #[error("`{text}` is not a size like 640x480")]
    SizeSyntax { text: String },
    /// A `--size` side that is not a number.
    #[error(transparent)]
    SizeSide(std::num::ParseIntError),
    /// A `--size` side out of range.
    #[error(
        "`{text}`: sides must be between 16 and {} pixels",
        larc_schemas::pixels::MAX_SIDE
    )]
    SizeOutOfRange { text: String },
}

impl Error {
    /// `self` as the source of an error about `origin`.
    pub(crate) fn within(self, origin: impl Into<String>) -> Error {
        Error::In {
            origin: origin.into(),
            source: Box::new(self),
        }
    }
}

impl From<larc_io::run_folder::Error> for Error {
    fn from(e: larc_io::run_folder::Error) -> Error {
        Error::RunFolder(Box::new(e))
    }
}

impl From<larc_io::tables::TableError> for Error {
    fn from(e: larc_io::tables::TableError) -> Error {
        Error::Table(Box::new(e))
    }
}

impl From<larc_schemas::SchemaError> for Error {
    fn from(e: larc_schemas::SchemaError) -> Error {
        Error::Schema(Box::new(e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The error and its sources joined by `: `, as the binary prints them (`{:#}` of anyhow).
    fn chain(e: &dyn std::error::Error) -> String {
        larc_io::progress::error_chain(e)
    }

    #[test]
    fn a_context_reads_before_its_cause() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("labels.csv");
        let e = crate::kidnap::read_label_map(&missing).unwrap_err();
        assert!(matches!(e, Error::Read { .. }), "{e:?}");
        let io = std::fs::read(&missing).unwrap_err();
        assert_eq!(
            chain(&e),
            format!("{}: cannot read: {io}", missing.display())
        );
        // A frame of a table: the table, the frame, then what is wrong with it.
        let e = Error::QueryFrame {
            origin: "scores/q.parquet".into(),
            traversal: "q".into(),
            frame: 3,
            source: Box::new(Error::ZeroZExpScore),
        }
        .within("fusion");
        assert_eq!(
            chain(&e),
            "fusion: scores/q.parquet: q frame 3: a score of 0 is not a z-exp score (every location scores exp(z − z_max) > 0)"
        );
    }

    /// larc-io's run-folder errors keep their whole chain inside [`Error::RunFolder`].
    #[test]
    fn an_error_of_larc_io_keeps_its_causes() {
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("no-such-folder");
        let img = image::RgbImage::new(2, 2);
        let e = crate::keypoints::write_png(&folder.join("f.png"), &img).unwrap_err();
        assert!(matches!(e, Error::RunFolder(_)), "{e:?}");
        let text = chain(&e);
        let top = format!("{}: cannot create a temporary file: ", folder.display());
        assert!(text.starts_with(&top) && text.len() > top.len(), "{text}");
    }
}
