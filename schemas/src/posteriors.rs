//! `posteriors`: the HMM filter's belief over locations after each query step (thesis eq. 4.1),
//! summarised: the top K locations with probabilities, the argmax, the positional entropy
//! (eq. 4.2, in bits) and the entropy within a window around the peak.
//!
//! `run` is `route` for the filter run over the whole query traversal from its first frame,
//! or `multistart` for the runs of R steps started from every query position (thesis Fig. 4.8).
//! `step` counts from 1 (the belief after the first observation). `posterior` holds the full
//! distribution when it was asked for (small maps only), else null.
//!
//! Metadata: `larc.locations` (catalogue), `larc.traversals` (query frame counts).

use std::sync::Arc;

use arrow_array::builder::{
    Float32Builder, Float64Builder, ListBuilder, StringBuilder, UInt32Builder,
};
use arrow_array::{ArrayRef, Float64Array, RecordBatch, UInt32Array};
use arrow_schema::{DataType, Field, Schema, SchemaRef};

use crate::Table;
use crate::columns::{Columns, list_item, list_of, list_range};
use crate::error::{Result, SchemaError};

/// Schema version of the `posteriors` table.
pub const VERSION: u32 = 1;

/// The Arrow schema of the `posteriors` table.
pub fn schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("query_traversal", DataType::Utf8, false),
        Field::new("run", DataType::Utf8, false),
        Field::new("start", DataType::UInt32, false),
        Field::new("step", DataType::UInt32, false),
        Field::new("query", DataType::UInt32, false),
        Field::new("argmax", DataType::UInt32, false),
        Field::new("argmax_traversal", DataType::Utf8, false),
        Field::new("argmax_frame", DataType::UInt32, false),
        Field::new("probability", DataType::Float64, false),
        Field::new("entropy", DataType::Float64, false),
        Field::new("peak_entropy", DataType::Float64, false),
        Field::new("top_locations", list_of(DataType::UInt32), false),
        Field::new("top_probabilities", list_of(DataType::Float64), false),
        Field::new("posterior", list_of(DataType::Float32), true),
    ]))
}

/// Which kind of filter run a row belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum RunKind {
    /// The whole query traversal, from its first frame.
    Route,
    /// R steps from one start position.
    Multistart,
}

impl RunKind {
    /// The `run` column value.
    pub fn as_str(self) -> &'static str {
        match self {
            RunKind::Route => "route",
            RunKind::Multistart => "multistart",
        }
    }
}

/// The belief after one step of one run.
#[derive(Clone, Debug, PartialEq)]
pub struct PosteriorRow {
    pub query_traversal: String,
    pub run: RunKind,
    /// Query frame the run started at.
    pub start: u32,
    /// 1-based step number.
    pub step: u32,
    /// Query frame observed at this step.
    pub query: u32,
    pub argmax: u32,
    pub argmax_traversal: String,
    pub argmax_frame: u32,
    pub probability: f64,
    /// Positional entropy H = −Σ p log2 p, bits.
    pub entropy: f64,
    /// The part of H contributed by locations within the peak window.
    pub peak_entropy: f64,
    pub top_locations: Vec<u32>,
    pub top_probabilities: Vec<f64>,
    pub posterior: Option<Vec<f32>>,
}

