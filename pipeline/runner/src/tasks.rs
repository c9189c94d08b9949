//! A run as tasks for a cluster engine: the plan's nodes, the per-frame and per-query ones split
//! into shards, each task a `larc task RUN ID` process that any machine seeing the run folder
//! can execute.
//!
//! # Tasks
//!
//! | task | does | after |
//! |---|---|---|
//! | `frames/<t>` | decodes the traversal | — |
//! | `frontend/<t>/<k>` | keypoints and histograms of shard k of the frames (both written as shard files) | `frames/<t>` |
//! | `keypoints/<t>`, `descriptors/<t>` | merge the shards into the tables | the shards (and `keypoints/<t>`) |
//! | `vocabulary`, `location_index` | as the local stages | their inputs |
//! | `words/<t>/<k>`, `words/<t>` | words of shard k of the descriptors; the merge | `vocabulary`, `descriptors/<t>` |
//! | `scores/<q>/<k>`, `scores/<q>` | scores of shard k of the queries; the merge | `location_index`, `words/<q>` |
//! | `posteriors/<q>`, `kidnap`, `metrics` | as the local stages | their inputs |
//!
//! A shard is a range of the input table's read batches (32 frames, 8192 descriptors) or of
//! the queries; the number of shards per traversal is fixed when the run is planned, from an
//! estimate of its frames, and the ranges are cut from the real row counts when the task runs.
//!
//! # Why the tables are the local run's, byte for byte
//!
//! A shard task calls the same per-batch work as the local stage ([`larc_kernels::keypoints::keypoints_batch`],
//! [`larc_kernels::histograms::descriptors_batch`], the vocabulary's `assign`, [`larc_kernels::score::ScoreJob`])
//! on the same batches, and writes each result batch to an Arrow IPC shard file, which keeps
//! batch boundaries. A merge writes the shards' batches in order through the same table writer,
//! with the provenance the local stage builds, so the Parquet file has the same bytes.
//!
//! # Safe to run twice, concurrently, or after a kill
//!
//! Every task computes its key from its inputs' content hashes exactly as the local runner does,
//! and skips its work when a record of that key is there and its file still has the recorded
//! hash (`RUN/.larc/records/`, or the run folder's manifest). Outputs are written to hidden
//! temporary files and renamed into place; two copies of a task write the same bytes. The
//! records of finished tasks survive a killed driver, so a rerun resumes.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::plan::{Node, NodeKind, Source, frames_of};
use crate::{Error, PipelineFile, Result, compute};
use larc_io::progress::Progress;
use larc_io::run_folder::{ArtifactRecord, Manifest, RunFolder, artifact_key, write_atomic};
use larc_io::tables::{self, ShardReader, ShardWriter, TableReader, TableWriter, WrittenTable};
use larc_kernels::global::GlobalStage;
use larc_kernels::histograms::HistogramsStage;
use larc_kernels::keypoints::{KeypointNotes, KeypointsStage};
use larc_kernels::stage::{StageId, drive, row_batches};
use larc_kernels::vocabulary::WordsStage;
use larc_schemas::Table;

/// Where a distributed run keeps its plan, shards and task records, inside the run folder.
pub const STATE: &str = ".larc";

/// What a task does.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Work {
    /// A whole node, as the local engine computes it.
    Node {
        node: String,
    },
    /// Keypoints and descriptors of shard `shard` of `shards` of a traversal's frames.
    FrontendShard {
        traversal: String,
        shard: u32,
        shards: u32,
    },
    /// `keypoints/<t>` from the frontend shards.
    KeypointsMerge {
        traversal: String,
        shards: u32,
    },
    /// `descriptors/<t>` from the frontend shards.
    DescriptorsMerge {
        traversal: String,
        shards: u32,
    },
    /// Words of shard `shard` of a traversal's descriptors.
    WordsShard {
        traversal: String,
        shard: u32,
        shards: u32,
    },
    WordsMerge {
        traversal: String,
        shards: u32,
    },
    /// Scores of shard `shard` of a query traversal's queries.
    ScoresShard {
        query: String,
        shard: u32,
        shards: u32,
    },
    ScoresMerge {
        query: String,
        shards: u32,
    },
    /// A whole-image channel's descriptors of shard `shard` of a traversal's frames.
    GlobalShard {
        channel: larc_global::Channel,
        traversal: String,
        shard: u32,
        shards: u32,
    },
    GlobalMerge {
        channel: larc_global::Channel,
        traversal: String,
        shards: u32,
    },
    /// A whole-image channel's scores of shard `shard` of a query traversal's queries.
    GlobalScoresShard {
        channel: larc_global::Channel,
        query: String,
        shard: u32,
        shards: u32,
    },
    GlobalScoresMerge {
        channel: larc_global::Channel,
        query: String,
        shards: u32,
    },
}

impl Work {
    /// Its kind, as the task plan names it (`"kind"` of its JSON).
    pub fn kind(&self) -> &'static str {
        match self {
            Work::Node { .. } => "node",
            Work::FrontendShard { .. } => "frontend_shard",
            Work::KeypointsMerge { .. } => "keypoints_merge",
            Work::DescriptorsMerge { .. } => "descriptors_merge",
            Work::WordsShard { .. } => "words_shard",
            Work::WordsMerge { .. } => "words_merge",
            Work::ScoresShard { .. } => "scores_shard",
            Work::ScoresMerge { .. } => "scores_merge",
            Work::GlobalShard { .. } => "global_shard",
            Work::GlobalMerge { .. } => "global_merge",
            Work::GlobalScoresShard { .. } => "global_scores_shard",
            Work::GlobalScoresMerge { .. } => "global_scores_merge",
        }
    }
}

