//! Zero-order-hold discretisation (docs/method.md §2 and §7).
//!
//! With the input held constant over `[t_k, t_k + Ts)`:
//!
//! ```text
//! s_{k+1} = Φ·s_k + Γ·u_k,   Φ = e^{A·Ts},   Γ = ∫₀^Ts e^{A·τ} dτ · B
//! exp([[A, B], [0, 0]]·Ts) = [[Φ, Γ], [0, I]]
//! ```
//! so both come from one exponential of the augmented `(n+m)×(n+m)` matrix.

use nalgebra::DMatrix;

use crate::error::{expect_finite, expect_shape, LinalgError};
use crate::expm::expm;

/// A discrete-time linear system `s_{k+1} = Φ·s_k + Γ·u_k` sampled at `ts`.
#[derive(Debug, Clone, PartialEq)]
pub struct Discrete {
    /// State transition `Φ = e^{A·Ts}` (n×n).
    pub phi: DMatrix<f64>,
    /// Input matrix `Γ = ∫₀^Ts e^{Aτ}dτ·B` (n×m).
    pub gamma: DMatrix<f64>,
    /// Sampling period (s).
    pub ts: f64,
}

impl Discrete {
    /// State dimension `n`.
    pub fn dim(&self) -> usize {
        self.phi.nrows()
    }

    /// Number of inputs `m`.
    pub fn inputs(&self) -> usize {
        self.gamma.ncols()
    }
}

/// ZOH discretisation of `ṡ = A·s + B·u` at period `ts` (module docs).
///
/// Errors: `A` not square, `B` with a different row count, non-finite entries, or
/// `ts` not a finite positive number.
pub fn zoh(a: &DMatrix<f64>, b: &DMatrix<f64>, ts: f64) -> Result<Discrete, LinalgError> {
    let n = a.nrows();
    expect_shape("zoh A", a, (n, n))?;
    expect_shape("zoh B", b, (n, b.ncols()))?;
    expect_finite("zoh A", a)?;
    expect_finite("zoh B", b)?;
    if !(ts.is_finite() && ts > 0.0) {
        return Err(LinalgError::InvalidArgument {
            what: "ts",
            why: format!("sampling period must be finite and > 0, got {ts}"),
        });
    }
    let m = b.ncols();
    let mut aug = DMatrix::zeros(n + m, n + m);
    aug.view_mut((0, 0), (n, n)).copy_from(&(a * ts));
    aug.view_mut((0, n), (n, m)).copy_from(&(b * ts));
    let e = expm(&aug)?;
    Ok(Discrete {
        phi: e.view((0, 0), (n, n)).into_owned(),
        gamma: e.view((0, n), (n, m)).into_owned(),
        ts,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ChainModel, RigConfig};

    /// Independent reference: `N = 2^k` sub-steps of `h = Ts/N`, each by a Taylor series
    /// of the augmented matrix to 30 terms (`‖aug·h‖ ≪ 1`, so truncation ≪ 1e-30), then
    /// composed by repeated doubling `(Φ, Γ) ← (Φ², Φ·Γ + Γ)`.
    fn substep_reference(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        ts: f64,
        k: u32,
    ) -> (DMatrix<f64>, DMatrix<f64>) {
        let n = a.nrows();
        let m = b.ncols();
        let h = ts / f64::from(2u32.pow(k));
        // Φ_h = Σ (Ah)^j / j!,  Γ_h = Σ A^j h^{j+1}/(j+1)! · B
        let mut phi = DMatrix::<f64>::identity(n, n);
        let mut term = DMatrix::<f64>::identity(n, n); // (A h)^j / j!
        let mut gsum = DMatrix::<f64>::identity(n, n) * h; // Σ A^j h^{j+1}/(j+1)!
        for j in 1..30 {
            term = &term * a * (h / j as f64);
            phi += &term;
            gsum += &term * (h / (j + 1) as f64);
        }
        let mut gamma = gsum * b;
        assert_eq!(gamma.ncols(), m);
        for _ in 0..k {
            gamma = &phi * &gamma + &gamma;
            phi = &phi * &phi;
        }
        (phi, gamma)
    }

    /// Column-wise relative error `max_j ‖x_j − y_j‖_∞ / ‖y_j‖_∞`.
    fn col_rel(x: &DMatrix<f64>, y: &DMatrix<f64>) -> f64 {
        (0..y.ncols())
            .map(|j| (x.column(j) - y.column(j)).amax() / y.column(j).amax())
            .fold(0.0, f64::max)
    }

    #[test]
    fn chain_models_match_a_substepped_taylor_reference() {
        for cfg in [RigConfig::lab(), RigConfig::sim()] {
            let model = ChainModel::true_model(&cfg);
            let (a, b) = (model.a_matrix(), model.b_matrix());
            let d = zoh(&a, &b, 1e-3).unwrap();
            let (phi_ref, gamma_ref) = substep_reference(&a, &b, 1e-3, 6);
            let e_phi = col_rel(&d.phi, &phi_ref);
            let e_gamma = col_rel(&d.gamma, &gamma_ref);
            println!("{}: ZOH rel err Φ {e_phi:.2e}, Γ {e_gamma:.2e}", cfg.name);
            assert!(e_phi <= 1e-12 && e_gamma <= 1e-12, "{e_phi} {e_gamma}");
            // The reference itself must be non-trivial: Γ reaches the last mass.
            assert!(gamma_ref[(model.n(), 0)] > 0.0);
        }
    }

    #[test]
    fn double_integrator_closed_form() {
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        for ts in [1e-4, 1e-3, 0.5, 20.0] {
            let d = zoh(&a, &b, ts).unwrap();
            let phi = DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0]);
            let gamma = DMatrix::from_row_slice(2, 1, &[ts * ts / 2.0, ts]);
            assert!(col_rel(&d.phi, &phi) < 1e-15, "{ts}");
            assert!(col_rel(&d.gamma, &gamma) < 1e-15, "{ts}: {}", d.gamma);
        }
    }

    #[test]
    fn bad_inputs_are_errors() {
        let a = DMatrix::zeros(2, 2);
        assert!(zoh(&a, &DMatrix::zeros(3, 1), 1e-3).is_err());
        assert!(zoh(&DMatrix::zeros(2, 3), &DMatrix::zeros(2, 1), 1e-3).is_err());
        assert!(zoh(&a, &DMatrix::zeros(2, 1), 0.0).is_err());
        assert!(zoh(&a, &DMatrix::zeros(2, 1), f64::NAN).is_err());
    }
}
