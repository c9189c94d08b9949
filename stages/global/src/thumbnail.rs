//! The classical baseline: SeqSLAM (Milford & Wyeth 2012) on patch-normalised thumbnails.
//!
//! # Single frames ([`Thumbnail`], [`Thumbnail::sad`])
//!
//! The grey frame is resized to 64 × 32 (area average when shrinking, bilinear when enlarging,
//! [`crate::preprocess`]); every 8 × 8 patch is normalised to zero mean and unit variance
//! (population variance; a flat patch becomes all zeros), which removes the brightness and
//! contrast of each region; two thumbnails differ by the mean absolute difference of their
//! values (SeqSLAM's sum of absolute differences, divided by the number of values so that it
//! does not depend on the thumbnail size). Lower is more similar.
//!
//! # Sequences ([`SeqSlam`])
//!
//! For query frame `t` the vector `D_t` of differences to every reference is first, optionally,
//! contrast-enhanced ([`enhance_contrast`], SeqSLAM's "local contrast enhancement": each
//! difference is standardised by the mean and standard deviation of the query's differences to
//! the `window + 1` references around it). Then every reference `r` is scored by the best
//! straight line through the last `ds` enhanced vectors that ends at `r`: for each velocity `v`
//! of `min_velocity..=max_velocity` (in reference frames per query frame), the mean of
//! `D̂_{t−k}[r − round(v·k)]`, `k = 0..ds−1`, positions clamped to the reference's route. The
//! score is minus the best mean, so higher is better, as for every other similarity here.
//!
//! This is the online form: the score of query `t` uses only query frames up to `t` (the
//! original looks `ds/2` frames ahead as well), and over the first `ds − 1` frames the lines
//! are as long as the frames seen. Rounding `v·k` half away from zero is the same for every
//! reference (OpenSeqSLAM floors; the prototype rounded `r − v·k` half to even, which differs
//! at exact halves only).

use std::ops::Range;

use larc_schemas::pixels::GrayImage;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::preprocess::Resizer;
use crate::{Error, Result, invalid, mismatch};

/// Parameters of the patch-normalised thumbnail (SeqSLAM's front end).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ThumbnailParams {
    /// Thumbnail width in pixels (a multiple of `patch_px`).
    pub width_px: u32,
    /// Thumbnail height in pixels (a multiple of `patch_px`).
    pub height_px: u32,
    /// Side of the square patches normalised on their own.
    pub patch_px: u32,
}

impl Default for ThumbnailParams {
    fn default() -> Self {
        ThumbnailParams {
            width_px: 64,
            height_px: 32,
            patch_px: 8,
        }
    }
}

