//! The banded forward filter against a dense implementation, hand-computed examples, the
//! block-diagonal (several settings) case, route ends and long runs.

#![allow(
    clippy::single_range_in_vec_init,
    clippy::type_complexity,
    clippy::unwrap_used,
    clippy::panic
)]

mod common;

use std::ops::Range;

use common::{DenseFilter, Rng};
use larc_hmm::{FLUSH, ForwardFilter, Params};
use proptest::prelude::*;

fn params(t: &[f64], ts: i32, o: &[f64], os: i32, jump: f64, floor: f64, beta: f64) -> Params {
    let norm = |w: &[f64]| {
        let s: f64 = w.iter().sum();
        w.iter().map(|x| x / s).collect::<Vec<_>>()
    };
    Params {
        transition: norm(t),
        transition_start: ts,
        observation: norm(o),
        observation_start: os,
        jump,
        floor,
        beta,
        ..Params::default()
    }
}

fn routes_of(lengths: &[u32]) -> (Vec<Range<u32>>, usize) {
    let mut routes = Vec::new();
    let mut at = 0;
    for &l in lengths {
        routes.push(at..at + l);
        at += l;
    }
    (routes, at as usize)
}

fn assert_close(got: &[f64], want: &[f64], tol: f64, what: &str) {
    assert_eq!(got.len(), want.len());
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= tol * w.abs().max(1e-3),
            "{what}: location {i}: {g} vs {w}\n got {got:?}\nwant {want:?}"
        );
    }
}

fn band() -> impl Strategy<Value = (Vec<f64>, i32)> {
    (
        prop::collection::vec(prop_oneof![1 => Just(0.0), 4 => 0.01f64..1.0], 1..6),
        -4i32..3,
    )
        .prop_filter("a band needs some weight", |(w, _)| {
            w.iter().sum::<f64>() > 0.0
        })
}

fn observations(n: usize, steps: usize) -> impl Strategy<Value = Vec<Vec<(u32, f64)>>> {
    prop::collection::vec(
        prop::collection::btree_map(
            0..n as u32,
            prop_oneof![1 => Just(0.0), 6 => 0.0f64..10.0],
            0..n.min(8) + 1,
        )
        .prop_map(|m| m.into_iter().collect::<Vec<_>>()),
        1..steps,
    )
}

fn case() -> impl Strategy<
    Value = (
        Vec<u32>,
        (Vec<f64>, i32),
        (Vec<f64>, i32),
        f64,
        f64,
        f64,
        Vec<Vec<(u32, f64)>>,
    ),
