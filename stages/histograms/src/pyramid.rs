//! The luma planes a frame's patches are read from: the luma of the image and its 2 × 2
//! box-averaged halvings, each with a one-pixel replicated border so that every sample has its
//! eight neighbours without a bounds test.

use larc_schemas::pixels::RgbImage;

/// One level: `width` × `height` samples stored with a one-sample border.
#[derive(Clone, Debug)]
pub struct Plane {
    pub width: usize,
    pub height: usize,
    /// Row length of `data`: `width + 2`.
    pub stride: usize,
    /// `(height + 2) * stride` samples; sample (x, y) is at `(y + 1) * stride + x + 1`.
    pub data: Vec<u8>,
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

impl Plane {
    fn empty(width: usize, height: usize) -> Plane {
        let stride = width + 2;
        Plane {
            width,
            height,
            stride,
            data: vec![0; (height + 2) * stride],
        }
    }

    /// Row `y` of the padded data, `-1..=height` (border rows included), as a slice of `stride`
    /// samples starting at the left border.
    #[inline]
    pub fn padded_row(&self, y: usize) -> &[u8] {
        let start = y * self.stride;
        self.data.get(start..start + self.stride).unwrap_or(&[])
    }

    /// Copies the outermost samples into the border.
    fn replicate_border(&mut self) {
        let (w, h, s) = (self.width, self.height, self.stride);
        for row in self.data.chunks_exact_mut(s).skip(1).take(h) {
            row[0] = row[1];
            row[w + 1] = row[w];
        }
        let (top, rest) = self.data.split_at_mut(s);
        top.copy_from_slice(&rest[..s]);
        let (rest, bottom) = self.data.split_at_mut((h + 1) * s);
        bottom.copy_from_slice(&rest[h * s..]);
    }

    /// The luma of an image, and whether the image is grey (R = G = B everywhere, as
    /// `RgbImage::is_grey`), found in the same pass.
    pub fn luma(image: &RgbImage) -> (Plane, bool) {
        let (w, h) = (image.width as usize, image.height as usize);
        let mut p = Plane::empty(w, h);
        if w == 0 || h == 0 {
            return (p, true);
        }
        let mut colour = 0u8;
        let rows = image.pixels.chunks_exact(3 * w).take(h);
        for (dst, src) in p.data.chunks_exact_mut(w + 2).skip(1).zip(rows) {
            for (d, px) in dst[1..=w].iter_mut().zip(src.chunks_exact(3)) {
                let (r, g, b) = (px[0], px[1], px[2]);
                colour |= (r ^ g) | (g ^ b);
                let y = LUMA_R[usize::from(r)] + LUMA_G[usize::from(g)] + LUMA_B[usize::from(b)];
                *d = (y >> 16) as u8;
            }
        }
        p.replicate_border();
        (p, colour == 0)
    }

    /// The next pyramid level: each sample the rounded mean of a 2 × 2 block (an odd last row
    /// or column is dropped). `None` when this level is too small to halve.
    pub fn halve(&self) -> Option<Plane> {
        let (w, h) = (self.width / 2, self.height / 2);
        if w == 0 || h == 0 {
            return None;
        }
        let mut p = Plane::empty(w, h);
        for y in 0..h {
            let a = self.padded_row(2 * y + 1);
            let b = self.padded_row(2 * y + 2);
            let dst = p
                .data
                .get_mut((y + 1) * p.stride + 1..(y + 1) * p.stride + 1 + w)?;
            let a = a.get(1..=2 * w)?;
            let b = b.get(1..=2 * w)?;
            for ((d, a), b) in dst.iter_mut().zip(a.chunks_exact(2)).zip(b.chunks_exact(2)) {
                let sum = u16::from(a[0]) + u16::from(a[1]) + u16::from(b[0]) + u16::from(b[1]);
                *d = ((sum + 2) >> 2) as u8;
            }
        }
        p.replicate_border();
        Some(p)
    }
}

/// Luma levels built on demand: level `l` has samples `2^l` pixels apart.
#[derive(Debug)]
pub struct Pyramid {
    levels: Vec<Plane>,
}

impl Pyramid {
    /// The pyramid's first level, and whether the image is grey.
    pub fn new(image: &RgbImage) -> (Pyramid, bool) {
        let (plane, grey) = Plane::luma(image);
        (
            Pyramid {
                levels: vec![plane],
            },
            grey,
        )
    }

    /// Level `level`, or the coarsest one that exists if the image cannot be halved that often.
    /// Returns the level actually used with it.
    pub fn level(&mut self, level: usize) -> (usize, &Plane) {
        while self.levels.len() <= level {
            let Some(next) = self.levels.last().and_then(Plane::halve) else {
                break;
            };
            self.levels.push(next);
        }
        let used = level.min(self.levels.len() - 1);
        (used, &self.levels[used])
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

    #[test]
    fn luma_matches_the_schemas_grey_and_border_is_replicated() {
        let img = image(5, 3, |x, y| {
            [(x * 50) as u8, (y * 90) as u8, (x * y * 17) as u8]
        });
        let (p, grey) = Plane::luma(&img);
        assert!(!grey);
        let g = img.to_gray();
        for y in 0..3 {
            for x in 0..5 {
                assert_eq!(at(&p, x, y), g.pixels[(y * 5 + x) as usize]);
            }
        }
        assert_eq!(at(&p, -1, -1), at(&p, 0, 0));
        assert_eq!(at(&p, 5, 1), at(&p, 4, 1));
        assert_eq!(at(&p, 2, 3), at(&p, 2, 2));
        assert_eq!(at(&p, 5, 3), at(&p, 4, 2));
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
                let (p, grey) = Plane::luma(&img);
                assert_eq!(at(&p, 0, 0), img.to_gray().pixels[0], "{rgb:?}");
                assert_eq!(grey, img.is_grey());
            }
        }
    }

    #[test]
    fn halving_averages_blocks_and_stops_at_one_sample() {
        let img = image(5, 4, |x, y| {
            let v = (x + 4 * y) as u8 * 10;
            [v, v, v]
        });
        let (mut pyr, grey) = Pyramid::new(&img);
        assert!(grey);
        let (l, p1) = pyr.level(1);
        assert_eq!((l, p1.width, p1.height), (1, 2, 2));
        // (0 + 10 + 40 + 50) / 4 = 25
        assert_eq!(at(p1, 0, 0), 25);
        let (l, p) = pyr.level(9);
        assert_eq!((l, p.width, p.height), (2, 1, 1));
    }
}
