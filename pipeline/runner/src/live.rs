//! Live localisation without a transport: a run folder's map ([`Map`]) and the filter over it,
//! one frame at a time ([`Localizer`]). `larc localize` (Zenoh, `larc-zenoh`) and the Python
//! package's `Localizer` call it; neither computes anything of its own.
//!
//! Per frame, exactly the offline path of the map run's profile. Robust: pixels → each
//! whole-image channel's descriptor (shift-HOG and regional, [`larc_kernels::global::GlobalDescriber`])
//! → its z-exp scores against the map's descriptors ([`larc_kernels::global::GlobalMap::score_rows`])
//! → the channels fused with the exponents the map run learned (`larc.calibration` of its
//! scores) → one step of the forward filter. Thesis: pixels → DoG keypoints ([`larc_keypoints::Detector`])
//! → histograms ([`larc_histograms::describe_frame`]) → words (the run's vocabulary) → TF-IDF
//! scores against the run's location index (thesis eq. 3.4, [`larc_tfidf::Scorer`], query terms
//! built as [`larc_tfidf::Queries`] builds them) → one step of the forward filter (thesis eq.
//! 4.1, [`larc_hmm::ForwardFilter`]) with the run's HMM parameters → the belief's summary. Fed
//! the frames of a query traversal in order, the estimates are the offline `route` run of
//! `posteriors/<traversal>.parquet`, step for step.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use larc_schemas::frames::Frame;
use larc_schemas::location_index::LocationCatalog;
use larc_tfidf::{Grouping, Scorer, TfidfIndex};
use serde::Serialize;

use crate::{Error, Result};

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
    /// The filter parameters the relocaliser weighs the evidence that the robot was moved
    /// under ([`larc_hmm::relocalise`]) when they are not `hmm` (`None`: `hmm` is calibrated),
    /// and where they came from.
    pub lost_model: Option<larc_hmm::Params>,
    pub lost_model_source: String,
    /// Capture time of each reference frame, when the run has the frames tables.
    pub reference_times: BTreeMap<(String, u32), i64>,
}

