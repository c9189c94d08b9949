//! Writes the seed corpora of larc's fuzz targets (`fuzz/`), from the shared fixtures and from
//! what larc itself writes.
//!
//! ```sh
//! cargo build -p larc && cargo run -p larc-e2e --example fuzz_seeds -- fuzz/seeds            # small, committed
//! cargo build -p larc && cargo run -p larc-e2e --example fuzz_seeds -- --large fuzz/seeds-large   # fuzz/seed.sh
//! ```
//!
//! One folder per target. The small set is a few kilobytes per input (tiny images, a tiny run
//! folder's tables, the example pipelines); `--large` adds real recordings' messages and a
//! 60-frame run's tables, which are too big to commit. Every input has the framing its target
//! expects (see `fuzz/src/lib.rs`): a selector byte for the message targets, format and size for
//! `pixels`, nothing for the others.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::print_stdout
)]

use std::path::{Path, PathBuf};

use larc_e2e::*;

struct Seeds {
    root: PathBuf,
    count: usize,
    bytes: usize,
}

impl Seeds {
    fn put(&mut self, target: &str, name: &str, data: &[u8]) {
        let dir = self.root.join(target);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(name), data).unwrap();
        self.count += 1;
        self.bytes += data.len();
    }
}

fn encode(img: &image::DynamicImage, format: image::ImageFormat) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, format).unwrap();
    out.into_inner()
}

/// A small picture with structure (edges, gradients) so decoders take their real paths.
fn picture(w: u32, h: u32) -> image::RgbImage {
    image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([
            (x * 255 / w.max(1)) as u8,
            (y * 255 / h.max(1)) as u8,
            if (x / 3 + y / 3) % 2 == 0 { 40 } else { 220 },
        ])
    })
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
struct RosCompressed {
    header: Header,
    format: String,
    #[serde(with = "serde_bytes")]
    data: Vec<u8>,
}
#[derive(serde::Serialize)]
struct RosImage {
    header: Header,
    height: u32,
    width: u32,
    encoding: String,
    is_bigendian: u8,
    step: u32,
    #[serde(with = "serde_bytes")]
    data: Vec<u8>,
}

fn header(i: u32) -> Header {
    Header {
        stamp: Time {
            sec: 1_700_000_000,
            nanosec: i,
        },
        frame_id: "camera".into(),
    }
}

fn ros_compressed(format: &str, data: Vec<u8>, i: u32) -> Vec<u8> {
    let m = RosCompressed {
        header: header(i),
        format: format.into(),
        data,
    };
    cdr::serialize::<_, _, cdr::CdrLe>(&m, cdr::Infinite).unwrap()
}

#[allow(clippy::too_many_arguments)]
fn ros_raw(w: u32, h: u32, encoding: &str, step: u32, big: bool, data: Vec<u8>, i: u32) -> Vec<u8> {
    let m = RosImage {
        header: header(i),
        height: h,
        width: w,
        encoding: encoding.into(),
        is_bigendian: u8::from(big),
        step,
        data,
    };
    if big {
        cdr::serialize::<_, _, cdr::CdrBe>(&m, cdr::Infinite).unwrap()
    } else {
        cdr::serialize::<_, _, cdr::CdrLe>(&m, cdr::Infinite).unwrap()
    }
}

/// Minimal protobuf writing, enough for the two foxglove image messages.
mod pb {
    pub fn varint(out: &mut Vec<u8>, mut v: u64) {
        while v >= 0x80 {
            out.push((v as u8) | 0x80);
            v >>= 7;
        }
        out.push(v as u8);
    }
    pub fn bytes(out: &mut Vec<u8>, field: u32, data: &[u8]) {
        varint(out, u64::from(field << 3 | 2));
        varint(out, data.len() as u64);
        out.extend_from_slice(data);
    }
    pub fn fixed32(out: &mut Vec<u8>, field: u32, v: u32) {
        varint(out, u64::from(field << 3 | 5));
        out.extend_from_slice(&v.to_le_bytes());
    }
    pub fn uint(out: &mut Vec<u8>, field: u32, v: u64) {
        varint(out, u64::from(field << 3));
        varint(out, v);
    }
    pub fn timestamp(sec: u64, nsec: u64) -> Vec<u8> {
        let mut t = Vec::new();
        uint(&mut t, 1, sec);
        uint(&mut t, 2, nsec);
        t
    }
}

