//! flexlab message schemas and the zenoh key space.
//!
//! * The messages are protobuf, defined in `schemas/proto/flexlab.proto` (package `flexlab`).
//!   The Rust types are `prost` derives written here, and [`file_descriptor_set`] is the
//!   encoded `FileDescriptorSet` of that file, built in code: no `protoc` is needed. A test
//!   renders the descriptor back to `.proto` tokens and checks that it equals the file, and
//!   another walks the wire encoding of every message against the descriptor, so the file,
//!   the descriptor and the structs cannot drift apart.
//! * Singular doubles are proto3 `optional` (`Option<f64>`; prost's getters such as
//!   [`MotorCurrent::current()`] give the value, `new` constructors fill them): a plain proto3
//!   `double` would drop `-0.0` on the wire, and a quantised encoder at rest reads `-0.0`.
//!   With presence every value arrives bit for bit.
//! * Every message carries `index` (field 1, the rig's sample index) and `time_ns` (field 2,
//!   the sample time in ns); [`peek_stamp`] reads those two from any encoded flexlab message
//!   without knowing its type.
//! * The key space is `flexlab/<rig-id>/<topic>` ([`Topic`]); the auxiliary encoders live
//!   under `aux/`, apart from `actuator/`, so a controller can subscribe to
//!   `flexlab/<rig-id>/actuator/**` and never see the ground truth.

mod descriptor;
pub mod presence;
pub mod wire;

pub use descriptor::{file_descriptor_proto, file_descriptor_set, PROTO_FILE_NAME, PROTO_SOURCE};

/// The protobuf package of every flexlab message.
pub const PACKAGE: &str = "flexlab";
/// MCAP schema / message encoding of the flexlab channels.
pub const ENCODING: &str = "protobuf";

/// Full schema name of [`MotorCurrent`].
pub const MOTOR_CURRENT: &str = "flexlab.MotorCurrent";
/// Full schema name of [`ActuatorEncoder`].
pub const ACTUATOR_ENCODER: &str = "flexlab.ActuatorEncoder";
/// Full schema name of [`AuxEncoders`].
pub const AUX_ENCODERS: &str = "flexlab.AuxEncoders";
/// Full schema name of [`CurrentCommand`].
pub const CURRENT_COMMAND: &str = "flexlab.CurrentCommand";
/// Full schema name of [`ControllerEstimate`].
pub const CONTROLLER_ESTIMATE: &str = "flexlab.ControllerEstimate";
/// Full schema name of [`SessionEvent`].
pub const SESSION_EVENT: &str = "flexlab.SessionEvent";

/// Every full schema name, in `.proto` order.
pub const SCHEMA_NAMES: [&str; 6] = [
    MOTOR_CURRENT,
    ACTUATOR_ENCODER,
    AUX_ENCODERS,
    CURRENT_COMMAND,
    CONTROLLER_ESTIMATE,
    SESSION_EVENT,
];

/// Measured motor current over `[t_{k−1}, t_k)` (A).
#[derive(Clone, PartialEq, ::prost::Message)]
pub struct MotorCurrent {
    #[prost(uint64, tag = "1")]
    pub index: u64,
    #[prost(uint64, tag = "2")]
    pub time_ns: u64,
    #[prost(double, optional, tag = "3")]
    pub current: Option<f64>,
}

/// Actuator encoder: quantised position `x0` (m) and drive velocity `v0` (m/s).
#[derive(Clone, PartialEq, ::prost::Message)]
pub struct ActuatorEncoder {
    #[prost(uint64, tag = "1")]
    pub index: u64,
    #[prost(uint64, tag = "2")]
    pub time_ns: u64,
    #[prost(double, optional, tag = "3")]
    pub position: Option<f64>,
    #[prost(double, optional, tag = "4")]
    pub velocity: Option<f64>,
}

