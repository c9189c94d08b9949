//! What a report reads from a run folder: the manifest (it makes a folder a run folder),
//! `metrics.json`, `metrics.parquet`, and which tables exist, plus the ground truth
//! reconstructed from the metrics so that figures can mark true matches.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use larc_metrics::retrieval::{GroundTruth, KidnapPartition, KidnapReport, RetrievalReport};
use larc_metrics::route::RouteReport;
use larc_schemas::Table;
use larc_schemas::location_index::LocationCatalog;
use larc_schemas::metrics::MetricRow;
use larc_schemas::scores::ScoreRow;
use serde::Deserialize;

use larc_io::run_folder::{Manifest, RunFolder};
use larc_io::tables;

/// `metrics.json` of a run folder.
#[derive(Clone, Debug, Default, Deserialize)]
pub struct RunMetrics {
    /// LA-R metrics per query traversal.
    #[serde(default)]
    pub lar: BTreeMap<String, RetrievalReport>,
    /// LA-RC metrics per query traversal.
    #[serde(default)]
    pub larc: BTreeMap<String, RouteReport>,
    /// The kidnapping summary as the runner writes it (not read: the report takes the
    /// kidnapping numbers from `kidnap/metrics.parquet`, which holds all of them).
    #[serde(default)]
    pub kidnap: serde_json::Value,
    /// Per query traversal, the HMM model its posteriors were filtered with (`model`: `given`
    /// or `learned`, with the band, jump and, when learned, the log-likelihoods).
    #[serde(default)]
    pub models: BTreeMap<String, serde_json::Value>,
}

/// The kidnapping experiment of a run, from `kidnap/`.
#[derive(Clone, Debug)]
pub(crate) struct Kidnap {
    pub dir: PathBuf,
    /// What a location is (`window:10`, `group`, …) and the score norm, from the scores.
    pub location: String,
    pub norm: String,
    /// Per partition and in total, from `kidnap/metrics.parquet` (absent without it).
    pub report: Option<KidnapReport>,
    /// The label map of the pipeline file (`[kidnap] labels`, traversal → place).
    pub labels: BTreeMap<String, String>,
}

/// A run folder opened for reporting.
pub(crate) struct Run {
    pub root: PathBuf,
    pub manifest: Manifest,
    pub metrics: RunMetrics,
    pub has_metrics_json: bool,
    /// Rows of `metrics.parquet`, when present.
    pub metric_rows: Option<Vec<MetricRow>>,
    /// Table files by traversal (file stem).
    pub scores: BTreeMap<String, PathBuf>,
    pub posteriors: BTreeMap<String, PathBuf>,
    pub frames: BTreeMap<String, PathBuf>,
    /// The kidnapping experiment, when both partitions' scores are there.
    pub kidnap: Option<Kidnap>,
}

impl Run {
    /// Opens `root`: it must hold a larc manifest; everything else is optional.
    pub fn open(root: &Path) -> anyhow::Result<Run> {
        if !root.is_dir() {
            bail!(
                "{}: not a run folder (no such folder); give the folder `larc run --out` wrote",
                root.display()
            );
        }
        let manifest = RunFolder::read_manifest(root).with_context(|| {
            format!(
                "{}: `larc report` needs a run folder written by `larc run`",
                root.display()
            )
        })?;
        let metrics_path = root.join("metrics.json");
        let (metrics, has_metrics_json) = if metrics_path.is_file() {
            let text = std::fs::read_to_string(&metrics_path)
                .with_context(|| format!("{}: cannot read", metrics_path.display()))?;
            let m: RunMetrics = serde_json::from_str(&text).with_context(|| {
                format!(
                    "{}: not larc metrics (expected {{\"lar\": {{…}}, \"larc\": {{…}}, \"kidnap\": …}})",
                    metrics_path.display()
                )
            })?;
            (m, true)
        } else {
            (RunMetrics::default(), false)
        };
        let mp = root.join("metrics.parquet");
        let metric_rows = if mp.is_file() {
            Some(tables::read_rows(&mp, Table::Metrics, larc_schemas::metrics::from_batch)?.1)
        } else {
            None
        };
        let kidnap = read_kidnap(root)?;
        Ok(Run {
            scores: tables_in(&root.join("scores"))?,
            posteriors: tables_in(&root.join("posteriors"))?,
            frames: tables_in(&root.join("frames"))?,
            root: root.to_path_buf(),
            manifest,
            metrics,
            has_metrics_json,
            metric_rows,
            kidnap,
        })
    }

