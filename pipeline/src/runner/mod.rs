//! `larc run`: the whole graph, decode → keypoints → histograms → vocabulary → words → index →
//! scores → posteriors → metrics, into a run folder, recomputing only what changed.
//!
//! Every artifact is a node with a key (stage, parameters, input identities; see
//! [`crate::run_folder`]). A node whose key matches the run folder's manifest and whose file is
//! intact is reused; with `--from RUN`, a node whose key matches RUN's manifest is copied from
//! there; anything else is computed. Nodes run one after another, each using all cores, and the
//! manifest is saved after every node, so a run that is interrupted resumes from the last
//! complete node.
//!
//! Artifacts name their inputs by paths relative to the run folder (the command runs with the
//! run folder as its working directory), so the same inputs and parameters give byte-identical
//! tables in any run folder.

pub mod pipeline_file;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use serde::Serialize;

use crate::progress::Progress;
use crate::run_folder::{ArtifactRecord, RunFolder, artifact_key, write_atomic};
use crate::tables::WrittenTable;
pub use pipeline_file::PipelineFile;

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
}

/// The stages of the graph, in order, as `larc stage NAME` knows them.
pub const STAGES: [&str; 10] = [
    "decode",
    "keypoints",
    "histograms",
    "vocabulary",
    "words",
    "index",
    "scores",
    "posteriors",
    "kidnap",
    "metrics",
];

/// Maps the names people use to the graph's stage names.
pub fn stage_name(name: &str) -> anyhow::Result<&'static str> {
    let canonical = match name {
        "frames" => "decode",
        "descriptors" => "histograms",
        "assign" => "words",
        "location_index" | "tfidf" => "index",
        "score" => "scores",
        "filter" | "hmm" => "posteriors",
        other => other,
    };
    STAGES
        .iter()
        .copied()
        .find(|s| *s == canonical)
        .with_context(|| format!("unknown stage `{name}`; stages: {}", STAGES.join(", ")))
}

/// The state of a run while its nodes execute.
struct Exec<'a> {
    folder: RunFolder,
    from: Vec<(PathBuf, crate::run_folder::Manifest)>,
    force: Option<&'static str>,
    progress: &'a Progress,
    nodes: Vec<NodeReport>,
}

impl Exec<'_> {
    /// Runs one node: reuse, copy or compute. `compute` writes the artifact at `rel` (relative
    /// to the run folder, which is the working directory) and returns what it wrote.
    fn node(
        &mut self,
        name: &str,
        stage: &'static str,
        rel: &str,
        params: serde_json::Value,
        inputs: Vec<String>,
        compute: impl FnOnce(&Path) -> anyhow::Result<WrittenTable>,
    ) -> anyhow::Result<String> {
        self.node_with_extras(name, stage, rel, &[], params, inputs, compute)
    }

    /// [`Exec::node`] for a stage that also writes `extras` (paths relative to the run folder)
    /// besides its table; they are checked, reused and copied with it.
    #[allow(clippy::too_many_arguments)]
    fn node_with_extras(
        &mut self,
        name: &str,
        stage: &'static str,
        rel: &str,
        extras: &[&str],
        params: serde_json::Value,
        inputs: Vec<String>,
        compute: impl FnOnce(&Path) -> anyhow::Result<WrittenTable>,
    ) -> anyhow::Result<String> {
        // What the stage writes is part of what it is: a stage that writes other files is
        // another stage.
        let mut key_inputs = inputs.clone();
        key_inputs.extend(extras.iter().map(|e| format!("writes {e}")));
        let key = artifact_key(stage, &params, &key_inputs);
        let forced = self.force == Some(stage);
        if !forced && let Some(rec) = self.folder.current(name, &key) {
            self.progress.note(&format!("{name}: current, reused"));
            self.nodes.push(NodeReport {
                name: name.to_owned(),
                stage: stage.to_owned(),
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
                            && crate::run_folder::file_matches(&root.join(&r.path), r)
                            && crate::run_folder::extras_match(root, r)
                    })
                    .map(|r| (root.clone(), r.clone()))
            })
        };
        if let Some((root, rec)) = found {
            let src = root.join(&rec.path);
            let dst = PathBuf::from(rel);
            if let Some(dir) = dst.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)?;
            }
            copy_atomic(&src, &dst)?;
            for (extra, _) in &rec.extra_files {
                let to = PathBuf::from(extra);
                if let Some(dir) = to.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir)?;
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
                stage: stage.to_owned(),
                status: NodeStatus::Copied,
                rows,
                wall_s: wall,
            });
            return Ok(hash);
        }
        let path = PathBuf::from(rel);
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("{}: cannot create", dir.display()))?;
        }
        let t = Instant::now();
        let written = compute(&path).with_context(|| format!("stage {stage}, artifact {name}"))?;
        let wall_s = t.elapsed().as_secs_f64();
        let provenance = crate::tables::peek(&path).ok().and_then(|(p, _, _)| p);
        let learned = provenance
            .as_ref()
            .and_then(|p| crate::localise::learned_summary(p, rel));
        let table = provenance
            .map(|p| (p.table.name().to_owned(), p.schema_version))
            .unwrap_or_default();
        let rec = ArtifactRecord {
            stage: stage.to_owned(),
            table: table.0,
            schema_version: table.1,
            path: rel.to_owned(),
            params,
            inputs,
            key,
            hash: written.hash.clone(),
            rows: written.rows,
            bytes: written.bytes,
            wall_s,
            larc_version: larc_schemas::LARC_VERSION.to_owned(),
            extra_files: extras
                .iter()
                .map(|e| Ok(((*e).to_owned(), crate::tables::hash_file(Path::new(e))?)))
                .collect::<anyhow::Result<_>>()?,
            learned,
        };
        self.folder.record(name, rec)?;
        self.progress.note(&format!(
            "{name}: computed in {wall_s:.1} s ({} rows)",
            written.rows
        ));
        self.nodes.push(NodeReport {
            name: name.to_owned(),
            stage: stage.to_owned(),
            status: NodeStatus::Computed,
            rows: written.rows,
            wall_s,
        });
        Ok(written.hash)
    }
}

