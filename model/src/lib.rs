//! Math core shared by every flexlab crate: the rig configuration ([`RigConfig`]),
//! the linear chain model ([`ChainModel`], docs/method.md §1 and §7), zero-order-hold
//! discretisation ([`zoh`](mod@zoh)) and discrete Riccati solvers ([`riccati`]).
//!
//! Nothing here does I/O or reads the clock.
//!
//! - [`chain`] — the linear actuator + chain model `ṡ = A·s + B·i`.
//! - [`config`] — rig configurations and presets.
//! - [`error`] — [`LinalgError`], the error of the linear-algebra routines.
//! - [`expm`](mod@expm) — matrix exponential (scaling and squaring, Padé 13).
//! - [`physics`] — the optional `[physics]` table: what a simulated rig may have that the
//!   model does not (Stribeck friction, current loop, delay, hardening links, mount).
//! - [`riccati`] — DARE (SDA + Newton refinement), steady-state Kalman gain, spectra.
//! - [`sample`] — what the rig measures each sample.
//! - [`validate`] — range checks of values read from files, unknown-key detection.
//! - [`zoh`](mod@zoh) — zero-order-hold discretisation `(Φ, Γ)`.

pub mod chain;
pub mod config;
pub mod error;
pub mod excitation;
pub mod expm;
pub mod physics;
pub mod riccati;
pub mod sample;
pub mod validate;
pub mod zoh;

pub use chain::ChainModel;
pub use config::{
    ActuatorTruth, ChainParams, ConfigError, FrictionLaw, RigConfig, SimulatorConfig,
};
pub use error::LinalgError;
pub use expm::expm;
pub use physics::PhysicsConfig;
pub use riccati::{
    dare_backward_error, dare_gain, dare_residual, discrete_eigenvalues, solve_dare,
    spectral_radius, steady_state_kalman, DareSolution, KalmanGain, DARE_TOLERANCE,
};
pub use sample::{ActuatorSample, SensorFrame};
pub use zoh::{zoh, Discrete};
