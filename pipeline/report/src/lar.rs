//! The LA-R figures of thesis chapter 3 for the image queries: one query's scores over every
//! location (Fig. 3.4), the ROC curves (Fig. 3.6) and the score matrix (Fig. 3.7) of each
//! query traversal.

use std::collections::BTreeMap;

use larc_kernels::score::ScoresTable;

use crate::data::{self, Run, Truth};
use crate::retrieval::MAX_MATRIX_CELLS;
use crate::{Builder, Labels, Result, file_part, fmt3, query_list, retrieval};

/// Figs. 3.4, 3.6 and 3.7 of the run's scores tables, or why they were skipped.
pub(crate) fn figures(
    run: &Run,
    scores: &BTreeMap<String, ScoresTable>,
    query: Option<&str>,
    start: Option<u32>,
    b: &mut Builder,
) -> Result<()> {
    if scores.is_empty() {
        for (fig, what) in [
            ("3.4", "TF-IDF scores of one query"),
            ("3.6", "ROC curves"),
            ("3.7", "score matrix"),
        ] {
            b.skip(fig, what, "the run has no scores tables (scores/*.parquet)");
        }
        return Ok(());
    }
    query_scores_figure(run, scores, query, start, b)?;
    roc_figure(run, scores, b)?;
    for (q, t) in scores {
        score_matrix_figure(run, q, t, b)?;
    }
    Ok(())
}

/// Fig. 3.4: the query of the query traversal covering the start frame, over every location.
fn query_scores_figure(
    run: &Run,
    scores: &BTreeMap<String, ScoresTable>,
    query: Option<&str>,
    start: Option<u32>,
    b: &mut Builder,
) -> Result<()> {
    let (Some(q), Some(start), Some(t)) = (query, start, query.and_then(|q| scores.get(q))) else {
        b.skip(
            "3.4",
            "TF-IDF scores of one query",
            format!(
                "no scores table for the query traversal {}",
                query.unwrap_or("-")
            ),
        );
        return Ok(());
    };
    let queries = query_list(t, q);
    let truth = data::truth_of(run, q);
    let pick = queries
        .iter()
        .find(|(_, a, z)| (*a..=*z).contains(&start))
        .or(queries.first())
        .copied();
    let Some((id, first, last)) = pick else {
        b.skip(
            "3.4",
            "TF-IDF scores of one query",
            format!("{q} has no queries"),
        );
        return Ok(());
    };
    let v = scores_of_query(t, q, id);
    let labels = Labels::of(&t.locations);
    let label = |j: u32| labels.label(j);
    let matches = truth.as_ref().ok().map(|tr| tr.of_id(id).to_vec());
    let qname = if first == last {
        format!("frame {first}")
    } else {
        format!("frames {first}-{last}")
    };
    let title = format!(
        "Fig. 3.4 — {} of {q} query {qname} over {} locations",
        evidence(t).plural,
        v.len()
    );
    let png = retrieval::query_scores(&retrieval::QueryScores {
        subtitle: match &truth {
            Ok(tr) => format!("true matches ({}) in black", tr.meta.caption),
            Err(_) => "true matches not marked (see the caption)".to_owned(),
        },
        title: title.clone(),
        scores: v.clone(),
        matches: matches.clone(),
        x_desc: labels.desc("location"),
        x_label: &label,
        match_label: "true match".to_owned(),
    })?;
    let caption = query_scores_caption(
        evidence(t),
        q,
        &qname,
        &v,
        &truth,
        matches.as_deref(),
        &label,
    );
    b.add(
        "3.4",
        format!("fig3_4_scores_{}.png", file_part(q)),
        &title,
        caption,
        png,
    )?;
    channel_figures(run, q, (id, &qname), &truth, b)
}

/// What a scores table's scores are, for titles and captions, from the stage that made it.
#[derive(Clone, Copy)]
struct Evidence {
    plural: &'static str,
    one: &'static str,
}

fn evidence(t: &ScoresTable) -> Evidence {
    let norm = t.provenance.extra.get("norm").map(String::as_str);
    match (t.provenance.stage.as_str(), norm) {
        ("global", Some(n)) if n.starts_with("thumbnail") => Evidence {
            plural: "thumbnail SAD scores",
            one: "the SAD score of patch-normalised thumbnails (normalised per query)",
        },
        ("global", _) => Evidence {
            plural: "shift-HOG scores",
            one: "the shift-HOG score (normalised per query)",
        },
        ("fusion", _) => Evidence {
            plural: "fused scores",
            one: "the fused score (shift-HOG and TF-IDF, normalised per query)",
        },
        _ => Evidence {
            plural: "TF-IDF scores",
            one: "the TF-IDF score (eq. 3.4)",
        },
    }
}

