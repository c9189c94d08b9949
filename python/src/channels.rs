//! `describe` and `similarity`: larc's descriptor channels on images from Python.
//!
//! The whole-image channels are the global stage's ([`GlobalDescriber`], [`GlobalMap`]): the
//! descriptor of an image is the `values` of its row in `global/<traversal>.parquet`, and the
//! similarity of two images the one the scores stage normalises into observations. The thesis
//! channel is the keypoints and histograms stages' ([`keypoints_batch`], [`descriptors_batch`]).
//!
//! A channel is one line of [`CHANNELS`]. A whole-image channel's parameters are its section of
//! `[global]` in a pipeline file, found under the channel's own name (`shift_hog`,
//! `thumbnail`, `regional`), so that a channel added to `larc_global::Channel` with its section needs only
//! its line here.
//!
//! [`keypoints_batch`]: larc_kernels::keypoints::keypoints_batch
//! [`descriptors_batch`]: larc_kernels::histograms::descriptors_batch

use std::sync::{Arc, Mutex};

use anyhow::{Context, bail};
use larc_global::{Channel, GlobalParams, NormaliseParams};
use larc_kernels::global::{GlobalDescriber, GlobalMap, descriptor_params};
use larc_schemas::descriptors::{self, DescriptorRow};
use larc_schemas::{Provenance, Table, TraversalCounts};
use numpy::{
    PyArray1, PyArrayDescrMethods, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use rayon::prelude::*;

use crate::images::{self, Held, Pixels, c_contiguous};
use crate::work;

/// What a channel is computed by.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    /// A whole-image channel of the global stage: one descriptor per image.
    Global(Channel),
    /// The thesis' local channels: DoG keypoints and their colour, edge and texture histograms.
    Thesis,
}

/// Every channel, by the name `describe` and `similarity` take: the whole-image channels'
/// ([`Channel::ALL`]) and the thesis' local one.
fn channels() -> impl Iterator<Item = (&'static str, Kind)> {
    Channel::ALL
        .into_iter()
        .map(|c| (c.name(), Kind::Global(c)))
        .chain([("thesis", Kind::Thesis)])
}

/// The channel names, in order (`larc.CHANNELS`).
pub fn names() -> Vec<&'static str> {
    channels().map(|(n, _)| n).collect()
}

fn kind(name: &str) -> PyResult<Kind> {
    channels()
        .find(|(n, _)| *n == name)
        .map(|(_, k)| k)
        .ok_or_else(|| {
            PyValueError::new_err(format!(
                "unknown channel `{name}`; larc's channels: {}",
                names().join(", ")
            ))
        })
}

/// The global stage's parameters of `channel`, with `params` (JSON, the channel's section of
/// `[global]`) under the channel's name, checked as the pipeline file's are.
fn global_params(channel: Channel, params: Option<&str>) -> anyhow::Result<GlobalParams> {
    let name = channel.name();
    let mut doc = serde_json::json!({ "channel": name });
    if let Some(text) = params {
        let section: serde_json::Value = serde_json::from_str(text)
            .with_context(|| format!("params of channel {name}: not JSON"))?;
        doc[name] = section;
    }
    let params: GlobalParams = serde_json::from_value(doc)
        .with_context(|| format!("params of channel {name} (the keys of [global.{name}])"))?;
    params.validate()?;
    Ok(params)
}

/// The describer of the last whole-image parameters used, kept: building one (shift-HOG's
/// tables) costs more than describing a small image, and a loop over frames asks for the
/// same one every time.
static DESCRIBER: Mutex<Option<(GlobalParams, Arc<GlobalDescriber>)>> = Mutex::new(None);

/// The describer of `params` (validated).
fn describer(params: &GlobalParams) -> anyhow::Result<Arc<GlobalDescriber>> {
    let mut last = DESCRIBER.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((p, d)) = last.as_ref()
        && p == params
    {
        return Ok(d.clone());
    }
    let d = Arc::new(GlobalDescriber::new(params)?);
    *last = Some((params.clone(), d.clone()));
    Ok(d)
}

/// Batches of the kernels in `n` images, for [`work::run_sized`].
fn batches(n: usize) -> usize {
    n.div_ceil(larc_kernels::batches::FRAME_BATCH)
}

