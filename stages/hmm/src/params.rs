//! Parameters of the HMM stage; defaults are the thesis' (§4.1).

use serde::{Deserialize, Serialize};

use crate::band::BandedMatrix;
use crate::{Error, Result};

/// Largest map for which full posteriors are written (one `f32` per location per row).
pub const FULL_POSTERIOR_MAX_LOCATIONS: usize = 10_000;
/// Largest number of values (rows × locations) of full posteriors in one call (200 MB).
pub const FULL_POSTERIOR_MAX_VALUES: usize = 50_000_000;
/// The calibrated observation of the best location is at most `e^MAX_LOG_CONTRAST` times the
/// floor's; far beyond any useful sharpness, and it keeps every step's sums finite.
pub const MAX_LOG_CONTRAST: f64 = 600.0;
/// Smallest floor: far below any useful one (`beta · ln(1/floor)` is bounded by
/// [`MAX_LOG_CONTRAST`] as well), and a normal float. A calibration with a small `beta` needs
/// floors below 1e-12: the floor is applied before `beta`.
pub const MIN_FLOOR: f64 = 1e-300;

/// Parameters of the forward filter (thesis eq. 4.1) and of its runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    /// **T**, the location transition band: location `i` moves to `i + transition_start + b`
    /// with probability `transition[b]`. Thesis: stay 0.25, +1 0.5, +2 0.25.
    pub transition: Vec<f64>,
    /// Move of `transition[0]`, in locations (0: the first weight is "stay").
    pub transition_start: i32,
    /// **O**, the observation band: smooths the predicted belief so that similar observations
    /// count for adjacent locations. Thesis: tridiagonal 0.25, 0.5, 0.25.
    pub observation: Vec<f64>,
    /// Offset of `observation[0]` (-1: the band is centred).
    pub observation_start: i32,
    /// Probability per step of a jump to any location of the map (kidnapped robot); the thesis
    /// has none. With a jump, mass also flows between routes.
    pub jump: f64,
    /// Observation floor, relative to the step's best score: a location scores at least
    /// `floor · max score`, so a zero score never zeroes a belief.
    pub floor: f64,
    /// Calibration exponent: the observation likelihood is `max(score / max, floor)^beta`
    /// (1 = the raw TF-IDF score, as in the thesis).
    pub beta: f64,
    /// Locations listed per step in `top_locations`.
    pub top_k: u32,
    /// Peak window in frames: `peak_entropy` sums the entropy terms of the locations within
    /// ±`peak_window / 2` of the argmax, inside its route (thesis: 20 frames).
    pub peak_window: u32,
    /// Steps R of every multistart run (thesis: 10).
    pub steps: u32,
    /// Write the `route` run: the whole query traversal from its first frame.
    pub route: bool,
    /// Write the `multistart` runs: R steps from every query position (thesis Fig. 4.8).
    pub multistart: bool,
    /// Write the full posterior in every row (small maps only, see
    /// [`FULL_POSTERIOR_MAX_LOCATIONS`]).
    pub full_posterior: bool,
    /// Learn the model from the query sequences first ([`crate::learn`], Baum–Welch) and filter
    /// with the learned one. Absent: filter with the model as given. In a pipeline file,
    /// `[hmm.learn]` (or `learn = true`) turns learning on.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "learn_section"
    )]
    pub learn: Option<LearnParams>,
    /// How locations that a frame's scores do not list count (see [`Unscored`]). Written only
    /// when it is not the thesis' `floor`.
    #[serde(default, skip_serializing_if = "Unscored::is_floor")]
    pub unscored: Unscored,
    /// Calibrate `beta` and `floor` from the query frames first ([`crate::calibrate`]), and
    /// filter with the calibration. Absent: filter with `beta` and `floor` as given. In a
    /// pipeline file, `[hmm.calibrate]` (or `calibrate = true`) turns it on.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "calibrate_section"
    )]
    pub calibrate: Option<CalibrateParams>,
}

/// How a location that a frame's scores do not list is scored by the filter.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Unscored {
    /// As a zero score: the floor (the thesis; right for TF-IDF, where an unlisted location
    /// shares no word with the query).
    #[default]
    Floor,
    /// As the lowest score the frame lists, when it lists fewer than every location (never below
    /// the floor): right for scores truncated to the best K, where what was dropped scored at
    /// most the last one kept.
    LowestKept,
}

impl Unscored {
    fn is_floor(&self) -> bool {
        *self == Unscored::Floor
    }
}

/// Settings of the calibration ([`crate::calibrate`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrateParams {
    /// Query frames the calibration learns from, at most: the first ones of each query
    /// traversal, sharing the budget in traversal order (as `learn.max_frames`).
    pub max_frames: u32,
    /// Rounds of path → fit → tempering; each stops early when the path no longer changes.
    pub iterations: u32,
    /// Half-width, in locations, of the smoothed path's place that the fit credits a frame's
    /// evidence to (the route's own precision: neighbouring frames look alike).
    pub window: u32,
    /// Frames per block when the evidence's autocorrelation time is measured.
    pub tau_window: u32,
}

