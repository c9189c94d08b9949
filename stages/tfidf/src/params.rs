//! Parameters of the index and score steps, and the two named choices they contain: how frames
//! become locations or queries ([`Grouping`]) and how scores are normalised ([`Norm`]).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// How frames are grouped into one location (index) or one query (score).
///
/// Written as a string in parameter files and on the command line: `image`, `group`,
/// `window:N` or `time:S`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Grouping {
    /// Every frame is its own location (LA-RC's case, thesis chapter 4).
    #[default]
    Image,
    /// All frames of a traversal are one location, labelled with the traversal name: the
    /// thesis' kidnapping case (§3.2), where each 360° panorama is one folder or topic segment
    /// and becomes one traversal.
    Group,
    /// `N` consecutive frames of a traversal (the last window of a traversal may be shorter).
    Window(u32),
    /// Frames whose timestamps fall into the same `S`-second bin, counted from the traversal's
    /// first frame. Needs frame timestamps; bins without frames produce no location.
    Time(f64),
}

impl fmt::Display for Grouping {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Grouping::Image => f.write_str("image"),
            Grouping::Group => f.write_str("group"),
            Grouping::Window(n) => write!(f, "window:{n}"),
            Grouping::Time(s) => write!(f, "time:{s}"),
        }
    }
}

impl FromStr for Grouping {
    type Err = Error;

    fn from_str(text: &str) -> Result<Grouping> {
        let bad = || Error::Params {
            param: "grouping",
            problem: format!(
                "`{text}` is not a grouping; accepted: image, group, window:N (N ≥ 1 frames), time:S (S > 0 seconds)"
            ),
        };
        let g = match text.split_once(':') {
            None if text == "image" => Grouping::Image,
            None if text == "group" => Grouping::Group,
            Some(("window", n)) => Grouping::Window(n.trim().parse().map_err(|_| bad())?),
            Some(("time", s)) => Grouping::Time(s.trim().parse().map_err(|_| bad())?),
            _ => return Err(bad()),
        };
        g.validate().map_err(|_| bad())?;
        Ok(g)
    }
}

impl Grouping {
    /// Rejects windows of 0 frames and time bins that are not a positive, finite duration.
    pub fn validate(&self) -> Result<()> {
        match *self {
            Grouping::Window(0) => Err(Error::Params {
                param: "grouping",
                problem: "window:0 has no frames; use window:N with N ≥ 1".into(),
            }),
            Grouping::Time(s) if !(s.is_finite() && s > 0.0) => Err(Error::Params {
                param: "grouping",
                problem: format!("time:{s} is not a positive number of seconds"),
            }),
            _ => Ok(()),
        }
    }
}

impl Serialize for Grouping {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Grouping {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

/// How a query's term counts and a location's weights are combined into a score.
///
/// Notation: `f_qi` is the count of term `i` in the query (only terms the index knows count),
/// `f_ij` its count in location `j`, `IDF_i = ln(N / n_i)` (eq. 3.2) and
/// `w_ij = f_ij / max_l f_lj · IDF_i` (eq. 3.1, 3.3). Sums run over the terms query and
/// location share. All scores are ≥ 0; a pair sharing no term (or only terms with IDF 0)
/// scores 0 and gets no row.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Norm {
    /// The thesis, eq. 3.4: `s = Σ_i f_qi · w_ij` (raw query counts against TF-IDF weights).
    /// Feature-rich queries score higher everywhere, and `TF`'s division by the location's
    /// largest count is the only normalisation of the location side.
    #[default]
    #[serde(rename = "thesis")]
    Thesis,
    /// L1-normalised vectors: `s = Σ_i (f_qi / Σ_l f_ql) · (w_ij / Σ_l w_lj)`.
    #[serde(rename = "l1")]
    L1,
    /// L2-normalised vectors: `s = Σ_i (f_qi / ‖f_q‖₂) · (w_ij / ‖w_j‖₂)`.
    #[serde(rename = "l2")]
    L2,
    /// Cosine similarity of the two TF-IDF vectors: `v_qi = f_qi · IDF_i`,
    /// `s = Σ_i v_qi · w_ij / (‖v_q‖₂ ‖w_j‖₂)`, in `[0, 1]`; 1 for identical term proportions.
    #[serde(rename = "cosine")]
    Cosine,
    /// DBoW2's L1 score (Nistér & Stewénius 2006; Gálvez-López & Tardós 2012): with both TF-IDF
    /// vectors L1-normalised, `v = v_q / ‖v_q‖₁`, `w = w_j / ‖w_j‖₁`,
    /// `s = 1 − ½ ‖v − w‖₁ = ½ Σ_shared (|v_i| + |w_i| − |v_i − w_i|) = Σ_shared min(v_i, w_i)`,
    /// in `[0, 1]`. Not a dot product, so it is scored without the quantised top-K
    /// pre-filter (see [`crate::ScoreParams::top_k`]).
    #[serde(rename = "dbow-l1")]
    DbowL1,
}

impl Norm {
    /// Every norm, in documentation order.
    pub const ALL: [Norm; 5] = [Norm::Thesis, Norm::L1, Norm::L2, Norm::Cosine, Norm::DbowL1];

