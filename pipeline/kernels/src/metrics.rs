//! `larc metrics`: LA-R retrieval metrics of scores and LA-RC route metrics of posteriors,
//! against the ground truth of a run (frame-aligned, a match matrix, a CSV of matches, labels).

use crate::batches::READ_BATCH;
use crate::score::{ScoresTable, open_scores};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use larc_schemas::location_index::LocationCatalog;
use larc_schemas::metrics::MetricRow;
use larc_schemas::scores::{self};
use larc_schemas::{Table, TraversalCounts, posteriors};

use larc_io::tables::TableReader;

/// How query traversals are aligned with reference traversals, for frame-aligned ground truth:
/// explicit `query=reference` pairs, else every query traversal against the only reference
/// traversal.
pub fn settings(
    explicit: &[(String, String)],
    queries: &TraversalCounts,
    catalog: &LocationCatalog,
) -> anyhow::Result<BTreeMap<String, String>> {
    if !explicit.is_empty() {
        return Ok(explicit.iter().cloned().collect());
    }
    let refs: std::collections::BTreeSet<&str> = catalog
        .spans()
        .iter()
        .map(|s| s.traversal.as_str())
        .collect();
    match refs.len() {
        1 => {
            let r = refs
                .iter()
                .next()
                .map(|s| (*s).to_owned())
                .unwrap_or_default();
            Ok(queries.keys().map(|q| (q.clone(), r.clone())).collect())
        }
        _ => bail!(
            "the map has several reference traversals ({}); say which one each query traversal follows with --setting QUERY=REFERENCE",
            refs.into_iter().collect::<Vec<_>>().join(", ")
        ),
    }
}

/// Parses `query=reference`.
pub fn parse_setting(text: &str) -> anyhow::Result<(String, String)> {
    let (q, r) = text
        .split_once('=')
        .with_context(|| format!("`{text}` is not QUERY=REFERENCE"))?;
    Ok((q.trim().to_owned(), r.trim().to_owned()))
}

/// The ground truth of a metrics run.
#[derive(Clone, Debug)]
pub enum TruthSpec {
    /// Same route again, ±tolerance frames.
    FrameAligned {
        tolerance: u32,
        settings: Vec<(String, String)>,
    },
    /// A match matrix image such as RTAB-Map's `samples_GT.bmp` (row = query, column = reference).
    MatchBmp(PathBuf),
    /// A CSV of matches: query_traversal, query, reference_traversal, reference_frame.
    MatchCsv(PathBuf),
    /// Equal location and query labels match.
    Labels,
}

fn truth_for(
    spec: &TruthSpec,
    t: &ScoresTable,
) -> anyhow::Result<larc_metrics::retrieval::GroundTruth> {
    use larc_metrics::retrieval::GroundTruth;
    Ok(match spec {
        TruthSpec::FrameAligned {
            tolerance,
            settings: s,
        } => GroundTruth::FrameAligned {
            tolerance: *tolerance,
            reference: settings(s, &t.provenance.traversals, &t.locations)?,
        },
        TruthSpec::MatchBmp(path) | TruthSpec::MatchCsv(path) => {
            match_table(spec, path, &t.provenance.traversals, &t.locations)?
        }
        TruthSpec::Labels => GroundTruth::Labels {
            queries: match &t.queries {
                Some(q) => q
                    .spans()
                    .iter()
                    .enumerate()
                    .filter_map(|(i, s)| {
                        s.label
                            .clone()
                            .map(|l| ((s.traversal.clone(), i as u32), l))
                    })
                    .collect(),
                None => bail!("label ground truth needs group queries (score with --query group)"),
            },
            locations: t
                .locations
                .spans()
                .iter()
                .map(|s| s.label.clone())
                .collect(),
        },
    })
}

/// The matches of a match matrix image or a CSV (`spec` is one of those, read from `path`),
/// read the same way for the retrieval and the route metrics. A match matrix needs one query
/// and one reference traversal: its rows and columns are their frames.
fn match_table(
    spec: &TruthSpec,
    path: &Path,
    queries: &TraversalCounts,
    catalog: &LocationCatalog,
) -> anyhow::Result<larc_metrics::retrieval::GroundTruth> {
    use larc_metrics::retrieval::GroundTruth;
    if let TruthSpec::MatchCsv(_) = spec {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        return GroundTruth::from_csv(&text).with_context(|| path.display().to_string());
    }
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let q = single(&queries.keys().cloned().collect::<Vec<_>>(), "query")?;
    let r = single(
        &catalog
            .spans()
            .iter()
            .map(|s| s.traversal.clone())
            .collect::<Vec<_>>(),
        "reference",
    )?;
    GroundTruth::from_match_bmp(&bytes, &q, &r)
        .with_context(|| format!("{}: not a match matrix", path.display()))
}

