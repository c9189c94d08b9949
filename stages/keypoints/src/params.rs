//! Detector parameters, defaults from the thesis (§2.2) and Lowe (2004).
//!
//! Parameters are written into every keypoints table (`larc.params`) and into the keys that
//! decide whether a run can reuse a table. Parameters added after the thesis reproduction
//! ([`Params::regions`], [`Params::min_working_size`]) are therefore left out of the
//! serialised form while they have their default value: a default run's tables and keys stay
//! byte-identical to those written before the parameters existed.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Parameters of the DoG detector. `Default` is the thesis' and Lowe's setting.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    /// Keypoints kept per image, largest |DoG| response first (thesis §2.2: 20).
    pub keypoints: usize,
    /// Grid of regions, `[columns, rows]` of the original image, that the kept keypoints
    /// cover: each region's keypoints are ranked strongest first and the regions take turns
    /// (round `k` keeps the `k`-th strongest of every region that has one) until
    /// [`Params::keypoints`] are kept. `[1, 1]` (default) keeps the strongest of the whole
    /// image, as the thesis does; 1 to [`MAX_REGIONS_PER_AXIS`] per axis.
    #[serde(skip_serializing_if = "is_whole_image")]
    pub regions: [u32; 2],
    /// Longest side, in pixels, that images are area-downscaled to before detection; 0 = native
    /// size. Results are mapped back to the original image.
    pub working_size: u32,
    /// Longest side, in pixels, that smaller images are enlarged to (bilinearly) before
    /// detection, so that small frames get octaves fine enough for keypoints; 0 (default) =
    /// never enlarged. The blur assumed in the input grows with the enlargement. At most
    /// [`working_size`](Params::working_size) unless that is 0, and at most
    /// [`MAX_MIN_WORKING_SIZE`].
    #[serde(skip_serializing_if = "is_zero")]
    pub min_working_size: u32,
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
            regions: [1, 1],
            working_size: 640,
            min_working_size: 0,
            scales_per_octave: 3,
            sigma0: 1.6,
            input_sigma: 0.5,
            upsample: false,
            contrast_threshold: 0.04,
            edge_ratio: 10.0,
        }
    }
}

/// Most regions per axis of [`Params::regions`]: 16 × 16 = 256 regions is already more than
/// the keypoints any profile keeps, so a finer grid could only leave regions empty.
pub const MAX_REGIONS_PER_AXIS: u32 = 16;

/// Largest accepted [`Params::min_working_size`]. It bounds what a frame, however small, can
/// make the detector allocate by enlargement: at most 4096 × 4096 working pixels, whose scale
/// space takes about 0.6 GB with the default 3 scales (reserved from the memory budget, see
/// [`Params::frame_memory`], before the frame is processed). Enlarging past it would only
/// interpolate a small frame further without adding detail.
pub const MAX_MIN_WORKING_SIZE: u32 = 4096;

fn is_whole_image(regions: &[u32; 2]) -> bool {
    *regions == [1, 1]
}

