//! Stages as Zenoh nodes, each its own `larc node` process on loopback: the chain persists the
//! local run's tables byte for byte (the thesis' stages, and the whole-image channels of the
//! default profile), `larc record` captures the stream as an MCAP file that
//! `larc decode` reads back, and a slow subscriber loses nothing.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::time::Duration;

use crate::zenoh_common::*;
use larc_e2e::*;
use larc_schemas::Table;

/// A bound on every wait, for a test that hangs; far above what a loaded machine needs (the
/// tests wait for progress, never for a time).
const LIMIT: Duration = Duration::from_secs(600);

fn node(dir: &Path, stage: &str, run: &str, ep: &str, extra: &[&str]) -> Proc {
    let mut args = vec![
        "node",
        stage,
        "--run",
        run,
        "--connect",
        ep,
        "--timeout",
        "590",
    ];
    args.extend_from_slice(extra);
    let mut p = Proc::start(stage, dir, &args);
    p.wait_for(1, |l| l.contains("subscribed to"), LIMIT);
    p
}

/// A router on `ep` for a test's nodes (so that a chain does not depend on one of them).
fn router(dir: &Path, ep: &str) -> Proc {
    let mut router = Proc::start(
        "router",
        dir,
        &["router", "--listen", ep, "--duration", "900"],
    );
    router.wait_for(1, |l| l.starts_with("router "), LIMIT);
    router
}

/// The decode node publishing Gardens Point `day_right` on run `run`, persisting into `dir`.
fn decode_day_right(dir: &Path, run: &str, ep: &str) -> Proc {
    let input = fixture("gardens_point_day_right.mcap")
        .canonicalize()
        .unwrap();
    Proc::start(
        "decode",
        dir,
        &[
            "node".as_ref(),
            "decode".as_ref(),
            input.as_os_str(),
            "--traversal".as_ref(),
            "day_right".as_ref(),
            "--run".as_ref(),
            run.as_ref(),
            "--persist".as_ref(),
            ".".as_ref(),
            "--connect".as_ref(),
            ep.as_ref(),
        ],
    )
}

/// The default profile's whole-image channels as nodes: `larc node global` for shift-HOG and
/// for the regional channel, fed by the decode node, persist the local run's descriptors.
#[test]
fn the_whole_image_channels_run_as_nodes_and_persist_the_local_runs_descriptors() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let pipeline = write_pipeline_with_profile(dir, None, "robust");
    local_run(dir, &pipeline, "local");
    let nodes = dir.join("nodes");
    std::fs::create_dir(&nodes).unwrap();
    let ep = endpoint();
    let _router = router(dir, &ep);
    let map = dir.join("local").display().to_string();
    let args = |channel: &'static str| {
        [
            "--persist",
            ".",
            "--exit-after",
            "1",
            "--map",
            &map,
            "--channel",
            channel,
        ]
        .to_vec()
    };
    let mut channels = vec![
        node(&nodes, "global", "channels", &ep, &args("shift-hog")),
        node(&nodes, "global", "channels", &ep, &args("regional")),
    ];
    decode_day_right(&nodes, "channels", &ep).success(LIMIT);
    for n in &mut channels {
        n.success(LIMIT);
        assert!(
            n.err_text().contains("traversal day_right done"),
            "{}",
            n.err_text()
        );
    }
    for rel in ["global/day_right.parquet", "regional/day_right.parquet"] {
        assert!(
            same_bytes(&dir.join("local").join(rel), &nodes.join(rel)),
            "{rel} differs from the local run's"
        );
    }
    // A channel is the global node's alone.
    let err = larc_in(
        dir,
        ["node", "keypoints", "--run", "x", "--channel", "regional"],
    )
    .failure();
    assert!(err.contains("--channel is the global node's"), "{err}");
}

