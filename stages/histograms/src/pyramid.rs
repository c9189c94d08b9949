//! The luma planes a frame's patches are read from: the luma of the image and its 2 × 2
//! box-averaged halvings, each with a one-sample replicated border so that every sample has
//! its eight neighbours without a bounds test.
//!
//! Planes are computed lazily in tiles, only where a patch reads them (a coarse tile first
//! computes the finer tiles it averages). Twenty keypoints mostly at fine scales touch a small
//! part of a frame, and converting a whole 640×480 frame to luma would cost as much as
//! describing all its patches. Tiles are 32 × 32 samples at level 0 and halve with each level
//! (down to 4 × 4), so that a tile always covers about the same 32-pixel square of the image
//! and a coarse patch does not drag in far more of the image than it covers.

use std::ops::RangeInclusive;

use larc_schemas::pixels::RgbImage;

/// Samples per tile side at level 0, and the smallest tile side.
const TILE: usize = 32;
const MIN_TILE: usize = 4;

fn tile_side(level: usize) -> usize {
    (TILE >> level.min(16)).max(MIN_TILE)
}

/// BT.601 luma in fixed point, rounded: the same integers as `RgbImage::to_gray`, so that
/// keypoints and histograms see the same grey image. Per-channel tables of the weighted
/// values (the rounding constant folded into blue) are faster than the multiplications.
const fn weights(weight: u32, bias: u32) -> [u32; 256] {
    let mut t = [0u32; 256];
    let mut v = 0;
    while v < 256 {
        t[v] = weight * v as u32 + bias;
        v += 1;
    }
    t
}
static LUMA_R: [u32; 256] = weights(19_595, 0);
static LUMA_G: [u32; 256] = weights(38_470, 0);
static LUMA_B: [u32; 256] = weights(7_471, 32_768);

/// Whether every pixel of packed RGB has R = G = B, as `RgbImage::is_grey`, eight pixels at a
/// time: in 24 bytes, byte j must equal byte j + 1 wherever j mod 3 ≠ 2.
pub fn is_grey(pixels: &[u8]) -> bool {
    const KEEP: [u64; 3] = [
        0xFFFF_00FF_FF00_FFFF,
        0xFF00_FFFF_00FF_FF00,
        0x00FF_FF00_FFFF_00FF,
    ];
    let word = |b: &[u8]| {
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        u64::from_le_bytes(a)
    };
    // Blocks of 64 chunks (512 pixels), so that a colour image is told apart in its first row.
    let blocks = pixels.chunks_exact(24 * 64);
    let rest = blocks.remainder();
    for block in blocks {
        let mut diff = 0u64;
        for c in block.chunks_exact(24) {
            let (x0, x1, x2) = (word(&c[..8]), word(&c[8..16]), word(&c[16..]));
            // Each word against itself shifted by one byte (the next word's first byte on top).
            diff |= (x0 ^ (x0 >> 8 | x1 << 56)) & KEEP[0];
            diff |= (x1 ^ (x1 >> 8 | x2 << 56)) & KEEP[1];
            diff |= (x2 ^ (x2 >> 8)) & KEEP[2];
        }
        if diff != 0 {
            return false;
        }
    }
    rest.chunks_exact(3).all(|p| p[0] == p[1] && p[1] == p[2])
}

/// One level: `width` × `height` samples stored with a one-sample border.
#[derive(Clone, Debug)]
pub struct Plane {
    pub width: usize,
    pub height: usize,
    /// Row length of `data`: `width + 2`.
    pub stride: usize,
    /// `(height + 2) * stride` samples; sample (x, y) is at `(y + 1) * stride + x + 1`.
    pub data: Vec<u8>,
    /// Samples per tile side.
    tile: usize,
    tiles_x: usize,
    /// Which tiles (row-major) have been computed, their border cells included.
    done: Vec<bool>,
}

/// An inclusive range of samples in x and y.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Region {
    pub x0: usize,
    pub x1: usize,
    pub y0: usize,
    pub y1: usize,
}

