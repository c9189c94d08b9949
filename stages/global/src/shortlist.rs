//! Shortlist, then re-rank: a query compared with a large map without comparing it with every
//! location exactly.
//!
//! The exact similarities of the whole-image channels cost microseconds a pair (shift-HOG's
//! correlation over 21 block shifts, the regional channel's best match of every region), so a
//! query against every location of a 100,000-location map takes a second. Instead each
//! descriptor has a **compact code** ([`hog_code`], [`regional_code`]: a few hundred floats, a
//! unit vector) and a query is compared with every location's code first, one dot product a
//! location ([`CompactCodes::best`]). The `candidates` locations whose codes rank best, and a
//! fixed `sample` of locations spread evenly over the map ([`sample_ids`]), are then compared
//! exactly. The normalisation of the channel's similarities into observations needs their
//! spread over the whole map (z-exp: `exp((s − s_max) / (σ τ))`); the sample's exact
//! similarities estimate it without bias ([`normalise_shortlist`]), where the candidates alone
//! would not (they are the best, and alike). Every other location is unscored: the fusion and
//! the filter give it the query's lowest kept score, as for a location `top_k` did not keep.
//!
//! A map of at most `candidates + sample` locations is compared exhaustively, so small maps
//! (the thesis' and the shared datasets') score exactly as without a shortlist.

use ndarray::{Array2, ArrayView1};
use serde::{Deserialize, Serialize};

use crate::normalise::{MIN_STD, Normalisation, NormaliseParams};
use crate::regional::RegionalDescriptor;
use crate::shift_hog::GlobalDescriptor;
use crate::{Error, Result};

/// How many locations a query is compared with exactly (`[global.shortlist]`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ShortlistParams {
    /// The locations ranked best by their compact codes, compared exactly; 0 compares every
    /// location exactly (exhaustive).
    pub candidates: u32,
    /// Locations spread evenly over the map, compared exactly too: their similarities estimate
    /// the spread the normalisation divides by.
    pub sample: u32,
}

impl Default for ShortlistParams {
    fn default() -> Self {
        ShortlistParams {
            candidates: DEFAULT_CANDIDATES,
            sample: DEFAULT_SAMPLE,
        }
    }
}

/// Candidates compared exactly by default: none, every location is compared (the codes do not
/// yet keep enough of the exhaustive best locations to be the default; see the Gardens Point
/// test `the_shortlist_keeps_the_exhaustive_best_location`).
pub const DEFAULT_CANDIDATES: u32 = 0;

/// Sample of the map compared exactly by default.
pub const DEFAULT_SAMPLE: u32 = 256;

/// Sample size below which the spread of a query's similarities is not estimated well.
pub const MIN_SAMPLE: u32 = 16;

impl ShortlistParams {
    /// Refuses a shortlist whose sample is too small to estimate the normalisation's spread.
    pub fn validate(&self) -> Result<()> {
        if self.candidates > 0 && self.sample < MIN_SAMPLE {
            return Err(Error::InvalidParams {
                param: "shortlist.sample",
                value: self.sample.to_string(),
                problem: format!(
                    "at least {MIN_SAMPLE} locations estimate the spread of a query's similarities (or candidates = 0: compare every location)"
                ),
            });
        }
        Ok(())
    }

    /// Whether a map of `locations` is shortlisted (else compared exhaustively).
    pub fn applies(&self, locations: usize) -> bool {
        self.candidates > 0 && locations > self.candidates as usize + self.sample as usize
    }
}

/// Columns of cells a shift-HOG code pools together: a quarter of the image's width each, wider
/// than the largest shift tried (±3 blocks), so that a view shifted sideways keeps most of its
/// code.
const HOG_CODE_COLUMNS: usize = 4;

/// The compact code of a shift-HOG descriptor: its cell histograms summed over each quarter of
/// the image's width (every cell row kept, 8 × 4 × 9 = 288 values by default), square-rooted
/// (histograms compare better by their square roots) and L2-normalised. All zeros for a frame
/// without gradients.
pub fn hog_code(d: &GlobalDescriptor) -> Vec<f32> {
    let l = d.layout();
    let (cx, bins) = (l.cells_x(), l.bins());
    let groups = HOG_CODE_COLUMNS.min(cx.max(1));
    let mut code = vec![0.0f32; l.cells_y() * groups * bins];
    for (i, &v) in d.cells().iter().enumerate() {
        let (cell, b) = (i / bins, i % bins);
        let (y, x) = (cell / cx, cell % cx);
        let g = x * groups / cx;
        code[(y * groups + g) * bins + b] += v;
    }
    for v in &mut code {
        *v = v.max(0.0).sqrt();
    }
    unit(code)
}

