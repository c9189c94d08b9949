//! `location_index`: one row per known location, with its TF-IDF weighted terms (thesis
//! eq. 3.1–3.3). The scoring stage inverts it into posting lists when it loads it.
//!
//! A location is a group of reference frames of one traversal, `first_frame..=last_frame`
//! (one image, a window, a sub-folder or a time window; the grouping is recorded in
//! `larc.params`). `terms[i]` is a [`Term`] and `freqs[i]` / `weights[i]` its count in the
//! location and its weight `w_ij = TF_ij · IDF_i`.
//!
//! Metadata: `larc.channels` (JSON list: channel names, indexed by [`Term::channel`]),
//! `larc.levels` (JSON list of the vocabulary levels that count as terms) and `larc.locations`
//! (the [`LocationCatalog`], JSON).

use std::sync::Arc;

use arrow_array::builder::{
    Float32Builder, ListBuilder, StringBuilder, UInt32Builder, UInt64Builder,
};
use arrow_array::{ArrayRef, Float64Array, RecordBatch, UInt32Array};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use serde::{Deserialize, Serialize};

use crate::Table;
use crate::columns::{Columns, list_item, list_of, list_range};
use crate::error::{Result, SchemaError};

/// Schema version of the `location_index` table.
pub const VERSION: u32 = 1;

/// The Arrow schema of the `location_index` table.
pub fn schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("location", DataType::UInt32, false),
        Field::new("traversal", DataType::Utf8, false),
        Field::new("first_frame", DataType::UInt32, false),
        Field::new("last_frame", DataType::UInt32, false),
        Field::new("images", DataType::UInt32, false),
        Field::new("label", DataType::Utf8, true),
        Field::new("terms", list_of(DataType::UInt64), false),
        Field::new("freqs", list_of(DataType::UInt32), false),
        Field::new("weights", list_of(DataType::Float32), false),
        Field::new("self_score", DataType::Float64, false),
    ]))
}

/// A term: (channel, level, id) packed into 64 bits so posting lists stay flat arrays.
/// Bits 40..48 hold the channel's position in `larc.channels`, 32..40 the level, 0..32 the id.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Term(pub u64);

impl Term {
    /// Packs a term.
    pub fn new(channel: u8, level: u8, id: u32) -> Term {
        Term((u64::from(channel) << 40) | (u64::from(level) << 32) | u64::from(id))
    }
    /// Position of the channel in the index's channel list.
    pub fn channel(self) -> u8 {
        (self.0 >> 40) as u8
    }
    /// Vocabulary level (1 = coarsest).
    pub fn level(self) -> u8 {
        (self.0 >> 32) as u8
    }
    /// Node or path id within the level.
    pub fn id(self) -> u32 {
        self.0 as u32
    }
}

/// One location and its weighted terms.
#[derive(Clone, Debug, PartialEq)]
pub struct LocationRow {
    pub location: u32,
    pub traversal: String,
    pub first_frame: u32,
    pub last_frame: u32,
    /// Reference images that went into the location.
    pub images: u32,
    pub label: Option<String>,
    /// Terms, ascending.
    pub terms: Vec<u64>,
    pub freqs: Vec<u32>,
    pub weights: Vec<f32>,
    /// Score of the location against itself (thesis §3.3: low means under-represented).
    pub self_score: f64,
}

/// Where each location is: its traversal, frame range and label. Travels with `scores` and
/// `posteriors` (as `larc.locations`) so that metrics and filters know every location, also
/// those no query scored.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LocationCatalog {
    spans: Vec<LocationSpan>,
}

/// One location's place in the reference data.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LocationSpan {
    pub traversal: String,
    pub first_frame: u32,
    pub last_frame: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
}

/// Run-length form of the catalogue: `count` locations of `width` frames each, starting at
/// `first_frame`, in one traversal. Routes of image or window locations take one segment.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
struct Segment {
    traversal: String,
    first_frame: u32,
    width: u32,
    count: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    label: Option<String>,
}

impl LocationCatalog {
    /// A catalogue of these locations; location id = position.
    pub fn new(spans: Vec<LocationSpan>) -> Self {
        LocationCatalog { spans }
    }
    /// Number of locations.
    pub fn len(&self) -> usize {
        self.spans.len()
    }
    /// Whether there are no locations.
    pub fn is_empty(&self) -> bool {
        self.spans.is_empty()
    }
    /// The location with this id.
    pub fn get(&self, location: u32) -> Option<&LocationSpan> {
        self.spans.get(location as usize)
    }
    /// All locations in id order.
    pub fn spans(&self) -> &[LocationSpan] {
        &self.spans
    }
    /// Maximal runs of consecutive locations in the same traversal, as id ranges. These are the
    /// routes of the HMM stage (no transition crosses from one to another).
    pub fn routes(&self) -> Vec<std::ops::Range<u32>> {
        let mut out = Vec::new();
        let mut start = 0usize;
        for i in 1..=self.spans.len() {
            if i == self.spans.len() || self.spans[i].traversal != self.spans[start].traversal {
                out.push(start as u32..i as u32);
                start = i;
            }
        }
        out
    }

