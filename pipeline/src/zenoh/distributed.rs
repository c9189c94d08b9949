//! Distributed runs: a coordinator hands shards of the front-end stages to `larc worker`
//! processes through Zenoh, and writes every table itself.
//!
//! # Why the run folder is byte-identical
//!
//! The coordinator is a [`ShardExecutor`]: `larc run` calls it instead of the local decode,
//! keypoints, histograms and words functions. It reads its input table exactly as the local
//! stage does (the same record batches: 32 frames, or 8192 descriptors), sends each batch to a
//! worker, and writes each returned batch through [`TableWriter`] in the same order, with the
//! same batch boundaries and the same provenance as the local stage. Workers only compute rows.
//! Parquet bytes depend on nothing else, so the tables are the ones a local run writes.
//!
//! Decode is split the same way: the coordinator parses the recording with header-only checks
//! (cheap: it reads sizes), and workers fully decode every image to verify it, which is what
//! costs time; a bad image fails the run as it would locally.
//!
//! # Work distribution
//!
//! A shard is [`CoordinatorOptions::batches_per_shard`] consecutive batches of one table of one
//! traversal. The coordinator declares, under `larc/<run>`:
//!
//! - a liveliness token `coordinator`, by which workers find runs;
//! - a queryable `work`: a worker's query gets the next shard (an [`Envelope`] with the input
//!   rows and the stage's parameters), "wait" when everything is handed out, or "finished";
//! - a queryable `result`: a worker hands in a shard's rows and gets an acknowledgement;
//! - a queryable `blob/<hash>`: shared inputs (the vocabulary table), fetched once per worker.
//!
//! Workers declare a liveliness token `workers/<id>`. When a token disappears (the process died,
//! was killed or lost its connection), the shards that worker held go back to the front of the
//! queue and the next worker that asks gets them. A result is accepted once per shard: a late
//! duplicate from a worker that was given up on is acknowledged and dropped. Workers that join
//! late simply start asking. The coordinator reads only a window of shards ahead of the first
//! unfinished one, so its memory does not grow with the recording.

use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use arrow_array::RecordBatch;
use larc_schemas::columns::Columns;

use larc_schemas::{Table, descriptors, frames, keypoints, words};
use rayon::prelude::*;
use zenoh::query::Query;
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Session, Wait};

use super::wire::{Envelope, TableMessage};
use super::{key_chunk, run_prefix, zerr};
use crate::frontend::KeypointStream;
use crate::progress::Progress;
use crate::runner::ShardExecutor;
use crate::tables::{self, TableReader, TableWriter, WrittenTable};

/// Frames per batch, as the local decode, keypoints and histograms stages read and write them.
const FRAME_BATCH: usize = 32;
/// Descriptors per batch, as the local words stage reads them.
const DESCRIPTOR_BATCH: usize = 8192;
/// How long a worker waits for the coordinator to answer a request for work.
const WORK_TIMEOUT: Duration = Duration::from_secs(10);
/// How long a worker waits for a result to be acknowledged.
const RESULT_TIMEOUT: Duration = Duration::from_secs(120);

/// How the coordinator splits and hands out work.
#[derive(Clone, Debug)]
pub struct CoordinatorOptions {
    /// The run's id, the `<run>` of its key expressions.
    pub run_id: String,
    /// Batches of the local stage per shard (frames: 32 each; descriptors: 8192 each).
    pub batches_per_shard: usize,
    /// Shards read ahead of the first unfinished one.
    pub window: usize,
}

impl Default for CoordinatorOptions {
    fn default() -> Self {
        CoordinatorOptions {
            run_id: "run".to_owned(),
            batches_per_shard: 1,
            window: 16,
        }
    }
}

/// What one worker did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct WorkerStats {
    pub shards: u64,
    pub alive: bool,
    /// Shards taken back from it because it left before finishing them.
    pub reassigned: u64,
    /// Its liveliness token went away: no more work for it until it comes back.
    #[serde(skip)]
    left: bool,
}

struct StageState {
    name: String,
    epoch: u64,
    expected: u32,
    /// Encoded jobs of shards that are queued or in flight.
    payloads: HashMap<u32, Arc<Vec<u8>>>,
    pending: VecDeque<u32>,
    in_flight: HashMap<u32, String>,
    results: HashMap<u32, Envelope>,
    done: HashSet<u32>,
    by_worker: BTreeMap<String, u64>,
}

#[derive(Default)]
struct State {
    epoch: u64,
    stage: Option<StageState>,
    workers: BTreeMap<String, WorkerStats>,
    finished: bool,
    error: Option<String>,
    /// Lines for the user, printed by the thread that owns the progress display.
    notes: Vec<String>,
}

struct Inner {
    prefix: String,
    state: Mutex<State>,
    changed: Condvar,
    blobs: Mutex<HashMap<String, Arc<Vec<u8>>>>,
}

impl Inner {
    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

enum Event {
    Work(Query),
    Result(Query),
    Blob(Query),
    Liveliness(Sample),
}

/// The coordinator of a distributed run: a [`ShardExecutor`] over Zenoh workers.
pub struct Coordinator {
    inner: Arc<Inner>,
    options: CoordinatorOptions,
    stop: Arc<AtomicBool>,
    service: Option<std::thread::JoinHandle<()>>,
    // Declarations live as long as the coordinator.
    _token: zenoh::liveliness::LivelinessToken,
    _queryables: Vec<zenoh::query::Queryable<()>>,
    _liveliness: zenoh::pubsub::Subscriber<()>,
    _session: Session,
}

fn version() -> &'static str {
    larc_schemas::LARC_VERSION
}

