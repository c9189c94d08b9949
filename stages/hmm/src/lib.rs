//! The HMM stage of LA-RC (thesis chapter 4): localisation along a route by filtering TF-IDF
//! scores through time.
//!
//! Every reference location is a state. For query frames in time order, the belief over
//! locations is updated recursively (thesis eq. 4.1, after Russell & Norvig):
//!
//! P(L|O_t) = α · O_t ∘ (**O** **T** P(L|O_{t−1})),  P_0 uniform,
//!
//! where O_t is the (calibrated) score vector of query frame t over the locations, **T** the
//! location transition matrix ("25 % the robot stays, 50 % it moves ahead one location, 25 %
//! two locations; reverse transitions are not allowed"), **O** the observation matrix
//! (tridiagonal 0.25/0.5/0.25: "similar observations come from adjacent locations") and α
//! normalises. Both matrices are [`BandedMatrix`] values: any finite band, with clamped route
//! ends, so a step costs O(N · band). Several routes (the thesis' combined experiment, §4.3)
//! make **O** and **T** block-diagonal: no move crosses from one route to another.
//!
//! - [`ForwardFilter`]: the online filter, one sparse observation per [`ForwardFilter::step`]
//!   (used offline here and by the live localiser).
//! - [`filter`]: the `route` and `multistart` runs (thesis Fig. 4.8) over the query traversals
//!   of a `scores` table, as `posteriors` rows: top K, argmax, positional entropy
//!   (eq. 4.2, bits), peak entropy, optionally the full posterior.
//! - [`RouteRun`], [`MultistartRuns`] and [`FrameObservations`]: the same runs fed one frame at
//!   a time from a scores table read in pieces, so that filtering a traversal of any length
//!   holds the map's beliefs and a window of observations, never the whole sequence.
//! - [`learn`]: Baum–Welch estimation of the prediction band, the jump and the score
//!   calibration from unlabelled query sequences (the thesis' future work).
//! - [`calibrate`]: the calibration of each channel's scores into observations (exponent and
//!   floor) from the query frames alone, by a criterion that survives correlated frames where
//!   EM does not: a single-frame fit along the smoothed route, tempered by the evidence's
//!   autocorrelation time.
//! - [`relocalise`]: whether the observations still fit the belief (a kidnapped robot), as a
//!   CUSUM of their likelihood under the filter against a filter started afresh, which takes
//!   over when it explains them decisively better.
//!
//! Observations are calibrated as `o_i = max(s_i / max_j s_j, floor)^beta` (see
//! [`ForwardFilter`]), so zero scores never zero a belief and an empty observation is uniform.

mod band;
pub mod calibrate;
mod filter;
mod learn;
mod params;
pub mod relocalise;
mod runs;
mod summary;

pub use band::{BandedMatrix, MAX_BAND};
pub use calibrate::{Calibration, ChannelFrame, EvidenceSequence, calibrate};
pub use filter::{FLUSH, ForwardFilter, MAX_PREDICT_FRAMES};
pub use learn::{LearnStep, LearnedModel, learn, learn_sequences};
pub use params::{
    CalibrateParams, FULL_POSTERIOR_MAX_LOCATIONS, FULL_POSTERIOR_MAX_VALUES, LearnParams,
    MAX_LOG_CONTRAST, MIN_FLOOR, Params, Unscored,
};
pub use relocalise::{DEFAULT_LOST_AFTER, Relocaliser};
pub use runs::{
    FrameObservations, MULTISTART_CHUNK, MULTISTART_WINDOW_ENTRIES, MultistartRuns, QuerySequence,
    RouteRun, RowPlace, SequencesBuilder, check_full_posterior, filter, filter_sequences,
    filter_sequences_with, posterior_row, sequences, summary,
};
pub use summary::{Summary, entropy_bits, peak_entropy, summarize};

/// `Result` with the stage's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can go wrong in the HMM stage.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A parameter has an impossible value.
    #[error("hmm parameter `{param}`: {problem}")]
    InvalidParam {
        param: &'static str,
        problem: String,
    },
    /// The map has no locations.
    #[error("the location catalogue is empty: the filter needs at least one location")]
    EmptyMap,
    /// The routes do not partition the map.
    #[error("bad routes: {problem}")]
    BadRoutes { problem: String },
    /// An observation passed to [`ForwardFilter::step`] is malformed.
    #[error("observation entry for location {location}: {problem}")]
    BadObservation { location: u32, problem: String },
    /// A score row does not fit the catalogue or the query counts.
    #[error(
        "scores row (query traversal `{query_traversal}`, query {query}, location {location}): {problem}"
    )]
    BadScore {
        query_traversal: String,
        query: u32,
        location: u32,
        problem: String,
    },
    /// A score row names a query traversal that the query counts do not have.
    #[error(
        "scores name query traversal `{traversal}`, which is not among the query traversals ({known}); pass its frame count with the queries"
    )]
    UnknownQueryTraversal { traversal: String, known: String },
    /// Full posteriors were asked for a map or a run too large for them.
    #[error(
        "full posteriors asked for {rows} rows × {locations} locations = {values} values; they are written only for maps of at most {} locations and at most {} values: turn `full_posterior` off (the top K are always written) or filter fewer queries",
        FULL_POSTERIOR_MAX_LOCATIONS,
        FULL_POSTERIOR_MAX_VALUES
    )]
    FullPosteriorTooLarge {
        locations: usize,
        rows: usize,
        values: usize,
    },
    /// A number went non-finite where it cannot (a defect, reported rather than propagated).
    #[error("numerical failure: {problem}")]
    Numerical { problem: String },
    /// Learning cannot start or proceed.
    #[error("learning the model: {problem}")]
    Learn { problem: String },
}
