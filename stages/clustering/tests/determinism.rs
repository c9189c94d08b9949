//! Same descriptors and seed → bit-identical vocabulary and words on rayon pools of 1 and 2
//! threads (and again on the same pool); another seed gives another vocabulary.

// Test helpers outside #[test] functions unwrap too: a failure is a test failure.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use larc_clustering::{Method, Params, Progress, Vocabulary, no_progress, train};
use larc_schemas::descriptors::DescriptorRow;
use larc_schemas::vocabulary::VocabularyNode;
use larc_schemas::words::WordRow;

fn descriptors() -> Vec<DescriptorRow> {
    // Enough rows for many chunks at the root (chunks are >= 2048 rows).
    let a = common::histograms(40_000, 10, 6, 3, 21);
    let b = common::histograms(9_000, 33, 5, 2, 22);
    common::rows(&[("texture", &a, 10), ("colour", &b, 33)])
}

/// A row with its centroid as bit patterns, so that equality is bit equality.
type Exact = (String, u32, Option<u32>, u32, Vec<u32>, u64, bool);

fn bits(rows: &[VocabularyNode]) -> Vec<Exact> {
    rows.iter()
        .map(|r| {
            (
                r.channel.clone(),
                r.node,
                r.parent,
                r.level,
                r.centroid.iter().map(|v| v.to_bits()).collect(),
                r.count,
                r.leaf,
            )
        })
        .collect()
}

fn run(
    threads: usize,
    params: &Params,
    d: &[DescriptorRow],
) -> (Vec<VocabularyNode>, Vec<WordRow>) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let v = train(d, params, &no_progress).unwrap();
        let words = v.assign(d).unwrap();
        (v.to_rows(), words)
    })
}

#[test]
fn output_is_bit_identical_for_one_and_two_threads() {
    let d = descriptors();
    for method in [Method::Tree, Method::Residual] {
        let p = Params {
            method,
            k: 6,
            depth: 3,
            seed: 99,
            seed_sample: 10_000,
            ..Params::default()
        };
        let (v1, w1) = run(1, &p, &d);
        let (v2, w2) = run(2, &p, &d);
        let (v2b, w2b) = run(2, &p, &d);
        assert_eq!(bits(&v1), bits(&v2), "{method}: 1 vs 2 threads");
        assert_eq!(bits(&v2), bits(&v2b), "{method}: 2 threads twice");
        assert_eq!(w1, w2);
        assert_eq!(w2, w2b);
        let other = run(
            2,
            &Params {
                seed: 100,
                ..p.clone()
            },
            &d,
        )
        .0;
        assert_ne!(bits(&v1), bits(&other), "{method}: the seed is used");
        // And the tables read back to the same vocabulary on either pool.
        let back = Vocabulary::from_rows(&v2, method, 6).unwrap();
        assert_eq!(back.to_rows(), v1);
    }
}

#[test]
fn progress_reaches_the_total_for_every_channel() {
    let d = descriptors();
    for method in [Method::Tree, Method::Residual] {
        let seen =
            std::sync::Mutex::new(std::collections::BTreeMap::<String, (u64, u64, u32)>::new());
        let record = |p: Progress<'_>| {
            let mut s = seen.lock().unwrap();
            let e = s.entry(p.channel.to_owned()).or_insert((0, p.total, 0));
            assert_eq!(e.1, p.total);
            assert!(p.done <= p.total);
            e.0 = e.0.max(p.done);
            e.2 += 1;
        };
        let p = Params {
            method,
            k: 6,
            depth: 3,
            ..Params::default()
        };
        train(&d, &p, &record).unwrap();
        let s = seen.into_inner().unwrap();
        assert_eq!(s["texture"].0, 40_000 * 3);
        assert_eq!(s["texture"].1, 40_000 * 3);
        assert_eq!(s["colour"].0, 9_000 * 3);
        assert!(
            s["texture"].2 >= 4,
            "{method}: reports at start and per node or level"
        );
    }
}
