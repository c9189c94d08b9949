//! What travels over Zenoh: Arrow IPC streams of larc tables, and envelopes of several.
//!
//! A [`TableMessage`] is one self-contained Arrow IPC *stream* (schema, then zero or more record
//! batches): anything that reads Arrow IPC (pyarrow's `ipc.open_stream`, DuckDB, dora) can read
//! it. The schema's metadata says what it is:
//!
//! | key | value |
//! |---|---|
//! | `larc.table` | the table name, e.g. `frames` |
//! | `larc.schema_version` | the table's schema version; a consumer of another version refuses the message |
//! | `larc.traversal` | the traversal (stream messages) |
//! | `larc.shard`, `larc.seq` | position in the stream: shard number, message number in the shard |
//! | `larc.end_of_stream` | `true` on the message that closes a shard (no batches) |
//! | `larc.messages`, `larc.rows` | on an end-of-stream: what the shard held, so a consumer can tell it lost nothing |
//! | `larc.shards` | on an end-of-stream: how many shards the traversal has |
//! | `larc.final`, `larc.hash`, `larc.provenance` | on the last end-of-stream of a traversal: the content identity and provenance of the table as its producer persists it |

use std::collections::BTreeMap;
use std::io::Cursor;
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_schema::Schema;
use larc_schemas::Table;

use crate::{Error, Result};

/// Metadata keys of stream messages.
pub mod keys {
    pub const TABLE: &str = "larc.table";
    pub const SCHEMA_VERSION: &str = "larc.schema_version";
    pub const TRAVERSAL: &str = "larc.traversal";
    pub const SHARD: &str = "larc.shard";
    pub const SEQ: &str = "larc.seq";
    pub const END_OF_STREAM: &str = "larc.end_of_stream";
    pub const MESSAGES: &str = "larc.messages";
    pub const ROWS: &str = "larc.rows";
    pub const SHARDS: &str = "larc.shards";
    pub const FINAL: &str = "larc.final";
    pub const HASH: &str = "larc.hash";
    pub const PROVENANCE: &str = "larc.provenance";
}

/// One table message: a table's batches with their metadata.
#[derive(Clone, Debug)]
pub struct TableMessage {
    pub table: Table,
    pub schema_version: u32,
    /// Every `larc.*` key of the schema metadata except the table and version.
    pub meta: BTreeMap<String, String>,
    pub batches: Vec<RecordBatch>,
}

impl TableMessage {
    /// A message of `table` with these batches and metadata.
    pub fn new(table: Table, batches: Vec<RecordBatch>) -> TableMessage {
        TableMessage {
            table,
            schema_version: table.version(),
            meta: BTreeMap::new(),
            batches,
        }
    }

    /// Adds a metadata entry.
    pub fn with(mut self, key: &str, value: impl ToString) -> TableMessage {
        self.meta.insert(key.to_owned(), value.to_string());
        self
    }

