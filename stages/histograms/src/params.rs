//! The histograms stage's parameters.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Number of texture bins: the 58 uniform LBP(8,1) patterns and one for all the others.
pub const TEXTURE_BINS: usize = 59;

/// Largest accepted bin count of any one axis, so that a typo cannot ask for a histogram of
/// millions of values per keypoint.
const MAX_BINS: u32 = 64;

/// How the colour, edge and texture histograms around a keypoint are made.
///
/// The thesis (§2.2) names the three channels but gives no sizes; the defaults are the ones the
/// project settled on (issue 3): 8 × 4 hue × saturation bins plus 4 grey bins, 2 × 2 cells of
/// 8 orientations, and the 59 uniform LBP(8,1) patterns.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    /// Patch radius as a multiple of the keypoint's σ.
    pub radius_factor: f32,
    /// Smallest patch radius in pixels, so that the finest keypoints still see a dozen pixels.
    pub min_radius_px: f32,
    /// Largest patch radius in samples. A patch wider than this is read from the level of a
    /// 2 × 2 box-averaged image pyramid where it fits, which bounds the cost per keypoint to
    /// about π·`max_sample_radius`² samples and keeps gradients and LBP at the keypoint's scale.
    pub max_sample_radius: u32,
    /// Standard deviation of the Gaussian weighting of samples, as a fraction of the patch
    /// radius (0.05 to 10); 0 weights the whole disc equally.
    pub window: f32,
    /// Hue bins of the colour channel (the first is centred on red).
    pub hue_bins: u32,
    /// Saturation bins of the colour channel, spread over [`saturation_threshold`, 1].
    ///
    /// [`saturation_threshold`]: Params::saturation_threshold
    pub saturation_bins: u32,
    /// Brightness (HSV value) bins for the pixels too grey or too dark to have a hue.
    pub grey_bins: u32,
    /// Pixels with a lower HSV saturation count as grey.
    pub saturation_threshold: f32,
    /// Pixels with a lower HSV value (brightest channel / 255) count as grey: in near-black
    /// pixels the hue is JPEG noise.
    pub min_value: f32,
    /// The edge channel's grid is `edge_cells` × `edge_cells` cells over the patch.
    pub edge_cells: u32,
    /// Gradient-orientation bins per cell, over the full circle (signed gradients).
    pub orientation_bins: u32,
    /// Measure edge orientations and cells relative to the keypoint's orientation, and rotate
    /// LBP codes by it to the nearest 45°. Off by default: see the crate documentation.
    pub relative_orientation: bool,
    /// Power-law (gamma) compression of the luma before its gradients are taken: a sample's
    /// luma `v` counts as 255 · (v / 255)^`gamma`. 1 (the default) is the luma as it is; 0.5 is
    /// Dalal & Triggs' square-root gamma, which evens out the gradients of dark and bright
    /// regions so that a place lit differently has more nearly the same edge histogram. Only
    /// the edge channel uses it (LBP codes only compare lumas, which a monotone map keeps).
    #[serde(skip_serializing_if = "is_one")]
    pub gamma: f32,
    /// Block normalisation of the edge channel, HOG's L2-Hys (Dalal & Triggs 2005): the edge
    /// histogram is L2-normalised, every value clipped at `edge_clip`, and the result
    /// L1-normalised as usual, so that one strong edge (a lamp, a lit window at night) cannot
    /// dominate the patch. 0 (the default) does not clip; HOG uses 0.2.
    #[serde(skip_serializing_if = "is_zero")]
    pub edge_clip: f32,
    /// Root (Hellinger) normalisation, as RootSIFT (Arandjelović & Zisserman 2012): each
    /// L1-normalised histogram is replaced by its element-wise square root, so that the
    /// vocabulary's Euclidean distance between two histograms is their Hellinger distance,
    /// which weighs a change in a small bin as much as the same relative change in a large one.
    /// Off by default (the thesis' histograms).
    #[serde(skip_serializing_if = "is_false")]
    pub root: bool,
}

