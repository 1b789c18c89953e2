//! The experiment plan (docs/method.md §4, §6, §8, §9): which experiment, the rig set-up it
//! needs, its law, its schedule, the parameters logged as `flexlab.experiment` metadata
//! and the run options. The CLI, the demo, the datasets and the tests build experiments
//! through it, so the zenoh and the in-process runs log the same.

use std::time::Duration;

use super::law::ExperimentLaw;
use super::schedule::TargetSchedule;
use super::Experiment;
use crate::DesignError;

/// Why a closed-loop plan could not be built.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("designing the pipeline: {0}")]
    Design(#[source] DesignError),
    #[error("building the pipeline: {0}")]
    Build(#[source] DesignError),
}

/// What an experiment run does.
#[derive(Debug, Clone)]
pub struct ExperimentOptions {
    /// The rig.
    pub rig_id: String,
    /// Experiment name (events, estimate mode).
    pub name: String,
    /// Samples to drive.
    pub samples: u64,
    /// Sampling period (s) of the rig.
    pub ts: f64,
    /// Current limit (A): a PD command beyond it is flagged saturated (the rig clips it).
    pub current_limit: f64,
    /// How long to wait for the rig's first sample.
    pub wait_rig: Duration,
    /// After the first sample: the longest silence of the rig before the run fails.
    pub silence: Duration,
}

/// What any experiment run drove and logged (the in-process lockstep loop's whole report;
/// the zenoh experiment adds what the network delivered).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunSummary {
    /// Samples driven (commands published).
    pub samples: u64,
    /// First and last sample index.
    pub first_index: Option<u64>,
    pub last_index: Option<u64>,
    /// Frames logged, and how many of them had the auxiliary encoders.
    pub frames_logged: u64,
    pub frames_with_aux: u64,
    /// Largest |command| (A).
    pub peak_command: f64,
    /// Commands at or beyond the current limit.
    pub saturated: u64,
}

/// Everything one experiment needs besides the rig: its name, the rig set-up it needs, the
/// law, the parameters logged as `flexlab.experiment` metadata, the pipeline coefficients
/// logged as `flexlab.pipeline` (pipeline laws) and the number of samples. The CLI, the
/// demo and the datasets build experiments through it, so their logs agree.
#[derive(Debug)]
pub struct ExperimentPlan {
    /// Experiment name (`actuator`, `excite`, `regulate`, …).
    pub name: String,
    /// The rig set-up it needs.
    pub setup: flexlab_rig::RigOptions,
    /// What computes the commands.
    pub law: ExperimentLaw,
    /// `flexlab.experiment` parameters (JSON).
    pub parameters: serde_json::Value,
    /// The pipeline's exact coefficients (pipeline laws).
    pub coefficients: Option<crate::PipelineCoefficients>,
    /// Samples to drive.
    pub samples: u64,
}

/// The `flexlab.experiment` parameters every closed-loop run logs (the experiments and
/// `flexlab control`): the controller, the observer variant, the set-points and where the
/// pipeline parameters came from, on a rig without calibration mass.
pub fn closed_loop_parameters(
    controller: &str,
    observer: flexlab_estimators::state_observer::ObserverVariant,
    schedule: &TargetSchedule,
    source: &str,
) -> serde_json::Value {
    serde_json::json!({
        "calibration_mass": 0.0,
        "controller": controller,
        "observer": observer.to_string(),
        "target": schedule.start(),
        "set_points": schedule.points,
        "params_source": source,
    })
}

/// A closed-loop experiment's controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClosedLoop {
    /// Sensorless LQR to one set-point (`regulate`).
    Regulate,
    /// The PID baseline on the actuator encoder (`pid`).
    Pid,
    /// Sensorless LQR through a set-point sequence (`track`).
    Track,
    /// The PID baseline behind its ZV set-point shaper (`pid-zv`, docs/method.md §8).
    PidZv,
    /// The PID baseline behind its ZVD set-point shaper (`pid-zvd`).
    PidZvd,
}

