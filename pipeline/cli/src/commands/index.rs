//! `larc index`: the TF-IDF location index of reference words (LA-R, thesis eq. 3.1–3.3).

use std::path::{Path, PathBuf};

use larc_io::progress::{Progress, Verbosity};
use larc_io::tables::Input;

/// The TF-IDF location index of reference words (LA-R, thesis eq. 3.1–3.3).
#[derive(clap::Args, Debug)]
pub struct IndexArgs {
    /// Words tables of the reference traversals (several: several routes).
    #[arg(long, required = true, num_args = 1..)]
    pub words: Vec<PathBuf>,
    /// The location index table to write.
    #[arg(long)]
    pub out: PathBuf,
    /// What a location is: image, group (a whole traversal), window:N frames, time:S seconds.
    #[arg(long, default_value = "image")]
    pub location: larc_tfidf::Grouping,
    /// Vocabulary levels that count as terms (default: all), e.g. 2,3.
    #[arg(long, value_delimiter = ',')]
    pub levels: Vec<u8>,
    /// Frames tables, for time:S windows (their timestamps).
    #[arg(long)]
    pub frames: Vec<PathBuf>,
}

pub fn run(a: IndexArgs, progress: &Progress) -> anyhow::Result<()> {
    let inputs: Vec<&Path> = a
        .words
        .iter()
        .chain(&a.frames)
        .map(PathBuf::as_path)
        .collect();
    larc_io::tables::refuse_overwriting_input(&a.out, &inputs)?;
    let params = larc_tfidf::IndexParams {
        location: a.location,
        levels: a.levels,
        ..Default::default()
    };
    let ts = timestamps(&a.frames)?;
    let written = larc_kernels::index::index(
        &Input::given_all(&a.words),
        &a.out,
        &params,
        ts.as_ref(),
        progress,
    )?;
    if progress.verbosity() != Verbosity::Quiet {
        eprintln!(
            "wrote {} ({} locations)",
            written.path.display(),
            written.rows
        );
    }
    Ok(())
}

/// The timestamps of frames tables given with `--frames` (none given: none needed).
pub fn timestamps(frames: &[PathBuf]) -> anyhow::Result<Option<larc_tfidf::Timestamps>> {
    if frames.is_empty() {
        return Ok(None);
    }
    Ok(Some(larc_kernels::index::read_timestamps(frames)?))
}
