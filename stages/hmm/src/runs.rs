//! Filter runs over query traversals: the `route` run and the `multistart` runs (thesis
//! Fig. 4.8), written as `posteriors` rows.

use std::collections::VecDeque;
use std::ops::Range;

use larc_schemas::TraversalCounts;
use larc_schemas::location_index::LocationCatalog;
use larc_schemas::posteriors::{PosteriorRow, RunKind};
use larc_schemas::scores::ScoreRow;
use rayon::prelude::*;

use crate::filter::ForwardFilter;
use crate::params::{FULL_POSTERIOR_MAX_LOCATIONS, FULL_POSTERIOR_MAX_VALUES, Params};
use crate::summary::{Summary, summarize};
use crate::{Error, Result};

/// The observations of one query traversal, one per frame in time order: the sparse score
/// vector of each query frame over the locations (a frame without score rows observes
/// nothing).
#[derive(Clone, Debug, PartialEq)]
pub struct QuerySequence {
    /// The query traversal.
    pub traversal: String,
    offsets: Vec<usize>,
    entries: Vec<(u32, f64)>,
}

impl QuerySequence {
    /// A sequence from one observation per frame.
    pub fn new(traversal: impl Into<String>, frames: &[Vec<(u32, f64)>]) -> QuerySequence {
        let mut offsets = Vec::with_capacity(frames.len() + 1);
        let mut entries = Vec::with_capacity(frames.iter().map(Vec::len).sum());
        offsets.push(0);
        for f in frames {
            entries.extend_from_slice(f);
            offsets.push(entries.len());
        }
        QuerySequence {
            traversal: traversal.into(),
            offsets,
            entries,
        }
    }

    /// Number of query frames.
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// Whether the traversal has no frames.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The observation of frame `t`: `(location, score)` pairs by location id.
    pub fn frame(&self, t: usize) -> &[(u32, f64)] {
        match (self.offsets.get(t), self.offsets.get(t + 1)) {
            (Some(&a), Some(&b)) => &self.entries[a..b],
            _ => &[],
        }
    }

    /// The first `len` frames (all of them when the sequence is shorter).
    pub fn prefix(&self, len: usize) -> QuerySequence {
        let len = len.min(self.len());
        let end = self.offsets[len];
        QuerySequence {
            traversal: self.traversal.clone(),
            offsets: self.offsets[..=len].to_vec(),
            entries: self.entries[..end].to_vec(),
        }
    }

    /// Non-zero entries over all frames.
    pub fn nnz(&self) -> usize {
        self.entries.len()
    }
}

/// Groups score rows into one observation sequence per query traversal of `queries` (in the
/// map's order, i.e. sorted by name), checking every row against the catalogue and counts.
/// The same as a [`SequencesBuilder`] fed all the rows at once.
pub fn sequences(
    scores: &[ScoreRow],
    catalog: &LocationCatalog,
    queries: &TraversalCounts,
) -> Result<Vec<QuerySequence>> {
    let mut builder = SequencesBuilder::new(catalog, queries);
    builder.add(scores)?;
    builder.finish()
}

/// Builds the observation sequences of [`sequences`] from score rows given in pieces (a scores
/// table read batch by batch), keeping only `(location, score)` per row; the result is the
/// same however the rows are split.
pub struct SequencesBuilder<'a> {
    catalog: &'a LocationCatalog,
    names: Vec<String>,
    frames: Vec<Vec<Vec<(u32, f64)>>>,
}

