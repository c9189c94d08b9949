//! The frame adapter: grey and colour inputs of the same scene, determinism across thread
//! counts, warnings for images too small, errors naming the frame.

mod common;

use common::{gray_frame, jpeg_bytes};
use larc_keypoints::{Params, detect_frame, detect_frames};
use larc_schemas::frames::Frame;
use larc_schemas::keypoints::{self, KeypointRow};
use larc_schemas::pixels::{PixelFormat, decode_rgb};

fn frame(traversal: &str, index: u32, format: PixelFormat, w: u32, h: u32, data: Vec<u8>) -> Frame {
    Frame {
        traversal: traversal.into(),
        frame_index: index,
        timestamp_ns: i64::from(index) * 1_000_000,
        source: format!("Image{index:03}.jpg"),
        topic: None,
        message_index: u64::from(index),
        width: w,
        height: h,
        format,
        data,
    }
}

fn jpeg_frame(traversal: &str, index: u32) -> Frame {
    let g = gray_frame(traversal, index);
    frame(
        traversal,
        index,
        PixelFormat::Jpeg,
        g.width,
        g.height,
        jpeg_bytes(traversal, index),
    )
}

fn bits(rows: &[KeypointRow]) -> Vec<[u32; 6]> {
    rows.iter()
        .map(|r| {
            [
                r.x.to_bits(),
                r.y.to_bits(),
                r.sigma.to_bits(),
                r.response.to_bits(),
                r.orientation.to_bits(),
                (r.octave as u32) << 8 | r.layer as u32,
            ]
        })
        .collect()
}

/// Fraction of `a` with a keypoint of `b` within `dist` px and 5 % in σ.
fn agreement(a: &[KeypointRow], b: &[KeypointRow], dist: f32) -> f64 {
    let hits = a
        .iter()
        .filter(|k| {
            b.iter().any(|q| {
                ((q.x - k.x).powi(2) + (q.y - k.y).powi(2)).sqrt() <= dist
                    && (q.sigma / k.sigma - 1.0).abs() <= 0.05
            })
        })
        .count();
    hits as f64 / a.len().max(1) as f64
}

#[test]
fn a_grey_image_gives_the_same_keypoints_as_grey_mono_rgb_or_jpeg() {
    larc_shared_data::require!();
    // Night frames are grey JPEGs: as JPEG, as its decoded RGB (R = G = B) and as mono8 they
    // are one image, so the keypoints must be bit-identical.
    let params = Params::default();
    let jpeg = jpeg_frame("night_right", 120);
    let rgb = decode_rgb(PixelFormat::Jpeg, 0, 0, &jpeg.data).unwrap();
    assert!(rgb.is_grey());
    let (w, h) = (rgb.width, rgb.height);
    let mono = frame(
        "night_right",
        120,
        PixelFormat::Mono8,
        w,
        h,
        rgb.to_gray().pixels,
    );
    let bgr: Vec<u8> = rgb
        .pixels
        .chunks_exact(3)
        .flat_map(|p| [p[2], p[1], p[0]])
        .collect();
    let as_rgb = frame(
        "night_right",
        120,
        PixelFormat::Rgb8,
        w,
        h,
        rgb.pixels.clone(),
    );
    let as_bgr = frame("night_right", 120, PixelFormat::Bgr8, w, h, bgr);
    let reference = detect_frame(&mono, &params).unwrap();
    assert_eq!(reference.rows.len(), 20);
    for f in [&jpeg, &as_rgb, &as_bgr] {
        let got = detect_frame(f, &params).unwrap();
        assert_eq!(bits(&got.rows), bits(&reference.rows), "{:?}", f.format);
    }
}

