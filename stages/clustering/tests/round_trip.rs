//! Both methods survive the `vocabulary` table: rows → Arrow batch → rows → vocabulary gives
//! the same vocabulary, the same rows and the same words; and malformed tables are rejected.

// Test helpers outside #[test] functions unwrap too: a failure is a test failure.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use larc_clustering::{Method, Params, Vocabulary, no_progress, train};
use larc_schemas::vocabulary::{VocabularyNode, from_batch, to_batch};
use larc_schemas::{Table, validate};

fn trained(method: Method) -> (Vocabulary, Vec<larc_schemas::descriptors::DescriptorRow>) {
    let colour = common::histograms(4000, 12, 5, 2, 1);
    let edge = common::histograms(3000, 9, 4, 3, 2);
    let rows = common::rows(&[("edge", &edge, 9), ("colour", &colour, 12)]);
    let p = Params {
        method,
        k: 5,
        depth: 3,
        ..Params::default()
    };
    (train(&rows, &p, &no_progress).unwrap(), rows)
}

#[test]
fn both_methods_round_trip_through_the_vocabulary_batch() {
    for method in [Method::Tree, Method::Residual] {
        let (v, descriptors) = trained(method);
        assert_eq!(
            v.channels().iter().map(|c| c.channel()).collect::<Vec<_>>(),
            ["colour", "edge"]
        );
        let rows = v.to_rows();
        let batch = to_batch(&rows).unwrap();
        validate(Table::Vocabulary, &batch.schema(), "vocabulary.parquet").unwrap();
        let back = from_batch(&batch, "vocabulary.parquet").unwrap();
        assert_eq!(back, rows);
        let v2 = Vocabulary::from_rows(&back, method, 5).unwrap();
        assert_eq!(v2, v, "{method}");
        assert_eq!(v2.to_rows(), rows);
        assert_eq!(
            v2.assign(&descriptors).unwrap(),
            v.assign(&descriptors).unwrap()
        );
        // Bit-exact centroids.
        for (a, b) in back.iter().zip(&rows) {
            let bits =
                |r: &VocabularyNode| r.centroid.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(a), bits(b));
        }
    }
}

#[test]
fn a_tree_table_in_another_row_order_and_numbering_reads_the_same() {
    let (v, descriptors) = trained(Method::Tree);
    let mut rows = v.to_rows();
    // Renumber every node (ids no longer breadth-first) and shuffle the rows.
    let renumber = |id: u32| 1_000_000 - id * 7;
    for r in &mut rows {
        r.node = renumber(r.node);
        r.parent = r.parent.map(renumber);
    }
    rows.reverse();
    let v2 = Vocabulary::from_rows(&rows, Method::Tree, 5).unwrap();
    // Children keep their order by id, which renumbering reversed: paths are renumbered ids
    // only if sibling order does not matter for the nearest child, which holds without ties.
    let words = v.assign(&descriptors).unwrap();
    let words2 = v2.assign(&descriptors).unwrap();
    for (a, b) in words.iter().zip(&words2) {
        assert_eq!(
            a.path.iter().map(|&id| renumber(id)).collect::<Vec<_>>(),
            b.path
        );
    }
}

#[test]
fn words_of_assignment_are_one_row_per_descriptor_in_order() {
    let (v, descriptors) = trained(Method::Residual);
    let words = v.assign(&descriptors).unwrap();
    assert_eq!(words.len(), descriptors.len());
    for (w, d) in words.iter().zip(&descriptors) {
        assert_eq!(
            (&w.traversal, w.frame_index, w.keypoint, &w.channel),
            (&d.traversal, d.frame_index, d.keypoint, &d.channel)
        );
        assert_eq!(w.path.len(), 3);
    }
    let batch = larc_schemas::words::to_batch(&words).unwrap();
    assert_eq!(
        larc_schemas::words::from_batch(&batch, "words").unwrap(),
        words
    );
}

fn tree_rows() -> Vec<VocabularyNode> {
    let (v, _) = trained(Method::Tree);
    v.channel("edge").unwrap().to_rows()
}

fn rejected(rows: &[VocabularyNode], method: Method) -> String {
    Vocabulary::from_rows(rows, method, 5)
        .unwrap_err()
        .to_string()
}