/// The compact code of a regional descriptor: the mean of its regions (unit vectors of
/// gradient histograms), L2-normalised.
pub fn regional_code(d: &RegionalDescriptor) -> Vec<f32> {
    let regions = d.regions();
    let mut code = vec![0.0f32; regions.ncols()];
    for row in regions.rows() {
        for (c, &v) in code.iter_mut().zip(row) {
            *c += v;
        }
    }
    unit(code)
}

fn unit(mut v: Vec<f32>) -> Vec<f32> {
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if norm > 0.0 {
        for x in &mut v {
            *x /= norm;
        }
    }
    v
}

/// Every location's compact code, one row each.
#[derive(Clone, Debug, PartialEq)]
pub struct CompactCodes {
    codes: Array2<f32>,
}

impl CompactCodes {
    /// The codes of a map, one per location, in location order; all of one length.
    pub fn new(codes: Vec<Vec<f32>>) -> Result<CompactCodes> {
        let dims = codes.first().map_or(0, Vec::len);
        let n = codes.len();
        let mut flat = Vec::with_capacity(n * dims);
        for (i, c) in codes.into_iter().enumerate() {
            if c.len() != dims {
                return Err(Error::Mismatch {
                    what: "compact code length",
                    expected: dims.to_string(),
                    found: format!("{} (location {i})", c.len()),
                });
            }
            flat.extend(c);
        }
        let codes = Array2::from_shape_vec((n, dims), flat).map_err(|_| Error::Mismatch {
            what: "compact codes",
            expected: format!("{n} × {dims}"),
            found: "another shape".to_owned(),
        })?;
        Ok(CompactCodes { codes })
    }

