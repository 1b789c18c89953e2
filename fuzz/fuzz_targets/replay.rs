//! Whole replays of well-formed sessions with fuzzed content: the `lab` rig configuration
//! and (on the first byte's low bit) the logged pipeline coefficients, then records whose
//! channel, sample index, time and values come from the fuzzer — NaN, ±Inf and huge values,
//! indexes that jump, repeat or go backwards, times that go backwards, short aux and
//! estimate vectors, set-point and start events. Every one replays to a report or an error
//! (decoding, reassembly, the pipeline, verification, the metrics), never a panic.
#![no_main]

use std::io::Cursor;
use std::sync::OnceLock;

use flexlab_model::RigConfig;
use flexlab_pipeline::{Design, LawKind, PipelineParams};
use flexlab_recorder::{Compression, SessionInfo, SessionReader, SessionWriter, Topic};
use flexlab_replay::session::{replay_session, ReplayOptions};
use flexlab_schemas::{
    ActuatorEncoder, AuxEncoders, ControllerEstimate, CurrentCommand, MotorCurrent, SessionEvent,
};
use libfuzzer_sys::fuzz_target;
use prost::Message;

/// The `lab` design's coefficients as logged (designed once: a design is a Riccati solve).
fn coefficients() -> &'static str {
    static JSON: OnceLock<String> = OnceLock::new();
    JSON.get_or_init(|| {
        let cfg = RigConfig::lab();
        let design = Design::new(PipelineParams::from_truth(&cfg)).expect("lab design");
        let pipe = design
            .pipeline(LawKind::Lqr, cfg.target)
            .expect("lab pipeline");
        serde_json::to_string(&pipe.coefficients()).expect("coefficients JSON")
    })
}

fn session(flags: u8, records: &[u8]) -> Vec<u8> {
    let mut info = SessionInfo::new("fuzz", 0);
    info.rig_id = Some("f".into());
    info.rig_config_toml = Some(RigConfig::lab().to_toml());
    info.options.compression = Compression::None;
    let mut w = SessionWriter::new(Cursor::new(Vec::new()), "fuzz", info).expect("writer");
    if flags & 1 != 0 {
        let md = [("coefficients".to_string(), coefficients().to_string())].into();
        w.write_raw_metadata("flexlab.pipeline", md)
            .expect("metadata");
    }
    let mut index = 0u64;
    let mut buf = Vec::new();
    for r in records.chunks_exact(11) {
        index = index.wrapping_add_signed(i64::from(r[1] as i8));
        let v = f64::from_le_bytes([r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9]]);
        let extra = r[10];
        // Mostly on the sample grid; now and then a time of its own.
        let time = if extra & 0x80 == 0 {
            index.wrapping_mul(1_000_000)
        } else {
            v.to_bits()
        };
        buf.clear();
        let topic = match r[0] % 6 {
            0 => MotorCurrent::new(index, time, v)
                .encode(&mut buf)
                .map(|_| Topic::ActuatorCurrent),
            1 => ActuatorEncoder::new(index, time, v, f64::from(extra) - 64.0)
                .encode(&mut buf)
                .map(|_| Topic::ActuatorEncoder),
            2 => AuxEncoders::new(index, time, vec![v; usize::from(extra % 5)])
                .encode(&mut buf)
                .map(|_| Topic::AuxEncoders),
            3 => CurrentCommand::new(index, time, v, extra & 1 == 1)
                .encode(&mut buf)
                .map(|_| Topic::CommandCurrent),
            4 => {
                let mut e = ControllerEstimate::new(
                    index,
                    time,
                    v,
                    -v,
                    vec![v; usize::from(extra % 10)],
                    v,
                    "lqr",
                );
                if extra & 0x40 != 0 {
                    e = e.with_target(v);
                }
                e.encode(&mut buf).map(|_| Topic::ControllerEstimate)
            }
            _ => {
                let (kind, detail) = match extra % 3 {
                    0 => ("target", format!("target={v}")),
                    1 => (
                        "start",
                        "rig=lab chain=detached calibration_mass=0".to_string(),
                    ),
                    _ => ("stop", format!("reason={v}")),
                };
                SessionEvent::new(index, time, kind, detail)
                    .encode(&mut buf)
                    .map(|_| Topic::Events)
            }
        };
        let Ok(topic) = topic else { continue };
        if w.write(topic, "f", time, time, index, &buf).is_err() {
            break;
        }
    }
    let (_, out) = w.finish_into_inner().expect("finish");
    out.into_inner()
}

fuzz_target!(|data: &[u8]| {
    let Some((&flags, records)) = data.split_first() else {
        return;
    };
    let bytes = session(flags, records);
    let opts = ReplayOptions {
        convergence_time: f64::from(flags >> 4) * 0.001,
        window: u64::from((flags >> 1) & 7) * 9,
        ..ReplayOptions::default()
    };
    let reader = SessionReader::new(Cursor::new(bytes), "fuzz");
    let _ = replay_session(reader, &opts, |_| {});
});
