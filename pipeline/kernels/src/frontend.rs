//! `larc keypoints` and `larc histograms`: the vision front end over frames tables, streaming.
//!
//! Frames are read one record batch at a time and processed in parallel over frames; the
//! results are written in frame order, so tables are identical for any thread count. The
//! histograms stage reads the keypoints table in step with the frames table (both are in frame
//! order), so neither is ever held whole in memory.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, bail};
use larc_schemas::frames::{self, Frame};
use larc_schemas::keypoints::{self, KeypointRow};
use larc_schemas::{Provenance, Table, descriptors};
use rayon::prelude::*;

use larc_io::progress::Progress;
use larc_io::tables::{self, TableReader, TableWriter, WrittenTable};

/// Frames decoded together: the front end reads frames tables in batches of this many rows and
/// writes one keypoints and one descriptors batch per frames batch, so a table's bytes depend
/// on it (every writer of these tables uses it).
pub const FRAME_BATCH: usize = 32;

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
    frames_path: &Path,
    out: &Path,
    params: &larc_keypoints::Params,
    draw: Option<&Path>,
    progress: &Progress,
) -> anyhow::Result<(WrittenTable, KeypointNotes)> {
    params.validate()?;
    if let Some(dir) = draw {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create the drawing folder", dir.display()))?;
    }
    let input = tables::hash_file(frames_path)?;
    let mut reader = TableReader::open_with_batch_size(frames_path, Table::Frames, FRAME_BATCH)?;
    let origin = reader.origin();
    let fprov = reader.provenance_or_default();
    progress.start("keypoints", reader.rows);
    let mut writer = TableWriter::create(out, Table::Keypoints)?;
    let mut notes = KeypointNotes::default();
    for batch in reader.by_ref() {
        let frames = frames::from_batch(&batch?, &origin)?;
        let rows = keypoints_batch(&frames, params, &origin, &mut notes, progress)?;
        if let Some(dir) = draw {
            draw_frames(dir, &frames, &rows)?;
        }
        writer.write(&keypoints::to_batch(&rows)?)?;
        progress.inc(frames.len() as u64);
    }
    progress.finish();
    let prov = keypoints_provenance(
        params,
        (&frames_path.display().to_string(), &input),
        fprov.traversals,
        &notes.fewer,
    )?;
    Ok((writer.finish(&prov)?, notes))
}

