//! Where runs log: the session events, the frames of an experiment and the samples of a
//! control run. The in-process lockstep loop ([`crate::experiment::lockstep`]), the zenoh
//! experiment and the zenoh control loop write through these traits; the session log
//! implements them (`flexlab_replay::sink`), the simulation's trace recorder and the tests
//! implement their own.

use flexlab_model::{ActuatorSample, SensorFrame};
use flexlab_rig::Rig;

use crate::experiment::events;
use crate::PipelineOutput;

/// Where session events go (`start`, `target`, `stop`, experiment phases): shared by the
/// control loop's and the experiments' sinks.
pub trait EventSink {
    /// A session event.
    fn event(
        &mut self,
        log_ns: u64,
        index: u64,
        time_ns: u64,
        kind: &str,
        detail: &str,
    ) -> Result<(), String>;
}

/// Where an experiment logs: its frames and its own events. The event methods write a
/// session event by default; a sink that is not a session log (the simulation's trace) or
/// one that logs a controller's view overrides them.
pub trait ExperimentSink: EventSink {
    /// One sample: the rig's frame (auxiliary encoders included when they arrived), what
    /// the pipeline computed (pipeline laws) and the command.
    fn frame(
        &mut self,
        log_ns: u64,
        frame: &SensorFrame,
        pipeline: Option<(&PipelineOutput, &[f64])>,
        command: (f64, bool),
    ) -> Result<(), String>;

    /// The experiment's `start` event before its first sample.
    fn started(
        &mut self,
        log_ns: u64,
        index: u64,
        time_ns: u64,
        detail: &str,
    ) -> Result<(), String> {
        self.event(log_ns, index, time_ns, "start", detail)
    }

    /// A set-point change taking effect at sample `index` (a `target` event).
    fn target(&mut self, log_ns: u64, index: u64, time_ns: u64, r: f64) -> Result<(), String> {
        self.event(log_ns, index, time_ns, "target", &events::target_detail(r))
    }

    /// The experiment's `stop` event after its last sample.
    fn stopped(
        &mut self,
        log_ns: u64,
        index: u64,
        time_ns: u64,
        detail: &str,
    ) -> Result<(), String> {
        self.event(log_ns, index, time_ns, "stop", detail)
    }

    /// In process: the simulated rig as it was when the frame just logged was measured
    /// (its true state, the ground truth of docs/method.md §9).
    fn measured(&mut self, _rig: &Rig) {}

    /// In process: the simulated rig after it applied the command (whether it clipped).
    fn applied(&mut self, _rig: &Rig) {}
}

/// Where the control loop logs what it did (implemented for the session log).
pub trait ControlSink: EventSink {
    /// One stepped sample: what was measured, what the pipeline computed (`None` for a
    /// sample answered by a safety stop: then only the measurement is logged) and the
    /// command published.
    fn sample(
        &mut self,
        log_ns: u64,
        sample: &ActuatorSample,
        pipeline: Option<(&PipelineOutput, &[f64])>,
        command: Option<(f64, bool)>,
    ) -> Result<(), String>;
}

/// What the lab node logs through: an experiment's frames (with the auxiliary encoders)
/// and a controller's samples (the actuator signals only), with their events.
pub trait LabSink: ExperimentSink + ControlSink {}

impl<T: ExperimentSink + ControlSink + ?Sized> LabSink for T {}
