//! Writes the corpus of broken session files in `tests/corpus/` (committed; the test
//! `tests/tests/broken_files.rs` replays every one):
//! `cargo run -p flexlab-replay --example broken_corpus -- tests/corpus`.
//!
//! Also the files with foreign content (not broken: read, their foreign channels listed
//! and skipped): `ros2-bag.mcap` (a ROS 2 bag as rosbag2 writes it), `annotation-channel.mcap`
//! (a session with an extra JSON channel), `schemaless-channel.mcap` (a channel with schema
//! id 0).

use std::path::{Path, PathBuf};

use flexlab_model::RigConfig;
use flexlab_recorder::{ForeignChannel, SessionInfo, SessionWriter, Topic};
use flexlab_replay::simulated::SimulatedSession;
use flexlab_schemas::{ActuatorEncoder, MotorCurrent};
use prost::Message;

type Res<T> = Result<T, Box<dyn std::error::Error>>;

fn good(path: &Path, samples: u64) -> Res<()> {
    let mut session = SimulatedSession::lab("lab1", "corpus");
    // Small chunks, so a cut or a flipped byte hits the middle of the data.
    session.info.options.chunk_max_span_ns = 20_000_000;
    session.write(path, samples)?;
    Ok(())
}

/// One sample's records: (index, time, current, position, velocity).
type Edit = Vec<(u64, u64, f64, f64, f64)>;

/// A rig session written record by record, with `edit` deciding each sample's values.
fn raw(path: &Path, samples: u64, edit: impl Fn(u64) -> Edit) -> Res<()> {
    raw_hooked(path, samples, true, edit, |_, _| Ok(()))
}

/// [`raw`], the rig configuration in the header metadata if `config_first`, and `hook`
/// called after each sample's records (to write more: foreign messages, late metadata).
fn raw_hooked(
    path: &Path,
    samples: u64,
    config_first: bool,
    edit: impl Fn(u64) -> Edit,
    hook: impl Fn(u64, &mut SessionWriter) -> Res<()>,
) -> Res<()> {
    let cfg = RigConfig::lab();
    let mut info = SessionInfo::new("corpus", 0);
    info.rig_id = Some("lab1".into());
    if config_first {
        info.rig_config_toml = Some(cfg.to_toml());
    }
    let mut w = SessionWriter::create(path, info)?;
    let mut buf = Vec::new();
    for k in 0..samples {
        for sample in edit(k) {
            actuator(&mut w, &mut buf, sample)?;
        }
        hook(k, &mut w)?;
    }
    w.finish()?;
    Ok(())
}

/// Both actuator messages of one sample `(index, time, current, position, velocity)` of
/// rig `lab1`, encoded in `buf`.
fn actuator(
    w: &mut SessionWriter,
    buf: &mut Vec<u8>,
    (index, time_ns, current, position, velocity): (u64, u64, f64, f64, f64),
) -> Res<()> {
    buf.clear();
    MotorCurrent::new(index, time_ns, current).encode(buf)?;
    w.write(Topic::ActuatorCurrent, "lab1", time_ns, time_ns, index, buf)?;
    buf.clear();
    ActuatorEncoder::new(index, time_ns, position, velocity).encode(buf)?;
    w.write(Topic::ActuatorEncoder, "lab1", time_ns, time_ns, index, buf)?;
    Ok(())
}

/// Both actuator messages of a sample, as a forger would write them at `index`.
fn forged(w: &mut SessionWriter, index: u64, time_ns: u64) -> Res<()> {
    actuator(w, &mut Vec::new(), (index, time_ns, 9.0, 9.0, 9.0))
}

/// A CDR-encoded `std_msgs/msg/String`: encapsulation header (little endian), length with
/// the terminating NUL, the bytes, padding to 4.
fn cdr_string(text: &str) -> Vec<u8> {
    let mut b = vec![0x00, 0x01, 0x00, 0x00];
    b.extend_from_slice(&(text.len() as u32 + 1).to_le_bytes());
    b.extend_from_slice(text.as_bytes());
    b.push(0);
    while b.len() % 4 != 0 {
        b.push(0);
    }
    b
}

