//! `larc report RUN`: the thesis' figures and a one-page summary from a run folder's tables.
//!
//! The report is written to `RUN/report/`: one PNG per figure, `report.md` and `index.html`
//! (the same page in both forms, the plots inline), each file atomically. Figures follow
//! Kazeka (2010): LA-R (chapter 3) — one query's TF-IDF scores over every location (Fig. 3.4),
//! ROC curves (3.6), the score matrix (3.7), for the image queries and for the kidnapping
//! partitions; LA-RC (chapter 4) — the posterior over the first four steps of one run with the
//! query and matched images (4.3–4.5), the positional entropy of that run (4.6) and under the
//! thesis' three transition matrices (4.7), the maxima maps (4.8), entropy box plots (4.9) and
//! misses per step (4.12).
//!
//! Every figure is drawn only from inputs that exist; the page lists what was skipped and
//! why. The numbers come from the run: `metrics.json` (summary table, AUCs, per-step
//! statistics), `metrics.parquet` and `kidnap/metrics.parquet` (ROC curves), the `scores` and
//! `posteriors` tables. Full posteriors are not stored (the posteriors keep the top K), so the
//! single-run figures re-run the forward filter ([`larc_hmm::ForwardFilter`]) over the scores
//! with the parameters recorded in the posteriors table, and the report checks the recomputed
//! entropies against the table. True matches are marked with the ground truth the metrics
//! used, read from the run's `ground_truth.json` (the metrics stage writes it with its table);
//! kidnap partitions' labels are matched by the metrics' own rule and checked against the
//! forced-choice count. Without them the marks are left out and the caption says why.
//!
//! Output is deterministic (no timestamps; fixed fonts, sizes and colours), so the same run
//! gives the same bytes.

mod data;
mod page;
mod plot;
mod retrieval;
mod route;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use larc_schemas::location_index::LocationCatalog;
use larc_schemas::posteriors::{PosteriorRow, RunKind};
use larc_schemas::{Table, frames, posteriors};
use serde::Serialize;

pub use data::RunMetrics;
use data::{Run, Truth};

use larc_io::run_folder::write_atomic;
use larc_io::tables;
use larc_kernels::score::{ScoresTable, read_scores};

/// Which query traversal and start the single-query and single-run figures use.
#[derive(Clone, Debug, Default)]
pub struct ReportOptions {
    /// Default: the first query traversal (by name) with posteriors, else with scores.
    pub query: Option<String>,
    /// Query frame the single run starts at (and the query of Fig. 3.4). Default: the middle of
    /// the traversal, early enough for ten steps.
    pub start: Option<u32>,
}

/// One figure written.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Figure {
    /// The thesis figure it reproduces, e.g. `3.4` or `4.3–4.5`.
    pub thesis: String,
    /// File name inside `report/`.
    pub file: String,
    pub title: String,
    /// What the figure shows, with its numbers.
    pub caption: String,
    pub width: u32,
    pub height: u32,
}

/// A figure not drawn, and why.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Skipped {
    pub thesis: String,
    pub what: String,
    pub reason: String,
}

/// What `larc report` wrote.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub dir: PathBuf,
    pub index_html: PathBuf,
    pub markdown: PathBuf,
    /// The query traversal and start of the single-query figures.
    pub query: Option<String>,
    pub start: Option<u32>,
    pub figures: Vec<Figure>,
    pub skipped: Vec<Skipped>,
    /// Checks and remarks (e.g. recomputed entropies match the posteriors table).
    pub notes: Vec<String>,
}

/// Figures, skips and notes as they are produced; PNGs are written at once.
struct Builder {
    dir: PathBuf,
    figures: Vec<Figure>,
    skipped: Vec<Skipped>,
    notes: Vec<String>,
}

impl Builder {
    fn add(
        &mut self,
        thesis: &str,
        file: String,
        title: &str,
        caption: String,
        png: plot::Png,
    ) -> anyhow::Result<()> {
        write_atomic(&self.dir.join(&file), &png.bytes)?;
        self.figures.push(Figure {
            thesis: thesis.to_owned(),
            file,
            title: title.to_owned(),
            caption,
            width: png.width,
            height: png.height,
        });
        Ok(())
    }

    fn skip(&mut self, thesis: &str, what: &str, reason: impl Into<String>) {
        self.skipped.push(Skipped {
            thesis: thesis.to_owned(),
            what: what.to_owned(),
            reason: reason.into(),
        });
    }
}

/// Writes `run/report/` and returns what it holds.
pub fn report(run_dir: &Path, opts: &ReportOptions) -> anyhow::Result<Report> {
    let run = Run::open(run_dir)?;
    let dir = run_dir.join("report");
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let mut b = Builder {
        dir: dir.clone(),
        figures: Vec::new(),
        skipped: Vec::new(),
        notes: Vec::new(),
    };
    let mut scores: BTreeMap<String, ScoresTable> = BTreeMap::new();
    for (name, path) in &run.scores {
        scores.insert(name.clone(), read_scores(path)?);
    }
    let query = select_query(&run, opts)?;
    let start = match &query {
        Some(q) => Some(select_start(q, scores.get(q), opts.start)?),
        None => None,
    };

    lar_figures(&run, &scores, query.as_deref(), start, &mut b)?;
    kidnap_figures(&run, start, &mut b)?;
    larc_figures(&run, &scores, query.as_deref(), start, &mut b)?;
    remove_stale_figures(&dir, &b.figures)?;

    let report = Report {
        index_html: dir.join("index.html"),
        markdown: dir.join("report.md"),
        dir,
        query,
        start,
        figures: b.figures,
        skipped: b.skipped,
        notes: b.notes,
    };
    let page = page::Page::new(&run, &report);
    write_atomic(&report.markdown, page.markdown().as_bytes())?;
    write_atomic(&report.index_html, page.html().as_bytes())?;
    Ok(report)
}

