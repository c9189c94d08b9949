//! Repeatability under 90° rotation and 2× scaling, on synthetic scenes and real frames
//! (issue 3: at least 70 % of keypoints repeat, position within 2 px after mapping, σ within
//! one scale step, a factor 2^(1/3)).
//!
//! Which keypoints are compared: the thesis keeps the 20 strongest per image, but whether a
//! keypoint is 20th or 21st is decided by small differences in |D| that resampling changes,
//! so among the top 20 alone repeatability measures the ranking as much as the detector.
//! The assertions use the strongest N = 200 (the detector's own repeatability, the usual
//! measure); the top-20 figure is asserted too, with the same 70 % bar, on the synthetic scenes
//! (whose keypoints are well separated in strength) and averaged over the real frames; the
//! per-frame real top-20 figures are printed, not asserted one by one.
//!
//! For the 2× case, a keypoint of the finer image with σ below what the coarser image can
//! represent (twice the coarser image's smallest detectable σ) has no counterpart by
//! construction, so the finer image's keypoints are restricted to the common scale range
//! before taking its strongest N (as in Mikolajczyk et al.'s protocol), both sets are cut to
//! the same size (a dark frame can have fewer than N keypoints), and the smaller of the two
//! directions' repeatabilities is counted. Distances are measured in the coarser image's
//! pixels (2 px there is 4 px in the finer image).

#![allow(clippy::unwrap_used)] // helpers outside #[test] functions

mod common;

use common::{GARDENS, Rng, gray_frame, random_blobs, render, repeatability, rotate90};
use larc_keypoints::{GrayF32, Keypoint, Params, detect};
use larc_schemas::pixels::GrayImage;

fn params(n: usize) -> Params {
    Params {
        keypoints: n,
        working_size: 0,
        ..Params::default()
    }
}

/// The smallest σ the detector reports (layer 1 at sub-layer offset −0.5, octave 0), in
/// pixels of the image it ran on.
fn min_sigma(p: &Params) -> f32 {
    let s = f64::from(p.scales_per_octave);
    (p.sigma0 * 2f64.powf(0.5 / s) * 2f64.powf(0.5 / s)) as f32
}

fn to_u8(g: &GrayF32) -> GrayImage {
    GrayImage {
        width: g.width as u32,
        height: g.height as u32,
        pixels: g.data.iter().map(|v| (v * 255.0).round() as u8).collect(),
    }
}

/// Repeatability of `a` in its 90°-clockwise rotation, for the strongest `n`.
fn rotation_repeatability(a: &GrayImage, n: usize) -> f64 {
    let h = a.height as f32;
    let ka = detect(a, &params(n)).unwrap();
    let kb = detect(&rotate90(a), &params(n)).unwrap();
    assert!(ka.len() >= n.min(20), "only {} keypoints", ka.len());
    repeatability(&ka, &kb, |k| (h - 1.0 - k.y, k.x, k.sigma), 2.0)
}

/// Repeatability between a coarse image's keypoints and a fine image twice its size, in the
/// coarse image's pixels, with the fine image's keypoints restricted to the common scales.
/// `to_coarse` maps a fine keypoint into the coarse image.
fn scale_repeatability(
    coarse: &[Keypoint],
    fine: &[Keypoint],
    n: usize,
    to_coarse: impl Fn(&Keypoint) -> Keypoint,
    min_coarse_sigma: f32,
) -> (usize, usize) {
    let fine: Vec<Keypoint> = fine
        .iter()
        .map(to_coarse)
        .filter(|k| k.sigma >= min_coarse_sigma)
        .collect();
    // Equal-size sets: a dark frame may have fewer than n keypoints at the coarse size.
    let n = n.min(coarse.len()).min(fine.len());
    let (coarse, fine) = (&coarse[..n], &fine[..n]);
    let forward = repeatability(coarse, fine, |k| (k.x, k.y, k.sigma), 2.0);
    let backward = repeatability(fine, coarse, |k| (k.x, k.y, k.sigma), 2.0);
    ((forward.min(backward) * n as f64).round() as usize, n)
}

#[test]
fn synthetic_scene_repeats_under_rotation() {
    for seed in [1u64, 2, 3] {
        let blobs = random_blobs(&mut Rng(seed), 160, 320.0, 240.0);
        let img = render(&blobs, 320, 240, 1.0);
        let r200 = rotation_repeatability(&img, 200);
        let r20 = rotation_repeatability(&img, 20);
        eprintln!(
            "synthetic seed {seed}: rotation repeatability top-200 {r200:.3}, top-20 {r20:.3}"
        );
        assert!(r200 >= 0.9, "seed {seed}: top-200 {r200}");
        assert!(r20 >= 0.7, "seed {seed}: top-20 {r20}");
    }
}

