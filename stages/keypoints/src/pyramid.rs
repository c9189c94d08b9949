//! The Gaussian scale space and its difference-of-Gaussians images (Lowe 2004 §3).

use crate::blur::{Kernel, blur_rows};
use crate::extrema::scan_row;
use crate::image::{GrayF32, decimate2, resize_area_into, resize_bilinear_into, upsample2_into};
use crate::{Params, Result};

/// Octaves stop before the shorter side would fall below this many pixels: smaller ones have
/// no interior left once the 5-pixel border every keypoint needs is taken off.
pub const MIN_OCTAVE_SIDE: usize = 16;

/// Keypoints closer than this to an octave's border are not searched (OpenCV's
/// `SIFT_IMG_BORDER`): their neighbourhoods would be mostly reflected pixels.
pub(crate) const BORDER: usize = 5;

/// One octave: `s + 3` Gaussian images, all `width` × `height`. DoG layer `i` is
/// `gauss[i + 1] − gauss[i]`; it is never stored whole (see [`DogRing`]).
#[derive(Clone, Debug, Default)]
pub(crate) struct Octave {
    pub(crate) width: usize,
    pub(crate) height: usize,
    pub(crate) gauss: Vec<Vec<f32>>,
}

impl Octave {
    /// DoG layer `layer` at (`row`, `col`), the same subtraction as the scan's.
    #[inline]
    pub(crate) fn dog_at(&self, layer: usize, row: usize, col: usize) -> Option<f32> {
        if col >= self.width {
            return None;
        }
        let i = row.checked_mul(self.width)?.checked_add(col)?;
        let lower = self.gauss.get(layer)?.get(i)?;
        let upper = self.gauss.get(layer + 1)?.get(i)?;
        Some(upper - lower)
    }
}

/// Recent rows of one DoG layer, computed from the Gaussian images when the scan needs them.
/// Storing whole DoG images would write (and later read) five more image-sized buffers per
/// octave through memory; the scan needs only the rows around the one it tests. A slot that
/// does not hold the requested row is recomputed, so the capacity affects speed only.
#[derive(Clone, Debug, Default)]
struct DogRing {
    width: usize,
    rows: Vec<f32>,
    /// The image row each slot holds, `usize::MAX` when empty.
    slot_row: Vec<usize>,
}

impl DogRing {
    fn reset(&mut self, width: usize, capacity: usize) {
        self.width = width;
        self.rows.resize(width * capacity, 0.0);
        self.slot_row.clear();
        self.slot_row.resize(capacity, usize::MAX);
    }

    /// Makes row `y` of `upper − lower` present.
    fn ensure(&mut self, y: usize, lower: &[f32], upper: &[f32]) {
        let cap = self.slot_row.len();
        let w = self.width;
        let slot = y % cap;
        if self.slot_row.get(slot) == Some(&y) {
            return;
        }
        let (Some(dst), Some(a), Some(b)) = (
            self.rows.get_mut(slot * w..(slot + 1) * w),
            upper.get(y * w..(y + 1) * w),
            lower.get(y * w..(y + 1) * w),
        ) else {
            return;
        };
        for ((d, &a), &b) in dst.iter_mut().zip(a).zip(b) {
            *d = a - b;
        }
        if let Some(r) = self.slot_row.get_mut(slot) {
            *r = y;
        }
    }

    /// Row `y`, which [`DogRing::ensure`] made present.
    fn row(&self, y: usize) -> &[f32] {
        let slot = y % self.slot_row.len().max(1);
        self.rows
            .get(slot * self.width..(slot + 1) * self.width)
            .unwrap_or(&[])
    }
}

/// A DoG scale space of one image, with everything needed to map its coordinates back to the
/// original image. Build it once with [`DogPyramid::build`], or keep one and
/// [`DogPyramid::rebuild`] it per image to reuse its buffers.
#[derive(Clone, Debug, Default)]
pub struct DogPyramid {
    pub(crate) octaves: Vec<Octave>,
    /// Octaves in use (`octaves` may hold spare buffers beyond them).
    pub(crate) count: usize,
    /// Octave number of `octaves[0]`: −1 with upsampling, else 0.
    pub(crate) first_octave: i32,
    pub(crate) scales: usize,
    pub(crate) sigma0: f64,
    /// Original image size, and the size the detector worked at (before any doubling).
    pub(crate) original: (usize, usize),
    pub(crate) working: (usize, usize),
    /// Samples that passed the 3×3×3 test during the build, in scan order.
    pub(crate) candidates: Vec<Candidate>,
    rings: Vec<DogRing>,
    work: GrayF32,
    upsampled: GrayF32,
    row: Vec<f32>,
}