impl<'a> SequencesBuilder<'a> {
    /// Starts the sequences of the query traversals `queries` (name → frame count).
    pub fn new(catalog: &'a LocationCatalog, queries: &TraversalCounts) -> SequencesBuilder<'a> {
        SequencesBuilder {
            catalog,
            names: queries.keys().cloned().collect(),
            frames: queries
                .values()
                .map(|&count| vec![Vec::new(); count as usize])
                .collect(),
        }
    }

    /// Checks and adds some more score rows.
    pub fn add(&mut self, scores: &[ScoreRow]) -> Result<()> {
        let catalog = self.catalog;
        for r in scores {
            let Ok(k) = self.names.binary_search(&r.query_traversal) else {
                return Err(Error::UnknownQueryTraversal {
                    traversal: r.query_traversal.clone(),
                    known: self.names.join(", "),
                });
            };
            let count = self.frames[k].len();
            let Some(frame) = self.frames[k].get_mut(r.query as usize) else {
                return Err(Error::BadScore {
                    query_traversal: r.query_traversal.clone(),
                    query: r.query,
                    location: r.location,
                    problem: format!(
                        "query frame {} is beyond the traversal's {count} frames",
                        r.query
                    ),
                });
            };
            check_row(catalog, r)?;
            frame.push((r.location, r.score));
        }
        Ok(())
    }

    /// The sequences, every frame's observation by location id.
    pub fn finish(self) -> Result<Vec<QuerySequence>> {
        let mut out = Vec::with_capacity(self.names.len());
        for (name, mut fs) in self.names.into_iter().zip(self.frames) {
            for (q, f) in fs.iter_mut().enumerate() {
                finish_frame(&name, q as u32, f)?;
            }
            out.push(QuerySequence::new(name, &fs));
        }
        Ok(out)
    }
}

/// Checks one score row against the catalogue: the location exists, is the traversal and
/// first frame the row names, and the score is finite and non-negative.
fn check_row(catalog: &LocationCatalog, r: &ScoreRow) -> Result<()> {
    let bad = |problem: String| Error::BadScore {
        query_traversal: r.query_traversal.clone(),
        query: r.query,
        location: r.location,
        problem,
    };
    let Some(span) = catalog.get(r.location) else {
        return Err(bad(format!(
            "location {} is not in the catalogue of {} locations",
            r.location,
            catalog.len()
        )));
    };
    // The same check as the metrics': traversal and first frame must be the catalogue's.
    if span.traversal != r.location_traversal || span.first_frame != r.location_frame {
        return Err(bad(format!(
            "location {} is `{}` frame {} here but `{}` frame {} in the catalogue: scores and catalogue come from different indexes",
            r.location, r.location_traversal, r.location_frame, span.traversal, span.first_frame
        )));
    }
    if !(r.score.is_finite() && r.score >= 0.0) {
        return Err(bad(format!(
            "score {} is not a finite, non-negative number",
            r.score
        )));
    }
    Ok(())
}

/// Sorts one frame's observation by location and refuses a location scored twice.
fn finish_frame(traversal: &str, query: u32, frame: &mut [(u32, f64)]) -> Result<()> {
    frame.sort_by_key(|&(l, _)| l);
    if let Some(w) = frame.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(Error::BadScore {
            query_traversal: traversal.to_owned(),
            query,
            location: w[0].0,
            problem: "two score rows for the same (query, location)".to_owned(),
        });
    }
    Ok(())
}

/// Score rows as a scores table lists them (query traversals in name order, each one's frames
/// in order, as `larc score` writes them) grouped into one observation per query frame without
/// holding more than one frame: [`FrameObservations::add`] hands every completed frame, in
/// order and including frames without rows (empty observations), to a callback. Rows are
/// checked as [`SequencesBuilder`] checks them; a row that goes back to an earlier frame is an
/// error naming both.
pub struct FrameObservations<'a> {
    catalog: &'a LocationCatalog,
    names: Vec<String>,
    counts: Vec<u32>,
    /// The frame being collected: (traversal index, frame).
    at: (usize, u32),
    frame: Vec<(u32, f64)>,
}

