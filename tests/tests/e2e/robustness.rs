//! Robustness, round two (issue 18): inputs written by other tools and edited by hand, each
//! class tested with several inputs and, where the class spans commands, with every command.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::faults::{assert_unchanged, fails_in, rewrite, small_tables, snapshot, with_column};
use larc_e2e::*;
use larc_schemas::Table;

// ---- helpers ----

/// Rewrites a table with its rows and `edit` applied to its key-value metadata, as pyarrow's
/// `replace_schema_metadata` would.
fn with_metadata(
    src: &Path,
    dst: &Path,
    table: Table,
    edit: impl Fn(&mut BTreeMap<String, String>),
) {
    let reader = larc_io::tables::TableReader::open(src, table).unwrap();
    let mut meta = reader.provenance_or_default().to_metadata();
    let batches: Vec<_> = reader.map(|b| b.unwrap()).collect();
    edit(&mut meta);
    let file = std::fs::File::create(dst).unwrap();
    let mut w = parquet::arrow::ArrowWriter::try_new(file, batches[0].schema(), None).unwrap();
    for b in &batches {
        w.write(b).unwrap();
    }
    for (k, v) in meta {
        w.append_key_value_metadata(parquet::file::metadata::KeyValue::new(k, v));
    }
    w.close().unwrap();
}

/// Every number in a JSON text set to `n`.
fn numbers_to(text: &str, n: u64) -> String {
    fn walk(v: &mut serde_json::Value, n: u64) {
        match v {
            serde_json::Value::Number(x) => *x = n.into(),
            serde_json::Value::Array(a) => a.iter_mut().for_each(|x| walk(x, n)),
            serde_json::Value::Object(m) => m.values_mut().for_each(|x| walk(x, n)),
            _ => {}
        }
    }
    let mut v: serde_json::Value = serde_json::from_str(text).unwrap();
    walk(&mut v, n);
    v.to_string()
}

/// One key of a JSON catalogue (`[{"traversal":…,"count":…}]`) set to `n` in every segment.
fn segment_key_to(text: &str, key: &str, n: u64) -> String {
    let mut v: serde_json::Value = serde_json::from_str(text).unwrap();
    for s in v.as_array_mut().unwrap() {
        s[key] = n.into();
    }
    v.to_string()
}

#[derive(serde::Serialize)]
struct Time {
    sec: i32,
    nanosec: u32,
}
#[derive(serde::Serialize)]
struct Header {
    stamp: Time,
    frame_id: String,
}
#[derive(serde::Serialize)]
struct CompressedImage {
    header: Header,
    format: String,
    #[serde(with = "serde_bytes")]
    data: Vec<u8>,
}

/// A ROS 2 CompressedImage message in CDR with this header stamp.
fn compressed(data: Vec<u8>, format: &str, stamp_ns: i64) -> Vec<u8> {
    let m = CompressedImage {
        header: Header {
            stamp: Time {
                sec: (stamp_ns / 1_000_000_000) as i32,
                nanosec: (stamp_ns % 1_000_000_000) as u32,
            },
            frame_id: "camera".into(),
        },
        format: format.into(),
        data,
    };
    cdr::serialize::<_, _, cdr::CdrLe>(&m, cdr::Infinite).unwrap()
}

/// Writes a CompressedImage recording of these (log time, message) pairs.
fn recording(path: &Path, messages: Vec<(u64, Vec<u8>)>) {
    let messages: Vec<TestMessage> = messages
        .into_iter()
        .map(|(log_time, data)| TestMessage { log_time, data })
        .collect();
    write_mcap(
        path,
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
}

/// A textured RGB image (so that JPEG has something to code in every block).
fn textured(w: u32, h: u32) -> image::RgbImage {
    image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([
            ((x * 7 + y * 3) % 256) as u8,
            ((x ^ y) % 256) as u8,
            ((x * y) % 251) as u8,
        ])
    })
}

fn encode(img: &image::DynamicImage, format: image::ImageFormat) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, format).unwrap();
    out.into_inner()
}

/// The first ten frames of Gardens Point `day_left` as (log time, CDR message).
fn day_left(n: usize) -> Vec<(u64, Vec<u8>)> {
    read_messages(
        &fixture("gardens_point_day_left.mcap"),
        "/camera/image/compressed",
    )
    .into_iter()
    .take(n)
    .map(|m| (m.log_time, m.data))
    .collect()
}

/// The JPEG inside one of those messages.
fn jpeg_of(message: &[u8]) -> Vec<u8> {
    let start = message
        .windows(3)
        .position(|w| w == [0xff, 0xd8, 0xff])
        .unwrap();
    let end = message.windows(2).rposition(|w| w == [0xff, 0xd9]).unwrap() + 2;
    message[start..end].to_vec()
}

// ---- 1. declared sizes ----

