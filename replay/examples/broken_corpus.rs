//! Writes the corpus of broken session files in `tests/corpus/` (committed; the test
//! `tests/tests/broken_files.rs` replays every one):
//! `cargo run -p flexlab-replay --example broken_corpus -- tests/corpus`.

use std::path::{Path, PathBuf};

use flexlab_model::RigConfig;
use flexlab_recorder::{SessionInfo, SessionWriter, Topic};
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

/// A rig session written record by record, with `edit` deciding each sample's values.
fn raw(path: &Path, samples: u64, edit: impl Fn(u64) -> Vec<(u64, u64, f64, f64, f64)>) -> Res<()> {
    let cfg = RigConfig::lab();
    let mut info = SessionInfo::new("corpus", 0);
    info.rig_id = Some("lab1".into());
    info.rig_config_toml = Some(cfg.to_toml());
    let mut w = SessionWriter::create(path, info)?;
    let mut buf = Vec::new();
    for k in 0..samples {
        for (index, time_ns, current, position, velocity) in edit(k) {
            buf.clear();
            MotorCurrent::new(index, time_ns, current).encode(&mut buf)?;
            w.write(
                Topic::ActuatorCurrent,
                "lab1",
                time_ns,
                time_ns,
                index,
                &buf,
            )?;
            buf.clear();
            ActuatorEncoder::new(index, time_ns, position, velocity).encode(&mut buf)?;
            w.write(
                Topic::ActuatorEncoder,
                "lab1",
                time_ns,
                time_ns,
                index,
                &buf,
            )?;
        }
    }
    w.finish()?;
    Ok(())
}

fn main() -> Res<()> {
    let dir = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "tests/corpus".into()),
    );
    std::fs::create_dir_all(&dir)?;
    let tmp = dir.join("good.tmp");
    good(&tmp, 400)?;
    let bytes = std::fs::read(&tmp)?;
    std::fs::remove_file(&tmp)?;
    // Truncated in the middle of the data (a killed recorder).
    std::fs::write(dir.join("truncated.mcap"), &bytes[..bytes.len() / 2])?;
    // One byte flipped inside a data chunk (bad CRC).
    let mut flipped = bytes.clone();
    let at = bytes.len() / 2;
    flipped[at] ^= 0x40;
    std::fs::write(dir.join("corrupt-chunk.mcap"), &flipped)?;
    // Not an MCAP file at all.
    std::fs::write(
        dir.join("not-mcap.mcap"),
        b"flexlab? no: this is plain text\n",
    )?;
    // Empty file.
    std::fs::write(dir.join("empty.mcap"), b"")?;
    // A metadata record whose name claims 4 GiB in an 8-byte record (the reader once
    // reserved what such a prefix declares: found by the `reader` fuzz target).
    let mut huge = b"\x89MCAP0\r\n".to_vec();
    huge.push(0x01); // header: empty profile and library
    huge.extend(8u64.to_le_bytes());
    huge.extend([0u8; 8]);
    huge.push(0x0C); // metadata
    huge.extend(8u64.to_le_bytes());
    huge.extend(u32::MAX.to_le_bytes());
    huge.extend([0u8; 4]);
    std::fs::write(dir.join("huge-length.mcap"), &huge)?;
    // NaN / Inf in the actuator signals.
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
    // Time going backwards at sample 150.
    raw(&dir.join("time-backwards.mcap"), 300, |k| {
        let t = if k == 150 { 10 } else { k * 1_000_000 };
        vec![(k, t, 0.0, 0.0, 0.0)]
    })?;
    // Duplicated samples 100..=104 and a gap 200..=219.
    raw(&dir.join("duplicates-and-gap.mcap"), 300, |k| match k {
        100..=104 => vec![(k, k * 1_000_000, 0.0, 0.0, 0.0); 2],
        200..=219 => vec![],
        _ => vec![(k, k * 1_000_000, 0.0, 0.0, 0.0)],
    })?;
    // An unknown schema: a plain MCAP with a JSON channel.
    {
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
    }
    // Parameters that give no valid design: a chain with a negative stiffness in the
    // logged rig configuration (replay must refuse it with the field named).
    {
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
    }
    println!("corpus written to {}", dir.display());
    Ok(())
}
