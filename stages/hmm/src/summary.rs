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
    let top_k = top_k.max(1);
    let mut top: Vec<(u32, f64)> = Vec::with_capacity(top_k + 1);
    let mut threshold = f64::NEG_INFINITY;
    let mut entropy = 0.0;
    for (i, &p) in posterior.iter().enumerate() {
        entropy += plogp(p);
        if p > threshold || top.len() < top_k {
            let at = top.partition_point(|&(_, q)| q >= p);
            if at < top_k {
                top.insert(at, (i as u32, p));
                top.truncate(top_k);
                if top.len() == top_k {
                    threshold = top[top_k - 1].1;
                }
            }
        }
    }
    let (argmax, probability) = top.first().copied().unwrap_or((0, 0.0));
    let peak_entropy = peak_entropy(posterior, routes, argmax as usize, peak_window);
    Summary {
        argmax,
        probability,
        entropy,
        peak_entropy,
        top,
    }
}

/// Positional entropy in bits, thesis eq. 4.2.
pub fn entropy_bits(posterior: &[f64]) -> f64 {
    posterior.iter().map(|&p| plogp(p)).sum()
}

/// −p log₂ p, 0 at p = 0.
#[inline]
fn plogp(p: f64) -> f64 {
    if p > 0.0 { -p * p.log2() } else { 0.0 }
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
    posterior
        .get(lo..hi)
        .map(|w| w.iter().map(|&p| plogp(p)).sum())
        .unwrap_or(0.0)
}

#[cfg(test)]
#[allow(clippy::single_range_in_vec_init)]
mod tests {
    use super::*;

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
