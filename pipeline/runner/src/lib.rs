//! `larc run`: the whole graph, decode → keypoints → histograms → vocabulary → words → index →
//! scores → posteriors → metrics, into a run folder, recomputing only what changed.
//!
//! Every artifact is a node with a key (stage, parameters, input identities; see
//! [`larc_io::run_folder`]). A node whose key matches the run folder's manifest and whose file is
//! intact is reused; with `--from RUN`, a node whose key matches RUN's manifest is copied from
//! there; anything else is computed. Nodes run one after another, each using all cores, and the
//! manifest is saved after every node, so a run that is interrupted resumes from the last
//! complete node.
//!
//! The run root is a value ([`RunRequest::out`]); nothing changes the working directory.
//! Artifacts name their inputs by paths relative to the run folder
//! ([`larc_io::tables::Input::in_run`]), so the same inputs and parameters give byte-identical
//! tables in any run folder.
//!
//! - [`pipeline_file`], [`plan`]: the pipeline file and the nodes of a run (artifact, stage,
//!   parameters, inputs, extra files), from `larc-config`.
//! - [`compute`]: what each node computes, by calling its kernel.
//! - [`ray`], [`tasks`]: the Ray engine: the plan as tasks (shards and merges), each run by
//!   `larc task` on a node of the cluster, merged into tables identical to a local run's.
//! - [`demo`]: `larc demo`, the thesis' experiments on synthetic data.
//! - [`live`]: live localisation against a run's map, one frame at a time, without a transport
//!   (`larc localize` and the Python package call it).
//! - [`Error`]: why any of these stopped, naming the file, node, task or shard.

pub mod compute;
pub mod demo;
mod error;
pub mod live;
/// Pipeline files and their plans (the `larc-config` crate, which the report and the Zenoh
/// nodes read too).
pub use larc_config::{pipeline_file, plan};
pub mod quality;
pub mod ray;
pub mod tasks;

pub use error::{Error, Result};

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

pub use larc_config::PipelineFile;
use larc_io::progress::Progress;
use larc_io::run_folder::{ArtifactRecord, RunFolder, artifact_key, write_atomic};
use larc_io::tables::WrittenTable;

/// What to run.
#[derive(Clone, Debug, Default)]
pub struct RunRequest {
    /// The pipeline file; optional with `from` (then the first `from`'s resolved pipeline.toml
    /// is used).
    pub pipeline: Option<PathBuf>,
    pub out: PathBuf,
    pub sets: Vec<String>,
    /// Runs whose current artifacts may be copied instead of recomputed.
    pub from: Vec<PathBuf>,
    /// Recompute every node of this stage even if it is current (`larc stage NAME`).
    pub force_stage: Option<String>,
}

/// What happened to one node.
#[derive(Clone, Debug, Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum NodeStatus {
    Computed,
    Reused,
    Copied,
}

/// One node's outcome.
#[derive(Clone, Debug, Serialize)]
pub struct NodeReport {
    pub name: String,
    pub stage: String,
    pub status: NodeStatus,
    pub rows: u64,
    pub wall_s: f64,
}

/// What `larc run` did.
#[derive(Clone, Debug, Serialize)]
pub struct RunReport {
    pub run: PathBuf,
    pub nodes: Vec<NodeReport>,
    pub metrics: serde_json::Value,
    /// How a distributed run was cut: its tasks by kind (`node`, `frontend_shard`,
    /// `global_scores_shard`, …); absent for a local run.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tasks: Option<BTreeMap<String, u64>>,
}

pub use larc_kernels::stage::StageId;

/// The state of a run while its nodes execute.
struct Exec<'a> {
    folder: RunFolder,
    from: Vec<(PathBuf, larc_io::run_folder::Manifest)>,
    force: Option<StageId>,
    progress: &'a Progress,
    nodes: Vec<NodeReport>,
}