#[test]
fn a_colour_jpeg_gives_the_keypoints_of_its_luma() {
    larc_shared_data::require!();
    // A colour JPEG is detected on its Y channel (decoded straight to luma); the same scene
    // given as the luma of its decoded RGB differs by JPEG's colour rounding (±1 grey level),
    // so the keypoints agree to within a small fraction of a pixel rather than bit for bit.
    let params = Params::default();
    for i in [10u32, 90, 170] {
        let jpeg = jpeg_frame("day_left", i);
        let rgb = decode_rgb(PixelFormat::Jpeg, 0, 0, &jpeg.data).unwrap();
        assert!(!rgb.is_grey());
        let luma = rgb.to_gray();
        let mono = frame(
            "day_left",
            i,
            PixelFormat::Mono8,
            luma.width,
            luma.height,
            luma.pixels,
        );
        let a = detect_frame(&jpeg, &params).unwrap().rows;
        let b = detect_frame(&mono, &params).unwrap().rows;
        let r = agreement(&a, &b, 0.5).min(agreement(&b, &a, 0.5));
        eprintln!("day_left {i}: colour JPEG vs its luma: {r:.2} of top-20 agree within 0.5 px");
        assert!(r >= 0.9, "frame {i}: {r}");
    }
}

#[test]
fn output_is_bit_identical_for_one_and_two_threads() {
    larc_shared_data::require!();
    let params = Params::default();
    let frames: Vec<Frame> = (0..8).map(|i| jpeg_frame("day_right", i * 25)).collect();
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| detect_frames(&frames, &params))
    };
    let one = run(1);
    let two = run(2);
    assert_eq!(one.len(), frames.len());
    for (i, (a, b)) in one.iter().zip(&two).enumerate() {
        let (a, b) = (a.as_ref().unwrap(), b.as_ref().unwrap());
        assert_eq!(a.frame_index, frames[i].frame_index);
        assert_eq!(bits(&a.rows), bits(&b.rows), "frame {i}");
        assert_eq!(a, b);
        // Ranks, order and the table contract.
        assert!(
            a.rows
                .iter()
                .enumerate()
                .all(|(r, k)| k.keypoint as usize == r)
        );
        assert!(
            a.rows
                .windows(2)
                .all(|w| w[0].response.abs() >= w[1].response.abs())
        );
    }
    let all: Vec<KeypointRow> = one.into_iter().flat_map(|r| r.unwrap().rows).collect();
    let batch = keypoints::to_batch(&all).unwrap();
    assert_eq!(keypoints::from_batch(&batch, "test").unwrap(), all);
}

#[test]
fn keypoints_are_in_original_pixels_at_any_working_size() {
    larc_shared_data::require!();
    // A 960×540 frame at working size 640 (640×360): coordinates cover the original image.
    let f = detect_frame(
        &jpeg_frame("day_left", 60),
        &Params {
            keypoints: 200,
            ..Params::default()
        },
    )
    .unwrap();
    assert_eq!((f.width, f.height), (960, 540));
    assert!(f.warning.is_none());
    let max_x = f.rows.iter().map(|k| k.x).fold(0.0, f32::max);
    let max_y = f.rows.iter().map(|k| k.y).fold(0.0, f32::max);
    assert!(
        max_x > 700.0 && max_x < 960.0 && max_y > 400.0 && max_y < 540.0,
        "{max_x} {max_y}"
    );
    for k in &f.rows {
        assert!(k.sigma > 1.5 * 1.6 && k.sigma.is_finite(), "{k:?}");
        assert!(
            (0.0..std::f32::consts::TAU).contains(&k.orientation),
            "{k:?}"
        );
        assert!((1..=3).contains(&k.layer) && k.octave >= 0, "{k:?}");
    }
}

#[test]
fn a_tiny_image_is_a_warning_naming_the_frame_and_bad_bytes_are_an_error() {
    let tiny = frame("route_a", 7, PixelFormat::Mono8, 12, 40, vec![100; 480]);
    let out = detect_frame(&tiny, &Params::default()).unwrap();
    assert!(out.rows.is_empty());
    let w = out.warning.expect("a warning");
    assert!(
        w.contains("route_a/7") && w.contains("12×40") && w.contains("16"),
        "{w}"
    );

    let broken = frame(
        "route_a",
        8,
        PixelFormat::Jpeg,
        640,
        480,
        vec![0xff, 0xd8, 0x00],
    );
    let e = detect_frame(&broken, &Params::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("route_a/8") && e.contains("Image008.jpg"), "{e}");

    let bad = Params {
        keypoints: 0,
        ..Params::default()
    };
    let e = detect_frame(&tiny, &bad).unwrap_err().to_string();
    assert!(e.contains("`keypoints`"), "{e}");
}
