//! `larc decode`: recordings (MCAP) and image folders into a frames table.

use std::path::PathBuf;

use larc_ingest::decode::{DecodeRequest, DecodeSummary, TimeBound};
use larc_io::progress::{Progress, Verbosity};

/// Recordings (MCAP) and image folders into a frames table.
#[derive(clap::Args, Debug)]
pub struct DecodeArgs {
    /// MCAP files, folders of JPEG/PNG images, or folders of such folders.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// The frames table to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Image topic to read (repeatable); default: the recording's only image topic.
    #[arg(long = "topic")]
    pub topics: Vec<String>,
    /// One traversal name for all inputs (joins them in the order given).
    #[arg(long)]
    pub traversal: Option<String>,
    /// Keep the good frames when some are bad, and report exactly which were skipped.
    #[arg(long)]
    pub skip_bad: bool,
    /// First log time to keep: ns, seconds with `s`, or `+S` seconds after the first message.
    #[arg(long, value_parser = TimeBound::parse)]
    pub start: Option<TimeBound>,
    /// Last log time to keep (same forms as --start).
    #[arg(long, value_parser = TimeBound::parse)]
    pub end: Option<TimeBound>,
    /// How images are checked.
    #[arg(long, value_enum, default_value = "full")]
    pub verify: VerifyArg,
    /// Frames per second assumed for image folders (their timestamps; default 1).
    #[arg(long)]
    pub fps: Option<f64>,
}

/// `--verify`: how thoroughly images are checked while decoding.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum VerifyArg {
    /// Decode every image to check it.
    Full,
    /// Read sizes only.
    Header,
}

impl From<VerifyArg> for larc_decode::Verify {
    fn from(v: VerifyArg) -> Self {
        match v {
            VerifyArg::Full => larc_decode::Verify::Full,
            VerifyArg::Header => larc_decode::Verify::Header,
        }
    }
}

pub fn run(a: DecodeArgs, progress: &Progress) -> anyhow::Result<()> {
    let req = DecodeRequest {
        inputs: a.inputs,
        out: a.out,
        topics: a.topics,
        traversal: a.traversal,
        skip_bad: a.skip_bad,
        start: a.start,
        end: a.end,
        params: larc_decode::Params {
            verify: a.verify.into(),
            folder_fps: a.fps.unwrap_or(larc_decode::Params::default().folder_fps),
        },
    };
    if a.fps.is_some() && !req.inputs.iter().any(|p| p.is_dir()) {
        anyhow::bail!(
            "--fps gives image folders their timestamps; every input here is a recording with its own"
        );
    }
    let summary = larc_ingest::decode::decode(&req, progress)?;
    print_summary(&summary, progress.verbosity());
    Ok(())
}

/// Warnings (when quiet; otherwise the progress printed them), every skipped frame, and what
/// was written.
fn print_summary(summary: &DecodeSummary, verbosity: Verbosity) {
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
    if verbosity == Verbosity::Quiet {
        return;
    }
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
