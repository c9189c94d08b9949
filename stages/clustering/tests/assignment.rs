//! Assignment is the nearest centroid at every level, checked against a brute-force reading of
//! the `vocabulary` table rows (in f64) on random data, random queries and random parameters.

// Test helpers outside #[test] functions unwrap too: a failure is a test failure.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;

use larc_clustering::{Method, Params, Vocabulary, assign_channel, no_progress, train_channel};
use larc_schemas::vocabulary::VocabularyNode;
use proptest::prelude::*;

fn d2(a: &[f32], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - y).powi(2))
        .sum()
}

fn d2_f32(a: &[f64], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - f64::from(*y)).powi(2))
        .sum()
}

/// Within rounding of the exact minimum: the kernel works in f32.
fn near_min(chosen: f64, all: impl Iterator<Item = f64>, scale: f64) -> bool {
    let min = all.fold(f64::INFINITY, f64::min);
    chosen <= min + 1e-4 * (1.0 + scale)
}

fn check_tree(rows: &[VocabularyNode], query: &[f32], path: &[u32], depth: u32) {
    let by_id: BTreeMap<u32, &VocabularyNode> = rows.iter().map(|r| (r.node, r)).collect();
    let mut children: BTreeMap<u32, Vec<&VocabularyNode>> = BTreeMap::new();
    for r in rows {
        if let Some(p) = r.parent {
            children.entry(p).or_default().push(r);
        }
    }
    let scale: f64 = query.iter().map(|v| f64::from(*v).powi(2)).sum();
    let mut node = 0u32;
    for (l, &id) in path.iter().enumerate() {
        let kids = &children[&node];
        assert!(
            kids.iter().any(|c| c.node == id),
            "level {}: {id} is not a child of {node}",
            l + 1
        );
        let c64 = |r: &VocabularyNode| r.centroid.iter().map(|v| f64::from(*v)).collect::<Vec<_>>();
        let chosen = d2(query, &c64(by_id[&id]));
        let scale = scale + kids.iter().map(|c| d2(query, &c64(c))).fold(0.0, f64::max);
        assert!(
            near_min(chosen, kids.iter().map(|c| d2(query, &c64(c))), scale),
            "level {}: node {id} at {chosen} is not the nearest child of {node}",
            l + 1
        );
        node = id;
    }
    // The path stops only at a leaf or at the depth.
    assert!(
        path.len() == depth as usize || !children.contains_key(&node),
        "stopped at inner node {node}"
    );
    assert_eq!(by_id[&node].leaf, !children.contains_key(&node));
}

fn check_residual(rows: &[VocabularyNode], query: &[f32], path: &[u32], k: u32, depth: u32) {
    assert_eq!(path.len(), depth as usize);
    let mut r: Vec<f64> = query.iter().map(|v| f64::from(*v)).collect();
    let mut id: u64 = 0;
    for (l, &got) in path.iter().enumerate() {
        let level = l as u32 + 1;
        let centroids: Vec<&VocabularyNode> = rows.iter().filter(|n| n.level == level).collect();
        let w = u64::from(got) - id * u64::from(k);
        assert!(
            w < u64::from(k),
            "level {level}: id {got} is not a base-{k} extension of {id}"
        );
        let c = centroids
            .iter()
            .find(|n| n.node == (level - 1) * k + w as u32)
            .expect("winner exists");
        let chosen = d2_f32(&r, &c.centroid);
        let scale = r.iter().map(|v| v * v).sum::<f64>()
            + centroids
                .iter()
                .map(|n| d2_f32(&r, &n.centroid))
                .fold(0.0, f64::max);
        assert!(
            near_min(
                chosen,
                centroids.iter().map(|n| d2_f32(&r, &n.centroid)),
                scale
            ),
            "level {level}: winner {w} is not the nearest residual centroid"
        );
        for (r, c) in r.iter_mut().zip(&c.centroid) {
            *r -= f64::from(*c);
        }
        id = u64::from(got);
    }
}

fn case() -> impl Strategy<Value = (usize, usize, u32, u32, u64, Vec<f32>, Vec<f32>)> {
    (1usize..7, 12usize..150, 2u32..5, 1u32..4, any::<u64>()).prop_flat_map(
        |(dim, n, k, depth, seed)| {
            (
                Just(dim),
                Just(n),
                Just(k),
                Just(depth),
                Just(seed),
                // Coarse values so that duplicates occur.
                prop::collection::vec((-20i32..20).prop_map(|v| v as f32 / 4.0), n * dim),
                prop::collection::vec(-6.0f32..6.0, 10 * dim),
            )
        },
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn tree_assignment_is_greedy_nearest_child((dim, _n, k, depth, seed, data, queries) in case()) {
        let p = Params { k, depth, seed, ..Params::default() };
        let v = train_channel("c", &data, dim, &p, &no_progress).unwrap();
        let rows = v.to_rows();
        // Through the table, as the pipeline reads it.
        let v = Vocabulary::from_rows(&rows, Method::Tree, k).unwrap();
        let v = &v.channels()[0];
        let paths = assign_channel(v, &queries, dim).unwrap();
        for (q, path) in queries.chunks_exact(dim).zip(paths.iter()) {
            prop_assert!(!path.is_empty());
            check_tree(&rows, q, path, depth);
            prop_assert_eq!(v.path(q).unwrap(), path.to_vec());
        }
    }

    #[test]
    fn residual_assignment_is_nearest_at_every_level((dim, _n, k, depth, seed, data, queries) in case()) {
        let p = Params { method: Method::Residual, k, depth, seed, ..Params::default() };
        let v = train_channel("c", &data, dim, &p, &no_progress).unwrap();
        let rows = v.to_rows();
        let v = Vocabulary::from_rows(&rows, Method::Residual, k).unwrap();
        let v = &v.channels()[0];
        let paths = assign_channel(v, &queries, dim).unwrap();
        for (q, path) in queries.chunks_exact(dim).zip(paths.iter()) {
            check_residual(&rows, q, path, k, depth);
        }
    }
}
