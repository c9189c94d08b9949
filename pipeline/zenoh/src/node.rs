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

use arrow_array::RecordBatch;
use larc_schemas::scores::ScoreRow;
use larc_schemas::{Provenance, Table, TraversalCounts};
use larc_schemas::{descriptors, frames, keypoints, posteriors, scores, words};
use serde::Serialize;
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use crate::wire::{TableMessage, keys};
use crate::{Error, Result, from_key_chunk, key_chunk, run_prefix};
use larc_io::progress::Progress;
use larc_io::tables::{self, TableReader, TableWriter, WrittenTable};

use larc_kernels::histograms::HistogramsStage;
use larc_kernels::keypoints::KeypointsStage;
use larc_kernels::stage::BatchStage;
pub use larc_kernels::stage::StageId;
use larc_kernels::vocabulary::WordsStage;

/// The stage `larc node NAME` runs (a name or alias of [`StageId`]), refused unless it streams.
pub fn node_stage(name: &str) -> Result<StageId> {
    let stage = StageId::parse(name)?;
    if !stage.streams() {
        let nodes: Vec<&str> = StageId::ALL
            .into_iter()
            .filter(|s| s.streams())
            .map(StageId::name)
            .collect();
        return Err(Error::NotANode {
            name: name.to_owned(),
            nodes: nodes.join(", "),
        });
    }
    Ok(stage)
}

/// What a node publishes and persists: its table, under the folder (and key) `larc run` gives
/// that artifact — the table's name, or a whole-image channel's own (`global`, `regional`,
/// `thumbnail`), so that two descriptors tables of one run never share a key.
#[derive(Clone, Copy, Debug)]
pub struct Output {
    pub table: Table,
    pub dir: &'static str,
}

impl Output {
    /// The output of the node `options` describe.
    pub fn of(options: &NodeOptions) -> Output {
        let table = options.stage.output();
        let dir = match options.stage {
            StageId::Global => larc_config::plan::descriptor_dir(options.channel),
            _ => table.name(),
        };
        Output { table, dir }
    }
}

/// The path of a traversal's table in a run folder, as `larc run` lays it out. The traversal
/// name comes from the network (or a recording's file and topic, `bag:/camera/image`): one
/// that is not a plain file name is made one that no other name shares, so it never reaches
/// another folder (`/`, `..`) or another traversal's file ([`larc_io::names::file_part`]).
pub fn table_path(table: Table, traversal: &str) -> PathBuf {
    PathBuf::from(table.name()).join(format!("{}.parquet", larc_io::names::file_part(traversal)))
}

/// What a node is asked to do.
#[derive(Clone, Debug)]
pub struct NodeOptions {
    pub stage: StageId,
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
    /// global: the whole-image channel it describes.
    pub channel: larc_global::Channel,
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
pub struct NodeSummary {
    pub stage: StageId,
    pub traversals: Vec<TraversalDone>,
    /// Samples that were not larc messages this node could use, or whose traversal could not
    /// be processed: each was reported (key and reason) and the node went on serving.
    pub bad_samples: u64,
}

/// The section of a pipeline file a node of `stage` reads its parameters from (the words node
/// reads none: its vocabulary is the map's, whole).
fn node_section(stage: StageId) -> Option<&'static str> {
    (stage != StageId::Words).then(|| stage.section())
}

/// Refuses a `--set` that would not act: one for a section this node does not read (it would
/// be another stage's parameter), or not of the form `section.key=value`.
pub fn check_node_sets(stage: StageId, sets: &[String]) -> Result<()> {
    for s in sets {
        let key = s
            .split_once('=')
            .map(|(k, _)| k.trim())
            .ok_or_else(|| Error::SetSyntax { set: s.clone() })?;
        let Some((section, _)) = key.split_once('.') else {
            return Err(Error::SetKey { set: s.clone() });
        };
        if node_section(stage) != Some(section) {
            return Err(Error::SetNotRead {
                set: s.clone(),
                stage,
                section: section.to_owned(),
                own: node_section(stage),
            });
        }
    }
    Ok(())
}

