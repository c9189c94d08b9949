//! The run folder's one error type: why a run folder cannot be opened, locked, read or written,
//! and why one of its files is not what its manifest records.
//!
//! Every message names the folder or file it is about and, where there is a way out, says it
//! (wait for the other larc, move a damaged manifest aside, run the pipeline again). A wrapped
//! I/O error is the variant's source, so that printing the chain (`{:#}` once a caller holds it
//! as an `anyhow::Error`) reads `RUN/manifest.json: cannot read: <the I/O error>`.
//!
//! The checks of a file against the manifest ([`Error::Missing`], [`Error::Unreadable`],
//! [`Error::NotAFile`], [`Error::Changed`]) are one sentence each, with what was found in the
//! message itself rather than as a source: callers add how to recover after it
//! ([`Error::Untrusted`]), and the report quotes it as it is.

use std::path::PathBuf;

/// `Result` with the run folder [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can be wrong with a run folder, its lock, its manifest or one of its files.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    // Opening and locking.
    /// The run folder cannot be created.
    #[error("{}: cannot create the run folder", path.display())]
    CreateFolder {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The lock file cannot be created or opened.
    #[error("{}: cannot create the lock file", path.display())]
    CreateLock {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Another larc holds the folder's lock.
    #[error(
        "{}: another larc is writing this run folder (it holds {}); wait for it to finish or use another --out",
        root.display(),
        lock.display()
    )]
    Locked { root: PathBuf, lock: PathBuf },
    /// Locking failed for another reason than another holder.
    #[error("{}: cannot lock", path.display())]
    Lock {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The locked lock file's own metadata cannot be read (to check that it is still the file
    /// the path names).
    #[error("{}: cannot read the lock file's metadata", path.display())]
    LockMetadata {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The lock file was replaced every time it was taken.
    #[error(
        "{}: the lock file keeps being replaced; is another larc starting and stopping on this run folder?",
        path.display()
    )]
    LockReplaced { path: PathBuf },
    /// A folder of the run that cannot be listed (looking for stale temporary files).
    #[error("{}: cannot list", path.display())]
    List {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A temporary file a killed run left that cannot be removed.
    #[error("{}: cannot remove a stale temporary file", path.display())]
    RemoveTemporary {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    // The manifest.
    /// The folder has no readable manifest: not a run folder.
    #[error("{}: not a run folder (no {})", root.display(), super::MANIFEST)]
    NoManifest {
        root: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The manifest exists but cannot be read.
    #[error("{}: cannot read", path.display())]
    ReadManifest {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The manifest is not larc's JSON: edited or damaged. The JSON error is part of the
    /// message (it says where in the file), followed by how to recover.
    #[error(
        "{}: not a larc manifest ({problem}); it was edited or damaged, so the folder's artifacts cannot be checked against it. To recover, move it aside (`mv {} {}.damaged`) and run `larc run PIPELINE --out {}` again: every artifact is then made anew (or give --out a new folder)",
        path.display(),
        path.display(),
        path.display(),
        root.display()
    )]
    NotManifest {
        path: PathBuf,
        /// The run folder (where `--out` should point).
        root: PathBuf,
        problem: serde_json::Error,
    },
    /// The manifest does not serialise to JSON (a larc bug).
    #[error(transparent)]
    Json(#[from] serde_json::Error),

    // Removing the artifacts of the folder's previous pipeline.
    /// An artifact's file that cannot be removed.
    #[error(
        "{}: cannot remove {artifact}, an artifact of the folder's previous pipeline",
        path.display()
    )]
    RemoveArtifact {
        path: PathBuf,
        artifact: String,
        #[source]
        source: std::io::Error,
    },
    /// The folder's `report/`, made from tables that are gone, cannot be removed.
    #[error("{}: cannot remove the old report", path.display())]
    RemoveReport {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    // A file against the manifest's record of it.
    /// A manifest record that names a path outside the run folder.
    #[error(
        "{}: artifact `{artifact}` names {rel}, which is not a file inside the run folder",
        manifest.display()
    )]
    OutsideFolder {
        manifest: PathBuf,
        artifact: String,
        rel: String,
    },
    /// A recorded file that is not there.
    #[error(
        "{}: missing; the manifest records it as (part of) artifact `{artifact}`, with content {expected}",
        path.display()
    )]
    Missing {
        path: PathBuf,
        artifact: String,
        /// The recorded content identity.
        expected: String,
    },
    /// A recorded file whose metadata or content cannot be read (the error is in the message).
    #[error("{}: cannot read ({problem})", path.display())]
    Unreadable { path: PathBuf, problem: ReadProblem },
    /// A recorded file that is a folder, a FIFO, ….
    #[error(
        "{}: {kind}, where the manifest records a file of artifact `{artifact}`",
        path.display()
    )]
    NotAFile {
        path: PathBuf,
        /// What it is (`a folder`, `a FIFO`, …).
        kind: &'static str,
        artifact: String,
    },
    /// A recorded file whose content changed.
    #[error(
        "{}: its content is {found}, but the manifest records {expected} for artifact `{artifact}`: the file changed after larc wrote it",
        path.display()
    )]
    Changed {
        path: PathBuf,
        found: String,
        expected: String,
        artifact: String,
    },
    /// A file a command is about to use that no manifest record covers.
    #[error(
        "{}: not an artifact of the run (its manifest {} records no such file), so it cannot be checked; {hint}",
        path.display(),
        manifest.display()
    )]
    NotRecorded {
        path: PathBuf,
        manifest: PathBuf,
        /// How to remake the run ([`super::remake_hint`]).
        hint: String,
    },
    /// A file a command is about to use that is not what the manifest records; `problem` is
    /// one of the checks above (its message is part of this one), followed by how to remake
    /// the run.
    #[error("{problem}; {hint}")]
    Untrusted {
        problem: Box<Error>,
        /// How to remake the run ([`super::remake_hint`]).
        hint: String,
    },

    // Atomic writes.
    /// The temporary file of an atomic write cannot be created.
    #[error("{}: cannot create a temporary file", dir.display())]
    CreateTemporary {
        dir: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Writing the temporary file of `path` failed.
    #[error("{}: cannot write", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Syncing the temporary file of `path` failed.
    #[error("{}: cannot sync", path.display())]
    Sync {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The temporary file cannot be renamed to `path`.
    #[error("{}: cannot rename into place", path.display())]
    Rename {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// Why a recorded file could not be read: its metadata, or its content while hashing it.
#[derive(Debug, thiserror::Error)]
pub enum ReadProblem {
    #[error(transparent)]
    Metadata(std::io::Error),
    /// Boxed: the table error is large, and this is rare.
    #[error(transparent)]
    Content(Box<crate::tables::TableError>),
}