impl Map {
    /// Loads `RUN/vocabulary.parquet`, `RUN/location_index.parquet` and the parameters of
    /// `RUN/pipeline.toml` (and the reference frames' timestamps from `RUN/frames/`).
    pub fn load(run: &Path) -> Result<Map> {
        let pipeline =
            crate::PipelineFile::read(&run.join("pipeline.toml"), &[]).map_err(|source| {
                Error::NotRunFolder {
                    path: run.to_path_buf(),
                    source: Box::new(source),
                }
            })?;
        let score = pipeline.tfidf.score_params();
        if score.query != Grouping::Image {
            return Err(Error::MapGroupQueries {
                run: run.to_path_buf(),
                query: score.query,
            });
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
        let (hmm, hmm_source, calibrated_from) = filter_model_of(run, &pipeline)?;
        let (lost_model, lost_model_source) = lost_model_of(run, &pipeline, &hmm, calibrated_from)?;
        Ok(Map {
            evidence,
            catalog,
            hmm,
            hmm_source,
            lost_model,
            lost_model_source,
            reference_times,
        })
    }
}

/// Checks the map's tables against the run's manifest before any is loaded: a robot must not
/// localise against a table that changed after the run made it.
fn verify_map(run: &Path, pipeline: &crate::PipelineFile) -> Result<()> {
    let manifest = larc_io::run_folder::RunFolder::read_manifest(run)?;
    let refs = &pipeline.roles.reference;
    let mut files: Vec<String> = if pipeline.profile == crate::pipeline_file::Profile::Thesis {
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
    files.extend(uncalibrated_query_scores(run, pipeline).map(|(_, rel)| rel));
    larc_io::run_folder::verify_files(run, &manifest, &files).map_err(|source| {
        Error::UntrustedMap {
            run: run.to_path_buf(),
            source: Box::new(source),
        }
    })
}

/// What a run's frames are scored against, by its profile, and the map's locations.
fn evidence_of(
    run: &Path,
    pipeline: &crate::PipelineFile,
    score: larc_tfidf::ScoreParams,
) -> Result<(Evidence, LocationCatalog)> {
    use crate::pipeline_file::Profile;
    if pipeline.profile == Profile::Baseline {
        return Err(Error::BaselineMap {
            run: run.to_path_buf(),
        });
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
        let dir = crate::plan::descriptor_dir(c);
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
            return Err(Error::ChannelLocations {
                run: run.to_path_buf(),
                channel: c.name(),
            });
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
    let catalog = catalog.ok_or(Error::NoChannel)?;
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
fn fusion_weights_of(run: &Path, pipeline: &crate::PipelineFile) -> Result<Vec<f64>> {
    for (_, origin, prov) in query_provenances(run, pipeline, "scores", larc_schemas::Table::Scores)
    {
        let prov = prov?;
        let c: Option<larc_hmm::Calibration> = prov.extra_json("calibration", &origin)?;
        if let Some(c) = c {
            return Ok(c.single_frame);
        }
    }
    Err(Error::NoFusionWeights {
        run: run.to_path_buf(),
    })
}

/// The provenance of each query traversal's `table` in the run folder (`scores/<q>` or
/// `posteriors/<q>`), in the pipeline's query order, skipping queries without one: the query,
/// the file's name for errors, its provenance.
fn query_provenances<'a>(
    run: &'a Path,
    pipeline: &'a crate::PipelineFile,
    folder: &'a str,
    table: larc_schemas::Table,
) -> impl Iterator<
    Item = (
        &'a str,
        String,
        larc_io::tables::Result<larc_schemas::Provenance>,
    ),
> + 'a {
    pipeline.roles.queries.iter().filter_map(move |q| {
        let path = run.join(folder).join(format!("{q}.parquet"));
        path.is_file().then(|| {
            let prov =
                larc_io::tables::TableReader::open(&path, table).map(|r| r.provenance_or_default());
            (q.as_str(), path.display().to_string(), prov)
        })
    })
}

/// The HMM a run filters with: its `[hmm]` parameters, or, when the run learns its model, the
/// model learned from its first query traversal that has posteriors (the robot's motion along
/// the map is what EM learns, and the run's queries are such motion); and that traversal, when
/// the run calibrated its observations.
fn filter_model_of(
    run: &Path,
    pipeline: &crate::PipelineFile,
) -> Result<(larc_hmm::Params, String, Option<String>)> {
    if pipeline.hmm.learn.is_none() && pipeline.hmm.calibrate.is_none() {
        return Ok((
            pipeline.hmm.clone(),
            "the run's [hmm] parameters".to_owned(),
            None,
        ));
    }
    for (q, origin, prov) in
        query_provenances(run, pipeline, "posteriors", larc_schemas::Table::Posteriors)
    {
        let fm = larc_kernels::filter::filter_model(&prov?, &origin)?;
        let calibrated_from = fm.calibration.is_some().then(|| q.to_owned());
        if let Some(m) = &fm.learned {
            let source = format!(
                "the HMM learned from {q} (log-likelihood {:.1} → {:.1})",
                m.initial_log_likelihood, m.log_likelihood
            );
            return Ok((fm.params, source, calibrated_from));
        }
        if let Some(c) = &fm.calibration {
            let source = format!(
                "the observations' calibration learned from {q} (beta {:.3}, single-frame {:.3} over τ {:.2} frames)",
                fm.params.beta,
                c.single_frame.first().copied().unwrap_or(f64::NAN),
                c.tau
            );
            return Ok((fm.params, source, calibrated_from));
        }
    }
    Err(Error::NothingLearned {
        run: run.to_path_buf(),
    })
}

/// The scores table a map run that did not calibrate its filter (the thesis profile) has its
/// relocaliser calibrated on: its first query traversal's, when it has one (the traversal, and
/// the table's path in the run). `verify_map` checks it with the map's other tables.
fn uncalibrated_query_scores<'a>(
    run: &Path,
    pipeline: &'a crate::PipelineFile,
) -> Option<(&'a str, String)> {
    if pipeline.hmm.calibrate.is_some() {
        return None;
    }
    pipeline.roles.queries.iter().find_map(|q| {
        let rel = format!("scores/{q}.parquet");
        run.join(&rel).is_file().then_some((q.as_str(), rel))
    })
}

/// What the relocaliser weighs its evidence under: the filter's own model when the map run
/// calibrated it (from the query traversal `calibrated_from`); for a run that did not (the
/// thesis profile), the calibration of its first query traversal's scores, learned here as a
/// calibrating run would have learned it, without changing the run. The filter's own model too
/// when the run has no query scores.
fn lost_model_of(
    run: &Path,
    pipeline: &crate::PipelineFile,
    hmm: &larc_hmm::Params,
    calibrated_from: Option<String>,
) -> Result<(Option<larc_hmm::Params>, String)> {
    if let Some(q) = calibrated_from {
        return Ok((None, format!("the filter's calibration learned from {q}")));
    }
    let Some((q, rel)) = uncalibrated_query_scores(run, pipeline) else {
        return Ok((
            None,
            "the filter's own model (the map run scored no query traversal to calibrate on)"
                .to_owned(),
        ));
    };
    let c = match larc_kernels::filter::calibrate_scores(&run.join(&rel), hmm) {
        Ok(c) => c,
        // A map that localises is not refused for what only speeds up relocalising; the log says
        // why it is slower.
        Err(e) => {
            let why = larc_io::progress::error_chain(&e);
            return Ok((
                None,
                format!("the filter's own model (calibrating {q}'s scores failed: {why})"),
            ));
        }
    };
    let model = c.filter_params(hmm);
    let source = format!(
        "the calibration of {q}'s scores, learned at load (beta {:.3}: single-frame {:.3} over τ {:.2} frames; floor {:.0e})",
        model.beta,
        c.single_frame.first().copied().unwrap_or(f64::NAN),
        c.tau,
        model.floor
    );
    Ok((Some(model), source))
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
    /// Which camera on that key (`larc localize` keeps a belief per source: the key with a
    /// ROS 2 publisher's id, or a larc frame's traversal); empty from the Python `Localizer`.
    pub source: String,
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
    /// The belief was handed over at this frame to a filter started from the uniform prior a
    /// few frames ago: those frames were decisively likelier if the robot had been moved than
    /// where the filter had it ([`larc_hmm::relocalise`]: a kidnapped or restarted robot).
    pub relocalised: bool,
    /// The evidence accumulated so far that the robot was moved, in nats (0 while the belief
    /// explains the frames at least as well as a fresh start; it hands over above the
    /// threshold).
    pub lost_evidence: f64,
}

/// The live filter over a map, one frame at a time.
pub struct Localizer<'m> {
    map: &'m Map,
    words: Option<WordsScorer<'m>>,
    filter: larc_hmm::ForwardFilter,
    /// Whether the observations still fit the belief; `None`: never relocalise.
    lost: Option<larc_hmm::Relocaliser>,
    steps: u64,
    /// Each whole-image channel's route candidates (the frames before), on a shortlisted map.
    routes: Vec<larc_global::shortlist::RouteCandidates>,
}

