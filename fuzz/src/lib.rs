//! The bodies of larc's fuzz targets (`fuzz_targets/*.rs` call these), kept in a library so that
//! every target states its oracle in one place.
//!
//! Each function takes the fuzzer's bytes, drives one of larc's input parsers the way the
//! pipeline does, and checks what larc promises about the result beyond "no panic": decoded
//! images have the size they claim, a reader that stops on a fatal error stays stopped, a
//! pipeline file that parses survives its own round trip. A broken promise panics, which
//! libFuzzer reports as a crash with the input.
//!
//! Allocation bounds are not checked here but by libFuzzer (`-malloc_limit_mb`, see
//! `README.md`): every target runs with a limit below which larc's stated memory bounds
//! must keep it.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use larc_decode::{DecodedImage, ImageSchema, Verify};
use larc_schemas::pixels::{self, MAX_SIDE, PixelFormat};
use larc_schemas::{Table, descriptors, frames, keypoints, metrics, posteriors, words};

/// A file of this process in a RAM-backed folder, overwritten by every execution (the readers
/// under test take paths).
fn scratch(name: &str, data: &[u8]) -> PathBuf {
    let dir = if Path::new("/dev/shm").is_dir() {
        PathBuf::from("/dev/shm")
    } else {
        std::env::temp_dir()
    };
    let path = dir.join(format!("larc-fuzz-{}-{name}", std::process::id()));
    if std::fs::write(&path, data).is_err() {
        // No scratch space is a broken machine, not a finding.
        std::process::exit(2);
    }
    path
}

/// What every decoded image must satisfy, whatever the bytes were.
fn check_image(img: &DecodedImage) {
    assert!(
        img.width > 0 && img.height > 0 && img.width <= MAX_SIDE && img.height <= MAX_SIDE,
        "decoded image of {}×{}",
        img.width,
        img.height
    );
    if let Some(bpp) = img.format.bytes_per_pixel() {
        assert_eq!(
            img.data.len(),
            img.width as usize * img.height as usize * bpp,
            "raw {} image of {}×{} with {} bytes",
            img.format.as_str(),
            img.width,
            img.height,
            img.data.len()
        );
    }
}

/// The MCAP frame source as `larc decode` drives it: every message of the file through
/// [`larc::mcap_source::McapMessages`] (going on after skippable errors, as `--skip-bad` does),
/// each image channel's schema recognised once and its messages parsed; then the summary
/// `larc inspect` and topic selection read from the same bytes as a file.
pub fn mcap_source(data: &[u8]) {
    let mut reader = larc::mcap_source::McapMessages::from_reader(
        Path::new("fuzz.mcap"),
        std::io::Cursor::new(data.to_vec()),
    );
    let mut schemas: HashMap<u16, Option<ImageSchema>> = HashMap::new();
    while let Some(next) = reader.next_message() {
        match next {
            Ok(m) => {
                let c = &m.channel;
                let schema = *schemas.entry(c.id).or_insert_with(|| {
                    ImageSchema::recognise(
                        &c.schema_name,
                        &c.schema_encoding,
                        &c.schema_data,
                        &c.message_encoding,
                    )
                    .ok()
                    .flatten()
                });
                if let Some(s) = schema
                    && let Ok(img) = larc_decode::decode_message(s, &m.data)
                {
                    check_image(&img);
                }
            }
            Err(e) => {
                assert!(!e.to_string().is_empty());
                if !e.is_skippable() {
                    assert!(
                        reader.next_message().is_none(),
                        "the reader went on after a fatal error: {e}"
                    );
                    break;
                }
            }
        }
    }
    let path = scratch("input.mcap", data);
    if larc::mcap_source::is_mcap(&path) {
        let _ = larc::mcap_source::summarize(&path);
    }
}

/// One ROS 2 image message in CDR; the first byte chooses `sensor_msgs/msg/CompressedImage`
/// (even) or `sensor_msgs/msg/Image` (odd).
pub fn cdr_image(data: &[u8]) {
    image_message(
        data,
        [ImageSchema::Ros2CompressedImage, ImageSchema::Ros2Image],
    );
}

/// One foxglove image message in protobuf; the first byte chooses `foxglove.CompressedImage`
/// (even) or `foxglove.RawImage` (odd).
pub fn foxglove_image(data: &[u8]) {
    image_message(
        data,
        [
            ImageSchema::FoxgloveCompressedImage,
            ImageSchema::FoxgloveRawImage,
        ],
    );
}

/// One image message of the schema the first byte chooses (even: the first, odd: the second).
fn image_message(data: &[u8], schemas: [ImageSchema; 2]) {
    let Some((&which, payload)) = data.split_first() else {
        return;
    };
    let schema = schemas[usize::from(which % 2)];
    if let Ok(img) = larc_decode::decode_message(schema, payload) {
        check_image(&img);
    }
}