    /// The ROC curve of a query traversal (LA-R) or a kidnap partition (`group`) from a metrics
    /// table, as (false positive rate, true positive rate) in the table's order.
    pub fn roc_curve(
        rows: &[MetricRow],
        query: Option<&str>,
        group: Option<&str>,
    ) -> Vec<(f64, f64)> {
        rows.iter()
            .filter(|r| {
                r.metric == "roc_curve"
                    && r.group.as_deref() == group
                    && (query.is_none() || r.query_traversal.as_deref() == query)
            })
            .filter_map(|r| Some((r.x?, r.y?)))
            .collect()
    }
}

/// The kidnapping experiment's files and numbers, when `kidnap/scores_{A,B}.parquet` exist.
fn read_kidnap(root: &Path) -> anyhow::Result<Option<Kidnap>> {
    let dir = root.join("kidnap");
    let a = dir.join("scores_A.parquet");
    if !(a.is_file() && dir.join("scores_B.parquet").is_file()) {
        return Ok(None);
    }
    let (prov, _, _) = tables::peek(&a)?;
    let param = |key: &str| {
        prov.as_ref()
            .and_then(|p| p.params.get(key))
            .and_then(|v| v.as_str())
            .unwrap_or("?")
            .to_owned()
    };
    let mp = dir.join("metrics.parquet");
    let report = if mp.is_file() {
        let (_, rows) = tables::read_rows(&mp, Table::Metrics, larc_schemas::metrics::from_batch)?;
        Some(kidnap_report(&rows))
    } else {
        None
    };
    Ok(Some(Kidnap {
        dir,
        location: param("location"),
        norm: param("norm"),
        report,
        labels: pipeline_labels(&root.join("pipeline.toml")),
    }))
}

/// The forced-choice numbers of `larc kidnap`'s metrics rows: per partition (`group`) its
/// Recall@1 (correct / queries), ROC AUC, chance and queries without a match; in total the
/// `kidnap_accuracy` row.
pub(crate) fn kidnap_report(rows: &[MetricRow]) -> KidnapReport {
    let mut names: Vec<String> = rows
        .iter()
        .filter(|r| r.metric == "kidnap_chance_correct")
        .filter_map(|r| r.group.clone())
        .collect();
    names.dedup();
    let value = |g: &str, metric: &str, k: Option<u32>| {
        rows.iter().find(|r| {
            r.x.is_none() && r.group.as_deref() == Some(g) && r.metric == metric && r.k == k
        })
    };
    let partitions: Vec<KidnapPartition> = names
        .iter()
        .map(|g| {
            let r1 = value(g, "recall_at_k", Some(1));
            KidnapPartition {
                partition: g.clone(),
                correct: r1.and_then(|r| r.numerator).unwrap_or(0),
                queries: r1.and_then(|r| r.denominator).unwrap_or(0),
                accuracy: r1.map_or(f64::NAN, |r| r.value),
                chance_correct: value(g, "kidnap_chance_correct", None)
                    .map_or(f64::NAN, |r| r.value),
                roc_auc: value(g, "roc_auc", None)
                    .map(|r| r.value)
                    .filter(|v| v.is_finite()),
                queries_without_match: value(g, "queries_without_match", None)
                    .map_or(0, |r| r.value as u64),
                locations: value(g, "queries", None)
                    .and_then(|r| r.denominator)
                    .unwrap_or(0),
            }
        })
        .collect();
    let correct = partitions.iter().map(|p| p.correct).sum();
    let queries = partitions.iter().map(|p| p.queries).sum();
    KidnapReport {
        accuracy: if queries > 0 {
            correct as f64 / queries as f64
        } else {
            f64::NAN
        },
        chance_correct: partitions.iter().map(|p| p.chance_correct).sum(),
        correct,
        queries,
        partitions,
    }
}

/// `[kidnap] labels` of the run's pipeline file, if it has any.
fn pipeline_labels(path: &Path) -> BTreeMap<String, String> {
    let Some(doc) = std::fs::read_to_string(path)
        .ok()
        .and_then(|t| toml::from_str::<toml::Table>(&t).ok())
    else {
        return BTreeMap::new();
    };
    doc.get("kidnap")
        .and_then(|k| k.get("labels"))
        .and_then(|l| l.as_table())
        .map(|t| {
            t.iter()
                .filter_map(|(k, v)| Some((k.clone(), v.as_str()?.to_owned())))
                .collect()
        })
        .unwrap_or_default()
}

