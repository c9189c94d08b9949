//! Reading MCAP recordings: a streaming message reader that survives bad chunks, and the
//! summary `larc inspect` prints.
//!
//! [`McapMessages`] reads a file front to back with `mcap`'s sans-io linear reader, taking each
//! chunk record whole and decompressing and CRC-checking it here. Doing the chunk step here
//! rather than inside `mcap` is what lets a recording with one damaged chunk be decoded with
//! `--skip-bad`: the damaged chunk is reported (with the messages it should have held, from
//! the summary when there is one) and reading goes on at the next record. Memory is bounded by
//! one chunk (compressed + decompressed, at most [`RECORD_LIMIT`] each) plus what the caller
//! keeps.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{self, Read, Seek};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::{Record, op};
use mcap::sans_io::{
    LinearReadEvent, LinearReader, LinearReaderOptions, SummaryReadEvent, SummaryReader,
};

/// Largest record or chunk (compressed or not) that is read; a corrupt length cannot make
/// larc allocate more.
pub const RECORD_LIMIT: usize = 1 << 30;

/// Most bytes handed to the MCAP reader per read.
const READ_PIECE: usize = 1 << 20;

/// `Result` with [`McapError`].
pub type Result<T, E = McapError> = std::result::Result<T, E>;

/// What is wrong with an MCAP file, with the file and where in it.
#[derive(Debug, thiserror::Error)]
pub enum McapError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: io::Error,
    },
    /// The file ends in the middle of a record: a recording cut short.
    #[error(
        "{path}: the file is truncated: it ends inside a record after {at} bytes (a recording cut short; `mcap recover` can rebuild its index); {messages} messages were read before that point"
    )]
    Truncated {
        path: String,
        at: u64,
        messages: u64,
    },
    /// A chunk whose content does not match its CRC or does not decompress.
    #[error(
        "{path}: chunk {chunk} at byte {offset} is damaged: {problem}; it held messages logged {start_ns}..={end_ns} ns"
    )]
    BadChunk {
        path: String,
        chunk: u64,
        offset: u64,
        problem: String,
        start_ns: u64,
        end_ns: u64,
    },
    /// A pipe, FIFO, socket or device instead of a file.
    #[error(
        "{path}: not a regular file but a pipe, FIFO or device: larc reads an MCAP recording's summary at its end and seeks back to its chunks, so the input must be seekable; save the stream to a file first (e.g. `cat … > rec.mcap`)"
    )]
    NotSeekable { path: String },
    /// Something else that is not valid MCAP.
    #[error("{path}: not a valid MCAP file at byte {at}: {problem}")]
    Malformed {
        path: String,
        at: u64,
        problem: String,
    },
}

impl McapError {
    /// Whether reading can go on after this error (only a damaged chunk is skippable).
    pub fn is_skippable(&self) -> bool {
        matches!(self, McapError::BadChunk { .. })
    }
}

/// An MCAP channel with its schema.
#[derive(Clone, Debug)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub schema_name: String,
    pub schema_encoding: String,
    pub schema_data: Arc<Vec<u8>>,
}

/// One message as read, before its payload is interpreted.
#[derive(Clone, Debug)]
pub struct RawMessage {
    pub channel: Arc<ChannelInfo>,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
}

/// Streams the messages of one MCAP file in file order.
pub struct McapMessages {
    path: PathBuf,
    file: Box<dyn Read + Send>,
    reader: LinearReader,
    schemas: HashMap<u16, (String, String, Arc<Vec<u8>>)>,
    channels: HashMap<u16, Arc<ChannelInfo>>,
    pending: std::collections::VecDeque<RawMessage>,
    chunks: u64,
    bytes: u64,
    messages: u64,
    done: bool,
    hasher: blake3::Hasher,
    complete: bool,
}

