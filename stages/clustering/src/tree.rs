//! The vocabulary tree: hierarchical k-means (Nistér & Stewénius 2006, as DBoW2 builds it).
//!
//! The root holds every descriptor of the channel; each node is clustered by [`kmeans`] into at
//! most k children, level by level down to the depth. Within a level the nodes are trained in
//! parallel (and the big ones are parallel inside, over chunks of descriptors), then numbered
//! sequentially, so the result does not depend on scheduling.
//!
//! **Node ids are breadth-first**: the root is 0, then the children of node 0, then the
//! children of node 1, …; the children of one node have consecutive ids in the order k-means
//! returned them. A node is split when it holds at least `max(k, min_split)` descriptors and at
//! least two distinct ones; otherwise it stays a leaf, and paths through it end there. The root
//! is always split (possibly into a single child, when every descriptor is the same), so every
//! path has at least one label and the table records the channel's dimension.
//!
//! Training never copies descriptors: a permutation of row indices is partitioned stably as the
//! nodes are split, so each node's rows are a contiguous, ascending run of indices.

use std::collections::{BTreeMap, VecDeque};

use larc_schemas::vocabulary::VocabularyNode;
use rayon::prelude::*;

use crate::Params;
use crate::distance::nearest;
use crate::error::{Error, Result};
use crate::kmeans::{Rows, Settings, kmeans};
use crate::progress::Reporter;
use crate::rng::derive_seed;

/// The deepest tree read from a table (label paths store their length in a byte; training
/// itself is bounded far lower by 32-bit node ids).
const MAX_DEPTH: u32 = 64;

/// A trained or loaded tree, nodes in breadth-first order with consecutive children.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Tree {
    pub dim: usize,
    pub nodes: Vec<Node>,
    /// `nodes.len() × dim`; the root's row is zeros and never used.
    pub centroids: Vec<f32>,
}

#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Node {
    /// The id in the `vocabulary` table (equal to the index for a trained tree).
    pub id: u32,
    /// Index of the parent.
    pub parent: Option<u32>,
    pub level: u32,
    pub count: u64,
    /// Index of the first child; the children are `first_child..first_child + children`.
    pub first_child: u32,
    pub children: u32,
}

/// A node's rows: indices into a channel's flat data.
struct Subset<'a> {
    data: &'a [f32],
    dim: usize,
    idx: &'a [u32],
}

impl Rows for Subset<'_> {
    fn len(&self) -> usize {
        self.idx.len()
    }
    fn dim(&self) -> usize {
        self.dim
    }
    fn row<'a>(&'a self, i: usize, _buf: &'a mut [f32]) -> &'a [f32] {
        let start = self.idx[i] as usize * self.dim;
        &self.data[start..start + self.dim]
    }
}

/// Trains the tree of one channel. `data` holds `n >= k` finite rows of `dim` values and
/// `params` are valid (checked by the caller).
pub(crate) fn train(
    channel: &str,
    data: &[f32],
    dim: usize,
    params: &Params,
    reporter: &Reporter<'_>,
) -> Tree {
    let n = data.len() / dim;
    let settings = Settings {
        k: params.k as usize,
        max_iter: params.max_iter,
        tolerance: params.tolerance,
        seed_sample: params.seed_sample as usize,
    };
    let threshold = params.split_threshold();
    let mut idx: Vec<u32> = (0..n as u32).collect();
    let mut nodes = vec![Node {
        id: 0,
        parent: None,
        level: 0,
        count: n as u64,
        first_child: 0,
        children: 0,
    }];
    let mut centroids = vec![0.0f32; dim];
    // (node index, start, end) of the nodes to split at this level, in id order.
    let mut frontier: Vec<(usize, usize, usize)> = vec![(0, 0, n)];
    for level in 1..=params.depth {
        // Hand each frontier node its own run of the index permutation.
        let mut jobs: Vec<(usize, &mut [u32])> = Vec::with_capacity(frontier.len());
        let mut rest: &mut [u32] = &mut idx;
        let mut offset = 0;
        for &(node, start, end) in &frontier {
            let (_, tail) = std::mem::take(&mut rest).split_at_mut(start - offset);
            let (mine, tail) = tail.split_at_mut(end - start);
            rest = tail;
            offset = end;
            jobs.push((node, mine));
        }
        let remaining = u64::from(params.depth - level + 1);
        let results: Vec<Option<(Vec<f32>, Vec<u64>)>> = jobs
            .into_par_iter()
            .map(|(node, slice)| {
                let size = slice.len() as u64;
                if node != 0 && slice.len() < threshold {
                    reporter.add(level, remaining * size);
                    return None;
                }
                let rows = Subset {
                    data,
                    dim,
                    idx: slice,
                };
                let c = kmeans(
                    &rows,
                    &settings,
                    derive_seed(params.seed, channel, node as u64),
                );
                if node != 0 && c.len() < 2 {
                    reporter.add(level, remaining * size);
                    return None;
                }
                stable_partition(slice, &c.labels, &c.counts);
                reporter.add(level, size);
                Some((c.centroids, c.counts))
            })
            .collect();
        let mut next = Vec::new();
        for (&(node, start, _), result) in frontier.iter().zip(results) {
            let Some((cents, counts)) = result else {
                continue;
            };
            let first = nodes.len();
            nodes[node].first_child = first as u32;
            nodes[node].children = counts.len() as u32;
            let mut s = start;
            for (j, &count) in counts.iter().enumerate() {
                nodes.push(Node {
                    id: (first + j) as u32,
                    parent: Some(node as u32),
                    level,
                    count,
                    first_child: 0,
                    children: 0,
                });
                next.push((first + j, s, s + count as usize));
                s += count as usize;
            }
            centroids.extend_from_slice(&cents);
        }
        frontier = next;
    }
    Tree {
        dim,
        nodes,
        centroids,
    }
}