/// The query traversal asked for (it must exist), else the first with posteriors, else with
/// scores.
fn select_query(run: &Run, opts: &ReportOptions) -> anyhow::Result<Option<String>> {
    if let Some(q) = &opts.query {
        if run.scores.contains_key(q) || run.posteriors.contains_key(q) {
            return Ok(Some(q.clone()));
        }
        let known: Vec<&str> = run
            .scores
            .keys()
            .chain(run.posteriors.keys())
            .map(String::as_str)
            .collect();
        bail!(
            "--query {q}: the run has no scores or posteriors of that traversal (it has: {})",
            if known.is_empty() {
                "none".to_owned()
            } else {
                known.join(", ")
            }
        );
    }
    Ok(run
        .posteriors
        .keys()
        .next()
        .or_else(|| run.scores.keys().next())
        .cloned())
}

/// The start asked for (it must be a frame of the query traversal), else the middle of the
/// traversal, early enough for ten steps where the traversal is long enough.
fn select_start(
    query: &str,
    scores: Option<&ScoresTable>,
    asked: Option<u32>,
) -> anyhow::Result<u32> {
    let frames = scores.and_then(|s| s.provenance.traversals.get(query).copied());
    match (asked, frames) {
        (Some(s), Some(n)) if s >= n => bail!(
            "--start {s}: {query} has {n} query frames (0..={})",
            n.saturating_sub(1)
        ),
        (Some(s), _) => Ok(s),
        (None, Some(n)) => Ok((n / 2).min(n.saturating_sub(10))),
        (None, None) => Ok(0),
    }
}

/// Labels and axis descriptions of a catalogue's locations.
struct Labels {
    single_frames: bool,
    traversals: Vec<String>,
    spans: Vec<(u32, u32)>,
}

impl Labels {
    fn of(catalog: &LocationCatalog) -> Labels {
        let mut traversals: Vec<String> = catalog
            .spans()
            .iter()
            .map(|s| s.traversal.clone())
            .collect();
        traversals.dedup();
        Labels {
            single_frames: catalog
                .spans()
                .iter()
                .all(|s| s.first_frame == s.last_frame),
            traversals,
            spans: catalog
                .spans()
                .iter()
                .map(|s| (s.first_frame, s.last_frame))
                .collect(),
        }
    }

    /// A tick label: the frame (single-frame locations of one traversal), the frame range
    /// (groups), or the location id (several traversals).
    fn label(&self, j: u32) -> String {
        if self.traversals.len() > 1 {
            return j.to_string();
        }
        match self.spans.get(j as usize) {
            Some(&(a, b)) if self.single_frames || a == b => a.to_string(),
            Some(&(a, b)) => format!("{a}-{b}"),
            None => j.to_string(),
        }
    }

    fn desc(&self, what: &str) -> String {
        match self.traversals.as_slice() {
            [one] if self.single_frames => format!("{what} ({one} frame)"),
            [one] => format!("{what} ({one} frames)"),
            _ => format!("{what} id ({})", self.traversals.join(", ")),
        }
    }
}

/// (id, first frame, last frame) of every query of `traversal` in a scores table.
fn query_list(t: &ScoresTable, traversal: &str) -> Vec<(u32, u32, u32)> {
    match &t.queries {
        Some(cat) => cat
            .spans()
            .iter()
            .enumerate()
            .filter(|(_, s)| s.traversal == traversal)
            .map(|(i, s)| (i as u32, s.first_frame, s.last_frame))
            .collect(),
        None => (0..t.provenance.traversals.get(traversal).copied().unwrap_or(0))
            .map(|f| (f, f, f))
            .collect(),
    }
}

