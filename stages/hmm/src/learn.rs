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
//! **The likelihood.** TF-IDF scores are not a density, so the calibrated score vector of a
//! step is read as a distribution over locations, `q_t(i) = o_i / Σ_j o_j`, and EM maximises
//! ℓ = Σ_t ln Σ_i P(L_t = i | O_1..O_{t−1}) · q_t(i): how well each prediction agrees with the
//! next observation. This is the likelihood of an HMM whose emission of step t in state i is
//! `q_t(i)`, so EM is monotone in it. It cannot be gamed: flattening the observation
//! (`beta → 0` or `floor → 1`) gives `−ln N` per step, over-sharpening it punishes every step
//! whose best score is not where the dynamics say.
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
use crate::params::{MAX_LOG_CONTRAST, Params};
use crate::runs::{QuerySequence, sequences};
use crate::{Error, Result};

/// Smallest floor and exponent EM may choose.
const MIN_FLOOR: f64 = 1e-12;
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
struct Model {
    band: BandedMatrix,
    jump: f64,
    beta: f64,
    floor: f64,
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
    let lp = &params.learn;
    let seqs: Vec<&QuerySequence> = seqs.iter().filter(|s| !s.is_empty()).collect();
    if seqs.is_empty() {
        return Err(Error::Learn {
            problem: "no query frames to learn from".to_owned(),
        });
    }
    let steps: u64 = seqs.iter().map(|s| s.len() as u64).sum();

    let original = ForwardFilter::with_routes(routes, n, params)?;
    let initial_log_likelihood = seqs
        .par_iter()
        .map(|s| forward_log_likelihood(original.clone(), s))
        .collect::<Result<Vec<f64>>>()?
        .iter()
        .sum();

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

/// ℓ of one sequence under a filter's model.
fn forward_log_likelihood(mut f: ForwardFilter, seq: &QuerySequence) -> Result<f64> {
    f.reset();
    let mut ll = 0.0;
    for t in 0..seq.len() {
        f.step(seq.frame(t))?;
        ll += f.log_evidence();
    }
    Ok(ll)
}

/// Expected sufficient statistics of one E-step.
#[derive(Clone, Debug, Default)]
struct Stats {
    log_likelihood: f64,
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
        total.log_likelihood += p.log_likelihood;
        for (a, b) in total.band.iter_mut().zip(&p.band) {
            *a += b;
        }
        total.jump += p.jump;
        total.calib.extend(p.calib);
    }
    Ok(total)
}

/// Scaled forward–backward over one sequence with √T checkpoints of the forward belief.
fn forward_backward(
    seq: &QuerySequence,
    routes: &[Range<u32>],
    n: usize,
    model: &Model,
) -> Result<Stats> {
    let t_len = seq.len();
    let mut f = ForwardFilter::from_bands(
        routes,
        n,
        model.band.clone(),
        BandedMatrix::identity(),
        model.jump,
        model.floor,
        model.beta,
    )?;
    let block = ((t_len as f64).sqrt().ceil() as usize).max(1);
    // Forward: keep α̂_t at t = 0, block, 2·block, ... (α̂_0 is the uniform prior).
    let mut checkpoints: Vec<Vec<f64>> = Vec::with_capacity(t_len / block + 1);
    let mut ll = 0.0;
    for t in 0..t_len {
        if t % block == 0 {
            checkpoints.push(f.posterior().to_vec());
        }
        f.step(seq.frame(t))?;
        ll += f.log_evidence();
    }

    let routes: Vec<Range<usize>> = f.routes().to_vec();
    let mut stats = Stats {
        log_likelihood: ll,
        band: vec![0.0; model.band.weights().len()],
        ..Stats::default()
    };
    let mut calib_rev: Vec<CalibStep> = Vec::new();
    let keep = 1.0 - model.jump;
    let mut beta = vec![1.0; n];
    let mut y = vec![0.0; n];
    let mut dots = vec![0.0; model.band.weights().len()];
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
            let alpha_t = &alphas[t - t0];
            let alpha_prev = &alphas[t - t0 - 1];
            // γ_t at the scored locations, for the calibration.
            if let Some(max) = frame.iter().map(|&(_, s)| s).reduce(f64::max)
                && max > 0.0
            {
                let norm: f64 = dot(alpha_t, &beta);
                let entries = frame
                    .iter()
                    .filter(|&&(_, s)| s > 0.0)
                    .map(|&(l, s)| {
                        let i = l as usize;
                        ((s / max).ln(), alpha_t[i] * beta[i] / norm)
                    })
                    .collect();
                calib_rev.push(CalibStep { entries });
            }
            // y = e_t ∘ β̂_t.
            y.copy_from_slice(&beta);
            for &(i, g) in gains {
                y[i as usize] *= g;
            }
            // ξ summed by band element: (1 − jump) w_b Σ_i α̂_{t−1}(i) y(clamp(i + shift_b)).
            let y_total = sum(&y);
            let mut band_total = 0.0;
            dots.fill(0.0);
            for r in &routes {
                band_dots(
                    &model.band,
                    &alpha_prev[r.clone()],
                    &y[r.clone()],
                    &mut dots,
                );
            }
            for (d, w) in dots.iter_mut().zip(model.band.weights()) {
                *d *= keep * w;
                band_total += *d;
            }
            let jump = model.jump * sum(alpha_prev) * y_total / n as f64;
            let step_total = band_total + jump;
            if step_total > 0.0 {
                for (s, d) in stats.band.iter_mut().zip(&dots) {
                    *s += d / step_total;
                }
                stats.jump += jump / step_total;
            }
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
    calib_rev.reverse();
    stats.calib = calib_rev;
    Ok(stats)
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
        let mut s = dot(
            &a[lo as usize..hi as usize],
            &y[(lo + shift) as usize..(hi + shift) as usize],
        );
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
    let lp = &params.learn;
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
        beta = best_beta(&stats.calib, n, floor);
    }
    if lp.learn_floor {
        floor = best_floor(&stats.calib, n, beta, floor);
        if lp.learn_beta {
            beta = best_beta(&stats.calib, n, floor);
        }
    }
    Model {
        band,
        jump,
        beta,
        floor,
    }
}

