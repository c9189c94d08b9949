//! `larc decode`: recordings and image folders into one `frames` table.
//!
//! Inputs are recognised by what they contain: a file starting with the MCAP magic is a
//! recording; a folder of JPEG/PNG files is one traversal; a folder of such folders is one
//! traversal per sub-folder. Each MCAP input is its own traversal (named after the file), unless
//! `--traversal` names one traversal for all inputs (a bag split into several files).
//!
//! Decoding streams: messages are read one chunk at a time, decoded and verified in parallel in
//! batches of [`BATCH`] frames, and written as they come. Memory is bounded by one MCAP chunk,
//! the reorder window ([`REORDER_WINDOW`] messages, for recordings whose messages are slightly
//! out of time order) and one batch of frames plus one Parquet row group.

use std::collections::{BTreeMap, BinaryHeap};
use std::path::{Path, PathBuf};

use larc_decode::{DecodedImage, FramePlace, ImageSchema, Params};
use larc_schemas::frames::{self, Frame};
use larc_schemas::{Provenance, Table, TraversalCounts};
use rayon::prelude::*;
use serde::Serialize;

use crate::error::{Error, ImageTopic, Result};
use crate::mcap_source::{self, McapMessages, RawMessage};
use larc_io::progress::Progress;
use larc_io::tables::{self, TableWriter};

/// Frames decoded and verified together.
pub const BATCH: usize = 32;
/// Messages held back to restore time order.
pub const REORDER_WINDOW: usize = 64;

/// What `larc decode` was asked to do.
#[derive(Clone, Debug, Default)]
pub struct DecodeRequest {
    pub inputs: Vec<PathBuf>,
    pub out: PathBuf,
    pub topics: Vec<String>,
    pub traversal: Option<String>,
    pub skip_bad: bool,
    pub start: Option<TimeBound>,
    pub end: Option<TimeBound>,
    pub params: Params,
}

/// A `--start`/`--end` value: absolute nanoseconds, or seconds relative to the first message.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum TimeBound {
    AbsoluteNs(u64),
    RelativeNs(u64),
}

impl TimeBound {
    /// Parses `1700000000123456789` (ns), `1700000000.5s` or `1700000000.5` (seconds since the
    /// epoch) and `+12.5` / `+12.5s` (seconds after the first selected message).
    pub fn parse(text: &str) -> Result<TimeBound> {
        let t = text.trim();
        let (relative, t) = match t.strip_prefix('+') {
            Some(rest) => (true, rest),
            None => (false, t),
        };
        let t = t.strip_suffix('s').unwrap_or(t);
        let ns = if !relative && !t.contains('.') && !text.trim().ends_with('s') {
            t.parse::<u64>().ok()
        } else {
            t.parse::<f64>()
                .ok()
                .filter(|s| s.is_finite() && *s >= 0.0)
                .map(|s| (s * 1e9).round() as u64)
        };
        let ns = ns.ok_or_else(|| Error::NotATime {
            text: text.to_owned(),
        })?;
        Ok(if relative {
            TimeBound::RelativeNs(ns)
        } else {
            TimeBound::AbsoluteNs(ns)
        })
    }

    fn resolve(self, first_ns: u64) -> u64 {
        match self {
            TimeBound::AbsoluteNs(n) => n,
            TimeBound::RelativeNs(n) => first_ns.saturating_add(n),
        }
    }
}

/// `--start`/`--end` as the message about them gives them.
fn window_text(start: Option<TimeBound>, end: Option<TimeBound>) -> String {
    match (start, end) {
        (Some(s), Some(e)) => format!("{} … {}", bound_text(s), bound_text(e)),
        (Some(s), None) => format!("from {}", bound_text(s)),
        (None, Some(e)) => format!("until {}", bound_text(e)),
        (None, None) => String::new(),
    }
}

fn bound_text(b: TimeBound) -> String {
    match b {
        TimeBound::AbsoluteNs(n) => format!("{n} ns"),
        TimeBound::RelativeNs(n) => format!("+{} s", n as f64 / 1e9),
    }
}

/// A message or file that was not decoded, and why.
#[derive(Clone, Debug, Serialize, PartialEq, Eq)]
pub struct Skipped {
    pub traversal: String,
    pub source: String,
    pub topic: Option<String>,
    pub message_index: Option<u64>,
    pub frame_index: Option<u32>,
    pub reason: String,
}

/// What `larc decode` did.
#[derive(Clone, Debug, Serialize)]
pub struct DecodeSummary {
    pub out: PathBuf,
    pub rows: u64,
    pub bytes: u64,
    pub traversals: TraversalCounts,
    pub skipped: Vec<Skipped>,
    pub input_bytes: u64,
    /// Files that look like images and are not frames, stamps that ran backwards.
    pub warnings: Vec<String>,
}

