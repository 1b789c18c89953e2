//! Disturbance observer (docs/method.md §3, paper eqs. 4–6).
//!
//! The disturbance is the force the nominal model does not explain,
//! `d = kf_n·i − m_mn·a0`, estimated without differentiating the velocity:
//!
//! ```text
//! d̂_k = LPF_gdist(kf_n·i_k + γ·m_mn·v_k) − γ·m_mn·v_k,   γ = (1 − a)/(a·Ts), a = e^{−g_dist·Ts}
//! ```
//!
//! which equals `kf_n·LPF(i) − m_mn·â` with `â` the exact-DC filtered acceleration.

use serde::{Deserialize, Serialize};

use crate::filters::{exact_gamma, pole, LowPass};

/// Disturbance observer on the nominal actuator.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(from = "DobWire", into = "DobWire")]
pub struct DisturbanceObserver {
    kf: f64,
    mass: f64,
    gamma: f64,
    /// `γ·m_mn`, once (the product the step would form first anyway; not logged).
    gamma_mass: f64,
    lpf: LowPass,
}

/// What a [`DisturbanceObserver`] logs (`γ·m_mn` is recomputed on reading).
#[derive(Serialize, Deserialize)]
struct DobWire {
    kf: f64,
    mass: f64,
    gamma: f64,
    lpf: LowPass,
}

impl From<DobWire> for DisturbanceObserver {
    fn from(w: DobWire) -> Self {
        Self {
            kf: w.kf,
            mass: w.mass,
            gamma: w.gamma,
            gamma_mass: w.gamma * w.mass,
            lpf: w.lpf,
        }
    }
}

impl From<DisturbanceObserver> for DobWire {
    fn from(d: DisturbanceObserver) -> Self {
        Self {
            kf: d.kf,
            mass: d.mass,
            gamma: d.gamma,
            lpf: d.lpf,
        }
    }
}

impl DisturbanceObserver {
    /// Observer on nominal `kf_n`, `m_mn` with corner `g_dist` (rad/s).
    pub fn new(kf_nominal: f64, mass_nominal: f64, g_dist: f64, ts: f64) -> Self {
        let a = pole(g_dist, ts);
        Self {
            kf: kf_nominal,
            mass: mass_nominal,
            gamma: exact_gamma(a, ts),
            gamma_mass: exact_gamma(a, ts) * mass_nominal,
            lpf: LowPass::with_pole(a),
        }
    }

    /// One sample (measured current, drive velocity) in, `d̂` out.
    #[inline]
    pub fn step(&mut self, current: f64, velocity: f64) -> f64 {
        let gmv = self.gamma_mass * velocity;
        self.lpf.step(self.kf * current + gmv) - gmv
    }

    /// The filter pole and `γ` (exact f64, for the log).
    pub fn coefficients(&self) -> (f64, f64) {
        (self.lpf.pole(), self.gamma)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filters::FilteredAcceleration;

    #[test]
    fn equals_nominal_force_minus_filtered_inertia() {
        let (kf, m, g, ts) = (4.3, 0.222, 50.0, 1e-3);
        let mut dob = DisturbanceObserver::new(kf, m, g, ts);
        let mut acc = FilteredAcceleration::new(g, ts);
        let mut li = LowPass::new(g, ts);
        for k in 0..2000 {
            let t = k as f64 * ts;
            let i = (7.0 * t).sin() + 0.2;
            let v = 0.1 * (3.0 * t).cos();
            let d = dob.step(i, v);
            let want = kf * li.step(i) - m * acc.step(v);
            assert!((d - want).abs() < 1e-10, "k={k}: {d} vs {want}");
        }
    }

    #[test]
    fn a_constant_disturbance_is_recovered() {
        // Mass m under kf·i − d0 with constant acceleration: v ramps, d̂ → d0 exactly.
        let (kf, m, g, ts) = (4.3, 0.222, 50.0, 1e-3);
        let (i, d0) = (0.5, 0.7);
        let acc = (kf * i - d0) / m;
        let mut dob = DisturbanceObserver::new(kf, m, g, ts);
        let mut d = 0.0;
        for k in 0..3000 {
            d = dob.step(i, acc * k as f64 * ts);
        }
        assert!((d - d0).abs() < 1e-9, "{d}");
    }
}