/// `<dir>/<name>.parquet` files by name, sorted; an absent folder has none.
fn tables_in(dir: &Path) -> anyhow::Result<BTreeMap<String, PathBuf>> {
    let mut out = BTreeMap::new();
    if !dir.is_dir() {
        return Ok(out);
    }
    for entry in
        std::fs::read_dir(dir).with_context(|| format!("{}: cannot list", dir.display()))?
    {
        let path = entry?.path();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
        if let Some(name) = name
            && !name.starts_with('.')
            && let Some(stem) = name.strip_suffix(".parquet")
        {
            out.insert(stem.to_owned(), path);
        }
    }
    Ok(out)
}

/// Which locations truly match a query, as the run's metrics decided it.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Truth {
    /// Query frames `a..=b` of the query traversal match locations of `reference` whose span
    /// comes within ±`tolerance` frames.
    Frames { tolerance: u32, reference: String },
    /// Query group `q` matches the locations with its label.
    Labels {
        queries: Vec<String>,
        locations: Vec<String>,
    },
    /// Query frames of `query` match the locations holding these reference frames (a match
    /// matrix or CSV named by the pipeline file).
    Table {
        query: String,
        matches: BTreeMap<(String, u32), Vec<(String, u32)>>,
        source: String,
    },
}

impl Truth {
    /// The true locations of query `id` covering query frames `first..=last`, ascending.
    pub fn matches(&self, catalog: &LocationCatalog, id: u32, first: u32, last: u32) -> Vec<u32> {
        match self {
            Truth::Frames {
                tolerance,
                reference,
            } => {
                let t = u64::from(*tolerance);
                catalog
                    .spans()
                    .iter()
                    .enumerate()
                    .filter(|(_, s)| {
                        s.traversal == *reference
                            && u64::from(s.first_frame) <= u64::from(last) + t
                            && u64::from(first) <= u64::from(s.last_frame) + t
                    })
                    .map(|(j, _)| j as u32)
                    .collect()
            }
            Truth::Table { query, matches, .. } => {
                // Location of each (traversal, frame): spans are frame ranges, found by their
                // first frame.
                let starts: BTreeMap<(&str, u32), usize> = catalog
                    .spans()
                    .iter()
                    .enumerate()
                    .map(|(j, s)| ((s.traversal.as_str(), s.first_frame), j))
                    .collect();
                let mut out: Vec<u32> = (first..=last)
                    .filter_map(|f| matches.get(&(query.clone(), f)))
                    .flatten()
                    .filter_map(|(t, f)| {
                        let (&(st, _), &j) = starts
                            .range((t.as_str(), 0)..=(t.as_str(), *f))
                            .next_back()?;
                        let span = catalog.get(j as u32)?;
                        (st == t && span.last_frame >= *f).then_some(j as u32)
                    })
                    .collect();
                out.sort_unstable();
                out.dedup();
                out
            }
            Truth::Labels { queries, locations } => match queries.get(id as usize) {
                Some(label) => locations
                    .iter()
                    .enumerate()
                    .filter(|(_, l)| *l == label)
                    .map(|(j, _)| j as u32)
                    .collect(),
                None => Vec::new(),
            },
        }
    }

    /// In words, for captions.
    pub fn describe(&self) -> String {
        match self {
            Truth::Frames {
                tolerance,
                reference,
            } => format!("frame-aligned ±{tolerance} frames along {reference}"),
            Truth::Labels { .. } => "equal labels".to_owned(),
            Truth::Table { source, .. } => format!("the matches of {source}"),
        }
    }
}

