//! Inverted-index scoring against a dense brute force `F_q · W_j` written straight from the
//! formulas, for every norm; top-K against the full ranking; thread-count independence.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::{BTreeMap, BTreeSet};

use larc_schemas::TraversalCounts;
use larc_schemas::location_index::Term;
use larc_schemas::words::WordRow;
use larc_tfidf::synthetic::{Synthetic, SyntheticParams};
use larc_tfidf::{IndexParams, Norm, Queries, ScoreParams, Scorer, TfidfIndex};
use proptest::prelude::*;

/// Dense brute force of one norm. `counts[j]` are the term counts of location j, `q` the
/// query's; both as maps term → count.
fn brute(norm: Norm, counts: &[BTreeMap<u64, u32>], q: &BTreeMap<u64, u32>) -> Vec<f64> {
    let n = counts.len() as f64;
    let vocab: BTreeSet<u64> = counts.iter().flat_map(|c| c.keys().copied()).collect();
    let idf: BTreeMap<u64, f64> = vocab
        .iter()
        .map(|&t| {
            let ni = counts.iter().filter(|c| c.contains_key(&t)).count() as f64;
            (t, (n / ni).ln())
        })
        .collect();
    // W_j (eq. 3.1–3.3) as dense vectors over the vocabulary.
    let w: Vec<Vec<f64>> = counts
        .iter()
        .map(|c| {
            let max = c.values().copied().max().unwrap_or(1) as f64;
            vocab
                .iter()
                .map(|t| c.get(t).map_or(0.0, |&f| f as f64 / max * idf[t]))
                .collect()
        })
        .collect();
    // F_q over the known vocabulary only.
    let f: Vec<f64> = vocab
        .iter()
        .map(|t| q.get(t).map_or(0.0, |&x| x as f64))
        .collect();
    let v: Vec<f64> = vocab.iter().zip(&f).map(|(t, x)| x * idf[t]).collect();
    let l1 = |x: &[f64]| x.iter().map(|a| a.abs()).sum::<f64>();
    let l2 = |x: &[f64]| x.iter().map(|a| a * a).sum::<f64>().sqrt();
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let safe = |x: f64, d: f64| if d > 0.0 { x / d } else { 0.0 };
    w.iter()
        .map(|wj| match norm {
            Norm::Thesis => dot(&f, wj),
            Norm::L1 => safe(safe(dot(&f, wj), l1(&f)), l1(wj)),
            Norm::L2 => safe(safe(dot(&f, wj), l2(&f)), l2(wj)),
            Norm::Cosine => safe(safe(dot(&v, wj), l2(&v)), l2(wj)),
            Norm::DbowL1 => {
                if l1(&v) == 0.0 || l1(wj) == 0.0 {
                    0.0
                } else {
                    // 1 − ½‖v/|v|₁ − w/|w|₁‖₁ over the whole vocabulary.
                    let d: f64 = v
                        .iter()
                        .zip(wj)
                        .map(|(a, b)| (a / l1(&v) - b / l1(wj)).abs())
                        .sum();
                    1.0 - 0.5 * d
                }
            }
        })
        .collect()
}

/// A small random world: per location, a list of (channel, path) words.
/// Words as (channel, path).
type Words = Vec<(u8, Vec<u32>)>;

fn world() -> impl Strategy<Value = (Vec<Words>, Words)> {
    let word = (0u8..2, prop::collection::vec(0u32..4, 1..=3));
    let location = prop::collection::vec(word.clone(), 0..8);
    (
        prop::collection::vec(location, 1..9),
        prop::collection::vec(word, 0..10),
    )
}

fn rows(traversal: &str, frames: &[Words]) -> Vec<WordRow> {
    let mut out = Vec::new();
    for (f, words) in frames.iter().enumerate() {
        for (k, (ch, path)) in words.iter().enumerate() {
            out.push(WordRow {
                traversal: traversal.into(),
                frame_index: f as u32,
                keypoint: k as u32,
                channel: ["a", "b"][usize::from(*ch)].into(),
                path: path.clone(),
            });
        }
    }
    out
}

