//! The location index: term counts per location (forward lists), posting lists per term, IDF,
//! and the per-location factors every normalisation needs.

use larc_schemas::TraversalCounts;
use larc_schemas::location_index::{LocationCatalog, LocationRow, LocationSpan, Term};
use larc_schemas::words::WordRow;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::grouping::{Timestamps, group_at, group_frames, names};
use crate::{Error, IndexParams, Norm, Result};

/// A term is dense (also stored as a byte column for the top-K pre-filter) when it occurs in at
/// least `1 / DENSE_DIVISOR` of the locations: for such terms one pass over a column of `N`
/// bytes costs less than walking `N / DENSE_DIVISOR` scattered postings.
const DENSE_DIVISOR: usize = 16;
/// Upper bound on the dense columns' memory.
const DENSE_BUDGET_BYTES: usize = 256 << 20;
/// The pre-filter needs `qmax = 65535 / max_j Σ_dense f_ij` quantisation steps to be useful.
const MIN_QUANTISATION_STEPS: u32 = 16;

/// An inverted TF-IDF index over known locations (thesis eq. 3.1–3.3).
#[derive(Clone, Debug)]
pub struct TfidfIndex {
    pub(crate) channels: Vec<String>,
    pub(crate) levels: Vec<u8>,
    pub(crate) spans: Vec<LocationSpan>,
    pub(crate) images: Vec<u32>,
    /// Dictionary: every term that occurs in some location, ascending.
    pub(crate) terms: Vec<u64>,
    pub(crate) df: Vec<u32>,
    pub(crate) idf: Vec<f64>,
    /// Forward lists: location `j`'s term indices (ascending) and counts are
    /// `loc_term[loc_off[j]..loc_off[j + 1]]`.
    pub(crate) loc_off: Vec<usize>,
    pub(crate) loc_term: Vec<u32>,
    pub(crate) loc_freq: Vec<u32>,
    /// Posting lists: term `t`'s locations (ascending) and counts.
    pub(crate) post_off: Vec<usize>,
    pub(crate) post_loc: Vec<u32>,
    pub(crate) post_freq: Vec<u32>,
    /// `max_l freq_lj` (eq. 3.1's denominator).
    pub(crate) max_freq: Vec<u32>,
    /// `Σ_l freq_lj · IDF_l` and `‖freq_j ∘ IDF‖₂`: the L1 and L2 norms of `W_j` times `max_freq`.
    pub(crate) l1: Vec<f64>,
    pub(crate) l2: Vec<f64>,
    /// `1 / l1` (0 for a zero vector): `dbow-l1` divides every shared posting by it.
    pub(crate) inv_l1: Vec<f64>,
    pub(crate) dense: Dense,
}

/// Byte columns of the most common terms for the quantised top-K pre-filter.
#[derive(Clone, Debug, Default)]
pub(crate) struct Dense {
    /// Column of each dictionary term, `u32::MAX` for sparse terms.
    pub col_of: Vec<u32>,
    /// Column-major, `N` bytes per column: the count of the term in each location.
    pub cols: Vec<u8>,
    /// `Σ_dense f_ij` per location (an integer, exact in `f32`): bounds the quantisation
    /// error of location `j`.
    pub fsum: Vec<f32>,
    /// Quantisation steps: `qmax · max_j fsum_j ≤ 65535`, so 16-bit sums cannot overflow.
    /// 0 when the pre-filter is off.
    pub qmax: u32,
}

/// A location whose self-score is low relative to the others (thesis §3.3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UnderRepresented {
    pub location: u32,
    pub self_score: f64,
    /// `self_score / median`.
    pub ratio: f64,
    pub median: f64,
}

impl TfidfIndex {
    /// Builds the index from the words of the reference traversal(s).
    ///
    /// `counts` are the frame slots per traversal (from provenance), so frames without any word
    /// still get their (empty) location; every word must belong to a counted traversal.
    /// `timestamps` are needed only for `time:S` locations. The same as an [`IndexBuilder`] fed
    /// all the words at once.
    pub fn build(
        words: &[WordRow],
        counts: &TraversalCounts,
        timestamps: Option<&Timestamps>,
        params: &IndexParams,
    ) -> Result<TfidfIndex> {
        let mut builder = IndexBuilder::new(counts, timestamps, params)?;
        builder.add(words)?;
        builder.finish()
    }

