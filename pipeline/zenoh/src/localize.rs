//! `larc localize`: live localisation of a camera stream against a run's map (LA-RC online).
//!
//! Per frame, exactly the offline path of the map run's profile. Robust and baseline: pixels →
//! the global descriptor ([`larc_kernels::global::GlobalDescriber`]) → its z-exp scores against
//! the map's global descriptors ([`larc_kernels::global::GlobalMap::score_rows`]) → one step of
//! the forward filter. Thesis: pixels → DoG keypoints ([`larc_keypoints::Detector`])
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
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use larc_schemas::frames::Frame;
use larc_schemas::location_index::LocationCatalog;
use larc_schemas::posteriors::{self, PosteriorRow, RunKind};
use larc_tfidf::{Grouping, Scorer, TfidfIndex};
use serde::Serialize;
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use crate::wire::TableMessage;
use crate::{now_ns, zerr};
use larc_io::progress::Progress;

/// The thesis profile's map: visual words and their TF-IDF index.
pub struct WordsMap {
    pub vocabulary: larc_clustering::Vocabulary,
    pub index: TfidfIndex,
    pub keypoints: larc_keypoints::Params,
    pub histograms: larc_histograms::Params,
    pub score: larc_tfidf::ScoreParams,
}

/// One whole-image channel's map: the reference frames' descriptors.
pub struct GlobalEvidence {
    pub map: larc_kernels::global::GlobalMap,
    pub exclude_recent: u32,
    pub top_k: u32,
}

/// What a frame is scored against, by the map run's profile: the thesis' words, the whole-image
/// channels, or both (fused), with the exponent of each channel when they are fused (the
/// whole-image channels in order, then the words), learned by the map run.
pub struct Evidence {
    pub words: Option<Box<WordsMap>>,
    pub global: Vec<GlobalEvidence>,
    pub fusion: Option<Vec<f64>>,
}

/// What live localisation needs from a run folder.
pub struct Map {
    pub evidence: Evidence,
    pub catalog: LocationCatalog,
    pub hmm: larc_hmm::Params,
    /// Which HMM that is: the run's `[hmm]` as given, or the model learned from one of its
    /// query traversals.
    pub hmm_source: String,
    /// Capture time of each reference frame, when the run has the frames tables.
    pub reference_times: BTreeMap<(String, u32), i64>,
}

impl Map {
    /// Loads `RUN/vocabulary.parquet`, `RUN/location_index.parquet` and the parameters of
    /// `RUN/pipeline.toml` (and the reference frames' timestamps from `RUN/frames/`).
    pub fn load(run: &Path) -> anyhow::Result<Map> {
        let pipeline = larc_runner::PipelineFile::read(&run.join("pipeline.toml"), &[])
            .with_context(|| format!("{}: not a run folder", run.display()))?;
        let score = pipeline.tfidf.score_params();
        if score.query != Grouping::Image {
            bail!(
                "{}: the run scores `{}` queries; live localisation scores one image at a time (tfidf.query = \"image\")",
                run.display(),
                score.query
            );
        }
        verify_map(run, &pipeline)?;
        let (evidence, catalog) = evidence_of(run, &pipeline, score)?;
        let mut reference_times = BTreeMap::new();
        let mut traversals: Vec<&str> = catalog
            .spans()
            .iter()
            .map(|s| s.traversal.as_str())
            .collect();
        traversals.dedup();
        for t in traversals {
            let path = run.join("frames").join(format!("{t}.parquet"));
            if path.is_file() {
                reference_times.extend(larc_kernels::index::read_timestamps(&[path])?);
            }
        }
        let (hmm, hmm_source) = filter_model_of(run, &pipeline)?;
        Ok(Map {
            evidence,
            catalog,
            hmm,
            hmm_source,
            reference_times,
        })
    }
}

/// Checks the map's tables against the run's manifest before any is loaded: a robot must not
/// localise against a table that changed after the run made it.
fn verify_map(run: &Path, pipeline: &larc_runner::PipelineFile) -> anyhow::Result<()> {
    let manifest = larc_io::run_folder::RunFolder::read_manifest(run)?;
    let refs = &pipeline.roles.reference;
    let mut files: Vec<String> = if pipeline.profile == larc_runner::pipeline_file::Profile::Thesis
    {
        vec!["vocabulary.parquet".into(), "location_index.parquet".into()]
    } else {
        refs.iter().map(|t| format!("global/{t}.parquet")).collect()
    };
    let present = |rel: &String| run.join(rel).is_file();
    files.extend(
        refs.iter()
            .map(|t| format!("frames/{t}.parquet"))
            .filter(present),
    );
    if pipeline.hmm.learn.is_some() {
        files.extend(
            pipeline
                .roles
                .queries
                .iter()
                .map(|q| format!("posteriors/{q}.parquet"))
                .filter(present),
        );
    }
    larc_io::run_folder::verify_files(run, &manifest, &files)
        .with_context(|| format!("--map {}: the map cannot be trusted", run.display()))
}

