//! Banded stochastic matrices over one route, with clamped ends.
//!
//! A [`BandedMatrix`] with weights `w[0..k]` and offset `start` moves the probability mass of
//! location `i` to locations `i + start + b` with weight `w[b]` (column-stochastic "mass
//! moving" form, the same for **T** and **O**). With `weights = [0.25, 0.5, 0.25]` and
//! `start = 0` that is the thesis' **T** (stay, +1, +2); with `start = -1` the thesis' **O**.
//!
//! **Ends of a route.** Mass that would leave the route stays at the route's nearest end: mass
//! moving past the last location lands on the last location, mass moving before the first
//! lands on the first. Every column then still sums to 1, so the matrix stays stochastic, total
//! probability is kept exactly, and a robot that reaches the end of the route waits there
//! (the end is absorbing under a forward-only **T**). Only the first and the last location of a
//! route ever receive clamped mass, which is what keeps the inner loops plain shifted
//! multiply-adds over slices.

use crate::{Error, Result};

/// Largest band accepted: costs are O(N · band), so a wider band is almost surely a mistake.
pub const MAX_BAND: usize = 4096;

/// A banded, column-stochastic matrix: location `i` sends `weights[b]` of its mass to
/// `i + start + b`, clamped to the route (see the module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct BandedMatrix {
    weights: Vec<f64>,
    start: i64,
}

impl BandedMatrix {
    /// A band from weights and the offset of its first element. The weights must be finite,
    /// non-negative and sum to 1 within ±0.01 (so the thesis' 33.3/33.3/33.3 is accepted);
    /// they are then rescaled to sum to exactly 1. `name` names the parameter in errors.
    pub fn new(name: &'static str, weights: &[f64], start: i32) -> Result<BandedMatrix> {
        let bad = |problem: String| Error::InvalidParam {
            param: name,
            problem,
        };
        if weights.is_empty() {
            return Err(bad(
                "the band is empty; give at least one weight, e.g. `[1.0]` for the identity".into(),
            ));
        }
        if weights.len() > MAX_BAND {
            return Err(bad(format!(
                "the band has {} weights; at most {MAX_BAND} are accepted",
                weights.len()
            )));
        }
        if let Some((b, w)) = weights
            .iter()
            .enumerate()
            .find(|(_, w)| !w.is_finite() || **w < 0.0)
        {
            return Err(bad(format!(
                "weight {b} is {w}; weights must be finite and not negative"
            )));
        }
        let sum: f64 = weights.iter().sum();
        if (sum - 1.0).abs() > 0.01 {
            return Err(bad(format!(
                "the weights sum to {sum}; they must sum to 1 (±0.01), e.g. `[0.25, 0.5, 0.25]`"
            )));
        }
        Ok(BandedMatrix {
            weights: weights.iter().map(|w| w / sum).collect(),
            start: i64::from(start),
        })
    }

    /// The identity: every location keeps its mass.
    pub fn identity() -> BandedMatrix {
        BandedMatrix {
            weights: vec![1.0],
            start: 0,
        }
    }

    /// The weights, summing to 1.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// Offset of the first weight: `weights[b]` moves mass by `start + b` locations.
    pub fn start(&self) -> i64 {
        self.start
    }

    /// Smallest and largest move, `start` and `start + len - 1`.
    pub fn shifts(&self) -> (i64, i64) {
        (self.start, self.start + self.weights.len() as i64 - 1)
    }

    /// Whether this is the identity (one weight, no move), so callers can skip a pass.
    pub fn is_identity(&self) -> bool {
        self.start == 0 && self.weights.len() == 1
    }

    /// The band of `self · first` (apply `first`, then `self`) away from the route ends: the
    /// convolution of the two bands. Near the ends the clamped product differs slightly.
    pub fn compose(&self, first: &BandedMatrix) -> BandedMatrix {
        let mut weights = vec![0.0; self.weights.len() + first.weights.len() - 1];
        for (a, wa) in self.weights.iter().enumerate() {
            for (b, wb) in first.weights.iter().enumerate() {
                weights[a + b] += wa * wb;
            }
        }
        BandedMatrix {
            weights,
            start: self.start + first.start,
        }
    }

    /// The same band on another support `[start, start + len)`: weights outside are dropped,
    /// and `mix` of uniform mass over the support is blended in so that EM (which cannot move
    /// a zero weight) can find moves the starting band did not have.
    pub fn on_support(&self, start: i64, len: usize, mix: f64) -> BandedMatrix {
        let len = len.max(1);
        let mut weights = vec![0.0; len];
        for (b, w) in self.weights.iter().enumerate() {
            let at = self.start + b as i64 - start;
            if (0..len as i64).contains(&at) {
                weights[at as usize] += w;
            }
        }
        let kept: f64 = weights.iter().sum();
        let mix = if kept > 0.0 { mix } else { 1.0 };
        for w in &mut weights {
            *w = (1.0 - mix) * (*w / kept.max(f64::MIN_POSITIVE)) + mix / len as f64;
        }
        BandedMatrix { weights, start }
    }

