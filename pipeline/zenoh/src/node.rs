//! `larc node STAGE`: one stage of the graph as a Zenoh node.
//!
//! | stage | subscribes to | publishes |
//! |---|---|---|
//! | `decode` | (recordings given on the command line) | `frames` |
//! | `keypoints` | `frames` | `keypoints` |
//! | `histograms` | `frames`, `keypoints` | `descriptors` |
//! | `words` | `descriptors` (+ `--vocabulary`) | `words` |
//! | `score` | `words` (+ `--index`) | `scores` |
//! | `filter` | `scores` | `posteriors` |
//!
//! Every table travels per traversal on `larc/<run>/<table>/<traversal>/<shard>` as
//! [`TableMessage`]s: data messages numbered `larc.seq` within their shard, then one
//! end-of-stream per shard that says how many messages and rows the shard had, so a consumer
//! knows it has everything. Publications are reliable with congestion control `Block`, and every
//! node takes its input through a short bounded queue: a slow consumer slows its producer down
//! and nothing is dropped. A node processes input messages as they come, in shard and sequence
//! order, and publishes one output message per input message (with the same shard and
//! sequence), so the stream's shape survives the chain; `filter` needs a whole traversal and
//! publishes when it has it.
//!
//! With `--persist RUN_DIR` a node also writes what it publishes as
//! `RUN_DIR/<table>/<traversal>.parquet`, with the rows, batches and provenance of the local
//! stage (input names are paths relative to the run folder, `frames/<traversal>.parquet`, …;
//! the hashes of inputs travel with the last end-of-stream of each traversal as `larc.hash`
//! and `larc.provenance`). Fed the same recording with the default 32 frames per message, the
//! tables are byte-identical to those of `larc run`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use arrow_array::RecordBatch;
use larc_schemas::scores::ScoreRow;
use larc_schemas::{Provenance, Table, TraversalCounts};
use larc_schemas::{descriptors, frames, keypoints, posteriors, scores, words};
use serde::Serialize;
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use crate::wire::{TableMessage, keys};
use crate::{from_key_chunk, key_chunk, run_prefix, zerr};
use larc_io::progress::Progress;
use larc_io::tables::{self, TableReader, TableWriter, WrittenTable};

/// A stage that runs as a node.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    Decode,
    Keypoints,
    Histograms,
    Words,
    Score,
    Filter,
}

impl std::str::FromStr for Stage {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> anyhow::Result<Stage> {
        Ok(match s {
            "decode" | "frames" => Stage::Decode,
            "keypoints" => Stage::Keypoints,
            "histograms" | "descriptors" => Stage::Histograms,
            "words" | "assign" => Stage::Words,
            "score" | "scores" => Stage::Score,
            "filter" | "posteriors" | "hmm" => Stage::Filter,
            other => bail!(
                "`{other}` does not run as a node; node stages: decode, keypoints, histograms, words, score, filter"
            ),
        })
    }
}

impl Stage {
    /// The tables the node subscribes to.
    pub fn inputs(self) -> &'static [Table] {
        match self {
            Stage::Decode => &[],
            Stage::Keypoints => &[Table::Frames],
            Stage::Histograms => &[Table::Frames, Table::Keypoints],
            Stage::Words => &[Table::Descriptors],
            Stage::Score => &[Table::Words],
            Stage::Filter => &[Table::Scores],
        }
    }

    /// The table the node publishes.
    pub fn output(self) -> Table {
        match self {
            Stage::Decode => Table::Frames,
            Stage::Keypoints => Table::Keypoints,
            Stage::Histograms => Table::Descriptors,
            Stage::Words => Table::Words,
            Stage::Score => Table::Scores,
            Stage::Filter => Table::Posteriors,
        }
    }
}

/// The path of a traversal's table in a run folder, as `larc run` lays it out.
pub fn table_path(table: Table, traversal: &str) -> PathBuf {
    PathBuf::from(table.name()).join(format!("{traversal}.parquet"))
}

/// What a node is asked to do.
#[derive(Clone, Debug)]
pub struct NodeOptions {
    pub stage: Stage,
    /// The run id: `larc/<run>/...`.
    pub run: String,
    /// Recordings (decode).
    pub inputs: Vec<PathBuf>,
    /// decode: the traversal name for all inputs (default: one traversal per input, named after
    /// the file). Other stages: only this traversal.
    pub traversal: Option<String>,
    /// decode: image topics.
    pub topics: Vec<String>,
    /// Also write the published tables into this run folder.
    pub persist: Option<PathBuf>,
    /// Stage parameters from a pipeline file's sections, then `--set section.key=value`.
    pub pipeline: Option<PathBuf>,
    pub sets: Vec<String>,
    pub vocabulary: Option<PathBuf>,
    pub index: Option<PathBuf>,
    /// decode: frames per message (32 = the local stage's batches).
    pub frames_per_message: usize,
    /// decode: messages per shard.
    pub shard_messages: usize,
    /// Exit after this many traversals are complete (default: run until interrupted).
    pub exit_after: Option<usize>,
    /// Give up (with an error) after this long.
    pub timeout: Option<Duration>,
    /// decode: how long to wait for a subscriber before publishing.
    pub wait: Duration,
    /// Input messages queued before the producer is slowed down.
    pub queue: usize,
}

