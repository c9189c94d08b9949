//! LA-RC route metrics (thesis chapter 4): how well filtered beliefs localise along a route.
//!
//! Inputs are `posteriors` rows (the `route` run over a whole query traversal and the
//! `multistart` runs of R steps from every query position, thesis Fig. 4.8), optionally the
//! `scores` rows they were filtered from (for single-image LA-R next to LA-RC), the location
//! catalogue, the query frame counts, and frame-aligned ground truth ([`RouteTruth`]): each
//! query traversal was recorded along one reference traversal (its *setting*), and query frame
//! q matches a location of that reference whose frames come within ±`tolerance` of q.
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
use larc_schemas::location_index::{LocationCatalog, LocationSpan};
use larc_schemas::metrics::MetricRow;
use larc_schemas::posteriors::{PosteriorRow, RunKind};
use larc_schemas::scores::ScoreRow;
use serde::{Deserialize, Serialize};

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

/// Explicit matches: (query traversal, query frame) → the (reference traversal, frame)s it shows.
pub type MatchTable = BTreeMap<(String, u32), Vec<(String, u32)>>;

/// Frame-aligned ground truth for route runs.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RouteTruth {
    /// Query frame q matches reference frames q − tolerance ..= q + tolerance.
    pub tolerance: u32,
    /// Query traversal → the reference traversal it was recorded along (its setting).
    pub settings: BTreeMap<String, String>,
    /// Explicit matches instead of frame alignment: (query traversal, query frame) → the
    /// (reference traversal, frame)s it shows, for traversals that are not frame-aligned
    /// (different speeds, as in the synthetic routes). `tolerance` is then not used.
    #[serde(skip)]
    pub table: Option<MatchTable>,
}

impl RouteTruth {
    /// Ground truth from (query traversal, reference traversal) pairs.
    pub fn frame_aligned<Q: Into<String>, R: Into<String>>(
        tolerance: u32,
        settings: impl IntoIterator<Item = (Q, R)>,
    ) -> RouteTruth {
        RouteTruth {
            tolerance,
            settings: settings
                .into_iter()
                .map(|(q, r)| (q.into(), r.into()))
                .collect(),
            table: None,
        }
    }

    /// Ground truth from an explicit table of matches, with each query traversal's setting.
    pub fn table<Q: Into<String>, R: Into<String>>(
        settings: impl IntoIterator<Item = (Q, R)>,
        matches: MatchTable,
    ) -> RouteTruth {
        RouteTruth {
            table: Some(matches),
            ..RouteTruth::frame_aligned(0, settings)
        }
    }

    /// Whether query frame `q` of `query` has any true match.
    fn has_match(&self, coverage: &Coverage, query: &str, reference: &str, q: u32) -> bool {
        match &self.table {
            Some(t) => t.get(&(query.to_owned(), q)).is_some_and(|m| !m.is_empty()),
            None => coverage.has_match(reference, q),
        }
    }

    fn reference(&self, traversal: &str) -> Result<&str> {
        self.settings
            .get(traversal)
            .map(String::as_str)
            .ok_or_else(|| Error::NoSetting {
                traversal: traversal.to_owned(),
                known: join(self.settings.iter().map(|(q, r)| format!("{q} → {r}"))),
            })
    }

    /// Whether `span` (a location) matches frame `q` of query traversal `query`, recorded
    /// along `reference`.
    pub fn matches(&self, query: &str, reference: &str, q: u32, span: &LocationSpan) -> bool {
        if let Some(t) = &self.table {
            return t.get(&(query.to_owned(), q)).is_some_and(|m| {
                m.iter().any(|(rt, r)| {
                    *rt == span.traversal && span.first_frame <= *r && *r <= span.last_frame
                })
            });
        }
        let (q, t) = (u64::from(q), u64::from(self.tolerance));
        span.traversal == reference
            && u64::from(span.first_frame) <= q + t
            && q <= u64::from(span.last_frame) + t
    }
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

/// Per-frame facts the summaries count.
#[derive(Clone, Copy, Debug, Default)]
struct Outcome {
    correct: bool,
    miss: bool,
    without_match: bool,
    entropy: f64,
    peak_entropy: f64,
}

/// Which query frames have a matching location at all: merged frame intervals of each
/// reference traversal.
struct Coverage {
    intervals: BTreeMap<String, Vec<(u64, u64)>>,
    tolerance: u64,
}

impl Coverage {
    fn new(catalog: &LocationCatalog, tolerance: u32) -> Coverage {
        let mut intervals: BTreeMap<String, Vec<(u64, u64)>> = BTreeMap::new();
        for s in catalog.spans() {
            intervals
                .entry(s.traversal.clone())
                .or_default()
                .push((u64::from(s.first_frame), u64::from(s.last_frame)));
        }
        for v in intervals.values_mut() {
            v.sort_unstable();
            let mut merged: Vec<(u64, u64)> = Vec::with_capacity(v.len());
            for &(a, b) in v.iter() {
                match merged.last_mut() {
                    Some(last) if a <= last.1 + 1 => last.1 = last.1.max(b),
                    _ => merged.push((a, b)),
                }
            }
            *v = merged;
        }
        Coverage {
            intervals,
            tolerance: u64::from(tolerance),
        }
    }

