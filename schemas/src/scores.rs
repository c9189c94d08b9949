//! `scores`: the TF-IDF score of query against location (thesis eq. 3.4), sparse: only pairs
//! that share a term, all of them or the top K per query, ranked per query (1 = best).
//!
//! `query` is the query frame index when every query image is its own query, or the query
//! group id (kidnapping: one panorama) when `larc.queries` is present. `location` is the
//! location id of the index; `location_traversal` / `location_frame` (its first frame) are
//! repeated here so that frame-aligned questions are one SQL expression away.
//!
//! Metadata: `larc.locations` (the index's [`crate::location_index::LocationCatalog`]),
//! `larc.queries` (the query groups as a catalogue, absent for image queries), and
//! `larc.traversals` (query frame counts: queries without any row still count).

use std::sync::Arc;

use arrow_array::builder::StringBuilder;
use arrow_array::{ArrayRef, Float64Array, RecordBatch, UInt32Array};
use arrow_schema::{DataType, Field, Schema, SchemaRef};

use crate::Table;
use crate::columns::Columns;
use crate::error::{Result, SchemaError};

/// Schema version of the `scores` table.
pub const VERSION: u32 = 1;

/// The Arrow schema of the `scores` table.
pub fn schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("query_traversal", DataType::Utf8, false),
        Field::new("query", DataType::UInt32, false),
        Field::new("location", DataType::UInt32, false),
        Field::new("location_traversal", DataType::Utf8, false),
        Field::new("location_frame", DataType::UInt32, false),
        Field::new("score", DataType::Float64, false),
        Field::new("rank", DataType::UInt32, false),
    ]))
}

/// One scored (query, location) pair.
#[derive(Clone, Debug, PartialEq)]
pub struct ScoreRow {
    pub query_traversal: String,
    pub query: u32,
    pub location: u32,
    pub location_traversal: String,
    pub location_frame: u32,
    pub score: f64,
    /// 1 = best for this query; ties broken by location id.
    pub rank: u32,
}

/// Rows to a record batch.
pub fn to_batch(rows: &[ScoreRow]) -> Result<RecordBatch> {
    let mut qt = StringBuilder::new();
    let mut lt = StringBuilder::new();
    for r in rows {
        qt.append_value(&r.query_traversal);
        lt.append_value(&r.location_traversal);
    }
    let u32s = |f: fn(&ScoreRow) -> u32| -> ArrayRef {
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(f)))
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(qt.finish()),
        u32s(|r| r.query),
        u32s(|r| r.location),
        Arc::new(lt.finish()),
        u32s(|r| r.location_frame),
        Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.score))),
        u32s(|r| r.rank),
    ];
    RecordBatch::try_new(schema(), columns).map_err(|source| SchemaError::Build {
        table: "scores",
        source,
    })
}

/// A record batch back to rows; `origin` names the batch in errors. Scores must be finite and
/// not negative.
pub fn from_batch(batch: &RecordBatch, origin: &str) -> Result<Vec<ScoreRow>> {
    let c = Columns::new(batch, Table::Scores, origin);
    let qt = c.utf8("query_traversal")?;
    let query = c.u32("query")?;
    let location = c.u32("location")?;
    let lt = c.utf8("location_traversal")?;
    let lf = c.u32("location_frame")?;
    let score = c.f64("score")?;
    let rank = c.u32("rank")?;
    (0..c.len())
        .map(|i| {
            let s = score.value(i);
            if !s.is_finite() || s < 0.0 {
                return Err(c.bad_value(
                    "score",
                    i,
                    format!("score {s} is not a finite, non-negative number"),
                ));
            }
            Ok(ScoreRow {
                query_traversal: qt.value(i).to_owned(),
                query: query.value(i),
                location: location.value(i),
                location_traversal: lt.value(i).to_owned(),
                location_frame: lf.value(i),
                score: s,
                rank: rank.value(i),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scores_round_trip_and_reject_negative_or_nan() {
        let mut rows = vec![ScoreRow {
            query_traversal: "day_right".into(),
            query: 4,
            location: 5,
            location_traversal: "day_left".into(),
            location_frame: 5,
            score: 2.5,
            rank: 1,
        }];
        assert_eq!(from_batch(&to_batch(&rows).unwrap(), "s").unwrap(), rows);
        for bad in [f64::NAN, -1.0] {
            rows[0].score = bad;
            let err = from_batch(&to_batch(&rows).unwrap(), "s.parquet")
                .unwrap_err()
                .to_string();
            assert!(
                err.contains("s.parquet") && err.contains("`score`"),
                "{err}"
            );
        }
    }
}
