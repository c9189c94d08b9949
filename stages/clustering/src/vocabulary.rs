//! The public face of the stage: training, assignment, and the `vocabulary` table adapter.

use std::collections::BTreeMap;

use larc_schemas::descriptors::DescriptorRow;
use larc_schemas::vocabulary::VocabularyNode;
use larc_schemas::words::WordRow;
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::kmeans::chunk_len;
use crate::params::{Method, Params};
use crate::progress::{Progress, Reporter};
use crate::residual::{self, Residual};
use crate::tree::{self, Tree};

/// The clustering of one channel.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelVocabulary {
    channel: String,
    k: u32,
    model: Model,
}

#[derive(Clone, Debug, PartialEq)]
enum Model {
    Tree(Tree),
    Residual(Residual),
}

/// One vocabulary per channel, channels sorted by name.
#[derive(Clone, Debug, PartialEq)]
pub struct Vocabulary {
    method: Method,
    k: u32,
    channels: Vec<ChannelVocabulary>,
}

/// Label paths of a channel's descriptors, in descriptor order: `path[l-1]` is the term id at
/// level `l` (see [`larc_schemas::words`]). Stored flat, `depth` slots per descriptor.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Paths {
    depth: usize,
    ids: Vec<u32>,
    lens: Vec<u8>,
}

impl Paths {
    /// Number of descriptors.
    pub fn len(&self) -> usize {
        self.lens.len()
    }

    /// Whether there are no descriptors.
    pub fn is_empty(&self) -> bool {
        self.lens.is_empty()
    }

    /// The longest a path can be.
    pub fn depth(&self) -> usize {
        self.depth
    }

    /// The path of descriptor `i`.
    pub fn get(&self, i: usize) -> Option<&[u32]> {
        let len = usize::from(*self.lens.get(i)?);
        self.ids.get(i * self.depth..i * self.depth + len)
    }

    /// Every path, in descriptor order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = &[u32]> + '_ {
        self.ids
            .chunks_exact(self.depth)
            .zip(&self.lens)
            .map(|(ids, &len)| &ids[..usize::from(len)])
    }
}

