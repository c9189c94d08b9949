//! Retrieval metrics against definitions computed by hand on small score matrices (ties,
//! all-equal scores, queries without matches), ROC AUC against the brute-force
//! `P(s⁺ > s⁻) + ½ P(s⁺ = s⁻)` over every pair, and the real RTAB-Map ground-truth image.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;

use larc_metrics::retrieval::{
    GroundTruth, Params, QueryUniverse, evaluate, kidnap, kidnap_partition,
};
use larc_schemas::TraversalCounts;
use larc_schemas::location_index::{LocationCatalog, LocationSpan};
use larc_schemas::scores::ScoreRow;
use proptest::prelude::*;

fn images(traversal: &str, n: u32) -> LocationCatalog {
    LocationCatalog::new(
        (0..n)
            .map(|f| LocationSpan {
                traversal: traversal.into(),
                first_frame: f,
                last_frame: f,
                label: None,
            })
            .collect(),
    )
}

fn row(cat: &LocationCatalog, qt: &str, q: u32, loc: u32, score: f64) -> ScoreRow {
    let s = cat.get(loc).unwrap();
    ScoreRow {
        query_traversal: qt.into(),
        query: q,
        location: loc,
        location_traversal: s.traversal.clone(),
        location_frame: s.first_frame,
        score,
        rank: 0,
    }
}

fn frames(items: &[(&str, u32)]) -> QueryUniverse {
    QueryUniverse::Frames(
        items
            .iter()
            .map(|(t, n)| ((*t).to_owned(), *n))
            .collect::<TraversalCounts>(),
    )
}

