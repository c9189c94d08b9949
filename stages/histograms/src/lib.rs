//! The histograms stage: colour, edge and texture histograms of the patch around each keypoint,
//! the three descriptor channels of SeeAsYou (thesis §2.2: "each SIFT keypoint is passed through
//! three separate channels which generate color, edge, and texture histograms"). Later stages
//! cluster each channel separately into visual words.
//!
//! # The patch
//!
//! The patch of a keypoint is the disc of radius `radius_factor` · σ (default 3σ, at least
//! `min_radius_px`) around it, in pixels of the original image. Samples are weighted by a
//! Gaussian of standard deviation `window` × radius (default half the radius, as SIFT weights its
//! descriptor window), so that a keypoint found a pixel away or at a slightly different scale
//! still sees nearly the same histogram. A disc that reaches past the outermost pixel centres is
//! cut at the border and its rows record `clipped = true`.
//!
//! Large patches are not read pixel by pixel: the luma is kept as a pyramid of 2 × 2 box
//! averages and a patch is read at the coarsest level where its radius is at most
//! `max_sample_radius` samples (default 16). This is the "stride proportional to σ" that keeps
//! the cost per keypoint bounded (at most about 800 samples by default, whatever σ), with the
//! box average as the anti-aliasing filter, and it means gradients and LBP are measured at a
//! resolution proportional to the keypoint's scale, as SIFT measures them on the Gaussian level
//! of the keypoint: the same structure seen from twice as far gives about the same edge and
//! texture histograms. Colours are point samples of the original image at the same stride.
//! The pyramid is computed lazily, in tiles, only where patches read it, and shared by all the
//! keypoints of a frame; results do not depend on which keypoints came first.
//!
//! # Performance
//!
//! About 1 ms per 640×480 frame with 20 keypoints of σ 1.6–40 on one core (a third to two
//! thirds of decoding the frame's JPEG), and much less when the keypoints are mostly fine: see
//! `benches/histograms.rs`. Frames are independent and [`describe_frames`] runs them in
//! parallel; the output is identical for any number of threads.
//!
//! # The channels
//!
//! - `colour` ([`Params::colour_len`] values, default 36): a hue × saturation histogram
//!   (default 8 × 4; hue bins centred on red, 0°, and every 360°/`hue_bins` from there, each
//!   pixel shared linearly between its two nearest hue and saturation bins; saturation bins
//!   spread over [`saturation_threshold`, 1]) of the pixels whose HSV saturation is at least
//!   `saturation_threshold` (default 0.1) and whose value is at least `min_value` (default 0.1),
//!   followed by `grey_bins` (default 4) brightness bins for all the other pixels. A grey image
//!   therefore has a well-defined colour histogram with only the grey bins populated.
//!   Layout: `hue_bin * saturation_bins + saturation_bin`, then the grey bins.
//! - `edge` ([`Params::edge_len`], default 32): gradient orientations (central differences of
//!   the luma at the patch's level, signed, full circle, bins centred on 0°, 45°, ...: bin 0 is a
//!   gradient pointing right, i.e. a vertical edge dark on the left), weighted by gradient
//!   magnitude, in `edge_cells` × `edge_cells` cells (default 2 × 2) over the patch. Each sample
//!   is shared trilinearly between its two nearest orientation bins and four nearest cells, as
//!   in SIFT. Layout: `(cell_row * edge_cells + cell_column) * orientation_bins + bin`.
//! - `texture` (59 values): uniform LBP(8,1) codes of the luma at the patch's level, see
//!   [`lbp`] for the bit order and the bin of each code (bin 57 is a flat neighbourhood, bin
//!   58 all non-uniform codes).
//!
//! Each histogram is L1-normalised. A histogram with nothing in it — the edge channel of a
//! patch of constant luma, which has no gradient — is defined as uniform: it carries no
//! information, and uniform is the one distribution that says so without favouring a bin.
//!
//! # Lighting
//!
//! Three parameters, all off by default (the thesis' histograms), make the channels depend less
//! on how a place is lit: `gamma` compresses the luma before its gradients are taken (0.5 is
//! the square-root gamma of HOG, Dalal & Triggs 2005), `edge_clip` block-normalises the edge
//! channel as HOG's L2-Hys does, and `root` replaces each L1-normalised histogram by its
//! element-wise square root (RootSIFT, Arandjelović & Zisserman 2012), whose Euclidean distance
//! — the vocabulary's — is the Hellinger distance of the histograms. With `root` a histogram
//! has unit L2 norm instead of unit sum.
//!
//! # Orientation
//!
//! `relative_orientation` (default **off**) measures edge orientations and cell positions
//! relative to the keypoint's dominant orientation and rotates LBP codes by it to the nearest
//! 45°, making edge and texture invariant to image rotation. For place recognition from a robot
//! or a walker the camera stays nearly upright, so rotation invariance buys little and costs
//! much: it throws away the absolute direction of edges (vertical building edges versus
//! horizontal ones are among the most telling cues of a place), and the dominant orientation of
//! a small patch is unstable — when two gradient peaks are close, a small change of view swaps
//! them and rotates the whole descriptor. This is the trade-off behind upright SURF (Bay et al.,
//! 2008), which matches better than rotation-invariant SURF when the camera does not roll.
//! Turn it on for hand-held or rolling cameras.
//!
//! [`saturation_threshold`]: Params::saturation_threshold

