//! The online LQR law (docs/method.md §8):
//!
//! ```text
//! u_k = sat(−K_k·(ŝ_k − s_ref)),   s_ref = [r, …, r, 0, …, 0]
//! ```
//! positions (`x0..xn`) all at the set-point `r`, velocities 0, clipped to `±current_limit`.
//! `K_k` is a fixed gain or a [`GainSchedule`] whose time index advances once per step
//! and restarts at 0 whenever the set-point changes.
//!
//! [`StateFeedback::step`] is deterministic and allocation-free: one pass over the state
//! slice and the gain row.

use crate::command::Command;
use crate::error::{positive, ControllerError};
use crate::schedule::GainSchedule;

/// Where the gain row of step `k` comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum Gains {
    /// One stationary gain row (e.g. [`LqrDesign::gain`](crate::lqr::LqrDesign::gain)).
    Fixed(Vec<f64>),
    /// A finite-horizon schedule (then `K_∞`).
    Scheduled(GainSchedule),
}

impl Gains {
    #[inline]
    fn dim(&self) -> usize {
        match self {
            Self::Fixed(k) => k.len(),
            Self::Scheduled(s) => s.dim(),
        }
    }

    #[inline]
    fn row(&self, k: usize) -> &[f64] {
        match self {
            Self::Fixed(g) => g,
            Self::Scheduled(s) => s.gain(k),
        }
    }
}

/// Saturated state feedback around a shifted origin.
#[derive(Debug, Clone, PartialEq)]
pub struct StateFeedback {
    gains: Gains,
    positions: usize,
    limit: f64,
    index: usize,
    target: Option<f64>,
}

impl StateFeedback {
    /// A law with the given gains and current limit (A). The state dimension must be
    /// even, `2(n+1)` with `n ≥ 0` (`n = 0`: a rigid axis, `[x0, v0]`), and every gain
    /// finite.
    pub fn new(gains: Gains, current_limit: f64) -> Result<Self, ControllerError> {
        positive("current_limit", current_limit)?;
        let dim = gains.dim();
        if dim < 2 || !dim.is_multiple_of(2) {
            return Err(ControllerError::Dimension {
                what: "gain length (2(n+1), n ≥ 0)",
                expected: 2,
                got: dim,
            });
        }
        let finite = match &gains {
            Gains::Fixed(k) => k.iter().all(|x| x.is_finite()),
            Gains::Scheduled(s) => (0..=s.steps()).all(|k| s.gain(k).iter().all(|x| x.is_finite())),
        };
        if !finite {
            return Err(ControllerError::Invalid {
                what: "gain",
                why: "non-finite entry",
            });
        }
        Ok(Self {
            gains,
            positions: dim / 2,
            limit: current_limit,
            index: 0,
            target: None,
        })
    }

    /// A fixed gain row.
    pub fn fixed(gain: &[f64], current_limit: f64) -> Result<Self, ControllerError> {
        Self::new(Gains::Fixed(gain.to_vec()), current_limit)
    }

    /// A gain schedule.
    pub fn scheduled(schedule: GainSchedule, current_limit: f64) -> Result<Self, ControllerError> {
        Self::new(Gains::Scheduled(schedule), current_limit)
    }

    /// The gains.
    pub fn gains(&self) -> &Gains {
        &self.gains
    }

    /// Current limit (A).
    #[inline]
    pub fn limit(&self) -> f64 {
        self.limit
    }

    /// State dimension `2(n+1)`.
    #[inline]
    pub fn dim(&self) -> usize {
        2 * self.positions
    }

    /// The current set-point (`None` before the first one).
    pub fn target(&self) -> Option<f64> {
        self.target
    }

    /// Time index into the schedule (steps since the last set-point change).
    pub fn index(&self) -> usize {
        self.index
    }

    /// The gain row the next step will use.
    pub fn current_gain(&self) -> &[f64] {
        self.gains.row(self.index)
    }