/// A stage's parameters: the pipeline file's section (if given), `--set section.key=value`
/// on top, the thesis' defaults for the rest.
pub fn section_params<T: serde::de::DeserializeOwned>(
    pipeline: Option<&Path>,
    section: &str,
    sets: &[String],
) -> Result<T> {
    let mut table = toml::Table::new();
    if let Some(p) = pipeline {
        let text = std::fs::read_to_string(p).map_err(|source| Error::ReadPipelineFile {
            path: p.to_path_buf(),
            source,
        })?;
        let doc: toml::Table = toml::from_str(&text).map_err(|source| Error::NotToml {
            path: p.to_path_buf(),
            source,
        })?;
        if let Some(toml::Value::Table(t)) = doc.get(section) {
            table = t.clone();
        }
    }
    for s in sets {
        let (key, value) = s
            .split_once('=')
            .ok_or_else(|| Error::SetSyntax { set: s.clone() })?;
        let Some((sec, param)) = key.trim().split_once('.') else {
            return Err(Error::SetKey { set: s.clone() });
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
        .map_err(|source| Error::NotParameters {
            section: section.to_owned(),
            source,
        })
}

fn prov_json(p: &Provenance) -> Result<String> {
    Ok(serde_json::to_string(&p.to_metadata())?)
}

fn prov_from(text: &str, origin: &str) -> Result<Provenance> {
    let map: BTreeMap<String, String> =
        serde_json::from_str(text).map_err(|source| Error::ProvenanceNotJson {
            origin: origin.to_owned(),
            source,
        })?;
    Provenance::from_metadata(&map, origin)?.ok_or_else(|| Error::ProvenanceWithoutTable {
        origin: origin.to_owned(),
    })
}

/// Runs a node until `exit_after` traversals are done (or for ever).
pub fn run_node(
    session: &zenoh::Session,
    options: &NodeOptions,
    progress: &Progress,
) -> Result<NodeSummary> {
    if options.stage == StageId::Decode {
        return run_decode(session, options, progress);
    }
    let compute = Compute::new(options)?;
    let prefix = run_prefix(&options.run);
    let (rx, _subscribers) = subscribe_inputs(session, options, &prefix, progress)?;
    // After the subscribers: a flush point that answers is one whose subscribers are declared.
    let _flush_point = crate::declare_flush_point(session)?;
    let started = Instant::now();
    let mut serving = Serving {
        session,
        options,
        progress,
        prefix,
        compute,
        streams: BTreeMap::new(),
        dropped: BTreeSet::new(),
        report: NodeSummary {
            stage: options.stage,
            traversals: Vec::new(),
            bad_samples: 0,
        },
    };
    loop {
        if options
            .exit_after
            .is_some_and(|n| serving.report.traversals.len() >= n)
        {
            return Ok(serving.report);
        }
        check_timeout(options, started, &serving.report)?;
        let (key, payload) = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(x) => x,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => continue,
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => return Ok(serving.report),
        };
        serving.sample(&key, &payload)?;
    }
}

/// What a node's subscribers hand over: the key and the payload of a sample.
type InputSample = (String, Vec<u8>);

/// Subscribes to the node's input tables (of one traversal, if asked), queueing what arrives.
fn subscribe_inputs(
    session: &zenoh::Session,
    options: &NodeOptions,
    prefix: &str,
    progress: &Progress,
) -> Result<(
    std::sync::mpsc::Receiver<InputSample>,
    Vec<zenoh::pubsub::Subscriber<()>>,
)> {
    let (tx, rx) = std::sync::mpsc::sync_channel::<InputSample>(options.queue.max(1));
    let mut subscribers = Vec::new();
    for table in options.stage.stream_inputs() {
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
                .map_err(|source| Error::Subscribe {
                    key: key.clone(),
                    source,
                })?,
        );
        progress.note(&format!("node {}: subscribed to {key}", options.stage));
    }
    drop(tx);
    Ok((rx, subscribers))
}

/// Fails when the node has run longer than its timeout.
fn check_timeout(options: &NodeOptions, started: Instant, report: &NodeSummary) -> Result<()> {
    if let Some(t) = options.timeout
        && started.elapsed() > t
    {
        return Err(Error::Timeout {
            stage: options.stage,
            done: report.traversals.len(),
            wanted: options.exit_after.unwrap_or(0),
            seconds: t.as_secs_f64(),
        });
    }
    Ok(())
}

/// A (non-decode) node serving its inputs: the traversals in flight and what it has done.
struct Serving<'a> {
    session: &'a zenoh::Session,
    options: &'a NodeOptions,
    progress: &'a Progress,
    prefix: String,
    compute: Compute,
    streams: BTreeMap<String, Stream>,
    /// Traversals dropped because one of their messages could not be processed: what else
    /// comes of them is counted, not processed.
    dropped: BTreeSet<String>,
    report: NodeSummary,
}

impl Serving<'_> {
    /// Reports and counts a sample that is not a larc message of this node's inputs (random
    /// bytes, Arrow IPC without larc's table metadata, another table, a malformed position),
    /// with its key, as `larc localize` does; the node keeps serving.
    fn bad(&mut self, key: &str, what: &str, e: &dyn std::fmt::Display) {
        self.report.bad_samples += 1;
        self.progress.note(&format!(
            "node {}: bad sample on {key}: {what}{e} ({} bad so far)",
            self.options.stage, self.report.bad_samples
        ));
    }

    /// Takes one input sample into its traversal and advances that traversal.
    fn sample(&mut self, key: &str, payload: &[u8]) -> Result<()> {
        let message = match TableMessage::decode(payload, key) {
            Ok(m) => m,
            Err(e) => {
                self.bad(key, "", &crate::chain(&e));
                return Ok(());
            }
        };
        let traversal = match message.get(keys::TRAVERSAL) {
            Some(t) => t.to_owned(),
            None => from_key_chunk(key.split('/').nth(3).unwrap_or_default()),
        };
        if self.dropped.contains(&traversal) {
            self.bad(
                key,
                &format!("traversal {traversal} was dropped earlier: "),
                &"message ignored",
            );
            return Ok(());
        }
        let new = !self.streams.contains_key(&traversal);
        let stream = self
            .streams
            .entry(traversal.clone())
            .or_insert_with(|| Stream::new(&traversal, self.options.stage.stream_inputs()));
        if let Err(e) = stream.add(message, key) {
            if new {
                self.streams.remove(&traversal);
            }
            self.bad(key, "", &crate::chain(&e));
            return Ok(());
        }
        let advanced = stream.advance(
            self.session,
            &self.prefix,
            &mut self.compute,
            self.options,
            self.progress,
        );
        self.settle(key, &traversal, advanced)
    }

    /// What advancing a traversal came to: notes and reports it when done, drops it when its
    /// input is bad, stops the node on its own errors.
    fn settle(
        &mut self,
        key: &str,
        traversal: &str,
        advanced: Result<Option<TraversalDone>>,
    ) -> Result<()> {
        match advanced {
            Ok(Some(done)) => {
                self.progress.note(&format!(
                    "node {}: traversal {} done ({} messages in, {} out, {} rows)",
                    self.options.stage,
                    done.traversal,
                    done.messages_in,
                    done.messages_out,
                    done.rows_out
                ));
                self.streams.remove(traversal);
                self.report.traversals.push(done);
            }
            Ok(None) => {}
            Err(Error::BadInput(e)) => {
                self.streams.remove(traversal);
                self.dropped.insert(traversal.to_owned());
                self.bad(
                    key,
                    &format!("traversal {traversal} cannot be processed and is dropped: "),
                    &crate::chain(&*e),
                );
            }
            Err(e) => return Err(e),
        }
        Ok(())
    }
}

