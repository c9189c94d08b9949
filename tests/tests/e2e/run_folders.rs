//! A run folder belongs to one pipeline, and `larc demo` writes only into folders it made
//! (issue 19): a second pipeline run into a folder leaves exactly what a run into a fresh
//! folder leaves, and the report draws only that; a user's folder is never the demo's.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use larc_e2e::*;

/// The first 6 s (30 frames) of day_left as the map and of `query` as the queries, with the
/// kidnapping experiment or without.
fn pipeline(dir: &Path, name: &str, query: &str, kidnap: bool) -> PathBuf {
    let kidnap = if kidnap {
        format!("[kidnap]\na = [\"day_left\"]\nb = [\"{query}\"]\nlocation = \"window:10\"\n")
    } else {
        String::new()
    };
    let text = format!(
        "[inputs.day_left]\npath = \"{}\"\nend = \"+5.8\"\n[inputs.{query}]\npath = \"{}\"\nend = \"+5.8\"\n\n\
         [roles]\nvocabulary = [\"day_left\"]\nreference = [\"day_left\"]\nqueries = [\"{query}\"]\n\n\
         [ground_truth]\ntolerance = 2\n\n{kidnap}",
        fixture("gardens_point_day_left.mcap").display(),
        fixture(&format!("gardens_point_{query}.mcap")).display()
    );
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn manifest_names(run: &Path) -> BTreeSet<String> {
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("manifest.json")).unwrap()).unwrap();
    m["artifacts"]
        .as_object()
        .unwrap()
        .keys()
        .cloned()
        .collect()
}

/// Every file of a run folder but its lock, by relative path, with its bytes.
fn tables(run: &Path) -> BTreeMap<String, Vec<u8>> {
    files_under(run)
        .into_iter()
        .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
        .map(|p| {
            (
                p.strip_prefix(run).unwrap().display().to_string(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect()
}

#[test]
fn a_second_pipeline_into_a_run_folder_leaves_only_its_own_artifacts() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let first = pipeline(dir, "first.toml", "day_right", true);
    let second = pipeline(dir, "second.toml", "night_right", false);
    let out = dir.join("run");
    let fresh = dir.join("fresh");
    let (out_s, fresh_s) = (out.to_str().unwrap(), fresh.to_str().unwrap());
    larc(["run", first.to_str().unwrap(), "--out", out_s, "-q"]).success();
    larc(["report", out_s, "-q"]).success();
    assert!(out.join("kidnap/scores_A.parquet").is_file());
    assert!(out.join("report/index.html").is_file());
    let again = larc(["run", second.to_str().unwrap(), "--out", out_s]);
    let err = again.stderr();
    assert!(again.ok(), "{err}");
    assert!(
        err.contains("artifact(s) of the folder's previous pipeline that this one does not make")
            && err.contains("kidnap")
            && err.contains("scores/day_right"),
        "the run says what it removed:\n{err}"
    );
    larc(["run", second.to_str().unwrap(), "--out", fresh_s, "-q"]).success();
    assert_eq!(
        manifest_names(&out),
        manifest_names(&fresh),
        "the manifest holds the second pipeline's artifacts and nothing else"
    );
    let (got, want) = (tables(&out), tables(&fresh));
    assert_eq!(
        got.keys().collect::<Vec<_>>(),
        want.keys().collect::<Vec<_>>()
    );
    assert!(got == want, "the tables are a fresh run's, byte for byte");
    assert!(!out.join("kidnap").exists(), "{:?}", files_under(&out));
    assert!(
        !out.join("report").exists(),
        "the first pipeline's report is gone"
    );
    // The report draws only what the second pipeline made.
    larc(["report", out_s, "-q"]).success();
    let md = std::fs::read_to_string(out.join("report/report.md")).unwrap();
    assert!(md.contains("night_right"), "{md}");
    assert!(!md.contains("day_right"), "{md}");
}

#[test]
fn the_demo_refuses_a_folder_it_did_not_make() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("mine");
    std::fs::create_dir_all(out.join("pipelines")).unwrap();
    std::fs::create_dir_all(out.join("runs/lab")).unwrap();
    let mine = "# my own lab pipeline\n";
    std::fs::write(out.join("pipelines/lab.toml"), mine).unwrap();
    std::fs::write(out.join("runs/lab/manifest.json"), "{}").unwrap();
    let before = files_under(&out);
    let err = larc(["demo", "--out", out.to_str().unwrap(), "--size", "small"]).failure();
    assert!(
        err.contains(out.to_str().unwrap()) && err.contains(".larc-demo"),
        "the error names the folder and what would make it the demo's:\n{err}"
    );
    assert_eq!(files_under(&out), before, "nothing was written");
    assert_eq!(
        std::fs::read_to_string(out.join("pipelines/lab.toml")).unwrap(),
        mine
    );
}
