//! LA-R and LA-RC end to end on Gardens Point: decode → keypoints → histograms → vocabulary →
//! words → index → score → metrics / kidnap / filter, through the `larc` command.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use larc_e2e::*;

/// The words of the three Gardens Point traversals, with a vocabulary trained on day_left,
/// made once for all tests of this file.
struct Words {
    _dir: tempfile::TempDir,
    dir: PathBuf,
}

fn words() -> &'static Words {
    static WORDS: OnceLock<Words> = OnceLock::new();
    WORDS.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().to_path_buf();
        for t in ["day_left", "day_right", "night_right"] {
            let mcap = fixture(&format!("gardens_point_{t}.mcap"));
            larc_in(
                &d,
                [
                    "decode".as_ref(),
                    mcap.as_os_str(),
                    "--traversal".as_ref(),
                    t.as_ref(),
                    "--out".as_ref(),
                    format!("f_{t}.parquet").as_ref(),
                    "-q".as_ref(),
                ],
            )
            .success();
            larc_in(
                &d,
                [
                    "keypoints",
                    "--frames",
                    &format!("f_{t}.parquet"),
                    "--out",
                    &format!("k_{t}.parquet"),
                    "-q",
                ],
            )
            .success();
            larc_in(
                &d,
                [
                    "histograms",
                    "--frames",
                    &format!("f_{t}.parquet"),
                    "--keypoints",
                    &format!("k_{t}.parquet"),
                    "--out",
                    &format!("d_{t}.parquet"),
                    "-q",
                ],
            )
            .success();
        }
        larc_in(
            &d,
            [
                "vocabulary",
                "train",
                "--descriptors",
                "d_day_left.parquet",
                "--out",
                "vocabulary.parquet",
                "-q",
            ],
        )
        .success();
        for t in ["day_left", "day_right", "night_right"] {
            larc_in(
                &d,
                [
                    "vocabulary",
                    "assign",
                    "--vocabulary",
                    "vocabulary.parquet",
                    "--descriptors",
                    &format!("d_{t}.parquet"),
                    "--out",
                    &format!("w_{t}.parquet"),
                    "-q",
                ],
            )
            .success();
        }
        larc_in(
            &d,
            [
                "index",
                "--words",
                "w_day_left.parquet",
                "--out",
                "index.parquet",
                "-q",
            ],
        )
        .success();
        Words { _dir: dir, dir: d }
    })
}

fn json(run: Run) -> serde_json::Value {
    serde_json::from_str(&run.success()).unwrap()
}

fn dir() -> &'static Path {
    &words().dir
}

#[test]
fn la_r_day_left_to_day_right_beats_the_thesis_with_every_norm() {
    require!();
    let mut aucs = Vec::new();
    for norm in ["thesis", "l1", "l2", "cosine", "dbow-l1"] {
        let scores = format!("s_{norm}.parquet");
        larc_in(
            dir(),
            [
                "score",
                "--index",
                "index.parquet",
                "--words",
                "w_day_right.parquet",
                "--out",
                &scores,
                "--norm",
                norm,
                "-q",
            ],
        )
        .success();
        let m = json(larc_in(
            dir(),
            ["metrics", "--scores", &scores, "--tolerance", "2", "--json"],
        ));
        assert_eq!(m["queries"], 200);
        assert_eq!(m["tolerance"], 2);
        let auc = m["roc_auc"].as_f64().unwrap();
        let r1 = m["recall_at_1"].as_f64().unwrap();
        let r5 = m["recall_at_5"].as_f64().unwrap();
        // The thesis' own AUCs (74.8 %, 77.8 %) are the floor; on this pair larc reaches ~0.89+.
        assert!(auc > 0.85, "{norm}: ROC AUC {auc}");
        assert!(r1 > 0.4 && r5 > r1, "{norm}: Recall@1 {r1}, Recall@5 {r5}");
        for key in ["pr_auc", "recall_at_100p"] {
            assert!(m[key].as_f64().is_some(), "{norm}: {key} missing");
        }
        aucs.push(auc);
    }
    // The normalisations change the result: not all the same number.
    assert!(aucs.iter().any(|a| (a - aucs[0]).abs() > 1e-3), "{aucs:?}");
}