impl McapMessages {
    /// Opens a file for streaming.
    pub fn open(path: &Path) -> Result<McapMessages> {
        require_seekable(path)?;
        let file = File::open(path).map_err(|source| McapError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Ok(Self::from_reader(path, file))
    }

    /// Streams a recording from any reader (a pipe, bytes in memory); `path` names it in
    /// errors.
    pub fn from_reader(path: &Path, file: impl Read + Send + 'static) -> McapMessages {
        let options = LinearReaderOptions::default()
            .with_emit_chunks(true)
            .with_record_length_limit(RECORD_LIMIT);
        McapMessages {
            path: path.to_path_buf(),
            file: Box::new(file),
            reader: LinearReader::new_with_options(options),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            pending: Default::default(),
            chunks: 0,
            bytes: 0,
            messages: 0,
            done: false,
            hasher: blake3::Hasher::new(),
            complete: false,
        }
    }

    fn path_str(&self) -> String {
        self.path.display().to_string()
    }

    /// The content identity of the file, once it was read to its end without a fatal error.
    pub fn identity(&self) -> Option<String> {
        self.complete
            .then(|| larc_io::tables::identity(self.hasher.finalize()))
    }

    /// Bytes read so far.
    pub fn bytes_read(&self) -> u64 {
        self.bytes
    }

    /// Channels seen so far.
    pub fn channels(&self) -> impl Iterator<Item = &Arc<ChannelInfo>> {
        self.channels.values()
    }

    fn malformed(&self, problem: impl std::fmt::Display) -> McapError {
        McapError::Malformed {
            path: self.path_str(),
            at: self.bytes,
            problem: problem.to_string(),
        }
    }

    /// Handles one record of the data section (top level or inside a chunk).
    fn take_record(&mut self, record: Record<'_>) -> Result<()> {
        match record {
            Record::Schema { header, data } => {
                self.schemas.insert(
                    header.id,
                    (header.name, header.encoding, Arc::new(data.into_owned())),
                );
            }
            Record::Channel(ch) => {
                let (name, encoding, data) = if ch.schema_id == 0 {
                    (String::new(), String::new(), Arc::new(Vec::new()))
                } else {
                    self.schemas.get(&ch.schema_id).cloned().ok_or_else(|| {
                        self.malformed(format!(
                            "channel `{}` refers to schema {} which was not defined before it",
                            ch.topic, ch.schema_id
                        ))
                    })?
                };
                self.channels.insert(
                    ch.id,
                    Arc::new(ChannelInfo {
                        id: ch.id,
                        topic: ch.topic,
                        message_encoding: ch.message_encoding,
                        schema_name: name,
                        schema_encoding: encoding,
                        schema_data: data,
                    }),
                );
            }
            Record::Message { header, data } => {
                let channel = self
                    .channels
                    .get(&header.channel_id)
                    .cloned()
                    .ok_or_else(|| {
                        self.malformed(format!(
                            "message refers to channel {} which was not defined before it",
                            header.channel_id
                        ))
                    })?;
                self.messages += 1;
                self.pending.push_back(RawMessage {
                    channel,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data: data.into_owned(),
                });
            }
            Record::Chunk { header, data } => {
                self.chunks += 1;
                let chunk = self.chunks - 1;
                let (path, offset) = (self.path_str(), self.bytes);
                let bad = |problem: String| McapError::BadChunk {
                    path: path.clone(),
                    chunk,
                    offset,
                    problem,
                    start_ns: header.message_start_time,
                    end_ns: header.message_end_time,
                };
                let content = decompress(&header.compression, &data, header.uncompressed_size)
                    .map_err(bad)?;
                if header.uncompressed_crc != 0 {
                    let calculated = crc32fast_hash(&content);
                    if calculated != header.uncompressed_crc {
                        return Err(bad(format!(
                            "CRC of its content is {calculated:08x}, the chunk says {:08x}",
                            header.uncompressed_crc
                        )));
                    }
                }
                // Parse every record first so that a damaged chunk yields none of its messages.
                let before = self.pending.len();
                let mut rest = &content[..];
                while !rest.is_empty() {
                    let Some((&[opcode], after)) = rest.split_first_chunk::<1>() else {
                        break;
                    };
                    let Some((len, after)) = after.split_first_chunk::<8>() else {
                        self.pending.truncate(before);
                        return Err(bad("it ends inside a record header".to_owned()));
                    };
                    let len = u64::from_le_bytes(*len);
                    if len > after.len() as u64 {
                        self.pending.truncate(before);
                        return Err(bad(format!(
                            "a record declares {len} bytes but only {} remain",
                            after.len()
                        )));
                    }
                    let (body, after) = after.split_at(len as usize);
                    if let Err(problem) = check_record(opcode, body) {
                        self.pending.truncate(before);
                        return Err(bad(problem));
                    }
                    match mcap::parse_record(opcode, body) {
                        Ok(record) => {
                            if let Err(e) = self.take_record(record) {
                                self.pending.truncate(before);
                                return Err(e);
                            }
                        }
                        Err(e) => {
                            self.pending.truncate(before);
                            return Err(bad(format!(
                                "record with opcode {opcode:#04x} does not parse: {e}"
                            )));
                        }
                    }
                    rest = after;
                }
            }
            Record::DataEnd(_) => {}
            _ => {}
        }
        Ok(())
    }

    /// The next message, or an error. After a skippable error ([`McapError::is_skippable`])
    /// reading can go on; after any other error the iterator ends.
    pub fn next_message(&mut self) -> Option<Result<RawMessage>> {
        loop {
            if let Some(m) = self.pending.pop_front() {
                return Some(Ok(m));
            }
            if self.done {
                return None;
            }
            let event = match self.reader.next_event() {
                None => {
                    self.done = true;
                    self.complete = true;
                    return None;
                }
                Some(Err(mcap::McapError::UnexpectedEof)) => {
                    self.done = true;
                    return Some(Err(McapError::Truncated {
                        path: self.path_str(),
                        at: self.bytes,
                        messages: self.messages,
                    }));
                }
                Some(Err(e)) => {
                    self.done = true;
                    return Some(Err(self.malformed(e)));
                }
                Some(Ok(event)) => event,
            };
            match event {
                LinearReadEvent::ReadRequest(need) => {
                    // In pieces: `mcap` grows its buffer (zeroed) to what is asked, and a
                    // corrupt record length asks for up to RECORD_LIMIT; reading a piece at a
                    // time grows it only as far as the file really goes (found by fuzzing).
                    let buf = self.reader.insert(need.min(READ_PIECE));
                    match self.file.read(buf) {
                        Ok(n) => {
                            self.hasher.update(&buf[..n]);
                            self.reader.notify_read(n);
                            self.bytes += n as u64;
                        }
                        Err(source) => {
                            self.done = true;
                            return Some(Err(McapError::Io {
                                path: self.path.display().to_string(),
                                source,
                            }));
                        }
                    }
                }
                LinearReadEvent::Record { opcode, data } => {
                    // The summary section repeats schemas and channels and indexes what came
                    // before; it is read (so the file is hashed whole) but adds nothing.
                    if opcode == op::FOOTER || opcode == op::DATA_END {
                        continue;
                    }
                    if let Err(problem) = check_record(opcode, data) {
                        self.done = true;
                        return Some(Err(self.malformed(problem)));
                    }
                    let record = match mcap::parse_record(opcode, data) {
                        Ok(r) => r.into_owned(),
                        Err(e) => {
                            self.done = true;
                            return Some(Err(
                                self.malformed(format!("record with opcode {opcode:#04x}: {e}"))
                            ));
                        }
                    };
                    if let Err(e) = self.take_record(record) {
                        if !e.is_skippable() {
                            self.done = true;
                        }
                        return Some(Err(e));
                    }
                }
            }
        }
    }
}

/// A Chunk Index's `message_index_offsets` entry: channel id (u16), offset (u64).
const MESSAGE_INDEX_OFFSET_ENTRY: u64 = 10;

/// A cursor over one record's body that checks every declared length against what is left.
struct RecordWalk<'a> {
    body: &'a [u8],
    pos: usize,
    opcode: u8,
}