// Serde's `skip_serializing_if` takes references.
fn is_one(v: &f32) -> bool {
    *v == 1.0
}

fn is_zero(v: &f32) -> bool {
    *v == 0.0
}

fn is_false(v: &bool) -> bool {
    !*v
}

impl Default for Params {
    fn default() -> Self {
        Params {
            radius_factor: 3.0,
            min_radius_px: 2.0,
            max_sample_radius: 16,
            window: 0.5,
            hue_bins: 8,
            saturation_bins: 4,
            grey_bins: 4,
            saturation_threshold: 0.1,
            min_value: 0.1,
            edge_cells: 2,
            orientation_bins: 8,
            relative_orientation: false,
            gamma: 1.0,
            edge_clip: 0.0,
            root: false,
        }
    }
}

fn bad(param: &'static str, value: impl ToString, accepted: &str) -> Error {
    Error::Params {
        param,
        value: value.to_string(),
        accepted: accepted.to_owned(),
    }
}

fn bins(param: &'static str, value: u32) -> Result<()> {
    if (1..=MAX_BINS).contains(&value) {
        Ok(())
    } else {
        Err(bad(
            param,
            value,
            &format!("a bin count from 1 to {MAX_BINS}"),
        ))
    }
}

fn unit(param: &'static str, value: f32) -> Result<()> {
    if (0.0..1.0).contains(&value) {
        Ok(())
    } else {
        Err(bad(param, value, "a fraction in [0, 1)"))
    }
}

impl Params {
    /// Rejects values no histogram can be made with.
    pub fn validate(&self) -> Result<()> {
        if !(self.radius_factor.is_finite()
            && self.radius_factor > 0.0
            && self.radius_factor <= 100.0)
        {
            return Err(bad(
                "radius_factor",
                self.radius_factor,
                "a multiple of σ in (0, 100]",
            ));
        }
        if !(self.min_radius_px.is_finite() && (1.0..=1000.0).contains(&self.min_radius_px)) {
            return Err(bad(
                "min_radius_px",
                self.min_radius_px,
                "a radius in pixels from 1 to 1000",
            ));
        }
        if !(2..=256).contains(&self.max_sample_radius) {
            return Err(bad(
                "max_sample_radius",
                self.max_sample_radius,
                "a radius in samples from 2 to 256",
            ));
        }
        if !(self.window == 0.0 || (0.05..=10.0).contains(&self.window)) {
            return Err(bad(
                "window",
                self.window,
                "0 (flat) or a fraction of the radius from 0.05 to 10",
            ));
        }
        bins("hue_bins", self.hue_bins)?;
        bins("saturation_bins", self.saturation_bins)?;
        bins("grey_bins", self.grey_bins)?;
        unit("saturation_threshold", self.saturation_threshold)?;
        unit("min_value", self.min_value)?;
        if !(1..=8).contains(&self.edge_cells) {
            return Err(bad("edge_cells", self.edge_cells, "1 to 8 cells per side"));
        }
        bins("orientation_bins", self.orientation_bins)?;
        if !(self.gamma.is_finite() && (0.1..=4.0).contains(&self.gamma)) {
            return Err(bad(
                "gamma",
                self.gamma,
                "an exponent from 0.1 to 4 (1 = the luma as it is, 0.5 = square-root gamma)",
            ));
        }
        if !(self.edge_clip == 0.0 || (self.edge_clip > 0.0 && self.edge_clip <= 1.0)) {
            return Err(bad(
                "edge_clip",
                self.edge_clip,
                "0 (no clipping) or a clip value in (0, 1] of the L2-normalised edge histogram (HOG: 0.2)",
            ));
        }
        Ok(())
    }

    /// Number of values of the colour channel: hue × saturation bins, then the grey bins.
    pub fn colour_len(&self) -> usize {
        (self.hue_bins * self.saturation_bins + self.grey_bins) as usize
    }

    /// Number of values of the edge channel: cells × cells × orientations.
    pub fn edge_len(&self) -> usize {
        (self.edge_cells * self.edge_cells * self.orientation_bins) as usize
    }

