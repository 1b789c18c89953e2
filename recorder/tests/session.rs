//! The log layer end to end on files: write, read back bit for bit, chunk bounds, crash and
//! truncation recovery, corruption and garbage.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use flexlab_recorder::synthetic::{self, RIG_TOML, TS_NS};
use flexlab_recorder::{
    read_session, recover, IndexRange, ReadError, SessionInfo, SessionReader, SessionWriter, Topic,
    WriterOptions,
};
use flexlab_schemas::{
    ActuatorEncoder, AuxEncoders, ControllerEstimate, CurrentCommand, MotorCurrent, SessionEvent,
};

const RIG: &str = "lab1";

struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("flexlab-recorder-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("temp dir");
        Self(dir)
    }
    fn path(&self, file: &str) -> PathBuf {
        self.0.join(file)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn info() -> SessionInfo {
    let mut i = SessionInfo::new("testhost", 1_700_000_000_123_456_789);
    i.extra.insert("command".into(), "flexlab record".into());
    i
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Messages per chunk, chunk by chunk, from the file's summary (chunk + message indexes).
fn chunk_layout(bytes: &[u8]) -> Vec<(mcap::records::ChunkIndex, u64)> {
    let summary = mcap::Summary::read(bytes)
        .expect("summary parses")
        .expect("file has a summary");
    summary
        .chunk_indexes
        .iter()
        .map(|ci| {
            if ci.message_index_offsets.is_empty() {
                return (ci.clone(), 0);
            }
            let idx = summary
                .read_message_indexes(bytes, ci)
                .expect("message indexes");
            let n: usize = idx.values().map(|v| v.len()).sum();
            (ci.clone(), n as u64)
        })
        .collect()
}

#[test]
fn synthetic_session_reads_back_bit_exactly() {
    let dir = TempDir::new("bitexact");
    let path = dir.path("session.mcap");
    let n = 3000;
    let summary = synthetic::write_session(&path, RIG, n, info()).expect("write");
    let events = n.div_ceil(synthetic::EVENT_EVERY);
    assert_eq!(summary.messages, 5 * n + events);
    assert_eq!(summary.bytes, std::fs::metadata(&path).expect("stat").len());
    for c in &summary.channels {
        assert!(c.gaps.is_clean(), "{}: {:?}", c.key, c.gaps);
    }

    let s = read_session(&path).expect("read");
    assert!(s.finished);
    assert_eq!(s.messages.len() as u64, summary.messages);
    let keys: Vec<&str> = s.channels.iter().map(|c| c.key.as_str()).collect();
    assert_eq!(
        keys,
        [
            "flexlab/lab1/actuator/current",
            "flexlab/lab1/actuator/encoder",
            "flexlab/lab1/aux/encoders",
            "flexlab/lab1/command/current",
            "flexlab/lab1/controller/estimate",
            "flexlab/lab1/events",
        ]
    );
    // Metadata: exact rig TOML, the recorder's facts, a clean gap report.
    assert_eq!(s.rig_config(), Some(RIG_TOML));
    let rec = s.recorder().expect("flexlab.recorder");
    assert_eq!(rec.get("host").map(String::as_str), Some("testhost"));
    assert_eq!(
        rec.get("start_time_ns").map(String::as_str),
        Some("1700000000123456789")
    );
    assert_eq!(
        rec.get("command").map(String::as_str),
        Some("flexlab record")
    );
    assert_eq!(
        rec.get("version").map(String::as_str),
        Some(flexlab_recorder::RECORDER_VERSION)
    );
    let gaps = s.gaps().expect("gaps parse").expect("gaps written");
    assert_eq!(gaps.len(), 6);
    assert!(gaps.values().all(|g| g.is_clean()));
    assert_eq!(gaps["flexlab/lab1/actuator/encoder"].received, n);
    let sm = s.metadata("flexlab.summary").expect("flexlab.summary");
    assert_eq!(sm["messages"], summary.messages.to_string());

    // Times, sequence numbers, and every value bit for bit.
    let mut per_channel: BTreeMap<&str, u32> = BTreeMap::new();
    for m in &s.messages {
        let seq = per_channel.entry(m.channel.key.as_str()).or_default();
        assert_eq!(m.sequence, *seq, "{}", m.channel.key);
        *seq += 1;
        assert_eq!(m.time_ns, m.index * TS_NS);
        assert_eq!(m.log_time_ns, m.time_ns + synthetic::LATENCY_NS);
    }
    let cur: Vec<MotorCurrent> = s.decode_all().expect("decode");
    let enc: Vec<ActuatorEncoder> = s.decode_all().expect("decode");
    let aux: Vec<AuxEncoders> = s.decode_all().expect("decode");
    let cmd: Vec<CurrentCommand> = s.decode_all().expect("decode");
    let est: Vec<ControllerEstimate> = s.decode_all().expect("decode");
    let ev: Vec<SessionEvent> = s.decode_all().expect("decode");
    assert_eq!(cur.len() as u64, n);
    assert_eq!(ev.len() as u64, events);
    let mut negative_zero = 0;
    for k in 0..n {
        let want = synthetic::sample(k);
        let i = k as usize;
        assert_eq!(cur[i].index, k);
        assert_eq!(cur[i].current().to_bits(), want.current.current().to_bits());
        assert_eq!(
            bits(&[enc[i].position(), enc[i].velocity()]),
            bits(&[want.encoder.position(), want.encoder.velocity()])
        );
        negative_zero += usize::from(enc[i].velocity().to_bits() == (-0.0f64).to_bits());
        assert_eq!(bits(&aux[i].positions), bits(&want.aux.positions));
        assert_eq!(cmd[i].current().to_bits(), want.command.current().to_bits());
        assert_eq!(cmd[i].saturated, want.command.saturated);
        assert_eq!(bits(&est[i].state), bits(&want.estimate.state));
        assert_eq!(
            bits(&[
                est[i].disturbance(),
                est[i].reaction_force(),
                est[i].command()
            ]),
            bits(&[
                want.estimate.disturbance(),
                want.estimate.reaction_force(),
                want.estimate.command()
            ])
        );
        assert_eq!(est[i].mode, "lqr");
    }
    assert!(negative_zero > 10, "the session exercises -0.0");
    for (e, k) in ev
        .iter()
        .zip((0..n).step_by(synthetic::EVENT_EVERY as usize))
    {
        assert_eq!(Some(e), synthetic::sample(k).event.as_ref());
    }
}

#[test]
fn chunks_are_bounded_by_time_and_by_size() {
    let dir = TempDir::new("chunks");
    // Time-bounded: 3 s at 1 kHz, ~15 kB per 100 ms.
    let path = dir.path("time.mcap");
    let summary = synthetic::write_session(&path, RIG, 3000, info()).expect("write");
    let bytes = std::fs::read(&path).expect("read");
    let all = chunk_layout(&bytes);
    assert_eq!(all.len() as u64, summary.chunks);
    // The channel definitions have a chunk of their own, before any message.
    assert_eq!(all[0].1, 0);
    let layout: Vec<_> = all.into_iter().filter(|(_, n)| *n > 0).collect();
    assert!((29..=31).contains(&layout.len()), "{} chunks", layout.len());
    let total: u64 = layout.iter().map(|(_, n)| n).sum();
    assert_eq!(total, summary.messages);
    for (ci, _) in &layout {
        let span = ci.message_end_time - ci.message_start_time;
        assert!(span < 100_000_000, "chunk spans {span} ns");
        assert!(ci.uncompressed_size <= 1 << 20);
        assert_eq!(ci.compression, "zstd");
        assert!(ci.compressed_size < ci.uncompressed_size);
    }
    // All but the last chunk span 99 ms of log time (100 samples at 1 ms).
    for (ci, _) in &layout[..layout.len() - 1] {
        assert_eq!(ci.message_end_time - ci.message_start_time, 99_000_000);
    }

    // Size-bounded (256 KiB here): 10 kB events, all received within 1 ms.
    let path = dir.path("size.mcap");
    let max = 256 * 1024;
    let mut i = info();
    i.options.chunk_max_bytes = max;
    let mut w = SessionWriter::create(&path, i).expect("create");
    let detail = "x".repeat(10_000);
    for k in 0..125u64 {
        let e = prost::Message::encode_to_vec(&SessionEvent::new(k, k, "big", detail.clone()));
        w.write(Topic::Events, RIG, 1_000 + k, k, k, &e)
            .expect("write");
    }
    let summary = w.finish().expect("finish");
    let bytes = std::fs::read(&path).expect("read");
    let all = chunk_layout(&bytes);
    assert_eq!(all.len() as u64, summary.chunks);
    let layout: Vec<_> = all.into_iter().filter(|(_, n)| *n > 0).collect();
    assert_eq!(layout.len(), 5, "125 × ~10 kB in ≤ 256 KiB chunks");
    for (i, (ci, n)) in layout.iter().enumerate() {
        assert!(ci.uncompressed_size <= max, "{}", ci.uncompressed_size);
        if i + 1 < layout.len() {
            assert!(ci.uncompressed_size > max - 10_100, "chunk {i} is full");
            assert!(*n >= 25);
        }
    }
    assert_eq!(read_session(&path).expect("read").messages.len(), 125);
}

#[test]
fn tick_closes_a_quiet_chunk_on_time() {
    let dir = TempDir::new("tick");
    let path = dir.path("tick.mcap");
    let mut w = SessionWriter::create(&path, info()).expect("create");
    synthetic::write_samples(&mut w, RIG, 0..10).expect("write");
    assert_eq!(w.chunks(), 1, "the channel definitions");
    assert!(!w.tick(50_000_000).expect("tick"));
    // Nothing is on disk yet past the header: a crash now loses the 10 samples.
    assert!(read_session(&path).expect("read").messages.is_empty());
    assert!(w.tick(100_040_000).expect("tick"));
    assert_eq!(w.chunks(), 2);
    // The chunk is on disk now, before finish.
    let s = read_session(&path).expect("read unfinished file");
    assert!(!s.finished);
    assert_eq!(s.messages.len(), 10 * 5 + 1);
    w.finish().expect("finish");
}

/// The messages of the full file that lie in chunks complete before `cut`.
fn expected_kept(layout: &[(mcap::records::ChunkIndex, u64)], cut: u64) -> u64 {
    layout
        .iter()
        .take_while(|(ci, _)| ci.chunk_start_offset + ci.chunk_length <= cut)
        .map(|(_, n)| n)
        .sum()
}

fn check_recovered(full: &[flexlab_recorder::RecordedMessage], out: &Path, kept: u64) {
    let s = read_session(out).expect("recovered file reads");
    assert!(s.finished, "recovered file has a summary");
    assert_eq!(s.messages.len() as u64, kept);
    for (a, b) in s.messages.iter().zip(full) {
        assert_eq!(
            (
                &a.channel.key,
                a.sequence,
                a.index,
                a.time_ns,
                a.log_time_ns,
                &a.payload
            ),
            (
                &b.channel.key,
                b.sequence,
                b.index,
                b.time_ns,
                b.log_time_ns,
                &b.payload
            )
        );
    }
    // Contiguous per channel from 0, and the gap report says so.
    let gaps = s.gaps().expect("gaps").expect("gaps written");
    for (key, g) in &gaps {
        assert_eq!(g.missing, 0, "{key}");
        assert_eq!(g.duplicates, 0, "{key}");
    }
    if kept > 0 {
        // The rig configuration precedes the first message.
        assert_eq!(s.rig_config(), Some(RIG_TOML));
    }
    assert!(s.metadata("flexlab.recovery").is_some());
}

#[test]
fn truncation_recovers_exactly_the_complete_chunks() {
    let dir = TempDir::new("truncate");
    let path = dir.path("full.mcap");
    synthetic::write_session(&path, RIG, 1000, info()).expect("write");
    let bytes = std::fs::read(&path).expect("read");
    let layout = chunk_layout(&bytes);
    let full = read_session(&path).expect("read").messages;
    let data_end = layout
        .last()
        .map(|(ci, _)| ci.chunk_start_offset + ci.chunk_length);
    let data_end = data_end.expect("chunks");

    // Cut points: around every chunk's end, and arbitrary points in between.
    let mut cuts: Vec<u64> = layout
        .iter()
        .flat_map(|(ci, _)| {
            let end = ci.chunk_start_offset + ci.chunk_length;
            [
                end - 1,
                end,
                end + 1,
                ci.chunk_start_offset + ci.chunk_length / 2,
            ]
        })
        .collect();
    cuts.extend((0..20).map(|i| 1 + i * data_end / 20));
    cuts.push(bytes.len() as u64 - 3);
    let cut_file = dir.path("cut.mcap");
    let out = dir.path("recovered.mcap");
    for cut in cuts {
        std::fs::write(&cut_file, &bytes[..cut as usize]).expect("write cut");
        let report = recover(&cut_file, &out).unwrap_or_else(|e| panic!("cut {cut}: {e}"));
        let kept = if cut >= data_end {
            full.len() as u64
        } else {
            expected_kept(&layout, cut)
        };
        assert_eq!(report.messages(), kept, "cut at {cut}");
        assert!(report.readable_until <= cut);
        assert_eq!(report.unreadable_bytes, cut - report.readable_until);
        check_recovered(&full, &out, kept);
        // Lost: at most one chunk, i.e. less than 100 ms of samples, per channel.
        if cut < data_end {
            let enc = report
                .channels
                .iter()
                .find(|c| c.key == "flexlab/lab1/actuator/encoder");
            let last = enc.and_then(|c| c.last_index);
            let first_lost = last.map_or(0, |l| l + 1);
            let lost_chunk = layout
                .iter()
                .find(|(ci, _)| ci.chunk_start_offset + ci.chunk_length > cut);
            if let Some((ci, _)) = lost_chunk {
                // Everything before the straddling chunk is kept.
                assert!(first_lost * TS_NS + synthetic::LATENCY_NS >= ci.message_start_time);
            }
        }
        // The plain reader of the cut file: everything up to the cut, then a clear error.
        if cut < data_end && cut > 8 {
            let mut n = 0u64;
            let mut err = None;
            for m in SessionReader::open(&cut_file).expect("open") {
                match m {
                    Ok(_) => n += 1,
                    Err(e) => err = Some(e),
                }
            }
            assert_eq!(n, kept, "cut {cut}");
            if let Some(e) = err {
                let msg = e.to_string();
                assert!(msg.starts_with(&cut_file.display().to_string()), "{msg}");
                assert!(matches!(e, ReadError::Truncated { .. }), "{msg}");
                assert!(msg.contains("truncated at byte"), "{msg}");
            }
        }
    }
}

#[test]
fn killed_recorder_loses_at_most_the_open_chunk() {
    let dir = TempDir::new("kill");
    let path = dir.path("killed.mcap");
    let mut w = SessionWriter::create(&path, info()).expect("create");
    w.set_rig_config(RIG_TOML).expect("config");
    synthetic::write_samples(&mut w, RIG, 0..1550).expect("write");
    // kill -9: no finish, nothing in user-space buffers reaches the file.
    std::mem::forget(w);
    let s = read_session(&path).expect("a killed recorder's file reads");
    assert!(!s.finished);
    assert_eq!(s.rig_config(), Some(RIG_TOML));
    let enc: Vec<u64> = s
        .messages_on(Topic::ActuatorEncoder)
        .map(|m| m.index)
        .collect();
    assert_eq!(enc, (0..enc.len() as u64).collect::<Vec<_>>(), "contiguous");
    let lost = 1550 - enc.len() as u64;
    assert!(lost > 0 && lost <= 100, "lost {lost} samples (≤ 100 ms)");

    let out = dir.path("recovered.mcap");
    let report = recover(&path, &out).expect("recover");
    assert!(!report.input_had_summary);
    assert_eq!(report.stopped_by, None, "the file ends on a chunk boundary");
    assert_eq!(report.unreadable_bytes, 0);
    for c in &report.channels {
        if c.key != "flexlab/lab1/events" {
            assert_eq!(c.last_index, Some(1549 - lost), "{}", c.key);
            assert_eq!(c.messages, 1550 - lost);
        }
    }
    check_recovered(&s.messages, &out, s.messages.len() as u64);
}

#[test]
fn corrupted_chunk_names_file_chunk_and_channels_and_recover_skips_it() {
    let dir = TempDir::new("corrupt");
    let path = dir.path("session.mcap");
    synthetic::write_session(&path, RIG, 1000, info()).expect("write");
    let mut bytes = std::fs::read(&path).expect("read");
    let layout = chunk_layout(&bytes);
    // The fourth chunk of messages (samples 300..=399); chunk 0 holds the definitions.
    let (no, (ci, _)) = layout
        .iter()
        .enumerate()
        .filter(|(_, (_, n))| *n > 0)
        .nth(3)
        .expect("chunk");
    // A byte in the middle of chunk 3's compressed records.
    let at = (ci.chunk_start_offset + ci.chunk_length / 2) as usize;
    bytes[at] ^= 0x20;
    let bad = dir.path("bad.mcap");
    std::fs::write(&bad, &bytes).expect("write");
    let err = read_session(&bad).expect_err("corrupt chunk");
    let msg = err.to_string();
    let name = bad.display().to_string();
    assert!(msg.starts_with(&format!("{name}: ")), "{msg}");
    assert!(
        msg.contains(&format!("chunk {no} (file record "))
            && msg.contains(&format!("at byte {}", ci.chunk_start_offset)),
        "{msg}"
    );
    assert!(msg.contains("CRC") || msg.contains("zstd"), "{msg}");
    if msg.contains("CRC") {
        assert!(msg.contains("flexlab/lab1/actuator/encoder"), "{msg}");
    }
    let loc = err.location().expect("location");
    assert_eq!(
        (loc.chunk, loc.offset),
        (Some(no as u64), ci.chunk_start_offset)
    );

    // recover skips the damaged chunk and keeps the rest; the gap report names its samples.
    let out = dir.path("recovered.mcap");
    let report = recover(&bad, &out).expect("recover");
    assert_eq!(report.skipped_chunks.len(), 1, "{report:?}");
    assert!(report.skipped_chunks[0].contains(&format!("chunk {no} ")));
    let s = read_session(&out).expect("read recovered");
    let gaps = s.gaps().expect("gaps").expect("written");
    let g = &gaps["flexlab/lab1/actuator/encoder"];
    // Chunk 3 holds samples 300..=399 (100 ms chunks of 1 ms samples).
    assert_eq!(
        g.segments[0].missing,
        vec![IndexRange {
            first: 300,
            last: 399
        }]
    );
    assert_eq!(s.messages_on(Topic::ActuatorEncoder).count(), 900);
}

#[test]
fn bad_payload_names_channel_and_message() {
    let dir = TempDir::new("payload");
    let path = dir.path("session.mcap");
    let mut w = SessionWriter::create(&path, info()).expect("create");
    synthetic::write_samples(&mut w, RIG, 0..20).expect("write");
    // The writer does not decode: a truncated varint goes in as is.
    w.write(
        Topic::ActuatorEncoder,
        RIG,
        21_000_000,
        21_000_000,
        21,
        &[0x08],
    )
    .expect("write");
    synthetic::write_samples(&mut w, RIG, 22..30).expect("write");
    w.finish().expect("finish");
    // Skipped alone, named; the rest of its chunk is read.
    let s = read_session(&path).expect("one bad message is no damage");
    assert_eq!(s.skipped_count, 1);
    assert_eq!(s.messages_on(Topic::ActuatorEncoder).count(), 28);
    let msg = s.skipped[0].clone();
    assert!(
        msg.contains("channel flexlab/lab1/actuator/encoder, message 101, record "),
        "{msg}"
    );
    assert!(
        msg.contains("of chunk 1") && msg.contains("at byte "),
        "{msg}"
    );
}

#[test]
fn a_flexlab_key_with_another_schema_is_a_foreign_channel() {
    let dir = TempDir::new("schema");
    let path = dir.path("foreign.mcap");
    {
        let f = std::io::BufWriter::new(std::fs::File::create(&path).expect("create"));
        let mut w = mcap::Writer::new(f).expect("mcap");
        let sid = w
            .add_schema("foo.Bar", "jsonschema", b"{}")
            .expect("schema");
        let cid = w
            .add_channel(
                sid,
                "flexlab/lab1/actuator/current",
                "json",
                &BTreeMap::new(),
            )
            .expect("channel");
        let h = mcap::records::MessageHeader {
            channel_id: cid,
            sequence: 0,
            log_time: 1,
            publish_time: 1,
        };
        w.write_to_known_channel(&h, b"{}").expect("message");
        w.finish().expect("finish");
    }
    // Not damage: the channel is listed as foreign, with what it is and why, its message
    // counted and skipped.
    let s = read_session(&path).expect("a foreign channel is no error");
    assert!(s.messages.is_empty() && s.finished);
    assert_eq!(s.foreign.len(), 1, "{:?}", s.foreign);
    let f = &s.foreign[0];
    assert_eq!(f.topic, "flexlab/lab1/actuator/current");
    assert_eq!(
        (f.schema.as_str(), f.schema_encoding.as_str()),
        ("foo.Bar", "jsonschema")
    );
    assert_eq!(f.messages, 1);
    assert!(
        f.why.contains("jsonschema") && f.why.contains("protobuf"),
        "{}",
        f.why
    );
    // Recovery keeps it as it was.
    let report = recover(&path, dir.path("out.mcap")).expect("recover runs");
    assert_eq!(report.messages(), 1);
    assert!(report.stopped_by.is_none(), "{:?}", report.stopped_by);
    let back = read_session(dir.path("out.mcap")).expect("recovered");
    assert_eq!(back.foreign.len(), 1);
    assert_eq!(back.foreign[0].messages, 1);
}

#[test]
fn gap_report_in_the_file_names_missing_ranges_and_restarts() {
    let dir = TempDir::new("gaps");
    let path = dir.path("gaps.mcap");
    let mut w = SessionWriter::create(&path, info()).expect("create");
    let rig_a = (0..500).filter(|k| !(100..=104).contains(k) && *k != 300);
    // The rig restarts after 499; the first 3 samples of the new run are lost.
    let rig_b = 3..200u64;
    let mut t = 0;
    for k in rig_a.chain(rig_b) {
        t += TS_NS;
        let p = prost::Message::encode_to_vec(&MotorCurrent::new(k, k * TS_NS, 0.1));
        w.write(Topic::ActuatorCurrent, RIG, t, k * TS_NS, k, &p)
            .expect("write");
    }
    let summary = w.finish().expect("finish");
    let g = &summary
        .channel("flexlab/lab1/actuator/current")
        .expect("channel")
        .gaps;
    assert_eq!(g.restarts, 1);
    let ranges: Vec<(usize, IndexRange)> = g.missing_ranges().collect();
    assert_eq!(
        ranges,
        vec![
            (
                0,
                IndexRange {
                    first: 100,
                    last: 104
                }
            ),
            (
                0,
                IndexRange {
                    first: 300,
                    last: 300
                }
            ),
            (1, IndexRange { first: 0, last: 2 }),
        ]
    );
    let s = read_session(&path).expect("read");
    let from_file = s.gaps().expect("gaps").expect("written");
    assert_eq!(&from_file["flexlab/lab1/actuator/current"], g);
}

/// xorshift64*: deterministic bytes without a dependency.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
}

fn read_all_quietly(path: &Path) -> usize {
    let mut n = 0;
    if let Ok(r) = SessionReader::open(path) {
        for m in r {
            if m.is_err() {
                break;
            }
            n += 1;
        }
    }
    n
}

#[test]
fn garbage_truncation_and_flipped_bytes_never_panic() {
    let dir = TempDir::new("fuzz");
    let path = dir.path("small.mcap");
    let opts = WriterOptions {
        chunk_max_span_ns: 20_000_000,
        ..Default::default()
    };
    let mut i = info();
    i.options = opts;
    synthetic::write_session(&path, RIG, 60, i).expect("write");
    let bytes = std::fs::read(&path).expect("read");
    let probe = dir.path("probe.mcap");
    let out = dir.path("out.mcap");

    // Random bytes, with and without a valid magic in front.
    let mut rng = Rng(0x1234_5678_9abc_def1);
    for len in [0usize, 1, 7, 8, 9, 17, 100, 1000, 5000] {
        for with_magic in [false, true] {
            let mut data: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
            if with_magic && len >= 8 {
                data[..8].copy_from_slice(mcap::MAGIC);
            }
            std::fs::write(&probe, &data).expect("write");
            assert!(read_session(&probe).is_err(), "{len} bytes");
            let _ = recover(&probe, &out);
        }
    }
    // Truncation at every 97th byte.
    for cut in (0..bytes.len()).step_by(97) {
        std::fs::write(&probe, &bytes[..cut]).expect("write");
        let _ = read_session(&probe);
        read_all_quietly(&probe);
        let _ = recover(&probe, &out);
    }
    // Flipped bytes all over the file (chunks, indexes, summary, footer).
    let full = read_all_quietly(&path);
    for at in (0..bytes.len()).step_by(53) {
        let mut data = bytes.clone();
        data[at] ^= 1 << (at % 8);
        std::fs::write(&probe, &data).expect("write");
        let n = read_all_quietly(&probe);
        assert!(n <= full);
        if let Ok(report) = recover(&probe, &out) {
            assert!(report.messages() <= full as u64);
            read_session(&out).expect("whatever recover writes reads back");
        }
    }
    // Huge declared lengths.
    for at in [8usize + 1, 30, 200] {
        let mut data = bytes.clone();
        if at + 8 <= data.len() {
            data[at..at + 8].copy_from_slice(&u64::MAX.to_le_bytes());
        }
        std::fs::write(&probe, &data).expect("write");
        let _ = read_session(&probe);
        let _ = recover(&probe, &out);
    }
}

#[test]
fn zstd_levels_reach_the_compressor_negative_ones_included() {
    // The default is zstd's fast level 1 (`-1`): a little larger than level 3 and much
    // faster to decompress. Were the level lost or mangled on its way through the mcap
    // writer (a `u32` there), -1 would come out as level 3 or as the maximum level 22,
    // both smaller than level 3's file, not larger.
    let dir = TempDir::new("levels");
    let n = 20_000;
    let mut size = BTreeMap::new();
    for level in [-1, 3, 19] {
        let path = dir.path(&format!("level{level}.mcap"));
        let mut i = info();
        i.options.compression_level = level;
        synthetic::write_session(&path, RIG, n, i).expect("write");
        let back = read_session(&path).expect("read");
        assert_eq!(
            back.messages_on(Topic::ActuatorCurrent).count() as u64,
            n,
            "level {level}"
        );
        size.insert(level, std::fs::metadata(&path).expect("size").len());
    }
    assert_eq!(
        WriterOptions::default().compression_level,
        flexlab_recorder::DEFAULT_ZSTD_LEVEL
    );
    assert!(size[&-1] > size[&3] && size[&3] > size[&19], "{size:?}");
}
