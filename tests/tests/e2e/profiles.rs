//! Profiles (issue 17): the robust default localises day → night where the thesis profile is at
//! chance, the SAD baseline sits between, the same inputs give the same bytes for any thread
//! count, and sections a profile cannot use are refused.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};

use larc_e2e::*;

/// day_right (map) and night_right (queries), the first 100 frames of each: the same side of
/// the path, day against night.
fn night_pipeline(dir: &Path, extra: &str) -> PathBuf {
    let text = format!(
        "{extra}\n[inputs.day_right]\npath = \"{}\"\nend = \"+19.8\"\n[inputs.night_right]\npath = \"{}\"\nend = \"+19.8\"\n\n\
         [roles]\nvocabulary = [\"day_right\"]\nreference = [\"day_right\"]\nqueries = [\"night_right\"]\n\n\
         [ground_truth]\ntolerance = 2\n",
        fixture("gardens_point_day_right.mcap").display(),
        fixture("gardens_point_night_right.mcap").display()
    );
    let path = dir.join("night.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn run_metrics(pipeline: &Path, out: &Path, args: &[&str]) -> serde_json::Value {
    let mut all = vec![
        "run".to_owned(),
        pipeline.display().to_string(),
        "--out".to_owned(),
        out.display().to_string(),
        "-q".to_owned(),
    ];
    all.extend(args.iter().map(|a| (*a).to_owned()));
    larc(&all).success();
    serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap()
}

fn recall(m: &serde_json::Value, kind: &str) -> f64 {
    m[kind]["night_right"]["recall_at_1"].as_f64().unwrap()
}

#[test]
fn the_robust_profile_localises_at_night_where_the_thesis_is_at_chance() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let pipeline = night_pipeline(d, "");
    let robust = run_metrics(&pipeline, &d.join("robust"), &[]);
    let thesis = run_metrics(&pipeline, &d.join("thesis"), &["--profile", "thesis"]);
    let baseline = run_metrics(&pipeline, &d.join("baseline"), &["--profile", "baseline"]);
    // The default is robust: the run has global descriptors, no visual words.
    assert!(d.join("robust/global/day_right.parquet").is_file());
    assert!(!d.join("robust/words").exists());
    assert!(d.join("thesis/words/day_right.parquet").is_file());
    let (r_lar, r_larc) = (recall(&robust, "lar"), recall(&robust, "larc"));
    let (t_larc, b_larc) = (recall(&thesis, "larc"), recall(&baseline, "larc"));
    assert!(r_lar >= 0.5, "robust LA-R at night {r_lar}");
    assert!(r_larc >= 0.8, "robust LA-RC at night {r_larc}");
    assert!(
        t_larc < 0.3,
        "the thesis at night {t_larc}: the comparison is meaningless"
    );
    assert!(
        r_larc > b_larc && r_lar > recall(&baseline, "lar"),
        "robust {r_lar}/{r_larc} must beat the baseline {}/{b_larc}",
        recall(&baseline, "lar")
    );
    // The scores name the channel that made them.
    let prov = larc([
        "inspect",
        &d.join("robust/scores/night_right.parquet")
            .display()
            .to_string(),
        "--json",
    ])
    .success();
    assert!(prov.contains("shift_hog z-exp"), "{prov}");
    let prov = larc([
        "inspect",
        &d.join("baseline/scores/night_right.parquet")
            .display()
            .to_string(),
        "--json",
    ])
    .success();
    assert!(prov.contains("thumbnail z-exp"), "{prov}");
}

#[test]
fn robust_tables_are_the_same_bytes_for_any_thread_count() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let pipeline = night_pipeline(d, "");
    for (name, threads) in [("one", "1"), ("three", "3")] {
        larc([
            "--threads",
            threads,
            "run",
            &pipeline.display().to_string(),
            "--out",
            &d.join(name).display().to_string(),
            "-q",
        ])
        .success();
    }
    for t in [
        "global/day_right.parquet",
        "global/night_right.parquet",
        "scores/night_right.parquet",
        "posteriors/night_right.parquet",
        "metrics.parquet",
    ] {
        assert_eq!(
            std::fs::read(d.join("one").join(t)).unwrap(),
            std::fs::read(d.join("three").join(t)).unwrap(),
            "{t} differs between 1 and 3 threads"
        );
    }
}

