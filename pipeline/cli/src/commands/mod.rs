//! The `larc` command line: the global options and one module per subcommand, each with its
//! clap arguments and its handler (`run`), which calls the kernels, the runner, the report or
//! the Zenoh layer; nothing here computes.

use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use larc_io::progress::{Progress, Verbosity};

/// Prints to stdout like `println!`, but a closed pipe (`larc … | head`) ends the program
/// quietly instead of panicking.
macro_rules! outln {
    ($($t:tt)*) => { crate::commands::write_out(&format!("{}\n", format_args!($($t)*))) };
}

/// Like `print!` with the same handling of closed pipes.
macro_rules! out {
    ($($t:tt)*) => { crate::commands::write_out(&format!("{}", format_args!($($t)*))) };
}

/// Writes to stdout; exits with success when the reader went away.
pub fn write_out(text: &str) {
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    if let Err(e) = stdout
        .write_all(text.as_bytes())
        .and_then(|_| stdout.flush())
        && e.kind() == std::io::ErrorKind::BrokenPipe
    {
        std::process::exit(0);
    }
}

mod bench;
mod decode;
mod demo;
mod filter;
mod histograms;
mod index;
mod inspect;
mod keypoints;
mod kidnap;
mod metrics;
mod report;
mod run;
mod score;
mod vocabulary;
mod zenoh;

/// larc tells a mobile robot where it is from its camera alone: build a map of a route from
/// one traversal, localise later traversals against it.
#[derive(Parser, Debug)]
#[command(name = "larc", version, about, long_about = None, propagate_version = true)]
struct Cli {
    /// Print nothing but results and errors.
    #[arg(long, short, global = true)]
    quiet: bool,
    /// Say more about what is happening.
    #[arg(long, short, global = true)]
    verbose: bool,
    /// Worker threads (default: all cores).
    #[arg(long, global = true)]
    threads: Option<usize>,
    /// Memory for frames being decoded and processed at once, for any thread count (e.g.
    /// 512M, 4G; default 2G). A frame that needs more on its own is refused.
    #[arg(long, global = true, value_parser = larc_schemas::budget::parse_size)]
    memory_budget: Option<u64>,
    #[command(subcommand)]
    command: Command,
}

// One command is parsed per process: the size of its biggest variant costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand, Debug)]
enum Command {
    /// Recordings (MCAP) and image folders into a frames table.
    Decode(decode::DecodeArgs),
    /// Difference-of-Gaussians keypoints of every frame (thesis §2.2).
    Keypoints(keypoints::KeypointsArgs),
    /// Colour, edge and texture histograms around every keypoint (thesis §2.2).
    Histograms(histograms::HistogramsArgs),
    /// Train a visual vocabulary, or map descriptors to visual words.
    #[command(subcommand)]
    Vocabulary(vocabulary::VocabularyCommand),
    /// The TF-IDF location index of reference words (LA-R, thesis eq. 3.1–3.3).
    Index(index::IndexArgs),
    /// TF-IDF scores of queries against an index (LA-R, thesis eq. 3.4).
    Score(score::ScoreArgs),
    /// HMM filtering of scores along the route (LA-RC, thesis eq. 4.1).
    Filter(filter::FilterArgs),
    /// The kidnapping experiment (thesis §3.2): two sets of locations, each once known, once queried.
    Kidnap(kidnap::KidnapArgs),
    /// Metrics of scores (LA-R) or posteriors (LA-RC) against ground truth.
    Metrics(metrics::MetricsArgs),
    /// The thesis' experiments end to end on synthetic data larc makes (or on a real dataset).
    Demo(demo::DemoArgs),
    /// Run a pipeline file into a run folder (incremental: only what changed is recomputed).
    Run(run::RunArgs),
    /// One stage as a Zenoh node: subscribes to its input tables, publishes its output table.
    Node(zenoh::NodeArgs),
    /// Live localisation: camera frames from Zenoh in, location estimates out.
    Localize(zenoh::LocalizeArgs),
    /// Record what is published on Zenoh key expressions into an MCAP file.
    Record(zenoh::RecordArgs),
    /// Publish a recording's ROS 2 images on Zenoh as a robot would (rmw_zenoh or the bridge).
    Replay(zenoh::ReplayArgs),
    /// A Zenoh router in this process, for nodes, workers and robots to meet at.
    Router(zenoh::RouterArgs),
    /// Rerun one stage of a run folder in place.
    Stage(run::StageArgs),
    /// One task of a distributed run (what the Ray engine runs on each node).
    Task(run::TaskArgs),
    /// Two runs side by side: every metric and the parameters that differ.
    Compare(run::CompareArgs),
    /// The thesis' figures and a summary page (Markdown, HTML) from a run folder.
    Report(report::ReportArgs),
    /// Measure larc's speed on your data.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Describe an MCAP file, a larc table or a run folder.
    Inspect(inspect::InspectArgs),
}

/// Parses the command line, runs the command, and turns an error into a message and exit code 1.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    larc_io::interrupt::install();
    if let Some(bytes) = cli.memory_budget {
        larc_schemas::budget::set_budget(bytes);
    }
    if let Some(n) = cli.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("setting up the worker threads")?;
    }
    let verbosity = if cli.quiet {
        Verbosity::Quiet
    } else if cli.verbose {
        Verbosity::Verbose
    } else {
        Verbosity::Normal
    };
    let progress = Progress::new(verbosity);
    match cli.command {
        Command::Decode(a) => decode::run(a, &progress),
        Command::Keypoints(a) => keypoints::run(a, &progress),
        Command::Histograms(a) => histograms::run(a, &progress),
        Command::Vocabulary(c) => vocabulary::run(c, &progress),
        Command::Index(a) => index::run(a, &progress),
        Command::Score(a) => score::run(a, &progress),
        Command::Filter(a) => filter::run(a, &progress),
        Command::Kidnap(a) => kidnap::run(a),
        Command::Metrics(a) => metrics::run(a),
        Command::Demo(a) => demo::run(a, &progress),
        Command::Run(a) => run::run(a, &progress),
        Command::Node(a) => zenoh::node(a, &progress),
        Command::Localize(a) => zenoh::localize(a, &progress),
        Command::Record(a) => zenoh::record(a, &progress),
        Command::Replay(a) => zenoh::replay(a, &progress),
        Command::Router(a) => zenoh::router(a, &progress),
        Command::Stage(a) => run::stage(a, &progress),
        Command::Compare(a) => run::compare(a),
        Command::Task(a) => run::task(a, &progress),
        Command::Report(a) => report::run(a, verbosity),
        Command::Bench(c) => bench::run(c, cli.threads, &progress),
        Command::Inspect(a) => inspect::run(a),
    }
}
