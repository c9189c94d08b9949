//! LA-R retrieval metrics (thesis chapter 3): how well `scores` pick the right location.
//!
//! Inputs: the `scores` rows (sparse: a pair without a row scored 0), the index's
//! [`LocationCatalog`] (`larc.locations`: every location, also those no query scored), the
//! [`QueryUniverse`] (every query that was asked: the query traversals' frame counts from
//! `larc.traversals`, or the query groups of `larc.queries`), and a [`GroundTruth`]:
//!
//! - **frame-aligned** traversals with a tolerance of ±k frames: query frames `a..=b` match
//!   location `j` of the query traversal's reference traversal when some frame of `j`'s span is
//!   within k of some query frame, i.e. `first_j ≤ b + k` and `a ≤ last_j + k`;
//! - **labels**: query and location match when their labels are equal (kidnapping: rooms);
//! - an explicit **table** query → matching reference frames (RTAB-Map's `samples_GT.bmp`, a CSV):
//!   the query matches every location whose span contains one of those frames.
//!
//! Metrics, each reported with its denominator, the ground truth's tolerance and the roles:
//!
//! - **Recall@K** (K = 1, 5, 10, 20): the fraction of *all* queries whose best-ranked true
//!   match has rank ≤ K (ranks: score descending, ties by location id, as the score stage
//!   writes them). A query without any true match (first visit) is a miss and is counted in
//!   `queries_without_match`. Recall@1 is the thesis' forced-choice accuracy.
//! - **ROC** over all `Q × N` (query, location) pairs, pairs without a row at score 0, a pair
//!   positive when the ground truth says it matches. Thresholds are the distinct scores
//!   (predict "match" when score ≥ threshold); equal scores form one step, drawn as a diagonal.
//!   **ROC AUC** is the area under that curve, which equals
//!   `P(s⁺ > s⁻) + ½ P(s⁺ = s⁻)` for a random positive and a random negative pair (the thesis'
//!   Figure 3.6 statistic), computed exactly from integer counts without listing the `Q × N`
//!   pairs.
//! - **Precision–recall over single best matches**: each query's rank-1 location is its
//!   answer, accepted when its score ≥ a threshold. Precision = correct accepted / accepted;
//!   recall = correct accepted / queries that have a true match. **PR AUC** is the average
//!   precision `Σ (R_i − R_{i−1}) · P_i` over the thresholds (ties accepted together), and
//!   **Recall@100 % precision** the largest recall at which every accepted answer is correct.
//!
//! [`kidnap_partition`] and [`kidnap`] apply the same definitions to the thesis' forced-choice
//! protocol (§3.2): query groups against location groups, matched by label, per partition.

use std::collections::{BTreeMap, BTreeSet, HashMap};

use larc_schemas::TraversalCounts;
use larc_schemas::location_index::LocationCatalog;
use larc_schemas::metrics::MetricRow;
use larc_schemas::scores::ScoreRow;
use larc_schemas::truth::{TruthMeta, TruthRow};
use serde::{Deserialize, Serialize};

use crate::truth::TruthTable;

/// `Result` with the retrieval [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can be wrong with the scores, the query universe or the ground truth.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A parameter that cannot work.
    #[error("parameter `{param}`: {problem}")]
    Params {
        param: &'static str,
        problem: String,
    },
    /// A scores row that does not fit the catalogue or the queries.
    #[error("scores row {row}: {problem}")]
    BadScore { row: usize, problem: String },
    /// Ground truth that does not fit the queries or locations.
    #[error("ground truth: {0}")]
    BadTruth(String),
}

/// Every query that was asked, so that queries without any score row still count.
#[derive(Clone, Debug, PartialEq)]
pub enum QueryUniverse {
    /// One query per frame slot (`query` = frame index), from the query traversals' counts.
    Frames(TraversalCounts),
    /// Query groups (`query` = position in the catalogue), from `larc.queries`.
    Groups(LocationCatalog),
}

/// Which (query, location) pairs are true matches.
#[derive(Clone, Debug, PartialEq)]
pub enum GroundTruth {
    /// Same route traversed again: frames within ±`tolerance` match. `reference` maps each query
    /// traversal to the reference traversal it is aligned with (e.g. `day_right → day_left`).
    FrameAligned {
        tolerance: u32,
        reference: BTreeMap<String, String>,
    },
    /// Equal labels match. `queries`: (query traversal, query id) → label; `locations`: one
    /// label per location id (`None`: matches nothing). A query without a label matches nothing.
    Labels {
        queries: BTreeMap<(String, u32), String>,
        locations: Vec<Option<String>>,
    },
    /// Explicit matches: (query traversal, query id) → reference (traversal, frame) list.
    Table {
        matches: BTreeMap<(String, u32), Vec<(String, u32)>>,
    },
}

impl GroundTruth {
    /// The tolerance in frames, for frame-aligned ground truth.
    pub fn tolerance(&self) -> Option<u32> {
        match self {
            GroundTruth::FrameAligned { tolerance, .. } => Some(*tolerance),
            _ => None,
        }
    }

    fn describe(&self) -> String {
        match self {
            GroundTruth::FrameAligned {
                tolerance,
                reference,
            } => {
                let pairs: Vec<String> = reference
                    .iter()
                    .map(|(q, r)| format!("{r} → {q}"))
                    .collect();
                format!("frame-aligned ±{tolerance} ({})", pairs.join(", "))
            }
            GroundTruth::Labels { .. } => "labels".to_owned(),
            GroundTruth::Table { .. } => "table".to_owned(),
        }
    }

    /// An explicit table from a match matrix image such as RTAB-Map's `samples_GT.bmp`: an
    /// uncompressed 8-bit palette BMP, row = query frame, column = reference frame, a bright
    /// pixel (grey ≥ 128) = match. Query and reference frames are 0-based row and column.
    pub fn from_match_bmp(
        bytes: &[u8],
        query_traversal: &str,
        reference_traversal: &str,
    ) -> Result<GroundTruth> {
        let (width, height, bright) = parse_bmp8(bytes)?;
        let mut matches = BTreeMap::new();
        for q in 0..height {
            let row: Vec<(String, u32)> = (0..width)
                .filter(|&r| bright[q * width + r])
                .map(|r| (reference_traversal.to_owned(), r as u32))
                .collect();
            if !row.is_empty() {
                matches.insert((query_traversal.to_owned(), q as u32), row);
            }
        }
        Ok(GroundTruth::Table { matches })
    }

