//! The baselines the LQR is judged against, designed on the identified model by a stated
//! rule (docs/method.md §8, "Baselines"): a PID on the actuator encoder, and the same loop
//! behind a ZV and a ZVD input shaper on the set-point.
//!
//! # Rule
//!
//! Every baseline is an I-PD of [`flexlab_controller::pid_tuning`]'s pole-placement family,
//! differentiating the encoder through its own filter of corner
//! [`derivative_corner`]`(Ts) = 1/(5·Ts)` (200 rad/s at 1 kHz; the drive's 20 rad/s velocity
//! filter would cap the loop's poles at a sum of 20 rad/s). Its one free parameter `α` is
//! chosen by simulating the step of the rig's set-point on the identified model — actuator
//! and chain, linear, zero-order hold at `Ts`, from rest, for the run's length — through the
//! law's own code ([`Pid`]), over [`ALPHA_GRID`] log-spaced values of `α` in
//! `[ALPHA_MIN, 0.95·g_d/3]`:
//!
//! - a candidate whose closed loop on the model is unstable (a sampled eigenvalue on or
//!   outside the unit circle), or has a mode damped less than the least-damped mode of the
//!   chain with the actuator clamped (the loop may not take damping from the chain: a
//!   shaper would hide such a mode from the set-point, and friction and noise would still
//!   ring it), is refused, shaped or not;
//! - a candidate whose command exceeds [`HEADROOM`] (90 %) of the current limit is refused
//!   (the law must stay within the limit on the model, with headroom for the feedforward
//!   and for what the model does not have);
//! - the winner has the shortest settling time of the last mass into the ±2 % band
//!   ([`control_metrics`], the figure the runs are judged by), ties to the smaller residual
//!   vibration, then to the smaller `α`.
//!
//! The shaped baselines are the chosen PID's own loop (its `α`, its gains) behind one
//! set-point shaper per oscillatory mode of that loop on the model with `ζ < 1/√2` (the
//! eigenvalues of the sampled loop, mapped by `s = ln z / Ts`), convolved into one
//! ([`ShaperDesign::for_modes`]): a set-point shaper in front of a loop cancels the ringing
//! the set-point excites in the loop's own modes, not the open chain's. A shaped loop is
//! kept only if it leaves no more residual vibration (RMS about the mean over the last
//! second) than the PID on the model without the encoder's quantisation — whose limit
//! cycles would otherwise decide between two quiet loops.
//!
//! Friction and cogging are not in the design model: the baselines run with the identified
//! friction and cogging feedforward (`pid_feedforward`), and the integrator takes the rest.
//! The model has no noise; the runs judge the design on the rig.

use flexlab_controller::shaper::oscillatory_modes;
use flexlab_controller::{
    discrete_eigenvalues, zoh, ControllerError, Mode, Pid, PidGains, PidTuning, RigidBodyLoop,
    ShaperDesign, ShaperKind,
};
use flexlab_estimators::ActuatorParams;
use flexlab_model::{ChainModel, ChainParams, Discrete};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::metrics::{control_metrics, ControlMetrics};

/// Share of the current limit a candidate's command may reach on the model: the rest is
/// headroom for the friction feedforward added on the rig and for what the model does not
/// have.
pub const HEADROOM: f64 = 0.9;

/// Candidates of `α` (log-spaced).
pub const ALPHA_GRID: usize = 48;

/// Smallest `α` tried (rad/s): a loop slower than this would not settle in a run of
/// seconds.
pub const ALPHA_MIN: f64 = 0.5;

/// Highest `α` tried, as a fraction of the family's bound `g_d/3` (at the bound the fourth
/// pole reaches the origin).
pub const ALPHA_TOP: f64 = 0.95;

/// The corner of the baselines' own derivative filter at the sampling period `ts`:
/// `1/(5·Ts)` rad/s, a fifth of the sampling rate in rad/s — fast beside any loop the
/// family places (`α < g_d/3`), slow enough that an encoder count per sample moves the
/// derivative by a fifth of a count per sample.
pub fn derivative_corner(ts: f64) -> f64 {
    1.0 / (5.0 * ts)
}

/// One tuned baseline: the gains, its shaper, and what the model predicts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapedPid {
    /// The PID's gains.
    pub gains: PidGains,
    /// The set-point shaper (`None`: the plain PID).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shaper: Option<ShaperDesign>,
}

