//! The whole pipeline at scale: route archives of 1,000, 10,000 and 100,000 frames.
//!
//! `cargo bench -p larc --bench scale` (release) builds, for each size N, a reference route of N
//! frames and a query route of N frames as ROS 2 MCAP recordings (`sensor_msgs/msg/CompressedImage`,
//! JPEG), runs `larc run` over them (vocabulary from a fixed 1,000-frame training recording, so
//! the vocabulary is the same at every size; reference = the N-frame route, queries = the other
//! N-frame route, frame-aligned ground truth ±2, `tfidf.top_k` = 50 scores kept per query) and
//! reports per stage: wall time, frames/s and the peak RSS of the `larc` process while that stage
//! ran, then the peak RSS of the whole run (the kernel's high-water mark) and the cost of scoring
//! and filtering per query and per (query, location) pair, so the curve from 1k to 100k shows
//! how they grow with the map.
//!
//! Frames are the shared Gardens Point Walking images, 200 per traversal, repeated with a
//! perturbation per repetition (a 320×180 crop at a shifted offset of the 3× downscaled image,
//! a brightness change), JPEG-encoded at quality 80: `day_left` makes the reference route,
//! `day_right` (another viewpoint) the queries, repetition r of both routes getting the same
//! perturbation. Map images therefore repeat every 200 frames; the benchmark measures cost,
//! and its recall is low by construction (each place appears N/200 times on the map).
//!
//! **Dense case.** The same, but every repetition of the 200 places is the same, unperturbed
//! image (Gardens Point `day_left` repeated N/200 times as the map, `day_right` as the queries):
//! every query shares words with most of the map, the normal case for small vocabularies and
//! long routes through similar places, and the one where scores are queries × map. It runs with
//! the default parameters (`tfidf.top_k` = 1000) at N = 3,600 and 20,000, and with every score
//! kept (`tfidf.top_k = 0`, 13 M rows at N = 3,600), so that the memory of `score`, `filter`,
//! `metrics` and the whole run can be read against the map size.
//!
//! `LARC_SCALE_FRAMES` (default 100000) is the largest sparse size (sizes: 1000, 10000, 100000
//! up to it, and it if it is none of those); `LARC_SCALE_DENSE` (default `3600,20000`) and
//! `LARC_SCALE_DENSE_ALL` (default `3600`) the dense sizes; `LARC_SCALE_CASES` (default
//! `sparse,dense`) which cases run; `LARC_SCALE_DIR` the working folder (default
//! `target/scale`); `LARC_SCALE_KEEP=1` keeps the recordings and run folders;
//! `LARC_SCALE_ARGS` adds arguments to every `larc run` (the Ray engine: `--engine ray --address
//! HOST:PORT`). The peak RSS is then the coordinator's, not the tasks'.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::print_stdout
)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rayon::prelude::*;

const TRAIN_FRAMES: usize = 1000;
const SOURCE_FRAMES: usize = 200;
const W: u32 = 320;
const H: u32 = 180;
const TOP_K: u32 = 50;

fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared")
}

/// The 200 images of a Gardens Point traversal, downscaled by 3 with a margin for the crops.
fn sources(traversal: &str) -> Vec<image::RgbImage> {
    let dir = shared()
        .join("datasets/gardens_point_walking")
        .join(traversal);
    (0..SOURCE_FRAMES)
        .into_par_iter()
        .map(|i| {
            let img = image::open(dir.join(format!("Image{i:03}.jpg")))
                .unwrap()
                .to_rgb8();
            image::imageops::resize(&img, W + 16, H + 9, image::imageops::FilterType::Triangle)
        })
        .collect()
}

/// Frame `i` of a route: source `i mod 200`, perturbed as repetition `i / 200` says (`dense`:
/// every repetition the same, unperturbed).
fn frame(sources: &[image::RgbImage], i: usize, dense: bool) -> Vec<u8> {
    let src = &sources[i % SOURCE_FRAMES];
    let r = if dense { 0 } else { (i / SOURCE_FRAMES) as u32 };
    let (dx, dy) = ((r * 7) % 17, (r * 5) % 10);
    let gain = 0.85 + 0.3 * f64::from((r * 37) % 100) / 100.0;
    let mut crop = image::imageops::crop_imm(src, dx, dy, W, H).to_image();
    for p in crop.pixels_mut() {
        for c in &mut p.0 {
            *c = (f64::from(*c) * gain).round().min(255.0) as u8;
        }
    }
    let mut out = Vec::with_capacity(16 << 10);
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 80)
        .encode_image(&crop)
        .unwrap();
    out
}