/// One traversal to produce, from one or more inputs.
#[derive(Clone, Debug)]
struct TraversalPlan {
    name: String,
    inputs: Vec<PlannedInput>,
}

#[derive(Clone, Debug)]
enum PlannedInput {
    Mcap {
        path: PathBuf,
        topics: Vec<String>,
    },
    Files {
        folder: PathBuf,
        files: Vec<PathBuf>,
    },
}

fn is_image_file(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .map(|e| matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png"))
        .unwrap_or(false)
}

/// Image formats larc does not read, by extension: named in a warning rather than ignored.
fn is_other_image_file(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .map(|e| {
            matches!(
                e.to_ascii_lowercase().as_str(),
                "bmp"
                    | "tif"
                    | "tiff"
                    | "gif"
                    | "webp"
                    | "heic"
                    | "heif"
                    | "ppm"
                    | "pgm"
                    | "pnm"
                    | "jp2"
                    | "avif"
                    | "exr"
                    | "dng"
                    | "raw"
            )
        })
        .unwrap_or(false)
}

/// What a folder holds: its images (the frames, in natural order) and sub-folders, and
/// warnings naming every file that looks like an image and is not a frame.
struct Listing {
    images: Vec<PathBuf>,
    dirs: Vec<PathBuf>,
    warnings: Vec<String>,
}

/// Lists a folder. Every entry is looked at: names that are not valid UTF-8 are frames like
/// any other (ordered by their lossy form, stored in `source` that way); hidden images and
/// images of formats larc does not read are named in warnings; entries that cannot be read
/// are errors, never silently dropped.
fn list_folder(dir: &Path) -> Result<Listing> {
    let mut images = Vec::new();
    let mut dirs = Vec::new();
    let mut warnings = Vec::new();
    let list = |source| Error::ListFolder {
        path: dir.to_path_buf(),
        source,
    };
    for entry in std::fs::read_dir(dir).map_err(list)? {
        let entry = entry.map_err(list)?;
        let path = entry.path();
        let hidden = entry.file_name().as_encoded_bytes().first() == Some(&b'.');
        let meta = std::fs::metadata(&path).ok();
        let is_dir = meta.as_ref().is_some_and(|m| m.is_dir());
        if is_dir {
            if !hidden {
                dirs.push(path);
            }
        } else if is_image_file(&path) {
            if let Some(m) = meta.as_ref().filter(|m| !m.is_file()) {
                // Reading a FIFO waits for a writer: a special file is named, never read.
                warnings.push(format!(
                    "{}: {}, not an image file: not a frame",
                    path.display(),
                    tables::file_kind(m)
                ));
            } else if hidden {
                warnings.push(format!(
                    "{}: a hidden file (its name starts with `.`) is not a frame",
                    path.display()
                ));
            } else {
                images.push(path);
            }
        } else if is_other_image_file(&path) {
            warnings.push(format!(
                "{}: not a frame: larc decodes JPEG and PNG images (*.jpg, *.jpeg, *.png); convert it to be included",
                path.display()
            ));
        }
    }
    let order = |a: &PathBuf, b: &PathBuf| {
        larc_decode::natural_cmp(&a.to_string_lossy(), &b.to_string_lossy())
            .then_with(|| a.as_os_str().cmp(b.as_os_str()))
    };
    images.sort_by(order);
    dirs.sort_by(order);
    warnings.sort();
    Ok(Listing {
        images,
        dirs,
        warnings,
    })
}

/// Whether a folder holds images directly (for warnings about folders that are not read).
fn holds_images(dir: &Path) -> bool {
    std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(Result::ok)
                .any(|e| is_image_file(&e.path()) && e.path().is_file())
        })
        .unwrap_or(false)
}

fn stem(path: &Path) -> String {
    path.file_stem()
        .or_else(|| path.file_name())
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "traversal".to_owned())
}

/// The image topics of a recording, for choosing and for error messages.
/// One line per topic (its channels' schemas and messages together: a recorder makes a second
/// channel for a topic whose publisher changed), in the order topics first appear.
fn image_topics(path: &Path) -> Result<Vec<ImageTopic>> {
    let summary = mcap_source::summarize(path)?;
    let mut out: Vec<ImageTopic> = Vec::new();
    for c in summary
        .channels
        .iter()
        .filter(|c| ImageSchema::is_image_name(&c.schema))
    {
        match out.iter_mut().find(|t| t.topic == c.topic) {
            Some(t) => {
                if !t.schema.split(" + ").any(|s| s == c.schema) {
                    t.schema.push_str(" + ");
                    t.schema.push_str(&c.schema);
                }
                t.messages += c.messages;
            }
            None => out.push(ImageTopic {
                topic: c.topic.clone(),
                schema: c.schema.clone(),
                messages: c.messages,
            }),
        }
    }
    Ok(out)
}

