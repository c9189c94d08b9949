//! Vocabulary training and assignment at the scale: 1,000,000 histogram-like
//! descriptors (non-negative, L1-normalised) of 59 and of 32 dimensions, k = 10, L = 4, both
//! methods, on two distributions: `clustered` (a 10×10×10×10 hierarchy of prototypes plus
//! noise) and `flat` (no cluster structure at all, so k-means runs longest).
//!
//! Run with `cargo bench -p larc-clustering --bench vocabulary` (a release build). Prints, per
//! case: training time, assignment rate on the default pool and on one thread (the reference
//! measured in the same run), and peak RSS (VmHWM, reset before each case where the kernel
//! allows) against the size of the descriptor data. `LARC_BENCH_N` sets the descriptor count.

#![allow(clippy::print_stdout, clippy::unwrap_used, clippy::expect_used)]

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::Instant;

use larc_clustering::{Method, Params, assign_channel, no_progress, train_channel};

fn status_kib(key: &str) -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with(key))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// Resets VmHWM to the current RSS (Linux `clear_refs` value 5); false where not allowed.
fn reset_peak() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

fn main() {
    let n: usize = std::env::var("LARC_BENCH_N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let threads = rayon::current_num_threads();
    println!("vocabulary bench: n = {n} descriptors, k = 10, L = 4, rayon threads = {threads}");
    let single = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let cases = [
        (59usize, "clustered"),
        (32, "clustered"),
        (59, "flat"),
        (32, "flat"),
    ];
    for (dim, kind) in cases {
        let data = if kind == "flat" {
            common::flat_histograms(n, dim, 7 + dim as u64)
        } else {
            common::histograms(n, dim, 10, 4, 2024 + dim as u64)
        };
        let data_mib = (data.len() * 4) as f64 / (1 << 20) as f64;
        for method in [Method::Tree, Method::Residual] {
            let params = Params {
                method,
                k: 10,
                depth: 4,
                ..Params::default()
            };
            let peak_reset = reset_peak();
            let before = status_kib("VmRSS:").unwrap_or(0);
            let t = Instant::now();
            let v = train_channel("bench", &data, dim, &params, &no_progress).unwrap();
            let train_s = t.elapsed().as_secs_f64();
            let t = Instant::now();
            let paths = assign_channel(&v, &data, dim).unwrap();
            let assign_s = t.elapsed().as_secs_f64();
            let peak = status_kib("VmHWM:").unwrap_or(0);
            let t = Instant::now();
            let paths1 = single.install(|| assign_channel(&v, &data, dim).unwrap());
            let assign1_s = t.elapsed().as_secs_f64();
            assert_eq!(
                paths, paths1,
                "assignment does not depend on the thread count"
            );
            let leaves = v.to_rows().iter().filter(|r| r.leaf).count();
            println!(
                "{kind:>9} {method:>8} dim {dim:>2}: train {train_s:6.2} s ({} nodes, {leaves} leaves) | assign {:5.2} M desc/s ({threads} threads), {:5.2} M desc/s (1 thread; speed-up ×{:.2}) | descriptors {data_mib:6.1} MiB, RSS before {:6.1} MiB, peak {:6.1} MiB{} (peak − data {:+.1} MiB)",
                v.node_count(),
                n as f64 / assign_s / 1e6,
                n as f64 / assign1_s / 1e6,
                assign1_s / assign_s,
                before as f64 / 1024.0,
                peak as f64 / 1024.0,
                if peak_reset {
                    ""
                } else {
                    " (process-wide: VmHWM could not be reset)"
                },
                peak as f64 / 1024.0 - data_mib,
            );
        }
    }
}