impl Default for CalibrateParams {
    fn default() -> Self {
        CalibrateParams {
            max_frames: 4096,
            iterations: 4,
            window: 1,
            tau_window: 20,
        }
    }
}

/// `calibrate = true | false | { ... }`, as `learn`.
fn calibrate_section<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> std::result::Result<Option<CalibrateParams>, D::Error> {
    let value = serde_json::Value::deserialize(d)?;
    match value {
        serde_json::Value::Null => Ok(None),
        serde_json::Value::Bool(on) => Ok(on.then(CalibrateParams::default)),
        settings => CalibrateParams::deserialize(&settings)
            .map(Some)
            .map_err(serde::de::Error::custom),
    }
}

/// `learn = true | false | { ... }`: a bare boolean turns learning on with the default settings
/// or off; a table sets them.
fn learn_section<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> std::result::Result<Option<LearnParams>, D::Error> {
    let value = serde_json::Value::deserialize(d)?;
    match value {
        serde_json::Value::Null => Ok(None),
        serde_json::Value::Bool(on) => Ok(on.then(LearnParams::default)),
        settings => LearnParams::deserialize(&settings)
            .map(Some)
            .map_err(serde::de::Error::custom),
    }
}

impl Default for Params {
    fn default() -> Self {
        Params {
            transition: vec![0.25, 0.5, 0.25],
            transition_start: 0,
            observation: vec![0.25, 0.5, 0.25],
            observation_start: -1,
            jump: 0.0,
            floor: 0.01,
            beta: 1.0,
            top_k: 10,
            peak_window: 20,
            steps: 10,
            route: true,
            multistart: true,
            full_posterior: false,
            learn: None,
            unscored: Unscored::Floor,
            calibrate: None,
        }
    }
}

/// Baum–Welch (EM) settings: what [`crate::learn`] estimates and when it stops.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnParams {
    /// Most EM iterations.
    pub iterations: u32,
    /// Stop when an iteration raises the log-likelihood by less than `tolerance · |ℓ|`.
    pub tolerance: f64,
    /// First move of the learned band; absent = one before the composed **O·T** band.
    pub band_start: Option<i32>,
    /// Width of the learned band; absent = the composed **O·T** band plus one on each side.
    pub band_len: Option<u32>,
    /// Share of uniform weight blended into the starting band, so that moves the starting band
    /// lacks can be learned (EM never revives a zero weight).
    pub band_mix: f64,
    /// Learn the jump probability (starting from `max(jump, 0.001)`).
    pub learn_jump: bool,
    /// Learn the calibration exponent `beta` (off by default: see [`crate::learn`] on when
    /// calibration learning misleads).
    pub learn_beta: bool,
    /// Learn the observation floor (off by default, as `learn_beta`).
    pub learn_floor: bool,
    /// Query frames EM learns from, at most: the first ones of each query traversal, sharing
    /// the budget in traversal order. Bounds learning's memory and time by the map, not by the
    /// length of the queries (the parameters learned are a handful of numbers).
    pub max_frames: u32,
}

impl Default for LearnParams {
    fn default() -> Self {
        LearnParams {
            iterations: 50,
            tolerance: 1e-7,
            band_start: None,
            band_len: None,
            band_mix: 0.05,
            learn_jump: true,
            learn_beta: false,
            learn_floor: false,
            max_frames: 4096,
        }
    }
}

