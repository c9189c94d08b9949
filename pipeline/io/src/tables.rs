//! Parquet files of larc tables: written atomically with provenance, read back through schema
//! validation.
//!
//! A [`TableWriter`] writes into a hidden temporary file in the destination folder and renames
//! it into place only when the table is complete and synced, so an interrupted stage (an error,
//! Ctrl-C, a kill, a full disk) never leaves a half-written table under the real name. The file
//! is hashed while it is written; the hash is the table's identity for provenance and reruns.
//!
//! Layout choices are for scans with DuckDB, Polars or pyarrow: zstd compression, statistics
//! on, dictionary encoding for the repeated strings, and row groups of a fixed number of rows
//! per table (so that the bytes do not depend on how the writer was fed, which keeps outputs
//! byte-identical across thread counts).

use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use arrow_array::RecordBatch;
use arrow_schema::SchemaRef;
use larc_schemas::{Provenance, SchemaError, Table};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder};
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::{EnabledStatistics, WriterProperties};

/// `Result` with [`TableError`].
pub type Result<T, E = TableError> = std::result::Result<T, E>;

/// What can go wrong reading or writing a table file. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum TableError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: io::Error,
    },
    #[error("{path}: not a readable Parquet file: {source}")]
    Parquet {
        path: String,
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// Writing failed (a full disk, a lost device): the table was not written.
    #[error("{path}: cannot write the table: {source}")]
    Write {
        path: String,
        #[source]
        source: parquet::errors::ParquetError,
    },
    #[error(transparent)]
    Schema(#[from] SchemaError),
    #[error(
        "{path}: writing a `{table}` batch whose columns are not the table's schema (a larc bug)"
    )]
    WrongBatch { path: String, table: Table },
    /// A shard file of a distributed run that cannot be written or read.
    #[error("{}: shard file: {problem}", path.display())]
    Shard { path: PathBuf, problem: String },
    /// The caller asked the work to stop ([`crate::interrupt::cancel`]); nothing was written.
    #[error("{path}: interrupted; the table was not written")]
    Interrupted { path: String },
    /// `--out` names one of the command's inputs, which writing would replace
    /// ([`refuse_overwriting_input`]).
    #[error(
        "--out {} names an input of this command{}: writing it would replace the input; write the output elsewhere",
        out.display(),
        match input {
            Some(input) => format!(" ({} and {} are the same file)", out.display(), input.display()),
            None => String::new(),
        }
    )]
    OverwritesInput {
        out: PathBuf,
        /// The input, when it is the same file under another path.
        input: Option<PathBuf>,
    },
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> TableError + '_ {
    move |source| TableError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn pq_err(path: &Path) -> impl FnOnce(parquet::errors::ParquetError) -> TableError + '_ {
    move |source| TableError::Parquet {
        path: path.display().to_string(),
        source,
    }
}

/// A Parquet error while writing: the I/O error under it when there is one (`No space left on
/// device`), so that a failed write does not read like an unreadable file.
fn write_err(path: &Path) -> impl FnOnce(parquet::errors::ParquetError) -> TableError + '_ {
    move |source| match source {
        parquet::errors::ParquetError::External(inner) => match inner.downcast::<io::Error>() {
            Ok(io) => io_err(path)(*io),
            Err(other) => TableError::Write {
                path: path.display().to_string(),
                source: parquet::errors::ParquetError::External(other),
            },
        },
        source => TableError::Write {
            path: path.display().to_string(),
            source,
        },
    }
}

/// Rows per row group, by table: frames carry whole images, so their groups are small.
fn row_group_rows(table: Table) -> usize {
    match table {
        Table::Frames => 64,
        Table::Metrics => 1 << 16,
        _ => 1 << 17,
    }
}

/// The BLAKE3 identity of some bytes, as written in provenance.
pub fn identity(hash: blake3::Hash) -> String {
    format!("blake3:{}", hash.to_hex())
}

