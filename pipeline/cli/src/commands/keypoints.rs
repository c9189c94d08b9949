//! `larc keypoints`: Difference-of-Gaussians keypoints of every frame of a frames table
//! (thesis §2.2).

use std::path::PathBuf;

use larc_io::progress::{Progress, Verbosity};
use larc_io::tables::Input;

/// Difference-of-Gaussians keypoints of every frame (thesis §2.2).
#[derive(clap::Args, Debug)]
pub struct KeypointsArgs {
    /// The frames table.
    #[arg(long)]
    pub frames: PathBuf,
    /// The keypoints table to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Keypoints kept per image, strongest first (thesis: 20).
    #[arg(long, default_value_t = 20)]
    pub keypoints: usize,
    /// Longest side images are processed at (0: their own size).
    #[arg(long, default_value_t = 640)]
    pub working_size: u32,
    /// Also write a PNG per frame with the keypoints drawn at their scale.
    #[arg(long)]
    pub draw: Option<PathBuf>,
}

pub fn run(a: KeypointsArgs, progress: &Progress) -> anyhow::Result<()> {
    larc_io::tables::refuse_overwriting_input(&a.out, &[a.frames.as_path()])?;
    let params = larc_keypoints::Params {
        keypoints: a.keypoints,
        working_size: a.working_size,
        ..Default::default()
    };
    let (written, notes) = larc_kernels::keypoints::keypoints(
        &Input::given(&a.frames),
        &a.out,
        &params,
        a.draw.as_deref(),
        progress,
    )?;
    if progress.verbosity() != Verbosity::Quiet {
        eprintln!(
            "wrote {} ({} keypoints; {} frames with fewer than {})",
            written.path.display(),
            written.rows,
            notes.fewer.len(),
            a.keypoints
        );
    }
    Ok(())
}
