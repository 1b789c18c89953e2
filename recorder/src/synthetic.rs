//! A synthetic lab-like session (for tests, the interop check, the benchmark): every topic at
//! the rig rate, deterministic values that exercise the awkward doubles (`-0.0`, quantised
//! positions, subnormals, NaN payloads in the estimate).

use std::path::Path;

use flexlab_schemas::{
    ActuatorEncoder, AuxEncoders, ControllerEstimate, CurrentCommand, MotorCurrent, SessionEvent,
    Topic,
};
use prost::Message;

use crate::writer::{SessionInfo, SessionSummary, SessionWriter, WriteError};

/// Sample period of the synthetic rig (1 kHz).
pub const TS_NS: u64 = 1_000_000;
/// Receive latency added to the sample time to make the log time.
pub const LATENCY_NS: u64 = 40_000;
/// A session event every this many samples.
pub const EVENT_EVERY: u64 = 1000;

/// Every message of sample `k`.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticSample {
    pub current: MotorCurrent,
    pub encoder: ActuatorEncoder,
    pub aux: AuxEncoders,
    pub command: CurrentCommand,
    pub estimate: ControllerEstimate,
    pub event: Option<SessionEvent>,
}

fn quantise(x: f64) -> f64 {
    // A quantised encoder reads -0.0 just below zero, as the rig does.
    (x / 1e-6).round() * 1e-6
}

/// The messages of sample `k` (3 chain masses, 8 estimated states).
pub fn sample(k: u64) -> SyntheticSample {
    let t_ns = k * TS_NS;
    let t = t_ns as f64 * 1e-9;
    let x0 = quantise(1e-3 * (2.0 * std::f64::consts::PI * 1.3 * t).sin() - 3e-7);
    let v0 = if k.is_multiple_of(97) {
        -0.0
    } else {
        0.02 * t.cos()
    };
    let i = 0.4 * (7.0 * t).sin()
        + if k.is_multiple_of(5) {
            f64::MIN_POSITIVE / 7.0
        } else {
            0.0
        };
    let aux = (1..=3)
        .map(|j| quantise(x0 * (1.0 + 0.1 * j as f64) - 4e-7 * j as f64))
        .collect();
    let mut state: Vec<f64> = (0..8).map(|j| x0 * j as f64 - v0).collect();
    if k.is_multiple_of(251) {
        state[7] = f64::from_bits(0x7ff8_0000_dead_beef);
    }
    SyntheticSample {
        current: MotorCurrent::new(k, t_ns, i),
        encoder: ActuatorEncoder::new(k, t_ns, x0, v0),
        aux: AuxEncoders::new(k, t_ns, aux),
        command: CurrentCommand::new(k, t_ns, i.clamp(-0.35, 0.35), i.abs() > 0.35),
        estimate: ControllerEstimate::new(k, t_ns, -i * 0.1, i * 0.01, state, i, "lqr"),
        event: (k.is_multiple_of(EVENT_EVERY))
            .then(|| SessionEvent::new(k, t_ns, "phase", format!("second {}", k / EVENT_EVERY))),
    }
}

/// The encoded messages of sample `k`, with their topics, in publishing order.
pub fn encoded(k: u64) -> Vec<(Topic, Vec<u8>)> {
    let s = sample(k);
    let mut out = vec![
        (Topic::ActuatorCurrent, s.current.encode_to_vec()),
        (Topic::ActuatorEncoder, s.encoder.encode_to_vec()),
        (Topic::AuxEncoders, s.aux.encode_to_vec()),
        (Topic::CommandCurrent, s.command.encode_to_vec()),
        (Topic::ControllerEstimate, s.estimate.encode_to_vec()),
    ];
    if let Some(e) = s.event {
        out.push((Topic::Events, e.encode_to_vec()));
    }
    out
}

/// Write samples `0..samples` of rig `rig_id` to `w` as received at
/// `k·Ts + LATENCY_NS` (the writer is not finished).
pub fn write_samples<W: std::io::Write + std::io::Seek>(
    w: &mut SessionWriter<W>,
    rig_id: &str,
    samples: std::ops::Range<u64>,
) -> Result<(), WriteError> {
    for k in samples {
        let t = k * TS_NS;
        for (topic, payload) in encoded(k) {
            w.write(topic, rig_id, t + LATENCY_NS, t, k, &payload)?;
        }
    }
    Ok(())
}

/// A small rig configuration TOML (exact text is what is checked, not its meaning).
pub const RIG_TOML: &str = "name = \"synthetic\"\nts = 0.001\nkf_nominal = 4.3\n";

/// Write a complete synthetic session of `samples` samples to `path`.
pub fn write_session(
    path: impl AsRef<Path>,
    rig_id: &str,
    samples: u64,
    mut info: SessionInfo,
) -> Result<SessionSummary, WriteError> {
    info.rig_id.get_or_insert_with(|| rig_id.to_string());
    let mut w = SessionWriter::create(path, info)?;
    w.write(Topic::Config, rig_id, 0, 0, 0, RIG_TOML.as_bytes())?;
    write_samples(&mut w, rig_id, 0..samples)?;
    w.finish()
}