impl Coordinator {
    /// Declares the run's key expressions on `session` and starts answering workers.
    pub fn start(session: Session, options: CoordinatorOptions) -> anyhow::Result<Coordinator> {
        let prefix = run_prefix(&options.run_id);
        let inner = Arc::new(Inner {
            prefix: prefix.clone(),
            state: Mutex::new(State::default()),
            changed: Condvar::new(),
            blobs: Mutex::new(HashMap::new()),
        });
        let (tx, rx) = mpsc::channel::<Event>();
        let mut queryables = Vec::new();
        for (suffix, make) in [
            ("work", Event::Work as fn(Query) -> Event),
            ("result", Event::Result),
            ("blob/*", Event::Blob),
        ] {
            let tx = tx.clone();
            let key = format!("{prefix}/{suffix}");
            queryables.push(
                session
                    .declare_queryable(&key)
                    .callback(move |q| {
                        let _ = tx.send(make(q));
                    })
                    .wait()
                    .map_err(zerr(format!("declaring the queryable {key}")))?,
            );
        }
        let tx_l = tx.clone();
        let liveliness = session
            .liveliness()
            .declare_subscriber(format!("{prefix}/workers/*"))
            .callback(move |s| {
                let _ = tx_l.send(Event::Liveliness(s));
            })
            .wait()
            .map_err(zerr("declaring the worker liveliness subscriber"))?;
        let token = session
            .liveliness()
            .declare_token(format!("{prefix}/coordinator"))
            .wait()
            .map_err(zerr("declaring the coordinator's liveliness token"))?;
        let stop = Arc::new(AtomicBool::new(false));
        let service = {
            let inner = inner.clone();
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("larc-coordinator".into())
                .spawn(move || serve(&inner, &rx, &stop))
                .context("starting the coordinator thread")?
        };
        Ok(Coordinator {
            inner,
            options,
            stop,
            service: Some(service),
            _token: token,
            _queryables: queryables,
            _liveliness: liveliness,
            _session: session,
        })
    }

    /// The key prefix of the run, `larc/<run>`.
    pub fn prefix(&self) -> &str {
        &self.inner.prefix
    }

    /// Shards done per worker so far.
    pub fn workers(&self) -> BTreeMap<String, WorkerStats> {
        self.inner.lock().workers.clone()
    }

    /// Number of workers whose liveliness token is present.
    pub fn live_workers(&self) -> usize {
        self.inner
            .lock()
            .workers
            .values()
            .filter(|w| w.alive)
            .count()
    }

    /// Tells workers the run is over (they ask once more and get "finished") and waits up to
    /// `grace` for the live ones to leave.
    pub fn finish(&mut self, grace: Duration) {
        self.inner.lock().finished = true;
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline && self.live_workers() > 0 {
            std::thread::sleep(Duration::from_millis(50));
        }
        self.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.service.take() {
            let _ = h.join();
        }
    }

    /// Makes `bytes` fetchable by workers under `blob/<hash>`.
    fn publish_blob(&self, hash: &str, bytes: Vec<u8>) {
        self.inner
            .blobs
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(hash.to_owned(), Arc::new(bytes));
    }

    /// Runs one stage: `io` reads shards and writes results, in shard order.
    fn run_stage(
        &self,
        name: &str,
        expected: u32,
        io: &mut dyn StageIo,
        progress: &Progress,
    ) -> anyhow::Result<u32> {
        let epoch = {
            let mut st = self.inner.lock();
            st.epoch += 1;
            st.error = None;
            let epoch = st.epoch;
            st.stage = Some(StageState {
                name: name.to_owned(),
                epoch,
                expected,
                payloads: HashMap::new(),
                pending: VecDeque::new(),
                in_flight: HashMap::new(),
                results: HashMap::new(),
                done: HashSet::new(),
                by_worker: BTreeMap::new(),
            });
            epoch
        };
        let result = self.drive(name, epoch, io, progress);
        let mut st = self.inner.lock();
        let notes = std::mem::take(&mut st.notes);
        let stage = st.stage.take();
        drop(st);
        for n in notes {
            progress.note(&n);
        }
        if let (Ok(n), Some(s)) = (&result, stage) {
            let per: Vec<String> = s
                .by_worker
                .iter()
                .map(|(w, k)| format!("{w} {k}"))
                .collect();
            progress.note(&format!(
                "{name}: {n} shards done; shards per worker: {}",
                per.join(", ")
            ));
        }
        result
    }

    fn drive(
        &self,
        name: &str,
        epoch: u64,
        io: &mut dyn StageIo,
        progress: &Progress,
    ) -> anyhow::Result<u32> {
        let window = self.options.window.max(1) as u32;
        let (mut produced, mut written) = (0u32, 0u32);
        let mut exhausted = false;
        let mut last_progress = Instant::now();
        let mut last_hint = Instant::now();
        loop {
            while !exhausted && produced - written < window {
                match io.next_shard(produced)? {
                    Some(mut env) => {
                        env.header["run"] = serde_json::json!(self.options.run_id);
                        env.header["epoch"] = serde_json::json!(epoch);
                        env.header["shard"] = serde_json::json!(produced);
                        env.header["stage"] = serde_json::json!(name);
                        env.header["larc_version"] = serde_json::json!(version());
                        let bytes = Arc::new(env.encode()?);
                        let mut st = self.inner.lock();
                        if let Some(s) = st.stage.as_mut() {
                            s.payloads.insert(produced, bytes);
                            s.pending.push_back(produced);
                        }
                        drop(st);
                        self.inner.changed.notify_all();
                        produced += 1;
                    }
                    None => exhausted = true,
                }
            }
            if exhausted && written == produced {
                return Ok(produced);
            }
            let mut st = self.inner.lock();
            if let Some(e) = st.error.take() {
                bail!("{name}: {e}");
            }
            let ready = st.stage.as_mut().and_then(|s| s.results.remove(&written));
            let notes = std::mem::take(&mut st.notes);
            let live = st.workers.values().filter(|w| w.alive).count();
            match ready {
                Some(env) => {
                    drop(st);
                    for n in notes {
                        progress.note(&n);
                    }
                    io.consume(written, env)
                        .with_context(|| format!("{name}: shard {written}"))?;
                    written += 1;
                    last_progress = Instant::now();
                }
                None => {
                    let (st, _) = self
                        .inner
                        .changed
                        .wait_timeout(st, Duration::from_millis(200))
                        .unwrap_or_else(|e| e.into_inner());
                    drop(st);
                    for n in notes {
                        progress.note(&n);
                    }
                    if live == 0
                        && last_progress.elapsed() > Duration::from_secs(5)
                        && last_hint.elapsed() > Duration::from_secs(10)
                    {
                        progress.note(&format!(
                            "{name}: waiting for workers (none connected); start some with `larc worker --connect tcp/HOST:PORT --run {}`",
                            self.options.run_id
                        ));
                        last_hint = Instant::now();
                    }
                }
            }
        }
    }
}

