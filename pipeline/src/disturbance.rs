//! Compensation of the actuator force no model explains (docs/method.md §8,
//! "Disturbance compensation").
//!
//! The reaction-force observer measures every force on the mover that `k̂f·i`, `m̂·a` and
//! the identified friction and cogging do not explain; the state observer's chain model
//! says which part of it the first link pushes back with, `C_f·ŝ = k0·(x̂0 − x̂1) +
//! b0·(v̂0 − v̂1)`. Passed through the consistent RFOB's drive and observer low-passes (so
//! the two are compared as the RFOB computes its estimate), their difference is the force on
//! the mover that nothing models:
//!
//! ```text
//! p_k = a_f·p_{k−1} + (1 − a_f)·C_f·ŝ_{k−1}        a_f = e^{−g_f·Ts}
//! φ_k = a·φ_{k−1} + (1 − a)·p_k                    a   = e^{−g_reac·Ts}
//! d̂_k = a_d·d̂_{k−1} + (1 − a_d)·(φ_k − f̂_reac,k)   a_d = e^{−g_d·Ts},  |d̂| ≤ d_max
//! ```
//!
//! `f̂_reac` comes from an RFOB of the estimator's own, fed the state observer's input current
//! (the law's command, without the current sensor's noise, docs/method.md §7).
//!
//! `d̂` joins the identified friction and cogging as a known force: the law cancels it and
//! the state observer adds it to its input, so a static force error (a friction or cogging
//! law that is not the rig's) leaves no set-point offset. `g_d` is well below the LQR's
//! bandwidth and the chain's modes, so what `d̂` removes is the slow part of the error; the
//! bound `d_max` keeps a wrong chain model or a blocked mover from winding it up.
//!
//! `d̂` learns only at standstill, `|v_k| ≤ v_gate` (the drive velocity; the pipeline uses the
//! identified Coulomb smoothing velocity `v_s`), and holds its value while the mover moves
//! faster: what it is for is the force that holds the mover at rest, and the velocity-
//! dependent errors of a moving mover (a breakaway force while it creeps in, the chain's
//! transients) would otherwise be learned and unwound only slowly after it stops.

use flexlab_estimators::ReactionForceObserver;
use serde::{Deserialize, Serialize};

/// Estimate of the unmodelled actuator force (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActuatorDisturbance {
    /// Its own consistent reaction-force observer, fed the state observer's input current
    /// (the law's command, without the current sensor's noise, docs/method.md §7) and the
    /// parasitic force the pipeline's RFOB evaluated.
    rfob: ReactionForceObserver,
    /// First link stiffness `k0` (N/m) and damping `b0` (N·s/m) of the chain model.
    k0: f64,
    b0: f64,
    /// Drive velocity filter pole `a_f` and RFOB pole `a`.
    a_drive: f64,
    a_reac: f64,
    /// The drive-filtered modelled force.
    path: f64,
    /// Estimator pole `a_d`.
    a_slow: f64,
    /// Bound `d_max` on `|d̂|` (N).
    bound: f64,
    /// `φ`.
    phi: f64,
    /// `d̂` (N): the unmodelled force on the mover, positive along `x`.
    estimate: f64,
    /// `v_gate` (m/s): `d̂` learns only where `|v| ≤ v_gate` (`None`: always).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    gate_velocity: Option<f64>,
}

impl ActuatorDisturbance {
    /// An estimator reading its own copy of `rfob` (a consistent RFOB at rest: its drive and
    /// observer poles are the ones `φ` is filtered with), for a chain whose first link is
    /// `(k0, b0)`, with its own corner `g_d` (rad/s) and bound `d_max` (N), at period `ts`.
    pub fn new(
        rfob: ReactionForceObserver,
        k0: f64,
        b0: f64,
        g_d: f64,
        d_max: f64,
        ts: f64,
    ) -> Self {
        Self {
            k0,
            b0,
            a_drive: rfob.drive_pole(),
            path: 0.0,
            a_reac: rfob.coefficients().0,
            a_slow: (-g_d * ts).exp(),
            bound: d_max,
            phi: 0.0,
            estimate: 0.0,
            gate_velocity: None,
            rfob,
        }
    }

    /// Learn only where the drive velocity is at most `v_gate` (m/s) in magnitude, and hold
    /// `d̂` elsewhere (module docs).
    pub fn learning_below(mut self, v_gate: f64) -> Self {
        self.gate_velocity = Some(v_gate);
        self
    }

    /// [`ActuatorDisturbance::new`] for the first link of `chain` (a chain without links:
    /// no modelled reaction, `k0 = b0 = 0`).
    pub fn for_chain(
        rfob: ReactionForceObserver,
        chain: &flexlab_model::ChainParams,
        g_d: f64,
        d_max: f64,
        ts: f64,
    ) -> Self {
        let k0 = chain.stiffness.first().copied().unwrap_or(0.0);
        let b0 = chain.damping.first().copied().unwrap_or(0.0);
        Self::new(rfob, k0, b0, g_d, d_max, ts)
    }

    /// One sample: the observer's input current, the encoder position and drive velocity of
    /// sample `k`, the parasitic force the pipeline's RFOB evaluated for it, and the chain
    /// state estimate of `k − 1` (`[x0..xn, v0..vn]`); returns `d̂_k`, the force to add to
    /// the known ones.
    #[inline]
    pub fn step(
        &mut self,
        current: f64,
        position: f64,
        velocity: f64,
        parasitic: f64,
        state: &[f64],
    ) -> f64 {
        let reaction = self
            .rfob
            .step_consistent_with_parasitic(current, position, velocity, parasitic);
        self.learn(reaction, velocity, state)
    }

