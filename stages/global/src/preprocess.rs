//! The two image operations the descriptors start from: a resize to the working size and
//! global histogram equalisation.
//!
//! **Resize.** Separable, in `f32`, rounded to `u8` once at the end. The pass that leaves the
//! smaller intermediate runs first: for a camera frame shrunk to 128 × 64 that is the vertical
//! one, over whole source rows, so the work left for the horizontal pass (whose taps gather) is
//! only the output rows; for a very wide strip it is the horizontal one, so the buffer never
//! exceeds the larger of source and output (the two orders commute: they differ only in float
//! rounding, and the order is a function of the sizes alone).
//!
//! Each axis on its own: when it shrinks (source ≥ destination), output sample `o` is the
//! average of the source interval `[o·s, (o + 1)·s)`, `s = src / dst`, each source pixel
//! weighted by the fraction of it the interval covers (an exact box filter, the right low-pass
//! before decimation, as OpenCV's `INTER_AREA`); when it grows, output `o` is
//! the linear interpolation at source position `(o + 0.5)·s − 0.5` (half-pixel centres,
//! clamped to the first and last pixel, as OpenCV's `INTER_LINEAR`). The aspect ratio is not
//! kept: whole-image descriptors compare frames of the same camera, and a fixed grid makes
//! every frame's descriptor the same length whatever the camera's size.
//!
//! **Equalisation.** OpenCV's `equalizeHist` exactly (ties of the rounding to even, as its
//! `saturate_cast` does), so that the research prototype's numbers carry over.

use larc_schemas::pixels::GrayImage;

use crate::{Error, Result};

/// Most pixels a resize may produce (the working sizes are far smaller; this keeps a typo in a
/// size from asking for gigabytes).
pub const MAX_RESIZE_PIXELS: usize = 1 << 24;

/// Checks that an image has pixels and that its buffer matches its size.
pub(crate) fn check_image(image: &GrayImage) -> Result<()> {
    let expected = image.width as usize * image.height as usize;
    if expected == 0 || image.pixels.len() != expected {
        return Err(Error::ImageSize {
            width: image.width,
            height: image.height,
            expected,
            found: image.pixels.len(),
        });
    }
    Ok(())
}

/// The source taps of every output sample of one axis, flattened: output `o` reads
/// `weights[offsets[o]..offsets[o + 1]]` from source index `start[o]` on.
#[derive(Clone, Debug, Default, PartialEq)]
struct Taps {
    src: usize,
    dst: usize,
    start: Vec<usize>,
    offsets: Vec<usize>,
    weights: Vec<f32>,
}

impl Taps {
    fn new(src: usize, dst: usize) -> Taps {
        let s = src as f64 / dst as f64;
        let mut taps = Taps {
            src,
            dst,
            start: Vec::with_capacity(dst),
            offsets: Vec::with_capacity(dst + 1),
            weights: Vec::new(),
        };
        taps.offsets.push(0);
        for o in 0..dst {
            if s >= 1.0 {
                let (a, b) = (o as f64 * s, (o as f64 + 1.0) * s);
                let i0 = a.floor() as usize;
                let i1 = (b.ceil() as usize).min(src);
                taps.start.push(i0);
                for i in i0..i1 {
                    let covered = b.min(i as f64 + 1.0) - a.max(i as f64);
                    taps.weights.push((covered / s) as f32);
                }
            } else {
                let x = ((o as f64 + 0.5) * s - 0.5).clamp(0.0, (src - 1) as f64);
                let i0 = (x.floor() as usize).min(src - 1);
                taps.start.push(i0);
                if i0 + 1 < src {
                    let f = (x - i0 as f64) as f32;
                    taps.weights.extend([1.0 - f, f]);
                } else {
                    taps.weights.push(1.0);
                }
            }
            taps.offsets.push(taps.weights.len());
        }
        taps
    }

    fn get(&self, o: usize) -> (usize, &[f32]) {
        (
            self.start[o],
            &self.weights[self.offsets[o]..self.offsets[o + 1]],
        )
    }
}

/// A reusable resize to one working size: the taps of the last source size and the
/// intermediate rows are kept, so resizing frames of one camera allocates nothing after the
/// first. The intermediate holds `min(dst_h · src_w, src_h · dst_w)` values, never more than
/// the larger of the source and the output.
#[derive(Clone, Debug, Default)]
pub struct Resizer {
    x: Taps,
    y: Taps,
    rows: Vec<f32>,
    acc: Vec<f32>,
}

impl Resizer {
    /// An empty resizer; the taps are made at the first call.
    pub fn new() -> Resizer {
        Resizer::default()
    }

