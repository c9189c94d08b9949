//! `frames`: one row per image, as decoded from a log or an image folder.
//!
//! The image is kept as it came: compressed bytes (`jpeg`, `png`) byte for byte, or raw pixels
//! in their ROS encoding with row padding removed and 16-bit samples in little-endian order.
//! [`crate::pixels`] turns either into pixels.
//!
//! `frame_index` is the position of the image among its traversal's images in time order,
//! counting from 0. Images skipped as bad (`--skip-bad`) keep their slot, so a skipped frame
//! leaves a gap and frame-aligned ground truth stays aligned; the `larc.traversals` metadata
//! gives the number of slots and `larc.skipped` (JSON) lists what was skipped.

use std::sync::Arc;

use arrow_array::builder::{BinaryBuilder, StringBuilder};
use arrow_array::{ArrayRef, Int64Array, RecordBatch, UInt32Array, UInt64Array};
use arrow_schema::{DataType, Field, Schema, SchemaRef};

use crate::Table;
use crate::columns::Columns;
use crate::error::{Result, SchemaError};
use crate::pixels::PixelFormat;

/// Schema version of the `frames` table.
pub const VERSION: u32 = 1;

/// The Arrow schema of the `frames` table.
pub fn schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("traversal", DataType::Utf8, false),
        Field::new("frame_index", DataType::UInt32, false),
        Field::new("timestamp_ns", DataType::Int64, false),
        Field::new("source", DataType::Utf8, false),
        Field::new("topic", DataType::Utf8, true),
        Field::new("message_index", DataType::UInt64, false),
        Field::new("width", DataType::UInt32, false),
        Field::new("height", DataType::UInt32, false),
        Field::new("format", DataType::Utf8, false),
        Field::new("data", DataType::Binary, false),
    ]))
}

/// One image.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Frame {
    /// Traversal (route recording) the image belongs to.
    pub traversal: String,
    /// Position in the traversal in time order, from 0.
    pub frame_index: u32,
    /// Capture time: the message's header stamp, or the log time where there is none; for
    /// image folders, the frame index times the nominal frame period.
    pub timestamp_ns: i64,
    /// The file the image came from, as given.
    pub source: String,
    /// The MCAP topic, or `None` for image files.
    pub topic: Option<String>,
    /// Index of the message among the topic's messages in log order (or of the file in the
    /// folder's natural order).
    pub message_index: u64,
    pub width: u32,
    pub height: u32,
    pub format: PixelFormat,
    /// Compressed bytes or packed raw pixels, see the module docs.
    pub data: Vec<u8>,
}

/// Rows to a record batch.
pub fn to_batch(frames: &[Frame]) -> Result<RecordBatch> {
    let mut traversal = StringBuilder::new();
    let mut source = StringBuilder::new();
    let mut topic = StringBuilder::new();
    let mut format = StringBuilder::new();
    let bytes: usize = frames.iter().map(|f| f.data.len()).sum();
    let mut data = BinaryBuilder::with_capacity(frames.len(), bytes);
    for f in frames {
        traversal.append_value(&f.traversal);
        source.append_value(&f.source);
        topic.append_option(f.topic.as_deref());
        format.append_value(f.format.as_str());
        data.append_value(&f.data);
    }
    let columns: Vec<ArrayRef> = vec![
        Arc::new(traversal.finish()),
        Arc::new(UInt32Array::from_iter_values(
            frames.iter().map(|f| f.frame_index),
        )),
        Arc::new(Int64Array::from_iter_values(
            frames.iter().map(|f| f.timestamp_ns),
        )),
        Arc::new(source.finish()),
        Arc::new(topic.finish()),
        Arc::new(UInt64Array::from_iter_values(
            frames.iter().map(|f| f.message_index),
        )),
        Arc::new(UInt32Array::from_iter_values(
            frames.iter().map(|f| f.width),
        )),
        Arc::new(UInt32Array::from_iter_values(
            frames.iter().map(|f| f.height),
        )),
        Arc::new(format.finish()),
        Arc::new(data.finish()),
    ];
    RecordBatch::try_new(schema(), columns).map_err(|source| SchemaError::Build {
        table: "frames",
        source,
    })
}