/// The identity of a file's content.
pub fn hash_file(path: &Path) -> Result<String> {
    let mut hasher = blake3::Hasher::new();
    let file = File::open(path).map_err(io_err(path))?;
    hasher
        .update_reader(io::BufReader::with_capacity(1 << 20, file))
        .map_err(io_err(path))?;
    Ok(identity(hasher.finalize()))
}

/// What kind of file system entry `meta` describes, in words for messages (`a FIFO`, `a
/// socket`, …). Used where a special file must be named rather than read: reading a FIFO
/// blocks until someone writes to it.
pub fn file_kind(meta: &std::fs::Metadata) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        let t = meta.file_type();
        if t.is_fifo() {
            return "a FIFO (named pipe)";
        }
        if t.is_socket() {
            return "a socket";
        }
        if t.is_block_device() || t.is_char_device() {
            return "a device";
        }
    }
    if meta.is_dir() {
        "a folder"
    } else if meta.is_file() {
        "a file"
    } else {
        "a special file"
    }
}

/// A table a stage reads: the path it is opened at, and the name the tables made from it record
/// in their provenance. A run's artifacts are named relative to their run folder (so every run
/// folder records its inputs the same way, wherever it is and whatever the working directory);
/// a path given on the command line is named as given.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Input {
    pub path: PathBuf,
    pub name: String,
}

impl Input {
    /// A table at a path given by the user, named as given.
    pub fn given(path: &Path) -> Input {
        Input {
            path: path.to_path_buf(),
            name: path.display().to_string(),
        }
    }

    /// The artifact `rel` of the run folder at `root`, named `rel`.
    pub fn in_run(root: &Path, rel: impl AsRef<Path>) -> Input {
        let rel = rel.as_ref();
        Input {
            path: root.join(rel),
            name: rel.display().to_string(),
        }
    }

    /// Several tables given by the user.
    pub fn given_all(paths: &[PathBuf]) -> Vec<Input> {
        paths.iter().map(|p| Input::given(p)).collect()
    }

    /// The identity of the table's content.
    pub fn hash(&self) -> Result<String> {
        hash_file(&self.path)
    }
}

/// A file handle that hashes everything written through it.
struct HashingFile {
    file: io::BufWriter<File>,
    hasher: blake3::Hasher,
}

impl Write for HashingFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.file.write(buf)?;
        self.hasher.update(&buf[..n]);
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.file.flush()
    }
}

/// What a finished table file is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WrittenTable {
    pub path: PathBuf,
    pub rows: u64,
    pub bytes: u64,
    /// Content identity (`blake3:…`).
    pub hash: String,
}

/// The hidden temporary file (`.NAME.XXXX.tmp` in `dir`) an output is written to before it is
/// renamed into place. It is created with the usual mode of a new file, 0666 less the umask (a
/// plain temporary file would be 0600 and keep that mode through the rename, so a teammate's
/// tools or a web server could not read the run), and the `.tmp` suffix that run folders and
/// commands clean up after a killed writer.
pub fn temporary_output(dir: &Path, name: &str) -> io::Result<tempfile::NamedTempFile> {
    let prefix = format!(".{name}.");
    remove_stale_temporaries(dir, &prefix);
    let mut b = tempfile::Builder::new();
    b.prefix(&prefix).suffix(".tmp");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        b.permissions(std::fs::Permissions::from_mode(0o666));
    }
    b.tempfile_in(dir)
}

/// Refuses to write `out` when it is one of `inputs`: the same path, or the same file reached
/// through a link (same device and inode), or — for an input folder — a path inside it that the
/// output would replace. Writing goes through a temporary file renamed over `out`, so the
/// input would be replaced whole: `larc decode rec.mcap --out rec.mcap` would turn the
/// recording into Parquet. Checked before anything is written.
pub fn refuse_overwriting_input(out: &Path, inputs: &[&Path]) -> Result<()> {
    let Ok(out_meta) = std::fs::metadata(out) else {
        return Ok(());
    };
    for input in inputs {
        let Ok(in_meta) = std::fs::metadata(input) else {
            continue;
        };
        if same_file(&out_meta, &in_meta) {
            return Err(TableError::OverwritesInput {
                out: out.to_path_buf(),
                input: (out != *input).then(|| input.to_path_buf()),
            });
        }
    }
    Ok(())
}