#[test]
fn sections_a_profile_cannot_use_are_refused() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let out = d.join("run").display().to_string();
    for (extra, sets, expect) in [
        (
            "profile = \"thesis\"\n[global.shift_hog]\nshift_x_blocks = 2\n",
            vec![],
            "[global] is the whole-image channel of the robust and baseline profiles",
        ),
        (
            "",
            vec!["keypoints.keypoints=30"],
            "[keypoints] acts on the keypoint channels",
        ),
        (
            "",
            vec!["global.thumbnail.width_px=32"],
            "thumbnail parameters act only with channel = \"thumbnail\"",
        ),
        (
            "profile = \"nightvision\"\n",
            vec![],
            "profile = \"robust\", \"thesis\", \"baseline\" or \"fused\"",
        ),
    ] {
        let pipeline = night_pipeline(d, extra);
        let mut args = vec![
            "run".to_owned(),
            pipeline.display().to_string(),
            "--out".to_owned(),
            out.clone(),
        ];
        for s in sets {
            args.push("--set".to_owned());
            args.push(s.to_owned());
        }
        let err = larc(&args).failure();
        assert!(err.contains(expect), "{extra:?}: {err}");
        assert!(
            !d.join("run").exists(),
            "a refused run leaves no run folder"
        );
    }
}

/// Every `[global]` key acts: changing it changes the scores (and the numbers), with the frames
/// copied from the base run so that only the global channel is recomputed.
#[test]
fn every_global_key_changes_the_scores() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let pipeline = night_pipeline(d, "");
    let p = pipeline.display().to_string();
    let base = d.join("base");
    larc(["run", &p, "--out", &base.display().to_string(), "-q"]).success();
    let scores = |run: &Path| std::fs::read(run.join("scores/night_right.parquet")).unwrap();
    let base_scores = scores(&base);
    let base_baseline = d.join("base_baseline");
    larc([
        "run",
        &p,
        "--profile",
        "baseline",
        "--out",
        &base_baseline.display().to_string(),
        "-q",
    ])
    .success();
    let baseline_scores = scores(&base_baseline);
    let cases: [(&str, &str, &str); 15] = [
        ("robust", "global.shift_hog.width_px=160", "width"),
        ("robust", "global.shift_hog.height_px=80", "height"),
        ("robust", "global.shift_hog.cell_px=16", "cell"),
        ("robust", "global.shift_hog.bins=12", "bins"),
        ("robust", "global.shift_hog.block_cells=3", "block"),
        ("robust", "global.shift_hog.shift_x_blocks=1", "shift_x"),
        ("robust", "global.shift_hog.shift_y_blocks=0", "shift_y"),
        ("robust", "global.shift_hog.shift_y_penalty=0.2", "penalty"),
        ("robust", "global.shift_hog.equalise=false", "equalise"),
        ("robust", "global.shift_hog.sqrt_gamma=false", "gamma"),
        ("robust", "global.normalise.method=\"softmax\"", "method"),
        ("robust", "global.normalise.temperature=2.0", "temperature"),
        ("baseline", "global.thumbnail.width_px=32", "thumb_width"),
        ("baseline", "global.thumbnail.height_px=16", "thumb_height"),
        ("baseline", "global.thumbnail.patch_px=4", "thumb_patch"),
    ];
    for (profile, set, name) in cases {
        let (from, before) = match profile {
            "robust" => (&base, &base_scores),
            _ => (&base_baseline, &baseline_scores),
        };
        let out = d.join(name);
        larc([
            "run",
            &p,
            "--profile",
            profile,
            "--from",
            &from.display().to_string(),
            "--set",
            set,
            "--out",
            &out.display().to_string(),
            "-q",
        ])
        .success();
        assert_ne!(&scores(&out), before, "{set} did not change the scores");
        assert_eq!(
            std::fs::read(out.join("frames/night_right.parquet")).unwrap(),
            std::fs::read(from.join("frames/night_right.parquet")).unwrap(),
            "{set}: the frames are the base run's"
        );
    }
}

/// The fused profile keeps both channels' scores (`channels/global`, `channels/words`) and
/// fuses them with the weight whose observations the filter predicted best, recording every
/// weight's log-likelihood.
#[test]
fn the_fused_profile_keeps_both_channels_and_records_its_learned_weight() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let pipeline = night_pipeline(d, "");
    let out = d.join("fused");
    run_metrics(&pipeline, &out, &["--profile", "fused"]);
    for t in [
        "channels/global/night_right.parquet",
        "channels/words/night_right.parquet",
    ] {
        assert!(out.join(t).is_file(), "{t}");
    }
    let (prov, _, _) = larc_io::tables::peek(&out.join("scores/night_right.parquet")).unwrap();
    let prov = prov.unwrap();
    assert_eq!(prov.stage, "fusion");
    let w: f64 = prov.extra["fusion_weight"].parse().unwrap();
    let ll: Vec<f64> = serde_json::from_str(&prov.extra["fusion_log_likelihoods"]).unwrap();
    assert_eq!(ll.len(), 11);
    let best = ll.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let chosen = ll[(w * 10.0).round() as usize];
    assert_eq!(
        chosen, best,
        "the weight kept is the most likely: {w} of {ll:?}"
    );
}
