//! Keypoint detection speed on real frames, against OpenCV's SIFT detector in the same run.
//!
//! Loads 20 Gardens Point `day_left` frames (every 10th), crops them to 4:3 and area-scales
//! them to 640×480 grey, then reports the median ms per frame of [`Detector::detect`] on one
//! thread, its split into scale space ([`DogPyramid::rebuild_scale_space`]), the 3×3×3 scan
//! (the difference to [`DogPyramid::rebuild`], which fuses it into the build) and refinement,
//! ranking and orientation ([`DogPyramid::extrema`]), and `detect_frames` throughput in rayon pools of 1 and 2
//! threads (frames already decoded, as raw mono8). The same images are written as PNG to a
//! temporary folder and `benches/opencv_sift.py` times `cv2.SIFT_create().detect` on them with
//! `cv2.setNumThreads(1)` if `python3 -c "import cv2"` works; the ratio is printed.
//!
//! A plain `harness = false` main rather than divan: the ratio needs the measured numbers in
//! hand. Run: `cargo bench -p larc-keypoints --bench keypoints`.

#![allow(
    clippy::print_stdout,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic
)]

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use larc_keypoints::{Detector, DogPyramid, GrayF32, Params, detect_frames};
use larc_schemas::frames::Frame;
use larc_schemas::pixels::{GrayImage, PixelFormat, decode_gray};

const GARDENS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../../shared/datasets/gardens_point_walking/day_left"
);
const FRAMES: u32 = 20;
/// Passes over the frames; `LARC_BENCH_REPEATS` overrides.
fn repeats() -> usize {
    std::env::var("LARC_BENCH_REPEATS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(7)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn load() -> Vec<GrayImage> {
    (0..FRAMES)
        .map(|i| {
            let path = format!("{GARDENS}/Image{:03}.jpg", i * 10);
            let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
            let g = decode_gray(PixelFormat::Jpeg, 0, 0, &bytes).unwrap();
            let f = GrayF32::from_gray(&g).unwrap();
            // Centre crop to 4:3, then area-scale to 640×480.
            let cw = (f.height * 4 / 3).min(f.width);
            let x0 = (f.width - cw) / 2;
            let crop: Vec<f32> = f
                .data
                .chunks_exact(f.width)
                .flat_map(|row| row[x0..x0 + cw].iter().copied())
                .collect();
            let crop = GrayF32::from_vec(cw, f.height, crop).unwrap();
            let small = crop.resize_area(640, 480);
            GrayImage {
                width: 640,
                height: 480,
                pixels: small
                    .data
                    .iter()
                    .map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
                    .collect(),
            }
        })
        .collect()
}

fn ms(start: Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}

fn opencv(images: &[GrayImage]) -> Option<(f64, f64, String)> {
    let ok = Command::new("python3")
        .args(["-c", "import cv2"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !ok {
        println!("opencv: python3 with cv2 not available (pip install opencv-python-headless)");
        return None;
    }
    let dir = tempfile::tempdir().unwrap();
    for (i, g) in images.iter().enumerate() {
        image::GrayImage::from_raw(g.width, g.height, g.pixels.clone())
            .unwrap()
            .save(dir.path().join(format!("{i:03}.png")))
            .unwrap();
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/opencv_sift.py");
    let out = Command::new("python3")
        .arg(script)
        .arg(dir.path())
        .arg(repeats().to_string())
        .output()
        .unwrap();
    if !out.status.success() {
        println!(
            "opencv: script failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        return None;
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    Some((
        v["ms_per_frame"].as_f64()?,
        v["keypoints_mean"].as_f64()?,
        v["opencv"].as_str()?.to_owned(),
    ))
}

/// One thread, one reused detector: median ms per frame of the whole detection; with `split`,
/// the split is measured and printed too.
fn single_thread(images: &[GrayImage], floats: &[GrayF32], params: &Params, split: bool) -> f64 {
    let mut detector = Detector::new();
    let mut pyramid = DogPyramid::default();
    for g in images {
        detector.detect(g, params).unwrap();
    }
    let (mut total, mut space, mut built, mut extrema) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut found = 0usize;
    for _ in 0..repeats() {
        for (g, f) in images.iter().zip(floats) {
            let t = Instant::now();
            found += detector.detect(g, params).unwrap().len();
            total.push(ms(t));
            if !split {
                continue;
            }
            let t = Instant::now();
            pyramid.rebuild_scale_space(f, params).unwrap();
            space.push(ms(t));
            let t = Instant::now();
            pyramid.rebuild(f, params).unwrap();
            built.push(ms(t));
            let t = Instant::now();
            std::hint::black_box(pyramid.extrema(params));
            extrema.push(ms(t));
        }
    }
    let larc_ms = median(total);
    println!(
        "larc keypoints, 640×480 grey, {FRAMES} frames × {}, 1 thread: {larc_ms:.2} ms/frame \
         median ({:.1} keypoints/frame)",
        repeats(),
        found as f64 / (FRAMES as usize * repeats()) as f64
    );
    if split {
        let (space, built) = (median(space), median(built));
        println!(
            "  split: scale space (Gaussian blurs) {space:.2} ms, DoG + 3×3×3 scan (fused into \
             the build) {:.2} ms, refinement + ranking + orientation {:.2} ms",
            built - space,
            median(extrema)
        );
    }
    larc_ms
}

fn main() {
    let images = load();
    let params = Params::default();
    let floats: Vec<GrayF32> = images
        .iter()
        .map(|g| GrayF32::from_gray(g).unwrap())
        .collect();

    let larc_before = single_thread(&images, &floats, &params, true);
    // Throughput over frames in rayon pools of 1 and 2 threads.
    let frames: Vec<Frame> = images
        .iter()
        .enumerate()
        .map(|(i, g)| Frame {
            traversal: "day_left".into(),
            frame_index: i as u32,
            timestamp_ns: 0,
            source: format!("{i}"),
            topic: None,
            message_index: i as u64,
            width: g.width,
            height: g.height,
            format: PixelFormat::Mono8,
            data: g.pixels.clone(),
        })
        .collect();
    let mut per_threads = Vec::new();
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let runs: Vec<f64> = (0..repeats())
            .map(|_| {
                let t = Instant::now();
                let out = pool.install(|| detect_frames(&frames, &params));
                assert!(out.iter().all(Result::is_ok));
                ms(t) / frames.len() as f64
            })
            .collect();
        let m = median(runs);
        per_threads.push(m);
        println!(
            "detect_frames, {threads} thread(s): {m:.2} ms/frame, {:.0} frames/s",
            1e3 / m
        );
    }
    if let [one, two] = per_threads[..] {
        println!("  speed-up 1 → 2 threads: {:.2}×", one / two);
    }

    match opencv(&images) {
        Some((cv_ms, cv_kps, version)) => {
            println!(
                "OpenCV {version} SIFT detect, same images, 1 thread: {cv_ms:.2} ms/frame \
                 ({cv_kps:.0} keypoints/frame)"
            );
            // The machine may be shared: larc is timed again after OpenCV and the mean of
            // both is compared, so a change of load during the run biases neither side.
            let larc_after = single_thread(&images, &floats, &params, false);
            let larc_ms = 0.5 * (larc_before + larc_after);
            println!(
                "ratio larc keypoints / OpenCV SIFT detect: {:.3} (1/{:.1}; larc {larc_ms:.2} \
                 ms/frame, mean of before and after)",
                larc_ms / cv_ms,
                cv_ms / larc_ms
            );
        }
        None => println!("ratio: not measured (no OpenCV)"),
    }
}
