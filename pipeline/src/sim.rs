//! `flexlab sim`: the whole method on the simulated rig, in-process, judged against the
//! rig's truth (docs/method.md §4–§9).
//!
//! 1. Actuator identification from two unloaded runs (without and with a calibration
//!    mass), and the one-run ratio estimate.
//! 2. Chain identification: the paper's rigid-manoeuvre estimate and the output-error fit.
//! 3. Observer validation: every variant, designed from the *identified* parameters, on
//!    the separate `validate` run (its own multi-sine and noise: out of sample, §9),
//!    against the auxiliary encoders.
//! 4. Sensorless LQR (estimated chain states only) against the PID baseline.

use flexlab_estimators::actuator_id::{
    identify_ratios, identify_two_runs, ActuatorIdConfig, ActuatorIdError, ActuatorRun,
};
use flexlab_estimators::drive_current::DeliveredCurrent;
use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_estimators::ActuatorParams;
use flexlab_model::{ChainModel, ChainParams, RigConfig};
use flexlab_rig::{RigError, RigOptions};
use serde::{Deserialize, Serialize};

use crate::chain::{identify_chain, ChainError, ChainReport};
use crate::design::{untuned_pid, Design, DesignError, LawKind};
use crate::experiment::{run as run_driver, run_experiment, Experiment};
use crate::identify::current_notes;
use crate::metrics::{
    control_metrics, estimation_errors, force_error, ControlMetrics, EstimationErrors, Identified,
    ReactionForceErrors,
};
use crate::params::PipelineParams;
use crate::targets::{Check, CONVERGENCE_TIME, TARGETS};
use crate::trace::Trace;
use crate::tuning::{tune_observers, TuningError, TuningReport, TuningRun};

