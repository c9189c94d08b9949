//! `larc decode` and `larc inspect` on the shared recordings and on damaged copies of them.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;

use larc_e2e::*;
use larc_schemas::pixels::PixelFormat;

fn jpeg_files(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
        .collect();
    files.sort_by(|a, b| larc_decode::natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
    files
}

#[test]
fn gardens_point_recordings_decode_to_the_original_jpegs_with_their_stamps() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    for (name, folder, base_s) in [
        ("gardens_point_day_left.mcap", "day_left", 1_700_000_000i64),
        ("gardens_point_day_right.mcap", "day_right", 1_710_000_000),
        (
            "gardens_point_night_right.mcap",
            "night_right",
            1_720_000_000,
        ),
    ] {
        let out = tmp.path().join(format!("{folder}.parquet"));
        larc([
            "decode".as_ref(),
            fixture(name).as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
            "-q".as_ref(),
        ])
        .success();
        let (prov, frames) = read_frames(&out);
        let jpegs = jpeg_files(&dataset(&format!("gardens_point_walking/{folder}")));
        assert_eq!(frames.len(), 200);
        assert_eq!(jpegs.len(), 200);
        let traversal = name.trim_end_matches(".mcap");
        assert_eq!(prov.traversals.get(traversal), Some(&200));
        assert_eq!(prov.stage, "decode");
        assert_eq!(
            prov.inputs[0].hash,
            larc_io::tables::hash_file(&fixture(name)).unwrap(),
            "the recording's identity is its content hash"
        );
        for (i, (f, jpeg)) in frames.iter().zip(&jpegs).enumerate() {
            assert_eq!(f.frame_index as usize, i);
            assert_eq!(f.message_index as usize, i);
            assert_eq!(f.traversal, traversal);
            assert_eq!(f.topic.as_deref(), Some("/camera/image/compressed"));
            assert_eq!(f.format, PixelFormat::Jpeg);
            assert_eq!(
                f.timestamp_ns,
                base_s * 1_000_000_000 + i as i64 * 200_000_000,
                "frame {i}"
            );
            assert_eq!(
                f.data,
                std::fs::read(jpeg).unwrap(),
                "frame {i} differs from {}",
                jpeg.display()
            );
            let (w, h) = if folder == "night_right" {
                (640, 360)
            } else {
                (960, 540)
            };
            assert_eq!((f.width, f.height), (w, h));
        }
    }
}

