//! Provenance: the key-value metadata every file larc writes carries.
//!
//! The keys are plain strings so that DuckDB, pyarrow or `parquet-tools` show them as they are:
//!
//! | key | value |
//! |---|---|
//! | `larc.table` | table name, e.g. `frames` |
//! | `larc.schema_version` | integer |
//! | `larc.stage` | the stage that wrote the file, e.g. `decode` |
//! | `larc.params` | the stage's parameters as a JSON object (keys sorted) |
//! | `larc.inputs` | JSON array of `{"name", "hash"}`: each input and its content hash |
//! | `larc.version` | the larc version that wrote the file |
//! | `larc.traversals` | JSON object: traversal name → number of frame slots (frame indices `0..n`) |
//! | `larc.<other>` | table-specific facts, documented in the table's module |
//!
//! Nothing time-dependent is stored here (wall times go into the run manifest), so the same
//! inputs and parameters give byte-identical files.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::Table;
use crate::error::{Result, SchemaError};

pub(crate) const KEY_TABLE: &str = "larc.table";
pub(crate) const KEY_SCHEMA_VERSION: &str = "larc.schema_version";
const KEY_STAGE: &str = "larc.stage";
const KEY_PARAMS: &str = "larc.params";
const KEY_INPUTS: &str = "larc.inputs";
const KEY_VERSION: &str = "larc.version";
const KEY_TRAVERSALS: &str = "larc.traversals";
const PREFIX: &str = "larc.";

/// Frame slots (or locations) a table may declare beyond the rows it holds. Frames without
/// keypoints have no keypoint, descriptor or word rows, queries without scores no score rows and
/// locations no query scored none, so declared counts may exceed the rows; but every declared
/// slot costs memory downstream (a location of the index, a state of the filter), so a count
/// the file cannot back is refused: one edited number in a 9 KB table must not make a stage
/// allocate gigabytes. 1,048,576 slots cost about 100 MB at most downstream.
pub const DECLARED_WITHOUT_ROWS: u64 = 1 << 20;

/// Number of frame slots per traversal: frame indices of a traversal run over `0..n`. Tables
/// with one row per keypoint or word lose frames that have none, so the count travels with
/// every table and downstream stages (and metric denominators) still see every frame.
pub type TraversalCounts = BTreeMap<String, u32>;

/// One input of a stage and its content hash (BLAKE3, hex), so that a changed input is noticed.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputIdentity {
    /// What the input is: a path as given, or a role such as `reference`.
    pub name: String,
    /// `blake3:` followed by the hex digest of the input's bytes.
    pub hash: String,
}

/// The provenance of one table.
#[derive(Clone, Debug, PartialEq)]
pub struct Provenance {
    pub table: Table,
    pub schema_version: u32,
    pub stage: String,
    /// Parameters as JSON. `serde_json` keeps object keys sorted, so equal parameters give equal
    /// text.
    pub params: serde_json::Value,
    pub inputs: Vec<InputIdentity>,
    pub larc_version: String,
    pub traversals: TraversalCounts,
    /// Table-specific entries, stored under `larc.<key>`.
    pub extra: BTreeMap<String, String>,
}

impl Provenance {
    /// Provenance for `table` written now by `stage` of this larc.
    pub fn new(table: Table, stage: &str, params: serde_json::Value) -> Provenance {
        Provenance {
            table,
            schema_version: table.version(),
            stage: stage.to_owned(),
            params,
            inputs: Vec::new(),
            larc_version: crate::LARC_VERSION.to_owned(),
            traversals: TraversalCounts::new(),
            extra: BTreeMap::new(),
        }
    }

    /// Adds an input identity.
    pub fn with_input(mut self, name: impl Into<String>, hash: impl Into<String>) -> Self {
        self.inputs.push(InputIdentity {
            name: name.into(),
            hash: hash.into(),
        });
        self
    }

    /// Sets the traversal frame counts.
    pub fn with_traversals(mut self, traversals: TraversalCounts) -> Self {
        self.traversals = traversals;
        self
    }

    /// Adds a table-specific entry under `larc.<key>`.
    pub fn with_extra(mut self, key: &str, value: impl Into<String>) -> Self {
        self.extra.insert(key.to_owned(), value.into());
        self
    }

