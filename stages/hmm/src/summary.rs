//! What a belief says: argmax, top K, positional entropy (thesis eq. 4.2) and peak entropy.

use std::ops::Range;

use serde::{Deserialize, Serialize};

/// A belief summarised.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Most probable location; ties go to the lowest id.
    pub argmax: u32,
    /// Its probability.
    pub probability: f64,
    /// Positional entropy H = −Σ p log₂ p in bits (thesis eq. 4.2; the thesis' 10.66 for about
    /// 1,800 locations, log₂ 1800 = 10.8, says it used bits too).
    pub entropy: f64,
    /// The part of H from locations within ±`peak_window / 2` of the argmax, inside the
    /// argmax's route (thesis §4.3: "entropy within a 20-frame window around the peak").
    pub peak_entropy: f64,
    /// The `top_k` most probable locations, most probable first (ties: lowest id first).
    pub top: Vec<(u32, f64)>,
}

/// Summarises `posterior` (summing to 1) over a map split into `routes`.
pub fn summarize(
    posterior: &[f64],
    routes: &[Range<usize>],
    top_k: usize,
    peak_window: u32,
) -> Summary {
    let top = top_k_of(posterior, top_k.max(1));
    let (argmax, probability) = top.first().copied().unwrap_or((0, 0.0));
    Summary {
        argmax,
        probability,
        entropy: entropy_bits(posterior),
        peak_entropy: peak_entropy(posterior, routes, argmax as usize, peak_window),
        top,
    }
}

/// The `k` largest entries, largest first, ties by lowest index. A chunk is looked at
/// element by element only when its maximum beats the current k-th value, so the scan is a
/// vectorised max over almost all of the belief.
fn top_k_of(p: &[f64], k: usize) -> Vec<(u32, f64)> {
    const CHUNK: usize = 16;
    let mut top: Vec<(u32, f64)> = Vec::with_capacity(k + 1);
    let mut threshold = f64::NEG_INFINITY;
    for (c, chunk) in p.chunks(CHUNK).enumerate() {
        let max = chunk.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if !(max > threshold || top.len() < k) {
            continue;
        }
        for (j, &v) in chunk.iter().enumerate() {
            if v > threshold || top.len() < k {
                let at = top.partition_point(|&(_, q)| q >= v);
                if at < k {
                    top.insert(at, ((c * CHUNK + j) as u32, v));
                    top.truncate(k);
                    if top.len() == k {
                        threshold = top[k - 1].1;
                    }
                }
            }
        }
    }
    top
}

/// Positional entropy in bits, thesis eq. 4.2: −Σ p log₂ p, with 0 log 0 = 0.
///
/// log₂ is computed from the float's exponent and a short series for the mantissa (relative
/// error below 1e-13), branch-free so that the loop vectorises, and blocks of 16 beliefs all
/// below 1e-18 are skipped (together they add less than 1e-15 bits): a belief of a million
/// locations is summed in one to three milliseconds instead of the several a libm call per
/// entry takes, which matters for multistart runs (one summary per step of every run).
pub fn entropy_bits(posterior: &[f64]) -> f64 {
    const BLOCK: usize = 16;
    const NEGLIGIBLE: f64 = 1e-18;
    let mut acc = [0.0f64; 8];
    let blocks = posterior.chunks_exact(BLOCK);
    let rest = blocks.remainder();
    for b in blocks {
        let max = b.iter().fold(0.0f64, |m, &p| if p > m { p } else { m });
        if max < NEGLIGIBLE {
            continue;
        }
        for half in b.chunks_exact(8) {
            for (a, &p) in acc.iter_mut().zip(half) {
                *a += neg_p_log2_p(p);
            }
        }
    }
    let mut h = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for &p in rest {
        h += neg_p_log2_p(p);
    }
    h
}

/// −p log₂ p for 0 ≤ p ≤ 1 (exactly 0 at p = 0), branch-free.
#[inline(always)]
fn neg_p_log2_p(p: f64) -> f64 {
    use std::f64::consts::{LOG2_E, SQRT_2};
    // 2^52 as a double: OR-ing an integer below 2^52 into its mantissa and subtracting 2^52
    // gives that integer as a double, without an int → float conversion (none in SSE2).
    const TWO52_BITS: u64 = 0x4330_0000_0000_0000;
    const TWO52: f64 = 4_503_599_627_370_496.0;
    let bits = p.to_bits();
    let e = f64::from_bits(TWO52_BITS | (bits >> 52)) - TWO52 - 1023.0;
    // Mantissa in [1, 2), folded into [√½, √2) so the series below converges fast.
    let m = f64::from_bits((bits & 0x000F_FFFF_FFFF_FFFF) | 0x3FF0_0000_0000_0000);
    let big = m > SQRT_2;
    let m = if big { m * 0.5 } else { m };
    let e = if big { e + 1.0 } else { e };
    // ln m = 2 atanh t = 2t (1 + t²/3 + t⁴/5 + …), t = (m − 1)/(m + 1), |t| ≤ 0.1716.
    let t = (m - 1.0) / (m + 1.0);
    let t2 = t * t;
    let series = 1.0
        + t2 * (1.0 / 3.0
            + t2 * (1.0 / 5.0
                + t2 * (1.0 / 7.0
                    + t2 * (1.0 / 9.0
                        + t2 * (1.0 / 11.0 + t2 * (1.0 / 13.0 + t2 * (1.0 / 15.0)))))));
    -p * (e + 2.0 * t * series * LOG2_E)
}