impl RecordWalk<'_> {
    /// Steps over `n` bytes of field `what`.
    fn skip(&mut self, n: u64, what: &str) -> std::result::Result<(), String> {
        let left = (self.body.len() - self.pos) as u64;
        if n > left {
            return Err(format!(
                "record with opcode {:#04x}: `{what}` declares {n} bytes but only {left} remain in the record",
                self.opcode
            ));
        }
        self.pos += n as usize;
        Ok(())
    }
    /// A little-endian integer of `n` ≤ 8 bytes.
    fn int(&mut self, n: usize, what: &str) -> std::result::Result<u64, String> {
        let start = self.pos;
        self.skip(n.min(8) as u64, what)?;
        let n = n.min(8);
        let mut v = [0u8; 8];
        v[..n].copy_from_slice(&self.body[start..start + n]);
        Ok(u64::from_le_bytes(v))
    }
    /// Bytes after a little-endian length of `width` bytes.
    fn prefixed(&mut self, width: usize, what: &str) -> std::result::Result<u64, String> {
        let len = self.int(width, what)?;
        self.skip(len, what)?;
        Ok(len)
    }
    /// A string: its bytes after a u32 length.
    fn string(&mut self, what: &str) -> std::result::Result<(), String> {
        self.prefixed(4, what).map(drop)
    }
    /// A map of fixed-size entries after its byte length. `mcap` reads whole entries until
    /// the length is used up, so a length that is not a multiple of an entry overran into
    /// the fields after it and met a stray length there (found by fuzzing).
    fn int_map(&mut self, entry: u64, what: &str) -> std::result::Result<(), String> {
        let len = self.prefixed(4, what)?;
        if len % entry != 0 {
            return Err(format!(
                "record with opcode {:#04x}: `{what}` declares {len} bytes, not a whole number of {entry}-byte entries",
                self.opcode
            ));
        }
        Ok(())
    }
    /// A map of strings to strings after its byte length.
    fn string_map(&mut self, what: &str) -> std::result::Result<(), String> {
        let len = self.int(4, what)?;
        let end = self.pos;
        self.skip(len, what)?;
        let (end, stop) = (end, self.pos);
        let mut inner = RecordWalk {
            body: &self.body[..stop],
            pos: end,
            opcode: self.opcode,
        };
        while inner.pos < stop {
            inner.string(what)?;
            inner.string(what)?;
        }
        Ok(())
    }
}