#[test]
fn image_folders_decode_the_same_frames_as_their_recordings() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let from_folder = tmp.path().join("folder.parquet");
    larc([
        "decode".as_ref(),
        dataset("gardens_point_walking/day_right").as_os_str(),
        "--out".as_ref(),
        from_folder.as_os_str(),
    ])
    .success();
    let from_mcap = tmp.path().join("mcap.parquet");
    larc([
        "decode".as_ref(),
        fixture("gardens_point_day_right.mcap").as_os_str(),
        "--out".as_ref(),
        from_mcap.as_os_str(),
    ])
    .success();
    let (_, a) = read_frames(&from_folder);
    let (_, b) = read_frames(&from_mcap);
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(
            (x.frame_index, x.width, x.height, x.format),
            (y.frame_index, y.width, y.height, y.format)
        );
        assert_eq!(x.data, y.data);
        assert_eq!(x.traversal, "day_right");
        assert_eq!(x.topic, None);
    }
    // A folder of folders is one traversal per sub-folder, numbers sorted naturally.
    let all = tmp.path().join("all.parquet");
    larc([
        "decode".as_ref(),
        dataset("gardens_point_walking").as_os_str(),
        "--out".as_ref(),
        all.as_os_str(),
    ])
    .success();
    let (prov, frames) = read_frames(&all);
    assert_eq!(
        prov.traversals.keys().collect::<Vec<_>>(),
        vec!["day_left", "day_right", "night_right"]
    );
    assert_eq!(frames.len(), 600);
    let seq = tmp.path().join("seq.parquet");
    larc([
        "decode".as_ref(),
        dataset("rtabmap_samples/sequence").as_os_str(),
        "--out".as_ref(),
        seq.as_os_str(),
    ])
    .success();
    let (_, frames) = read_frames(&seq);
    let expected: Vec<String> = (1..=84).map(|i| format!("{i}.jpg")).collect();
    let got: Vec<String> = frames
        .iter()
        .map(|f| {
            Path::new(&f.source)
                .file_name()
                .unwrap()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    assert_eq!(got, expected, "2.jpg must come before 10.jpg");
}

#[test]
fn raw_rgb8_and_foxglove_channels_decode_to_the_right_size_and_pixels() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let raw = tmp.path().join("raw.parquet");
    larc([
        "decode".as_ref(),
        fixture("rtabmap_raw_rgb8.mcap").as_os_str(),
        "--out".as_ref(),
        raw.as_os_str(),
    ])
    .success();
    let (_, frames) = read_frames(&raw);
    assert_eq!(frames.len(), 84);
    let jpegs = jpeg_files(&dataset("rtabmap_samples/sequence"));
    for (i, f) in frames.iter().enumerate() {
        assert_eq!((f.width, f.height, f.format), (256, 192, PixelFormat::Rgb8));
        assert_eq!(f.data.len(), 256 * 192 * 3);
        assert_eq!(
            f.timestamp_ns,
            1_700_000_000_000_000_000 + i as i64 * 500_000_000
        );
        if i % 20 == 0 {
            // The raw pixels were resized from the JPEG by another program: compare with our
            // own resize of the same JPEG; they must agree closely, and differ from other frames.
            let jpeg = image::open(&jpegs[i]).unwrap().to_rgb8();
            let small =
                image::imageops::resize(&jpeg, 256, 192, image::imageops::FilterType::Triangle);
            let diff = |a: &[u8], b: &[u8]| {
                a.iter()
                    .zip(b)
                    .map(|(x, y)| (*x as f64 - *y as f64).abs())
                    .sum::<f64>()
                    / a.len() as f64
            };
            let same = diff(&f.data, small.as_raw());
            assert!(
                same < 6.0,
                "frame {i}: mean difference {same} to the resized JPEG"
            );
            let other = image::open(&jpegs[(i + 40) % 84]).unwrap().to_rgb8();
            let other =
                image::imageops::resize(&other, 256, 192, image::imageops::FilterType::Triangle);
            assert!(
                diff(&f.data, other.as_raw()) > 2.0 * same,
                "frame {i} is not distinct from frame {}",
                (i + 40) % 84
            );
        }
    }
    let fox = tmp.path().join("fox.parquet");
    larc([
        "decode".as_ref(),
        fixture("rtabmap_ros2_and_foxglove.mcap").as_os_str(),
        "--topic".as_ref(),
        "/camera/foxglove".as_ref(),
        "--out".as_ref(),
        fox.as_os_str(),
    ])
    .success();
    let (_, frames) = read_frames(&fox);
    assert_eq!(frames.len(), 84);
    for (i, f) in frames.iter().enumerate() {
        assert_eq!((f.width, f.height, f.format), (512, 384, PixelFormat::Jpeg));
        assert_eq!(
            f.data,
            std::fs::read(&jpegs[i]).unwrap(),
            "foxglove frame {i}"
        );
        assert_eq!(
            f.timestamp_ns,
            1_700_000_000_000_000_000 + i as i64 * 500_000_000
        );
    }
}

#[test]
fn several_image_topics_are_listed_and_a_missing_topic_is_named() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("f.parquet");
    let err = larc([
        "decode".as_ref(),
        fixture("rtabmap_ros2_and_foxglove.mcap").as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ])
    .failure();
    assert!(
        err.contains("several image topics")
            && err.contains("/camera/foxglove")
            && err.contains("/camera/image/compressed"),
        "{err}"
    );
    let err = larc([
        "decode".as_ref(),
        fixture("rtabmap_ros2_and_foxglove.mcap").as_os_str(),
        "--topic".as_ref(),
        "/camera/depth".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
    ])
    .failure();
    assert!(
        err.contains("topic `/camera/depth` does not exist"),
        "{err}"
    );
    assert!(files_in(tmp.path()).is_empty());
}

