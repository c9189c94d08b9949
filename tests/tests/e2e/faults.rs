//! Faults: every kind of bad input gets a clear message and leaves nothing behind; a run killed
//! at any moment resumes to the same tables; a full disk fails clearly and keeps what was
//! complete; two runs on one folder cannot corrupt it.
//!
//! The bad-input classes already covered elsewhere (see the list in `fuzz/README.md`) are not
//! repeated here; this file has the ones that were missing.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use larc_e2e::*;
use larc_schemas::Table;

// ---- helpers ----

/// Runs larc in `dir` with `args` and expects it to fail; returns stderr.
pub(crate) fn fails_in(dir: &Path, args: &[&str]) -> String {
    larc_in(dir, args).failure()
}

/// Asserts that `dir` holds exactly the files it held before (names and bytes).
pub(crate) fn assert_unchanged(dir: &Path, before: &BTreeMap<PathBuf, Vec<u8>>, what: &str) {
    let now = snapshot(dir);
    let names = |m: &BTreeMap<PathBuf, Vec<u8>>| m.keys().cloned().collect::<Vec<_>>();
    assert_eq!(
        names(&now),
        names(before),
        "{what}: files appeared or went away"
    );
    for (p, bytes) in before {
        assert!(&now[p] == bytes, "{what}: {} was changed", p.display());
    }
}

/// Every file under `dir` with its bytes.
pub(crate) fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    files_under(dir)
        .into_iter()
        .map(|p| {
            let bytes = std::fs::read(&p).unwrap();
            (p.strip_prefix(dir).unwrap().to_path_buf(), bytes)
        })
        .collect()
}

/// Ten frames of RTAB-Map's loop through every table of the data path, in `dir`:
/// f, k, d, v, w (words), i (index), s (scores), p (posteriors) `.parquet`.
pub(crate) fn small_tables(dir: &Path) {
    let rec = fixture("rtabmap_ros2_and_foxglove.mcap");
    let steps: [&[&str]; 8] = [
        &[
            "decode",
            rec.to_str().unwrap(),
            "--topic",
            "/camera/image/compressed",
            "--end",
            "+4.5",
            "--out",
            "f.parquet",
        ],
        &["keypoints", "--frames", "f.parquet", "--out", "k.parquet"],
        &[
            "histograms",
            "--frames",
            "f.parquet",
            "--keypoints",
            "k.parquet",
            "--out",
            "d.parquet",
        ],
        &[
            "vocabulary",
            "train",
            "--descriptors",
            "d.parquet",
            "--out",
            "v.parquet",
            "--k",
            "4",
            "--depth",
            "2",
        ],
        &[
            "vocabulary",
            "assign",
            "--vocabulary",
            "v.parquet",
            "--descriptors",
            "d.parquet",
            "--out",
            "w.parquet",
        ],
        &["index", "--words", "w.parquet", "--out", "i.parquet"],
        &[
            "score",
            "--index",
            "i.parquet",
            "--words",
            "w.parquet",
            "--out",
            "s.parquet",
        ],
        &["filter", "--scores", "s.parquet", "--out", "p.parquet"],
    ];
    for args in steps {
        let mut a = args.to_vec();
        a.push("-q");
        larc_in(dir, &a).success();
    }
}

/// Rewrites a table with `change` applied to each batch, keeping its provenance.
pub(crate) fn rewrite(
    src: &Path,
    dst: &Path,
    table: Table,
    change: impl Fn(arrow_array::RecordBatch) -> arrow_array::RecordBatch,
) {
    let reader = larc_io::tables::TableReader::open(src, table).unwrap();
    let prov = reader.provenance_or_default();
    let batches: Vec<_> = reader.map(|b| change(b.unwrap())).collect();
    // A raw Parquet writer, as another tool would write a damaged table; provenance kept.
    let file = std::fs::File::create(dst).unwrap();
    let mut w = parquet::arrow::ArrowWriter::try_new(file, batches[0].schema(), None).unwrap();
    for b in &batches {
        w.write(b).unwrap();
    }
    for (k, v) in prov.to_metadata() {
        w.append_key_value_metadata(parquet::file::metadata::KeyValue::new(k, v));
    }
    w.close().unwrap();
}

/// Replaces one column of a batch (same name and type, other values).
pub(crate) fn with_column(
    batch: arrow_array::RecordBatch,
    name: &str,
    values: arrow_array::ArrayRef,
) -> arrow_array::RecordBatch {
    let i = batch.schema().index_of(name).unwrap();
    let mut columns = batch.columns().to_vec();
    columns[i] = values;
    arrow_array::RecordBatch::try_new(batch.schema(), columns).unwrap()
}

