//! `metrics`: every number an evaluation produces, one row each, with what it is computed over
//! written next to it: the query and reference traversals, the tolerance, K, the step, the
//! numerator and denominator. Curves (ROC, precision–recall) are rows too, one per point, with
//! `x` and `y` set and `value` the point's threshold.
//!
//! The metric names are documented in the metrics stage; `group` names a partition (kidnapping)
//! or a setting (combined routes).

use std::sync::Arc;

use arrow_array::builder::{
    Float64Builder, Int32Builder, StringBuilder, UInt32Builder, UInt64Builder,
};
use arrow_array::{ArrayRef, Float64Array, RecordBatch};
use arrow_schema::{DataType, Field, Schema, SchemaRef};

use crate::Table;
use crate::columns::Columns;
use crate::error::{Result, SchemaError};

/// Schema version of the `metrics` table.
pub const VERSION: u32 = 1;

/// The Arrow schema of the `metrics` table.
pub fn schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("metric", DataType::Utf8, false),
        Field::new("value", DataType::Float64, false),
        Field::new("group", DataType::Utf8, true),
        Field::new("query_traversal", DataType::Utf8, true),
        Field::new("reference", DataType::Utf8, true),
        Field::new("tolerance", DataType::Int32, true),
        Field::new("k", DataType::UInt32, true),
        Field::new("step", DataType::UInt32, true),
        Field::new("numerator", DataType::UInt64, true),
        Field::new("denominator", DataType::UInt64, true),
        Field::new("x", DataType::Float64, true),
        Field::new("y", DataType::Float64, true),
        Field::new("note", DataType::Utf8, true),
    ]))
}

/// One metric value or curve point.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MetricRow {
    pub metric: String,
    pub value: f64,
    pub group: Option<String>,
    pub query_traversal: Option<String>,
    pub reference: Option<String>,
    /// Ground-truth tolerance in frames (±).
    pub tolerance: Option<i32>,
    pub k: Option<u32>,
    pub step: Option<u32>,
    pub numerator: Option<u64>,
    pub denominator: Option<u64>,
    pub x: Option<f64>,
    pub y: Option<f64>,
    pub note: Option<String>,
}

impl MetricRow {
    /// A plain metric value.
    pub fn new(metric: &str, value: f64) -> MetricRow {
        MetricRow {
            metric: metric.to_owned(),
            value,
            ..MetricRow::default()
        }
    }
}

/// Rows to a record batch.
pub fn to_batch(rows: &[MetricRow]) -> Result<RecordBatch> {
    let mut metric = StringBuilder::new();
    let mut group = StringBuilder::new();
    let mut qt = StringBuilder::new();
    let mut reference = StringBuilder::new();
    let mut tolerance = Int32Builder::new();
    let mut k = UInt32Builder::new();
    let mut step = UInt32Builder::new();
    let mut numerator = UInt64Builder::new();
    let mut denominator = UInt64Builder::new();
    let mut x = Float64Builder::new();
    let mut y = Float64Builder::new();
    let mut note = StringBuilder::new();
    for r in rows {
        metric.append_value(&r.metric);
        group.append_option(r.group.as_deref());
        qt.append_option(r.query_traversal.as_deref());
        reference.append_option(r.reference.as_deref());
        tolerance.append_option(r.tolerance);
        k.append_option(r.k);
        step.append_option(r.step);
        numerator.append_option(r.numerator);
        denominator.append_option(r.denominator);
        x.append_option(r.x);
        y.append_option(r.y);
        note.append_option(r.note.as_deref());
    }
    let columns: Vec<ArrayRef> = vec![
        Arc::new(metric.finish()),
        Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.value))),
        Arc::new(group.finish()),
        Arc::new(qt.finish()),
        Arc::new(reference.finish()),
        Arc::new(tolerance.finish()),
        Arc::new(k.finish()),
        Arc::new(step.finish()),
        Arc::new(numerator.finish()),
        Arc::new(denominator.finish()),
        Arc::new(x.finish()),
        Arc::new(y.finish()),
        Arc::new(note.finish()),
    ];
    RecordBatch::try_new(schema(), columns).map_err(|source| SchemaError::Build {
        table: "metrics",
        source,
    })
}

/// A record batch back to rows; `origin` names the batch in errors.
pub fn from_batch(batch: &RecordBatch, origin: &str) -> Result<Vec<MetricRow>> {
    use arrow_array::Array;
    let c = Columns::new(batch, Table::Metrics, origin);
    let metric = c.utf8("metric")?;
    let value = c.f64("value")?;
    let group = c.utf8_nullable("group")?;
    let qt = c.utf8_nullable("query_traversal")?;
    let reference = c.utf8_nullable("reference")?;
    let tolerance = c.i32_nullable("tolerance")?;
    let k = c.u32_nullable("k")?;
    let step = c.u32_nullable("step")?;
    let numerator = c.u64_nullable("numerator")?;
    let denominator = c.u64_nullable("denominator")?;
    let x = c.f64_nullable("x")?;
    let y = c.f64_nullable("y")?;
    let note = c.utf8_nullable("note")?;
    let s = |a: &arrow_array::StringArray, i: usize| (!a.is_null(i)).then(|| a.value(i).to_owned());
    Ok((0..c.len())
        .map(|i| MetricRow {
            metric: metric.value(i).to_owned(),
            value: value.value(i),
            group: s(group, i),
            query_traversal: s(qt, i),
            reference: s(reference, i),
            tolerance: (!tolerance.is_null(i)).then(|| tolerance.value(i)),
            k: (!k.is_null(i)).then(|| k.value(i)),
            step: (!step.is_null(i)).then(|| step.value(i)),
            numerator: (!numerator.is_null(i)).then(|| numerator.value(i)),
            denominator: (!denominator.is_null(i)).then(|| denominator.value(i)),
            x: (!x.is_null(i)).then(|| x.value(i)),
            y: (!y.is_null(i)).then(|| y.value(i)),
            note: s(note, i),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_round_trip() {
        let rows = vec![
            MetricRow {
                tolerance: Some(2),
                denominator: Some(200),
                numerator: Some(120),
                ..MetricRow::new("recall_at_1", 0.6)
            },
            MetricRow {
                x: Some(0.1),
                y: Some(0.7),
                ..MetricRow::new("roc_curve", 3.5)
            },
        ];
        assert_eq!(from_batch(&to_batch(&rows).unwrap(), "m").unwrap(), rows);
    }
}
