//! Calibrating the observations of a run without ground truth: how sharply each channel's scores
//! should move the forward filter (thesis eq. 4.1), learned per query traversal.
//!
//! **The family.** A frame's evidence from channel k is the log-ratio of each location's score to
//! the frame's best, `ℓ_kj = ln(s_kj / max_i s_ki) ≤ 0`. The calibrated observation is
//! `o_j = max(exp(Σ_k β_k ℓ_kj − max_i Σ_k β_k ℓ_ki), floor)`: one exponent per channel (a
//! channel's weight and sharpness at once; 0 ignores it) and one floor. For one channel this is
//! the filter's own `max(s_j / max, floor')^beta` with `floor' = floor^(1/beta)`. Locations a
//! frame does not list are scored as the filter scores them ([`crate::Unscored`]): at the floor,
//! or at the lowest value the frame lists.
//!
//! **Why not EM.** Baum–Welch ([`crate::learn`]) maximises the likelihood of a model in which
//! consecutive frames are independent given the route. They are not: a camera at 10–20 frames
//! per place sees nearly the same image several frames running, so a wrong match repeats, and
//! the likelihood is best when each frame's evidence is trusted as if it were new. EM then
//! sharpens the observation until the filter follows single-frame matches (on Gardens Point
//! thumbnails, `tests/gardens_point.rs`). Its fit of a *single* frame is not the problem; the
//! number of frames it counts as independent is.
//!
//! **The criterion.** Two parts, both on the query frames alone:
//!
//! 1. *What one frame says.* Given the route's smoothed path `p_t` (the argmax of the
//!    forward–backward posterior under the current calibration), the single-frame exponents
//!    `β¹` and the floor maximise the mean log-probability that a frame's own observation, read
//!    as a distribution over locations (a softmax), puts on the path's place:
//!    `F = mean_t ln(Σ_{|j − p_t| ≤ w} o_tj / Σ_j o_tj)`. This is a proper log score, so it
//!    cannot be gamed by sharpening: a frame whose best match is elsewhere costs
//!    `ln(floor)`-sized terms. A channel that carries nothing gets `β_k = 0`.
//! 2. *How many frames say it.* The composite-likelihood magnitude adjustment (Pauli, Racugno &
//!    Ventura 2011; Ribatet, Cooley & Davison 2012): treating correlated frames as independent
//!    overstates the evidence by the integrated autocorrelation time τ of the per-frame
//!    log-likelihood ratios, so the filter uses `β = β¹ / τ`. τ is measured along the path: for
//!    offsets δ off the path's place, `x_t = l_t(p_t + δ) − l_t(p_t)` is the evidence frame t
//!    gives for being δ locations off; the variance of its sums over blocks of W frames,
//!    divided by W times its variance, is τ (1 for independent frames). The median over δ is
//!    used.
//!
//! The path depends on the calibration and the calibration on the path, so the two alternate
//! from the given parameters for a few rounds, stopping when the path no longer changes. The
//! motion model (**T**, **O**, the jump) is the caller's and is not changed.
//!
//! **Cost.** Each round is one forward–backward pass (O(N · band · T), √T checkpoints) and a
//! coordinate search over a fixed grid, O(grid · Σ_t listed_t · K). Frames are the first
//! `max_frames` of the query traversals, so the cost is bounded by the map and the budget, not
//! by the length of the queries. Sequences run in parallel and are combined in order: the result
//! does not depend on the thread count.

use std::ops::Range;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::learn::{Model, backward_sweep};
use crate::params::{MAX_LOG_CONTRAST, MIN_FLOOR, Params, Unscored};
use crate::runs::QuerySequence;
use crate::{Error, Result};

/// Exponents the search tries: 2^(k/4) for k = −16..=16 (1/16 to 16), and 0 for a channel of
/// several that may carry nothing.
fn beta_grid() -> impl Iterator<Item = f64> {
    (-16..=16).map(|k| 2f64.powf(f64::from(k) / 4.0))
}

/// Floors the search tries, in units of the frame's best observation (after the exponents).
const FLOOR_GRID: [f64; 9] = [1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 1e-4, 1e-6, 1e-9, 1e-12];

