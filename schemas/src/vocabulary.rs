//! `vocabulary`: one row per cluster node of each channel's clustering (thesis §2.2: an
//! unsupervised hierarchical clustering per channel whose labels are the visual words).
//!
//! For the vocabulary tree (`larc.method` = `tree`) nodes form a tree: the root (level 0, no
//! centroid used) and k children per node down to the depth. For residual clustering
//! (`residual`), level `l` holds k centroids of the residuals left after subtracting the winners
//! of levels `1..l`; those nodes have no parent and there is no root row: centroid `j` of level
//! `l` is node `(l − 1)·k + j`, `leaf` marks the last level, and the term of a descriptor at
//! level `l` is its path of winners up to `l` (see [`crate::words`]). Tree node ids are
//! breadth-first from the root (0), each node's children consecutive; a level may hold fewer
//! than k nodes per parent where the data has fewer distinct descriptors.
//!
//! Metadata: `larc.method`, `larc.k`, `larc.depth`, `larc.seed`, and the training descriptors'
//! identity in `larc.inputs`.

use std::sync::Arc;

use arrow_array::builder::{
    BooleanBuilder, Float32Builder, ListBuilder, StringBuilder, UInt32Builder,
};
use arrow_array::{ArrayRef, RecordBatch, UInt32Array, UInt64Array};
use arrow_schema::{DataType, Field, Schema, SchemaRef};

use crate::Table;
use crate::columns::{Columns, list_item, list_of, list_range};
use crate::error::{Result, SchemaError};

/// Schema version of the `vocabulary` table.
pub const VERSION: u32 = 1;

/// The Arrow schema of the `vocabulary` table.
pub fn schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("channel", DataType::Utf8, false),
        Field::new("node", DataType::UInt32, false),
        Field::new("parent", DataType::UInt32, true),
        Field::new("level", DataType::UInt32, false),
        Field::new("centroid", list_of(DataType::Float32), false),
        Field::new("count", DataType::UInt64, false),
        Field::new("leaf", DataType::Boolean, false),
    ]))
}

/// One cluster node.
#[derive(Clone, Debug, PartialEq)]
pub struct VocabularyNode {
    pub channel: String,
    /// Node id, unique within the channel.
    pub node: u32,
    /// Parent node (tree method); `None` for the root and for residual nodes.
    pub parent: Option<u32>,
    /// 0 for the root, 1.. for cluster levels.
    pub level: u32,
    /// Cluster centre (empty for the root).
    pub centroid: Vec<f32>,
    /// Training descriptors that fell into the node.
    pub count: u64,
    /// Whether the node has no children.
    pub leaf: bool,
}

/// Rows to a record batch.
pub fn to_batch(rows: &[VocabularyNode]) -> Result<RecordBatch> {
    let mut channel = StringBuilder::new();
    let mut parent = UInt32Builder::new();
    let n: usize = rows.iter().map(|r| r.centroid.len()).sum();
    let mut centroid =
        ListBuilder::new(Float32Builder::with_capacity(n)).with_field(list_item(DataType::Float32));
    let mut leaf = BooleanBuilder::new();
    for r in rows {
        channel.append_value(&r.channel);
        parent.append_option(r.parent);
        centroid.values().append_slice(&r.centroid);
        centroid.append(true);
        leaf.append_value(r.leaf);
    }
    let columns: Vec<ArrayRef> = vec![
        Arc::new(channel.finish()),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.node))),
        Arc::new(parent.finish()),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.level))),
        Arc::new(centroid.finish()),
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.count))),
        Arc::new(leaf.finish()),
    ];
    RecordBatch::try_new(schema(), columns).map_err(|source| SchemaError::Build {
        table: "vocabulary",
        source,
    })
}

/// A record batch back to rows; `origin` names the batch in errors.
pub fn from_batch(batch: &RecordBatch, origin: &str) -> Result<Vec<VocabularyNode>> {
    let c = Columns::new(batch, Table::Vocabulary, origin);
    let channel = c.utf8("channel")?;
    let node = c.u32("node")?;
    let parent = c.u32_nullable("parent")?;
    let level = c.u32("level")?;
    let (offsets, values) = c.list_f32("centroid")?;
    let count = c.u64("count")?;
    let leaf = c.bool("leaf")?;
    (0..c.len())
        .map(|i| {
            let v = &values[list_range(offsets, i)];
            if v.iter().any(|x| !x.is_finite()) {
                return Err(c.bad_value("centroid", i, "centroid has a value that is not finite"));
            }
            Ok(VocabularyNode {
                channel: channel.value(i).to_owned(),
                node: node.value(i),
                parent: (!arrow_array::Array::is_null(parent, i)).then(|| parent.value(i)),
                level: level.value(i),
                centroid: v.to_vec(),
                count: count.value(i),
                leaf: leaf.value(i),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vocabulary_round_trips() {
        let rows = vec![
            VocabularyNode {
                channel: "edge".into(),
                node: 0,
                parent: None,
                level: 0,
                centroid: vec![],
                count: 10,
                leaf: false,
            },
            VocabularyNode {
                channel: "edge".into(),
                node: 1,
                parent: Some(0),
                level: 1,
                centroid: vec![0.1, 0.9],
                count: 10,
                leaf: true,
            },
        ];
        let batch = to_batch(&rows).unwrap();
        crate::validate(Table::Vocabulary, &batch.schema(), "v").unwrap();
        assert_eq!(from_batch(&batch, "v").unwrap(), rows);
    }
}