#[test]
fn time_range_selects_frames_and_counts_from_zero() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("f.parquet");
    larc([
        "decode".as_ref(),
        fixture("gardens_point_day_left.mcap").as_os_str(),
        "--start".as_ref(),
        "+2".as_ref(),
        "--end".as_ref(),
        "1700000003.8s".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
    ])
    .success();
    let (_, frames) = read_frames(&out);
    // 0.2 s per frame: +2 s is message 10, 3.8 s is message 19 (inclusive).
    assert_eq!(
        frames.iter().map(|f| f.message_index).collect::<Vec<_>>(),
        (10..=19).collect::<Vec<_>>()
    );
    assert_eq!(
        frames.iter().map(|f| f.frame_index).collect::<Vec<_>>(),
        (0..10).collect::<Vec<_>>()
    );
}

#[test]
fn inspect_describes_recordings_and_tables() {
    require!();
    let v: serde_json::Value = serde_json::from_str(
        &larc([
            "inspect".as_ref(),
            fixture("rtabmap_ros2_and_foxglove.mcap").as_os_str(),
            "--json".as_ref(),
        ])
        .success(),
    )
    .unwrap();
    let m = &v["mcap"];
    assert_eq!(m["messages"], 168);
    assert_eq!(m["chunks"]["lz4"], 2);
    let topics: Vec<&str> = m["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["topic"].as_str().unwrap())
        .collect();
    assert_eq!(topics, vec!["/camera/foxglove", "/camera/image/compressed"]);
    assert_eq!(m["channels"][0]["schema"], "foxglove.CompressedImage");
    assert_eq!(m["start_ns"], 1_700_000_000_000_000_000u64);
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("f.parquet");
    larc([
        "decode".as_ref(),
        fixture("rtabmap_raw_rgb8.mcap").as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ])
    .success();
    let text = larc(["inspect".as_ref(), out.as_os_str()]).success();
    assert!(
        text.contains("larc `frames` table, schema version 1, 84 rows"),
        "{text}"
    );
    assert!(text.contains("schema valid: true"), "{text}");
    let folder = larc(["inspect".as_ref(), tmp.path().as_os_str()]).success();
    assert!(
        folder.contains("f.parquet") && folder.contains("84 rows"),
        "{folder}"
    );
}

// ---- bad input: each case a damaged copy; a clear error, non-zero exit, nothing written ----

fn decode_damaged(input: &Path, extra: &[&str]) -> (Run, tempfile::TempDir) {
    let out_dir = tempfile::tempdir().unwrap();
    let out = out_dir.path().join("frames.parquet");
    let mut args: Vec<std::ffi::OsString> =
        vec!["decode".into(), input.into(), "--out".into(), out.into()];
    args.extend(extra.iter().map(|s| s.into()));
    (larc(args), out_dir)
}

fn assert_nothing_written(dir: &tempfile::TempDir) {
    assert!(
        files_in(dir.path()).is_empty(),
        "left behind: {:?}",
        files_in(dir.path())
    );
}

#[test]
fn a_truncated_recording_is_reported_and_skip_bad_keeps_the_complete_chunks() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(fixture("gardens_point_day_left.mcap")).unwrap();
    let cut = tmp.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let (run, out) = decode_damaged(&cut, &[]);
    let err = run.failure();
    assert!(
        err.contains("cut.mcap") && err.contains("truncated"),
        "{err}"
    );
    assert_nothing_written(&out);
    let (run, out) = decode_damaged(&cut, &["--skip-bad"]);
    run.success();
    let (_, frames) = read_frames(&out.path().join("frames.parquet"));
    assert!(
        frames.len() > 50 && frames.len() < 200,
        "{} frames",
        frames.len()
    );
    assert!(
        run.stderr().contains("skipped") && run.stderr().contains("truncated"),
        "{}",
        run.stderr()
    );
    // What was kept is exactly the first frames, intact.
    let jpegs = jpeg_files(&dataset("gardens_point_walking/day_left"));
    for f in &frames {
        assert_eq!(
            f.data,
            std::fs::read(&jpegs[f.frame_index as usize]).unwrap()
        );
    }
}

