//! Design of the whole pipeline from a set of parameters (identified or true):
//! the ZOH model, the LQR weights and gain, the observer gain, and the report that
//! `flexlab design --json` prints (docs/method.md §7, §8).

use flexlab_controller::{
    zoh, ControllerError, Discrete, EnergyWeights, GainSchedule, LqrDesign, Pid, PidGains,
    StateFeedback, TerminalWeight,
};
use flexlab_estimators::state_observer::{
    ObserverError, ObserverNoise, ObserverSpec, ObserverVariant, StateObserver,
};
use flexlab_estimators::{ActuatorParams, DisturbanceObserver, ReactionForceObserver};
use flexlab_model::{ChainModel, ChainParams, LinalgError, RigConfig};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::baseline::{tune_baselines, BaselineSpec};
use crate::disturbance::ActuatorDisturbance;
use crate::online::{ControlLaw, Pipeline};
use crate::params::PipelineParams;

/// Errors designing a pipeline.
#[derive(Debug, thiserror::Error)]
pub enum DesignError {
    #[error("discretisation: {0}")]
    Linalg(#[from] LinalgError),
    #[error("controller design: {0}")]
    Controller(#[from] ControllerError),
    #[error("observer design: {0}")]
    Observer(#[from] ObserverError),
    /// A parameter out of its range ([`crate::params`]), named by its path.
    #[error("parameters: {0}")]
    Params(String),
}

/// Which control law the pipeline ends with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum LawKind {
    /// Infinite-horizon LQR.
    Lqr,
    /// Finite-horizon LQR gain schedule, then the infinite-horizon gain.
    LqrFinite,
    /// PID baseline on the actuator.
    Pid,
    /// The PID baseline behind its ZV set-point shaper (`pid_zv` of the parameters).
    PidZv,
    /// The PID baseline behind its ZVD set-point shaper (`pid_zvd`).
    PidZvd,
    /// No control.
    Off,
}

impl PipelineParams {
    /// Parameters with the given actuator and chain models on a rig's filters and limits.
    pub fn with_models(cfg: &RigConfig, actuator: ActuatorParams, chain: ChainParams) -> Self {
        let lab = cfg.name != "sim";
        let baselines = tune_baselines(&actuator, &chain, &baseline_spec(cfg)).ok();
        Self {
            ts: cfg.ts,
            kf_nominal: cfg.kf_nominal,
            mass_nominal: cfg.mass_nominal,
            g_dist: cfg.g_dist,
            g_reac: cfg.g_reac,
            g_f: cfg.g_f,
            current_limit: cfg.current_limit,
            weights: if lab {
                EnergyWeights::lab()
            } else {
                EnergyWeights::sim()
            },
            terminal: TerminalWeight::ScaledQ(10.0),
            horizon_time: Some(FINITE_HORIZON_TIME),
            horizon: None,
            observer: ObserverVariant::Encoder,
            noise: ObserverNoise {
                actuator_force_std: actuator_force_budget(&actuator),
                ..ObserverNoise::for_rig(cfg)
            },
            compensate: true,
            pid: baselines
                .as_ref()
                .map_or_else(|| untuned_pid(cfg), |b| b.pid.law.gains),
            pid_zv: baselines
                .as_ref()
                .and_then(|b| b.zv.as_ref())
                .map(|t| t.law.clone()),
            pid_zvd: baselines.and_then(|b| b.zvd).map(|t| t.law),
            pid_feedforward: true,
            command_input_tolerance: Some(COMMAND_INPUT_TOLERANCE * cfg.current_limit),
            disturbance_bandwidth: Some(disturbance_bandwidth(&actuator, &chain, cfg.g_reac)),
            disturbance_gate: None,
            actuator,
            chain,
        }
    }

    /// Gain rows of the finite-horizon schedule: `round(horizon_time/ts)`, or a legacy file's
    /// `horizon`, or [`FINITE_HORIZON_TIME`] when neither is given. Range-checked by
    /// [`PipelineParams::validate`] (1 to [`crate::params::MAX_HORIZON`]).
    pub fn horizon_samples(&self) -> usize {
        match (self.horizon_time, self.horizon) {
            (_, Some(h)) => h,
            (t, None) => {
                let rows = (t.unwrap_or(FINITE_HORIZON_TIME) / self.ts).round();
                // Saturating float → integer: a NaN or absurd value is refused by the range
                // check, never wrapped.
                rows as usize
            }
        }
    }

    /// Parameters from the rig's truth (for design checks; experiments use identified ones).
    pub fn from_truth(cfg: &RigConfig) -> Self {
        Self::with_models(cfg, ActuatorParams::from_rig_truth(cfg), cfg.chain.clone())
    }

    /// The linear model the design uses.
    pub fn model(&self) -> ChainModel {
        ChainModel::new(self.actuator.mass, self.actuator.kf, self.chain.clone())
    }
}

/// Default horizon of the finite-horizon LQR (s): the time the schedule covers, 600 gain rows
/// at 1 kHz, 1200 at 2 kHz (docs/method.md §8).
pub const FINITE_HORIZON_TIME: f64 = 0.6;

/// The default tolerance of the observer's command input, as a fraction of the current
/// limit, where the observer tuning (which sets five times the sensor noise it estimates,
/// [`crate::tuning::current_noise_std`]) did not run: 0.01 A on `lab` and `sim`, five times
/// their current sensors' 2 mA of noise, so that a sample is taken as the command only where
/// the drive visibly follows it. Looser (0.05 of the limit, 0.1 A) the observer takes the
/// command also while a lagging or delayed drive has not caught up: on `sim` with a
/// one-sample delay the LQR residual was 10.6 µm against 1.9 µm at this value, with a 30 Hz
/// current loop 17.4 against 3.7 µm, and 1.40 µm either way on the ideal drive
/// (docs/method.md §7).
pub const COMMAND_INPUT_TOLERANCE: f64 = 0.005;

/// The state observer's force noise on the mover per newton of identified Coulomb friction
/// (docs/method.md §7.1): the default budget (20 mN) is this fraction of `lab`'s 50 mN.
pub const ACTUATOR_FORCE_PER_COULOMB: f64 = 0.4;

/// The state observer's force noise on the mover, `σ_A = max(σ_A,default,
/// 0.4·F̂_c)` (docs/method.md §7.1): at standstill the Coulomb force can be anything in
/// `[−F_c, F_c]` and the smoothed sign is only a guess there, so the mover's unmodelled
/// force grows with the friction identification found; never below the default budget.
pub fn actuator_force_budget(actuator: &ActuatorParams) -> f64 {
    let scaled = ACTUATOR_FORCE_PER_COULOMB * actuator.coulomb;
    let floor = ObserverNoise::default().actuator_force_std;
    // `max` of a NaN (refused by the range check later) keeps the floor.
    floor.max(scaled)
}

/// The unmodelled-actuator-force estimate's corner is the chain's lowest clamped mode over
/// this (docs/method.md §8): a decade below the slowest dynamics the LQR damps.
pub const DISTURBANCE_SEPARATION: f64 = 10.0;

/// The corner when the chain has no mode to place it by (rad/s): a time constant of 1 s.
pub const DISTURBANCE_BANDWIDTH: f64 = 1.0;

/// Corner `g_d` of the unmodelled-actuator-force estimate (docs/method.md §8): the identified
/// chain's lowest clamped mode `ω₁` over [`DISTURBANCE_SEPARATION`] (1.8 rad/s on `lab` and
/// `sim`), [`DISTURBANCE_BANDWIDTH`] without one, never above the RFOB's corner `g_reac` it is
/// estimated behind.
pub fn disturbance_bandwidth(actuator: &ActuatorParams, chain: &ChainParams, g_reac: f64) -> f64 {
    let g = lowest_clamped_mode(actuator, chain)
        .map(|omega| omega / DISTURBANCE_SEPARATION)
        .filter(|g| g.is_finite() && *g > 0.0)
        .unwrap_or(DISTURBANCE_BANDWIDTH);
    if g_reac > 0.0 {
        g.min(g_reac)
    } else {
        g
    }
}

/// Bound on the compensated unmodelled force, as a fraction of the force at the current
/// limit (`d_max = 0.25·k̂f·i_max`): what a wrong chain model or a blocked mover can wind
/// the estimate up to.
pub const DISTURBANCE_BOUND: f64 = 0.25;

/// The lowest mode of the chain with the actuator clamped (rad/s, undamped; the
/// antiresonance of the actuator's response), of the model `actuator` and `chain`.
fn lowest_clamped_mode(actuator: &ActuatorParams, chain: &ChainParams) -> Option<f64> {
    let model = ChainModel::new(actuator.mass, actuator.kf, chain.clone());
    model
        .clamped_modes_hz()
        .first()
        .map(|hz| 2.0 * std::f64::consts::PI * hz)
}

/// What the baselines are tuned for on rig `cfg` ([`crate::baseline`]): its set-point step
/// and current limit, over a regulation run.
pub fn baseline_spec(cfg: &RigConfig) -> BaselineSpec {
    BaselineSpec {
        ts: cfg.ts,
        current_limit: cfg.current_limit,
        step: cfg.target,
        horizon: crate::sim::REGULATION_TIME,
        encoder_resolution: cfg.encoder_resolution,
    }
}

/// The hand-set gains the PID baseline had before it was tuned on the model ("untuned"):
/// [`PidGains::lab`] on `lab` and files derived from it, [`PidGains::sim`] on `sim` (the
/// paper's). Kept as a second baseline: the tuned PID is the fair one.
pub fn untuned_pid(cfg: &RigConfig) -> PidGains {
    if cfg.name == "sim" {
        PidGains::sim()
    } else {
        PidGains::lab()
    }
}

/// A designed pipeline: model, LQR and observer.
#[derive(Debug, Clone)]
pub struct Design {
    /// The parameters.
    pub params: PipelineParams,
    /// ZOH model of the identified plant.
    pub discrete: Discrete,
    /// State weight.
    pub q: DMatrix<f64>,
    /// Input weight.
    pub r: DMatrix<f64>,
    /// Terminal weight of the finite-horizon law.
    pub h: DMatrix<f64>,
    /// Infinite-horizon LQR.
    pub lqr: LqrDesign,
    /// The designed state observer (initial state: rest at the origin).
    pub observer: StateObserver,
}

impl Design {
    /// Design the LQR and the observer, from parameters that pass
    /// [`PipelineParams::validate`] (refused otherwise, naming every field out of range).
    pub fn new(params: PipelineParams) -> Result<Self, DesignError> {
        let mut check = flexlab_model::validate::Checker::new();
        params.check(&mut check);
        check.finish().map_err(DesignError::Params)?;
        // An empty chain is a rigid axis, the n = 0 case of the chain model
        // (docs/method.md §1, §10): state [x0, v0], the `encoder` observer, the LQR of the
        // actuator's position.
        let model = params.model();
        let discrete = zoh(&model.a_matrix(), &model.b_matrix(), params.ts)?;
        params.weights.validate()?;
        let q = params.weights.q_matrix(&model);
        let r = params.weights.r_matrix();
        let h = params.terminal.matrix(&discrete, &q, &r)?;
        let lqr = LqrDesign::infinite(&discrete, &q, &r)?;
        let spec = ObserverSpec {
            variant: params.observer,
            ts: params.ts,
            g_reac: params.g_reac,
            g_f: params.g_f,
            noise: params.noise,
            max_time_constant: None,
        };
        let observer = StateObserver::design(&model, &spec)?;
        Ok(Self {
            params,
            discrete,
            q,
            r,
            h,
            lqr,
            observer,
        })
    }

    /// The same design with another observer variant.
    pub fn with_observer(&self, variant: ObserverVariant) -> Result<Self, DesignError> {
        let mut p = self.params.clone();
        p.observer = variant;
        Self::new(p)
    }

    /// A fresh pipeline (all filters and the observer at rest) ending in `law`.
    pub fn pipeline(&self, law: LawKind, target: f64) -> Result<Pipeline, DesignError> {
        let p = &self.params;
        let law = match law {
            LawKind::Lqr => {
                ControlLaw::StateFeedback(StateFeedback::fixed(self.lqr.gain(), p.current_limit)?)
            }
            LawKind::LqrFinite => {
                let s = GainSchedule::finite(
                    &self.discrete,
                    &self.q,
                    &self.r,
                    &self.h,
                    p.horizon_samples(),
                )?;
                ControlLaw::StateFeedback(StateFeedback::scheduled(s, p.current_limit)?)
            }
            LawKind::Pid => ControlLaw::Pid {
                law: Pid::new(p.pid, p.current_limit, p.ts)?,
                feedforward: p.pid_feedforward,
            },
            LawKind::PidZv | LawKind::PidZvd => {
                let (name, shaped) = if law == LawKind::PidZv {
                    ("pid_zv", &p.pid_zv)
                } else {
                    ("pid_zvd", &p.pid_zvd)
                };
                let shaped = shaped.as_ref().ok_or_else(|| {
                    DesignError::Params(format!(
                        "the parameters have no `{name}` (the shaped PID baseline): `flexlab \
                         identify` writes it"
                    ))
                })?;
                let mut pid = Pid::new(shaped.gains, p.current_limit, p.ts)?;
                if let Some(s) = &shaped.shaper {
                    pid = pid.with_shaper(s.clone())?;
                }
                ControlLaw::Pid {
                    law: pid,
                    feedforward: p.pid_feedforward,
                }
            }
            LawKind::Off => ControlLaw::Off,
        };
        // The reported RFOB; the disturbance compensation reads a copy of it at rest.
        let rfob =
            ReactionForceObserver::consistent(p.actuator, p.g_reac, p.g_f, p.ts, p.compensate);
        let mut pipe = Pipeline::new(
            DisturbanceObserver::new(p.kf_nominal, p.mass_nominal, p.g_dist, p.ts),
            rfob,
            self.observer.clone(),
            law,
            p.actuator,
            p.compensate,
            p.ts,
            target,
        );
        pipe.set_params(p.clone());
        pipe.set_command_input(p.command_input_tolerance);
        if let Some(g) = p.disturbance_bandwidth {
            let bound = DISTURBANCE_BOUND * p.actuator.kf * p.current_limit;
            pipe.set_disturbance(Some(
                ActuatorDisturbance::for_chain(rfob, &p.chain, g, bound, p.ts)
                    .learning_below(p.disturbance_gate.unwrap_or(p.actuator.sign_velocity)),
            ));
        }
        if p.observer == ObserverVariant::ArsoExact {
            // The RFOB form arso-exact's output model is written for (docs/method.md §7).
            pipe.set_exact_rfob(Some(ReactionForceObserver::new(
                p.actuator,
                p.g_reac,
                p.ts,
                p.compensate,
            )));
        }
        Ok(pipe)
    }

    /// The report `flexlab design --json` prints.
    pub fn report(&self) -> DesignReport {
        let rows = |m: &DMatrix<f64>| -> Vec<Vec<f64>> {
            (0..m.nrows())
                .map(|r| (0..m.ncols()).map(|c| m[(r, c)]).collect())
                .collect()
        };
        let obs = self.observer.report();
        let outputs = match self.params.observer {
            ObserverVariant::Encoder => vec!["x0".to_string()],
            _ => vec!["x0".to_string(), "f_reac".to_string()],
        };
        DesignReport {
            params: self.params.clone(),
            state: state_names(self.params.chain.len()),
            phi: rows(&self.discrete.phi),
            gamma: rows(&self.discrete.gamma),
            q: rows(&self.q),
            r: rows(&self.r),
            h: rows(&self.h),
            lqr_gain: self.lqr.gain().to_vec(),
            lqr_relative_residual: self.lqr.relative_residual,
            lqr_closed_loop_eigenvalues: self
                .lqr
                .closed_loop_eigenvalues
                .iter()
                .map(|c| [c.re, c.im])
                .collect(),
            lqr_spectral_radius: self.lqr.spectral_radius,
            observer_variant: self.params.observer,
            observer_gain: rows(&self.observer.gain()),
            observer_outputs: outputs,
            observer_eigenvalues: obs.eigenvalues.clone(),
            observer_spectral_radius: obs.spectral_radius,
            observer_slowest_time_constant: obs.slowest_time_constant,
        }
    }
}

/// Names of the state entries `[x0, x1..xn, v0, v1..vn]`.
pub fn state_names(n: usize) -> Vec<String> {
    (0..=n)
        .map(|j| format!("x{j}"))
        .chain((0..=n).map(|j| format!("v{j}")))
        .collect()
}

/// The designed matrices, row-major, for checking with other tools.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DesignReport {
    /// The parameters designed from.
    pub params: PipelineParams,
    /// State entry names.
    pub state: Vec<String>,
    /// ZOH `Φ` (rows).
    pub phi: Vec<Vec<f64>>,
    /// ZOH `Γ` (rows).
    pub gamma: Vec<Vec<f64>>,
    /// LQR `Q`.
    pub q: Vec<Vec<f64>>,
    /// LQR `R`.
    pub r: Vec<Vec<f64>>,
    /// Terminal weight `H` of the finite-horizon law.
    pub h: Vec<Vec<f64>>,
    /// Infinite-horizon gain `K` (`u = −K·(s − s_ref)`).
    pub lqr_gain: Vec<f64>,
    /// DARE relative residual.
    pub lqr_relative_residual: f64,
    /// Eigenvalues of `Φ − ΓK` as `[re, im]`.
    pub lqr_closed_loop_eigenvalues: Vec<[f64; 2]>,
    /// Spectral radius of `Φ − ΓK`.
    pub lqr_spectral_radius: f64,
    /// Observer variant.
    pub observer_variant: ObserverVariant,
    /// Observer gain `L` (rows over the observer's augmented state).
    pub observer_gain: Vec<Vec<f64>>,
    /// Observer output names.
    pub observer_outputs: Vec<String>,
    /// Error-dynamics eigenvalues `[re, im]`.
    pub observer_eigenvalues: Vec<[f64; 2]>,
    /// Spectral radius of the error dynamics.
    pub observer_spectral_radius: f64,
    /// Slowest error time constant (s).
    pub observer_slowest_time_constant: f64,
}

/// Design from the rig's truth (what `flexlab design` prints for a preset).
pub fn design_from_truth(cfg: &RigConfig) -> Result<DesignReport, DesignError> {
    Ok(Design::new(PipelineParams::from_truth(cfg))?.report())
}
