//! Online control as an I/O-free state machine (docs/method.md §8, issue 5): actuator
//! records in (current and encoder arrive as separate messages, in any order), one
//! pipeline step per complete sample out, and the safety logic — watchdog and divergence
//! stop — with time passed in, never read from the OS.
//!
//! The transport (zenoh) feeds [`ControlSession::on_current`] / [`ControlSession::on_encoder`]
//! and calls [`ControlSession::on_tick`] with its clock; replay can drive the same machine
//! from a file.

use flexlab_model::ActuatorSample;
use serde::{Deserialize, Serialize};

use crate::online::{Pipeline, PipelineOutput};

/// Why control stopped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum StopReason {
    /// No actuator sample for longer than the watchdog timeout.
    Watchdog {
        last_index: Option<u64>,
        silent_ns: u64,
    },
    /// The state estimate left its bounds (or went non-finite).
    Divergence { index: u64, what: String },
    /// The requested duration or sample count was reached.
    Completed { samples: u64 },
    /// Stopped by the operator (signal).
    Interrupted,
}

impl StopReason {
    /// Process exit status for this reason: 0 completed, 3 watchdog, 4 divergence,
    /// 130 interrupted (the shell convention for SIGINT).
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::Completed { .. } => 0,
            Self::Watchdog { .. } => 3,
            Self::Divergence { .. } => 4,
            Self::Interrupted => 130,
        }
    }
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Watchdog {
                last_index,
                silent_ns,
            } => write!(
                f,
                "watchdog: no actuator sample for {:.1} ms (last sample {})",
                *silent_ns as f64 / 1e6,
                last_index.map_or("none".to_string(), |k| k.to_string())
            ),
            Self::Divergence { index, what } => {
                write!(f, "estimator divergence at sample {index}: {what}")
            }
            Self::Completed { samples } => write!(f, "completed after {samples} samples"),
            Self::Interrupted => write!(f, "interrupted"),
        }
    }
}

/// Safety limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SafetyLimits {
    /// Watchdog timeout (ns): no complete actuator sample for this long → zero and stop.
    pub watchdog_ns: u64,
    /// Largest |position| of any estimated mass (m).
    pub max_position: f64,
    /// Largest |velocity| of any estimated mass (m/s).
    pub max_velocity: f64,
    /// Largest |x̂0 − x0| (m): the encoder innovation.
    pub max_innovation: f64,
}

impl Default for SafetyLimits {
    /// 5 ms watchdog, ±0.5 m, ±5 m/s, 5 mm innovation.
    fn default() -> Self {
        Self {
            watchdog_ns: 5_000_000,
            max_position: 0.5,
            max_velocity: 5.0,
            max_innovation: 5e-3,
        }
    }
}

/// One control step's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlStep {
    /// Sample index the command answers.
    pub index: u64,
    /// Sample time (ns).
    pub time_ns: u64,
    /// Pipeline output (command included).
    pub output: PipelineOutput,
}

#[derive(Debug, Clone, Copy, Default)]
struct Half {
    index: u64,
    time_ns: u64,
    current: Option<f64>,
    encoder: Option<(f64, f64)>,
}

/// The online control state machine.
#[derive(Debug)]
pub struct ControlSession {
    pipeline: Pipeline,
    limits: SafetyLimits,
    pending: Half,
    last_index: Option<u64>,
    last_sample_ns: Option<u64>,
    stopped: Option<StopReason>,
    steps: u64,
    dropped: u64,
}

impl ControlSession {
    /// A session running `pipeline` under `limits`; `now_ns` starts the watchdog.
    pub fn new(pipeline: Pipeline, limits: SafetyLimits, now_ns: u64) -> Self {
        Self {
            pipeline,
            limits,
            pending: Half::default(),
            last_index: None,
            last_sample_ns: Some(now_ns),
            stopped: None,
            steps: 0,
            dropped: 0,
        }
    }

    /// The pipeline (estimate, coefficients).
    pub fn pipeline(&self) -> &Pipeline {
        &self.pipeline
    }

    /// Change the set-point (trajectories, set-point sequences).
    pub fn set_target(&mut self, target: f64) {
        self.pipeline.set_target(target);
    }

