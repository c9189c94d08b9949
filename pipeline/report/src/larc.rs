//! The LA-RC figures of thesis chapter 4: one run of the filter re-run from the scores (the
//! posterior over its first steps with the query and matched images, Figs. 4.3–4.5; its
//! positional entropy, 4.6, and under the thesis' three transition matrices, 4.7), the maxima
//! maps of the posteriors table (4.8) and the per-step statistics of `metrics.json` (4.9, 4.12).

use std::collections::BTreeMap;
use std::path::Path;

use larc_hmm::QuerySequence;
use larc_schemas::location_index::LocationCatalog;
use larc_schemas::posteriors::{PosteriorRow, RunKind};
use larc_schemas::{Table, frames, posteriors};

use larc_io::tables;
use larc_kernels::score::ScoresTable;

use crate::data::{self, Run, Truth};
use crate::{Builder, Error, Labels, Result, file_part, route};

const LARC_FIGURES: [(&str, &str); 6] = [
    ("4.3–4.5", "posterior histograms of one run"),
    ("4.6", "positional entropy of one run"),
    ("4.7", "entropy under three transition matrices"),
    ("4.8", "maxima maps"),
    ("4.9", "entropy box plots"),
    ("4.12", "misses per step"),
];

/// Figs. 4.3–4.12 of query traversal `query` from `start`, or why they were skipped.
pub(crate) fn figures(
    run: &Run,
    scores: &BTreeMap<String, ScoresTable>,
    query: Option<&str>,
    start: Option<u32>,
    b: &mut Builder,
) -> Result<()> {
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
    let params = larc_kernels::filter::filter_model(&pprov, &ppath.display().to_string())?.params;
    single_run_figures(run, scores.get(q), q, start, &params, &prows, b)?;
    maxima_figure(run, q, &params, &prows, b)?;
    step_figures(run, b)
}

/// The run of Figs. 4.3–4.7: the filter re-run over query traversal `q`'s scores from `start`.
struct SingleRun<'a> {
    run: &'a Run,
    scores: &'a ScoresTable,
    seq: &'a QuerySequence,
    q: &'a str,
    start: u32,
    params: &'a larc_hmm::Params,
    steps: Vec<route::Step>,
    /// The true locations of the query frames, when the run has them.
    truth: Option<Truth>,
    labels: Labels,
}

impl SingleRun<'_> {
    /// Locations of the map.
    fn locations(&self) -> usize {
        self.scores.locations.len()
    }

    /// The entropy of the uniform belief over the map's locations (bits).
    fn uniform_entropy(&self) -> f64 {
        (self.locations().max(1) as f64).log2()
    }
}

/// Figs. 4.3–4.7 from the filter re-run over the scores, or why they were skipped.
#[allow(clippy::too_many_arguments)]
fn single_run_figures(
    run: &Run,
    t: Option<&ScoresTable>,
    q: &str,
    start: u32,
    params: &larc_hmm::Params,
    prows: &[PosteriorRow],
    b: &mut Builder,
) -> Result<()> {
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
    let seqs =
        larc_hmm::sequences(&t.rows, &t.locations, &t.provenance.traversals).map_err(|source| {
            Error::Sequences {
                query: q.to_owned(),
                source,
            }
        })?;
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
    check_against_table(prows, q, start, &steps, b);
    let single_run = SingleRun {
        run,
        scores: t,
        seq,
        q,
        start,
        params,
        steps,
        truth: data::truth_of(run, q).ok(),
        labels: Labels::of(&t.locations),
    };
    convergence_figure(&single_run, b)?;
    entropy_figure(&single_run, b)?;
    transitions_figure(&single_run, b)
}