impl Exec<'_> {
    /// Runs one node: reuse, copy or compute. `compute` writes the artifact at the path it is
    /// given (`rel` under the run root) and returns what it wrote; `extras`
    /// are files (paths relative to the run folder) the stage writes besides its table, checked,
    /// reused and copied with it.
    fn node(
        &mut self,
        n: &plan::Node,
        inputs: Vec<String>,
        compute: impl FnOnce(&Path) -> Result<WrittenTable>,
    ) -> Result<String> {
        let (name, stage, rel) = (n.name.as_str(), n.stage, n.rel.as_str());
        let extras: Vec<&str> = n.extras.iter().map(String::as_str).collect();
        let key = artifact_key(
            stage.name(),
            &n.params,
            &key_inputs_with_extras(&inputs, &extras),
        );
        let forced = self.force == Some(stage);
        // A record of this key whose files changed (edited, truncated, lost) is not reused:
        // the run says which file and makes the artifact again.
        if !forced
            && let Some(rec) = self.folder.manifest.artifacts.get(name)
            && rec.key == key
            && let Err(why) = larc_io::run_folder::verify_artifact(&self.folder.root, name, rec)
        {
            self.progress.note(&format!(
                "{name}: not reused, {}; making it again",
                larc_io::progress::error_chain(&why)
            ));
        }
        if !forced && let Some(rec) = self.folder.current(name, &key) {
            self.progress.note(&format!("{name}: current, reused"));
            self.nodes.push(NodeReport {
                name: name.to_owned(),
                stage: stage.name().to_owned(),
                status: NodeStatus::Reused,
                rows: rec.rows,
                wall_s: rec.wall_s,
            });
            return Ok(rec.hash.clone());
        }
        let found = if forced {
            None
        } else {
            self.from.iter().find_map(|(root, manifest)| {
                manifest
                    .artifacts
                    .get(name)
                    .filter(|r| {
                        r.key == key
                            && larc_io::run_folder::file_matches(&root.join(&r.path), r)
                            && larc_io::run_folder::extras_match(root, r)
                    })
                    .map(|r| (root.clone(), r.clone()))
            })
        };
        if let Some((root, rec)) = found {
            let src = root.join(&rec.path);
            let dst = self.folder.root.join(rel);
            if let Some(dir) = dst.parent().filter(|d| !d.as_os_str().is_empty()) {
                create_dir_all(dir)?;
            }
            copy_atomic(&src, &dst)?;
            for (extra, _) in &rec.extra_files {
                let to = self.folder.root.join(extra);
                if let Some(dir) = to.parent().filter(|d| !d.as_os_str().is_empty()) {
                    create_dir_all(dir)?;
                }
                copy_atomic(&root.join(extra), &to)?;
            }
            let mut rec = rec;
            rec.path = rel.to_owned();
            let hash = rec.hash.clone();
            let (rows, wall) = (rec.rows, rec.wall_s);
            self.folder.record(name, rec)?;
            self.progress
                .note(&format!("{name}: copied from {}", root.display()));
            self.nodes.push(NodeReport {
                name: name.to_owned(),
                stage: stage.name().to_owned(),
                status: NodeStatus::Copied,
                rows,
                wall_s: wall,
            });
            return Ok(hash);
        }
        let path = self.folder.root.join(rel);
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            create_dir_all(dir)?;
        }
        let t = Instant::now();
        let written = compute(&path).map_err(|e| Error::Stage {
            stage,
            artifact: name.to_owned(),
            source: Box::new(e),
        })?;
        let wall_s = t.elapsed().as_secs_f64();
        let rec = artifact_record(n, &self.folder.root, inputs, key, &written, wall_s)?;
        self.folder.record(name, rec)?;
        self.progress.note(&format!(
            "{name}: computed in {wall_s:.1} s ({} rows)",
            written.rows
        ));
        self.nodes.push(NodeReport {
            name: name.to_owned(),
            stage: stage.name().to_owned(),
            status: NodeStatus::Computed,
            rows: written.rows,
            wall_s,
        });
        Ok(written.hash)
    }
}

/// `std::fs::create_dir_all`, its error naming the folder.
pub(crate) fn create_dir_all(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|source| Error::CreateFolder {
        path: dir.to_path_buf(),
        source,
    })
}

