//! The catalogue of tables and the schema check run on every read.

use std::fmt;

use arrow_schema::{Schema, SchemaRef};

use crate::error::{Result, SchemaError};
use crate::provenance::{KEY_SCHEMA_VERSION, KEY_TABLE};
use crate::{
    descriptors, frames, keypoints, location_index, metrics, posteriors, scores, truth, vocabulary,
    words,
};

/// A table that crosses a stage boundary.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Table {
    Frames,
    Keypoints,
    Descriptors,
    Vocabulary,
    Words,
    LocationIndex,
    Scores,
    Posteriors,
    Truth,
    Metrics,
}

impl Table {
    /// Every table, in data-flow order.
    pub const ALL: [Table; 10] = [
        Table::Frames,
        Table::Keypoints,
        Table::Descriptors,
        Table::Vocabulary,
        Table::Words,
        Table::LocationIndex,
        Table::Scores,
        Table::Posteriors,
        Table::Truth,
        Table::Metrics,
    ];

    /// The name written as `larc.table` and used in file names.
    pub fn name(self) -> &'static str {
        match self {
            Table::Frames => "frames",
            Table::Keypoints => "keypoints",
            Table::Descriptors => "descriptors",
            Table::Vocabulary => "vocabulary",
            Table::Words => "words",
            Table::LocationIndex => "location_index",
            Table::Scores => "scores",
            Table::Posteriors => "posteriors",
            Table::Truth => "truth",
            Table::Metrics => "metrics",
        }
    }

    /// The table named `name`, if there is one.
    pub fn from_name(name: &str) -> Option<Table> {
        Table::ALL.into_iter().find(|t| t.name() == name)
    }

    /// The schema version this larc writes and reads.
    pub fn version(self) -> u32 {
        match self {
            Table::Frames => frames::VERSION,
            Table::Keypoints => keypoints::VERSION,
            Table::Descriptors => descriptors::VERSION,
            Table::Vocabulary => vocabulary::VERSION,
            Table::Words => words::VERSION,
            Table::LocationIndex => location_index::VERSION,
            Table::Scores => scores::VERSION,
            Table::Posteriors => posteriors::VERSION,
            Table::Truth => truth::VERSION,
            Table::Metrics => metrics::VERSION,
        }
    }

    /// The Arrow schema (without metadata; provenance is attached when writing).
    pub fn schema(self) -> SchemaRef {
        match self {
            Table::Frames => frames::schema(),
            Table::Keypoints => keypoints::schema(),
            Table::Descriptors => descriptors::schema(),
            Table::Vocabulary => vocabulary::schema(),
            Table::Words => words::schema(),
            Table::LocationIndex => location_index::schema(),
            Table::Scores => scores::schema(),
            Table::Posteriors => posteriors::schema(),
            Table::Truth => truth::schema(),
            Table::Metrics => metrics::schema(),
        }
    }
}

