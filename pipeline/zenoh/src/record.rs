//! `larc record`: what is published on key expressions into an MCAP file, so that a live
//! session can be replayed through the offline pipeline (`larc decode FILE.mcap`).
//!
//! | what arrives | MCAP channel |
//! |---|---|
//! | ROS 2 `CompressedImage` / `Image` (CDR, from `rmw_zenoh` or `zenoh-bridge-ros2dds`) | the ROS topic, schema `sensor_msgs/msg/CompressedImage` or `sensor_msgs/msg/Image` (`ros2msg` text as rosbag2 writes it), encoding `cdr`, the payload byte for byte |
//! | other ROS 2 CDR messages | the ROS topic, schema named after the type when the key says it, encoding `cdr` |
//! | larc `frames` messages (`larc node decode`) | one `CompressedImage` (JPEG/PNG frames) or `Image` (raw frames) message per frame on `/<key without its shard>`, stamped with the frame's time; `larc decode` reads them back as the same images |
//! | JSON (`larc localize` estimates) | the key as topic, no schema, encoding `json` |
//! | anything else | the key as topic, no schema, encoding `arrow.ipc` for larc tables, else empty |
//!
//! Log times are arrival times, except for larc frames, which keep their capture times (so a
//! replay keeps the recording's clock). The file is written to a temporary name and renamed
//! into place when complete: when the count or the duration is reached, or when a signal
//! (Ctrl-C, `SIGTERM`) asks the recorder to stop, so that an interrupted session still leaves a
//! complete MCAP file (summary, indexes) of everything received.

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use larc_decode::ImageSchema;
use larc_schemas::Table;
use larc_schemas::frames::{self, Frame};
use serde::Serialize;
use zenoh::Wait;

use crate::camera::{decode_ros, is_arrow, is_cdr, parse_ros_key};
use crate::wire::TableMessage;
use crate::{Error, Result, now_ns};
use larc_io::progress::Progress;

pub use larc_decode::{COMPRESSED_IMAGE_TEXT, IMAGE_TEXT};

/// A larc frame as the ROS 2 message a camera would have sent ([`larc_decode::frame_to_cdr`]).
pub fn frame_to_cdr(frame: &Frame, frame_id: &str) -> Result<(ImageSchema, Vec<u8>)> {
    Ok(larc_decode::frame_to_cdr(frame, frame_id)?)
}

/// What to record.
#[derive(Clone, Debug)]
pub struct RecordOptions {
    pub keys: Vec<String>,
    pub out: PathBuf,
    /// Stop after this long.
    pub duration: Option<Duration>,
    /// Stop after this many messages (samples).
    pub count: Option<u64>,
}

/// One channel of the recording.
#[derive(Clone, Debug, Serialize)]
pub struct RecordedChannel {
    pub topic: String,
    pub schema: String,
    pub encoding: String,
    pub messages: u64,
}

/// What was recorded.
#[derive(Clone, Debug, Serialize)]
pub struct RecordReport {
    pub out: PathBuf,
    /// Samples received.
    pub samples: u64,
    /// MCAP messages written (a larc frames sample holds several frames).
    pub messages: u64,
    pub channels: Vec<RecordedChannel>,
    pub bytes: u64,
    /// Whether a signal ended the recording.
    pub interrupted: bool,
}

/// Channel ids by (topic, schema name, message encoding).
struct Channels {
    ids: BTreeMap<(String, String, String), u16>,
    schemas: BTreeMap<String, u16>,
    counts: BTreeMap<u16, u64>,
}