#[test]
fn a_chunk_with_a_bad_crc_is_named_and_skip_bad_loses_only_that_chunk() {
    require!();
    // The rosbags writer leaves chunk CRCs at 0 (unchecked); the foxglove-sdk recording has them.
    let tmp = tempfile::tempdir().unwrap();
    let path = fixture("rtabmap_ros2_and_foxglove.mcap");
    let topic = "/camera/image/compressed";
    let original = std::fs::read(&path).unwrap();
    let mut bytes = original.clone();
    let summary = mcap::Summary::read(&original).unwrap().unwrap();
    let chunk = &summary.chunk_indexes[1];
    let times_in_chunk: Vec<u64> = summary
        .read_message_indexes(&original, chunk)
        .unwrap()
        .into_iter()
        .filter(|(c, _)| c.topic == topic)
        .flat_map(|(_, entries)| entries.into_iter().map(|e| e.log_time))
        .collect();
    let flip = (chunk.chunk_start_offset + chunk.chunk_length - 100) as usize;
    bytes[flip] ^= 0x55;
    let bad = tmp.path().join("bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let (run, out) = decode_damaged(&bad, &["--topic", topic]);
    let err = run.failure();
    assert!(
        err.contains("bad.mcap") && err.contains("chunk 1") && err.contains("damaged"),
        "{err}"
    );
    assert_nothing_written(&out);
    let (run, out) = decode_damaged(&bad, &["--topic", topic, "--skip-bad"]);
    run.success();
    let (prov, frames) = read_frames(&out.path().join("frames.parquet"));
    let in_chunk: Vec<u64> = read_messages(&path, topic)
        .iter()
        .enumerate()
        .filter(|(_, m)| times_in_chunk.contains(&m.log_time))
        .map(|(i, _)| i as u64)
        .collect();
    assert!(!in_chunk.is_empty() && in_chunk.len() < 84);
    assert_eq!(frames.len(), 84 - in_chunk.len());
    assert!(frames.iter().all(|f| !in_chunk.contains(&f.message_index)));
    let skipped = prov
        .extra
        .get("skipped")
        .expect("skipped recorded in the table");
    assert!(skipped.contains("chunk 1"), "{skipped}");
    assert!(
        run.stderr().contains("skipped: ") && run.stderr().contains("chunk 1"),
        "{}",
        run.stderr()
    );
}

fn day_left_messages() -> Vec<TestMessage> {
    read_messages(
        &fixture("gardens_point_day_left.mcap"),
        "/camera/image/compressed",
    )
    .into_iter()
    .take(12)
    .collect()
}

#[test]
fn an_unknown_schema_is_not_an_image_topic_and_a_malformed_one_is_named() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let unknown = tmp.path().join("unknown.mcap");
    write_mcap(
        &unknown,
        ("my_msgs/msg/Blob", "ros2msg", b"uint8[] data"),
        "cdr",
        "/camera",
        &day_left_messages(),
        Some(mcap::Compression::Zstd),
    );
    let (run, out) = decode_damaged(&unknown, &[]);
    let err = run.failure();
    assert!(
        err.contains("unknown.mcap: no image topics")
            && err.contains("sensor_msgs/msg/CompressedImage"),
        "{err}"
    );
    assert_nothing_written(&out);
    let malformed = tmp.path().join("malformed.mcap");
    write_mcap(
        &malformed,
        (
            "sensor_msgs/msg/CompressedImage",
            "ros2msg",
            b"string format\nuint8[] data\n",
        ),
        "cdr",
        "/camera",
        &day_left_messages(),
        None,
    );
    let (run, out) = decode_damaged(&malformed, &[]);
    let err = run.failure();
    assert!(
        err.contains("malformed.mcap")
            && err.contains("/camera")
            && err.contains("malformed")
            && err.contains("expected [std_msgs/Header header"),
        "{err}"
    );
    assert_nothing_written(&out);
    let wrong_encoding = tmp.path().join("json.mcap");
    write_mcap(
        &wrong_encoding,
        (
            "sensor_msgs/msg/CompressedImage",
            "ros2msg",
            &compressed_image_schema(),
        ),
        "json",
        "/camera",
        &day_left_messages(),
        None,
    );
    let err = decode_damaged(&wrong_encoding, &[]).0.failure();
    assert!(
        err.contains("messages `json`") && err.contains("supported"),
        "{err}"
    );
}