    /// Locations in the map.
    pub fn len(&self) -> usize {
        self.codes.nrows()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The `k` locations whose codes are most alike `query`'s (largest dot product, the lower
    /// location id first among equal ones), ascending by id.
    pub fn best(&self, query: &[f32], k: usize) -> Result<Vec<u32>> {
        if query.len() != self.codes.ncols() {
            return Err(Error::Mismatch {
                what: "query code length",
                expected: self.codes.ncols().to_string(),
                found: query.len().to_string(),
            });
        }
        let dots = self.codes.dot(&ArrayView1::from(query));
        let mut order: Vec<u32> = (0..self.len() as u32).collect();
        let k = k.min(order.len());
        if k == 0 {
            return Ok(Vec::new());
        }
        let better = |a: &u32, b: &u32| {
            dots[*b as usize]
                .total_cmp(&dots[*a as usize])
                .then(a.cmp(b))
        };
        order.select_nth_unstable_by(k - 1, better);
        let mut best = order[..k].to_vec();
        best.sort_unstable();
        Ok(best)
    }
}

/// `sample` location ids spread evenly over a map of `locations` (location `⌊i · n / s⌋` for
/// i < s), ascending; every location when the sample is not smaller than the map.
pub fn sample_ids(locations: usize, sample: usize) -> Vec<u32> {
    if sample >= locations {
        return (0..locations as u32).collect();
    }
    (0..sample)
        .map(|i| (i as u64 * locations as u64 / sample as u64) as u32)
        .collect()
}

/// The ids a query is compared with exactly: its candidates and the sample, ascending, each
/// once; and for each, whether it is in the sample.
pub fn compared_ids(candidates: &[u32], sample: &[u32]) -> Vec<(u32, bool)> {
    let mut ids: Vec<(u32, bool)> = candidates
        .iter()
        .map(|&c| (c, sample.binary_search(&c).is_ok()))
        .chain(sample.iter().map(|&s| (s, true)))
        .collect();
    ids.sort_unstable();
    ids.dedup_by_key(|(id, _)| *id);
    ids
}

/// The observations of the locations a query was compared with exactly, from their
/// similarities `sims` (in the order of `in_sample`, which says which are in the sample), for
/// a map of `locations`: as [`crate::normalise`] makes them for every location, with the spread
/// (z-exp) or the sum over the map (softmax) estimated from the sample.
pub fn normalise_shortlist(
    sims: &[f32],
    in_sample: &[bool],
    locations: usize,
    params: &NormaliseParams,
) -> Result<Vec<f64>> {
    params.validate()?;
    if sims.len() != in_sample.len() {
        return Err(Error::Mismatch {
            what: "shortlist similarities",
            expected: in_sample.len().to_string(),
            found: sims.len().to_string(),
        });
    }
    if let Some((index, &v)) = sims.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(Error::NotFinite {
            what: "similarity",
            index,
            value: f64::from(v),
        });
    }
    let sample: Vec<f64> = sims
        .iter()
        .zip(in_sample)
        .filter(|(_, s)| **s)
        .map(|(&v, _)| f64::from(v))
        .collect();
    let max = sims
        .iter()
        .fold(f64::NEG_INFINITY, |m, &s| m.max(f64::from(s)));
    let tau = params.temperature;
    let n = sample.len().max(1) as f64;
    Ok(match params.method {
        Normalisation::ZExp => {
            let mean = sample.iter().sum::<f64>() / n;
            let sd = (sample.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / n).sqrt();
            if sd < MIN_STD {
                vec![1.0; sims.len()]
            } else {
                sims.iter()
                    .map(|&s| ((f64::from(s) - max) / sd / tau).exp())
                    .collect()
            }
        }
        Normalisation::Softmax => {
            let out: Vec<f64> = sims
                .iter()
                .map(|&s| ((f64::from(s) - max) / tau).exp())
                .collect();
            // The locations not compared count as the sample's compared-only-for-the-sample
            // ones do on average.
            let unseen = locations.saturating_sub(sims.len()) as f64;
            let sample_mean = sample.iter().map(|s| ((s - max) / tau).exp()).sum::<f64>() / n;
            let sum = out.iter().sum::<f64>() + unseen * sample_mean;
            out.into_iter().map(|o| o / sum).collect()
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_best_codes_are_the_largest_dot_products_ties_to_the_lower_id() {
        let codes = CompactCodes::new(vec![
            vec![1.0, 0.0],
            vec![0.0, 1.0],
            vec![0.6, 0.8],
            vec![1.0, 0.0],
        ])
        .unwrap();
        assert_eq!(codes.best(&[1.0, 0.0], 2).unwrap(), vec![0, 3]);
        assert_eq!(codes.best(&[1.0, 0.0], 1).unwrap(), vec![0]);
        assert_eq!(codes.best(&[0.0, 1.0], 2).unwrap(), vec![1, 2]);
        assert_eq!(codes.best(&[0.0, 1.0], 9).unwrap().len(), 4);
        assert!(codes.best(&[1.0], 1).is_err());
        assert!(CompactCodes::new(vec![vec![1.0], vec![1.0, 2.0]]).is_err());
    }

    #[test]
    fn the_sample_spreads_over_the_map_and_joins_the_candidates_once() {
        assert_eq!(sample_ids(10, 4), vec![0, 2, 5, 7]);
        assert_eq!(sample_ids(3, 4), vec![0, 1, 2]);
        assert_eq!(
            compared_ids(&[2, 3, 9], &[0, 2, 5]),
            vec![(0, true), (2, true), (3, false), (5, true), (9, false)]
        );
    }

    /// With every location in the sample, the shortlist's observations are the exhaustive
    /// normalisation's, for both methods.
    #[test]
    fn a_full_sample_normalises_as_every_location_does() {
        let sims = [0.1f32, 0.5, 0.45, -0.2, 0.3];
        for method in [Normalisation::ZExp, Normalisation::Softmax] {
            let params = NormaliseParams {
                method,
                ..NormaliseParams::default()
            };
            let want = crate::normalised(&sims, &params).unwrap();
            let got = normalise_shortlist(&sims, &[true; 5], 5, &params).unwrap();
            for (a, b) in want.iter().zip(&got) {
                assert!((a - b).abs() < 1e-12, "{method:?}: {want:?} {got:?}");
            }
        }
        let err = normalise_shortlist(&[f32::NAN], &[true], 1, &NormaliseParams::default());
        assert!(err.is_err());
    }

    #[test]
    fn shortlisting_starts_above_the_candidates_and_the_sample() {
        let p = ShortlistParams {
            candidates: 500,
            sample: 256,
        };
        assert!(!p.applies(756) && p.applies(757));
        assert!(
            !ShortlistParams::default().applies(1_000_000),
            "off by default"
        );
        assert!(p.validate().is_ok());
        let small = ShortlistParams { sample: 3, ..p };
        assert!(
            small
                .validate()
                .unwrap_err()
                .to_string()
                .contains("at least 16")
        );
    }
}
