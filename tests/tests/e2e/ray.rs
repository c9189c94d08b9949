//! Runs on a real Ray cluster: a head and a second node started by the test on loopback, inside
//! a network and PID namespace the test makes (`unshare -n -p -f --mount-proc`: only a loopback
//! interface exists, and every Ray process dies with the namespace), with a fresh auth token.
//!
//! One cluster serves these runs, each compared byte for byte with the local engine's tables:
//! the Gardens Point pipeline; the default (fused) profile cut into two shards per traversal,
//! its whole-image channels' descriptors and scores sharded like the front end; a run during which the second node's processes are killed
//! (SIGKILL, by PID) while one of its tasks runs; a run whose `larc run` is killed, then run
//! again, resuming from the tasks that had finished; a run whose shard file is replaced before
//! its merge (the merge refuses it, the rerun makes it again); and, last, a run whose head is
//! killed (SIGKILL, by PID) while its tasks run, which fails saying so at once.
//!
//! Ray comes from the virtual environment `$LARC_RAY_VENV` (default
//! `~/.cache/larc/ray-2.61.0`, as `.ci/run` makes it). Without it, or without permission to
//! make namespaces, the test says that it did not run and why; with `LARC_REQUIRE_RAY=1` (set
//! by CI) that is a failure.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use larc_e2e::*;

/// The Ray virtual environment, or why the Ray tests cannot run here.
fn ray_venv() -> Result<PathBuf, String> {
    let venv = std::env::var_os("LARC_RAY_VENV")
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/larc/ray-2.61.0"))
        })
        .ok_or("no LARC_RAY_VENV and no HOME")?;
    let python = venv.join("bin/python");
    let ray = Command::new(&python)
        .args(["-c", "import ray; print(ray.__version__)"])
        .output()
        .map_err(|e| format!("{}: {e}", python.display()))?;
    if !ray.status.success() {
        return Err(format!(
            "{} cannot import ray (make it with: python3 -m venv {0} && {0}/bin/pip install ray==2.61.0)",
            venv.display()
        ));
    }
    let ns = Command::new("unshare")
        .args(["-n", "-p", "-f", "--mount-proc", "true"])
        .status()
        .map_err(|e| format!("unshare: {e}"))?;
    if !ns.success() {
        return Err("cannot make network and PID namespaces (unshare -n -p needs root)".into());
    }
    Ok(venv)
}

/// The venv, or `None` after saying why the test did not run (a failure when Ray is required).
fn ray_or_skip(test: &str) -> Option<PathBuf> {
    match ray_venv() {
        Ok(v) => Some(v),
        Err(why) => {
            assert!(
                std::env::var_os("LARC_REQUIRE_RAY").is_none(),
                "{test}: LARC_REQUIRE_RAY is set but Ray cannot run: {why}"
            );
            eprintln!("{test}: SKIPPED, Ray cannot run here: {why}");
            None
        }
    }
}