/// The ground truth of the metrics of `query`. Frame-aligned: the tolerance from
/// `metrics.json`, the reference traversal from the LA-RC metrics, the only reference of the
/// map, or the LA-R ground-truth description (`frame-aligned ±2 (day_left → day_right)`). A
/// match table (`ground_truth = table`): the match matrix or CSV the pipeline file names.
pub(crate) fn truth_of(run: &Run, query: &str, catalog: &LocationCatalog) -> Result<Truth, String> {
    let metrics = &run.metrics;
    let lar = metrics.lar.get(query);
    if lar.is_some_and(|r| r.ground_truth == "table") {
        return table_truth(&run.root, query, catalog);
    }
    let larc = metrics.larc.get(query);
    let tolerance = lar
        .and_then(|r| r.tolerance)
        .or(larc.map(|r| r.tolerance))
        .ok_or_else(|| match lar {
            Some(r) => format!(
                "the LA-R ground truth of {query} is {}, not frame-aligned",
                r.ground_truth
            ),
            None => format!("metrics.json has no metrics for {query}"),
        })?;
    let mut refs: Vec<&str> = catalog
        .spans()
        .iter()
        .map(|s| s.traversal.as_str())
        .collect();
    refs.sort_unstable();
    refs.dedup();
    let from_route = larc.and_then(|r| {
        r.traversals
            .iter()
            .find(|s| s.query_traversal.as_deref() == Some(query))
            .and_then(|s| s.reference.clone())
    });
    let from_description = lar.and_then(|r| {
        let inner = r.ground_truth.split_once('(')?.1.strip_suffix(')')?;
        inner.split(", ").find_map(|pair| {
            let (reference, q) = pair.split_once(" → ")?;
            (q == query).then(|| reference.to_owned())
        })
    });
    let reference = match (refs.as_slice(), from_route, from_description) {
        ([one], _, _) => (*one).to_owned(),
        (_, Some(r), _) | (_, None, Some(r)) => r,
        _ => {
            return Err(format!(
                "the map has several reference traversals ({}) and the metrics do not say which one {query} follows",
                refs.join(", ")
            ));
        }
    };
    Ok(Truth::Frames {
        tolerance,
        reference,
    })
}

/// A match table named by the run's `pipeline.toml` (`ground_truth.matches_bmp` or
/// `matches_csv`), read as the metrics read it.
fn table_truth(root: &Path, query: &str, catalog: &LocationCatalog) -> Result<Truth, String> {
    let doc: toml::Table = std::fs::read_to_string(root.join("pipeline.toml"))
        .ok()
        .and_then(|t| toml::from_str(&t).ok())
        .ok_or(
            "the ground truth is a match table and the run has no readable pipeline.toml naming it",
        )?;
    let gt = doc.get("ground_truth");
    let path = |key: &str| {
        gt.and_then(|g| g.get(key))
            .and_then(|v| v.as_str())
            .map(PathBuf::from)
    };
    let parsed = if let Some(bmp) = path("matches_bmp") {
        let mut refs: Vec<&str> = catalog
            .spans()
            .iter()
            .map(|s| s.traversal.as_str())
            .collect();
        refs.sort_unstable();
        refs.dedup();
        let [reference] = refs.as_slice() else {
            return Err("a match matrix needs a map of one reference traversal".to_owned());
        };
        let bytes = std::fs::read(&bmp).map_err(|e| format!("{}: {e}", bmp.display()))?;
        GroundTruth::from_match_bmp(&bytes, query, reference).map(|g| (g, bmp))
    } else if let Some(csv) = path("matches_csv") {
        let text = std::fs::read_to_string(&csv).map_err(|e| format!("{}: {e}", csv.display()))?;
        GroundTruth::from_csv(&text).map(|g| (g, csv))
    } else {
        return Err("the ground truth is a match table and pipeline.toml names none".to_owned());
    };
    match parsed {
        Ok((GroundTruth::Table { matches }, file)) => Ok(Truth::Table {
            query: query.to_owned(),
            matches,
            source: file
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
        }),
        Ok(_) => Err("the match table did not parse as a table".to_owned()),
        Err(e) => Err(e.to_string()),
    }
}

/// Queries whose rank-1 location is a true match, as a check that reconstructed ground truth is
/// the one the metrics used. `queries` gives (id, first frame, last frame) of every query.
pub(crate) fn rank1_hits(
    rows: &[ScoreRow],
    query_traversal: &str,
    catalog: &LocationCatalog,
    truth: &Truth,
    queries: &[(u32, u32, u32)],
) -> u64 {
    let mut best: BTreeMap<u32, (f64, u32)> = BTreeMap::new();
    for r in rows.iter().filter(|r| r.query_traversal == query_traversal) {
        let e = best.entry(r.query).or_insert((r.score, r.location));
        // Rank 1 as the score stage ranks: score descending, ties by location id.
        if r.score > e.0 || (r.score == e.0 && r.location < e.1) {
            *e = (r.score, r.location);
        }
    }
    queries
        .iter()
        .filter(|(id, first, last)| {
            best.get(id)
                .is_some_and(|&(_, loc)| truth.matches(catalog, *id, *first, *last).contains(&loc))
        })
        .count() as u64
}

