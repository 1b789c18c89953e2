//! Reading flexlab sessions: a streaming [`SessionReader`] built on mcap's sans-io
//! `LinearReader`, and [`read_session`] that loads a whole file.
//!
//! The reader goes through the file front to back and needs no summary, so it reads a file
//! whose recorder was killed. Each chunk is decompressed, CRC-checked and parsed as a whole
//! before any of its messages is yielded: a damaged chunk yields nothing. One message that
//! does not decode (its payload's stamp is not protobuf, or its channel id was never
//! defined) is not damage to the chunk: it is skipped and counted
//! ([`SessionReader::bad_messages`]), and every other message of its chunk is yielded — one
//! bad message never costs the genuine ones around it. Errors name the
//! file, the channel, the message number and the byte offset of the record; nothing in the
//! file can make the reader panic or allocate more than the file's size (plus one chunk's
//! declared size, capped at [`MAX_CHUNK_BYTES`]).
//!
//! Foreign content is not damage either. A channel that is not flexlab's — another schema
//! or encoding (a ROS 2 bag's `ros2msg`/`cdr`, a JSON annotation channel), no schema at
//! all (schema id 0), or a key outside `flexlab/<rig-id>/…` — is listed
//! ([`SessionReader::foreign_channels`], with why it is foreign and how many messages it
//! holds) and its messages are skipped: [`SessionReader::next_view`] and the iterator
//! yield flexlab's messages only. [`SessionReader::next_any`] yields the foreign ones too,
//! for a tool that copies a file whole (`recover`).
//!
//! The metadata records a front-to-back reader has met so far are
//! [`SessionReader::metadata`]; [`SessionReader::all_metadata`] finds every one in the file
//! wherever it is (after the first data message, too), from the summary's metadata index
//! when the file has one, otherwise by a pass over the top-level records that does not
//! decompress the chunks (constant memory).
//!
//! Two ways to consume it: [`SessionReader::next_view`] lends each message as a
//! [`MessageView`] borrowing the decompressed chunk (no copy, no allocation per message:
//! the replay's hot path), and the [`Iterator`] yields owned [`RecordedMessage`]s.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;
use std::sync::Arc;

use flexlab_schemas::{peek_stamp, FlexlabMessage, Topic, ENCODING};
use mcap::records::{op, Metadata, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::foreign::ForeignChannel;
use crate::gaps::ChannelGaps;
use crate::metadata;

/// Bytes asked of the source at a time (at least).
const READ_AHEAD: usize = 1 << 20;

/// Largest chunk (uncompressed) or record the reader accepts: 256 MiB.
pub const MAX_CHUNK_BYTES: u64 = 256 * 1024 * 1024;

/// How many skipped messages [`SessionReader::bad_messages`] keeps the errors of (all are
/// counted).
pub const MAX_BAD_KEPT: usize = 100;

/// Where in a file something is.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Location {
    /// Byte offset of the top-level record (a chunk, or a record outside chunks).
    pub offset: u64,
    /// Number of that top-level record (0 = the header).
    pub record: u64,
    /// Chunk number, when inside / about a chunk.
    pub chunk: Option<u64>,
    /// Record number inside the chunk.
    pub chunk_record: Option<u64>,
    /// The channel concerned.
    pub channel: Option<String>,
    /// The message number in the file (0-based, file order).
    pub message: Option<u64>,
    /// For a damaged chunk: the channels whose messages it holds (best effort).
    pub channels: Vec<String>,
    /// For a damaged chunk: how many messages it holds (best effort).
    pub messages: Option<u64>,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(c) = &self.channel {
            write!(f, "channel {c}, ")?;
        }
        if let Some(m) = self.message {
            write!(f, "message {m}, ")?;
        }
        match (self.chunk, self.chunk_record) {
            (Some(chunk), Some(r)) => write!(
                f,
                "record {r} of chunk {chunk} (file record {}) at byte {}",
                self.record, self.offset
            )?,
            (Some(chunk), None) => write!(
                f,
                "chunk {chunk} (file record {}) at byte {}",
                self.record, self.offset
            )?,
            _ => write!(f, "record {} at byte {}", self.record, self.offset)?,
        }
        if !self.channels.is_empty() {
            write!(
                f,
                " ({} messages on {})",
                self.messages.unwrap_or(0),
                self.channels.join(", ")
            )?;
        }
        Ok(())
    }
}

/// Why a session file cannot be read (every variant names the file).
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: not an MCAP file (bad magic)")]
    NotMcap { file: String },
    #[error("{file}: a folder, not a session file (pass the files in it, e.g. {file}/*.mcap)")]
    Folder { file: String },
    #[error("{file}: truncated at byte {file_len}: {what} ({location}) is incomplete")]
    Truncated {
        file: String,
        location: Box<Location>,
        file_len: u64,
        what: String,
    },
    #[error("{file}: {location}: {what}")]
    Corrupt {
        file: String,
        location: Box<Location>,
        what: String,
    },
    #[error("{file}: {location}: unknown schema `{schema}` (encoding `{encoding}`); flexlab reads protobuf `flexlab.*` schemas on flexlab/<rig-id>/… keys")]
    UnknownSchema {
        file: String,
        location: Box<Location>,
        schema: String,
        encoding: String,
    },
    #[error("{file}: {location}: message on unknown channel id {channel_id}")]
    UnknownChannel {
        file: String,
        location: Box<Location>,
        channel_id: u16,
    },
    #[error("{file}: metadata `{name}`, entry `{key}`: {what}")]
    Metadata {
        file: String,
        name: String,
        key: String,
        what: String,
    },
}

impl ReadError {
    /// Where the problem is, when it is in the file.
    pub fn location(&self) -> Option<&Location> {
        match self {
            ReadError::Truncated { location, .. }
            | ReadError::Corrupt { location, .. }
            | ReadError::UnknownSchema { location, .. }
            | ReadError::UnknownChannel { location, .. } => Some(location.as_ref()),
            _ => None,
        }
    }
}

/// A channel of the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// MCAP channel id.
    pub id: u16,
    /// `flexlab/<rig-id>/<topic>`.
    pub key: String,
    pub topic: Topic,
    pub rig_id: String,
    /// Schema name (`flexlab.…`).
    pub schema: String,
    /// Channel metadata.
    pub metadata: BTreeMap<String, String>,
}

