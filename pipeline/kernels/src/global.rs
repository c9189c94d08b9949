//! `larc global` and the scores of the global channel: one whole-image descriptor per frame
//! (shift-HOG, or the SeqSLAM thumbnail of the classical baseline; [`larc_global`]) and the
//! relevance of every reference frame to every query frame, each query's similarities
//! normalised against that query's own distribution (z-score, then `exp(z − z_max)`), written
//! as an ordinary scores table. The HMM filter (thesis eq. 4.1) and the metrics read it as they
//! read the TF-IDF scores (LA-R, eq. 3.4): the channel changes the evidence, not the filter.
//!
//! A frame's descriptor is a `descriptors` row of channel `shift_hog` (the cell histograms,
//! before block normalisation, from which the descriptor is rebuilt exactly) or `thumbnail`
//! (the patch-normalised thumbnail), keypoint 0. The map's descriptors are held in memory (the
//! map); queries are read and scored a batch at a time, so memory does not grow with them.

use std::collections::BTreeMap;
use std::path::Path;

use larc_global::shortlist::{self, CompactCodes};
use larc_global::{
    Channel, GlobalParams, HogReference, RegionalDescriber, RegionalDescriptor, ShiftHog, Thumbnail,
};
use larc_schemas::descriptors::{self, DescriptorRow};
use larc_schemas::frames::{self, Frame};
use larc_schemas::location_index::{LocationCatalog, LocationSpan};
use larc_schemas::scores::{self, ScoreRow};
use larc_schemas::{Provenance, Table, TraversalCounts, budget, pixels};
use rayon::prelude::*;

use larc_io::progress::Progress;
use larc_io::tables::{self, Input, TableReader, TableWriter, WrittenTable};

use crate::batches::{READ_BATCH, Rebatch};
use crate::stage::{BatchStage, StageId, drive, row_batches};
use crate::{Error, Result};

/// The global channel's describer, built once for many frames (the shift-HOG tables and the
/// parameters checked once).
pub struct GlobalDescriber {
    params: GlobalParams,
    hog: Option<ShiftHog>,
}

impl GlobalDescriber {
    pub fn new(params: &GlobalParams) -> Result<GlobalDescriber> {
        params.validate()?;
        let hog = match params.channel {
            Channel::ShiftHog => Some(ShiftHog::new(&params.shift_hog)?),
            Channel::Thumbnail | Channel::Regional => None,
        };
        Ok(GlobalDescriber {
            params: params.clone(),
            hog,
        })
    }

    /// The global stage's work on one batch of frames: each frame's descriptor row, in frame
    /// order, computed in parallel (each by one thread: the same bytes for any thread count).
    pub fn describe(&self, frames: &[Frame], origin: &str) -> Result<Vec<DescriptorRow>> {
        frames
            .par_iter()
            .map_init(
                || self.thread_describer(),
                |describer, f| self.describe_frame(describer, f, origin),
            )
            .collect()
    }

    /// One thread's describer of the channel (its tables and scratch); `None` for a shift-HOG
    /// describer without its tables (a larc bug).
    fn thread_describer(&self) -> larc_global::Result<Option<ThreadDescriber>> {
        Ok(match (self.params.channel, &self.hog) {
            (Channel::ShiftHog, Some(hog)) => Some(ThreadDescriber::Hog(Box::new(hog.describer()))),
            (Channel::Regional, _) => Some(ThreadDescriber::Regional(Box::new(
                RegionalDescriber::new(&self.params.regional)?,
            ))),
            (Channel::ShiftHog, None) => None,
            (Channel::Thumbnail, _) => Some(ThreadDescriber::Thumbnail),
        })
    }

    fn describe_frame(
        &self,
        describer: &mut larc_global::Result<Option<ThreadDescriber>>,
        f: &Frame,
        origin: &str,
    ) -> Result<DescriptorRow> {
        let at = || {
            format!(
                "{origin}: traversal {}, frame {}",
                f.traversal, f.frame_index
            )
        };
        let pixels_at = |source| Error::FramePixels {
            origin: origin.to_owned(),
            traversal: f.traversal.clone(),
            frame: f.frame_index,
            source: Box::new(source),
        };
        let global_at = |source| Error::GlobalFrame {
            origin: origin.to_owned(),
            traversal: f.traversal.clone(),
            frame: f.frame_index,
            source: Box::new(source),
        };
        let describer = match describer {
            Ok(Some(d)) => d,
            Ok(None) => return Err(Error::HogWithoutTables),
            Err(e) => return Err(Error::Global(e.clone())),
        };
        let (w, h) =
            pixels::frame_dimensions(f.format, f.width, f.height, &f.data).map_err(pixels_at)?;
        let _share = budget::reserve(pixels::decode_memory(f.format, w, h), || {
            format!("{}: a global descriptor of a {w}×{h} frame", at())
        })?;
        let gray = pixels::decode_gray(f.format, f.width, f.height, &f.data).map_err(pixels_at)?;
        let values = match describer {
            ThreadDescriber::Hog(hog) => hog.describe(&gray).map_err(global_at)?.cells().to_vec(),
            ThreadDescriber::Regional(r) => r.describe(&gray).map_err(global_at)?.to_values(),
            ThreadDescriber::Thumbnail => Thumbnail::new(&gray, &self.params.thumbnail)
                .map_err(global_at)?
                .values()
                .to_vec(),
        };
        Ok(DescriptorRow {
            traversal: f.traversal.clone(),
            frame_index: f.frame_index,
            keypoint: 0,
            channel: self.params.channel.name().to_owned(),
            values,
            radius_px: 0.0,
            clipped: false,
            grey: false,
        })
    }
}

