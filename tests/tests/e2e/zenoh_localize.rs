//! Live localisation over real Zenoh on loopback: `larc localize` against a `day_left` map, fed
//! Gardens Point `day_right` frames as a ROS 2 robot publishes them (`larc replay`, rmw_zenoh
//! keys, CDR payloads) or as `larc node decode` publishes them (Arrow frames). One estimate per
//! frame, and the estimates are the offline filter's route run, frame for frame.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::time::Duration;

use crate::zenoh_common::*;
use larc_e2e::*;
use larc_schemas::Table;
use larc_schemas::posteriors::{PosteriorRow, RunKind};

const LIMIT: Duration = Duration::from_secs(150);

/// The offline route run of `day_right`, by frame.
fn offline_route(run: &Path) -> Vec<PosteriorRow> {
    let (_, rows) = larc_io::tables::read_rows(
        &run.join("posteriors/day_right.parquet"),
        Table::Posteriors,
        larc_schemas::posteriors::from_batch,
    )
    .unwrap();
    let mut route: Vec<PosteriorRow> = rows
        .into_iter()
        .filter(|r| r.run == RunKind::Route)
        .collect();
    route.sort_by_key(|r| r.query);
    assert_eq!(route.len(), 200);
    route
}

/// Recall@1 within ±2 frames of frame-aligned ground truth.
fn accuracy(argmax_frames: &[u32]) -> f64 {
    let ok = argmax_frames
        .iter()
        .enumerate()
        .filter(|(i, f)| (i64::from(**f) - *i as i64).abs() <= 2)
        .count();
    ok as f64 / argmax_frames.len() as f64
}

/// The JSON messages of a recording.
fn json_messages(path: &Path) -> Vec<serde_json::Value> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| serde_json::from_slice(&m.unwrap().data).unwrap())
        .collect()
}

#[test]
fn ros2_camera_frames_give_the_offline_route_run_frame_for_frame() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let pipeline = write_pipeline(dir, None);
    local_run(dir, &pipeline, "map");
    let offline = offline_route(&dir.join("map"));
    let ep = endpoint();
    let mut loc = Proc::start(
        "localize",
        dir,
        &[
            "localize", "--map", "map", "--topic", "0/**", "--count", "200", "--print", "--listen",
            &ep,
        ],
    );
    loc.wait_for(1, |l| l.contains("subscribed"), LIMIT);
    let mut rec = Proc::start(
        "record",
        dir,
        &[
            "record",
            "--key",
            "larc/localize/estimate",
            "--out",
            "estimates.mcap",
            "--count",
            "200",
            "--connect",
            &ep,
        ],
    );
    rec.wait_for(1, |l| l.starts_with("record: subscribed"), LIMIT);
    let input = fixture("gardens_point_day_right.mcap");
    let mut replay = Proc::start(
        "replay",
        dir,
        &[
            "replay".as_ref(),
            input.as_os_str(),
            "--as".as_ref(),
            "rmw_zenoh".as_ref(),
            "--rate".as_ref(),
            "0".as_ref(),
            "--connect".as_ref(),
            ep.as_ref(),
        ],
    );
    replay.success(LIMIT);
    loc.success(LIMIT);
    rec.success(LIMIT);
    let printed: Vec<serde_json::Value> = loc
        .out_lines()
        .iter()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let published = json_messages(&dir.join("estimates.mcap"));
    // Estimates are published as JSON samples with the JSON encoding, so that generic Zenoh
    // tools decode them without knowing larc.
    let bytes = std::fs::read(dir.join("estimates.mcap")).unwrap();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert_eq!(
            m.channel.metadata.get("zenoh.encoding").map(String::as_str),
            Some("application/json")
        );
    }
    assert_eq!(printed.len(), 200, "one estimate per frame");
    assert_eq!(published, printed, "what is published is what is printed");
    for (i, (e, o)) in printed.iter().zip(&offline).enumerate() {
        assert_eq!(e["seq"], i as u64);
        assert_eq!(e["location"], o.argmax, "frame {i}");
        assert_eq!(e["reference_frame"], o.argmax_frame, "frame {i}");
        assert!(
            (e["probability"].as_f64().unwrap() - o.probability).abs() < 1e-12,
            "frame {i}"
        );
        assert!(
            (e["entropy"].as_f64().unwrap() - o.entropy).abs() < 1e-9,
            "frame {i}"
        );
        assert_eq!(e["top"].as_array().unwrap().len(), o.top_locations.len());
        // The frame's own stamp, the map frame's stamp and the latency stamps.
        assert!(e["timestamp_ns"].as_i64().unwrap() >= 1_710_000_000_000_000_000);
        assert!(e["reference_timestamp_ns"].as_i64().unwrap() >= 1_700_000_000_000_000_000);
        assert!(e["publish_ns"].as_i64() >= e["receive_ns"].as_i64());
        assert!(e["processing_ns"].as_u64().unwrap() > 0);
        assert_eq!(e["reference_traversal"], "day_left");
    }
    let live: Vec<u32> = printed
        .iter()
        .map(|e| e["reference_frame"].as_u64().unwrap() as u32)
        .collect();
    let off: Vec<u32> = offline.iter().map(|r| r.argmax_frame).collect();
    assert_eq!(accuracy(&live), accuracy(&off));
    assert!(
        accuracy(&live) > 0.8,
        "LA-RC day_right: {}",
        accuracy(&live)
    );
}