    /// An explicit table from CSV text with a header naming the columns `query_traversal`,
    /// `query`, `reference_traversal`, `reference_frame` (in any order; other columns are
    /// ignored), one match per line.
    pub fn from_csv(text: &str) -> Result<GroundTruth> {
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let Some((_, header)) = lines.next() else {
            return Err(Error::BadTruth("the CSV is empty".into()));
        };
        let cols: Vec<&str> = header.split(',').map(str::trim).collect();
        let find = |name: &str| {
            cols.iter().position(|c| *c == name).ok_or_else(|| {
                Error::BadTruth(format!(
                    "the CSV header `{header}` has no column `{name}`; needed: query_traversal, query, reference_traversal, reference_frame"
                ))
            })
        };
        let (qt, q, rt, rf) = (
            find("query_traversal")?,
            find("query")?,
            find("reference_traversal")?,
            find("reference_frame")?,
        );
        let mut matches: BTreeMap<(String, u32), Vec<(String, u32)>> = BTreeMap::new();
        for (n, line) in lines {
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            let get = |i: usize| {
                fields
                    .get(i)
                    .copied()
                    .ok_or_else(|| Error::BadTruth(format!("CSV line {}: too few columns", n + 1)))
            };
            let num = |i: usize| -> Result<u32> {
                let f = get(i)?;
                f.parse().map_err(|_| {
                    Error::BadTruth(format!("CSV line {}: `{f}` is not a frame index", n + 1))
                })
            };
            matches
                .entry((get(qt)?.to_owned(), num(q)?))
                .or_default()
                .push((get(rt)?.to_owned(), num(rf)?));
        }
        Ok(GroundTruth::Table { matches })
    }
}

/// Parameters of the retrieval metrics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    /// The K of the Recall@K rows.
    pub ks: Vec<u32>,
    /// At most this many points per curve in the metric rows (the AUCs always use every
    /// point).
    pub curve_points: u32,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            ks: vec![1, 5, 10, 20],
            curve_points: 1001,
        }
    }
}

impl Params {
    /// Rejects impossible values.
    pub fn validate(&self) -> Result<()> {
        if self.ks.contains(&0) {
            return Err(Error::Params {
                param: "ks",
                problem: "Recall@0 is meaningless; K counts from 1".into(),
            });
        }
        if self.curve_points < 2 {
            return Err(Error::Params {
                param: "curve_points",
                problem: format!("{} points cannot draw a curve; use ≥ 2", self.curve_points),
            });
        }
        Ok(())
    }
}

/// Recall at one K.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecallAtK {
    pub k: u32,
    pub recall: f64,
    /// Queries whose best true match has rank ≤ K.
    pub hits: u64,
    /// All queries.
    pub queries: u64,
}

/// The retrieval metrics of one evaluation (the `--json` output of `larc metrics --scores`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RetrievalReport {
    /// Forced-choice accuracy: queries whose rank-1 location is a true match / all queries.
    pub recall_at_1: f64,
    pub recall_at_5: f64,
    pub recall_at_10: f64,
    pub recall_at_20: f64,
    /// Recall at every K of the parameters.
    pub recall_at_k: Vec<RecallAtK>,
    /// ROC AUC over all (query, location) pairs; `None` without positive or negative pairs.
    pub roc_auc: Option<f64>,
    /// Average precision of the single best matches; `None` when no query has a true match.
    pub pr_auc: Option<f64>,
    /// Largest recall at 100 % precision of the single best matches.
    pub recall_at_100p: Option<f64>,
    /// All queries: the denominator of Recall@K.
    pub queries: u64,
    /// Queries with no true match anywhere (misses for Recall@K).
    pub queries_without_match: u64,
    /// Queries without any score row (no location shares a term with them).
    pub queries_without_scores: u64,
    /// Locations `N`.
    pub locations: u64,
    /// Ground-truth tolerance in frames (frame-aligned ground truth only).
    pub tolerance: Option<u32>,
    /// How matches were decided, e.g. `frame-aligned ±2 (day_left → day_right)`.
    pub ground_truth: String,
    pub query_traversals: Vec<String>,
    pub reference_traversals: Vec<String>,
    /// Positive and negative (query, location) pairs of the ROC.
    pub positive_pairs: u64,
    pub negative_pairs: u64,
    /// The most score rows any query has: with top-K scores, Recall@K for larger K and the
    /// ROC's low-score end only see what was kept.
    pub max_rows_per_query: u64,
    /// What makes these numbers no measurement of the scores, when something does: a map of
    /// one location, ground truth under which every pair (or none) is a match, best answers
    /// decided by tie-breaks ([`evaluation_warnings`]). Absent when nothing does.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
}

/// A share of the queries above which answers decided by tie-breaks make Recall@1 a
/// measurement of the tie-break rather than of the scores.
pub const TIE_WARNING_FRACTION: f64 = 0.05;

/// Why a retrieval evaluation of `queries` queries against `locations` locations, with
/// `positives` and `negatives` true and false (query, location) pairs, measures nothing about
/// the scores: each reason says what makes the numbers meaningless. Empty when nothing does.
pub fn truth_warnings(queries: u64, locations: u64, positives: u64, negatives: u64) -> Vec<String> {
    let mut w = Vec::new();
    if queries == 0 {
        return w;
    }
    if locations < 2 {
        w.push(format!(
            "the map has {locations} location(s): every query's answer is forced (chance of a correct answer 1.0), so Recall@K says only which queries the ground truth matches to it; a map needs at least 2 locations"
        ));
    } else if negatives == 0 {
        w.push(format!(
            "every (query, location) pair is a true match ({positives} positive, 0 negative pairs; e.g. a tolerance as wide as the map): Recall@K is 1 whatever the scores, and ROC AUC is undefined"
        ));
    } else if positives == 0 {
        w.push(
            "no query has a true match: Recall@K is 0 whatever the scores (is the ground truth for these traversals?)"
                .to_owned(),
        );
    } else {
        let chance = positives as f64 / (queries as f64 * locations as f64);
        if chance >= 0.5 {
            w.push(format!(
                "a location chosen at random is a true match with probability {chance:.2} (each query matches {:.0} of the {locations} locations on average): Recall@1 near 1 says little about the scores",
                positives as f64 / queries as f64
            ));
        }
    }
    w
}

/// [`truth_warnings`] and the tie-breaks: `tie_decided` queries whose best score is shared by
/// a true match and a wrong location (their hit or miss is the tie-break's: the lowest
/// location id), out of `queries`.
pub fn evaluation_warnings(
    queries: u64,
    locations: u64,
    positives: u64,
    negatives: u64,
    tie_decided: u64,
) -> Vec<String> {
    let mut w = truth_warnings(queries, locations, positives, negatives);
    if queries > 0 && tie_decided as f64 >= TIE_WARNING_FRACTION * queries as f64 {
        w.push(format!(
            "for {tie_decided} of {queries} queries the best score is shared by a true match and a wrong location, so whether the answer is right is decided by the tie-break (the lowest location id), not by the scores (blank, uniform or tiny frames describe no place)"
        ));
    }
    w
}

/// One point of a curve.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub x: f64,
    pub y: f64,
    pub threshold: f64,
}

/// The full result: the report, both curves and the metric rows.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluation {
    pub report: RetrievalReport,
    /// (false positive rate, true positive rate) from the highest threshold down, starting at
    /// (0, 0) and ending at (1, 1): a point per distinct score, or `curve_points` of them
    /// evenly spread when there are more.
    pub roc: Vec<CurvePoint>,
    /// (recall, precision) from the highest threshold down.
    pub pr: Vec<CurvePoint>,
    /// Every number as a `metrics` row (curves decimated to `curve_points`).
    pub rows: Vec<MetricRow>,
}