/// Errors of the simulated session.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("rig: {0}")]
    Rig(#[from] RigError),
    #[error("actuator identification: {0}")]
    ActuatorId(#[from] ActuatorIdError),
    #[error("chain identification: {0}")]
    Chain(#[from] ChainError),
    #[error("design: {0}")]
    Design(#[from] DesignError),
    #[error("observer validation on `{0}`, a session identification used: not out of sample")]
    InSample(String),
    #[error("{0}")]
    Tuning(#[from] TuningError),
    #[error("{0}")]
    Params(#[from] crate::params::ParamsError),
}

/// Design choices a study sets instead of the pipeline's rules (`flexlab sim
/// --disturbance-bandwidth`, `--disturbance-gate`; docs/robustness.md). The default
/// overrides nothing.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DesignOverrides {
    /// The disturbance compensation's corner `g_d` (docs/method.md §8): `Some(None)` off,
    /// `Some(Some(g))` at `g` rad/s.
    pub disturbance_bandwidth: Option<Option<f64>>,
    /// Its standstill gate (m/s): learn only below it.
    pub disturbance_gate: Option<f64>,
}

impl DesignOverrides {
    /// `params` with the overrides, validated like a parameter file (named `origin`).
    pub fn apply(&self, params: &mut PipelineParams, origin: &str) -> Result<(), SimError> {
        if *self == Self::default() {
            return Ok(());
        }
        if let Some(g) = self.disturbance_bandwidth {
            params.disturbance_bandwidth = g;
        }
        if let Some(v) = self.disturbance_gate {
            params.disturbance_gate = Some(v);
        }
        Ok(params.validate(origin)?)
    }
}

/// Actuator identification results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActuatorReport {
    /// The sessions the actuator was identified on (judged on the rig's truth).
    pub identified_on: Vec<String>,
    /// One run: `kf/m` only (and the statement why).
    pub one_run_kf_over_mass: Identified,
    /// What one run can say.
    pub one_run_note: String,
    /// Parameters whose truth is 0: their error is absolute (see [`Identified::absolute`]).
    #[serde(default)]
    pub notes: Vec<String>,
    /// Calibration mass of the second run (kg).
    pub calibration_mass: f64,
    /// Two runs: every parameter.
    pub two_runs: Vec<Identified>,
    /// Condition number of the two-run regression.
    pub condition_number: f64,
    /// The identified actuator used downstream.
    pub params: ActuatorParams,
    /// Where each run's regressor current came from (docs/method.md §4, "The current
    /// regressor"), in the order of `identified_on`.
    #[serde(default)]
    pub current: Vec<DeliveredCurrent>,
}

/// One observer variant on the validation run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObserverReport {
    /// Variant name.
    pub variant: ObserverVariant,
    /// The sessions the observer's model was identified on.
    pub identified_on: Vec<String>,
    /// The session the errors were measured on (never one of `identified_on`).
    pub judged_on: String,
    /// Errors per chain mass.
    pub errors: EstimationErrors,
    /// Spectral radius of the error dynamics.
    pub spectral_radius: f64,
    /// Slowest error time constant (s).
    pub slowest_time_constant: f64,
    /// The state observer's reaction force and the reaction-force observer's `f̂` against
    /// the rig's true reaction force, after the convergence time (docs/method.md §9); `None`
    /// for a run without the rig's truth.
    #[serde(default)]
    pub reaction_force: Option<ReactionForceErrors>,
}

/// LQR against PID.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlReport {
    /// Observer variant the sensorless LQR ran with.
    pub observer: ObserverVariant,
    /// The sessions the controllers' model was identified on.
    pub identified_on: Vec<String>,
    /// The sessions of `lqr`, `lqr_finite`, `pid`, `pid_untuned`, `pid_zv` and `pid_zvd`,
    /// in that order (the ones run).
    pub judged_on: Vec<String>,
    /// Sensorless infinite-horizon LQR.
    pub lqr: ControlMetrics,
    /// Sensorless finite-horizon LQR (gain schedule with terminal weight).
    pub lqr_finite: ControlMetrics,
    /// PID baseline, tuned on the identified model ([`crate::baseline`]).
    pub pid: ControlMetrics,
    /// The tuned PID's gains.
    #[serde(default = "flexlab_controller::PidGains::lab")]
    pub pid_gains: flexlab_controller::PidGains,
    /// The PID with the hand-set gains it had before tuning ([`crate::design::untuned_pid`]).
    #[serde(default)]
    pub pid_untuned: Option<ControlMetrics>,
    /// The untuned PID's gains.
    #[serde(default)]
    pub pid_untuned_gains: Option<flexlab_controller::PidGains>,
    /// The tuned PID behind its ZV set-point shaper ([`crate::baseline`]).
    #[serde(default)]
    pub pid_zv: Option<ControlMetrics>,
    /// The tuned PID behind its ZVD set-point shaper.
    #[serde(default)]
    pub pid_zvd: Option<ControlMetrics>,
    /// Tuned-PID vibration RMS / LQR vibration RMS over the last second, each about its mean.
    pub vibration_ratio: f64,
    /// The same against the untuned PID.
    #[serde(default)]
    pub vibration_ratio_untuned: Option<f64>,
    /// The baseline with the least residual vibration (`pid`, `pid-untuned`, `pid-zv` or
    /// `pid-zvd`) and its vibration RMS over the LQR's: the LQR's advantage, whatever its
    /// size (context, no target).
    #[serde(default)]
    pub best_baseline: Option<(String, f64)>,
    /// The tuned PID and its shaped variants on the rig's noise-free twin ([`quiet_twin`]):
    /// the shapers' claim judged above the sensors' floor (docs/method.md §9). `None` where
    /// no shaper was designed.
    #[serde(default)]
    pub quiet: Option<QuietTwin>,
}

/// The tuned baselines re-run, with the same design, on the rig's noise-free twin
/// ([`quiet_twin`]): what is left is the response to the set-point through the rig's true
/// physics — the vibration a set-point shaper is designed to remove — with no sensor floor
/// under it (docs/method.md §9).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QuietTwin {
    /// The encoder resolution the twin measures with (m).
    pub encoder_resolution: f64,
    /// The tuned PID.
    pub pid: ControlMetrics,
    /// The PID behind its ZV shaper.
    pub pid_zv: Option<ControlMetrics>,
    /// The PID behind its ZVD shaper.
    pub pid_zvd: Option<ControlMetrics>,
}

impl QuietTwin {
    /// Each shaped PID's vibration over the PID's, both on the twin.
    pub fn ratios(&self) -> Vec<(&'static str, f64)> {
        [("pid-zv", &self.pid_zv), ("pid-zvd", &self.pid_zvd)]
            .into_iter()
            .filter_map(|(name, m)| m.as_ref().map(|m| (name, m.vibration_over(&self.pid))))
            .collect()
    }
}