/// Entropy terms of the locations within ±`window / 2` of `at`, clipped to `at`'s route.
pub fn peak_entropy(posterior: &[f64], routes: &[Range<usize>], at: usize, window: u32) -> f64 {
    let route = routes
        .iter()
        .find(|r| r.contains(&at))
        .cloned()
        .unwrap_or(0..posterior.len());
    let half = (window / 2) as usize;
    let lo = at.saturating_sub(half).max(route.start);
    let hi = at
        .saturating_add(half + 1)
        .min(route.end)
        .min(posterior.len());
    posterior.get(lo..hi).map(entropy_bits).unwrap_or(0.0)
}

#[cfg(test)]
#[allow(clippy::single_range_in_vec_init)]
mod tests {
    use super::*;

    #[test]
    fn fast_log2_matches_libm() {
        let mut x = 1e-300f64;
        while x < 1.0 {
            for f in [
                1.0,
                1.1,
                1.2345,
                std::f64::consts::SQRT_2,
                1.4143,
                1.5,
                1.99,
            ] {
                let p = (x * f).min(1.0);
                let want = -p * p.log2();
                let got = neg_p_log2_p(p);
                assert!(
                    (got - want).abs() <= 1e-13 * want.abs() + 1e-300,
                    "{p}: {got} vs {want}"
                );
            }
            x *= 3.7;
        }
        assert_eq!(neg_p_log2_p(0.0), 0.0);
        assert_eq!(neg_p_log2_p(1.0), 0.0);
        assert!(neg_p_log2_p(5e-324).abs() < 1e-300);
    }

    #[test]
    fn entropy_skips_only_negligible_blocks() {
        let mut p = vec![1e-19f64; 1000];
        p[500] = 0.25;
        p[501] = 0.75;
        let want: f64 = p.iter().map(|&q| -q * q.log2()).sum();
        let got = entropy_bits(&p);
        assert!((got - want).abs() < 1e-13, "{got} vs {want}");
        let flat = vec![1.0 / 1000.0; 1000];
        assert!((entropy_bits(&flat) - 1000f64.log2()).abs() < 1e-12);
    }

    #[test]
    fn top_k_matches_a_full_sort() {
        let p: Vec<f64> = (0..1000u64).map(|i| ((i * 7919) % 101) as f64).collect();
        let mut want: Vec<(u32, f64)> = p.iter().enumerate().map(|(i, &v)| (i as u32, v)).collect();
        want.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        for k in [1, 3, 10, 37] {
            assert_eq!(top_k_of(&p, k), want[..k].to_vec());
        }
    }

    #[test]
    fn uniform_over_a_power_of_two_has_that_many_bits() {
        for k in 0..12 {
            let n = 1usize << k;
            let p = vec![1.0 / n as f64; n];
            let s = summarize(&p, &[0..n], 3, 20);
            assert!((s.entropy - k as f64).abs() < 1e-9, "{k}: {}", s.entropy);
            assert_eq!(s.argmax, 0, "ties go to the lowest id");
        }
    }

    #[test]
    fn top_k_is_sorted_with_ties_by_id_and_peak_stays_in_its_route() {
        let p = [0.05, 0.3, 0.05, 0.3, 0.1, 0.2];
        let s = summarize(&p, &[0..3, 3..6], 4, 20);
        assert_eq!(s.top, vec![(1, 0.3), (3, 0.3), (5, 0.2), (4, 0.1)]);
        assert_eq!(s.argmax, 1);
        // The window ±10 around location 1 is its route, 0..3.
        let want: f64 = p[..3].iter().map(|&q| -q * q.log2()).sum();
        assert!((s.peak_entropy - want).abs() < 1e-12);
        // A window of 2 frames: ±1 location.
        let narrow = peak_entropy(&p, &[0..6], 4, 2);
        let want: f64 = p[3..6].iter().map(|&q| -q * q.log2()).sum();
        assert!((narrow - want).abs() < 1e-12);
        assert!((s.entropy - entropy_bits(&p)).abs() < 1e-12);
    }
}