/// One task: an id (a node's name for the task that makes its table), what it does, and the
/// tasks it needs first.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Task {
    pub id: String,
    pub work: Work,
    pub deps: Vec<String>,
}

/// The tasks of a run, in an order where every task comes after its dependencies.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskPlan {
    pub larc_version: String,
    /// Frames per shard the plan was cut for.
    pub shard_frames: u32,
    pub tasks: Vec<Task>,
}

impl TaskPlan {
    /// The plan's file in a run folder.
    pub fn path(run: &Path) -> PathBuf {
        run.join(STATE).join("plan.json")
    }

    pub fn read(run: &Path) -> Result<TaskPlan> {
        let path = TaskPlan::path(run);
        let text = match std::fs::read_to_string(&path) {
            Ok(text) => text,
            Err(source) => return Err(Error::NoTaskPlan { path, source }),
        };
        let plan: TaskPlan = match serde_json::from_str(&text) {
            Ok(plan) => plan,
            Err(source) => return Err(Error::NotTaskPlan { path, source }),
        };
        if plan.larc_version != larc_schemas::LARC_VERSION {
            return Err(Error::PlannedByOtherLarc {
                path,
                planned: plan.larc_version,
            });
        }
        Ok(plan)
    }

    pub fn task(&self, id: &str) -> Result<&Task> {
        self.tasks
            .iter()
            .find(|t| t.id == id)
            .ok_or_else(|| Error::NoTask { id: id.to_owned() })
    }
}

/// Cuts the nodes into tasks: `shards(t)` is the number of shards of traversal `t`.
pub fn tasks_of(nodes: &[Node], shards: impl Fn(&str) -> u32, shard_frames: u32) -> TaskPlan {
    let mut tasks = Vec::new();
    let deps_of = |n: &Node| -> Vec<String> { n.upstream().map(str::to_owned).collect() };
    for n in nodes {
        match &n.kind {
            NodeKind::Keypoints(t) => {
                let k = shards(t);
                let shard_ids: Vec<String> = (0..k).map(|s| format!("frontend/{t}/{s}")).collect();
                for (s, id) in shard_ids.iter().enumerate() {
                    tasks.push(Task {
                        id: id.clone(),
                        work: Work::FrontendShard {
                            traversal: t.clone(),
                            shard: s as u32,
                            shards: k,
                        },
                        deps: deps_of(n),
                    });
                }
                tasks.push(Task {
                    id: n.name.clone(),
                    work: Work::KeypointsMerge {
                        traversal: t.clone(),
                        shards: k,
                    },
                    deps: shard_ids,
                });
            }
            NodeKind::Histograms(t) => {
                let k = shards(t);
                let mut deps: Vec<String> = (0..k).map(|s| format!("frontend/{t}/{s}")).collect();
                deps.push(format!("keypoints/{t}"));
                tasks.push(Task {
                    id: n.name.clone(),
                    work: Work::DescriptorsMerge {
                        traversal: t.clone(),
                        shards: k,
                    },
                    deps,
                });
            }
            NodeKind::Words(t) => {
                let k = shards(t);
                sharded(
                    &mut tasks,
                    n,
                    k,
                    |s| Work::WordsShard {
                        traversal: t.clone(),
                        shard: s,
                        shards: k,
                    },
                    Work::WordsMerge {
                        traversal: t.clone(),
                        shards: k,
                    },
                );
            }
            NodeKind::Scores(q) => {
                let k = shards(q);
                sharded(
                    &mut tasks,
                    n,
                    k,
                    |s| Work::ScoresShard {
                        query: q.clone(),
                        shard: s,
                        shards: k,
                    },
                    Work::ScoresMerge {
                        query: q.clone(),
                        shards: k,
                    },
                );
            }
            NodeKind::Global(c, t) => {
                let k = shards(t);
                sharded(
                    &mut tasks,
                    n,
                    k,
                    |s| Work::GlobalShard {
                        channel: *c,
                        traversal: t.clone(),
                        shard: s,
                        shards: k,
                    },
                    Work::GlobalMerge {
                        channel: *c,
                        traversal: t.clone(),
                        shards: k,
                    },
                );
            }
            NodeKind::GlobalScores(c, q) => {
                let k = shards(q);
                sharded(
                    &mut tasks,
                    n,
                    k,
                    |s| Work::GlobalScoresShard {
                        channel: *c,
                        query: q.clone(),
                        shard: s,
                        shards: k,
                    },
                    Work::GlobalScoresMerge {
                        channel: *c,
                        query: q.clone(),
                        shards: k,
                    },
                );
            }
            _ => tasks.push(Task {
                id: n.name.clone(),
                work: Work::Node {
                    node: n.name.clone(),
                },
                deps: deps_of(n),
            }),
        }
    }
    TaskPlan {
        larc_version: larc_schemas::LARC_VERSION.to_owned(),
        shard_frames,
        tasks,
    }
}