/// Whether two metadata describe the same file (device and inode).
pub fn same_file(a: &std::fs::Metadata, b: &std::fs::Metadata) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        a.dev() == b.dev() && a.ino() == b.ino()
    }
    #[cfg(not(unix))]
    {
        let _ = (a, b);
        false
    }
}

/// Removes the temporary files an earlier writer of the same output left when it was killed
/// (`.NAME.XXXX.tmp`: what [`temporary_output`] makes), as `larc run` does in a run folder.
/// Failing to remove one only leaves it there.
fn remove_stale_temporaries(dir: &Path, prefix: &str) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name.starts_with(prefix) && name.ends_with(".tmp") && entry.path().is_file() {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// Writes one table file atomically.
pub struct TableWriter {
    table: Table,
    path: PathBuf,
    schema: SchemaRef,
    temp: tempfile::TempPath,
    writer: ArrowWriter<HashingFile>,
    rows: u64,
    /// Declared after `temp`: forgotten once the file is renamed or removed.
    _registered: crate::interrupt::Registered,
}

impl TableWriter {
    /// Starts writing `table` to `path`. The folder must exist. The provenance is given at
    /// [`TableWriter::finish`], when everything it records (counts, skipped inputs) is known;
    /// it goes into the Parquet footer's key-value metadata.
    pub fn create(path: &Path, table: Table) -> Result<TableWriter> {
        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "table".to_owned());
        let temp = temporary_output(&dir, &name).map_err(io_err(path))?;
        let file = temp.as_file().try_clone().map_err(io_err(path))?;
        let temp = temp.into_temp_path();
        let registered = crate::interrupt::Registered::new(&temp);
        let schema = table.schema();
        let props = WriterProperties::builder()
            .set_compression(Compression::ZSTD(ZstdLevel::default()))
            .set_statistics_enabled(EnabledStatistics::Page)
            .set_max_row_group_row_count(Some(row_group_rows(table)))
            .set_created_by(format!("larc {}", larc_schemas::LARC_VERSION))
            .build();
        let sink = HashingFile {
            file: io::BufWriter::with_capacity(1 << 20, file),
            hasher: blake3::Hasher::new(),
        };
        let writer =
            ArrowWriter::try_new(sink, schema.clone(), Some(props)).map_err(write_err(path))?;
        Ok(TableWriter {
            table,
            path: path.to_path_buf(),
            schema,
            temp,
            writer,
            rows: 0,
            _registered: registered,
        })
    }

    /// Appends a batch of the table (built by the table's `to_batch`). Fails once the caller
    /// asked the work to stop ([`crate::interrupt::cancel`]): a stage ends at its next batch.
    pub fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        if crate::interrupt::cancelled() {
            return Err(TableError::Interrupted {
                path: self.path.display().to_string(),
            });
        }
        if batch.schema().fields() != self.schema.fields() {
            return Err(TableError::WrongBatch {
                path: self.path.display().to_string(),
                table: self.table,
            });
        }
        let batch = batch
            .clone()
            .with_schema(self.schema.clone())
            .map_err(|_| TableError::WrongBatch {
                path: self.path.display().to_string(),
                table: self.table,
            })?;
        self.writer.write(&batch).map_err(write_err(&self.path))?;
        self.rows += batch.num_rows() as u64;
        Ok(())
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Completes the file with its provenance, syncs it and renames it into place.
    pub fn finish(mut self, provenance: &Provenance) -> Result<WrittenTable> {
        let path = self.path;
        if provenance.table != self.table {
            return Err(TableError::WrongBatch {
                path: path.display().to_string(),
                table: self.table,
            });
        }
        for (key, value) in provenance.to_metadata() {
            self.writer
                .append_key_value_metadata(parquet::file::metadata::KeyValue::new(key, value));
        }
        let mut sink = self.writer.into_inner().map_err(write_err(&path))?;
        sink.flush().map_err(io_err(&path))?;
        let hash = identity(sink.hasher.finalize());
        let file = sink
            .file
            .into_inner()
            .map_err(|e| io_err(&path)(e.into_error()))?;
        file.sync_all().map_err(io_err(&path))?;
        let bytes = file.metadata().map_err(io_err(&path))?.len();
        drop(file);
        self.temp
            .persist(&path)
            .map_err(|e| io_err(&path)(e.error))?;
        sync_parent(&path);
        Ok(WrittenTable {
            path,
            rows: self.rows,
            bytes,
            hash,
        })
    }
}

