//! Scale-space extrema: the 3×3×3 test, the quadratic refinement, the contrast and edge
//! tests (Lowe 2004 §3–4) and the ranking that keeps the strongest.
//!
//! Which keypoints are kept is decided by [`select_covering_by`]: the N strongest of the whole
//! image (the thesis), or, with a grid of [`Params::regions`], the strongest of each region in
//! turn, so that a few very textured parts of a frame cannot take every keypoint.

use std::cmp::Ordering;

use crate::orientation::dominant_orientation;
use crate::pyramid::{BORDER, DogPyramid, Octave};
use crate::{Keypoint, Params};

/// Newton steps of the refinement before a candidate that keeps moving is dropped (Lowe).
const MAX_STEPS: usize = 5;

/// A refined extremum, in octave coordinates.
#[derive(Clone, Copy, Debug)]
struct Extremum {
    octave: usize,
    layer: usize,
    row: usize,
    col: usize,
    x: f64,
    y: f64,
    /// Layer plus sub-layer offset.
    scale: f64,
    response: f64,
}

#[inline(always)]
fn fmax(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

#[inline(always)]
fn fmin(a: f32, b: f32) -> f32 {
    if a < b { a } else { b }
}

/// Width of the blocks the 3×3×3 scan skips at once when no sample passes the threshold.
const BLOCK: usize = 16;

/// Folds the three columns around each sample of a block into its neighbour maximum and
/// minimum; `n` holds the block's columns and one more on each side.
#[inline(always)]
fn neighbours3(hi: &mut [f32; BLOCK], lo: &mut [f32; BLOCK], n: &[f32; BLOCK + 2]) {
    for i in 0..BLOCK {
        let (a, b, c) = (n[i], n[i + 1], n[i + 2]);
        hi[i] = fmax(hi[i], fmax(fmax(a, b), c));
        lo[i] = fmin(lo[i], fmin(fmin(a, b), c));
    }
}

/// Whether `v` (at column `x` of the centre row) is ≥ (if positive) or ≤ (if negative) all
/// 26 neighbours in `rows`: rows y−1, y, y+1 of the layers below, at and above. Same-layer
/// neighbours come first, as they reject most samples.
#[inline]
fn is_extremum(rows: &[&[f32]; 9], x: usize, v: f32) -> bool {
    let order = [3usize, 4, 5, 0, 1, 2, 6, 7, 8];
    let Some(lo) = x.checked_sub(1) else {
        return false;
    };
    if v > 0.0 {
        order.iter().all(|&r| {
            rows[r]
                .get(lo..lo + 3)
                .is_some_and(|n| n[0] <= v && n[1] <= v && n[2] <= v)
        })
    } else {
        order.iter().all(|&r| {
            rows[r]
                .get(lo..lo + 3)
                .is_some_and(|n| n[0] >= v && n[1] >= v && n[2] >= v)
        })
    }
}

/// Columns of the centre row (`all[4]`) that are ≥ (≤) all 26 neighbours and above
/// `threshold` in magnitude, passed to `out`. `all` holds rows y − 1, y, y + 1 of the DoG
/// layers below, at and above, each `w` long. Like OpenCV, "≥ every
/// neighbour": a plateau gives several candidates, which the refinement merges.
///
/// Fewer than a tenth of the samples of a real image pass the threshold, scattered, so
/// per-sample branches would be mispredicted. The row is screened in blocks of [`BLOCK`] by
/// the largest magnitude (a vectorised reduction); a block that passes gets the neighbour
/// maximum and minimum of all its samples computed branch-free over fixed-size arrays, and the
/// resulting bit mask, almost always empty, is walked bit by bit.
pub(crate) fn scan_row(all: &[&[f32]; 9], w: usize, threshold: f32, mut out: impl FnMut(usize)) {
    if w < 2 * BORDER + 1 || all.iter().any(|r| r.len() < w) {
        return;
    }
    let m = [all[3], all[4], all[5]];
    let (x0, x1) = (BORDER, w - BORDER);
    let mut xs = x0;
    while xs + BLOCK <= x1 {
        let Some(block) = m[1]
            .get(xs..xs + BLOCK)
            .and_then(|b| <&[f32; BLOCK]>::try_from(b).ok())
        else {
            return;
        };
        // Largest magnitude in four lanes, so that the reduction vectorises.
        let mut peak = [0.0f32; 4];
        for c in block.chunks_exact(4) {
            for (p, &v) in peak.iter_mut().zip(c) {
                *p = fmax(*p, v.abs());
            }
        }
        if fmax(fmax(peak[0], peak[1]), fmax(peak[2], peak[3])) > threshold {
            let mut hi_n = [f32::NEG_INFINITY; BLOCK];
            let mut lo_n = [f32::INFINITY; BLOCK];
            // Columns xs − 1 ..= xs + BLOCK of each row: the block and one neighbour either
            // side. Unrolled over the rows so the accumulators stay in registers.
            fn window(row: &[f32], xs: usize) -> Option<&[f32; BLOCK + 2]> {
                row.get(xs - 1..xs + BLOCK + 1)
                    .and_then(|n| <&[f32; BLOCK + 2]>::try_from(n).ok())
            }
            let (Some(n0), Some(n1), Some(n2), Some(n3), Some(n4)) = (
                window(all[0], xs),
                window(all[1], xs),
                window(all[2], xs),
                window(all[3], xs),
                window(all[4], xs),
            ) else {
                return;
            };
            let (Some(n5), Some(n6), Some(n7), Some(n8)) = (
                window(all[5], xs),
                window(all[6], xs),
                window(all[7], xs),
                window(all[8], xs),
            ) else {
                return;
            };
            // The same layer first (rows y ± 1, and the centre row without the sample
            // itself): most samples fail there, and a block none of whose samples is a 3×3
            // extremum skips the other two layers.
            for n in [n3, n5] {
                neighbours3(&mut hi_n, &mut lo_n, n);
            }
            for i in 0..BLOCK {
                let (a, c) = (n4[i], n4[i + 2]);
                hi_n[i] = fmax(hi_n[i], fmax(a, c));
                lo_n[i] = fmin(lo_n[i], fmin(a, c));
            }
            let hits = |hi_n: &[f32; BLOCK], lo_n: &[f32; BLOCK]| {
                let mut mask = 0u32;
                for i in 0..BLOCK {
                    let v = block[i];
                    let hit = (v > threshold) & (v >= hi_n[i]) | (v < -threshold) & (v <= lo_n[i]);
                    mask |= u32::from(hit) << i;
                }
                mask
            };
            if hits(&hi_n, &lo_n) == 0 {
                xs += BLOCK;
                continue;
            }
            for n in [n0, n1, n2, n6, n7, n8] {
                neighbours3(&mut hi_n, &mut lo_n, n);
            }
            let mut mask = hits(&hi_n, &lo_n);
            while mask != 0 {
                let i = mask.trailing_zeros() as usize;
                out(xs + i);
                mask &= mask - 1;
            }
        }
        xs += BLOCK;
    }
    for x in xs..x1 {
        if let Some(&v) = m[1].get(x)
            && v.abs() > threshold
            && is_extremum(all, x, v)
        {
            out(x);
        }
    }
}

/// The 3×3 Hessian and gradient of `D` at a sample, by central differences (Lowe eq. 3).
struct Fit {
    value: f64,
    gradient: [f64; 3],
    hessian: [[f64; 3]; 3],
}

fn fit(oct: &Octave, layer: usize, r: usize, c: usize) -> Option<Fit> {
    let (prev, cur, next) = (layer.checked_sub(1)?, layer, layer + 1);
    let at = |l: usize, dr: isize, dc: isize| -> Option<f64> {
        let rr = r.checked_add_signed(dr)?;
        let cc = c.checked_add_signed(dc)?;
        oct.dog_at(l, rr, cc).map(f64::from)
    };
    let v = at(cur, 0, 0)?;
    let dx = (at(cur, 0, 1)? - at(cur, 0, -1)?) * 0.5;
    let dy = (at(cur, 1, 0)? - at(cur, -1, 0)?) * 0.5;
    let ds = (at(next, 0, 0)? - at(prev, 0, 0)?) * 0.5;
    let dxx = at(cur, 0, 1)? + at(cur, 0, -1)? - 2.0 * v;
    let dyy = at(cur, 1, 0)? + at(cur, -1, 0)? - 2.0 * v;
    let dss = at(next, 0, 0)? + at(prev, 0, 0)? - 2.0 * v;
    let dxy = (at(cur, 1, 1)? - at(cur, 1, -1)? - at(cur, -1, 1)? + at(cur, -1, -1)?) * 0.25;
    let dxs = (at(next, 0, 1)? - at(next, 0, -1)? - at(prev, 0, 1)? + at(prev, 0, -1)?) * 0.25;
    let dys = (at(next, 1, 0)? - at(next, -1, 0)? - at(prev, 1, 0)? + at(prev, -1, 0)?) * 0.25;
    Some(Fit {
        value: v,
        gradient: [dx, dy, ds],
        hessian: [[dxx, dxy, dxs], [dxy, dyy, dys], [dxs, dys, dss]],
    })
}

/// Solves `H x = g` by Cramer's rule; `None` when `H` is (numerically) singular.
fn solve3(h: &[[f64; 3]; 3], g: &[f64; 3]) -> Option<[f64; 3]> {
    let det3 = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let det = det3(h);
    let scale = h.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
    if !det.is_finite() || det.abs() <= 1e-12 * scale * scale * scale {
        return None;
    }
    let mut x = [0.0; 3];
    for (col, xi) in x.iter_mut().enumerate() {
        let mut m = *h;
        for (row, mr) in m.iter_mut().enumerate() {
            mr[col] = g[row];
        }
        *xi = det3(&m) / det;
    }
    Some(x)
}

/// Refines a candidate (Lowe §4): Newton steps on the quadratic Taylor expansion of `D`,
/// moving to the neighbouring sample while an offset exceeds half a sample, then the
/// contrast test on the interpolated value and the edge test on the 2×2 spatial Hessian.
fn refine(
    oct: &Octave,
    octave: usize,
    layer: usize,
    row: usize,
    col: usize,
    scales: usize,
    params: &Params,
) -> Option<Extremum> {
    let (w, h) = (oct.width, oct.height);
    let (mut layer, mut r, mut c) = (layer, row, col);
    let mut step = 0;
    let (f, offset) = loop {
        let f = fit(oct, layer, r, c)?;
        let x = solve3(&f.hessian, &f.gradient)?.map(|v| -v);
        if x.iter().all(|v| v.abs() < 0.5) {
            break (f, x);
        }
        step += 1;
        if step >= MAX_STEPS || x.iter().any(|v| !v.is_finite() || v.abs() > 1e6) {
            return None;
        }
        let move_to = |p: usize, d: f64| p.checked_add_signed(d.round() as isize);
        c = move_to(c, x[0])?;
        r = move_to(r, x[1])?;
        layer = move_to(layer, x[2])?;
        if layer < 1
            || layer > scales
            || c < BORDER
            || c >= w - BORDER
            || r < BORDER
            || r >= h - BORDER
        {
            return None;
        }
    };
    let response = f.value
        + 0.5
            * f.gradient
                .iter()
                .zip(&offset)
                .map(|(g, o)| g * o)
                .sum::<f64>();
    if response.abs() * (scales as f64) < params.contrast_threshold {
        return None;
    }
    let [[dxx, dxy, _], [_, dyy, _], _] = f.hessian;
    let trace = dxx + dyy;
    let det = dxx * dyy - dxy * dxy;
    let ratio = params.edge_ratio;
    if det <= 0.0 || trace * trace * ratio >= (ratio + 1.0) * (ratio + 1.0) * det {
        return None;
    }
    Some(Extremum {
        octave,
        layer,
        row: r,
        col: c,
        x: c as f64 + offset[0],
        y: r as f64 + offset[1],
        scale: layer as f64 + offset[2],
        response,
    })
}

/// The order of keypoints: larger |response| first, then by position and scale so that the
/// order (and which keypoints survive the cut to N) never depends on the scan order.
pub(crate) fn rank(a: &Keypoint, b: &Keypoint) -> Ordering {
    b.response
        .abs()
        .total_cmp(&a.response.abs())
        .then(a.y.total_cmp(&b.y))
        .then(a.x.total_cmp(&b.x))
        .then(a.sigma.total_cmp(&b.sigma))
        .then(a.octave.cmp(&b.octave))
        .then(a.layer.cmp(&b.layer))
        .then(a.response.total_cmp(&b.response))
}

/// The region of a grid of `[columns, rows]` over a `width` × `height` image (pixel centres
/// at integers, so the image spans −0.5 .. width − 0.5) that holds `(x, y)`, row-major.
fn region_of(x: f32, y: f32, regions: [u32; 2], (width, height): (usize, usize)) -> usize {
    let cell = |v: f32, n: u32, len: usize| {
        let i = ((f64::from(v) + 0.5) * f64::from(n) / len.max(1) as f64).floor();
        // Saturating: a coordinate on the far border (or outside by rounding) stays in the
        // last region.
        (i.max(0.0) as usize).min(n.max(1) as usize - 1)
    };
    cell(y, regions[1], height) * regions[0] as usize + cell(x, regions[0], width)
}

/// [`select_covering_by`] of plain keypoints (the tests' form).
#[cfg(test)]
pub(crate) fn select_covering(
    keypoints: &[Keypoint],
    n: usize,
    regions: [u32; 2],
    image: (usize, usize),
) -> Vec<usize> {
    select_covering_by(keypoints, |k| k, n, regions, image)
}

/// Indices of the items to keep, strongest first by [`rank`]: at most `n`, and exactly `n`
/// when there are that many. Each item holds a keypoint, which `keypoint` reads, so that the
/// detector's candidates need not be copied out to be ranked.
///
/// With one region these are the `n` strongest. With a grid, each region's keypoints are
/// ranked, and the regions take turns: round `k` keeps the `k`-th strongest of every region
/// that still has one, the round's keypoints in [`rank`] order when it would pass `n`. Sorting
/// by (round, rank) is that procedure in one step; it depends on nothing but the keypoints.
pub(crate) fn select_covering_by<T>(
    items: &[T],
    keypoint: impl Fn(&T) -> &Keypoint,
    n: usize,
    regions: [u32; 2],
    image: (usize, usize),
) -> Vec<usize> {
    let keypoints = |i: usize| items.get(i).map(&keypoint);
    let by_rank = |a: &usize, b: &usize| match (keypoints(*a), keypoints(*b)) {
        (Some(a), Some(b)) => rank(a, b),
        _ => a.cmp(b),
    };
    let mut order: Vec<usize> = (0..items.len()).collect();
    if regions == [1, 1] {
        // The thesis' cut: a linear-time selection, then only the kept ones sorted.
        if order.len() > n {
            order.select_nth_unstable_by(n, by_rank);
            order.truncate(n);
        }
        order.sort_by(by_rank);
        return order;
    }
    order.sort_by(by_rank);
    let mut taken = vec![0usize; regions[0] as usize * regions[1] as usize];
    // (round within its region, position in the whole ranking) of each keypoint.
    let mut turns: Vec<(usize, usize)> = order
        .iter()
        .enumerate()
        .map(|(pos, &i)| {
            let round = keypoints(i)
                .map(|k| region_of(k.x, k.y, regions, image))
                .and_then(|r| taken.get_mut(r))
                .map_or(0, |t| {
                    *t += 1;
                    *t - 1
                });
            (round, pos)
        })
        .collect();
    turns.sort_unstable();
    turns.truncate(n);
    let mut kept: Vec<usize> = turns.into_iter().map(|(_, pos)| pos).collect();
    kept.sort_unstable();
    kept.into_iter()
        .filter_map(|pos| order.get(pos).copied())
        .collect()
}

impl DogPyramid {
    /// All keypoints of the scale space that pass the contrast and edge tests, before the cut
    /// to N, in no particular order, without orientation.
    fn all_extrema(&self, params: &Params) -> Vec<(Extremum, Keypoint)> {
        let s = self.scales;
        let mut found: Vec<Extremum> = self
            .candidates
            .iter()
            .filter_map(|c| {
                let oct = self
                    .octaves
                    .get(c.octave)
                    .filter(|_| c.octave < self.count)?;
                refine(oct, c.octave, c.layer, c.row, c.col, s, params)
            })
            .collect();
        // Neighbouring candidates can converge on the same sample; keep it once.
        found.sort_by_key(|e| (e.octave, e.layer, e.row, e.col));
        found.dedup_by_key(|e| (e.octave, e.layer, e.row, e.col));
        let k_half = 2f64.powf(0.5 / s as f64);
        found
            .into_iter()
            .map(|e| {
                let (x, y) = self.to_original(e.octave, e.x, e.y);
                let sigma_octave = self.sigma0 * 2f64.powf(e.scale / s as f64) * k_half;
                let kp = Keypoint {
                    x: x as f32,
                    y: y as f32,
                    sigma: self.sigma_to_original(e.octave, sigma_octave) as f32,
                    octave: e.octave as i32 + self.first_octave,
                    layer: e.layer as i32,
                    response: e.response as f32,
                    orientation: 0.0,
                };
                (e, kp)
            })
            .collect()
    }

    /// The `params.keypoints` strongest keypoints (of each of `params.regions` in turn, see
    /// [`select_covering_by`]), strongest first, with their orientation.
    pub fn extrema(&self, params: &Params) -> Vec<Keypoint> {
        let all = self.all_extrema(params);
        let kept = select_covering_by(
            &all,
            |(_, kp)| kp,
            params.keypoints,
            params.regions,
            self.original,
        );
        let s = self.scales as f64;
        let k_half = 2f64.powf(0.5 / s);
        kept.into_iter()
            .filter_map(|i| all.get(i).copied())
            .map(|(e, mut kp)| {
                if let Some(oct) = self.octaves.get(e.octave)
                    && let Some(img) = oct.gauss.get(e.layer)
                {
                    let sigma_octave = self.sigma0 * 2f64.powf(e.scale / s) * k_half;
                    kp.orientation = dominant_orientation(
                        img,
                        oct.width,
                        oct.height,
                        e.x.round() as usize,
                        e.y.round() as usize,
                        sigma_octave,
                    );
                }
                kp
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn at(x: f32, y: f32, response: f32) -> Keypoint {
        Keypoint {
            x,
            y,
            sigma: 2.0,
            octave: 0,
            layer: 1,
            response,
            orientation: 0.0,
        }
    }

    #[test]
    fn regions_take_turns_so_every_quadrant_with_keypoints_gets_some() {
        // 100×100: ten strong keypoints top left, two weak ones top right, one bottom left,
        // none bottom right.
        let mut kps: Vec<Keypoint> = (0..10)
            .map(|i| at(10.0 + i as f32, 20.0, 1.0 - 0.01 * i as f32))
            .collect();
        kps.push(at(80.0, 10.0, -0.1)); // 10: top right (sign does not matter, |D| does)
        kps.push(at(60.0, 40.0, 0.05)); // 11: top right
        kps.push(at(30.0, 70.0, 0.2)); // 12: bottom left
        let image = (100, 100);
        // The thesis: the six strongest, all top left.
        assert_eq!(
            select_covering(&kps, 6, [1, 1], image),
            vec![0, 1, 2, 3, 4, 5]
        );
        // Round 0 takes 0, 10 and 12; round 1 takes 1 and 11; round 2 only 2 is left.
        assert_eq!(
            select_covering(&kps, 6, [2, 2], image),
            vec![0, 1, 2, 12, 10, 11]
        );
        // Cut inside round 1: its strongest (1) before 11.
        assert_eq!(select_covering(&kps, 4, [2, 2], image), vec![0, 1, 12, 10]);
        // Fewer keypoints than asked: all of them, strongest first.
        let all = select_covering(&kps, 50, [2, 2], image);
        assert_eq!(all, vec![0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 12, 10, 11]);
        // Columns 4 pixels wide: the top-left ones fall in columns 2 (0, 1), 3 (2..=5) and
        // 4 (6..=9); round 0 has six regions, the four strongest of them are kept.
        assert_eq!(select_covering(&kps, 4, [25, 1], image), vec![0, 2, 6, 12]);
    }

    #[test]
    fn a_region_border_belongs_to_the_region_after_it() {
        let image = (100, 60);
        // Pixel centres at integers: the image spans −0.5 .. 99.5, halves meet at 49.5.
        assert_eq!(region_of(49.4, 0.0, [2, 2], image), 0);
        assert_eq!(region_of(49.5, 0.0, [2, 2], image), 1);
        assert_eq!(region_of(-0.5, -0.5, [2, 2], image), 0);
        assert_eq!(region_of(99.5, 59.5, [2, 2], image), 3);
        assert_eq!(region_of(10.0, 29.5, [2, 2], image), 2);
        assert_eq!(region_of(1000.0, -7.0, [3, 1], image), 2);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        #[test]
        fn covering_keeps_n_and_is_fair_to_every_region(
            points in prop::collection::vec((0u32..64, 0u32..48, 1u32..1000), 0..80),
            n in 1usize..40,
            cols in 1u32..6,
            rows in 1u32..6,
        ) {
            let image = (64, 48);
            let kps: Vec<Keypoint> = points
                .iter()
                .map(|&(x, y, r)| at(x as f32, y as f32, r as f32 / 1000.0))
                .collect();
            let kept = select_covering(&kps, n, [cols, rows], image);
            prop_assert_eq!(kept.len(), n.min(kps.len()));
            let mut unique = kept.clone();
            unique.sort_unstable();
            unique.dedup();
            prop_assert_eq!(unique.len(), kept.len());
            prop_assert!(kept.iter().all(|&i| i < kps.len()));
            prop_assert!(kept.windows(2).all(|w| rank(&kps[w[0]], &kps[w[1]]).is_le()));
            // Each region keeps a prefix of its own ranking, and no region keeps more than one
            // more than a region that had keypoints left over.
            let regions = (cols * rows) as usize;
            let region = |i: usize| region_of(kps[i].x, kps[i].y, [cols, rows], image);
            let mut ranked: Vec<usize> = (0..kps.len()).collect();
            ranked.sort_by(|&a, &b| rank(&kps[a], &kps[b]));
            let mut short = usize::MAX;
            let mut most = 0;
            // Compared as keypoints, not indices: equal keypoints may be kept in either order.
            let of = |is: &[usize]| is.iter().map(|&i| kps[i]).collect::<Vec<Keypoint>>();
            for r in 0..regions {
                let own: Vec<usize> = ranked.iter().copied().filter(|&i| region(i) == r).collect();
                let mine: Vec<usize> = kept.iter().copied().filter(|&i| region(i) == r).collect();
                prop_assert_eq!(of(&own[..mine.len()]), of(&mine));
                if mine.len() < own.len() {
                    short = short.min(mine.len());
                }
                most = most.max(mine.len());
            }
            prop_assert!(short == usize::MAX || most <= short + 1, "{most} vs {short}");
            if [cols, rows] == [1, 1] {
                ranked.truncate(n);
                prop_assert_eq!(of(&kept), of(&ranked));
            }
        }
    }

    /// The 26-neighbour test written plainly.
    fn naive(layers: [&[f32]; 3], w: usize, y: usize, x: usize, threshold: f32) -> bool {
        let v = layers[1][y * w + x];
        if v.abs() <= threshold {
            return false;
        }
        let mut all_le = true;
        let mut all_ge = true;
        for (l, img) in layers.iter().enumerate() {
            for dy in [-1isize, 0, 1] {
                for dx in [-1isize, 0, 1] {
                    if l == 1 && dy == 0 && dx == 0 {
                        continue;
                    }
                    let n = img[(y as isize + dy) as usize * w + (x as isize + dx) as usize];
                    all_le &= n <= v;
                    all_ge &= n >= v;
                }
            }
        }
        (v > 0.0 && all_le) || (v < 0.0 && all_ge)
    }

    #[test]
    fn block_scan_matches_the_plain_26_neighbour_test() {
        // 61 columns: three full blocks and a scalar tail; coarse quantisation makes plateaus.
        let (w, h) = (61usize, 14usize);
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut layer = || -> Vec<f32> {
            (0..w * h)
                .map(|_| {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    ((state >> 40) % 9) as f32 * 0.01 - 0.04
                })
                .collect()
        };
        let (lo, mid, hi) = (layer(), layer(), layer());
        let threshold = 0.015;
        let mut found = 0;
        for y in BORDER..h - BORDER {
            let mut got = Vec::new();
            let layers = [&lo, &mid, &hi];
            let rows: [&[f32]; 9] =
                std::array::from_fn(|j| &layers[j / 3][(y + j % 3 - 1) * w..(y + j % 3) * w]);
            scan_row(&rows, w, threshold, |x| got.push(x));
            let want: Vec<usize> = (BORDER..w - BORDER)
                .filter(|&x| naive([&lo, &mid, &hi], w, y, x, threshold))
                .collect();
            assert_eq!(got, want, "row {y}");
            found += want.len();
        }
        assert!(found > 3, "the test data must have extrema: {found}");
    }
}
