//! Residual clustering: the thalamocortical model SeeAsYou used (Rodriguez, Whitson & Granger
//! 2004; thesis §2.2).
//!
//! Level 1 clusters all descriptors into k; each descriptor's winning centroid is subtracted,
//! and level 2 clusters the residuals (one global set of centroids, not one per parent), and so
//! on: the coarse category first, then what is left of the descriptor. The label path is the
//! sequence of winners `w1, w2, …` (0-based). The term id at level `l` is the winners' path as a
//! base-k number of `l` digits, `w1·k^(l-1) + … + wl` (see `larc_schemas::words`): it is unique
//! among paths of the same length, and a term is (channel, level, id), so terms of different
//! levels never collide.
//!
//! Residuals are never stored: a descriptor's residual at level `l` is recomputed from the data
//! and its winners, subtracting level 1's centroid first, exactly as assignment does it, so
//! training and assignment see bit-identical residuals. Memory is the data plus one winner per
//! descriptor and level.
//!
//! A level whose residuals have fewer than k distinct values gets fewer centroids (at least
//! one); ids stay base-k with the digits that exist. In the `vocabulary` table the centroid `j`
//! of level `l` is node `(l − 1)·k + j`, without a parent, and `leaf` marks the last level.

use std::collections::BTreeMap;

use larc_schemas::vocabulary::VocabularyNode;

use crate::Params;
use crate::distance::nearest;
use crate::error::{Error, Result};
use crate::kmeans::{Rows, Settings, kmeans};
use crate::params::residual_id_bound;
use crate::progress::Reporter;
use crate::rng::derive_seed;

/// A trained or loaded residual chain.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Residual {
    pub dim: usize,
    /// The base of the term ids.
    pub k: u32,
    pub levels: Vec<Level>,
}

#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Level {
    /// `m × dim`, `1 <= m <= k`.
    pub centroids: Vec<f32>,
    pub counts: Vec<u64>,
}

/// The residuals of every descriptor after the levels trained so far.
struct ResidualRows<'a> {
    data: &'a [f32],
    dim: usize,
    levels: &'a [Level],
    winners: &'a [Vec<u32>],
}

impl Rows for ResidualRows<'_> {
    fn len(&self) -> usize {
        self.data.len() / self.dim
    }
    fn dim(&self) -> usize {
        self.dim
    }
    fn row<'a>(&'a self, i: usize, buf: &'a mut [f32]) -> &'a [f32] {
        let dim = self.dim;
        let x = &self.data[i * dim..(i + 1) * dim];
        if self.levels.is_empty() {
            return x;
        }
        buf.copy_from_slice(x);
        for (level, winners) in self.levels.iter().zip(self.winners) {
            let w = winners[i] as usize;
            subtract(buf, &level.centroids[w * dim..(w + 1) * dim]);
        }
        buf
    }
}

#[inline]
fn subtract(r: &mut [f32], c: &[f32]) {
    for (r, c) in r.iter_mut().zip(c) {
        *r -= *c;
    }
}

/// Trains the residual chain of one channel (`n >= k` finite rows, valid `params`).
pub(crate) fn train(
    channel: &str,
    data: &[f32],
    dim: usize,
    params: &Params,
    reporter: &Reporter<'_>,
) -> Residual {
    let n = data.len() / dim;
    let settings = Settings {
        k: params.k as usize,
        max_iter: params.max_iter,
        tolerance: params.tolerance,
        seed_sample: params.seed_sample as usize,
    };
    let mut levels: Vec<Level> = Vec::with_capacity(params.depth as usize);
    let mut winners: Vec<Vec<u32>> = Vec::with_capacity(params.depth as usize);
    for level in 1..=params.depth {
        let rows = ResidualRows {
            data,
            dim,
            levels: &levels,
            winners: &winners,
        };
        let c = kmeans(
            &rows,
            &settings,
            derive_seed(params.seed, channel, u64::from(level)),
        );
        levels.push(Level {
            centroids: c.centroids,
            counts: c.counts,
        });
        winners.push(c.labels);
        reporter.add(level, n as u64);
    }
    Residual {
        dim,
        k: params.k,
        levels,
    }
}

impl Residual {
    pub(crate) fn depth(&self) -> u32 {
        self.levels.len() as u32
    }

    /// At every level the nearest centroid to the current residual, then subtract it. Writes
    /// the base-k term ids into `out` (`depth()` long); `buf` is scratch of `dim` values.
    #[inline]
    pub(crate) fn path_into(&self, x: &[f32], buf: &mut [f32], out: &mut [u32]) -> usize {
        let dim = self.dim;
        buf.copy_from_slice(x);
        let mut id: u64 = 0;
        for (level, slot) in self.levels.iter().zip(out.iter_mut()) {
            let (w, _) = nearest(buf, &level.centroids, dim);
            id = id * u64::from(self.k) + w as u64;
            *slot = id as u32;
            subtract(buf, &level.centroids[w * dim..(w + 1) * dim]);
        }
        self.levels.len().min(out.len())
    }

