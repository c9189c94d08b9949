//! The clustering recovers structure that is there: well-separated blobs become one node each,
//! a two-level hierarchy becomes a two-level tree (and a two-level residual chain), and the
//! vocabulary's counts are what assignment of its own training data gives.

// Test helpers outside #[test] functions unwrap too: a failure is a test failure.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::collections::{BTreeMap, BTreeSet};

use larc_clustering::{Method, Params, assign_channel, no_progress, train_channel};

fn params(method: Method, k: u32, depth: u32, seed: u64) -> Params {
    Params {
        method,
        k,
        depth,
        seed,
        ..Params::default()
    }
}

/// For each truth class the set of ids seen at level `l`; recovery means one id per class and
/// distinct ids across classes.
fn ids_by_class(
    paths: &larc_clustering::Paths,
    truth: &[usize],
    level: usize,
) -> BTreeMap<usize, BTreeSet<u32>> {
    let mut by: BTreeMap<usize, BTreeSet<u32>> = BTreeMap::new();
    for (p, &t) in paths.iter().zip(truth) {
        by.entry(t).or_default().insert(p[level]);
    }
    by
}

fn assert_one_to_one(by: &BTreeMap<usize, BTreeSet<u32>>, classes: usize) {
    assert_eq!(by.len(), classes);
    let mut all = BTreeSet::new();
    for (class, ids) in by {
        assert_eq!(ids.len(), 1, "class {class} is split over nodes {ids:?}");
        assert!(
            all.insert(*ids.first().unwrap()),
            "two classes share node {ids:?}"
        );
    }
}

#[test]
fn three_far_apart_blobs_become_three_nodes() {
    let centres = vec![
        vec![0.0, 0.0, 0.0, 0.0],
        vec![100.0, 0.0, 50.0, 0.0],
        vec![0.0, 100.0, 0.0, -80.0],
    ];
    let (data, truth) = common::blobs(&centres, 200, 1.0, 7);
    for method in [Method::Tree, Method::Residual] {
        for seed in 0..5 {
            let v =
                train_channel("c", &data, 4, &params(method, 3, 1, seed), &no_progress).unwrap();
            let rows = v.to_rows();
            let level1: Vec<_> = rows.iter().filter(|r| r.level == 1).collect();
            assert_eq!(level1.len(), 3, "{method} seed {seed}");
            assert!(
                level1.iter().all(|r| r.count == 200),
                "{method} seed {seed}: {level1:?}"
            );
            let paths = assign_channel(&v, &data, 4).unwrap();
            assert_one_to_one(&ids_by_class(&paths, &truth, 0), 3);
            // Each centroid is its blob's mean, close to the true centre.
            for r in level1 {
                let near = centres
                    .iter()
                    .any(|c| c.iter().zip(&r.centroid).all(|(a, b)| (a - b).abs() < 0.5));
                assert!(near, "{method} seed {seed}: centroid {:?}", r.centroid);
            }
        }
    }
}

/// 3 groups far apart, each of 3 subgroups; the subgroup offsets are the same in every group,
/// so the residual after level 1 is the subgroup's offset.
fn hierarchy() -> (Vec<f32>, Vec<usize>, Vec<usize>) {
    let groups = [[0.0f32, 0.0, 0.0], [1000.0, 0.0, 0.0], [0.0, 1000.0, 500.0]];
    let offsets = [[0.0f32, 0.0, 30.0], [30.0, 0.0, 0.0], [0.0, 30.0, 0.0]];
    let mut centres = Vec::new();
    for g in &groups {
        for o in &offsets {
            centres.push(g.iter().zip(o).map(|(a, b)| a + b).collect::<Vec<f32>>());
        }
    }
    let (data, truth) = common::blobs(&centres, 100, 1.0, 11);
    let group = truth.iter().map(|t| t / 3).collect();
    let offset = truth.iter().map(|t| t % 3).collect();
    (data, group, offset)
}

