//! `larc global` and the scores of the global channel: one whole-image descriptor per frame
//! (shift-HOG, or the SeqSLAM thumbnail of the classical baseline; [`larc_global`]) and the
//! relevance of every reference frame to every query frame, each query's similarities
//! normalised against that query's own distribution (z-score, then `exp(z − z_max)`), written
//! as an ordinary scores table. The HMM filter (thesis eq. 4.1) and the metrics read it as they
//! read the TF-IDF scores (LA-R, eq. 3.4): the channel changes the evidence, not the filter.
//!
//! A frame's descriptor is a `descriptors` row of channel `shift_hog` (the cell histograms,
//! before block normalisation, from which the descriptor is rebuilt exactly) or `thumbnail`
//! (the patch-normalised thumbnail), keypoint 0. The map's descriptors are held in memory (the
//! map); queries are read and scored a batch at a time, so memory does not grow with them.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, bail};
use larc_global::{Channel, GlobalParams, HogReference, ShiftHog, Thumbnail};
use larc_schemas::descriptors::{self, DescriptorRow};
use larc_schemas::frames::{self, Frame};
use larc_schemas::location_index::{LocationCatalog, LocationSpan};
use larc_schemas::scores::{self, ScoreRow};
use larc_schemas::{Provenance, Table, TraversalCounts, budget, pixels};
use rayon::prelude::*;

use larc_io::progress::Progress;
use larc_io::tables::{self, Input, TableReader, TableWriter, WrittenTable};

use crate::batches::{FRAME_BATCH, READ_BATCH, Rebatch};

/// The global stage's work on one batch of frames: each frame's descriptor row, in frame
/// order, computed in parallel (each by one thread: the same bytes for any thread count).
pub fn global_batch(
    frames: &[Frame],
    params: &GlobalParams,
    origin: &str,
) -> anyhow::Result<Vec<DescriptorRow>> {
    let hog = match params.channel {
        Channel::ShiftHog => Some(ShiftHog::new(&params.shift_hog)?),
        Channel::Thumbnail => None,
    };
    frames
        .par_iter()
        .map(|f| -> anyhow::Result<DescriptorRow> {
            let at = || {
                format!(
                    "{origin}: traversal {}, frame {}",
                    f.traversal, f.frame_index
                )
            };
            let (w, h) =
                pixels::frame_dimensions(f.format, f.width, f.height, &f.data).with_context(at)?;
            let _share = budget::reserve(pixels::decode_memory(f.format, w, h), || {
                format!("{}: a global descriptor of a {w}×{h} frame", at())
            })?;
            let gray =
                pixels::decode_gray(f.format, f.width, f.height, &f.data).with_context(at)?;
            let values = match &hog {
                Some(hog) => hog.describe(&gray).with_context(at)?.cells().to_vec(),
                None => Thumbnail::new(&gray, &params.thumbnail)
                    .with_context(at)?
                    .values()
                    .to_vec(),
            };
            Ok(DescriptorRow {
                traversal: f.traversal.clone(),
                frame_index: f.frame_index,
                keypoint: 0,
                channel: params.channel.name().to_owned(),
                values,
                radius_px: 0.0,
                clipped: false,
                grey: false,
            })
        })
        .collect()
}

/// The parameters a global descriptor depends on: the channel and its descriptor's (not the
/// normalisation of scores, which acts later).
pub fn descriptor_params(params: &GlobalParams) -> anyhow::Result<serde_json::Value> {
    Ok(match params.channel {
        Channel::ShiftHog => {
            serde_json::json!({"channel": params.channel, "shift_hog": params.shift_hog})
        }
        Channel::Thumbnail => {
            serde_json::json!({"channel": params.channel, "thumbnail": params.thumbnail})
        }
    })
}

/// The provenance of a global descriptors table.
pub fn global_provenance(
    params: &GlobalParams,
    (frames_name, frames_hash): (&str, &str),
    traversals: TraversalCounts,
) -> anyhow::Result<Provenance> {
    Ok(
        Provenance::new(Table::Descriptors, "global", descriptor_params(params)?)
            .with_input(frames_name, frames_hash)
            .with_traversals(traversals)
            .with_extra("channel", params.channel.name()),
    )
}