fn lar_figures(
    run: &Run,
    scores: &BTreeMap<String, ScoresTable>,
    query: Option<&str>,
    start: Option<u32>,
    b: &mut Builder,
) -> anyhow::Result<()> {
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
    // Fig. 3.4: one query over every location.
    match (query, start, query.and_then(|q| scores.get(q))) {
        (Some(q), Some(start), Some(t)) => {
            let queries = query_list(t, q);
            let truth = data::truth_of(run, q);
            let pick = queries
                .iter()
                .find(|(_, a, z)| (*a..=*z).contains(&start))
                .or(queries.first())
                .copied();
            if let Some((id, first, last)) = pick {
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
                let labels = Labels::of(&t.locations);
                let label = |j: u32| labels.label(j);
                let matches = truth.as_ref().ok().map(|tr| tr.matches(id));
                let qname = if first == last {
                    format!("frame {first}")
                } else {
                    format!("frames {first}-{last}")
                };
                let best = retrieval::best_location(&v);
                let title = format!(
                    "Fig. 3.4 — TF-IDF scores of {q} query {qname} over {} locations",
                    v.len()
                );
                let png = retrieval::query_scores(&retrieval::QueryScores {
                    subtitle: match &truth {
                        Ok(tr) => format!("true matches ({}) in black", tr.describe()),
                        Err(_) => "true matches not marked (see the caption)".to_owned(),
                    },
                    title: title.clone(),
                    scores: v.clone(),
                    matches: matches.clone(),
                    x_desc: labels.desc("location"),
                    x_label: &label,
                    match_label: "true match".to_owned(),
                })?;
                let mut caption = format!(
                    "Thesis Fig. 3.4 for image locations: the TF-IDF score (eq. 3.4) of {q} query {qname} against each of the {} locations of the map; ",
                    v.len()
                );
                match best {
                    Some(j) => {
                        let correct = matches.as_ref().map(|m| m.contains(&(j as u32)));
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
                match (&truth, &matches) {
                    (Ok(tr), Some(m)) => {
                        caption +=
                            &format!("; {} true matches ({}) in black.", m.len(), tr.describe())
                    }
                    (Err(e), _) => caption += &format!("; true matches not marked: {e}."),
                    _ => caption += ".",
                }
                b.add(
                    "3.4",
                    format!("fig3_4_scores_{}.png", file_part(q)),
                    &title,
                    caption,
                    png,
                )?;
            } else {
                b.skip(
                    "3.4",
                    "TF-IDF scores of one query",
                    format!("{q} has no queries"),
                );
            }
        }
        _ => b.skip(
            "3.4",
            "TF-IDF scores of one query",
            format!(
                "no scores table for the query traversal {}",
                query.unwrap_or("-")
            ),
        ),
    }

    // Fig. 3.6: ROC curves of every query traversal.
    match &run.metric_rows {
        None => b.skip(
            "3.6",
            "ROC curves",
            "the run has no metrics.parquet (the curves are stored there)",
        ),
        Some(rows) => {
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
            } else {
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
                b.add("3.6", "fig3_6_roc.png".to_owned(), title, caption, png)?;
            }
        }
    }

    // Fig. 3.7: the score matrix of every query traversal.
    for (q, t) in scores {
        let queries = query_list(t, q);
        let (nq, nl) = (queries.len(), t.locations.len());
        if nq == 0 || nl == 0 {
            b.skip(
                "3.7",
                &format!("score matrix of {q}"),
                "no queries or no locations",
            );
            continue;
        }
        if nq.saturating_mul(nl) > MAX_MATRIX_CELLS {
            b.skip(
                "3.7",
                &format!("score matrix of {q}"),
                format!(
                    "{nq} × {nl} cells is more than the {MAX_MATRIX_CELLS} a readable image holds"
                ),
            );
            continue;
        }
        let pos: BTreeMap<u32, usize> = queries.iter().enumerate().map(|(i, q)| (q.0, i)).collect();
        let mut m = vec![0.0f32; nq * nl];
        for r in t.rows.iter().filter(|r| r.query_traversal == *q) {
            if let Some(&i) = pos.get(&r.query)
                && let Some(x) = m.get_mut(i * nl + r.location as usize)
            {
                *x = r.score as f32;
            }
        }
        let truth = data::truth_of(run, q);
        let matches = truth.as_ref().ok().map(|tr| {
            queries
                .iter()
                .map(|&(id, _, _)| tr.matches(id))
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
                    tr.describe()
                ),
                Err(_) => {
                    "darker = higher (each query scaled to its best); true matches not marked"
                        .to_owned()
                }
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
                    tr.describe(),
                    r.recall_at_1,
                    fmt3(r.roc_auc)
                )
            }
            (Ok(tr), None) => {
                caption += &format!("; true matches ({}) outlined in red.", tr.describe())
            }
            (Err(e), _) => caption += &format!("; true matches not marked: {e}."),
        }
        b.add(
            "3.7",
            format!("fig3_7_matrix_{}.png", file_part(q)),
            &title,
            caption,
            png,
        )?;
    }
    Ok(())
}

/// Cells above which the score matrix is not drawn (a 5000 × 5000 map).
const MAX_MATRIX_CELLS: usize = 25_000_000;

/// Labels of a kidnap partition's locations or queries, as `larc kidnap` assigns them: the
/// label map's place for the traversal, else the traversal's name (or the span's label) for
/// whole-traversal groups, else the frame range.
fn kidnap_labels(
    catalog: &LocationCatalog,
    grouping: &str,
    map: &BTreeMap<String, String>,
) -> Vec<String> {
    catalog
        .spans()
        .iter()
        .map(|s| {
            if let Some(l) = map.get(&s.traversal) {
                l.clone()
            } else if grouping == "group" {
                s.label.clone().unwrap_or_else(|| s.traversal.clone())
            } else {
                format!("{}-{}", s.first_frame, s.last_frame)
            }
        })
        .collect()
}

/// The true locations of a kidnap partition's query groups: equal labels, as `larc kidnap`
/// assigns them ([`kidnap_labels`]), matched by the metrics' own rule.
fn kidnap_truth(
    queries: &LocationCatalog,
    locations: &LocationCatalog,
    grouping: &str,
    map: &BTreeMap<String, String>,
) -> anyhow::Result<Truth> {
    use larc_metrics::retrieval::{GroundTruth, QueryUniverse, true_matches};
    let truth = GroundTruth::Labels {
        queries: queries
            .spans()
            .iter()
            .zip(kidnap_labels(queries, grouping, map))
            .enumerate()
            .map(|(i, (s, l))| ((s.traversal.clone(), i as u32), l))
            .collect(),
        locations: kidnap_labels(locations, grouping, map)
            .into_iter()
            .map(Some)
            .collect(),
    };
    let matches = true_matches(locations, &QueryUniverse::Groups(queries.clone()), &truth)?;
    Ok(Truth::new("equal labels".to_owned(), matches))
}