fn choose_topics(path: &Path, wanted: &[String]) -> Result<Vec<String>> {
    let topics = image_topics(path)?;
    if wanted.is_empty() {
        return match topics.len() {
            0 => Err(Error::NoImageTopics {
                path: path.to_path_buf(),
            }),
            1 => Ok(vec![topics[0].topic.clone()]),
            _ => Err(Error::SeveralImageTopics {
                path: path.to_path_buf(),
                topics,
            }),
        };
    }
    for w in wanted {
        if !topics.iter().any(|t| t.topic == *w) {
            return Err(Error::UnknownTopic {
                path: path.to_path_buf(),
                topic: w.clone(),
                topics,
            });
        }
    }
    Ok(wanted.to_vec())
}

/// What to decode, and warnings about files that will not be frames.
struct Plan {
    traversals: Vec<TraversalPlan>,
    warnings: Vec<String>,
}

fn plan(req: &DecodeRequest) -> Result<Plan> {
    let traversals_and_warnings = plan_traversals(req)?;
    check_folder_times(req, &traversals_and_warnings.traversals)?;
    Ok(traversals_and_warnings)
}

/// Folders carry no time: frame i is at i / fps seconds, which must fit `timestamp_ns`.
fn check_folder_times(req: &DecodeRequest, plans: &[TraversalPlan]) -> Result<()> {
    for p in plans {
        let frames: usize = p
            .inputs
            .iter()
            .map(|i| match i {
                PlannedInput::Files { files, .. } => files.len(),
                PlannedInput::Mcap { .. } => 0,
            })
            .sum();
        let last_ns = frames.saturating_sub(1) as f64 * 1e9 / req.params.folder_fps;
        if last_ns >= i64::MAX as f64 {
            return Err(Error::FpsTooLow {
                fps: req.params.folder_fps,
                frame: frames - 1,
                traversal: p.name.clone(),
                seconds: last_ns / 1e9,
                min_fps: (frames - 1) as f64 * 1e9 / (i64::MAX as f64),
            });
        }
    }
    Ok(())
}

/// The traversals the inputs make, and warnings about what of them is not read.
fn plan_traversals(req: &DecodeRequest) -> Result<Plan> {
    if req.inputs.is_empty() {
        return Err(Error::NoInputs);
    }
    let mut plans: Vec<TraversalPlan> = Vec::new();
    let mut warnings = Vec::new();
    let mut seen: Vec<(&PathBuf, std::fs::Metadata)> = Vec::new();
    for input in &req.inputs {
        let meta = std::fs::metadata(input).map_err(|source| Error::OpenInput {
            path: input.clone(),
            source,
        })?;
        if let Some((first, _)) = seen.iter().find(|(_, m)| tables::same_file(m, &meta)) {
            return Err(Error::SameInput {
                first: first.to_path_buf(),
                second: input.clone(),
                kind: if meta.is_dir() { "folder" } else { "file" },
            });
        }
        seen.push((input, meta.clone()));
        if !meta.is_dir() && !meta.is_file() {
            return Err(mcap_source::McapError::NotSeekable {
                path: input.display().to_string(),
            }
            .into());
        }
        if meta.is_dir() {
            plans.extend(plan_folder(input, &mut warnings)?);
        } else if mcap_source::is_mcap(input) {
            let topics = choose_topics(input, &req.topics)?;
            plans.push(TraversalPlan {
                name: stem(input),
                inputs: vec![PlannedInput::Mcap {
                    path: input.clone(),
                    topics,
                }],
            });
        } else if is_image_file(input) {
            return Err(Error::SingleImage {
                path: input.clone(),
            });
        } else {
            return Err(Error::NotAnInput {
                path: input.clone(),
            });
        }
    }
    refuse_selection_without_recording(req, &plans)?;
    if let Some(name) = &req.traversal {
        let inputs = plans.into_iter().flat_map(|p| p.inputs).collect();
        return Ok(Plan {
            traversals: vec![TraversalPlan {
                name: name.clone(),
                inputs,
            }],
            warnings,
        });
    }
    let out = one_traversal_per_topic(plans);
    let mut seen = std::collections::BTreeSet::new();
    for p in &out {
        if !seen.insert(p.name.clone()) {
            return Err(Error::SameTraversal {
                name: p.name.clone(),
            });
        }
    }
    Ok(Plan {
        traversals: out,
        warnings,
    })
}