/// The global stage: a whole-image channel's descriptor of each frame of a batch.
pub struct GlobalStage {
    describer: GlobalDescriber,
    /// The frames' table, for errors.
    origin: String,
}

impl GlobalStage {
    pub fn new(params: &GlobalParams, origin: String) -> Result<GlobalStage> {
        Ok(GlobalStage {
            describer: GlobalDescriber::new(params)?,
            origin,
        })
    }
}

impl BatchStage for GlobalStage {
    type In = Vec<Frame>;
    type Out = Vec<DescriptorRow>;
    fn process(&mut self, frames: &Vec<Frame>, _: &Progress) -> Result<Self::Out> {
        self.describer.describe(frames, &self.origin)
    }
}

/// A channel's describer as one thread holds it.
enum ThreadDescriber {
    Hog(Box<larc_global::HogDescriber>),
    Regional(Box<RegionalDescriber>),
    Thumbnail,
}

/// The global stage's work on one batch of frames ([`GlobalDescriber::describe`] with a
/// describer made for it).
pub fn global_batch(
    frames: &[Frame],
    params: &GlobalParams,
    origin: &str,
) -> Result<Vec<DescriptorRow>> {
    GlobalDescriber::new(params)?.describe(frames, origin)
}

/// The parameters a global descriptor depends on: the channel and its descriptor's (not the
/// normalisation of scores, which acts later).
pub fn descriptor_params(params: &GlobalParams) -> serde_json::Value {
    match params.channel {
        Channel::ShiftHog => {
            serde_json::json!({"channel": params.channel, "shift_hog": params.shift_hog})
        }
        Channel::Thumbnail => {
            serde_json::json!({"channel": params.channel, "thumbnail": params.thumbnail})
        }
        Channel::Regional => {
            serde_json::json!({"channel": params.channel, "regional": params.regional})
        }
    }
}

/// The provenance of a global descriptors table.
pub fn global_provenance(
    params: &GlobalParams,
    (frames_name, frames_hash): (&str, &str),
    traversals: TraversalCounts,
) -> Result<Provenance> {
    Ok(
        Provenance::new(Table::Descriptors, "global", descriptor_params(params))
            .with_input(frames_name, frames_hash)
            .with_traversals(traversals)
            .with_extra("channel", params.channel.name()),
    )
}

/// The global descriptor of every frame of a frames table.
pub fn global_descriptors(
    frames_table: &Input,
    out: &Path,
    params: &GlobalParams,
    progress: &Progress,
) -> Result<WrittenTable> {
    let hash = frames_table.hash()?;
    let reader = TableReader::open_with_batch_size(
        &frames_table.path,
        Table::Frames,
        StageId::Global.batch_rows(),
    )?;
    let fprov = reader.provenance_or_default();
    progress.start("global", reader.rows);
    let mut writer = TableWriter::create(out, Table::Descriptors)?;
    let mut stage = GlobalStage::new(params, reader.origin())?;
    drive(
        row_batches(reader, frames::from_batch),
        &mut stage,
        progress,
        |frames, rows| {
            writer.write(&descriptors::to_batch(&rows)?)?;
            progress.inc(frames.len() as u64);
            Ok(())
        },
    )?;
    progress.finish();
    let prov = global_provenance(params, (&frames_table.name, &hash), fprov.traversals)?;
    Ok(writer.finish(&prov)?)
}

/// The map of the global channel: every reference frame's descriptor, prepared for matching,
/// and the location catalogue (one location per reference frame, traversals in name order).
pub struct GlobalMap {
    describer: GlobalDescriber,
    references: References,
    pub catalog: LocationCatalog,
    /// (name, content identity) of each reference table.
    inputs: Vec<(String, String)>,
    /// The compact codes a query is shortlisted by, on a map larger than the shortlist.
    shortlist: Option<Shortlist>,
}

/// A query's exact similarities to the given locations, into the output (one per id).
type ExactSimilarities<'m> = dyn Fn(&[u32], &mut [f32]) -> Result<()> + 'm;

/// A large map's shortlist ([`larc_global::shortlist`]): every location's compact code, the
/// sample compared exactly for the normalisation, and how many candidates a query takes.
struct Shortlist {
    codes: CompactCodes,
    /// The regional channel's words, learned from the map ([`shortlist::RegionVocabulary`]).
    vocabulary: Option<shortlist::RegionVocabulary>,
    sample: Vec<u32>,
    candidates: usize,
}

