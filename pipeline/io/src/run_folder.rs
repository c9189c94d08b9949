//! Run folders: one Parquet file per table and traversal, a manifest that says how each was
//! made, and a lock so that two runs cannot write the same folder.
//!
//! Layout:
//!
//! ```text
//! RUN/
//!   pipeline.toml          the resolved pipeline file (every parameter, defaults filled in)
//!   manifest.json          per artifact: stage, table, parameters, input identities, key, hash,
//!                          rows, schema version, wall time, larc version
//!   frames/<traversal>.parquet, keypoints/…, descriptors/…, words/…, scores/…, posteriors/…
//!   vocabulary.parquet, location_index.parquet, metrics.parquet, metrics.json
//!   report/                written by `larc report`
//!   .lock                  held while a run writes the folder
//! ```
//!
//! An artifact's *key* is the hash of its stage, its parameters, the identities of its inputs
//! and the larc version. A rerun skips an artifact whose key is unchanged and whose file still
//! has the recorded content hash, so changing one parameter recomputes only that stage and what
//! depends on it. Every artifact is written atomically and the manifest is rewritten atomically
//! after each one, so a run that is killed leaves only complete artifacts, and the next run
//! resumes from them.
//!
//! A run folder belongs to one pipeline: a run removes every artifact its pipeline does not
//! make ([`RunFolder::retain_only`]) — its manifest record, its files and the folder's report —
//! so that a second pipeline run into the same folder never shows the first one's tables as
//! its own.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

mod error;
pub use error::{Error, ReadProblem, Result};

/// The manifest file's name.
pub const MANIFEST: &str = "manifest.json";
/// The lock file's name.
pub const LOCK: &str = ".lock";

/// How one artifact was made.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArtifactRecord {
    /// The graph node that made it (`decode`, `keypoints`, …).
    pub stage: String,
    /// The table it holds.
    pub table: String,
    pub schema_version: u32,
    /// Path relative to the run folder.
    pub path: String,
    pub params: serde_json::Value,
    /// Identities of the inputs (files or upstream artifacts).
    pub inputs: Vec<String>,
    /// Hash of stage, parameters, inputs and larc version: unchanged key, unchanged artifact.
    pub key: String,
    /// Content identity of the file.
    pub hash: String,
    pub rows: u64,
    pub bytes: u64,
    pub wall_s: f64,
    pub larc_version: String,
    /// Files the stage writes besides its table (path relative to the run folder, content
    /// identity), reused and copied with it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub extra_files: Vec<(String, String)>,
    /// The model a filter stage learned (Baum–Welch; `larc.learned` of its table without the EM
    /// history), so that the manifest says which model made the posteriors.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learned: Option<serde_json::Value>,
}

/// The manifest: artifacts by name (`frames/day_left`, `vocabulary`, …).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub larc_version: String,
    pub artifacts: BTreeMap<String, ArtifactRecord>,
}

/// Whether a manifest path names a file inside the run folder: relative, without `..`.
fn inside_folder(rel: &str) -> bool {
    let p = Path::new(rel);
    !rel.is_empty()
        && p.components()
            .all(|c| matches!(c, std::path::Component::Normal(_)))
}

/// The key of an artifact.
pub fn artifact_key(stage: &str, params: &serde_json::Value, inputs: &[String]) -> String {
    let mut h = blake3::Hasher::new();
    h.update(b"larc-artifact\0");
    h.update(larc_schemas::LARC_VERSION.as_bytes());
    h.update(b"\0");
    h.update(stage.as_bytes());
    h.update(b"\0");
    h.update(params.to_string().as_bytes());
    for i in inputs {
        h.update(b"\0");
        h.update(i.as_bytes());
    }
    crate::tables::identity(h.finalize())
}

/// An open run folder, locked for writing.
pub struct RunFolder {
    pub root: PathBuf,
    pub manifest: Manifest,
    lock: File,
}