/// Adds `k` shard tasks of node `n` and the merge task that makes its table from them.
fn sharded(tasks: &mut Vec<Task>, n: &Node, k: u32, shard: impl Fn(u32) -> Work, merge: Work) {
    let deps = shard_tasks(tasks, n, k, shard);
    tasks.push(Task {
        id: n.name.clone(),
        work: merge,
        deps,
    });
}

/// Adds `k` shard tasks of node `n` (ids `<node>/<s>`, after the node's inputs); their ids.
fn shard_tasks(tasks: &mut Vec<Task>, n: &Node, k: u32, work: impl Fn(u32) -> Work) -> Vec<String> {
    (0..k)
        .map(|s| {
            let id = format!("{}/{s}", n.name);
            tasks.push(Task {
                id: id.clone(),
                work: work(s),
                deps: n.upstream().map(str::to_owned).collect(),
            });
            id
        })
        .collect()
}

/// Batches `first..last` of `batches` that shard `shard` of `shards` covers.
pub fn shard_range(batches: u64, shard: u32, shards: u32) -> std::ops::Range<u64> {
    let k = u64::from(shards.max(1));
    let s = u64::from(shard);
    (s * batches / k)..((s + 1) * batches / k)
}

/// Shard `shard` of `shards` of `path`, the table `stage` streams: whole batches of the
/// stage's [`StageId::batch_rows`], so that the shard's batches are the local stage's and the
/// merged table is its bytes.
fn shard_reader(stage: StageId, path: &Path, (shard, shards): (u32, u32)) -> Result<TableReader> {
    let ([table, ..], batch) = (stage.stream_inputs(), stage.batch_rows()) else {
        return Err(Error::NotShardedByRows { stage });
    };
    let rows = tables::peek(path)?.1;
    let range = shard_range(rows.div_ceil(batch as u64), shard, shards);
    let (start, end) = (range.start * batch as u64, range.end * batch as u64);
    Ok(TableReader::open_rows(path, *table, batch, start..end)?)
}

/// What `larc task` did, printed as one JSON line for the engine.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TaskOutcome {
    pub task: String,
    /// `computed`, or `reused` when a current record was found.
    pub status: String,
    pub rows: u64,
    pub wall_s: f64,
}

/// The records of a distributed run's tasks: finished nodes (artifact records, as the manifest
/// holds them) and finished shards.
pub struct Records {
    root: PathBuf,
    manifest: Manifest,
    /// The hashes [`Records::hash`] has checked: a task reads each input's hash for its key and
    /// again for its provenance, and checking one hashes the whole file.
    hashes: RefCell<BTreeMap<String, String>>,
}

/// A shard task's record: its key, its files and what the stage noticed.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ShardRecord {
    pub key: String,
    /// Shard files (relative to the run folder) with their content identities.
    pub files: Vec<(String, String)>,
    pub rows: u64,
    /// Keypoints stage notes (frontend shards).
    #[serde(default)]
    pub keypoints: KeypointNotes,
    /// Grey frames (frontend shards).
    #[serde(default)]
    pub grey_frames: u64,
}

/// A task id as one file name: `/` (which separates the parts of an id) and `%` (which the
/// escape uses) percent-encoded, so that different ids never share a file.
fn escaped(id: &str) -> String {
    id.replace('%', "%25").replace('/', "%2F")
}

impl Records {
    /// The records of the run folder `root`.
    pub fn open(root: &Path) -> Result<Records> {
        let manifest = if root.join(larc_io::run_folder::MANIFEST).is_file() {
            RunFolder::read_manifest(root)?
        } else {
            Manifest::default()
        };
        Ok(Records {
            root: root.to_path_buf(),
            manifest,
            hashes: RefCell::default(),
        })
    }

    /// The file `rel` of the run folder.
    fn at(&self, rel: impl AsRef<Path>) -> PathBuf {
        self.root.join(rel)
    }

    /// The artifact `rel` of the run folder, as a stage input.
    fn input(&self, rel: impl AsRef<Path>) -> tables::Input {
        tables::Input::in_run(&self.root, rel)
    }

    fn node_path(&self, name: &str) -> PathBuf {
        self.root
            .join(STATE)
            .join("records")
            .join(format!("{}.json", escaped(name)))
    }

    fn shard_path(&self, id: &str) -> PathBuf {
        self.root
            .join(STATE)
            .join("shards")
            .join(format!("{}.json", escaped(id)))
    }

    /// The record of node `name` if its file is intact: a task's record, or the manifest's.
    pub fn node(&self, name: &str) -> Result<Option<ArtifactRecord>> {
        let path = self.node_path(name);
        let rec = if path.is_file() {
            let text = read_record(&path)?;
            match serde_json::from_str::<ArtifactRecord>(&text) {
                Ok(rec) => Some(rec),
                Err(source) => return Err(Error::NotTaskRecord { path, source }),
            }
        } else {
            self.manifest.artifacts.get(name).cloned()
        };
        Ok(rec.filter(|r| {
            larc_io::run_folder::file_matches(&self.root.join(&r.path), r)
                && larc_io::run_folder::extras_match(&self.root, r)
        }))
    }

    /// The content hash of node `name`, which must be finished (checked once per task: a task
    /// reads its inputs, it does not write them).
    pub fn hash(&self, name: &str) -> Result<String> {
        if let Some(hash) = self.hashes.borrow().get(name) {
            return Ok(hash.clone());
        }
        let hash = self
            .node(name)?
            .ok_or_else(|| Error::NotFinished {
                name: name.to_owned(),
            })?
            .hash;
        self.hashes
            .borrow_mut()
            .insert(name.to_owned(), hash.clone());
        Ok(hash)
    }