// ---- bad input ----

/// A JPEG whose frame header says it is 0 pixels high, in an otherwise good recording.
#[test]
fn a_zero_sized_jpeg_is_named_by_message_and_nothing_is_written() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let mut messages: Vec<TestMessage> = read_messages(
        &fixture("gardens_point_day_left.mcap"),
        "/camera/image/compressed",
    )
    .into_iter()
    .take(6)
    .collect();
    // The CDR payload holds the JPEG verbatim; its SOF0 segment is FF C0, length, precision,
    // then height (2 bytes).
    let data = &mut messages[4].data;
    let sof = data.windows(2).position(|w| w == [0xff, 0xc0]).unwrap();
    data[sof + 5] = 0;
    data[sof + 6] = 0;
    let path = tmp.path().join("zero.mcap");
    write_mcap(
        &path,
        (
            "sensor_msgs/msg/CompressedImage",
            "ros2msg",
            &compressed_image_schema(),
        ),
        "cdr",
        "/camera/image/compressed",
        &messages,
        Some(mcap::Compression::Zstd),
    );
    let out = tmp.path().join("out");
    std::fs::create_dir(&out).unwrap();
    let err = fails_in(
        &out,
        &["decode", path.to_str().unwrap(), "--out", "f.parquet"],
    );
    assert!(
        err.contains("zero.mcap, topic /camera/image/compressed, message 4")
            && (err.contains("zero-sized") || err.contains("zero")),
        "{err}"
    );
    assert!(files_in(&out).is_empty(), "{:?}", files_in(&out));
}

/// Only one bad message, a JPEG body that does not decode (CompressedImage parses fine).
#[test]
fn a_jpeg_that_does_not_decode_in_a_recording_is_named_and_nothing_is_written() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let mut messages: Vec<TestMessage> = read_messages(
        &fixture("gardens_point_day_left.mcap"),
        "/camera/image/compressed",
    )
    .into_iter()
    .take(8)
    .collect();
    // Everything after the start-of-image marker zeroed: the CDR message is intact, the JPEG
    // inside it is not. (zune-jpeg decodes damaged scan data leniently, so the damage is in
    // the segments it needs.)
    let data = &mut messages[5].data;
    let soi = data
        .windows(3)
        .position(|w| w == [0xff, 0xd8, 0xff])
        .unwrap();
    for b in &mut data[soi + 3..] {
        *b = 0;
    }
    let path = tmp.path().join("badjpeg.mcap");
    write_mcap(
        &path,
        (
            "sensor_msgs/msg/CompressedImage",
            "ros2msg",
            &compressed_image_schema(),
        ),
        "cdr",
        "/camera/image/compressed",
        &messages,
        None,
    );
    let out = tmp.path().join("out");
    std::fs::create_dir(&out).unwrap();
    let err = fails_in(
        &out,
        &["decode", path.to_str().unwrap(), "--out", "f.parquet"],
    );
    assert!(
        err.contains("badjpeg.mcap, topic /camera/image/compressed, message 5")
            && err.contains("JPEG")
            && err.contains("nothing was written"),
        "{err}"
    );
    assert!(files_in(&out).is_empty(), "{:?}", files_in(&out));
}

/// Every command that reads a table, given a table of another kind.
#[test]
fn a_table_of_the_wrong_kind_is_refused_by_every_command_and_nothing_is_written() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    small_tables(d);
    let cases: [(&[&str], &str, &str); 9] = [
        (
            &["keypoints", "--frames", "w.parquet", "--out", "o.parquet"],
            "w.parquet",
            "frames",
        ),
        (
            &[
                "histograms",
                "--frames",
                "f.parquet",
                "--keypoints",
                "d.parquet",
                "--out",
                "o.parquet",
            ],
            "d.parquet",
            "keypoints",
        ),
        (
            &[
                "vocabulary",
                "train",
                "--descriptors",
                "k.parquet",
                "--out",
                "o.parquet",
            ],
            "k.parquet",
            "descriptors",
        ),
        (
            &[
                "vocabulary",
                "assign",
                "--vocabulary",
                "w.parquet",
                "--descriptors",
                "d.parquet",
                "--out",
                "o.parquet",
            ],
            "w.parquet",
            "vocabulary",
        ),
        (
            &["index", "--words", "d.parquet", "--out", "o.parquet"],
            "d.parquet",
            "words",
        ),
        (
            &[
                "score",
                "--index",
                "s.parquet",
                "--words",
                "w.parquet",
                "--out",
                "o.parquet",
            ],
            "s.parquet",
            "location_index",
        ),
        (
            &["filter", "--scores", "p.parquet", "--out", "o.parquet"],
            "p.parquet",
            "scores",
        ),
        (
            &[
                "metrics",
                "--scores",
                "i.parquet",
                "--tolerance",
                "2",
                "--out",
                "o.parquet",
            ],
            "i.parquet",
            "scores",
        ),
        (
            &[
                "metrics",
                "--posteriors",
                "s.parquet",
                "--tolerance",
                "2",
                "--out",
                "o.parquet",
            ],
            "s.parquet",
            "posteriors",
        ),
    ];
    let before = snapshot(d);
    for (args, file, table) in cases {
        let err = fails_in(d, args);
        assert!(
            err.contains(file) && err.contains(&format!("`{table}` table")),
            "{args:?}: {err}"
        );
        assert_unchanged(d, &before, &format!("{args:?}"));
    }
}

