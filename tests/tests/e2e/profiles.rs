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
    let robust = run_metrics(&pipeline, &d.join("robust"), &["--profile", "robust"]);
    let thesis = run_metrics(&pipeline, &d.join("thesis"), &["--profile", "thesis"]);
    let baseline = run_metrics(&pipeline, &d.join("baseline"), &["--profile", "baseline"]);
    // The robust profile has both whole-image channels, no visual words.
    for t in [
        "global/day_right.parquet",
        "regional/day_right.parquet",
        "channels/shift_hog/night_right.parquet",
        "channels/regional/night_right.parquet",
    ] {
        assert!(d.join("robust").join(t).is_file(), "{t}");
    }
    assert!(!d.join("robust/words").exists());
    assert!(d.join("thesis/words/day_right.parquet").is_file());
    let (r_lar, r_larc) = (recall(&robust, "lar"), recall(&robust, "larc"));
    let (t_larc, b_larc) = (recall(&thesis, "larc"), recall(&baseline, "larc"));
    assert!(r_lar >= 0.5, "robust LA-R at night {r_lar}");
    assert!(r_larc >= 0.9, "robust LA-RC at night {r_larc}");
    assert!(
        t_larc < 0.3,
        "the thesis at night {t_larc}: the comparison is meaningless"
    );
    assert!(
        r_larc > b_larc && r_lar > recall(&baseline, "lar"),
        "robust {r_lar}/{r_larc} must beat the baseline {}/{b_larc}",
        recall(&baseline, "lar")
    );
    // The scores say how they were made: fused from both channels with learned exponents; the
    // filter's calibration is recorded in the posteriors and metrics.json.
    let (prov, _, _) = larc_io::tables::peek(&d.join("robust/scores/night_right.parquet")).unwrap();
    let prov = prov.unwrap();
    assert_eq!(prov.stage, "fusion");
    assert_eq!(prov.extra["norm"], "fused");
    let w: serde_json::Value = serde_json::from_str(&prov.extra["fusion_weights"]).unwrap();
    assert!(w["shift_hog"].as_f64().unwrap() > 0.0, "{w}");
    assert!(w["regional"].is_number(), "{w}");
    let model = &robust["models"]["night_right"];
    assert_eq!(model["model"], "learned", "{model}");
    let c = &model["calibration"];
    assert!(c["tau"].as_f64().unwrap() >= 1.0, "{model}");
    assert!(c["beta"].as_f64().unwrap() > 0.0, "{model}");
    // The baseline is SeqSLAM: thumbnail scores (LA-R), posteriors from its sequence search.
    let (prov, _, _) =
        larc_io::tables::peek(&d.join("baseline/scores/night_right.parquet")).unwrap();
    assert_eq!(prov.unwrap().extra["norm"], "thumbnail z-exp");
    let (prov, _, _) =
        larc_io::tables::peek(&d.join("baseline/posteriors/night_right.parquet")).unwrap();
    let prov = prov.unwrap();
    assert_eq!(prov.stage, "sequence");
    assert!(prov.extra["sequence"].contains("seqslam"));
    assert_eq!(baseline["models"]["night_right"]["model"], "seqslam");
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
        "regional/day_right.parquet",
        "regional/night_right.parquet",
        "channels/shift_hog/night_right.parquet",
        "channels/regional/night_right.parquet",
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
            "profile = \"robust\"\n",
            vec!["keypoints.keypoints=30"],
            "[keypoints] acts on the keypoint channels",
        ),
        (
            "profile = \"robust\"\n",
            vec!["global.thumbnail.width_px=32"],
            "[global.thumbnail] sets the thumbnail channel, which the robust profile's channels (shift_hog, regional) do not include",
        ),
        (
            "",
            vec!["global.thumbnail.width_px=32"],
            "[global.thumbnail] sets the thumbnail channel, which the fused profile's channels (shift_hog, regional) do not include",
        ),
        (
            "profile = \"robust\"\n",
            vec![
                "global.channels=[\"shift_hog\"]",
                "global.regional.cell_px=8",
            ],
            "[global.regional] sets the regional channel",
        ),
        (
            "",
            vec!["global.seqslam.sequence_length=12"],
            "[global.seqslam] is the baseline profile's sequence search",
        ),
        (
            "profile = \"baseline\"\n",
            vec!["hmm.transition=[0.5,0.5]"],
            "of [hmm] it uses only top_k",
        ),
        (
            "profile = \"baseline\"\n",
            vec!["hmm.multistart=true"],
            "SeqSLAM's centred search",
        ),
        (
            "profile = \"baseline\"\n",
            vec!["global.shortlist.candidates=50"],
            "the baseline profile's thumbnail channel compares every location",
        ),
        (
            "",
            vec![
                "global.shortlist.candidates=50",
                "global.shortlist.sample=4",
            ],
            "at least 16 locations estimate the spread",
        ),
        (
            "profile = \"robust\"\n",
            vec!["global.channels=[]"],
            "[global] channels is empty",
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
    let cases: [(&str, &str, &str); 25] = [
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
        ("robust", "global.channels=[\"shift_hog\"]", "channels"),
        ("robust", "global.regional.width_px=128", "reg_width"),
        ("robust", "global.regional.height_px=128", "reg_height"),
        ("robust", "global.regional.cell_px=32", "reg_cell"),
        ("robust", "global.regional.bins=4", "reg_bins"),
        ("robust", "global.regional.signed=false", "reg_signed"),
        (
            "robust",
            "global.regional.entropy_radius_px=2",
            "reg_radius",
        ),
        (
            "robust",
            "global.regional.entropy_threshold=0.9",
            "reg_threshold",
        ),
        ("robust", "global.regional.min_regions=100", "reg_min"),
        // A shortlist smaller than the 200-location map: some locations go unscored.
        (
            "robust",
            "global.shortlist={candidates = 20, sample = 16}",
            "shortlist",
        ),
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

/// Every `[global.seqslam]` key of the baseline acts on its sequence search (the posteriors).
#[test]
fn every_seqslam_key_changes_the_sequence_search() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let pipeline = night_pipeline(d, "profile = \"baseline\"\n");
    let p = pipeline.display().to_string();
    let base = d.join("base");
    larc(["run", &p, "--out", &base.display().to_string(), "-q"]).success();
    let post = |run: &Path| std::fs::read(run.join("posteriors/night_right.parquet")).unwrap();
    for (set, name) in [
        ("global.seqslam.sequence_length=4", "ds"),
        ("global.seqslam.min_velocity=0.5", "vmin"),
        ("global.seqslam.max_velocity=2.0", "vmax"),
        ("global.seqslam.velocity_steps=3", "steps"),
        ("global.seqslam.contrast_window=0", "contrast"),
        ("global.seqslam.centred=false", "online"),
    ] {
        let out = d.join(name);
        let mut args = vec![
            "run".to_owned(),
            "--from".to_owned(),
            base.display().to_string(),
            "--set".to_owned(),
            set.to_owned(),
            "--out".to_owned(),
            out.display().to_string(),
            "-q".to_owned(),
        ];
        if name == "online" {
            args.extend(["--set".to_owned(), "hmm.multistart=true".to_owned()]);
        }
        larc(&args).success();
        assert_ne!(
            post(&out),
            post(&base),
            "{set} did not change the posteriors"
        );
    }
}

/// The fused profile keeps every channel's scores (`channels/shift_hog`, `channels/regional`,
/// `channels/words`) and fuses them with exponents learned without ground truth. At night the
/// words are noise (the thesis is at chance): the fusion must give them (nearly) no weight and
/// localise as well as the whole-image channels alone — it never loses to its best channel.
#[test]
fn the_fused_profile_weighs_out_a_channel_that_is_noise() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let pipeline = night_pipeline(d, "");
    // The fused profile is the default: no profile named.
    let out = d.join("fused");
    let fused = run_metrics(&pipeline, &out, &[]);
    let robust = run_metrics(
        &pipeline,
        &d.join("robust"),
        &["--profile", "robust", "--from", &out.display().to_string()],
    );
    let thesis = run_metrics(
        &pipeline,
        &d.join("thesis"),
        &["--profile", "thesis", "--from", &out.display().to_string()],
    );
    for t in [
        "channels/shift_hog/night_right.parquet",
        "channels/regional/night_right.parquet",
        "channels/words/night_right.parquet",
    ] {
        assert!(out.join(t).is_file(), "{t}");
    }
    let (prov, _, _) = larc_io::tables::peek(&out.join("scores/night_right.parquet")).unwrap();
    let prov = prov.unwrap();
    assert_eq!(prov.stage, "fusion");
    let w: serde_json::Value = serde_json::from_str(&prov.extra["fusion_weights"]).unwrap();
    let (hog, words) = (
        w["shift_hog"].as_f64().unwrap(),
        w["words"].as_f64().unwrap(),
    );
    assert!(
        words <= 0.25 * hog,
        "the words at night weigh {words} against shift-HOG's {hog}"
    );
    let (f, r, t) = (
        recall(&fused, "larc"),
        recall(&robust, "larc"),
        recall(&thesis, "larc"),
    );
    assert!(t < 0.3, "the words alone at night {t}");
    assert!(
        f >= r - 0.02,
        "fused {f} against the whole-image channels alone {r}"
    );
}