impl<'a> FrameObservations<'a> {
    /// Frames of the query traversals `queries` (name → frame count).
    pub fn new(catalog: &'a LocationCatalog, queries: &TraversalCounts) -> FrameObservations<'a> {
        FrameObservations {
            catalog,
            names: queries.keys().cloned().collect(),
            counts: queries.values().copied().collect(),
            at: (0, 0),
            frame: Vec::new(),
        }
    }

    /// Adds rows; `emit(traversal, frame, observation)` gets every frame completed by them.
    pub fn add<E: From<Error>>(
        &mut self,
        rows: &[ScoreRow],
        emit: &mut impl FnMut(&str, u32, &[(u32, f64)]) -> std::result::Result<(), E>,
    ) -> std::result::Result<(), E> {
        for r in rows {
            let Ok(k) = self.names.binary_search(&r.query_traversal) else {
                return Err(Error::UnknownQueryTraversal {
                    traversal: r.query_traversal.clone(),
                    known: self.names.join(", "),
                }
                .into());
            };
            if r.query >= self.counts[k] {
                return Err(Error::BadScore {
                    query_traversal: r.query_traversal.clone(),
                    query: r.query,
                    location: r.location,
                    problem: format!(
                        "query frame {} is beyond the traversal's {} frames",
                        r.query, self.counts[k]
                    ),
                }
                .into());
            }
            if (k, r.query) < self.at {
                return Err(Error::BadScore {
                    query_traversal: r.query_traversal.clone(),
                    query: r.query,
                    location: r.location,
                    problem: format!(
                        "the row comes after rows of `{}` frame {}: scores must be grouped by query traversal (in name order) and frame, as `larc score` writes them",
                        self.names[self.at.0], self.at.1
                    ),
                }
                .into());
            }
            check_row(self.catalog, r)?;
            self.advance_to((k, r.query), emit)?;
            self.frame.push((r.location, r.score));
        }
        Ok(())
    }

    /// Hands on the rest: the frame being collected and every frame after it.
    pub fn finish<E: From<Error>>(
        mut self,
        emit: &mut impl FnMut(&str, u32, &[(u32, f64)]) -> std::result::Result<(), E>,
    ) -> std::result::Result<(), E> {
        self.advance_to((self.names.len(), 0), emit)
    }

    /// Emits the frame being collected and the empty frames before `to`.
    fn advance_to<E: From<Error>>(
        &mut self,
        to: (usize, u32),
        emit: &mut impl FnMut(&str, u32, &[(u32, f64)]) -> std::result::Result<(), E>,
    ) -> std::result::Result<(), E> {
        while self.at < to {
            let (k, q) = self.at;
            if q < self.counts[k] {
                finish_frame(&self.names[k], q, &mut self.frame)?;
                emit(&self.names[k], q, &self.frame)?;
                self.frame.clear();
            }
            self.at = if q + 1 < self.counts[k] {
                (k, q + 1)
            } else {
                (k + 1, 0)
            };
            if self.at.0 >= self.names.len() {
                self.at = (self.names.len(), 0);
                break;
            }
        }
        Ok(())
    }
}

/// Runs the filter over every query traversal of `queries`: the `route` run (all frames from
/// the first) and the `multistart` runs (`steps` frames from every frame; runs starting less
/// than `steps` frames before the end stop at the last frame), as `params` asks.
///
/// Rows come per traversal (sorted by name): the route run by step, then the multistart runs by
/// start and step. Multistart runs are parallel over starts; the output is the same for any
/// number of threads.
pub fn filter(
    scores: &[ScoreRow],
    catalog: &LocationCatalog,
    queries: &TraversalCounts,
    params: &Params,
) -> Result<Vec<PosteriorRow>> {
    params.validate()?;
    let seqs = sequences(scores, catalog, queries)?;
    filter_sequences(&seqs, catalog, params)
}

/// [`filter`] on sequences already grouped by [`sequences`].
pub fn filter_sequences(
    seqs: &[QuerySequence],
    catalog: &LocationCatalog,
    params: &Params,
) -> Result<Vec<PosteriorRow>> {
    let mut out = Vec::new();
    filter_sequences_with(seqs, catalog, params, |rows| {
        out.extend(rows);
        Ok::<(), Error>(())
    })?;
    Ok(out)
}

/// Multistart runs computed (in parallel) and handed on together, so that memory holds the
/// rows of this many starts at most, not those of every start of a traversal.
pub const MULTISTART_CHUNK: usize = 4096;

/// Observation entries (location, score) that [`MultistartRuns`] keeps for the runs it has not
/// done yet, at most (48 MB): with dense scores on a large map, fewer starts are run together
/// rather than more frames held.
pub const MULTISTART_WINDOW_ENTRIES: usize = 1 << 22;

/// [`filter_sequences`] handing the rows to `sink` in pieces, in the same order (per traversal:
/// its route run, then its multistart runs [`MULTISTART_CHUNK`] starts at a time), so that a
/// long traversal's rows need not be in memory at once.
pub fn filter_sequences_with<E: From<Error>>(
    seqs: &[QuerySequence],
    catalog: &LocationCatalog,
    params: &Params,
    mut sink: impl FnMut(Vec<PosteriorRow>) -> std::result::Result<(), E>,
) -> std::result::Result<(), E> {
    let proto = ForwardFilter::new(catalog, params)?;
    if params.full_posterior {
        let counts: Vec<usize> = seqs.iter().map(QuerySequence::len).collect();
        check_full_posterior(&counts, catalog.len(), params)?;
    }
    for seq in seqs {
        if params.route {
            let mut run = RouteRun::new(&proto, &seq.traversal, catalog, params);
            let rows = (0..seq.len())
                .map(|t| run.step(seq.frame(t)))
                .collect::<Result<Vec<_>>>()?;
            if !rows.is_empty() {
                sink(rows)?;
            }
        }
        if params.multistart {
            let mut runs = MultistartRuns::new(&proto, &seq.traversal, seq.len(), catalog, params);
            for t in 0..seq.len() {
                let rows = runs.push(seq.frame(t).to_vec())?;
                if !rows.is_empty() {
                    sink(rows)?;
                }
            }
            let rows = runs.finish()?;
            if !rows.is_empty() {
                sink(rows)?;
            }
        }
    }
    Ok(())
}

/// The `route` run of one query traversal (every frame from the first), fed one frame's
/// observation at a time: one filter, O(N) memory however long the traversal.
pub struct RouteRun<'a> {
    filter: ForwardFilter,
    traversal: String,
    t: usize,
    catalog: &'a LocationCatalog,
    params: &'a Params,
}