/// The traversals of an input folder: the folder itself if it holds images, else each
/// sub-folder that does.
fn plan_folder(input: &Path, warnings: &mut Vec<String>) -> Result<Vec<TraversalPlan>> {
    let listing = list_folder(input)?;
    warnings.extend(listing.warnings);
    if !listing.images.is_empty() {
        for sub in &listing.dirs {
            if holds_images(sub) {
                warnings.push(format!(
                    "{}: a folder of images next to the images of {} is not read (a folder of images is one traversal; give the sub-folder as an input of its own to decode it)",
                    sub.display(),
                    input.display()
                ));
            }
        }
        return Ok(vec![TraversalPlan {
            name: stem(input),
            inputs: vec![PlannedInput::Files {
                folder: input.to_path_buf(),
                files: listing.images,
            }],
        }]);
    }
    let mut plans = Vec::new();
    for sub in &listing.dirs {
        let inner = list_folder(sub)?;
        warnings.extend(inner.warnings);
        if !inner.images.is_empty() {
            for deeper in inner.dirs.iter().filter(|d| holds_images(d)) {
                warnings.push(format!(
                    "{}: a folder of images next to the images of {} is not read (a folder of images is one traversal; give the sub-folder as an input of its own to decode it)",
                    deeper.display(),
                    sub.display()
                ));
            }
            plans.push(TraversalPlan {
                name: stem(sub),
                inputs: vec![PlannedInput::Files {
                    folder: sub.clone(),
                    files: inner.images,
                }],
            });
        } else if inner.dirs.iter().any(|d| holds_images(d)) {
            warnings.push(format!(
                "{}: holds no images itself, and folders of images two levels below an input are not read; give it as an input of its own",
                sub.display()
            ));
        }
    }
    if plans.is_empty() {
        return Err(Error::NoImages {
            path: input.to_path_buf(),
        });
    }
    Ok(plans)
}

/// Topics and time ranges select messages of recordings: with only image folders they would
/// be accepted and do nothing, so they are refused.
fn refuse_selection_without_recording(req: &DecodeRequest, plans: &[TraversalPlan]) -> Result<()> {
    let any_recording = plans
        .iter()
        .flat_map(|p| &p.inputs)
        .any(|i| matches!(i, PlannedInput::Mcap { .. }));
    if !any_recording && (!req.topics.is_empty() || req.start.is_some() || req.end.is_some()) {
        return Err(Error::SelectionWithoutRecording {
            inputs: req
                .inputs
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
        });
    }
    Ok(())
}

/// Several topics in one recording: one traversal per topic, named `file:topic`.
fn one_traversal_per_topic(plans: Vec<TraversalPlan>) -> Vec<TraversalPlan> {
    let mut out = Vec::new();
    for p in plans {
        match p.inputs.as_slice() {
            [PlannedInput::Mcap { path, topics }] if topics.len() > 1 => {
                for t in topics {
                    out.push(TraversalPlan {
                        name: format!("{}:{t}", p.name),
                        inputs: vec![PlannedInput::Mcap {
                            path: path.clone(),
                            topics: vec![t.clone()],
                        }],
                    });
                }
            }
            _ => out.push(p),
        }
    }
    out
}

/// A message waiting in the reorder window, smallest log time first.
struct Pending {
    log_time: u64,
    order: u64,
    message_index: u64,
    message: RawMessage,
}

impl PartialEq for Pending {
    fn eq(&self, o: &Self) -> bool {
        (self.log_time, self.order) == (o.log_time, o.order)
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Pending {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        (o.log_time, o.order).cmp(&(self.log_time, self.order))
    }
}

/// The job of one frame slot: what to decode and where it goes.
enum FrameJob {
    Message {
        schema: Result<ImageSchema, String>,
        message: RawMessage,
        place: FramePlace,
    },
    File {
        path: PathBuf,
        place: FramePlace,
    },
}

impl FrameJob {
    fn run(self, params: &Params) -> Result<Frame, (FramePlace, String)> {
        match self {
            FrameJob::Message {
                schema,
                message,
                place,
            } => {
                let schema = match schema {
                    Ok(s) => s,
                    Err(e) => return Err((place, e)),
                };
                let decoded = larc_decode::decode_message(schema, &message.data)
                    .and_then(|d| larc_decode::verify(&d, params.verify).map(|_| d));
                match decoded {
                    Ok(d) => Ok(d.into_frame(place)),
                    Err(e) => Err((place, e.to_string())),
                }
            }
            FrameJob::File { path, place } => {
                let decoded: Result<DecodedImage, String> = std::fs::read(&path)
                    .map_err(|e| e.to_string())
                    .and_then(|bytes| larc_decode::decode_file(&bytes).map_err(|e| e.to_string()))
                    .and_then(|d| {
                        larc_decode::verify(&d, params.verify)
                            .map(|_| d)
                            .map_err(|e| e.to_string())
                    });
                match decoded {
                    Ok(d) => Ok(d.into_frame(place)),
                    Err(e) => Err((place, e)),
                }
            }
        }
    }
}

/// Decodes the work items of one batch in parallel and writes the good frames; in order, so
/// the output does not depend on the thread count.
struct BatchSink<'a> {
    writer: TableWriter,
    work: Vec<FrameJob>,
    params: &'a Params,
    skip_bad: bool,
    skipped: Vec<Skipped>,
    progress: &'a Progress,
    /// The last stored time of each traversal, so that stored times follow frame order.
    clock: BTreeMap<String, i64>,
    /// Per traversal: frames whose header stamp ran backwards, and where it first did.
    backwards: BTreeMap<String, (u64, String)>,
}