/// Offsets δ (in locations, beyond the fit's window) at which τ is measured, at most.
const MAX_TAU_OFFSET: usize = 40;

/// One frame's evidence from one channel: the log-ratio `ℓ_j = ln(s_j / max_i s_i)` of every
/// location it lists (by location id, each once) and the log-ratio of every location it does
/// not list (`rest`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ChannelFrame {
    pub entries: Vec<(u32, f64)>,
    pub rest: f64,
}

impl ChannelFrame {
    /// From an observation `(location, score ≥ 0)` over `n` locations, unlisted ones scored as
    /// `unscored` says. `None` when no score is positive (the frame says nothing).
    pub fn from_scores(observation: &[(u32, f64)], n: usize, unscored: Unscored) -> Option<Self> {
        let max = observation.iter().map(|&(_, s)| s).fold(0.0f64, f64::max);
        if !(max > 0.0 && max.is_finite()) {
            return None;
        }
        let mut entries: Vec<(u32, f64)> = observation
            .iter()
            .map(|&(l, s)| (l, (s / max).ln()))
            .collect();
        entries.sort_by_key(|&(l, _)| l);
        let rest = match unscored {
            _ if entries.len() >= n => 0.0,
            Unscored::Floor => f64::NEG_INFINITY,
            Unscored::LowestKept => entries
                .iter()
                .map(|&(_, v)| v)
                .fold(f64::INFINITY, f64::min),
        };
        Some(ChannelFrame { entries, rest })
    }
}

/// The evidence of one query traversal: per frame, one [`ChannelFrame`] per channel (`None`:
/// the channel says nothing of that frame).
#[derive(Clone, Debug, Default)]
pub struct EvidenceSequence {
    pub traversal: String,
    pub frames: Vec<Vec<Option<ChannelFrame>>>,
}

impl EvidenceSequence {
    /// One channel's evidence from a sequence of observations.
    pub fn from_observations(seq: &QuerySequence, n: usize, unscored: Unscored) -> Self {
        EvidenceSequence {
            traversal: seq.traversal.clone(),
            frames: (0..seq.len())
                .map(|t| vec![ChannelFrame::from_scores(seq.frame(t), n, unscored)])
                .collect(),
        }
    }
}

/// What [`calibrate`] learned.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The exponent of each channel the filter uses, `β¹_k / τ`.
    pub weights: Vec<f64>,
    /// The single-frame exponents `β¹_k`.
    pub single_frame: Vec<f64>,
    /// The floor, relative to the frame's best calibrated observation.
    pub floor: f64,
    /// The evidence's integrated autocorrelation time, in frames (≥ 1).
    pub tau: f64,
    /// The fit `F` of the last round, nats per frame (ln of the share of a frame's observation
    /// on the path's place), and the same for a uniform observation: what the channel adds.
    pub fit: f64,
    pub fit_uniform: f64,
    /// Rounds done, and whether the path stopped changing.
    pub rounds: u32,
    pub converged: bool,
    /// Query sequences and frames calibrated on.
    pub sequences: usize,
    pub frames: u64,
}

impl Calibration {
    /// `params` with this calibration of a single channel: `beta`, the floor before `beta`
    /// (never below [`MIN_FLOOR`]), and no further calibration.
    pub fn filter_params(&self, params: &Params) -> Params {
        let beta = self.weights.first().copied().unwrap_or(1.0).max(1e-6);
        let floor = self.floor.powf(1.0 / beta).max(MIN_FLOOR);
        // beta · ln(1/floor) ≤ ln(1/self.floor) ≤ 27.7, far below MAX_LOG_CONTRAST.
        debug_assert!(beta * (1.0 / floor).ln() <= MAX_LOG_CONTRAST);
        Params {
            beta,
            floor,
            calibrate: None,
            ..params.clone()
        }
    }
}

