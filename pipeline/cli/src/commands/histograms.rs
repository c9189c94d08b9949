//! `larc histograms`: colour, edge and texture histograms around every keypoint (thesis §2.2).

use std::path::PathBuf;

use larc_io::progress::{Progress, Verbosity};
use larc_io::tables::Input;

/// Colour, edge and texture histograms around every keypoint (thesis §2.2).
#[derive(clap::Args, Debug)]
pub struct HistogramsArgs {
    /// The frames table.
    #[arg(long)]
    pub frames: PathBuf,
    /// The keypoints table of those frames.
    #[arg(long)]
    pub keypoints: PathBuf,
    /// The descriptors table to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Patch radius as a multiple of the keypoint's sigma.
    #[arg(long, default_value_t = 3.0)]
    pub radius: f32,
}

pub fn run(a: HistogramsArgs, progress: &Progress) -> anyhow::Result<()> {
    larc_io::tables::refuse_overwriting_input(
        &a.out,
        &[a.frames.as_path(), a.keypoints.as_path()],
    )?;
    let params = larc_histograms::Params {
        radius_factor: a.radius,
        ..Default::default()
    };
    let written = larc_kernels::histograms::histograms(
        &Input::given(&a.frames),
        &Input::given(&a.keypoints),
        &a.out,
        &params,
        progress,
    )?;
    if progress.verbosity() != Verbosity::Quiet {
        eprintln!(
            "wrote {} ({} descriptors)",
            written.path.display(),
            written.rows
        );
    }
    Ok(())
}
