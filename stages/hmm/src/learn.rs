//! Learning the model from unlabelled query sequences: Baum–Welch (EM), the thesis' future
//! work (§4.1, chapter 5).
//!
//! **What is learned.** **O** and **T** enter eq. 4.1 only through their product **O·T**, so
//! the data can tell only the product; EM therefore learns one prediction band
//! `B` (starting from the composed **O·T** band, widened so that moves the thesis' matrices
//! forbid, such as backward steps, can be found), the jump probability, and the calibration of
//! scores into likelihoods: the exponent `beta` and the floor of
//! `o_i = max(s_i / max, floor)^beta`. The learned [`Params`] put `B` in `transition` and set
//! `observation = [1.0]`.
//!
//! **The likelihood.** TF-IDF scores are not a density, so EM reads a step the two-class way:
//! the location the robot is at draws its (max-normalised) score from a foreground
//! distribution f, every other location from a background b, independently. Then
//! P(O_t | L = i) = f(r_i)/b(r_i) · Π_j b(r_j), the calibrated observation
//! `o(r) = max(r, floor)^beta` is the likelihood ratio f/b, and f = b·o / E_b[o] keeps f a
//! distribution. The robot is at one location of N, so b is, up to 1/N, the distribution of
//! all locations' scores over all steps. EM maximises
//! ℓ = Σ_t ln Σ_i P(L_t = i | O_1..O_{t−1}) · o_t(i) − T · ln E_b[o]
//! (plus a constant), which is monotone under EM and cannot be gamed by flattening
//! (`beta → 0` or `floor → 1` gives 0) or by sharpening the observation without agreement.
//!
//! **When calibration learning misleads.** The model assumes each location's score is
//! independent given the true location. Real scores are not: neighbours score alike, and a wrong
//! match tends to be followed by the next wrong match. On Gardens Point (thumbnail scores, see
//! `tests/gardens_point.rs`) learning `beta` raises ℓ by sharpening the observation until the
//! filter follows single-frame matches, and Recall@1 falls; learning the band alone raises it.
//! So `learn_beta` and `learn_floor` are off by default, and the band and jump are learned.
//!
//! **Cost.** Forward–backward is banded like the filter, O(N · band · T) per iteration, with
//! √T checkpoints so memory is O(N · √T) rather than O(N · T). Sequences run in parallel and
//! their statistics are added in sequence order, so results do not depend on the thread count.

use std::ops::Range;

use larc_schemas::TraversalCounts;
use larc_schemas::location_index::LocationCatalog;
use larc_schemas::scores::ScoreRow;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::band::{BandedMatrix, sum};
use crate::filter::{FLUSH, ForwardFilter};
use crate::params::{MAX_LOG_CONTRAST, Params, Unscored};
use crate::runs::{QuerySequence, sequences};
use crate::{Error, Result};

/// Smallest floor and exponent EM may choose.
const MIN_LEARNED_FLOOR: f64 = 1e-12;
const MIN_BETA: f64 = 1e-3;
const MAX_BETA: f64 = 100.0;

/// The result of [`learn`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearnedModel {
    /// The learned model, ready for [`crate::filter`]: `transition` is the learned prediction
    /// band, `observation = [1.0]`, and `jump`, `beta`, `floor` as learned; everything else as
    /// given.
    pub params: Params,
    /// ℓ of the given model (its own **O** and **T**), nats.
    pub initial_log_likelihood: f64,
    /// ℓ of the learned model, nats.
    pub log_likelihood: f64,
    /// EM iterations done.
    pub iterations: u32,
    /// Whether the last iteration improved ℓ by less than the tolerance.
    pub converged: bool,
    /// Query sequences (traversals) learned from, and their steps.
    pub sequences: usize,
    pub steps: u64,
    /// The model and its ℓ before each iteration, then the final one.
    pub history: Vec<LearnStep>,
}

/// One EM iterate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearnStep {
    pub iteration: u32,
    /// ℓ of this iterate, nats.
    pub log_likelihood: f64,
    pub transition: Vec<f64>,
    pub transition_start: i32,
    pub jump: f64,
    pub beta: f64,
    pub floor: f64,
}