/// A record batch back to rows; `origin` names the batch in errors.
pub fn from_batch(batch: &RecordBatch, origin: &str) -> Result<Vec<Frame>> {
    let c = Columns::new(batch, Table::Frames, origin);
    let traversal = c.utf8("traversal")?;
    let frame_index = c.u32("frame_index")?;
    let timestamp = c.i64("timestamp_ns")?;
    let source = c.utf8("source")?;
    let topic = c.utf8_nullable("topic")?;
    let message_index = c.u64("message_index")?;
    let width = c.u32("width")?;
    let height = c.u32("height")?;
    let format = c.utf8("format")?;
    let data = c.binary("data")?;
    (0..c.len())
        .map(|i| {
            let fmt = format.value(i);
            let format = PixelFormat::parse(fmt).ok_or_else(|| {
                c.bad_value(
                    "format",
                    i,
                    format!(
                        "unknown pixel format `{fmt}`; expected one of {}",
                        PixelFormat::NAMES.join(", ")
                    ),
                )
            })?;
            Ok(Frame {
                traversal: traversal.value(i).to_owned(),
                frame_index: frame_index.value(i),
                timestamp_ns: timestamp.value(i),
                source: source.value(i).to_owned(),
                topic: (!arrow_array::Array::is_null(topic, i)).then(|| topic.value(i).to_owned()),
                message_index: message_index.value(i),
                width: width.value(i),
                height: height.value(i),
                format,
                data: data.value(i).to_vec(),
            })
        })
        .collect()
}

/// The order of an image folder's files, which is the order of its frames: digit runs compare
/// by their value (`9.jpg` < `010.jpg` < `11.jpg`, `Image2` < `Image10`), everything else byte
/// by byte; names equal by value (`1.jpg`, `01.jpg`) are ordered by their bytes. Every reader of
/// image folders (decode, the dataset layouts, run identities) uses this one order, so
/// frame-aligned ground truth lines up with the frames.
pub fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    use std::cmp::Ordering;
    let (mut x, mut y) = (a.as_bytes(), b.as_bytes());
    loop {
        match (x.first(), y.first()) {
            (None, None) => break,
            (None, Some(_)) => return Ordering::Less,
            (Some(_), None) => return Ordering::Greater,
            (Some(c), Some(d)) if c.is_ascii_digit() && d.is_ascii_digit() => {
                let n = x.iter().take_while(|c| c.is_ascii_digit()).count();
                let m = y.iter().take_while(|c| c.is_ascii_digit()).count();
                let value =
                    |digits: &[u8]| -> usize { digits.iter().take_while(|&&c| c == b'0').count() };
                let (tx, ty) = (&x[value(&x[..n])..n], &y[value(&y[..m])..m]);
                let ord = tx.len().cmp(&ty.len()).then_with(|| tx.cmp(ty));
                if ord != Ordering::Equal {
                    return ord;
                }
                x = &x[n..];
                y = &y[m..];
            }
            (Some(c), Some(d)) => {
                if c != d {
                    return c.cmp(d);
                }
                x = &x[1..];
                y = &y[1..];
            }
        }
    }
    a.cmp(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip() {
        let rows = vec![
            Frame {
                traversal: "day_left".into(),
                frame_index: 0,
                timestamp_ns: 1_700_000_000_000_000_000,
                source: "a.mcap".into(),
                topic: Some("/camera/image/compressed".into()),
                message_index: 0,
                width: 960,
                height: 540,
                format: PixelFormat::Jpeg,
                data: vec![0xff, 0xd8, 0xff],
            },
            Frame {
                traversal: "day_left".into(),
                frame_index: 1,
                timestamp_ns: 5,
                source: "dir/1.png".into(),
                topic: None,
                message_index: 1,
                width: 1,
                height: 1,
                format: PixelFormat::Mono8,
                data: vec![7],
            },
        ];
        let batch = to_batch(&rows).unwrap();
        crate::validate(Table::Frames, &batch.schema(), "t").unwrap();
        assert_eq!(from_batch(&batch, "t").unwrap(), rows);
    }

    #[test]
    fn natural_order_compares_numbers_by_value() {
        let mut names = vec![
            "010.jpg",
            "9.jpg",
            "1.jpg",
            "01.jpg",
            "Image10.png",
            "Image2.png",
            "a.jpg",
            "100.jpg",
            "99.jpg",
            "frame_000010.jpg",
            "frame_000009.jpg",
        ];
        names.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            names,
            vec![
                "01.jpg",
                "1.jpg",
                "9.jpg",
                "010.jpg",
                "99.jpg",
                "100.jpg",
                "Image2.png",
                "Image10.png",
                "a.jpg",
                "frame_000009.jpg",
                "frame_000010.jpg",
            ]
        );
        // A total order: antisymmetric on a grid of numeric names with and without zeros.
        let all: Vec<String> = (0..40)
            .flat_map(|i| {
                [
                    format!("{i}.jpg"),
                    format!("{i:03}.jpg"),
                    format!("x{i}y{}", 40 - i),
                ]
            })
            .collect();
        for a in &all {
            for b in &all {
                assert_eq!(natural_cmp(a, b), natural_cmp(b, a).reverse(), "{a} {b}");
            }
        }
    }
}
