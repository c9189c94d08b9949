//! `larc kidnap`: the forced-choice (kidnapping) protocol of thesis §3.2.
//!
//! Two sets of locations, A and B. Each is used once as the known locations (indexed) and once
//! as the places the robot is "kidnapped" into (queries grouped the same way); the two
//! partitions are reported separately and together, with the chance level next to the
//! accuracy. A query is correct when its best-scoring location has its label: for windows of
//! frame-aligned traversals the label is the frame range (`10-19`), for group locations the
//! traversal's name or what a label map says (e.g. panorama → room).

use std::collections::BTreeMap;
use std::path::Path;

use larc_schemas::location_index::LocationCatalog;
use larc_schemas::metrics::MetricRow;
use larc_schemas::{Provenance, Table, scores};
use larc_tfidf::{Grouping, IndexParams, Queries, ScoreParams, TfidfIndex};
use serde::Serialize;

use crate::index::{WordsInput, read_words};
use larc_io::tables::{self, Input};

use crate::{Error, Result};

/// What `larc kidnap` reports.
#[derive(Clone, Debug, Serialize)]
pub struct KidnapOutcome {
    pub location: String,
    pub norm: String,
    #[serde(flatten)]
    pub report: larc_metrics::retrieval::KidnapReport,
}

/// Labels of a catalogue's locations: the label map's value for the traversal when there is
/// one, else the span's own label, else the frame range for windows. Equal labels are the same
/// place (the report names a partition's locations by them too).
pub fn labels(
    catalog: &LocationCatalog,
    grouping: Grouping,
    map: &BTreeMap<String, String>,
) -> Vec<String> {
    let ranges = larc_metrics::retrieval::frame_range_labels(catalog);
    catalog
        .spans()
        .iter()
        .zip(ranges)
        .map(|(s, range)| match (map.get(&s.traversal), grouping) {
            (Some(l), _) => l.clone(),
            (None, Grouping::Group) => s.label.clone().unwrap_or_else(|| s.traversal.clone()),
            (None, _) => range,
        })
        .collect()
}

/// Reads a label map CSV: `traversal,label` per line (a header line is allowed).
pub fn read_label_map(path: &Path) -> Result<BTreeMap<String, String>> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let mut out = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || (i == 0 && line.eq_ignore_ascii_case("traversal,label")) {
            continue;
        }
        let (t, l) = line.split_once(',').ok_or_else(|| Error::LabelMapLine {
            path: path.to_path_buf(),
            line: i + 1,
        })?;
        out.insert(t.trim().to_owned(), l.trim().to_owned());
    }
    Ok(out)
}

/// One partition: index `known`, query with `kidnapped`.
fn partition(
    name: &str,
    known: &WordsInput,
    kidnapped: &WordsInput,
    grouping: Grouping,
    norm: larc_tfidf::Norm,
    map: &BTreeMap<String, String>,
    out: Option<&Path>,
) -> Result<(larc_metrics::retrieval::KidnapPartition, Vec<MetricRow>)> {
    let iparams = IndexParams {
        location: grouping,
        ..Default::default()
    };
    let index =
        TfidfIndex::build(&known.rows, &known.counts, None, &iparams).map_err(|source| {
            Error::KidnapIndex {
                partition: name.to_owned(),
                source,
            }
        })?;
    let sparams = ScoreParams {
        query: grouping,
        norm,
        ..Default::default()
    };
    let queries = Queries::build(&index, &kidnapped.rows, &kidnapped.counts, None, &sparams)
        .map_err(|source| Error::KidnapQueries {
            partition: name.to_owned(),
            source,
        })?;
    let rows = index.score(&queries, &sparams)?;
    let locations = index.catalog();
    let query_catalog = queries.catalog().ok_or(Error::KidnapUngrouped)?;
    if let Some(dir) = out {
        let prov = Provenance::new(Table::Scores, "kidnap", serde_json::json!({"partition": name, "location": grouping.to_string(), "norm": norm.name()}))
            .with_traversals(queries.counts().clone())
            .with_extra("locations", locations.to_json())
            .with_extra("queries", query_catalog.to_json())
            .with_extra("norm", norm.name());
        tables::write_table(
            &dir.join(format!("scores_{name}.parquet")),
            &prov,
            &[scores::to_batch(&rows)?],
        )?;
    }
    let loc_labels = labels(&locations, grouping, map);
    let query_labels = labels(&query_catalog, grouping, map);
    let (result, metric_rows, truth) = larc_metrics::retrieval::kidnap_partition(
        name,
        &rows,
        &locations,
        &query_catalog,
        &loc_labels,
        &query_labels,
    )?;
    if let Some(dir) = out {
        let prov = Provenance::new(
            Table::Truth,
            "kidnap",
            serde_json::json!({"partition": name, "location": grouping.to_string()}),
        )
        .with_traversals(queries.counts().clone())
        .with_extra(larc_schemas::truth::META_KEY, truth.meta.to_json());
        tables::write_table(
            &dir.join(format!("truth_{name}.parquet")),
            &prov,
            &[larc_schemas::truth::to_batch(truth.rows())?],
        )?;
    }
    Ok((result, metric_rows))
}