/// Reorders `slice` so that rows of cluster 0 come first, then cluster 1, …, each in their
/// original (ascending) order.
fn stable_partition(slice: &mut [u32], labels: &[u32], counts: &[u64]) {
    let mut pos = Vec::with_capacity(counts.len());
    let mut acc = 0usize;
    for &c in counts {
        pos.push(acc);
        acc += c as usize;
    }
    let mut out = vec![0u32; slice.len()];
    for (&i, &l) in slice.iter().zip(labels) {
        let p = &mut pos[l as usize];
        out[*p] = i;
        *p += 1;
    }
    slice.copy_from_slice(&out);
}

impl Tree {
    /// The deepest level.
    pub(crate) fn depth(&self) -> u32 {
        self.nodes.iter().map(|n| n.level).max().unwrap_or(0)
    }

    /// Greedy descent (thesis §2.2: one label per level): at every node the nearest child,
    /// until a leaf or `out` is full. Writes the node ids into `out` and returns how many.
    #[inline]
    pub(crate) fn path_into(&self, x: &[f32], out: &mut [u32]) -> usize {
        let dim = self.dim;
        let mut node = 0usize;
        let mut len = 0;
        while len < out.len() {
            let Some(n) = self.nodes.get(node) else { break };
            if n.children == 0 {
                break;
            }
            let first = n.first_child as usize;
            let children = &self.centroids[first * dim..(first + n.children as usize) * dim];
            node = first + nearest(x, children, dim).0;
            out[len] = self.nodes[node].id;
            len += 1;
        }
        len
    }

    /// The table rows, by node id.
    pub(crate) fn to_rows(&self, channel: &str) -> Vec<VocabularyNode> {
        let mut rows: Vec<VocabularyNode> = self
            .nodes
            .iter()
            .enumerate()
            .map(|(i, n)| VocabularyNode {
                channel: channel.to_owned(),
                node: n.id,
                parent: n.parent.map(|p| self.nodes[p as usize].id),
                level: n.level,
                centroid: if i == 0 {
                    Vec::new()
                } else {
                    self.centroids[i * self.dim..(i + 1) * self.dim].to_vec()
                },
                count: n.count,
                leaf: n.children == 0,
            })
            .collect();
        rows.sort_by_key(|r| r.node);
        rows
    }

    /// Rebuilds a tree from one channel's rows, checking that they form one: unique ids, one
    /// root at level 0 without a centroid, every other node's parent present and one level up,
    /// at most k children per node, `leaf` set exactly on nodes without children, one centroid
    /// length. Children are ordered by id (the order training gave them).
    pub(crate) fn from_rows(channel: &str, rows: &[&VocabularyNode], k: u32) -> Result<Tree> {
        let by_id = rows_by_id(channel, rows)?;
        let root = find_root(channel, &by_id)?;
        let (children, dim) = link_children(channel, &by_id, root)?;
        check_shape(channel, &by_id, &children, k)?;
        let (nodes, centroids) = breadth_first(&by_id, &children, root, dim);
        if nodes.len() != by_id.len() {
            return Err(Error::vocabulary(
                channel,
                None,
                format!(
                    "{} nodes are not reachable from the root",
                    by_id.len() - nodes.len()
                ),
            ));
        }
        Ok(Tree {
            dim,
            nodes,
            centroids,
        })
    }
}

/// A channel's rows by node id, refusing an id that appears twice.
fn rows_by_id<'a>(
    channel: &str,
    rows: &[&'a VocabularyNode],
) -> Result<BTreeMap<u32, &'a VocabularyNode>> {
    let mut by_id: BTreeMap<u32, &VocabularyNode> = BTreeMap::new();
    for r in rows {
        if by_id.insert(r.node, r).is_some() {
            return Err(Error::vocabulary(
                channel,
                Some(r.node),
                "the node id appears twice",
            ));
        }
    }
    Ok(by_id)
}