fn is_zero(v: &u32) -> bool {
    *v == 0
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
    /// at working size (4 per working pixel; larger than the frame when
    /// [`Params::min_working_size`] enlarges it), the doubled image when upsampling (4 per pixel of
    /// it) and the scale space (s + 3 Gaussian images per octave, octaves halving: at most
    /// (s + 3) · 4 · 4/3 bytes per pixel of the first octave, plus the DoG rows).
    pub fn frame_memory(&self, width: u32, height: u32) -> u64 {
        let pixels = u64::from(width) * u64::from(height);
        let (ww, wh) = crate::pyramid::working_dims(width as usize, height as usize, self);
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
        if self
            .regions
            .iter()
            .any(|n| !(1..=MAX_REGIONS_PER_AXIS).contains(n))
        {
            return Err(invalid(
                "regions",
                format!("{:?}", self.regions),
                format!(
                    "must be [columns, rows], each between 1 and {MAX_REGIONS_PER_AXIS} \
                     ([1, 1] = the strongest keypoints of the whole image)"
                ),
            ));
        }
        self.validate_min_working_size()?;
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

    fn validate_min_working_size(&self) -> Result<()> {
        let min = self.min_working_size;
        let side = crate::MIN_OCTAVE_SIDE as u32;
        if min != 0 && !(side..=MAX_MIN_WORKING_SIZE).contains(&min) {
            return Err(invalid(
                "min_working_size",
                min,
                format!(
                    "must be 0 (never enlarge) or a longest side between {side} and \
                     {MAX_MIN_WORKING_SIZE} pixels"
                ),
            ));
        }
        if min != 0 && self.working_size != 0 && min > self.working_size {
            return Err(invalid(
                "min_working_size",
                min,
                format!(
                    "must be at most working_size = {} (images are enlarged to \
                     min_working_size and shrunk to working_size), or set working_size = 0",
                    self.working_size
                ),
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
    fn defaults_serialise_as_before_the_covering_and_enlarging_keys_existed() {
        // Exactly the thesis reproduction's `larc.params`: tables and reuse keys unchanged.
        let before = r#"{"keypoints":20,"working_size":640,"scales_per_octave":3,"sigma0":1.6,"input_sigma":0.5,"upsample":false,"contrast_threshold":0.04,"edge_ratio":10.0}"#;
        assert_eq!(serde_json::to_string(&Params::default()).unwrap(), before);
        let old: Params = serde_json::from_str(before).unwrap();
        assert_eq!(old, Params::default());
        // Set, they are written and read back.
        let set = Params {
            regions: [4, 2],
            min_working_size: 320,
            ..Params::default()
        };
        let json = serde_json::to_string(&set).unwrap();
        assert!(
            json.contains(r#""regions":[4,2]"#) && json.contains(r#""min_working_size":320"#),
            "{json}"
        );
        assert_eq!(serde_json::from_str::<Params>(&json).unwrap(), set);
        set.validate().unwrap();
    }

    #[test]
    fn frame_memory_counts_the_enlarged_image() {
        let small = Params {
            min_working_size: 640,
            ..Params::default()
        };
        // 160×120 enlarged to 640×480 needs what a native 640×480 frame needs for detection,
        // plus nothing less than its own (smaller) grey images.
        let native = Params::default().frame_memory(640, 480);
        let enlarged = small.frame_memory(160, 120);
        let own = Params::default().frame_memory(160, 120);
        assert!(enlarged > 10 * own, "{enlarged} vs {own}");
        assert_eq!(enlarged - 160 * 120 * 5, native - 640 * 480 * 5);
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
                    regions: [0, 2],
                    ..Params::default()
                },
                "regions",
            ),
            (
                Params {
                    regions: [4, 17],
                    ..Params::default()
                },
                "regions",
            ),
            (
                Params {
                    min_working_size: 8,
                    ..Params::default()
                },
                "min_working_size",
            ),
            (
                Params {
                    min_working_size: 5000,
                    working_size: 0,
                    ..Params::default()
                },
                "min_working_size",
            ),
            (
                Params {
                    min_working_size: 800,
                    ..Params::default()
                },
                "min_working_size",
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
        // The messages say what is accepted.
        let e = Params {
            regions: [0, 2],
            ..Params::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("[0, 2]") && e.contains("between 1 and 16"),
            "{e}"
        );
        let e = Params {
            min_working_size: 800,
            ..Params::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("at most working_size = 640"), "{e}");
        // At the bounds, and above working_size when that is native, they are accepted.
        for (working_size, min_working_size) in [(640, 640), (640, 16), (0, 4096), (0, 1200)] {
            Params {
                working_size,
                min_working_size,
                regions: [16, 1],
                ..Params::default()
            }
            .validate()
            .unwrap();
        }
    }
}