impl Channels {
    fn channel<W: std::io::Write + std::io::Seek>(
        &mut self,
        w: &mut mcap::Writer<W>,
        topic: &str,
        schema: Option<(&str, &str, &[u8])>,
        encoding: &str,
        zenoh_encoding: &zenoh::bytes::Encoding,
    ) -> Result<u16> {
        let name = schema.map(|s| s.0).unwrap_or_default().to_owned();
        let k = (topic.to_owned(), name.clone(), encoding.to_owned());
        if let Some(&id) = self.ids.get(&k) {
            return Ok(id);
        }
        let schema_id = match schema {
            Some((name, enc, data)) => match self.schemas.get(name) {
                Some(&id) => id,
                None => {
                    let id = w.add_schema(name, enc, data)?;
                    self.schemas.insert(name.to_owned(), id);
                    id
                }
            },
            None => 0,
        };
        // The sample's own Zenoh encoding, as the publisher declared it (`application/json`,
        // `application/cdr`, larc's Arrow media type), for tools that read the recording.
        let mut metadata = BTreeMap::new();
        if *zenoh_encoding != zenoh::bytes::Encoding::default() {
            metadata.insert("zenoh.encoding".to_owned(), zenoh_encoding.to_string());
        }
        let id = w.add_channel(schema_id, topic, encoding, &metadata)?;
        self.ids.insert(k, id);
        Ok(id)
    }
}

fn image_schema(s: ImageSchema) -> (&'static str, &'static str, &'static [u8]) {
    match s {
        ImageSchema::Ros2Image => ("sensor_msgs/msg/Image", "ros2msg", IMAGE_TEXT.as_bytes()),
        _ => (
            "sensor_msgs/msg/CompressedImage",
            "ros2msg",
            COMPRESSED_IMAGE_TEXT.as_bytes(),
        ),
    }
}

/// The topic of a larc stream key: `/` and the key without its last (shard) chunk.
fn larc_topic(key: &str) -> String {
    match key.rsplit_once('/') {
        Some((head, _)) if head.split('/').count() >= 4 => format!("/{head}"),
        _ => format!("/{key}"),
    }
}

/// The MCAP writer of a recording, over its temporary file.
type McapWriter = mcap::Writer<BufWriter<std::fs::File>>;

/// What the recorder's subscribers hand over: the arrival time and the sample.
type Received = (i64, zenoh::sample::Sample);

/// The MCAP file being written: its channels and the messages written so far (the count is
/// also the next message's MCAP sequence number, wrapping).
struct Recording {
    writer: McapWriter,
    channels: Channels,
    messages: u64,
}

impl Recording {
    /// Writes one message on a known channel and counts it.
    fn write(&mut self, channel: u16, log_time: u64, data: &[u8]) -> Result<()> {
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: self.messages as u32,
                log_time,
                publish_time: log_time,
            },
            data,
        )?;
        *self.channels.counts.entry(channel).or_default() += 1;
        self.messages += 1;
        Ok(())
    }

    /// Writes one received sample as one MCAP message, or one per frame for larc frames.
    fn sample(&mut self, sample: &zenoh::sample::Sample, arrival: u64) -> Result<()> {
        let key = sample.key_expr().to_string();
        let payload = sample.payload().to_bytes();
        let zenc = sample.encoding().clone();
        if is_arrow(&payload) {
            return self.arrow(&key, &payload, &zenc, arrival);
        }
        if is_cdr(&payload) {
            return self.cdr(&key, &payload, &zenc, arrival);
        }
        let encoding = if serde_json::from_slice::<serde_json::Value>(&payload).is_ok() {
            "json"
        } else {
            ""
        };
        let c =
            self.channels
                .channel(&mut self.writer, &format!("/{key}"), None, encoding, &zenc)?;
        self.write(c, arrival, &payload)
    }

    /// An Arrow payload: larc frames as images, other tables as they are.
    fn arrow(
        &mut self,
        key: &str,
        payload: &[u8],
        zenc: &zenoh::bytes::Encoding,
        arrival: u64,
    ) -> Result<()> {
        match TableMessage::decode(payload, key) {
            Ok(m) if m.table == Table::Frames => self.frames(key, &m, arrival),
            _ => {
                let c = self.channels.channel(
                    &mut self.writer,
                    &format!("/{key}"),
                    None,
                    "arrow.ipc",
                    zenc,
                )?;
                self.write(c, arrival, payload)
            }
        }
    }

    /// A larc frames message: one image message per frame, stamped with its capture time.
    fn frames(&mut self, key: &str, m: &TableMessage, arrival: u64) -> Result<()> {
        let topic = larc_topic(key);
        for b in &m.batches {
            for f in frames::from_batch(b, key)? {
                let (schema, cdr) = frame_to_cdr(&f, &f.traversal)?;
                let c = self.channels.channel(
                    &mut self.writer,
                    &topic,
                    Some(image_schema(schema)),
                    "cdr",
                    &zenoh::bytes::Encoding::APPLICATION_CDR,
                )?;
                let t = u64::try_from(f.timestamp_ns).unwrap_or(arrival);
                self.write(c, t, &cdr)?;
            }
        }
        Ok(())
    }

    /// A ROS 2 CDR payload, on its ROS topic with the schema it can be given.
    fn cdr(
        &mut self,
        key: &str,
        payload: &[u8],
        zenc: &zenoh::bytes::Encoding,
        arrival: u64,
    ) -> Result<()> {
        let ros = parse_ros_key(key);
        let w = &mut self.writer;
        let c = match decode_ros(&ros, payload) {
            Ok((schema, _)) => {
                self.channels
                    .channel(w, &ros.topic, Some(image_schema(schema)), "cdr", zenc)?
            }
            Err(_) => match &ros.type_name {
                Some(t) => {
                    self.channels
                        .channel(w, &ros.topic, Some((t, "ros2msg", &[])), "cdr", zenc)?
                }
                None => self.channels.channel(w, &ros.topic, None, "cdr", zenc)?,
            },
        };
        self.write(c, arrival, payload)
    }
}