struct QueryInfo {
    traversal: String,
    id: u32,
    first: u32,
    last: u32,
}

/// Computes every retrieval metric. `group` is written into the rows' `group` column (a
/// partition or setting name).
pub fn evaluate(
    scores: &[ScoreRow],
    locations: &LocationCatalog,
    universe: &QueryUniverse,
    truth: &GroundTruth,
    params: &Params,
    group: Option<&str>,
) -> Result<Evaluation> {
    evaluate_rows(scores, locations, universe, truth, params, group)
}

/// [`evaluate`] over score rows in any order, in memory: the rows are grouped by query and
/// handed to a [`RetrievalAccumulator`], and the scored pairs sorted in memory. (A scores table
/// too large for that is evaluated with the accumulator directly, its pairs sorted on disk.)
pub fn evaluate_rows<R: std::borrow::Borrow<ScoreRow>>(
    scores: impl IntoIterator<Item = R>,
    locations: &LocationCatalog,
    universe: &QueryUniverse,
    truth: &GroundTruth,
    params: &Params,
    group: Option<&str>,
) -> Result<Evaluation> {
    let truth = TruthTable::resolve(truth, locations, universe)?;
    evaluate_against(scores, locations, universe, &truth, params, group)
}

/// [`evaluate_rows`] against a resolved truth.
pub fn evaluate_against<R: std::borrow::Borrow<ScoreRow>>(
    scores: impl IntoIterator<Item = R>,
    locations: &LocationCatalog,
    universe: &QueryUniverse,
    truth: &TruthTable,
    params: &Params,
    group: Option<&str>,
) -> Result<Evaluation> {
    let mut acc = RetrievalAccumulator::new(locations, universe, truth, params)?;
    // Every row checked in row order first (the first bad row is the one reported), then the
    // rows grouped by query, each keeping its row number.
    let rows: Vec<R> = scores.into_iter().collect();
    let mut order = Vec::with_capacity(rows.len());
    for (i, r) in rows.iter().enumerate() {
        order.push((acc.check(r.borrow(), i)?, i));
    }
    order.sort_by_key(|&(q, i)| (q, i));
    let mut pairs = Vec::new();
    let mut sink = |p: ScoredPair| -> Result<()> {
        pairs.push(p);
        Ok(())
    };
    for &(_, i) in &order {
        acc.add_row(rows[i].borrow(), i, &mut sink)?;
    }
    let tally = acc.finish(&mut sink)?;
    pairs.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut groups = Vec::new();
    let count = tally.group_pairs(pairs.into_iter().map(Ok::<_, Error>), &mut |g| {
        groups.push(g);
        Ok(())
    })?;
    tally.evaluate(count, groups.into_iter().map(Ok), group)
}

/// One scored (query, location) pair of the ROC: its score and whether it is a true match.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScoredPair {
    pub score: f64,
    pub positive: bool,
}

/// The (query, location) pairs of one score in the ROC: scored pairs of equal score, and the
/// unscored pairs in the group at 0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RocGroup {
    pub score: f64,
    pub positives: u64,
    pub negatives: u64,
}

/// The retrieval metrics of a scores table read as it is stored: rows grouped by query (as
/// `larc score` writes them; a query whose rows are not together is an error naming the row),
/// one query's rows in memory at a time.
///
/// Per query it works out the ranks and true matches (Recall@K), the positives, the best answer
/// (PR), and hands each scored pair to a sink, so that the caller can sort them where they fit
/// (the ROC needs every pair in score order). Memory: the map, one query's rows and 16 bytes per
/// query for the PR curve; never the pairs.
pub struct RetrievalAccumulator<'a> {
    locations: &'a LocationCatalog,
    truth: &'a TruthTable,
    params: &'a Params,
    queries: Vec<QueryInfo>,
    q_index: QueryIndex<'a>,
    /// The query whose rows are being collected; every query before it is counted.
    open: usize,
    /// (location, score, row) of the open query.
    rows: Vec<(u32, f64, usize)>,
    next_row: usize,
    tally: Tally,
}

/// What [`RetrievalAccumulator`] counted, ready to be evaluated once the scored pairs are
/// sorted.
pub struct RetrievalTally {
    tally: Tally,
    params: Params,
    tolerance: Option<u32>,
    ground_truth: String,
    query_traversals: Vec<String>,
    reference_traversals: Vec<String>,
    locations: u64,
    queries: u64,
}

#[derive(Default)]
struct Tally {
    /// (K, queries whose best true match has rank < K).
    hits: Vec<(u32, u64)>,
    positives: u64,
    without_match: u64,
    without_scores: u64,
    max_rows: u64,
    scored_positives: u64,
    scored_negatives: u64,
    /// Each query's answer: (best score, correct), for the PR curve.
    answers: Vec<(f64, bool)>,
    /// Queries whose best score is shared by a true match and a wrong location.
    tie_decided: u64,
}

