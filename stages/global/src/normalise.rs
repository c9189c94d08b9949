//! Per-query normalisation of a dense similarity vector into HMM observations.
//!
//! A whole-image channel scores one query against every location of the map. Raw
//! similarities are not comparable from one query to the next (a night frame's best match
//! scores lower than a day frame's, a frame of sky scores everything alike), so each query's
//! vector is normalised against its own distribution before it becomes the observation of the
//! forward filter (thesis eq. 4.1, `larc-hmm`):
//!
//! - [`Normalisation::ZExp`] (the default, the recipe's step 8): `z_i = (s_i − μ) / σ` over the
//!   query's similarities (population σ), then `o_i = exp((z_i − z_max) / τ)`. The best
//!   location scores 1 and a location `k` standard deviations below it `e^(−k/τ)`: what counts
//!   is how far a location stands out of this query's crowd, not the similarity's own scale.
//!   A vector with `σ < 10⁻⁹` carries no information and becomes all ones (a prediction-only
//!   step of the filter).
//! - [`Normalisation::Softmax`]: `o_i = exp((s_i − s_max) / τ) / Σ_j exp((s_j − s_max) / τ)`,
//!   a probability vector; here `τ` is in the similarity's own units.
//!
//! Several channels of one query (shift-HOG similarities, negated SAD differences, TF-IDF
//! scores, …) are fused by [`fused`]: each channel's z-scores, mixed convexly with fixed
//! weights, re-standardised, then the same exponential (`z = std(Σ_k w_k z_k)`, as the research
//! prototype's fusion). The weights are the caller's: learning them without ground truth (by the
//! filter's likelihood) belongs to the HMM stage, which this crate does not depend on.
//!
//! The HMM calibrates an observation by its best score (`max(o_i / o_max, floor)^beta`), so
//! the two differ there only in their shape, and `beta` multiplies the z-form's `1/τ`. The
//! prototype measured τ = 1 best and found that learning it by the filter's likelihood always
//! picks the sharpest one and loses accuracy: keep it fixed.

use serde::{Deserialize, Serialize};

use crate::{Error, Result, invalid, mismatch};

/// Below this population standard deviation a similarity vector is flat: all ones.
pub const MIN_STD: f64 = 1e-9;

/// How a query's similarities become observations.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Normalisation {
    /// `exp((z − z_max) / τ)` of the z-scores.
    ZExp,
    /// Softmax of the raw similarities at temperature τ.
    Softmax,
}

/// Parameters of the per-query normalisation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NormaliseParams {
    pub method: Normalisation,
    /// Temperature τ (> 0): larger is flatter.
    pub temperature: f64,
}

impl Default for NormaliseParams {
    fn default() -> Self {
        NormaliseParams {
            method: Normalisation::ZExp,
            temperature: 1.0,
        }
    }
}

impl NormaliseParams {
    /// Rejects a temperature that is not a positive finite number.
    pub fn validate(&self) -> Result<()> {
        if !(self.temperature.is_finite() && self.temperature >= 1e-6 && self.temperature <= 1e6) {
            return Err(invalid(
                "temperature",
                self.temperature,
                "must be a number from 1e-6 to 1e6",
            ));
        }
        Ok(())
    }
}

/// Normalises one query's similarities (higher = more similar) into `out`, one observation per
/// location (module docs). An empty vector gives an empty one.
///
/// Fails on invalid parameters, a non-finite similarity or an `out` of another length.
pub fn normalise(similarities: &[f32], params: &NormaliseParams, out: &mut [f64]) -> Result<()> {
    params.validate()?;
    if out.len() != similarities.len() {
        return Err(mismatch(
            "observation output",
            format!("{} values (one per similarity)", similarities.len()),
            format!("{} values", out.len()),
        ));
    }
    if let Some((index, v)) = similarities
        .iter()
        .enumerate()
        .find(|(_, v)| !v.is_finite())
    {
        return Err(Error::NotFinite {
            what: "similarity",
            index,
            value: f64::from(*v),
        });
    }
    if similarities.is_empty() {
        return Ok(());
    }
    let n = similarities.len() as f64;
    let max = similarities
        .iter()
        .fold(f64::NEG_INFINITY, |m, &s| m.max(f64::from(s)));
    let tau = params.temperature;
    match params.method {
        Normalisation::ZExp => {
            let mean = similarities.iter().map(|&s| f64::from(s)).sum::<f64>() / n;
            let var = similarities
                .iter()
                .map(|&s| (f64::from(s) - mean).powi(2))
                .sum::<f64>()
                / n;
            let sd = var.sqrt();
            if sd < MIN_STD {
                out.fill(1.0);
                return Ok(());
            }
            // (z − z_max) = (s − s_max) / σ: the mean cancels.
            for (o, &s) in out.iter_mut().zip(similarities) {
                *o = ((f64::from(s) - max) / sd / tau).exp();
            }
        }
        Normalisation::Softmax => {
            let mut sum = 0.0;
            for (o, &s) in out.iter_mut().zip(similarities) {
                *o = ((f64::from(s) - max) / tau).exp();
                sum += *o;
            }
            // sum ≥ 1: the best location contributes exp(0).
            for o in out.iter_mut() {
                *o /= sum;
            }
        }
    }
    Ok(())
}