/// A temporary file next to `out`, renamed into place when the recording is complete.
fn temporary_recording(out: &Path) -> Result<tempfile::NamedTempFile> {
    let dir = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "recording.mcap".into());
    larc_io::tables::temporary_output(&dir, &name).map_err(|source| Error::CreateRecording {
        path: out.to_path_buf(),
        source,
    })
}

/// Starts a zstd-compressed `ros2` MCAP file.
fn start_mcap(file: std::fs::File) -> Result<McapWriter> {
    mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("ros2")
        .library(format!("larc {}", larc_schemas::LARC_VERSION))
        .create(BufWriter::with_capacity(1 << 20, file))
        .map_err(Error::StartMcap)
}

/// Subscribes to every key, queueing what arrives, with its arrival time, on one queue.
fn subscribe(
    session: &zenoh::Session,
    keys: &[String],
) -> Result<(
    std::sync::mpsc::Receiver<Received>,
    Vec<zenoh::pubsub::Subscriber<()>>,
)> {
    // A bounded queue: a recorder that falls behind slows the publishers down (they use
    // congestion control Block) instead of losing messages.
    let (tx, rx) = std::sync::mpsc::sync_channel::<Received>(256);
    let mut subscribers = Vec::new();
    for k in keys {
        let tx = tx.clone();
        subscribers.push(
            session
                .declare_subscriber(k.clone())
                .callback(move |s| {
                    let _ = tx.send((now_ns(), s));
                })
                .wait()
                .map_err(|source| Error::Subscribe {
                    key: k.clone(),
                    source,
                })?,
        );
    }
    drop(tx);
    Ok((rx, subscribers))
}

/// Writes what arrives until the count, the duration, a signal or the end of the queue;
/// returns the samples received and whether a signal ended it.
fn receive(
    rx: &std::sync::mpsc::Receiver<Received>,
    options: &RecordOptions,
    recording: &mut Recording,
) -> Result<(u64, bool)> {
    let started = Instant::now();
    let mut samples = 0u64;
    loop {
        if larc_io::interrupt::stop_requested() {
            return Ok((samples, true));
        }
        if options.count.is_some_and(|c| samples >= c)
            || options.duration.is_some_and(|d| started.elapsed() >= d)
        {
            return Ok((samples, false));
        }
        let (receive_ns, sample) = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(x) => x,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => continue,
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => return Ok((samples, false)),
        };
        samples += 1;
        let arrival = u64::try_from(receive_ns).unwrap_or(0);
        recording.sample(&sample, arrival)?;
    }
}

