//! Synthetic descriptors for the tests and the benchmark.
#![allow(dead_code)]

use larc_schemas::descriptors::DescriptorRow;

/// SplitMix64, independent of the crate's own generator.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.uniform() * n as f64) as usize % n
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u = self.uniform().max(1e-300);
        let v = self.uniform();
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}

/// `per` points around each centre (row-major centres of `dim`), Gaussian with `sigma`.
/// Returns the data and each point's centre index; points are interleaved across centres.
pub fn blobs(centres: &[Vec<f32>], per: usize, sigma: f64, seed: u64) -> (Vec<f32>, Vec<usize>) {
    let mut rng = Rng(seed);
    let mut data = Vec::new();
    let mut truth = Vec::new();
    for _ in 0..per {
        for (c, centre) in centres.iter().enumerate() {
            for &v in centre {
                data.push(v + (sigma * rng.normal()) as f32);
            }
            truth.push(c);
        }
    }
    (data, truth)
}

/// Histogram-like descriptors: non-negative, L1-normalised, clustered hierarchically.
/// `branching` prototypes at the top level, each with `branching` sub-prototypes, and so on
/// for `levels` levels; each descriptor is a leaf prototype plus noise, clamped and normalised.
pub fn histograms(n: usize, dim: usize, branching: usize, levels: usize, seed: u64) -> Vec<f32> {
    let mut rng = Rng(seed);
    // Prototypes as unnormalised non-negative vectors, refined level by level.
    let mut protos: Vec<Vec<f64>> = vec![vec![1.0; dim]];
    let mut scale = 1.0;
    for _ in 0..levels {
        let mut next = Vec::with_capacity(protos.len() * branching);
        for p in &protos {
            for _ in 0..branching {
                next.push(
                    p.iter()
                        .map(|&v| (v + scale * (-rng.uniform().max(1e-12).ln() - 1.0)).max(0.0))
                        .collect(),
                );
            }
        }
        protos = next;
        scale *= 0.5;
    }
    let mut data = Vec::with_capacity(n * dim);
    for _ in 0..n {
        let p = &protos[rng.below(protos.len())];
        let row: Vec<f64> = p
            .iter()
            .map(|&v| (v + 0.1 * scale * rng.normal()).max(0.0))
            .collect();
        let sum: f64 = row.iter().sum::<f64>().max(1e-12);
        data.extend(row.iter().map(|v| (v / sum) as f32));
    }
    data
}

/// Histogram-like descriptors without cluster structure: every bin exponential, normalised
/// (a flat Dirichlet), the worst case for k-means convergence.
pub fn flat_histograms(n: usize, dim: usize, seed: u64) -> Vec<f32> {
    let mut rng = Rng(seed);
    let mut data = Vec::with_capacity(n * dim);
    let mut row = vec![0.0f64; dim];
    for _ in 0..n {
        for v in row.iter_mut() {
            *v = -rng.uniform().max(1e-12).ln();
        }
        let sum: f64 = row.iter().sum();
        data.extend(row.iter().map(|v| (v / sum) as f32));
    }
    data
}

/// Descriptor rows of one traversal from per-channel flat data.
pub fn rows(channels: &[(&str, &[f32], usize)]) -> Vec<DescriptorRow> {
    let mut out = Vec::new();
    for &(channel, data, dim) in channels {
        for (i, v) in data.chunks_exact(dim).enumerate() {
            out.push(DescriptorRow {
                traversal: "synthetic".into(),
                frame_index: (i / 20) as u32,
                keypoint: (i % 20) as u32,
                channel: channel.into(),
                values: v.to_vec(),
                radius_px: 8.0,
                clipped: false,
                grey: false,
            });
        }
    }
    out
}