/// What a run's frames are scored against, by its profile, and the map's locations.
fn evidence_of(
    run: &Path,
    pipeline: &larc_runner::PipelineFile,
    score: larc_tfidf::ScoreParams,
) -> anyhow::Result<(Evidence, LocationCatalog)> {
    use larc_runner::pipeline_file::Profile;
    if pipeline.profile == Profile::Baseline {
        bail!(
            "{}: the run's profile is baseline, SeqSLAM as published, whose search looks ahead of each frame; live localisation takes a map run of profile robust, fused or thesis",
            run.display()
        );
    }
    let mut catalog = None;
    let words = if matches!(pipeline.profile, Profile::Thesis | Profile::Fused) {
        let (_, vocabulary) =
            larc_kernels::vocabulary::read_vocabulary(&run.join("vocabulary.parquet"))?;
        let (_, index) = larc_kernels::index::read_index(&run.join("location_index.parquet"))?;
        catalog = Some(index.catalog());
        Some(Box::new(WordsMap {
            vocabulary,
            index,
            keypoints: pipeline.keypoints.clone(),
            histograms: pipeline.histograms.clone(),
            score,
        }))
    } else {
        None
    };
    let mut global = Vec::new();
    for c in pipeline.global_channels() {
        let dir = larc_runner::plan::descriptor_dir(c);
        let tables: Vec<larc_io::tables::Input> = pipeline
            .roles
            .reference
            .iter()
            .map(|t| larc_io::tables::Input::in_run(run, format!("{dir}/{t}.parquet")))
            .collect();
        let map = larc_kernels::global::GlobalMap::open(&tables, &pipeline.channel_params(c))?;
        if let Some(cat) = &catalog
            && *cat != map.catalog
        {
            bail!(
                "{}: the {} channel's map has other locations than the run's first channel",
                run.display(),
                c.name()
            );
        }
        catalog.get_or_insert_with(|| map.catalog.clone());
        global.push(GlobalEvidence {
            map,
            exclude_recent: pipeline.tfidf.exclude_recent,
            top_k: pipeline.tfidf.top_k,
        });
    }
    let fusion = if pipeline.fuses() {
        Some(fusion_weights_of(run, pipeline)?)
    } else {
        None
    };
    let catalog = catalog.context("the run's profile has no channel")?;
    Ok((
        Evidence {
            words,
            global,
            fusion,
        },
        catalog,
    ))
}

/// The channels' exponents a fused run learned: those of its first query traversal's fused
/// scores (`larc.calibration`), the robot's own camera against this map.
fn fusion_weights_of(run: &Path, pipeline: &larc_runner::PipelineFile) -> anyhow::Result<Vec<f64>> {
    for q in &pipeline.roles.queries {
        let path = run.join("scores").join(format!("{q}.parquet"));
        if !path.is_file() {
            continue;
        }
        let origin = path.display().to_string();
        let prov = larc_io::tables::TableReader::open(&path, larc_schemas::Table::Scores)?
            .provenance_or_default();
        let c: Option<larc_hmm::Calibration> = prov.extra_json("calibration", &origin)?;
        if let Some(c) = c {
            return Ok(c.single_frame);
        }
    }
    bail!(
        "{}: the run fuses its channels, but no scores table holds the learned channel weights; run `larc run` to the end first",
        run.display()
    )
}

/// The HMM a run filters with: its `[hmm]` parameters, or, when the run learns its model, the
/// model learned from its first query traversal that has posteriors (the robot's motion along
/// the map is what EM learns, and the run's queries are such motion).
fn filter_model_of(
    run: &Path,
    pipeline: &larc_runner::PipelineFile,
) -> anyhow::Result<(larc_hmm::Params, String)> {
    if pipeline.hmm.learn.is_none() && pipeline.hmm.calibrate.is_none() {
        return Ok((
            pipeline.hmm.clone(),
            "the run's [hmm] parameters".to_owned(),
        ));
    }
    for q in &pipeline.roles.queries {
        let path = run.join("posteriors").join(format!("{q}.parquet"));
        if !path.is_file() {
            continue;
        }
        let origin = path.display().to_string();
        let prov = larc_io::tables::TableReader::open(&path, larc_schemas::Table::Posteriors)?
            .provenance_or_default();
        let fm = larc_kernels::filter::filter_model(&prov, &origin)?;
        if let Some(m) = &fm.learned {
            let source = format!(
                "the HMM learned from {q} (log-likelihood {:.1} → {:.1})",
                m.initial_log_likelihood, m.log_likelihood
            );
            return Ok((fm.params, source));
        }
        if let Some(c) = &fm.calibration {
            let source = format!(
                "the observations' calibration learned from {q} (beta {:.3}, single-frame {:.3} over τ {:.2} frames)",
                fm.params.beta,
                c.single_frame.first().copied().unwrap_or(f64::NAN),
                c.tau
            );
            return Ok((fm.params, source));
        }
    }
    bail!(
        "{}: the run learns its HMM ([hmm.learn]) or calibrates its observations ([hmm.calibrate]) but no posteriors table holds what it learned; run `larc run` to the end first",
        run.display()
    )
}