/// Encoder resolution of the noise-free twin (m): far below any vibration a loop leaves.
pub const QUIET_ENCODER_RESOLUTION: f64 = 1e-12;

/// The rig's noise-free twin: the same physics (chain, friction, cogging, the `[physics]`
/// table), sensors without a floor — no current noise, encoder resolution
/// [`QUIET_ENCODER_RESOLUTION`]. Only a simulator has one.
pub fn quiet_twin(cfg: &RigConfig) -> RigConfig {
    let mut c = cfg.clone();
    c.encoder_resolution = QUIET_ENCODER_RESOLUTION;
    if let Some(sim) = c.simulator.as_mut() {
        sim.current_noise_rms = 0.0;
    }
    c
}

impl ControlReport {
    /// Every baseline run, named as its session is: `pid`, `pid-untuned`, `pid-zv`,
    /// `pid-zvd`.
    pub fn baselines(&self) -> Vec<(&'static str, &ControlMetrics)> {
        let mut out = vec![("pid", &self.pid)];
        for (name, m) in [
            ("pid-untuned", &self.pid_untuned),
            ("pid-zv", &self.pid_zv),
            ("pid-zvd", &self.pid_zvd),
        ] {
            if let Some(m) = m {
                out.push((name, m));
            }
        }
        out
    }
}

/// The actuator's targets (docs/method.md §9): mass and kf against the rig's truth. Mass
/// and kf of a rig are never 0 (the configuration refuses it); a zero truth would give an
/// absolute error, judged as a miss.
pub fn actuator_checks(actuator: &ActuatorReport) -> Vec<Check> {
    let t = &TARGETS;
    actuator
        .two_runs
        .iter()
        .take(2)
        .map(|v| {
            let e = v.relative_error_pct().map_or(f64::INFINITY, f64::abs);
            Check::new(
                format!("actuator {} error %", v.name),
                if v.absolute { v.error.abs() } else { e },
                t.actuator_error_pct.text(),
                t.actuator_error_pct.met(e),
            )
        })
        .collect()
}

/// The sensorless LQR's targets (docs/method.md §9) on its control figures `c`: settling,
/// overshoot, residual, saturation.
pub fn lqr_checks(c: &ControlMetrics) -> Vec<Check> {
    let t = &TARGETS;
    vec![
        t.lqr_settling_time.judge(
            "LQR settling time (2 %) s",
            c.settling_time.unwrap_or(f64::INFINITY),
        ),
        t.lqr_overshoot_pct
            .judge("LQR overshoot %", c.overshoot_pct),
        t.lqr_residual_rms
            .judge("LQR residual RMS, last second, µm", c.residual_rms),
        t.lqr_saturated_samples
            .judge("LQR saturated samples", c.saturated_samples as f64),
    ]
}

/// The tuned baselines' targets (docs/method.md §9): the PID and each shaped PID settle
/// before the last second, and each shaped PID leaves less residual vibration than the PID.
/// The untuned PID is the naive baseline, judged against nothing.
pub fn baseline_checks(c: &ControlReport) -> Vec<Check> {
    let t = &TARGETS;
    let mut checks = Vec::new();
    for (name, m) in c.baselines() {
        if name == "pid-untuned" {
            continue;
        }
        checks.push(t.baseline_settling_time.judge(
            format!("{name} settling time (2 %) s"),
            m.settling_time.unwrap_or(f64::INFINITY),
        ));
    }
    for (name, m) in c.baselines() {
        if name.starts_with("pid-z") {
            checks.push(t.shaper_vibration_ratio.judge(
                format!("{name} / pid residual vibration"),
                m.vibration_over(&c.pid),
            ));
        }
    }
    checks
}

/// The baseline of `baselines` with the least residual vibration and its vibration over
/// `lqr`'s (docs/method.md §9: the LQR's advantage is stated against the best baseline).
pub fn best_baseline(
    baselines: &[(&str, &ControlMetrics)],
    lqr: &ControlMetrics,
) -> Option<(String, f64)> {
    baselines
        .iter()
        .min_by(|a, b| a.1.vibration_rms.total_cmp(&b.1.vibration_rms))
        .map(|(name, m)| (name.to_string(), m.vibration_over(lqr)))
}