impl<'a> RouteRun<'a> {
    /// Starts the run from `proto`'s uniform belief.
    pub fn new(
        proto: &ForwardFilter,
        traversal: &str,
        catalog: &'a LocationCatalog,
        params: &'a Params,
    ) -> RouteRun<'a> {
        let mut filter = proto.clone();
        filter.reset();
        RouteRun {
            filter,
            traversal: traversal.to_owned(),
            t: 0,
            catalog,
            params,
        }
    }

    /// One step with the next frame's observation; its `posteriors` row.
    pub fn step(&mut self, observation: &[(u32, f64)]) -> Result<PosteriorRow> {
        let t = self.t;
        self.filter
            .step(observation)
            .map_err(|e| in_frame(e, &self.traversal, t))?;
        self.t += 1;
        Ok(row(
            &self.traversal,
            RunKind::Route,
            0,
            t,
            t,
            &self.filter,
            self.catalog,
            self.params,
        ))
    }
}

/// The `multistart` runs of one query traversal of `len` frames (R = `steps` frames from every
/// frame; runs that start less than R frames before the end stop at the last frame), fed one
/// frame's observation at a time. It keeps the observations of the runs not yet done (at least
/// R frames, at most [`MULTISTART_CHUNK`] starts or [`MULTISTART_WINDOW_ENTRIES`] entries) and
/// runs the starts it can in parallel; rows come by start and step, the same for any thread
/// count and however the frames arrive.
pub struct MultistartRuns<'a> {
    proto: ForwardFilter,
    traversal: String,
    len: usize,
    steps: usize,
    /// Observations of frames `first..first + window.len()`.
    window: VecDeque<Vec<(u32, f64)>>,
    /// The first start not yet run.
    first: usize,
    entries: usize,
    /// When to run what is ready: [`MULTISTART_CHUNK`] starts, [`MULTISTART_WINDOW_ENTRIES`].
    max_starts: usize,
    max_entries: usize,
    catalog: &'a LocationCatalog,
    params: &'a Params,
}

impl<'a> MultistartRuns<'a> {
    /// The runs over a traversal of `len` frames.
    pub fn new(
        proto: &ForwardFilter,
        traversal: &str,
        len: usize,
        catalog: &'a LocationCatalog,
        params: &'a Params,
    ) -> MultistartRuns<'a> {
        MultistartRuns {
            proto: proto.clone(),
            traversal: traversal.to_owned(),
            len,
            steps: (params.steps as usize).max(1),
            window: VecDeque::new(),
            first: 0,
            entries: 0,
            max_starts: MULTISTART_CHUNK,
            max_entries: MULTISTART_WINDOW_ENTRIES,
            catalog,
            params,
        }
    }

    /// Other limits than [`MULTISTART_CHUNK`] and [`MULTISTART_WINDOW_ENTRIES`] (the rows do
    /// not depend on them; tests use tiny ones).
    pub fn with_limits(mut self, max_starts: usize, max_entries: usize) -> Self {
        self.max_starts = max_starts.max(1);
        self.max_entries = max_entries;
        self
    }

    /// Adds the next frame's observation; the rows of the runs it completes, if it is time to
    /// run them.
    pub fn push(&mut self, observation: Vec<(u32, f64)>) -> Result<Vec<PosteriorRow>> {
        self.entries += observation.len();
        self.window.push_back(observation);
        let received = self.first + self.window.len();
        // Starts whose R frames have all arrived.
        let ready = (received + 1).saturating_sub(self.steps).max(self.first);
        let full = ready - self.first >= self.max_starts
            || (self.entries > self.max_entries && ready > self.first);
        if full || received >= self.len {
            return self.run_until(if received >= self.len {
                received
            } else {
                ready
            });
        }
        Ok(Vec::new())
    }

    /// The rows of every run not yet done.
    pub fn finish(mut self) -> Result<Vec<PosteriorRow>> {
        let received = self.first + self.window.len();
        self.run_until(received)
    }

    /// Runs starts `first..end` (in parallel) and drops the frames no later start needs.
    fn run_until(&mut self, end: usize) -> Result<Vec<PosteriorRow>> {
        if end <= self.first {
            return Ok(Vec::new());
        }
        let first = self.first;
        let frames = self.window.make_contiguous();
        let (proto, traversal, steps) = (&self.proto, self.traversal.as_str(), self.steps);
        let (catalog, params) = (self.catalog, self.params);
        let runs: Vec<Vec<PosteriorRow>> = (first..end)
            .into_par_iter()
            .map_init(
                || proto.clone(),
                |f, start| {
                    f.reset();
                    let stop = (start + steps).min(first + frames.len());
                    let mut rows = Vec::with_capacity(stop - start);
                    for t in start..stop {
                        f.step(&frames[t - first])
                            .map_err(|e| in_frame(e, traversal, t))?;
                        rows.push(row(
                            traversal,
                            RunKind::Multistart,
                            start,
                            t - start,
                            t,
                            f,
                            catalog,
                            params,
                        ));
                    }
                    Ok(rows)
                },
            )
            .collect::<Result<_>>()?;
        for _ in first..end.min(first + self.window.len()) {
            if let Some(f) = self.window.pop_front() {
                self.entries -= f.len();
            }
        }
        self.first = end;
        Ok(runs.into_iter().flatten().collect())
    }
}