pub mod lbp;
mod params;
mod patch;
mod pyramid;

use std::collections::HashMap;

use larc_schemas::descriptors::DescriptorRow;
use larc_schemas::frames::Frame;
use larc_schemas::keypoints::KeypointRow;
use larc_schemas::pixels::{RgbImage, decode_rgb};
use rayon::prelude::*;

pub use params::{Params, TEXTURE_BINS};
pub use patch::Histograms;
use patch::{FrameContext, Spot};

/// The descriptor channels, in the order rows are written for each keypoint.
pub const CHANNELS: [&str; 3] = ["colour", "edge", "texture"];

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can go wrong when describing keypoints.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("histograms parameter `{param}` = {value} is not valid: expected {accepted}")]
    Params {
        param: &'static str,
        value: String,
        accepted: String,
    },
    #[error(
        "image is {width}×{height} but holds {found} bytes; an RGB image of that size has {expected}"
    )]
    Image {
        width: u32,
        height: u32,
        found: usize,
        expected: usize,
    },
    #[error("frame {traversal}/{frame_index}: pixels do not decode: {source}")]
    Decode {
        traversal: String,
        frame_index: u32,
        source: Box<larc_schemas::SchemaError>,
    },
    /// A frame needs more memory than the process's budget for frames in flight.
    #[error("{0}")]
    Budget(Box<larc_schemas::SchemaError>),
    #[error("frame {traversal}/{frame_index}, keypoint {keypoint}: {problem}")]
    Keypoint {
        traversal: String,
        frame_index: u32,
        keypoint: u32,
        problem: String,
    },
    #[error(
        "frame {traversal}/{frame_index} was given keypoint {keypoint} of frame {keypoint_traversal}/{keypoint_frame}; pass each frame its own keypoints"
    )]
    ForeignKeypoint {
        traversal: String,
        frame_index: u32,
        keypoint: u32,
        keypoint_traversal: String,
        keypoint_frame: u32,
    },
    #[error(
        "keypoint {keypoint} belongs to frame {traversal}/{frame_index}, which is not among the frames given"
    )]
    UnknownFrame {
        traversal: String,
        frame_index: u32,
        keypoint: u32,
    },
    #[error("frame {traversal}/{frame_index} is given more than once")]
    DuplicateFrame { traversal: String, frame_index: u32 },
}

fn keypoint_error(kp: &KeypointRow, problem: String) -> Error {
    Error::Keypoint {
        traversal: kp.traversal.clone(),
        frame_index: kp.frame_index,
        keypoint: kp.keypoint,
        problem,
    }
}