/// Auxiliary encoder positions of `m1..mn` (m): ground truth only.
#[derive(Clone, PartialEq, ::prost::Message)]
pub struct AuxEncoders {
    #[prost(uint64, tag = "1")]
    pub index: u64,
    #[prost(uint64, tag = "2")]
    pub time_ns: u64,
    #[prost(double, repeated, tag = "3")]
    pub positions: Vec<f64>,
}

/// Current command for the interval after sample `index` (A).
#[derive(Clone, PartialEq, ::prost::Message)]
pub struct CurrentCommand {
    #[prost(uint64, tag = "1")]
    pub index: u64,
    #[prost(uint64, tag = "2")]
    pub time_ns: u64,
    #[prost(double, optional, tag = "3")]
    pub current: Option<f64>,
    #[prost(bool, tag = "4")]
    pub saturated: bool,
}

/// What the online pipeline estimated at sample `index`.
#[derive(Clone, PartialEq, ::prost::Message)]
pub struct ControllerEstimate {
    #[prost(uint64, tag = "1")]
    pub index: u64,
    #[prost(uint64, tag = "2")]
    pub time_ns: u64,
    /// Disturbance estimate `d̂` (N).
    #[prost(double, optional, tag = "3")]
    pub disturbance: Option<f64>,
    /// Reaction-force estimate `f̂_reac` (N).
    #[prost(double, optional, tag = "4")]
    pub reaction_force: Option<f64>,
    /// Estimated chain state.
    #[prost(double, repeated, tag = "5")]
    pub state: Vec<f64>,
    /// Command computed for the next interval (A).
    #[prost(double, optional, tag = "6")]
    pub command: Option<f64>,
    /// Observer / controller mode.
    #[prost(string, tag = "7")]
    pub mode: String,
    /// Set-point the control law used at this sample (m).
    #[prost(double, optional, tag = "8")]
    pub target: Option<f64>,
}

/// A session event (start, stop, restart, experiment phase, …).
#[derive(Clone, PartialEq, ::prost::Message)]
pub struct SessionEvent {
    #[prost(uint64, tag = "1")]
    pub index: u64,
    #[prost(uint64, tag = "2")]
    pub time_ns: u64,
    #[prost(string, tag = "3")]
    pub kind: String,
    #[prost(string, tag = "4")]
    pub detail: String,
}

impl MotorCurrent {
    /// A measured-current message.
    pub fn new(index: u64, time_ns: u64, current: f64) -> Self {
        Self {
            index,
            time_ns,
            current: Some(current),
        }
    }
}

impl ActuatorEncoder {
    /// An actuator-encoder message.
    pub fn new(index: u64, time_ns: u64, position: f64, velocity: f64) -> Self {
        Self {
            index,
            time_ns,
            position: Some(position),
            velocity: Some(velocity),
        }
    }
}

impl AuxEncoders {
    /// An auxiliary-encoder message.
    pub fn new(index: u64, time_ns: u64, positions: Vec<f64>) -> Self {
        Self {
            index,
            time_ns,
            positions,
        }
    }
}

impl CurrentCommand {
    /// A current-command message.
    pub fn new(index: u64, time_ns: u64, current: f64, saturated: bool) -> Self {
        Self {
            index,
            time_ns,
            current: Some(current),
            saturated,
        }
    }
}

impl ControllerEstimate {
    /// A controller-estimate message.
    pub fn new(
        index: u64,
        time_ns: u64,
        disturbance: f64,
        reaction_force: f64,
        state: Vec<f64>,
        command: f64,
        mode: impl Into<String>,
    ) -> Self {
        Self {
            index,
            time_ns,
            disturbance: Some(disturbance),
            reaction_force: Some(reaction_force),
            state,
            command: Some(command),
            mode: mode.into(),
            target: None,
        }
    }

    /// The same message with the set-point the law used.
    pub fn with_target(mut self, target: f64) -> Self {
        self.target = Some(target);
        self
    }
}

