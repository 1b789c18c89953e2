//! Errors of the controller designs and online laws.

use flexlab_model::LinalgError;

/// What can go wrong designing or running a controller.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControllerError {
    /// A linear-algebra routine failed (dimensions, convergence, singularity).
    #[error(transparent)]
    Linalg(#[from] LinalgError),
    /// The closed loop `Φ − ΓK` is not stable.
    #[error("closed loop is not stable: spectral radius {spectral_radius}")]
    Unstable {
        /// `max |λ(Φ − ΓK)|`.
        spectral_radius: f64,
    },
    /// A length does not match the model's state dimension or input count.
    #[error("dimension mismatch in {what}: expected {expected}, got {got}")]
    Dimension {
        /// Which argument.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// A parameter is out of range or not finite.
    #[error("invalid {what}: {why}")]
    Invalid {
        /// Which parameter.
        what: &'static str,
        /// Why.
        why: &'static str,
    },
}

/// `Ok(())` when `x` is finite and `> 0`.
pub(crate) fn positive(what: &'static str, x: f64) -> Result<(), ControllerError> {
    if x.is_finite() && x > 0.0 {
        Ok(())
    } else {
        Err(ControllerError::Invalid {
            what,
            why: "must be finite and > 0",
        })
    }
}

/// `Ok(())` when `x` is finite and `≥ 0`.
pub(crate) fn non_negative(what: &'static str, x: f64) -> Result<(), ControllerError> {
    if x.is_finite() && x >= 0.0 {
        Ok(())
    } else {
        Err(ControllerError::Invalid {
            what,
            why: "must be finite and ≥ 0",
        })
    }
}

/// `Ok(())` when a single-input discrete system has the expected shapes.
pub(crate) fn single_input(
    d: &flexlab_model::Discrete,
    q: &nalgebra::DMatrix<f64>,
    r: &nalgebra::DMatrix<f64>,
) -> Result<usize, ControllerError> {
    let n = d.phi.nrows();
    if d.gamma.ncols() != 1 {
        return Err(ControllerError::Dimension {
            what: "Γ columns (single-input law)",
            expected: 1,
            got: d.gamma.ncols(),
        });
    }
    for (what, got) in [
        ("Φ columns", d.phi.ncols()),
        ("Γ rows", d.gamma.nrows()),
        ("Q rows", q.nrows()),
        ("Q columns", q.ncols()),
    ] {
        if got != n {
            return Err(ControllerError::Dimension {
                what,
                expected: n,
                got,
            });
        }
    }
    if r.shape() != (1, 1) {
        return Err(ControllerError::Dimension {
            what: "R (1×1)",
            expected: 1,
            got: r.len(),
        });
    }
    Ok(n)
}
