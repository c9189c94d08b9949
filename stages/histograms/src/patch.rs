//! The three histograms of one keypoint's patch, accumulated in a single pass over its samples.
//!
//! A patch is the disc of radius `r` = max(`radius_factor` · σ, `min_radius_px`) around the
//! keypoint. It is read at the coarsest pyramid level `l` at which `r / 2^l` is at most
//! `max_sample_radius`, so that every patch has at most about π·`max_sample_radius`² samples
//! and, for patches larger than that, at least a quarter as many. A sample is a pixel of that
//! level whose centre lies in the disc; its luma and gradient come from the level, its colour
//! from the original pixel nearest the centre of the 2^l × 2^l block it averages (a point
//! sample of the patch's colours; averaging would invent mixed, desaturated colours).

use std::f32::consts::{PI, TAU};

use larc_schemas::pixels::RgbImage;

use crate::lbp;
use crate::params::{Params, TEXTURE_BINS};
use crate::pyramid::{self, Plane, Pyramid, Region};

/// Deepest pyramid level ever asked for; 2^30 pixels is far beyond any accepted image side.
const MAX_LEVEL: usize = 30;

/// Where a keypoint is and how large its patch is, in pixels of the original image.
#[derive(Clone, Copy, Debug)]
pub struct Spot {
    pub x: f32,
    pub y: f32,
    pub radius: f32,
    /// Radians, image coordinates (x right, y down); used only for relative orientation.
    pub orientation: f32,
}

/// The histograms of one patch, L1-normalised.
#[derive(Clone, Debug, PartialEq)]
pub struct Histograms {
    pub colour: Vec<f32>,
    pub edge: Vec<f32>,
    pub texture: Vec<f32>,
    /// Whether the disc reaches beyond the pixel centres of the image.
    pub clipped: bool,
    /// Pyramid level the patch was read at (samples are `2^level` pixels apart).
    pub level: usize,
    /// Number of samples read.
    pub samples: usize,
}

/// Buffers reused from patch to patch of a frame.
#[derive(Debug, Default)]
pub struct Scratch {
    column_weights: Vec<f32>,
    gradient_luma: Option<GammaTable>,
}

/// The luma each byte value counts as in gradients: 255 · (v / 255)^γ (see `Params::gamma`).
#[derive(Debug)]
struct GammaTable {
    gamma: f32,
    luma: [f32; 256],
}

impl GammaTable {
    fn new(gamma: f32) -> GammaTable {
        let mut luma = [0.0f32; 256];
        for (v, l) in luma.iter_mut().enumerate() {
            // γ = 1 is exactly the byte, so that the thesis' gradients keep their bits.
            *l = if gamma == 1.0 {
                v as f32
            } else {
                255.0 * (v as f32 / 255.0).powf(gamma)
            };
        }
        GammaTable { gamma, luma }
    }
}

impl GammaTable {
    /// The table in `slot` for `gamma`, built there first if it is missing or for another γ
    /// (once per frame: a frame's patches share their parameters).
    fn cached(slot: &mut Option<GammaTable>, gamma: f32) -> &GammaTable {
        if slot.as_ref().is_some_and(|t| t.gamma != gamma) {
            *slot = None;
        }
        slot.get_or_insert_with(|| GammaTable::new(gamma))
    }
}

/// Everything about a frame that its patches share.
pub struct FrameContext<'a> {
    image: &'a RgbImage,
    grey: bool,
    pyramid: Pyramid<'a>,
    scratch: Scratch,
}

impl<'a> FrameContext<'a> {
    pub fn new(image: &'a RgbImage) -> Self {
        FrameContext {
            image,
            grey: pyramid::is_grey(&image.pixels),
            pyramid: Pyramid::new(image),
            scratch: Scratch::default(),
        }
    }

    /// Whether the image is grey (R = G = B everywhere).
    pub fn grey(&self) -> bool {
        self.grey
    }
}

