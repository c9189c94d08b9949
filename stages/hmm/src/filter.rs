//! The forward filter of thesis eq. 4.1, one observation at a time.

use std::ops::Range;

use larc_schemas::location_index::LocationCatalog;

use crate::band::{BandedMatrix, sum};
use crate::params::{Params, Unscored};
use crate::{Error, Result};

/// Beliefs below this are set to 0 after each step. Far below anything that matters, and it
/// keeps every later product a normal float: subnormal arithmetic would slow a step a
/// hundredfold on x86.
pub const FLUSH: f64 = 1e-200;
/// Band weights below this count as zero (with [`FLUSH`], no product is ever subnormal).
pub(crate) const MIN_WEIGHT: f64 = 1e-30;
/// Output locations per block: the block's intermediate belief stays in L1 cache.
const BLOCK: usize = 2048;
/// Most frames [`ForwardFilter::predict_frames`] predicts across (5.5 minutes of a 30 Hz camera).
/// A gap is a prediction of k steps, each O(N · band), so the cap bounds what one gap costs.
pub const MAX_PREDICT_FRAMES: u64 = 10_000;

/// The recursive belief update P(L|O_t) = α · O_t ∘ (**O** **T** P(L|O_{t−1})), thesis eq. 4.1,
/// over one map of one or more routes (block-diagonal **O** and **T**: no move crosses from one
/// route to another; only the `jump` term reaches every location).
///
/// Each step costs O(N · band) and allocates nothing once the filter has seen its largest
/// observation. Beliefs are f64 and normalised every step, so thousands of steps are safe.
///
/// **Observations.** An observation is sparse: `(location, score)` pairs, every other location
/// scoring 0. Scores are calibrated relative to the step's best score `m`:
/// `o_i = max(s_i / m, floor)^beta`, so a location that scores 0 (or less than `floor · m`)
/// still keeps `floor^beta` of the best location's weight, and the posterior never collapses.
/// An empty or all-zero observation is uniform: the step is a prediction only.
///
/// **Unscored locations.** With [`Unscored::Floor`] (the thesis) a location the observation does
/// not list scores 0. With [`Unscored::LowestKept`], when the observation lists fewer than all
/// N locations (a top-K truncation), every unlisted location scores the lowest listed score:
/// what the truncation dropped scored at most that, and the floor alone would rank it below
/// locations the scorer kept.
#[derive(Clone, Debug)]
pub struct ForwardFilter {
    routes: Vec<Range<usize>>,
    n: usize,
    transition: BandedMatrix,
    observation: BandedMatrix,
    jump: f64,
    floor: f64,
    beta: f64,
    unscored: Unscored,
    p: Vec<f64>,
    next: Vec<f64>,
    tmp: Vec<f64>,
    gains: Vec<(u32, f64)>,
    seen: Vec<u32>,
    stamp: u32,
    log_evidence: f64,
    log_normaliser: f64,
    obs_total: f64,
    steps: u64,
}

impl ForwardFilter {
    /// A filter over the locations of `catalog`, its routes taken from
    /// [`LocationCatalog::routes`], starting from the uniform belief.
    pub fn new(catalog: &LocationCatalog, params: &Params) -> Result<ForwardFilter> {
        let routes = catalog.routes();
        ForwardFilter::with_routes(&routes, catalog.len(), params)
    }

    /// A filter over `n` locations split into `routes`: consecutive id ranges that start at 0,
    /// are not empty and cover `0..n`.
    pub fn with_routes(routes: &[Range<u32>], n: usize, params: &Params) -> Result<ForwardFilter> {
        params.validate()?;
        ForwardFilter::from_bands(
            routes,
            n,
            params.transition_band()?,
            params.observation_band()?,
            params.jump,
            params.floor,
            params.beta,
        )
        .map(|f| f.with_unscored(params.unscored))
    }

