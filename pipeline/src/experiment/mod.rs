//! The identification and validation experiments and the experiment plan (docs/method.md
//! §4, §6, §7, §8, §9), run in-process on the simulated rig or online over zenoh with the
//! same laws.
//!
//! - [`Experiment`]: the method's experiments and their PD-plus-excitation drivers.
//! - [`law`]: what computes each command ([`law::ExperimentLaw`]).
//! - [`schedule`]: set-points over time ([`schedule::TargetSchedule`]).
//! - [`plan`]: one experiment's name, set-up, law, logged parameters and run options.
//! - [`events`]: the texts of the session events runs log.
//! - [`lockstep`]: the in-process lockstep loop every in-process run goes through;
//!   [`run`] records a [`Trace`] with it ([`recording`]).
//!
//! Each run draws its own current noise: its rig is seeded with
//! [`experiment_seed`](flexlab_rig::experiment_seed)`(seed, name)` (docs/method.md §1).

pub mod events;
pub mod law;
pub mod lockstep;
pub mod plan;
mod recording;
pub mod schedule;

use flexlab_model::excitation::Multisine;
use flexlab_model::{ActuatorSample, RigConfig};
use flexlab_rig::{Rig, RigError, RigOptions};

/// The noise-seed rule of docs/method.md §1, re-exported for the callers that run
/// experiments on rig nodes (`flexlab demo`).
pub use flexlab_rig::{experiment_config, experiment_seed};
use serde::{Deserialize, Serialize};

use crate::trace::Trace;
use law::ExperimentLaw;
use lockstep::{run_local, LocalRun};
use plan::ExperimentOptions;

/// Position reference of the actuator-side PD loops.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Reference {
    /// Hold the origin.
    Hold,
    /// A sine sweep `A·sin(2π·f·t)`.
    Sine { amplitude: f64, frequency: f64 },
    /// A step to `target` at `at` seconds.
    Step { target: f64, at: f64 },
    /// A minimum-jerk move of `distance` over `duration` starting at `at` (no energy near
    /// the chain modes when the duration is long).
    MinJerk {
        distance: f64,
        duration: f64,
        at: f64,
    },
}

impl Reference {
    /// The reference at time `t`.
    pub fn value(&self, t: f64) -> f64 {
        match *self {
            Self::Hold => 0.0,
            Self::Sine {
                amplitude,
                frequency,
            } => amplitude * (2.0 * std::f64::consts::PI * frequency * t).sin(),
            Self::Step { target, at } => {
                if t >= at {
                    target
                } else {
                    0.0
                }
            }
            Self::MinJerk {
                distance,
                duration,
                at,
            } => {
                let s = ((t - at) / duration).clamp(0.0, 1.0);
                distance * s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
            }
        }
    }
}

/// PD on the actuator encoder plus an optional multi-sine on the current: the loop that
/// keeps the rig near its reference during identification and validation runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PdExcitation {
    /// Proportional gain (A/m).
    pub kp: f64,
    /// Derivative gain on the drive velocity (A·s/m).
    pub kd: f64,
    /// Position reference.
    pub reference: Reference,
    /// Added current excitation.
    pub multisine: Option<Multisine>,
    /// Sampling period (s).
    pub ts: f64,
}

impl PdExcitation {
    /// Command (A) for the interval after sample `s`.
    pub fn command(&mut self, s: &ActuatorSample) -> f64 {
        let t = s.index as f64 * self.ts;
        let r = self.reference.value(t);
        let u = self.kp * (r - s.position) - self.kd * s.velocity;
        u + self.multisine.as_ref().map_or(0.0, |m| m.value(t))
    }
}

/// The experiments of the method, with the parameters used on the simulated rigs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Experiment {
    /// Chain detached, rich excitation, optional calibration mass (§4).
    Actuator { calibration_mass: f64 },
    /// The paper's slow manoeuvre for its chain estimate (§6).
    RigidMove,
    /// Closed loop plus a multi-sine covering the modes (§6, §7).
    Excite,
    /// Out-of-sample observer validation (§9): closed loop like [`Experiment::Excite`], a
    /// multi-sine on another frequency grid with seeded random phases
    /// ([`VALIDATION_MULTISINE_SEED`]) and another amplitude, and — by its name — its own
    /// current noise. Never used for identification.
    Validate,
}

/// Seed of the validation multi-sine's random phases.
pub const VALIDATION_MULTISINE_SEED: u64 = 7;

/// A multi-sine of `count` frequencies from `f_lo` to `f_hi` with phases drawn uniformly
/// from `[0, 2π)` by SplitMix64 from `seed`, scaled to the peak `peak` over the first
/// `horizon` seconds (sampled at 1 kHz, as [`Multisine::new`]).
pub fn random_phase_multisine(
    f_lo: f64,
    f_hi: f64,
    count: usize,
    peak: f64,
    horizon: f64,
    seed: u64,
) -> Multisine {
    let mut ms = Multisine::new(f_lo, f_hi, count, 1.0, horizon);
    let mut state = seed;
    for p in ms.phases.iter_mut() {
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        *p = 2.0 * std::f64::consts::PI * ((z >> 11) as f64 / (1u64 << 53) as f64);
    }
    ms.component_amplitude = 1.0;
    let samples = (horizon * 1000.0).ceil().max(1.0) as usize;
    let max = (0..samples)
        .map(|k| ms.value(k as f64 * 1e-3).abs())
        .fold(0.0, f64::max);
    ms.component_amplitude = if max > 0.0 { peak / max } else { 0.0 };
    ms
}