/// One message of a foreign channel, lent by [`SessionReader::next_any`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForeignView<'a> {
    pub channel: &'a ForeignChannel,
    /// MCAP sequence.
    pub sequence: u32,
    /// MCAP `publish_time` (ns).
    pub publish_time_ns: u64,
    /// MCAP `log_time` (ns).
    pub log_time_ns: u64,
    /// The payload, as written.
    pub payload: &'a [u8],
    /// Message number in the file (0-based, file order).
    pub number: u64,
}

/// A message of either kind, lent by [`SessionReader::next_any`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AnyMessage<'a> {
    /// On a flexlab channel.
    Flexlab(MessageView<'a>),
    /// On a foreign channel.
    Foreign(ForeignView<'a>),
}

/// One message as recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedMessage {
    pub channel: Arc<ChannelInfo>,
    /// MCAP sequence (per-channel counter).
    pub sequence: u32,
    /// Rig sample index (from the payload).
    pub index: u64,
    /// Sample time (ns) = MCAP `publish_time`.
    pub time_ns: u64,
    /// Receive time (ns) = MCAP `log_time`.
    pub log_time_ns: u64,
    /// The encoded protobuf.
    pub payload: Vec<u8>,
    /// Message number in the file (0-based, file order).
    pub number: u64,
}

impl RecordedMessage {
    /// A view of this message, as [`SessionReader::next_view`] lends them.
    pub fn view(&self) -> MessageView<'_> {
        let lead = peek_stamp(&self.payload).map_or(0, |s| s.lead);
        MessageView {
            channel: &self.channel,
            sequence: self.sequence,
            index: self.index,
            time_ns: self.time_ns,
            log_time_ns: self.log_time_ns,
            payload: &self.payload,
            body: self.payload.get(lead..).unwrap_or_default(),
            number: self.number,
        }
    }

    /// The topic.
    pub fn topic(&self) -> Topic {
        self.channel.topic
    }

    /// Decode the payload.
    pub fn decode<M: prost::Message + Default>(&self) -> Result<M, prost::DecodeError> {
        M::decode(self.payload.as_slice())
    }
}

/// One message lent by [`SessionReader::next_view`]: the payload borrows the reader's
/// decompressed chunk and is valid until the next call.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MessageView<'a> {
    pub channel: &'a Arc<ChannelInfo>,
    /// MCAP sequence (per-channel counter).
    pub sequence: u32,
    /// Rig sample index (from the payload).
    pub index: u64,
    /// Sample time (ns) = MCAP `publish_time`.
    pub time_ns: u64,
    /// Receive time (ns) = MCAP `log_time`.
    pub log_time_ns: u64,
    /// The encoded protobuf.
    pub payload: &'a [u8],
    /// The payload without the stamp fields it starts with (`index`, `time_ns`, already
    /// read into `index` and `time_ns`): what a decoder needs for the rest.
    pub body: &'a [u8],
    /// Message number in the file (0-based, file order).
    pub number: u64,
}

impl MessageView<'_> {
    /// The topic.
    pub fn topic(&self) -> Topic {
        self.channel.topic
    }

    /// An owned copy.
    pub fn to_owned(&self) -> RecordedMessage {
        RecordedMessage {
            channel: self.channel.clone(),
            sequence: self.sequence,
            index: self.index,
            time_ns: self.time_ns,
            log_time_ns: self.log_time_ns,
            payload: self.payload.to_vec(),
            number: self.number,
        }
    }
}

/// A validated message of the current buffer (offsets into it).
#[derive(Debug, Clone, Copy)]
struct ViewMeta {
    /// Index into `channel_order` (into `foreign` when `foreign`).
    channel: usize,
    /// On a foreign channel (lent by `next_any` only).
    foreign: bool,
    sequence: u32,
    index: u64,
    time_ns: u64,
    log_time_ns: u64,
    start: usize,
    /// Where the body starts (after the leading stamp fields).
    body: usize,
    end: usize,
    number: u64,
}

struct SchemaInfo {
    name: String,
    encoding: String,
    data: Vec<u8>,
}

/// Everything but the sans-io reader (so both can be borrowed at once).
struct State {
    file: String,
    file_len: Option<u64>,
    skip_damaged_chunks: bool,
    /// Offset of the next top-level record.
    offset: u64,
    /// Number of the next top-level record.
    record: u64,
    /// End of the last top-level record handled without error.
    good_until: u64,
    chunks: u64,
    messages: u64,
    in_summary: bool,
    finished: bool,
    schemas: HashMap<u16, SchemaInfo>,
    channel_order: Vec<Arc<ChannelInfo>>,
    metadata: Vec<Metadata>,
    /// Channel id → index into `channel_order` (the per-message lookup).
    by_id: Vec<Option<usize>>,
    /// Channels that are not flexlab's, and channel id → index into it.
    foreign: Vec<ForeignChannel>,
    foreign_by_id: HashMap<u16, usize>,
    foreign_messages: u64,
    /// Lend foreign messages too (`next_any`); otherwise they are only counted.
    keep_foreign: bool,
    /// The decompressed records of the current chunk (or a copied top-level message),
    /// reused from chunk to chunk.
    buf: Vec<u8>,
    /// Its messages, all validated before the first is lent; `next` is the next to lend.
    views: Vec<ViewMeta>,
    next: usize,
    damaged: Vec<ReadError>,
    /// Messages skipped because they do not decode (the first [`MAX_BAD_KEPT`]), and how
    /// many there were in all.
    bad: Vec<ReadError>,
    bad_count: u64,
    /// One zstd context for every chunk (creating one per chunk costs more than the
    /// decompression of a small chunk).
    zstd: Option<zstd::bulk::Decompressor<'static>>,
}

/// Streams the messages of a session file, in file order (see the module doc).
pub struct SessionReader<R: Read + Seek = BufReader<File>> {
    src: R,
    lin: LinearReader,
    st: State,
    done: bool,
}

impl SessionReader<BufReader<File>> {
    /// Open a session file.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, ReadError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let io = |source| ReadError::Io {
            file: file.clone(),
            source,
        };
        let f = File::open(path).map_err(io)?;
        let meta = f.metadata().map_err(io)?;
        if meta.is_dir() {
            return Err(ReadError::Folder { file });
        }
        let len = meta.len();
        let mut r = Self::new(BufReader::with_capacity(1 << 16, f), file.clone());
        r.st.file_len = Some(len);
        Ok(r)
    }
}