    /// Set the set-point; a different value (bitwise) restarts the schedule at `k = 0`.
    pub fn set_target(&mut self, target: f64) {
        if self.target.map(f64::to_bits) != Some(target.to_bits()) {
            self.target = Some(target);
            self.index = 0;
        }
    }

    /// Forget the set-point and restart the schedule.
    pub fn reset(&mut self) {
        self.target = None;
        self.index = 0;
    }

    /// One sample: `u_k = sat(−K_k(ŝ_k − s_ref))` (module docs), then advance `k`.
    ///
    /// Errors (and leaves the law unchanged) on a wrong-length or non-finite estimate or
    /// a non-finite target.
    #[inline]
    pub fn try_step(
        &mut self,
        state_estimate: &[f64],
        target: f64,
    ) -> Result<Command, ControllerError> {
        if state_estimate.len() != self.dim() {
            return Err(ControllerError::Dimension {
                what: "state estimate",
                expected: self.dim(),
                got: state_estimate.len(),
            });
        }
        if !target.is_finite() {
            return Err(ControllerError::Invalid {
                what: "target",
                why: "must be finite",
            });
        }
        // A new set-point restarts the schedule; nothing is committed before the
        // estimate is known to be finite.
        let restart = self.target.map(f64::to_bits) != Some(target.to_bits());
        let index = if restart { 0 } else { self.index };
        let row = self.gains.row(index);
        let u = match (
            <&[f64; 8]>::try_from(row),
            <&[f64; 8]>::try_from(state_estimate),
        ) {
            // The 3-mass chain, unrolled.
            (Ok(k), Ok(s)) => feedback_3_masses(k, s, target),
            _ => {
                let (kx, kv) = row.split_at(self.positions);
                let (sx, sv) = state_estimate.split_at(self.positions);
                feedback(kx, kv, sx, sv, target)
            }
        };
        // The gains and the target are finite, so `u` is finite exactly when every entry of
        // the estimate is (a NaN or an infinity survives every product and sum, even with a
        // zero gain) — short of an overflow, which is refused as well.
        if !u.is_finite() {
            return Err(ControllerError::Invalid {
                what: "state estimate",
                why: "non-finite entry (or a feedback that overflows)",
            });
        }
        self.target = Some(target);
        self.index = index.saturating_add(1);
        Ok(Command::saturate(u, self.limit))
    }

    /// [`try_step`](Self::try_step), fail-safe: on invalid input it commands zero current
    /// (motor off, `saturated = false`) and leaves the law unchanged.
    #[inline]
    pub fn step(&mut self, state_estimate: &[f64], target: f64) -> Command {
        self.try_step(state_estimate, target).unwrap_or_default()
    }
}

/// `−(Σ_j Kx_j·(x̂_j − r) + Σ_j Kv_j·v̂_j)`: positions and velocities accumulate
/// separately (two short dependency chains instead of one long one), in a fixed order.
#[inline(always)]
fn feedback(kx: &[f64], kv: &[f64], sx: &[f64], sv: &[f64], target: f64) -> f64 {
    let mut ux = 0.0;
    let mut uv = 0.0;
    for ((&gx, &x), (&gv, &v)) in kx.iter().zip(sx).zip(kv.iter().zip(sv)) {
        ux += gx * (x - target);
        uv += gv * v;
    }
    -(ux + uv)
}

