//! What a report reads from a run folder: the manifest (it makes a folder a run folder),
//! `metrics.json`, `metrics.parquet`, and which tables exist, plus the ground truth the metrics
//! counted against (the `truth` tables), so that figures can mark true matches.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use larc_metrics::retrieval::{KidnapPartition, KidnapReport, RetrievalReport};
use larc_metrics::route::RouteReport;
use larc_schemas::Table;

use larc_schemas::metrics::MetricRow;
use serde::Deserialize;

use larc_io::run_folder::{Manifest, RunFolder};
use larc_io::tables;

use crate::{Error, Result};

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
    /// The rows of `kidnap/metrics.parquet` (absent without it), for the ROC curves.
    pub metric_rows: Option<Vec<MetricRow>>,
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
    /// The profile of the run's resolved `pipeline.toml` (`thesis` for a run from before
    /// profiles, or a folder no `larc run` made).
    pub profile: String,
    /// Files the report reads that the manifest does not record (a folder put together by
    /// hand), which could not be checked.
    pub unverified: Vec<String>,
}

/// The folders and files of a run that the report reads.
const READ: [&str; 5] = ["frames/", "scores/", "posteriors/", "channels/", "kidnap/"];

/// Checks every artifact the report reads against the manifest before anything is drawn: a
/// figure or a number from an edited, truncated or lost file would be reported as the run's.
/// Returns the files it reads that no record covers (they are named in the report's notes).
fn verify_inputs(root: &Path, manifest: &Manifest) -> Result<Vec<String>> {
    let hint = || larc_io::run_folder::remake_hint(root);
    for (name, rec) in &manifest.artifacts {
        let read = READ.iter().any(|d| rec.path.starts_with(d))
            || rec.path == "metrics.parquet"
            || rec.extra_files.iter().any(|(p, _)| p == "metrics.json");
        if read {
            larc_io::run_folder::verify_artifact(root, name, rec).map_err(|problem| {
                Error::Unverified {
                    problem,
                    hint: hint(),
                }
            })?;
        }
    }
    if let Some(rec) = manifest.artifacts.get("metrics")
        && !rec.extra_files.iter().any(|(p, _)| p == "metrics.json")
    {
        return Err(Error::MetricsJsonUnrecorded {
            path: root.join("metrics.json"),
            hint: hint(),
        });
    }
    let mut unverified = Vec::new();
    let mut files: Vec<String> = ["metrics.json", "metrics.parquet"]
        .iter()
        .map(|f| (*f).to_owned())
        .collect();
    for dir in ["frames", "scores", "posteriors", "kidnap"] {
        for path in tables_in(&root.join(dir))?.into_values() {
            if let Ok(rel) = path.strip_prefix(root) {
                files.push(rel.to_string_lossy().into_owned());
            }
        }
    }
    for rel in files {
        if root.join(&rel).is_file() && manifest.owner_of(&rel).is_none() {
            unverified.push(rel);
        }
    }
    Ok(unverified)
}

impl Run {
    /// Opens `root`: it must hold a larc manifest; everything else is optional.
    pub fn open(root: &Path) -> Result<Run> {
        if !root.is_dir() {
            return Err(Error::NoSuchFolder {
                path: root.to_path_buf(),
            });
        }
        let manifest = RunFolder::read_manifest(root).map_err(|source| Error::NotRunFolder {
            path: root.to_path_buf(),
            source,
        })?;
        let unverified = verify_inputs(root, &manifest)?;
        let metrics_path = root.join("metrics.json");
        let (metrics, has_metrics_json) = if metrics_path.is_file() {
            let text = std::fs::read_to_string(&metrics_path).map_err(|source| Error::Read {
                path: metrics_path.clone(),
                source,
            })?;
            let m: RunMetrics =
                serde_json::from_str(&text).map_err(|source| Error::NotMetrics {
                    path: metrics_path.clone(),
                    source,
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
        let pipeline = larc_config::PipelineFile::read_run(root)?;
        let kidnap = read_kidnap(root, pipeline.as_ref())?;
        let profile = pipeline
            .as_ref()
            .map_or("thesis", |p| p.profile.name())
            .to_owned();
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
            profile,
            unverified,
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

/// The kidnapping experiment's files and numbers, when `kidnap/scores_{A,B}.parquet` exist;
/// its labels from the run's `pipeline`.
fn read_kidnap(
    root: &Path,
    pipeline: Option<&larc_config::PipelineFile>,
) -> Result<Option<Kidnap>> {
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
    let metric_rows = if mp.is_file() {
        Some(tables::read_rows(&mp, Table::Metrics, larc_schemas::metrics::from_batch)?.1)
    } else {
        None
    };
    let report = metric_rows.as_deref().map(kidnap_report);
    Ok(Some(Kidnap {
        dir,
        location: param("location"),
        norm: param("norm"),
        report,
        metric_rows,
        labels: pipeline
            .and_then(|p| p.kidnap.as_ref())
            .map(|k| k.labels.clone())
            .unwrap_or_default(),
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
                warnings: Vec::new(),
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
        warnings: Vec::new(),
    }
}

/// `<dir>/<name>.parquet` files by name, sorted; an absent folder has none.
fn tables_in(dir: &Path) -> Result<BTreeMap<String, PathBuf>> {
    let mut out = BTreeMap::new();
    if !dir.is_dir() {
        return Ok(out);
    }
    let list = |source| Error::List {
        path: dir.to_path_buf(),
        source,
    };
    for entry in std::fs::read_dir(dir).map_err(list)? {
        let path = entry.map_err(list)?.path();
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

/// Which locations truly match each query of one query traversal (or kidnap partition), as
/// the metrics counted it: the run's `truth/<q>.parquet` (or `kidnap/truth_<partition>.parquet`).
pub(crate) use larc_metrics::truth::TruthTable as Truth;

/// The ground truth the metrics of query traversal `query` counted against.
pub(crate) fn truth_of(run: &Run, query: &str) -> Result<Truth, String> {
    read_truth(&run.root, &format!("truth/{query}.parquet"), "truth")
}

/// The truth table `rel` of run `root`, written by `stage`; why not, when it cannot be read.
pub(crate) fn read_truth(root: &Path, rel: &str, stage: &str) -> Result<Truth, String> {
    let path = root.join(rel);
    if !path.is_file() {
        return Err(format!(
            "the run has no {rel} (written by the {stage} stage of this larc; rerun `larc stage {stage}`)"
        ));
    }
    // The whole chain, as the binary prints it.
    larc_kernels::metrics::read_truth(&path).map_err(|e| larc_io::progress::error_chain(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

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