/// Makes a rename durable; failure only weakens durability, so it is ignored.
fn sync_parent(path: &Path) {
    if let Some(dir) = path.parent().filter(|p| !p.as_os_str().is_empty())
        && let Ok(d) = File::open(dir)
    {
        let _ = d.sync_all();
    }
}

/// Writes a whole table from rows already built into batches.
pub fn write_table(
    path: &Path,
    provenance: &Provenance,
    batches: &[RecordBatch],
) -> Result<WrittenTable> {
    let mut writer = TableWriter::create(path, provenance.table)?;
    for b in batches {
        writer.write(b)?;
    }
    writer.finish(provenance)
}

/// A table file opened for reading, after its schema was validated.
pub struct TableReader {
    pub path: PathBuf,
    pub table: Table,
    /// `None` for files written by other tools without larc metadata.
    pub provenance: Option<Provenance>,
    pub rows: u64,
    reader: ParquetRecordBatchReader,
    /// The parquet reader panicked: it is not used again.
    failed: bool,
}

/// Runs parquet's reader, turning a panic into an error. The parquet crate asserts on some
/// malformed files instead of returning an error (a data page that needs a dictionary the
/// column chunk does not have, found by the `parquet_tables` fuzz target); a file someone
/// else wrote must not abort larc. The reader that panicked is never used again.
fn guarded<T>(
    read: impl FnOnce() -> std::result::Result<T, parquet::errors::ParquetError>,
) -> std::result::Result<T, parquet::errors::ParquetError> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(read)) {
        Ok(r) => r,
        Err(panic) => {
            let message = panic
                .downcast_ref::<&str>()
                .map(|s| (*s).to_owned())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "no message".to_owned());
            Err(parquet::errors::ParquetError::General(format!(
                "the parquet reader failed on this file ({message}); it is malformed"
            )))
        }
    }
}

impl TableReader {
    /// Opens `path` as a `table`, validating its schema and metadata.
    pub fn open(path: &Path, table: Table) -> Result<TableReader> {
        Self::open_with_batch_size(path, table, 8192)
    }

    /// Like [`TableReader::open`], with the number of rows per batch.
    pub fn open_with_batch_size(
        path: &Path,
        table: Table,
        batch_size: usize,
    ) -> Result<TableReader> {
        Self::open_range(path, table, batch_size, None)
    }

    /// The rows `rows` of a table (clipped to the table), in batches of `batch_size` from the
    /// range's first row: batches of a range that starts at a multiple of `batch_size` are the
    /// batches a reader of the whole table reads there.
    pub fn open_rows(
        path: &Path,
        table: Table,
        batch_size: usize,
        rows: std::ops::Range<u64>,
    ) -> Result<TableReader> {
        Self::open_range(path, table, batch_size, Some(rows))
    }

    fn open_range(
        path: &Path,
        table: Table,
        batch_size: usize,
        range: Option<std::ops::Range<u64>>,
    ) -> Result<TableReader> {
        let origin = path.display().to_string();
        let file = File::open(path).map_err(io_err(path))?;
        let file_len = file.metadata().map_err(io_err(path))?.len();
        let builder =
            guarded(|| ParquetRecordBatchReaderBuilder::try_new(file)).map_err(pq_err(path))?;
        check_chunks(builder.metadata(), file_len).map_err(pq_err(path))?;
        let schema = builder.schema().clone();
        larc_schemas::validate(table, &schema, &origin)?;
        guarded(|| check_dictionaries(path)).map_err(pq_err(path))?;
        let provenance = Provenance::from_metadata(schema.metadata(), &origin)?;
        let mut rows = checked_rows(builder.metadata()).map_err(pq_err(path))?;
        // Counts in the metadata (frames per traversal, the location catalogue) are input like
        // the rows: checked against the rows before any stage sizes anything by them.
        if let Some(p) = &provenance {
            p.check_declared(rows, &origin)?;
        }
        let mut builder = builder.with_batch_size(batch_size.max(1));
        if let Some(r) = range {
            let start = r.start.min(rows);
            let end = r.end.clamp(start, rows);
            builder = builder
                .with_offset(start as usize)
                .with_limit((end - start) as usize);
            rows = end - start;
        }
        let reader = guarded(|| builder.build()).map_err(pq_err(path))?;
        Ok(TableReader {
            path: path.to_path_buf(),
            table,
            provenance,
            rows,
            reader,
            failed: false,
        })
    }