/// Runs both partitions. With `out`, writes each partition's scores and the metrics table there.
pub fn kidnap(
    a: &[Input],
    b: &[Input],
    grouping: Grouping,
    norm: larc_tfidf::Norm,
    label_map: &BTreeMap<String, String>,
    out: Option<&Path>,
) -> Result<(KidnapOutcome, Vec<MetricRow>)> {
    if grouping == Grouping::Image {
        return Err(Error::KidnapImages);
    }
    if let Some(dir) = out {
        let inputs: Vec<&Path> = a.iter().chain(b).map(|i| i.path.as_path()).collect();
        for name in [
            "scores_A.parquet",
            "scores_B.parquet",
            "truth_A.parquet",
            "truth_B.parquet",
            "metrics.parquet",
        ] {
            tables::refuse_overwriting_input(&dir.join(name), &inputs)?;
        }
        std::fs::create_dir_all(dir).map_err(|source| Error::Create {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let wa = read_words(a)?;
    let wb = read_words(b)?;
    let (pa, mut rows) = partition("A", &wa, &wb, grouping, norm, label_map, out)?;
    let (pb, rb) = partition("B", &wb, &wa, grouping, norm, label_map, out)?;
    rows.extend(rb);
    let (report, total) = larc_metrics::retrieval::kidnap(vec![pa, pb]);
    rows.extend(total);
    if let Some(dir) = out {
        let prov = Provenance::new(
            Table::Metrics,
            "kidnap",
            serde_json::json!({"location": grouping.to_string(), "norm": norm.name()}),
        );
        tables::write_table(
            &dir.join("metrics.parquet"),
            &prov,
            &[larc_schemas::metrics::to_batch(&rows)?],
        )?;
    }
    Ok((
        KidnapOutcome {
            location: grouping.to_string(),
            norm: norm.name().to_owned(),
            report,
        },
        rows,
    ))
}

/// The outcome as a short table in the thesis' terms.
pub fn render(o: &KidnapOutcome) -> String {
    let mut s = format!(
        "kidnapping (forced choice), locations {}, norm {}\n",
        o.location, o.norm
    );
    s += "partition  correct/queries  accuracy  chance  ROC AUC  without match\n";
    for p in &o.report.partitions {
        s += &format!(
            "{:<10} {:>7}/{:<7}  {:>8.3}  {:>6.1}  {:>7}  {}\n",
            p.partition,
            p.correct,
            p.queries,
            p.accuracy,
            p.chance_correct,
            p.roc_auc
                .map(|a| format!("{a:.3}"))
                .unwrap_or_else(|| "-".into()),
            p.queries_without_match
        );
    }
    s += &format!(
        "both       {:>7}/{:<7}  {:>8.3}  {:>6.1}\n",
        o.report.correct, o.report.queries, o.report.accuracy, o.report.chance_correct
    );
    for w in &o.report.warnings {
        s += &format!("      NOT A MEASUREMENT: {w}\n");
    }
    s
}