impl Drop for Coordinator {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.service.take() {
            let _ = h.join();
        }
    }
}

/// The coordinator's service thread: answers workers until stopped.
fn serve(inner: &Inner, rx: &mpsc::Receiver<Event>, stop: &AtomicBool) {
    while !stop.load(Ordering::SeqCst) {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(Event::Work(q)) => on_work(inner, &q),
            Ok(Event::Result(q)) => on_result(inner, &q),
            Ok(Event::Blob(q)) => on_blob(inner, &q),
            Ok(Event::Liveliness(s)) => on_liveliness(inner, &s),
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => return,
        }
    }
}

fn reply(q: &Query, env: &Envelope) {
    match env.encode() {
        Ok(bytes) => reply_bytes(q, bytes),
        Err(e) => tracing::warn!("cannot encode a reply: {e}"),
    }
}

fn reply_bytes(q: &Query, bytes: impl Into<zenoh::bytes::ZBytes>) {
    if let Err(e) = q.reply(q.key_expr().clone(), bytes).wait() {
        tracing::warn!("cannot reply to {}: {e}", q.key_expr());
    }
}

fn worker_of(q: &Query) -> (String, serde_json::Value) {
    let v: serde_json::Value = q
        .payload()
        .and_then(|p| serde_json::from_slice(&p.to_bytes()).ok())
        .unwrap_or(serde_json::Value::Null);
    let id = v["worker"].as_str().unwrap_or("unknown").to_owned();
    (id, v)
}

fn on_work(inner: &Inner, q: &Query) {
    let (worker, request) = worker_of(q);
    if request["larc_version"].as_str() != Some(version()) {
        reply(
            q,
            &Envelope::header(serde_json::json!({
                "refused": format!(
                    "this coordinator is larc {}, the worker larc {}; results would not be byte-identical, use the same larc on every machine",
                    version(),
                    request["larc_version"].as_str().unwrap_or("unknown")
                )
            })),
        );
        return;
    }
    let mut guard = inner.lock();
    let st = &mut *guard;
    let w = st.workers.entry(worker.clone()).or_default();
    // A request that was on its way when the worker's token went away gets no work: the
    // shard would wait for a worker that is gone.
    let gone = w.left;
    if !w.alive && !gone {
        w.alive = true;
        st.notes.push(format!("worker {worker} joined"));
    }
    if st.finished {
        drop(guard);
        reply(q, &Envelope::header(serde_json::json!({"finished": true})));
        return;
    }
    let job = st.stage.as_mut().filter(|_| !gone).and_then(|s| {
        let shard = s.pending.pop_front()?;
        let payload = s.payloads.get(&shard)?.clone();
        s.in_flight.insert(shard, worker.clone());
        Some(payload)
    });
    drop(guard);
    match job {
        Some(bytes) => reply_bytes(q, bytes.as_slice().to_vec()),
        None => reply(q, &Envelope::header(serde_json::json!({"wait_ms": 100}))),
    }
}

fn on_result(inner: &Inner, q: &Query) {
    let origin = q.key_expr().to_string();
    let env = match q
        .payload()
        .map(|p| Envelope::decode(&p.to_bytes(), &origin))
    {
        Some(Ok(env)) => env,
        Some(Err(e)) => {
            let mut st = inner.lock();
            st.error = Some(format!("a worker sent a damaged result: {e:#}"));
            drop(st);
            inner.changed.notify_all();
            reply(q, &Envelope::header(serde_json::json!({"ok": false})));
            return;
        }
        None => {
            reply(q, &Envelope::header(serde_json::json!({"ok": false})));
            return;
        }
    };
    let worker = env.header["worker"]
        .as_str()
        .unwrap_or("unknown")
        .to_owned();
    let epoch = env.header["epoch"].as_u64();
    let shard = env.header["shard"]
        .as_u64()
        .and_then(|s| u32::try_from(s).ok());
    let mut guard = inner.lock();
    let st = &mut *guard;
    let mut accepted = false;
    if let (Some(stage), Some(epoch), Some(shard)) = (st.stage.as_mut(), epoch, shard)
        && stage.epoch == epoch
        && !stage.done.contains(&shard)
        && stage.payloads.contains_key(&shard)
    {
        if let Some(e) = env.header["error"].as_str() {
            st.error = Some(format!("shard {shard} failed on worker {worker}: {e}"));
        } else {
            stage.done.insert(shard);
            stage.in_flight.remove(&shard);
            stage.payloads.remove(&shard);
            stage.pending.retain(|&s| s != shard);
            *stage.by_worker.entry(worker.clone()).or_default() += 1;
            let done = stage.done.len();
            let per: Vec<String> = stage
                .by_worker
                .iter()
                .map(|(w, k)| format!("{w} {k}"))
                .collect();
            st.notes.push(format!(
                "{}: shard {shard} done by {worker} ({done}/{} shards; per worker: {})",
                stage.name,
                stage.expected.max(done as u32),
                per.join(", ")
            ));
            stage.results.insert(shard, env);
            st.workers.entry(worker).or_default().shards += 1;
            accepted = true;
        }
    }
    drop(guard);
    inner.changed.notify_all();
    reply(
        q,
        &Envelope::header(serde_json::json!({"ok": true, "accepted": accepted})),
    );
}

fn on_blob(inner: &Inner, q: &Query) {
    let key = q.key_expr().to_string();
    let hash = key.rsplit('/').next().unwrap_or_default().to_owned();
    let blob = inner
        .blobs
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .get(&hash)
        .cloned();
    match blob {
        Some(b) => reply_bytes(q, b.as_slice().to_vec()),
        None => {
            let _ = q.reply_err(format!("no blob {hash}")).wait();
        }
    }
}