/// Every count a table declares in its metadata (frames per traversal, the location catalogue,
/// the query catalogue), made huge by an edit, in every table that has it, read by every
/// command that reads that table: refused at once, naming the file and the key, nothing
/// written. Before, such edits made `index`, `score`, `filter` and `metrics` allocate
/// gigabytes and abort.
#[test]
fn declared_counts_the_file_cannot_back_are_refused_naming_the_key() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    small_tables(d);
    let huge = u64::from(u32::MAX - 1);
    // (table file, table, key, how the edit is made)
    type Edit = fn(&str, u64) -> String;
    let count_edit: Edit = |t, n| numbers_to(t, n);
    let catalogue_edit: Edit = |t, n| segment_key_to(t, "count", n);
    let edits: [(&str, Table, &str, Edit); 9] = [
        ("f", Table::Frames, "larc.traversals", count_edit),
        ("k", Table::Keypoints, "larc.traversals", count_edit),
        ("d", Table::Descriptors, "larc.traversals", count_edit),
        ("w", Table::Words, "larc.traversals", count_edit),
        ("i", Table::LocationIndex, "larc.locations", catalogue_edit),
        ("s", Table::Scores, "larc.traversals", count_edit),
        ("s", Table::Scores, "larc.locations", catalogue_edit),
        ("p", Table::Posteriors, "larc.traversals", count_edit),
        ("p", Table::Posteriors, "larc.locations", catalogue_edit),
    ];
    // The commands that read each table (the edited copy is `x.parquet`).
    let commands = |name: &str| -> Vec<Vec<&'static str>> {
        match name {
            "f" => vec![
                vec!["keypoints", "--frames", "x.parquet", "--out", "o.parquet"],
                vec![
                    "histograms",
                    "--frames",
                    "x.parquet",
                    "--keypoints",
                    "k.parquet",
                    "--out",
                    "o.parquet",
                ],
                vec![
                    "index",
                    "--words",
                    "w.parquet",
                    "--frames",
                    "x.parquet",
                    "--location",
                    "time:1",
                    "--out",
                    "o.parquet",
                ],
            ],
            "k" => vec![vec![
                "histograms",
                "--frames",
                "f.parquet",
                "--keypoints",
                "x.parquet",
                "--out",
                "o.parquet",
            ]],
            "d" => vec![
                vec![
                    "vocabulary",
                    "train",
                    "--descriptors",
                    "x.parquet",
                    "--out",
                    "o.parquet",
                    "--k",
                    "4",
                    "--depth",
                    "2",
                ],
                vec![
                    "vocabulary",
                    "assign",
                    "--vocabulary",
                    "v.parquet",
                    "--descriptors",
                    "x.parquet",
                    "--out",
                    "o.parquet",
                ],
            ],
            "w" => vec![
                vec!["index", "--words", "x.parquet", "--out", "o.parquet"],
                vec![
                    "score",
                    "--index",
                    "i.parquet",
                    "--words",
                    "x.parquet",
                    "--out",
                    "o.parquet",
                ],
                vec![
                    "kidnap",
                    "--a",
                    "x.parquet",
                    "--b",
                    "w.parquet",
                    "--location",
                    "window:3",
                ],
            ],
            "i" => vec![vec![
                "score",
                "--index",
                "x.parquet",
                "--words",
                "w.parquet",
                "--out",
                "o.parquet",
            ]],
            "s" => vec![
                vec!["filter", "--scores", "x.parquet", "--out", "o.parquet"],
                vec![
                    "metrics",
                    "--scores",
                    "x.parquet",
                    "--tolerance",
                    "2",
                    "--out",
                    "o.parquet",
                ],
                vec![
                    "metrics",
                    "--posteriors",
                    "p.parquet",
                    "--scores",
                    "x.parquet",
                    "--tolerance",
                    "2",
                ],
            ],
            "p" => vec![vec![
                "metrics",
                "--posteriors",
                "x.parquet",
                "--tolerance",
                "2",
                "--out",
                "o.parquet",
            ]],
            _ => unreachable!(),
        }
    };
    for (name, table, key, edit) in edits {
        let src = d.join(format!("{name}.parquet"));
        let x = d.join("x.parquet");
        let short = key.trim_start_matches("larc.");
        with_metadata(&src, &x, table, |m| {
            let v = m.get(key).unwrap_or_else(|| panic!("{name}: no {key}"));
            let edited = edit(v, huge);
            m.insert(key.to_owned(), edited);
        });
        let before = snapshot(d);
        for args in commands(name) {
            let t = Instant::now();
            let err = fails_in(d, &args);
            assert!(
                err.contains("x.parquet") && err.contains(key),
                "{name} {short} {args:?}: {err}"
            );
            assert!(
                t.elapsed() < Duration::from_secs(30),
                "{args:?} took {:?}",
                t.elapsed()
            );
            assert_unchanged(d, &before, &format!("{name} {short} {args:?}"));
        }
        std::fs::remove_file(&x).unwrap();
    }
    // A count that is merely plausible (a few frames more than the rows, as frames without
    // keypoints are) is still accepted.
    with_metadata(
        &d.join("w.parquet"),
        &d.join("x.parquet"),
        Table::Words,
        |m| {
            let v = m["larc.traversals"].clone();
            let mut counts: BTreeMap<String, u64> = serde_json::from_str(&v).unwrap();
            for c in counts.values_mut() {
                *c += 5;
            }
            m.insert(
                "larc.traversals".into(),
                serde_json::to_string(&counts).unwrap(),
            );
        },
    );
    larc_in(
        d,
        ["index", "--words", "x.parquet", "--out", "o.parquet", "-q"],
    )
    .success();
}

/// A match-matrix BMP whose header declares more pixels than the file holds is refused before
/// anything is sized by the header (it asked for gigabytes before).
#[test]
fn a_match_matrix_bmp_larger_than_its_file_is_refused() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    small_tables(d);
    for (w, h, colours) in [
        (60_000i32, 60_000i32, 256u32),
        (4, -50_000, 0),
        (8, 8, u32::MAX),
    ] {
        let mut bmp = vec![0u8; 14 + 40 + 1024 + 16];
        bmp[0..2].copy_from_slice(b"BM");
        bmp[10..14].copy_from_slice(&(14u32 + 40 + 1024).to_le_bytes());
        bmp[14..18].copy_from_slice(&40u32.to_le_bytes());
        bmp[18..22].copy_from_slice(&w.to_le_bytes());
        bmp[22..26].copy_from_slice(&h.to_le_bytes());
        bmp[28..30].copy_from_slice(&8u16.to_le_bytes());
        bmp[46..50].copy_from_slice(&colours.to_le_bytes());
        std::fs::write(d.join("gt.bmp"), &bmp).unwrap();
        let t = Instant::now();
        let err = fails_in(
            d,
            &[
                "metrics",
                "--scores",
                "s.parquet",
                "--matches-bmp",
                "gt.bmp",
            ],
        );
        assert!(t.elapsed() < Duration::from_secs(20));
        assert!(
            err.contains("BMP") && (err.contains("truncated") || err.contains("short")),
            "{w}×{h}: {err}"
        );
    }
}

