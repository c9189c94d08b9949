//! Route metrics against hand-computed cases.

#![allow(clippy::unwrap_used, clippy::panic)]

use std::collections::BTreeMap;

use larc_metrics::retrieval::{GroundTruth, QueryUniverse};
use larc_metrics::route::{BoxStats, evaluate, maxima_map, to_metric_rows};
use larc_metrics::truth::TruthTable;
use larc_schemas::TraversalCounts;
use larc_schemas::location_index::{LocationCatalog, LocationSpan};
use larc_schemas::posteriors::{PosteriorRow, RunKind};
use larc_schemas::scores::ScoreRow;

/// Reference `A`: 10 one-frame locations (ids 0..10); reference `B`: 5 (ids 10..15).
fn catalog() -> LocationCatalog {
    let span = |t: &str, f: u32| LocationSpan {
        traversal: t.into(),
        first_frame: f,
        last_frame: f,
        label: None,
    };
    LocationCatalog::new(
        (0..10)
            .map(|f| span("A", f))
            .chain((0..5).map(|f| span("B", f)))
            .collect(),
    )
}

fn row(
    qt: &str,
    run: RunKind,
    start: u32,
    step: u32,
    query: u32,
    argmax: u32,
    entropy: f64,
) -> PosteriorRow {
    PosteriorRow {
        query_traversal: qt.into(),
        run,
        start,
        step,
        query,
        argmax,
        argmax_traversal: String::new(),
        argmax_frame: 0,
        probability: 0.5,
        entropy,
        peak_entropy: entropy / 2.0,
        top_locations: vec![argmax],
        top_probabilities: vec![0.5],
        posterior: None,
    }
}

/// Frame-aligned ground truth ±`tolerance` along `settings`, resolved for the query
/// traversals of `counts` against `catalog`.
fn aligned(
    tolerance: u32,
    settings: &[(&str, &str)],
    catalog: &LocationCatalog,
    counts: &TraversalCounts,
) -> TruthTable {
    let truth = GroundTruth::FrameAligned {
        tolerance,
        reference: settings
            .iter()
            .map(|(q, r)| ((*q).to_owned(), (*r).to_owned()))
            .collect(),
    };
    TruthTable::resolve(&truth, catalog, &QueryUniverse::Frames(counts.clone())).unwrap()
}

fn truth() -> TruthTable {
    aligned(1, &[("qa", "A"), ("qb", "B")], &catalog(), &counts())
}

fn window(traversal: &str) -> LocationSpan {
    LocationSpan {
        traversal: traversal.into(),
        first_frame: 10,
        last_frame: 19,
        label: None,
    }
}

fn counts() -> TraversalCounts {
    TraversalCounts::from([("qa".to_owned(), 10), ("qb".to_owned(), 8)])
}

/// qa's route run: frames 2 (off by 3) and 7 (off by 2) are wrong, frame 4 lands in B (a miss).
/// qb's route run: all at the right place where there is one; frames 6 and 7 lie beyond B's
/// last frame + 1 and have no match at all.
fn route_rows() -> Vec<PosteriorRow> {
    let qa = [0, 1, 5, 3, 10, 5, 6, 9, 8, 9];
    let qb = [10, 11, 12, 13, 14, 14, 14, 14];
    let mut rows: Vec<PosteriorRow> = qa
        .iter()
        .enumerate()
        .map(|(q, &a)| {
            row(
                "qa",
                RunKind::Route,
                0,
                q as u32 + 1,
                q as u32,
                a,
                1.0 + q as f64,
            )
        })
        .collect();
    rows.extend(
        qb.iter()
            .enumerate()
            .map(|(q, &a)| row("qb", RunKind::Route, 0, q as u32 + 1, q as u32, a, 2.0)),
    );
    rows
}

#[test]
fn route_recall_misses_and_queries_without_a_match() {
    let rep = evaluate(&route_rows(), None, &catalog(), &counts(), &truth()).unwrap();
    let qa = &rep.traversals[0];
    assert_eq!(qa.query_traversal.as_deref(), Some("qa"));
    assert_eq!(qa.reference.as_deref(), Some("A"));
    assert_eq!(
        (qa.correct, qa.queries, qa.queries_without_match),
        (Some(7), 10, 0)
    );
    assert_eq!(qa.recall_at_1, Some(0.7));
    assert_eq!(qa.route_miss_fraction, Some(0.1));
    assert_eq!(qa.route_mean_entropy, Some(5.5));
    let qb = &rep.traversals[1];
    assert_eq!(
        (qb.correct, qb.queries, qb.queries_without_match),
        (Some(6), 8, 2)
    );
    assert_eq!(qb.recall_at_1, Some(0.75));
    // Pooled: 13 of 18.
    assert_eq!(
        (
            rep.all.correct,
            rep.all.queries,
            rep.all.queries_without_match
        ),
        (Some(13), 18, 2)
    );
    assert!((rep.all.recall_at_1.unwrap() - 13.0 / 18.0).abs() < 1e-15);
    assert_eq!(rep.all.route_miss_fraction, Some(1.0 / 18.0));
    assert_eq!(rep.all.lar_recall_at_1, None);
    assert!(rep.all.per_step.is_empty());
}

