//! `larc run`, `larc stage` and `larc compare` on a pipeline over the Gardens Point fixtures.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use larc_e2e::*;

/// A small pipeline: the first 60 frames of day_left (map, vocabulary) and day_right (queries).
fn pipeline_file(dir: &Path) -> PathBuf {
    let text = format!(
        r#"
profile = "thesis"
[inputs.day_left]
path = "{}"
end = "+11.8"
[inputs.day_right]
path = "{}"
end = "+11.8"

[roles]
vocabulary = ["day_left"]
reference = ["day_left"]
queries = ["day_right"]

[ground_truth]
tolerance = 2

[kidnap]
a = ["day_left"]
b = ["day_right"]
location = "window:10"
"#,
        fixture("gardens_point_day_left.mcap").display(),
        fixture("gardens_point_day_right.mcap").display()
    );
    let path = dir.join("pipeline.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn run_json(args: &[&str]) -> serde_json::Value {
    let mut all = vec!["run"];
    all.extend_from_slice(args);
    all.extend(["--json", "-q"]);
    serde_json::from_str(&larc(&all).success()).unwrap()
}

fn statuses(report: &serde_json::Value) -> BTreeMap<String, String> {
    report["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| {
            (
                n["name"].as_str().unwrap().to_owned(),
                n["status"].as_str().unwrap().to_owned(),
            )
        })
        .collect()
}

/// Every Parquet artifact of a run folder, by relative path, with its bytes.
fn artifacts(run: &Path) -> BTreeMap<String, Vec<u8>> {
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

fn manifest(run: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(run.join("manifest.json")).unwrap()).unwrap()
}

