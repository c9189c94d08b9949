//! The one error type of the schemas crate.

use arrow_schema::DataType;

/// `Result` with [`SchemaError`].
pub type Result<T, E = SchemaError> = std::result::Result<T, E>;

/// What can be wrong with a table or a value read from it. Every variant names where the
/// problem is (`origin`: a file path, a Zenoh key or another description given by the caller),
/// what was expected and what was found.
#[derive(Debug, thiserror::Error)]
pub enum SchemaError {
    /// The file's metadata names another table.
    #[error(
        "{origin}: expected a larc `{expected}` table, but its metadata says it is a `{found}` table"
    )]
    WrongTable {
        origin: String,
        expected: &'static str,
        found: String,
    },
    /// The schema version is not one this larc reads.
    #[error(
        "{origin}: `{table}` table schema version {found} is not supported; this larc ({larc}) reads version {expected}"
    )]
    WrongVersion {
        origin: String,
        table: &'static str,
        expected: u32,
        found: String,
        larc: &'static str,
    },
    /// A required column is absent.
    #[error(
        "{origin}: column `{column}` is missing from the `{table}` table (expected a column of type {expected}); columns found: {found}"
    )]
    MissingColumn {
        origin: String,
        table: &'static str,
        column: String,
        expected: DataType,
        found: String,
    },
    /// A column has another type than the schema says.
    #[error(
        "{origin}: column `{column}` of the `{table}` table has type {found}, expected {expected}"
    )]
    WrongType {
        origin: String,
        table: &'static str,
        column: String,
        expected: DataType,
        found: DataType,
    },
    /// A column that must not hold nulls holds one.
    #[error(
        "{origin}: column `{column}` of the `{table}` table has a null at row {row}; it must always have a value"
    )]
    UnexpectedNull {
        origin: String,
        table: &'static str,
        column: &'static str,
        row: usize,
    },
    /// A value is outside what the table allows.
    #[error("{origin}: column `{column}` of the `{table}` table, row {row}: {problem}")]
    BadValue {
        origin: String,
        table: &'static str,
        column: &'static str,
        row: usize,
        problem: String,
    },
    /// The provenance metadata is present but malformed.
    #[error("{origin}: metadata key `{key}` is malformed: {problem}")]
    BadMetadata {
        origin: String,
        key: String,
        problem: String,
    },
    /// Image bytes that do not decode as the frame says they should.
    #[error("{problem}")]
    Pixels { problem: String },
    /// Building a record batch failed; this is a bug in the writer, reported with its table.
    #[error("building a `{table}` record batch: {source}")]
    Build {
        table: &'static str,
        #[source]
        source: arrow_schema::ArrowError,
    },
}