enum References {
    ShiftHog(Vec<HogReference>),
    Thumbnail(Vec<Thumbnail>),
    Regional(Vec<RegionalDescriptor>),
}

impl GlobalMap {
    /// Reads the reference traversals' global descriptors (tables of one channel, made with
    /// `params`).
    pub fn open(tables_given: &[Input], params: &GlobalParams) -> Result<GlobalMap> {
        // The parameters first, as before any table is read.
        params.validate()?;
        let mut rows = Vec::new();
        let mut inputs = Vec::new();
        for input in tables_given {
            rows.extend(read_global(&input.path, params)?);
            inputs.push((input.name.clone(), input.hash()?));
        }
        let mut map = GlobalMap::from_descriptors(rows, params)?;
        map.inputs = inputs;
        Ok(map)
    }

    /// The map of reference descriptor rows already in memory (made with `params`, as
    /// [`GlobalDescriber::describe`] makes them): one location per frame, traversals in name
    /// order, each traversal's frames in order from 0.
    pub fn from_descriptors(rows: Vec<DescriptorRow>, params: &GlobalParams) -> Result<GlobalMap> {
        let describer = GlobalDescriber::new(params)?;
        let mut by_traversal: BTreeMap<String, Vec<DescriptorRow>> = BTreeMap::new();
        for r in rows {
            by_traversal.entry(r.traversal.clone()).or_default().push(r);
        }
        let mut spans = Vec::new();
        let mut descriptors = Vec::new();
        for (t, rows) in by_traversal {
            for (i, r) in rows.into_iter().enumerate() {
                if r.frame_index as usize != i {
                    return Err(Error::GlobalFrameOrder {
                        traversal: t,
                        found: r.frame_index,
                        expected: i as u32,
                    });
                }
                spans.push(LocationSpan {
                    traversal: t.clone(),
                    first_frame: r.frame_index,
                    last_frame: r.frame_index,
                    label: None,
                });
                descriptors.push(r.values);
            }
        }
        let shortlisted = params.shortlist.applies(descriptors.len());
        let mut codes = Vec::new();
        let mut vocabulary = None;
        let references = match (&describer.hog, params.channel) {
            (_, Channel::Regional) => {
                let refs: Vec<RegionalDescriptor> = descriptors
                    .into_iter()
                    .map(|v| RegionalDescriptor::from_values(&params.regional, v))
                    .collect::<Result<_, _>>()?;
                if shortlisted {
                    let sample = shortlist::sample_ids(refs.len(), shortlist::VOCABULARY_LOCATIONS);
                    let learn_from: Vec<&RegionalDescriptor> =
                        sample.iter().map(|&i| &refs[i as usize]).collect();
                    let words = shortlist::RegionVocabulary::learn(&learn_from)?;
                    codes = refs.par_iter().map(|d| words.code(d)).collect();
                    vocabulary = Some(words);
                }
                References::Regional(refs)
            }
            (Some(hog), _) => {
                let layout = params.shift_hog.layout()?;
                let prepared: Vec<(HogReference, Option<Vec<f32>>)> = descriptors
                    .into_par_iter()
                    .map(|cells| {
                        let d = larc_global::GlobalDescriptor::from_cells(layout, cells)?;
                        Ok((
                            hog.reference(&d)?,
                            shortlisted.then(|| shortlist::hog_code(&d)),
                        ))
                    })
                    .collect::<Result<_, larc_global::Error>>()?;
                let mut refs = Vec::with_capacity(prepared.len());
                for (r, code) in prepared {
                    refs.push(r);
                    codes.extend(code);
                }
                References::ShiftHog(refs)
            }
            (None, _) => References::Thumbnail(
                descriptors
                    .into_iter()
                    .map(|v| Thumbnail::from_values(&params.thumbnail, v))
                    .collect::<Result<_, _>>()?,
            ),
        };
        // The thumbnail baseline is compared exhaustively: its SAD is cheap and SeqSLAM needs
        // every difference.
        let shortlist = (shortlisted && !codes.is_empty()).then(|| -> Result<_> {
            let n = codes.len();
            Ok(Shortlist {
                codes: CompactCodes::new(codes)?,
                vocabulary,
                sample: shortlist::sample_ids(n, params.shortlist.sample as usize),
                candidates: params.shortlist.candidates as usize,
            })
        });
        Ok(GlobalMap {
            describer,
            references,
            catalog: LocationCatalog::new(spans),
            inputs: Vec::new(),
            shortlist: shortlist.transpose()?,
        })
    }

    /// The describer of the map's channel, for the frames to be scored against it.
    pub fn describer(&self) -> &GlobalDescriber {
        &self.describer
    }

