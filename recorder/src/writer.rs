//! [`SessionWriter`]: flexlab sessions as MCAP.
//!
//! One channel per key (`flexlab/<rig-id>/<topic>`; all of a rig's channels are declared,
//! in a small chunk of their own, when the rig is first seen or at create when
//! [`SessionInfo::rig_id`] is set), protobuf messages with the
//! `FileDescriptorSet` embedded as each channel's schema, zstd chunks bounded by size
//! ([`WriterOptions::chunk_max_bytes`], uncompressed) and by log time
//! ([`WriterOptions::chunk_max_span_ns`]), chunk and data CRCs, message/chunk/metadata indexes
//! and the summary at [`SessionWriter::finish`].
//!
//! Crash safety: chunks are built in memory (mcap's buffered chunk mode) and each one is
//! written and the underlying writer flushed as soon as it closes, so the file only ever
//! holds complete chunks (plus, after a crash in the middle of that write, one torn tail that
//! [`crate::recover`] drops). A `kill -9` loses the open chunk: less than
//! `chunk_max_span_ns` of log time. Call [`SessionWriter::tick`] from a timer so an open chunk
//! is closed on time even when no message arrives.
//!
//! The core reads no clock: receive times, sample times and the start time are passed in.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::Path;

use flexlab_schemas::{file_descriptor_set, validate_rig_id, RigIdError, Topic, ENCODING};
use serde::{Deserialize, Serialize};

use crate::foreign::ForeignChannel;
use crate::gaps::{ChannelGaps, GapTracker};
use crate::metadata;

/// Version of this crate, written into `flexlab.recorder`.
pub const RECORDER_VERSION: &str = env!("CARGO_PKG_VERSION");

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Compression {
    /// zstd (the default).
    Zstd,
    /// No compression.
    None,
}

/// The default zstd level: the fast level 1. On recorded sessions (full-precision doubles,
/// which barely compress) it writes ≈ 3 % more than level 3 and decompresses ≈ 1.9× faster
/// (`zstd -b`: 2.6 GB/s against 1.4 GB/s), which is what replay spends most on.
pub const DEFAULT_ZSTD_LEVEL: i32 = -1;

/// The level as the `mcap` writer takes it: a `u32` it casts to zstd's `i32`, so a
/// negative level travels as its two's complement.
fn mcap_zstd_level(level: i32) -> u32 {
    level as u32
}

/// How chunks are cut and compressed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WriterOptions {
    /// Upper bound of a chunk's uncompressed records (bytes). A single message larger than
    /// this gets a chunk of its own.
    pub chunk_max_bytes: u64,
    /// A chunk is closed before a message whose log time is this far (ns) or more past the
    /// chunk's first message, and by [`SessionWriter::tick`].
    pub chunk_max_span_ns: u64,
    /// Chunk compression.
    pub compression: Compression,
    /// zstd level: negative = zstd's fast levels, 0 = zstd's default (3), up to 22.
    /// Default [`DEFAULT_ZSTD_LEVEL`].
    pub compression_level: i32,
    /// zstd worker threads (0 = compress on the writing thread).
    pub compression_threads: u32,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            chunk_max_bytes: 1024 * 1024,
            chunk_max_span_ns: 100_000_000,
            compression: Compression::Zstd,
            compression_level: DEFAULT_ZSTD_LEVEL,
            compression_threads: 0,
        }
    }
}

/// Who writes the session, from where, when (all passed in: the core reads no clock).
#[derive(Debug, Clone, PartialEq)]
pub struct SessionInfo {
    /// Recorder version ([`RECORDER_VERSION`] by default).
    pub recorder_version: String,
    /// Host name.
    pub host: String,
    /// Recording start, wall clock, ns since the UNIX epoch.
    pub start_time_ns: u64,
    /// The rig id, when known up front (written into `flexlab.rig`).
    pub rig_id: Option<String>,
    /// The rig configuration TOML, when known up front.
    pub rig_config_toml: Option<String>,
    /// More `flexlab.recorder` entries (command line, zenoh endpoint, …).
    pub extra: BTreeMap<String, String>,
    /// Chunking and compression.
    pub options: WriterOptions,
}