/// Checks that every length inside a record fits in the record before `mcap` parses it.
///
/// `mcap` reads strings with `binrw`, which reserves a string's declared length (up to 4 GiB)
/// before reading it, so one corrupt length in a small record asked for gigabytes (found by
/// the `mcap_source` fuzz target); an attachment shorter than its header made it index out of
/// bounds. Walking the record's layout here, without allocating, turns both into a
/// [`McapError::Malformed`] naming the field.
pub fn check_record(opcode: u8, body: &[u8]) -> std::result::Result<(), String> {
    let mut w = RecordWalk {
        body,
        pos: 0,
        opcode,
    };
    match opcode {
        op::HEADER => {
            w.string("profile")?;
            w.string("library")
        }
        op::SCHEMA => {
            w.skip(2, "id")?;
            w.string("name")?;
            w.string("encoding")?;
            w.prefixed(4, "data").map(drop)
        }
        op::CHANNEL => {
            w.skip(4, "id")?;
            w.string("topic")?;
            w.string("message_encoding")?;
            w.string_map("metadata")
        }
        op::CHUNK => {
            w.skip(28, "chunk header")?;
            w.string("compression")?;
            let len = w.int(8, "compressed_size")?;
            w.skip(len, "records")
        }
        op::CHUNK_INDEX => {
            w.skip(32, "chunk index")?;
            w.int_map(MESSAGE_INDEX_OFFSET_ENTRY, "message_index_offsets")?;
            w.skip(8, "message_index_length")?;
            w.string("compression")
        }
        op::ATTACHMENT => {
            w.skip(16, "times")?;
            w.string("name")?;
            w.string("media_type")?;
            w.prefixed(8, "data")?;
            w.skip(4, "crc")
        }
        op::ATTACHMENT_INDEX => {
            w.skip(40, "attachment index")?;
            w.string("name")?;
            w.string("media_type")
        }
        op::METADATA => {
            w.string("name")?;
            w.string_map("metadata")
        }
        op::METADATA_INDEX => {
            w.skip(16, "metadata index")?;
            w.string("name")
        }
        _ => Ok(()),
    }
}

fn crc32fast_hash(data: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(data);
    h.finalize()
}

fn decompress(
    compression: &str,
    data: &[u8],
    uncompressed: u64,
) -> std::result::Result<Vec<u8>, String> {
    let size = usize::try_from(uncompressed)
        .ok()
        .filter(|&n| n <= RECORD_LIMIT)
        .ok_or_else(|| format!("it claims {uncompressed} uncompressed bytes, more than the {RECORD_LIMIT}-byte limit"))?;
    // The output grows with what really decompresses, up to the declared size: a corrupt
    // size cannot make larc allocate it up front (found by fuzzing). Chunks are usually a few
    // MB, within the first allocation.
    let mut out = Vec::with_capacity(size.min(16 << 20));
    match compression {
        "" => out.extend_from_slice(data),
        "zstd" => {
            let decoder =
                zstd::stream::read::Decoder::with_buffer(data).map_err(|e| format!("zstd: {e}"))?;
            decoder
                .take(size as u64 + 1)
                .read_to_end(&mut out)
                .map_err(|e| format!("zstd: {e}"))?;
        }
        "lz4" => {
            let decoder = lz4::Decoder::new(data).map_err(|e| format!("lz4: {e}"))?;
            decoder
                .take(size as u64 + 1)
                .read_to_end(&mut out)
                .map_err(|e| format!("lz4: {e}"))?;
        }
        other => {
            return Err(format!(
                "unsupported chunk compression `{other}` (larc reads zstd, lz4 and none)"
            ));
        }
    };
    if out.len() != size {
        return Err(format!(
            "it decompresses to {} bytes, the chunk says {size}",
            out.len()
        ));
    }
    Ok(out)
}