    fn record_node(&self, name: &str, rec: &ArtifactRecord) -> Result<()> {
        let path = self.node_path(name);
        if let Some(dir) = path.parent() {
            crate::create_dir_all(dir)?;
        }
        write_atomic(&path, serde_json::to_string_pretty(rec)?.as_bytes())?;
        Ok(())
    }

    /// The record of shard task `id` if it has key `key` and its files are intact.
    fn shard(&self, id: &str, key: &str) -> Result<Option<ShardRecord>> {
        let path = self.shard_path(id);
        if !path.is_file() {
            return Ok(None);
        }
        let text = read_record(&path)?;
        let rec: ShardRecord = match serde_json::from_str(&text) {
            Ok(rec) => rec,
            Err(source) => return Err(Error::NotShardRecord { path, source }),
        };
        let intact = rec
            .files
            .iter()
            .all(|(f, h)| tables::hash_file(&self.root.join(f)).is_ok_and(|found| found == *h));
        Ok((rec.key == key && intact).then_some(rec))
    }

    fn record_shard(&self, id: &str, rec: &ShardRecord) -> Result<()> {
        let path = self.shard_path(id);
        if let Some(dir) = path.parent() {
            crate::create_dir_all(dir)?;
        }
        write_atomic(&path, serde_json::to_string_pretty(rec)?.as_bytes())?;
        Ok(())
    }
}