/// Notes whether the re-run agrees with the posteriors table where the table has the same run.
fn check_against_table(
    prows: &[PosteriorRow],
    q: &str,
    start: u32,
    steps: &[route::Step],
    b: &mut Builder,
) {
    let table: BTreeMap<u32, &PosteriorRow> = prows
        .iter()
        .filter(|r| r.run == RunKind::Multistart && r.query_traversal == q && r.start == start)
        .map(|r| (r.step, r))
        .collect();
    let mut worst = 0.0f64;
    let mut compared = 0;
    for s in steps {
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
}

/// Figs. 4.3–4.5: the posterior after each of the first four steps, and the images.
fn convergence_figure(sr: &SingleRun<'_>, b: &mut Builder) -> Result<()> {
    let SingleRun {
        run,
        scores: t,
        q,
        start,
        params,
        steps,
        truth,
        labels,
        ..
    } = sr;
    let label = |j: u32| labels.label(j);
    let n = sr.locations();
    let first = &steps[..steps.len().min(4)];
    let truth_steps = truth.as_ref().map(|tr| {
        first
            .iter()
            .map(|s| tr.of_id(s.query).to_vec())
            .collect::<Vec<_>>()
    });
    let (pictures, missing) = match first.last() {
        Some(last) => convergence_pictures(run, t, q, last)?,
        None => (Vec::new(), Vec::new()),
    };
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
    )
}

/// The query image of step `last` and the reference image of its argmax, and why any of them
/// is not shown.
fn convergence_pictures(
    run: &Run,
    t: &ScoresTable,
    q: &str,
    last: &route::Step,
) -> Result<(Vec<route::Picture>, Vec<String>)> {
    let mut pictures = Vec::new();
    let mut missing = Vec::new();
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
    Ok((pictures, missing))
}

/// Fig. 4.6: the positional entropy of the run, and its part within the peak window.
fn entropy_figure(sr: &SingleRun<'_>, b: &mut Builder) -> Result<()> {
    let SingleRun {
        q,
        start,
        params,
        steps,
        ..
    } = sr;
    let n = sr.locations();
    let uniform = sr.uniform_entropy();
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
    )
}

/// Fig. 4.7: the run re-filtered with each of the thesis' three transition matrices.
fn transitions_figure(sr: &SingleRun<'_>, b: &mut Builder) -> Result<()> {
    let SingleRun {
        scores: t,
        seq,
        q,
        start,
        params,
        ..
    } = sr;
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
            ..(*params).clone()
        };
        let s = route::run_filter(seq, &t.locations, &p, *start, 10)?;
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
        sr.uniform_entropy(),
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
    )
}
/// Fig. 4.8: the argmax of every multistart run of `q` after a few steps, against its start.
fn maxima_figure(
    run: &Run,
    q: &str,
    params: &larc_hmm::Params,
    prows: &[PosteriorRow],
    b: &mut Builder,
) -> Result<()> {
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
        None => return Err(Error::NoLocations { path: ppath }),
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
                        (s, tr.of_id(f).to_vec())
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
fn step_figures(run: &Run, b: &mut Builder) -> Result<()> {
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
    entropy_boxes_figure(&summaries, b)?;
    misses_figure(&summaries, b)
}

/// Fig. 4.9: the positional entropy of the multistart runs per step, as box plots.
fn entropy_boxes_figure(
    summaries: &[(String, &larc_metrics::route::RouteSummary)],
    b: &mut Builder,
) -> Result<()> {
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
    )
}

/// Fig. 4.12: the fraction of misses and of wrong estimates per step.
fn misses_figure(
    summaries: &[(String, &larc_metrics::route::RouteSummary)],
    b: &mut Builder,
) -> Result<()> {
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
fn load_frame(path: &Path, traversal: &str, frame: u32) -> Result<Option<image::RgbImage>> {
    let mut reader = tables::TableReader::open_with_batch_size(path, Table::Frames, 16)?;
    let origin = reader.origin();
    for batch in reader.by_ref() {
        for f in frames::from_batch(&batch?, &origin)? {
            if f.traversal == traversal && f.frame_index == frame {
                let rgb = larc_schemas::pixels::decode_rgb(f.format, f.width, f.height, &f.data)
                    .map_err(|source| Error::Frame {
                        origin: origin.clone(),
                        traversal: traversal.to_owned(),
                        frame,
                        source: Box::new(source),
                    })?;
                return Ok(image::RgbImage::from_raw(rgb.width, rgb.height, rgb.pixels));
            }
        }
    }
    Ok(None)
}