fn kidnap_figures(run: &Run, start: Option<u32>, b: &mut Builder) -> anyhow::Result<()> {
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
    let dir = &k.dir;
    let kidnap = k.report.as_ref();
    let mut parts = Vec::new();
    for name in ["A", "B"] {
        let t = read_scores(&dir.join(format!("scores_{name}.parquet")))?;
        let Some(qcat) = t.queries.clone() else {
            bail!(
                "{}: kidnap scores without query groups (no larc.queries)",
                dir.join(format!("scores_{name}.parquet")).display()
            );
        };
        let grouping = t
            .provenance
            .params
            .get("location")
            .and_then(|v| v.as_str())
            .unwrap_or("group")
            .to_owned();
        let truth = kidnap_truth(&qcat, &t.locations, &grouping, &k.labels)?;
        let qtrav: Vec<String> = t.provenance.traversals.keys().cloned().collect();
        let hits: u64 = qtrav
            .iter()
            .map(|tr| data::rank1_hits(&t.rows, tr, &truth))
            .sum();
        let partition = kidnap.and_then(|r| r.partitions.iter().find(|p| p.partition == name));
        let check = match partition {
            Some(p) if p.correct == hits => Ok(truth),
            Some(p) => Err(format!(
                "labels rebuilt from the catalogues and the pipeline file give {hits} correct choices, kidnap/metrics.parquet says {}",
                p.correct
            )),
            None => Err(
                "kidnap/metrics.parquet has no partition of that name to check the labels against"
                    .to_owned(),
            ),
        };
        parts.push((name, t, qcat, check, partition.cloned()));
    }

    // Fig. 3.4 for partition A: the query group covering the start frame.
    if let Some((name, t, qcat, truth, _)) = parts.first() {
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
        let matches = truth.as_ref().ok().map(|tr| tr.matches(id));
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
                t.locations
                    .spans()
                    .first()
                    .map(|s| s.traversal.as_str())
                    .unwrap_or("")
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
        )?;
    }

    // Fig. 3.6: both partitions' ROC curves.
    let kmetrics = dir.join("metrics.parquet");
    if kmetrics.is_file() {
        let (_, rows) =
            tables::read_rows(&kmetrics, Table::Metrics, larc_schemas::metrics::from_batch)?;
        let curves: Vec<retrieval::RocCurve> = parts
            .iter()
            .filter_map(|(name, _, _, _, p)| {
                let points = Run::roc_curve(&rows, None, Some(name));
                (!points.is_empty()).then(|| retrieval::RocCurve {
                    name: format!("partition {name}"),
                    auc: p.as_ref().and_then(|p| p.roc_auc),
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
        } else {
            let title = "Fig. 3.6 — kidnapping ROC, both partitions";
            let png = retrieval::roc(
                title,
                "every (query group, location group) pair; chance in red",
                &curves,
            )?;
            let text: Vec<String> = parts
                .iter()
                .filter_map(|(_, _, _, _, p)| p.as_ref())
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
            )?;
        }
    } else {
        b.skip("3.6", "kidnapping ROC curves", "no kidnap/metrics.parquet");
    }

    // Fig. 3.7: each partition's score matrix.
    for (name, t, qcat, truth, p) in &parts {
        let (nq, nl) = (qcat.len(), t.locations.len());
        let mut m = vec![0.0f32; nq * nl];
        for r in &t.rows {
            if let Some(x) = m.get_mut(r.query as usize * nl + r.location as usize)
                && (r.query as usize) < nq
            {
                *x = r.score as f32;
            }
        }
        let matches = truth
            .as_ref()
            .ok()
            .map(|tr| (0..nq as u32).map(|i| tr.matches(i)).collect::<Vec<_>>());
        let grouping = grouping_of(t);
        let ql = kidnap_labels(qcat, &grouping, &k.labels);
        let ll = kidnap_labels(&t.locations, &grouping, &k.labels);
        let qlabel = |i: u32| ql.get(i as usize).cloned().unwrap_or_default();
        let llabel = |j: u32| ll.get(j as usize).cloned().unwrap_or_default();
        let title =
            format!("Fig. 3.7 — kidnapping, partition {name}: {nq} query groups × {nl} locations");
        let png = retrieval::score_matrix(&retrieval::ScoreMatrix {
            title: title.clone(),
            subtitle: "darker = higher (each query scaled to its best); red = true location"
                .to_owned(),
            queries: nq,
            locations: nl,
            scores: m,
            matches,
            x_desc: format!(
                "query group ({} frames)",
                qcat.spans()
                    .first()
                    .map(|s| s.traversal.as_str())
                    .unwrap_or("")
            ),
            y_desc: format!(
                "known location group ({} frames)",
                t.locations
                    .spans()
                    .first()
                    .map(|s| s.traversal.as_str())
                    .unwrap_or("")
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
        )?;
    }
    Ok(())
}

fn grouping_of(t: &ScoresTable) -> String {
    t.provenance
        .params
        .get("location")
        .and_then(|v| v.as_str())
        .unwrap_or("group")
        .to_owned()
}

const LARC_FIGURES: [(&str, &str); 6] = [
    ("4.3–4.5", "posterior histograms of one run"),
    ("4.6", "positional entropy of one run"),
    ("4.7", "entropy under three transition matrices"),
    ("4.8", "maxima maps"),
    ("4.9", "entropy box plots"),
    ("4.12", "misses per step"),
];

fn larc_figures(
    run: &Run,
    scores: &BTreeMap<String, ScoresTable>,
    query: Option<&str>,
    start: Option<u32>,
    b: &mut Builder,
) -> anyhow::Result<()> {
    let (Some(q), Some(start)) = (query, start) else {
        for (fig, what) in LARC_FIGURES {
            b.skip(fig, what, "the run has no posteriors (LA-RC did not run)");
        }
        return Ok(());
    };
    let Some(ppath) = run.posteriors.get(q) else {
        let why = if run.posteriors.is_empty() {
            "the run has no posteriors tables (LA-RC did not run)".to_owned()
        } else {
            format!("no posteriors of the query traversal {q}")
        };
        for (fig, what) in LARC_FIGURES {
            b.skip(fig, what, why.clone());
        }
        return Ok(());
    };
    let (pprov, prows) = tables::read_rows(ppath, Table::Posteriors, posteriors::from_batch)?;
    let (params, _) = larc_kernels::filter::filter_model(&pprov, &ppath.display().to_string())?;
    single_run_figures(run, scores.get(q), q, start, &params, &prows, b)?;
    maxima_figure(run, q, &params, &prows, b)?;
    step_figures(run, b)
}

#[allow(clippy::too_many_arguments)]
fn single_run_figures(
    run: &Run,
    t: Option<&ScoresTable>,
    q: &str,
    start: u32,
    params: &larc_hmm::Params,
    prows: &[PosteriorRow],
    b: &mut Builder,
) -> anyhow::Result<()> {
    let single = [LARC_FIGURES[0], LARC_FIGURES[1], LARC_FIGURES[2]];
    let Some(t) = t else {
        for (fig, what) in single {
            b.skip(
                fig,
                what,
                format!("no scores table of {q} to re-run the filter over"),
            );
        }
        return Ok(());
    };
    if t.queries.is_some() {
        for (fig, what) in single {
            b.skip(
                fig,
                what,
                format!("the scores of {q} are of query groups; the filter runs over frames"),
            );
        }
        return Ok(());
    }
    let seqs = larc_hmm::sequences(&t.rows, &t.locations, &t.provenance.traversals)
        .with_context(|| format!("{}: scores", q))?;
    let Some(seq) = seqs.iter().find(|s| s.traversal == q) else {
        for (fig, what) in single {
            b.skip(
                fig,
                what,
                format!("the scores table has no query traversal {q}"),
            );
        }
        return Ok(());
    };
    let steps = route::run_filter(seq, &t.locations, params, start, 10)?;
    if steps.is_empty() {
        for (fig, what) in single {
            b.skip(fig, what, format!("{q} has no frames from {start} on"));
        }
        return Ok(());
    }
    // The recomputation must agree with the table where the table has the same run.
    let table: BTreeMap<u32, &PosteriorRow> = prows
        .iter()
        .filter(|r| r.run == RunKind::Multistart && r.query_traversal == q && r.start == start)
        .map(|r| (r.step, r))
        .collect();
    let mut worst = 0.0f64;
    let mut compared = 0;
    for s in &steps {
        if let Some(r) = table.get(&s.step) {
            compared += 1;
            worst = worst.max((r.entropy - s.summary.entropy).abs());
            if r.argmax != s.summary.argmax {
                worst = f64::INFINITY;
            }
        }
    }
    if compared > 0 {
        if worst <= 1e-9 {
            b.notes.push(format!(
                "The filter re-run for Figs. 4.3–4.7 ({q} from frame {start}) reproduces the posteriors table's multistart run: {compared} steps, same argmax, entropy within {worst:.1e} bits."
            ));
        } else {
            b.notes.push(format!(
                "Warning: the filter re-run for Figs. 4.3–4.7 ({q} from frame {start}) differs from the posteriors table's multistart run (largest entropy difference {worst:.3e} bits or a different argmax): the table was not made with the parameters it records."
            ));
        }
    }
    let truth = data::truth_of(run, q).ok();
    let labels = Labels::of(&t.locations);
    let label = |j: u32| labels.label(j);
    let n = t.locations.len();
    let uniform = (n.max(1) as f64).log2();

    // Figs. 4.3–4.5: the first four steps and the images.
    let first = &steps[..steps.len().min(4)];
    let truth_steps = truth.as_ref().map(|tr| {
        first
            .iter()
            .map(|s| tr.matches(s.query))
            .collect::<Vec<_>>()
    });
    let mut pictures = Vec::new();
    let mut missing = Vec::new();
    if let Some(last) = first.last() {
        match run.frames.get(q) {
            Some(p) => match load_frame(p, q, last.query)? {
                Some(img) => pictures.push(route::Picture {
                    label: format!("query: {q} frame {} (step {})", last.query, last.step),
                    image: img,
                }),
                None => missing.push(format!(
                    "{q} frame {} is not in its frames table",
                    last.query
                )),
            },
            None => missing.push(format!("no frames table of {q}")),
        }
        if let Some(span) = t.locations.get(last.summary.argmax) {
            match run.frames.get(&span.traversal) {
                Some(p) => match load_frame(p, &span.traversal, span.first_frame)? {
                    Some(img) => pictures.push(route::Picture {
                        label: format!(
                            "match: {} frame {} (argmax after step {})",
                            span.traversal, span.first_frame, last.step
                        ),
                        image: img,
                    }),
                    None => missing.push(format!(
                        "{} frame {} is not in its frames table",
                        span.traversal, span.first_frame
                    )),
                },
                None => missing.push(format!("no frames table of {}", span.traversal)),
            }
        }
    }
    let title = format!("Figs. 4.3–4.5 — LA-RC convergence, {q} from frame {start}");
    let png = route::convergence(&route::Convergence {
        title: title.clone(),
        subtitle: format!(
            "P(L | O_t) over the {n} locations after steps 1–{} (eq. 4.1){}",
            first.len(),
            if truth.is_some() {
                "; true locations shaded red"
            } else {
                ""
            }
        ),
        steps: first,
        truth: truth_steps.clone(),
        x_desc: labels.desc("location"),
        x_label: &label,
        pictures,
    })?;
    let step_text: Vec<String> = first
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let ok = truth_steps
                .as_ref()
                .and_then(|ts| ts.get(i))
                .map(|m| {
                    if m.contains(&s.summary.argmax) {
                        " (true)"
                    } else {
                        " (wrong)"
                    }
                })
                .unwrap_or("");
            format!(
                "t = {}: argmax {}{ok}, p = {:.3}, H = {:.2} bits",
                s.step,
                label(s.summary.argmax),
                s.summary.probability,
                s.summary.entropy
            )
        })
        .collect();
    let caption = format!(
        "Thesis Figs. 4.3–4.5: the HMM belief P(L|O_t) (eq. 4.1; transition {:?}, observation {:?}) over the {n} locations after each of the first {} steps of the run that starts at {q} frame {start}, re-computed from the scores; right: the query image of the last step and the reference image of its argmax (winner-take-all). {}.{}",
        params.transition,
        params.observation,
        first.len(),
        step_text.join("; "),
        if missing.is_empty() {
            String::new()
        } else {
            format!(" Images not shown: {}.", missing.join("; "))
        }
    );
    b.add(
        "4.3–4.5",
        format!("fig4_3_convergence_{}.png", file_part(q)),
        &title,
        caption,
        png,
    )?;

    // Fig. 4.6: entropy of this run.
    let line = |name: &str,
                marker: route::Marker,
                f: &dyn Fn(&route::Step) -> f64,
                dashed: bool| route::EntropyLine {
        name: name.to_owned(),
        marker,
        points: steps.iter().map(|s| (s.step, f(s))).collect(),
        dashed,
    };
    let title = format!("Fig. 4.6 — positional entropy, {q} from frame {start}");
    let png = route::entropy_lines(
        &title,
        &format!(
            "H = −Σ p log2 p (eq. 4.2) over {n} locations, first {} steps",
            steps.len()
        ),
        &[
            line(
                "positional entropy H",
                route::Marker::Circle,
                &|s| s.summary.entropy,
                false,
            ),
            line(
                &format!("within {} frames of the peak", params.peak_window),
                route::Marker::Square,
                &|s| s.summary.peak_entropy,
                true,
            ),
        ],
        uniform,
        plotters::chart::SeriesLabelPosition::LowerRight,
    )?;
    let hs: Vec<String> = steps
        .iter()
        .map(|s| format!("{:.2}", s.summary.entropy))
        .collect();
    let caption = format!(
        "Thesis Fig. 4.6: positional entropy (bits) after each of the first {} steps of the run from {q} frame {start}: {} (uniform: {uniform:.2}); dashed: the part within the {}-frame peak window, {:.2} bits after the last step ({:.0} % of H).",
        steps.len(),
        hs.join(", "),
        params.peak_window,
        steps.last().map_or(0.0, |s| s.summary.peak_entropy),
        steps.last().map_or(0.0, |s| 100.0 * s.summary.peak_entropy
            / s.summary.entropy.max(1e-12))
    );
    b.add(
        "4.6",
        format!("fig4_6_entropy_{}.png", file_part(q)),
        &title,
        caption,
        png,
    )?;

    // Fig. 4.7: the thesis' three transition matrices.
    let variants: [(&str, [f64; 3], route::Marker); 3] = [
        (
            "25/50/25 (thesis)",
            [0.25, 0.5, 0.25],
            route::Marker::Triangle,
        ),
        ("50/25/25", [0.5, 0.25, 0.25], route::Marker::Circle),
        (
            "33/33/33",
            [1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0],
            route::Marker::Square,
        ),
    ];
    let mut lines = Vec::new();
    let mut text = Vec::new();
    for (name, band, marker) in variants {
        let p = larc_hmm::Params {
            transition: band.to_vec(),
            transition_start: 0,
            ..params.clone()
        };
        let s = route::run_filter(seq, &t.locations, &p, start, 10)?;
        text.push(format!(
            "{name}: {}",
            s.iter()
                .map(|s| format!("{:.2}", s.summary.entropy))
                .collect::<Vec<_>>()
                .join(", ")
        ));
        lines.push(route::EntropyLine {
            name: format!("T = {name} (stay / +1 / +2)"),
            marker,
            points: s.iter().map(|s| (s.step, s.summary.entropy)).collect(),
            dashed: false,
        });
    }
    let title =
        format!("Fig. 4.7 — entropy under three transition matrices, {q} from frame {start}");
    let png = route::entropy_lines(
        &title,
        "the run of Fig. 4.6 re-filtered with each transition band",
        &lines,
        uniform,
        plotters::chart::SeriesLabelPosition::LowerLeft,
    )?;
    let caption = format!(
        "Thesis Fig. 4.7: positional entropy (bits) per step of the same run filtered with the transition bands 25/50/25 (triangles), 50/25/25 (circles) and 33/33/33 (squares), all else as recorded: {}.",
        text.join("; ")
    );
    b.add(
        "4.7",
        format!("fig4_7_transitions_{}.png", file_part(q)),
        &title,
        caption,
        png,
    )?;
    Ok(())
}

fn maxima_figure(
    run: &Run,
    q: &str,
    params: &larc_hmm::Params,
    prows: &[PosteriorRow],
    b: &mut Builder,
) -> anyhow::Result<()> {
    let (fig, what) = LARC_FIGURES[3];
    let multi: Vec<&PosteriorRow> = prows
        .iter()
        .filter(|r| r.run == RunKind::Multistart && r.query_traversal == q)
        .collect();
    if multi.is_empty() {
        b.skip(
            fig,
            what,
            format!("the posteriors of {q} have no multistart runs"),
        );
        return Ok(());
    }
    let ppath = run.posteriors.get(q).cloned().unwrap_or_default();
    let (pprov, _, _) = tables::peek(&ppath)?;
    let catalog = match pprov.as_ref().and_then(|p| p.extra.get("locations")) {
        Some(text) => LocationCatalog::from_json(text, &ppath.display().to_string())?,
        None => bail!("{}: no larc.locations metadata", ppath.display()),
    };
    let starts = pprov
        .as_ref()
        .and_then(|p| p.traversals.get(q).copied())
        .unwrap_or_else(|| multi.iter().map(|r| r.start + 1).max().unwrap_or(1));
    let truth = data::truth_of(run, q).ok();
    let summary = run.metrics.larc.get(q).and_then(|r| {
        r.traversals
            .iter()
            .find(|s| s.query_traversal.as_deref() == Some(q))
            .or(Some(&r.all))
    });
    let last = params.steps.clamp(1, 10);
    let mut wanted: Vec<u32> = [1, 4, 10].into_iter().filter(|&s| s <= last).collect();
    if !wanted.contains(&last) {
        wanted.push(last);
    }
    let panels: Vec<route::MaximaPanel> = wanted
        .iter()
        .map(|&step| route::MaximaPanel {
            step,
            points: multi
                .iter()
                .filter(|r| r.step == step)
                .map(|r| (r.start, r.argmax))
                .collect(),
            truth: truth.as_ref().map(|tr| {
                (0..starts)
                    .filter(|s| s + step - 1 < starts)
                    .map(|s| {
                        let f = s + step - 1;
                        (s, tr.matches(f))
                    })
                    .collect()
            }),
            accuracy: summary
                .and_then(|s| s.per_step.iter().find(|p| p.step == step))
                .map(|p| p.accuracy),
        })
        .collect();
    let labels = Labels::of(&catalog);
    let title = format!("Fig. 4.8 — maxima of P(L | O_t), {q}, every start");
    let png = route::maxima(
        &title,
        &format!(
            "argmax location of each multistart run after steps {}{}",
            wanted
                .iter()
                .map(u32::to_string)
                .collect::<Vec<_>>()
                .join(", "),
            if truth.is_some() {
                "; true locations of the frame observed shaded red"
            } else {
                ""
            }
        ),
        &panels,
        starts,
        catalog.len() as u32,
        &labels.desc("argmax location"),
    )?;
    let acc: Vec<String> = panels
        .iter()
        .map(|p| match p.accuracy {
            Some(a) => format!(
                "t = {}: {:.1} % of {} runs correct",
                p.step,
                100.0 * a,
                p.points.len()
            ),
            None => format!("t = {}: {} runs", p.step, p.points.len()),
        })
        .collect();
    let caption = format!(
        "Thesis Fig. 4.8: the maximum of P(L|O_t) (black dots) for every starting frame of {q} (x) after steps {} of the multistart runs (y: the argmax location); dots on the shaded diagonal band are correct. {}.",
        wanted
            .iter()
            .map(u32::to_string)
            .collect::<Vec<_>>()
            .join(", "),
        acc.join("; ")
    );
    b.add(
        fig,
        format!("fig4_8_maxima_{}.png", file_part(q)),
        &title,
        caption,
        png,
    )
}

/// Figs. 4.9 and 4.12 from the per-step statistics of `metrics.json`, every query traversal.
fn step_figures(run: &Run, b: &mut Builder) -> anyhow::Result<()> {
    let summaries: Vec<(String, &larc_metrics::route::RouteSummary)> = run
        .metrics
        .larc
        .iter()
        .map(|(q, r)| {
            let s = r
                .traversals
                .iter()
                .find(|s| s.query_traversal.as_deref() == Some(q.as_str()))
                .unwrap_or(&r.all);
            (q.clone(), s)
        })
        .filter(|(_, s)| !s.per_step.is_empty())
        .collect();
    if summaries.is_empty() {
        let why = if run.has_metrics_json {
            "metrics.json has no LA-RC per-step statistics (larc.<query>.per_step)"
        } else {
            "the run has no metrics.json"
        };
        for (fig, what) in [LARC_FIGURES[4], LARC_FIGURES[5]] {
            b.skip(fig, what, why);
        }
        return Ok(());
    }
    let panels: Vec<(String, Vec<larc_metrics::route::StepStats>)> = summaries
        .iter()
        .map(|(q, s)| (q.clone(), s.per_step.clone()))
        .collect();
    let title = "Fig. 4.9 — positional entropy over all starts";
    let png = route::entropy_boxes(
        title,
        "per step: quartile box, median (red), whiskers at 1.5 IQR, outliers as circles",
        &panels,
    )?;
    let text: Vec<String> = summaries
        .iter()
        .map(|(q, s)| {
            let at = |k: u32| {
                s.per_step.iter().find(|p| p.step == k).map(|p| {
                    format!(
                        "t = {k}: mean {:.2} (sd {:.2})",
                        p.entropy.mean, p.entropy.std
                    )
                })
            };
            format!(
                "{q} ({} runs at t = 1): {}",
                s.per_step.first().map_or(0, |p| p.runs),
                [1, 4, 10]
                    .into_iter()
                    .filter_map(at)
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })
        .collect();
    let caption = format!(
        "Thesis Fig. 4.9: the positional entropy (bits) of the multistart runs from every query frame, per step, as box plots (box: 25th–75th percentile; red: median; whiskers: the furthest values within 1.5 IQR; circles: beyond). {}. The thesis: 10.66 (sd 0.05) after step 1 and 9.15 (sd 0.59) after step 4 for the computer lab route.",
        text.join("; ")
    );
    b.add(
        "4.9",
        "fig4_9_entropy_boxes.png".to_owned(),
        title,
        caption,
        png,
    )?;

    let lines: Vec<route::MissLines> = summaries
        .iter()
        .map(|(q, s)| route::MissLines {
            name: q.clone(),
            misses: s
                .per_step
                .iter()
                .map(|p| (p.step, p.miss_fraction))
                .collect(),
            wrong: s
                .per_step
                .iter()
                .map(|p| (p.step, 1.0 - p.accuracy))
                .collect(),
        })
        .collect();
    let title = "Fig. 4.12 — fraction of misses per step";
    let png = route::misses(
        title,
        "misses: argmax outside the query's own reference traversal; dashed: argmax not a true location",
        &lines,
    )?;
    let text: Vec<String> = summaries
        .iter()
        .map(|(q, s)| {
            format!(
                "{q}: misses {} ; wrong {}",
                s.per_step
                    .iter()
                    .map(|p| format!("{:.3}", p.miss_fraction))
                    .collect::<Vec<_>>()
                    .join(", "),
                s.per_step
                    .iter()
                    .map(|p| format!("{:.3}", 1.0 - p.accuracy))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })
        .collect();
    let single_ref = summaries
        .iter()
        .all(|(_, s)| s.per_step.iter().all(|p| p.misses == 0));
    let caption = format!(
        "Thesis Fig. 4.12: per step of the multistart runs, the fraction of misses — position estimates outside the query's own reference traversal (its setting) — and, dashed, of estimates that are not a true location. {}.{}",
        text.join("; "),
        if single_ref {
            " No estimate left its setting (with a single reference traversal none can), so the misses are 0 and the dashed line carries the information."
        } else {
            ""
        }
    );
    b.add("4.12", "fig4_12_misses.png".to_owned(), title, caption, png)
}

/// Decodes one frame of a frames table (read in small batches; only that frame is decoded).
fn load_frame(path: &Path, traversal: &str, frame: u32) -> anyhow::Result<Option<image::RgbImage>> {
    let mut reader = tables::TableReader::open_with_batch_size(path, Table::Frames, 16)?;
    let origin = reader.origin();
    for batch in reader.by_ref() {
        for f in frames::from_batch(&batch?, &origin)? {
            if f.traversal == traversal && f.frame_index == frame {
                let rgb = larc_schemas::pixels::decode_rgb(f.format, f.width, f.height, &f.data)
                    .with_context(|| format!("{origin}: {traversal} frame {frame}"))?;
                return Ok(image::RgbImage::from_raw(rgb.width, rgb.height, rgb.pixels));
            }
        }
    }
    Ok(None)
}

/// A traversal name as part of a file name.
fn file_part(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Figures of an earlier report that this one did not draw (their inputs are gone).
fn remove_stale_figures(dir: &Path, figures: &[Figure]) -> anyhow::Result<()> {
    for entry in
        std::fs::read_dir(dir).with_context(|| format!("{}: cannot list", dir.display()))?
    {
        let path = entry?.path();
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if name.starts_with("fig")
            && name.ends_with(".png")
            && !figures.iter().any(|f| f.file == name)
        {
            std::fs::remove_file(&path)
                .with_context(|| format!("{}: cannot remove a stale figure", path.display()))?;
        }
    }
    Ok(())
}

/// Three decimals, or a dash for an undefined value.
fn fmt3(v: Option<f64>) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.3}"),
        _ => "–".to_owned(),
    }
}
