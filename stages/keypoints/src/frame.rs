//! The adapter to the schemas rows: frames in, `keypoints` rows out.

use larc_schemas::budget;
use larc_schemas::frames::Frame;
use larc_schemas::keypoints::KeypointRow;
use larc_schemas::pixels::{self, GrayImage, decode_gray};
use rayon::prelude::*;

use crate::{DogPyramid, Error, GrayF32, Keypoint, MIN_OCTAVE_SIDE, Params, Result};

/// A detector with its buffers: keep one per thread and reuse it across images, so the scale
/// space is allocated once rather than per frame.
#[derive(Clone, Debug, Default)]
pub struct Detector {
    gray: GrayF32,
    pyramid: DogPyramid,
}

impl Detector {
    pub fn new() -> Detector {
        Detector::default()
    }

    /// The keypoints of an 8-bit grey image, strongest first.
    pub fn detect(&mut self, image: &GrayImage, params: &Params) -> Result<Vec<Keypoint>> {
        params.validate()?;
        self.gray.assign_gray(image)?;
        self.pyramid.rebuild(&self.gray, params)?;
        Ok(self.pyramid.extrema(params))
    }

    /// The keypoints of a [0, 1] image, strongest first.
    pub fn detect_f32(&mut self, image: &GrayF32, params: &Params) -> Result<Vec<Keypoint>> {
        self.pyramid.rebuild(image, params)?;
        Ok(self.pyramid.extrema(params))
    }

    /// The scale space of the last image.
    pub fn pyramid(&self) -> &DogPyramid {
        &self.pyramid
    }

    /// [`detect_frame`] with this detector's buffers.
    ///
    /// The memory the frame needs (decoding and detection, from its header) is reserved from
    /// the process's budget ([`larc_schemas::budget`]) first, so that any number of threads
    /// together stay within it; buffers grown for a frame larger than [`KEEP_BYTES`] are given
    /// back with the reservation instead of being kept for the next frame.
    pub fn detect_frame(&mut self, frame: &Frame, params: &Params) -> Result<FrameKeypoints> {
        let decode_error = |error| Error::Decode {
            traversal: frame.traversal.clone(),
            frame_index: frame.frame_index,
            source_name: frame.source.clone(),
            error: Box::new(error),
        };
        let (w, h) = pixels::frame_dimensions(frame.format, frame.width, frame.height, &frame.data)
            .map_err(decode_error)?;
        let need = pixels::decode_memory(frame.format, w, h) + params.frame_memory(w, h);
        let share = budget::reserve(need, || {
            format!(
                "frame {}/{} ({}): keypoints of a {w}×{h} image at working size {}",
                frame.traversal,
                frame.frame_index,
                frame.source,
                match params.working_size {
                    0 => "native (0)".to_owned(),
                    n => n.to_string(),
                }
            )
        })
        .map_err(|e| Error::Budget(Box::new(e)))?;
        let result = self.detect_frame_reserved(frame, params);
        if share.bytes() > KEEP_BYTES {
            *self = Detector::new();
        }
        drop(share);
        result
    }

    fn detect_frame_reserved(&mut self, frame: &Frame, params: &Params) -> Result<FrameKeypoints> {
        let gray =
            decode_gray(frame.format, frame.width, frame.height, &frame.data).map_err(|error| {
                Error::Decode {
                    traversal: frame.traversal.clone(),
                    frame_index: frame.frame_index,
                    source_name: frame.source.clone(),
                    error: Box::new(error),
                }
            })?;
        let keypoints = self.detect(&gray, params)?;
        let warning = (self.pyramid.octaves() == 0).then(|| {
            let (ww, wh) = self.pyramid.working_size();
            format!(
                "frame {}/{} ({}): image {}×{} is too small for any keypoint: the detector needs \
                 at least {MIN_OCTAVE_SIDE} pixels on the shorter side at working size \
                 (working size {ww}×{wh}{}{})",
                frame.traversal,
                frame.frame_index,
                frame.source,
                gray.width,
                gray.height,
                if params.upsample {
                    ", doubled before detection"
                } else {
                    "; `upsample` doubles it"
                },
                if params.min_working_size == 0 {
                    "; `min_working_size` enlarges small frames"
                } else {
                    ""
                }
            )
        });
        let rows = keypoints
            .iter()
            .enumerate()
            .map(|(rank, k)| KeypointRow {
                traversal: frame.traversal.clone(),
                frame_index: frame.frame_index,
                keypoint: rank as u32,
                x: k.x,
                y: k.y,
                sigma: k.sigma,
                octave: k.octave,
                layer: k.layer,
                response: k.response,
                orientation: k.orientation,
            })
            .collect();
        Ok(FrameKeypoints {
            traversal: frame.traversal.clone(),
            frame_index: frame.frame_index,
            width: gray.width,
            height: gray.height,
            rows,
            warning,
        })
    }
}

/// A detector keeps the buffers of frames that needed at most this much (a 640×480 frame needs
/// about 6 MB), and gives back those of larger ones with their share of the memory budget.
pub const KEEP_BYTES: u64 = 64 << 20;

/// The keypoints of one frame as `keypoints` table rows.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameKeypoints {
    pub traversal: String,
    pub frame_index: u32,
    /// Size of the decoded image.
    pub width: u32,
    pub height: u32,
    /// Strongest first; `keypoint` is the rank. Fewer than N rows when the image has fewer.
    pub rows: Vec<KeypointRow>,
    /// Set when the image is too small for any keypoint (the frame is named in it).
    pub warning: Option<String>,
}

/// The keypoints of an 8-bit grey image, strongest first.
pub fn detect(image: &GrayImage, params: &Params) -> Result<Vec<Keypoint>> {
    Detector::new().detect(image, params)
}

/// Decodes a frame to grey and detects its keypoints.
pub fn detect_frame(frame: &Frame, params: &Params) -> Result<FrameKeypoints> {
    Detector::new().detect_frame(frame, params)
}

/// [`detect_frame`] on every frame, in parallel over frames with one [`Detector`] per rayon
/// worker; results in the order of `frames`. Each frame is computed sequentially by one
/// thread, so the output is bit-identical for any thread count.
pub fn detect_frames(frames: &[Frame], params: &Params) -> Vec<Result<FrameKeypoints>> {
    frames
        .par_iter()
        .map_init(Detector::new, |detector, frame| {
            detector.detect_frame(frame, params)
        })
        .collect()
}
