//! Baum–Welch on sequences sampled from a known HMM recovers its band, jump and calibration.

#![allow(clippy::single_range_in_vec_init, clippy::unwrap_used, clippy::panic)]

mod common;

use common::Rng;
use larc_hmm::{ForwardFilter, LearnParams, Params, QuerySequence, learn_sequences};

struct Truth {
    band: Vec<f64>,
    start: i64,
    jump: f64,
    beta: f64,
}

/// Samples a path from the known model (from the uniform prior, clamped ends, jumps anywhere)
/// and per step a "reported location" r with P(r | x) ∝ exp(−beta·|r − x|); the scores are
/// exp(−|r − j|) within ±20 of r, so exp(beta · ln score) is the true emission up to its
/// normaliser, which is the same for every location away from the ends.
fn sample(
    truth: &Truth,
    n: usize,
    len: usize,
    rng: &mut Rng,
) -> (Vec<Vec<(u32, f64)>>, Vec<usize>) {
    let mut x = rng.below(n);
    let mut frames = Vec::with_capacity(len);
    let mut path = Vec::with_capacity(len);
    for _ in 0..len {
        if rng.f64() < truth.jump {
            x = rng.below(n);
        } else {
            let b = rng.pick(&truth.band);
            x = (x as i64 + truth.start + b as i64).clamp(0, n as i64 - 1) as usize;
        }
        let r = loop {
            // Discrete Laplace P(d) ∝ q^|d|: a geometric magnitude with a random sign (zero
            // kept half the time, as it has no twin), rejected off the map.
            let q = (-truth.beta).exp();
            let mut d = 0i64;
            while rng.f64() < q {
                d += 1;
            }
            let negative = rng.f64() < 0.5;
            if d == 0 && negative {
                continue;
            }
            let d = if negative { -d } else { d };
            let r = x as i64 + d;
            if (0..n as i64).contains(&r) {
                break r as usize;
            }
        };
        let lo = r.saturating_sub(20);
        let hi = (r + 21).min(n);
        frames.push(
            (lo..hi)
                .map(|j| (j as u32, (-(j as f64 - r as f64).abs()).exp()))
                .collect(),
        );
        path.push(x);
    }
    (frames, path)
}

fn accuracy(params: &Params, n: usize, seqs: &[(QuerySequence, Vec<usize>)]) -> f64 {
    let mut f = ForwardFilter::with_routes(&[0..n as u32], n, params).unwrap();
    let (mut hits, mut total) = (0, 0);
    for (seq, path) in seqs {
        f.reset();
        for (t, &x) in path.iter().enumerate() {
            let p = f.step(seq.frame(t)).unwrap();
            let (arg, _) = p
                .iter()
                .enumerate()
                .fold((0, -1.0), |b, (i, &v)| if v > b.1 { (i, v) } else { b });
            hits += usize::from(arg.abs_diff(x) <= 2);
            total += 1;
        }
    }
    hits as f64 / total as f64
}

/// A sensor whose reported location is off by ±1 about half the time (beta 1.2). With a much
/// noisier sensor (beta 0.7, typical error ±2) EM still finds the mean and spread of the moves,
/// but the likelihood is nearly flat between bands with the same low moments, so single band
/// weights are then poorly determined by 6,000 steps.
#[test]
fn baum_welch_recovers_a_known_band_jump_and_calibration() {
    let truth = Truth {
        band: vec![0.15, 0.55, 0.30],
        start: 0,
        jump: 0.01,
        beta: 1.2,
    };
    let n = 600;
    let mut rng = Rng(2024);
    let seqs: Vec<(QuerySequence, Vec<usize>)> = (0..20)
        .map(|k| {
            let (frames, path) = sample(&truth, n, 300, &mut rng);
            (QuerySequence::new(format!("q{k}"), &frames), path)
        })
        .collect();
    let plain: Vec<QuerySequence> = seqs.iter().map(|s| s.0.clone()).collect();
    // Start from the thesis' matrices; the floor is fixed far below every score.
    let start = Params {
        floor: 1e-12,
        learn: Some(LearnParams {
            iterations: 80,
            tolerance: 1e-9,
            learn_beta: true,
            learn_floor: false,
            ..LearnParams::default()
        }),
        ..Params::default()
    };
    let model = learn_sequences(&plain, &[0..n as u32], n, &start).unwrap();
    let p = &model.params;
    println!(
        "learned band {:?} from {}, jump {:.4}, beta {:.3}, ℓ {:.1} → {:.1} in {} iterations",
        p.transition,
        p.transition_start,
        p.jump,
        p.beta,
        model.initial_log_likelihood,
        model.log_likelihood,
        model.iterations
    );
    // The learned band spans −2..=4 (the thesis' O·T widened by one each side).
    assert_eq!(p.transition_start, -2);
    assert_eq!(p.observation, [1.0]);
    let mut want = vec![0.0; p.transition.len()];
    for (b, w) in truth.band.iter().enumerate() {
        want[(truth.start + b as i64 - i64::from(p.transition_start)) as usize] = *w;
    }
    for (b, (got, w)) in p.transition.iter().zip(&want).enumerate() {
        assert!(
            (got - w).abs() < 0.03,
            "band element {b}: {got} vs {w} ({:?})",
            p.transition
        );
    }
    assert!((p.beta - truth.beta).abs() < 0.07, "beta {}", p.beta);
    assert!((0.004..0.02).contains(&p.jump), "jump {}", p.jump);
    // EM never lowers the likelihood.
    for w in model.history.windows(2) {
        assert!(
            w[1].log_likelihood >= w[0].log_likelihood - 1e-9 * w[0].log_likelihood.abs(),
            "ℓ fell from {} to {} at iteration {}",
            w[0].log_likelihood,
            w[1].log_likelihood,
            w[1].iteration
        );
    }
    assert!(model.log_likelihood > model.initial_log_likelihood);
    // And the learned model localises at least as well as the thesis' on this data.
    let before = accuracy(&start, n, &seqs);
    let after = accuracy(p, n, &seqs);
    println!("accuracy ±2: thesis model {before:.3}, learned {after:.3}");
    assert!(after >= before, "{after} < {before}");
}

#[test]
fn learned_parameters_serialise_and_an_empty_input_is_refused() {
    let err = learn_sequences(&[], &[0..3], 3, &Params::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("no query frames"), "{err}");
    let frames = vec![vec![(0, 1.0)], vec![(1, 1.0)], vec![(2, 1.0)], vec![]];
    let seq = QuerySequence::new("q", &frames);
    let m = learn_sequences(&[seq], &[0..3], 3, &Params::default()).unwrap();
    let text = serde_json::to_string(&m).unwrap();
    assert!(text.contains("\"log_likelihood\""));
    m.params.validate().unwrap();
}
