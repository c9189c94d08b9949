//! The calibration criterion ([`larc_hmm::calibrate`]) against plain EM, on synthetic scores
//! whose ground truth is known: a robot moving along a route of 300 places by the thesis'
//! motion (stay ¼, +1 ½, +2 ¼), observed by a whole-image channel that scores every place as
//! `exp(z − z_max)`. The evidence is built as real evidence is:
//!
//! - neighbours score alike: the match is a bump over ±3 places, and the noise is smoothed
//!   along the route;
//! - consecutive frames are alike: the noise of a frame is mostly the previous frame's (an AR(1)
//!   process with ρ = 0.9), so a wrong match repeats for several frames;
//! - some frames are wrong altogether (10 %: the bump at a random place).
//!
//! "Known" sharpness and floor are the calibration that localises best with the ground truth in
//! hand: the (beta, floor) of a grid whose filtered estimate is most often within ±1 place of
//! the truth (the oracle). The criterion must land near it without the truth, where EM (which
//! treats every frame as new evidence) must sharpen far beyond it and localise worse.

#![allow(clippy::unwrap_used, clippy::panic, clippy::single_range_in_vec_init)]

use larc_hmm::{
    CalibrateParams, EvidenceSequence, ForwardFilter, LearnParams, Params, QuerySequence, Unscored,
};

const N: usize = 300;
const T: usize = 280;

/// xorshift64*: a seeded generator, so that the test is the same on every run.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn gauss(&mut self) -> f64 {
        let (u, v) = (self.next().max(1e-12), self.next());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// The true places and each frame's observation `(place, exp(z − z_max))` over all places.
fn synthetic(seed: u64) -> (Vec<usize>, Vec<Vec<(u32, f64)>>) {
    let mut rng = Rng(seed);
    let mut truth = Vec::with_capacity(T);
    let mut at = 5usize;
    let mut noise = vec![0.0f64; N];
    let mut frames = Vec::with_capacity(T);
    for _ in 0..T {
        let u = rng.next();
        at = (at
            + if u < 0.25 {
                0
            } else if u < 0.75 {
                1
            } else {
                2
            })
        .min(N - 1);
        truth.push(at);
        // Spatially smoothed fresh noise, mixed into the persistent noise.
        let fresh: Vec<f64> = (0..N).map(|_| rng.gauss()).collect();
        for (j, n) in noise.iter_mut().enumerate() {
            let lo = j.saturating_sub(2);
            let hi = (j + 3).min(N);
            let smooth = fresh[lo..hi].iter().sum::<f64>() / ((hi - lo) as f64).sqrt();
            *n = 0.9 * *n + (1.0f64 - 0.81).sqrt() * smooth;
        }
        let matched = if rng.next() < 0.1 {
            (rng.next() * N as f64) as usize
        } else {
            at
        };
        let z: Vec<f64> = (0..N)
            .map(|j| {
                let d = j as f64 - matched as f64;
                2.2 * (-d * d / (2.0 * 1.5 * 1.5)).exp() + noise[j]
            })
            .collect();
        let max = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        frames.push(
            z.iter()
                .enumerate()
                .map(|(j, &v)| (j as u32, (v - max).exp()))
                .collect(),
        );
    }
    (truth, frames)
}

/// The fraction of frames whose filtered estimate is within ±1 place of the truth.
fn accuracy(params: &Params, truth: &[usize], frames: &[Vec<(u32, f64)>]) -> f64 {
    let mut f = ForwardFilter::with_routes(&[0..N as u32], N, params).unwrap();
    let mut hits = 0;
    for (t, o) in frames.iter().enumerate() {
        let p = f.step(o).unwrap();
        let best = (0..N).fold(0, |b, j| if p[j] > p[b] { j } else { b });
        hits += usize::from(best.abs_diff(truth[t]) <= 1);
    }
    hits as f64 / frames.len() as f64
}

fn with(beta: f64, floor: f64) -> Params {
    Params {
        beta,
        floor,
        unscored: Unscored::LowestKept,
        multistart: false,
        ..Params::default()
    }
}

