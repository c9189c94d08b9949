//! The `larc` command line: one clap `Command` per subcommand. Families of commands with
//! their own arguments and handlers live in the sub-modules; the stage commands are here.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use larc_io::progress::{Progress, Verbosity};
use larc_kernels::decode::{DecodeRequest, TimeBound};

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

mod demo;
mod report;
mod run;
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
    Decode(DecodeArgs),
    /// Difference-of-Gaussians keypoints of every frame (thesis §2.2).
    Keypoints {
        /// The frames table.
        #[arg(long)]
        frames: PathBuf,
        /// The keypoints table to write.
        #[arg(long)]
        out: PathBuf,
        /// Keypoints kept per image, strongest first (thesis: 20).
        #[arg(long, default_value_t = 20)]
        keypoints: usize,
        /// Longest side images are processed at (0: their own size).
        #[arg(long, default_value_t = 640)]
        working_size: u32,
        /// Also write a PNG per frame with the keypoints drawn at their scale.
        #[arg(long)]
        draw: Option<PathBuf>,
    },
    /// Colour, edge and texture histograms around every keypoint (thesis §2.2).
    Histograms {
        /// The frames table.
        #[arg(long)]
        frames: PathBuf,
        /// The keypoints table of those frames.
        #[arg(long)]
        keypoints: PathBuf,
        /// The descriptors table to write.
        #[arg(long)]
        out: PathBuf,
        /// Patch radius as a multiple of the keypoint's sigma.
        #[arg(long, default_value_t = 3.0)]
        radius: f32,
    },
    /// Train a visual vocabulary, or map descriptors to visual words.
    #[command(subcommand)]
    Vocabulary(VocabularyCommand),
    /// The TF-IDF location index of reference words (LA-R, thesis eq. 3.1–3.3).
    Index {
        /// Words tables of the reference traversals (several: several routes).
        #[arg(long, required = true, num_args = 1..)]
        words: Vec<PathBuf>,
        /// The location index table to write.
        #[arg(long)]
        out: PathBuf,
        /// What a location is: image, group (a whole traversal), window:N frames, time:S seconds.
        #[arg(long, default_value = "image")]
        location: larc_tfidf::Grouping,
        /// Vocabulary levels that count as terms (default: all), e.g. 2,3.
        #[arg(long, value_delimiter = ',')]
        levels: Vec<u8>,
        /// Frames tables, for time:S windows (their timestamps).
        #[arg(long)]
        frames: Vec<PathBuf>,
    },
    /// TF-IDF scores of queries against an index (LA-R, thesis eq. 3.4).
    Score {
        #[arg(long)]
        index: PathBuf,
        /// Words of the query traversal(s).
        #[arg(long)]
        words: PathBuf,
        /// The scores table to write.
        #[arg(long)]
        out: PathBuf,
        /// thesis (eq. 3.4), l1, l2, cosine or dbow-l1.
        #[arg(long, default_value = "thesis")]
        norm: larc_tfidf::Norm,
        /// What a query is: image, group, window:N, time:S.
        #[arg(long, default_value = "image")]
        query: larc_tfidf::Grouping,
        /// Keep the best K locations per query (0: every non-zero score; the default keeps every
        /// score of maps up to 1,000 locations).
        #[arg(long, default_value_t = larc_tfidf::DEFAULT_TOP_K)]
        top_k: u32,
        /// Frames tables, for time:S windows.
        #[arg(long)]
        frames: Vec<PathBuf>,
        /// Loop closure: match only locations of the query's own traversal at least this many
        /// frames before it (a sequence scored against itself).
        #[arg(long, default_value_t = 0)]
        exclude_recent: u32,
    },
    /// HMM filtering of scores along the route (LA-RC, thesis eq. 4.1).
    Filter {
        #[arg(long)]
        scores: PathBuf,
        /// The posteriors table to write.
        #[arg(long)]
        out: PathBuf,
        /// T, the transition band from "stay" onwards (thesis: 0.25,0.5,0.25).
        #[arg(long, value_delimiter = ',')]
        transition: Option<Vec<f64>>,
        /// Offset of the first transition weight (0: stay).
        #[arg(long, allow_hyphen_values = true)]
        transition_start: Option<i32>,
        /// O, the observation band, centred (thesis: 0.25,0.5,0.25).
        #[arg(long, value_delimiter = ',')]
        observation: Option<Vec<f64>>,
        /// Offset of the first observation weight (-1: centred three-band).
        #[arg(long, allow_hyphen_values = true)]
        observation_start: Option<i32>,
        /// Probability per step of a jump anywhere (kidnapped robots).
        #[arg(long)]
        jump: Option<f64>,
        /// Steps of each multistart run (thesis: 10).
        #[arg(long)]
        steps: Option<u32>,
        /// Learn the transition band from the queries first (Baum–Welch) and filter with it.
        #[arg(long)]
        learn: bool,
        /// Print a JSON summary (with the learned model and its whole EM history).
        #[arg(long)]
        json: bool,
    },
    /// The kidnapping experiment (thesis §3.2): two sets of locations, each once known, once queried.
    Kidnap {
        /// Words of the first set of locations.
        #[arg(long, required = true, num_args = 1..)]
        a: Vec<PathBuf>,
        /// Words of the second set.
        #[arg(long, required = true, num_args = 1..)]
        b: Vec<PathBuf>,
        /// What a location (and a query) is: group (a traversal, e.g. a panorama), window:N, time:S.
        #[arg(long, default_value = "window:10")]
        location: larc_tfidf::Grouping,
        #[arg(long, default_value = "thesis")]
        norm: larc_tfidf::Norm,
        /// CSV `traversal,label`: which place each traversal shows (e.g. panorama → room).
        #[arg(long)]
        label_map: Option<PathBuf>,
        /// Write each partition's scores and the metrics table into this folder.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Metrics of scores (LA-R) or posteriors (LA-RC) against ground truth.
    Metrics(MetricsArgs),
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
    Bench(BenchCommand),
    /// Describe an MCAP file, a larc table or a run folder.
    Inspect {
        /// The file or folder.
        path: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand, Debug)]
