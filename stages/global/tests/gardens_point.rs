//! The whole-image channel on the real Gardens Point Walking frames (`day_left`, `day_right`,
//! `night_right`, 200 each; see `../shared/datasets/README.md`): query frame `t` shows the place
//! of reference frame `t`, and a match within ±2 frames counts (the usual tolerance).
//!
//! Single-image Recall@1 with the default parameters (recipe E) and the crate's own scoring
//! (`ShiftHog::score_matrix`, argmax per query; the frame index is used only by the metric).
//! The research prototype measured 0.765 (`day_left → day_right`), 0.815 (`day_right →
//! night_right`) and 0.395 (`day_left → night_right`); the bounds asserted are 0.6 for the first
//! two, so that the test guards against a broken recipe, not against rounding. The SAD baseline
//! on patch-normalised thumbnails (prototype: 0.485, 0.270, 0.065) must score lower, and the
//! per-query z-exp normalisation must keep every query's best location.

#![allow(clippy::unwrap_used, clippy::panic)] // helpers outside #[test] fns are test code too

use larc_global::{
    NormaliseParams, SeqSlam, SeqSlamParams, ShiftHog, ShiftHogParams, Thumbnail, ThumbnailParams,
    normalised,
};
use larc_schemas::pixels::{GrayImage, PixelFormat, compressed_dimensions, decode_gray};
use rayon::prelude::*;

const DATA: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../../shared/datasets/gardens_point_walking"
);
const FRAMES: usize = 200;
const TOLERANCE: usize = 2;

/// A traversal's JPEGs decoded to grey (the JPEG's luma, as larc's decode stage does).
fn load(traversal: &str) -> Vec<GrayImage> {
    (0..FRAMES)
        .into_par_iter()
        .map(|i| {
            let path = format!("{DATA}/{traversal}/Image{i:03}.jpg");
            let data = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
            let (w, h) = compressed_dimensions(PixelFormat::Jpeg, &data).unwrap();
            decode_gray(PixelFormat::Jpeg, w, h, &data).unwrap()
        })
        .collect()
}

/// The index of the largest value (the first of equal ones).
fn argmax<T: PartialOrd + Copy>(row: &[T]) -> usize {
    (0..row.len()).fold(0, |b, j| if row[j] > row[b] { j } else { b })
}

/// Recall@1 (±2 frames) of a row-major matrix, one row per query, higher = better.
fn recall(scores: &[f32], n: usize) -> f64 {
    let hits = scores
        .chunks_exact(n)
        .enumerate()
        .filter(|(t, row)| argmax(row).abs_diff(*t) <= TOLERANCE)
        .count();
    hits as f64 / (scores.len() / n) as f64
}

/// Recall@1 of online SeqSLAM over a row-major difference matrix.
fn seqslam_recall(differences: &[f32], n: usize) -> f64 {
    let mut s = SeqSlam::new(&SeqSlamParams::default(), n).unwrap();
    let mut scores = Vec::with_capacity(differences.len());
    for row in differences.chunks_exact(n) {
        scores.extend_from_slice(s.step(row).unwrap());
    }
    recall(&scores, n)
}

#[test]
fn shift_hog_recall_at_1_day_to_day_and_day_to_night() {
    larc_shared_data::require!();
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
    for d in desc.iter().flatten() {
        assert_eq!(d.values().len(), 3780);
    }
    let thumbs: Vec<_> = frames
        .iter()
        .map(|f| Thumbnail::all(f, &ThumbnailParams::default()).unwrap())
        .collect();
    println!(
        "decoded 600 frames in {:.2} s, shift-HOG descriptors in {:.2} s",
        decoded.as_secs_f64(),
        described.as_secs_f64()
    );

    // (reference, query, asserted lower bound of shift-HOG Recall@1, prototype's value)
    let pairs = [
        (0, 1, Some(0.6), 0.765),
        (1, 2, Some(0.6), 0.815),
        (0, 2, None, 0.395),
    ];
    for (r, q, bound, prototype) in pairs {
        let t = std::time::Instant::now();
        let refs = hog.references(&desc[r]).unwrap();
        let queries = hog.queries(&desc[q]).unwrap();
        let s = hog.score_matrix(&queries, &refs).unwrap();
        let matched = t.elapsed();
        let hog_r1 = recall(&s, FRAMES);

        let d = Thumbnail::sad_matrix(&thumbs[q], &thumbs[r]).unwrap();
        let neg: Vec<f32> = d.iter().map(|v| -v).collect();
        let sad_r1 = recall(&neg, FRAMES);
        let seq_r1 = seqslam_recall(&d, FRAMES);

        let label = format!("{} → {}", names[r], names[q]);
        println!(
            "{label:<24} shift-HOG R@1 {hog_r1:.3} (prototype {prototype:.3}) | SAD R@1 {sad_r1:.3} | SeqSLAM ds=10 R@1 {seq_r1:.3} | 40,000 pairs in {:.0} ms",
            matched.as_secs_f64() * 1e3
        );
        // Normalisation is per query and monotone: it keeps each query's best location.
        for row in s.chunks_exact(FRAMES) {
            let o = normalised(row, &NormaliseParams::default()).unwrap();
            assert_eq!(argmax(&o), argmax(row), "{label}");
            assert_eq!(o[argmax(row)], 1.0);
        }
        if let Some(bound) = bound {
            assert!(
                hog_r1 >= bound,
                "{label}: shift-HOG Recall@1 {hog_r1:.3} < {bound} (prototype {prototype})"
            );
            assert!(
                hog_r1 > sad_r1,
                "{label}: shift-HOG {hog_r1:.3} does not beat the SAD baseline {sad_r1:.3}"
            );
        }
    }
}

