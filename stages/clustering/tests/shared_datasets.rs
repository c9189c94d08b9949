//! Vocabularies train and assign on every shared dataset (Gardens Point day_left, day_right,
//! night_right and the RTAB-Map loop sequence).
//!
//! The descriptors here are simple grid-patch histograms computed in the test (a stage may not
//! use another stage): a 3×3×3 joint RGB colour histogram and an 8-bin gradient-orientation
//! histogram per 32×32 patch, L1-normalised like the histograms stage's. Their distribution is
//! real: the night frames are grey, so their colour histograms use only the 3 grey bins and
//! repeat heavily, the degenerate case float vocabularies hang on elsewhere.

// Test helpers outside #[test] functions unwrap too: a failure is a test failure.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};

use larc_clustering::{Method, Params, Vocabulary, no_progress, train};
use larc_schemas::descriptors::DescriptorRow;
use larc_schemas::pixels::{PixelFormat, RgbImage, decode_rgb};

const DATASETS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/datasets");
const PATCH: usize = 32;

fn frames(dir: &str, every: usize) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(Path::new(DATASETS).join(dir))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
        .collect();
    // Numeric names (RTAB-Map) sort by number, the others by name.
    files.sort_by_key(|p| {
        let stem = p.file_stem().unwrap().to_string_lossy().into_owned();
        (stem.parse::<u64>().unwrap_or(0), stem)
    });
    files.into_iter().step_by(every).collect()
}

fn patch_histograms(img: &RgbImage, traversal: &str, frame: u32, out: &mut Vec<DescriptorRow>) {
    let (w, h) = (img.width as usize, img.height as usize);
    let grey = img.is_grey();
    let px = |x: usize, y: usize| {
        let i = 3 * (y * w + x);
        [img.pixels[i], img.pixels[i + 1], img.pixels[i + 2]]
    };
    let luma = |x: usize, y: usize| {
        let p = px(x, y);
        (f32::from(p[0]) + f32::from(p[1]) + f32::from(p[2])) / 3.0
    };
    let mut keypoint = 0;
    for py in (0..h.saturating_sub(PATCH)).step_by(PATCH * 2) {
        for px0 in (0..w.saturating_sub(PATCH)).step_by(PATCH * 2) {
            let mut colour = vec![0.0f32; 27];
            let mut edge = vec![0.0f32; 8];
            for y in py + 1..py + PATCH - 1 {
                for x in px0 + 1..px0 + PATCH - 1 {
                    let p = px(x, y);
                    let bin = |v: u8| usize::from(v) * 3 / 256;
                    colour[bin(p[0]) * 9 + bin(p[1]) * 3 + bin(p[2])] += 1.0;
                    let gx = luma(x + 1, y) - luma(x - 1, y);
                    let gy = luma(x, y + 1) - luma(x, y - 1);
                    let mag = (gx * gx + gy * gy).sqrt();
                    let angle = gy.atan2(gx) + std::f32::consts::PI;
                    edge[((angle / (2.0 * std::f32::consts::PI) * 8.0) as usize).min(7)] += mag;
                }
            }
            for (channel, mut values) in [("colour", colour), ("edge", edge)] {
                let sum: f32 = values.iter().sum();
                if sum > 0.0 {
                    values.iter_mut().for_each(|v| *v /= sum);
                } else {
                    values.iter_mut().for_each(|v| *v = 1.0 / 8.0);
                }
                out.push(DescriptorRow {
                    traversal: traversal.into(),
                    frame_index: frame,
                    keypoint,
                    channel: channel.into(),
                    values,
                    radius_px: PATCH as f32 / 2.0,
                    clipped: false,
                    grey,
                });
            }
            keypoint += 1;
        }
    }
}

fn descriptors(dir: &str, every: usize) -> Vec<DescriptorRow> {
    let mut out = Vec::new();
    for (i, f) in frames(dir, every).iter().enumerate() {
        let bytes = std::fs::read(f).unwrap();
        let img = decode_rgb(PixelFormat::Jpeg, 0, 0, &bytes).unwrap();
        patch_histograms(&img, dir, (i * every) as u32, &mut out);
    }
    out
}

#[test]
fn vocabularies_train_and_assign_on_every_shared_dataset() {
    larc_shared_data::require!();
    let sets = [
        ("gardens_point_walking/day_left", 10),
        ("gardens_point_walking/day_right", 10),
        ("gardens_point_walking/night_right", 10),
        ("rtabmap_samples/sequence", 4),
    ];
    let all: Vec<(&str, Vec<DescriptorRow>)> = sets
        .iter()
        .map(|&(d, every)| (d, descriptors(d, every)))
        .collect();
    let night = &all[2].1;
    assert!(night.iter().all(|r| r.grey));
    for (name, train_rows) in &all {
        assert!(train_rows.len() > 1000, "{name}: {}", train_rows.len());
        for method in [Method::Tree, Method::Residual] {
            let p = Params {
                method,
                k: 10,
                depth: 3,
                ..Params::default()
            };
            let v = train(train_rows, &p, &no_progress).unwrap();
            let rows = v.to_rows();
            let v = Vocabulary::from_rows(&rows, method, 10).unwrap();
            for (other, query) in &all {
                let words = v.assign(query).unwrap();
                assert_eq!(words.len(), query.len());
                for w in &words {
                    assert!(
                        !w.path.is_empty() && w.path.len() <= 3,
                        "{name} → {other}: {w:?}"
                    );
                }
                if other == name {
                    // The training descriptors reproduce the vocabulary's counts at level 1.
                    for node in rows.iter().filter(|r| r.level == 1) {
                        let n = words
                            .iter()
                            .filter(|w| w.channel == node.channel && w.path[0] == node.node)
                            .count();
                        assert_eq!(n as u64, node.count, "{name} {method}: {node:?}");
                    }
                }
            }
            // No empty node is kept and level 1 has between 1 and k nodes, also for the grey
            // night colour histograms.
            assert!(rows.iter().all(|r| r.count > 0));
            let colour_level1 = rows
                .iter()
                .filter(|r| r.channel == "colour" && r.level == 1)
                .count();
            assert!((1..=10).contains(&colour_level1));
        }
    }
}
