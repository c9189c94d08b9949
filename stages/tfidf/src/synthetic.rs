//! Synthetic words with a realistic term distribution, for tests, benchmarks and demos that
//! need many locations without running the vision front end.
//!
//! The model follows what a vocabulary tree (k = 10, depth 3 by default) does to real
//! descriptors. Leaf words are Zipf-distributed (`p(rank r) ∝ r^-s`, the ranking a seeded
//! permutation of the leaves, so popular leaves spread over the tree), and a word's path holds
//! its ancestors: `path[l-1] = leaf / k^(depth-l)`. Every place along a route has its own
//! landmarks (one leaf per keypoint and channel); consecutive places share about half of them,
//! as neighbouring frames of a route do. A traversal observes every place once: each keypoint
//! shows the place's landmark, or with probability `noise` a fresh Zipf word (viewpoint,
//! lighting, clutter).

use larc_schemas::words::WordRow;

/// Parameters of the synthetic world.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticParams {
    /// Places along the route (one frame per place in every traversal).
    pub places: u32,
    /// Keypoints per frame (thesis: 20).
    pub keypoints: u32,
    /// Channel names.
    pub channels: Vec<String>,
    /// Branching factor of the vocabulary tree.
    pub k: u32,
    /// Depth of the vocabulary tree (levels per path).
    pub depth: u32,
    /// Zipf exponent of the leaf distribution.
    pub zipf: f64,
    /// Probability that a landmark of a place carries on to the next place.
    pub carry: f64,
    pub seed: u64,
}

impl Default for SyntheticParams {
    fn default() -> Self {
        SyntheticParams {
            places: 1000,
            keypoints: 20,
            channels: vec!["colour".into(), "edge".into(), "texture".into()],
            k: 10,
            depth: 3,
            zipf: 1.0,
            carry: 0.5,
            seed: 1,
        }
    }
}

/// A seeded SplitMix64 generator (Steele, Lea & Flood 2014): small, fast, reproducible.
#[derive(Clone, Debug)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: u64) -> u64 {
        ((u128::from(self.next_u64()) * u128::from(n.max(1))) >> 64) as u64
    }
}

/// A synthetic world: its places' landmarks and the Zipf word distribution.
#[derive(Clone, Debug)]
pub struct Synthetic {
    params: SyntheticParams,
    cdf: Vec<f64>,
    perm: Vec<u32>,
    /// `landmarks[(place * channels + channel) * keypoints + kp]` = leaf.
    landmarks: Vec<u32>,
}

impl Synthetic {
    /// Draws the world.
    pub fn new(params: &SyntheticParams) -> Synthetic {
        let leaves = params.k.max(1).saturating_pow(params.depth.max(1)) as usize;
        let mut rng = SplitMix64(params.seed);
        let mut cdf = Vec::with_capacity(leaves);
        let mut total = 0.0;
        for r in 0..leaves {
            total += ((r + 1) as f64).powf(-params.zipf);
            cdf.push(total);
        }
        for c in &mut cdf {
            *c /= total;
        }
        let mut perm: Vec<u32> = (0..leaves as u32).collect();
        for i in (1..leaves).rev() {
            let j = rng.below(i as u64 + 1) as usize;
            perm.swap(i, j);
        }
        let mut world = Synthetic {
            params: params.clone(),
            cdf,
            perm,
            landmarks: Vec::new(),
        };
        let per_place = params.channels.len() * params.keypoints as usize;
        let mut landmarks = Vec::with_capacity(params.places as usize * per_place);
        for p in 0..params.places as usize {
            for i in 0..per_place {
                let keep = p > 0 && rng.unit() < params.carry;
                let leaf = if keep {
                    landmarks[(p - 1) * per_place + i]
                } else {
                    world.draw(&mut rng)
                };
                landmarks.push(leaf);
            }
        }
        world.landmarks = landmarks;
        world
    }

    /// A Zipf-distributed leaf.
    pub fn draw(&self, rng: &mut SplitMix64) -> u32 {
        let u = rng.unit();
        let r = self.cdf.partition_point(|&c| c < u).min(self.cdf.len() - 1);
        self.perm[r]
    }

    /// The label path of a leaf: its ancestor at every level.
    pub fn path(&self, leaf: u32) -> Vec<u32> {
        let (k, depth) = (self.params.k.max(1), self.params.depth.max(1));
        (1..=depth)
            .map(|l| leaf / k.saturating_pow(depth - l))
            .collect()
    }

    /// The words of one traversal through places `0..places`, frame `p` at place `p`: each
    /// keypoint shows its landmark, or with probability `noise` a fresh word.
    pub fn traversal(&self, name: &str, noise: f64, seed: u64) -> Vec<WordRow> {
        let mut rng = SplitMix64(seed ^ 0x005E_ED0F_7A5E);
        let p = &self.params;
        let per_place = p.channels.len() * p.keypoints as usize;
        let mut rows = Vec::with_capacity(p.places as usize * per_place);
        for place in 0..p.places {
            for (c, channel) in p.channels.iter().enumerate() {
                for kp in 0..p.keypoints {
                    let i = place as usize * per_place + c * p.keypoints as usize + kp as usize;
                    let leaf = if rng.unit() < noise {
                        self.draw(&mut rng)
                    } else {
                        self.landmarks[i]
                    };
                    rows.push(WordRow {
                        traversal: name.to_owned(),
                        frame_index: place,
                        keypoint: kp,
                        channel: channel.clone(),
                        path: self.path(leaf),
                    });
                }
            }
        }
        rows
    }
}