impl<'a> RetrievalAccumulator<'a> {
    /// Starts counting the queries of `universe` against `locations`, each query's true
    /// locations those of `truth` (resolved for the same queries and map).
    pub fn new(
        locations: &'a LocationCatalog,
        universe: &'a QueryUniverse,
        truth: &'a TruthTable,
        params: &'a Params,
    ) -> Result<RetrievalAccumulator<'a>> {
        params.validate()?;
        let queries = enumerate_queries(universe);
        truth.check_covers(queries.iter().map(|q| (q.traversal.as_str(), q.id)))?;
        let mut ks: Vec<u32> = [1, 5, 10, 20]
            .into_iter()
            .chain(params.ks.clone())
            .collect();
        ks.sort_unstable();
        ks.dedup();
        Ok(RetrievalAccumulator {
            locations,
            truth,
            params,
            q_index: QueryIndex::new(universe),
            queries,
            open: 0,
            rows: Vec::new(),
            next_row: 0,
            tally: Tally {
                hits: ks.into_iter().map(|k| (k, 0)).collect(),
                ..Tally::default()
            },
        })
    }

    /// Adds the next row of the table; scored pairs of queries it completes go to `pairs`.
    pub fn add<E: From<Error>>(
        &mut self,
        row: &ScoreRow,
        pairs: &mut impl FnMut(ScoredPair) -> std::result::Result<(), E>,
    ) -> std::result::Result<(), E> {
        let n = self.next_row;
        self.add_row(row, n, pairs)
    }

    /// Checks one row against the queries and the catalogue; its query's position.
    fn check(&self, s: &ScoreRow, row: usize) -> Result<usize> {
        let n = self.locations.len();
        let bad = |problem: String| Error::BadScore { row, problem };
        let q = self
            .q_index
            .find(&s.query_traversal, s.query)
            .ok_or_else(|| {
                bad(format!(
                    "query `{}` {} is not one of the queries ({})",
                    s.query_traversal,
                    s.query,
                    self.q_index.describe()
                ))
            })?;
        let span = self.locations.get(s.location).ok_or_else(|| {
            bad(format!(
                "location {} does not exist; the catalogue has {n} locations",
                s.location
            ))
        })?;
        if span.traversal != s.location_traversal || span.first_frame != s.location_frame {
            return Err(bad(format!(
                "location {} is `{}` frame {} here but `{}` frame {} in the catalogue: scores and catalogue come from different indexes",
                s.location,
                s.location_traversal,
                s.location_frame,
                span.traversal,
                span.first_frame
            )));
        }
        if !(s.score.is_finite() && s.score >= 0.0) {
            return Err(bad(format!("score {} is not finite and ≥ 0", s.score)));
        }
        Ok(q)
    }

    fn add_row<E: From<Error>>(
        &mut self,
        s: &ScoreRow,
        row: usize,
        pairs: &mut impl FnMut(ScoredPair) -> std::result::Result<(), E>,
    ) -> std::result::Result<(), E> {
        self.next_row = row + 1;
        let q = self.check(s, row)?;
        if q < self.open {
            let open = &self.queries[self.open];
            return Err(Error::BadScore {
                row,
                problem: format!(
                    "query `{}` {} comes after rows of query `{}` {}: rows must be grouped by query, as `larc score` writes them",
                    s.query_traversal, s.query, open.traversal, open.id
                ),
            }
            .into());
        }
        while self.open < q {
            self.close_open(pairs)?;
        }
        self.rows.push((s.location, s.score, row));
        Ok(())
    }

    /// Counts every query not yet counted; the scored pairs of the last ones go to `pairs`.
    pub fn finish<E: From<Error>>(
        mut self,
        pairs: &mut impl FnMut(ScoredPair) -> std::result::Result<(), E>,
    ) -> std::result::Result<RetrievalTally, E> {
        while self.open < self.queries.len() {
            self.close_open(pairs)?;
        }
        let query_traversals = unique_in_order(self.queries.iter().map(|q| &q.traversal));
        Ok(RetrievalTally {
            tally: self.tally,
            params: self.params.clone(),
            tolerance: self.truth.meta.tolerance,
            ground_truth: self.truth.meta.description.clone(),
            query_traversals,
            reference_traversals: unique_in_order(
                self.locations.spans().iter().map(|s| &s.traversal),
            ),
            locations: self.locations.len() as u64,
            queries: self.queries.len() as u64,
        })
    }

    /// Counts the open query with its rows and moves to the next.
    fn close_open<E: From<Error>>(
        &mut self,
        pairs: &mut impl FnMut(ScoredPair) -> std::result::Result<(), E>,
    ) -> std::result::Result<(), E> {
        let q = self.open;
        let Some(info) = self.queries.get(q) else {
            return Ok(());
        };
        let rows = &mut self.rows;
        rows.sort_by_key(|r| (r.0, r.2));
        if let Some(w) = rows.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(Error::BadScore {
                row: w[1].2,
                problem: format!(
                    "query `{}` {} already has a row for location {} (row {})",
                    info.traversal, info.id, w[0].0, w[0].2
                ),
            }
            .into());
        }
        // Ranks as the score stage writes them: score descending, ties by location id.
        rows.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        let m = self.truth.locations(&info.traversal, info.id);
        let t = &mut self.tally;
        t.positives += m.len() as u64;
        if m.is_empty() {
            t.without_match += 1;
        }
        if rows.is_empty() {
            t.without_scores += 1;
        }
        t.max_rows = t.max_rows.max(rows.len() as u64);
        let is_match = |loc: u32| m.binary_search(&loc).is_ok();
        if let Some(rank) = rows.iter().position(|&(loc, _, _)| is_match(loc)) {
            for (k, hits) in &mut t.hits {
                if rank < *k as usize {
                    *hits += 1;
                }
            }
        }
        for &(loc, score, _) in rows.iter() {
            let positive = is_match(loc);
            if positive {
                t.scored_positives += 1;
            } else {
                t.scored_negatives += 1;
            }
            pairs(ScoredPair { score, positive })?;
        }
        if let Some(&(loc, s, _)) = rows.first() {
            t.answers.push((s, is_match(loc)));
            let mut tied = rows.iter().take_while(|r| r.1 == s).map(|r| is_match(r.0));
            let first = tied.next().unwrap_or(false);
            if tied.any(|m| m != first) {
                t.tie_decided += 1;
            }
        }
        rows.clear();
        self.open += 1;
        Ok(())
    }
}

impl RetrievalTally {
    /// Groups scored pairs sorted by score, highest first, into [`RocGroup`]s for
    /// [`RetrievalTally::evaluate`], the unscored pairs joining the group at 0; returns the
    /// number of groups handed to `sink`.
    pub fn group_pairs<E: From<Error>>(
        &self,
        sorted: impl IntoIterator<Item = std::result::Result<ScoredPair, E>>,
        sink: &mut impl FnMut(RocGroup) -> std::result::Result<(), E>,
    ) -> std::result::Result<u64, E> {
        let t = &self.tally;
        let mut count = 0u64;
        let mut current: Option<RocGroup> = None;
        let mut last = f64::INFINITY;
        for p in sorted {
            let p = p?;
            if p.score > last {
                return Err(Error::BadScore {
                    row: 0,
                    problem: format!(
                        "scored pairs out of order ({} after {last}): they must come highest first",
                        p.score
                    ),
                }
                .into());
            }
            last = p.score;
            match &mut current {
                Some(g) if g.score == p.score => {
                    g.positives += u64::from(p.positive);
                    g.negatives += u64::from(!p.positive);
                }
                _ => {
                    if let Some(g) = current.take() {
                        sink(g)?;
                        count += 1;
                    }
                    current = Some(RocGroup {
                        score: p.score,
                        positives: u64::from(p.positive),
                        negatives: u64::from(!p.positive),
                    });
                }
            }
        }
        let pairs = self.queries * self.locations;
        let negatives = pairs - t.positives;
        let unscored_pos = t.positives.saturating_sub(t.scored_positives);
        let unscored_neg = negatives.saturating_sub(t.scored_negatives);
        if unscored_pos + unscored_neg > 0 {
            match &mut current {
                Some(g) if g.score == 0.0 => {
                    g.positives += unscored_pos;
                    g.negatives += unscored_neg;
                }
                _ => {
                    if let Some(g) = current.take() {
                        sink(g)?;
                        count += 1;
                    }
                    current = Some(RocGroup {
                        score: 0.0,
                        positives: unscored_pos,
                        negatives: unscored_neg,
                    });
                }
            }
        }
        if let Some(g) = current {
            sink(g)?;
            count += 1;
        }
        Ok(count)
    }

