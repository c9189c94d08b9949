//! Generates the synthetic data set into a folder, printing progress and timing.
//!
//! `cargo run --release -p larc-datasets --example generate -- OUT_DIR [small|full] [seed]`

use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = args
        .next()
        .ok_or("usage: generate OUT_DIR [small|full] [seed]")?;
    let size: larc_datasets::Size = args.next().unwrap_or_else(|| "full".into()).parse()?;
    let seed: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(1);
    let t = Instant::now();
    let last = std::sync::atomic::AtomicUsize::new(0);
    let m = larc_datasets::generate(std::path::Path::new(&out), size, seed, &|done, total| {
        let pct = done * 10 / total.max(1);
        if last.fetch_max(pct, std::sync::atomic::Ordering::Relaxed) < pct {
            eprintln!("{done}/{total} frames, {:.1} s", t.elapsed().as_secs_f64());
        }
    })?;
    let s = t.elapsed().as_secs_f64();
    let bytes: u64 = m
        .panoramas
        .iter()
        .map(|p| p.bytes)
        .chain(m.traversals.iter().map(|t| t.bytes))
        .sum();
    eprintln!(
        "{} frames in {s:.2} s ({:.0} frames/s), {:.1} MB",
        m.frame_count(),
        m.frame_count() as f64 / s,
        bytes as f64 / 1e6
    );
    Ok(())
}
