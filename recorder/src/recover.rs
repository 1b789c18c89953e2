//! `recover`: rebuild a complete MCAP from a file without summary (the recorder was killed)
//! or with a damaged tail or chunk.
//!
//! Every record that reads is kept, a foreign channel's too (another schema or encoding,
//! no schema: [`crate::reader`]'s module docs): its schema, channel and messages are copied
//! as they are and listed in [`RecoveryReport::foreign`]. Only what does not read — a torn
//! record at the end, a damaged chunk — is lost.

use std::collections::BTreeMap;
use std::path::Path;

use flexlab_schemas::{SessionEvent, Topic};
use prost::Message;
use serde::{Deserialize, Serialize};

use crate::foreign::ForeignChannel;
use crate::metadata;
use crate::reader::{AnyMessage, ReadError, SessionReader};
use crate::writer::{SessionInfo, SessionSummary, SessionWriter, WriteError};

/// Errors of [`recover`].
#[derive(Debug, thiserror::Error)]
pub enum RecoverError {
    /// The input cannot be read at all (not MCAP, unknown schema before any data, I/O).
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error(transparent)]
    Write(#[from] WriteError),
    #[error("{0}: refusing to overwrite the input")]
    SameFile(String),
}

/// What was kept of one channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecoveredChannel {
    pub key: String,
    /// Messages kept.
    pub messages: u64,
    /// Sample index of the last message kept.
    pub last_index: Option<u64>,
    /// Sample time (ns) of the last message kept.
    pub last_time_ns: Option<u64>,
    /// Receive time (ns) of the last message kept.
    pub last_log_time_ns: Option<u64>,
}

/// What [`recover`] kept and lost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecoveryReport {
    pub input: String,
    pub output: String,
    /// Size of the input (bytes).
    pub input_bytes: u64,
    /// Byte offset where the input stopped being readable (end of its last good record).
    pub readable_until: u64,
    /// Bytes after that offset (a torn chunk, garbage, or nothing).
    pub unreadable_bytes: u64,
    /// Why reading stopped, if not at a clean end of file.
    pub stopped_by: Option<String>,
    /// Damaged chunks skipped on the way (their framing was intact).
    pub skipped_chunks: Vec<String>,
    /// Messages skipped because they do not decode (the rest of their chunk is kept).
    #[serde(default)]
    pub skipped_messages: u64,
    /// The first of them, each naming its channel, message number and record.
    #[serde(default)]
    pub skipped_message_errors: Vec<String>,
    /// The input had its summary (it was closed properly).
    pub input_had_summary: bool,
    /// Chunks of the input that were read.
    pub chunks_read: u64,
    /// Per channel, in file order.
    pub channels: Vec<RecoveredChannel>,
    /// Channels that are not flexlab's, copied as they were (`messages`: how many).
    #[serde(default)]
    pub foreign: Vec<ForeignChannel>,
    /// The rebuilt file (its gaps are the kept messages' sample-index accounting).
    pub output_summary: SessionSummary,
}

impl RecoveryReport {
    /// Messages kept over all channels, foreign ones included.
    pub fn messages(&self) -> u64 {
        self.channels.iter().map(|c| c.messages).sum::<u64>()
            + self.foreign.iter().map(|c| c.messages).sum::<u64>()
    }
}