// ---- 2. pixel budget ----

/// A frames table of these images (as another tool could write it), in `dir/name`.
fn frames_table(path: &Path, images: &[(Vec<u8>, larc_schemas::pixels::PixelFormat, u32, u32)]) {
    let rows: Vec<larc_schemas::frames::Frame> = images
        .iter()
        .enumerate()
        .map(|(i, (data, format, w, h))| larc_schemas::frames::Frame {
            traversal: "big".into(),
            frame_index: i as u32,
            timestamp_ns: i as i64,
            source: format!("big/{i}"),
            topic: None,
            message_index: i as u64,
            width: *w,
            height: *h,
            format: *format,
            data: data.clone(),
        })
        .collect();
    let prov = larc_schemas::Provenance::new(Table::Frames, "decode", serde_json::json!({}))
        .with_traversals([("big".to_owned(), rows.len() as u32)].into());
    larc_io::tables::write_table(
        path,
        &prov,
        &[larc_schemas::frames::to_batch(&rows).unwrap()],
    )
    .unwrap();
}

/// Small, valid, highly compressible JPEG and PNG files of 13,000² pixels are refused from
/// their headers by decode (folders and recordings), keypoints and histograms, with the same
/// words for both formats, naming the frame and the budget; below the budget they decode.
#[test]
fn frames_over_the_pixel_budget_are_refused_from_the_header_alike_for_jpeg_and_png() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let big = image::DynamicImage::ImageLuma8(image::GrayImage::new(13_000, 13_000));
    let jpeg = encode(&big, image::ImageFormat::Jpeg);
    let png = encode(&big, image::ImageFormat::Png);
    drop(big);
    assert!(jpeg.len() < 4 << 20 && png.len() < 4 << 20);
    let folder = d.join("huge");
    std::fs::create_dir(&folder).unwrap();
    std::fs::write(folder.join("0.jpg"), &jpeg).unwrap();
    std::fs::write(folder.join("1.png"), &png).unwrap();
    std::fs::write(
        folder.join("2.jpg"),
        encode(&textured(64, 48).into(), image::ImageFormat::Jpeg),
    )
    .unwrap();
    let budget = "per-frame budget of 67108864 pixels";
    let err = fails_in(d, &["decode", "huge", "--out", "f.parquet"]);
    assert!(err.contains("0.jpg") && err.contains(budget), "{err}");
    let run = larc_in(d, ["decode", "huge", "--out", "f.parquet", "--skip-bad"]);
    let stderr = run.stderr();
    run.success();
    for name in ["0.jpg", "1.png"] {
        let line = stderr
            .lines()
            .find(|l| l.contains(name) && l.starts_with("skipped"))
            .unwrap_or_else(|| panic!("{name}: {stderr}"));
        assert!(
            line.contains("13000×13000") && line.contains(budget),
            "{line}"
        );
    }
    // The same in a recording.
    let rec = d.join("huge.mcap");
    let small = encode(&textured(64, 48).into(), image::ImageFormat::Jpeg);
    recording(
        &rec,
        vec![
            (1_000, compressed(jpeg.clone(), "jpeg", 1_000)),
            (2_000, compressed(png.clone(), "png", 2_000)),
            (3_000, compressed(small, "jpeg", 3_000)),
        ],
    );
    let err = fails_in(d, &["decode", "huge.mcap", "--out", "r.parquet"]);
    assert!(
        err.contains("huge.mcap, topic /camera/image/compressed, message 0")
            && err.contains(budget),
        "{err}"
    );
    let run = larc_in(
        d,
        ["decode", "huge.mcap", "--out", "r.parquet", "--skip-bad"],
    );
    let stderr = run.stderr();
    run.success();
    assert_eq!(stderr.matches(budget).count(), 2, "{stderr}");
    // A frames table holding them (written by another tool): keypoints and histograms refuse
    // them naming the frame, before decoding.
    use larc_schemas::pixels::PixelFormat;
    for (data, format) in [(jpeg, PixelFormat::Jpeg), (png, PixelFormat::Png)] {
        frames_table(&d.join("big.parquet"), &[(data, format, 13_000, 13_000)]);
        let err = fails_in(
            d,
            &["keypoints", "--frames", "big.parquet", "--out", "k.parquet"],
        );
        assert!(err.contains("big/0") && err.contains(budget), "{err}");
        let err = fails_in(
            d,
            &[
                "histograms",
                "--frames",
                "big.parquet",
                "--keypoints",
                "k0.parquet",
                "--out",
                "h.parquet",
            ],
        );
        assert!(err.contains("k0.parquet") || err.contains(budget), "{err}");
    }
}

