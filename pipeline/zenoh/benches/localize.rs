//! Live localisation latency: a 640×480 JPEG frame's arrival (a ROS 2 `CompressedImage` CDR
//! payload) to its estimate (JSON ready to publish), on one core, against a map of 10,000
//! locations. Budget: 50 ms.
//!
//! `cargo bench -p larc --bench localize` builds the map first: the vocabulary is trained on
//! Gardens Point `day_left` as `larc run` would, and the index holds 50 copies of `day_left`'s
//! real words as 50 routes of 200 locations (10,000 locations with real term statistics). The
//! queries are the 200 `day_right` frames, centre-cropped to 4:3, resized to 640×480 and
//! JPEG-encoded (quality 90). It prints the latency distribution over three passes (600 frames:
//! median, 90th, 99th percentile, largest) with the share of each step, then divan's timing of
//! the same per-frame path.
//!
//! `LARC_LOCALIZE_PROFILE=robust` measures a robust map instead: 50 copies of `day_left`'s
//! shift-HOG and regional descriptors, fused with equal exponents; `LARC_LOCALIZE_SHORTLIST=K`
//! compares each frame with a shortlist of `K` candidates a frame (`[global.shortlist]`, the
//! other keys at their defaults) instead of every location.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::print_stdout,
    clippy::panic
)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Instant;

use larc_io::progress::Progress;
use larc_schemas::frames::Frame;
use larc_schemas::pixels::PixelFormat;
use larc_zenoh::localize::{Evidence, GlobalEvidence, Localizer, Map, WordsMap};

const ROUTES: usize = 50;

fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared")
}

/// The thesis map of the bench.
fn words_map(map: &Map) -> &WordsMap {
    map.evidence
        .words
        .as_deref()
        .expect("the bench builds a thesis map")
}

/// Whether the bench measures a robust map (`LARC_LOCALIZE_PROFILE=robust`).
fn robust() -> bool {
    std::env::var("LARC_LOCALIZE_PROFILE").is_ok_and(|p| p == "robust")
}

/// A whole-image channel's map: the `day_left` frames' descriptors, `ROUTES` times.
fn global_map(frames: &[Frame], channel: larc_global::Channel) -> GlobalEvidence {
    let candidates = std::env::var("LARC_LOCALIZE_SHORTLIST")
        .map(|k| {
            k.parse()
                .expect("LARC_LOCALIZE_SHORTLIST: a number of candidates")
        })
        .unwrap_or(0);
    let params = larc_global::GlobalParams {
        channel,
        shortlist: larc_global::ShortlistParams {
            candidates,
            ..Default::default()
        },
        ..Default::default()
    };
    let describer = larc_kernels::global::GlobalDescriber::new(&params).unwrap();
    let rows = describer.describe(frames, "day_left").unwrap();
    let copies = (0..ROUTES).flat_map(|r| {
        rows.iter()
            .map(move |row| larc_schemas::descriptors::DescriptorRow {
                traversal: format!("day_left_{r:02}"),
                ..row.clone()
            })
    });
    GlobalEvidence {
        map: larc_kernels::global::GlobalMap::from_descriptors(copies.collect(), &params).unwrap(),
        exclude_recent: 0,
        top_k: 0,
    }
}

/// The robust profile's channels, in the order of its map's evidence.
const ROBUST_CHANNELS: [larc_global::Channel; 2] = [
    larc_global::Channel::ShiftHog,
    larc_global::Channel::Regional,
];

/// The robust map: shift-HOG and regional, fused with equal exponents.
fn robust_map(frames_table: &Path) -> Map {
    let (_, frames) = larc_io::tables::read_rows(
        frames_table,
        larc_schemas::Table::Frames,
        larc_schemas::frames::from_batch,
    )
    .unwrap();
    let global: Vec<GlobalEvidence> = ROBUST_CHANNELS
        .into_iter()
        .map(|c| global_map(&frames, c))
        .collect();
    let catalog = global[0].map.catalog.clone();
    Map {
        evidence: Evidence {
            words: None,
            fusion: Some(vec![1.0; global.len()]),
            global,
        },
        catalog,
        hmm: larc_hmm::Params::default(),
        hmm_source: "the thesis' HMM".to_owned(),
        lost_model: None,
        lost_model_source: "the filter's own model".to_owned(),
        reference_times: Default::default(),
    }
}

struct Setup {
    map: Map,
    /// CDR `CompressedImage` payloads of the 640×480 query frames.
    payloads: Vec<Vec<u8>>,
    _dir: tempfile::TempDir,
}