/// The model being learned.
#[derive(Clone, Debug)]
pub(crate) struct Model {
    pub band: BandedMatrix,
    pub jump: f64,
    pub beta: f64,
    pub floor: f64,
    pub unscored: Unscored,
}

/// Baum–Welch estimation of the prediction band, the jump and the score calibration from the
/// query traversals of `queries` (each one sequence from the uniform belief), unlabelled.
/// See the module docs for what is learned and the likelihood maximised.
pub fn learn(
    scores: &[ScoreRow],
    catalog: &LocationCatalog,
    queries: &TraversalCounts,
    params: &Params,
) -> Result<LearnedModel> {
    params.validate()?;
    let seqs = sequences(scores, catalog, queries)?;
    learn_sequences(&seqs, &catalog.routes(), catalog.len(), params)
}

/// [`learn`] on observation sequences over `n` locations split into `routes`.
pub fn learn_sequences(
    seqs: &[QuerySequence],
    routes: &[Range<u32>],
    n: usize,
    params: &Params,
) -> Result<LearnedModel> {
    params.validate()?;
    let lp = params.learn.clone().unwrap_or_default();
    let seqs = within_budget(seqs, lp.max_frames as usize);
    let seqs: Vec<&QuerySequence> = seqs.iter().filter(|s| !s.is_empty()).collect();
    if seqs.is_empty() {
        return Err(Error::Learn {
            problem: "no query frames to learn from".to_owned(),
        });
    }
    let steps: u64 = seqs.iter().map(|s| s.len() as u64).sum();

    let original = ForwardFilter::with_routes(routes, n, params)?;
    let mut initial = Evidence::default();
    for e in seqs
        .par_iter()
        .map(|s| forward_evidence(original.clone(), s))
        .collect::<Result<Vec<Evidence>>>()?
    {
        initial.add(&e);
    }
    let initial_log_likelihood = initial.log_likelihood(n as f64);

    let composed = params
        .observation_band()?
        .compose(&params.transition_band()?);
    let (c_min, c_max) = composed.shifts();
    let start = lp.band_start.map_or(c_min - 1, i64::from);
    let len = lp
        .band_len
        .map_or((c_max - c_min + 3) as usize, |l| l as usize);
    if start < i64::from(i32::MIN) || start + len as i64 > i64::from(i32::MAX) {
        return Err(Error::InvalidParam {
            param: "learn.band_start",
            problem: format!("band {start}..{} is out of range", start + len as i64),
        });
    }
    let mut model = Model {
        band: composed.on_support(start, len, lp.band_mix),
        jump: if lp.learn_jump {
            params.jump.max(1e-3)
        } else {
            params.jump
        },
        beta: params.beta,
        floor: params.floor,
        unscored: params.unscored,
    };

    let mut history = Vec::new();
    let mut converged = false;
    let mut iterations = 0;
    let mut last = f64::NEG_INFINITY;
    loop {
        let stats = e_step(&seqs, routes, n, &model)?;
        history.push(LearnStep {
            iteration: iterations,
            log_likelihood: stats.log_likelihood,
            transition: model.band.weights().to_vec(),
            transition_start: model.band.start() as i32,
            jump: model.jump,
            beta: model.beta,
            floor: model.floor,
        });
        if iterations > 0 && stats.log_likelihood - last <= lp.tolerance * last.abs() {
            converged = true;
        }
        if converged || iterations >= lp.iterations {
            break;
        }
        last = stats.log_likelihood;
        model = m_step(&model, &stats, n, params);
        iterations += 1;
    }
    // The iterate with the highest ℓ (the last one unless rounding made the final step a
    // hair worse).
    let best = history
        .iter()
        .max_by(|a, b| a.log_likelihood.total_cmp(&b.log_likelihood))
        .cloned()
        .ok_or_else(|| Error::Learn {
            problem: "no iterate".to_owned(),
        })?;
    let mut learned = params.clone();
    learned.transition = best.transition.clone();
    learned.transition_start = best.transition_start;
    learned.observation = vec![1.0];
    learned.observation_start = 0;
    learned.jump = best.jump;
    learned.beta = best.beta;
    learned.floor = best.floor;
    // The learned model filters; it does not learn again.
    learned.learn = None;
    Ok(LearnedModel {
        params: learned,
        initial_log_likelihood,
        log_likelihood: best.log_likelihood,
        iterations,
        converged,
        sequences: seqs.len(),
        steps,
        history,
    })
}