    /// The similarities (higher = more alike) of one query descriptor to every location.
    pub fn similarities(&self, values: &[f32]) -> Result<Vec<f32>> {
        let params = &self.describer.params;
        match (&self.references, &self.describer.hog) {
            (References::ShiftHog(refs), Some(hog)) => {
                let layout = params.shift_hog.layout()?;
                let d = larc_global::GlobalDescriptor::from_cells(layout, values.to_vec())?;
                Ok(hog.score_query(&hog.query(&d)?, refs)?)
            }
            (References::Thumbnail(_), _) => {
                // A difference: its negation is a similarity.
                Ok(self.differences(values)?.into_iter().map(|d| -d).collect())
            }
            (References::Regional(refs), _) => {
                let q = RegionalDescriptor::from_values(&params.regional, values.to_vec())?
                    .query(&params.regional);
                let mut out = vec![0.0f32; refs.len()];
                q.similarities(refs, &mut out)?;
                Ok(out)
            }
            (References::ShiftHog(_), None) => Err(Error::HogMapWithoutDescriber),
        }
    }

    /// Whether the map compares a query with its shortlist (else with every location).
    pub fn shortlisted(&self) -> bool {
        self.shortlist.is_some()
    }

    /// A query's own candidates: the locations whose compact codes are most like its code;
    /// `None` on a map compared exhaustively.
    pub fn code_candidates(&self, values: &[f32]) -> Result<Option<Vec<u32>>> {
        let Some(sl) = &self.shortlist else {
            return Ok(None);
        };
        let params = &self.describer.params;
        let code = match &self.references {
            References::ShiftHog(_) => {
                let layout = params.shift_hog.layout()?;
                shortlist::hog_code(&larc_global::GlobalDescriptor::from_cells(
                    layout,
                    values.to_vec(),
                )?)
            }
            References::Regional(_) => {
                let d = RegionalDescriptor::from_values(&params.regional, values.to_vec())?;
                match &sl.vocabulary {
                    Some(words) => words.code(&d),
                    None => return Err(Error::ShortlistChannel),
                }
            }
            References::Thumbnail(_) => return Err(Error::ShortlistChannel),
        };
        Ok(Some(sl.codes.best(&code, sl.candidates)?))
    }

    /// A route's state for [`GlobalMap::route_candidates`]: the candidates of the frames before.
    pub fn route(&self) -> shortlist::RouteCandidates {
        shortlist::RouteCandidates::new(self.describer.params.shortlist.follow)
    }

    /// A query's candidates along its route (its own and those of the frames before it,
    /// [`shortlist::RouteCandidates`]), from its own ([`GlobalMap::code_candidates`]).
    pub fn route_candidates(
        &self,
        route: &mut shortlist::RouteCandidates,
        traversal: &str,
        frame: u32,
        own: Option<Vec<u32>>,
    ) -> Option<Vec<u32>> {
        own.map(|own| route.push(traversal, frame, own, self.catalog.len()))
    }

    /// One query descriptor's observations `(location, score)`: of every location
    /// (`candidates` is `None`), or of its candidates and the map's sample only (the others are
    /// unscored).
    fn observation(&self, values: &[f32], candidates: Option<&[u32]>) -> Result<Vec<(u32, f64)>> {
        let normalise = &self.describer.params.normalise;
        let (Some(sl), Some(candidates)) = (&self.shortlist, candidates) else {
            let sims = self.similarities(values)?;
            let obs = larc_global::normalised(&sims, normalise)?;
            return Ok(obs
                .into_iter()
                .enumerate()
                .map(|(j, s)| (j as u32, s))
                .collect());
        };
        let params = &self.describer.params;
        let exact: Box<ExactSimilarities<'_>> = match (&self.references, &self.describer.hog) {
            (References::ShiftHog(refs), Some(hog)) => {
                let layout = params.shift_hog.layout()?;
                let d = larc_global::GlobalDescriptor::from_cells(layout, values.to_vec())?;
                let q = hog.query(&d)?;
                Box::new(move |ids, out| Ok(hog.similarities_of(&q, refs, ids, out)?))
            }
            (References::Regional(refs), _) => {
                let d = RegionalDescriptor::from_values(&params.regional, values.to_vec())?;
                let q = d.query(&params.regional);
                Box::new(move |ids, out| Ok(q.similarities_of(refs, ids, out)?))
            }
            _ => return Err(Error::ShortlistChannel),
        };
        let compared = shortlist::compared_ids(candidates, &sl.sample);
        let ids: Vec<u32> = compared.iter().map(|(id, _)| *id).collect();
        let in_sample: Vec<bool> = compared.iter().map(|(_, s)| *s).collect();
        let mut sims = vec![0.0f32; ids.len()];
        exact(&ids, &mut sims)?;
        let obs = shortlist::normalise_shortlist(&sims, &in_sample, sl.codes.len(), normalise)?;
        Ok(ids.into_iter().zip(obs).collect())
    }

    /// The thumbnail differences (SAD, lower = more alike) of one query descriptor to every
    /// location: what SeqSLAM's sequence search takes. Fails for a map of another channel.
    pub fn differences(&self, values: &[f32]) -> Result<Vec<f32>> {
        let References::Thumbnail(refs) = &self.references else {
            return Err(Error::DifferencesNeedThumbnails);
        };
        let q = Thumbnail::from_values(&self.describer.params.thumbnail, values.to_vec())?;
        let mut out = vec![0.0f32; refs.len()];
        q.sad_row(refs, &mut out)?;
        Ok(out)
    }

    /// The scores rows of one query: its similarities normalised into observations (all
    /// positive, the best 1), ranked (score descending, location id ascending), loop-closure
    /// exclusion applied, the best `top_k` kept (0: all). On a shortlisted map only its route
    /// candidates (`route`, [`GlobalMap::route_candidates`]) and the sample are scored.
    pub fn score_rows(
        &self,
        route: &mut shortlist::RouteCandidates,
        traversal: &str,
        query: u32,
        values: &[f32],
        (exclude_recent, top_k): (u32, u32),
    ) -> Result<Vec<ScoreRow>> {
        let own = self.code_candidates(values)?;
        let candidates = self.route_candidates(route, traversal, query, own);
        self.score_rows_among(
            traversal,
            query,
            values,
            candidates.as_deref(),
            (exclude_recent, top_k),
        )
    }

    /// [`GlobalMap::score_rows`] with the query's candidates given (`None`: every location).
    pub fn score_rows_among(
        &self,
        traversal: &str,
        query: u32,
        values: &[f32],
        candidates: Option<&[u32]>,
        (exclude_recent, top_k): (u32, u32),
    ) -> Result<Vec<ScoreRow>> {
        let observation = self.observation(values, candidates)?;
        Ok(if exclude_recent > 0 {
            // Every location ranked first, so that dropping recent ones leaves the best K.
            let rows = ranked_rows(&self.catalog, traversal, query, observation, 0);
            larc_tfidf::exclude_recent(rows, &self.catalog, exclude_recent, top_k)
        } else {
            ranked_rows(&self.catalog, traversal, query, observation, top_k)
        })
    }
}