fn setup() -> &'static Setup {
    static SETUP: OnceLock<Setup> = OnceLock::new();
    SETUP.get_or_init(|| {
        let t = Instant::now();
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let p = Progress::hidden();
        let frames = d.join("frames.parquet");
        larc_ingest::decode::decode(
            &larc_ingest::decode::DecodeRequest {
                inputs: vec![shared().join("fixtures/mcap/gardens_point_day_left.mcap")],
                out: frames.clone(),
                traversal: Some("day_left".into()),
                ..Default::default()
            },
            &p,
        )
        .unwrap();
        if robust() {
            let map = robust_map(&frames);
            let payloads = query_payloads();
            eprintln!(
                "robust map: {} locations (shortlist: {}); {} query frames 640×480 (setup {:.1} s)",
                map.catalog.len(),
                map.evidence.global[0].map.shortlisted(),
                payloads.len(),
                t.elapsed().as_secs_f64()
            );
            return Setup {
                map,
                payloads,
                _dir: dir,
            };
        }
        let kp = larc_keypoints::Params::default();
        let hp = larc_histograms::Params::default();
        let at = |name: &str| larc_io::tables::Input::in_run(d, name);
        larc_kernels::keypoints::keypoints(
            &at("frames.parquet"),
            &d.join("k.parquet"),
            &kp,
            None,
            &p,
        )
        .unwrap();
        larc_kernels::histograms::histograms(
            &at("frames.parquet"),
            &at("k.parquet"),
            &d.join("d.parquet"),
            &hp,
            &p,
        )
        .unwrap();
        larc_kernels::vocabulary::train(
            &at("d.parquet"),
            &d.join("v.parquet"),
            &larc_clustering::Params::default(),
            &p,
        )
        .unwrap();
        larc_kernels::vocabulary::assign(
            &at("v.parquet"),
            &at("d.parquet"),
            &d.join("w.parquet"),
            &p,
        )
        .unwrap();
        let words = larc_kernels::index::read_words(&[at("w.parquet")]).unwrap();
        let mut rows = Vec::new();
        let mut counts = larc_schemas::TraversalCounts::new();
        for r in 0..ROUTES {
            let name = format!("day_left_{r:02}");
            counts.insert(name.clone(), words.counts["day_left"]);
            rows.extend(words.rows.iter().map(|w| larc_schemas::words::WordRow {
                traversal: name.clone(),
                ..w.clone()
            }));
        }
        let index = larc_tfidf::TfidfIndex::build(
            &rows,
            &counts,
            None,
            &larc_tfidf::IndexParams::default(),
        )
        .unwrap();
        let (_, vocabulary) =
            larc_kernels::vocabulary::read_vocabulary(&d.join("v.parquet")).unwrap();
        let catalog = index.catalog();
        let map = Map {
            evidence: Evidence {
                words: Some(Box::new(WordsMap {
                    vocabulary,
                    index,
                    keypoints: kp,
                    histograms: hp,
                    score: larc_tfidf::ScoreParams::default(),
                })),
                global: Vec::new(),
                fusion: None,
            },
            catalog,
            hmm: larc_hmm::Params::default(),
            hmm_source: "the thesis' HMM".to_owned(),
            lost_model: None,
            lost_model_source: "the filter's own model".to_owned(),
            reference_times: Default::default(),
        };
        let payloads = query_payloads();
        eprintln!(
            "map: {} locations, {} terms, {} postings; {} query frames 640×480 (setup {:.1} s)",
            words_map(&map).index.len(),
            words_map(&map).index.term_count(),
            words_map(&map).index.posting_count(),
            payloads.len(),
            t.elapsed().as_secs_f64()
        );
        Setup {
            map,
            payloads,
            _dir: dir,
        }
    })
}

/// day_right frames as a 640×480 camera would send them.
fn query_payloads() -> Vec<Vec<u8>> {
    let dir = shared().join("datasets/gardens_point_walking/day_right");
    (0..200)
        .map(|i| {
            let img = image::open(dir.join(format!("Image{i:03}.jpg")))
                .unwrap()
                .to_rgb8();
            let (w, h) = img.dimensions();
            let cw = (h * 4 / 3).min(w);
            let crop = image::imageops::crop_imm(&img, (w - cw) / 2, 0, cw, h).to_image();
            let small =
                image::imageops::resize(&crop, 640, 480, image::imageops::FilterType::Triangle);
            let mut jpeg = Vec::new();
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
                .encode_image(&small)
                .unwrap();
            let frame = Frame {
                traversal: "camera".into(),
                frame_index: i,
                timestamp_ns: 1_710_000_000_000_000_000 + i64::from(i) * 200_000_000,
                source: "camera".into(),
                topic: None,
                message_index: u64::from(i),
                width: 640,
                height: 480,
                format: PixelFormat::Jpeg,
                data: jpeg,
            };
            larc_zenoh::record::frame_to_cdr(&frame, "camera")
                .unwrap()
                .1
        })
        .collect()
}

const KEY: &str =
    "0/camera/image/compressed/sensor_msgs::msg::dds_::CompressedImage_/TypeHashNotSupported";

/// Arrival to estimate: parse the CDR message, localise, encode the JSON.
fn one(loc: &mut Localizer<'_>, payload: &[u8], i: u32) -> String {
    let frames = larc_zenoh::camera::frames_of(KEY, payload, "camera", i, 0).unwrap();
    let e = loc.step(&frames[0], KEY, 0).unwrap();
    serde_json::to_string(&e).unwrap()
}

