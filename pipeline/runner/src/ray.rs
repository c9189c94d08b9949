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

use anyhow::{Context, bail};

use crate::tasks::{STATE, TaskOutcome, TaskPlan, tasks_of};
use crate::{NodeReport, NodeStatus, RunReport, RunRequest, read_metrics_json, resolve_pipeline};
use larc_io::progress::Progress;
use larc_io::run_folder::write_atomic;
use larc_kernels::batches::FRAME_BATCH;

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
}

impl Default for RayOptions {
    fn default() -> Self {
        RayOptions {
            address: None,
            python: None,
            larc: None,
            shard_frames: DEFAULT_SHARD_FRAMES,
            retry_failed: 0,
        }
    }
}

/// Runs a pipeline on Ray into the run folder `req.out`.
pub fn run(
    req: &RunRequest,
    base: &Path,
    options: &RayOptions,
    progress: &Progress,
) -> anyhow::Result<RunReport> {
    if !req.from.is_empty() {
        bail!("--from copies artifacts of another run folder; use it with the local engine");
    }
    if options.shard_frames == 0 || !(options.shard_frames as usize).is_multiple_of(FRAME_BATCH) {
        bail!(
            "--shard-frames {}: shards are whole read batches of {FRAME_BATCH} frames; give a multiple of {FRAME_BATCH}",
            options.shard_frames
        );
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
    std::fs::create_dir_all(&state)
        .with_context(|| format!("{}: cannot create", state.display()))?;
    write_atomic(
        &TaskPlan::path(&root),
        serde_json::to_string_pretty(&plan)?.as_bytes(),
    )?;

    let outcomes = drive(&root, &plan, options, progress)?;

    // Every node finished: its task's record goes into the manifest.
    let records = crate::tasks::Records::open(&root)?;
    let mut reports = Vec::new();
    for n in &nodes {
        let rec = records.node(&n.name)?.with_context(|| {
            format!(
                "{}: every task finished but this artifact has no current record",
                n.name
            )
        })?;
        let outcome = outcomes.iter().find(|o| o.task == n.name);
        reports.push(NodeReport {
            name: n.name.clone(),
            stage: n.stage.to_owned(),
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
    std::fs::remove_dir_all(&state)
        .with_context(|| format!("{}: cannot remove", state.display()))?;
    Ok(RunReport {
        metrics: read_metrics_json(&root).unwrap_or_default(),
        run: root,
        nodes: reports,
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
            match larc_io::mcap_source::summarize(f) {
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
) -> anyhow::Result<Vec<TaskOutcome>> {
    let state = root.join(STATE);
    // Attempt markers count this run's attempts only.
    let attempts = state.join("attempts");
    if attempts.exists() {
        std::fs::remove_dir_all(&attempts)
            .with_context(|| format!("{}: cannot remove", attempts.display()))?;
    }
    let larc = match &options.larc {
        Some(p) => p.clone(),
        None => std::env::current_exe().context("the path of this larc binary")?,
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
                .context("a temporary folder for a local Ray cluster")?,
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
    let log = std::fs::File::create(&log_path)
        .with_context(|| format!("{}: cannot create", log_path.display()))?;
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(log)
        .spawn()
        .with_context(|| {
            format!(
                "cannot start the Ray driver with `{}`: install Ray for it (`python3 -m venv V && V/bin/pip install ray==2.61.0`) and give it with --ray-python V/bin/python or LARC_RAY_PYTHON",
                python.display()
            )
        })?;
    let stdout = child.stdout.take().context("the Ray driver's output")?;
    let mut events = DriverEvents::default();
    for line in BufReader::new(stdout).lines() {
        let line = line.context("reading the Ray driver's output")?;
        let Ok(e) = serde_json::from_str::<Event>(&line) else {
            continue;
        };
        events.handle(e, options, progress);
    }
    let status = child.wait().context("waiting for the Ray driver")?;
    progress.finish();
    let DriverEvents {
        outcomes,
        failures,
        fatal,
    } = events;
    if let Some(e) = fatal {
        bail!("Ray: {e} (driver log: {})", log_path.display());
    }
    if !failures.is_empty() {
        bail!(
            "{} task(s) did not finish; the finished ones are kept and a rerun resumes from them:\n  {}",
            failures.len(),
            failures.join("\n  ")
        );
    }
    if !status.success() {
        bail!(
            "the Ray driver exited with {status} (driver log: {})",
            log_path.display()
        );
    }
    Ok(outcomes)
}

/// Writes the driver's plan: every task with its dependencies and the `larc task` command
/// line that runs it. Returns the plan's path.
fn write_driver_plan(
    root: &Path,
    state: &Path,
    plan: &TaskPlan,
    larc: &Path,
) -> anyhow::Result<PathBuf> {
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
}

impl DriverEvents {
    /// Takes one event into account, reporting it on `progress`.
    fn handle(&mut self, e: Event, options: &RayOptions, progress: &Progress) {
        let task = e.task.clone().unwrap_or_default();
        match e.event.as_str() {
            "start" => {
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
