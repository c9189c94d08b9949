//! LA-RC route metrics (thesis chapter 4): how well filtered beliefs localise along a route.
//!
//! Inputs are `posteriors` rows (the `route` run over a whole query traversal and the
//! `multistart` runs of R steps from every query position, thesis Fig. 4.8), optionally the
//! `scores` rows they were filtered from (for single-image LA-R next to LA-RC), the location
//! catalogue, the query frame counts, and the ground truth resolved against the map
//! ([`TruthTable`]): each query traversal was recorded along one reference traversal (its
//! *setting*), and each query frame has its true locations (frame alignment: the locations of
//! that reference whose frames come within ±`tolerance` of the frame).
//!
//! Definitions (every number carries its numerator and denominator):
//!
//! - **Recall@1 of the filtered estimate** (`route_recall_at_1`): over all frames of a query
//!   traversal, the share whose route-run argmax matches. A frame with no matching location
//!   anywhere (e.g. beyond the reference's end) counts as a miss and is reported in
//!   `queries_without_match`.
//! - **LA-R Recall@1** (`lar_recall_at_1`): the same for the single best-scoring location of
//!   each frame (ties: lowest location id, as the scores' `rank`); a frame without scores
//!   misses.
//! - **Per multistart step s** (runs that reached step s, i.e. started at least s − 1 frames
//!   before the end): `accuracy` (argmax matches the frame observed at that step), `miss
//!   fraction` (argmax outside the query's own setting, thesis Fig. 4.12), and the positional
//!   entropy distribution over the runs (thesis Fig. 4.9): mean, sample standard deviation,
//!   quartiles by linear interpolation, Tukey whiskers (the most extreme values within 1.5 IQR
//!   of the box) and the outliers beyond them.
//! - **Maxima map** ([`maxima_map`], Fig. 4.8): the argmax of every run at every step.
//!
//! Metric rows ([`to_metric_rows`]) are named `route_recall_at_1`, `lar_recall_at_1`,
//! `route_miss_fraction`, `route_mean_entropy`, `queries_without_match`, and per step
//! (`step` set) `multistart_accuracy`, `multistart_miss_fraction`,
//! `multistart_entropy_{mean,std,median,q1,q3,whisker_low,whisker_high}` and
//! `multistart_peak_entropy_mean`. Rows of one query traversal carry `query_traversal` and
//! `reference`; rows pooled over all query traversals carry `group = "all"`.

use std::collections::BTreeMap;

use larc_schemas::TraversalCounts;
use larc_schemas::location_index::LocationCatalog;
use larc_schemas::metrics::MetricRow;
use larc_schemas::posteriors::{PosteriorRow, RunKind};
use larc_schemas::scores::ScoreRow;
use serde::{Deserialize, Serialize};

use crate::truth::TruthTable;

/// `Result` with the route metrics' [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can be wrong with the inputs of the route metrics.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A query traversal has no setting in the ground truth.
    #[error(
        "query traversal `{traversal}` has no reference traversal in the ground truth (known: {known}); say which reference it was recorded along"
    )]
    NoSetting { traversal: String, known: String },
    /// A query traversal of the posteriors or scores has no frame count.
    #[error("query traversal `{traversal}` is not among the query frame counts ({known})")]
    UnknownQueries { traversal: String, known: String },
    /// A posteriors row does not fit the catalogue, the counts or the other rows.
    #[error("posteriors row ({run} run of `{traversal}`, start {start}, step {step}): {problem}")]
    BadPosterior {
        traversal: String,
        run: &'static str,
        start: u32,
        step: u32,
        problem: String,
    },
    /// A scores row does not fit the catalogue or the counts.
    #[error("scores row (`{traversal}` query {query}, location {location}): {problem}")]
    BadScore {
        traversal: String,
        query: u32,
        location: u32,
        problem: String,
    },
}