#[test]
fn multistart_steps_accuracy_misses_and_entropy_boxes() {
    let mut rows = route_rows();
    // qa, 3 starts × 2 steps (the last start has one step left).
    // step 1: start 0 → 0 ✓, start 1 → 12 (B: miss), start 2 → 2 ✓      acc 2/3, miss 1/3
    // step 2: start 0 → 1 ✓ (query 1), start 1 → 6 ✗ (query 2)           acc 1/2, miss 0
    let ms = [
        (0, 1, 0, 0, 8.0),
        (0, 2, 1, 1, 6.0),
        (1, 1, 1, 12, 9.0),
        (1, 2, 2, 6, 7.0),
        (2, 1, 2, 2, 10.0),
    ];
    for (start, step, query, argmax, h) in ms {
        rows.push(row(
            "qa",
            RunKind::Multistart,
            start,
            step,
            query,
            argmax,
            h,
        ));
    }
    let rep = evaluate(&rows, None, &catalog(), &counts(), &truth()).unwrap();
    let qa = &rep.traversals[0];
    assert_eq!(qa.steps, vec![1, 2]);
    assert_eq!(qa.per_step[0].runs, 3);
    assert!((qa.accuracy[0] - 2.0 / 3.0).abs() < 1e-15);
    assert_eq!(qa.accuracy[1], 0.5);
    assert!((qa.miss_fraction[0] - 1.0 / 3.0).abs() < 1e-15);
    assert_eq!(qa.miss_fraction[1], 0.0);
    assert_eq!(qa.mean_entropy, vec![9.0, 6.5]);
    assert_eq!(qa.per_step[0].entropy.median, 9.0);
    assert_eq!(qa.per_step[0].peak_entropy_mean, 4.5);
    // qb has no multistart rows; the pooled steps are qa's.
    assert!(rep.traversals[1].per_step.is_empty());
    assert_eq!(rep.all.accuracy, qa.accuracy);

    let maxima = maxima_map(&rows, &catalog(), &truth()).unwrap();
    assert_eq!(maxima.len(), 5);
    assert_eq!(
        (
            maxima[2].start,
            maxima[2].step,
            maxima[2].argmax_traversal.as_str(),
            maxima[2].argmax_frame,
            maxima[2].miss
        ),
        (1, 1, "B", 2, true)
    );
    assert!(maxima[0].correct && !maxima[3].correct);

    let json = serde_json::to_value(&rep).unwrap();
    for key in [
        "recall_at_1",
        "lar_recall_at_1",
        "accuracy",
        "mean_entropy",
        "miss_fraction",
        "tolerance",
        "traversals",
    ] {
        assert!(json.get(key).is_some(), "{key} missing from {json}");
    }
    assert_eq!(json["accuracy"][1], 0.5);

    let metrics = to_metric_rows(&rep);
    let acc = metrics
        .iter()
        .find(|m| {
            m.metric == "multistart_accuracy"
                && m.step == Some(1)
                && m.query_traversal.as_deref() == Some("qa")
        })
        .unwrap();
    assert_eq!(
        (acc.numerator, acc.denominator, acc.tolerance),
        (Some(2), Some(3), Some(1))
    );
    assert_eq!(acc.reference.as_deref(), Some("A"));
    let pooled = metrics
        .iter()
        .find(|m| m.metric == "route_recall_at_1" && m.group.as_deref() == Some("all"))
        .unwrap();
    assert_eq!(
        (pooled.numerator, pooled.denominator, pooled.k),
        (Some(13), Some(18), Some(1))
    );
    assert!(
        pooled
            .note
            .as_deref()
            .unwrap()
            .contains("2 queries without a match")
    );
}

#[test]
fn single_image_lar_recall_from_scores_with_ties_by_location() {
    let score = |q: u32, l: u32, s: f64| ScoreRow {
        query_traversal: "qa".into(),
        query: q,
        location: l,
        location_traversal: "A".into(),
        location_frame: l,
        score: s,
        rank: 0,
    };
    // Frame 0: best 0 ✓. Frame 1: tie between 5 and 1, the lower id (1) wins ✓.
    // Frame 2: best 7 ✗. Frame 3: no scores ✗. Frames 4..10: none.
    let scores = vec![
        score(0, 0, 3.0),
        score(0, 4, 1.0),
        score(1, 5, 2.0),
        score(1, 1, 2.0),
        score(2, 7, 5.0),
        score(2, 2, 4.0),
    ];
    let rows: Vec<PosteriorRow> = route_rows()
        .into_iter()
        .filter(|r| r.query_traversal == "qa")
        .collect();
    let rep = evaluate(&rows, Some(&scores), &catalog(), &counts(), &truth()).unwrap();
    let qa = &rep.traversals[0];
    assert_eq!((qa.lar_correct, qa.lar_recall_at_1), (Some(2), Some(0.2)));
    assert_eq!(rep.all.lar_recall_at_1, Some(0.2));
    assert_eq!(rep.traversals.len(), 1);
}