const fn reciprocals() -> [f32; 256] {
    let mut t = [0.0f32; 256];
    let mut v = 1;
    while v < 256 {
        t[v] = 1.0 / v as f32;
        v += 1;
    }
    t
}

/// 1 / v for every byte value (0 for 0): the colour channel's divisions.
static RECIPROCAL: [f32; 256] = reciprocals();

/// Divides by the sum; a histogram with nothing in it (a patch without any gradient, or
/// without samples) becomes uniform: it carries no information, and uniform is the one
/// distribution that says so without favouring any bin.
pub fn normalise(h: &mut [f32]) {
    let sum: f32 = h.iter().sum();
    if sum > 0.0 && sum.is_finite() {
        // Division, not a reciprocal: a sum of underflowing weights has no finite reciprocal.
        h.iter_mut().for_each(|v| *v /= sum);
    } else {
        let u = 1.0 / h.len().max(1) as f32;
        h.iter_mut().for_each(|v| *v = u);
    }
}

/// HOG's L2-Hys clipping: `h` L2-normalised and every value capped at `clip`. A histogram
/// without mass is left as it is (the L1 normalisation after it makes it uniform).
pub fn clip_l2(h: &mut [f32], clip: f32) {
    let norm = h.iter().map(|v| v * v).sum::<f32>().sqrt();
    if norm > 0.0 && norm.is_finite() {
        h.iter_mut().for_each(|v| *v = (*v / norm).min(clip));
    }
}

/// atan2 to about 1e-5 rad (a minimax polynomial for atan on [0, 1], Abramowitz & Stegun
/// 4.4.49-style), several times cheaper than the libm call; bins are 45° wide.
#[inline]
pub fn fast_atan2(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let (num, den) = if ay > ax { (ax, ay) } else { (ay, ax) };
    if den == 0.0 {
        return 0.0;
    }
    let a = num / den;
    let s = a * a;
    let mut r = (((((-0.011_721_2 * s + 0.052_653_32) * s - 0.116_432_87) * s + 0.193_543_46) * s
        - 0.332_623_47)
        * s
        + 0.999_977_26)
        * a;
    if ay > ax {
        r = std::f32::consts::FRAC_PI_2 - r;
    }
    if x < 0.0 {
        r = PI - r;
    }
    if y < 0.0 { -r } else { r }
}

/// Linear interpolation between bins with centres at 0, 1, ..., n − 1, clamped at the ends:
/// returns (bin, weight, next bin, its weight).
#[inline]
fn clamped(pos: f32, n: usize) -> (usize, f32, usize, f32) {
    if pos <= 0.0 || !pos.is_finite() {
        return (0, 1.0, 0, 0.0);
    }
    let last = n - 1;
    let b = pos as usize;
    if b >= last {
        return (last, 1.0, last, 0.0);
    }
    let f = pos - b as f32;
    (b, 1.0 - f, b + 1, f)
}

/// Linear interpolation between circular bins with centres at 0, 1, ..., n − 1 (n ≡ 0).
/// Positions within two turns of [0, n) take the fast path (every caller's do).
#[inline]
fn circular(pos: f32, n: usize) -> (usize, f32, usize, f32) {
    let nf = n as f32;
    let mut p = pos;
    if p < 0.0 {
        p += nf;
        if p < 0.0 {
            p += nf;
        }
    } else if p >= nf {
        p -= nf;
    }
    if !(0.0..nf).contains(&p) {
        if !pos.is_finite() {
            return (0, 1.0, 0, 0.0);
        }
        p = pos.rem_euclid(nf);
    }
    let b = (p as usize).min(n - 1);
    let f = (p - b as f32).clamp(0.0, 1.0);
    let next = if b + 1 == n { 0 } else { b + 1 };
    (b, 1.0 - f, next, f)
}