    /// Every metric, from the `count` groups [`RetrievalTally::group_pairs`] made, in its order.
    pub fn evaluate<E: From<Error>>(
        self,
        count: u64,
        groups: impl IntoIterator<Item = std::result::Result<RocGroup, E>>,
        group: Option<&str>,
    ) -> std::result::Result<Evaluation, E> {
        let mut t = self.tally;
        let q_total = self.queries;
        let with_match = q_total - t.without_match;
        let negatives = q_total * self.locations - t.positives;
        let hits = |k: u32| t.hits.iter().find(|h| h.0 == k).map_or(0, |h| h.1);
        let recall = |k: u32| -> RecallAtK {
            let hits = hits(k);
            RecallAtK {
                k,
                recall: ratio(hits, q_total),
                hits,
                queries: q_total,
            }
        };
        let (roc, roc_auc) = roc_curve(
            count,
            groups,
            t.positives,
            negatives,
            self.params.curve_points as usize,
        )?;
        let (pr, pr_auc, recall_at_100p) = pr_curve(&mut t.answers, with_match);
        let report = RetrievalReport {
            recall_at_1: recall(1).recall,
            recall_at_5: recall(5).recall,
            recall_at_10: recall(10).recall,
            recall_at_20: recall(20).recall,
            recall_at_k: self.params.ks.iter().map(|&k| recall(k)).collect(),
            roc_auc,
            pr_auc,
            recall_at_100p,
            queries: q_total,
            queries_without_match: t.without_match,
            queries_without_scores: t.without_scores,
            locations: self.locations,
            tolerance: self.tolerance,
            ground_truth: self.ground_truth,
            query_traversals: self.query_traversals,
            reference_traversals: self.reference_traversals,
            positive_pairs: t.positives,
            negative_pairs: negatives,
            max_rows_per_query: t.max_rows,
            warnings: evaluation_warnings(
                q_total,
                self.locations,
                t.positives,
                negatives,
                t.tie_decided,
            ),
        };
        let rows = metric_rows(&report, &roc, &pr, &self.params, group);
        Ok(Evaluation {
            report,
            roc,
            pr,
            rows,
        })
    }
}

fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 { 0.0 } else { a as f64 / b as f64 }
}

fn unique_in_order<'a>(items: impl Iterator<Item = &'a String>) -> Vec<String> {
    let mut seen = BTreeSet::new();
    items
        .filter(|t| seen.insert((*t).clone()))
        .cloned()
        .collect()
}

fn enumerate_queries(universe: &QueryUniverse) -> Vec<QueryInfo> {
    match universe {
        QueryUniverse::Frames(counts) => counts
            .iter()
            .flat_map(|(t, &c)| {
                (0..c).map(move |f| QueryInfo {
                    traversal: t.clone(),
                    id: f,
                    first: f,
                    last: f,
                })
            })
            .collect(),
        QueryUniverse::Groups(cat) => cat
            .spans()
            .iter()
            .enumerate()
            .map(|(i, s)| QueryInfo {
                traversal: s.traversal.clone(),
                id: i as u32,
                first: s.first_frame,
                last: s.last_frame,
            })
            .collect(),
    }
}

// The resolution of a truth table lives beside the matching it shares with these metrics, so
// that the table itself (`truth.rs`) depends on nothing here.
impl TruthTable {
    /// The true locations of every query of `universe` among `locations` under `truth`.
    pub fn resolve(
        truth: &GroundTruth,
        locations: &LocationCatalog,
        universe: &QueryUniverse,
    ) -> Result<TruthTable> {
        let rows = resolve_rows(locations, universe, truth)?;
        let description = truth.description();
        let meta = TruthMeta {
            caption: description.clone(),
            description,
            tolerance: truth.tolerance(),
            settings: settings_of(truth),
        };
        Ok(TruthTable::new(meta, rows))
    }

    /// Checks that the table has a row for every query of `queries` (traversal, id), so that
    /// a table resolved for other queries is refused instead of counting them as unmatched.
    pub(crate) fn check_covers<'q>(
        &self,
        mut queries: impl Iterator<Item = (&'q str, u32)>,
    ) -> Result<()> {
        match queries.find(|(t, q)| self.row(t, *q).is_none()) {
            None => Ok(()),
            Some((t, q)) => Err(Error::BadTruth(format!(
                "the ground truth has no row for query `{t}` {q}: it was resolved for other queries ({} rows)",
                self.rows().len()
            ))),
        }
    }
}

/// Each query traversal's reference traversal: the frame alignment's, or for a table of
/// matches the traversal of each query traversal's first match. Labels have none.
fn settings_of(truth: &GroundTruth) -> BTreeMap<String, String> {
    match truth {
        GroundTruth::FrameAligned { reference, .. } => reference.clone(),
        GroundTruth::Table { matches } => {
            let mut own = BTreeMap::new();
            for ((qt, _), refs) in matches {
                if let Some((rt, _)) = refs.first() {
                    own.entry(qt.clone()).or_insert_with(|| rt.clone());
                }
            }
            own
        }
        GroundTruth::Labels { .. } => BTreeMap::new(),
    }
}

/// Every query of `universe` with its true locations among `locations`, as
/// [`TruthTable::resolve`] hands them to every metric.
pub(crate) fn resolve_rows(
    locations: &LocationCatalog,
    universe: &QueryUniverse,
    truth: &GroundTruth,
) -> Result<Vec<TruthRow>> {
    let queries = enumerate_queries(universe);
    let matcher = Matcher::new(truth, locations, &queries)?;
    let mut buf = Vec::new();
    Ok(queries
        .iter()
        .enumerate()
        .map(|(q, info)| TruthRow {
            query_traversal: info.traversal.clone(),
            query: info.id,
            first_frame: info.first,
            last_frame: info.last,
            locations: matcher.matches(q, info, &mut buf).to_vec(),
        })
        .collect())
}

impl GroundTruth {
    /// In words, as the metrics' `ground_truth` field says it.
    pub fn description(&self) -> String {
        self.describe()
    }
}

