//! Test helpers: a straightforward dense-matrix filter to check the banded one against, and a
//! seeded PRNG.
#![allow(dead_code, clippy::needless_range_loop)]

use std::ops::Range;

/// SplitMix64: small, seeded, good enough for test data.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
    /// Index drawn with probabilities proportional to `w`.
    pub fn pick(&mut self, w: &[f64]) -> usize {
        let total: f64 = w.iter().sum();
        let mut x = self.f64() * total;
        for (i, v) in w.iter().enumerate() {
            if x < *v {
                return i;
            }
            x -= v;
        }
        w.len() - 1
    }
}

/// Dense `n × n` clamped band for one route, written independently of the crate: `m[dst][src]`.
pub fn dense_band(weights: &[f64], start: i64, n: usize) -> Vec<Vec<f64>> {
    let mut m = vec![vec![0.0; n]; n];
    for src in 0..n {
        for (b, w) in weights.iter().enumerate() {
            let mut dst = src as i64 + start + b as i64;
            if dst < 0 {
                dst = 0;
            }
            if dst >= n as i64 {
                dst = n as i64 - 1;
            }
            m[dst as usize][src] += w;
        }
    }
    m
}

/// Block-diagonal dense matrix of a map.
pub fn dense_map(weights: &[f64], start: i64, routes: &[Range<u32>], n: usize) -> Vec<Vec<f64>> {
    let mut m = vec![vec![0.0; n]; n];
    for r in routes {
        let (a, len) = (r.start as usize, r.len());
        let b = dense_band(weights, start, len);
        for i in 0..len {
            for j in 0..len {
                m[a + i][a + j] = b[i][j];
            }
        }
    }
    m
}

pub fn matvec(m: &[Vec<f64>], x: &[f64]) -> Vec<f64> {
    m.iter()
        .map(|row| row.iter().zip(x).map(|(a, b)| a * b).sum())
        .collect()
}

/// The textbook filter: p' = α · o ∘ (O (((1 − j) T + j/N) p)), observation
/// o_i = max(s_i / max, floor)^beta (all ones when nothing scores).
pub struct DenseFilter {
    pub n: usize,
    pub t: Vec<Vec<f64>>,
    pub o: Vec<Vec<f64>>,
    pub jump: f64,
    pub floor: f64,
    pub beta: f64,
    pub p: Vec<f64>,
    pub log_evidence: f64,
}

impl DenseFilter {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        routes: &[Range<u32>],
        n: usize,
        t: (&[f64], i64),
        o: (&[f64], i64),
        jump: f64,
        floor: f64,
        beta: f64,
    ) -> Self {
        let norm = |w: &[f64]| {
            let s: f64 = w.iter().sum();
            w.iter().map(|x| x / s).collect::<Vec<_>>()
        };
        DenseFilter {
            n,
            t: dense_map(&norm(t.0), t.1, routes, n),
            o: dense_map(&norm(o.0), o.1, routes, n),
            jump,
            floor,
            beta,
            p: vec![1.0 / n as f64; n],
            log_evidence: 0.0,
        }
    }

    pub fn observation(&self, obs: &[(u32, f64)]) -> Vec<f64> {
        let max = obs.iter().map(|o| o.1).fold(0.0, f64::max);
        let mut s = vec![0.0; self.n];
        for &(l, v) in obs {
            s[l as usize] = v;
        }
        s.iter()
            .map(|&v| {
                if max > 0.0 {
                    (v / max).max(self.floor).powf(self.beta)
                } else {
                    1.0
                }
            })
            .collect()
    }

    pub fn step(&mut self, obs: &[(u32, f64)]) -> &[f64] {
        let moved = matvec(&self.t, &self.p);
        let mass: f64 = self.p.iter().sum();
        let mixed: Vec<f64> = moved
            .iter()
            .map(|m| (1.0 - self.jump) * m + self.jump * mass / self.n as f64)
            .collect();
        let pred = matvec(&self.o, &mixed);
        let o = self.observation(obs);
        let post: Vec<f64> = pred.iter().zip(&o).map(|(a, b)| a * b).collect();
        let z: f64 = post.iter().sum();
        let oz: f64 = o.iter().sum();
        self.log_evidence = (z / oz).ln();
        self.p = post.iter().map(|v| v / z).collect();
        &self.p
    }
}

/// `dst = M src` over one map by scattering every location's mass (O(N · band), written
/// independently of the crate's gather), for maps too large for a dense matrix.
pub fn scatter(weights: &[f64], start: i64, routes: &[Range<u32>], src: &[f64]) -> Vec<f64> {
    let mut dst = vec![0.0; src.len()];
    for r in routes {
        let (a, n) = (r.start as i64, r.len() as i64);
        for i in 0..n {
            for (b, w) in weights.iter().enumerate() {
                let j = (i + start + b as i64).clamp(0, n - 1);
                dst[(a + j) as usize] += w * src[(a + i) as usize];
            }
        }
    }
    dst
}