    /// Rebuilds the index from its table: `rows` in location order, `channels` and `levels` from
    /// the table's `larc.channels` and `larc.levels` metadata. The posting lists and IDF are
    /// recomputed from the counts; stored weights that disagree with them are an error (the rows
    /// were edited or come from different data).
    pub fn from_rows(rows: &[LocationRow], channels: &[String], levels: &[u8]) -> Result<Self> {
        if rows.is_empty() {
            return Err(Error::NoLocations("an index table without rows".into()));
        }
        if channels.len() > 256 {
            return Err(Error::TooManyChannels(channels.len()));
        }
        let mut level_ok = [false; 256];
        for &l in levels {
            level_ok[usize::from(l)] = true;
        }
        let mut spans = Vec::with_capacity(rows.len());
        let mut images = Vec::with_capacity(rows.len());
        let mut loc_off = Vec::with_capacity(rows.len() + 1);
        let mut loc_terms = Vec::new();
        let mut loc_freq = Vec::new();
        loc_off.push(0);
        for (i, r) in rows.iter().enumerate() {
            let bad = |problem: String| Error::BadIndexRow {
                row: i,
                location: r.location,
                problem,
            };
            if r.location as usize != i {
                return Err(bad(format!(
                    "rows must be in location order 0, 1, 2, …; expected location {i}"
                )));
            }
            if r.first_frame > r.last_frame {
                return Err(bad(format!(
                    "first frame {} is after last frame {}",
                    r.first_frame, r.last_frame
                )));
            }
            if r.terms.len() != r.freqs.len() || r.terms.len() != r.weights.len() {
                return Err(bad("terms, freqs and weights differ in length".into()));
            }
            if let Some(w) = r.terms.windows(2).find(|w| w[0] >= w[1]) {
                return Err(bad(format!(
                    "terms must be strictly ascending; {:#x} is followed by {:#x}",
                    w[0], w[1]
                )));
            }
            for (&t, &f) in r.terms.iter().zip(&r.freqs) {
                let term = Term(t);
                if usize::from(term.channel()) >= channels.len() || !level_ok[term.level() as usize]
                {
                    return Err(bad(format!(
                        "term {t:#x} has channel {} and level {}; the index has channels {} and levels {levels:?}",
                        term.channel(),
                        term.level(),
                        names(channels.iter())
                    )));
                }
                if t >> 48 != 0 {
                    return Err(bad(format!(
                        "term {t:#x} has bits above 48 set; a term is channel << 40 | level << 32 | id"
                    )));
                }
                if f == 0 {
                    return Err(bad(format!("term {t:#x} has count 0; counts are ≥ 1")));
                }
            }
            spans.push(LocationSpan {
                traversal: r.traversal.clone(),
                first_frame: r.first_frame,
                last_frame: r.last_frame,
                label: r.label.clone(),
            });
            images.push(r.images);
            loc_terms.extend_from_slice(&r.terms);
            loc_freq.extend_from_slice(&r.freqs);
            loc_off.push(loc_terms.len());
        }
        let mut levels = levels.to_vec();
        levels.sort_unstable();
        let index = finish(
            channels.to_vec(),
            levels,
            spans,
            images,
            loc_off,
            loc_terms,
            loc_freq,
        );
        for (i, r) in rows.iter().enumerate() {
            let range = index.loc_off[i]..index.loc_off[i + 1];
            for (k, &stored) in range.zip(&r.weights) {
                let w = index.weight_at(i, k) as f32;
                if (w - stored).abs() > 1e-6 * w.abs().max(1.0) {
                    return Err(Error::BadIndexRow {
                        row: i,
                        location: r.location,
                        problem: format!(
                            "term {:#x} has weight {stored}, but its counts give TF·IDF = {w}; the rows do not come from one index",
                            index.terms[index.loc_term[k] as usize]
                        ),
                    });
                }
            }
        }
        Ok(index)
    }

    /// The index as `location_index` rows, one per location, with the thesis self-score.
    pub fn to_rows(&self) -> Vec<LocationRow> {
        let self_scores = self.self_scores(Norm::Thesis);
        (0..self.len())
            .into_par_iter()
            .map(|j| {
                let range = self.loc_off[j]..self.loc_off[j + 1];
                let s = &self.spans[j];
                LocationRow {
                    location: j as u32,
                    traversal: s.traversal.clone(),
                    first_frame: s.first_frame,
                    last_frame: s.last_frame,
                    images: self.images[j],
                    label: s.label.clone(),
                    terms: self.loc_term[range.clone()]
                        .iter()
                        .map(|&t| self.terms[t as usize])
                        .collect(),
                    freqs: self.loc_freq[range.clone()].to_vec(),
                    weights: range.map(|k| self.weight_at(j, k) as f32).collect(),
                    self_score: self_scores[j],
                }
            })
            .collect()
    }

    /// Where every location is (`larc.locations`).
    pub fn catalog(&self) -> LocationCatalog {
        LocationCatalog::new(self.spans.clone())
    }

    /// Channel names, indexed by [`Term::channel`] (`larc.channels`).
    pub fn channels(&self) -> &[String] {
        &self.channels
    }