/// (query traversal, query id) → position in the query list.
enum QueryIndex<'a> {
    Frames(BTreeMap<&'a str, (usize, u32)>),
    Groups(&'a LocationCatalog),
}

impl<'a> QueryIndex<'a> {
    fn new(universe: &'a QueryUniverse) -> Self {
        match universe {
            QueryUniverse::Frames(counts) => {
                let mut offset = 0usize;
                let mut m = BTreeMap::new();
                for (t, &c) in counts {
                    m.insert(t.as_str(), (offset, c));
                    offset += c as usize;
                }
                QueryIndex::Frames(m)
            }
            QueryUniverse::Groups(cat) => QueryIndex::Groups(cat),
        }
    }

    fn find(&self, traversal: &str, id: u32) -> Option<usize> {
        match self {
            QueryIndex::Frames(m) => m
                .get(traversal)
                .filter(|(_, c)| id < *c)
                .map(|(o, _)| o + id as usize),
            QueryIndex::Groups(cat) => cat
                .get(id)
                .filter(|s| s.traversal == traversal)
                .map(|_| id as usize),
        }
    }

    fn describe(&self) -> String {
        match self {
            QueryIndex::Frames(m) => {
                let v: Vec<String> = m
                    .iter()
                    .map(|(t, (_, c))| format!("`{t}` frames 0..{c}"))
                    .collect();
                v.join(", ")
            }
            QueryIndex::Groups(cat) => format!("{} query groups", cat.len()),
        }
    }
}

/// Locations of one traversal sorted by first frame, for interval look-ups.
struct SpanIndex {
    /// (first, last, location id), by first frame.
    spans: Vec<(u32, u32, u32)>,
    max_len: u32,
}

impl SpanIndex {
    fn by_traversal(locations: &LocationCatalog) -> HashMap<&str, SpanIndex> {
        let mut m: HashMap<&str, SpanIndex> = HashMap::new();
        for (id, s) in locations.spans().iter().enumerate() {
            let e = m.entry(s.traversal.as_str()).or_insert(SpanIndex {
                spans: Vec::new(),
                max_len: 0,
            });
            e.spans.push((s.first_frame, s.last_frame, id as u32));
            e.max_len = e
                .max_len
                .max(s.last_frame.saturating_sub(s.first_frame) + 1);
        }
        for e in m.values_mut() {
            e.spans.sort_unstable();
        }
        m
    }

    /// Locations with a frame within `k` of frames `a..=b`.
    fn near(&self, a: u32, b: u32, k: u32, out: &mut Vec<u32>) {
        let lo = a
            .saturating_sub(k)
            .saturating_sub(self.max_len.saturating_sub(1));
        let hi = b.saturating_add(k);
        let start = self.spans.partition_point(|s| s.0 < lo);
        let end = self.spans.partition_point(|s| s.0 <= hi);
        out.extend(
            self.spans[start..end]
                .iter()
                .filter(|s| u64::from(s.1) + u64::from(k) >= u64::from(a))
                .map(|s| s.2),
        );
    }
}

/// The true matches of each query, as sorted location ids.
enum Matcher<'a> {
    Frames {
        k: u32,
        by_traversal: HashMap<&'a str, SpanIndex>,
        reference: &'a BTreeMap<String, String>,
    },
    Labels {
        by_label: HashMap<&'a str, Vec<u32>>,
        queries: &'a BTreeMap<(String, u32), String>,
    },
    Table(Vec<Vec<u32>>),
}

impl<'a> Matcher<'a> {
    fn new(
        truth: &'a GroundTruth,
        locations: &'a LocationCatalog,
        queries: &[QueryInfo],
    ) -> Result<Matcher<'a>> {
        match truth {
            GroundTruth::FrameAligned {
                tolerance,
                reference,
            } => {
                let by_traversal = SpanIndex::by_traversal(locations);
                for q in unique_in_order(queries.iter().map(|q| &q.traversal)) {
                    let r = reference.get(&q).ok_or_else(|| {
                        Error::BadTruth(format!(
                            "query traversal `{q}` has no reference traversal; frame-aligned ground truth maps {}",
                            if reference.is_empty() {
                                "nothing".to_owned()
                            } else {
                                reference
                                    .iter()
                                    .map(|(a, b)| format!("`{a}` → `{b}`"))
                                    .collect::<Vec<_>>()
                                    .join(", ")
                            }
                        ))
                    })?;
                    if !by_traversal.contains_key(r.as_str()) {
                        return Err(Error::BadTruth(format!(
                            "reference traversal `{r}` of query traversal `{q}` has no location in the index"
                        )));
                    }
                }
                Ok(Matcher::Frames {
                    k: *tolerance,
                    by_traversal,
                    reference,
                })
            }
            GroundTruth::Labels {
                queries: qlabels,
                locations: llabels,
            } => {
                if llabels.len() != locations.len() {
                    return Err(Error::BadTruth(format!(
                        "{} location labels for {} locations",
                        llabels.len(),
                        locations.len()
                    )));
                }
                let mut by_label: HashMap<&str, Vec<u32>> = HashMap::new();
                for (j, l) in llabels.iter().enumerate() {
                    if let Some(l) = l {
                        by_label.entry(l.as_str()).or_default().push(j as u32);
                    }
                }
                Ok(Matcher::Labels {
                    by_label,
                    queries: qlabels,
                })
            }
            GroundTruth::Table { matches } => {
                let by_traversal = SpanIndex::by_traversal(locations);
                let lists = queries
                    .iter()
                    .map(|q| {
                        let mut out = Vec::new();
                        if let Some(frames) = matches.get(&(q.traversal.clone(), q.id)) {
                            for (t, f) in frames {
                                if let Some(ix) = by_traversal.get(t.as_str()) {
                                    ix.near(*f, *f, 0, &mut out);
                                }
                            }
                        }
                        out.sort_unstable();
                        out.dedup();
                        out
                    })
                    .collect();
                Ok(Matcher::Table(lists))
            }
        }
    }

    /// The sorted true matches of query `q`; `buf` holds computed lists.
    fn matches<'b>(&'b self, q: usize, info: &QueryInfo, buf: &'b mut Vec<u32>) -> &'b [u32] {
        match self {
            Matcher::Frames {
                k,
                by_traversal,
                reference,
            } => {
                buf.clear();
                if let Some(ix) = reference
                    .get(&info.traversal)
                    .and_then(|r| by_traversal.get(r.as_str()))
                {
                    ix.near(info.first, info.last, *k, buf);
                }
                buf.sort_unstable();
                buf
            }
            Matcher::Labels { by_label, queries } => queries
                .get(&(info.traversal.clone(), info.id))
                .and_then(|l| by_label.get(l.as_str()))
                .map_or(&[], |v| v.as_slice()),
            Matcher::Table(lists) => lists.get(q).map_or(&[], |v| v.as_slice()),
        }
    }
}

/// ROC points and exact AUC from the `count` score groups, highest score first (the unscored
/// pairs already in the group at 0, see [`RetrievalTally::group_pairs`]). The curve has a point
/// per group after the origin; when that is more than `max` points, `max` of them evenly spread
/// by index (the first and last always), chosen as the groups stream by.
fn roc_curve<E>(
    count: u64,
    groups: impl IntoIterator<Item = std::result::Result<RocGroup, E>>,
    positives: u64,
    negatives: u64,
    max: usize,
) -> std::result::Result<(Vec<CurvePoint>, Option<f64>), E> {
    // Point j (0 = the origin) is kept when it is the next of the evenly spread indices.
    let last = count;
    let spread = count + 1 > max as u64;
    let wanted = |i: u64| {
        if spread {
            (u128::from(i) * u128::from(last) / (max as u128 - 1)) as u64
        } else {
            i
        }
    };
    let mut next = 0u64;
    let mut points = Vec::new();
    let mut keep = |j: u64, p: CurvePoint| {
        if j == wanted(next) {
            points.push(p);
            next += 1;
        }
    };
    keep(
        0,
        CurvePoint {
            x: 0.0,
            y: 0.0,
            threshold: f64::INFINITY,
        },
    );
    // 2 · Σ_g pos_g · (negatives below g + ½ negatives in g): exact in integers.
    let mut twice_area: u128 = 0;
    let (mut tp, mut fp) = (0u64, 0u64);
    for (j, g) in groups.into_iter().enumerate() {
        let g = g?;
        let neg_below = negatives.saturating_sub(fp + g.negatives);
        twice_area +=
            u128::from(g.positives) * (2 * u128::from(neg_below) + u128::from(g.negatives));
        tp += g.positives;
        fp += g.negatives;
        keep(
            j as u64 + 1,
            CurvePoint {
                x: ratio(fp, negatives),
                y: ratio(tp, positives),
                threshold: g.score,
            },
        );
    }
    let auc = (positives > 0 && negatives > 0)
        .then(|| twice_area as f64 / (2.0 * positives as f64 * negatives as f64));
    Ok((points, auc))
}