fn on_liveliness(inner: &Inner, s: &Sample) {
    let key = s.key_expr().to_string();
    let worker = super::from_key_chunk(key.rsplit('/').next().unwrap_or_default());
    let mut guard = inner.lock();
    let st = &mut *guard;
    match s.kind() {
        SampleKind::Put => {
            let w = st.workers.entry(worker.clone()).or_default();
            w.left = false;
            if !w.alive {
                w.alive = true;
                st.notes.push(format!("worker {worker} joined"));
            }
        }
        SampleKind::Delete => {
            let w = st.workers.entry(worker.clone()).or_default();
            w.alive = false;
            w.left = true;
            let mut back: Vec<u32> = Vec::new();
            if let Some(stage) = st.stage.as_mut() {
                back = stage
                    .in_flight
                    .iter()
                    .filter(|(_, w)| **w == worker)
                    .map(|(s, _)| *s)
                    .collect();
                back.sort_unstable();
                for s in back.iter().rev() {
                    stage.in_flight.remove(s);
                    if !stage.done.contains(s) && !stage.pending.contains(s) {
                        stage.pending.push_front(*s);
                    }
                }
            }
            if let Some(w) = st.workers.get_mut(&worker) {
                w.reassigned += back.len() as u64;
            }
            st.notes.push(if back.is_empty() {
                format!("worker {worker} left")
            } else {
                format!(
                    "worker {worker} left; its unfinished shards {back:?} go to the other workers"
                )
            });
        }
    }
    drop(guard);
    inner.changed.notify_all();
}

/// One stage's side of the coordinator: where shards come from and where results go.
trait StageIo {
    /// The job of shard `shard` (shards are asked for in order), or `None` after the last.
    fn next_shard(&mut self, shard: u32) -> anyhow::Result<Option<Envelope>>;
    /// The result of shard `shard` (given in order).
    fn consume(&mut self, shard: u32, result: Envelope) -> anyhow::Result<()>;
}

fn shards_of(units: u64, per_shard: usize) -> u32 {
    u32::try_from(units.div_ceil(per_shard.max(1) as u64)).unwrap_or(u32::MAX)
}

/// The (traversal, frame) of every row of a frames batch.
fn frame_ids(batch: &RecordBatch, origin: &str) -> anyhow::Result<Vec<(String, u32)>> {
    let c = Columns::new(batch, Table::Frames, origin);
    let t = c.utf8("traversal")?;
    let f = c.u32("frame_index")?;
    Ok((0..c.len())
        .map(|i| (t.value(i).to_owned(), f.value(i)))
        .collect())
}

fn part_rows<T>(
    part: &TableMessage,
    table: Table,
    from_batch: impl Fn(&RecordBatch, &str) -> larc_schemas::Result<Vec<T>>,
) -> anyhow::Result<Vec<T>> {
    if part.table != table {
        bail!(
            "a worker returned a `{}` table for a `{table}` one",
            part.table
        );
    }
    let mut rows = Vec::new();
    for b in &part.batches {
        rows.extend(from_batch(b, "worker result")?);
    }
    Ok(rows)
}

struct VerifyIo<'a> {
    reader: TableReader,
    per_shard: usize,
    held: HashMap<u32, Vec<RecordBatch>>,
    writer: &'a mut Option<TableWriter>,
    progress: &'a Progress,
}

impl StageIo for VerifyIo<'_> {
    fn next_shard(&mut self, shard: u32) -> anyhow::Result<Option<Envelope>> {
        let mut batches = Vec::new();
        for b in self.reader.by_ref().take(self.per_shard) {
            batches.push(b?);
        }
        if batches.is_empty() {
            return Ok(None);
        }
        let parts = batches
            .iter()
            .map(|b| TableMessage::new(Table::Frames, vec![b.clone()]))
            .collect();
        self.held.insert(shard, batches);
        Ok(Some(Envelope {
            header: serde_json::json!({"kind": "verify"}),
            parts,
        }))
    }

    fn consume(&mut self, shard: u32, _result: Envelope) -> anyhow::Result<()> {
        let origin = self.reader.origin();
        let writer = self.writer.as_mut().context("the frames table is closed")?;
        for b in self.held.remove(&shard).unwrap_or_default() {
            let rows = frames::from_batch(&b, &origin)?;
            writer.write(&frames::to_batch(&rows)?)?;
            self.progress.inc(rows.len() as u64);
        }
        Ok(())
    }
}

struct KeypointsIo<'a> {
    reader: TableReader,
    per_shard: usize,
    params: serde_json::Value,
    keypoints: usize,
    held: HashMap<u32, Vec<Vec<(String, u32)>>>,
    writer: &'a mut TableWriter,
    fewer: &'a mut Vec<(String, u32, usize)>,
    progress: &'a Progress,
}

impl StageIo for KeypointsIo<'_> {
    fn next_shard(&mut self, shard: u32) -> anyhow::Result<Option<Envelope>> {
        let origin = self.reader.origin();
        let (mut parts, mut ids) = (Vec::new(), Vec::new());
        for b in self.reader.by_ref().take(self.per_shard) {
            let b = b?;
            ids.push(frame_ids(&b, &origin)?);
            parts.push(TableMessage::new(Table::Frames, vec![b]));
        }
        if parts.is_empty() {
            return Ok(None);
        }
        self.held.insert(shard, ids);
        Ok(Some(Envelope {
            header: serde_json::json!({"kind": "keypoints", "params": self.params}),
            parts,
        }))
    }

    fn consume(&mut self, shard: u32, result: Envelope) -> anyhow::Result<()> {
        let ids = self.held.remove(&shard).unwrap_or_default();
        if result.parts.len() != ids.len() {
            bail!(
                "a worker returned {} batches for {} sent",
                result.parts.len(),
                ids.len()
            );
        }
        for w in result.header["warnings"].as_array().into_iter().flatten() {
            self.progress
                .note(&format!("warning: {}", w.as_str().unwrap_or_default()));
        }
        for (part, frames) in result.parts.iter().zip(ids) {
            let rows = part_rows(part, Table::Keypoints, keypoints::from_batch)?;
            let mut count: HashMap<(&str, u32), usize> = HashMap::new();
            for r in &rows {
                *count
                    .entry((r.traversal.as_str(), r.frame_index))
                    .or_default() += 1;
            }
            for (t, f) in &frames {
                let n = count.get(&(t.as_str(), *f)).copied().unwrap_or(0);
                if n < self.keypoints {
                    self.fewer.push((t.clone(), *f, n));
                }
            }
            self.writer.write(&keypoints::to_batch(&rows)?)?;
            self.progress.inc(frames.len() as u64);
        }
        Ok(())
    }
}

struct HistogramsIo<'a> {
    frames: TableReader,
    keypoints: KeypointStream,
    per_shard: usize,
    params: serde_json::Value,
    held: HashMap<u32, Vec<usize>>,
    writer: &'a mut TableWriter,
    grey_frames: &'a mut u64,
    progress: &'a Progress,
}