/// One of the most probable locations.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TopLocation {
    pub location: u32,
    pub traversal: String,
    pub frame: u32,
    pub probability: f64,
}

/// The filtered location estimate of one frame, as published.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Estimate {
    /// Frames localised since the start (0-based): the filter's step − 1.
    pub seq: u64,
    /// Capture time of the frame (its header stamp; the receive time when it has none).
    pub timestamp_ns: i64,
    /// Where the frame came from: the key expression it arrived on.
    pub key: String,
    /// The frame's traversal and index as it arrived (larc frames), or `live` and the frame's
    /// place in the camera's stream (ROS 2 frames: it advances by the frames passed over,
    /// missed or skipped, so it keeps the camera's numbering).
    pub traversal: String,
    pub frame_index: u32,
    /// The most probable location (argmax of the belief; ties: lowest id).
    pub location: u32,
    /// The location's reference traversal and first frame.
    pub reference_traversal: String,
    pub reference_frame: u32,
    /// Capture time of that reference frame, when the map has its frames table.
    pub reference_timestamp_ns: Option<i64>,
    /// Its probability.
    pub probability: f64,
    /// Positional entropy of the belief in bits (thesis eq. 4.2).
    pub entropy: f64,
    /// The entropy within the peak window around the argmax, in bits.
    pub peak_entropy: f64,
    /// The `hmm.top_k` most probable locations, most probable first.
    pub top: Vec<TopLocation>,
    /// Keypoints and words found in the frame.
    pub keypoints: u32,
    pub words: u32,
    /// When the frame's message arrived (ns since the Unix epoch).
    pub receive_ns: i64,
    /// When the estimate was published (ns since the Unix epoch).
    pub publish_ns: i64,
    /// Computing time of this frame, decode to estimate.
    pub processing_ns: u64,
    /// `publish_ns − receive_ns`: processing plus time spent queued.
    pub latency_ns: i64,
    /// Frames of this frame's source that never arrived since its previous estimate (a gap in
    /// the source's sequence numbers); the filter predicted across them.
    pub frames_missed: u64,
    /// Frames of this source that arrived but were skipped for a newer one (`--latest`) since
    /// its previous estimate; the filter predicted across them too.
    pub frames_skipped: u64,
}

/// The live filter over a map, one frame at a time.
pub struct Localizer<'m> {
    map: &'m Map,
    words: Option<WordsScorer<'m>>,
    filter: larc_hmm::ForwardFilter,
    steps: u64,
}

/// The thesis profile's per-frame state: the keypoint detector's buffers and the scorer's.
struct WordsScorer<'m> {
    map: &'m WordsMap,
    detector: larc_keypoints::Detector,
    scorer: Scorer<'m>,
    terms: larc_tfidf::TermMap,
}

/// One frame's evidence: its observation (location, score) in location order, and the number
/// of keypoints and words it had (0 for a whole-image channel).
struct Observed {
    observation: Vec<(u32, f64)>,
    keypoints: u32,
    words: u32,
}

