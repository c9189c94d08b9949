//! Helpers shared by the integration tests.
#![allow(dead_code, clippy::unwrap_used, clippy::panic)]

use larc_keypoints::Keypoint;
use larc_schemas::pixels::{GrayImage, PixelFormat, decode_gray};

/// The shared Gardens Point Walking folder.
pub const GARDENS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../../shared/datasets/gardens_point_walking"
);

pub fn jpeg_bytes(traversal: &str, index: u32) -> Vec<u8> {
    let path = format!("{GARDENS}/{traversal}/Image{index:03}.jpg");
    std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

pub fn gray_frame(traversal: &str, index: u32) -> GrayImage {
    decode_gray(PixelFormat::Jpeg, 0, 0, &jpeg_bytes(traversal, index)).unwrap()
}

/// SplitMix64: a tiny seeded generator for synthetic scenes.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A scene of Gaussian blobs, `(x, y, sigma, amplitude)` in scene units.
pub fn random_blobs(rng: &mut Rng, n: usize, w: f64, h: f64) -> Vec<(f64, f64, f64, f64)> {
    (0..n)
        .map(|_| {
            let sigma = rng.uniform(2.0, 9.0);
            let amp = rng.uniform(0.15, 0.4)
                * if rng.next_u64().is_multiple_of(2) {
                    1.0
                } else {
                    -1.0
                };
            (rng.uniform(0.0, w), rng.uniform(0.0, h), sigma, amp)
        })
        .collect()
}

/// Renders blobs at `scale` pixels per scene unit, pixel centres at integers: pixel `u` sits at
/// scene position `(u + 0.5) / scale − 0.5`, so the scene's pixel grid is the scale-1 image's.
pub fn render(blobs: &[(f64, f64, f64, f64)], w: usize, h: usize, scale: f64) -> GrayImage {
    let mut v = vec![0.5f64; w * h];
    for &(bx, by, s, a) in blobs {
        let (cx, cy, sp) = (
            (bx + 0.5) * scale - 0.5,
            (by + 0.5) * scale - 0.5,
            s * scale,
        );
        let r = (4.0 * sp).ceil() as i64;
        for y in (cy as i64 - r).max(0)..=(cy as i64 + r).min(h as i64 - 1) {
            for x in (cx as i64 - r).max(0)..=(cx as i64 + r).min(w as i64 - 1) {
                let d2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
                v[y as usize * w + x as usize] += a * (-d2 / (2.0 * sp * sp)).exp();
            }
        }
    }
    GrayImage {
        width: w as u32,
        height: h as u32,
        pixels: v
            .iter()
            .map(|&p| (p.clamp(0.0, 1.0) * 255.0).round() as u8)
            .collect(),
    }
}

/// The image turned 90° clockwise: pixel (x, y) goes to (h − 1 − y, x).
pub fn rotate90(img: &GrayImage) -> GrayImage {
    let (w, h) = (img.width as usize, img.height as usize);
    let mut out = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            out[x * h + (h - 1 - y)] = img.pixels[y * w + x];
        }
    }
    GrayImage {
        width: h as u32,
        height: w as u32,
        pixels: out,
    }
}

/// One scale step for s = 3: σ within a factor 2^(1/3).
pub const SCALE_STEP: f32 = 1.259_921;

/// Fraction of `a` (mapped into `b`'s frame by `map`) that have a keypoint of `b` within
/// `max_dist` pixels (measured in `b`'s frame) whose σ is within one scale step.
pub fn repeatability(
    a: &[Keypoint],
    b: &[Keypoint],
    map: impl Fn(&Keypoint) -> (f32, f32, f32),
    max_dist: f32,
) -> f64 {
    if a.is_empty() {
        return 0.0;
    }
    let hits = a
        .iter()
        .filter(|k| {
            let (x, y, s) = map(k);
            b.iter().any(|q| {
                let d = ((q.x - x).powi(2) + (q.y - y).powi(2)).sqrt();
                let ratio = q.sigma / s;
                d <= max_dist && (1.0 / SCALE_STEP..=SCALE_STEP).contains(&ratio)
            })
        })
        .count();
    hits as f64 / a.len() as f64
}