impl StageIo for HistogramsIo<'_> {
    fn next_shard(&mut self, shard: u32) -> anyhow::Result<Option<Envelope>> {
        let origin = self.frames.origin();
        let (mut parts, mut sizes) = (Vec::new(), Vec::new());
        for _ in 0..self.per_shard {
            let Some(b) = self.frames.next() else { break };
            let b = b?;
            let mut kps = Vec::new();
            for (t, f) in frame_ids(&b, &origin)? {
                kps.extend(self.keypoints.take_frame(&t, f)?);
            }
            sizes.push(b.num_rows());
            parts.push(TableMessage::new(Table::Frames, vec![b]));
            parts.push(TableMessage::new(
                Table::Keypoints,
                vec![keypoints::to_batch(&kps)?],
            ));
        }
        if parts.is_empty() {
            return Ok(None);
        }
        self.held.insert(shard, sizes);
        Ok(Some(Envelope {
            header: serde_json::json!({"kind": "histograms", "params": self.params}),
            parts,
        }))
    }

    fn consume(&mut self, shard: u32, result: Envelope) -> anyhow::Result<()> {
        let sizes = self.held.remove(&shard).unwrap_or_default();
        if result.parts.len() != sizes.len() {
            bail!(
                "a worker returned {} batches for {} sent",
                result.parts.len(),
                sizes.len()
            );
        }
        for g in result.header["grey"].as_array().into_iter().flatten() {
            *self.grey_frames += g.as_u64().unwrap_or(0);
        }
        for (part, n) in result.parts.iter().zip(sizes) {
            let rows = part_rows(part, Table::Descriptors, descriptors::from_batch)?;
            self.writer.write(&descriptors::to_batch(&rows)?)?;
            self.progress.inc(n as u64);
        }
        Ok(())
    }
}

struct WordsIo<'a> {
    reader: TableReader,
    per_shard: usize,
    vocabulary: String,
    held: HashMap<u32, Vec<usize>>,
    writer: &'a mut TableWriter,
    progress: &'a Progress,
}

impl StageIo for WordsIo<'_> {
    fn next_shard(&mut self, shard: u32) -> anyhow::Result<Option<Envelope>> {
        let (mut parts, mut sizes) = (Vec::new(), Vec::new());
        for b in self.reader.by_ref().take(self.per_shard) {
            let b = b?;
            sizes.push(b.num_rows());
            parts.push(TableMessage::new(Table::Descriptors, vec![b]));
        }
        if parts.is_empty() {
            return Ok(None);
        }
        self.held.insert(shard, sizes);
        Ok(Some(Envelope {
            header: serde_json::json!({"kind": "words", "vocabulary": self.vocabulary}),
            parts,
        }))
    }

    fn consume(&mut self, shard: u32, result: Envelope) -> anyhow::Result<()> {
        let sizes = self.held.remove(&shard).unwrap_or_default();
        if result.parts.len() != sizes.len() {
            bail!(
                "a worker returned {} batches for {} sent",
                result.parts.len(),
                sizes.len()
            );
        }
        for (part, n) in result.parts.iter().zip(sizes) {
            let rows = part_rows(part, Table::Words, words::from_batch)?;
            self.writer.write(&words::to_batch(&rows)?)?;
            self.progress.inc(n as u64);
        }
        Ok(())
    }
}

fn stage_label(stage: &str, path: &Path) -> String {
    let t = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    format!("{stage}/{t}")
}

impl ShardExecutor for Coordinator {
    fn decode(
        &self,
        req: &crate::decode::DecodeRequest,
        progress: &Progress,
    ) -> anyhow::Result<WrittenTable> {
        if req.params.verify == larc_decode::Verify::Header {
            // Nothing costly to hand out: the local decode only reads headers.
            let s = crate::decode::decode(req, progress)?;
            return Ok(WrittenTable {
                hash: tables::hash_file(&s.out)?,
                path: s.out,
                rows: s.rows,
                bytes: s.bytes,
            });
        }
        // Parse with header checks only; the workers decode every image fully.
        let tmp = tempfile::tempdir().context("a temporary folder for the parsed frames")?;
        let parsed = tmp.path().join("frames.parquet");
        let mut header_req = req.clone();
        header_req.out = parsed.clone();
        header_req.params.verify = larc_decode::Verify::Header;
        crate::decode::decode(&header_req, progress)?;
        let reader = TableReader::open_with_batch_size(&parsed, Table::Frames, FRAME_BATCH)?;
        let mut prov = reader.provenance_or_default();
        // The only parameter that differs from the local decode's is the check level.
        prov.params["verify"] = serde_json::to_value(req.params.verify)?;
        let expected = shards_of(
            reader.rows.div_ceil(FRAME_BATCH as u64),
            self.options.batches_per_shard,
        );
        progress.start("verify", reader.rows);
        let mut writer = Some(TableWriter::create(&req.out, Table::Frames)?);
        let mut io = VerifyIo {
            reader,
            per_shard: self.options.batches_per_shard,
            held: HashMap::new(),
            writer: &mut writer,
            progress,
        };
        let label = format!(
            "decode/{}",
            req.traversal.clone().unwrap_or_else(|| "frames".into())
        );
        self.run_stage(&label, expected, &mut io, progress)?;
        progress.finish();
        let writer = writer.context("the frames table is closed")?;
        Ok(writer.finish(&prov)?)
    }

    fn keypoints(
        &self,
        frames_path: &Path,
        out: &Path,
        params: &larc_keypoints::Params,
        progress: &Progress,
    ) -> anyhow::Result<WrittenTable> {
        params.validate()?;
        let input = tables::hash_file(frames_path)?;
        let reader = TableReader::open_with_batch_size(frames_path, Table::Frames, FRAME_BATCH)?;
        let fprov = reader.provenance_or_default();
        let expected = shards_of(
            reader.rows.div_ceil(FRAME_BATCH as u64),
            self.options.batches_per_shard,
        );
        progress.start("keypoints", reader.rows);
        let mut writer = TableWriter::create(out, Table::Keypoints)?;
        let mut fewer = Vec::new();
        let mut io = KeypointsIo {
            reader,
            per_shard: self.options.batches_per_shard,
            params: serde_json::to_value(params)?,
            keypoints: params.keypoints,
            held: HashMap::new(),
            writer: &mut writer,
            fewer: &mut fewer,
            progress,
        };
        self.run_stage(
            &stage_label("keypoints", frames_path),
            expected,
            &mut io,
            progress,
        )?;
        progress.finish();
        let prov = crate::frontend::keypoints_provenance(
            params,
            (&frames_path.display().to_string(), &input),
            fprov.traversals,
            &fewer,
        )?;
        Ok(writer.finish(&prov)?)
    }