impl Experiment {
    /// Short name used for files and tables.
    pub fn name(&self) -> String {
        match self {
            Self::Actuator { calibration_mass } if *calibration_mass > 0.0 => {
                format!("actuator-cal{calibration_mass}")
            }
            Self::Actuator { .. } => "actuator".into(),
            Self::RigidMove => "rigid-move".into(),
            Self::Excite => "excite".into(),
            Self::Validate => "validate".into(),
        }
    }

    /// Rig set-up of the experiment.
    pub fn options(&self) -> RigOptions {
        match self {
            Self::Actuator { calibration_mass } => RigOptions::unloaded(*calibration_mass),
            _ => RigOptions::default(),
        }
    }

    /// Duration (s).
    pub fn duration(&self) -> f64 {
        match self {
            Self::Actuator { .. } => 8.0,
            Self::RigidMove => 6.0,
            Self::Excite => 12.0,
            Self::Validate => 8.0,
        }
    }

    /// The driver of the experiment on a rig with this configuration. The current
    /// amplitudes and PD gains scale with the nominal moving mass over `kf_n` (relative to
    /// `lab`), so every rig sees the same motion: the mover and its calibration mass in the
    /// actuator runs (the chain is detached), mover and chain in the others.
    pub fn driver(&self, cfg: &RigConfig) -> PdExcitation {
        let lab = RigConfig::lab();
        let moving = |c: &RigConfig| match self {
            Self::Actuator { calibration_mass } => {
                (c.mass_nominal + calibration_mass) / c.kf_nominal
            }
            _ => (c.mass_nominal + c.chain.total_mass()) / c.kf_nominal,
        };
        let scale = moving(cfg) / moving(&lab);
        let ts = cfg.ts;
        match self {
            Self::Actuator { .. } => PdExcitation {
                kp: 30.0 * scale,
                kd: 1.5 * scale,
                reference: Reference::Sine {
                    amplitude: 0.02,
                    frequency: 0.25,
                },
                multisine: Some(Multisine::new(2.0, 20.0, 19, 1.0 * scale, 1.0)),
                ts,
            },
            Self::RigidMove => PdExcitation {
                kp: 40.0 * scale,
                kd: 2.0 * scale,
                reference: Reference::MinJerk {
                    distance: 0.02,
                    duration: 4.0,
                    at: 0.5,
                },
                multisine: None,
                ts,
            },
            Self::Excite => PdExcitation {
                kp: 40.0 * scale,
                kd: 2.0 * scale,
                reference: Reference::Step {
                    target: cfg.target,
                    at: 0.2,
                },
                multisine: Some(Multisine::new(1.0, 14.0, 27, 0.35 * scale, 2.0)),
                ts,
            },
            Self::Validate => PdExcitation {
                kp: 40.0 * scale,
                kd: 2.0 * scale,
                reference: Reference::Step {
                    target: cfg.target,
                    at: 0.2,
                },
                multisine: Some(random_phase_multisine(
                    1.3,
                    15.7,
                    23,
                    0.45 * scale,
                    8.0,
                    VALIDATION_MULTISINE_SEED,
                )),
                ts,
            },
        }
    }
}

/// Run `law` on a fresh rig for `seconds` through the lockstep loop and record
/// everything. The rig is [`experiment_config`]`(cfg, name)`: its noise is the
/// experiment's own.
pub fn run(
    cfg: &RigConfig,
    opts: RigOptions,
    name: &str,
    seconds: f64,
    law: impl Into<ExperimentLaw>,
) -> Result<Trace, RigError> {
    let mut rig = Rig::new(&experiment_config(cfg, name), opts)?;
    let samples = (seconds / cfg.ts).round() as u64;
    let run = ExperimentOptions {
        rig_id: String::new(),
        name: name.to_string(),
        samples,
        ts: cfg.ts,
        current_limit: cfg.current_limit,
        wait_rig: std::time::Duration::ZERO,
        silence: std::time::Duration::ZERO,
    };
    let mut rec = recording::TraceRecorder::new(cfg, opts, name, samples as usize);
    match run_local(&mut rig, &run, law.into(), &mut rec, &LocalRun::default()) {
        Ok(_) => Ok(rec.into_trace()),
        Err(e) => unreachable!("recording a trace cannot fail: {e}"),
    }
}

/// Run one of the standard experiments.
pub fn run_experiment(cfg: &RigConfig, exp: &Experiment) -> Result<Trace, RigError> {
    run(
        cfg,
        exp.options(),
        &exp.name(),
        exp.duration(),
        exp.driver(cfg),
    )
}