impl<'m> Localizer<'m> {
    pub fn new(map: &'m Map) -> anyhow::Result<Localizer<'m>> {
        let filter = larc_hmm::ForwardFilter::new(&map.catalog, &map.hmm)?;
        let words = map.evidence.words.as_deref().map(|w| WordsScorer {
            map: w,
            detector: larc_keypoints::Detector::new(),
            scorer: Scorer::new(&w.index, w.score.norm, w.score.top_k),
            terms: larc_tfidf::TermMap::new(&w.index),
        });
        Ok(Localizer {
            map,
            words,
            filter,
            steps: 0,
        })
    }

    /// The evidence of one frame, by the map's profile: each channel's scores, fused with the
    /// map run's exponents when it has several ([`larc_kernels::fusion`]).
    fn observe(&mut self, frame: &Frame, key: &str) -> anyhow::Result<Observed> {
        let n = self.map.catalog.len();
        let mut channels: Vec<Vec<(u32, f64)>> = Vec::new();
        for g in &self.map.evidence.global {
            let rows = g
                .map
                .describer()
                .describe(std::slice::from_ref(frame), key)?;
            let values = rows.first().map(|r| r.values.as_slice()).unwrap_or(&[]);
            let scored = g.map.score_rows(
                &frame.traversal,
                frame.frame_index,
                values,
                g.exclude_recent,
                g.top_k,
            )?;
            channels.push(scored.iter().map(|r| (r.location, r.score)).collect());
        }
        let (mut keypoints, mut words_seen) = (0, 0);
        if let Some(w) = &mut self.words {
            let kps = w
                .detector
                .detect_frame(frame, &w.map.keypoints)
                .with_context(|| format!("{key}: keypoints"))?;
            let described = larc_histograms::describe_frame(frame, &kps.rows, &w.map.histograms)
                .with_context(|| format!("{key}: histograms"))?;
            let words = larc_kernels::vocabulary::words_batch(&w.map.vocabulary, &described.rows)
                .with_context(|| format!("{key}: words"))?;
            channels.push(
                w.scorer
                    .score_words(&words, &w.terms)
                    .iter()
                    .map(|s| (s.location, s.score))
                    .collect(),
            );
            keypoints = kps.rows.len() as u32;
            words_seen = words.len() as u32;
        }
        let mut observation = match &self.map.evidence.fusion {
            Some(betas) => {
                let kinds = self
                    .map
                    .evidence
                    .global
                    .iter()
                    .map(|_| larc_kernels::fusion::ChannelScores::ZExp)
                    .chain(
                        self.words
                            .iter()
                            .map(|_| larc_kernels::fusion::ChannelScores::Tfidf),
                    );
                let frames = channels
                    .iter()
                    .zip(kinds)
                    .map(|(c, kind)| larc_kernels::fusion::observation_channel(c, kind, n))
                    .collect::<anyhow::Result<Vec<_>>>()?;
                let fused = larc_kernels::fusion::fused_observation(&frames, betas);
                let top_k = self.map.evidence.global.first().map_or(0, |g| g.top_k);
                let mut ranked = fused;
                ranked.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
                if top_k > 0 {
                    ranked.truncate(top_k as usize);
                }
                ranked
            }
            None => channels.into_iter().next().unwrap_or_default(),
        };
        // The offline filter reads a frame's scores in location order.
        observation.sort_unstable_by_key(|&(l, _)| l);
        Ok(Observed {
            observation,
            keypoints,
            words: words_seen,
        })
    }

    /// Predicts across `k` frames that will not be localised (lost or skipped): the robot
    /// moved while they passed.
    pub fn predict_frames(&mut self, k: u64) {
        self.filter.predict_frames(k);
    }

    /// Back to the uniform belief (a robot put somewhere else).
    pub fn reset(&mut self) {
        self.filter.reset();
        self.steps = 0;
    }

    /// Localises one frame: returns the estimate without its publish stamps.
    pub fn step(&mut self, frame: &Frame, key: &str, receive_ns: i64) -> anyhow::Result<Estimate> {
        let t0 = Instant::now();
        let observed = self.observe(frame, key)?;
        self.filter.step(&observed.observation)?;
        let s = larc_hmm::summary(&self.filter, &self.map.hmm);
        let span = |l: u32| self.map.catalog.get(l);
        let (ref_t, ref_f) = span(s.argmax)
            .map(|sp| (sp.traversal.clone(), sp.first_frame))
            .unwrap_or_default();
        let seq = self.steps;
        self.steps += 1;
        Ok(Estimate {
            seq,
            timestamp_ns: frame.timestamp_ns,
            key: key.to_owned(),
            traversal: frame.traversal.clone(),
            frame_index: frame.frame_index,
            location: s.argmax,
            reference_timestamp_ns: self
                .map
                .reference_times
                .get(&(ref_t.clone(), ref_f))
                .copied(),
            reference_traversal: ref_t,
            reference_frame: ref_f,
            probability: s.probability,
            entropy: s.entropy,
            peak_entropy: s.peak_entropy,
            top: s
                .top
                .iter()
                .map(|&(l, p)| TopLocation {
                    location: l,
                    traversal: span(l).map(|x| x.traversal.clone()).unwrap_or_default(),
                    frame: span(l).map_or(0, |x| x.first_frame),
                    probability: p,
                })
                .collect(),
            keypoints: observed.keypoints,
            words: observed.words,
            receive_ns,
            publish_ns: 0,
            processing_ns: t0.elapsed().as_nanos() as u64,
            latency_ns: 0,
            frames_missed: 0,
            frames_skipped: 0,
        })
    }
}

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