#[test]
fn the_criterion_finds_the_known_calibration_where_em_over_sharpens() {
    for seed in [1u64, 2, 3] {
        let (truth, frames) = synthetic(seed);
        // The oracle: the grid's best calibration with the truth in hand.
        let mut oracle = (0.0, 0.0, f64::NEG_INFINITY);
        for k in -12..=8 {
            let beta = 2f64.powf(f64::from(k) / 4.0);
            for floor in [1e-1, 1e-2, 1e-4, 1e-8, 1e-16] {
                if beta * (1.0f64 / floor).ln() > 600.0 {
                    continue;
                }
                let a = accuracy(&with(beta, floor), &truth, &frames);
                if a > oracle.2 + 1e-12 {
                    oracle = (beta, floor, a);
                }
            }
        }

        let seq = QuerySequence::new("q", &frames);
        let evidence = EvidenceSequence::from_observations(&seq, N, Unscored::LowestKept);
        let base = Params {
            calibrate: Some(CalibrateParams::default()),
            ..with(1.0, 0.01)
        };
        let c = larc_hmm::calibrate(&[evidence], &[0..N as u32], N, &base).unwrap();
        let calibrated = c.filter_params(&base);
        let ours = accuracy(&calibrated, &truth, &frames);

        let em_params = Params {
            learn: Some(LearnParams {
                learn_beta: true,
                learn_floor: true,
                learn_jump: false,
                band_mix: 0.0,
                ..LearnParams::default()
            }),
            ..with(1.0, 0.01)
        };
        let em = larc_hmm::learn_sequences(&[seq], &[0..N as u32], N, &em_params).unwrap();
        let em_acc = accuracy(
            &Params {
                learn: None,
                ..em.params.clone()
            },
            &truth,
            &frames,
        );
        eprintln!(
            "seed {seed}: oracle beta {:.3} floor {:e} → {:.3}; criterion beta {:.3} (single-frame {:.3} / τ {:.2}) floor {:e} → {ours:.3}; EM beta {:.3} floor {:e} → {em_acc:.3}; thesis default → {:.3}",
            oracle.0,
            oracle.1,
            oracle.2,
            calibrated.beta,
            c.single_frame[0],
            c.tau,
            calibrated.floor,
            em.params.beta,
            em.params.floor,
            accuracy(&with(1.0, 0.01), &truth, &frames),
        );
        // Near the known sharpness, and nearly as accurate. Accuracy is flat near the optimum
        // (the grid's best beta moves by ×2 between seeds at the same accuracy), so "near" is
        // within a factor of 2.5 of the oracle and 0.07 of its accuracy.
        let ratio = calibrated.beta / oracle.0;
        assert!(
            (0.4..=2.5).contains(&ratio),
            "seed {seed}: criterion beta {} against the oracle's {}",
            calibrated.beta,
            oracle.0
        );
        assert!(
            ours >= oracle.2 - 0.07,
            "seed {seed}: {ours} against {}",
            oracle.2
        );
        // EM sharpens beyond both (more than half again the criterion's) and localises worse.
        assert!(
            em.params.beta > 1.5 * calibrated.beta.max(oracle.0),
            "seed {seed}: EM beta {} against the criterion's {} and the oracle's {}",
            em.params.beta,
            calibrated.beta,
            oracle.0
        );
        assert!(
            em_acc < ours - 0.05,
            "seed {seed}: EM {em_acc} against {ours}"
        );
    }
}

/// One frame of a second channel: its own noise (fresh each frame, smoothed along the route),
/// and a bump at the truth of height `signal` (0: a channel that is pure noise).
fn channel(rng: &mut Rng, at: usize, signal: f64) -> larc_hmm::ChannelFrame {
    let fresh: Vec<f64> = (0..N).map(|_| rng.gauss()).collect();
    let z: Vec<f64> = (0..N)
        .map(|j| {
            let lo = j.saturating_sub(2);
            let hi = (j + 3).min(N);
            let d = j as f64 - at as f64;
            signal * (-d * d / (2.0 * 1.5 * 1.5)).exp()
                + fresh[lo..hi].iter().sum::<f64>() / ((hi - lo) as f64).sqrt()
        })
        .collect();
    let max = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    larc_hmm::ChannelFrame {
        entries: z
            .iter()
            .enumerate()
            .map(|(j, &v)| (j as u32, v - max))
            .collect(),
        rest: 0.0,
    }
}

