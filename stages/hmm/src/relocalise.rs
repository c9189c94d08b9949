//! Is the robot still where the belief says it is? Detecting a lost filter (a kidnapped or
//! restarted robot) from the observations alone, and finding the robot again.
//!
//! With the thesis' HMM (eq. 4.1) and no jump term, a belief that has settled on the wrong
//! place never leaves it: the transition model gives no mass to where the robot really is, and
//! every observation is multiplied into a prediction that is zero there. The observations say
//! so, if something else predicts them better.
//!
//! That something is a filter started afresh from the uniform belief — the robot could be
//! anywhere. One is started at every frame that fits the uniform belief better than the main
//! filter's prediction (a surprise: what a move looks like on its first frame), and at least
//! every [`FRESH_EVERY`] frames (a move whose first frames still fit, as where two places look
//! alike); each runs for [`FRESH_FOR`] frames, at most [`MAX_FRESH`] at once (the oldest goes
//! first), so that whenever the robot was moved, one of them started soon after it. Each filter's
//! [`ForwardFilter::log_evidence`] is ln P(O_t | O_<t) under its own prediction, so for a fresh
//! filter started at frame τ
//!
//! `S_t = Σ_{τ ≤ s ≤ t} ln P_fresh(O_s | O_τ..O_{s−1}) − ln P_main(O_s | O_<s)`
//!
//! is the log-likelihood ratio of "the robot was put somewhere at frame τ" against "it is where
//! the filter has it", over the frames since τ (a CUSUM over candidate change points, one per
//! fresh filter). While the main filter is right, a fresh one starts behind it (it knows
//! nothing yet) and, once it has localised, predicts no better: its `S` stays below 0. When the
//! main filter is wrong, a fresh filter that has localised since the move predicts every frame
//! better, and when its `S` exceeds a threshold in nats it becomes the belief — already
//! localised, so the estimate is right at once.
//!
//! **The threshold** is a false-alarm rate: under a correct model, Page's CUSUM with threshold
//! `h` raises a false alarm at most once per about `e^h` frames (Lorden 1971). The default,
//! ln 10⁴ ≈ 9.2, is once per 10,000 frames — 8 minutes of a 20 Hz camera — before the model's
//! own errors (neighbouring frames correlate, so the evidence is overstated) make it more
//! often. Jeffreys' "decisive" ln 100 is too low for a test repeated every frame: it
//! relocalised a correctly localised night traversal of Gardens Point onto an alias of its
//! route's end. The schedule's constants bound the delay (at most `FRESH_EVERY` frames until a
//! fresh filter starts after the move) and the cost; none is fitted to a dataset.
//!
//! **A known limit: floods of surprises.** When every frame is a surprise (a sharp channel
//! after a move), a fresh filter starts at every frame and the oldest goes first, so the one
//! that started at the move can be pushed out before it wins: on a synthetic route of sharp
//! observations, a robot carried back 40 frames was never found (its evidence stalled near 8
//! nats). Pushing out the filter with the least evidence instead finds it — and then a
//! correctly localised night traversal of Gardens Point against a robust map relocalises onto
//! a look-alike stretch (day_left 80–105 for night 165–190, ~0.35 nats a frame under the day
//! calibration): the surprises of the night push that look-alike's filter out today. The limit
//! is the evidence, which does not know the map's own look-alikes, not the schedule; the
//! eviction stays until it does.
//!
//! **Whose likelihood.** The belief's filter may not be calibrated (the thesis' `beta = 1` is
//! not: its TF-IDF scores move it far less than the run's own frames say they should), and a
//! likelihood ratio under an uncalibrated model is slow to grow. Given an evidence model — the
//! filter parameters of the run's calibration ([`crate::calibrate`], [`crate::Calibration::filter_params`]),
//! which counts correlated frames as the fewer independent ones they are — both hypotheses are
//! weighed under it: "not moved" is the belief's own prediction, weighed by a filter of the
//! model restarted from the belief at every step; "moved at τ" are the fresh filters, run under
//! the model. (A filter of the model run on its own beside the belief would not do: a learned
//! jump term lets it follow a kidnapped robot by itself, and then it predicts as well as any
//! fresh filter while the belief stays lost.) A hand-over gives the belief the winner's
//! posterior, and the belief's own model carries on from it; a run that is never handed over is
//! the belief's filter exactly.
//!
//! **A move is a move.** A fresh filter that wins where the belief already has the robot (the
//! belief was unsure, as in its first frames, not lost) is dropped instead of handed over: a
//! relocalisation moves the belief further than one step of the motion model would.
//!
//! Cost: at most `MAX_FRESH` (+1 with an evidence model) more filter steps per frame, each
//! O(N · band) — small beside scoring a frame against the map.
//!
//! [`ForwardFilter::log_evidence`]: crate::ForwardFilter::log_evidence

