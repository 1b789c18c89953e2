//! Infinite-horizon discrete LQR (docs/method.md §8): the DARE on `(Φ, Γ, Q, R)`,
//!
//! ```text
//! P = ΦᵀPΦ − ΦᵀPΓ(R + ΓᵀPΓ)⁻¹ΓᵀPΦ + Q,   K = (R + ΓᵀPΓ)⁻¹ΓᵀPΦ,   u_k = −K s_k
//! ```
//! checked so that every eigenvalue of `Φ − ΓK` lies strictly inside the unit circle.

use flexlab_model::{discrete_eigenvalues, solve_dare, Discrete};
use nalgebra::{Complex, DMatrix};

use crate::error::{single_input, ControllerError};

/// A stationary LQR design.
#[derive(Debug, Clone, PartialEq)]
pub struct LqrDesign {
    /// The gain `K` (1×dim).
    pub k: DMatrix<f64>,
    /// The DARE solution `P`.
    pub p: DMatrix<f64>,
    /// Relative DARE residual (≤ 1e-12).
    pub relative_residual: f64,
    /// Solver iterations (SDA doubling + Newton steps).
    pub iterations: usize,
    /// Eigenvalues of `Φ − ΓK`.
    pub closed_loop_eigenvalues: Vec<Complex<f64>>,
    /// `max |λ(Φ − ΓK)| < 1`.
    pub spectral_radius: f64,
    /// Sampling period of the design (s).
    pub ts: f64,
}

impl LqrDesign {
    /// Solve the DARE and check closed-loop stability (error if any `|λ| ≥ 1`).
    pub fn infinite(
        discrete: &Discrete,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
    ) -> Result<Self, ControllerError> {
        single_input(discrete, q, r)?;
        let sol = solve_dare(&discrete.phi, &discrete.gamma, q, r)?;
        let closed = &discrete.phi - &discrete.gamma * &sol.k;
        let eig = discrete_eigenvalues(&closed)?;
        let rho = eig.iter().map(|l| l.norm()).fold(0.0, f64::max);
        if rho.is_nan() || rho >= 1.0 {
            return Err(ControllerError::Unstable {
                spectral_radius: rho,
            });
        }
        Ok(Self {
            k: sol.k,
            p: sol.p,
            relative_residual: sol.relative_residual,
            iterations: sol.iterations,
            closed_loop_eigenvalues: eig,
            spectral_radius: rho,
            ts: discrete.ts,
        })
    }

    /// The gain row as a slice (length dim).
    pub fn gain(&self) -> &[f64] {
        self.k.as_slice()
    }

    /// Time constant of the slowest closed-loop mode, `−Ts / ln ρ` (s).
    pub fn slowest_time_constant(&self) -> f64 {
        -self.ts / self.spectral_radius.ln()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::EnergyWeights;
    use flexlab_model::{zoh, ChainModel, RigConfig};

    #[test]
    fn chain_designs_are_stable_and_satisfy_the_dare() {
        for cfg in [RigConfig::lab(), RigConfig::sim()] {
            let model = ChainModel::true_model(&cfg);
            let d = zoh(&model.a_matrix(), &model.b_matrix(), 1e-3).unwrap();
            let w = EnergyWeights::lab();
            let (q, r) = (w.q_matrix(&model), w.r_matrix());
            let lqr = LqrDesign::infinite(&d, &q, &r).unwrap();
            println!(
                "{}: LQR residual {:.2e}, {} iterations, ρ {:.6} (τ {:.3} s), K = {:?}",
                cfg.name,
                lqr.relative_residual,
                lqr.iterations,
                lqr.spectral_radius,
                lqr.slowest_time_constant(),
                lqr.gain()
            );
            assert!(lqr.relative_residual <= 1e-12);
            assert_eq!(lqr.closed_loop_eigenvalues.len(), model.dim());
            assert!(lqr.spectral_radius < 1.0);
            // Independent check: the closed loop decays, ‖(Φ−ΓK)^N‖ ≪ 1 after 20 τ.
            let closed = &d.phi - &d.gamma * &lqr.k;
            let steps = (20.0 * lqr.slowest_time_constant() / 1e-3) as usize;
            let mut m = DMatrix::<f64>::identity(model.dim(), model.dim());
            for _ in 0..steps {
                m = &closed * m;
            }
            assert!(m.amax() < 1e-3, "{}", m.amax());
            // A rigid move of everything to x = 1 is the new equilibrium: K·s_ref = Σ K_pos
            // must be positive (the law pushes back towards the origin).
            let kpos: f64 = lqr.gain()[..model.n() + 1].iter().sum();
            assert!(kpos > 0.0);
        }
    }

    #[test]
    fn unstabilising_or_mis_shaped_designs_are_errors() {
        // Unweighted unstable scalar mode: no stabilising solution from SDA.
        let d = Discrete {
            phi: DMatrix::from_element(1, 1, 1.5),
            gamma: DMatrix::from_element(1, 1, 1.0),
            ts: 1e-3,
        };
        let zero = DMatrix::zeros(1, 1);
        let one = DMatrix::from_element(1, 1, 1.0);
        assert!(LqrDesign::infinite(&d, &zero, &one).is_err());
        assert!(matches!(
            LqrDesign::infinite(&d, &DMatrix::zeros(2, 2), &one),
            Err(ControllerError::Dimension { .. })
        ));
    }
}