/// A tuned baseline with the figures of its design simulation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TunedBaseline {
    /// The law.
    pub law: ShapedPid,
    /// The chosen triple pole `−α` (rad/s, positive).
    pub alpha: f64,
    /// The step response on the identified model.
    pub predicted: ControlMetrics,
    /// Candidates simulated.
    pub candidates: usize,
    /// Candidates refused for a command beyond [`HEADROOM`] of the current limit.
    pub saturating: usize,
    /// Candidates refused for an unstable or under-damped closed loop on the model (every
    /// `α` whose loop is refused counts once).
    pub unstable: usize,
}

/// The three tuned baselines.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Baselines {
    /// The PID alone.
    pub pid: TunedBaseline,
    /// The PID behind a ZV shaper; `None` where no candidate qualifies (a rigid axis, whose
    /// loop has no lightly damped mode to shape).
    pub zv: Option<TunedBaseline>,
    /// The PID behind a ZVD shaper, likewise.
    pub zvd: Option<TunedBaseline>,
}

/// What the baselines are designed for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaselineSpec {
    /// Sampling period (s).
    pub ts: f64,
    /// Current limit (A).
    pub current_limit: f64,
    /// The set-point step (m).
    pub step: f64,
    /// The run's length (s).
    pub horizon: f64,
    /// The actuator encoder's resolution (m): the simulated law reads the position
    /// quantised to it, as on the rig (0: not quantised).
    pub encoder_resolution: f64,
}

/// Why no baseline could be designed.
#[derive(Debug, thiserror::Error)]
pub enum BaselineError {
    #[error("baseline design: {0}")]
    Controller(#[from] ControllerError),
    #[error("baseline design: {0}")]
    Spec(String),
    #[error(
        "baseline design: no candidate PID{what} stays within the current limit on the \
         identified model ({candidates} tried)"
    )]
    NoCandidate {
        what: &'static str,
        candidates: usize,
    },
}

/// The identified plant the baselines are simulated on.
struct Plant {
    discrete: Discrete,
    /// Index of the last mass's position in the state (0 for a rigid axis).
    tip: usize,
    /// Index of the actuator's velocity in the state.
    v0: usize,
    /// The least damping ratio of the chain's modes with the actuator clamped (0 without a
    /// chain): no closed loop may have a mode damped less.
    zeta_floor: f64,
}

impl Plant {
    fn new(actuator: &ActuatorParams, chain: &ChainParams, ts: f64) -> Result<Self, BaselineError> {
        let model = ChainModel::new(actuator.mass, actuator.kf, chain.clone());
        let a = model.a_matrix();
        let discrete = zoh(&a, &model.b_matrix(), ts).map_err(ControllerError::from)?;
        let n = chain.masses.len();
        // The clamped chain: A without the actuator's position and velocity rows/columns.
        let keep: Vec<usize> = (0..a.nrows()).filter(|&i| i != 0 && i != n + 1).collect();
        let clamped = DMatrix::from_fn(keep.len(), keep.len(), |r, c| a[(keep[r], keep[c])]);
        let zeta_floor = if n == 0 {
            0.0
        } else {
            oscillatory_modes(&clamped)
                .map_err(ControllerError::from)?
                .iter()
                .map(|m| m.zeta)
                .fold(f64::INFINITY, f64::min)
        };
        Ok(Self {
            discrete,
            tip: n,
            v0: n + 1,
            zeta_floor: if zeta_floor.is_finite() {
                zeta_floor.max(0.0)
            } else {
                0.0
            },
        })
    }

    /// The step response of `law` from rest: the control figures of the last mass.
    fn respond(
        &self,
        law: &ShapedPid,
        spec: &BaselineSpec,
    ) -> Result<ControlMetrics, BaselineError> {
        let mut pid = Pid::new(law.gains, spec.current_limit, spec.ts)?;
        if let Some(s) = &law.shaper {
            pid = pid.with_shaper(s.clone())?;
        }
        let steps = (spec.horizon / spec.ts).round() as usize;
        let (phi, gamma) = (&self.discrete.phi, &self.discrete.gamma);
        let mut x = DVector::zeros(phi.nrows());
        let mut next = DVector::zeros(phi.nrows());
        let mut tip = Vec::with_capacity(steps);
        let mut commands = Vec::with_capacity(steps);
        let mut saturated = 0usize;
        for _ in 0..steps {
            let q = spec.encoder_resolution;
            let x0: f64 = x[0];
            let y = if q > 0.0 { (x0 / q).round() * q } else { x0 };
            let c = pid.step(y, x[self.v0], spec.step);
            saturated += usize::from(c.saturated);
            commands.push(c.current);
            next.gemv(1.0, phi, &x, 0.0);
            next.axpy(c.current, &gamma.column(0), 1.0);
            std::mem::swap(&mut x, &mut next);
            tip.push(x[self.tip]);
        }
        Ok(control_metrics(
            &tip, &commands, saturated, spec.step, 0, spec.ts, 0.0,
        ))
    }

