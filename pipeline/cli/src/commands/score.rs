//! `larc score`: TF-IDF scores of queries against an index (LA-R, thesis eq. 3.4).

use std::path::{Path, PathBuf};

use larc_io::progress::{Progress, Verbosity};
use larc_io::tables::Input;

/// TF-IDF scores of queries against an index (LA-R, thesis eq. 3.4).
#[derive(clap::Args, Debug)]
pub struct ScoreArgs {
    #[arg(long)]
    pub index: PathBuf,
    /// Words of the query traversal(s).
    #[arg(long)]
    pub words: PathBuf,
    /// The scores table to write.
    #[arg(long)]
    pub out: PathBuf,
    /// thesis (eq. 3.4), l1, l2, cosine or dbow-l1.
    #[arg(long, default_value = "thesis")]
    pub norm: larc_tfidf::Norm,
    /// What a query is: image, group, window:N, time:S.
    #[arg(long, default_value = "image")]
    pub query: larc_tfidf::Grouping,
    /// Keep the best K locations per query (0: every non-zero score; the default keeps every
    /// score of maps up to 1,000 locations).
    #[arg(long, default_value_t = larc_tfidf::DEFAULT_TOP_K)]
    pub top_k: u32,
    /// Frames tables, for time:S windows.
    #[arg(long)]
    pub frames: Vec<PathBuf>,
    /// Loop closure: match only locations of the query's own traversal at least this many
    /// frames before it (a sequence scored against itself).
    #[arg(long, default_value_t = 0)]
    pub exclude_recent: u32,
}

pub fn run(a: ScoreArgs, progress: &Progress) -> anyhow::Result<()> {
    let inputs: Vec<&Path> = [&a.index, &a.words]
        .into_iter()
        .chain(&a.frames)
        .map(PathBuf::as_path)
        .collect();
    larc_io::tables::refuse_overwriting_input(&a.out, &inputs)?;
    let params = larc_tfidf::ScoreParams {
        norm: a.norm,
        query: a.query,
        top_k: a.top_k,
        ..Default::default()
    };
    let ts = super::index::timestamps(&a.frames)?;
    let written = larc_kernels::score::score(
        &Input::given(&a.index),
        &Input::given(&a.words),
        &a.out,
        &params,
        ts.as_ref(),
        a.exclude_recent,
        progress,
    )?;
    if progress.verbosity() != Verbosity::Quiet {
        eprintln!("wrote {} ({} scores)", written.path.display(), written.rows);
    }
    Ok(())
}
