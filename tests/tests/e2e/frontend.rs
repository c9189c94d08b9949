//! `larc keypoints`, `larc histograms` and `larc bench frontend` on every shared recording.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;

use larc_e2e::*;
use larc_schemas::{Table, descriptors, keypoints};

fn decode(input: &Path, out: &Path, extra: &[&str]) {
    let mut args: Vec<std::ffi::OsString> = vec![
        "decode".into(),
        input.into(),
        "--out".into(),
        out.into(),
        "-q".into(),
    ];
    args.extend(extra.iter().map(Into::into));
    larc(args).success();
}

#[test]
fn every_recording_gets_keypoints_and_descriptors_identical_for_one_and_two_threads() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let inputs: Vec<(std::path::PathBuf, Vec<&str>)> = vec![
        (fixture("gardens_point_day_left.mcap"), vec![]),
        (fixture("gardens_point_night_right.mcap"), vec![]),
        (fixture("rtabmap_raw_rgb8.mcap"), vec![]),
        (
            fixture("rtabmap_ros2_and_foxglove.mcap"),
            vec!["--topic", "/camera/foxglove"],
        ),
        (dataset("rtabmap_samples/sequence"), vec![]),
    ];
    for (n, (input, extra)) in inputs.iter().enumerate() {
        let frames = tmp.path().join(format!("frames{n}.parquet"));
        decode(input, &frames, extra);
        let (fprov, _) =
            larc_io::tables::read_rows(&frames, Table::Frames, |_, _| Ok(Vec::<()>::new()))
                .unwrap();
        let frame_count: u32 = fprov.traversals.values().sum();
        let mut tables = Vec::new();
        for threads in ["1", "2"] {
            let dir = tmp.path().join(format!("t{n}_{threads}"));
            std::fs::create_dir(&dir).unwrap();
            std::fs::copy(&frames, dir.join("frames.parquet")).unwrap();
            larc_in(
                &dir,
                [
                    "--threads",
                    threads,
                    "keypoints",
                    "--frames",
                    "frames.parquet",
                    "--out",
                    "kp.parquet",
                    "-q",
                ],
            )
            .success();
            larc_in(
                &dir,
                [
                    "--threads",
                    threads,
                    "histograms",
                    "--frames",
                    "frames.parquet",
                    "--keypoints",
                    "kp.parquet",
                    "--out",
                    "desc.parquet",
                    "-q",
                ],
            )
            .success();
            tables.push((dir.join("kp.parquet"), dir.join("desc.parquet")));
        }
        assert!(
            same_bytes(&tables[0].0, &tables[1].0),
            "{}: keypoints differ between 1 and 2 threads",
            input.display()
        );
        assert!(
            same_bytes(&tables[0].1, &tables[1].1),
            "{}: descriptors differ between 1 and 2 threads",
            input.display()
        );
        let (kprov, kps) =
            larc_io::tables::read_rows(&tables[0].0, Table::Keypoints, keypoints::from_batch)
                .unwrap();
        assert_eq!(
            kprov.traversals, fprov.traversals,
            "frame counts travel with the table"
        );
        assert!(kps.len() as u32 <= frame_count * 20);
        assert!(
            kps.len() as u32 >= frame_count * 15,
            "{}: only {} keypoints for {frame_count} frames",
            input.display(),
            kps.len()
        );
        let (_, descs) =
            larc_io::tables::read_rows(&tables[0].1, Table::Descriptors, descriptors::from_batch)
                .unwrap();
        assert_eq!(descs.len(), kps.len() * 3);
        let night = input.to_string_lossy().contains("night");
        for d in &descs {
            let sum: f32 = d.values.iter().sum();
            assert!((sum - 1.0).abs() < 1e-3, "histogram sums to {sum}");
            let len = match d.channel.as_str() {
                "colour" => 36,
                "edge" => 32,
                "texture" => 59,
                other => panic!("unexpected channel {other}"),
            };
            assert_eq!(d.values.len(), len);
            assert_eq!(
                d.grey,
                night,
                "{}: frame {} grey = {}",
                input.display(),
                d.frame_index,
                d.grey
            );
            if night && d.channel == "colour" {
                assert!(
                    d.values[..32].iter().all(|&v| v == 0.0),
                    "grey frames use only the grey bins"
                );
            }
        }
    }
}

#[test]
fn keypoints_draw_writes_one_picture_per_frame_and_bench_reports_json() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let frames = tmp.path().join("frames.parquet");
    decode(&dataset("rtabmap_samples/sequence"), &frames, &[]);
    let draw = tmp.path().join("draw");
    let kp = tmp.path().join("kp.parquet");
    larc([
        "keypoints".as_ref(),
        "--frames".as_ref(),
        frames.as_os_str(),
        "--out".as_ref(),
        kp.as_os_str(),
        "--keypoints".as_ref(),
        "5".as_ref(),
        "--draw".as_ref(),
        draw.as_os_str(),
    ])
    .success();
    let pngs = files_in(&draw);
    assert_eq!(pngs.len(), 84);
    let first = image::open(draw.join(&pngs[0])).unwrap().to_rgb8();
    assert_eq!(first.dimensions(), (512, 384));
    let red = first
        .pixels()
        .filter(|p| p[0] > 200 && p[1] < 60 && p[2] < 60)
        .count();
    assert!(red > 50, "circles are drawn in red ({red} red pixels)");
    let (_, kps) =
        larc_io::tables::read_rows(&kp, Table::Keypoints, keypoints::from_batch).unwrap();
    assert!(kps.len() <= 84 * 5);
    let json = larc([
        "bench",
        "frontend",
        "--frames",
        frames.to_str().unwrap(),
        "--limit",
        "4",
        "--repeats",
        "1",
        "--json",
    ])
    .success();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["frames"], 4);
    assert!(v["ms_per_frame"].as_f64().unwrap() > 0.0);
    assert!(v["fps_1_thread"].as_f64().unwrap() > 0.0);
}

#[test]
fn histograms_refuse_keypoints_of_other_frames() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let a = tmp.path().join("a.parquet");
    let b = tmp.path().join("b.parquet");
    decode(&dataset("rtabmap_samples/sequence"), &a, &[]);
    decode(&fixture("gardens_point_night_right.mcap"), &b, &[]);
    let kp = tmp.path().join("kp.parquet");
    larc([
        "keypoints".as_ref(),
        "--frames".as_ref(),
        b.as_os_str(),
        "--out".as_ref(),
        kp.as_os_str(),
        "-q".as_ref(),
    ])
    .success();
    let out = tmp.path().join("d.parquet");
    let err = larc([
        "histograms".as_ref(),
        "--frames".as_ref(),
        a.as_os_str(),
        "--keypoints".as_ref(),
        kp.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ])
    .failure();
    assert!(
        err.contains("kp.parquet") && err.contains("has no frame"),
        "{err}"
    );
    assert!(!out.exists());
    let err = larc([
        "histograms".as_ref(),
        "--frames".as_ref(),
        a.as_os_str(),
        "--keypoints".as_ref(),
        a.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ])
    .failure();
    assert!(
        err.contains("a.parquet") && err.contains("`keypoints` table"),
        "{err}"
    );
}