/// Distribution of values over the runs of one step (a Fig. 4.9 box).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BoxStats {
    pub count: u64,
    pub mean: f64,
    /// Sample standard deviation (n − 1; 0 for fewer than two values).
    pub std: f64,
    pub min: f64,
    /// 25th percentile (linear interpolation between order statistics).
    pub q1: f64,
    pub median: f64,
    /// 75th percentile.
    pub q3: f64,
    pub max: f64,
    /// Smallest value at or above q1 − 1.5 IQR.
    pub whisker_low: f64,
    /// Largest value at or below q3 + 1.5 IQR.
    pub whisker_high: f64,
    /// Values beyond the whiskers, ascending.
    pub outliers: Vec<f64>,
}

impl BoxStats {
    /// The statistics of `values` (NaN-free; empty gives all zeros).
    pub fn of(values: &[f64]) -> BoxStats {
        if values.is_empty() {
            return BoxStats::default();
        }
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let mean = v.iter().sum::<f64>() / n as f64;
        let std = if n > 1 {
            (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        let quantile = |p: f64| {
            let h = p * (n - 1) as f64;
            let lo = h.floor() as usize;
            let hi = (lo + 1).min(n - 1);
            v[lo] + (h - lo as f64) * (v[hi] - v[lo])
        };
        let (q1, median, q3) = (quantile(0.25), quantile(0.5), quantile(0.75));
        let iqr = q3 - q1;
        let (fence_lo, fence_hi) = (q1 - 1.5 * iqr, q3 + 1.5 * iqr);
        let whisker_low = v.iter().copied().find(|&x| x >= fence_lo).unwrap_or(v[0]);
        let whisker_high = v
            .iter()
            .rev()
            .copied()
            .find(|&x| x <= fence_hi)
            .unwrap_or(v[n - 1]);
        let outliers = v
            .iter()
            .copied()
            .filter(|&x| x < whisker_low || x > whisker_high)
            .collect();
        BoxStats {
            count: n as u64,
            mean,
            std,
            min: v[0],
            q1,
            median,
            q3,
            max: v[n - 1],
            whisker_low,
            whisker_high,
            outliers,
        }
    }
}

/// One step of the multistart runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepStats {
    /// 1-based step.
    pub step: u32,
    /// Runs that reached this step.
    pub runs: u64,
    /// Runs whose argmax matches the frame observed at this step.
    pub correct: u64,
    pub accuracy: f64,
    /// Runs whose argmax is outside the query's own setting (Fig. 4.12).
    pub misses: u64,
    pub miss_fraction: f64,
    /// Runs whose frame at this step has no matching location anywhere (counted as wrong).
    pub queries_without_match: u64,
    /// Positional entropy over the runs, bits (Fig. 4.9).
    pub entropy: BoxStats,
    /// Mean peak entropy over the runs, bits.
    pub peak_entropy_mean: f64,
}

/// The route metrics of one query traversal, or pooled over all of them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RouteSummary {
    /// The query traversal (absent when pooled).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub query_traversal: Option<String>,
    /// Its reference traversal (absent when pooled).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reference: Option<String>,
    /// Query frames (the denominator of both Recall@1 values).
    pub queries: u64,
    /// Frames without any matching location (counted as misses).
    pub queries_without_match: u64,
    /// Recall@1 of the filtered estimate over the whole route run (absent without route rows).
    pub recall_at_1: Option<f64>,
    pub correct: Option<u64>,
    /// Single-image LA-R Recall@1 from the scores (absent without scores).
    pub lar_recall_at_1: Option<f64>,
    pub lar_correct: Option<u64>,
    /// Share of route-run estimates outside the query's setting.
    pub route_miss_fraction: Option<f64>,
    /// Mean positional entropy of the route run, bits.
    pub route_mean_entropy: Option<f64>,
    /// Multistart steps 1..=R, and per step the accuracy, mean entropy and miss fraction
    /// (the same numbers as in `per_step`, as plain lists for plotting).
    pub steps: Vec<u32>,
    pub accuracy: Vec<f64>,
    pub mean_entropy: Vec<f64>,
    pub miss_fraction: Vec<f64>,
    pub per_step: Vec<StepStats>,
}