/// A ROS 2 bag as rosbag2's MCAP storage plugin writes it: profile `ros2`, `ros2msg`
/// schemas, `cdr` messages, zstd chunks, summary and indexes, a metadata record.
/// 2000 messages on /chatter (1 kHz), 200 on /rosout.
fn ros2_bag(dir: &Path) -> Res<()> {
    let f = std::io::BufWriter::new(std::fs::File::create(dir.join("ros2-bag.mcap"))?);
    let opts = mcap::WriteOptions::new()
        .profile("ros2")
        .library("flexlab broken_corpus (rosbag2-like)")
        .chunk_size(Some(16 * 1024));
    let mut w = opts.create(f)?;
    let s = w.add_schema("std_msgs/msg/String", "ros2msg", b"string data")?;
    let log = w.add_schema(
        "rcl_interfaces/msg/Log",
        "ros2msg",
        b"byte DEBUG=10\nbyte INFO=20\nbuiltin_interfaces/Time stamp\nuint8 level\n\
          string name\nstring msg\nstring file\nstring function\nuint32 line",
    )?;
    let mut md = std::collections::BTreeMap::new();
    md.insert(
        "offered_qos_profiles".to_string(),
        "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2".to_string(),
    );
    let chatter = w.add_channel(s, "/chatter", "cdr", &md)?;
    let rosout = w.add_channel(log, "/rosout", "cdr", &md)?;
    for k in 0..2000u64 {
        let t = 1_767_225_600_000_000_000 + k * 1_000_000;
        let header = |channel_id, sequence| mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(
            &header(chatter, k as u32),
            &cdr_string(&format!("hello world: {k}")),
        )?;
        if k % 10 == 0 {
            w.write_to_known_channel(&header(rosout, (k / 10) as u32), &cdr_string("tick"))?;
        }
    }
    let mut meta = std::collections::BTreeMap::new();
    meta.insert("ros_distro".to_string(), "jazzy".to_string());
    w.write_metadata(&mcap::records::Metadata {
        name: "rosbag2".into(),
        metadata: meta,
    })?;
    w.finish()?;
    Ok(())
}

/// The files with foreign content (module docs).
fn foreign_corpus(dir: &Path) -> Res<()> {
    ros2_bag(dir)?;
    let channel = |id, topic: &str, schema: Option<(&str, &str)>, encoding: &str| {
        let (schema_id, name, schema_encoding) = match schema {
            Some((n, e)) => (1, n.to_string(), e.to_string()),
            None => (0, String::new(), String::new()),
        };
        ForeignChannel {
            id,
            topic: topic.to_string(),
            schema_id,
            schema: name,
            schema_encoding,
            message_encoding: encoding.to_string(),
            metadata: Default::default(),
            why: String::new(),
            messages: 0,
            schema_data: br#"{"type":"object","properties":{"note":{"type":"string"}}}"#.to_vec(),
        }
    };
    // A flexlab session of 300 samples with a JSON annotation channel (a message every 10
    // samples), as a lab's own tool would add to it.
    let json = channel(
        40,
        "lab/annotations",
        Some(("lab.Annotation", "jsonschema")),
        "json",
    );
    raw_hooked(
        &dir.join("annotation-channel.mcap"),
        300,
        true,
        |k| vec![(k, k * 1_000_000, 0.0, 0.0, 0.0)],
        |k, w| {
            if k % 10 == 0 {
                let t = k * 1_000_000;
                let note = format!(r#"{{"note":"sample {k}"}}"#);
                w.write_foreign(&json, (k / 10) as u32, t, t, note.as_bytes())?;
            }
            Ok(())
        },
    )?;
    // The same with a channel that has no schema (schema id 0): raw bytes every 30 samples.
    let raw_bytes = channel(41, "/camera/raw", None, "application/octet-stream");
    raw_hooked(
        &dir.join("schemaless-channel.mcap"),
        300,
        true,
        |k| vec![(k, k * 1_000_000, 0.0, 0.0, 0.0)],
        |k, w| {
            if k % 30 == 0 {
                let t = k * 1_000_000;
                w.write_foreign(&raw_bytes, (k / 30) as u32, t, t, &[0xde, 0xad, 0xbe, 0xef])?;
            }
            Ok(())
        },
    )?;
    Ok(())
}

fn main() -> Res<()> {
    let dir = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "tests/corpus".into()),
    );
    std::fs::create_dir_all(&dir)?;
    damaged_copies(&dir)?;
    not_sessions(&dir)?;
    bad_values(&dir)?;
    unknown_schema(&dir)?;
    bad_parameters(&dir)?;
    undecodable_messages(&dir)?;
    late_metadata(&dir)?;
    forged_index(&dir)?;
    restarts(&dir)?;
    foreign_corpus(&dir)?;
    println!("corpus written to {}", dir.display());
    Ok(())
}

