//! The one-page summary, as Markdown and as HTML: the headline numbers, then every figure with
//! its caption, then what was skipped and why.

use crate::data::{Run, RunMetrics};
use crate::{Report, fmt3};

/// A table of the summary.
struct Grid {
    title: String,
    header: Vec<String>,
    rows: Vec<Vec<String>>,
    note: String,
}

/// The page's content, rendered twice.
pub(crate) struct Page {
    heading: String,
    facts: Vec<String>,
    grids: Vec<Grid>,
    report: Report,
}

impl Page {
    pub fn new(run: &Run, report: &Report) -> Page {
        let mut facts = vec![
            format!("Run folder: `{}`", run.root.display()),
            format!(
                "larc {} · {} artifacts in the manifest",
                if run.manifest.larc_version.is_empty() {
                    "?"
                } else {
                    &run.manifest.larc_version
                },
                run.manifest.artifacts.len()
            ),
            format!(
                "Profile: `{}` (the evidence every number on this page was localised with)",
                run.profile
            ),
        ];
        if let (Some(q), Some(s)) = (&report.query, report.start) {
            facts.push(format!(
                "Single-query and single-run figures: query traversal `{q}`, start frame {s} (`--query`, `--start`)"
            ));
        }
        if !run.has_metrics_json {
            facts.push("The run has no metrics.json: the summary tables are empty.".to_owned());
        }
        Page {
            heading: "larc report".to_owned(),
            facts,
            grids: grids(run),
            report: report.clone(),
        }
    }

    pub fn markdown(&self) -> String {
        let mut s = format!("# {}\n\n", self.heading);
        for f in &self.facts {
            s += &format!("- {f}\n");
        }
        s += "\n## Summary\n\n";
        if self.grids.is_empty() {
            s += "No metrics to summarise.\n\n";
        }
        for g in &self.grids {
            s += &format!("### {}\n\n", g.title);
            s += &format!("| {} |\n", g.header.join(" | "));
            s += &format!("|{}\n", "---|".repeat(g.header.len()));
            for r in &g.rows {
                s += &format!("| {} |\n", r.join(" | "));
            }
            s += &format!("\n{}\n\n", g.note);
        }
        s += "## Figures\n\n";
        for f in &self.report.figures {
            s += &format!(
                "### {}\n\n![{}]({})\n\n{}\n\n",
                f.title, f.title, f.file, f.caption
            );
        }
        if !self.report.notes.is_empty() {
            s += "## Checks\n\n";
            for n in &self.report.notes {
                s += &format!("- {n}\n");
            }
            s += "\n";
        }
        s += "## Skipped figures\n\n";
        if self.report.skipped.is_empty() {
            s += "None: every figure was drawn.\n";
        }
        for k in &self.report.skipped {
            s += &format!("- Fig. {} ({}): {}\n", k.thesis, k.what, k.reason);
        }
        s
    }

