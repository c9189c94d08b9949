//! `larc metrics`: LA-R retrieval metrics of scores and LA-RC route metrics of posteriors,
//! against the ground truth of a run (frame-aligned, a match matrix, a CSV of matches, labels).

use crate::batches::READ_BATCH;
use crate::score::open_scores;
use crate::stage::StageId;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use larc_metrics::truth::TruthTable;
use larc_schemas::location_index::LocationCatalog;
use larc_schemas::metrics::MetricRow;
use larc_schemas::scores::{self};
use larc_schemas::truth::{self, TruthMeta};
use larc_schemas::{Provenance, Table, TraversalCounts, posteriors};

use larc_io::tables::{self, Input, TableReader, WrittenTable};

use crate::{Error, Result};

/// How query traversals are aligned with reference traversals, for frame-aligned ground truth:
/// explicit `query=reference` pairs, else every query traversal against the only reference
/// traversal.
pub fn settings(
    explicit: &[(String, String)],
    queries: &TraversalCounts,
    catalog: &LocationCatalog,
) -> Result<BTreeMap<String, String>> {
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
        _ => Err(Error::SeveralReferences {
            references: refs.into_iter().collect::<Vec<_>>().join(", "),
        }),
    }
}

/// Parses `query=reference`.
pub fn parse_setting(text: &str) -> Result<(String, String)> {
    let (q, r) = text.split_once('=').ok_or_else(|| Error::SettingSyntax {
        text: text.to_owned(),
    })?;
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

/// What a ground truth is resolved against: the map's locations and every query that was
/// asked (the query traversals' frames, or the query groups), from a scores or posteriors
/// table's catalogues.
struct TruthScope {
    locations: LocationCatalog,
    /// Query groups, for group queries.
    queries: Option<LocationCatalog>,
    traversals: TraversalCounts,
}

impl TruthScope {
    /// The catalogues of a scores table, or of a posteriors table (whose queries are frames).
    fn of(path: &Path) -> Result<TruthScope> {
        let origin = path.display().to_string();
        // Opened as what it is, a posteriors or (anything else, refused as not one) a scores
        // table, so that its schema and the counts it declares are checked before any is used.
        let kind = match tables::peek(path)?.0.map(|p| p.table) {
            Some(Table::Posteriors) => Table::Posteriors,
            _ => Table::Scores,
        };
        let prov = TableReader::open(path, kind)?.provenance_or_default();
        let catalog = |key: &str| {
            prov.extra
                .get(key)
                .map(|text| LocationCatalog::from_json(text, &origin))
                .transpose()
        };
        let Some(locations) = catalog("locations")? else {
            return Err(Error::TableWithoutLocations { origin });
        };
        Ok(TruthScope {
            locations,
            queries: catalog("queries")?,
            traversals: prov.traversals.clone(),
        })
    }

    fn universe(&self) -> larc_metrics::retrieval::QueryUniverse {
        use larc_metrics::retrieval::QueryUniverse;
        match &self.queries {
            Some(q) => QueryUniverse::Groups(q.clone()),
            None => QueryUniverse::Frames(self.traversals.clone()),
        }
    }
}

fn truth_for(spec: &TruthSpec, t: &TruthScope) -> Result<larc_metrics::retrieval::GroundTruth> {
    use larc_metrics::retrieval::GroundTruth;
    Ok(match spec {
        TruthSpec::FrameAligned {
            tolerance,
            settings: s,
        } => GroundTruth::FrameAligned {
            tolerance: *tolerance,
            reference: settings(s, &t.traversals, &t.locations)?,
        },
        TruthSpec::MatchBmp(path) | TruthSpec::MatchCsv(path) => {
            match_table(spec, path, &t.traversals, &t.locations)?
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
                None => return Err(Error::LabelsNeedGroups),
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
) -> Result<larc_metrics::retrieval::GroundTruth> {
    use larc_metrics::retrieval::GroundTruth;
    let read_error = |source| Error::Read {
        path: path.to_path_buf(),
        source,
    };
    if let TruthSpec::MatchCsv(_) = spec {
        let text = std::fs::read_to_string(path).map_err(read_error)?;
        return GroundTruth::from_csv(&text).map_err(|source| Error::MatchCsv {
            path: path.to_path_buf(),
            source,
        });
    }
    let bytes = std::fs::read(path).map_err(read_error)?;
    let q = single(&queries.keys().cloned().collect::<Vec<_>>(), "query")?;
    let r = single(
        &catalog
            .spans()
            .iter()
            .map(|s| s.traversal.clone())
            .collect::<Vec<_>>(),
        "reference",
    )?;
    GroundTruth::from_match_bmp(&bytes, &q, &r).map_err(|source| Error::NotMatchMatrix {
        path: path.to_path_buf(),
        source,
    })
}

fn single(names: &[String], role: &'static str) -> Result<String> {
    let mut uniq: Vec<&String> = names.iter().collect();
    uniq.sort();
    uniq.dedup();
    match uniq.as_slice() {
        [one] => Ok((*one).clone()),
        _ => Err(Error::MatchMatrixTraversals {
            role,
            found: uniq.len(),
        }),
    }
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

/// The ground truth of the queries of a scores (or posteriors) table under `spec`, resolved
/// against its map: the one resolution every metric, the kidnap page and the report count
/// against (only the table's catalogues are read, not its rows).
pub fn resolve_truth(table: &Path, spec: &TruthSpec) -> Result<TruthTable> {
    resolve_in(&TruthScope::of(table)?, table, spec)
}

/// `spec` resolved against `scope`, the catalogues of `table`.
fn resolve_in(scope: &TruthScope, table: &Path, spec: &TruthSpec) -> Result<TruthTable> {
    let truth = truth_for(spec, scope)?;
    let mut resolved =
        TruthTable::resolve(&truth, &scope.locations, &scope.universe()).map_err(|source| {
            Error::ResolveTruth {
                path: table.to_path_buf(),
                source,
            }
        })?;
    resolved.meta.caption = describe(spec, &truth, &scope.traversals);
    Ok(resolved)
}

/// The truth stage: `spec` resolved for the queries of `scores`, written to `out` as a `truth`
/// table with `params` (the pipeline's `[ground_truth]`) and the scores it was resolved for.
pub fn truth(
    scores: &Input,
    spec: &TruthSpec,
    params: serde_json::Value,
    out: &Path,
) -> Result<WrittenTable> {
    // The scores' catalogues read once: for the truth and for its provenance.
    let scope = TruthScope::of(&scores.path)?;
    let resolved = resolve_in(&scope, &scores.path, spec)?;
    let prov = Provenance::new(Table::Truth, StageId::Truth.name(), params)
        .with_input(scores.name.clone(), scores.hash()?)
        .with_traversals(scope.traversals)
        .with_extra(truth::META_KEY, resolved.meta.to_json());
    let batch = truth::to_batch(resolved.rows())?;
    Ok(tables::write_table(out, &prov, &[batch])?)
}

/// A `truth` table read back.
pub fn read_truth(path: &Path) -> Result<TruthTable> {
    let origin = path.display().to_string();
    let (prov, rows) = tables::read_rows(path, Table::Truth, truth::from_batch)?;
    let meta = match prov.extra.get(truth::META_KEY) {
        Some(text) => TruthMeta::from_json(text, &origin)?,
        None => return Err(Error::TruthWithoutMeta { origin }),
    };
    Ok(TruthTable::new(meta, rows))
}

/// LA-R metrics of a scores table.
pub fn retrieval_metrics(
    scores_path: &Path,
    truth: &TruthTable,
    params: &larc_metrics::retrieval::Params,
) -> Result<(larc_metrics::retrieval::RetrievalReport, Vec<MetricRow>)> {
    let (t, mut reader) = open_scores(scores_path)?;
    let universe = match &t.queries {
        Some(q) => larc_metrics::retrieval::QueryUniverse::Groups(q.clone()),
        None => larc_metrics::retrieval::QueryUniverse::Frames(t.provenance.traversals.clone()),
    };
    // Rows a batch at a time, one query's rows in memory; the scored pairs of the ROC are
    // sorted on disk, so that memory follows the map, not the scores table.
    let origin = reader.origin();
    let mut acc =
        larc_metrics::retrieval::RetrievalAccumulator::new(&t.locations, &universe, truth, params)
            .map_err(|source| Error::RetrievalOf {
                origin: origin.clone(),
                source,
            })?;
    let mut pairs = crate::spill::PairSort::new();
    let mut push = |p| pairs.push(p);
    for batch in reader.by_ref() {
        for row in scores::from_batch(&batch?, &origin)? {
            acc.add(&row, &mut push).map_err(|e| e.within(&origin))?;
        }
    }
    let tally = acc.finish(&mut push).map_err(|e| e.within(&origin))?;
    let mut groups = crate::spill::GroupFile::new()?;
    let count = tally.group_pairs(pairs.sorted()?, &mut |g| groups.push(g))?;
    let eval = tally
        .evaluate(count, groups.read()?, None)
        .map_err(|e| e.within(scores_path.display().to_string()))?;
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
    truth: &TruthTable,
) -> Result<(larc_metrics::route::RouteReport, Vec<MetricRow>)> {
    let origin = posteriors_path.display().to_string();
    let mut posteriors =
        TableReader::open_with_batch_size(posteriors_path, Table::Posteriors, READ_BATCH)?;
    let prov = posteriors.provenance_or_default();
    let catalog = match prov.extra.get("locations") {
        Some(text) => LocationCatalog::from_json(text, &origin)?,
        None => return Err(Error::NoLocations { origin }),
    };
    // Both tables a batch at a time: the metrics keep counts and the multistart entropies,
    // not the rows.
    let mut acc = larc_metrics::route::RouteAccumulator::new(
        &catalog,
        &prov.traversals,
        truth,
        scores_path.is_some(),
    );
    for batch in posteriors.by_ref() {
        for row in posteriors::from_batch(&batch?, &origin)? {
            acc.add_posterior(&row).map_err(|source| Error::RouteOf {
                origin: origin.clone(),
                source,
            })?;
        }
    }
    if let Some(path) = scores_path {
        let mut reader = TableReader::open_with_batch_size(path, Table::Scores, READ_BATCH)?;
        let sorigin = reader.origin();
        for batch in reader.by_ref() {
            for row in scores::from_batch(&batch?, &sorigin)? {
                acc.add_score(&row).map_err(|source| Error::RouteOf {
                    origin: sorigin.clone(),
                    source,
                })?;
            }
        }
    }
    let mut report = acc
        .finish()
        .map_err(|source| Error::RouteOf { origin, source })?;
    // What the ground truth makes of the map (every pair a match, one location) is seen from
    // the scores' catalogues; the filter's numbers share it.
    // (A map of one location is the route metrics' own warning.)
    if scores_path.is_some() && catalog.len() >= 2 {
        report
            .warnings
            .extend(truth_warnings(truth, catalog.len() as u64));
    }
    let metric_rows = larc_metrics::route::to_metric_rows(&report);
    Ok((report, metric_rows))
}

/// What `truth` makes of its queries and a map of `locations`, when it makes their metrics
/// meaningless ([`larc_metrics::retrieval::truth_warnings`]).
pub fn truth_warnings(truth: &TruthTable, locations: u64) -> Vec<String> {
    let queries = truth.rows().len() as u64;
    let positives: u64 = truth.rows().iter().map(|q| q.locations.len() as u64).sum();
    larc_metrics::retrieval::truth_warnings(
        queries,
        locations,
        positives,
        (queries * locations).saturating_sub(positives),
    )
}
