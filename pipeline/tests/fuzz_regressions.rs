//! Inputs the fuzz targets (`fuzz/`) found, each once a crash or an allocation of hundreds of
//! megabytes: every one is now a clear error naming what is wrong. The files are the minimised
//! or original fuzzer inputs, in `tests/fuzz_regressions/`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};

use larc::mcap_source::{McapError, McapMessages};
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
    let summary = larc::mcap_source::summarize(&path).unwrap();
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
    use larc::mcap_source::check_record;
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

/// `parquet_tables`: a scores table whose footer gives a column chunk a negative offset; the
/// parquet reader asserted on it ("column start and length should not be negative") while
/// reading the batches.
#[test]
fn a_column_chunk_outside_the_file_is_refused_when_the_table_is_opened() {
    let path = input("parquet_negative_column_chunk_offset.parquet");
    let err = larc::tables::TableReader::open(&path, Table::Scores)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        err.contains("parquet_negative_column_chunk_offset.parquet")
            && err.contains("outside the file"),
        "{err}"
    );
    let err = larc::localise::read_scores(&path)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("outside the file"), "{err}");
}

/// `parquet_tables`: a scores table one of whose data pages is dictionary-encoded without a
/// dictionary page; the parquet reader panicked ("Decoder for dict should have been set"). The
/// panic is now an error naming the file, and the reader stops.
#[test]
fn a_panic_inside_the_parquet_reader_is_an_error_naming_the_file() {
    let path = input("parquet_dictionary_page_missing.parquet");
    let mut reader = larc::tables::TableReader::open(&path, Table::Scores).unwrap();
    let errors: Vec<String> = reader
        .by_ref()
        .filter_map(|b| b.err().map(|e| e.to_string()))
        .collect();
    assert_eq!(errors.len(), 1, "{errors:?}");
    assert!(
        errors[0].contains("parquet_dictionary_page_missing.parquet")
            && errors[0].contains("the parquet reader failed on this file"),
        "{}",
        errors[0]
    );
    assert!(reader.next().is_none());
    let err = larc::localise::read_scores(&path)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("failed on this file"), "{err}");
}
