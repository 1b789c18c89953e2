//! The lab node: the one closed loop over zenoh, for `flexlab control` and
//! `flexlab experiment` alike. The two differ only in what they subscribe to and log
//! ([`LabRole`]); the law is an [`ExperimentLaw`] (a designed pipeline with its set-points,
//! or the PD loop with excitation of the identification runs), stepped by the I/O-free
//! [`ControlSession`] of `flexlab-pipeline`.
//!
//! - **Received records.** Every actuator record goes through [`ControlSession`]'s gate
//!   (non-finite, stale, an index jump beyond [`SafetyLimits::max_index_jump`], further
//!   ahead than the time since its channel's last record allows, a repeat, a conflicting
//!   copy) and is counted in [`LabReport::rejected`] by reason when refused; records that do
//!   not decode are counted in [`LabReport::undecodable`]; [`LabReport::received`] counts
//!   what arrived per key.
//! - **Each complete sample** steps the law and publishes the command on
//!   `…/command/current` (reliable, `CongestionControl::Block`) first, then the estimate on
//!   `…/controller/estimate` (pipeline laws), then logs (see [`frames`]). Set-point changes
//!   take effect by sample time and are `target` events.
//! - **Safety.** The laws saturate the current; the watchdog (no complete actuator sample
//!   for [`SafetyLimits::watchdog_ns`], armed at the first sample; before it, at most
//!   [`LabOptions::wait_rig`]) and the divergence check of a pipeline law's estimate stop
//!   the run. Every stop — completed, watchdog, divergence, interrupted, a transport or log
//!   fault — publishes a zero command for the next sample and a `stop` event on `…/events`,
//!   logs the event, and is reported as a [`StopReason`] with its exit status
//!   ([`StopReason::exit_code`]: 0/1/3/4/130). If the loop unwinds (a panic) a guard
//!   publishes the zero command and a `stop` event on the way out. A real drive must still
//!   have its own command watchdog (`docs/bridge.md`): a process killed outright sends
//!   nothing.
//! - **Presence.** A controller holds a liveliness token
//!   `flexlab/<rig-id>/alive/controller/<session id>` while it runs
//!   (`flexlab_schemas::presence`), so a rig can wait for it by name.
//!
//! The only clock read for the loop's decisions is the monotonic one the caller passes in
//! (`clock`, ns): the receive time of each record, fed to the session.

mod frames;
mod receive;
pub mod rig_query;

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use flexlab_model::ActuatorSample;
use flexlab_pipeline::control::{ControlSession, ControlStep, Rejected, SafetyLimits, StopReason};
use flexlab_pipeline::experiment::events::{
    control_start_detail, safety_stop_detail, start_detail, stop_detail, target_detail,
};
use flexlab_pipeline::experiment::law::ExperimentLaw;
use flexlab_pipeline::experiment::plan::{ExperimentOptions, RunSummary};
use flexlab_pipeline::sink::{ControlSink, EventSink, ExperimentSink, LabSink};
use flexlab_pipeline::PipelineOutput;
use flexlab_schemas::{
    presence::{participant_token, Role},
    validate_rig_id, ControllerEstimate, CurrentCommand, SessionEvent, Topic,
};
use prost::Message;
use zenoh::pubsub::Publisher;
use zenoh::{Session, Wait};

use crate::error::NodeError;
use crate::net::{publisher, put};
use crate::safe_stop::SafeStop;
use frames::{Frames, AUX_GRACE};
use receive::{decode, Inbox, Received, Record};
pub use rig_query::query_rig;

/// What a lab node run is: what it subscribes to, logs and announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LabRole {
    /// `flexlab control`: the actuator keys only — the controller never reads the ground
    /// truth — and a liveliness token naming it; it logs what it saw.
    Controller,
    /// `flexlab experiment`: the actuator keys and the auxiliary encoders, logged with each
    /// sample as its frame (the ground truth the figures are judged on).
    Experiment,
}