/// A keypoint's patch in the image, or why it has none.
fn spot(kp: &KeypointRow, width: u32, height: u32, params: &Params) -> Result<Spot> {
    if !(kp.x.is_finite() && kp.y.is_finite()) {
        return Err(keypoint_error(
            kp,
            format!("position ({}, {}) is not finite", kp.x, kp.y),
        ));
    }
    if !(kp.sigma.is_finite() && kp.sigma > 0.0) {
        return Err(keypoint_error(
            kp,
            format!("sigma {} is not a positive number of pixels", kp.sigma),
        ));
    }
    if params.relative_orientation && !kp.orientation.is_finite() {
        return Err(keypoint_error(
            kp,
            format!(
                "orientation {} is not finite, and relative_orientation needs it",
                kp.orientation
            ),
        ));
    }
    // Pixel centres are at integer coordinates, so the image covers [-0.5, side - 0.5].
    let (w, h) = (width as f32, height as f32);
    if !(kp.x >= -0.5 && kp.x <= w - 0.5 && kp.y >= -0.5 && kp.y <= h - 0.5) {
        return Err(keypoint_error(
            kp,
            format!(
                "position ({}, {}) is outside the {width}×{height} image (x in [-0.5, {}], y in [-0.5, {}])",
                kp.x,
                kp.y,
                w - 0.5,
                h - 0.5
            ),
        ));
    }
    Ok(Spot {
        x: kp.x,
        y: kp.y,
        radius: params.radius_px(kp.sigma),
        orientation: kp.orientation,
    })
}

/// The three histograms of every keypoint of one image: one row per keypoint and channel, in
/// keypoint order then [`CHANNELS`] order. `traversal`, `frame_index` and `keypoint` are the
/// keypoint's; `grey` is [`RgbImage::is_grey`].
///
/// Fails on invalid parameters, on an image whose buffer does not match its size, and on a
/// keypoint that is not finite or lies outside the image.
pub fn describe(
    image: &RgbImage,
    keypoints: &[KeypointRow],
    params: &Params,
) -> Result<Vec<DescriptorRow>> {
    let refs: Vec<&KeypointRow> = keypoints.iter().collect();
    Ok(describe_refs(image, &refs, params)?.0)
}

/// [`describe`], also returning whether the image is grey.
fn describe_refs(
    image: &RgbImage,
    keypoints: &[&KeypointRow],
    params: &Params,
) -> Result<(Vec<DescriptorRow>, bool)> {
    params.validate()?;
    let expected = image.width as usize * image.height as usize * 3;
    if image.pixels.len() != expected {
        return Err(Error::Image {
            width: image.width,
            height: image.height,
            found: image.pixels.len(),
            expected,
        });
    }
    let spots = keypoints
        .iter()
        .map(|kp| spot(kp, image.width, image.height, params))
        .collect::<Result<Vec<_>>>()?;
    if spots.is_empty() {
        return Ok((Vec::new(), image.is_grey()));
    }
    let mut ctx = FrameContext::new(image);
    let grey = ctx.grey();
    let mut rows = Vec::with_capacity(3 * spots.len());
    for (kp, spot) in keypoints.iter().zip(spots) {
        let hist = patch::describe_spot(&mut ctx, spot, params);
        for (channel, values) in CHANNELS.iter().zip([hist.colour, hist.edge, hist.texture]) {
            rows.push(DescriptorRow {
                traversal: kp.traversal.clone(),
                frame_index: kp.frame_index,
                keypoint: kp.keypoint,
                channel: (*channel).to_owned(),
                values,
                radius_px: spot.radius,
                clipped: hist.clipped,
                grey,
            });
        }
    }
    Ok((rows, grey))
}

/// The histograms of one patch, with the level and sample count it was read with: for tests,
/// tools and benchmarks that work on single patches. `x`, `y`, `sigma` as in a keypoint row.
pub fn describe_patch(
    image: &RgbImage,
    x: f32,
    y: f32,
    sigma: f32,
    orientation: f32,
    params: &Params,
) -> Result<Histograms> {
    let kp = KeypointRow {
        traversal: String::new(),
        frame_index: 0,
        keypoint: 0,
        x,
        y,
        sigma,
        octave: 0,
        layer: 0,
        response: 0.0,
        orientation,
    };
    params.validate()?;
    let spot = spot(&kp, image.width, image.height, params)?;
    let mut ctx = FrameContext::new(image);
    Ok(patch::describe_spot(&mut ctx, spot, params))
}

/// The descriptors of one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameDescriptors {
    pub traversal: String,
    pub frame_index: u32,
    /// Decoded image size.
    pub width: u32,
    pub height: u32,
    /// Whether the frame is grey (R = G = B everywhere).
    pub grey: bool,
    /// Number of keypoints described (fewer than the detector's N is normal; 0 means the frame
    /// had none, which the caller may want to warn about).
    pub keypoints: usize,
    /// `3 × keypoints` rows, see [`describe`].
    pub rows: Vec<DescriptorRow>,
}

