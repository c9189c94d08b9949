//! The regional channel: a frame as a set of its most informative regions, two frames compared
//! by their best region correspondences, as CoHOG does (Zaffar, Ehsan, Milford & McDonald-Maier
//! 2020, "CoHOG: A light-weight, compute-efficient and training-free visual place recognition
//! technique for changing environments").
//!
//! **Describing a frame.** The grey frame is resized to `width_px` × `height_px` (area average
//! when shrinking, bilinear when enlarging: [`crate::preprocess`]). Gradients are central
//! differences (0 on the border rows and columns, as OpenCV's Sobel with `ksize = 1` and its
//! reflected border); each pixel votes its gradient magnitude into `bins` orientation bins of its
//! `cell_px` × `cell_px` cell, signed (0–360°) or not, split linearly between the two nearest
//! bins. A *region* is a block of 2 × 2 cells at a stride of one cell, its four histograms
//! concatenated and L2-normalised: the HOG block of Dalal & Triggs (2005). Each region also gets
//! its *informativeness*: the mean, over its pixels, of the local Shannon entropy of the grey
//! levels in a disc of radius `entropy_radius_px` (bits, divided by 8 so that 1 is the most a
//! byte can carry), as CoHOG's entropy map.
//!
//! **Comparing two frames.** The query keeps its regions of informativeness at least
//! `entropy_threshold` (and at least `min_regions`, the most informative first, so that a dark
//! or blank frame still has some); each kept region is matched to its best counterpart among
//! *all* regions of the reference, anywhere in the image (the dot product of unit vectors), and
//! the similarity is the mean of the best matches. Unlike the whole-image shift-HOG
//! ([`crate::shift_hog`]), where every block moves by one shift, each region finds its match on
//! its own: the channel survives objects that move between traversals, clutter and large
//! viewpoint changes, and is complementary to shift-HOG where the two are fused.
//!
//! **Cost.** With the defaults (256 × 256, 16-pixel cells: 225 regions of 32 values) describing
//! is O(pixels · disc), about 1.5 ms; comparing is one matrix product per query and batch of
//! references (`ndarray`'s GEMM), about 1.6 M multiply–adds per pair. The descriptor is
//! 225 × 33 floats.

use larc_schemas::pixels::GrayImage;
use ndarray::{Array2, ArrayView2, s};
use serde::{Deserialize, Serialize};

use crate::preprocess::Resizer;
use crate::{Error, Result, invalid, mismatch};

/// Parameters of the regional channel (defaults: CoHOG's, at half its 512 × 512 resolution).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RegionalParams {
    /// The frame is resized to this many pixels across (a multiple of `cell_px`).
    pub width_px: u32,
    /// And this many down (a multiple of `cell_px`).
    pub height_px: u32,
    /// Side of a HOG cell; a region is 2 × 2 cells.
    pub cell_px: u32,
    /// Orientation bins per cell.
    pub bins: u32,
    /// Orientations over 360° (a dark-to-light edge differs from a light-to-dark one) or 180°.
    pub signed: bool,
    /// Radius of the disc the local entropy is measured in.
    pub entropy_radius_px: u32,
    /// Query regions kept: informativeness (local entropy / 8 bits) at least this.
    pub entropy_threshold: f32,
    /// At least this many query regions are kept, the most informative first.
    pub min_regions: u32,
}

impl Default for RegionalParams {
    fn default() -> Self {
        RegionalParams {
            width_px: 256,
            height_px: 256,
            cell_px: 16,
            bins: 8,
            signed: true,
            entropy_radius_px: 5,
            entropy_threshold: 0.5,
            min_regions: 4,
        }
    }
}

