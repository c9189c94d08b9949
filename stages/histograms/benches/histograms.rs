//! Histogram speed on real frames: the histograms stage's share of the front-end budget.
//!
//! Loads 20 Gardens Point `day_left` and 10 `night_right` frames (every 10th and 20th),
//! centre-crops them to 4:3 and resizes them to 640×480 RGB, gives each 20 keypoints at
//! seeded random positions with σ log-spaced from 1.6 to 40 px (a spread at least as coarse as
//! the DoG detector's strongest 20, so the estimate errs on the slow side), and reports:
//!
//! - the median (and best) ms per frame of [`describe`] on one thread (pixels already decoded);
//! - the same with all 20 keypoints at σ = 1.6, 5, 13 and 40, showing that the pyramid keeps
//!   the cost per keypoint bounded whatever the scale;
//! - the fixed cost per frame (luma, pyramid, grey test), from one keypoint;
//! - throughput over frames in rayon pools of 1 and 2 threads;
//! - the same frames at their own size (960×540 day, 640×360 night), as the stage sees them;
//! - as a reference measured in the same run, decoding the same frames as 640×480 JPEG
//!   (`pixels::decode_rgb`), alternating with the histograms in each repeat, and the ratio.
//!
//! A plain `harness = false` main rather than divan, as in the keypoints bench: the ratios
//! need the measured numbers in hand. Run: `cargo bench -p larc-histograms --bench histograms`.

#![allow(clippy::print_stdout, clippy::unwrap_used, clippy::expect_used)]

use std::time::Instant;

use image::ImageEncoder;
use larc_histograms::{Params, describe};
use larc_schemas::keypoints::KeypointRow;
use larc_schemas::pixels::{PixelFormat, RgbImage, decode_rgb};
use rayon::prelude::*;

const GARDENS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../../shared/datasets/gardens_point_walking"
);
const REPEATS: usize = 15;
const KEYPOINTS: usize = 20;

/// Median and best of repeated measurements. On a machine shared with other work the best
/// is the closer estimate of the uncontended cost; both are printed.
#[derive(Clone, Copy)]
struct Timing {
    median: f64,
    best: f64,
}

impl std::fmt::Display for Timing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:.3} ms/frame median (best {:.3})",
            self.median, self.best
        )
    }
}

fn timing(mut v: Vec<f64>) -> Timing {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let median = if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    };
    Timing { median, best: v[0] }
}

fn ms(start: Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}

/// A frame, centre-cropped to 4:3 and resized to 640×480; with its 640×480 JPEG encoding.
fn load(traversal: &str, index: u32) -> (RgbImage, Vec<u8>) {
    let path = format!("{GARDENS}/{traversal}/Image{index:03}.jpg");
    let img = image::open(&path).unwrap().into_rgb8();
    let (w, h) = img.dimensions();
    let cw = (h * 4 / 3).min(w);
    let crop = image::imageops::crop_imm(&img, (w - cw) / 2, 0, cw, h).to_image();
    let small = image::imageops::resize(&crop, 640, 480, image::imageops::FilterType::Triangle);
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
        .write_image(small.as_raw(), 640, 480, image::ExtendedColorType::Rgb8)
        .unwrap();
    (
        RgbImage {
            width: 640,
            height: 480,
            pixels: small.into_raw(),
        },
        jpeg,
    )
}

/// SplitMix64, for keypoint positions.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn keypoints(frame: u32, sigma: impl Fn(usize) -> f32) -> Vec<KeypointRow> {
    let mut rng = Rng(u64::from(frame) * 7919 + 1);
    (0..KEYPOINTS)
        .map(|k| KeypointRow {
            traversal: "bench".into(),
            frame_index: frame,
            keypoint: k as u32,
            x: rng.next() * 639.0,
            y: rng.next() * 479.0,
            sigma: sigma(k),
            octave: 0,
            layer: 1,
            response: 0.0,
            orientation: rng.next() * std::f32::consts::TAU,
        })
        .collect()
}

fn spread(k: usize) -> f32 {
    1.6 * 25f32.powf(k as f32 / (KEYPOINTS - 1) as f32)
}

/// Median over repeats of the mean ms per frame of `describe` on one thread.
fn time_describe(images: &[RgbImage], kps: &[Vec<KeypointRow>], params: &Params) -> Timing {
    for (img, k) in images.iter().zip(kps) {
        std::hint::black_box(describe(img, k, params).unwrap());
    }
    let runs = (0..REPEATS)
        .map(|_| {
            let t = Instant::now();
            for (img, k) in images.iter().zip(kps) {
                std::hint::black_box(describe(img, k, params).unwrap());
            }
            ms(t) / images.len() as f64
        })
        .collect();
    timing(runs)
}