#[derive(serde::Serialize)]
struct Time {
    sec: i32,
    nanosec: u32,
}
#[derive(serde::Serialize)]
struct Header {
    stamp: Time,
    frame_id: String,
}
#[derive(serde::Serialize)]
struct CompressedImage {
    header: Header,
    format: String,
    #[serde(with = "serde_bytes")]
    data: Vec<u8>,
}

/// The ROS 2 CompressedImage schema text as rosbag2 writes it (from a shared fixture).
fn schema_text() -> Vec<u8> {
    let bytes = std::fs::read(shared().join("fixtures/mcap/gardens_point_day_left.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    summary.schemas.values().next().unwrap().data.to_vec()
}

/// Writes frames `0..n` of a route as an MCAP recording at 5 frames/s; returns its size.
fn write_route(
    path: &Path,
    sources: &[image::RgbImage],
    n: usize,
    schema: &[u8],
    dense: bool,
) -> u64 {
    let file = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .chunk_size(Some(4 << 20))
        .create(file)
        .unwrap();
    let sid = w
        .add_schema("sensor_msgs/msg/CompressedImage", "ros2msg", schema)
        .unwrap();
    let ch = w
        .add_channel(sid, "/camera/image/compressed", "cdr", &Default::default())
        .unwrap();
    let base_ns: u64 = 1_700_000_000_000_000_000;
    for start in (0..n).step_by(512) {
        let end = (start + 512).min(n);
        let jpegs: Vec<Vec<u8>> = (start..end)
            .into_par_iter()
            .map(|i| frame(sources, i, dense))
            .collect();
        for (k, jpeg) in jpegs.into_iter().enumerate() {
            let i = start + k;
            let t = base_ns + i as u64 * 200_000_000;
            let msg = CompressedImage {
                header: Header {
                    stamp: Time {
                        sec: (t / 1_000_000_000) as i32,
                        nanosec: (t % 1_000_000_000) as u32,
                    },
                    frame_id: "camera".into(),
                },
                format: "jpeg".into(),
                data: jpeg,
            };
            let data = cdr::serialize::<_, _, cdr::CdrLe>(&msg, cdr::Infinite).unwrap();
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: i as u32,
                    log_time: t,
                    publish_time: t,
                },
                &data,
            )
            .unwrap();
        }
    }
    w.finish().unwrap();
    drop(w);
    std::fs::metadata(path).unwrap().len()
}

/// `LARC_SCALE_ARGS`: more arguments for every `larc run`, split at spaces (e.g. `--engine ray
/// --address 127.0.0.1:6390` to measure the Ray engine; see `pipeline/ray/loopback_cluster.sh`).
fn extra_args() -> Vec<String> {
    std::env::var("LARC_SCALE_ARGS")
        .unwrap_or_default()
        .split_whitespace()
        .map(str::to_owned)
        .collect()
}

fn kb_field(status: &str, key: &str) -> Option<u64> {
    status
        .lines()
        .find(|l| l.starts_with(key))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse().ok())
}

