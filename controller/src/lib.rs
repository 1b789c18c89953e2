//! Vibration-suppressing LQR of the actuator + chain (docs/method.md §8) and the PID
//! baseline, on the estimated state.
//!
//! - [`weights`] — `Q = energy_scale·blockdiag(K, M) + tip_weight·e_xn e_xnᵀ`, `R`, terminal `H`.
//! - [`lqr`] — infinite-horizon design (DARE), gain and closed-loop eigenvalues.
//! - [`schedule`] — finite-horizon backward Riccati recursion, time-varying gains `K_k`.
//! - [`hamiltonian`] — the paper's continuous Hamiltonian-transition form (cross-check).
//! - [`feedback`] — the online law `u_k = sat(−K_k(ŝ_k − s_ref))`.
//! - [`pid`] — PID on the actuator position with anti-windup (Fig. 4 baseline).
//! - [`pid_tuning`] — the PID baseline's pole-placement family on the identified model.
//! - [`shaper`] — ZV and ZVD input shapers on the set-point, from the model's lowest mode.
//! - [`command`] — the saturated current command the online laws return.
//! - [`error`] — [`ControllerError`].

pub mod command;
pub mod error;
pub mod feedback;
pub mod hamiltonian;
pub mod lqr;
pub mod pid;
pub mod pid_tuning;
pub mod schedule;
pub mod shaper;
pub mod weights;

pub use command::Command;
pub use error::ControllerError;
pub use feedback::{Gains, StateFeedback};
pub use hamiltonian::{continuous_weights, HamiltonianSchedule};
pub use lqr::LqrDesign;
pub use pid::{Pid, PidGains};
pub use pid_tuning::{PidTuning, RigidBodyLoop};
pub use schedule::GainSchedule;
pub use shaper::{InputShaper, Mode, ShaperDesign, ShaperKind};
pub use weights::{EnergyWeights, TerminalWeight};

pub use flexlab_model::{
    dare_residual, discrete_eigenvalues, solve_dare, spectral_radius, zoh, DareSolution, Discrete,
    LinalgError,
};