    /// A metadata value.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.meta.get(key).map(String::as_str)
    }

    /// A numeric metadata value, with a message naming the key when it is missing or bad.
    pub fn number(&self, key: &str) -> Result<u64> {
        let v = self.get(key).ok_or_else(|| Error::MissingKey {
            table: self.table,
            key: key.to_owned(),
        })?;
        v.parse().map_err(|source| Error::NotANumber {
            table: self.table,
            key: key.to_owned(),
            value: v.to_owned(),
            source,
        })
    }

    /// Whether this message closes a shard.
    pub fn is_end(&self) -> bool {
        self.get(keys::END_OF_STREAM) == Some("true")
    }

    /// Rows in all batches.
    pub fn rows(&self) -> usize {
        self.batches.iter().map(RecordBatch::num_rows).sum()
    }

    /// The Arrow IPC stream bytes.
    pub fn encode(&self) -> Result<Vec<u8>> {
        let encode = |step: &'static str| move |source| Error::Encode { step, source };
        let base = self.table.schema();
        let mut metadata: std::collections::HashMap<String, String> = self
            .meta
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        metadata.insert(keys::TABLE.to_owned(), self.table.name().to_owned());
        metadata.insert(
            keys::SCHEMA_VERSION.to_owned(),
            self.schema_version.to_string(),
        );
        let schema = Arc::new(Schema::new_with_metadata(base.fields().clone(), metadata));
        let mut writer = arrow_ipc::writer::StreamWriter::try_new(Vec::new(), &schema)
            .map_err(encode("starting an Arrow IPC stream"))?;
        for b in &self.batches {
            if b.schema().fields() != schema.fields() {
                return Err(Error::WrongBatch { table: self.table });
            }
            let b = b
                .clone()
                .with_schema(schema.clone())
                .map_err(encode("attaching the message schema"))?;
            writer
                .write(&b)
                .map_err(encode("writing an Arrow IPC batch"))?;
        }
        writer
            .finish()
            .map_err(encode("finishing an Arrow IPC stream"))?;
        writer
            .into_inner()
            .map_err(encode("finishing an Arrow IPC stream"))
    }

    /// Reads a message, checking that it is a larc table of the version this larc reads.
    /// `origin` (a key expression) names it in errors.
    pub fn decode(bytes: &[u8], origin: &str) -> Result<TableMessage> {
        let reader = arrow_ipc::reader::StreamReader::try_new(Cursor::new(bytes), None).map_err(
            |source| Error::NotArrowStream {
                origin: origin.to_owned(),
                source,
            },
        )?;
        let schema = reader.schema();
        let md = schema.metadata();
        let name = md.get(keys::TABLE).ok_or_else(|| Error::NoTableMetadata {
            origin: origin.to_owned(),
        })?;
        let table = Table::from_name(name).ok_or_else(|| Error::UnknownTable {
            origin: origin.to_owned(),
            name: name.clone(),
        })?;
        larc_schemas::validate(table, &schema, origin)?;
        let schema_version = md
            .get(keys::SCHEMA_VERSION)
            .map(|v| v.parse::<u32>())
            .transpose()
            .map_err(|source| Error::SchemaVersion {
                origin: origin.to_owned(),
                source,
            })?
            .unwrap_or(table.version());
        let meta = md
            .iter()
            .filter(|(k, _)| {
                k.starts_with("larc.") && *k != keys::TABLE && *k != keys::SCHEMA_VERSION
            })
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        let mut batches = Vec::new();
        for b in reader {
            batches.push(b.map_err(|source| Error::DamagedBatch {
                origin: origin.to_owned(),
                source,
            })?);
        }
        Ok(TableMessage {
            table,
            schema_version,
            meta,
            batches,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use larc_schemas::keypoints::{self, KeypointRow};

    fn rows(n: u32) -> Vec<KeypointRow> {
        (0..n)
            .map(|i| KeypointRow {
                traversal: "t".into(),
                frame_index: i,
                keypoint: 0,
                x: i as f32,
                y: 1.0,
                sigma: 1.6,
                octave: 0,
                layer: 1,
                response: 0.5,
                orientation: 0.0,
            })
            .collect()
    }

    #[test]
    fn table_messages_round_trip_with_their_metadata() {
        let m = TableMessage::new(
            Table::Keypoints,
            vec![
                keypoints::to_batch(&rows(3)).unwrap(),
                keypoints::to_batch(&[]).unwrap(),
            ],
        )
        .with(keys::TRAVERSAL, "t")
        .with(keys::SEQ, 4);
        let back = TableMessage::decode(&m.encode().unwrap(), "k").unwrap();
        assert_eq!(back.table, Table::Keypoints);
        assert_eq!(back.schema_version, keypoints::VERSION);
        assert_eq!(back.get(keys::TRAVERSAL), Some("t"));
        assert_eq!(back.number(keys::SEQ).unwrap(), 4);
        assert_eq!(back.batches.len(), 2);
        assert_eq!(
            keypoints::from_batch(&back.batches[0], "k").unwrap(),
            rows(3)
        );
        assert!(!back.is_end());
    }

    #[test]
    fn another_schema_version_or_table_is_refused_naming_the_key() {
        let mut m = TableMessage::new(Table::Keypoints, vec![]);
        m.schema_version = 99;
        let err = TableMessage::decode(&m.encode().unwrap(), "larc/r/keypoints/t/0")
            .unwrap_err()
            .to_string();
        assert!(err.contains("larc/r/keypoints/t/0"), "{err}");
        let err = TableMessage::decode(b"not arrow", "k").unwrap_err();
        assert!(matches!(err, Error::NotArrowStream { .. }), "{err}");
        assert!(err.to_string().contains("not an Arrow IPC stream"), "{err}");
    }
}
