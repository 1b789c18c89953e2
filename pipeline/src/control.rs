//! Online control as an I/O-free state machine (docs/method.md §8): actuator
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
    /// The loop around the session failed (transport or log error, a panic): the command
    /// was set to zero on the way out.
    Fault { what: String },
}

impl StopReason {
    /// Process exit status for this reason: 0 completed, 1 fault, 3 watchdog,
    /// 4 divergence, 130 interrupted (the shell convention for SIGINT).
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::Completed { .. } => 0,
            Self::Fault { .. } => 1,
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
            Self::Fault { what } => write!(f, "fault: {what}"),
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
    /// Largest forward jump of the sample index accepted after the last stepped sample
    /// (samples). A record further ahead is not a sample of this run — a forged or
    /// corrupted index — and is rejected and counted ([`Rejected::implausible_index`]),
    /// never adopted: adopting it would make every genuine sample look stale. A genuine
    /// gap that long has tripped the watchdog long before.
    #[serde(default = "default_max_index_jump")]
    pub max_index_jump: u64,
}

fn default_max_index_jump() -> u64 {
    1000
}

impl Default for SafetyLimits {
    /// 5 ms watchdog, ±0.5 m, ±5 m/s, 5 mm innovation, index jumps of at most 1000 samples.
    fn default() -> Self {
        Self {
            watchdog_ns: 5_000_000,
            max_position: 0.5,
            max_velocity: 5.0,
            max_innovation: 5e-3,
            max_index_jump: default_max_index_jump(),
        }
    }
}

/// Actuator records the session refused, by reason. None of them reached the pipeline.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Rejected {
    /// Index at or below the last stepped sample, or below the sample being assembled
    /// (already answered, or overtaken).
    pub stale: u64,
    /// Index more than [`SafetyLimits::max_index_jump`] ahead of the last stepped sample.
    pub implausible_index: u64,
    /// A current, position or velocity that is NaN or infinite.
    pub non_finite: u64,
    /// A second, different value of the same signal for the same sample (two publishers
    /// on one key); the first is kept.
    pub conflicting: u64,
    /// The same value of the same signal for the same sample again.
    pub duplicate: u64,
}

impl Rejected {
    /// Both counts added up (saturating).
    pub fn plus(self, o: Rejected) -> Rejected {
        Rejected {
            stale: self.stale.saturating_add(o.stale),
            implausible_index: self.implausible_index.saturating_add(o.implausible_index),
            non_finite: self.non_finite.saturating_add(o.non_finite),
            conflicting: self.conflicting.saturating_add(o.conflicting),
            duplicate: self.duplicate.saturating_add(o.duplicate),
        }
    }

    /// Every refused record.
    pub fn total(&self) -> u64 {
        self.stale
            .saturating_add(self.implausible_index)
            .saturating_add(self.non_finite)
            .saturating_add(self.conflicting)
            .saturating_add(self.duplicate)
    }
}

/// One control step's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlStep {
    /// Sample index the command answers.
    pub index: u64,
    /// Sample time (ns).
    pub time_ns: u64,
    /// The measurement the step answers (what the pipeline was given).
    pub sample: ActuatorSample,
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
    rejected: Rejected,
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
            rejected: Rejected::default(),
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

    /// Records refused, by reason.
    pub fn rejected(&self) -> Rejected {
        self.rejected
    }

    /// Whether a record of sample `index` could belong to this run: above the last
    /// stepped sample and at most [`SafetyLimits::max_index_jump`] ahead of it (any index
    /// before the first step). What a caller checks before acting on a record's other
    /// fields (its sample time picks the set-point).
    pub fn plausible(&self, index: u64) -> bool {
        self.last_index
            .is_none_or(|last| index > last && index - last <= self.limits.max_index_jump)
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
        if !current.is_finite() {
            self.rejected.non_finite += 1;
            return None;
        }
        if !self.slot(index, time_ns) {
            return None;
        }
        match self.pending.current {
            None => self.pending.current = Some(current),
            Some(c) => {
                self.count_repeat(c.to_bits() == current.to_bits());
                return None;
            }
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
        if !(position.is_finite() && velocity.is_finite()) {
            self.rejected.non_finite += 1;
            return None;
        }
        if !self.slot(index, time_ns) {
            return None;
        }
        match self.pending.encoder {
            None => self.pending.encoder = Some((position, velocity)),
            Some((p, v)) => {
                self.count_repeat(
                    p.to_bits() == position.to_bits() && v.to_bits() == velocity.to_bits(),
                );
                return None;
            }
        }
        self.try_step(now_ns)
    }

    fn count_repeat(&mut self, same: bool) {
        if same {
            self.rejected.duplicate += 1;
        } else {
            self.rejected.conflicting += 1;
        }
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

    /// Place a record of sample `index`: true when it belongs to the sample being
    /// assembled (a newer index starts a new one, dropping an incomplete older one);
    /// false, counted, when it is stale or implausible.
    fn slot(&mut self, index: u64, time_ns: u64) -> bool {
        if let Some(last) = self.last_index {
            if index <= last {
                self.rejected.stale += 1;
                return false;
            }
            if index - last > self.limits.max_index_jump {
                self.rejected.implausible_index += 1;
                return false;
            }
        }
        let fresh = self.pending.current.is_none() && self.pending.encoder.is_none();
        if fresh || index > self.pending.index {
            if !fresh {
                self.dropped += 1;
            }
            self.pending = Half {
                index,
                time_ns,
                current: None,
                encoder: None,
            };
            return true;
        }
        if index == self.pending.index {
            return true;
        }
        // Newer than the last stepped sample but older than the one being assembled: it
        // lost the race, and its sample can no longer be answered in order.
        self.rejected.stale += 1;
        false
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
        let sample = ActuatorSample {
            index,
            time_ns: self.pending.time_ns,
            current,
            position,
            velocity,
        };
        if self.stopped.is_some() {
            return Some(self.zero(sample));
        }
        let output = self.pipeline.step(&sample);
        self.steps += 1;
        if let Some(what) = self.diverged(position) {
            self.stopped = Some(StopReason::Divergence { index, what });
            return Some(self.zero(sample));
        }
        Some(ControlStep {
            index,
            time_ns: sample.time_ns,
            sample,
            output,
        })
    }

    fn zero(&self, sample: ActuatorSample) -> ControlStep {
        let mut output = self.pipeline.output();
        output.command = flexlab_controller::Command::default();
        ControlStep {
            index: sample.index,
            time_ns: sample.time_ns,
            sample,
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
