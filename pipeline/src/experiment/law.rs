//! What computes the command of each sample from what the actuator measured: the PD loop
//! with excitation of the identification and validation runs (docs/method.md §4, §6, §9)
//! or a designed pipeline with its set-points (docs/method.md §8). Sans-io: the zenoh
//! experiment and the in-process lockstep loop step the same law.

use flexlab_model::ActuatorSample;

use super::schedule::TargetSchedule;
use super::PdExcitation;
use crate::{Pipeline, PipelineOutput};

/// What computes the commands.
#[derive(Debug)]
pub enum ExperimentLaw {
    /// PD on the actuator encoder plus excitation (identification and validation runs).
    Pd(PdExcitation),
    /// A designed pipeline (sensorless LQR, PID), with its set-points.
    Pipeline {
        /// The pipeline at rest.
        pipeline: Box<Pipeline>,
        /// Set-points over time.
        targets: TargetSchedule,
    },
}

/// What a law computed for one sample.
#[derive(Debug, Clone, PartialEq)]
pub struct LawStep {
    /// Command (A), before the rig's current limit.
    pub command: f64,
    /// Whether the command is at or beyond the current limit.
    pub saturated: bool,
    /// The pipeline's output (pipeline laws); its state estimate is
    /// [`ExperimentLaw::estimate`].
    pub pipeline: Option<PipelineOutput>,
    /// The set-point in force (pipeline laws; NaN otherwise).
    pub target: f64,
    /// A set-point change taking effect at this sample (logged as a `target` event).
    pub new_target: Option<f64>,
}

impl From<PdExcitation> for ExperimentLaw {
    fn from(pd: PdExcitation) -> Self {
        ExperimentLaw::Pd(pd)
    }
}

/// A pipeline holding its own set-point for the whole run.
impl From<Pipeline> for ExperimentLaw {
    fn from(pipeline: Pipeline) -> Self {
        let targets = TargetSchedule::constant(pipeline.target());
        ExperimentLaw::Pipeline {
            pipeline: Box::new(pipeline),
            targets,
        }
    }
}

impl ExperimentLaw {
    /// The sampling period (s) the law was designed for.
    pub fn ts(&self) -> f64 {
        match self {
            ExperimentLaw::Pd(pd) => pd.ts,
            ExperimentLaw::Pipeline { pipeline, .. } => pipeline.ts(),
        }
    }

    /// The pipeline (pipeline laws).
    pub fn pipeline(&self) -> Option<&Pipeline> {
        match self {
            ExperimentLaw::Pd(_) => None,
            ExperimentLaw::Pipeline { pipeline, .. } => Some(pipeline),
        }
    }

    /// The pipeline's state estimate after the last step (pipeline laws).
    pub fn estimate(&self) -> Option<&[f64]> {
        self.pipeline().map(|p| p.estimate())
    }

    /// The set-point in force before any sample (pipeline laws; NaN otherwise).
    pub fn start_target(&self) -> f64 {
        match self {
            ExperimentLaw::Pd(_) => f64::NAN,
            ExperimentLaw::Pipeline { targets, .. } => targets.start(),
        }
    }

    /// Before the first sample `s`: a pipeline starting on a later sample than 0 restarts
    /// at the measured position (what replay does with the first frame of a log).
    pub fn begin(&mut self, s: &ActuatorSample) {
        if let ExperimentLaw::Pipeline { pipeline, .. } = self {
            if s.index != 0 {
                pipeline.restart_at(s.position);
            }
        }
    }

    /// The command for sample `s`; a PD command at or beyond `current_limit` is flagged
    /// saturated (the rig clips it).
    pub fn step(&mut self, s: &ActuatorSample, current_limit: f64) -> LawStep {
        match self {
            ExperimentLaw::Pd(pd) => {
                let u = pd.command(s);
                LawStep {
                    command: u,
                    saturated: u.abs() >= current_limit,
                    pipeline: None,
                    target: f64::NAN,
                    new_target: None,
                }
            }
            ExperimentLaw::Pipeline { pipeline, targets } => {
                let r = targets.at(s.time_ns as f64 * 1e-9);
                let new_target = (r.to_bits() != pipeline.target().to_bits()).then(|| {
                    pipeline.set_target(r);
                    r
                });
                let out = pipeline.step(s);
                LawStep {
                    command: out.command.current,
                    saturated: out.command.saturated,
                    target: pipeline.target(),
                    pipeline: Some(out),
                    new_target,
                }
            }
        }
    }
}