impl SessionEvent {
    /// A session-event message.
    pub fn new(
        index: u64,
        time_ns: u64,
        kind: impl Into<String>,
        detail: impl Into<String>,
    ) -> Self {
        Self {
            index,
            time_ns,
            kind: kind.into(),
            detail: detail.into(),
        }
    }

    /// The word a rig's `start` event carries in its detail for its set-up:
    /// `chain=attached` or `chain=detached`.
    pub fn chain_word(attached: bool) -> &'static str {
        if attached {
            "chain=attached"
        } else {
            "chain=detached"
        }
    }

    /// Whether this is a rig's `start` event announcing a detached chain (an actuator
    /// experiment set up by hand).
    pub fn says_chain_detached(&self) -> bool {
        self.kind == "start"
            && self
                .detail
                .split_whitespace()
                .any(|w| w == Self::chain_word(false))
    }

    /// The value of a `name=<value>` word of the detail.
    pub fn detail_word(&self, name: &str) -> Option<&str> {
        self.detail
            .split_whitespace()
            .find_map(|w| w.strip_prefix(name)?.strip_prefix('='))
    }

    /// Whether this is a rig's `start` event (kind `start` with a `start_index=<n>` word,
    /// as the rig node sends it when a run begins); a controller's or an experiment's own
    /// `start` (`controller=…`, `experiment=…`) is not: they start on a running rig.
    pub fn is_rig_start(&self) -> bool {
        self.kind == "start" && self.detail_word("start_index").is_some()
    }

    /// The samples a rig's `start` event plans for its run (`samples=<n>`; `None` for a run
    /// until stopped, any other event, or a count that is not a u64).
    pub fn rig_planned_samples(&self) -> Option<u64> {
        if !self.is_rig_start() {
            return None;
        }
        self.detail_word("samples")?.parse().ok()
    }

    /// The first sample index of the run a rig's `start` event begins (`None` for any
    /// other event, or a `start_index` that is not a u64).
    pub fn rig_start_index(&self) -> Option<u64> {
        if self.kind != "start" {
            return None;
        }
        self.detail_word("start_index")?.parse().ok()
    }
}

/// A flexlab message type: its schema name and the topic it is published on.
pub trait FlexlabMessage: prost::Message + Default {
    /// Full protobuf name (`flexlab.…`), the MCAP schema name.
    const SCHEMA_NAME: &'static str;
    /// The topic this message is published on.
    const TOPIC: Topic;
    /// Rig sample index.
    fn index(&self) -> u64;
    /// Sample time (ns).
    fn time_ns(&self) -> u64;
}

macro_rules! flexlab_message {
    ($ty:ty, $name:expr, $topic:expr) => {
        impl FlexlabMessage for $ty {
            const SCHEMA_NAME: &'static str = $name;
            const TOPIC: Topic = $topic;
            fn index(&self) -> u64 {
                self.index
            }
            fn time_ns(&self) -> u64 {
                self.time_ns
            }
        }
    };
}

flexlab_message!(MotorCurrent, MOTOR_CURRENT, Topic::ActuatorCurrent);
flexlab_message!(ActuatorEncoder, ACTUATOR_ENCODER, Topic::ActuatorEncoder);
flexlab_message!(AuxEncoders, AUX_ENCODERS, Topic::AuxEncoders);
flexlab_message!(CurrentCommand, CURRENT_COMMAND, Topic::CommandCurrent);
flexlab_message!(
    ControllerEstimate,
    CONTROLLER_ESTIMATE,
    Topic::ControllerEstimate
);
flexlab_message!(SessionEvent, SESSION_EVENT, Topic::Events);

/// First segment of every flexlab key.
pub const KEY_PREFIX: &str = "flexlab";

