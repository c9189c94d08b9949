//! The global stage: whole-image place descriptors, the second source of evidence beside the
//! keypoint channels (issue 17). A frame becomes one descriptor; a query frame is scored against
//! every location of the map; the scores of one query are normalised against that query's own
//! distribution and become the HMM's observation (thesis eq. 4.1 stays the filter).
//!
//! # What each module implements
//!
//! - [`shift_hog`]: the channel larc uses, "shift-HOG". A histogram of oriented gradients over
//!   the whole frame at 128 × 64 (Dalal & Triggs 2005, "Histograms of oriented gradients for
//!   human detection": 8 × 8-pixel cells, 9 unsigned orientation bins with linear
//!   interpolation between bin centres, 2 × 2-cell blocks at stride 1, L2 block normalisation,
//!   square-root gamma), after global histogram equalisation (as OpenCV's `equalizeHist`). Two
//!   frames are compared by the best overlap-normalised correlation of their block grids over a
//!   few block shifts (±3 across, ±1 up and down, a small penalty per vertical shift): a
//!   whole-image descriptor that tolerates the lateral offset between two traversals, as
//!   regional HOG does in CoHOG (Zaffar et al. 2020, "CoHOG: A light-weight,
//!   compute-efficient and training-free visual place recognition technique for changing
//!   environments"), whose block normalisation and equalisation make it survive day → night.
//! - [`thumbnail`]: the classical baseline every VPR paper compares against: SeqSLAM (Milford &
//!   Wyeth 2012, "SeqSLAM: Visual route-based navigation for sunny summer days and stormy winter
//!   nights"): 64 × 32 grey thumbnails, patch normalisation over 8 × 8 patches, sum of absolute
//!   differences, local contrast enhancement of the difference vector, and the straight-line
//!   sequence search over a window of query frames, here in an online form.
//! - [`normalise`]: per-query normalisation of a dense similarity vector into non-negative HMM
//!   observations (z-score then `exp(z − z_max)`, or a softmax with a temperature), and the
//!   fixed-weight fusion of several channels' z-scores ([`fused`]). It lives here, not in
//!   `larc-hmm`: this crate depends on no other stage, and learning the weights is the HMM's.
//! - [`preprocess`]: the resize (area average when shrinking, bilinear when enlarging, per axis)
//!   and histogram equalisation both descriptors start from.
//!
//! Everything here is a pure function of typed inputs: grey or colour images in
//! ([`larc_schemas::pixels::GrayImage`], [`larc_schemas::pixels::RgbImage`]), descriptors,
//! similarity vectors and observations out. No files, no sockets, no other stage: decoding,
//! tables and the filter are the pipeline's. Every input size is either described or refused
//! with an [`Error`] (a frame of no pixels, a buffer that does not match its size, parameters
//! out of range); buffers are sized by validated parameters or by the inputs themselves.
//! Results are bit-identical for any number of rayon threads (each value is computed by one
//! thread in one fixed order; nothing is reduced across threads).
//!
//! # Measured
//!
//! `cargo bench -p larc-global --bench global` (see `benches/global.rs`), medians, one thread
//! of the shared 2-core development machine under load from other builds: shift-HOG descriptor
//! 0.67 ms per 640 × 480 frame and 0.70 ms per native 960 × 540 Gardens Point frame; one query
//! against a 200-frame map 1.85 ms (about 9 µs per pair); against 10,000 locations 146 ms. On the
//! 600 Gardens Point Walking frames (`tests/gardens_point.rs`), single-image Recall@1 (±2
//! frames) with the default parameters: day_left → day_right 0.765, day_right → night_right
//! 0.810, day_left → night_right 0.395 (the research prototype: 0.765, 0.815, 0.395); the SAD
//! baseline 0.485, 0.270, 0.065.

pub mod normalise;
pub mod preprocess;
pub mod regional;
pub mod shift_hog;
pub mod shortlist;
pub mod thumbnail;

pub use normalise::{Normalisation, NormaliseParams, fused, normalise, normalised};
pub use regional::{RegionalDescriber, RegionalDescriptor, RegionalParams, RegionalQuery};
pub use shift_hog::{
    GlobalDescriptor, HogDescriber, HogLayout, HogQuery, HogReference, ShiftHog, ShiftHogParams,
    ShiftMatch, similarity,
};
pub use shortlist::ShortlistParams;
pub use thumbnail::{
    SeqSlam, SeqSlamParams, Thumbnail, ThumbnailParams, centred_scores, enhance_contrast,
};

/// Which whole-image channel describes and scores frames.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Channel {
    /// Shift-HOG ([`shift_hog`]): the appearance-robust whole-image channel.
    #[default]
    ShiftHog,
    /// Patch-normalised thumbnails compared by SAD ([`thumbnail`]): the classical baseline.
    Thumbnail,
    /// The most informative regions, each matched to its best counterpart ([`regional`],
    /// CoHOG).
    Regional,
}

impl Channel {
    /// Every channel: the list `--channel`, the pipeline file and Python name them from.
    pub const ALL: [Channel; 3] = [Channel::ShiftHog, Channel::Thumbnail, Channel::Regional];