/// The calibration part of EM's objective, Σ_t Σ_i γ_t(i) ln q_t(i), with its first and second
/// derivative in `beta`. With `l_i = max(ln(s_i / max) − ln floor, 0)`, `ln o_i = beta · l_i`
/// (relative to the floor); unscored locations have `l = 0` and count only through the
/// normaliser `N + Σ_scored (o_i − 1)`.
fn calib_q(calib: &[CalibStep], n: f64, beta: f64, floor: f64) -> (f64, f64, f64) {
    let lf = floor.ln();
    let (mut q, mut d1, mut d2) = (0.0, 0.0, 0.0);
    for step in calib {
        let mut lin = 0.0;
        let (mut z, mut zl, mut zll) = (n, 0.0, 0.0);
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
        q += beta * lin - z.ln();
        let m1 = zl / z;
        d1 += lin - m1;
        d2 -= zll / z - m1 * m1;
    }
    (q, d1, d2)
}

fn beta_range(floor: f64) -> (f64, f64) {
    let hi = (MAX_LOG_CONTRAST / (1.0 / floor).ln().max(1e-9)).min(MAX_BETA);
    (MIN_BETA, hi.max(MIN_BETA))
}

/// argmax over beta of the (concave) calibration objective: safeguarded Newton in a bracket.
fn best_beta(calib: &[CalibStep], n: f64, floor: f64) -> f64 {
    let (mut lo, mut hi) = beta_range(floor);
    if calib_q(calib, n, hi, floor).1 >= 0.0 {
        return hi;
    }
    if calib_q(calib, n, lo, floor).1 <= 0.0 {
        return lo;
    }
    let mut b = 0.5 * (lo + hi);
    for _ in 0..100 {
        let (_, d1, d2) = calib_q(calib, n, b, floor);
        if d1 > 0.0 {
            lo = b;
        } else {
            hi = b;
        }
        let newton = if d2 < 0.0 { b - d1 / d2 } else { f64::NAN };
        b = if newton > lo && newton < hi {
            newton
        } else {
            0.5 * (lo + hi)
        };
        if hi - lo < 1e-10 * b.max(1.0) || d1.abs() < 1e-12 {
            break;
        }
    }
    b
}

/// A better floor for fixed beta: golden-section search over ln(floor), kept only if it
/// raises the objective (a generalised EM step).
fn best_floor(calib: &[CalibStep], n: f64, beta: f64, floor: f64) -> f64 {
    let q = |lf: f64| calib_q(calib, n, beta, lf.exp()).0;
    let lo = MIN_FLOOR.ln().max(-MAX_LOG_CONTRAST / beta);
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
        cand.exp().clamp(MIN_FLOOR, 0.5)
    } else {
        floor
    }
}
