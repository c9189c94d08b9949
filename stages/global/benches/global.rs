//! Speed of the whole-image channel, on one core unless the name says otherwise.
//!
//! Frames: 20 Gardens Point `day_left` frames (every 10th), decoded to grey (960 × 540) and
//! also resized to 640 × 480 with the crate's own resize (aspect ignored); decoding is not timed.
//!
//! - `describe_640x480`, `describe_960x540`: one shift-HOG descriptor (resize to 128 × 64,
//!   equalisation, gradients, cells, blocks), with a reused `HogDescriber`: the ms/frame of the
//!   front end. `prepare_reference` and `prepare_query` turn it into the forms the matcher reads.
//! - `pair`: one (query, location) similarity, 21 shifts (a one-location row, so the scratch
//!   is made once per call); `score_query_200`: one query against a 200-frame map
//!   (`ShiftHog::score_query`): the ms/query of a Gardens Point traversal (per-pair cost = time
//!   / 200, divan prints the throughput).
//! - `row_10000`: one query against 10,000 locations on this thread (`ShiftHog::similarities`);
//!   `row_10000_pool`: the same split over the default rayon pool
//!   (`ShiftHog::par_similarities`); `normalise_10000`: its z-exp normalisation.
//! - `shortlist_codes`: one query's compact code against the codes of 10,000 and 100,000
//!   locations, the best 500 kept; `shortlist_rerank_756`: the exact similarities of 500
//!   candidates and a 256-location sample (`ShiftHog::similarities_of`), what a shortlisted
//!   query computes instead of `row_10000`.
//! - `thumbnail_640x480`, `sad_row_10000`: the SeqSLAM baseline's front end and one query's
//!   differences to 10,000 thumbnails; `seqslam_step_10000`: one online SeqSLAM step (ds = 10,
//!   9 velocities, contrast enhancement) over 10,000 locations.
//!
//! Run with `cargo bench -p larc-global --bench global`.

#![allow(clippy::unwrap_used, clippy::panic)]

use std::sync::LazyLock;

use divan::counter::ItemsCount;
use divan::{Bencher, black_box};
use larc_global::preprocess::resize;
use larc_global::shortlist::{CompactCodes, hog_code};
use larc_global::{
    HogQuery, HogReference, NormaliseParams, SeqSlam, SeqSlamParams, ShiftHog, ShiftHogParams,
    Thumbnail, ThumbnailParams, normalise,
};
use larc_schemas::pixels::{GrayImage, PixelFormat, compressed_dimensions, decode_gray};

fn main() {
    divan::main();
}

const GARDENS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../../shared/datasets/gardens_point_walking/day_left"
);
const MAP: usize = 10_000;

/// The 20 frames at their native 960 × 540.
static NATIVE: LazyLock<Vec<GrayImage>> = LazyLock::new(|| {
    (0..20)
        .map(|i| {
            let path = format!("{GARDENS}/Image{:03}.jpg", i * 10);
            let data = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
            let (w, h) = compressed_dimensions(PixelFormat::Jpeg, &data).unwrap();
            decode_gray(PixelFormat::Jpeg, w, h, &data).unwrap()
        })
        .collect()
});

/// The 20 frames at 640 × 480.
static FRAMES: LazyLock<Vec<GrayImage>> = LazyLock::new(|| {
    NATIVE
        .iter()
        .map(|g| GrayImage {
            width: 640,
            height: 480,
            pixels: resize(g, 640, 480).unwrap(),
        })
        .collect()
});

static HOG: LazyLock<ShiftHog> =
    LazyLock::new(|| ShiftHog::new(&ShiftHogParams::default()).unwrap());

/// The 20 frames as references and queries, and a 10,000-location map of copies of them
/// (each its own allocation, as a real map's).
static PREPARED: LazyLock<(Vec<HogQuery>, Vec<HogReference>)> = LazyLock::new(|| {
    let d = HOG.describe_all(&FRAMES).unwrap();
    let q = HOG.queries(&d).unwrap();
    let r = (0..MAP)
        .map(|j| HOG.reference(&d[j % d.len()]).unwrap())
        .collect();
    (q, r)
});

#[divan::bench]
fn describe_640x480(bencher: Bencher<'_, '_>) {
    let mut describer = HOG.describer();
    let mut i = 0;
    bencher.bench_local(|| {
        i = (i + 1) % FRAMES.len();
        describer.describe(black_box(&FRAMES[i])).unwrap()
    });
}

#[divan::bench]
fn describe_960x540(bencher: Bencher<'_, '_>) {
    let mut describer = HOG.describer();
    let mut i = 0;
    bencher.bench_local(|| {
        i = (i + 1) % NATIVE.len();
        describer.describe(black_box(&NATIVE[i])).unwrap()
    });
}

#[divan::bench]
fn prepare_reference(bencher: Bencher<'_, '_>) {
    let d = HOG.describe(&FRAMES[0]).unwrap();
    bencher.bench_local(|| HOG.reference(black_box(&d)).unwrap());
}

#[divan::bench]
fn prepare_query(bencher: Bencher<'_, '_>) {
    let d = HOG.describe(&FRAMES[0]).unwrap();
    bencher.bench_local(|| HOG.query(black_box(&d)).unwrap());
}