/// Fusion by the same criterion: a channel that is noise gets (nearly) no weight and the fused
/// filter localises as the good channel alone; two channels that both carry evidence, with
/// independent noise, localise better fused than either alone.
#[test]
fn fusion_ignores_a_noise_channel_and_gains_from_two_good_ones() {
    let (truth, frames) = synthetic(7);
    let seq = QuerySequence::new("q", &frames);
    let good = EvidenceSequence::from_observations(&seq, N, Unscored::LowestKept);
    let mut rng = Rng(99);
    let noise: Vec<larc_hmm::ChannelFrame> =
        truth.iter().map(|&at| channel(&mut rng, at, 0.0)).collect();
    let second: Vec<larc_hmm::ChannelFrame> =
        truth.iter().map(|&at| channel(&mut rng, at, 1.6)).collect();
    let base = Params {
        calibrate: Some(CalibrateParams::default()),
        ..with(1.0, 0.01)
    };
    let routes = [0..N as u32];
    let fuse = |other: &[larc_hmm::ChannelFrame]| -> (larc_hmm::Calibration, f64) {
        let ev = EvidenceSequence {
            traversal: "q".into(),
            frames: good
                .frames
                .iter()
                .zip(other)
                .map(|(g, o)| vec![g[0].clone(), Some(o.clone())])
                .collect(),
        };
        let c = larc_hmm::calibrate(std::slice::from_ref(&ev), &routes, N, &base).unwrap();
        // The fused observation with the learned exponents, then the filter as the run does.
        let fused: Vec<Vec<(u32, f64)>> = ev
            .frames
            .iter()
            .map(|f| {
                let mut l = vec![0.0f64; N];
                for (ch, b) in f.iter().zip(&c.weights) {
                    for &(j, v) in &ch.as_ref().unwrap().entries {
                        l[j as usize] += b * v;
                    }
                }
                let max = l.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                l.iter()
                    .enumerate()
                    .map(|(j, &v)| (j as u32, (v - max).exp()))
                    .collect()
            })
            .collect();
        let p = Params {
            floor: c.floor,
            ..with(1.0, c.floor)
        };
        (c, accuracy(&p, &truth, &fused))
    };
    let alone = {
        let c = larc_hmm::calibrate(std::slice::from_ref(&good), &routes, N, &base).unwrap();
        accuracy(&c.filter_params(&base), &truth, &frames)
    };
    let second_alone = {
        let ev = EvidenceSequence {
            traversal: "q".into(),
            frames: second.iter().map(|o| vec![Some(o.clone())]).collect(),
        };
        let c = larc_hmm::calibrate(std::slice::from_ref(&ev), &routes, N, &base).unwrap();
        let obs: Vec<Vec<(u32, f64)>> = second
            .iter()
            .map(|o| o.entries.iter().map(|&(j, v)| (j, v.exp())).collect())
            .collect();
        accuracy(&c.filter_params(&base), &truth, &obs)
    };
    let (with_noise, acc_noise) = fuse(&noise);
    let (with_second, acc_both) = fuse(&second);
    eprintln!(
        "good alone {alone:.3}, second alone {second_alone:.3}; with noise: weights {:?} → {acc_noise:.3}; both: weights {:?} → {acc_both:.3}",
        with_noise.weights, with_second.weights
    );
    assert!(
        with_noise.weights[1] <= 0.1 * with_noise.weights[0],
        "the noise channel weighs {:?}",
        with_noise.weights
    );
    assert!(acc_noise >= alone - 0.02, "{acc_noise} against {alone}");
    assert!(with_second.weights[1] > 0.0);
    assert!(
        acc_both > alone.max(second_alone),
        "fused {acc_both} against {alone} and {second_alone}"
    );
}