/// A column missing, and a column of the right name but another type.
#[test]
fn missing_or_mistyped_columns_are_named_and_nothing_is_written() {
    require!();
    use arrow_array::{ArrayRef, RecordBatch};
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    small_tables(d);
    // scores without `rank`.
    rewrite(
        &d.join("s.parquet"),
        &d.join("s_norank.parquet"),
        Table::Scores,
        |b| {
            let i = b.schema().index_of("rank").unwrap();
            let mut b = b;
            b.remove_column(i);
            b
        },
    );
    // frames whose `data` is a string column.
    rewrite(
        &d.join("f.parquet"),
        &d.join("f_text.parquet"),
        Table::Frames,
        |b| {
            let n = b.num_rows();
            let i = b.schema().index_of("data").unwrap();
            let mut fields: Vec<arrow_schema::Field> = b
                .schema()
                .fields()
                .iter()
                .map(|f| f.as_ref().clone())
                .collect();
            fields[i] = arrow_schema::Field::new("data", arrow_schema::DataType::Utf8, false);
            let mut columns = b.columns().to_vec();
            columns[i] =
                std::sync::Arc::new(arrow_array::StringArray::from(vec!["jpeg"; n])) as ArrayRef;
            RecordBatch::try_new(
                std::sync::Arc::new(arrow_schema::Schema::new(fields)),
                columns,
            )
            .unwrap()
        },
    );
    let before = snapshot(d);
    let err = fails_in(
        d,
        &[
            "filter",
            "--scores",
            "s_norank.parquet",
            "--out",
            "o.parquet",
        ],
    );
    assert!(
        err.contains("s_norank.parquet") && err.contains("`rank`"),
        "{err}"
    );
    let err = fails_in(
        d,
        &[
            "metrics",
            "--scores",
            "s_norank.parquet",
            "--tolerance",
            "2",
            "--out",
            "o.parquet",
        ],
    );
    assert!(
        err.contains("s_norank.parquet") && err.contains("`rank`"),
        "{err}"
    );
    let err = fails_in(
        d,
        &[
            "keypoints",
            "--frames",
            "f_text.parquet",
            "--out",
            "o.parquet",
        ],
    );
    assert!(
        err.contains("f_text.parquet") && err.contains("`data`") && err.contains("Utf8"),
        "{err}"
    );
    assert_unchanged(d, &before, "missing columns");
}

/// NaN and negative scores: the filter and the metrics refuse them, naming file and column.
#[test]
fn nan_or_negative_scores_are_refused_and_nothing_is_written() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    small_tables(d);
    for (name, bad) in [("s_nan.parquet", f64::NAN), ("s_negative.parquet", -0.5)] {
        rewrite(&d.join("s.parquet"), &d.join(name), Table::Scores, |b| {
            let scores = b
                .column_by_name("score")
                .unwrap()
                .as_any()
                .downcast_ref::<arrow_array::Float64Array>()
                .unwrap()
                .clone();
            let mut v: Vec<f64> = scores.values().to_vec();
            let mid = v.len() / 2;
            v[mid] = bad;
            with_column(
                b,
                "score",
                std::sync::Arc::new(arrow_array::Float64Array::from(v)),
            )
        });
    }
    let before = snapshot(d);
    for name in ["s_nan.parquet", "s_negative.parquet"] {
        for args in [
            vec!["filter", "--scores", name, "--out", "o.parquet"],
            vec![
                "metrics",
                "--scores",
                name,
                "--tolerance",
                "2",
                "--out",
                "o.parquet",
            ],
        ] {
            let err = fails_in(d, &args);
            assert!(
                err.contains(name)
                    && err.contains("`score`")
                    && err.contains("not a finite, non-negative number"),
                "{args:?}: {err}"
            );
        }
    }
    assert_unchanged(d, &before, "bad scores");
}