    /// Vocabulary levels that count as terms (`larc.levels`).
    pub fn levels(&self) -> &[u8] {
        &self.levels
    }

    /// Number of locations `N`.
    pub fn len(&self) -> usize {
        self.spans.len()
    }

    /// Whether the index has no locations (never true for a built index).
    pub fn is_empty(&self) -> bool {
        self.spans.is_empty()
    }

    /// Number of distinct terms.
    pub fn term_count(&self) -> usize {
        self.terms.len()
    }

    /// Number of (location, term) postings.
    pub fn posting_count(&self) -> usize {
        self.post_loc.len()
    }

    /// `IDF_i = ln(N / n_i)` (eq. 3.2), or `None` for a term no location has.
    pub fn idf(&self, term: Term) -> Option<f64> {
        self.term_index(term).map(|t| self.idf[t as usize])
    }

    /// Number of locations containing the term (`n_i`).
    pub fn document_frequency(&self, term: Term) -> u32 {
        self.term_index(term).map_or(0, |t| self.df[t as usize])
    }

    /// The count of a term in a location (`freq_ij`).
    pub fn freq(&self, location: u32, term: Term) -> u32 {
        self.find(location, term)
            .map_or(0, |k| self.loc_freq.get(k).copied().unwrap_or(0))
    }

    /// `TF_ij = freq_ij / max_l freq_lj` (eq. 3.1); 0 for a term the location lacks.
    pub fn tf(&self, location: u32, term: Term) -> f64 {
        let j = location as usize;
        match (self.find(location, term), self.max_freq.get(j)) {
            (Some(k), Some(&m)) if m > 0 => f64::from(self.loc_freq[k]) / f64::from(m),
            _ => 0.0,
        }
    }

    /// `w_ij = TF_ij · IDF_i` (eq. 3.3); 0 for a term the location lacks.
    pub fn weight(&self, location: u32, term: Term) -> f64 {
        self.find(location, term)
            .map_or(0.0, |k| self.weight_at(location as usize, k))
    }

    /// The terms of a location with their counts, ascending.
    pub fn location_terms(&self, location: u32) -> Vec<(Term, u32)> {
        let j = location as usize;
        match (self.loc_off.get(j), self.loc_off.get(j + 1)) {
            (Some(&a), Some(&b)) => (a..b)
                .map(|k| {
                    (
                        Term(self.terms[self.loc_term[k] as usize]),
                        self.loc_freq[k],
                    )
                })
                .collect(),
            _ => Vec::new(),
        }
    }

    /// Each location's score against its own term counts (its counts as the query), under
    /// `norm`. With the thesis formula `Σ_i freq_ij · w_ij`; under `cosine` and `dbow-l1` every
    /// location that has a term with IDF > 0 scores 1, so those say nothing about coverage.
    pub fn self_scores(&self, norm: Norm) -> Vec<f64> {
        (0..self.len())
            .into_par_iter()
            .map(|j| {
                let range = self.loc_off[j]..self.loc_off[j + 1];
                let query: Vec<(u32, u32)> = range
                    .map(|k| (self.loc_term[k], self.loc_freq[k]))
                    .collect();
                crate::score::exact_pair(self, norm, &query, j)
            })
            .collect()
    }

    /// Locations whose self-score (under `norm`) is below `fraction` of the median self-score
    /// (thesis §3.3: under-represented places that need more images), by location id.
    pub fn under_represented(&self, norm: Norm, fraction: f64) -> Vec<UnderRepresented> {
        let scores = self.self_scores(norm);
        let median = median(&scores);
        scores
            .iter()
            .enumerate()
            .filter(|&(_, &s)| s < fraction * median)
            .map(|(j, &s)| UnderRepresented {
                location: j as u32,
                self_score: s,
                ratio: if median > 0.0 { s / median } else { 0.0 },
                median,
            })
            .collect()
    }

    pub(crate) fn term_index(&self, term: Term) -> Option<u32> {
        self.terms.binary_search(&term.0).ok().map(|t| t as u32)
    }

    /// Position of `term` in location's forward list.
    fn find(&self, location: u32, term: Term) -> Option<usize> {
        let t = self.term_index(term)?;
        let j = location as usize;
        let (&a, &b) = (self.loc_off.get(j)?, self.loc_off.get(j + 1)?);
        self.loc_term[a..b].binary_search(&t).ok().map(|k| a + k)
    }

    /// `w` of forward entry `k` of location `j`.
    fn weight_at(&self, j: usize, k: usize) -> f64 {
        let t = self.loc_term[k] as usize;
        f64::from(self.loc_freq[k]) / f64::from(self.max_freq[j]) * self.idf[t]
    }
}

