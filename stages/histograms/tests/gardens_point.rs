//! Real Gardens Point Walking frames (day colour, night grey) with hand-made keypoints.

#![allow(clippy::unwrap_used)] // helpers outside #[test] fns are test code too

use larc_histograms::{Error, FrameDescriptors, Params, describe, describe_frame, describe_frames};
use larc_schemas::descriptors::DescriptorRow;
use larc_schemas::frames::Frame;
use larc_schemas::keypoints::KeypointRow;
use larc_schemas::pixels::{PixelFormat, RgbImage, compressed_dimensions, decode_rgb};

const DATA: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../../shared/datasets/gardens_point_walking"
);

fn frame(traversal: &str, index: u32) -> Frame {
    let source = format!("{DATA}/{traversal}/Image{index:03}.jpg");
    let data = std::fs::read(&source).unwrap();
    let (width, height) = compressed_dimensions(PixelFormat::Jpeg, &data).unwrap();
    Frame {
        traversal: traversal.into(),
        frame_index: index,
        timestamp_ns: i64::from(index) * 1_000_000_000,
        source,
        topic: None,
        message_index: u64::from(index),
        width,
        height,
        format: PixelFormat::Jpeg,
        data,
    }
}

fn decoded(f: &Frame) -> RgbImage {
    decode_rgb(f.format, f.width, f.height, &f.data).unwrap()
}

/// A spread of keypoints like a DoG detector's: positions over the image, σ from 1.6 to 40,
/// a few at the border.
fn keypoints(f: &Frame) -> Vec<KeypointRow> {
    let (w, h) = (f.width as f32, f.height as f32);
    let spots = [
        (0.5, 0.5, 1.6),
        (0.1, 0.2, 2.0),
        (0.9, 0.8, 2.6),
        (0.3, 0.7, 3.5),
        (0.7, 0.3, 5.0),
        (0.5, 0.9, 8.0),
        (0.2, 0.4, 12.0),
        (0.6, 0.6, 20.0),
        (0.4, 0.5, 40.0),
        (0.0, 0.0, 3.0),
        (0.999, 0.5, 10.0),
    ];
    spots
        .iter()
        .enumerate()
        .map(|(i, &(fx, fy, sigma))| KeypointRow {
            traversal: f.traversal.clone(),
            frame_index: f.frame_index,
            keypoint: i as u32,
            x: fx * (w - 1.0),
            y: fy * (h - 1.0),
            sigma,
            octave: 0,
            layer: 1,
            response: 0.05,
            orientation: i as f32 * 0.57,
        })
        .collect()
}

fn assert_valid(rows: &[DescriptorRow], params: &Params) {
    let lens = params.channel_lens();
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r.values.len(), lens[i % 3], "row {i}");
        assert!(r.values.iter().all(|v| v.is_finite() && *v >= 0.0));
        let sum: f32 = r.values.iter().sum();
        assert!((sum - 1.0).abs() < 1e-5, "row {i} sums to {sum}");
    }
}

#[test]
fn night_frames_are_grey_with_only_grey_colour_bins() {
    larc_shared_data::require!();
    let p = Params::default();
    for index in [0, 77, 150] {
        let f = frame("night_right", index);
        let kps = keypoints(&f);
        let out = describe_frame(&f, &kps, &p).unwrap();
        assert!(out.grey);
        assert_eq!((out.keypoints, out.rows.len()), (kps.len(), 3 * kps.len()));
        assert_valid(&out.rows, &p);
        let chromatic = (p.hue_bins * p.saturation_bins) as usize;
        for r in out.rows.iter().filter(|r| r.channel == "colour") {
            assert!(r.grey);
            assert!(r.values[..chromatic].iter().all(|&v| v == 0.0), "{r:?}");
        }
        // Not every patch is flat: the grey bins tell dark from bright patches.
        let colours: Vec<&DescriptorRow> =
            out.rows.iter().filter(|r| r.channel == "colour").collect();
        assert!(colours.iter().any(|r| r.values != colours[0].values));
    }
}

#[test]
fn day_frames_give_finite_normalised_colourful_rows() {
    larc_shared_data::require!();
    let p = Params::default();
    for (traversal, index) in [("day_left", 0), ("day_left", 120), ("day_right", 60)] {
        let f = frame(traversal, index);
        let kps = keypoints(&f);
        let out = describe_frame(&f, &kps, &p).unwrap();
        assert!(!out.grey);
        assert_eq!((out.width, out.height), (960, 540));
        assert_valid(&out.rows, &p);
        let chromatic = (p.hue_bins * p.saturation_bins) as usize;
        let colour_mass: f32 = out
            .rows
            .iter()
            .filter(|r| r.channel == "colour")
            .map(|r| r.values[..chromatic].iter().sum::<f32>())
            .sum();
        assert!(colour_mass > 0.5, "{traversal}/{index}: {colour_mass}");
        // The keypoints at (0, 0) and on the right border are clipped, the centre one is not.
        let clipped: Vec<bool> = out.rows.chunks(3).map(|c| c[0].clipped).collect();
        assert!(clipped[9] && clipped[10] && !clipped[0], "{clipped:?}");
        // No edge histogram of a real patch is the empty (uniform) one.
        for r in out.rows.iter().filter(|r| r.channel == "edge") {
            assert!(r.values.iter().any(|&v| (v - 1.0 / 32.0).abs() > 1e-3));
        }
    }
}