/// A sample of a DoG layer that passed the 3×3×3 test.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Candidate {
    /// Index into the pyramid's octaves.
    pub(crate) octave: usize,
    pub(crate) layer: usize,
    pub(crate) row: usize,
    pub(crate) col: usize,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Mode {
    WithScan,
    ScaleSpaceOnly,
}

/// Rows produced per step of the streaming build: small enough that the rows every image of
/// the octave is working on stay in L2, large enough that the per-step bookkeeping is noise.
const BAND: usize = 16;

/// OpenCV's pre-threshold for the 3×3×3 test: half the contrast threshold on the raw sample;
/// the refinement can only raise |D| a little, so it runs on few samples.
fn scan_threshold(params: &Params) -> f32 {
    (0.5 * params.contrast_threshold / f64::from(params.scales_per_octave)) as f32
}

/// Produces the octave's Gaussian images 1..s+3 (and image 0 from `source` if given; else it
/// is already in place), band by band in a pipeline: image `i` advances as far as image
/// `i − 1` allows (its rows within the kernel radius must exist), and the 3×3×3 scan of DoG
/// layer `l` follows as soon as Gaussian `l + 2` has the rows it needs, taking the DoG rows it
/// reads into `rings`. Every image is read back while its fresh rows are still in cache,
/// instead of streaming whole images of the octave (several megabytes) through memory once
/// per step.
#[allow(clippy::too_many_arguments)]
fn stream_octave(
    oct: &mut Octave,
    octave: usize,
    source: Option<&[f32]>,
    first: &Kernel,
    increments: &[Kernel],
    mut scan: Option<(f32, &mut Vec<Candidate>)>,
    rings: &mut Vec<DogRing>,
    row: &mut Vec<f32>,
) {
    let (w, h) = (oct.width, oct.height);
    let n = oct.gauss.len();
    let s = n.saturating_sub(3);
    // done[i]: rows of Gaussian image i computed.
    let mut done = vec![0usize; n];
    if source.is_none() {
        done[0] = h;
    }
    // A DoG layer is read by the scans of three layers, whose fronts are apart by at most two
    // kernel radii, each scanning up to a band at a time.
    let widest = increments.iter().map(Kernel::radius).max().unwrap_or(0);
    let capacity = (BAND + 2 * widest + 4).min(h).max(3);
    rings.resize_with(s + 2, DogRing::default);
    for ring in rings.iter_mut() {
        ring.reset(w, capacity);
    }
    let mut scanned = vec![BORDER; s + 1];
    let scan_end = h.saturating_sub(BORDER);
    let mut band_end = 0;
    while band_end < h {
        band_end = (band_end + BAND).min(h);
        if let (Some(src), Some(g0)) = (source, oct.gauss.first_mut()) {
            blur_rows(src, g0, w, h, first, done[0]..band_end, row);
            done[0] = band_end;
        }
        for (i, kernel) in increments.iter().enumerate().map(|(i, k)| (i + 1, k)) {
            let limit = if done[i - 1] == h {
                band_end
            } else {
                done[i - 1].saturating_sub(kernel.radius()).min(band_end)
            };
            if limit <= done[i] {
                continue;
            }
            let (lower, upper) = oct.gauss.split_at_mut(i);
            let (Some(src), Some(dst)) = (lower.last(), upper.first_mut()) else {
                break;
            };
            blur_rows(src, dst, w, h, kernel, done[i]..limit, row);
            done[i] = limit;
        }
        let Some((threshold, candidates)) = scan.as_mut() else {
            continue;
        };
        for layer in 1..=s {
            // Row y of DoG layer l needs row y + 1 of DoG layer l + 1 = Gaussian l + 2.
            let ready = done[layer + 2];
            let limit = if ready == h {
                scan_end
            } else {
                ready.saturating_sub(1).min(scan_end)
            };
            let Some(three) = rings.get_mut(layer - 1..layer + 2) else {
                continue;
            };
            for y in scanned[layer]..limit {
                for (j, ring) in three.iter_mut().enumerate() {
                    let (Some(lower), Some(upper)) =
                        (oct.gauss.get(layer - 1 + j), oct.gauss.get(layer + j))
                    else {
                        continue;
                    };
                    for yy in y - 1..=y + 1 {
                        ring.ensure(yy, lower, upper);
                    }
                }
                let rows = [
                    three[0].row(y - 1),
                    three[0].row(y),
                    three[0].row(y + 1),
                    three[1].row(y - 1),
                    three[1].row(y),
                    three[1].row(y + 1),
                    three[2].row(y - 1),
                    three[2].row(y),
                    three[2].row(y + 1),
                ];
                scan_row(&rows, w, *threshold, |x| {
                    candidates.push(Candidate {
                        octave,
                        layer,
                        row: y,
                        col: x,
                    });
                });
            }
            scanned[layer] = scanned[layer].max(limit);
        }
    }
}