fn term_counts(ix: &TfidfIndex, words: &[(u8, Vec<u32>)]) -> BTreeMap<u64, u32> {
    let mut m = BTreeMap::new();
    for (ch, path) in words {
        let name = ["a", "b"][usize::from(*ch)];
        let Some(c) = ix.channels().iter().position(|x| x == name) else {
            continue;
        };
        for (l, &id) in path.iter().enumerate() {
            *m.entry(Term::new(c as u8, l as u8 + 1, id).0).or_insert(0) += 1;
        }
    }
    m
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn inverted_index_equals_dense_brute_force((locations, query) in world()) {
        let words = rows("ref", &locations);
        let counts: TraversalCounts = [("ref".to_owned(), locations.len() as u32)].into();
        prop_assume!(!words.is_empty());
        let ix = TfidfIndex::build(&words, &counts, None, &IndexParams::default()).unwrap();
        let loc_counts: Vec<_> = locations.iter().map(|l| term_counts(&ix, l)).collect();
        let q = term_counts(&ix, &query);
        let q_terms: Vec<(Term, u32)> = q.iter().map(|(&t, &f)| (Term(t), f)).collect();
        for norm in Norm::ALL {
            let want = brute(norm, &loc_counts, &q);
            let mut scorer = Scorer::new(&ix, norm, 0);
            let got = scorer.score_terms(&q_terms).to_vec();
            let mut seen = vec![false; want.len()];
            for g in &got {
                let w = want[g.location as usize];
                prop_assert!((g.score - w).abs() <= 1e-9 * w.abs().max(1e-3),
                    "{norm}: location {} scored {} but brute force says {w}", g.location, g.score);
                seen[g.location as usize] = true;
            }
            for (j, &w) in want.iter().enumerate() {
                prop_assert!(seen[j] || w.abs() < 1e-12, "{norm}: location {j} ({w}) missing");
            }
            // Ranked best first, ties by location id.
            for p in got.windows(2) {
                prop_assert!(p[0].score > p[1].score
                    || (p[0].score == p[1].score && p[0].location < p[1].location));
            }
            // Top-K (pre-filtered for the dot-product norms) is the head of the full list.
            for k in 1..=4u32 {
                let mut top = Scorer::new(&ix, norm, k);
                let head = top.score_terms(&q_terms).to_vec();
                prop_assert_eq!(&head[..], &got[..got.len().min(k as usize)], "{} top {}", norm, k);
            }
        }
    }

    #[test]
    fn rows_round_trip_gives_identical_scores((locations, query) in world()) {
        let words = rows("ref", &locations);
        prop_assume!(!words.is_empty());
        let counts: TraversalCounts = [("ref".to_owned(), locations.len() as u32)].into();
        let ix = TfidfIndex::build(&words, &counts, None, &IndexParams::default()).unwrap();
        let back = TfidfIndex::from_rows(&ix.to_rows(), ix.channels(), ix.levels()).unwrap();
        let q: Vec<(Term, u32)> =
            term_counts(&ix, &query).into_iter().map(|(t, f)| (Term(t), f)).collect();
        for norm in Norm::ALL {
            let a = Scorer::new(&ix, norm, 2).score_terms(&q).to_vec();
            let b = Scorer::new(&back, norm, 2).score_terms(&q).to_vec();
            prop_assert_eq!(a, b);
        }
    }
}

fn synthetic_index(places: u32) -> (Synthetic, TfidfIndex) {
    let world = Synthetic::new(&SyntheticParams {
        places,
        seed: 7,
        ..SyntheticParams::default()
    });
    let words = world.traversal("ref", 0.0, 1);
    let counts: TraversalCounts = [("ref".to_owned(), places)].into();
    let ix = TfidfIndex::build(&words, &counts, None, &IndexParams::default()).unwrap();
    (world, ix)
}

#[test]
fn prefiltered_top_k_equals_exact_ranking_on_zipf_words() {
    let (world, ix) = synthetic_index(3000);
    let qwords = world.traversal("q", 0.4, 2);
    let counts: TraversalCounts = [("q".to_owned(), 3000)].into();
    for norm in [Norm::Thesis, Norm::L1, Norm::L2, Norm::Cosine] {
        let all = ScoreParams {
            norm,
            ..ScoreParams::default()
        };
        let queries = Queries::build(&ix, &qwords[..60 * 40], &counts, None, &all).unwrap();
        let mut full = Scorer::new(&ix, norm, 0);
        let mut top = Scorer::new(&ix, norm, 20);
        let mut prefiltered = 0;
        for i in 0..40 {
            let q = queries.terms(&ix, i);
            let want = full.score_terms(&q).to_vec();
            let got = top.score_terms(&q).to_vec();
            assert_eq!(got[..], want[..20], "{norm} query {i}");
            if top.last_path == larc_tfidf::ScorePath::Prefiltered {
                prefiltered += 1;
                assert!(
                    top.last_candidates < 500,
                    "{} candidates",
                    top.last_candidates
                );
            }
        }
        assert_eq!(
            prefiltered, 40,
            "{norm}: the pre-filter should run on every query"
        );
    }
}

#[test]
fn same_rows_for_any_thread_count() {
    let (world, ix) = synthetic_index(500);
    let qwords = world.traversal("q", 0.3, 3);
    let counts: TraversalCounts = [("q".to_owned(), 500)].into();
    for top_k in [0, 10] {
        let p = ScoreParams {
            top_k,
            ..ScoreParams::default()
        };
        let queries = Queries::build(&ix, &qwords, &counts, None, &p).unwrap();
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| ix.score(&queries, &p).unwrap())
        };
        let one = run(1);
        assert_eq!(one, run(2));
        assert_eq!(one, run(3));
    }
    let build = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                let w = world.traversal("ref", 0.0, 1);
                let c: TraversalCounts = [("ref".to_owned(), 500)].into();
                TfidfIndex::build(&w, &c, None, &IndexParams::default())
                    .unwrap()
                    .to_rows()
            })
    };
    assert_eq!(build(1), build(2));
}

#[test]
fn zipf_words_find_their_place() {
    // Queries re-observe their place with 40 % of keypoints replaced: the true place should
    // win most forced choices, far above chance (1/1000).
    let (world, ix) = synthetic_index(1000);
    let qwords = world.traversal("q", 0.4, 9);
    let counts: TraversalCounts = [("q".to_owned(), 1000)].into();
    let p = ScoreParams {
        top_k: 1,
        ..ScoreParams::default()
    };
    let queries = Queries::build(&ix, &qwords, &counts, None, &p).unwrap();
    let rows = ix.score(&queries, &p).unwrap();
    let hits = rows.iter().filter(|r| r.query == r.location).count();
    assert!(hits > 900, "{hits} of 1000");
    // Common terms are common: the level-1 terms of a k = 10 tree are in most locations.
    let level1_df: Vec<u32> = (0..10)
        .map(|id| ix.document_frequency(Term::new(0, 1, id)))
        .collect();
    assert!(
        level1_df.iter().filter(|&&d| d > 500).count() >= 5,
        "{level1_df:?}"
    );
}
