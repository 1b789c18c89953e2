//! Reaction-force observer (docs/method.md §5, paper eq. 10).
//!
//! A disturbance observer built on the identified actuator `m̂`, `k̂f`, optionally with the
//! identified friction and cogging compensated:
//!
//! ```text
//! f̂_reac,k = LPF_greac(k̂f·i_k + γ·m̂·v_k + c·f_par(x_k, v_k)) − γ·m̂·v_k
//! f_par = cogging(x) − friction(v)            (c = 1 with compensation, 0 without)
//! ```
//!
//! Without compensation `f̂_reac` carries friction and cogging (tens of mN on `lab`).

use serde::{Deserialize, Serialize};

use crate::actuator::ActuatorParams;
use crate::filters::{exact_gamma, pole, LowPass};

/// Which input path the observer uses (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RfobForm {
    /// The paper's eq. 10: raw current against the drive velocity.
    Paper,
    /// The force input passes the drive's timing and low-pass first.
    Consistent,
}

/// Reaction-force observer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(from = "RfobWire", into = "RfobWire")]
pub struct ReactionForceObserver {
    params: ActuatorParams,
    compensate: bool,
    form: RfobForm,
    gamma: f64,
    /// `γ·m̂`, once (the product the step would form first anyway; not logged).
    gamma_mass: f64,
    lpf: LowPass,
    a_f: f64,
    /// `1 − a_f`, once (not logged).
    b_f: f64,
    ts: f64,
    prev_force: f64,
    prev_position: Option<f64>,
    path: f64,
    parasitic: f64,
}

/// What a [`ReactionForceObserver`] logs (the derived products are recomputed on reading).
#[derive(Serialize, Deserialize)]
struct RfobWire {
    params: ActuatorParams,
    compensate: bool,
    form: RfobForm,
    gamma: f64,
    lpf: LowPass,
    a_f: f64,
    ts: f64,
    prev_force: f64,
    prev_position: Option<f64>,
    path: f64,
    parasitic: f64,
}

impl From<RfobWire> for ReactionForceObserver {
    fn from(w: RfobWire) -> Self {
        Self {
            params: w.params,
            compensate: w.compensate,
            form: w.form,
            gamma: w.gamma,
            gamma_mass: w.gamma * w.params.mass,
            lpf: w.lpf,
            a_f: w.a_f,
            b_f: 1.0 - w.a_f,
            ts: w.ts,
            prev_force: w.prev_force,
            prev_position: w.prev_position,
            path: w.path,
            parasitic: w.parasitic,
        }
    }
}

impl From<ReactionForceObserver> for RfobWire {
    fn from(r: ReactionForceObserver) -> Self {
        Self {
            params: r.params,
            compensate: r.compensate,
            form: r.form,
            gamma: r.gamma,
            lpf: r.lpf,
            a_f: r.a_f,
            ts: r.ts,
            prev_force: r.prev_force,
            prev_position: r.prev_position,
            path: r.path,
            parasitic: r.parasitic,
        }
    }
}

impl ReactionForceObserver {
    /// Observer on the identified actuator with corner `g_reac` (rad/s).
    pub fn new(params: ActuatorParams, g_reac: f64, ts: f64, compensate: bool) -> Self {
        let a = pole(g_reac, ts);
        Self {
            params,
            compensate,
            form: RfobForm::Paper,
            gamma: exact_gamma(a, ts),
            gamma_mass: exact_gamma(a, ts) * params.mass,
            lpf: LowPass::with_pole(a),
            a_f: 0.0,
            b_f: 1.0,
            ts,
            prev_force: 0.0,
            prev_position: None,
            path: 0.0,
            parasitic: 0.0,
        }
    }

    /// The consistent form for a drive whose pseudo-differentiator corner is `g_f`.
    /// Starts from rest, like the drive's velocity.
    pub fn consistent(
        params: ActuatorParams,
        g_reac: f64,
        g_f: f64,
        ts: f64,
        compensate: bool,
    ) -> Self {
        let mut o = Self::new(params, g_reac, ts, compensate);
        o.form = RfobForm::Consistent;
        o.a_f = pole(g_f, ts);
        o.b_f = 1.0 - o.a_f;
        o.lpf.step(0.0);
        o
    }

    /// One sample (measured current, encoder position, drive velocity) in, `f̂_reac` out.
    #[inline]
    pub fn step(&mut self, current: f64, position: f64, velocity: f64) -> f64 {
        let gmv = self.gamma_mass * velocity;
        match self.form {
            RfobForm::Paper => {
                let par = if self.compensate {
                    self.params.parasitic_force(position, velocity)
                } else {
                    0.0
                };
                self.lpf.step(self.params.kf * current + gmv + par) - gmv
            }
            RfobForm::Consistent => {
                let prev = self.prev_position.unwrap_or(position);
                let par = if self.compensate {
                    let w = (position - prev) / self.ts;
                    self.params.parasitic_force(0.5 * (position + prev), w)
                } else {
                    0.0
                };
                self.consistent_filters(current, position, gmv, par)
            }
        }
    }