impl RegionalParams {
    /// Rejects sizes no regions can be made with, and thresholds outside [0, 1].
    pub fn validate(&self) -> Result<()> {
        if !(2..=128).contains(&self.cell_px) {
            return Err(invalid("cell_px", self.cell_px, "must be 2 to 128 pixels"));
        }
        for (param, side) in [("width_px", self.width_px), ("height_px", self.height_px)] {
            if !side.is_multiple_of(self.cell_px) || side < 2 * self.cell_px || side > 2048 {
                return Err(invalid(
                    param,
                    side,
                    format!(
                        "must be a multiple of cell_px = {} from 2 cells to 2048 pixels",
                        self.cell_px
                    ),
                ));
            }
        }
        if !(2..=36).contains(&self.bins) {
            return Err(invalid("bins", self.bins, "must be 2 to 36"));
        }
        if !(1..=32).contains(&self.entropy_radius_px) {
            return Err(invalid(
                "entropy_radius_px",
                self.entropy_radius_px,
                "must be 1 to 32 pixels",
            ));
        }
        if !(0.0..=1.0).contains(&self.entropy_threshold) {
            return Err(invalid(
                "entropy_threshold",
                self.entropy_threshold,
                "must be from 0 to 1 (a fraction of 8 bits)",
            ));
        }
        if self.min_regions == 0 {
            return Err(invalid(
                "min_regions",
                0,
                "at least one region must be kept",
            ));
        }
        Ok(())
    }

    /// Cells across and down.
    fn cells(&self) -> (usize, usize) {
        (
            (self.width_px / self.cell_px) as usize,
            (self.height_px / self.cell_px) as usize,
        )
    }

    /// Regions across and down (2 × 2-cell blocks at a stride of one cell).
    pub fn grid(&self) -> (usize, usize) {
        let (cx, cy) = self.cells();
        (cx - 1, cy - 1)
    }

    /// Regions of a frame.
    pub fn regions(&self) -> usize {
        let (rx, ry) = self.grid();
        rx * ry
    }

    /// Values of one region.
    pub fn region_len(&self) -> usize {
        4 * self.bins as usize
    }

    /// Values of a stored descriptor: every region's values, then every region's
    /// informativeness.
    pub fn descriptor_len(&self) -> usize {
        self.regions() * (self.region_len() + 1)
    }
}

/// A frame's regions: `regions × region_len` unit vectors (a region with no gradient is all
/// zeros) and each region's informativeness.
#[derive(Clone, Debug, PartialEq)]
pub struct RegionalDescriptor {
    regions: Array2<f32>,
    entropy: Vec<f32>,
}

impl RegionalDescriptor {
    /// From a stored descriptor ([`RegionalDescriptor::to_values`]) of `params`.
    pub fn from_values(params: &RegionalParams, mut values: Vec<f32>) -> Result<Self> {
        if values.len() != params.descriptor_len() {
            return Err(mismatch(
                "regional descriptor length",
                params.descriptor_len(),
                values.len(),
            ));
        }
        if let Some((index, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(Error::NotFinite {
                what: "regional descriptor value",
                index,
                value: f64::from(*v),
            });
        }
        let entropy = values.split_off(params.regions() * params.region_len());
        RegionalDescriptor::new(params, values, entropy)
    }

    fn new(params: &RegionalParams, values: Vec<f32>, entropy: Vec<f32>) -> Result<Self> {
        let found = values.len();
        let regions = Array2::from_shape_vec((params.regions(), params.region_len()), values)
            .map_err(|_| {
                mismatch(
                    "regional values",
                    params.regions() * params.region_len(),
                    found,
                )
            })?;
        Ok(RegionalDescriptor { regions, entropy })
    }

    /// The stored form: every region's values, then every region's informativeness.
    pub fn to_values(&self) -> Vec<f32> {
        let mut v = Vec::with_capacity(self.regions.len() + self.entropy.len());
        v.extend(self.regions.iter().copied());
        v.extend_from_slice(&self.entropy);
        v
    }

    /// The regions, one row each.
    pub fn regions(&self) -> ArrayView2<'_, f32> {
        self.regions.view()
    }

    /// Each region's informativeness (local entropy / 8 bits).
    pub fn entropy(&self) -> &[f32] {
        &self.entropy
    }

