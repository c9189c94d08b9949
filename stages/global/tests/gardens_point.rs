//! The whole-image channel on the real Gardens Point Walking frames (day_left, day_right,
//! night_right, 200 each; query frame t is at reference frame t ± 2): single-image Recall@1 of
//! shift-HOG and of the SeqSLAM baseline, and both through larc's forward filter (thesis
//! eq. 4.1 with its default matrices) after per-query normalisation.
//!
//! The research prototype measured shift-HOG Recall@1 0.765 (day_left → day_right), 0.815
//! (day_right → night_right) and 0.395 (day_left → night_right), and 0.985 / 1.000 / 0.920
//! through the filter. The bounds asserted here are well below, so that the test guards
//! against a broken recipe, not against rounding.

#![allow(clippy::print_stdout)]

use std::ops::Range;

use larc_global::{
    NormaliseParams, SeqSlam, SeqSlamParams, ShiftHog, ShiftHogParams, Thumbnail, ThumbnailParams,
    normalised,
};
use larc_hmm::{ForwardFilter, Params as HmmParams};
use larc_schemas::pixels::{GrayImage, RgbImage};
use rayon::prelude::*;

const DATA: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../../shared/datasets/gardens_point_walking"
);
const FRAMES: usize = 200;
const TOLERANCE: usize = 2;

/// Decodes a traversal's JPEGs to RGB with the `image` crate, then to BT.601 luma (the
/// prototype's OpenCV `COLOR_BGR2GRAY`).
fn load(traversal: &str) -> Vec<GrayImage> {
    (0..FRAMES)
        .into_par_iter()
        .map(|i| {
            let path = format!("{DATA}/{traversal}/Image{i:03}.jpg");
            let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
            let rgb = image::load_from_memory(&bytes).unwrap().into_rgb8();
            let (width, height) = rgb.dimensions();
            RgbImage {
                width,
                height,
                pixels: rgb.into_raw(),
            }
            .to_gray()
        })
        .collect()
}

/// Recall@1 of a row-major matrix where higher is better: the best reference of query t
/// within ±2 of t.
fn recall(scores: &[f32], n: usize) -> f64 {
    let hits = scores
        .chunks_exact(n)
        .enumerate()
        .filter(|(t, row)| {
            let best = (0..n).fold(0, |b, j| if row[j] > row[b] { j } else { b });
            best.abs_diff(*t) <= TOLERANCE
        })
        .count();
    hits as f64 / (scores.len() / n) as f64
}

/// Recall@1 of larc's forward filter (default thesis model) fed every query's normalised
/// scores over all locations: the argmax of the route run's posterior at each step.
fn filtered_recall(scores: &[f32], n: usize) -> f64 {
    let routes: [Range<u32>; 1] = [0..n as u32];
    let mut filter = ForwardFilter::with_routes(&routes, n, &HmmParams::default()).unwrap();
    let mut hits = 0;
    for (t, row) in scores.chunks_exact(n).enumerate() {
        let o = normalised(row, &NormaliseParams::default()).unwrap();
        let obs: Vec<(u32, f64)> = o.iter().enumerate().map(|(i, &v)| (i as u32, v)).collect();
        let p = filter.step(&obs).unwrap();
        let best = (0..n).fold(0, |b, j| if p[j] > p[b] { j } else { b });
        if best.abs_diff(t) <= TOLERANCE {
            hits += 1;
        }
    }
    hits as f64 / (scores.len() / n) as f64
}

/// SeqSLAM online over a row-major difference matrix: Recall@1 of its sequence scores.
fn seqslam_recall(differences: &[f32], n: usize, params: &SeqSlamParams) -> f64 {
    let mut s = SeqSlam::new(params, n).unwrap();
    let mut scores = Vec::with_capacity(differences.len());
    for row in differences.chunks_exact(n) {
        scores.extend_from_slice(s.step(row).unwrap());
    }
    recall(&scores, n)
}

#[test]
fn shift_hog_localises_day_to_night_and_beats_the_baseline() {
    let t0 = std::time::Instant::now();
    let names = ["day_left", "day_right", "night_right"];
    let frames: Vec<Vec<GrayImage>> = names.iter().map(|t| load(t)).collect();
    let decoded = t0.elapsed();

    let hog = ShiftHog::new(&ShiftHogParams::default()).unwrap();
    let t1 = std::time::Instant::now();
    let desc: Vec<_> = frames
        .iter()
        .map(|f| hog.describe_all(f).unwrap())
        .collect();
    let described = t1.elapsed();
    let thumbs: Vec<_> = frames
        .iter()
        .map(|f| Thumbnail::all(f, &ThumbnailParams::default()).unwrap())
        .collect();

    // (reference, query, lower bound of shift-HOG Recall@1, prototype's value)
    let pairs = [
        (0, 1, 0.65, 0.765),
        (1, 2, 0.70, 0.815),
        (0, 2, 0.30, 0.395),
    ];
    println!(
        "decoded 600 frames in {:.2} s, shift-HOG descriptors in {:.2} s",
        decoded.as_secs_f64(),
        described.as_secs_f64()
    );
    println!(
        "{:<26} {:>9} {:>9} | {:>9} {:>9} {:>12} {:>12}",
        "reference → query",
        "HOG LA-R",
        "HOG HMM",
        "SAD LA-R",
        "SAD HMM",
        "SeqSLAM d10",
        "SeqSLAM d20"
    );
    for (r, q, bound, prototype) in pairs {
        let t = std::time::Instant::now();
        let refs = hog.references(&desc[r]).unwrap();
        let queries = hog.queries(&desc[q]).unwrap();
        let s = hog.similarity_matrix(&queries, &refs).unwrap();
        let matched = t.elapsed();
        let hog_lar = recall(&s, FRAMES);
        let hog_hmm = filtered_recall(&s, FRAMES);

        let d = Thumbnail::sad_matrix(&thumbs[q], &thumbs[r]).unwrap();
        let neg: Vec<f32> = d.iter().map(|v| -v).collect();
        let sad_lar = recall(&neg, FRAMES);
        let sad_hmm = filtered_recall(&neg, FRAMES);
        let seq10 = seqslam_recall(&d, FRAMES, &SeqSlamParams::default());
        let seq20 = seqslam_recall(
            &d,
            FRAMES,
            &SeqSlamParams {
                sequence_length: 20,
                contrast_window: 0,
                ..SeqSlamParams::default()
            },
        );
        let label = format!("{} → {}", names[r], names[q]);
        println!(
            "{label:<26} {hog_lar:>9.3} {hog_hmm:>9.3} | {sad_lar:>9.3} {sad_hmm:>9.3} {seq10:>12.3} {seq20:>12.3}   (prototype HOG LA-R {prototype:.3}; 40,000 pairs in {:.0} ms)",
            matched.as_secs_f64() * 1e3
        );
        assert!(
            hog_lar >= bound,
            "{label}: shift-HOG Recall@1 {hog_lar:.3} < {bound} (prototype {prototype})"
        );
        assert!(
            hog_lar > sad_lar && hog_hmm > sad_hmm,
            "{label}: shift-HOG {hog_lar:.3}/{hog_hmm:.3} does not beat the SAD baseline {sad_lar:.3}/{sad_hmm:.3}"
        );
        assert!(
            hog_hmm >= 0.8,
            "{label}: shift-HOG through the filter {hog_hmm:.3} < 0.8"
        );
    }
}