fn run(threads: usize, frames: &[Frame], kps: &[KeypointRow], p: &Params) -> Vec<FrameDescriptors> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(|| describe_frames(frames, kps, p))
        .unwrap()
}

fn bits(out: &[FrameDescriptors]) -> Vec<Vec<u32>> {
    out.iter()
        .flat_map(|f| {
            f.rows
                .iter()
                .map(|r| r.values.iter().map(|v| v.to_bits()).collect())
        })
        .collect()
}

#[test]
fn batch_is_bit_identical_for_one_and_two_threads_and_matches_single_frames() {
    larc_shared_data::require!();
    let frames: Vec<Frame> = [
        ("day_left", 10),
        ("day_right", 10),
        ("night_right", 10),
        ("day_left", 11),
        ("night_right", 190),
        ("day_right", 199),
    ]
    .iter()
    .map(|&(t, i)| frame(t, i))
    .collect();
    // All keypoints in one list, interleaved across frames.
    let per_frame: Vec<Vec<KeypointRow>> = frames.iter().map(keypoints).collect();
    let mut all = Vec::new();
    for k in 0..per_frame[0].len() {
        for kps in per_frame.iter().rev() {
            all.push(kps[k].clone());
        }
    }
    for p in [
        Params::default(),
        Params {
            relative_orientation: true,
            ..Params::default()
        },
    ] {
        let one = run(1, &frames, &all, &p);
        let two = run(2, &frames, &all, &p);
        assert_eq!(one, two);
        assert_eq!(bits(&one), bits(&two));
        for ((f, kps), out) in frames.iter().zip(&per_frame).zip(&one) {
            assert_eq!(out, &describe_frame(f, kps, &p).unwrap());
            assert_eq!(out.traversal, f.traversal);
        }
    }
}

#[test]
fn batch_errors_name_the_frame_and_keypoint() {
    larc_shared_data::require!();
    let p = Params::default();
    let frames = vec![frame("day_left", 5), frame("night_right", 5)];
    // A frame without keypoints is fine.
    let out = describe_frames(&frames, &keypoints(&frames[1]), &p).unwrap();
    assert_eq!((out[0].keypoints, out[0].rows.len()), (0, 0));
    assert_eq!(out[1].keypoints, 11);

    let mut stray = keypoints(&frames[0]);
    stray[3].frame_index = 6;
    let e = describe_frames(&frames, &stray, &p).unwrap_err();
    assert!(
        matches!(
            &e,
            Error::UnknownFrame {
                frame_index: 6,
                keypoint: 3,
                ..
            }
        ),
        "{e}"
    );
    let e = describe_frame(&frames[1], &stray, &p)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("night_right/5") && e.contains("day_left/5"),
        "{e}"
    );

    let mut outside = keypoints(&frames[1]);
    outside[4].x = 700.0;
    let e = describe_frames(&frames, &outside, &p)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("night_right/5") && e.contains("keypoint 4") && e.contains("640×360"),
        "{e}"
    );
    let twice = vec![frames[0].clone(), frames[0].clone()];
    assert!(matches!(
        describe_frames(&twice, &[], &p),
        Err(Error::DuplicateFrame { .. })
    ));
    let mut broken = frames[0].clone();
    broken.data.truncate(100);
    let e = describe_frame(&broken, &[], &p).unwrap_err().to_string();
    assert!(e.contains("day_left/5") && e.contains("decode"), "{e}");
}

fn crop(img: &RgbImage, x0: u32, y0: u32, w: u32, h: u32) -> RgbImage {
    let mut pixels = Vec::with_capacity((w * h * 3) as usize);
    for y in y0..y0 + h {
        let s = ((y * img.width + x0) * 3) as usize;
        pixels.extend_from_slice(&img.pixels[s..s + (w * 3) as usize]);
    }
    RgbImage {
        width: w,
        height: h,
        pixels,
    }
}

fn l1(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum()
}

/// Mean L1 distance between the descriptors of the same keypoint in `a` and `b`, and between
/// different keypoints, per channel.
fn same_and_other(a: &[DescriptorRow], b: &[DescriptorRow]) -> [(f32, f32); 3] {
    let n = a.len() / 3;
    let mut out = [(0.0, 0.0); 3];
    for (c, o) in out.iter_mut().enumerate() {
        let (mut same, mut other, mut pairs) = (0.0, 0.0, 0);
        for i in 0..n {
            for j in 0..n {
                let d = l1(&a[3 * i + c].values, &b[3 * j + c].values);
                if i == j {
                    same += d;
                } else {
                    other += d;
                    pairs += 1;
                }
            }
        }
        *o = (same / n as f32, other / pairs as f32);
    }
    out
}