/// What the lab node does.
#[derive(Debug, Clone)]
pub struct LabOptions {
    /// The rig (`flexlab/<rig-id>/…`).
    pub rig_id: String,
    /// Controller or experiment.
    pub role: LabRole,
    /// The run's name: the controller (`lqr`, `lqr-finite`, `pid`) or the experiment
    /// (`actuator`, `regulate`, …); the estimates' mode and the events' name.
    pub name: String,
    /// Watchdog, divergence and index limits.
    pub limits: SafetyLimits,
    /// The rig's current limit (A): a PD command at or beyond it is flagged saturated.
    pub current_limit: f64,
    /// Stop (completed) after this many stepped samples (`None`: until stopped).
    pub samples: Option<u64>,
    /// How long to wait for the rig's first sample before giving up (a watchdog stop).
    pub wait_rig: Duration,
    /// Receive queue between zenoh and the loop (messages).
    pub queue: usize,
    /// Wait for the next message by polling the queue (yielding between polls) instead of
    /// sleeping on it: the loop no longer pays a thread wake-up per sample (on the 2-vCPU
    /// development VM the median sample → command latency went from ≈ 230 µs to ≈ 120 µs),
    /// at the price of a busy core. What a lab PC with a core set aside for the loop would
    /// use.
    pub busy_poll: bool,
}

impl LabOptions {
    /// A controller on rig `rig_id`: default limits (5 ms watchdog), until stopped, 30 s for
    /// the rig to appear.
    pub fn controller(rig_id: impl Into<String>, name: impl Into<String>) -> Self {
        Self {
            rig_id: rig_id.into(),
            role: LabRole::Controller,
            name: name.into(),
            limits: SafetyLimits::default(),
            current_limit: f64::INFINITY,
            samples: None,
            wait_rig: Duration::from_secs(30),
            queue: 1 << 14,
            busy_poll: false,
        }
    }

    /// An experiment as its plan's options say: its samples, the rig's first sample within
    /// `wait_rig`, a watchdog of `silence` after it.
    pub fn experiment(opts: &ExperimentOptions) -> Self {
        Self {
            rig_id: opts.rig_id.clone(),
            role: LabRole::Experiment,
            name: opts.name.clone(),
            limits: SafetyLimits {
                watchdog_ns: u64::try_from(opts.silence.as_nanos()).unwrap_or(u64::MAX),
                ..SafetyLimits::default()
            },
            current_limit: opts.current_limit,
            samples: Some(opts.samples),
            wait_rig: opts.wait_rig,
            queue: 1 << 14,
            busy_poll: false,
        }
    }
}

/// What a lab node run did: what it drove and logged, and what the network delivered.
#[derive(Debug, Clone, PartialEq)]
pub struct LabReport {
    /// Why it stopped.
    pub stop: StopReason,
    /// Samples driven and frames logged (what an in-process run reports too).
    pub run: RunSummary,
    /// Records received, per key.
    pub received: BTreeMap<String, u64>,
    /// Records dropped by the session (a sample left incomplete).
    pub dropped: u64,
    /// Records that could not be decoded (or lacked a value).
    pub undecodable: u64,
    /// Actuator records refused, by reason (none reached the law).
    pub rejected: Rejected,
    /// Auxiliary-encoder records refused (not of a sample still to be logged, or a repeat).
    pub aux_rejected: u64,
    /// Set-point changes applied.
    pub target_changes: u64,
    /// The zero command published at the stop: `(index, current)`.
    pub safe_command: Option<(u64, f64)>,
    /// Samples where the measured current differed from the law's command by more than the
    /// pipeline's tolerance, so the state observer took the measurement instead of the
    /// command (docs/method.md §7): a drive limiting below the law, or a lost command.
    pub input_fallbacks: u64,
    /// Wall time of the run (s).
    pub elapsed_s: f64,
}

impl LabReport {
    /// Every refused record: undecodable, actuator records by reason, auxiliary encoders.
    pub fn refused(&self) -> u64 {
        self.undecodable
            .saturating_add(self.rejected.total())
            .saturating_add(self.aux_rejected)
    }
}

impl std::ops::Deref for LabReport {
    type Target = RunSummary;
    fn deref(&self) -> &RunSummary {
        &self.run
    }
}

/// A sink that logs nothing (benchmarks, `flexlab control` without `--record`).
#[derive(Debug, Default)]
pub struct NoSink;

impl ControlSink for NoSink {
    fn sample(
        &mut self,
        _: u64,
        _: &ActuatorSample,
        _: Option<(&PipelineOutput, &[f64])>,
        _: Option<(f64, bool)>,
    ) -> Result<(), String> {
        Ok(())
    }
}