fn single(names: &[String], role: &str) -> anyhow::Result<String> {
    let mut uniq: Vec<&String> = names.iter().collect();
    uniq.sort();
    uniq.dedup();
    match uniq.as_slice() {
        [one] => Ok((*one).clone()),
        _ => bail!(
            "a match matrix needs exactly one {role} traversal, found {}",
            uniq.len()
        ),
    }
}

/// The ground truth the metrics of a scores table use, per query: written by the metrics
/// stage as `ground_truth.json` of a run, so that the report draws the metrics' truth instead
/// of rebuilding it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct QueryTruth {
    /// In words, as the metrics say it (`frame-aligned ±2 (day_left → day_right)`, `table`, …).
    pub description: String,
    /// The tolerance in frames, for frame-aligned ground truth.
    pub tolerance: Option<u32>,
    /// Every query of the table, with its true locations.
    pub queries: Vec<larc_metrics::retrieval::TrueMatches>,
}

/// The ground truth in words for a figure's caption: `frame-aligned ±2 frames along day_left`
/// (one query traversal), `the matches of samples_GT.bmp`, `equal labels`.
fn describe(
    spec: &TruthSpec,
    truth: &larc_metrics::retrieval::GroundTruth,
    queries: &TraversalCounts,
) -> String {
    use larc_metrics::retrieval::GroundTruth;
    match (spec, truth) {
        (TruthSpec::MatchBmp(p) | TruthSpec::MatchCsv(p), _) => format!(
            "the matches of {}",
            p.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        ),
        (_, GroundTruth::Labels { .. }) => "equal labels".to_owned(),
        (
            _,
            GroundTruth::FrameAligned {
                tolerance,
                reference,
            },
        ) if queries.len() == 1 => match queries.keys().next().and_then(|q| reference.get(q)) {
            Some(r) => format!("frame-aligned ±{tolerance} frames along {r}"),
            None => truth.description(),
        },
        _ => truth.description(),
    }
}

/// The ground truth of the queries of a scores table under `spec` (its catalogues only are
/// read, not its rows).
pub fn query_truth(scores_path: &Path, spec: &TruthSpec) -> anyhow::Result<QueryTruth> {
    let (t, _) = open_scores(scores_path)?;
    let truth = truth_for(spec, &t)?;
    let universe = match &t.queries {
        Some(q) => larc_metrics::retrieval::QueryUniverse::Groups(q.clone()),
        None => larc_metrics::retrieval::QueryUniverse::Frames(t.provenance.traversals.clone()),
    };
    let queries = larc_metrics::retrieval::true_matches(&t.locations, &universe, &truth)
        .with_context(|| scores_path.display().to_string())?;
    Ok(QueryTruth {
        description: describe(spec, &truth, &t.provenance.traversals),
        tolerance: truth.tolerance(),
        queries,
    })
}

/// LA-R metrics of a scores table.
pub fn retrieval_metrics(
    scores_path: &Path,
    spec: &TruthSpec,
    params: &larc_metrics::retrieval::Params,
) -> anyhow::Result<(larc_metrics::retrieval::RetrievalReport, Vec<MetricRow>)> {
    let (t, mut reader) = open_scores(scores_path)?;
    let truth = truth_for(spec, &t)?;
    let universe = match &t.queries {
        Some(q) => larc_metrics::retrieval::QueryUniverse::Groups(q.clone()),
        None => larc_metrics::retrieval::QueryUniverse::Frames(t.provenance.traversals.clone()),
    };
    // Rows a batch at a time, one query's rows in memory; the scored pairs of the ROC are
    // sorted on disk, so that memory follows the map, not the scores table.
    let origin = reader.origin();
    let mut acc =
        larc_metrics::retrieval::RetrievalAccumulator::new(&t.locations, &universe, &truth, params)
            .with_context(|| origin.clone())?;
    let mut pairs = crate::spill::PairSort::new();
    let mut push = |p| pairs.push(p);
    for batch in reader.by_ref() {
        for row in scores::from_batch(&batch?, &origin)? {
            acc.add(&row, &mut push).with_context(|| origin.clone())?;
        }
    }
    let tally = acc.finish(&mut push).with_context(|| origin.clone())?;
    let mut groups = crate::spill::GroupFile::new()?;
    let count = tally.group_pairs(pairs.sorted()?, &mut |g| groups.push(g))?;
    let eval = tally
        .evaluate(count, groups.read()?, None)
        .with_context(|| scores_path.display().to_string())?;
    let mut rows = eval.rows;
    for r in &mut rows {
        r.note.get_or_insert_with(|| {
            format!(
                "norm {}",
                t.provenance.extra.get("norm").cloned().unwrap_or_default()
            )
        });
    }
    Ok((eval.report, rows))
}

