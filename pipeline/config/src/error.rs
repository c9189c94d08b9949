//! The configuration's one error type: what is wrong with a pipeline file, a `--set` override
//! or a run's resolved `pipeline.toml`, and with the plan made from it.
//!
//! Every message names where the problem is (the file, `[section]` and key, or the `--set`
//! argument) and, where there is a choice, what would be accepted. A wrapped error (an I/O
//! error, TOML's message, a stage's parameter check) is the variant's source, so that printing
//! the chain (`{:#}` once the binary holds it as an `anyhow::Error`) reads
//! `p.toml: [hmm]: <the stage's message>`.

use std::path::PathBuf;

/// `Result` with the configuration [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can be wrong with a pipeline file, its `--set` overrides or its plan.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    // Reading and parsing.
    /// The pipeline file cannot be read.
    #[error("{}: cannot read the pipeline file", path.display())]
    ReadPipelineFile {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A run's `pipeline.toml` exists but cannot be read.
    #[error("{}: cannot read", path.display())]
    ReadRun {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The text is not TOML.
    #[error("{origin}: not valid TOML")]
    NotToml {
        origin: String,
        #[source]
        source: toml::de::Error,
    },
    /// TOML, but not a pipeline file: an unknown section or key, or a value of the wrong type.
    #[error(
        "{origin}: not a valid pipeline file (profile = \"robust\", \"thesis\", \"baseline\" or \"fused\"; sections: inputs, roles, ground_truth, kidnap, decode, keypoints, histograms, vocabulary, tfidf, global, hmm, metrics)"
    )]
    NotPipelineFile {
        origin: String,
        #[source]
        source: toml::de::Error,
    },
    /// A pipeline file that parses but fails a check; the source says which.
    #[error("{origin}")]
    Invalid {
        origin: String,
        #[source]
        source: Box<Error>,
    },

    // `--set section.key=value`.
    /// A `--set` without `=`.
    #[error("--set `{set}`: expected section.key=value")]
    SetSyntax { set: String },
    /// A `--set` key that does not name a section and a parameter.
    #[error("--set `{set}`: the key must name a section and a parameter, e.g. tfidf.norm=l2")]
    SetKey { set: String },
    /// A `--set` key whose `part` is a value in the document, not a section.
    #[error("--set `{set}`: `{part}` is not a section")]
    SetNotSection { set: String, part: String },

    // `[inputs]`.
    /// No inputs at all.
    #[error("[inputs] names no recordings")]
    NoInputs,
    /// An input without a file.
    #[error("[inputs.{input}] needs `path` (a recording or image folder) or `paths`")]
    InputWithoutPath { input: String },
    /// An input name that cannot name a traversal (it becomes part of file names).
    #[error("input name `{input}` cannot be a traversal name (no '/', '\\\\' or ':')")]
    InputName { input: String },
    /// An input that is a FIFO, socket or device rather than a recording or a folder.
    #[error(
        "[inputs.{input}] {}: {kind}, not a recording or an image folder; give the recording's file (a pipe or FIFO cannot be read twice: copy it to a file first)",
        path.display()
    )]
    SpecialFile {
        input: String,
        path: PathBuf,
        /// What the path is (`a FIFO`, `a socket`, …).
        kind: &'static str,
    },
    /// `topics`, `start` or `end` on an image folder, which has no messages to select.
    #[error(
        "[inputs.{input}] {key}: selects messages of an MCAP recording; {} is an image folder (its frame i is at i / folder_fps seconds)",
        folder.display()
    )]
    FolderSelection {
        input: String,
        key: &'static str,
        folder: PathBuf,
    },

    // `[roles]`.
    /// A role names a traversal that is not an input.
    #[error("[roles] {role}: `{name}` is not one of the inputs ({inputs})")]
    UnknownTraversal {
        /// `vocabulary`, `reference`, `queries`, `kidnap.a` or `kidnap.b`.
        role: &'static str,
        name: String,
        /// The inputs' names, comma-separated.
        inputs: String,
    },
    /// No reference traversals.
    #[error("[roles] needs `reference` traversals")]
    NoReference,
    /// No vocabulary traversals in a profile that trains a vocabulary.
    #[error(
        "[roles] needs `vocabulary` traversals: the {profile} profile{} trains a vocabulary",
        if *.with_kidnap { " with [kidnap]" } else { "" }
    )]
    NoVocabulary {
        profile: &'static str,
        /// The profile trains one only because of `[kidnap]`.
        with_kidnap: bool,
    },

    // `[ground_truth]`.
    /// A `settings` pair that is not (query traversal, reference traversal).
    #[error(
        "[ground_truth.settings] `{query} = \"{reference}\"`: the key must be a query traversal and the value a reference traversal"
    )]
    Settings { query: String, reference: String },
    /// Both kinds of match table.
    #[error("[ground_truth] give matches_bmp or matches_csv, not both")]
    TwoMatchTables,
    /// `tolerance` with a match table, which lists the matches themselves.
    #[error(
        "[ground_truth] tolerance is for frame-aligned ground truth; a match matrix or CSV lists the matches themselves"
    )]
    ToleranceWithTable,
    /// `settings` with a match table, which says which reference each query follows.
    #[error(
        "[ground_truth] settings pair frame-aligned traversals; with a match matrix or CSV the matches say which reference each query follows"
    )]
    SettingsWithTable,

    // `[kidnap]`.
    /// `[kidnap] location` is not a grouping.
    #[error("[kidnap] location")]
    KidnapLocation(#[source] larc_tfidf::Error),
    /// `[kidnap] location = "image"`: kidnapping needs groups of images.
    #[error("[kidnap] location must group images: group, window:N or time:S")]
    KidnapImages,
    /// `[kidnap] labels` with locations that are windows of frames, not traversals.
    #[error(
        "[kidnap] labels name the place of each traversal, for location = \"group\"; location = \"{location}\" has windows of frames, not traversals, as locations"
    )]
    LabelsWithoutGroups { location: String },

    // A stage's own parameter check, under its section.
    #[error("[decode]")]
    Decode(#[source] larc_decode::Error),
    #[error("[keypoints]")]
    Keypoints(#[source] larc_keypoints::Error),
    #[error("[histograms]")]
    Histograms(#[source] larc_histograms::Error),
    #[error("[vocabulary]")]
    Vocabulary(#[source] larc_clustering::Error),
    #[error("[tfidf]")]
    Tfidf(#[source] larc_tfidf::Error),
    #[error("[hmm]")]
    Hmm(#[source] larc_hmm::Error),
    #[error("[metrics]")]
    Metrics(#[source] larc_metrics::retrieval::Error),
    #[error("[global] channel {channel}")]
    GlobalChannel {
        channel: &'static str,
        #[source]
        source: larc_global::Error,
    },
    #[error("[global.seqslam]")]
    Seqslam(#[source] larc_global::Error),

    // Parameters that cannot act in this pipeline: never silence, an error naming what they
    // would need.
    /// `[global]` in the thesis profile.
    #[error(
        "[global] is the whole-image channel of the robust and baseline profiles; this pipeline's profile is thesis"
    )]
    GlobalInThesis,
    /// Group queries in a profile that scores image queries.
    #[error(
        "[tfidf] query = \"{query}\": the {profile} profile scores image queries; group queries need profile = \"thesis\""
    )]
    GroupQueries {
        query: larc_tfidf::Grouping,
        profile: &'static str,
    },
    /// A keypoint channel's section in a profile without keypoint channels.
    #[error(
        "[{section}] acts on the keypoint channels, which the {profile} profile does not use (it localises with [global]); use profile = \"thesis\", or drop the section"
    )]
    KeypointSection {
        section: &'static str,
        profile: &'static str,
    },
    /// `[global] channels` in the baseline profile.
    #[error(
        "[global] channels chooses the robust and fused profiles' whole-image channels; the baseline profile is SeqSLAM on thumbnails"
    )]
    BaselineChannels,
    /// `[global] channels = []` in the robust profile.
    #[error(
        "[global] channels is empty: the robust profile needs at least one of shift_hog, regional"
    )]
    NoChannels,
    /// `thumbnail` among the robust or fused profile's channels.
    #[error(
        "[global] channels: thumbnail is the baseline's channel (SeqSLAM); the robust and fused profiles fuse shift_hog and regional"
    )]
    ThumbnailChannel,
    /// A channel named twice.
    #[error("[global] channels names a channel twice: {list:?}")]
    RepeatedChannel { list: Vec<larc_global::Channel> },
    /// A channel's section for a channel the profile does not use.
    #[error(
        "[global.{section}] sets the {section} channel, which the {profile} profile's channels ({channels}) do not include"
    )]
    UnusedChannel {
        section: &'static str,
        profile: &'static str,
        /// The profile's channels, comma-separated.
        channels: String,
    },
    /// `[global.shortlist]` with the baseline profile, whose thumbnails are compared with every
    /// location.
    #[error(
        "[global.shortlist] shortlists the shift-HOG and regional channels; the baseline profile's thumbnail channel compares every location (SeqSLAM needs every difference)"
    )]
    BaselineShortlist,
    /// `[global.seqslam]` outside the baseline profile.
    #[error(
        "[global.seqslam] is the baseline profile's sequence search; this pipeline's profile is {profile}"
    )]
    SeqslamOutsideBaseline { profile: &'static str },
    /// HMM parameters in the baseline profile, which has no HMM.
    #[error(
        "[hmm]: the baseline profile matches sequences with SeqSLAM ([global.seqslam]), not the HMM; of [hmm] it uses only top_k, peak_window, steps, route, multistart and full_posterior"
    )]
    BaselineHmm,
    /// Multistart runs with SeqSLAM's centred search.
    #[error(
        "[hmm] multistart: SeqSLAM's centred search (global.seqslam.centred = true, as published) looks ahead of each frame, so it has no runs from each start; set hmm.multistart = false, or global.seqslam.centred = false for the online search"
    )]
    CentredMultistart,
    /// `min_split` with the residual vocabulary, which has no tree.
    #[error(
        "[vocabulary] min_split limits which tree nodes are split; method = \"residual\" has no tree (use method = \"tree\" or drop min_split)"
    )]
    ResidualMinSplit,
    /// `steps` with multistart off.
    #[error("[hmm] steps is the length of the multistart runs, which multistart = false turns off")]
    StepsWithoutMultistart,
    /// HMM parameters with group queries, which are not filtered.
    #[error(
        "[hmm] filters image queries along the route; tfidf.query = \"{query}\" makes group queries, which are not filtered"
    )]
    HmmGroupQueries { query: larc_tfidf::Grouping },
    /// `exclude_recent` without a traversal scored against itself.
    #[error(
        "[tfidf] exclude_recent keeps a traversal scored against itself (loop closure) from matching its own recent frames; no query traversal here is also a reference"
    )]
    ExcludeRecentWithoutLoop,
    /// `folder_fps` without an image folder.
    #[error(
        "[decode] folder_fps gives the frames of image folders their timestamps; every input of this pipeline is a recording with its own"
    )]
    FolderFpsUnused,

    // The plan and the resolved file.
    /// An artifact name the plan does not have.
    #[error("the run has no artifact `{name}`")]
    NoArtifact { name: String },
    /// A stage's parameters that do not serialise to JSON for the artifact key (a larc bug).
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// The resolved pipeline that does not serialise to TOML (a larc bug).
    #[error(transparent)]
    ToToml(#[from] toml::ser::Error),
}