/// Rows to a record batch.
pub fn to_batch(rows: &[PosteriorRow]) -> Result<RecordBatch> {
    let mut qt = StringBuilder::new();
    let mut run = StringBuilder::new();
    let mut at = StringBuilder::new();
    let mut tl = ListBuilder::new(UInt32Builder::new()).with_field(list_item(DataType::UInt32));
    let mut tp = ListBuilder::new(Float64Builder::new()).with_field(list_item(DataType::Float64));
    let mut post = ListBuilder::new(Float32Builder::new()).with_field(list_item(DataType::Float32));
    for r in rows {
        qt.append_value(&r.query_traversal);
        run.append_value(r.run.as_str());
        at.append_value(&r.argmax_traversal);
        tl.values().append_slice(&r.top_locations);
        tl.append(true);
        tp.values().append_slice(&r.top_probabilities);
        tp.append(true);
        match &r.posterior {
            Some(p) => {
                post.values().append_slice(p);
                post.append(true);
            }
            None => post.append(false),
        }
    }
    let u32s = |f: fn(&PosteriorRow) -> u32| -> ArrayRef {
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(f)))
    };
    let f64s = |f: fn(&PosteriorRow) -> f64| -> ArrayRef {
        Arc::new(Float64Array::from_iter_values(rows.iter().map(f)))
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(qt.finish()),
        Arc::new(run.finish()),
        u32s(|r| r.start),
        u32s(|r| r.step),
        u32s(|r| r.query),
        u32s(|r| r.argmax),
        Arc::new(at.finish()),
        u32s(|r| r.argmax_frame),
        f64s(|r| r.probability),
        f64s(|r| r.entropy),
        f64s(|r| r.peak_entropy),
        Arc::new(tl.finish()),
        Arc::new(tp.finish()),
        Arc::new(post.finish()),
    ];
    RecordBatch::try_new(schema(), columns).map_err(|source| SchemaError::Build {
        table: "posteriors",
        source,
    })
}

/// A record batch back to rows; `origin` names the batch in errors.
pub fn from_batch(batch: &RecordBatch, origin: &str) -> Result<Vec<PosteriorRow>> {
    let c = Columns::new(batch, Table::Posteriors, origin);
    let qt = c.utf8("query_traversal")?;
    let run = c.utf8("run")?;
    let start = c.u32("start")?;
    let step = c.u32("step")?;
    let query = c.u32("query")?;
    let argmax = c.u32("argmax")?;
    let at = c.utf8("argmax_traversal")?;
    let af = c.u32("argmax_frame")?;
    let probability = c.f64("probability")?;
    let entropy = c.f64("entropy")?;
    let peak = c.f64("peak_entropy")?;
    let (tlo, tl) = c.list_u32("top_locations")?;
    let (tpo, tp) = c.list_f64("top_probabilities")?;
    let post = c.list_nullable("posterior", DataType::Float32)?;
    let post_values = post
        .values()
        .as_any()
        .downcast_ref::<arrow_array::Float32Array>();
    (0..c.len())
        .map(|i| {
            let run = match run.value(i) {
                "route" => RunKind::Route,
                "multistart" => RunKind::Multistart,
                other => {
                    return Err(c.bad_value(
                        "run",
                        i,
                        format!("unknown run kind `{other}`; expected `route` or `multistart`"),
                    ));
                }
            };
            let posterior = match (arrow_array::Array::is_null(post, i), post_values) {
                (true, _) => None,
                (false, Some(v)) => Some(v.values()[list_range(post.value_offsets(), i)].to_vec()),
                (false, None) => return Err(c.bad_value("posterior", i, "items are not Float32")),
            };
            Ok(PosteriorRow {
                query_traversal: qt.value(i).to_owned(),
                run,
                start: start.value(i),
                step: step.value(i),
                query: query.value(i),
                argmax: argmax.value(i),
                argmax_traversal: at.value(i).to_owned(),
                argmax_frame: af.value(i),
                probability: probability.value(i),
                entropy: entropy.value(i),
                peak_entropy: peak.value(i),
                top_locations: tl[list_range(tlo, i)].to_vec(),
                top_probabilities: tp[list_range(tpo, i)].to_vec(),
                posterior,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn posteriors_round_trip() {
        let row = PosteriorRow {
            query_traversal: "day_right".into(),
            run: RunKind::Multistart,
            start: 3,
            step: 2,
            query: 4,
            argmax: 5,
            argmax_traversal: "day_left".into(),
            argmax_frame: 5,
            probability: 0.5,
            entropy: 1.5,
            peak_entropy: 1.0,
            top_locations: vec![5, 6],
            top_probabilities: vec![0.5, 0.25],
            posterior: None,
        };
        let mut with_full = row.clone();
        with_full.run = RunKind::Route;
        with_full.posterior = Some(vec![0.25, 0.25, 0.5]);
        let rows = vec![row, with_full];
        let batch = to_batch(&rows).unwrap();
        crate::validate(Table::Posteriors, &batch.schema(), "p").unwrap();
        assert_eq!(from_batch(&batch, "p").unwrap(), rows);
    }
}
