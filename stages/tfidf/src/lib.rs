//! The TF-IDF stage (LA-R, thesis chapter 3): an inverted index of known locations and the
//! relevance scores of query images against it.
//!
//! A **location** is a group of reference frames ([`Grouping`]: one image, one traversal such as
//! a 360° panorama, a window of frames, a time window). A **term** is a visual word at one
//! vocabulary level of one descriptor channel, packed as a [`Term`]. [`TfidfIndex::build`] counts
//! the terms of every location and weights them:
//!
//! - term frequency `TF_ij = freq_ij / max_l freq_lj` (eq. 3.1), the maximum running over every
//!   term (all counted levels and channels) of location `j`;
//! - inverse document frequency `IDF_i = ln(N / n_i)` (eq. 3.2), `N` locations, `n_i` of them
//!   containing term `i` (natural logarithm: the base only scales every score alike);
//! - weight `w_ij = TF_ij · IDF_i` (eq. 3.3).
//!
//! [`TfidfIndex::score`] scores each query `q` (an image, or a group of images for kidnapping)
//! against every location sharing a term with it, `F_q · W_j` (eq. 3.4) or one of the
//! normalisations of [`Norm`], walking the posting lists of the query's terms, so that the cost
//! follows the shared postings rather than the number of locations. With `top_k` set, the
//! dot-product norms first bound every location's score from a 16-bit quantised pass over the
//! most common terms (stored as dense byte columns) and then score exactly only the locations
//! whose upper bound reaches the K-th best lower bound: the rows are the same, bit for bit, as
//! the first K of the full ranking (see `score.rs`).
//!
//! Scores are `f64` computed from the integer counts and `IDF` in a fixed order (ascending term),
//! so every path (exact, pre-filtered, any thread count) gives identical values. The `weights`
//! column of the index table is the same `w_ij` rounded to `f32`, for people reading the table.
//!
//! **Self-score** ([`TfidfIndex::self_scores`]): each location scored against its own term counts;
//! [`TfidfIndex::under_represented`] lists locations whose self-score is low next to the others'
//! (thesis §3.3: places that need more images).
//!
//! The stage does no I/O: the pipeline reads `words` rows and writes the `location_index` and
//! `scores` tables through `larc-schemas`.

mod grouping;
mod index;
mod params;
mod query;
mod score;
pub mod synthetic;
mod terms;

pub use grouping::Timestamps;
pub use index::{IndexBuilder, TfidfIndex, UnderRepresented};
pub use larc_schemas::location_index::Term;
pub use params::{DEFAULT_TOP_K, Grouping, IndexParams, Norm, ScoreParams};
pub use query::{Queries, QueriesBuilder};
pub use score::{ScorePath, Scored, Scorer};
pub use terms::{TermMap, exclude_recent, score_rows};

/// `Result` with the TF-IDF [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can be wrong with the words, frame counts, parameters or index rows.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A parameter that cannot work.
    #[error("parameter `{param}`: {problem}")]
    Params {
        param: &'static str,
        problem: String,
    },
    /// The traversal order does not match the traversals that have frames.
    #[error("{0}")]
    Order(String),
    /// A word row names a traversal without a frame count.
    #[error(
        "{role} words name traversal `{traversal}`, which has no frame count; counted traversals: {known} (frame counts come from the words' provenance, `larc.traversals`)"
    )]
    UnknownTraversal {
        role: &'static str,
        traversal: String,
        known: String,
    },
    /// A word row's frame index is outside its traversal's frame slots.
    #[error(
        "{role} words: traversal `{traversal}` frame {frame} is out of range; the traversal has {count} frames (0..{count})"
    )]
    FrameOutOfRange {
        role: &'static str,
        traversal: String,
        frame: u32,
        count: u32,
    },
    /// A label path deeper than a term can hold.
    #[error(
        "words: traversal `{traversal}` frame {frame} keypoint {keypoint} channel `{channel}` has a path of {depth} levels; a term holds at most 255"
    )]
    PathTooDeep {
        traversal: String,
        frame: u32,
        keypoint: u32,
        channel: String,
        depth: usize,
    },
    /// A requested vocabulary level does not occur in the words.
    #[error(
        "parameter `levels` asks for level {level}, but the words have levels {found}: every score would be 0"
    )]
    LevelMissing { level: u8, found: String },
    /// A requested channel does not occur in the words.
    #[error("parameter `channels` asks for `{channel}`, but the words have channels {found}")]
    ChannelMissing { channel: String, found: String },
    /// More distinct channels than a term can hold.
    #[error("the words have {0} channels; a term holds at most 256")]
    TooManyChannels(usize),
    /// No query word uses a channel of the index: almost certainly mismatched inputs.
    #[error(
        "no query word uses a channel of the index (index channels {index}; query channels {query}): were the query words made with the same vocabulary?"
    )]
    NoSharedChannel { index: String, query: String },
    /// `time:S` grouping without a timestamp for some frame.
    #[error(
        "time grouping: traversal `{traversal}` frame {frame} has no timestamp; give a timestamp for every frame slot"
    )]
    MissingTimestamp { traversal: String, frame: u32 },
    /// `time:S` grouping with timestamps that go back in frame order.
    #[error(
        "time grouping: traversal `{traversal}` frame {frame} has timestamp {timestamp_ns} ns, earlier than the previous frame's {previous_ns} ns; frame order must be time order"
    )]
    TimestampsBackwards {
        traversal: String,
        frame: u32,
        timestamp_ns: i64,
        previous_ns: i64,
    },
    /// The reference has no frame at all.
    #[error("the reference has no frames, so there are no locations to index (frame counts: {0})")]
    NoLocations(String),
    /// More locations or terms than 32-bit ids hold.
    #[error("more than 4,294,967,295 locations or postings")]
    TooManyLocations,
    /// A `location_index` row that is inconsistent.
    #[error("location index row {row} (location {location}): {problem}")]
    BadIndexRow {
        row: usize,
        location: u32,
        problem: String,
    },
}