impl<R: Read + Seek> SessionReader<R> {
    /// A reader over any stream positioned at the start of the file; `name` names it in
    /// errors.
    pub fn new(src: R, name: impl Into<String>) -> Self {
        let opts = LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_emit_chunks(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_record_length_limit(MAX_CHUNK_BYTES as usize);
        Self {
            src,
            lin: LinearReader::new_with_options(opts),
            st: State {
                file: name.into(),
                file_len: None,
                skip_damaged_chunks: false,
                offset: 8,
                record: 0,
                good_until: 0,
                chunks: 0,
                messages: 0,
                in_summary: false,
                finished: false,
                schemas: HashMap::new(),
                channel_order: Vec::new(),
                metadata: Vec::new(),
                by_id: Vec::new(),
                foreign: Vec::new(),
                foreign_by_id: HashMap::new(),
                foreign_messages: 0,
                keep_foreign: false,
                buf: Vec::new(),
                views: Vec::new(),
                next: 0,
                damaged: Vec::new(),
                bad: Vec::new(),
                bad_count: 0,
                zstd: None,
            },
            done: false,
        }
    }

    /// Skip a chunk that fails to decompress, its CRC or its parse (recording the error in
    /// [`SessionReader::damaged`]) instead of stopping there. The file's framing must be
    /// intact for this to help; a truncation still ends the reading.
    pub fn skip_damaged_chunks(mut self, skip: bool) -> Self {
        self.st.skip_damaged_chunks = skip;
        self
    }

    /// Lend the messages of foreign channels as well, through
    /// [`SessionReader::next_any`] (they are counted either way; [`SessionReader::next_view`]
    /// and the iterator never yield them).
    pub fn keep_foreign(mut self, keep: bool) -> Self {
        self.st.keep_foreign = keep;
        self
    }

    /// The channels met so far that are not flexlab's (module docs), each with why and how
    /// many messages were skipped on it.
    pub fn foreign_channels(&self) -> &[ForeignChannel] {
        &self.st.foreign
    }

    /// Messages on foreign channels read (and skipped) so far.
    pub fn foreign_message_count(&self) -> u64 {
        self.st.foreign_messages
    }

    /// Chunks skipped as damaged.
    pub fn damaged(&self) -> &[ReadError] {
        &self.st.damaged
    }

    /// Messages skipped so far because they do not decode (the first [`MAX_BAD_KEPT`]; each
    /// error names the channel, the message number and the record). The rest of their chunk
    /// was read.
    pub fn bad_messages(&self) -> &[ReadError] {
        &self.st.bad
    }

    /// How many messages were skipped so far because they do not decode.
    pub fn bad_message_count(&self) -> u64 {
        self.st.bad_count
    }

    /// The file name used in errors.
    pub fn file_name(&self) -> &str {
        &self.st.file
    }

    /// Byte offset up to which the file was read without error (end of the last good
    /// top-level record).
    pub fn good_until(&self) -> u64 {
        self.st.good_until
    }

    /// True once the summary and footer were read (the file was closed properly).
    pub fn finished(&self) -> bool {
        self.st.finished
    }

    /// Chunks read.
    pub fn chunks(&self) -> u64 {
        self.st.chunks
    }

    /// Metadata records read so far.
    pub fn metadata(&self) -> &[Metadata] {
        &self.st.metadata
    }

    /// Channels read so far, in the order the file defines them.
    pub fn channels(&self) -> &[Arc<ChannelInfo>] {
        &self.st.channel_order
    }

    /// Every metadata record of the file, in file order, wherever it is — also those after
    /// the first data message (a recorder started before the rig gets the rig's
    /// configuration late). From the summary's metadata index when the file has one;
    /// otherwise (a file whose recorder was killed) a pass over the top-level records that
    /// leaves the chunks compressed, stopping where the file stops being readable. Memory
    /// stays bounded by one record. The reading position is unchanged.
    pub fn all_metadata(&mut self) -> Result<Vec<Metadata>, ReadError> {
        let here = self.src.stream_position().map_err(|e| self.st.io(e))?;
        let found = match self.metadata_from_summary() {
            Some(md) => md,
            None => self.metadata_by_scan(),
        };
        self.src
            .seek(SeekFrom::Start(here))
            .map_err(|e| self.st.io(e))?;
        Ok(found)
    }

    /// The metadata records the summary's metadata index points at; `None` when the file
    /// has no (readable) summary or the summary indexes no metadata.
    fn metadata_from_summary(&mut self) -> Option<Vec<Metadata>> {
        const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
        const FOOTER: u64 = 1 + 8 + 20;
        let len = self.src.seek(SeekFrom::End(0)).ok()?;
        let footer_at = len.checked_sub(8 + FOOTER)?;
        let mut tail = [0u8; (FOOTER + 8) as usize];
        self.src.seek(SeekFrom::Start(footer_at)).ok()?;
        if read_up_to(&mut self.src, &mut tail).ok()? != tail.len()
            || &tail[FOOTER as usize..] != MAGIC
        {
            return None;
        }
        let Ok(Record::Footer(footer)) = parse_record(op::FOOTER, &tail[9..FOOTER as usize]) else {
            return None;
        };
        if tail[0] != op::FOOTER || footer.summary_start == 0 || footer.summary_start >= footer_at {
            return None;
        }
        let size = footer_at - footer.summary_start;
        if size > MAX_CHUNK_BYTES {
            return None;
        }
        let mut summary = vec![0u8; usize::try_from(size).ok()?];
        self.src.seek(SeekFrom::Start(footer.summary_start)).ok()?;
        if read_up_to(&mut self.src, &mut summary).ok()? != summary.len() {
            return None;
        }
        let mut places = Vec::new();
        let mut pos = 0;
        while let Some((opcode, (start, end), next)) = split_record(&summary, pos) {
            if opcode == op::METADATA_INDEX {
                let Ok(Record::MetadataIndex(ix)) = parse_record(opcode, &summary[start..end])
                else {
                    return None;
                };
                places.push((ix.offset, ix.length));
            }
            pos = next;
        }
        if places.is_empty() {
            return None;
        }
        places.sort_unstable();
        let mut out = Vec::with_capacity(places.len());
        let mut record = Vec::new();
        for (offset, length) in places {
            if !(9..=MAX_CHUNK_BYTES).contains(&length) || offset.checked_add(length)? > footer_at {
                return None;
            }
            record.resize(usize::try_from(length).ok()?, 0);
            self.src.seek(SeekFrom::Start(offset)).ok()?;
            if read_up_to(&mut self.src, &mut record).ok()? != record.len()
                || record[0] != op::METADATA
            {
                return None;
            }
            let Ok(Record::Metadata(m)) = parse_record(op::METADATA, &record[9..]) else {
                return None;
            };
            out.push(m);
        }
        Some(out)
    }

    /// The metadata records met by a front-to-back pass over the top-level records (the
    /// chunks are neither decompressed nor checked), up to where the file stops being
    /// readable.
    fn metadata_by_scan(&mut self) -> Vec<Metadata> {
        let mut out = Vec::new();
        let len = self.src.seek(SeekFrom::End(0)).ok();
        if self.src.seek(SeekFrom::Start(0)).is_err() {
            return out;
        }
        let opts = LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_emit_chunks(true)
            .with_record_length_limit(MAX_CHUNK_BYTES as usize);
        let mut lin = LinearReader::new_with_options(opts);
        let mut pos = 0u64;
        while let Some(Ok(event)) = lin.next_event() {
            match event {
                LinearReadEvent::ReadRequest(need) => {
                    let mut want = need.clamp(READ_AHEAD, 16 * READ_AHEAD);
                    if let Some(len) = len {
                        want = want.min(len.saturating_sub(pos) as usize);
                    }
                    let n = if want == 0 {
                        0
                    } else {
                        let buf = lin.insert(want);
                        read_up_to(&mut self.src, buf).unwrap_or_default()
                    };
                    pos = pos.saturating_add(n as u64);
                    lin.notify_read(n);
                    if n == 0 {
                        // The end of the file inside a record: the rest is not readable.
                        break;
                    }
                }
                LinearReadEvent::Record { opcode, data } => {
                    if opcode == op::DATA_END {
                        break;
                    }
                    push_metadata(&mut out, opcode, data);
                }
            }
        }
        out
    }

    fn read_more(&mut self, need: usize) -> Result<(), ReadError> {
        // Read ahead a large block: fewer system calls, and the reads bypass the small
        // `BufReader` buffer, so the bytes are copied once, straight into the reader's.
        let mut want = need.clamp(READ_AHEAD, 16 * READ_AHEAD);
        if let Some(len) = self.st.file_len {
            // Never buffer beyond the file's end, whatever length a record claims.
            let pos = self.src.stream_position().map_err(|e| self.st.io(e))?;
            want = want.min(len.saturating_sub(pos) as usize);
        }
        let n = if want == 0 {
            0
        } else {
            let buf = self.lin.insert(want);
            loop {
                match self.src.read(buf) {
                    Ok(n) => break n,
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                    Err(e) => return Err(self.st.io(e)),
                }
            }
        };
        self.lin.notify_read(n);
        Ok(())
    }

    /// Describe the record at the current offset for a truncation / framing error.
    fn describe_record_at(&mut self, offset: u64) -> String {
        let mut head = [0u8; 9];
        let got = self
            .src
            .seek(SeekFrom::Start(offset))
            .and_then(|_| read_up_to(&mut self.src, &mut head));
        match got {
            Ok(9) => {
                let len = u64::from_le_bytes([
                    head[1], head[2], head[3], head[4], head[5], head[6], head[7], head[8],
                ]);
                format!("{} record (declares {len} bytes)", opcode_name(head[0]))
            }
            Ok(0) if offset < 8 => "the magic".into(),
            Ok(n) if n > 0 => format!("{} record header", opcode_name(head[0])),
            _ => "the next record".into(),
        }
    }

    fn map_lin_error(&mut self, e: mcap::McapError) -> ReadError {
        let location = self.st.here();
        match e {
            mcap::McapError::BadMagic if self.st.record == 0 => ReadError::NotMcap {
                file: self.st.file.clone(),
            },
            mcap::McapError::UnexpectedEof => {
                let offset = self.st.offset;
                let mut location = location;
                let what = match (self.st.record, self.st.file_len) {
                    (0, Some(l)) if l < 8 => {
                        location.offset = 0;
                        "the magic".to_string()
                    }
                    (0, Some(8)) => "the header record".to_string(),
                    _ => self.describe_record_at(offset),
                };
                ReadError::Truncated {
                    file: self.st.file.clone(),
                    location: Box::new(location),
                    file_len: self.st.file_len.unwrap_or(0),
                    what,
                }
            }
            other => ReadError::Corrupt {
                file: self.st.file.clone(),
                location: Box::new(location),
                what: other.to_string(),
            },
        }
    }

    /// Make `st.views[st.next]` the next message: `Some(Ok(()))` when one is ready.
    #[inline]
    fn fill(&mut self) -> Option<Result<(), ReadError>> {
        if self.st.next < self.st.views.len() {
            return Some(Ok(()));
        }
        self.refill()
    }

    /// [`SessionReader::fill`] once the current chunk's messages are all lent: read on.
    #[inline(never)]
    fn refill(&mut self) -> Option<Result<(), ReadError>> {
        loop {
            if self.st.next < self.st.views.len() {
                return Some(Ok(()));
            }
            if self.done {
                return None;
            }
            let step = match self.lin.next_event() {
                None => {
                    self.done = true;
                    if self.st.record == 0 {
                        // Not even a header record: an empty or cut-short file.
                        let e = mcap::McapError::UnexpectedEof;
                        return Some(Err(self.map_lin_error(e)));
                    }
                    return None;
                }
                Some(Err(e)) => Err(e),
                Some(Ok(LinearReadEvent::ReadRequest(n))) => Ok(Some(n)),
                Some(Ok(LinearReadEvent::Record { opcode, data })) => {
                    match self.st.handle(opcode, data) {
                        Ok(()) => Ok(None),
                        Err(e) => {
                            self.done = true;
                            return Some(Err(e));
                        }
                    }
                }
            };
            match step {
                Ok(Some(n)) => {
                    if let Err(e) = self.read_more(n) {
                        self.done = true;
                        return Some(Err(e));
                    }
                }
                Ok(None) => {}
                Err(e) => {
                    self.done = true;
                    return Some(Err(self.map_lin_error(e)));
                }
            }
        }
    }

    /// The next message, lent without a copy (module docs); `None` at the end.
    ///
    /// Inlined: the view then stays in registers instead of being returned through
    /// memory (its fields are written narrow and read back wide: a store-forwarding stall
    /// on every message).
    #[inline]
    pub fn next_view(&mut self) -> Option<Result<MessageView<'_>, ReadError>> {
        loop {
            match self.fill()? {
                Ok(()) => {}
                Err(e) => return Some(Err(e)),
            }
            if !self.st.views[self.st.next].foreign {
                break;
            }
            // A foreign message (lent by `next_any` only).
            self.st.next += 1;
        }
        let st = &mut self.st;
        let m = st.views[st.next];
        st.next += 1;
        st.view(&m).map(Ok)
    }

