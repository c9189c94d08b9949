//! Live sessions that recover (issue 26, item 1), on real Zenoh on loopback against a robust
//! `day_left` map, fed Gardens Point `day_right` frames by a camera in
//! the test: a robot kidnapped from the route's end back to its start is found again within a
//! few frames; a truncated JPEG and a message that does not parse end nothing; a
//! reset on `<publish>/reset` restarts the belief; two cameras on one key are two beliefs.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

use crate::zenoh_common::*;
use larc_e2e::*;

const LIMIT: Duration = Duration::from_secs(150);
/// Frames after the kidnap within which the estimate must be back on the robot (±2 frames)
/// and stay there for [`SETTLED`] frames.
const RECOVER_WITHIN: usize = 10;
const SETTLED: usize = 10;

/// A `day_left` map of the robust profile for every test here, built once (the
/// machine is small).
fn map() -> &'static Path {
    static MAP: OnceLock<PathBuf> = OnceLock::new();
    MAP.get_or_init(|| map_of("robust"))
}

/// The same map with the fused profile (the default).
fn fused_map() -> &'static Path {
    static MAP: OnceLock<PathBuf> = OnceLock::new();
    MAP.get_or_init(|| map_of("fused"))
}

/// The same map with the thesis profile.
fn thesis_map() -> &'static Path {
    static MAP: OnceLock<PathBuf> = OnceLock::new();
    MAP.get_or_init(|| map_of("thesis"))
}

fn map_of(profile: &str) -> PathBuf {
    let dir = tempfile::Builder::new()
        .prefix("larc-relocalise-")
        .tempdir()
        .unwrap()
        .keep();
    let pipeline = write_pipeline_with_profile(&dir, None, profile);
    local_run(&dir, &pipeline, "map");
    dir.join("map")
}

/// `day_right`'s CompressedImage messages, frame order.
fn day_right() -> Vec<TestMessage> {
    read_messages(
        &fixture("gardens_point_day_right.mcap"),
        "/camera/image/compressed",
    )
}

/// The message with its JPEG cut to half its bytes (header intact, scan data cut short): it
/// parses as a CompressedImage, and its pixels do not decode.
fn truncated_jpeg(m: &TestMessage) -> TestMessage {
    let start = m
        .data
        .windows(3)
        .position(|w| w == [0xff, 0xd8, 0xff])
        .unwrap();
    // CDR: the image bytes are the message's last field, after their u32 length.
    let len_at = start - 4;
    let len = u32::from_le_bytes(m.data[len_at..start].try_into().unwrap()) as usize;
    assert_eq!(
        len,
        m.data.len() - start,
        "the JPEG is the message's last field"
    );
    let cut = len / 2;
    let mut data = m.data[..start + cut].to_vec();
    data[len_at..start].copy_from_slice(&(cut as u32).to_le_bytes());
    TestMessage {
        log_time: m.log_time,
        data,
    }
}

/// `larc localize` against the robust map, printing every estimate, with `extra` arguments.
fn localize(dir: &Path, ep: &str, count: usize, extra: &[&str]) -> Proc {
    localize_with(map(), dir, ep, count, extra)
}

fn localize_with(map: &Path, dir: &Path, ep: &str, count: usize, extra: &[&str]) -> Proc {
    let count = count.to_string();
    let mut args = vec![
        "localize",
        "--map",
        map.to_str().unwrap(),
        "--topic",
        "0/**",
        "--count",
        &count,
        "--print",
        "--listen",
        ep,
    ];
    args.extend_from_slice(extra);
    let mut loc = Proc::start("localize", dir, &args);
    loc.wait_for(1, |l| l.contains("subscribed"), LIMIT);
    loc
}

/// The printed estimates: `(reference frame, relocalised, source)`.
fn estimates(loc: &Proc) -> Vec<(i64, bool, String)> {
    loc.out_lines()
        .iter()
        .map(|l| {
            let e: serde_json::Value = serde_json::from_str(l).unwrap();
            (
                e["reference_frame"].as_i64().unwrap(),
                e["relocalised"].as_bool().unwrap(),
                e["source"].as_str().unwrap().to_owned(),
            )
        })
        .collect()
}

/// Frames after `from` until the estimate is within ±2 of `truth` and stays there for
/// [`SETTLED`] frames (`None`: never).
fn frames_to_recover(est: &[(i64, bool, String)], truth: &[i64], from: usize) -> Option<usize> {
    let ok = |i: usize| (est[i].0 - truth[i]).abs() <= 2;
    (from..est.len().saturating_sub(SETTLED))
        .find(|&i| (i..i + SETTLED).all(ok))
        .map(|i| i - from)
}

/// Positions in the kidnapped stream where the robot was carried elsewhere.
const KIDNAPS: [usize; 2] = [105, 163];

