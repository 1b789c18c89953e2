//! flexlab's nodes on zenoh: the zenoh configuration every node uses ([`net`]), the
//! simulated rig as a zenoh node ([`node`]) with its built-in open-loop inputs
//! ([`excite`]), the recorder node that writes a rig's messages into a session file
//! ([`record`]), the lab node — the one closed loop, for the controller and the
//! experiments ([`lab`]) — live bridges that put a real rig's own interface on the
//! same key space ([`bridge`]), and the live view that shows what is recorded to a viewer
//! as it arrives ([`view`]).
//!
//! Key space (from `flexlab-schemas`): `flexlab/<rig-id>/actuator/current`,
//! `…/actuator/encoder`, `…/aux/encoders`, `…/command/current`, `…/controller/estimate`,
//! `…/events`, `…/config`.
//!
//! The default link is loopback only: the rig listens on [`DEFAULT_ENDPOINT`]
//! (`tcp/127.0.0.1:7447`), everything else connects to it; see [`net`].
//!
//! Nothing here reads a clock except where a wall clock is the point: the realtime pacing
//! of the rig node and the receive time the recorder loop stamps on each message.

pub mod bridge;
pub mod error;
pub mod excite;
pub mod lab;
pub mod net;
pub mod node;
pub mod record;
mod safe_stop;
pub mod view;

pub use error::NodeError;
pub use excite::Excitation;
pub use flexlab_rig::RigOptions;
pub use lab::{run_lab, LabOptions, LabReport, LabRole};
pub use net::{Role, ZenohOptions, DEFAULT_ENDPOINT, DEFAULT_PORT};
pub use node::commands::RejectedCommands;
pub use node::handshake::Participant;
pub use node::{
    run_rig_node, sample_channels, CommandLatency, Pace, RigNodeOptions, RigNodeReport, RigSetup,
    DEFAULT_COMMAND_WATCHDOG, DEFAULT_DRAIN_TIMEOUT,
};
pub use record::{record, Ending, RecordOptions, RecordSink, RecordStats};