fn describe_frame_refs(
    frame: &Frame,
    keypoints: &[&KeypointRow],
    params: &Params,
) -> Result<FrameDescriptors> {
    params.validate()?;
    if let Some(kp) = keypoints
        .iter()
        .find(|kp| kp.traversal != frame.traversal || kp.frame_index != frame.frame_index)
    {
        return Err(Error::ForeignKeypoint {
            traversal: frame.traversal.clone(),
            frame_index: frame.frame_index,
            keypoint: kp.keypoint,
            keypoint_traversal: kp.traversal.clone(),
            keypoint_frame: kp.frame_index,
        });
    }
    let decode_error = |source| Error::Decode {
        traversal: frame.traversal.clone(),
        frame_index: frame.frame_index,
        source: Box::new(source),
    };
    // The frame's memory (decoding, the RGB image and its luma pyramid: 3 + 2 bytes per pixel)
    // is reserved from the process's budget before decoding, so any number of threads stay
    // within it (see larc_schemas::budget).
    let (w, h) = larc_schemas::pixels::frame_dimensions(
        frame.format,
        frame.width,
        frame.height,
        &frame.data,
    )
    .map_err(decode_error)?;
    let need =
        larc_schemas::pixels::decode_memory(frame.format, w, h) + u64::from(w) * u64::from(h) * 5;
    let _share = larc_schemas::budget::reserve(need, || {
        format!(
            "frame {}/{} ({}): histograms of a {w}×{h} image",
            frame.traversal, frame.frame_index, frame.source
        )
    })
    .map_err(|e| Error::Budget(Box::new(e)))?;
    let image =
        decode_rgb(frame.format, frame.width, frame.height, &frame.data).map_err(decode_error)?;
    let (rows, grey) = describe_refs(&image, keypoints, params)?;
    Ok(FrameDescriptors {
        traversal: frame.traversal.clone(),
        frame_index: frame.frame_index,
        width: image.width,
        height: image.height,
        grey,
        keypoints: keypoints.len(),
        rows,
    })
}

/// Decodes a frame and describes its keypoints, which must all belong to it (same traversal
/// and frame index) and lie inside the image. No keypoints gives no rows.
pub fn describe_frame(
    frame: &Frame,
    keypoints: &[KeypointRow],
    params: &Params,
) -> Result<FrameDescriptors> {
    let refs: Vec<&KeypointRow> = keypoints.iter().collect();
    describe_frame_refs(frame, &refs, params)
}

/// [`describe_frame`] for many frames in parallel (rayon, over frames), in `frames` order.
///
/// `keypoints` may hold the keypoints of all frames in any order; each frame gets its own, in
/// the order given. A keypoint of a frame not in `frames`, or a frame given twice, is an error.
/// The output is the same for any number of threads: frames are independent and each is
/// computed sequentially. If several frames fail, the error of the first of them is returned.
pub fn describe_frames(
    frames: &[Frame],
    keypoints: &[KeypointRow],
    params: &Params,
) -> Result<Vec<FrameDescriptors>> {
    params.validate()?;
    let mut slot: HashMap<(&str, u32), usize> = HashMap::with_capacity(frames.len());
    for (i, f) in frames.iter().enumerate() {
        if slot
            .insert((f.traversal.as_str(), f.frame_index), i)
            .is_some()
        {
            return Err(Error::DuplicateFrame {
                traversal: f.traversal.clone(),
                frame_index: f.frame_index,
            });
        }
    }
    let mut groups: Vec<Vec<&KeypointRow>> = vec![Vec::new(); frames.len()];
    for kp in keypoints {
        let Some(group) = slot
            .get(&(kp.traversal.as_str(), kp.frame_index))
            .and_then(|&i| groups.get_mut(i))
        else {
            return Err(Error::UnknownFrame {
                traversal: kp.traversal.clone(),
                frame_index: kp.frame_index,
                keypoint: kp.keypoint,
            });
        };
        group.push(kp);
    }
    let results: Vec<Result<FrameDescriptors>> = frames
        .par_iter()
        .zip(groups.par_iter())
        .map(|(frame, kps)| describe_frame_refs(frame, kps, params))
        .collect();
    results.into_iter().collect()
}
