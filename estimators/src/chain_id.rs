//! Chain identification, offline (docs/method.md §6, paper eqs. 11–14).
//!
//! Two estimators of the link stiffnesses `k_j` and dampings `b_j` from a recorded run
//! in which only the actuator is measured (current `i_k`, encoder `x0_k`, drive
//! velocity `v0_k`, sample `k` at `t_k = k·Ts`, docs/method.md §2):
//!
//! - [`paper_rigid_estimate`] — the paper's rigid-manoeuvre least squares
//!   `f̂_reac = b·η + k·ζ`, `η = v0 − v̂`, `ζ = x0 − x̂`, `x̂ = ∬ f̂_reac / M_c`. It is kept
//!   as the paper's estimate and reported with its conditioning and its two flaws
//!   (the centre-of-mass bias `k_fit = 9/14·k` on a uniform 3-chain even with perfect
//!   signals, and a reaction force far below friction and observer error). See
//!   [`paper`].
//! - [`output_error_fit`] — the method that works: simulate the chain (masses `1..n`)
//!   driven by the measured actuator motion and fit every `k_j`, `b_j` to the
//!   reaction force measured from the actuator's own balance, both sides through the
//!   same timing and zero-phase filter. See [`output_error`].
//!
//! Internals: `foh` (exact first-order-hold discretisation of the chain driven by `x0`),
//! `problem` (the cost, multiple shooting, the staged fit; its zero-phase Butterworth is
//! `filters::zero_phase`, shared with [`crate::axis_id`]), `start` (the grid of starting
//! chains), `lm` (Levenberg–Marquardt), `covariance` (Newey–West and white-residual σ).
//!
//! Every routine validates its inputs (lengths, finiteness, record length) and returns a
//! [`ChainIdError`] instead of panicking; all are deterministic.

mod covariance;
mod foh;
mod lm;
pub mod output_error;
pub mod paper;
mod problem;
mod start;

pub use output_error::{
    measured_reaction_force, output_error_fit, output_error_fit_from, simulate_reaction_force,
    ChainFit, ChainParam, IdentifiabilityNote, OutputErrorOptions, SampledForce,
};
pub use paper::{
    com_stiffness, com_stiffness_factor, paper_rigid_estimate, paper_rigid_fit, PaperChainEstimate,
};

/// What can go wrong in chain identification.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ChainIdError {
    /// Two signals (or a signal and the chain) that must have the same length do not.
    #[error("length mismatch: {what} has {got} entries, expected {expected}")]
    LengthMismatch {
        /// Which signal or parameter vector.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// The record is too short for the method.
    #[error("record too short: {got} samples, need at least {needed} ({why})")]
    TooShort {
        /// Samples given.
        got: usize,
        /// Samples needed.
        needed: usize,
        /// What needs them.
        why: &'static str,
    },
    /// A NaN or infinite value in an input signal or parameter.
    #[error("non-finite value in {what} at index {index}")]
    NonFinite {
        /// Which signal or parameter.
        what: &'static str,
        /// First offending index.
        index: usize,
    },
    /// A scalar or vector argument out of its valid range.
    #[error("invalid argument {what}: {why}")]
    InvalidArgument {
        /// Which argument.
        what: &'static str,
        /// Why.
        why: String,
    },
    /// A least-squares problem without a unique solution (e.g. a run without motion).
    #[error("degenerate least-squares problem in {what}: {why}")]
    Degenerate {
        /// Which fit.
        what: &'static str,
        /// Why.
        why: String,
    },
    /// A simulation or fit produced non-finite numbers.
    #[error("numerical failure in {0}")]
    Numerical(&'static str),
    /// The matrix exponential of the discretisation failed.
    #[error(transparent)]
    Linalg(#[from] flexlab_model::LinalgError),
}

/// A recorded run, one entry per sample at period `ts` (docs/method.md §2): `current[k]`
/// is the measured current over `[t_{k−1}, t_k)`, `position[k]` the encoder reading at
/// `t_k`, `velocity[k]` the drive's pseudo-differentiated velocity at `t_k`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorRecord<'a> {
    /// Sampling period `Ts` (s).
    pub ts: f64,
    /// Measured current `i_k` (A).
    pub current: &'a [f64],
    /// Encoder position `x0_k` (m).
    pub position: &'a [f64],
    /// Drive velocity `v0_k` (m/s).
    pub velocity: &'a [f64],
}

impl ActuatorRecord<'_> {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.position.len()
    }

    /// True for an empty record.
    pub fn is_empty(&self) -> bool {
        self.position.is_empty()
    }

    /// Check `ts`, equal lengths, finiteness and a minimum length `min_len`.
    pub fn validate(&self, min_len: usize, why: &'static str) -> Result<(), ChainIdError> {
        check_ts(self.ts)?;
        let n = self.position.len();
        check_len("current", self.current.len(), n)?;
        check_len("velocity", self.velocity.len(), n)?;
        if n < min_len {
            return Err(ChainIdError::TooShort {
                got: n,
                needed: min_len,
                why,
            });
        }
        check_finite("current", self.current)?;
        check_finite("position", self.position)?;
        check_finite("velocity", self.velocity)?;
        Ok(())
    }
}

pub(crate) fn check_ts(ts: f64) -> Result<(), ChainIdError> {
    if ts.is_finite() && ts > 0.0 {
        Ok(())
    } else {
        Err(ChainIdError::InvalidArgument {
            what: "ts",
            why: format!("sampling period must be finite and > 0, got {ts}"),
        })
    }
}

pub(crate) fn check_len(
    what: &'static str,
    got: usize,
    expected: usize,
) -> Result<(), ChainIdError> {
    if got == expected {
        Ok(())
    } else {
        Err(ChainIdError::LengthMismatch {
            what,
            expected,
            got,
        })
    }
}

pub(crate) fn check_finite(what: &'static str, v: &[f64]) -> Result<(), ChainIdError> {
    match v.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(index) => Err(ChainIdError::NonFinite { what, index }),
    }
}

/// Masses `m_1..m_n`: non-empty, finite, > 0.
pub(crate) fn check_masses(masses: &[f64]) -> Result<(), ChainIdError> {
    if masses.is_empty() {
        return Err(ChainIdError::InvalidArgument {
            what: "masses",
            why: "the chain needs at least one mass".into(),
        });
    }
    check_finite("masses", masses)?;
    if let Some(j) = masses.iter().position(|&m| m <= 0.0) {
        return Err(ChainIdError::InvalidArgument {
            what: "masses",
            why: format!("masses[{j}] = {} must be > 0", masses[j]),
        });
    }
    Ok(())
}