fn main() {
    let mut images = Vec::new();
    let mut jpegs = Vec::new();
    for i in 0..20 {
        let (img, jpeg) = load("day_left", i * 10);
        images.push(img);
        jpegs.push(jpeg);
    }
    for i in 0..10 {
        let (img, jpeg) = load("night_right", i * 20);
        images.push(img);
        jpegs.push(jpeg);
    }
    let n = images.len();
    let params = Params::default();
    let spread_kps: Vec<Vec<KeypointRow>> = (0..n as u32).map(|f| keypoints(f, spread)).collect();

    let larc_ms = time_describe(&images, &spread_kps, &params);
    println!(
        "larc histograms, 640×480 RGB, {n} frames × {REPEATS}, {KEYPOINTS} keypoints (σ 1.6–40), \
         1 thread: {larc_ms}"
    );
    let rel = Params {
        relative_orientation: true,
        ..Params::default()
    };
    println!(
        "  relative_orientation = true: {}",
        time_describe(&images, &spread_kps, &rel)
    );
    for sigma in [1.6f32, 5.0, 13.0, 40.0] {
        let kps: Vec<Vec<KeypointRow>> = (0..n as u32).map(|f| keypoints(f, |_| sigma)).collect();
        println!(
            "  all {KEYPOINTS} at σ = {sigma:>4}: {}",
            time_describe(&images, &kps, &params)
        );
    }
    let one: Vec<Vec<KeypointRow>> = (0..n as u32)
        .map(|f| keypoints(f, |_| 40.0)[..1].to_vec())
        .collect();
    let fixed = time_describe(&images, &one, &params);
    println!("  one keypoint (σ = 40, all pyramid levels): {fixed}");

    let mut per_threads = Vec::new();
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let runs: Vec<f64> = (0..REPEATS)
            .map(|_| {
                let t = Instant::now();
                let out: Vec<_> = pool.install(|| {
                    images
                        .par_iter()
                        .zip(spread_kps.par_iter())
                        .map(|(img, k)| describe(img, k, &params).unwrap())
                        .collect()
                });
                std::hint::black_box(out);
                ms(t) / n as f64
            })
            .collect();
        let t = timing(runs);
        per_threads.push(t);
        println!(
            "describe over frames, {threads} thread(s): {t}, {:.0} frames/s (best {:.0})",
            1e3 / t.median,
            1e3 / t.best
        );
    }
    if let [one, two] = per_threads[..] {
        println!(
            "  speed-up 1 → 2 threads: {:.2}× median, {:.2}× best",
            one.median / two.median,
            one.best / two.best
        );
    }

    // At the frames' own size, as `larc histograms` sees them (960×540 day, 640×360 night).
    let native: Vec<RgbImage> = [("day_left", 20u32), ("night_right", 10)]
        .iter()
        .flat_map(|&(t, count)| (0..count).map(move |i| (t, i * 200 / count)))
        .map(|(t, i)| {
            let path = format!("{GARDENS}/{t}/Image{i:03}.jpg");
            decode_rgb(PixelFormat::Jpeg, 0, 0, &std::fs::read(path).unwrap()).unwrap()
        })
        .collect();
    let native_kps: Vec<Vec<KeypointRow>> = native
        .iter()
        .enumerate()
        .map(|(f, img)| {
            let mut k = keypoints(f as u32, spread);
            for kp in &mut k {
                kp.x *= (img.width - 1) as f32 / 639.0;
                kp.y *= (img.height - 1) as f32 / 479.0;
            }
            k
        })
        .collect();
    println!(
        "native size (20 day 960×540, 10 night 640×360), 1 thread: {}",
        time_describe(&native, &native_kps, &params)
    );

    // Reference and subject alternate within each repeat, so that other work on the machine
    // weighs on both alike; the ratio is taken per repeat.
    let (mut decode_runs, mut ratios) = (Vec::new(), Vec::new());
    for _ in 0..REPEATS {
        let t = Instant::now();
        for j in &jpegs {
            std::hint::black_box(decode_rgb(PixelFormat::Jpeg, 0, 0, j).unwrap());
        }
        let decode_ms = ms(t) / n as f64;
        let t = Instant::now();
        for (img, k) in images.iter().zip(&spread_kps) {
            std::hint::black_box(describe(img, k, &params).unwrap());
        }
        let describe_ms = ms(t) / n as f64;
        decode_runs.push(decode_ms);
        ratios.push(describe_ms / decode_ms);
    }
    let decode = timing(decode_runs);
    println!("reference: JPEG decode of the same 640×480 frames, 1 thread: {decode}");
    let ratio = timing(ratios);
    println!(
        "ratio histograms / JPEG decode, per repeat: {:.2} median (lowest {:.2})",
        ratio.median, ratio.best
    );
}
