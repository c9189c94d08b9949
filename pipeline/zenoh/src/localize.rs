//! `larc localize`: live localisation of a camera stream against a run's map (LA-RC online).
//!
//! Per frame ([`larc_runner::live`], which has no transport), exactly the offline path of the
//! map run's profile. Robust and baseline: pixels → the global descriptor
//! ([`larc_kernels::global::GlobalDescriber`]) → its z-exp scores against the map's global
//! descriptors ([`larc_kernels::global::GlobalMap::score_rows`]) → one step of the forward filter. Thesis: pixels → DoG keypoints ([`larc_keypoints::Detector`])
//! → histograms ([`larc_histograms::describe_frame`]) → words (the run's vocabulary) → TF-IDF
//! scores against the run's location index (thesis eq. 3.4, [`larc_tfidf::Scorer`], query terms
//! built as [`larc_tfidf::Queries`] builds them) → one step of the forward filter (thesis eq.
//! 4.1, [`larc_hmm::ForwardFilter`]) with the run's HMM parameters → the belief's summary. Fed
//! the frames of a query traversal in order, the estimates are the offline `route` run of
//! `posteriors/<traversal>.parquet`, step for step.
//!
//! An estimate is published per frame as JSON ([`Estimate`]) or as a one-row `posteriors`
//! message (Arrow IPC, latency stamps in its metadata).
//!
//! **Frames that were not localised are time that passed.** A frame lost in transport (a
//! router restarting: Zenoh's reliability ends with the link) is seen as a gap in its source's
//! sequence numbers ([`crate::sequence`]); a frame skipped on purpose (`--latest`, a consumer
//! slower than its camera) is counted by the inbox. Either way the robot moved on: the filter
//! predicts across every such frame ([`larc_hmm::ForwardFilter::predict_frames`]) before it
//! takes the next observation, and the estimate says how many frames it predicted across
//! (`frames_missed`, `frames_skipped`), so that the belief does not lag the robot by the frames
//! it never saw. Each gap is also logged, and the session's summary counts them.

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use larc_schemas::posteriors::{self, PosteriorRow, RunKind};
use serde::Serialize;
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use crate::wire::TableMessage;
use crate::{now_ns, zerr};
use larc_io::progress::Progress;

// The map and the per-frame filter are transport-free and live in `larc-runner` (the Python
// package's `Localizer` calls them too); this module is the Zenoh side of `larc localize`.
pub use larc_runner::live::{
    Estimate, Evidence, GlobalEvidence, Localizer, Map, TopLocation, WordsMap,
};

/// How estimates are encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Json,
    Arrow,
}

impl std::str::FromStr for Format {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> anyhow::Result<Format> {
        match s {
            "json" => Ok(Format::Json),
            "arrow" => Ok(Format::Arrow),
            other => bail!("--format `{other}`: expected json or arrow"),
        }
    }
}

/// An estimate as a one-row `posteriors` message: the `route` run's row of this step, with
/// the stamps as metadata (`larc.timestamp_ns`, `larc.receive_ns`, `larc.publish_ns`,
/// `larc.processing_ns`, `larc.reference_timestamp_ns`, `larc.key`).
pub fn to_arrow(e: &Estimate) -> anyhow::Result<Vec<u8>> {
    let row = PosteriorRow {
        query_traversal: e.traversal.clone(),
        run: RunKind::Route,
        start: 0,
        step: u32::try_from(e.seq + 1).unwrap_or(u32::MAX),
        query: e.frame_index,
        argmax: e.location,
        argmax_traversal: e.reference_traversal.clone(),
        argmax_frame: e.reference_frame,
        probability: e.probability,
        entropy: e.entropy,
        peak_entropy: e.peak_entropy,
        top_locations: e.top.iter().map(|t| t.location).collect(),
        top_probabilities: e.top.iter().map(|t| t.probability).collect(),
        posterior: None,
    };
    let mut m = TableMessage::new(
        larc_schemas::Table::Posteriors,
        vec![posteriors::to_batch(&[row])?],
    )
    .with("larc.timestamp_ns", e.timestamp_ns)
    .with("larc.receive_ns", e.receive_ns)
    .with("larc.publish_ns", e.publish_ns)
    .with("larc.processing_ns", e.processing_ns)
    .with("larc.frames_missed", e.frames_missed)
    .with("larc.frames_skipped", e.frames_skipped)
    .with("larc.key", &e.key);
    if let Some(t) = e.reference_timestamp_ns {
        m = m.with("larc.reference_timestamp_ns", t);
    }
    m.encode()
}