    /// Compact JSON: consecutive equal-width unlabelled locations become one segment.
    pub fn to_json(&self) -> String {
        let mut segments: Vec<Segment> = Vec::new();
        for s in &self.spans {
            let width = s.last_frame.saturating_sub(s.first_frame) + 1;
            if let Some(last) = segments.last_mut()
                && last.label.is_none()
                && s.label.is_none()
                && last.traversal == s.traversal
                && last.width == width
                && last.first_frame + last.width * last.count == s.first_frame
            {
                last.count += 1;
                continue;
            }
            segments.push(Segment {
                traversal: s.traversal.clone(),
                first_frame: s.first_frame,
                width,
                count: 1,
                label: s.label.clone(),
            });
        }
        serde_json::to_string(&segments).unwrap_or_default()
    }

    /// The number of locations a catalogue's JSON declares, without building it (the JSON is
    /// as large as the text; the catalogue grows with the counts in it). `key` is the metadata
    /// key it came from (`locations` or `queries`), for errors.
    pub fn declared_len(text: &str, origin: &str, key: &str) -> Result<u64> {
        let segments: Vec<Segment> =
            serde_json::from_str(text).map_err(|e| SchemaError::BadMetadata {
                origin: origin.to_owned(),
                key: format!("larc.{key}"),
                problem: e.to_string(),
            })?;
        Ok(segments.iter().map(|s| u64::from(s.count)).sum())
    }

    /// Parses [`LocationCatalog::to_json`]; `origin` names the file in errors.
    pub fn from_json(text: &str, origin: &str) -> Result<Self> {
        Self::from_json_at_most(text, origin, u64::from(u32::MAX))
    }

    /// [`LocationCatalog::from_json`] refusing more than `most` locations before building any
    /// (a catalogue read from a message or file is bounded by what that holds; see
    /// [`crate::Provenance::check_declared`]).
    pub fn from_json_at_most(text: &str, origin: &str, most: u64) -> Result<Self> {
        let bad = |problem: String| SchemaError::BadMetadata {
            origin: origin.to_owned(),
            key: "larc.locations".to_owned(),
            problem,
        };
        let segments: Vec<Segment> = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
        let total: u64 = segments.iter().map(|s| u64::from(s.count)).sum();
        if total > u64::from(u32::MAX) {
            return Err(bad(format!("{total} locations is more than larc supports")));
        }
        if total > most {
            return Err(bad(format!(
                "the catalogue declares {total} locations, more than the {most} its source can back"
            )));
        }
        let mut spans = Vec::with_capacity(total as usize);
        for s in segments {
            if s.width == 0 {
                return Err(bad("a segment has width 0".to_owned()));
            }
            for i in 0..s.count {
                let first = s
                    .first_frame
                    .checked_add(
                        i.checked_mul(s.width)
                            .ok_or_else(|| bad("frame overflow".into()))?,
                    )
                    .ok_or_else(|| bad("frame overflow".into()))?;
                spans.push(LocationSpan {
                    traversal: s.traversal.clone(),
                    first_frame: first,
                    last_frame: first.saturating_add(s.width - 1),
                    label: s.label.clone(),
                });
            }
        }
        Ok(LocationCatalog { spans })
    }
}

/// Rows to a record batch.
pub fn to_batch(rows: &[LocationRow]) -> Result<RecordBatch> {
    let mut traversal = StringBuilder::new();
    let mut label = StringBuilder::new();
    let n: usize = rows.iter().map(|r| r.terms.len()).sum();
    let mut terms =
        ListBuilder::new(UInt64Builder::with_capacity(n)).with_field(list_item(DataType::UInt64));
    let mut freqs =
        ListBuilder::new(UInt32Builder::with_capacity(n)).with_field(list_item(DataType::UInt32));
    let mut weights =
        ListBuilder::new(Float32Builder::with_capacity(n)).with_field(list_item(DataType::Float32));
    for r in rows {
        traversal.append_value(&r.traversal);
        label.append_option(r.label.as_deref());
        terms.values().append_slice(&r.terms);
        terms.append(true);
        freqs.values().append_slice(&r.freqs);
        freqs.append(true);
        weights.values().append_slice(&r.weights);
        weights.append(true);
    }
    let u32s = |f: fn(&LocationRow) -> u32| -> ArrayRef {
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(f)))
    };
    let columns: Vec<ArrayRef> = vec![
        u32s(|r| r.location),
        Arc::new(traversal.finish()),
        u32s(|r| r.first_frame),
        u32s(|r| r.last_frame),
        u32s(|r| r.images),
        Arc::new(label.finish()),
        Arc::new(terms.finish()),
        Arc::new(freqs.finish()),
        Arc::new(weights.finish()),
        Arc::new(Float64Array::from_iter_values(
            rows.iter().map(|r| r.self_score),
        )),
    ];
    RecordBatch::try_new(schema(), columns).map_err(|source| SchemaError::Build {
        table: "location_index",
        source,
    })
}