/// A good session of 400 samples, damaged: truncated in the middle of the data (a killed
/// recorder), and with one byte flipped inside a data chunk (bad CRC).
fn damaged_copies(dir: &Path) -> Res<()> {
    let tmp = dir.join("good.tmp");
    good(&tmp, 400)?;
    let bytes = std::fs::read(&tmp)?;
    std::fs::remove_file(&tmp)?;
    std::fs::write(dir.join("truncated.mcap"), &bytes[..bytes.len() / 2])?;
    let mut flipped = bytes.clone();
    let at = bytes.len() / 2;
    flipped[at] ^= 0x40;
    std::fs::write(dir.join("corrupt-chunk.mcap"), &flipped)?;
    Ok(())
}

/// Files that are no session: not an MCAP file at all, an empty file, and a metadata
/// record whose name claims 4 GiB in an 8-byte record (a reader must not reserve what
/// such a prefix declares).
fn not_sessions(dir: &Path) -> Res<()> {
    std::fs::write(
        dir.join("not-mcap.mcap"),
        b"flexlab? no: this is plain text\n",
    )?;
    std::fs::write(dir.join("empty.mcap"), b"")?;
    let mut huge = b"\x89MCAP0\r\n".to_vec();
    huge.push(0x01); // header: empty profile and library
    huge.extend(8u64.to_le_bytes());
    huge.extend([0u8; 8]);
    huge.push(0x0C); // metadata
    huge.extend(8u64.to_le_bytes());
    huge.extend(u32::MAX.to_le_bytes());
    huge.extend([0u8; 4]);
    std::fs::write(dir.join("huge-length.mcap"), &huge)?;
    Ok(())
}

/// Sessions of 300 samples with bad values: NaN and ∞ in the actuator signals, time going
/// backwards at sample 150, duplicated samples 100..=104 and a gap 200..=219.
fn bad_values(dir: &Path) -> Res<()> {
    raw(&dir.join("nan.mcap"), 300, |k| {
        let x = if k == 123 {
            f64::NAN
        } else if k == 200 {
            f64::INFINITY
        } else {
            0.0
        };
        vec![(k, k * 1_000_000, 0.0, x, 0.0)]
    })?;
    raw(&dir.join("time-backwards.mcap"), 300, |k| {
        let t = if k == 150 { 10 } else { k * 1_000_000 };
        vec![(k, t, 0.0, 0.0, 0.0)]
    })?;
    raw(&dir.join("duplicates-and-gap.mcap"), 300, |k| match k {
        100..=104 => vec![(k, k * 1_000_000, 0.0, 0.0, 0.0); 2],
        200..=219 => vec![],
        _ => vec![(k, k * 1_000_000, 0.0, 0.0, 0.0)],
    })?;
    Ok(())
}

/// An unknown schema: a plain MCAP with a JSON channel.
fn unknown_schema(dir: &Path) -> Res<()> {
    let f = std::io::BufWriter::new(std::fs::File::create(dir.join("unknown-schema.mcap"))?);
    let mut w = mcap::Writer::new(f)?;
    let schema = w.add_schema("acme.Thing", "jsonschema", b"{}")?;
    let ch = w.add_channel(schema, "acme/thing", "json", &Default::default())?;
    w.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 0,
            log_time: 0,
            publish_time: 0,
        },
        b"{}",
    )?;
    w.finish()?;
    Ok(())
}