fn aligned(tolerance: u32, q: &str, r: &str) -> GroundTruth {
    GroundTruth::FrameAligned {
        tolerance,
        reference: [(q.to_owned(), r.to_owned())].into(),
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

/// 3 query frames against 4 image locations, frame-aligned ±0 (q_i ↔ r_i):
/// q0: r0 0.9 (true), r1 0.5; q1: r0 0.7, r1 0.7 (true, tied, loses on id), r2 0.1;
/// q2: no rows (its true match r2 is unscored).
fn small() -> (LocationCatalog, Vec<ScoreRow>) {
    let cat = images("r", 4);
    let rows = vec![
        row(&cat, "q", 0, 0, 0.9),
        row(&cat, "q", 0, 1, 0.5),
        row(&cat, "q", 1, 0, 0.7),
        row(&cat, "q", 1, 1, 0.7),
        row(&cat, "q", 1, 2, 0.1),
    ];
    (cat, rows)
}

#[test]
fn hand_computed_matrix_with_ties_and_an_unscored_query() {
    let (cat, rows) = small();
    let e = evaluate(
        &rows,
        &cat,
        &frames(&[("q", 3)]),
        &aligned(0, "q", "r"),
        &Params::default(),
        None,
    )
    .unwrap();
    let r = &e.report;
    assert_eq!((r.queries, r.locations), (3, 4));
    assert_eq!(r.queries_without_match, 0);
    assert_eq!(r.queries_without_scores, 1);
    assert!(close(r.recall_at_1, 1.0 / 3.0));
    assert!(close(r.recall_at_5, 2.0 / 3.0));
    assert_eq!(r.recall_at_k[1].hits, 2);
    // 12 pairs: 3 positive (0.9, 0.7, unscored 0), 9 negative (0.5, 0.7, 0.1, six 0s).
    // Positive 0.9 beats 9; 0.7 beats 8 and ties 1; 0 ties 6: (9 + 8.5 + 3) / 27.
    assert_eq!((r.positive_pairs, r.negative_pairs), (3, 9));
    assert!(close(r.roc_auc.unwrap(), 20.5 / 27.0));
    // Best matches: q0 0.9 correct, q1 0.7 wrong; 3 queries have a match.
    // AP = (1/3 − 0) · 1 + (1/3 − 1/3) · ½ = 1/3; recall at 100 % precision 1/3.
    assert!(close(r.pr_auc.unwrap(), 1.0 / 3.0));
    assert!(close(r.recall_at_100p.unwrap(), 1.0 / 3.0));
    assert_eq!(r.tolerance, Some(0));
    assert_eq!(r.query_traversals, vec!["q".to_owned()]);
    assert_eq!(r.reference_traversals, vec!["r".to_owned()]);
    // ROC: (0,0), then per threshold 0.9, 0.7, 0.5, 0.1, 0 → ends at (1,1).
    let pts: Vec<(f64, f64)> = e.roc.iter().map(|p| (p.x, p.y)).collect();
    let want = [
        (0.0, 0.0),
        (0.0, 1.0 / 3.0),
        (1.0 / 9.0, 2.0 / 3.0),
        (2.0 / 9.0, 2.0 / 3.0),
        (3.0 / 9.0, 2.0 / 3.0),
        (1.0, 1.0),
    ];
    assert_eq!(pts.len(), want.len());
    for (p, w) in pts.iter().zip(want) {
        assert!(close(p.0, w.0) && close(p.1, w.1), "{pts:?}");
    }
    // Rows carry the denominators, tolerance and roles.
    let r1 = e
        .rows
        .iter()
        .find(|m| m.metric == "recall_at_k" && m.k == Some(1))
        .unwrap();
    assert_eq!(
        (r1.numerator, r1.denominator, r1.tolerance),
        (Some(1), Some(3), Some(0))
    );
    assert_eq!(r1.query_traversal.as_deref(), Some("q"));
    assert_eq!(r1.reference.as_deref(), Some("r"));
    assert!(r1.note.as_deref().unwrap().contains("forced-choice"));
    let auc = e.rows.iter().find(|m| m.metric == "roc_auc").unwrap();
    assert_eq!((auc.numerator, auc.denominator), (Some(3), Some(12)));
    assert!(
        e.rows
            .iter()
            .any(|m| m.metric == "roc_curve" && m.x == Some(1.0))
    );
}

#[test]
fn tolerance_widens_the_matches() {
    let (cat, rows) = small();
    let e = evaluate(
        &rows,
        &cat,
        &frames(&[("q", 3)]),
        &aligned(1, "q", "r"),
        &Params::default(),
        None,
    )
    .unwrap();
    // ±1: q0 ↔ r0,r1; q1 ↔ r0,r1,r2; q2 ↔ r1,r2,r3. Rank-1 answers r0, r0: both correct.
    assert!(close(e.report.recall_at_1, 2.0 / 3.0));
    assert_eq!(e.report.positive_pairs, 8);
    // Positives: q0 {0.9, 0.5}, q1 {0.7, 0.7, 0.1}, q2 {0, 0, 0}; negatives: q0 r2,r3 (0, 0),
    // q1 r3 (0), q2 r0 (0). Every positive > 0 beats all 4 negatives (5·4 = 20); the three
    // zero positives tie the 4 zero negatives (3·4·½ = 6): 26 / 32.
    assert!(close(e.report.roc_auc.unwrap(), 26.0 / 32.0));
    assert!(close(e.report.recall_at_100p.unwrap(), 2.0 / 3.0));
    assert!(close(e.report.pr_auc.unwrap(), 2.0 / 3.0));
}

#[test]
fn all_equal_scores_give_half() {
    let cat = images("r", 5);
    let mut rows = Vec::new();
    for q in 0..5 {
        for l in 0..5 {
            rows.push(row(&cat, "q", q, l, 1.0));
        }
    }
    let e = evaluate(
        &rows,
        &cat,
        &frames(&[("q", 5)]),
        &aligned(0, "q", "r"),
        &Params::default(),
        None,
    )
    .unwrap();
    assert_eq!(e.report.roc_auc, Some(0.5));
    // All tied: ranks by location id, so only q0's rank-1 (r0) is right.
    assert!(close(e.report.recall_at_1, 0.2));
    // One threshold accepts all five answers: precision 1/5 at recall 1/5.
    assert!(close(e.report.pr_auc.unwrap(), 0.04));
    assert_eq!(e.report.recall_at_100p, Some(0.0));
    // Nothing scored at all: every pair ties at 0.
    let e = evaluate(
        &[],
        &cat,
        &frames(&[("q", 5)]),
        &aligned(0, "q", "r"),
        &Params::default(),
        None,
    )
    .unwrap();
    assert_eq!(e.report.roc_auc, Some(0.5));
    assert_eq!(e.report.recall_at_1, 0.0);
    assert_eq!(e.report.queries_without_scores, 5);
    assert_eq!(e.report.pr_auc, Some(0.0));
}

#[test]
fn queries_without_a_match_are_misses_and_counted() {
    // Loop closure: queries 0–2 are first visits, 3–5 revisit 0–2.
    let cat = images("seq", 6);
    let mut matches = BTreeMap::new();
    for q in 3..6u32 {
        matches.insert(("seq".to_owned(), q), vec![("seq".to_owned(), q - 3)]);
    }
    let truth = GroundTruth::Table { matches };
    let mut rows = Vec::new();
    for q in 0..6u32 {
        // Every query's best row is location (q + 3) % 6 … except revisits score their place.
        let best = if q >= 3 { q - 3 } else { (q + 1) % 3 };
        rows.push(row(&cat, "seq", q, best, 2.0));
        rows.push(row(&cat, "seq", q, 5, 1.0));
    }
    let e = evaluate(
        &rows,
        &cat,
        &frames(&[("seq", 6)]),
        &truth,
        &Params::default(),
        None,
    )
    .unwrap();
    let r = &e.report;
    assert_eq!(r.queries_without_match, 3);
    assert!(close(r.recall_at_1, 0.5), "denominator is all 6 queries");
    assert!(close(r.recall_at_20, 0.5));
    // PR: six answers at 2.0, three correct, three queries have a match: P ½ at R 1.
    assert!(close(r.pr_auc.unwrap(), 0.5));
    assert_eq!(r.recall_at_100p, Some(0.0));
    let m = e
        .rows
        .iter()
        .find(|m| m.metric == "queries_without_match")
        .unwrap();
    assert_eq!((m.value, m.denominator), (3.0, Some(6)));
    assert!(
        m.note
            .as_deref()
            .unwrap()
            .contains("3 queries without a match")
    );
    // With no match anywhere PR is undefined and ROC has no positives.
    let e = evaluate(
        &rows,
        &cat,
        &frames(&[("seq", 6)]),
        &GroundTruth::Table {
            matches: BTreeMap::new(),
        },
        &Params::default(),
        None,
    )
    .unwrap();
    assert_eq!((e.report.roc_auc, e.report.pr_auc), (None, None));
    assert!(
        e.rows
            .iter()
            .any(|m| m.metric == "roc_auc" && m.value.is_nan())
    );
}

#[test]
fn window_locations_and_group_queries() {
    // Locations: windows of 10 frames of `ref` (0–9, 10–19, 20–24).
    let cat = LocationCatalog::new(
        [(0, 9), (10, 19), (20, 24)]
            .iter()
            .map(|&(a, b)| LocationSpan {
                traversal: "ref".into(),
                first_frame: a,
                last_frame: b,
                label: None,
            })
            .collect(),
    );
    let truth = aligned(2, "q", "ref");
    // Image query 11 (±2: frames 9–13) touches windows 0 and 1; query 15 only window 1.
    let rows = vec![row(&cat, "q", 11, 0, 1.0), row(&cat, "q", 15, 0, 1.0)];
    let e = evaluate(
        &rows,
        &cat,
        &frames(&[("q", 25)]),
        &truth,
        &Params::default(),
        None,
    )
    .unwrap();
    assert_eq!(e.report.recall_at_k[0].hits, 1);
    // Per query the matches are 1–2 windows: 5 frames near a boundary match two.
    assert_eq!(e.report.positive_pairs, 25 + 8);
    // Group queries: the same windows of `q`.
    let qcat = LocationCatalog::new(
        cat.spans()
            .iter()
            .map(|s| LocationSpan {
                traversal: "q".into(),
                ..s.clone()
            })
            .collect(),
    );
    let rows = vec![
        row(&cat, "q", 0, 0, 3.0),
        row(&cat, "q", 1, 0, 3.0),
        row(&cat, "q", 1, 1, 2.0),
    ];
    let e = evaluate(
        &rows,
        &cat,
        &QueryUniverse::Groups(qcat.clone()),
        &aligned(0, "q", "ref"),
        &Params::default(),
        None,
    )
    .unwrap();
    assert_eq!(e.report.queries, 3);
    assert!(close(e.report.recall_at_1, 1.0 / 3.0));
    assert!(close(e.report.recall_at_5, 2.0 / 3.0));
    // A group id the query catalogue does not have.
    let bad = vec![row(&cat, "q", 7, 0, 1.0)];
    let err = evaluate(
        &bad,
        &cat,
        &QueryUniverse::Groups(qcat),
        &aligned(0, "q", "ref"),
        &Params::default(),
        None,
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("row 0") && err.contains("3 query groups"),
        "{err}"
    );
}

#[test]
fn bad_rows_and_truth_are_named() {
    let (cat, mut rows) = small();
    let u = frames(&[("q", 3)]);
    let t = aligned(0, "q", "r");
    let p = Params::default();
    let mut r = rows.clone();
    r[2].location = 9;
    let err = evaluate(&r, &cat, &u, &t, &p, None)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("row 2") && err.contains("4 locations"),
        "{err}"
    );
    let mut r = rows.clone();
    r[1].location_frame = 3;
    let err = evaluate(&r, &cat, &u, &t, &p, None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("different indexes"), "{err}");
    rows.push(rows[0].clone());
    let err = evaluate(&rows, &cat, &u, &t, &p, None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("row 5") && err.contains("already"), "{err}");
    let (cat, rows) = small();
    let err = evaluate(&rows, &cat, &u, &aligned(0, "other", "r"), &p, None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("`q` has no reference"), "{err}");
    let err = evaluate(&rows, &cat, &frames(&[("q", 1)]), &t, &p, None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("frames 0..1"), "{err}");
}

#[test]
fn report_json_has_the_documented_fields() {
    let (cat, rows) = small();
    let e = evaluate(
        &rows,
        &cat,
        &frames(&[("q", 3)]),
        &aligned(2, "q", "r"),
        &Params::default(),
        None,
    )
    .unwrap();
    let v = serde_json::to_value(&e.report).unwrap();
    for key in [
        "recall_at_1",
        "recall_at_5",
        "roc_auc",
        "pr_auc",
        "recall_at_100p",
        "queries",
        "queries_without_match",
        "tolerance",
    ] {
        assert!(v.get(key).is_some(), "missing {key}: {v}");
    }
    assert_eq!(v["tolerance"], 2);
}

#[test]
fn rtabmap_ground_truth_image() {
    larc_shared_data::require!();
    let bytes = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/datasets/rtabmap_samples/samples_GT.bmp"
    ))
    .unwrap();
    let GroundTruth::Table { matches } =
        GroundTruth::from_match_bmp(&bytes, "sequence", "sequence").unwrap()
    else {
        panic!("not a table");
    };
    // Rows 0–39 are first visits; 40–79 match i−40 ± 2; 80–83 match i−80 ± 2 and i−40 ± 2.
    assert!((0..40).all(|q| !matches.contains_key(&("sequence".to_owned(), q))));
    let frames_of = |q: u32| -> Vec<u32> {
        matches[&("sequence".to_owned(), q)]
            .iter()
            .map(|m| m.1)
            .collect()
    };
    assert!(frames_of(50).contains(&10));
    assert!(frames_of(50).iter().all(|&f| (8..=12).contains(&f)));
    let f82 = frames_of(82);
    assert!(f82.contains(&2) && f82.contains(&42), "{f82:?}");
    // As metrics: 84 queries, 40 of them without a match.
    let cat = images("sequence", 84);
    let e = evaluate(
        &[],
        &cat,
        &frames(&[("sequence", 84)]),
        &GroundTruth::Table { matches },
        &Params::default(),
        None,
    )
    .unwrap();
    assert_eq!(e.report.queries_without_match, 40);
    assert!(GroundTruth::from_match_bmp(b"BMnot really", "a", "b").is_err());
}