/// Constants of the colour channel (see [`Params`] for their meaning).
struct ColourBins {
    hue: usize,
    sat: usize,
    grey: usize,
    threshold: f32,
    min_max: f32,
    /// Saturation bin position = `sat_scale` × saturation + `sat_offset`.
    sat_scale: f32,
    sat_offset: f32,
    /// Grey bins per value level (1/255), hue bins per sextant.
    grey_scale: f32,
    hue_scale: f32,
}

impl ColourBins {
    fn new(params: &Params) -> ColourBins {
        ColourBins {
            hue: params.hue_bins as usize,
            sat: params.saturation_bins as usize,
            grey: params.grey_bins as usize,
            threshold: params.saturation_threshold,
            min_max: params.min_value * 255.0,
            // (saturation − threshold) / (1 − threshold) × bins − 0.5
            sat_scale: params.saturation_bins as f32 / (1.0 - params.saturation_threshold),
            sat_offset: -params.saturation_threshold * params.saturation_bins as f32
                / (1.0 - params.saturation_threshold)
                - 0.5,
            grey_scale: params.grey_bins as f32 / 255.0,
            hue_scale: params.hue_bins as f32 / 6.0,
        }
    }

    /// Adds a pixel. Layout: `hue_bin * saturation_bins + saturation_bin` for colours, then
    /// `hue_bins * saturation_bins + value_bin` for greys.
    #[inline]
    fn add(&self, h: &mut [f32], r: u8, g: u8, b: u8, w: f32, grey_frame: bool) {
        let max = r.max(g).max(b);
        let min = r.min(g).min(b);
        let (maxf, chroma) = (f32::from(max), f32::from(max - min));
        if grey_frame || maxf < self.min_max || chroma < self.threshold * maxf || chroma == 0.0 {
            let (b0, w0, b1, w1) = clamped(maxf * self.grey_scale - 0.5, self.grey);
            let base = self.hue * self.sat;
            add(h, base + b0, w * w0);
            add(h, base + b1, w * w1);
            return;
        }
        let (rf, gf, bf) = (f32::from(r), f32::from(g), f32::from(b));
        let inv_chroma = RECIPROCAL[usize::from(max - min)];
        // Hue in sextants [-1, 6): red 0, yellow 1, green 2, cyan 3, blue 4, magenta 5.
        let sextant = if max == r {
            (gf - bf) * inv_chroma
        } else if max == g {
            2.0 + (bf - rf) * inv_chroma
        } else {
            4.0 + (rf - gf) * inv_chroma
        };
        let (h0, hw0, h1, hw1) = circular(sextant * self.hue_scale, self.hue);
        let sat = chroma * RECIPROCAL[usize::from(max)];
        let (s0, sw0, s1, sw1) = clamped(sat * self.sat_scale + self.sat_offset, self.sat);
        add(h, h0 * self.sat + s0, w * hw0 * sw0);
        add(h, h0 * self.sat + s1, w * hw0 * sw1);
        add(h, h1 * self.sat + s0, w * hw1 * sw0);
        add(h, h1 * self.sat + s1, w * hw1 * sw1);
    }
}

#[inline]
fn add(h: &mut [f32], bin: usize, w: f32) {
    if let Some(v) = h.get_mut(bin) {
        *v += w;
    }
}