impl Plane {
    fn empty(width: usize, height: usize, level: usize) -> Plane {
        let stride = width + 2;
        let tile = tile_side(level);
        let tiles_x = width.div_ceil(tile);
        Plane {
            width,
            height,
            stride,
            data: vec![0; (height + 2) * stride],
            tile,
            tiles_x,
            done: vec![false; tiles_x * height.div_ceil(tile)],
        }
    }

    /// Row `y` of the padded data, `0..height + 2` (border rows included), as a slice of
    /// `stride` samples starting at the left border.
    #[inline]
    pub fn padded_row(&self, y: usize) -> &[u8] {
        let start = y * self.stride;
        self.data.get(start..start + self.stride).unwrap_or(&[])
    }

    /// The samples of tile (tx, ty).
    fn tile(&self, tx: usize, ty: usize) -> Region {
        let t = self.tile;
        Region {
            x0: tx * t,
            x1: ((tx + 1) * t).min(self.width) - 1,
            y0: ty * t,
            y1: ((ty + 1) * t).min(self.height) - 1,
        }
    }

    /// The tiles a region touches; the region must lie in the plane.
    fn tiles(&self, r: Region) -> (RangeInclusive<usize>, RangeInclusive<usize>) {
        let t = self.tile;
        (r.x0 / t..=r.x1 / t, r.y0 / t..=r.y1 / t)
    }

    fn is_done(&self, tx: usize, ty: usize) -> bool {
        self.done
            .get(ty * self.tiles_x + tx)
            .copied()
            .unwrap_or(true)
    }

    fn mark_done(&mut self, tx: usize, ty: usize) {
        if let Some(d) = self.done.get_mut(ty * self.tiles_x + tx) {
            *d = true;
        }
    }

    /// Copies a computed tile's outermost samples into the border where the tile touches the
    /// edge of the plane (left and right first, so that corners take the corner sample).
    fn replicate_border(&mut self, t: Region) {
        let (w, h, s) = (self.width, self.height, self.stride);
        for y in t.y0 + 1..=t.y1 + 1 {
            let Some(row) = self.data.get_mut(y * s..(y + 1) * s) else {
                continue;
            };
            if t.x0 == 0 {
                row[0] = row[1];
            }
            if t.x1 == w - 1 {
                row[w + 1] = row[w];
            }
        }
        let cols =
            (if t.x0 == 0 { 0 } else { t.x0 + 1 })..=(if t.x1 == w - 1 { w + 1 } else { t.x1 + 1 });
        if t.y0 == 0 {
            let (border, rest) = self.data.split_at_mut(s);
            if let (Some(dst), Some(src)) = (border.get_mut(cols.clone()), rest.get(cols.clone())) {
                dst.copy_from_slice(src);
            }
        }
        if t.y1 == h - 1 {
            let (rest, border) = self.data.split_at_mut((h + 1) * s);
            let last = h * s;
            let src_cols = last + cols.start()..=last + cols.end();
            if let (Some(dst), Some(src)) = (border.get_mut(cols), rest.get(src_cols)) {
                dst.copy_from_slice(src);
            }
        }
    }

    /// Computes tile (tx, ty) as the luma of the image.
    fn fill_luma(&mut self, image: &RgbImage, tx: usize, ty: usize) {
        let t = self.tile(tx, ty);
        let (w, s) = (self.width, self.stride);
        for y in t.y0..=t.y1 {
            let src = image.pixels.get(3 * (y * w + t.x0)..3 * (y * w + t.x1 + 1));
            let dst = self
                .data
                .get_mut((y + 1) * s + t.x0 + 1..=(y + 1) * s + t.x1 + 1);
            let (Some(src), Some(dst)) = (src, dst) else {
                continue;
            };
            for (d, px) in dst.iter_mut().zip(src.chunks_exact(3)) {
                let y = LUMA_R[usize::from(px[0])]
                    + LUMA_G[usize::from(px[1])]
                    + LUMA_B[usize::from(px[2])];
                *d = (y >> 16) as u8;
            }
        }
        self.replicate_border(t);
        self.mark_done(tx, ty);
    }