/// The kidnapped stream: day_right frames 95..199 (the route's second half), then 0..57 (the
/// robot carried from the route's end back to its start), then 140..176 (carried ahead, past
/// where the filter's motion model reaches), with a truncated JPEG after position 50 and a
/// message that does not parse after position 150. Returns the messages and the true frame of
/// each localised one.
fn kidnapped() -> (Vec<TestMessage>, Vec<i64>) {
    let frames = day_right();
    assert_eq!(frames.len(), 200);
    let order: Vec<usize> = (95..200).chain(0..58).chain(140..177).collect();
    let mut out = Vec::new();
    for (pos, &f) in order.iter().enumerate() {
        out.push(TestMessage {
            log_time: 1_000 + pos as u64,
            data: frames[f].data.clone(),
        });
        if pos == 50 {
            out.push(truncated_jpeg(&frames[f]));
        }
        if pos == 150 {
            let mut cut = frames[f].data.clone();
            cut.truncate(20);
            out.push(TestMessage {
                log_time: 1_000 + pos as u64,
                data: cut,
            });
        }
    }
    (out, order.iter().map(|&f| f as i64).collect())
}

fn kidnapped_session(map: &Path, dir: &Path, extra: &[&str]) -> (Vec<(i64, bool, String)>, String) {
    let ep = endpoint();
    let mut loc = localize_with(map, dir, &ep, 200, extra);
    let camera = Camera::connect(&ep, *b"larc-kidnap-cam0");
    let (messages, _) = kidnapped();
    for (seq, m) in messages.iter().enumerate() {
        camera.publish(seq as u64, m);
    }
    loc.success(LIMIT);
    (estimates(&loc), loc.err_text())
}

/// Frames to recover after each kidnap, with relocalisation and without (`None`: not within
/// the stretch up to the next kidnap).
/// Also returns the relocalising session's log.
fn recoveries(map: &Path, dir: &Path) -> (Vec<Option<usize>>, Vec<Option<usize>>, String) {
    let (_, truth) = kidnapped();
    let measure = |est: &[(i64, bool, String)]| -> Vec<Option<usize>> {
        KIDNAPS
            .iter()
            .enumerate()
            .map(|(k, &at)| {
                let end = KIDNAPS.get(k + 1).copied().unwrap_or(est.len());
                frames_to_recover(&est[..end], &truth[..end], at)
            })
            .collect()
    };
    let (est, log) = kidnapped_session(map, dir, &[]);
    let err = &log;
    assert_eq!(est.len(), 200, "one estimate per good frame:\n{err}");
    // Neither bad message ended the session; each is named.
    assert!(err.contains("2 bad message(s)"), "{err}");
    assert_eq!(
        err.lines()
            .filter(|l| l.contains("localize: skipped"))
            .count(),
        2,
        "{err}"
    );
    let relocalised: Vec<usize> = (0..est.len()).filter(|&i| est[i].1).collect();
    assert!(
        relocalised.iter().all(|&i| i >= KIDNAPS[0]),
        "relocalised on the route before the first kidnap: {relocalised:?}"
    );
    assert!(err.contains("relocalised at frame"), "{err}");
    let with = measure(&est);
    let (est, err) = kidnapped_session(map, dir, &["--no-relocalise"]);
    assert_eq!(est.len(), 200, "{err}");
    assert!(est.iter().all(|e| !e.1));
    let without = measure(&est);
    eprintln!(
        "{}: frames to recover after the kidnaps at {KIDNAPS:?}: {with:?} relocalising (at {relocalised:?}), {without:?} without",
        map.display()
    );
    (with, without, log)
}

/// Kidnapped twice against `map`: found again within [`RECOVER_WITHIN`] frames each time.
/// Without relocalisation the filter finds the robot only as its learned jump term lets it, far
/// later or never: the recovery is the feature, not the data.
fn assert_found_again_within_a_few_frames(map: &Path) {
    let tmp = tempfile::tempdir().unwrap();
    let (with, without, _) = recoveries(map, tmp.path());
    for (k, (w, wo)) in with.iter().zip(&without).enumerate() {
        assert!(
            w.is_some_and(|w| w <= RECOVER_WITHIN),
            "kidnap {k}: recovered {w:?} frames after (at most {RECOVER_WITHIN})"
        );
        assert!(
            wo.is_none_or(|wo| wo > RECOVER_WITHIN),
            "kidnap {k}: {wo:?} frames without relocalisation"
        );
    }
}

#[test]
fn a_kidnapped_robot_is_found_again_within_a_few_frames_and_bad_frames_end_nothing() {
    require!();
    assert_found_again_within_a_few_frames(map());
}

/// Against a map of the default (fused) profile, whose words add to the whole-image channels:
/// found again as against the robust map.
#[test]
fn a_kidnapped_robot_is_found_again_against_a_default_map() {
    require!();
    assert_found_again_within_a_few_frames(fused_map());
}