/// The thesis channel's parameters: `{"keypoints": {...}, "histograms": {...}}` (the pipeline
/// file's sections), both optional.
fn thesis_params(
    params: Option<&str>,
) -> anyhow::Result<(larc_keypoints::Params, larc_histograms::Params)> {
    #[derive(serde::Deserialize, Default)]
    #[serde(default, deny_unknown_fields)]
    struct Sections {
        keypoints: larc_keypoints::Params,
        histograms: larc_histograms::Params,
    }
    let s: Sections = match params {
        Some(text) => serde_json::from_str(text).context(
            "params of channel thesis: {\"keypoints\": {…}, \"histograms\": {…}} (the pipeline file's sections)",
        )?,
        None => Sections::default(),
    };
    s.keypoints.validate()?;
    s.histograms.validate()?;
    Ok((s.keypoints, s.histograms))
}

/// The traversal name the images of a call get in its rows.
const IMAGES: &str = "images";

/// Each image's global descriptor rows, in order; stops between batches when the caller was
/// interrupted.
fn global_rows(
    describer: &GlobalDescriber,
    traversal: &str,
    pixels: &[Pixels<'_>],
) -> anyhow::Result<Vec<DescriptorRow>> {
    let mut rows = Vec::with_capacity(pixels.len());
    images::batches(traversal, pixels, |frames| {
        interrupted()?;
        rows.extend(describer.describe(frames, traversal)?);
        Ok(())
    })?;
    Ok(rows)
}

/// Each image's thesis descriptor rows (keypoints, then their histograms), in order.
fn thesis_rows(
    (kp, hist): &(larc_keypoints::Params, larc_histograms::Params),
    pixels: &[Pixels<'_>],
) -> anyhow::Result<(Vec<DescriptorRow>, u64)> {
    let progress = work::progress();
    let mut notes = larc_kernels::keypoints::KeypointNotes::default();
    let mut rows = Vec::new();
    let mut grey = 0;
    images::batches(IMAGES, pixels, |frames| {
        interrupted()?;
        let kps =
            larc_kernels::keypoints::keypoints_batch(frames, kp, IMAGES, &mut notes, &progress)?;
        let (r, g) = larc_kernels::histograms::descriptors_batch(frames, &kps, hist)?;
        rows.extend(r);
        grey += g;
        Ok(())
    })?;
    Ok((rows, grey))
}

fn interrupted() -> anyhow::Result<()> {
    if larc_io::interrupt::cancelled() {
        bail!("interrupted");
    }
    Ok(())
}

/// Rows' values as one (rows × length) matrix; every row must have the same length.
fn matrix<'py>(py: Python<'py>, rows: &[DescriptorRow]) -> PyResult<Bound<'py, PyAny>> {
    let d = rows.first().map_or(0, |r| r.values.len());
    let mut flat = Vec::with_capacity(rows.len() * d);
    for r in rows {
        if r.values.len() != d {
            return Err(PyValueError::new_err(format!(
                "descriptors of {} and {d} values in one call (a larc bug)",
                r.values.len()
            )));
        }
        flat.extend_from_slice(&r.values);
    }
    Ok(PyArray1::from_vec(py, flat)
        .reshape([rows.len(), d])?
        .into_any())
}

/// Rows as an Arrow IPC stream (the descriptors schema, `provenance` as its metadata), in a
/// numpy byte array that pyarrow reads without copying.
fn arrow_stream<'py>(
    py: Python<'py>,
    rows: &[DescriptorRow],
    provenance: &Provenance,
) -> PyResult<Bound<'py, PyAny>> {
    let bytes = (|| -> anyhow::Result<Vec<u8>> {
        let batch = descriptors::to_batch(rows)?;
        let schema = Arc::new(
            batch.schema().as_ref().clone().with_metadata(
                provenance
                    .to_metadata()
                    .into_iter()
                    .collect::<std::collections::HashMap<_, _>>(),
            ),
        );
        let batch = batch.with_schema(schema.clone())?;
        let mut writer = arrow_ipc::writer::StreamWriter::try_new(Vec::new(), &schema)?;
        writer.write(&batch)?;
        writer.finish()?;
        Ok(writer.into_inner()?)
    })()
    .map_err(|e| crate::error::larc_error(&e, &[]))?;
    Ok(PyArray1::from_vec(py, bytes).into_any())
}