    /// Why the session stopped, if it did. After a stop the command is zero.
    pub fn stopped(&self) -> Option<&StopReason> {
        self.stopped.as_ref()
    }

    /// Samples stepped.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Records dropped because their sample was incomplete when a newer one started.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Stop now (completion or interruption); the command is zero from here on.
    pub fn stop(&mut self, reason: StopReason) {
        if self.stopped.is_none() {
            self.stopped = Some(reason);
        }
    }

    /// A measured current record arrived at `now_ns`.
    pub fn on_current(
        &mut self,
        index: u64,
        time_ns: u64,
        current: f64,
        now_ns: u64,
    ) -> Option<ControlStep> {
        self.slot(index, time_ns);
        if self.pending.index == index {
            self.pending.current = Some(current);
        }
        self.try_step(now_ns)
    }

    /// An encoder record arrived at `now_ns`.
    pub fn on_encoder(
        &mut self,
        index: u64,
        time_ns: u64,
        position: f64,
        velocity: f64,
        now_ns: u64,
    ) -> Option<ControlStep> {
        self.slot(index, time_ns);
        if self.pending.index == index {
            self.pending.encoder = Some((position, velocity));
        }
        self.try_step(now_ns)
    }

    /// The clock ticked: check the watchdog. Returns the stop reason when it fires.
    pub fn on_tick(&mut self, now_ns: u64) -> Option<&StopReason> {
        if self.stopped.is_none() {
            if let Some(last) = self.last_sample_ns {
                let silent = now_ns.saturating_sub(last);
                if silent > self.limits.watchdog_ns {
                    self.stopped = Some(StopReason::Watchdog {
                        last_index: self.last_index,
                        silent_ns: silent,
                    });
                }
            }
        }
        self.stopped.as_ref()
    }

    fn slot(&mut self, index: u64, time_ns: u64) {
        let fresh = self.pending.current.is_none() && self.pending.encoder.is_none();
        if index > self.pending.index || fresh && self.last_index.is_none_or(|k| index > k) {
            if !fresh {
                self.dropped += 1;
            }
            self.pending = Half {
                index,
                time_ns,
                current: None,
                encoder: None,
            };
        }
    }

    fn try_step(&mut self, now_ns: u64) -> Option<ControlStep> {
        let (Some(current), Some((position, velocity))) =
            (self.pending.current, self.pending.encoder)
        else {
            return None;
        };
        let index = self.pending.index;
        self.pending.current = None;
        self.pending.encoder = None;
        if self.last_index.is_some_and(|k| index <= k) {
            return None;
        }
        self.last_index = Some(index);
        self.last_sample_ns = Some(now_ns);
        if self.stopped.is_some() {
            return Some(self.zero(index));
        }
        let sample = ActuatorSample {
            index,
            time_ns: self.pending.time_ns,
            current,
            position,
            velocity,
        };
        let output = self.pipeline.step(&sample);
        self.steps += 1;
        if let Some(what) = self.diverged(position) {
            self.stopped = Some(StopReason::Divergence { index, what });
            return Some(self.zero(index));
        }
        Some(ControlStep {
            index,
            time_ns: sample.time_ns,
            output,
        })
    }

    fn zero(&self, index: u64) -> ControlStep {
        let mut output = self.pipeline.output();
        output.command = flexlab_controller::Command::default();
        ControlStep {
            index,
            time_ns: self.pending.time_ns,
            output,
        }
    }

    fn diverged(&self, position: f64) -> Option<String> {
        let est = self.pipeline.estimate();
        let half = est.len() / 2;
        for (j, x) in est.iter().enumerate() {
            let (limit, name) = if j < half {
                (self.limits.max_position, format!("x̂{j}"))
            } else {
                (self.limits.max_velocity, format!("v̂{}", j - half))
            };
            if !x.is_finite() || x.abs() > limit {
                return Some(format!("{name} = {x} beyond ±{limit}"));
            }
        }
        let innovation = (est[0] - position).abs();
        if innovation > self.limits.max_innovation {
            return Some(format!(
                "encoder innovation |x̂0 − x0| = {innovation:e} m beyond {:e} m",
                self.limits.max_innovation
            ));
        }
        None
    }
}
