//! The batch sizes that decide a table's bytes, and the re-batching that keeps them: every
//! writer of a table (a local stage, a merge of distributed shards, a Zenoh node that persists)
//! reads and writes it in these pieces, so that its Parquet file does not depend on who wrote it.

/// Rows per record batch written by the streaming stages. A multiple of parquet's 1024-row
/// write batches, so that a table written in pieces of this size has the bytes of the same rows
/// written at once (pages are cut on those 1024-row boundaries either way).
pub const WRITE_BATCH: usize = 1 << 16;

/// Rows per record batch read by the streaming stages.
pub const READ_BATCH: usize = 8192;

/// Collects rows and writes them as batches of exactly [`WRITE_BATCH`] rows (the last one
/// shorter), however they arrive.
pub struct Rebatch<T> {
    rows: Vec<T>,
}

impl<T> Default for Rebatch<T> {
    fn default() -> Self {
        Rebatch::new()
    }
}

impl<T> Rebatch<T> {
    pub fn new() -> Self {
        Rebatch { rows: Vec::new() }
    }

    /// Takes `rows`, writing every batch of [`WRITE_BATCH`] rows that is full; `write`'s error
    /// is the caller's own.
    pub fn push<E>(
        &mut self,
        rows: Vec<T>,
        write: &mut impl FnMut(&[T]) -> Result<(), E>,
    ) -> Result<(), E> {
        if self.rows.is_empty() && rows.len() < WRITE_BATCH {
            self.rows = rows;
        } else {
            self.rows.extend(rows);
        }
        if self.rows.len() >= WRITE_BATCH {
            let full = self.rows.len() / WRITE_BATCH * WRITE_BATCH;
            for chunk in self.rows[..full].chunks(WRITE_BATCH) {
                write(chunk)?;
            }
            self.rows.drain(..full);
        }
        Ok(())
    }

    /// Writes the rows left (the last, shorter batch).
    pub fn finish<E>(self, write: &mut impl FnMut(&[T]) -> Result<(), E>) -> Result<(), E> {
        if !self.rows.is_empty() {
            write(&self.rows)?;
        }
        Ok(())
    }
}

/// Frames decoded together: the front end reads frames tables in batches of this many rows and
/// writes one keypoints and one descriptors batch per frames batch, so a table's bytes depend
/// on it (every writer of these tables uses it).
pub const FRAME_BATCH: usize = 32;

/// Descriptors the words stage reads (and assigns) at once: one words batch per descriptors
/// batch of this many rows.
pub const DESCRIPTOR_BATCH: usize = 8192;