/// One kind of data a rig (or a controller, or the recorder) publishes, under
/// `flexlab/<rig-id>/<suffix>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Topic {
    /// `actuator/current`: [`MotorCurrent`].
    ActuatorCurrent,
    /// `actuator/encoder`: [`ActuatorEncoder`].
    ActuatorEncoder,
    /// `aux/encoders`: [`AuxEncoders`] (ground truth, not under `actuator/`).
    AuxEncoders,
    /// `command/current`: [`CurrentCommand`].
    CommandCurrent,
    /// `controller/estimate`: [`ControllerEstimate`].
    ControllerEstimate,
    /// `events`: [`SessionEvent`].
    Events,
    /// `config`: the rig configuration as a UTF-8 TOML string (not protobuf); the recorder
    /// stores it as the `flexlab.rig` metadata record, not as a channel.
    Config,
}

/// Why a rig id cannot be used in a key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RigIdError {
    #[error("rig id is empty")]
    Empty,
    #[error("rig id `{id}` contains `{ch}` (not allowed: / * $ ? #)")]
    ForbiddenChar { id: String, ch: char },
    #[error("rig id `{id}` contains a control or whitespace character")]
    Whitespace { id: String },
}

/// Check that `rig_id` can be one key segment: non-empty, without `/ * $ ? #`, whitespace
/// or control characters.
pub fn validate_rig_id(rig_id: &str) -> Result<(), RigIdError> {
    if rig_id.is_empty() {
        return Err(RigIdError::Empty);
    }
    for ch in rig_id.chars() {
        if matches!(ch, '/' | '*' | '$' | '?' | '#') {
            return Err(RigIdError::ForbiddenChar {
                id: rig_id.to_string(),
                ch,
            });
        }
        if ch.is_whitespace() || ch.is_control() {
            return Err(RigIdError::Whitespace {
                id: rig_id.to_string(),
            });
        }
    }
    Ok(())
}

impl Topic {
    /// Every topic.
    pub const ALL: [Topic; 7] = [
        Topic::ActuatorCurrent,
        Topic::ActuatorEncoder,
        Topic::AuxEncoders,
        Topic::CommandCurrent,
        Topic::ControllerEstimate,
        Topic::Events,
        Topic::Config,
    ];

    /// The key after `flexlab/<rig-id>/`.
    pub fn suffix(self) -> &'static str {
        match self {
            Topic::ActuatorCurrent => "actuator/current",
            Topic::ActuatorEncoder => "actuator/encoder",
            Topic::AuxEncoders => "aux/encoders",
            Topic::CommandCurrent => "command/current",
            Topic::ControllerEstimate => "controller/estimate",
            Topic::Events => "events",
            Topic::Config => "config",
        }
    }

    /// `flexlab/<rig-id>/<suffix>`. The rig id is not checked here: check it once with
    /// [`validate_rig_id`] (or use [`Topic::try_key`]).
    pub fn key(self, rig_id: &str) -> String {
        format!("{KEY_PREFIX}/{rig_id}/{}", self.suffix())
    }

    /// [`Topic::key`] after validating the rig id.
    pub fn try_key(self, rig_id: &str) -> Result<String, RigIdError> {
        validate_rig_id(rig_id)?;
        Ok(self.key(rig_id))
    }

    /// The rig id and topic of a concrete key, or `None` if the key is not a flexlab key.
    pub fn from_key(key: &str) -> Option<(&str, Topic)> {
        let rest = key.strip_prefix(KEY_PREFIX)?.strip_prefix('/')?;
        let (rig_id, suffix) = rest.split_once('/')?;
        validate_rig_id(rig_id).ok()?;
        let topic = Topic::from_suffix(suffix)?;
        Some((rig_id, topic))
    }

    /// The topic whose [`Topic::suffix`] is `suffix`.
    pub fn from_suffix(suffix: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|t| t.suffix() == suffix)
    }

    /// Full protobuf schema name of the topic's messages; `None` for [`Topic::Config`]
    /// (a TOML string).
    pub fn schema_name(self) -> Option<&'static str> {
        match self {
            Topic::ActuatorCurrent => Some(MOTOR_CURRENT),
            Topic::ActuatorEncoder => Some(ACTUATOR_ENCODER),
            Topic::AuxEncoders => Some(AUX_ENCODERS),
            Topic::CommandCurrent => Some(CURRENT_COMMAND),
            Topic::ControllerEstimate => Some(CONTROLLER_ESTIMATE),
            Topic::Events => Some(SESSION_EVENT),
            Topic::Config => None,
        }
    }

    /// The topic whose messages have schema `name`.
    pub fn from_schema_name(name: &str) -> Option<Topic> {
        Topic::ALL
            .into_iter()
            .find(|t| t.schema_name() == Some(name))
    }

    /// True for the topics with one message per rig sample (every index expected), false
    /// for the sparse ones ([`Topic::Events`], [`Topic::Config`]).
    pub fn is_per_sample(self) -> bool {
        !matches!(self, Topic::Events | Topic::Config)
    }

    /// True for the topics a rig publishes itself (actuator, aux encoders, config).
    pub fn is_rig_output(self) -> bool {
        matches!(
            self,
            Topic::ActuatorCurrent | Topic::ActuatorEncoder | Topic::AuxEncoders | Topic::Config
        )
    }
}