    /// A band from raw (already normalised) weights; crate-internal, for learned bands.
    pub(crate) fn from_parts(weights: Vec<f64>, start: i64) -> BandedMatrix {
        BandedMatrix { weights, start }
    }

    /// The dense `n × n` matrix of one route, `m[dst][src]`, for tests and small debugging.
    pub fn to_dense(&self, n: usize) -> Vec<Vec<f64>> {
        let mut m = vec![vec![0.0; n]; n];
        for src in 0..n {
            for (b, w) in self.weights.iter().enumerate() {
                let dst = clamp(src as i64 + self.start + b as i64, n);
                if let Some(cell) = m.get_mut(dst).and_then(|row| row.get_mut(src)) {
                    *cell += w;
                }
            }
        }
        m
    }

    /// The route indices `gather` reads to write `dst_lo..dst_hi` of a route of `n`: the shifted
    /// window, widened to the route's end where the window touches it (mass clamped there comes
    /// from every location that would move past it).
    pub(crate) fn source_window(&self, n: usize, dst_lo: usize, dst_hi: usize) -> (usize, usize) {
        let (min_s, max_s) = self.shifts();
        let n = n as i64;
        let lo = if dst_lo == 0 {
            0
        } else {
            (dst_lo as i64 - max_s).clamp(0, n)
        };
        let hi = if dst_hi as i64 >= n {
            n
        } else {
            (dst_hi as i64 - min_s).clamp(lo, n)
        };
        (lo as usize, hi.max(lo) as usize)
    }

    /// `dst += scale · M src` on the route indices `dst_lo..dst_lo + dst.len()` of a route of
    /// `n` locations, reading `src`, which holds route indices `src_lo..src_lo + src.len()`.
    ///
    /// `src` must cover every index `dst` reads (anything outside it counts as zero): see
    /// [`BandedMatrix::source_window`].
    pub(crate) fn gather(
        &self,
        scale: f64,
        n: usize,
        src: &[f64],
        src_lo: usize,
        dst: &mut [f64],
        dst_lo: usize,
    ) {
        let n = n as i64;
        let (src_lo, src_hi) = (src_lo as i64, (src_lo + src.len()) as i64);
        let (dst_lo, dst_hi) = (dst_lo as i64, (dst_lo + dst.len()) as i64);
        if dst.is_empty() || src.is_empty() {
            return;
        }
        for (b, &w) in self.weights.iter().enumerate() {
            if w == 0.0 {
                continue;
            }
            let w = w * scale;
            let shift = self.start + b as i64;
            // dst[i] += w * src[i - shift] wherever both ends lie in the route and the windows.
            let lo = dst_lo.max(shift).max(src_lo + shift);
            let hi = dst_hi.min(n + shift).min(src_hi + shift);
            if lo < hi {
                let d = &mut dst[(lo - dst_lo) as usize..(hi - dst_lo) as usize];
                let s = &src[(lo - shift - src_lo) as usize..(hi - shift - src_lo) as usize];
                axpy(w, s, d);
            }
            // Mass pushed past either end lands on that end.
            if shift < 0 && dst_lo == 0 {
                let hi = (-shift).min(n).min(src_hi);
                if src_lo < hi {
                    dst[0] += w * sum(&src[..(hi - src_lo) as usize]);
                }
            }
            if shift > 0 && dst_hi == n && n > 0 {
                let lo = (n - shift).max(0).max(src_lo);
                if lo < src_hi
                    && let Some(last) = dst.last_mut()
                {
                    *last += w * sum(&src[(lo - src_lo) as usize..]);
                }
            }
        }
    }

    /// `dst += scale · Mᵀ src` over a whole route (`src.len() == dst.len() == n`): what each
    /// location's mass would meet, `dst[i] += w_b · src[clamp(i + shift_b)]`.
    pub(crate) fn gather_transpose(&self, scale: f64, src: &[f64], dst: &mut [f64]) {
        let n = src.len().min(dst.len()) as i64;
        if n == 0 {
            return;
        }
        let (first, last) = (src[0], src[n as usize - 1]);
        for (b, &w) in self.weights.iter().enumerate() {
            if w == 0.0 {
                continue;
            }
            let w = w * scale;
            let shift = self.start + b as i64;
            // Interior: i + shift inside the route.
            let lo = (-shift).max(0).min(n);
            let hi = (n - shift).min(n).max(lo);
            if lo < hi {
                let d = &mut dst[lo as usize..hi as usize];
                let s = &src[(lo + shift) as usize..(hi + shift) as usize];
                axpy(w, s, d);
            }
            for d in &mut dst[..lo as usize] {
                *d += w * first;
            }
            for d in &mut dst[hi as usize..n as usize] {
                *d += w * last;
            }
        }
    }
}

/// Route index `i` clamped to `0..n`.
pub(crate) fn clamp(i: i64, n: usize) -> usize {
    i.clamp(0, n as i64 - 1) as usize
}

/// `d += w · s`, elementwise; a plain zip the compiler vectorises.
#[inline]
pub(crate) fn axpy(w: f64, s: &[f64], d: &mut [f64]) {
    for (d, s) in d.iter_mut().zip(s) {
        *d += w * s;
    }
}

