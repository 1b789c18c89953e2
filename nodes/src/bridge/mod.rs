//! Live bridges: a real rig's own interface on one side, the flexlab key space on the other,
//! behaving on zenoh exactly as `flexlab rig` does (`docs/bridge.md`), so recorders,
//! controllers and replay work unchanged.
//!
//! - [`udp`]: a real-time target (Simulink Real-Time, dSPACE, a microcontroller) that
//!   sends one fixed-layout datagram per sample and applies the command datagrams it gets
//!   back; the layout is described in [`layout`]; which datagrams continue the target's
//!   own sequence is `flexlab_pipeline::sequence`.

pub mod layout;
pub mod udp;
