//! The sink that records an in-process run as a [`Trace`]: what the rig measured, its true
//! state (docs/method.md §9 judges on it) and what the law commanded and estimated.

use flexlab_model::{RigConfig, SensorFrame};
use flexlab_rig::{Rig, RigOptions};

use crate::sink::{EventSink, ExperimentSink};
use crate::trace::Trace;
use crate::PipelineOutput;

/// Records every sample of a lockstep run into a [`Trace`]; events are not part of it.
pub(super) struct TraceRecorder {
    trace: Trace,
    /// Whether the law flagged the last command saturated (pipeline laws).
    law_saturated: bool,
}

impl TraceRecorder {
    /// An empty trace of run `name` on rig `cfg` set up as `opts`, room for `samples`.
    pub(super) fn new(cfg: &RigConfig, opts: RigOptions, name: &str, samples: usize) -> Self {
        let n = cfg.n();
        let dim = 2 * (n + 1);
        let mut tr = Trace {
            name: name.to_string(),
            ts: cfg.ts,
            n,
            calibration_mass: opts.calibration_mass,
            chain_attached: opts.chain_attached,
            ..Trace::default()
        };
        tr.current.reserve(samples);
        tr.position.reserve(samples);
        tr.velocity.reserve(samples);
        tr.command.reserve(samples);
        tr.aux.reserve(samples * n);
        tr.truth.reserve(samples * dim);
        Self {
            trace: tr,
            law_saturated: false,
        }
    }

    /// The recorded trace.
    pub(super) fn into_trace(self) -> Trace {
        self.trace
    }
}

impl EventSink for TraceRecorder {
    fn event(&mut self, _: u64, _: u64, _: u64, _: &str, _: &str) -> Result<(), String> {
        Ok(())
    }
}

impl ExperimentSink for TraceRecorder {
    fn frame(
        &mut self,
        _log_ns: u64,
        frame: &SensorFrame,
        pipeline: Option<(&PipelineOutput, &[f64])>,
        command: (f64, bool),
    ) -> Result<(), String> {
        let tr = &mut self.trace;
        let s = frame.actuator;
        tr.current.push(s.current);
        tr.position.push(s.position);
        tr.velocity.push(s.velocity);
        tr.aux.extend_from_slice(&frame.aux);
        if let Some((out, est)) = pipeline {
            tr.estimate.extend_from_slice(est);
            tr.reaction_estimate.push(out.reaction_force);
        }
        tr.command.push(command.0);
        // A PD law's flag is the rig's to give (it clips); a pipeline clips itself.
        self.law_saturated = pipeline.is_some() && command.1;
        Ok(())
    }

    fn measured(&mut self, rig: &Rig) {
        self.trace.truth.extend_from_slice(rig.true_state());
        self.trace.true_reaction.push(rig.true_reaction_force());
    }

    fn applied(&mut self, rig: &Rig) {
        self.trace
            .saturated
            .push(rig.saturated() || self.law_saturated);
    }
}