/// `describe(images, channel, params, output)`: every image's descriptor. Whole-image
/// channels: a float32 matrix (one row per image) for `output="numpy"`, or the descriptors
/// table for `"arrow"`; the thesis channel: the descriptors table (an Arrow IPC stream, read
/// by `larc/__init__.py`). The stream comes back as `("arrow", bytes)`, the matrix as
/// `("numpy", matrix)`.
#[pyfunction]
#[pyo3(signature = (images, channel, params, output))]
pub fn describe<'py>(
    py: Python<'py>,
    images: &Bound<'py, PyAny>,
    channel: &str,
    params: Option<&str>,
    output: Option<&str>,
) -> PyResult<(&'static str, Bound<'py, PyAny>)> {
    let kind = kind(channel)?;
    let output = match (output, kind) {
        (None, Kind::Global(_)) | (Some("numpy"), Kind::Global(_)) => "numpy",
        (None, Kind::Thesis) | (Some("arrow"), _) => "arrow",
        (Some("numpy"), Kind::Thesis) => {
            return Err(PyValueError::new_err(
                "channel thesis gives a varying number of keypoints per image: its descriptors are a table (output=\"arrow\")",
            ));
        }
        (Some(other), _) => {
            return Err(PyValueError::new_err(format!(
                "output `{other}`: expected \"numpy\" or \"arrow\""
            )));
        }
    };
    let held = Held::read(images, "images")?;
    let pixels = held.pixels()?;
    if pixels.is_empty() {
        return Err(PyValueError::new_err("images: no images to describe"));
    }
    let mut counts = TraversalCounts::new();
    counts.insert(
        IMAGES.to_owned(),
        images::index(pixels.len()).map_err(to_value_error)?,
    );
    match kind {
        Kind::Global(ch) => {
            let (rows, gp) = work::run_sized(py, batches(pixels.len()), &[], || {
                let gp = global_params(ch, params)?;
                let describer = describer(&gp)?;
                Ok((global_rows(&describer, IMAGES, &pixels)?, gp))
            })?;
            if output == "numpy" {
                return Ok(("numpy", matrix(py, &rows)?));
            }
            // The global stage's provenance, without an input file (the images came from
            // Python): a table pyarrow writes from it is read back as global descriptors.
            let prov = Provenance::new(Table::Descriptors, "global", descriptor_params(&gp))
                .with_traversals(counts)
                .with_extra("channel", gp.channel.name());
            Ok(("arrow", arrow_stream(py, &rows, &prov)?))
        }
        Kind::Thesis => {
            let ((rows, grey), hist) = work::run_sized(py, batches(pixels.len()), &[], || {
                let p = thesis_params(params)?;
                let out = thesis_rows(&p, &pixels)?;
                Ok((out, p.1))
            })?;
            let prov = serde_json::to_value(&hist)
                .map(|p| {
                    Provenance::new(Table::Descriptors, "histograms", p)
                        .with_traversals(counts)
                        .with_extra("grey_frames", grey.to_string())
                })
                .map_err(|e| crate::error::larc_error(&e.into(), &[]))?;
            Ok(("arrow", arrow_stream(py, &rows, &prov)?))
        }
    }
}

fn to_value_error(e: anyhow::Error) -> PyErr {
    PyValueError::new_err(format!("{e:#}"))
}

/// Queries or references of `similarity`: images, or the float32 matrix `describe` returned
/// for the channel.
enum Side<'py> {
    Images(Held<'py>),
    Descriptors(PyReadonlyArray2<'py, f32>),
}

impl<'py> Side<'py> {
    fn read(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Side<'py>> {
        if let Ok(a) = obj.cast::<numpy::PyUntypedArray>() {
            let py = obj.py();
            let float = a.dtype().is_equiv_to(&numpy::dtype::<f32>(py));
            if float && a.ndim() == 2 {
                let a = c_contiguous(a)?;
                return Ok(Side::Descriptors(
                    a.cast_into::<numpy::PyArray2<f32>>()?.readonly(),
                ));
            }
            if a.dtype().is_equiv_to(&numpy::dtype::<f64>(py)) && a.ndim() == 2 {
                return Err(PyTypeError::new_err(format!(
                    "{what} is a float64 matrix; descriptors are float32, as describe returns them (images are uint8)"
                )));
            }
        }
        Ok(Side::Images(Held::read(obj, what)?))
    }
}

/// One side's descriptor values (rows), described now when they are images.
fn side_values(
    describer: &GlobalDescriber,
    channel: Channel,
    side: &SideView<'_>,
    traversal: &str,
) -> anyhow::Result<Vec<DescriptorRow>> {
    match side {
        SideView::Images(p) => global_rows(describer, traversal, p),
        SideView::Descriptors { data, rows, cols } => (0..*rows)
            .map(|i| {
                let values = data
                    .get(i * cols..(i + 1) * cols)
                    .context("a descriptor matrix shorter than its shape")?;
                Ok(DescriptorRow {
                    traversal: traversal.to_owned(),
                    frame_index: images::index(i)?,
                    keypoint: 0,
                    channel: channel.name().to_owned(),
                    values: values.to_vec(),
                    radius_px: 0.0,
                    clipped: false,
                    grey: false,
                })
            })
            .collect(),
    }
}

/// A side borrowed for the work (no Python objects in it).
enum SideView<'a> {
    Images(Vec<Pixels<'a>>),
    Descriptors {
        data: &'a [f32],
        rows: usize,
        cols: usize,
    },
}

impl Side<'_> {
    fn view(&self, what: &str) -> PyResult<SideView<'_>> {
        let view = match self {
            Side::Images(h) => SideView::Images(h.pixels()?),
            Side::Descriptors(a) => {
                let shape = a.shape();
                SideView::Descriptors {
                    data: a.as_slice().map_err(|e| {
                        PyValueError::new_err(format!("{what} cannot be read: {e}"))
                    })?,
                    rows: shape[0],
                    cols: shape[1],
                }
            }
        };
        let empty = match &view {
            SideView::Images(p) => p.is_empty(),
            SideView::Descriptors { rows, .. } => *rows == 0,
        };
        if empty {
            return Err(PyValueError::new_err(match what {
                "references" => "references: the map is empty (no images or descriptors)",
                _ => "queries: no images or descriptors",
            }));
        }
        Ok(view)
    }
}