    fn histograms(
        &self,
        frames_path: &Path,
        keypoints_path: &Path,
        out: &Path,
        params: &larc_histograms::Params,
        progress: &Progress,
    ) -> anyhow::Result<WrittenTable> {
        params.validate()?;
        let frames_hash = tables::hash_file(frames_path)?;
        let keypoints_hash = tables::hash_file(keypoints_path)?;
        let frames = TableReader::open_with_batch_size(frames_path, Table::Frames, FRAME_BATCH)?;
        let frames_origin = frames.origin();
        let fprov = frames.provenance_or_default();
        let kreader = TableReader::open(keypoints_path, Table::Keypoints)?;
        let expected = shards_of(
            frames.rows.div_ceil(FRAME_BATCH as u64),
            self.options.batches_per_shard,
        );
        progress.start("histograms", frames.rows);
        let mut writer = TableWriter::create(out, Table::Descriptors)?;
        let mut grey_frames = 0u64;
        let mut io = HistogramsIo {
            frames,
            keypoints: KeypointStream::new(kreader),
            per_shard: self.options.batches_per_shard,
            params: serde_json::to_value(params)?,
            held: HashMap::new(),
            writer: &mut writer,
            grey_frames: &mut grey_frames,
            progress,
        };
        self.run_stage(
            &stage_label("histograms", frames_path),
            expected,
            &mut io,
            progress,
        )?;
        io.keypoints.expect_end(&frames_origin)?;
        progress.finish();
        let prov = crate::frontend::histograms_provenance(
            params,
            (&frames_path.display().to_string(), &frames_hash),
            (&keypoints_path.display().to_string(), &keypoints_hash),
            fprov.traversals,
            grey_frames,
        )?;
        Ok(writer.finish(&prov)?)
    }

    fn words(
        &self,
        vocabulary_path: &Path,
        descriptors_path: &Path,
        out: &Path,
        progress: &Progress,
    ) -> anyhow::Result<WrittenTable> {
        let (vprov, vocab) = crate::vocabulary::read_vocabulary(vocabulary_path)?;
        let vocab_hash = tables::hash_file(vocabulary_path)?;
        let desc_hash = tables::hash_file(descriptors_path)?;
        let blob = blob_name(&vocab_hash);
        let bytes = std::fs::read(vocabulary_path)
            .with_context(|| format!("{}: cannot read", vocabulary_path.display()))?;
        self.publish_blob(&blob, bytes);
        let reader = TableReader::open_with_batch_size(
            descriptors_path,
            Table::Descriptors,
            DESCRIPTOR_BATCH,
        )?;
        let dprov = reader.provenance_or_default();
        let expected = shards_of(
            reader.rows.div_ceil(DESCRIPTOR_BATCH as u64),
            self.options.batches_per_shard,
        );
        progress.start("words", reader.rows);
        let mut writer = TableWriter::create(out, Table::Words)?;
        let mut io = WordsIo {
            reader,
            per_shard: self.options.batches_per_shard,
            vocabulary: blob,
            held: HashMap::new(),
            writer: &mut writer,
            progress,
        };
        self.run_stage(
            &stage_label("words", descriptors_path),
            expected,
            &mut io,
            progress,
        )?;
        progress.finish();
        let prov = crate::vocabulary::words_provenance(
            &vocab,
            &vprov,
            (&vocabulary_path.display().to_string(), &vocab_hash),
            (&descriptors_path.display().to_string(), &desc_hash),
            dprov.traversals,
        )?;
        Ok(writer.finish(&prov)?)
    }
}

/// A blob's key chunk: the hex digest of a `blake3:` identity.
fn blob_name(identity: &str) -> String {
    key_chunk(identity.strip_prefix("blake3:").unwrap_or(identity))
}

// ---------------------------------------------------------------------------------------------
// Workers

/// How a worker behaves.
#[derive(Clone, Debug, Default)]
pub struct WorkerOptions {
    /// Serve only this run (default: any run whose coordinator it finds).
    pub run: Option<String>,
    /// Exit when the run it served finishes or its coordinator goes away (local workers of
    /// `larc run --workers`); otherwise look for the next run.
    pub once: bool,
    /// The worker's name in progress lines (default: host-pid).
    pub name: Option<String>,
    /// Give up finding a coordinator after this long (default: wait for ever).
    pub wait: Option<Duration>,
}

/// What a worker did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct WorkerReport {
    pub worker: String,
    pub runs: Vec<String>,
    pub shards: u64,
}

/// A worker's id: its name made key-safe.
pub fn worker_id(options: &WorkerOptions) -> String {
    key_chunk(
        &options
            .name
            .clone()
            .unwrap_or_else(|| format!("{}-{}", super::hostname(), std::process::id())),
    )
}

enum Served {
    Finished,
    Gone,
}

/// Runs a worker on `session` until its run finishes (`once`) or for ever.
pub fn run_worker(
    session: &Session,
    options: &WorkerOptions,
    progress: &Progress,
) -> anyhow::Result<WorkerReport> {
    let id = worker_id(options);
    let mut report = WorkerReport {
        worker: id.clone(),
        ..Default::default()
    };
    let mut cache = WorkerCache::default();
    let started = Instant::now();
    loop {
        let prefix = match &options.run {
            Some(r) => run_prefix(r),
            None => match discover(session, options.wait.map(|w| started + w), progress)? {
                Some(p) => p,
                None => bail!("no coordinator found on the Zenoh network"),
            },
        };
        progress.note(&format!("worker {id}: serving {prefix}"));
        let token = session
            .liveliness()
            .declare_token(format!("{prefix}/workers/{id}"))
            .wait()
            .map_err(zerr("declaring the worker's liveliness token"))?;
        let served = serve_run(session, &prefix, &id, &mut cache, &mut report, progress)?;
        drop(token);
        report.runs.push(prefix.clone());
        match served {
            Served::Finished => progress.note(&format!("worker {id}: {prefix} finished")),
            Served::Gone => {
                progress.note(&format!("worker {id}: the coordinator of {prefix} is gone"))
            }
        }
        if options.once {
            return Ok(report);
        }
        // A coordinator that just finished is still visible for a moment.
        std::thread::sleep(Duration::from_secs(2));
    }
}