#[test]
fn kidnapping_with_ten_frame_windows_is_far_above_chance_in_both_partitions() {
    require!();
    let out = json(larc_in(
        dir(),
        [
            "kidnap",
            "--a",
            "w_day_left.parquet",
            "--b",
            "w_day_right.parquet",
            "--location",
            "window:10",
            "--json",
        ],
    ));
    assert_eq!(out["queries"], 40);
    let parts = out["partitions"].as_array().unwrap();
    assert_eq!(parts.len(), 2);
    for p in parts {
        assert_eq!(p["queries"], 20);
        assert!((p["chance_correct"].as_f64().unwrap() - 1.0).abs() < 1e-9);
        // The thesis: 19/32 correct (0.59), AUC 0.748 and 0.778 — the floor.
        assert!(p["accuracy"].as_f64().unwrap() >= 0.6, "{p}");
        assert!(p["roc_auc"].as_f64().unwrap() >= 0.78, "{p}");
    }
}

#[test]
fn la_rc_filtering_is_clearly_above_single_image_la_r() {
    require!();
    larc_in(
        dir(),
        [
            "score",
            "--index",
            "index.parquet",
            "--words",
            "w_day_right.parquet",
            "--out",
            "s_route.parquet",
            "-q",
        ],
    )
    .success();
    larc_in(
        dir(),
        [
            "filter",
            "--scores",
            "s_route.parquet",
            "--out",
            "p.parquet",
            "--transition",
            "0.25,0.5,0.25",
            "--observation",
            "0.25,0.5,0.25",
            "-q",
        ],
    )
    .success();
    let m = json(larc_in(
        dir(),
        [
            "metrics",
            "--posteriors",
            "p.parquet",
            "--scores",
            "s_route.parquet",
            "--tolerance",
            "2",
            "--json",
        ],
    ));
    let filtered = m["recall_at_1"].as_f64().unwrap();
    let lar = m["lar_recall_at_1"].as_f64().unwrap();
    assert!(filtered > 0.85, "filtered Recall@1 {filtered}");
    assert!(filtered > lar + 0.2, "filtered {filtered} vs LA-R {lar}");
    let acc: Vec<f64> = m["accuracy"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let ent: Vec<f64> = m["mean_entropy"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(acc.len(), 10);
    assert!(
        acc[9] > acc[0] + 0.2,
        "multistart accuracy grows with steps: {acc:?}"
    );
    assert!(ent[9] < ent[0] - 1.0, "entropy falls with steps: {ent:?}");
    assert!(ent[0] < (200f64).log2() + 1e-9);
}

#[test]
fn day_to_night_is_harder_but_still_above_chance() {
    require!();
    larc_in(
        dir(),
        [
            "score",
            "--index",
            "index.parquet",
            "--words",
            "w_night_right.parquet",
            "--out",
            "s_night.parquet",
            "-q",
        ],
    )
    .success();
    let m = json(larc_in(
        dir(),
        [
            "metrics",
            "--scores",
            "s_night.parquet",
            "--tolerance",
            "2",
            "--json",
        ],
    ));
    let auc = m["roc_auc"].as_f64().unwrap();
    // Viewpoint and illumination change together, and night frames are grey, so the colour
    // channel cannot help: measured 0.58 here (chance is 0.5).
    assert!(auc > 0.55, "day_left → night_right ROC AUC {auc}");
    let err = larc_in(dir(), ["metrics", "--scores", "s_night.parquet", "--json"]).failure();
    assert!(err.contains("give exactly one ground truth"), "{err}");
}
