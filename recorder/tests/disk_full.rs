//! A full disk while recording: the error names the OS error (ENOSPC, "No space left on
//! device"), the file and the way back (`flexlab recover`), and what was written before it
//! is recoverable: every chunk completed before the disk filled is kept.
//!
//! No real disk is filled: the session writer runs over a stream that accepts `limit`
//! bytes, writes what fits of the write that crosses it, then fails with
//! `from_raw_os_error(28)` as the kernel does.

use std::io::{Cursor, Seek, SeekFrom, Write};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use flexlab_recorder::synthetic::{self, RIG_TOML};
use flexlab_recorder::{read_session, recover, SessionInfo, SessionReader, SessionWriter, Topic};

const RIG: &str = "lab1";
const SAMPLES: u64 = 1000;
const ENOSPC: i32 = 28;

/// A stream of `limit` bytes of room (the bytes are shared with the test).
struct FullDisk {
    bytes: Arc<Mutex<Cursor<Vec<u8>>>>,
    limit: u64,
}

impl Write for FullDisk {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let mut c = self.bytes.lock().expect("lock");
        let room = self.limit.saturating_sub(c.position()) as usize;
        if room == 0 && !buf.is_empty() {
            return Err(std::io::Error::from_raw_os_error(ENOSPC));
        }
        let n = buf.len().min(room);
        c.write_all(&buf[..n])?;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for FullDisk {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.bytes.lock().expect("lock").seek(pos)
    }
}

fn info() -> SessionInfo {
    let mut i = SessionInfo::new("testhost", 1_700_000_000_000_000_000);
    i.rig_id = Some(RIG.into());
    i
}

/// Write the synthetic session over a disk of `limit` bytes: the bytes on "disk" and the
/// first error.
fn record_on(limit: u64) -> (Vec<u8>, Option<String>) {
    let bytes = Arc::new(Mutex::new(Cursor::new(Vec::new())));
    let disk = FullDisk {
        bytes: bytes.clone(),
        limit,
    };
    let run = || -> Result<(), flexlab_recorder::WriteError> {
        let mut w = SessionWriter::new(disk, "disk.mcap", info())?;
        w.write(Topic::Config, RIG, 0, 0, 0, RIG_TOML.as_bytes())?;
        synthetic::write_samples(&mut w, RIG, 0..SAMPLES)?;
        w.finish()?;
        Ok(())
    };
    // On error the writer is dropped inside `run` (its last attempt to finish fails too).
    let err = run().err().map(|e| e.to_string());
    let bytes = bytes.lock().expect("lock").get_ref().clone();
    (bytes, err)
}

/// `(end offset, messages)` of every chunk of a complete file, from its summary.
fn chunk_ends(bytes: &[u8]) -> Vec<(u64, u64)> {
    let summary = mcap::Summary::read(bytes)
        .expect("summary parses")
        .expect("file has a summary");
    summary
        .chunk_indexes
        .iter()
        .map(|ci| {
            if ci.message_index_offsets.is_empty() {
                return (ci.chunk_start_offset + ci.chunk_length, 0);
            }
            let n = summary
                .read_message_indexes(bytes, ci)
                .expect("message indexes")
                .values()
                .map(|v| v.len() as u64)
                .sum();
            (ci.chunk_start_offset + ci.chunk_length, n)
        })
        .collect()
}

struct TempDir(PathBuf);
impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn a_full_disk_names_enospc_and_keeps_every_complete_chunk() {
    let dir =
        TempDir(std::env::temp_dir().join(format!("flexlab-diskfull-{}", std::process::id())));
    std::fs::create_dir_all(&dir.0).expect("temp dir");
    let (full, err) = record_on(u64::MAX);
    assert!(err.is_none(), "{err:?}");
    let layout = chunk_ends(&full);
    assert!(layout.len() > 5, "{layout:?}");
    let data_end = layout.last().map(|c| c.0).expect("chunks");

    // Disk full in the middle of chunks, exactly at a chunk's end, one byte after it, and
    // in the summary.
    let mut limits: Vec<u64> = vec![layout[2].0, layout[2].0 + 1, data_end + 40];
    limits.extend(
        layout
            .windows(2)
            .skip(1)
            .step_by(3)
            .map(|w| (w[0].0 + w[1].0) / 2),
    );
    for limit in limits {
        let (bytes, err) = record_on(limit);
        let err = err.unwrap_or_else(|| panic!("limit {limit}: no error"));
        for want in [
            "disk.mcap",
            "No space left on device",
            "ENOSPC",
            "flexlab recover disk.mcap",
        ] {
            assert!(err.contains(want), "limit {limit}: `{want}` not in: {err}");
        }
        assert!(!err.contains("I/O error from writing"), "{err}");
        assert_eq!(
            bytes.len() as u64,
            limit,
            "everything that fitted was written"
        );

        // The messages of the chunks complete before the disk filled.
        let kept: u64 = layout
            .iter()
            .take_while(|(end, _)| *end <= limit)
            .map(|c| c.1)
            .sum();
        assert!(kept > 0);
        let torn = dir.0.join(format!("torn-{limit}.mcap"));
        std::fs::write(&torn, &bytes).expect("write torn");
        // The reader streams them all before stopping at the torn tail.
        let mut reader = SessionReader::open(&torn).expect("open");
        let mut read = 0u64;
        while let Some(Ok(_)) = reader.next_view() {
            read += 1;
        }
        assert_eq!(read, kept, "limit {limit}: streamed");
        // `recover` rebuilds a complete session with exactly those messages, bit for bit.
        let out = dir.0.join(format!("recovered-{limit}.mcap"));
        let report = recover(&torn, &out).unwrap_or_else(|e| panic!("limit {limit}: {e}"));
        assert_eq!(report.messages(), kept, "limit {limit}: recovered");
        let s = read_session(&out).expect("recovered file reads");
        assert!(s.finished);
        assert_eq!(s.rig_config(), Some(RIG_TOML));
        let whole = read_session_bytes(&full, &dir, "whole.mcap");
        for (a, b) in s.messages.iter().zip(&whole) {
            assert_eq!((a.sequence, &a.payload), (b.sequence, &b.payload));
        }
    }
}

#[test]
fn a_full_disk_at_create_is_named_too() {
    let (_, err) = record_on(20);
    let err = err.expect("creating on a full disk fails");
    assert!(
        err.contains("disk.mcap") && err.contains("No space left on device (os error 28, ENOSPC)"),
        "{err}"
    );
}

fn read_session_bytes(
    bytes: &[u8],
    dir: &TempDir,
    name: &str,
) -> Vec<flexlab_recorder::RecordedMessage> {
    let path = dir.0.join(name);
    std::fs::write(&path, bytes).expect("write");
    read_session(&path).expect("read").messages
}
