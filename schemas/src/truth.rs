//! `truth`: the ground truth of a query traversal, resolved against a map: for every query (a
//! frame, or a query group), the locations that show its place. The metrics count against it,
//! the report draws it; neither works it out again from frame alignment, a match matrix or
//! labels.
//!
//! A query with an empty `locations` list has no true location in the map (a first visit, as
//! RTAB-Map's first 40 frames): its best answer can only be wrong.
//!
//! Metadata: `larc.truth` ([`TruthMeta`]: how the truth was known, in words, its tolerance and
//! the reference traversal each query traversal follows).

use std::collections::BTreeMap;
use std::sync::Arc;

use arrow_array::builder::{ListBuilder, StringBuilder, UInt32Builder};
use arrow_array::{ArrayRef, RecordBatch, UInt32Array};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use serde::{Deserialize, Serialize};

use crate::Table;
use crate::columns::{Columns, list_item, list_of, list_range};
use crate::error::{Result, SchemaError};

/// Schema version of the `truth` table.
pub const VERSION: u32 = 1;

/// The provenance key of [`TruthMeta`].
pub const META_KEY: &str = "truth";

/// The Arrow schema of the `truth` table.
pub fn schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("query_traversal", DataType::Utf8, false),
        Field::new("query", DataType::UInt32, false),
        Field::new("first_frame", DataType::UInt32, false),
        Field::new("last_frame", DataType::UInt32, false),
        Field::new("locations", list_of(DataType::UInt32), false),
    ]))
}

/// The true locations of one query.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TruthRow {
    pub query_traversal: String,
    /// The query id: a frame index, or a position in the query catalogue for group queries.
    pub query: u32,
    /// The query's first and last frames.
    pub first_frame: u32,
    pub last_frame: u32,
    /// Ascending location ids.
    pub locations: Vec<u32>,
}

/// What the rows of a truth table were resolved from.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TruthMeta {
    /// As the metrics' `ground_truth` field says it: `frame-aligned ±2 (day_left → day_right)`,
    /// `table`, `labels`.
    pub description: String,
    /// As a figure's caption says it: `frame-aligned ±2 frames along day_left`, `the matches
    /// of samples_GT.bmp`, `equal labels`.
    pub caption: String,
    /// The tolerance in frames, for frame-aligned ground truth.
    pub tolerance: Option<u32>,
    /// Query traversal → the reference traversal it was recorded along (its setting), for
    /// route metrics; empty for label ground truth.
    pub settings: BTreeMap<String, String>,
}

impl TruthMeta {
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// From the `larc.truth` metadata of `origin`.
    pub fn from_json(text: &str, origin: &str) -> Result<TruthMeta> {
        serde_json::from_str(text).map_err(|e| SchemaError::BadMetadata {
            origin: origin.to_owned(),
            key: format!("larc.{META_KEY}"),
            problem: e.to_string(),
        })
    }
}

/// Rows to a record batch.
pub fn to_batch(rows: &[TruthRow]) -> Result<RecordBatch> {
    let mut qt = StringBuilder::new();
    let mut locations =
        ListBuilder::new(UInt32Builder::new()).with_field(list_item(DataType::UInt32));
    for r in rows {
        qt.append_value(&r.query_traversal);
        locations.values().append_slice(&r.locations);
        locations.append(true);
    }
    let u32s = |f: fn(&TruthRow) -> u32| -> ArrayRef {
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(f)))
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(qt.finish()),
        u32s(|r| r.query),
        u32s(|r| r.first_frame),
        u32s(|r| r.last_frame),
        Arc::new(locations.finish()),
    ];
    RecordBatch::try_new(schema(), columns).map_err(|source| SchemaError::Build {
        table: "truth",
        source,
    })
}

/// A record batch back to rows; `origin` names the batch in errors.
pub fn from_batch(batch: &RecordBatch, origin: &str) -> Result<Vec<TruthRow>> {
    let c = Columns::new(batch, Table::Truth, origin);
    let qt = c.utf8("query_traversal")?;
    let query = c.u32("query")?;
    let first = c.u32("first_frame")?;
    let last = c.u32("last_frame")?;
    let (lo, l) = c.list_u32("locations")?;
    (0..c.len())
        .map(|i| {
            let locations = l[list_range(lo, i)].to_vec();
            if locations.windows(2).any(|w| w[0] >= w[1]) {
                return Err(c.bad_value("locations", i, "location ids are not ascending"));
            }
            if first.value(i) > last.value(i) {
                return Err(c.bad_value("first_frame", i, "the first frame is after the last"));
            }
            Ok(TruthRow {
                query_traversal: qt.value(i).to_owned(),
                query: query.value(i),
                first_frame: first.value(i),
                last_frame: last.value(i),
                locations,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truth_round_trip() {
        let rows = vec![
            TruthRow {
                query_traversal: "day_right".into(),
                query: 0,
                first_frame: 0,
                last_frame: 0,
                locations: vec![0, 1, 2],
            },
            TruthRow {
                query_traversal: "day_right".into(),
                query: 1,
                first_frame: 1,
                last_frame: 1,
                locations: vec![],
            },
        ];
        let batch = to_batch(&rows).unwrap();
        crate::validate(Table::Truth, &batch.schema(), "t").unwrap();
        assert_eq!(from_batch(&batch, "t").unwrap(), rows);
    }

    #[test]
    fn unordered_locations_are_refused() {
        let rows = vec![TruthRow {
            query_traversal: "q".into(),
            query: 0,
            first_frame: 0,
            last_frame: 0,
            locations: vec![3, 1],
        }];
        let err = from_batch(&to_batch(&rows).unwrap(), "t.parquet").unwrap_err();
        assert!(err.to_string().contains("not ascending"), "{err}");
    }
}