/// The route metrics of a filter run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RouteReport {
    /// Ground-truth tolerance, ± frames.
    pub tolerance: u32,
    /// Pooled over all query traversals.
    #[serde(flatten)]
    pub all: RouteSummary,
    /// Per query traversal, by name.
    pub traversals: Vec<RouteSummary>,
    /// What makes these numbers no measurement of the filter, when something does: a map of
    /// one location, ground truth under which every pair is a match (added by the caller
    /// from the scores, [`crate::retrieval::truth_warnings`]), estimates whose argmax is
    /// decided by a tie-break. Absent when nothing does.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
}

/// One point of the maxima map (thesis Fig. 4.8): the argmax of one run after one step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaximaPoint {
    pub query_traversal: String,
    /// Query frame the run started at.
    pub start: u32,
    pub step: u32,
    /// Query frame observed at this step.
    pub query: u32,
    pub argmax: u32,
    pub argmax_traversal: String,
    pub argmax_frame: u32,
    pub correct: bool,
    /// Outside the query's own setting.
    pub miss: bool,
}

/// Evaluates route and multistart runs (and single-image LA-R when `scores` are given) against
/// frame-aligned ground truth. Query traversals are those of the posteriors (and scores); each
/// needs a frame count in `queries` and a setting in `truth`. Rows may come in any order; a
/// table read a piece at a time goes through [`RouteAccumulator`] instead.
pub fn evaluate(
    posteriors: &[PosteriorRow],
    scores: Option<&[ScoreRow]>,
    catalog: &LocationCatalog,
    queries: &TraversalCounts,
    truth: &TruthTable,
) -> Result<RouteReport> {
    let mut acc = RouteAccumulator::new(catalog, queries, truth, scores.is_some());
    // The accumulator takes each traversal's route rows in frame order and its score rows
    // grouped by frame, as the filter and the score stage write them.
    let mut order: Vec<&PosteriorRow> = posteriors.iter().collect();
    order.sort_by(|a, b| {
        (
            &a.query_traversal,
            a.run == RunKind::Multistart,
            route_frame(a),
        )
            .cmp(&(
                &b.query_traversal,
                b.run == RunKind::Multistart,
                route_frame(b),
            ))
    });
    for row in order {
        acc.add_posterior(row)?;
    }
    if let Some(rows) = scores {
        let mut sorted: Vec<&ScoreRow> = rows.iter().collect();
        sorted.sort_by(|a, b| (&a.query_traversal, a.query).cmp(&(&b.query_traversal, b.query)));
        for r in sorted {
            acc.add_score(r)?;
        }
    }
    acc.finish()
}

/// The route frame of a route-run row (multistart rows keep their order).
fn route_frame(row: &PosteriorRow) -> u32 {
    if row.run == RunKind::Route {
        row.query
    } else {
        0
    }
}

/// Route metrics of a posteriors table (and its scores) read a piece at a time, as the filter
/// and the score stage write them: per query traversal, its route run in frame order and its
/// score rows grouped by frame. It keeps counts, and the positional entropy of every multistart
/// step for the box plots (8 bytes per run and step), never the rows.
pub struct RouteAccumulator<'a> {
    catalog: &'a LocationCatalog,
    queries: &'a TraversalCounts,
    truth: &'a TruthTable,
    with_scores: bool,
    traversals: BTreeMap<String, TraversalAcc>,
    /// Pooled over all traversals, in row order.
    pooled_route_entropy: f64,
    pooled_route_misses: u64,
    pooled_peak: BTreeMap<u32, f64>,
    /// Route-run estimates whose most probable locations are tied between a true match and a
    /// wrong one (the estimate is the tie-break's), and all route-run estimates.
    route_tie_decided: u64,
    route_rows: u64,
}