/// A query's scores rows from its observation `(location, score)`: ranked as every scores
/// table is (score descending, location id ascending), the best `top_k` kept (0: all).
pub fn ranked_rows(
    catalog: &LocationCatalog,
    traversal: &str,
    query: u32,
    observation: impl IntoIterator<Item = (u32, f64)>,
    top_k: u32,
) -> Vec<ScoreRow> {
    let mut scored: Vec<larc_tfidf::Scored> = observation
        .into_iter()
        .map(|(location, score)| larc_tfidf::Scored { location, score })
        .collect();
    scored.sort_by(|a, b| {
        b.score
            .total_cmp(&a.score)
            .then(a.location.cmp(&b.location))
    });
    if top_k > 0 {
        scored.truncate(top_k as usize);
    }
    larc_tfidf::score_rows(catalog, traversal, query, &scored)
}

/// The global descriptors of a table, checked to be of `params`' channel and descriptor length.
fn read_global(path: &Path, params: &GlobalParams) -> Result<Vec<DescriptorRow>> {
    let origin = path.display().to_string();
    let (prov, rows) = tables::read_rows(path, Table::Descriptors, descriptors::from_batch)?;
    check_global(&prov, params, &origin)?;
    Ok(rows)
}

/// Refuses a table that is not global descriptors of `params`' channel and descriptor.
fn check_global(prov: &Provenance, params: &GlobalParams, origin: &str) -> Result<()> {
    if prov.stage != "global" {
        return Err(Error::NotGlobalDescriptors {
            origin: origin.to_owned(),
            stage: prov.stage.clone(),
        });
    }
    let recorded: GlobalParams =
        serde_json::from_value(prov.params.clone()).map_err(|source| Error::NotGlobalParams {
            origin: origin.to_owned(),
            source,
        })?;
    if recorded.channel != params.channel
        || recorded.shift_hog != params.shift_hog
        || recorded.thumbnail != params.thumbnail
        || recorded.regional != params.regional
    {
        return Err(Error::OtherGlobalParams {
            origin: origin.to_owned(),
            recorded: serde_json::to_string(&recorded)?,
            given: serde_json::to_string(params)?,
        });
    }
    Ok(())
}

/// The name of the scores' normalisation, as the scores table records it (`larc.norm`).
fn norm_name(params: &GlobalParams) -> String {
    let method = match params.normalise.method {
        larc_global::Normalisation::ZExp => "z-exp",
        larc_global::Normalisation::Softmax => "softmax",
    };
    format!("{} {method}", params.channel.name())
}

/// The scores of one query traversal's global descriptors against the map: what the local
/// stage and a Ray shard (a range of the query table's read batches) both run, and the table's
/// provenance, which only the whole table's frame counts decide.
pub struct GlobalScoreJob {
    map: GlobalMap,
    queries: Input,
    queries_hash: String,
    declared: TraversalCounts,
    params: GlobalParams,
    exclude_recent: u32,
    top_k: u32,
}

