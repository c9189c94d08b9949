//! Bitmap textures with mipmaps.
//!
//! Procedural patterns are far too slow to evaluate per pixel at the frame rates the generator
//! needs (a 640×480 frame has 13 ns per pixel in the budget), so every pattern is rasterised
//! once per data set into a power-of-two RGBA bitmap with a box-filtered mip chain, and the
//! renderer samples it bilinearly at the level that matches the pixel's footprint. The mip
//! chain is also what keeps distant textures from aliasing into spurious keypoints.

use rayon::prelude::*;

use crate::rng::round_i32;

/// One mip level: `w` × `h` RGBA8 texels (powers of two), stored in 4 × 4 tiles so that a
/// bilinear fetch usually touches one cache line whichever way the surface runs across the
/// screen (columns go down walls but across floors).
pub(crate) struct Level {
    w: usize,
    h: usize,
    wmask: usize,
    hmask: usize,
    /// Tiles per row, when tiled (both sides ≥ 4).
    tiles_x: usize,
    tiled: bool,
    /// Size relative to level 0 per axis, to map level-0 texel coordinates to this level.
    sx: f32,
    sy: f32,
    /// RGBA8 packed little-endian (R in the low byte).
    texels: Vec<u32>,
}

/// A tiling RGBA texture with its mip chain, level 0 first.
pub(crate) struct Texture {
    levels: Vec<Level>,
}

impl Texture {
    /// Rasterises `f(x, y)` over the unit square, `x` to the right and `y` down, with
    /// `ss` × `ss` supersamples per texel. `f` returns RGBA in [0, 1]. `w` and `h` must be
    /// powers of two (the callers pass constants).
    pub(crate) fn from_fn<F>(w: usize, h: usize, ss: usize, f: F) -> Texture
    where
        F: Fn(f32, f32) -> [f32; 4] + Sync,
    {
        let w = w.next_power_of_two();
        let h = h.next_power_of_two();
        let ss = ss.max(1);
        let inv = 1.0 / (ss * ss) as f32;
        let mut texels = vec![[0u8; 4]; w * h];
        texels.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            for (x, out) in row.iter_mut().enumerate() {
                let mut acc = [0.0f32; 4];
                for sy in 0..ss {
                    for sx in 0..ss {
                        let u = (x as f32 + (sx as f32 + 0.5) / ss as f32) / w as f32;
                        let v = (y as f32 + (sy as f32 + 0.5) / ss as f32) / h as f32;
                        let c = f(u, v);
                        for k in 0..4 {
                            acc[k] += c[k].clamp(0.0, 1.0);
                        }
                    }
                }
                for k in 0..4 {
                    out[k] = (acc[k] * inv * 255.0 + 0.5) as u8;
                }
            }
        });
        let mut levels = vec![Level::new(w, h, texels)];
        while let Some(last) = levels.last() {
            if last.w == 1 && last.h == 1 {
                break;
            }
            let mut next = last.downsample();
            next.sx = next.w as f32 / w as f32;
            next.sy = next.h as f32 / h as f32;
            levels.push(next);
        }
        Texture { levels }
    }

    #[cfg(test)]
    pub(crate) fn width(&self) -> usize {
        self.levels.first().map_or(1, |l| l.w)
    }

    #[cfg(test)]
    pub(crate) fn height(&self) -> usize {
        self.levels.first().map_or(1, |l| l.h)
    }

    /// The mip level for a footprint of `log2_texels` level-0 texels per pixel (log2).
    #[inline]
    pub(crate) fn level(&self, log2_texels: f32) -> &Level {
        let i = round_i32(log2_texels - 0.25).clamp(0, self.levels.len() as i32 - 1);
        &self.levels[i as usize]
    }

    /// The mip level for a footprint of `log2_texels` level-0 texels per pixel, and whether to
    /// filter it bilinearly: only where the texture is magnified or close to it. Minified, the
    /// level is already box-filtered to about a pixel per texel and the nearest texel is as good
    /// and much cheaper.
    #[inline]
    pub(crate) fn pick(&self, log2_texels: f32) -> Sampler<'_> {
        Sampler {
            level: self.level(log2_texels),
            bilinear: log2_texels < -0.5,
        }
    }

    /// Mean colour of the whole texture (its last mip level).
    pub(crate) fn mean(&self) -> [f32; 4] {
        self.levels.last().map_or([0.0; 4], |l| l.get(0, 0))
    }
}

/// A mip level and how to sample it.
#[derive(Clone, Copy)]
pub(crate) struct Sampler<'a> {
    pub(crate) level: &'a Level,
    pub(crate) bilinear: bool,
}

impl Sampler<'_> {
    /// Sample at level-0 texel coordinates.
    #[inline(always)]
    pub(crate) fn at(&self, x0: f32, y0: f32) -> [f32; 4] {
        if self.bilinear {
            self.level.sample0(x0, y0)
        } else {
            self.level.nearest0(x0, y0)
        }
    }
}

/// A 1×1 grey level, for code that needs a level before it has a texture.
pub(crate) fn empty_level() -> &'static Level {
    static EMPTY: std::sync::OnceLock<Level> = std::sync::OnceLock::new();
    EMPTY.get_or_init(|| Level::new(1, 1, vec![[128, 128, 128, 255]]))
}

impl Level {
    /// A level from row-major texels.
    fn new(w: usize, h: usize, linear: Vec<[u8; 4]>) -> Level {
        let tiled = w >= 4 && h >= 4;
        let mut l = Level {
            w,
            h,
            wmask: w - 1,
            hmask: h - 1,
            tiles_x: w / 4,
            tiled,
            sx: 1.0,
            sy: 1.0,
            texels: Vec::new(),
        };
        let mut t = vec![0u32; w * h];
        for y in 0..h {
            for x in 0..w {
                t[l.idx(x, y)] = u32::from_le_bytes(linear[y * w + x]);
            }
        }
        l.texels = t;
        l
    }

