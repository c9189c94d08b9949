//! `keypoints`: one row per keypoint, the N strongest difference-of-Gaussians extrema of each
//! frame (thesis §2.2: 20 per image), strongest first.
//!
//! Coordinates and `sigma` are in pixels of the original image, whatever working size the
//! detector used. A frame with fewer than N keypoints simply has fewer rows; `larc.traversals`
//! keeps the frame count so frames without any keypoint are not lost downstream.

use std::sync::Arc;

use arrow_array::builder::StringBuilder;
use arrow_array::{ArrayRef, Float32Array, Int32Array, RecordBatch, UInt32Array};
use arrow_schema::{DataType, Field, Schema, SchemaRef};

use crate::Table;
use crate::columns::Columns;
use crate::error::{Result, SchemaError};

/// Schema version of the `keypoints` table.
pub const VERSION: u32 = 1;

/// The Arrow schema of the `keypoints` table.
pub fn schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("traversal", DataType::Utf8, false),
        Field::new("frame_index", DataType::UInt32, false),
        Field::new("keypoint", DataType::UInt32, false),
        Field::new("x", DataType::Float32, false),
        Field::new("y", DataType::Float32, false),
        Field::new("sigma", DataType::Float32, false),
        Field::new("octave", DataType::Int32, false),
        Field::new("layer", DataType::Int32, false),
        Field::new("response", DataType::Float32, false),
        Field::new("orientation", DataType::Float32, false),
    ]))
}

/// One keypoint.
#[derive(Clone, Debug, PartialEq)]
pub struct KeypointRow {
    pub traversal: String,
    pub frame_index: u32,
    /// Rank within the frame, 0 = strongest |DoG| response.
    pub keypoint: u32,
    /// Sub-pixel position in the original image (pixel centres at integer coordinates).
    pub x: f32,
    pub y: f32,
    /// Scale in pixels of the original image.
    pub sigma: f32,
    /// Octave of the scale space (−1 for the upsampled octave).
    pub octave: i32,
    /// Layer within the octave (1..=scales per octave).
    pub layer: i32,
    /// Interpolated DoG value at the extremum (signed; ranking uses its magnitude).
    pub response: f32,
    /// Dominant gradient orientation in radians, in [0, 2π).
    pub orientation: f32,
}

/// Rows to a record batch.
pub fn to_batch(rows: &[KeypointRow]) -> Result<RecordBatch> {
    let mut traversal = StringBuilder::new();
    for r in rows {
        traversal.append_value(&r.traversal);
    }
    let f32s = |f: fn(&KeypointRow) -> f32| -> ArrayRef {
        Arc::new(Float32Array::from_iter_values(rows.iter().map(f)))
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(traversal.finish()),
        Arc::new(UInt32Array::from_iter_values(
            rows.iter().map(|r| r.frame_index),
        )),
        Arc::new(UInt32Array::from_iter_values(
            rows.iter().map(|r| r.keypoint),
        )),
        f32s(|r| r.x),
        f32s(|r| r.y),
        f32s(|r| r.sigma),
        Arc::new(Int32Array::from_iter_values(rows.iter().map(|r| r.octave))),
        Arc::new(Int32Array::from_iter_values(rows.iter().map(|r| r.layer))),
        f32s(|r| r.response),
        f32s(|r| r.orientation),
    ];
    RecordBatch::try_new(schema(), columns).map_err(|source| SchemaError::Build {
        table: "keypoints",
        source,
    })
}

/// A record batch back to rows; `origin` names the batch in errors.
pub fn from_batch(batch: &RecordBatch, origin: &str) -> Result<Vec<KeypointRow>> {
    let c = Columns::new(batch, Table::Keypoints, origin);
    let traversal = c.utf8("traversal")?;
    let frame_index = c.u32("frame_index")?;
    let keypoint = c.u32("keypoint")?;
    let x = c.f32("x")?;
    let y = c.f32("y")?;
    let sigma = c.f32("sigma")?;
    let octave = c.i32("octave")?;
    let layer = c.i32("layer")?;
    let response = c.f32("response")?;
    let orientation = c.f32("orientation")?;
    (0..c.len())
        .map(|i| {
            let row = KeypointRow {
                traversal: traversal.value(i).to_owned(),
                frame_index: frame_index.value(i),
                keypoint: keypoint.value(i),
                x: x.value(i),
                y: y.value(i),
                sigma: sigma.value(i),
                octave: octave.value(i),
                layer: layer.value(i),
                response: response.value(i),
                orientation: orientation.value(i),
            };
            if !(row.x.is_finite() && row.y.is_finite()) {
                return Err(c.bad_value("x", i, "keypoint position is not finite"));
            }
            if !(row.sigma.is_finite() && row.sigma > 0.0) {
                return Err(c.bad_value(
                    "sigma",
                    i,
                    format!("sigma must be positive, found {}", row.sigma),
                ));
            }
            Ok(row)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keypoints_round_trip_and_reject_bad_sigma() {
        let mut rows = vec![KeypointRow {
            traversal: "t".into(),
            frame_index: 3,
            keypoint: 0,
            x: 1.5,
            y: 2.25,
            sigma: 3.2,
            octave: -1,
            layer: 2,
            response: -0.04,
            orientation: 1.0,
        }];
        let batch = to_batch(&rows).unwrap();
        assert_eq!(from_batch(&batch, "k").unwrap(), rows);
        rows[0].sigma = -1.0;
        let err = from_batch(&to_batch(&rows).unwrap(), "k.parquet")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("k.parquet") && err.contains("`sigma`") && err.contains("row 0"),
            "{err}"
        );
    }
}
