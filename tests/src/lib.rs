//! Helpers for larc's end-to-end tests: find the `larc` binary and the shared data, run
//! commands, and make damaged copies of recordings.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `larc` binary built with the tests (`target/<profile>/larc`), or `$LARC_BIN`.
pub fn larc_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("LARC_BIN") {
        return PathBuf::from(p);
    }
    // Test executables live in target/<profile>/deps; the binary is one level up.
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().and_then(Path::parent).expect("target dir");
    let bin = dir.join(format!("larc{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.is_file(),
        "{} is missing: build it with `cargo build -p larc` (cargo test --workspace does)",
        bin.display()
    );
    bin
}

/// A test that reads the shared recordings starts with `require!();`: without them it says
/// so and returns (see [`larc_shared_data`]).
pub use larc_shared_data::require;

/// `../shared` next to the repository.
pub fn shared() -> PathBuf {
    larc_shared_data::root()
}

/// A file or folder under `../shared/datasets`.
pub fn dataset(rel: &str) -> PathBuf {
    shared().join("datasets").join(rel)
}

/// A file under `../shared/fixtures/mcap`.
pub fn fixture(name: &str) -> PathBuf {
    shared().join("fixtures/mcap").join(name)
}

/// The result of running `larc`.
pub struct Run {
    pub output: Output,
}

impl Run {
    pub fn ok(&self) -> bool {
        self.output.status.success()
    }
    pub fn stdout(&self) -> String {
        String::from_utf8_lossy(&self.output.stdout).into_owned()
    }
    pub fn stderr(&self) -> String {
        String::from_utf8_lossy(&self.output.stderr).into_owned()
    }
    /// Asserts success and returns stdout.
    pub fn success(&self) -> String {
        assert!(
            self.ok(),
            "larc failed: {}\n{}",
            self.output.status,
            self.stderr()
        );
        self.stdout()
    }
    /// Asserts failure and returns stderr.
    pub fn failure(&self) -> String {
        assert!(
            !self.ok(),
            "larc should have failed:\n{}\n{}",
            self.stdout(),
            self.stderr()
        );
        self.stderr()
    }
}

/// Runs `larc` with these arguments.
pub fn larc<I, S>(args: I) -> Run
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    let output = Command::new(larc_bin())
        .args(args)
        .output()
        .expect("run larc");
    Run { output }
}

/// Runs `larc` with these arguments in folder `dir` (so relative paths, which tables record
/// as their inputs' names, are the same from one folder to another).
pub fn larc_in<I, S>(dir: &Path, args: I) -> Run
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    let output = Command::new(larc_bin())
        .current_dir(dir)
        .args(args)
        .output()
        .expect("run larc");
    Run { output }
}

/// Whether two files have the same bytes (without printing them when they do not).
pub fn same_bytes(a: &Path, b: &Path) -> bool {
    std::fs::read(a).unwrap() == std::fs::read(b).unwrap()
}

/// Every file under a folder, recursively, sorted.
pub fn files_under(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut dirs = vec![root.to_path_buf()];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                dirs.push(p);
            } else {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// The files in a folder (names), sorted.
pub fn files_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// One message to write into a test recording.
pub struct TestMessage {
    pub log_time: u64,
    pub data: Vec<u8>,
}

/// Writes an MCAP file with one channel, using the `mcap` crate's writer (an independent
/// writer from larc's reader).
pub fn write_mcap(
    path: &Path,
    schema: (&str, &str, &[u8]),
    message_encoding: &str,
    topic: &str,
    messages: &[TestMessage],
    compression: Option<mcap::Compression>,
) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .compression(compression)
        .chunk_size(Some(256 * 1024))
        .create(file)
        .unwrap();
    let schema_id = w.add_schema(schema.0, schema.1, schema.2).unwrap();
    let channel = w
        .add_channel(schema_id, topic, message_encoding, &Default::default())
        .unwrap();
    for (i, m) in messages.iter().enumerate() {
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: i as u32,
                log_time: m.log_time,
                publish_time: m.log_time,
            },
            &m.data,
        )
        .unwrap();
    }
    w.finish().unwrap();
}

/// The messages of one topic of a recording, in file order, read with the `mcap` crate.
pub fn read_messages(path: &Path, topic: &str) -> Vec<TestMessage> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == topic)
        .map(|m| TestMessage {
            log_time: m.log_time,
            data: m.data.into_owned(),
        })
        .collect()
}

/// The ROS 2 CompressedImage schema text as rosbag2 writes it (copied from a fixture).
pub fn compressed_image_schema() -> Vec<u8> {
    let bytes = std::fs::read(fixture("gardens_point_day_left.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    summary.schemas.values().next().unwrap().data.to_vec()
}

/// Reads a frames table through larc's validation.
pub fn read_frames(path: &Path) -> (larc_schemas::Provenance, Vec<larc_schemas::frames::Frame>) {
    larc_io::tables::read_rows(
        path,
        larc_schemas::Table::Frames,
        larc_schemas::frames::from_batch,
    )
    .unwrap()
}