impl BatchSink<'_> {
    fn push(&mut self, w: FrameJob) -> Result<()> {
        self.work.push(w);
        if self.work.len() >= BATCH {
            self.flush()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<()> {
        let work = std::mem::take(&mut self.work);
        let n = work.len() as u64;
        let params = self.params;
        let results: Vec<Result<Frame, (FramePlace, String)>> =
            work.into_par_iter().map(|w| w.run(params)).collect();
        let mut good = Vec::with_capacity(results.len());
        for r in results {
            match r {
                Ok(mut f) => {
                    // Frames are in log-time order (the order they were recorded in) and store
                    // their header stamps. A stamp earlier than the previous frame's (a camera
                    // clock stepping back, a driver restamping) is raised to it, so that stored
                    // times follow frame order as every later stage (time windows, live
                    // estimates) expects; the traversal is named in a warning.
                    if let Some(&last) = self.clock.get(&f.traversal)
                        && f.timestamp_ns < last
                    {
                        let e = self
                            .backwards
                            .entry(f.traversal.clone())
                            .or_insert_with(|| {
                                (
                                    0,
                                    format!(
                                        "{}{}: header stamp {} ns after {} ns",
                                        f.source,
                                        f.topic
                                            .as_ref()
                                            .map(|t| format!(
                                                ", topic {t}, message {}",
                                                f.message_index
                                            ))
                                            .unwrap_or_default(),
                                        f.timestamp_ns,
                                        last
                                    ),
                                )
                            });
                        e.0 += 1;
                        f.timestamp_ns = last;
                    }
                    self.clock.insert(f.traversal.clone(), f.timestamp_ns);
                    good.push(f)
                }
                Err((place, reason)) => {
                    if !self.skip_bad {
                        return Err(Error::BadFrame {
                            input: place.source,
                            topic: place.topic,
                            message_index: place.message_index,
                            reason,
                        });
                    }
                    self.skipped.push(Skipped {
                        traversal: place.traversal.clone(),
                        source: place.source.clone(),
                        topic: place.topic.clone(),
                        message_index: place.topic.as_ref().map(|_| place.message_index),
                        frame_index: Some(place.frame_index),
                        reason,
                    });
                }
            }
        }
        if !good.is_empty() {
            self.writer.write(&frames::to_batch(&good)?)?;
        }
        self.progress.inc(n);
        Ok(())
    }
}

/// Runs `larc decode`.
pub fn decode(req: &DecodeRequest, progress: &Progress) -> Result<DecodeSummary> {
    req.params.validate()?;
    let Plan {
        traversals: plans,
        mut warnings,
    } = plan(req)?;
    let inputs_given: Vec<&Path> = req.inputs.iter().map(PathBuf::as_path).collect();
    tables::refuse_overwriting_input(&req.out, &inputs_given)?;
    for w in &warnings {
        progress.note(&format!("warning: {w}"));
    }
    let out_dir = req
        .out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    if !out_dir.is_dir() {
        return Err(Error::NoOutputFolder { path: out_dir });
    }
    progress.start("decode", messages_to_decode(&plans));
    let (mut inputs, input_bytes) = hash_image_folders(&plans)?;

    let params_json = serde_json::json!({
        "topics": req.topics,
        "traversal": req.traversal,
        "skip_bad": req.skip_bad,
        "start": req.start,
        "end": req.end,
        "verify": req.params.verify,
        "folder_fps": req.params.folder_fps,
    });
    let mut prov = Provenance::new(Table::Frames, "decode", params_json);
    let mut fatal_skips = Vec::new();
    let mut sink = BatchSink {
        writer: TableWriter::create(&req.out, Table::Frames)?,
        work: Vec::new(),
        params: &req.params,
        skip_bad: req.skip_bad,
        skipped: Vec::new(),
        progress,
        clock: BTreeMap::new(),
        backwards: BTreeMap::new(),
    };
    let mut window = Window::default();
    let counts = decode_traversals(
        req,
        &plans,
        &mut sink,
        &mut inputs,
        &mut fatal_skips,
        &mut window,
    )?;
    sink.flush()?;
    let mut skipped = sink.skipped;
    skipped.extend(fatal_skips);
    for (traversal, (n, first)) in &sink.backwards {
        let w = format!(
            "traversal {traversal}: the header stamps of {n} frame(s) run backwards against the recording's time order (first: {first}); frames are in log-time order, and those frames store the previous frame's time so that time follows frame order"
        );
        progress.note(&format!("warning: {w}"));
        warnings.push(w);
    }
    refuse_empty_output(req, sink.writer.rows(), &window, &skipped)?;
    for (name, hash) in inputs {
        prov = prov.with_input(name, hash.unwrap_or_default());
    }
    let mut prov = prov.with_traversals(counts.clone());
    if !skipped.is_empty() {
        prov = prov.with_extra("skipped", serde_json::to_string(&skipped)?);
    }
    let written = sink.writer.finish(&prov)?;
    progress.finish();
    Ok(DecodeSummary {
        out: written.path,
        rows: written.rows,
        bytes: written.bytes,
        traversals: counts,
        skipped,
        input_bytes,
        warnings,
    })
}

/// Frames the plans will offer for decoding (the progress total): every image file and every
/// message of the chosen topics.
fn messages_to_decode(plans: &[TraversalPlan]) -> u64 {
    plans
        .iter()
        .flat_map(|p| &p.inputs)
        .map(|i| match i {
            PlannedInput::Files { files, .. } => files.len() as u64,
            PlannedInput::Mcap { path, topics } => mcap_source::summarize(path)
                .map(|s| {
                    s.channels
                        .iter()
                        .filter(|c| topics.contains(&c.topic))
                        .map(|c| c.messages)
                        .sum()
                })
                .unwrap_or(0),
        })
        .sum()
}

/// An input's name and, once known, its identity.
type InputIdentity = (String, Option<String>);

/// Every input's name and identity, in plan order, and the bytes of all inputs. Image folders
/// are hashed up front; recordings while they are streamed (one read), so their identity is
/// filled in by [`decode_traversals`]. The identities go into the footer with the frame counts
/// when the table is complete.
fn hash_image_folders(plans: &[TraversalPlan]) -> Result<(Vec<InputIdentity>, u64)> {
    let mut inputs: Vec<InputIdentity> = Vec::new();
    let mut input_bytes = 0;
    for p in plans {
        for i in &p.inputs {
            match i {
                PlannedInput::Mcap { path, .. } => {
                    input_bytes += std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
                    inputs.push((path.display().to_string(), None));
                }
                PlannedInput::Files { folder, files } => {
                    let mut h = blake3::Hasher::new();
                    for f in files {
                        let bytes = std::fs::read(f).map_err(|source| Error::ReadImage {
                            path: f.clone(),
                            source,
                        })?;
                        input_bytes += bytes.len() as u64;
                        h.update(
                            f.file_name()
                                .map(|n| n.to_string_lossy().into_owned())
                                .unwrap_or_default()
                                .as_bytes(),
                        );
                        h.update(&(bytes.len() as u64).to_le_bytes());
                        h.update(&bytes);
                    }
                    inputs.push((
                        folder.display().to_string(),
                        Some(tables::identity(h.finalize())),
                    ));
                }
            }
        }
    }
    Ok((inputs, input_bytes))
}

/// Feeds every planned input into the sink, traversal by traversal, filling in the identity
/// of each recording as it is read; returns the frames of each traversal.
fn decode_traversals(
    req: &DecodeRequest,
    plans: &[TraversalPlan],
    sink: &mut BatchSink<'_>,
    inputs: &mut [InputIdentity],
    fatal_skips: &mut Vec<Skipped>,
    window: &mut Window,
) -> Result<TraversalCounts> {
    let mut input_slot = 0;
    let mut counts = TraversalCounts::new();
    for p in plans {
        let mut frame_index: u32 = 0;
        let mut joined = Joined {
            previous: None,
            window: &mut *window,
        };
        for input in &p.inputs {
            match input {
                PlannedInput::Files { files, .. } => {
                    input_slot += 1;
                    for (i, f) in files.iter().enumerate() {
                        let period_ns = 1e9 / req.params.folder_fps;
                        let place = FramePlace {
                            traversal: p.name.clone(),
                            frame_index,
                            fallback_time_ns: (f64::from(frame_index) * period_ns).round() as i64,
                            source: f.display().to_string(),
                            topic: None,
                            message_index: i as u64,
                        };
                        sink.push(FrameJob::File {
                            path: f.clone(),
                            place,
                        })?;
                        frame_index += 1;
                    }
                }
                PlannedInput::Mcap { path, topics } => {
                    let (next, identity) = decode_mcap(
                        req,
                        &p.name,
                        path,
                        topics,
                        frame_index,
                        sink,
                        fatal_skips,
                        &mut joined,
                    )?;
                    frame_index = next;
                    // A recording read only in part (--skip-bad) is hashed separately.
                    let identity = match identity {
                        Some(id) => id,
                        None => tables::hash_file(path)?,
                    };
                    if let Some(slot) = inputs.get_mut(input_slot) {
                        slot.1 = Some(identity);
                    }
                    input_slot += 1;
                }
            }
        }
        sink.flush()?;
        counts.insert(p.name.clone(), frame_index);
    }
    Ok(counts)
}

/// Nothing decoded is an error, saying why: the time window selected no message, or every
/// frame was bad.
fn refuse_empty_output(
    req: &DecodeRequest,
    rows: u64,
    window: &Window,
    skipped: &[Skipped],
) -> Result<()> {
    if rows == 0 && (req.start.is_some() || req.end.is_some()) && window.selected == 0 {
        return Err(Error::NothingSelected {
            window: window_text(req.start, req.end),
            ranges: window.ranges.clone(),
        });
    }
    if rows == 0 {
        return Err(Error::NothingDecoded {
            skipped: skipped.len(),
            first_skipped: skipped.first().map(|s| s.reason.clone()),
        });
    }
    Ok(())
}

/// How `--start`/`--end` selected messages, for the error when they selected none.
#[derive(Default)]
struct Window {
    /// Messages of the chosen topics inside the window.
    selected: u64,
    /// Per recording, the log times of its messages on the chosen topics.
    ranges: Vec<String>,
}

/// Where the inputs of one traversal have got to, so that joined inputs (`--traversal`) are
/// checked to follow one another in time.
struct Joined<'w> {
    /// The input before and its last log time.
    previous: Option<(String, u64)>,
    window: &'w mut Window,
}