/// Learns the exponents and the floor of the query traversals' evidence (module docs) under the
/// motion model of `params` over `n` locations split into `routes`.
pub fn calibrate(
    seqs: &[EvidenceSequence],
    routes: &[Range<u32>],
    n: usize,
    params: &Params,
) -> Result<Calibration> {
    params.validate()?;
    let cp = params.calibrate.clone().unwrap_or_default();
    let channels = seqs
        .iter()
        .flat_map(|s| s.frames.iter().map(Vec::len))
        .max()
        .unwrap_or(0);
    if channels == 0 {
        return Err(Error::Learn {
            problem: "no query frames to calibrate on".to_owned(),
        });
    }
    let prepared: Vec<Prepared> = within_budget(seqs, cp.max_frames as usize)
        .into_iter()
        .map(|(s, len)| Prepared::new(s, len, channels, n))
        .collect::<Result<_>>()?;
    let frames: u64 = prepared.iter().map(|p| p.frames.len() as u64).sum();
    if frames == 0 {
        return Err(Error::Learn {
            problem: "no query frames to calibrate on".to_owned(),
        });
    }
    let motion = params
        .observation_band()?
        .compose(&params.transition_band()?);
    let route_of = RouteIndex::new(routes, n)?;
    let mut betas = vec![params.beta / channels as f64; channels];
    let mut floor = params.floor.powf(params.beta).clamp(FLOOR_GRID[8], 1.0);
    let mut paths: Vec<Vec<u32>> = Vec::new();
    let mut last = None;
    let mut rounds = 0;
    let mut converged = false;
    while rounds < cp.iterations {
        let model = Model {
            band: motion.clone(),
            jump: params.jump,
            beta: 1.0,
            floor,
            unscored: params.unscored,
        };
        let new_paths = prepared
            .par_iter()
            .map(|p| p.smoothed_path(&betas, routes, n, &model))
            .collect::<Result<Vec<_>>>()?;
        rounds += 1;
        if new_paths == paths {
            converged = true;
            break;
        }
        paths = new_paths;
        let fit = Fit::new(&prepared, &paths, &route_of, cp.window as usize);
        let (single, fl, value) = fit.search(&betas, floor);
        let tau = evidence_tau(
            &prepared,
            &paths,
            &single,
            &route_of,
            cp.tau_window as usize,
        )
        .max(1.0);
        betas = single.iter().map(|b| b / tau).collect();
        floor = fl;
        last = Some((single, value, fit.uniform(), tau));
    }
    let Some((single_frame, fit, fit_uniform, tau)) = last else {
        return Err(Error::Learn {
            problem: "the calibration made no round".to_owned(),
        });
    };
    Ok(Calibration {
        weights: betas,
        single_frame,
        floor,
        tau,
        fit,
        fit_uniform,
        rounds,
        converged,
        sequences: prepared.len(),
        frames,
    })
}

/// The first frames of each sequence, `budget` in all, shared in sequence order.
fn within_budget(seqs: &[EvidenceSequence], budget: usize) -> Vec<(&EvidenceSequence, usize)> {
    let mut left = budget;
    seqs.iter()
        .map(|s| {
            let take = s.frames.len().min(left);
            left -= take;
            (s, take)
        })
        .filter(|&(_, take)| take > 0)
        .collect()
}

/// Which route each location is on.
struct RouteIndex {
    routes: Vec<Range<usize>>,
}

impl RouteIndex {
    fn new(routes: &[Range<u32>], n: usize) -> Result<RouteIndex> {
        let routes: Vec<Range<usize>> = routes
            .iter()
            .map(|r| r.start as usize..r.end as usize)
            .collect();
        if routes.last().map(|r| r.end) != Some(n) {
            return Err(Error::BadRoutes {
                problem: format!("the routes do not cover the map's {n} locations"),
            });
        }
        Ok(RouteIndex { routes })
    }

    /// The route holding location `j`.
    fn of(&self, j: usize) -> Range<usize> {
        let k = self.routes.partition_point(|r| r.end <= j);
        self.routes.get(k).cloned().unwrap_or(0..0)
    }
}

/// One frame's channels on the union of the locations they list: `values[i * K + k]` is
/// channel k's log-ratio at `locs[i]` (its `rest` where it does not list it); `unlisted`
/// locations are listed by none.
struct PreparedFrame {
    locs: Vec<u32>,
    values: Vec<f64>,
    rests: Vec<f64>,
    unlisted: usize,
}

/// A sequence's frames prepared once for every candidate calibration.
struct Prepared {
    traversal: String,
    channels: usize,
    frames: Vec<Option<PreparedFrame>>,
}

