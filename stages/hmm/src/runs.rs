//! Filter runs over query traversals: the `route` run and the `multistart` runs (thesis
//! Fig. 4.8), written as `posteriors` rows.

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
            if span.traversal != r.location_traversal {
                return Err(bad(format!(
                    "the row says location {} is in `{}`, the catalogue says `{}`: scores and catalogue do not belong together",
                    r.location, r.location_traversal, span.traversal
                )));
            }
            if !(r.score.is_finite() && r.score >= 0.0) {
                return Err(bad(format!(
                    "score {} is not a finite, non-negative number",
                    r.score
                )));
            }
            frame.push((r.location, r.score));
        }
        Ok(())
    }

    /// The sequences, every frame's observation by location id.
    pub fn finish(self) -> Result<Vec<QuerySequence>> {
        let mut out = Vec::with_capacity(self.names.len());
        for (name, mut fs) in self.names.into_iter().zip(self.frames) {
            for (q, f) in fs.iter_mut().enumerate() {
                f.sort_by_key(|&(l, _)| l);
                if let Some(w) = f.windows(2).find(|w| w[0].0 == w[1].0) {
                    return Err(Error::BadScore {
                        query_traversal: name.clone(),
                        query: q as u32,
                        location: w[0].0,
                        problem: "two score rows for the same (query, location)".to_owned(),
                    });
                }
            }
            out.push(QuerySequence::new(name, &fs));
        }
        Ok(out)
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
        check_full_posterior(seqs, catalog.len(), params)?;
    }
    let route_rows: Vec<Vec<PosteriorRow>> = if params.route {
        seqs.par_iter()
            .map(|seq| {
                let mut f = proto.clone();
                let mut rows = Vec::with_capacity(seq.len());
                for t in 0..seq.len() {
                    f.step(seq.frame(t)).map_err(|e| in_frame(e, seq, t))?;
                    rows.push(row(seq, RunKind::Route, 0, t, t, &f, catalog, params));
                }
                Ok(rows)
            })
            .collect::<Result<_>>()?
    } else {
        vec![Vec::new(); seqs.len()]
    };
    for (seq, route) in seqs.iter().zip(route_rows) {
        if !route.is_empty() {
            sink(route)?;
        }
        if params.multistart {
            let steps = params.steps as usize;
            for first in (0..seq.len()).step_by(MULTISTART_CHUNK) {
                let last = (first + MULTISTART_CHUNK).min(seq.len());
                let runs: Vec<Vec<PosteriorRow>> = (first..last)
                    .into_par_iter()
                    .map_init(
                        || proto.clone(),
                        |f, start| {
                            f.reset();
                            let end = (start + steps).min(seq.len());
                            let mut rows = Vec::with_capacity(end - start);
                            for t in start..end {
                                f.step(seq.frame(t)).map_err(|e| in_frame(e, seq, t))?;
                                rows.push(row(
                                    seq,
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
                sink(runs.into_iter().flatten().collect())?;
            }
        }
    }
    Ok(())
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
    seq: &QuerySequence,
    run: RunKind,
    start: usize,
    step0: usize,
    t: usize,
    f: &ForwardFilter,
    catalog: &LocationCatalog,
    params: &Params,
) -> PosteriorRow {
    let s = summary(f, params);
    let span = catalog.get(s.argmax);
    PosteriorRow {
        query_traversal: seq.traversal.clone(),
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
            .then(|| f.posterior().iter().map(|&p| p as f32).collect()),
    }
}

fn in_frame(e: Error, seq: &QuerySequence, t: usize) -> Error {
    match e {
        Error::BadObservation { location, problem } => Error::BadScore {
            query_traversal: seq.traversal.clone(),
            query: t as u32,
            location,
            problem,
        },
        other => other,
    }
}

fn check_full_posterior(seqs: &[QuerySequence], n: usize, params: &Params) -> Result<()> {
    let mut rows = 0usize;
    for s in seqs {
        let t = s.len();
        if params.route {
            rows += t;
        }
        if params.multistart {
            let r = params.steps as usize;
            rows += (0..t).map(|start| r.min(t - start)).sum::<usize>();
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