    /// The parameter spelling (`thesis`, `l1`, `l2`, `cosine`, `dbow-l1`).
    pub fn name(self) -> &'static str {
        match self {
            Norm::Thesis => "thesis",
            Norm::L1 => "l1",
            Norm::L2 => "l2",
            Norm::Cosine => "cosine",
            Norm::DbowL1 => "dbow-l1",
        }
    }

    /// Whether the score is `scale_j · Σ_i c_qi · f_ij` for a per-location factor `scale_j`,
    /// the form the quantised pre-filter needs.
    pub(crate) fn separable(self) -> bool {
        self != Norm::DbowL1
    }
}

impl fmt::Display for Norm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Norm {
    type Err = Error;

    fn from_str(text: &str) -> Result<Norm> {
        Norm::ALL
            .into_iter()
            .find(|n| n.name() == text)
            .ok_or_else(|| Error::Params {
                param: "norm",
                problem: format!(
                    "`{text}` is not a normalisation; accepted: thesis, l1, l2, cosine, dbow-l1"
                ),
            })
    }
}

/// Parameters of `larc index`: how the reference frames become locations and which words
/// count as terms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IndexParams {
    /// How reference frames become locations: `image` (default), `group` (one per traversal),
    /// `window:N`, `time:S`.
    pub location: Grouping,
    /// Vocabulary levels that count as terms (1 = coarsest). Empty: every level in the words.
    pub levels: Vec<u8>,
    /// Descriptor channels used. Empty: every channel in the words.
    pub channels: Vec<String>,
    /// Traversal order for location ids. Empty: traversals sorted by name.
    pub order: Vec<String>,
    /// A location is under-represented (thesis §3.3) when its self-score is below this
    /// fraction of the median self-score.
    pub under_fraction: f64,
}

impl Default for IndexParams {
    fn default() -> Self {
        IndexParams {
            location: Grouping::Image,
            levels: Vec::new(),
            channels: Vec::new(),
            order: Vec::new(),
            under_fraction: 0.5,
        }
    }
}

impl IndexParams {
    /// Rejects impossible values.
    pub fn validate(&self) -> Result<()> {
        self.location.validate()?;
        if let Some(0) = self.levels.iter().copied().find(|&l| l == 0) {
            return Err(Error::Params {
                param: "levels",
                problem: "level 0 does not exist; levels count from 1 (the coarsest)".into(),
            });
        }
        check_unique("levels", self.levels.iter().map(|l| l.to_string()))?;
        check_unique("channels", self.channels.iter().cloned())?;
        check_unique("order", self.order.iter().cloned())?;
        if self.channels.len() > usize::from(u8::MAX) + 1 {
            return Err(Error::Params {
                param: "channels",
                problem: format!("{} channels; a term holds at most 256", self.channels.len()),
            });
        }
        if !(self.under_fraction.is_finite() && self.under_fraction >= 0.0) {
            return Err(Error::Params {
                param: "under_fraction",
                problem: format!(
                    "{} is not a fraction ≥ 0 of the median self-score",
                    self.under_fraction
                ),
            });
        }
        Ok(())
    }
}

