//! The keypoints stage: difference-of-Gaussians (DoG) keypoints as in Lowe's SIFT detector
//! (Lowe 2004, "Distinctive image features from scale-invariant keypoints"), the attention
//! points of SeeAsYou: thesis §2.2 keeps the 20 keypoints of each image with the strongest
//! response to the DoG filters (Figure 2.1 shows them as circles at their scales).
//!
//! # Method
//!
//! 1. The image is brought to the working size ([`Params::working_size`], longest side) by area
//!    averaging, which is the right low-pass for a downscale. It is enlarged only when asked:
//!    bilinearly, pixel centres aligned, to [`Params::min_working_size`] when its longest side
//!    is below that (off by default; the blur assumed in the input then grows by the same
//!    factor, and once that reaches σ0 no initial blur is added), and by the optional initial
//!    doubling ([`Params::upsample`], Lowe §3.3, octave −1).
//! 2. A Gaussian scale space by octaves ([`DogPyramid`]): `s + 3` images per octave
//!    (`s` = [`Params::scales_per_octave`]), `L(σ) = G(σ) * I` with `σ_i = σ0 · 2^(i/s)`.
//!    The input is assumed to carry a blur of [`Params::input_sigma`], so the first image is
//!    blurred by `√(σ0² − σ_in²)` only, and each next image by the increment
//!    `σ_i · √(2^(2/s) − 1)` only (Gaussians compose by adding variances). Octave `o + 1`
//!    starts from image `s` of octave `o` (blur `2σ0`) decimated by 2. Octaves stop when the
//!    shorter side would fall below [`MIN_OCTAVE_SIDE`] pixels.
//! 3. DoG images `D_i = L(σ_{i+1}) − L(σ_i)`, which approximate the scale-normalised
//!    Laplacian `(k − 1) σ² ∇²G` (Lowe eq. 1–2).
//! 4. Samples larger (smaller) than all 26 neighbours in the 3×3×3 block of `D` are candidates,
//!    refined to sub-pixel and sub-scale position by fitting a quadratic (Lowe eq. 2–3: Newton
//!    steps on the Taylor expansion, moving to the neighbouring sample while an offset exceeds
//!    0.5, at most 5 steps). Candidates with `|D(x̂)| · s < contrast_threshold` (OpenCV's form of
//!    Lowe's 0.03 on a [0, 1] image) or a principal-curvature ratio above `r` (Lowe eq. 4:
//!    `Tr(H)² / Det(H) < (r + 1)² / r`) are rejected.
//! 5. The [`Params::keypoints`] keypoints of largest `|D(x̂)|` are kept; ties are broken by
//!    position so the order is total. With a grid of [`Params::regions`] (off by default) the
//!    regions of the image take turns instead, each giving its strongest left, so the kept
//!    keypoints cover the image. Each gets its dominant gradient orientation (Lowe §5:
//!    36-bin histogram of gradient orientations weighted by magnitude and by a Gaussian of
//!    1.5 σ, peak refined by a parabola).
//!
//! Positions and scales are reported in pixels of the ORIGINAL image, pixel centres at integer
//! coordinates. The reported `σ` of a DoG layer is the geometric mean `σ_i √k` of the two
//! Gaussians it subtracts (`k = 2^(1/s)`): a Gaussian blob of standard deviation `b` peaks
//! exactly at the layer with `σ_i = b / √k`, so this `σ` is the blob's size, whereas Lowe's
//! and OpenCV's `σ_i` would be 11 % small for `s = 3`.
//!
//! # Speed
//!
//! The blurs are separable, one output row at a time (vertical pass into a padded row, then
//! horizontal pass), with inner loops of the form `acc += w · (a + b)` over whole rows that
//! the compiler vectorises; kernels are symmetric (one multiply per tap pair) and cut at 3σ.
//! Each octave is built as a pipeline of bands of rows ([`DogPyramid::rebuild`]): Gaussian
//! image `i` advances as far as image `i − 1` allows, and the 3×3×3 scan of a DoG layer
//! follows as soon as the Gaussian images it subtracts have the rows it needs, so every image
//! is read back from cache rather than memory. DoG images are never stored whole: the scan
//! keeps the last rows of each layer in a small ring, and the refinement subtracts the two
//! Gaussian samples it needs (the same subtraction, so the same values). Building with
//! AVX2/FMA (`-C target-cpu=x86-64-v3`) was measured at about 10 % faster only: the work is
//! bound by memory more than by arithmetic, so the baseline target is kept. The scan
//! screens blocks of 16 samples by their largest magnitude and tests the survivors branch-free,
//! the same layer first. Only the few hundred candidates left are refined one by one. All
//! buffers live in a [`Detector`] (one per rayon worker in [`detect_frames`]) and are reused
//! from frame to frame. The crate has no `unsafe`.
//!
//! Measured (`cargo bench -p larc-keypoints --bench keypoints`): see `benches/keypoints.rs`.

mod blur;
mod draw;
mod extrema;
mod frame;
mod image;
mod orientation;
mod params;
mod pyramid;

pub use draw::{DRAW_RADIUS_PER_SIGMA, draw};
pub use frame::{Detector, FrameKeypoints, detect, detect_frame, detect_frames};
pub use image::GrayF32;
pub use params::{MAX_MIN_WORKING_SIZE, MAX_REGIONS_PER_AXIS, Params};
pub use pyramid::{DogPyramid, MIN_OCTAVE_SIDE};

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can go wrong in the keypoints stage.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A parameter has an impossible value.
    #[error("keypoints parameter `{param}` = {value}: {problem}")]
    InvalidParams {
        param: &'static str,
        value: String,
        problem: String,
    },
    /// An image's pixel buffer does not match its size.
    #[error("{what}: image is {width}×{height} but has {found} samples, expected {expected}")]
    ImageSize {
        what: String,
        width: usize,
        height: usize,
        expected: usize,
        found: usize,
    },
    /// A frame's bytes do not decode to pixels.
    #[error("frame {traversal}/{frame_index} ({source_name}): pixels do not decode: {error}")]
    Decode {
        traversal: String,
        frame_index: u32,
        source_name: String,
        error: Box<larc_schemas::SchemaError>,
    },
    /// A frame needs more memory than the process's budget for frames in flight.
    #[error("{0}")]
    Budget(Box<larc_schemas::SchemaError>),
}

/// One DoG keypoint, in pixels of the original image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Keypoint {
    /// Sub-pixel column, pixel centres at integers.
    pub x: f32,
    /// Sub-pixel row, pixel centres at integers.
    pub y: f32,
    /// Scale σ in pixels of the original image (see the module docs for the convention).
    pub sigma: f32,
    /// Octave of the scale space (−1 for the upsampled octave).
    pub octave: i32,
    /// DoG layer within the octave, 1..=scales per octave.
    pub layer: i32,
    /// Interpolated DoG value at the extremum on a [0, 1] image; signed (positive = bright
    /// blob on dark), ranked by magnitude.
    pub response: f32,
    /// Dominant gradient orientation in radians, in [0, 2π), measured in image coordinates
    /// (x to the right, y down: π/2 points down the image).
    pub orientation: f32,
}