impl GlobalScoreJob {
    /// Reads the map and checks the query table is global descriptors of `params`' channel.
    pub fn open(
        map_tables: &[Input],
        queries: &Input,
        params: &GlobalParams,
        (exclude_recent, top_k): (u32, u32),
    ) -> Result<GlobalScoreJob> {
        let map = GlobalMap::open(map_tables, params)?;
        let queries_hash = queries.hash()?;
        let reader =
            TableReader::open_with_batch_size(&queries.path, Table::Descriptors, READ_BATCH)?;
        let qprov = reader.provenance_or_default();
        check_global(&qprov, params, &reader.origin())?;
        Ok(GlobalScoreJob {
            map,
            queries: queries.clone(),
            queries_hash,
            declared: qprov.traversals,
            params: params.clone(),
            exclude_recent,
            top_k,
        })
    }

    /// The query table's read batches, all of them or a shard's range.
    pub fn batches(&self) -> Result<u64> {
        Ok(tables::peek(&self.queries.path)?
            .1
            .div_ceil(READ_BATCH as u64))
    }

    /// Scores the query rows of read batches `range`, in order, handing each query's rows to
    /// `sink`; the rows seen go to `order` when given (the whole table's frame check).
    pub fn score(
        &self,
        range: std::ops::Range<u64>,
        mut order: Option<&mut QueryOrder>,
        progress: &Progress,
        mut sink: impl FnMut(Vec<ScoreRow>) -> Result<()>,
    ) -> Result<u64> {
        let reader = TableReader::open_rows(
            &self.queries.path,
            Table::Descriptors,
            READ_BATCH,
            range.start * READ_BATCH as u64..range.end * READ_BATCH as u64,
        )?;
        let origin = reader.origin();
        let mut stage = GlobalScoreStage {
            job: self,
            origin: origin.clone(),
            route: self.map.route(),
        };
        // A shard that starts mid-table first pushes the frames before its start, so that its
        // first queries take the same route candidates as in one whole run.
        let first = range.start * READ_BATCH as u64;
        let follow = u64::from(self.params.shortlist.follow);
        if self.map.shortlisted() && first > 0 && follow > 0 {
            let before = TableReader::open_rows(
                &self.queries.path,
                Table::Descriptors,
                READ_BATCH,
                first.saturating_sub(follow)..first,
            )?;
            for batch in row_batches(before, descriptors::from_batch) {
                stage.candidates(&batch?)?;
            }
        }
        let mut done = 0u64;
        // Each batch's frame order is checked as it is read, before it is scored.
        let queries = row_batches(reader, descriptors::from_batch).map(|batch| {
            let rows = batch?;
            if let Some(order) = order.as_deref_mut() {
                order.push(&rows, &origin)?;
            }
            Ok(rows)
        });
        drive(queries, &mut stage, progress, |rows, scored| {
            for s in scored {
                sink(s)?;
            }
            progress.inc(rows.len() as u64);
            done += rows.len() as u64;
            Ok(())
        })?;
        Ok(done)
    }

    /// Checks the whole query table's frame order and counts its frames (what a merge of
    /// shards does, since each shard saw a part).
    pub fn count_queries(&self) -> Result<TraversalCounts> {
        let mut reader =
            TableReader::open_with_batch_size(&self.queries.path, Table::Descriptors, READ_BATCH)?;
        let origin = reader.origin();
        let mut order = QueryOrder::default();
        for batch in reader.by_ref() {
            order.push(&descriptors::from_batch(&batch?, &origin)?, &origin)?;
        }
        order.finish(&self.declared, &origin)
    }

    /// The scores table's provenance, for the frame counts the rows hold.
    pub fn provenance(&self, frames: TraversalCounts) -> Result<Provenance> {
        let mut prov = Provenance::new(
            Table::Scores,
            "global",
            serde_json::json!({"global": self.params, "exclude_recent": self.exclude_recent, "top_k": self.top_k}),
        );
        for (name, hash) in &self.map.inputs {
            prov = prov.with_input(name.clone(), hash.clone());
        }
        let references: Vec<&str> = {
            let mut v: Vec<&str> = self
                .map
                .catalog
                .spans()
                .iter()
                .map(|s| s.traversal.as_str())
                .collect();
            v.dedup();
            v
        };
        Ok(prov
            .with_traversals(frames)
            .with_extra("locations", self.map.catalog.to_json())
            .with_extra("norm", norm_name(&self.params))
            .with_extra("exclude_recent", self.exclude_recent.to_string())
            .with_extra("reference", serde_json::to_string(&references)?)
            .with_input(self.queries.name.clone(), self.queries_hash.clone()))
    }
}

/// The scores stage of a whole-image channel: each query descriptor of a batch scored against
/// the map (in parallel over the batch), one list of rows per query, in order. On a
/// shortlisted map the codes' candidates of the batch come first (in parallel), then each
/// query's route candidates (in order: they take the frames before), then the exact scores.
struct GlobalScoreStage<'j> {
    job: &'j GlobalScoreJob,
    /// The query table, for errors.
    origin: String,
    /// The candidates of the frames before, across batches.
    route: shortlist::RouteCandidates,
}

