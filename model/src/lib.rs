//! Math core shared by every flexlab crate: the rig configuration ([`RigConfig`]),
//! the linear chain model ([`ChainModel`], docs/method.md §1 and §7), zero-order-hold
//! discretisation ([`zoh`]) and discrete Riccati solvers ([`riccati`]).
//!
//! Nothing here does I/O or reads the clock.

pub mod chain;
pub mod config;
pub mod expm;
pub mod riccati;
pub mod sample;
pub mod zoh;

pub use chain::ChainModel;
pub use sample::{ActuatorSample, SensorFrame};
pub use config::{ActuatorTruth, ChainParams, ConfigError, RigConfig};