impl ClosedLoop {
    /// The experiment name.
    pub fn name(self) -> &'static str {
        match self {
            ClosedLoop::Regulate => "regulate",
            ClosedLoop::Pid => "pid",
            ClosedLoop::Track => "track",
            ClosedLoop::PidZv => "pid-zv",
            ClosedLoop::PidZvd => "pid-zvd",
        }
    }

    /// The law the pipeline ends with.
    pub fn law(self) -> crate::LawKind {
        use crate::LawKind;
        match self {
            ClosedLoop::Pid => LawKind::Pid,
            ClosedLoop::PidZv => LawKind::PidZv,
            ClosedLoop::PidZvd => LawKind::PidZvd,
            ClosedLoop::Regulate | ClosedLoop::Track => LawKind::Lqr,
        }
    }

    /// The controller name logged in the parameters.
    pub fn controller(self) -> &'static str {
        match self {
            ClosedLoop::Pid | ClosedLoop::PidZv | ClosedLoop::PidZvd => "pid",
            ClosedLoop::Regulate | ClosedLoop::Track => "lqr",
        }
    }

    /// The default set-points: the target; for `track`, the target then half of it from
    /// 1.5 s.
    pub fn default_schedule(self, target: f64) -> TargetSchedule {
        match self {
            ClosedLoop::Track => TargetSchedule {
                initial: target,
                points: vec![(0.0, target), (1.5, 0.5 * target)],
            },
            _ => TargetSchedule::constant(target),
        }
    }
}

impl ExperimentPlan {
    fn samples(seconds: f64, ts: f64) -> u64 {
        (seconds / ts).round() as u64
    }

    fn finish_parameters(&mut self, ts: f64) {
        self.parameters["duration_s"] = serde_json::json!(self.samples as f64 * ts);
        self.parameters["samples"] = serde_json::json!(self.samples);
    }

    /// An open-loop-driven identification or validation experiment (PD plus excitation)
    /// for `seconds` (default: the experiment's own duration).
    pub fn driven(exp: &Experiment, cfg: &flexlab_model::RigConfig, seconds: Option<f64>) -> Self {
        let setup = exp.options();
        let driver = exp.driver(cfg);
        let parameters = serde_json::json!({
            "calibration_mass": setup.calibration_mass,
            "chain_attached": setup.chain_attached,
            "driver": driver,
        });
        let mut plan = Self {
            name: exp.name(),
            setup,
            law: ExperimentLaw::Pd(driver),
            parameters,
            coefficients: None,
            samples: Self::samples(seconds.unwrap_or_else(|| exp.duration()), cfg.ts),
        };
        plan.finish_parameters(cfg.ts);
        plan
    }

    /// A closed-loop experiment with the pipeline designed from `params` (`source` says
    /// where they came from: `params`, `rig-configuration`, …), for `seconds` (default
    /// [`REGULATION_TIME`](crate::sim::REGULATION_TIME)).
    pub fn closed_loop(
        kind: ClosedLoop,
        params: crate::PipelineParams,
        source: &str,
        schedule: TargetSchedule,
        ts: f64,
        seconds: Option<f64>,
    ) -> Result<Self, PlanError> {
        use crate::Design;
        let observer = params.observer;
        let design = Design::new(params).map_err(PlanError::Design)?;
        let pipeline = design
            .pipeline(kind.law(), schedule.start())
            .map_err(PlanError::Build)?;
        let coefficients = pipeline.coefficients();
        let mut parameters = closed_loop_parameters(kind.controller(), observer, &schedule, source);
        parameters["chain_attached"] = serde_json::json!(true);
        let mut plan = Self {
            name: kind.name().to_string(),
            setup: flexlab_rig::RigOptions::default(),
            law: ExperimentLaw::Pipeline {
                pipeline: Box::new(pipeline),
                targets: schedule,
            },
            parameters,
            coefficients: Some(coefficients),
            samples: Self::samples(seconds.unwrap_or(crate::sim::REGULATION_TIME), ts),
        };
        plan.finish_parameters(ts);
        Ok(plan)
    }

    /// The run options on rig `rig_id` of configuration `cfg`.
    pub fn options(
        &self,
        rig_id: &str,
        cfg: &flexlab_model::RigConfig,
        wait_rig: Duration,
    ) -> ExperimentOptions {
        ExperimentOptions {
            rig_id: rig_id.to_string(),
            name: self.name.clone(),
            samples: self.samples,
            ts: cfg.ts,
            current_limit: cfg.current_limit,
            wait_rig,
            silence: Duration::from_secs(2),
        }
    }
}