fn copy_atomic(src: &Path, dst: &Path) -> anyhow::Result<()> {
    let dir = dst
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let tmp = crate::tables::temporary_output(dir, "copy")?;
    // fs::copy also copies the source's permission bits; the copy keeps a new file's mode.
    let mode = tmp.as_file().metadata()?.permissions();
    std::fs::copy(src, tmp.path()).with_context(|| format!("copying {}", src.display()))?;
    std::fs::set_permissions(tmp.path(), mode)?;
    tmp.as_file().sync_all()?;
    tmp.persist(dst)
        .map_err(|e| e.error)
        .with_context(|| format!("{}: cannot rename into place", dst.display()))?;
    Ok(())
}

fn file_identity(path: &Path) -> anyhow::Result<String> {
    if path.is_dir() {
        // A folder of images: its files' names and contents, in natural order.
        let mut files: Vec<PathBuf> = std::fs::read_dir(path)?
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
            if f.is_dir() {
                h.update(file_identity(&f)?.as_bytes());
            } else {
                h.update(crate::tables::hash_file(&f)?.as_bytes());
            }
        }
        Ok(crate::tables::identity(h.finalize()))
    } else {
        Ok(crate::tables::hash_file(path)?)
    }
}

/// Refuses a run folder that is one of the pipeline's inputs or holds one: the run writes
/// and replaces files there (tables, `pipeline.toml`, `manifest.json`, temporaries it cleans
/// up), so an input inside it could be replaced.
fn refuse_inputs_in_run_folder(pipeline: &PipelineFile, root: &Path) -> anyhow::Result<()> {
    let root_meta = std::fs::metadata(root)?;
    for (name, input) in &pipeline.inputs {
        for file in input.files() {
            let mut at = Some(file.as_path());
            while let Some(p) = at {
                if std::fs::metadata(p).is_ok_and(|m| crate::tables::same_file(&m, &root_meta)) {
                    bail!(
                        "[inputs.{name}] {} is inside the run folder {} (or is it): a run writes and replaces files in its folder; give --out a folder of its own",
                        file.display(),
                        root.display()
                    );
                }
                at = p.parent();
            }
        }
    }
    Ok(())
}

