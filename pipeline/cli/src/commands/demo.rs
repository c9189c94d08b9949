//! `larc demo`: the thesis experiments on data larc makes itself (or on a real dataset).

use std::path::PathBuf;

use larc_io::progress::Progress;

/// `larc demo [--out DIR] [--size small|full] [--data DIR] [--json]`
#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// Where the data, pipeline files, run folders and reports go.
    #[arg(long, default_value = "larc-demo")]
    pub out: PathBuf,
    /// `full`: the thesis' sizes (8 rooms × 4 panoramas of 69 images, routes of a few hundred
    /// frames); `small`: a quick version.
    #[arg(long, default_value = "full")]
    pub size: larc_datasets::Size,
    /// Seed of the synthetic world.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Run on a real dataset instead (frame-aligned traversal folders such as Gardens Point or
    /// Nordland, a folder of place sub-folders, RTAB-Map's sequence with its ground truth).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Print the table as one JSON object.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: DemoArgs, progress: &Progress) -> anyhow::Result<()> {
    let req = larc_runner::demo::DemoRequest {
        out: a.out,
        size: a.size,
        seed: a.seed,
        data: a.data,
    };
    let mut report = larc_runner::demo::demo(&req, progress)?;
    // Each run's figures; a failed report is a note, not an error (the numbers are already in
    // the run folders).
    for run in &report.runs {
        match larc_report::report(run, &larc_report::ReportOptions::default()) {
            Ok(r) => report.reports.push(r.index_html),
            Err(e) => {
                let e = anyhow::Error::from(e);
                progress.note(&format!("demo: no report for {}: {e:#}", run.display()));
            }
        }
    }
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        out!("{}", larc_runner::demo::render(&report));
    }
    Ok(())
}
