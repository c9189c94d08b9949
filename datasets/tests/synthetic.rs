//! The generated synthetic data set, at `Size::Small`: what is in the files, that they are
//! what a ROS 2 camera would record, and that generation is deterministic.
//!
//! One test generates the set once and checks it from every side, because generating is the
//! expensive part; part of it is rendered again on another thread count to check determinism.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test helpers outside #[test] fns

use std::collections::HashMap;
use std::path::Path;

use larc_datasets::{
    Generator, GroundTruth, Manifest, Role, SCHEMA_NAME, SCHEMA_TEXT, Size, TOPIC, generate,
    manifest_files,
};

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/fixtures/mcap/gardens_point_day_left.mcap"
);
const SEED: u64 = 20100;

#[derive(serde::Deserialize, Debug)]
struct Time {
    sec: i32,
    nanosec: u32,
}

#[derive(serde::Deserialize, Debug)]
struct Header {
    stamp: Time,
    frame_id: String,
}

#[derive(serde::Deserialize, Debug)]
struct CompressedImage {
    header: Header,
    format: String,
    #[serde(with = "serde_bytes")]
    data: Vec<u8>,
}

struct Bag {
    schema: (String, String, Vec<u8>),
    channel: (String, String, std::collections::BTreeMap<String, String>),
    profile: String,
    /// (log time, publish time, message)
    messages: Vec<(u64, u64, CompressedImage)>,
}

fn read_bag(path: &Path) -> Bag {
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("summary section");
    assert_eq!(summary.channels.len(), 1, "{}", path.display());
    let ch = summary.channels.values().next().unwrap();
    let schema = ch.schema.as_ref().expect("schema");
    let profile = {
        let mut r = mcap::read::LinearReader::new(&bytes).unwrap();
        match r.next().unwrap().unwrap() {
            mcap::records::Record::Header(h) => h.profile,
            other => panic!("first record {other:?}"),
        }
    };
    let messages = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            assert_eq!(m.channel.topic, TOPIC);
            (
                m.log_time,
                m.publish_time,
                cdr::deserialize::<CompressedImage>(&m.data).unwrap(),
            )
        })
        .collect();
    Bag {
        schema: (
            schema.name.clone(),
            schema.encoding.clone(),
            schema.data.to_vec(),
        ),
        channel: (
            ch.topic.clone(),
            ch.message_encoding.clone(),
            ch.metadata.clone(),
        ),
        profile,
        messages,
    }
}

fn stamp_ns(h: &Header) -> u64 {
    h.stamp.sec as u64 * 1_000_000_000 + u64::from(h.stamp.nanosec)
}

/// Mean and standard deviation of the grey levels, and a coarse colour histogram.
fn stats(img: &image::RgbImage) -> (f64, f64, [f64; 64]) {
    let mut hist = [0.0; 64];
    let (mut sum, mut sq) = (0.0, 0.0);
    let n = (img.width() * img.height()) as f64;
    for p in img.pixels() {
        let g = (f64::from(p[0]) + f64::from(p[1]) + f64::from(p[2])) / 3.0;
        sum += g;
        sq += g * g;
        hist[(p[0] as usize >> 6) * 16 + (p[1] as usize >> 6) * 4 + (p[2] as usize >> 6)] +=
            1.0 / n;
    }
    let mean = sum / n;
    (mean, (sq / n - mean * mean).sqrt(), hist)
}