    /// Computes tile (tx, ty) as the rounded means of 2 × 2 blocks of `finer`, which must
    /// already hold them.
    fn fill_half(&mut self, finer: &Plane, tx: usize, ty: usize) {
        let t = self.tile(tx, ty);
        let s = self.stride;
        for y in t.y0..=t.y1 {
            let a = finer.padded_row(2 * y + 1).get(2 * t.x0 + 1..2 * t.x1 + 3);
            let b = finer.padded_row(2 * y + 2).get(2 * t.x0 + 1..2 * t.x1 + 3);
            let dst = self
                .data
                .get_mut((y + 1) * s + t.x0 + 1..=(y + 1) * s + t.x1 + 1);
            let (Some(a), Some(b), Some(dst)) = (a, b, dst) else {
                continue;
            };
            for ((d, a), b) in dst.iter_mut().zip(a.chunks_exact(2)).zip(b.chunks_exact(2)) {
                let sum = u16::from(a[0]) + u16::from(a[1]) + u16::from(b[0]) + u16::from(b[1]);
                *d = ((sum + 2) >> 2) as u8;
            }
        }
        self.replicate_border(t);
        self.mark_done(tx, ty);
    }
}

/// Luma levels computed on demand: level `l` has samples `2^l` pixels apart, sample i
/// averaging pixels `i·2^l ..= i·2^l + 2^l − 1` (an odd last row or column is dropped).
#[derive(Debug)]
pub struct Pyramid<'a> {
    image: &'a RgbImage,
    levels: Vec<Plane>,
}