    /// Resizes `image` to `width` × `height` into `out` (resized to fit).
    ///
    /// Fails on an image whose buffer does not match its size or that has no pixels, and on a
    /// zero target size.
    pub fn resize(
        &mut self,
        image: &GrayImage,
        width: usize,
        height: usize,
        out: &mut Vec<u8>,
    ) -> Result<()> {
        check_image(image)?;
        if width == 0 || height == 0 || width.saturating_mul(height) > MAX_RESIZE_PIXELS {
            return Err(crate::invalid(
                "resize",
                format!("{width}×{height}"),
                format!("the target size must have 1 to {MAX_RESIZE_PIXELS} pixels"),
            ));
        }
        let (sw, sh) = (image.width as usize, image.height as usize);
        if (self.x.src, self.x.dst) != (sw, width) {
            self.x = Taps::new(sw, width);
        }
        if (self.y.src, self.y.dst) != (sh, height) {
            self.y = Taps::new(sh, height);
        }
        // The pass that leaves the smaller intermediate goes first: the buffer is then at most
        // the larger of the source and the output, whatever the aspect ratios.
        out.clear();
        out.resize(width * height, 0);
        if height.saturating_mul(sw) <= sh.saturating_mul(width) {
            self.vertical_first(image, out);
        } else {
            self.horizontal_first(image, out);
        }
        Ok(())
    }
}

impl Resizer {
    /// Vertical pass over whole source rows (the inner loop runs along a row and vectorises),
    /// then the horizontal one on the output rows left.
    fn vertical_first(&mut self, image: &GrayImage, out: &mut [u8]) {
        let (sw, width) = (self.x.src, self.x.dst);
        self.rows.clear();
        self.rows.resize(self.y.dst * sw, 0.0);
        for (o, acc) in self.rows.chunks_exact_mut(sw).enumerate() {
            let (i0, w) = self.y.get(o);
            for (k, &wk) in w.iter().enumerate() {
                let src = &image.pixels[(i0 + k) * sw..(i0 + k + 1) * sw];
                for (a, &p) in acc.iter_mut().zip(src) {
                    *a += wk * f32::from(p);
                }
            }
        }
        for (src_row, dst_row) in self.rows.chunks_exact(sw).zip(out.chunks_exact_mut(width)) {
            for (o, d) in dst_row.iter_mut().enumerate() {
                let (i0, w) = self.x.get(o);
                let a: f32 = w
                    .iter()
                    .zip(&src_row[i0..i0 + w.len()])
                    .map(|(w, p)| w * p)
                    .sum();
                *d = to_u8(a);
            }
        }
    }

    /// Horizontal pass over every source row first (a very wide source), then the vertical
    /// one, output row by output row.
    fn horizontal_first(&mut self, image: &GrayImage, out: &mut [u8]) {
        let (sw, width) = (self.x.src, self.x.dst);
        self.rows.clear();
        self.rows.resize(self.y.src * width, 0.0);
        for (src_row, acc) in image
            .pixels
            .chunks_exact(sw)
            .zip(self.rows.chunks_exact_mut(width))
        {
            for (o, a) in acc.iter_mut().enumerate() {
                let (i0, w) = self.x.get(o);
                *a = w
                    .iter()
                    .zip(&src_row[i0..i0 + w.len()])
                    .map(|(w, &p)| w * f32::from(p))
                    .sum();
            }
        }
        let acc = &mut self.acc;
        acc.clear();
        acc.resize(width, 0.0);
        for (o, dst_row) in out.chunks_exact_mut(width).enumerate() {
            let (i0, w) = self.y.get(o);
            acc.fill(0.0);
            for (k, &wk) in w.iter().enumerate() {
                let src = &self.rows[(i0 + k) * width..(i0 + k + 1) * width];
                for (a, &p) in acc.iter_mut().zip(src) {
                    *a += wk * p;
                }
            }
            for (d, &a) in dst_row.iter_mut().zip(acc.iter()) {
                *d = to_u8(a);
            }
        }
    }
}

/// Rounds a resampled value to the nearest level.
fn to_u8(a: f32) -> u8 {
    (a + 0.5).clamp(0.0, 255.0) as u8
}

/// `image` resized to `width` × `height` (see the module docs), rows packed.
pub fn resize(image: &GrayImage, width: usize, height: usize) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    Resizer::new().resize(image, width, height, &mut out)?;
    Ok(out)
}

/// The lookup table of global histogram equalisation for `pixels`, as OpenCV's
/// `equalizeHist`: with `first` the lowest level present and `h` the histogram,
/// `lut[first] = 0` and `lut[v] = round(255 · Σ_{first < u ≤ v} h[u] / (n − h[first]))`,
/// rounded half to even; an image of one level is left as it is.
pub fn equalisation_lut(pixels: &[u8]) -> [u8; 256] {
    let mut hist = [0u32; 256];
    for &p in pixels {
        hist[usize::from(p)] += 1;
    }
    let mut lut = [0u8; 256];
    let Some(first) = hist.iter().position(|&c| c > 0) else {
        return lut;
    };
    let total = pixels.len() as u64;
    if u64::from(hist[first]) == total {
        for (v, l) in lut.iter_mut().enumerate() {
            *l = v as u8;
        }
        return lut;
    }
    // OpenCV computes the scale and the product in single precision; so does this.
    let scale = 255.0f32 / (total - u64::from(hist[first])) as f32;
    let mut sum = 0u64;
    for v in first + 1..256 {
        sum += u64::from(hist[v]);
        lut[v] = (sum as f32 * scale).round_ties_even().clamp(0.0, 255.0) as u8;
    }
    lut
}

