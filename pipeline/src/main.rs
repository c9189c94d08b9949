//! The `larc` command: visual location awareness for mobile robots.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use larc::decode::{DecodeRequest, TimeBound};
use larc::progress::{Progress, Verbosity};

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
    #[command(subcommand)]
    command: Command,
}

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
        #[arg(long, value_parser = larc::bench::parse_size)]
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
    /// Frames per second assumed for image folders (their timestamps).
    #[arg(long, default_value_t = 1.0)]
    fps: f64,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[allow(clippy::print_stdout)]
fn run(cli: Cli) -> anyhow::Result<()> {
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
                    folder_fps: a.fps,
                },
            };
            let summary = larc::decode::decode(&req, &progress)?;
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
            let (written, notes) =
                larc::frontend::keypoints(&frames, &out, &params, draw.as_deref(), &progress)?;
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
            let written =
                larc::frontend::histograms(&frames, &keypoints, &out, &params, &progress)?;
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
            let written = larc::vocabulary::train(&descriptors, &out, &params, &progress)?;
            if verbosity != Verbosity::Quiet {
                eprintln!("wrote {} ({} nodes)", written.path.display(), written.rows);
            }
        }
        Command::Vocabulary(VocabularyCommand::Assign {
            vocabulary,
            descriptors,
            out,
        }) => {
            let written = larc::vocabulary::assign(&vocabulary, &descriptors, &out, &progress)?;
            if verbosity != Verbosity::Quiet {
                eprintln!("wrote {} ({} words)", written.path.display(), written.rows);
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
            let report = larc::bench::frontend(&frames, threads, limit, repeats, resize, opencv)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{}", larc::bench::render(&report));
            }
        }
        Command::Inspect { path, json } => {
            let v = larc::inspect::inspect(&path)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                print!("{}", larc::inspect::render(&v));
            }
        }
    }
    Ok(())
}