/// One input table of one traversal as it arrives.
#[derive(Default)]
struct ArrivingTable {
    data: BTreeMap<(u32, u32), TableMessage>,
    ends: BTreeMap<u32, TableMessage>,
    shards: Option<u32>,
    last: Option<TableMessage>,
}

/// A traversal flowing through the node.
struct Stream {
    traversal: String,
    inputs: BTreeMap<Table, ArrivingTable>,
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
            inputs: tables
                .iter()
                .map(|t| (*t, ArrivingTable::default()))
                .collect(),
            processed: BTreeSet::new(),
            output: BTreeMap::new(),
            shards_closed: BTreeSet::new(),
            messages_in: 0,
            messages_out: 0,
            rows_in: BTreeMap::new(),
            acc: Accumulated::default(),
        }
    }

    fn add(&mut self, m: TableMessage, key: &str) -> Result<()> {
        let input = self
            .inputs
            .get_mut(&m.table)
            .ok_or_else(|| Error::NotTaken {
                key: key.to_owned(),
                table: m.table,
            })?;
        let position = |name: &'static str| -> Result<u32> {
            let value = m.number(name)?;
            u32::try_from(value).map_err(|source| Error::PositionRange {
                key: key.to_owned(),
                name,
                value,
                source,
            })
        };
        let shard = position(keys::SHARD)?;
        if m.is_end() {
            if let Some(s) = m.get(keys::SHARDS) {
                let shards: u32 = s.parse().map_err(|source| Error::BadShards {
                    key: key.to_owned(),
                    source,
                })?;
                // The last shard is `shards - 1`: a traversal has at least one.
                if shards == 0 {
                    return Err(Error::NoShards {
                        key: key.to_owned(),
                    });
                }
                input.shards = Some(shards);
            }
            if m.get(keys::FINAL) == Some("true") {
                input.last = Some(m.clone());
            }
            input.ends.insert(shard, m);
        } else {
            let seq = position(keys::SEQ)?;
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
    ) -> Result<Option<TraversalDone>> {
        let out = Output::of(options);
        self.process_ready(session, prefix, out, compute, progress)?;
        let closable = self.closable_shards()?;
        // Every end-of-stream says how many shards the traversal has.
        let Some(total) = self.inputs.values().find_map(|i| i.shards) else {
            return Ok(None);
        };
        let filter = options.stage == StageId::Posteriors;
        self.close_shards(session, prefix, out, &closable, total, filter)?;
        let all_closable = (0..total)
            .all(|s| self.shards_closed.contains(&s) || closable.iter().any(|(c, _)| *c == s));
        if !all_closable || !self.inputs.values().all(|i| i.last.is_some()) {
            return Ok(None);
        }
        // The traversal is complete: write the table, publish what is left and the final end.
        let upstream = self.upstream(prefix)?;
        self.complete(session, prefix, compute, options, &upstream, total)
            .map(Some)
    }

    /// Processes the data messages present in every input and not yet processed, in order,
    /// and publishes their outputs.
    fn process_ready(
        &mut self,
        session: &zenoh::Session,
        prefix: &str,
        out: Output,
        compute: &mut Compute,
        progress: &Progress,
    ) -> Result<()> {
        let first = self
            .inputs
            .values()
            .next()
            .ok_or(Error::NodeWithoutInputs)?;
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
                .map_err(Error::bad_input)?;
            self.processed.insert(k);
            for i in self.inputs.values_mut() {
                // Frames are large: drop them once used.
                i.data.remove(&k);
            }
            if let Some(batches) = batches {
                let m = TableMessage::new(out.table, batches.clone())
                    .with(keys::TRAVERSAL, &self.traversal)
                    .with(keys::SHARD, k.0)
                    .with(keys::SEQ, k.1);
                put(
                    session,
                    &shard_key(prefix, out.dir, &self.traversal, k.0),
                    m.encode()?,
                )?;
                self.messages_out += 1;
                self.output.insert(k, batches);
            }
        }
        Ok(())
    }

    /// Shards whose every input has ended and whose messages are all processed, with the
    /// message count of the first input's end-of-stream.
    fn closable_shards(&self) -> Result<Vec<(u32, u64)>> {
        let first = self
            .inputs
            .values()
            .next()
            .ok_or(Error::NodeWithoutInputs)?;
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
        Ok(closable)
    }

    /// The output messages and rows of one shard.
    fn shard_output(&self, shard: u32) -> (usize, usize) {
        let n = self.output.range((shard, 0)..=(shard, u32::MAX)).count();
        let rows: usize = self
            .output
            .range((shard, 0)..=(shard, u32::MAX))
            .flat_map(|(_, b)| b.iter().map(RecordBatch::num_rows))
            .sum();
        (n, rows)
    }

    /// Publishes the end-of-stream of every closable shard but the last.
    fn close_shards(
        &mut self,
        session: &zenoh::Session,
        prefix: &str,
        out: Output,
        closable: &[(u32, u64)],
        total: u32,
        filter: bool,
    ) -> Result<()> {
        for (shard, _) in closable {
            // The last shard's end-of-stream waits until the table is complete, and filter
            // publishes everything at the end.
            if *shard + 1 == total || filter {
                continue;
            }
            self.shards_closed.insert(*shard);
            let (n, rows) = self.shard_output(*shard);
            let m = TableMessage::new(out.table, vec![])
                .with(keys::TRAVERSAL, &self.traversal)
                .with(keys::SHARD, shard)
                .with(keys::END_OF_STREAM, "true")
                .with(keys::MESSAGES, n)
                .with(keys::ROWS, rows)
                .with(keys::SHARDS, total);
            put(
                session,
                &shard_key(prefix, out.dir, &self.traversal, *shard),
                m.encode()?,
            )?;
        }
        Ok(())
    }

    /// The hash and provenance of every input table, from its final end-of-stream, its
    /// declared counts checked against the rows received.
    fn upstream(&self, prefix: &str) -> Result<BTreeMap<Table, (String, Provenance)>> {
        self.inputs
            .iter()
            .filter_map(|(t, i)| i.last.as_ref().map(|m| (*t, m)))
            .map(|(t, m)| {
                let origin = format!("{prefix} {} {}", t, self.traversal);
                let hash = m.get(keys::HASH).unwrap_or_default().to_owned();
                let prov = prov_from(m.get(keys::PROVENANCE).unwrap_or("{}"), &origin)
                    .map_err(Error::bad_input)?;
                // Counts from a peer are checked against the rows it sent, as a file's are.
                prov.check_declared(self.rows_in.get(&t).copied().unwrap_or(0), &origin)
                    .map_err(|e| Error::from(e).bad_input())?;
                Ok((t, (hash, prov)))
            })
            .collect::<Result<_>>()
    }

    /// Writes the complete traversal's table, publishes what is left and the final
    /// end-of-stream.
    fn complete(
        &mut self,
        session: &zenoh::Session,
        prefix: &str,
        compute: &mut Compute,
        options: &NodeOptions,
        upstream: &BTreeMap<Table, (String, Provenance)>,
        total: u32,
    ) -> Result<TraversalDone> {
        let out = Output::of(options);
        let filter = options.stage == StageId::Posteriors;
        let out_key = |shard: u32| shard_key(prefix, out.dir, &self.traversal, shard);
        let (written, extra_messages) = compute.finish(
            &self.traversal,
            &self.output,
            &mut self.acc,
            upstream,
            options,
            session,
            &out_key,
        )?;
        self.messages_out += extra_messages;
        let out_shards = if filter { 1 } else { total };
        let last_shard = out_shards - 1;
        let (n, rows) = if filter {
            (extra_messages, written.table.rows as usize)
        } else {
            let (n, rows) = self.shard_output(last_shard);
            (n as u64, rows)
        };
        let end = TableMessage::new(out.table, vec![])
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
        Ok(TraversalDone {
            traversal: self.traversal.clone(),
            messages_in: self.messages_in,
            messages_out: self.messages_out,
            rows_out: written.table.rows,
            hash: written.table.hash,
            persisted: written.persisted,
        })
    }
}