/// What `larc inspect` shows of an MCAP file.
#[derive(Clone, Debug, serde::Serialize)]
pub struct McapSummary {
    pub path: String,
    pub bytes: u64,
    /// Whether the file has a summary section (an index); files cut short do not.
    pub indexed: bool,
    pub messages: u64,
    pub start_ns: Option<u64>,
    pub end_ns: Option<u64>,
    /// Chunk count by compression (`none` for uncompressed).
    pub chunks: BTreeMap<String, u64>,
    pub channels: Vec<ChannelSummary>,
    /// Damage found while scanning a file without an index.
    pub problems: Vec<String>,
}

/// One channel in [`McapSummary`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct ChannelSummary {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub schema: String,
    pub schema_encoding: String,
    pub messages: u64,
    /// How larc reads it: the image schema, or why not.
    pub larc: String,
}

fn describe_channel(c: &ChannelInfo) -> String {
    match larc_decode::ImageSchema::recognise(
        &c.schema_name,
        &c.schema_encoding,
        &c.schema_data,
        &c.message_encoding,
    ) {
        Ok(Some(s)) => format!("image ({})", s.name()),
        Ok(None) => "not an image topic".to_owned(),
        Err(e) => format!("unreadable image topic: {e}"),
    }
}

/// Whether every record of the summary section passes [`check_record`] (`mcap`'s summary
/// reader parses them without that check). `true` when there is no footer to go by: the summary
/// reader then finds that out itself.
fn summary_records_fit(file: &mut File, size: u64) -> io::Result<bool> {
    // Footer record (opcode, length 20, summary start, summary offset start, CRC), then magic.
    const TAIL: u64 = 1 + 8 + 20 + 8;
    if size < TAIL + 8 {
        return Ok(true);
    }
    let mut tail = [0u8; TAIL as usize];
    file.seek(io::SeekFrom::Start(size - TAIL))?;
    file.read_exact(&mut tail)?;
    if tail[0] != op::FOOTER {
        return Ok(true);
    }
    let summary_start = u64::from_le_bytes(tail[9..17].try_into().unwrap_or([0; 8]));
    if summary_start == 0 {
        return Ok(true);
    }
    let end = size - TAIL;
    if summary_start > end {
        return Ok(false);
    }
    let mut reader = io::BufReader::new(&mut *file);
    reader.seek(io::SeekFrom::Start(summary_start))?;
    let mut at = summary_start;
    while at < end {
        let mut head = [0u8; 9];
        if end - at < 9 || reader.read_exact(&mut head).is_err() {
            return Ok(false);
        }
        let len = u64::from_le_bytes(head[1..9].try_into().unwrap_or([0; 8]));
        if len > end - at - 9 || len > RECORD_LIMIT as u64 {
            return Ok(false);
        }
        let mut body = vec![0u8; len as usize];
        reader.read_exact(&mut body)?;
        if check_record(head[0], &body).is_err() {
            return Ok(false);
        }
        at += 9 + len;
    }
    file.seek(io::SeekFrom::Start(0))?;
    Ok(true)
}

/// Reads the summary section if the file has one.
fn read_summary(path: &Path) -> Result<Option<mcap::Summary>> {
    let io = |source| McapError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut file = File::open(path).map_err(io)?;
    let size = file.metadata().map_err(io)?.len();
    if !summary_records_fit(&mut file, size).map_err(io)? {
        return Ok(None);
    }
    let mut reader = SummaryReader::new_with_options(
        mcap::sans_io::SummaryReaderOptions::default()
            .with_file_size(size)
            .with_record_length_limit(RECORD_LIMIT),
    );
    while let Some(event) = reader.next_event() {
        match event {
            Ok(SummaryReadEvent::ReadRequest(need)) => {
                let n = file.read(reader.insert(need)).map_err(io)?;
                reader.notify_read(n);
            }
            Ok(SummaryReadEvent::SeekRequest(to)) => {
                let pos = file.seek(to).map_err(io)?;
                reader.notify_seeked(pos);
            }
            // No footer or a broken summary: fall back to scanning the data section.
            Err(_) => return Ok(None),
        }
    }
    Ok(reader.finish())
}

