//! The Ray engine: a run's tasks ([`crate::tasks`]) executed on a Ray cluster.
//!
//! `larc run PIPELINE --out RUN --engine ray [--address HOST:PORT]` plans the run, writes the
//! plan into the run folder, and starts a small Python driver (`pipeline/ray/larc_ray_driver.py`,
//! carried inside the larc binary) with the Python that has Ray. The driver submits one Ray task
//! per larc task, each running `larc task RUN ID` on whichever node Ray picks, with Ray's retries
//! for tasks whose worker or node died; it reports progress as JSON lines, which this module
//! turns into larc's usual progress and notes. When every task has finished, the tasks' records
//! become the run folder's manifest, as a local run would have written it.
//!
//! What must be shared between machines: the run folder and the inputs, at the same absolute
//! paths (a shared filesystem), and the same larc binary (`--larc-bin`, default: this one's
//! path). Nothing else travels: a task reads its inputs from the run folder and writes its
//! outputs there.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use crate::tasks::{STATE, TaskOutcome, TaskPlan, tasks_of};
use crate::{
    Error, NodeReport, NodeStatus, Result, RunReport, RunRequest, read_metrics_json,
    resolve_pipeline,
};
use larc_io::progress::Progress;
use larc_io::run_folder::write_atomic;
use larc_kernels::stage::StageId;

/// The driver, carried in the binary and written into the run folder for each run.
const DRIVER: &str = include_str!("../ray/larc_ray_driver.py");

/// Frames per shard by default: 16 read batches of 32 frames.
pub const DEFAULT_SHARD_FRAMES: u32 = 512;

/// How to run on Ray.
#[derive(Clone, Debug)]
pub struct RayOptions {
    /// A running cluster (`HOST:PORT` of its head); `None` starts a local one for the run.
    pub address: Option<String>,
    /// The Python that has Ray; default `$LARC_RAY_PYTHON`, else `python3`.
    pub python: Option<PathBuf>,
    /// The larc binary tasks run (the same path on every node); default this one.
    pub larc: Option<PathBuf>,
    /// Frames per shard of the per-frame and per-query stages (a multiple of 32).
    pub shard_frames: u32,
    /// Retries of a task whose larc exited non-zero (0: a failed task fails the run). Tasks
    /// whose worker or node died are retried by Ray in any case (3 times).
    pub retry_failed: u32,
    /// How long the driver may take to reach the cluster (or start a local one) and report its
    /// first task; the run then fails saying what it waited for.
    pub connect_timeout: Duration,
}

/// How long reaching a Ray cluster may take by default: a local cluster starts in about 10 s
/// on a quiet 2-core machine, a running one answers in about a second.
pub const DEFAULT_CONNECT_TIMEOUT: Duration = Duration::from_secs(60);

impl Default for RayOptions {
    fn default() -> Self {
        RayOptions {
            address: None,
            python: None,
            larc: None,
            shard_frames: DEFAULT_SHARD_FRAMES,
            retry_failed: 0,
            connect_timeout: DEFAULT_CONNECT_TIMEOUT,
        }
    }
}