/// Executes the shardable stages (decode, keypoints, histograms, words) somewhere else, e.g. on
/// Zenoh workers ([`crate::zenoh::distributed`]). Each method must write at `out` exactly the
/// file the local stage function would (same rows, order, batches and provenance), so that a
/// run folder does not depend on where its artifacts were computed.
pub trait ShardExecutor: Sync {
    /// As [`crate::decode::decode`].
    fn decode(
        &self,
        req: &crate::decode::DecodeRequest,
        progress: &Progress,
    ) -> anyhow::Result<WrittenTable>;
    /// As [`crate::frontend::keypoints`] without drawing.
    fn keypoints(
        &self,
        frames: &Path,
        out: &Path,
        params: &larc_keypoints::Params,
        progress: &Progress,
    ) -> anyhow::Result<WrittenTable>;
    /// As [`crate::frontend::histograms`].
    fn histograms(
        &self,
        frames: &Path,
        keypoints: &Path,
        out: &Path,
        params: &larc_histograms::Params,
        progress: &Progress,
    ) -> anyhow::Result<WrittenTable>;
    /// As [`crate::vocabulary::assign`].
    fn words(
        &self,
        vocabulary: &Path,
        descriptors: &Path,
        out: &Path,
        progress: &Progress,
    ) -> anyhow::Result<WrittenTable>;
}

/// Runs a pipeline into a run folder. The working directory must be the run folder (the `larc
/// run` command changes to it after resolving every path); `base` is where relative paths of
/// the pipeline file are resolved from.
pub fn run(req: &RunRequest, base: &Path, progress: &Progress) -> anyhow::Result<RunReport> {
    run_with(req, base, progress, None)
}