impl std::fmt::Display for Topic {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.suffix())
    }
}

/// `flexlab/<rig-id>/**`: everything about one rig (what the recorder subscribes to).
pub fn rig_wildcard(rig_id: &str) -> String {
    format!("{KEY_PREFIX}/{rig_id}/**")
}

/// `flexlab/<rig-id>/actuator/**`: the actuator side only (what a controller may read).
pub fn actuator_wildcard(rig_id: &str) -> String {
    format!("{KEY_PREFIX}/{rig_id}/actuator/**")
}

/// The sample index and time of an encoded flexlab message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Stamp {
    /// Field 1, `index`.
    pub index: u64,
    /// Field 2, `time_ns`.
    pub time_ns: u64,
    /// Bytes of stamp fields the payload starts with: `payload[lead..]` holds every field
    /// but those (what a decoder that has the stamp already needs to read).
    pub lead: usize,
}

/// Why [`peek_stamp`] could not read a payload.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("protobuf payload ends inside a field at byte {0}")]
    Truncated(usize),
    #[error("protobuf varint too long at byte {0}")]
    VarintOverflow(usize),
    #[error("protobuf field {field} has unsupported wire type {wire_type} at byte {offset}")]
    WireType {
        field: u64,
        wire_type: u8,
        offset: usize,
    },
    #[error("protobuf field {field} (`{name}`) has wire type {wire_type}, expected varint")]
    StampType {
        field: u64,
        name: &'static str,
        wire_type: u8,
    },
    #[error("protobuf string at byte {0} is not UTF-8")]
    Utf8(usize),
    #[error("protobuf field number out of range at byte {0}")]
    FieldNumber(usize),
}

#[inline(always)]
fn read_varint(buf: &[u8], pos: &mut usize) -> Result<u64, WireError> {
    let start = *pos;
    let bytes = buf.get(start..).unwrap_or_default();
    // One byte (tags, small values): the common case.
    if let Some(&byte) = bytes.first() {
        if byte < 0x80 {
            *pos = start + 1;
            return Ok(u64::from(byte));
        }
    }
    // Two to eight bytes, eight at a time: find the first byte without the continuation
    // bit, keep the bytes up to it and pack their 7-bit groups.
    if let Some(word) = bytes.get(..8) {
        let mut w = [0u8; 8];
        w.copy_from_slice(word);
        let word = u64::from_le_bytes(w);
        let ends = !word & 0x8080_8080_8080_8080;
        if ends != 0 {
            let len = (ends.trailing_zeros() / 8 + 1) as usize;
            let keep = if len == 8 {
                u64::MAX
            } else {
                (1u64 << (8 * len)) - 1
            };
            let mut x = word & keep & 0x7f7f_7f7f_7f7f_7f7f;
            x = (x & 0x007f_007f_007f_007f) | ((x & 0x7f00_7f00_7f00_7f00) >> 1);
            x = (x & 0x0000_3fff_0000_3fff) | ((x & 0x3fff_0000_3fff_0000) >> 2);
            x = (x & 0x0000_0000_0fff_ffff) | ((x & 0x0fff_ffff_0000_0000) >> 4);
            *pos = start + len;
            return Ok(x);
        }
    }
    let mut value: u64 = 0;
    for (i, &byte) in bytes.iter().take(10).enumerate() {
        if i == 9 && byte > 1 {
            // Bits beyond 64.
            return Err(WireError::VarintOverflow(start));
        }
        value |= u64::from(byte & 0x7f) << (7 * i);
        if byte < 0x80 {
            *pos = start + i + 1;
            return Ok(value);
        }
    }
    if bytes.len() < 10 {
        Err(WireError::Truncated(start))
    } else {
        Err(WireError::VarintOverflow(start))
    }
}