/// The summary of the filter's current belief with `params`' top K and peak window.
pub fn summary(f: &ForwardFilter, params: &Params) -> Summary {
    summarize(
        f.posterior(),
        f.routes(),
        params.top_k as usize,
        params.peak_window,
    )
}

#[allow(clippy::too_many_arguments)]
fn row(
    traversal: &str,
    run: RunKind,
    start: usize,
    step0: usize,
    t: usize,
    f: &ForwardFilter,
    catalog: &LocationCatalog,
    params: &Params,
) -> PosteriorRow {
    let at = RowPlace {
        traversal,
        run,
        start,
        step0,
        query: t,
    };
    posterior_row(&at, f.posterior(), f.routes(), catalog, params)
}

/// Where a `posteriors` row belongs: its run, the run's start, the step (0-based) and the
/// query frame observed.
pub struct RowPlace<'a> {
    pub traversal: &'a str,
    pub run: RunKind,
    pub start: usize,
    pub step0: usize,
    pub query: usize,
}

/// The `posteriors` row of a belief over the locations of `catalog` (summing to 1), with
/// `params`' top K, peak window and full posterior: what every writer of posteriors (the HMM's
/// runs, and other sequence matchers with a distribution of their own) writes.
pub fn posterior_row(
    at: &RowPlace<'_>,
    belief: &[f64],
    routes: &[Range<usize>],
    catalog: &LocationCatalog,
    params: &Params,
) -> PosteriorRow {
    let s = summarize(belief, routes, params.top_k as usize, params.peak_window);
    let (traversal, run, start, step0, t) = (at.traversal, at.run, at.start, at.step0, at.query);
    let span = catalog.get(s.argmax);
    PosteriorRow {
        query_traversal: traversal.to_owned(),
        run,
        start: start as u32,
        step: step0 as u32 + 1,
        query: t as u32,
        argmax: s.argmax,
        argmax_traversal: span.map(|s| s.traversal.clone()).unwrap_or_default(),
        argmax_frame: span.map_or(0, |s| s.first_frame),
        probability: s.probability,
        entropy: s.entropy,
        peak_entropy: s.peak_entropy,
        top_locations: s.top.iter().map(|&(l, _)| l).collect(),
        top_probabilities: s.top.iter().map(|&(_, p)| p).collect(),
        posterior: params
            .full_posterior
            .then(|| belief.iter().map(|&p| p as f32).collect()),
    }
}

fn in_frame(e: Error, traversal: &str, t: usize) -> Error {
    match e {
        Error::BadObservation { location, problem } => Error::BadScore {
            query_traversal: traversal.to_owned(),
            query: t as u32,
            location,
            problem,
        },
        other => other,
    }
}

/// Refuses full posteriors that would not fit: `lens` are the query traversals' frame counts.
pub fn check_full_posterior(lens: &[usize], n: usize, params: &Params) -> Result<()> {
    let mut rows = 0usize;
    for &t in lens {
        if params.route {
            rows = rows.saturating_add(t);
        }
        if params.multistart {
            let r = params.steps as usize;
            // Σ_start min(R, t − start): R per start but the last R − 1.
            let runs = if t >= r {
                (t - r + 1).saturating_mul(r) + r * (r - 1) / 2
            } else {
                t * (t + 1) / 2
            };
            rows = rows.saturating_add(runs);
        }
    }
    let values = rows.saturating_mul(n);
    if n > FULL_POSTERIOR_MAX_LOCATIONS || values > FULL_POSTERIOR_MAX_VALUES {
        return Err(Error::FullPosteriorTooLarge {
            locations: n,
            rows,
            values,
        });
    }
    Ok(())
}
