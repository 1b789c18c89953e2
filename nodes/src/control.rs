//! Online sensorless control over zenoh (`flexlab control`): the transport around
//! the I/O-free [`ControlSession`] of `flexlab-pipeline`.
//!
//! - Subscribes to `flexlab/<rig-id>/actuator/**` **only** (measured current and actuator
//!   encoder). The auxiliary encoders are never subscribed to: the controller cannot read
//!   the ground truth. [`ControlReport::received`] counts what arrived per key.
//! - Each complete sample runs one pipeline step (disturbance observer, reaction-force
//!   observer, state observer, control law: the code replay runs) and publishes the command
//!   on `…/command/current` (reliable, `CongestionControl::Block`) first, then the estimate
//!   on `…/controller/estimate`, then hands both to the [`ControlSink`] (the session log).
//! - Set-points: a [`TargetSchedule`] (one set-point, or a sequence of `(time, target)`),
//!   applied by sample time before the sample is stepped; each change is an event.
//! - Safety: the laws saturate the current; the watchdog (no complete actuator sample for
//!   [`SafetyLimits::watchdog_ns`], armed at the first sample; before it, at most
//!   [`ControlOptions::wait_rig`]) and the divergence check stop the session. Every stop —
//!   completed, watchdog, divergence, interrupted — publishes a zero command for the next
//!   sample, a [`SessionEvent`] `stop` on `…/events` (reason and exit status in the detail)
//!   and the same event to the sink; [`StopReason::exit_code`] gives 0/3/4/130.
//! - The safe stop is a guard, not a hope: a transport or log error ends the session as
//!   [`StopReason::Fault`] through the same stop (zero command, `stop` event) before the
//!   error is returned, and if the loop unwinds (a panic) the loop's `Drop` publishes the
//!   zero command and a `stop` event (`reason=panic`) on the way out. A real drive must
//!   still have its own command watchdog (`docs/bridge.md`): a process killed outright
//!   sends nothing.
//! - Hostile input: every record goes through [`ControlSession`]'s checks (stale,
//!   implausible index jump, non-finite values, a second publisher on the same key) and is
//!   counted in [`ControlReport::rejected`] when refused; a record's sample time moves the
//!   set-point only when its index is plausible; index and time arithmetic saturates.
//! - Presence: the controller holds a liveliness token
//!   `flexlab/<rig-id>/alive/controller/<session id>` while it runs
//!   (`flexlab_schemas::presence`), so a rig can wait for it by name.
//!
//! The only clock read here is the monotonic one the caller passes in (`clock`, ns): the
//! receive time of each record, fed to the session; the session itself reads no clock.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, TryRecvError};
use std::sync::Arc;
use std::time::Duration;

use flexlab_model::ActuatorSample;
use flexlab_pipeline::control::{ControlSession, ControlStep, Rejected, SafetyLimits, StopReason};
use flexlab_pipeline::experiment::schedule::TargetSchedule;
use flexlab_pipeline::sink::{ControlSink, EventSink};
use flexlab_pipeline::{Pipeline, PipelineOutput};
use flexlab_schemas::{
    actuator_wildcard,
    presence::{participant_token, Role},
    validate_rig_id, ActuatorEncoder, ControllerEstimate, CurrentCommand, MotorCurrent, Topic,
};
use prost::Message;
use zenoh::pubsub::Publisher;
use zenoh::{Session, Wait};

use crate::error::NodeError;
use crate::net::{publisher, put};
use crate::safe_stop::SafeStop;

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

impl EventSink for NoSink {
    fn event(&mut self, _: u64, _: u64, _: u64, _: &str, _: &str) -> Result<(), String> {
        Ok(())
    }
}

