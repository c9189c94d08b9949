//! Distributed runs over real Zenoh on loopback: `larc run --workers`, `larc worker` processes
//! (one of them killed with SIGKILL mid-run, one joining late), and a `larc router` between
//! clients. Each run folder must hold the local run's tables, byte for byte.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Duration;

use crate::zenoh_common::*;

const RUN: Duration = Duration::from_secs(150);

/// The per-worker counts of the coordinator's last line, e.g. `local-1 20, local-2 21`.
fn shards_per_worker(stderr: &str) -> Vec<(String, u64)> {
    let line = stderr
        .lines()
        .rev()
        .find(|l| l.starts_with("distributed run in"))
        .unwrap_or_else(|| panic!("no summary line:\n{stderr}"));
    let list = line.split("shards per worker: ").nth(1).unwrap();
    list.split(", ")
        .filter_map(|w| {
            let mut it = w.split_whitespace();
            Some((it.next()?.to_owned(), it.next()?.parse().ok()?))
        })
        .collect()
}

#[test]
fn two_local_workers_write_the_local_run_folder_byte_for_byte() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let pipeline = write_pipeline(dir, Some(19.9));
    local_run(dir, &pipeline, "local");
    let mut run = Proc::start(
        "coordinator",
        dir,
        &[
            "run".as_ref(),
            pipeline.as_os_str(),
            "--out".as_ref(),
            "dist".as_ref(),
            "--workers".as_ref(),
            "2".as_ref(),
        ],
    );
    run.success(RUN);
    let n = assert_same_tables(&dir.join("local"), &dir.join("dist"));
    assert!(n >= 12, "{n} tables compared");
    let err = run.err_text();
    let per = shards_per_worker(&err);
    assert_eq!(per.len(), 2, "{per:?}");
    assert!(
        per.iter().all(|(_, k)| *k > 0),
        "both workers did work: {per:?}"
    );
    // Progress names the worker of every shard.
    assert!(
        err.contains("keypoints/day_left: shard 0 done by local-"),
        "{err}"
    );
}

#[test]
fn a_worker_killed_mid_run_is_replaced_and_the_tables_do_not_change() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let pipeline = write_pipeline(dir, None);
    local_run(dir, &pipeline, "local");
    let ep = endpoint();
    let mut coordinator = Proc::start(
        "coordinator",
        dir,
        &[
            "run".as_ref(),
            pipeline.as_os_str(),
            "--out".as_ref(),
            "dist".as_ref(),
            "--workers".as_ref(),
            "0".as_ref(),
            "--listen".as_ref(),
            ep.as_ref(),
            "--run-id".as_ref(),
            "killed".as_ref(),
        ],
    );
    coordinator.wait_for(1, |l| l.starts_with("coordinator larc/killed"), RUN);
    let worker = |name: &str| {
        Proc::start(
            name,
            dir,
            &[
                "worker",
                "--connect",
                &ep,
                "--run",
                "killed",
                "--once",
                "--name",
                name,
            ],
        )
    };
    let mut a = worker("a");
    let mut b = worker("b");
    // `a` has finished two shards and is working on a third: kill it without warning.
    a.wait_for(
        2,
        |l| l.starts_with("worker a: ") && l.contains(" shard "),
        RUN,
    );
    a.kill();
    coordinator.wait_for(1, |l| l.contains("worker a left"), RUN);
    // A worker that joins late gets work too.
    let mut c = worker("c");
    coordinator.success(RUN);
    b.success(Duration::from_secs(30));
    c.success(Duration::from_secs(30));
    assert_same_tables(&dir.join("local"), &dir.join("dist"));
    let err = coordinator.err_text();
    let per = shards_per_worker(&err);
    let of = |w: &str| per.iter().find(|(n, _)| n == w).map(|(_, k)| *k);
    assert!(of("a").unwrap_or(0) >= 2, "{per:?}");
    assert!(
        of("c").unwrap_or(0) >= 1,
        "the late worker got work: {per:?}"
    );
    // Every shard was written exactly once: the per-worker counts add up to the shards of
    // every stage (each stage's summary line says how many it had).
    let stage_total: u64 = err
        .lines()
        .filter_map(|l| {
            let head = &l[..l.find(" shards done;")?];
            head.rsplit(' ').next()?.parse::<u64>().ok()
        })
        .sum();
    for l in err
        .lines()
        .filter(|l| l.starts_with("worker ") || l.starts_with("distributed run"))
    {
        eprintln!("{l}");
    }
    let worker_total: u64 = per.iter().map(|(_, k)| k).sum();
    assert_eq!(stage_total, worker_total, "{err}");
}

#[test]
fn clients_meet_at_a_larc_router() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let pipeline = write_pipeline(dir, Some(9.9));
    local_run(dir, &pipeline, "local");
    let ep = endpoint();
    let mut router = Proc::start(
        "router",
        dir,
        &["router", "--listen", &ep, "--duration", "150"],
    );
    router.wait_for(1, |l| l.starts_with("router "), RUN);
    let mut coordinator = Proc::start(
        "coordinator",
        dir,
        &[
            "run".as_ref(),
            pipeline.as_os_str(),
            "--out".as_ref(),
            "dist".as_ref(),
            "--connect".as_ref(),
            ep.as_ref(),
            "--run-id".as_ref(),
            "routed".as_ref(),
        ],
    );
    coordinator.wait_for(1, |l| l.starts_with("coordinator larc/routed (Client"), RUN);
    // No --run: the worker finds the run by the coordinator's liveliness token.
    let mut w = Proc::start("worker", dir, &["worker", "--connect", &ep, "--once"]);
    coordinator.success(RUN);
    w.success(Duration::from_secs(30));
    assert_same_tables(&dir.join("local"), &dir.join("dist"));
    assert!(
        w.err_text().contains("serving larc/routed"),
        "{}",
        w.err_text()
    );
}