impl fmt::Display for Table {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Checks that `found` (the schema of a file or message, with its metadata) is a `table` that
/// this larc can read.
///
/// The `larc.table` and `larc.schema_version` metadata keys are checked when present; files
/// from other tools may leave them out, so that any feature-based vision system can feed the
/// later stages. Every column of the expected schema must be present with exactly the expected
/// type; extra columns are allowed and ignored. A column declared nullable in the file where the
/// schema says non-null is accepted here (pyarrow declares everything nullable); the adapters
/// reject actual nulls row by row.
pub fn validate(table: Table, found: &Schema, origin: &str) -> Result<()> {
    check_identity(table, found.metadata(), origin)?;
    let expected = table.schema();
    for field in expected.fields() {
        match found.field_with_name(field.name()) {
            Err(_) => {
                return Err(SchemaError::MissingColumn {
                    origin: origin.to_owned(),
                    table: table.name(),
                    column: field.name().clone(),
                    expected: field.data_type().clone(),
                    found: found
                        .fields()
                        .iter()
                        .map(|f| format!("{} ({})", f.name(), f.data_type()))
                        .collect::<Vec<_>>()
                        .join(", "),
                });
            }
            Ok(actual) => {
                if !types_match(field.data_type(), actual.data_type()) {
                    return Err(SchemaError::WrongType {
                        origin: origin.to_owned(),
                        table: table.name(),
                        column: field.name().clone(),
                        expected: field.data_type().clone(),
                        found: actual.data_type().clone(),
                    });
                }
            }
        }
    }
    Ok(())
}

fn check_identity(table: Table, metadata: &arrow_schema::Metadata, origin: &str) -> Result<()> {
    if let Some(name) = metadata.get(KEY_TABLE)
        && name != table.name()
    {
        return Err(SchemaError::WrongTable {
            origin: origin.to_owned(),
            expected: table.name(),
            found: name.clone(),
        });
    }
    if let Some(version) = metadata.get(KEY_SCHEMA_VERSION)
        && version.parse::<u32>().ok() != Some(table.version())
    {
        return Err(SchemaError::WrongVersion {
            origin: origin.to_owned(),
            table: table.name(),
            expected: table.version(),
            found: version.clone(),
            larc: crate::LARC_VERSION,
        });
    }
    Ok(())
}

/// Types match when they are equal, ignoring the nullability and names of nested list items
/// (writers disagree on `item` versus `element`).
fn types_match(expected: &arrow_schema::DataType, found: &arrow_schema::DataType) -> bool {
    use arrow_schema::DataType::List;
    match (expected, found) {
        (List(e), List(f)) => types_match(e.data_type(), f.data_type()),
        (e, f) => e == f,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow_schema::{DataType, Field};

    #[test]
    fn every_table_validates_against_itself_and_has_named_columns() {
        for table in Table::ALL {
            let schema = table.schema();
            validate(table, &schema, "self").unwrap();
            assert_eq!(Table::from_name(table.name()), Some(table));
            assert!(!schema.fields().is_empty(), "{table}");
        }
    }

    #[test]
    fn a_wrong_column_type_is_named_with_expected_and_found() {
        let mut fields: Vec<Field> = frames::schema()
            .fields()
            .iter()
            .map(|f| f.as_ref().clone())
            .collect();
        fields[1] = Field::new("frame_index", DataType::Utf8, false);
        let err = validate(Table::Frames, &Schema::new(fields), "x.parquet").unwrap_err();
        let text = err.to_string();
        assert!(text.contains("x.parquet"), "{text}");
        assert!(text.contains("`frame_index`"), "{text}");
        assert!(text.contains("expected UInt32"), "{text}");
        assert!(text.contains("type Utf8"), "{text}");
    }

    #[test]
    fn a_missing_column_is_named_and_the_found_columns_listed() {
        let fields: Vec<Field> = keypoints::schema()
            .fields()
            .iter()
            .filter(|f| f.name() != "sigma")
            .map(|f| f.as_ref().clone())
            .collect();
        let err = validate(Table::Keypoints, &Schema::new(fields), "k.parquet").unwrap_err();
        let text = err.to_string();
        assert!(text.contains("`sigma` is missing"), "{text}");
        assert!(text.contains("frame_index (UInt32)"), "{text}");
    }

    #[test]
    fn metadata_naming_another_table_or_version_is_rejected() {
        let schema = frames::schema();
        let other = Schema::new_with_metadata(schema.fields().clone(), [(KEY_TABLE, "scores")]);
        let text = validate(Table::Frames, &other, "f")
            .unwrap_err()
            .to_string();
        assert!(text.contains("`scores` table"), "{text}");
        let future =
            Schema::new_with_metadata(schema.fields().clone(), [(KEY_SCHEMA_VERSION, "99")]);
        let text = validate(Table::Frames, &future, "f")
            .unwrap_err()
            .to_string();
        assert!(text.contains("version 99"), "{text}");
    }

    #[test]
    fn extra_columns_and_nullable_declarations_are_accepted() {
        let mut fields: Vec<Field> = words::schema()
            .fields()
            .iter()
            .map(|f| f.as_ref().clone().with_nullable(true))
            .collect();
        fields.push(Field::new("comment", DataType::Utf8, true));
        validate(Table::Words, &Schema::new(fields), "w").unwrap();
    }
}