impl SessionInfo {
    /// Info with the crate's version and default options.
    pub fn new(host: impl Into<String>, start_time_ns: u64) -> Self {
        Self {
            recorder_version: RECORDER_VERSION.to_string(),
            host: host.into(),
            start_time_ns,
            rig_id: None,
            rig_config_toml: None,
            extra: BTreeMap::new(),
            options: WriterOptions::default(),
        }
    }

    fn recorder_metadata(&self) -> BTreeMap<String, String> {
        let mut m = self.extra.clone();
        m.insert("version".into(), self.recorder_version.clone());
        m.insert("host".into(), self.host.clone());
        m.insert("start_time_ns".into(), self.start_time_ns.to_string());
        m.insert(
            "library".into(),
            format!("flexlab-recorder/{RECORDER_VERSION}"),
        );
        m.insert("mcap_library".into(), mcap::LIBRARY_IDENTIFIER.into());
        let o = &self.options;
        m.insert("chunk_max_bytes".into(), o.chunk_max_bytes.to_string());
        m.insert("chunk_max_span_ns".into(), o.chunk_max_span_ns.to_string());
        m.insert("compression_level".into(), o.compression_level.to_string());
        m.insert(
            "compression".into(),
            match o.compression {
                Compression::Zstd => "zstd",
                Compression::None => "none",
            }
            .into(),
        );
        if let Some(rig) = &self.rig_id {
            m.insert("rig_id".into(), rig.clone());
        }
        m
    }

    /// Rebuild the info from a `flexlab.recorder` metadata map (what `recover` does).
    pub fn from_metadata(map: &BTreeMap<String, String>) -> Self {
        let mut info = Self::new(
            map.get("host").cloned().unwrap_or_default(),
            map.get("start_time_ns")
                .and_then(|s| s.parse().ok())
                .unwrap_or(0),
        );
        if let Some(v) = map.get("version") {
            info.recorder_version = v.clone();
        }
        info.rig_id = map.get("rig_id").cloned();
        const OWN: [&str; 9] = [
            "version",
            "host",
            "start_time_ns",
            "library",
            "mcap_library",
            "chunk_max_bytes",
            "chunk_max_span_ns",
            "compression",
            "rig_id",
        ];
        info.extra = map
            .iter()
            .filter(|(k, _)| !OWN.contains(&k.as_str()))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        info
    }
}

/// Errors of the writer.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("{file}: cannot create: {source}")]
    Create {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: {source}")]
    Mcap {
        file: String,
        #[source]
        source: mcap::McapError,
    },
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    /// Writing to the file failed (a full disk, a quota, an I/O error): the OS error is
    /// named, and the chunks completed before it are in the file.
    #[error(
        "{file}: writing failed: {}; the chunks completed before the failure are in the \
         file: `flexlab recover {file}` rebuilds a readable session from them",
        os_error_text(source)
    )]
    Write {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: {source}")]
    RigId {
        file: String,
        #[source]
        source: RigIdError,
    },
    #[error("{file}: no channel for {key}")]
    NoChannel { file: String, key: String },
    #[error("{file}: the rig configuration on {key} is not UTF-8")]
    ConfigNotUtf8 { file: String, key: String },
    #[error("{file}: gap report of {key} cannot be serialised: {source}")]
    Json {
        file: String,
        key: String,
        #[source]
        source: serde_json::Error,
    },
}

/// An I/O error as a person reads it: its text with the OS error's symbolic name
/// (`No space left on device (os error 28, ENOSPC)`).
fn os_error_text(e: &std::io::Error) -> String {
    let name = match e.raw_os_error() {
        Some(28) => Some("ENOSPC"),
        Some(122) => Some("EDQUOT"),
        Some(27) => Some("EFBIG"),
        Some(5) => Some("EIO"),
        Some(30) => Some("EROFS"),
        _ => None,
    };
    match (name, e.kind()) {
        (Some(name), _) => {
            let text = e.to_string();
            match text.strip_suffix(')') {
                Some(head) if head.contains("(os error") => format!("{head}, {name})"),
                _ => format!("{text} ({name})"),
            }
        }
        (None, std::io::ErrorKind::StorageFull) => {
            format!("{e} (no space left on device, ENOSPC)")
        }
        _ => e.to_string(),
    }
}