/// Read `index` (field 1) and `time_ns` (field 2) from any encoded flexlab message, walking
/// the protobuf wire format (absent fields are 0, as in proto3). Never panics.
///
/// The walk stops once both fields were read (flexlab writes them first, once each; a
/// repeated stamp field counts at its first occurrence), so the rest of the payload is
/// left to the decoder of its type.
#[inline(always)]
pub fn peek_stamp(payload: &[u8]) -> Result<Stamp, WireError> {
    // The layout flexlab writes: `index` (tag 0x08) then `time_ns` (tag 0x10).
    if payload.first() == Some(&0x08) {
        let mut pos = 1;
        if let Ok(index) = read_varint(payload, &mut pos) {
            if payload.get(pos) == Some(&0x10) {
                pos += 1;
                if let Ok(time_ns) = read_varint(payload, &mut pos) {
                    return Ok(Stamp {
                        index,
                        time_ns,
                        lead: pos,
                    });
                }
            }
        }
    }
    // Anything else (index 0 is not on the wire, other orders, errors): the general walk.
    peek_stamp_walk(payload)
}

/// [`peek_stamp`] for any layout: walk the fields until both stamp fields were read (out
/// of line: the fast path above is inlined into every reader's per-message loop).
#[inline(never)]
fn peek_stamp_walk(payload: &[u8]) -> Result<Stamp, WireError> {
    let mut stamp = Stamp::default();
    let mut pos = 0;
    let (mut seen_index, mut seen_time) = (false, false);
    let mut leading = true;
    while pos < payload.len() && !(seen_index && seen_time) {
        let at = pos;
        let tag = read_varint(payload, &mut pos)?;
        let field = tag >> 3;
        let wire_type = (tag & 7) as u8;
        if field == 1 || field == 2 {
            if wire_type != 0 {
                return Err(WireError::StampType {
                    field,
                    name: if field == 1 { "index" } else { "time_ns" },
                    wire_type,
                });
            }
            let v = read_varint(payload, &mut pos)?;
            if field == 1 && !seen_index {
                stamp.index = v;
                seen_index = true;
            } else if field == 2 && !seen_time {
                stamp.time_ns = v;
                seen_time = true;
            }
            if leading {
                stamp.lead = pos;
            }
            continue;
        }
        leading = false;
        let skip = match wire_type {
            0 => {
                read_varint(payload, &mut pos)?;
                0
            }
            1 => 8,
            2 => {
                let len = read_varint(payload, &mut pos)?;
                usize::try_from(len).map_err(|_| WireError::Truncated(at))?
            }
            5 => 4,
            _ => {
                return Err(WireError::WireType {
                    field,
                    wire_type,
                    offset: at,
                })
            }
        };
        pos = pos
            .checked_add(skip)
            .filter(|&end| end <= payload.len())
            .ok_or(WireError::Truncated(at))?;
    }
    Ok(stamp)
}

#[cfg(test)]
mod tests;