use crate::{Error, ForwardFilter, Params, Result};

/// The default threshold, nats: ln 10⁴, one false alarm per ~10,000 frames under a correct
/// model.
pub const DEFAULT_LOST_AFTER: f64 = 9.210_340_371_976_184;
/// Frames each fresh filter runs: long enough to localise from nothing along a route.
pub const FRESH_FOR: u64 = 40;
/// Fresh filters running at once, at most.
pub const MAX_FRESH: usize = 8;
/// A fresh filter starts every this many frames: as often as [`MAX_FRESH`] filters of
/// [`FRESH_FOR`] frames each allow, so that the periodic starts alone cover the whole window
/// and a move is at most this many frames from a start. (Starting every 10 frames left half
/// the window to surprises: a kidnap on Gardens Point that was not one waited 6 frames for a
/// start.)
pub const FRESH_EVERY: u64 = FRESH_FOR / MAX_FRESH as u64;

/// A filter started from the uniform belief at some frame, and its evidence against the main
/// filter since then.
#[derive(Clone, Debug)]
struct Fresh {
    filter: ForwardFilter,
    age: u64,
    sum: f64,
}

/// Watches a filter's evidence against fresh filters' and hands over to a fresh one when the
/// robot was moved (see the module docs).
#[derive(Clone, Debug)]
pub struct Relocaliser {
    threshold: f64,
    fresh: Vec<Fresh>,
    /// Filters' buffers kept for the next starts (a start allocates nothing).
    spare: Vec<ForwardFilter>,
    /// Frames since the last fresh filter started.
    since_start: u64,
    /// With an evidence model: the filter that weighs the belief's prediction under it (also
    /// the fresh filters' prototype).
    weighed: Option<ForwardFilter>,
}

impl Relocaliser {
    /// Hands over when the evidence that the robot was moved exceeds `threshold` nats (finite
    /// and positive).
    pub fn new(threshold: f64) -> Result<Relocaliser> {
        if !(threshold.is_finite() && threshold > 0.0) {
            return Err(Error::InvalidParam {
                param: "relocalise_after",
                problem: format!(
                    "{threshold}: the evidence that the robot is lost must be a positive number of nats (default ln 10⁴ = {DEFAULT_LOST_AFTER:.2})"
                ),
            });
        }
        Ok(Relocaliser {
            threshold,
            fresh: Vec::new(),
            spare: Vec::new(),
            since_start: FRESH_EVERY,
            weighed: None,
        })
    }

    /// Weighs the evidence under the filter parameters `model` instead of the belief's own
    /// (module docs, "Whose likelihood"), for beliefs over the routes of `main`.
    pub fn with_evidence_model(
        mut self,
        model: &Params,
        main: &ForwardFilter,
    ) -> Result<Relocaliser> {
        let routes: Vec<std::ops::Range<u32>> = main
            .routes()
            .iter()
            .map(|r| r.start as u32..r.end as u32)
            .collect();
        self.weighed = Some(ForwardFilter::with_routes(&routes, main.len(), model)?);
        Ok(self)
    }

