//! `larc filter`: HMM filtering of scores along the route (LA-RC, thesis eq. 4.1), with the
//! given model or one learned from the queries (Baum–Welch).

use std::path::PathBuf;

use larc_io::progress::{Progress, Verbosity};
use larc_io::tables::Input;

/// HMM filtering of scores along the route (LA-RC, thesis eq. 4.1).
#[derive(clap::Args, Debug)]
pub struct FilterArgs {
    #[arg(long)]
    pub scores: PathBuf,
    /// The posteriors table to write.
    #[arg(long)]
    pub out: PathBuf,
    /// T, the transition band from "stay" onwards (thesis: 0.25,0.5,0.25).
    #[arg(long, value_delimiter = ',')]
    pub transition: Option<Vec<f64>>,
    /// Offset of the first transition weight (0: stay).
    #[arg(long, allow_hyphen_values = true)]
    pub transition_start: Option<i32>,
    /// O, the observation band, centred (thesis: 0.25,0.5,0.25).
    #[arg(long, value_delimiter = ',')]
    pub observation: Option<Vec<f64>>,
    /// Offset of the first observation weight (-1: centred three-band).
    #[arg(long, allow_hyphen_values = true)]
    pub observation_start: Option<i32>,
    /// Probability per step of a jump anywhere (kidnapped robots).
    #[arg(long)]
    pub jump: Option<f64>,
    /// Steps of each multistart run (thesis: 10).
    #[arg(long)]
    pub steps: Option<u32>,
    /// Learn the transition band from the queries first (Baum–Welch) and filter with it.
    #[arg(long)]
    pub learn: bool,
    /// Calibrate the observations' exponent and floor from the queries first (no ground truth;
    /// see the README's "Calibration") and filter with them.
    #[arg(long)]
    pub calibrate: bool,
    /// How locations a frame's scores do not list count: `floor` (as a zero score, the thesis)
    /// or `lowest-kept` (as the lowest listed score: right for top-K truncated scores).
    #[arg(long, value_enum)]
    pub unscored: Option<UnscoredArg>,
    /// Print a JSON summary (with the learned model and its whole EM history).
    #[arg(long)]
    pub json: bool,
}

/// `--unscored`.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum UnscoredArg {
    Floor,
    LowestKept,
}

impl FilterArgs {
    /// The HMM parameters: the thesis' defaults with what was given on the command line.
    fn params(&self) -> larc_hmm::Params {
        let mut params = larc_hmm::Params::default();
        if let Some(t) = &self.transition {
            params.transition = t.clone();
        }
        if let Some(t) = self.transition_start {
            params.transition_start = t;
        }
        if let Some(o) = &self.observation {
            params.observation = o.clone();
        }
        if let Some(o) = self.observation_start {
            params.observation_start = o;
        }
        if let Some(j) = self.jump {
            params.jump = j;
        }
        if let Some(s) = self.steps {
            params.steps = s;
        }
        if self.learn && params.learn.is_none() {
            params.learn = Some(larc_hmm::LearnParams::default());
        }
        if self.calibrate {
            params.calibrate = Some(larc_hmm::CalibrateParams::default());
        }
        if let Some(u) = self.unscored {
            params.unscored = match u {
                UnscoredArg::Floor => larc_hmm::Unscored::Floor,
                UnscoredArg::LowestKept => larc_hmm::Unscored::LowestKept,
            };
        }
        params
    }
}

pub fn run(a: FilterArgs, progress: &Progress) -> anyhow::Result<()> {
    larc_io::tables::refuse_overwriting_input(&a.out, &[a.scores.as_path()])?;
    let filtered =
        larc_kernels::filter::filter(&Input::given(&a.scores), &a.out, &a.params(), progress)?;
    let written = &filtered.written;
    if a.json {
        let report = serde_json::json!({
            "out": written.path,
            "rows": written.rows,
            "learned": filtered.learned,
            "calibration": filtered.calibration,
        });
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else if progress.verbosity() != Verbosity::Quiet {
        if let Some(c) = &filtered.calibration {
            eprintln!("{}", calibration_line(c));
        }
        if let Some(m) = &filtered.learned {
            eprintln!("{}", learned_line(m));
        }
        eprintln!("wrote {} ({} rows)", written.path.display(), written.rows);
    }
    Ok(())
}

/// One line on a calibration: the filter's exponents, the single-frame ones, τ and the floor.
fn calibration_line(c: &larc_hmm::Calibration) -> String {
    let list = |v: &[f64]| {
        v.iter()
            .map(|b| format!("{b:.3}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    format!(
        "calibrated ({} frames of {} sequence(s), {} round(s){}): beta {} = single-frame {} / τ {:.2} frames, floor {:.1e}; fit {:.3} nats/frame (uniform {:.3})",
        c.frames,
        c.sequences,
        c.rounds,
        if c.converged { ", converged" } else { "" },
        list(&c.weights),
        list(&c.single_frame),
        c.tau,
        c.floor,
        c.fit,
        c.fit_uniform
    )
}

/// One line on a learned HMM: the band, the jump, the log-likelihood before and after, and how
/// EM ended.
fn learned_line(m: &larc_hmm::LearnedModel) -> String {
    let p = &m.params;
    let band: Vec<String> = p
        .transition
        .iter()
        .enumerate()
        .map(|(b, w)| format!("{:+}: {w:.3}", p.transition_start + b as i32))
        .collect();
    format!(
        "learned (Baum–Welch on {} frames of {} sequence(s)): moves {{{}}}, jump {:.4}; log-likelihood {:.1} → {:.1} in {} iterations ({})",
        m.steps,
        m.sequences,
        band.join(", "),
        p.jump,
        m.initial_log_likelihood,
        m.log_likelihood,
        m.iterations,
        if m.converged {
            "converged"
        } else {
            "stopped at the iteration limit"
        }
    )
}
