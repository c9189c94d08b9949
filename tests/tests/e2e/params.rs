//! Every documented key of a pipeline file acts: changing it changes the artifact it should
//! change (its rows, or for the few keys that only annotate, the metadata they write), or the
//! run is refused with a message that says why the key cannot act in that pipeline. A key that
//! is accepted and ignored fails this test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};

use arrow_array::RecordBatch;
use larc_e2e::*;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

/// 30 frames of day_left (map, vocabulary) and of day_right (queries), kidnapping with windows.
fn pipeline_file(dir: &Path) -> PathBuf {
    let text = format!(
        r#"
profile = "thesis"
[inputs.day_left]
path = "{}"
end = "+5.8"
[inputs.day_right]
path = "{}"
end = "+5.8"

[roles]
vocabulary = ["day_left"]
reference = ["day_left"]
queries = ["day_right"]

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

/// What a case must change.
enum Effect {
    /// The rows of this artifact (the column data, not the metadata).
    Rows(&'static str),
    /// This key-value metadata entry of this artifact.
    Meta(&'static str, &'static str),
    /// This artifact appears.
    Creates(&'static str),
    /// The run is refused with a message containing this.
    Refused(&'static str),
}
use Effect::*;

/// One key changed from a baseline run (another case's sets, or none).
struct Case {
    sets: Vec<String>,
    base: &'static str,
    effect: Effect,
}

fn case(sets: &[&str], base: &'static str, effect: Effect) -> Case {
    Case {
        sets: sets.iter().map(|s| (*s).to_owned()).collect(),
        base,
        effect,
    }
}

fn columns(path: &Path) -> Vec<Vec<arrow_array::ArrayRef>> {
    let file = std::fs::File::open(path).unwrap();
    ParquetRecordBatchReaderBuilder::try_new(file)
        .unwrap()
        .build()
        .unwrap()
        .map(|b: Result<RecordBatch, _>| b.unwrap().columns().to_vec())
        .collect()
}

fn metadata(path: &Path, key: &str) -> Option<String> {
    let file = std::fs::File::open(path).unwrap();
    let b = ParquetRecordBatchReaderBuilder::try_new(file).unwrap();
    b.metadata()
        .file_metadata()
        .key_value_metadata()
        .and_then(|kv| kv.iter().find(|e| e.key == key))
        .and_then(|e| e.value.clone())
}

/// An uncompressed 8-bit palette BMP (the layout of RTAB-Map's `samples_GT.bmp`): row =
/// query frame, column = reference frame, white = match.
fn match_bmp(n: usize, is_match: impl Fn(usize, usize) -> bool) -> Vec<u8> {
    let stride = n.div_ceil(4) * 4;
    let data_at = 14 + 40 + 256 * 4;
    let size = data_at + stride * n;
    let mut b = Vec::with_capacity(size);
    b.extend_from_slice(b"BM");
    b.extend_from_slice(&(size as u32).to_le_bytes());
    b.extend_from_slice(&0u32.to_le_bytes());
    b.extend_from_slice(&(data_at as u32).to_le_bytes());
    b.extend_from_slice(&40u32.to_le_bytes());
    b.extend_from_slice(&(n as i32).to_le_bytes());
    b.extend_from_slice(&(-(n as i32)).to_le_bytes()); // top-down rows
    b.extend_from_slice(&1u16.to_le_bytes());
    b.extend_from_slice(&8u16.to_le_bytes());
    b.extend_from_slice(&[0u8; 4]); // no compression
    b.extend_from_slice(&((stride * n) as u32).to_le_bytes());
    b.extend_from_slice(&[0u8; 8]);
    b.extend_from_slice(&256u32.to_le_bytes());
    b.extend_from_slice(&0u32.to_le_bytes());
    for i in 0..=255u8 {
        b.extend_from_slice(&[i, i, i, 0]);
    }
    for r in 0..n {
        for c in 0..stride {
            b.push(if c < n && is_match(r, c) { 255 } else { 0 });
        }
    }
    b
}

#[test]
fn every_pipeline_key_changes_its_artifact_or_the_run_says_why_not() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let pipeline = pipeline_file(dir);
    let night = fixture("gardens_point_night_right.mcap")
        .display()
        .to_string();
    let csv = dir.join("matches.csv");
    std::fs::write(
        &csv,
        "query_traversal,query,reference_traversal,reference_frame\nday_right,0,day_left,0\nday_right,5,day_left,6\n",
    )
    .unwrap();
    let bmp = dir.join("matches.bmp");
    std::fs::write(&bmp, match_bmp(30, |r, c| r == c)).unwrap();
    let set = |k: &str, v: &str| format!("{k}={v}");
    let path_set = set("inputs.day_right.path", &format!("{night:?}"));
    // A second part after the first (night_right was recorded later): joining the same file
    // twice is refused (its frames would repeat).
    let paths_set = set("inputs.day_right.paths", &format!("[{night:?}]"));
    let csv_set = set(
        "ground_truth.matches_csv",
        &format!("{:?}", csv.display().to_string()),
    );
    let bmp_set = set(
        "ground_truth.matches_bmp",
        &format!("{:?}", bmp.display().to_string()),
    );
    let two_refs = "roles.reference=[\"day_left\",\"day_right\"]";
    let kp = "keypoints/day_left.parquet";
    let desc = "descriptors/day_left.parquet";
    let post = "posteriors/day_right.parquet";
    let scores = "scores/day_right.parquet";
    let index = "location_index.parquet";
    let cases = vec![
        // [inputs]
        case(&[&path_set], "", Rows("frames/day_right.parquet")),
        case(&[&paths_set], "", Rows("frames/day_right.parquet")),
        case(
            &["inputs.day_right.topics=[\"/camera/nope\"]"],
            "",
            Refused("/camera/nope"),
        ),
        case(
            &["inputs.day_right.start=\"+1\""],
            "",
            Rows("frames/day_right.parquet"),
        ),
        case(
            &["inputs.day_right.end=\"+3\""],
            "",
            Rows("frames/day_right.parquet"),
        ),
        // [roles]
        case(
            &["roles.vocabulary=[\"day_left\",\"day_right\"]"],
            "",
            Rows("vocabulary.parquet"),
        ),
        case(
            &[two_refs, "ground_truth.settings={day_right=\"day_left\"}"],
            "",
            Rows(index),
        ),
        case(
            &["roles.queries=[\"day_right\",\"day_left\"]"],
            "",
            Creates("scores/day_left.parquet"),
        ),
        // [ground_truth]
        case(&["ground_truth.tolerance=0"], "", Rows("metrics.parquet")),
        case(
            &[two_refs, "ground_truth.settings={day_right=\"day_right\"}"],
            "tworefs",
            Rows("metrics.parquet"),
        ),
        case(&[two_refs], "", Refused("say which one")),
        case(&[&csv_set], "", Rows("metrics.parquet")),
        case(&[&bmp_set], "", Rows("metrics.parquet")),
        case(
            &[&csv_set, "ground_truth.tolerance=0"],
            "",
            Refused("tolerance is for frame-aligned"),
        ),
        case(&[&csv_set, &bmp_set], "", Refused("not both")),
        // [kidnap]
        case(
            &["kidnap.a=[\"day_right\"]", "kidnap.b=[\"day_left\"]"],
            "",
            Rows("kidnap/metrics.parquet"),
        ),
        case(
            &["kidnap.location=\"window:5\""],
            "",
            Rows("kidnap/metrics.parquet"),
        ),
        case(
            &["kidnap.labels={day_left=\"p\",day_right=\"p\"}"],
            "group",
            Rows("kidnap/metrics.parquet"),
        ),
        case(
            &["kidnap.labels={day_left=\"p\"}"],
            "",
            Refused("labels name the place"),
        ),
        // [decode]
        case(&["decode.folder_fps=2.0"], "", Refused("folder_fps")),
        case(
            &["decode.verify=\"header\""],
            "",
            Meta("frames/day_left.parquet", "larc.params"),
        ),
        // [keypoints]
        case(&["keypoints.keypoints=10"], "", Rows(kp)),
        case(&["keypoints.working_size=320"], "", Rows(kp)),
        case(&["keypoints.scales_per_octave=2"], "", Rows(kp)),
        case(&["keypoints.sigma0=2.4"], "", Rows(kp)),
        case(&["keypoints.input_sigma=1.0"], "", Rows(kp)),
        case(&["keypoints.upsample=true"], "", Rows(kp)),
        case(&["keypoints.contrast_threshold=0.2"], "", Rows(kp)),
        case(&["keypoints.edge_ratio=2.0"], "", Rows(kp)),
        case(&["keypoints.regions=[2,2]"], "", Rows(kp)),
        case(&["keypoints.regions=[0,2]"], "", Refused("regions")),
        // The frames are 960×540: enlarged only above that, at native working size.
        case(&["keypoints.min_working_size=1024"], "native", Rows(kp)),
        case(
            &["keypoints.min_working_size=1024"],
            "",
            Refused("at most working_size = 640"),
        ),
        // [histograms]
        case(&["histograms.radius_factor=1.5"], "", Rows(desc)),
        case(&["histograms.min_radius_px=12.0"], "", Rows(desc)),
        case(&["histograms.max_sample_radius=3"], "", Rows(desc)),
        case(&["histograms.window=1.0"], "", Rows(desc)),
        case(&["histograms.hue_bins=6"], "", Rows(desc)),
        case(&["histograms.saturation_bins=2"], "", Rows(desc)),
        case(&["histograms.grey_bins=2"], "", Rows(desc)),
        case(&["histograms.saturation_threshold=0.5"], "", Rows(desc)),
        case(&["histograms.min_value=0.5"], "", Rows(desc)),
        case(&["histograms.edge_cells=1"], "", Rows(desc)),
        case(&["histograms.orientation_bins=4"], "", Rows(desc)),
        case(&["histograms.relative_orientation=true"], "", Rows(desc)),
        case(&["histograms.gamma=0.5"], "", Rows(desc)),
        case(&["histograms.edge_clip=0.2"], "", Rows(desc)),
        case(&["histograms.root=true"], "", Rows(desc)),
        case(&["histograms.edge_clip=2.0"], "", Refused("edge_clip")),
        // [vocabulary]
        case(
            &["vocabulary.method=\"residual\""],
            "",
            Rows("vocabulary.parquet"),
        ),
        case(&["vocabulary.k=4"], "", Rows("vocabulary.parquet")),
        case(&["vocabulary.depth=2"], "", Rows("vocabulary.parquet")),
        case(&["vocabulary.seed=7"], "", Rows("vocabulary.parquet")),
        case(&["vocabulary.max_iter=1"], "", Rows("vocabulary.parquet")),
        case(
            &["vocabulary.tolerance=0.5"],
            "",
            Rows("vocabulary.parquet"),
        ),
        case(
            &["vocabulary.min_split=200"],
            "",
            Rows("vocabulary.parquet"),
        ),
        case(
            &["vocabulary.seed_sample=50"],
            "",
            Rows("vocabulary.parquet"),
        ),
        case(
            &["vocabulary.method=\"residual\"", "vocabulary.min_split=200"],
            "",
            Refused("min_split"),
        ),
        // [tfidf]
        case(&["tfidf.location=\"window:5\""], "", Rows(index)),
        case(&["tfidf.levels=[3]"], "", Rows(index)),
        case(&["tfidf.channels=[\"edge\"]"], "", Rows(index)),
        case(
            &["tfidf.under_fraction=0.95"],
            "",
            Meta(index, "larc.under_represented"),
        ),
        case(&["tfidf.query=\"window:5\""], "", Rows(scores)),
        case(&["tfidf.norm=\"l2\""], "", Rows(scores)),
        case(&["tfidf.top_k=3"], "", Rows(scores)),
        case(&["tfidf.exclude_recent=3"], "", Refused("exclude_recent")),
        // [hmm]
        case(&["hmm.transition=[0.5,0.5]"], "", Rows(post)),
        case(&["hmm.transition_start=1"], "", Rows(post)),
        case(&["hmm.observation=[1.0]"], "", Rows(post)),
        case(&["hmm.observation_start=0"], "", Rows(post)),
        case(&["hmm.jump=0.1"], "", Rows(post)),
        case(&["hmm.floor=0.2"], "", Rows(post)),
        case(&["hmm.beta=2.0"], "", Rows(post)),
        case(&["hmm.top_k=3"], "", Rows(post)),
        case(&["hmm.peak_window=4"], "", Rows(post)),
        case(&["hmm.steps=3"], "", Rows(post)),
        case(&["hmm.route=false"], "", Rows(post)),
        case(&["hmm.multistart=false"], "", Rows(post)),
        case(&["hmm.full_posterior=true"], "", Rows(post)),
        case(
            &["hmm.multistart=false", "hmm.steps=3"],
            "",
            Refused("multistart = false"),
        ),
        case(
            &["tfidf.query=\"window:5\"", "hmm.jump=0.1"],
            "",
            Refused("filters image queries"),
        ),
        case(&["hmm.learn=true"], "", Rows(post)),
        case(&["hmm.learn.iterations=1"], "learn", Rows(post)),
        case(&["hmm.learn.tolerance=0.5"], "learn", Rows(post)),
        case(&["hmm.learn.band_start=-1"], "learn", Rows(post)),
        case(&["hmm.learn.band_len=3"], "learn", Rows(post)),
        case(&["hmm.learn.band_mix=0.5"], "learn", Rows(post)),
        case(&["hmm.learn.learn_jump=false"], "learn", Rows(post)),
        case(&["hmm.learn.learn_beta=true"], "learn", Rows(post)),
        case(&["hmm.learn.learn_floor=true"], "learn", Rows(post)),
        case(&["hmm.learn.max_frames=10"], "learn", Rows(post)),
        case(
            &["hmm.unscored=\"lowest_kept\"", "tfidf.top_k=3"],
            "",
            Rows(post),
        ),
        case(&["hmm.unscored=\"never\""], "", Refused("unscored")),
        case(&["hmm.calibrate=true"], "", Rows(post)),
        case(&["hmm.calibrate.max_frames=10"], "calibrate", Rows(post)),
        case(&["hmm.calibrate.iterations=1"], "calibrate", Rows(post)),
        case(&["hmm.calibrate.window=8"], "calibrate", Rows(post)),
        case(&["hmm.calibrate.tau_window=4"], "calibrate", Rows(post)),
        case(
            &["hmm.calibrate.tau_window=1"],
            "calibrate",
            Refused("tau_window"),
        ),
        case(
            &["hmm.learn.learn_beta=true"],
            "calibrate_learn",
            Refused("cannot be combined with calibrate"),
        ),
        // [metrics]
        case(&["metrics.ks=[1,3]"], "", Rows("metrics.parquet")),
        case(&["metrics.curve_points=10"], "", Rows("metrics.parquet")),
    ];

    let run = |out: &Path, sets: &[String], from: Option<&Path>| -> Run {
        let mut args: Vec<String> = vec!["run".into()];
        match from {
            Some(f) => args.extend(["--from".into(), f.display().to_string()]),
            None => args.push(pipeline.display().to_string()),
        }
        args.extend(["--out".into(), out.display().to_string(), "-q".into()]);
        for s in sets {
            args.extend(["--set".into(), s.clone()]);
        }
        larc(&args)
    };
    let bases = [
        ("", vec![]),
        ("learn", vec!["hmm.learn=true".to_owned()]),
        ("calibrate", vec!["hmm.calibrate=true".to_owned()]),
        (
            "calibrate_learn",
            vec!["hmm.calibrate=true".to_owned(), "hmm.learn=true".to_owned()],
        ),
        ("group", vec!["kidnap.location=\"group\"".to_owned()]),
        ("native", vec!["keypoints.working_size=0".to_owned()]),
        (
            "tworefs",
            vec![
                two_refs.to_owned(),
                "ground_truth.settings={day_right=\"day_left\"}".to_owned(),
            ],
        ),
    ];
    let base_dir = |name: &str| dir.join(format!("base_{name}"));
    run(&base_dir(""), &[], None).success();
    for (name, sets) in &bases[1..] {
        run(&base_dir(name), sets, Some(&base_dir(""))).success();
    }
    let mut failures = Vec::new();
    for (i, c) in cases.iter().enumerate() {
        let base = base_dir(c.base);
        let base_sets = &bases.iter().find(|(n, _)| *n == c.base).unwrap().1;
        let sets: Vec<String> = base_sets.iter().chain(&c.sets).cloned().collect();
        let out = dir.join(format!("case_{i}"));
        let r = run(&out, &sets, Some(&base));
        let what = c.sets.join(" ");
        match &c.effect {
            Refused(needle) => {
                if r.ok() {
                    failures.push(format!("{what}: accepted, should be refused ({needle})"));
                } else if !r.stderr().contains(needle) {
                    failures.push(format!(
                        "{what}: refused without `{needle}`: {}",
                        r.stderr()
                    ));
                }
            }
            _ if !r.ok() => failures.push(format!("{what}: run failed: {}", r.stderr())),
            Rows(rel) => {
                if columns(&base.join(rel)) == columns(&out.join(rel)) {
                    failures.push(format!("{what}: {rel} has the same rows"));
                }
            }
            Meta(rel, key) => {
                if metadata(&base.join(rel), key) == metadata(&out.join(rel), key) {
                    failures.push(format!("{what}: {rel} has the same {key}"));
                }
            }
            Creates(rel) => {
                if base.join(rel).exists() || !out.join(rel).exists() {
                    failures.push(format!("{what}: {rel} was not made by this change"));
                }
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} keys do not act:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}

/// `decode.verify` checks pixels rather than changing them: with `full` a frame whose pixels do
/// not decode stops the run at decoding; with `header` (sizes only) decoding keeps it, and only
/// the stage that needs its pixels stops.
#[test]
fn decode_verify_decides_whether_undecodable_pixels_are_accepted() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let folder = dir.join("frames");
    std::fs::create_dir(&folder).unwrap();
    let source = dataset("rtabmap_samples/sequence");
    for i in 1..=12 {
        std::fs::copy(
            source.join(format!("{i}.jpg")),
            folder.join(format!("{i}.jpg")),
        )
        .unwrap();
    }
    // Frame 5 as a PNG cut short: its header says 512×384, its pixels are not all there.
    let img = image::open(folder.join("5.jpg")).unwrap();
    std::fs::remove_file(folder.join("5.jpg")).unwrap();
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    png.truncate(png.len() / 2);
    std::fs::write(folder.join("5.png"), png).unwrap();
    let text = format!(
        "profile = \"thesis\"\n[inputs.seq]\npath = {:?}\n[roles]\nvocabulary = [\"seq\"]\nreference = [\"seq\"]\n",
        folder.display().to_string()
    );
    let pipeline = dir.join("p.toml");
    std::fs::write(&pipeline, text).unwrap();
    let p = pipeline.display().to_string();
    let full_dir = dir.join("full");
    let full = larc(["run", &p, "--out", &full_dir.display().to_string(), "-q"]);
    let err = full.failure();
    assert!(
        err.contains("5.png") && err.contains("stage decode"),
        "{err}"
    );
    assert!(!full_dir.join("frames/seq.parquet").exists());
    let header_dir = dir.join("header");
    let header = larc([
        "run",
        &p,
        "--out",
        &header_dir.display().to_string(),
        "--set",
        "decode.verify=\"header\"",
        "-q",
    ]);
    let err = header.failure();
    assert!(err.contains("stage keypoints"), "{err}");
    let (_, frames) = read_frames(&header_dir.join("frames/seq.parquet"));
    assert_eq!(frames.len(), 12, "the frame that does not decode is kept");
}