/// Runs a pipeline on Ray into the run folder `req.out`.
pub fn run(
    req: &RunRequest,
    base: &Path,
    options: &RayOptions,
    progress: &Progress,
) -> Result<RunReport> {
    if !req.from.is_empty() {
        return Err(Error::RayFrom);
    }
    let batch = StageId::Keypoints.batch_rows();
    if options.shard_frames == 0 || !(options.shard_frames as usize).is_multiple_of(batch) {
        return Err(Error::ShardFrames {
            given: options.shard_frames,
            batch,
        });
    }
    let pipeline = resolve_pipeline(req, base, None)?;
    let (mut folder, nodes) = crate::open_run(&pipeline, base, &req.out, progress)?;
    let root = folder.root.clone();
    let shards: std::collections::BTreeMap<String, u32> = pipeline
        .used_traversals()
        .into_iter()
        .map(|t| {
            let frames = estimate_frames(&pipeline.inputs[&t].files(), &pipeline.inputs[&t].topics);
            let k = frames
                .div_ceil(u64::from(options.shard_frames))
                .clamp(1, 4096) as u32;
            (t, k)
        })
        .collect();
    let plan = tasks_of(
        &nodes,
        |t| shards.get(t).copied().unwrap_or(1),
        options.shard_frames,
    );
    let state = root.join(STATE);
    crate::create_dir_all(&state)?;
    write_atomic(
        &TaskPlan::path(&root),
        serde_json::to_string_pretty(&plan)?.as_bytes(),
    )?;

    let outcomes = match drive(&root, &plan, options, progress) {
        Ok(o) => o,
        Err(e) => {
            // A run that finished no task leaves no task state behind: a refused first run
            // leaves no run folder (what a task finished stays, to resume from).
            if !any_task_finished(&state) {
                return Err(remove_state(&state, e));
            }
            return Err(e);
        }
    };

    // Every task reported success: each node's record, with its files checked against it,
    // goes into the manifest; a node without one fails the run.
    let records = crate::tasks::Records::open(&root)?;
    let mut reports = Vec::new();
    for n in &nodes {
        let rec = records.node(&n.name)?.ok_or_else(|| Error::NoRecord {
            node: n.name.clone(),
            records: root.join(STATE).join("records"),
        })?;
        let outcome = outcomes.iter().find(|o| o.task == n.name);
        reports.push(NodeReport {
            name: n.name.clone(),
            stage: n.stage.name().to_owned(),
            status: match outcome.map(|o| o.status.as_str()) {
                Some("computed") => NodeStatus::Computed,
                _ => NodeStatus::Reused,
            },
            rows: rec.rows,
            wall_s: rec.wall_s,
        });
        folder.record(&n.name, rec)?;
    }
    // The run is in the manifest; the tasks' state is not needed any more.
    remove_dir_all(&state)?;
    let mut tasks = std::collections::BTreeMap::new();
    for t in &plan.tasks {
        *tasks.entry(t.work.kind().to_owned()).or_insert(0) += 1;
    }
    Ok(RunReport {
        tasks: Some(tasks),
        metrics: read_metrics_json(&root).unwrap_or_default(),
        run: root,
        nodes: reports,
    })
}

/// `std::fs::remove_dir_all`, its error naming the folder.
fn remove_dir_all(dir: &Path) -> Result<()> {
    std::fs::remove_dir_all(dir).map_err(|source| Error::Remove {
        path: dir.to_path_buf(),
        source,
    })
}

/// Removes the task state of a run that finished nothing; the driver's log, which the error
/// names, is kept in the temporary folder (the error then names it there).
fn remove_state(state: &Path, mut e: Error) -> Error {
    let log = state.join("driver.log");
    if std::fs::metadata(&log).is_ok_and(|m| m.len() > 0) {
        let kept = std::env::temp_dir().join(format!("larc-ray-driver.{}.log", std::process::id()));
        if std::fs::copy(&log, &kept).is_ok() {
            // Only the errors that quote the log ([`log_tail`]) name it.
            if let Error::ConnectTimeout { log: tail, .. }
            | Error::RayFailed { log: tail, .. }
            | Error::DriverExited { log: tail, .. }
            | Error::DriverUnfinished { log: tail, .. } = &mut e
            {
                *tail = tail.replace(&log.display().to_string(), &kept.display().to_string());
            }
        }
    }
    let _ = std::fs::remove_dir_all(state);
    e
}

/// Whether a task of the run in `state` has a record (node or shard): its output is worth
/// keeping for a rerun.
fn any_task_finished(state: &Path) -> bool {
    ["records", "shards"].iter().any(|d| {
        std::fs::read_dir(state.join(d))
            .map(|mut entries| entries.next().is_some())
            .unwrap_or(false)
    })
}

/// Frames a traversal is expected to have, for cutting it into shards: the image messages of
/// its recordings (from their summaries), or the image files of its folders. Only an estimate:
/// the shards' ranges are cut from the real frame counts when the tasks run.
fn estimate_frames(files: &[PathBuf], topics: &[String]) -> u64 {
    files
        .iter()
        .map(|f| {
            if f.is_dir() {
                return std::fs::read_dir(f).map_or(0, |d| d.count() as u64);
            }
            match larc_ingest::mcap_source::summarize(f) {
                Ok(s) => s
                    .channels
                    .iter()
                    .filter(|c| topics.is_empty() || topics.contains(&c.topic))
                    .map(|c| c.messages)
                    .max()
                    .unwrap_or(0),
                Err(_) => 0,
            }
        })
        .sum()
}

