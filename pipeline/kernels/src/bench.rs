//! `larc bench`: speed measured on the user's own data.
//!
//! `larc bench frontend` times keypoints + histograms per frame on a frames table at the frames'
//! own size, with JPEG decoding done beforehand and excluded: single-threaded (median ms per
//! frame, and its split into scale space, DoG scan, keypoint refinement and histograms), and
//! throughput over frames with the requested number of threads. With `--opencv` it also times
//! OpenCV's SIFT detector on the same grey images in the same run (the reference of issue 3),
//! when Python with `cv2` is available.

use std::path::Path;
use std::time::Instant;

use larc_keypoints::{Detector, DogPyramid, GrayF32};
use larc_schemas::pixels::{GrayImage, RgbImage};
use larc_schemas::{Table, frames};
use rayon::prelude::*;
use serde::Serialize;

use larc_io::tables::TableReader;

use crate::{Error, Result};

/// The OpenCV reference script (also used by the keypoints crate's benchmark).
const OPENCV_SCRIPT: &str = include_str!("../../../stages/keypoints/benches/opencv_sift.py");

/// What `larc bench frontend` measured.
#[derive(Clone, Debug, Serialize)]
pub struct FrontendReport {
    /// Frames measured.
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    /// Median single-threaded cost of keypoints + histograms per frame.
    pub ms_per_frame: f64,
    pub keypoints_ms: f64,
    pub histograms_ms: f64,
    /// Split of the keypoints cost.
    pub scale_space_ms: f64,
    pub dog_scan_ms: f64,
    pub refinement_ms: f64,
    /// Frames per second with one thread and with `threads` threads.
    pub fps_1_thread: f64,
    pub threads: usize,
    pub fps_threads: f64,
    /// OpenCV SIFT `detect` on the same grey images, one thread, same run.
    pub opencv_ms_per_frame: Option<f64>,
    /// `ms_per_frame / opencv_ms_per_frame` (issue 3's target: at most 0.25).
    pub ratio_to_opencv: Option<f64>,
    pub opencv_version: Option<String>,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1000.0
}

/// Decoded frames, ready for the front end.
struct Decoded {
    gray: GrayImage,
    float: GrayF32,
    rgb: RgbImage,
}

/// Centre-crops to the aspect ratio of `size` and resizes (area-like filter) to it.
fn resized(rgb: RgbImage, size: Option<(u32, u32)>) -> Result<RgbImage> {
    let Some((w, h)) = size else { return Ok(rgb) };
    let img = image::RgbImage::from_raw(rgb.width, rgb.height, rgb.pixels)
        .ok_or(Error::BenchFrameSize)?;
    let (sw, sh) = (img.width(), img.height());
    let (cw, ch) = if u64::from(sw) * u64::from(h) > u64::from(sh) * u64::from(w) {
        ((u64::from(sh) * u64::from(w) / u64::from(h)) as u32, sh)
    } else {
        (sw, (u64::from(sw) * u64::from(h) / u64::from(w)) as u32)
    };
    let crop = image::imageops::crop_imm(&img, (sw - cw) / 2, (sh - ch) / 2, cw, ch).to_image();
    let out = image::imageops::resize(&crop, w, h, image::imageops::FilterType::Triangle);
    Ok(RgbImage {
        width: w,
        height: h,
        pixels: out.into_raw(),
    })
}

fn load(path: &Path, limit: usize, size: Option<(u32, u32)>) -> Result<Vec<Decoded>> {
    let mut reader = TableReader::open_with_batch_size(path, Table::Frames, 32)?;
    let origin = reader.origin();
    let mut out = Vec::new();
    for batch in reader.by_ref() {
        for f in frames::from_batch(&batch?, &origin)? {
            if out.len() >= limit {
                return Ok(out);
            }
            let rgb = larc_schemas::pixels::decode_rgb(f.format, f.width, f.height, &f.data)
                .map_err(|source| Error::BenchFrame {
                    origin: origin.clone(),
                    frame: f.frame_index,
                    source: Box::new(source),
                })?;
            let rgb = resized(rgb, size)?;
            let gray = rgb.to_gray();
            let float = GrayF32::from_gray(&gray)?;
            out.push(Decoded { gray, float, rgb });
        }
    }
    if out.is_empty() {
        return Err(Error::NoFramesToMeasure { origin });
    }
    Ok(out)
}

