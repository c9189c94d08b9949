//! Seeded randomness and lattice noise.
//!
//! Everything random in the generator comes from here, so that a seed fixes every byte of the
//! output. SplitMix64 is small, fast and passes BigCrush; the lattice hash is its finaliser.

/// SplitMix64 (Steele, Lea & Flood 2014).
#[derive(Clone, Debug)]
pub(crate) struct Rng(u64);

impl Rng {
    pub(crate) fn new(seed: u64) -> Self {
        Rng(seed ^ 0x9e37_79b9_7f4a_7c15)
    }

    /// A generator for a named sub-stream, so that adding draws to one part of the generator
    /// does not shift the numbers every other part sees.
    pub(crate) fn fork(&self, stream: u64) -> Self {
        Rng(mix(self.0, stream))
    }

    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        finalise(self.0)
    }

    /// Uniform in [0, 1).
    pub(crate) fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform in [lo, hi).
    pub(crate) fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f32()
    }

    /// Uniform in 0..n (n > 0).
    pub(crate) fn below(&mut self, n: usize) -> usize {
        (((self.next_u64() >> 32) * n as u64) >> 32) as usize
    }

    pub(crate) fn chance(&mut self, p: f32) -> bool {
        self.f32() < p
    }

    /// Fisher-Yates.
    pub(crate) fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i + 1);
            items.swap(i, j);
        }
    }
}