/// Fig. 3.4 once per channel of a fused run (`channels/<channel>/<q>.parquet`): the same query
/// against every location by each channel alone, and whether that channel's best is a true
/// match — which channel found the place.
fn channel_figures(
    run: &Run,
    q: &str,
    (id, qname): (u32, &str),
    truth: &Result<Truth, String>,
    b: &mut Builder,
) -> Result<()> {
    for channel in ["global", "words"] {
        let path = run
            .root
            .join("channels")
            .join(channel)
            .join(format!("{q}.parquet"));
        if !path.is_file() {
            continue;
        }
        let t = larc_kernels::score::read_scores(&path)?;
        let v = scores_of_query(&t, q, id);
        let labels = Labels::of(&t.locations);
        let label = |j: u32| labels.label(j);
        let matches = truth.as_ref().ok().map(|tr| tr.of_id(id).to_vec());
        let found = retrieval::best_location(&v)
            .map(|j| matches.as_ref().is_some_and(|m| m.contains(&(j as u32))));
        let title = format!(
            "Fig. 3.4, {channel} channel — {} of {q} query {qname}",
            evidence(&t).plural
        );
        let png = retrieval::query_scores(&retrieval::QueryScores {
            subtitle: format!(
                "the {channel} channel alone; {}",
                match found {
                    Some(true) => "its best is a true match",
                    Some(false) => "its best is not a true match",
                    None => "it scored nothing",
                }
            ),
            title: title.clone(),
            scores: v.clone(),
            matches: matches.clone(),
            x_desc: labels.desc("location"),
            x_label: &label,
            match_label: "true match".to_owned(),
        })?;
        let caption = query_scores_caption(
            evidence(&t),
            q,
            qname,
            &v,
            truth,
            matches.as_deref(),
            &label,
        );
        b.add(
            "3.4",
            format!("fig3_4_{channel}_scores_{}.png", file_part(q)),
            &title,
            format!("The {channel} channel of the fused scores. {caption}"),
            png,
        )?;
    }
    Ok(())
}

/// The score of query `id` of traversal `q` against each location (0 where no row).
fn scores_of_query(t: &ScoresTable, q: &str, id: u32) -> Vec<f64> {
    let mut v = vec![0.0; t.locations.len()];
    for r in t
        .rows
        .iter()
        .filter(|r| r.query_traversal == q && r.query == id)
    {
        if let Some(x) = v.get_mut(r.location as usize) {
            *x = r.score;
        }
    }
    v
}

/// Fig. 3.4's caption: the best location, whether it is a true match, and the true matches.
fn query_scores_caption(
    evidence: Evidence,
    q: &str,
    qname: &str,
    v: &[f64],
    truth: &Result<Truth, String>,
    matches: Option<&[u32]>,
    label: &dyn Fn(u32) -> String,
) -> String {
    let best = retrieval::best_location(v);
    let mut caption = format!(
        "Thesis Fig. 3.4 for image locations: {} of {q} query {qname} against each of the {} locations of the map; ",
        evidence.one,
        v.len()
    );
    match best {
        Some(j) => {
            let correct = matches.map(|m| m.contains(&(j as u32)));
            caption += &format!(
                "the best is location {} (score {:.4}){}",
                label(j as u32),
                v.get(j).copied().unwrap_or(0.0),
                match correct {
                    Some(true) => ", a true match",
                    Some(false) => ", not a true match",
                    None => "",
                }
            );
        }
        None => caption += "no location shares a term with it",
    }
    match (truth, matches) {
        (Ok(tr), Some(m)) => {
            caption += &format!("; {} true matches ({}) in black.", m.len(), tr.meta.caption)
        }
        (Err(e), _) => caption += &format!("; true matches not marked: {e}."),
        _ => caption += ".",
    }
    caption
}

/// Fig. 3.6: the ROC curves of every query traversal, from `metrics.parquet`.
fn roc_figure(run: &Run, scores: &BTreeMap<String, ScoresTable>, b: &mut Builder) -> Result<()> {
    let Some(rows) = &run.metric_rows else {
        b.skip(
            "3.6",
            "ROC curves",
            "the run has no metrics.parquet (the curves are stored there)",
        );
        return Ok(());
    };
    let curves: Vec<retrieval::RocCurve> = scores
        .keys()
        .filter_map(|q| {
            let points = Run::roc_curve(rows, Some(q), None);
            (!points.is_empty()).then(|| retrieval::RocCurve {
                name: q.clone(),
                auc: run.metrics.lar.get(q).and_then(|r| r.roc_auc),
                points,
            })
        })
        .collect();
    if curves.is_empty() {
        b.skip(
            "3.6",
            "ROC curves",
            "metrics.parquet has no roc_curve rows of the query traversals",
        );
        return Ok(());
    }
    let title = "Fig. 3.6 — ROC of LA-R over all (query, location) pairs";
    let png = retrieval::roc(
        title,
        "one curve per query traversal; chance in red",
        &curves,
    )?;
    let parts: Vec<String> = curves
        .iter()
        .map(|c| {
            let r = run.metrics.lar.get(&c.name);
            format!(
                "{}: AUC {}{}",
                c.name,
                fmt3(c.auc),
                r.map(|r| format!(
                    " over {} positive and {} negative pairs ({})",
                    r.positive_pairs, r.negative_pairs, r.ground_truth
                ))
                .unwrap_or_default()
            )
        })
        .collect();
    let caption = format!(
        "Thesis Fig. 3.6: true positive rate against false positive rate as the score threshold falls, every (query, location) pair a yes/no decision; the red diagonal is chance. {}.",
        parts.join("; ")
    );
    b.add("3.6", "fig3_6_roc.png".to_owned(), title, caption, png)
}

