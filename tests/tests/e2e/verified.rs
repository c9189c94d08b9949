//! Robustness, round three (issue 26): what is reused is verified. Every artifact a command
//! reuses or reads from a run folder (`metrics.json` and the report's inputs, a map's tables
//! opened by `larc localize` and the nodes) is checked against the hash the manifest records;
//! a file that changed is made again by a rerun, and refused by the commands that only read,
//! with the file, what was recorded and how to recover. (The Ray shard files checked before
//! their merge are in `ray.rs`.)
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::zenoh_common::*;
use larc_e2e::*;

/// The first 30 frames of Gardens Point day_left (map) and day_right (queries), `profile`.
fn pipeline(dir: &Path, profile: &str) -> PathBuf {
    let text = format!(
        "profile = \"{profile}\"\n[inputs.day_left]\npath = \"{}\"\nend = \"+5.8\"\n[inputs.day_right]\npath = \"{}\"\nend = \"+5.8\"\n[roles]\nvocabulary = [\"day_left\"]\nreference = [\"day_left\"]\nqueries = [\"day_right\"]\n",
        fixture("gardens_point_day_left.mcap").display(),
        fixture("gardens_point_day_right.mcap").display()
    );
    let path = dir.join(format!("{profile}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

fn run(pipeline: &Path, out: &Path) -> Run {
    larc([
        "run".as_ref(),
        pipeline.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ])
}

/// A way to damage a file.
type Damage = Box<dyn Fn(&Path)>;

/// The metrics of a JSON text with day_right's Recall@1 edited.
fn edited(text: &str) -> String {
    let mut v: serde_json::Value = serde_json::from_str(text).unwrap();
    v["lar"]["day_right"]["recall_at_1"] = 0.999.into();
    serde_json::to_string_pretty(&v).unwrap()
}

/// An edited and a truncated `metrics.json`, and a truncated scores table: `report` and
/// `compare` refuse them naming the file, what the manifest recorded and how to recover; a
/// rerun says what changed, makes them again (nothing else), and ends with the original bytes.
#[test]
fn an_edited_or_truncated_artifact_is_refused_by_readers_and_made_again_by_a_rerun() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let p = pipeline(tmp.path(), "robust");
    let a = tmp.path().join("a");
    run(&p, &a).success();
    let original = std::fs::read(a.join("metrics.json")).unwrap();
    let scores = std::fs::read(a.join("scores/day_right.parquet")).unwrap();

    let damages: [(&str, Damage); 3] = [
        (
            "metrics.json",
            Box::new(|f: &Path| {
                let text = std::fs::read_to_string(f).unwrap();
                std::fs::write(f, edited(&text)).unwrap();
            }),
        ),
        (
            "metrics.json",
            Box::new(|f: &Path| {
                let bytes = std::fs::read(f).unwrap();
                std::fs::write(f, &bytes[..bytes.len() / 2]).unwrap();
            }),
        ),
        (
            "scores/day_right.parquet",
            Box::new(|f: &Path| {
                let bytes = std::fs::read(f).unwrap();
                std::fs::write(f, &bytes[..bytes.len() - 100]).unwrap();
            }),
        ),
    ];
    for (i, (rel, damage)) in damages.iter().enumerate() {
        damage(&a.join(rel));
        let file = a.join(rel).display().to_string();
        let err = larc(["report".as_ref(), a.as_os_str()]).failure();
        assert!(
            err.contains(&file) && err.contains("the manifest records") && err.contains("larc run"),
            "case {i}: report: {err}"
        );
        assert!(
            !a.join("report/index.html").exists(),
            "case {i}: a report was written over an unverified file"
        );
        if *rel == "metrics.json" {
            let err = larc(["compare".as_ref(), a.as_os_str(), a.as_os_str()]).failure();
            assert!(
                err.contains(&file) && err.contains("the manifest records"),
                "case {i}: compare: {err}"
            );
        }
        let rerun = run(&p, &a);
        let err = rerun.stderr();
        rerun.success();
        assert!(
            err.contains("not reused") && err.contains(&file),
            "case {i}: the rerun says what changed:\n{err}"
        );
        if *rel == "metrics.json" {
            assert!(!err.contains("metrics: current"), "case {i}:\n{err}");
        }
        assert!(
            std::fs::read(a.join("metrics.json")).unwrap() == original,
            "case {i}: metrics.json is not made again"
        );
        assert!(
            std::fs::read(a.join("scores/day_right.parquet")).unwrap() == scores,
            "case {i}: the scores are not made again"
        );
        // Only what changed was made again.
        let again = run(&p, &a);
        let computed = again.stdout();
        assert!(computed.contains("0 computed"), "case {i}: {computed}");
    }
    larc(["report".as_ref(), a.as_os_str(), "-q".as_ref()]).success();
}

/// A map whose tables changed after its run: `larc localize` refuses it before localising,
/// naming the table (a thesis map's query scores too, which its relocaliser calibrates on), and
/// so does a words or score node taking it with `--map`.
#[test]
fn a_map_whose_tables_changed_is_refused_by_localize_and_the_nodes() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    for (profile, table, other) in [
        (
            "robust",
            "global/day_left.parquet",
            "global/day_right.parquet",
        ),
        ("thesis", "location_index.parquet", "words/day_left.parquet"),
        ("thesis", "vocabulary.parquet", "frames/day_left.parquet"),
        // What the relocaliser's calibration is learned from, at load.
        (
            "thesis",
            "scores/day_right.parquet",
            "posteriors/day_right.parquet",
        ),
    ] {
        let map = dir.join(format!("map_{profile}"));
        if !map.exists() {
            run(&pipeline(dir, profile), &map).success();
        }
        let target = map.join(table);
        let saved = std::fs::read(&target).unwrap();
        // Another valid table of the same run in its place: its schema check alone would not
        // tell (for the global descriptors it is even of the same table kind).
        std::fs::copy(map.join(other), &target).unwrap();
        let ep = endpoint();
        let err = larc([
            "localize",
            "--map",
            map.to_str().unwrap(),
            "--listen",
            &ep,
            "--count",
            "1",
        ])
        .failure();
        assert!(
            err.contains(&target.display().to_string())
                && err.contains("the manifest records")
                && err.contains("the map cannot be trusted"),
            "{profile} {table}: {err}"
        );
        // The nodes read no query scores.
        if profile == "thesis" && !table.starts_with("scores/") {
            let stage = if table == "vocabulary.parquet" {
                "words"
            } else {
                "score"
            };
            let started = std::time::Instant::now();
            let err = larc([
                "node",
                stage,
                "--run",
                "x",
                "--map",
                map.to_str().unwrap(),
                "--listen",
                &ep,
            ])
            .failure();
            assert!(
                err.contains(&target.display().to_string()) && err.contains("the manifest records"),
                "node {stage}: {err}"
            );
            assert!(started.elapsed() < Duration::from_secs(60));
        }
        std::fs::write(&target, saved).unwrap();
    }
}
