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
}

pub fn run(command: BenchCommand, threads: Option<usize>) -> anyhow::Result<()> {
    match command {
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