/// What `larc localize` is asked to do.
#[derive(Clone, Debug)]
pub struct LiveOptions {
    pub map: PathBuf,
    /// Camera key expression.
    pub topic: String,
    /// Where estimates go.
    pub publish: String,
    pub format: Format,
    /// Localise only the newest frame when frames come faster than they are localised (a
    /// robot wants the present); default: every frame, in order.
    pub latest: bool,
    /// Stop after this many estimates.
    pub count: Option<u64>,
    /// Stop after this long.
    pub duration: Option<Duration>,
    /// Also print every estimate as a JSON line on stdout.
    pub print: bool,
}

/// What a live session did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct LiveReport {
    pub estimates: u64,
    /// Messages that were not camera frames, or did not decode.
    pub bad_messages: u64,
    /// Frames skipped for newer ones (`--latest`).
    pub frames_skipped: u64,
    /// Frames that never arrived (gaps in their sources' sequence numbers), and in how many
    /// gaps.
    pub frames_missed: u64,
    pub gaps: u64,
    /// Whether a signal ended the session.
    pub interrupted: bool,
    /// Processing time per frame, ms: median, 90th and 99th percentile, largest.
    pub processing_ms: [f64; 4],
    /// Receive to publish, ms, same quantiles.
    pub latency_ms: [f64; 4],
}