/// Takes the folder's lock file. The file is removed when the run ends (a finished or failed
/// run leaves no lock behind), so a lock taken on a file that was removed meanwhile is not a
/// lock: after locking, the path must still name the locked file, or locking starts again.
fn lock_folder(root: &Path, lock_path: &Path) -> Result<File> {
    for _ in 0..100 {
        let lock = File::options()
            .create(true)
            .truncate(false)
            .write(true)
            .open(lock_path)
            .map_err(|source| Error::CreateLock {
                path: lock_path.to_path_buf(),
                source,
            })?;
        match lock.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                return Err(Error::Locked {
                    root: root.to_path_buf(),
                    lock: lock_path.to_path_buf(),
                });
            }
            Err(std::fs::TryLockError::Error(source)) => {
                return Err(Error::Lock {
                    path: lock_path.to_path_buf(),
                    source,
                });
            }
        }
        let held = lock.metadata().map_err(|source| Error::LockMetadata {
            path: lock_path.to_path_buf(),
            source,
        })?;
        if std::fs::metadata(lock_path).is_ok_and(|m| crate::tables::same_file(&m, &held)) {
            crate::interrupt::remove_on_interrupt(lock_path);
            return Ok(lock);
        }
    }
    Err(Error::LockReplaced {
        path: lock_path.to_path_buf(),
    })
}

impl Drop for RunFolder {
    fn drop(&mut self) {
        // Removed while still held, so that nobody takes a lock on a file about to vanish
        // without noticing (see `lock_folder`).
        let path = self.root.join(LOCK);
        if std::fs::metadata(&path)
            .ok()
            .zip(self.lock.metadata().ok())
            .is_some_and(|(a, b)| crate::tables::same_file(&a, &b))
        {
            let _ = std::fs::remove_file(&path);
        }
        crate::interrupt::forget(&path);
    }
}

impl RunFolder {
    /// Opens (creating if needed) and locks a run folder. Fails with a clear message if another
    /// larc holds it. Removes temporary files left by a run that was killed.
    pub fn open(root: &Path) -> Result<RunFolder> {
        std::fs::create_dir_all(root).map_err(|source| Error::CreateFolder {
            path: root.to_path_buf(),
            source,
        })?;
        let lock_path = root.join(LOCK);
        let lock = lock_folder(root, &lock_path)?;
        remove_temporaries(root)?;
        let manifest_path = root.join(MANIFEST);
        let manifest = if manifest_path.is_file() {
            let text =
                std::fs::read_to_string(&manifest_path).map_err(|source| Error::ReadManifest {
                    path: manifest_path.clone(),
                    source,
                })?;
            parse_manifest(&text, &manifest_path)?
        } else {
            Manifest {
                larc_version: larc_schemas::LARC_VERSION.to_owned(),
                artifacts: BTreeMap::new(),
            }
        };
        Ok(RunFolder {
            root: root.to_path_buf(),
            manifest,
            lock,
        })
    }

    /// Reads a run folder's manifest without locking it (for `compare`, `report`, `inspect`).
    pub fn read_manifest(root: &Path) -> Result<Manifest> {
        let path = root.join(MANIFEST);
        let text = std::fs::read_to_string(&path).map_err(|source| Error::NoManifest {
            root: root.to_path_buf(),
            source,
        })?;
        parse_manifest(&text, &path)
    }

    /// The absolute path of an artifact file.
    pub fn path(&self, rel: &str) -> PathBuf {
        self.root.join(rel)
    }

    /// The record of an artifact whose key matches and whose file is intact.
    pub fn current(&self, name: &str, key: &str) -> Option<&ArtifactRecord> {
        let rec = self.manifest.artifacts.get(name)?;
        (rec.key == key
            && file_matches(&self.root.join(&rec.path), rec)
            && extras_match(&self.root, rec))
        .then_some(rec)
    }

    /// Records a finished artifact and rewrites the manifest atomically.
    pub fn record(&mut self, name: &str, rec: ArtifactRecord) -> Result<()> {
        self.manifest.artifacts.insert(name.to_owned(), rec);
        self.save()
    }