fn front_end(
    d: &Decoded,
    det: &mut Detector,
    kp: &larc_keypoints::Params,
    hist: &larc_histograms::Params,
) -> Result<usize> {
    let keypoints = det.detect(&d.gray, kp)?;
    Ok(larc_histograms::describe(&d.rgb, &rows(&keypoints), hist)?.len())
}

fn rows(keypoints: &[larc_keypoints::Keypoint]) -> Vec<larc_schemas::keypoints::KeypointRow> {
    keypoints
        .iter()
        .enumerate()
        .map(|(i, k)| larc_schemas::keypoints::KeypointRow {
            traversal: String::new(),
            frame_index: 0,
            keypoint: i as u32,
            x: k.x,
            y: k.y,
            sigma: k.sigma,
            octave: k.octave,
            layer: k.layer,
            response: k.response,
            orientation: k.orientation,
        })
        .collect()
}

/// Runs the front-end benchmark.
pub fn frontend(
    path: &Path,
    threads: usize,
    limit: usize,
    repeats: usize,
    size: Option<(u32, u32)>,
    opencv: bool,
) -> Result<FrontendReport> {
    // At the frames' own size: no working-size downscale.
    let kp = larc_keypoints::Params {
        working_size: 0,
        ..Default::default()
    };
    let hist = larc_histograms::Params::default();
    let frames = load(path, limit, size)?;
    let repeats = repeats.max(1);
    let mut det = Detector::new();
    let mut pyramid = DogPyramid::default();
    // Warm-up: buffers allocated, caches and page tables touched.
    for d in &frames {
        front_end(d, &mut det, &kp, &hist)?;
    }
    let (mut total, mut kps, mut hists, mut space, mut built, mut refine) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    for _ in 0..repeats {
        for d in &frames {
            let t = Instant::now();
            let keypoints = det.detect(&d.gray, &kp)?;
            let k_ms = ms(t);
            let rows = rows(&keypoints);
            let t = Instant::now();
            std::hint::black_box(larc_histograms::describe(&d.rgb, &rows, &hist)?);
            let h_ms = ms(t);
            kps.push(k_ms);
            hists.push(h_ms);
            total.push(k_ms + h_ms);
            let t = Instant::now();
            pyramid.rebuild_scale_space(&d.float, &kp)?;
            space.push(ms(t));
            let t = Instant::now();
            pyramid.rebuild(&d.float, &kp)?;
            built.push(ms(t));
            let t = Instant::now();
            std::hint::black_box(pyramid.extrema(&kp));
            refine.push(ms(t));
        }
    }
    let throughput = |n: usize| -> Result<f64> {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(n).build()?;
        pool.install(|| -> Result<f64> {
            let t = Instant::now();
            for _ in 0..repeats {
                frames
                    .par_iter()
                    .map_init(Detector::new, |det, d| front_end(d, det, &kp, &hist))
                    .collect::<Result<Vec<usize>>>()?;
            }
            Ok((frames.len() * repeats) as f64 / t.elapsed().as_secs_f64())
        })
    };
    let fps_1 = throughput(1)?;
    let fps_n = throughput(threads.max(1))?;
    let (space, built) = (median(space), median(built));
    let ms_per_frame = median(total);
    let reference = if opencv {
        opencv_reference(&frames, repeats)?
    } else {
        None
    };
    Ok(FrontendReport {
        frames: frames.len(),
        width: frames[0].gray.width,
        height: frames[0].gray.height,
        ms_per_frame,
        keypoints_ms: median(kps),
        histograms_ms: median(hists),
        scale_space_ms: space,
        dog_scan_ms: (built - space).max(0.0),
        refinement_ms: median(refine),
        fps_1_thread: fps_1,
        threads: threads.max(1),
        fps_threads: fps_n,
        opencv_ms_per_frame: reference.as_ref().map(|r| r.0),
        ratio_to_opencv: reference.as_ref().map(|r| ms_per_frame / r.0),
        opencv_version: reference.map(|r| r.1),
    })
}