/// Finishes the MCAP file, syncs it and renames it into place; returns its size.
fn finish_recording(writer: McapWriter, tmp: tempfile::NamedTempFile, out: &Path) -> Result<u64> {
    let mut writer = writer;
    writer.finish().map_err(Error::FinishMcap)?;
    let inner = writer.into_inner();
    let cannot_write = |source| Error::WriteRecording {
        path: out.to_path_buf(),
        source,
    };
    let file = inner
        .into_inner()
        .map_err(|e| cannot_write(e.into_error()))?;
    file.sync_all().map_err(cannot_write)?;
    let bytes = file.metadata().map_err(cannot_write)?.len();
    drop(file);
    tmp.persist(out).map_err(|e| Error::RenameRecording {
        path: out.to_path_buf(),
        source: e.error,
    })?;
    Ok(bytes)
}

/// The channels written, with their message counts.
fn recorded_channels(channels: &Channels) -> Vec<RecordedChannel> {
    let mut list = Vec::new();
    for ((topic, schema, encoding), id) in &channels.ids {
        list.push(RecordedChannel {
            topic: topic.clone(),
            schema: schema.clone(),
            encoding: encoding.clone(),
            messages: channels.counts.get(id).copied().unwrap_or(0),
        });
    }
    list
}

/// Records until `count` samples or `duration`.
pub fn record(
    session: &zenoh::Session,
    options: &RecordOptions,
    progress: &Progress,
) -> Result<RecordReport> {
    if options.keys.is_empty() {
        return Err(Error::NoKeys);
    }
    let tmp = temporary_recording(&options.out)?;
    // A second signal ends the process at once: the unfinished file goes with it.
    let _registered = larc_io::interrupt::Registered::new(tmp.path());
    let file = tmp
        .as_file()
        .try_clone()
        .map_err(|source| Error::CreateRecording {
            path: options.out.clone(),
            source,
        })?;
    let mut recording = Recording {
        writer: start_mcap(file)?,
        channels: Channels {
            ids: BTreeMap::new(),
            schemas: BTreeMap::new(),
            counts: BTreeMap::new(),
        },
        messages: 0,
    };
    let _flush_point = crate::declare_flush_point(session)?;
    let (rx, subscribers) = subscribe(session, &options.keys)?;
    // Ctrl-C finishes the recording instead of losing it.
    let _graceful = larc_io::interrupt::Graceful::hold();
    progress.note(&format!(
        "record: subscribed to {} → {}",
        options.keys.join(", "),
        options.out.display()
    ));
    let (samples, interrupted) = receive(&rx, options, &mut recording)?;
    drop(subscribers);
    let Recording {
        writer,
        channels,
        messages,
        ..
    } = recording;
    let bytes = finish_recording(writer, tmp, &options.out)?;
    Ok(RecordReport {
        out: options.out.clone(),
        samples,
        messages,
        channels: recorded_channels(&channels),
        bytes,
        interrupted,
    })
}

/// How ROS 2 messages are keyed on Zenoh.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeyStyle {
    /// `rmw_zenoh`: `<domain>/<topic>/<type>/<type hash>`.
    RmwZenoh,
    /// `zenoh-bridge-ros2dds`: the topic without its leading slash.
    Bridge,
}

impl std::str::FromStr for KeyStyle {
    type Err = Error;
    fn from_str(s: &str) -> Result<KeyStyle> {
        match s {
            "rmw_zenoh" | "rmw-zenoh" | "rmw" => Ok(KeyStyle::RmwZenoh),
            "bridge" | "zenoh-bridge-ros2dds" => Ok(KeyStyle::Bridge),
            other => Err(Error::KeyStyle {
                given: other.to_owned(),
            }),
        }
    }
}