/// A stored frame's bytes decoded to pixels the way every stage does
/// ([`pixels::decode_gray`] for keypoints and verification, [`pixels::decode_rgb`] for
/// histograms and drawings). Input: format (1 byte, one of [`PixelFormat::NAMES`]), width and
/// height (u16 little-endian each), then the frame's `data`.
pub fn pixels(data: &[u8]) {
    // larc turns a panic inside the JPEG decoder into an error (`pixels::decode_jpeg`), as the
    // parquet target does for the parquet reader: see there.
    quiet_panics();
    let Some((head, body)) = data.split_first_chunk::<5>() else {
        return;
    };
    let name = PixelFormat::NAMES[usize::from(head[0]) % PixelFormat::NAMES.len()];
    let Some(format) = PixelFormat::parse(name) else {
        return;
    };
    let width = u32::from(u16::from_le_bytes([head[1], head[2]]));
    let height = u32::from(u16::from_le_bytes([head[3], head[4]]));
    let gray = pixels::decode_gray(format, width, height, body);
    let rgb = pixels::decode_rgb(format, width, height, body);
    if let Ok(g) = &gray {
        assert!(g.width > 0 && g.height > 0 && g.width <= MAX_SIDE && g.height <= MAX_SIDE);
        assert_eq!(g.pixels.len(), g.width as usize * g.height as usize);
    }
    if let Ok(c) = &rgb {
        assert!(c.width > 0 && c.height > 0 && c.width <= MAX_SIDE && c.height <= MAX_SIDE);
        assert_eq!(c.pixels.len(), c.width as usize * c.height as usize * 3);
    }
    // A frame that passed verification (grey decode) must be readable by the stages that
    // want colour, at the same size.
    if let (Ok(g), true) = (&gray, format.is_compressed() || rgb.is_ok()) {
        match &rgb {
            Ok(c) => assert_eq!(
                (g.width, g.height),
                (c.width, c.height),
                "grey and colour sizes differ"
            ),
            Err(e) => panic!("{name}: decodes to grey but not to colour: {e}"),
        }
    }
    if format.is_compressed()
        && let Ok(img) = larc_decode::decode_file(body)
    {
        check_image(&img);
        let _ = larc_decode::verify(&img, Verify::Full);
    }
}

/// A Parquet file read as each larc table, through the readers the stages use: schema and
/// provenance validation ([`larc::tables::TableReader::open`]), every batch through the table's
/// `from_batch`, and for the tables with catalogues or models the pipeline's own readers
/// (location index, scores, vocabulary).
pub fn parquet_tables(data: &[u8]) {
    quiet_panics();
    let path = scratch("table.parquet", data);
    parquet_tables_at(&path);
}

/// Lets larc catch the panics of third-party parsers it guards.
fn quiet_panics() {
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        // larc turns a panic inside the parquet reader into an error (`tables::guarded`);
        // libfuzzer-sys's hook would abort before the panic got there. A panic anywhere else
        // still ends the run (it unwinds to libfuzzer-sys, which aborts). Quiet, because the
        // caught ones are many; LARC_FUZZ_PANICS=1 prints them.
        let print = std::env::var_os("LARC_FUZZ_PANICS").is_some();
        std::panic::set_hook(Box::new(move |info| {
            if print {
                eprintln!("panic: {info}");
            }
        }));
    });
}

fn parquet_tables_at(path: &std::path::Path) {
    let path = path.to_path_buf();
    let _ = larc::tables::peek(&path);
    for table in Table::ALL {
        let Ok(mut reader) = larc::tables::TableReader::open(&path, table) else {
            continue;
        };
        let origin = reader.origin();
        for batch in reader.by_ref() {
            let Ok(batch) = batch else { break };
            let rows = match table {
                Table::Frames => frames::from_batch(&batch, &origin).map(|r| r.len()),
                Table::Keypoints => keypoints::from_batch(&batch, &origin).map(|r| r.len()),
                Table::Descriptors => descriptors::from_batch(&batch, &origin).map(|r| r.len()),
                Table::Vocabulary => {
                    larc_schemas::vocabulary::from_batch(&batch, &origin).map(|r| r.len())
                }
                Table::Words => words::from_batch(&batch, &origin).map(|r| r.len()),
                Table::LocationIndex => {
                    larc_schemas::location_index::from_batch(&batch, &origin).map(|r| r.len())
                }
                Table::Scores => larc_schemas::scores::from_batch(&batch, &origin).map(|r| r.len()),
                Table::Posteriors => posteriors::from_batch(&batch, &origin).map(|r| r.len()),
                Table::Metrics => metrics::from_batch(&batch, &origin).map(|r| r.len()),
            };
            if let Ok(n) = rows {
                assert_eq!(n, batch.num_rows());
            }
        }
        match table {
            Table::LocationIndex => {
                let _ = larc::localise::read_index(&path);
            }
            Table::Scores => {
                let _ = larc::localise::read_scores(&path);
            }
            Table::Vocabulary => {
                let _ = larc::vocabulary::read_vocabulary(&path);
            }
            _ => {}
        }
    }
}

/// A pipeline file, with `--set` overrides after the first NUL byte (one per line), parsed and
/// validated as `larc run` does; a file that parses must give itself back from its resolved
/// form (what a run folder's `pipeline.toml` holds).
pub fn pipeline_file(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let (toml, sets) = text.split_once('\0').unwrap_or((text, ""));
    let sets: Vec<String> = sets.lines().map(str::to_owned).collect();
    let Ok(file) = larc::runner::PipelineFile::parse(toml, &sets, "fuzz.toml") else {
        return;
    };
    let resolved = match file.to_toml() {
        Ok(t) => t,
        Err(e) => panic!("a valid pipeline cannot be written back: {e}"),
    };
    match larc::runner::PipelineFile::parse(&resolved, &[], "resolved.toml") {
        Ok(again) => assert!(again == file, "the resolved pipeline differs:\n{resolved}"),
        Err(e) => panic!("the resolved pipeline does not parse: {e:#}\n{resolved}"),
    }
}