/// Peak resident memory of a process, polled from /proc while it runs.
fn peak_rss_mb(mut child: std::process::Child) -> (u64, std::process::ExitStatus) {
    let pid = child.id();
    let mut peak = 0u64;
    loop {
        if let Ok(text) = std::fs::read_to_string(format!("/proc/{pid}/status"))
            && let Some(line) = text.lines().find(|l| l.starts_with("VmHWM:"))
        {
            let kb: u64 = line.split_whitespace().nth(1).unwrap().parse().unwrap();
            peak = peak.max(kb / 1024);
        }
        if let Some(status) = child.try_wait().unwrap() {
            return (peak, status);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Frames of 35 megapixels on 8 threads: with a 700 MB budget the keypoints stage holds
/// only what the budget allows at once (one such frame), so its peak memory stays near the
/// budget whatever the thread count; a frame that needs more than the whole budget is refused
/// naming it and the budget.
#[test]
fn the_memory_budget_bounds_frames_in_flight_for_any_thread_count() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    use larc_schemas::pixels::PixelFormat;
    let jpeg = encode(&textured(7_000, 5_000).into(), image::ImageFormat::Jpeg);
    let frames: Vec<_> = (0..6)
        .map(|_| (jpeg.clone(), PixelFormat::Jpeg, 7_000, 5_000))
        .collect();
    frames_table(&d.join("big.parquet"), &frames);
    let child = Command::new(larc_bin())
        .current_dir(d)
        .args([
            "--threads",
            "8",
            "--memory-budget",
            "700M",
            "keypoints",
            "--frames",
            "big.parquet",
            "--out",
            "k.parquet",
            "-q",
        ])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let (peak, status) = peak_rss_mb(child);
    assert!(status.success());
    assert!(
        peak < 700 + 250,
        "peak RSS {peak} MB with a 700 MB budget on 8 threads"
    );
    let err = fails_in(
        d,
        &[
            "--memory-budget",
            "100M",
            "keypoints",
            "--frames",
            "big.parquet",
            "--out",
            "k2.parquet",
        ],
    );
    assert!(
        err.contains("big/0") && err.contains("100 MiB budget") && err.contains("7000×5000"),
        "{err}"
    );
}

// ---- 3. a Zenoh node and bad samples ----

/// A keypoints node gets random bytes, an Arrow IPC stream without larc's table metadata and
/// a larc message of a table it does not take, on its input keys: it reports each (key and
/// reason), counts them and still processes the traversal that follows, then exits cleanly.
#[test]
fn a_node_reports_bad_samples_and_keeps_serving() {
    require!();
    use crate::zenoh_common::*;
    use zenoh::Wait;
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let limit = Duration::from_secs(120);
    let ep = endpoint();
    let mut router = Proc::start(
        "router",
        d,
        &["router", "--listen", &ep, "--duration", "130"],
    );
    router.wait_for(1, |l| l.starts_with("router "), limit);
    let mut node = Proc::start(
        "keypoints",
        d,
        &[
            "node",
            "keypoints",
            "--run",
            "bad",
            "--connect",
            &ep,
            "--exit-after",
            "1",
            "--timeout",
            "110",
        ],
    );
    node.wait_for(1, |l| l.contains("subscribed to"), limit);
    let options = larc_zenoh::ZenohOptions {
        connect: vec![ep.clone()],
        ..Default::default()
    };
    let quiet = larc_io::progress::Progress::new(larc_io::progress::Verbosity::Quiet);
    let (session, _) = options.open(larc_zenoh::Role::Node, &quiet).unwrap();
    let key = "larc/bad/frames/t/0";
    let publisher = session.declare_publisher(key).wait().unwrap();
    let deadline = Instant::now() + limit;
    while !publisher.matching_status().wait().unwrap().matching() {
        assert!(Instant::now() < deadline, "the node never matched");
        std::thread::sleep(Duration::from_millis(50));
    }
    // Random bytes; Arrow IPC without larc metadata; a larc keypoints message on a frames key.
    let schema = std::sync::Arc::new(arrow_schema::Schema::new(vec![arrow_schema::Field::new(
        "x",
        arrow_schema::DataType::UInt32,
        false,
    )]));
    let mut ipc = arrow_ipc::writer::StreamWriter::try_new(Vec::new(), &schema).unwrap();
    ipc.finish().unwrap();
    let ipc = ipc.into_inner().unwrap();
    let other = larc_zenoh::wire::TableMessage::new(Table::Keypoints, vec![])
        .with("larc.traversal", "t")
        .with("larc.shard", 0)
        .with("larc.seq", 0)
        .encode()
        .unwrap();
    for payload in [b"\x00\x01 not arrow at all".to_vec(), ipc, other] {
        publisher.put(payload).wait().unwrap();
    }
    node.wait_for(
        3,
        |l| l.contains("bad sample on larc/bad/frames/t/0"),
        limit,
    );
    // A good traversal afterwards is processed as if nothing had happened.
    let rtab = fixture("rtabmap_ros2_and_foxglove.mcap");
    let mut decode = Proc::start(
        "decode",
        d,
        &[
            "node",
            "decode",
            rtab.to_str().unwrap(),
            "--topic",
            "/camera/image/compressed",
            "--traversal",
            "good",
            "--run",
            "bad",
            "--connect",
            &ep,
            "--timeout",
            "110",
        ],
    );
    assert!(decode.wait(limit).success(), "{}", decode.err_text());
    assert!(node.wait(limit).success(), "{}", node.err_text());
    let text = node.err_text();
    for reason in [
        "not an Arrow IPC stream",
        "without `larc.table` metadata",
        "does not take",
    ] {
        assert!(text.contains(reason), "{reason}: {text}");
    }
    assert!(
        text.contains("traversal good done") && text.contains("3 bad sample(s)"),
        "{text}"
    );
}

// ---- 4. truncated JPEGs ----

/// A real camera JPEG cut at points across its image data (a tenth to all but its last two
/// bytes) fails full verification in a folder and in a recording, naming the file or message
/// and saying it is truncated; `--skip-bad` skips exactly those frames.
#[test]
fn truncated_jpegs_fail_full_verification_at_every_cut_in_folders_and_recordings() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let messages = day_left(4);
    let jpeg = jpeg_of(&messages[0].1);
    let n = jpeg.len();
    let cuts = [n / 10, n / 4, n / 2, 3 * n / 4, 9 * n / 10, n - 2];
    let folder = d.join("cut");
    std::fs::create_dir(&folder).unwrap();
    std::fs::write(folder.join("0.jpg"), &jpeg).unwrap();
    for (i, c) in cuts.iter().enumerate() {
        std::fs::write(folder.join(format!("{}.jpg", i + 1)), &jpeg[..*c]).unwrap();
    }
    let err = fails_in(d, &["decode", "cut", "--out", "f.parquet"]);
    assert!(err.contains("1.jpg") && err.contains("truncated"), "{err}");
    let run = larc_in(d, ["decode", "cut", "--out", "f.parquet", "--skip-bad"]);
    let stderr = run.stderr();
    run.success();
    for i in 1..=cuts.len() {
        assert!(
            stderr
                .lines()
                .any(|l| l.contains(&format!("{i}.jpg")) && l.contains("truncated")),
            "cut {i}: {stderr}"
        );
    }
    let (_, frames) = read_frames(&d.join("f.parquet"));
    assert_eq!(frames.len(), 1);
    // In a recording.
    let mut msgs = Vec::new();
    for (i, c) in std::iter::once(n).chain(cuts).enumerate() {
        msgs.push((
            1_000 + i as u64,
            compressed(jpeg[..c].to_vec(), "jpeg", 1_000 + i as i64),
        ));
    }
    recording(&d.join("cut.mcap"), msgs);
    let run = larc_in(
        d,
        ["decode", "cut.mcap", "--out", "r.parquet", "--skip-bad"],
    );
    let stderr = run.stderr();
    run.success();
    assert_eq!(stderr.matches("truncated").count(), cuts.len(), "{stderr}");
    // `--verify header` reads sizes only, as documented.
    larc_in(
        d,
        [
            "decode",
            "cut.mcap",
            "--out",
            "h.parquet",
            "--verify",
            "header",
            "-q",
        ],
    )
    .success();
}

// ---- 5. folders ----

/// A folder with numbered names of several widths, a name that is not UTF-8, a hidden image,
/// an image format larc does not read, a non-image file and a sub-folder of images: the frames
/// are the JPEG/PNG files in the order of their numbers, and everything else that looks like
/// an image is named in a warning.
#[test]
fn every_image_file_of_a_folder_is_a_frame_or_named_in_a_warning() {
    use std::os::unix::ffi::OsStrExt;
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let f = d.join("imgs");
    std::fs::create_dir_all(f.join("sub")).unwrap();
    let jpg = encode(&textured(32, 24).into(), image::ImageFormat::Jpeg);
    let png = encode(&textured(32, 24).into(), image::ImageFormat::Png);
    for name in [
        "9.jpg",
        "010.jpg",
        "1.png",
        "100.JPG",
        "sub/0.jpg",
        ".hidden.jpg",
    ] {
        let data = if name.ends_with("png") { &png } else { &jpg };
        std::fs::write(f.join(name), data).unwrap();
    }
    std::fs::write(f.join(std::ffi::OsStr::from_bytes(b"50_caf\xe9.jpg")), &jpg).unwrap();
    std::fs::write(f.join("scan.tif"), b"II*\0").unwrap();
    std::fs::write(f.join("notes.txt"), b"not an image").unwrap();
    let run = larc_in(d, ["decode", "imgs", "--out", "f.parquet"]);
    let stderr = run.stderr();
    run.success();
    let (_, frames) = read_frames(&d.join("f.parquet"));
    let names: Vec<String> = frames
        .iter()
        .map(|f| {
            Path::new(&f.source)
                .file_name()
                .unwrap()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    assert_eq!(
        names,
        vec!["1.png", "9.jpg", "010.jpg", "50_caf\u{fffd}.jpg", "100.JPG"],
        "{stderr}"
    );
    for warned in [".hidden.jpg", "scan.tif", "sub"] {
        assert!(
            stderr
                .lines()
                .any(|l| l.starts_with("warning:") && l.contains(warned)),
            "{warned}: {stderr}"
        );
    }
    assert!(!stderr.contains("notes.txt"), "{stderr}");
}

// ---- 6. --out naming an input ----

/// Every command with `--out`, given one of its inputs as `--out` (the same path, a symbolic
/// link to it, a hard link to it): refused before anything is written, the input unchanged.
#[test]
fn an_out_naming_an_input_is_refused_by_every_command() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    small_tables(d);
    std::fs::copy(
        fixture("rtabmap_ros2_and_foxglove.mcap"),
        d.join("rec.mcap"),
    )
    .unwrap();
    let cases: Vec<(&str, Vec<&str>)> = vec![
        (
            "rec.mcap",
            vec![
                "decode",
                "rec.mcap",
                "--topic",
                "/camera/image/compressed",
                "--out",
            ],
        ),
        (
            "f.parquet",
            vec!["keypoints", "--frames", "f.parquet", "--out"],
        ),
        (
            "k.parquet",
            vec![
                "histograms",
                "--frames",
                "f.parquet",
                "--keypoints",
                "k.parquet",
                "--out",
            ],
        ),
        (
            "d.parquet",
            vec!["vocabulary", "train", "--descriptors", "d.parquet", "--out"],
        ),
        (
            "v.parquet",
            vec![
                "vocabulary",
                "assign",
                "--vocabulary",
                "v.parquet",
                "--descriptors",
                "d.parquet",
                "--out",
            ],
        ),
        ("w.parquet", vec!["index", "--words", "w.parquet", "--out"]),
        (
            "i.parquet",
            vec![
                "score",
                "--index",
                "i.parquet",
                "--words",
                "w.parquet",
                "--out",
            ],
        ),
        (
            "s.parquet",
            vec!["filter", "--scores", "s.parquet", "--out"],
        ),
        (
            "s.parquet",
            vec![
                "metrics",
                "--scores",
                "s.parquet",
                "--tolerance",
                "2",
                "--out",
            ],
        ),
    ];
    for (input, args) in cases {
        for how in ["same", "symlink", "hardlink"] {
            let out = match how {
                "same" => input.to_owned(),
                "symlink" => {
                    let l = format!("link_{input}");
                    std::os::unix::fs::symlink(d.join(input), d.join(&l)).unwrap();
                    l
                }
                _ => {
                    let l = format!("hard_{input}");
                    std::fs::hard_link(d.join(input), d.join(&l)).unwrap();
                    l
                }
            };
            let before = snapshot(d);
            let mut a = args.clone();
            a.push(&out);
            let err = fails_in(d, &a);
            assert!(err.contains("names an input"), "{how} {a:?}: {err}");
            assert_unchanged(d, &before, &format!("{how} {a:?}"));
            if how != "same" {
                std::fs::remove_file(d.join(&out)).unwrap();
            }
        }
    }
    // kidnap's --out folder holding an input under the name of one of its outputs, and a run
    // folder holding an input.
    std::fs::create_dir(d.join("kid")).unwrap();
    std::fs::copy(d.join("w.parquet"), d.join("kid/scores_A.parquet")).unwrap();
    let before = snapshot(d);
    let err = fails_in(
        d,
        &[
            "kidnap",
            "--a",
            "kid/scores_A.parquet",
            "--b",
            "w.parquet",
            "--out",
            "kid",
            "--location",
            "window:3",
        ],
    );
    assert!(err.contains("names an input"), "{err}");
    assert_unchanged(d, &before, "kidnap --out");
    let imgs = d.join("run_here");
    std::fs::create_dir(&imgs).unwrap();
    for i in 0..3 {
        std::fs::write(
            imgs.join(format!("{i}.jpg")),
            encode(&textured(64, 48).into(), image::ImageFormat::Jpeg),
        )
        .unwrap();
    }
    std::fs::write(
        d.join("p.toml"),
        "profile = \"thesis\"\n[inputs.a]\npath = \"run_here\"\n[roles]\nvocabulary = [\"a\"]\nreference = [\"a\"]\n",
    )
    .unwrap();
    let before = snapshot(&imgs);
    let err = fails_in(d, &["run", "p.toml", "--out", "run_here"]);
    assert!(err.contains("inside the run folder"), "{err}");
    assert_unchanged(&imgs, &before, "run --out INPUT");
}

// ---- 7. interrupts ----

/// `larc decode` interrupted by SIGINT, SIGTERM or SIGHUP while it writes leaves neither the
/// output nor its hidden temporary file; a temporary file left by a killed writer is removed
/// by the next command writing the same output.
#[test]
fn an_interrupted_command_leaves_no_temporary_file_and_stale_ones_are_removed() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let rec = fixture("gardens_point_day_left.mcap");
    for signal in ["INT", "TERM", "HUP"] {
        let mut child = Command::new(larc_bin())
            .current_dir(d)
            .args([
                "--threads",
                "1",
                "decode",
                rec.to_str().unwrap(),
                "--out",
                "f.parquet",
            ])
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(60);
        while !files_in(d).iter().any(|n| n.ends_with(".tmp")) {
            assert!(Instant::now() < deadline, "no temporary file appeared");
            assert!(child.try_wait().unwrap().is_none(), "decode ended too soon");
            std::thread::sleep(Duration::from_millis(10));
        }
        Command::new("kill")
            .args([&format!("-{signal}"), &child.id().to_string()])
            .status()
            .unwrap();
        let status = child.wait().unwrap();
        assert!(!status.success(), "{signal}");
        assert!(files_in(d).is_empty(), "{signal}: {:?}", files_in(d));
    }
    std::fs::write(d.join(".f.parquet.Ab12Cd.tmp"), b"half a table").unwrap();
    std::fs::write(d.join(".other.parquet.Ab12Cd.tmp"), b"someone else's").unwrap();
    larc_in(d, ["decode", "../../does-not-matter"]).failure();
    larc_in(
        d,
        [
            "decode",
            fixture("rtabmap_ros2_and_foxglove.mcap").to_str().unwrap(),
            "--topic",
            "/camera/image/compressed",
            "--end",
            "+2",
            "--out",
            "f.parquet",
            "-q",
        ],
    )
    .success();
    assert_eq!(files_in(d), vec![".other.parquet.Ab12Cd.tmp", "f.parquet"]);
}

// ---- 8. stamps and order ----

/// Header stamps that run backwards while log times run forward (a camera clock stepping
/// back): frames stay in log-time order and store times that follow that order, with a
/// warning naming the traversal; time windows then group them instead of failing with "frame
/// order must be time order".
#[test]
fn header_stamps_running_backwards_are_stored_in_frame_order() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let msgs = day_left(12);
    let stamps: [i64; 12] = [10, 11, 12, 13, 7, 8, 14, 15, 16, 2, 17, 18];
    let rebuilt: Vec<(u64, Vec<u8>)> = msgs
        .iter()
        .zip(stamps)
        .enumerate()
        .map(|(i, ((_, m), s))| {
            (
                1_000_000_000 * (i as u64 + 1),
                compressed(jpeg_of(m), "jpeg", s * 1_000_000_000),
            )
        })
        .collect();
    recording(&d.join("back.mcap"), rebuilt);
    let run = larc_in(d, ["decode", "back.mcap", "--out", "f.parquet"]);
    let stderr = run.stderr();
    run.success();
    assert!(
        stderr.contains("warning: traversal back") && stderr.contains("3 frame(s)"),
        "{stderr}"
    );
    let (_, frames) = read_frames(&d.join("f.parquet"));
    let times: Vec<i64> = frames
        .iter()
        .map(|f| f.timestamp_ns / 1_000_000_000)
        .collect();
    assert_eq!(times, vec![10, 11, 12, 13, 13, 13, 14, 15, 16, 16, 17, 18]);
    for args in [
        &[
            "keypoints",
            "--frames",
            "f.parquet",
            "--out",
            "k.parquet",
            "-q",
        ][..],
        &[
            "histograms",
            "--frames",
            "f.parquet",
            "--keypoints",
            "k.parquet",
            "--out",
            "d.parquet",
            "-q",
        ],
        &[
            "vocabulary",
            "train",
            "--descriptors",
            "d.parquet",
            "--out",
            "v.parquet",
            "--k",
            "3",
            "--depth",
            "2",
            "-q",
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
            "-q",
        ],
        &[
            "index",
            "--words",
            "w.parquet",
            "--frames",
            "f.parquet",
            "--location",
            "time:2",
            "--out",
            "i.parquet",
            "-q",
        ],
    ] {
        larc_in(d, args).success();
    }
}