impl ExperimentSink for NoSink {
    fn frame(
        &mut self,
        _: u64,
        _: &flexlab_model::SensorFrame,
        _: Option<(&PipelineOutput, &[f64])>,
        _: (f64, bool),
    ) -> Result<(), String> {
        Ok(())
    }
}

impl EventSink for NoSink {
    fn event(&mut self, _: u64, _: u64, _: u64, _: &str, _: &str) -> Result<(), String> {
        Ok(())
    }
}

/// Nanoseconds since the Unix epoch (the log time of the records).
fn unix_ns() -> u64 {
    crate::record::unix_time_ns()
}

struct Outputs<'a> {
    command: Publisher<'a>,
    estimate: Publisher<'a>,
    events: Publisher<'a>,
}

impl<'a> Outputs<'a> {
    fn open(session: &'a Session, id: &str) -> Result<Self, NodeError> {
        Ok(Self {
            command: publisher(session, Topic::CommandCurrent.key(id))?,
            estimate: publisher(session, Topic::ControllerEstimate.key(id))?,
            events: publisher(session, Topic::Events.key(id))?,
        })
    }
}

/// The loop's state.
struct Lab<'s, 'o, S: LabSink + ?Sized> {
    opts: &'o LabOptions,
    out: &'o Outputs<'s>,
    /// Commands zero if the loop is left without [`Lab::finish`] (a panic unwinding).
    guard: SafeStop<'o, 's>,
    sink: &'o mut S,
    session: ControlSession,
    frames: Frames,
    ts_ns: u64,
    report: LabReport,
}

impl<S: LabSink + ?Sized> Lab<'_, '_, S> {
    fn publish_event(
        &self,
        index: u64,
        time_ns: u64,
        kind: &str,
        detail: &str,
    ) -> Result<(), NodeError> {
        put(
            &self.out.events,
            SessionEvent::new(index, time_ns, kind, detail).encode_to_vec(),
        )
    }

    /// One received message; a sample it completes is answered only while `answering`
    /// (after the stop every record is still judged and counted).
    fn receive(&mut self, m: Received, answering: bool) -> Result<(), NodeError> {
        let key = m.sample.key_expr().as_str();
        *self.report.received.entry(key.to_string()).or_insert(0) += 1;
        let topic = match Topic::from_key(key) {
            Some((rig, t)) if rig == self.opts.rig_id => t,
            _ => return Ok(()),
        };
        let payload = m.sample.payload().to_bytes();
        let record = match decode(topic, &payload) {
            Ok(Some(r)) => r,
            Ok(None) => return Ok(()),
            Err(()) => {
                self.report.undecodable += 1;
                if self.report.undecodable == 1 {
                    tracing::warn!(key, "skipping an undecodable record (counted)");
                }
                return Ok(());
            }
        };
        let step = match record {
            Record::Current {
                index,
                time_ns,
                current,
            } => self.session.on_current(index, time_ns, current, m.at_ns),
            Record::Encoder {
                index,
                time_ns,
                position,
                velocity,
            } => self
                .session
                .on_encoder(index, time_ns, position, velocity, m.at_ns),
            Record::Aux { index, positions } => {
                if !self.frames.aux(self.sink, unix_ns(), index, positions)? {
                    self.report.aux_rejected += 1;
                }
                None
            }
        };
        match step {
            Some(step) if answering => self.answer(step),
            _ => Ok(()),
        }
    }

    /// The `start` event before the first sample's command.
    fn started(&mut self, step: &ControlStep) -> Result<(), NodeError> {
        let (k, t) = (step.index, step.time_ns);
        self.report.run.first_index = Some(k);
        let detail = match self.opts.role {
            LabRole::Experiment => start_detail(&self.opts.name, k),
            LabRole::Controller => control_start_detail(
                &self.opts.name,
                k,
                step.law.target,
                self.opts.limits.watchdog_ns as f64 / 1e6,
            ),
        };
        self.publish_event(k, t, "start", &detail)?;
        self.sink
            .started(unix_ns(), k, t, &detail)
            .map_err(NodeError::Log)
    }