    /// The query form: the regions kept for matching (module docs), in region order.
    pub fn query(&self, params: &RegionalParams) -> RegionalQuery {
        let mut kept: Vec<usize> = (0..self.entropy.len())
            .filter(|&i| self.entropy[i] >= params.entropy_threshold)
            .collect();
        let least = (params.min_regions as usize).min(self.entropy.len());
        if kept.len() < least {
            let mut order: Vec<usize> = (0..self.entropy.len()).collect();
            order.sort_by(|&a, &b| self.entropy[b].total_cmp(&self.entropy[a]).then(a.cmp(&b)));
            kept = order[..least].to_vec();
            kept.sort_unstable();
        }
        let mut q = Array2::zeros((kept.len(), self.regions.ncols()));
        let all = self.regions();
        for (row, &i) in kept.iter().enumerate() {
            q.row_mut(row).assign(&all.row(i));
        }
        RegionalQuery { regions: q }
    }
}

/// A query frame's kept regions, ready to be matched.
#[derive(Clone, Debug)]
pub struct RegionalQuery {
    regions: Array2<f32>,
}

impl RegionalQuery {
    /// Regions kept.
    pub fn len(&self) -> usize {
        self.regions.nrows()
    }

    /// Whether no region was kept (only for a descriptor with no regions).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The similarity to every reference, into `out` (module docs): the mean over the kept
    /// regions of their best dot product with any region of the reference. References are
    /// matched a batch at a time, one matrix product per batch.
    pub fn similarities(&self, refs: &[RegionalDescriptor], out: &mut [f32]) -> Result<()> {
        if out.len() != refs.len() {
            return Err(mismatch("similarity output", refs.len(), out.len()));
        }
        self.similarities_in(&refs.iter().collect::<Vec<_>>(), out)
    }

    /// The similarity to the references `ids` of `refs` (a shortlist), into `out` (one per id).
    pub fn similarities_of(
        &self,
        refs: &[RegionalDescriptor],
        ids: &[u32],
        out: &mut [f32],
    ) -> Result<()> {
        if out.len() != ids.len() {
            return Err(mismatch("similarity output", ids.len(), out.len()));
        }
        let chosen = ids
            .iter()
            .map(|&id| {
                refs.get(id as usize)
                    .ok_or_else(|| mismatch("reference", format!("one of {}", refs.len()), id))
            })
            .collect::<Result<Vec<_>>>()?;
        self.similarities_in(&chosen, out)
    }

    fn similarities_in(&self, refs: &[&RegionalDescriptor], out: &mut [f32]) -> Result<()> {
        let Some(first) = refs.first() else {
            return Ok(());
        };
        let (per, dim) = first.regions.dim();
        if dim != self.regions.ncols() {
            return Err(mismatch("region length", self.regions.ncols(), dim));
        }
        const BATCH: usize = 16;
        let mut stacked = Array2::<f32>::zeros((BATCH * per, dim));
        for (batch, out) in refs.chunks(BATCH).zip(out.chunks_mut(BATCH)) {
            for (k, r) in batch.iter().enumerate() {
                if r.regions.dim() != (per, dim) {
                    return Err(mismatch(
                        "reference regions",
                        format!("{per} × {dim}"),
                        format!("{:?}", r.regions.dim()),
                    ));
                }
                stacked
                    .slice_mut(s![k * per..(k + 1) * per, ..])
                    .assign(&r.regions());
            }
            let used = stacked.slice(s![..batch.len() * per, ..]);
            let products = self.regions.dot(&used.t());
            for (k, o) in out.iter_mut().enumerate() {
                let block = products.slice(s![.., k * per..(k + 1) * per]);
                let total: f32 = block
                    .rows()
                    .into_iter()
                    .map(|row| row.iter().copied().fold(f32::NEG_INFINITY, f32::max))
                    .sum();
                *o = if self.is_empty() {
                    0.0
                } else {
                    total / self.len() as f32
                };
            }
        }
        Ok(())
    }
}