/// Descriptors whose colour histograms have another length than the vocabulary's.
#[test]
fn a_vocabulary_from_another_channel_layout_is_refused_and_nothing_is_written() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    small_tables(d);
    let (prov, mut rows) = larc_io::tables::read_rows(
        &d.join("d.parquet"),
        Table::Descriptors,
        larc_schemas::descriptors::from_batch,
    )
    .unwrap();
    // 4 hue bins instead of 8 (`histograms.hue_bins = 4`): 20 values instead of 36.
    for r in rows.iter_mut().filter(|r| r.channel == "colour") {
        r.values.truncate(20);
        let s: f32 = r.values.iter().sum();
        if s > 0.0 {
            r.values.iter_mut().for_each(|v| *v /= s);
        }
    }
    larc_io::tables::write_table(
        &d.join("d20.parquet"),
        &prov,
        &[larc_schemas::descriptors::to_batch(&rows).unwrap()],
    )
    .unwrap();
    let before = snapshot(d);
    let err = fails_in(
        d,
        &[
            "vocabulary",
            "assign",
            "--vocabulary",
            "v.parquet",
            "--descriptors",
            "d20.parquet",
            "--out",
            "o.parquet",
        ],
    );
    assert!(
        err.contains("d20.parquet")
            && err.contains("`colour`")
            && err.contains("another channel layout"),
        "{err}"
    );
    // A vocabulary without one of the descriptors' channels.
    let (vprov, nodes) = larc_io::tables::read_rows(
        &d.join("v.parquet"),
        Table::Vocabulary,
        larc_schemas::vocabulary::from_batch,
    )
    .unwrap();
    let kept: Vec<_> = nodes
        .into_iter()
        .filter(|n| n.channel != "texture")
        .collect();
    larc_io::tables::write_table(
        &d.join("v_no_texture.parquet"),
        &vprov,
        &[larc_schemas::vocabulary::to_batch(&kept).unwrap()],
    )
    .unwrap();
    let before_2 = snapshot(d);
    let err = fails_in(
        d,
        &[
            "vocabulary",
            "assign",
            "--vocabulary",
            "v_no_texture.parquet",
            "--descriptors",
            "d.parquet",
            "--out",
            "o.parquet",
        ],
    );
    assert!(err.contains("`texture`"), "{err}");
    assert_unchanged(d, &before_2, "vocabulary without a channel");
    drop(before);
}

/// A pipeline file with an unknown section or key, an impossible value or a role that names no
/// input: refused with the section named, before anything is written — an existing run folder
/// stays exactly as it was.
#[test]
fn bad_pipeline_files_are_refused_and_leave_the_run_folder_untouched() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let rec = fixture("rtabmap_ros2_and_foxglove.mcap");
    let good = format!(
        "profile = \"thesis\"\n[inputs.map]\npath = \"{}\"\ntopics = [\"/camera/image/compressed\"]\nend = \"+2.5\"\n[roles]\nvocabulary = [\"map\"]\nreference = [\"map\"]\nqueries = [\"map\"]\n[keypoints]\nkeypoints = 6\n[vocabulary]\nk = 3\ndepth = 2\n",
        rec.display()
    );
    std::fs::write(d.join("good.toml"), &good).unwrap();
    larc_in(d, ["run", "good.toml", "--out", "run", "-q"]).success();
    let before = snapshot(&d.join("run"));
    let cases: [(String, &[&str], &[&str]); 8] = [
        (format!("{good}[hmmm]\nsteps = 3\n"), &[], &["hmmm"]),
        (
            good.replace("k = 3", "k = 3\nbranching = 3"),
            &[],
            &["branching"],
        ),
        (
            good.replace("[keypoints]", "[keypoints]\nkeypionts = 3"),
            &[],
            &["keypionts"],
        ),
        (good.clone(), &["hmm.transition=[]"], &["[hmm]"]),
        (good.clone(), &["hmm.jump=1.5"], &["[hmm]"]),
        (good.clone(), &["tfidf.location=\"window:0\""], &["window"]),
        (
            good.clone(),
            &["decode.folder_fps=0"],
            &["[decode]", "folder_fps"],
        ),
        (
            good.replace("queries = [\"map\"]", "queries = [\"night\"]"),
            &[],
            &["`night` is not one of the inputs"],
        ),
    ];
    for (i, (text, sets, wanted)) in cases.iter().enumerate() {
        let file = format!("bad{i}.toml");
        std::fs::write(d.join(&file), text).unwrap();
        let mut args = vec!["run", file.as_str(), "--out", "run"];
        for s in *sets {
            args.extend(["--set", s]);
        }
        let err = fails_in(d, &args);
        assert!(
            err.contains(&file),
            "case {i}: the file is not named: {err}"
        );
        for w in *wanted {
            assert!(err.contains(w), "case {i}: `{w}` missing from: {err}");
        }
        assert_unchanged(&d.join("run"), &before, &format!("case {i}"));
        // A new folder is not filled either.
        let mut args = vec!["run", file.as_str(), "--out", "fresh"];
        for s in *sets {
            args.extend(["--set", s]);
        }
        fails_in(d, &args);
        let left: Vec<PathBuf> = if d.join("fresh").exists() {
            files_under(&d.join("fresh"))
        } else {
            vec![]
        };
        assert!(left.is_empty(), "case {i}: {left:?}");
    }
}