/// What one query traversal has added up.
struct TraversalAcc {
    frames: u32,
    reference: String,
    /// The next frame of the route run; its correct estimates, misses and entropy sum.
    route_next: u32,
    route_correct: u64,
    route_misses: u64,
    route_entropy: f64,
    steps: BTreeMap<u32, StepAcc>,
    /// The frame whose best score is being found, and that best (score, location).
    lar_frame: Option<u32>,
    lar_best: Option<(f64, u32)>,
    lar_correct: u64,
    /// The open frame's score rows and their lowest score; frames closed so far whose every
    /// location scored the same (their observation says nothing).
    lar_rows: u64,
    lar_low: f64,
    lar_flat: u64,
}

#[derive(Default)]
struct StepAcc {
    runs: u64,
    correct: u64,
    misses: u64,
    without_match: u64,
    entropies: Vec<f64>,
    peak: f64,
}

impl<'a> RouteAccumulator<'a> {
    /// Starts the metrics; `with_scores`: LA-R Recall@1 is reported (from [`Self::add_score`]).
    pub fn new(
        catalog: &'a LocationCatalog,
        queries: &'a TraversalCounts,
        truth: &'a TruthTable,
        with_scores: bool,
    ) -> RouteAccumulator<'a> {
        RouteAccumulator {
            catalog,
            queries,
            truth,
            with_scores,
            traversals: BTreeMap::new(),
            pooled_route_entropy: 0.0,
            pooled_route_misses: 0,
            pooled_peak: BTreeMap::new(),
            route_tie_decided: 0,
            route_rows: 0,
        }
    }

    /// Adds one posteriors row.
    pub fn add_posterior(&mut self, row: &PosteriorRow) -> Result<()> {
        let (catalog, truth) = (self.catalog, self.truth);
        let bad = |problem: String| Error::BadPosterior {
            traversal: row.query_traversal.clone(),
            run: row.run.as_str(),
            start: row.start,
            step: row.step,
            problem,
        };
        let t = traversal_acc(
            &mut self.traversals,
            self.queries,
            truth,
            &row.query_traversal,
        )?;
        if row.step == 0 {
            return Err(bad("steps count from 1".to_owned()));
        }
        if row.query >= t.frames {
            return Err(bad(format!(
                "query frame {} is beyond the traversal's {} frames",
                row.query, t.frames
            )));
        }
        let span = catalog.get(row.argmax).ok_or_else(|| {
            bad(format!(
                "argmax location {} is not in the catalogue of {} locations",
                row.argmax,
                catalog.len()
            ))
        })?;
        let correct = truth.is_match(&row.query_traversal, row.query, row.argmax);
        let miss = span.traversal != t.reference;
        match row.run {
            RunKind::Route => {
                if row.query < t.route_next {
                    return Err(Error::BadPosterior {
                        traversal: row.query_traversal.clone(),
                        run: "route",
                        start: row.start,
                        step: row.step,
                        problem: format!("a second route-run row for query frame {}", row.query),
                    });
                }
                if row.query > t.route_next {
                    return Err(missing_route_row(&row.query_traversal, t));
                }
                t.route_next += 1;
                t.route_correct += u64::from(correct);
                t.route_misses += u64::from(miss);
                t.route_entropy += row.entropy;
                self.pooled_route_entropy += row.entropy;
                self.pooled_route_misses += u64::from(miss);
                self.route_rows += 1;
                if let Some(&top) = row.top_probabilities.first() {
                    let mut tied = row
                        .top_locations
                        .iter()
                        .zip(&row.top_probabilities)
                        .take_while(|(_, p)| **p == top)
                        .filter(|(l, _)| catalog.get(**l).is_some())
                        .map(|(l, _)| truth.is_match(&row.query_traversal, row.query, *l));
                    let first = tied.next().unwrap_or(false);
                    if tied.any(|m| m != first) {
                        self.route_tie_decided += 1;
                    }
                }
            }
            RunKind::Multistart => {
                let without_match = truth.locations(&row.query_traversal, row.query).is_empty();
                let st = t.steps.entry(row.step).or_default();
                st.runs += 1;
                st.correct += u64::from(correct);
                st.misses += u64::from(miss);
                st.without_match += u64::from(without_match);
                st.entropies.push(row.entropy);
                st.peak += row.peak_entropy;
                *self.pooled_peak.entry(row.step).or_default() += row.peak_entropy;
            }
        }
        Ok(())
    }

    /// Adds one scores row (for LA-R Recall@1: the best score of each frame).
    pub fn add_score(&mut self, r: &ScoreRow) -> Result<()> {
        let (catalog, truth) = (self.catalog, self.truth);
        let name = r.query_traversal.clone();
        let t = traversal_acc(&mut self.traversals, self.queries, truth, &name)?;
        let bad = |problem: String| Error::BadScore {
            traversal: name.clone(),
            query: r.query,
            location: r.location,
            problem,
        };
        if r.query >= t.frames {
            return Err(bad(format!(
                "query frame {} is beyond the traversal's {} frames",
                r.query, t.frames
            )));
        }
        if catalog.get(r.location).is_none() {
            return Err(bad(format!(
                "location {} is not in the catalogue of {} locations",
                r.location,
                catalog.len()
            )));
        }
        match t.lar_frame {
            Some(f) if r.query < f => {
                return Err(bad(format!(
                    "the row comes after rows of frame {f}: score rows must be grouped by query frame, as `larc score` writes them"
                )));
            }
            Some(f) if r.query > f => {
                t.close_lar_frame(name.as_str(), catalog, truth);
                t.lar_frame = Some(r.query);
            }
            Some(_) => {}
            None => t.lar_frame = Some(r.query),
        }
        let better = match t.lar_best {
            None => true,
            Some((s, l)) => r.score > s || (r.score == s && r.location < l),
        };
        if better {
            t.lar_best = Some((r.score, r.location));
        }
        t.lar_rows += 1;
        t.lar_low = t.lar_low.min(r.score);
        Ok(())
    }

    /// The report.
    pub fn finish(mut self) -> Result<RouteReport> {
        let (catalog, truth) = (self.catalog, self.truth);
        let mut parts = Vec::with_capacity(self.traversals.len());
        let mut pooled_steps: BTreeMap<u32, StepAcc> = BTreeMap::new();
        for (name, t) in &mut self.traversals {
            t.close_lar_frame(name, catalog, truth);
            let any_route = t.route_next > 0;
            if any_route && t.route_next < t.frames {
                return Err(missing_route_row(name, t));
            }
            let without_match = (0..t.frames)
                .filter(|&q| truth.locations(name, q).is_empty())
                .count() as u64;
            let queries = u64::from(t.frames);
            let per_step: Vec<StepStats> =
                t.steps.iter().map(|(&s, a)| a.stats(s, a.peak)).collect();
            for (&s, a) in &mut t.steps {
                let p = pooled_steps.entry(s).or_default();
                p.runs += a.runs;
                p.correct += a.correct;
                p.misses += a.misses;
                p.without_match += a.without_match;
                p.entropies.append(&mut a.entropies);
            }
            parts.push(summary(
                Some(name.clone()),
                Some(t.reference.clone()),
                queries,
                without_match,
                any_route.then_some((t.route_correct, t.route_misses, t.route_entropy)),
                self.with_scores.then_some(t.lar_correct),
                per_step,
            ));
        }
        // Pooled: counts added over traversals, distributions over all runs.
        let queries: u64 = parts.iter().map(|p| p.queries).sum();
        let without: u64 = parts.iter().map(|p| p.queries_without_match).sum();
        let with_route: Vec<&RouteSummary> = parts.iter().filter(|p| p.correct.is_some()).collect();
        let route_queries: u64 = with_route.iter().map(|p| p.queries).sum();
        let correct = (!with_route.is_empty())
            .then(|| with_route.iter().filter_map(|p| p.correct).sum::<u64>());
        let lar_correct = self
            .with_scores
            .then(|| parts.iter().filter_map(|p| p.lar_correct).sum::<u64>());
        let per_step: Vec<StepStats> = pooled_steps
            .iter()
            .map(|(&s, a)| a.stats(s, self.pooled_peak.get(&s).copied().unwrap_or(0.0)))
            .collect();
        let mut all = summary(None, None, queries, without, None, lar_correct, per_step);
        if let Some(c) = correct {
            all.correct = Some(c);
            all.recall_at_1 = Some(ratio(c, route_queries));
            all.route_miss_fraction = Some(ratio(self.pooled_route_misses, route_queries));
            all.route_mean_entropy = Some(if route_queries == 0 {
                0.0
            } else {
                self.pooled_route_entropy / route_queries as f64
            });
        }
        let mut warnings = Vec::new();
        if catalog.len() < 2 {
            warnings.push(format!(
                "the map has {} location(s): every estimate is forced, so Recall@1 says only which frames the ground truth matches to it; a map needs at least 2 locations",
                catalog.len()
            ));
        }
        let flat: u64 = self.traversals.values().map(|t| t.lar_flat).sum();
        if self.with_scores && queries > 0 && flat as f64 >= FLAT_WARNING_FRACTION * queries as f64
        {
            warnings.push(format!(
                "for {flat} of {queries} query frames every location scored the same: the filter had no evidence there, and its estimates follow the motion model from the route's start, not the images"
            ));
        }
        let (tied, rows) = (self.route_tie_decided, self.route_rows);
        if rows > 0 && tied as f64 >= crate::retrieval::TIE_WARNING_FRACTION * rows as f64 {
            warnings.push(format!(
                "for {tied} of {rows} route estimates the most probable locations are tied between a true match and a wrong one, so whether the estimate is right is decided by the tie-break (the lowest location id), not by the evidence"
            ));
        }
        Ok(RouteReport {
            tolerance: truth.meta.tolerance.unwrap_or(0),
            all,
            traversals: parts,
            warnings,
        })
    }
}

