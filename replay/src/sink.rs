//! The session log as the sink of the runs: an experiment (in process or over zenoh) or a
//! control run written into a self-describing session ([`SessionLog`]); estimates carry
//! `mode` (the experiment name, or the controller).

use std::path::Path;

use flexlab_model::{ActuatorSample, SensorFrame};
use flexlab_pipeline::experiment::plan::ExperimentPlan;
use flexlab_pipeline::sink::{ControlSink, EventSink, ExperimentSink};
use flexlab_pipeline::PipelineOutput;
use flexlab_recorder::{SessionInfo, WriteError};

use crate::log::SessionLog;

/// The sink that writes a run into a session log.
pub struct SessionLogSink {
    /// The session being written.
    pub log: SessionLog,
    /// The estimates' mode (the experiment name).
    pub mode: String,
}

/// Creating an experiment's session log from its plan (its name, the `flexlab.experiment`
/// parameters and the pipeline coefficients in the metadata).
pub trait PlanLog {
    /// Create the session log for this experiment on rig `rig_id` (configuration `toml`).
    fn create_log(
        &self,
        path: &Path,
        rig_id: &str,
        toml: &str,
        info: SessionInfo,
    ) -> Result<SessionLogSink, WriteError>;
}

impl PlanLog for ExperimentPlan {
    fn create_log(
        &self,
        path: &Path,
        rig_id: &str,
        toml: &str,
        info: SessionInfo,
    ) -> Result<SessionLogSink, WriteError> {
        let log = SessionLog::create(
            path,
            rig_id,
            toml,
            &self.name,
            &self.parameters.to_string(),
            self.coefficients.as_ref(),
            info,
        )?;
        Ok(SessionLogSink {
            log,
            mode: self.name.clone(),
        })
    }
}

impl EventSink for SessionLogSink {
    fn event(
        &mut self,
        log_ns: u64,
        index: u64,
        time_ns: u64,
        kind: &str,
        detail: &str,
    ) -> Result<(), String> {
        self.log
            .event(log_ns, index, time_ns, kind, detail)
            .map_err(|e| e.to_string())
    }
}

impl ExperimentSink for SessionLogSink {
    fn frame(
        &mut self,
        log_ns: u64,
        frame: &SensorFrame,
        pipeline: Option<(&PipelineOutput, &[f64])>,
        command: (f64, bool),
    ) -> Result<(), String> {
        self.log
            .sample(
                frame,
                log_ns,
                pipeline.map(|(o, e)| (o, e, self.mode.as_str())),
                Some(command),
            )
            .map_err(|e| e.to_string())
    }
}

/// The controller logs what it sees: the actuator signals only (never the auxiliary
/// encoders).
impl ControlSink for SessionLogSink {
    fn sample(
        &mut self,
        log_ns: u64,
        sample: &ActuatorSample,
        pipeline: Option<(&PipelineOutput, &[f64])>,
        command: Option<(f64, bool)>,
    ) -> Result<(), String> {
        self.log
            .actuator_sample(
                sample,
                log_ns,
                pipeline.map(|(o, e)| (o, e, self.mode.as_str())),
                command,
            )
            .map_err(|e| e.to_string())
    }
}