    /// The table rows: level by level, centroid `j` of level `l` as node `(l − 1)·k + j`.
    pub(crate) fn to_rows(&self, channel: &str) -> Vec<VocabularyNode> {
        let depth = self.depth();
        let mut rows = Vec::new();
        for (l, level) in self.levels.iter().enumerate() {
            for (j, (c, &count)) in level
                .centroids
                .chunks_exact(self.dim)
                .zip(&level.counts)
                .enumerate()
            {
                rows.push(VocabularyNode {
                    channel: channel.to_owned(),
                    node: (l as u64 * u64::from(self.k) + j as u64) as u32,
                    parent: None,
                    level: l as u32 + 1,
                    centroid: c.to_vec(),
                    count,
                    leaf: l as u32 + 1 == depth,
                });
            }
        }
        rows
    }

    /// Rebuilds a chain from one channel's rows: no parents, levels `1..=L` each with
    /// centroids `0..m` (`m <= k`) numbered `(l − 1)·k + j`, one centroid length, `leaf` on
    /// level L only, and k^L term ids that fit in 32 bits.
    pub(crate) fn from_rows(channel: &str, rows: &[&VocabularyNode], k: u32) -> Result<Residual> {
        let fail =
            |node: Option<u32>, problem: String| Err(Error::vocabulary(channel, node, problem));
        let mut by_level: BTreeMap<u32, BTreeMap<u32, &VocabularyNode>> = BTreeMap::new();
        let mut dim: Option<(u32, usize)> = None;
        for r in rows {
            if let Some(p) = r.parent {
                return fail(
                    Some(r.node),
                    format!(
                        "has parent {p}, but residual centroids have none (did you mean --method tree?)"
                    ),
                );
            }
            if r.level == 0 {
                return fail(
                    Some(r.node),
                    "level 0: residual vocabularies have no root row (did you mean --method tree?)"
                        .into(),
                );
            }
            match dim {
                None if r.centroid.is_empty() => {
                    return fail(Some(r.node), "the centroid is empty".into());
                }
                None => dim = Some((r.node, r.centroid.len())),
                Some((first, d)) if d != r.centroid.len() => {
                    return fail(
                        Some(r.node),
                        format!(
                            "centroid has {} values but node {first}'s has {d}; all centroids of a channel have one length",
                            r.centroid.len()
                        ),
                    );
                }
                Some(_) => {}
            }
            let base = u64::from(r.level - 1) * u64::from(k);
            let node = u64::from(r.node);
            if node < base || node >= base + u64::from(k) {
                return fail(
                    Some(r.node),
                    format!(
                        "at level {} the node ids are (level − 1)·k + j with 0 <= j < k = {k}, i.e. {base}..{}",
                        r.level,
                        base + u64::from(k)
                    ),
                );
            }
            if by_level
                .entry(r.level)
                .or_default()
                .insert((node - base) as u32, r)
                .is_some()
            {
                return fail(Some(r.node), "the node id appears twice".into());
            }
        }
        let Some((_, dim)) = dim else {
            return fail(None, "no centroids".into());
        };
        let depth = by_level.len() as u32;
        if residual_id_bound(k, depth).is_none() {
            return fail(
                None,
                format!(
                    "{depth} levels with k = {k}: base-k term ids of {depth} digits do not fit in 32 bits"
                ),
            );
        }
        let mut levels = Vec::with_capacity(depth as usize);
        for (expected, (&level, centroids)) in (1..).zip(&by_level) {
            if level != expected {
                return fail(
                    None,
                    format!(
                        "level {expected} is missing (levels found: {:?})",
                        by_level.keys().collect::<Vec<_>>()
                    ),
                );
            }
            let mut l = Level {
                centroids: Vec::with_capacity(centroids.len() * dim),
                counts: Vec::with_capacity(centroids.len()),
            };
            for (expected_j, (&j, r)) in (0..).zip(centroids) {
                if j != expected_j {
                    return fail(
                        Some(r.node),
                        format!(
                            "centroid {j} of level {level} without centroid {expected_j}; the centroids of a level are numbered from 0 without gaps"
                        ),
                    );
                }
                if r.leaf != (level == depth) {
                    return fail(
                        Some(r.node),
                        format!(
                            "marked leaf = {} at level {level} of {depth}; only the last level is the leaf level",
                            r.leaf
                        ),
                    );
                }
                l.centroids.extend_from_slice(&r.centroid);
                l.counts.push(r.count);
            }
            levels.push(l);
        }
        Ok(Residual { dim, k, levels })
    }
}