/// Against a thesis map (the thesis' HMM: no jump, so never found again without). Its
/// `beta = 1` is not calibrated, so the evidence is weighed under the calibration of the map
/// run's `day_right` scores, learned at load (beta 2.19): measured 14 and 11 frames after the
/// kidnaps (under the thesis' own `beta = 1`: 39 after the first, the second not within the 37
/// frames before the stream ends). Its local words see the route's end in its start and its
/// single-frame matches are weak: the 10 frames are not met.
#[test]
fn a_kidnapped_robot_is_found_again_against_a_thesis_map() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let (with, without, log) = recoveries(thesis_map(), tmp.path());
    assert!(
        log.contains("weighed under the calibration of day_right's scores, learned at load"),
        "{log}"
    );
    assert!(with.iter().all(|w| w.is_some_and(|w| w <= 15)), "{with:?}");
    assert!(without.iter().all(Option::is_none), "{without:?}");
}

/// A traversal that is where the belief says, at night (weak evidence, the map's calibration
/// learned by day), relocalises nowhere: a false alarm would move a right belief elsewhere.
#[test]
fn a_night_traversal_without_a_kidnap_is_never_relocalised() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let ep = endpoint();
    let mut loc = localize(tmp.path(), &ep, 200, &[]);
    let camera = Camera::connect(&ep, *b"larc-night-cam00");
    let night = read_messages(
        &fixture("gardens_point_night_right.mcap"),
        "/camera/image/compressed",
    );
    for (seq, m) in night.iter().enumerate() {
        camera.publish(seq as u64, m);
    }
    loc.success(LIMIT);
    let est = estimates(&loc);
    assert_eq!(est.len(), 200);
    let relocalised: Vec<usize> = (0..200).filter(|&i| est[i].1).collect();
    assert!(
        relocalised.is_empty(),
        "relocalised at {relocalised:?}:\n{}",
        loc.err_text()
    );
    let right = est
        .iter()
        .enumerate()
        .filter(|(i, e)| (e.0 - *i as i64).abs() <= 2)
        .count();
    assert!(right >= 180, "{right} of 200 night frames localised");
}

#[test]
fn a_reset_message_restarts_the_belief() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let ep = endpoint();
    let mut loc = localize(tmp.path(), &ep, 200, &["--no-relocalise"]);
    let camera = Camera::connect(&ep, *b"larc-kidnap-cam1");
    let frames = day_right();
    for (seq, f) in (100..200).enumerate() {
        camera.publish(seq as u64, &frames[f]);
    }
    let wait_estimates = |loc: &Proc, n: usize| {
        let deadline = std::time::Instant::now() + LIMIT;
        while loc.out_lines().len() < n {
            assert!(std::time::Instant::now() < deadline, "{}", loc.err_text());
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    wait_estimates(&loc, 100);
    {
        use zenoh::Wait;
        let session = client_session(&ep);
        session
            .put(
                "larc/localize/estimate/reset",
                "the robot was carried to the start",
            )
            .wait()
            .unwrap();
        loc.wait_for(1, |l| l.contains("reset by a message"), LIMIT);
    }
    for (seq, f) in (0..100).enumerate() {
        camera.publish(100 + seq as u64, &frames[f]);
    }
    loc.success(LIMIT);
    let est = estimates(&loc);
    let truth: Vec<i64> = (100..200).chain(0..100).collect();
    let after = frames_to_recover(&est, &truth, 100);
    eprintln!("reset at frame 100: on the robot again {after:?} frame(s) later");
    assert!(
        after.is_some_and(|a| a <= RECOVER_WITHIN),
        "{after:?}\n{}",
        loc.err_text()
    );
    assert!(loc.err_text().contains("1 reset(s)"), "{}", loc.err_text());
}

#[test]
fn two_cameras_on_one_key_are_localised_each_with_its_own_belief() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let ep = endpoint();
    let mut loc = localize(tmp.path(), &ep, 400, &["--no-relocalise"]);
    let left = Camera::connect(&ep, *b"larc-two-cams-00");
    let right = Camera::connect(&ep, *b"larc-two-cams-01");
    // The same route from both, interleaved frame by frame: one belief fed both would see
    // every place twice and run ahead of each.
    for (seq, f) in day_right().iter().enumerate() {
        left.publish(seq as u64, f);
        right.publish(seq as u64, f);
    }
    loc.success(LIMIT);
    let est = estimates(&loc);
    let err = loc.err_text();
    assert!(err.contains("another camera source"), "{err}");
    assert!(err.contains("from 2 source(s)"), "{err}");
    let mut by_source: std::collections::BTreeMap<String, Vec<i64>> = Default::default();
    for (frame, _, source) in est {
        by_source.entry(source).or_default().push(frame);
    }
    assert_eq!(by_source.len(), 2, "{:?}", by_source.keys());
    let tracks: Vec<&Vec<i64>> = by_source.values().collect();
    assert_eq!(tracks[0].len(), 200);
    assert_eq!(tracks[0], tracks[1], "the same frames, the same estimates");
    let right_frames = tracks[0]
        .iter()
        .enumerate()
        .filter(|(i, f)| (**f - *i as i64).abs() <= 2)
        .count();
    assert!(right_frames >= 180, "{right_frames} of 200");
}