    /// The provenance, or an empty one for files without larc metadata.
    pub fn provenance_or_default(&self) -> Provenance {
        self.provenance
            .clone()
            .unwrap_or_else(|| Provenance::new(self.table, "external", serde_json::Value::Null))
    }

    /// How errors name this file.
    pub fn origin(&self) -> String {
        self.path.display().to_string()
    }

    /// Reads every remaining batch and converts it with a table's `from_batch`.
    pub fn read_rows<T>(
        &mut self,
        from_batch: impl Fn(&RecordBatch, &str) -> larc_schemas::Result<Vec<T>>,
    ) -> Result<Vec<T>> {
        let origin = self.origin();
        let mut out = Vec::new();
        for batch in self.by_ref() {
            out.extend(from_batch(&batch?, &origin)?);
        }
        Ok(out)
    }
}

impl Iterator for TableReader {
    type Item = Result<RecordBatch>;
    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let path = self.path.clone();
        let reader = &mut self.reader;
        match guarded(|| reader.next().transpose().map_err(Into::into)) {
            Ok(batch) => batch.map(Ok),
            Err(e) => {
                self.failed = true;
                Some(Err(pq_err(&path)(e)))
            }
        }
    }
}

/// The file's rows: the footer's count, which must be the sum of its row groups' counts (the
/// declared counts of the metadata are checked against it).
fn checked_rows(
    meta: &parquet::file::metadata::ParquetMetaData,
) -> std::result::Result<u64, parquet::errors::ParquetError> {
    let declared = meta.file_metadata().num_rows();
    let groups: i64 = meta.row_groups().iter().map(|g| g.num_rows().max(0)).sum();
    if declared < 0 || declared != groups {
        return Err(parquet::errors::ParquetError::General(format!(
            "the footer declares {declared} rows but its row groups hold {groups}"
        )));
    }
    Ok(declared as u64)
}

/// Checks that every column chunk the footer describes lies inside the file: the parquet reader
/// panics on negative offsets or sizes (found by the `parquet_tables` fuzz target) and would
/// seek past the end on others.
fn check_chunks(
    meta: &parquet::file::metadata::ParquetMetaData,
    file_len: u64,
) -> std::result::Result<(), parquet::errors::ParquetError> {
    for (g, group) in meta.row_groups().iter().enumerate() {
        for (c, column) in group.columns().iter().enumerate() {
            let start = column
                .dictionary_page_offset()
                .unwrap_or_else(|| column.data_page_offset());
            let len = column.compressed_size();
            let inside = u64::try_from(start)
                .ok()
                .zip(u64::try_from(len).ok())
                .and_then(|(s, l)| s.checked_add(l))
                .is_some_and(|end| end <= file_len);
            if !inside {
                return Err(parquet::errors::ParquetError::General(format!(
                    "row group {g}, column {c}: the footer puts the column chunk at byte {start}, {len} bytes long, outside the file's {file_len} bytes"
                )));
            }
        }
    }
    Ok(())
}

