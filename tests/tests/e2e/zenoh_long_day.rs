//! A long day of live sessions (issue 19) on real Zenoh on loopback: a router restarted under a
//! running session, a consumer slower than its camera (`--latest`), and Ctrl-C on `larc record`
//! and `larc localize`. What a session lost is said, in each estimate and in its summary, and
//! the filter treats lost and skipped frames as time that passed.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use crate::zenoh_common::*;
use larc_e2e::*;

const LIMIT: Duration = Duration::from_secs(150);

/// Capture time of `day_right`'s first frame, and the recording's frame period (5 Hz).
const FIRST_NS: i64 = 1_710_000_000_000_000_000;
const PERIOD_NS: i64 = 200_000_000;

/// One `day_left` map for every test here (built once: the machine is small).
fn map() -> &'static Path {
    static MAP: OnceLock<PathBuf> = OnceLock::new();
    MAP.get_or_init(|| {
        let dir = tempfile::Builder::new()
            .prefix("larc-long-day-")
            .tempdir()
            .unwrap()
            .keep();
        let pipeline = write_pipeline(&dir, None);
        local_run(&dir, &pipeline, "map");
        dir.join("map")
    })
}

fn sigint(p: &Proc) {
    let ok = Command::new("kill")
        .args(["-INT", &p.pid().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill -INT {}", p.pid());
}

fn replay_args<'a>(input: &'a Path, style: &'a str, rate: &'a str, ep: &'a str) -> Vec<&'a str> {
    vec![
        "replay",
        input.to_str().unwrap(),
        "--as",
        style,
        "--rate",
        rate,
        "--connect",
        ep,
    ]
}

/// The estimates a `localize --print` printed.
fn estimates(p: &Proc) -> Vec<serde_json::Value> {
    p.out_lines()
        .iter()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// The `day_right` frame an estimate is of, from its capture time.
fn true_frame(e: &serde_json::Value) -> i64 {
    (e["timestamp_ns"].as_i64().unwrap() - FIRST_NS) / PERIOD_NS
}

/// Fraction of estimates within ±2 frames of the frame-aligned ground truth.
fn accuracy(es: &[serde_json::Value]) -> f64 {
    let ok = es
        .iter()
        .filter(|e| (e["reference_frame"].as_i64().unwrap() - true_frame(e)).abs() <= 2)
        .count();
    ok as f64 / es.len().max(1) as f64
}

fn field(e: &serde_json::Value, name: &str) -> u64 {
    e[name]
        .as_u64()
        .unwrap_or_else(|| panic!("estimate without `{name}`: {e}"))
}

/// Waits until `p` printed `n` estimates on stdout.
fn wait_for_estimates(p: &Proc, n: usize, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    while p.out_lines().len() < n {
        assert!(
            Instant::now() < deadline,
            "{}: {} of {n} estimates within {timeout:?}:\n{}",
            p.name,
            p.out_lines().len(),
            p.err_text()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The router between a camera and `larc localize` is killed and restarted while frames flow:
/// the frames published meanwhile never arrive. Each estimate after the gap says how many
/// frames of its source were missed, the log names the gap, the summary counts it, the frame
/// indices keep the camera's numbering, and the filter, predicting across the gap, is where
/// the robot is.
#[test]
fn a_router_restart_is_reported_frame_by_frame_and_predicted_across() {
    require!();
    let map = map();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let ep = endpoint();
    let router_args = ["router", "--listen", &ep, "--duration", "150"];
    let mut router = Proc::start("router", dir, &router_args);
    router.wait_for(1, |l| l.starts_with("router "), LIMIT);
    let map_arg = map.to_str().unwrap();
    let mut loc = Proc::start(
        "localize",
        dir,
        &[
            "localize",
            "--map",
            map_arg,
            "--topic",
            "0/**",
            "--print",
            "--connect",
            &ep,
        ],
    );
    loc.wait_for(1, |l| l.contains("subscribed"), LIMIT);
    let input = fixture("gardens_point_day_right.mcap")
        .canonicalize()
        .unwrap();
    // 10 frames a second: 20 s for the recording, of which about 4 s while the router is away.
    let mut replay = Proc::start("replay", dir, &replay_args(&input, "rmw_zenoh", "2", &ep));
    wait_for_estimates(&loc, 40, LIMIT);
    router.kill();
    std::thread::sleep(Duration::from_secs(3));
    let mut router = Proc::start("router again", dir, &router_args);
    router.wait_for(1, |l| l.starts_with("router "), LIMIT);
    replay.success(LIMIT);
    std::thread::sleep(Duration::from_secs(1));
    sigint(&loc);
    loc.success(LIMIT);
    let es = estimates(&loc);
    let missed: u64 = es.iter().map(|e| field(e, "frames_missed")).sum();
    assert!(
        missed >= 5 && es.len() as u64 + missed <= 200,
        "{} estimates, {missed} frames reported missed:\n{}",
        es.len(),
        loc.err_text()
    );
    // Every estimate's frame index is its camera frame, and the frames missed before it are
    // exactly the ones between it and the previous estimate.
    let mut previous = -1i64;
    for e in &es {
        let frame = true_frame(e);
        assert_eq!(e["frame_index"].as_i64().unwrap(), frame, "{e}");
        assert_eq!(
            field(e, "frames_missed") as i64,
            frame - previous - 1,
            "{e}"
        );
        assert_eq!(field(e, "frames_skipped"), 0, "{e}");
        previous = frame;
    }
    let err = loc.err_text();
    assert!(
        err.contains("never arrived (sequence"),
        "the gap is logged:\n{err}"
    );
    assert!(
        err.contains(&format!("{} estimates (interrupted)", es.len()))
            && err.contains(&format!("{missed} frame(s) never arrived")),
        "the summary counts the estimates and the missed frames:\n{err}"
    );
    // The replay says it published into the void.
    assert!(
        replay
            .err_text()
            .contains("while no subscriber was reachable"),
        "{}",
        replay.err_text()
    );
    let acc = accuracy(&es);
    assert!(acc >= 0.8, "LA-RC across a router restart: {acc}");
}

/// `--latest` with a camera far faster than localisation: most frames are skipped for newer
/// ones; each estimate says how many, the summary counts them, and the filter predicts across
/// them, so the estimates stay on the robot (without the prediction, the belief moves at most
/// two locations per estimate while the robot moved ten, and accuracy within ±2 frames falls
/// to about 0.25).
#[test]
fn latest_predicts_across_the_frames_it_skips() {
    require!();
    // The camera outruns localisation by construction, not by a rate that suits one machine's
    // load: the test is the camera, and publishes day_right in bursts of BURST frames, each
    // burst as fast as Zenoh takes it, the next only once the localizer has estimated the last
    // frame of the one before (which `--latest` never skips: nothing newer came). While the
    // localizer works on a burst's first frame the others arrive, and all but the newest are
    // skipped. How many estimates a burst gets depends on the machine; what is asserted holds
    // for any number: every skipped frame is counted, and the filter, predicting across them,
    // stays on the robot.
    const BURST: usize = 10;
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let ep = endpoint();
    let map_arg = map().to_str().unwrap();
    let mut loc = Proc::start(
        "localize",
        dir,
        &[
            "localize", "--map", map_arg, "--topic", "0/**", "--latest", "--print", "--listen", &ep,
        ],
    );
    loc.wait_for(1, |l| l.contains("subscribed"), LIMIT);
    let camera = Camera::connect(&ep, *b"larc-test-camera");
    let frames = read_messages(
        &fixture("gardens_point_day_right.mcap"),
        "/camera/image/compressed",
    );
    assert_eq!(frames.len(), 200);
    for (b, burst) in frames.chunks(BURST).enumerate() {
        for (k, m) in burst.iter().enumerate() {
            camera.publish((b * BURST + k) as u64, m);
        }
        let last = (b * BURST + burst.len() - 1) as i64;
        let deadline = Instant::now() + LIMIT;
        while !estimates(&loc).iter().any(|e| true_frame(e) == last) {
            assert!(
                Instant::now() < deadline,
                "no estimate of frame {last} within {LIMIT:?}:\n{}",
                loc.err_text()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    sigint(&loc);
    loc.success(LIMIT);
    let (es, err) = (estimates(&loc), loc.err_text());
    let skipped: u64 = es.iter().map(|e| field(e, "frames_skipped")).sum();
    let missed: u64 = es.iter().map(|e| field(e, "frames_missed")).sum();
    assert_eq!(missed, 0, "nothing is lost on loopback");
    let mut previous = -1i64;
    for e in &es {
        let frame = true_frame(e);
        assert_eq!(e["frame_index"].as_i64().unwrap(), frame, "{e}");
        assert_eq!(
            field(e, "frames_skipped") as i64,
            frame - previous - 1,
            "{e}"
        );
        previous = frame;
    }
    assert_eq!(previous, 199, "the last frame is estimated");
    assert_eq!(
        es.len() as u64 + skipped,
        200,
        "every frame is estimated or skipped"
    );
    assert!(
        err.contains(&format!("{skipped} skipped for newer ones")),
        "the summary counts every skipped frame ({skipped}):\n{err}"
    );
    let acc = accuracy(&es);
    eprintln!(
        "--latest, bursts of {BURST}: {} estimates, {skipped} frames skipped, accuracy {acc}",
        es.len()
    );
    let detail: Vec<String> = es
        .iter()
        .map(|e| {
            format!(
                "{}→{} p{:.2}",
                true_frame(e),
                e["reference_frame"],
                e["probability"].as_f64().unwrap_or(0.0)
            )
        })
        .collect();
    // Most frames were passed over: the camera did outrun localisation (on any machine the
    // burst's frames arrive while its first is being localised).
    assert!(
        skipped >= 100,
        "only {skipped} of 200 frames skipped: {detail:?}"
    );
    assert!(acc >= 0.6, "LA-RC under --latest: {acc}\n{detail:?}");
}

/// Ctrl-C ends `larc record` with a complete MCAP file of everything it received, which `larc
/// decode` reads back, and `larc localize` with its summary.
#[test]
fn ctrl_c_finishes_the_recording_and_the_localisation_summary() {
    require!();
    let map = map();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let ep = endpoint();
    let map_arg = map.to_str().unwrap();
    let mut loc = Proc::start(
        "localize",
        dir,
        &[
            "localize",
            "--map",
            map_arg,
            "--topic",
            "camera/**",
            "--print",
            "--listen",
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
            "camera/**",
            "--out",
            "session.mcap",
            "--connect",
            &ep,
        ],
    );
    rec.wait_for(1, |l| l.starts_with("record: subscribed"), LIMIT);
    let input = fixture("gardens_point_day_right.mcap")
        .canonicalize()
        .unwrap();
    let mut replay = Proc::start("replay", dir, &replay_args(&input, "bridge", "0", &ep));
    replay.success(LIMIT);
    wait_for_estimates(&loc, 200, LIMIT);
    sigint(&rec);
    sigint(&loc);
    rec.success(LIMIT);
    loc.success(LIMIT);
    assert!(
        rec.err_text()
            .contains("wrote session.mcap (interrupted) (200 samples"),
        "{}",
        rec.err_text()
    );
    assert!(
        loc.err_text()
            .contains("localize: 200 estimates (interrupted)"),
        "{}",
        loc.err_text()
    );
    assert!(
        !files_in(dir).iter().any(|f| f.ends_with(".tmp")),
        "{:?}",
        files_in(dir)
    );
    let info = larc_in(dir, ["inspect", "session.mcap"]).success();
    assert!(info.contains("messages: 200"), "{info}");
    larc_in(
        dir,
        [
            "decode",
            "session.mcap",
            "--topic",
            "/camera/image/compressed",
            "--out",
            "frames.parquet",
        ],
    )
    .success();
    let (_, frames) = read_frames(&dir.join("frames.parquet"));
    assert_eq!(frames.len(), 200);
}