/// The key of one shard of a traversal's output table (under its artifact's folder name).
fn shard_key(prefix: &str, dir: &str, traversal: &str, shard: u32) -> String {
    format!("{prefix}/{dir}/{}/{shard}", key_chunk(traversal))
}

fn put(session: &zenoh::Session, key: &str, bytes: Vec<u8>) -> Result<()> {
    session
        .put(key, bytes)
        .congestion_control(CongestionControl::Block)
        .encoding(crate::arrow_encoding())
        .wait()
        .map_err(|source| Error::Publish {
            key: key.to_owned(),
            source,
        })
}

/// A finished table: where it is (if persisted), its identity and provenance.
struct Finished {
    table: WrittenTable,
    provenance: String,
    persisted: Option<PathBuf>,
    /// Keeps a temporary table alive until its identity was taken.
    _tmp: Option<tempfile::TempDir>,
}

/// Where a traversal's table is written: the persist folder, else a temporary one (kept
/// alive by the returned directory); and the persisted path.
fn output_path(
    options: &NodeOptions,
    traversal: &str,
) -> Result<(PathBuf, Option<tempfile::TempDir>, Option<PathBuf>)> {
    Ok(match &options.persist {
        Some(dir) => {
            let out = Output::of(options);
            let p = dir
                .join(out.dir)
                .join(format!("{}.parquet", larc_io::names::file_part(traversal)));
            if let Some(d) = p.parent() {
                std::fs::create_dir_all(d).map_err(|source| Error::CreateFolder {
                    path: d.to_path_buf(),
                    source,
                })?;
            }
            (p.clone(), None, Some(p))
        }
        None => {
            let t = tempfile::tempdir().map_err(Error::TempFolder)?;
            (
                t.path()
                    .join(format!("{}.parquet", Output::of(options).dir)),
                Some(t),
                None,
            )
        }
    })
}