    /// A filter from bands directly (learned models and tests).
    pub(crate) fn from_bands(
        routes: &[Range<u32>],
        n: usize,
        transition: BandedMatrix,
        observation: BandedMatrix,
        jump: f64,
        floor: f64,
        beta: f64,
    ) -> Result<ForwardFilter> {
        if n == 0 {
            return Err(Error::EmptyMap);
        }
        if n > u32::MAX as usize {
            return Err(Error::BadRoutes {
                problem: format!("{n} locations; at most {} are supported", u32::MAX),
            });
        }
        let mut expected = 0u32;
        for (k, r) in routes.iter().enumerate() {
            if r.start != expected || r.end <= r.start {
                return Err(Error::BadRoutes {
                    problem: format!(
                        "route {k} is {}..{}; routes must be consecutive, non-empty id ranges starting at 0 (expected one starting at {expected})",
                        r.start, r.end
                    ),
                });
            }
            expected = r.end;
        }
        if expected as usize != n {
            return Err(Error::BadRoutes {
                problem: format!("the routes cover 0..{expected} but the map has {n} locations"),
            });
        }
        // Longest source window of an output block (see `BandedMatrix::source_window`).
        let (o_min, o_max) = observation.shifts();
        let tmp_len = (BLOCK
            + (o_max - o_min) as usize
            + o_min.unsigned_abs() as usize
            + o_max.unsigned_abs() as usize
            + 2)
        .min(n);
        let mut f = ForwardFilter {
            routes: routes
                .iter()
                .map(|r| r.start as usize..r.end as usize)
                .collect(),
            n,
            transition: drop_tiny(transition),
            observation: drop_tiny(observation),
            jump,
            floor,
            beta,
            unscored: Unscored::Floor,
            p: vec![0.0; n],
            next: vec![0.0; n],
            tmp: vec![0.0; tmp_len],
            gains: Vec::new(),
            seen: vec![0; n],
            stamp: 0,
            log_evidence: 0.0,
            log_normaliser: 0.0,
            obs_total: 0.0,
            steps: 0,
        };
        f.reset();
        Ok(f)
    }

    /// The same filter with unlisted locations scored by `unscored` (see the type's docs).
    pub fn with_unscored(mut self, unscored: Unscored) -> ForwardFilter {
        self.unscored = unscored;
        self
    }

    /// Back to the uniform belief P_0, as at construction.
    pub fn reset(&mut self) {
        self.p.fill(1.0 / self.n as f64);
        self.steps = 0;
        self.log_evidence = 0.0;
        self.log_normaliser = 0.0;
    }

    /// Number of locations N.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Never true: a filter has at least one location.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The routes, as location id ranges.
    pub fn routes(&self) -> &[Range<usize>] {
        &self.routes
    }

    /// The current belief, summing to 1.
    pub fn posterior(&self) -> &[f64] {
        &self.p
    }

    /// Steps since the last reset.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// ln P(O_t | O_1..O_{t−1}) of the last step, with the observation read as a distribution
    /// over locations (the calibrated scores normalised to sum to 1): how well the prediction
    /// agreed with what was seen. It is `−ln N` for an uninformative step; a run of values far
    /// below that says the robot is not where the belief thinks, or not on the map at all.
    pub fn log_evidence(&self) -> f64 {
        self.log_evidence
    }

    /// ln of the last step's normaliser: Σ_i o_i · prediction_i, with the calibrated
    /// observation in units of the floor (an unscored location has o = 1).
    pub(crate) fn log_normaliser(&self) -> f64 {
        self.log_normaliser
    }

    /// Σ_i o_i of the last step's calibrated observation, in units of the floor.
    pub(crate) fn observation_total(&self) -> f64 {
        self.obs_total
    }

    /// How far one step moves belief, in locations: the largest shift of **O**·**T**.
    pub(crate) fn reach(&self) -> u64 {
        let (t0, t1) = self.transition.shifts();
        let (o0, o1) = self.observation.shifts();
        (t0 + o0).unsigned_abs().max((t1 + o1).unsigned_abs())
    }

    /// Replaces the belief (forward–backward restarts from its checkpoints).
    pub(crate) fn set_posterior(&mut self, p: &[f64]) {
        self.p.copy_from_slice(p);
    }

    /// The calibrated observation relative to the floor, `(location, gain > 1)`.
    pub(crate) fn calibrated(&mut self, observation: &[(u32, f64)]) -> Result<&[(u32, f64)]> {
        self.calibrate(observation)?;
        Ok(&self.gains)
    }

