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

use crate::mapping::Layout;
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
    layout: Layout,
    truth: std::ops::Range<usize>,
    aux: AuxEncoders,
    /// Where the current is the previous sample's command: that command `(index, value)`.
    previous_command: Option<(u64, f64)>,
    /// Samples whose ground truth was incomplete (no `aux/encoders` message for them).
    pub truth_missing: u64,
    /// Samples not written because their interval current was not known (the first one,
    /// and the first after a gap, of a drive that logs only its command).
    pub current_unknown: u64,
    /// What the session derives and how (stated in `flexlab.import` and the report).
    pub derived: Vec<String>,
}

impl SessionOut {
    /// Create `path` for the rig `info` names (its id and configuration TOML) with the
    /// experiment; `layout` says where each signal is in a sample's values.
    pub fn create(
        path: &Path,
        experiment: &str,
        parameters_json: &str,
        layout: Layout,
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
            truth: layout.truth.clone(),
            derived: derivations(&layout),
            layout,
            aux: AuxEncoders::default(),
            previous_command: None,
            truth_missing: 0,
            current_unknown: 0,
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
        let l = &self.layout;
        let current = match (l.current, l.command) {
            (Some(i), _) => s.values[i],
            (None, Some(c)) => {
                // The current over [t_{k−1}, t_k) is the command of sample k − 1.
                let previous = self.previous_command.replace((k, s.values[c]));
                match previous {
                    Some((j, u)) if j.checked_add(1) == Some(k) => u,
                    _ => {
                        self.current_unknown += 1;
                        return Ok(());
                    }
                }
            }
            // The mapping always gives one of the two.
            (None, None) => f64::NAN,
        };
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
        self.put(Topic::ActuatorCurrent, s, &MotorCurrent::new(k, t, current))?;
        let encoder = ActuatorEncoder {
            index: k,
            time_ns: t,
            position: Some(s.values[self.layout.position]),
            velocity: self.layout.velocity.map(|v| s.values[v]),
        };
        self.put(Topic::ActuatorEncoder, s, &encoder)?;
        if let Some(c) = self.layout.command {
            self.put(
                Topic::CommandCurrent,
                s,
                &CurrentCommand::new(k, t, s.values[c], false),
            )?;
        }
        Ok(())
    }

    /// The derivations, with how many samples the current left unwritten.
    pub fn derivations(&self) -> Vec<String> {
        let mut d = self.derived.clone();
        if self.current_unknown > 0 {
            d.push(format!(
                "{} samples not written: their interval current (the previous sample's \
                 command) is not in the log (the first sample, and the first after each gap)",
                self.current_unknown
            ));
        }
        d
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

/// What a session of `layout` derives, and how.
fn derivations(layout: &Layout) -> Vec<String> {
    let mut d = Vec::new();
    if layout.current.is_none() {
        d.push(
            "current: not logged; the drive applies its command (current or force mode), so \
             the interval current of sample k is the command of sample k − 1 (docs/method.md \
             §2)"
            .to_string(),
        );
    }
    if layout.velocity.is_none() {
        d.push(
            "velocity: not logged; encoder records carry the position only, and replay and \
             identification derive the drive's velocity from it (the pseudo-differentiator at \
             the rig's g_f, docs/method.md §2)"
                .to_string(),
        );
    }
    d
}