/// One traversal a node finished.
#[derive(Clone, Debug, Serialize)]
pub struct TraversalDone {
    pub traversal: String,
    pub messages_in: u64,
    pub messages_out: u64,
    pub rows_out: u64,
    pub hash: String,
    pub persisted: Option<PathBuf>,
}

/// What a node did.
#[derive(Clone, Debug, Serialize)]
pub struct NodeReport {
    pub stage: Stage,
    pub traversals: Vec<TraversalDone>,
    /// Samples that were not larc messages this node could use, or whose traversal could not
    /// be processed: each was reported (key and reason) and the node went on serving.
    pub bad_samples: u64,
}

/// A sample (or the traversal it belongs to) that cannot be used: bad input, reported and
/// counted by the node, which goes on serving. Errors of the node itself (publishing,
/// persisting) are not this and stop it.
#[derive(Debug)]
struct BadInput(String);

impl std::fmt::Display for BadInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadInput {}

fn bad_input(e: anyhow::Error) -> anyhow::Error {
    anyhow::Error::new(BadInput(format!("{e:#}")))
}

/// A stage's parameters: the pipeline file's section (if given), `--set section.key=value`
/// on top, the thesis' defaults for the rest.
pub fn section_params<T: serde::de::DeserializeOwned>(
    pipeline: Option<&Path>,
    section: &str,
    sets: &[String],
) -> anyhow::Result<T> {
    let mut table = toml::Table::new();
    if let Some(p) = pipeline {
        let text = std::fs::read_to_string(p)
            .with_context(|| format!("{}: cannot read the pipeline file", p.display()))?;
        let doc: toml::Table =
            toml::from_str(&text).with_context(|| format!("{}: not valid TOML", p.display()))?;
        if let Some(toml::Value::Table(t)) = doc.get(section) {
            table = t.clone();
        }
    }
    for s in sets {
        let (key, value) = s
            .split_once('=')
            .with_context(|| format!("--set `{s}`: expected section.key=value"))?;
        let Some((sec, param)) = key.trim().split_once('.') else {
            bail!("--set `{s}`: the key must name a section and a parameter");
        };
        if sec != section {
            continue;
        }
        let value = value.trim();
        let parsed = toml::from_str::<toml::Table>(&format!("v = {value}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.to_owned()));
        table.insert(param.to_owned(), parsed);
    }
    toml::Value::Table(table)
        .try_into()
        .with_context(|| format!("[{section}]: not valid parameters"))
}

fn prov_json(p: &Provenance) -> anyhow::Result<String> {
    Ok(serde_json::to_string(&p.to_metadata())?)
}

fn prov_from(text: &str, origin: &str) -> anyhow::Result<Provenance> {
    let map: BTreeMap<String, String> = serde_json::from_str(text)
        .with_context(|| format!("{origin}: `larc.provenance` is not JSON"))?;
    Provenance::from_metadata(&map, origin)?
        .with_context(|| format!("{origin}: `larc.provenance` names no table"))
}

/// Runs a node until `exit_after` traversals are done (or for ever).
pub fn run_node(
    session: &zenoh::Session,
    options: &NodeOptions,
    progress: &Progress,
) -> anyhow::Result<NodeReport> {
    if options.stage == Stage::Decode {
        return run_decode(session, options, progress);
    }
    let mut compute = Compute::new(options)?;
    let _flush_point = crate::declare_flush_point(session)?;
    let prefix = run_prefix(&options.run);
    let (tx, rx) = std::sync::mpsc::sync_channel::<(String, Vec<u8>)>(options.queue.max(1));
    let mut subscribers = Vec::new();
    for table in options.stage.inputs() {
        let key = match &options.traversal {
            Some(t) => format!("{prefix}/{}/{}/*", table.name(), key_chunk(t)),
            None => format!("{prefix}/{}/**", table.name()),
        };
        let tx = tx.clone();
        subscribers.push(
            session
                .declare_subscriber(&key)
                .callback(move |s| {
                    // Blocks when the queue is full: the transport stops reading, the
                    // producer's congestion control makes it wait.
                    let _ = tx.send((
                        s.key_expr().to_string(),
                        s.payload().to_bytes().into_owned(),
                    ));
                })
                .wait()
                .map_err(zerr(format!("subscribing to {key}")))?,
        );
        progress.note(&format!("node {:?}: subscribed to {key}", options.stage));
    }
    drop(tx);
    let started = Instant::now();
    let mut streams: BTreeMap<String, Stream> = BTreeMap::new();
    let mut report = NodeReport {
        stage: options.stage,
        traversals: Vec::new(),
        bad_samples: 0,
    };
    // Traversals dropped because one of their messages could not be processed: what else
    // comes of them is counted, not processed.
    let mut dropped: BTreeSet<String> = BTreeSet::new();
    loop {
        if options
            .exit_after
            .is_some_and(|n| report.traversals.len() >= n)
        {
            return Ok(report);
        }
        if let Some(t) = options.timeout
            && started.elapsed() > t
        {
            bail!(
                "node {:?}: {} of {} traversals complete after {:.0} s",
                options.stage,
                report.traversals.len(),
                options.exit_after.unwrap_or(0),
                t.as_secs_f64()
            );
        }
        let (key, payload) = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(x) => x,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => continue,
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => return Ok(report),
        };
        // A sample that is not a larc message of this node's inputs (random bytes, Arrow IPC
        // without larc's table metadata, another table, a malformed position) is reported with
        // its key and counted, as `larc localize` does; the node keeps serving.
        let bad = |report: &mut NodeReport, what: &str, e: &dyn std::fmt::Display| {
            report.bad_samples += 1;
            progress.note(&format!(
                "node {:?}: bad sample on {key}: {what}{e} ({} bad so far)",
                options.stage, report.bad_samples
            ));
        };
        let message = match TableMessage::decode(&payload, &key) {
            Ok(m) => m,
            Err(e) => {
                bad(&mut report, "", &format!("{e:#}"));
                continue;
            }
        };
        let traversal = match message.get(keys::TRAVERSAL) {
            Some(t) => t.to_owned(),
            None => from_key_chunk(key.split('/').nth(3).unwrap_or_default()),
        };
        if dropped.contains(&traversal) {
            bad(
                &mut report,
                &format!("traversal {traversal} was dropped earlier: "),
                &"message ignored",
            );
            continue;
        }
        let new = !streams.contains_key(&traversal);
        let stream = streams
            .entry(traversal.clone())
            .or_insert_with(|| Stream::new(&traversal, options.stage.inputs()));
        if let Err(e) = stream.add(message, &key) {
            if new {
                streams.remove(&traversal);
            }
            bad(&mut report, "", &format!("{e:#}"));
            continue;
        }
        match stream.advance(session, &prefix, &mut compute, options, progress) {
            Ok(Some(done)) => {
                progress.note(&format!(
                    "node {:?}: traversal {} done ({} messages in, {} out, {} rows)",
                    options.stage,
                    done.traversal,
                    done.messages_in,
                    done.messages_out,
                    done.rows_out
                ));
                streams.remove(&traversal);
                report.traversals.push(done);
            }
            Ok(None) => {}
            Err(e) if e.downcast_ref::<BadInput>().is_some() => {
                streams.remove(&traversal);
                dropped.insert(traversal.clone());
                bad(
                    &mut report,
                    &format!("traversal {traversal} cannot be processed and is dropped: "),
                    &e,
                );
            }
            Err(e) => return Err(e),
        }
    }
}

/// One input table of one traversal as it arrives.
#[derive(Default)]
struct Input {
    data: BTreeMap<(u32, u32), TableMessage>,
    ends: BTreeMap<u32, TableMessage>,
    shards: Option<u32>,
    last: Option<TableMessage>,
}

/// A traversal flowing through the node.
struct Stream {
    traversal: String,
    inputs: BTreeMap<Table, Input>,
    processed: BTreeSet<(u32, u32)>,
    /// Output batches by (shard, seq), for the persisted table.
    output: BTreeMap<(u32, u32), Vec<RecordBatch>>,
    shards_closed: BTreeSet<u32>,
    messages_in: u64,
    messages_out: u64,
    /// Rows received per input table, to check the counts their provenance declares.
    rows_in: BTreeMap<Table, u64>,
    acc: Accumulated,
}

/// A frame with fewer keypoints than asked for: (traversal, frame, keypoints).
type Fewer = (String, u32, usize);

/// What the persisted table's provenance needs from every message.
#[derive(Default)]
struct Accumulated {
    fewer: BTreeMap<(u32, u32), Vec<Fewer>>,
    grey_frames: u64,
    scores: Vec<ScoreRow>,
}

impl Stream {
    fn new(traversal: &str, tables: &[Table]) -> Stream {
        Stream {
            traversal: traversal.to_owned(),
            inputs: tables.iter().map(|t| (*t, Input::default())).collect(),
            processed: BTreeSet::new(),
            output: BTreeMap::new(),
            shards_closed: BTreeSet::new(),
            messages_in: 0,
            messages_out: 0,
            rows_in: BTreeMap::new(),
            acc: Accumulated::default(),
        }
    }

    fn add(&mut self, m: TableMessage, key: &str) -> anyhow::Result<()> {
        let input = self
            .inputs
            .get_mut(&m.table)
            .with_context(|| format!("{key}: a `{}` message this node does not take", m.table))?;
        let shard = u32::try_from(m.number(keys::SHARD)?)?;
        if m.is_end() {
            if let Some(s) = m.get(keys::SHARDS) {
                input.shards = Some(
                    s.parse()
                        .with_context(|| format!("{key}: bad larc.shards"))?,
                );
            }
            if m.get(keys::FINAL) == Some("true") {
                input.last = Some(m.clone());
            }
            input.ends.insert(shard, m);
        } else {
            let seq = u32::try_from(m.number(keys::SEQ)?)?;
            self.messages_in += 1;
            *self.rows_in.entry(m.table).or_insert(0) += m.rows() as u64;
            input.data.insert((shard, seq), m);
        }
        Ok(())
    }

    /// Processes what can be processed; returns the traversal's report when it is complete.
    fn advance(
        &mut self,
        session: &zenoh::Session,
        prefix: &str,
        compute: &mut Compute,
        options: &NodeOptions,
        progress: &Progress,
    ) -> anyhow::Result<Option<TraversalDone>> {
        let out_table = options.stage.output();
        let out_key = |shard: u32| {
            format!(
                "{prefix}/{}/{}/{shard}",
                out_table.name(),
                key_chunk(&self.traversal)
            )
        };
        // Data messages present in every input and not yet processed, in order.
        let first = self
            .inputs
            .values()
            .next()
            .context("a node without inputs")?;
        let ready: Vec<(u32, u32)> = first
            .data
            .keys()
            .filter(|k| !self.processed.contains(k))
            .filter(|k| self.inputs.values().all(|i| i.data.contains_key(k)))
            .copied()
            .collect();
        for k in ready {
            let parts: Vec<&TableMessage> = self
                .inputs
                .values()
                .filter_map(|i| i.data.get(&k))
                .collect();
            let batches = compute
                .process(&parts, k, &mut self.acc, progress)
                .map_err(bad_input)?;
            self.processed.insert(k);
            for i in self.inputs.values_mut() {
                // Frames are large: drop them once used.
                i.data.remove(&k);
            }
            if let Some(batches) = batches {
                let m = TableMessage::new(out_table, batches.clone())
                    .with(keys::TRAVERSAL, &self.traversal)
                    .with(keys::SHARD, k.0)
                    .with(keys::SEQ, k.1);
                put(session, &out_key(k.0), m.encode()?)?;
                self.messages_out += 1;
                self.output.insert(k, batches);
            }
        }
        // Shards whose every input has ended and whose messages are all processed.
        let first = self
            .inputs
            .values()
            .next()
            .context("a node without inputs")?;
        let mut closable = Vec::new();
        for (&shard, end) in &first.ends {
            if self.shards_closed.contains(&shard) {
                continue;
            }
            let complete = self.inputs.values().all(|i| match i.ends.get(&shard) {
                Some(e) => {
                    let n = e.number(keys::MESSAGES).unwrap_or(u64::MAX);
                    (0..n).all(|s| self.processed.contains(&(shard, s as u32)))
                }
                None => false,
            });
            if complete {
                closable.push((shard, end.number(keys::MESSAGES)?));
            }
        }
        // Every end-of-stream says how many shards the traversal has.
        let Some(total) = self.inputs.values().find_map(|i| i.shards) else {
            return Ok(None);
        };
        let filter = options.stage == Stage::Filter;
        for (shard, _) in &closable {
            // The last shard's end-of-stream waits until the table is complete, and filter
            // publishes everything at the end.
            if *shard + 1 == total || filter {
                continue;
            }
            self.shards_closed.insert(*shard);
            let n = self.output.range((*shard, 0)..=(*shard, u32::MAX)).count();
            let rows: usize = self
                .output
                .range((*shard, 0)..=(*shard, u32::MAX))
                .flat_map(|(_, b)| b.iter().map(RecordBatch::num_rows))
                .sum();
            let m = TableMessage::new(out_table, vec![])
                .with(keys::TRAVERSAL, &self.traversal)
                .with(keys::SHARD, shard)
                .with(keys::END_OF_STREAM, "true")
                .with(keys::MESSAGES, n)
                .with(keys::ROWS, rows)
                .with(keys::SHARDS, total);
            put(session, &out_key(*shard), m.encode()?)?;
        }
        let all_closable = (0..total)
            .all(|s| self.shards_closed.contains(&s) || closable.iter().any(|(c, _)| *c == s));
        if !all_closable || !self.inputs.values().all(|i| i.last.is_some()) {
            return Ok(None);
        }
        // The traversal is complete: write the table, publish what is left and the final end.
        let upstream: BTreeMap<Table, (String, Provenance)> = self
            .inputs
            .iter()
            .filter_map(|(t, i)| i.last.as_ref().map(|m| (*t, m)))
            .map(|(t, m)| {
                let origin = format!("{prefix} {} {}", t, self.traversal);
                let hash = m.get(keys::HASH).unwrap_or_default().to_owned();
                let prov = prov_from(m.get(keys::PROVENANCE).unwrap_or("{}"), &origin)
                    .map_err(bad_input)?;
                // Counts from a peer are checked against the rows it sent, as a file's are.
                prov.check_declared(self.rows_in.get(&t).copied().unwrap_or(0), &origin)
                    .map_err(|e| bad_input(e.into()))?;
                Ok((t, (hash, prov)))
            })
            .collect::<anyhow::Result<_>>()?;
        let (written, extra_messages) = compute.finish(
            &self.traversal,
            &self.output,
            &mut self.acc,
            &upstream,
            options,
            session,
            &out_key,
        )?;
        self.messages_out += extra_messages;
        let out_shards = if filter { 1 } else { total };
        let last_shard = out_shards - 1;
        let n = if filter {
            extra_messages
        } else {
            self.output
                .range((last_shard, 0)..=(last_shard, u32::MAX))
                .count() as u64
        };
        let rows: usize = if filter {
            written.table.rows as usize
        } else {
            self.output
                .range((last_shard, 0)..=(last_shard, u32::MAX))
                .flat_map(|(_, b)| b.iter().map(RecordBatch::num_rows))
                .sum()
        };
        let end = TableMessage::new(out_table, vec![])
            .with(keys::TRAVERSAL, &self.traversal)
            .with(keys::SHARD, last_shard)
            .with(keys::END_OF_STREAM, "true")
            .with(keys::MESSAGES, n)
            .with(keys::ROWS, rows)
            .with(keys::SHARDS, out_shards)
            .with(keys::FINAL, "true")
            .with(keys::HASH, &written.table.hash)
            .with(keys::PROVENANCE, &written.provenance);
        put(session, &out_key(last_shard), end.encode()?)?;
        Ok(Some(TraversalDone {
            traversal: self.traversal.clone(),
            messages_in: self.messages_in,
            messages_out: self.messages_out,
            rows_out: written.table.rows,
            hash: written.table.hash,
            persisted: written.persisted,
        }))
    }
}

fn put(session: &zenoh::Session, key: &str, bytes: Vec<u8>) -> anyhow::Result<()> {
    session
        .put(key, bytes)
        .congestion_control(CongestionControl::Block)
        .encoding(crate::arrow_encoding())
        .wait()
        .map_err(zerr(format!("publishing on {key}")))
}

/// A finished table: where it is (if persisted), its identity and provenance.
struct Finished {
    table: WrittenTable,
    provenance: String,
    persisted: Option<PathBuf>,
    /// Keeps a temporary table alive until its identity was taken.
    _tmp: Option<tempfile::TempDir>,
}

/// Writes a traversal's table into the persist folder, or a temporary one for its identity.
fn write_output(
    options: &NodeOptions,
    table: Table,
    traversal: &str,
    prov: &Provenance,
    batches: &[RecordBatch],
) -> anyhow::Result<Finished> {
    let (path, tmp, persisted) = match &options.persist {
        Some(dir) => {
            let p = dir.join(table_path(table, traversal));
            if let Some(d) = p.parent() {
                std::fs::create_dir_all(d)
                    .with_context(|| format!("{}: cannot create", d.display()))?;
            }
            (p.clone(), None, Some(p))
        }
        None => {
            let t = tempfile::tempdir()?;
            (t.path().join("table.parquet"), Some(t), None)
        }
    };
    let mut w = TableWriter::create(&path, table)?;
    for b in batches {
        w.write(b)?;
    }
    let table = w.finish(prov)?;
    Ok(Finished {
        table,
        provenance: prov_json(prov)?,
        persisted,
        _tmp: tmp,
    })
}

/// A stage's computation and what it loaded once.
struct Compute {
    stage: Stage,
    keypoints: larc_keypoints::Params,
    histograms: larc_histograms::Params,
    vocabulary: Option<(PathBuf, String, Provenance, larc_clustering::Vocabulary)>,
    index: Option<(PathBuf, String, Provenance, larc_tfidf::TfidfIndex)>,
    tfidf: larc_runner::pipeline_file::TfidfSection,
    hmm: larc_hmm::Params,
}

impl Compute {
    fn new(options: &NodeOptions) -> anyhow::Result<Compute> {
        let p = options.pipeline.as_deref();
        let s = &options.sets;
        let keypoints: larc_keypoints::Params = section_params(p, "keypoints", s)?;
        keypoints.validate()?;
        let histograms: larc_histograms::Params = section_params(p, "histograms", s)?;
        histograms.validate()?;
        let tfidf: larc_runner::pipeline_file::TfidfSection = section_params(p, "tfidf", s)?;
        tfidf.score_params().validate()?;
        let hmm: larc_hmm::Params = section_params(p, "hmm", s)?;
        hmm.validate()?;
        let vocabulary = match (options.stage, &options.vocabulary) {
            (Stage::Words, Some(v)) => {
                let (prov, vocab) = larc_kernels::vocabulary::read_vocabulary(v)?;
                Some((v.clone(), tables::hash_file(v)?, prov, vocab))
            }
            (Stage::Words, None) => bail!("the words node needs --vocabulary FILE (or --map RUN)"),
            _ => None,
        };
        let index = match (options.stage, &options.index) {
            (Stage::Score, Some(i)) => {
                let (prov, index) = larc_kernels::index::read_index(i)?;
                Some((i.clone(), tables::hash_file(i)?, prov, index))
            }
            (Stage::Score, None) => bail!("the score node needs --index FILE (or --map RUN)"),
            _ => None,
        };
        if options.stage == Stage::Score && tfidf.query != larc_tfidf::Grouping::Image {
            bail!(
                "the score node scores image queries (tfidf.query = \"image\"); group queries need whole traversals: use `larc score`"
            );
        }
        Ok(Compute {
            stage: options.stage,
            keypoints,
            histograms,
            vocabulary,
            index,
            tfidf,
            hmm,
        })
    }

    /// One input message (one per input table, same shard and sequence) into output batches;
    /// `None` when the stage publishes only at the end (filter).
    fn process(
        &mut self,
        parts: &[&TableMessage],
        at: (u32, u32),
        acc: &mut Accumulated,
        progress: &Progress,
    ) -> anyhow::Result<Option<Vec<RecordBatch>>> {
        let rows_of =
            |m: &TableMessage| -> anyhow::Result<Vec<RecordBatch>> { Ok(m.batches.clone()) };
        match self.stage {
            Stage::Decode => Ok(None),
            Stage::Keypoints => {
                let mut frames_in = Vec::new();
                for b in rows_of(parts[0])? {
                    frames_in.extend(frames::from_batch(&b, "frames message")?);
                }
                let mut notes = larc_kernels::keypoints::KeypointNotes::default();
                let rows = larc_kernels::keypoints::keypoints_batch(
                    &frames_in,
                    &self.keypoints,
                    "frames message",
                    &mut notes,
                    progress,
                )?;
                acc.fewer.insert(at, notes.fewer);
                Ok(Some(vec![keypoints::to_batch(&rows)?]))
            }
            Stage::Histograms => {
                let (mut f, mut k) = (Vec::new(), Vec::new());
                for p in parts {
                    for b in &p.batches {
                        match p.table {
                            Table::Frames => f.extend(frames::from_batch(b, "frames message")?),
                            _ => k.extend(keypoints::from_batch(b, "keypoints message")?),
                        }
                    }
                }
                let (rows, grey) =
                    larc_kernels::histograms::descriptors_batch(&f, &k, &self.histograms)?;
                acc.grey_frames += grey;
                Ok(Some(vec![descriptors::to_batch(&rows)?]))
            }
            Stage::Words => {
                let (_, _, _, vocab) = self.vocabulary.as_ref().context("no vocabulary")?;
                let mut d = Vec::new();
                for b in &parts[0].batches {
                    d.extend(descriptors::from_batch(b, "descriptors message")?);
                }
                let w = larc_kernels::vocabulary::words_batch(vocab, &d)?;
                Ok(Some(vec![words::to_batch(&w)?]))
            }
            Stage::Score => {
                let (_, _, _, index) = self.index.as_ref().context("no index")?;
                let mut w = Vec::new();
                for b in &parts[0].batches {
                    w.extend(words::from_batch(b, "words message")?);
                }
                let rows = larc_kernels::score::score_frames(
                    index,
                    &w,
                    &self.tfidf.score_params(),
                    self.tfidf.exclude_recent,
                )?;
                Ok(Some(vec![scores::to_batch(&rows)?]))
            }
            Stage::Filter => {
                for b in &parts[0].batches {
                    acc.scores.extend(scores::from_batch(b, "scores message")?);
                }
                Ok(None)
            }
        }
    }

    /// Writes the traversal's table (and, for filter, publishes its messages); returns the
    /// table, the messages published here and the number of output shards.
    #[allow(clippy::too_many_arguments)]
    fn finish(
        &mut self,
        traversal: &str,
        output: &BTreeMap<(u32, u32), Vec<RecordBatch>>,
        acc: &mut Accumulated,
        upstream: &BTreeMap<Table, (String, Provenance)>,
        options: &NodeOptions,
        session: &zenoh::Session,
        out_key: &dyn Fn(u32) -> String,
    ) -> anyhow::Result<(Finished, u64)> {
        let up = |t: Table| -> anyhow::Result<&(String, Provenance)> {
            upstream
                .get(&t)
                .with_context(|| format!("no final end-of-stream of `{t}` for {traversal}"))
        };
        let input_name = |t: Table| table_path(t, traversal).display().to_string();
        let batches: Vec<RecordBatch> = output.values().flatten().cloned().collect();
        let out = options.stage.output();
        match self.stage {
            Stage::Decode => bail!("decode finishes elsewhere"),
            Stage::Keypoints => {
                let (hash, fprov) = up(Table::Frames)?;
                let fewer: Vec<(String, u32, usize)> =
                    acc.fewer.values().flatten().cloned().collect();
                let prov = larc_kernels::keypoints::keypoints_provenance(
                    &self.keypoints,
                    (&input_name(Table::Frames), hash),
                    fprov.traversals.clone(),
                    &fewer,
                )?;
                Ok((write_output(options, out, traversal, &prov, &batches)?, 0))
            }
            Stage::Histograms => {
                let (fh, fprov) = up(Table::Frames)?;
                let (kh, _) = up(Table::Keypoints)?;
                let prov = larc_kernels::histograms::histograms_provenance(
                    &self.histograms,
                    (&input_name(Table::Frames), fh),
                    (&input_name(Table::Keypoints), kh),
                    fprov.traversals.clone(),
                    acc.grey_frames,
                )?;
                Ok((write_output(options, out, traversal, &prov, &batches)?, 0))
            }
            Stage::Words => {
                let (dh, dprov) = up(Table::Descriptors)?;
                let (vpath, vhash, vprov, vocab) =
                    self.vocabulary.as_ref().context("no vocabulary")?;
                let prov = larc_kernels::vocabulary::words_provenance(
                    vocab,
                    vprov,
                    (&vpath.display().to_string(), vhash),
                    (&input_name(Table::Descriptors), dh),
                    dprov.traversals.clone(),
                )?;
                // As the local stage writes them: a words batch per descriptors batch read.
                let mut rows = Vec::new();
                for b in &batches {
                    rows.extend(words::from_batch(b, "words")?);
                }
                let rechunked = rows
                    .chunks(larc_kernels::batches::DESCRIPTOR_BATCH)
                    .map(words::to_batch)
                    .collect::<larc_schemas::Result<Vec<_>>>()?;
                Ok((write_output(options, out, traversal, &prov, &rechunked)?, 0))
            }
            Stage::Score => {
                let (wh, wprov) = up(Table::Words)?;
                let (ipath, ihash, iprov, index) = self.index.as_ref().context("no index")?;
                let prov = larc_kernels::score::scores_provenance(
                    &self.tfidf.score_params(),
                    self.tfidf.exclude_recent,
                    (
                        &(ipath.display().to_string(), ihash.clone()),
                        iprov,
                        &index.catalog(),
                    ),
                    (
                        &(input_name(Table::Words), wh.clone()),
                        &wprov.traversals,
                        None,
                    ),
                )?;
                // As the local stage writes them: in pieces of WRITE_BATCH rows.
                let mut rows = Vec::new();
                for b in &batches {
                    rows.extend(scores::from_batch(b, "scores")?);
                }
                let one = rows
                    .chunks(larc_kernels::batches::WRITE_BATCH)
                    .map(scores::to_batch)
                    .collect::<larc_schemas::Result<Vec<_>>>()?;
                Ok((write_output(options, out, traversal, &prov, &one)?, 0))
            }
            Stage::Filter => {
                let (sh, sprov) = up(Table::Scores)?;
                let origin = format!("scores of {traversal}");
                // The catalogue and frame counts came from a peer: checked against the rows
                // that came with them before the filter is sized by them.
                sprov.check_declared(acc.scores.len() as u64, &origin)?;
                let locations = match sprov.extra.get("locations") {
                    Some(text) => {
                        larc_schemas::location_index::LocationCatalog::from_json(text, &origin)?
                    }
                    None => bail!("{origin}: no larc.locations metadata"),
                };
                let counts: TraversalCounts = sprov.traversals.clone();
                let (rows, learned) =
                    larc_kernels::filter::filter_rows(&acc.scores, &locations, &counts, &self.hmm)
                        .with_context(|| origin.clone())?;
                let batches = rows
                    .chunks(larc_kernels::batches::WRITE_BATCH)
                    .map(posteriors::to_batch)
                    .collect::<larc_schemas::Result<Vec<_>>>()?;
                let prov = larc_kernels::filter::filter_provenance(
                    &self.hmm,
                    (&input_name(Table::Scores), sh),
                    &counts,
                    &locations,
                    learned.as_ref(),
                )?;
                let finished = write_output(options, out, traversal, &prov, &batches)?;
                for (seq, b) in batches.iter().enumerate() {
                    let m = TableMessage::new(out, vec![b.clone()])
                        .with(keys::TRAVERSAL, traversal)
                        .with(keys::SHARD, 0)
                        .with(keys::SEQ, seq);
                    put(session, &out_key(0), m.encode()?)?;
                }
                Ok((finished, batches.len() as u64))
            }
        }
    }
}

/// The decode node: decodes each traversal as `larc decode` does, then publishes it.
fn run_decode(
    session: &zenoh::Session,
    options: &NodeOptions,
    progress: &Progress,
) -> anyhow::Result<NodeReport> {
    if options.inputs.is_empty() {
        bail!("the decode node needs recordings or image folders to decode");
    }
    let params: larc_decode::Params =
        section_params(options.pipeline.as_deref(), "decode", &options.sets)?;
    let plans: Vec<(String, Vec<PathBuf>)> = match &options.traversal {
        Some(t) => vec![(t.clone(), options.inputs.clone())],
        None => options
            .inputs
            .iter()
            .map(|p| {
                let name = p
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "traversal".into());
                (name, vec![p.clone()])
            })
            .collect(),
    };
    let prefix = run_prefix(&options.run);
    let mut report = NodeReport {
        stage: Stage::Decode,
        traversals: Vec::new(),
        bad_samples: 0,
    };
    for (traversal, inputs) in plans {
        let (path, _tmp, persisted) = match &options.persist {
            Some(dir) => {
                let p = dir.join(table_path(Table::Frames, &traversal));
                if let Some(d) = p.parent() {
                    std::fs::create_dir_all(d)?;
                }
                (p.clone(), None, Some(p))
            }
            None => {
                let t = tempfile::tempdir()?;
                (t.path().join("frames.parquet"), Some(t), None)
            }
        };
        let req = larc_kernels::decode::DecodeRequest {
            inputs,
            out: path.clone(),
            topics: options.topics.clone(),
            traversal: Some(traversal.clone()),
            skip_bad: false,
            start: None,
            end: None,
            params: params.clone(),
        };
        larc_kernels::decode::decode(&req, progress)?;
        let hash = tables::hash_file(&path)?;
        let reader = TableReader::open_with_batch_size(
            &path,
            Table::Frames,
            options.frames_per_message.max(1),
        )?;
        let prov = reader.provenance_or_default();
        let messages = reader
            .rows
            .div_ceil(options.frames_per_message.max(1) as u64);
        let per_shard = options.shard_messages.max(1) as u64;
        let shards = messages.div_ceil(per_shard).max(1);
        let key = |shard: u64| format!("{prefix}/frames/{}/{shard}", key_chunk(&traversal));
        let first = session
            .declare_publisher(key(0))
            .congestion_control(CongestionControl::Block)
            .encoding(crate::arrow_encoding())
            .wait()
            .map_err(zerr(format!("declaring the publisher {}", key(0))))?;
        if !crate::wait_for_subscriber(&first, options.wait) {
            progress.note(&format!(
                "node decode: nobody subscribes to {}; publishing anyway",
                key(0)
            ));
        }
        progress.note(&format!(
            "node decode: publishing {traversal} ({} frames, {messages} messages, {shards} shards) on {prefix}/frames/{}/*",
            reader.rows,
            key_chunk(&traversal)
        ));
        let (mut seq, mut shard, mut rows_in_shard, mut sent) = (0u64, 0u64, 0u64, 0u64);
        let end_of = |shard: u64, n: u64, rows: u64, last: bool| -> anyhow::Result<Vec<u8>> {
            let mut m = TableMessage::new(Table::Frames, vec![])
                .with(keys::TRAVERSAL, &traversal)
                .with(keys::SHARD, shard)
                .with(keys::END_OF_STREAM, "true")
                .with(keys::MESSAGES, n)
                .with(keys::ROWS, rows)
                .with(keys::SHARDS, shards);
            if last {
                m = m
                    .with(keys::FINAL, "true")
                    .with(keys::HASH, &hash)
                    .with(keys::PROVENANCE, prov_json(&prov)?);
            }
            m.encode()
        };
        for b in reader {
            let b = b?;
            rows_in_shard += b.num_rows() as u64;
            let m = TableMessage::new(Table::Frames, vec![b])
                .with(keys::TRAVERSAL, &traversal)
                .with(keys::SHARD, shard)
                .with(keys::SEQ, seq);
            put(session, &key(shard), m.encode()?)?;
            sent += 1;
            seq += 1;
            if seq == per_shard && shard + 1 < shards {
                put(
                    session,
                    &key(shard),
                    end_of(shard, seq, rows_in_shard, false)?,
                )?;
                shard += 1;
                seq = 0;
                rows_in_shard = 0;
            }
        }
        put(
            session,
            &key(shard),
            end_of(shard, seq, rows_in_shard, true)?,
        )?;
        report.traversals.push(TraversalDone {
            traversal: traversal.clone(),
            messages_in: 0,
            messages_out: sent,
            rows_out: prov.traversals.values().map(|&n| u64::from(n)).sum(),
            hash,
            persisted,
        });
    }
    Ok(report)
}