/// The global descriptor of every frame of a frames table.
pub fn global_descriptors(
    frames_table: &Input,
    out: &Path,
    params: &GlobalParams,
    progress: &Progress,
) -> anyhow::Result<WrittenTable> {
    params.validate()?;
    let hash = frames_table.hash()?;
    let mut reader =
        TableReader::open_with_batch_size(&frames_table.path, Table::Frames, FRAME_BATCH)?;
    let origin = reader.origin();
    let fprov = reader.provenance_or_default();
    progress.start("global", reader.rows);
    let mut writer = TableWriter::create(out, Table::Descriptors)?;
    for batch in reader.by_ref() {
        let batch = frames::from_batch(&batch?, &origin)?;
        let rows = global_batch(&batch, params, &origin)?;
        writer.write(&descriptors::to_batch(&rows)?)?;
        progress.inc(batch.len() as u64);
    }
    progress.finish();
    let prov = global_provenance(params, (&frames_table.name, &hash), fprov.traversals)?;
    Ok(writer.finish(&prov)?)
}

/// The map of the global channel: every reference frame's descriptor, prepared for matching,
/// and the location catalogue (one location per reference frame, traversals in name order).
pub struct GlobalMap {
    params: GlobalParams,
    hog: Option<ShiftHog>,
    references: References,
    pub catalog: LocationCatalog,
    /// (name, content identity) of each reference table.
    inputs: Vec<(String, String)>,
}

enum References {
    ShiftHog(Vec<HogReference>),
    Thumbnail(Vec<Thumbnail>),
}

impl GlobalMap {
    /// Reads the reference traversals' global descriptors (tables of one channel, made with
    /// `params`).
    pub fn open(tables_given: &[Input], params: &GlobalParams) -> anyhow::Result<GlobalMap> {
        params.validate()?;
        let hog = match params.channel {
            Channel::ShiftHog => Some(ShiftHog::new(&params.shift_hog)?),
            Channel::Thumbnail => None,
        };
        let mut by_traversal: BTreeMap<String, Vec<DescriptorRow>> = BTreeMap::new();
        let mut inputs = Vec::new();
        for input in tables_given {
            let rows = read_global(&input.path, params)?;
            for r in rows {
                by_traversal.entry(r.traversal.clone()).or_default().push(r);
            }
            inputs.push((input.name.clone(), input.hash()?));
        }
        let mut spans = Vec::new();
        let mut descriptors = Vec::new();
        for (t, rows) in by_traversal {
            for (i, r) in rows.into_iter().enumerate() {
                if r.frame_index as usize != i {
                    bail!(
                        "global descriptors of {t}: frame {} where frame {i} was expected (one row per frame, in order)",
                        r.frame_index
                    );
                }
                spans.push(LocationSpan {
                    traversal: t.clone(),
                    first_frame: r.frame_index,
                    last_frame: r.frame_index,
                    label: None,
                });
                descriptors.push(r.values);
            }
        }
        let references = match &hog {
            Some(hog) => {
                let layout = params.shift_hog.layout()?;
                References::ShiftHog(
                    descriptors
                        .into_par_iter()
                        .map(|cells| {
                            let d = larc_global::GlobalDescriptor::from_cells(layout, cells)?;
                            hog.reference(&d)
                        })
                        .collect::<Result<_, _>>()?,
                )
            }
            None => References::Thumbnail(
                descriptors
                    .into_iter()
                    .map(|v| Thumbnail::from_values(&params.thumbnail, v))
                    .collect::<Result<_, _>>()?,
            ),
        };
        Ok(GlobalMap {
            params: params.clone(),
            hog,
            references,
            catalog: LocationCatalog::new(spans),
            inputs,
        })
    }

    /// The similarities (higher = more alike) of one query descriptor to every location.
    pub fn similarities(&self, values: &[f32]) -> anyhow::Result<Vec<f32>> {
        match (&self.references, &self.hog) {
            (References::ShiftHog(refs), Some(hog)) => {
                let layout = self.params.shift_hog.layout()?;
                let d = larc_global::GlobalDescriptor::from_cells(layout, values.to_vec())?;
                Ok(hog.score_query(&hog.query(&d)?, refs)?)
            }
            (References::Thumbnail(refs), _) => {
                let q = Thumbnail::from_values(&self.params.thumbnail, values.to_vec())?;
                let mut out = vec![0.0f32; refs.len()];
                q.sad_row(refs, &mut out)?;
                // SAD is a difference: its negation is a similarity.
                Ok(out.into_iter().map(|d| -d).collect())
            }
            (References::ShiftHog(_), None) => bail!("a shift-HOG map without its describer"),
        }
    }