/// Parameters that give no valid design: a chain with a negative stiffness in the logged
/// rig configuration (replay must refuse it with the field named).
fn bad_parameters(dir: &Path) -> Res<()> {
    let mut cfg = RigConfig::lab();
    cfg.chain.stiffness[1] = -250.0;
    let text = cfg.to_toml();
    let mut info = SessionInfo::new("corpus", 0);
    info.rig_id = Some("lab1".into());
    info.rig_config_toml = Some(text);
    let mut w = SessionWriter::create(dir.join("bad-parameters.mcap"), info)?;
    let mut buf = Vec::new();
    for k in 0..50u64 {
        buf.clear();
        MotorCurrent::new(k, k * 1_000_000, 0.0).encode(&mut buf)?;
        w.write(Topic::ActuatorCurrent, "lab1", k, k * 1_000_000, k, &buf)?;
    }
    w.finish()?;
    Ok(())
}

/// Two messages that do not decode among genuine ones (a foreign writer, or a recorder
/// that does not quarantine them): after sample 150 a payload whose stamp is not protobuf
/// (message 302), after sample 200 a current whose body is cut (message 403). Each costs
/// itself only: all 300 samples replay.
fn undecodable_messages(dir: &Path) -> Res<()> {
    raw_hooked(
        &dir.join("undecodable-message.mcap"),
        300,
        true,
        |k| vec![(k, k * 1_000_000, 0.0, 0.0, 0.0)],
        |k, w| {
            let t = k * 1_000_000;
            match k {
                150 => w.write(Topic::ActuatorCurrent, "lab1", t, t, k, &[0xff; 4])?,
                200 => {
                    let mut buf = Vec::new();
                    MotorCurrent::new(k, t, 1.0).encode(&mut buf)?;
                    buf.extend([0x1a, 0x7f]);
                    w.write(Topic::ActuatorCurrent, "lab1", t, t, k, &buf)?;
                }
                _ => {}
            }
            Ok(())
        },
    )
}

/// The rig configuration and the experiment recorded after the first samples (the
/// recorder started before the rig): replay finds them.
fn late_metadata(dir: &Path) -> Res<()> {
    raw_hooked(
        &dir.join("late-metadata.mcap"),
        300,
        false,
        |k| vec![(k, k * 1_000_000, 0.0, 0.0, 0.0)],
        |k, w| {
            if k == 20 {
                w.set_rig_config(&RigConfig::lab().to_toml())?;
                let exp = [
                    ("name".to_string(), "late".to_string()),
                    ("parameters".to_string(), "{}".to_string()),
                ];
                w.write_raw_metadata("flexlab.experiment", exp.into())?;
            }
            Ok(())
        },
    )
}

/// Forged samples far ahead (2^63, then u64::MAX) after sample 100: quarantined, never
/// adopted; every genuine sample replays.
fn forged_index(dir: &Path) -> Res<()> {
    raw_hooked(
        &dir.join("forged-index.mcap"),
        300,
        true,
        |k| vec![(k, k * 1_000_000, 0.0, 0.0, 0.0)],
        |k, w| {
            if k == 100 {
                forged(w, 1 << 63, k * 1_000_000)?;
                forged(w, u64::MAX, k * 1_000_000)?;
            }
            Ok(())
        },
    )
}

/// A rig restarted after 200 samples (its `start` events), numbering on (200, 201, …) or
/// from 0 again: two segments, nothing spliced, nothing late.
fn restarts(dir: &Path) -> Res<()> {
    for (name, start_index) in [
        ("restart-numbered-on.mcap", 200),
        ("restart-from-zero.mcap", 0),
    ] {
        let mut session = SimulatedSession::lab("lab1", "corpus").restart_after(200, start_index);
        session.info.options.chunk_max_span_ns = 20_000_000;
        session.write(&dir.join(name), 400)?;
    }
    Ok(())
}