/// [`feedback`] for four positions and four velocities: the same operations in the same
/// order, so the same bits.
#[inline(always)]
fn feedback_3_masses(k: &[f64; 8], s: &[f64; 8], target: f64) -> f64 {
    let mut ux = 0.0;
    let mut uv = 0.0;
    for j in 0..4 {
        ux += k[j] * (s[j] - target);
        uv += k[4 + j] * s[4 + j];
    }
    -(ux + uv)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lqr::LqrDesign;
    use crate::weights::{EnergyWeights, TerminalWeight};
    use flexlab_model::{zoh, ChainModel, Discrete, RigConfig};
    use nalgebra::DVector;

    struct Run {
        settle: f64,
        peak_current: f64,
        saturated: bool,
        final_error: f64,
    }

    /// Closed loop on the exact ZOH model with the true state, from rest, to `target`;
    /// settling time = last exit of `x_n` from the ±2 % band (docs/method.md §9).
    fn run(d: &Discrete, n: usize, law: &mut StateFeedback, target: f64, steps: usize) -> Run {
        let mut s = DVector::zeros(d.dim());
        let (mut settle, mut peak, mut sat) = (0.0, 0.0f64, false);
        for k in 0..steps {
            let c = law.step(s.as_slice(), target);
            peak = peak.max(c.current.abs());
            sat |= c.saturated;
            s = &d.phi * &s + &d.gamma * c.current;
            if (s[n] - target).abs() > 0.02 * target {
                settle = (k + 1) as f64 * d.ts;
            }
        }
        Run {
            settle,
            peak_current: peak,
            saturated: sat,
            final_error: (0..=n).map(|j| (s[j] - target).abs()).fold(0.0, f64::max),
        }
    }

    fn lab() -> (ChainModel, Discrete, LqrDesign) {
        let model = ChainModel::true_model(&RigConfig::lab());
        let d = zoh(&model.a_matrix(), &model.b_matrix(), 1e-3).unwrap();
        let w = EnergyWeights::lab();
        let lqr = LqrDesign::infinite(&d, &w.q_matrix(&model), &w.r_matrix()).unwrap();
        (model, d, lqr)
    }

    #[test]
    fn lab_lqr_moves_the_last_mass_15mm_without_saturating() {
        let (model, d, lqr) = lab();
        let mut law = StateFeedback::fixed(lqr.gain(), 2.0).unwrap();
        let r = run(&d, model.n(), &mut law, 0.015, 3000);
        println!(
            "lab LQR, true state: settling {:.3} s, peak |i| {:.3} A, final error {:.1e} m",
            r.settle, r.peak_current, r.final_error
        );
        assert!(!r.saturated && r.peak_current < 2.0);
        assert!(r.settle > 0.1 && r.settle < 1.0, "{}", r.settle);
        assert!(r.final_error < 1e-6);
    }

    #[test]
    fn law_is_minus_k_times_the_shifted_state_and_saturates() {
        let k = [1.0, 2.0, 3.0, 4.0, 10.0, 20.0, 30.0, 40.0];
        let mut law = StateFeedback::fixed(&k, 2.0).unwrap();
        let s = [0.01, 0.02, 0.0, -0.01, 0.01, 0.0, 0.0, -0.01];
        let r = 0.015;
        let want = -(1.0 * (0.01 - r)
            + 2.0 * (0.02 - r)
            + 3.0 * (0.0 - r)
            + 4.0 * (-0.01 - r)
            + 10.0 * 0.01
            + 40.0 * -0.01);
        let c = law.step(&s, r);
        assert!(
            (c.current - want).abs() < 1e-15 && !c.saturated,
            "{c:?} vs {want}"
        );
        let c = law.step(&[0.0; 8], 1.0);
        assert_eq!(
            c,
            Command {
                current: 2.0,
                saturated: true
            }
        );
        // Invalid input: error from try_step, zero current from step, state unchanged.
        let idx = law.index();
        assert!(law.try_step(&[0.0; 7], r).is_err());
        assert!(law.try_step(&[f64::NAN; 8], r).is_err());
        // One bad entry anywhere is refused, also where the gain is zero (0·∞ = NaN)
        // and where two infinities of opposite sign meet.
        let mut zero_gain = k;
        zero_gain[5] = 0.0;
        let mut law0 = StateFeedback::fixed(&zero_gain, 2.0).unwrap();
        for i in 0..8 {
            for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                let mut e = s;
                e[i] = bad;
                assert!(law.try_step(&e, r).is_err(), "entry {i} = {bad}");
                assert!(
                    law0.try_step(&e, r).is_err(),
                    "zero gain, entry {i} = {bad}"
                );
            }
        }
        let mut opposite = s;
        opposite[0] = f64::INFINITY;
        opposite[1] = f64::NEG_INFINITY;
        assert!(law.try_step(&opposite, r).is_err());
        assert_eq!(law0.index(), 0);
        // The unrolled 3-mass sum and the general one agree to the bit (a 2-mass law
        // takes the general path).
        let k6 = [1.0, 2.0, 3.0, 10.0, 20.0, 30.0];
        let s6 = [0.01, 0.02, 0.0, 0.01, 0.0, -0.01];
        let general = -((1.0 * (0.01 - r) + 2.0 * (0.02 - r))
            + 3.0 * (0.0 - r)
            + ((10.0 * 0.01 + 20.0 * 0.0) + 30.0 * -0.01));
        let c6 = StateFeedback::fixed(&k6, 2.0).unwrap().step(&s6, r);
        assert_eq!(c6.current.to_bits(), general.to_bits());
        let sum8 = -((((1.0 * (0.01 - r) + 2.0 * (0.02 - r)) + 3.0 * (0.0 - r))
            + 4.0 * (-0.01 - r))
            + (((10.0 * 0.01 + 20.0 * 0.0) + 30.0 * 0.0) + 40.0 * -0.01));
        let c8 = StateFeedback::fixed(&k, 2.0).unwrap().step(&s, r);
        assert_eq!(c8.current.to_bits(), sum8.to_bits());
        assert_eq!(law.step(&[0.0; 3], r), Command::default());
        assert_eq!(law.index(), idx);
        assert!(StateFeedback::fixed(&[1.0; 5], 2.0).is_err());
        assert!(StateFeedback::fixed(&[1.0], 2.0).is_err());
        // A rigid axis, [x0, v0] (docs/method.md §10): u = −(k_x·(x0 − r) + k_v·v0).
        let rigid = StateFeedback::fixed(&[50.0, 3.0], 2.0)
            .unwrap()
            .step(&[0.01, -0.02], r);
        assert_eq!(
            rigid.current.to_bits(),
            (-(50.0 * (0.01 - r) + 3.0 * -0.02)).to_bits()
        );
        assert!(StateFeedback::fixed(&k, 0.0).is_err());
    }

    #[test]
    fn schedule_index_advances_and_restarts_on_a_new_target() {
        let (model, d, _) = lab();
        let w = EnergyWeights::lab();
        let (q, rm) = (w.q_matrix(&model), w.r_matrix());
        let h = TerminalWeight::ScaledQ(1.0).matrix(&d, &q, &rm).unwrap();
        let sched = GainSchedule::finite(&d, &q, &rm, &h, 400).unwrap();
        let k0 = sched.gain(0).to_vec();
        let k5 = sched.gain(5).to_vec();
        let mut law = StateFeedback::scheduled(sched, 2.0).unwrap();
        let s = vec![0.0; model.dim()];
        for _ in 0..5 {
            law.step(&s, 0.01);
        }
        assert_eq!(law.index(), 5);
        assert_eq!(law.current_gain(), &k5[..]);
        law.step(&s, 0.01);
        assert_eq!(law.index(), 6);
        // New set-point: the step uses K_0 again.
        let c = law.step(&s, 0.02);
        let want: f64 = -k0[..model.n() + 1].iter().map(|g| g * -0.02).sum::<f64>();
        assert!((c.current - want.clamp(-2.0, 2.0)).abs() < 1e-15);
        assert_eq!(law.index(), 1);
        law.reset();
        assert_eq!((law.index(), law.target()), (0, None));
        // The scheduled law also reaches the target (K_∞ after the horizon).
        let mut law =
            StateFeedback::scheduled(GainSchedule::finite(&d, &q, &rm, &h, 400).unwrap(), 2.0)
                .unwrap();
        let r = run(&d, model.n(), &mut law, 0.015, 4000);
        println!(
            "lab scheduled LQR (H = Q, N = 400): settling {:.3} s",
            r.settle
        );
        assert!(r.final_error < 1e-6);
    }
}