    /// Removes every artifact whose name is not in `keep` (the artifacts of the pipeline now
    /// being run): its manifest record, its table and its extra files, and, when anything was
    /// removed, the folder's `report/` (written by `larc report` from tables that are gone).
    /// Returns the names removed, sorted. Only paths inside the run folder are removed: a
    /// record naming anything else (`..`, an absolute path) is dropped from the manifest and
    /// its file left alone.
    pub fn retain_only(&mut self, keep: &BTreeSet<String>) -> Result<Vec<String>> {
        let gone: Vec<String> = self
            .manifest
            .artifacts
            .keys()
            .filter(|name| !keep.contains(*name))
            .cloned()
            .collect();
        if gone.is_empty() {
            return Ok(gone);
        }
        for name in &gone {
            let Some(rec) = self.manifest.artifacts.remove(name) else {
                continue;
            };
            let files = std::iter::once(rec.path.as_str())
                .chain(rec.extra_files.iter().map(|(p, _)| p.as_str()));
            for rel in files.filter(|r| inside_folder(r)) {
                let path = self.root.join(rel);
                match std::fs::remove_file(&path) {
                    Ok(()) => {}
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                    Err(source) => {
                        return Err(Error::RemoveArtifact {
                            path,
                            artifact: name.clone(),
                            source,
                        });
                    }
                }
                // Its folder (`kidnap/`, `scores/`) goes too when nothing else is left in it.
                if let Some(dir) = path.parent().filter(|d| *d != self.root) {
                    let _ = std::fs::remove_dir(dir);
                }
            }
        }
        self.save()?;
        let report = self.root.join("report");
        if report.join("index.html").is_file() {
            std::fs::remove_dir_all(&report).map_err(|source| Error::RemoveReport {
                path: report.clone(),
                source,
            })?;
        }
        Ok(gone)
    }

    /// Removes an artifact from the manifest (its inputs changed and it was not remade).
    pub fn forget(&mut self, name: &str) -> Result<()> {
        if self.manifest.artifacts.remove(name).is_some() {
            self.save()?;
        }
        Ok(())
    }

    fn save(&self) -> Result<()> {
        let text = serde_json::to_string_pretty(&self.manifest)?;
        write_atomic(&self.root.join(MANIFEST), text.as_bytes())
    }
}

/// A manifest's text, or an error that says what is wrong with it and how to recover: the
/// manifest is larc's only record of how the folder's artifacts were made, so a damaged one
/// cannot be trusted for any of them.
fn parse_manifest(text: &str, path: &Path) -> Result<Manifest> {
    serde_json::from_str(text).map_err(|problem| {
        let root = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        Error::NotManifest {
            path: path.to_path_buf(),
            root: root.to_path_buf(),
            problem,
        }
    })
}

/// Whether a file still is what the manifest recorded (size, then content hash).
pub fn file_matches(path: &Path, rec: &ArtifactRecord) -> bool {
    match std::fs::metadata(path) {
        Ok(m) if m.len() == rec.bytes => crate::tables::hash_file(path)
            .map(|h| h == rec.hash)
            .unwrap_or(false),
        _ => false,
    }
}

/// Why file `rel` of run folder `root` is not what the manifest records for artifact `name`
/// (`expected` is its recorded content identity), or `None` when it is.
fn mismatch(root: &Path, name: &str, rel: &str, expected: &str) -> Option<Error> {
    let path = root.join(rel);
    let found = match std::fs::metadata(&path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Some(Error::Missing {
                path,
                artifact: name.to_owned(),
                expected: expected.to_owned(),
            });
        }
        Err(e) => {
            return Some(Error::Unreadable {
                path,
                problem: ReadProblem::Metadata(e),
            });
        }
        Ok(m) if !m.is_file() => {
            return Some(Error::NotAFile {
                path,
                kind: crate::tables::file_kind(&m),
                artifact: name.to_owned(),
            });
        }
        Ok(_) => crate::tables::hash_file(&path),
    };
    match found {
        Ok(h) if h == expected => None,
        Ok(found) => Some(Error::Changed {
            path,
            found,
            expected: expected.to_owned(),
            artifact: name.to_owned(),
        }),
        Err(e) => Some(Error::Unreadable {
            path,
            problem: ReadProblem::Content(Box::new(e)),
        }),
    }
}

/// Checks artifact `name`'s file and extra files against the manifest record `rec`: an error
/// names the first file that is missing or changed, the content recorded and the content found.
pub fn verify_artifact(root: &Path, name: &str, rec: &ArtifactRecord) -> Result<()> {
    let files = std::iter::once((rec.path.as_str(), rec.hash.as_str())).chain(
        rec.extra_files
            .iter()
            .map(|(rel, hash)| (rel.as_str(), hash.as_str())),
    );
    for (rel, expected) in files {
        if !inside_folder(rel) {
            return Err(Error::OutsideFolder {
                manifest: root.join(MANIFEST),
                artifact: name.to_owned(),
                rel: rel.to_owned(),
            });
        }
        if let Some(why) = mismatch(root, name, rel, expected) {
            return Err(why);
        }
    }
    Ok(())
}