/// Locations kept per query by default: every location of maps up to this size (routes of a
/// few hundred frames, like the thesis' and the shared datasets), the best 1,000 of larger ones.
/// Metrics count a location that is not kept as unscored (score 0), and the HMM gives it the
/// observation floor, as for a location that shares no word with the frame.
pub const DEFAULT_TOP_K: u32 = 1000;

/// Parameters of `larc score`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScoreParams {
    /// How query frames become queries: `image` (default: one query per frame, `query` = frame
    /// index), `group` (one per traversal: kidnapping), `window:N`, `time:S`.
    pub query: Grouping,
    /// Score normalisation: `thesis` (default, eq. 3.4), `l1`, `l2`, `cosine`, `dbow-l1`.
    pub norm: Norm,
    /// Keep the K best locations per query; 0 keeps every non-zero score. The default,
    /// [`DEFAULT_TOP_K`], keeps every score of a map of up to that many locations and the best
    /// of a larger one, so that a scores table grows with the queries, not with queries × map.
    /// Top-K scoring of the dot-product norms uses a quantised pre-filter with exact bounds, so
    /// its rows are exactly the first K rows of the full ranking.
    pub top_k: u32,
    /// Traversal order for query group ids. Empty: query traversals sorted by name.
    pub order: Vec<String>,
}

impl Default for ScoreParams {
    fn default() -> Self {
        ScoreParams {
            query: Grouping::Image,
            norm: Norm::Thesis,
            top_k: DEFAULT_TOP_K,
            order: Vec::new(),
        }
    }
}

impl ScoreParams {
    /// Rejects impossible values.
    pub fn validate(&self) -> Result<()> {
        self.query.validate()?;
        check_unique("order", self.order.iter().cloned())
    }
}

fn check_unique(param: &'static str, items: impl Iterator<Item = String>) -> Result<()> {
    let mut seen = std::collections::BTreeSet::new();
    for item in items {
        if !seen.insert(item.clone()) {
            return Err(Error::Params {
                param,
                problem: format!("`{item}` is listed twice"),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grouping_round_trips_as_text() {
        for (text, g) in [
            ("image", Grouping::Image),
            ("group", Grouping::Group),
            ("window:10", Grouping::Window(10)),
            ("time:2.5", Grouping::Time(2.5)),
        ] {
            assert_eq!(text.parse::<Grouping>().unwrap(), g);
            assert_eq!(g.to_string(), text);
            let json = serde_json::to_string(&g).unwrap();
            assert_eq!(json, format!("\"{text}\""));
            assert_eq!(serde_json::from_str::<Grouping>(&json).unwrap(), g);
        }
        for bad in [
            "window:0", "window:x", "time:-1", "time:inf", "panorama", "image:3",
        ] {
            let err = bad.parse::<Grouping>().unwrap_err().to_string();
            assert!(err.contains(bad) && err.contains("window:N"), "{err}");
        }
    }

    #[test]
    fn params_defaults_are_the_thesis_and_reject_nonsense() {
        let p: ScoreParams = serde_json::from_str("{}").unwrap();
        assert_eq!(p, ScoreParams::default());
        assert_eq!(p.norm, Norm::Thesis);
        let p: ScoreParams =
            serde_json::from_str(r#"{"norm":"dbow-l1","query":"window:10","top_k":5}"#).unwrap();
        assert_eq!(
            (p.norm, p.query, p.top_k),
            (Norm::DbowL1, Grouping::Window(10), 5)
        );
        assert!(serde_json::from_str::<ScoreParams>(r#"{"nrom":"l1"}"#).is_err());
        assert!(serde_json::from_str::<ScoreParams>(r#"{"norm":"l3"}"#).is_err());
        let bad = IndexParams {
            levels: vec![0],
            ..IndexParams::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("level 0"));
        let bad = IndexParams {
            channels: vec!["edge".into(), "edge".into()],
            ..IndexParams::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("twice"));
        for n in Norm::ALL {
            assert_eq!(n.name().parse::<Norm>().unwrap(), n);
            assert_eq!(serde_json::to_string(&n).unwrap(), format!("\"{n}\""));
        }
    }
}