/// The regional (CoHOG) channel, day_left → day_right: the research prototype (a Python port of
/// CoHOG at 256 × 256) measured 0.815; the bound guards the recipe, not the rounding. Its
/// similarity matrix is also complementary to shift-HOG's: where they disagree, fusing them (a
/// sum of z-scores) finds more places than either.
#[test]
fn regional_recall_at_1_day_to_day_and_complements_shift_hog() {
    larc_shared_data::require!();
    let (map, day) = (load("day_left"), load("day_right"));
    let params = larc_global::RegionalParams::default();
    let describe = |frames: &[GrayImage]| -> Vec<larc_global::RegionalDescriptor> {
        frames
            .par_iter()
            .map_init(
                || larc_global::RegionalDescriber::new(&params).unwrap(),
                |d, f| d.describe(f).unwrap(),
            )
            .collect()
    };
    let (refs, queries) = (describe(&map), describe(&day));
    let regional: Vec<f32> = queries
        .par_iter()
        .flat_map_iter(|q| {
            let mut out = vec![0.0; refs.len()];
            q.query(&params).similarities(&refs, &mut out).unwrap();
            out
        })
        .collect();
    let r = recall(&regional, FRAMES);
    eprintln!("regional day_left → day_right Recall@1 {r:.3}");
    assert!(r >= 0.7, "{r}");

    let hog = ShiftHog::new(&ShiftHogParams::default()).unwrap();
    let hq = hog.queries(&hog.describe_all(&day).unwrap()).unwrap();
    let hr = hog.references(&hog.describe_all(&map).unwrap()).unwrap();
    let shift = hog.score_matrix(&hq, &hr).unwrap();
    let z = |row: &[f32]| -> Vec<f32> {
        let n = row.len() as f32;
        let mean = row.iter().sum::<f32>() / n;
        let sd = (row.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / n).sqrt();
        row.iter().map(|v| (v - mean) / sd).collect()
    };
    let fused: Vec<f32> = regional
        .chunks_exact(FRAMES)
        .zip(shift.chunks_exact(FRAMES))
        .flat_map(|(a, b)| {
            z(a).into_iter()
                .zip(z(b))
                .map(|(x, y)| x + y)
                .collect::<Vec<_>>()
        })
        .collect();
    let (f, s) = (recall(&fused, FRAMES), recall(&shift, FRAMES));
    eprintln!("shift-HOG {s:.3}, fused {f:.3}");
    assert!(f > r.max(s), "fused {f} vs regional {r}, shift-HOG {s}");
}

/// One channel of one Gardens Point pair, for the shortlist: the exact similarities (one row of
/// 200 a query), the map's compact codes and the queries'.
struct ShortlistCase {
    exact: Vec<f32>,
    codes: larc_global::shortlist::CompactCodes,
    queries: Vec<Vec<f32>>,
}

/// Each pair (day → day, day → night across the path and on it) as `(label, [shift-HOG,
/// regional])`.
fn shortlist_cases() -> Vec<(String, [ShortlistCase; 2])> {
    use larc_global::shortlist::{CompactCodes, RegionVocabulary, hog_code};
    let names = ["day_left", "day_right", "night_right"];
    let frames: Vec<Vec<GrayImage>> = names.iter().map(|t| load(t)).collect();
    let hog = ShiftHog::new(&ShiftHogParams::default()).unwrap();
    let desc: Vec<_> = frames
        .iter()
        .map(|f| hog.describe_all(f).unwrap())
        .collect();
    let params = larc_global::RegionalParams::default();
    let regional: Vec<Vec<larc_global::RegionalDescriptor>> = frames
        .iter()
        .map(|f| {
            f.par_iter()
                .map_init(
                    || larc_global::RegionalDescriber::new(&params).unwrap(),
                    |d, f| d.describe(f).unwrap(),
                )
                .collect()
        })
        .collect();
    [(0, 1), (1, 2), (0, 2)]
        .into_iter()
        .map(|(r, q)| {
            let refs = hog.references(&desc[r]).unwrap();
            let shift = ShortlistCase {
                exact: hog
                    .score_matrix(&hog.queries(&desc[q]).unwrap(), &refs)
                    .unwrap(),
                codes: CompactCodes::new(desc[r].iter().map(hog_code).collect()).unwrap(),
                queries: desc[q].iter().map(hog_code).collect(),
            };
            let mut exact = vec![0.0f32; FRAMES * FRAMES];
            for (row, d) in exact.chunks_exact_mut(FRAMES).zip(&regional[q]) {
                d.query(&params).similarities(&regional[r], row).unwrap();
            }
            let words = RegionVocabulary::learn(&regional[r].iter().collect::<Vec<_>>()).unwrap();
            let region = ShortlistCase {
                exact,
                codes: CompactCodes::new(regional[r].iter().map(|d| words.code(d)).collect())
                    .unwrap(),
                queries: regional[q].iter().map(|d| words.code(d)).collect(),
            };
            (format!("{} → {}", names[r], names[q]), [shift, region])
        })
        .collect()
}