fn finalise(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Combines two words into a well-mixed one.
pub(crate) fn mix(a: u64, b: u64) -> u64 {
    finalise(a ^ finalise(b.wrapping_add(0x632b_e59b_d9b4_e019)))
}

/// A hash of a lattice point, uniform in [0, 1).
#[inline]
pub(crate) fn lattice(seed: u64, x: i32, y: i32) -> f32 {
    let key = (u64::from(x as u32) << 32) | u64::from(y as u32);
    (finalise(seed ^ key.wrapping_mul(0x9e37_79b9_7f4a_7c15)) >> 40) as f32 / (1u64 << 24) as f32
}

/// Rounds to the nearest integer for |x| < 2²², by adding 1.5 · 2²³ so that the integer lands
/// in the mantissa. Rust's `as` casts saturate and map NaN to 0, which costs a compare-and-move
/// chain per cast; this is two instructions, and out-of-range input gives a wrong but harmless
/// value (every use masks or clamps it).
#[inline(always)]
pub(crate) fn round_i32(x: f32) -> i32 {
    (((x + 12_582_912.0).to_bits() & 0x007f_ffff) as i32).wrapping_sub(0x0040_0000)
}

/// Float helpers that compile to a few instructions: without SSE4.1 in the baseline target,
/// `f32::floor`, `fract`, `round` and `hypot` are calls into the C maths library, and they sat
/// at the top of the renderer's profile.
pub(crate) trait Fast {
    fn ffloor(self) -> f32;
    fn fceil(self) -> f32;
    fn ffract(self) -> f32;
    fn hyp(self, other: f32) -> f32;
}

impl Fast for f32 {
    #[inline(always)]
    fn ffloor(self) -> f32 {
        let t = self as i32 as f32;
        if t > self { t - 1.0 } else { t }
    }

    #[inline(always)]
    fn fceil(self) -> f32 {
        let t = self as i32 as f32;
        if t < self { t + 1.0 } else { t }
    }

    /// `self − floor(self)`, in [0, 1) also for negative numbers.
    #[inline(always)]
    fn ffract(self) -> f32 {
        self - self.ffloor()
    }

    #[inline(always)]
    fn hyp(self, other: f32) -> f32 {
        (self * self + other * other).sqrt()
    }
}

/// Tileable value noise in [0, 1): the lattice has `px` × `py` cells and wraps.
pub(crate) fn value_noise(seed: u64, x: f32, y: f32, px: i32, py: i32) -> f32 {
    let xf = x.ffloor();
    let yf = y.ffloor();
    let fx = smooth(x - xf);
    let fy = smooth(y - yf);
    let x0 = wrap(xf as i32, px);
    let y0 = wrap(yf as i32, py);
    let x1 = if x0 + 1 == px { 0 } else { x0 + 1 };
    let y1 = if y0 + 1 == py { 0 } else { y0 + 1 };
    let a = lattice(seed, x0, y0);
    let b = lattice(seed, x1, y0);
    let c = lattice(seed, x0, y1);
    let d = lattice(seed, x1, y1);
    let top = a + (b - a) * fx;
    let bottom = c + (d - c) * fx;
    top + (bottom - top) * fy
}

/// `i` modulo `n` (n > 0) without a division in the common case 0 ≤ i < n.
#[inline]
fn wrap(i: i32, n: i32) -> i32 {
    if (0..n).contains(&i) {
        i
    } else {
        i.rem_euclid(n)
    }
}

fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// Fractal sum of tileable value noise over the unit square `(u, v)` ∈ [0, 1)², starting with
/// `cx` × `cy` cells and doubling per octave; result in [0, 1).
pub(crate) fn fbm(seed: u64, u: f32, v: f32, cx: i32, cy: i32, octaves: u32) -> f32 {
    let mut sum = 0.0;
    let mut norm = 0.0;
    let mut amp = 1.0;
    let (mut px, mut py) = (cx.max(1), cy.max(1));
    for k in 0..octaves {
        sum += amp
            * value_noise(
                seed.wrapping_add(u64::from(k)),
                u * px as f32,
                v * py as f32,
                px,
                py,
            );
        norm += amp;
        amp *= 0.5;
        px *= 2;
        py *= 2;
    }
    sum / norm
}

/// Distance to the nearest and second-nearest feature point of a tileable cellular (Worley)
/// pattern with `cells` × `cells` cells over the unit square, in cell units, and the id of the
/// nearest cell.
pub(crate) fn worley(seed: u64, u: f32, v: f32, cells: i32) -> (f32, f32, u64) {
    let x = u * cells as f32;
    let y = v * cells as f32;
    let cx = x.ffloor() as i32;
    let cy = y.ffloor() as i32;
    let mut d1 = f32::MAX;
    let mut d2 = f32::MAX;
    let mut id = 0;
    for dy in -1..=1 {
        for dx in -1..=1 {
            let gx = cx + dx;
            let gy = cy + dy;
            let wx = wrap(gx, cells);
            let wy = wrap(gy, cells);
            let px = gx as f32 + lattice(seed, wx, wy);
            let py = gy as f32 + lattice(seed ^ 0x5555, wx, wy);
            let d = (px - x).hyp(py - y);
            if d < d1 {
                d2 = d1;
                d1 = d;
                id = (wx as u64) << 32 | wy as u64;
            } else if d < d2 {
                d2 = d;
            }
        }
    }
    (d1, d2, id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rng_is_reproducible_and_uniform_enough() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        let xs: Vec<f32> = (0..1000).map(|_| a.f32()).collect();
        let ys: Vec<f32> = (0..1000).map(|_| b.f32()).collect();
        assert_eq!(xs, ys);
        let mean = xs.iter().sum::<f32>() / 1000.0;
        assert!((mean - 0.5).abs() < 0.05, "mean {mean}");
        assert!(xs.iter().all(|x| (0.0..1.0).contains(x)));
        let mut c = Rng::new(8);
        assert_ne!(c.next_u64(), Rng::new(7).next_u64());
    }

    #[test]
    fn noise_tiles() {
        for &(u, v) in &[(0.0f32, 0.3f32), (0.25, 0.0), (0.7, 0.9)] {
            let a = fbm(3, u, v, 4, 4, 4);
            let b = fbm(3, u + 1.0, v, 4, 4, 4);
            let c = fbm(3, u, v + 1.0, 4, 4, 4);
            assert!((a - b).abs() < 1e-4 && (a - c).abs() < 1e-4, "{a} {b} {c}");
        }
    }
}