fn artifacts_done(run: &Path) -> usize {
    std::fs::read_to_string(run.join("manifest.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|m| m["artifacts"].as_object().map(|a| a.len()))
        .unwrap_or(0)
}

/// One node of the run, with the peak RSS seen while it ran.
struct Node {
    name: String,
    rows: u64,
    wall_s: f64,
    peak_mb: f64,
}

struct RunResult {
    nodes: Vec<Node>,
    wall_s: f64,
    peak_mb: f64,
    metrics: serde_json::Value,
}

/// Runs `larc run` under `/usr/bin/time` (for the exact high-water mark) while sampling the
/// process's RSS and the manifest every 20 ms, to attribute memory to the node that was running.
fn run_larc(dir: &Path, pipeline: &Path, run: &Path) -> RunResult {
    let larc = env!("CARGO_BIN_EXE_larc");
    let t0 = Instant::now();
    let mut child = Command::new("/usr/bin/time")
        .args(["-f", "maxrss_kb=%M"])
        .arg(larc)
        .arg("run")
        .arg(pipeline)
        .arg("--out")
        .arg(run)
        .args(["--json", "-q"])
        .args(extra_args())
        .current_dir(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let time_pid = child.id();
    let mut samples: Vec<(usize, u64)> = Vec::new();
    let stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut { stdout }, &mut s).unwrap();
        s
    });
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        let children =
            std::fs::read_to_string(format!("/proc/{time_pid}/task/{time_pid}/children"))
                .unwrap_or_default();
        if let Some(pid) = children.split_whitespace().next()
            && let Ok(status) = std::fs::read_to_string(format!("/proc/{pid}/status"))
            && let Some(rss) = kb_field(&status, "VmRSS:")
        {
            samples.push((artifacts_done(run), rss));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let status = child.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    let out = reader.join().unwrap();
    assert!(status.success(), "larc run failed:\n{err}");
    let peak_kb: u64 = err
        .lines()
        .filter_map(|l| l.strip_prefix("maxrss_kb="))
        .filter_map(|v| v.trim().parse().ok())
        .next_back()
        .unwrap_or(0);
    let report: serde_json::Value = serde_json::from_str(&out).unwrap();
    let nodes = report["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
        .map(|(i, n)| Node {
            name: n["name"].as_str().unwrap().to_owned(),
            rows: n["rows"].as_u64().unwrap_or(0),
            wall_s: n["wall_s"].as_f64().unwrap_or(0.0),
            peak_mb: samples
                .iter()
                .filter(|(done, _)| *done == i)
                .map(|&(_, kb)| kb as f64 / 1024.0)
                .fold(0.0, f64::max),
        })
        .collect();
    RunResult {
        nodes,
        wall_s,
        peak_mb: peak_kb as f64 / 1024.0,
        metrics: report["metrics"].clone(),
    }
}

fn sizes(var: &str, default: &str) -> Vec<usize> {
    std::env::var(var)
        .unwrap_or_else(|_| default.to_owned())
        .split(',')
        .filter_map(|v| v.trim().parse().ok())
        .collect()
}

/// The sparse sizes: 1,000, 10,000 and 100,000 up to `LARC_SCALE_FRAMES`, and it.
fn sparse_sizes() -> Vec<usize> {
    let max: usize = std::env::var("LARC_SCALE_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000);
    let mut v: Vec<usize> = [1_000, 10_000, 100_000]
        .into_iter()
        .filter(|&n| n <= max)
        .collect();
    if !v.contains(&max) {
        v.push(max);
    }
    v
}

/// What one node processes: frames of its traversal(s), or query steps.
fn frames_of(name: &str, n: usize, multistart_steps: usize) -> f64 {
    let q = n as f64;
    match name {
        "frames/train" | "keypoints/train" | "descriptors/train" | "words/train" | "vocabulary" => {
            TRAIN_FRAMES.min(n) as f64
        }
        // The route run plus `steps` steps from every start.
        p if p.starts_with("posteriors/") => q + q * multistart_steps as f64,
        _ => q,
    }
}

/// One point of a cost curve.
struct Point {
    n: usize,
    score_rows: u64,
    score_s: f64,
    score_mb: f64,
    filter_s: f64,
    index_s: f64,
    metrics_s: f64,
    metrics_mb: f64,
    peak_mb: f64,
}

/// A route pair of `n` frames each through `larc run`: `dense` routes repeat the 200 places
/// unperturbed (every query shares words with most of the map); `top_k` is written into the
/// pipeline (`None`: the default).
#[allow(clippy::too_many_arguments)]
fn run_point(
    root: &Path,
    label: &str,
    n: usize,
    dense: bool,
    top_k: Option<u32>,
    map_src: &[image::RgbImage],
    query_src: &[image::RgbImage],
    schema: &[u8],
    keep: bool,
) -> Point {
    let steps = 10; // hmm.steps default (the thesis' R)
    let dir = root.join(format!("{label}{n}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let t = Instant::now();
    let train_bytes = write_route(
        &dir.join("train.mcap"),
        map_src,
        TRAIN_FRAMES.min(n),
        schema,
        dense,
    );
    let map_bytes = write_route(&dir.join("map.mcap"), map_src, n, schema, dense);
    let query_bytes = write_route(&dir.join("query.mcap"), query_src, n, schema, dense);
    println!(
        "\n== {label}: {n} reference frames, {n} query frames: recordings {:.0} MB + {:.0} MB (+ {:.0} MB training) written in {:.1} s",
        map_bytes as f64 / 1e6,
        query_bytes as f64 / 1e6,
        train_bytes as f64 / 1e6,
        t.elapsed().as_secs_f64()
    );
    let pipeline = dir.join("pipeline.toml");
    let mut f = std::fs::File::create(&pipeline).unwrap();
    writeln!(
        f,
        "profile = \"thesis\"\n[inputs.train]\npath = \"train.mcap\"\n[inputs.map]\npath = \"map.mcap\"\n[inputs.query]\npath = \"query.mcap\"\n\n[roles]\nvocabulary = [\"train\"]\nreference = [\"map\"]\nqueries = [\"query\"]\n\n[ground_truth]\ntolerance = 2\n"
    )
    .unwrap();
    if let Some(k) = top_k {
        writeln!(f, "[tfidf]\ntop_k = {k}").unwrap();
    }
    drop(f);
    let r = run_larc(&dir, &pipeline, &dir.join("run"));
    println!(
        "{:<22} {:>9} {:>10} {:>11} {:>12}",
        "node", "rows", "wall s", "frames/s", "peak RSS MB"
    );
    for node in &r.nodes {
        let frames = frames_of(&node.name, n, steps);
        println!(
            "{:<22} {:>9} {:>10.2} {:>11.0} {:>12.0}",
            node.name,
            node.rows,
            node.wall_s,
            frames / node.wall_s.max(1e-9),
            node.peak_mb
        );
    }
    let lar = &r.metrics["lar"]["query"];
    let larc = &r.metrics["larc"]["query"];
    println!(
        "whole run: {:.1} s, peak RSS {:.0} MB; LA-R Recall@1 {:.3}, LA-RC Recall@1 {:.3}",
        r.wall_s,
        r.peak_mb,
        lar["recall_at_1"].as_f64().unwrap_or(f64::NAN),
        larc["recall_at_1"].as_f64().unwrap_or(f64::NAN)
    );
    let node = |name: &str| r.nodes.iter().find(|x| x.name == name);
    let wall = |name: &str| node(name).map_or(f64::NAN, |x| x.wall_s);
    let peak = |name: &str| node(name).map_or(f64::NAN, |x| x.peak_mb);
    let point = Point {
        n,
        score_rows: node("scores/query").map_or(0, |x| x.rows),
        score_s: wall("scores/query"),
        score_mb: peak("scores/query"),
        filter_s: wall("posteriors/query"),
        index_s: wall("location_index"),
        metrics_s: wall("metrics"),
        metrics_mb: peak("metrics"),
        peak_mb: r.peak_mb,
    };
    if !keep {
        let _ = std::fs::remove_dir_all(&dir);
    }
    point
}

fn print_curve(title: &str, curve: &[Point]) {
    let steps = 10;
    println!("\n{title}");
    println!(
        "{:>8} {:>12} {:>9} {:>10} {:>13} {:>9} {:>15} {:>8} {:>10} {:>11} {:>9}",
        "N",
        "score rows",
        "score s",
        "µs/query",
        "score RSS MB",
        "filter s",
        "µs/step",
        "index s",
        "metrics s",
        "metrics MB",
        "peak MB"
    );
    for p in curve {
        let q = p.n as f64;
        let filter_steps = q * (1 + steps) as f64;
        println!(
            "{:>8} {:>12} {:>9.2} {:>10.1} {:>13.0} {:>9.2} {:>15.1} {:>8.2} {:>10.2} {:>11.0} {:>9.0}",
            p.n,
            p.score_rows,
            p.score_s,
            p.score_s / q * 1e6,
            p.score_mb,
            p.filter_s,
            p.filter_s / filter_steps * 1e6,
            p.index_s,
            p.metrics_s,
            p.metrics_mb,
            p.peak_mb
        );
    }
}

fn main() {
    let root = std::env::var_os("LARC_SCALE_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/scale"));
    let keep = std::env::var_os("LARC_SCALE_KEEP").is_some();
    let cases = std::env::var("LARC_SCALE_CASES").unwrap_or_else(|_| "sparse,dense".to_owned());
    std::fs::create_dir_all(&root).unwrap();
    let t = Instant::now();
    let map_src = sources("day_left");
    let query_src = sources("day_right");
    let schema = schema_text();
    println!(
        "sources: 2 × {SOURCE_FRAMES} Gardens Point images, {W}×{H} JPEG q80 frames ({:.1} s)",
        t.elapsed().as_secs_f64()
    );
    let run = |label: &str, n: usize, dense: bool, top_k: Option<u32>| {
        run_point(
            &root, label, n, dense, top_k, &map_src, &query_src, &schema, keep,
        )
    };
    if cases.contains("sparse") {
        let curve: Vec<Point> = sparse_sizes()
            .into_iter()
            .map(|n| run("sparse", n, false, Some(TOP_K)))
            .collect();
        print_curve(
            &format!(
                "sparse cost curve (map size = query count = N, perturbed repetitions; scoring keeps the top {TOP_K} per query; filtering = route run + 10-step runs from every frame)"
            ),
            &curve,
        );
    }
    if cases.contains("dense") {
        let mut curve: Vec<Point> = sizes("LARC_SCALE_DENSE", "3600,20000")
            .into_iter()
            .map(|n| run("dense", n, true, None))
            .collect();
        print_curve(
            "dense cost curve (Gardens Point day_left / day_right repeated unperturbed: every query shares words with most of the map; default parameters, tfidf.top_k = 1000)",
            &curve,
        );
        curve = sizes("LARC_SCALE_DENSE_ALL", "3600")
            .into_iter()
            .map(|n| run("dense_all", n, true, Some(0)))
            .collect();
        print_curve(
            "dense, every score kept (tfidf.top_k = 0: queries × map rows)",
            &curve,
        );
    }
}