impl Prepared {
    fn new(s: &EvidenceSequence, len: usize, channels: usize, n: usize) -> Result<Prepared> {
        let frames = s.frames[..len]
            .iter()
            .enumerate()
            .map(|(t, f)| prepare_frame(f, channels, n).map_err(|p| bad_frame(&s.traversal, t, p)))
            .collect::<Result<_>>()?;
        Ok(Prepared {
            traversal: s.traversal.clone(),
            channels,
            frames,
        })
    }

    /// The fused log-observation `L_j = Σ_k β_k ℓ_kj` of frame `t` at its listed locations
    /// (into `out`) and at the others (returned, the lowest listed value: see module docs).
    fn fused(&self, t: usize, betas: &[f64], out: &mut Vec<f64>) -> Option<f64> {
        let f = self.frames.get(t)?.as_ref()?;
        out.clear();
        out.extend(f.values.chunks_exact(self.channels).map(|v| {
            v.iter()
                .zip(betas)
                .map(|(x, b)| if *b == 0.0 { 0.0 } else { b * x })
                .sum::<f64>()
        }));
        if f.unlisted == 0 {
            return Some(f64::NAN);
        }
        // Unlisted by every channel: at the floor if a weighed channel scores its unlisted
        // locations so ([`Unscored::Floor`]), else the lowest listed value, as the filter's
        // [`Unscored::LowestKept`] does.
        let rest: f64 = f
            .rests
            .iter()
            .zip(betas)
            .map(|(r, b)| if *b == 0.0 { 0.0 } else { b * r })
            .sum();
        Some(if rest == f64::NEG_INFINITY {
            rest
        } else {
            out.iter().copied().fold(f64::INFINITY, f64::min)
        })
    }

    /// The argmax of each frame's smoothed posterior under the fused observation of `betas`.
    fn smoothed_path(
        &self,
        betas: &[f64],
        routes: &[Range<u32>],
        n: usize,
        model: &Model,
    ) -> Result<Vec<u32>> {
        let mut obs: Vec<Vec<(u32, f64)>> = Vec::with_capacity(self.frames.len());
        let mut fused = Vec::new();
        for (t, f) in self.frames.iter().enumerate() {
            match (f, self.fused(t, betas, &mut fused)) {
                (Some(f), Some(_)) => {
                    let max = fused.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    obs.push(
                        f.locs
                            .iter()
                            .zip(&fused)
                            .map(|(&l, &v)| {
                                (
                                    l,
                                    if max.is_finite() {
                                        (v - max).exp()
                                    } else {
                                        1.0
                                    },
                                )
                            })
                            .collect(),
                    );
                }
                _ => obs.push(Vec::new()),
            }
        }
        let seq = QuerySequence::new(self.traversal.clone(), &obs);
        let mut path = vec![0u32; seq.len()];
        backward_sweep(&seq, routes, n, model, |step| {
            let mut best = (f64::NEG_INFINITY, 0u32);
            for (j, (a, b)) in step.alpha_t.iter().zip(step.beta).enumerate() {
                let v = a * b;
                if v > best.0 {
                    best = (v, j as u32);
                }
            }
            if let Some(p) = path.get_mut(step.frame_index) {
                *p = best.1;
            }
        })?;
        Ok(path)
    }
}

fn bad_frame(traversal: &str, t: usize, problem: String) -> Error {
    Error::Learn {
        problem: format!("`{traversal}` frame {t}: {problem}"),
    }
}