/// A share of the query frames above which frames whose observation is flat (every location
/// scored the same) make the filter's Recall@1 a measurement of its motion model.
pub const FLAT_WARNING_FRACTION: f64 = 0.5;

/// The state of query traversal `name`, started on its first row.
fn traversal_acc<'m>(
    traversals: &'m mut BTreeMap<String, TraversalAcc>,
    queries: &TraversalCounts,
    truth: &TruthTable,
    name: &str,
) -> Result<&'m mut TraversalAcc> {
    if !traversals.contains_key(name) {
        let Some(&frames) = queries.get(name) else {
            return Err(Error::UnknownQueries {
                traversal: name.to_owned(),
                known: join(queries.iter().map(|(k, v)| format!("{k}: {v} frames"))),
            });
        };
        let reference = reference_of(truth, name)?.to_owned();
        traversals.insert(
            name.to_owned(),
            TraversalAcc {
                frames,
                reference,
                route_next: 0,
                route_correct: 0,
                route_misses: 0,
                route_entropy: 0.0,
                steps: BTreeMap::new(),
                lar_frame: None,
                lar_best: None,
                lar_correct: 0,
                lar_rows: 0,
                lar_low: f64::INFINITY,
                lar_flat: 0,
            },
        );
    }
    traversals
        .get_mut(name)
        .ok_or_else(|| Error::UnknownQueries {
            traversal: name.to_owned(),
            known: String::new(),
        })
}

