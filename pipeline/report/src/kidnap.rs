//! The LA-R figures of the kidnapping experiment (thesis §3.2): one query group of partition A
//! against every known location group (Fig. 3.4), both partitions' ROC curves (Fig. 3.6) and
//! each partition's score matrix (Fig. 3.7). True locations are those the kidnap stage counted
//! its forced choices against (`kidnap/truth_<partition>.parquet`).

use std::collections::BTreeMap;

use larc_metrics::retrieval::KidnapPartition;
use larc_schemas::location_index::LocationCatalog;

use larc_kernels::score::{ScoresTable, read_scores};

use crate::data::{self, Kidnap, Run, Truth};
use crate::retrieval::MAX_MATRIX_CELLS;
use crate::{Builder, Error, Result, fmt3, retrieval};

/// One partition of the kidnapping experiment as the figures need it.
struct Partition {
    /// `A` or `B`.
    name: &'static str,
    scores: ScoresTable,
    /// The query groups of the scores.
    queries: LocationCatalog,
    /// The true locations, or why they are not marked.
    truth: Result<Truth, String>,
    /// The partition's row of `kidnap/metrics.parquet`.
    metrics: Option<KidnapPartition>,
}

/// Figs. 3.4, 3.6 and 3.7 of the kidnapping experiment, or why they were skipped.
pub(crate) fn figures(run: &Run, start: Option<u32>, b: &mut Builder) -> Result<()> {
    let Some(k) = &run.kidnap else {
        for (fig, what) in [
            (
                "3.4",
                "kidnapping: one query group against all location groups",
            ),
            ("3.6", "kidnapping ROC curves"),
            ("3.7", "kidnapping score matrices"),
        ] {
            b.skip(fig, what, "the kidnapping experiment did not run (no kidnap/scores_A.parquet and scores_B.parquet)");
        }
        return Ok(());
    };
    let parts = read_partitions(k)?;
    if let Some(part) = parts.first() {
        query_scores_figure(k, part, start, b)?;
    }
    roc_figure(k, &parts, b)?;
    for part in &parts {
        score_matrix_figure(k, part, b)?;
    }
    Ok(())
}

/// Both partitions' scores and true locations.
fn read_partitions(k: &Kidnap) -> Result<Vec<Partition>> {
    let dir = &k.dir;
    let kidnap = k.report.as_ref();
    let mut parts = Vec::new();
    for name in ["A", "B"] {
        let t = read_scores(&dir.join(format!("scores_{name}.parquet")))?;
        let Some(qcat) = t.queries.clone() else {
            return Err(Error::KidnapWithoutGroups {
                path: dir.join(format!("scores_{name}.parquet")),
            });
        };
        let truth = data::read_truth(dir, &format!("truth_{name}.parquet"), "kidnap");
        let partition = kidnap.and_then(|r| r.partitions.iter().find(|p| p.partition == name));
        parts.push(Partition {
            name,
            scores: t,
            queries: qcat,
            truth,
            metrics: partition.cloned(),
        });
    }
    Ok(parts)
}

/// Labels of a kidnap partition's locations or queries, as `larc kidnap` assigns them
/// ([`larc_kernels::kidnap::labels`]), for the axes.
fn kidnap_labels(
    catalog: &LocationCatalog,
    grouping: &str,
    map: &BTreeMap<String, String>,
) -> Vec<String> {
    let grouping = grouping.parse().unwrap_or(larc_tfidf::Grouping::Group);
    larc_kernels::kidnap::labels(catalog, grouping, map)
}

/// What a location of the kidnap scores is (`window:10`, `group`, …), as they record it.
fn grouping_of(t: &ScoresTable) -> String {
    t.provenance
        .params
        .get("location")
        .and_then(|v| v.as_str())
        .unwrap_or("group")
        .to_owned()
}

/// The traversal of a catalogue's first span (the axis description names it).
fn first_traversal(catalog: &LocationCatalog) -> &str {
    catalog
        .spans()
        .first()
        .map(|s| s.traversal.as_str())
        .unwrap_or("")
}

/// Fig. 3.4 for one partition: the query group covering the start frame.
fn query_scores_figure(
    k: &Kidnap,
    part: &Partition,
    start: Option<u32>,
    b: &mut Builder,
) -> Result<()> {
    let Partition {
        name,
        scores: t,
        queries: qcat,
        truth,
        ..
    } = part;
    let s = start.unwrap_or(0);
    let id = qcat
        .spans()
        .iter()
        .position(|sp| (sp.first_frame..=sp.last_frame).contains(&s))
        .unwrap_or(0) as u32;
    let mut v = vec![0.0; t.locations.len()];
    for r in t.rows.iter().filter(|r| r.query == id) {
        if let Some(x) = v.get_mut(r.location as usize) {
            *x = r.score;
        }
    }
    let loc_labels = kidnap_labels(&t.locations, &grouping_of(t), &k.labels);
    let label = |j: u32| loc_labels.get(j as usize).cloned().unwrap_or_default();
    let qspan = qcat.get(id);
    let qname = qspan
        .map(|sp| {
            format!(
                "{} frames {}-{}",
                sp.traversal, sp.first_frame, sp.last_frame
            )
        })
        .unwrap_or_default();
    let matches = truth.as_ref().ok().map(|tr| tr.of_id(id).to_vec());
    let title = format!("Fig. 3.4 — kidnapping, partition {name}: query group {qname}");
    let png = retrieval::query_scores(&retrieval::QueryScores {
        title: title.clone(),
        subtitle: format!(
            "TF-IDF score against each of the {} known location groups; the true one in black",
            t.locations.len()
        ),
        scores: v.clone(),
        matches: matches.clone(),
        x_desc: format!(
            "known location group ({} frames)",
            first_traversal(&t.locations)
        ),
        x_label: &label,
        match_label: "true location (same label)".to_owned(),
    })?;
    let best = retrieval::best_location(&v);
    let caption = format!(
        "Thesis Fig. 3.4 (kidnapping, §3.2): query group {qname} of partition {name} scored against the {} known location groups; best: {}{}.{}",
        t.locations.len(),
        best.map(|j| format!(
            "{} (score {:.4})",
            label(j as u32),
            v.get(j).copied().unwrap_or(0.0)
        ))
        .unwrap_or_else(|| "none".to_owned()),
        match (best, &matches) {
            (Some(j), Some(m)) if m.contains(&(j as u32)) => ", the true location",
            (Some(_), Some(_)) => ", not the true location",
            _ => "",
        },
        match truth {
            Ok(_) => String::new(),
            Err(e) => format!(" True locations not marked: {e}."),
        }
    );
    b.add(
        "3.4",
        format!("fig3_4_kidnap_{name}.png"),
        &title,
        caption,
        png,
    )
}

