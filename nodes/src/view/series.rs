//! What a viewer shows of each channel: the scalar series of a message and their entity
//! paths, named as in the replay's `.rrd` recordings (`flexlab_export::rrd_writer`) under
//! the rig's own prefix `/<rig-id>/`, so that ten rigs in one viewer stay apart and a mass's
//! ground truth and estimate sit side by side:
//!
//! | channel | entities |
//! |---|---|
//! | `actuator/current` | `actuator/current` |
//! | `actuator/encoder` | `actuator/position`, `actuator/velocity` |
//! | `aux/encoders` | `mass{j}/position/truth`, `j = 1..=n` |
//! | `command/current` | `actuator/command`, `actuator/saturated` (0/1) |
//! | `controller/estimate` | `observer/disturbance`, `observer/reaction_force`, `controller/command`, `controller/target`, `mass{j}/position/estimate` and `mass{j}/velocity/estimate`, `j = 0..=n` |
//! | `events` | `events` (text: kind and detail) |
//!
//! An optional value the message does not carry is NaN, which the viewer draws as a gap.

use flexlab_schemas::wire::WireMerge;
use flexlab_schemas::{
    ActuatorEncoder, AuxEncoders, ControllerEstimate, CurrentCommand, MotorCurrent, SessionEvent,
    Topic,
};
use prost::Message;

/// The shape of one channel's series: which entities its values go to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// `actuator/current`: one value.
    Current,
    /// `actuator/encoder`: position, velocity.
    Encoder,
    /// `aux/encoders`: `n` chain positions.
    Aux(usize),
    /// `command/current`: current, saturated.
    Command,
    /// `controller/estimate`: disturbance, reaction force, command, target, then the
    /// state of this length.
    Estimate(usize),
}

impl Layout {
    /// The entity paths (under `/<rig>/`) and legend names of the series, in value order.
    pub fn entities(self, rig: &str) -> Vec<(String, String)> {
        let e = |path: &str, label: &str| (format!("/{rig}/{path}"), label.to_string());
        match self {
            Layout::Current => vec![e("actuator/current", "current (A)")],
            Layout::Encoder => vec![
                e("actuator/position", "encoder position (m)"),
                e("actuator/velocity", "drive velocity (m/s)"),
            ],
            Layout::Aux(n) => (1..=n)
                .map(|j| {
                    e(
                        &format!("mass{j}/position/truth"),
                        &format!("x{j} aux encoder (m)"),
                    )
                })
                .collect(),
            Layout::Command => vec![
                e("actuator/command", "command (A)"),
                e("actuator/saturated", "saturated (0/1)"),
            ],
            Layout::Estimate(len) => {
                let mut v = vec![
                    e("observer/disturbance", "disturbance estimate (N)"),
                    e("observer/reaction_force", "reaction force estimate (N)"),
                    e("controller/command", "command, controller (A)"),
                    e("controller/target", "target (m)"),
                ];
                if len % 2 == 0 {
                    // [x̂0 … x̂n, v̂0 … v̂n] (docs/recording.md, the key space).
                    let masses = len / 2;
                    for j in 0..masses {
                        v.push(e(
                            &format!("mass{j}/position/estimate"),
                            &format!("x{j} estimate (m)"),
                        ));
                    }
                    for j in 0..masses {
                        v.push(e(
                            &format!("mass{j}/velocity/estimate"),
                            &format!("v{j} estimate (m/s)"),
                        ));
                    }
                } else {
                    // Not a chain state: shown as it is.
                    for i in 0..len {
                        v.push(e(&format!("controller/state{i}"), &format!("state {i}")));
                    }
                }
                v
            }
        }
    }
}

/// The text entity of a rig's events.
pub fn events_entity(rig: &str) -> String {
    format!("/{rig}/events")
}

/// What one message is to the viewer.
#[derive(Debug, Clone, PartialEq)]
pub enum Decoded {
    /// Scalars of this layout (the values are in the caller's buffer).
    Scalars(Layout),
    /// An event's text.
    Text(String),
}

/// Decoders reused for every message (no allocation per message but the event text).
#[derive(Default)]
pub struct SeriesDecoder {
    current: MotorCurrent,
    encoder: ActuatorEncoder,
    aux: AuxEncoders,
    command: CurrentCommand,
    estimate: ControllerEstimate,
    event: SessionEvent,
}

fn merge<M: WireMerge + Message>(m: &mut M, p: &[u8]) -> Result<(), &'static str> {
    m.clear();
    m.merge_wire(p).map_err(|_| "decode")
}

