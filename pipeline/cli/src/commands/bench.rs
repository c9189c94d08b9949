//! `larc bench`: larc's speed on the user's own data.

use std::path::PathBuf;

use clap::Subcommand;

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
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
    /// Every shared pair (Gardens Point at three sizes, RTAB-Map's laps, the combined map) with
    /// every profile: LA-R and LA-RC Recall@1, ROC/PR AUC, misses at step 10, front-end cost.
    Quality {
        /// The shared datasets (`fixtures/mcap`, `datasets`).
        #[arg(long, default_value = "../shared")]
        shared: PathBuf,
        /// Where the runs and downsampled frames go (kept: a second call reuses them).
        #[arg(long, default_value = "runs/bench_quality")]
        out: PathBuf,
        /// Profiles to run, comma-separated.
        #[arg(
            long,
            value_enum,
            value_delimiter = ',',
            default_value = "thesis,robust,baseline"
        )]
        profiles: Vec<super::run::ProfileArg>,
        /// `stage.param=value` applied to every run after its profile, as `larc run --set`
        /// (e.g. `keypoints.regions=[4,2]`); use another `--out` per configuration, so runs
        /// of different configurations do not replace each other.
        #[arg(long = "set")]
        sets: Vec<String>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(
    command: BenchCommand,
    threads: Option<usize>,
    progress: &larc_io::progress::Progress,
) -> anyhow::Result<()> {
    match command {
        BenchCommand::Quality {
            shared,
            out,
            profiles,
            sets,
            json,
        } => {
            let names: Vec<&str> = profiles.iter().map(|p| p.name()).collect();
            let out = std::env::current_dir()?.join(out);
            let rows = larc_runner::quality::quality(&shared, &out, &names, &sets, progress)?;
            if json {
                outln!("{}", serde_json::to_string_pretty(&rows)?);
            } else {
                out!("{}", larc_runner::quality::render(&rows));
            }
        }
        BenchCommand::Frontend {
            frames,
            limit,
            repeats,
            resize,
            opencv,
            json,
        } => {
            let threads = threads.unwrap_or_else(rayon::current_num_threads);
            let report =
                larc_kernels::bench::frontend(&frames, threads, limit, repeats, resize, opencv)?;
            if json {
                outln!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                out!("{}", larc_kernels::bench::render(&report));
            }
        }
    }
    Ok(())
}