/// One JSON line of the driver.
#[derive(Debug, serde::Deserialize)]
struct Event {
    event: String,
    #[serde(default)]
    task: Option<String>,
    #[serde(default)]
    tasks: Option<u64>,
    #[serde(default)]
    nodes: Option<Vec<String>>,
    #[serde(default)]
    node: Option<String>,
    #[serde(default)]
    attempts: Option<u64>,
    #[serde(default)]
    stdout: Option<String>,
    #[serde(default)]
    stderr: Option<String>,
    #[serde(default)]
    error: Option<String>,
    #[serde(default)]
    because: Option<String>,
}

/// Runs the driver over the plan's tasks; the outcomes of the tasks that finished.
fn drive(
    root: &Path,
    plan: &TaskPlan,
    options: &RayOptions,
    progress: &Progress,
) -> Result<Vec<TaskOutcome>> {
    let state = root.join(STATE);
    // Attempt markers count this run's attempts only.
    let attempts = state.join("attempts");
    if attempts.exists() {
        remove_dir_all(&attempts)?;
    }
    let larc = match &options.larc {
        Some(p) => p.clone(),
        None => std::env::current_exe().map_err(Error::CurrentExe)?,
    };
    let driver_plan = write_driver_plan(root, &state, plan, &larc)?;
    let driver = state.join("larc_ray_driver.py");
    write_atomic(&driver, DRIVER.as_bytes())?;
    let python = options
        .python
        .clone()
        .or_else(|| std::env::var_os("LARC_RAY_PYTHON").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("python3"));
    let mut cmd = Command::new(&python);
    cmd.arg(&driver).arg(&driver_plan);
    // A local cluster's sockets live under its temporary folder, whose path must stay short.
    let local_tmp = if options.address.is_none() {
        Some(
            tempfile::Builder::new()
                .prefix("larc-ray.")
                .tempdir_in("/tmp")
                .map_err(Error::RayTempFolder)?,
        )
    } else {
        None
    };
    match (&options.address, &local_tmp) {
        (Some(a), _) => {
            cmd.arg("--address").arg(a);
        }
        (None, Some(t)) => {
            cmd.arg("--temp-dir").arg(t.path());
        }
        (None, None) => {}
    }
    if options.retry_failed > 0 {
        cmd.arg("--retry-failed")
            .arg(options.retry_failed.to_string());
    }
    let log_path = state.join("driver.log");
    let log = std::fs::File::create(&log_path).map_err(|source| Error::CreateDriverLog {
        path: log_path.clone(),
        source,
    })?;
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(log)
        .spawn()
        .map_err(|source| Error::StartDriver {
            python: python.clone(),
            source,
        })?;
    let stdout = child.stdout.take().ok_or(Error::NoDriverOutput)?;
    // The driver's lines arrive on a channel, so that every wait below has a bound.
    let (tx, rx) = mpsc::channel::<std::io::Result<String>>();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let end = line.is_err();
            if tx.send(line).is_err() || end {
                return;
            }
        }
    });
    let target = options.address.as_deref().map_or_else(
        || "a local Ray cluster".to_owned(),
        |a| format!("Ray at {a}"),
    );
    progress.note(&format!(
        "ray: reaching {target} with {} (waiting up to {:.0} s for the run to start)",
        python.display(),
        options.connect_timeout.as_secs_f64()
    ));
    let started = Instant::now();
    let mut events = DriverEvents::default();
    let mut quiet_since = Instant::now();
    loop {
        match rx.recv_timeout(Duration::from_secs(1)) {
            Ok(line) => {
                let line = match line {
                    Ok(l) => l,
                    Err(e) => {
                        let _ = child.kill();
                        let _ = child.wait();
                        return Err(Error::ReadDriverOutput(e));
                    }
                };
                if let Ok(e) = serde_json::from_str::<Event>(&line) {
                    events.handle(e, options, progress);
                    quiet_since = Instant::now();
                }
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
            Err(mpsc::RecvTimeoutError::Timeout) => {
                if !events.started && started.elapsed() >= options.connect_timeout {
                    let _ = child.kill();
                    let _ = child.wait();
                    progress.finish();
                    return Err(Error::ConnectTimeout {
                        target,
                        seconds: options.connect_timeout.as_secs_f64(),
                        answered: events.connecting,
                        python,
                        log: log_tail(&log_path),
                    });
                }
                if events.started && quiet_since.elapsed() >= Duration::from_secs(60) {
                    progress.note(&format!(
                        "ray: still waiting for {} running task(s): {}",
                        events.running.len(),
                        events
                            .running
                            .iter()
                            .take(5)
                            .cloned()
                            .collect::<Vec<_>>()
                            .join(", ")
                    ));
                    quiet_since = Instant::now();
                }
            }
        }
    }
    let status = child.wait().map_err(Error::WaitDriver)?;
    progress.finish();
    let DriverEvents {
        outcomes,
        failures,
        fatal,
        started: driver_started,
        finished,
        ..
    } = events;
    if let Some(error) = fatal {
        return Err(Error::RayFailed {
            error,
            log: log_tail(&log_path),
        });
    }
    if !failures.is_empty() {
        return Err(Error::TasksFailed { failures });
    }
    if !status.success() {
        return Err(Error::DriverExited {
            status,
            log: log_tail(&log_path),
        });
    }
    if !driver_started || !finished {
        return Err(Error::DriverUnfinished {
            python,
            reached: driver_started,
            log: log_tail(&log_path),
        });
    }
    Ok(outcomes)
}