/// `foxglove.CompressedImage`: timestamp 1, data 2, format 3, frame_id 4.
fn fox_compressed(format: &str, data: &[u8]) -> Vec<u8> {
    let mut m = Vec::new();
    pb::bytes(&mut m, 1, &pb::timestamp(1_700_000_000, 5));
    pb::bytes(&mut m, 2, data);
    pb::bytes(&mut m, 3, format.as_bytes());
    pb::bytes(&mut m, 4, b"camera");
    m
}

/// `foxglove.RawImage`: timestamp 1, width 2, height 3, encoding 4, step 5, data 6, frame_id 7.
fn fox_raw(w: u32, h: u32, encoding: &str, step: u32, data: &[u8]) -> Vec<u8> {
    let mut m = Vec::new();
    pb::bytes(&mut m, 1, &pb::timestamp(1_700_000_000, 5));
    pb::fixed32(&mut m, 2, w);
    pb::fixed32(&mut m, 3, h);
    pb::bytes(&mut m, 4, encoding.as_bytes());
    pb::fixed32(&mut m, 5, step);
    pb::bytes(&mut m, 6, data);
    pb::bytes(&mut m, 7, b"camera");
    m
}

/// The schema record (name, encoding, data) of a fixture's topic.
fn fixture_schema(file: &str, topic: &str) -> (String, String, Vec<u8>) {
    let bytes = std::fs::read(fixture(file)).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let ch = summary
        .channels
        .values()
        .find(|c| c.topic == topic)
        .unwrap();
    let s = ch.schema.as_ref().unwrap();
    (s.name.clone(), s.encoding.clone(), s.data.to_vec())
}

/// An MCAP with one channel, written by the `mcap` crate.
fn mcap_bytes(
    schema: &(String, String, Vec<u8>),
    message_encoding: &str,
    messages: &[Vec<u8>],
    compression: Option<mcap::Compression>,
    chunked: bool,
) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    {
        let mut w = mcap::WriteOptions::new()
            .compression(compression)
            .use_chunks(chunked)
            .chunk_size(Some(4096))
            .create(&mut out)
            .unwrap();
        let sid = w.add_schema(&schema.0, &schema.1, &schema.2).unwrap();
        let ch = w
            .add_channel(sid, "/camera/image", message_encoding, &Default::default())
            .unwrap();
        for (i, m) in messages.iter().enumerate() {
            let t = 1_700_000_000_000_000_000 + i as u64 * 200_000_000;
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: i as u32,
                    log_time: t,
                    publish_time: t,
                },
                m,
            )
            .unwrap();
        }
        w.finish().unwrap();
    }
    out.into_inner()
}

fn pixel_seed(format: u8, w: u16, h: u16, data: &[u8]) -> Vec<u8> {
    let mut v = vec![format];
    v.extend_from_slice(&w.to_le_bytes());
    v.extend_from_slice(&h.to_le_bytes());
    v.extend_from_slice(data);
    v
}