/// The union of a frame's channels' locations, each channel's value at each.
fn prepare_frame(
    f: &[Option<ChannelFrame>],
    channels: usize,
    n: usize,
) -> std::result::Result<Option<PreparedFrame>, String> {
    let present: Vec<(usize, &ChannelFrame)> = f
        .iter()
        .enumerate()
        .filter_map(|(k, c)| c.as_ref().map(|c| (k, c)))
        .collect();
    if present.is_empty() {
        return Ok(None);
    }
    let mut locs: Vec<u32> = Vec::new();
    for (_, c) in &present {
        for w in c.entries.windows(2) {
            if w[0].0 >= w[1].0 {
                return Err(format!(
                    "locations must be listed once each, in id order ({} then {})",
                    w[0].0, w[1].0
                ));
            }
        }
        if let Some(&(l, _)) = c
            .entries
            .iter()
            .find(|&&(l, v)| l as usize >= n || v > 1e-9 || v.is_nan())
        {
            return Err(format!(
                "location {l}: ids must be below {n} and log-ratios at most 0"
            ));
        }
        locs.extend(c.entries.iter().map(|&(l, _)| l));
    }
    locs.sort_unstable();
    locs.dedup();
    // A channel absent from the frame says nothing: 0 everywhere.
    let mut rests = vec![0.0; channels];
    let mut values = vec![0.0; locs.len() * channels];
    for (k, c) in &present {
        rests[*k] = c.rest;
        let mut e = c.entries.iter().peekable();
        for (i, &l) in locs.iter().enumerate() {
            values[i * channels + k] = match e.peek() {
                Some(&&(el, v)) if el == l => {
                    e.next();
                    v
                }
                _ => c.rest,
            };
        }
    }
    Ok(Some(PreparedFrame {
        unlisted: n - locs.len(),
        locs,
        values,
        rests,
    }))
}

/// The single-frame fit along fixed paths (criterion part 1).
struct Fit<'a> {
    prepared: &'a [Prepared],
    /// Per sequence, per frame: the locations within the window of the path's place (inside
    /// its route), as indices into the frame's `locs`, and how many unlisted ones the window
    /// holds.
    windows: Vec<Vec<(Vec<usize>, usize)>>,
}

