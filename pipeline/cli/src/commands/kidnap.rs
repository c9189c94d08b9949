//! `larc kidnap`: the kidnapping experiment (thesis §3.2): two sets of locations, each once
//! known, once queried.

use std::path::PathBuf;

use larc_io::tables::Input;

/// The kidnapping experiment (thesis §3.2).
#[derive(clap::Args, Debug)]
pub struct KidnapArgs {
    /// Words of the first set of locations.
    #[arg(long, required = true, num_args = 1..)]
    pub a: Vec<PathBuf>,
    /// Words of the second set.
    #[arg(long, required = true, num_args = 1..)]
    pub b: Vec<PathBuf>,
    /// What a location (and a query) is: group (a traversal, e.g. a panorama), window:N, time:S.
    #[arg(long, default_value = "window:10")]
    pub location: larc_tfidf::Grouping,
    #[arg(long, default_value = "thesis")]
    pub norm: larc_tfidf::Norm,
    /// CSV `traversal,label`: which place each traversal shows (e.g. panorama → room).
    #[arg(long)]
    pub label_map: Option<PathBuf>,
    /// Write each partition's scores and the metrics table into this folder.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: KidnapArgs) -> anyhow::Result<()> {
    let map = a
        .label_map
        .as_deref()
        .map(larc_kernels::kidnap::read_label_map)
        .transpose()?
        .unwrap_or_default();
    let (outcome, _) = larc_kernels::kidnap::kidnap(
        &Input::given_all(&a.a),
        &Input::given_all(&a.b),
        a.location,
        a.norm,
        &map,
        a.out.as_deref(),
    )?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&outcome)?);
    } else {
        out!("{}", larc_kernels::kidnap::render(&outcome));
    }
    Ok(())
}