/// The patch's histograms. `spot` must be finite (the caller checks keypoints).
pub fn describe_spot(ctx: &mut FrameContext<'_>, spot: Spot, params: &Params) -> Histograms {
    let [colour_len, edge_len, _] = params.channel_lens();
    let mut colour = vec![0.0f32; colour_len];
    let mut edge = vec![0.0f32; edge_len];
    let mut texture = vec![0.0f32; TEXTURE_BINS];

    let (w, h) = (ctx.image.width as usize, ctx.image.height as usize);
    let r = spot.radius;
    let clipped = spot.x - r < 0.0
        || spot.y - r < 0.0
        || spot.x + r > (w as f32 - 1.0)
        || spot.y + r > (h as f32 - 1.0);

    let sampling = PatchSampling::new(&mut ctx.pyramid, spot, params);
    let level = sampling.level;
    let mut samples = 0usize;
    if let Some(plane) = sampling.region().and_then(|r| ctx.pyramid.plane(level, r)) {
        let Scratch {
            column_weights,
            gradient_luma,
        } = &mut ctx.scratch;
        let luma = &GammaTable::cached(gradient_luma, params.gamma).luma;
        samples = sampling.sample_disc(
            plane,
            (ctx.image, ctx.grey),
            (column_weights, luma),
            [&mut colour, &mut edge, &mut texture],
        );
    }
    if params.edge_clip > 0.0 {
        clip_l2(&mut edge, params.edge_clip);
    }
    normalise(&mut colour);
    normalise(&mut edge);
    normalise(&mut texture);
    if params.root {
        for h in [&mut colour, &mut edge, &mut texture] {
            h.iter_mut().for_each(|v| *v = v.sqrt());
        }
    }
    Histograms {
        colour,
        edge,
        texture,
        clipped,
        level,
        samples,
    }
}

/// Where a patch's samples lie at the pyramid level it is read at, and the constants that
/// turn a sample into its contributions to the three histograms.
struct PatchSampling {
    level: usize,
    /// Pixels between samples (2^level).
    step: usize,
    /// The patch's centre and radius in level samples.
    cx: f32,
    cy: f32,
    rl: f32,
    /// Offset, within a sample's block, of the original pixel its colour comes from.
    colour_offset: usize,
    /// 1 / (2 σ²) of the Gaussian sample weight (0 without a window).
    inv_two_var: f32,
    /// The patch frame: rotation by the keypoint's orientation (identity without relative
    /// orientation), and the matching rotation of the LBP code.
    cos_t: f32,
    sin_t: f32,
    theta: f32,
    lbp_shift: u32,
    bins: ColourBins,
    cells: usize,
    orients: usize,
    orient_scale: f32,
    cell_scale: f32,
    /// The disc's bounding box at the level, clipped to the level's samples.
    bx0: i64,
    bx1: i64,
    by0: i64,
    by1: i64,
}

impl PatchSampling {
    fn new(pyramid: &mut Pyramid<'_>, spot: Spot, params: &Params) -> PatchSampling {
        let r = spot.radius;
        let max_r = params.max_sample_radius as f32;
        let mut want = 0;
        while want < MAX_LEVEL && r / (1u64 << want) as f32 > max_r {
            want += 1;
        }
        let level = pyramid.level_for(want);
        let (plane_w, plane_h) = pyramid.size(level);
        let step = 1usize << level;
        let scale = step as f32;
        // Level sample i averages pixels i·step ..= i·step + step − 1, centred at i·step + (step − 1)/2.
        let cx = (spot.x - (scale - 1.0) * 0.5) / scale;
        let cy = (spot.y - (scale - 1.0) * 0.5) / scale;
        let rl = r / scale;
        let colour_offset = step / 2;

        let window = params.window * rl;
        let inv_two_var = if window > 0.0 {
            1.0 / (2.0 * window * window)
        } else {
            0.0
        };

        let (cos_t, sin_t, theta, lbp_shift) = if params.relative_orientation {
            let t = spot.orientation.rem_euclid(TAU);
            let k = ((t / (PI / 4.0)).round() as i64).rem_euclid(8) as u32;
            (t.cos(), t.sin(), t, k)
        } else {
            (1.0, 0.0, 0.0, 0)
        };

        let bins = ColourBins::new(params);
        let cells = params.edge_cells as usize;
        let orients = params.orientation_bins as usize;
        let orient_scale = orients as f32 / TAU;
        let cell_scale = cells as f32 * 0.5 / rl;

        let last_x = plane_w as i64 - 1;
        let last_y = plane_h as i64 - 1;
        let bx0 = ((cx - rl).ceil() as i64).max(0);
        let bx1 = ((cx + rl).floor() as i64).min(last_x);
        let by0 = ((cy - rl).ceil() as i64).max(0);
        let by1 = ((cy + rl).floor() as i64).min(last_y);
        PatchSampling {
            level,
            step,
            cx,
            cy,
            rl,
            colour_offset,
            inv_two_var,
            cos_t,
            sin_t,
            theta,
            lbp_shift,
            bins,
            cells,
            orients,
            orient_scale,
            cell_scale,
            bx0,
            bx1,
            by0,
            by1,
        }
    }