impl Manifest {
    /// The artifact that file `rel` (relative to the run folder) belongs to, as its table or
    /// as one of its extra files: (name, record, recorded content identity).
    pub fn owner_of(&self, rel: &str) -> Option<(&str, &ArtifactRecord, &str)> {
        self.artifacts.iter().find_map(|(name, rec)| {
            if rec.path == rel {
                return Some((name.as_str(), rec, rec.hash.as_str()));
            }
            rec.extra_files
                .iter()
                .find(|(p, _)| p == rel)
                .map(|(_, h)| (name.as_str(), rec, h.as_str()))
        })
    }
}

/// What a command that reads a run folder's files says when one cannot be trusted: how to make
/// it again.
pub fn remake_hint(root: &Path) -> String {
    format!(
        "run the pipeline on the folder again to remake what changed (`larc run {} --out {}`; unchanged artifacts are reused)",
        root.join("pipeline.toml").display(),
        root.display()
    )
}

/// Checks that each of `files` (relative to run folder `root`) is a file the manifest records,
/// with its recorded content, before a command uses it; the error names the file, what was
/// recorded, what was found and how to recover.
pub fn verify_files(root: &Path, manifest: &Manifest, files: &[String]) -> Result<()> {
    for rel in files {
        let Some((name, _, expected)) = manifest.owner_of(rel) else {
            return Err(Error::NotRecorded {
                path: root.join(rel),
                manifest: root.join(MANIFEST),
                hint: remake_hint(root),
            });
        };
        if let Some(why) = mismatch(root, name, rel, expected) {
            return Err(Error::Untrusted {
                problem: Box::new(why),
                hint: remake_hint(root),
            });
        }
    }
    Ok(())
}

/// Whether an artifact's extra files are all there with their recorded content.
pub fn extras_match(root: &Path, rec: &ArtifactRecord) -> bool {
    rec.extra_files.iter().all(|(rel, hash)| {
        crate::tables::hash_file(&root.join(rel))
            .map(|h| &h == hash)
            .unwrap_or(false)
    })
}

/// Writes a small file atomically: temporary file in the same folder, sync, rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut tmp =
        crate::tables::temporary_output(dir, &name).map_err(|source| Error::CreateTemporary {
            dir: dir.to_path_buf(),
            source,
        })?;
    let _registered = crate::interrupt::Registered::new(tmp.path());
    tmp.write_all(bytes).map_err(|source| Error::Write {
        path: path.to_path_buf(),
        source,
    })?;
    tmp.as_file().sync_all().map_err(|source| Error::Sync {
        path: path.to_path_buf(),
        source,
    })?;
    tmp.persist(path).map_err(|e| Error::Rename {
        path: path.to_path_buf(),
        source: e.error,
    })?;
    Ok(())
}

