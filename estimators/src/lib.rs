//! Estimators of the sensorless pipeline: pure, deterministic state machines
//! (`step(&mut self, …) -> …`, allocation-free per sample, no I/O) and the offline
//! identification that designs them. Online control and replay call the same code.
//!
//! | module | implements (docs/method.md) |
//! |---|---|
//! | [`filters`] | low-pass, pseudo-differentiator, exact-DC filtered acceleration, regressor path (§2) |
//! | [`drive_current`] | the current the drive delivered, from its command: the regressor current (§4) |
//! | [`dob`] | disturbance observer on the nominal actuator (§3) |
//! | [`actuator`] | the identified actuator's force model (§4) |
//! | [`actuator_id`] | consistent-regressor actuator identification, one and two runs (§4) |
//! | [`axis_id`] | a rigid axis with a known force constant: IDIM-LS, per-direction friction (§4.1) |
//! | [`rfob`] | reaction-force observer with friction/cogging compensation (§5) |
//! | [`chain_id`] | the paper's rigid-manoeuvre chain estimate and the output-error fit (§6) |
//! | [`state_observer`] | action–reaction state observers `arso`, `encoder`, `arso-exact` (§7) |
//! | [`turns`] | bit-reproducible `sin`/`cos` of an angle in turns, the cogging basis (§4) |
//! | [`velocity`] | the drive's velocity estimate from the encoder position, for sessions without it (§2) |

pub mod actuator;
pub mod actuator_id;
pub mod axis_id;
pub mod chain_id;
pub mod dob;
pub mod drive_current;
pub mod filters;
mod regression;
pub mod rfob;
pub mod state_observer;
pub mod turns;
pub mod velocity;

pub use actuator::ActuatorParams;
pub use dob::DisturbanceObserver;
pub use rfob::ReactionForceObserver;
pub use velocity::VelocityEstimate;