/// The sequences EM learns from: the first frames of each, `budget` frames in all, shared in
/// sequence order (see [`crate::LearnParams::max_frames`]).
fn within_budget(seqs: &[QuerySequence], budget: usize) -> std::borrow::Cow<'_, [QuerySequence]> {
    if seqs.iter().map(QuerySequence::len).sum::<usize>() <= budget {
        return std::borrow::Cow::Borrowed(seqs);
    }
    let mut left = budget;
    let mut out = Vec::new();
    for s in seqs {
        let take = s.len().min(left);
        left -= take;
        out.push(s.prefix(take));
    }
    std::borrow::Cow::Owned(out)
}

/// The parts of ℓ: Σ_t ln c_t (each step's normaliser, observation in floor units), the
/// calibrated observation summed over all steps and locations, and the number of steps.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Evidence {
    log_c: f64,
    z: f64,
    steps: f64,
}

impl Evidence {
    fn step(&mut self, f: &ForwardFilter) {
        self.log_c += f.log_normaliser();
        self.z += f.observation_total();
        self.steps += 1.0;
    }
    fn add(&mut self, o: &Evidence) {
        self.log_c += o.log_c;
        self.z += o.z;
        self.steps += o.steps;
    }
    /// ℓ = Σ_t ln c_t − T · ln E_b[o]: the likelihood ratio of each step against the mean
    /// calibrated observation over all steps and locations (the background).
    fn log_likelihood(&self, n: f64) -> f64 {
        if self.steps == 0.0 {
            return 0.0;
        }
        self.log_c - self.steps * (self.z / (self.steps * n)).ln()
    }
}

/// The evidence of one sequence under a filter's model.
fn forward_evidence(mut f: ForwardFilter, seq: &QuerySequence) -> Result<Evidence> {
    f.reset();
    let mut e = Evidence::default();
    for t in 0..seq.len() {
        f.step(seq.frame(t))?;
        e.step(&f);
    }
    Ok(e)
}

/// Expected sufficient statistics of one E-step.
#[derive(Clone, Debug, Default)]
struct Stats {
    log_likelihood: f64,
    evidence: Evidence,
    band: Vec<f64>,
    jump: f64,
    /// Per observed step: the map size and, per scored location, (ln(s / max), γ).
    calib: Vec<CalibStep>,
}

#[derive(Clone, Debug, Default)]
struct CalibStep {
    entries: Vec<(f64, f64)>,
}

fn e_step(
    seqs: &[&QuerySequence],
    routes: &[Range<u32>],
    n: usize,
    model: &Model,
) -> Result<Stats> {
    let parts = seqs
        .par_iter()
        .map(|s| forward_backward(s, routes, n, model))
        .collect::<Result<Vec<Stats>>>()?;
    let mut total = Stats {
        band: vec![0.0; model.band.weights().len()],
        ..Stats::default()
    };
    for p in parts {
        total.evidence.add(&p.evidence);
        for (a, b) in total.band.iter_mut().zip(&p.band) {
            *a += b;
        }
        total.jump += p.jump;
        total.calib.extend(p.calib);
    }
    total.log_likelihood = total.evidence.log_likelihood(n as f64);
    Ok(total)
}