/// The Zenoh key a ROS 2 node would publish `topic` of `schema` on.
pub fn ros_key(style: KeyStyle, domain: u32, topic: &str, schema: &str) -> String {
    let topic = topic.trim_start_matches('/');
    match style {
        KeyStyle::Bridge => topic.to_owned(),
        KeyStyle::RmwZenoh => {
            let dds = match schema.split('/').collect::<Vec<_>>().as_slice() {
                [pkg, "msg", name] => format!("{pkg}::msg::dds_::{name}_"),
                _ => schema.replace('/', "::"),
            };
            // rmw_zenoh before type hashes (Humble) writes this placeholder.
            format!("{domain}/{topic}/{dds}/TypeHashNotSupported")
        }
    }
}

/// What to replay.
#[derive(Clone, Debug)]
pub struct ReplayOptions {
    pub input: PathBuf,
    /// Topics to replay (default: every ROS 2 image topic).
    pub topics: Vec<String>,
    pub style: KeyStyle,
    pub domain: u32,
    /// Speed relative to the recording's clock; 0 = as fast as the subscribers take them.
    pub rate: f64,
    /// How long to wait for a subscriber before the first message.
    pub wait: Duration,
}

/// What was replayed.
#[derive(Clone, Debug, Serialize)]
pub struct ReplayReport {
    pub messages: u64,
    pub keys: Vec<String>,
    /// Messages published while no subscriber was reachable (a router restarting, say): Zenoh
    /// accepts them and they reach nobody.
    pub unheard: u64,
}

/// This process's publisher id in the attachments it writes: its Zenoh id, padded.
fn publisher_gid(session: &zenoh::Session) -> [u8; 16] {
    let mut gid = [0u8; 16];
    for (g, b) in gid.iter_mut().zip(session.zid().to_le_bytes()) {
        *g = b;
    }
    gid
}

