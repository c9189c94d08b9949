//! The index formulas (thesis eq. 3.1–3.4), each normalisation, self-scores and groupings,
//! checked against values computed by hand on tiny examples.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use larc_schemas::TraversalCounts;
use larc_schemas::location_index::Term;
use larc_schemas::words::WordRow;
use larc_tfidf::{
    Grouping, IndexParams, Norm, Queries, ScoreParams, Scorer, TfidfIndex, Timestamps,
};

const A: u32 = 1;
const B: u32 = 2;
const C: u32 = 3;
const D: u32 = 4;

fn word(traversal: &str, frame: u32, channel: &str, path: &[u32]) -> WordRow {
    WordRow {
        traversal: traversal.into(),
        frame_index: frame,
        keypoint: 0,
        channel: channel.into(),
        path: path.to_vec(),
    }
}

fn frames(traversal: &str, frames: &[&[u32]]) -> Vec<WordRow> {
    frames
        .iter()
        .enumerate()
        .flat_map(|(f, ids)| {
            ids.iter()
                .map(move |&id| word(traversal, f as u32, "c", &[id]))
        })
        .collect()
}

fn counts(items: &[(&str, u32)]) -> TraversalCounts {
    items.iter().map(|(t, n)| ((*t).to_owned(), *n)).collect()
}

fn t(id: u32) -> Term {
    Term::new(0, 1, id)
}

