//! The paper's continuous-time Hamiltonian-transition form of the finite-horizon LQR
//! (eqs. 24–29, corrected as in docs/method.md §8), offered as a cross-check of the
//! discrete [`GainSchedule`](crate::schedule::GainSchedule), not as the control law.
//!
//! ```text
//! d/dt [x; p] = 𝓗 [x; p],   𝓗 = [[A, −B R_c⁻¹ Bᵀ], [−Q_c, −Aᵀ]]      (eq. 24 with −Aᵀ)
//! [x(t+τ); p(t+τ)] = Ψ(τ) [x(t); p(t)],   Ψ(τ) = e^{𝓗τ}                 (eq. 25)
//! p(T) = H x(T)                                                           (eq. 26)
//! P(t) = (P(t+τ) Ψ₁₂ − Ψ₂₂)⁻¹ (Ψ₂₁ − P(t+τ) Ψ₁₁),   P(T) = H              (eq. 27)
//! K(t) = R_c⁻¹ Bᵀ P(t)                                                    (eqs. 28–29)
//! ```
//!
//! Eq. 27 is applied one sample at a time (`τ = Ts`, one exponential for the whole
//! horizon): applied once over the horizon it needs `e^{𝓗T}`, whose entries grow like
//! `e^{|λ_max| T}` and lose every digit for horizons of a few tenths of a second.
//!
//! Weights equivalent to the discrete cost `Σ (sᵀQs + uᵀRu)` at period `Ts`: the sum is
//! a rectangle-rule integral, `Σ ≈ (1/Ts)∫(sᵀQs + uᵀRu)dt`, so `Q_c = Q/Ts`, `R_c = R/Ts`
//! and the same `H`; then `P(t_k) → P_k` and `K_k → K(t_{k+1})` (`K_k` is computed from
//! `P_{k+1}`) with an error `∝ Ts`. Its size depends on `H`: with `H = P_∞` it is a few %
//! at 1 ms; with an energy-shaped `H = Q` it is large near the end of the horizon, where
//! `K_{N−1} = (R + ΓᵀHΓ)⁻¹ΓᵀHΦ` picks up the `Ts²/2` part of `Γ` on `x0` through the
//! stiffness block of `H`, a relative term `≈ Ts·k0/(2·m_a)` (≈ 50 % on `lab` at 1 ms).

use flexlab_model::{expm, LinalgError};
use nalgebra::DMatrix;

use crate::error::{positive, ControllerError};

/// Continuous weights `(Q_c, R_c) = (Q/Ts, R/Ts)` equivalent to discrete `(Q, R)`.
pub fn continuous_weights(
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    ts: f64,
) -> Result<(DMatrix<f64>, DMatrix<f64>), ControllerError> {
    positive("ts", ts)?;
    Ok((q / ts, r / ts))
}

/// `K(t_k)` for `t_k = k·Ts`, `k = 0..=N` (`K(T) = R_c⁻¹BᵀH`).
#[derive(Debug, Clone, PartialEq)]
pub struct HamiltonianSchedule {
    gains: Vec<f64>,
    dim: usize,
    steps: usize,
    ts: f64,
}

impl HamiltonianSchedule {
    /// The schedule over `N = steps` samples (horizon `T = N·Ts`), module docs.
    pub fn new(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        q_c: &DMatrix<f64>,
        r_c: &DMatrix<f64>,
        h: &DMatrix<f64>,
        ts: f64,
        steps: usize,
    ) -> Result<Self, ControllerError> {
        positive("ts", ts)?;
        let n = a.nrows();
        for (what, m, shape) in [
            ("A", a, (n, n)),
            ("B (single input)", b, (n, 1)),
            ("Q_c", q_c, (n, n)),
            ("H", h, (n, n)),
            ("R_c", r_c, (1, 1)),
        ] {
            if m.shape() != shape {
                return Err(LinalgError::dims(what, shape, m.shape()).into());
            }
        }
        positive("R_c", r_c[(0, 0)])?;
        let r_inv = 1.0 / r_c[(0, 0)];
        let mut ham = DMatrix::zeros(2 * n, 2 * n);
        ham.view_mut((0, 0), (n, n)).copy_from(a);
        ham.view_mut((0, n), (n, n))
            .copy_from(&(b * b.transpose() * (-r_inv)));
        ham.view_mut((n, 0), (n, n)).copy_from(&(-q_c));
        ham.view_mut((n, n), (n, n)).copy_from(&(-a.transpose()));
        let psi = expm(&(ham * ts))?;
        let psi11 = psi.view((0, 0), (n, n)).into_owned();
        let psi12 = psi.view((0, n), (n, n)).into_owned();
        let psi21 = psi.view((n, 0), (n, n)).into_owned();
        let psi22 = psi.view((n, n), (n, n)).into_owned();

        let bt = b.transpose() * r_inv; // R_c⁻¹Bᵀ
        let mut gains = vec![0.0; (steps + 1) * n];
        let mut p = h.clone();
        gains[steps * n..].copy_from_slice((&bt * &p).as_slice());
        for k in (0..steps).rev() {
            let lhs = &p * &psi12 - &psi22;
            let rhs = &psi21 - &p * &psi11;
            let next = lhs
                .lu()
                .solve(&rhs)
                .ok_or(LinalgError::Singular("H·Ψ₁₂ − Ψ₂₂ (eq. 27)"))?;
            p = (&next + next.transpose()) * 0.5;
            if !p.iter().all(|x| x.is_finite()) {
                return Err(LinalgError::NonFinite("Hamiltonian Riccati step").into());
            }
            gains[k * n..(k + 1) * n].copy_from_slice((&bt * &p).as_slice());
        }
        Ok(Self {
            gains,
            dim: n,
            steps,
            ts,
        })
    }