/// Finds a run by its coordinator's liveliness token.
fn discover(
    session: &Session,
    deadline: Option<Instant>,
    progress: &Progress,
) -> anyhow::Result<Option<String>> {
    let mut said = false;
    loop {
        let replies = session
            .liveliness()
            .get(format!("{}/*/coordinator", super::ROOT))
            .timeout(Duration::from_secs(2))
            .wait()
            .map_err(zerr("looking for coordinators"))?;
        let mut found = Vec::new();
        while let Ok(r) = replies.recv() {
            if let Ok(s) = r.result() {
                let key = s.key_expr().to_string();
                if let Some(p) = key.strip_suffix("/coordinator") {
                    found.push(p.to_owned());
                }
            }
        }
        found.sort();
        if let Some(p) = found.into_iter().next() {
            return Ok(Some(p));
        }
        if deadline.is_some_and(|d| Instant::now() >= d) {
            return Ok(None);
        }
        if !said {
            progress.note("worker: waiting for a coordinator (`larc run ... --workers`)");
            said = true;
        }
        std::thread::sleep(Duration::from_millis(500));
    }
}

fn coordinator_alive(session: &Session, prefix: &str) -> bool {
    let Ok(replies) = session
        .liveliness()
        .get(format!("{prefix}/coordinator"))
        .timeout(Duration::from_secs(2))
        .wait()
    else {
        return false;
    };
    let mut alive = false;
    while let Ok(r) = replies.recv() {
        alive |= r.result().is_ok();
    }
    alive
}

/// Sends a query with a payload and returns the first good reply's payload.
fn ask(
    session: &Session,
    key: &str,
    payload: Vec<u8>,
    timeout: Duration,
) -> anyhow::Result<Option<Vec<u8>>> {
    let replies = session
        .get(key)
        .payload(payload)
        .timeout(timeout)
        .wait()
        .map_err(zerr(format!("querying {key}")))?;
    let mut out = None;
    while let Ok(r) = replies.recv() {
        if out.is_none()
            && let Ok(s) = r.result()
        {
            out = Some(s.payload().to_bytes().into_owned());
        }
    }
    Ok(out)
}

fn serve_run(
    session: &Session,
    prefix: &str,
    id: &str,
    cache: &mut WorkerCache,
    report: &mut WorkerReport,
    progress: &Progress,
) -> anyhow::Result<Served> {
    let request = serde_json::to_vec(&serde_json::json!({
        "worker": id,
        "host": super::hostname(),
        "pid": std::process::id(),
        "larc_version": version(),
    }))?;
    let mut silent_since: Option<Instant> = None;
    loop {
        let answer = ask(
            session,
            &format!("{prefix}/work"),
            request.clone(),
            WORK_TIMEOUT,
        )?;
        let Some(bytes) = answer else {
            let since = *silent_since.get_or_insert_with(Instant::now);
            if since.elapsed() > Duration::from_secs(5) && !coordinator_alive(session, prefix) {
                return Ok(Served::Gone);
            }
            std::thread::sleep(Duration::from_millis(200));
            continue;
        };
        silent_since = None;
        let job = Envelope::decode(&bytes, &format!("{prefix}/work"))?;
        if job.header["finished"].as_bool() == Some(true) {
            return Ok(Served::Finished);
        }
        if let Some(why) = job.header["refused"].as_str() {
            bail!("{prefix}: the coordinator refused this worker: {why}");
        }
        if let Some(ms) = job.header["wait_ms"].as_u64() {
            std::thread::sleep(Duration::from_millis(ms.min(1000)));
            continue;
        }
        let t = Instant::now();
        let mut result = match compute(session, prefix, &job, cache) {
            Ok(r) => r,
            Err(e) => Envelope::header(serde_json::json!({"error": format!("{e:#}")})),
        };
        for k in ["run", "epoch", "shard", "stage"] {
            result.header[k] = job.header[k].clone();
        }
        result.header["worker"] = serde_json::json!(id);
        let bytes = result.encode()?;
        let mut acked = false;
        for _ in 0..3 {
            if ask(
                session,
                &format!("{prefix}/result"),
                bytes.clone(),
                RESULT_TIMEOUT,
            )?
            .is_some()
            {
                acked = true;
                break;
            }
            if !coordinator_alive(session, prefix) {
                return Ok(Served::Gone);
            }
        }
        if acked {
            report.shards += 1;
            progress.note(&format!(
                "worker {id}: {} shard {} in {:.2} s",
                job.header["stage"].as_str().unwrap_or("?"),
                job.header["shard"],
                t.elapsed().as_secs_f64()
            ));
        }
    }
}

/// What a worker keeps between jobs: vocabularies by content hash.
#[derive(Default)]
struct WorkerCache {
    vocabularies: HashMap<String, Arc<larc_clustering::Vocabulary>>,
}

impl WorkerCache {
    fn vocabulary(
        &mut self,
        session: &Session,
        prefix: &str,
        blob: &str,
    ) -> anyhow::Result<Arc<larc_clustering::Vocabulary>> {
        if let Some(v) = self.vocabularies.get(blob) {
            return Ok(v.clone());
        }
        let key = format!("{prefix}/blob/{blob}");
        let bytes = ask(session, &key, Vec::new(), RESULT_TIMEOUT)?
            .with_context(|| format!("{key}: the coordinator did not send the vocabulary"))?;
        let found = blob_name(&tables::identity(blake3::hash(&bytes)));
        if found != blob {
            bail!("{key}: the vocabulary received has hash {found}, not {blob}");
        }
        let dir = tempfile::tempdir()?;
        let path = dir.path().join("vocabulary.parquet");
        std::fs::write(&path, &bytes)?;
        let (_, vocab) = crate::vocabulary::read_vocabulary(&path)?;
        let vocab = Arc::new(vocab);
        self.vocabularies.insert(blob.to_owned(), vocab.clone());
        Ok(vocab)
    }
}