    /// The scores rows of one query: its similarities normalised into observations (all
    /// positive, the best 1), ranked (score descending, location id ascending), loop-closure
    /// exclusion applied, the best `top_k` kept (0: all).
    pub fn score_rows(
        &self,
        traversal: &str,
        query: u32,
        values: &[f32],
        exclude_recent: u32,
        top_k: u32,
    ) -> anyhow::Result<Vec<ScoreRow>> {
        let sims = self.similarities(values)?;
        let obs = larc_global::normalised(&sims, &self.params.normalise)?;
        let mut scored: Vec<larc_tfidf::Scored> = obs
            .iter()
            .enumerate()
            .map(|(j, &score)| larc_tfidf::Scored {
                location: j as u32,
                score,
            })
            .collect();
        scored.sort_by(|a, b| {
            b.score
                .total_cmp(&a.score)
                .then(a.location.cmp(&b.location))
        });
        let rows = larc_tfidf::score_rows(&self.catalog, traversal, query, &scored);
        Ok(if exclude_recent > 0 {
            larc_tfidf::exclude_recent(rows, &self.catalog, exclude_recent, top_k)
        } else {
            let keep = if top_k == 0 {
                rows.len()
            } else {
                top_k as usize
            };
            rows.into_iter().take(keep).collect()
        })
    }
}

/// The global descriptors of a table, checked to be of `params`' channel and descriptor length.
fn read_global(path: &Path, params: &GlobalParams) -> anyhow::Result<Vec<DescriptorRow>> {
    let origin = path.display().to_string();
    let (prov, rows) = tables::read_rows(path, Table::Descriptors, descriptors::from_batch)?;
    if prov.stage != "global" {
        bail!(
            "{origin}: descriptors of stage `{}`, not global descriptors (`larc run` writes them to global/<traversal>.parquet)",
            prov.stage
        );
    }
    let recorded: GlobalParams = serde_json::from_value(prov.params.clone())
        .with_context(|| format!("{origin}: larc.params are not global parameters"))?;
    if recorded.channel != params.channel
        || recorded.shift_hog != params.shift_hog
        || recorded.thumbnail != params.thumbnail
    {
        bail!(
            "{origin}: made with other global parameters ({}) than these ({})",
            serde_json::to_string(&recorded)?,
            serde_json::to_string(params)?
        );
    }
    Ok(rows)
}

/// Scores every query frame of a global descriptors table against the map.
pub fn global_scores(
    map_tables: &[Input],
    queries: &Input,
    out: &Path,
    params: &GlobalParams,
    (exclude_recent, top_k): (u32, u32),
    progress: &Progress,
) -> anyhow::Result<WrittenTable> {
    let map = GlobalMap::open(map_tables, params)?;
    let qhash = queries.hash()?;
    let mut reader =
        TableReader::open_with_batch_size(&queries.path, Table::Descriptors, READ_BATCH)?;
    let origin = reader.origin();
    let qprov = reader.provenance_or_default();
    progress.start("scores", reader.rows);
    let mut writer = TableWriter::create(out, Table::Scores)?;
    let mut write = |rows: &[ScoreRow]| -> anyhow::Result<()> {
        writer.write(&scores::to_batch(rows)?)?;
        Ok(())
    };
    let mut pending = Rebatch::new();
    for batch in reader.by_ref() {
        let rows = descriptors::from_batch(&batch?, &origin)?;
        let scored: Vec<anyhow::Result<Vec<ScoreRow>>> = rows
            .par_iter()
            .map(|r| {
                map.score_rows(
                    &r.traversal,
                    r.frame_index,
                    &r.values,
                    exclude_recent,
                    top_k,
                )
                .with_context(|| format!("{origin}: {} frame {}", r.traversal, r.frame_index))
            })
            .collect();
        for s in scored {
            pending.push(s?, &mut write)?;
        }
        progress.inc(rows.len() as u64);
    }
    pending.finish(&mut write)?;
    progress.finish();
    let mut prov = Provenance::new(
        Table::Scores,
        "global",
        serde_json::json!({"global": params, "exclude_recent": exclude_recent, "top_k": top_k}),
    );
    for (name, hash) in &map.inputs {
        prov = prov.with_input(name.clone(), hash.clone());
    }
    let references: Vec<&str> = {
        let mut v: Vec<&str> = map
            .catalog
            .spans()
            .iter()
            .map(|s| s.traversal.as_str())
            .collect();
        v.dedup();
        v
    };
    let prov = prov
        .with_traversals(qprov.traversals)
        .with_extra("locations", map.catalog.to_json())
        .with_extra("norm", format!("{} z-exp", params.channel.name()))
        .with_extra("exclude_recent", exclude_recent.to_string())
        .with_extra("reference", serde_json::to_string(&references)?)
        .with_input(queries.name.clone(), qhash);
    Ok(writer.finish(&prov)?)
}