impl GlobalScoreStage<'_> {
    /// The error of a query's row, naming it (built only when there is an error).
    fn at<'a>(&'a self, r: &'a DescriptorRow) -> impl Fn(Error) -> Error + 'a {
        move |source| Error::QueryFrame {
            origin: self.origin.clone(),
            traversal: r.traversal.clone(),
            frame: r.frame_index,
            source: Box::new(source),
        }
    }

    /// Each query's candidates along its route, in order (`None` on an exhaustive map).
    fn candidates(&mut self, rows: &[DescriptorRow]) -> Result<Vec<Option<Vec<u32>>>> {
        let map = &self.job.map;
        if !map.shortlisted() {
            return Ok(vec![None; rows.len()]);
        }
        let own: Vec<Result<Option<Vec<u32>>>> = rows
            .par_iter()
            .map(|r| map.code_candidates(&r.values).map_err(self.at(r)))
            .collect();
        let mut out = Vec::with_capacity(rows.len());
        for (r, own) in rows.iter().zip(own) {
            out.push(map.route_candidates(&mut self.route, &r.traversal, r.frame_index, own?));
        }
        Ok(out)
    }
}

impl BatchStage for GlobalScoreStage<'_> {
    type In = Vec<DescriptorRow>;
    type Out = Vec<Vec<ScoreRow>>;
    fn process(&mut self, rows: &Vec<DescriptorRow>, _: &Progress) -> Result<Self::Out> {
        let candidates = self.candidates(rows)?;
        let job = self.job;
        // Collected whole, then in order: the error reported is the first query's, whatever
        // the thread count.
        let scored: Vec<Result<Vec<ScoreRow>>> = rows
            .par_iter()
            .zip(&candidates)
            .map(|(r, c)| {
                job.map
                    .score_rows_among(
                        &r.traversal,
                        r.frame_index,
                        &r.values,
                        c.as_deref(),
                        (job.exclude_recent, job.top_k),
                    )
                    .map_err(self.at(r))
            })
            .collect();
        scored.into_iter().collect()
    }
}

/// The frames of a query table, checked to come one row per frame, in order from 0.
#[derive(Default)]
pub struct QueryOrder {
    frames: TraversalCounts,
}

impl QueryOrder {
    pub fn push(&mut self, rows: &[DescriptorRow], origin: &str) -> Result<()> {
        for r in rows {
            let next = self.frames.entry(r.traversal.clone()).or_insert(0);
            if r.frame_index != *next {
                return Err(Error::QueryFrameOrder {
                    origin: origin.to_owned(),
                    traversal: r.traversal.clone(),
                    found: r.frame_index,
                    expected: *next,
                });
            }
            *next += 1;
        }
        Ok(())
    }

    /// The frames the rows held, never the count the metadata declares (which must agree).
    pub fn finish(mut self, declared: &TraversalCounts, origin: &str) -> Result<TraversalCounts> {
        let agrees = declared
            .iter()
            .all(|(t, &n)| self.frames.get(t).copied().unwrap_or(0) == n)
            && self.frames.keys().all(|t| declared.contains_key(t));
        if !declared.is_empty() && !agrees {
            return Err(Error::DeclaredFrames {
                origin: origin.to_owned(),
                declared: declared.clone(),
                found: self.frames,
            });
        }
        for (t, _) in declared.iter().filter(|(_, n)| **n == 0) {
            self.frames.insert(t.clone(), 0);
        }
        Ok(self.frames)
    }
}