#[test]
fn cdr_that_does_not_parse_and_a_jpeg_that_does_not_decode_are_named_by_message() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let mut messages = day_left_messages();
    messages[3].data.truncate(20);
    // A CompressedImage whose data starts like a JPEG but is nothing else.
    let good = &messages[7].data;
    let mut bad_jpeg = good.clone();
    let start = good
        .windows(3)
        .position(|w| w == [0xff, 0xd8, 0xff])
        .unwrap();
    for b in &mut bad_jpeg[start + 3..] {
        *b = 0;
    }
    messages[7].data = bad_jpeg;
    let path = tmp.path().join("broken.mcap");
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
        Some(mcap::Compression::Lz4),
    );
    let (run, out) = decode_damaged(&path, &[]);
    let err = run.failure();
    assert!(
        err.contains("broken.mcap, topic /camera/image/compressed, message 3")
            && err.contains("does not parse"),
        "{err}"
    );
    assert!(err.contains("--skip-bad"), "{err}");
    assert_nothing_written(&out);
    let (run, out) = decode_damaged(&path, &["--skip-bad"]);
    run.success();
    let stderr = run.stderr();
    assert!(
        stderr.contains("message 3:") && stderr.contains("message 7:") && stderr.contains("JPEG"),
        "{stderr}"
    );
    let (prov, frames) = read_frames(&out.path().join("frames.parquet"));
    let kept: Vec<u32> = frames.iter().map(|f| f.frame_index).collect();
    assert_eq!(
        kept,
        vec![0, 1, 2, 4, 5, 6, 8, 9, 10, 11],
        "skipped frames keep their slot"
    );
    assert_eq!(prov.traversals.get("broken"), Some(&12));
    let skipped: serde_json::Value = serde_json::from_str(&prov.extra["skipped"]).unwrap();
    let idx: Vec<u64> = skipped
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["message_index"].as_u64().unwrap())
        .collect();
    assert_eq!(idx, vec![3, 7]);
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
struct RosImage {
    header: Header,
    height: u32,
    width: u32,
    encoding: String,
    is_bigendian: u8,
    step: u32,
    #[serde(with = "serde_bytes")]
    data: Vec<u8>,
}

fn raw_message(
    width: u32,
    height: u32,
    encoding: &str,
    step: u32,
    data: Vec<u8>,
    i: u32,
) -> TestMessage {
    let m = RosImage {
        header: Header {
            stamp: Time {
                sec: 100,
                nanosec: i,
            },
            frame_id: "camera".into(),
        },
        height,
        width,
        encoding: encoding.into(),
        is_bigendian: 0,
        step,
        data,
    };
    TestMessage {
        log_time: 100_000_000_000 + u64::from(i),
        data: cdr::serialize::<_, _, cdr::CdrLe>(&m, cdr::Infinite).unwrap(),
    }
}

#[test]
fn raw_encodings_decode_and_zero_sized_images_are_rejected() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let schema = {
        let bytes = std::fs::read(fixture("rtabmap_raw_rgb8.mcap")).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        summary.schemas.values().next().unwrap().data.to_vec()
    };
    // bgr8 with row padding, mono8, mono16, rgba8: all become the same picture.
    let (w, h) = (3u32, 2u32);
    let rgb: Vec<[u8; 3]> = (0..w * h)
        .map(|i| [(i * 40) as u8, (i * 20 + 5) as u8, 200 - (i * 30) as u8])
        .collect();
    let mut bgr = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let p = rgb[(y * w + x) as usize];
            bgr.extend_from_slice(&[p[2], p[1], p[0]]);
        }
        bgr.extend_from_slice(&[9, 9]); // padding
    }
    let rgba: Vec<u8> = rgb.iter().flat_map(|p| [p[0], p[1], p[2], 255]).collect();
    let messages = vec![
        raw_message(w, h, "bgr8", w * 3 + 2, bgr, 0),
        raw_message(w, h, "rgba8", w * 4, rgba, 1),
        raw_message(
            w,
            h,
            "mono16",
            w * 2,
            (0..w * h)
                .flat_map(|i| ((i * 1000) as u16).to_le_bytes())
                .collect(),
            2,
        ),
    ];
    let path = tmp.path().join("raw.mcap");
    write_mcap(
        &path,
        ("sensor_msgs/msg/Image", "ros2msg", &schema),
        "cdr",
        "/cam/raw",
        &messages,
        Some(mcap::Compression::Zstd),
    );
    let out = tmp.path().join("raw.parquet");
    larc([
        "decode".as_ref(),
        path.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ])
    .success();
    let (_, frames) = read_frames(&out);
    assert_eq!(frames.len(), 3);
    let expected: Vec<u8> = rgb.iter().flatten().copied().collect();
    for f in &frames[..2] {
        let px = larc_schemas::pixels::decode_rgb(f.format, f.width, f.height, &f.data).unwrap();
        assert_eq!(px.pixels, expected, "{:?}", f.format);
    }
    assert_eq!(frames[2].format, PixelFormat::Mono16);
    assert_eq!(frames[2].timestamp_ns, 100_000_000_002);
    let zero = tmp.path().join("zero.mcap");
    write_mcap(
        &zero,
        ("sensor_msgs/msg/Image", "ros2msg", &schema),
        "cdr",
        "/cam/raw",
        &[raw_message(0, 0, "rgb8", 0, vec![], 0)],
        None,
    );
    let (run, out) = decode_damaged(&zero, &[]);
    let err = run.failure();
    assert!(
        err.contains("zero.mcap, topic /cam/raw, message 0") && err.contains("zero-sized"),
        "{err}"
    );
    assert_nothing_written(&out);
}

