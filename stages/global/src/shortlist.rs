//! Shortlist, then re-rank: a query compared with a large map without comparing it with every
//! location exactly.
//!
//! The exact similarities of the whole-image channels cost microseconds a pair (shift-HOG's
//! correlation over 21 block shifts, the regional channel's best match of every region), so a
//! query against every location of a 100,000-location map takes a second. Instead each
//! descriptor has a **compact code** ([`hog_code`], [`RegionVocabulary::code`]: a few hundred
//! floats, a unit vector) and a query is compared with every location's code first, one dot
//! product a location ([`CompactCodes::best`]). Then these are compared exactly:
//! - the `candidates` locations whose codes rank best, and those of the `follow` frames before
//!   the query along its route, each widened by its distance in frames ([`RouteCandidates`]);
//! - a fixed `sample` of locations spread evenly over the map ([`sample_ids`]).
//!
//! The normalisation of the channel's similarities into observations needs their spread over
//! the whole map (z-exp: `exp((s − s_max) / (σ τ))`); the sample's exact similarities estimate
//! it without bias ([`normalise_shortlist`]), where the candidates alone would not (they are the
//! best, and alike). Every other location is unscored: the fusion and the filter give it the
//! query's lowest kept score, as for a location `top_k` did not keep.
//!
//! A map of at most `candidates + sample` locations is compared exhaustively, so small maps
//! (the thesis' and the shared datasets') score exactly as without a shortlist.

use ndarray::{Array2, ArrayView1};
use rayon::prelude::*;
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
    /// How many of the frames before a query (of its traversal, consecutive) lend it their
    /// candidates, each widened by its distance in frames ([`RouteCandidates`]): along a route
    /// the place a frame shows is next to the one the frame before showed, so a place the
    /// codes found a few frames ago is compared exactly even where this frame's code missed it.
    pub follow: u32,
}

impl Default for ShortlistParams {
    fn default() -> Self {
        ShortlistParams {
            candidates: DEFAULT_CANDIDATES,
            sample: DEFAULT_SAMPLE,
            follow: DEFAULT_FOLLOW,
        }
    }
}

/// Candidates compared exactly by default: none, every location is compared (the codes do not
/// yet keep enough of the exhaustive best locations to be the default; see the Gardens Point
/// test `the_shortlist_keeps_the_exhaustive_best_location`).
pub const DEFAULT_CANDIDATES: u32 = 0;

/// Sample of the map compared exactly by default.
pub const DEFAULT_SAMPLE: u32 = 256;

/// Frames before a query that lend it their candidates by default.
pub const DEFAULT_FOLLOW: u32 = 16;