impl SeriesDecoder {
    /// Decode `payload` of `topic` into `values` (cleared first); `Err(reason)` for a
    /// payload that is not its channel's message, or a channel the viewer does not show.
    pub fn decode(
        &mut self,
        topic: Topic,
        payload: &[u8],
        values: &mut Vec<f64>,
    ) -> Result<Decoded, &'static str> {
        values.clear();
        let opt = |v: Option<f64>| v.unwrap_or(f64::NAN);
        let layout = match topic {
            Topic::ActuatorCurrent => {
                merge(&mut self.current, payload)?;
                values.push(opt(self.current.current));
                Layout::Current
            }
            Topic::ActuatorEncoder => {
                merge(&mut self.encoder, payload)?;
                values.extend([opt(self.encoder.position), opt(self.encoder.velocity)]);
                Layout::Encoder
            }
            Topic::AuxEncoders => {
                merge(&mut self.aux, payload)?;
                values.extend_from_slice(&self.aux.positions);
                Layout::Aux(self.aux.positions.len())
            }
            Topic::CommandCurrent => {
                merge(&mut self.command, payload)?;
                let saturated = if self.command.saturated { 1.0 } else { 0.0 };
                values.extend([opt(self.command.current), saturated]);
                Layout::Command
            }
            Topic::ControllerEstimate => {
                merge(&mut self.estimate, payload)?;
                let m = &self.estimate;
                values.extend([
                    opt(m.disturbance),
                    opt(m.reaction_force),
                    opt(m.command),
                    opt(m.target),
                ]);
                values.extend_from_slice(&m.state);
                Layout::Estimate(m.state.len())
            }
            Topic::Events => {
                self.event.clear();
                self.event.merge(payload).map_err(|_| "decode")?;
                let text = if self.event.detail.is_empty() {
                    self.event.kind.clone()
                } else {
                    format!("{}: {}", self.event.kind, self.event.detail)
                };
                return Ok(Decoded::Text(text));
            }
            Topic::Config => return Err("not shown"),
        };
        Ok(Decoded::Scalars(layout))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_estimate_goes_to_the_observer_and_per_mass_series() {
        let m = ControllerEstimate {
            index: 7,
            time_ns: 7_000_000,
            disturbance: Some(0.5),
            reaction_force: Some(-1.25),
            state: vec![1.0, 2.0, 3.0, 10.0, 20.0, 30.0],
            command: Some(0.75),
            mode: "lqr".into(),
            target: None,
        };
        let mut d = SeriesDecoder::default();
        let mut v = Vec::new();
        let got = d
            .decode(Topic::ControllerEstimate, &m.encode_to_vec(), &mut v)
            .expect("decodes");
        assert_eq!(got, Decoded::Scalars(Layout::Estimate(6)));
        assert_eq!(&v[..3], &[0.5, -1.25, 0.75]);
        assert!(v[3].is_nan(), "no target: a gap");
        assert_eq!(&v[4..], &m.state[..]);
        let names: Vec<String> = Layout::Estimate(6)
            .entities("lab1")
            .into_iter()
            .map(|(p, _)| p)
            .collect();
        assert_eq!(names.len(), v.len());
        assert_eq!(names[4], "/lab1/mass0/position/estimate");
        assert_eq!(names[6], "/lab1/mass2/position/estimate");
        assert_eq!(names[9], "/lab1/mass2/velocity/estimate");
    }

    #[test]
    fn aux_positions_are_the_masses_from_one_and_a_wrong_payload_is_refused() {
        let m = AuxEncoders {
            index: 1,
            time_ns: 1,
            positions: vec![0.1, 0.2, 0.3],
        };
        let mut d = SeriesDecoder::default();
        let mut v = Vec::new();
        let got = d.decode(Topic::AuxEncoders, &m.encode_to_vec(), &mut v);
        assert_eq!(got, Ok(Decoded::Scalars(Layout::Aux(3))));
        assert_eq!(v, m.positions);
        let names = Layout::Aux(3).entities("r");
        assert_eq!(names[0].0, "/r/mass1/position/truth");
        assert_eq!(names[2].0, "/r/mass3/position/truth");
        // Not protobuf at all: refused, not shown as garbage.
        assert_eq!(
            d.decode(Topic::ActuatorCurrent, &[0xff, 0xff, 0xff], &mut v),
            Err("decode")
        );
        assert_eq!(d.decode(Topic::Config, b"x = 1", &mut v), Err("not shown"));
    }
}