/// A relocaliser for `filter` over `map` with `threshold`, weighing under the map's evidence
/// model when it has one.
fn relocaliser(
    map: &Map,
    filter: &larc_hmm::ForwardFilter,
    threshold: f64,
) -> Result<larc_hmm::Relocaliser> {
    let r = larc_hmm::Relocaliser::new(threshold)?;
    Ok(match &map.lost_model {
        Some(m) => r.with_evidence_model(m, filter)?,
        None => r,
    })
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
    pub fn new(map: &'m Map) -> Result<Localizer<'m>> {
        let filter = larc_hmm::ForwardFilter::new(&map.catalog, &map.hmm)?;
        let words = map.evidence.words.as_deref().map(|w| WordsScorer {
            map: w,
            detector: larc_keypoints::Detector::new(),
            scorer: Scorer::new(&w.index, w.score.norm, w.score.top_k),
            terms: larc_tfidf::TermMap::new(&w.index),
        });
        let lost = Some(relocaliser(map, &filter, larc_hmm::DEFAULT_LOST_AFTER)?);
        Ok(Localizer {
            map,
            words,
            filter,
            lost,
            steps: 0,
            routes: map.evidence.global.iter().map(|g| g.map.route()).collect(),
        })
    }

    /// Relocalises when the evidence that the robot is lost exceeds `threshold` nats (the
    /// default is [`larc_hmm::DEFAULT_LOST_AFTER`]), or never with `None`: the thesis' filter,
    /// which the offline route run is.
    pub fn relocalise_after(mut self, threshold: Option<f64>) -> Result<Localizer<'m>> {
        self.lost = threshold
            .map(|t| relocaliser(self.map, &self.filter, t))
            .transpose()?;
        Ok(self)
    }

    /// The evidence of one frame, by the map's profile: each channel's scores, fused with the
    /// map run's exponents when it has several ([`larc_kernels::fusion`]).
    fn observe(&mut self, frame: &Frame, key: &str) -> Result<Observed> {
        let n = self.map.catalog.len();
        let mut channels: Vec<Vec<(u32, f64)>> = Vec::new();
        for (g, route) in self.map.evidence.global.iter().zip(&mut self.routes) {
            let rows = g
                .map
                .describer()
                .describe(std::slice::from_ref(frame), key)?;
            let values = rows.first().map(|r| r.values.as_slice()).unwrap_or(&[]);
            let scored = g.map.score_rows(
                route,
                &frame.traversal,
                frame.frame_index,
                values,
                (g.exclude_recent, g.top_k),
            )?;
            channels.push(scored.iter().map(|r| (r.location, r.score)).collect());
        }
        let (mut keypoints, mut words_seen) = (0, 0);
        if let Some(w) = &mut self.words {
            let kps = w
                .detector
                .detect_frame(frame, &w.map.keypoints)
                .map_err(|source| Error::FrameKeypoints {
                    key: key.to_owned(),
                    source,
                })?;
            let described = larc_histograms::describe_frame(frame, &kps.rows, &w.map.histograms)
                .map_err(|source| Error::FrameHistograms {
                    key: key.to_owned(),
                    source,
                })?;
            let words = larc_kernels::vocabulary::words_batch(&w.map.vocabulary, &described.rows)
                .map_err(|e| Error::FrameWords {
                key: key.to_owned(),
                source: Box::new(Error::from(e)),
            })?;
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
                    .collect::<larc_kernels::Result<Vec<_>>>()?;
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
        if let Some(d) = &mut self.lost {
            d.predict_frames(k);
        }
    }

    /// Back to the uniform belief (a robot put somewhere else).
    pub fn reset(&mut self) {
        self.filter.reset();
        if let Some(d) = &mut self.lost {
            d.reset();
        }
        self.steps = 0;
    }

    /// Localises one frame: returns the estimate without its publish stamps.
    pub fn step(&mut self, frame: &Frame, key: &str, receive_ns: i64) -> Result<Estimate> {
        let t0 = Instant::now();
        let observed = self.observe(frame, key)?;
        // Lost: a filter started afresh since the frames stopped fitting takes over.
        let relocalised = match &mut self.lost {
            Some(r) => r.step(&mut self.filter, &observed.observation)?,
            None => {
                self.filter.step(&observed.observation)?;
                false
            }
        };
        let lost_evidence = self.lost.as_ref().map_or(0.0, |d| d.evidence());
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
            source: String::new(),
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
            relocalised,
            lost_evidence,
        })
    }
}