#[test]
fn empty_folders_and_non_recordings_are_rejected() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    std::fs::write(empty.join("notes.txt"), "no images here").unwrap();
    let (run, out) = decode_damaged(&empty, &[]);
    let err = run.failure();
    assert!(
        err.contains("empty") && err.contains("no JPEG or PNG images"),
        "{err}"
    );
    assert_nothing_written(&out);
    let text = tmp.path().join("bag.mcap");
    std::fs::write(&text, "hello").unwrap();
    let err = decode_damaged(&text, &[]).0.failure();
    assert!(err.contains("bag.mcap: not an MCAP file"), "{err}");
    let jpeg_folder = tmp.path().join("imgs");
    std::fs::create_dir(&jpeg_folder).unwrap();
    std::fs::copy(
        dataset("rtabmap_samples/sequence/1.jpg"),
        jpeg_folder.join("1.jpg"),
    )
    .unwrap();
    std::fs::write(jpeg_folder.join("2.jpg"), b"\xff\xd8\xff\x00garbage").unwrap();
    let (run, out) = decode_damaged(&jpeg_folder, &[]);
    let err = run.failure();
    assert!(err.contains("2.jpg") && err.contains("JPEG"), "{err}");
    assert_nothing_written(&out);
}

#[test]
fn a_table_with_a_wrong_column_is_rejected_with_file_column_expected_and_found() {
    require!();
    use arrow_array::{ArrayRef, RecordBatch, StringArray};
    use std::sync::Arc;
    let tmp = tempfile::tempdir().unwrap();
    let good = tmp.path().join("good.parquet");
    larc([
        "decode".as_ref(),
        dataset("rtabmap_samples/sequence").as_os_str(),
        "--out".as_ref(),
        good.as_os_str(),
    ])
    .success();
    let (_, frames) = read_frames(&good);
    let batch = larc_schemas::frames::to_batch(&frames[..3]).unwrap();
    // Replace frame_index by a string column, as another tool might write it.
    let mut fields: Vec<arrow_schema::Field> = batch
        .schema()
        .fields()
        .iter()
        .map(|f| f.as_ref().clone())
        .collect();
    fields[1] = arrow_schema::Field::new("frame_index", arrow_schema::DataType::Utf8, false);
    let mut columns: Vec<ArrayRef> = batch.columns().to_vec();
    columns[1] = Arc::new(StringArray::from(vec!["0", "1", "2"]));
    let bad_batch =
        RecordBatch::try_new(Arc::new(arrow_schema::Schema::new(fields)), columns).unwrap();
    let bad = tmp.path().join("bad.parquet");
    let mut w = parquet::arrow::ArrowWriter::try_new(
        std::fs::File::create(&bad).unwrap(),
        bad_batch.schema(),
        None,
    )
    .unwrap();
    w.write(&bad_batch).unwrap();
    w.close().unwrap();
    let err = larc_io::tables::TableReader::open(&bad, larc_schemas::Table::Frames)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("bad.parquet")
            && err.contains("`frame_index`")
            && err.contains("Utf8")
            && err.contains("expected UInt32"),
        "{err}"
    );
    let text = larc(["inspect".as_ref(), good.as_os_str()]).success();
    assert!(text.contains("schema valid: true"));
}