    /// One sample of the consistent form with the parasitic force given by the caller
    /// instead of evaluated here (an RFOB on another current but the same encoder and model
    /// takes the value a first one evaluated: the same bits, once). The form and the
    /// `compensate` flag of this observer are not consulted.
    #[inline]
    pub fn step_consistent_with_parasitic(
        &mut self,
        current: f64,
        position: f64,
        velocity: f64,
        parasitic: f64,
    ) -> f64 {
        self.consistent_filters(current, position, self.gamma_mass * velocity, parasitic)
    }

    /// The consistent form's filters, `gmv = γ·m̂·v` and the parasitic force `par` given.
    #[inline(always)]
    fn consistent_filters(&mut self, current: f64, position: f64, gmv: f64, par: f64) -> f64 {
        self.prev_position = Some(position);
        self.parasitic = par;
        let force = self.params.kf * current + par;
        let avg = 0.5 * (force + self.prev_force);
        self.prev_force = force;
        self.path = self.a_f * self.path + self.b_f * avg;
        self.lpf.step(self.path + gmv) - gmv
    }

    /// One sample of the paper form (docs/method.md §5) with the parasitic force given by the caller
    /// instead of evaluated here: `f̂ = LPF(kf·i + γ·m·v + parasitic) − γ·m·v`. What the
    /// `arso-exact` observer's output model describes when `i` and `parasitic` are the
    /// observer's own input current and compensation force (docs/method.md §7). The form and
    /// the `compensate` flag of this observer are not consulted.
    #[inline]
    pub fn step_with_parasitic(&mut self, current: f64, velocity: f64, parasitic: f64) -> f64 {
        let gmv = self.gamma_mass * velocity;
        self.parasitic = parasitic;
        self.lpf.step(self.params.kf * current + gmv + parasitic) - gmv
    }

    /// The compensated parasitic force of the last step (consistent form: at the
    /// interval's mid-position and velocity; 0 without compensation or in the paper form).
    pub fn parasitic_force(&self) -> f64 {
        self.parasitic
    }

    /// The input form.
    pub fn form(&self) -> RfobForm {
        self.form
    }

    /// The actuator model in use.
    pub fn params(&self) -> &ActuatorParams {
        &self.params
    }

    /// Whether friction and cogging are compensated.
    pub fn compensates(&self) -> bool {
        self.compensate
    }

    /// The drive's pseudo-differentiator pole `a_f` of the consistent form (0 in the paper
    /// form).
    pub fn drive_pole(&self) -> f64 {
        self.a_f
    }

    /// The filter pole and `γ` (exact f64, for the log).
    pub fn coefficients(&self) -> (f64, f64) {
        (self.lpf.pole(), self.gamma)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexlab_model::RigConfig;
    use flexlab_rig::{Rig, RigOptions};

    /// On the full simulated rig, the consistent compensated observer follows the true
    /// reaction force passed through the same filters; without compensation the error is
    /// the friction/cogging level, and the paper's form lags far behind.
    #[test]
    fn follows_the_rigs_true_reaction_force() {
        let cfg = RigConfig::lab();
        let mut rig = Rig::new(&cfg, RigOptions::default()).unwrap();
        let p = ActuatorParams::from_rig_truth(&cfg);
        let mut comp = ReactionForceObserver::consistent(p, cfg.g_reac, cfg.g_f, cfg.ts, true);
        let mut raw = ReactionForceObserver::consistent(p, cfg.g_reac, cfg.g_f, cfg.ts, false);
        let mut paper = ReactionForceObserver::new(p, cfg.g_reac, cfg.ts, true);
        let mut truth_f = LowPass::with_pole(pole(cfg.g_f, cfg.ts));
        let mut truth_r = LowPass::with_pole(pole(cfg.g_reac, cfg.ts));
        truth_f.step(0.0);
        truth_r.step(0.0);
        let mut prev_true = 0.0;
        let (mut e_comp, mut e_raw, mut e_paper, mut peak) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for k in 0..6000 {
            let t = k as f64 * cfg.ts;
            let x = rig.frame().actuator;
            let u = 40.0 * (0.01 * (0.5 * t).sin() - x.position) - 2.0 * x.velocity
                + 0.3 * (2.0 * std::f64::consts::PI * 3.0 * t).sin();
            let fc = comp.step(x.current, x.position, x.velocity);
            let fr = raw.step(x.current, x.position, x.velocity);
            let fp = paper.step(x.current, x.position, x.velocity);
            let ft = truth_r.step(truth_f.step(prev_true));
            prev_true = rig.true_reaction_force();
            if k > 1000 {
                e_comp = e_comp.max((fc - ft).abs());
                e_raw = e_raw.max((fr - ft).abs());
                e_paper = e_paper.max((fp - ft).abs());
                peak = peak.max(ft.abs());
            }
            rig.step(u);
        }
        eprintln!("peak {peak:.4} N, errors: consistent {e_comp:.4}, uncompensated {e_raw:.4}, paper {e_paper:.4}");
        assert!(peak > 0.2, "the chain must be loaded: peak {peak}");
        assert!(
            e_comp < 0.03 * peak,
            "compensated error {e_comp} vs peak {peak}"
        );
        assert!(
            e_raw > 2.0 * e_comp,
            "compensation must help: {e_raw} vs {e_comp}"
        );
        assert!(
            e_paper > 2.0 * e_comp,
            "the paper form is inconsistent: {e_paper}"
        );
    }
}