    /// Steps `main` with `observation` and watches it. Returns true when `main` was lost: it
    /// now holds the belief of the fresh filter that explained the frames since its start
    /// decisively better, and the watch starts again.
    pub fn step(&mut self, main: &mut ForwardFilter, observation: &[(u32, f64)]) -> Result<bool> {
        let main_evidence = match &mut self.weighed {
            Some(shadow) => {
                shadow.set_posterior(main.posterior());
                main.step(observation)?;
                shadow.step(observation)?;
                shadow.log_evidence()
            }
            None => {
                main.step(observation)?;
                main.log_evidence()
            }
        };
        for f in &mut self.fresh {
            f.filter.step(observation)?;
            f.sum += f.filter.log_evidence() - main_evidence;
            f.age += 1;
        }
        let uniform = -(main.len().max(1) as f64).ln();
        let surprised = uniform - main_evidence > 0.0;
        if surprised || self.since_start >= FRESH_EVERY {
            if self.fresh.len() >= MAX_FRESH
                && let Some(oldest) = (0..self.fresh.len()).max_by_key(|&i| self.fresh[i].age)
            {
                let f = self.fresh.swap_remove(oldest);
                self.spare.push(f.filter);
            }
            let mut filter = self.spare.pop().unwrap_or_else(|| match &self.weighed {
                Some(shadow) => shadow.clone(),
                None => main.clone(),
            });
            filter.reset();
            filter.step(observation)?;
            let sum = filter.log_evidence() - main_evidence;
            self.fresh.push(Fresh {
                filter,
                age: 1,
                sum,
            });
            self.since_start = 0;
        }
        self.since_start += 1;
        let best = self
            .fresh
            .iter()
            .enumerate()
            .filter(|(_, f)| f.sum.is_finite())
            .max_by(|a, b| a.1.sum.total_cmp(&b.1.sum))
            .map(|(i, f)| (i, f.sum));
        if let Some((i, sum)) = best
            && sum > self.threshold
        {
            let mut winner = self.fresh.swap_remove(i);
            if same_place(main, &winner.filter) {
                // It found the robot where the belief has it: the belief was unsure, not lost.
                self.spare.push(winner.filter);
                return Ok(false);
            }
            if self.weighed.is_some() {
                // The belief's own model carries on from where the winner has the robot.
                main.set_posterior(winner.filter.posterior());
            } else {
                std::mem::swap(main, &mut winner.filter);
            }
            self.spare.push(winner.filter);
            self.stand_down();
            return Ok(true);
        }
        // Old fresh filters have localised wherever the main one is: they prove nothing more.
        while let Some(i) = self.fresh.iter().position(|f| f.age >= FRESH_FOR) {
            let f = self.fresh.swap_remove(i);
            self.spare.push(f.filter);
        }
        Ok(false)
    }

    /// The evidence so far that the robot was moved, nats: the best fresh filter's, or 0 while
    /// the main filter explains the frames at least as well as every fresh one.
    pub fn evidence(&self) -> f64 {
        self.fresh
            .iter()
            .map(|f| f.sum)
            .filter(|s| s.is_finite())
            .fold(0.0, f64::max)
    }

    /// Forgets the watch (after the main filter was reset): fresh filters start again from the
    /// next frame.
    pub fn reset(&mut self) {
        self.stand_down();
    }

    /// Predicts across `k` frames that will not be observed, as the main filter does
    /// ([`ForwardFilter::predict_frames`]): the fresh filters move with the robot too.
    pub fn predict_frames(&mut self, k: u64) {
        for f in &mut self.fresh {
            f.filter.predict_frames(k);
        }
    }

    fn stand_down(&mut self) {
        self.spare.extend(self.fresh.drain(..).map(|f| f.filter));
        self.since_start = FRESH_EVERY;
    }
}

/// Whether two beliefs put the robot at the same place: their most probable locations on one
/// route, no further apart than one step of the motion model moves a belief.
fn same_place(a: &ForwardFilter, b: &ForwardFilter) -> bool {
    let (la, lb) = (argmax(a.posterior()), argmax(b.posterior()));
    let route = |l: usize| a.routes().iter().position(|r| r.contains(&l));
    route(la) == route(lb) && la.abs_diff(lb) as u64 <= a.reach()
}

/// The most probable location, ties to the lowest id.
fn argmax(p: &[f64]) -> usize {
    p.iter()
        .enumerate()
        .fold((0, f64::NEG_INFINITY), |best, (i, &v)| {
            if v > best.1 { (i, v) } else { best }
        })
        .0
}

#[cfg(test)]
#[allow(clippy::single_range_in_vec_init)]
mod tests {
    use super::*;
    use crate::Params;

    /// A route of `n` locations seen with observations peaked at `at` (a Gaussian bump of
    /// width 2 over a flat level) plus a seeded pseudo-random ripple.
    fn observation(n: u32, at: u32, seed: &mut u64) -> Vec<(u32, f64)> {
        (0..n)
            .map(|l| {
                *seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let ripple = (*seed >> 40) as f64 / (1u64 << 24) as f64;
                let d = f64::from(l) - f64::from(at);
                (l, 0.2 + 0.3 * ripple + (-d * d / 8.0).exp())
            })
            .collect()
    }

    fn filter(n: u32) -> ForwardFilter {
        ForwardFilter::with_routes(&[0..n], n as usize, &Params::default()).unwrap()
    }