/// Location 0: A A B D; location 1: A C; location 2: B B B C A.
fn three_locations() -> TfidfIndex {
    let words = frames("ref", &[&[A, A, B, D], &[A, C], &[B, B, B, C, A]]);
    TfidfIndex::build(
        &words,
        &counts(&[("ref", 3)]),
        None,
        &IndexParams::default(),
    )
    .unwrap()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

#[test]
fn tf_idf_and_weights_by_hand() {
    let ix = three_locations();
    let (l15, l3) = (1.5f64.ln(), 3f64.ln());
    // n_A = 3, n_B = 2, n_C = 2, n_D = 1 of N = 3.
    assert_eq!(ix.idf(t(A)), Some(0.0));
    assert!(close(ix.idf(t(B)).unwrap(), l15));
    assert!(close(ix.idf(t(C)).unwrap(), l15));
    assert!(close(ix.idf(t(D)).unwrap(), l3));
    assert_eq!(ix.idf(t(9)), None);
    assert_eq!(ix.document_frequency(t(A)), 3);
    // TF = freq / max freq of the location (eq. 3.1).
    assert_eq!(ix.tf(0, t(A)), 1.0);
    assert_eq!(ix.tf(0, t(B)), 0.5);
    assert_eq!(ix.tf(2, t(A)), 1.0 / 3.0);
    assert_eq!(ix.tf(1, t(B)), 0.0);
    // w = TF · IDF (eq. 3.3).
    assert!(close(ix.weight(0, t(D)), 0.5 * l3));
    assert!(close(ix.weight(2, t(C)), l15 / 3.0));
    assert!(close(ix.weight(2, t(B)), l15));
    assert_eq!(ix.weight(1, t(A)), 0.0);

    let rows = ix.to_rows();
    assert_eq!(rows.len(), 3);
    assert_eq!(rows[0].terms, vec![t(A).0, t(B).0, t(D).0]);
    assert_eq!(rows[0].freqs, vec![2, 1, 1]);
    assert_eq!(
        rows[0].weights,
        vec![0.0, (0.5 * l15) as f32, (0.5 * l3) as f32]
    );
    assert_eq!(ix.channels(), ["c".to_owned()]);
    assert_eq!(ix.levels(), [1]);
}

#[test]
fn thesis_scores_by_hand() {
    let ix = three_locations();
    let (l15, l3) = (1.5f64.ln(), 3f64.ln());
    let mut scorer = Scorer::new(&ix, Norm::Thesis, 0);
    // Query B C C D: s_j = Σ f_qi · w_ij (eq. 3.4).
    let got = scorer
        .score_terms(&[(t(B), 1), (t(C), 2), (t(D), 1)])
        .to_vec();
    let want = [
        (1, 2.0 * l15),
        (0, 0.5 * l15 + 0.5 * l3),
        (2, l15 + 2.0 * l15 / 3.0),
    ];
    assert_eq!(got.len(), 3);
    for (g, (loc, s)) in got.iter().zip(want) {
        assert_eq!(g.location, loc);
        assert!(close(g.score, s), "{} vs {s}", g.score);
    }
    // A is in every location (IDF 0): it matches everything and scores nothing; terms the
    // index does not know are ignored.
    assert!(scorer.score_terms(&[(t(A), 5), (t(42), 3)]).is_empty());
    // Top-1 keeps the best.
    let mut top1 = Scorer::new(&ix, Norm::Thesis, 1);
    let best = top1
        .score_terms(&[(t(B), 1), (t(C), 2), (t(D), 1)])
        .to_vec();
    assert_eq!(best.len(), 1);
    assert_eq!(best[0], got[0]);
}

#[test]
fn every_norm_by_hand() {
    let ix = three_locations();
    let (l15, l3) = (1.5f64.ln(), 3f64.ln());
    let query = [(t(B), 1), (t(C), 2), (t(D), 1)];
    let score = |norm: Norm, loc: u32| -> f64 {
        let mut s = Scorer::new(&ix, norm, 0);
        s.score_terms(&query)
            .iter()
            .find(|x| x.location == loc)
            .map_or(0.0, |x| x.score)
    };
    // Location 1: W_1 = (A: 0, C: ln 1.5), so ‖W_1‖₁ = ‖W_1‖₂ = ln 1.5 and Ŵ_1 = (C: 1).
    // Query counts F_q = (B 1, C 2, D 1): ‖F_q‖₁ = 4, ‖F_q‖₂ = √6.
    assert!(close(score(Norm::L1, 1), 2.0 / 4.0));
    assert!(close(score(Norm::L2, 1), 2.0 / 6f64.sqrt()));
    // TF-IDF query v = (B ln1.5, C 2 ln1.5, D ln3).
    let v2 = (5.0 * l15 * l15 + l3 * l3).sqrt();
    let v1 = 3.0 * l15 + l3;
    assert!(close(score(Norm::Cosine, 1), 2.0 * l15 / v2));
    assert!(close(score(Norm::DbowL1, 1), 2.0 * l15 / v1));
    // Location 0: W_0 = (A 0, B ½ln1.5, D ½ln3); the DBoW2 score is Σ min(v̂_i, ŵ_i).
    let w1 = 0.5 * l15 + 0.5 * l3;
    let want = (l15 / v1).min(0.5 * l15 / w1) + (l3 / v1).min(0.5 * l3 / w1);
    assert!(close(score(Norm::DbowL1, 0), want));
    let w2 = 0.5 * (l15 * l15 + l3 * l3).sqrt();
    let want = (l15 * 0.5 * l15 + l3 * 0.5 * l3) / (v2 * w2);
    assert!(close(score(Norm::Cosine, 0), want));
}

#[test]
fn ranks_and_ties_by_location_id() {
    // Locations 0 and 2 are identical: equal scores, ranked by id.
    let words = frames("ref", &[&[A, B], &[C], &[A, B], &[D]]);
    let ix = TfidfIndex::build(
        &words,
        &counts(&[("ref", 4)]),
        None,
        &IndexParams::default(),
    )
    .unwrap();
    let qwords = frames("q", &[&[A, B]]);
    let queries = Queries::build(
        &ix,
        &qwords,
        &counts(&[("q", 1)]),
        None,
        &ScoreParams::default(),
    )
    .unwrap();
    let rows = ix.score(&queries, &ScoreParams::default()).unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!((rows[0].location, rows[0].rank), (0, 1));
    assert_eq!((rows[1].location, rows[1].rank), (2, 2));
    assert_eq!(rows[0].score, rows[1].score);
    assert_eq!(rows[0].query_traversal, "q");
    assert_eq!(rows[1].location_traversal, "ref");
    assert_eq!(rows[1].location_frame, 2);
    // Top-1 of a tie keeps the lower id.
    let p = ScoreParams {
        top_k: 1,
        ..ScoreParams::default()
    };
    let rows = ix.score(&queries, &p).unwrap();
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0].location, 0);
}

