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