// ---- 9. pipes ----

/// A valid recording given as a pipe (`<(cat rec.mcap)`) or a FIFO is refused as not
/// seekable, by decode and inspect, instead of "no image topics".
#[test]
fn a_recording_read_from_a_pipe_is_refused_as_not_seekable() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let rec = fixture("rtabmap_ros2_and_foxglove.mcap");
    for command in ["decode <(cat REC) --out f.parquet", "inspect <(cat REC)"] {
        let script = format!(
            "{} {}",
            larc_bin().display(),
            command.replace("REC", rec.to_str().unwrap())
        );
        let out = Command::new("bash")
            .current_dir(d)
            .args(["-c", &script])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{command}");
        assert!(
            err.contains("not a regular file") && err.contains("seekable"),
            "{command}: {err}"
        );
    }
    let fifo = d.join("fifo.mcap");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let err = fails_in(d, &["decode", "fifo.mcap", "--out", "f.parquet"]);
    assert!(
        err.contains("fifo.mcap") && err.contains("seekable"),
        "{err}"
    );
    assert!(!d.join("f.parquet").exists());
}

// ---- 10. smaller ones ----

/// Two channels on one topic (a recorder's second channel after a QoS change) are one topic:
/// listed once, and its messages numbered in file order without repeats.
#[test]
fn two_channels_on_one_topic_are_one_topic() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let path = d.join("two.mcap");
    let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    let mut w = mcap::WriteOptions::new().create(file).unwrap();
    let schema = w
        .add_schema(
            "sensor_msgs/msg/CompressedImage",
            "ros2msg",
            &compressed_image_schema(),
        )
        .unwrap();
    let mut qos = BTreeMap::new();
    let a = w.add_channel(schema, "/cam", "cdr", &qos).unwrap();
    qos.insert("offered_qos_profiles".to_owned(), "reliable".to_owned());
    let b = w.add_channel(schema, "/cam", "cdr", &qos).unwrap();
    for (i, (t, m)) in day_left(6).into_iter().enumerate() {
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: if i % 2 == 0 { a } else { b },
                sequence: i as u32,
                log_time: t,
                publish_time: t,
            },
            &m,
        )
        .unwrap();
    }
    w.finish().unwrap();
    larc_in(d, ["decode", "two.mcap", "--out", "f.parquet", "-q"]).success();
    let (_, frames) = read_frames(&d.join("f.parquet"));
    let idx: Vec<u64> = frames.iter().map(|f| f.message_index).collect();
    assert_eq!(idx, vec![0, 1, 2, 3, 4, 5]);
    // Listed once among several topics.
    let err = fails_in(
        d,
        &[
            "decode",
            "two.mcap",
            "--topic",
            "/nothing",
            "--out",
            "g.parquet",
        ],
    );
    assert_eq!(err.matches("/cam ").count(), 1, "{err}");
    assert!(err.contains("6 messages"), "{err}");
}

