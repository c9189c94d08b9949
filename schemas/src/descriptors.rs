//! `descriptors`: one row per keypoint and channel, the histogram of the patch around the
//! keypoint at its scale (thesis §2.2: colour, edge and texture channels).
//!
//! The channel is a name, so any feature-based vision system can feed the later stages with
//! its own descriptors (for example `sift` with 128 values). Within one channel every row has
//! the same number of values. `grey` records that the frame had no colour (R = G = B), so a
//! colour histogram of it holds only the grey bins.

use std::sync::Arc;

use arrow_array::builder::{BooleanBuilder, Float32Builder, ListBuilder, StringBuilder};
use arrow_array::{ArrayRef, Float32Array, RecordBatch, UInt32Array};
use arrow_schema::{DataType, Field, Schema, SchemaRef};

use crate::Table;
use crate::columns::{Columns, list_item, list_of, list_range};
use crate::error::{Result, SchemaError};

/// Schema version of the `descriptors` table.
pub const VERSION: u32 = 1;

/// The Arrow schema of the `descriptors` table.
pub fn schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("traversal", DataType::Utf8, false),
        Field::new("frame_index", DataType::UInt32, false),
        Field::new("keypoint", DataType::UInt32, false),
        Field::new("channel", DataType::Utf8, false),
        Field::new("values", list_of(DataType::Float32), false),
        Field::new("radius_px", DataType::Float32, false),
        Field::new("clipped", DataType::Boolean, false),
        Field::new("grey", DataType::Boolean, false),
    ]))
}

/// One histogram.
#[derive(Clone, Debug, PartialEq)]
pub struct DescriptorRow {
    pub traversal: String,
    pub frame_index: u32,
    pub keypoint: u32,
    pub channel: String,
    /// The histogram, L1-normalised by the histograms stage (or, with its `root` parameter,
    /// the element-wise square root of the L1-normalised histogram).
    pub values: Vec<f32>,
    /// Patch radius in pixels of the original image.
    pub radius_px: f32,
    /// Whether the patch was clipped at the image border.
    pub clipped: bool,
    /// Whether the frame was grey.
    pub grey: bool,
}

/// Rows to a record batch.
pub fn to_batch(rows: &[DescriptorRow]) -> Result<RecordBatch> {
    let mut traversal = StringBuilder::new();
    let mut channel = StringBuilder::new();
    let n: usize = rows.iter().map(|r| r.values.len()).sum();
    let mut values =
        ListBuilder::new(Float32Builder::with_capacity(n)).with_field(list_item(DataType::Float32));
    let mut clipped = BooleanBuilder::new();
    let mut grey = BooleanBuilder::new();
    for r in rows {
        traversal.append_value(&r.traversal);
        channel.append_value(&r.channel);
        values.values().append_slice(&r.values);
        values.append(true);
        clipped.append_value(r.clipped);
        grey.append_value(r.grey);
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
        Arc::new(values.finish()),
        Arc::new(Float32Array::from_iter_values(
            rows.iter().map(|r| r.radius_px),
        )),
        Arc::new(clipped.finish()),
        Arc::new(grey.finish()),
    ];
    RecordBatch::try_new(schema(), columns).map_err(|source| SchemaError::Build {
        table: "descriptors",
        source,
    })
}

/// A record batch back to rows; `origin` names the batch in errors. Values must be finite.
pub fn from_batch(batch: &RecordBatch, origin: &str) -> Result<Vec<DescriptorRow>> {
    let c = Columns::new(batch, Table::Descriptors, origin);
    let traversal = c.utf8("traversal")?;
    let frame_index = c.u32("frame_index")?;
    let keypoint = c.u32("keypoint")?;
    let channel = c.utf8("channel")?;
    let (offsets, values) = c.list_f32("values")?;
    let radius = c.f32("radius_px")?;
    let clipped = c.bool("clipped")?;
    let grey = c.bool("grey")?;
    (0..c.len())
        .map(|i| {
            let v = &values[list_range(offsets, i)];
            if let Some(bad) = v.iter().find(|x| !x.is_finite()) {
                return Err(c.bad_value(
                    "values",
                    i,
                    format!("descriptor value {bad} is not finite"),
                ));
            }
            Ok(DescriptorRow {
                traversal: traversal.value(i).to_owned(),
                frame_index: frame_index.value(i),
                keypoint: keypoint.value(i),
                channel: channel.value(i).to_owned(),
                values: v.to_vec(),
                radius_px: radius.value(i),
                clipped: clipped.value(i),
                grey: grey.value(i),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn descriptors_round_trip_and_reject_nan() {
        let mut rows = vec![
            DescriptorRow {
                traversal: "t".into(),
                frame_index: 0,
                keypoint: 1,
                channel: "colour".into(),
                values: vec![0.5, 0.5],
                radius_px: 4.8,
                clipped: true,
                grey: false,
            },
            DescriptorRow {
                traversal: "t".into(),
                frame_index: 0,
                keypoint: 1,
                channel: "edge".into(),
                values: vec![1.0],
                radius_px: 4.8,
                clipped: false,
                grey: true,
            },
        ];
        let batch = to_batch(&rows).unwrap();
        crate::validate(Table::Descriptors, &batch.schema(), "d").unwrap();
        assert_eq!(from_batch(&batch, "d").unwrap(), rows);
        rows[1].values[0] = f32::NAN;
        let err = from_batch(&to_batch(&rows).unwrap(), "d")
            .unwrap_err()
            .to_string();
        assert!(err.contains("row 1") && err.contains("not finite"), "{err}");
    }
}