    /// One step of eq. 4.1: predict with **O**·**T** (and the jump), weigh by the observation,
    /// normalise. `observation` lists `(location, score)` pairs, each location at most once;
    /// scores must be finite and not negative. Returns the new belief.
    pub fn step(&mut self, observation: &[(u32, f64)]) -> Result<&[f64]> {
        let obs_total = self.calibrate(observation)?;
        let predicted = self.predict();
        let mut z = predicted;
        for &(i, g) in &self.gains {
            if let Some(v) = self.next.get_mut(i as usize) {
                z += *v * (g - 1.0);
                *v *= g;
            }
        }
        // z ≥ the predicted mass (every gain is ≥ 1) and the prediction keeps the mass of a
        // normalised belief, so z is about 1 or more; the guard is for a defect elsewhere.
        if !(z > 0.0 && z.is_finite()) {
            return Err(Error::Numerical {
                problem: format!("step {} normaliser is {z}", self.steps + 1),
            });
        }
        normalise_into(&self.next, z, &mut self.p);
        self.log_normaliser = z.ln();
        self.obs_total = obs_total;
        self.log_evidence = self.log_normaliser - obs_total.ln();
        self.steps += 1;
        Ok(&self.p)
    }

    /// Predicts across `k` frames that were never observed (lost in transport, or skipped by a
    /// consumer that takes only the newest frame): `k` times p ← (1 − jump) **T** p + jump · u,
    /// renormalised, with no observation and no **O** (**O** spreads an observation over
    /// neighbouring locations, and these frames have none). The next [`step`](Self::step) then
    /// moves the belief as far as `k + 1` frames of motion take it, where one step alone would
    /// leave it `k` frames behind the robot. The step count and the evidence are unchanged.
    ///
    /// **Route ends.** Here, mass that **T** moves past either end of a route leaves the map
    /// (the rest is renormalised) instead of landing on the end as in a step. Over many unseen
    /// frames, clamping would pile onto a route's last location the mass of every location
    /// within `k` of it — including the floor every location keeps — and a forward-only **T**
    /// holds it there, so the end would outweigh what the next observations show.
    ///
    /// Before the first observation the belief is the uniform P_0 (the robot could be anywhere)
    /// and frames that passed change nothing: the prediction is skipped.
    ///
    /// Costs O(k · N · band); `k` is capped at [`MAX_PREDICT_FRAMES`].
    pub fn predict_frames(&mut self, k: u64) {
        if self.steps == 0 {
            return;
        }
        let k = k.min(MAX_PREDICT_FRAMES);
        for _ in 0..k {
            let keep = 1.0 - self.jump;
            let jump_mass = self.jump / self.n as f64;
            self.next.fill(jump_mass);
            for r in &self.routes {
                let (p, next) = (&self.p[r.clone()], &mut self.next[r.clone()]);
                let nr = r.len() as i64;
                for (b, &w) in self.transition.weights().iter().enumerate() {
                    let shift = self.transition.start() + b as i64;
                    // next[i + shift] += keep · w · p[i] for i and i + shift inside the route.
                    let lo = (-shift).clamp(0, nr) as usize;
                    let hi = (nr - shift).clamp(0, nr) as usize;
                    if w == 0.0 || lo >= hi {
                        continue;
                    }
                    let to = (lo as i64 + shift) as usize;
                    for (d, &v) in next[to..to + (hi - lo)].iter_mut().zip(&p[lo..hi]) {
                        *d += keep * w * v;
                    }
                }
            }
            let total = sum(&self.next);
            if !(total > 0.0 && total.is_finite()) {
                // Everything left the map (a robot parked at a route's end, k beyond its stay
                // probability's reach): keep the belief rather than invent one.
                return;
            }
            normalise_into(&self.next, total, &mut self.p);
        }
    }

