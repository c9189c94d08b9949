//! Inputs the fuzz targets (`fuzz/`) found, each once a crash or an allocation of hundreds of
//! megabytes: every one is now a clear error naming what is wrong. The files are the minimised
//! or original fuzzer inputs, in `tests/fuzz_regressions/`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};

use larc_ingest::mcap_source::{McapError, McapMessages};
use larc_schemas::Table;

fn input(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fuzz_regressions")
        .join(name)
}

/// `mcap_source`: a Header record whose `library` string declares 808 MB in a 36-byte record.
/// `mcap` (through binrw) reserved the declared length before reading it.
#[test]
fn a_string_longer_than_its_record_is_malformed_before_mcap_allocates_it() {
    let path = input("mcap_header_string_claims_808MB.mcap");
    let mut reader = McapMessages::from_reader(&path, std::fs::File::open(&path).unwrap());
    match reader.next_message() {
        Some(Err(e @ McapError::Malformed { .. })) => {
            let text = e.to_string();
            assert!(
                text.contains("`library` declares 808334898 bytes but only 4 remain"),
                "{text}"
            );
        }
        other => panic!("expected a malformed-file error, got {other:?}"),
    }
    assert!(reader.next_message().is_none(), "reading stops after it");
    let summary = larc_ingest::mcap_source::summarize(&path).unwrap();
    assert!(
        summary
            .problems
            .iter()
            .any(|p| p.contains("declares 808334898 bytes")),
        "{:?}",
        summary.problems
    );
}

/// `mcap_source`: a record (unknown opcode 0x65) that declares 537 MB in a 2 KB file. `mcap`
/// grows its read buffer, zeroed, to what the reader is asked for; larc asked for the whole
/// record. It now reads a MB at a time, so the file's end comes first: a truncated recording.
#[test]
fn a_record_longer_than_the_file_is_a_truncated_recording() {
    let path = input("mcap_record_claims_512MB.mcap");
    let mut reader = McapMessages::from_reader(&path, std::fs::File::open(&path).unwrap());
    let mut last = None;
    while let Some(m) = reader.next_message() {
        if let Err(e) = m {
            last = Some(e);
        }
    }
    match last {
        Some(e @ McapError::Truncated { .. }) => {
            assert!(e.to_string().contains("ends inside a record"), "{e}")
        }
        other => panic!("expected a truncated recording, got {other:?}"),
    }
}

/// The same check on every record kind whose layout has lengths, on hand-made records: a
/// length one byte too long is refused, the exact length passes.
#[test]
fn every_length_field_is_checked_against_its_record() {
    use larc_ingest::mcap_source::check_record;
    let string = |s: &str| {
        [
            (s.len() as u32).to_le_bytes().to_vec(),
            s.as_bytes().to_vec(),
        ]
        .concat()
    };
    // Schema: id, name, encoding, data.
    let schema = [
        vec![1, 0],
        string("sensor_msgs/msg/Image"),
        string("ros2msg"),
        4u32.to_le_bytes().to_vec(),
        b"abcd".to_vec(),
    ]
    .concat();
    assert!(check_record(0x03, &schema).is_ok());
    let mut long = schema.clone();
    let at = long.len() - 8;
    long[at..at + 4].copy_from_slice(&5u32.to_le_bytes());
    assert!(
        check_record(0x03, &long)
            .unwrap_err()
            .contains("`data` declares 5 bytes")
    );
    // Channel: id, schema id, topic, encoding, metadata map of strings.
    let map = [string("k"), string("value")].concat();
    let channel = [
        vec![1, 0, 1, 0],
        string("/camera"),
        string("cdr"),
        (map.len() as u32).to_le_bytes().to_vec(),
        map.clone(),
    ]
    .concat();
    assert!(check_record(0x04, &channel).is_ok());
    let mut bad_map = channel.clone();
    let at = channel.len() - map.len() + 5; // the value's length, inside the map
    bad_map[at..at + 4].copy_from_slice(&6u32.to_le_bytes());
    assert!(
        check_record(0x04, &bad_map)
            .unwrap_err()
            .contains("`metadata` declares 6 bytes")
    );
    // Attachment shorter than its header: `mcap` sliced out of bounds on it.
    let attachment = [
        vec![0; 16],
        string("a"),
        string("b"),
        10u64.to_le_bytes().to_vec(),
    ]
    .concat();
    assert!(
        check_record(0x09, &attachment)
            .unwrap_err()
            .contains("`data` declares 10 bytes")
    );
}

/// `mcap_source`: a Chunk Index whose `message_index_offsets` map declares a byte length that
/// is not a whole number of 10-byte entries. `mcap` reads whole entries until the length is
/// used up, so it read past the map into the `compression` string's bytes, took a stray
/// 2.3 GB length from them and reserved it. The map's length is now checked against its entries.
#[test]
fn a_chunk_index_map_of_partial_entries_is_malformed_before_mcap_overruns_it() {
    let path = input("mcap_chunk_index_map_overruns.mcap");
    let mut reader = McapMessages::from_reader(&path, std::fs::File::open(&path).unwrap());
    let mut errors = Vec::new();
    while let Some(m) = reader.next_message() {
        if let Err(e) = m {
            errors.push(e);
        }
    }
    let last = errors.last().expect("an error");
    assert!(matches!(last, McapError::Malformed { .. }), "{last:?}");
    let text = last.to_string();
    assert!(
        text.contains("`message_index_offsets` declares")
            && text.contains("not a whole number of 10-byte entries"),
        "{text}"
    );
    // A hand-made Chunk Index: one whole entry passes, one byte more is refused.
    let index = |map_len: u32| {
        [
            vec![0; 32],
            map_len.to_le_bytes().to_vec(),
            vec![0; map_len as usize],
            vec![0; 8],
            0u32.to_le_bytes().to_vec(),
            vec![0; 16],
        ]
        .concat()
    };
    assert!(larc_ingest::mcap_source::check_record(0x08, &index(10)).is_ok());
    assert!(
        larc_ingest::mcap_source::check_record(0x08, &index(11))
            .unwrap_err()
            .contains("not a whole number")
    );
}