enum VocabularyCommand {
    /// Hierarchical clustering per channel (thesis §2.2) into a vocabulary table.
    Train {
        /// The descriptors table of the training traversal.
        #[arg(long)]
        descriptors: PathBuf,
        /// The vocabulary table to write.
        #[arg(long)]
        out: PathBuf,
        /// Branching factor: clusters per node (tree) or per level (residual).
        #[arg(long, default_value_t = 10)]
        k: u32,
        /// Levels of the hierarchy.
        #[arg(long, default_value_t = 3)]
        depth: u32,
        /// Seed of every random choice (k-means++ seeding).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// `tree` (hierarchical k-means) or `residual` (SeeAsYou's thalamocortical clustering).
        #[arg(long, default_value = "tree")]
        method: larc_clustering::Method,
        /// Hard cap on k-means iterations per clustering.
        #[arg(long, default_value_t = 50)]
        max_iter: u32,
    },
    /// Label every descriptor with its path through the vocabulary (the words table).
    Assign {
        #[arg(long)]
        vocabulary: PathBuf,
        #[arg(long)]
        descriptors: PathBuf,
        /// The words table to write.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(clap::Args, Debug)]
struct MetricsArgs {
    /// A scores table (LA-R metrics).
    #[arg(long)]
    scores: Option<PathBuf>,
    /// A posteriors table (LA-RC metrics; with --scores also the single-image LA-R Recall@1).
    #[arg(long)]
    posteriors: Option<PathBuf>,
    /// Frame-aligned ground truth: query frame i matches reference frames i±K.
    #[arg(long)]
    tolerance: Option<u32>,
    /// Which reference traversal a query traversal follows (QUERY=REFERENCE), repeatable.
    #[arg(long = "setting", value_parser = larc_kernels::metrics::parse_setting)]
    settings: Vec<(String, String)>,
    /// Ground truth from a match matrix image (RTAB-Map samples_GT.bmp: row query, column reference).
    #[arg(long)]
    matches_bmp: Option<PathBuf>,
    /// Ground truth from a CSV: query_traversal,query,reference_traversal,reference_frame.
    #[arg(long)]
    matches_csv: Option<PathBuf>,
    /// Ground truth from labels: a query group matches locations with its label.
    #[arg(long)]
    labels: bool,
    /// Also write the metrics table.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand, Debug)]
enum BenchCommand {
    /// Keypoints + histograms per frame at the frames' own size, decode excluded
    /// (threads: the global --threads, default all cores).
    Frontend {
        #[arg(long)]
        frames: PathBuf,
        /// Frames measured (the first ones of the table).
        #[arg(long, default_value_t = 50)]
        limit: usize,
        /// Passes over those frames.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Centre-crop and resize the frames to this size first (e.g. 640x480).
        #[arg(long, value_parser = larc_kernels::bench::parse_size)]
        resize: Option<(u32, u32)>,
        /// Also time OpenCV's SIFT detector on the same images (needs python3 with cv2).
        #[arg(long)]
        opencv: bool,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

#[derive(clap::Args, Debug)]
struct DecodeArgs {
    /// MCAP files, folders of JPEG/PNG images, or folders of such folders.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// The frames table to write.
    #[arg(long)]
    out: PathBuf,
    /// Image topic to read (repeatable); default: the recording's only image topic.
    #[arg(long = "topic")]
    topics: Vec<String>,
    /// One traversal name for all inputs (joins them in the order given).
    #[arg(long)]
    traversal: Option<String>,
    /// Keep the good frames when some are bad, and report exactly which were skipped.
    #[arg(long)]
    skip_bad: bool,
    /// First log time to keep: ns, seconds with `s`, or `+S` seconds after the first message.
    #[arg(long, value_parser = TimeBound::parse)]
    start: Option<TimeBound>,
    /// Last log time to keep (same forms as --start).
    #[arg(long, value_parser = TimeBound::parse)]
    end: Option<TimeBound>,
    /// `full`: decode every image to check it; `header`: read sizes only.
    #[arg(long, default_value = "full")]
    verify: String,
    /// Frames per second assumed for image folders (their timestamps; default 1).
    #[arg(long)]
    fps: Option<f64>,
}

/// Each file a stage command writes and the files it reads, to refuse an `--out` that names an
/// input before anything is written (decode, kidnap, metrics and run check their own).
fn outputs_and_inputs(command: &Command) -> Vec<(&PathBuf, Vec<&PathBuf>)> {
    match command {
        Command::Keypoints { frames, out, .. } => vec![(out, vec![frames])],
        Command::Histograms {
            frames,
            keypoints,
            out,
            ..
        } => vec![(out, vec![frames, keypoints])],
        Command::Vocabulary(VocabularyCommand::Train {
            descriptors, out, ..
        }) => vec![(out, vec![descriptors])],
        Command::Vocabulary(VocabularyCommand::Assign {
            vocabulary,
            descriptors,
            out,
        }) => vec![(out, vec![vocabulary, descriptors])],
        Command::Index {
            words, out, frames, ..
        } => vec![(out, words.iter().chain(frames).collect())],
        Command::Score {
            index,
            words,
            out,
            frames,
            ..
        } => vec![(out, [index, words].into_iter().chain(frames).collect())],
        Command::Filter { scores, out, .. } => vec![(out, vec![scores])],
        _ => Vec::new(),
    }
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

/// One line on a learned HMM: the band, the jump, the log-likelihood before and after, and how
/// EM ended.
fn learned_line(m: &larc_hmm::LearnedModel) -> String {
    let p = &m.params;
    let band: Vec<String> = p
        .transition
        .iter()
        .enumerate()
        .map(|(b, w)| format!("{:+}: {w:.3}", p.transition_start + b as i32))
        .collect();
    format!(
        "learned (Baum–Welch on {} frames of {} sequence(s)): moves {{{}}}, jump {:.4}; log-likelihood {:.1} → {:.1} in {} iterations ({})",
        m.steps,
        m.sequences,
        band.join(", "),
        p.jump,
        m.initial_log_likelihood,
        m.log_likelihood,
        m.iterations,
        if m.converged {
            "converged"
        } else {
            "stopped at the iteration limit"
        }
    )
}

fn metrics(a: MetricsArgs) -> anyhow::Result<()> {
    use larc_kernels::metrics::TruthSpec;
    let mut rows = Vec::new();
    let mut json = serde_json::Map::new();
    if let Some(p) = &a.posteriors {
        let tolerance = a
            .tolerance
            .context("route metrics need --tolerance K (frame-aligned ground truth)")?;
        let (report, r) = larc_kernels::metrics::route_metrics(
            p,
            a.scores.as_deref(),
            &TruthSpec::FrameAligned {
                tolerance,
                settings: a.settings.clone(),
            },
        )?;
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
        let (report, r) = larc_kernels::metrics::retrieval_metrics(s, &spec, &Default::default())?;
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
    Ok(())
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
    for (out, inputs) in outputs_and_inputs(&cli.command) {
        let inputs: Vec<&std::path::Path> = inputs.iter().map(|p| p.as_path()).collect();
        larc_io::tables::refuse_overwriting_input(out, &inputs)?;
    }
    match cli.command {
        Command::Decode(a) => {
            let verify = match a.verify.as_str() {
                "full" => larc_decode::Verify::Full,
                "header" => larc_decode::Verify::Header,
                other => anyhow::bail!("--verify `{other}`: expected `full` or `header`"),
            };
            let req = DecodeRequest {
                inputs: a.inputs,
                out: a.out,
                topics: a.topics,
                traversal: a.traversal,
                skip_bad: a.skip_bad,
                start: a.start,
                end: a.end,
                params: larc_decode::Params {
                    verify,
                    folder_fps: a.fps.unwrap_or(larc_decode::Params::default().folder_fps),
                },
            };
            if a.fps.is_some() && !req.inputs.iter().any(|p| p.is_dir()) {
                anyhow::bail!(
                    "--fps gives image folders their timestamps; every input here is a recording with its own"
                );
            }
            let summary = larc_kernels::decode::decode(&req, &progress)?;
            if verbosity == Verbosity::Quiet {
                for w in &summary.warnings {
                    eprintln!("warning: {w}");
                }
            }
            for s in &summary.skipped {
                let at = match (&s.topic, s.message_index) {
                    (Some(t), Some(i)) => format!("{}, topic {t}, message {i}", s.source),
                    _ => s.source.clone(),
                };
                eprintln!("skipped: {at}: {}", s.reason);
            }
            if verbosity != Verbosity::Quiet {
                let trav: Vec<String> = summary
                    .traversals
                    .iter()
                    .map(|(k, v)| format!("{k} ({v} frames)"))
                    .collect();
                eprintln!(
                    "wrote {} ({} frames, {} bytes){}: {}",
                    summary.out.display(),
                    summary.rows,
                    summary.bytes,
                    if summary.skipped.is_empty() {
                        String::new()
                    } else {
                        format!(", {} skipped", summary.skipped.len())
                    },
                    trav.join(", ")
                );
            }
        }
        Command::Keypoints {
            frames,
            out,
            keypoints,
            working_size,
            draw,
        } => {
            let params = larc_keypoints::Params {
                keypoints,
                working_size,
                ..Default::default()
            };
            let (written, notes) = larc_kernels::keypoints::keypoints(
                &frames,
                &out,
                &params,
                draw.as_deref(),
                &progress,
            )?;
            if verbosity != Verbosity::Quiet {
                eprintln!(
                    "wrote {} ({} keypoints; {} frames with fewer than {keypoints})",
                    written.path.display(),
                    written.rows,
                    notes.fewer.len()
                );
            }
        }
        Command::Histograms {
            frames,
            keypoints,
            out,
            radius,
        } => {
            let params = larc_histograms::Params {
                radius_factor: radius,
                ..Default::default()
            };
            let written = larc_kernels::histograms::histograms(
                &frames, &keypoints, &out, &params, &progress,
            )?;
            if verbosity != Verbosity::Quiet {
                eprintln!(
                    "wrote {} ({} descriptors)",
                    written.path.display(),
                    written.rows
                );
            }
        }
        Command::Vocabulary(VocabularyCommand::Train {
            descriptors,
            out,
            k,
            depth,
            seed,
            method,
            max_iter,
        }) => {
            let params = larc_clustering::Params {
                method,
                k,
                depth,
                seed,
                max_iter,
                ..Default::default()
            };
            let written = larc_kernels::vocabulary::train(&descriptors, &out, &params, &progress)?;
            if verbosity != Verbosity::Quiet {
                eprintln!("wrote {} ({} nodes)", written.path.display(), written.rows);
            }
        }
        Command::Vocabulary(VocabularyCommand::Assign {
            vocabulary,
            descriptors,
            out,
        }) => {
            let written =
                larc_kernels::vocabulary::assign(&vocabulary, &descriptors, &out, &progress)?;
            if verbosity != Verbosity::Quiet {
                eprintln!("wrote {} ({} words)", written.path.display(), written.rows);
            }
        }
        Command::Index {
            words,
            out,
            location,
            levels,
            frames,
        } => {
            let params = larc_tfidf::IndexParams {
                location,
                levels,
                ..Default::default()
            };
            let ts = if frames.is_empty() {
                None
            } else {
                Some(larc_kernels::index::read_timestamps(&frames)?)
            };
            let written =
                larc_kernels::index::index(&words, &out, &params, ts.as_ref(), &progress)?;
            if verbosity != Verbosity::Quiet {
                eprintln!(
                    "wrote {} ({} locations)",
                    written.path.display(),
                    written.rows
                );
            }
        }
        Command::Score {
            index,
            words,
            out,
            norm,
            query,
            top_k,
            frames,
            exclude_recent,
        } => {
            let params = larc_tfidf::ScoreParams {
                norm,
                query,
                top_k,
                ..Default::default()
            };
            let ts = if frames.is_empty() {
                None
            } else {
                Some(larc_kernels::index::read_timestamps(&frames)?)
            };
            let written = larc_kernels::score::score(
                &index,
                &words,
                &out,
                &params,
                ts.as_ref(),
                exclude_recent,
                &progress,
            )?;
            if verbosity != Verbosity::Quiet {
                eprintln!("wrote {} ({} scores)", written.path.display(), written.rows);
            }
        }
        Command::Filter {
            scores,
            out,
            transition,
            transition_start,
            observation,
            observation_start,
            jump,
            steps,
            learn,
            json,
        } => {
            let mut params = larc_hmm::Params::default();
            if let Some(t) = transition {
                params.transition = t;
            }
            if let Some(t) = transition_start {
                params.transition_start = t;
            }
            if let Some(o) = observation {
                params.observation = o;
            }
            if let Some(o) = observation_start {
                params.observation_start = o;
            }
            if let Some(j) = jump {
                params.jump = j;
            }
            if let Some(s) = steps {
                params.steps = s;
            }
            if learn && params.learn.is_none() {
                params.learn = Some(larc_hmm::LearnParams::default());
            }
            let filtered = larc_kernels::filter::filter(&scores, &out, &params, &progress)?;
            let written = &filtered.written;
            if json {
                let report = serde_json::json!({
                    "out": written.path,
                    "rows": written.rows,
                    "learned": filtered.learned,
                });
                outln!("{}", serde_json::to_string_pretty(&report)?);
            } else if verbosity != Verbosity::Quiet {
                if let Some(m) = &filtered.learned {
                    eprintln!("{}", learned_line(m));
                }
                eprintln!("wrote {} ({} rows)", written.path.display(), written.rows);
            }
        }
        Command::Metrics(a) => metrics(a)?,
        Command::Demo(a) => demo::run(a, &progress)?,
        Command::Run(a) => run::run(a, &progress)?,
        Command::Node(a) => zenoh::node(a, &progress)?,
        Command::Localize(a) => zenoh::localize(a, &progress)?,
        Command::Record(a) => zenoh::record(a, &progress)?,
        Command::Replay(a) => zenoh::replay(a, &progress)?,
        Command::Router(a) => zenoh::router(a, &progress)?,
        Command::Stage(a) => run::stage(a, &progress)?,
        Command::Compare(a) => run::compare(a)?,
        Command::Task(a) => run::task(a, &progress)?,
        Command::Report(a) => report::run(a, verbosity)?,
        Command::Kidnap {
            a,
            b,
            location,
            norm,
            label_map,
            out,
            json,
        } => {
            let map = label_map
                .as_deref()
                .map(larc_kernels::kidnap::read_label_map)
                .transpose()?
                .unwrap_or_default();
            let (outcome, _) =
                larc_kernels::kidnap::kidnap(&a, &b, location, norm, &map, out.as_deref())?;
            if json {
                outln!("{}", serde_json::to_string_pretty(&outcome)?);
            } else {
                out!("{}", larc_kernels::kidnap::render(&outcome));
            }
        }
        Command::Bench(BenchCommand::Frontend {
            frames,
            limit,
            repeats,
            resize,
            opencv,
            json,
        }) => {
            let threads = cli.threads.unwrap_or_else(rayon::current_num_threads);
            let report =
                larc_kernels::bench::frontend(&frames, threads, limit, repeats, resize, opencv)?;
            if json {
                outln!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                out!("{}", larc_kernels::bench::render(&report));
            }
        }
        Command::Inspect { path, json } => {
            let v = larc_kernels::inspect::inspect(&path)?;
            if json {
                outln!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                out!("{}", larc_kernels::inspect::render(&v));
            }
        }
    }
    Ok(())
}
