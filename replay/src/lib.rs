//! Replay of logged sessions: reassemble per-sample frames from interleaved
//! channels ([`frames`]), run the same pipeline code as online, compare with the logged
//! estimates bit for bit and with the auxiliary encoders.

pub mod compare;
pub mod engine;
pub mod frames;
pub mod gaps;
pub mod identify;
pub mod log;
pub mod outputs;
pub mod params;
pub mod rigid;
pub mod session;
pub mod simulated;
pub mod sink;