/// A CMYK JPEG (as print tools and PIL write them) decodes, to the same size, through every
/// stage that reads pixels, instead of the decoder library's "Unimplemented colorspace".
#[test]
fn a_cmyk_jpeg_decodes_through_every_stage() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let f = d.join("cmyk");
    std::fs::create_dir(&f).unwrap();
    let cmyk = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/cmyk.jpg");
    for i in 0..3 {
        std::fs::copy(&cmyk, f.join(format!("{i}.jpg"))).unwrap();
    }
    larc_in(d, ["decode", "cmyk", "--out", "f.parquet", "-q"]).success();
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
            "h.parquet",
            "-q",
        ],
    )
    .success();
}

/// `--traversal` joining parts of a split recording: parts given out of time order, or the
/// same part twice (by another path too), are refused naming the parts; in order they join.
#[test]
fn joined_recordings_must_follow_in_time_and_not_repeat() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let msgs = day_left(8);
    recording(&d.join("part1.mcap"), msgs[..4].to_vec());
    recording(&d.join("part2.mcap"), msgs[4..].to_vec());
    std::fs::hard_link(d.join("part1.mcap"), d.join("again.mcap")).unwrap();
    let join = |a: &str, b: &str| {
        larc_in(
            d,
            [
                "decode",
                a,
                b,
                "--traversal",
                "walk",
                "--out",
                "f.parquet",
                "-q",
            ],
        )
    };
    let err = join("part2.mcap", "part1.mcap").failure();
    assert!(
        err.contains("part1.mcap")
            && err.contains("earlier than the last frame of")
            && err.contains("part2.mcap"),
        "{err}"
    );
    let err = join("part1.mcap", "again.mcap").failure();
    assert!(err.contains("same file"), "{err}");
    join("part1.mcap", "part2.mcap").success();
    let (_, frames) = read_frames(&d.join("f.parquet"));
    assert_eq!(frames.len(), 8);
    assert!(
        frames
            .windows(2)
            .all(|w| w[0].timestamp_ns <= w[1].timestamp_ns)
    );
}