/// Describes a file: channels, schemas, encodings, message counts and time range. Uses the
/// summary when there is one, else scans the messages.
pub fn summarize(path: &Path) -> Result<McapSummary> {
    require_seekable(path)?;
    let bytes = std::fs::metadata(path)
        .map_err(|source| McapError::Io {
            path: path.display().to_string(),
            source,
        })?
        .len();
    if let Some(summary) = read_summary(path)?
        && !summary.channels.is_empty()
    {
        let counts = summary
            .stats
            .as_ref()
            .map(|s| s.channel_message_counts.clone())
            .unwrap_or_default();
        let mut chunks = BTreeMap::new();
        for c in &summary.chunk_indexes {
            let name = if c.compression.is_empty() {
                "none".to_owned()
            } else {
                c.compression.clone()
            };
            *chunks.entry(name).or_insert(0) += 1;
        }
        let mut channels: Vec<ChannelSummary> = summary
            .channels
            .values()
            .map(|ch| {
                let (name, encoding, data) = ch
                    .schema
                    .as_ref()
                    .map(|s| (s.name.clone(), s.encoding.clone(), s.data.to_vec()))
                    .unwrap_or_default();
                let info = ChannelInfo {
                    id: ch.id,
                    topic: ch.topic.clone(),
                    message_encoding: ch.message_encoding.clone(),
                    schema_name: name,
                    schema_encoding: encoding,
                    schema_data: Arc::new(data),
                };
                ChannelSummary {
                    id: ch.id,
                    topic: ch.topic.clone(),
                    message_encoding: ch.message_encoding.clone(),
                    schema: info.schema_name.clone(),
                    schema_encoding: info.schema_encoding.clone(),
                    messages: counts.get(&ch.id).copied().unwrap_or(0),
                    larc: describe_channel(&info),
                }
            })
            .collect();
        channels.sort_by_key(|c| c.id);
        let stats = summary.stats.as_ref();
        return Ok(McapSummary {
            path: path.display().to_string(),
            bytes,
            indexed: true,
            messages: stats.map(|s| s.message_count).unwrap_or(0),
            start_ns: stats.map(|s| s.message_start_time),
            end_ns: stats.map(|s| s.message_end_time),
            chunks,
            channels,
            problems: Vec::new(),
        });
    }
    // No index: count by reading every message.
    let mut reader = McapMessages::open(path)?;
    let mut counts: BTreeMap<u16, u64> = BTreeMap::new();
    let (mut start, mut end) = (None::<u64>, None::<u64>);
    let mut problems = Vec::new();
    let mut messages = 0;
    while let Some(m) = reader.next_message() {
        match m {
            Ok(m) => {
                messages += 1;
                *counts.entry(m.channel.id).or_insert(0) += 1;
                start = Some(start.map_or(m.log_time, |s| s.min(m.log_time)));
                end = Some(end.map_or(m.log_time, |e| e.max(m.log_time)));
            }
            Err(e) => problems.push(e.to_string()),
        }
    }
    let mut channels: Vec<ChannelSummary> = reader
        .channels()
        .map(|c| ChannelSummary {
            id: c.id,
            topic: c.topic.clone(),
            message_encoding: c.message_encoding.clone(),
            schema: c.schema_name.clone(),
            schema_encoding: c.schema_encoding.clone(),
            messages: counts.get(&c.id).copied().unwrap_or(0),
            larc: describe_channel(c),
        })
        .collect();
    channels.sort_by_key(|c| c.id);
    Ok(McapSummary {
        path: path.display().to_string(),
        bytes,
        indexed: false,
        messages,
        start_ns: start,
        end_ns: end,
        chunks: BTreeMap::from([("unknown (no index)".to_owned(), reader.chunks)]),
        channels,
        problems,
    })
}

/// Refuses an input that is not a regular file (a pipe such as `<(cat rec.mcap)`, a FIFO, a
/// device): opening it again, or reading its summary at the end, would read other bytes or
/// none, and the user would be told the recording has no image topics.
pub fn require_seekable(path: &Path) -> Result<()> {
    let meta = std::fs::metadata(path).map_err(|source| McapError::Io {
        path: path.display().to_string(),
        source,
    })?;
    if meta.is_file() {
        Ok(())
    } else {
        Err(McapError::NotSeekable {
            path: path.display().to_string(),
        })
    }
}

/// Whether a file starts with the MCAP magic.
pub fn is_mcap(path: &Path) -> bool {
    let mut magic = [0u8; 8];
    File::open(path)
        .and_then(|mut f| f.read_exact(&mut magic))
        .map(|_| &magic == b"\x89MCAP0\r\n")
        .unwrap_or(false)
}