/// The lines of the driver's log that say what went wrong (Ray's errors, a Python traceback),
/// or its last lines, for an error message that names the cause; with the log's path.
fn log_tail(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    let telling: Vec<&str> = lines
        .iter()
        .copied()
        // Ray says on every start that it found no route to a public resolver: not a cause.
        .filter(|l| !l.contains("Failed to determine local IP"))
        .filter(|l| {
            let l = l.to_ascii_lowercase();
            [
                "error",
                "failed",
                "exception",
                "died",
                "check failed",
                "gcs",
                "refused",
            ]
            .iter()
            .any(|w| l.contains(w))
        })
        .collect();
    let picked = if telling.is_empty() { &lines } else { &telling };
    let tail: Vec<&str> = picked.iter().rev().take(5).rev().copied().collect();
    if tail.is_empty() {
        String::new()
    } else {
        format!(
            "\n  driver log {}:\n    {}",
            path.display(),
            tail.iter()
                .map(|l| l.chars().take(300).collect::<String>())
                .collect::<Vec<_>>()
                .join("\n    ")
        )
    }
}

/// Writes the driver's plan: every task with its dependencies and the `larc task` command
/// line that runs it. Returns the plan's path.
fn write_driver_plan(root: &Path, state: &Path, plan: &TaskPlan, larc: &Path) -> Result<PathBuf> {
    let tasks: Vec<serde_json::Value> = plan
        .tasks
        .iter()
        .map(|t| {
            // A shard computes with one thread: Ray runs one task per CPU. A whole stage
            // (vocabulary, index, filter, metrics) uses the node's cores.
            let threads = match t.work {
                crate::tasks::Work::Node { .. } => "0",
                _ => "1",
            };
            serde_json::json!({
                "id": t.id,
                "deps": t.deps,
                "argv": [larc, "task", root, t.id, "--threads", threads, "-q"],
                "cwd": root,
            })
        })
        .collect();
    let driver_plan = state.join("driver_plan.json");
    write_atomic(
        &driver_plan,
        serde_json::to_string(&serde_json::json!({"state": state, "tasks": tasks}))?.as_bytes(),
    )?;
    Ok(driver_plan)
}

