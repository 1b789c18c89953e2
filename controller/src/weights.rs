//! LQR weights of docs/method.md §8: the chain's mechanical energy plus a weight on the
//! point-of-interest (last mass) position, and the terminal weight `H`.
//!
//! ```text
//! Q = energy_scale · blockdiag(K_stiff, M) + tip_weight · e_xn e_xnᵀ,   R = r
//! ```
//! `½ sᵀ blockdiag(K, M) s` is kinetic + potential energy; it leaves the rigid mode
//! unweighted, which the tip term (index `n` of `s = [x0..xn, v0..vn]`) fixes.
//! Only ratios matter for the gain.

use flexlab_model::{solve_dare, ChainModel, Discrete};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::error::{non_negative, positive, ControllerError};

/// Weights of the energy-based LQR cost.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EnergyWeights {
    /// Multiplier of `blockdiag(K_stiff, M)`.
    pub energy_scale: f64,
    /// Weight on the last mass position error (`e_xn e_xnᵀ`).
    pub tip_weight: f64,
    /// Current weight `R` (1/A²).
    pub r: f64,
}

impl Default for EnergyWeights {
    fn default() -> Self {
        Self::lab()
    }
}

impl EnergyWeights {
    /// The starting point on `lab` of docs/method.md §8: `(1.0, 300.0, 0.1)`.
    pub fn lab() -> Self {
        Self {
            energy_scale: 1.0,
            tip_weight: 300.0,
            r: 0.1,
        }
    }

    /// The `sim` preset's weights: `(1.0, 30.0, 0.1)`. Its chain (19 g masses on 30 N/m
    /// links) under `lab`'s tip weight of 300 overshoots 7 %; a tenth of it gives 0.1–0.2 %
    /// and settles in 0.39 s (seeds 1–5, `flexlab sim --preset sim --seeds 5`). The
    /// residual vibration stays 6.5–12 µm for every weighting tried (energy 0.1–100, tip
    /// 3–300, r 0.1–10): a floor set by the estimates on this light chain, not by the
    /// weights.
    pub fn sim() -> Self {
        Self {
            energy_scale: 1.0,
            tip_weight: 30.0,
            r: 0.1,
        }
    }

    /// Check every weight is finite, `energy_scale, tip_weight ≥ 0`, `r > 0`.
    pub fn validate(&self) -> Result<(), ControllerError> {
        non_negative("energy_scale", self.energy_scale)?;
        non_negative("tip_weight", self.tip_weight)?;
        positive("r", self.r)
    }

    /// `Q = energy_scale·blockdiag(K, M) + tip_weight·e_xn e_xnᵀ` (`2(n+1)` square).
    pub fn q_matrix(&self, model: &ChainModel) -> DMatrix<f64> {
        let mut q = model.energy_weight() * self.energy_scale;
        let n = model.n();
        q[(n, n)] += self.tip_weight;
        q
    }

    /// `R` as a 1×1 matrix.
    pub fn r_matrix(&self) -> DMatrix<f64> {
        DMatrix::from_element(1, 1, self.r)
    }
}

/// The terminal weight `H` of the finite-horizon cost `ŝ_NᵀHŝ_N + Σ(…)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub enum TerminalWeight {
    /// `H = P_∞`, the infinite-horizon DARE solution (default). By Bellman's principle
    /// the finite-horizon schedule is then constant and equal to the stationary gain,
    /// so the switch to `K_∞` after the horizon is seamless.
    #[default]
    Riccati,
    /// `H = h·Q` (the paper's free choice): a larger `h` pulls the state harder to
    /// `s_ref` at the end of the horizon; the gains vary with time.
    ScaledQ(f64),
}

impl TerminalWeight {
    /// The matrix `H` for the given system and weights.
    pub fn matrix(
        &self,
        discrete: &Discrete,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
    ) -> Result<DMatrix<f64>, ControllerError> {
        match *self {
            Self::Riccati => Ok(solve_dare(&discrete.phi, &discrete.gamma, q, r)?.p),
            Self::ScaledQ(h) => {
                non_negative("terminal scale h", h)?;
                Ok(q * h)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexlab_model::{zoh, RigConfig};
    use nalgebra::DVector;

    #[test]
    fn q_is_energy_plus_tip_weight() {
        let model = ChainModel::true_model(&RigConfig::lab());
        let w = EnergyWeights::lab();
        let q = w.q_matrix(&model);
        let p = model.n() + 1;
        // sᵀQs for a state with only x_n = 1 cm: link k_{n-1} stretched + tip term.
        let mut s = DVector::zeros(2 * p);
        s[model.n()] = 0.01;
        let e = s.dot(&(&q * &s));
        assert!((e - (250.0 + 300.0) * 1e-4).abs() < 1e-15, "{e}");
        // Velocity block: the mass matrix, true actuator mass included.
        assert_eq!(q[(p, p)], model.actuator_mass);
        assert_eq!(q[(2 * p - 1, 2 * p - 1)], 0.15);
        assert_eq!(w.r_matrix()[(0, 0)], 0.1);
        assert!((&q - q.transpose()).amax() == 0.0);
    }

    #[test]
    fn terminal_weights_and_validation() {
        let model = ChainModel::true_model(&RigConfig::lab());
        let d = zoh(&model.a_matrix(), &model.b_matrix(), 1e-3).unwrap();
        let w = EnergyWeights::lab();
        let (q, r) = (w.q_matrix(&model), w.r_matrix());
        let h = TerminalWeight::ScaledQ(2.0).matrix(&d, &q, &r).unwrap();
        assert_eq!(h, &q * 2.0);
        let p = TerminalWeight::Riccati.matrix(&d, &q, &r).unwrap();
        assert!(flexlab_model::dare_residual(&d.phi, &d.gamma, &q, &r, &p) < 1e-12);
        assert!(TerminalWeight::ScaledQ(-1.0).matrix(&d, &q, &r).is_err());
        assert!(EnergyWeights { r: 0.0, ..w }.validate().is_err());
        assert!(EnergyWeights {
            tip_weight: f64::NAN,
            ..w
        }
        .validate()
        .is_err());
        assert!(w.validate().is_ok());
    }
}