/// Streams one recording's selected topics into the sink; returns the next frame index.
#[allow(clippy::too_many_arguments)]
fn decode_mcap(
    req: &DecodeRequest,
    traversal: &str,
    path: &Path,
    topics: &[String],
    mut frame_index: u32,
    sink: &mut BatchSink<'_>,
    fatal: &mut Vec<Skipped>,
    joined: &mut Joined<'_>,
) -> Result<(u32, Option<String>)> {
    let mut reader = McapMessages::open(path)?;
    // Message indices count the messages of a topic in file order, over all its channels (a
    // recorder makes a second channel for a topic whose publisher changed QoS).
    let mut per_topic: BTreeMap<String, u64> = BTreeMap::new();
    let mut topic_range: Option<(u64, u64)> = None;
    let previous = joined.previous.take();
    let mut schemas: BTreeMap<u16, Result<ImageSchema, String>> = BTreeMap::new();
    let mut heap: BinaryHeap<Pending> = BinaryHeap::new();
    let mut order = 0u64;
    let mut first_ns: Option<u64> = None;
    let source = path.display().to_string();
    let mut emitter = Emitter {
        traversal,
        source: &source,
        previous: &previous,
        checked_join: false,
        last_emitted: None,
    };

    // A record the reader could not read, skipped with `--skip-bad`.
    let unreadable = |e: &mcap_source::McapError| Skipped {
        traversal: traversal.to_owned(),
        source: source.clone(),
        topic: None,
        message_index: None,
        frame_index: None,
        reason: e.to_string(),
    };
    while let Some(next) = reader.next_message() {
        let message = match next {
            Ok(m) => m,
            Err(e) if e.is_skippable() && req.skip_bad => {
                fatal.push(unreadable(&e));
                continue;
            }
            Err(e @ mcap_source::McapError::Truncated { .. }) if req.skip_bad => {
                fatal.push(unreadable(&e));
                break;
            }
            Err(e) => return Err(Error::Unreadable(e)),
        };
        if !topics.contains(&message.channel.topic) {
            continue;
        }
        let id = message.channel.id;
        schemas
            .entry(id)
            .or_insert_with(|| recognise_schema(&message.channel));
        if let Some(Err(e)) = schemas.get(&id)
            && !req.skip_bad
        {
            return Err(Error::TopicSchema {
                input: source,
                topic: message.channel.topic.clone(),
                problem: e.clone(),
            });
        }
        let index = per_topic.entry(message.channel.topic.clone()).or_insert(0);
        let message_index = *index;
        *index += 1;
        topic_range = Some(match topic_range {
            None => (message.log_time, message.log_time),
            Some((a, b)) => (a.min(message.log_time), b.max(message.log_time)),
        });
        let first = *first_ns.get_or_insert(message.log_time);
        if let Some(s) = req.start
            && message.log_time < s.resolve(first)
        {
            continue;
        }
        if let Some(e) = req.end
            && message.log_time > e.resolve(first)
        {
            continue;
        }
        joined.window.selected += 1;
        heap.push(Pending {
            log_time: message.log_time,
            order,
            message_index,
            message,
        });
        order += 1;
        if heap.len() > REORDER_WINDOW
            && let Some(p) = heap.pop()
        {
            emitter.emit(p, sink, &mut frame_index, &schemas)?;
        }
    }
    while let Some(p) = heap.pop() {
        emitter.emit(p, sink, &mut frame_index, &schemas)?;
    }
    let last_emitted = emitter.last_emitted;
    joined
        .window
        .ranges
        .push(log_time_range(&source, topic_range, first_ns));
    joined.previous = match last_emitted {
        Some(end) => Some((source.clone(), end)),
        None => previous,
    };
    Ok((frame_index, reader.identity()))
}

