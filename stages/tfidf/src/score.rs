//! Scoring queries against the index (thesis eq. 3.4 and the normalisations of [`Norm`]).
//!
//! **The canonical score.** For the dot-product norms every score has the form
//! `s_qj = (Σ_i c_qi · f_ij) · scale_j`, with a query coefficient `c_qi` (the query's count,
//! weighted and normalised as the norm says) and a per-location factor `scale_j` (1 / max count
//! for the thesis, 1 / ‖W_j‖ otherwise). The sum runs over the terms query and location share,
//! in ascending term order, in `f64`. `dbow-l1` sums `min(v_qi, w_ij)` in the same order. Every
//! code path below performs exactly these operations in exactly this order for every reported
//! pair, so the exact path, the pre-filtered top-K path and any thread count give the same bits.
//!
//! **Exact path.** Walk the posting list of each query term (ascending), accumulating into a
//! reusable `N`-sized accumulator and a list of touched locations: the cost is the number of
//! shared postings plus the number of touched locations, never `N` itself.
//!
//! **Pre-filtered top-K path** (dot-product norms, `top_k > 0`). Common terms (in at least 1/8
//! of the locations) dominate the shared postings: with a `k = 10` vocabulary the level-1 terms
//! are in most locations, so a query image's shared postings approach `30 · N`. For those terms
//! the index keeps byte columns, and the query's coefficients are quantised to integers
//! `Q_i = round(c_i / δ)` with `δ = max c_i / qmax`, where `qmax · max_j Σ_dense f_ij ≤ 65535`
//! so that blocks of 16-bit sums `A_j = Σ Q_i f_ij` never overflow and vectorise well. Since
//! `|c_i − δ Q_i| ≤ δ/2`, the dense part lies within `δ A_j ± (δ/2) Σ_dense f_ij`. Sparse terms
//! are accumulated exactly. This brackets every location's score, `lo_j ≤ s_j ≤ hi_j` (with a
//! relative margin of 1e-9 for rounding), and with `θ` the K-th largest `lo`, every location of
//! the true top K has `hi_j ≥ s_j ≥ θ`. Those candidates (typically a few dozen) are scored
//! exactly as above and ranked. If `θ ≤ 0` the bound is useless and the exact path runs.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use larc_schemas::location_index::Term;
use larc_schemas::scores::ScoreRow;
use rayon::prelude::*;

use crate::{Norm, Queries, Result, ScoreParams, TfidfIndex};

/// Locations per block of the quantised pass: 16-bit sums of a block stay in L1.
const BLOCK: usize = 2048;
/// Relative margin added to the pre-filter's bounds for floating-point rounding (the rounding
/// error of a sum of a few thousand non-negative terms is below 1e-12 of it).
const MARGIN: f64 = 1e-9;

/// One scored location.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scored {
    pub location: u32,
    pub score: f64,
}

/// Scores queries one at a time against an index, reusing its buffers (`N`-sized accumulators):
/// keep one per thread.
#[derive(Debug)]
pub struct Scorer<'a> {
    index: &'a TfidfIndex,
    norm: Norm,
    top_k: usize,
    acc: Vec<f64>,
    mark: Vec<u32>,
    epoch: u32,
    touched: Vec<u32>,
    upper: Vec<f64>,
    block: Vec<u16>,
    lookup: Vec<f64>,
    coeffs: Vec<(u32, f64)>,
    out: Vec<Scored>,
    /// How the last query was scored (for benchmarks and tests).
    pub last_path: ScorePath,
    /// Candidates scored exactly by the last pre-filtered query.
    pub last_candidates: usize,
}

/// Which code path scored a query.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScorePath {
    Exact,
    Prefiltered,
}

