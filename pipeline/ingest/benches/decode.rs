//! Decode throughput and memory.
//!
//! `cargo bench -p larc --bench decode` reports, in one run:
//! 1. `larc decode` on the three Gardens Point recordings (600 JPEG frames), in frames/s and
//!    MB/s, next to the raw cost of JPEG-decoding the same 600 images with the `image` crate
//!    on the same cores (the reference: decode with full verification is JPEG decoding plus
//!    the container work, so the ratio shows the overhead of everything else);
//! 2. peak RSS while decoding a multi-GB recording built on the fly (`LARC_BENCH_GB`, default
//!    3), showing that memory does not grow with the recording.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

use std::path::{Path, PathBuf};
use std::time::Instant;

use larc_ingest::decode::{DecodeRequest, decode};
use larc_io::progress::Progress;
use rayon::prelude::*;

fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared")
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map(|kb| kb / 1024.0)
        .unwrap_or(f64::NAN)
}

fn reset_peak_rss() {
    // Linux: writing 5 to clear_refs resets VmHWM to the current RSS.
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

fn main() {
    let fixtures: Vec<PathBuf> = [
        "gardens_point_day_left.mcap",
        "gardens_point_day_right.mcap",
        "gardens_point_night_right.mcap",
    ]
    .iter()
    .map(|n| shared().join("fixtures/mcap").join(n))
    .collect();
    let jpegs: Vec<Vec<u8>> = ["day_left", "day_right", "night_right"]
        .iter()
        .flat_map(|t| {
            let dir = shared().join("datasets/gardens_point_walking").join(t);
            (0..200).map(move |i| std::fs::read(dir.join(format!("Image{i:03}.jpg"))).unwrap())
        })
        .collect();
    let input_mb: f64 = fixtures
        .iter()
        .map(|p| std::fs::metadata(p).unwrap().len() as f64)
        .sum::<f64>()
        / 1e6;
    let tmp = tempfile::tempdir().unwrap();
    let threads = rayon::current_num_threads();

    println!(
        "## decode throughput: Gardens Point recordings, {} frames, {input_mb:.1} MB, {threads} threads",
        jpegs.len()
    );
    let mut larc_s = Vec::new();
    let mut jpeg_s = Vec::new();
    for round in 0..5 {
        let req = DecodeRequest {
            inputs: fixtures.clone(),
            out: tmp.path().join(format!("frames{round}.parquet")),
            ..DecodeRequest::default()
        };
        let t = Instant::now();
        let summary = decode(&req, &Progress::hidden()).unwrap();
        larc_s.push(t.elapsed().as_secs_f64());
        assert_eq!(summary.rows, 600);
        std::fs::remove_file(&req.out).unwrap();

        let t = Instant::now();
        let pixels: usize = jpegs
            .par_iter()
            .map(|j| image::load_from_memory(j).unwrap().to_rgb8().len())
            .sum();
        jpeg_s.push(t.elapsed().as_secs_f64());
        assert!(pixels > 0);
    }
    let (larc_s, jpeg_s) = (median(larc_s), median(jpeg_s));
    let n = jpegs.len() as f64;
    println!(
        "larc decode (full verification): {:.0} frames/s, {:.1} MB/s ({:.3} s)",
        n / larc_s,
        input_mb / larc_s,
        larc_s
    );
    println!(
        "image crate JPEG decode only:    {:.0} frames/s, {:.1} MB/s ({:.3} s)",
        n / jpeg_s,
        input_mb / jpeg_s,
        jpeg_s
    );
    println!("ratio larc / JPEG decode: {:.2}", larc_s / jpeg_s);

    // ---- bounded memory on a recording far larger than the working set ----
    let gb: f64 = std::env::var("LARC_BENCH_GB")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3.0);
    let big = tmp.path().join("big.mcap");
    let schema = {
        let bytes = std::fs::read(&fixtures[0]).unwrap();
        let s = mcap::Summary::read(&bytes).unwrap().unwrap();
        s.schemas.values().next().unwrap().data.to_vec()
    };
    let messages: Vec<Vec<u8>> = {
        let bytes = std::fs::read(&fixtures[0]).unwrap();
        mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap().data.into_owned())
            .collect()
    };
    let t = Instant::now();
    let mut written = 0u64;
    let mut count = 0u64;
    {
        let file = std::io::BufWriter::new(std::fs::File::create(&big).unwrap());
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(1)
            .chunk_size(Some(4 << 20))
            .create(file)
            .unwrap();
        let sid = w
            .add_schema("sensor_msgs/msg/CompressedImage", "ros2msg", &schema)
            .unwrap();
        let ch = w
            .add_channel(sid, "/camera/image/compressed", "cdr", &Default::default())
            .unwrap();
        while (written as f64) < gb * 1e9 {
            let m = &messages[(count % messages.len() as u64) as usize];
            let time = 1_700_000_000_000_000_000 + count * 50_000_000;
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: count as u32,
                    log_time: time,
                    publish_time: time,
                },
                m,
            )
            .unwrap();
            written += m.len() as u64;
            count += 1;
        }
        w.finish().unwrap();
    }
    let size = std::fs::metadata(&big).unwrap().len();
    println!(
        "\n## bounded memory: built a {:.2} GB recording of {count} frames in {:.1} s",
        size as f64 / 1e9,
        t.elapsed().as_secs_f64()
    );
    drop(messages);
    reset_peak_rss();
    let before = peak_rss_mb();
    let req = DecodeRequest {
        inputs: vec![big.clone()],
        out: tmp.path().join("big.parquet"),
        params: larc_decode::Params {
            verify: larc_decode::Verify::Header,
            ..Default::default()
        },
        ..DecodeRequest::default()
    };
    let t = Instant::now();
    let summary = decode(&req, &Progress::hidden()).unwrap();
    let secs = t.elapsed().as_secs_f64();
    assert_eq!(summary.rows, count);
    println!(
        "larc decode --verify header: {count} frames in {secs:.1} s ({:.0} frames/s, {:.0} MB/s); peak RSS {:.0} MB (before: {before:.0} MB) for a {:.2} GB input",
        count as f64 / secs,
        size as f64 / 1e6 / secs,
        peak_rss_mb(),
        size as f64 / 1e9
    );
}