/// Describes frames for the regional channel; holds the tables and scratch of one thread.
pub struct RegionalDescriber {
    params: RegionalParams,
    resizer: Resizer,
    small: Vec<u8>,
    /// `c · log2 c` for the counts a disc can hold.
    clogc: Vec<f64>,
    /// The disc's half-width at each row offset −r..=r.
    disc: Vec<usize>,
}

impl RegionalDescriber {
    /// A describer for `params`; fails if they do not [`validate`](RegionalParams::validate).
    pub fn new(params: &RegionalParams) -> Result<RegionalDescriber> {
        params.validate()?;
        let r = params.entropy_radius_px as i64;
        let disc: Vec<usize> = (-r..=r)
            .map(|dy| {
                // skimage's disk: the pixels with dx² + dy² ≤ r².
                let mut half = 0;
                while (half + 1) * (half + 1) + dy * dy <= r * r {
                    half += 1;
                }
                half as usize
            })
            .collect();
        let most: usize = disc.iter().map(|h| 2 * h + 1).sum();
        let clogc = (0..=most)
            .map(|c| {
                if c == 0 {
                    0.0
                } else {
                    c as f64 * (c as f64).log2()
                }
            })
            .collect();
        Ok(RegionalDescriber {
            params: params.clone(),
            resizer: Resizer::new(),
            small: Vec::new(),
            clogc,
            disc,
        })
    }

    /// The regional descriptor of one grey frame of any size (module docs).
    ///
    /// Fails on an image whose buffer does not match its size or that has no pixels.
    pub fn describe(&mut self, image: &GrayImage) -> Result<RegionalDescriptor> {
        let p = &self.params;
        let (w, h) = (p.width_px as usize, p.height_px as usize);
        self.resizer.resize(image, w, h, &mut self.small)?;
        let cells = self.cell_histograms();
        let values = self.regions_of(&cells);
        let entropy = self.region_entropy();
        RegionalDescriptor::new(p, values, entropy)
    }

    /// Magnitude-weighted orientation histograms of every cell of the resized frame.
    fn cell_histograms(&self) -> Vec<f32> {
        let p = &self.params;
        let (w, h) = (p.width_px as usize, p.height_px as usize);
        let (cx, _) = p.cells();
        let (cell, bins) = (p.cell_px as usize, p.bins as usize);
        let period = if p.signed {
            std::f32::consts::TAU
        } else {
            std::f32::consts::PI
        };
        let per_radian = bins as f32 / period;
        let g = &self.small;
        let at = |x: usize, y: usize| f32::from(g[y * w + x]);
        let mut cells = vec![0.0f32; p.cells().0 * p.cells().1 * bins];
        for y in 0..h {
            for x in 0..w {
                let gx = if x == 0 || x + 1 == w {
                    0.0
                } else {
                    at(x + 1, y) - at(x - 1, y)
                };
                let gy = if y == 0 || y + 1 == h {
                    0.0
                } else {
                    at(x, y + 1) - at(x, y - 1)
                };
                let m = (gx * gx + gy * gy).sqrt();
                if m == 0.0 {
                    continue;
                }
                let mut theta = gy.atan2(gx);
                if theta < 0.0 {
                    theta += std::f32::consts::TAU;
                }
                let a = (theta % period) * per_radian;
                let floor = a.floor();
                let f = a - floor;
                let b0 = (floor as i64).rem_euclid(bins as i64) as usize;
                let b1 = if b0 + 1 == bins { 0 } else { b0 + 1 };
                let c = ((y / cell) * cx + x / cell) * bins;
                cells[c + b0] += m * (1.0 - f);
                cells[c + b1] += m * f;
            }
        }
        cells
    }

