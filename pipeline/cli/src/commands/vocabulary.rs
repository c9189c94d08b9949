//! `larc vocabulary train` and `larc vocabulary assign`: hierarchical clustering of descriptors
//! into visual words (thesis §2.2), and each descriptor's word.

use std::path::PathBuf;

use clap::Subcommand;
use larc_io::progress::{Progress, Verbosity};
use larc_io::tables::Input;

#[derive(Subcommand, Debug)]
pub enum VocabularyCommand {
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

pub fn run(command: VocabularyCommand, progress: &Progress) -> anyhow::Result<()> {
    let quiet = progress.verbosity() == Verbosity::Quiet;
    match command {
        VocabularyCommand::Train {
            descriptors,
            out,
            k,
            depth,
            seed,
            method,
            max_iter,
        } => {
            larc_io::tables::refuse_overwriting_input(&out, &[descriptors.as_path()])?;
            let params = larc_clustering::Params {
                method,
                k,
                depth,
                seed,
                max_iter,
                ..Default::default()
            };
            let written = larc_kernels::vocabulary::train(
                &Input::given(&descriptors),
                &out,
                &params,
                progress,
            )?;
            if !quiet {
                eprintln!("wrote {} ({} nodes)", written.path.display(), written.rows);
            }
        }
        VocabularyCommand::Assign {
            vocabulary,
            descriptors,
            out,
        } => {
            larc_io::tables::refuse_overwriting_input(
                &out,
                &[vocabulary.as_path(), descriptors.as_path()],
            )?;
            let written = larc_kernels::vocabulary::assign(
                &Input::given(&vocabulary),
                &Input::given(&descriptors),
                &out,
                progress,
            )?;
            if !quiet {
                eprintln!("wrote {} ({} words)", written.path.display(), written.rows);
            }
        }
    }
    Ok(())
}
