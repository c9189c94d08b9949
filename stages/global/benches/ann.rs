//! The shortlist's index, chosen by benchmark (issue 25): an HNSW graph
//! ([`instant_distance`], a well-kept pure-Rust HNSW) against the exact scan over compact codes
//! the shortlist uses ([`CompactCodes::best`], one matrix–vector product a query).
//!
//! Codes: 288-dimensional unit vectors (the size of a default shift-HOG code), laid out as a
//! route — each location's code is the one before it plus seeded noise — so that neighbouring
//! locations are alike, as along a real traversal. Queries: 200 locations spread over the map,
//! each code disturbed by noise of the same size (another traversal of the route). For 10,000
//! and 100,000 locations it prints the index build time, the median and p99 time of one
//! query's `k` best on this thread, the recall of the exact `k` best, and whether the index is
//! the same when built on 1 and on 2 threads (larc's tables must not depend on the thread
//! count).
//!
//! Run with `cargo bench -p larc-global --bench ann` (release; minutes at 100,000 locations).

#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::print_stdout
)]

use std::time::Instant;

use instant_distance::{Builder, HnswMap, Search};
use larc_global::shortlist::CompactCodes;

const DIMS: usize = 288;
const QUERIES: usize = 200;
const K: usize = 10;

/// A seeded xorshift, so that every run sees the same codes.
struct Noise(u64);

impl Noise {
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32) - 0.5
    }
}

fn unit(mut v: Vec<f32>) -> Vec<f32> {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
    v.iter_mut().for_each(|x| *x /= n);
    v
}

fn route_codes(n: usize, noise: &mut Noise) -> Vec<Vec<f32>> {
    let mut codes = Vec::with_capacity(n);
    let mut c = unit((0..DIMS).map(|_| noise.next()).collect());
    for _ in 0..n {
        c = unit(c.iter().map(|x| x + 0.02 * noise.next()).collect());
        codes.push(c.clone());
    }
    codes
}

#[derive(Clone)]
struct Code(Vec<f32>);

impl instant_distance::Point for Code {
    fn distance(&self, other: &Self) -> f32 {
        // Unit vectors: 1 − cosine orders as the exact scan's dot product does.
        1.0 - self.0.iter().zip(&other.0).map(|(a, b)| a * b).sum::<f32>()
    }
}

fn build(codes: &[Vec<f32>], threads: usize) -> (HnswMap<Code, u32>, f64) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let t = Instant::now();
    let map = pool.install(|| {
        Builder::default()
            .seed(0)
            .ef_construction(100)
            .ef_search(100)
            .build(
                codes.iter().cloned().map(Code).collect(),
                (0..codes.len() as u32).collect(),
            )
    });
    (map, t.elapsed().as_secs_f64())
}

fn hnsw_best(map: &HnswMap<Code, u32>, q: &[f32], search: &mut Search) -> Vec<u32> {
    let mut best: Vec<u32> = map
        .search(&Code(q.to_vec()), search)
        .take(K)
        .map(|item| *item.value)
        .collect();
    best.sort_unstable();
    best
}

fn percentile(mut v: Vec<f64>, p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    println!(
        "| locations | index | build s | query µs p50 | p99 | recall@{K} of exact | same on 1 and 2 threads |"
    );
    println!("|---|---|---|---|---|---|---|");
    for n in [10_000usize, 100_000] {
        let mut noise = Noise(0x9e37_79b9_7f4a_7c15);
        let codes = route_codes(n, &mut noise);
        let queries: Vec<Vec<f32>> = (0..QUERIES)
            .map(|i| {
                let c = &codes[i * n / QUERIES];
                unit(c.iter().map(|x| x + 0.02 * noise.next()).collect())
            })
            .collect();

        let t = Instant::now();
        let exact = CompactCodes::new(codes.clone()).unwrap();
        let exact_build = t.elapsed().as_secs_f64();
        let mut times = Vec::new();
        let truth: Vec<Vec<u32>> = queries
            .iter()
            .map(|q| {
                let t = Instant::now();
                let best = exact.best(q, K).unwrap();
                times.push(t.elapsed().as_secs_f64() * 1e6);
                best
            })
            .collect();
        println!(
            "| {n} | exact scan (GEMV) | {exact_build:.2} | {:.0} | {:.0} | 1.000 | yes (no index) |",
            percentile(times.clone(), 0.5),
            percentile(times, 0.99)
        );

        let (one, _) = build(&codes, 1);
        let (two, build_s) = build(&codes, 2);
        let mut search = Search::default();
        let mut times = Vec::new();
        let (mut found, mut same) = (0usize, true);
        for (q, t_best) in queries.iter().zip(&truth) {
            let t = Instant::now();
            let best = hnsw_best(&two, q, &mut search);
            times.push(t.elapsed().as_secs_f64() * 1e6);
            found += best.iter().filter(|b| t_best.contains(b)).count();
            same &= hnsw_best(&one, q, &mut search) == best;
        }
        println!(
            "| {n} | HNSW (instant-distance, M default, ef 100) | {build_s:.2} | {:.0} | {:.0} | {:.3} | {} |",
            percentile(times.clone(), 0.5),
            percentile(times, 0.99),
            found as f64 / (QUERIES * K) as f64,
            if same { "yes" } else { "no" }
        );
    }
}