// ---- crashes ----

/// `tests/run.rs`'s pipeline cut to 30 frames per traversal (day_left → day_right, with the
/// kidnapping experiment): every stage runs, in about 1.5 s.
fn pipeline_30(dir: &Path) -> PathBuf {
    let text = format!(
        "profile = \"thesis\"\n[inputs.day_left]\npath = \"{}\"\nend = \"+5.8\"\n[inputs.day_right]\npath = \"{}\"\nend = \"+5.8\"\n[roles]\nvocabulary = [\"day_left\"]\nreference = [\"day_left\"]\nqueries = [\"day_right\"]\n[ground_truth]\ntolerance = 2\n[kidnap]\na = [\"day_left\"]\nb = [\"day_right\"]\nlocation = \"window:10\"\n",
        fixture("gardens_point_day_left.mcap").display(),
        fixture("gardens_point_day_right.mcap").display()
    );
    let path = dir.join("pipeline.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn spawn_run(pipeline: &Path, out: &Path, extra: &[&str]) -> Child {
    Command::new(larc_bin())
        .arg("run")
        .arg(pipeline)
        .arg("--out")
        .arg(out)
        .args(extra)
        .arg("-q")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

/// What must be identical between two run folders of the same pipeline: every file but the
/// manifest, whose records must agree except for wall times.
fn comparable(run: &Path) -> (BTreeMap<PathBuf, Vec<u8>>, serde_json::Value) {
    let mut files = snapshot(run);
    let manifest: serde_json::Value =
        serde_json::from_slice(&files.remove(Path::new("manifest.json")).unwrap()).unwrap();
    let mut artifacts = manifest["artifacts"].clone();
    for (_, rec) in artifacts.as_object_mut().unwrap() {
        rec.as_object_mut().unwrap().remove("wall_s");
    }
    (files, artifacts)
}

fn assert_same_run(clean: &Path, other: &Path, what: &str) {
    let (fa, ma) = comparable(clean);
    let (fb, mb) = comparable(other);
    let names = |m: &BTreeMap<PathBuf, Vec<u8>>| m.keys().cloned().collect::<Vec<_>>();
    assert_eq!(names(&fb), names(&fa), "{what}: other files");
    for (p, bytes) in &fa {
        assert!(
            &fb[p] == bytes,
            "{what}: {} differs from the clean run",
            p.display()
        );
    }
    assert_eq!(mb, ma, "{what}: manifest records differ");
}

/// SplitMix64: the kill points are reproducible from the seed.
fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Seed of the kill points (recorded in the report).
const KILL_SEED: u64 = 0x1a4c_2010;
/// Kill points in all: the run's artifacts, in the order they are made, are cut into this many
/// equal slices and each kill falls at a seeded random point of its own slice, so the kills
/// cover every stage.
const KILLS: usize = 20;

/// Where a kill falls: once `after` artifacts are complete (the manifest records them), a
/// `fraction` of the time the next artifact took in the clean run.
struct KillPoint {
    after: usize,
    fraction: f64,
}

/// Kills `larc run` with SIGKILL at the kill points `range` (of [`KILLS`]), reruns it to the end
/// each time, and checks the folder against an uninterrupted run. The kills are placed by the
/// run's progress (artifacts complete), not by fractions of a clean run's wall time: a killed
/// run slower than the clean one (a busy machine) is still killed in the stage it was meant
/// to be killed in.
fn kill_and_resume(range: std::ops::Range<usize>) {
    let tmp = tempfile::tempdir().unwrap();
    let pipeline = pipeline_30(tmp.path());
    let clean = tmp.path().join("clean");
    let t = Instant::now();
    let report = larc([
        "run".as_ref(),
        pipeline.as_os_str(),
        "--out".as_ref(),
        clean.as_os_str(),
        "--json".as_ref(),
        "-q".as_ref(),
    ])
    .success();
    let duration = t.elapsed();
    // The artifacts in the order the run made them, with the time each took.
    let report: serde_json::Value = serde_json::from_str(&report).unwrap();
    let walls: Vec<f64> = report["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n["wall_s"].as_f64().unwrap())
        .collect();
    let n = walls.len();
    assert!(n >= 10, "{report}");
    let mut state = KILL_SEED;
    let points: Vec<KillPoint> = (0..KILLS)
        .map(|i| {
            let u = (splitmix(&mut state) >> 11) as f64 / (1u64 << 53) as f64;
            let at = (i as f64 + u) / KILLS as f64 * n as f64;
            KillPoint {
                after: (at as usize).min(n - 1),
                fraction: at.fract(),
            }
        })
        .collect();
    let mut killed_midway = 0;
    let mut log = Vec::new();
    for i in range.clone() {
        let run = tmp.path().join(format!("killed_{i}"));
        let p = &points[i];
        let mut child = spawn_run(&pipeline, &run, &[]);
        // Until `after` artifacts are complete (or the run ended), then into the next one.
        let mut running = true;
        while RunFolderState::read(&run).artifacts < p.after {
            if child.try_wait().unwrap().is_some() {
                running = false;
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let delay = Duration::from_secs_f64(walls[p.after] * p.fraction);
        if running {
            std::thread::sleep(delay);
            running = child.try_wait().unwrap().is_none();
        }
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        let done = RunFolderState::read(&run);
        killed_midway += usize::from(running && !done.finished);
        log.push(format!(
            "kill {i}: after {} of {n} artifacts + {:.0} ms ({:.2} of the next), {} artifacts complete{}",
            p.after,
            delay.as_secs_f64() * 1e3,
            p.fraction,
            done.artifacts,
            if running {
                ""
            } else {
                ", run had already ended"
            }
        ));
        // The rerun completes and ends where an uninterrupted run ends.
        let out = spawn_run(&pipeline, &run, &[]).wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "resume after kill {i} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_same_run(&clean, &run, &format!("kill {i}"));
        let temps: Vec<_> = files_under(&run)
            .into_iter()
            .filter(|p| p.to_string_lossy().ends_with(".tmp"))
            .collect();
        assert!(
            temps.is_empty(),
            "kill {i}: temporary files left: {temps:?}"
        );
    }
    eprintln!(
        "clean run {:.0} ms, seed {KILL_SEED:#x}\n{}",
        duration.as_secs_f64() * 1e3,
        log.join("\n")
    );
    assert!(
        killed_midway * 10 >= range.len() * 7,
        "only {killed_midway} of {} kills hit a running larc:\n{}",
        range.len(),
        log.join("\n")
    );
}

struct RunFolderState {
    artifacts: usize,
    finished: bool,
}

impl RunFolderState {
    fn read(run: &Path) -> RunFolderState {
        let artifacts = std::fs::read_to_string(run.join("manifest.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|m| m["artifacts"].as_object().map(|a| a.len()))
            .unwrap_or(0);
        RunFolderState {
            artifacts,
            finished: run.join("metrics.json").exists(),
        }
    }
}

#[test]
fn sigkill_at_the_first_ten_of_twenty_seeded_points_then_resume_gives_the_clean_run() {
    require!();
    kill_and_resume(0..KILLS / 2);
}

#[test]
fn sigkill_at_the_last_ten_of_twenty_seeded_points_then_resume_gives_the_clean_run() {
    require!();
    kill_and_resume(KILLS / 2..KILLS);
}

/// Regressions of the kill tests' findings, made deterministic. metrics.json was written after
/// the metrics table was recorded, and rewritten from its own parsed JSON on every run: a run
/// killed in between resumed to `null`, `--from` with nothing changed copied the table and wrote
/// `null`, and a rerun that recomputed nothing changed the last digit of some metrics (serde_json
/// does not round-trip every f64).
#[test]
fn metrics_json_survives_a_rerun_a_copy_and_a_lost_file() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let pipeline = pipeline_30(tmp.path());
    let a = tmp.path().join("a");
    let run = |out: &Path, extra: &[&str]| {
        let mut args = vec!["run".to_owned()];
        if extra.first() != Some(&"--from") {
            args.push(pipeline.display().to_string());
        }
        args.extend(extra.iter().map(|s| (*s).to_owned()));
        args.extend([
            "--out".to_owned(),
            out.display().to_string(),
            "-q".to_owned(),
        ]);
        larc(&args).success();
    };
    run(&a, &[]);
    let original = std::fs::read(a.join("metrics.json")).unwrap();
    assert!(original.len() > 1000 && !original.starts_with(b"null"));
    run(&a, &[]);
    assert!(
        std::fs::read(a.join("metrics.json")).unwrap() == original,
        "a rerun changed it"
    );
    let b = tmp.path().join("b");
    run(&b, &["--from", a.to_str().unwrap()]);
    assert!(
        std::fs::read(b.join("metrics.json")).unwrap() == original,
        "--from lost it"
    );
    std::fs::remove_file(a.join("metrics.json")).unwrap();
    run(&a, &[]);
    assert!(
        std::fs::read(a.join("metrics.json")).unwrap() == original,
        "not made again"
    );
}

// ---- full disk ----

/// A tmpfs of a given size, unmounted when dropped. `None` where mounting is not permitted.
struct Tmpfs {
    dir: tempfile::TempDir,
}

impl Tmpfs {
    fn mount(size: &str) -> Option<Tmpfs> {
        let dir = tempfile::tempdir().unwrap();
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir.path())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then_some(Tmpfs { dir })
    }
    fn path(&self) -> &Path {
        self.dir.path()
    }
    fn resize(&self, size: &str) {
        let s = Command::new("mount")
            .args(["-o", &format!("remount,size={size}")])
            .arg(self.dir.path())
            .status()
            .unwrap();
        assert!(s.success());
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount")
            .arg("-l")
            .arg(self.dir.path())
            .status();
    }
}

/// Checks that every artifact the manifest lists is intact (its recorded size and hash).
fn assert_manifest_intact(run: &Path) -> usize {
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("manifest.json")).unwrap()).unwrap();
    let artifacts = manifest["artifacts"].as_object().unwrap();
    for (name, rec) in artifacts {
        let path = run.join(rec["path"].as_str().unwrap());
        assert_eq!(
            larc_io::tables::hash_file(&path).unwrap(),
            rec["hash"].as_str().unwrap(),
            "{name} is not what the manifest recorded"
        );
    }
    artifacts.len()
}

/// The run folder on a 2 MB disk: the first traversal's tables fit, the second's frames do not.
/// The run stops with an error naming the file and the cause; what was complete is intact and
/// recorded, nothing half-written is left, and once there is room the rerun finishes with the
/// clean run's tables.
#[test]
fn a_full_disk_stops_the_run_clearly_and_keeps_what_was_complete() {
    require!();
    let Some(disk) = Tmpfs::mount("2M") else {
        eprintln!("skipped: mounting a tmpfs is not permitted here (needs root)");
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let pipeline = pipeline_30(tmp.path());
    let clean = tmp.path().join("clean");
    larc([
        "run",
        pipeline.to_str().unwrap(),
        "--out",
        clean.to_str().unwrap(),
        "-q",
    ])
    .success();

    let run = disk.path().join("run");
    let err = larc([
        "run",
        pipeline.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "-q",
    ])
    .failure();
    assert!(err.contains("No space left on device"), "{err}");
    assert!(
        err.contains("frames/day_right.parquet"),
        "the file is not named: {err}"
    );
    assert!(
        !err.contains("not a readable Parquet file"),
        "a write failure reads as a read failure: {err}"
    );
    let kept = assert_manifest_intact(&run);
    assert!(
        kept >= 3,
        "the first traversal's tables were complete: {kept}"
    );
    let temps: Vec<_> = files_under(&run)
        .into_iter()
        .filter(|p| p.to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(temps.is_empty(), "half-written files left: {temps:?}");

    disk.resize("64M");
    let resumed: serde_json::Value = serde_json::from_str(
        &larc([
            "run",
            pipeline.to_str().unwrap(),
            "--out",
            run.to_str().unwrap(),
            "-q",
            "--json",
        ])
        .success(),
    )
    .unwrap();
    let reused = resumed["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|n| n["status"] == "reused")
        .count();
    assert_eq!(
        reused, kept,
        "everything complete before the disk filled is reused"
    );
    assert_same_run(&clean, &run, "after the disk had room again");
}

/// A finished run, then a rerun with a changed parameter on a disk with no room left: the
/// rerun fails clearly and the previous artifacts and manifest are exactly as they were.
#[test]
fn a_full_disk_during_a_rerun_leaves_the_previous_artifacts_intact() {
    require!();
    let Some(disk) = Tmpfs::mount("16M") else {
        eprintln!("skipped: mounting a tmpfs is not permitted here (needs root)");
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let pipeline = pipeline_30(tmp.path());
    let run = disk.path().join("run");
    larc([
        "run",
        pipeline.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "-q",
    ])
    .success();
    let before = snapshot(&run);
    // Fill what is left, but for a few KB: not enough for a new descriptors table.
    let free = {
        let out = Command::new("df")
            .args(["-B1", "--output=avail"])
            .arg(disk.path())
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .nth(1)
            .unwrap()
            .trim()
            .parse::<u64>()
            .unwrap()
    };
    let filler = disk.path().join("filler");
    std::fs::write(
        &filler,
        vec![1u8; (free.saturating_sub(64 * 1024)) as usize],
    )
    .unwrap();
    let err = larc([
        "run",
        pipeline.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "-q",
        "--set",
        "histograms.radius_factor=2.5",
    ])
    .failure();
    assert!(err.contains("No space left on device"), "{err}");
    assert!(err.contains("descriptors/day_left.parquet"), "{err}");
    // pipeline.toml is the pipeline of the latest run started in the folder (so that `larc
    // stage` works on an interrupted run) and is rewritten first; the manifest, the tables and
    // metrics.json are what the folder holds.
    let mut now = snapshot(&run);
    let mut before = before;
    now.remove(Path::new("pipeline.toml"));
    before.remove(Path::new("pipeline.toml"));
    assert_eq!(
        now.keys().collect::<Vec<_>>(),
        before.keys().collect::<Vec<_>>(),
        "a failed rerun on a full disk: files appeared or went away"
    );
    for (p, bytes) in &before {
        assert!(
            &now[p] == bytes,
            "a failed rerun on a full disk changed {}",
            p.display()
        );
    }
    std::fs::remove_file(&filler).unwrap();
    larc([
        "run",
        pipeline.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "-q",
    ])
    .success();
}

// ---- two runs at once ----

/// Waits until the run holds its folder's lock (its manifest has a first artifact).
fn wait_for_first_artifact(child: &mut Child, run: &Path) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while RunFolderState::read(run).artifacts == 0 {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the first run ended early"
        );
        assert!(Instant::now() < deadline, "no artifact after 60 s");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Two different pipelines (the second with another vocabulary) on one run folder, in both
/// orders: whichever starts second is refused with a clear message, writes nothing, and the
/// folder ends exactly as a clean run of the first pipeline; `larc stage` is refused too.
#[test]
fn two_runs_on_one_folder_cannot_corrupt_it_in_either_order() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let pipeline = pipeline_30(tmp.path());
    let other = ["--set", "vocabulary.k=8"];
    let clean_a = tmp.path().join("clean_a");
    let clean_b = tmp.path().join("clean_b");
    larc([
        "run",
        pipeline.to_str().unwrap(),
        "--out",
        clean_a.to_str().unwrap(),
        "-q",
    ])
    .success();
    let mut args_b = vec![
        "run",
        pipeline.to_str().unwrap(),
        "--out",
        clean_b.to_str().unwrap(),
        "-q",
    ];
    args_b.extend(other);
    larc(&args_b).success();
    for (order, (first, second, clean)) in [
        (&[][..], &other[..], &clean_a),
        (&other[..], &[][..], &clean_b),
    ]
    .into_iter()
    .enumerate()
    {
        let run = tmp.path().join(format!("shared_{order}"));
        let mut winner = spawn_run(&pipeline, &run, first);
        wait_for_first_artifact(&mut winner, &run);
        let mut args = vec![
            "run",
            pipeline.to_str().unwrap(),
            "--out",
            run.to_str().unwrap(),
        ];
        args.extend(second);
        let loser = larc(&args);
        let stage = larc(["stage", "keypoints", "--run", run.to_str().unwrap()]);
        let still_running = winner.try_wait().unwrap().is_none();
        let out = winner.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            still_running,
            "order {order}: the first run ended before the second tried"
        );
        for (what, r) in [("run", &loser), ("stage", &stage)] {
            let err = r.failure();
            assert!(
                err.contains("another larc is writing this run folder") && err.contains(".lock"),
                "order {order}, second {what}: {err}"
            );
        }
        assert_same_run(clean, &run, &format!("order {order}"));
    }
}