/// The working size for an image: the longest side brought down to
/// [`Params::working_size`] when above it (0 = never), or up to [`Params::min_working_size`]
/// when below it (0 = never); both sides scaled by the same factor, rounded.
pub(crate) fn working_dims(width: usize, height: usize, params: &Params) -> (usize, usize) {
    let longest = width.max(height);
    let (most, least) = (
        params.working_size as usize,
        params.min_working_size as usize,
    );
    let target = if most != 0 && longest > most {
        most
    } else if longest != 0 && longest < least {
        least
    } else {
        return (width, height);
    };
    let scale = target as f64 / longest as f64;
    // Neither side exceeds the longer of its own length and the target: the enlargement is
    // bounded by the validated `min_working_size`.
    let side = |n: usize| ((n as f64 * scale).round() as usize).clamp(1, n.max(target));
    (side(width), side(height))
}

impl DogPyramid {
    /// Builds the scale space of `image` (the ORIGINAL image: it is brought to the working
    /// size here).
    pub fn build(image: &GrayF32, params: &Params) -> Result<DogPyramid> {
        let mut p = DogPyramid::default();
        p.rebuild(image, params)?;
        Ok(p)
    }

    /// [`DogPyramid::build`] reusing this pyramid's buffers.
    pub fn rebuild(&mut self, image: &GrayF32, params: &Params) -> Result<()> {
        self.rebuild_mode(image, params, Mode::WithScan)
    }

    /// The Gaussian images only, without the DoG rows and the 3×3×3 scan that
    /// [`DogPyramid::rebuild`] does while they are produced: for benchmarking the split.
    /// [`DogPyramid::extrema`] then finds nothing.
    pub fn rebuild_scale_space(&mut self, image: &GrayF32, params: &Params) -> Result<()> {
        self.rebuild_mode(image, params, Mode::ScaleSpaceOnly)
    }