/// Deletes `.*.tmp` files a killed run left in the folder and its sub-folders.
fn remove_temporaries(root: &Path) -> Result<()> {
    let mut dirs = vec![root.to_path_buf()];
    while let Some(dir) = dirs.pop() {
        let list = |source| Error::List {
            path: dir.clone(),
            source,
        };
        for entry in std::fs::read_dir(&dir).map_err(list)? {
            let entry = entry.map_err(list)?;
            let path = entry.path();
            let name = entry.file_name().to_string_lossy().into_owned();
            if path.is_dir() {
                dirs.push(path);
            } else if name.starts_with('.') && name.ends_with(".tmp") {
                std::fs::remove_file(&path)
                    .map_err(|source| Error::RemoveTemporary { path, source })?;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_writer_is_refused_with_a_clear_message() {
        let dir = tempfile::tempdir().unwrap();
        let first = RunFolder::open(dir.path()).unwrap();
        let err = RunFolder::open(dir.path()).err().unwrap().to_string();
        assert!(
            err.contains("another larc is writing this run folder"),
            "{err}"
        );
        drop(first);
        RunFolder::open(dir.path()).unwrap();
    }

    #[test]
    fn stale_temporaries_are_removed_and_records_survive_reopening() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("frames")).unwrap();
        std::fs::write(dir.path().join("frames/.a.parquet.x1.tmp"), b"half").unwrap();
        let mut run = RunFolder::open(dir.path()).unwrap();
        assert!(!dir.path().join("frames/.a.parquet.x1.tmp").exists());
        std::fs::write(dir.path().join("frames/a.parquet"), b"data").unwrap();
        let rec = ArtifactRecord {
            stage: "decode".into(),
            table: "frames".into(),
            schema_version: 1,
            path: "frames/a.parquet".into(),
            params: serde_json::json!({}),
            inputs: vec![],
            key: "k1".into(),
            hash: crate::tables::hash_file(&dir.path().join("frames/a.parquet")).unwrap(),
            rows: 1,
            bytes: 4,
            wall_s: 0.1,
            larc_version: larc_schemas::LARC_VERSION.into(),
            extra_files: Vec::new(),
            learned: None,
        };
        run.record("frames/a", rec).unwrap();
        drop(run);
        let run = RunFolder::open(dir.path()).unwrap();
        assert!(run.current("frames/a", "k1").is_some());
        assert!(run.current("frames/a", "k2").is_none());
        std::fs::write(dir.path().join("frames/a.parquet"), b"DATA").unwrap();
        assert!(
            run.current("frames/a", "k1").is_none(),
            "a changed file is not current"
        );
    }

    #[test]
    fn a_missing_or_changed_file_is_named_against_its_record() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("a.parquet"), b"data").unwrap();
        let rec = ArtifactRecord {
            stage: "decode".into(),
            table: "frames".into(),
            schema_version: 1,
            path: "a.parquet".into(),
            params: serde_json::json!({}),
            inputs: vec![],
            key: "k".into(),
            hash: crate::tables::hash_file(&dir.path().join("a.parquet")).unwrap(),
            rows: 1,
            bytes: 4,
            wall_s: 0.0,
            larc_version: larc_schemas::LARC_VERSION.into(),
            extra_files: vec![("b.json".into(), "blake3:0".into())],
            learned: None,
        };
        let err = verify_artifact(dir.path(), "frames/a", &rec).unwrap_err();
        assert!(
            matches!(&err, Error::Missing { artifact, .. } if artifact == "frames/a"),
            "{err}"
        );
        std::fs::write(dir.path().join("b.json"), b"{}").unwrap();
        let err = verify_artifact(dir.path(), "frames/a", &rec).unwrap_err();
        assert!(matches!(err, Error::Changed { .. }), "{err}");
        assert!(
            err.to_string()
                .contains("the file changed after larc wrote it")
        );
        let manifest = Manifest {
            larc_version: larc_schemas::LARC_VERSION.into(),
            artifacts: BTreeMap::from([("frames/a".to_owned(), rec)]),
        };
        verify_files(dir.path(), &manifest, &["a.parquet".into()]).unwrap();
        let err = verify_files(dir.path(), &manifest, &["b.json".into()]).unwrap_err();
        assert!(
            matches!(&err, Error::Untrusted { problem, .. } if matches!(**problem, Error::Changed { .. })),
            "{err}"
        );
        assert!(
            err.to_string()
                .contains("; run the pipeline on the folder again")
        );
        let err = verify_files(dir.path(), &manifest, &["c.parquet".into()]).unwrap_err();
        assert!(matches!(err, Error::NotRecorded { .. }), "{err}");
    }

    #[test]
    fn keys_change_with_params_and_inputs() {
        let a = artifact_key(
            "index",
            &serde_json::json!({"norm": "thesis"}),
            &["x".into()],
        );
        assert_ne!(
            a,
            artifact_key("index", &serde_json::json!({"norm": "l2"}), &["x".into()])
        );
        assert_ne!(
            a,
            artifact_key(
                "index",
                &serde_json::json!({"norm": "thesis"}),
                &["y".into()]
            )
        );
        assert_eq!(
            a,
            artifact_key(
                "index",
                &serde_json::json!({"norm": "thesis"}),
                &["x".into()]
            )
        );
    }
}