    #[inline(always)]
    fn idx(&self, x: usize, y: usize) -> usize {
        // Wrapping arithmetic: the operands are masked texel coordinates, so nothing can
        // overflow, and the dev profile's overflow checks would sit in the innermost loop.
        if self.tiled {
            (((y >> 2).wrapping_mul(self.tiles_x).wrapping_add(x >> 2)) << 4)
                | ((y & 3) << 2)
                | (x & 3)
        } else {
            y.wrapping_mul(self.w).wrapping_add(x)
        }
    }

    #[inline(always)]
    fn texel(&self, x: usize, y: usize) -> u32 {
        self.texels[self.idx(x, y)]
    }

    #[inline(always)]
    fn get(&self, x: usize, y: usize) -> [f32; 4] {
        self.texel(x, y).to_le_bytes().map(f32::from)
    }

    fn downsample(&self) -> Level {
        let w = (self.w / 2).max(1);
        let h = (self.h / 2).max(1);
        let mut texels = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let x0 = (2 * x).min(self.w - 1);
                let x1 = (2 * x + 1).min(self.w - 1);
                let y0 = (2 * y).min(self.h - 1);
                let y1 = (2 * y + 1).min(self.h - 1);
                let a = self.get(x0, y0);
                let b = self.get(x1, y0);
                let c = self.get(x0, y1);
                let d = self.get(x1, y1);
                let mut m = [0u8; 4];
                for k in 0..4 {
                    m[k] = ((a[k] + b[k] + c[k] + d[k]) * 0.25 + 0.5) as u8;
                }
                texels.push(m);
            }
        }
        Level::new(w, h, texels)
    }

    /// Nearest texel at level-0 texel coordinates.
    #[inline(always)]
    pub(crate) fn nearest0(&self, x0: f32, y0: f32) -> [f32; 4] {
        let x = (round_i32(x0 * self.sx - 0.5) as usize) & self.wmask;
        let y = (round_i32(y0 * self.sy - 0.5) as usize) & self.hmask;
        self.get(x, y)
    }

    /// Bilinear sample at level-0 texel coordinates.
    #[inline(always)]
    pub(crate) fn sample0(&self, x0: f32, y0: f32) -> [f32; 4] {
        self.sample(x0 * self.sx, y0 * self.sy)
    }

    /// Bilinear sample at texel coordinates of this level (wrapping).
    #[inline(always)]
    pub(crate) fn sample(&self, x: f32, y: f32) -> [f32; 4] {
        let x = x - 0.5;
        let y = y - 0.5;
        // 8 fractional bits of position: the integer part indexes, the low byte weighs.
        let xi = round_i32(x * 256.0 - 0.5);
        let yi = round_i32(y * 256.0 - 0.5);
        let fx = (xi & 255) as u32;
        let fy = (yi & 255) as u32;
        let x0 = ((xi >> 8) as usize) & self.wmask;
        let y0 = ((yi >> 8) as usize) & self.hmask;
        let x1 = x0.wrapping_add(1) & self.wmask;
        let y1 = y0.wrapping_add(1) & self.hmask;
        let top = lerp_rgba(self.texel(x0, y0), self.texel(x1, y0), fx);
        let bottom = lerp_rgba(self.texel(x0, y1), self.texel(x1, y1), fx);
        lerp_rgba(top, bottom, fy).to_le_bytes().map(f32::from)
    }
}

/// Per-channel `a + (b − a) · f / 256` of two packed RGBA8 texels, two channels per 16-bit lane
/// (a lane holds at most 255 · 256, so nothing carries into its neighbour).
#[inline(always)]
fn lerp_rgba(a: u32, b: u32, f: u32) -> u32 {
    const M: u32 = 0x00ff_00ff;
    let g = 256u32.wrapping_sub(f);
    let rb = ((a & M)
        .wrapping_mul(g)
        .wrapping_add((b & M).wrapping_mul(f))
        >> 8)
        & M;
    let ga = (((a >> 8) & M)
        .wrapping_mul(g)
        .wrapping_add(((b >> 8) & M).wrapping_mul(f))
        >> 8)
        & M;
    rb | (ga << 8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mip_chain_keeps_the_mean_and_wraps() {
        let t = Texture::from_fn(8, 4, 1, |u, _| {
            if u < 0.5 {
                [1.0; 4]
            } else {
                [0.0, 0.0, 0.0, 1.0]
            }
        });
        assert_eq!(t.width(), 8);
        assert_eq!(t.height(), 4);
        let m = t.mean();
        assert!((m[0] - 127.5).abs() <= 1.0, "{m:?}");
        let l0 = t.level(0.0);
        // Texel centres sample exactly; sampling one width further wraps to the same value.
        assert_eq!(l0.sample(0.5, 0.5)[0], 255.0);
        assert_eq!(l0.sample(8.5, 0.5)[0], 255.0);
        assert_eq!(l0.sample(4.5, 2.5)[0], 0.0);
        assert_eq!(l0.sample(-3.5, 2.5)[0], 0.0);
        // Half way between a white and a black texel (8-bit weights: 255 · 128 / 256).
        assert!((l0.sample(4.0, 1.5)[0] - 127.0).abs() <= 1.0);
        assert_eq!(lerp_rgba(0xff00_ff00, 0x00ff_00ff, 0), 0xff00_ff00);
        assert_eq!(lerp_rgba(0xff00_ff00, 0x00ff_00ff, 128), 0x7f7f_7f7f);
    }
}
