//! What a report reads from a run folder: the manifest (it makes a folder a run folder),
//! `metrics.json`, `metrics.parquet`, and which tables exist, plus the ground truth
//! reconstructed from the metrics so that figures can mark true matches.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use larc_metrics::retrieval::{KidnapReport, RetrievalReport};
use larc_metrics::route::RouteReport;
use larc_schemas::Table;
use larc_schemas::location_index::LocationCatalog;
use larc_schemas::metrics::MetricRow;
use larc_schemas::scores::ScoreRow;
use serde::Deserialize;

use crate::run_folder::{Manifest, RunFolder};
use crate::tables;

/// `metrics.json` of a run folder.
#[derive(Clone, Debug, Default, Deserialize)]
pub struct RunMetrics {
    /// LA-R metrics per query traversal.
    #[serde(default)]
    pub lar: BTreeMap<String, RetrievalReport>,
    /// LA-RC metrics per query traversal.
    #[serde(default)]
    pub larc: BTreeMap<String, RouteReport>,
    /// The kidnapping experiment, when it ran.
    #[serde(default)]
    pub kidnap: Option<KidnapMetrics>,
}

/// The `larc kidnap` outcome as stored in `metrics.json`.
#[derive(Clone, Debug, Deserialize)]
pub struct KidnapMetrics {
    pub location: String,
    pub norm: String,
    #[serde(flatten)]
    pub report: KidnapReport,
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
    /// `kidnap/` when both partitions' scores are there.
    pub kidnap_dir: Option<PathBuf>,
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
            Some(
                tables::read_rows(&mp, Table::Metrics, larc_schemas::metrics::from_batch)?.1,
            )
        } else {
            None
        };
        let kidnap = root.join("kidnap");
        let kidnap_dir = (kidnap.join("scores_A.parquet").is_file()
            && kidnap.join("scores_B.parquet").is_file())
        .then_some(kidnap);
        Ok(Run {
            scores: tables_in(&root.join("scores"))?,
            posteriors: tables_in(&root.join("posteriors"))?,
            frames: tables_in(&root.join("frames"))?,
            root: root.to_path_buf(),
            manifest,
            metrics,
            has_metrics_json,
            metric_rows,
            kidnap_dir,
        })
    }

    /// The ROC curve of a query traversal (LA-R) or a kidnap partition (`group`) from a metrics
    /// table, as (false positive rate, true positive rate) in the table's order.
    pub fn roc_curve(rows: &[MetricRow], query: Option<&str>, group: Option<&str>) -> Vec<(f64, f64)> {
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

/// `<dir>/<name>.parquet` files by name, sorted; an absent folder has none.
fn tables_in(dir: &Path) -> anyhow::Result<BTreeMap<String, PathBuf>> {
    let mut out = BTreeMap::new();
    if !dir.is_dir() {
        return Ok(out);
    }
    for entry in std::fs::read_dir(dir).with_context(|| format!("{}: cannot list", dir.display()))? {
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
        }
    }
}

/// Frame-aligned ground truth of the LA-R metrics of `query`: the tolerance from
/// `metrics.json`, the reference traversal from the LA-RC metrics, the only reference of the
/// map, or the LA-R ground-truth description (`frame-aligned ±2 (day_left → day_right)`).
pub(crate) fn frame_truth(
    metrics: &RunMetrics,
    query: &str,
    catalog: &LocationCatalog,
) -> Result<Truth, String> {
    let lar = metrics.lar.get(query);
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
    let mut refs: Vec<&str> = catalog.spans().iter().map(|s| s.traversal.as_str()).collect();
    refs.dedup();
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