    /// Number of values of each channel, in [`crate::CHANNELS`] order.
    pub fn channel_lens(&self) -> [usize; 3] {
        [self.colour_len(), self.edge_len(), TEXTURE_BINS]
    }

    /// Patch radius in pixels for a keypoint of scale `sigma`.
    pub fn radius_px(&self, sigma: f32) -> f32 {
        (self.radius_factor * sigma).max(self.min_radius_px)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_have_the_issue_lengths() {
        let p = Params::default();
        p.validate().unwrap();
        assert_eq!(p.channel_lens(), [36, 32, 59]);
        assert_eq!(p.radius_px(1.6), 3.0 * 1.6);
        assert_eq!(p.radius_px(0.5), 2.0);
    }

    #[test]
    fn impossible_values_are_rejected_by_name() {
        let cases: Vec<(Params, &str)> = vec![
            (
                Params {
                    hue_bins: 0,
                    ..Params::default()
                },
                "hue_bins",
            ),
            (
                Params {
                    grey_bins: 65,
                    ..Params::default()
                },
                "grey_bins",
            ),
            (
                Params {
                    radius_factor: f32::NAN,
                    ..Params::default()
                },
                "radius_factor",
            ),
            (
                Params {
                    min_radius_px: 0.5,
                    ..Params::default()
                },
                "min_radius_px",
            ),
            (
                Params {
                    max_sample_radius: 1,
                    ..Params::default()
                },
                "max_sample_radius",
            ),
            (
                Params {
                    window: -1.0,
                    ..Params::default()
                },
                "window",
            ),
            (
                Params {
                    window: 0.01,
                    ..Params::default()
                },
                "window",
            ),
            (
                Params {
                    saturation_threshold: 1.0,
                    ..Params::default()
                },
                "saturation_threshold",
            ),
            (
                Params {
                    min_value: -0.1,
                    ..Params::default()
                },
                "min_value",
            ),
            (
                Params {
                    edge_cells: 0,
                    ..Params::default()
                },
                "edge_cells",
            ),
            (
                Params {
                    orientation_bins: 0,
                    ..Params::default()
                },
                "orientation_bins",
            ),
            (
                Params {
                    gamma: 0.0,
                    ..Params::default()
                },
                "gamma",
            ),
            (
                Params {
                    gamma: f32::INFINITY,
                    ..Params::default()
                },
                "gamma",
            ),
            (
                Params {
                    edge_clip: 1.5,
                    ..Params::default()
                },
                "edge_clip",
            ),
            (
                Params {
                    edge_clip: f32::NAN,
                    ..Params::default()
                },
                "edge_clip",
            ),
        ];
        for (p, name) in cases {
            let e = p.validate().unwrap_err().to_string();
            assert!(e.contains(&format!("`{name}`")), "{e}");
        }
    }

    #[test]
    fn params_read_from_json_with_defaults_and_reject_unknown_fields() {
        let p: Params =
            serde_json::from_str(r#"{"hue_bins": 6, "relative_orientation": true}"#).unwrap();
        assert_eq!(p.hue_bins, 6);
        assert!(p.relative_orientation);
        assert_eq!(p.grey_bins, 4);
        let back: Params = serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap();
        assert_eq!(back, p);
        assert!(serde_json::from_str::<Params>(r#"{"hue_bin": 6}"#).is_err());
    }

    #[test]
    fn the_robust_keys_are_written_only_when_they_act() {
        // Params are recorded in every descriptors table: the thesis' tables must not change.
        let thesis = serde_json::to_value(Params::default()).unwrap();
        for key in ["gamma", "edge_clip", "root"] {
            assert!(thesis.get(key).is_none(), "{key} in {thesis}");
        }
        let robust = Params {
            gamma: 0.5,
            edge_clip: 0.2,
            root: true,
            ..Params::default()
        };
        let json = serde_json::to_value(&robust).unwrap();
        assert_eq!(json["gamma"], 0.5);
        assert_eq!(json["root"], true);
        let back: Params = serde_json::from_value(json).unwrap();
        assert_eq!(back, robust);
    }
}
