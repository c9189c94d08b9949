//! `larc report RUN_DIR`: the thesis' figures and a summary page from a run folder.

use std::path::PathBuf;

use larc_io::progress::Verbosity;

/// Arguments of `larc report`.
#[derive(clap::Args, Debug)]
pub struct ReportArgs {
    /// The run folder (`larc run --out RUN_DIR`); the report goes to RUN_DIR/report/.
    pub run: PathBuf,
    /// Query traversal of the single-query and single-run figures (Figs. 3.4, 4.3–4.8);
    /// default: the first with posteriors, else the first with scores.
    #[arg(long)]
    pub query: Option<String>,
    /// Query frame the single run starts at (and the query of Fig. 3.4); default: the middle
    /// of the traversal, early enough for ten steps.
    #[arg(long)]
    pub start: Option<u32>,
}

/// Writes the report, says what was skipped, and prints the path of `index.html`.
pub fn run(a: ReportArgs, verbosity: Verbosity) -> anyhow::Result<()> {
    let opts = larc_report::ReportOptions {
        query: a.query,
        start: a.start,
    };
    let report = larc_report::report(&a.run, &opts)?;
    if verbosity != Verbosity::Quiet {
        for s in &report.skipped {
            eprintln!("skipped Fig. {} ({}): {}", s.thesis, s.what, s.reason);
        }
        if verbosity == Verbosity::Verbose {
            for f in &report.figures {
                eprintln!("Fig. {}: {}", f.thesis, report.dir.join(&f.file).display());
            }
            for n in &report.notes {
                eprintln!("{n}");
            }
        }
        eprintln!(
            "wrote {} figures, {} and {}",
            report.figures.len(),
            report.markdown.display(),
            report.index_html.display()
        );
    }
    outln!("{}", report.index_html.display());
    Ok(())
}