/// Sum with eight independent accumulators: vectorisable, and the same result on any thread
/// count because the order is fixed by position alone.
#[inline]
pub(crate) fn sum(x: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let chunks = x.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, v) in acc.iter_mut().zip(c) {
            *a += v;
        }
    }
    let mut total =
        ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for v in rest {
        total += v;
    }
    total
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    fn dense_apply(m: &[Vec<f64>], x: &[f64]) -> Vec<f64> {
        m.iter()
            .map(|row| row.iter().zip(x).map(|(a, b)| a * b).sum())
            .collect()
    }

    #[test]
    fn rejects_bad_bands_and_rescales_thirds() {
        assert!(BandedMatrix::new("t", &[], 0).is_err());
        assert!(BandedMatrix::new("t", &[0.5, 0.6], 0).is_err());
        assert!(BandedMatrix::new("t", &[1.5, -0.5], 0).is_err());
        assert!(BandedMatrix::new("t", &[f64::NAN], 0).is_err());
        let thirds = BandedMatrix::new("t", &[0.333, 0.333, 0.333], 0).unwrap();
        assert!((thirds.weights().iter().sum::<f64>() - 1.0).abs() < 1e-15);
        let err = BandedMatrix::new("transition", &[0.25, 0.5, 0.52], 0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("transition") && err.contains("sum"), "{err}");
    }

    #[test]
    fn thesis_transition_moves_mass_forward_and_keeps_it_at_the_end() {
        let t = BandedMatrix::new("t", &[0.25, 0.5, 0.25], 0).unwrap();
        let d = t.to_dense(4);
        // Column 2 (one before the last): stay 0.25, +1 0.5, +2 would leave → last gets 0.75.
        assert_eq!([d[0][2], d[1][2], d[2][2], d[3][2]], [0.0, 0.0, 0.25, 0.75]);
        // The last location keeps everything.
        assert_eq!(d[3][3], 1.0);
        for src in 0..4 {
            let col: f64 = d.iter().map(|row| row[src]).sum();
            assert!((col - 1.0).abs() < 1e-15);
        }
    }

    #[test]
    fn gather_matches_dense_for_every_window() {
        let bands = [
            (vec![0.25, 0.5, 0.25], 0),
            (vec![0.25, 0.5, 0.25], -1),
            (vec![0.1, 0.2, 0.3, 0.4], -5),
            (vec![0.6, 0.4], 3),
            (vec![1.0], 0),
        ];
        let x: Vec<f64> = (0..13).map(|i| 1.0 + (i * 7 % 5) as f64).collect();
        for (w, s) in bands {
            let m = BandedMatrix::new("t", &w, s).unwrap();
            for n in [1usize, 2, 3, 7, 13] {
                let x = &x[..n];
                let want = dense_apply(&m.to_dense(n), x);
                let mut got = vec![0.0; n];
                m.gather(1.0, n, x, 0, &mut got, 0);
                for (g, w) in got.iter().zip(&want) {
                    assert!(
                        (g - w).abs() < 1e-12,
                        "band {m:?} n {n}: {got:?} vs {want:?}"
                    );
                }
                // Windowed: every dst window, with the minimal src window.
                for lo in 0..n {
                    for hi in lo + 1..=n {
                        let (s0, s1) = m.source_window(n, lo, hi);
                        let mut d = vec![0.0; hi - lo];
                        m.gather(1.0, n, &x[s0..s1], s0, &mut d, lo);
                        for (k, v) in d.iter().enumerate() {
                            assert!(
                                (v - want[lo + k]).abs() < 1e-12,
                                "{m:?} n {n} lo {lo} hi {hi} s0 {s0} s1 {s1} k {k}: {d:?} vs {want:?}"
                            );
                        }
                    }
                }
                // Transpose.
                let dense = m.to_dense(n);
                let want_t: Vec<f64> = (0..n)
                    .map(|i| (0..n).map(|j| dense[j][i] * x[j]).sum())
                    .collect();
                let mut got_t = vec![0.0; n];
                m.gather_transpose(1.0, x, &mut got_t);
                for (g, w) in got_t.iter().zip(&want_t) {
                    assert!((g - w).abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn compose_is_the_product_away_from_the_ends() {
        let t = BandedMatrix::new("t", &[0.25, 0.5, 0.25], 0).unwrap();
        let o = BandedMatrix::new("o", &[0.25, 0.5, 0.25], -1).unwrap();
        let c = o.compose(&t);
        assert_eq!(c.start(), -1);
        assert_eq!(c.weights(), &[0.0625, 0.25, 0.375, 0.25, 0.0625]);
        let sup = c.on_support(-2, 7, 0.0);
        assert_eq!(sup.weights()[0], 0.0);
        assert_eq!(sup.weights()[3], 0.375);
        let mixed = c.on_support(-2, 7, 0.07);
        assert!(mixed.weights().iter().all(|w| *w > 0.0));
        assert!((mixed.weights().iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn eight_lane_sum_is_exact_on_integers() {
        let x: Vec<f64> = (0..1001).map(f64::from).collect();
        assert_eq!(sum(&x), 500_500.0);
    }
}
