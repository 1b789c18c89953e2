//! Writing what online control does into a self-describing session (the counterpart of
//! [`crate::session`]): the pipeline's exact coefficients as `flexlab.pipeline` metadata,
//! then per sample the actuator signals, the auxiliary encoders, the command and the
//! estimate. `flexlab control --record`, the in-process experiments and the tests use it.

use std::path::Path;

use flexlab_model::{ActuatorSample, SensorFrame};
use flexlab_pipeline::{PipelineCoefficients, PipelineOutput};
use flexlab_recorder::{SessionInfo, SessionSummary, SessionWriter, WriteError};
use flexlab_schemas::{
    ActuatorEncoder, AuxEncoders, ControllerEstimate, CurrentCommand, MotorCurrent, SessionEvent,
    Topic,
};
use prost::Message;

use crate::session::{EXPERIMENT_METADATA, PIPELINE_METADATA};

/// A session being written.
pub struct SessionLog {
    writer: SessionWriter,
    rig_id: String,
    buf: Vec<u8>,
    target: Option<f64>,
}

impl SessionLog {
    /// Create `path` for rig `rig_id`, with the rig configuration, the experiment name and
    /// parameters (JSON), and the pipeline coefficients if a pipeline runs.
    pub fn create(
        path: &Path,
        rig_id: &str,
        rig_toml: &str,
        experiment: &str,
        experiment_json: &str,
        coefficients: Option<&PipelineCoefficients>,
        info: SessionInfo,
    ) -> Result<Self, WriteError> {
        let mut info = info;
        info.rig_id = Some(rig_id.to_string());
        info.rig_config_toml = Some(rig_toml.to_string());
        let mut writer = SessionWriter::create(path, info)?;
        let mut exp = std::collections::BTreeMap::new();
        exp.insert("name".to_string(), experiment.to_string());
        exp.insert("parameters".to_string(), experiment_json.to_string());
        writer.write_raw_metadata(EXPERIMENT_METADATA, exp)?;
        if let Some(c) = coefficients {
            let mut md = std::collections::BTreeMap::new();
            // Serialising plain numbers and strings cannot fail.
            md.insert(
                "coefficients".to_string(),
                serde_json::to_string(c).unwrap_or_default(),
            );
            writer.write_raw_metadata(PIPELINE_METADATA, md)?;
        }
        Ok(Self {
            writer,
            rig_id: rig_id.to_string(),
            buf: Vec::with_capacity(256),
            target: coefficients.map(|c| c.target),
        })
    }

    fn put(
        &mut self,
        topic: Topic,
        log_ns: u64,
        time_ns: u64,
        index: u64,
        m: &impl Message,
    ) -> Result<(), WriteError> {
        self.buf.clear();
        // Encoding into a Vec cannot run out of space.
        let _ = m.encode(&mut self.buf);
        self.writer
            .write(topic, &self.rig_id, log_ns, time_ns, index, &self.buf)
    }

    /// The set-point the pipeline uses from the next logged sample on (logged with every
    /// estimate, so replay follows set-point sequences and trajectories exactly).
    pub fn set_target(&mut self, target: f64) {
        self.target = Some(target);
    }

    /// Log one sample: the rig's frame (auxiliary encoders included), and what the
    /// pipeline computed (if it runs).
    pub fn sample(
        &mut self,
        frame: &SensorFrame,
        log_ns: u64,
        pipeline: Option<(&PipelineOutput, &[f64], &str)>,
        command: Option<(f64, bool)>,
    ) -> Result<(), WriteError> {
        let s = frame.actuator;
        let (k, t) = (s.index, s.time_ns);
        self.put(
            Topic::AuxEncoders,
            log_ns,
            t,
            k,
            &AuxEncoders::new(k, t, frame.aux.clone()),
        )?;
        self.actuator_sample(&s, log_ns, pipeline, command)
    }

    /// Log one sample seen by the controller, which never reads the auxiliary encoders:
    /// the actuator signals, and what the pipeline computed and commanded (if it ran).
    pub fn actuator_sample(
        &mut self,
        s: &ActuatorSample,
        log_ns: u64,
        pipeline: Option<(&PipelineOutput, &[f64], &str)>,
        command: Option<(f64, bool)>,
    ) -> Result<(), WriteError> {
        let (k, t) = (s.index, s.time_ns);
        self.put(
            Topic::ActuatorCurrent,
            log_ns,
            t,
            k,
            &MotorCurrent::new(k, t, s.current),
        )?;
        self.put(
            Topic::ActuatorEncoder,
            log_ns,
            t,
            k,
            &ActuatorEncoder::new(k, t, s.position, s.velocity),
        )?;
        if let Some((current, saturated)) = command {
            self.put(
                Topic::CommandCurrent,
                log_ns,
                t,
                k,
                &CurrentCommand::new(k, t, current, saturated),
            )?;
        }
        if let Some((out, est, mode)) = pipeline {
            let mut e = ControllerEstimate::new(
                k,
                t,
                out.disturbance,
                out.reaction_force,
                est.to_vec(),
                out.command.current,
                mode,
            );
            e.target = self.target;
            self.put(Topic::ControllerEstimate, log_ns, t, k, &e)?;
        }
        Ok(())
    }

    /// Log a session event (start, set-point change, stop with its reason).
    pub fn event(
        &mut self,
        log_ns: u64,
        index: u64,
        time_ns: u64,
        kind: &str,
        detail: &str,
    ) -> Result<(), WriteError> {
        // A set-point change (`target`, detail `target=<value>`) is also carried by every
        // following estimate, which is what replay follows.
        if kind == "target" {
            if let Some(r) = detail
                .strip_prefix("target=")
                .and_then(|v| v.trim().parse::<f64>().ok())
            {
                self.set_target(r);
            }
        }
        self.put(
            Topic::Events,
            log_ns,
            time_ns,
            index,
            &SessionEvent::new(index, time_ns, kind, detail),
        )
    }

    /// Write one message of a channel that is not flexlab's (an annotation channel, a
    /// source's own topic): see [`SessionWriter::write_foreign`].
    pub fn foreign(
        &mut self,
        channel: &flexlab_recorder::ForeignChannel,
        sequence: u32,
        log_ns: u64,
        time_ns: u64,
        payload: &[u8],
    ) -> Result<(), WriteError> {
        self.writer
            .write_foreign(channel, sequence, log_ns, time_ns, payload)
    }

    /// Close the file (summary, indexes, gap report).
    pub fn finish(self) -> Result<SessionSummary, WriteError> {
        self.writer.finish()
    }
}