fn copy_atomic(src: &Path, dst: &Path) -> Result<()> {
    let dir = dst
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let tmp = larc_io::tables::temporary_output(dir, "copy").map_err(|source| {
        Error::CreateTemporary {
            dir: dir.to_path_buf(),
            source,
        }
    })?;
    // fs::copy also copies the source's permission bits; the copy keeps a new file's mode.
    let mode_error = |source| Error::CopyMode {
        path: dst.to_path_buf(),
        source,
    };
    let mode = tmp.as_file().metadata().map_err(mode_error)?.permissions();
    std::fs::copy(src, tmp.path()).map_err(|source| Error::Copy {
        src: src.to_path_buf(),
        source,
    })?;
    std::fs::set_permissions(tmp.path(), mode).map_err(mode_error)?;
    tmp.as_file().sync_all().map_err(|source| Error::Sync {
        path: dst.to_path_buf(),
        source,
    })?;
    tmp.persist(dst).map_err(|e| Error::Rename {
        path: dst.to_path_buf(),
        source: e.error,
    })?;
    Ok(())
}

pub(crate) fn file_identity(path: &Path) -> Result<String> {
    if path.is_dir() {
        // A folder of images: its files' names and contents, in natural order.
        let mut files: Vec<PathBuf> = std::fs::read_dir(path)
            .map_err(|source| Error::List {
                path: path.to_path_buf(),
                source,
            })?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        files.sort_by(|a, b| larc_decode::natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
        let mut h = blake3::Hasher::new();
        for f in files {
            h.update(
                f.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default()
                    .as_bytes(),
            );
            let meta = std::fs::metadata(&f).map_err(|source| Error::Read {
                path: f.clone(),
                source,
            })?;
            if meta.is_dir() {
                h.update(file_identity(&f)?.as_bytes());
            } else if meta.is_file() {
                h.update(larc_io::tables::hash_file(&f)?.as_bytes());
            } else {
                // A FIFO, socket or device is not read (reading a FIFO waits for a writer, and
                // decode takes no frame from it): its name and kind are its identity.
                h.update(larc_io::tables::file_kind(&meta).as_bytes());
            }
        }
        Ok(larc_io::tables::identity(h.finalize()))
    } else {
        Ok(larc_io::tables::hash_file(path)?)
    }
}

/// A node's key inputs: its inputs' identities and the files it writes besides its table
/// (what a stage writes is part of what it is: a stage that writes other files is another
/// stage).
pub(crate) fn key_inputs_with_extras(inputs: &[String], extras: &[&str]) -> Vec<String> {
    let mut out = inputs.to_vec();
    out.extend(extras.iter().map(|e| format!("writes {e}")));
    out
}

/// The manifest record of node `n` just written at `path`.
pub(crate) fn artifact_record(
    n: &plan::Node,
    root: &Path,
    inputs: Vec<String>,
    key: String,
    written: &WrittenTable,
    wall_s: f64,
) -> Result<ArtifactRecord> {
    let provenance = larc_io::tables::peek(&root.join(&n.rel))
        .ok()
        .and_then(|(p, _, _)| p);
    let learned = provenance
        .as_ref()
        .and_then(|p| larc_kernels::filter::learned_summary(p, &n.rel));
    let table = provenance
        .map(|p| (p.table.name().to_owned(), p.schema_version))
        .unwrap_or_default();
    Ok(ArtifactRecord {
        stage: n.stage.name().to_owned(),
        table: table.0,
        schema_version: table.1,
        path: n.rel.clone(),
        params: n.params.clone(),
        inputs,
        key,
        hash: written.hash.clone(),
        rows: written.rows,
        bytes: written.bytes,
        wall_s,
        larc_version: larc_schemas::LARC_VERSION.to_owned(),
        extra_files: n
            .extras
            .iter()
            .map(|e| Ok((e.clone(), larc_io::tables::hash_file(&root.join(e))?)))
            .collect::<Result<_>>()?,
        learned,
    })
}

/// Refuses a run folder that is one of the pipeline's inputs or holds one: the run writes
/// and replaces files there (tables, `pipeline.toml`, `manifest.json`, temporaries it cleans
/// up), so an input inside it could be replaced.
pub(crate) fn refuse_inputs_in_run_folder(pipeline: &PipelineFile, root: &Path) -> Result<()> {
    let root_meta = std::fs::metadata(root).map_err(|source| Error::Read {
        path: root.to_path_buf(),
        source,
    })?;
    for (name, input) in &pipeline.inputs {
        for file in input.files() {
            let mut at = Some(file.as_path());
            while let Some(p) = at {
                if std::fs::metadata(p).is_ok_and(|m| larc_io::tables::same_file(&m, &root_meta)) {
                    return Err(Error::InputInRunFolder {
                        input: name.clone(),
                        file: file.clone(),
                        root: root.to_path_buf(),
                    });
                }
                at = p.parent();
            }
        }
    }
    Ok(())
}

/// Runs a pipeline into the run folder `req.out`; `base` is where relative paths of the pipeline
/// file (and of `--from`) are resolved from. The working directory is not used.
pub fn run(req: &RunRequest, base: &Path, progress: &Progress) -> Result<RunReport> {
    let mut from = Vec::new();
    for dir in &req.from {
        let dir = absolute(base, dir);
        from.push((dir.clone(), RunFolder::read_manifest(&dir)?));
    }
    let pipeline = resolve_pipeline(req, base, from.first().map(|(d, _)| d.as_path()))?;
    let force = req.force_stage.as_deref().map(StageId::parse).transpose()?;
    let (folder, nodes) = open_run(&pipeline, base, &req.out, progress)?;
    let root = folder.root.clone();
    let mut exec = Exec {
        folder,
        from,
        force,
        progress,
        nodes: Vec::new(),
    };
    let mut hashes: BTreeMap<String, String> = BTreeMap::new();
    for node in nodes {
        let mut inputs = Vec::with_capacity(node.inputs.len());
        for i in &node.inputs {
            inputs.push(match i {
                plan::Source::Node(n) => {
                    hashes
                        .get(n)
                        .cloned()
                        .ok_or_else(|| Error::InputNotPlanned {
                            node: node.name.clone(),
                            input: n.clone(),
                        })?
                }
                plan::Source::File(f) => input_identity(&node.name, f)?,
            });
        }
        let hash = exec.node(&node, inputs, |out| {
            compute::compute(&node, &pipeline, &root, out, progress)
        })?;
        hashes.insert(node.name.clone(), hash);
    }
    // metrics.json was written with the metrics table; it is only read back, never rewritten:
    // serde_json's float parsing does not round-trip every value, so rewriting it changed the
    // last digit of some metrics on reruns that recomputed nothing.
    Ok(RunReport {
        tasks: None,
        nodes: exec.nodes,
        metrics: read_metrics_json(&root).unwrap_or_default(),
        run: root,
    })
}

/// The identity of file `f`, an input of node `node`.
pub(crate) fn input_identity(node: &str, f: &Path) -> Result<String> {
    file_identity(f).map_err(|e| Error::Input {
        node: node.to_owned(),
        path: f.to_path_buf(),
        source: Box::new(e),
    })
}

/// What every engine does first: opens the run folder of `pipeline` at `out` (relative to
/// `base`; created if new, refused if it holds an input), writes its `pipeline.toml` and
/// removes the artifacts of an earlier pipeline that this one does not make. The folder and the
/// plan's nodes.
pub(crate) fn open_run(
    pipeline: &PipelineFile,
    base: &Path,
    out: &Path,
    progress: &Progress,
) -> Result<(RunFolder, Vec<plan::Node>)> {
    let root = run_root(base, out)?;
    refuse_inputs_in_run_folder(pipeline, &root)?;
    let mut folder = RunFolder::open(&root)?;
    write_atomic(&root.join("pipeline.toml"), pipeline.to_toml()?.as_bytes())?;
    let nodes = plan::plan(pipeline)?;
    drop_other_pipelines_artifacts(&mut folder, &nodes, progress)?;
    Ok((folder, nodes))
}

/// The run folder `out` (relative to `base`), created if new, as an absolute path.
pub fn run_root(base: &Path, out: &Path) -> Result<PathBuf> {
    let out = absolute(base, out);
    std::fs::create_dir_all(&out).map_err(|source| Error::CreateRunFolder {
        path: out.clone(),
        source,
    })?;
    out.canonicalize()
        .map_err(|source| Error::ResolveRunFolder { path: out, source })
}

/// A run folder belongs to one pipeline: removes (and names) the artifacts of an earlier
/// pipeline that this one does not make, so that neither the manifest nor the report mixes
/// two runs.
pub(crate) fn drop_other_pipelines_artifacts(
    folder: &mut RunFolder,
    nodes: &[plan::Node],
    progress: &Progress,
) -> Result<()> {
    let keep = nodes.iter().map(|n| n.name.clone()).collect();
    let gone = folder.retain_only(&keep)?;
    if !gone.is_empty() {
        progress.note(&format!(
            "{}: removed {} artifact(s) of the folder's previous pipeline that this one does not make: {}",
            folder.root.display(),
            gone.len(),
            gone.join(", ")
        ));
    }
    Ok(())
}

/// The pipeline of a run request: its file (or the first `--from` run's), with `--set` applied,
/// paths made absolute against `base`, and its inputs checked.
pub fn resolve_pipeline(
    req: &RunRequest,
    base: &Path,
    from: Option<&Path>,
) -> Result<PipelineFile> {
    let mut pipeline = match (&req.pipeline, from) {
        (Some(p), _) => PipelineFile::read(&absolute(base, p), &req.sets)?,
        (None, Some(dir)) => PipelineFile::read(&dir.join("pipeline.toml"), &req.sets)?,
        (None, None) => return Err(Error::NoPipeline),
    };
    pipeline.resolve_paths(base);
    pipeline.check_inputs()?;
    Ok(pipeline)
}

/// Per query traversal, the HMM model its posteriors were filtered with: `"learned"` with the
/// learned band, jump, calibration and log-likelihoods, or `"given"` with the band as given.
pub(crate) fn filter_models<'a>(
    root: &Path,
    queries: impl Iterator<Item = &'a String>,
) -> Result<serde_json::Value> {
    let mut models = serde_json::Map::new();
    for q in queries {
        let rel = format!("posteriors/{q}.parquet");
        let prov = larc_io::tables::peek(&root.join(&rel))?
            .0
            .unwrap_or_else(|| {
                larc_schemas::Provenance::new(
                    larc_schemas::Table::Posteriors,
                    "external",
                    serde_json::Value::Null,
                )
            });
        let fm = larc_kernels::filter::filter_model(&prov, &rel)?;
        let params = &fm.params;
        let mut model = match &fm.learned {
            Some(m) => {
                let mut v = larc_kernels::filter::learned_json(m);
                v["model"] = "learned".into();
                v
            }
            None => serde_json::json!({
                "model": if fm.calibration.is_some() { "calibrated" } else { "given" },
                "transition": params.transition,
                "transition_start": params.transition_start,
                "observation": params.observation,
                "jump": params.jump,
            }),
        };
        if let Some(c) = &fm.calibration {
            model["calibration"] = larc_kernels::filter::calibration_json(c, params);
        }
        if prov.stage == "sequence" {
            model = serde_json::json!({
                "model": "seqslam",
                "sequence": prov.extra_json::<serde_json::Value>("sequence", &rel)?,
            });
        }
        models.insert(q.clone(), model);
    }
    Ok(serde_json::Value::Object(models))
}

pub(crate) fn read_kidnap_json(root: &Path, wanted: bool) -> Result<serde_json::Value> {
    if !wanted {
        return Ok(serde_json::Value::Null);
    }
    let path = root.join("kidnap/outcome.json");
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(source) => return Err(Error::ReadKidnapOutcome { path, source }),
    };
    serde_json::from_str(&text).map_err(|source| Error::NotKidnapOutcome { path, source })
}

pub(crate) fn read_metrics_json(root: &Path) -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(root.join("metrics.json")).ok()?).ok()
}

fn absolute(base: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}