#[test]
fn larc_frames_in_arrow_estimates_out() {
    require!();
    arrow_estimates_are_the_offline_route_run("thesis", "");
}

/// A map run with the robust profile: the live path describes each frame with both
/// whole-image channels and gives the offline route run too.
#[test]
fn a_robust_map_localises_live_as_offline() {
    require!();
    arrow_estimates_are_the_offline_route_run("robust", "");
}

/// A robust map compared with a shortlist (10 candidates a frame, the frames before them, a
/// sample of 16): live frames take the same route candidates as the route run's queries.
#[test]
fn a_shortlisted_map_localises_live_as_offline() {
    require!();
    arrow_estimates_are_the_offline_route_run(
        "robust",
        "[global.shortlist]\ncandidates = 10\nsample = 16\n",
    );
}

/// A map run with the fused profile (the default): the live path describes each frame with
/// the whole-image channels and its visual words, fuses them with the map's exponents and
/// gives the offline route run too.
#[test]
fn a_fused_map_localises_live_as_offline() {
    require!();
    arrow_estimates_are_the_offline_route_run("fused", "");
}

/// `extra`: TOML appended to the map run's pipeline.
fn arrow_estimates_are_the_offline_route_run(profile: &str, extra: &str) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let pipeline = write_pipeline_with_profile(dir, None, profile);
    let text = std::fs::read_to_string(&pipeline).unwrap();
    std::fs::write(&pipeline, format!("{text}{extra}")).unwrap();
    local_run(dir, &pipeline, "map");
    if !extra.is_empty() {
        // The shortlist acted: not every query was compared with every location.
        let scores = larc_io::tables::read_rows(
            &dir.join("map/scores/day_right.parquet"),
            Table::Scores,
            larc_schemas::scores::from_batch,
        )
        .unwrap()
        .1;
        assert!(scores.len() < 200 * 200, "{} rows", scores.len());
    }
    let offline = offline_route(&dir.join("map"));
    let ep = endpoint();
    let mut router = Proc::start(
        "router",
        dir,
        &["router", "--listen", &ep, "--duration", "150"],
    );
    router.wait_for(1, |l| l.starts_with("router "), LIMIT);
    let mut loc = Proc::start(
        "localize",
        dir,
        &[
            "localize",
            "--map",
            "map",
            "--topic",
            "larc/live/frames/**",
            "--publish",
            "robot/where",
            "--format",
            "arrow",
            "--count",
            "200",
            "--connect",
            &ep,
        ],
    );
    loc.wait_for(1, |l| l.contains("subscribed"), LIMIT);
    let mut rec = Proc::start(
        "record",
        dir,
        &[
            "record",
            "--key",
            "robot/where",
            "--out",
            "estimates.mcap",
            "--count",
            "200",
            "--connect",
            &ep,
        ],
    );
    rec.wait_for(1, |l| l.starts_with("record: subscribed"), LIMIT);
    let input = fixture("gardens_point_day_right.mcap")
        .canonicalize()
        .unwrap();
    let mut decode = Proc::start(
        "decode",
        dir,
        &[
            "node".as_ref(),
            "decode".as_ref(),
            input.as_os_str(),
            "--traversal".as_ref(),
            "day_right".as_ref(),
            "--run".as_ref(),
            "live".as_ref(),
            "--connect".as_ref(),
            ep.as_ref(),
        ],
    );
    decode.success(LIMIT);
    loc.success(LIMIT);
    rec.success(LIMIT);
    let bytes = std::fs::read(dir.join("estimates.mcap")).unwrap();
    let mut rows = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert_eq!(m.channel.message_encoding, "arrow.ipc");
        // The sample said what it is: the Arrow IPC stream media type.
        assert_eq!(
            m.channel.metadata.get("zenoh.encoding").map(String::as_str),
            Some(larc_zenoh::ARROW_ENCODING)
        );
        let msg = larc_zenoh::wire::TableMessage::decode(&m.data, "estimate").unwrap();
        assert_eq!(msg.table, Table::Posteriors);
        assert!(msg.get("larc.processing_ns").is_some());
        for b in &msg.batches {
            rows.extend(larc_schemas::posteriors::from_batch(b, "estimate").unwrap());
        }
    }
    assert_eq!(rows.len(), 200, "one estimate per frame");
    for (e, o) in rows.iter().zip(&offline) {
        assert_eq!(
            e.query, o.query,
            "the frame's own index travels with larc frames"
        );
        assert_eq!(e.query_traversal, "day_right");
        assert_eq!((e.argmax, e.step), (o.argmax, o.step));
        assert_eq!(e.top_locations, o.top_locations);
    }
}