    /// The key-value pairs to store in a file, sorted by key.
    pub fn to_metadata(&self) -> BTreeMap<String, String> {
        let mut out = BTreeMap::new();
        out.insert(KEY_TABLE.to_owned(), self.table.name().to_owned());
        out.insert(
            KEY_SCHEMA_VERSION.to_owned(),
            self.schema_version.to_string(),
        );
        out.insert(KEY_STAGE.to_owned(), self.stage.clone());
        out.insert(KEY_PARAMS.to_owned(), self.params.to_string());
        out.insert(KEY_INPUTS.to_owned(), to_json(&self.inputs));
        out.insert(KEY_VERSION.to_owned(), self.larc_version.clone());
        out.insert(KEY_TRAVERSALS.to_owned(), to_json(&self.traversals));
        for (k, v) in &self.extra {
            out.insert(format!("{PREFIX}{k}"), v.clone());
        }
        out
    }

    /// Reads provenance back from a file's metadata. `origin` names the file in errors.
    ///
    /// Returns `Ok(None)` when the metadata has no `larc.table` key (a file from another tool).
    pub fn from_metadata<'a>(
        metadata: impl IntoIterator<Item = (&'a String, &'a String)>,
        origin: &str,
    ) -> Result<Option<Provenance>> {
        let metadata: BTreeMap<&str, &str> = metadata
            .into_iter()
            .map(|(k, v)| (k.as_str(), v.as_str()))
            .collect();
        let Some(&table_name) = metadata.get(KEY_TABLE) else {
            return Ok(None);
        };
        let bad = |key: &str, problem: String| SchemaError::BadMetadata {
            origin: origin.to_owned(),
            key: key.to_owned(),
            problem,
        };
        let table = Table::from_name(table_name)
            .ok_or_else(|| bad(KEY_TABLE, format!("unknown table `{table_name}`")))?;
        let schema_version = match metadata.get(KEY_SCHEMA_VERSION).copied() {
            Some(v) => v
                .parse()
                .map_err(|_| bad(KEY_SCHEMA_VERSION, format!("`{v}` is not an integer")))?,
            None => table.version(),
        };
        let json = |key: &str| -> Result<Option<serde_json::Value>> {
            metadata
                .get(key)
                .map(|text| serde_json::from_str(text).map_err(|e| bad(key, e.to_string())))
                .transpose()
        };
        let params = json(KEY_PARAMS)?.unwrap_or(serde_json::Value::Null);
        let inputs = match json(KEY_INPUTS)? {
            Some(v) => serde_json::from_value(v).map_err(|e| bad(KEY_INPUTS, e.to_string()))?,
            None => Vec::new(),
        };
        let traversals = match json(KEY_TRAVERSALS)? {
            Some(v) => serde_json::from_value(v).map_err(|e| bad(KEY_TRAVERSALS, e.to_string()))?,
            None => TraversalCounts::new(),
        };
        let reserved = [
            KEY_TABLE,
            KEY_SCHEMA_VERSION,
            KEY_STAGE,
            KEY_PARAMS,
            KEY_INPUTS,
            KEY_VERSION,
            KEY_TRAVERSALS,
        ];
        let extra = metadata
            .iter()
            .filter(|(k, _)| !reserved.contains(k))
            .filter_map(|(k, v)| {
                k.strip_prefix(PREFIX)
                    .map(|k| (k.to_owned(), (*v).to_owned()))
            })
            .collect();
        Ok(Some(Provenance {
            table,
            schema_version,
            stage: metadata
                .get(KEY_STAGE)
                .map(|s| (*s).to_owned())
                .unwrap_or_default(),
            params,
            inputs,
            larc_version: metadata
                .get(KEY_VERSION)
                .map(|s| (*s).to_owned())
                .unwrap_or_default(),
            traversals,
            extra,
        }))
    }

    /// Checks the counts this provenance declares against the `rows` its table holds, so that
    /// no stage sizes anything by a number the file cannot back (see [`DECLARED_WITHOUT_ROWS`]).
    /// Frames tables declare exactly their rows plus the frames skipped while decoding
    /// (`larc.skipped`); a location index one location per row. `origin` names the file.
    pub fn check_declared(&self, rows: u64, origin: &str) -> Result<()> {
        let bad = |key: &str, problem: String| SchemaError::BadMetadata {
            origin: origin.to_owned(),
            key: key.to_owned(),
            problem,
        };
        let declared: u64 = self.traversals.values().map(|&n| u64::from(n)).sum();
        let (allowed, why) = match self.table {
            Table::Frames => {
                let skipped: Vec<serde_json::Value> =
                    self.extra_json("skipped", origin)?.unwrap_or_default();
                let slots = skipped
                    .iter()
                    .filter(|s| s.get("frame_index").is_some_and(|f| !f.is_null()))
                    .count() as u64;
                (
                    rows + slots,
                    format!(
                        "a frames table has a row for every frame but the {slots} skipped ones (larc.skipped)"
                    ),
                )
            }
            _ => (
                rows.saturating_add(DECLARED_WITHOUT_ROWS),
                format!(
                    "larc accepts at most {DECLARED_WITHOUT_ROWS} frames without rows (frames without keypoints or words, queries without scores)"
                ),
            ),
        };
        if declared > allowed {
            let (name, most) = self
                .traversals
                .iter()
                .max_by_key(|(_, n)| **n)
                .map(|(t, n)| (t.as_str(), *n))
                .unwrap_or_default();
            return Err(bad(
                KEY_TRAVERSALS,
                format!(
                    "declares {declared} frames (traversal `{name}`: {most}) but the `{}` table holds {rows} rows; {why}. The number was edited or the file is damaged",
                    self.table
                ),
            ));
        }
        for key in ["locations", "queries"] {
            let Some(text) = self.extra.get(key) else {
                continue;
            };
            let count = crate::location_index::LocationCatalog::declared_len(text, origin, key)?;
            let (allowed, why) = match (self.table, key) {
                (Table::LocationIndex, "locations") => (
                    rows,
                    "a location index has a row for every location".to_owned(),
                ),
                _ => (
                    rows.saturating_add(DECLARED_WITHOUT_ROWS),
                    format!(
                        "larc accepts at most {DECLARED_WITHOUT_ROWS} locations without rows (locations no query scored)"
                    ),
                ),
            };
            if count > allowed {
                return Err(bad(
                    &format!("{PREFIX}{key}"),
                    format!(
                        "the catalogue declares {count} locations but the `{}` table holds {rows} rows; {why}. The number was edited or the file is damaged",
                        self.table
                    ),
                ));
            }
        }
        Ok(())
    }

    /// A table-specific entry parsed from JSON; `origin` names the file in errors.
    pub fn extra_json<T: serde::de::DeserializeOwned>(
        &self,
        key: &str,
        origin: &str,
    ) -> Result<Option<T>> {
        self.extra
            .get(key)
            .map(|text| {
                serde_json::from_str(text).map_err(|e| SchemaError::BadMetadata {
                    origin: origin.to_owned(),
                    key: format!("{PREFIX}{key}"),
                    problem: e.to_string(),
                })
            })
            .transpose()
    }
}