impl Params {
    /// Rejects impossible values with a message naming the parameter and what is accepted.
    pub fn validate(&self) -> Result<()> {
        self.transition_band()?;
        self.observation_band()?;
        let bad =
            |param: &'static str, problem: String| Err(Error::InvalidParam { param, problem });
        if !(0.0..=1.0).contains(&self.jump) {
            return bad(
                "jump",
                format!("{} is not a probability in [0, 1]", self.jump),
            );
        }
        if !(MIN_FLOOR..=1.0).contains(&self.floor) {
            return bad(
                "floor",
                format!(
                    "{} is outside [{MIN_FLOOR:e}, 1]; it is the smallest observation relative to the step's best score",
                    self.floor
                ),
            );
        }
        if !(self.beta > 0.0 && self.beta.is_finite()) {
            return bad(
                "beta",
                format!("{} must be a finite number above 0", self.beta),
            );
        }
        let contrast = self.beta * (1.0 / self.floor).ln();
        if contrast > MAX_LOG_CONTRAST {
            return bad(
                "beta",
                format!(
                    "beta {} with floor {} makes the best observation e^{contrast:.0} times the floor's; beta · ln(1/floor) must be at most {MAX_LOG_CONTRAST}",
                    self.beta, self.floor
                ),
            );
        }
        if self.top_k == 0 || self.top_k > 10_000 {
            return bad("top_k", format!("{} is outside 1..=10000", self.top_k));
        }
        if self.multistart && self.steps == 0 {
            return bad("steps", "multistart runs need at least one step".to_owned());
        }
        if let Some(c) = &self.calibrate {
            if c.max_frames == 0 || c.iterations == 0 {
                return bad(
                    "calibrate",
                    "max_frames and iterations must be at least 1".to_owned(),
                );
            }
            if c.window > 64 || c.tau_window < 2 || c.tau_window > 10_000 {
                return bad(
                    "calibrate",
                    format!(
                        "window {} must be at most 64 and tau_window {} from 2 to 10000",
                        c.window, c.tau_window
                    ),
                );
            }
            if let Some(l) = &self.learn
                && (l.learn_beta || l.learn_floor)
            {
                return bad(
                    "learn",
                    "learn_beta and learn_floor cannot be combined with calibrate, which sets beta and floor".to_owned(),
                );
            }
        }
        let Some(l) = &self.learn else {
            return Ok(());
        };
        if l.max_frames == 0 {
            return bad(
                "learn.max_frames",
                "learning needs at least one query frame".to_owned(),
            );
        }
        if !(l.tolerance >= 0.0 && l.tolerance.is_finite()) {
            return bad(
                "learn.tolerance",
                format!("{} must be a finite number ≥ 0", l.tolerance),
            );
        }
        if !(0.0..1.0).contains(&l.band_mix) {
            return bad(
                "learn.band_mix",
                format!("{} is outside [0, 1)", l.band_mix),
            );
        }
        if let Some(len) = l.band_len
            && (len == 0 || len as usize > crate::band::MAX_BAND)
        {
            return bad(
                "learn.band_len",
                format!("{len} is outside 1..={}", crate::band::MAX_BAND),
            );
        }
        Ok(())
    }

    /// **T** as a band.
    pub fn transition_band(&self) -> Result<BandedMatrix> {
        BandedMatrix::new("transition", &self.transition, self.transition_start)
    }

    /// **O** as a band.
    pub fn observation_band(&self) -> Result<BandedMatrix> {
        BandedMatrix::new("observation", &self.observation, self.observation_start)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_thesis_and_valid() {
        let p = Params::default();
        p.validate().unwrap();
        assert_eq!(p.transition, [0.25, 0.5, 0.25]);
        assert_eq!(p.observation_start, -1);
        assert_eq!(p.steps, 10);
        assert_eq!(p.peak_window, 20);
    }

    #[test]
    fn json_round_trip_rejects_unknown_fields() {
        let p = Params::default();
        let text = serde_json::to_string(&p).unwrap();
        assert_eq!(serde_json::from_str::<Params>(&text).unwrap(), p);
        let partial: Params = serde_json::from_str(r#"{"transition": [0.5, 0.25, 0.25]}"#).unwrap();
        assert_eq!(partial.observation, p.observation);
        assert!(serde_json::from_str::<Params>(r#"{"transtion": [1.0]}"#).is_err());
    }

    #[test]
    fn the_learn_section_is_absent_a_boolean_or_settings() {
        let p: Params = serde_json::from_str("{}").unwrap();
        assert_eq!(p.learn, None);
        assert!(!serde_json::to_string(&p).unwrap().contains("learn"));
        let on: Params = serde_json::from_str(r#"{"learn": true}"#).unwrap();
        assert_eq!(on.learn, Some(LearnParams::default()));
        let off: Params = serde_json::from_str(r#"{"learn": false}"#).unwrap();
        assert_eq!(off.learn, None);
        let set: Params = serde_json::from_str(r#"{"learn": {"iterations": 7}}"#).unwrap();
        assert_eq!(set.learn.as_ref().map(|l| l.iterations), Some(7));
        let text = serde_json::to_string(&set).unwrap();
        assert_eq!(serde_json::from_str::<Params>(&text).unwrap(), set);
        let err = serde_json::from_str::<Params>(r#"{"learn": {"iteratons": 7}}"#).unwrap_err();
        assert!(err.to_string().contains("iteratons"), "{err}");
    }

    #[test]
    fn invalid_values_name_the_parameter() {
        let cases: Vec<(Params, &str)> = vec![
            (
                Params {
                    jump: 1.5,
                    ..Params::default()
                },
                "jump",
            ),
            (
                Params {
                    floor: 0.0,
                    ..Params::default()
                },
                "floor",
            ),
            (
                Params {
                    beta: -1.0,
                    ..Params::default()
                },
                "beta",
            ),
            (
                Params {
                    beta: 100.0,
                    floor: 1e-12,
                    ..Params::default()
                },
                "beta",
            ),
            (
                Params {
                    top_k: 0,
                    ..Params::default()
                },
                "top_k",
            ),
            (
                Params {
                    steps: 0,
                    ..Params::default()
                },
                "steps",
            ),
            (
                Params {
                    transition: vec![0.5],
                    ..Params::default()
                },
                "transition",
            ),
            (
                Params {
                    observation: vec![],
                    ..Params::default()
                },
                "observation",
            ),
        ];
        for (p, name) in cases {
            let err = p.validate().unwrap_err().to_string();
            assert!(err.contains(name), "{name}: {err}");
        }
    }
}