/// Read every complete, valid chunk and record of `input` (no summary needed; damaged
/// chunks whose framing is intact are skipped, a message that does not decode is skipped
/// alone and counted, reading stops at a torn record) and write a
/// complete MCAP to `output`: schemas, channels, metadata, the messages with their original
/// times and sequence numbers, `flexlab.recovery`, `flexlab.gaps`, `flexlab.summary`,
/// summary and indexes.
pub fn recover(
    input: impl AsRef<Path>,
    output: impl AsRef<Path>,
) -> Result<RecoveryReport, RecoverError> {
    let (input, output) = (input.as_ref(), output.as_ref());
    let in_name = input.display().to_string();
    if let (Ok(a), Ok(b)) = (input.canonicalize(), output.canonicalize()) {
        if a == b {
            return Err(RecoverError::SameFile(in_name));
        }
    }
    let input_bytes = std::fs::metadata(input)
        .map_err(|source| ReadError::Io {
            file: in_name.clone(),
            source,
        })?
        .len();
    let mut reader = SessionReader::open(input)?
        .skip_damaged_chunks(true)
        .keep_foreign(true);
    let mut writer: Option<SessionWriter> = None;
    let mut copied_meta = 0usize;
    let mut channels: Vec<RecoveredChannel> = Vec::new();
    let mut stopped_by = None;
    let mut foreign_payload = Vec::new();

    loop {
        let m = match reader.next_any() {
            None => break,
            Some(Err(e)) => {
                // A file that does not even start right is not recoverable.
                if matches!(e, ReadError::NotMcap { .. } | ReadError::Io { .. }) {
                    return Err(e.into());
                }
                stopped_by = Some(e.to_string());
                break;
            }
            Some(Ok(AnyMessage::Foreign(f))) => {
                let (id, sequence, log, publish) =
                    (f.channel.id, f.sequence, f.log_time_ns, f.publish_time_ns);
                foreign_payload.clear();
                foreign_payload.extend_from_slice(f.payload);
                let w = ensure_writer(&mut writer, &reader, output)?;
                copy_metadata(w, &reader, &mut copied_meta)?;
                if let Some(channel) = reader.foreign_channels().iter().find(|c| c.id == id) {
                    w.write_foreign(channel, sequence, log, publish, &foreign_payload)?;
                }
                continue;
            }
            Some(Ok(AnyMessage::Flexlab(m))) => m.to_owned(),
        };
        let w = ensure_writer(&mut writer, &reader, output)?;
        // Metadata read so far goes out before the messages that follow it.
        copy_metadata(w, &reader, &mut copied_meta)?;
        // A rig's `start` event begins a new run in the gap accounting (what the live
        // recorder does), so a restarted rig's samples are not counted as duplicates.
        if m.topic() == Topic::Events {
            if let Ok(e) = SessionEvent::decode(&*m.payload) {
                if e.is_rig_start() {
                    w.start_run(&m.channel.rig_id, e.rig_start_index())?;
                }
            }
        }
        w.write_inner(
            m.topic(),
            &m.channel.rig_id,
            m.log_time_ns,
            m.time_ns,
            m.index,
            Some(m.sequence),
            &m.payload,
        )?;
        let key = &m.channel.key;
        let i = match channels.iter().position(|c| &c.key == key) {
            Some(i) => i,
            None => {
                channels.push(RecoveredChannel {
                    key: key.clone(),
                    messages: 0,
                    last_index: None,
                    last_time_ns: None,
                    last_log_time_ns: None,
                });
                channels.len() - 1
            }
        };
        let ch = &mut channels[i];
        ch.messages += 1;
        ch.last_index = Some(m.index);
        ch.last_time_ns = Some(m.time_ns);
        ch.last_log_time_ns = Some(m.log_time_ns);
    }
    let mut w = match writer.take() {
        Some(w) => w,
        None => SessionWriter::create(output, info_from(&reader))?,
    };
    copy_metadata(&mut w, &reader, &mut copied_meta)?;
    let readable_until = reader.good_until();
    let skipped_chunks: Vec<String> = reader.damaged().iter().map(|e| e.to_string()).collect();
    let input_had_summary = reader.finished();
    let mut rec = BTreeMap::new();
    rec.insert("source".to_string(), in_name.clone());
    rec.insert("source_bytes".to_string(), input_bytes.to_string());
    rec.insert("readable_until".to_string(), readable_until.to_string());
    rec.insert(
        "source_had_summary".to_string(),
        input_had_summary.to_string(),
    );
    if let Some(why) = &stopped_by {
        rec.insert("stopped_by".to_string(), why.clone());
    }
    for (i, s) in skipped_chunks.iter().enumerate() {
        rec.insert(format!("skipped_chunk_{i}"), s.clone());
    }
    let skipped_messages = reader.bad_message_count();
    let skipped_message_errors: Vec<String> = reader
        .bad_messages()
        .iter()
        .map(|e| e.to_string())
        .collect();
    if skipped_messages > 0 {
        rec.insert("skipped_messages".to_string(), skipped_messages.to_string());
        for (i, s) in skipped_message_errors.iter().enumerate() {
            rec.insert(format!("skipped_message_{i}"), s.clone());
        }
    }
    let mut more = BTreeMap::new();
    more.insert(metadata::RECOVERY.to_string(), rec);
    let (output_summary, _) = w.finish_with(more)?;
    Ok(RecoveryReport {
        input: in_name,
        output: output.display().to_string(),
        input_bytes,
        readable_until,
        unreadable_bytes: input_bytes.saturating_sub(readable_until),
        stopped_by,
        skipped_chunks,
        skipped_messages,
        skipped_message_errors,
        input_had_summary,
        chunks_read: reader.chunks(),
        channels,
        foreign: reader.foreign_channels().to_vec(),
        output_summary,
    })
}

fn ensure_writer<'a>(
    writer: &'a mut Option<SessionWriter>,
    reader: &SessionReader,
    output: &Path,
) -> Result<&'a mut SessionWriter, RecoverError> {
    let w = match writer.take() {
        Some(w) => w,
        None => SessionWriter::create(output, info_from(reader))?,
    };
    Ok(writer.insert(w))
}

/// The source's `flexlab.recorder` info (or an empty one).
fn info_from(reader: &SessionReader) -> SessionInfo {
    reader
        .metadata()
        .iter()
        .find(|m| m.name == metadata::RECORDER)
        .map(|m| SessionInfo::from_metadata(&m.metadata))
        .unwrap_or_else(|| SessionInfo::new("", 0))
}

/// Copy the reader's metadata records not copied yet, except the ones the writer makes
/// itself (`flexlab.recorder` at create; `flexlab.gaps`, `flexlab.summary` and
/// `flexlab.recovery` at close). `flexlab.rig` goes through `set_rig_config`.
fn copy_metadata(
    w: &mut SessionWriter,
    reader: &SessionReader,
    copied: &mut usize,
) -> Result<(), RecoverError> {
    let all = reader.metadata();
    for m in &all[(*copied).min(all.len())..] {
        match m.name.as_str() {
            metadata::RIG => {
                if let Some(toml) = m.metadata.get("toml") {
                    w.set_rig_config(toml)?;
                }
            }
            metadata::RECORDER | metadata::GAPS | metadata::SUMMARY | metadata::RECOVERY => {}
            _ => w.write_raw_metadata(&m.name, m.metadata.clone())?,
        }
    }
    *copied = all.len();
    Ok(())
}