    fn rebuild_mode(&mut self, image: &GrayF32, params: &Params, mode: Mode) -> Result<()> {
        params.validate()?;
        image.check()?;
        let s = params.scales_per_octave as usize;
        self.scales = s;
        self.sigma0 = params.sigma0;
        self.original = (image.width, image.height);
        let (ww, wh) = working_dims(image.width, image.height, params);
        self.working = (ww, wh);
        let resized = (ww, wh) != (image.width, image.height);
        let enlarged = ww.max(wh) > image.width.max(image.height);
        let mut input_sigma = params.input_sigma;
        if enlarged {
            resize_bilinear_into(image, ww, wh, &mut self.work, &mut self.row);
            // The blur already in the image is enlarged with it, in working pixels. (A
            // downscale is left as before: its area average is the thesis' setting.)
            let (fx, fy) = self.scale_factors();
            input_sigma /= (fx * fy).sqrt();
        } else if resized {
            resize_area_into(image, ww, wh, &mut self.work, &mut self.row);
        }
        let base: &GrayF32 = if resized { &self.work } else { image };
        let base = if params.upsample {
            upsample2_into(base, &mut self.upsampled, &mut self.row);
            input_sigma *= 2.0;
            self.first_octave = -1;
            &self.upsampled
        } else {
            self.first_octave = 0;
            base
        };

        // Octave sizes, halving until the shorter side would drop below the minimum.
        let mut sizes = Vec::new();
        let (mut w, mut h) = (base.width, base.height);
        while w.min(h) >= MIN_OCTAVE_SIDE {
            sizes.push((w, h));
            (w, h) = (w / 2, h / 2);
        }
        self.count = sizes.len();
        if self.octaves.len() < self.count {
            self.octaves.resize_with(self.count, Octave::default);
        }
        if self.count == 0 {
            return Ok(());
        }

        // Blur increments: image i of an octave has σ0·k^i; it is made from image i − 1 by
        // the Gaussian that adds the missing variance.
        let k = 2f64.powf(1.0 / s as f64);
        let increments: Vec<Kernel> = (1..s + 3)
            .map(|i| {
                let prev = params.sigma0 * k.powi(i as i32 - 1);
                Kernel::gaussian(prev * (k * k - 1.0).sqrt())
            })
            .collect();
        // An enlarged image can already carry σ0 or more (σ_in · factor, which validation
        // cannot know in advance): it then gets no initial blur, and its first image is
        // blurrier than σ0, so keypoints of the finest layers are reported slightly too small.
        let first = if input_sigma >= params.sigma0 {
            Kernel::identity()
        } else {
            Kernel::gaussian(
                (params.sigma0 * params.sigma0 - input_sigma * input_sigma)
                    .max(0.01)
                    .sqrt(),
            )
        };

        let threshold = scan_threshold(params);
        self.candidates.clear();
        for (o, &(w, h)) in sizes.iter().enumerate() {
            let (done, rest) = self.octaves.split_at_mut(o);
            let Some(oct) = rest.first_mut() else {
                break;
            };
            oct.width = w;
            oct.height = h;
            oct.gauss.resize_with(s + 3, Vec::new);
            for g in oct.gauss.iter_mut() {
                g.resize(w * h, 0.0);
            }
            let source = match done.last() {
                None => Some(base.data.as_slice()),
                Some(prev) => {
                    if let Some((g0, src)) = oct.gauss.first_mut().zip(prev.gauss.get(s)) {
                        decimate2(src, prev.width, prev.height, g0);
                    }
                    None
                }
            };
            let scan = if mode == Mode::WithScan {
                Some((threshold, &mut self.candidates))
            } else {
                None
            };
            stream_octave(
                oct,
                o,
                source,
                &first,
                &increments,
                scan,
                &mut self.rings,
                &mut self.row,
            );
        }
        Ok(())
    }

    /// Number of octaves built; 0 when the image is too small for any keypoint.
    pub fn octaves(&self) -> usize {
        self.count
    }

    /// Size the detector worked at (after reduction or enlargement to the working size,
    /// before doubling).
    pub fn working_size(&self) -> (usize, usize) {
        self.working
    }

    /// Size of the original image.
    pub fn original_size(&self) -> (usize, usize) {
        self.original
    }

    /// Gaussian image `layer` (0..s+3) of octave `octave` (counting from the first one built),
    /// with its width and height.
    pub fn gaussian(&self, octave: usize, layer: usize) -> Option<(usize, usize, &[f32])> {
        let o = self.octaves.get(octave).filter(|_| octave < self.count)?;
        Some((o.width, o.height, o.gauss.get(layer)?.as_slice()))
    }

    /// DoG image `layer` (0..s+2) of octave `octave`, with its width and height, computed
    /// from the Gaussian images (the build does not store whole DoG images).
    pub fn dog(&self, octave: usize, layer: usize) -> Option<(usize, usize, Vec<f32>)> {
        let o = self.octaves.get(octave).filter(|_| octave < self.count)?;
        let (lower, upper) = (o.gauss.get(layer)?, o.gauss.get(layer + 1)?);
        Some((
            o.width,
            o.height,
            upper.iter().zip(lower).map(|(a, b)| a - b).collect(),
        ))
    }

    /// Octave-pixel coordinates (octave index into `octaves`) to original-image pixels.
    pub(crate) fn to_original(&self, octave: usize, x: f64, y: f64) -> (f64, f64) {
        let step = 2f64.powi(octave as i32 + self.first_octave);
        let (xw, yw) = (x * step, y * step);
        let (fx, fy) = self.scale_factors();
        ((xw + 0.5) * fx - 0.5, (yw + 0.5) * fy - 0.5)
    }

