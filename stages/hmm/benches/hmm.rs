//! Speed of the HMM stage at the scale.
//!
//! - `step`: one filter step (thesis O and T, a sparse observation of 100 scores) over
//!   1,000,000 locations, on one core; `step_identity_o` the same with O = identity (learned
//!   models); `copy_reference` copies the same 8 MB belief once, the memory-bandwidth floor a
//!   step cannot beat, measured in the same run.
//! - `summary`: argmax, top 10, entropy and peak entropy of a 1,000,000-location belief.
//! - `multistart_10k`: 10-step runs from every start of a 10,000-frame query route over
//!   10,000 locations (rows built, summaries and all), on the default rayon pool (2 cores
//!   here), and `multistart_10k_one_thread`, the same on one thread: the reference.
//! - `learn_iteration`: one Baum–Welch iteration (forward, checkpointed backward, M-step) on a
//!   2,000-frame sequence over 10,000 locations.
//!
//! - `entropy_only`: eq. 4.2 alone over 1,000,000 locations; `step_small` and
//!   `summary_small`: one step and one summary at 10,000 locations (the multistart unit).
//!
//! Run with `cargo bench -p larc-hmm --bench hmm`.

#![allow(clippy::unwrap_used, clippy::single_range_in_vec_init)]

use divan::{Bencher, black_box};
use larc_hmm::{
    ForwardFilter, LearnParams, Params, QuerySequence, filter_sequences, learn_sequences, summarize,
};
use larc_schemas::location_index::{LocationCatalog, LocationSpan};

fn main() {
    divan::main();
}

const N: usize = 1_000_000;

/// SplitMix64.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
    fn f64(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A sparse observation: the true location scores best, `k` random others less.
fn observation(n: usize, at: usize, k: usize, rng: &mut Rng) -> Vec<(u32, f64)> {
    let mut v: Vec<(u32, f64)> = (0..k).map(|_| (rng.below(n) as u32, rng.f64())).collect();
    v.push((at as u32, 1.5));
    v.sort_by_key(|e| e.0);
    v.dedup_by_key(|e| e.0);
    v
}

fn stepper(bencher: Bencher<'_, '_>, params: &Params) {
    let mut f = ForwardFilter::with_routes(&[0..N as u32], N, params).unwrap();
    let mut rng = Rng(1);
    let obs: Vec<Vec<(u32, f64)>> = (0..64)
        .map(|t| observation(N, 1000 + t, 100, &mut rng))
        .collect();
    let mut t = 0;
    bencher.bench_local(|| {
        t = (t + 1) % obs.len();
        f.step(black_box(&obs[t])).unwrap().len()
    });
}

#[divan::bench]
fn step(bencher: Bencher<'_, '_>) {
    stepper(bencher, &Params::default());
}

#[divan::bench]
fn step_identity_o(bencher: Bencher<'_, '_>) {
    stepper(
        bencher,
        &Params {
            transition: vec![0.0625, 0.25, 0.375, 0.25, 0.0625],
            transition_start: -1,
            observation: vec![1.0],
            observation_start: 0,
            ..Params::default()
        },
    );
}

#[divan::bench]
fn copy_reference(bencher: Bencher<'_, '_>) {
    let src = vec![1.0f64 / N as f64; N];
    let mut dst = vec![0.0f64; N];
    bencher.bench_local(|| {
        dst.copy_from_slice(black_box(&src));
        dst[N / 2]
    });
}

#[divan::bench]
fn summary(bencher: Bencher<'_, '_>) {
    let mut f = ForwardFilter::with_routes(&[0..N as u32], N, &Params::default()).unwrap();
    let mut rng = Rng(2);
    for t in 0..10 {
        f.step(&observation(N, 5000 + t, 1000, &mut rng)).unwrap();
    }
    let routes = f.routes().to_vec();
    bencher.bench_local(|| summarize(black_box(f.posterior()), &routes, 10, 20).argmax);
}

fn route_map(n: usize) -> (LocationCatalog, QuerySequence) {
    let catalog = LocationCatalog::new(
        (0..n as u32)
            .map(|f| LocationSpan {
                traversal: "ref".into(),
                first_frame: f,
                last_frame: f,
                label: None,
            })
            .collect(),
    );
    let mut rng = Rng(3);
    let frames: Vec<Vec<(u32, f64)>> = (0..n).map(|t| observation(n, t, 50, &mut rng)).collect();
    (catalog, QuerySequence::new("query", &frames))
}

fn multistart(bencher: Bencher<'_, '_>, threads: usize) {
    let (catalog, seq) = route_map(10_000);
    let params = Params {
        route: false,
        ..Params::default()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    bencher.bench_local(|| {
        pool.install(|| {
            filter_sequences(std::slice::from_ref(&seq), &catalog, &params)
                .unwrap()
                .len()
        })
    });
}

#[divan::bench(sample_count = 3, sample_size = 1)]
fn multistart_10k(bencher: Bencher<'_, '_>) {
    multistart(bencher, rayon::current_num_threads());
}

#[divan::bench(sample_count = 2, sample_size = 1)]
fn multistart_10k_one_thread(bencher: Bencher<'_, '_>) {
    multistart(bencher, 1);
}

#[divan::bench(sample_count = 3, sample_size = 1)]
fn learn_iteration(bencher: Bencher<'_, '_>) {
    let n = 10_000;
    let mut rng = Rng(4);
    let frames: Vec<Vec<(u32, f64)>> = (0..2000)
        .map(|t| observation(n, 3 * t, 50, &mut rng))
        .collect();
    let seq = QuerySequence::new("query", &frames);
    let params = Params {
        learn: Some(LearnParams {
            iterations: 1,
            ..LearnParams::default()
        }),
        ..Params::default()
    };
    bencher.bench_local(|| {
        learn_sequences(std::slice::from_ref(&seq), &[0..n as u32], n, &params)
            .unwrap()
            .iterations
    });
}

#[divan::bench]
fn entropy_only(bencher: Bencher<'_, '_>) {
    let p = vec![1.0f64 / N as f64; N];
    bencher.bench_local(|| larc_hmm::entropy_bits(black_box(&p)));
}

#[divan::bench(args = [10_000])]
fn step_small(bencher: Bencher<'_, '_>, n: usize) {
    let mut f = ForwardFilter::with_routes(&[0..n as u32], n, &Params::default()).unwrap();
    let mut rng = Rng(1);
    let obs: Vec<Vec<(u32, f64)>> = (0..64)
        .map(|t| observation(n, 100 + t, 50, &mut rng))
        .collect();
    let mut t = 0;
    bencher.bench_local(|| {
        t = (t + 1) % obs.len();
        f.step(black_box(&obs[t])).unwrap().len()
    });
}

#[divan::bench(args = [10_000])]
fn summary_small(bencher: Bencher<'_, '_>, n: usize) {
    let mut f = ForwardFilter::with_routes(&[0..n as u32], n, &Params::default()).unwrap();
    let mut rng = Rng(2);
    for t in 0..10 {
        f.step(&observation(n, 500 + t, 50, &mut rng)).unwrap();
    }
    let routes = f.routes().to_vec();
    bencher.bench_local(|| summarize(black_box(f.posterior()), &routes, 10, 20).argmax);
}