/// Publishes a recording's ROS 2 CDR image messages as a ROS 2 robot on Zenoh would, byte for
/// byte, with congestion control Block (a slow subscriber slows the replay; nothing is lost
/// while a subscriber is reachable). Each sample carries an `rmw_zenoh`-style attachment with
/// its sequence number on its key ([`crate::sequence`]), so that a consumer can count what
/// did not reach it; messages published while nobody was reachable are counted and reported.
pub fn replay(
    session: &zenoh::Session,
    options: &ReplayOptions,
    progress: &Progress,
) -> Result<ReplayReport> {
    let mut reader = larc_ingest::mcap_source::McapMessages::open(&options.input)?;
    let mut publishers: BTreeMap<String, zenoh::pubsub::Publisher<'static>> = BTreeMap::new();
    let mut report = ReplayReport {
        messages: 0,
        keys: Vec::new(),
        unheard: 0,
    };
    let gid = publisher_gid(session);
    let mut sequences: BTreeMap<String, u64> = BTreeMap::new();
    // Per key, the first message of a run published while nobody was reachable.
    let mut deaf_since: BTreeMap<String, u64> = BTreeMap::new();
    let (mut first_log, started) = (None::<u64>, Instant::now());
    while let Some(m) = reader.next_message() {
        let m = m?;
        let c = &m.channel;
        let wanted = if options.topics.is_empty() {
            c.message_encoding == "cdr" && ImageSchema::is_image_name(&c.schema_name)
        } else {
            options.topics.contains(&c.topic)
        };
        if !wanted {
            continue;
        }
        let key = ros_key(options.style, options.domain, &c.topic, &c.schema_name);
        if !publishers.contains_key(&key) {
            let p = session
                .declare_publisher(key.clone())
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .encoding(crate::encoding_of_mcap(&c.message_encoding))
                .wait()
                .map_err(|source| Error::DeclarePublisher {
                    key: key.clone(),
                    source,
                })?;
            if !crate::wait_for_subscriber(&p, options.wait) {
                progress.note(&format!(
                    "replay: nobody subscribes to {key}; publishing anyway"
                ));
            }
            report.keys.push(key.clone());
            publishers.insert(key.clone(), p);
        }
        if options.rate > 0.0 {
            let first = *first_log.get_or_insert(m.log_time);
            let due = Duration::from_secs_f64(
                m.log_time.saturating_sub(first) as f64 / 1e9 / options.rate,
            );
            if let Some(wait) = due.checked_sub(started.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        if let Some(p) = publishers.get(&key) {
            let seq = sequences.entry(key.clone()).or_default();
            let heard = p
                .matching_status()
                .wait()
                .map(|s| s.matching())
                .unwrap_or(true);
            if !heard {
                deaf_since.entry(key.clone()).or_insert(*seq);
            } else if let Some(from) = deaf_since.remove(&key) {
                progress.note(&format!(
                    "replay: nobody was reachable on {key} for messages {from}..={}; they were lost",
                    seq.saturating_sub(1)
                ));
            }
            report.unheard += u64::from(!heard);
            let stamp = i64::try_from(m.log_time).unwrap_or(i64::MAX);
            p.put(m.data)
                .attachment(crate::sequence::attachment(*seq, stamp, &gid))
                .wait()
                .map_err(|source| Error::Publish {
                    key: key.clone(),
                    source,
                })?;
            *seq += 1;
            report.messages += 1;
        }
    }
    for (key, from) in &deaf_since {
        progress.note(&format!(
            "replay: nobody was reachable on {key} from message {from} to the end; they were lost"
        ));
    }
    // Everything published reaches larc subscribers before the session closes.
    crate::flush(session, Duration::from_secs(60));
    if report.messages == 0 {
        return Err(Error::NothingToReplay {
            input: options.input.clone(),
            topics: options.topics.clone(),
        });
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use larc_schemas::pixels::PixelFormat;

    #[test]
    fn schema_texts_are_recognised_as_images() {
        assert_eq!(
            ImageSchema::recognise(
                "sensor_msgs/msg/CompressedImage",
                "ros2msg",
                COMPRESSED_IMAGE_TEXT.as_bytes(),
                "cdr"
            )
            .unwrap(),
            Some(ImageSchema::Ros2CompressedImage)
        );
        assert_eq!(
            ImageSchema::recognise(
                "sensor_msgs/msg/Image",
                "ros2msg",
                IMAGE_TEXT.as_bytes(),
                "cdr"
            )
            .unwrap(),
            Some(ImageSchema::Ros2Image)
        );
    }

    #[test]
    fn frames_become_ros_messages_that_decode_back_to_the_same_image() {
        let raw = Frame {
            traversal: "t".into(),
            frame_index: 3,
            timestamp_ns: 1_700_000_000_250_000_000,
            source: "s".into(),
            topic: None,
            message_index: 3,
            width: 2,
            height: 1,
            format: PixelFormat::Rgb8,
            data: vec![1, 2, 3, 4, 5, 6],
        };
        let (schema, bytes) = frame_to_cdr(&raw, "cam").unwrap();
        assert_eq!(schema, ImageSchema::Ros2Image);
        let back = larc_decode::decode_message(schema, &bytes).unwrap();
        assert_eq!(back.data, raw.data);
        assert_eq!(back.stamp_ns, Some(raw.timestamp_ns));
        assert_eq!(
            (back.width, back.height, back.format),
            (2, 1, PixelFormat::Rgb8)
        );
        assert_eq!(
            larc_topic("larc/r/frames/day_right/0"),
            "/larc/r/frames/day_right"
        );
    }

    #[test]
    fn replay_keys_parse_back_to_their_topic_and_type() {
        for style in [KeyStyle::RmwZenoh, KeyStyle::Bridge] {
            let k = ros_key(
                style,
                0,
                "/camera/image/compressed",
                "sensor_msgs/msg/CompressedImage",
            );
            let ros = parse_ros_key(&k);
            assert_eq!(ros.topic, "/camera/image/compressed", "{k}");
            if style == KeyStyle::RmwZenoh {
                assert_eq!(ros.schema, Some(ImageSchema::Ros2CompressedImage));
            }
        }
    }
}