/// Checks that every dictionary page holds the values it declares. The parquet reader sizes a
/// column's dictionary by the page header's `num_values` and fills it before decoding, so a
/// 4 KB file declaring a billion 8-byte values made it allocate and zero 9.6 GB (found by the
/// `parquet_tables` fuzz target). Only page headers and dictionary pages are read: data pages
/// are skipped by their declared sizes, which `check_chunks` has kept inside the file.
fn check_dictionaries(path: &Path) -> std::result::Result<(), parquet::errors::ParquetError> {
    use parquet::basic::Type as Physical;
    use parquet::column::page::Page;
    use parquet::file::reader::{FileReader, SerializedFileReader};

    let file = File::open(path)?;
    let reader = SerializedFileReader::new(file)?;
    for g in 0..reader.num_row_groups() {
        let group = reader.get_row_group(g)?;
        for c in 0..group.num_columns() {
            let column = group.metadata().column(c);
            // The smallest encoding of one value, in bits: a byte array's is its length prefix.
            let bits: u64 = match column.column_type() {
                Physical::BOOLEAN => 1,
                Physical::INT32 | Physical::FLOAT | Physical::BYTE_ARRAY => 32,
                Physical::INT64 | Physical::DOUBLE => 64,
                Physical::INT96 => 96,
                Physical::FIXED_LEN_BYTE_ARRAY => {
                    8 * u64::try_from(column.column_descr().type_length())
                        .unwrap_or(0)
                        .max(1)
                }
            };
            let mut pages = group.get_column_page_reader(c)?;
            while let Some(page) = pages.peek_next_page()? {
                if !page.is_dict {
                    pages.skip_next_page()?;
                    continue;
                }
                if let Some(Page::DictionaryPage {
                    buf, num_values, ..
                }) = pages.get_next_page()?
                {
                    let room = 8 * buf.len() as u64;
                    if u64::from(num_values) * bits > room {
                        return Err(parquet::errors::ParquetError::General(format!(
                            "row group {g}, column {c} ({}): the dictionary page declares {num_values} values but holds {} bytes",
                            column.column_path(),
                            buf.len()
                        )));
                    }
                }
            }
        }
    }
    Ok(())
}

/// Reads a whole table into rows, with its provenance.
pub fn read_rows<T>(
    path: &Path,
    table: Table,
    from_batch: impl Fn(&RecordBatch, &str) -> larc_schemas::Result<Vec<T>>,
) -> Result<(Provenance, Vec<T>)> {
    let mut reader = TableReader::open(path, table)?;
    let rows = reader.read_rows(from_batch)?;
    Ok((reader.provenance_or_default(), rows))
}

/// Only the provenance and row count of a table file, without reading its rows.
pub fn peek(path: &Path) -> Result<(Option<Provenance>, u64, SchemaRef)> {
    let origin = path.display().to_string();
    let file = File::open(path).map_err(io_err(path))?;
    let builder =
        guarded(|| ParquetRecordBatchReaderBuilder::try_new(file)).map_err(pq_err(path))?;
    let schema = builder.schema().clone();
    let provenance = Provenance::from_metadata(schema.metadata(), &origin)?;
    let rows = builder.metadata().file_metadata().num_rows().max(0) as u64;
    Ok((provenance, rows, schema))
}

/// A shard of a table: some of its record batches, computed by one task of a distributed run,
/// waiting to be merged into the table.
///
/// A shard file is an Arrow IPC stream (schema with `larc.table` and `larc.schema_version`
/// metadata, then the batches). IPC keeps record batch boundaries exactly, so a merge that
/// writes the shards' batches in order through [`TableWriter`] writes the bytes the local stage
/// writes batch by batch. Written to a hidden temporary file and renamed into place, like every
/// output: a task that runs twice, or two copies of it at once, leave one whole shard.
pub struct ShardWriter {
    table: Table,
    path: PathBuf,
    temp: tempfile::TempPath,
    writer: arrow_ipc::writer::StreamWriter<io::BufWriter<File>>,
    rows: u64,
}

