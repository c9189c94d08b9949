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
//! are accumulated in `f32`. This brackets every location's score, `lo_j ≤ s_j ≤ hi_j`, the
//! bounds computed in `f32` with a slack of `(m + 32) · 2⁻²³` of their magnitude (`m` query
//! terms), twice the rounding error of the sums and products involved. With `θ` the K-th
//! largest `lo`, every location of the true top K has `hi_j ≥ s_j ≥ θ`. Those candidates
//! (typically a few dozen) are scored exactly as above and ranked. If fewer than K lower
//! bounds are positive the bound is useless and the exact path runs.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use larc_schemas::location_index::Term;
use larc_schemas::scores::ScoreRow;
use larc_schemas::words::WordRow;
use rayon::prelude::*;

use crate::{Norm, Queries, Result, ScoreParams, TfidfIndex};

/// Locations per block of the quantised pass: the block's 16-bit sums and `f32` bounds stay in
/// L1 while the byte columns stream through, in runs long enough for the prefetcher.
const BLOCK: usize = 8192;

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
    acc32: Vec<f32>,
    upper: Vec<f32>,
    lower: Vec<f32>,
    scale32: Vec<f32>,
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
            acc32: Vec::new(),
            upper: Vec::new(),
            lower: vec![0.0; BLOCK],
            scale32: Vec::new(),
            block: vec![0; BLOCK],
            lookup: Vec::new(),
            coeffs: Vec::new(),
            out: Vec::new(),
            last_path: ScorePath::Exact,
            last_candidates: 0,
        }
    }

    /// Scores a query given as term counts (terms the index does not know are ignored, and a
    /// term listed twice counts twice). Best first, ties by location id; only scores > 0.
    /// Scores one query frame's words, mapped onto terms as every query is
    /// ([`crate::TermMap`]).
    pub fn score_words(&mut self, words: &[WordRow], map: &crate::TermMap) -> &[Scored] {
        let terms: Vec<(Term, u32)> = words
            .iter()
            .flat_map(|w| map.terms(w))
            .map(|t| (t, 1))
            .collect();
        self.score_terms(&terms)
    }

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

    /// The quantised pre-filter; false (with the accumulators clean) when its bound is useless.
    fn prefiltered(&mut self) -> bool {
        let ix = self.index;
        let dense = &ix.dense;
        let n = ix.len();
        let k = self.top_k;
        if self.scale32.len() != n {
            self.scale32 = (0..n).map(|j| scale(ix, self.norm, j) as f32).collect();
            self.acc32 = vec![0.0; n];
            self.upper = vec![0.0; n];
        }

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
        let mut dense_terms: Vec<(usize, u16)> = Vec::new();
        for &(t, c) in &self.coeffs {
            if c == 0.0 {
                continue;
            }
            let col = dense.col_of[t as usize];
            if col != u32::MAX {
                // A coefficient below δ/2 rounds to 0 and stays within the ±δ/2 bound.
                let q = (c / delta).round().clamp(0.0, f64::from(dense.qmax)) as u16;
                if q > 0 {
                    dense_terms.push((col as usize, q));
                }
                continue;
            }
            let t = t as usize;
            let range = ix.post_off[t]..ix.post_off[t + 1];
            let c = c as f32;
            for (&j, &f) in ix.post_loc[range.clone()].iter().zip(&ix.post_freq[range]) {
                self.acc32[j as usize] += c * f as f32;
            }
        }

        // f32 bounds: the sparse sum of m terms and the few operations below are each off by
        // at most m·2⁻²⁴ of their magnitude; the slack covers twice that.
        let rel = (self.coeffs.len() as f32 + 32.0) * f32::EPSILON;
        let (delta32, half_delta32) = (delta as f32, (0.5 * delta) as f32);
        let mut heap: BinaryHeap<std::cmp::Reverse<u32>> = BinaryHeap::with_capacity(k + 1);
        // Only positive lower bounds are useful, and for those the bit patterns order like the
        // values.
        let mut floor = 0.0f32;
        let mut start = 0;
        while start < n {
            let end = (start + BLOCK).min(n);
            let block = &mut self.block[..end - start];
            block.fill(0);
            accumulate_dense(block, &dense.cols, n, start, &dense_terms);
            let lower = &mut self.lower[..end - start];
            for (((((lo, hi), acc), &a), &fsum), &scale) in lower
                .iter_mut()
                .zip(&mut self.upper[start..end])
                .zip(&mut self.acc32[start..end])
                .zip(block.iter())
                .zip(&dense.fsum[start..end])
                .zip(&self.scale32[start..end])
            {
                let mid = *acc + delta32 * f32::from(a);
                *acc = 0.0;
                let err = half_delta32 * fsum;
                let slack = rel * (mid + err);
                *lo = (mid - err - slack) * scale;
                *hi = (mid + err + slack) * scale;
            }
            for &lo in lower.iter() {
                if lo > floor {
                    heap.push(std::cmp::Reverse(lo.to_bits()));
                    if heap.len() > k {
                        heap.pop();
                    }
                    if heap.len() == k {
                        floor = heap.peek().map_or(floor, |r| f32::from_bits(r.0));
                    }
                }
            }
            start = end;
        }
        if heap.len() < k {
            return false;
        }
        let theta = floor;

        self.lookup.resize(ix.term_count(), 0.0);
        for &(t, c) in &self.coeffs {
            self.lookup[t as usize] = c;
        }
        for (j, &hi) in self.upper.iter().enumerate() {
            if hi >= theta {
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

/// `block[i] += Σ q · column[start + i]` over the query's dense terms, four columns per pass so
/// the 16-bit block is loaded and stored once per four columns. No overflow:
/// `Σ q·f ≤ qmax · fsum_j ≤ 65535`; the wrapping operations keep the loop branch-free.
fn accumulate_dense(
    block: &mut [u16],
    cols: &[u8],
    n: usize,
    start: usize,
    terms: &[(usize, u16)],
) {
    let len = block.len();
    let column = |c: usize| &cols[c * n + start..c * n + start + len];
    let mut quads = terms.chunks_exact(4);
    for t in &mut quads {
        let (c0, c1, c2, c3) = (
            column(t[0].0),
            column(t[1].0),
            column(t[2].0),
            column(t[3].0),
        );
        let (q0, q1, q2, q3) = (t[0].1, t[1].1, t[2].1, t[3].1);
        for ((((a, &f0), &f1), &f2), &f3) in block.iter_mut().zip(c0).zip(c1).zip(c2).zip(c3) {
            *a = a
                .wrapping_add(q0.wrapping_mul(u16::from(f0)))
                .wrapping_add(q1.wrapping_mul(u16::from(f1)))
                .wrapping_add(q2.wrapping_mul(u16::from(f2)))
                .wrapping_add(q3.wrapping_mul(u16::from(f3)));
        }
    }
    for &(c, q) in quads.remainder() {
        for (a, &f) in block.iter_mut().zip(column(c)) {
            *a = a.wrapping_add(q.wrapping_mul(u16::from(f)));
        }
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
        Norm::DbowL1 => c.min(f64::from(f) * ix.idf[t] * ix.inv_l1[j]),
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

impl TfidfIndex {
    /// Scores every query against the index: `scores` rows, per query ranked 1 = best (ties
    /// by location id), only scores > 0, all of them or the best `params.top_k`. Queries are
    /// scored in parallel; the rows are the same for any thread count.
    pub fn score(&self, queries: &Queries, params: &ScoreParams) -> Result<Vec<ScoreRow>> {
        self.score_range(queries, params, 0..queries.len())
    }

    /// [`TfidfIndex::score`] of the queries `range` only (in query order), so that a long query
    /// traversal can be scored and written a piece at a time; the pieces of consecutive ranges
    /// concatenate to the rows of the whole.
    pub fn score_range(
        &self,
        queries: &Queries,
        params: &ScoreParams,
        range: std::ops::Range<usize>,
    ) -> Result<Vec<ScoreRow>> {
        params.validate()?;
        let catalog = self.catalog();
        let items = queries.items.get(range).unwrap_or(&[]);
        let per_query: Vec<Vec<ScoreRow>> = items
            .par_iter()
            .map_init(
                || Scorer::new(self, params.norm, params.top_k),
                |scorer, item| {
                    let traversal = &queries.traversals[item.traversal];
                    crate::score_rows(
                        &catalog,
                        traversal,
                        item.id,
                        scorer.score_indexed(&item.terms),
                    )
                },
            )
            .collect();
        Ok(per_query.into_iter().flatten().collect())
    }
}