/// OpenCV's SIFT detector on the same grey images, if Python and `cv2` are there.
fn opencv_reference(frames: &[Decoded], repeats: usize) -> Result<Option<(f64, String)>> {
    let ok = std::process::Command::new("python3")
        .args(["-c", "import cv2"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !ok {
        return Ok(None);
    }
    let dir = tempfile::tempdir().map_err(Error::Io)?;
    for (i, d) in frames.iter().enumerate() {
        let img = image::GrayImage::from_raw(d.gray.width, d.gray.height, d.gray.pixels.clone())
            .ok_or(Error::BenchGreySize)?;
        img.save(dir.path().join(format!("{i:06}.png")))
            .map_err(Error::SaveImage)?;
    }
    let script = dir.path().join("opencv_sift.py");
    std::fs::write(&script, OPENCV_SCRIPT).map_err(Error::Io)?;
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(dir.path())
        .arg(repeats.to_string())
        .output()
        .map_err(Error::Io)?;
    if !out.status.success() {
        return Err(Error::OpencvFailed {
            stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        });
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).map_err(Error::OpencvNoJson)?;
    Ok(v["ms_per_frame"]
        .as_f64()
        .map(|m| (m, v["opencv"].as_str().unwrap_or("?").to_owned())))
}

/// Parses `640x480`.
pub fn parse_size(text: &str) -> Result<(u32, u32)> {
    let (w, h) = text
        .split_once(['x', 'X', '×'])
        .ok_or_else(|| Error::SizeSyntax {
            text: text.to_owned(),
        })?;
    let side = |s: &str| s.trim().parse::<u32>().map_err(Error::SizeSide);
    let (w, h) = (side(w)?, side(h)?);
    if w < 16 || h < 16 || w > larc_schemas::pixels::MAX_SIDE || h > larc_schemas::pixels::MAX_SIDE
    {
        return Err(Error::SizeOutOfRange {
            text: text.to_owned(),
        });
    }
    Ok((w, h))
}

/// The report as text.
pub fn render(r: &FrontendReport) -> String {
    let mut s = format!(
        "front end (keypoints + histograms), {} grey/colour frames at {}×{}, decode excluded\n\
         1 thread: {:.2} ms/frame median (keypoints {:.2}: scale space {:.2}, DoG scan {:.2}, refinement {:.2}; histograms {:.2})\n\
         throughput: {:.1} frames/s on 1 thread, {:.1} frames/s on {} threads ({:.2}×)\n",
        r.frames,
        r.width,
        r.height,
        r.ms_per_frame,
        r.keypoints_ms,
        r.scale_space_ms,
        r.dog_scan_ms,
        r.refinement_ms,
        r.histograms_ms,
        r.fps_1_thread,
        r.fps_threads,
        r.threads,
        r.fps_threads / r.fps_1_thread
    );
    match (r.opencv_ms_per_frame, r.ratio_to_opencv) {
        (Some(o), Some(ratio)) => {
            s += &format!(
                "OpenCV {} SIFT detect, 1 thread, same images: {o:.2} ms/frame; larc / OpenCV = {ratio:.3}\n",
                r.opencv_version.as_deref().unwrap_or("?")
            )
        }
        _ => {
            s += "OpenCV reference: not measured (use --opencv; needs python3 with cv2: pip install opencv-python-headless)\n"
        }
    }
    s
}