/// Everything `flexlab sim` prints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimReport {
    /// Rig name.
    pub rig: String,
    /// Chain masses.
    pub n: usize,
    /// Actuator identification.
    pub actuator: ActuatorReport,
    /// Chain identification.
    pub chain: ChainReport,
    /// Every session identification used (actuator, chain).
    pub identified_on: Vec<String>,
    /// The observer validation session (not one of `identified_on`).
    pub validated_on: String,
    /// Observer noise tuned on an identification run (docs/method.md §7.1), every variant,
    /// and the variant used online (chosen there, not on the validation run).
    pub tuning: TuningReport,
    /// Observer validation, all variants, each with its tuned noise.
    pub observers: Vec<ObserverReport>,
    /// Observer validation, all variants, with the default noise
    /// (`ObserverNoise::for_rig`), for comparison.
    #[serde(default)]
    pub observers_default_noise: Vec<ObserverReport>,
    /// The variant used online: [`TuningReport::used`] (the smallest encoder-innovation
    /// NLL on the tuning run), not the best on validation.
    pub best_observer: ObserverVariant,
    /// LQR vs PID.
    pub control: ControlReport,
    /// Every judged figure against its target.
    pub checks: Vec<Check>,
}

/// Calibration mass of the second actuator run (kg): [`CALIBRATION_MASS`] on every rig, the
/// one value `flexlab sim`, `flexlab demo` and the reference datasets use (docs/method.md
/// §4). It used to be `round(0.45·m_nominal)` here (0.027 kg on `sim`) while the demo and
/// the datasets clamped 0.1 kg.
pub fn calibration_mass(_cfg: &RigConfig) -> f64 {
    CALIBRATION_MASS
}

/// The calibration mass of the second actuator run (kg).
pub const CALIBRATION_MASS: f64 = 0.1;

/// Duration of the regulation runs (s): long enough for the slowest law judged (the PID
/// baseline settles in about 2.3 s on `lab`) to have settled before the last second, over
/// which the residual vibration is measured (docs/method.md §9).
pub const REGULATION_TIME: f64 = 5.0;

fn actuator_run<'a>(t: &'a Trace) -> ActuatorRun<'a> {
    ActuatorRun {
        name: &t.name,
        current: &t.current,
        command: Some(&t.command),
        position: &t.position,
        velocity: &t.velocity,
        calibration_mass: t.calibration_mass,
    }
}

/// The identification runs, in order: actuator, actuator with the calibration mass,
/// rigid move, excitation.
pub fn identification_runs(cfg: &RigConfig) -> Result<[Trace; 4], SimError> {
    let cal = calibration_mass(cfg);
    Ok([
        run_experiment(
            cfg,
            &Experiment::Actuator {
                calibration_mass: 0.0,
            },
        )?,
        run_experiment(
            cfg,
            &Experiment::Actuator {
                calibration_mass: cal,
            },
        )?,
        run_experiment(cfg, &Experiment::RigidMove)?,
        run_experiment(cfg, &Experiment::Excite)?,
    ])
}

/// The observer validation run ([`Experiment::Validate`]): not an identification run.
pub fn validation_run(cfg: &RigConfig) -> Result<Trace, SimError> {
    Ok(run_experiment(cfg, &Experiment::Validate)?)
}

/// Step 1: actuator identification (runs its two experiments).
pub fn identify_actuator(cfg: &RigConfig) -> Result<ActuatorReport, SimError> {
    let cal = calibration_mass(cfg);
    let a = run_experiment(
        cfg,
        &Experiment::Actuator {
            calibration_mass: 0.0,
        },
    )?;
    let b = run_experiment(
        cfg,
        &Experiment::Actuator {
            calibration_mass: cal,
        },
    )?;
    identify_actuator_runs(cfg, &a, &b)
}