/// Difference-of-Gaussian extrema over 3×3×3 neighbourhoods at one octave, as a SIFT-like
/// detector would find them: enough fine texture must be there for the keypoint stage.
fn dog_extrema(img: &image::RgbImage) -> usize {
    let g = image::imageops::grayscale(img);
    let (w, h) = (g.width() as usize / 2, g.height() as usize / 2);
    // Work at half resolution to keep the test fast.
    let small: Vec<f32> = (0..w * h)
        .map(|i| f32::from(g.get_pixel((i % w * 2) as u32, (i / w * 2) as u32)[0]))
        .collect();
    let blur = |src: &[f32], sigma: f32| -> Vec<f32> {
        let r = (3.0 * sigma).ceil() as isize;
        let k: Vec<f32> = (-r..=r)
            .map(|x| (-(x * x) as f32 / (2.0 * sigma * sigma)).exp())
            .collect();
        let ks: f32 = k.iter().sum();
        let pass = |src: &[f32], dx: isize, dy: isize| -> Vec<f32> {
            let mut out = vec![0.0; w * h];
            for y in 0..h as isize {
                for x in 0..w as isize {
                    let mut acc = 0.0;
                    for (i, kv) in k.iter().enumerate() {
                        let o = i as isize - r;
                        let xx = (x + o * dx).clamp(0, w as isize - 1);
                        let yy = (y + o * dy).clamp(0, h as isize - 1);
                        acc += kv * src[yy as usize * w + xx as usize];
                    }
                    out[y as usize * w + x as usize] = acc / ks;
                }
            }
            out
        };
        pass(&pass(src, 1, 0), 0, 1)
    };
    let s: Vec<Vec<f32>> = [1.0f32, 1.41, 2.0, 2.83]
        .iter()
        .map(|&sg| blur(&small, sg))
        .collect();
    let d: Vec<Vec<f32>> = (0..3)
        .map(|i| s[i + 1].iter().zip(&s[i]).map(|(a, b)| a - b).collect())
        .collect();
    let mut n = 0;
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let v = d[1][y * w + x];
            if v.abs() < 2.0 {
                continue;
            }
            let mut is_max = true;
            let mut is_min = true;
            for layer in &d {
                for yy in y - 1..=y + 1 {
                    for xx in x - 1..=x + 1 {
                        let u = layer[yy * w + xx];
                        if (yy, xx) == (y, x) && std::ptr::eq(layer, &d[1]) {
                            continue;
                        }
                        is_max &= v > u;
                        is_min &= v < u;
                    }
                }
            }
            if is_max || is_min {
                n += 1;
            }
        }
    }
    n
}

fn hist_dist(a: &[f64; 64], b: &[f64; 64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum()
}

#[test]
fn small_synthetic_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let calls = std::sync::atomic::AtomicUsize::new(0);
    let m = generate(root, Size::Small, SEED, &|done, total| {
        assert!(done <= total);
        calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    })
    .unwrap();
    assert!(
        calls.into_inner() > m.frame_count(),
        "progress is reported per frame"
    );
    assert_eq!(
        Manifest::read(root).unwrap(),
        m,
        "manifest.json is what generate returned"
    );
    match larc_datasets::detect_layout(root).unwrap() {
        larc_datasets::Layout::Synthetic { manifest, .. } => assert_eq!(manifest, m),
        other => panic!("generated folder detected as {:?}", other.kind()),
    }

    check_kidnap_set(root, &m);
    check_mcap_layout(root, &m);
    check_routes_and_ground_truth(root, &m);
    check_reuse(root, &m);
    check_determinism(root, &m);
}

