//! `larc demo` on the small synthetic set: both thesis experiments end to end, numbers well
//! above chance, the run folders and their reports written.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use larc_e2e::*;

#[test]
fn the_small_demo_runs_both_experiments_well_above_chance() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let json = larc([
        "demo",
        "--out",
        out.to_str().unwrap(),
        "--size",
        "small",
        "--json",
        "-q",
    ])
    .success();
    let r: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert!(
        out.join(".larc-demo").is_file(),
        "the demo marks its folder"
    );
    // Kidnapping: 8 rooms, 2 partitions of 8 panoramas; chance is 1 correct in 8 per partition.
    let parts = r["kidnap"].as_array().unwrap();
    assert_eq!(parts.len(), 2);
    for p in parts {
        assert_eq!(p["queries"], 8);
        assert!(
            (p["chance_correct"].as_f64().unwrap() - 1.0).abs() < 1e-6,
            "{p}"
        );
        assert!(
            p["correct"].as_u64().unwrap() >= 5,
            "forced choice far above chance: {p}"
        );
        assert!(p["roc_auc"].as_f64().unwrap() > 0.8, "{p}");
    }
    // Routes: three settings and the combined map.
    let routes = r["routes"].as_array().unwrap();
    let names: Vec<&str> = routes
        .iter()
        .map(|x| x["setting"].as_str().unwrap())
        .collect();
    assert_eq!(names, vec!["lab", "offices", "garden", "combined"]);
    for x in routes {
        let queries = x["queries"].as_f64().unwrap();
        assert!(queries >= 40.0, "{x}");
        // A reference traversal of ~50 frames, matches within 0.5 m: chance is a few percent.
        let r1 = x["recall_at_1"].as_f64().unwrap();
        assert!(r1 > 0.3, "filtered Recall@1 {r1}: {x}");
        let acc = x["recall_at_steps"].as_array().unwrap();
        assert!(
            acc[2].as_f64().unwrap() >= acc[0].as_f64().unwrap(),
            "accuracy does not fall over 10 steps: {x}"
        );
        let ent = x["mean_entropy_at_steps"].as_array().unwrap();
        assert!(
            ent[2].as_f64().unwrap() < ent[0].as_f64().unwrap(),
            "entropy falls: {x}"
        );
    }
    let combined = routes.iter().find(|x| x["setting"] == "combined").unwrap();
    assert!(
        combined["misses_at_steps"][0].as_f64().unwrap() < 0.5,
        "{combined}"
    );
    // The data, the pipeline files and the run folders are there; a rerun reuses everything.
    assert!(out.join("data/manifest.json").is_file());
    for name in ["kidnap", "lab", "offices", "garden", "combined"] {
        assert!(out.join(format!("pipelines/{name}.toml")).is_file());
        assert!(
            out.join(format!("runs/{name}/metrics.json")).is_file(),
            "{name}"
        );
    }
    let reports = r["reports"].as_array().unwrap();
    assert!(!reports.is_empty(), "the demo writes reports");
    for rep in reports {
        assert!(
            std::path::Path::new(rep.as_str().unwrap()).is_file(),
            "{rep}"
        );
    }
    let text = larc(["demo", "--out", out.to_str().unwrap(), "--size", "small"]).success();
    assert!(
        text.contains("LA-R, kidnapping")
            && text.contains("LA-RC, routes")
            && text.contains("combined"),
        "{text}"
    );
}

#[test]
fn the_demo_runs_on_a_real_dataset_layout() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let json = larc([
        "demo",
        "--out",
        out.to_str().unwrap(),
        "--data",
        dataset("rtabmap_samples").to_str().unwrap(),
        "--json",
        "-q",
    ])
    .success();
    let r: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert!(out.join("runs/dataset/metrics.json").is_file(), "{r}");
    let m: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("runs/dataset/metrics.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(m["lar"]["sequence"]["queries_without_match"], 40);
    let err = larc([
        "demo",
        "--out",
        out.to_str().unwrap(),
        "--data",
        tmp.path().to_str().unwrap(),
    ])
    .failure();
    assert!(err.contains("not a dataset layout"), "{err}");
}
