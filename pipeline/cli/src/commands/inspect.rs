//! `larc inspect`: what an MCAP file, a larc table or a run folder holds.

use std::path::PathBuf;

/// Describe an MCAP file, a larc table or a run folder.
#[derive(clap::Args, Debug)]
pub struct InspectArgs {
    /// The file or folder.
    pub path: PathBuf,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: InspectArgs) -> anyhow::Result<()> {
    let v = larc_kernels::inspect::inspect(&a.path)?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        out!("{}", larc_kernels::inspect::render(&v));
    }
    Ok(())
}