impl ShardWriter {
    /// Starts the shard file `path` of `table`.
    pub fn create(path: &Path, table: Table) -> Result<ShardWriter> {
        let dir = path
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
            .to_path_buf();
        std::fs::create_dir_all(&dir).map_err(io_err(path))?;
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "shard".to_owned());
        let temp = temporary_output(&dir, &name).map_err(io_err(path))?;
        let file = temp.as_file().try_clone().map_err(io_err(path))?;
        let temp = temp.into_temp_path();
        let schema = shard_schema(table);
        let writer = arrow_ipc::writer::StreamWriter::try_new(io::BufWriter::new(file), &schema)
            .map_err(|e| TableError::Shard {
                path: path.to_path_buf(),
                problem: e.to_string(),
            })?;
        Ok(ShardWriter {
            table,
            path: path.to_path_buf(),
            temp,
            writer,
            rows: 0,
        })
    }

    /// Appends one batch (of the table's schema).
    pub fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        let bad = |problem: String| TableError::Shard {
            path: self.path.clone(),
            problem,
        };
        let batch = batch
            .clone()
            .with_schema(shard_schema(self.table))
            .map_err(|e| bad(format!("a batch that is not a `{}` batch: {e}", self.table)))?;
        self.writer.write(&batch).map_err(|e| bad(e.to_string()))?;
        self.rows += batch.num_rows() as u64;
        Ok(())
    }

    /// Finishes the stream and renames the shard into place; the rows written.
    pub fn finish(mut self) -> Result<u64> {
        let bad = |path: &Path, problem: String| TableError::Shard {
            path: path.to_path_buf(),
            problem,
        };
        self.writer
            .finish()
            .map_err(|e| bad(&self.path, e.to_string()))?;
        let file = self
            .writer
            .into_inner()
            .map_err(|e| bad(&self.path, e.to_string()))?
            .into_inner()
            .map_err(|e| bad(&self.path, e.error().to_string()))?;
        file.sync_all().map_err(io_err(&self.path))?;
        self.temp
            .persist(&self.path)
            .map_err(|e| bad(&self.path, format!("cannot rename into place: {}", e.error)))?;
        Ok(self.rows)
    }
}

/// The metadata keys that say what a shard holds (the same keys as a table file's).
const SHARD_TABLE_KEY: &str = "larc.table";
const SHARD_VERSION_KEY: &str = "larc.schema_version";

fn shard_schema(table: Table) -> SchemaRef {
    let base = table.schema();
    let metadata = std::collections::HashMap::from([
        (SHARD_TABLE_KEY.to_owned(), table.name().to_owned()),
        (SHARD_VERSION_KEY.to_owned(), table.version().to_string()),
    ]);
    std::sync::Arc::new(arrow_schema::Schema::new_with_metadata(
        base.fields().clone(),
        metadata,
    ))
}

/// Reads a shard file's batches in order, checking that it holds `table` at this larc's schema
/// version.
pub struct ShardReader {
    path: PathBuf,
    table: Table,
    reader: arrow_ipc::reader::StreamReader<io::BufReader<File>>,
}

impl ShardReader {
    pub fn open(path: &Path, table: Table) -> Result<ShardReader> {
        let bad = |problem: String| TableError::Shard {
            path: path.to_path_buf(),
            problem,
        };
        let file = File::open(path).map_err(io_err(path))?;
        let reader = arrow_ipc::reader::StreamReader::try_new(io::BufReader::new(file), None)
            .map_err(|e| bad(format!("not an Arrow IPC stream: {e}")))?;
        let schema = reader.schema();
        let md = schema.metadata();
        let found = (
            md.get(SHARD_TABLE_KEY).cloned(),
            md.get(SHARD_VERSION_KEY).cloned(),
        );
        if found
            != (
                Some(table.name().to_owned()),
                Some(table.version().to_string()),
            )
        {
            return Err(bad(format!(
                "a shard of `{}` version {} was expected, found {:?} version {:?}",
                table.name(),
                table.version(),
                found.0,
                found.1
            )));
        }
        larc_schemas::validate(table, &schema, &path.display().to_string())?;
        Ok(ShardReader {
            path: path.to_path_buf(),
            table,
            reader,
        })
    }
}