    /// The next message of any channel, flexlab's or foreign (lent only when
    /// [`SessionReader::keep_foreign`] is on); `None` at the end.
    pub fn next_any(&mut self) -> Option<Result<AnyMessage<'_>, ReadError>> {
        match self.fill()? {
            Ok(()) => {}
            Err(e) => return Some(Err(e)),
        }
        let st = &mut self.st;
        let m = st.views[st.next];
        st.next += 1;
        if !m.foreign {
            return st.view(&m).map(|v| Ok(AnyMessage::Flexlab(v)));
        }
        Some(Ok(AnyMessage::Foreign(ForeignView {
            channel: st.foreign.get(m.channel)?,
            sequence: m.sequence,
            publish_time_ns: m.time_ns,
            log_time_ns: m.log_time_ns,
            payload: st.buf.get(m.start..m.end)?,
            number: m.number,
        })))
    }
}

impl<R: Read + Seek> Iterator for SessionReader<R> {
    type Item = Result<RecordedMessage, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        Some(self.next_view()?.map(|v| v.to_owned()))
    }
}

/// Keep `data` if it is a readable metadata record.
fn push_metadata(out: &mut Vec<Metadata>, opcode: u8, data: &[u8]) {
    if opcode == op::METADATA {
        if let Ok(Record::Metadata(m)) = parse_record(opcode, data) {
            out.push(m);
        }
    }
}

