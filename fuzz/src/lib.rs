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
/// [`larc_ingest::mcap_source::McapMessages`] (going on after skippable errors, as `--skip-bad` does),
/// each image channel's schema recognised once and its messages parsed; then the summary
/// `larc inspect` and topic selection read from the same bytes as a file.
pub fn mcap_source(data: &[u8]) {
    let mut reader = larc_ingest::mcap_source::McapMessages::from_reader(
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
    if larc_ingest::mcap_source::is_mcap(&path) {
        let _ = larc_ingest::mcap_source::summarize(&path);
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
    // The pixel budget: what the header (or the columns) declare is checked before decoding,
    // the stages reserve `decode_memory` from the process's budget on that size, and a frame
    // that decodes has exactly that size, within the budget (libFuzzer's -malloc_limit_mb
    // follows it: see README.md).
    let declared = pixels::frame_dimensions(format, width, height, body);
    let gray = pixels::decode_gray(format, width, height, body);
    let rgb = pixels::decode_rgb(format, width, height, body);
    let within = |w: u32, h: u32| {
        w > 0
            && h > 0
            && w <= MAX_SIDE
            && h <= MAX_SIDE
            && u64::from(w) * u64::from(h) <= pixels::MAX_FRAME_PIXELS
    };
    for (w, h) in gray
        .as_ref()
        .map(|g| (g.width, g.height))
        .into_iter()
        .chain(rgb.as_ref().map(|c| (c.width, c.height)))
    {
        assert!(
            within(w, h),
            "{name}: decoded {w}×{h}, outside the pixel budget"
        );
        assert_eq!(
            declared.as_ref().ok(),
            Some(&(w, h)),
            "{name}: decoded {w}×{h}, but the header said {declared:?}"
        );
        assert!(pixels::decode_memory(format, w, h) >= u64::from(w) * u64::from(h) * 4);
    }
    if let Ok(g) = &gray {
        assert_eq!(g.pixels.len(), g.width as usize * g.height as usize);
    }
    if let Ok(c) = &rgb {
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
/// provenance validation ([`larc_io::tables::TableReader::open`]), every batch through the table's
/// `from_batch`, and for the tables with catalogues or models the pipeline's own readers
/// (location index, scores, vocabulary).
///
/// The first byte chooses what is fuzzed. Even (a Parquet file starts with `P`, 0x50): the
/// bytes are the file. Odd: the key-value metadata of a valid table, where larc's declared
/// counts live (`larc.traversals`, `larc.locations`, …), which byte mutations of a file almost
/// never reach intact: bytes 1..3 are the length L of an edit script (u16 little-endian), the
/// next L bytes the script ([`edit_metadata`]), the rest a Parquet file whose rows are kept
/// and whose metadata is edited by the script before it is read as above.
pub fn parquet_tables(data: &[u8]) {
    quiet_panics();
    match data.split_first() {
        Some((first, rest)) if first % 2 == 1 => {
            let Some((len, rest)) = rest.split_first_chunk::<2>() else {
                return;
            };
            let len = usize::from(u16::from_le_bytes(*len)).min(rest.len());
            let (script, file) = rest.split_at(len);
            let original = scratch("original.parquet", file);
            let Some(edited) = edit_metadata(&original, script) else {
                return;
            };
            let path = scratch("table.parquet", &edited);
            parquet_tables_at(&path);
        }
        _ => {
            let path = scratch("table.parquet", data);
            parquet_tables_at(&path);
        }
    }
}

/// Keys the script can write, besides the file's own: larc's declared counts and catalogues.
const METADATA_KEYS: [&str; 12] = [
    "larc.traversals",
    "larc.locations",
    "larc.queries",
    "larc.skipped",
    "larc.channels",
    "larc.levels",
    "larc.k",
    "larc.depth",
    "larc.method",
    "larc.fewer_keypoints",
    "larc.learned",
    "larc.table",
];

/// Rewrites a Parquet file with its rows and edited key-value metadata; `None` when the file
/// does not read. The script is a list of operations, each an opcode byte and its operands:
/// `0 k b0..b3` sets every number in key k's JSON to the u32 b0..b3 (a declared count made
/// huge, or zero); `1 k n bytes` replaces key k's value by n bytes of text; `2 k` removes key
/// k; `3 j n bytes` sets key `METADATA_KEYS[j]` to n bytes of text. Keys are chosen modulo
/// their number, so every script means something.
fn edit_metadata(path: &Path, script: &[u8]) -> Option<Vec<u8>> {
    use parquet::arrow::ArrowWriter;
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    let file = std::fs::File::open(path).ok()?;
    let builder = std::panic::catch_unwind(|| ParquetRecordBatchReaderBuilder::try_new(file))
        .ok()?
        .ok()?;
    let mut meta: std::collections::BTreeMap<String, String> = builder
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .into_iter()
        .flatten()
        .filter(|kv| kv.key != "ARROW:schema")
        .filter_map(|kv| kv.value.clone().map(|v| (kv.key.clone(), v)))
        .collect();
    let schema = builder.schema().clone();
    let reader = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| builder.build()))
        .ok()?
        .ok()?;
    let mut batches = Vec::new();
    for b in reader {
        batches.push(b.ok()?);
        if batches.len() > 64 {
            return None;
        }
    }
    let mut ops = script.iter().copied();
    let text = |ops: &mut dyn Iterator<Item = u8>| -> String {
        let n = usize::from(ops.next().unwrap_or(0));
        String::from_utf8_lossy(&ops.take(n).collect::<Vec<u8>>()).into_owned()
    };
    while let Some(op) = ops.next() {
        let keys: Vec<String> = meta.keys().cloned().collect();
        let pick = |i: u8| keys.get(usize::from(i) % keys.len().max(1)).cloned();
        match op % 4 {
            0 => {
                let (Some(k), Some(bytes)) = (ops.next().and_then(pick), ops.next_chunk_of_four())
                else {
                    break;
                };
                let n = u32::from_le_bytes(bytes);
                if let Some(v) = meta.get_mut(&k) {
                    *v = match serde_json::from_str::<serde_json::Value>(v) {
                        Ok(mut json) => {
                            set_numbers(&mut json, n);
                            json.to_string()
                        }
                        Err(_) => n.to_string(),
                    };
                }
            }
            1 => {
                let Some(k) = ops.next().and_then(pick) else {
                    break;
                };
                let t = text(&mut ops);
                meta.insert(k, t);
            }
            2 => {
                let Some(k) = ops.next().and_then(pick) else {
                    break;
                };
                meta.remove(&k);
            }
            _ => {
                let Some(j) = ops.next() else { break };
                let k = METADATA_KEYS[usize::from(j) % METADATA_KEYS.len()];
                let t = text(&mut ops);
                meta.insert(k.to_owned(), t);
            }
        }
    }
    let schema = std::sync::Arc::new(arrow_schema::Schema::new(schema.fields().clone()));
    let mut out = Vec::new();
    let mut w = ArrowWriter::try_new(&mut out, schema.clone(), None).ok()?;
    for b in &batches {
        let b = b.clone().with_schema(schema.clone()).ok()?;
        w.write(&b).ok()?;
    }
    for (k, v) in meta {
        w.append_key_value_metadata(parquet::file::metadata::KeyValue::new(k, v));
    }
    w.close().ok()?;
    Some(out)
}

/// Four bytes from an iterator, if it has them.
trait NextFour {
    fn next_chunk_of_four(&mut self) -> Option<[u8; 4]>;
}

impl<I: Iterator<Item = u8>> NextFour for I {
    fn next_chunk_of_four(&mut self) -> Option<[u8; 4]> {
        Some([self.next()?, self.next()?, self.next()?, self.next()?])
    }
}

/// Every number in a JSON value set to `n`.
fn set_numbers(v: &mut serde_json::Value, n: u32) {
    match v {
        serde_json::Value::Number(x) => *x = n.into(),
        serde_json::Value::Array(a) => a.iter_mut().for_each(|x| set_numbers(x, n)),
        serde_json::Value::Object(m) => m.values_mut().for_each(|x| set_numbers(x, n)),
        _ => {}
    }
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
    let _ = larc_io::tables::peek(&path);
    for table in Table::ALL {
        let Ok(mut reader) = larc_io::tables::TableReader::open(&path, table) else {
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
                Table::Truth => larc_schemas::truth::from_batch(&batch, &origin).map(|r| r.len()),
                Table::Metrics => metrics::from_batch(&batch, &origin).map(|r| r.len()),
            };
            if let Ok(n) = rows {
                assert_eq!(n, batch.num_rows());
            }
        }
        match table {
            Table::LocationIndex => {
                let _ = larc_kernels::index::read_index(&path);
            }
            Table::Scores => {
                let _ = larc_kernels::score::read_scores(&path);
            }
            Table::Vocabulary => {
                let _ = larc_kernels::vocabulary::read_vocabulary(&path);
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
    let Ok(file) = larc_runner::PipelineFile::parse(toml, &sets, "fuzz.toml") else {
        return;
    };
    let resolved = match file.to_toml() {
        Ok(t) => t,
        Err(e) => panic!("a valid pipeline cannot be written back: {e}"),
    };
    match larc_runner::PipelineFile::parse(&resolved, &[], "resolved.toml") {
        Ok(again) => assert!(again == file, "the resolved pipeline differs:\n{resolved}"),
        Err(e) => {
            // The error and its sources, as `larc` prints them.
            let mut text = e.to_string();
            let mut source = std::error::Error::source(&e);
            while let Some(s) = source {
                text.push_str(&format!(": {s}"));
                source = s.source();
            }
            panic!("the resolved pipeline does not parse: {text}\n{resolved}")
        }
    }
}