#[test]
fn self_scores_and_under_represented_places() {
    let ix = three_locations();
    let l15 = 1.5f64.ln();
    let l3 = 3f64.ln();
    let s = ix.self_scores(Norm::Thesis);
    // Σ_i freq_ij · w_ij.
    assert!(close(s[0], 0.5 * l15 + 0.5 * l3));
    assert!(close(s[1], l15));
    assert!(close(s[2], 3.0 * l15 + l15 / 3.0));
    let rows = ix.to_rows();
    assert_eq!(rows[1].self_score, s[1]);
    // Median = s[0] ≈ 0.752; location 1 (0.405) is below 0.6 of it, no other is.
    let under = ix.under_represented(Norm::Thesis, 0.6);
    assert_eq!(under.len(), 1);
    assert_eq!(under[0].location, 1);
    assert!(close(under[0].median, s[0]));
    assert!(ix.under_represented(Norm::Thesis, 0.5).is_empty());
    // Cosine self-scores are 1 for every location with an informative term.
    for x in ix.self_scores(Norm::Cosine) {
        assert!(close(x, 1.0));
    }
}

#[test]
fn group_window_and_time_locations() {
    // Traversal "a" has 5 frame slots, frame 3 has no words; "b" has 2.
    let mut words = frames("a", &[&[A], &[B], &[A, C], &[], &[D]]);
    words.extend(frames("b", &[&[C], &[C, D]]));
    let c = counts(&[("a", 5), ("b", 2)]);

    let group = IndexParams {
        location: Grouping::Group,
        ..IndexParams::default()
    };
    let ix = TfidfIndex::build(&words, &c, None, &group).unwrap();
    let rows = ix.to_rows();
    assert_eq!(rows.len(), 2);
    assert_eq!(
        (rows[0].first_frame, rows[0].last_frame, rows[0].images),
        (0, 4, 5)
    );
    assert_eq!(rows[0].label.as_deref(), Some("a"));
    assert_eq!(rows[0].freqs, vec![2, 1, 1, 1]); // A A B C D
    assert_eq!(rows[1].label.as_deref(), Some("b"));
    assert_eq!(ix.freq(1, t(C)), 2);
    // A term in both groups has IDF 0.
    assert_eq!(ix.idf(t(C)), Some(0.0));
    assert!(close(ix.idf(t(A)).unwrap(), 2f64.ln()));

    let window = IndexParams {
        location: Grouping::Window(2),
        ..IndexParams::default()
    };
    let ix = TfidfIndex::build(&words, &c, None, &window).unwrap();
    let spans: Vec<_> = ix
        .catalog()
        .spans()
        .iter()
        .map(|s| (s.traversal.clone(), s.first_frame, s.last_frame))
        .collect();
    assert_eq!(
        spans,
        vec![
            ("a".into(), 0, 1),
            ("a".into(), 2, 3),
            ("a".into(), 4, 4),
            ("b".into(), 0, 1)
        ]
    );
    assert_eq!(ix.location_terms(1), vec![(t(A), 1), (t(C), 1)]);

    // Explicit order puts "b" first.
    let ordered = IndexParams {
        order: vec!["b".into(), "a".into()],
        ..IndexParams::default()
    };
    let ix = TfidfIndex::build(&words, &c, None, &ordered).unwrap();
    assert_eq!(ix.catalog().spans()[0].traversal, "b");
    assert_eq!(ix.len(), 7);
    // The word-less frame still has its (empty) location.
    assert!(ix.location_terms(2 + 3).is_empty());

    // Time bins of 1 s: frames at 0, 0.5, 1.2, 1.9, 5.0 s → {0,1}, {2,3}, {4}.
    let mut ts = Timestamps::new();
    for (f, ms) in [0, 500, 1200, 1900, 5000].into_iter().enumerate() {
        ts.insert(("a".into(), f as u32), ms * 1_000_000);
    }
    for (f, ms) in [0, 3000].into_iter().enumerate() {
        ts.insert(("b".into(), f as u32), ms * 1_000_000);
    }
    let time = IndexParams {
        location: Grouping::Time(1.0),
        ..IndexParams::default()
    };
    let ix = TfidfIndex::build(&words, &c, Some(&ts), &time).unwrap();
    let firsts: Vec<_> = ix.catalog().spans().iter().map(|s| s.first_frame).collect();
    assert_eq!(firsts, vec![0, 2, 4, 0, 1]);
}