impl TraversalAcc {
    /// Counts the best score of the frame being read, if any.
    fn close_lar_frame(&mut self, name: &str, catalog: &LocationCatalog, truth: &TruthTable) {
        if let Some((best, _)) = self.lar_best
            && self.lar_rows == catalog.len() as u64
            && self.lar_low == best
        {
            self.lar_flat += 1;
        }
        self.lar_rows = 0;
        self.lar_low = f64::INFINITY;
        if let (Some(q), Some((_, l))) = (self.lar_frame, self.lar_best.take())
            && catalog.get(l).is_some()
            && truth.is_match(name, q, l)
        {
            self.lar_correct += 1;
        }
    }
}

/// The setting of query traversal `name`: the reference traversal it was recorded along.
fn reference_of<'t>(truth: &'t TruthTable, name: &str) -> Result<&'t str> {
    truth.reference(name).ok_or_else(|| Error::NoSetting {
        traversal: name.to_owned(),
        known: join(
            truth
                .meta
                .settings
                .iter()
                .map(|(q, r)| format!("{q} → {r}")),
        ),
    })
}

fn missing_route_row(name: &str, t: &TraversalAcc) -> Error {
    Error::BadPosterior {
        traversal: name.to_owned(),
        run: "route",
        start: 0,
        step: 0,
        problem: format!(
            "the route run has no row for query frame {} (it must cover all {} frames)",
            t.route_next, t.frames
        ),
    }
}