    pub fn html(&self) -> String {
        let mut s = String::from(
            "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>larc report</title>\n<style>\nbody{font-family:sans-serif;max-width:1500px;margin:2em auto;padding:0 1em;color:#111}\ntable{border-collapse:collapse;margin:0.5em 0}\nth,td{border:1px solid #bbb;padding:0.25em 0.6em;text-align:right}\nth:first-child,td:first-child{text-align:left}\nth{background:#eee}\nfigure{margin:2em 0}\nfigure img{max-width:100%;border:1px solid #ddd}\nfigcaption{max-width:1100px;margin-top:0.4em}\n.note{color:#444;font-size:90%}\ncode{background:#f3f3f3;padding:0 0.2em}\n</style>\n</head>\n<body>\n",
        );
        s += &format!("<h1>{}</h1>\n<ul>\n", esc(&self.heading));
        for f in &self.facts {
            s += &format!("<li>{}</li>\n", code_spans(&esc(f)));
        }
        s += "</ul>\n<h2>Summary</h2>\n";
        if self.grids.is_empty() {
            s += "<p>No metrics to summarise.</p>\n";
        }
        for g in &self.grids {
            s += &format!("<h3>{}</h3>\n<table>\n<tr>", esc(&g.title));
            for h in &g.header {
                s += &format!("<th>{}</th>", esc(h));
            }
            s += "</tr>\n";
            for r in &g.rows {
                s += "<tr>";
                for c in r {
                    s += &format!("<td>{}</td>", esc(c));
                }
                s += "</tr>\n";
            }
            s += &format!("</table>\n<p class=\"note\">{}</p>\n", esc(&g.note));
        }
        s += "<h2>Figures</h2>\n";
        for f in &self.report.figures {
            s += &format!(
                "<figure id=\"{}\">\n<img src=\"{}\" width=\"{}\" height=\"{}\" alt=\"{}\">\n<figcaption><b>{}.</b> {}</figcaption>\n</figure>\n",
                esc(f.file.trim_end_matches(".png")),
                esc(&f.file),
                f.width,
                f.height,
                esc(&f.title),
                esc(&f.title),
                esc(&f.caption)
            );
        }
        if !self.report.notes.is_empty() {
            s += "<h2>Checks</h2>\n<ul>\n";
            for n in &self.report.notes {
                s += &format!("<li>{}</li>\n", esc(n));
            }
            s += "</ul>\n";
        }
        s += "<h2>Skipped figures</h2>\n";
        if self.report.skipped.is_empty() {
            s += "<p>None: every figure was drawn.</p>\n";
        } else {
            s += "<ul>\n";
            for k in &self.report.skipped {
                s += &format!(
                    "<li>Fig. {} ({}): {}</li>\n",
                    esc(&k.thesis),
                    esc(&k.what),
                    esc(&k.reason)
                );
            }
            s += "</ul>\n";
        }
        s += "</body>\n</html>\n";
        s
    }
}

/// The summary tables: LA-R, LA-RC and kidnapping, each only when its metrics exist.
/// The HMM model of a query traversal's posteriors, in a few words: the move band as given, or
/// learned with its log-likelihood before and after.
fn model_cell(model: Option<&serde_json::Value>) -> String {
    let Some(m) = model else {
        return "–".to_owned();
    };
    let start = m["transition_start"].as_i64().unwrap_or(0);
    let band: Vec<String> = m["transition"]
        .as_array()
        .into_iter()
        .flatten()
        .enumerate()
        .filter_map(|(b, w)| w.as_f64().map(|w| (start + b as i64, w)))
        .filter(|&(_, w)| w >= 0.005)
        .map(|(mv, w)| format!("{mv:+} {w:.2}"))
        .collect();
    match m["model"].as_str() {
        Some("learned") => format!(
            "learned: {}; jump {:.3}; ℓ {:.1} → {:.1}",
            band.join(", "),
            m["jump"].as_f64().unwrap_or(0.0),
            m["initial_log_likelihood"].as_f64().unwrap_or(f64::NAN),
            m["log_likelihood"].as_f64().unwrap_or(f64::NAN)
        ),
        _ => format!("given: {}", band.join(", ")),
    }
}

/// The summary tables: LA-R, LA-RC and kidnapping, each where the run has its metrics.
fn grids(run: &Run) -> Vec<Grid> {
    [
        lar_grid(&run.metrics),
        larc_grid(&run.metrics),
        kidnap_grid(run),
    ]
    .into_iter()
    .flatten()
    .collect()
}

/// The LA-R summary table, one row per query traversal.
fn lar_grid(m: &RunMetrics) -> Option<Grid> {
    if m.lar.is_empty() {
        return None;
    }
    Some(Grid {
        title: "LA-R (single images, thesis chapter 3)".to_owned(),
        header: [
            "query traversal",
            "reference",
            "queries",
            "locations",
            "tolerance",
            "Recall@1",
            "Recall@5",
            "ROC AUC",
            "PR AUC",
        ]
        .map(str::to_owned)
        .to_vec(),
        rows: m
            .lar
            .iter()
            .map(|(q, r)| {
                vec![
                    q.clone(),
                    r.reference_traversals.join(", "),
                    r.queries.to_string(),
                    r.locations.to_string(),
                    r.tolerance.map_or("–".to_owned(), |t| format!("±{t}")),
                    fmt3(Some(r.recall_at_1)),
                    fmt3(Some(r.recall_at_5)),
                    fmt3(r.roc_auc),
                    fmt3(r.pr_auc),
                ]
            })
            .collect(),
        note: "Recall@K: queries whose best true match ranks ≤ K, over all queries (queries without a true match count as misses). ROC AUC over all (query, location) pairs; PR AUC: average precision of each query's rank-1 answer.".to_owned(),
    })
}

