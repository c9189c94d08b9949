//! `larc run`, `larc stage` and `larc compare`: whole pipelines into run folders, one stage
//! again, and two runs side by side.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use larc_io::progress::Progress;
use larc_runner::{RunReport, RunRequest};

/// `larc run PIPELINE.toml --out RUN_DIR [--set stage.param=value]... [--from RUN_DIR]`
#[derive(clap::Args, Debug)]
pub struct RunArgs {
    /// The pipeline file (optional with --from: then the earlier run's pipeline is used).
    pub pipeline: Option<PathBuf>,
    /// The run folder to write (created; reruns reuse what is current).
    #[arg(long)]
    pub out: PathBuf,
    /// Override a parameter: stage.param=value (TOML value), repeatable.
    #[arg(long = "set")]
    pub sets: Vec<String>,
    /// The evidence to localise with, instead of the pipeline file's `profile`: fused (the
    /// default: shift-HOG, regional and TF-IDF words, fused and calibrated per run), robust
    /// (the two whole-image channels alone), thesis (the thesis exactly), baseline (SeqSLAM).
    #[arg(long, value_enum)]
    pub profile: Option<ProfileArg>,
    /// Reuse the artifacts of another run whose inputs and parameters are unchanged (repeatable).
    #[arg(long)]
    pub from: Vec<PathBuf>,
    /// Print a JSON summary.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub engine: EngineArgs,
}

/// `--profile` (and `larc bench quality --profiles`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ProfileArg {
    Robust,
    Thesis,
    Baseline,
    Fused,
}

impl ProfileArg {
    /// The pipeline file's name of the profile.
    pub fn name(self) -> &'static str {
        use larc_config::Profile;
        match self {
            ProfileArg::Robust => Profile::Robust,
            ProfileArg::Thesis => Profile::Thesis,
            ProfileArg::Baseline => Profile::Baseline,
            ProfileArg::Fused => Profile::Fused,
        }
        .name()
    }
}

/// Where a run's work is done.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Engine {
    /// Threads of this process (the default).
    Local,
    /// A Ray cluster: one task per shard, each running `larc task` on a node of the cluster.
    Ray,
}

/// `--engine` and its options.
#[derive(clap::Args, Debug)]
pub struct EngineArgs {
    /// Where the work is done: local (this process) or ray (a Ray cluster).
    #[arg(long, value_enum, default_value = "local")]
    pub engine: Engine,
    /// Ray: the head of a running cluster (HOST:PORT); without it a local cluster is started
    /// for the run.
    #[arg(long, value_name = "HOST:PORT")]
    pub address: Option<String>,
    /// Ray: the Python that has Ray installed (default: $LARC_RAY_PYTHON, else python3).
    #[arg(long, value_name = "PYTHON")]
    pub ray_python: Option<PathBuf>,
    /// Ray: the larc binary the tasks run, at the same path on every node (default: this one).
    #[arg(long, value_name = "PATH")]
    pub larc_bin: Option<PathBuf>,
    /// Ray: frames per shard of the per-frame and per-query stages (a multiple of 32).
    #[arg(long, value_name = "N")]
    pub shard_frames: Option<u32>,
    /// Ray: retries of a task whose larc failed (a task whose node died is always retried).
    #[arg(long, value_name = "N")]
    pub retry_failed: Option<u32>,
    /// Ray: give up after this many seconds without reaching the cluster (or starting a local
    /// one), saying what was waited for (default 60).
    #[arg(long, value_name = "S", value_parser = parse_seconds)]
    pub connect_timeout: Option<std::time::Duration>,
}

fn parse_seconds(s: &str) -> Result<std::time::Duration, String> {
    s.trim_end_matches('s')
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite() && *v > 0.0 && *v < 1e9)
        .map(std::time::Duration::from_secs_f64)
        .ok_or_else(|| format!("`{s}` is not a positive number of seconds"))
}