/// What the driver's events said so far: the outcomes of finished tasks, the tasks that did
/// not finish and why, and an error that ended the whole run.
#[derive(Default)]
struct DriverEvents {
    outcomes: Vec<TaskOutcome>,
    failures: Vec<String>,
    fatal: Option<String>,
    /// The driver answered (`connecting`: the address is a Ray head), reached the cluster
    /// (`start`) and ran every task (`finished`).
    connecting: bool,
    started: bool,
    finished: bool,
    /// Tasks submitted and not yet done, failed or skipped.
    running: std::collections::BTreeSet<String>,
}

impl DriverEvents {
    /// Takes one event into account, reporting it on `progress`.
    fn handle(&mut self, e: Event, options: &RayOptions, progress: &Progress) {
        let task = e.task.clone().unwrap_or_default();
        if matches!(e.event.as_str(), "done" | "failed" | "skipped") {
            self.running.remove(&task);
        }
        match e.event.as_str() {
            "connecting" => self.connecting = true,
            "submitted" => {
                self.running.insert(task);
            }
            "finished" => self.finished = true,
            "start" => {
                self.started = true;
                let nodes = e.nodes.as_ref().map_or(0, Vec::len);
                progress.note(&format!(
                    "ray: {} tasks on {nodes} node(s) ({})",
                    e.tasks.unwrap_or(0),
                    options.address.as_deref().unwrap_or("a local cluster")
                ));
                progress.start("tasks", e.tasks.unwrap_or(0));
            }
            "done" => {
                progress.inc(1);
                let outcome: Option<TaskOutcome> = e
                    .stdout
                    .as_deref()
                    .and_then(|s| s.lines().rev().find_map(|l| serde_json::from_str(l).ok()));
                if let Some(o) = outcome.as_ref().filter(|o| !is_shard(&o.task)) {
                    progress.note(&format!(
                        "{}: {} on node {} ({} rows{})",
                        o.task,
                        o.status,
                        e.node.as_deref().map_or("?", |n| &n[..n.len().min(8)]),
                        o.rows,
                        match e.attempts {
                            Some(a) if a > 1 => format!(", attempt {a}"),
                            _ => String::new(),
                        }
                    ));
                }
                self.outcomes.extend(outcome);
            }
            "failed" => {
                progress.inc(1);
                let why = e
                    .stderr
                    .as_deref()
                    .map(str::trim)
                    .filter(|s| !s.is_empty())
                    .or(e.error.as_deref())
                    .unwrap_or("no reason given")
                    .to_owned();
                progress.note(&format!("task {task} failed: {why}"));
                self.failures.push(format!("{task}: {why}"));
            }
            "skipped" => {
                progress.inc(1);
                self.failures.push(format!(
                    "{task}: not run, because {} failed",
                    e.because.as_deref().unwrap_or("a task it needs")
                ));
            }
            "error" => self.fatal = e.error.clone(),
            "interrupted" => {
                self.fatal =
                    Some("interrupted; the finished tasks are kept, a rerun resumes".to_owned())
            }
            _ => {}
        }
    }
}

/// Whether a task id names a shard (`frontend/<t>/<k>`, `words/<t>/<k>`, `scores/<q>/<k>`):
/// traversal names have no `/`, node names at most one.
fn is_shard(id: &str) -> bool {
    id.matches('/').count() >= 2
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_refused_first_run_keeps_the_driver_log_it_quotes() {
        let tmp = tempfile::tempdir().unwrap();
        let state = tmp.path().join(STATE);
        std::fs::create_dir_all(&state).unwrap();
        let log = state.join("driver.log");
        std::fs::write(&log, "ray.exceptions.RaySystemError: the GCS refused\n").unwrap();
        let e = remove_state(
            &state,
            Error::RayFailed {
                error: "cannot connect".into(),
                log: log_tail(&log),
            },
        );
        assert!(!state.exists());
        let text = e.to_string();
        let kept = std::env::temp_dir().join(format!("larc-ray-driver.{}.log", std::process::id()));
        assert!(
            text.starts_with("Ray: cannot connect\n  driver log "),
            "{text}"
        );
        assert!(text.contains(&kept.display().to_string()), "{text}");
        assert!(!text.contains(&log.display().to_string()), "{text}");
        assert!(text.ends_with("the GCS refused"), "{text}");
        let _ = std::fs::remove_file(kept);
    }
}