    /// Publish and log one answered sample: the command first (it is what the rig waits
    /// for), then the estimate.
    fn answer(&mut self, step: ControlStep) -> Result<(), NodeError> {
        if self.report.run.first_index.is_none() {
            self.started(&step)?;
        }
        let (k, t) = (step.index, step.time_ns);
        if let Some(r) = step.law.new_target {
            self.report.target_changes += 1;
            self.publish_event(k, t, "target", &target_detail(r))?;
            self.sink
                .target(unix_ns(), k, t, r)
                .map_err(NodeError::Log)?;
        }
        let (u, sat) = (step.law.command, step.law.saturated);
        put(
            &self.out.command,
            CurrentCommand::new(k, t, u, sat).encode_to_vec(),
        )?;
        self.guard.answered(k);
        let run = &mut self.report.run;
        run.last_index = Some(k);
        run.peak_command = run.peak_command.max(u.abs());
        run.saturated += u64::from(sat);
        if !step.stopped {
            run.samples += 1;
        }
        let estimate = self.session.law().estimate();
        let pipeline = step.law.pipeline.as_ref().zip(estimate);
        if let Some((out, est)) = pipeline {
            put(
                &self.out.estimate,
                ControllerEstimate::new(
                    k,
                    t,
                    out.disturbance,
                    out.reaction_force,
                    est.to_vec(),
                    u,
                    self.opts.name.clone(),
                )
                .with_target(step.law.target)
                .encode_to_vec(),
            )?;
        }
        self.frames
            .answered(self.sink, unix_ns(), step.sample, pipeline, (u, sat))
    }

    /// Receive and answer until a stop.
    fn run(
        &mut self,
        inbox: &Inbox,
        stop: &AtomicBool,
        clock: &dyn Fn() -> u64,
    ) -> Result<StopReason, NodeError> {
        // Poll the watchdog several times per timeout (but no faster than every 100 µs).
        let tick =
            Duration::from_nanos((self.opts.limits.watchdog_ns / 5).clamp(100_000, 1_000_000));
        loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(StopReason::Interrupted);
            }
            if let Some(m) = inbox.next(tick, self.opts.busy_poll)? {
                self.receive(m, true)?;
                if let Some(r) = self.session.stopped() {
                    return Ok(r.clone());
                }
                let steps = self.session.steps();
                if self.opts.samples.is_some_and(|n| steps >= n) {
                    return Ok(StopReason::Completed { samples: steps });
                }
            }
            if let Some(r) = self.session.on_tick(clock()) {
                return Ok(r.clone());
            }
            self.frames.write_ready(self.sink, unix_ns(), false)?;
        }
    }

    /// The sample a stop commands zero for: after the last one answered (the divergence
    /// stop answered its own sample with zero already).
    fn next_index(&self, reason: &StopReason) -> u64 {
        match (reason, self.report.run.last_index) {
            (StopReason::Divergence { index, .. }, _) => *index,
            (_, Some(k)) => k.saturating_add(1),
            (_, None) => self.report.run.first_index.unwrap_or(0),
        }
    }

    /// An experiment that completed waits for the auxiliary encoders of its last samples
    /// (they follow their actuator signals closely), answering nothing more.
    fn await_ground_truth(&mut self, inbox: &Inbox) -> Result<(), NodeError> {
        let since = Instant::now();
        while !self.frames.complete() && since.elapsed() < AUX_GRACE + Duration::from_secs(1) {
            if let Some(m) = inbox.next(Duration::from_millis(2), false)? {
                self.receive(m, false)?;
            }
        }
        Ok(())
    }

    /// Stop: zero for the next sample, the frames still waiting, the `stop` event, the
    /// report. Every step is attempted even when an earlier one fails (the first error is
    /// returned).
    fn finish(&mut self, reason: StopReason, inbox: &Inbox) -> Result<(), NodeError> {
        self.guard.disarm();
        self.session.stop(reason.clone());
        let reason = self.session.stopped().cloned().unwrap_or(reason);
        let next = self.next_index(&reason);
        let time_ns = next.saturating_mul(self.ts_ns);
        // A divergence stop already answered its sample with zero.
        let zero = if matches!(reason, StopReason::Divergence { .. }) {
            Ok(())
        } else {
            put(
                &self.out.command,
                CurrentCommand::new(next, time_ns, 0.0, false).encode_to_vec(),
            )
        };
        self.report.safe_command = Some((next, 0.0));
        let completed = matches!(reason, StopReason::Completed { .. });
        let gathered = if completed && self.opts.role == LabRole::Experiment {
            self.await_ground_truth(inbox)
        } else {
            Ok(())
        };
        let logged = self.frames.write_ready(self.sink, unix_ns(), true);
        let detail = match self.opts.role {
            LabRole::Experiment if completed => {
                stop_detail(&self.opts.name, self.report.run.samples, next)
            }
            _ => safety_stop_detail(&reason, next),
        };
        let event = self
            .publish_event(next, time_ns, "stop", &detail)
            .and_then(|()| {
                self.sink
                    .stopped(unix_ns(), next, time_ns, &detail)
                    .map_err(NodeError::Log)
            });
        // The counts are the session's, read once here (not kept up to date per record).
        self.report.dropped = self.session.dropped();
        self.report.rejected = self.session.rejected();
        self.report.input_fallbacks = self.session.pipeline().map_or(0, |p| p.input_fallbacks());
        self.report.run.frames_logged = self.frames.logged;
        self.report.run.frames_with_aux = self.frames.with_aux;
        self.report.stop = reason;
        zero.and(gathered).and(logged).and(event)
    }
}

