//! Training terminates and gives a usable vocabulary on data k-means implementations choke on:
//! all-identical descriptors, heavy duplication, fewer distinct descriptors than k, a single
//! iteration allowed.

// Test helpers outside #[test] functions unwrap too: a failure is a test failure.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use larc_clustering::{Method, Params, assign_channel, no_progress, train_channel};

fn params(method: Method, k: u32, depth: u32) -> Params {
    Params {
        method,
        k,
        depth,
        ..Params::default()
    }
}

#[test]
fn all_identical_descriptors() {
    let data = vec![0.125f32; 8 * 500];
    let t = train_channel("c", &data, 8, &params(Method::Tree, 10, 3), &no_progress).unwrap();
    // The root is always split, here into one child that cannot be split further.
    let rows = t.to_rows();
    assert_eq!(rows.len(), 2);
    assert_eq!((rows[1].level, rows[1].count, rows[1].leaf), (1, 500, true));
    assert_eq!(rows[1].centroid, vec![0.125; 8]);
    let paths = assign_channel(&t, &data, 8).unwrap();
    assert!(paths.iter().all(|p| p == [1]));

    let r = train_channel(
        "c",
        &data,
        8,
        &params(Method::Residual, 10, 3),
        &no_progress,
    )
    .unwrap();
    let rows = r.to_rows();
    // One centroid per level: the point, then zero residuals.
    assert_eq!(rows.len(), 3);
    assert_eq!(rows[1].centroid, vec![0.0; 8]);
    let paths = assign_channel(&r, &data, 8).unwrap();
    assert!(paths.iter().all(|p| p == [0, 0, 0]));
}

#[test]
fn many_duplicates_and_fewer_distinct_points_than_k() {
    // 4 distinct histograms, each repeated 300 times, k = 10.
    let protos = [
        [1.0f32, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.5, 0.5, 0.0],
    ];
    let data: Vec<f32> = (0..1200).flat_map(|i| protos[i % 4]).collect();
    for method in [Method::Tree, Method::Residual] {
        let v = train_channel("c", &data, 3, &params(method, 10, 4), &no_progress).unwrap();
        let rows = v.to_rows();
        let level1: Vec<_> = rows.iter().filter(|r| r.level == 1).collect();
        assert_eq!(level1.len(), 4, "{method}");
        assert!(level1.iter().all(|r| r.count == 300));
        let paths = assign_channel(&v, &data, 3).unwrap();
        for (i, p) in paths.iter().enumerate() {
            assert_eq!(p[0], paths.get(i % 4).unwrap()[0]);
        }
        if method == Method::Tree {
            // Each level-1 node holds one distinct point: leaves.
            assert!(level1.iter().all(|r| r.leaf));
            assert_eq!(rows.len(), 5);
        }
    }
}

#[test]
fn near_duplicates_with_a_few_outliers() {
    // Mostly one point with tiny jitter, and three far outliers: empty clusters must be
    // re-seeded or dropped, never loop.
    let mut rng = common::Rng(3);
    let mut data = Vec::new();
    for i in 0..3000 {
        let base = if i % 1000 == 999 {
            50.0 * (i / 1000 + 1) as f32
        } else {
            1.0
        };
        for _ in 0..5 {
            data.push(base + if rng.uniform() < 0.01 { 1e-6 } else { 0.0 });
        }
    }
    for method in [Method::Tree, Method::Residual] {
        for max_iter in [1, 3, 100] {
            let p = Params {
                max_iter,
                ..params(method, 8, 3)
            };
            let v = train_channel("c", &data, 5, &p, &no_progress).unwrap();
            let paths = assign_channel(&v, &data, 5).unwrap();
            assert_eq!(paths.len(), 3000);
            let rows = v.to_rows();
            assert!(
                rows.iter().all(|r| r.count > 0),
                "{method}: no empty node is kept"
            );
        }
    }
}

#[test]
fn k_equal_to_the_number_of_descriptors() {
    let data: Vec<f32> = (0..10).map(|i| i as f32).collect();
    for method in [Method::Tree, Method::Residual] {
        let v = train_channel("c", &data, 1, &params(method, 10, 2), &no_progress).unwrap();
        let rows = v.to_rows();
        assert_eq!(rows.iter().filter(|r| r.level == 1).count(), 10, "{method}");
        assert!(rows.iter().filter(|r| r.level == 1).all(|r| r.count == 1));
    }
}

#[test]
fn a_node_smaller_than_min_split_stays_a_leaf() {
    let (data, _) = common::blobs(&[vec![0.0, 0.0], vec![100.0, 0.0]], 50, 1.0, 4);
    let p = Params {
        min_split: 60,
        ..params(Method::Tree, 2, 3)
    };
    let v = train_channel("c", &data, 2, &p, &no_progress).unwrap();
    let rows = v.to_rows();
    assert_eq!(rows.len(), 3, "two blobs of 50 < 60 are not split");
    let p = Params { min_split: 50, ..p };
    let v = train_channel("c", &data, 2, &p, &no_progress).unwrap();
    assert!(v.to_rows().len() > 3);
}