impl StepAcc {
    fn stats(&self, step: u32, peak: f64) -> StepStats {
        let runs = self.runs;
        StepStats {
            step,
            runs,
            correct: self.correct,
            accuracy: ratio(self.correct, runs),
            misses: self.misses,
            miss_fraction: ratio(self.misses, runs),
            queries_without_match: self.without_match,
            entropy: BoxStats::of(&self.entropies),
            peak_entropy_mean: if runs == 0 { 0.0 } else { peak / runs as f64 },
        }
    }
}

fn ratio(num: u64, den: u64) -> f64 {
    if den == 0 {
        0.0
    } else {
        num as f64 / den as f64
    }
}

/// A summary from its counts; `route` is (correct, misses, entropy sum) of the route run.
fn summary(
    query_traversal: Option<String>,
    reference: Option<String>,
    queries: u64,
    queries_without_match: u64,
    route: Option<(u64, u64, f64)>,
    lar_correct: Option<u64>,
    per_step: Vec<StepStats>,
) -> RouteSummary {
    RouteSummary {
        query_traversal,
        reference,
        queries,
        queries_without_match,
        recall_at_1: route.map(|(c, _, _)| ratio(c, queries)),
        correct: route.map(|(c, _, _)| c),
        lar_recall_at_1: lar_correct.map(|c| ratio(c, queries)),
        lar_correct,
        route_miss_fraction: route.map(|(_, m, _)| ratio(m, queries)),
        route_mean_entropy: route.map(|(_, _, e)| {
            if queries == 0 {
                0.0
            } else {
                e / queries as f64
            }
        }),
        steps: per_step.iter().map(|s| s.step).collect(),
        accuracy: per_step.iter().map(|s| s.accuracy).collect(),
        mean_entropy: per_step.iter().map(|s| s.entropy.mean).collect(),
        miss_fraction: per_step.iter().map(|s| s.miss_fraction).collect(),
        per_step,
    }
}

/// The argmax of every multistart run at every step (thesis Fig. 4.8), in the posteriors'
/// order. Plot `argmax` (or `argmax_frame`) against `start` or `query`, one panel per step.
pub fn maxima_map(
    posteriors: &[PosteriorRow],
    catalog: &LocationCatalog,
    truth: &TruthTable,
) -> Result<Vec<MaximaPoint>> {
    posteriors
        .iter()
        .filter(|r| r.run == RunKind::Multistart)
        .map(|r| {
            let reference = reference_of(truth, &r.query_traversal)?;
            let span = catalog.get(r.argmax).ok_or_else(|| Error::BadPosterior {
                traversal: r.query_traversal.clone(),
                run: r.run.as_str(),
                start: r.start,
                step: r.step,
                problem: format!(
                    "argmax location {} is not in the catalogue of {} locations",
                    r.argmax,
                    catalog.len()
                ),
            })?;
            Ok(MaximaPoint {
                query_traversal: r.query_traversal.clone(),
                start: r.start,
                step: r.step,
                query: r.query,
                argmax: r.argmax,
                argmax_traversal: span.traversal.clone(),
                argmax_frame: span.first_frame,
                correct: truth.is_match(&r.query_traversal, r.query, r.argmax),
                miss: span.traversal != reference,
            })
        })
        .collect()
}