/// `parquet_tables`: a scores table whose footer gives a column chunk a negative offset; the
/// parquet reader asserted on it ("column start and length should not be negative") while
/// reading the batches.
#[test]
fn a_column_chunk_outside_the_file_is_refused_when_the_table_is_opened() {
    let path = input("parquet_negative_column_chunk_offset.parquet");
    let err = larc_io::tables::TableReader::open(&path, Table::Scores)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        err.contains("parquet_negative_column_chunk_offset.parquet")
            && err.contains("outside the file"),
        "{err}"
    );
    let err = larc_kernels::score::read_scores(&path)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("outside the file"), "{err}");
}

/// `parquet_tables`: a scores table one of whose data pages is dictionary-encoded without a
/// dictionary page; the parquet reader panicked ("Decoder for dict should have been set").
/// Opening now walks the page headers (for the dictionary check) and refuses the file there;
/// a panic while reading batches is turned into an error naming the file by `tables::guarded`
/// (unit-tested in `tables`).
#[test]
fn a_data_page_without_its_dictionary_is_an_error_naming_the_file() {
    let path = input("parquet_dictionary_page_missing.parquet");
    let err = match larc_io::tables::TableReader::open(&path, Table::Scores) {
        Err(e) => e.to_string(),
        Ok(mut reader) => {
            let errors: Vec<String> = reader
                .by_ref()
                .filter_map(|b| b.err().map(|e| e.to_string()))
                .collect();
            assert_eq!(errors.len(), 1, "{errors:?}");
            assert!(reader.next().is_none());
            errors[0].clone()
        }
    };
    assert!(
        err.contains("parquet_dictionary_page_missing.parquet"),
        "{err}"
    );
    assert!(larc_kernels::score::read_scores(&path).is_err());
}

/// `parquet_tables`: a 4.5 KB table whose dictionary page declares over a billion 8-byte
/// values. The parquet reader sizes and zero-fills the dictionary from that count before
/// decoding it: a 9.6 GB allocation. Dictionary pages are now checked against their bytes
/// when the table is opened.
#[test]
fn a_dictionary_page_declaring_more_values_than_it_holds_is_refused_at_open() {
    let path = input("parquet_dictionary_declares_1G_values.parquet");
    let mut refused = 0;
    for table in Table::ALL {
        match larc_io::tables::TableReader::open(&path, table) {
            Ok(_) => panic!("opened as {table:?}"),
            Err(e) => {
                let text = e.to_string();
                if text.contains("dictionary page declares") {
                    assert!(
                        text.contains("parquet_dictionary_declares_1G_values.parquet")
                            && text.contains("values but holds"),
                        "{text}"
                    );
                    refused += 1;
                }
            }
        }
    }
    assert!(refused >= 1, "no table got as far as the dictionary check");
}

/// `pixels`: a 495-byte JPEG whose frame header declares 10529 × 15112. The decoder fills the
/// missing image data, so decoding it made a 159-megapixel image of padding and took over 10 s.
/// A JPEG with less than a bit per 8×8 block is now refused before decoding.
#[test]
fn a_jpeg_too_short_for_its_declared_size_is_refused_before_decoding() {
    use larc_schemas::pixels::{PixelFormat, decode_gray, decode_rgb};
    let data = std::fs::read(input("jpeg_500_bytes_declares_159_megapixels.jpg")).unwrap();
    for err in [
        decode_rgb(PixelFormat::Jpeg, 0, 0, &data).unwrap_err(),
        decode_gray(PixelFormat::Jpeg, 0, 0, &data).unwrap_err(),
    ] {
        let text = err.to_string();
        // Refused from its header either way: since the pixel budget, for its 159 megapixels
        // before the bit-per-block bound is reached (which still refuses smaller such files).
        assert!(
            text.contains("10529×15112")
                && (text.contains("truncated") || text.contains("per-frame budget")),
            "{text}"
        );
    }
}

/// `pixels`: a 1 KB JPEG on which zune-jpeg's AVX2 IDCT unwraps a `None` and panics. The
/// decoder's panic is now an error saying the JPEG is malformed. (Where the CPU has no AVX2,
/// zune-jpeg takes another path and the file may decode or fail otherwise: it must not panic.)
#[test]
fn a_jpeg_that_makes_the_decoder_panic_is_an_error() {
    use larc_schemas::pixels::{PixelFormat, decode_gray, decode_rgb};
    let data = std::fs::read(input("jpeg_panics_zune_idct.jpg")).unwrap();
    let rgb = decode_rgb(PixelFormat::Jpeg, 0, 0, &data);
    let gray = decode_gray(PixelFormat::Jpeg, 0, 0, &data);
    if std::arch::is_x86_feature_detected!("avx2") {
        let e = rgb.err().or(gray.err()).expect("an error on this input");
        assert!(e.to_string().contains("JPEG"), "{e}");
    }
}