impl<'a> Pyramid<'a> {
    pub fn new(image: &'a RgbImage) -> Pyramid<'a> {
        Pyramid {
            image,
            levels: vec![Plane::empty(image.width as usize, image.height as usize, 0)],
        }
    }

    /// The level to read a patch wanting `level` from: that one, or the coarsest that exists
    /// if the image cannot be halved that often. Allocates (but does not compute) its plane.
    pub fn level_for(&mut self, level: usize) -> usize {
        while self.levels.len() <= level {
            let Some(last) = self.levels.last() else {
                break;
            };
            let (w, h) = (last.width / 2, last.height / 2);
            if w == 0 || h == 0 {
                break;
            }
            let level = self.levels.len();
            self.levels.push(Plane::empty(w, h, level));
        }
        level.min(self.levels.len() - 1)
    }

    /// Dimensions of an allocated level.
    pub fn size(&self, level: usize) -> (usize, usize) {
        self.levels
            .get(level)
            .map_or((0, 0), |p| (p.width, p.height))
    }

    /// Plane `level` (allocated by [`Pyramid::level_for`]) with `region` and its one-sample
    /// border ring computed.
    pub fn plane(&mut self, level: usize, region: Region) -> Option<&Plane> {
        let (w, h) = self.size(level);
        if w == 0 || h == 0 || region.x0 > region.x1 || region.y0 > region.y1 {
            return self.levels.get(level);
        }
        let grown = Region {
            x0: region.x0.saturating_sub(1),
            x1: (region.x1 + 1).min(w - 1),
            y0: region.y0.saturating_sub(1),
            y1: (region.y1 + 1).min(h - 1),
        };
        self.ensure(level, grown);
        self.levels.get(level)
    }

    /// Computes every tile of `level` that `region` (inside the plane) touches.
    fn ensure(&mut self, level: usize, region: Region) {
        let Some(plane) = self.levels.get(level) else {
            return;
        };
        let (xs, ys) = plane.tiles(region);
        let missing: Vec<(usize, usize)> = ys
            .flat_map(|ty| xs.clone().map(move |tx| (tx, ty)))
            .filter(|&(tx, ty)| !plane.is_done(tx, ty))
            .collect();
        let (Some(&first), Some(&last)) = (missing.first(), missing.last()) else {
            return;
        };
        if level == 0 {
            let image = self.image;
            for (tx, ty) in missing {
                if let Some(p) = self.levels.get_mut(0) {
                    p.fill_luma(image, tx, ty);
                }
            }
            return;
        }
        // The finer samples the missing tiles average: a tile-aligned region of the finer level.
        let (a, b) = (plane.tile(first.0, first.1), plane.tile(last.0, last.1));
        let (x0, x1) = (
            missing.iter().map(|t| t.0).min().unwrap_or(first.0),
            missing.iter().map(|t| t.0).max().unwrap_or(last.0),
        );
        let span = Region {
            x0: plane.tile(x0, 0).x0,
            x1: plane.tile(x1, 0).x1,
            y0: a.y0,
            y1: b.y1,
        };
        let finer = Region {
            x0: 2 * span.x0,
            x1: 2 * span.x1 + 1,
            y0: 2 * span.y0,
            y1: 2 * span.y1 + 1,
        };
        self.ensure(level - 1, finer);
        let (finer_levels, rest) = self.levels.split_at_mut(level);
        let (Some(this), Some(finer_plane)) = (rest.first_mut(), finer_levels.last()) else {
            return;
        };
        for (tx, ty) in missing {
            this.fill_half(finer_plane, tx, ty);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(w: u32, h: u32, f: impl Fn(u32, u32) -> [u8; 3]) -> RgbImage {
        let mut pixels = Vec::new();
        for y in 0..h {
            for x in 0..w {
                pixels.extend_from_slice(&f(x, y));
            }
        }
        RgbImage {
            width: w,
            height: h,
            pixels,
        }
    }

    fn at(p: &Plane, x: isize, y: isize) -> u8 {
        p.data[((y + 1) as usize) * p.stride + (x + 1) as usize]
    }

    fn all(p: &Pyramid<'_>, level: usize) -> Region {
        let (w, h) = p.size(level);
        Region {
            x0: 0,
            x1: w - 1,
            y0: 0,
            y1: h - 1,
        }
    }

    #[test]
    fn luma_matches_the_schemas_grey_and_border_is_replicated() {
        let img = image(5, 3, |x, y| {
            [(x * 50) as u8, (y * 90) as u8, (x * y * 17) as u8]
        });
        let mut pyr = Pyramid::new(&img);
        let r = all(&pyr, 0);
        let p = pyr.plane(0, r).unwrap();
        let g = img.to_gray();
        for y in 0..3 {
            for x in 0..5 {
                assert_eq!(at(p, x, y), g.pixels[(y * 5 + x) as usize]);
            }
        }
        assert_eq!(at(p, -1, -1), at(p, 0, 0));
        assert_eq!(at(p, 5, 1), at(p, 4, 1));
        assert_eq!(at(p, 2, 3), at(p, 2, 2));
        assert_eq!(at(p, 5, 3), at(p, 4, 2));
        assert_eq!(at(p, -1, 3), at(p, 0, 2));
    }

    #[test]
    fn luma_is_exact_for_every_grey_and_primary() {
        for v in 0..=255u8 {
            for rgb in [
                [v, v, v],
                [v, 0, 0],
                [0, v, 0],
                [0, 0, v],
                [v, 255 - v, v / 3],
            ] {
                let img = image(1, 1, |_, _| rgb);
                let mut pyr = Pyramid::new(&img);
                let p = pyr.plane(0, all(&pyr, 0)).unwrap();
                assert_eq!(at(p, 0, 0), img.to_gray().pixels[0], "{rgb:?}");
            }
        }
    }

    #[test]
    fn grey_test_agrees_with_the_schemas_one() {
        for n in [0usize, 1, 7, 8, 9, 17, 64, 101, 512, 1100] {
            let base: Vec<u8> = (0..n).flat_map(|i| [(i * 37) as u8; 3]).collect();
            assert!(is_grey(&base));
            for k in 0..base.len() {
                let mut p = base.clone();
                p[k] ^= 1;
                let img = RgbImage {
                    width: n as u32,
                    height: 1,
                    pixels: p.clone(),
                };
                assert_eq!(is_grey(&p), img.is_grey(), "n {n}, byte {k}");
                assert!(!is_grey(&p));
            }
        }
    }

    #[test]
    fn halving_averages_blocks_and_stops_at_one_sample() {
        let img = image(5, 4, |x, y| {
            let v = (x + 4 * y) as u8 * 10;
            [v, v, v]
        });
        let mut pyr = Pyramid::new(&img);
        assert_eq!(pyr.level_for(1), 1);
        assert_eq!(pyr.size(1), (2, 2));
        let p1 = pyr.plane(1, all(&pyr, 1)).unwrap();
        // (0 + 10 + 40 + 50) / 4 = 25
        assert_eq!(at(p1, 0, 0), 25);
        assert_eq!(pyr.level_for(9), 2);
        assert_eq!(pyr.size(2), (1, 1));
    }

    /// Every level computed whole, the straightforward way.
    fn full_levels(img: &RgbImage) -> Vec<Vec<u8>> {
        let (mut w, mut h) = (img.width as usize, img.height as usize);
        let mut cur: Vec<u8> = img.to_gray().pixels;
        let mut out = vec![cur.clone()];
        while w / 2 > 0 && h / 2 > 0 {
            let (nw, nh) = (w / 2, h / 2);
            let mut next = vec![0u8; nw * nh];
            for y in 0..nh {
                for x in 0..nw {
                    let s = u16::from(cur[2 * y * w + 2 * x])
                        + u16::from(cur[2 * y * w + 2 * x + 1])
                        + u16::from(cur[(2 * y + 1) * w + 2 * x])
                        + u16::from(cur[(2 * y + 1) * w + 2 * x + 1]);
                    next[y * nw + x] = ((s + 2) >> 2) as u8;
                }
            }
            out.push(next.clone());
            cur = next;
            (w, h) = (nw, nh);
        }
        out
    }

    #[test]
    fn lazy_tiles_equal_the_whole_levels_wherever_they_were_asked_for() {
        let img = image(203, 141, |x, y| {
            let v = ((x * 31 + y * 17) ^ (x * y)) as u8;
            [v, v.wrapping_mul(7), 255 - v]
        });
        let full = full_levels(&img);
        let mut pyr = Pyramid::new(&img);
        // Scattered requests at several levels, out of order.
        let asks = [
            (
                0usize,
                Region {
                    x0: 100,
                    x1: 140,
                    y0: 60,
                    y1: 70,
                },
            ),
            (
                2,
                Region {
                    x0: 40,
                    x1: 49,
                    y0: 0,
                    y1: 34,
                },
            ),
            (
                1,
                Region {
                    x0: 0,
                    x1: 3,
                    y0: 60,
                    y1: 69,
                },
            ),
            (
                0,
                Region {
                    x0: 199,
                    x1: 202,
                    y0: 0,
                    y1: 140,
                },
            ),
            (
                3,
                Region {
                    x0: 2,
                    x1: 5,
                    y0: 1,
                    y1: 3,
                },
            ),
        ];
        for (i, (level, r)) in asks.into_iter().enumerate() {
            if i == 4 {
                // Far from every request so far, nothing was computed.
                assert!(!pyr.levels[0].is_done(2, 4));
                assert!(!pyr.levels[0].is_done(0, 0));
            }
            assert_eq!(pyr.level_for(level), level);
            let p = pyr.plane(level, r).unwrap();
            let (w, h) = (p.width as isize, p.height as isize);
            let want = |x: isize, y: isize| {
                full[level][(y.clamp(0, h - 1) * w + x.clamp(0, w - 1)) as usize]
            };
            for y in r.y0 as isize - 1..=r.y1 as isize + 1 {
                for x in r.x0 as isize - 1..=r.x1 as isize + 1 {
                    assert_eq!(at(p, x, y), want(x, y), "level {level} ({x}, {y})");
                }
            }
        }
        // Level-3 tiles of 4 × 4 samples average 32 × 32 blocks of pixels.
        assert!(pyr.levels[0].is_done(0, 0));
        assert!(!pyr.levels[0].is_done(2, 4));
        assert!(!pyr.levels[0].is_done(2, 0));
    }
}