fn quantiles(mut v: Vec<f64>) -> [f64; 4] {
    if v.is_empty() {
        return [0.0; 4];
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    [q(0.5), q(0.9), q(0.99), v[v.len() - 1]]
}

/// A sample waiting to be localised, with its arrival time.
type Arrival = (i64, zenoh::sample::Sample);

/// The queue and, per key, the samples of that key overwritten since one of its samples was
/// last taken (`latest`).
#[derive(Default)]
struct Queue {
    items: VecDeque<Arrival>,
    dropped: BTreeMap<String, u64>,
    /// The session is ending: nothing more is taken (a callback waiting for room returns).
    closed: bool,
}

/// Frames waiting to be localised. In order, up to `capacity` (the subscriber's callback
/// waits when it is full: nothing is lost, the publisher is slowed down), or with `latest` a
/// single slot that a newer frame overwrites (a robot wants where it is now); what is
/// overwritten is counted per key, so that the filter can predict across it.
struct Inbox {
    queue: Mutex<Queue>,
    changed: Condvar,
    capacity: usize,
    latest: bool,
}

impl Inbox {
    fn new(capacity: usize, latest: bool) -> Inbox {
        Inbox {
            queue: Mutex::new(Queue::default()),
            changed: Condvar::new(),
            capacity: capacity.max(1),
            latest,
        }
    }

    fn lock(&self) -> MutexGuard<'_, Queue> {
        self.queue.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn push(&self, item: Arrival) {
        let mut q = self.lock();
        if self.latest {
            if let Some((_, old)) = q.items.pop_front() {
                *q.dropped.entry(old.key_expr().to_string()).or_default() += 1;
            }
        } else {
            while q.items.len() >= self.capacity && !q.closed {
                q = self.changed.wait(q).unwrap_or_else(|e| e.into_inner());
            }
        }
        if q.closed {
            return;
        }
        q.items.push_back(item);
        drop(q);
        self.changed.notify_all();
    }

    /// The next sample and how many samples of its key were overwritten before it.
    fn pop(&self, timeout: Duration) -> Option<(Arrival, u64)> {
        let mut q = self.lock();
        if q.items.is_empty() {
            q = self
                .changed
                .wait_timeout(q, timeout)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
        let item = q.items.pop_front();
        let dropped = item
            .as_ref()
            .and_then(|(_, s)| q.dropped.remove(s.key_expr().as_str()))
            .unwrap_or(0);
        drop(q);
        self.changed.notify_all();
        item.map(|i| (i, dropped))
    }

    /// Takes nothing more, and releases a callback waiting for room.
    fn close(&self) {
        self.lock().closed = true;
        self.changed.notify_all();
    }

    /// Samples overwritten and not yet accounted to a later sample of their key.
    fn dropped(&self) -> u64 {
        self.lock().dropped.values().sum()
    }
}

/// A live session's state between samples.
struct Live<'m, 'o, 'p, 'e> {
    localizer: Localizer<'m>,
    publisher: zenoh::pubsub::Publisher<'static>,
    pool: rayon::ThreadPool,
    options: &'o LiveOptions,
    progress: &'p Progress,
    emit: &'e mut dyn FnMut(&str),
    sources: crate::sequence::Sources,
    next_index: u32,
    report: LiveReport,
    proc_ms: Vec<f64>,
    lat_ms: Vec<f64>,
}

impl Live<'_, '_, '_, '_> {
    /// How many frames of `source` were passed over before frame `sequence`, of which
    /// `skipped` were dropped on purpose; logs a gap and counts it. Returns the frames missed.
    fn account(&mut self, source: &str, sequence: u64, skipped: u64) -> u64 {
        let gap = self.sources.observe(source, sequence);
        if gap.restarted {
            self.progress.note(&format!(
                "localize: {source}: sequence restarted at {sequence} (after {}); a new stream",
                gap.after.unwrap_or(0)
            ));
        }
        let missed = gap.missed.saturating_sub(skipped);
        if missed > 0 {
            let first = gap.after.unwrap_or(0) + 1;
            self.progress.note(&format!(
                "localize: {missed} frame(s) of {source} never arrived (sequence {first}..={}); the filter predicts across them",
                sequence - 1
            ));
            self.report.frames_missed += missed;
            self.report.gaps += 1;
        }
        missed
    }

    /// Localises the frames of one sample and publishes their estimates.
    fn sample(
        &mut self,
        receive_ns: i64,
        sample: &zenoh::sample::Sample,
        skipped: u64,
    ) -> anyhow::Result<()> {
        let key = sample.key_expr().to_string();
        let payload = sample.payload().to_bytes();
        self.report.frames_skipped += skipped;
        // A ROS 2 sample's place in its stream is in its attachment; larc frames carry theirs.
        let ros_missed = match sample
            .attachment()
            .and_then(|a| crate::sequence::read_attachment(&a.to_bytes()))
        {
            Some(st) if !crate::camera::is_arrow(&payload) => {
                let source = crate::sequence::source_name(&key, st.gid.as_ref());
                Some(self.account(&source, st.sequence, skipped))
            }
            _ => None,
        };
        let ros_passed = ros_missed.unwrap_or(0) + skipped;
        let index = self
            .next_index
            .wrapping_add(u32::try_from(ros_passed).unwrap_or(u32::MAX));
        let frames = match crate::camera::frames_of(&key, &payload, "live", index, receive_ns) {
            Ok(f) => f,
            Err(e) => {
                self.report.bad_messages += 1;
                self.progress
                    .note(&format!("skipped a message on {key}: {e:#}"));
                return Ok(());
            }
        };
        let larc_frames = crate::camera::is_arrow(&payload);
        for (i, frame) in frames.iter().enumerate() {
            let skipped_here = if i == 0 { skipped } else { 0 };
            let missed = if larc_frames {
                let seq = u64::from(frame.frame_index);
                self.account(&frame.traversal, seq, skipped_here)
            } else {
                ros_missed.unwrap_or(0)
            };
            self.localizer.predict_frames(missed + skipped_here);
            self.next_index = frame.frame_index.wrapping_add(1);
            let mut e = self
                .pool
                .install(|| self.localizer.step(frame, &key, receive_ns))?;
            e.frames_missed = missed;
            e.frames_skipped = skipped_here;
            self.publish(e)?;
        }
        Ok(())
    }

    fn publish(&mut self, mut e: Estimate) -> anyhow::Result<()> {
        e.publish_ns = now_ns();
        e.latency_ns = e.publish_ns - e.receive_ns;
        // The JSON line only when it is published or printed, not per frame for nothing.
        let json = if self.options.format == Format::Json || self.options.print {
            serde_json::to_string(&e)?
        } else {
            String::new()
        };
        let bytes = match self.options.format {
            Format::Json => json.clone().into_bytes(),
            Format::Arrow => to_arrow(&e)?,
        };
        self.publisher
            .put(bytes)
            .wait()
            .map_err(zerr(format!("publishing on {}", self.options.publish)))?;
        if self.options.print {
            (self.emit)(&json);
        }
        self.proc_ms.push(e.processing_ns as f64 / 1e6);
        self.lat_ms.push(e.latency_ns as f64 / 1e6);
        self.report.estimates += 1;
        Ok(())
    }
}

/// Runs live localisation until `count` estimates, `duration` or a signal (or for ever).
/// `emit` gets every estimate's JSON line when `print` is set.
pub fn run_live(
    session: &zenoh::Session,
    options: &LiveOptions,
    progress: &Progress,
    mut emit: impl FnMut(&str),
) -> anyhow::Result<LiveReport> {
    let map = Map::load(&options.map)?;
    // One core: the budget is stated for one, and a robot has other work for the rest.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .context("a one-thread pool for localisation")?;
    let publisher = session
        .declare_publisher(options.publish.clone())
        .congestion_control(CongestionControl::Block)
        .encoding(match options.format {
            Format::Json => zenoh::bytes::Encoding::APPLICATION_JSON,
            Format::Arrow => crate::arrow_encoding(),
        })
        .wait()
        .map_err(zerr(format!("declaring the publisher {}", options.publish)))?;
    // Arrival is stamped in the callback, before any queueing.
    let inbox = Arc::new(Inbox::new(
        if options.latest { 1 } else { 64 },
        options.latest,
    ));
    let cb_inbox = inbox.clone();
    let _subscriber = session
        .declare_subscriber(options.topic.clone())
        .callback(move |s| cb_inbox.push((now_ns(), s)))
        .wait()
        .map_err(zerr(format!("subscribing to {}", options.topic)))?;
    // After the subscriber: a flush point that answers is one whose subscriber is declared.
    let _flush_point = crate::declare_flush_point(session)?;
    // Ctrl-C ends the session with its summary, not the process.
    let _graceful = larc_io::interrupt::Graceful::hold();
    progress.note(&format!(
        "localize: {} locations, filtering with {}; camera {} → estimates {} ({:?}); subscribed",
        map.catalog.len(),
        map.hmm_source,
        options.topic,
        options.publish,
        options.format
    ));
    let mut live = Live {
        localizer: Localizer::new(&map)?,
        publisher,
        pool,
        options,
        progress,
        emit: &mut emit,
        sources: crate::sequence::Sources::default(),
        next_index: 0,
        report: LiveReport::default(),
        proc_ms: Vec::new(),
        lat_ms: Vec::new(),
    };
    let started = Instant::now();
    loop {
        if larc_io::interrupt::stop_requested() {
            live.report.interrupted = true;
            break;
        }
        if options.count.is_some_and(|c| live.report.estimates >= c)
            || options.duration.is_some_and(|d| started.elapsed() >= d)
        {
            break;
        }
        let Some(((receive_ns, sample), skipped)) = inbox.pop(Duration::from_millis(100)) else {
            continue;
        };
        live.sample(receive_ns, &sample, skipped)?;
    }
    inbox.close();
    live.report.frames_skipped += inbox.dropped();
    // The last estimates reach larc subscribers (a recorder) before the session closes.
    crate::flush(session, Duration::from_secs(30));
    let mut report = live.report;
    report.processing_ms = quantiles(live.proc_ms);
    report.latency_ms = quantiles(live.lat_ms);
    Ok(report)
}