impl EngineArgs {
    /// The Ray options, or an error naming a Ray option given with the local engine.
    fn ray(&self) -> anyhow::Result<Option<larc_runner::ray::RayOptions>> {
        if self.engine == Engine::Local {
            let given = [
                ("--address", self.address.is_some()),
                ("--ray-python", self.ray_python.is_some()),
                ("--larc-bin", self.larc_bin.is_some()),
                ("--shard-frames", self.shard_frames.is_some()),
                ("--retry-failed", self.retry_failed.is_some()),
                ("--connect-timeout", self.connect_timeout.is_some()),
            ];
            if let Some((flag, _)) = given.iter().find(|(_, g)| *g) {
                anyhow::bail!("{flag} is an option of the Ray engine; add --engine ray");
            }
            return Ok(None);
        }
        let d = larc_runner::ray::RayOptions::default();
        Ok(Some(larc_runner::ray::RayOptions {
            address: self.address.clone(),
            python: self.ray_python.clone(),
            larc: self.larc_bin.clone(),
            shard_frames: self.shard_frames.unwrap_or(d.shard_frames),
            retry_failed: self.retry_failed.unwrap_or(d.retry_failed),
            connect_timeout: self.connect_timeout.unwrap_or(d.connect_timeout),
        }))
    }
}

/// `larc task RUN_DIR TASK`
#[derive(clap::Args, Debug)]
pub struct TaskArgs {
    /// The run folder (the same path on every machine of the cluster).
    pub run: PathBuf,
    /// The task's id in the run's plan (`RUN/.larc/plan.json`), e.g. `frontend/day_left/0`.
    pub task: String,
}

/// `larc stage NAME --run RUN_DIR`
#[derive(clap::Args, Debug)]
pub struct StageArgs {
    /// The stage, by its name or an alias (`larc stage nosuch --run RUN` lists them all).
    pub name: String,
    /// The run folder.
    #[arg(long)]
    pub run: PathBuf,
    /// Override a parameter of the run's pipeline for this rerun: stage.param=value.
    #[arg(long = "set")]
    pub sets: Vec<String>,
    #[arg(long)]
    pub json: bool,
}

/// `larc compare RUN_A RUN_B [--json]`
#[derive(clap::Args, Debug)]
pub struct CompareArgs {
    pub a: PathBuf,
    pub b: PathBuf,
    #[arg(long)]
    pub json: bool,
}

fn print_report(r: &RunReport, json: bool) -> anyhow::Result<()> {
    if json {
        outln!("{}", serde_json::to_string_pretty(r)?);
        return Ok(());
    }
    let computed = r
        .nodes
        .iter()
        .filter(|n| n.status == larc_runner::NodeStatus::Computed)
        .count();
    outln!(
        "run folder {}: {} artifacts, {computed} computed, {} reused or copied",
        r.run.display(),
        r.nodes.len(),
        r.nodes.len() - computed
    );
    for (q, m) in r.metrics["lar"].as_object().into_iter().flatten() {
        let f = |k: &str| {
            m[k].as_f64()
                .map(|v| format!("{v:.3}"))
                .unwrap_or_else(|| "-".into())
        };
        outln!(
            "LA-R  {q}: Recall@1 {}  Recall@5 {}  ROC AUC {}  PR AUC {}",
            f("recall_at_1"),
            f("recall_at_5"),
            f("roc_auc"),
            f("pr_auc")
        );
        print_warnings(&m["warnings"]);
    }
    for (q, m) in r.metrics["larc"].as_object().into_iter().flatten() {
        let step = |k: &str, i: usize| {
            m[k].get(i)
                .and_then(|v| v.as_f64())
                .map(|v| format!("{v:.3}"))
                .unwrap_or_else(|| "-".into())
        };
        outln!(
            "LA-RC {q}: Recall@1 {:.3} (LA-R {:.3}); multistart accuracy at steps 1/4/10: {}/{}/{}; mean entropy {}/{}/{} bits",
            m["recall_at_1"].as_f64().unwrap_or(f64::NAN),
            m["lar_recall_at_1"].as_f64().unwrap_or(f64::NAN),
            step("accuracy", 0),
            step("accuracy", 3),
            step("accuracy", 9),
            step("mean_entropy", 0),
            step("mean_entropy", 3),
            step("mean_entropy", 9)
        );
        print_warnings(&m["warnings"]);
    }
    if r.metrics["kidnap"]["warnings"].is_array() {
        outln!("kidnapping:");
        print_warnings(&r.metrics["kidnap"]["warnings"]);
    }
    Ok(())
}

/// The reasons a line of numbers above measures nothing (`warnings` of metrics.json), under it.
pub(crate) fn print_warnings(w: &serde_json::Value) {
    for w in w
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|w| w.as_str())
    {
        outln!("      NOT A MEASUREMENT: {w}");
    }
}