    /// [`ActuatorDisturbance::update`] under the standstill gate: moving, the filters advance
    /// and the estimate holds (a NaN velocity holds too).
    #[inline]
    fn learn(&mut self, reaction_force: f64, velocity: f64, state: &[f64]) -> f64 {
        match self.gate_velocity {
            None => self.update(reaction_force, state),
            Some(gate) if velocity.abs() <= gate => self.update(reaction_force, state),
            Some(_) => {
                let held = self.estimate;
                self.update(reaction_force, state);
                self.estimate = held;
                held
            }
        }
    }

    /// The estimator's filters on the RFOB's estimate at `k` and the chain state estimate of
    /// `k − 1`; returns `d̂_k`.
    #[inline]
    fn update(&mut self, reaction_force: f64, state: &[f64]) -> f64 {
        let p = state.len() / 2;
        let modelled = if p >= 2 {
            self.k0 * (state[0] - state[1]) + self.b0 * (state[p] - state[p + 1])
        } else {
            0.0
        };
        self.path = self.a_drive * self.path + (1.0 - self.a_drive) * modelled;
        self.phi = self.a_reac * self.phi + (1.0 - self.a_reac) * self.path;
        let r = self.phi - reaction_force;
        let d = self.a_slow * self.estimate + (1.0 - self.a_slow) * r;
        // A NaN input leaves the last estimate (the session's plausibility checks see it).
        if d.is_finite() {
            self.estimate = d.clamp(-self.bound, self.bound);
        }
        self.estimate
    }

    /// The last estimate `d̂` (N).
    pub fn estimate(&self) -> f64 {
        self.estimate
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TS: f64 = 1e-3;

    /// An estimator behind a consistent RFOB with 20 rad/s drive and 50 rad/s observer
    /// corners (its RFOB is not read: the tests feed the reaction force).
    fn estimator(k0: f64, b0: f64, g_d: f64, d_max: f64) -> ActuatorDisturbance {
        let actuator = flexlab_estimators::ActuatorParams::nominal(0.24, 4.3, 0.03);
        let rfob = ReactionForceObserver::consistent(actuator, 50.0, 20.0, TS, false);
        ActuatorDisturbance::new(rfob, k0, b0, g_d, d_max, TS)
    }

    /// An RFOB that reports `F − e` against a first link loaded with `F`: `d̂` → `e`. With
    /// the link unloaded (`φ = 0` throughout) the estimate is exactly the first-order
    /// response `e·(1 − a_d^k)`.
    #[test]
    fn a_constant_unmodelled_force_is_recovered_at_the_estimators_rate() {
        let (k0, b0, g_d, e) = (250.0, 0.2, 1.0, 0.012);
        let mut unloaded = estimator(k0, b0, g_d, 1.0);
        let a_d = (-g_d * TS).exp();
        for k in 1..=1000 {
            let out = unloaded.update(-e, &[0.0; 4]);
            let expected = e * (1.0 - a_d.powi(k));
            assert!((out - expected).abs() < 1e-12, "k={k}: {out} vs {expected}");
        }
        let force = 0.3;
        // x0 − x1 such that k0·(x0 − x1) = F; velocities 0.
        let state = [force / k0, 0.0, 0.0, 0.0];
        let mut loaded = estimator(k0, b0, g_d, 1.0);
        for _ in 0..15_000 {
            loaded.update(force - e, &state);
        }
        assert!(
            (loaded.estimate() - e).abs() < 1e-4 * e,
            "{} vs {e}",
            loaded.estimate()
        );
    }

    /// With a gate, the estimate learns only at standstill: it holds through samples whose
    /// drive velocity exceeds the gate (and a NaN velocity), and resumes below it.
    #[test]
    fn with_a_gate_it_learns_only_at_standstill() {
        let e = 0.01;
        let mut gated = estimator(250.0, 0.2, 2.0, 1.0).learning_below(2e-3);
        let mut free = estimator(250.0, 0.2, 2.0, 1.0);
        let state = [0.0; 4];
        for _ in 0..500 {
            gated.learn(-e, 0.0, &state);
            free.learn(-e, 0.0, &state);
        }
        assert_eq!(gated.estimate().to_bits(), free.estimate().to_bits());
        let learned = gated.estimate();
        assert!(learned > 0.5 * e, "{learned}");
        // Moving at 5 mm/s with a different force: held.
        for v in [5e-3, -5e-3, f64::NAN] {
            for _ in 0..200 {
                assert_eq!(gated.learn(10.0 * e, v, &state), learned);
            }
        }
        // Below the gate again: it learns.
        gated.learn(-e, 1e-3, &state);
        assert!(gated.estimate() > learned);
    }

    #[test]
    fn the_estimate_is_bounded_and_ignores_a_non_finite_input() {
        let mut d = estimator(250.0, 0.2, 5.0, 0.1);
        let state = [0.0; 4];
        for _ in 0..20_000 {
            d.update(-10.0, &state);
        }
        assert_eq!(d.estimate(), 0.1, "clamped at d_max");
        let before = d.estimate();
        assert_eq!(d.update(f64::NAN, &state), before);
        // A chain with no links has no modelled reaction.
        let mut none = estimator(0.0, 0.0, 5.0, 1.0);
        for _ in 0..20_000 {
            none.update(-0.05, &[0.0, 0.0]);
        }
        assert!((none.estimate() - 0.05).abs() < 1e-9);
    }
}