    #[test]
    fn a_robot_moved_to_the_route_start_is_found_again_within_a_few_frames() {
        let n = 200;
        let (mut main, mut r, mut seed) =
            (filter(n), Relocaliser::new(DEFAULT_LOST_AFTER).unwrap(), 7);
        // Along the route's second half (the thesis' motion: about one location a frame)...
        for t in 0..60u32 {
            let o = observation(n, 140 + t, &mut seed);
            assert!(
                !r.step(&mut main, &o).unwrap(),
                "relocalised on the route at {t}"
            );
        }
        let settled = argmax(main.posterior());
        assert!((settled as i64 - 199).abs() <= 3, "{settled}");
        // ...then carried back to the start.
        let mut handed_over_at = None;
        for t in 0..30u32 {
            let o = observation(n, t, &mut seed);
            if r.step(&mut main, &o).unwrap() {
                handed_over_at = Some(t);
                break;
            }
        }
        let t = handed_over_at.expect("never relocalised");
        assert!(t <= 16, "relocalised {t} frames after the kidnap");
        let at = argmax(main.posterior());
        assert!(
            (at as i64 - i64::from(t)).abs() <= 2,
            "after relocalising the belief is at {at}, the robot at {t}"
        );
        assert_eq!(r.evidence(), 0.0);
    }

    #[test]
    fn a_robot_on_its_route_is_never_relocalised_even_through_bad_frames() {
        let n = 300;
        let (mut main, mut r, mut seed) =
            (filter(n), Relocaliser::new(DEFAULT_LOST_AFTER).unwrap(), 11);
        for t in 0..280u32 {
            // Every 7th frame shows somewhere else entirely (a passing occluder, a bad match).
            let at = if t % 7 == 3 { (t * 37 + 101) % n } else { t };
            let o = observation(n, at, &mut seed);
            assert!(
                !r.step(&mut main, &o).unwrap(),
                "relocalised on the route at frame {t}"
            );
        }
    }

    /// Weak evidence, as the thesis' TF-IDF scores are: the place's bump barely above the
    /// ripple, so the filter's `beta = 1` makes little of each frame.
    fn weak_observation(n: u32, at: u32, seed: &mut u64) -> Vec<(u32, f64)> {
        observation(n, at, seed)
            .into_iter()
            .map(|(l, s)| (l, 1.0 + 0.3 * s))
            .collect()
    }

    /// What a calibration of such scores learns: each frame is worth a sharper exponent (6),
    /// and runs of frames count as fewer independent ones (τ = 3): beta 2, about what the
    /// calibration of the thesis' Gardens Point scores learns (2.19).
    fn weak_evidence_model() -> Params {
        crate::Calibration {
            weights: vec![2.0],
            single_frame: vec![6.0],
            floor: 1e-6,
            tau: 3.0,
            fit: 0.0,
            fit_uniform: 0.0,
            rounds: 1,
            converged: true,
            sequences: 1,
            frames: 200,
        }
        .filter_params(&Params::default())
    }

    #[test]
    fn weighed_under_the_calibration_a_robot_on_its_route_stays_where_it_is() {
        let n = 300;
        let model = weak_evidence_model();
        let mut main = filter(n);
        let mut alone = filter(n);
        let mut r = Relocaliser::new(DEFAULT_LOST_AFTER)
            .unwrap()
            .with_evidence_model(&model, &main)
            .unwrap();
        let mut seed = 13;
        for t in 0..280u32 {
            let at = if t % 7 == 3 { (t * 37 + 101) % n } else { t };
            let o = weak_observation(n, at, &mut seed);
            assert!(!r.step(&mut main, &o).unwrap(), "relocalised at frame {t}");
            alone.step(&o).unwrap();
            // Never handed over, the belief is its own filter's, bit for bit.
            assert_eq!(main.posterior(), alone.posterior(), "frame {t}");
        }
    }

    #[test]
    fn a_move_is_further_than_one_step_of_the_motion_model() {
        let peaked = |n: u32, routes: &[std::ops::Range<u32>], at: usize| {
            let mut f = ForwardFilter::with_routes(routes, n as usize, &Params::default()).unwrap();
            let mut p = vec![0.1 / f64::from(n - 1); n as usize];
            p[at] = 0.9;
            f.set_posterior(&p);
            f
        };
        // The thesis' motion: T moves 0..=2, O spreads −1..=1, so one step reaches 3.
        let one = [0..100];
        assert!(same_place(&peaked(100, &one, 50), &peaked(100, &one, 53)));
        assert!(same_place(&peaked(100, &one, 53), &peaked(100, &one, 50)));
        assert!(!same_place(&peaked(100, &one, 50), &peaked(100, &one, 54)));
        // Neighbouring ids on two routes are two places.
        let two = [0..50, 50..100];
        assert!(!same_place(&peaked(100, &two, 49), &peaked(100, &two, 50)));
    }

    #[test]
    fn bad_thresholds_are_refused() {
        for t in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(Relocaliser::new(t).is_err());
        }
    }
}