/// How often the shortlist's compact codes keep each query's exhaustive best location among
/// their candidates, on the real frames, day → day and day → night, for both channels it
/// serves: with `K` candidates of the 200 locations, the share of queries whose exhaustively
/// best location (the argmax of the exact similarities) is among the codes' best `K`.
#[test]
fn the_shortlist_keeps_the_exhaustive_best_location() {
    larc_shared_data::require!();
    // The share of queries whose exact argmax is among the codes' best `k`.
    let kept = |c: &ShortlistCase, k: usize| {
        let hits = c
            .exact
            .chunks_exact(FRAMES)
            .zip(&c.queries)
            .filter(|(row, q)| c.codes.best(q, k).unwrap().contains(&(argmax(row) as u32)))
            .count();
        hits as f64 / c.queries.len() as f64
    };
    for (label, [shift, region]) in shortlist_cases() {
        let hog_kept = [10, 20, 50].map(|k| kept(&shift, k));
        let regional_kept = [10, 20, 50].map(|k| kept(&region, k));
        eprintln!(
            "{label:<24} exhaustive best among the codes' best 10/20/50: shift-HOG {:.3}/{:.3}/{:.3}, regional {:.3}/{:.3}/{:.3}",
            hog_kept[0],
            hog_kept[1],
            hog_kept[2],
            regional_kept[0],
            regional_kept[1],
            regional_kept[2]
        );
        // Measured: shift-HOG 0.705/0.795/0.915 (day → day), 0.865/0.935/0.990 (day → night
        // across the path), 0.480/0.620/0.835; regional (VLAD over 16 words learned from the
        // map) 0.895/0.940/0.970, 0.480/0.675/0.865, 0.585/0.740/0.915 (the regions' mean kept
        // 0.560/0.735/0.880, 0.320/0.515/0.770, 0.335/0.520/0.790). More candidates keep more,
        // and a quarter of the map keeps most.
        for kept in [hog_kept, regional_kept] {
            assert!(
                kept[0] <= kept[1] && kept[1] <= kept[2],
                "{label}: {kept:?}"
            );
            assert!(kept[2] >= 0.7, "{label}: {kept:?}");
        }
    }
}

/// The shortlist along a route ([`larc_global::shortlist::RouteCandidates`]: 10 candidates a
/// frame, the default frames followed) on the real frames: the share of queries whose
/// exhaustively best location is compared exactly, and how many locations of the 200 a query is
/// compared with. Measured: shift-HOG 0.995 (144 locations), 0.995 (130), 0.990 (141);
/// regional 0.990 (148), 0.960 (151), 0.975 (148): the frames before find what a frame's code
/// misses, but the codes are weak enough that the route compares most of a small map.
#[test]
fn the_route_shortlist_keeps_the_exhaustive_best_location() {
    use larc_global::shortlist::{RouteCandidates, ShortlistParams};
    larc_shared_data::require!();
    let follow = ShortlistParams::default().follow;
    let candidates = 10;
    // (share of queries whose exact argmax is compared, mean locations compared).
    let kept = |c: &ShortlistCase| {
        let mut route = RouteCandidates::new(follow);
        let (mut hits, mut compared) = (0, 0);
        for (i, (row, q)) in c.exact.chunks_exact(FRAMES).zip(&c.queries).enumerate() {
            let own = c.codes.best(q, candidates).unwrap();
            let set = route.push("query", i as u32, own, FRAMES);
            compared += set.len();
            hits += usize::from(set.contains(&(argmax(row) as u32)));
        }
        let n = c.queries.len() as f64;
        (hits as f64 / n, compared as f64 / n)
    };
    for (label, [shift, region]) in shortlist_cases() {
        let (hog_kept, regional_kept) = (kept(&shift), kept(&region));
        eprintln!(
            "{label:<24} exhaustive best compared along the route: shift-HOG {:.3} ({:.0} locations), regional {:.3} ({:.0})",
            hog_kept.0, hog_kept.1, regional_kept.0, regional_kept.1
        );
        for (share, compared) in [hog_kept, regional_kept] {
            assert!(share >= 0.9, "{label}: {hog_kept:?} {regional_kept:?}");
            assert!(compared < FRAMES as f64, "{label}: every location compared");
        }
    }
}