/// Median, the mean of the two middle values for an even count; 0 for no values.
pub(crate) fn median(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => 0.0,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// Builds a [`TfidfIndex`] from words given in pieces (a words table read batch by batch), so
/// that the word rows never have to be in memory together: it keeps each location's term
/// counts, which is what the index is made of.
///
/// The index is the same, bit for bit, however the words are split, as long as they come in the
/// same order; [`TfidfIndex::build`] is this builder fed once. Rows are checked as they come
/// (unknown traversal, frame out of range, path too deep); the channels (`ChannelMissing`) at
/// [`IndexBuilder::finish`].
pub struct IndexBuilder {
    groups: crate::grouping::Groups,
    counts: TraversalCounts,
    /// `params.channels`: when given, the channels counted, in term order.
    requested: Vec<String>,
    params_levels: Vec<u8>,
    level_mask: [bool; 256],
    levels_seen: [bool; 256],
    /// Every channel seen, in order of appearance; terms are built with their position here and
    /// re-encoded with the final channel order at `finish`.
    seen: Vec<String>,
    locations: Vec<LocationTerms>,
    touched: Vec<u32>,
}

/// One location's terms: compacted `(term, count)` pairs in ascending term order, and single
/// occurrences not yet merged into them.
#[derive(Default)]
struct LocationTerms {
    pairs: Vec<(u64, u32)>,
    pending: Vec<u64>,
}

impl LocationTerms {
    fn compact(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        self.pending.sort_unstable();
        let mut merged = Vec::with_capacity(self.pairs.len() + self.pending.len());
        let mut a = self.pairs.iter().copied().peekable();
        let mut b = self.pending.iter().copied().peekable();
        loop {
            let next = match (a.peek(), b.peek()) {
                (Some(&(ta, _)), Some(&tb)) if tb < ta => b.next().map(|t| (t, 1)),
                (Some(_), _) => a.next(),
                (None, Some(_)) => b.next().map(|t| (t, 1)),
                (None, None) => break,
            };
            if let Some((t, c)) = next {
                match merged.last_mut() {
                    Some((lt, lc)) if *lt == t => *lc += c,
                    _ => merged.push((t, c)),
                }
            }
        }
        self.pairs = merged;
        self.pending = Vec::new();
    }
}

impl IndexBuilder {
    /// Starts an index over the frame slots of `counts`, grouped into locations as `params`
    /// says.
    pub fn new(
        counts: &TraversalCounts,
        timestamps: Option<&Timestamps>,
        params: &IndexParams,
    ) -> Result<IndexBuilder> {
        params.validate()?;
        let groups = group_frames(counts, timestamps, params.location, &params.order)?;
        if groups.spans.is_empty() {
            return Err(Error::NoLocations(format!("{counts:?}")));
        }
        let mut level_mask = [params.levels.is_empty(); 256];
        for &l in &params.levels {
            level_mask[usize::from(l)] = true;
        }
        let n = groups.spans.len();
        Ok(IndexBuilder {
            groups,
            counts: counts.clone(),
            requested: params.channels.clone(),
            params_levels: params.levels.clone(),
            level_mask,
            levels_seen: [false; 256],
            seen: Vec::new(),
            locations: (0..n).map(|_| LocationTerms::default()).collect(),
            touched: Vec::new(),
        })
    }

    /// The channel id of a row's channel in the terms being built, or `None` when the channel
    /// is not counted.
    fn channel_id(&mut self, channel: &str) -> Result<Option<u8>> {
        // Words come grouped by channel or cycling through a few: check the last ones first.
        let pos = match self.seen.iter().rposition(|c| c == channel) {
            Some(p) => p,
            None => {
                self.seen.push(channel.to_owned());
                if self.seen.len() > 256 {
                    return Err(Error::TooManyChannels(self.seen.len()));
                }
                self.seen.len() - 1
            }
        };
        if self.requested.is_empty() {
            return Ok(Some(pos as u8));
        }
        Ok(self
            .requested
            .iter()
            .position(|c| c == channel)
            .map(|p| p as u8))
    }

    /// Counts the terms of some more words.
    pub fn add(&mut self, words: &[WordRow]) -> Result<()> {
        for w in words {
            let Some(ch) = self.channel_id(&w.channel)? else {
                continue;
            };
            let frame_group = self
                .groups
                .frames_of(&w.traversal, "reference", &self.counts)?;
            let loc = group_at(frame_group, &w.traversal, w.frame_index, "reference")?;
            if w.path.len() > 255 {
                return Err(Error::PathTooDeep {
                    traversal: w.traversal.clone(),
                    frame: w.frame_index,
                    keypoint: w.keypoint,
                    channel: w.channel.clone(),
                    depth: w.path.len(),
                });
            }
            self.levels_seen[1..=w.path.len()].fill(true);
            let terms = &mut self.locations[loc as usize];
            if terms.pending.is_empty() {
                self.touched.push(loc);
            }
            for (k, &id) in w.path.iter().enumerate() {
                let level = k + 1;
                if self.level_mask[level] {
                    terms.pending.push(Term::new(ch, level as u8, id).0);
                }
            }
        }
        // Merge what this piece added, so memory follows distinct terms, not occurrences.
        let mut touched = std::mem::take(&mut self.touched);
        touched.sort_unstable();
        touched.dedup();
        let mut slots: Vec<&mut LocationTerms> = Vec::with_capacity(touched.len());
        let mut rest: &mut [LocationTerms] = &mut self.locations;
        let mut base = 0usize;
        for &j in &touched {
            let (head, tail) = std::mem::take(&mut rest).split_at_mut(j as usize - base + 1);
            if let Some(slot) = head.last_mut() {
                slots.push(slot);
            }
            rest = tail;
            base = j as usize + 1;
        }
        slots.into_par_iter().for_each(|t| t.compact());
        Ok(())
    }

    /// The index of every word added.
    pub fn finish(self) -> Result<TfidfIndex> {
        let mut found: Vec<&str> = self.seen.iter().map(String::as_str).collect();
        found.sort_unstable();
        let channels: Vec<String> = if self.requested.is_empty() {
            found.iter().map(|s| (*s).to_owned()).collect()
        } else {
            if let Some(c) = self.requested.iter().find(|c| !found.contains(&c.as_str())) {
                return Err(Error::ChannelMissing {
                    channel: c.clone(),
                    found: names(
                        found
                            .iter()
                            .map(|s| (*s).to_owned())
                            .collect::<Vec<_>>()
                            .iter(),
                    ),
                });
            }
            self.requested.clone()
        };
        // Terms were built with channels in order of appearance; re-encode them in the final
        // order (sorted names), which changes their order within a location.
        let remap: Option<Vec<u8>> = self.requested.is_empty().then(|| {
            self.seen
                .iter()
                .map(|c| channels.iter().position(|x| x == c).unwrap_or(0) as u8)
                .collect()
        });
        let n = self.locations.len();
        let lists: Vec<Vec<(u64, u32)>> = self
            .locations
            .into_par_iter()
            .map(|mut t| {
                t.compact();
                let mut pairs = t.pairs;
                if let Some(remap) = &remap {
                    for (term, _) in &mut pairs {
                        let old = Term(*term);
                        *term =
                            Term::new(remap[usize::from(old.channel())], old.level(), old.id()).0;
                    }
                    pairs.sort_unstable_by_key(|&(term, _)| term);
                }
                pairs
            })
            .collect();
        let total: usize = lists.iter().map(Vec::len).sum();
        let mut loc_off = Vec::with_capacity(n + 1);
        let mut loc_terms = Vec::with_capacity(total);
        let mut loc_freq = Vec::with_capacity(total);
        loc_off.push(0);
        for list in lists {
            for (t, c) in list {
                loc_terms.push(t);
                loc_freq.push(c);
            }
            loc_off.push(loc_terms.len());
        }
        let levels = chosen_levels(&self.params_levels, &self.levels_seen)?;
        Ok(finish(
            channels,
            levels,
            self.groups.spans,
            self.groups.images,
            loc_off,
            loc_terms,
            loc_freq,
        ))
    }
}

/// The levels that count as terms: those asked for, each of which must occur in the words
/// (a level that is not there gives no terms, and every score 0), or every level seen.
fn chosen_levels(asked: &[u8], seen: &[bool; 256]) -> Result<Vec<u8>> {
    let present: Vec<u8> = (1..=255u8).filter(|&l| seen[usize::from(l)]).collect();
    if asked.is_empty() {
        return Ok(present);
    }
    if let Some(&level) = asked.iter().find(|&&l| !seen[usize::from(l)]) {
        return Err(Error::LevelMissing {
            level,
            found: match (present.first(), present.last()) {
                (Some(a), Some(b)) => format!("{a}..={b}"),
                _ => "none (there are no words)".to_owned(),
            },
        });
    }
    let mut l = asked.to_vec();
    l.sort_unstable();
    l.dedup();
    Ok(l)
}

/// Everything that follows from the forward lists (`loc_terms` ascending per location).
fn finish(
    channels: Vec<String>,
    levels: Vec<u8>,
    spans: Vec<LocationSpan>,
    images: Vec<u32>,
    loc_off: Vec<usize>,
    loc_terms: Vec<u64>,
    loc_freq: Vec<u32>,
) -> TfidfIndex {
    let n = spans.len();
    // Dictionary and document frequencies: each location lists a term once, so the number of
    // copies of a term in the concatenated forward lists is n_i.
    let mut all = loc_terms.clone();
    all.par_sort_unstable();
    let mut terms = Vec::new();
    let mut df = Vec::new();
    let mut k = 0;
    while k < all.len() {
        let t = all[k];
        let run = all[k..].iter().take_while(|&&x| x == t).count();
        terms.push(t);
        df.push(run as u32);
        k += run;
    }
    drop(all);
    let loc_term: Vec<u32> = loc_terms
        .par_iter()
        .map(|t| terms.binary_search(t).map_or(0, |i| i as u32))
        .collect();
    drop(loc_terms);
    let idf: Vec<f64> = df.iter().map(|&d| (n as f64 / f64::from(d)).ln()).collect();

    // Posting lists by counting sort: locations come out ascending.
    let mut post_off = vec![0usize; terms.len() + 1];
    for &t in &loc_term {
        post_off[t as usize + 1] += 1;
    }
    for t in 0..terms.len() {
        post_off[t + 1] += post_off[t];
    }
    let mut post_loc = vec![0u32; loc_term.len()];
    let mut post_freq = vec![0u32; loc_term.len()];
    let mut fill = post_off.clone();
    for j in 0..n {
        for k in loc_off[j]..loc_off[j + 1] {
            let slot = &mut fill[loc_term[k] as usize];
            post_loc[*slot] = j as u32;
            post_freq[*slot] = loc_freq[k];
            *slot += 1;
        }
    }

    let stats: Vec<(u32, f64, f64)> = (0..n)
        .into_par_iter()
        .map(|j| {
            let mut max = 0u32;
            let (mut l1, mut l2) = (0.0f64, 0.0f64);
            for k in loc_off[j]..loc_off[j + 1] {
                let f = loc_freq[k];
                let x = f64::from(f) * idf[loc_term[k] as usize];
                max = max.max(f);
                l1 += x;
                l2 += x * x;
            }
            (max, l1, l2.sqrt())
        })
        .collect();
    let max_freq = stats.iter().map(|s| s.0).collect();
    let inv_l1 = stats
        .iter()
        .map(|s| if s.1 > 0.0 { 1.0 / s.1 } else { 0.0 })
        .collect();
    let l1 = stats.iter().map(|s| s.1).collect();
    let l2 = stats.iter().map(|s| s.2).collect();
    let dense = build_dense(n, &df, &post_off, &post_loc, &post_freq);
    TfidfIndex {
        channels,
        levels,
        spans,
        images,
        terms,
        df,
        idf,
        loc_off,
        loc_term,
        loc_freq,
        post_off,
        post_loc,
        post_freq,
        max_freq,
        l1,
        l2,
        inv_l1,
        dense,
    }
}

fn build_dense(
    n: usize,
    df: &[u32],
    post_off: &[usize],
    post_loc: &[u32],
    post_freq: &[u32],
) -> Dense {
    let mut candidates: Vec<usize> = (0..df.len())
        .filter(|&t| df[t] as usize * DENSE_DIVISOR >= n)
        .filter(|&t| {
            post_freq[post_off[t]..post_off[t + 1]]
                .iter()
                .all(|&f| f <= 255)
        })
        .collect();
    // The most common terms first, should the budget not hold them all.
    candidates.sort_by_key(|&t| (std::cmp::Reverse(df[t]), t));
    candidates.truncate(DENSE_BUDGET_BYTES / n.max(1));
    candidates.sort_unstable();
    let mut col_of = vec![u32::MAX; df.len()];
    let mut cols = vec![0u8; candidates.len() * n];
    let mut fsum = vec![0u32; n];
    for (c, &t) in candidates.iter().enumerate() {
        col_of[t] = c as u32;
        let col = &mut cols[c * n..(c + 1) * n];
        for p in post_off[t]..post_off[t + 1] {
            let j = post_loc[p] as usize;
            col[j] = post_freq[p] as u8;
            fsum[j] += post_freq[p];
        }
    }
    let max_fsum = fsum.iter().copied().max().unwrap_or(0).max(1);
    let qmax = 65535 / max_fsum;
    if candidates.is_empty() || qmax < MIN_QUANTISATION_STEPS {
        return Dense::default();
    }
    Dense {
        col_of,
        cols,
        fsum: fsum.iter().map(|&f| f as f32).collect(),
        qmax,
    }
}

#[cfg(test)]
mod tests {
    //! The builder against the two-pass algorithm it replaced (kept here as the reference):
    //! same index, bit for bit, however the words are split.
    use std::collections::HashMap;

    use proptest::prelude::*;

    use super::*;
    use crate::Grouping;

    // ---- the original `TfidfIndex::build`, verbatim ----
    fn build_reference(
        words: &[WordRow],
        counts: &TraversalCounts,
        timestamps: Option<&Timestamps>,
        params: &IndexParams,
    ) -> Result<TfidfIndex> {
        params.validate()?;
        let groups = group_frames(counts, timestamps, params.location, &params.order)?;
        if groups.spans.is_empty() {
            return Err(Error::NoLocations(format!("{counts:?}")));
        }
        let n = groups.spans.len();

        let channels = resolve_channels(words, &params.channels)?;
        let channel_pos: HashMap<&str, u8> = channels
            .iter()
            .enumerate()
            .map(|(i, c)| (c.as_str(), i as u8))
            .collect();
        let mut level_mask = [params.levels.is_empty(); 256];
        for &l in &params.levels {
            level_mask[usize::from(l)] = true;
        }

        // Pass 1: each row's location and channel (u32::MAX: not used), and terms per location.
        let mut row_loc = vec![u32::MAX; words.len()];
        let mut row_channel = vec![0u8; words.len()];
        let mut per_loc = vec![0usize; n + 1];
        let mut levels_seen = [false; 256];
        let mut last: Option<(&str, &Vec<u32>)> = None;
        for (i, w) in words.iter().enumerate() {
            let Some(&ch) = channel_pos.get(w.channel.as_str()) else {
                continue;
            };
            let frame_group = match last {
                Some((t, g)) if t == w.traversal => g,
                _ => {
                    let g = groups.frame_group.get(&w.traversal).ok_or_else(|| {
                        Error::UnknownTraversal {
                            role: "reference",
                            traversal: w.traversal.clone(),
                            known: names(counts.keys()),
                        }
                    })?;
                    last = Some((w.traversal.as_str(), g));
                    g
                }
            };
            let &loc =
                frame_group
                    .get(w.frame_index as usize)
                    .ok_or_else(|| Error::FrameOutOfRange {
                        role: "reference",
                        traversal: w.traversal.clone(),
                        frame: w.frame_index,
                        count: frame_group.len() as u32,
                    })?;
            if w.path.len() > 255 {
                return Err(Error::PathTooDeep {
                    traversal: w.traversal.clone(),
                    frame: w.frame_index,
                    keypoint: w.keypoint,
                    channel: w.channel.clone(),
                    depth: w.path.len(),
                });
            }
            let used = (1..=w.path.len()).filter(|&l| level_mask[l]).count();
            levels_seen[1..=w.path.len()].fill(true);
            row_loc[i] = loc;
            row_channel[i] = ch;
            per_loc[loc as usize + 1] += used;
        }
        for j in 0..n {
            per_loc[j + 1] += per_loc[j];
        }

        // Pass 2: every term occurrence into its location's slot.
        let mut occ = vec![0u64; per_loc[n]];
        let mut fill = per_loc.clone();
        for (i, w) in words.iter().enumerate() {
            let loc = row_loc[i];
            if loc == u32::MAX {
                continue;
            }
            let slot = &mut fill[loc as usize];
            for (k, &id) in w.path.iter().enumerate() {
                let level = k + 1;
                if level_mask[level] {
                    occ[*slot] = Term::new(row_channel[i], level as u8, id).0;
                    *slot += 1;
                }
            }
        }
        drop(row_loc);
        drop(row_channel);
        let occ_slices = split_by_offsets(&mut occ, &per_loc);
        occ_slices.into_par_iter().for_each(|s| s.sort_unstable());

        // Run-length: (term, count) per location.
        let mut loc_off = Vec::with_capacity(n + 1);
        let mut loc_terms = Vec::new();
        let mut loc_freq = Vec::new();
        loc_off.push(0);
        for j in 0..n {
            let occ = &occ[per_loc[j]..per_loc[j + 1]];
            let mut k = 0;
            while k < occ.len() {
                let t = occ[k];
                let run = occ[k..].iter().take_while(|&&x| x == t).count();
                loc_terms.push(t);
                loc_freq.push(run as u32);
                k += run;
            }
            loc_off.push(loc_terms.len());
        }
        drop(occ);

        let levels = chosen_levels(&params.levels, &levels_seen)?;
        Ok(finish(
            channels,
            levels,
            groups.spans,
            groups.images,
            loc_off,
            loc_terms,
            loc_freq,
        ))
    }

    fn resolve_channels(words: &[WordRow], requested: &[String]) -> Result<Vec<String>> {
        let mut found: Vec<&str> = Vec::new();
        for w in words {
            // Words come grouped by channel or cycling through a few: check the last ones first.
            if !found.iter().rev().any(|c| *c == w.channel) {
                found.push(&w.channel);
                if found.len() > 256 {
                    return Err(Error::TooManyChannels(found.len()));
                }
            }
        }
        found.sort_unstable();
        if requested.is_empty() {
            return Ok(found.into_iter().map(str::to_owned).collect());
        }
        if let Some(c) = requested.iter().find(|c| !found.contains(&c.as_str())) {
            return Err(Error::ChannelMissing {
                channel: c.clone(),
                found: names(
                    found
                        .iter()
                        .map(|s| (*s).to_owned())
                        .collect::<Vec<_>>()
                        .iter(),
                ),
            });
        }
        Ok(requested.to_vec())
    }

    fn split_by_offsets<'a, T>(mut data: &'a mut [T], offsets: &[usize]) -> Vec<&'a mut [T]> {
        let mut out = Vec::with_capacity(offsets.len().saturating_sub(1));
        for w in offsets.windows(2) {
            let (head, tail) = std::mem::take(&mut data).split_at_mut(w[1] - w[0]);
            out.push(head);
            data = tail;
        }
        out
    }

    fn words_strategy() -> impl Strategy<Value = (Vec<WordRow>, TraversalCounts)> {
        let row = (
            0usize..3,
            0u32..12,
            0usize..4,
            prop::collection::vec(0u32..6, 0..5),
        );
        prop::collection::vec(row, 0..300).prop_map(|rows| {
            let traversals = ["a", "b", "c"];
            let channels = ["colour", "edge", "texture", "sift"];
            let words = rows
                .into_iter()
                .enumerate()
                .map(|(i, (t, f, c, path))| WordRow {
                    traversal: traversals[t].to_owned(),
                    frame_index: f,
                    keypoint: i as u32,
                    channel: channels[c].to_owned(),
                    path,
                })
                .collect();
            let counts: TraversalCounts = [
                ("a".to_owned(), 12),
                ("b".to_owned(), 12),
                ("c".to_owned(), 12),
            ]
            .into();
            (words, counts)
        })
    }

    fn params_strategy() -> impl Strategy<Value = IndexParams> {
        (
            prop_oneof![
                Just(Grouping::Image),
                Just(Grouping::Group),
                (1u32..5).prop_map(Grouping::Window)
            ],
            prop_oneof![Just(vec![]), Just(vec![2u8]), Just(vec![3u8, 1])],
            prop_oneof![
                Just(vec![]),
                Just(vec!["edge".to_owned()]),
                Just(vec!["texture".to_owned(), "colour".to_owned()])
            ],
        )
            .prop_map(|(location, levels, channels)| IndexParams {
                location,
                levels,
                channels,
                ..IndexParams::default()
            })
    }

    fn same(a: &TfidfIndex, b: &TfidfIndex) -> bool {
        a.to_rows() == b.to_rows()
            && a.channels == b.channels
            && a.levels == b.levels
            && a.terms == b.terms
            && a.post_loc == b.post_loc
            && a.post_freq == b.post_freq
    }

    proptest! {
        #[test]
        fn the_builder_in_any_pieces_is_the_two_pass_build(
            (words, counts) in words_strategy(),
            params in params_strategy(),
            cuts in prop::collection::vec(0usize..300, 0..6),
        ) {
            let reference = build_reference(&words, &counts, None, &params);
            let mut cuts: Vec<usize> = cuts.into_iter().filter(|&c| c <= words.len()).collect();
            cuts.push(0);
            cuts.push(words.len());
            cuts.sort_unstable();
            let pieces = IndexBuilder::new(&counts, None, &params).and_then(|mut b| {
                for w in cuts.windows(2) {
                    b.add(&words[w[0]..w[1]])?;
                }
                b.finish()
            });
            match (reference, pieces) {
                (Ok(a), Ok(b)) => prop_assert!(same(&a, &b)),
                (Err(a), Err(b)) => prop_assert_eq!(a.to_string(), b.to_string()),
                (a, b) => prop_assert!(false, "reference {:?}, builder {:?}", a.map(|_| ()), b.map(|_| ())),
            }
        }
    }

    #[test]
    fn synthetic_words_give_the_same_index_in_batches_of_a_table() {
        let p = crate::synthetic::SyntheticParams {
            places: 400,
            ..Default::default()
        };
        let words = crate::synthetic::Synthetic::new(&p).traversal("map", 0.3, 1);
        let counts: TraversalCounts = [("map".to_owned(), 400)].into();
        let params = IndexParams::default();
        let reference = build_reference(&words, &counts, None, &params).unwrap();
        let mut b = IndexBuilder::new(&counts, None, &params).unwrap();
        for chunk in words.chunks(8192) {
            b.add(chunk).unwrap();
        }
        assert!(same(&reference, &b.finish().unwrap()));
    }
}
