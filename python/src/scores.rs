//! Anyone's scores through larc's filter and metrics: a (queries × locations) matrix written as
//! a scores table, and the `larc filter` / `larc metrics` kernels over scores and posteriors
//! tables, so that a matrix from any descriptor gets LA-R and LA-RC exactly as `larc run`
//! computes them.
//!
//! The kernels read tables from files (they stream them, so memory follows the map, not the
//! queries); the Python layer hands them files in a temporary folder of its own, and errors
//! name those files by what they hold (`renames`).

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, bail};
use larc_io::tables::{Input, TableWriter};
use larc_kernels::batches::Rebatch;
use larc_kernels::metrics::TruthSpec;
use larc_schemas::location_index::{LocationCatalog, LocationSpan};
use larc_schemas::scores::{self, ScoreRow};
use larc_schemas::{Provenance, Table, TraversalCounts};
use numpy::{PyArrayDescrMethods, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

use crate::error::LarcError;
use crate::work;

/// A score matrix's values, f64, row-major, borrowed or (for float32) widened once.
enum Values<'py> {
    F64(PyReadonlyArray2<'py, f64>),
    F32(PyReadonlyArray2<'py, f32>),
}

fn read_matrix<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Values<'py>> {
    let py = obj.py();
    let Ok(a) = obj.cast::<numpy::PyUntypedArray>() else {
        return Err(PyTypeError::new_err(format!(
            "scores is a {}; give a numpy (queries × locations) matrix or a pyarrow table of the scores schema",
            obj.get_type().name()?
        )));
    };
    if a.ndim() != 2 {
        return Err(PyValueError::new_err(format!(
            "scores has shape {}; a score matrix is 2-D: one row per query frame, one column per location",
            crate::images::shape_text(a.shape())
        )));
    }
    let a = crate::images::c_contiguous(a)?;
    let dtype = a.dtype();
    if dtype.is_equiv_to(&numpy::dtype::<f64>(py)) {
        Ok(Values::F64(
            a.cast_into::<numpy::PyArray2<f64>>()?.readonly(),
        ))
    } else if dtype.is_equiv_to(&numpy::dtype::<f32>(py)) {
        Ok(Values::F32(
            a.cast_into::<numpy::PyArray2<f32>>()?.readonly(),
        ))
    } else {
        Err(PyTypeError::new_err(format!(
            "scores has dtype {dtype}; a score matrix is float64 or float32 (convert with .astype(np.float64))"
        )))
    }
}

/// `write_matrix_scores(matrix, path, query, reference)`: writes the matrix as a scores table:
/// query frame `i` of traversal `query` (row `i`) against location `j`, reference frame `j` of
/// traversal `reference` (column `j`); every pair a row, ranked per query as every scores table
/// is (score descending, then location). Scores must be finite and not negative, as a scores
/// table's are.
#[pyfunction]
pub fn write_matrix_scores(
    py: Python<'_>,
    matrix: &Bound<'_, PyAny>,
    path: PathBuf,
    query: &str,
    reference: &str,
) -> PyResult<()> {
    let values = read_matrix(matrix)?;
    let (data, shape): (Vec<f64>, [usize; 2]) = match &values {
        // Widening float32 is exact; the table stores f64 as every scores table does.
        Values::F32(a) => (
            a.as_slice()
                .map_err(|e| PyValueError::new_err(e.to_string()))?
                .iter()
                .map(|&v| f64::from(v))
                .collect(),
            [a.shape()[0], a.shape()[1]],
        ),
        Values::F64(a) => (Vec::new(), [a.shape()[0], a.shape()[1]]),
    };
    let data: &[f64] = match &values {
        Values::F64(a) => a
            .as_slice()
            .map_err(|e| PyValueError::new_err(e.to_string()))?,
        Values::F32(_) => &data,
    };
    let [n_q, n_l] = shape;
    if n_l == 0 {
        return Err(LarcError::new_err(
            "scores has no columns: the map is empty (one column per location is needed)",
        ));
    }
    if n_q == 0 {
        return Err(LarcError::new_err(
            "scores has no rows: there are no query frames to filter or evaluate",
        ));
    }
    if let Some((k, v)) = data
        .iter()
        .enumerate()
        .find(|(_, v)| !v.is_finite() || **v < 0.0)
    {
        return Err(LarcError::new_err(format!(
            "scores[{}, {}]: score {v} is not a finite, non-negative number (as in every scores \
             table); turn similarities of any sign into observations first, e.g. each row's \
             z-scores z and then exp(z - z.max())",
            k / n_l,
            k % n_l
        )));
    }
    work::run(py, &[], || {
        write_scores(data, n_q, n_l, &path, query, reference)
    })
}

fn write_scores(
    data: &[f64],
    n_q: usize,
    n_l: usize,
    path: &std::path::Path,
    query: &str,
    reference: &str,
) -> anyhow::Result<()> {
    if query.is_empty() || reference.is_empty() {
        bail!("query and reference need names (traversal names of the scores table)");
    }
    let frame = |i: usize| u32::try_from(i).context("more than 2^32 frames");
    let catalog = LocationCatalog::new(
        (0..n_l)
            .map(|j| {
                Ok(LocationSpan {
                    traversal: reference.to_owned(),
                    first_frame: frame(j)?,
                    last_frame: frame(j)?,
                    label: None,
                })
            })
            .collect::<anyhow::Result<_>>()?,
    );
    let mut writer = TableWriter::create(path, Table::Scores)?;
    let mut write = |rows: &[ScoreRow]| -> anyhow::Result<()> {
        writer.write(&scores::to_batch(rows)?)?;
        Ok(())
    };
    let mut pending = Rebatch::new();
    for (i, row) in data.chunks(n_l).enumerate() {
        let observation = row
            .iter()
            .enumerate()
            .map(|(j, &s)| Ok((frame(j)?, s)))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let rows = larc_kernels::global::ranked_rows(&catalog, query, frame(i)?, observation, 0);
        pending.push(rows, &mut write)?;
    }
    pending.finish(&mut write)?;
    let mut counts = TraversalCounts::new();
    counts.insert(query.to_owned(), frame(n_q)?);
    let prov = Provenance::new(
        Table::Scores,
        "matrix",
        serde_json::json!({"source": "a score matrix from Python"}),
    )
    .with_traversals(counts)
    .with_extra("locations", catalog.to_json())
    .with_extra("norm", "given")
    .with_extra("exclude_recent", "0")
    .with_extra("reference", serde_json::to_string(&[reference])?);
    writer.finish(&prov)?;
    Ok(())
}

/// `filter_table(scores, scores_name, out, hmm, renames)`: `larc filter` on a scores table
/// (named `scores_name` in the posteriors' provenance), with the HMM parameters `hmm` (JSON of
/// `[hmm]`; absent: the thesis'). Returns the parameters used and the learned model (JSON),
/// when the parameters ask for learning.
#[pyfunction]
pub fn filter_table(
    py: Python<'_>,
    scores: PathBuf,
    scores_name: String,
    out: PathBuf,
    hmm: Option<&str>,
    renames: Vec<(String, String)>,
) -> PyResult<(String, Option<String>)> {
    work::run(py, &renames, || {
        let params: larc_hmm::Params = match hmm {
            Some(text) => serde_json::from_str(text).context(
                "hmm: the keys of [hmm] (transition, observation, jump, steps, learn, …)",
            )?,
            None => larc_hmm::Params::default(),
        };
        let input = Input {
            path: scores,
            name: scores_name,
        };
        let filtered = larc_kernels::filter::filter(&input, &out, &params, &work::progress())?;
        let learned = filtered
            .learned
            .as_ref()
            .map(serde_json::to_string)
            .transpose()?;
        Ok((serde_json::to_string(&params)?, learned))
    })
}

/// Ground truth as `larc metrics` takes it (and a pipeline's `[ground_truth]` names it).
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Truth {
    tolerance: Option<u32>,
    #[serde(default)]
    settings: BTreeMap<String, String>,
    matches_csv: Option<PathBuf>,
    matches_bmp: Option<PathBuf>,
}

impl Truth {
    fn spec(self) -> anyhow::Result<TruthSpec> {
        if !self.settings.is_empty() && self.tolerance.is_none() {
            bail!(
                "ground_truth: settings say which reference traversal each query traversal follows, for frame-aligned ground truth (with a tolerance)"
            );
        }
        Ok(match (self.tolerance, self.matches_bmp, self.matches_csv) {
            (Some(tolerance), None, None) => TruthSpec::FrameAligned {
                tolerance,
                settings: self.settings.into_iter().collect(),
            },
            (None, Some(bmp), None) => TruthSpec::MatchBmp(bmp),
            (None, None, Some(csv)) => TruthSpec::MatchCsv(csv),
            _ => bail!(
                "give exactly one ground truth: a tolerance K (frame-aligned), a boolean match matrix, matches_csv or matches_bmp"
            ),
        })
    }
}

/// `metrics_tables(scores, posteriors, truth, renames)`: `larc metrics` on a scores table (LA-R,
/// `lar`) and on a posteriors table with its scores (LA-RC, `larc`), as JSON
/// `{"lar": {...}, "larc": {...}}` (each section present when its table is given) with the
/// reports `larc metrics --json` prints and `larc run` writes per query traversal.
#[pyfunction]
pub fn metrics_tables(
    py: Python<'_>,
    scores: Option<PathBuf>,
    posteriors: Option<PathBuf>,
    truth: &str,
    renames: Vec<(String, String)>,
) -> PyResult<String> {
    work::run(py, &renames, || {
        let truth: Truth = serde_json::from_str(truth).context(
            "ground_truth: a tolerance K, a boolean match matrix, or {\"tolerance\": K, \"settings\": {…}} / {\"matches_csv\": …} / {\"matches_bmp\": …}",
        )?;
        let spec = truth.spec()?;
        let mut out = serde_json::Map::new();
        if let Some(s) = &scores {
            let truth = larc_kernels::metrics::resolve_truth(s, &spec)?;
            let (report, _) =
                larc_kernels::metrics::retrieval_metrics(s, &truth, &Default::default())?;
            out.insert("lar".into(), serde_json::to_value(&report)?);
        }
        if let Some(p) = &posteriors {
            let truth = larc_kernels::metrics::resolve_truth(p, &spec)?;
            let (report, _) = larc_kernels::metrics::route_metrics(p, scores.as_deref(), &truth)?;
            out.insert("larc".into(), serde_json::to_value(&report)?);
        }
        if out.is_empty() {
            bail!("give scores (LA-R) or posteriors (LA-RC)");
        }
        Ok(serde_json::to_string(&serde_json::Value::Object(out))?)
    })
}