impl<'a> Fit<'a> {
    fn new(prepared: &'a [Prepared], paths: &[Vec<u32>], routes: &RouteIndex, w: usize) -> Fit<'a> {
        let windows = prepared
            .iter()
            .zip(paths)
            .map(|(p, path)| {
                p.frames
                    .iter()
                    .zip(path)
                    .map(|(f, &at)| {
                        let Some(f) = f else {
                            return (Vec::new(), 0);
                        };
                        let r = routes.of(at as usize);
                        let lo = (at as usize).saturating_sub(w).max(r.start);
                        let hi = (at as usize + w + 1).min(r.end);
                        let mut listed = Vec::new();
                        for j in lo..hi {
                            if let Ok(i) = f.locs.binary_search(&(j as u32)) {
                                listed.push(i);
                            }
                        }
                        let unlisted = (hi - lo) - listed.len();
                        (listed, unlisted)
                    })
                    .collect()
            })
            .collect();
        Fit { prepared, windows }
    }

    /// F of a uniform observation: the window's share of the map, on average.
    fn uniform(&self) -> f64 {
        let mut total = 0.0;
        let mut count = 0usize;
        for (p, ws) in self.prepared.iter().zip(&self.windows) {
            for (f, (listed, unlisted)) in p.frames.iter().zip(ws) {
                if let Some(f) = f {
                    let n = (f.locs.len() + f.unlisted) as f64;
                    total += ((listed.len() + unlisted) as f64 / n).ln();
                    count += 1;
                }
            }
        }
        if count == 0 {
            0.0
        } else {
            total / count as f64
        }
    }

    /// F of `betas` and `floor` (module docs): mean ln of the window's share of each frame's
    /// calibrated observation. −∞ when every exponent is 0.
    fn value(&self, betas: &[f64], floor: f64) -> f64 {
        if betas.iter().all(|b| *b == 0.0) {
            return f64::NEG_INFINITY;
        }
        let lf = floor.ln();
        let parts: Vec<(f64, usize)> = self
            .prepared
            .par_iter()
            .zip(&self.windows)
            .map(|(p, ws)| {
                let mut fused = Vec::new();
                let mut total = 0.0;
                let mut count = 0usize;
                for (t, (listed, unlisted)) in ws.iter().enumerate() {
                    let Some(rest) = p.fused(t, betas, &mut fused) else {
                        continue;
                    };
                    let unl = p.frames[t].as_ref().map_or(0, |f| f.unlisted);
                    let max = fused.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    if !max.is_finite() {
                        continue;
                    }
                    let o = |v: f64| (v - max).max(lf).exp();
                    let all: f64 = fused.iter().map(|&v| o(v)).sum::<f64>()
                        + if unl > 0 { unl as f64 * o(rest) } else { 0.0 };
                    let near: f64 = listed.iter().map(|&i| o(fused[i])).sum::<f64>()
                        + if *unlisted > 0 {
                            *unlisted as f64 * o(rest)
                        } else {
                            0.0
                        };
                    if near > 0.0 && all > 0.0 {
                        total += (near / all).ln();
                        count += 1;
                    }
                }
                (total, count)
            })
            .collect();
        let (total, count) = parts
            .iter()
            .fold((0.0, 0usize), |(a, c), (t, k)| (a + t, c + k));
        if count == 0 {
            f64::NEG_INFINITY
        } else {
            total / count as f64
        }
    }

    /// Coordinate ascent over the grid from `start` (each exponent, then the floor, in turn,
    /// until a sweep changes nothing): the single-frame exponents, the floor and their F.
    fn search(&self, start: &[f64], start_floor: f64) -> (Vec<f64>, f64, f64) {
        let k = start.len();
        let snap = |b: f64| {
            beta_grid()
                .min_by(|x, y| {
                    (x.ln() - b.max(1e-9).ln())
                        .abs()
                        .total_cmp(&(y.ln() - b.max(1e-9).ln()).abs())
                })
                .unwrap_or(1.0)
        };
        let mut betas: Vec<f64> = start
            .iter()
            .map(|&b| if b == 0.0 { 0.0 } else { snap(b) })
            .collect();
        let mut floor = FLOOR_GRID
            .iter()
            .copied()
            .min_by(|x, y| {
                (x.ln() - start_floor.ln())
                    .abs()
                    .total_cmp(&(y.ln() - start_floor.ln()).abs())
            })
            .unwrap_or(1e-2);
        let mut best = self.value(&betas, floor);
        for _ in 0..8 {
            let mut changed = false;
            for c in 0..k {
                let zero = (k > 1).then_some(0.0);
                for b in zero.into_iter().chain(beta_grid()) {
                    let mut cand = betas.clone();
                    cand[c] = b;
                    let v = self.value(&cand, floor);
                    if v > best + 1e-12 {
                        (best, betas, changed) = (v, cand, true);
                    }
                }
            }
            for f in FLOOR_GRID {
                let v = self.value(&betas, f);
                if v > best + 1e-12 {
                    (best, floor, changed) = (v, f, true);
                }
            }
            if !changed {
                break;
            }
        }
        (betas, floor, best)
    }
}

/// The integrated autocorrelation time of the evidence along the paths (criterion part 2): the
/// median over offsets δ of Σ_windows (Σ x̃)² / (windows · W · var x), where
/// `x_t = L_t(p_t + δ) − L_t(p_t)` with `L` fused by `betas` (unfloored), x̃ its deviation from
/// the mean, and windows of W consecutive frames of one sequence.
fn evidence_tau(
    prepared: &[Prepared],
    paths: &[Vec<u32>],
    betas: &[f64],
    routes: &RouteIndex,
    w: usize,
) -> f64 {
    let longest = prepared.iter().map(|p| p.frames.len()).max().unwrap_or(0);
    let w = w.min(longest / 2).max(2);
    let mut taus = Vec::new();
    let offsets: Vec<i64> = (3..=MAX_TAU_OFFSET as i64).flat_map(|d| [d, -d]).collect();
    for &d in &offsets {
        let mut sums = 0.0;
        let mut windows = 0usize;
        let mut xs_all: Vec<Vec<f64>> = Vec::new();
        for (p, path) in prepared.iter().zip(paths) {
            let mut fused = Vec::new();
            let mut xs = Vec::with_capacity(path.len());
            for (t, &at) in path.iter().enumerate() {
                let Some(rest) = p.fused(t, betas, &mut fused) else {
                    continue;
                };
                let Some(f) = p.frames[t].as_ref() else {
                    continue;
                };
                let r = routes.of(at as usize);
                if r.len() < 2 * d.unsigned_abs() as usize {
                    continue;
                }
                let to = (i64::from(at) + d).clamp(r.start as i64, r.end as i64 - 1) as u32;
                let value = |j: u32| match f.locs.binary_search(&j) {
                    Ok(i) => fused[i],
                    Err(_) => rest,
                };
                let x = value(to) - value(at);
                if x.is_finite() {
                    xs.push(x);
                }
            }
            xs_all.push(xs);
        }
        let count: usize = xs_all.iter().map(Vec::len).sum();
        if count < 2 * w {
            continue;
        }
        let mean = xs_all.iter().flatten().sum::<f64>() / count as f64;
        let var = xs_all
            .iter()
            .flatten()
            .map(|x| (x - mean).powi(2))
            .sum::<f64>()
            / count as f64;
        if var <= 1e-18 {
            continue;
        }
        for xs in &xs_all {
            if xs.len() < w {
                continue;
            }
            let mut s: f64 = xs[..w].iter().map(|x| x - mean).sum();
            sums += s * s;
            windows += 1;
            for i in w..xs.len() {
                s += (xs[i] - mean) - (xs[i - w] - mean);
                sums += s * s;
                windows += 1;
            }
        }
        if windows > 0 {
            taus.push(sums / windows as f64 / (w as f64 * var));
        }
    }
    if taus.is_empty() {
        return 1.0;
    }
    taus.sort_by(f64::total_cmp);
    let m = taus.len();
    if m % 2 == 1 {
        taus[m / 2]
    } else {
        0.5 * (taus[m / 2 - 1] + taus[m / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channel_frames_are_ratios_to_the_best_with_the_lowest_kept_for_the_rest() {
        let c = ChannelFrame::from_scores(&[(3, 0.5), (1, 2.0)], 5, Unscored::LowestKept).unwrap();
        assert_eq!(c.entries, vec![(1, 0.0), (3, 0.25f64.ln())]);
        assert_eq!(c.rest, 0.25f64.ln());
        let f = ChannelFrame::from_scores(&[(3, 0.5), (1, 2.0)], 5, Unscored::Floor).unwrap();
        assert_eq!(f.rest, f64::NEG_INFINITY);
        assert!(ChannelFrame::from_scores(&[(0, 0.0)], 5, Unscored::Floor).is_none());
        let all = ChannelFrame::from_scores(&[(0, 1.0), (1, 1.0)], 2, Unscored::Floor).unwrap();
        assert_eq!(all.rest, 0.0);
    }

    #[test]
    fn tau_of_repeated_frames_is_their_repetition() {
        // Evidence whose every value repeats for 4 frames running (independent between blocks):
        // τ ≈ 4.
        let n = 100u32;
        let mut state = 0x9e3779b97f4a7c15u64;
        let mut rand = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut frames = Vec::new();
        let mut block: Vec<f64> = Vec::new();
        for t in 0..400u32 {
            if t % 4 == 0 {
                block = (0..n).map(|_| -3.0 * rand()).collect();
            }
            let entries = (0..n).map(|j| (j, block[j as usize])).collect();
            frames.push(vec![Some(ChannelFrame { entries, rest: 0.0 })]);
        }
        let seq = EvidenceSequence {
            traversal: "q".into(),
            frames,
        };
        let prepared = vec![Prepared::new(&seq, 400, 1, n as usize).unwrap()];
        let paths = vec![vec![50u32; 400]];
        let routes = RouteIndex::new(std::slice::from_ref(&(0..n)), n as usize).unwrap();
        let tau = evidence_tau(&prepared, &paths, &[1.0], &routes, 20);
        assert!((tau - 4.0).abs() < 0.8, "tau {tau}");
        let single: Vec<Vec<Option<ChannelFrame>>> = (0..400)
            .map(|_| {
                let entries = (0..n).map(|j| (j, -3.0 * rand())).collect();
                vec![Some(ChannelFrame { entries, rest: 0.0 })]
            })
            .collect();
        let seq = EvidenceSequence {
            traversal: "q".into(),
            frames: single,
        };
        let prepared = vec![Prepared::new(&seq, 400, 1, n as usize).unwrap()];
        let tau = evidence_tau(&prepared, &paths, &[1.0], &routes, 20);
        assert!((tau - 1.0).abs() < 0.3, "tau {tau}");
    }
}