/// What the control loop does.
#[derive(Debug, Clone)]
pub struct ControlOptions {
    /// The rig (`flexlab/<rig-id>/…`).
    pub rig_id: String,
    /// Watchdog and divergence limits.
    pub limits: SafetyLimits,
    /// Stop (completed) after this many stepped samples (`None`: until stopped).
    pub samples: Option<u64>,
    /// How long to wait for the rig's first sample before giving up (watchdog stop).
    pub wait_rig: Duration,
    /// Mode string of the estimate messages (`lqr`, `lqr-finite`, `pid`).
    pub mode: String,
    /// Set-points.
    pub targets: TargetSchedule,
    /// Receive queue between zenoh and the loop (messages).
    pub queue: usize,
    /// Wait for the next actuator message by polling the queue (yielding between polls)
    /// instead of sleeping on it: the loop no longer pays a thread wake-up per sample (on
    /// the 2-vCPU development VM the median sample → command latency went from ≈ 230 µs to
    /// ≈ 120 µs), at the price of a busy core. What a lab PC with a core set aside for the
    /// loop would use.
    pub busy_poll: bool,
}

impl ControlOptions {
    /// Defaults: default limits (5 ms watchdog), until stopped, 30 s for the rig to appear.
    pub fn new(rig_id: impl Into<String>, targets: TargetSchedule) -> Self {
        Self {
            rig_id: rig_id.into(),
            limits: SafetyLimits::default(),
            samples: None,
            wait_rig: Duration::from_secs(30),
            mode: "lqr".into(),
            targets,
            queue: 1 << 14,
            busy_poll: false,
        }
    }
}

/// What the control loop did.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlReport {
    /// Why it stopped.
    pub stop: StopReason,
    /// Samples stepped by the pipeline.
    pub steps: u64,
    /// First and last sample index answered.
    pub first_index: Option<u64>,
    pub last_index: Option<u64>,
    /// Records received, per key (only `…/actuator/*` keys can appear).
    pub received: BTreeMap<String, u64>,
    /// Records dropped by the session (a sample left incomplete).
    pub dropped: u64,
    /// Records that could not be decoded (or lacked a value).
    pub undecodable: u64,
    /// Records refused by the session, by reason (none reached the pipeline).
    pub rejected: Rejected,
    /// Largest |command| published (A).
    pub peak_command: f64,
    /// Commands clipped at the current limit.
    pub saturated: u64,
    /// Set-point changes applied.
    pub target_changes: u64,
    /// The zero command published at the stop: `(index, current)`.
    pub safe_command: Option<(u64, f64)>,
    /// Samples where the measured current differed from the law's command by more than the
    /// pipeline's tolerance, so the state observer took the measurement instead of the
    /// command (docs/method.md §7): a drive limiting below the law, or a lost command.
    pub input_fallbacks: u64,
}

struct Received {
    at_ns: u64,
    sample: zenoh::sample::Sample,
}

struct Outputs<'a> {
    command: Publisher<'a>,
    estimate: Publisher<'a>,
    events: Publisher<'a>,
}

/// Nanoseconds since the Unix epoch (the log time of the records).
fn unix_ns() -> u64 {
    crate::record::unix_time_ns()
}

/// The loop's state: the session (created at the first complete sample), the latest
/// measurement per signal, and the pre-start pairing.
struct Loop<'s, 'o, S: ControlSink + ?Sized> {
    opts: &'o ControlOptions,
    out: &'o Outputs<'s>,
    /// Commands zero if the loop is left without [`Loop::finish`] (a panic unwinding).
    guard: SafeStop<'o, 's>,
    sink: &'o mut S,
    pipeline: Option<Pipeline>,
    session: Option<ControlSession>,
    ts_ns: u64,
    target: f64,
    /// Latest current and encoder records `(index, time, values)`.
    current: Option<(u64, u64, f64)>,
    encoder: Option<(u64, u64, f64, f64)>,
    report: ControlReport,
    /// Records refused before the session started (non-finite first samples).
    before_start: Rejected,
}

impl<S: ControlSink + ?Sized> Loop<'_, '_, S> {
    fn log_err(e: String) -> NodeError {
        NodeError::Log(e)
    }