impl ThumbnailParams {
    /// Rejects sizes no thumbnail can be made with.
    pub fn validate(&self) -> Result<()> {
        if !(1..=256).contains(&self.patch_px) {
            return Err(invalid(
                "patch_px",
                self.patch_px,
                "must be 1 to 256 pixels",
            ));
        }
        for (param, side) in [("width_px", self.width_px), ("height_px", self.height_px)] {
            if side == 0 || side > 1024 || !side.is_multiple_of(self.patch_px) {
                return Err(invalid(
                    param,
                    side,
                    format!(
                        "must be a multiple of patch_px = {} up to 1024 pixels",
                        self.patch_px
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// A patch-normalised thumbnail, rows packed (64 × 32 values by default).
#[derive(Clone, Debug, PartialEq)]
pub struct Thumbnail {
    width: usize,
    height: usize,
    /// `width · height` values, each patch of zero mean and unit variance (or all zero).
    values: Vec<f32>,
}

/// Normalises every `patch` × `patch` patch of a `width`-wide image in place to zero mean and
/// unit (population) variance; a flat patch becomes zeros. `width` and the height must be
/// multiples of `patch`.
pub fn normalise_patches(values: &mut [f32], width: usize, patch: usize) {
    if width == 0 || patch == 0 {
        return;
    }
    let height = values.len() / width;
    let n = (patch * patch) as f64;
    for py in (0..height).step_by(patch) {
        for px in (0..width).step_by(patch) {
            let at = |y: usize, x: usize| (py + y) * width + px + x;
            let mut sum = 0.0f64;
            for y in 0..patch {
                for x in 0..patch {
                    sum += f64::from(values[at(y, x)]);
                }
            }
            let mean = sum / n;
            let mut var = 0.0f64;
            for y in 0..patch {
                for x in 0..patch {
                    var += (f64::from(values[at(y, x)]) - mean).powi(2);
                }
            }
            let sd = (var / n).sqrt();
            for y in 0..patch {
                for x in 0..patch {
                    let v = &mut values[at(y, x)];
                    *v = if sd > 0.0 {
                        ((f64::from(*v) - mean) / sd) as f32
                    } else {
                        0.0
                    };
                }
            }
        }
    }
}

impl Thumbnail {
    /// Width in values.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in values.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The `width · height` values, rows packed, each patch of zero mean and unit variance
    /// (or all zero for a flat patch).
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// The thumbnail of one grey frame of any size.
    pub fn new(image: &GrayImage, params: &ThumbnailParams) -> Result<Thumbnail> {
        Thumbnail::with(&mut Resizer::new(), image, params)
    }

    fn with(
        resizer: &mut Resizer,
        image: &GrayImage,
        params: &ThumbnailParams,
    ) -> Result<Thumbnail> {
        params.validate()?;
        let (w, h) = (params.width_px as usize, params.height_px as usize);
        let mut small = Vec::new();
        resizer.resize(image, w, h, &mut small)?;
        let mut values: Vec<f32> = small.iter().map(|&p| f32::from(p)).collect();
        normalise_patches(&mut values, w, params.patch_px as usize);
        Ok(Thumbnail {
            width: w,
            height: h,
            values,
        })
    }

    /// A thumbnail stored earlier (its [`Thumbnail::values`]), checked against `params`.
    pub fn from_values(params: &ThumbnailParams, values: Vec<f32>) -> Result<Thumbnail> {
        params.validate()?;
        let (w, h) = (params.width_px as usize, params.height_px as usize);
        if values.len() != w * h {
            return Err(mismatch(
                "thumbnail values",
                format!("{} ({w} × {h})", w * h),
                values.len(),
            ));
        }
        if let Some((index, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(Error::NotFinite {
                what: "thumbnail value",
                index,
                value: f64::from(*v),
            });
        }
        Ok(Thumbnail {
            width: w,
            height: h,
            values,
        })
    }

    /// The thumbnails of many frames, in order, in parallel on the current rayon pool; fails
    /// with the error of the first failing frame in input order.
    pub fn all(images: &[GrayImage], params: &ThumbnailParams) -> Result<Vec<Thumbnail>> {
        params.validate()?;
        let each: Vec<Result<Thumbnail>> = images
            .par_iter()
            .map_init(Resizer::new, |r, image| Thumbnail::with(r, image, params))
            .collect();
        each.into_iter().collect()
    }

    /// Mean absolute difference to `other` (SeqSLAM's SAD per value); lower is more similar.
    pub fn sad(&self, other: &Thumbnail) -> Result<f32> {
        self.check_size(other)?;
        Ok(sad(&self.values, &other.values))
    }

    /// The difference of `self` to every reference, into `out`.
    pub fn sad_row(&self, refs: &[Thumbnail], out: &mut [f32]) -> Result<()> {
        if out.len() != refs.len() {
            return Err(mismatch(
                "difference output",
                format!("{} values (one per reference)", refs.len()),
                format!("{} values", out.len()),
            ));
        }
        for (o, r) in out.iter_mut().zip(refs) {
            *o = self.sad(r)?;
        }
        Ok(())
    }

    /// The difference of every query to every reference, row-major, queries in parallel
    /// (each value computed by one thread: identical for any number of threads).
    ///
    /// Fails if the thumbnails are not all of one size.
    pub fn sad_matrix(queries: &[Thumbnail], refs: &[Thumbnail]) -> Result<Vec<f32>> {
        if let Some(first) = queries.first().or(refs.first()) {
            for t in queries.iter().chain(refs) {
                first.check_size(t)?;
            }
        }
        let len = queries.len().checked_mul(refs.len()).ok_or_else(|| {
            mismatch(
                "difference matrix",
                "at most usize::MAX values",
                format!("{} × {}", queries.len(), refs.len()),
            )
        })?;
        let mut out = vec![0.0f32; len];
        if refs.is_empty() {
            return Ok(out);
        }
        out.par_chunks_mut(refs.len())
            .zip(queries.par_iter())
            .for_each(|(row, q)| {
                for (o, r) in row.iter_mut().zip(refs) {
                    *o = sad(&q.values, &r.values);
                }
            });
        Ok(out)
    }

    fn check_size(&self, other: &Thumbnail) -> Result<()> {
        if (self.width, self.height) != (other.width, other.height) {
            return Err(mismatch(
                "thumbnail size",
                format!("{}×{}", self.width, self.height),
                format!("{}×{}", other.width, other.height),
            ));
        }
        Ok(())
    }
}

/// Mean absolute difference, in eight lanes so that it vectorises (a fixed order: the same
/// value on every machine and thread).
fn sad(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            lanes[k] += (x[k] - y[k]).abs();
        }
    }
    let tail: f32 = ra.iter().zip(rb).map(|(x, y)| (x - y).abs()).sum();
    (lanes.iter().sum::<f32>() + tail) / a.len().max(1) as f32
}

/// Parameters of the SeqSLAM sequence matcher.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SeqSlamParams {
    /// Query frames per trajectory, `ds` (SeqSLAM: 10).
    pub sequence_length: u32,
    /// Slowest trajectory, in reference frames per query frame.
    pub min_velocity: f64,
    /// Fastest trajectory.
    pub max_velocity: f64,
    /// Velocities tried, evenly spaced from `min_velocity` to `max_velocity`.
    pub velocity_steps: u32,
    /// Local contrast enhancement over `contrast_window + 1` references around each one
    /// (SeqSLAM: R = 10); 0 turns it off.
    pub contrast_window: u32,
    /// OpenSeqSLAM2's search: trajectories centred on the query frame, `sequence_length / 2`
    /// frames before and after it ([`centred_scores`]; offline, as published). `false`: the
    /// online form of [`SeqSlam`], trajectories ending at the query frame.
    pub centred: bool,
}

impl Default for SeqSlamParams {
    fn default() -> Self {
        SeqSlamParams {
            sequence_length: 10,
            min_velocity: 0.8,
            max_velocity: 1.2,
            velocity_steps: 5,
            contrast_window: 10,
            centred: true,
        }
    }
}

impl SeqSlamParams {
    /// Rejects values no trajectory search can be made with.
    pub fn validate(&self) -> Result<()> {
        if !(1..=1000).contains(&self.sequence_length) {
            return Err(invalid(
                "sequence_length",
                self.sequence_length,
                "must be 1 to 1000 query frames",
            ));
        }
        for (param, v) in [
            ("min_velocity", self.min_velocity),
            ("max_velocity", self.max_velocity),
        ] {
            if !(v.is_finite() && (0.0..=10.0).contains(&v)) {
                return Err(invalid(
                    param,
                    v,
                    "must be 0 to 10 reference frames per query frame",
                ));
            }
        }
        if self.max_velocity < self.min_velocity {
            return Err(invalid(
                "max_velocity",
                self.max_velocity,
                format!("must be at least min_velocity = {}", self.min_velocity),
            ));
        }
        if !(1..=100).contains(&self.velocity_steps)
            || (self.velocity_steps == 1 && self.max_velocity != self.min_velocity)
        {
            return Err(invalid(
                "velocity_steps",
                self.velocity_steps,
                "must be 1 to 100 (1 only when min_velocity = max_velocity)",
            ));
        }
        if self.contrast_window > 10_000 {
            return Err(invalid(
                "contrast_window",
                self.contrast_window,
                "must be 0 (off) to 10000 references",
            ));
        }
        Ok(())
    }

    /// The velocities tried, in reference frames per query frame.
    pub fn velocities(&self) -> Vec<f64> {
        let n = self.velocity_steps.max(1);
        if n == 1 {
            return vec![self.min_velocity];
        }
        let step = (self.max_velocity - self.min_velocity) / f64::from(n - 1);
        (0..n)
            .map(|i| {
                if i == n - 1 {
                    self.max_velocity
                } else {
                    self.min_velocity + f64::from(i) * step
                }
            })
            .collect()
    }
}

/// Checks that `routes` are consecutive, non-empty id ranges covering `0..n`.
fn check_routes(routes: &[Range<u32>], n: usize) -> Result<Vec<Range<usize>>> {
    if n == 0 {
        return Err(Error::BadRoutes {
            problem: "the map has no locations".to_owned(),
        });
    }
    let mut expected = 0usize;
    let mut out = Vec::with_capacity(routes.len());
    for (k, r) in routes.iter().enumerate() {
        let (a, b) = (r.start as usize, r.end as usize);
        if a != expected || b <= a {
            return Err(Error::BadRoutes {
                problem: format!(
                    "route {k} is {a}..{b}; routes must be consecutive, non-empty id ranges starting at 0 (expected one starting at {expected})"
                ),
            });
        }
        expected = b;
        out.push(a..b);
    }
    if expected != n {
        return Err(Error::BadRoutes {
            problem: format!("the routes cover 0..{expected} but the map has {n} locations"),
        });
    }
    Ok(out)
}

/// SeqSLAM's local contrast enhancement of one query's differences: each
/// `(d_r − mean) / (sd + 10⁻⁹)` over the references `r − window/2 ..= r + window/2` of `r`'s
/// route (population standard deviation). Windows are cut at the route's ends.
pub fn enhance_contrast(
    differences: &[f32],
    window: usize,
    routes: &[Range<u32>],
    out: &mut [f32],
) -> Result<()> {
    let routes = check_routes(routes, differences.len())?;
    if out.len() != differences.len() {
        return Err(mismatch(
            "enhanced differences",
            format!("{} values", differences.len()),
            format!("{} values", out.len()),
        ));
    }
    enhance(differences, window, &routes, out);
    Ok(())
}

fn enhance(d: &[f32], window: usize, routes: &[Range<usize>], out: &mut [f32]) {
    let half = window / 2;
    for route in routes {
        // Running sums over the window (f64: exact enough for any route length).
        let (a, e) = (route.start, route.end);
        let (mut s1, mut s2) = (0.0f64, 0.0f64);
        let (mut lo, mut hi) = (a, a); // window [lo, hi)
        for r in a..e {
            let (want_lo, want_hi) = (r.saturating_sub(half).max(a), (r + half + 1).min(e));
            while hi < want_hi {
                let v = f64::from(d[hi]);
                s1 += v;
                s2 += v * v;
                hi += 1;
            }
            while lo < want_lo {
                let v = f64::from(d[lo]);
                s1 -= v;
                s2 -= v * v;
                lo += 1;
            }
            let n = (hi - lo) as f64;
            let mean = s1 / n;
            let sd = (s2 / n - mean * mean).max(0.0).sqrt();
            out[r] = ((f64::from(d[r]) - mean) / (sd + 1e-9)) as f32;
        }
    }
}

/// OpenSeqSLAM2's trajectory search for one query frame (Milford & Wyeth 2012; Talbot et al.
/// 2018): `window[k]` is the contrast-enhanced difference vector (lower = more alike, one value
/// per reference) of query frame `t + k − centre`, `window[centre]` that of frame `t` itself.
/// Each reference `r` scores minus the lowest mean of `window[k][r + ⌊v · (k − centre)⌋]` over
/// the velocities `v` of `params` (in reference frames per query frame), a trajectory counting
/// only if it stays inside `r`'s route, as OpenSeqSLAM2 discards trajectories that leave the
/// map. References no trajectory reaches score the worst score of the others (or 0 if none is
/// reached). Into `out`; higher = better.
pub fn centred_scores(
    window: &[&[f32]],
    centre: usize,
    params: &SeqSlamParams,
    routes: &[Range<u32>],
    out: &mut [f32],
) -> Result<()> {
    params.validate()?;
    let n = out.len();
    let routes = check_routes(routes, n)?;
    if centre >= window.len() {
        return Err(mismatch(
            "trajectory centre",
            format!("below {}", window.len()),
            centre,
        ));
    }
    if let Some(d) = window.iter().find(|d| d.len() != n) {
        return Err(mismatch("differences", n, d.len()));
    }
    let offsets: Vec<Vec<i64>> = params
        .velocities()
        .iter()
        .map(|v| {
            (0..window.len())
                .map(|k| (v * (k as f64 - centre as f64)).floor() as i64)
                .collect()
        })
        .collect();
    let k_len = window.len() as f32;
    let mut worst = f32::INFINITY;
    for route in &routes {
        let (lo, hi) = (route.start as i64, route.end as i64);
        for r in route.clone() {
            let mut best = f32::INFINITY;
            for offs in &offsets {
                let (first, last) = (offs[0], offs[offs.len() - 1]);
                if r as i64 + first < lo || r as i64 + last >= hi {
                    continue;
                }
                let total: f32 = window
                    .iter()
                    .zip(offs)
                    .map(|(d, &o)| d[(r as i64 + o) as usize])
                    .sum();
                best = best.min(total / k_len);
            }
            out[r] = -best;
            if best.is_finite() {
                worst = worst.min(-best);
            }
        }
    }
    let fill = if worst.is_finite() { worst } else { 0.0 };
    for v in out.iter_mut() {
        if !v.is_finite() {
            *v = fill;
        }
    }
    Ok(())
}

/// Most difference values a [`SeqSlam`] may hold (`locations · sequence_length`, 1 GiB of
/// `f32`): a map size is a caller's number, and must not ask for more memory than that.
pub const MAX_HISTORY: usize = 1 << 28;

/// The online SeqSLAM matcher over one map (module docs): feed it each query frame's
/// differences in time order, it returns every reference's sequence score.
///
/// Holds the last `sequence_length` (enhanced) difference vectors: `sequence_length · N`
/// floats. A step costs `velocity_steps · sequence_length · N` additions and allocates nothing.
#[derive(Clone, Debug)]
pub struct SeqSlam {
    params: SeqSlamParams,
    routes: Vec<Range<usize>>,
    n: usize,
    /// Per velocity, the offset `round(v·k)` for `k = 0..ds`.
    offsets: Vec<Vec<usize>>,
    /// Ring of enhanced difference vectors; `newest` is the latest, `seen` how many are valid.
    history: Vec<f32>,
    newest: usize,
    seen: usize,
    total: Vec<f32>,
    scores: Vec<f32>,
}

impl SeqSlam {
    /// A matcher over a map of `n` locations in one route.
    pub fn new(params: &SeqSlamParams, n: usize) -> Result<SeqSlam> {
        let end = u32::try_from(n).map_err(|_| Error::BadRoutes {
            problem: format!("{n} locations; at most {} are supported", u32::MAX),
        })?;
        SeqSlam::with_routes(params, std::slice::from_ref(&(0..end)), n)
    }

    /// A matcher over `n` locations split into `routes` (consecutive, non-empty id ranges from
    /// 0 covering `0..n`); no trajectory crosses from one route to another.
    pub fn with_routes(params: &SeqSlamParams, routes: &[Range<u32>], n: usize) -> Result<SeqSlam> {
        params.validate()?;
        let ds = params.sequence_length as usize;
        if n.saturating_mul(ds) > MAX_HISTORY {
            return Err(Error::BadRoutes {
                problem: format!(
                    "{n} locations × sequence_length {ds} is more than the {MAX_HISTORY} differences a matcher may hold"
                ),
            });
        }
        let routes = check_routes(routes, n)?;
        let offsets = params
            .velocities()
            .iter()
            .map(|v| (0..ds).map(|k| (v * k as f64).round() as usize).collect())
            .collect();
        Ok(SeqSlam {
            params: params.clone(),
            routes,
            n,
            offsets,
            history: vec![0.0; ds * n],
            newest: 0,
            seen: 0,
            total: vec![0.0; n],
            scores: vec![0.0; n],
        })
    }

    /// Forgets every query frame seen (a new query traversal).
    pub fn reset(&mut self) {
        self.seen = 0;
        self.newest = 0;
    }

    /// The parameters.
    pub fn params(&self) -> &SeqSlamParams {
        &self.params
    }

    /// Query frames the current scores are made of: `min(steps, sequence_length)`.
    pub fn window(&self) -> usize {
        self.seen
    }

    /// Takes the next query frame's differences to every reference (lower = more similar)
    /// and returns every reference's sequence score (higher = better): minus the lowest mean
    /// enhanced difference along a trajectory ending there.
    ///
    /// Fails if `differences` does not have one finite value per location.
    pub fn step(&mut self, differences: &[f32]) -> Result<&[f32]> {
        if differences.len() != self.n {
            return Err(mismatch(
                "differences",
                format!("{} values (one per location)", self.n),
                format!("{} values", differences.len()),
            ));
        }
        if let Some((index, v)) = differences.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(Error::NotFinite {
                what: "difference",
                index,
                value: f64::from(*v),
            });
        }
        let ds = self.params.sequence_length as usize;
        let n = self.n;
        self.newest = if self.seen == 0 {
            0
        } else {
            (self.newest + 1) % ds
        };
        self.seen = (self.seen + 1).min(ds);
        let slot = &mut self.history[self.newest * n..(self.newest + 1) * n];
        if self.params.contrast_window > 0 {
            enhance(
                differences,
                self.params.contrast_window as usize,
                &self.routes,
                slot,
            );
        } else {
            slot.copy_from_slice(differences);
        }
        let frames = self.seen;
        self.scores.fill(f32::NEG_INFINITY);
        for offsets in &self.offsets {
            self.total.fill(0.0);
            for (k, &off) in offsets.iter().take(frames).enumerate() {
                let row = (self.newest + ds - k) % ds;
                let d = &self.history[row * n..(row + 1) * n];
                for route in &self.routes {
                    let (a, e) = (route.start, route.end);
                    // r − off, clamped to the route's first location.
                    let clamped = (a + off).min(e);
                    let first = d[a];
                    for t in &mut self.total[a..clamped] {
                        *t += first;
                    }
                    for (t, &v) in self.total[clamped..e]
                        .iter_mut()
                        .zip(&d[a..e - (clamped - a)])
                    {
                        *t += v;
                    }
                }
            }
            let inv = 1.0 / frames as f32;
            for (s, &t) in self.scores.iter_mut().zip(&self.total) {
                *s = s.max(-t * inv);
            }
        }
        Ok(&self.scores)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patches_are_normalised_to_zero_mean_unit_variance() {
        // One 2 × 2 patch [0, 2; 4, 6]: mean 3, population sd √5.
        let mut v = vec![0.0, 2.0, 4.0, 6.0];
        normalise_patches(&mut v, 2, 2);
        let s = 5.0f32.sqrt();
        let want = [-3.0 / s, -1.0 / s, 1.0 / s, 3.0 / s];
        for (a, b) in v.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{v:?}");
        }
        // Two 2 × 2 patches side by side in a 4 × 2 image: one ramp, one flat.
        let mut v = vec![1.0, 3.0, 5.0, 5.0, 1.0, 3.0, 5.0, 5.0];
        normalise_patches(&mut v, 4, 2);
        assert_eq!(&v[2..4], &[0.0, 0.0]);
        assert_eq!(&v[6..8], &[0.0, 0.0]);
        assert_eq!(v[0], -1.0);
        assert_eq!(v[1], 1.0);
    }

    #[test]
    fn a_thumbnail_ignores_brightness_and_contrast_per_patch() {
        let pixels: Vec<u8> = (0..64u32 * 32).map(|i| ((i * 37) % 97) as u8).collect();
        let a = GrayImage {
            width: 64,
            height: 32,
            pixels: pixels.clone(),
        };
        let b = GrayImage {
            width: 64,
            height: 32,
            pixels: pixels.iter().map(|&p| 2 * p + 20).collect(),
        };
        let p = ThumbnailParams::default();
        let (ta, tb) = (
            Thumbnail::new(&a, &p).unwrap(),
            Thumbnail::new(&b, &p).unwrap(),
        );
        assert!(ta.sad(&tb).unwrap() < 1e-5);
        let c = GrayImage {
            width: 64,
            height: 32,
            pixels: pixels.iter().rev().copied().collect(),
        };
        assert!(ta.sad(&Thumbnail::new(&c, &p).unwrap()).unwrap() > 0.5);
    }

    #[test]
    fn contrast_enhancement_standardises_over_the_window() {
        let d = [1.0f32, 2.0, 3.0, 4.0, 5.0];
        let mut out = [0.0f32; 5];
        enhance_contrast(&d, 2, std::slice::from_ref(&(0..5)), &mut out).unwrap();
        // r = 0: window {1, 2}, mean 1.5, sd 0.5 → −1; r = 2: {2, 3, 4} → 0.
        assert!(
            (out[0] + 1.0).abs() < 1e-6 && out[2].abs() < 1e-6,
            "{out:?}"
        );
        // Two routes: windows stop at the route's end.
        enhance_contrast(&d, 2, &[0..2, 2..5], &mut out).unwrap();
        assert!(
            (out[1] - 1.0).abs() < 1e-6 && (out[2] + 1.0).abs() < 1e-6,
            "{out:?}"
        );
        assert!(enhance_contrast(&d, 2, std::slice::from_ref(&(0..4)), &mut out).is_err());
    }

    #[test]
    fn seqslam_follows_a_diagonal_online() {
        // Differences low on the diagonal: query t matches reference 2t % … here t + 3.
        let n = 30;
        let p = SeqSlamParams {
            contrast_window: 0,
            ..SeqSlamParams::default()
        };
        let mut s = SeqSlam::new(&p, n).unwrap();
        for t in 0..15 {
            let d: Vec<f32> = (0..n)
                .map(|r| {
                    if r == t + 3 {
                        0.0
                    } else {
                        1.0 + ((r * 7 + t) % 5) as f32 * 0.1
                    }
                })
                .collect();
            let scores = s.step(&d).unwrap().to_vec();
            let best = (0..n)
                .max_by(|&a, &b| scores[a].total_cmp(&scores[b]))
                .unwrap();
            assert_eq!(best, t + 3, "t = {t}: {scores:?}");
            assert_eq!(s.window(), (t + 1).min(10));
            // The line of velocity 1 through the diagonal scores exactly 0.
            assert_eq!(scores[t + 3], 0.0);
        }
        assert!(s.step(&[0.0; 3]).is_err());
        assert!(s.step(&vec![f32::NAN; n]).is_err());
        s.reset();
        assert_eq!(s.window(), 0);
    }

    #[test]
    fn seqslam_lines_are_clamped_to_their_route() {
        let p = SeqSlamParams {
            sequence_length: 3,
            min_velocity: 1.0,
            max_velocity: 1.0,
            velocity_steps: 1,
            contrast_window: 0,
            centred: false,
        };
        let mut s = SeqSlam::with_routes(&p, &[0..2, 2..4], 4).unwrap();
        s.step(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        s.step(&[10.0, 20.0, 30.0, 40.0]).unwrap();
        let out = s.step(&[100.0, 200.0, 300.0, 400.0]).unwrap();
        // Reference 1: 200 + 10 (k = 1 at 0) + 1 (k = 2 clamped to 0) = 211, mean −70.33.
        // Reference 2 starts route 1: 300 + 30 + 3.
        assert!((out[1] + 211.0 / 3.0).abs() < 1e-4, "{out:?}");
        assert!((out[2] + 333.0 / 3.0).abs() < 1e-4, "{out:?}");
        assert!((out[3] + 433.0 / 3.0).abs() < 1e-4, "{out:?}");
        assert!((out[0] + 111.0 / 3.0).abs() < 1e-4, "{out:?}");
    }

    /// OpenSeqSLAM2's search by hand: a 3-frame window centred on frame 1, velocity 1 (offsets
    /// −1, 0, +1): reference r scores −mean(w0[r − 1], w1[r], w2[r + 1]); references whose
    /// trajectory leaves the route (0 and 3 here) score the worst reachable one.
    #[test]
    fn centred_trajectories_by_hand() {
        let p = SeqSlamParams {
            sequence_length: 2,
            min_velocity: 1.0,
            max_velocity: 1.0,
            velocity_steps: 1,
            contrast_window: 0,
            centred: true,
        };
        let w0 = [1.0f32, 2.0, 3.0, 4.0];
        let w1 = [10.0f32, 20.0, 30.0, 40.0];
        let w2 = [100.0f32, 200.0, 300.0, 400.0];
        let mut out = [0.0f32; 4];
        let one = [0..4u32, 4..4][..1].to_vec();
        centred_scores(&[&w0, &w1, &w2], 1, &p, &one, &mut out).unwrap();
        assert!(
            (out[1] + (1.0 + 20.0 + 300.0) / 3.0).abs() < 1e-4,
            "{out:?}"
        );
        assert!(
            (out[2] + (2.0 + 30.0 + 400.0) / 3.0).abs() < 1e-4,
            "{out:?}"
        );
        assert_eq!(out[0], out[2].min(out[1]));
        assert_eq!(out[3], out[0]);
        // At a traversal's start the window begins at the centre: offsets 0, +1.
        centred_scores(&[&w1, &w2], 0, &p, &one, &mut out).unwrap();
        assert!((out[0] + (10.0 + 200.0) / 2.0).abs() < 1e-4, "{out:?}");
        // Two routes: no trajectory crosses from one to the other.
        centred_scores(&[&w0, &w1, &w2], 1, &p, &[0..2, 2..4], &mut out).unwrap();
        assert!(out.iter().all(|v| v.is_finite()));
        assert!(centred_scores(&[&w0, &w1], 2, &p, &one, &mut out).is_err());
        assert!(centred_scores(&[&w0, &[1.0]], 0, &p, &one, &mut out).is_err());
    }

    #[test]
    fn params_are_validated_and_round_trip() {
        for p in [
            ThumbnailParams {
                patch_px: 0,
                ..ThumbnailParams::default()
            },
            ThumbnailParams {
                width_px: 60,
                ..ThumbnailParams::default()
            },
        ] {
            assert!(p.validate().is_err());
        }
        let bad = [
            SeqSlamParams {
                sequence_length: 0,
                ..SeqSlamParams::default()
            },
            SeqSlamParams {
                max_velocity: 0.5,
                ..SeqSlamParams::default()
            },
            SeqSlamParams {
                velocity_steps: 1,
                ..SeqSlamParams::default()
            },
            SeqSlamParams {
                min_velocity: f64::NAN,
                ..SeqSlamParams::default()
            },
        ];
        for p in bad {
            assert!(p.validate().is_err(), "{p:?}");
        }
        // OpenSeqSLAM2's for d_s = 10: whole moves of 8 to 12 references over the sequence.
        let v = SeqSlamParams::default().velocities();
        assert_eq!(v.len(), 5);
        assert_eq!((v[0], v[4]), (0.8, 1.2));
        assert!((v[1] - 0.9).abs() < 1e-12);
        let json = serde_json::to_string(&SeqSlamParams::default()).unwrap();
        let back: SeqSlamParams = serde_json::from_str(&json).unwrap();
        assert_eq!(back, SeqSlamParams::default());
        assert!(serde_json::from_str::<SeqSlamParams>(r#"{"ds": 3}"#).is_err());
        let t: ThumbnailParams = serde_json::from_str(r#"{"patch_px": 4}"#).unwrap();
        assert_eq!((t.width_px, t.patch_px), (64, 4));
    }
}