    /// The channel's name in the descriptors table.
    pub fn name(self) -> &'static str {
        match self {
            Channel::ShiftHog => "shift_hog",
            Channel::Thumbnail => "thumbnail",
            Channel::Regional => "regional",
        }
    }

    /// The channel called `name` (`shift_hog`, or `shift-hog` as a command-line flag spells
    /// it); an error lists the channels.
    pub fn parse(name: &str) -> std::result::Result<Channel, String> {
        Channel::ALL
            .into_iter()
            .find(|c| c.name() == name.replace('-', "_"))
            .ok_or_else(|| {
                let names: Vec<&str> = Channel::ALL.into_iter().map(Channel::name).collect();
                format!("unknown channel `{name}`; channels: {}", names.join(", "))
            })
    }
}

/// Parameters of the global stage: the channel, its descriptor, and how a query's scores are
/// normalised into observations.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GlobalParams {
    pub channel: Channel,
    pub shift_hog: ShiftHogParams,
    /// Written only when set, so that the shift-HOG and thumbnail channels' recorded parameters
    /// are what they were before the regional channel existed.
    #[serde(skip_serializing_if = "is_default_regional")]
    pub regional: RegionalParams,
    pub thumbnail: ThumbnailParams,
    pub normalise: NormaliseParams,
    /// How many locations a query is compared with exactly, on a large shift-HOG or regional
    /// map ([`shortlist`]). Written only when set, so that the recorded parameters of the
    /// channels are what they were before the shortlist existed.
    #[serde(skip_serializing_if = "is_default_shortlist")]
    pub shortlist: ShortlistParams,
}

fn is_default_regional(p: &RegionalParams) -> bool {
    *p == RegionalParams::default()
}

fn is_default_shortlist(p: &ShortlistParams) -> bool {
    *p == ShortlistParams::default()
}

impl GlobalParams {
    /// Checks every parameter, and that the parameters of the channels not in use are left at
    /// their defaults (a parameter that is accepted must act).
    pub fn validate(&self) -> Result<()> {
        self.normalise.validate()?;
        self.shortlist.validate()?;
        let unused = |param: &'static str, set: bool| {
            if set {
                Err(invalid(
                    param,
                    "(set)",
                    format!(
                        "{param} parameters act only with channel = \"{param}\", not {}",
                        self.channel.name()
                    ),
                ))
            } else {
                Ok(())
            }
        };
        match self.channel {
            Channel::ShiftHog => self.shift_hog.validate()?,
            Channel::Thumbnail => self.thumbnail.validate()?,
            Channel::Regional => self.regional.validate()?,
        }
        unused(
            "shift_hog",
            self.channel != Channel::ShiftHog && self.shift_hog != ShiftHogParams::default(),
        )?;
        unused(
            "thumbnail",
            self.channel != Channel::Thumbnail && self.thumbnail != ThumbnailParams::default(),
        )?;
        unused(
            "regional",
            self.channel != Channel::Regional && self.regional != RegionalParams::default(),
        )?;
        if self.channel == Channel::Thumbnail && self.shortlist != ShortlistParams::default() {
            return Err(invalid(
                "shortlist",
                "(set)",
                "the thumbnail channel compares every location (SeqSLAM needs every difference); a shortlist acts with channel = \"shift_hog\" or \"regional\"",
            ));
        }
        Ok(())
    }
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can go wrong in the global stage.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A parameter has an impossible value.
    #[error("global parameter `{param}` = {value}: {problem}")]
    InvalidParams {
        param: &'static str,
        value: String,
        problem: String,
    },
    /// An image's pixel buffer does not match its size, or it has no pixels.
    #[error("image is {width}×{height} but has {found} pixels, expected {expected}")]
    ImageSize {
        width: u32,
        height: u32,
        expected: usize,
        found: usize,
    },
    /// Two things that must agree do not: descriptors made with different parameters, an
    /// output buffer of the wrong length.
    #[error("{what}: expected {expected}, found {found}")]
    Mismatch {
        what: &'static str,
        expected: String,
        found: String,
    },
    /// A value that must be a finite number is not.
    #[error("{what} {index} is {value}, not a finite number")]
    NotFinite {
        what: &'static str,
        index: usize,
        value: f64,
    },
    /// The routes of a map do not split it into consecutive, non-empty id ranges.
    #[error("routes: {problem}")]
    BadRoutes { problem: String },
}

pub(crate) fn invalid(
    param: &'static str,
    value: impl ToString,
    problem: impl Into<String>,
) -> Error {
    Error::InvalidParams {
        param,
        value: value.to_string(),
        problem: problem.into(),
    }
}

pub(crate) fn mismatch(what: &'static str, expected: impl ToString, found: impl ToString) -> Error {
    Error::Mismatch {
        what,
        expected: expected.to_string(),
        found: found.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_channel_is_found_by_its_name_and_its_flag_spelling() {
        for c in Channel::ALL {
            assert_eq!(Channel::parse(c.name()), Ok(c));
            assert_eq!(Channel::parse(&c.name().replace('_', "-")), Ok(c));
            // The name is what serde writes, so pipeline files and the list agree.
            assert_eq!(serde_json::to_value(c).unwrap(), c.name());
        }
        let err = Channel::parse("sift").unwrap_err();
        assert!(
            err.contains("`sift`") && err.contains("shift_hog, thumbnail, regional"),
            "{err}"
        );
    }
}
