//! Writing frames as a robot's camera would: a ROS 2 bag in MCAP with
//! `sensor_msgs/msg/CompressedImage` messages, laid out like the shared fixtures (rosbag2's
//! profile, schema text and channel metadata).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result, io};

/// The topic every synthetic camera publishes on.
pub const TOPIC: &str = "/camera/image/compressed";
/// The ROS 2 type of the messages.
pub const SCHEMA_NAME: &str = "sensor_msgs/msg/CompressedImage";
/// `header.frame_id` of every message.
pub const FRAME_ID: &str = "camera";

/// The .msg text with its dependencies, as rosbag2 stores it.
pub const SCHEMA_TEXT: &str = larc_decode::COMPRESSED_IMAGE_TEXT;

/// Serialises one JPEG frame as a CDR `CompressedImage` stamped `stamp_ns`.
pub(crate) fn compressed_image(
    jpeg: &[u8],
    stamp_ns: u64,
) -> std::result::Result<Vec<u8>, cdr::Error> {
    larc_decode::compressed_image_cdr(stamp_ns as i64, FRAME_ID, "jpeg", jpeg)
}

/// A path next to `path` for writing before the atomic rename.
pub(crate) fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp{}", std::process::id()))
}

/// Writes `bytes` to `path` atomically (temporary file in the same folder, then rename).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = temp_path(path);
    std::fs::write(&tmp, bytes).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// Writes one bag of JPEG frames, header stamp = log time = publish time, atomically.
/// Returns the file size.
pub(crate) fn write_bag(path: &Path, frames: &[Vec<u8>], stamps_ns: &[u64]) -> Result<u64> {
    let tmp = temp_path(path);
    let result = write_bag_to(&tmp, path, frames, stamps_ns);
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    let bytes = result?;
    std::fs::rename(&tmp, path).map_err(io(path))?;
    Ok(bytes)
}

fn write_bag_to(tmp: &Path, target: &Path, frames: &[Vec<u8>], stamps_ns: &[u64]) -> Result<u64> {
    let name = target.display().to_string();
    let mcap_err = |source| Error::Mcap {
        path: target.to_path_buf(),
        source,
    };
    let file = File::create(tmp).map_err(io(tmp))?;
    let options = mcap::WriteOptions::new()
        .profile("ros2")
        .library(format!("larc-datasets-{}", env!("CARGO_PKG_VERSION")))
        .compression(Some(mcap::Compression::Zstd))
        // Single-threaded compression: identical bytes on every machine, and the frames are
        // already being produced in parallel.
        .compression_threads(0);
    let mut w = options.create(BufWriter::new(file)).map_err(mcap_err)?;
    let schema = w
        .add_schema(SCHEMA_NAME, "ros2msg", SCHEMA_TEXT.as_bytes())
        .map_err(mcap_err)?;
    let mut meta = BTreeMap::new();
    meta.insert("offered_qos_profiles".to_owned(), "[]".to_owned());
    let channel = w
        .add_channel(schema, TOPIC, "cdr", &meta)
        .map_err(mcap_err)?;
    for (k, (jpeg, &t)) in frames.iter().zip(stamps_ns).enumerate() {
        let data = compressed_image(jpeg, t).map_err(|e| Error::Cdr {
            file: name.clone(),
            frame: k,
            problem: e.to_string(),
        })?;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: k as u32,
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(&header, &data).map_err(mcap_err)?;
    }
    let start = stamps_ns.first().copied().unwrap_or(0);
    let end = stamps_ns.last().copied().unwrap_or(0);
    w.write_metadata(&mcap::records::Metadata {
        name: "rosbag2".to_owned(),
        metadata: rosbag2_metadata(target, frames.len(), start, end),
    })
    .map_err(mcap_err)?;
    w.finish().map_err(mcap_err)?;
    let mut buf = w.into_inner();
    buf.flush().map_err(io(tmp))?;
    let file = buf.into_inner().map_err(|e| Error::Io {
        path: tmp.to_path_buf(),
        source: e.into_error(),
    })?;
    let len = file.metadata().map_err(io(tmp))?.len();
    Ok(len)
}

/// The `rosbag2` metadata record rosbag2 and rosbags write, so `ros2 bag info` is at home.
fn rosbag2_metadata(
    path: &Path,
    messages: usize,
    start: u64,
    end: u64,
) -> BTreeMap<String, String> {
    let file = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let yaml = format!(
        "compression_format: ''\ncompression_mode: ''\ncustom_data: null\nduration:\n  nanoseconds: {d}\n\
files:\n- duration:\n    nanoseconds: {d}\n  message_count: {messages}\n  path: {file}\n  starting_time:\n    nanoseconds_since_epoch: {start}\n\
message_count: {messages}\nrelative_file_paths:\n- {file}\nros_distro: larc\nstarting_time:\n  nanoseconds_since_epoch: {start}\n\
storage_identifier: mcap\ntopics_with_message_count:\n- message_count: {messages}\n  topic_metadata:\n    name: {TOPIC}\n\
    offered_qos_profiles: []\n    serialization_format: cdr\n    type: {SCHEMA_NAME}\n    type_description_hash: \n      \
RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a\nversion: 9",
        d = end.saturating_sub(start),
    );
    let mut m = BTreeMap::new();
    m.insert("serialized_metadata".to_owned(), yaml);
    m
}