/// Scaled forward–backward over one sequence, gathering EM's expected statistics.
fn forward_backward(
    seq: &QuerySequence,
    routes: &[Range<u32>],
    n: usize,
    model: &Model,
) -> Result<Stats> {
    let mut stats = Stats {
        band: vec![0.0; model.band.weights().len()],
        ..Stats::default()
    };
    let mut calib_rev: Vec<CalibStep> = Vec::new();
    let mut dots = vec![0.0; model.band.weights().len()];
    let route_ranges: Vec<Range<usize>> = routes
        .iter()
        .map(|r| r.start as usize..r.end as usize)
        .collect();
    let evidence = backward_sweep(seq, routes, n, model, |step| {
        calib_rev.extend(calibration_step(step.frame, step.alpha_t, step.beta));
        add_transitions(
            model,
            &route_ranges,
            step.alpha_prev,
            step.y,
            step.y_total,
            &mut dots,
            &mut stats,
        );
    })?;
    stats.log_likelihood = evidence.log_likelihood(n as f64);
    stats.evidence = evidence;
    calib_rev.reverse();
    stats.calib = calib_rev;
    Ok(stats)
}

/// One step of [`backward_sweep`], frames visited last to first.
pub(crate) struct SweepStep<'a> {
    /// The frame's index in the sequence (0-based).
    pub frame_index: usize,
    /// Its observation.
    pub frame: &'a [(u32, f64)],
    /// α̂ before the frame (the belief after the previous frame; uniform before the first).
    pub alpha_prev: &'a [f64],
    /// α̂ after the frame: the filtered belief.
    pub alpha_t: &'a [f64],
    /// β̂ of the frame: the likelihood of the later frames given each location, scaled.
    pub beta: &'a [f64],
    /// The calibrated observation of the frame times β̂, and its sum.
    pub y: &'a [f64],
    pub y_total: f64,
}