/// The writer's error for an `mcap` one: its own I/O failures (a full disk) as
/// [`WriteError::Write`], naming the OS error.
fn write_error(file: String, source: mcap::McapError) -> WriteError {
    match source {
        mcap::McapError::Io(source) => WriteError::Write { file, source },
        source => match io_cause(&source) {
            Some(source) => WriteError::Write { file, source },
            None => WriteError::Mcap { file, source },
        },
    }
}

/// The I/O error under another error (mcap's record encoder wraps the writer's), rebuilt
/// with the same OS code or kind.
fn io_cause(e: &(dyn std::error::Error + 'static)) -> Option<std::io::Error> {
    let mut cause = e.source();
    while let Some(c) = cause {
        if let Some(io) = c.downcast_ref::<std::io::Error>() {
            return Some(match io.raw_os_error() {
                Some(code) => std::io::Error::from_raw_os_error(code),
                None => std::io::Error::new(io.kind(), io.to_string()),
            });
        }
        cause = c.source();
    }
    None
}

/// What one channel held at close.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelSummary {
    /// `flexlab/<rig-id>/<topic>`.
    pub key: String,
    pub rig_id: String,
    /// The topic suffix (`actuator/current`, …).
    pub topic: String,
    /// Messages written.
    pub messages: u64,
    /// Payload bytes written.
    pub payload_bytes: u64,
    /// Sample-index accounting.
    pub gaps: ChannelGaps,
    /// Messages on this key kept off the channel, by reason (see
    /// [`SessionWriter::quarantine`]).
    #[serde(default)]
    pub quarantined: BTreeMap<String, u64>,
}

/// What [`SessionWriter::finish`] wrote.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionSummary {
    /// Messages over all channels.
    pub messages: u64,
    /// Chunks written.
    pub chunks: u64,
    /// File size (bytes).
    pub bytes: u64,
    /// Log-time bounds (ns), `None` without messages.
    pub log_time_range: Option<(u64, u64)>,
    /// Per channel, in creation order.
    pub channels: Vec<ChannelSummary>,
    /// Every quarantined message count by `(key, reason)`, channels and other keys alike.
    #[serde(default)]
    pub quarantined: Vec<QuarantineCount>,
}

/// Messages on one key kept off the sample channels for one reason.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct QuarantineCount {
    /// The zenoh key they arrived on.
    pub key: String,
    /// Why (`stamp`, `decode`, `ahead`, `behind`, `stop-implausible`, …).
    pub reason: String,
    /// How many.
    pub count: u64,
}

impl SessionSummary {
    /// The channel with this key.
    pub fn channel(&self, key: &str) -> Option<&ChannelSummary> {
        self.channels.iter().find(|c| c.key == key)
    }
}

struct ChannelState {
    id: u16,
    topic: Topic,
    rig_id: String,
    key: String,
    sequence: u32,
    messages: u64,
    payload_bytes: u64,
    gaps: GapTracker,
}

#[derive(Default)]
struct OpenChunk {
    /// Uncompressed bytes of the records in the open chunk.
    bytes: u64,
    /// Log time of its first message.
    first_log_time: Option<u64>,
    /// Anything written into it (schemas and channels count).
    used: bool,
}

/// Quarantined messages whose first bytes are kept as examples in `flexlab.quarantine`.
pub const QUARANTINE_EXAMPLES: usize = 16;

/// Payload bytes kept per quarantine example.
const QUARANTINE_EXAMPLE_BYTES: usize = 64;

/// At most this many distinct `(key, reason)` pairs are counted apart; the rest are
/// counted under the key `(other keys)` (a peer flooding random keys cannot grow the map).
const QUARANTINE_KEYS: usize = 256;

/// Record sizes inside a chunk (opcode + length + body), as the MCAP spec lays them out.
fn message_record_len(payload: usize) -> u64 {
    1 + 8 + 2 + 4 + 8 + 8 + payload as u64
}