fn grid_keypoints(w: f32, h: f32, dx: f32, dy: f32) -> Vec<KeypointRow> {
    let mut kps = Vec::new();
    for (i, sigma) in [2.0f32, 3.0, 5.0, 8.0, 13.0].iter().enumerate() {
        for j in 0..6 {
            let x = 60.0 + (w - 120.0) * (j as f32 + 0.5 * (i % 2) as f32) / 6.5;
            let y = 50.0 + (h - 100.0) * i as f32 / 4.0;
            kps.push(KeypointRow {
                traversal: "t".into(),
                frame_index: 0,
                keypoint: kps.len() as u32,
                x: x - dx,
                y: y - dy,
                sigma: *sigma,
                octave: 0,
                layer: 1,
                response: 0.0,
                orientation: 0.0,
            });
        }
    }
    kps
}

#[test]
fn the_same_place_shifted_by_a_few_pixels_is_closer_than_other_places() {
    larc_shared_data::require!();
    let p = Params::default();
    for (traversal, index) in [("day_left", 40), ("night_right", 40), ("day_right", 150)] {
        let img = decoded(&frame(traversal, index));
        let (w, h) = (img.width - 8, img.height - 8);
        let a = crop(&img, 0, 0, w, h);
        let b = crop(&img, 3, 2, w, h);
        let ra = describe(&a, &grid_keypoints(w as f32, h as f32, 0.0, 0.0), &p).unwrap();
        let rb = describe(&b, &grid_keypoints(w as f32, h as f32, 3.0, 2.0), &p).unwrap();
        for (c, (same, other)) in same_and_other(&ra, &rb).iter().enumerate() {
            eprintln!("{traversal}/{index} channel {c}: same {same:.3}, other {other:.3}");
            assert!(
                same * 2.0 < *other,
                "{traversal}/{index} channel {c}: same place {same}, other places {other}"
            );
        }
    }
}

/// 2 × 2 box average: the same scene at half the resolution.
fn half(img: &RgbImage) -> RgbImage {
    let (w, h) = (img.width / 2, img.height / 2);
    let mut pixels = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                let at = |xx: u32, yy: u32| {
                    u32::from(img.pixels[((yy * img.width + xx) * 3 + c) as usize])
                };
                let s = at(2 * x, 2 * y)
                    + at(2 * x + 1, 2 * y)
                    + at(2 * x, 2 * y + 1)
                    + at(2 * x + 1, 2 * y + 1);
                pixels.push(((s + 2) / 4) as u8);
            }
        }
    }
    RgbImage {
        width: w,
        height: h,
        pixels,
    }
}

#[test]
fn the_same_place_at_half_the_resolution_is_closer_than_other_places() {
    larc_shared_data::require!();
    let p = Params::default();
    for (traversal, index) in [("day_left", 90), ("night_right", 90)] {
        let img = decoded(&frame(traversal, index));
        let small = half(&img);
        let (w, h) = (img.width as f32, img.height as f32);
        let big_kps: Vec<KeypointRow> = grid_keypoints(w, h, 0.0, 0.0)
            .into_iter()
            .map(|mut k| {
                k.sigma *= 2.0;
                k
            })
            .collect();
        // Pixel centres: original x maps to (x − 0.5) / 2 at half resolution.
        let small_kps: Vec<KeypointRow> = big_kps
            .iter()
            .map(|k| KeypointRow {
                x: (k.x - 0.5) / 2.0,
                y: (k.y - 0.5) / 2.0,
                sigma: k.sigma / 2.0,
                ..k.clone()
            })
            .collect();
        let ra = describe(&img, &big_kps, &p).unwrap();
        let rb = describe(&small, &small_kps, &p).unwrap();
        for (c, (same, other)) in same_and_other(&ra, &rb).iter().enumerate() {
            eprintln!(
                "{traversal}/{index} half size, channel {c}: same {same:.3}, other {other:.3}"
            );
            assert!(
                same * 1.5 < *other,
                "{traversal}/{index} channel {c}: same place {same}, other places {other}"
            );
        }
    }
}

#[test]
fn a_keypoint_is_described_the_same_alone_or_with_others() {
    larc_shared_data::require!();
    // The luma pyramid is computed lazily where patches need it: what else was asked for
    // before must not matter.
    let p = Params::default();
    for (traversal, index) in [("day_right", 33), ("night_right", 33)] {
        let img = decoded(&frame(traversal, index));
        let f = frame(traversal, index);
        let kps = keypoints(&f);
        let together = describe(&img, &kps, &p).unwrap();
        let mut reversed: Vec<KeypointRow> = kps.clone();
        reversed.reverse();
        let backwards = describe(&img, &reversed, &p).unwrap();
        for (i, k) in kps.iter().enumerate() {
            let alone = describe(&img, std::slice::from_ref(k), &p).unwrap();
            assert_eq!(alone[..], together[3 * i..3 * i + 3], "keypoint {i}");
            let j = kps.len() - 1 - i;
            assert_eq!(
                alone[..],
                backwards[3 * j..3 * j + 3],
                "keypoint {i} reversed"
            );
        }
    }
}