#[test]
fn a_two_level_hierarchy_becomes_a_two_level_tree() {
    let (data, group, offset) = hierarchy();
    let fine: Vec<usize> = group.iter().zip(&offset).map(|(g, o)| g * 3 + o).collect();
    for seed in 0..3 {
        let v = train_channel(
            "c",
            &data,
            3,
            &params(Method::Tree, 3, 2, seed),
            &no_progress,
        )
        .unwrap();
        let paths = assign_channel(&v, &data, 3).unwrap();
        assert!(paths.iter().all(|p| p.len() == 2));
        assert_one_to_one(&ids_by_class(&paths, &group, 0), 3);
        assert_one_to_one(&ids_by_class(&paths, &fine, 1), 9);
        // Breadth-first ids: level 1 is nodes 1..=3, level 2 is nodes 4..=12, and the children
        // of a node are consecutive.
        let rows = v.to_rows();
        assert_eq!(rows.len(), 13);
        for r in &rows {
            let want = match r.node {
                0 => 0,
                1..=3 => 1,
                _ => 2,
            };
            assert_eq!(r.level, want);
            if r.level == 2 {
                assert_eq!(r.parent, Some(1 + (r.node - 4) / 3));
                assert!(r.leaf);
            }
        }
    }
}

#[test]
fn residual_levels_recover_the_group_then_the_offset() {
    let (data, group, offset) = hierarchy();
    for seed in 0..3 {
        let v = train_channel(
            "c",
            &data,
            3,
            &params(Method::Residual, 3, 2, seed),
            &no_progress,
        )
        .unwrap();
        let paths = assign_channel(&v, &data, 3).unwrap();
        assert_one_to_one(&ids_by_class(&paths, &group, 0), 3);
        // The second winner (id mod k) names the offset, the same in every group: one global set
        // of residual centroids.
        let winners: Vec<u32> = paths.iter().map(|p| p[1] % 3).collect();
        let mut by: BTreeMap<usize, BTreeSet<u32>> = BTreeMap::new();
        for (w, &o) in winners.iter().zip(&offset) {
            by.entry(o).or_default().insert(*w);
        }
        assert_one_to_one(&by, 3);
        // Level-2 ids encode the path: id = w1·k + w2.
        for p in paths.iter() {
            assert_eq!(p[1] / 3, p[0]);
        }
        let rows = v.to_rows();
        assert_eq!(rows.len(), 6);
        assert!(rows.iter().all(|r| r.parent.is_none()));
        let level2: Vec<u32> = rows
            .iter()
            .filter(|r| r.level == 2)
            .map(|r| r.node)
            .collect();
        assert_eq!(level2, vec![3, 4, 5]);
    }
}

#[test]
fn counts_are_what_assignment_of_the_training_data_gives() {
    let dim = 24;
    let data = common::histograms(30_000, dim, 6, 3, 5);
    for method in [Method::Tree, Method::Residual] {
        let p = Params {
            method,
            k: 8,
            depth: 3,
            seed_sample: 5000,
            ..Params::default()
        };
        let v = train_channel("edge", &data, dim, &p, &no_progress).unwrap();
        let paths = assign_channel(&v, &data, dim).unwrap();
        let mut seen: BTreeMap<(u32, u32), u64> = BTreeMap::new();
        for path in paths.iter() {
            for (l, &id) in path.iter().enumerate() {
                *seen.entry((l as u32 + 1, id)).or_default() += 1;
            }
        }
        let rows = v.to_rows();
        match method {
            Method::Tree => {
                for r in rows.iter().filter(|r| r.level > 0) {
                    assert_eq!(
                        seen.get(&(r.level, r.node)).copied().unwrap_or(0),
                        r.count,
                        "{r:?}"
                    );
                }
                let root = &rows[0];
                assert_eq!(root.count, 30_000);
                assert!(rows.iter().filter(|r| r.level == 1).count() == 8);
            }
            Method::Residual => {
                // Residual counts are per winner, over all paths.
                for r in &rows {
                    let w = r.node - (r.level - 1) * 8;
                    let n: u64 = seen
                        .iter()
                        .filter(|((l, id), _)| *l == r.level && id % 8 == w)
                        .map(|(_, n)| n)
                        .sum();
                    assert_eq!(n, r.count, "{r:?}");
                }
                assert_eq!(rows.len(), 24);
            }
        }
    }
}