#[cfg(test)]
mod tests {
    use super::*;
    use larc_schemas::location_index::LocationSpan;

    fn span(t: &str, a: u32, b: u32) -> LocationSpan {
        LocationSpan {
            traversal: t.into(),
            first_frame: a,
            last_frame: b,
            label: None,
        }
    }

    #[test]
    fn frame_aligned_truth_matches_spans_within_the_tolerance() {
        let cat = LocationCatalog::new(vec![
            span("ref", 0, 9),
            span("ref", 10, 19),
            span("ref", 20, 29),
            span("other", 10, 19),
        ]);
        let t = Truth::Frames {
            tolerance: 2,
            reference: "ref".into(),
        };
        assert_eq!(t.matches(&cat, 0, 12, 12), vec![1]);
        assert_eq!(t.matches(&cat, 0, 11, 11), vec![0, 1], "9 + 2 reaches 11");
        assert_eq!(t.matches(&cat, 0, 8, 8), vec![0, 1]);
        assert_eq!(t.matches(&cat, 0, 15, 22), vec![1, 2]);
    }

    #[test]
    fn table_truth_finds_the_locations_holding_the_matching_frames() {
        let cat = LocationCatalog::new(vec![
            span("seq", 0, 0),
            span("seq", 1, 4),
            span("seq", 5, 5),
        ]);
        let mut matches = BTreeMap::new();
        matches.insert(
            ("seq".to_owned(), 42),
            vec![("seq".to_owned(), 3), ("seq".to_owned(), 5)],
        );
        matches.insert(("seq".to_owned(), 43), vec![("seq".to_owned(), 9)]);
        let t = Truth::Table {
            query: "seq".into(),
            matches,
            source: "gt.bmp".into(),
        };
        assert_eq!(t.matches(&cat, 42, 42, 42), vec![1, 2]);
        assert!(
            t.matches(&cat, 43, 43, 43).is_empty(),
            "frame 9 is in no location"
        );
        assert!(t.matches(&cat, 7, 7, 7).is_empty());
    }

    #[test]
    fn rank1_hits_count_the_best_score_per_query_ties_to_the_lower_id() {
        let cat = LocationCatalog::new((0..3).map(|f| span("ref", f, f)).collect());
        let row = |q: u32, l: u32, s: f64| ScoreRow {
            query_traversal: "q".into(),
            query: q,
            location: l,
            location_traversal: "ref".into(),
            location_frame: l,
            score: s,
            rank: 0,
        };
        let rows = vec![
            row(0, 2, 1.0),
            row(0, 0, 1.0),
            row(1, 2, 0.5),
            row(1, 1, 0.9),
        ];
        let t = Truth::Frames {
            tolerance: 0,
            reference: "ref".into(),
        };
        // Query 0: tie 0/2 → location 0, true. Query 1: location 1, true. Query 2: no rows.
        assert_eq!(
            rank1_hits(&rows, "q", &cat, &t, &[(0, 0, 0), (1, 1, 1), (2, 2, 2)]),
            2
        );
    }

    #[test]
    fn kidnap_numbers_come_from_the_metric_rows() {
        let rows = vec![
            MetricRow {
                group: Some("A".into()),
                k: Some(1),
                numerator: Some(15),
                denominator: Some(20),
                ..MetricRow::new("recall_at_k", 0.75)
            },
            MetricRow {
                group: Some("A".into()),
                ..MetricRow::new("roc_auc", 0.9)
            },
            MetricRow {
                group: Some("A".into()),
                ..MetricRow::new("kidnap_chance_correct", 1.0)
            },
            MetricRow {
                group: Some("A".into()),
                x: Some(0.5),
                y: Some(0.5),
                ..MetricRow::new("roc_curve", 0.3)
            },
        ];
        let r = kidnap_report(&rows);
        assert_eq!(r.partitions.len(), 1);
        let p = &r.partitions[0];
        assert_eq!(
            (p.correct, p.queries, p.accuracy, p.roc_auc),
            (15, 20, 0.75, Some(0.9))
        );
        assert_eq!((r.correct, r.queries), (15, 20));
    }
}
