//! Detector parameters, defaults from the thesis (§2.2) and Lowe (2004).

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Parameters of the DoG detector. `Default` is the thesis' and Lowe's setting.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    /// Keypoints kept per image, largest |DoG| response first (thesis §2.2: 20).
    pub keypoints: usize,
    /// Longest side, in pixels, that images are area-downscaled to before detection; 0 = native
    /// size. Smaller images are not enlarged. Results are mapped back to the original image.
    pub working_size: u32,
    /// Scales per octave `s` (Lowe: 3): DoG layers searched per octave.
    pub scales_per_octave: u32,
    /// Blur σ0 of the first image of each octave, in pixels of that octave (Lowe: 1.6).
    pub sigma0: f64,
    /// Blur assumed present in the input image, in pixels (Lowe: 0.5).
    pub input_sigma: f64,
    /// Double the working image before the first octave (Lowe §3.3; octave −1). Off by
    /// default: it quadruples the cost for keypoints finer than the thesis needs.
    pub upsample: bool,
    /// Low-contrast rejection on a [0, 1] image: a keypoint needs
    /// `|D(x̂)| ≥ contrast_threshold / scales_per_octave` (OpenCV's form; 0.04).
    pub contrast_threshold: f64,
    /// Edge rejection: largest accepted ratio `r` of principal curvatures (Lowe: 10).
    pub edge_ratio: f64,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            keypoints: 20,
            working_size: 640,
            scales_per_octave: 3,
            sigma0: 1.6,
            input_sigma: 0.5,
            upsample: false,
            contrast_threshold: 0.04,
            edge_ratio: 10.0,
        }
    }
}

fn invalid(param: &'static str, value: impl ToString, problem: impl Into<String>) -> Error {
    Error::InvalidParams {
        param,
        value: value.to_string(),
        problem: problem.into(),
    }
}

impl Params {
    /// An upper bound of the bytes detecting keypoints in a `width` × `height` frame takes
    /// beyond decoding it: the grey image (1 byte per pixel) and its float copy (4), the image
    /// at working size (4 per working pixel), the doubled image when upsampling (4 per pixel of
    /// it) and the scale space (s + 3 Gaussian images per octave, octaves halving: at most
    /// (s + 3) · 4 · 4/3 bytes per pixel of the first octave, plus the DoG rows).
    pub fn frame_memory(&self, width: u32, height: u32) -> u64 {
        let pixels = u64::from(width) * u64::from(height);
        let (ww, wh) =
            crate::pyramid::working_dims(width as usize, height as usize, self.working_size);
        let working = (ww as u64) * (wh as u64);
        let first = if self.upsample { 4 * working } else { working };
        let gaussians = u64::from(self.scales_per_octave) + 3;
        let scale_space = first * gaussians * 4 * 4 / 3 + first * 4;
        pixels * 5 + working * 4 + if self.upsample { first * 4 } else { 0 } + scale_space
    }

    /// Rejects values the detector cannot work with, naming the parameter and what is accepted.
    pub fn validate(&self) -> Result<()> {
        if self.keypoints == 0 {
            return Err(invalid(
                "keypoints",
                self.keypoints,
                "at least 1 keypoint per image must be kept",
            ));
        }
        if self.working_size != 0 && self.working_size < crate::MIN_OCTAVE_SIDE as u32 {
            return Err(invalid(
                "working_size",
                self.working_size,
                format!(
                    "must be 0 (native size) or at least {} pixels",
                    crate::MIN_OCTAVE_SIDE
                ),
            ));
        }
        if !(1..=12).contains(&self.scales_per_octave) {
            return Err(invalid(
                "scales_per_octave",
                self.scales_per_octave,
                "must be between 1 and 12 (Lowe uses 3)",
            ));
        }
        if !(self.sigma0.is_finite() && self.sigma0 > 0.0 && self.sigma0 <= 16.0) {
            return Err(invalid(
                "sigma0",
                self.sigma0,
                "must be a blur in pixels in (0, 16] (Lowe uses 1.6)",
            ));
        }
        let input_factor = if self.upsample { 2.0 } else { 1.0 };
        if !(self.input_sigma.is_finite()
            && self.input_sigma >= 0.0
            && self.input_sigma * input_factor < self.sigma0)
        {
            return Err(invalid(
                "input_sigma",
                self.input_sigma,
                format!(
                    "must be at least 0 and, {}, below sigma0 = {}",
                    if self.upsample {
                        "doubled by upsampling"
                    } else {
                        "as given"
                    },
                    self.sigma0
                ),
            ));
        }
        if !(self.contrast_threshold.is_finite() && self.contrast_threshold >= 0.0) {
            return Err(invalid(
                "contrast_threshold",
                self.contrast_threshold,
                "must be a finite number ≥ 0 (OpenCV uses 0.04 on a [0, 1] image)",
            ));
        }
        if !(self.edge_ratio.is_finite() && self.edge_ratio >= 1.0) {
            return Err(invalid(
                "edge_ratio",
                self.edge_ratio,
                "must be a finite ratio ≥ 1 (Lowe uses 10)",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_round_trip_through_json() {
        let p = Params::default();
        p.validate().unwrap();
        let json = serde_json::to_string(&p).unwrap();
        assert!(json.contains("\"sigma0\":1.6"), "{json}");
        let back: Params = serde_json::from_str(&json).unwrap();
        assert_eq!(back, p);
        let partial: Params = serde_json::from_str(r#"{"keypoints": 200}"#).unwrap();
        assert_eq!(partial.keypoints, 200);
        assert_eq!(partial.sigma0, 1.6);
        assert!(serde_json::from_str::<Params>(r#"{"keypoint": 2}"#).is_err());
    }

    #[test]
    fn impossible_values_are_named() {
        let cases: Vec<(Params, &str)> = vec![
            (
                Params {
                    keypoints: 0,
                    ..Params::default()
                },
                "keypoints",
            ),
            (
                Params {
                    working_size: 8,
                    ..Params::default()
                },
                "working_size",
            ),
            (
                Params {
                    scales_per_octave: 0,
                    ..Params::default()
                },
                "scales_per_octave",
            ),
            (
                Params {
                    sigma0: f64::NAN,
                    ..Params::default()
                },
                "sigma0",
            ),
            (
                Params {
                    input_sigma: 1.7,
                    ..Params::default()
                },
                "input_sigma",
            ),
            (
                Params {
                    input_sigma: 0.9,
                    upsample: true,
                    ..Params::default()
                },
                "input_sigma",
            ),
            (
                Params {
                    contrast_threshold: -1.0,
                    ..Params::default()
                },
                "contrast_threshold",
            ),
            (
                Params {
                    edge_ratio: 0.5,
                    ..Params::default()
                },
                "edge_ratio",
            ),
        ];
        for (p, name) in cases {
            let e = p.validate().unwrap_err().to_string();
            assert!(e.contains(&format!("`{name}`")), "{e}");
        }
    }
}