    fn has_match(&self, reference: &str, q: u32) -> bool {
        let Some(v) = self.intervals.get(reference) else {
            return false;
        };
        let q = u64::from(q);
        let at = v.partition_point(|&(a, _)| a <= q + self.tolerance);
        at > 0 && v[at - 1].1 + self.tolerance >= q
    }
}

/// Evaluates route and multistart runs (and single-image LA-R when `scores` are given) against
/// frame-aligned ground truth. Query traversals are those of the posteriors (and scores); each
/// needs a frame count in `queries` and a setting in `truth`.
pub fn evaluate(
    posteriors: &[PosteriorRow],
    scores: Option<&[ScoreRow]>,
    catalog: &LocationCatalog,
    queries: &TraversalCounts,
    truth: &RouteTruth,
) -> Result<RouteReport> {
    let coverage = Coverage::new(catalog, truth.tolerance);
    let known = || join(queries.iter().map(|(k, v)| format!("{k}: {v} frames")));
    let mut names: Vec<&str> = posteriors
        .iter()
        .map(|r| r.query_traversal.as_str())
        .chain(
            scores
                .into_iter()
                .flatten()
                .map(|r| r.query_traversal.as_str()),
        )
        .collect();
    names.sort_unstable();
    names.dedup();

    let mut traversals = Vec::with_capacity(names.len());
    for name in names {
        let Some(&frames) = queries.get(name) else {
            return Err(Error::UnknownQueries {
                traversal: name.to_owned(),
                known: known(),
            });
        };
        let reference = truth.reference(name)?;
        let outcome = |row: &PosteriorRow| -> Result<Outcome> {
            let bad = |problem: String| Error::BadPosterior {
                traversal: row.query_traversal.clone(),
                run: row.run.as_str(),
                start: row.start,
                step: row.step,
                problem,
            };
            if row.query >= frames {
                return Err(bad(format!(
                    "query frame {} is beyond the traversal's {frames} frames",
                    row.query
                )));
            }
            let span = catalog.get(row.argmax).ok_or_else(|| {
                bad(format!(
                    "argmax location {} is not in the catalogue of {} locations",
                    row.argmax,
                    catalog.len()
                ))
            })?;
            Ok(Outcome {
                correct: truth.matches(&row.query_traversal, reference, row.query, span),
                miss: span.traversal != reference,
                without_match: !truth.has_match(
                    &coverage,
                    &row.query_traversal,
                    reference,
                    row.query,
                ),
                entropy: row.entropy,
                peak_entropy: row.peak_entropy,
            })
        };

        // The route run: one row per frame.
        let mut route: Vec<Option<Outcome>> = vec![None; frames as usize];
        let mut any_route = false;
        // Multistart: by step.
        let mut by_step: BTreeMap<u32, Vec<Outcome>> = BTreeMap::new();
        for row in posteriors.iter().filter(|r| r.query_traversal == name) {
            if row.step == 0 {
                return Err(Error::BadPosterior {
                    traversal: name.to_owned(),
                    run: row.run.as_str(),
                    start: row.start,
                    step: 0,
                    problem: "steps count from 1".to_owned(),
                });
            }
            let o = outcome(row)?;
            match row.run {
                RunKind::Route => {
                    any_route = true;
                    let slot = &mut route[row.query as usize];
                    if slot.is_some() {
                        return Err(Error::BadPosterior {
                            traversal: name.to_owned(),
                            run: "route",
                            start: row.start,
                            step: row.step,
                            problem: format!(
                                "a second route-run row for query frame {}",
                                row.query
                            ),
                        });
                    }
                    *slot = Some(o);
                }
                RunKind::Multistart => by_step.entry(row.step).or_default().push(o),
            }
        }
        let route: Option<Vec<Outcome>> = if any_route {
            let missing = route.iter().position(Option::is_none);
            if let Some(q) = missing {
                return Err(Error::BadPosterior {
                    traversal: name.to_owned(),
                    run: "route",
                    start: 0,
                    step: 0,
                    problem: format!(
                        "the route run has no row for query frame {q} (it must cover all {frames} frames)"
                    ),
                });
            }
            Some(route.into_iter().flatten().collect())
        } else {
            None
        };

        let lar = match scores {
            Some(rows) => Some(lar_hits(rows, name, frames, reference, catalog, truth)?),
            None => None,
        };
        let without_match = (0..frames)
            .filter(|&q| !truth.has_match(&coverage, name, reference, q))
            .count() as u64;
        traversals.push(summarise(
            Some(name.to_owned()),
            Some(reference.to_owned()),
            u64::from(frames),
            without_match,
            route.as_deref(),
            lar,
            &by_step,
        ));
    }
    let all = pool(
        &traversals,
        posteriors,
        scores.is_some(),
        catalog,
        truth,
        &coverage,
    );
    Ok(RouteReport {
        tolerance: truth.tolerance,
        all: all?,
        traversals,
    })
}

/// Single-image LA-R hits of one query traversal: the best score per frame matches.
fn lar_hits(
    rows: &[ScoreRow],
    name: &str,
    frames: u32,
    reference: &str,
    catalog: &LocationCatalog,
    truth: &RouteTruth,
) -> Result<u64> {
    let mut best: Vec<Option<(f64, u32)>> = vec![None; frames as usize];
    for r in rows.iter().filter(|r| r.query_traversal == name) {
        let bad = |problem: String| Error::BadScore {
            traversal: name.to_owned(),
            query: r.query,
            location: r.location,
            problem,
        };
        let slot = best.get_mut(r.query as usize).ok_or_else(|| {
            bad(format!(
                "query frame {} is beyond the traversal's {frames} frames",
                r.query
            ))
        })?;
        if catalog.get(r.location).is_none() {
            return Err(bad(format!(
                "location {} is not in the catalogue of {} locations",
                r.location,
                catalog.len()
            )));
        }
        let better = match *slot {
            None => true,
            Some((s, l)) => r.score > s || (r.score == s && r.location < l),
        };
        if better {
            *slot = Some((r.score, r.location));
        }
    }
    Ok(best
        .iter()
        .enumerate()
        .filter(|(q, b)| {
            b.and_then(|(_, l)| catalog.get(l))
                .is_some_and(|span| truth.matches(name, reference, *q as u32, span))
        })
        .count() as u64)
}

fn ratio(num: u64, den: u64) -> f64 {
    if den == 0 {
        0.0
    } else {
        num as f64 / den as f64
    }
}

fn step_stats(step: u32, outcomes: &[Outcome]) -> StepStats {
    let runs = outcomes.len() as u64;
    let correct = outcomes.iter().filter(|o| o.correct).count() as u64;
    let misses = outcomes.iter().filter(|o| o.miss).count() as u64;
    let entropies: Vec<f64> = outcomes.iter().map(|o| o.entropy).collect();
    let peak = outcomes.iter().map(|o| o.peak_entropy).sum::<f64>();
    StepStats {
        step,
        runs,
        correct,
        accuracy: ratio(correct, runs),
        misses,
        miss_fraction: ratio(misses, runs),
        queries_without_match: outcomes.iter().filter(|o| o.without_match).count() as u64,
        entropy: BoxStats::of(&entropies),
        peak_entropy_mean: if runs == 0 { 0.0 } else { peak / runs as f64 },
    }
}

fn summarise(
    query_traversal: Option<String>,
    reference: Option<String>,
    queries: u64,
    queries_without_match: u64,
    route: Option<&[Outcome]>,
    lar_correct: Option<u64>,
    by_step: &BTreeMap<u32, Vec<Outcome>>,
) -> RouteSummary {
    let correct = route.map(|r| r.iter().filter(|o| o.correct).count() as u64);
    let per_step: Vec<StepStats> = by_step.iter().map(|(&s, o)| step_stats(s, o)).collect();
    RouteSummary {
        query_traversal,
        reference,
        queries,
        queries_without_match,
        recall_at_1: correct.map(|c| ratio(c, queries)),
        correct,
        lar_recall_at_1: lar_correct.map(|c| ratio(c, queries)),
        lar_correct,
        route_miss_fraction: route
            .map(|r| ratio(r.iter().filter(|o| o.miss).count() as u64, r.len() as u64)),
        route_mean_entropy: route.map(|r| {
            if r.is_empty() {
                0.0
            } else {
                r.iter().map(|o| o.entropy).sum::<f64>() / r.len() as f64
            }
        }),
        steps: per_step.iter().map(|s| s.step).collect(),
        accuracy: per_step.iter().map(|s| s.accuracy).collect(),
        mean_entropy: per_step.iter().map(|s| s.entropy.mean).collect(),
        miss_fraction: per_step.iter().map(|s| s.miss_fraction).collect(),
        per_step,
    }
}

/// The pooled summary: counts added over traversals, distributions over all runs.
fn pool(
    parts: &[RouteSummary],
    posteriors: &[PosteriorRow],
    with_scores: bool,
    catalog: &LocationCatalog,
    truth: &RouteTruth,
    coverage: &Coverage,
) -> Result<RouteSummary> {
    let queries: u64 = parts.iter().map(|p| p.queries).sum();
    let without: u64 = parts.iter().map(|p| p.queries_without_match).sum();
    let with_route: Vec<&RouteSummary> = parts.iter().filter(|p| p.correct.is_some()).collect();
    let route_queries: u64 = with_route.iter().map(|p| p.queries).sum();
    let correct =
        (!with_route.is_empty()).then(|| with_route.iter().filter_map(|p| p.correct).sum::<u64>());
    let lar_correct = with_scores.then(|| parts.iter().filter_map(|p| p.lar_correct).sum::<u64>());
    // Route entropies and misses, and multistart outcomes, over all traversals again.
    let mut route_entropy = 0.0;
    let mut route_misses = 0u64;
    let mut by_step: BTreeMap<u32, Vec<Outcome>> = BTreeMap::new();
    for row in posteriors {
        let reference = truth.reference(&row.query_traversal)?;
        let Some(span) = catalog.get(row.argmax) else {
            continue;
        };
        let o = Outcome {
            correct: truth.matches(&row.query_traversal, reference, row.query, span),
            miss: span.traversal != reference,
            without_match: !truth.has_match(coverage, &row.query_traversal, reference, row.query),
            entropy: row.entropy,
            peak_entropy: row.peak_entropy,
        };
        match row.run {
            RunKind::Route => {
                route_entropy += o.entropy;
                route_misses += u64::from(o.miss);
            }
            RunKind::Multistart => by_step.entry(row.step).or_default().push(o),
        }
    }
    let mut all = summarise(None, None, queries, without, None, lar_correct, &by_step);
    if let Some(c) = correct {
        all.correct = Some(c);
        all.recall_at_1 = Some(ratio(c, route_queries));
        all.route_miss_fraction = Some(ratio(route_misses, route_queries));
        all.route_mean_entropy = Some(if route_queries == 0 {
            0.0
        } else {
            route_entropy / route_queries as f64
        });
    }
    Ok(all)
}

/// The argmax of every multistart run at every step (thesis Fig. 4.8), in the posteriors'
/// order. Plot `argmax` (or `argmax_frame`) against `start` or `query`, one panel per step.
pub fn maxima_map(
    posteriors: &[PosteriorRow],
    catalog: &LocationCatalog,
    truth: &RouteTruth,
) -> Result<Vec<MaximaPoint>> {
    posteriors
        .iter()
        .filter(|r| r.run == RunKind::Multistart)
        .map(|r| {
            let reference = truth.reference(&r.query_traversal)?;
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
                correct: truth.matches(&r.query_traversal, reference, r.query, span),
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