/// Run `law` in the loop of rig `opts.rig_id` until a stop.
///
/// `clock` is a monotonic clock (ns); `stop` is set by the operator (SIGINT/SIGTERM) and
/// ends the run as [`StopReason::Interrupted`]. The sample period is the law's. Errors are
/// transport or log failures (the safe stop was attempted before they are returned); every
/// control outcome — including the safety stops — is an `Ok` report.
pub fn run_lab<S, C>(
    session: &Session,
    opts: &LabOptions,
    law: impl Into<ExperimentLaw>,
    sink: &mut S,
    stop: &AtomicBool,
    clock: C,
) -> Result<LabReport, NodeError>
where
    S: LabSink + ?Sized,
    C: Fn() -> u64 + Send + Sync + 'static,
{
    validate_rig_id(&opts.rig_id).map_err(|e| NodeError::Invalid(e.to_string()))?;
    let id = opts.rig_id.as_str();
    let law = law.into();
    let ts_ns = (law.ts() * 1e9).round() as u64;
    let out = Outputs::open(session, id)?;
    let clock = Arc::new(clock);
    let ground_truth = opts.role == LabRole::Experiment;
    let inbox = Inbox::open(session, id, ground_truth, opts.queue, clock.clone())?;
    let _token = match opts.role {
        LabRole::Controller => {
            let key = participant_token(id, Role::Controller, &session.zid().to_string())
                .map_err(|e| NodeError::Invalid(e.to_string()))?;
            let token = session
                .liveliness()
                .declare_token(key.clone())
                .wait()
                .map_err(|e| NodeError::zenoh(format!("declaring the token {key}"), e))?;
            Some(token)
        }
        LabRole::Experiment => None,
    };
    let wall = Instant::now();
    let now = clock();
    let wait_ns = u64::try_from(opts.wait_rig.as_nanos()).unwrap_or(u64::MAX);
    let mut lab = Lab {
        opts,
        out: &out,
        guard: SafeStop::new(&out.command, &out.events, ts_ns),
        sink,
        session: ControlSession::new(law, opts.limits, now)
            .waiting_for_the_rig(now, wait_ns)
            .with_current_limit(opts.current_limit),
        frames: Frames::new(ground_truth),
        ts_ns,
        report: LabReport {
            stop: StopReason::Interrupted,
            run: RunSummary::default(),
            received: BTreeMap::new(),
            dropped: 0,
            undecodable: 0,
            rejected: Rejected::default(),
            aux_rejected: 0,
            target_changes: 0,
            safe_command: None,
            input_fallbacks: 0,
            elapsed_s: 0.0,
        },
    };
    // Every way out of the loop goes through the safe stop: an error ends the run as a
    // fault (zero command, stop event) before it is returned.
    let ran = lab.run(&inbox, stop, &*clock);
    let finished = match ran {
        Ok(reason) => lab.finish(reason, &inbox),
        Err(e) => {
            if let Err(stop_error) = lab.finish(
                StopReason::Fault {
                    what: e.to_string(),
                },
                &inbox,
            ) {
                tracing::error!("the safe stop after `{e}` failed too: {stop_error}");
            }
            Err(e)
        }
    };
    let mut report = lab.report;
    inbox.close(&mut report.received);
    finished?;
    report.elapsed_s = wall.elapsed().as_secs_f64();
    Ok(report)
}