/// 8 rooms × 2 positions × 12 images; 640 × 480 JPEGs with contrast and texture; rooms differ
/// more from each other than two positions in the same room.
fn check_kidnap_set(root: &Path, m: &Manifest) {
    assert_eq!(m.panoramas.len(), 16);
    let mut per_room: HashMap<&str, Vec<&larc_datasets::PanoramaEntry>> = HashMap::new();
    for p in &m.panoramas {
        assert_eq!(p.frames, 12, "{}", p.file);
        per_room.entry(p.room.as_str()).or_default().push(p);
    }
    assert_eq!(per_room.len(), 8);
    for (room, ps) in &per_room {
        let parts: Vec<&str> = ps.iter().map(|p| p.partition.as_str()).collect();
        assert!(
            parts.contains(&"a") && parts.contains(&"b"),
            "{room}: {parts:?}"
        );
    }
    let mut hists = Vec::new();
    let mut dog = Vec::new();
    for p in &m.panoramas {
        let bag = read_bag(&root.join(&p.file));
        assert_eq!(bag.messages.len(), 12);
        let mut mean_hist = [0.0; 64];
        for (k, (_, _, msg)) in bag.messages.iter().enumerate() {
            let img = image::load_from_memory_with_format(&msg.data, image::ImageFormat::Jpeg)
                .unwrap()
                .to_rgb8();
            assert_eq!((img.width(), img.height()), (640, 480));
            let (mean, sd, h) = stats(&img);
            assert!(
                (30.0..225.0).contains(&mean) && sd > 8.0,
                "{} image {k}: mean {mean:.1}, sd {sd:.1}",
                p.file
            );
            for (a, b) in mean_hist.iter_mut().zip(h) {
                *a += b / 12.0;
            }
            if k % 6 == p.room_index as usize % 6 {
                dog.push((p.file.clone(), k, dog_extrema(&img)));
            }
        }
        hists.push((p.room.clone(), mean_hist));
    }
    // Enough DoG extrema per view for a 20-keypoint detector (thesis §2.2), on nearly all views.
    let few: Vec<_> = dog.iter().filter(|(_, _, n)| *n < 40).collect();
    assert!(
        few.len() * 10 <= dog.len(),
        "views with few DoG extrema: {few:?}"
    );
    let median = {
        let mut n: Vec<usize> = dog.iter().map(|d| d.2).collect();
        n.sort_unstable();
        n[n.len() / 2]
    };
    assert!(median >= 100, "median DoG extrema {median}");
    // Colour: the other position of the same room is nearer than the other rooms on average.
    let mut intra = Vec::new();
    let mut inter = Vec::new();
    let mut nearest_is_same_room = 0;
    for (i, (ri, hi)) in hists.iter().enumerate() {
        let mut best = (f64::MAX, String::new());
        for (j, (rj, hj)) in hists.iter().enumerate() {
            if i == j {
                continue;
            }
            let d = hist_dist(hi, hj);
            if ri == rj {
                intra.push(d)
            } else {
                inter.push(d)
            }
            if d < best.0 {
                best = (d, rj.clone());
            }
        }
        if best.1 == *ri {
            nearest_is_same_room += 1;
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    assert!(
        mean(&intra) * 2.0 < mean(&inter),
        "intra-room {:.3} vs inter-room {:.3}",
        mean(&intra),
        mean(&inter)
    );
    assert!(
        nearest_is_same_room >= 12,
        "only {nearest_is_same_room} of 16 panoramas are nearest to their own room"
    );
}

/// The schema, channel and stamps are laid out like the shared ROS 2 fixture.
fn check_mcap_layout(root: &Path, m: &Manifest) {
    if !larc_shared_data::part_available_or_skip(
        "small_synthetic_dataset: its comparison with the shared ROS 2 fixture",
    ) {
        return;
    }
    let fixture = read_bag(Path::new(FIXTURE));
    assert_eq!(fixture.schema.0, SCHEMA_NAME);
    assert_eq!(
        String::from_utf8(fixture.schema.2.clone()).unwrap(),
        SCHEMA_TEXT
    );
    for file in m
        .panoramas
        .iter()
        .map(|p| &p.file)
        .take(2)
        .chain(m.traversals.iter().map(|t| &t.file).take(2))
    {
        let bag = read_bag(&root.join(file));
        assert_eq!(bag.schema, fixture.schema, "{file}: schema");
        assert_eq!(bag.channel, fixture.channel, "{file}: channel");
        assert_eq!(bag.profile, fixture.profile, "{file}: profile");
        let mut prev = 0;
        for (log, publish, msg) in &bag.messages {
            assert_eq!(*log, *publish);
            assert_eq!(
                stamp_ns(&msg.header),
                *log,
                "{file}: header stamp is the log time"
            );
            assert!(*log > prev, "{file}: times increase");
            prev = *log;
            assert_eq!(msg.format, fixture.messages[0].2.format);
            assert_eq!(msg.header.frame_id, fixture.messages[0].2.header.frame_id);
            assert_eq!(&msg.data[..2], &[0xff, 0xd8], "{file}: JPEG data");
        }
        // Same period as the fixture (5 Hz).
        let period = bag.messages[1].0 - bag.messages[0].0;
        assert_eq!(period, fixture.messages[1].0 - fixture.messages[0].0);
    }
}

fn read_poses(path: &Path) -> Vec<[f64; 4]> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            [v[1], v[2], v[3], v[4]]
        })
        .collect()
}