#[test]
fn queries_by_group_for_kidnapping() {
    let ix = three_locations();
    let mut qwords = frames("pano1", &[&[B], &[C, C], &[D]]);
    qwords.extend(frames("pano2", &[&[A]]));
    let p = ScoreParams {
        query: Grouping::Group,
        ..ScoreParams::default()
    };
    let q = Queries::build(
        &ix,
        &qwords,
        &counts(&[("pano1", 3), ("pano2", 1)]),
        None,
        &p,
    )
    .unwrap();
    assert_eq!(q.len(), 2);
    assert_eq!(q.terms(&ix, 0), vec![(t(B), 1), (t(C), 2), (t(D), 1)]);
    let cat = q.catalog().unwrap();
    assert_eq!(cat.spans()[1].traversal, "pano2");
    let rows = ix.score(&q, &p).unwrap();
    // Group 0 scores like the single query B C C D; group 1 (only A) scores nothing.
    assert_eq!(rows.len(), 3);
    assert!(
        rows.iter()
            .all(|r| r.query == 0 && r.query_traversal == "pano1")
    );
    assert_eq!(rows[0].location, 1);
}

#[test]
fn levels_and_channels_select_terms() {
    let words = vec![
        word("r", 0, "edge", &[1, 10, 100]),
        word("r", 0, "texture", &[2, 20, 200]),
        word("r", 1, "edge", &[1, 11, 110]),
    ];
    let c = counts(&[("r", 2)]);
    let ix = TfidfIndex::build(&words, &c, None, &IndexParams::default()).unwrap();
    assert_eq!(ix.channels(), ["edge".to_owned(), "texture".to_owned()]);
    assert_eq!(ix.levels(), [1, 2, 3]);
    assert_eq!(ix.location_terms(0).len(), 6);
    let p = IndexParams {
        levels: vec![3, 2],
        channels: vec!["edge".into()],
        ..IndexParams::default()
    };
    let ix = TfidfIndex::build(&words, &c, None, &p).unwrap();
    assert_eq!(ix.levels(), [2, 3]);
    assert_eq!(ix.channels(), ["edge".to_owned()]);
    assert_eq!(
        ix.location_terms(0),
        vec![(Term::new(0, 2, 10), 1), (Term::new(0, 3, 100), 1)]
    );
    let bad = IndexParams {
        channels: vec!["colour".into()],
        ..IndexParams::default()
    };
    let err = TfidfIndex::build(&words, &c, None, &bad)
        .unwrap_err()
        .to_string();
    assert!(err.contains("`colour`") && err.contains("`edge`"), "{err}");
}

#[test]
fn bad_words_are_named() {
    let words = frames("ref", &[&[A], &[B]]);
    let err = TfidfIndex::build(
        &words,
        &counts(&[("other", 2)]),
        None,
        &IndexParams::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("`ref`") && err.contains("`other`"), "{err}");
    let err = TfidfIndex::build(
        &words,
        &counts(&[("ref", 1)]),
        None,
        &IndexParams::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("frame 1") && err.contains("1 frames"), "{err}");
    let err = TfidfIndex::build(&[], &counts(&[]), None, &IndexParams::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("no frames"), "{err}");
    // Query words of another vocabulary layout.
    let ix = three_locations();
    let q = vec![word("q", 0, "colour", &[1])];
    let err = Queries::build(&ix, &q, &counts(&[("q", 1)]), None, &ScoreParams::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("`colour`") && err.contains("`c`"), "{err}");
}

#[test]
fn index_rows_round_trip_and_reject_tampering() {
    let ix = three_locations();
    let rows = ix.to_rows();
    let back = TfidfIndex::from_rows(&rows, ix.channels(), ix.levels()).unwrap();
    assert_eq!(back.to_rows(), rows);
    assert_eq!(back.catalog(), ix.catalog());
    let q = [(t(B), 1), (t(C), 2), (t(D), 1)];
    for norm in Norm::ALL {
        let a = Scorer::new(&ix, norm, 0).score_terms(&q).to_vec();
        let b = Scorer::new(&back, norm, 0).score_terms(&q).to_vec();
        assert_eq!(a, b, "{norm}");
    }
    let mut bad = rows.clone();
    bad[2].weights[1] *= 1.5;
    let err = TfidfIndex::from_rows(&bad, ix.channels(), ix.levels())
        .unwrap_err()
        .to_string();
    assert!(err.contains("row 2") && err.contains("TF·IDF"), "{err}");
    let mut bad = rows.clone();
    bad.swap(0, 1);
    let err = TfidfIndex::from_rows(&bad, ix.channels(), ix.levels())
        .unwrap_err()
        .to_string();
    assert!(err.contains("location order"), "{err}");
    let err = TfidfIndex::from_rows(&rows, ix.channels(), &[2])
        .unwrap_err()
        .to_string();
    assert!(err.contains("level 1"), "{err}");
}