    fn event(
        &mut self,
        index: u64,
        time_ns: u64,
        kind: &str,
        detail: &str,
    ) -> Result<(), NodeError> {
        crate::net::put_event(&self.out.events, index, time_ns, kind, detail)?;
        self.sink
            .event(unix_ns(), index, time_ns, kind, detail)
            .map_err(Self::log_err)
    }

    /// The sample a stop commands zero for: after the last one answered (the divergence
    /// stop answered its own sample with zero already).
    fn next_index(&self, divergence_at: Option<u64>) -> u64 {
        match (divergence_at, self.report.last_index) {
            (Some(index), _) => index,
            (None, Some(k)) => k.saturating_add(1),
            (None, None) => self.report.first_index.unwrap_or(0),
        }
    }

    /// Apply the set-point for a record of sample time `time_ns`.
    fn retarget(&mut self, index: u64, time_ns: u64) -> Result<(), NodeError> {
        let r = self.opts.targets.at(time_ns as f64 * 1e-9);
        if r.to_bits() != self.target.to_bits() {
            self.target = r;
            self.report.target_changes += 1;
            if let Some(s) = self.session.as_mut() {
                s.set_target(r);
            } else if let Some(p) = self.pipeline.as_mut() {
                p.set_target(r);
            }
            self.event(index, time_ns, "target", &format!("target={r:e}"))?;
        }
        Ok(())
    }

    /// One decoded record; returns the step if it completed a sample.
    fn record(
        &mut self,
        topic: Topic,
        payload: &[u8],
        now_ns: u64,
    ) -> Result<Option<ControlStep>, NodeError> {
        let (index, time_ns) = match topic {
            Topic::ActuatorCurrent => match MotorCurrent::decode(payload) {
                Ok(m) if m.current.is_some() => {
                    self.current = Some((m.index, m.time_ns, m.current()));
                    (m.index, m.time_ns)
                }
                _ => {
                    self.report.undecodable += 1;
                    return Ok(None);
                }
            },
            Topic::ActuatorEncoder => match ActuatorEncoder::decode(payload) {
                Ok(m) if m.position.is_some() && m.velocity.is_some() => {
                    self.encoder = Some((m.index, m.time_ns, m.position(), m.velocity()));
                    (m.index, m.time_ns)
                }
                _ => {
                    self.report.undecodable += 1;
                    return Ok(None);
                }
            },
            _ => return Ok(None),
        };
        // Only a record that can belong to the run may move the set-point (its sample time
        // picks it); the session refuses and counts the others below.
        if self.session.as_ref().is_none_or(|s| s.plausible(index)) {
            self.retarget(index, time_ns)?;
        }
        if self.session.is_none() {
            // Pre-start: wait for the first sample with both signals, then start the
            // session there (at rest at its encoder position unless it is sample 0 — what
            // replay does with the first frame of a log).
            let (Some((ci, _, _)), Some((ei, _, pos, _))) = (self.current, self.encoder) else {
                return Ok(None);
            };
            if ci != ei {
                return Ok(None);
            }
            let finite = |x: f64| x.is_finite();
            if !(self.current.is_some_and(|c| finite(c.2))
                && self.encoder.is_some_and(|e| finite(e.2) && finite(e.3)))
            {
                // Not a sample to start from: refused like the session refuses it.
                self.before_start.non_finite += 1;
                return Ok(None);
            }
            let Some(mut pipeline) = self.pipeline.take() else {
                return Ok(None);
            };
            if ci != 0 {
                pipeline.restart_at(pos);
            }
            let mut s = ControlSession::new(pipeline, self.opts.limits, now_ns);
            s.set_target(self.target);
            self.session = Some(s);
            self.report.first_index = Some(ci);
            let detail = format!(
                "controller={} first_sample={ci} target={:e} watchdog_ms={}",
                self.opts.mode,
                self.target,
                self.opts.limits.watchdog_ns as f64 / 1e6
            );
            self.event(ci, time_ns, "start", &detail)?;
            let (Some((_, ct, c)), Some((_, _, p, v))) = (self.current, self.encoder) else {
                return Ok(None);
            };
            let s = self.session.as_mut().map(|s| {
                s.on_current(ci, ct, c, now_ns);
                s.on_encoder(ci, ct, p, v, now_ns)
            });
            return Ok(s.flatten());
        }
        let Some(s) = self.session.as_mut() else {
            return Ok(None);
        };
        Ok(match topic {
            Topic::ActuatorCurrent => {
                let (k, t, c) = self.current.unwrap_or_default();
                s.on_current(k, t, c, now_ns)
            }
            _ => {
                let (k, t, p, v) = self.encoder.unwrap_or_default();
                s.on_encoder(k, t, p, v, now_ns)
            }
        })
    }