/// The image schema of a channel, or why it has none.
fn recognise_schema(c: &mcap_source::ChannelInfo) -> Result<ImageSchema, String> {
    match ImageSchema::recognise(
        &c.schema_name,
        &c.schema_encoding,
        &c.schema_data,
        &c.message_encoding,
    ) {
        Ok(Some(s)) => Ok(s),
        Ok(None) => Err(format!("schema `{}` is not an image schema", c.schema_name)),
        Err(e) => Err(e.to_string()),
    }
}

/// The log times of a recording's messages on the chosen topics, for the error when
/// `--start`/`--end` selected none.
fn log_time_range(source: &str, topic_range: Option<(u64, u64)>, first_ns: Option<u64>) -> String {
    match (topic_range, first_ns) {
        (Some((a, b)), Some(f)) => format!(
            "{source}: {a} … {b} ns (+{:.3} … +{:.3} s)",
            a.saturating_sub(f) as f64 / 1e9,
            b.saturating_sub(f) as f64 / 1e9
        ),
        _ => format!("{source}: no messages on the chosen topics"),
    }
}

/// Hands the messages leaving the reorder window to the sink as frames, checking that the
/// recording starts after the input joined before it and that its messages stay in time order.
struct Emitter<'a> {
    traversal: &'a str,
    source: &'a str,
    /// The input joined before this one and its last log time.
    previous: &'a Option<(String, u64)>,
    checked_join: bool,
    /// The log time of the last message handed on.
    last_emitted: Option<u64>,
}