/// Writes a traversal's table into the persist folder, or a temporary one for its identity.
fn write_output(
    options: &NodeOptions,
    traversal: &str,
    prov: &Provenance,
    batches: &[RecordBatch],
) -> Result<Finished> {
    let (path, tmp, persisted) = output_path(options, traversal)?;
    let mut w = TableWriter::create(&path, options.stage.output())?;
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
    stage: StageId,
    keypoints: larc_keypoints::Params,
    histograms: larc_histograms::Params,
    vocabulary: Option<(PathBuf, String, Provenance, larc_clustering::Vocabulary)>,
    index: Option<(PathBuf, String, Provenance, larc_tfidf::TfidfIndex)>,
    tfidf: larc_config::TfidfSection,
    hmm: larc_hmm::Params,
    /// The global node's channel parameters and stage.
    global: Option<(larc_global::GlobalParams, larc_kernels::global::GlobalStage)>,
}

impl Compute {
    fn new(options: &NodeOptions) -> Result<Compute> {
        check_node_sets(options.stage, &options.sets)?;
        let p = options.pipeline.as_deref();
        let s = &options.sets;
        let keypoints: larc_keypoints::Params = section_params(p, StageId::Keypoints.section(), s)?;
        keypoints.validate()?;
        let histograms: larc_histograms::Params =
            section_params(p, StageId::Histograms.section(), s)?;
        histograms.validate()?;
        let tfidf: larc_config::TfidfSection = section_params(p, StageId::Scores.section(), s)?;
        tfidf.score_params().validate()?;
        let hmm: larc_hmm::Params = section_params(p, StageId::Posteriors.section(), s)?;
        hmm.validate()?;
        let global = if options.stage == StageId::Global {
            let section: larc_config::GlobalSection =
                section_params(p, StageId::Global.section(), s)?;
            let params = section.channel_params(options.channel);
            params.validate()?;
            let stage = larc_kernels::global::GlobalStage::new(&params, "frames message".into())?;
            Some((params, stage))
        } else {
            None
        };
        let vocabulary = match (options.stage, &options.vocabulary) {
            (StageId::Words, Some(v)) => {
                let (prov, vocab) = larc_kernels::vocabulary::read_vocabulary(v)?;
                Some((v.clone(), tables::hash_file(v)?, prov, vocab))
            }
            (StageId::Words, None) => return Err(Error::WordsWithoutVocabulary),
            _ => None,
        };
        let index = match (options.stage, &options.index) {
            (StageId::Scores, Some(i)) => {
                let (prov, index) = larc_kernels::index::read_index(i)?;
                Some((i.clone(), tables::hash_file(i)?, prov, index))
            }
            (StageId::Scores, None) => return Err(Error::ScoreWithoutIndex),
            _ => None,
        };
        if options.stage == StageId::Scores && tfidf.query != larc_tfidf::Grouping::Image {
            return Err(Error::ScoreGroupQueries);
        }
        Ok(Compute {
            stage: options.stage,
            keypoints,
            histograms,
            vocabulary,
            index,
            tfidf,
            hmm,
            global,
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
    ) -> Result<Option<Vec<RecordBatch>>> {
        match self.stage {
            StageId::Decode => Ok(None),
            // The stages' own batch work, as the local and Ray engines run it; a message is a
            // batch.
            StageId::Keypoints => {
                let mut frames_in = Vec::new();
                for b in &parts[0].batches {
                    frames_in.extend(frames::from_batch(b, "frames message")?);
                }
                let mut stage = KeypointsStage::new(&self.keypoints, "frames message".into());
                let rows = stage.process(&frames_in, progress)?;
                acc.fewer.insert(at, stage.notes.fewer);
                Ok(Some(vec![keypoints::to_batch(&rows)?]))
            }
            StageId::Histograms => {
                let (mut f, mut k) = (Vec::new(), Vec::new());
                for p in parts {
                    for b in &p.batches {
                        match p.table {
                            Table::Frames => f.extend(frames::from_batch(b, "frames message")?),
                            _ => k.extend(keypoints::from_batch(b, "keypoints message")?),
                        }
                    }
                }
                let mut stage =
                    HistogramsStage::new(&self.histograms, "frames and keypoints messages".into());
                let rows = stage.describe(&f, &k)?;
                acc.grey_frames += stage.grey_frames;
                Ok(Some(vec![descriptors::to_batch(&rows)?]))
            }
            StageId::Global => {
                let (_, stage) = self.global.as_mut().ok_or(Error::NotLoaded {
                    what: "global channel",
                })?;
                let mut frames_in = Vec::new();
                for b in &parts[0].batches {
                    frames_in.extend(frames::from_batch(b, "frames message")?);
                }
                let rows = stage.process(&frames_in, progress)?;
                Ok(Some(vec![descriptors::to_batch(&rows)?]))
            }
            StageId::Words => {
                let (_, _, _, vocab) = self
                    .vocabulary
                    .as_ref()
                    .ok_or(Error::NotLoaded { what: "vocabulary" })?;
                let mut d = Vec::new();
                for b in &parts[0].batches {
                    d.extend(descriptors::from_batch(b, "descriptors message")?);
                }
                let w =
                    WordsStage::new(vocab, "descriptors message".into()).process(&d, progress)?;
                Ok(Some(vec![words::to_batch(&w)?]))
            }
            StageId::Scores => {
                let (_, _, _, index) = self
                    .index
                    .as_ref()
                    .ok_or(Error::NotLoaded { what: "index" })?;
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
            StageId::Posteriors => {
                for b in &parts[0].batches {
                    acc.scores.extend(scores::from_batch(b, "scores message")?);
                }
                Ok(None)
            }
            other => Err(Error::NotNodeStage { stage: other }),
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
    ) -> Result<(Finished, u64)> {
        let up = Upstream {
            tables: upstream,
            traversal,
        };
        let batches: Vec<RecordBatch> = output.values().flatten().cloned().collect();
        match self.stage {
            StageId::Decode => Err(Error::DecodeFinishes),
            StageId::Keypoints => Ok((self.finish_keypoints(&up, acc, options, &batches)?, 0)),
            StageId::Histograms => Ok((self.finish_histograms(&up, acc, options, &batches)?, 0)),
            StageId::Global => Ok((self.finish_global(&up, options, &batches)?, 0)),
            StageId::Words => Ok((self.finish_words(&up, options, &batches)?, 0)),
            StageId::Scores => Ok((self.finish_scores(&up, options, &batches)?, 0)),
            StageId::Posteriors => self.finish_filter(&up, acc, options, session, out_key),
            other => Err(Error::NotNodeStage { stage: other }),
        }
    }

    /// The keypoints table, with the frames' provenance and the frames short of keypoints.
    fn finish_keypoints(
        &self,
        up: &Upstream<'_>,
        acc: &Accumulated,
        options: &NodeOptions,
        batches: &[RecordBatch],
    ) -> Result<Finished> {
        let (hash, fprov) = up.get(Table::Frames)?;
        let fewer: Vec<(String, u32, usize)> = acc.fewer.values().flatten().cloned().collect();
        let prov = larc_kernels::keypoints::keypoints_provenance(
            &self.keypoints,
            (&up.input_name(Table::Frames), hash),
            fprov.traversals.clone(),
            &fewer,
        )?;
        write_output(options, up.traversal, &prov, batches)
    }

    /// A whole-image channel's descriptors table, with the frames' provenance.
    fn finish_global(
        &self,
        up: &Upstream<'_>,
        options: &NodeOptions,
        batches: &[RecordBatch],
    ) -> Result<Finished> {
        let (hash, fprov) = up.get(Table::Frames)?;
        let (params, _) = self.global.as_ref().ok_or(Error::NotLoaded {
            what: "global channel",
        })?;
        let prov = larc_kernels::global::global_provenance(
            params,
            (&up.input_name(Table::Frames), hash),
            fprov.traversals.clone(),
        )?;
        write_output(options, up.traversal, &prov, batches)
    }

    /// The descriptors table, with the frames' and keypoints' provenance.
    fn finish_histograms(
        &self,
        up: &Upstream<'_>,
        acc: &Accumulated,
        options: &NodeOptions,
        batches: &[RecordBatch],
    ) -> Result<Finished> {
        let (fh, fprov) = up.get(Table::Frames)?;
        let (kh, _) = up.get(Table::Keypoints)?;
        let prov = larc_kernels::histograms::histograms_provenance(
            &self.histograms,
            (&up.input_name(Table::Frames), fh),
            (&up.input_name(Table::Keypoints), kh),
            fprov.traversals.clone(),
            acc.grey_frames,
        )?;
        write_output(options, up.traversal, &prov, batches)
    }

    /// The words table, rechunked as the local stage writes it.
    fn finish_words(
        &self,
        up: &Upstream<'_>,
        options: &NodeOptions,
        batches: &[RecordBatch],
    ) -> Result<Finished> {
        let (dh, dprov) = up.get(Table::Descriptors)?;
        let (vpath, vhash, vprov, vocab) = self
            .vocabulary
            .as_ref()
            .ok_or(Error::NotLoaded { what: "vocabulary" })?;
        let prov = larc_kernels::vocabulary::words_provenance(
            vocab,
            vprov,
            (&vpath.display().to_string(), vhash),
            (&up.input_name(Table::Descriptors), dh),
            dprov.traversals.clone(),
        )?;
        // As the local stage writes them: a words batch per descriptors batch read.
        let rechunked = rechunk(
            batches,
            StageId::Words.batch_rows(),
            |b| words::from_batch(b, "words"),
            words::to_batch,
        )?;
        write_output(options, up.traversal, &prov, &rechunked)
    }

    /// The scores table, rechunked as the local stage writes it.
    fn finish_scores(
        &self,
        up: &Upstream<'_>,
        options: &NodeOptions,
        batches: &[RecordBatch],
    ) -> Result<Finished> {
        let (wh, wprov) = up.get(Table::Words)?;
        let (ipath, ihash, iprov, index) = self
            .index
            .as_ref()
            .ok_or(Error::NotLoaded { what: "index" })?;
        let prov = larc_kernels::score::scores_provenance(
            &self.tfidf.score_params(),
            self.tfidf.exclude_recent,
            (
                &(ipath.display().to_string(), ihash.clone()),
                iprov,
                &index.catalog(),
            ),
            (
                &(up.input_name(Table::Words), wh.clone()),
                &wprov.traversals,
                None,
            ),
        )?;
        // As the local stage writes them: in pieces of WRITE_BATCH rows.
        let one = rechunk(
            batches,
            larc_kernels::batches::WRITE_BATCH,
            |b| scores::from_batch(b, "scores"),
            scores::to_batch,
        )?;
        write_output(options, up.traversal, &prov, &one)
    }

    /// Filters the traversal's scores, writes the posteriors table and publishes it; returns
    /// it and the messages published.
    fn finish_filter(
        &self,
        up: &Upstream<'_>,
        acc: &Accumulated,
        options: &NodeOptions,
        session: &zenoh::Session,
        out_key: &dyn Fn(u32) -> String,
    ) -> Result<(Finished, u64)> {
        let traversal = up.traversal;
        let out = options.stage.output();
        let (sh, sprov) = up.get(Table::Scores)?;
        let origin = format!("scores of {traversal}");
        // The catalogue and frame counts came from a peer: checked against the rows
        // that came with them before the filter is sized by them.
        sprov.check_declared(acc.scores.len() as u64, &origin)?;
        let locations = match sprov.extra.get("locations") {
            Some(text) => larc_schemas::location_index::LocationCatalog::from_json(text, &origin)?,
            None => return Err(Error::NoLocations { origin }),
        };
        let counts: TraversalCounts = sprov.traversals.clone();
        let (rows, model) =
            larc_kernels::filter::filter_rows(&acc.scores, &locations, &counts, &self.hmm)
                .map_err(|source| Error::Filter {
                    origin: origin.clone(),
                    source: Box::new(source),
                })?;
        let batches = rows
            .chunks(larc_kernels::batches::WRITE_BATCH)
            .map(posteriors::to_batch)
            .collect::<larc_schemas::Result<Vec<_>>>()?;
        let prov = larc_kernels::filter::filter_provenance(
            &self.hmm,
            (&up.input_name(Table::Scores), sh),
            &counts,
            &locations,
            &model,
        )?;
        let finished = write_output(options, traversal, &prov, &batches)?;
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

/// The rows of `batches` cut again into batches of `size` rows.
fn rechunk<T>(
    batches: &[RecordBatch],
    size: usize,
    from_batch: impl Fn(&RecordBatch) -> larc_schemas::Result<Vec<T>>,
    to_batch: impl Fn(&[T]) -> larc_schemas::Result<RecordBatch>,
) -> Result<Vec<RecordBatch>> {
    let mut rows = Vec::new();
    for b in batches {
        rows.extend(from_batch(b)?);
    }
    Ok(rows
        .chunks(size)
        .map(to_batch)
        .collect::<larc_schemas::Result<Vec<_>>>()?)
}

/// The input tables of a finished traversal: their hashes and provenance.
struct Upstream<'a> {
    tables: &'a BTreeMap<Table, (String, Provenance)>,
    traversal: &'a str,
}

impl Upstream<'_> {
    /// The hash and provenance of one input table.
    fn get(&self, t: Table) -> Result<&(String, Provenance)> {
        self.tables.get(&t).ok_or_else(|| Error::NoFinalEnd {
            table: t,
            traversal: self.traversal.to_owned(),
        })
    }

    /// An input table's name in the run folder, as the local stage names it.
    fn input_name(&self, t: Table) -> String {
        table_path(t, self.traversal).display().to_string()
    }
}

/// The decode node: decodes each traversal as `larc decode` does, then publishes it.
fn run_decode(
    session: &zenoh::Session,
    options: &NodeOptions,
    progress: &Progress,
) -> Result<NodeSummary> {
    if options.inputs.is_empty() {
        return Err(Error::DecodeWithoutInputs);
    }
    check_node_sets(StageId::Decode, &options.sets)?;
    let params: larc_decode::Params =
        section_params(options.pipeline.as_deref(), "decode", &options.sets)?;
    let plans = decode_plans(options);
    let prefix = run_prefix(&options.run);
    let mut report = NodeSummary {
        stage: StageId::Decode,
        traversals: Vec::new(),
        bad_samples: 0,
    };
    for (traversal, inputs) in plans {
        report.traversals.push(decode_traversal(
            session, options, &params, &prefix, traversal, inputs, progress,
        )?);
    }
    Ok(report)
}

/// The traversals to decode and their inputs: all inputs as the named traversal, else one
/// traversal per input, named after the file.
fn decode_plans(options: &NodeOptions) -> Vec<(String, Vec<PathBuf>)> {
    match &options.traversal {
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
    }
}

/// Decodes one traversal into its frames table and publishes it.
fn decode_traversal(
    session: &zenoh::Session,
    options: &NodeOptions,
    params: &larc_decode::Params,
    prefix: &str,
    traversal: String,
    inputs: Vec<PathBuf>,
    progress: &Progress,
) -> Result<TraversalDone> {
    let (path, _tmp, persisted) = output_path(options, &traversal)?;
    let req = larc_ingest::decode::DecodeRequest {
        inputs,
        out: path.clone(),
        topics: options.topics.clone(),
        traversal: Some(traversal.clone()),
        skip_bad: false,
        start: None,
        end: None,
        params: params.clone(),
    };
    larc_ingest::decode::decode(&req, progress)?;
    let hash = tables::hash_file(&path)?;
    let reader =
        TableReader::open_with_batch_size(&path, Table::Frames, options.frames_per_message.max(1))?;
    let prov = reader.provenance_or_default();
    let messages = reader
        .rows
        .div_ceil(options.frames_per_message.max(1) as u64);
    let per_shard = options.shard_messages.max(1) as u64;
    let shards = messages.div_ceil(per_shard).max(1);
    let key = |shard: u64| format!("{prefix}/frames/{}/{shard}", key_chunk(&traversal));
    let _first = declare_first_publisher(session, options, &key(0), progress)?;
    progress.note(&format!(
        "node decode: publishing {traversal} ({} frames, {messages} messages, {shards} shards) on {prefix}/frames/{}/*",
        reader.rows,
        key_chunk(&traversal)
    ));
    let ends = FramesEnds {
        traversal: &traversal,
        shards,
        hash: &hash,
        prov: &prov,
    };
    let sent = publish_frames(session, &key, reader, per_shard, &ends)?;
    Ok(TraversalDone {
        traversal: traversal.clone(),
        messages_in: 0,
        messages_out: sent,
        rows_out: prov.traversals.values().map(|&n| u64::from(n)).sum(),
        hash,
        persisted,
    })
}

/// Declares the publisher of a traversal's first shard and waits (up to `--wait`) for a
/// subscriber; the publisher is kept until the traversal is published.
fn declare_first_publisher<'a>(
    session: &'a zenoh::Session,
    options: &NodeOptions,
    key: &str,
    progress: &Progress,
) -> Result<zenoh::pubsub::Publisher<'a>> {
    let first = session
        .declare_publisher(key.to_owned())
        .congestion_control(CongestionControl::Block)
        .encoding(crate::arrow_encoding())
        .wait()
        .map_err(|source| Error::DeclarePublisher {
            key: key.to_owned(),
            source,
        })?;
    if !crate::wait_for_subscriber(&first, options.wait) {
        progress.note(&format!(
            "node decode: nobody subscribes to {key}; publishing anyway"
        ));
    }
    Ok(first)
}

/// The end-of-stream messages of a decoded traversal's shards.
struct FramesEnds<'a> {
    traversal: &'a str,
    shards: u64,
    hash: &'a str,
    prov: &'a Provenance,
}

impl FramesEnds<'_> {
    /// The end-of-stream of a shard of `n` messages and `rows` rows; the last one carries
    /// the table's hash and provenance.
    fn encode(&self, shard: u64, n: u64, rows: u64, last: bool) -> Result<Vec<u8>> {
        let mut m = TableMessage::new(Table::Frames, vec![])
            .with(keys::TRAVERSAL, self.traversal)
            .with(keys::SHARD, shard)
            .with(keys::END_OF_STREAM, "true")
            .with(keys::MESSAGES, n)
            .with(keys::ROWS, rows)
            .with(keys::SHARDS, self.shards);
        if last {
            m = m
                .with(keys::FINAL, "true")
                .with(keys::HASH, self.hash)
                .with(keys::PROVENANCE, prov_json(self.prov)?);
        }
        m.encode()
    }
}