/// Scores every query frame of a global descriptors table against the map.
pub fn global_scores(
    map_tables: &[Input],
    queries: &Input,
    out: &Path,
    params: &GlobalParams,
    (exclude_recent, top_k): (u32, u32),
    progress: &Progress,
) -> Result<WrittenTable> {
    let job = GlobalScoreJob::open(map_tables, queries, params, (exclude_recent, top_k))?;
    progress.start("scores", tables::peek(&queries.path)?.1);
    let mut writer = TableWriter::create(out, Table::Scores)?;
    let mut write = |rows: &[ScoreRow]| -> Result<()> {
        writer.write(&scores::to_batch(rows)?)?;
        Ok(())
    };
    let mut pending = Rebatch::new();
    let mut order = QueryOrder::default();
    job.score(0..job.batches()?, Some(&mut order), progress, |rows| {
        pending.push(rows, &mut write)
    })?;
    pending.finish(&mut write)?;
    progress.finish();
    let frames = order.finish(&job.declared, &queries.path.display().to_string())?;
    Ok(writer.finish(&job.provenance(frames)?)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A map of `n` shift-HOG frames with pseudo-random cell histograms (seeded).
    fn rows(n: u32, traversal: &str, seed: u64) -> Vec<DescriptorRow> {
        rows_of(&larc_global::ShiftHogParams::default(), n, traversal, seed)
    }

    /// [`rows`] of a shift-HOG layout.
    fn rows_of(
        params: &larc_global::ShiftHogParams,
        n: u32,
        traversal: &str,
        seed: u64,
    ) -> Vec<DescriptorRow> {
        let len = params.layout().unwrap().cells_len();
        let mut state = seed;
        let mut next = move || {
            // xorshift64*: deterministic values in [0, 1).
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            (state.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 40) as f32 / (1u64 << 24) as f32
        };
        (0..n)
            .map(|f| DescriptorRow {
                traversal: traversal.into(),
                frame_index: f,
                keypoint: 0,
                channel: "shift_hog".into(),
                values: (0..len).map(|_| next()).collect(),
                radius_px: 0.0,
                clipped: false,
                grey: true,
            })
            .collect()
    }

    /// With a shortlist, a query's rows are those of the locations it was compared with
    /// exactly (its candidates and the sample), ranked as the exhaustive rows rank them.
    #[test]
    fn a_shortlisted_query_scores_its_candidates_and_the_sample_in_the_exhaustive_order() {
        let exhaustive = GlobalParams::default();
        let shortlisted = GlobalParams {
            shortlist: larc_global::ShortlistParams {
                candidates: 8,
                sample: 16,
                follow: 0,
            },
            ..GlobalParams::default()
        };
        let map_rows = rows(60, "map", 7);
        let full = GlobalMap::from_descriptors(map_rows.clone(), &exhaustive).unwrap();
        let short = GlobalMap::from_descriptors(map_rows, &shortlisted).unwrap();
        assert!(full.shortlist.is_none() && short.shortlist.is_some());
        let (mut route_full, mut route_short) = (full.route(), short.route());
        for q in rows(5, "query", 99) {
            let all = full
                .score_rows(&mut route_full, "query", q.frame_index, &q.values, (0, 0))
                .unwrap();
            let some = short
                .score_rows(&mut route_short, "query", q.frame_index, &q.values, (0, 0))
                .unwrap();
            assert_eq!(all.len(), 60);
            // Eight candidates, each widened by one, and the sample.
            assert!(
                some.len() <= 3 * 8 + 16 && some.len() >= 16,
                "{}",
                some.len()
            );
            // The same order as the exhaustive ranking, restricted to the compared locations.
            let kept: Vec<u32> = some.iter().map(|r| r.location).collect();
            let order: Vec<u32> = all
                .iter()
                .map(|r| r.location)
                .filter(|l| kept.contains(l))
                .collect();
            assert_eq!(kept, order);
            assert_eq!(some[0].score, 1.0, "the best compared location scores 1");
        }
    }

    /// A shard of the query table that starts mid-table (a Ray task's range of read batches)
    /// first takes the frames before its start, and scores its queries as one whole run does.
    #[test]
    fn a_shard_that_starts_mid_table_scores_as_the_whole_table() {
        let params = GlobalParams {
            shift_hog: larc_global::ShiftHogParams {
                width_px: 48,
                height_px: 24,
                shift_x_blocks: 1,
                shift_y_blocks: 0,
                ..larc_global::ShiftHogParams::default()
            },
            shortlist: larc_global::ShortlistParams {
                candidates: 2,
                sample: 16,
                follow: 4,
            },
            ..GlobalParams::default()
        };
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, rows: Vec<DescriptorRow>| {
            let path = dir.path().join(name);
            let counts = TraversalCounts::from([(rows[0].traversal.clone(), rows.len() as u32)]);
            let mut w = TableWriter::create(&path, Table::Descriptors).unwrap();
            w.write(&descriptors::to_batch(&rows).unwrap()).unwrap();
            w.finish(&global_provenance(&params, ("frames", "0"), counts).unwrap())
                .unwrap();
            Input::given(&path)
        };
        let map = write("map.parquet", rows_of(&params.shift_hog, 60, "map", 7));
        let n = READ_BATCH as u32 + 8;
        let queries = write("queries.parquet", rows_of(&params.shift_hog, n, "query", 9));
        let job = GlobalScoreJob::open(&[map], &queries, &params, (0, 0)).unwrap();
        assert!(job.map.shortlisted());
        let score = |range| {
            let mut out = Vec::new();
            job.score(range, None, &Progress::hidden(), |rows| {
                out.push(rows);
                Ok(())
            })
            .unwrap();
            out
        };
        let whole = score(0..2);
        let shard = score(1..2);
        assert_eq!(whole.len(), n as usize);
        assert_eq!(shard[..], whole[READ_BATCH..]);
        // And the frames before mattered: the shard's first query, with its own candidates
        // alone, is compared with fewer locations.
        let first = &rows_of(&params.shift_hog, n, "query", 9)[READ_BATCH];
        let own = job.map.code_candidates(&first.values).unwrap().unwrap();
        let alone =
            job.map
                .route_candidates(&mut job.map.route(), "query", first.frame_index, Some(own));
        let alone = job
            .map
            .score_rows_among(
                "query",
                first.frame_index,
                &first.values,
                alone.as_deref(),
                (0, 0),
            )
            .unwrap();
        assert!(
            alone.len() < shard[0].len(),
            "{} vs {}",
            alone.len(),
            shard[0].len()
        );
    }
}
