//! Errors of the linear-algebra core (ZOH, Riccati, spectra).

/// What can go wrong in the linear-systems routines. Every routine validates its
/// inputs and returns one of these instead of panicking.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LinalgError {
    /// Matrix dimensions do not agree.
    #[error("dimension mismatch in {what}: expected {expected}, got {got}")]
    DimensionMismatch {
        /// Which argument or product.
        what: &'static str,
        /// Expected shape, as text (`"8×8"`).
        expected: String,
        /// Actual shape.
        got: String,
    },
    /// An iteration did not reach its tolerance.
    #[error("{what} did not converge after {iterations} iterations (last measure {measure:e})")]
    NotConverged {
        /// Which iteration.
        what: &'static str,
        /// Iterations performed.
        iterations: usize,
        /// The last convergence measure (residual or step size).
        measure: f64,
    },
    /// A matrix that must be inverted (or factorised) is singular / not positive definite.
    #[error("singular matrix in {0}")]
    Singular(&'static str),
    /// The computed feedback does not stabilise the system (e.g. `(Φ, Q)` not detectable).
    #[error("{what} is not stabilising: closed-loop spectral radius {spectral_radius}")]
    NotStabilising {
        /// Which design.
        what: &'static str,
        /// `max |λ(Φ − ΓK)|`.
        spectral_radius: f64,
    },
    /// An input or intermediate value is NaN or infinite.
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    /// A scalar argument is out of range (e.g. `Ts ≤ 0`).
    #[error("invalid argument {what}: {why}")]
    InvalidArgument {
        /// Which argument.
        what: &'static str,
        /// Why it is invalid.
        why: String,
    },
}

impl LinalgError {
    /// A [`LinalgError::DimensionMismatch`] from shapes.
    pub fn dims(what: &'static str, expected: (usize, usize), got: (usize, usize)) -> Self {
        Self::DimensionMismatch {
            what,
            expected: format!("{}×{}", expected.0, expected.1),
            got: format!("{}×{}", got.0, got.1),
        }
    }
}

/// `Ok(())` when `m` has the shape `shape`.
pub(crate) fn expect_shape(
    what: &'static str,
    m: &nalgebra::DMatrix<f64>,
    shape: (usize, usize),
) -> Result<(), LinalgError> {
    if m.shape() == shape {
        Ok(())
    } else {
        Err(LinalgError::dims(what, shape, m.shape()))
    }
}

/// `Ok(())` when every entry of `m` is finite.
pub(crate) fn expect_finite(
    what: &'static str,
    m: &nalgebra::DMatrix<f64>,
) -> Result<(), LinalgError> {
    if m.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(LinalgError::NonFinite(what))
    }
}
