//! `larc histograms`: colour, edge and texture histograms around every keypoint
//! ([`descriptors_batch`], the one kernel every path calls), reading the keypoints table in step
//! with the frames table (both are in frame order), so neither is ever held whole in memory.

use std::path::Path;

use larc_schemas::frames::{self, Frame};
use larc_schemas::keypoints::{self, KeypointRow};
use larc_schemas::{Provenance, Table, descriptors};

use larc_io::progress::Progress;
use larc_io::tables::{Input, TableReader, TableWriter, WrittenTable};

use crate::stage::{BatchStage, StageId, drive, row_batches};
use crate::{Error, Result};

/// The provenance of a descriptors table (shared like [`keypoints_provenance`]).
pub fn histograms_provenance(
    params: &larc_histograms::Params,
    (frames_name, frames_hash): (&str, &str),
    (keypoints_name, keypoints_hash): (&str, &str),
    traversals: larc_schemas::TraversalCounts,
    grey_frames: u64,
) -> Result<Provenance> {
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
    pub fn peek(&mut self) -> Result<Option<&KeypointRow>> {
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
    pub fn take_frame(&mut self, traversal: &str, frame: u32) -> Result<Vec<KeypointRow>> {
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
    pub fn expect_end(&mut self, frames_origin: &str) -> Result<()> {
        if self.peek()?.is_none() {
            return Ok(());
        }
        let k = &self.buffer[0];
        Err(Error::KeypointWithoutFrame {
            origin: self.origin.clone(),
            keypoint: k.keypoint,
            traversal: k.traversal.clone(),
            frame: k.frame_index,
            frames_origin: frames_origin.to_owned(),
        })
    }
}

/// The histograms stage's work on one batch of frames and their keypoints: descriptor rows in
/// frame order, and how many of the frames are grey.
pub fn descriptors_batch(
    frames: &[Frame],
    keypoints: &[KeypointRow],
    params: &larc_histograms::Params,
) -> Result<(Vec<descriptors::DescriptorRow>, u64)> {
    Ok(describe_batch(frames, keypoints, params)?)
}

/// [`descriptors_batch`] with the stage's own error.
fn describe_batch(
    frames: &[Frame],
    keypoints: &[KeypointRow],
    params: &larc_histograms::Params,
) -> larc_histograms::Result<(Vec<descriptors::DescriptorRow>, u64)> {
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
    frames: &Input,
    keypoints: &Input,
    out: &Path,
    params: &larc_histograms::Params,
    progress: &Progress,
) -> Result<WrittenTable> {
    params.validate()?;
    let frames_hash = frames.hash()?;
    let keypoints_hash = keypoints.hash()?;
    let frames_reader = TableReader::open_with_batch_size(
        &frames.path,
        Table::Frames,
        StageId::Histograms.batch_rows(),
    )?;
    let frames_origin = frames_reader.origin();
    let fprov = frames_reader.provenance_or_default();
    let kreader = TableReader::open(&keypoints.path, Table::Keypoints)?;
    let korigin = kreader.origin();
    let mut kstream = KeypointStream::new(kreader);
    progress.start("histograms", frames_reader.rows);
    let mut writer = TableWriter::create(out, Table::Descriptors)?;
    let mut stage = HistogramsStage::new(params, format!("{frames_origin} with {korigin}"));
    // Each frames batch with its frames' keypoints, read in step.
    let batches = row_batches(frames_reader, frames::from_batch).map(|batch| {
        let frames = batch?;
        let mut keypoints = Vec::new();
        for f in &frames {
            keypoints.extend(kstream.take_frame(&f.traversal, f.frame_index)?);
        }
        Ok(FramesWithKeypoints { frames, keypoints })
    });
    drive(batches, &mut stage, progress, |batch, rows| {
        writer.write(&descriptors::to_batch(&rows)?)?;
        progress.inc(batch.frames.len() as u64);
        Ok(())
    })?;
    kstream.expect_end(&frames_origin)?;
    progress.finish();
    let prov = histograms_provenance(
        params,
        (&frames.name, &frames_hash),
        (&keypoints.name, &keypoints_hash),
        fprov.traversals,
        stage.grey_frames,
    )?;
    Ok(writer.finish(&prov)?)
}

/// A batch of frames and their keypoints: what the histograms stage describes.
pub struct FramesWithKeypoints {
    pub frames: Vec<Frame>,
    pub keypoints: Vec<KeypointRow>,
}

/// The histograms stage: each batch's descriptors ([`descriptors_batch`]), and how many of its
/// frames were grey.
pub struct HistogramsStage<'p> {
    params: &'p larc_histograms::Params,
    /// The tables described, for errors.
    origin: String,
    pub grey_frames: u64,
}

impl<'p> HistogramsStage<'p> {
    pub fn new(params: &'p larc_histograms::Params, origin: String) -> HistogramsStage<'p> {
        HistogramsStage {
            params,
            origin,
            grey_frames: 0,
        }
    }

    /// The descriptors of `frames` around `keypoints` (theirs, in frame order).
    pub fn describe(
        &mut self,
        frames: &[Frame],
        keypoints: &[KeypointRow],
    ) -> Result<Vec<descriptors::DescriptorRow>> {
        let (rows, grey) =
            describe_batch(frames, keypoints, self.params).map_err(|source| Error::Describe {
                origin: self.origin.clone(),
                source,
            })?;
        self.grey_frames += grey;
        Ok(rows)
    }
}

impl BatchStage for HistogramsStage<'_> {
    type In = FramesWithKeypoints;
    type Out = Vec<descriptors::DescriptorRow>;
    fn process(&mut self, batch: &FramesWithKeypoints, _: &Progress) -> Result<Self::Out> {
        self.describe(&batch.frames, &batch.keypoints)
    }
}