/// The text of a task's record.
fn read_record(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|source| Error::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// The shard files of a shard task, relative to the run folder.
fn shard_file(id: &str, table: Table) -> String {
    format!("{STATE}/shards/{}.{}.arrow", escaped(id), table.name())
}

/// The key inputs of node `n`: its inputs' identities, as the local runner computes them.
fn key_inputs(n: &Node, records: &Records) -> Result<Vec<String>> {
    let mut out = Vec::with_capacity(n.inputs.len());
    for i in &n.inputs {
        out.push(match i {
            Source::Node(name) => records.hash(name)?,
            Source::File(f) => crate::input_identity(&n.name, f)?,
        });
    }
    Ok(out)
}

/// Runs task `id` of the run folder `root`, which must be the working directory (tables name
/// their inputs relative to it).
pub fn run_task(root: &Path, id: &str, progress: &Progress) -> Result<TaskOutcome> {
    let started = std::time::Instant::now();
    let plan = TaskPlan::read(root)?;
    let task = plan.task(id)?.clone();
    let pipeline = PipelineFile::read(&root.join("pipeline.toml"), &[]).map_err(|source| {
        Error::NotRunFolder {
            path: root.to_path_buf(),
            source: Box::new(source),
        }
    })?;
    let nodes = crate::plan::plan(&pipeline)?;
    let records = Records::open(root)?;
    let (status, rows) = match &task.work {
        Work::Node { node } => {
            let n = crate::plan::find(&nodes, node)?;
            node_task(n, &records, |out| {
                compute::compute(n, &pipeline, root, out, progress)
            })?
        }
        Work::FrontendShard {
            traversal,
            shard,
            shards,
        } => frontend_shard(
            &task.id, &pipeline, traversal, *shard, *shards, &records, progress,
        )?,
        Work::KeypointsMerge { traversal, shards } => {
            let n = node_of(&nodes, NodeKind::Keypoints(traversal.clone()))?;
            node_task(n, &records, |out| {
                merge_keypoints(&pipeline, traversal, *shards, &records, out)
            })?
        }
        Work::DescriptorsMerge { traversal, shards } => {
            let n = node_of(&nodes, NodeKind::Histograms(traversal.clone()))?;
            node_task(n, &records, |out| {
                merge_descriptors(&pipeline, traversal, *shards, &records, out)
            })?
        }
        Work::WordsShard {
            traversal,
            shard,
            shards,
        } => {
            let n = node_of(&nodes, NodeKind::Words(traversal.clone()))?;
            words_shard(&task.id, n, traversal, *shard, *shards, &records, progress)?
        }
        Work::WordsMerge { traversal, shards } => {
            let n = node_of(&nodes, NodeKind::Words(traversal.clone()))?;
            node_task(n, &records, |out| {
                merge_words(n, traversal, *shards, &records, out)
            })?
        }
        Work::ScoresShard {
            query,
            shard,
            shards,
        } => {
            let n = node_of(&nodes, NodeKind::Scores(query.clone()))?;
            scores_shard(&task.id, n, &pipeline, query, (*shard, *shards), &records)?
        }
        Work::ScoresMerge { query, shards } => {
            let n = node_of(&nodes, NodeKind::Scores(query.clone()))?;
            node_task(n, &records, |out| {
                merge_scores(n, &pipeline, query, *shards, &records, out)
            })?
        }
        Work::GlobalShard {
            channel,
            traversal,
            shard,
            shards,
        } => {
            let n = node_of(&nodes, NodeKind::Global(*channel, traversal.clone()))?;
            let params = pipeline.channel_params(*channel);
            table_shard(
                &task.id,
                n,
                (*shard, *shards),
                &records,
                Table::Descriptors,
                |out| {
                    global_shard(
                        &params,
                        traversal,
                        (*shard, *shards),
                        &records,
                        out,
                        progress,
                    )
                },
            )?
        }
        Work::GlobalMerge {
            channel,
            traversal,
            shards,
        } => {
            let n = node_of(&nodes, NodeKind::Global(*channel, traversal.clone()))?;
            node_task(n, &records, |out| {
                merge_global(
                    n,
                    &pipeline.channel_params(*channel),
                    traversal,
                    *shards,
                    &records,
                    out,
                )
            })?
        }
        Work::GlobalScoresShard {
            channel,
            query,
            shard,
            shards,
        } => {
            let n = node_of(&nodes, NodeKind::GlobalScores(*channel, query.clone()))?;
            let job = global_score_job(&pipeline, *channel, query, &records)?;
            table_shard(
                &task.id,
                n,
                (*shard, *shards),
                &records,
                Table::Scores,
                |out| {
                    let range = shard_range(job.batches()?, *shard, *shards);
                    Ok(job.score(range, None, progress, |rows| {
                        out.write(&larc_schemas::scores::to_batch(&rows)?)?;
                        Ok(())
                    })?)
                },
            )?
        }
        Work::GlobalScoresMerge {
            channel,
            query,
            shards,
        } => {
            let n = node_of(&nodes, NodeKind::GlobalScores(*channel, query.clone()))?;
            node_task(n, &records, |out| {
                let job = global_score_job(&pipeline, *channel, query, &records)?;
                let parts = shard_records(&records, &n.name, *shards)?;
                let writer = rebatch_shards(&records, &parts, out)?;
                Ok(writer.finish(&job.provenance(job.count_queries()?)?)?)
            })?
        }
    };
    Ok(TaskOutcome {
        task: task.id,
        status: status.to_owned(),
        rows,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// The node of the plan that computes `kind`, whatever the profile names it (the fused profile's
/// TF-IDF scores are `channels/words/<q>`).
fn node_of(nodes: &[Node], kind: NodeKind) -> Result<&Node> {
    nodes
        .iter()
        .find(|n| n.kind == kind)
        .ok_or(Error::NoNode { kind })
}

/// A task that makes node `n`'s table: reused when its record is current, else computed with
/// `make` and recorded as the local runner records it.
fn node_task(
    n: &Node,
    records: &Records,
    make: impl FnOnce(&Path) -> Result<WrittenTable>,
) -> Result<(&'static str, u64)> {
    let inputs = key_inputs(n, records)?;
    let extras: Vec<&str> = n.extras.iter().map(String::as_str).collect();
    let key = artifact_key(
        n.stage.name(),
        &n.params,
        &crate::key_inputs_with_extras(&inputs, &extras),
    );
    if let Some(rec) = records.node(&n.name)?
        && rec.key == key
    {
        return Ok(("reused", rec.rows));
    }
    let path = records.at(&n.rel);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        crate::create_dir_all(dir)?;
    }
    let t = std::time::Instant::now();
    let written = make(&path).map_err(|e| Error::Stage {
        stage: n.stage,
        artifact: n.name.clone(),
        source: Box::new(e),
    })?;
    let wall_s = t.elapsed().as_secs_f64();
    let rec = crate::artifact_record(n, &records.root, inputs, key, &written, wall_s)?;
    records.record_node(&n.name, &rec)?;
    Ok(("computed", written.rows))
}

/// Keypoints and descriptors of shard `shard` of traversal `t`'s frames, as the local stages
/// compute them batch by batch.
fn frontend_shard(
    id: &str,
    p: &PipelineFile,
    t: &str,
    shard: u32,
    shards: u32,
    records: &Records,
    progress: &Progress,
) -> Result<(&'static str, u64)> {
    let frames_hash = records.hash(&format!("frames/{t}"))?;
    let params = serde_json::json!({"keypoints": p.keypoints, "histograms": p.histograms});
    let key = artifact_key(
        "frontend shard",
        &params,
        &[frames_hash, format!("{shard}/{shards}")],
    );
    if let Some(rec) = records.shard(id, &key)? {
        return Ok(("reused", rec.rows));
    }
    let frames_path = records.at(frames_of(t));
    let origin = frames_path.display().to_string();
    let reader = shard_reader(StageId::Keypoints, &frames_path, (shard, shards))?;
    let (kp_file, desc_file) = (
        shard_file(id, Table::Keypoints),
        shard_file(id, Table::Descriptors),
    );
    let mut kp_out = ShardWriter::create(&records.at(&kp_file), Table::Keypoints)?;
    let mut desc_out = ShardWriter::create(&records.at(&desc_file), Table::Descriptors)?;
    // The front end's two stages on each batch: the keypoints, then their histograms.
    let mut keypoints = KeypointsStage::new(&p.keypoints, origin.clone());
    let mut histograms = HistogramsStage::new(
        &p.histograms,
        format!("{origin}: shard {shard} of {shards}"),
    );
    let mut frames_done = 0u64;
    let frames = row_batches(reader, larc_schemas::frames::from_batch);
    drive(frames, &mut keypoints, progress, |frames, kps| {
        kp_out.write(&larc_schemas::keypoints::to_batch(&kps)?)?;
        let desc = histograms.describe(frames, &kps)?;
        desc_out.write(&larc_schemas::descriptors::to_batch(&desc)?)?;
        frames_done += frames.len() as u64;
        Ok(())
    })?;
    let (notes, grey_frames) = (keypoints.notes, histograms.grey_frames);
    kp_out.finish()?;
    desc_out.finish()?;
    let files = [kp_file, desc_file]
        .into_iter()
        .map(|f| Ok((f.clone(), tables::hash_file(&records.at(&f))?)))
        .collect::<Result<_>>()?;
    records.record_shard(
        id,
        &ShardRecord {
            key,
            files,
            rows: frames_done,
            keypoints: notes,
            grey_frames,
        },
    )?;
    Ok(("computed", frames_done))
}

/// The records of a node's shard tasks, in shard order.
fn shard_records(
    records: &Records,
    prefix: &str,
    shards: u32,
) -> Result<Vec<(String, ShardRecord)>> {
    (0..shards)
        .map(|s| {
            let id = format!("{prefix}/{s}");
            let path = records.shard_path(&id);
            let text = match std::fs::read_to_string(&path) {
                Ok(text) => text,
                Err(source) => return Err(Error::ShardNotFinished { id, path, source }),
            };
            let rec: ShardRecord = match serde_json::from_str(&text) {
                Ok(rec) => rec,
                Err(source) => return Err(Error::NotShardRecord { path, source }),
            };
            // What is merged is what the shard task wrote: a shard file replaced, truncated or
            // lost since then fails the merge (and the run), naming it; the shard's next run
            // finds its record stale and computes it again.
            for (file, expected) in &rec.files {
                let at = records.at(file);
                let found = tables::hash_file(&at);
                if found.as_ref().ok() != Some(expected) {
                    return Err(Error::ShardChanged {
                        id,
                        path: at,
                        expected: expected.clone(),
                        found: match found {
                            Ok(h) => h,
                            Err(e) => format!("an unreadable file: {e}"),
                        },
                    });
                }
            }
            Ok((id, rec))
        })
        .collect()
}

/// Writes the shards' batches of `table` in shard order through one table writer.
fn copy_shards(
    records: &Records,
    ids: &[(String, ShardRecord)],
    table: Table,
    out: &Path,
) -> Result<TableWriter> {
    let mut writer = TableWriter::create(out, table)?;
    for (id, _) in ids {
        for batch in ShardReader::open(&records.at(shard_file(id, table)), table)? {
            writer.write(&batch?)?;
        }
    }
    Ok(writer)
}

/// `table` (keypoints or descriptors) of traversal `t` from its frontend shards, with the
/// provenance `provenance` makes of the shards' records, the frames table (name, hash) and its
/// traversals.
fn merge_frontend(
    t: &str,
    shards: u32,
    table: Table,
    records: &Records,
    out: &Path,
    provenance: impl FnOnce(
        &[(String, ShardRecord)],
        (&str, &str),
        larc_schemas::TraversalCounts,
    ) -> Result<larc_schemas::Provenance>,
) -> Result<WrittenTable> {
    let parts = shard_records(records, &format!("frontend/{t}"), shards)?;
    let writer = copy_shards(records, &parts, table, out)?;
    let frames = records.input(frames_of(t));
    let fprov = TableReader::open(&frames.path, Table::Frames)?.provenance_or_default();
    let frames_hash = records.hash(&format!("frames/{t}"))?;
    let prov = provenance(&parts, (&frames.name, &frames_hash), fprov.traversals)?;
    Ok(writer.finish(&prov)?)
}

fn merge_keypoints(
    p: &PipelineFile,
    t: &str,
    shards: u32,
    records: &Records,
    out: &Path,
) -> Result<WrittenTable> {
    merge_frontend(
        t,
        shards,
        Table::Keypoints,
        records,
        out,
        |parts, frames, traversals| {
            let fewer: Vec<(String, u32, usize)> = parts
                .iter()
                .flat_map(|(_, r)| r.keypoints.fewer.iter().cloned())
                .collect();
            Ok(larc_kernels::keypoints::keypoints_provenance(
                &p.keypoints,
                frames,
                traversals,
                &fewer,
            )?)
        },
    )
}

fn merge_descriptors(
    p: &PipelineFile,
    t: &str,
    shards: u32,
    records: &Records,
    out: &Path,
) -> Result<WrittenTable> {
    merge_frontend(
        t,
        shards,
        Table::Descriptors,
        records,
        out,
        |parts, frames, traversals| {
            Ok(larc_kernels::histograms::histograms_provenance(
                &p.histograms,
                frames,
                (
                    &format!("keypoints/{t}.parquet"),
                    &records.hash(&format!("keypoints/{t}"))?,
                ),
                traversals,
                parts.iter().map(|(_, r)| r.grey_frames).sum(),
            )?)
        },
    )
}

/// Words of shard `shard` of traversal `t`'s descriptors.
fn words_shard(
    id: &str,
    n: &Node,
    t: &str,
    shard: u32,
    shards: u32,
    records: &Records,
    progress: &Progress,
) -> Result<(&'static str, u64)> {
    table_shard(id, n, (shard, shards), records, Table::Words, |out| {
        let (_, vocab) =
            larc_kernels::vocabulary::read_vocabulary(&records.at("vocabulary.parquet"))?;
        let desc_path = records.at(format!("descriptors/{t}.parquet"));
        let reader = shard_reader(StageId::Words, &desc_path, (shard, shards))?;
        let mut stage = WordsStage::new(
            &vocab,
            format!("{}: applying the vocabulary", reader.origin()),
        );
        let mut done = 0u64;
        let batches = row_batches(reader, larc_schemas::descriptors::from_batch);
        drive(batches, &mut stage, progress, |rows, words| {
            out.write(&larc_schemas::words::to_batch(&words)?)?;
            done += rows.len() as u64;
            Ok(())
        })?;
        Ok(done)
    })
}

fn merge_words(
    n: &Node,
    t: &str,
    shards: u32,
    records: &Records,
    out: &Path,
) -> Result<WrittenTable> {
    let parts = shard_records(records, &n.name, shards)?;
    let writer = copy_shards(records, &parts, Table::Words, out)?;
    let vocab_table = records.input("vocabulary.parquet");
    let (vprov, vocab) = larc_kernels::vocabulary::read_vocabulary(&vocab_table.path)?;
    let desc = records.input(format!("descriptors/{t}.parquet"));
    let dprov = TableReader::open(&desc.path, Table::Descriptors)?.provenance_or_default();
    let prov = larc_kernels::vocabulary::words_provenance(
        &vocab,
        &vprov,
        (&vocab_table.name, &records.hash("vocabulary")?),
        (&desc.name, &records.hash(&format!("descriptors/{t}"))?),
        dprov.traversals,
    )?;
    Ok(writer.finish(&prov)?)
}

/// The score stage's inputs for query traversal `q`, read as the local stage reads them.
fn score_job(
    p: &PipelineFile,
    q: &str,
    records: &Records,
) -> Result<larc_kernels::score::ScoreJob> {
    let sparams = p.tfidf.score_params();
    let ts = if crate::plan::needs_time(sparams.query) {
        Some(larc_kernels::index::read_timestamps(&[
            records.at(frames_of(q))
        ])?)
    } else {
        None
    };
    Ok(larc_kernels::score::ScoreJob::open(
        &records.input("location_index.parquet"),
        &records.input(format!("words/{q}.parquet")),
        &sparams,
        ts.as_ref(),
        p.tfidf.exclude_recent,
    )?)
}

/// Scores of shard `shard` of query traversal `q`'s queries.
fn scores_shard(
    id: &str,
    n: &Node,
    p: &PipelineFile,
    q: &str,
    (shard, shards): (u32, u32),
    records: &Records,
) -> Result<(&'static str, u64)> {
    table_shard(id, n, (shard, shards), records, Table::Scores, |out| {
        let job = score_job(p, q, records)?;
        let range = shard_range(job.queries.len() as u64, shard, shards);
        let mut rows = 0u64;
        job.score(range.start as usize..range.end as usize, |scored, _| {
            rows += scored.len() as u64;
            out.write(&larc_schemas::scores::to_batch(&scored)?)?;
            Ok(())
        })?;
        Ok(rows)
    })
}

fn merge_scores(
    n: &Node,
    p: &PipelineFile,
    q: &str,
    shards: u32,
    records: &Records,
    out: &Path,
) -> Result<WrittenTable> {
    let parts = shard_records(records, &n.name, shards)?;
    let job = score_job(p, q, records)?;
    let writer = rebatch_shards(records, &parts, out)?;
    Ok(writer.finish(&job.provenance()?)?)
}

/// A shard task of node `n` that writes one shard file of `table`: reused when its record is
/// current, else `work` writes the shard's rows through the shard writer (returning how many
/// input rows it read), and the file is recorded with its hash.
fn table_shard(
    id: &str,
    n: &Node,
    (shard, shards): (u32, u32),
    records: &Records,
    table: Table,
    work: impl FnOnce(&mut ShardWriter) -> Result<u64>,
) -> Result<(&'static str, u64)> {
    let mut inputs = key_inputs(n, records)?;
    inputs.push(format!("{shard}/{shards}"));
    let key = artifact_key(&format!("{} shard", n.stage), &n.params, &inputs);
    if let Some(rec) = records.shard(id, &key)? {
        return Ok(("reused", rec.rows));
    }
    let file = shard_file(id, table);
    let mut out = ShardWriter::create(&records.at(&file), table)?;
    let rows = work(&mut out)?;
    out.finish()?;
    let hash = tables::hash_file(&records.at(&file))?;
    records.record_shard(
        id,
        &ShardRecord {
            key,
            files: vec![(file, hash)],
            rows,
            keypoints: KeypointNotes::default(),
            grey_frames: 0,
        },
    )?;
    Ok(("computed", rows))
}

/// A whole-image channel's descriptors of shard `shard` of traversal `t`'s frames, one batch
/// per frames batch, as the local stage writes them.
fn global_shard(
    params: &larc_global::GlobalParams,
    t: &str,
    (shard, shards): (u32, u32),
    records: &Records,
    out: &mut ShardWriter,
    progress: &Progress,
) -> Result<u64> {
    let frames_path = records.at(frames_of(t));
    let reader = shard_reader(StageId::Global, &frames_path, (shard, shards))?;
    let mut stage = GlobalStage::new(params, reader.origin())?;
    let mut done = 0u64;
    let frames = row_batches(reader, larc_schemas::frames::from_batch);
    drive(frames, &mut stage, progress, |frames, described| {
        out.write(&larc_schemas::descriptors::to_batch(&described)?)?;
        done += frames.len() as u64;
        Ok(())
    })?;
    Ok(done)
}

/// A whole-image channel's descriptors of traversal `t` from its shards.
fn merge_global(
    n: &Node,
    params: &larc_global::GlobalParams,
    t: &str,
    shards: u32,
    records: &Records,
    out: &Path,
) -> Result<WrittenTable> {
    let parts = shard_records(records, &n.name, shards)?;
    let writer = copy_shards(records, &parts, Table::Descriptors, out)?;
    let frames = records.input(frames_of(t));
    let fprov = TableReader::open(&frames.path, Table::Frames)?.provenance_or_default();
    let frames_hash = records.hash(&format!("frames/{t}"))?;
    let prov = larc_kernels::global::global_provenance(
        params,
        (&frames.name, &frames_hash),
        fprov.traversals,
    )?;
    Ok(writer.finish(&prov)?)
}

/// The global score stage's inputs for query traversal `q`, read as the local stage reads them.
fn global_score_job(
    p: &PipelineFile,
    channel: larc_global::Channel,
    q: &str,
    records: &Records,
) -> Result<larc_kernels::global::GlobalScoreJob> {
    let dir = crate::plan::descriptor_dir(channel);
    let map: Vec<tables::Input> = p
        .roles
        .reference
        .iter()
        .map(|t| records.input(format!("{dir}/{t}.parquet")))
        .collect();
    Ok(larc_kernels::global::GlobalScoreJob::open(
        &map,
        &records.input(format!("{dir}/{q}.parquet")),
        &p.channel_params(channel),
        (p.tfidf.exclude_recent, p.tfidf.top_k),
    )?)
}

/// The shards' score rows in shard order, re-batched as the local stage writes them (the
/// shards' batches are its pieces).
fn rebatch_shards(
    records: &Records,
    parts: &[(String, ShardRecord)],
    out: &Path,
) -> Result<TableWriter> {
    let mut writer = TableWriter::create(out, Table::Scores)?;
    let mut write = |rows: &[larc_schemas::scores::ScoreRow]| -> Result<()> {
        writer.write(&larc_schemas::scores::to_batch(rows)?)?;
        Ok(())
    };
    let mut pending = larc_kernels::batches::Rebatch::new();
    for (id, _) in parts {
        let path = records.at(shard_file(id, Table::Scores));
        let origin = path.display().to_string();
        for batch in ShardReader::open(&path, Table::Scores)? {
            pending.push(
                larc_schemas::scores::from_batch(&batch?, &origin)?,
                &mut write,
            )?;
        }
    }
    pending.finish(&mut write)?;
    Ok(writer)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_task_kind_is_the_name_its_plan_gives_it() {
        let c = larc_global::Channel::Regional;
        let (t, q) = ("day_left".to_owned(), "day_right".to_owned());
        for w in [
            Work::Node {
                node: "index".into(),
            },
            Work::FrontendShard {
                traversal: t.clone(),
                shard: 0,
                shards: 2,
            },
            Work::KeypointsMerge {
                traversal: t.clone(),
                shards: 2,
            },
            Work::DescriptorsMerge {
                traversal: t.clone(),
                shards: 2,
            },
            Work::WordsShard {
                traversal: t.clone(),
                shard: 1,
                shards: 2,
            },
            Work::WordsMerge {
                traversal: t.clone(),
                shards: 2,
            },
            Work::ScoresShard {
                query: q.clone(),
                shard: 0,
                shards: 1,
            },
            Work::ScoresMerge {
                query: q.clone(),
                shards: 1,
            },
            Work::GlobalShard {
                channel: c,
                traversal: t.clone(),
                shard: 0,
                shards: 2,
            },
            Work::GlobalMerge {
                channel: c,
                traversal: t.clone(),
                shards: 2,
            },
            Work::GlobalScoresShard {
                channel: c,
                query: q.clone(),
                shard: 0,
                shards: 2,
            },
            Work::GlobalScoresMerge {
                channel: c,
                query: q.clone(),
                shards: 2,
            },
        ] {
            let json = serde_json::to_value(&w).unwrap();
            assert_eq!(json["kind"], w.kind(), "{json}");
            let back: Work = serde_json::from_value(json).unwrap();
            assert_eq!(back, w);
        }
    }

    #[test]
    fn whole_image_channels_are_cut_into_shards_and_merged() {
        let p = PipelineFile::parse(
            "profile = \"robust\"\n[inputs.a]\npath = \"a\"\n[inputs.b]\npath = \"b\"\n[roles]\nreference = [\"a\"]\nqueries = [\"b\"]\n",
            &[],
            "p.toml",
        );
        let p = p.unwrap();
        let nodes = crate::plan::plan(&p).unwrap();
        let plan = tasks_of(&nodes, |_| 3, 96);
        let count = |kind: &str| plan.tasks.iter().filter(|t| t.work.kind() == kind).count();
        // Two channels: each traversal's descriptors and the query's scores in three shards.
        assert_eq!(count("global_shard"), 2 * 2 * 3);
        assert_eq!(count("global_merge"), 2 * 2);
        assert_eq!(count("global_scores_shard"), 2 * 3);
        assert_eq!(count("global_scores_merge"), 2);
        // Every task comes after what it needs.
        let mut done = std::collections::BTreeSet::new();
        for t in &plan.tasks {
            for d in &t.deps {
                assert!(done.contains(d.as_str()), "{} before {d}", t.id);
            }
            done.insert(t.id.as_str());
        }
    }
}