/// The one node without a parent, which must be at level 0 without a centroid.
fn find_root(channel: &str, by_id: &BTreeMap<u32, &VocabularyNode>) -> Result<u32> {
    let fail = |node: Option<u32>, problem: String| Err(Error::vocabulary(channel, node, problem));
    let roots: Vec<u32> = by_id
        .values()
        .filter(|r| r.parent.is_none())
        .map(|r| r.node)
        .collect();
    let root = match roots.as_slice() {
        [root] => *root,
        [] => {
            return fail(
                None,
                "no root: a tree needs one node without a parent at level 0".into(),
            );
        }
        [a, b, ..] => {
            return fail(
                Some(*b),
                format!(
                    "node {a} and node {b} both have no parent; a tree has one root (did you mean --method residual?)"
                ),
            );
        }
    };
    let root_row = by_id[&root];
    if root_row.level != 0 || !root_row.centroid.is_empty() {
        return fail(
            Some(root),
            format!(
                "the root must be at level 0 with an empty centroid, found level {} with {} values",
                root_row.level,
                root_row.centroid.len()
            ),
        );
    }
    Ok(root)
}

/// Every node's children (ascending ids) and the centroid length, checking that each parent
/// is present one level up and that all centroids have one length.
fn link_children(
    channel: &str,
    by_id: &BTreeMap<u32, &VocabularyNode>,
    root: u32,
) -> Result<(BTreeMap<u32, Vec<u32>>, usize)> {
    let fail = |node: Option<u32>, problem: String| Err(Error::vocabulary(channel, node, problem));
    let mut children: BTreeMap<u32, Vec<u32>> = BTreeMap::new();
    let mut dim: Option<(u32, usize)> = None;
    for (&id, r) in by_id {
        let Some(parent) = r.parent else { continue };
        let Some(p) = by_id.get(&parent) else {
            return fail(Some(id), format!("parent {parent} is not in the table"));
        };
        if r.level != p.level + 1 {
            return fail(
                Some(id),
                format!(
                    "level {} under parent {parent} at level {}; a child is one level below its parent",
                    r.level, p.level
                ),
            );
        }
        match dim {
            None if r.centroid.is_empty() => {
                return fail(Some(id), "the centroid is empty".into());
            }
            None => dim = Some((id, r.centroid.len())),
            Some((first, d)) if d != r.centroid.len() => {
                return fail(
                    Some(id),
                    format!(
                        "centroid has {} values but node {first}'s has {d}; all centroids of a channel have one length",
                        r.centroid.len()
                    ),
                );
            }
            Some(_) => {}
        }
        children.entry(parent).or_default().push(id);
    }
    let Some((_, dim)) = dim else {
        return fail(Some(root), "the root has no children".into());
    };
    Ok((children, dim))
}

/// Refuses trees deeper than [`MAX_DEPTH`], nodes with more than k children, and `leaf` marks
/// that disagree with the children.
fn check_shape(
    channel: &str,
    by_id: &BTreeMap<u32, &VocabularyNode>,
    children: &BTreeMap<u32, Vec<u32>>,
    k: u32,
) -> Result<()> {
    let fail = |node: Option<u32>, problem: String| Err(Error::vocabulary(channel, node, problem));
    let depth = by_id.values().map(|r| r.level).max().unwrap_or(0);
    if depth > MAX_DEPTH {
        return fail(
            None,
            format!("{depth} levels; at most {MAX_DEPTH} are supported"),
        );
    }
    for (&id, r) in by_id {
        let n = children.get(&id).map_or(0, Vec::len);
        if n > k as usize {
            return fail(Some(id), format!("{n} children but k = {k}"));
        }
        if r.leaf != (n == 0) {
            return fail(
                Some(id),
                format!("marked leaf = {} but it has {n} children", r.leaf),
            );
        }
    }
    Ok(())
}

/// The nodes reachable from the root in breadth-first layout with consecutive children, and
/// their centroids (zeros for the root).
fn breadth_first(
    by_id: &BTreeMap<u32, &VocabularyNode>,
    children: &BTreeMap<u32, Vec<u32>>,
    root: u32,
    dim: usize,
) -> (Vec<Node>, Vec<f32>) {
    let mut nodes = Vec::with_capacity(by_id.len());
    let mut centroids = Vec::with_capacity(by_id.len() * dim);
    let mut queue = VecDeque::from([(root, None::<u32>)]);
    while let Some((id, parent)) = queue.pop_front() {
        let r = by_id[&id];
        let index = nodes.len() as u32;
        if let Some(p) = parent {
            let p: &mut Node = &mut nodes[p as usize];
            if p.children == 0 {
                p.first_child = index;
            }
            p.children += 1;
        }
        nodes.push(Node {
            id,
            parent,
            level: r.level,
            count: r.count,
            first_child: 0,
            children: 0,
        });
        if r.centroid.is_empty() {
            centroids.extend(std::iter::repeat_n(0.0, dim));
        } else {
            centroids.extend_from_slice(&r.centroid);
        }
        for &c in children.get(&id).map_or(&[][..], Vec::as_slice) {
            queue.push_back((c, Some(index)));
        }
    }
    (nodes, centroids)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stable_partition_keeps_order_within_clusters() {
        let mut s = [10, 11, 12, 13, 14];
        stable_partition(&mut s, &[1, 0, 1, 2, 0], &[2, 2, 1]);
        assert_eq!(s, [11, 14, 10, 12, 13]);
    }
}