/// Publishes a frames table, `per_shard` messages a shard, each shard closed by its
/// end-of-stream; returns the data messages sent.
fn publish_frames(
    session: &zenoh::Session,
    key: &dyn Fn(u64) -> String,
    reader: TableReader,
    per_shard: u64,
    ends: &FramesEnds<'_>,
) -> Result<u64> {
    let (mut seq, mut shard, mut rows_in_shard, mut sent) = (0u64, 0u64, 0u64, 0u64);
    for b in reader {
        let b = b?;
        rows_in_shard += b.num_rows() as u64;
        let m = TableMessage::new(Table::Frames, vec![b])
            .with(keys::TRAVERSAL, ends.traversal)
            .with(keys::SHARD, shard)
            .with(keys::SEQ, seq);
        put(session, &key(shard), m.encode()?)?;
        sent += 1;
        seq += 1;
        if seq == per_shard && shard + 1 < ends.shards {
            put(
                session,
                &key(shard),
                ends.encode(shard, seq, rows_in_shard, false)?,
            )?;
            shard += 1;
            seq = 0;
            rows_in_shard = 0;
        }
    }
    put(
        session,
        &key(shard),
        ends.encode(shard, seq, rows_in_shard, true)?,
    )?;
    Ok(sent)
}

#[cfg(test)]
mod set_tests {
    use super::*;