/// [`run`], with the shardable stages executed by `executor` when one is given.
pub fn run_with(
    req: &RunRequest,
    base: &Path,
    progress: &Progress,
    executor: Option<&dyn ShardExecutor>,
) -> anyhow::Result<RunReport> {
    let mut from = Vec::new();
    for dir in &req.from {
        let dir = absolute(base, dir);
        from.push((dir.clone(), RunFolder::read_manifest(&dir)?));
    }
    let mut pipeline = match (&req.pipeline, from.first()) {
        (Some(p), _) => PipelineFile::read(&absolute(base, p), &req.sets)?,
        (None, Some((dir, _))) => PipelineFile::read(&dir.join("pipeline.toml"), &req.sets)?,
        (None, None) => bail!("give a pipeline file, or --from RUN to start from a run's pipeline"),
    };
    pipeline.resolve_paths(base);
    pipeline.check_inputs()?;
    let root = std::env::current_dir()?;
    refuse_inputs_in_run_folder(&pipeline, &root)?;
    let folder = RunFolder::open(&root)?;
    write_atomic(Path::new("pipeline.toml"), pipeline.to_toml()?.as_bytes())?;
    let force = req.force_stage.as_deref().map(stage_name).transpose()?;
    let mut exec = Exec {
        folder,
        from,
        force,
        progress,
        nodes: Vec::new(),
    };
    let p = &pipeline;
    let traversals = p.used_traversals();

    // decode, keypoints, histograms per traversal.
    let mut descriptors_hash = BTreeMap::new();
    let mut frames_hash = BTreeMap::new();
    for t in &traversals {
        let input = &p.inputs[t];
        let files = input.files();
        let mut ids = Vec::new();
        for f in &files {
            ids.push(file_identity(f).with_context(|| format!("[inputs.{t}] {}", f.display()))?);
        }
        let decode_params = serde_json::json!({"decode": p.decode, "input": {"topics": input.topics, "start": input.start, "end": input.end}});
        let fh = exec.node(
            &format!("frames/{t}"),
            "decode",
            &format!("frames/{t}.parquet"),
            decode_params,
            ids,
            |out| {
                let req = crate::decode::DecodeRequest {
                    inputs: files.clone(),
                    out: out.to_path_buf(),
                    topics: input.topics.clone(),
                    traversal: Some(t.clone()),
                    skip_bad: false,
                    start: input
                        .start
                        .as_deref()
                        .map(crate::decode::TimeBound::parse)
                        .transpose()?,
                    end: input
                        .end
                        .as_deref()
                        .map(crate::decode::TimeBound::parse)
                        .transpose()?,
                    params: p.decode.clone(),
                };
                if let Some(x) = executor {
                    return x.decode(&req, progress);
                }
                let summary = crate::decode::decode(&req, progress)?;
                Ok(WrittenTable {
                    path: summary.out,
                    rows: summary.rows,
                    bytes: summary.bytes,
                    hash: crate::tables::hash_file(out)?,
                })
            },
        )?;
        frames_hash.insert(t.clone(), fh.clone());
        let frames = PathBuf::from(format!("frames/{t}.parquet"));
        let kh = exec.node(
            &format!("keypoints/{t}"),
            "keypoints",
            &format!("keypoints/{t}.parquet"),
            serde_json::to_value(&p.keypoints)?,
            vec![fh.clone()],
            |out| match executor {
                Some(x) => x.keypoints(&frames, out, &p.keypoints, progress),
                None => {
                    Ok(crate::frontend::keypoints(&frames, out, &p.keypoints, None, progress)?.0)
                }
            },
        )?;
        let keypoints = PathBuf::from(format!("keypoints/{t}.parquet"));
        let dh = exec.node(
            &format!("descriptors/{t}"),
            "histograms",
            &format!("descriptors/{t}.parquet"),
            serde_json::to_value(&p.histograms)?,
            vec![fh, kh],
            |out| match executor {
                Some(x) => x.histograms(&frames, &keypoints, out, &p.histograms, progress),
                None => {
                    crate::frontend::histograms(&frames, &keypoints, out, &p.histograms, progress)
                }
            },
        )?;
        descriptors_hash.insert(t.clone(), dh);
    }

    // vocabulary from the training traversals.
    let vocab_inputs: Vec<String> = p
        .roles
        .vocabulary
        .iter()
        .map(|t| descriptors_hash[t].clone())
        .collect();
    let vocab_paths: Vec<PathBuf> = p
        .roles
        .vocabulary
        .iter()
        .map(|t| PathBuf::from(format!("descriptors/{t}.parquet")))
        .collect();
    let vh = exec.node(
        "vocabulary",
        "vocabulary",
        "vocabulary.parquet",
        serde_json::to_value(&p.vocabulary)?,
        vocab_inputs,
        |out| crate::vocabulary::train_many(&vocab_paths, out, &p.vocabulary, progress),
    )?;

    // words of every traversal.
    let mut words_hash = BTreeMap::new();
    for t in &traversals {
        let desc = PathBuf::from(format!("descriptors/{t}.parquet"));
        let wh = exec.node(
            &format!("words/{t}"),
            "words",
            &format!("words/{t}.parquet"),
            serde_json::json!({}),
            vec![vh.clone(), descriptors_hash[t].clone()],
            |out| match executor {
                Some(x) => x.words(Path::new("vocabulary.parquet"), &desc, out, progress),
                None => {
                    crate::vocabulary::assign(Path::new("vocabulary.parquet"), &desc, out, progress)
                }
            },
        )?;
        words_hash.insert(t.clone(), wh);
    }

    // The time groupings need timestamps.
    let needs_time = |g: larc_tfidf::Grouping| matches!(g, larc_tfidf::Grouping::Time(_));
    let timestamps_of = |ts: &[String]| -> anyhow::Result<Option<larc_tfidf::Timestamps>> {
        let paths: Vec<PathBuf> = ts
            .iter()
            .map(|t| PathBuf::from(format!("frames/{t}.parquet")))
            .collect();
        Ok(Some(crate::localise::read_timestamps(&paths)?))
    };

    // index of the reference traversals.
    let iparams = p.tfidf.index_params();
    let mut index_inputs: Vec<String> = p
        .roles
        .reference
        .iter()
        .map(|t| words_hash[t].clone())
        .collect();
    if needs_time(iparams.location) {
        index_inputs.extend(p.roles.reference.iter().map(|t| frames_hash[t].clone()));
    }
    let ref_words: Vec<PathBuf> = p
        .roles
        .reference
        .iter()
        .map(|t| PathBuf::from(format!("words/{t}.parquet")))
        .collect();
    let ih = exec.node(
        "location_index",
        "index",
        "location_index.parquet",
        serde_json::to_value(&iparams)?,
        index_inputs,
        |out| {
            let ts = if needs_time(iparams.location) {
                timestamps_of(&p.roles.reference)?
            } else {
                None
            };
            crate::localise::index(&ref_words, out, &iparams, ts.as_ref(), progress)
        },
    )?;

    // scores and posteriors per query traversal.
    let sparams = p.tfidf.score_params();
    let mut score_hashes = BTreeMap::new();
    let mut posterior_hashes = BTreeMap::new();
    for q in &p.roles.queries {
        let words = PathBuf::from(format!("words/{q}.parquet"));
        let mut inputs = vec![ih.clone(), words_hash[q].clone()];
        if needs_time(sparams.query) {
            inputs.push(frames_hash[q].clone());
        }
        let sh = exec.node(
            &format!("scores/{q}"),
            "scores",
            &format!("scores/{q}.parquet"),
            serde_json::json!({"score": sparams, "exclude_recent": p.tfidf.exclude_recent}),
            inputs,
            |out| {
                let ts = if needs_time(sparams.query) {
                    timestamps_of(std::slice::from_ref(q))?
                } else {
                    None
                };
                crate::localise::score(
                    Path::new("location_index.parquet"),
                    &words,
                    out,
                    &sparams,
                    ts.as_ref(),
                    p.tfidf.exclude_recent,
                    progress,
                )
            },
        )?;
        score_hashes.insert(q.clone(), sh.clone());
        if sparams.query == larc_tfidf::Grouping::Image {
            let scores = PathBuf::from(format!("scores/{q}.parquet"));
            let ph = exec.node(
                &format!("posteriors/{q}"),
                "posteriors",
                &format!("posteriors/{q}.parquet"),
                serde_json::to_value(&p.hmm)?,
                vec![sh],
                |out| Ok(crate::localise::filter(&scores, out, &p.hmm, progress)?.written),
            )?;
            posterior_hashes.insert(q.clone(), ph);
        }
    }

    // the kidnapping experiment.
    let mut kidnap_json = serde_json::Value::Null;
    let mut kidnap_hash = None;
    if let Some(k) = &p.kidnap {
        let grouping: larc_tfidf::Grouping = k.location.parse()?;
        let inputs: Vec<String> =
            k.a.iter()
                .chain(&k.b)
                .map(|t| words_hash[t].clone())
                .collect();
        let a: Vec<PathBuf> =
            k.a.iter()
                .map(|t| PathBuf::from(format!("words/{t}.parquet")))
                .collect();
        let b: Vec<PathBuf> =
            k.b.iter()
                .map(|t| PathBuf::from(format!("words/{t}.parquet")))
                .collect();
        let params = serde_json::json!({"kidnap": k, "norm": p.tfidf.norm});
        let h = exec.node_with_extras(
            "kidnap",
            "kidnap",
            "kidnap/metrics.parquet",
            &[
                "kidnap/outcome.json",
                "kidnap/scores_A.parquet",
                "kidnap/scores_B.parquet",
            ],
            params,
            inputs,
            |out| {
                let (outcome, _) =
                    crate::kidnap::kidnap(&a, &b, grouping, p.tfidf.norm, &k.labels, out.parent())?;
                write_atomic(
                    Path::new("kidnap/outcome.json"),
                    serde_json::to_string_pretty(&outcome)?.as_bytes(),
                )?;
                Ok(WrittenTable {
                    path: out.to_path_buf(),
                    rows: crate::tables::peek(out)?.1,
                    bytes: std::fs::metadata(out)?.len(),
                    hash: crate::tables::hash_file(out)?,
                })
            },
        )?;
        kidnap_hash = Some(h);
    }

    // metrics of everything.
    let mut metric_inputs: Vec<String> = score_hashes
        .values()
        .chain(posterior_hashes.values())
        .cloned()
        .collect();
    metric_inputs.extend(kidnap_hash.clone());
    let gt = &p.ground_truth;
    let settings: Vec<(String, String)> = gt
        .settings
        .iter()
        .map(|(a, b)| (a.clone(), b.clone()))
        .collect();
    let mut metrics_json = serde_json::Map::new();
    // metrics.json is written with the metrics table, before the node is recorded. A folder
    // without it (its tables copied with --from, or the file deleted) computes the metrics again
    // rather than reusing or copying the table without them.
    if !Path::new("metrics.json").is_file() {
        exec.force = Some("metrics");
    }
    exec.node(
        "metrics",
        "metrics",
        "metrics.parquet",
        serde_json::json!({"ground_truth": gt, "metrics": p.metrics}),
        metric_inputs,
        |out| {
            let mut rows = Vec::new();
            let (mut lar, mut larc) = (serde_json::Map::new(), serde_json::Map::new());
            for q in &p.roles.queries {
                let scores = PathBuf::from(format!("scores/{q}.parquet"));
                let spec = match (&gt.matches_bmp, &gt.matches_csv) {
                    (Some(b), _) => crate::localise::TruthSpec::MatchBmp(b.clone()),
                    (None, Some(c)) => crate::localise::TruthSpec::MatchCsv(c.clone()),
                    (None, None) if sparams.query != larc_tfidf::Grouping::Image => {
                        crate::localise::TruthSpec::Labels
                    }
                    (None, None) => crate::localise::TruthSpec::FrameAligned {
                        tolerance: gt.tolerance,
                        settings: settings.iter().filter(|(a, _)| a == q).cloned().collect(),
                    },
                };
                let (report, r) = crate::localise::retrieval_metrics(&scores, &spec, &p.metrics)?;
                rows.extend(r);
                lar.insert(q.clone(), serde_json::to_value(&report)?);
                // Route metrics: frame-aligned ground truth or a table of matches.
                if posterior_hashes.contains_key(q)
                    && !matches!(spec, crate::localise::TruthSpec::Labels)
                {
                    let post = PathBuf::from(format!("posteriors/{q}.parquet"));
                    let (report, r) = crate::localise::route_metrics(&post, Some(&scores), &spec)?;
                    rows.extend(r);
                    larc.insert(q.clone(), serde_json::to_value(&report)?);
                }
            }
            metrics_json.insert("lar".into(), serde_json::Value::Object(lar));
            metrics_json.insert("larc".into(), serde_json::Value::Object(larc));
            metrics_json.insert("models".into(), filter_models(posterior_hashes.keys())?);
            if p.kidnap.is_some() {
                let (_, krows) = crate::tables::read_rows(
                    Path::new("kidnap/metrics.parquet"),
                    larc_schemas::Table::Metrics,
                    larc_schemas::metrics::from_batch,
                )?;
                rows.extend(krows);
            }
            let prov = larc_schemas::Provenance::new(
                larc_schemas::Table::Metrics,
                "metrics",
                serde_json::json!({"ground_truth": gt}),
            );
            let written =
                crate::tables::write_table(out, &prov, &[larc_schemas::metrics::to_batch(&rows)?])?;
            let mut m = metrics_json.clone();
            m.insert("kidnap".into(), read_kidnap_json(p.kidnap.is_some())?);
            write_atomic(
                Path::new("metrics.json"),
                serde_json::to_string_pretty(&serde_json::Value::Object(m))?.as_bytes(),
            )?;
            Ok(written)
        },
    )?;
    if Path::new("kidnap/metrics.parquet").is_file() {
        kidnap_json = read_kidnap_json(p.kidnap.is_some())?;
    }
    // metrics.json was written with the metrics table. When the table was reused it is only
    // read back, not rewritten: serde_json's float parsing does not round-trip every value, so
    // rewriting it changed the last digit of some metrics on reruns that recomputed nothing.
    let metrics_value = if metrics_json.is_empty() {
        read_metrics_json().unwrap_or_default()
    } else {
        let mut m = metrics_json;
        m.insert("kidnap".into(), kidnap_json);
        serde_json::Value::Object(m)
    };
    Ok(RunReport {
        run: root,
        nodes: exec.nodes,
        metrics: metrics_value,
    })
}