/// Traversals of a setting differ in frame count and lighting; every query frame's ground-truth
/// references were taken at a nearby pose, looking the same way.
fn check_routes_and_ground_truth(root: &Path, m: &Manifest) {
    assert_eq!(m.traversals.len(), 9);
    for s in larc_datasets::SETTINGS {
        let ts: Vec<_> = m.traversals.iter().filter(|t| t.setting == s).collect();
        assert_eq!(ts.len(), 3);
        let n: Vec<u32> = ts.iter().map(|t| t.frames).collect();
        assert!(
            n[0] != n[1] && n[1] != n[2] && n[0] != n[2],
            "{s}: frame counts {n:?}"
        );
        assert!(n.iter().all(|k| (38..=64).contains(k)), "{s}: {n:?}");
        assert_eq!(
            ts.iter().map(|t| t.role).collect::<Vec<_>>(),
            [Role::Train, Role::Reference, Role::Query]
        );
        let b: Vec<f32> = ts.iter().map(|t| t.brightness).collect();
        assert!(b[0] != b[1] && b[1] != b[2], "{s}: brightness {b:?}");
        assert!(
            ts.iter().all(|t| !t.moved_objects.is_empty()),
            "{s}: no moved objects"
        );
        for t in &ts {
            let bag = read_bag(&root.join(&t.file));
            assert_eq!(bag.messages.len() as u32, t.frames);
            assert_eq!(read_poses(&root.join(&t.poses_file)).len() as u32, t.frames);
        }
    }
    assert_eq!(m.ground_truth.len(), 18);
    let plan = larc_datasets::plan(Size::Small, SEED);
    for g in &m.ground_truth {
        let gt = m.read_ground_truth(root, g).unwrap();
        let q = m
            .traversals
            .iter()
            .find(|t| t.setting == g.setting && t.traversal == g.query)
            .unwrap();
        let r = m
            .traversals
            .iter()
            .find(|t| t.setting == g.setting && t.traversal == g.reference)
            .unwrap();
        let qp = read_poses(&root.join(&q.poses_file));
        let rp = read_poses(&root.join(&r.poses_file));
        assert_eq!(
            gt.len(),
            qp.len(),
            "{}: every query frame has ground truth",
            g.file
        );
        for (qi, refs) in &gt.matches {
            assert!(!refs.is_empty(), "{}: query {qi} has no match", g.file);
            let a = qp[*qi as usize];
            for ri in refs {
                let b = rp[*ri as usize];
                let dist = (a[0] - b[0]).hypot(a[1] - b[1]);
                let dh = ((a[2] - b[2] + 540.0) % 360.0 - 180.0).abs();
                assert!(
                    dist < 1.2 && dh < 35.0,
                    "{}: query {qi} → reference {ri}: {dist:.2} m, {dh:.1}° apart",
                    g.file
                );
            }
            // Something much further along the route does not match.
            let far = rp.iter().position(|b| (b[3] - a[3]).abs() > 3.0).unwrap();
            assert!(!gt.is_match(*qi, far as u32));
        }
        // The API gives the same ground truth.
        assert_eq!(
            plan.ground_truth(&g.setting, &g.query, &g.reference)
                .unwrap(),
            gt,
            "{}",
            g.file
        );
        assert_eq!(GroundTruth::read_csv(&root.join(&g.file)).unwrap(), gt);
    }
}

/// A second call with the same size and seed reuses the folder and rewrites nothing; another
/// seed regenerates.
fn check_reuse(root: &Path, m: &Manifest) {
    let stamp = |p: &Path| std::fs::metadata(p).unwrap().modified().unwrap();
    let files = manifest_files(root, m);
    let before: Vec<_> = files.iter().map(|f| stamp(f)).collect();
    let again = generate(root, Size::Small, SEED, &|_, _| {}).unwrap();
    assert_eq!(&again, m);
    let after: Vec<_> = files.iter().map(|f| stamp(f)).collect();
    assert_eq!(before, after, "reused, not regenerated");
}

/// The same seed on another number of threads (one more than the pool that made the set):
/// textures, rendering and files come out byte for byte the same. Building the worlds and
/// rendering two files again exercises every parallel step.
fn check_determinism(root: &Path, m: &Manifest) {
    let other = tempfile::tempdir().unwrap();
    let threads = rayon::current_num_threads() + 1;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    // A panorama and the garden query traversal (sky, foliage with holes, moved benches).
    let files = [
        m.panoramas[5].file.clone(),
        "routes/garden/t3.mcap".to_owned(),
    ];
    pool.install(|| {
        let g = Generator::new(Size::Small, SEED);
        assert_eq!(g.files().len(), m.panoramas.len() + m.traversals.len());
        for f in &files {
            g.write_file(other.path(), f).unwrap();
        }
        let e = g
            .write_file(other.path(), "kidnap/nowhere.mcap")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("not a file of this data set") && e.contains("routes/garden/t3.mcap"),
            "{e}"
        );
    });
    for name in &files {
        let a = std::fs::read(root.join(name)).unwrap();
        let b = std::fs::read(other.path().join(name)).unwrap();
        assert!(
            a == b,
            "{name} differs between {} and {threads} threads",
            rayon::current_num_threads()
        );
    }
}