#[test]
fn box_stats_by_hand() {
    let v = [5.0, 1.0, 2.0, 3.0, 4.0, 100.0, 6.0, 7.0, 8.0, 9.0];
    let b = BoxStats::of(&v);
    assert_eq!((b.count, b.min, b.max), (10, 1.0, 100.0));
    assert_eq!((b.q1, b.median, b.q3), (3.25, 5.5, 7.75));
    assert_eq!((b.whisker_low, b.whisker_high), (1.0, 9.0));
    assert_eq!(b.outliers, vec![100.0]);
    assert_eq!(b.mean, 14.5);
    let var = v.iter().map(|x| (x - 14.5f64).powi(2)).sum::<f64>() / 9.0;
    assert!((b.std - var.sqrt()).abs() < 1e-12);
    assert_eq!(BoxStats::of(&[2.0]).std, 0.0);
    assert_eq!(BoxStats::of(&[]).count, 0);
}

#[test]
fn window_locations_match_within_the_tolerance_of_their_frames() {
    // Location 0 is frames 10-19 of R, location 1 the same frames of S.
    let cat = LocationCatalog::new(vec![window("R"), window("S")]);
    let counts = TraversalCounts::from([("Q".to_owned(), 30)]);
    let truth = aligned(2, &[("Q", "R")], &cat, &counts);
    assert!(truth.is_match("Q", 8, 0) && truth.is_match("Q", 21, 0));
    assert!(!truth.is_match("Q", 7, 0) && !truth.is_match("Q", 22, 0));
    assert!(!truth.is_match("Q", 12, 1), "S is not Q's setting");
    assert_eq!(truth.locations("Q", 12), &[0]);
}

#[test]
fn a_table_of_matches_replaces_frame_alignment() {
    let mut matches = BTreeMap::new();
    matches.insert(
        ("q".to_owned(), 5),
        vec![("R".to_owned(), 12), ("R".to_owned(), 13)],
    );
    matches.insert(("q".to_owned(), 6), vec![("R".to_owned(), 30)]);
    let cat = LocationCatalog::new(vec![window("R")]);
    let counts = TraversalCounts::from([("q".to_owned(), 13), ("other".to_owned(), 6)]);
    let truth = TruthTable::resolve(
        &GroundTruth::Table { matches },
        &cat,
        &QueryUniverse::Frames(counts),
    )
    .unwrap();
    assert!(truth.is_match("q", 5, 0), "frame 5 shows frames 12-13");
    assert!(!truth.is_match("q", 6, 0), "frame 6 shows frame 30 only");
    assert!(
        !truth.is_match("q", 12, 0),
        "no entry: no match, whatever the frame numbers"
    );
    assert!(!truth.is_match("other", 5, 0));
    assert_eq!(
        truth.reference("q"),
        Some("R"),
        "the setting of its matches"
    );
    assert_eq!(truth.meta.tolerance, None);
}

#[test]
fn inputs_that_do_not_fit_are_refused() {
    let rows = route_rows();
    let only = TraversalCounts::from([("qa".to_owned(), 10)]);
    let only_qa = aligned(1, &[("qa", "A")], &catalog(), &only);
    let err = evaluate(&rows, None, &catalog(), &counts(), &only_qa)
        .unwrap_err()
        .to_string();
    assert!(err.contains("`qb`") && err.contains("qa → A"), "{err}");
    let mut gap = rows.clone();
    gap.remove(3);
    let err = evaluate(&gap, None, &catalog(), &counts(), &truth())
        .unwrap_err()
        .to_string();
    assert!(err.contains("no row for query frame 3"), "{err}");
    let mut dup = rows.clone();
    dup.push(rows[0].clone());
    assert!(evaluate(&dup, None, &catalog(), &counts(), &truth()).is_err());
    let mut far = rows;
    far[0].argmax = 99;
    let err = evaluate(&far, None, &catalog(), &counts(), &truth())
        .unwrap_err()
        .to_string();
    assert!(err.contains("not in the catalogue"), "{err}");
    let few = TraversalCounts::from([("qa".to_owned(), 10)]);
    assert!(evaluate(&route_rows(), None, &catalog(), &few, &truth()).is_err());
}
