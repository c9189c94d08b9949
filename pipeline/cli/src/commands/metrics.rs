//! `larc metrics`: metrics of scores (LA-R) or posteriors (LA-RC) against ground truth given on
//! the command line (frame-aligned, a match matrix, a CSV of matches, or labels).

use std::path::PathBuf;

use anyhow::Context;

/// Metrics of scores (LA-R) or posteriors (LA-RC) against ground truth.
#[derive(clap::Args, Debug)]
pub struct MetricsArgs {
    /// A scores table (LA-R metrics).
    #[arg(long)]
    pub scores: Option<PathBuf>,
    /// A posteriors table (LA-RC metrics; with --scores also the single-image LA-R Recall@1).
    #[arg(long)]
    pub posteriors: Option<PathBuf>,
    /// Frame-aligned ground truth: query frame i matches reference frames i±K.
    #[arg(long)]
    pub tolerance: Option<u32>,
    /// Which reference traversal a query traversal follows (QUERY=REFERENCE), repeatable.
    #[arg(long = "setting", value_parser = larc_kernels::metrics::parse_setting)]
    pub settings: Vec<(String, String)>,
    /// Ground truth from a match matrix image (RTAB-Map samples_GT.bmp: row query, column reference).
    #[arg(long)]
    pub matches_bmp: Option<PathBuf>,
    /// Ground truth from a CSV: query_traversal,query,reference_traversal,reference_frame.
    #[arg(long)]
    pub matches_csv: Option<PathBuf>,
    /// Ground truth from labels: a query group matches locations with its label.
    #[arg(long)]
    pub labels: bool,
    /// Also write the metrics table.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: MetricsArgs) -> anyhow::Result<()> {
    use larc_kernels::metrics::TruthSpec;
    let mut rows = Vec::new();
    let mut json = serde_json::Map::new();
    if let Some(p) = &a.posteriors {
        let tolerance = a
            .tolerance
            .context("route metrics need --tolerance K (frame-aligned ground truth)")?;
        let spec = TruthSpec::FrameAligned {
            tolerance,
            settings: a.settings.clone(),
        };
        let truth = larc_kernels::metrics::resolve_truth(p, &spec)?;
        let (report, r) = larc_kernels::metrics::route_metrics(p, a.scores.as_deref(), &truth)?;
        rows.extend(r);
        if let serde_json::Value::Object(m) = serde_json::to_value(&report)? {
            json.extend(m);
        }
    } else if let Some(s) = &a.scores {
        let spec = match (a.tolerance, &a.matches_bmp, &a.matches_csv, a.labels) {
            (Some(t), None, None, false) => TruthSpec::FrameAligned {
                tolerance: t,
                settings: a.settings.clone(),
            },
            (None, Some(b), None, false) => TruthSpec::MatchBmp(b.clone()),
            (None, None, Some(c), false) => TruthSpec::MatchCsv(c.clone()),
            (None, None, None, true) => TruthSpec::Labels,
            _ => anyhow::bail!(
                "give exactly one ground truth: --tolerance K, --matches-bmp FILE, --matches-csv FILE or --labels"
            ),
        };
        let truth = larc_kernels::metrics::resolve_truth(s, &spec)?;
        let (report, r) = larc_kernels::metrics::retrieval_metrics(s, &truth, &Default::default())?;
        rows.extend(r);
        if let serde_json::Value::Object(m) = serde_json::to_value(&report)? {
            json.extend(m);
        }
    } else {
        anyhow::bail!(
            "give --scores SCORES.parquet (LA-R) or --posteriors POSTERIORS.parquet (LA-RC)"
        );
    }
    if let Some(out) = &a.out {
        let inputs: Vec<&std::path::Path> =
            [&a.scores, &a.posteriors, &a.matches_bmp, &a.matches_csv]
                .into_iter()
                .flatten()
                .map(PathBuf::as_path)
                .collect();
        larc_io::tables::refuse_overwriting_input(out, &inputs)?;
        let prov = larc_schemas::Provenance::new(
            larc_schemas::Table::Metrics,
            "metrics",
            serde_json::Value::Object(json.clone()),
        );
        larc_io::tables::write_table(out, &prov, &[larc_schemas::metrics::to_batch(&rows)?])?;
    }
    if a.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&serde_json::Value::Object(json))?
        );
    } else {
        print_rows(&rows);
        super::run::print_warnings(&json.get("warnings").cloned().unwrap_or_default());
    }
    Ok(())
}

/// The summary rows (no curve points), one line each with what they are of.
fn print_rows(rows: &[larc_schemas::metrics::MetricRow]) {
    for r in rows.iter().filter(|r| r.x.is_none()) {
        let mut ctx = Vec::new();
        if let Some(g) = &r.group {
            ctx.push(format!("group {g}"));
        }
        if let Some(q) = &r.query_traversal {
            ctx.push(format!("queries {q}"));
        }
        if let Some(rf) = &r.reference {
            ctx.push(format!("reference {rf}"));
        }
        if let Some(t) = r.tolerance {
            ctx.push(format!("±{t} frames"));
        }
        if let Some(k) = r.k {
            ctx.push(format!("K={k}"));
        }
        if let Some(s) = r.step {
            ctx.push(format!("step {s}"));
        }
        if let (Some(n), Some(d)) = (r.numerator, r.denominator) {
            ctx.push(format!("{n}/{d}"));
        } else if let Some(d) = r.denominator {
            ctx.push(format!("of {d}"));
        }
        outln!("{:<28} {:>10.4}   {}", r.metric, r.value, ctx.join(", "));
    }
}
