//! Real data: Gardens Point Walking `day_left` (reference) → `day_right` (query), ±2 frames,
//! alone and in a combined map with the RTAB-Map loop sequence as a second route.
//!
//! The stage under test only filters, so the scores here come from the simplest image
//! similarity there is (normalised cross-correlation of 32×18 grey thumbnails), not from the
//! TF-IDF stage: weak single-image evidence, which is where temporal context must help.

#![allow(clippy::unwrap_used, clippy::panic)]

use larc_hmm::{Params, filter, learn};
use larc_schemas::TraversalCounts;
use larc_schemas::location_index::{LocationCatalog, LocationSpan};
use larc_schemas::pixels::{PixelFormat, decode_gray};
use larc_schemas::posteriors::RunKind;
use larc_schemas::scores::ScoreRow;

const GARDENS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../../shared/datasets/gardens_point_walking"
);
const W: usize = 32;
const H: usize = 18;

const RTABMAP: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../../shared/datasets/rtabmap_samples/sequence"
);

fn thumbnails(traversal: &str) -> Vec<Vec<f64>> {
    (0..200)
        .map(|i| thumbnail(&format!("{GARDENS}/{traversal}/Image{i:03}.jpg")))
        .collect()
}

/// A 32×18 grey thumbnail, zero mean and unit norm, so a dot product is the NCC.
fn thumbnail(path: &str) -> Vec<f64> {
    let data = std::fs::read(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let img = decode_gray(PixelFormat::Jpeg, 0, 0, &data).unwrap();
    let (w, h) = (img.width as usize, img.height as usize);
    let mut t = vec![0.0; W * H];
    let mut count = vec![0.0; W * H];
    for y in 0..h {
        for x in 0..w {
            let k = (y * H / h) * W + x * W / w;
            t[k] += f64::from(img.pixels[y * w + x]);
            count[k] += 1.0;
        }
    }
    for (v, c) in t.iter_mut().zip(&count) {
        *v /= c;
    }
    let mean = t.iter().sum::<f64>() / t.len() as f64;
    let norm = t.iter().map(|v| (v - mean).powi(2)).sum::<f64>().sqrt();
    t.iter().map(|v| (v - mean) / norm).collect()
}

/// Score rows of every query thumbnail against every location thumbnail (NCC, positive only).
fn ncc_scores(
    query_traversal: &str,
    queries: &[Vec<f64>],
    refs: &[(String, u32, Vec<f64>)],
) -> Vec<ScoreRow> {
    let mut rows = Vec::new();
    for (q, qt) in queries.iter().enumerate() {
        for (l, (traversal, frame, r)) in refs.iter().enumerate() {
            let v = r.iter().zip(qt).map(|(a, b)| a * b).sum::<f64>();
            if v > 0.0 {
                rows.push(ScoreRow {
                    query_traversal: query_traversal.into(),
                    query: q as u32,
                    location: l as u32,
                    location_traversal: traversal.clone(),
                    location_frame: *frame,
                    score: v,
                    rank: 0,
                });
            }
        }
    }
    rows
}

fn recall(estimates: impl Iterator<Item = (u32, u32)>) -> f64 {
    let v: Vec<bool> = estimates.map(|(q, l)| q.abs_diff(l) <= 2).collect();
    v.iter().filter(|&&c| c).count() as f64 / v.len() as f64
}

#[test]
fn filtering_beats_single_images_on_gardens_point() {
    larc_shared_data::require!();
    let refs = thumbnails("day_left");
    let queries = thumbnails("day_right");
    let catalog = LocationCatalog::new(
        (0..200)
            .map(|f| LocationSpan {
                traversal: "day_left".into(),
                first_frame: f,
                last_frame: f,
                label: None,
            })
            .collect(),
    );
    let mut rows = Vec::new();
    let mut single = Vec::new();
    for (q, qt) in queries.iter().enumerate() {
        let s: Vec<f64> = refs
            .iter()
            .map(|r| r.iter().zip(qt).map(|(a, b)| a * b).sum::<f64>().max(0.0))
            .collect();
        let best = (0..200).fold(0, |b, i| if s[i] > s[b] { i } else { b });
        single.push((q as u32, best as u32));
        for (l, &v) in s.iter().enumerate() {
            if v > 0.0 {
                rows.push(ScoreRow {
                    query_traversal: "day_right".into(),
                    query: q as u32,
                    location: l as u32,
                    location_traversal: "day_left".into(),
                    location_frame: l as u32,
                    score: v,
                    rank: 0,
                });
            }
        }
    }
    let counts = TraversalCounts::from([("day_right".to_owned(), 200)]);
    let route_recall = |params: &Params| {
        let params = Params {
            multistart: false,
            ..params.clone()
        };
        let out = filter(&rows, &catalog, &counts, &params).unwrap();
        assert!(out.iter().all(|r| r.run == RunKind::Route));
        recall(out.iter().map(|r| (r.query, r.argmax)))
    };
    let single_r1 = recall(single.into_iter());
    let thesis_r1 = route_recall(&Params::default());
    // Default learning: the band and the jump.
    let model = learn(&rows, &catalog, &counts, &Params::default()).unwrap();
    let learned_r1 = route_recall(&model.params);
    // Calibration learning too: a higher likelihood, but a sharper observation that follows
    // single-frame matches (the reason it is off by default).
    let with_calibration = Params {
        learn: Some(larc_hmm::LearnParams {
            learn_beta: true,
            learn_floor: true,
            ..Default::default()
        }),
        ..Params::default()
    };
    let calibrated = learn(&rows, &catalog, &counts, &with_calibration).unwrap();
    let calibrated_r1 = route_recall(&calibrated.params);
    println!(
        "Gardens Point day_left → day_right, ±2 frames, thumbnail NCC scores: single-image Recall@1 {single_r1:.3}, filtered with the thesis' O and T {thesis_r1:.3}, with the learned band {learned_r1:.3}, with band and calibration learned {calibrated_r1:.3}"
    );
    for m in [&model, &calibrated] {
        println!(
            "learned: transition {:?} from {}, jump {:.4}, beta {:.2}, floor {:.3e}, ℓ {:.1} → {:.1} in {} iterations",
            m.params
                .transition
                .iter()
                .map(|w| (w * 1000.0).round() / 1000.0)
                .collect::<Vec<_>>(),
            m.params.transition_start,
            m.params.jump,
            m.params.beta,
            m.params.floor,
            m.initial_log_likelihood,
            m.log_likelihood,
            m.iterations
        );
    }
    assert!(thesis_r1 > single_r1 + 0.3, "{thesis_r1} vs {single_r1}");
    assert!(learned_r1 >= thesis_r1, "{learned_r1} vs {thesis_r1}");
    assert!(calibrated.log_likelihood > model.log_likelihood);
}

/// The combined setting (thesis §4.3): Gardens Point `day_left` and the RTAB-Map loop as two
/// routes of one map, block-diagonal O and T. `day_right` queries must stay on `day_left`, and
/// the RTAB-Map sequence queried against itself must stay on its own route.
#[test]
fn combined_map_keeps_each_query_on_its_own_route() {
    larc_shared_data::require!();
    let mut refs: Vec<(String, u32, Vec<f64>)> = thumbnails("day_left")
        .into_iter()
        .enumerate()
        .map(|(f, t)| ("day_left".to_owned(), f as u32, t))
        .collect();
    let rtab: Vec<Vec<f64>> = (1..=84)
        .map(|i| thumbnail(&format!("{RTABMAP}/{i}.jpg")))
        .collect();
    refs.extend(
        rtab.iter()
            .enumerate()
            .map(|(f, t)| ("rtabmap".to_owned(), f as u32, t.clone())),
    );
    let catalog = LocationCatalog::new(
        refs.iter()
            .map(|(t, f, _)| LocationSpan {
                traversal: t.clone(),
                first_frame: *f,
                last_frame: *f,
                label: None,
            })
            .collect(),
    );
    assert_eq!(catalog.routes(), vec![0..200, 200..284]);
    let mut rows = ncc_scores("day_right", &thumbnails("day_right"), &refs);
    rows.extend(ncc_scores("rtabmap_query", &rtab, &refs));
    let counts = TraversalCounts::from([
        ("day_right".to_owned(), 200),
        ("rtabmap_query".to_owned(), 84),
    ]);
    let params = Params::default();
    let out = filter(&rows, &catalog, &counts, &params).unwrap();
    let share = |traversal: &str,
                 run: RunKind,
                 pred: &dyn Fn(&larc_schemas::posteriors::PosteriorRow) -> bool| {
        let v: Vec<_> = out
            .iter()
            .filter(|r| r.query_traversal == traversal && r.run == run)
            .collect();
        v.iter().filter(|r| pred(r)).count() as f64 / v.len() as f64
    };
    let gp_recall = share("day_right", RunKind::Route, &|r| {
        r.argmax_traversal == "day_left" && r.query.abs_diff(r.argmax_frame) <= 2
    });
    let gp_misses = share("day_right", RunKind::Multistart, &|r| {
        r.argmax_traversal != "day_left"
    });
    let rtab_misses = share("rtabmap_query", RunKind::Multistart, &|r| {
        r.argmax_traversal != "rtabmap"
    });
    let rtab_recall = share("rtabmap_query", RunKind::Route, &|r| {
        r.argmax_traversal == "rtabmap" && r.query.abs_diff(r.argmax_frame) <= 2
    });
    println!(
        "combined map (day_left + rtabmap): day_right route Recall@1 {gp_recall:.3}, multistart misses {gp_misses:.3}; rtabmap self-query route Recall@1 {rtab_recall:.3}, multistart misses {rtab_misses:.3}"
    );
    assert!(gp_recall > 0.8, "{gp_recall}");
    assert!(
        gp_misses < 0.05 && rtab_misses < 0.05,
        "{gp_misses} {rtab_misses}"
    );
}