/// The most frames that may lend their candidates: each widens its candidates by its distance,
/// so the compared set grows with the square of `follow`.
pub const MAX_FOLLOW: u32 = 64;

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
        if self.follow > MAX_FOLLOW {
            return Err(Error::InvalidParams {
                param: "shortlist.follow",
                value: self.follow.to_string(),
                problem: format!("at most {MAX_FOLLOW} frames lend their candidates"),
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

/// Words of a [`RegionVocabulary`].
pub const REGION_WORDS: usize = 16;

/// Lloyd iterations a [`RegionVocabulary`] is learned in.
const VOCABULARY_ITERATIONS: usize = 10;

/// Locations whose regions a [`RegionVocabulary`] is learned from (evenly spread, as the
/// sample): enough regions (225 a frame by default) for 16 words, and a cost that does not grow
/// with the map.
pub const VOCABULARY_LOCATIONS: usize = 256;

/// The words a regional code is made of, learned from the map itself (no ground truth): k-means
/// of its regions' gradient histograms. A query's code is VLAD (Jégou et al. 2010): for each
/// word, the sum of the differences to it of the regions nearest it, square-rooted (signed),
/// each word's part unit length, then the whole; 16 words × 32 values. On Gardens Point it
/// keeps the exhaustively best location among a query's 10 candidates for 0.895 of day → day
/// queries and 0.48–0.59 day → night, where the regions' mean kept 0.56 and 0.32–0.34.
#[derive(Clone, Debug, PartialEq)]
pub struct RegionVocabulary {
    words: Array2<f32>,
}

impl RegionVocabulary {
    /// Learns the words from the regions of `descriptors` (the map's, or an even sample of it):
    /// Lloyd's k-means started from regions spread evenly over them, in a fixed order, so the
    /// same map always learns the same words. Fails on descriptors without regions.
    pub fn learn(descriptors: &[&RegionalDescriptor]) -> Result<RegionVocabulary> {
        let dims = descriptors.first().map_or(0, |d| d.regions().ncols());
        let regions: Vec<ArrayView1<'_, f32>> = descriptors
            .iter()
            .flat_map(|d| d.regions().into_outer_iter())
            .collect();
        if regions.len() < REGION_WORDS || dims == 0 {
            return Err(Error::Mismatch {
                what: "regions to learn a vocabulary from",
                expected: format!("at least {REGION_WORDS}"),
                found: regions.len().to_string(),
            });
        }
        let step = regions.len() / REGION_WORDS;
        let mut words = Array2::<f32>::zeros((REGION_WORDS, dims));
        for (w, mut row) in words.outer_iter_mut().enumerate() {
            row.assign(&regions[w * step]);
        }
        let mut vocabulary = RegionVocabulary { words };
        for _ in 0..VOCABULARY_ITERATIONS {
            let nearest: Vec<usize> = regions.par_iter().map(|r| vocabulary.nearest(r)).collect();
            let mut sums = Array2::<f64>::zeros((REGION_WORDS, dims));
            let mut counts = [0usize; REGION_WORDS];
            for (r, &w) in regions.iter().zip(&nearest) {
                counts[w] += 1;
                for (s, &v) in sums.row_mut(w).iter_mut().zip(r) {
                    *s += f64::from(v);
                }
            }
            for (w, &n) in counts.iter().enumerate() {
                // A word no region chose keeps its place.
                if n > 0 {
                    for (x, s) in vocabulary.words.row_mut(w).iter_mut().zip(sums.row(w)) {
                        *x = (s / n as f64) as f32;
                    }
                }
            }
        }
        Ok(vocabulary)
    }

    /// The word nearest a region (the lower word among equally near ones).
    fn nearest(&self, region: &ArrayView1<'_, f32>) -> usize {
        let mut best = (0, f32::INFINITY);
        for (w, word) in self.words.outer_iter().enumerate() {
            let d: f32 = word
                .iter()
                .zip(region)
                .map(|(a, b)| (a - b) * (a - b))
                .sum();
            if d < best.1 {
                best = (w, d);
            }
        }
        best.0
    }

    /// The compact code of a regional descriptor (VLAD over the words); all zeros for one
    /// without regions.
    pub fn code(&self, d: &RegionalDescriptor) -> Vec<f32> {
        let dims = self.words.ncols();
        let mut code = vec![0.0f32; REGION_WORDS * dims];
        for region in d.regions().outer_iter() {
            if region.len() != dims {
                continue;
            }
            let w = self.nearest(&region);
            let part = &mut code[w * dims..(w + 1) * dims];
            for ((c, &v), &m) in part.iter_mut().zip(region).zip(self.words.row(w)) {
                *c += v - m;
            }
        }
        for part in code.chunks_exact_mut(dims) {
            for v in part.iter_mut() {
                *v = v.signum() * v.abs().sqrt();
            }
            let norm = part.iter().map(|x| x * x).sum::<f32>().sqrt();
            if norm > 0.0 {
                part.iter_mut().for_each(|x| *x /= norm);
            }
        }
        unit(code)
    }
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

/// The candidates of a query along a route: its own (the codes' best), and those of the
/// `follow` frames before it (of its traversal, consecutive), each candidate `c` of the frame
/// `j` frames back widened to `c − j − 1 ..= c + j + 1` (its own by one), so that the place a
/// frame shows is compared when its code missed it but one of the frames before found the place
/// it passed. It depends on the codes only, never on an exact score or the filter, so a shard
/// that starts mid-traversal gets the same candidates by first pushing the `follow` frames
/// before its start ([`RouteCandidates::push`]).
#[derive(Clone, Debug, Default)]
pub struct RouteCandidates {
    follow: usize,
    /// The traversal and frame index of the last frame pushed.
    last: Option<(String, u32)>,
    /// The own candidates of the frames pushed, the latest first (at most `follow + 1`).
    recent: std::collections::VecDeque<Vec<u32>>,
}

impl RouteCandidates {
    pub fn new(follow: u32) -> RouteCandidates {
        RouteCandidates {
            follow: follow as usize,
            ..RouteCandidates::default()
        }
    }

    /// Pushes a frame's own candidates and returns its route candidates among `locations`,
    /// ascending. A frame not right after the last one pushed (another traversal, a gap)
    /// starts the route again.
    pub fn push(
        &mut self,
        traversal: &str,
        frame: u32,
        own: Vec<u32>,
        locations: usize,
    ) -> Vec<u32> {
        match &mut self.last {
            Some((t, f)) if t == traversal => {
                if f.checked_add(1) != Some(frame) {
                    self.recent.clear();
                }
                *f = frame;
            }
            // Another traversal (or the first frame): its name is copied only then.
            _ => {
                self.recent.clear();
                self.last = Some((traversal.to_owned(), frame));
            }
        }
        self.recent.push_front(own);
        self.recent.truncate(self.follow + 1);
        let mut out = Vec::new();
        for (j, candidates) in self.recent.iter().enumerate() {
            let reach = j as u64 + 1;
            for &c in candidates.iter().filter(|&&c| (c as usize) < locations) {
                let lo = u64::from(c).saturating_sub(reach);
                let hi = (u64::from(c) + reach).min(locations as u64 - 1);
                out.extend((lo..=hi).map(|x| x as u32));
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }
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
    fn route_candidates_widen_the_frames_before_by_their_distance() {
        let mut route = RouteCandidates::new(2);
        assert_eq!(route.push("a", 0, vec![5], 100), vec![4, 5, 6]);
        assert_eq!(route.push("a", 1, vec![0], 100), vec![0, 1, 3, 4, 5, 6, 7]);
        // Three frames: the first is two back (reach 3), the second one back (reach 2).
        assert_eq!(
            route.push("a", 2, vec![99], 100),
            vec![0, 1, 2, 3, 4, 5, 6, 7, 8, 98, 99]
        );
        // follow = 2: the first frame is dropped.
        assert_eq!(
            route.push("a", 3, vec![], 100),
            vec![0, 1, 2, 3, 97, 98, 99]
        );
        // A gap or another traversal starts again.
        assert_eq!(route.push("a", 5, vec![50], 100), vec![49, 50, 51]);
        assert_eq!(route.push("b", 6, vec![50], 100), vec![49, 50, 51]);
        // Out-of-map candidates are ignored; follow = 0 is the frame's own, widened by one.
        assert_eq!(
            RouteCandidates::new(0).push("a", 0, vec![0, 7], 3),
            vec![0, 1]
        );
    }

    /// What a shard starting mid-traversal relies on: pushing the `follow` frames before its
    /// start gives its frames the candidates of one whole run.
    #[test]
    fn a_route_resumed_after_its_follow_frames_is_the_whole_route() {
        let own = |f: u32| vec![(f * 7) % 97, (f * 13 + 5) % 97];
        let mut whole = RouteCandidates::new(5);
        let all: Vec<Vec<u32>> = (0..40).map(|f| whole.push("q", f, own(f), 97)).collect();
        let mut resumed = RouteCandidates::new(5);
        for f in 20 - 5..20 {
            resumed.push("q", f, own(f), 97);
        }
        for f in 20..40 {
            assert_eq!(
                resumed.push("q", f, own(f), 97),
                all[f as usize],
                "frame {f}"
            );
        }
    }

    /// Regional descriptors of `params` with seeded pseudo-random regions.
    fn regional(n: usize, seed: u64) -> Vec<RegionalDescriptor> {
        let params = crate::RegionalParams::default();
        let mut state = seed;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        (0..n)
            .map(|_| {
                let values = (0..params.descriptor_len()).map(|_| next()).collect();
                RegionalDescriptor::from_values(&params, values).unwrap()
            })
            .collect()
    }

    #[test]
    fn the_region_vocabulary_is_learned_the_same_each_time_and_codes_are_unit() {
        let map = regional(12, 3);
        let refs: Vec<&RegionalDescriptor> = map.iter().collect();
        let words = RegionVocabulary::learn(&refs).unwrap();
        assert_eq!(words, RegionVocabulary::learn(&refs).unwrap());
        let codes: Vec<Vec<f32>> = map.iter().map(|d| words.code(d)).collect();
        for c in &codes {
            assert_eq!(c.len(), REGION_WORDS * words.words.ncols());
            let norm = c.iter().map(|x| x * x).sum::<f32>().sqrt();
            assert!((norm - 1.0).abs() < 1e-4, "{norm}");
        }
        // Each descriptor's code is most like its own.
        let index = CompactCodes::new(codes.clone()).unwrap();
        for (i, c) in codes.iter().enumerate() {
            assert_eq!(index.best(c, 1).unwrap(), vec![i as u32]);
        }
        assert!(RegionVocabulary::learn(&[]).is_err());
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
            follow: 0,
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
        let far = ShortlistParams { follow: 65, ..p };
        assert!(
            far.validate()
                .unwrap_err()
                .to_string()
                .contains("at most 64")
        );
    }
}