/// The z-scores of `values` (population σ) into `out`; all zeros when `σ < MIN_STD`.
fn z_scores(values: impl Iterator<Item = f64> + Clone, out: &mut [f64]) {
    let n = out.len() as f64;
    let mean = values.clone().sum::<f64>() / n;
    let var = values.clone().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    let sd = var.sqrt();
    for (o, v) in out.iter_mut().zip(values) {
        *o = if sd < MIN_STD { 0.0 } else { (v - mean) / sd };
    }
}

/// The observations of one query from several channels' scores (higher = more similar in
/// every channel; negate a distance first), module docs: `z = std(Σ_k w_k z_k / Σ_k w_k)`,
/// then `exp((z − z_max) / τ)` ([`Normalisation::ZExp`]) or a softmax of `z` at `τ`
/// ([`Normalisation::Softmax`]). A channel with one value for every location is flat and adds
/// nothing; if the mix is flat, every observation is 1 (z-exp) or `1/N` (softmax). Invariant
/// to any positive affine change of each channel's scores.
///
/// Fails on invalid parameters, no channels, channels of different lengths, a non-finite
/// score, or weights that are not finite, non-negative and of positive sum.
pub fn fused<T: Copy + Into<f64>>(
    channels: &[&[T]],
    weights: &[f64],
    params: &NormaliseParams,
) -> Result<Vec<f64>> {
    params.validate()?;
    let Some(first) = channels.first() else {
        return Err(invalid("channels", 0, "at least one channel is needed"));
    };
    let n = first.len();
    if weights.len() != channels.len() {
        return Err(mismatch(
            "fusion weights",
            format!("{} (one per channel)", channels.len()),
            weights.len(),
        ));
    }
    let total: f64 = weights.iter().sum();
    if weights.iter().any(|w| !(w.is_finite() && *w >= 0.0)) || !total.is_finite() || total <= 0.0 {
        return Err(invalid(
            "weights",
            format!("{weights:?}"),
            "must be finite, non-negative and of positive sum",
        ));
    }
    for (k, c) in channels.iter().enumerate() {
        if c.len() != n {
            return Err(mismatch(
                "channel length",
                n,
                format!("{} (channel {k})", c.len()),
            ));
        }
        if let Some((index, v)) = c
            .iter()
            .map(|&v| v.into())
            .enumerate()
            .find(|(_, v): &(usize, f64)| !v.is_finite())
        {
            return Err(Error::NotFinite {
                what: "score",
                index,
                value: v,
            });
        }
    }
    let mut mix = vec![0.0f64; n];
    let mut z = vec![0.0f64; n];
    for (c, &w) in channels.iter().zip(weights) {
        z_scores(c.iter().map(|&v| v.into()), &mut z);
        for (m, &zi) in mix.iter_mut().zip(&z) {
            *m += w / total * zi;
        }
    }
    z_scores(mix.iter().copied(), &mut z);
    let max = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let tau = params.temperature;
    let mut out: Vec<f64> = z.iter().map(|&v| ((v - max) / tau).exp()).collect();
    if params.method == Normalisation::Softmax {
        let sum: f64 = out.iter().sum();
        for o in &mut out {
            *o /= sum;
        }
    }
    Ok(out)
}

