//! Index build and single-query scoring on synthetic Zipf words (k = 10, depth 3, three
//! channels, 20 keypoints per image: 180 term occurrences per query image), from 1,000 to
//! 100,000 locations. Run with `cargo bench -p larc-tfidf --bench tfidf`.
//!
//! `score_top20` is the pre-filtered top-K path (the target: under 1 ms at 100,000 locations on
//! one core); `score_all` keeps every non-zero score through the plain inverted-index walk, the
//! reference it is compared against in the same run.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::cell::Cell;
use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};

use divan::Bencher;
use larc_schemas::TraversalCounts;
use larc_schemas::location_index::Term;
use larc_schemas::words::WordRow;
use larc_tfidf::synthetic::{Synthetic, SyntheticParams};
use larc_tfidf::{IndexParams, Norm, Queries, ScoreParams, Scorer, TfidfIndex};

const SIZES: [u32; 3] = [1_000, 10_000, 100_000];
const QUERIES: usize = 200;

struct Setup {
    words: Vec<WordRow>,
    counts: TraversalCounts,
    index: TfidfIndex,
    queries: Vec<Vec<(Term, u32)>>,
}

fn setup(n: u32) -> &'static Setup {
    static CACHE: OnceLock<Mutex<HashMap<u32, &'static Setup>>> = OnceLock::new();
    let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
    let mut guard = cache.lock().unwrap();
    guard.entry(n).or_insert_with(|| {
        let world = Synthetic::new(&SyntheticParams {
            places: n,
            seed: 11,
            ..SyntheticParams::default()
        });
        let words = world.traversal("ref", 0.0, 1);
        let counts: TraversalCounts = [("ref".to_owned(), n)].into();
        let index = TfidfIndex::build(&words, &counts, None, &IndexParams::default()).unwrap();
        // Query images re-observe evenly spread places with 40 % of the keypoints replaced.
        let step = (n as usize / QUERIES).max(1);
        let qwords: Vec<WordRow> = world
            .traversal("q", 0.4, 2)
            .into_iter()
            .filter(|w| (w.frame_index as usize).is_multiple_of(step))
            .collect();
        let qcounts: TraversalCounts = [("q".to_owned(), n)].into();
        let q = Queries::build(&index, &qwords, &qcounts, None, &ScoreParams::default()).unwrap();
        let queries: Vec<Vec<(Term, u32)>> = (0..n as usize)
            .step_by(step)
            .take(QUERIES)
            .map(|i| q.terms(&index, i))
            .collect();
        let shared: usize = queries
            .iter()
            .map(|q: &Vec<(Term, u32)>| {
                q.iter()
                    .map(|&(t, _)| index.document_frequency(t) as usize)
                    .sum::<usize>()
            })
            .sum::<usize>()
            / queries.len();
        let mut scorer = Scorer::new(&index, Norm::Thesis, 20);
        let candidates: usize = queries
            .iter()
            .map(|q| {
                scorer.score_terms(q);
                scorer.last_candidates
            })
            .sum::<usize>()
            / queries.len();
        let occurrences: u32 = queries
            .iter()
            .map(|q| q.iter().map(|t| t.1).sum::<u32>())
            .sum::<u32>()
            / queries.len() as u32;
        eprintln!(
            "n = {n}: {} terms, {} postings; per query: {occurrences} term occurrences, {} distinct terms, {shared} shared postings, {candidates} top-20 candidates scored exactly",
            index.term_count(),
            index.posting_count(),
            queries.iter().map(Vec::len).sum::<usize>() / queries.len(),
        );
        Box::leak(Box::new(Setup {
            words,
            counts,
            index,
            queries,
        }))
    })
}

fn score(bencher: Bencher<'_, '_>, n: u32, norm: Norm, top_k: u32) {
    let s = setup(n);
    let mut scorer = Scorer::new(&s.index, norm, top_k);
    let i = Cell::new(0usize);
    bencher.bench_local(|| {
        let q = &s.queries[i.get() % s.queries.len()];
        i.set(i.get() + 1);
        scorer.score_terms(q).len()
    });
}

/// One query image, best 20 locations, thesis formula (pre-filtered path).
#[divan::bench(args = SIZES)]
fn score_top20(bencher: Bencher<'_, '_>, n: u32) {
    score(bencher, n, Norm::Thesis, 20);
}

/// One query image, every non-zero score, thesis formula (plain inverted-index walk).
#[divan::bench(args = SIZES)]
fn score_all(bencher: Bencher<'_, '_>, n: u32) {
    score(bencher, n, Norm::Thesis, 0);
}

/// Best 20 under every normalisation at 100,000 locations (`dbow-l1` is not a dot product and
/// takes the plain walk).
#[divan::bench(args = [Norm::L1, Norm::L2, Norm::Cosine, Norm::DbowL1])]
fn score_top20_norms_100k(bencher: Bencher<'_, '_>, norm: Norm) {
    score(bencher, 100_000, norm, 20);
}

/// Index build from `words` rows (all of `TfidfIndex::build`, rayon on all cores).
#[divan::bench(args = SIZES, sample_count = 3, sample_size = 1)]
fn build(bencher: Bencher<'_, '_>, n: u32) {
    let s = setup(n);
    bencher.bench_local(|| {
        TfidfIndex::build(&s.words, &s.counts, None, &IndexParams::default())
            .unwrap()
            .len()
    });
}

fn main() {
    divan::main();
}