/// `similarity(queries, references, channel, params, normalise)`: the (queries × references)
/// matrix of the channel's similarity (higher = more alike: shift-HOG's correlation, the
/// thumbnail's negated SAD), float32; with `normalise` (JSON of `[global.normalise]`), each
/// query's row normalised into observations as the scores stage does, float64.
#[pyfunction]
#[pyo3(signature = (queries, references, channel, params, normalise))]
pub fn similarity<'py>(
    py: Python<'py>,
    queries: &Bound<'py, PyAny>,
    references: &Bound<'py, PyAny>,
    channel: &str,
    params: Option<&str>,
    normalise: Option<&str>,
) -> PyResult<Bound<'py, PyAny>> {
    let ch = match kind(channel)? {
        Kind::Global(ch) => ch,
        Kind::Thesis => {
            return Err(PyValueError::new_err(
                "channel thesis compares images by visual words, which need a vocabulary trained on a map: \
                 run a pipeline with profile=\"thesis\" (larc.run) and read its scores, or localise against it \
                 (larc.Localizer); similarity takes the whole-image channels",
            ));
        }
    };
    let q = Side::read(queries, "queries")?;
    let r = Side::read(references, "references")?;
    let (qv, rv) = (q.view("queries")?, r.view("references")?);
    let images = |v: &SideView<'_>| match v {
        SideView::Images(p) => p.len(),
        SideView::Descriptors { rows, .. } => *rows,
    };
    let sized = batches(images(&qv) + images(&rv));
    let (values, n_q, n_r, normalised) = work::run_sized(py, sized, &[], || {
        let gp = global_params(ch, params)?;
        let norm: Option<NormaliseParams> = normalise
            .map(|text| {
                serde_json::from_str::<NormaliseParams>(text).context(
                    "normalise: \"z_exp\", \"softmax\" or {\"method\": …, \"temperature\": …} (the keys of [global.normalise])",
                )
            })
            .transpose()?;
        if let Some(n) = &norm {
            n.validate()?;
        }
        let describer = describer(&gp)?;
        let refs = side_values(&describer, ch, &rv, "references")?;
        let n_r = refs.len();
        let map = GlobalMap::from_descriptors(refs, &gp)?;
        let queries = side_values(&describer, ch, &qv, "queries")?;
        let n_q = queries.len();
        let mut sims: Vec<f32> = Vec::new();
        let mut obs: Vec<f64> = Vec::new();
        for chunk in queries.chunks(larc_kernels::batches::FRAME_BATCH) {
            interrupted()?;
            let rows: Vec<Vec<f32>> = chunk
                .par_iter()
                .map(|d| {
                    map.similarities(&d.values)
                        .with_context(|| format!("queries[{}]", d.frame_index))
                })
                .collect::<anyhow::Result<_>>()?;
            for (d, row) in chunk.iter().zip(rows) {
                match &norm {
                    Some(n) => obs.extend(
                        larc_global::normalised(&row, n)
                            .with_context(|| format!("queries[{}]", d.frame_index))?,
                    ),
                    None => sims.extend(row),
                }
            }
        }
        Ok(((sims, obs), n_q, n_r, norm.is_some()))
    })?;
    let (sims, obs) = values;
    if normalised {
        Ok(PyArray1::from_vec(py, obs).reshape([n_q, n_r])?.into_any())
    } else {
        Ok(PyArray1::from_vec(py, sims).reshape([n_q, n_r])?.into_any())
    }
}