/// The report as `metrics` rows (names in the module docs).
pub fn to_metric_rows(report: &RouteReport) -> Vec<MetricRow> {
    let mut out = Vec::new();
    for s in std::iter::once(&report.all).chain(&report.traversals) {
        let base = MetricRow {
            group: s.query_traversal.is_none().then(|| "all".to_owned()),
            query_traversal: s.query_traversal.clone(),
            reference: s.reference.clone(),
            tolerance: i32::try_from(report.tolerance).ok(),
            ..MetricRow::default()
        };
        let without = s.queries_without_match;
        let row = |metric: &str, value: f64| MetricRow {
            metric: metric.to_owned(),
            value,
            ..base.clone()
        };
        if let (Some(v), Some(c)) = (s.recall_at_1, s.correct) {
            out.push(MetricRow {
                k: Some(1),
                numerator: Some(c),
                denominator: Some(s.queries),
                note: Some(format!(
                    "filtered estimate (argmax of the route run from the first frame); {without} queries without a match count as misses"
                )),
                ..row("route_recall_at_1", v)
            });
        }
        if let (Some(v), Some(c)) = (s.lar_recall_at_1, s.lar_correct) {
            out.push(MetricRow {
                k: Some(1),
                numerator: Some(c),
                denominator: Some(s.queries),
                note: Some(format!(
                    "single-image LA-R (best score per query frame); {without} queries without a match count as misses"
                )),
                ..row("lar_recall_at_1", v)
            });
        }
        if let Some(v) = s.route_miss_fraction {
            out.push(MetricRow {
                note: Some("route-run estimates outside the query's setting".to_owned()),
                ..row("route_miss_fraction", v)
            });
        }
        if let Some(v) = s.route_mean_entropy {
            out.push(MetricRow {
                note: Some("bits".to_owned()),
                ..row("route_mean_entropy", v)
            });
        }
        out.push(MetricRow {
            numerator: Some(without),
            denominator: Some(s.queries),
            ..row("queries_without_match", without as f64)
        });
        for st in &s.per_step {
            let step = |metric: &str, value: f64| MetricRow {
                step: Some(st.step),
                denominator: Some(st.runs),
                ..row(metric, value)
            };
            out.push(MetricRow {
                numerator: Some(st.correct),
                note: Some(format!(
                    "multistart runs that reached this step; {} frames without a match count as misses",
                    st.queries_without_match
                )),
                ..step("multistart_accuracy", st.accuracy)
            });
            out.push(MetricRow {
                numerator: Some(st.misses),
                note: Some("estimates outside the query's setting".to_owned()),
                ..step("multistart_miss_fraction", st.miss_fraction)
            });
            let e = &st.entropy;
            for (name, v) in [
                ("multistart_entropy_mean", e.mean),
                ("multistart_entropy_std", e.std),
                ("multistart_entropy_median", e.median),
                ("multistart_entropy_q1", e.q1),
                ("multistart_entropy_q3", e.q3),
                ("multistart_entropy_whisker_low", e.whisker_low),
                ("multistart_entropy_whisker_high", e.whisker_high),
                ("multistart_peak_entropy_mean", st.peak_entropy_mean),
            ] {
                out.push(MetricRow {
                    note: Some("bits".to_owned()),
                    ..step(name, v)
                });
            }
        }
    }
    out
}

fn join(items: impl Iterator<Item = String>) -> String {
    let v: Vec<String> = items.collect();
    if v.is_empty() {
        "none".to_owned()
    } else {
        v.join(", ")
    }
}