#[test]
fn csv_ground_truth() {
    let t = GroundTruth::from_csv(
        "query,reference_frame,query_traversal,reference_traversal\n3,0,seq,seq\n3,1,seq,seq\n\n4,1,seq,seq\n",
    )
    .unwrap();
    let GroundTruth::Table { matches } = t else {
        panic!()
    };
    assert_eq!(
        matches[&("seq".to_owned(), 3)],
        vec![("seq".to_owned(), 0), ("seq".to_owned(), 1)]
    );
    assert_eq!(matches.len(), 2);
    let err = GroundTruth::from_csv("a,b\n1,2\n").unwrap_err().to_string();
    assert!(err.contains("no column `query_traversal`"), "{err}");
    let err = GroundTruth::from_csv(
        "query_traversal,query,reference_traversal,reference_frame\ns,x,s,1\n",
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("line 2") && err.contains("`x`"), "{err}");
}

#[test]
fn kidnapping_partitions() {
    // Two rooms, two panoramas each known; queries: one panorama per room.
    let locs = LocationCatalog::new(
        ["lab_a", "lab_b", "office_a", "office_b"]
            .iter()
            .map(|t| LocationSpan {
                traversal: (*t).into(),
                first_frame: 0,
                last_frame: 68,
                label: Some((*t).into()),
            })
            .collect(),
    );
    let queries = LocationCatalog::new(
        ["lab_c", "office_c"]
            .iter()
            .map(|t| LocationSpan {
                traversal: (*t).into(),
                first_frame: 0,
                last_frame: 68,
                label: Some((*t).into()),
            })
            .collect(),
    );
    let room = |s: &str| s.split('_').next().unwrap().to_owned();
    let loc_labels: Vec<String> = locs.spans().iter().map(|s| room(&s.traversal)).collect();
    let q_labels: Vec<String> = queries.spans().iter().map(|s| room(&s.traversal)).collect();
    let scores = vec![
        row(&locs, "lab_c", 0, 0, 5.0),
        row(&locs, "lab_c", 0, 2, 4.0),
        row(&locs, "lab_c", 0, 1, 1.0),
        // The office query picks a lab: a mismatch.
        row(&locs, "office_c", 1, 1, 3.0),
        row(&locs, "office_c", 1, 3, 2.0),
    ];
    let (p, rows, truth) =
        kidnap_partition("A known", &scores, &locs, &queries, &loc_labels, &q_labels).unwrap();
    assert_eq!((p.correct, p.queries), (1, 2));
    assert!(close(p.chance_correct, 1.0));
    // Positives: lab_c {5, 1}, office_c {2, 0}; negatives lab_c {4, 0}, office_c {3, 0}.
    // 5 beats all 4; 1 and 2 beat the 2 zeros; 0 ties the 2 zeros: (4 + 2 + 2 + 1) / 16.
    assert!(close(p.roc_auc.unwrap(), 9.0 / 16.0));
    assert!(rows.iter().all(|r| r.group.as_deref() == Some("A known")));
    // The truth it counted against: each query room's two known panoramas.
    assert_eq!(truth.locations("lab_c", 0), &[0, 1]);
    assert_eq!(truth.locations("office_c", 1), &[2, 3]);
    assert_eq!(truth.meta.description, "labels");
    let p2 = larc_metrics::retrieval::KidnapPartition {
        partition: "B known".into(),
        correct: 2,
        ..p.clone()
    };
    let (all, rows) = kidnap(vec![p, p2]);
    assert_eq!((all.correct, all.queries), (3, 4));
    assert!(close(all.accuracy, 0.75));
    assert_eq!(rows[0].numerator, Some(3));
}