/// The keypoints stage's work on one batch of frames ([`FRAME_BATCH`] of a frames table, as
/// every writer of keypoints reads them): DoG keypoints of each frame in parallel, rows in frame
/// order, and what it noticed (frames with fewer keypoints than asked, warnings) added to
/// `notes`.
pub fn keypoints_batch(
    frames: &[Frame],
    params: &larc_keypoints::Params,
    origin: &str,
    notes: &mut KeypointNotes,
    progress: &Progress,
) -> anyhow::Result<Vec<KeypointRow>> {
    let results = larc_keypoints::detect_frames(frames, params);
    let mut rows = Vec::new();
    for (frame, r) in frames.iter().zip(results) {
        let r = r.with_context(|| {
            format!(
                "{origin}: traversal {}, frame {}",
                frame.traversal, frame.frame_index
            )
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
) -> anyhow::Result<Provenance> {
    Ok(
        Provenance::new(Table::Keypoints, "keypoints", serde_json::to_value(params)?)
            .with_input(frames_name, frames_hash)
            .with_traversals(traversals)
            .with_extra("fewer_keypoints", serde_json::to_string(fewer)?),
    )
}

/// The provenance of a descriptors table (shared like [`keypoints_provenance`]).
pub fn histograms_provenance(
    params: &larc_histograms::Params,
    (frames_name, frames_hash): (&str, &str),
    (keypoints_name, keypoints_hash): (&str, &str),
    traversals: larc_schemas::TraversalCounts,
    grey_frames: u64,
) -> anyhow::Result<Provenance> {
    Ok(Provenance::new(
        Table::Descriptors,
        "histograms",
        serde_json::to_value(params)?,
    )
    .with_input(frames_name, frames_hash)
    .with_input(keypoints_name, keypoints_hash)
    .with_traversals(traversals)
    .with_extra("grey_frames", grey_frames.to_string()))
}

fn draw_frames(dir: &Path, frames: &[Frame], rows: &[KeypointRow]) -> anyhow::Result<()> {
    let mut by_frame: BTreeMap<(&str, u32), Vec<KeypointRow>> = BTreeMap::new();
    for r in rows {
        by_frame
            .entry((r.traversal.as_str(), r.frame_index))
            .or_default()
            .push(r.clone());
    }
    frames.par_iter().try_for_each(|f| -> anyhow::Result<()> {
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
            .context("drawn image has the wrong size")?;
        let name = format!(
            "{}_{:06}.png",
            f.traversal.replace(['/', ':'], "_"),
            f.frame_index
        );
        let path = dir.join(name);
        write_png(&path, &img)
    })
}

/// Writes a PNG with fast compression (drawings are for looking at, not for archiving).
pub fn write_png(path: &Path, img: &image::RgbImage) -> anyhow::Result<()> {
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
    .with_context(|| format!("{}: cannot encode", path.display()))?;
    larc_io::run_folder::write_atomic(path, &bytes)
}

/// Streams keypoint rows grouped by frame, in table order: read in step with the frames table,
/// neither is held whole in memory.
pub struct KeypointStream {
    reader: TableReader,
    origin: String,
    buffer: std::collections::VecDeque<KeypointRow>,
}

impl KeypointStream {
    /// Streams the keypoints of a table opened for reading.
    pub fn new(reader: TableReader) -> KeypointStream {
        let origin = reader.origin();
        KeypointStream {
            reader,
            origin,
            buffer: Default::default(),
        }
    }

    /// The next keypoint, without taking it.
    pub fn peek(&mut self) -> anyhow::Result<Option<&KeypointRow>> {
        while self.buffer.is_empty() {
            match self.reader.next() {
                Some(b) => self
                    .buffer
                    .extend(keypoints::from_batch(&b?, &self.origin)?),
                None => return Ok(None),
            }
        }
        Ok(self.buffer.front())
    }

    /// The keypoints of one frame (which must come next in the table).
    pub fn take_frame(&mut self, traversal: &str, frame: u32) -> anyhow::Result<Vec<KeypointRow>> {
        let mut out = Vec::new();
        while let Some(k) = self.peek()? {
            if k.traversal != traversal || k.frame_index != frame {
                break;
            }
            if let Some(k) = self.buffer.pop_front() {
                out.push(k);
            }
        }
        Ok(out)
    }

    /// Checks that every keypoint was taken: one left over belongs to no frame of
    /// `frames_origin` (the keypoints table came from other frames, or in another order).
    pub fn expect_end(&mut self, frames_origin: &str) -> anyhow::Result<()> {
        if self.peek()?.is_none() {
            return Ok(());
        }
        let (origin, k) = (&self.origin, &self.buffer[0]);
        bail!(
            "{origin}: keypoint {} of traversal {} frame {} has no frame in {frames_origin} at its place (the keypoints table must come from these frames, in their order)",
            k.keypoint,
            k.traversal,
            k.frame_index
        )
    }
}

/// The histograms stage's work on one batch of frames and their keypoints: descriptor rows in
/// frame order, and how many of the frames are grey.
pub fn descriptors_batch(
    frames: &[Frame],
    keypoints: &[KeypointRow],
    params: &larc_histograms::Params,
) -> anyhow::Result<(Vec<descriptors::DescriptorRow>, u64)> {
    let described = larc_histograms::describe_frames(frames, keypoints, params)?;
    let mut rows = Vec::new();
    let mut grey = 0;
    for d in described {
        grey += u64::from(d.grey);
        rows.extend(d.rows);
    }
    Ok((rows, grey))
}

/// Describes every keypoint of every frame and writes the descriptors table.
pub fn histograms(
    frames_path: &Path,
    keypoints_path: &Path,
    out: &Path,
    params: &larc_histograms::Params,
    progress: &Progress,
) -> anyhow::Result<WrittenTable> {
    params.validate()?;
    let frames_hash = tables::hash_file(frames_path)?;
    let keypoints_hash = tables::hash_file(keypoints_path)?;
    let mut frames_reader =
        TableReader::open_with_batch_size(frames_path, Table::Frames, FRAME_BATCH)?;
    let frames_origin = frames_reader.origin();
    let fprov = frames_reader.provenance_or_default();
    let kreader = TableReader::open(keypoints_path, Table::Keypoints)?;
    let korigin = kreader.origin();
    let mut kstream = KeypointStream::new(kreader);
    progress.start("histograms", frames_reader.rows);
    let mut writer = TableWriter::create(out, Table::Descriptors)?;
    let mut grey_frames = 0u64;
    for batch in frames_reader.by_ref() {
        let frames = frames::from_batch(&batch?, &frames_origin)?;
        let mut kps = Vec::new();
        for f in &frames {
            kps.extend(kstream.take_frame(&f.traversal, f.frame_index)?);
        }
        let (rows, grey) = descriptors_batch(&frames, &kps, params)
            .with_context(|| format!("{frames_origin} with {korigin}"))?;
        grey_frames += grey;
        writer.write(&descriptors::to_batch(&rows)?)?;
        progress.inc(frames.len() as u64);
    }
    kstream.expect_end(&frames_origin)?;
    progress.finish();
    let prov = histograms_provenance(
        params,
        (&frames_path.display().to_string(), &frames_hash),
        (&keypoints_path.display().to_string(), &keypoints_hash),
        fprov.traversals,
        grey_frames,
    )?;
    Ok(writer.finish(&prov)?)
}