    /// The level's samples the patch reads, unless its bounding box is empty.
    fn region(&self) -> Option<Region> {
        let (bx0, bx1, by0, by1) = (self.bx0, self.bx1, self.by0, self.by1);
        (bx0 <= bx1 && by0 <= by1).then_some(Region {
            x0: bx0 as usize,
            x1: bx1 as usize,
            y0: by0 as usize,
            y1: by1 as usize,
        })
    }

    /// Adds every sample of the disc to the colour, edge and texture histograms, row by row;
    /// returns the number of samples.
    fn sample_disc(
        &self,
        plane: &Plane,
        (image, grey): (&RgbImage, bool),
        (weights, luma): (&mut Vec<f32>, &[f32; 256]),
        [colour, edge, texture]: [&mut [f32]; 3],
    ) -> usize {
        let PatchSampling {
            step,
            cx,
            cy,
            rl,
            colour_offset,
            inv_two_var,
            cos_t,
            sin_t,
            lbp_shift,
            bx0,
            bx1,
            by0,
            by1,
            ..
        } = *self;
        let bins = &self.bins;
        let (w, h) = (image.width as usize, image.height as usize);
        let mut samples = 0usize;
        weights.clear();
        weights.extend((bx0..=bx1).map(|i| {
            let dx = i as f32 - cx;
            (-dx * dx * inv_two_var).exp()
        }));
        let rgb_row_len = 3 * w;
        for j in by0..=by1 {
            let dy = j as f32 - cy;
            let half_sq = rl * rl - dy * dy;
            if half_sq < 0.0 {
                continue;
            }
            let half = half_sq.sqrt();
            let x0 = ((cx - half).ceil() as i64).max(bx0);
            let x1 = ((cx + half).floor() as i64).min(bx1);
            if x0 > x1 {
                continue;
            }
            let (x0, x1, ju) = (x0 as usize, x1 as usize, j as usize);
            let n = x1 - x0 + 1;
            let wy = (-dy * dy * inv_two_var).exp();
            // Padded rows j − 1, j, j + 1 of the level, from column x0 − 1 to x1 + 1.
            let (Some(up), Some(mid), Some(dn)) = (
                plane.padded_row(ju).get(x0..x1 + 3),
                plane.padded_row(ju + 1).get(x0..x1 + 3),
                plane.padded_row(ju + 2).get(x0..x1 + 3),
            ) else {
                continue;
            };
            let Some(col_w) = weights.get(x0 - bx0 as usize..x0 - bx0 as usize + n) else {
                continue;
            };
            let oy = (ju * step + colour_offset).min(h - 1);
            let Some(rgb_row) = image.pixels.get(oy * rgb_row_len..(oy + 1) * rgb_row_len) else {
                continue;
            };
            let rgb = rgb_row
                .chunks_exact(3)
                .skip(x0 * step + colour_offset)
                .step_by(step);
            let v = -sin_t * (x0 as f32 - cx) + cos_t * dy;
            let u = cos_t * (x0 as f32 - cx) + sin_t * dy;
            for (k, ((((u3, m3), d3), &wx), px)) in up
                .windows(3)
                .zip(mid.windows(3))
                .zip(dn.windows(3))
                .zip(col_w)
                .zip(rgb)
                .enumerate()
            {
                samples += 1;
                let wgt = wx * wy;
                bins.add(colour, px[0], px[1], px[2], wgt, grey);

                let centre = m3[1];
                let code = lbp::code(
                    centre,
                    [m3[2], d3[2], d3[1], d3[0], m3[0], u3[0], u3[1], u3[2]],
                )
                .rotate_right(lbp_shift);
                add(texture, lbp::bin(code), wgt);

                let l = |v: u8| luma[usize::from(v)];
                let gx = l(m3[2]) - l(m3[0]);
                let gy = l(d3[1]) - l(u3[1]);
                // The sample's offset in the patch frame (level units, within ±rl).
                let kf = k as f32;
                self.add_gradient(edge, gx, gy, wgt, u + cos_t * kf, v - sin_t * kf);
            }
        }
        samples
    }