fn params_of<T: serde::de::DeserializeOwned>(job: &Envelope) -> anyhow::Result<T> {
    serde_json::from_value(job.header["params"].clone())
        .context("the job's parameters are not this larc's")
}

/// Computes one job's rows.
fn compute(
    session: &Session,
    prefix: &str,
    job: &Envelope,
    cache: &mut WorkerCache,
) -> anyhow::Result<Envelope> {
    let origin = format!("{prefix} shard {}", job.header["shard"]);
    match job.header["kind"].as_str() {
        Some("verify") => {
            for part in &job.parts {
                let frames = part_rows(part, Table::Frames, frames::from_batch)?;
                frames
                    .par_iter()
                    .map(|f| {
                        let image = larc_decode::DecodedImage {
                            stamp_ns: None,
                            width: f.width,
                            height: f.height,
                            format: f.format,
                            data: f.data.clone(),
                        };
                        larc_decode::verify(&image, larc_decode::Verify::Full).map_err(|e| {
                            let at = match &f.topic {
                                Some(t) => {
                                    format!("{}, topic {t}, message {}", f.source, f.message_index)
                                }
                                None => f.source.clone(),
                            };
                            anyhow::anyhow!("{at}: {e}")
                        })
                    })
                    .collect::<anyhow::Result<Vec<()>>>()?;
            }
            Ok(Envelope::header(serde_json::json!({"ok": true})))
        }
        Some("keypoints") => {
            let params: larc_keypoints::Params = params_of(job)?;
            let mut parts = Vec::new();
            let mut warnings = Vec::new();
            for part in &job.parts {
                let frames = part_rows(part, Table::Frames, frames::from_batch)?;
                let results = larc_keypoints::detect_frames(&frames, &params);
                let mut rows = Vec::new();
                for (frame, r) in frames.iter().zip(results) {
                    let r = r.with_context(|| {
                        format!(
                            "{origin}: traversal {}, frame {}",
                            frame.traversal, frame.frame_index
                        )
                    })?;
                    warnings.extend(r.warning);
                    rows.extend(r.rows);
                }
                parts.push(TableMessage::new(
                    Table::Keypoints,
                    vec![keypoints::to_batch(&rows)?],
                ));
            }
            Ok(Envelope {
                header: serde_json::json!({"warnings": warnings}),
                parts,
            })
        }
        Some("histograms") => {
            let params: larc_histograms::Params = params_of(job)?;
            let mut parts = Vec::new();
            let mut grey = Vec::new();
            for pair in job.parts.chunks(2) {
                let [f, k] = pair else {
                    bail!("{origin}: a histograms job needs frames and keypoints in pairs");
                };
                let frames = part_rows(f, Table::Frames, frames::from_batch)?;
                let kps = part_rows(k, Table::Keypoints, keypoints::from_batch)?;
                let described = larc_histograms::describe_frames(&frames, &kps, &params)
                    .with_context(|| origin.clone())?;
                let mut rows = Vec::new();
                let mut g = 0u64;
                for d in described {
                    g += u64::from(d.grey);
                    rows.extend(d.rows);
                }
                grey.push(g);
                parts.push(TableMessage::new(
                    Table::Descriptors,
                    vec![descriptors::to_batch(&rows)?],
                ));
            }
            Ok(Envelope {
                header: serde_json::json!({"grey": grey}),
                parts,
            })
        }
        Some("words") => {
            let blob = job.header["vocabulary"]
                .as_str()
                .context("a words job without a vocabulary")?;
            let vocab = cache.vocabulary(session, prefix, blob)?;
            let mut parts = Vec::new();
            for part in &job.parts {
                let rows = part_rows(part, Table::Descriptors, descriptors::from_batch)?;
                let w = vocab
                    .assign(&rows)
                    .with_context(|| format!("{origin}: applying the vocabulary"))?;
                parts.push(TableMessage::new(Table::Words, vec![words::to_batch(&w)?]));
            }
            Ok(Envelope {
                header: serde_json::json!({}),
                parts,
            })
        }
        other => bail!("{origin}: unknown job kind {other:?}"),
    }
}

/// Where workers that run on this machine connect: the coordinator's first listener (on
/// loopback if it listens on every interface), else the first endpoint it connects to.
pub fn local_endpoint(resolved: &super::Resolved) -> anyhow::Result<String> {
    let listen = &resolved.listen;
    if let Some(l) = listen.first() {
        return Ok(l
            .replace("0.0.0.0", "127.0.0.1")
            .replace("[::]", "127.0.0.1"));
    }
    resolved.connect.first().cloned().context(
        "the coordinator neither listens nor connects anywhere: give --listen tcp/HOST:PORT so that workers can reach it",
    )
}

/// Local `larc worker` processes, killed if still running when dropped.
pub struct LocalWorkers {
    children: Vec<std::process::Child>,
}

impl LocalWorkers {
    /// Starts `n` workers of this larc binary connecting to `endpoint` for run `run_id`.
    pub fn spawn(n: usize, endpoint: &str, run_id: &str) -> anyhow::Result<LocalWorkers> {
        let exe = std::env::current_exe().context("finding the larc binary")?;
        let mut children = Vec::new();
        for i in 1..=n {
            let child = std::process::Command::new(&exe)
                .args([
                    "worker",
                    "--connect",
                    endpoint,
                    "--run",
                    run_id,
                    "--once",
                    "--name",
                    &format!("local-{i}"),
                    "-q",
                ])
                .stdin(std::process::Stdio::null())
                .stdout(std::process::Stdio::null())
                .spawn()
                .with_context(|| format!("starting {} worker", exe.display()))?;
            children.push(child);
        }
        Ok(LocalWorkers { children })
    }

    /// Waits up to `grace` for the workers to exit, then kills the rest.
    pub fn wait(mut self, grace: Duration) {
        let deadline = Instant::now() + grace;
        for c in &mut self.children {
            while Instant::now() < deadline {
                match c.try_wait() {
                    Ok(Some(_)) => break,
                    Ok(None) => std::thread::sleep(Duration::from_millis(50)),
                    Err(_) => break,
                }
            }
        }
    }
}

impl Drop for LocalWorkers {
    fn drop(&mut self) {
        for c in &mut self.children {
            if let Ok(None) = c.try_wait() {
                let _ = c.kill();
            }
            let _ = c.wait();
        }
    }
}