/// Step 1 on recorded runs: `a` unloaded, `b` with its calibration mass.
pub fn identify_actuator_runs(
    cfg: &RigConfig,
    a: &Trace,
    b: &Trace,
) -> Result<ActuatorReport, SimError> {
    let cal = b.calibration_mass;
    let id_cfg = ActuatorIdConfig::for_rig(cfg);
    let ratios = identify_ratios(&actuator_run(a), &id_cfg)?;
    let id = identify_two_runs(&actuator_run(a), &actuator_run(b), &id_cfg)?;
    let t = &cfg
        .simulator("the in-process simulation")
        .map_err(|e| SimError::Rig(e.into()))?
        .truth;
    let p = id.params;
    let s = id.sigma;
    let two_runs = vec![
        Identified::new("mass", p.mass, s[0], cfg.true_mass()),
        Identified::new("kf", p.kf, s[1], cfg.true_kf()),
        Identified::new("coulomb", p.coulomb, s[2], t.coulomb),
        Identified::new("viscous", p.viscous, s[3], t.viscous),
        Identified::new(
            "cogging_amplitude",
            p.cogging_sin.hypot(p.cogging_cos),
            s[4].hypot(s[5]),
            t.ripple_amplitude,
        ),
    ];
    Ok(ActuatorReport {
        identified_on: vec![a.name.clone(), b.name.clone()],
        one_run_kf_over_mass: Identified::new(
            "kf/m (one run)",
            ratios.kf_over_mass,
            ratios.kf_over_mass_sigma,
            cfg.true_kf() / cfg.true_mass(),
        ),
        one_run_note: ratios.note,
        notes: two_runs
            .iter()
            .filter_map(Identified::absolute_note)
            .chain(current_notes(&[&a.name, &b.name], &id.current))
            .collect(),
        calibration_mass: cal,
        two_runs,
        condition_number: id.condition_number,
        params: p,
        current: id.current,
    })
}

/// Step 3: every observer variant on a recorded closed-loop run (`excite`: the validation
/// run), replayed offline; `identified_on` names the runs `params` came from. A validation
/// run that is one of them is refused ([`SimError::InSample`]).
pub fn validate_observers(
    cfg: &RigConfig,
    params: &PipelineParams,
    excite: &Trace,
    identified_on: &[String],
) -> Result<Vec<ObserverReport>, SimError> {
    validate_observers_tuned(cfg, params, None, excite, identified_on)
}

/// [`validate_observers`] with each variant's noise from `tuning` (where it has one).
pub fn validate_observers_tuned(
    cfg: &RigConfig,
    params: &PipelineParams,
    tuning: Option<&TuningReport>,
    excite: &Trace,
    identified_on: &[String],
) -> Result<Vec<ObserverReport>, SimError> {
    if identified_on.contains(&excite.name) {
        return Err(SimError::InSample(excite.name.clone()));
    }
    let mut out = Vec::new();
    for variant in [
        ObserverVariant::Arso,
        ObserverVariant::Encoder,
        ObserverVariant::ArsoExact,
    ] {
        let mut p = params.clone();
        p.observer = variant;
        if let Some(t) = tuning.and_then(|t| t.get(variant)) {
            p.noise = t.noise;
        }
        let design = Design::new(p)?;
        let mut pipe = design.pipeline(LawKind::Off, 0.0)?;
        let mut est = Vec::with_capacity(excite.truth.len());
        let mut rfob = Vec::with_capacity(excite.len());
        for k in 0..excite.len() {
            rfob.push(pipe.step(&excite.actuator(k)).reaction_force);
            est.extend_from_slice(pipe.estimate());
        }
        let reaction_force = reaction_force_errors(params, excite, &est, &rfob, cfg.ts);
        let errors = estimation_errors(
            &excite.truth,
            &est,
            excite.n,
            cfg.ts,
            cfg.target.abs(),
            CONVERGENCE_TIME,
        );
        let rep = design.observer.report();
        out.push(ObserverReport {
            variant,
            identified_on: identified_on.to_vec(),
            judged_on: excite.name.clone(),
            errors,
            spectral_radius: rep.spectral_radius,
            slowest_time_constant: rep.slowest_time_constant,
            reaction_force,
        });
    }
    Ok(out)
}