#[test]
fn a_chain_of_nodes_persists_the_local_run_folder_and_record_replays_it() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let pipeline = write_pipeline(dir, None);
    local_run(dir, &pipeline, "local");
    let nodes = dir.join("nodes");
    std::fs::create_dir(&nodes).unwrap();
    for f in ["vocabulary.parquet", "location_index.parquet"] {
        std::fs::copy(dir.join("local").join(f), nodes.join(f)).unwrap();
    }
    let ep = endpoint();
    let _router = router(dir, &ep);
    let persist = ["--persist", ".", "--exit-after", "1"];
    let mut chain = vec![
        node(&nodes, "keypoints", "chain", &ep, &persist),
        node(&nodes, "histograms", "chain", &ep, &persist),
        node(
            &nodes,
            "words",
            "chain",
            &ep,
            &[&persist[..], &["--vocabulary", "vocabulary.parquet"]].concat(),
        ),
        node(
            &nodes,
            "score",
            "chain",
            &ep,
            &[&persist[..], &["--index", "location_index.parquet"]].concat(),
        ),
        node(&nodes, "filter", "chain", &ep, &persist),
    ];
    // 7 frames messages of 32 frames and one end-of-stream.
    let mut rec = Proc::start(
        "record",
        dir,
        &[
            "record",
            "--key",
            "larc/chain/frames/**",
            "--out",
            "frames.mcap",
            "--count",
            "8",
            "--connect",
            &ep,
        ],
    );
    rec.wait_for(1, |l| l.starts_with("record: subscribed"), LIMIT);
    decode_day_right(&nodes, "chain", &ep).success(LIMIT);
    for n in &mut chain {
        n.success(LIMIT);
        assert!(
            n.err_text().contains("traversal day_right done"),
            "{}",
            n.err_text()
        );
    }
    rec.success(LIMIT);
    for table in [
        "frames",
        "keypoints",
        "descriptors",
        "words",
        "scores",
        "posteriors",
    ] {
        let rel = format!("{table}/day_right.parquet");
        assert!(
            same_bytes(&dir.join("local").join(&rel), &nodes.join(&rel)),
            "{rel} differs from the local run's"
        );
    }
    // The recording is an ordinary ROS 2 bag of the same images.
    larc_ok(
        dir,
        &["decode", "frames.mcap", "--out", "replayed.parquet", "-q"],
    );
    let (_, original) = read_frames(&dir.join("local/frames/day_right.parquet"));
    let (_, replayed) = read_frames(&dir.join("replayed.parquet"));
    assert_eq!(original.len(), 200);
    assert_eq!(replayed.len(), 200);
    for (a, b) in original.iter().zip(&replayed) {
        assert_eq!(
            (
                a.frame_index,
                a.timestamp_ns,
                a.width,
                a.height,
                a.format,
                &a.data
            ),
            (
                b.frame_index,
                b.timestamp_ns,
                b.width,
                b.height,
                b.format,
                &b.data
            )
        );
    }
}

#[test]
fn a_slow_subscriber_loses_nothing() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let ep = endpoint();
    let _router = router(dir, &ep);
    // The keypoints node takes tens of milliseconds per frame and queues one message: the
    // decode node, which could publish the 200 frames in a blink, has to wait for it.
    let mut kp = node(
        dir,
        "keypoints",
        "slow",
        &ep,
        &[
            "--persist",
            "slow",
            "--exit-after",
            "1",
            "--queue",
            "1",
            "--json",
        ],
    );
    // 200 one-frame messages and 4 end-of-stream messages.
    let mut rec = Proc::start(
        "record",
        dir,
        &[
            "record",
            "--key",
            "larc/slow/frames/**",
            "--out",
            "frames.mcap",
            "--count",
            "204",
            "--json",
            "--connect",
            &ep,
        ],
    );
    rec.wait_for(1, |l| l.starts_with("record: subscribed"), LIMIT);
    // Both subscriptions known to the router before the first frame is published (the decode
    // node waits only for one subscriber): "subscribed" on a consumer's stderr is not that.
    wait_for_consumers(&ep, 2, LIMIT);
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
            "slow".as_ref(),
            "--frames-per-message".as_ref(),
            "1".as_ref(),
            "--shard-messages".as_ref(),
            "50".as_ref(),
            "--json".as_ref(),
            "--connect".as_ref(),
            ep.as_ref(),
        ],
    );
    decode.success(LIMIT);
    kp.success(LIMIT);
    rec.success(LIMIT);
    let sent: serde_json::Value = serde_json::from_str(&decode.out_lines().join("\n")).unwrap();
    assert_eq!(sent["traversals"][0]["messages_out"], 200);
    let got: serde_json::Value = serde_json::from_str(&kp.out_lines().join("\n")).unwrap();
    assert_eq!(got["traversals"][0]["messages_in"], 200, "{got}");
    assert_eq!(got["traversals"][0]["messages_out"], 200, "{got}");
    // Every frame's keypoints, as the local stage finds them.
    larc_ok(
        dir,
        &[
            "decode".as_ref(),
            input.as_os_str(),
            "--traversal".as_ref(),
            "day_right".as_ref(),
            "--out".as_ref(),
            "f.parquet".as_ref(),
            "-q".as_ref(),
        ],
    );
    larc_ok(
        dir,
        &[
            "keypoints",
            "--frames",
            "f.parquet",
            "--out",
            "k.parquet",
            "-q",
        ],
    );
    let rows = |p: &Path| {
        larc_io::tables::read_rows(p, Table::Keypoints, larc_schemas::keypoints::from_batch)
            .unwrap()
            .1
    };
    let local = rows(&dir.join("k.parquet"));
    let streamed = rows(&dir.join("slow/keypoints/day_right.parquet"));
    assert_eq!(local.len(), streamed.len());
    assert_eq!(local, streamed);
    let report: serde_json::Value = serde_json::from_str(&rec.out_lines().join("\n")).unwrap();
    assert_eq!(report["samples"], 204, "{report}");
    assert_eq!(report["messages"], 200, "{report}");
    let (_, replayed) = {
        larc_ok(dir, &["decode", "frames.mcap", "--out", "r.parquet", "-q"]);
        read_frames(&dir.join("r.parquet"))
    };
    assert_eq!(replayed.len(), 200);
}