#[test]
fn a_run_writes_every_table_and_reruns_only_what_changed() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let pipeline = pipeline_file(tmp.path());
    let run_a = tmp.path().join("a");
    let first = run_json(&[pipeline.to_str().unwrap(), "--out", run_a.to_str().unwrap()]);
    let s = statuses(&first);
    assert!(s.values().all(|v| v == "computed"), "{s:?}");
    for name in [
        "frames/day_left",
        "keypoints/day_right",
        "descriptors/day_left",
        "vocabulary",
        "words/day_right",
        "location_index",
        "scores/day_right",
        "posteriors/day_right",
        "kidnap",
        "metrics",
    ] {
        assert!(s.contains_key(name), "{name} missing from {s:?}");
    }
    for f in [
        "pipeline.toml",
        "manifest.json",
        "metrics.json",
        "metrics.parquet",
        "frames/day_left.parquet",
        "posteriors/day_right.parquet",
        "kidnap/scores_A.parquet",
    ] {
        assert!(run_a.join(f).is_file(), "{f} missing");
    }
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_a.join("metrics.json")).unwrap())
            .unwrap();
    assert_eq!(metrics["lar"]["day_right"]["queries"], 60);
    assert!(
        metrics["larc"]["day_right"]["recall_at_1"]
            .as_f64()
            .unwrap()
            > 0.5
    );
    // The resolved pipeline file has every parameter.
    let resolved = std::fs::read_to_string(run_a.join("pipeline.toml")).unwrap();
    assert!(
        resolved.contains("[keypoints]") && resolved.contains("contrast_threshold"),
        "{resolved}"
    );

    // The run goes to a report with the thesis' figures.
    let index = larc(["report", run_a.to_str().unwrap(), "-q"]).success();
    assert!(index.trim().ends_with("index.html"), "{index}");
    let md = std::fs::read_to_string(run_a.join("report/report.md")).unwrap();
    for fig in ["Fig. 3.6", "Fig. 3.7", "Fig. 4.8", "Fig. 4.9"] {
        assert!(md.contains(fig), "{fig} missing from the report");
    }
    assert!(
        files_under(&run_a.join("report"))
            .iter()
            .filter(|p| p.extension().is_some_and(|e| e == "png"))
            .count()
            >= 8
    );
    std::fs::remove_dir_all(run_a.join("report")).unwrap();

    // Nothing changed: nothing recomputed, manifest untouched.
    let before = manifest(&run_a);
    let again = run_json(&[pipeline.to_str().unwrap(), "--out", run_a.to_str().unwrap()]);
    assert!(
        statuses(&again).values().all(|v| v == "reused"),
        "{:?}",
        statuses(&again)
    );
    assert_eq!(manifest(&run_a)["artifacts"], before["artifacts"]);

    // One parameter changed: only its stage and what depends on it.
    let changed = run_json(&[
        pipeline.to_str().unwrap(),
        "--out",
        run_a.to_str().unwrap(),
        "--set",
        "hmm.transition=[0.5,0.25,0.25]",
    ]);
    let s = statuses(&changed);
    let computed: Vec<&String> = s
        .iter()
        .filter(|(_, v)| *v == "computed")
        .map(|(k, _)| k)
        .collect();
    assert_eq!(computed, vec!["metrics", "posteriors/day_right"], "{s:?}");
    let after = manifest(&run_a);
    for name in [
        "frames/day_left",
        "vocabulary",
        "scores/day_right",
        "kidnap",
    ] {
        assert_eq!(
            after["artifacts"][name], before["artifacts"][name],
            "{name} must not be remade"
        );
    }
    assert_ne!(
        after["artifacts"]["posteriors/day_right"]["key"],
        before["artifacts"]["posteriors/day_right"]["key"]
    );

    // --from another run: upstream copied, the changed stage computed, compare names the change.
    let run_b = tmp.path().join("b");
    let from = run_json(&[
        "--from",
        run_a.to_str().unwrap(),
        "--set",
        "tfidf.norm=cosine",
        "--out",
        run_b.to_str().unwrap(),
    ]);
    let s = statuses(&from);
    assert_eq!(s["frames/day_left"], "copied");
    assert_eq!(s["location_index"], "copied");
    assert_eq!(s["scores/day_right"], "computed");
    assert_eq!(
        std::fs::read(run_a.join("vocabulary.parquet")).unwrap(),
        std::fs::read(run_b.join("vocabulary.parquet")).unwrap()
    );
    // A stage's side files travel with its table.
    assert_eq!(
        s["kidnap"], "computed",
        "the norm changed, so did the kidnapping"
    );
    for f in [
        "kidnap/outcome.json",
        "kidnap/scores_A.parquet",
        "kidnap/scores_B.parquet",
    ] {
        assert!(run_b.join(f).is_file(), "{f} missing after --from");
    }
    let run_c = tmp.path().join("c");
    let copied = run_json(&[
        "--from",
        run_a.to_str().unwrap(),
        "--out",
        run_c.to_str().unwrap(),
        "--set",
        "hmm.transition=[0.5,0.25,0.25]",
    ]);
    assert_eq!(statuses(&copied)["kidnap"], "copied");
    assert!(same_bytes(
        &run_a.join("kidnap/scores_B.parquet"),
        &run_c.join("kidnap/scores_B.parquet")
    ));
    assert!(run_c.join("kidnap/outcome.json").is_file());
    let cmp: serde_json::Value = serde_json::from_str(
        &larc([
            "compare",
            run_a.to_str().unwrap(),
            run_b.to_str().unwrap(),
            "--json",
        ])
        .success(),
    )
    .unwrap();
    let params: Vec<&str> = cmp["params"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["param"].as_str().unwrap())
        .collect();
    assert!(params.contains(&"tfidf.norm"), "{params:?}");
    let r1 = cmp["metrics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["metric"] == "lar.day_right.recall_at_1")
        .unwrap();
    assert!(
        r1["a"].is_number() && r1["b"].is_number() && r1["difference"].is_number(),
        "{r1}"
    );
    let text = larc(["compare", run_a.to_str().unwrap(), run_b.to_str().unwrap()]).success();
    assert!(
        text.contains("tfidf.norm")
            && text.contains("\"cosine\"")
            && text.contains("lar.day_right.roc_auc"),
        "{text}"
    );

    // larc stage reruns one stage in place.
    let staged: serde_json::Value = serde_json::from_str(
        &larc([
            "stage",
            "keypoints",
            "--run",
            run_b.to_str().unwrap(),
            "--json",
            "-q",
        ])
        .success(),
    )
    .unwrap();
    let s = statuses(&staged);
    assert_eq!(s["keypoints/day_left"], "computed");
    assert_eq!(s["frames/day_left"], "reused");
    assert_eq!(
        s["descriptors/day_left"], "reused",
        "same keypoints bytes, same key downstream"
    );
    let err = larc(["stage", "keypoint", "--run", run_b.to_str().unwrap()]).failure();
    assert!(err.contains("unknown stage `keypoint`"), "{err}");
}