fn to_json<T: Serialize>(value: &T) -> String {
    // Serialising plain vectors and string maps cannot fail.
    serde_json::to_string(value).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn provenance_round_trips_through_metadata() {
        let p = Provenance::new(
            Table::Keypoints,
            "keypoints",
            serde_json::json!({"keypoints": 20, "sigma0": 1.6}),
        )
        .with_input("frames.parquet", "blake3:00ff")
        .with_traversals([("day_left".to_owned(), 200)].into())
        .with_extra("working_size", "640");
        let meta = p.to_metadata();
        assert_eq!(meta["larc.table"], "keypoints");
        assert_eq!(meta["larc.params"], r#"{"keypoints":20,"sigma0":1.6}"#);
        let back = Provenance::from_metadata(&meta, "k").unwrap().unwrap();
        assert_eq!(back, p);
    }

    #[test]
    fn metadata_without_larc_keys_is_not_provenance() {
        assert!(
            Provenance::from_metadata(&BTreeMap::new(), "x")
                .unwrap()
                .is_none()
        );
    }

    #[test]
    fn malformed_json_names_the_key() {
        let mut meta =
            Provenance::new(Table::Frames, "decode", serde_json::Value::Null).to_metadata();
        meta.insert("larc.inputs".into(), "{not json".into());
        let err = Provenance::from_metadata(&meta, "f.parquet").unwrap_err();
        assert!(
            err.to_string()
                .contains("f.parquet: metadata key `larc.inputs`")
        );
    }
}