    /// Every region's four cell histograms, concatenated and L2-normalised.
    fn regions_of(&self, cells: &[f32]) -> Vec<f32> {
        let p = &self.params;
        let (cx, _) = p.cells();
        let (rx, ry) = p.grid();
        let bins = p.bins as usize;
        let mut out = Vec::with_capacity(p.regions() * p.region_len());
        for y in 0..ry {
            for x in 0..rx {
                let start = out.len();
                for (dy, dx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                    let c = ((y + dy) * cx + x + dx) * bins;
                    out.extend_from_slice(&cells[c..c + bins]);
                }
                let block = &mut out[start..];
                let norm = block.iter().map(|v| v * v).sum::<f32>().sqrt();
                let inv = 1.0 / norm.max(1e-6);
                for v in block.iter_mut() {
                    *v *= inv;
                }
            }
        }
        out
    }

    /// Each region's mean local entropy (bits / 8) of the resized frame's grey levels.
    fn region_entropy(&self) -> Vec<f32> {
        let p = &self.params;
        let (w, h) = (p.width_px as usize, p.height_px as usize);
        let local = self.local_entropy(w, h);
        // Integral image of the entropy map, for the mean over each region's pixels.
        let mut sat = vec![0.0f64; (w + 1) * (h + 1)];
        for y in 0..h {
            let mut row = 0.0;
            for x in 0..w {
                row += local[y * w + x];
                sat[(y + 1) * (w + 1) + x + 1] = sat[y * (w + 1) + x + 1] + row;
            }
        }
        let cell = p.cell_px as usize;
        let (rx, ry) = p.grid();
        let area = (4 * cell * cell) as f64;
        let mut out = Vec::with_capacity(rx * ry);
        for y in 0..ry {
            for x in 0..rx {
                let (x0, y0, x1, y1) =
                    (x * cell, y * cell, x * cell + 2 * cell, y * cell + 2 * cell);
                let total =
                    sat[y1 * (w + 1) + x1] - sat[y0 * (w + 1) + x1] - sat[y1 * (w + 1) + x0]
                        + sat[y0 * (w + 1) + x0];
                out.push((total / area / 8.0) as f32);
            }
        }
        out
    }

