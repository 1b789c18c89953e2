//! Finite-horizon LQR gain schedule with terminal weight `H` (docs/method.md §8, the
//! paper's form), by the backward Riccati recursion over `N` steps:
//!
//! ```text
//! P_N = H
//! K_k = (R + ΓᵀP_{k+1}Γ)⁻¹ ΓᵀP_{k+1}Φ
//! P_k = Q + ΦᵀP_{k+1}(Φ − ΓK_k)          k = N−1, …, 0
//! ```
//! The rows `K_0..K_{N−1}` are stored flat (`N·dim` values). After the horizon
//! (`k ≥ N`) [`GainSchedule::gain`] returns the infinite-horizon gain `K_∞` (DARE), which
//! is stabilising; holding `K_{N−1}` instead would not be in general (with `H = Q` it is a
//! one-step-lookahead gain). With `H = P_∞` the whole schedule equals `K_∞`.

use flexlab_model::{solve_dare, Discrete};
use nalgebra::DMatrix;

use crate::error::{single_input, ControllerError};

/// Time-varying gains `K_0..K_{N−1}`, then `K_∞`.
#[derive(Debug, Clone, PartialEq)]
pub struct GainSchedule {
    gains: Vec<f64>,
    infinite: Vec<f64>,
    dim: usize,
    steps: usize,
    p0: DMatrix<f64>,
    ts: f64,
}

impl GainSchedule {
    /// Backward recursion (module docs) from `P_N = h` over `steps = N` steps.
    pub fn finite(
        discrete: &Discrete,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        h: &DMatrix<f64>,
        steps: usize,
    ) -> Result<Self, ControllerError> {
        let dim = single_input(discrete, q, r)?;
        if h.shape() != (dim, dim) {
            return Err(ControllerError::Dimension {
                what: "H rows/columns",
                expected: dim,
                got: if h.nrows() != dim {
                    h.nrows()
                } else {
                    h.ncols()
                },
            });
        }
        if !h.iter().all(|x| x.is_finite()) {
            return Err(ControllerError::Invalid {
                what: "H",
                why: "non-finite entry",
            });
        }
        let infinite = solve_dare(&discrete.phi, &discrete.gamma, q, r)?
            .k
            .as_slice()
            .to_vec();
        let (phi, gamma) = (&discrete.phi, &discrete.gamma);
        let mut gains = vec![0.0; steps * dim];
        let mut p = h.clone();
        for k in (0..steps).rev() {
            let gtp = gamma.transpose() * &p; // 1×dim
            let s = r[(0, 0)] + (&gtp * gamma)[(0, 0)];
            if !(s.is_finite() && s > 0.0) {
                return Err(ControllerError::Invalid {
                    what: "R + ΓᵀPΓ",
                    why: "not positive (indefinite H or R)",
                });
            }
            let kk = (&gtp * phi) / s;
            gains[k * dim..(k + 1) * dim].copy_from_slice(kk.as_slice());
            let next = q + phi.transpose() * &p * (phi - gamma * &kk);
            p = (&next + next.transpose()) * 0.5;
        }
        Ok(Self {
            gains,
            infinite,
            dim,
            steps,
            p0: p,
            ts: discrete.ts,
        })
    }

    /// Rebuild a schedule from logged gains: `gains` = `K_0..K_{N−1}` flat (`N·dim`),
    /// `infinite` = `K_∞` (`dim`). `P_0` is not logged and is left empty (0×0).
    pub fn from_gains(
        gains: Vec<f64>,
        infinite: Vec<f64>,
        ts: f64,
    ) -> Result<Self, ControllerError> {
        let dim = infinite.len();
        if dim == 0 || !gains.len().is_multiple_of(dim) {
            return Err(ControllerError::Dimension {
                what: "logged gain schedule (a multiple of the gain length)",
                expected: dim,
                got: gains.len(),
            });
        }
        let period_ok = ts.is_finite() && ts > 0.0;
        if !gains.iter().chain(&infinite).all(|x| x.is_finite()) || !period_ok {
            return Err(ControllerError::Invalid {
                what: "logged gain schedule",
                why: "non-finite gain or period",
            });
        }
        Ok(Self {
            steps: gains.len() / dim,
            gains,
            infinite,
            dim,
            p0: DMatrix::zeros(0, 0),
            ts,
        })
    }

    /// The flat gains `K_0..K_{N−1}` (`N·dim`).
    pub fn gains_flat(&self) -> &[f64] {
        &self.gains
    }

