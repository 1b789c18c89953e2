//! What the lab node logs of each answered sample, in sample order.
//!
//! A controller logs what it saw at once: the actuator signals, what the pipeline computed
//! and the command. An experiment logs frames: each answered sample waits for its
//! auxiliary encoders (the ground truth, on a subscriber queue of its own that can fall
//! well behind the actuator signals on a loaded machine) for at most [`AUX_GRACE`], then is
//! logged with them, or without them after that.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use flexlab_model::{ActuatorSample, SensorFrame};
use flexlab_pipeline::sink::LabSink;
use flexlab_pipeline::PipelineOutput;

use crate::error::NodeError;

/// How long an answered sample waits for its auxiliary encoders before it is logged
/// without them.
pub(super) const AUX_GRACE: Duration = Duration::from_secs(2);

/// Largest jump of an auxiliary-encoder record's index beyond the last answered sample.
pub(super) const MAX_AUX_AHEAD: u64 = 1000;

/// Most samples waiting to be logged at once (a flood of distinct indexes cannot grow
/// memory without bound).
pub(super) const MAX_PENDING: usize = 1 << 16;

/// One answered sample: what was measured, what the pipeline computed (output and estimate;
/// `None` for a sample a safety stop answered) and the command.
struct Answered {
    sample: ActuatorSample,
    pipeline: Option<(PipelineOutput, Vec<f64>)>,
    command: (f64, bool),
    at: Instant,
}

/// The samples answered and not yet logged, and the auxiliary encoders not yet matched.
pub(super) struct Frames {
    ground_truth: bool,
    answered: BTreeMap<u64, Answered>,
    aux: BTreeMap<u64, Vec<f64>>,
    /// Every sample below it is logged (or was never answered).
    next_write: Option<u64>,
    last_answered: Option<u64>,
    pub(super) logged: u64,
    pub(super) with_aux: u64,
}

impl Frames {
    /// Frames of a controller (`ground_truth` false: logged at once, no auxiliary encoders)
    /// or of an experiment.
    pub(super) fn new(ground_truth: bool) -> Self {
        Self {
            ground_truth,
            answered: BTreeMap::new(),
            aux: BTreeMap::new(),
            next_write: None,
            last_answered: None,
            logged: 0,
            with_aux: 0,
        }
    }

    /// Sample `sample` was answered with `command`.
    pub(super) fn answered<S: LabSink + ?Sized>(
        &mut self,
        sink: &mut S,
        log_ns: u64,
        sample: ActuatorSample,
        pipeline: Option<(&PipelineOutput, &[f64])>,
        command: (f64, bool),
    ) -> Result<(), NodeError> {
        self.last_answered = Some(sample.index);
        if !self.ground_truth {
            // A sample a safety stop answered is logged as a measurement only: the
            // pipeline's output is not what was applied (the stop event says the rest).
            let command = pipeline.is_some().then_some(command);
            self.logged += 1;
            return sink
                .sample(log_ns, &sample, pipeline, command)
                .map_err(NodeError::Log);
        }
        self.answered.insert(
            sample.index,
            Answered {
                sample,
                pipeline: pipeline.map(|(o, e)| (*o, e.to_vec())),
                command,
                at: Instant::now(),
            },
        );
        self.write_ready(sink, log_ns, false)
    }

    /// The auxiliary encoders of sample `index` arrived; false (refused) when they cannot
    /// belong to a sample still to be logged, or too many are waiting.
    pub(super) fn aux<S: LabSink + ?Sized>(
        &mut self,
        sink: &mut S,
        log_ns: u64,
        index: u64,
        positions: Vec<f64>,
    ) -> Result<bool, NodeError> {
        let behind = self.next_write.is_some_and(|n| index < n);
        let ahead = self
            .last_answered
            .is_some_and(|l| index > l.saturating_add(MAX_AUX_AHEAD));
        let full = self.aux.len() >= MAX_PENDING && !self.aux.contains_key(&index);
        if !self.ground_truth || behind || ahead || full || self.aux.contains_key(&index) {
            return Ok(false);
        }
        self.aux.insert(index, positions);
        self.write_ready(sink, log_ns, false)?;
        Ok(true)
    }

    /// Whether every answered sample has its auxiliary encoders.
    pub(super) fn complete(&self) -> bool {
        self.answered.keys().all(|k| self.aux.contains_key(k))
    }

    /// Log the answered samples in order while the first has its auxiliary encoders, or has
    /// waited [`AUX_GRACE`] for them; with `force`, all of them.
    pub(super) fn write_ready<S: LabSink + ?Sized>(
        &mut self,
        sink: &mut S,
        log_ns: u64,
        force: bool,
    ) -> Result<(), NodeError> {
        while let Some(entry) = self.answered.first_entry() {
            let k = *entry.key();
            let ready = self.aux.contains_key(&k) || entry.get().at.elapsed() > AUX_GRACE;
            if !(ready || force) {
                break;
            }
            let a = entry.remove();
            let aux = self.aux.remove(&k);
            self.next_write = Some(k.saturating_add(1));
            // Auxiliary encoders of samples that were never answered are not kept.
            while let Some(e) = self.aux.first_entry() {
                if *e.key() > k {
                    break;
                }
                e.remove();
            }
            if aux.is_some() {
                self.with_aux += 1;
            }
            let frame = SensorFrame {
                actuator: a.sample,
                aux: aux.unwrap_or_default(),
            };
            sink.frame(
                log_ns,
                &frame,
                a.pipeline.as_ref().map(|(o, e)| (o, e.as_slice())),
                a.command,
            )
            .map_err(NodeError::Log)?;
            self.logged += 1;
        }
        Ok(())
    }
}