/// Random sparse score matrices with many ties and random true pairs.
fn matrix() -> impl Strategy<Value = (u32, u32, Vec<Option<u8>>, Vec<bool>)> {
    (1u32..6, 1u32..7).prop_flat_map(|(q, n)| {
        let cells = (q * n) as usize;
        (
            Just(q),
            Just(n),
            prop::collection::vec(prop::option::weighted(0.6, 0u8..4), cells),
            prop::collection::vec(prop::bool::weighted(0.3), cells),
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(500))]

    #[test]
    fn roc_auc_and_recall_equal_brute_force((q, n, cells, truth) in matrix()) {
        let cat = images("r", n);
        let mut rows = Vec::new();
        let mut matches = BTreeMap::new();
        for qi in 0..q {
            for j in 0..n {
                let c = (qi * n + j) as usize;
                if let Some(s) = cells[c] {
                    rows.push(row(&cat, "q", qi, j, f64::from(s) * 0.5));
                }
                if truth[c] {
                    matches.entry(("q".to_owned(), qi)).or_insert_with(Vec::new).push(("r".to_owned(), j));
                }
            }
        }
        let table = GroundTruth::Table { matches };
        let e = evaluate(&rows, &cat, &frames(&[("q", q)]), &table, &Params::default(), None)
            .unwrap();
        // Brute force over all Q × N pairs, unscored = 0.
        let score = |c: usize| cells[c].map_or(0.0, |s| f64::from(s) * 0.5);
        let (mut pos, mut neg) = (Vec::new(), Vec::new());
        for (c, &t) in truth.iter().enumerate() {
            if t { pos.push(score(c)) } else { neg.push(score(c)) }
        }
        let mut wins = 0.0;
        for &p in &pos {
            for &m in &neg {
                wins += if p > m { 1.0 } else if p == m { 0.5 } else { 0.0 };
            }
        }
        let want = (!pos.is_empty() && !neg.is_empty()).then(|| wins / (pos.len() * neg.len()) as f64);
        match (e.report.roc_auc, want) {
            (Some(a), Some(b)) => prop_assert!((a - b).abs() < 1e-12, "{a} vs {b}"),
            (a, b) => prop_assert_eq!(a, b),
        }
        // Recall@K: rank the scored locations of each query (score desc, id asc).
        for k in [1u32, 2, 3] {
            let mut hits = 0;
            for qi in 0..q {
                let mut scored: Vec<(f64, u32)> = (0..n)
                    .filter(|&j| cells[(qi * n + j) as usize].is_some())
                    .map(|j| (score((qi * n + j) as usize), j))
                    .collect();
                scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
                if scored.iter().take(k as usize).any(|&(_, j)| truth[(qi * n + j) as usize]) {
                    hits += 1;
                }
            }
            let params = Params { ks: vec![k], ..Params::default() };
            let e = evaluate(&rows, &cat, &frames(&[("q", q)]), &table, &params, None).unwrap();
            prop_assert_eq!(e.report.recall_at_k[0].hits, hits);
        }
        // The ROC curve is monotone from (0,0) to (1,1) when both classes exist.
        if want.is_some() {
            let first = e.roc.first().unwrap();
            let last = e.roc.last().unwrap();
            prop_assert_eq!((first.x, first.y, last.x, last.y), (0.0, 0.0, 1.0, 1.0));
            for w in e.roc.windows(2) {
                prop_assert!(w[0].x <= w[1].x && w[0].y <= w[1].y);
            }
        }
    }
}

#[test]
fn window_kidnapping_with_frame_range_labels() {
    use larc_metrics::retrieval::frame_range_labels;
    // Gardens Point style: windows of 10 frames of `day_left` known, the same windows of
    // `day_right` as queries.
    let windows = |t: &str| {
        LocationCatalog::new(
            (0..4)
                .map(|w| LocationSpan {
                    traversal: t.into(),
                    first_frame: w * 10,
                    last_frame: w * 10 + 9,
                    label: None,
                })
                .collect(),
        )
    };
    let (locs, queries) = (windows("day_left"), windows("day_right"));
    let labels = frame_range_labels(&locs);
    assert_eq!(labels[1], "10-19");
    assert_eq!(frame_range_labels(&queries), labels);
    // Queries 0, 1, 3 choose their own window; query 2 chooses window 1.
    let scores = [(0, 0), (1, 1), (2, 1), (3, 3)]
        .iter()
        .map(|&(q, l)| row(&locs, "day_right", q, l, 1.0))
        .collect::<Vec<_>>();
    let (p, _, _) =
        kidnap_partition("left known", &scores, &locs, &queries, &labels, &labels).unwrap();
    assert_eq!((p.correct, p.queries), (3, 4));
    assert!(close(p.chance_correct, 1.0));
    // Positives: 3 at 1.0 and one (query 2, window 2) unscored; 12 negatives, one at 1.0.
    // (3 · (11 + ½) + 1 · (11 · ½)) / (4 · 12).
    assert!(close(p.roc_auc.unwrap(), (3.0 * 11.5 + 5.5) / 48.0));
}

/// The true matches the metrics use, by hand: frame-aligned ±1 along `r` for query frames of
/// `q`, clipped at the ends of the reference; a query traversal without a reference is an
/// error, as in the metrics; a table names its frames.
#[test]
fn true_matches_are_the_metrics_truth_per_query() {
    let cat = images("r", 5);
    let mut counts = TraversalCounts::new();
    counts.insert("q".into(), 3);
    let truth = GroundTruth::FrameAligned {
        tolerance: 1,
        reference: BTreeMap::from([("q".to_owned(), "r".to_owned())]),
    };
    let got = larc_metrics::truth::TruthTable::resolve(
        &truth,
        &cat,
        &QueryUniverse::Frames(counts.clone()),
    )
    .unwrap();
    let of = |t: &str, q: u32| got.locations(t, q).to_vec();
    assert_eq!(of("q", 0), vec![0, 1]);
    assert_eq!(of("q", 2), vec![1, 2, 3]);
    let mut with_other = counts.clone();
    with_other.insert("other".into(), 1);
    let err =
        larc_metrics::truth::TruthTable::resolve(&truth, &cat, &QueryUniverse::Frames(with_other))
            .unwrap_err();
    assert!(
        err.to_string().contains("`other` has no reference"),
        "{err}"
    );
    let table = GroundTruth::Table {
        matches: BTreeMap::from([(
            ("q".to_owned(), 1),
            vec![("r".to_owned(), 4), ("r".to_owned(), 0)],
        )]),
    };
    let got =
        larc_metrics::truth::TruthTable::resolve(&table, &cat, &QueryUniverse::Frames(counts))
            .unwrap();
    let q1 = got.row("q", 1).unwrap();
    assert_eq!(q1.locations, vec![0, 4]);
    assert_eq!((q1.first_frame, q1.last_frame), (1, 1));
    assert_eq!(got.rows().len(), 3, "every query has a row, matched or not");
}