impl<'a> Scorer<'a> {
    /// A scorer for `norm`, keeping the best `top_k` locations (0: every non-zero score).
    pub fn new(index: &'a TfidfIndex, norm: Norm, top_k: u32) -> Scorer<'a> {
        let n = index.len();
        Scorer {
            index,
            norm,
            top_k: top_k as usize,
            acc: vec![0.0; n],
            mark: vec![0; n],
            epoch: 0,
            touched: Vec::new(),
            upper: Vec::new(),
            block: Vec::new(),
            lookup: Vec::new(),
            coeffs: Vec::new(),
            out: Vec::new(),
            last_path: ScorePath::Exact,
            last_candidates: 0,
        }
    }

    /// Scores a query given as term counts (terms the index does not know are ignored, and a
    /// term listed twice counts twice). Best first, ties by location id; only scores > 0.
    pub fn score_terms(&mut self, terms: &[(Term, u32)]) -> &[Scored] {
        let mut q: Vec<(u32, u32)> = terms
            .iter()
            .filter_map(|&(t, f)| self.index.term_index(t).map(|i| (i, f)))
            .collect();
        q.sort_unstable();
        let merged = merge_counts(&q);
        self.score_indexed(&merged)
    }

    /// Scores a query of (dictionary index, count), strictly ascending by index.
    pub(crate) fn score_indexed(&mut self, query: &[(u32, u32)]) -> &[Scored] {
        self.out.clear();
        self.last_candidates = 0;
        query_coefficients(self.index, self.norm, query, &mut self.coeffs);
        let n = self.index.len();
        let prefilter = self.norm.separable()
            && self.top_k > 0
            && n > self.top_k
            && self.index.dense.qmax > 0
            && self.coeffs.iter().any(|&(_, c)| c > 0.0);
        if prefilter && self.prefiltered() {
            self.last_path = ScorePath::Prefiltered;
        } else {
            self.last_path = ScorePath::Exact;
            self.exact();
        }
        rank(&mut self.out, self.top_k);
        &self.out
    }

    fn exact(&mut self) {
        let ix = self.index;
        self.epoch = self.epoch.wrapping_add(1);
        if self.epoch == 0 {
            self.mark.fill(0);
            self.epoch = 1;
        }
        let epoch = self.epoch;
        self.touched.clear();
        for &(t, c) in &self.coeffs {
            if c == 0.0 {
                continue;
            }
            let t = t as usize;
            let range = ix.post_off[t]..ix.post_off[t + 1];
            let (locs, freqs) = (&ix.post_loc[range.clone()], &ix.post_freq[range]);
            for (&j, &f) in locs.iter().zip(freqs) {
                let j = j as usize;
                if self.mark[j] != epoch {
                    self.mark[j] = epoch;
                    self.touched.push(j as u32);
                }
                self.acc[j] += contribution(ix, self.norm, c, t, f, j);
            }
        }
        for &j in &self.touched {
            let j = j as usize;
            let s = finalise(ix, self.norm, self.acc[j], j);
            self.acc[j] = 0.0;
            if s > 0.0 {
                self.out.push(Scored {
                    location: j as u32,
                    score: s,
                });
            }
        }
    }

    /// The quantised pre-filter; false (with the accumulator clean) when its bound is useless.
    fn prefiltered(&mut self) -> bool {
        let ix = self.index;
        let dense = &ix.dense;
        let n = ix.len();
        let k = self.top_k;

        let mut dense_terms: Vec<(usize, u16)> = Vec::new();
        let cmax = self
            .coeffs
            .iter()
            .filter(|&&(t, _)| dense.col_of[t as usize] != u32::MAX)
            .map(|&(_, c)| c)
            .fold(0.0f64, f64::max);
        let delta = if cmax > 0.0 {
            cmax / f64::from(dense.qmax)
        } else {
            0.0
        };
        for &(t, c) in &self.coeffs {
            if c == 0.0 {
                continue;
            }
            let col = dense.col_of[t as usize];
            if col != u32::MAX {
                let q = (c / delta).round().clamp(0.0, f64::from(dense.qmax)) as u16;
                if q > 0 {
                    dense_terms.push((col as usize, q));
                }
                // c < δ/2 rounds to 0: still within the ±δ/2 bound.
                continue;
            }
            let t = t as usize;
            let range = ix.post_off[t]..ix.post_off[t + 1];
            for (&j, &f) in ix.post_loc[range.clone()].iter().zip(&ix.post_freq[range]) {
                self.acc[j as usize] += c * f64::from(f);
            }
        }

        self.upper.resize(n, 0.0);
        self.block.resize(BLOCK, 0);
        let half_delta = 0.5 * delta;
        let mut heap: BinaryHeap<std::cmp::Reverse<OrdF64>> = BinaryHeap::with_capacity(k + 1);
        let mut floor = f64::NEG_INFINITY;
        let mut start = 0;
        while start < n {
            let end = (start + BLOCK).min(n);
            let len = end - start;
            let block = &mut self.block[..len];
            block.fill(0);
            for &(col, q) in &dense_terms {
                let column = &dense.cols[col * n + start..col * n + end];
                // No overflow: Σ q·f ≤ qmax · fsum_j ≤ 65535; wrapping ops keep it branch-free.
                for (a, &f) in block.iter_mut().zip(column) {
                    *a = a.wrapping_add(q.wrapping_mul(u16::from(f)));
                }
            }
            for (i, &a) in block.iter().enumerate() {
                let j = start + i;
                let base = self.acc[j];
                self.acc[j] = 0.0;
                let scale = scale(ix, self.norm, j);
                let mid = base + delta * f64::from(a);
                let err = half_delta * f64::from(dense.fsum[j]);
                let slack = MARGIN * (mid + err);
                let lo = (mid - err - slack) * scale;
                self.upper[j] = (mid + err + slack) * scale;
                if lo > floor {
                    heap.push(std::cmp::Reverse(OrdF64(lo)));
                    if heap.len() > k {
                        heap.pop();
                    }
                    if heap.len() == k {
                        floor = heap.peek().map_or(floor, |r| r.0.0);
                    }
                }
            }
            start = end;
        }
        let theta = floor;
        if theta.is_nan() || theta <= 0.0 {
            return false;
        }

        self.lookup.resize(ix.term_count(), 0.0);
        for &(t, c) in &self.coeffs {
            self.lookup[t as usize] = c;
        }
        for j in 0..n {
            if self.upper[j] >= theta {
                self.last_candidates += 1;
                let mut sum = 0.0;
                for kk in ix.loc_off[j]..ix.loc_off[j + 1] {
                    let c = self.lookup[ix.loc_term[kk] as usize];
                    if c != 0.0 {
                        sum += c * f64::from(ix.loc_freq[kk]);
                    }
                }
                let s = finalise(ix, self.norm, sum, j);
                if s > 0.0 {
                    self.out.push(Scored {
                        location: j as u32,
                        score: s,
                    });
                }
            }
        }
        for &(t, _) in &self.coeffs {
            self.lookup[t as usize] = 0.0;
        }
        true
    }
}

/// Adds repeated terms of a sorted list.
fn merge_counts(q: &[(u32, u32)]) -> Vec<(u32, u32)> {
    let mut out: Vec<(u32, u32)> = Vec::with_capacity(q.len());
    for &(t, f) in q {
        match out.last_mut() {
            Some(last) if last.0 == t => last.1 = last.1.saturating_add(f),
            _ => out.push((t, f)),
        }
    }
    out
}

/// The query side of each norm: `c_qi` (dot-product norms) or `v_qi` (`dbow-l1`).
fn query_coefficients(
    ix: &TfidfIndex,
    norm: Norm,
    query: &[(u32, u32)],
    out: &mut Vec<(u32, f64)>,
) {
    out.clear();
    let idf = |t: u32| ix.idf[t as usize];
    let divisor = match norm {
        Norm::Thesis => 1.0,
        Norm::L1 => query.iter().map(|&(_, f)| f64::from(f)).sum(),
        Norm::L2 => query
            .iter()
            .map(|&(_, f)| f64::from(f) * f64::from(f))
            .sum::<f64>()
            .sqrt(),
        Norm::Cosine => query
            .iter()
            .map(|&(t, f)| (f64::from(f) * idf(t)).powi(2))
            .sum::<f64>()
            .sqrt(),
        Norm::DbowL1 => query.iter().map(|&(t, f)| f64::from(f) * idf(t)).sum(),
    };
    if divisor.is_nan() || divisor <= 0.0 {
        return;
    }
    out.extend(query.iter().map(|&(t, f)| {
        let v = f64::from(f) * idf(t);
        let c = match norm {
            Norm::Thesis => v,
            Norm::L1 | Norm::L2 | Norm::DbowL1 => v / divisor,
            Norm::Cosine => v * idf(t) / divisor,
        };
        (t, c)
    }));
}

/// `scale_j` of the dot-product norms; 0 for a location whose weight vector is 0.
#[inline]
fn scale(ix: &TfidfIndex, norm: Norm, j: usize) -> f64 {
    let d = match norm {
        Norm::Thesis => f64::from(ix.max_freq[j]),
        Norm::L1 => ix.l1[j],
        Norm::L2 | Norm::Cosine => ix.l2[j],
        Norm::DbowL1 => 1.0,
    };
    if d > 0.0 { 1.0 / d } else { 0.0 }
}

/// One shared term's addend to the canonical sum.
#[inline]
fn contribution(ix: &TfidfIndex, norm: Norm, c: f64, t: usize, f: u32, j: usize) -> f64 {
    match norm {
        Norm::DbowL1 => {
            let l1 = ix.l1[j];
            if l1 > 0.0 {
                c.min(f64::from(f) * ix.idf[t] / l1)
            } else {
                0.0
            }
        }
        _ => c * f64::from(f),
    }
}

#[inline]
fn finalise(ix: &TfidfIndex, norm: Norm, sum: f64, j: usize) -> f64 {
    match norm {
        Norm::DbowL1 => sum,
        _ => sum * scale(ix, norm, j),
    }
}

/// The canonical score of one (query, location) pair by merging the two term lists.
pub(crate) fn exact_pair(ix: &TfidfIndex, norm: Norm, query: &[(u32, u32)], j: usize) -> f64 {
    let mut coeffs = Vec::new();
    query_coefficients(ix, norm, query, &mut coeffs);
    let range = ix.loc_off[j]..ix.loc_off[j + 1];
    let (terms, freqs) = (&ix.loc_term[range.clone()], &ix.loc_freq[range]);
    let (mut a, mut b) = (0, 0);
    let mut sum = 0.0;
    while a < coeffs.len() && b < terms.len() {
        match coeffs[a].0.cmp(&terms[b]) {
            Ordering::Less => a += 1,
            Ordering::Greater => b += 1,
            Ordering::Equal => {
                let c = coeffs[a].1;
                if c != 0.0 {
                    sum += contribution(ix, norm, c, terms[b] as usize, freqs[b], j);
                }
                a += 1;
                b += 1;
            }
        }
    }
    finalise(ix, norm, sum, j)
}

/// Best first, ties by location id; the first `top_k` (all when 0).
fn rank(out: &mut Vec<Scored>, top_k: usize) {
    let order = |a: &Scored, b: &Scored| {
        b.score
            .total_cmp(&a.score)
            .then(a.location.cmp(&b.location))
    };
    if top_k > 0 && out.len() > top_k {
        out.select_nth_unstable_by(top_k - 1, order);
        out.truncate(top_k);
    }
    out.sort_unstable_by(order);
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct OrdF64(f64);
impl Eq for OrdF64 {}
impl PartialOrd for OrdF64 {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for OrdF64 {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0.total_cmp(&other.0)
    }
}

impl TfidfIndex {
    /// Scores every query against the index: `scores` rows, per query ranked 1 = best (ties
    /// by location id), only scores > 0, all of them or the best `params.top_k`. Queries are
    /// scored in parallel; the rows are the same for any thread count.
    pub fn score(&self, queries: &Queries, params: &ScoreParams) -> Result<Vec<ScoreRow>> {
        params.validate()?;
        let per_query: Vec<Vec<ScoreRow>> = queries
            .items
            .par_iter()
            .map_init(
                || Scorer::new(self, params.norm, params.top_k),
                |scorer, item| {
                    let traversal = &queries.traversals[item.traversal];
                    scorer
                        .score_indexed(&item.terms)
                        .iter()
                        .enumerate()
                        .map(|(r, s)| {
                            let span = &self.spans[s.location as usize];
                            ScoreRow {
                                query_traversal: traversal.clone(),
                                query: item.id,
                                location: s.location,
                                location_traversal: span.traversal.clone(),
                                location_frame: span.first_frame,
                                score: s.score,
                                rank: r as u32 + 1,
                            }
                        })
                        .collect()
                },
            )
            .collect();
        Ok(per_query.into_iter().flatten().collect())
    }
}