    /// Original pixels per working pixel, per axis: below 1 for an enlarged image. With
    /// [`DogPyramid::to_original`] this is the inverse of the resampling's pixel-centre map
    /// (working `i` ↔ original `(i + 0.5) · f − 0.5`), for the area downscale and the bilinear
    /// enlargement alike.
    pub(crate) fn scale_factors(&self) -> (f64, f64) {
        let (w, h) = self.working;
        (
            self.original.0 as f64 / w.max(1) as f64,
            self.original.1 as f64 / h.max(1) as f64,
        )
    }

    /// σ in pixels of octave `octave` (index) to pixels of the original image.
    pub(crate) fn sigma_to_original(&self, octave: usize, sigma: f64) -> f64 {
        let (fx, fy) = self.scale_factors();
        sigma * 2f64.powi(octave as i32 + self.first_octave) * (fx * fy).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_streaming_build_equals_whole_image_blurs_and_scans() {
        // Odd sizes, so bands end mid-image and octaves halve with remainders.
        let (w, h) = (93, 71);
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let data: Vec<f32> = (0..w * h)
            .map(|i| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                0.5 + 0.3 * ((i % w) as f32 * 0.3).sin() + 0.2 * (state >> 40) as f32 / 16_777_216.0
            })
            .collect();
        let img = GrayF32::from_vec(w, h, data).unwrap();
        let params = Params::default();
        let p = DogPyramid::build(&img, &params).unwrap();
        assert_eq!(p.octaves(), 3);
        let s = 3;
        let k = 2f64.powf(1.0 / 3.0);
        let mut row = Vec::new();
        let mut base = img.data.clone();
        let mut candidates = Vec::new();
        for o in 0..p.octaves() {
            let oct = &p.octaves[o];
            let (w, h) = (oct.width, oct.height);
            let mut g = vec![vec![0.0f32; w * h]; s + 3];
            if o == 0 {
                let first = Kernel::gaussian((1.6f64 * 1.6 - 0.25).sqrt());
                crate::blur::blur(&base, &mut g[0], w, h, &first, &mut row);
            } else {
                g[0] = base.clone();
            }
            for i in 1..s + 3 {
                let prev = 1.6 * k.powi(i as i32 - 1);
                let kernel = Kernel::gaussian(prev * (k * k - 1.0).sqrt());
                let (a, b) = g.split_at_mut(i);
                crate::blur::blur(&a[i - 1], &mut b[0], w, h, &kernel, &mut row);
            }
            for (i, (a, b)) in g.iter().zip(&oct.gauss).enumerate() {
                assert_eq!(a, b, "octave {o} Gaussian {i}");
            }
            let dog: Vec<Vec<f32>> = (0..s + 2)
                .map(|i| g[i + 1].iter().zip(&g[i]).map(|(a, b)| a - b).collect())
                .collect();
            for (i, d) in dog.iter().enumerate() {
                assert_eq!(
                    Some(d),
                    p.dog(o, i).map(|d| d.2).as_ref(),
                    "octave {o} DoG {i}"
                );
            }
            for layer in 1..=s {
                for y in BORDER..h - BORDER {
                    let t = scan_threshold(&params);
                    let rows: [&[f32]; 9] = std::array::from_fn(|j| {
                        let (l, dy) = (layer - 1 + j / 3, j % 3);
                        &dog[l][(y + dy - 1) * w..(y + dy) * w]
                    });
                    scan_row(&rows, w, t, |x| candidates.push((o, layer, y, x)));
                }
            }
            let mut next = Vec::new();
            decimate2(&g[s], w, h, &mut next);
            base = next;
        }
        let mut got: Vec<_> = p
            .candidates
            .iter()
            .map(|c| (c.octave, c.layer, c.row, c.col))
            .collect();
        got.sort_unstable();
        candidates.sort_unstable();
        assert_eq!(got, candidates);
        assert!(!candidates.is_empty());
    }

    fn sizes(working_size: u32, min_working_size: u32) -> Params {
        Params {
            working_size,
            min_working_size,
            ..Params::default()
        }
    }

