//! The clustering stage: per-channel hierarchical vocabularies and the visual words of
//! descriptors (thesis §2.2).
//!
//! SeeAsYou passes every keypoint through colour, edge and texture channels, and "in each of
//! these three channels an unsupervised clustering algorithm is applied to generate
//! hierarchical categories of features"; the hierarchical cluster labels of the descriptors are
//! the features LA-R and LA-RC compare with TF-IDF "at varied levels of granularity" (thesis
//! §2.2, eq. 3.3). This crate trains that clustering and labels descriptors with it:
//!
//! - [`Method::Tree`]: hierarchical k-means, the vocabulary tree of Nistér & Stewénius (2006)
//!   as DBoW2 builds it. Each node's descriptors are clustered into at most k children, down
//!   to depth L; a label path is the sequence of nodes reached by greedy nearest-centroid
//!   descent. Node ids are breadth-first (see [Node ids](crate#node-ids)).
//! - [`Method::Residual`]: the thalamocortical clustering SeeAsYou used (Rodriguez, Whitson &
//!   Granger 2004): cluster all descriptors into k, subtract each one's winning centroid,
//!   cluster the residuals with one global set of k centroids per level, and so on; the label
//!   path is the sequence of winners, and the term id at level l is the winners' path as a
//!   base-k number (`larc_schemas::words`).
//!
//! Both are made of one k-means routine (k-means++ seeding on a seeded subsample, Lloyd
//! iterations under a hard cap and a convergence tolerance, empty clusters re-seeded at the
//! farthest point or dropped). It always terminates, whatever the data (duplicates,
//! all-identical rows, fewer distinct rows than k); NaN and infinities are rejected up front.
//!
//! **Determinism.** Same descriptors and [`Params`] give bit-identical vocabularies and words
//! for any rayon thread count: work is split into chunks whose size depends only on the data,
//! float sums are accumulated per chunk and added in chunk order, every random choice comes
//! from a SplitMix64 seeded by `seed`, the channel and the node, and parallel results are
//! collected in order.
//!
//! **Memory.** Training works on a channel's flat row-major `&[f32]` (`n × dim`) and never
//! copies it: a tree node is a run of a row-index permutation, a residual is recomputed from
//! the data and the winners. Extra memory is about 16 bytes per descriptor (tree) or 8 bytes
//! plus 4 per level (residual), plus the vocabulary.
//!
//! # Node ids
//!
//! Tree: root 0 (level 0, no centroid), then breadth-first: the children of node 0, then of
//! node 1, …, each node's children consecutive. A node is split only if it holds at least
//! `max(k, min_split)` descriptors and two distinct ones, so a path may end before level L at
//! a leaf; the root is always split. Residual: centroid `j` of level `l` is node
//! `(l − 1)·k + j`, with no parent; the path at level `l` is `w1·k^(l-1) + … + wl`.
//!
//! # Use
//!
//! [`train`] a `descriptors` table (or [`train_channel`] on flat data), write
//! [`Vocabulary::to_rows`] with `larc_schemas::vocabulary::to_batch` and record `method`, `k`,
//! `depth` and `seed` from [`Params`] as `larc.method`, `larc.k`, `larc.depth`, `larc.seed`;
//! read it back with [`Vocabulary::from_rows`], then [`Vocabulary::assign`] (or
//! [`assign_channel`]) gives the `words` table.

mod distance;
mod error;
mod kmeans;
mod params;
mod progress;
mod residual;
mod rng;
mod tree;
mod vocabulary;

pub use distance::squared_distance;
pub use error::{Error, Result};
pub use params::{Method, Params};
pub use progress::{Progress, no_progress};
pub use vocabulary::{ChannelVocabulary, Paths, Vocabulary, assign_channel, train, train_channel};
