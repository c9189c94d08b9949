//! Helpers shared by the integration tests: synthetic scenes and the similarity written
//! straight from its definition.
#![allow(dead_code, clippy::unwrap_used)]

use larc_global::GlobalDescriptor;
use larc_schemas::pixels::GrayImage;

/// SplitMix64: a tiny seeded generator.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A `w` × `h` scene of value noise: random levels on a grid of `spacing` pixels, bilinearly
/// interpolated, in `lo..=hi` (gradients of every orientation at every cell).
pub fn value_noise(seed: u64, w: usize, h: usize, spacing: usize, lo: f64, hi: f64) -> GrayImage {
    let mut rng = Rng(seed);
    let (gw, gh) = (w / spacing + 2, h / spacing + 2);
    let grid: Vec<f64> = (0..gw * gh).map(|_| rng.unit()).collect();
    let mut pixels = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let (fx, fy) = (x as f64 / spacing as f64, y as f64 / spacing as f64);
            let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
            let (tx, ty) = (fx - x0 as f64, fy - y0 as f64);
            let g = |i: usize, j: usize| grid[j * gw + i];
            let v = (1.0 - ty) * ((1.0 - tx) * g(x0, y0) + tx * g(x0 + 1, y0))
                + ty * ((1.0 - tx) * g(x0, y0 + 1) + tx * g(x0 + 1, y0 + 1));
            pixels.push((lo + (hi - lo) * v).round().clamp(0.0, 255.0) as u8);
        }
    }
    GrayImage {
        width: w as u32,
        height: h as u32,
        pixels,
    }
}

/// The `w` × `h` window of `img` at `(x0, y0)`.
pub fn crop(img: &GrayImage, x0: usize, y0: usize, w: usize, h: usize) -> GrayImage {
    let iw = img.width as usize;
    let mut pixels = Vec::with_capacity(w * h);
    for y in y0..y0 + h {
        pixels.extend_from_slice(&img.pixels[y * iw + x0..y * iw + x0 + w]);
    }
    GrayImage {
        width: w as u32,
        height: h as u32,
        pixels,
    }
}

/// The similarity straight from its definition on the 3,780-value block descriptors:
/// max over shifts of Σ_ov ⟨q[y+dy][x+dx], r[y][x]⟩ / (√(Σ_ov e_q Σ_ov e_r) + 1e-12) − pen·|dy|.
pub fn direct_similarity(
    q: &GlobalDescriptor,
    r: &GlobalDescriptor,
    kx: i32,
    ky: i32,
    pen: f32,
) -> (f32, i32, i32) {
    let l = q.layout();
    let (bx, by, bl) = (l.blocks_x() as i32, l.blocks_y() as i32, l.block_len());
    let block = |d: &GlobalDescriptor, y: i32, x: i32| {
        let at = (y * bx + x) as usize * bl;
        d.blocks()[at..at + bl].to_vec()
    };
    let energy =
        |d: &GlobalDescriptor, y: i32, x: i32| f64::from(d.block_energies()[(y * bx + x) as usize]);
    let mut best = (f32::NEG_INFINITY, 0, 0);
    for dy in -ky..=ky {
        for dx in -kx..=kx {
            let (mut dot, mut eq, mut er) = (0.0f64, 0.0f64, 0.0f64);
            for y in 0..by {
                for x in 0..bx {
                    let (qy, qx) = (y + dy, x + dx);
                    if qy < 0 || qy >= by || qx < 0 || qx >= bx {
                        continue;
                    }
                    let (a, b) = (block(q, qy, qx), block(r, y, x));
                    dot += a
                        .iter()
                        .zip(&b)
                        .map(|(a, b)| f64::from(*a) * f64::from(*b))
                        .sum::<f64>();
                    eq += energy(q, qy, qx);
                    er += energy(r, y, x);
                }
            }
            let c = (dot / ((eq * er).sqrt() + 1e-12)) as f32 - pen * dy.unsigned_abs() as f32;
            if c > best.0 {
                best = (c, dx, dy);
            }
        }
    }
    best
}