    /// Horizon length `N` (the schedule has `N + 1` gains).
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Sampling period (s).
    pub fn ts(&self) -> f64 {
        self.ts
    }

    /// `K(t_k)`, clamped to `k ≤ N`.
    pub fn gain(&self, k: usize) -> &[f64] {
        let k = k.min(self.steps);
        &self.gains[k * self.dim..(k + 1) * self.dim]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schedule::GainSchedule;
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

    /// `(max over k, at k = N−1, at k = 0)` of the relative gain difference between the
    /// discrete recursion and the Hamiltonian form, horizon `0.5 s`, at period `ts`, for
    /// the continuous weights equivalent to the lab weights at 1 ms. `K_k` is computed
    /// from `P_{k+1}`, so it is compared with `K(t_{k+1})`.
    fn gap(cfg: &RigConfig, ts: f64, terminal: TerminalWeight) -> (f64, f64, f64) {
        let model = ChainModel::true_model(cfg);
        let (a, b) = (model.a_matrix(), model.b_matrix());
        let w = EnergyWeights::lab();
        let (q1, r1) = (w.q_matrix(&model), w.r_matrix());
        let (q_c, r_c) = continuous_weights(&q1, &r1, 1e-3).unwrap();
        let d1 = zoh(&a, &b, 1e-3).unwrap();
        let h = terminal.matrix(&d1, &q1, &r1).unwrap();
        let steps = (0.5 / ts).round() as usize;
        let d = zoh(&a, &b, ts).unwrap();
        let disc = GainSchedule::finite(&d, &(&q_c * ts), &(&r_c * ts), &h, steps).unwrap();
        let ham = HamiltonianSchedule::new(&a, &b, &q_c, &r_c, &h, ts, steps).unwrap();
        let worst = (0..steps)
            .map(|k| rel(disc.gain(k), ham.gain(k + 1)))
            .fold(0.0, f64::max);
        (
            worst,
            rel(disc.gain(steps - 1), ham.gain(steps)),
            rel(disc.gain(0), ham.gain(1)),
        )
    }

    #[test]
    fn agrees_with_the_discrete_schedule_to_order_ts() {
        for cfg in [RigConfig::lab(), RigConfig::sim()] {
            for (name, terminal, bound) in [
                ("H = P_inf(1 ms)", TerminalWeight::Riccati, 0.1),
                ("H = Q(1 ms)", TerminalWeight::ScaledQ(1.0), 1.0),
            ] {
                let (w3, end3, start3) = gap(&cfg, 1e-3, terminal);
                let (w4, end4, start4) = gap(&cfg, 1e-4, terminal);
                println!(
                    "{} {name}: Hamiltonian vs discrete K: Ts=1e-3 max {w3:.2e} \
                     (k=N-1 {end3:.2e}, k=0 {start3:.2e}); Ts=1e-4 max {w4:.2e} \
                     (k=N-1 {end4:.2e}, k=0 {start4:.2e})",
                    cfg.name
                );
                assert!(w3 < bound, "{w3}");
                assert!(w3 > 1e-3, "the comparison must not be trivially equal");
                // Error ∝ Ts: a ten times smaller period, a ~ten times smaller error.
                assert!(w4 < w3 / 5.0 && w4 > w3 / 20.0, "{w4} vs {w3}");
                assert!(start4 < start3 / 5.0);
            }
        }
    }

    #[test]
    fn terminal_gain_and_scalar_riccati_flow() {
        // Scalar ẋ = a x + b u: the Riccati ODE −ṗ = 2ap − b²p²/r + q has the stationary
        // root p∞ = r(a + √(a² + b²q/r))/b²; with P(T) = p∞ the schedule is constant.
        let (a, b, q, r): (f64, f64, f64, f64) = (0.7, 2.0, 3.0, 0.5);
        let p_inf = r * (a + (a * a + b * b * q / r).sqrt()) / (b * b);
        let m = |x: f64| DMatrix::from_element(1, 1, x);
        let s = HamiltonianSchedule::new(&m(a), &m(b), &m(q), &m(r), &m(p_inf), 1e-2, 200).unwrap();
        for k in [0, 100, 200] {
            assert!((s.gain(k)[0] - b * p_inf / r).abs() < 1e-12, "{k}");
        }
        // From H = 0 the flow rises towards p∞ going backwards in time.
        let s0 = HamiltonianSchedule::new(&m(a), &m(b), &m(q), &m(r), &m(0.0), 1e-2, 2000).unwrap();
        assert_eq!(s0.gain(2000)[0], 0.0);
        assert!((s0.gain(0)[0] - b * p_inf / r).abs() < 1e-10);
        assert!(s0.gain(1900)[0] < s0.gain(1000)[0]);
        assert!(HamiltonianSchedule::new(&m(a), &m(b), &m(q), &m(0.0), &m(0.0), 1e-2, 1).is_err());
    }
}
