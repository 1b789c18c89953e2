//! A closed loop as an I/O-free state machine (docs/method.md §8): actuator records in
//! (current and encoder arrive as separate messages, in any order), one step of the law per
//! complete sample out, and the safety logic — watchdog and divergence stop — with time
//! passed in, never read from the OS.
//!
//! [`ControlSession`] is the one gate every closed loop puts received actuator records
//! through: the lab node over zenoh (control and experiments alike) feeds
//! [`ControlSession::on_current`] / [`ControlSession::on_encoder`] and calls
//! [`ControlSession::on_tick`] with its clock. A record is refused, and counted by reason
//! in [`Rejected`], when it is non-finite, at or below the last stepped sample, further
//! ahead than [`SafetyLimits::max_index_jump`], further ahead than the time since its
//! channel's last record allows (the sender's own sequence,
//! [`crate::sequence::TargetSequence`]), or a repeat or a conflicting copy of a record
//! already taken. Before the first step any record may start the assembly of a sample, so
//! a stray record cannot keep the run from starting on the rig's own samples.

use flexlab_model::ActuatorSample;
use serde::{Deserialize, Serialize};

use crate::experiment::law::{ExperimentLaw, LawStep};
use crate::gate::digest;
use crate::online::Pipeline;
use crate::sequence::{Judgement, TargetSequence};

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
    /// The stop's kind, as the `stop` event's `reason=` names it.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Completed { .. } => "completed",
            Self::Watchdog { .. } => "watchdog",
            Self::Divergence { .. } => "divergence",
            Self::Interrupted => "interrupted",
            Self::Fault { .. } => "fault",
        }
    }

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
    /// Index more than [`SafetyLimits::max_index_jump`] ahead of the last stepped sample,
    /// or further ahead of its channel's last record than the time since allows.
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
#[derive(Debug, Clone, PartialEq)]
pub struct ControlStep {
    /// Sample index the command answers.
    pub index: u64,
    /// Sample time (ns).
    pub time_ns: u64,
    /// The measurement the step answers (what the law was given).
    pub sample: ActuatorSample,
    /// What the law computed; after a stop the command is zero and there is no pipeline
    /// output ([`ControlStep::stopped`]).
    pub law: LawStep,
    /// Whether a safety stop answered this sample (with zero).
    pub stopped: bool,
}