/// The LA-RC summary table, one row per query traversal.
fn larc_grid(m: &RunMetrics) -> Option<Grid> {
    if m.larc.is_empty() {
        return None;
    }
    let mut rows = Vec::new();
    for (q, r) in &m.larc {
        let s = r
            .traversals
            .iter()
            .find(|s| s.query_traversal.as_deref() == Some(q.as_str()))
            .unwrap_or(&r.all);
        let at = |k: u32, f: &dyn Fn(&larc_metrics::route::StepStats) -> f64| {
            fmt3(s.per_step.iter().find(|p| p.step == k).map(f))
        };
        rows.push(vec![
            q.clone(),
            s.reference.clone().unwrap_or_else(|| "–".to_owned()),
            s.queries.to_string(),
            fmt3(s.lar_recall_at_1),
            fmt3(s.recall_at_1),
            at(1, &|p| p.accuracy),
            at(4, &|p| p.accuracy),
            at(10, &|p| p.accuracy),
            at(1, &|p| p.entropy.mean),
            at(4, &|p| p.entropy.mean),
            at(10, &|p| p.entropy.mean),
            model_cell(m.models.get(q)),
        ]);
    }
    Some(Grid {
        title: "LA-RC (filtered along the route, thesis chapter 4)".to_owned(),
        header: [
            "query traversal",
            "reference",
            "frames",
            "LA-R Recall@1",
            "LA-RC Recall@1",
            "accuracy t=1",
            "accuracy t=4",
            "accuracy t=10",
            "mean H t=1",
            "mean H t=4",
            "mean H t=10",
            "HMM",
        ]
        .map(str::to_owned)
        .to_vec(),
        rows,
        note: "LA-RC Recall@1: the argmax of the filter run over the whole traversal from its first frame, against the single best score per frame (LA-R). Accuracy t=k: multistart runs from every frame whose argmax after k steps is a true location; mean H: their mean positional entropy in bits (eq. 4.2). HMM: the model filtered with — the move band (probability per move of locations per frame) as given in [hmm], or learned by Baum–Welch from the query frames without ground truth ([hmm.learn]), with its log-likelihood ℓ before and after.".to_owned(),
    })
}

/// The kidnapping summary table, one row per partition and one for both.
fn kidnap_grid(run: &Run) -> Option<Grid> {
    let k = run.kidnap.as_ref()?;
    let report = k.report.as_ref()?;
    let mut rows: Vec<Vec<String>> = report
        .partitions
        .iter()
        .map(|p| {
            vec![
                p.partition.clone(),
                format!("{}/{}", p.correct, p.queries),
                fmt3(Some(p.accuracy)),
                format!("{:.1}", p.chance_correct),
                fmt3(p.roc_auc),
            ]
        })
        .collect();
    rows.push(vec![
        "both".to_owned(),
        format!("{}/{}", report.correct, report.queries),
        fmt3(Some(report.accuracy)),
        format!("{:.1}", report.chance_correct),
        "–".to_owned(),
    ]);
    Some(Grid {
        title: format!(
            "Kidnapping (forced choice, thesis §3.2), locations {}, norm {}",
            k.location, k.norm
        ),
        header: ["partition", "correct", "accuracy", "expected at random", "ROC AUC"]
            .map(str::to_owned)
            .to_vec(),
        rows,
        note: "Each partition indexes one set of locations and queries with the other. The thesis: 19 of 32 correct over both partitions (4 expected at random), AUC 74.8 % and 77.8 %.".to_owned(),
    })
}

/// HTML escaping of text.
fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out += "&amp;",
            '<' => out += "&lt;",
            '>' => out += "&gt;",
            '"' => out += "&quot;",
            '\'' => out += "&#39;",
            c => out.push(c),
        }
    }
    out
}

/// `text` in backticks becomes `<code>` (already escaped text in, HTML out).
fn code_spans(s: &str) -> String {
    let mut out = String::new();
    for (i, part) in s.split('`').enumerate() {
        if i % 2 == 1 {
            out += &format!("<code>{part}</code>");
        } else {
            out += part;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escaping_and_code_spans() {
        assert_eq!(esc("a<b & \"c\""), "a&lt;b &amp; &quot;c&quot;");
        assert_eq!(
            code_spans("run `x` and `y`"),
            "run <code>x</code> and <code>y</code>"
        );
    }
}