/// Every table and JSON file of a run folder (not the manifest, whose wall times differ).
fn outputs(run: &Path) -> BTreeMap<String, Vec<u8>> {
    files_under(run)
        .into_iter()
        .filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name.ends_with(".parquet") || name.ends_with(".json")) && name != "manifest.json"
        })
        .map(|p| {
            (
                p.strip_prefix(run).unwrap().display().to_string(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect()
}

fn assert_same_run(local: &Path, ray: &Path) {
    let (a, b) = (outputs(local), outputs(ray));
    assert_eq!(
        a.keys().collect::<Vec<_>>(),
        b.keys().collect::<Vec<_>>(),
        "the runs have different files"
    );
    for (k, v) in &a {
        assert!(v == &b[k], "{k} differs between the local and the Ray run");
    }
    assert!(!ray.join(".larc").exists(), "the task state is left behind");
    let manifest = |d: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(d.join("manifest.json")).unwrap()).unwrap()
    };
    let (ma, mb) = (manifest(local), manifest(ray));
    for (name, rec) in ma["artifacts"].as_object().unwrap() {
        assert_eq!(
            rec["key"], mb["artifacts"][name]["key"],
            "{name}: another key"
        );
        assert_eq!(
            rec["hash"], mb["artifacts"][name]["hash"],
            "{name}: another hash"
        );
    }
}

/// A small pipeline: the first 60 frames of day_left and day_right.
fn small_pipeline(dir: &Path) -> PathBuf {
    let text = format!(
        "profile = \"thesis\"\n[inputs.day_left]\npath = \"{}\"\nend = \"+11.8\"\n[inputs.day_right]\npath = \"{}\"\nend = \"+11.8\"\n[roles]\nvocabulary = [\"day_left\"]\nreference = [\"day_left\"]\nqueries = [\"day_right\"]\n[kidnap]\na = [\"day_left\"]\nb = [\"day_right\"]\n",
        fixture("gardens_point_day_left.mcap").display(),
        fixture("gardens_point_day_right.mcap").display()
    );
    let path = dir.join("small.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// The small pipeline with the default profile (no profile named, no kidnapping).
fn default_pipeline(dir: &Path) -> PathBuf {
    let text = format!(
        "[inputs.day_left]\npath = \"{}\"\nend = \"+11.8\"\n[inputs.day_right]\npath = \"{}\"\nend = \"+11.8\"\n[roles]\nreference = [\"day_left\"]\nqueries = [\"day_right\"]\n",
        fixture("gardens_point_day_left.mcap").display(),
        fixture("gardens_point_day_right.mcap").display()
    );
    let path = dir.join("default.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// The whole Gardens Point pipeline (examples/gardens_point.toml) with absolute paths.
fn gardens_point(dir: &Path) -> PathBuf {
    let example = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/gardens_point.toml"),
    )
    .unwrap();
    let text = example.replace(
        "../shared/fixtures/mcap/",
        &format!("{}/", fixture("").display()),
    );
    let path = dir.join("gardens_point.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// The script run inside the namespace: a two-node cluster, then the three runs.
const SCRIPT: &str = r#"
set -euo pipefail
ip link set lo up
# A fresh token for this cluster (Ray 2.61 refuses to start without one).
(umask 077; "$VENV/bin/python" -c "import secrets; print(secrets.token_hex(32))" > "$T/token")
export RAY_AUTH_TOKEN_PATH="$T/token" RAY_USAGE_STATS_ENABLED=0
# A dead node is noticed in about 3 s (Ray's default: 15 s).
export RAY_health_check_initial_delay_ms=1000 RAY_health_check_period_ms=1000 \
       RAY_health_check_timeout_ms=1000 RAY_health_check_failure_threshold=3
RAY="$VENV/bin/ray"
trap '"$RAY" stop --force >/dev/null 2>&1 || true' EXIT
common=(--node-ip-address=127.0.0.1 --disable-usage-stats --object-store-memory=100000000 --include-log-monitor=false)
"$RAY" start --head --port=6390 --include-dashboard=false --num-cpus=1 --temp-dir="$T/h" "${common[@]}" > "$T/head.log" 2>&1
"$RAY" start --address=127.0.0.1:6390 --num-cpus=1 --temp-dir="$T/n" "${common[@]}" > "$T/node2.log" 2>&1
if ss -ltnH | awk '{print $4}' | grep -v -E '^(127\.0\.0\.1|\[::ffff:127\.0\.0\.1\]):' | grep -q .; then
    echo "a Ray process listens outside loopback" >&2; ss -ltnp >&2; exit 1
fi
run() { "$LARC" run "$@" --engine ray --address 127.0.0.1:6390 --ray-python "$VENV/bin/python" --shard-frames 64 -q; }
# In the background, the larc process itself (its PID is $!).
run_bg() { exec "$LARC" run "$@" --engine ray --address 127.0.0.1:6390 --ray-python "$VENV/bin/python" --shard-frames 64 -q; }

# 1. The Gardens Point pipeline.
run "$W/gardens_point.toml" --out "$W/gp"
# 1b. The default profile, two shards per traversal: the whole-image channels are sharded too.
"$LARC" run "$W/default.toml" --out "$W/default" --engine ray --address 127.0.0.1:6390 --ray-python "$VENV/bin/python" --shard-frames 32 -q --json > "$W/default.json"

# 2. The second node killed while one of its tasks runs.
raylet2=$(pgrep -f -- "raylet/raylet .*--temp_dir=$T/n" | head -1)
node2=$(tr '\0' '\n' < "/proc/$raylet2/cmdline" | sed -n 's/^--node_id=//p')
descendants() { local p; for p in $(pgrep -P "$1"); do echo "$p"; descendants "$p"; done; }
run_bg "$W/small.toml" --out "$W/killed" &
larc=$!
for _ in $(seq 1 1200); do
    if grep -l "\"$node2\"" "$W"/killed/.larc/attempts/*/* >/dev/null 2>&1; then break; fi
    sleep 0.05
done
grep -l "\"$node2\"" "$W"/killed/.larc/attempts/*/* > "$W/killed_during" 2>/dev/null || { echo "no task ran on node 2" >&2; exit 1; }
kill -9 $raylet2 $(descendants $raylet2)
wait $larc

# 3. larc run killed after some tasks finished, then run again.
run_bg "$W/small.toml" --out "$W/resumed" &
larc=$!
for _ in $(seq 1 1200); do
    if [ "$(ls "$W"/resumed/.larc/records 2>/dev/null | wc -l)" -ge 4 ]; then break; fi
    sleep 0.05
done
kill -9 $larc; wait $larc 2>/dev/null || true
ls "$W"/resumed/.larc/records > "$W/resumed_before"
sleep 2
run "$W/small.toml" --out "$W/resumed" --json > "$W/resumed.json"

# 4. A task that fails is a failure of the run, never a success, and what needs it does not run.
if run "$W/bad.toml" --out "$W/bad" 2> "$W/bad.err"; then echo "a failing task passed" >&2; exit 1; fi

# 5. A shard file replaced before its merge (two shards per traversal): the merge refuses it,
# naming it, and a rerun makes the shard again and ends with the clean tables.
run32() { "$LARC" run "$@" --engine ray --address 127.0.0.1:6390 --ray-python "$VENV/bin/python" --shard-frames 32 -q; }
run32_bg() { exec "$LARC" run "$@" --engine ray --address 127.0.0.1:6390 --ray-python "$VENV/bin/python" --shard-frames 32 -q; }
run32_bg "$W/small.toml" --out "$W/tampered" &
larc=$!
for _ in $(seq 1 1200); do
    if ls "$W"/tampered/.larc/records 2>/dev/null | grep -q 'frames%2Fday_left'; then break; fi
    sleep 0.05
done
kill -9 $larc; wait $larc 2>/dev/null || true
sleep 2
# Every shard of day_left's front end (as many as the plan cut; shards are cut from an estimate,
# so some may be empty), then one non-empty shard's keypoints file in the place of another's.
for id in $(grep -o '"frontend/day_left/[0-9]*"' "$W/tampered/.larc/plan.json" | tr -d '"' | sort -u); do
    "$LARC" task "$W/tampered" "$id" -q > /dev/null
done
shards="$W/tampered/.larc/shards"
set -- $(ls -S "$shards"/frontend%2Fday_left%2F*.keypoints.arrow | head -2)
cmp -s "$1" "$2" && { echo "no two different shard files" >&2; exit 1; }
cp "$1" "$2"
basename "$2" > "$W/tampered_victim"
rm -f "$W/tampered/.larc/records/keypoints%2Fday_left.json"
if "$LARC" task "$W/tampered" keypoints/day_left -q > /dev/null 2> "$W/tampered.err"; then
    echo "a replaced shard file was merged" >&2; exit 1
fi
run32 "$W/small.toml" --out "$W/tampered"

# 6. The head killed while tasks run: the run fails at once, with the cause in larc's output.
run_bg "$W/small.toml" --out "$W/headless" 2> "$W/headless.err" &
larc=$!
for _ in $(seq 1 1200); do
    if [ "$(ls "$W"/headless/.larc/records 2>/dev/null | wc -l)" -ge 2 ]; then break; fi
    sleep 0.05
done
gcs=$(pgrep -f -- "gcs_server" | head -1)
raylet1=$(pgrep -f -- "raylet/raylet .*--temp_dir=$T/h" | head -1)
[ -n "$gcs" ] && [ -n "$raylet1" ] || { echo "no head processes found" >&2; exit 1; }
killed_at=$(date +%s.%N)
kill -9 $gcs $raylet1
if wait $larc; then echo "a run whose head died succeeded" >&2; exit 1; fi
awk "BEGIN { print $(date +%s.%N) - $killed_at }" > "$W/headless_seconds"
"#;

#[test]
fn runs_on_a_ray_cluster_equal_local_runs_through_a_lost_node_and_a_killed_driver() {
    require!();
    let Some(venv) = ray_or_skip("ray") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let w = tmp.path();
    // Ray's sockets live under its temporary folder, whose path must stay short.
    let t = tempfile::Builder::new()
        .prefix("lr")
        .tempdir_in("/tmp")
        .unwrap();
    let gp = gardens_point(w);
    let small = small_pipeline(w);
    let default = default_pipeline(w);
    // A pipeline whose second input is not a recording (it decodes only when its task runs).
    std::fs::write(w.join("not_a_recording.mcap"), b"\x89MCAP0\r\nnot really").unwrap();
    std::fs::write(
        w.join("bad.toml"),
        std::fs::read_to_string(&small).unwrap().replace(
            &fixture("gardens_point_day_right.mcap")
                .display()
                .to_string(),
            &w.join("not_a_recording.mcap").display().to_string(),
        ),
    )
    .unwrap();
    let script = w.join("ray.sh");
    std::fs::write(&script, SCRIPT).unwrap();
    let out = Command::new("timeout")
        .args(["900", "unshare", "-n", "-p", "-f", "--mount-proc", "bash"])
        .arg(&script)
        .env("W", w)
        .env("T", t.path())
        .env("VENV", &venv)
        .env("LARC", larc_bin())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "the Ray runs failed: {}\n{}\nhead: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr),
        std::fs::read_to_string(t.path().join("head.log")).unwrap_or_default()
    );
    // The local engine's runs of the same pipelines.
    for (pipeline, name) in [(&gp, "gp"), (&small, "small"), (&default, "default")] {
        larc([
            "run",
            &pipeline.display().to_string(),
            "--out",
            &w.join(format!("local_{name}")).display().to_string(),
            "-q",
        ])
        .success();
    }
    assert_same_run(&w.join("local_gp"), &w.join("gp"));
    // The default profile's whole-image channels ran as shards (two per traversal) and merged
    // into the local run's tables.
    assert_same_run(&w.join("local_default"), &w.join("default"));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(w.join("default.json")).unwrap()).unwrap();
    let tasks = &report["tasks"];
    // Two whole-image channels, cut as the front end and the TF-IDF scores are (shards are cut
    // from the recordings' frame counts, so some may be empty): two shards per traversal or more.
    let n = |kind: &str| tasks[kind].as_u64().unwrap_or(0);
    assert!(n("frontend_shard") >= 4, "{tasks}");
    assert_eq!(n("global_shard"), 2 * n("frontend_shard"), "{tasks}");
    assert_eq!(n("global_merge"), 4, "{tasks}");
    assert_eq!(n("global_scores_shard"), 2 * n("scores_shard"), "{tasks}");
    assert_eq!(n("global_scores_merge"), 2, "{tasks}");
    // A task was running on the second node when it was killed; the run still finished.
    let during = std::fs::read_to_string(w.join("killed_during")).unwrap();
    assert!(!during.trim().is_empty());
    assert_same_run(&w.join("local_small"), &w.join("killed"));
    // The rerun after the kill resumed: what had finished was reused, not computed again.
    let before = std::fs::read_to_string(w.join("resumed_before")).unwrap();
    assert!(before.lines().count() >= 4, "{before}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(w.join("resumed.json")).unwrap()).unwrap();
    let reused = report["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|n| n["status"] == "reused")
        .count();
    assert!(reused >= 2, "the rerun reused {reused} artifacts: {report}");
    assert_same_run(&w.join("local_small"), &w.join("resumed"));
    // The failed task is named with its error, and the tasks after it are listed as not run.
    let err = std::fs::read_to_string(w.join("bad.err")).unwrap();
    assert!(
        err.contains("frames/day_right") && err.contains("not run, because"),
        "{err}"
    );
    assert!(!w.join("bad/metrics.json").exists());
    // The replaced shard file was named, with what its task had written, and never merged; the
    // rerun computed the shard again and ended with the clean tables.
    let err = std::fs::read_to_string(w.join("tampered.err")).unwrap();
    let victim = std::fs::read_to_string(w.join("tampered_victim")).unwrap();
    assert!(
        err.contains(victim.trim())
            && err.contains("is not the file its task wrote")
            && err.contains("Run the same `larc run` again"),
        "{err}"
    );
    assert_same_run(&w.join("local_small"), &w.join("tampered"));
    // The head's death was said by larc itself, within seconds (Ray's own clients wait a
    // minute, then exit with the cause in their logs).
    let err = std::fs::read_to_string(w.join("headless.err")).unwrap();
    assert!(
        err.contains("the Ray head at") && err.contains("stopped answering"),
        "{err}"
    );
    let seconds: f64 = std::fs::read_to_string(w.join("headless_seconds"))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    assert!(seconds < 45.0, "{seconds} s to notice the head died: {err}");
    eprintln!("ray: a dead head was reported {seconds:.1} s after it died");
}