/// A `--start`/`--end` window with no message in it says so, with the recording's times,
/// instead of "no frame could be decoded".
#[test]
fn an_empty_time_window_is_named() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let rec = fixture("gardens_point_day_left.mcap");
    for window in [
        &["--start", "+1000"][..],
        &["--end", "5s"],
        &["--start", "+3", "--end", "+2"],
    ] {
        let mut args = vec!["decode", rec.to_str().unwrap(), "--out", "f.parquet"];
        args.extend_from_slice(window);
        let err = fails_in(tmp.path(), &args);
        assert!(
            err.contains("lies between --start and --end")
                && err.contains("gardens_point_day_left.mcap:"),
            "{window:?}: {err}"
        );
    }
}

/// Folder frame rates whose timestamps would not fit (or would coincide) are refused.
#[test]
fn folder_rates_that_overflow_timestamps_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    std::fs::create_dir(d.join("f")).unwrap();
    for i in 0..3 {
        std::fs::write(
            d.join(format!("f/{i}.jpg")),
            encode(&textured(32, 24).into(), image::ImageFormat::Jpeg),
        )
        .unwrap();
    }
    let err = fails_in(d, &["decode", "f", "--fps", "1e-300", "--out", "o.parquet"]);
    assert!(err.contains("beyond what a timestamp"), "{err}");
    let err = fails_in(d, &["decode", "f", "--fps", "1e12", "--out", "o.parquet"]);
    assert!(err.contains("1e9 frames per second"), "{err}");
    larc_in(
        d,
        ["decode", "f", "--fps", "1e-6", "--out", "o.parquet", "-q"],
    )
    .success();
}