/// Writes one recording session as MCAP (see the module doc).
pub struct SessionWriter<W: Write + Seek = BufWriter<File>> {
    mcap: mcap::Writer<W>,
    file: String,
    options: WriterOptions,
    schema_ids: BTreeMap<Topic, u16>,
    channels: Vec<ChannelState>,
    chunk: OpenChunk,
    chunks: u64,
    messages: u64,
    log_time_range: Option<(u64, u64)>,
    rig_config: Option<String>,
    rig_id: Option<String>,
    rig_revision: u64,
    quarantine: BTreeMap<(String, String), u64>,
    quarantine_examples: Vec<String>,
    /// Foreign channels copied by recovery: the source's channel id → this file's.
    foreign_ids: BTreeMap<u16, u16>,
}

impl SessionWriter<BufWriter<File>> {
    /// Create (truncate) `path` and write the header and the `flexlab.recorder` metadata
    /// (and `flexlab.rig` when `info` has the configuration).
    pub fn create(path: impl AsRef<Path>, info: SessionInfo) -> Result<Self, WriteError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let f = File::create(path).map_err(|source| WriteError::Create {
            file: file.clone(),
            source,
        })?;
        Self::new(BufWriter::with_capacity(1 << 16, f), file, info)
    }
}

impl<W: Write + Seek> SessionWriter<W> {
    /// A writer over any seekable stream; `name` names it in errors.
    pub fn new(w: W, name: impl Into<String>, info: SessionInfo) -> Result<Self, WriteError> {
        let file = name.into();
        let o = &info.options;
        let opts = mcap::WriteOptions::new()
            .compression(match o.compression {
                Compression::Zstd => Some(mcap::Compression::Zstd),
                Compression::None => None,
            })
            .compression_level(mcap_zstd_level(o.compression_level))
            .compression_threads(o.compression_threads)
            .library(format!(
                "flexlab-recorder/{RECORDER_VERSION} {}",
                mcap::LIBRARY_IDENTIFIER
            ))
            // We cut chunks ourselves (size and time bounds).
            .chunk_size(None)
            // Buffered chunks: a chunk reaches the file whole, when it closes.
            .disable_seeking(true)
            .calculate_chunk_crcs(true)
            .calculate_data_section_crc(true)
            .calculate_summary_section_crc(true);
        let mcap = mcap::Writer::with_options(w, opts).map_err(|e| write_error(file.clone(), e))?;
        let mut writer = Self {
            mcap,
            file,
            options: info.options.clone(),
            schema_ids: BTreeMap::new(),
            channels: Vec::new(),
            chunk: OpenChunk::default(),
            chunks: 0,
            messages: 0,
            log_time_range: None,
            rig_config: None,
            rig_id: info.rig_id.clone(),
            rig_revision: 0,
            quarantine: BTreeMap::new(),
            quarantine_examples: Vec::new(),
            foreign_ids: BTreeMap::new(),
        };
        if let Some(rig) = &info.rig_id {
            validate_rig_id(rig).map_err(|source| WriteError::RigId {
                file: writer.file.clone(),
                source,
            })?;
        }
        writer.write_metadata(metadata::RECORDER, info.recorder_metadata())?;
        if let Some(toml) = &info.rig_config_toml {
            writer.set_rig_config(toml)?;
        }
        if let Some(rig) = &info.rig_id {
            writer.declare_rig(rig)?;
        }
        writer.flush()?;
        Ok(writer)
    }

    fn mcap_err(&self, source: mcap::McapError) -> WriteError {
        write_error(self.file.clone(), source)
    }

    fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), WriteError> {
        // Writing metadata closes the open chunk: account for it.
        self.close_chunk()?;
        let r = self.mcap.write_metadata(&mcap::records::Metadata {
            name: name.to_string(),
            metadata,
        });
        r.map_err(|e| self.mcap_err(e))
    }

    /// Write a metadata record as is (closes the open chunk).
    pub fn write_raw_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), WriteError> {
        self.write_metadata(name, metadata)?;
        self.flush()
    }

    /// Record the rig configuration (exact TOML) as a `flexlab.rig` metadata record; a
    /// repeated identical configuration is not written again. Closes the open chunk.
    pub fn set_rig_config(&mut self, toml: &str) -> Result<(), WriteError> {
        if self.rig_config.as_deref() == Some(toml) {
            return Ok(());
        }
        self.rig_revision += 1;
        let mut m = BTreeMap::new();
        m.insert("toml".to_string(), toml.to_string());
        m.insert("revision".to_string(), self.rig_revision.to_string());
        if let Some(rig) = &self.rig_id {
            m.insert("rig_id".to_string(), rig.clone());
        }
        self.write_metadata(metadata::RIG, m)?;
        self.rig_config = Some(toml.to_string());
        self.flush()
    }

    /// Close the open chunk (if any) and flush the underlying writer: everything written so
    /// far is in the file.
    pub fn flush(&mut self) -> Result<(), WriteError> {
        if self.chunk.used {
            self.chunks += 1;
        }
        self.chunk = OpenChunk::default();
        let r = self.mcap.flush();
        r.map_err(|e| self.mcap_err(e))
    }

    fn close_chunk(&mut self) -> Result<(), WriteError> {
        if self.chunk.used {
            self.flush()?;
        }
        Ok(())
    }

    /// Close the open chunk if its first message is `chunk_max_span_ns` or more before
    /// `now_ns` (receive-time clock). Returns whether a chunk was closed. Call it from a timer
    /// (e.g. every 10 ms) so that a quiet channel does not hold data in memory.
    pub fn tick(&mut self, now_ns: u64) -> Result<bool, WriteError> {
        match self.chunk.first_log_time {
            Some(first) if now_ns.saturating_sub(first) >= self.options.chunk_max_span_ns => {
                self.flush()?;
                Ok(true)
            }
            _ => Ok(false),
        }
    }

    fn channel_index(&mut self, topic: Topic, rig_id: &str) -> Result<usize, WriteError> {
        let find = |chs: &[ChannelState]| {
            chs.iter()
                .position(|c| c.topic == topic && c.rig_id == rig_id)
        };
        if let Some(i) = find(&self.channels) {
            return Ok(i);
        }
        self.declare_rig(rig_id)?;
        find(&self.channels).ok_or_else(|| WriteError::NoChannel {
            file: self.file.clone(),
            key: topic.key(rig_id),
        })
    }

    /// Declare every channel of a rig at once, in a chunk of their own (closed and flushed
    /// before any message of theirs): damage to a data chunk never takes the channel
    /// definitions with it.
    fn declare_rig(&mut self, rig_id: &str) -> Result<(), WriteError> {
        validate_rig_id(rig_id).map_err(|source| WriteError::RigId {
            file: self.file.clone(),
            source,
        })?;
        self.close_chunk()?;
        for topic in Topic::ALL {
            let Some(schema_name) = topic.schema_name() else {
                continue;
            };
            let schema_id = match self.schema_ids.get(&topic) {
                Some(&id) => id,
                None => {
                    let r = self
                        .mcap
                        .add_schema(schema_name, ENCODING, file_descriptor_set());
                    let id = r.map_err(|e| self.mcap_err(e))?;
                    self.schema_ids.insert(topic, id);
                    id
                }
            };
            let key = topic.key(rig_id);
            let mut meta = BTreeMap::new();
            meta.insert("rig_id".to_string(), rig_id.to_string());
            meta.insert("topic".to_string(), topic.suffix().to_string());
            let r = self.mcap.add_channel(schema_id, &key, ENCODING, &meta);
            let id = r.map_err(|e| self.mcap_err(e))?;
            self.chunk.used = true;
            self.channels.push(ChannelState {
                id,
                topic,
                rig_id: rig_id.to_string(),
                key,
                sequence: 0,
                messages: 0,
                payload_bytes: 0,
                gaps: if topic.is_per_sample() {
                    GapTracker::new()
                } else {
                    GapTracker::sparse()
                },
            });
        }
        self.flush()
    }

    /// Close the open chunk if `bytes` more would not fit.
    fn make_room(&mut self, bytes: u64) -> Result<(), WriteError> {
        if self.chunk.used && self.chunk.bytes + bytes > self.options.chunk_max_bytes {
            self.flush()?;
        }
        Ok(())
    }

    /// Write one received sample: `payload` is the encoded protobuf exactly as received (not
    /// decoded here), `index` its sample index (for the gap accounting), `publish_time_ns`
    /// its sample time, `log_time_ns` the receive time. A [`Topic::Config`] payload is the
    /// rig configuration TOML and goes to [`SessionWriter::set_rig_config`].
    pub fn write(
        &mut self,
        topic: Topic,
        rig_id: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        index: u64,
        payload: &[u8],
    ) -> Result<(), WriteError> {
        self.write_inner(
            topic,
            rig_id,
            log_time_ns,
            publish_time_ns,
            index,
            None,
            payload,
        )
    }

    /// [`SessionWriter::write`] with an explicit MCAP sequence number (recovery keeps the
    /// source file's).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn write_inner(
        &mut self,
        topic: Topic,
        rig_id: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        index: u64,
        sequence: Option<u32>,
        payload: &[u8],
    ) -> Result<(), WriteError> {
        if topic == Topic::Config {
            let toml = std::str::from_utf8(payload).map_err(|_| WriteError::ConfigNotUtf8 {
                file: self.file.clone(),
                key: topic.key(rig_id),
            })?;
            if self.rig_id.is_none() {
                self.rig_id = Some(rig_id.to_string());
            }
            return self.set_rig_config(toml);
        }
        let ci = self.channel_index(topic, rig_id)?;
        let rec = message_record_len(payload.len());
        self.make_room(rec)?;
        if let Some(first) = self.chunk.first_log_time {
            if log_time_ns.saturating_sub(first) >= self.options.chunk_max_span_ns {
                self.flush()?;
            }
        }
        let ch = &mut self.channels[ci];
        let sequence = sequence.unwrap_or(ch.sequence);
        let header = mcap::records::MessageHeader {
            channel_id: ch.id,
            sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        ch.sequence = sequence.wrapping_add(1);
        ch.messages = ch.messages.saturating_add(1);
        ch.payload_bytes = ch.payload_bytes.saturating_add(payload.len() as u64);
        ch.gaps.observe(index);
        let r = self.mcap.write_to_known_channel(&header, payload);
        r.map_err(|e| self.mcap_err(e))?;
        self.messages += 1;
        self.chunk.used = true;
        self.chunk.bytes += rec;
        self.chunk.first_log_time.get_or_insert(log_time_ns);
        self.log_time_range = Some(match self.log_time_range {
            None => (log_time_ns, log_time_ns),
            Some((a, b)) => (a.min(log_time_ns), b.max(log_time_ns)),
        });
        Ok(())
    }

    /// Write one message of a channel that is not flexlab's (recovery keeps them; an
    /// importer may keep a source's own channels): the channel (and its schema, unless
    /// `schema_id` is 0) is defined on its first message under `channel.id`, with its own
    /// topic, encodings and metadata; the message keeps its times and sequence. Not counted
    /// in the gap accounting or the per-channel summary, which are flexlab's channels'.
    pub fn write_foreign(
        &mut self,
        channel: &ForeignChannel,
        sequence: u32,
        log_time_ns: u64,
        publish_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), WriteError> {
        let id = match self.foreign_ids.get(&channel.id) {
            Some(&id) => id,
            None => {
                let schema_id = if channel.schema_id == 0 {
                    0
                } else {
                    let r = self.mcap.add_schema(
                        &channel.schema,
                        &channel.schema_encoding,
                        &channel.schema_data,
                    );
                    r.map_err(|e| self.mcap_err(e))?
                };
                let r = self.mcap.add_channel(
                    schema_id,
                    &channel.topic,
                    &channel.message_encoding,
                    &channel.metadata,
                );
                let id = r.map_err(|e| self.mcap_err(e))?;
                self.foreign_ids.insert(channel.id, id);
                id
            }
        };
        let rec = message_record_len(payload.len());
        self.make_room(rec)?;
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        let r = self.mcap.write_to_known_channel(&header, payload);
        r.map_err(|e| self.mcap_err(e))?;
        self.messages += 1;
        self.chunk.used = true;
        self.chunk.bytes += rec;
        self.chunk.first_log_time.get_or_insert(log_time_ns);
        self.log_time_range = Some(match self.log_time_range {
            None => (log_time_ns, log_time_ns),
            Some((a, b)) => (a.min(log_time_ns), b.max(log_time_ns)),
        });
        Ok(())
    }

    /// The rig `rig_id` announced a new run (its `start` event), numbered from `first`
    /// when it said so: every channel of the rig begins a new segment at its next message
    /// (counted as a restart, not as duplicates); on the per-sample channels the indices
    /// from `first` up to their first message are missing. Call it before writing the
    /// `start` event itself.
    pub fn start_run(&mut self, rig_id: &str, first: Option<u64>) -> Result<(), WriteError> {
        if !self.channels.iter().any(|c| c.rig_id == rig_id) {
            self.declare_rig(rig_id)?;
        }
        for c in self.channels.iter_mut().filter(|c| c.rig_id == rig_id) {
            c.gaps
                .start_run(if c.topic.is_per_sample() { first } else { None });
        }
        Ok(())
    }

    /// The rig `rig_id` announced `last` as the last index of its run on `topic` (its
    /// `stop` event): what did not arrive up to it counts as missing, the tail after the
    /// last message received included.
    pub fn expect_last(&mut self, rig_id: &str, topic: Topic, last: u64) -> Result<(), WriteError> {
        let ci = self.channel_index(topic, rig_id)?;
        self.channels[ci].gaps.expect_last(last);
        Ok(())
    }

    /// Count a message the recorder kept off the sample channels (unreadable stamp,
    /// undecodable, implausible index, …): by key and reason, in the summary and in
    /// `flexlab.quarantine` at close, with the first few as examples. `log_time_ns` is its
    /// receive time.
    pub fn quarantine(&mut self, key: &str, reason: &str, log_time_ns: u64, payload: &[u8]) {
        let entry = (key.to_string(), reason.to_string());
        let entry =
            if self.quarantine.contains_key(&entry) || self.quarantine.len() < QUARANTINE_KEYS {
                entry
            } else {
                ("(other keys)".to_string(), reason.to_string())
            };
        let n = self.quarantine.entry(entry).or_insert(0);
        *n = n.saturating_add(1);
        if self.quarantine_examples.len() < QUARANTINE_EXAMPLES {
            let hex: String = payload
                .iter()
                .take(QUARANTINE_EXAMPLE_BYTES)
                .map(|b| format!("{b:02x}"))
                .collect();
            self.quarantine_examples.push(format!(
                "key={key} reason={reason} log_time_ns={log_time_ns} bytes={} head={hex}",
                payload.len()
            ));
        }
    }

    /// Messages quarantined so far, by `(key, reason)`.
    pub fn quarantined(&self) -> &BTreeMap<(String, String), u64> {
        &self.quarantine
    }

    /// Gap accounting so far, per channel key (for a live status line).
    pub fn gaps(&self) -> Vec<(String, ChannelGaps)> {
        self.channels
            .iter()
            .map(|c| (c.key.clone(), c.gaps.report()))
            .collect()
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Chunks closed so far.
    pub fn chunks(&self) -> u64 {
        self.chunks
    }

    /// Uncompressed bytes in the open chunk (what a crash now would lose).
    pub fn open_chunk_bytes(&self) -> u64 {
        self.chunk.bytes
    }

    /// Write `flexlab.gaps` and `flexlab.summary`, the summary section and the footer, flush,
    /// and report what the file holds.
    pub fn finish(self) -> Result<SessionSummary, WriteError> {
        self.finish_into_inner().map(|(s, _)| s)
    }

    /// [`SessionWriter::finish`], returning the stream too (a session written to memory).
    pub fn finish_into_inner(self) -> Result<(SessionSummary, W), WriteError> {
        self.finish_with(BTreeMap::new())
    }

    /// [`SessionWriter::finish`] with more metadata records written just before the gaps,
    /// returning the stream too.
    pub(crate) fn finish_with(
        mut self,
        more: BTreeMap<String, BTreeMap<String, String>>,
    ) -> Result<(SessionSummary, W), WriteError> {
        self.close_chunk()?;
        for (name, map) in more {
            self.write_metadata(&name, map)?;
        }
        let quarantine = &self.quarantine;
        let channels: Vec<ChannelSummary> = self
            .channels
            .iter()
            .map(|c| {
                let quarantined: BTreeMap<String, u64> = quarantine
                    .iter()
                    .filter(|((k, _), _)| *k == c.key)
                    .map(|((_, r), n)| (r.clone(), *n))
                    .collect();
                let mut gaps = c.gaps.report();
                gaps.quarantined = quarantined.values().fold(0, |a, n| a.saturating_add(*n));
                ChannelSummary {
                    key: c.key.clone(),
                    rig_id: c.rig_id.clone(),
                    topic: c.topic.suffix().to_string(),
                    messages: c.messages,
                    payload_bytes: c.payload_bytes,
                    gaps,
                    quarantined,
                }
            })
            .collect();
        let quarantined: Vec<QuarantineCount> = quarantine
            .iter()
            .map(|((key, reason), &count)| QuarantineCount {
                key: key.clone(),
                reason: reason.clone(),
                count,
            })
            .collect();
        if !quarantined.is_empty() {
            let mut m: BTreeMap<String, String> = quarantined
                .iter()
                .map(|q| (format!("{} {}", q.key, q.reason), q.count.to_string()))
                .collect();
            for (i, e) in self.quarantine_examples.iter().enumerate() {
                m.insert(format!("example.{i:02}"), e.clone());
            }
            self.write_metadata(metadata::QUARANTINE, m)?;
        }
        let mut gaps = BTreeMap::new();
        let mut counts = BTreeMap::new();
        for c in &channels {
            let json = serde_json::to_string(&c.gaps).map_err(|source| WriteError::Json {
                file: self.file.clone(),
                key: c.key.clone(),
                source,
            })?;
            gaps.insert(c.key.clone(), json);
            counts.insert(c.key.clone(), c.messages);
        }
        self.write_metadata(metadata::GAPS, gaps)?;
        let mut summary = BTreeMap::new();
        summary.insert("messages".to_string(), self.messages.to_string());
        summary.insert("chunks".to_string(), self.chunks.to_string());
        summary.insert("channels".to_string(), self.channels.len().to_string());
        summary.insert(
            "messages_per_channel".to_string(),
            serde_json::to_string(&counts).map_err(|source| WriteError::Json {
                file: self.file.clone(),
                key: metadata::SUMMARY.into(),
                source,
            })?,
        );
        if !quarantined.is_empty() {
            let total = quarantined
                .iter()
                .fold(0, |a: u64, q| a.saturating_add(q.count));
            summary.insert("quarantined".to_string(), total.to_string());
        }
        if let Some((a, b)) = self.log_time_range {
            summary.insert("first_log_time_ns".to_string(), a.to_string());
            summary.insert("last_log_time_ns".to_string(), b.to_string());
        }
        self.write_metadata(metadata::SUMMARY, summary)?;
        let r = self.mcap.finish();
        r.map_err(|e| self.mcap_err(e))?;
        let file = self.file.clone();
        let (messages, chunks, log_time_range) = (self.messages, self.chunks, self.log_time_range);
        let mut w = self.mcap.into_inner();
        let io = |source| WriteError::Write {
            file: file.clone(),
            source,
        };
        w.flush().map_err(io)?;
        let bytes = w.seek(SeekFrom::End(0)).map_err(io)?;
        Ok((
            SessionSummary {
                messages,
                chunks,
                bytes,
                log_time_range,
                channels,
                quarantined,
            },
            w,
        ))
    }

    /// The name used in errors (the path).
    pub fn file_name(&self) -> &str {
        &self.file
    }
}