pub fn run(a: RunArgs, progress: &Progress) -> anyhow::Result<()> {
    let ray = a.engine.ray()?;
    let created = !a.out.exists();
    let out = a.out.clone();
    // Where the pipeline file's relative paths and --out are resolved from; the working
    // directory is never changed.
    let base = std::env::current_dir()?;
    let mut sets = a.sets;
    if let Some(p) = a.profile {
        sets.push(format!("profile={}", p.name()));
    }
    let req = RunRequest {
        pipeline: a.pipeline,
        out: a.out,
        sets,
        from: a.from,
        force_stage: None,
    };
    let result = match ray {
        Some(options) => larc_runner::ray::run(&req, &base, &options, progress),
        None => larc_runner::run(&req, &base, progress),
    };
    match result {
        Ok(report) => print_report(&report, a.json),
        Err(e) => {
            // A run folder this run made and completed nothing in is removed again: a refused
            // or failed first run leaves no empty or half-made folder (one with complete
            // artifacts stays, to resume from; the lock is gone with the run either way).
            if created {
                remove_unfinished_run_folder(&out);
            }
            Err(e.into())
        }
    }
}

/// Removes what a run puts in a new run folder before its first artifact (pipeline.toml, an
/// empty manifest, empty table folders), and the folder if that empties it. Files it does not
/// know are left, and so is the folder then.
fn remove_unfinished_run_folder(root: &Path) {
    if larc_io::run_folder::RunFolder::read_manifest(root).is_ok_and(|m| !m.artifacts.is_empty()) {
        return;
    }
    for name in [
        "pipeline.toml",
        larc_io::run_folder::MANIFEST,
        larc_io::run_folder::LOCK,
    ] {
        let _ = std::fs::remove_file(root.join(name));
    }
    if let Ok(entries) = std::fs::read_dir(root) {
        for e in entries.flatten() {
            if e.path().is_dir() {
                let _ = std::fs::remove_dir(e.path());
            }
        }
    }
    let _ = std::fs::remove_dir(root);
}

/// `larc task`: one task of a distributed run, run where the engine put it. Prints what it did
/// as one JSON line.
pub fn task(a: TaskArgs, progress: &Progress) -> anyhow::Result<()> {
    let run = a
        .run
        .canonicalize()
        .with_context(|| format!("{}: not a run folder", a.run.display()))?;
    let outcome = larc_runner::tasks::run_task(&run, &a.task, progress)?;
    outln!("{}", serde_json::to_string(&outcome)?);
    Ok(())
}

pub fn stage(a: StageArgs, progress: &Progress) -> anyhow::Result<()> {
    larc_runner::StageId::parse(&a.name)?;
    let run = a
        .run
        .canonicalize()
        .with_context(|| format!("{}: not a run folder", a.run.display()))?;
    let pipeline = run.join("pipeline.toml");
    if !pipeline.is_file() {
        anyhow::bail!("{}: not a run folder (no pipeline.toml)", run.display());
    }
    let base = std::env::current_dir()?;
    let req = RunRequest {
        pipeline: Some(pipeline),
        out: run,
        sets: a.sets,
        from: Vec::new(),
        force_stage: Some(a.name),
    };
    let report = larc_runner::run(&req, &base, progress)?;
    print_report(&report, a.json)
}

/// Leaves of a JSON value, by dotted path: short lists of numbers element by element (so that
/// a metric per step or a band weight compares as a number), any other list as one value.
fn leaves(prefix: &str, v: &serde_json::Value, out: &mut BTreeMap<String, serde_json::Value>) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, v) in m {
                leaves(
                    &if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    },
                    v,
                    out,
                );
            }
        }
        serde_json::Value::Array(a) if a.iter().all(|x| x.is_number()) && a.len() <= 32 => {
            for (i, x) in a.iter().enumerate() {
                out.insert(format!("{prefix}[{i}]"), x.clone());
            }
        }
        other => {
            out.insert(prefix.to_owned(), other.clone());
        }
    }
}

fn read_json(path: &Path) -> anyhow::Result<serde_json::Value> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))
}

fn read_params(run: &Path) -> anyhow::Result<serde_json::Value> {
    let path = run.join("pipeline.toml");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("{}: not a run folder (no pipeline.toml)", run.display()))?;
    let t: toml::Table = toml::from_str(&text).with_context(|| path.display().to_string())?;
    Ok(serde_json::to_value(t)?)
}