/// Fig. 3.6: both partitions' ROC curves, from `kidnap/metrics.parquet`.
fn roc_figure(k: &Kidnap, parts: &[Partition], b: &mut Builder) -> Result<()> {
    let Some(rows) = &k.metric_rows else {
        b.skip("3.6", "kidnapping ROC curves", "no kidnap/metrics.parquet");
        return Ok(());
    };
    let curves: Vec<retrieval::RocCurve> = parts
        .iter()
        .filter_map(|part| {
            let points = Run::roc_curve(rows, None, Some(part.name));
            (!points.is_empty()).then(|| retrieval::RocCurve {
                name: format!("partition {}", part.name),
                auc: part.metrics.as_ref().and_then(|p| p.roc_auc),
                points,
            })
        })
        .collect();
    if curves.is_empty() {
        b.skip(
            "3.6",
            "kidnapping ROC curves",
            "kidnap/metrics.parquet has no roc_curve rows",
        );
        return Ok(());
    }
    let title = "Fig. 3.6 — kidnapping ROC, both partitions";
    let png = retrieval::roc(
        title,
        "every (query group, location group) pair; chance in red",
        &curves,
    )?;
    let text: Vec<String> = parts
        .iter()
        .filter_map(|part| part.metrics.as_ref())
        .map(|p| {
            format!(
                "partition {}: AUC {}, {} of {} forced choices correct ({:.1} expected at random)",
                p.partition,
                fmt3(p.roc_auc),
                p.correct,
                p.queries,
                p.chance_correct
            )
        })
        .collect();
    let caption = format!(
        "Thesis Fig. 3.6 (the thesis: AUC 74.8 % and 77.8 %): ROC of the kidnapping experiment with locations {}; {}.",
        k.location,
        text.join("; ")
    );
    b.add(
        "3.6",
        "fig3_6_kidnap_roc.png".to_owned(),
        title,
        caption,
        png,
    )
}

/// Fig. 3.7 for one partition: every query group against every known location group.
fn score_matrix_figure(k: &Kidnap, part: &Partition, b: &mut Builder) -> Result<()> {
    let Partition {
        name,
        scores: t,
        queries: qcat,
        truth,
        metrics: p,
    } = part;
    let (nq, nl) = (qcat.len(), t.locations.len());
    if nq.saturating_mul(nl) > MAX_MATRIX_CELLS {
        b.skip(
            "3.7",
            &format!("kidnapping score matrix of partition {name}"),
            format!("{nq} × {nl} cells is more than the {MAX_MATRIX_CELLS} a readable image holds"),
        );
        return Ok(());
    }
    let mut m = vec![0.0f32; nq * nl];
    for r in &t.rows {
        if let Some(x) = m.get_mut(r.query as usize * nl + r.location as usize)
            && (r.query as usize) < nq
        {
            *x = r.score as f32;
        }
    }
    let matches = truth.as_ref().ok().map(|tr| {
        (0..nq as u32)
            .map(|i| tr.of_id(i).to_vec())
            .collect::<Vec<_>>()
    });
    let grouping = grouping_of(t);
    let ql = kidnap_labels(qcat, &grouping, &k.labels);
    let ll = kidnap_labels(&t.locations, &grouping, &k.labels);
    let qlabel = |i: u32| ql.get(i as usize).cloned().unwrap_or_default();
    let llabel = |j: u32| ll.get(j as usize).cloned().unwrap_or_default();
    let title =
        format!("Fig. 3.7 — kidnapping, partition {name}: {nq} query groups × {nl} locations");
    let png = retrieval::score_matrix(&retrieval::ScoreMatrix {
        title: title.clone(),
        subtitle: "darker = higher (each query scaled to its best); red = true location".to_owned(),
        queries: nq,
        locations: nl,
        scores: m,
        matches,
        x_desc: format!("query group ({} frames)", first_traversal(qcat)),
        y_desc: format!(
            "known location group ({} frames)",
            first_traversal(&t.locations)
        ),
        x_label: &qlabel,
        y_label: &llabel,
    })?;
    let caption = format!(
        "Thesis Fig. 3.7 (kidnapping, partition {name}): the score of each query group (columns) against each known location group (rows), darker = higher, each column scaled to its best; {}{}",
        match truth {
            Ok(_) => "the true location outlined in red.".to_owned(),
            Err(e) => format!("true locations not marked: {e}."),
        },
        p.as_ref()
            .map(|p| format!(
                " {} of {} correct, AUC {}.",
                p.correct,
                p.queries,
                fmt3(p.roc_auc)
            ))
            .unwrap_or_default()
    );
    b.add(
        "3.7",
        format!("fig3_7_kidnap_{name}.png"),
        &title,
        caption,
        png,
    )
}