/// LA-RC metrics of a posteriors table, with the LA-R Recall@1 of its scores when given.
pub fn route_metrics(
    posteriors_path: &Path,
    scores_path: Option<&Path>,
    spec: &TruthSpec,
) -> anyhow::Result<(larc_metrics::route::RouteReport, Vec<MetricRow>)> {
    let origin = posteriors_path.display().to_string();
    let mut posteriors =
        TableReader::open_with_batch_size(posteriors_path, Table::Posteriors, READ_BATCH)?;
    let prov = posteriors.provenance_or_default();
    let catalog = match prov.extra.get("locations") {
        Some(text) => LocationCatalog::from_json(text, &origin)?,
        None => bail!("{origin}: no larc.locations metadata"),
    };
    let truth = match spec {
        TruthSpec::FrameAligned {
            tolerance,
            settings: explicit,
        } => larc_metrics::route::RouteTruth::frame_aligned(
            *tolerance,
            settings(explicit, &prov.traversals, &catalog)?,
        ),
        TruthSpec::MatchCsv(path) | TruthSpec::MatchBmp(path) => {
            let table = match_table(spec, path, &prov.traversals, &catalog)?;
            let larc_metrics::retrieval::GroundTruth::Table { matches } = table else {
                bail!("{}: not a table of matches", path.display());
            };
            // Each query traversal's setting: the reference traversal its matches are on.
            let mut own: BTreeMap<String, String> = BTreeMap::new();
            for ((qt, _), refs) in &matches {
                if let Some((rt, _)) = refs.first() {
                    own.entry(qt.clone()).or_insert_with(|| rt.clone());
                }
            }
            larc_metrics::route::RouteTruth::table(own, matches)
        }
        TruthSpec::Labels => {
            bail!("route metrics need frame-aligned ground truth or a table of matches, not labels")
        }
    };
    // Both tables a batch at a time: the metrics keep counts and the multistart entropies,
    // not the rows.
    let mut acc = larc_metrics::route::RouteAccumulator::new(
        &catalog,
        &prov.traversals,
        &truth,
        scores_path.is_some(),
    );
    for batch in posteriors.by_ref() {
        for row in posteriors::from_batch(&batch?, &origin)? {
            acc.add_posterior(&row).with_context(|| origin.clone())?;
        }
    }
    if let Some(path) = scores_path {
        let mut reader = TableReader::open_with_batch_size(path, Table::Scores, READ_BATCH)?;
        let sorigin = reader.origin();
        for batch in reader.by_ref() {
            for row in scores::from_batch(&batch?, &sorigin)? {
                acc.add_score(&row).with_context(|| sorigin.clone())?;
            }
        }
    }
    let mut report = acc.finish().with_context(|| origin.clone())?;
    // What the ground truth makes of the map (every pair a match, one location) is seen from
    // the scores' catalogues; the filter's numbers share it.
    // (A map of one location is the route metrics' own warning.)
    if let Some(path) = scores_path
        && !matches!(spec, TruthSpec::Labels)
        && catalog.len() >= 2
    {
        report.warnings.extend(truth_warnings(path, spec)?);
    }
    let metric_rows = larc_metrics::route::to_metric_rows(&report);
    Ok((report, metric_rows))
}

/// What the ground truth `spec` makes of a scores table's queries and map, when it makes
/// their metrics meaningless ([`larc_metrics::retrieval::truth_warnings`]).
pub fn truth_warnings(scores_path: &Path, spec: &TruthSpec) -> anyhow::Result<Vec<String>> {
    let (t, _) = open_scores(scores_path)?;
    let truth = query_truth(scores_path, spec)?;
    let queries = truth.queries.len() as u64;
    let locations = t.locations.len() as u64;
    let positives: u64 = truth.queries.iter().map(|q| q.locations.len() as u64).sum();
    Ok(larc_metrics::retrieval::truth_warnings(
        queries,
        locations,
        positives,
        (queries * locations).saturating_sub(positives),
    ))
}