/// The reaction force the state estimate `est` implies, `k̂0·(x̂0 − x̂1) + b̂0·(v̂0 − v̂1)`
/// with the identified first link of `params`, and the reaction-force observer's `rfob`,
/// each against the rig's true reaction force of `run` after [`CONVERGENCE_TIME`]
/// (docs/method.md §9). `None` without a chain or the rig's truth.
fn reaction_force_errors(
    params: &PipelineParams,
    run: &Trace,
    est: &[f64],
    rfob: &[f64],
    ts: f64,
) -> Option<ReactionForceErrors> {
    let (k0, b0) = (
        *params.chain.stiffness.first()?,
        *params.chain.damping.first()?,
    );
    if run.n == 0 || run.true_reaction.len() != run.len() {
        return None;
    }
    let w = run.n + 1;
    let so: Vec<f64> = est
        .chunks_exact(2 * w)
        .map(|s| k0 * (s[0] - s[1]) + b0 * (s[w] - s[w + 1]))
        .collect();
    let first = (CONVERGENCE_TIME / ts).ceil() as usize;
    Some(ReactionForceErrors {
        convergence_time: CONVERGENCE_TIME,
        identified_link: (k0, b0),
        state_observer: force_error(&run.true_reaction, &so, first),
        rfob: force_error(&run.true_reaction, rfob, first),
    })
}

/// One closed-loop regulation run and its metrics on true states.
pub fn regulate(
    cfg: &RigConfig,
    design: &Design,
    law: LawKind,
    name: &str,
) -> Result<(Trace, ControlMetrics), SimError> {
    let pipe = design.pipeline(law, cfg.target)?;
    let tr = run_driver(cfg, RigOptions::default(), name, REGULATION_TIME, pipe)?;
    let n = cfg.n();
    let tip = tr.true_position(n);
    let model = ChainModel::true_model(cfg);
    let dim = tr.dim();
    let last = &tr.truth[tr.truth.len() - dim..];
    // Energy relative to the target rest state (all positions at r, at rest).
    let mut rel = nalgebra::DVector::from_column_slice(last);
    for j in 0..=n {
        rel[j] -= cfg.target;
    }
    let energy = model.energy(&rel);
    let m = control_metrics(
        &tip,
        &tr.command,
        tr.saturated_samples(),
        cfg.target,
        0,
        cfg.ts,
        energy,
    );
    Ok((tr, m))
}

/// Run the whole method on the simulated rig.
pub fn run_sim(cfg: &RigConfig) -> Result<SimReport, SimError> {
    run_sim_with(cfg, &DesignOverrides::default())
}