> {
    prop::collection::vec(1u32..14, 1..5).prop_flat_map(|lengths| {
        let n: u32 = lengths.iter().sum();
        (
            Just(lengths),
            band(),
            band(),
            prop_oneof![Just(0.0), 0.0f64..0.3],
            1e-6f64..0.5,
            0.2f64..3.0,
            observations(n as usize, 16),
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// Random routes, bands, jumps, calibrations and sparse scores: the banded filter equals
    /// the dense one at every step, posterior and evidence.
    #[test]
    fn banded_filter_equals_dense((lengths, t, o, jump, floor, beta, obs) in case()) {
        let (routes, n) = routes_of(&lengths);
        let p = params(&t.0, t.1, &o.0, o.1, jump, floor, beta);
        let mut f = ForwardFilter::with_routes(&routes, n, &p).unwrap();
        let mut d = DenseFilter::new(&routes, n, (&t.0, t.1.into()), (&o.0, o.1.into()), jump, floor, beta);
        for (k, ob) in obs.iter().enumerate() {
            let got = f.step(ob).unwrap().to_vec();
            let want = d.step(ob).to_vec();
            assert_close(&got, &want, 1e-9, &format!("step {k}"));
            prop_assert!((got.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            prop_assert!((f.log_evidence() - d.log_evidence).abs() < 1e-9 * d.log_evidence.abs().max(1.0));
        }
    }
}

#[test]
fn two_states_by_hand() {
    // T: stay 0.5, +1 0.5 (the last state keeps everything); O identity; floor 0.01, beta 1.
    let p = params(&[0.5, 0.5], 0, &[1.0], 0, 0.0, 0.01, 1.0);
    let mut f = ForwardFilter::with_routes(&[0..2], 2, &p).unwrap();
    // Prediction from uniform: [0.25, 0.75]; observation ∝ [1, 0.5] → [0.25, 0.375] / 0.625.
    let p1 = f.step(&[(0, 1.0), (1, 0.5)]).unwrap().to_vec();
    assert_close(&p1, &[0.4, 0.6], 1e-14, "step 1");
    // Prediction [0.2, 0.8]; location 1 scores 0 → floor 0.01: [0.2, 0.008] / 0.208.
    let p2 = f.step(&[(0, 3.0)]).unwrap().to_vec();
    assert_close(&p2, &[0.2 / 0.208, 0.008 / 0.208], 1e-14, "step 2");
}

#[test]
fn three_states_with_the_thesis_matrices_by_hand() {
    let p = Params {
        floor: 0.1,
        ..Params::default()
    };
    let mut f = ForwardFilter::with_routes(&[0..3], 3, &p).unwrap();
    // T from uniform: [1, 3, 8] / 12 (location 1 sends 0.25 past the end, location 2 keeps
    // all). O clamped: location 0 keeps 0.75 of its mass, location 2 too:
    // [0.75·1 + 0.25·3, 0.25·1 + 0.5·3 + 0.25·8, 0.25·3 + 0.75·8] / 12 = [1.5, 3.75, 6.75] / 12.
    let p1 = f.step(&[]).unwrap().to_vec();
    assert_close(&p1, &[0.125, 0.3125, 0.5625], 1e-14, "prediction only");
    assert!((f.log_evidence() + 3f64.ln()).abs() < 1e-12);
    // T p1 = [0.03125, 0.0625 + 0.078125, 0.03125 + 0.234375 + 0.5625] = [0.03125, 0.140625, 0.828125]
    // O: [0.75·0.03125 + 0.25·0.140625, 0.25·0.03125 + 0.5·0.140625 + 0.25·0.828125,
    //     0.25·0.140625 + 0.75·0.828125]
    let pred = [0.05859375, 0.2851562500, 0.65625];
    // Scores [2, 1, 0], floor 0.1 → o = [1, 0.5, 0.1].
    let o = [1.0, 0.5, 0.1];
    let z: f64 = pred.iter().zip(&o).map(|(a, b)| a * b).sum();
    let want: Vec<f64> = pred.iter().zip(&o).map(|(a, b)| a * b / z).collect();
    let p2 = f.step(&[(0, 2.0), (1, 1.0)]).unwrap().to_vec();
    assert_close(&p2, &want, 1e-14, "step 2");
    let oz: f64 = o.iter().sum();
    assert!((f.log_evidence() - (z / oz).ln()).abs() < 1e-12);
}

#[test]
fn ends_of_a_route_keep_the_mass_that_would_leave() {
    // Belief concentrated on location 3 of 5 by a sharp observation, then predictions only.
    let p = Params {
        observation: vec![1.0],
        observation_start: 0,
        floor: 1e-12,
        beta: 20.0,
        ..Params::default()
    };
    let mut f = ForwardFilter::with_routes(&[0..5], 5, &p).unwrap();
    for _ in 0..3 {
        f.step(&[(3, 1.0)]).unwrap();
    }
    assert!(f.posterior()[3] > 1.0 - 1e-9);
    // +2 from location 3 would leave the route: it lands on location 4.
    let q = f.step(&[]).unwrap().to_vec();
    assert!(
        (q[3] - 0.25).abs() < 1e-9 && (q[4] - 0.75).abs() < 1e-9,
        "{q:?}"
    );
    // The end is absorbing under a forward-only T: everything ends up there.
    for _ in 0..200 {
        f.step(&[]).unwrap();
    }
    assert!(f.posterior()[4] > 1.0 - 1e-12);

    // The centred O at the first location: its left quarter stays on it.
    let p = Params {
        transition: vec![1.0],
        transition_start: 0,
        floor: 1e-12,
        beta: 20.0,
        ..Params::default()
    };
    let mut f = ForwardFilter::with_routes(&[0..5], 5, &p).unwrap();
    for _ in 0..3 {
        f.step(&[(0, 1.0)]).unwrap();
    }
    let q = f.step(&[]).unwrap().to_vec();
    assert!(
        (q[0] - 0.75).abs() < 1e-9 && (q[1] - 0.25).abs() < 1e-9,
        "{q:?}"
    );

    // A backward band at the first location keeps its mass there, and no mass is ever lost.
    let p = params(&[0.5, 0.5], -2, &[1.0], 0, 0.0, 0.01, 1.0);
    let mut f = ForwardFilter::with_routes(&[0..4], 4, &p).unwrap();
    for _ in 0..50 {
        let q = f.step(&[]).unwrap();
        assert!((q.iter().sum::<f64>() - 1.0).abs() < 1e-14);
    }
    assert!(f.posterior()[0] > 1.0 - 1e-12);
}

#[test]
fn several_settings_at_once_equal_each_setting_alone() {
    // Three routes; each step every route has a location scoring 1.0 (the step's best), so
    // the calibration is the same whether the route is alone or with the others. With no jump,
    // the combined belief restricted to a route is that route's own belief.
    let lengths = [40u32, 7, 25];
    let (routes, n) = routes_of(&lengths);
    let p = Params::default();
    let mut combined = ForwardFilter::with_routes(&routes, n, &p).unwrap();
    let mut alone: Vec<ForwardFilter> = lengths
        .iter()
        .map(|&l| ForwardFilter::with_routes(&[0..l], l as usize, &p).unwrap())
        .collect();
    let mut rng = Rng(7);
    for step in 0..60 {
        let mut obs = Vec::new();
        let mut per_route: Vec<Vec<(u32, f64)>> = vec![Vec::new(); 3];
        for (k, r) in routes.iter().enumerate() {
            let best = rng.below(r.len());
            for i in 0..r.len() {
                let s = if i == best {
                    1.0
                } else if rng.f64() < 0.3 {
                    0.0
                } else {
                    rng.f64() * 0.9
                };
                if s > 0.0 || rng.f64() < 0.5 {
                    obs.push((r.start + i as u32, s));
                    per_route[k].push((i as u32, s));
                }
            }
        }
        let post = combined.step(&obs).unwrap().to_vec();
        for (k, r) in routes.iter().enumerate() {
            let own = alone[k].step(&per_route[k]).unwrap().to_vec();
            let part = &post[r.start as usize..r.end as usize];
            let mass: f64 = part.iter().sum();
            let cond: Vec<f64> = part.iter().map(|v| v / mass).collect();
            assert_close(&cond, &own, 1e-9, &format!("step {step}, route {k}"));
        }
    }
}

#[test]
fn safe_over_ten_thousand_steps_of_zero_tiny_and_adversarial_scores() {
    let n = 500;
    let routes = [0..300u32, 300..500];
    let sharp = Params {
        floor: 1e-12,
        beta: 20.0,
        ..Params::default()
    };
    for (name, p) in [("default", Params::default()), ("sharp", sharp)] {
        let mut f = ForwardFilter::with_routes(&routes, n, &p).unwrap();
        let mut rng = Rng(11);
        for t in 0..10_000u32 {
            let obs: Vec<(u32, f64)> = match t % 4 {
                0 => vec![],
                1 => {
                    let a = 2 * rng.below(n / 2) as u32;
                    vec![(a, 0.0), (a + 1, 0.0)]
                }
                // Tiny and subnormal scores.
                2 => vec![
                    (rng.below(250) as u32, 1e-300),
                    (250 + rng.below(250) as u32, 5e-324),
                ],
                // Sharp peaks jumping across the map, against the forward-only T.
                _ => vec![(rng.below(n) as u32, 1e300)],
            };
            let q = f.step(&obs).unwrap();
            let s: f64 = q.iter().sum();
            assert!((s - 1.0).abs() < 1e-9, "{name} step {t}: sum {s}");
            assert!(
                q.iter()
                    .all(|v| v.is_finite() && (*v == 0.0 || *v >= FLUSH)),
                "{name} step {t}: a belief is non-finite or subnormal"
            );
            assert!(f.log_evidence().is_finite());
        }
    }
}

#[test]
fn jump_lets_a_kidnapped_robot_be_found_and_zero_jump_keeps_settings_apart() {
    // Two routes. The robot is first seen in route 0, then only in route 1.
    let routes = [0..50u32, 50..100];
    let seen = |at: u32| vec![(at, 1.0)];
    let run = |jump: f64| {
        let p = Params {
            jump,
            floor: 1e-6,
            ..Params::default()
        };
        let mut f = ForwardFilter::with_routes(&routes, 100, &p).unwrap();
        for t in 0..20 {
            f.step(&seen(5 + t)).unwrap();
        }
        for t in 0..10 {
            f.step(&seen(70 + t)).unwrap();
        }
        f.posterior()[50..].iter().sum::<f64>()
    };
    // With the thesis' matrices, route 1's mass comes only from the initial uniform belief and
    // is crushed by the 20 steps in route 0; a jump lets the belief move there.
    assert!(run(0.01) > 0.99, "{}", run(0.01));
    assert!(run(0.0) < run(0.01));
}

#[test]
fn step_rejects_bad_observations_and_reset_restores_the_prior() {
    let mut f = ForwardFilter::with_routes(&[0..4], 4, &Params::default()).unwrap();
    for (obs, what) in [
        (vec![(4, 1.0)], "4 locations"),
        (vec![(1, 1.0), (1, 2.0)], "twice"),
        (vec![(1, f64::NAN)], "finite"),
        (vec![(1, -1.0)], "non-negative"),
    ] {
        let err = f.step(&obs).unwrap_err().to_string();
        assert!(err.contains(what), "{err}");
    }
    f.step(&[(2, 1.0)]).unwrap();
    f.reset();
    assert_eq!(f.posterior(), &[0.25; 4]);
    assert!(ForwardFilter::with_routes(&[0..2, 3..4], 4, &Params::default()).is_err());
    assert!(ForwardFilter::with_routes(&[0..3], 4, &Params::default()).is_err());
    assert!(ForwardFilter::with_routes(&[], 0, &Params::default()).is_err());
}

#[test]
fn long_routes_across_blocks_and_wide_offsets_equal_the_scatter_reference() {
    // Routes longer than the filter's 2048-location blocks, and bands whose offsets reach past
    // a block, against an independent scatter implementation.
    let (routes, n) = routes_of(&[5000, 3, 4100, 1]);
    let cases: [(&[f64], i64, &[f64], i64); 4] = [
        (&[0.25, 0.5, 0.25], 0, &[0.25, 0.5, 0.25], -1),
        (
            &[0.1, 0.2, 0.4, 0.2, 0.1],
            -2,
            &[0.1, 0.1, 0.2, 0.2, 0.2, 0.1, 0.1],
            -3,
        ),
        (&[0.5, 0.5], 2500, &[0.3, 0.7], -2600),
        (&[0.7, 0.3], -3000, &[0.2, 0.8], 2100),
    ];
    let mut rng = Rng(5);
    for (tw, ts, ow, os) in cases {
        let p = params(tw, ts as i32, ow, os as i32, 0.02, 0.05, 1.5);
        let mut f = ForwardFilter::with_routes(&routes, n, &p).unwrap();
        let mut want = vec![1.0 / n as f64; n];
        for step in 0..6 {
            let obs: Vec<(u32, f64)> = {
                let mut locs: Vec<u32> = (0..300).map(|_| rng.below(n) as u32).collect();
                locs.sort_unstable();
                locs.dedup();
                locs.into_iter().map(|l| (l, rng.f64() * 5.0)).collect()
            };
            let got = f.step(&obs).unwrap().to_vec();
            let moved = common::scatter(tw, ts, &routes, &want);
            let mixed: Vec<f64> = moved.iter().map(|m| 0.98 * m + 0.02 / n as f64).collect();
            let pred = common::scatter(ow, os, &routes, &mixed);
            let max = obs.iter().map(|o| o.1).fold(0.0, f64::max);
            let mut o = vec![0.05f64.powf(1.5); n];
            for &(l, s) in &obs {
                o[l as usize] = (s / max).max(0.05).powf(1.5);
            }
            let post: Vec<f64> = pred.iter().zip(&o).map(|(a, b)| a * b).collect();
            let z: f64 = post.iter().sum();
            want = post.iter().map(|v| v / z).collect();
            assert_close(
                &got,
                &want,
                1e-9,
                &format!("band T {ts} O {os}, step {step}"),
            );
        }
    }
}

/// Predicting across k unobserved frames is k applications of (1 − jump) T p + jump u with no
/// O, mass moved past the route's end dropped, computed by hand here; and a filter that predicts across a gap follows a robot that moved
/// k + 1 locations where a single step stays k behind.
#[test]
fn predicting_across_missed_frames_applies_the_transition_once_per_frame() {
    let p = params(
        &[0.25, 0.5, 0.25],
        0,
        &[0.25, 0.5, 0.25],
        -1,
        0.01,
        0.01,
        1.0,
    );
    let n = 12usize;
    let mut f = ForwardFilter::with_routes(&[0..n as u32], n, &p).unwrap();
    // Before any observation the robot could be anywhere, whatever time passed.
    f.predict_frames(5);
    assert!(f.posterior().iter().all(|&x| x == 1.0 / n as f64));
    f.step(&[(2, 1.0)]).unwrap();
    let mut want = f.posterior().to_vec();
    for _ in 0..3 {
        let mut next = vec![0.01 / n as f64; n];
        for (i, &v) in want.iter().enumerate() {
            for (b, w) in [0.25, 0.5, 0.25].iter().enumerate() {
                // Mass moved past the end leaves the map.
                if i + b < n {
                    next[i + b] += 0.99 * w * v;
                }
            }
        }
        let s: f64 = next.iter().sum();
        want = next.iter().map(|x| x / s).collect();
    }
    let steps = f.steps();
    f.predict_frames(3);
    assert_close(f.posterior(), &want, 1e-12, "3 predicted frames");
    assert_eq!(f.steps(), steps, "a prediction is not an observed step");
    let before = f.posterior().to_vec();
    f.predict_frames(0);
    assert_eq!(
        f.posterior(),
        &before[..],
        "0 predicted frames change nothing"
    );

    // A robot seen at location 2, then (after 4 lost frames) at location 7: without the
    // prediction the filter's peak lags behind what the next frames confirm.
    let argmax = |p: &[f64]| {
        p.iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| i)
            .unwrap()
    };
    let mut with = ForwardFilter::with_routes(&[0..40], 40, &p).unwrap();
    let mut without = with.clone();
    for t in 0..5u32 {
        with.step(&[(t, 1.0), (t + 1, 0.2)]).unwrap();
        without.step(&[(t, 1.0), (t + 1, 0.2)]).unwrap();
    }
    // Frames 5..=8 are lost; frame 9 is seen, with an ambiguous observation.
    with.predict_frames(4);
    let obs = [(6, 1.0), (9, 1.0)];
    with.step(&obs).unwrap();
    without.step(&obs).unwrap();
    assert_eq!(argmax(with.posterior()), 9, "{:?}", with.posterior());
    assert_eq!(argmax(without.posterior()), 6, "{:?}", without.posterior());
}