    #[test]
    fn working_size_shrinks_and_only_min_working_size_enlarges() {
        assert_eq!(working_dims(960, 540, &sizes(640, 0)), (640, 360));
        assert_eq!(working_dims(540, 960, &sizes(640, 0)), (360, 640));
        assert_eq!(working_dims(320, 240, &sizes(640, 0)), (320, 240));
        assert_eq!(working_dims(960, 540, &sizes(0, 0)), (960, 540));
        // Enlarged to the minimum: 160×120 × 2, 64×32 × 5; 15×7 × 320/15 = 21.33 (149.3 → 149).
        assert_eq!(working_dims(160, 120, &sizes(640, 320)), (320, 240));
        assert_eq!(working_dims(64, 32, &sizes(0, 320)), (320, 160));
        assert_eq!(working_dims(7, 15, &sizes(640, 320)), (149, 320));
        // Between the two bounds, or at one, the image is kept; above, shrunk as before.
        assert_eq!(working_dims(400, 300, &sizes(640, 320)), (400, 300));
        assert_eq!(working_dims(320, 200, &sizes(640, 320)), (320, 200));
        assert_eq!(working_dims(960, 540, &sizes(640, 320)), (640, 360));
        assert_eq!(working_dims(0, 0, &sizes(640, 320)), (0, 0));
    }

    #[test]
    fn an_enlarged_image_maps_back_to_original_pixels() {
        // 40×30 enlarged to 160×120: factor 4 each way, original = (working + 0.5) / 4 − 0.5.
        let img = GrayF32::new(40, 30);
        let p = DogPyramid::build(&img, &sizes(640, 160)).unwrap();
        assert_eq!(p.working_size(), (160, 120));
        assert_eq!(p.scale_factors(), (0.25, 0.25));
        assert_eq!(p.to_original(0, 1.5, 117.5), (0.0, 29.0));
        assert_eq!(p.to_original(0, 79.5, 59.5), (19.5, 14.5));
        // Octave 1 is half the working resolution: its pixel 2 is working pixel 4.
        assert_eq!(p.to_original(1, 2.0, 2.0), (0.625, 0.625));
        assert_eq!(p.sigma_to_original(0, 1.6), 0.4);
        assert_eq!(p.sigma_to_original(1, 1.6), 0.8);
    }

    #[test]
    fn octaves_halve_until_sixteen_pixels() {
        let img = GrayF32::new(640, 480);
        let p = DogPyramid::build(&img, &Params::default()).unwrap();
        // 480, 240, 120, 60, 30 rows; 15 would be below the minimum.
        assert_eq!(p.octaves(), 5);
        assert_eq!(p.gaussian(4, 0).map(|g| (g.0, g.1)), Some((40, 30)));
        assert!(p.gaussian(5, 0).is_none());
        let tiny = DogPyramid::build(&GrayF32::new(40, 15), &Params::default()).unwrap();
        assert_eq!(tiny.octaves(), 0);
        let up = DogPyramid::build(
            &GrayF32::new(40, 15),
            &Params {
                upsample: true,
                ..Params::default()
            },
        )
        .unwrap();
        assert_eq!(up.octaves(), 1);
        assert_eq!(up.to_original(0, 10.0, 4.0), (5.0, 2.0));
    }

    #[test]
    fn blur_of_the_scale_space_matches_its_sigma() {
        // A unit impulse blurred to σ0·k^i has variance (σ0·k^i)² − σ_in² added: measure it.
        let (w, h) = (64, 64);
        let mut img = GrayF32::new(w, h);
        img.data[32 * w + 32] = 1.0;
        let params = Params::default();
        let p = DogPyramid::build(&img, &params).unwrap();
        let k = 2f64.powf(1.0 / 3.0);
        for layer in 0..6 {
            let (_, _, g) = p.gaussian(0, layer).unwrap();
            let var: f64 = (0..w)
                .map(|x| f64::from(g[32 * w + x]) * ((x as f64) - 32.0).powi(2))
                .sum::<f64>()
                / (0..w).map(|x| f64::from(g[32 * w + x])).sum::<f64>();
            let expected = (1.6 * k.powi(layer as i32)).powi(2) - 0.25;
            assert!(
                (var - expected).abs() / expected < 0.01,
                "layer {layer}: variance {var} vs {expected}"
            );
        }
    }
}