    #[test]
    fn a_set_for_a_section_the_node_does_not_read_is_refused() {
        let sets = |v: &[&str]| v.iter().map(|s| (*s).to_owned()).collect::<Vec<_>>();
        check_node_sets(StageId::Keypoints, &sets(&["keypoints.keypoints=30"])).unwrap();
        check_node_sets(StageId::Posteriors, &sets(&["hmm.jump=0.01"])).unwrap();
        check_node_sets(StageId::Scores, &sets(&["tfidf.top_k=5"])).unwrap();
        for (stage, set, says) in [
            (
                StageId::Posteriors,
                "keypoints.keypoints=30",
                "reads only [hmm]",
            ),
            (StageId::Scores, "hmm.jump=0.1", "reads only [tfidf]"),
            (StageId::Words, "vocabulary.k=4", "takes no parameters"),
            (
                StageId::Keypoints,
                "keypoint.keypoints=30",
                "[keypoint] is another stage's",
            ),
            (StageId::Decode, "decode", "expected section.key=value"),
        ] {
            let err = check_node_sets(stage, &sets(&[set])).unwrap_err();
            assert!(
                matches!(
                    err,
                    Error::SetNotRead { .. } | Error::SetSyntax { .. } | Error::SetKey { .. }
                ),
                "{err}"
            );
            let err = err.to_string();
            assert!(
                err.contains(says) && err.contains(set.split('=').next().unwrap()),
                "{err}"
            );
        }
    }
}
