//! `larc keypoints`: DoG keypoints of every frame of a frames table (thesis §2.2), a batch of
//! frames at a time ([`keypoints_batch`], the one kernel every path calls), streaming: frames are
//! read one record batch at a time and processed in parallel over frames; the results are
//! written in frame order, so tables are identical for any thread count.

use std::collections::BTreeMap;
use std::path::Path;

use larc_schemas::frames::{self, Frame};
use larc_schemas::keypoints::{self, KeypointRow};
use larc_schemas::{Provenance, Table};
use rayon::prelude::*;

use larc_io::progress::Progress;
use larc_io::tables::{Input, TableReader, TableWriter, WrittenTable};

use crate::stage::{BatchStage, StageId, drive, row_batches};
use crate::{Error, Result};

/// What the keypoints stage noticed about individual frames.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct KeypointNotes {
    /// Frames with fewer keypoints than asked for: (traversal, frame, count).
    pub fewer: Vec<(String, u32, usize)>,
    /// Warnings naming frames too small for any keypoint.
    pub warnings: Vec<String>,
}

/// Detects keypoints in every frame of a frames table and writes the keypoints table.
/// With `draw`, also writes one PNG per frame with the keypoints drawn (thesis Figure 2.1).
pub fn keypoints(
    frames_table: &Input,
    out: &Path,
    params: &larc_keypoints::Params,
    draw: Option<&Path>,
    progress: &Progress,
) -> Result<(WrittenTable, KeypointNotes)> {
    params.validate()?;
    if let Some(dir) = draw {
        std::fs::create_dir_all(dir).map_err(|source| Error::CreateDrawingFolder {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let input = frames_table.hash()?;
    let reader = TableReader::open_with_batch_size(
        &frames_table.path,
        Table::Frames,
        StageId::Keypoints.batch_rows(),
    )?;
    let fprov = reader.provenance_or_default();
    progress.start("keypoints", reader.rows);
    let mut writer = TableWriter::create(out, Table::Keypoints)?;
    let mut stage = KeypointsStage::new(params, reader.origin());
    let frames = row_batches(reader, frames::from_batch);
    drive(frames, &mut stage, progress, |frames, rows| {
        if let Some(dir) = draw {
            draw_frames(dir, frames, &rows)?;
        }
        writer.write(&keypoints::to_batch(&rows)?)?;
        progress.inc(frames.len() as u64);
        Ok(())
    })?;
    progress.finish();
    let prov = keypoints_provenance(
        params,
        (&frames_table.name, &input),
        fprov.traversals,
        &stage.notes.fewer,
    )?;
    Ok((writer.finish(&prov)?, stage.notes))
}

/// The keypoints stage: DoG keypoints of each batch of frames ([`keypoints_batch`]), and what
/// it noticed about them.
pub struct KeypointsStage<'p> {
    params: &'p larc_keypoints::Params,
    /// The frames' table, for errors.
    origin: String,
    pub notes: KeypointNotes,
}

impl<'p> KeypointsStage<'p> {
    pub fn new(params: &'p larc_keypoints::Params, origin: String) -> KeypointsStage<'p> {
        KeypointsStage {
            params,
            origin,
            notes: KeypointNotes::default(),
        }
    }
}

impl BatchStage for KeypointsStage<'_> {
    type In = Vec<Frame>;
    type Out = Vec<KeypointRow>;
    fn process(&mut self, frames: &Vec<Frame>, progress: &Progress) -> Result<Self::Out> {
        keypoints_batch(frames, self.params, &self.origin, &mut self.notes, progress)
    }
}

/// The keypoints stage's work on one batch of frames ([`StageId::batch_rows`] of a frames table, as
/// every writer of keypoints reads them): DoG keypoints of each frame in parallel, rows in frame
/// order, and what it noticed (frames with fewer keypoints than asked, warnings) added to
/// `notes`.
pub fn keypoints_batch(
    frames: &[Frame],
    params: &larc_keypoints::Params,
    origin: &str,
    notes: &mut KeypointNotes,
    progress: &Progress,
) -> Result<Vec<KeypointRow>> {
    let results = larc_keypoints::detect_frames(frames, params);
    let mut rows = Vec::new();
    for (frame, r) in frames.iter().zip(results) {
        let r = r.map_err(|source| Error::KeypointsFrame {
            origin: origin.to_owned(),
            traversal: frame.traversal.clone(),
            frame: frame.frame_index,
            source: Box::new(source),
        })?;
        if let Some(w) = &r.warning {
            progress.note(&format!("warning: {w}"));
            notes.warnings.push(w.clone());
        }
        if r.rows.len() < params.keypoints {
            notes
                .fewer
                .push((frame.traversal.clone(), frame.frame_index, r.rows.len()));
        }
        rows.extend(r.rows);
    }
    Ok(rows)
}

/// The provenance of a keypoints table (shared by every writer of keypoints, so that local,
/// distributed and node runs write the same bytes).
pub fn keypoints_provenance(
    params: &larc_keypoints::Params,
    (frames_name, frames_hash): (&str, &str),
    traversals: larc_schemas::TraversalCounts,
    fewer: &[(String, u32, usize)],
) -> Result<Provenance> {
    Ok(
        Provenance::new(Table::Keypoints, "keypoints", serde_json::to_value(params)?)
            .with_input(frames_name, frames_hash)
            .with_traversals(traversals)
            .with_extra("fewer_keypoints", serde_json::to_string(fewer)?),
    )
}

fn draw_frames(dir: &Path, frames: &[Frame], rows: &[KeypointRow]) -> Result<()> {
    let mut by_frame: BTreeMap<(&str, u32), Vec<KeypointRow>> = BTreeMap::new();
    for r in rows {
        by_frame
            .entry((r.traversal.as_str(), r.frame_index))
            .or_default()
            .push(r.clone());
    }
    frames.par_iter().try_for_each(|f| -> Result<()> {
        // Decoding, the drawn copy and its PNG: reserved from the budget like the stages.
        let (w, h) = larc_schemas::pixels::frame_dimensions(f.format, f.width, f.height, &f.data)?;
        let _share = larc_schemas::budget::reserve(
            larc_schemas::pixels::decode_memory(f.format, w, h) + u64::from(w) * u64::from(h) * 7,
            || format!("drawing frame {}/{} ({w}×{h})", f.traversal, f.frame_index),
        )?;
        let rgb = larc_schemas::pixels::decode_rgb(f.format, f.width, f.height, &f.data)?;
        let kps = by_frame
            .get(&(f.traversal.as_str(), f.frame_index))
            .map(Vec::as_slice)
            .unwrap_or(&[]);
        let drawn = larc_keypoints::draw(&rgb, kps);
        let img = image::RgbImage::from_raw(drawn.width, drawn.height, drawn.pixels)
            .ok_or(Error::DrawnImageSize)?;
        let name = format!(
            "{}_{:06}.png",
            larc_io::names::file_part(&f.traversal),
            f.frame_index
        );
        let path = dir.join(name);
        write_png(&path, &img)
    })
}

/// Writes a PNG with fast compression (drawings are for looking at, not for archiving).
pub fn write_png(path: &Path, img: &image::RgbImage) -> Result<()> {
    use image::ImageEncoder;
    let mut bytes = Vec::new();
    image::codecs::png::PngEncoder::new_with_quality(
        &mut bytes,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Adaptive,
    )
    .write_image(
        img.as_raw(),
        img.width(),
        img.height(),
        image::ExtendedColorType::Rgb8,
    )
    .map_err(|source| Error::EncodePng {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(larc_io::run_folder::write_atomic(path, &bytes)?)
}