/// [`run_sim`] with design choices overridden (a study of variants).
pub fn run_sim_with(cfg: &RigConfig, overrides: &DesignOverrides) -> Result<SimReport, SimError> {
    cfg.simulator("the in-process simulation (`flexlab sim`)")
        .map_err(|e| SimError::Rig(e.into()))?;
    let [a, b, rigid, excite] = identification_runs(cfg)?;
    let identified_on: Vec<String> = [&a, &b, &rigid, &excite]
        .iter()
        .map(|t| t.name.clone())
        .collect();
    let actuator = identify_actuator_runs(cfg, &a, &b)?;
    let chain = identify_chain(cfg, &actuator.params, &rigid, &excite)?;
    let validate = validation_run(cfg)?;
    let identified_chain = ChainParams {
        masses: cfg.chain.masses.clone(),
        stiffness: chain.fit.iter().map(|l| l.stiffness.value).collect(),
        damping: chain.fit.iter().map(|l| l.damping.value).collect(),
    };
    let mut params = PipelineParams::with_models(cfg, actuator.params, identified_chain);
    overrides.apply(
        &mut params,
        "from --disturbance-bandwidth/--disturbance-gate",
    )?;
    // Noise tuned on the identification run `excite` (docs/method.md §7.1); the variant
    // used online is chosen there, never on the validation run.
    let tuning = tune_observers(&params, &tuning_run(&excite))?;
    let observers =
        validate_observers_tuned(cfg, &params, Some(&tuning), &validate, &identified_on)?;
    let observers_default_noise = validate_observers(cfg, &params, &validate, &identified_on)?;
    let best = tuning.used;
    let design = Design::new(tuning.apply(&params))?;
    let (_, lqr) = regulate(cfg, &design, LawKind::Lqr, "regulate")?;
    let (_, lqr_finite) = regulate(cfg, &design, LawKind::LqrFinite, "regulate-finite")?;
    let (_, pid) = regulate(cfg, &design, LawKind::Pid, "pid")?;
    // The hand-set gains the baseline had before it was tuned on the model, as a second
    // baseline (docs/method.md §8).
    // The PID's gains touch neither the LQR nor the observer: the same design, other gains.
    let mut untuned = design.clone();
    untuned.params.pid = untuned_pid(cfg);
    untuned.params.pid_feedforward = false;
    let (_, pid_untuned) = regulate(cfg, &untuned, LawKind::Pid, "pid-untuned")?;
    let mut judged_on: Vec<String> = ["regulate", "regulate-finite", "pid", "pid-untuned"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let mut shaped = |kind: LawKind, name: &str, has: bool| -> Result<_, SimError> {
        if !has {
            return Ok(None);
        }
        judged_on.push(name.to_string());
        Ok(Some(regulate(cfg, &design, kind, name)?.1))
    };
    let pid_zv = shaped(LawKind::PidZv, "pid-zv", design.params.pid_zv.is_some())?;
    let pid_zvd = shaped(LawKind::PidZvd, "pid-zvd", design.params.pid_zvd.is_some())?;
    let quiet = if pid_zv.is_some() || pid_zvd.is_some() {
        let twin = quiet_twin(cfg);
        let on_twin = |kind: LawKind, name: &str, has: bool| -> Result<_, SimError> {
            has.then(|| Ok(regulate(&twin, &design, kind, name)?.1))
                .transpose()
        };
        Some(QuietTwin {
            encoder_resolution: twin.encoder_resolution,
            pid: regulate(&twin, &design, LawKind::Pid, "pid-quiet")?.1,
            pid_zv: on_twin(LawKind::PidZv, "pid-zv-quiet", pid_zv.is_some())?,
            pid_zvd: on_twin(LawKind::PidZvd, "pid-zvd-quiet", pid_zvd.is_some())?,
        })
    } else {
        None
    };
    // Vibration against vibration: each about its own mean (the offsets are reported
    // apart, docs/method.md §9).
    let ratio = pid.vibration_over(&lqr);
    let ratio_untuned = pid_untuned.vibration_over(&lqr);
    let mut control = ControlReport {
        observer: best,
        identified_on: identified_on.clone(),
        judged_on,
        lqr,
        lqr_finite,
        pid,
        pid_gains: design.params.pid,
        pid_untuned: Some(pid_untuned),
        pid_untuned_gains: Some(untuned_pid(cfg)),
        pid_zv,
        pid_zvd,
        vibration_ratio: ratio,
        vibration_ratio_untuned: Some(ratio_untuned),
        best_baseline: None,
        quiet,
    };
    control.best_baseline = best_baseline(&control.baselines(), &control.lqr);

    let t = &TARGETS;
    let mut checks = actuator_checks(&actuator);
    checks.extend(chain.checks.iter().cloned());
    if let Some(o) = observers.iter().find(|o| o.variant == best) {
        checks.push(t.observer_max_error_pct.judge(
            format!(
                "observer ({best}) worst max |x_j − x̂_j| % of step, on {}",
                o.judged_on
            ),
            o.errors.worst_max_pct(),
        ));
        checks.push(t.observer_rms_error_pct.judge(
            format!(
                "observer ({best}) worst RMS |x_j − x̂_j| % of step, on {}",
                o.judged_on
            ),
            o.errors.worst_rms_pct(),
        ));
        if let Some(f) = &o.reaction_force {
            checks.push(t.observer_reaction_force_error_pct.judge(
                format!(
                    "observer ({best}) reaction force k̂0·(x̂0 − x̂1) + b̂0·(v̂0 − v̂1), RMS error \
                     % of the true force's RMS, on {}",
                    o.judged_on
                ),
                f.state_observer.rms_error_pct,
            ));
        }
    }
    checks.extend(lqr_checks(&control.lqr));
    checks.extend(baseline_checks(&control));
    Ok(SimReport {
        rig: cfg.name.clone(),
        n: cfg.n(),
        actuator,
        chain,
        validated_on: validate.name.clone(),
        identified_on,
        tuning,
        observers,
        observers_default_noise,
        best_observer: best,
        control,
        checks,
    })
}

/// The measured signals of a trace as a tuning run.
pub fn tuning_run(t: &Trace) -> TuningRun<'_> {
    TuningRun {
        name: &t.name,
        ts: t.ts,
        current: &t.current,
        position: &t.position,
        velocity: &t.velocity,
    }
}

/// Alias used by the CLI.
pub fn run(cfg: &RigConfig) -> Result<SimReport, SimError> {
    run_sim(cfg)
}