    /// The PID's sampled closed loop (module docs): its spectral radius and its oscillatory
    /// modes, lowest first.
    fn closed_loop(&self, gains: &PidGains, ts: f64) -> Result<(f64, Vec<Mode>), BaselineError> {
        let (phi, gamma) = (&self.discrete.phi, &self.discrete.gamma);
        let n = phi.nrows();
        let g = gains
            .derivative_corner
            .ok_or_else(|| BaselineError::Spec("the baselines differentiate the encoder".into()))?;
        let a = (-g * ts).exp();
        let c1 = (1.0 - a) / ts;
        // State [x_k, I_{k−1}, w_{k−1}, y_{k−1}] with y = x0 (docs/method.md §8):
        // u_k = (−kp − ki·Ts − kd·c1)·y_k + ki·I_{k−1} − kd·a·w_{k−1} + kd·c1·y_{k−1}.
        let (kp, ki, kd) = (gains.kp, gains.ki, gains.kd);
        let mut m = DMatrix::zeros(n + 3, n + 3);
        m.view_mut((0, 0), (n, n)).copy_from(phi);
        let gy = -kp - ki * ts - kd * c1;
        for r in 0..n {
            let b = gamma[(r, 0)];
            m[(r, 0)] += b * gy;
            m[(r, n)] = b * ki;
            m[(r, n + 1)] = -b * kd * a;
            m[(r, n + 2)] = b * kd * c1;
        }
        m[(n, 0)] = -ts;
        m[(n, n)] = 1.0;
        m[(n + 1, 0)] = c1;
        m[(n + 1, n + 1)] = a;
        m[(n + 1, n + 2)] = -c1;
        m[(n + 2, 0)] = 1.0;
        let eigenvalues = discrete_eigenvalues(&m).map_err(ControllerError::from)?;
        let radius = eigenvalues.iter().map(|z| z.norm()).fold(0.0, f64::max);
        let mut modes: Vec<Mode> = eigenvalues
            .into_iter()
            .filter(|z| z.im > 1e-12 && z.norm() > 0.0)
            .map(|z| Mode::from_eigenvalue(z.norm().ln() / ts, z.arg() / ts))
            .filter(|m| m.zeta < 1.0 && m.omega_n.is_finite())
            .collect();
        modes.sort_by(|x, y| x.omega_n.total_cmp(&y.omega_n));
        Ok((radius, modes))
    }
}

/// The candidate `α`s: [`ALPHA_GRID`] log-spaced values in `[ALPHA_MIN, ALPHA_TOP·g_d/3]`.
pub fn alpha_grid(family: &RigidBodyLoop) -> Vec<f64> {
    let top = ALPHA_TOP * family.alpha_bound();
    let lo = ALPHA_MIN.min(0.5 * top);
    let ratio = (top / lo).ln() / (ALPHA_GRID - 1) as f64;
    (0..ALPHA_GRID)
        .map(|i| lo * (ratio * i as f64).exp())
        .collect()
}

/// Whether `a` beats `b`: shorter settling (never settling is worst), then smaller
/// vibration; equal figures keep the earlier candidate (the smaller `α`).
fn better(a: &ControlMetrics, b: &ControlMetrics) -> bool {
    let t = |m: &ControlMetrics| m.settling_time.unwrap_or(f64::INFINITY);
    match t(a).total_cmp(&t(b)) {
        std::cmp::Ordering::Less => true,
        std::cmp::Ordering::Greater => false,
        std::cmp::Ordering::Equal => a.vibration_rms < b.vibration_rms,
    }
}