/// The scaled forward–backward recursions of `model` over one sequence, with √T checkpoints of
/// the forward belief so that memory is O(N · √T): calls `visit` once per frame, last frame
/// first, and returns the forward pass's evidence. α̂_t ∘ β̂_t is the smoothed posterior of
/// frame t, up to a constant.
pub(crate) fn backward_sweep(
    seq: &QuerySequence,
    routes: &[Range<u32>],
    n: usize,
    model: &Model,
    mut visit: impl FnMut(SweepStep<'_>),
) -> Result<Evidence> {
    let t_len = seq.len();
    let mut f = ForwardFilter::from_bands(
        routes,
        n,
        model.band.clone(),
        BandedMatrix::identity(),
        model.jump,
        model.floor,
        model.beta,
    )?
    .with_unscored(model.unscored);
    let block = ((t_len as f64).sqrt().ceil() as usize).max(1);
    let (checkpoints, evidence) = forward_checkpoints(&mut f, seq, block)?;

    let routes: Vec<Range<usize>> = f.routes().to_vec();
    let keep = 1.0 - model.jump;
    let mut beta = vec![1.0; n];
    let mut y = vec![0.0; n];
    let mut alphas: Vec<Vec<f64>> = Vec::new();
    for (k, cp) in checkpoints.iter().enumerate().rev() {
        // Recompute α̂_{t0} ..= α̂_{t1} of this block from its checkpoint.
        let t0 = k * block;
        let t1 = ((k + 1) * block).min(t_len);
        f.set_posterior(cp);
        while alphas.len() < t1 - t0 + 1 {
            alphas.push(vec![0.0; n]);
        }
        alphas[0].copy_from_slice(cp);
        for t in t0..t1 {
            let a = f.step(seq.frame(t))?;
            alphas[t - t0 + 1].copy_from_slice(a);
        }
        // Steps t1 down to t0 + 1 (1-based: observation of frame t − 1).
        for t in (t0 + 1..=t1).rev() {
            let frame = seq.frame(t - 1);
            let gains = f.calibrated(frame)?;
            // y = e_t ∘ β̂_t.
            y.copy_from_slice(&beta);
            for &(i, g) in gains {
                y[i as usize] *= g;
            }
            let y_total = sum(&y);
            visit(SweepStep {
                frame_index: t - 1,
                frame,
                alpha_prev: &alphas[t - t0 - 1],
                alpha_t: &alphas[t - t0],
                beta: &beta,
                y: &y,
                y_total,
            });
            // β̂_{t−1} = Aᵀ y, rescaled to a maximum of 1 (only ratios matter above).
            beta.fill(model.jump * y_total / n as f64);
            for r in &routes {
                model
                    .band
                    .gather_transpose(keep, &y[r.clone()], &mut beta[r.clone()]);
            }
            let max = beta.iter().copied().fold(0.0, f64::max);
            if !(max > 0.0 && max.is_finite()) {
                return Err(Error::Numerical {
                    problem: format!(
                        "backward pass of `{}` at frame {}: the backward message is {max}",
                        seq.traversal,
                        t - 1
                    ),
                });
            }
            let inv = 1.0 / max;
            for b in &mut beta {
                let v = *b * inv;
                *b = if v < FLUSH { 0.0 } else { v };
            }
        }
    }
    Ok(evidence)
}

/// The forward pass: α̂_t kept at t = 0, block, 2·block, ... (α̂_0 is the uniform prior), and
/// the evidence of every step.
fn forward_checkpoints(
    f: &mut ForwardFilter,
    seq: &QuerySequence,
    block: usize,
) -> Result<(Vec<Vec<f64>>, Evidence)> {
    let t_len = seq.len();
    let mut checkpoints: Vec<Vec<f64>> = Vec::with_capacity(t_len / block + 1);
    let mut evidence = Evidence::default();
    for t in 0..t_len {
        if t % block == 0 {
            checkpoints.push(f.posterior().to_vec());
        }
        f.step(seq.frame(t))?;
        evidence.step(f);
    }
    Ok((checkpoints, evidence))
}

/// γ_t at the scored locations of `frame`, for the calibration: (ln(s / max), γ) per location
/// with a positive score; none when no score is positive.
fn calibration_step(frame: &[(u32, f64)], alpha_t: &[f64], beta: &[f64]) -> Option<CalibStep> {
    if let Some(max) = frame.iter().map(|&(_, s)| s).reduce(f64::max)
        && max > 0.0
    {
        let norm: f64 = dot(alpha_t, beta);
        let entries = frame
            .iter()
            .filter(|&&(_, s)| s > 0.0)
            .map(|&(l, s)| {
                let i = l as usize;
                ((s / max).ln(), alpha_t[i] * beta[i] / norm)
            })
            .collect();
        return Some(CalibStep { entries });
    }
    None
}

/// Adds one step's expected transitions to `stats`: ξ summed by band element,
/// (1 − jump) w_b Σ_i α̂_{t−1}(i) y(clamp(i + shift_b)), and the jump, both normalised by the
/// step's total. `dots` is scratch of one entry per band element.
fn add_transitions(
    model: &Model,
    routes: &[Range<usize>],
    alpha_prev: &[f64],
    y: &[f64],
    y_total: f64,
    dots: &mut [f64],
    stats: &mut Stats,
) {
    let n = y.len();
    let keep = 1.0 - model.jump;
    let mut band_total = 0.0;
    dots.fill(0.0);
    for r in routes {
        band_dots(&model.band, &alpha_prev[r.clone()], &y[r.clone()], dots);
    }
    for (d, w) in dots.iter_mut().zip(model.band.weights()) {
        *d *= keep * w;
        band_total += *d;
    }
    let jump = model.jump * sum(alpha_prev) * y_total / n as f64;
    let step_total = band_total + jump;
    if step_total > 0.0 {
        for (s, d) in stats.band.iter_mut().zip(dots.iter()) {
            *s += d / step_total;
        }
        stats.jump += jump / step_total;
    }
}

/// `dots[b] += Σ_i a[i] · y[clamp(i + shift_b)]` over one route.
fn band_dots(band: &BandedMatrix, a: &[f64], y: &[f64], dots: &mut [f64]) {
    let n = a.len() as i64;
    if n == 0 {
        return;
    }
    for (b, d) in dots.iter_mut().enumerate() {
        let shift = band.start() + b as i64;
        let lo = (-shift).clamp(0, n);
        let hi = (n - shift).clamp(lo, n);
        let mut s = if lo < hi {
            dot(
                &a[lo as usize..hi as usize],
                &y[(lo + shift) as usize..(hi + shift) as usize],
            )
        } else {
            0.0
        };
        s += y[0] * sum(&a[..lo as usize]);
        s += y[n as usize - 1] * sum(&a[hi as usize..]);
        *d += s;
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut total =
        ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for (x, y) in ra.iter().zip(rb) {
        total += x * y;
    }
    total
}

fn m_step(model: &Model, stats: &Stats, n: usize, params: &Params) -> Model {
    let n = n as f64;
    let steps = stats.evidence.steps;
    let lp = params.learn.clone().unwrap_or_default();
    let band_mass: f64 = stats.band.iter().sum();
    let band = if band_mass > 0.0 {
        BandedMatrix::from_parts(
            stats.band.iter().map(|c| c / band_mass).collect(),
            model.band.start(),
        )
    } else {
        model.band.clone()
    };
    let jump = if lp.learn_jump && band_mass + stats.jump > 0.0 {
        stats.jump / (band_mass + stats.jump)
    } else {
        model.jump
    };
    let mut beta = model.beta;
    let mut floor = model.floor;
    if lp.learn_beta {
        beta = best_beta(&stats.calib, n, steps, floor);
    }
    if lp.learn_floor {
        floor = best_floor(&stats.calib, n, steps, beta, floor);
        if lp.learn_beta {
            beta = best_beta(&stats.calib, n, steps, floor);
        }
    }
    Model {
        band,
        jump,
        beta,
        floor,
        unscored: model.unscored,
    }
}

/// The calibration part of EM's objective with its first and second derivative in `beta`:
/// Σ_t Σ_i γ_t(i) ln o_t(i) − T · ln E_b[o], where `ln o_i = beta · l_i`,
/// `l_i = max(ln(s_i / max) − ln floor, 0)` (in units of the floor: unscored locations have
/// `l = 0`), and E_b[o] is the mean calibrated observation over all `steps` steps and `n`
/// locations (steps without scores have o = 1 everywhere). Concave in `beta`.
fn calib_q(calib: &[CalibStep], n: f64, steps: f64, beta: f64, floor: f64) -> (f64, f64, f64) {
    let lf = floor.ln();
    let mut lin = 0.0;
    let empty = (steps - calib.len() as f64).max(0.0);
    let (mut z, mut zl, mut zll) = (empty * n, 0.0, 0.0);
    for step in calib {
        z += n;
        for &(lr, g) in &step.entries {
            let l = (lr - lf).max(0.0);
            if l > 0.0 {
                let e = (beta * l).exp();
                z += e - 1.0;
                zl += l * e;
                zll += l * l * e;
                lin += g * l;
            }
        }
    }
    let steps = steps.max(1.0);
    let q = beta * lin - steps * (z / (steps * n)).ln();
    let m1 = zl / z;
    (q, lin - steps * m1, -steps * (zll / z - m1 * m1))
}

fn beta_range(floor: f64) -> (f64, f64) {
    let hi = (MAX_LOG_CONTRAST / (1.0 / floor).ln().max(1e-9)).min(MAX_BETA);
    (MIN_BETA, hi.max(MIN_BETA))
}

/// argmax over beta of the (concave) calibration objective: safeguarded Newton in a bracket.
fn best_beta(calib: &[CalibStep], n: f64, steps: f64, floor: f64) -> f64 {
    let (mut lo, mut hi) = beta_range(floor);
    if calib_q(calib, n, steps, hi, floor).1 >= 0.0 {
        return hi;
    }
    if calib_q(calib, n, steps, lo, floor).1 <= 0.0 {
        return lo;
    }
    let tiny = 1e-10 * (calib.len() as f64 + 1.0);
    let mut b = 0.5 * (lo + hi);
    for _ in 0..200 {
        let (_, d1, d2) = calib_q(calib, n, steps, b, floor);
        if d1.abs() <= tiny {
            return b;
        }
        if d1 > 0.0 {
            lo = b;
        } else {
            hi = b;
        }
        if hi - lo <= 1e-13 * hi {
            break;
        }
        let newton = b - d1 / d2;
        b = if d2 < 0.0 && newton > lo && newton < hi {
            newton
        } else {
            0.5 * (lo + hi)
        };
    }
    b
}

/// A better floor for fixed beta: golden-section search over ln(floor), kept only if it
/// raises the objective (a generalised EM step).
fn best_floor(calib: &[CalibStep], n: f64, steps: f64, beta: f64, floor: f64) -> f64 {
    let q = |lf: f64| calib_q(calib, n, steps, beta, lf.exp()).0;
    let lo = MIN_LEARNED_FLOOR.ln().max(-MAX_LOG_CONTRAST / beta);
    let hi = 0.5f64.ln();
    if lo >= hi {
        return floor;
    }
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut a, mut b) = (lo, hi);
    let mut c = b - g * (b - a);
    let mut d = a + g * (b - a);
    let (mut qc, mut qd) = (q(c), q(d));
    for _ in 0..60 {
        if qc > qd {
            b = d;
            d = c;
            qd = qc;
            c = b - g * (b - a);
            qc = q(c);
        } else {
            a = c;
            c = d;
            qc = qd;
            d = a + g * (b - a);
            qd = q(d);
        }
        if b - a < 1e-6 {
            break;
        }
    }
    let (cand, qcand) = if qc > qd { (c, qc) } else { (d, qd) };
    if qcand > q(floor.ln()) {
        cand.exp().clamp(MIN_LEARNED_FLOOR, 0.5)
    } else {
        floor
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    /// Brute-force E-step with dense matrices and unscaled-by-blocks recursions.
    #[test]
    fn banded_forward_backward_equals_dense_brute_force() {
        let routes = [0..6u32, 6..10];
        let n = 10;
        let band = BandedMatrix::from_parts(vec![0.1, 0.3, 0.4, 0.2], -1);
        let model = Model {
            band: band.clone(),
            jump: 0.05,
            beta: 1.3,
            floor: 0.05,
            unscored: Unscored::Floor,
        };
        let frames: Vec<Vec<(u32, f64)>> = (0..11u32)
            .map(|t| match t % 3 {
                0 => vec![
                    ((t * 3) % 10, 2.0),
                    ((t * 7 + 1) % 10, 0.5),
                    ((t + 5) % 10, 0.0),
                ],
                1 => vec![],
                _ => vec![((t * 5) % 10, 1.0), ((t * 5 + 2) % 10, 0.01)],
            })
            .map(|mut f: Vec<(u32, f64)>| {
                f.sort_by_key(|e| e.0);
                f.dedup_by_key(|e| e.0);
                f
            })
            .collect();
        let seq = QuerySequence::new("q", &frames);
        let stats = forward_backward(&seq, &routes, n, &model).unwrap();

        // Dense model.
        let mut a = vec![vec![model.jump / n as f64; n]; n];
        for r in &routes {
            let (s, len) = (r.start as usize, r.len());
            let d = band.to_dense(len);
            for i in 0..len {
                for k in 0..len {
                    a[s + k][s + i] += (1.0 - model.jump) * d[k][i];
                }
            }
        }
        let emis = |f: &[(u32, f64)]| -> Vec<f64> {
            let max = f.iter().map(|e| e.1).fold(0.0, f64::max);
            let mut e = vec![1.0; n];
            if max > 0.0 {
                for &(l, s) in f {
                    e[l as usize] = ((s / max).max(model.floor) / model.floor).powf(model.beta);
                }
            }
            e
        };
        let t_len = frames.len();
        let mut alpha = vec![vec![1.0 / n as f64; n]];
        let mut c = Vec::new();
        let (mut log_c, mut z_all) = (0.0, 0.0);
        for f in &frames {
            let e = emis(f);
            let prev = alpha.last().unwrap();
            let pred: Vec<f64> = (0..n)
                .map(|k| (0..n).map(|i| a[k][i] * prev[i]).sum())
                .collect();
            let un: Vec<f64> = pred.iter().zip(&e).map(|(p, e)| p * e).collect();
            let ct: f64 = un.iter().sum();
            log_c += ct.ln();
            z_all += e.iter().sum::<f64>();
            c.push(ct);
            alpha.push(un.iter().map(|v| v / ct).collect());
        }
        let steps = t_len as f64;
        let ll = log_c - steps * (z_all / (steps * n as f64)).ln();
        let mut beta = vec![vec![1.0; n]; t_len + 1];
        for t in (1..=t_len).rev() {
            let e = emis(&frames[t - 1]);
            for i in 0..n {
                beta[t - 1][i] =
                    (0..n).map(|k| a[k][i] * e[k] * beta[t][k]).sum::<f64>() / c[t - 1];
            }
        }
        let mut band_counts = vec![0.0; 4];
        let mut jump_count = 0.0;
        for t in 1..=t_len {
            let e = emis(&frames[t - 1]);
            for r in &routes {
                let (s, len) = (r.start as usize, r.len());
                for i in 0..len {
                    for b in 0..4 {
                        let k =
                            (i as i64 + band.start() + b as i64).clamp(0, len as i64 - 1) as usize;
                        band_counts[b] += alpha[t - 1][s + i]
                            * (1.0 - model.jump)
                            * band.weights()[b]
                            * e[s + k]
                            * beta[t][s + k]
                            / c[t - 1];
                    }
                }
            }
            for i in 0..n {
                for k in 0..n {
                    jump_count +=
                        alpha[t - 1][i] * model.jump / n as f64 * e[k] * beta[t][k] / c[t - 1];
                }
            }
        }
        assert!(
            (stats.log_likelihood - ll).abs() < 1e-10,
            "{} vs {ll}",
            stats.log_likelihood
        );
        for b in 0..4 {
            assert!(
                (stats.band[b] - band_counts[b]).abs() < 1e-10,
                "{:?} vs {band_counts:?}",
                stats.band
            );
        }
        assert!((stats.jump - jump_count).abs() < 1e-10);
        assert!((band_counts.iter().sum::<f64>() + jump_count - t_len as f64).abs() < 1e-9);
        // γ at the scored locations.
        let mut k = 0;
        for (t, f) in frames.iter().enumerate() {
            let max = f.iter().map(|e| e.1).fold(0.0, f64::max);
            if max <= 0.0 {
                continue;
            }
            let step = &stats.calib[k];
            k += 1;
            let scored: Vec<&(u32, f64)> = f.iter().filter(|e| e.1 > 0.0).collect();
            assert_eq!(step.entries.len(), scored.len());
            for (&(lr, g), &&(l, s)) in step.entries.iter().zip(&scored) {
                let want = alpha[t + 1][l as usize] * beta[t + 1][l as usize];
                assert!(
                    (g - want).abs() < 1e-10,
                    "frame {t} location {l}: γ {g} vs {want}"
                );
                assert!((lr - (s / max).ln()).abs() < 1e-12);
            }
        }
        assert_eq!(k, stats.calib.len());
    }

    #[test]
    fn beta_step_finds_the_maximum_of_the_concave_objective() {
        let calib = vec![
            CalibStep {
                entries: vec![(0.0, 0.6), ((0.5f64).ln(), 0.3), ((0.1f64).ln(), 0.05)],
            },
            CalibStep {
                entries: vec![(0.0, 0.2), ((0.8f64).ln(), 0.7)],
            },
        ];
        let (n, steps, floor) = (20.0, 3.0, 0.01);
        let b = best_beta(&calib, n, steps, floor);
        let q = |b: f64| calib_q(&calib, n, steps, b, floor).0;
        for db in [-1e-3, 1e-3] {
            assert!(q(b) >= q(b + db), "beta {b} is not a maximum");
        }
        assert!(calib_q(&calib, n, steps, b, floor).1.abs() < 1e-8);
        // The floor step never lowers the objective.
        let f = best_floor(&calib, n, steps, b, floor);
        assert!(calib_q(&calib, n, steps, b, f).0 >= q(b) - 1e-12);
    }
}