/// Per query traversal, the HMM model its posteriors were filtered with: `"learned"` with the
/// learned band, jump, calibration and log-likelihoods, or `"given"` with the band as given.
fn filter_models<'a>(
    queries: impl Iterator<Item = &'a String>,
) -> anyhow::Result<serde_json::Value> {
    let mut models = serde_json::Map::new();
    for q in queries {
        let rel = format!("posteriors/{q}.parquet");
        let prov = crate::tables::peek(Path::new(&rel))?.0.unwrap_or_else(|| {
            larc_schemas::Provenance::new(
                larc_schemas::Table::Posteriors,
                "external",
                serde_json::Value::Null,
            )
        });
        let (params, learned) = crate::localise::filter_model(&prov, &rel)?;
        let model = match learned {
            Some(m) => {
                let mut v = crate::localise::learned_json(&m);
                v["model"] = "learned".into();
                v
            }
            None => serde_json::json!({
                "model": "given",
                "transition": params.transition,
                "transition_start": params.transition_start,
                "observation": params.observation,
                "jump": params.jump,
            }),
        };
        models.insert(q.clone(), model);
    }
    Ok(serde_json::Value::Object(models))
}

fn read_kidnap_json(wanted: bool) -> anyhow::Result<serde_json::Value> {
    if !wanted {
        return Ok(serde_json::Value::Null);
    }
    Ok(serde_json::from_str(
        &std::fs::read_to_string("kidnap/outcome.json").context("kidnap/outcome.json")?,
    )?)
}

fn read_metrics_json() -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string("metrics.json").ok()?).ok()
}

fn absolute(base: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}
