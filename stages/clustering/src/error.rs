//! The clustering stage's one error type.

/// `Result` with the clustering [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can be wrong with the parameters, the descriptors or a vocabulary. Every message names
/// the table (`descriptors` or `vocabulary`), the channel and the row or node where it can, what
/// was found and what would be accepted.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A parameter has an impossible value.
    #[error("clustering parameter `{name}` = {value}: {problem}")]
    Param {
        name: &'static str,
        value: String,
        problem: String,
    },
    /// There are no descriptors at all.
    #[error("descriptors table is empty: a vocabulary needs at least k descriptors per channel")]
    NoDescriptors,
    /// A channel has fewer descriptors than there are clusters per node.
    #[error(
        "descriptors table, channel `{channel}`: {found} descriptors, but k = {k} clusters need at least {k}"
    )]
    TooFewDescriptors {
        channel: String,
        found: usize,
        k: u32,
    },
    /// More descriptors in a channel than 32-bit row indices can number.
    #[error(
        "descriptors table, channel `{channel}`: {found} descriptors; at most 4294967295 per channel can be clustered"
    )]
    TooManyDescriptors { channel: String, found: usize },
    /// A descriptor holds NaN or an infinity.
    #[error(
        "descriptors table, channel `{channel}`, {row}: value {value} at position {position} is not finite; descriptors must be finite numbers"
    )]
    NotFinite {
        channel: String,
        /// `row N` of the table, or `descriptor N` of a channel's flat data.
        row: String,
        position: usize,
        value: f32,
    },
    /// Descriptors of one channel have different lengths.
    #[error(
        "descriptors table, channel `{channel}`, row {row}: {found} values, but the channel's first row (row {first_row}) has {expected}; every descriptor of a channel must have the same length"
    )]
    MixedDimensions {
        channel: String,
        row: usize,
        found: usize,
        first_row: usize,
        expected: usize,
    },
    /// Flat descriptor data whose length is not a multiple of the dimension, or dimension 0.
    #[error(
        "descriptors table, channel `{channel}`: {len} values do not form descriptors of dimension {dim}; the dimension must be at least 1 and divide the number of values"
    )]
    BadShape {
        channel: String,
        len: usize,
        dim: usize,
    },
    /// Descriptors of a channel the vocabulary does not have.
    #[error(
        "descriptors table, row {row}: channel `{channel}` has no vocabulary; the vocabulary's channels are: {known}"
    )]
    UnknownChannel {
        row: usize,
        channel: String,
        known: String,
    },
    /// Descriptors of another length than the vocabulary's centroids.
    #[error(
        "descriptors table, channel `{channel}`, {row}: {found} values, but the vocabulary's `{channel}` centroids have {expected}; the descriptors come from another channel layout"
    )]
    DimensionMismatch {
        channel: String,
        /// `row N` of the table, or `descriptor N` of a channel's flat data.
        row: String,
        found: usize,
        expected: usize,
    },
    /// A vocabulary table without rows, or a vocabulary put together from no channels.
    #[error("vocabulary table has no rows: there is no channel to assign descriptors to")]
    EmptyVocabulary,
    /// A vocabulary table whose structure is not a valid tree or residual chain.
    #[error("vocabulary table, channel `{channel}`{}: {problem}", node.map(|n| format!(", node {n}")).unwrap_or_default())]
    Vocabulary {
        channel: String,
        node: Option<u32>,
        problem: String,
    },
}

impl Error {
    pub(crate) fn vocabulary(channel: &str, node: Option<u32>, problem: impl Into<String>) -> Self {
        Error::Vocabulary {
            channel: channel.to_owned(),
            node,
            problem: problem.into(),
        }
    }
}