impl Iterator for ShardReader {
    type Item = Result<RecordBatch>;
    fn next(&mut self) -> Option<Self::Item> {
        let path = self.path.clone();
        let table = self.table;
        self.reader.next().map(|b| {
            // As the table's own schema (without the shard's metadata), for its writer.
            b.and_then(|b| RecordBatch::try_new(table.schema(), b.columns().to_vec()))
                .map_err(|e| TableError::Shard {
                    path,
                    problem: format!("a damaged batch: {e}"),
                })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use larc_schemas::keypoints::{self, KeypointRow};

    #[test]
    fn a_panic_inside_the_parquet_reader_becomes_an_error() {
        let err = guarded::<()>(|| panic!("Decoder for dict should have been set"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("the parquet reader failed on this file")
                && err.contains("Decoder for dict should have been set"),
            "{err}"
        );
        assert_eq!(guarded(|| Ok(7)).unwrap(), 7);
    }

    fn rows(n: u32) -> Vec<KeypointRow> {
        (0..n)
            .map(|i| KeypointRow {
                traversal: "t".into(),
                frame_index: i / 20,
                keypoint: i % 20,
                x: i as f32,
                y: 2.0,
                sigma: 1.6,
                octave: 0,
                layer: 1,
                response: 0.1,
                orientation: 0.0,
            })
            .collect()
    }

    #[test]
    fn written_tables_read_back_with_provenance_and_no_temp_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("k.parquet");
        let prov = Provenance::new(
            Table::Keypoints,
            "keypoints",
            serde_json::json!({"keypoints": 20}),
        )
        .with_traversals([("t".to_owned(), 5)].into());
        let data = rows(100);
        let written = write_table(&path, &prov, &[keypoints::to_batch(&data).unwrap()]).unwrap();
        assert_eq!(written.rows, 100);
        assert_eq!(written.hash, hash_file(&path).unwrap());
        let (back_prov, back) = read_rows(&path, Table::Keypoints, keypoints::from_batch).unwrap();
        assert_eq!(back, data);
        assert_eq!(back_prov, prov);
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
    }

    #[test]
    fn same_rows_fed_differently_give_identical_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let prov = Provenance::new(Table::Keypoints, "keypoints", serde_json::Value::Null);
        let data = rows(300);
        let a = write_table(
            &dir.path().join("a.parquet"),
            &prov,
            &[keypoints::to_batch(&data).unwrap()],
        )
        .unwrap();
        let chunks: Vec<_> = data
            .chunks(7)
            .map(|c| keypoints::to_batch(c).unwrap())
            .collect();
        let b = write_table(&dir.path().join("b.parquet"), &prov, &chunks).unwrap();
        assert_eq!(a.hash, b.hash);
    }

    #[test]
    fn a_table_of_another_kind_is_rejected_naming_file_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("k.parquet");
        let prov = Provenance::new(Table::Keypoints, "keypoints", serde_json::Value::Null);
        write_table(&path, &prov, &[keypoints::to_batch(&rows(3)).unwrap()]).unwrap();
        let err = TableReader::open(&path, Table::Frames)
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("k.parquet")
                && err.contains("`frames` table")
                && err.contains("`keypoints`"),
            "{err}"
        );
    }

    #[test]
    fn a_failed_write_names_the_file_and_the_io_error_not_an_unreadable_file() {
        // What parquet hands back when the sink fails (found by the full-disk test).
        let full =
            parquet::errors::ParquetError::External(Box::new(io::Error::from_raw_os_error(28)));
        let err = write_err(Path::new("run/frames/a.parquet"))(full).to_string();
        assert!(
            err.starts_with("run/frames/a.parquet: ") && err.contains("No space left on device"),
            "{err}"
        );
        assert!(!err.contains("readable"), "{err}");
        let other =
            write_err(Path::new("k.parquet"))(parquet::errors::ParquetError::General("x".into()))
                .to_string();
        assert!(
            other.contains("k.parquet: cannot write the table"),
            "{other}"
        );
    }

    #[test]
    fn an_abandoned_writer_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("k.parquet");
        let prov = Provenance::new(Table::Keypoints, "keypoints", serde_json::Value::Null);
        let mut w = TableWriter::create(&path, prov.table).unwrap();
        w.write(&keypoints::to_batch(&rows(3)).unwrap()).unwrap();
        drop(w);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