/// PR points of the single best matches, average precision and recall at 100 % precision.
fn pr_curve(
    answers: &mut [(f64, bool)],
    with_match: u64,
) -> (Vec<CurvePoint>, Option<f64>, Option<f64>) {
    answers.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut points = Vec::new();
    let (mut tp, mut accepted) = (0u64, 0u64);
    let mut ap = 0.0;
    let mut last_recall = 0.0;
    let mut at_100p = 0.0;
    let mut perfect = true;
    let mut i = 0;
    while i < answers.len() {
        let s = answers[i].0;
        while i < answers.len() && answers[i].0 == s {
            tp += u64::from(answers[i].1);
            accepted += 1;
            i += 1;
        }
        let precision = ratio(tp, accepted);
        let recall = ratio(tp, with_match);
        ap += (recall - last_recall) * precision;
        last_recall = recall;
        perfect &= tp == accepted;
        if perfect {
            at_100p = recall;
        }
        points.push(CurvePoint {
            x: recall,
            y: precision,
            threshold: s,
        });
    }
    if with_match == 0 {
        return (points, None, None);
    }
    (points, Some(ap), Some(at_100p))
}

fn decimate(points: &[CurvePoint], max: usize) -> Vec<CurvePoint> {
    if points.len() <= max {
        return points.to_vec();
    }
    let last = points.len() - 1;
    (0..max).map(|i| points[i * last / (max - 1)]).collect()
}

fn metric_rows(
    r: &RetrievalReport,
    roc: &[CurvePoint],
    pr: &[CurvePoint],
    params: &Params,
    group: Option<&str>,
) -> Vec<MetricRow> {
    let base = MetricRow {
        group: group.map(str::to_owned),
        query_traversal: Some(r.query_traversals.join(",")),
        reference: Some(r.reference_traversals.join(",")),
        tolerance: r.tolerance.map(|t| t as i32),
        ..MetricRow::default()
    };
    let row = |metric: &str, value: f64| MetricRow {
        metric: metric.to_owned(),
        value,
        ..base.clone()
    };
    let mut rows = Vec::new();
    for rk in &r.recall_at_k {
        rows.push(MetricRow {
            k: Some(rk.k),
            numerator: Some(rk.hits),
            denominator: Some(rk.queries),
            note: Some(format!(
                "{}queries whose best true match ranks ≤ {} / all queries; {} queries without a match count as misses ({})",
                if rk.k == 1 { "forced-choice accuracy: " } else { "" },
                rk.k,
                r.queries_without_match,
                r.ground_truth
            )),
            ..row("recall_at_k", rk.recall)
        });
    }
    let undefined = |what: &str| format!("undefined: {what}");
    rows.push(MetricRow {
        numerator: Some(r.positive_pairs),
        denominator: Some(r.positive_pairs + r.negative_pairs),
        note: Some(match r.roc_auc {
            Some(_) => format!(
                "over all {} × {} (query, location) pairs: {} positive, {} negative; pairs without a score row score 0; ties count ½",
                r.queries, r.locations, r.positive_pairs, r.negative_pairs
            ),
            None => undefined("needs both positive and negative pairs"),
        }),
        ..row("roc_auc", r.roc_auc.unwrap_or(f64::NAN))
    });
    let with_match = r.queries - r.queries_without_match;
    let answered = r.queries - r.queries_without_scores;
    rows.push(MetricRow {
        numerator: Some(answered),
        denominator: Some(with_match),
        note: Some(match r.pr_auc {
            Some(_) => format!(
                "average precision of each query's rank-1 location ({answered} answered queries); recall's denominator: {with_match} queries with a true match"
            ),
            None => undefined("no query has a true match"),
        }),
        ..row("pr_auc", r.pr_auc.unwrap_or(f64::NAN))
    });
    rows.push(MetricRow {
        denominator: Some(with_match),
        note: Some(
            "largest recall of rank-1 answers at which every accepted answer is correct".into(),
        ),
        ..row("recall_at_100p", r.recall_at_100p.unwrap_or(f64::NAN))
    });
    rows.push(MetricRow {
        numerator: Some(r.queries_without_match),
        denominator: Some(r.queries),
        note: Some(format!(
            "{} queries without a match ({})",
            r.queries_without_match, r.ground_truth
        )),
        ..row("queries_without_match", r.queries_without_match as f64)
    });
    rows.push(MetricRow {
        numerator: Some(r.queries_without_scores),
        denominator: Some(r.queries),
        note: Some("queries without any score row".into()),
        ..row("queries_without_scores", r.queries_without_scores as f64)
    });
    rows.push(MetricRow {
        denominator: Some(r.locations),
        note: Some("queries asked, against this many locations".into()),
        ..row("queries", r.queries as f64)
    });
    let max = params.curve_points as usize;
    for p in decimate(roc, max) {
        rows.push(MetricRow {
            x: Some(p.x),
            y: Some(p.y),
            note: Some("x = false positive rate, y = true positive rate, value = threshold".into()),
            ..row("roc_curve", p.threshold)
        });
    }
    for p in decimate(pr, max) {
        rows.push(MetricRow {
            x: Some(p.x),
            y: Some(p.y),
            note: Some("x = recall, y = precision of rank-1 answers, value = threshold".into()),
            ..row("pr_curve", p.threshold)
        });
    }
    rows
}

/// Labels naming each location's frame range (`"10-19"`): for frame-aligned traversals
/// grouped alike (e.g. `window:10` of `day_left` as locations and of `day_right` as queries),
/// equal labels are the same place, which is what [`kidnap_partition`] needs.
pub fn frame_range_labels(catalog: &LocationCatalog) -> Vec<String> {
    catalog
        .spans()
        .iter()
        .map(|s| format!("{}-{}", s.first_frame, s.last_frame))
        .collect()
}

/// The forced-choice result of one partition (thesis §3.2: one set of locations known, the
/// other used as queries).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KidnapPartition {
    pub partition: String,
    /// Query groups whose best-scoring location has the query's label.
    pub correct: u64,
    pub queries: u64,
    /// `correct / queries` (Recall@1).
    pub accuracy: f64,
    /// Correct choices expected by choosing at random: `Σ_q (locations with q's label) / N`
    /// (the thesis' "only 4 of 32 would have matched randomly").
    pub chance_correct: f64,
    /// ROC AUC over all (query group, location) pairs.
    pub roc_auc: Option<f64>,
    pub queries_without_match: u64,
    pub locations: u64,
    /// What makes the partition's numbers meaningless, when something does (a partition of
    /// one location: a forced choice among one is no choice).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
}