#[test]
fn malformed_tree_tables_are_rejected_with_the_node_at_fault() {
    let good = tree_rows();
    let leaf = good.iter().position(|r| r.leaf && r.level == 3).unwrap();
    let leaf_id = good[leaf].node;

    let mut rows = good.clone();
    rows[leaf].parent = Some(999_999);
    let e = rejected(&rows, Method::Tree);
    assert!(
        e.contains(&format!("vocabulary table, channel `edge`, node {leaf_id}"))
            && e.contains("parent 999999 is not in the table"),
        "{e}"
    );

    let mut rows = good.clone();
    rows[leaf].level = 2;
    let e = rejected(&rows, Method::Tree);
    assert!(e.contains("one level below its parent"), "{e}");

    let mut rows = good.clone();
    rows[leaf].centroid.pop();
    let e = rejected(&rows, Method::Tree);
    assert!(
        e.contains("centroid has 8 values") && e.contains("has 9"),
        "{e}"
    );

    let mut rows = good.clone();
    rows[leaf].leaf = false;
    let e = rejected(&rows, Method::Tree);
    assert!(e.contains("leaf = false but it has 0 children"), "{e}");

    let mut rows = good.clone();
    let dup = rows[leaf].clone();
    rows.push(dup);
    assert!(rejected(&rows, Method::Tree).contains("appears twice"));

    let rows: Vec<_> = good
        .iter()
        .filter(|r| r.parent.is_some())
        .cloned()
        .collect();
    let e = rejected(&rows, Method::Tree);
    assert!(
        e.contains("both have no parent") || e.contains("no root"),
        "{e}"
    );

    let e = Vocabulary::from_rows(&good, Method::Tree, 3)
        .unwrap_err()
        .to_string();
    assert!(e.contains("5 children but k = 3"), "{e}");

    // A tree read as residual, and residual read as tree, say so.
    let e = rejected(&good, Method::Residual);
    assert!(e.contains("did you mean --method tree?"), "{e}");
    let (r, _) = trained(Method::Residual);
    let e = rejected(&r.to_rows(), Method::Tree);
    assert!(e.contains("did you mean --method residual?"), "{e}");

    // No rows is the vocabulary of no descriptors: it has no words, and every descriptor
    // gets the empty path (a channel it does not know included).
    let empty = Vocabulary::from_rows(&[], Method::Tree, 5).unwrap();
    assert!(empty.is_empty());
    let (_, descriptors) = trained(Method::Tree);
    let words = empty.assign(&descriptors).unwrap();
    assert_eq!(words.len(), descriptors.len());
    assert!(words.iter().all(|w| w.path.is_empty()));

    // A chain deeper than paths can hold.
    let mut chain = vec![VocabularyNode {
        channel: "c".into(),
        node: 0,
        parent: None,
        level: 0,
        centroid: vec![],
        count: 1,
        leaf: false,
    }];
    for l in 1..=65 {
        chain.push(VocabularyNode {
            channel: "c".into(),
            node: l,
            parent: Some(l - 1),
            level: l,
            centroid: vec![0.0],
            count: 1,
            leaf: l == 65,
        });
    }
    assert!(rejected(&chain, Method::Tree).contains("65 levels; at most 64"));
    chain.truncate(65);
    chain[64].leaf = true;
    Vocabulary::from_rows(&chain, Method::Tree, 5).unwrap();
}

#[test]
fn malformed_residual_tables_are_rejected() {
    let (v, _) = trained(Method::Residual);
    let good = v.channel("colour").unwrap().to_rows();

    let mut rows = good.clone();
    rows[0].node = 7; // level 1 holds ids 0..5
    let e = rejected(&rows, Method::Residual);
    assert!(
        e.contains("channel `colour`, node 7") && e.contains("0..5"),
        "{e}"
    );

    let rows: Vec<_> = good.iter().filter(|r| r.level != 2).cloned().collect();
    let e = rejected(&rows, Method::Residual);
    assert!(e.contains("level 2 is missing"), "{e}");

    let rows: Vec<_> = good
        .iter()
        .filter(|r| !(r.level == 1 && r.node == 0))
        .cloned()
        .collect();
    let e = rejected(&rows, Method::Residual);
    assert!(e.contains("without centroid 0"), "{e}");

    let mut rows = good.clone();
    rows[0].leaf = true;
    assert!(rejected(&rows, Method::Residual).contains("only the last level"));

    let mut rows = good.clone();
    rows[3].centroid.push(0.0);
    assert!(
        rejected(&rows, Method::Residual).contains("all centroids of a channel have one length")
    );
}