/// [`normalise`] into a new vector.
pub fn normalised(similarities: &[f32], params: &NormaliseParams) -> Result<Vec<f64>> {
    let mut out = vec![0.0; similarities.len()];
    normalise(similarities, params, &mut out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn z_scores_by_hand() {
        // s = [0, 1, 2]: μ = 1, σ = √(2/3), z = [−1.2247, 0, 1.2247].
        let out = normalised(&[0.0, 1.0, 2.0], &NormaliseParams::default()).unwrap();
        let z = 1.5f64.sqrt();
        let want = [(-2.0 * z).exp(), (-z).exp(), 1.0];
        for (a, b) in out.iter().zip(want) {
            assert!((a - b).abs() < 1e-12, "{out:?}");
        }
        assert!((out[0] - 0.0863).abs() < 1e-4 && (out[1] - 0.2938).abs() < 1e-4);
        // τ = 2 halves the exponent.
        let p = NormaliseParams {
            temperature: 2.0,
            ..NormaliseParams::default()
        };
        let out = normalised(&[0.0, 1.0, 2.0], &p).unwrap();
        assert!((out[1] - (-z / 2.0).exp()).abs() < 1e-12);
    }

    #[test]
    fn a_flat_vector_is_uninformative() {
        assert_eq!(
            normalised(&[0.3; 5], &NormaliseParams::default()).unwrap(),
            vec![1.0; 5]
        );
        assert_eq!(
            normalised(&[], &NormaliseParams::default()).unwrap(),
            Vec::<f64>::new()
        );
    }

    #[test]
    fn fusion_by_hand() {
        let p = NormaliseParams::default();
        let (up, down) = ([0.0f32, 1.0, 2.0], [2.0f32, 1.0, 0.0]);
        let alone = normalised(&up, &p).unwrap();
        // One channel, any weight: the channel's own observations.
        let one = fused(&[&up], &[3.0], &p).unwrap();
        for (a, b) in one.iter().zip(&alone) {
            assert!((a - b).abs() < 1e-12, "{one:?}");
        }
        // z_up = [−a, 0, a], z_down = −z_up. Half and half cancel: flat, all ones.
        assert_eq!(fused(&[&up, &down], &[1.0, 1.0], &p).unwrap(), vec![1.0; 3]);
        // 3/4 and 1/4: the mix is z_up / 2, re-standardised back to z_up.
        let mix = fused(&[&up, &down], &[0.75, 0.25], &p).unwrap();
        for (a, b) in mix.iter().zip(&alone) {
            assert!((a - b).abs() < 1e-12, "{mix:?}");
        }
        // A zero weight ignores its channel; a flat channel adds nothing.
        let ignored = fused(&[&up, &down], &[1.0, 0.0], &p).unwrap();
        let flat = fused(&[&up, &[5.0; 3]], &[0.5, 0.5], &p).unwrap();
        for ((a, b), c) in ignored.iter().zip(&alone).zip(&flat) {
            assert!((a - b).abs() < 1e-12 && (c - b).abs() < 1e-12);
        }
        let soft = NormaliseParams {
            method: Normalisation::Softmax,
            ..p.clone()
        };
        let s: f64 = fused(&[&up, &down], &[0.75, 0.25], &soft)
            .unwrap()
            .iter()
            .sum();
        assert!((s - 1.0).abs() < 1e-12);
        // Refused: no channels, lengths or weights that do not fit, NaN scores.
        assert!(fused::<f32>(&[], &[], &p).is_err());
        assert!(fused(&[&up, &[1.0, 2.0]], &[1.0, 1.0], &p).is_err());
        assert!(fused(&[&up], &[1.0, 1.0], &p).is_err());
        assert!(fused(&[&up], &[0.0], &p).is_err());
        assert!(fused(&[&up], &[-1.0], &p).is_err());
        assert!(fused(&[&up], &[f64::NAN], &p).is_err());
        assert!(fused(&[&[0.0, f32::NAN]], &[1.0], &p).is_err());
    }

    #[test]
    fn softmax_sums_to_one() {
        let p = NormaliseParams {
            method: Normalisation::Softmax,
            temperature: 0.5,
        };
        let out = normalised(&[0.0, 0.5, 1.0], &p).unwrap();
        let e = [(-2.0f64).exp(), (-1.0f64).exp(), 1.0];
        let sum: f64 = e.iter().sum();
        for (a, b) in out.iter().zip(e) {
            assert!((a - b / sum).abs() < 1e-12, "{out:?}");
        }
    }

    #[test]
    fn bad_input_is_refused() {
        let p = NormaliseParams::default();
        assert!(matches!(
            normalised(&[0.0, f32::NAN], &p),
            Err(Error::NotFinite { index: 1, .. })
        ));
        assert!(normalise(&[0.0, 1.0], &p, &mut [0.0; 3]).is_err());
        let hot = NormaliseParams {
            temperature: 0.0,
            ..p
        };
        let e = hot.validate().unwrap_err().to_string();
        assert!(e.contains("`temperature`"), "{e}");
        let json = serde_json::to_string(&NormaliseParams::default()).unwrap();
        assert_eq!(json, r#"{"method":"z_exp","temperature":1.0}"#);
        let s: NormaliseParams = serde_json::from_str(r#"{"method":"softmax"}"#).unwrap();
        assert_eq!((s.method, s.temperature), (Normalisation::Softmax, 1.0));
        assert!(serde_json::from_str::<NormaliseParams>(r#"{"tau":1}"#).is_err());
    }
}
