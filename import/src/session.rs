//! The flexlab session an import writes: the same channels, schemas and metadata as a
//! recorded one (`flexlab record`, `flexlab experiment`), through the log layer's
//! [`SessionWriter`] — `actuator/current`, `actuator/encoder`, `aux/encoders` (when the
//! ground truth is mapped), `command/current` (when the command is), each sample's index
//! and time; `flexlab.rig` (the rig TOML), `flexlab.recorder`, `flexlab.experiment`
//! (`name`, `parameters` JSON: what `identify`, `replay` and `compare` read), at the close
//! the gap report and summary; and `flexlab.import` (the source, the mapping, the timing
//! report).

use std::collections::BTreeMap;
use std::path::Path;

use flexlab_recorder::{SessionInfo, SessionSummary, SessionWriter, WriteError};
use flexlab_schemas::{ActuatorEncoder, AuxEncoders, CurrentCommand, MotorCurrent, Topic};
use prost::Message;

use crate::mapping::{CURRENT, POSITION, VELOCITY};
use crate::timing::Sample;

/// Metadata record naming the experiment (`name`, `parameters` JSON), as replay reads it.
pub const EXPERIMENT_METADATA: &str = "flexlab.experiment";
/// Metadata record of an imported session: `source`, `format`, `mapping`, `timing`.
pub const IMPORT_METADATA: &str = "flexlab.import";

/// A session being written from imported samples.
pub struct SessionOut {
    writer: SessionWriter,
    rig_id: String,
    buf: Vec<u8>,
    command: Option<usize>,
    truth: std::ops::Range<usize>,
    aux: AuxEncoders,
    /// Samples whose ground truth was incomplete (no `aux/encoders` message for them).
    pub truth_missing: u64,
}

impl SessionOut {
    /// Create `path` for the rig `info` names (its id and configuration TOML) with the
    /// experiment; `command` and `truth` say where those signals are in a sample's values.
    pub fn create(
        path: &Path,
        experiment: &str,
        parameters_json: &str,
        command: Option<usize>,
        truth: std::ops::Range<usize>,
        info: SessionInfo,
    ) -> Result<Self, WriteError> {
        let rig_id = info.rig_id.clone().unwrap_or_default();
        let mut writer = SessionWriter::create(path, info)?;
        let mut exp = BTreeMap::new();
        exp.insert("name".to_string(), experiment.to_string());
        exp.insert("parameters".to_string(), parameters_json.to_string());
        writer.write_raw_metadata(EXPERIMENT_METADATA, exp)?;
        Ok(Self {
            writer,
            rig_id,
            buf: Vec::with_capacity(256),
            command,
            truth,
            aux: AuxEncoders::default(),
            truth_missing: 0,
        })
    }

    fn put(&mut self, topic: Topic, s: &Sample, m: &impl Message) -> Result<(), WriteError> {
        self.buf.clear();
        // Encoding into a Vec cannot run out of space.
        let _ = m.encode(&mut self.buf);
        self.writer.write(
            topic,
            &self.rig_id,
            s.time_ns,
            s.time_ns,
            s.index,
            &self.buf,
        )
    }

    /// Write one sample (in the order the recorder receives a rig's: aux, current,
    /// encoder, command).
    pub fn sample(&mut self, s: &Sample) -> Result<(), WriteError> {
        let (k, t) = (s.index, s.time_ns);
        if !self.truth.is_empty() {
            let truth = &s.values[self.truth.clone()];
            if truth.iter().all(|v| v.is_finite()) {
                self.aux.index = k;
                self.aux.time_ns = t;
                self.aux.positions.clear();
                self.aux.positions.extend_from_slice(truth);
                let aux = std::mem::take(&mut self.aux);
                let r = self.put(Topic::AuxEncoders, s, &aux);
                self.aux = aux;
                r?;
            } else {
                self.truth_missing += 1;
            }
        }
        self.put(
            Topic::ActuatorCurrent,
            s,
            &MotorCurrent::new(k, t, s.values[CURRENT]),
        )?;
        self.put(
            Topic::ActuatorEncoder,
            s,
            &ActuatorEncoder::new(k, t, s.values[POSITION], s.values[VELOCITY]),
        )?;
        if let Some(c) = self.command {
            self.put(
                Topic::CommandCurrent,
                s,
                &CurrentCommand::new(k, t, s.values[c], false),
            )?;
        }
        Ok(())
    }

    /// Write the `flexlab.import` record and close the file.
    pub fn finish(
        mut self,
        import: BTreeMap<String, String>,
    ) -> Result<SessionSummary, WriteError> {
        self.writer.write_raw_metadata(IMPORT_METADATA, import)?;
        self.writer.finish()
    }
}