impl ControlStep {
    /// The command (A) published for the sample.
    pub fn command(&self) -> f64 {
        self.law.command
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct Half {
    index: u64,
    time_ns: u64,
    current: Option<f64>,
    encoder: Option<(f64, f64)>,
}

/// The closed loop's state machine: the gate for received actuator records, the law, and
/// the safety stops.
#[derive(Debug)]
pub struct ControlSession {
    law: ExperimentLaw,
    limits: SafetyLimits,
    current_limit: f64,
    pending: Half,
    /// Each actuator channel's own sequence (checked once the run has started).
    current_seq: TargetSequence,
    encoder_seq: TargetSequence,
    last_index: Option<u64>,
    last_sample_ns: Option<u64>,
    /// Before the first step: when the session began waiting and for how long it may.
    waiting: Option<(u64, u64)>,
    stopped: Option<StopReason>,
    steps: u64,
    dropped: u64,
    rejected: Rejected,
}

impl ControlSession {
    /// A session running `law` under `limits`; `now_ns` starts the watchdog.
    pub fn new(law: impl Into<ExperimentLaw>, limits: SafetyLimits, now_ns: u64) -> Self {
        let law = law.into();
        let ts_ns = ((law.ts() * 1e9).round() as u64).max(1);
        Self {
            law,
            limits,
            current_limit: f64::INFINITY,
            pending: Half::default(),
            current_seq: TargetSequence::new(ts_ns, limits.max_index_jump),
            encoder_seq: TargetSequence::new(ts_ns, limits.max_index_jump),
            last_index: None,
            last_sample_ns: Some(now_ns),
            waiting: None,
            stopped: None,
            steps: 0,
            dropped: 0,
            rejected: Rejected::default(),
        }
    }

    /// Wait up to `wait_ns` from `now_ns` for the first complete sample (the rig may not
    /// have started yet); the watchdog is armed at the first step.
    pub fn waiting_for_the_rig(mut self, now_ns: u64, wait_ns: u64) -> Self {
        self.last_sample_ns = None;
        self.waiting = Some((now_ns, wait_ns));
        self
    }

    /// The rig's current limit (A): a PD command at or beyond it is flagged saturated.
    pub fn with_current_limit(mut self, current_limit: f64) -> Self {
        self.current_limit = current_limit;
        self
    }

    /// The law (its pipeline, estimate, set-point).
    pub fn law(&self) -> &ExperimentLaw {
        &self.law
    }

    /// The pipeline (pipeline laws).
    pub fn pipeline(&self) -> Option<&Pipeline> {
        self.law.pipeline()
    }

    /// Why the session stopped, if it did. After a stop the command is zero.
    pub fn stopped(&self) -> Option<&StopReason> {
        self.stopped.as_ref()
    }

    /// Samples stepped.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The index of the last sample stepped (or answered with zero after a stop).
    pub fn last_index(&self) -> Option<u64> {
        self.last_index
    }

    /// Records dropped because their sample was incomplete when a newer one started.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Records refused, by reason.
    pub fn rejected(&self) -> Rejected {
        self.rejected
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
        let d = record_digest(time_ns, &[current]);
        if !self.in_sequence(Channel::Current, index, d, now_ns) || !self.slot(index, time_ns) {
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
        let d = record_digest(time_ns, &[position, velocity]);
        if !self.in_sequence(Channel::Encoder, index, d, now_ns) || !self.slot(index, time_ns) {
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

    /// Whether a record continues its channel's own sequence (judged once the run has
    /// started; before, the first complete sample seeds both sequences). Refusals are
    /// counted by reason.
    fn in_sequence(&mut self, channel: Channel, index: u64, digest: u64, now_ns: u64) -> bool {
        if self.last_index.is_none() {
            return true;
        }
        let seq = match channel {
            Channel::Current => &mut self.current_seq,
            Channel::Encoder => &mut self.encoder_seq,
        };
        match seq.judge(index, digest, now_ns) {
            Judgement::Accept { .. } => true,
            Judgement::Ahead => {
                self.rejected.implausible_index += 1;
                false
            }
            Judgement::Late | Judgement::Behind => {
                self.rejected.stale += 1;
                false
            }
            Judgement::Duplicate => {
                self.rejected.duplicate += 1;
                false
            }
            Judgement::Conflict => {
                self.rejected.conflicting += 1;
                false
            }
        }
    }

    /// The clock ticked: check the watchdog (and, before the first sample, the wait for
    /// the rig). Returns the stop reason when it fires.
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
            } else if let Some((since, wait)) = self.waiting {
                let silent = now_ns.saturating_sub(since);
                if silent > wait {
                    self.stopped = Some(StopReason::Watchdog {
                        last_index: None,
                        silent_ns: silent,
                    });
                }
            }
        }
        self.stopped.as_ref()
    }

    /// Place a record of sample `index`: true when it belongs to the sample being
    /// assembled (a newer index starts a new one, dropping an incomplete older one; before
    /// the first step any other index does); false, counted, when it is stale or
    /// implausible.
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
        if index == self.pending.index && !fresh {
            return true;
        }
        if fresh || index > self.pending.index || self.last_index.is_none() {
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
        let sample = ActuatorSample {
            index,
            time_ns: self.pending.time_ns,
            current,
            position,
            velocity,
        };
        if self.last_index.is_none() {
            // The first sample: it seeds both channels' sequences, and a law starting on
            // a later sample than 0 restarts at its position (docs/method.md §8).
            let t = sample.time_ns;
            self.current_seq
                .judge(index, record_digest(t, &[current]), now_ns);
            self.encoder_seq
                .judge(index, record_digest(t, &[position, velocity]), now_ns);
            self.law.begin(&sample);
            self.waiting = None;
        }
        self.last_index = Some(index);
        self.last_sample_ns = Some(now_ns);
        if self.stopped.is_some() {
            return Some(self.zero(sample));
        }
        let law = self.law.step(&sample, self.current_limit);
        self.steps += 1;
        if let Some(what) = self.diverged(position) {
            self.stopped = Some(StopReason::Divergence { index, what });
            return Some(self.zero(sample));
        }
        Some(ControlStep {
            index,
            time_ns: sample.time_ns,
            sample,
            law,
            stopped: false,
        })
    }

    fn zero(&self, sample: ActuatorSample) -> ControlStep {
        ControlStep {
            index: sample.index,
            time_ns: sample.time_ns,
            sample,
            law: LawStep {
                command: 0.0,
                saturated: false,
                pipeline: None,
                target: self.law.pipeline().map_or(f64::NAN, |p| p.target()),
                new_target: None,
            },
            stopped: true,
        }
    }

    /// A pipeline law's estimate out of its bounds (docs/method.md §8): a position or
    /// velocity beyond the limits, non-finite, or an encoder innovation beyond its bound.
    fn diverged(&self, position: f64) -> Option<String> {
        let est = self.law.estimate()?;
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
        let innovation = (est.first()? - position).abs();
        if innovation > self.limits.max_innovation {
            return Some(format!(
                "encoder innovation |x̂0 − x0| = {innovation:e} m beyond {:e} m",
                self.limits.max_innovation
            ));
        }
        None
    }
}

#[derive(Debug, Clone, Copy)]
enum Channel {
    Current,
    Encoder,
}

/// The digest of one record's sample time and values (repeats and conflicts tell apart by
/// it).
fn record_digest(time_ns: u64, values: &[f64]) -> u64 {
    let mut bytes = [0u8; 24];
    bytes[..8].copy_from_slice(&time_ns.to_le_bytes());
    for (chunk, v) in bytes[8..].chunks_exact_mut(8).zip(values) {
        chunk.copy_from_slice(&v.to_bits().to_le_bytes());
    }
    digest(&bytes[..8 + 8 * values.len().min(2)])
}