    /// Adds a sample's gradient (`gx`, `gy`), weighted by `wgt`, to the edge histogram at the
    /// sample's offset (`pu`, `pv`) in the patch frame.
    #[inline]
    fn add_gradient(&self, edge: &mut [f32], gx: f32, gy: f32, wgt: f32, pu: f32, pv: f32) {
        let (rl, cells, orients) = (self.rl, self.cells, self.orients);
        if gx == 0.0 && gy == 0.0 {
            return;
        }
        let mag = (gx * gx + gy * gy).sqrt() * wgt;
        let angle = fast_atan2(gy, gx) - self.theta;
        let (o0, ow0, o1, ow1) = circular(angle * self.orient_scale, orients);
        // The offset in cells.
        let (c0, cw0, c1, cw1) = clamped((pu + rl) * self.cell_scale - 0.5, cells);
        let (r0, rw0, r1, rw1) = clamped((pv + rl) * self.cell_scale - 0.5, cells);
        for (cell, cw) in [
            (r0 * cells + c0, rw0 * cw0),
            (r0 * cells + c1, rw0 * cw1),
            (r1 * cells + c0, rw1 * cw0),
            (r1 * cells + c1, rw1 * cw1),
        ] {
            let m = mag * cw;
            add(edge, cell * orients + o0, m * ow0);
            add(edge, cell * orients + o1, m * ow1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_atan2_is_within_2e5_rad_of_libm() {
        let mut worst = 0.0f32;
        for i in -300..=300 {
            for j in -300..=300 {
                let (y, x) = (i as f32 * 0.85, j as f32 * 1.1);
                if x == 0.0 && y == 0.0 {
                    continue;
                }
                worst = worst.max((fast_atan2(y, x) - y.atan2(x)).abs());
            }
        }
        assert!(worst < 2e-5, "worst error {worst}");
    }

    #[test]
    fn interpolation_weights_sum_to_one_and_wrap() {
        assert_eq!(clamped(-0.3, 4), (0, 1.0, 0, 0.0));
        assert_eq!(clamped(3.2, 4), (3, 1.0, 3, 0.0));
        let (b0, w0, b1, w1) = clamped(1.25, 4);
        assert_eq!((b0, b1), (1, 2));
        assert!((w0 - 0.75).abs() < 1e-6 && (w1 - 0.25).abs() < 1e-6);
        let (b0, w0, b1, w1) = circular(7.5, 8);
        assert_eq!((b0, b1), (7, 0));
        assert!((w0 - 0.5).abs() < 1e-6 && (w1 - 0.5).abs() < 1e-6);
        let (b0, _, b1, _) = circular(-1e-9, 8);
        assert!(b0 < 8 && b1 < 8);
        assert_eq!(circular(-0.25, 8).0, 7);
    }

    #[test]
    fn normalise_sums_to_one_and_empty_is_uniform() {
        let mut h = vec![1.0, 3.0];
        normalise(&mut h);
        assert_eq!(h, vec![0.25, 0.75]);
        let mut z = vec![0.0; 4];
        normalise(&mut z);
        assert_eq!(z, vec![0.25; 4]);
    }
}