impl Emitter<'_> {
    fn emit(
        &mut self,
        p: Pending,
        sink: &mut BatchSink<'_>,
        frame_index: &mut u32,
        schemas: &BTreeMap<u16, Result<ImageSchema, String>>,
    ) -> Result<()> {
        let (source, traversal) = (self.source, self.traversal);
        if !self.checked_join {
            self.checked_join = true;
            if let Some((before, end)) = self.previous
                && p.log_time < *end
            {
                return Err(Error::JoinBackwards {
                    input: source.to_owned(),
                    topic: p.message.channel.topic.clone(),
                    log_time: p.log_time,
                    before: before.clone(),
                    end: *end,
                    traversal: traversal.to_owned(),
                });
            }
        }
        if let Some(l) = self.last_emitted
            && p.log_time < l
        {
            return Err(Error::OutOfOrder {
                input: source.to_owned(),
                topic: p.message.channel.topic.clone(),
                message_index: p.message_index,
                log_time: p.log_time,
                window: REORDER_WINDOW,
            });
        }
        self.last_emitted = Some(p.log_time);
        let schema = schemas
            .get(&p.message.channel.id)
            .cloned()
            .unwrap_or_else(|| Err("channel has no schema".to_owned()));
        let place = FramePlace {
            traversal: traversal.to_owned(),
            frame_index: *frame_index,
            fallback_time_ns: i64::try_from(p.log_time).unwrap_or(i64::MAX),
            source: source.to_owned(),
            topic: Some(p.message.channel.topic.clone()),
            message_index: p.message_index,
        };
        *frame_index = frame_index.checked_add(1).ok_or(Error::TooManyFrames)?;
        sink.push(FrameJob::Message {
            schema,
            message: p.message,
            place,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_bounds_parse() {
        assert_eq!(
            TimeBound::parse("1700000000123456789").unwrap(),
            TimeBound::AbsoluteNs(1_700_000_000_123_456_789)
        );
        assert_eq!(
            TimeBound::parse("1700000000.5s").unwrap(),
            TimeBound::AbsoluteNs(1_700_000_000_500_000_000)
        );
        assert_eq!(
            TimeBound::parse("+2.5").unwrap(),
            TimeBound::RelativeNs(2_500_000_000)
        );
        assert_eq!(
            TimeBound::parse("+3s").unwrap(),
            TimeBound::RelativeNs(3_000_000_000)
        );
        assert!(
            TimeBound::parse("yesterday")
                .unwrap_err()
                .to_string()
                .contains("not a time")
        );
        assert!(matches!(
            TimeBound::parse("+-1"),
            Err(Error::NotATime { text }) if text == "+-1"
        ));
        assert_eq!(TimeBound::RelativeNs(5).resolve(10), 15);
    }
}