/// All partitions and their total.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KidnapReport {
    pub partitions: Vec<KidnapPartition>,
    pub correct: u64,
    pub queries: u64,
    pub accuracy: f64,
    pub chance_correct: f64,
    /// The partitions' warnings, each named by its partition.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
}

/// Forced choice of one partition: scores of query groups (`queries`, as in `larc.queries`)
/// against location groups, a match when labels are equal (`location_labels[j]`,
/// `query_labels[q]`, by position; use the catalogues' labels when the groups are named after
/// their place). Returns the partition's numbers, its metric rows (`group` = the partition)
/// and the truth they counted against.
pub fn kidnap_partition(
    partition: &str,
    scores: &[ScoreRow],
    locations: &LocationCatalog,
    queries: &LocationCatalog,
    location_labels: &[String],
    query_labels: &[String],
) -> Result<(KidnapPartition, Vec<MetricRow>, TruthTable)> {
    if query_labels.len() != queries.len() {
        return Err(Error::BadTruth(format!(
            "{} query labels for {} query groups",
            query_labels.len(),
            queries.len()
        )));
    }
    let truth = GroundTruth::Labels {
        queries: queries
            .spans()
            .iter()
            .zip(query_labels)
            .enumerate()
            .map(|(i, (s, l))| ((s.traversal.clone(), i as u32), l.clone()))
            .collect(),
        locations: location_labels.iter().cloned().map(Some).collect(),
    };
    let universe = QueryUniverse::Groups(queries.clone());
    let truth = TruthTable::resolve(&truth, locations, &universe)?;
    let eval = evaluate_against(
        scores,
        locations,
        &universe,
        &truth,
        &Params::default(),
        Some(partition),
    )?;
    let n = locations.len() as f64;
    let chance_correct = query_labels
        .iter()
        .map(|l| location_labels.iter().filter(|x| *x == l).count() as f64 / n)
        .sum();
    let r = &eval.report;
    let hits = r.recall_at_k.first().map_or(0, |x| x.hits);
    let result = KidnapPartition {
        partition: partition.to_owned(),
        correct: hits,
        queries: r.queries,
        accuracy: r.recall_at_1,
        chance_correct,
        roc_auc: r.roc_auc,
        queries_without_match: r.queries_without_match,
        locations: r.locations,
        warnings: r.warnings.clone(),
    };
    let mut rows = eval.rows;
    rows.push(MetricRow {
        metric: "kidnap_chance_correct".into(),
        value: chance_correct,
        group: Some(partition.to_owned()),
        denominator: Some(r.queries),
        note: Some("correct forced choices expected at random".into()),
        ..MetricRow::default()
    });
    Ok((result, rows, truth))
}

/// The totals over partitions (thesis: 19 of 32 correct over both partitions).
pub fn kidnap(partitions: Vec<KidnapPartition>) -> (KidnapReport, Vec<MetricRow>) {
    let correct = partitions.iter().map(|p| p.correct).sum();
    let queries = partitions.iter().map(|p| p.queries).sum();
    let chance_correct = partitions.iter().map(|p| p.chance_correct).sum();
    let warnings = partitions
        .iter()
        .flat_map(|p| {
            p.warnings
                .iter()
                .map(move |w| format!("partition {}: {w}", p.partition))
        })
        .collect();
    let report = KidnapReport {
        correct,
        queries,
        accuracy: ratio(correct, queries),
        chance_correct,
        partitions,
        warnings,
    };
    let rows = vec![MetricRow {
        metric: "kidnap_accuracy".into(),
        value: report.accuracy,
        group: Some("all partitions".into()),
        numerator: Some(correct),
        denominator: Some(queries),
        note: Some(format!(
            "correct forced choices over {} partitions; {chance_correct:.1} expected at random",
            report.partitions.len()
        )),
        ..MetricRow::default()
    }];
    (report, rows)
}

/// An uncompressed 8-bit palette BMP: (width, height, bright pixels row-major top row first).
fn parse_bmp8(b: &[u8]) -> Result<(usize, usize, Vec<bool>)> {
    let bad = |p: &str| Error::BadTruth(format!("match matrix BMP: {p}"));
    let u32_at = |o: usize| -> Result<u32> {
        b.get(o..o + 4)
            .and_then(|s| s.try_into().ok())
            .map(u32::from_le_bytes)
            .ok_or_else(|| bad("file too short"))
    };
    let u16_at = |o: usize| -> Result<u16> {
        b.get(o..o + 2)
            .and_then(|s| s.try_into().ok())
            .map(u16::from_le_bytes)
            .ok_or_else(|| bad("file too short"))
    };
    if b.get(0..2) != Some(b"BM") {
        return Err(bad("does not start with `BM`"));
    }
    let data = u32_at(10)? as usize;
    let header = u32_at(14)? as usize;
    let width = u32_at(18)? as i32;
    let height = u32_at(22)? as i32;
    let bits = u16_at(28)?;
    let compression = u32_at(30)?;
    if bits != 8 || compression != 0 {
        return Err(bad(&format!(
            "{bits} bits per pixel, compression {compression}; only uncompressed 8-bit palette images are read"
        )));
    }
    if width <= 0 || height == 0 {
        return Err(bad("zero or negative width or zero height"));
    }
    // An 8-bit image has at most 256 palette entries, whatever the header says.
    let colours = match u32_at(46)? {
        0 => 256,
        c => (c as usize).min(256),
    };
    let palette = 14 + header;
    let grey: Vec<bool> = (0..colours)
        .map(|i| {
            let p = b.get(palette + 4 * i..palette + 4 * i + 3);
            p.is_some_and(|p| (u32::from(p[0]) + u32::from(p[1]) + u32::from(p[2])) >= 3 * 128)
        })
        .collect();
    let (w, h) = (width as usize, height.unsigned_abs() as usize);
    let stride = w.div_ceil(4) * 4;
    // The header's size is checked against the file before anything is sized by it: every
    // row of `w` pixels is stored (padded to 4 bytes) after `data`.
    let needed = stride
        .checked_mul(h - 1)
        .and_then(|n| n.checked_add(w))
        .and_then(|n| n.checked_add(data));
    if needed.is_none_or(|n| n > b.len()) {
        return Err(bad(&format!(
            "the header declares {w}×{h} pixels from byte {data}, but the file has {} bytes: it is truncated or the header is wrong",
            b.len()
        )));
    }
    let mut out = vec![false; w * h];
    for r in 0..h {
        // Positive height: rows are stored bottom-up.
        let stored = if height > 0 { h - 1 - r } else { r };
        let row = b
            .get(data + stored * stride..data + stored * stride + w)
            .ok_or_else(|| bad("pixel data too short"))?;
        for (c, &v) in row.iter().enumerate() {
            out[r * w + c] = grey.get(usize::from(v)).copied().unwrap_or(false);
        }
    }
    Ok((w, h, out))
}