/// Trains the vocabulary of one channel from its descriptors, `data` row-major (`n × dim`).
/// Rejects fewer than k descriptors, values that are not finite and data that is not
/// `n × dim`. Deterministic for `params.seed`, whatever the rayon thread count.
pub fn train_channel(
    channel: &str,
    data: &[f32],
    dim: usize,
    params: &Params,
    progress: &(dyn Fn(Progress<'_>) + Sync),
) -> Result<ChannelVocabulary> {
    params.validate()?;
    let n = rows_of(channel, data, dim)?;
    if n < params.k as usize {
        return Err(Error::TooFewDescriptors {
            channel: channel.to_owned(),
            found: n,
            k: params.k,
        });
    }
    if u32::try_from(n).is_err() {
        return Err(Error::TooManyDescriptors {
            channel: channel.to_owned(),
            found: n,
        });
    }
    check_finite(channel, data, dim, |i| format!("descriptor {i}"))?;
    let reporter = Reporter::new(channel, n as u64 * u64::from(params.depth), progress);
    let model = match params.method {
        Method::Tree => Model::Tree(tree::train(channel, data, dim, params, &reporter)),
        Method::Residual => Model::Residual(residual::train(channel, data, dim, params, &reporter)),
    };
    Ok(ChannelVocabulary {
        channel: channel.to_owned(),
        k: params.k,
        model,
    })
}

/// Trains one vocabulary per channel of a `descriptors` table, channels in name order. Each
/// channel's rows are gathered into one flat buffer while it trains (the only copy made).
pub fn train(
    rows: &[DescriptorRow],
    params: &Params,
    progress: &(dyn Fn(Progress<'_>) + Sync),
) -> Result<Vocabulary> {
    params.validate()?;
    if rows.is_empty() {
        return Err(Error::NoDescriptors);
    }
    let mut groups: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, r) in rows.iter().enumerate() {
        groups.entry(r.channel.as_str()).or_default().push(i);
    }
    let mut channels = Vec::with_capacity(groups.len());
    for (channel, members) in groups {
        let first = members[0];
        let dim = rows[first].values.len();
        for &i in &members {
            let r = &rows[i];
            if r.values.len() != dim {
                return Err(Error::MixedDimensions {
                    channel: channel.to_owned(),
                    row: i,
                    found: r.values.len(),
                    first_row: first,
                    expected: dim,
                });
            }
            if let Some((position, &value)) =
                r.values.iter().enumerate().find(|(_, v)| !v.is_finite())
            {
                return Err(Error::NotFinite {
                    channel: channel.to_owned(),
                    row: format!("row {i}"),
                    position,
                    value,
                });
            }
        }
        let mut data = Vec::with_capacity(members.len() * dim);
        for &i in &members {
            data.extend_from_slice(&rows[i].values);
        }
        channels.push(train_channel(channel, &data, dim, params, progress)?);
    }
    Ok(Vocabulary {
        method: params.method,
        k: params.k,
        channels,
    })
}

/// The label path of every descriptor of one channel (`data` row-major, `n × dim`): greedy
/// nearest centroid at every level (tree) or along the residual chain. Parallel over
/// descriptors; the result does not depend on the thread count.
pub fn assign_channel(vocabulary: &ChannelVocabulary, data: &[f32], dim: usize) -> Result<Paths> {
    let channel = vocabulary.channel.as_str();
    let n = rows_of(channel, data, dim)?;
    if dim != vocabulary.dim() {
        return Err(Error::DimensionMismatch {
            channel: channel.to_owned(),
            row: "every descriptor".to_owned(),
            found: dim,
            expected: vocabulary.dim(),
        });
    }
    check_finite(channel, data, dim, |i| format!("descriptor {i}"))?;
    let depth = (vocabulary.depth() as usize).max(1);
    let mut ids = vec![0u32; n * depth];
    let mut lens = vec![0u8; n];
    let chunk = chunk_len(n);
    ids.par_chunks_mut(chunk * depth)
        .zip(lens.par_chunks_mut(chunk))
        .zip(data.par_chunks(chunk * dim))
        .for_each(|((ids, lens), data)| {
            let mut buf = vec![0.0f32; dim];
            for ((out, len), x) in ids
                .chunks_exact_mut(depth)
                .zip(lens.iter_mut())
                .zip(data.chunks_exact(dim))
            {
                *len = vocabulary.path_into(x, &mut buf, out) as u8;
            }
        });
    Ok(Paths { depth, ids, lens })
}

/// `n` for `n × dim` data.
fn rows_of(channel: &str, data: &[f32], dim: usize) -> Result<usize> {
    if dim == 0 || !data.len().is_multiple_of(dim) {
        return Err(Error::BadShape {
            channel: channel.to_owned(),
            len: data.len(),
            dim,
        });
    }
    Ok(data.len() / dim)
}

/// The first value that is not finite, by descriptor then position.
fn check_finite(
    channel: &str,
    data: &[f32],
    dim: usize,
    row: impl Fn(usize) -> String,
) -> Result<()> {
    let bad = data
        .par_chunks(chunk_len(data.len()))
        .position_first(|c| c.iter().any(|v| !v.is_finite()));
    let Some(chunk) = bad else { return Ok(()) };
    let start = chunk * chunk_len(data.len());
    let Some(offset) = data[start..].iter().position(|v| !v.is_finite()) else {
        return Ok(());
    };
    let at = start + offset;
    Err(Error::NotFinite {
        channel: channel.to_owned(),
        row: row(at / dim),
        position: at % dim,
        value: data[at],
    })
}

impl ChannelVocabulary {
    /// The channel's name.
    pub fn channel(&self) -> &str {
        &self.channel
    }

    /// How it was trained.
    pub fn method(&self) -> Method {
        match self.model {
            Model::Tree(_) => Method::Tree,
            Model::Residual(_) => Method::Residual,
        }
    }

    /// The branching factor: most children per node (tree) or base of the term ids (residual).
    pub fn k(&self) -> u32 {
        self.k
    }

    /// Length of the descriptors (and centroids).
    pub fn dim(&self) -> usize {
        match &self.model {
            Model::Tree(t) => t.dim,
            Model::Residual(r) => r.dim,
        }
    }

    /// The deepest level; the longest a label path can be.
    pub fn depth(&self) -> u32 {
        match &self.model {
            Model::Tree(t) => t.depth(),
            Model::Residual(r) => r.depth(),
        }
    }

    /// Number of rows this channel has in the `vocabulary` table.
    pub fn node_count(&self) -> usize {
        match &self.model {
            Model::Tree(t) => t.nodes.len(),
            Model::Residual(r) => r.levels.iter().map(|l| l.counts.len()).sum(),
        }
    }

    /// The label path of one descriptor.
    pub fn path(&self, descriptor: &[f32]) -> Result<Vec<u32>> {
        if descriptor.len() != self.dim() {
            return Err(Error::DimensionMismatch {
                channel: self.channel.clone(),
                row: "the descriptor".to_owned(),
                found: descriptor.len(),
                expected: self.dim(),
            });
        }
        check_finite(&self.channel, descriptor, self.dim(), |_| {
            "the descriptor".to_owned()
        })?;
        let mut out = vec![0u32; self.depth() as usize];
        let mut buf = vec![0.0f32; self.dim()];
        let len = self.path_into(descriptor, &mut buf, &mut out);
        out.truncate(len);
        Ok(out)
    }

    #[inline]
    fn path_into(&self, x: &[f32], buf: &mut [f32], out: &mut [u32]) -> usize {
        match &self.model {
            Model::Tree(t) => t.path_into(x, out),
            Model::Residual(r) => r.path_into(x, buf, out),
        }
    }

    /// This channel's rows of the `vocabulary` table.
    pub fn to_rows(&self) -> Vec<VocabularyNode> {
        match &self.model {
            Model::Tree(t) => t.to_rows(&self.channel),
            Model::Residual(r) => r.to_rows(&self.channel),
        }
    }
}

impl Vocabulary {
    /// Puts separately trained channels together (for example from [`train_channel`]). They
    /// must share the method and k and have distinct names.
    pub fn from_channels(mut channels: Vec<ChannelVocabulary>) -> Result<Vocabulary> {
        channels.sort_by(|a, b| a.channel.cmp(&b.channel));
        let Some(first) = channels.first() else {
            return Err(Error::EmptyVocabulary);
        };
        let (method, k) = (first.method(), first.k);
        for pair in channels.windows(2) {
            if pair[0].channel == pair[1].channel {
                return Err(Error::vocabulary(
                    &pair[1].channel,
                    None,
                    "the channel is given twice",
                ));
            }
        }
        for c in &channels {
            if c.method() != method || c.k != k {
                return Err(Error::vocabulary(
                    &c.channel,
                    None,
                    format!(
                        "trained with method {} and k = {}, but channel `{}` with method {method} and k = {k}; one vocabulary has one method and k",
                        c.method(),
                        c.k,
                        first.channel
                    ),
                ));
            }
        }
        Ok(Vocabulary {
            method,
            k,
            channels,
        })
    }

    /// The vocabulary of no channel: what training on no descriptors gives (blank or tiny
    /// frames where the detector finds no keypoint). It has no words, so every descriptor is
    /// wordless and every location scores alike; the profiles that fuse the words with other
    /// channels weigh them out, and the metrics flag a run of words alone as a tie-break.
    pub fn empty(method: Method, k: u32) -> Vocabulary {
        Vocabulary {
            method,
            k,
            channels: Vec::new(),
        }
    }

    /// Whether the vocabulary has no channel (see [`Vocabulary::empty`]).
    pub fn is_empty(&self) -> bool {
        self.channels.is_empty()
    }

    /// The method every channel was trained with.
    pub fn method(&self) -> Method {
        self.method
    }

    /// The branching factor.
    pub fn k(&self) -> u32 {
        self.k
    }

    /// The deepest level over all channels (1 for an empty vocabulary: its one level has no
    /// word, so that a words table of it is still a valid table).
    pub fn depth(&self) -> u32 {
        self.channels
            .iter()
            .map(ChannelVocabulary::depth)
            .max()
            .unwrap_or(1)
    }

    /// The channels, sorted by name.
    pub fn channels(&self) -> &[ChannelVocabulary] {
        &self.channels
    }

    /// The vocabulary of one channel.
    pub fn channel(&self, name: &str) -> Option<&ChannelVocabulary> {
        self.index_of(name).map(|i| &self.channels[i])
    }

    fn index_of(&self, name: &str) -> Option<usize> {
        self.channels
            .binary_search_by(|c| c.channel.as_str().cmp(name))
            .ok()
    }

    /// The `vocabulary` table: channels by name, then nodes by id (tree: root first, breadth
    /// first; residual: level by level).
    pub fn to_rows(&self) -> Vec<VocabularyNode> {
        self.channels
            .iter()
            .flat_map(ChannelVocabulary::to_rows)
            .collect()
    }

    /// Reads a `vocabulary` table back. `method` and `k` come from its `larc.method` and
    /// `larc.k` metadata. Checks the structure (see the method modules) and rejects a table
    /// that is not a valid tree or residual chain with the channel and node at fault.
    pub fn from_rows(rows: &[VocabularyNode], method: Method, k: u32) -> Result<Vocabulary> {
        if k < 2 {
            return Err(Error::Param {
                name: "k",
                value: k.to_string(),
                problem: "the vocabulary's k (larc.k) must be at least 2".to_owned(),
            });
        }
        let mut groups: BTreeMap<&str, Vec<&VocabularyNode>> = BTreeMap::new();
        for r in rows {
            groups.entry(r.channel.as_str()).or_default().push(r);
        }
        let mut channels = Vec::with_capacity(groups.len());
        for (channel, rows) in groups {
            let model = match method {
                Method::Tree => Model::Tree(Tree::from_rows(channel, &rows, k)?),
                Method::Residual => Model::Residual(Residual::from_rows(channel, &rows, k)?),
            };
            channels.push(ChannelVocabulary {
                channel: channel.to_owned(),
                k,
                model,
            });
        }
        Ok(Vocabulary {
            method,
            k,
            channels,
        })
    }

    /// The `words` table of a `descriptors` table: one row per descriptor, in the same order,
    /// with the descriptor's full label path (which levels count is the index stage's choice).
    /// Rejects descriptors of a channel the vocabulary lacks or of another length than its
    /// centroids, and values that are not finite, naming the row. An empty vocabulary
    /// ([`Vocabulary::empty`]) gives every descriptor the empty path: it has no words.
    pub fn assign(&self, rows: &[DescriptorRow]) -> Result<Vec<WordRow>> {
        if self.is_empty() {
            return Ok(rows
                .iter()
                .map(|r| WordRow {
                    traversal: r.traversal.clone(),
                    frame_index: r.frame_index,
                    keypoint: r.keypoint,
                    channel: r.channel.clone(),
                    path: Vec::new(),
                })
                .collect());
        }
        let mut which = Vec::with_capacity(rows.len());
        let mut last: Option<(&str, usize)> = None;
        for (i, r) in rows.iter().enumerate() {
            let c = match last {
                Some((name, c)) if name == r.channel => c,
                _ => {
                    let Some(c) = self.index_of(&r.channel) else {
                        return Err(Error::UnknownChannel {
                            row: i,
                            channel: r.channel.clone(),
                            known: self
                                .channels
                                .iter()
                                .map(|c| format!("`{}`", c.channel))
                                .collect::<Vec<_>>()
                                .join(", "),
                        });
                    };
                    last = Some((r.channel.as_str(), c));
                    c
                }
            };
            let v = &self.channels[c];
            if r.values.len() != v.dim() {
                return Err(Error::DimensionMismatch {
                    channel: r.channel.clone(),
                    row: format!("row {i}"),
                    found: r.values.len(),
                    expected: v.dim(),
                });
            }
            if let Some((position, &value)) =
                r.values.iter().enumerate().find(|(_, v)| !v.is_finite())
            {
                return Err(Error::NotFinite {
                    channel: r.channel.clone(),
                    row: format!("row {i}"),
                    position,
                    value,
                });
            }
            which.push(c);
        }
        Ok(rows
            .par_iter()
            .zip(which.par_iter())
            .map_init(Vec::new, |buf, (r, &c)| {
                let v = &self.channels[c];
                buf.resize(v.dim(), 0.0);
                let mut path = vec![0u32; v.depth() as usize];
                let len = v.path_into(&r.values, buf, &mut path);
                path.truncate(len);
                WordRow {
                    traversal: r.traversal.clone(),
                    frame_index: r.frame_index,
                    keypoint: r.keypoint,
                    channel: r.channel.clone(),
                    path,
                }
            })
            .collect())
    }
}
