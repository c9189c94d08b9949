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

use larc_schemas::posteriors::{self, PosteriorRow, RunKind};
use serde::Serialize;
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use crate::wire::TableMessage;
use crate::{Error, Result, now_ns};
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
    type Err = Error;
    fn from_str(s: &str) -> Result<Format> {
        match s {
            "json" => Ok(Format::Json),
            "arrow" => Ok(Format::Arrow),
            other => Err(Error::Format {
                given: other.to_owned(),
            }),
        }
    }
}

/// An estimate as a one-row `posteriors` message: the `route` run's row of this step, with
/// the stamps as metadata (`larc.timestamp_ns`, `larc.receive_ns`, `larc.publish_ns`,
/// `larc.processing_ns`, `larc.reference_timestamp_ns`, `larc.key`).
pub fn to_arrow(e: &Estimate) -> Result<Vec<u8>> {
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
    /// Restart a source's belief when the evidence that its robot is lost exceeds this many
    /// nats ([`larc_hmm::relocalise`]); `None`: never (the thesis' filter, as offline).
    pub relocalise_after: Option<f64>,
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
    /// Camera sources localised, each with a belief of its own.
    pub sources: u64,
    /// Beliefs restarted because the observations no longer fit them (a kidnapped robot).
    pub relocalisations: u64,
    /// Resets asked for on `<publish>/reset`.
    pub resets: u64,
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

/// Most camera sources one session localises, each with its own belief.
pub const MAX_SOURCES: usize = 16;

/// A live session's state between samples.
struct Live<'m, 'o, 'p, 'e> {
    map: &'m Map,
    /// One filter per camera source ([`source_of`]): two cameras on one key are two robots'
    /// (or one robot's two) views, and one belief fed both would jump between them.
    localizers: BTreeMap<String, Localizer<'m>>,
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

/// Which camera a frame is from: a ROS 2 sample's key and publisher id (when its attachment
/// has one), a larc frame's traversal, or else the key alone (a `zenoh-bridge-ros2dds` sample
/// says nothing more, so two cameras bridged onto one key cannot be told apart).
fn source_of(key: &str, gid: Option<&[u8; 16]>, larc_traversal: Option<&str>) -> String {
    match larc_traversal {
        Some(t) => format!("{key} (traversal {t})"),
        None => crate::sequence::source_name(key, gid),
    }
}

impl<'m> Live<'m, '_, '_, '_> {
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

    /// Makes the filter of `source` on its first frame; false past [`MAX_SOURCES`].
    fn open_source(&mut self, source: &str) -> Result<bool> {
        if !self.localizers.contains_key(source) {
            if self.localizers.len() >= MAX_SOURCES {
                return Ok(false);
            }
            if let Some(first) = self.localizers.keys().next() {
                self.progress.note(&format!(
                    "localize: another camera source on {}: {source} (besides {first}); each source is localised with a belief of its own, and its estimates name it (`source`)",
                    self.options.topic
                ));
            }
            let l = Localizer::new(self.map)?.relocalise_after(self.options.relocalise_after)?;
            self.localizers.insert(source.to_owned(), l);
        }
        Ok(true)
    }

    /// A message or frame that could not be localised: counted and said, and the robot moved
    /// on while it passed (its source's filter predicts across it).
    fn bad_frame(&mut self, source: Option<&str>, what: &str) {
        self.report.bad_messages += 1;
        self.progress.note(&format!("localize: skipped {what}"));
        if let Some(l) = source.and_then(|s| self.localizers.get_mut(s)) {
            l.predict_frames(1);
        }
    }

    /// Back to the uniform belief for every source (`<publish>/reset`).
    fn reset(&mut self) {
        for l in self.localizers.values_mut() {
            l.reset();
        }
        self.report.resets += 1;
        self.progress.note(&format!(
            "localize: reset by a message on {}/reset: every source starts again from the uniform belief",
            self.options.publish
        ));
    }

    /// Localises the frames of one sample and publishes their estimates.
    fn sample(
        &mut self,
        receive_ns: i64,
        sample: &zenoh::sample::Sample,
        skipped: u64,
    ) -> Result<()> {
        let key = sample.key_expr().to_string();
        let payload = sample.payload().to_bytes();
        self.report.frames_skipped += skipped;
        let larc_frames = crate::camera::is_arrow(&payload);
        // A ROS 2 sample's place in its stream is in its attachment; larc frames carry theirs.
        let stamp = sample
            .attachment()
            .and_then(|a| crate::sequence::read_attachment(&a.to_bytes()))
            .filter(|_| !larc_frames);
        let ros_source = (!larc_frames)
            .then(|| source_of(&key, stamp.as_ref().and_then(|s| s.gid.as_ref()), None));
        let ros_missed = match (&stamp, &ros_source) {
            (Some(st), Some(source)) => Some(self.account(source, st.sequence, skipped)),
            _ => None,
        };
        let ros_passed = ros_missed.unwrap_or(0) + skipped;
        let index = self
            .next_index
            .wrapping_add(u32::try_from(ros_passed).unwrap_or(u32::MAX));
        let frames = match crate::camera::frames_of(&key, &payload, "live", index, receive_ns) {
            Ok(f) => f,
            Err(e) => {
                self.next_index = index.wrapping_add(1);
                self.bad_frame(
                    ros_source.as_deref(),
                    &format!("a message on {key}: {}", crate::chain(&e)),
                );
                return Ok(());
            }
        };
        for (i, frame) in frames.iter().enumerate() {
            let skipped_here = if i == 0 { skipped } else { 0 };
            let (source, missed) = if larc_frames {
                let seq = u64::from(frame.frame_index);
                let missed = self.account(&frame.traversal, seq, skipped_here);
                (source_of(&key, None, Some(&frame.traversal)), missed)
            } else {
                (
                    ros_source.clone().unwrap_or_else(|| key.clone()),
                    ros_missed.unwrap_or(0),
                )
            };
            self.next_index = frame.frame_index.wrapping_add(1);
            if !self.open_source(&source)? {
                self.bad_frame(None, &format!(
                    "frame {} of {source}: already {MAX_SOURCES} camera sources on {}; give each camera a key of its own",
                    frame.frame_index, self.options.topic
                ));
                continue;
            }
            let Some(localizer) = self.localizers.get_mut(&source) else {
                continue;
            };
            localizer.predict_frames(missed + skipped_here);
            let estimate = self
                .pool
                .install(|| localizer.step(frame, &key, receive_ns));
            let mut e = match estimate {
                Ok(e) => e,
                Err(err) => {
                    // One bad frame (a truncated JPEG, a frame over the pixel budget) is not the
                    // end of a live session.
                    self.bad_frame(
                        Some(&source),
                        &format!(
                            "frame {} of {source}: {}; the filter predicts across it",
                            frame.frame_index,
                            crate::chain(&err)
                        ),
                    );
                    continue;
                }
            };
            if e.relocalised {
                self.report.relocalisations += 1;
                self.progress.note(&format!(
                    "localize: {source}: relocalised at frame {} (a filter started afresh explained the frames since its start decisively better than the belief); now at location {} ({} frame {}), p = {:.3}",
                    frame.frame_index, e.location, e.reference_traversal, e.reference_frame, e.probability
                ));
            }
            e.frames_missed = missed;
            e.frames_skipped = skipped_here;
            e.source = source;
            self.publish(e)?;
        }
        Ok(())
    }

    fn publish(&mut self, mut e: Estimate) -> Result<()> {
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
            .map_err(|source| Error::Publish {
                key: self.options.publish.clone(),
                source,
            })?;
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
) -> Result<LiveReport> {
    let map = Map::load(&options.map)?;
    if let Some(t) = options.relocalise_after {
        larc_hmm::Relocaliser::new(t).map_err(Error::RelocaliseAfter)?;
    }
    // One core: the budget is stated for one, and a robot has other work for the rest.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(Error::ThreadPool)?;
    let publisher = session
        .declare_publisher(options.publish.clone())
        .congestion_control(CongestionControl::Block)
        .encoding(match options.format {
            Format::Json => zenoh::bytes::Encoding::APPLICATION_JSON,
            Format::Arrow => crate::arrow_encoding(),
        })
        .wait()
        .map_err(|source| Error::DeclarePublisher {
            key: options.publish.clone(),
            source,
        })?;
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
        .map_err(|source| Error::Subscribe {
            key: options.topic.clone(),
            source,
        })?;
    // Any sample on `<publish>/reset` puts every belief back to uniform before the next frame
    // (the robot was carried elsewhere, and whoever carried it says so).
    let reset_key = format!("{}/reset", options.publish);
    let reset_asked = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let cb_reset = reset_asked.clone();
    let _reset_subscriber = session
        .declare_subscriber(reset_key.clone())
        .callback(move |_| cb_reset.store(true, std::sync::atomic::Ordering::SeqCst))
        .wait()
        .map_err(|source| Error::Subscribe {
            key: reset_key.clone(),
            source,
        })?;
    // After the subscribers: a flush point that answers is one whose subscribers are declared.
    let _flush_point = crate::declare_flush_point(session)?;
    // Ctrl-C ends the session with its summary, not the process.
    let _graceful = larc_io::interrupt::Graceful::hold();
    progress.note(&format!(
        "localize: {} locations, filtering with {}, {}; camera {} → estimates {} ({:?}), reset on {reset_key}; subscribed",
        map.catalog.len(),
        map.hmm_source,
        match options.relocalise_after {
            Some(t) => format!(
                "relocalising after {t:.2} nats of evidence that the robot is lost, weighed under {}",
                map.lost_model_source
            ),
            None => "never relocalising".to_owned(),
        },
        options.topic,
        options.publish,
        options.format
    ));
    let mut live = Live {
        map: &map,
        localizers: BTreeMap::new(),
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
        if reset_asked.swap(false, std::sync::atomic::Ordering::SeqCst) {
            live.reset();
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
    report.sources = live.localizers.len() as u64;
    report.processing_ms = quantiles(live.proc_ms);
    report.latency_ms = quantiles(live.lat_ms);
    Ok(report)
}
