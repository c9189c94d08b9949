//! A Gaussian blob of known σ: exactly one keypoint, at its centre, with its σ (issue 3).

mod common;

use larc_keypoints::{Detector, Params, detect};
use larc_schemas::pixels::GrayImage;

fn blob(w: usize, h: usize, cx: f64, cy: f64, sigma: f64, dark: bool) -> GrayImage {
    let pixels = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            let g = (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * sigma * sigma)).exp();
            let v = if dark { 0.9 - 0.8 * g } else { 0.1 + 0.8 * g };
            (v * 255.0).round() as u8
        })
        .collect();
    GrayImage {
        width: w as u32,
        height: h as u32,
        pixels,
    }
}

#[test]
fn a_gaussian_blob_gives_one_keypoint_at_its_centre_with_its_sigma() {
    // Up to 200 keypoints asked for: the blob must still give exactly one.
    let params = Params {
        keypoints: 200,
        ..Params::default()
    };
    let mut detector = Detector::new();
    for &(sigma, dark) in &[
        (2.5, false),
        (4.0, true),
        (6.3, false),
        (10.0, false),
        (14.0, true),
    ] {
        let (w, h) = (240, 200);
        let (cx, cy) = (117.3, 96.6);
        let img = blob(w, h, cx, cy, sigma, dark);
        let kps = detector.detect(&img, &params).unwrap();
        assert_eq!(kps.len(), 1, "σ {sigma}: {kps:?}");
        let k = kps[0];
        let dist = ((f64::from(k.x) - cx).powi(2) + (f64::from(k.y) - cy).powi(2)).sqrt();
        assert!(
            dist < 0.25,
            "σ {sigma}: keypoint at ({}, {}), {dist} px off",
            k.x,
            k.y
        );
        let err = (f64::from(k.sigma) / sigma - 1.0).abs();
        eprintln!(
            "σ {sigma}: found {k:?}, {dist:.3} px off, σ {:.1} % off",
            100.0 * err
        );
        assert!(
            err < 0.10,
            "σ {sigma}: found σ {} ({:.1} % off)",
            k.sigma,
            100.0 * err
        );
        assert_eq!(
            k.response < 0.0,
            !dark,
            "a bright blob is a DoG minimum: {k:?}"
        );
    }
}

#[test]
fn the_blob_is_found_through_working_size_and_upsampling() {
    // 960×720 shrunk to 640×480: coordinates and σ come back in original pixels.
    let (cx, cy, sigma) = (401.7, 333.2, 9.0);
    let img = blob(960, 720, cx, cy, sigma, false);
    for params in [
        Params::default(),
        Params {
            upsample: true,
            working_size: 320,
            ..Params::default()
        },
    ] {
        let kps = detect(&img, &params).unwrap();
        assert_eq!(kps.len(), 1, "{params:?}: {kps:?}");
        let k = kps[0];
        let dist = ((f64::from(k.x) - cx).powi(2) + (f64::from(k.y) - cy).powi(2)).sqrt();
        assert!(dist < 0.5, "{params:?}: {k:?} is {dist} px off");
        assert!(
            (f64::from(k.sigma) / sigma - 1.0).abs() < 0.10,
            "{params:?}: {k:?}"
        );
    }
}

#[test]
fn a_small_image_enlarged_to_min_working_size_finds_the_blob_in_original_pixels() {
    // 120×90 with a blob of σ 3: at native size it is found; enlarged 2× (input blur 1.0, still
    // blurred up to σ0) and 5× (input blur 2.5 ≥ σ0: no initial blur) it must come back at the
    // same place and size in original pixels.
    let (cx, cy, sigma) = (52.4, 47.7, 3.0);
    let img = blob(120, 90, cx, cy, sigma, true);
    for min_working_size in [0, 240, 600] {
        let params = Params {
            working_size: 0,
            min_working_size,
            ..Params::default()
        };
        let mut detector = Detector::new();
        let kps = detector.detect(&img, &params).unwrap();
        let expected = match min_working_size {
            0 => (120, 90),
            240 => (240, 180),
            _ => (600, 450),
        };
        assert_eq!(detector.pyramid().working_size(), expected);
        assert_eq!(kps.len(), 1, "{min_working_size}: {kps:?}");
        let k = kps[0];
        let dist = ((f64::from(k.x) - cx).powi(2) + (f64::from(k.y) - cy).powi(2)).sqrt();
        assert!(dist < 0.25, "{min_working_size}: {k:?} is {dist} px off");
        let err = (f64::from(k.sigma) / sigma - 1.0).abs();
        assert!(
            err < 0.10,
            "{min_working_size}: {k:?}, σ {:.1} % off",
            100.0 * err
        );
    }
}

#[test]
fn a_flat_image_and_an_image_too_small_have_no_keypoints() {
    let flat = GrayImage {
        width: 100,
        height: 80,
        pixels: vec![128; 8000],
    };
    assert!(detect(&flat, &Params::default()).unwrap().is_empty());
    let tiny = blob(15, 40, 7.0, 20.0, 2.0, false);
    assert!(detect(&tiny, &Params::default()).unwrap().is_empty());
    // Enlarged to 64 on the longest side (24×64), it has an octave and finds the blob. (Its
    // centre falls between two working columns, so the two sides of the plateau can both
    // survive, a few hundredths of a pixel apart.)
    let enlarged = Params {
        min_working_size: 64,
        ..Params::default()
    };
    let kps = detect(&tiny, &enlarged).unwrap();
    assert!(!kps.is_empty());
    for k in &kps {
        assert!(
            (k.x - 7.0).abs() < 0.1 && (k.y - 20.0).abs() < 0.1,
            "{kps:?}"
        );
    }
}