/// A record batch back to rows; `origin` names the batch in errors. Checks that the three term
/// lists of a row have the same length and that weights are finite and not negative.
pub fn from_batch(batch: &RecordBatch, origin: &str) -> Result<Vec<LocationRow>> {
    let c = Columns::new(batch, Table::LocationIndex, origin);
    let location = c.u32("location")?;
    let traversal = c.utf8("traversal")?;
    let first = c.u32("first_frame")?;
    let last = c.u32("last_frame")?;
    let images = c.u32("images")?;
    let label = c.utf8_nullable("label")?;
    let (to, terms) = c.list_u64("terms")?;
    let (fo, freqs) = c.list_u32("freqs")?;
    let (wo, weights) = c.list_f32("weights")?;
    let self_score = c.f64("self_score")?;
    (0..c.len())
        .map(|i| {
            let (t, f, w) = (list_range(to, i), list_range(fo, i), list_range(wo, i));
            if t.len() != f.len() || t.len() != w.len() {
                return Err(c.bad_value(
                    "terms",
                    i,
                    format!(
                        "{} terms, {} freqs and {} weights: the lists must have the same length",
                        t.len(),
                        f.len(),
                        w.len()
                    ),
                ));
            }
            let weights = &weights[w];
            if let Some(bad) = weights.iter().find(|x| !x.is_finite() || **x < 0.0) {
                return Err(c.bad_value(
                    "weights",
                    i,
                    format!("weight {bad} is not a finite, non-negative number"),
                ));
            }
            Ok(LocationRow {
                location: location.value(i),
                traversal: traversal.value(i).to_owned(),
                first_frame: first.value(i),
                last_frame: last.value(i),
                images: images.value(i),
                label: (!arrow_array::Array::is_null(label, i)).then(|| label.value(i).to_owned()),
                terms: terms[t].to_vec(),
                freqs: freqs[f].to_vec(),
                weights: weights.to_vec(),
                self_score: self_score.value(i),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn term_packing() {
        let t = Term::new(2, 3, 123_456);
        assert_eq!((t.channel(), t.level(), t.id()), (2, 3, 123_456));
        assert!(Term::new(0, 1, u32::MAX) < Term::new(0, 2, 0));
    }

    #[test]
    fn catalogue_compacts_runs_and_round_trips() {
        let mut spans: Vec<LocationSpan> = (0..200)
            .map(|f| LocationSpan {
                traversal: "day_left".into(),
                first_frame: f,
                last_frame: f,
                label: None,
            })
            .collect();
        spans.extend((0..3).map(|i| LocationSpan {
            traversal: "rtab".into(),
            first_frame: i * 10,
            last_frame: i * 10 + 9,
            label: None,
        }));
        spans.push(LocationSpan {
            traversal: "room".into(),
            first_frame: 0,
            last_frame: 68,
            label: Some("robot lab".into()),
        });
        let cat = LocationCatalog::new(spans);
        let json = cat.to_json();
        assert_eq!(json.matches("traversal").count(), 3, "{json}");
        assert_eq!(LocationCatalog::from_json(&json, "s").unwrap(), cat);
        assert_eq!(cat.routes(), vec![0..200, 200..203, 203..204]);
        assert!(
            LocationCatalog::from_json("[{]", "s.parquet")
                .unwrap_err()
                .to_string()
                .contains("s.parquet")
        );
    }

    #[test]
    fn index_rows_round_trip_and_reject_ragged_lists() {
        let mut rows = vec![LocationRow {
            location: 0,
            traversal: "day_left".into(),
            first_frame: 0,
            last_frame: 9,
            images: 10,
            label: None,
            terms: vec![Term::new(0, 1, 4).0, Term::new(1, 2, 40).0],
            freqs: vec![3, 1],
            weights: vec![0.5, 0.25],
            self_score: 1.75,
        }];
        let batch = to_batch(&rows).unwrap();
        assert_eq!(from_batch(&batch, "i").unwrap(), rows);
        rows[0].freqs.pop();
        let err = from_batch(&to_batch(&rows).unwrap(), "i")
            .unwrap_err()
            .to_string();
        assert!(err.contains("same length"), "{err}");
    }
}