/// Fig. 3.7: the score matrix of query traversal `q`, unless it is empty or too large.
fn score_matrix_figure(run: &Run, q: &str, t: &ScoresTable, b: &mut Builder) -> Result<()> {
    let queries = query_list(t, q);
    let (nq, nl) = (queries.len(), t.locations.len());
    if nq == 0 || nl == 0 {
        b.skip(
            "3.7",
            &format!("score matrix of {q}"),
            "no queries or no locations",
        );
        return Ok(());
    }
    if nq.saturating_mul(nl) > MAX_MATRIX_CELLS {
        b.skip(
            "3.7",
            &format!("score matrix of {q}"),
            format!("{nq} × {nl} cells is more than the {MAX_MATRIX_CELLS} a readable image holds"),
        );
        return Ok(());
    }
    let m = score_matrix_of(t, q, &queries);
    let truth = data::truth_of(run, q);
    let matches = truth.as_ref().ok().map(|tr| {
        queries
            .iter()
            .map(|&(id, _, _)| tr.of_id(id).to_vec())
            .collect::<Vec<_>>()
    });
    let labels = Labels::of(&t.locations);
    let ylabel = |j: u32| labels.label(j);
    let qlabel = |i: u32| match queries.get(i as usize) {
        Some(&(_, a, z)) if a == z => a.to_string(),
        Some(&(_, a, z)) => format!("{a}-{z}"),
        None => String::new(),
    };
    let title = format!("Fig. 3.7 — TF-IDF score matrix, {q} queries × {nl} locations");
    let png = retrieval::score_matrix(&retrieval::ScoreMatrix {
        title: title.clone(),
        subtitle: match &truth {
            Ok(tr) => format!(
                "darker = higher (each query scaled to its best); red = true matches ({})",
                tr.meta.caption
            ),
            Err(_) => "darker = higher (each query scaled to its best); true matches not marked"
                .to_owned(),
        },
        queries: nq,
        locations: nl,
        scores: m,
        matches: matches.clone(),
        x_desc: format!("query ({q} frame)"),
        y_desc: labels.desc("location"),
        x_label: &qlabel,
        y_label: &ylabel,
    })?;
    let mut caption = format!(
        "Thesis Fig. 3.7: the TF-IDF score of each of the {nq} {q} queries (columns, left to right) against each of the {nl} locations (rows, bottom to top) as a grey level, darker = higher, each column scaled to its own best score"
    );
    match (&truth, run.metrics.lar.get(q)) {
        (Ok(tr), Some(r)) => {
            caption += &format!(
                "; true matches ({}) outlined in red. Recall@1 {:.3}, ROC AUC {}.",
                tr.meta.caption,
                r.recall_at_1,
                fmt3(r.roc_auc)
            )
        }
        (Ok(tr), None) => {
            caption += &format!("; true matches ({}) outlined in red.", tr.meta.caption)
        }
        (Err(e), _) => caption += &format!("; true matches not marked: {e}."),
    }
    b.add(
        "3.7",
        format!("fig3_7_matrix_{}.png", file_part(q)),
        &title,
        caption,
        png,
    )
}

/// The scores of traversal `q`'s queries (row-major, one row of locations per query).
fn score_matrix_of(t: &ScoresTable, q: &str, queries: &[(u32, u32, u32)]) -> Vec<f32> {
    let nl = t.locations.len();
    let pos: BTreeMap<u32, usize> = queries.iter().enumerate().map(|(i, q)| (q.0, i)).collect();
    let mut m = vec![0.0f32; queries.len() * nl];
    for r in t.rows.iter().filter(|r| r.query_traversal == *q) {
        if let Some(&i) = pos.get(&r.query)
            && let Some(x) = m.get_mut(i * nl + r.location as usize)
        {
            *x = r.score as f32;
        }
    }
    m
}
