//! `larc vocabulary train/assign` through Parquet on real descriptors, both methods, and the
//! loop-closure run on RTAB-Map's sequence with its ground-truth matrix.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use larc_e2e::*;
use larc_schemas::{Table, vocabulary, words};

#[test]
fn both_methods_round_trip_through_parquet_and_are_deterministic() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    larc_in(
        d,
        [
            "decode".as_ref(),
            dataset("rtabmap_samples/sequence").as_os_str(),
            "--out".as_ref(),
            "f.parquet".as_ref(),
            "-q".as_ref(),
        ],
    )
    .success();
    larc_in(
        d,
        [
            "keypoints",
            "--frames",
            "f.parquet",
            "--out",
            "k.parquet",
            "-q",
        ],
    )
    .success();
    larc_in(
        d,
        [
            "histograms",
            "--frames",
            "f.parquet",
            "--keypoints",
            "k.parquet",
            "--out",
            "d.parquet",
            "-q",
        ],
    )
    .success();
    for method in ["tree", "residual"] {
        for threads in ["1", "2"] {
            // Same file names in both folders: tables name their inputs.
            let sub = d.join(format!("{method}_{threads}"));
            std::fs::create_dir(&sub).unwrap();
            std::fs::copy(d.join("d.parquet"), sub.join("d.parquet")).unwrap();
            larc_in(
                &sub,
                [
                    "--threads",
                    threads,
                    "vocabulary",
                    "train",
                    "--descriptors",
                    "d.parquet",
                    "--out",
                    "v.parquet",
                    "--method",
                    method,
                    "--k",
                    "6",
                    "--depth",
                    "3",
                    "--seed",
                    "7",
                    "-q",
                ],
            )
            .success();
            larc_in(
                &sub,
                [
                    "--threads",
                    threads,
                    "vocabulary",
                    "assign",
                    "--vocabulary",
                    "v.parquet",
                    "--descriptors",
                    "d.parquet",
                    "--out",
                    "w.parquet",
                    "-q",
                ],
            )
            .success();
            std::fs::copy(
                sub.join("v.parquet"),
                d.join(format!("v_{method}_{threads}.parquet")),
            )
            .unwrap();
            std::fs::copy(
                sub.join("w.parquet"),
                d.join(format!("w_{method}_{threads}.parquet")),
            )
            .unwrap();
        }
        assert!(
            same_bytes(
                &d.join(format!("v_{method}_1.parquet")),
                &d.join(format!("v_{method}_2.parquet"))
            ),
            "{method}: vocabulary differs between thread counts"
        );
        assert!(
            same_bytes(
                &d.join(format!("w_{method}_1.parquet")),
                &d.join(format!("w_{method}_2.parquet"))
            ),
            "{method}: words differ between thread counts"
        );
        let (vprov, nodes) = larc_io::tables::read_rows(
            &d.join(format!("v_{method}_1.parquet")),
            Table::Vocabulary,
            vocabulary::from_batch,
        )
        .unwrap();
        assert_eq!(vprov.extra["method"], method);
        assert_eq!(vprov.extra["k"], "6");
        assert_eq!(vprov.extra["seed"], "7");
        let channels: std::collections::BTreeSet<&str> =
            nodes.iter().map(|n| n.channel.as_str()).collect();
        assert_eq!(
            channels.into_iter().collect::<Vec<_>>(),
            vec!["colour", "edge", "texture"]
        );
        let (wprov, ws) = larc_io::tables::read_rows(
            &d.join(format!("w_{method}_1.parquet")),
            Table::Words,
            words::from_batch,
        )
        .unwrap();
        assert_eq!(wprov.traversals["sequence"], 84);
        assert!(!ws.is_empty() && ws.iter().all(|w| !w.path.is_empty() && w.path.len() <= 3));
        if method == "residual" {
            assert!(
                ws.iter().all(|w| w.path.len() == 3),
                "residual paths have every level"
            );
            assert!(
                ws.iter()
                    .all(|w| w.path[0] < 6 && w.path[1] < 36 && w.path[2] < 216)
            );
        }
    }
    // A different seed gives a different vocabulary.
    let (_, a) = larc_io::tables::read_rows(
        &d.join("v_tree_1.parquet"),
        Table::Vocabulary,
        vocabulary::from_batch,
    )
    .unwrap();
    larc_in(
        d,
        [
            "vocabulary",
            "train",
            "--descriptors",
            "d.parquet",
            "--out",
            "v_seed.parquet",
            "--k",
            "6",
            "--seed",
            "8",
            "-q",
        ],
    )
    .success();
    let (_, b) = larc_io::tables::read_rows(
        &d.join("v_seed.parquet"),
        Table::Vocabulary,
        vocabulary::from_batch,
    )
    .unwrap();
    assert_ne!(a, b, "another seed, another vocabulary");
    let err = larc_in(
        d,
        [
            "vocabulary",
            "train",
            "--descriptors",
            "d.parquet",
            "--out",
            "v_big.parquet",
            "--k",
            "100000",
            "-q",
        ],
    )
    .failure();
    assert!(
        err.contains("fewer") || err.contains("descriptors"),
        "{err}"
    );
    assert!(!d.join("v_big.parquet").exists());
    let err = larc_in(
        d,
        [
            "vocabulary",
            "assign",
            "--vocabulary",
            "d.parquet",
            "--descriptors",
            "d.parquet",
            "--out",
            "w_bad.parquet",
        ],
    )
    .failure();
    assert!(
        err.contains("d.parquet") && err.contains("`vocabulary` table"),
        "{err}"
    );
}

#[test]
fn loop_closure_on_rtabmap_counts_first_visits_as_queries_without_a_match() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let pipeline = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../examples/rtabmap_loop.toml"
    ))
    .unwrap();
    let pipeline = pipeline.replace("../shared", &shared().display().to_string());
    std::fs::write(tmp.path().join("p.toml"), pipeline).unwrap();
    let run = tmp.path().join("run");
    larc([
        "run",
        tmp.path().join("p.toml").to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "-q",
    ])
    .success();
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("metrics.json")).unwrap()).unwrap();
    let lar = &m["lar"]["sequence"];
    assert_eq!(lar["queries"], 84);
    assert_eq!(
        lar["queries_without_match"], 40,
        "frames 0-39 are first visits"
    );
    let r1 = lar["recall_at_1"].as_f64().unwrap();
    // At most 44 of 84 queries can be right; most revisits are found.
    assert!(r1 <= 44.0 / 84.0 + 1e-9 && r1 > 0.3, "Recall@1 {r1}");
    assert!(lar["roc_auc"].as_f64().unwrap() > 0.85);
}