    /// Horizon length `N` (steps).
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// State dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Sampling period (s).
    pub fn ts(&self) -> f64 {
        self.ts
    }

    /// Gain row for step `k`: `K_k` for `k < N`, `K_∞` for `k ≥ N` (module docs).
    #[inline]
    pub fn gain(&self, k: usize) -> &[f64] {
        if k < self.steps {
            &self.gains[k * self.dim..(k + 1) * self.dim]
        } else {
            &self.infinite
        }
    }

    /// The infinite-horizon gain `K_∞` used after the horizon.
    pub fn infinite_gain(&self) -> &[f64] {
        &self.infinite
    }

    /// Cost-to-go matrix `P_0` at the start of the horizon.
    pub fn p0(&self) -> &DMatrix<f64> {
        &self.p0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::{EnergyWeights, TerminalWeight};
    use flexlab_model::{zoh, ChainModel, RigConfig};

    fn rel(a: &[f64], b: &[f64]) -> f64 {
        let d = a
            .iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        d / b.iter().map(|x| x.abs()).fold(0.0, f64::max)
    }

    #[test]
    fn long_horizon_k0_converges_to_the_infinite_gain() {
        for cfg in [RigConfig::lab(), RigConfig::sim()] {
            let model = ChainModel::true_model(&cfg);
            let d = zoh(&model.a_matrix(), &model.b_matrix(), 1e-3).unwrap();
            let w = EnergyWeights::lab();
            let (q, r) = (w.q_matrix(&model), w.r_matrix());
            let h = TerminalWeight::ScaledQ(1.0).matrix(&d, &q, &r).unwrap();
            let long = GainSchedule::finite(&d, &q, &r, &h, 20_000).unwrap();
            let short = GainSchedule::finite(&d, &q, &r, &h, 200).unwrap();
            let e_long = rel(long.gain(0), long.infinite_gain());
            let e_short = rel(short.gain(0), short.infinite_gain());
            let e_end = rel(long.gain(19_999), long.infinite_gain());
            println!(
                "{}: K_0 vs K_inf: N=20000 {e_long:.2e}, N=200 {e_short:.2e}; \
                 K_(N-1) vs K_inf {e_end:.2e}",
                cfg.name
            );
            assert!(e_long <= 1e-9, "{e_long}");
            // The schedule really is time-varying: short horizons and the end differ.
            assert!(e_short > 1e-3 && e_end > 1e-2);
            assert_eq!(long.gain(20_000), long.infinite_gain());
            assert_eq!(long.gain(usize::MAX), long.infinite_gain());
        }
    }

    #[test]
    fn riccati_terminal_weight_gives_a_constant_schedule() {
        let model = ChainModel::true_model(&RigConfig::lab());
        let d = zoh(&model.a_matrix(), &model.b_matrix(), 1e-3).unwrap();
        let w = EnergyWeights::lab();
        let (q, r) = (w.q_matrix(&model), w.r_matrix());
        let h = TerminalWeight::Riccati.matrix(&d, &q, &r).unwrap();
        let s = GainSchedule::finite(&d, &q, &r, &h, 300).unwrap();
        for k in [0, 150, 299] {
            assert!(rel(s.gain(k), s.infinite_gain()) < 1e-10, "{k}");
        }
    }

    #[test]
    fn last_gain_is_the_one_step_formula_and_bad_h_is_rejected() {
        let model = ChainModel::true_model(&RigConfig::sim());
        let d = zoh(&model.a_matrix(), &model.b_matrix(), 1e-3).unwrap();
        let w = EnergyWeights::lab();
        let (q, r) = (w.q_matrix(&model), w.r_matrix());
        let h = &q * 3.0;
        let s = GainSchedule::finite(&d, &q, &r, &h, 10).unwrap();
        // K_{N−1} = (R + ΓᵀHΓ)⁻¹ΓᵀHΦ, computed directly.
        let den = 0.1 + (d.gamma.transpose() * &h * &d.gamma)[(0, 0)];
        let want = (d.gamma.transpose() * &h * &d.phi) / den;
        assert!(rel(s.gain(9), want.as_slice()) < 1e-14);
        assert!(GainSchedule::finite(&d, &q, &r, &DMatrix::zeros(3, 3), 10).is_err());
        // Zero horizon: only K_∞.
        let z = GainSchedule::finite(&d, &q, &r, &h, 0).unwrap();
        assert_eq!(z.gain(0), z.infinite_gain());
    }
}