    /// The Shannon entropy (bits) of the grey levels in the disc around every pixel, the disc
    /// cut by the border (as skimage's `rank.entropy`): a histogram slid along each row, with
    /// Σ c·log₂ c kept as counts change, so each pixel costs the disc's two edges.
    fn local_entropy(&self, w: usize, h: usize) -> Vec<f64> {
        let g = &self.small;
        let r = self.disc.len() / 2;
        let mut out = vec![0.0f64; w * h];
        let mut hist = [0usize; 256];
        for y in 0..h {
            hist.fill(0);
            let mut count = 0usize;
            let mut s = 0.0f64;
            let change =
                |hist: &mut [usize; 256], v: u8, add: bool, count: &mut usize, s: &mut f64| {
                    let c = &mut hist[usize::from(v)];
                    *s -= self.clogc[*c];
                    if add {
                        *c += 1;
                        *count += 1;
                    } else {
                        *c -= 1;
                        *count -= 1;
                    }
                    *s += self.clogc[*c];
                };
            // The disc at x = 0.
            for (k, &half) in self.disc.iter().enumerate() {
                let Some(yy) = (y + k).checked_sub(r).filter(|&yy| yy < h) else {
                    continue;
                };
                for xx in 0..=half.min(w - 1) {
                    change(&mut hist, g[yy * w + xx], true, &mut count, &mut s);
                }
            }
            for x in 0..w {
                if x > 0 {
                    for (k, &half) in self.disc.iter().enumerate() {
                        let Some(yy) = (y + k).checked_sub(r).filter(|&yy| yy < h) else {
                            continue;
                        };
                        if let Some(old) = (x - 1).checked_sub(half) {
                            change(&mut hist, g[yy * w + old], false, &mut count, &mut s);
                        }
                        if x + half < w {
                            change(&mut hist, g[yy * w + x + half], true, &mut count, &mut s);
                        }
                    }
                }
                let n = count as f64;
                out[y * w + x] = if count == 0 {
                    0.0
                } else {
                    (n.log2() - s / n).max(0.0)
                };
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(w: u32, h: u32, f: impl Fn(u32, u32) -> u8) -> GrayImage {
        GrayImage {
            width: w,
            height: h,
            pixels: (0..h)
                .flat_map(|y| (0..w).map(move |x| (x, y)))
                .map(|(x, y)| f(x, y))
                .collect(),
        }
    }

    #[test]
    fn local_entropy_by_hand() {
        // Radius 1: the disc is the pixel and its 4 neighbours. A checkerboard of 0/255 gives,
        // inside, 5 pixels of which 1 and 4 or 4 and 1 differ: H = log2 5 − (4 log2 4)/5.
        let params = RegionalParams {
            width_px: 8,
            height_px: 8,
            cell_px: 2,
            entropy_radius_px: 1,
            ..RegionalParams::default()
        };
        let mut d = RegionalDescriber::new(&params).unwrap();
        d.small = image(8, 8, |x, y| if (x + y) % 2 == 0 { 0 } else { 255 }).pixels;
        let e = d.local_entropy(8, 8);
        let want = 5f64.log2() - 4.0 * 4f64.log2() / 5.0;
        assert!((e[3 * 8 + 3] - want).abs() < 1e-12, "{}", e[27]);
        // A corner's disc holds 3 pixels: 2 of one colour, 1 of the other.
        let corner = 3f64.log2() - 2.0 * 2f64.log2() / 3.0;
        assert!((e[0] - corner).abs() < 1e-12);
        // A flat image carries nothing.
        d.small = vec![7; 64];
        assert!(d.local_entropy(8, 8).iter().all(|&v| v.abs() < 1e-12));
    }

    #[test]
    fn a_frame_matches_itself_best_and_regions_are_unit_vectors() {
        let params = RegionalParams::default();
        let mut d = RegionalDescriber::new(&params).unwrap();
        let a = d
            .describe(&image(320, 240, |x, y| {
                ((x * 7 + y * 13) % 251) as u8 ^ ((x / 9 + y / 5) as u8)
            }))
            .unwrap();
        let b = d
            .describe(&image(320, 240, |x, y| {
                (((x / 20) + (y / 20)) % 2 * 200) as u8
            }))
            .unwrap();
        for row in a.regions().rows() {
            let n: f32 = row.iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 1e-4 || n == 0.0, "{n}");
        }
        let q = a.query(&params);
        assert!(!q.is_empty());
        let mut out = [0.0; 2];
        q.similarities(&[a.clone(), b.clone()], &mut out).unwrap();
        assert!((out[0] - 1.0).abs() < 1e-4, "{out:?}");
        assert!(out[1] < out[0]);
        // The stored form round-trips.
        let back = RegionalDescriptor::from_values(&params, a.to_values()).unwrap();
        assert_eq!(back, a);
        assert!(RegionalDescriptor::from_values(&params, vec![0.0; 3]).is_err());
    }

    #[test]
    fn a_blank_frame_keeps_its_least_regions() {
        let params = RegionalParams::default();
        let mut d = RegionalDescriber::new(&params).unwrap();
        let blank = d.describe(&image(64, 64, |_, _| 100)).unwrap();
        assert!(blank.entropy().iter().all(|&e| e.abs() < 1e-9));
        let q = blank.query(&params);
        assert_eq!(q.len(), params.min_regions as usize);
        let mut out = [1.0];
        q.similarities(std::slice::from_ref(&blank), &mut out)
            .unwrap();
        assert_eq!(out[0], 0.0);
    }

    #[test]
    fn parameters_out_of_range_are_refused() {
        for p in [
            RegionalParams {
                cell_px: 1,
                ..RegionalParams::default()
            },
            RegionalParams {
                width_px: 250,
                ..RegionalParams::default()
            },
            RegionalParams {
                entropy_threshold: 1.5,
                ..RegionalParams::default()
            },
            RegionalParams {
                min_regions: 0,
                ..RegionalParams::default()
            },
            RegionalParams {
                bins: 1,
                ..RegionalParams::default()
            },
        ] {
            assert!(p.validate().is_err(), "{p:?}");
        }
        RegionalParams::default().validate().unwrap();
    }
}
