//! The ingestion's one error type: why recordings and image folders could not be made into a
//! frames table (`larc decode`, a run's decode nodes, `larc node decode`).
//!
//! Every message names the input (the recording or folder, and in a recording the topic and
//! message index) and, where there is a choice, what would be accepted or how to go on
//! (`--topic`, `--skip-bad`, `mcap sort`). A wrapped error (an I/O error, an MCAP reader's, a
//! table's) is the variant's source, so that printing the chain (`{:#}` once the binary holds
//! it as an `anyhow::Error`) reads `DIR: cannot list the folder: <the I/O error>`. Errors of
//! the MCAP reader ([`McapError`]) and of the tables name their file themselves and are kept as
//! they are.

use std::path::PathBuf;

use crate::mcap_source::McapError;

/// `Result` with the ingestion [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can keep recordings and image folders from becoming a frames table.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    // The options.
    /// A `--start`/`--end` value that is not a time.
    #[error(
        "`{text}` is not a time: give nanoseconds (1700000000123456789), seconds (1700000000.5s) or seconds after the first message (+12.5)"
    )]
    NotATime { text: String },
    /// The decode stage's parameters (`folder_fps`, the verification) fail its check.
    #[error(transparent)]
    Params(Box<larc_decode::Error>),
    /// `--fps` so low that a folder's last frame would be beyond what a timestamp holds.
    #[error(
        "--fps {fps}: frame {frame} of traversal `{traversal}` would be at {seconds:.3e} s, beyond what a timestamp in nanoseconds holds (292 years); give at least {min_fps:.3e} frames per second"
    )]
    FpsTooLow {
        fps: f64,
        /// The traversal's last frame.
        frame: usize,
        traversal: String,
        /// Its time at `fps`.
        seconds: f64,
        /// The lowest rate at which it fits.
        min_fps: f64,
    },
    /// Topics or `--start`/`--end` with only image folders, which have no messages to select.
    #[error(
        "{inputs}: topics and --start/--end select messages of MCAP recordings; an image folder has neither (its frame i is at i / fps seconds): decode a sub-folder, or drop them"
    )]
    SelectionWithoutRecording {
        /// The inputs, comma-separated.
        inputs: String,
    },

    // The inputs.
    /// No inputs at all.
    #[error("no inputs: give MCAP files or image folders")]
    NoInputs,
    /// An input that does not exist or cannot be looked at.
    #[error("{}: cannot open input", path.display())]
    OpenInput {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The same file or folder given twice (perhaps under two paths).
    #[error(
        "{} and {} are the same {kind}: given twice, its frames would be decoded twice",
        first.display(),
        second.display()
    )]
    SameInput {
        first: PathBuf,
        second: PathBuf,
        /// `file` or `folder`.
        kind: &'static str,
    },
    /// One image given as an input.
    #[error("{}: a single image is not a traversal; give its folder", path.display())]
    SingleImage { path: PathBuf },
    /// An input that is neither a recording nor a folder.
    #[error(
        "{}: not an MCAP file (no MCAP magic) and not a folder of images; larc decodes MCAP recordings and folders of JPEG/PNG files",
        path.display()
    )]
    NotAnInput { path: PathBuf },
    /// A folder that cannot be listed.
    #[error("{}: cannot list the folder", path.display())]
    ListFolder {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A folder without images, directly or in its sub-folders.
    #[error(
        "{}: the folder holds no JPEG or PNG images (*.jpg, *.jpeg, *.png), neither directly nor in sub-folders",
        path.display()
    )]
    NoImages { path: PathBuf },
    /// An image of a folder that cannot be read (to hash the folder).
    #[error("{}: cannot read", path.display())]
    ReadImage {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Two inputs that would make traversals of the same name.
    #[error(
        "two inputs would both be traversal `{name}`; rename one or give --traversal to join them"
    )]
    SameTraversal { name: String },

    // Topics.
    /// A recording without image topics.
    #[error(
        "{}: no image topics (sensor_msgs/msg/CompressedImage, sensor_msgs/msg/Image, foxglove.CompressedImage or foxglove.RawImage) in this recording; `larc inspect {}` lists what it holds",
        path.display(),
        path.display()
    )]
    NoImageTopics { path: PathBuf },
    /// A recording with several image topics and no `--topic`.
    #[error(
        "{}: several image topics; choose with --topic:\n{}",
        path.display(),
        topic_lines(topics)
    )]
    SeveralImageTopics {
        path: PathBuf,
        topics: Vec<ImageTopic>,
    },
    /// A `--topic` that the recording does not have, or that holds no images.
    #[error(
        "{}: topic `{topic}` does not exist or holds no images; image topics:\n{}",
        path.display(),
        if topics.is_empty() { "  (none)".to_owned() } else { topic_lines(topics) }
    )]
    UnknownTopic {
        path: PathBuf,
        topic: String,
        /// The recording's image topics.
        topics: Vec<ImageTopic>,
    },
    /// A chosen topic whose schema is not an image schema larc decodes.
    #[error("{input}: topic {topic}: {problem}")]
    TopicSchema {
        /// The recording.
        input: String,
        topic: String,
        /// What is wrong with the schema.
        problem: String,
    },

    // Reading recordings.
    /// The MCAP reader's error (it names the file and where in it).
    #[error(transparent)]
    Mcap(#[from] McapError),
    /// An error that ends the reading of a recording, without `--skip-bad`.
    #[error("(--skip-bad keeps what can be read and reports what was lost; nothing was written)")]
    Unreadable(#[source] McapError),
    /// Joined inputs (`--traversal`) that do not follow one another in time.
    #[error(
        "{input}: its first frame (topic {topic}, log time {log_time} ns) is earlier than the last frame of {before} ({end} ns): --traversal `{traversal}` joins inputs in the order given, and time would run backwards or frames repeat; give the parts of a split recording in time order"
    )]
    JoinBackwards {
        /// The recording.
        input: String,
        topic: String,
        log_time: u64,
        /// The input joined before it, and its last log time.
        before: String,
        end: u64,
        traversal: String,
    },
    /// A message earlier than the reorder window restores.
    #[error(
        "{input}: topic {topic} message {message_index} (log time {log_time} ns) is earlier than a message {window} or more messages before it: the recording is out of time order beyond what larc reorders; re-index it with `mcap sort`"
    )]
    OutOfOrder {
        /// The recording.
        input: String,
        topic: String,
        message_index: u64,
        log_time: u64,
        /// Messages the decoder reorders (its `REORDER_WINDOW`).
        window: usize,
    },
    /// A traversal with more frames than a frame index holds.
    #[error("more than 4 billion frames in one traversal")]
    TooManyFrames,

    // Decoding.
    /// A frame that does not decode or fails verification, without `--skip-bad`.
    #[error(
        "{}: {reason}\n(--skip-bad keeps the other frames and reports the bad ones; nothing was written)",
        frame_place(input, topic.as_deref(), *message_index)
    )]
    BadFrame {
        /// The recording or image file.
        input: String,
        /// The topic, for a message of a recording.
        topic: Option<String>,
        /// The message's index in its topic (for a recording).
        message_index: u64,
        reason: String,
    },
    /// `--start`/`--end` selected no message.
    #[error(
        "no message of the chosen topics lies between --start and --end ({}); the recordings' messages run: {}; nothing was written",
        window,
        ranges.join("; ")
    )]
    NothingSelected {
        /// `--start`/`--end` in words (`1700000000 ns … +12.5 s`).
        window: String,
        /// Per recording, the log times of its messages on the chosen topics.
        ranges: Vec<String>,
    },
    /// No frame decoded.
    #[error(
        "no frame could be decoded{}; nothing was written",
        match first_skipped {
            Some(first) => format!(" ({skipped} skipped: first: {first})"),
            None => String::new(),
        }
    )]
    NothingDecoded {
        /// Frames and messages skipped (`--skip-bad`).
        skipped: usize,
        /// Why the first was.
        first_skipped: Option<String>,
    },

    // The output.
    /// The output's folder does not exist.
    #[error("{}: the output folder does not exist", path.display())]
    NoOutputFolder { path: PathBuf },
    /// The frames table cannot be written, or an input's identity cannot be hashed (the
    /// table error names the file).
    #[error(transparent)]
    Table(Box<larc_io::tables::TableError>),
    /// Frames that do not make a frames table's batch.
    #[error(transparent)]
    Schema(Box<larc_schemas::SchemaError>),
    /// The skipped frames do not serialise to JSON for the table's metadata (a larc bug).
    #[error(transparent)]
    Json(#[from] serde_json::Error),
}

// The stage's, the table's and the schema's errors are large and rare: boxed, so that every
// `Result` of this crate stays small.
impl From<larc_decode::Error> for Error {
    fn from(e: larc_decode::Error) -> Self {
        Error::Params(Box::new(e))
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

/// An image topic of a recording: its name, schema(s) and messages.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ImageTopic {
    pub topic: String,
    /// The schema, or the schemas joined by ` + ` when its channels differ.
    pub schema: String,
    pub messages: u64,
}

/// The topics, one indented line each.
fn topic_lines(topics: &[ImageTopic]) -> String {
    topics
        .iter()
        .map(|t| format!("  {}  ({}, {} messages)", t.topic, t.schema, t.messages))
        .collect::<Vec<_>>()
        .join("\n")
}

/// Where a frame came from: the file, or the recording, topic and message index.
fn frame_place(input: &str, topic: Option<&str>, message_index: u64) -> String {
    match topic {
        Some(t) => format!("{input}, topic {t}, message {message_index}"),
        None => input.to_owned(),
    }
}
