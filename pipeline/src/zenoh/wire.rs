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
//!
//! An [`Envelope`] (jobs and results of distributed runs) is `LARCENV1`, a little-endian `u32`
//! length and a JSON header, a `u32` count, then each part as a `u64` length and a
//! [`TableMessage`].

use std::collections::BTreeMap;
use std::io::Cursor;
use std::sync::Arc;

use anyhow::{Context, bail};
use arrow_array::RecordBatch;
use arrow_schema::Schema;
use larc_schemas::Table;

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
    pub fn number(&self, key: &str) -> anyhow::Result<u64> {
        let v = self
            .get(key)
            .with_context(|| format!("{} message without `{key}`", self.table))?;
        v.parse()
            .with_context(|| format!("{} message: `{key}` = `{v}` is not a number", self.table))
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
    pub fn encode(&self) -> anyhow::Result<Vec<u8>> {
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
            .context("starting an Arrow IPC stream")?;
        for b in &self.batches {
            if b.schema().fields() != schema.fields() {
                bail!(
                    "a `{}` batch whose columns are not the table's schema (a larc bug)",
                    self.table
                );
            }
            let b = b
                .clone()
                .with_schema(schema.clone())
                .context("attaching the message schema")?;
            writer.write(&b).context("writing an Arrow IPC batch")?;
        }
        writer.finish().context("finishing an Arrow IPC stream")?;
        writer.into_inner().context("finishing an Arrow IPC stream")
    }

    /// Reads a message, checking that it is a larc table of the version this larc reads.
    /// `origin` (a key expression) names it in errors.
    pub fn decode(bytes: &[u8], origin: &str) -> anyhow::Result<TableMessage> {
        let reader = arrow_ipc::reader::StreamReader::try_new(Cursor::new(bytes), None)
            .with_context(|| format!("{origin}: not an Arrow IPC stream"))?;
        let schema = reader.schema();
        let md = schema.metadata();
        let name = md.get(keys::TABLE).with_context(|| {
            format!("{origin}: an Arrow IPC stream without `larc.table` metadata; larc messages say which table they carry")
        })?;
        let table =
            Table::from_name(name).with_context(|| format!("{origin}: unknown table `{name}`"))?;
        larc_schemas::validate(table, &schema, origin)?;
        let schema_version = md
            .get(keys::SCHEMA_VERSION)
            .map(|v| v.parse::<u32>())
            .transpose()
            .with_context(|| format!("{origin}: `larc.schema_version` is not a number"))?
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
            batches.push(b.with_context(|| format!("{origin}: a damaged Arrow IPC batch"))?);
        }
        Ok(TableMessage {
            table,
            schema_version,
            meta,
            batches,
        })
    }
}

const ENVELOPE_MAGIC: &[u8; 8] = b"LARCENV1";

/// A JSON header and table messages: one job or one result of a distributed run.
#[derive(Clone, Debug)]
pub struct Envelope {
    pub header: serde_json::Value,
    pub parts: Vec<TableMessage>,
}

impl Envelope {
    /// An envelope with a header only.
    pub fn header(header: serde_json::Value) -> Envelope {
        Envelope {
            header,
            parts: Vec::new(),
        }
    }

    pub fn encode(&self) -> anyhow::Result<Vec<u8>> {
        let header = serde_json::to_vec(&self.header)?;
        let mut out = Vec::with_capacity(header.len() + 64);
        out.extend_from_slice(ENVELOPE_MAGIC);
        out.extend_from_slice(&u32::try_from(header.len())?.to_le_bytes());
        out.extend_from_slice(&header);
        out.extend_from_slice(&u32::try_from(self.parts.len())?.to_le_bytes());
        for p in &self.parts {
            let bytes = p.encode()?;
            out.extend_from_slice(&(bytes.len() as u64).to_le_bytes());
            out.extend_from_slice(&bytes);
        }
        Ok(out)
    }

    pub fn decode(bytes: &[u8], origin: &str) -> anyhow::Result<Envelope> {
        let mut at = 0usize;
        let mut take = |n: usize| -> anyhow::Result<&[u8]> {
            let end = at
                .checked_add(n)
                .filter(|&e| e <= bytes.len())
                .with_context(|| {
                    format!(
                        "{origin}: a larc envelope cut short ({} bytes)",
                        bytes.len()
                    )
                })?;
            let s = &bytes[at..end];
            at = end;
            Ok(s)
        };
        if take(8)? != ENVELOPE_MAGIC {
            bail!("{origin}: not a larc envelope (no LARCENV1 magic)");
        }
        let u32_at = |s: &[u8]| -> u32 { u32::from_le_bytes([s[0], s[1], s[2], s[3]]) };
        let n = u32_at(take(4)?) as usize;
        let header: serde_json::Value = serde_json::from_slice(take(n)?)
            .with_context(|| format!("{origin}: the envelope header is not JSON"))?;
        let parts_n = u32_at(take(4)?) as usize;
        let mut parts = Vec::with_capacity(parts_n.min(1024));
        for i in 0..parts_n {
            let l = take(8)?;
            let len = u64::from_le_bytes([l[0], l[1], l[2], l[3], l[4], l[5], l[6], l[7]]);
            let len = usize::try_from(len)?;
            parts.push(TableMessage::decode(
                take(len)?,
                &format!("{origin} part {i}"),
            )?);
        }
        Ok(Envelope { header, parts })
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
        let err = TableMessage::decode(b"not arrow", "k")
            .unwrap_err()
            .to_string();
        assert!(err.contains("not an Arrow IPC stream"), "{err}");
    }

    #[test]
    fn envelopes_round_trip_and_damage_is_an_error() {
        let e = Envelope {
            header: serde_json::json!({"kind": "keypoints", "shard": 3}),
            parts: vec![
                TableMessage::new(
                    Table::Keypoints,
                    vec![keypoints::to_batch(&rows(2)).unwrap()],
                ),
                TableMessage::new(Table::Keypoints, vec![]),
            ],
        };
        let bytes = e.encode().unwrap();
        let back = Envelope::decode(&bytes, "x").unwrap();
        assert_eq!(back.header["shard"], 3);
        assert_eq!(back.parts.len(), 2);
        assert_eq!(back.parts[0].rows(), 2);
        let err = Envelope::decode(&bytes[..bytes.len() - 5], "x")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("cut short") || err.contains("damaged"),
            "{err}"
        );
    }
}