    /// Validates the observation and fills `gains` with the calibrated observation relative to
    /// the floor (`(s / (floor·m))^beta`, only where above 1). Returns the sum of the calibrated
    /// observation over all locations, in the same units.
    fn calibrate(&mut self, observation: &[(u32, f64)]) -> Result<f64> {
        self.stamp = self.stamp.wrapping_add(1);
        if self.stamp == 0 {
            self.seen.fill(0);
            self.stamp = 1;
        }
        let mut max = 0.0f64;
        for &(loc, s) in observation {
            let Some(seen) = self.seen.get_mut(loc as usize) else {
                return Err(Error::BadObservation {
                    location: loc,
                    problem: format!("the map has {} locations (ids 0..{})", self.n, self.n),
                });
            };
            if *seen == self.stamp {
                return Err(Error::BadObservation {
                    location: loc,
                    problem: "the location appears twice in one observation".to_owned(),
                });
            }
            *seen = self.stamp;
            if !(s.is_finite() && s >= 0.0) {
                return Err(Error::BadObservation {
                    location: loc,
                    problem: format!("score {s} is not a finite, non-negative number"),
                });
            }
            max = max.max(s);
        }
        self.gains.clear();
        let mut total = self.n as f64;
        if max > 0.0 {
            let floor = self.step_floor(observation, max);
            for &(loc, s) in observation {
                // s / max first: exact for subnormal scores, where floor · max could underflow.
                let r = s / max;
                if r > floor {
                    let g = if self.beta == 1.0 {
                        r / floor
                    } else {
                        (r / floor).powf(self.beta)
                    };
                    self.gains.push((loc, g));
                    total += g - 1.0;
                }
            }
        }
        Ok(total)
    }

    /// The relative score every unlisted location has in this step: the floor, or with
    /// [`Unscored::LowestKept`] the lowest listed score when some location is unlisted (never
    /// below the floor). Gains are relative to it, so unlisted locations keep a gain of 1.
    fn step_floor(&self, observation: &[(u32, f64)], max: f64) -> f64 {
        if self.unscored == Unscored::Floor || observation.len() >= self.n {
            return self.floor;
        }
        let lowest = observation
            .iter()
            .map(|&(_, s)| s / max)
            .fold(f64::INFINITY, f64::min);
        lowest.max(self.floor)
    }

    /// `next = O ((1 − jump) T p + jump · u)` route by route; returns Σ next.
    fn predict(&mut self) -> f64 {
        let ForwardFilter {
            routes,
            n,
            transition,
            observation,
            jump,
            p,
            next,
            tmp,
            ..
        } = self;
        let keep = 1.0 - *jump;
        let jump_mass = *jump / *n as f64;
        let mut total = 0.0;
        for r in routes.iter() {
            let nr = r.len();
            let p_r = &p[r.clone()];
            let next_r = &mut next[r.clone()];
            let mut k0 = 0;
            while k0 < nr {
                let k1 = (k0 + BLOCK).min(nr);
                let out = &mut next_r[k0..k1];
                if observation.is_identity() {
                    out.fill(jump_mass);
                    transition.gather(keep, nr, p_r, 0, out, k0);
                } else {
                    let (s0, s1) = observation.source_window(nr, k0, k1);
                    let mid = &mut tmp[..s1 - s0];
                    mid.fill(jump_mass);
                    transition.gather(keep, nr, p_r, 0, mid, s0);
                    out.fill(0.0);
                    observation.gather(1.0, nr, mid, s0, out, k0);
                }
                total += sum(out);
                k0 = k1;
            }
        }
        total
    }
}

/// `dst = src / z`, with beliefs below [`FLUSH`] set to 0. The input is clamped before the
/// multiplication so that no subnormal is ever produced, even in the lanes that are discarded.
fn normalise_into(src: &[f64], z: f64, dst: &mut [f64]) {
    let inv = 1.0 / z;
    let lim = FLUSH * z;
    for (d, &s) in dst.iter_mut().zip(src) {
        let v = s.max(lim) * inv;
        *d = if s < lim { 0.0 } else { v };
    }
}

fn drop_tiny(b: BandedMatrix) -> BandedMatrix {
    if b.weights().iter().all(|w| *w == 0.0 || *w >= MIN_WEIGHT) {
        return b;
    }
    let w: Vec<f64> = b
        .weights()
        .iter()
        .map(|w| if *w < MIN_WEIGHT { 0.0 } else { *w })
        .collect();
    let s: f64 = w.iter().sum();
    BandedMatrix::from_parts(w.iter().map(|w| w / s).collect(), b.start())
}