/// Equalises `pixels` in place (see [`equalisation_lut`]).
pub fn equalise_histogram(pixels: &mut [u8]) {
    let lut = equalisation_lut(pixels);
    for p in pixels {
        *p = lut[usize::from(*p)];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grey(width: u32, height: u32, pixels: Vec<u8>) -> GrayImage {
        GrayImage {
            width,
            height,
            pixels,
        }
    }

    #[test]
    fn area_shrink_averages_and_linear_growth_interpolates() {
        // OpenCV gives [[25, 45]] and [[0, 25, 75, 100]] for these (checked with cv2.resize).
        let img = grey(4, 2, vec![0, 10, 20, 30, 40, 50, 60, 70]);
        assert_eq!(resize(&img, 2, 1).unwrap(), vec![25, 45]);
        let img = grey(2, 1, vec![0, 100]);
        assert_eq!(resize(&img, 4, 1).unwrap(), vec![0, 25, 75, 100]);
        // A fractional shrink: 3 → 2, each output covers 1.5 source pixels.
        let img = grey(3, 1, vec![0, 90, 180]);
        assert_eq!(resize(&img, 2, 1).unwrap(), vec![30, 150]);
        // Same size is the identity.
        let img = grey(3, 2, vec![1, 2, 3, 4, 5, 6]);
        assert_eq!(resize(&img, 3, 2).unwrap(), img.pixels);
        // Growing a constant stays constant, up to the last pixel.
        let img = grey(3, 2, vec![77; 6]);
        assert_eq!(resize(&img, 8, 5).unwrap(), vec![77; 40]);
        // Mixed: grow across, shrink down.
        let img = grey(2, 2, vec![0, 100, 200, 100]);
        assert_eq!(resize(&img, 4, 1).unwrap(), vec![100, 100, 100, 100]);
    }

    #[test]
    fn both_pass_orders_agree_and_wide_strips_take_the_small_one() {
        // 300 × 7 → 20 × 11: shrink across, grow down; each order within one level of the other.
        let pixels: Vec<u8> = (0..300 * 7).map(|i| ((i * 37) % 251) as u8).collect();
        let img = grey(300, 7, pixels);
        let mut r = Resizer::new();
        let mut a = Vec::new();
        r.resize(&img, 20, 11, &mut a).unwrap();
        let (mut v, mut h) = (vec![0u8; 220], vec![0u8; 220]);
        r.vertical_first(&img, &mut v);
        r.horizontal_first(&img, &mut h);
        assert!(
            v.iter().zip(&h).all(|(x, y)| x.abs_diff(*y) <= 1),
            "{v:?}\n{h:?}"
        );
        // Horizontal first leaves 7 · 20 values, vertical first 11 · 300: the resize took the
        // horizontal pass first.
        assert_eq!(a, h);
        // A strip of 10⁶ × 1 pixels keeps an intermediate of one output row.
        let strip = grey(1_000_000, 1, vec![100; 1_000_000]);
        assert_eq!(resize(&strip, 128, 64).unwrap(), vec![100; 128 * 64]);
        let mut r = Resizer::new();
        r.resize(&strip, 128, 64, &mut a).unwrap();
        assert_eq!(r.rows.len(), 128);
    }

    #[test]
    fn resize_rejects_bad_images() {
        assert!(matches!(
            resize(&grey(3, 2, vec![0; 5]), 2, 2),
            Err(Error::ImageSize { found: 5, .. })
        ));
        assert!(resize(&grey(0, 0, vec![]), 2, 2).is_err());
        assert!(resize(&grey(1, 1, vec![0]), 0, 2).is_err());
    }

    #[test]
    fn equalisation_matches_opencv_on_a_known_histogram() {
        // cv2.equalizeHist gives [0, 0, 42, 170, 170, 170, 212, 255]: 255/6 · {1, 4, 5, 6},
        // with 42.5 and 212.5 rounded to even.
        let mut p = vec![10, 10, 20, 30, 30, 30, 40, 50];
        equalise_histogram(&mut p);
        assert_eq!(p, vec![0, 0, 42, 170, 170, 170, 212, 255]);
        let mut two = vec![0, 0, 255, 255, 0, 0, 255, 255];
        equalise_histogram(&mut two);
        assert_eq!(two, vec![0, 0, 255, 255, 0, 0, 255, 255]);
        let mut flat = vec![7; 4];
        equalise_histogram(&mut flat);
        assert_eq!(flat, vec![7; 4]);
        equalise_histogram(&mut []);
    }
}