/// Tune the three baselines on the identified `actuator` and `chain` (module docs).
pub fn tune_baselines(
    actuator: &ActuatorParams,
    chain: &ChainParams,
    spec: &BaselineSpec,
) -> Result<Baselines, BaselineError> {
    let ok = |v: f64| v.is_finite() && v > 0.0;
    if !(ok(spec.ts) && ok(spec.current_limit) && ok(spec.step.abs()) && ok(spec.horizon)) {
        return Err(BaselineError::Spec(format!(
            "needs a positive period, current limit, step and run length (got {spec:?})"
        )));
    }
    let plant = Plant::new(actuator, chain, spec.ts)?;
    let family = RigidBodyLoop {
        total_mass: actuator.mass + chain.masses.iter().sum::<f64>(),
        kf: actuator.kf,
        derivative_corner: derivative_corner(spec.ts),
    };
    let mut pid = Search::new("");
    for alpha in alpha_grid(&family) {
        let PidTuning { gains, .. } = family.place(alpha)?;
        let (radius, modes) = plant.closed_loop(&gains, spec.ts)?;
        if radius >= 1.0 || modes.iter().any(|m| m.zeta < plant.zeta_floor) {
            // Unstable, or a mode less damped than the clamped chain's: a shaper would only
            // hide it from the set-point, and the rig's friction and noise would ring it.
            pid.candidates += 1;
            pid.unstable += 1;
            continue;
        }
        pid.consider(
            &plant,
            spec,
            alpha,
            ShapedPid {
                gains,
                shaper: None,
            },
        )?;
    }
    let pid = pid.finish()?;
    // The shaped baselines: the PID's own loop behind one shaper per lightly damped mode of
    // that loop on the model, kept only if it leaves no more vibration there than the PID —
    // on the model without the encoder's quantisation, whose limit cycles would decide a
    // comparison between two quiet loops by the floor, not by the set-point's ringing.
    let exact = BaselineSpec {
        encoder_resolution: 0.0,
        ..*spec
    };
    let cap = plant.respond(&pid.law, &exact)?.vibration_rms;
    let (_, modes) = plant.closed_loop(&pid.law.gains, spec.ts)?;
    let ringing: Vec<Mode> = modes
        .into_iter()
        .filter(|m| m.zeta < std::f64::consts::FRAC_1_SQRT_2)
        .collect();
    let shaped = |kind: ShaperKind, what: &'static str| -> Result<_, BaselineError> {
        let shaper = ShaperDesign::for_modes(kind, &ringing, spec.ts);
        if ringing.is_empty() || shaper.check(spec.ts).is_err() {
            return Ok(None);
        }
        let mut search = Search::new(what);
        search.unstable = pid.unstable;
        let law = ShapedPid {
            gains: pid.law.gains,
            shaper: Some(shaper),
        };
        if plant.respond(&law, &exact)?.vibration_rms > cap {
            return Ok(None);
        }
        search.consider(&plant, spec, pid.alpha, law)?;
        Ok(search.finish().ok())
    };
    let zv = shaped(ShaperKind::Zv, " with a ZV shaper")?;
    let zvd = shaped(ShaperKind::Zvd, " with a ZVD shaper")?;
    Ok(Baselines { pid, zv, zvd })
}

/// The running best of one baseline's candidates.
struct Search {
    what: &'static str,
    best: Option<(ShapedPid, f64, ControlMetrics)>,
    candidates: usize,
    saturating: usize,
    unstable: usize,
}

impl Search {
    fn new(what: &'static str) -> Self {
        Self {
            what,
            best: None,
            candidates: 0,
            saturating: 0,
            unstable: 0,
        }
    }

    fn consider(
        &mut self,
        plant: &Plant,
        spec: &BaselineSpec,
        alpha: f64,
        law: ShapedPid,
    ) -> Result<(), BaselineError> {
        self.candidates += 1;
        let m = plant.respond(&law, spec)?;
        if m.saturated_samples > 0 || m.peak_current > HEADROOM * spec.current_limit {
            self.saturating += 1;
            return Ok(());
        }
        if self.best.as_ref().is_none_or(|(_, _, b)| better(&m, b)) {
            self.best = Some((law, alpha, m));
        }
        Ok(())
    }

    fn finish(self) -> Result<TunedBaseline, BaselineError> {
        let (law, alpha, predicted) = self.best.ok_or(BaselineError::NoCandidate {
            what: self.what,
            candidates: self.candidates,
        })?;
        Ok(TunedBaseline {
            law,
            alpha,
            predicted,
            candidates: self.candidates,
            saturating: self.saturating,
            unstable: self.unstable,
        })
    }
}