fn quantile(v: &[f64], q: f64) -> f64 {
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn main() {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let s = setup();
    pool.install(|| {
        let mut loc = Localizer::new(&s.map).unwrap();
        // One pass to warm caches and allocations.
        for (i, p) in s.payloads.iter().enumerate() {
            one(&mut loc, p, i as u32);
        }
        let mut total = Vec::new();
        for _ in 0..3 {
            loc.reset();
            for (i, p) in s.payloads.iter().enumerate() {
                let t = Instant::now();
                let json = one(&mut loc, p, i as u32);
                total.push(t.elapsed().as_secs_f64() * 1e3);
                std::hint::black_box(json);
            }
        }
        total.sort_by(f64::total_cmp);
        println!(
            "arrival → estimate, 640×480 JPEG, {} locations, 1 thread, {} frames: median {:.1} ms, p90 {:.1} ms, p99 {:.1} ms, max {:.1} ms (budget 50 ms; {} of {} over)",
            s.map.catalog.len(),
            total.len(),
            quantile(&total, 0.5),
            quantile(&total, 0.9),
            quantile(&total, 0.99),
            total[total.len() - 1],
            total.iter().filter(|&&x| x > 50.0).count(),
            total.len()
        );
        // Where the time goes, per step, on the same frames.
        let frames: Vec<Frame> = s
            .payloads
            .iter()
            .enumerate()
            .map(|(i, p)| larc_zenoh::camera::frames_of(KEY, p, "camera", i as u32, 0).unwrap().remove(0))
            .collect();
        if robust() {
            robust_steps(&s.map, &frames);
            return;
        }
        let mut det = larc_keypoints::Detector::new();
        let (mut t_kp, mut t_h, mut t_w, mut t_s, mut t_f) = (0.0, 0.0, 0.0, 0.0, 0.0);
        let mut scorer = larc_tfidf::Scorer::new(&words_map(&s.map).index, words_map(&s.map).score.norm, words_map(&s.map).score.top_k);
        let terms = larc_tfidf::TermMap::new(&words_map(&s.map).index);
        let mut filter = larc_hmm::ForwardFilter::new(&s.map.catalog, &s.map.hmm).unwrap();
        for f in &frames {
            let t = Instant::now();
            let k = det.detect_frame(f, &words_map(&s.map).keypoints).unwrap();
            t_kp += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let d = larc_histograms::describe_frame(f, &k.rows, &words_map(&s.map).histograms).unwrap();
            t_h += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let w = larc_kernels::vocabulary::words_batch(&words_map(&s.map).vocabulary, &d.rows).unwrap();
            t_w += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let mut obs: Vec<(u32, f64)> = scorer
                .score_words(&w, &terms)
                .iter()
                .map(|x| (x.location, x.score))
                .collect();
            obs.sort_unstable_by_key(|o| o.0);
            t_s += t.elapsed().as_secs_f64();
            let t = Instant::now();
            filter.step(&obs).unwrap();
            std::hint::black_box(larc_hmm::summary(&filter, &s.map.hmm));
            t_f += t.elapsed().as_secs_f64();
        }
        let n = frames.len() as f64 / 1e3;
        println!(
            "per step, mean ms: JPEG decode + keypoints {:.1}, histograms (decode + describe) {:.1}, words {:.2}, scores {:.2}, filter + summary {:.2}",
            t_kp / n,
            t_h / n,
            t_w / n,
            t_s / n,
            t_f / n
        );
    });
    divan::main();
}

/// Where a robust map's time goes, per channel (describe, score) and for the filter.
fn robust_steps(map: &Map, frames: &[Frame]) {
    let channels = &map.evidence.global;
    let mut routes: Vec<_> = channels.iter().map(|g| g.map.route()).collect();
    let (mut describe, mut score) = (vec![0.0; channels.len()], vec![0.0; channels.len()]);
    for f in frames {
        for (c, g) in channels.iter().enumerate() {
            let t = Instant::now();
            let rows = g
                .map
                .describer()
                .describe(std::slice::from_ref(f), "camera")
                .unwrap();
            describe[c] += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let scored = g
                .map
                .score_rows(
                    &mut routes[c],
                    &f.traversal,
                    f.frame_index,
                    &rows[0].values,
                    (0, 0),
                )
                .unwrap();
            score[c] += t.elapsed().as_secs_f64();
            std::hint::black_box(scored);
        }
    }
    let n = frames.len() as f64 / 1e3;
    for (c, channel) in ROBUST_CHANNELS.iter().enumerate() {
        println!(
            "per step, mean ms: {} describe (JPEG decode included) {:.1}, score {:.1}",
            channel.name(),
            describe[c] / n,
            score[c] / n
        );
    }
}

/// The whole per-frame path, as `larc localize` runs it (one thread).
#[divan::bench(sample_count = 200, sample_size = 1)]
fn arrival_to_estimate(bencher: divan::Bencher<'_, '_>) {
    let s = setup();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let mut loc = Localizer::new(&s.map).unwrap();
    let mut i = 0usize;
    bencher.bench_local(|| {
        let p = &s.payloads[i % s.payloads.len()];
        i += 1;
        pool.install(|| one(&mut loc, p, i as u32))
    });
}