#[test]
fn a_killed_run_resumes_to_the_same_tables_and_a_second_writer_is_refused() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let pipeline = pipeline_file(tmp.path());
    let clean = tmp.path().join("clean");
    run_json(&[pipeline.to_str().unwrap(), "--out", clean.to_str().unwrap()]);

    let killed = tmp.path().join("killed");
    let mut child = std::process::Command::new(larc_bin())
        .args([
            "run",
            pipeline.to_str().unwrap(),
            "--out",
            killed.to_str().unwrap(),
            "-q",
        ])
        .spawn()
        .unwrap();
    // Kill it once a few artifacts exist.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while std::time::Instant::now() < deadline
        && !killed.join("descriptors/day_left.parquet").exists()
    {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // While it runs, a second run on the same folder is refused.
    if child.try_wait().unwrap().is_none() {
        let err = larc([
            "run",
            pipeline.to_str().unwrap(),
            "--out",
            killed.to_str().unwrap(),
        ])
        .failure();
        assert!(
            err.contains("another larc is writing this run folder"),
            "{err}"
        );
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(
        !killed.join("metrics.parquet").exists(),
        "the run was killed before the end"
    );
    let resumed = run_json(&[
        pipeline.to_str().unwrap(),
        "--out",
        killed.to_str().unwrap(),
    ]);
    assert!(
        statuses(&resumed).values().any(|v| v == "reused"),
        "some work survived the kill"
    );
    let (a, b) = (artifacts(&clean), artifacts(&killed));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (name, bytes) in &a {
        assert!(
            bytes == &b[name],
            "{name} differs from the uninterrupted run"
        );
    }
    let leftovers: Vec<String> = artifacts_and_temps(&killed);
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
}

fn artifacts_and_temps(run: &Path) -> Vec<String> {
    files_under(run)
        .into_iter()
        .filter(|p| p.to_string_lossy().ends_with(".tmp"))
        .map(|p| p.display().to_string())
        .collect()
}

#[test]
fn pipeline_files_with_unknown_keys_or_impossible_parameters_are_refused() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let pipeline = pipeline_file(tmp.path());
    let out = tmp.path().join("run");
    let err = larc([
        "run",
        pipeline.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--set",
        "hmm.transtion=[1.0]",
    ])
    .failure();
    assert!(
        err.contains("transtion") && err.contains("pipeline.toml"),
        "{err}"
    );
    let err = larc([
        "run",
        pipeline.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--set",
        "keypoints.keypoints=0",
    ])
    .failure();
    assert!(err.contains("[keypoints]"), "{err}");
    assert!(!out.join("manifest.json").exists());
}

/// `larc` under a given umask, as a shell would start it.
fn larc_with_umask(umask: &str, args: &[&str]) -> Run {
    let output = std::process::Command::new("sh")
        .arg("-c")
        .arg(format!("umask {umask} && exec \"$0\" \"$@\""))
        .arg(larc_bin())
        .args(args)
        .output()
        .unwrap();
    Run { output }
}

/// Modes of the files under a folder, by relative path.
fn modes(root: &Path) -> BTreeMap<String, u32> {
    use std::os::unix::fs::PermissionsExt;
    files_under(root)
        .into_iter()
        .map(|p| {
            let mode = std::fs::metadata(&p).unwrap().permissions().mode() & 0o777;
            (p.strip_prefix(root).unwrap().display().to_string(), mode)
        })
        .collect()
}

/// Outputs are created as any new file is (0666 less the umask), not 0600 as a temporary file
/// would be, so that teammates' tools and a web server can read a run; the rename into place
/// stays atomic.
#[test]
fn outputs_have_the_usual_mode_of_new_files() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let pipeline = pipeline_file(dir);
    let run = dir.join("run");
    let (p, r) = (pipeline.display().to_string(), run.display().to_string());
    larc_with_umask("022", &["run", &p, "--out", &r, "-q"]).success();
    larc_with_umask("022", &["report", &r, "-q"]).success();
    // A copy from another run keeps the new file's mode, not the source's.
    let copy = dir.join("copy").display().to_string();
    larc_with_umask(
        "022",
        &[
            "run",
            "--from",
            &r,
            "--set",
            "tfidf.norm=l2",
            "--out",
            &copy,
            "-q",
        ],
    )
    .success();
    let frames = dir.join("frames.parquet").display().to_string();
    let input = fixture("rtabmap_raw_rgb8.mcap").display().to_string();
    larc_with_umask("022", &["decode", &input, "--out", &frames, "-q"]).success();
    let mut all = modes(&run);
    all.extend(
        modes(&dir.join("copy"))
            .into_iter()
            .map(|(k, v)| (format!("copy/{k}"), v)),
    );
    all.insert("frames.parquet".into(), modes(dir)["frames.parquet"]);
    assert!(all.len() > 20, "{all:?}");
    assert!(all.contains_key("report/index.html") && all.contains_key("copy/manifest.json"));
    let wrong: Vec<_> = all.iter().filter(|(_, m)| **m != 0o644).collect();
    assert!(wrong.is_empty(), "not 0644 under umask 022: {wrong:?}");
    // The umask is the user's to set: 077 keeps outputs private.
    let private = dir.join("private.parquet").display().to_string();
    larc_with_umask("077", &["decode", &input, "--out", &private, "-q"]).success();
    assert_eq!(modes(dir)["private.parquet"], 0o600);
}