fn read_up_to<R: Read>(r: &mut R, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

fn opcode_name(op: u8) -> String {
    match op {
        op::HEADER => "header".into(),
        op::FOOTER => "footer".into(),
        op::SCHEMA => "schema".into(),
        op::CHANNEL => "channel".into(),
        op::MESSAGE => "message".into(),
        op::CHUNK => "chunk".into(),
        op::MESSAGE_INDEX => "message-index".into(),
        op::CHUNK_INDEX => "chunk-index".into(),
        op::ATTACHMENT => "attachment".into(),
        op::ATTACHMENT_INDEX => "attachment-index".into(),
        op::STATISTICS => "statistics".into(),
        op::METADATA => "metadata".into(),
        op::METADATA_INDEX => "metadata-index".into(),
        op::SUMMARY_OFFSET => "summary-offset".into(),
        op::DATA_END => "data-end".into(),
        other => format!("opcode {other:#04x}"),
    }
}

impl State {
    /// The view of a validated flexlab message of the buffer.
    #[inline]
    fn view(&self, m: &ViewMeta) -> Option<MessageView<'_>> {
        Some(MessageView {
            channel: self.channel_order.get(m.channel)?,
            sequence: m.sequence,
            index: m.index,
            time_ns: m.time_ns,
            log_time_ns: m.log_time_ns,
            payload: self.buf.get(m.start..m.end)?,
            body: self.buf.get(m.body..m.end)?,
            number: m.number,
        })
    }

    /// Keep a validated message: a flexlab one always, a foreign one when lent too.
    #[inline]
    fn keep(&mut self, m: ViewMeta) {
        if m.foreign {
            if let Some(c) = self.foreign.get_mut(m.channel) {
                c.messages = c.messages.saturating_add(1);
            }
            self.foreign_messages = self.foreign_messages.saturating_add(1);
            if !self.keep_foreign {
                return;
            }
        }
        self.views.push(m);
    }

    /// Where in `channel_order` the channel registered under `id` is.
    fn slot(&self, id: u16) -> Option<usize> {
        self.by_id.get(usize::from(id)).copied().flatten()
    }

    /// The channel registered under `id`.
    fn channel(&self, id: u16) -> Option<&Arc<ChannelInfo>> {
        self.channel_order.get(self.slot(id)?)
    }

    fn io(&self, source: std::io::Error) -> ReadError {
        ReadError::Io {
            file: self.file.clone(),
            source,
        }
    }

    fn here(&self) -> Location {
        Location {
            offset: self.offset,
            record: self.record,
            ..Default::default()
        }
    }

    fn corrupt(&self, location: Location, what: impl Into<String>) -> ReadError {
        ReadError::Corrupt {
            file: self.file.clone(),
            location: Box::new(location),
            what: what.into(),
        }
    }

    /// Handle one top-level record.
    fn handle(&mut self, opcode: u8, data: &[u8]) -> Result<(), ReadError> {
        let loc = self.here();
        let result = self.handle_inner(opcode, data, loc);
        self.offset += 9 + data.len() as u64;
        self.record += 1;
        match result {
            Ok(()) => {
                self.good_until = self.offset;
                Ok(())
            }
            // A foreign schema is not damage: it stops the reading even when skipping.
            Err(e)
                if opcode == op::CHUNK
                    && self.skip_damaged_chunks
                    && !matches!(e, ReadError::UnknownSchema { .. }) =>
            {
                self.damaged.push(e);
                self.good_until = self.offset;
                Ok(())
            }
            Err(e) => Err(e),
        }
    }

    fn handle_inner(&mut self, opcode: u8, data: &[u8], loc: Location) -> Result<(), ReadError> {
        if self.record == 0 && opcode != op::HEADER {
            return Err(self.corrupt(
                loc,
                format!("first record is {}, not a header", opcode_name(opcode)),
            ));
        }
        if opcode == op::CHUNK {
            let chunk_no = self.chunks;
            self.chunks += 1;
            let loc = Location {
                chunk: Some(chunk_no),
                ..loc
            };
            self.load_chunk(data, &loc)?;
            return Ok(());
        }
        if matches!(
            opcode,
            op::MESSAGE_INDEX
                | op::CHUNK_INDEX
                | op::ATTACHMENT_INDEX
                | op::METADATA_INDEX
                | op::STATISTICS
                | op::SUMMARY_OFFSET
        ) {
            // Indexes and statistics: a front-to-back reader needs none of them.
            return Ok(());
        }
        let record = parse_record(opcode, data).map_err(|e| self.corrupt(loc.clone(), e))?;
        match record {
            Record::DataEnd(_) => self.in_summary = true,
            Record::Footer(_) => self.finished = true,
            // The summary repeats schemas and channels; the data section had them.
            _ if self.in_summary => {}
            Record::Metadata(m) => self.metadata.push(m),
            Record::Schema { .. } | Record::Channel(_) => self.register(record, &loc)?,
            Record::Message { header, data } => {
                // Outside chunks: the message gets the buffer to itself.
                self.views.clear();
                self.next = 0;
                self.buf.clear();
                self.buf.extend_from_slice(&data);
                let number = self.messages;
                self.messages = self.messages.saturating_add(1);
                match self.message(
                    &MessageHead::from(&header),
                    (0, self.buf.len()),
                    || loc.clone(),
                    number,
                ) {
                    Ok(m) => self.keep(m),
                    Err(e) => self.skip_bad(e),
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn register(&mut self, record: Record<'_>, loc: &Location) -> Result<(), ReadError> {
        match record {
            Record::Schema { header, data } => {
                let info = SchemaInfo {
                    name: header.name,
                    encoding: header.encoding,
                    data: data.into_owned(),
                };
                if let Some(old) = self.schemas.get(&header.id) {
                    if old.name != info.name || old.encoding != info.encoding {
                        return Err(
                            self.corrupt(loc.clone(), format!("schema id {} redefined", header.id))
                        );
                    }
                    return Ok(());
                }
                self.schemas.insert(header.id, info);
            }
            Record::Channel(ch) => {
                let location = Location {
                    channel: Some(ch.topic.clone()),
                    ..loc.clone()
                };
                let (schema, encoding) = match self.schemas.get(&ch.schema_id) {
                    Some(s) => (s.name.clone(), s.encoding.clone()),
                    None => (String::new(), String::new()),
                };
                let topic = Topic::from_schema_name(&schema);
                let keyed = Topic::from_key(&ch.topic);
                let ok = encoding == ENCODING
                    && ch.message_encoding == ENCODING
                    && topic.is_some()
                    && keyed.map(|(_, t)| t) == topic;
                let (Some(topic), Some((rig_id, _)), true) = (topic, keyed, ok) else {
                    let why = if ch.schema_id == 0 {
                        "no schema (schema id 0)".to_string()
                    } else if !self.schemas.contains_key(&ch.schema_id) {
                        format!("schema id {} is not defined in the file", ch.schema_id)
                    } else if encoding != ENCODING || ch.message_encoding != ENCODING {
                        format!(
                            "schema `{schema}` is `{encoding}`, messages `{}`: flexlab reads \
                             `{ENCODING}`",
                            ch.message_encoding
                        )
                    } else if topic.is_none() {
                        format!("schema `{schema}` is not one of flexlab's")
                    } else {
                        format!(
                            "key `{}` is not flexlab/<rig-id>/… with schema `{schema}`'s topic",
                            ch.topic
                        )
                    };
                    let data = self
                        .schemas
                        .get(&ch.schema_id)
                        .map(|s| s.data.clone())
                        .unwrap_or_default();
                    let info = ForeignChannel {
                        id: ch.id,
                        topic: ch.topic.clone(),
                        schema_id: ch.schema_id,
                        schema,
                        schema_encoding: encoding,
                        message_encoding: ch.message_encoding.clone(),
                        metadata: ch.metadata.clone(),
                        why,
                        messages: 0,
                        schema_data: data,
                    };
                    return self.register_foreign(info, location);
                };
                if self.foreign_by_id.contains_key(&ch.id) {
                    return Err(self.corrupt(location, format!("channel id {} redefined", ch.id)));
                }
                let info = Arc::new(ChannelInfo {
                    id: ch.id,
                    key: ch.topic.clone(),
                    topic,
                    rig_id: rig_id.to_string(),
                    schema,
                    metadata: ch.metadata.clone(),
                });
                if let Some(old) = self.channel(ch.id) {
                    if **old != *info {
                        return Err(
                            self.corrupt(location, format!("channel id {} redefined", ch.id))
                        );
                    }
                    return Ok(());
                }
                let slot = usize::from(ch.id);
                if self.by_id.len() <= slot {
                    self.by_id.resize(slot + 1, None);
                }
                self.by_id[slot] = Some(self.channel_order.len());
                self.channel_order.push(info);
            }
            _ => {}
        }
        Ok(())
    }

    /// Register a foreign channel (the same definition again is no change).
    fn register_foreign(
        &mut self,
        info: ForeignChannel,
        location: Location,
    ) -> Result<(), ReadError> {
        if self.slot(info.id).is_some() {
            return Err(self.corrupt(location, format!("channel id {} redefined", info.id)));
        }
        if let Some(&i) = self.foreign_by_id.get(&info.id) {
            let old = &self.foreign[i];
            if old.topic != info.topic
                || old.schema_id != info.schema_id
                || old.message_encoding != info.message_encoding
            {
                return Err(self.corrupt(location, format!("channel id {} redefined", info.id)));
            }
            return Ok(());
        }
        self.foreign_by_id.insert(info.id, self.foreign.len());
        self.foreign.push(info);
        Ok(())
    }

    /// Validate one message whose payload is `buf[span.0..span.1]`.
    fn message(
        &self,
        header: &MessageHead,
        span: (usize, usize),
        loc: impl Fn() -> Location,
        number: u64,
    ) -> Result<ViewMeta, ReadError> {
        let Some(channel) = self.slot(header.channel_id) else {
            if let Some(&i) = self.foreign_by_id.get(&header.channel_id) {
                return Ok(ViewMeta {
                    channel: i,
                    foreign: true,
                    sequence: header.sequence,
                    index: 0,
                    time_ns: header.publish_time,
                    log_time_ns: header.log_time,
                    start: span.0,
                    body: span.0,
                    end: span.1,
                    number,
                });
            }
            return Err(ReadError::UnknownChannel {
                file: self.file.clone(),
                location: Box::new(Location {
                    message: Some(number),
                    ..loc()
                }),
                channel_id: header.channel_id,
            });
        };
        let data = self.buf.get(span.0..span.1).unwrap_or_default();
        let stamp = peek_stamp(data).map_err(|e| {
            self.corrupt(
                Location {
                    channel: self.channel_order.get(channel).map(|c| c.key.clone()),
                    message: Some(number),
                    ..loc()
                },
                format!("undecodable message, skipped: {e}"),
            )
        })?;
        Ok(ViewMeta {
            channel,
            foreign: false,
            sequence: header.sequence,
            index: stamp.index,
            time_ns: header.publish_time,
            log_time_ns: header.log_time,
            start: span.0,
            body: span.0 + stamp.lead,
            end: span.1,
            number,
        })
    }

    /// Decompress, check and parse a whole chunk into `buf` and `views`; on any error
    /// nothing of it is lent.
    fn load_chunk(&mut self, data: &[u8], loc: &Location) -> Result<(), ReadError> {
        self.views.clear();
        self.next = 0;
        let (bad_kept, bad_count) = (self.bad.len(), self.bad_count);
        let foreign: Vec<u64> = self.foreign.iter().map(|c| c.messages).collect();
        let foreign_count = self.foreign_messages;
        let mut chunk_messages = 0u64;
        let result = self.load_chunk_inner(data, loc, &mut chunk_messages);
        if result.is_err() {
            // A damaged chunk is reported as a whole: nothing of it is lent, and the bad
            // (or foreign) messages found in it before the damage are not counted twice.
            self.views.clear();
            self.bad.truncate(bad_kept);
            self.bad_count = bad_count;
            for (c, n) in self.foreign.iter_mut().zip(foreign) {
                c.messages = n;
            }
            self.foreign_messages = foreign_count;
        } else {
            self.messages = self.messages.saturating_add(chunk_messages);
        }
        result
    }

    /// Skip one message that does not decode: counted, its error kept (the first
    /// [`MAX_BAD_KEPT`]).
    fn skip_bad(&mut self, e: ReadError) {
        self.bad_count = self.bad_count.saturating_add(1);
        if self.bad.len() < MAX_BAD_KEPT {
            self.bad.push(e);
        }
    }

    fn load_chunk_inner(
        &mut self,
        data: &[u8],
        loc: &Location,
        chunk_messages: &mut u64,
    ) -> Result<(), ReadError> {
        let record = parse_record(op::CHUNK, data)
            .map_err(|e| self.corrupt(loc.clone(), format!("chunk header: {e}")))?;
        let Record::Chunk { header, data } = record else {
            return Err(self.corrupt(loc.clone(), "not a chunk"));
        };
        if header.uncompressed_size > MAX_CHUNK_BYTES {
            return Err(self.corrupt(
                loc.clone(),
                format!(
                    "chunk declares {} bytes uncompressed (limit {MAX_CHUNK_BYTES})",
                    header.uncompressed_size
                ),
            ));
        }
        let size = header.uncompressed_size as usize;
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        let unpacked = match header.compression.as_str() {
            "" => {
                buf.extend_from_slice(&data);
                Ok(())
            }
            "zstd" => {
                if self.zstd.is_none() {
                    match zstd::bulk::Decompressor::new() {
                        Ok(d) => self.zstd = Some(d),
                        Err(e) => {
                            self.buf = buf;
                            return Err(self.corrupt(loc.clone(), format!("zstd: {e}")));
                        }
                    }
                }
                buf.reserve(size);
                match self.zstd.as_mut() {
                    Some(d) => d.decompress_to_buffer(&data, &mut buf).map(|_| ()),
                    None => Ok(()),
                }
                .map_err(|e| format!("zstd: {e}"))
            }
            other => Err(format!("unsupported chunk compression `{other}`")),
        };
        self.buf = buf;
        unpacked.map_err(|what| self.corrupt(loc.clone(), what))?;
        let records = &self.buf;
        if records.len() != size {
            return Err(self.corrupt(
                loc.clone(),
                format!(
                    "chunk holds {} bytes, its header declares {size}",
                    records.len()
                ),
            ));
        }
        if header.uncompressed_crc != 0 {
            let crc = crc32fast::hash(records);
            if crc != header.uncompressed_crc {
                let (channels, messages) = self.scan(records);
                return Err(self.corrupt(
                    Location {
                        channels,
                        messages: Some(messages),
                        ..loc.clone()
                    },
                    format!(
                        "bad chunk CRC (stored {:08x}, computed {crc:08x})",
                        header.uncompressed_crc
                    ),
                ));
            }
        }
        let mut pos = 0usize;
        let mut n = 0u64;
        let rloc = |n: u64| Location {
            chunk_record: Some(n),
            ..loc.clone()
        };
        while pos < self.buf.len() {
            let Some((opcode, (start, end), next)) = split_record(&self.buf, pos) else {
                return Err(self.corrupt(
                    rloc(n),
                    format!("record at chunk byte {pos} overruns the chunk"),
                ));
            };
            if opcode == op::MESSAGE {
                // The message header by hand (the hot path): channel, sequence, log and
                // publish time, then the payload.
                // Every message record takes a number, a skipped one too: the others keep
                // their place in the file.
                let number = self.messages.saturating_add(*chunk_messages);
                *chunk_messages += 1;
                let m = match MessageHead::parse(&self.buf[start..end]) {
                    Some(head) => {
                        self.message(&head, (start + MessageHead::LEN, end), || rloc(n), number)
                    }
                    None => Err(self.corrupt(
                        Location {
                            message: Some(number),
                            ..rloc(n)
                        },
                        format!(
                            "message: record of {} bytes is shorter than a message header",
                            end - start
                        ),
                    )),
                };
                match m {
                    Ok(m) => self.keep(m),
                    Err(e) => self.skip_bad(e),
                }
            } else if opcode == op::SCHEMA || opcode == op::CHANNEL {
                let body = self.buf[start..end].to_vec();
                let record = parse_record(opcode, &body)
                    .map_err(|e| self.corrupt(rloc(n), format!("{}: {e}", opcode_name(opcode))))?;
                self.register(record, &rloc(n))?;
            }
            pos = next;
            n += 1;
        }
        Ok(())
    }

    /// Best effort: the channels and message count of a chunk's records.
    fn scan(&self, records: &[u8]) -> (Vec<String>, u64) {
        let mut local: HashMap<u16, String> = HashMap::new();
        let mut seen = BTreeSet::new();
        let mut count = 0;
        let mut pos = 0;
        while let Some((opcode, (start, end), next)) = split_record(records, pos) {
            match parse_record(opcode, &records[start..end]) {
                Ok(Record::Channel(ch)) => {
                    local.insert(ch.id, ch.topic);
                }
                Ok(Record::Message { header, .. }) => {
                    count += 1;
                    let name = self
                        .channel(header.channel_id)
                        .map(|c| c.key.clone())
                        .or_else(|| local.get(&header.channel_id).cloned())
                        .unwrap_or_else(|| format!("channel id {}", header.channel_id));
                    seen.insert(name);
                }
                _ => {}
            }
            pos = next;
        }
        (seen.into_iter().collect(), count)
    }
}

/// `mcap::parse_record` once the record's length prefixes are known to fit in it (mcap
/// reserves what a prefix declares before reading: see [`crate::lengths`]).
fn parse_record(opcode: u8, body: &[u8]) -> Result<Record<'_>, String> {
    crate::lengths::lengths_fit(opcode, body)?;
    mcap::parse_record(opcode, body).map_err(|e| e.to_string())
}

/// `(opcode, body span, next position)` of the record at `pos`, if it fits.
fn split_record(buf: &[u8], pos: usize) -> Option<(u8, (usize, usize), usize)> {
    let head = buf.get(pos..pos.checked_add(9)?)?;
    let mut len = [0u8; 8];
    len.copy_from_slice(&head[1..]);
    let len = usize::try_from(u64::from_le_bytes(len)).ok()?;
    let start = pos + 9;
    let end = start.checked_add(len)?;
    buf.get(start..end)?;
    Some((head[0], (start, end), end))
}

/// The fixed part of an MCAP message record.
#[derive(Debug, Clone, Copy)]
struct MessageHead {
    channel_id: u16,
    sequence: u32,
    log_time: u64,
    publish_time: u64,
}

impl MessageHead {
    /// Bytes before the payload.
    const LEN: usize = 2 + 4 + 8 + 8;

    fn parse(body: &[u8]) -> Option<Self> {
        let head: &[u8; Self::LEN] = body.get(..Self::LEN)?.try_into().ok()?;
        let [c0, c1, s0, s1, s2, s3, l0, l1, l2, l3, l4, l5, l6, l7, p0, p1, p2, p3, p4, p5, p6, p7] =
            *head;
        Some(Self {
            channel_id: u16::from_le_bytes([c0, c1]),
            sequence: u32::from_le_bytes([s0, s1, s2, s3]),
            log_time: u64::from_le_bytes([l0, l1, l2, l3, l4, l5, l6, l7]),
            publish_time: u64::from_le_bytes([p0, p1, p2, p3, p4, p5, p6, p7]),
        })
    }
}

impl From<&mcap::records::MessageHeader> for MessageHead {
    fn from(h: &mcap::records::MessageHeader) -> Self {
        Self {
            channel_id: h.channel_id,
            sequence: h.sequence,
            log_time: h.log_time,
            publish_time: h.publish_time,
        }
    }
}

/// A whole session in memory.
#[derive(Debug, Clone)]
pub struct Session {
    /// The file name.
    pub file: String,
    /// Channels in file order.
    pub channels: Vec<Arc<ChannelInfo>>,
    /// Every message, in file order.
    pub messages: Vec<RecordedMessage>,
    /// Every metadata record, in file order.
    pub metadata: Vec<Metadata>,
    /// The summary and footer were read (the recorder closed the file).
    pub finished: bool,
    /// Chunks read.
    pub chunks: u64,
    /// Messages skipped because they do not decode (the first [`MAX_BAD_KEPT`], each
    /// naming its channel and place), and how many there were.
    pub skipped: Vec<String>,
    pub skipped_count: u64,
    /// Channels that are not flexlab's, with their message counts (their messages are not
    /// in [`Session::messages`]).
    pub foreign: Vec<ForeignChannel>,
}

impl Session {
    /// The last metadata record called `name`.
    pub fn metadata(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata
            .iter()
            .rev()
            .find(|m| m.name == name)
            .map(|m| &m.metadata)
    }

    /// The rig configuration TOML (last `flexlab.rig`), exactly as recorded.
    pub fn rig_config(&self) -> Option<&str> {
        self.metadata(metadata::RIG)
            .and_then(|m| m.get("toml"))
            .map(String::as_str)
    }

    /// `flexlab.recorder`.
    pub fn recorder(&self) -> Option<&BTreeMap<String, String>> {
        self.metadata(metadata::RECORDER)
    }

    /// The gap report written at close (`flexlab.gaps`), per channel key; `None` for a file
    /// the recorder did not close.
    pub fn gaps(&self) -> Result<Option<BTreeMap<String, ChannelGaps>>, ReadError> {
        let Some(map) = self.metadata(metadata::GAPS) else {
            return Ok(None);
        };
        let mut out = BTreeMap::new();
        for (key, json) in map {
            let gaps = serde_json::from_str(json).map_err(|e| ReadError::Metadata {
                file: self.file.clone(),
                name: metadata::GAPS.into(),
                key: key.clone(),
                what: e.to_string(),
            })?;
            out.insert(key.clone(), gaps);
        }
        Ok(Some(out))
    }

    /// The messages of one topic (any rig), in file order.
    pub fn messages_on(&self, topic: Topic) -> impl Iterator<Item = &RecordedMessage> + '_ {
        self.messages.iter().filter(move |m| m.topic() == topic)
    }

    /// Decode every message of `M`'s topic.
    pub fn decode_all<M: FlexlabMessage>(&self) -> Result<Vec<M>, ReadError> {
        self.messages_on(M::TOPIC)
            .map(|m| {
                m.decode::<M>().map_err(|e| ReadError::Corrupt {
                    file: self.file.clone(),
                    location: Box::new(Location {
                        channel: Some(m.channel.key.clone()),
                        message: Some(m.number),
                        ..Default::default()
                    }),
                    what: format!("protobuf: {e}"),
                })
            })
            .collect()
    }
}

/// Read a whole session. Accepts a file without summary (the recorder was killed) as long
/// as it ends on a record boundary; a truncated or damaged file is an error naming where
/// (use [`crate::recover`] to keep what is readable). A message that does not decode is
/// not damage: it is skipped and listed in [`Session::skipped`].
pub fn read_session(path: impl AsRef<Path>) -> Result<Session, ReadError> {
    let mut reader = SessionReader::open(path)?;
    let mut messages = Vec::new();
    for m in reader.by_ref() {
        messages.push(m?);
    }
    Ok(Session {
        file: reader.st.file,
        channels: reader.st.channel_order,
        messages,
        metadata: reader.st.metadata,
        finished: reader.st.finished,
        chunks: reader.st.chunks,
        skipped: reader.st.bad.iter().map(|e| e.to_string()).collect(),
        skipped_count: reader.st.bad_count,
        foreign: reader.st.foreign,
    })
}
