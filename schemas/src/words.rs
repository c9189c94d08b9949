//! `words`: one row per keypoint and channel, the descriptor's label path through the
//! channel's vocabulary: one label per level (thesis §2.2: hierarchical cluster labels).
//!
//! `path[l-1]` is the term id at level `l`. For the vocabulary tree it is the id of the node the
//! descriptor reached at that level; for residual clustering it is the winners' path up to
//! level `l`, encoded in base k (`w1·k^(l-1) + … + wl`, winners 0-based, so ids at level `l`
//! are below k^l and distinct paths of the same length get distinct ids; ids of different levels
//! may coincide, which is why the level is part of the term). Either way a *term* is
//! (channel, level, id), and two descriptors share the term at level `l` exactly when they share
//! the path down to `l`. A path may be shorter than the depth where the tree has a leaf early.
//!
//! Anything that labels features can write this table: the index stage needs nothing else.

use std::sync::Arc;

use arrow_array::builder::{ListBuilder, StringBuilder, UInt32Builder};
use arrow_array::{ArrayRef, RecordBatch, UInt32Array};
use arrow_schema::{DataType, Field, Schema, SchemaRef};

use crate::Table;
use crate::columns::{Columns, list_item, list_of, list_range};
use crate::error::{Result, SchemaError};

/// Schema version of the `words` table.
pub const VERSION: u32 = 1;

/// The Arrow schema of the `words` table.
pub fn schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("traversal", DataType::Utf8, false),
        Field::new("frame_index", DataType::UInt32, false),
        Field::new("keypoint", DataType::UInt32, false),
        Field::new("channel", DataType::Utf8, false),
        Field::new("path", list_of(DataType::UInt32), false),
    ]))
}

/// The words of one descriptor.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WordRow {
    pub traversal: String,
    pub frame_index: u32,
    pub keypoint: u32,
    pub channel: String,
    /// Term id per level, level 1 first.
    pub path: Vec<u32>,
}

/// Rows to a record batch.
pub fn to_batch(rows: &[WordRow]) -> Result<RecordBatch> {
    let mut traversal = StringBuilder::new();
    let mut channel = StringBuilder::new();
    let n: usize = rows.iter().map(|r| r.path.len()).sum();
    let mut path =
        ListBuilder::new(UInt32Builder::with_capacity(n)).with_field(list_item(DataType::UInt32));
    for r in rows {
        traversal.append_value(&r.traversal);
        channel.append_value(&r.channel);
        path.values().append_slice(&r.path);
        path.append(true);
    }
    let columns: Vec<ArrayRef> = vec![
        Arc::new(traversal.finish()),
        Arc::new(UInt32Array::from_iter_values(
            rows.iter().map(|r| r.frame_index),
        )),
        Arc::new(UInt32Array::from_iter_values(
            rows.iter().map(|r| r.keypoint),
        )),
        Arc::new(channel.finish()),
        Arc::new(path.finish()),
    ];
    RecordBatch::try_new(schema(), columns).map_err(|source| SchemaError::Build {
        table: "words",
        source,
    })
}

/// A record batch back to rows; `origin` names the batch in errors.
pub fn from_batch(batch: &RecordBatch, origin: &str) -> Result<Vec<WordRow>> {
    let c = Columns::new(batch, Table::Words, origin);
    let traversal = c.utf8("traversal")?;
    let frame_index = c.u32("frame_index")?;
    let keypoint = c.u32("keypoint")?;
    let channel = c.utf8("channel")?;
    let (offsets, values) = c.list_u32("path")?;
    Ok((0..c.len())
        .map(|i| WordRow {
            traversal: traversal.value(i).to_owned(),
            frame_index: frame_index.value(i),
            keypoint: keypoint.value(i),
            channel: channel.value(i).to_owned(),
            path: values[list_range(offsets, i)].to_vec(),
        })
        .collect())
}