/// `[hmm.learn]` in a pipeline learns the model (Baum–Welch on the query frames, as `larc filter
/// --learn`) and filters with it: the posteriors change, the learned model and its likelihoods
/// are in the table, the manifest and metrics.json, `larc compare` shows them, the report's
/// headline says which model was used, `larc localize` filters with it, and `larc filter
/// --learn` says what it learned in one line (the whole EM history with `--json`).
#[test]
fn a_pipeline_that_learns_filters_with_the_learned_model_everywhere() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let pipeline = pipeline_file(dir);
    let (given, learned) = (dir.join("given"), dir.join("learned"));
    let p = pipeline.display().to_string();
    larc(["run", &p, "--out", &given.display().to_string(), "-q"]).success();
    larc([
        "run",
        "--from",
        &given.display().to_string(),
        "--set",
        "hmm.learn={iterations=30}",
        "--out",
        &learned.display().to_string(),
        "-q",
    ])
    .success();
    let post = "posteriors/day_right.parquet";
    assert!(
        !same_bytes(&given.join(post), &learned.join(post)),
        "learning changed nothing"
    );
    let rec = &manifest(&learned)["artifacts"]["posteriors/day_right"]["learned"];
    let (before, after) = (
        rec["initial_log_likelihood"].as_f64().unwrap(),
        rec["log_likelihood"].as_f64().unwrap(),
    );
    assert!(
        after > before,
        "EM raises the likelihood: {before} → {after}"
    );
    assert!(rec["iterations"].as_u64().unwrap() <= 30);
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(learned.join("metrics.json")).unwrap())
            .unwrap();
    assert_eq!(metrics["models"]["day_right"]["model"], "learned");
    assert_eq!(
        metrics["models"]["day_right"]["log_likelihood"],
        rec["log_likelihood"]
    );
    let compare = larc([
        "compare",
        &given.display().to_string(),
        &learned.display().to_string(),
    ])
    .success();
    assert!(
        compare.contains("hmm.learn.iterations")
            && compare.contains("models.day_right.log_likelihood"),
        "{compare}"
    );
    larc(["report", &learned.display().to_string(), "-q"]).success();
    let md = std::fs::read_to_string(learned.join("report/report.md")).unwrap();
    assert!(md.contains("| learned: "), "{md}");
    // The CLI learns the same model from the same scores, and says so in one line.
    let scores = learned.join("scores/day_right.parquet");
    let out = dir.join("cli.parquet");
    let cli = larc([
        "filter",
        "--scores",
        &scores.display().to_string(),
        "--out",
        &out.display().to_string(),
        "--learn",
    ]);
    let err = cli.success();
    let said = cli.stderr();
    assert!(
        said.contains("learned (Baum–Welch") && said.len() < 1000,
        "{said}{err}"
    );
    let json = larc([
        "filter",
        "--scores",
        &scores.display().to_string(),
        "--out",
        &dir.join("cli2.parquet").display().to_string(),
        "--learn",
        "--json",
    ])
    .success();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert!(v["learned"]["history"].as_array().unwrap().len() > 1);
    // Live localisation against the run filters with the learned model.
    let loc = larc([
        "localize",
        "--map",
        &learned.display().to_string(),
        "--duration",
        "0.5",
        "--listen",
        &crate::zenoh_common::endpoint(),
    ]);
    loc.success();
    assert!(
        loc.stderr()
            .contains("filtering with the HMM learned from day_right"),
        "{}",
        loc.stderr()
    );
}