    /// Publish and log one step.
    fn stepped(&mut self, step: ControlStep) -> Result<(), NodeError> {
        let Some(session) = self.session.as_ref() else {
            return Ok(());
        };
        let (k, t) = (step.index, step.time_ns);
        let sample: ActuatorSample = step.sample;
        let cmd = step.output.command;
        // The command first: it is what the rig waits for.
        put(
            &self.out.command,
            CurrentCommand::new(k, t, cmd.current, cmd.saturated).encode_to_vec(),
        )?;
        self.guard.answered(k);
        self.report.last_index = Some(k);
        self.report.peak_command = self.report.peak_command.max(cmd.current.abs());
        if cmd.saturated {
            self.report.saturated += 1;
        }
        let stopped_here = session.stopped().is_some();
        let est = session.pipeline().estimate();
        if stopped_here {
            // A safety stop answered this sample with zero: the pipeline's own output is
            // not what was applied, so only the measurement goes to the log (replay then
            // has nothing to compare at this sample); the stop event says the rest.
            self.sink
                .sample(unix_ns(), &sample, None, None)
                .map_err(Self::log_err)?;
            return Ok(());
        }
        let out = step.output;
        put(
            &self.out.estimate,
            ControllerEstimate::new(
                k,
                t,
                out.disturbance,
                out.reaction_force,
                est.to_vec(),
                cmd.current,
                self.opts.mode.clone(),
            )
            .with_target(self.target)
            .encode_to_vec(),
        )?;
        self.sink
            .sample(
                unix_ns(),
                &sample,
                Some((&out, est)),
                Some((cmd.current, cmd.saturated)),
            )
            .map_err(Self::log_err)
    }

    /// Stop: zero for the next sample, the event, the report. Runs once; every step is
    /// attempted even when an earlier one fails (the first error is returned).
    fn finish(&mut self, reason: StopReason) -> Result<(), NodeError> {
        self.guard.disarm();
        if let Some(s) = self.session.as_mut() {
            s.stop(reason.clone());
        }
        let reason = self
            .session
            .as_ref()
            .and_then(|s| s.stopped().cloned())
            .unwrap_or(reason);
        // A divergence stop already answered its sample with zero; every other stop
        // commands zero for the sample after the last one answered.
        let divergence_at = match &reason {
            StopReason::Divergence { index, .. } => Some(*index),
            _ => None,
        };
        let next = self.next_index(divergence_at);
        let time_ns = next.saturating_mul(self.ts_ns);
        let zero = if divergence_at.is_none() {
            put(
                &self.out.command,
                CurrentCommand::new(next, time_ns, 0.0, false).encode_to_vec(),
            )
        } else {
            Ok(())
        };
        self.report.safe_command = Some((next, 0.0));
        let kind = match reason {
            StopReason::Completed { .. } => "completed",
            StopReason::Watchdog { .. } => "watchdog",
            StopReason::Divergence { .. } => "divergence",
            StopReason::Interrupted => "interrupted",
            StopReason::Fault { .. } => "fault",
        };
        let detail = format!(
            "reason={kind} exit={} commanded 0 A from sample {next}: {reason}",
            reason.exit_code()
        );
        let event = self.event(next, time_ns, "stop", &detail);
        // The counts are the session's, read once here (not kept up to date per record).
        let during = self.session.as_ref().map(|s| {
            self.report.steps = s.steps();
            self.report.dropped = s.dropped();
            self.report.input_fallbacks = s.pipeline().input_fallbacks();
            s.rejected()
        });
        self.report.rejected = self.before_start.plus(during.unwrap_or_default());
        self.report.stop = reason;
        zero.and(event)
    }
}

