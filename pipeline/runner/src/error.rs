//! The runner's one error type: why a run, a task of a distributed run, the Ray engine, live
//! localisation against a run's map, `larc demo` or `larc bench quality` stopped.
//!
//! Every message names what it is about (the run folder, file, node, task or shard, the option)
//! and, where there is a way out, says it (run the same `larc run` again, give another
//! `--out`, install Ray). A wrapped error (an I/O error, a table's, the run folder's, the
//! configuration's, a stage's) is the variant's source, so that printing the chain (`{:#}` once
//! the binary holds it as an `anyhow::Error`) reads
//! `stage keypoints, artifact keypoints/day: <the stage's message>`.
//!
//! `larc_kernels` (the stages' work over tables and batches, the readers of vocabularies,
//! indexes and filter models, their provenance) returns its own error; [`Error::Kernels`]
//! carries it.

use std::path::PathBuf;

use larc_config::plan::NodeKind;
use larc_kernels::stage::StageId;

/// `Result` with the runner [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can stop a run, a task, the Ray engine, live localisation, the demo or the benchmark.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    // Files and folders of a run.
    /// A folder cannot be created.
    #[error("{}: cannot create", path.display())]
    CreateFolder {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file or a folder cannot be read (its metadata or content).
    #[error("{}: cannot read", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A folder (an input's image folder) cannot be listed.
    #[error("{}: cannot list", path.display())]
    List {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file cannot be written.
    #[error("{}: cannot write", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file or a folder cannot be removed.
    #[error("{}: cannot remove", path.display())]
    Remove {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    // Copying an artifact of another run (`--from`).
    /// The temporary file of a copy cannot be created.
    #[error("{}: cannot create a temporary file", dir.display())]
    CreateTemporary {
        dir: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The source of a copy cannot be copied.
    #[error("copying {}", src.display())]
    Copy {
        src: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The copy cannot be given a new file's permissions (it keeps a new file's mode, not the
    /// source's).
    #[error("{}: cannot give the copy a new file's permissions", path.display())]
    CopyMode {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The copy cannot be synced.
    #[error("{}: cannot sync", path.display())]
    Sync {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The copy cannot be renamed to its name.
    #[error("{}: cannot rename into place", path.display())]
    Rename {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    // The run and its nodes.
    /// No pipeline file and no run to take one from.
    #[error("give a pipeline file, or --from RUN to start from a run's pipeline")]
    NoPipeline,
    /// The run folder cannot be created.
    #[error("{}: cannot create the run folder", path.display())]
    CreateRunFolder {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The run folder's absolute path cannot be found.
    #[error("{}: cannot resolve the run folder", path.display())]
    ResolveRunFolder {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// An input of the pipeline inside the run folder (or the folder itself), which the run
    /// would write over.
    #[error(
        "[inputs.{input}] {} is inside the run folder {} (or is it): a run writes and replaces files in its folder; give --out a folder of its own",
        file.display(),
        root.display()
    )]
    InputInRunFolder {
        input: String,
        file: PathBuf,
        root: PathBuf,
    },
    /// A node whose input node comes after it in the plan (a larc bug).
    #[error("{node}: its input {input} is not in the plan before it")]
    InputNotPlanned { node: String, input: String },
    /// The identity of a node's input file cannot be made.
    #[error("{node}: input {}", path.display())]
    Input {
        node: String,
        path: PathBuf,
        #[source]
        source: Box<Error>,
    },
    /// A node's stage failed; the source says why.
    #[error("stage {stage}, artifact {artifact}")]
    Stage {
        stage: StageId,
        artifact: String,
        #[source]
        source: Box<Error>,
    },
    /// The kidnap node of a pipeline without `[kidnap]` (a larc bug: the plan has no such
    /// node then).
    #[error("the pipeline has no [kidnap] section")]
    NoKidnap,
    /// `[kidnap] location` that is not a grouping (the configuration checks it first).
    #[error("[kidnap] location")]
    KidnapLocation(#[source] larc_tfidf::Error),
    /// The kidnapping outcome the kidnap node wrote cannot be read (the message is its path).
    #[error("{}", path.display())]
    ReadKidnapOutcome {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The kidnapping outcome is not the JSON the kidnap node writes.
    #[error("{}: not a kidnapping outcome", path.display())]
    NotKidnapOutcome {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// The metrics table cannot be written (boxed: the table error is large).
    #[error("writing the metrics table")]
    WriteMetrics(#[source] Box<larc_io::tables::TableError>),
    /// A `pipeline.toml` of a run folder (a task's, or the map's of live localisation) that
    /// cannot be read.
    #[error("{}: not a run folder", path.display())]
    NotRunFolder {
        path: PathBuf,
        /// Boxed: the configuration's error is large.
        #[source]
        source: Box<larc_config::Error>,
    },

    // Tasks of a distributed run ([`crate::tasks`]).
    /// The run folder has no task plan.
    #[error(
        "{}: no task plan (a distributed `larc run` writes it before its tasks run)",
        path.display()
    )]
    NoTaskPlan {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The task plan is not larc's JSON.
    #[error("{}: not a larc task plan", path.display())]
    NotTaskPlan {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// The task plan was made by another version of larc.
    #[error(
        "{}: planned by larc {planned}, this is larc {}: every machine of a run needs the same larc",
        path.display(),
        larc_schemas::LARC_VERSION
    )]
    PlannedByOtherLarc { path: PathBuf, planned: String },
    /// A task id the plan does not have.
    #[error("the run's plan has no task `{id}`")]
    NoTask { id: String },
    /// A node the task plan names that the run's plan does not have.
    #[error("the run's plan has no node {kind:?}")]
    NoNode { kind: NodeKind },
    /// A shard of a stage that is not cut by rows (a larc bug).
    #[error("the {stage} stage is not sharded by rows")]
    NotShardedByRows { stage: StageId },
    /// A task's record of a node that is not its JSON.
    #[error("{}: not a task record", path.display())]
    NotTaskRecord {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// A node a task needs that is not finished.
    #[error("{name} is not finished (its task has not run, or its file changed)")]
    NotFinished { name: String },
    /// A shard task's record that is not its JSON.
    #[error("{}: not a shard record", path.display())]
    NotShardRecord {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// A shard to merge whose task has not recorded it.
    #[error("shard {id} is not finished ({} is missing)", path.display())]
    ShardNotFinished {
        id: String,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A shard file to merge that is not what its task wrote.
    #[error(
        "shard {id}: {} is not the file its task wrote (recorded {expected}, found {found}); nothing was merged. Run the same `larc run` again: the shard is computed again and merged",
        path.display()
    )]
    ShardChanged {
        id: String,
        path: PathBuf,
        /// The content identity the shard's record holds.
        expected: String,
        /// The file's content identity, or `an unreadable file: <why>`.
        found: String,
    },

    // The Ray engine ([`crate::ray`]).
    /// `--from` with the Ray engine.
    #[error("--from copies artifacts of another run folder; use it with the local engine")]
    RayFrom,
    /// `--shard-frames` that is not a whole number of read batches.
    #[error(
        "--shard-frames {given}: shards are whole read batches of {batch} frames; give a multiple of {batch}"
    )]
    ShardFrames { given: u32, batch: usize },
    /// A node the driver reported done without a record whose files match.
    #[error(
        "{node}: the Ray driver reported its task done, but the artifact has no record whose files match ({}); the run is not complete. Run the same command again: tasks whose outputs are intact are not run again",
        records.display()
    )]
    NoRecord {
        node: String,
        /// The folder of the tasks' records.
        records: PathBuf,
    },
    /// The path of the running larc, which tasks run by default, is not known.
    #[error("the path of this larc binary")]
    CurrentExe(#[source] std::io::Error),
    /// The temporary folder of a local Ray cluster cannot be made.
    #[error("a temporary folder for a local Ray cluster")]
    RayTempFolder(#[source] std::io::Error),
    /// The driver's log cannot be created.
    #[error("{}: cannot create", path.display())]
    CreateDriverLog {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The driver cannot be started with this Python.
    #[error(
        "cannot start the Ray driver with `{}`: install Ray for it (`python3 -m venv V && V/bin/pip install ray==2.61.0`) and give it with --ray-python V/bin/python or LARC_RAY_PYTHON",
        python.display()
    )]
    StartDriver {
        python: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The driver started without the pipe of its output (never: it is piped).
    #[error("the Ray driver's output")]
    NoDriverOutput,
    /// The driver's output cannot be read.
    #[error("reading the Ray driver's output")]
    ReadDriverOutput(#[source] std::io::Error),
    /// The driver did not start the run within `--connect-timeout`.
    #[error(
        "{target} did not start the run within {seconds:.0} s ({}): is it a Ray head's GCS address (HOST:PORT of `ray start --head --port=PORT`), and is {} a Python with Ray? (--connect-timeout waits longer){log}",
        if *answered { "it answered, but ray.init did not return" } else { "the driver reported nothing" },
        python.display()
    )]
    ConnectTimeout {
        /// `a local Ray cluster` or `Ray at HOST:PORT`.
        target: String,
        seconds: f64,
        /// The driver reported that it was connecting (the address is a Ray head).
        answered: bool,
        python: PathBuf,
        /// What the driver's log says, with its path, or empty.
        log: String,
    },
    /// Waiting for the driver to exit failed.
    #[error("waiting for the Ray driver")]
    WaitDriver(#[source] std::io::Error),
    /// An error that ended the whole run, as the driver reported it.
    #[error("Ray: {error}{log}")]
    RayFailed {
        error: String,
        /// What the driver's log says, with its path, or empty.
        log: String,
    },
    /// Tasks that failed, or were not run because a task they need failed.
    #[error(
        "{} task(s) did not finish; the finished ones are kept and a rerun resumes from them:\n  {}",
        failures.len(),
        failures.join("\n  ")
    )]
    TasksFailed {
        /// Per task, `<task>: <why>`.
        failures: Vec<String>,
    },
    /// The driver exited with an error before the run ended.
    #[error("the Ray driver exited with {status} before the run ended{log}")]
    DriverExited {
        status: std::process::ExitStatus,
        /// What the driver's log says, with its path, or empty.
        log: String,
    },
    /// The driver exited without reaching a cluster, or without reporting that its tasks
    /// finished: not a Python with Ray.
    #[error(
        "the Ray driver (`{}`) exited without {}: no task was run through Ray. Is it a Python with Ray 2.61 (`V/bin/python -c 'import ray'`)?{log}",
        python.display(),
        if *reached { "reporting that its tasks finished" } else { "reaching a cluster" }
    )]
    DriverUnfinished {
        python: PathBuf,
        /// The driver reached a cluster.
        reached: bool,
        /// What the driver's log says, with its path, or empty.
        log: String,
    },

    // Live localisation against a run's map ([`crate::live`]).
    /// A map run that scores groups of images.
    #[error(
        "{}: the run scores `{query}` queries; live localisation scores one image at a time (tfidf.query = \"image\")",
        run.display()
    )]
    MapGroupQueries {
        run: PathBuf,
        query: larc_tfidf::Grouping,
    },
    /// A map table that is not what the run's manifest records.
    #[error("--map {}: the map cannot be trusted", run.display())]
    UntrustedMap {
        run: PathBuf,
        /// Boxed: the run folder's error is large.
        #[source]
        source: Box<larc_io::run_folder::Error>,
    },
    /// A map run of the baseline profile.
    #[error(
        "{}: the run's profile is baseline, SeqSLAM as published, whose search looks ahead of each frame; live localisation takes a map run of profile robust, fused or thesis",
        run.display()
    )]
    BaselineMap { run: PathBuf },
    /// A whole-image channel's map with other locations than the first channel's.
    #[error(
        "{}: the {channel} channel's map has other locations than the run's first channel",
        run.display()
    )]
    ChannelLocations { run: PathBuf, channel: &'static str },
    /// A map run without any channel (a larc bug: every profile has one).
    #[error("the run's profile has no channel")]
    NoChannel,
    /// A fused map run without the channel weights it learned.
    #[error(
        "{}: the run fuses its channels, but no scores table holds the learned channel weights; run `larc run` to the end first",
        run.display()
    )]
    NoFusionWeights { run: PathBuf },
    /// A map run that learns its HMM or calibration without a posteriors table that holds it.
    #[error(
        "{}: the run learns its HMM ([hmm.learn]) or calibrates its observations ([hmm.calibrate]) but no posteriors table holds what it learned; run `larc run` to the end first",
        run.display()
    )]
    NothingLearned { run: PathBuf },
    /// A live frame's keypoints (`key`: the key expression it arrived on).
    #[error("{key}: keypoints")]
    FrameKeypoints {
        key: String,
        #[source]
        source: larc_keypoints::Error,
    },
    /// A live frame's histograms.
    #[error("{key}: histograms")]
    FrameHistograms {
        key: String,
        #[source]
        source: larc_histograms::Error,
    },
    /// A live frame's words (the source is [`Error::Kernels`]).
    #[error("{key}: words")]
    FrameWords {
        key: String,
        #[source]
        source: Box<Error>,
    },

    // `larc demo` ([`crate::demo`]).
    /// `--out` that is a file.
    #[error("--out {}: not a folder; give the demo a new or empty folder", out.display())]
    DemoOutNotFolder { out: PathBuf },
    /// `--out` that cannot be listed.
    #[error("--out {}: cannot read the folder", out.display())]
    DemoReadOut {
        out: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `--out` that holds files and was not made by the demo.
    #[error(
        "--out {}: this folder is not empty and was not made by `larc demo` (it has no {marker} file); the demo writes and replaces data/, pipelines/, runs/ and ground_truth/ there, so it only uses a new or empty folder, or one an earlier `larc demo` made: give another --out",
        out.display(),
        marker = crate::demo::MARKER
    )]
    DemoOutNotEmpty { out: PathBuf },
    /// `--out` that cannot be created.
    #[error("--out {}: cannot create", out.display())]
    DemoCreateOut {
        out: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `--out`'s absolute path cannot be found.
    #[error("--out {}: cannot resolve the folder", out.display())]
    DemoResolveOut {
        out: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The working directory, which the demo's runs resolve paths from, is not known.
    #[error("the working directory")]
    CurrentDir(#[source] std::io::Error),
    /// `--data` that does not exist.
    #[error("{}: no such dataset", dir.display())]
    NoDataset {
        dir: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `--data` in no layout larc knows.
    #[error("{}: not a dataset layout larc knows", dir.display())]
    UnknownLayout {
        dir: PathBuf,
        /// Boxed: the data set's error is large.
        #[source]
        source: Box<larc_datasets::Error>,
    },
    /// A synthetic setting without its three traversals.
    #[error(
        "{}: setting {setting} lacks a train, reference or query traversal",
        data.display()
    )]
    SettingIncomplete { data: PathBuf, setting: String },
    /// A synthetic setting without the ground truth of its query traversal.
    #[error(
        "{}: no ground truth for {setting} {query} → {reference}",
        data.display()
    )]
    NoGroundTruth {
        data: PathBuf,
        setting: String,
        query: String,
        reference: String,
    },
    /// A dataset of traversals that are fewer than two or not frame-aligned.
    #[error(
        "{}: the demo needs at least two frame-aligned traversals (like Gardens Point); write a pipeline file for other layouts (see examples/)",
        dir.display()
    )]
    TooFewTraversals { dir: PathBuf },
    /// A single sequence without its ground truth.
    #[error(
        "{}: a single sequence needs its ground truth (a samples_GT.bmp next to it)",
        dir.display()
    )]
    SequenceWithoutTruth { dir: PathBuf },
    /// Places without a place of two panoramas.
    #[error(
        "{}: kidnapping needs at least two panoramas of some place",
        dir.display()
    )]
    TooFewPanoramas { dir: PathBuf },
    /// A folder of recordings.
    #[error(
        "{}: a folder of recordings has no ground truth the demo can use; write a pipeline file (see examples/) and use larc run",
        dir.display()
    )]
    RecordingsWithoutTruth { dir: PathBuf },

    // `larc bench quality` ([`crate::quality`]).
    /// The shared datasets' folder does not exist.
    #[error("{}: the shared datasets are not there", path.display())]
    NoSharedData {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A case's run with one profile failed.
    #[error("{case} with profile {profile}")]
    BenchRun {
        case: String,
        profile: String,
        #[source]
        source: Box<Error>,
    },
    /// A run's `metrics.json` without a metric of the table.
    #[error("no {metric}")]
    NoMetric {
        /// `LA-R Recall@1` or `LA-RC Recall@1`.
        metric: &'static str,
    },
    /// A decoded frame whose pixels are not its size (a larc bug).
    #[error("a decoded frame of the wrong size")]
    FrameSize,
    /// A downsampled frame cannot be written into its folder.
    #[error("{}: cannot write", dir.display())]
    WriteImage {
        dir: PathBuf,
        #[source]
        source: image::ImageError,
    },

    // Errors of other larc crates, as they are (they name their file or origin).
    /// A run folder, its manifest, or a file checked against it.
    #[error(transparent)]
    RunFolder(Box<larc_io::run_folder::Error>),
    /// A table file, or a file's identity.
    #[error(transparent)]
    Table(Box<larc_io::tables::TableError>),
    /// A table's rows or metadata that are not larc's.
    #[error(transparent)]
    Schema(Box<larc_schemas::SchemaError>),
    /// The pipeline file, its `--set`s, or its plan.
    #[error(transparent)]
    Config(Box<larc_config::Error>),
    /// Decoding a traversal.
    #[error(transparent)]
    Ingest(Box<larc_ingest::Error>),
    /// The demo's data set.
    #[error(transparent)]
    Datasets(#[from] larc_datasets::Error),
    /// `--force-stage` (`larc stage NAME`) that names no stage.
    #[error(transparent)]
    UnknownStage(#[from] larc_kernels::stage::UnknownStage),
    /// The map run's HMM parameters, or a live filter's step.
    #[error(transparent)]
    Hmm(#[from] larc_hmm::Error),
    /// A report, a record or metrics that do not serialise to JSON (a larc bug).
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// An error of `larc_kernels` (a stage's work over whole tables or one batch, reading a
    /// vocabulary, an index or a filter model, making provenance), as it is.
    #[error(transparent)]
    Kernels(Box<larc_kernels::Error>),
}

// The large errors of other crates are boxed, so that every `Result` of this crate stays
// small; `?` boxes them.
impl From<larc_kernels::Error> for Error {
    fn from(e: larc_kernels::Error) -> Self {
        Error::Kernels(Box::new(e))
    }
}

impl From<larc_io::run_folder::Error> for Error {
    fn from(e: larc_io::run_folder::Error) -> Self {
        Error::RunFolder(Box::new(e))
    }
}

impl From<larc_io::tables::TableError> for Error {
    fn from(e: larc_io::tables::TableError) -> Self {
        Error::Table(Box::new(e))
    }
}

impl From<larc_schemas::SchemaError> for Error {
    fn from(e: larc_schemas::SchemaError) -> Self {
        Error::Schema(Box::new(e))
    }
}

impl From<larc_config::Error> for Error {
    fn from(e: larc_config::Error) -> Self {
        Error::Config(Box::new(e))
    }
}

impl From<larc_ingest::Error> for Error {
    fn from(e: larc_ingest::Error) -> Self {
        Error::Ingest(Box::new(e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_chain_reads_as_the_binary_prints_it() {
        // A stage's failure reads `stage S, artifact A: ` and then larc-kernels' own chain.
        let e = Error::Stage {
            stage: StageId::Keypoints,
            artifact: "keypoints/day".into(),
            source: Box::new(Error::from(larc_kernels::Error::ShortlistChannel)),
        };
        assert_eq!(
            format!("{:#}", anyhow::Error::from(e)),
            "stage keypoints, artifact keypoints/day: a shortlist needs a shift-HOG or regional map"
        );
        // A wrapped I/O error is the source of a message that names the file.
        let e = Error::NoTaskPlan {
            path: "RUN/.larc/plan.json".into(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "gone"),
        };
        assert_eq!(
            format!("{:#}", anyhow::Error::from(e)),
            "RUN/.larc/plan.json: no task plan (a distributed `larc run` writes it before its tasks run): gone"
        );
        // The errors of other crates read as they are.
        let e = Error::from(larc_config::Error::NoInputs);
        assert_eq!(
            format!("{:#}", anyhow::Error::from(e)),
            "[inputs] names no recordings"
        );
    }
}