#[divan::bench]
fn pair(bencher: Bencher<'_, '_>) {
    let (q, r) = &*PREPARED;
    let mut out = [0.0f32; 1];
    let mut i = 0;
    bencher.bench_local(|| {
        i = (i + 1) % q.len();
        HOG.similarities(black_box(&q[i]), &r[(i * 7 + 3) % 20..][..1], &mut out)
            .unwrap();
        out[0]
    });
}

#[divan::bench]
fn score_query_200(bencher: Bencher<'_, '_>) {
    let (q, r) = &*PREPARED;
    bencher
        .counter(ItemsCount::new(200usize))
        .bench_local(|| HOG.score_query(black_box(&q[5]), &r[..200]).unwrap());
}

#[divan::bench(sample_count = 20, sample_size = 1)]
fn row_10000(bencher: Bencher<'_, '_>) {
    let (q, r) = &*PREPARED;
    let mut out = vec![0.0f32; MAP];
    bencher.counter(ItemsCount::new(MAP)).bench_local(|| {
        HOG.similarities(black_box(&q[5]), r, &mut out).unwrap();
        out[7]
    });
}

#[divan::bench(sample_count = 20, sample_size = 1)]
fn row_10000_pool(bencher: Bencher<'_, '_>) {
    let (q, r) = &*PREPARED;
    let mut out = vec![0.0f32; MAP];
    bencher.counter(ItemsCount::new(MAP)).bench_local(|| {
        HOG.par_similarities(black_box(&q[5]), r, &mut out).unwrap();
        out[7]
    });
}

/// The shortlist's compact codes of a map of `n` copies of the 20 frames' descriptors, and
/// one query's code.
fn codes(n: usize) -> (CompactCodes, Vec<f32>) {
    let d = HOG.describe_all(&FRAMES).unwrap();
    let codes = CompactCodes::new((0..n).map(|j| hog_code(&d[j % d.len()])).collect()).unwrap();
    (codes, hog_code(&d[5]))
}

/// The shortlist's first step: one query's compact code against every code of the map, the
/// best 500 kept (the default candidates of `[global.shortlist]` once it is on).
#[divan::bench(args = [10_000, 100_000], sample_count = 20, sample_size = 1)]
fn shortlist_codes(bencher: Bencher<'_, '_>, n: usize) {
    let (codes, q) = codes(n);
    bencher
        .counter(ItemsCount::new(n))
        .bench_local(|| codes.best(black_box(&q), 500).unwrap());
}

/// The shortlist's second step: the exact similarities of 500 candidates and a 256-location
/// sample of a 10,000-location map (what replaces `row_10000`).
#[divan::bench(sample_count = 20, sample_size = 1)]
fn shortlist_rerank_756(bencher: Bencher<'_, '_>) {
    let (q, r) = &*PREPARED;
    let ids: Vec<u32> = (0..756u32).map(|i| i * 13).collect();
    let mut out = vec![0.0f32; ids.len()];
    bencher.counter(ItemsCount::new(ids.len())).bench_local(|| {
        HOG.similarities_of(black_box(&q[5]), r, &ids, &mut out)
            .unwrap();
        out[7]
    });
}

#[divan::bench]
fn normalise_10000(bencher: Bencher<'_, '_>) {
    let s: Vec<f32> = (0..MAP)
        .map(|i| ((i * 7919) % 1000) as f32 / 1000.0)
        .collect();
    let mut out = vec![0.0f64; MAP];
    let p = NormaliseParams::default();
    bencher.bench_local(|| {
        normalise(black_box(&s), &p, &mut out).unwrap();
        out[3]
    });
}

#[divan::bench]
fn thumbnail_640x480(bencher: Bencher<'_, '_>) {
    let p = ThumbnailParams::default();
    let mut i = 0;
    bencher.bench_local(|| {
        i = (i + 1) % FRAMES.len();
        Thumbnail::new(black_box(&FRAMES[i]), &p).unwrap()
    });
}

#[divan::bench(sample_count = 20, sample_size = 1)]
fn sad_row_10000(bencher: Bencher<'_, '_>) {
    let p = ThumbnailParams::default();
    let t = Thumbnail::all(&FRAMES, &p).unwrap();
    let map: Vec<Thumbnail> = (0..MAP).map(|j| t[j % t.len()].clone()).collect();
    let mut out = vec![0.0f32; MAP];
    bencher.bench_local(|| {
        t[3].sad_row(black_box(&map), &mut out).unwrap();
        out[9]
    });
}

#[divan::bench(sample_count = 20, sample_size = 1)]
fn seqslam_step_10000(bencher: Bencher<'_, '_>) {
    let mut s = SeqSlam::new(&SeqSlamParams::default(), MAP).unwrap();
    let rows: Vec<Vec<f32>> = (0..16)
        .map(|t| (0..MAP).map(|i| ((i * 31 + t * 17) % 101) as f32).collect())
        .collect();
    for r in &rows[..10] {
        s.step(r).unwrap();
    }
    let mut t = 0;
    bencher.bench_local(|| {
        t = (t + 1) % rows.len();
        s.step(black_box(&rows[t])).unwrap()[5]
    });
}