/// What a words table's vocabulary allows (its `larc.method`, `larc.k`, `larc.depth` and
/// `larc.channels`), to refuse words that name nodes or levels the vocabulary does not have:
/// such words would silently match nothing, or match the wrong thing.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VocabularyShape {
    pub method: String,
    pub k: u64,
    pub depth: usize,
    pub channels: Option<Vec<String>>,
}

impl VocabularyShape {
    /// The shape recorded in a words table's provenance; `None` for a table that records none
    /// (written by another tool: its words are taken as they are).
    pub fn from_provenance(prov: &crate::Provenance, origin: &str) -> Result<Option<Self>> {
        let (Some(method), Some(k), Some(depth)) = (
            prov.extra.get("method"),
            prov.extra.get("k"),
            prov.extra.get("depth"),
        ) else {
            return Ok(None);
        };
        let number = |key: &str, v: &str| -> Result<u64> {
            v.parse().map_err(|_| SchemaError::BadMetadata {
                origin: origin.to_owned(),
                key: format!("larc.{key}"),
                problem: format!("`{v}` is not a whole number"),
            })
        };
        let k = number("k", k)?;
        let depth = number("depth", depth)?;
        if k < 2 || !(1..=255).contains(&depth) {
            return Err(SchemaError::BadMetadata {
                origin: origin.to_owned(),
                key: "larc.k".to_owned(),
                problem: format!(
                    "a vocabulary of k = {k} and depth {depth}: k must be at least 2 and the depth 1 to 255"
                ),
            });
        }
        Ok(Some(VocabularyShape {
            method: method.clone(),
            k,
            depth: depth as usize,
            channels: prov.extra_json("channels", origin)?,
        }))
    }

    /// Checks that every word's channel, depth and ids exist in the vocabulary: at most
    /// `depth` levels; for the tree, breadth-first node ids, so level `l` has ids 1 ≤ id <
    /// 1 + k + … + k^l increasing down the path; for residual clustering, level `l`'s id is
    /// below k^l and extends the id of level `l − 1` by one base-k digit.
    pub fn check(&self, rows: &[WordRow], origin: &str) -> Result<()> {
        for r in rows {
            let bad = |problem: String| SchemaError::BadValue {
                origin: origin.to_owned(),
                table: "words",
                column: "path",
                row: 0,
                problem: format!(
                    "traversal `{}` frame {} keypoint {} channel `{}`: {problem}",
                    r.traversal, r.frame_index, r.keypoint, r.channel
                ),
            };
            if let Some(channels) = &self.channels
                && !channels.contains(&r.channel)
            {
                return Err(bad(format!(
                    "the vocabulary has channels {channels:?} (larc.channels), not this one"
                )));
            }
            if r.path.len() > self.depth {
                return Err(bad(format!(
                    "a path of {} levels, but the vocabulary has {} (larc.depth)",
                    r.path.len(),
                    self.depth
                )));
            }
            let mut previous = 0u64;
            let mut below = 1u64;
            let mut nodes = 1u64;
            for (l, &id) in r.path.iter().enumerate() {
                let id = u64::from(id);
                below = below.saturating_mul(self.k);
                nodes = nodes.saturating_add(below);
                let ok = if self.method == "residual" {
                    id < below && id / self.k == previous
                } else {
                    id >= 1 && id < nodes && (l == 0 || id > previous)
                };
                if !ok {
                    return Err(bad(format!(
                        "id {id} at level {} is not a node of a {} vocabulary with k = {} (larc.method, larc.k)",
                        l + 1,
                        self.method,
                        self.k
                    )));
                }
                previous = id;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn words_round_trip() {
        let rows = vec![WordRow {
            traversal: "q".into(),
            frame_index: 9,
            keypoint: 2,
            channel: "texture".into(),
            path: vec![3, 31, 310],
        }];
        let batch = to_batch(&rows).unwrap();
        assert_eq!(from_batch(&batch, "w").unwrap(), rows);
    }
}