fn small(s: &mut Seeds) {
    let pic = picture(12, 8);
    let dyn_rgb = image::DynamicImage::ImageRgb8(pic.clone());
    let jpeg = encode(&dyn_rgb, image::ImageFormat::Jpeg);
    let jpeg_grey = encode(
        &image::DynamicImage::ImageLuma8(dyn_rgb.to_luma8()),
        image::ImageFormat::Jpeg,
    );
    let png = encode(&dyn_rgb, image::ImageFormat::Png);
    let png_grey = encode(
        &image::DynamicImage::ImageLuma8(dyn_rgb.to_luma8()),
        image::ImageFormat::Png,
    );
    let png_rgba = encode(
        &image::DynamicImage::ImageRgba8(dyn_rgb.to_rgba8()),
        image::ImageFormat::Png,
    );
    let png16 = encode(
        &image::DynamicImage::ImageLuma16(dyn_rgb.to_luma16()),
        image::ImageFormat::Png,
    );
    let (w, h) = (pic.width(), pic.height());
    let rgb: Vec<u8> = pic.as_raw().clone();
    let bgr: Vec<u8> = rgb.chunks(3).flat_map(|p| [p[2], p[1], p[0]]).collect();
    let rgba: Vec<u8> = rgb
        .chunks(3)
        .flat_map(|p| [p[0], p[1], p[2], 255])
        .collect();
    let mono: Vec<u8> = dyn_rgb.to_luma8().into_raw();
    let mono16: Vec<u8> = mono
        .iter()
        .flat_map(|&v| (u16::from(v) * 257).to_le_bytes())
        .collect();
    // Rows padded by 2 bytes, as drivers with aligned strides write them.
    let padded = |data: &[u8], row: usize| -> Vec<u8> {
        data.chunks(row)
            .flat_map(|r| r.iter().copied().chain([0, 0]))
            .collect()
    };

    // pixels: [format][width u16][height u16] data; format indexes PixelFormat::NAMES.
    let (wu, hu) = (w as u16, h as u16);
    for (name, data) in [("jpeg_rgb", &jpeg), ("jpeg_grey", &jpeg_grey)] {
        s.put("pixels", name, &pixel_seed(0, 0, 0, data));
    }
    for (name, data) in [
        ("png_rgb", &png),
        ("png_grey", &png_grey),
        ("png_rgba", &png_rgba),
        ("png_grey16", &png16),
    ] {
        s.put("pixels", name, &pixel_seed(1, 0, 0, data));
    }
    for (i, (name, data)) in [
        ("rgb8", &rgb),
        ("bgr8", &bgr),
        ("rgba8", &rgba),
        ("bgra8", &rgba),
        ("mono8", &mono),
        ("mono16", &mono16),
    ]
    .into_iter()
    .enumerate()
    {
        s.put("pixels", name, &pixel_seed(2 + i as u8, wu, hu, data));
    }

    // cdr_image: [0 = CompressedImage, 1 = Image] CDR payload.
    let with = |sel: u8, payload: Vec<u8>| -> Vec<u8> { [vec![sel], payload].concat() };
    s.put(
        "cdr_image",
        "compressed_jpeg",
        &with(0, ros_compressed("jpeg", jpeg.clone(), 1)),
    );
    s.put(
        "cdr_image",
        "compressed_png_transport",
        &with(
            0,
            ros_compressed("rgb8; png compressed bgr8", png.clone(), 2),
        ),
    );
    s.put(
        "cdr_image",
        "raw_rgb8",
        &with(1, ros_raw(w, h, "rgb8", w * 3, false, rgb.clone(), 3)),
    );
    s.put(
        "cdr_image",
        "raw_bgr8_padded",
        &with(
            1,
            ros_raw(
                w,
                h,
                "bgr8",
                w * 3 + 2,
                false,
                padded(&bgr, w as usize * 3),
                4,
            ),
        ),
    );
    s.put(
        "cdr_image",
        "raw_8uc4",
        &with(1, ros_raw(w, h, "8UC4", w * 4, false, rgba.clone(), 5)),
    );
    s.put(
        "cdr_image",
        "raw_mono8",
        &with(1, ros_raw(w, h, "mono8", w, false, mono.clone(), 6)),
    );
    let mono16_be: Vec<u8> = mono16.chunks(2).flat_map(|p| [p[1], p[0]]).collect();
    s.put(
        "cdr_image",
        "raw_mono16_big_endian",
        &with(1, ros_raw(w, h, "16UC1", w * 2, true, mono16_be, 7)),
    );

    // foxglove_image: [0 = CompressedImage, 1 = RawImage] protobuf payload.
    s.put(
        "foxglove_image",
        "compressed_jpeg",
        &with(0, fox_compressed("jpeg", &jpeg)),
    );
    s.put(
        "foxglove_image",
        "compressed_png",
        &with(0, fox_compressed("png", &png)),
    );
    s.put(
        "foxglove_image",
        "raw_rgb8",
        &with(1, fox_raw(w, h, "rgb8", w * 3, &rgb)),
    );
    s.put(
        "foxglove_image",
        "raw_bgra8_padded",
        &with(
            1,
            fox_raw(w, h, "bgra8", w * 4 + 2, &padded(&rgba, w as usize * 4)),
        ),
    );
    s.put(
        "foxglove_image",
        "raw_mono16",
        &with(1, fox_raw(w, h, "mono16", w * 2, &mono16)),
    );

    // mcap_source: tiny recordings of each schema and chunk compression, as writers make them.
    let ros_c = fixture_schema("gardens_point_day_left.mcap", "/camera/image/compressed");
    let ros_i = fixture_schema("rtabmap_raw_rgb8.mcap", "/camera/image_raw");
    let fox_c = fixture_schema("rtabmap_ros2_and_foxglove.mcap", "/camera/foxglove");
    let fox_i = (
        "foxglove.RawImage".to_owned(),
        "protobuf".to_owned(),
        fox_c.2.clone(),
    );
    let compressed = vec![
        ros_compressed("jpeg", jpeg.clone(), 1),
        ros_compressed("png", png_grey.clone(), 2),
    ];
    let raw = vec![
        ros_raw(w, h, "rgb8", w * 3, false, rgb.clone(), 1),
        ros_raw(w, h, "mono16", w * 2, false, mono16.clone(), 2),
    ];
    let fox_compressed_msgs = vec![fox_compressed("jpeg", &jpeg)];
    let fox_raw_msgs = vec![fox_raw(w, h, "mono8", w, &mono)];
    for (cname, c) in [
        ("none", None),
        ("zstd", Some(mcap::Compression::Zstd)),
        ("lz4", Some(mcap::Compression::Lz4)),
    ] {
        s.put(
            "mcap_source",
            &format!("ros2_compressed_{cname}"),
            &mcap_bytes(&ros_c, "cdr", &compressed, c, true),
        );
        s.put(
            "mcap_source",
            &format!("ros2_image_{cname}"),
            &mcap_bytes(&ros_i, "cdr", &raw, c, true),
        );
    }
    s.put(
        "mcap_source",
        "ros2_compressed_unchunked",
        &mcap_bytes(&ros_c, "cdr", &compressed, None, false),
    );
    s.put(
        "mcap_source",
        "foxglove_compressed_zstd",
        &mcap_bytes(
            &fox_c,
            "protobuf",
            &fox_compressed_msgs,
            Some(mcap::Compression::Zstd),
            true,
        ),
    );
    s.put(
        "mcap_source",
        "foxglove_raw_lz4",
        &mcap_bytes(
            &fox_i,
            "protobuf",
            &fox_raw_msgs,
            Some(mcap::Compression::Lz4),
            true,
        ),
    );
    let whole = mcap_bytes(
        &ros_c,
        "cdr",
        &compressed,
        Some(mcap::Compression::Zstd),
        true,
    );
    s.put(
        "mcap_source",
        "ros2_compressed_truncated",
        &whole[..whole.len() * 2 / 3],
    );

    // parquet_tables: every table of a tiny run folder, as larc writes them.
    let tmp = tempfile::tempdir().unwrap();
    let run = tiny_run(tmp.path());
    for f in files_under(&run) {
        let name = f
            .strip_prefix(&run)
            .unwrap()
            .display()
            .to_string()
            .replace('/', "_");
        // The run's frames hold 6 KB JPEGs; a frames table of tiny images is written below.
        if f.extension().is_some_and(|x| x == "parquet") && !name.starts_with("frames_") {
            s.put("parquet_tables", &name, &std::fs::read(&f).unwrap());
        }
    }
    let frame = |i: u32, format: larc_schemas::pixels::PixelFormat, data: &[u8]| {
        larc_schemas::frames::Frame {
            traversal: "tiny".into(),
            frame_index: i,
            timestamp_ns: 1_700_000_000_000_000_000 + i64::from(i),
            source: "tiny.mcap".into(),
            topic: Some("/camera/image".into()),
            message_index: u64::from(i),
            width: w,
            height: h,
            format,
            data: data.to_vec(),
        }
    };
    use larc_schemas::pixels::PixelFormat as F;
    let rows = vec![
        frame(0, F::Jpeg, &jpeg),
        frame(1, F::Png, &png_grey),
        frame(2, F::Rgb8, &rgb),
        frame(3, F::Mono16, &mono16),
    ];
    let prov = larc_schemas::Provenance::new(
        larc_schemas::Table::Frames,
        "decode",
        serde_json::json!({"verify": "full"}),
    )
    .with_traversals([("tiny".to_owned(), 4)].into());
    let path = tmp.path().join("frames.parquet");
    larc_io::tables::write_table(
        &path,
        &prov,
        &[larc_schemas::frames::to_batch(&rows).unwrap()],
    )
    .unwrap();
    s.put(
        "parquet_tables",
        "frames_tiny.parquet",
        &std::fs::read(&path).unwrap(),
    );

    // pipeline_file: the examples, a resolved run pipeline, and --set overrides after a NUL.
    let examples = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples");
    for f in files_in(&examples) {
        s.put(
            "pipeline_file",
            &f,
            &std::fs::read(examples.join(&f)).unwrap(),
        );
    }
    let resolved = std::fs::read(run.join("pipeline.toml")).unwrap();
    s.put("pipeline_file", "resolved.toml", &resolved);
    let mut with_sets = std::fs::read(examples.join("gardens_point.toml")).unwrap();
    with_sets.extend_from_slice(
        b"\0tfidf.norm=l2\nhmm.transition=[0.5,0.25,0.25]\nkeypoints.keypoints=30\ndecode.verify=header",
    );
    s.put("pipeline_file", "gardens_point_with_sets", &with_sets);
}