/// `metrics.json` of run folder `run`, checked against the run's manifest first: a number
/// edited after the run is not the run's.
fn read_run_metrics(run: &Path) -> anyhow::Result<serde_json::Value> {
    let manifest = larc_io::run_folder::RunFolder::read_manifest(run)?;
    larc_io::run_folder::verify_files(run, &manifest, &["metrics.json".to_owned()])?;
    read_json(&run.join("metrics.json"))
}

pub fn compare(a: CompareArgs) -> anyhow::Result<()> {
    let (mut pa, mut pb, mut ma, mut mb) = (
        BTreeMap::new(),
        BTreeMap::new(),
        BTreeMap::new(),
        BTreeMap::new(),
    );
    leaves("", &read_params(&a.a)?, &mut pa);
    leaves("", &read_params(&a.b)?, &mut pb);
    leaves("", &read_run_metrics(&a.a)?, &mut ma);
    leaves("", &read_run_metrics(&a.b)?, &mut mb);
    let keys = |x: &BTreeMap<String, serde_json::Value>,
                y: &BTreeMap<String, serde_json::Value>|
     -> Vec<String> {
        let mut k: Vec<String> = x.keys().chain(y.keys()).cloned().collect();
        k.sort();
        k.dedup();
        k
    };
    let params: Vec<serde_json::Value> = keys(&pa, &pb)
        .into_iter()
        .filter(|k| pa.get(k) != pb.get(k))
        .map(|k| serde_json::json!({"param": k, "a": pa.get(&k), "b": pb.get(&k)}))
        .collect();
    let metrics: Vec<serde_json::Value> = keys(&ma, &mb)
        .into_iter()
        .filter(|k| ma.get(k).is_some_and(|v| v.is_number()) || mb.get(k).is_some_and(|v| v.is_number()))
        .map(|k| {
            let (x, y) = (ma.get(&k).and_then(|v| v.as_f64()), mb.get(&k).and_then(|v| v.as_f64()));
            serde_json::json!({"metric": k, "a": x, "b": y, "difference": x.zip(y).map(|(x, y)| y - x)})
        })
        .collect();
    if a.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({"a": a.a, "b": a.b, "params": params, "metrics": metrics})
            )?
        );
        return Ok(());
    }
    outln!("A: {}\nB: {}\n", a.a.display(), a.b.display());
    outln!("parameters that differ:");
    if params.is_empty() {
        outln!("  (none)");
    }
    for p in &params {
        outln!(
            "  {:<40} A {}  B {}",
            p["param"].as_str().unwrap_or(""),
            p["a"],
            p["b"]
        );
    }
    outln!("\n{:<56} {:>10} {:>10} {:>10}", "metric", "A", "B", "B - A");
    for m in &metrics {
        let f = |v: &serde_json::Value| {
            v.as_f64()
                .map(|x| format!("{x:.4}"))
                .unwrap_or_else(|| "-".into())
        };
        outln!(
            "{:<56} {:>10} {:>10} {:>10}",
            m["metric"].as_str().unwrap_or(""),
            f(&m["a"]),
            f(&m["b"]),
            f(&m["difference"])
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every parameter is a leaf `larc compare` can list, whatever its type: lists of names
    /// and long numeric lists are one value each (a change anywhere in them shows), short
    /// numeric lists element by element.
    #[test]
    fn every_parameter_is_a_leaf_whatever_its_type() {
        let long: Vec<u32> = (0..40).collect();
        let v = serde_json::json!({
            "tfidf": {"channels": ["colour", "edge"], "norm": "thesis"},
            "hmm": {"transition": [0.25, 0.5, 0.25]},
            "metrics": {"ks": long},
            "roles": {"queries": ["day_right"]},
        });
        let mut out = BTreeMap::new();
        leaves("", &v, &mut out);
        assert_eq!(out["tfidf.channels"], serde_json::json!(["colour", "edge"]));
        assert_eq!(out["hmm.transition[1]"], serde_json::json!(0.5));
        assert_eq!(out["metrics.ks"].as_array().map(Vec::len), Some(40));
        assert_eq!(out["roles.queries"], serde_json::json!(["day_right"]));
        let mut other = v.clone();
        other["tfidf"]["channels"] = serde_json::json!(["edge"]);
        let mut out2 = BTreeMap::new();
        leaves("", &other, &mut out2);
        assert_ne!(out["tfidf.channels"], out2["tfidf.channels"]);
    }
}