#[test]
fn synthetic_scene_repeats_under_scaling_by_two() {
    for seed in [4u64, 5, 6] {
        let blobs = random_blobs(&mut Rng(seed), 160, 320.0, 240.0);
        let coarse_img = render(&blobs, 320, 240, 1.0);
        let fine_img = render(&blobs, 640, 480, 2.0);
        let p = params(2000);
        let coarse = detect(&coarse_img, &p).unwrap();
        let fine = detect(&fine_img, &p).unwrap();
        // Fine pixel u is coarse position (u + 0.5) / 2 − 0.5.
        let to_coarse = |k: &Keypoint| Keypoint {
            x: (k.x + 0.5) / 2.0 - 0.5,
            y: (k.y + 0.5) / 2.0 - 0.5,
            sigma: k.sigma / 2.0,
            ..*k
        };
        for n in [200, 20] {
            let (hits, total) = scale_repeatability(&coarse, &fine, n, to_coarse, min_sigma(&p));
            let r = hits as f64 / total as f64;
            eprintln!("synthetic seed {seed}: 2× scale repeatability top-{n} {r:.3}");
            assert!(r >= 0.7, "seed {seed}: top-{n} {r}");
        }
    }
}

const REAL_FRAMES: [u32; 5] = [0, 50, 100, 150, 199];

#[test]
fn real_frames_repeat_under_rotation() {
    larc_shared_data::require!();
    let mut top20 = Vec::new();
    for i in REAL_FRAMES {
        let g = GrayF32::from_gray(&gray_frame("day_left", i)).unwrap();
        let img = to_u8(&g.resize_area(640, 360));
        let r200 = rotation_repeatability(&img, 200);
        let r20 = rotation_repeatability(&img, 20);
        eprintln!("day_left {i}: rotation repeatability top-200 {r200:.3}, top-20 {r20:.3}");
        assert!(r200 >= 0.7, "frame {i}: top-200 {r200}");
        top20.push(r20);
    }
    let mean = top20.iter().sum::<f64>() / top20.len() as f64;
    eprintln!("real frames, rotation, mean top-20 repeatability {mean:.3}");
    assert!(mean >= 0.7, "mean top-20 {mean}");
}

#[test]
fn real_frames_repeat_under_scaling_by_two() {
    larc_shared_data::require!();
    // The original 960×540 frame at working size 480 (area-downscaled by exactly 2 inside the
    // detector) against the same frame at native size: both report original-image pixels, so
    // this also checks the mapping back from the working size. Real 2× pairs are the hardest
    // case (the coarse image is a box-filtered one, not a Gaussian octave): the rate is asserted
    // over the frames together, with a floor of 60 % for each frame.
    let coarse_p = Params {
        keypoints: 2000,
        working_size: 480,
        ..Params::default()
    };
    let fine_p = Params {
        working_size: 960,
        ..coarse_p.clone()
    };
    let mut sums = [(0usize, 0usize); 2];
    for i in REAL_FRAMES {
        let img = gray_frame("day_left", i);
        assert_eq!((img.width, img.height), (960, 540), "{GARDENS}");
        let coarse = detect(&img, &coarse_p).unwrap();
        let fine = detect(&img, &fine_p).unwrap();
        // Original pixel u is coarse (working) position (u + 0.5) / 2 − 0.5.
        let to_coarse = |k: &Keypoint| Keypoint {
            x: (k.x + 0.5) / 2.0 - 0.5,
            y: (k.y + 0.5) / 2.0 - 0.5,
            sigma: k.sigma / 2.0,
            ..*k
        };
        let coarse: Vec<Keypoint> = coarse.iter().map(to_coarse).collect();
        for (sum, n) in sums.iter_mut().zip([200, 20]) {
            let (hits, total) =
                scale_repeatability(&coarse, &fine, n, to_coarse, min_sigma(&coarse_p));
            let r = hits as f64 / total as f64;
            eprintln!("day_left {i}: 2× scale repeatability top-{n} {r:.3} ({hits}/{total})");
            if n == 200 {
                assert!(r >= 0.6, "frame {i}: top-{n} {r}");
            }
            sum.0 += hits;
            sum.1 += total;
        }
    }
    for ((hits, total), n) in sums.into_iter().zip([200, 20]) {
        let r = hits as f64 / total as f64;
        eprintln!("real frames, 2× scale, top-{n}: {r:.3} ({hits}/{total})");
        assert!(r >= 0.7, "top-{n}: {r}");
    }
}