/// [`Receiver::recv_timeout`] by polling: try, yield the core (a same-priority thread —
/// zenoh's receiver under `SCHED_FIFO` — gets to run), try again, until `timeout`.
fn poll_queue<T>(rx: &Receiver<T>, timeout: Duration) -> Result<T, RecvTimeoutError> {
    let start = std::time::Instant::now();
    loop {
        match rx.try_recv() {
            Ok(m) => return Ok(m),
            Err(TryRecvError::Disconnected) => return Err(RecvTimeoutError::Disconnected),
            Err(TryRecvError::Empty) => {
                if start.elapsed() >= timeout {
                    return Err(RecvTimeoutError::Timeout);
                }
                std::thread::yield_now();
            }
        }
    }
}

/// Run `pipeline` in the loop of rig `opts.rig_id` until a stop.
///
/// `clock` is a monotonic clock (ns); `stop` is set by the operator (SIGINT/SIGTERM) and
/// ends the session as [`StopReason::Interrupted`]. The sample period comes from the
/// pipeline. Errors are transport or log failures; every control outcome — including the
/// safety stops — is an `Ok` report.
pub fn run_control<S, C>(
    session: &Session,
    opts: &ControlOptions,
    pipeline: Pipeline,
    sink: &mut S,
    stop: &AtomicBool,
    clock: C,
) -> Result<ControlReport, NodeError>
where
    S: ControlSink + ?Sized,
    C: Fn() -> u64 + Send + Sync + 'static,
{
    validate_rig_id(&opts.rig_id).map_err(|e| NodeError::Invalid(e.to_string()))?;
    let id = opts.rig_id.as_str();
    let ts_ns = (pipeline.ts() * 1e9).round() as u64;
    let out = Outputs {
        command: publisher(session, Topic::CommandCurrent.key(id))?,
        estimate: publisher(session, Topic::ControllerEstimate.key(id))?,
        events: publisher(session, Topic::Events.key(id))?,
    };
    let (tx, rx) = sync_channel::<Received>(opts.queue.max(1));
    let clock = Arc::new(clock);
    let cb_clock = clock.clone();
    // The actuator keys only: never the auxiliary encoders.
    let wildcard = actuator_wildcard(id);
    let subscriber = session
        .declare_subscriber(wildcard.clone())
        .callback(move |sample| {
            let at_ns = cb_clock();
            // Blocks when full (back-pressure); fails only after the loop has ended.
            let _ = tx.send(Received { at_ns, sample });
        })
        .wait()
        .map_err(|e| NodeError::zenoh(format!("subscribing to {wildcard}"), e))?;

    // Presence: the rig (or an operator) can see this controller by name.
    let token_key = participant_token(id, Role::Controller, &session.zid().to_string())
        .map_err(|e| NodeError::Invalid(e.to_string()))?;
    let _token = session
        .liveliness()
        .declare_token(token_key.clone())
        .wait()
        .map_err(|e| NodeError::zenoh(format!("declaring the token {token_key}"), e))?;

    let target = opts.targets.start();
    let mut pipeline = pipeline;
    pipeline.set_target(target);
    let guard = SafeStop::new(&out.command, &out.events, ts_ns);
    let mut lp = Loop {
        opts,
        out: &out,
        guard,
        sink,
        pipeline: Some(pipeline),
        session: None,
        ts_ns,
        target,
        current: None,
        encoder: None,
        report: ControlReport {
            stop: StopReason::Interrupted,
            steps: 0,
            first_index: None,
            last_index: None,
            received: BTreeMap::new(),
            dropped: 0,
            undecodable: 0,
            rejected: Rejected::default(),
            peak_command: 0.0,
            saturated: 0,
            target_changes: 0,
            safe_command: None,
            input_fallbacks: 0,
        },
        before_start: Rejected::default(),
    };
    // Poll the watchdog several times per timeout (but no faster than every 100 µs).
    let tick = Duration::from_nanos((opts.limits.watchdog_ns / 5).clamp(100_000, 1_000_000));
    let started = clock();
    let wait_rig_ns = opts.wait_rig.as_nanos() as u64;
    let mut run = || -> Result<StopReason, NodeError> {
        Ok(loop {
            if stop.load(Ordering::Relaxed) {
                break StopReason::Interrupted;
            }
            let received = if opts.busy_poll {
                poll_queue(&rx, tick)
            } else {
                rx.recv_timeout(tick)
            };
            let msg = match received {
                Ok(m) => Some(m),
                Err(RecvTimeoutError::Timeout) => None,
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(NodeError::Invalid("the actuator subscriber closed".into()))
                }
            };
            if let Some(m) = msg {
                let key = m.sample.key_expr().as_str();
                *lp.report.received.entry(key.to_string()).or_insert(0) += 1;
                let topic = match Topic::from_key(key) {
                    Some((rig, t)) if rig == id => t,
                    _ => continue,
                };
                let payload = m.sample.payload().to_bytes();
                if let Some(step) = lp.record(topic, &payload, m.at_ns)? {
                    lp.stepped(step)?;
                }
                if let Some(s) = lp.session.as_ref() {
                    if let Some(r) = s.stopped() {
                        break r.clone();
                    }
                    if opts.samples.is_some_and(|n| s.steps() >= n) {
                        break StopReason::Completed { samples: s.steps() };
                    }
                }
            }
            let now = clock();
            match lp.session.as_mut() {
                Some(s) => {
                    if let Some(r) = s.on_tick(now) {
                        break r.clone();
                    }
                }
                None => {
                    if now.saturating_sub(started) > wait_rig_ns {
                        break StopReason::Watchdog {
                            last_index: None,
                            silent_ns: now.saturating_sub(started),
                        };
                    }
                }
            }
        })
    };
    // Every way out of the loop goes through the safe stop: an error ends the session as a
    // fault (zero command, stop event) before it is returned.
    match run() {
        Ok(reason) => lp.finish(reason)?,
        Err(e) => {
            if let Err(stop_error) = lp.finish(StopReason::Fault {
                what: e.to_string(),
            }) {
                tracing::error!("the safe stop after `{e}` failed too: {stop_error}");
            }
            return Err(e);
        }
    }
    // Records still queued are counted, not stepped. Then close the queue (a callback
    // blocked on it returns) and stop receiving.
    while let Ok(m) = rx.try_recv() {
        *lp.report
            .received
            .entry(m.sample.key_expr().as_str().to_string())
            .or_insert(0) += 1;
    }
    drop(rx);
    if let Err(e) = subscriber.undeclare().wait() {
        tracing::warn!("undeclaring the actuator subscriber: {e}");
    }
    Ok(lp.report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polling_the_queue_receives_times_out_and_sees_the_sender_go() {
        let (tx, rx) = sync_channel::<u32>(4);
        let sender = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            tx.send(7).expect("send");
            tx
        });
        // A message that arrives while polling.
        assert_eq!(poll_queue(&rx, Duration::from_secs(10)), Ok(7));
        let tx = sender.join().expect("sender");
        // Nothing sent: a timeout, never before the timeout elapsed.
        let t0 = std::time::Instant::now();
        assert_eq!(
            poll_queue(&rx, Duration::from_millis(30)),
            Err(RecvTimeoutError::Timeout)
        );
        assert!(t0.elapsed() >= Duration::from_millis(30));
        // A message already queued comes back at once, then the sender's end is seen.
        tx.send(8).expect("send");
        drop(tx);
        assert_eq!(poll_queue(&rx, Duration::from_secs(10)), Ok(8));
        assert_eq!(
            poll_queue(&rx, Duration::from_secs(10)),
            Err(RecvTimeoutError::Disconnected)
        );
    }
}