/// A run of six frames per traversal with a tiny vocabulary: every table, a few KB each.
fn tiny_run(dir: &Path) -> PathBuf {
    let rec = fixture("rtabmap_ros2_and_foxglove.mcap");
    let text = format!(
        r#"
profile = "thesis"
[inputs.map]
path = "{rec}"
topics = ["/camera/image/compressed"]
end = "+2.5"
[inputs.query]
path = "{rec}"
topics = ["/camera/foxglove"]
start = "+3"
end = "+5.5"
[roles]
vocabulary = ["map"]
reference = ["map"]
queries = ["query"]
[kidnap]
a = ["map"]
b = ["query"]
location = "window:3"
[keypoints]
keypoints = 6
[vocabulary]
k = 3
depth = 2
"#,
        rec = rec.display()
    );
    std::fs::write(dir.join("tiny.toml"), text).unwrap();
    let run = dir.join("run");
    larc_in(dir, ["run", "tiny.toml", "--out", "run", "-q"]).success();
    run
}

fn large(s: &mut Seeds) {
    let with = |sel: u8, payload: &[u8]| -> Vec<u8> { [&[sel][..], payload].concat() };
    let day = read_messages(
        &fixture("gardens_point_day_left.mcap"),
        "/camera/image/compressed",
    );
    let raw = read_messages(&fixture("rtabmap_raw_rgb8.mcap"), "/camera/image_raw");
    let fox = read_messages(
        &fixture("rtabmap_ros2_and_foxglove.mcap"),
        "/camera/foxglove",
    );
    s.put("cdr_image", "gardens_point_message", &with(0, &day[0].data));
    s.put("cdr_image", "rtabmap_raw_message", &with(1, &raw[0].data));
    s.put(
        "foxglove_image",
        "rtabmap_foxglove_message",
        &with(0, &fox[0].data),
    );
    let jpeg = std::fs::read(dataset("gardens_point_walking/day_left/Image000.jpg")).unwrap();
    s.put("pixels", "gardens_point_jpeg", &pixel_seed(0, 0, 0, &jpeg));
    let night = std::fs::read(dataset("gardens_point_walking/night_right/Image000.jpg")).unwrap();
    s.put(
        "pixels",
        "gardens_point_night_jpeg",
        &pixel_seed(0, 0, 0, &night),
    );
    // Real recordings cut to their first messages, with each writer's own chunking.
    for (file, topic) in [
        ("gardens_point_day_left.mcap", "/camera/image/compressed"),
        ("rtabmap_raw_rgb8.mcap", "/camera/image_raw"),
        ("rtabmap_ros2_and_foxglove.mcap", "/camera/foxglove"),
    ] {
        let schema = fixture_schema(file, topic);
        let encoding = if schema.1 == "protobuf" {
            "protobuf"
        } else {
            "cdr"
        };
        let msgs: Vec<Vec<u8>> = read_messages(&fixture(file), topic)
            .into_iter()
            .take(3)
            .map(|m| m.data)
            .collect();
        s.put(
            "mcap_source",
            &file.replace(".mcap", "_first3"),
            &mcap_bytes(
                &schema,
                encoding,
                &msgs,
                Some(mcap::Compression::Zstd),
                true,
            ),
        );
    }
    s.put(
        "mcap_source",
        "rtabmap_ros2_and_foxglove_whole",
        &std::fs::read(fixture("rtabmap_ros2_and_foxglove.mcap")).unwrap(),
    );
    // A 60-frame run's tables (as tests/tests/run.rs makes them).
    let tmp = tempfile::tempdir().unwrap();
    let text = format!(
        "profile = \"thesis\"\n[inputs.day_left]\npath = \"{}\"\nend = \"+11.8\"\n[inputs.day_right]\npath = \"{}\"\nend = \"+11.8\"\n[roles]\nvocabulary = [\"day_left\"]\nreference = [\"day_left\"]\nqueries = [\"day_right\"]\n",
        fixture("gardens_point_day_left.mcap").display(),
        fixture("gardens_point_day_right.mcap").display()
    );
    std::fs::write(tmp.path().join("p.toml"), text).unwrap();
    larc_in(tmp.path(), ["run", "p.toml", "--out", "run", "-q"]).success();
    let run = tmp.path().join("run");
    for f in files_under(&run) {
        if f.extension().is_some_and(|x| x == "parquet") {
            let name = f
                .strip_prefix(&run)
                .unwrap()
                .display()
                .to_string()
                .replace('/', "_");
            s.put(
                "parquet_tables",
                &format!("gp60_{name}"),
                &std::fs::read(&f).unwrap(),
            );
        }
    }
}

fn main() {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let large_set = args.iter().any(|a| a == "--large");
    args.retain(|a| a != "--large");
    let [out] = args.as_slice() else {
        eprintln!("usage: fuzz_seeds [--large] OUT_DIR");
        std::process::exit(2);
    };
    let mut s = Seeds {
        root: PathBuf::from(out),
        count: 0,
        bytes: 0,
    };
    if large_set {
        large(&mut s);
    } else {
        small(&mut s);
    }
    println!(
        "{} seeds, {} bytes, in {}",
        s.count,
        s.bytes,
        s.root.display()
    );
}