/// Levels the words do not have (`--levels 99`) and word ids that are not nodes of the words'
/// vocabulary are refused, instead of scores that are all zero.
#[test]
fn levels_and_word_ids_the_vocabulary_lacks_are_refused() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    small_tables(d);
    let err = fails_in(
        d,
        &[
            "index",
            "--words",
            "w.parquet",
            "--levels",
            "99",
            "--out",
            "o.parquet",
        ],
    );
    assert!(err.contains("level 99") && err.contains("1..=2"), "{err}");
    for bad in [u32::MAX, 0] {
        rewrite(
            &d.join("w.parquet"),
            &d.join("x.parquet"),
            Table::Words,
            |b| {
                let rows = larc_schemas::words::from_batch(&b, "w").unwrap();
                let rows: Vec<_> = rows
                    .into_iter()
                    .enumerate()
                    .map(|(i, mut r)| {
                        if i == 3 {
                            r.path[0] = bad;
                        }
                        r
                    })
                    .collect();
                larc_schemas::words::to_batch(&rows).unwrap()
            },
        );
        for args in [
            &["index", "--words", "x.parquet", "--out", "o.parquet"][..],
            &[
                "score",
                "--index",
                "i.parquet",
                "--words",
                "x.parquet",
                "--out",
                "o.parquet",
            ],
        ] {
            let err = fails_in(d, args);
            assert!(
                err.contains("is not a node") && err.contains("x.parquet"),
                "{bad} {args:?}: {err}"
            );
        }
    }
}

/// Scores whose `location_frame` contradicts the catalogue: the filter refuses them as the
/// metrics do.
#[test]
fn filter_refuses_scores_that_contradict_their_catalogue() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    small_tables(d);
    rewrite(
        &d.join("s.parquet"),
        &d.join("x.parquet"),
        Table::Scores,
        |b| {
            let frames = b
                .column_by_name("location_frame")
                .unwrap()
                .as_any()
                .downcast_ref::<arrow_array::UInt32Array>()
                .unwrap()
                .iter()
                .map(|v| v.unwrap() + 1)
                .collect::<arrow_array::UInt32Array>();
            with_column(b, "location_frame", std::sync::Arc::new(frames))
        },
    );
    for args in [
        &["filter", "--scores", "x.parquet", "--out", "o.parquet"][..],
        &["metrics", "--scores", "x.parquet", "--tolerance", "2"],
    ] {
        let err = fails_in(d, args);
        assert!(err.contains("in the catalogue"), "{args:?}: {err}");
    }
    assert!(!d.join("o.parquet").exists());
}

/// A first `larc run` that is refused (a bad pipeline file, an input that is not there) or
/// fails (an input that does not decode) leaves no run folder and no lock; a rerun that fails
/// keeps the complete artifacts and leaves no lock.
#[test]
fn a_refused_or_failed_first_run_leaves_no_run_folder_and_no_lock() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    std::fs::create_dir(d.join("bad")).unwrap();
    std::fs::write(d.join("bad/0.jpg"), b"\xff\xd8\xff not really").unwrap();
    let roles = "[roles]\nvocabulary = [\"a\"]\nreference = [\"a\"]\n";
    for (name, text) in [
        (
            "unknown_key",
            format!(
                "profile = \"thesis\"\n[inputs.a]\npath = \"bad\"\n{roles}[keypoints]\nnope = 1\n"
            ),
        ),
        (
            "missing",
            format!("profile = \"thesis\"\n[inputs.a]\npath = \"nowhere\"\n{roles}"),
        ),
        (
            "undecodable",
            format!("profile = \"thesis\"\n[inputs.a]\npath = \"bad\"\n{roles}"),
        ),
    ] {
        std::fs::write(d.join("p.toml"), text).unwrap();
        let out = format!("run_{name}");
        fails_in(d, &["run", "p.toml", "--out", &out]);
        assert!(
            !d.join(&out).exists(),
            "{name}: {:?}",
            files_under(&d.join(&out))
        );
    }
    // A run folder with complete artifacts whose rerun fails: artifacts kept, no lock.
    let rec = fixture("rtabmap_ros2_and_foxglove.mcap");
    std::fs::write(
        d.join("p.toml"),
        format!(
            "profile = \"thesis\"\n[inputs.a]\npath = \"{}\"\ntopics = [\"/camera/image/compressed\"]\nend = \"+3\"\n{roles}",
            rec.display()
        ),
    )
    .unwrap();
    larc_in(d, ["run", "p.toml", "--out", "good", "-q"]).success();
    assert!(!d.join("good/.lock").exists());
    fails_in(
        d,
        &[
            "run",
            "p.toml",
            "--out",
            "good",
            "--set",
            "vocabulary.k=100000",
        ],
    );
    assert!(!d.join("good/.lock").exists());
    assert!(d.join("good/frames/a.parquet").is_file());
}
