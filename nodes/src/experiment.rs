//! The scripted lab experiments over zenoh (`flexlab experiment`): the drivers of
//! `flexlab sim` (`flexlab_pipeline::experiment`) and the designed pipelines in the loop of
//! a rig node, recording everything.
//!
//! This is a **lab tool**, not the controller: it subscribes to the actuator keys *and* the
//! auxiliary encoders (`…/aux/encoders`), so its log holds the ground truth the LQR-vs-PID
//! figures are judged on. The command of sample `k` is computed from the actuator signals
//! alone, as soon as both arrived, and published on `…/command/current` (reliable,
//! `CongestionControl::Block`); the auxiliary encoders only go to the log. With a pipeline
//! law the estimate is published on `…/controller/estimate` and logged, so the log can be
//! replayed with `--verify`.
//!
//! [`query_rig`] asks the rig for its configuration and set-up ([`RigSetup`], the JSON
//! attachment of the `…/config` reply) so the caller can refuse a rig set up for another
//! experiment.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, RecvTimeoutError};
use std::time::{Duration, Instant};

use flexlab_model::{ActuatorSample, SensorFrame};
use flexlab_pipeline::experiment::{Driver, PdExcitation};
use flexlab_pipeline::{Pipeline, PipelineOutput};
use flexlab_schemas::{
    actuator_wildcard, validate_rig_id, ActuatorEncoder, AuxEncoders, ControllerEstimate,
    CurrentCommand, MotorCurrent, SessionEvent, Topic,
};
use prost::Message;
use zenoh::{Session, Wait};

use crate::control::{EventSink, TargetSchedule};
use crate::error::NodeError;
use crate::net::{publisher, put};
use crate::node::RigSetup;
use crate::safe_stop::SafeStop;

/// Where an experiment logs (the CLI implements it for the session log).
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
}

/// The sink that writes an experiment or a control run into a self-describing session
/// ([`SessionLog`](flexlab_replay::log::SessionLog)); estimates carry `mode` (the
/// experiment name, or the controller).
pub struct SessionLogSink {
    /// The session being written.
    pub log: flexlab_replay::log::SessionLog,
    /// The estimates' mode (the experiment name).
    pub mode: String,
}

impl EventSink for SessionLogSink {
    fn event(
        &mut self,
        log_ns: u64,
        index: u64,
        time_ns: u64,
        kind: &str,
        detail: &str,
    ) -> Result<(), String> {
        self.log
            .event(log_ns, index, time_ns, kind, detail)
            .map_err(|e| e.to_string())
    }
}

impl ExperimentSink for SessionLogSink {
    fn frame(
        &mut self,
        log_ns: u64,
        frame: &SensorFrame,
        pipeline: Option<(&PipelineOutput, &[f64])>,
        command: (f64, bool),
    ) -> Result<(), String> {
        self.log
            .sample(
                frame,
                log_ns,
                pipeline.map(|(o, e)| (o, e, self.mode.as_str())),
                Some(command),
            )
            .map_err(|e| e.to_string())
    }
}

/// The controller logs what it sees: the actuator signals only (never the auxiliary
/// encoders).
impl crate::control::ControlSink for SessionLogSink {
    fn sample(
        &mut self,
        log_ns: u64,
        sample: &ActuatorSample,
        pipeline: Option<(&PipelineOutput, &[f64])>,
        command: Option<(f64, bool)>,
    ) -> Result<(), String> {
        self.log
            .actuator_sample(
                sample,
                log_ns,
                pipeline.map(|(o, e)| (o, e, self.mode.as_str())),
                command,
            )
            .map_err(|e| e.to_string())
    }
}

/// What computes the commands.
#[derive(Debug)]
pub enum ExperimentLaw {
    /// PD on the actuator encoder plus excitation (identification and validation runs).
    Pd(PdExcitation),
    /// A designed pipeline (sensorless LQR, PID), with its set-points.
    Pipeline {
        /// The pipeline at rest.
        pipeline: Box<Pipeline>,
        /// Set-points over time.
        targets: TargetSchedule,
    },
}

/// What a law computed for one sample.
#[derive(Debug, Clone)]
pub struct LawStep {
    /// Command (A), before the rig's current limit.
    pub command: f64,
    /// Whether the command is at or beyond the current limit.
    pub saturated: bool,
    /// The pipeline's output and state estimate (pipeline laws).
    pub pipeline: Option<(PipelineOutput, Vec<f64>)>,
    /// The set-point in force (pipeline laws; NaN otherwise).
    pub target: f64,
    /// A set-point change taking effect at this sample (logged as a `target` event).
    pub new_target: Option<f64>,
}

impl ExperimentLaw {
    /// Before the first sample `s`: a pipeline starting on a later sample than 0 restarts
    /// at the measured position (what replay does with the first frame of a log).
    pub fn begin(&mut self, s: &ActuatorSample) {
        if let ExperimentLaw::Pipeline { pipeline, .. } = self {
            if s.index != 0 {
                pipeline.restart_at(s.position);
            }
        }
    }

    /// The command for sample `s` (sans-io: the zenoh and in-process runners share it).
    pub fn step(&mut self, s: &ActuatorSample, current_limit: f64) -> LawStep {
        match self {
            ExperimentLaw::Pd(pd) => {
                let u = pd.command(s);
                LawStep {
                    command: u,
                    saturated: u.abs() >= current_limit,
                    pipeline: None,
                    target: f64::NAN,
                    new_target: None,
                }
            }
            ExperimentLaw::Pipeline { pipeline, targets } => {
                let r = targets.at(s.time_ns as f64 * 1e-9);
                let new_target = (r.to_bits() != pipeline.target().to_bits()).then(|| {
                    pipeline.set_target(r);
                    r
                });
                let out = pipeline.step(s);
                LawStep {
                    command: out.command.current,
                    saturated: out.command.saturated,
                    target: pipeline.target(),
                    pipeline: Some((out, pipeline.estimate().to_vec())),
                    new_target,
                }
            }
        }
    }
}

/// The `start` event's detail.
fn start_detail(name: &str, index: u64) -> String {
    format!("experiment={name} first_sample={index}")
}

/// A `target` event's detail (parsed back by the session log and replay).
fn target_detail(r: f64) -> String {
    format!("target={r:e}")
}

/// The `stop` event's detail.
fn stop_detail(name: &str, samples: u64, end: u64) -> String {
    format!("experiment={name} completed samples={samples} commanded 0 A from sample {end}")
}

/// What an experiment run does.
#[derive(Debug, Clone)]
pub struct ExperimentOptions {
    /// The rig.
    pub rig_id: String,
    /// Experiment name (events, estimate mode).
    pub name: String,
    /// Samples to drive.
    pub samples: u64,
    /// Sampling period (s) of the rig.
    pub ts: f64,
    /// Current limit (A): a PD command beyond it is flagged saturated (the rig clips it).
    pub current_limit: f64,
    /// How long to wait for the rig's first sample.
    pub wait_rig: Duration,
    /// After the first sample: the longest silence of the rig before the run fails.
    pub silence: Duration,
}

/// What an experiment run did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExperimentReport {
    /// Samples driven (commands published).
    pub samples: u64,
    /// First and last sample index.
    pub first_index: Option<u64>,
    pub last_index: Option<u64>,
    /// Frames logged, and how many of them had the auxiliary encoders.
    pub frames_logged: u64,
    pub frames_with_aux: u64,
    /// Records received per key.
    pub received: BTreeMap<String, u64>,
    /// Largest |command| (A).
    pub peak_command: f64,
    /// Commands at or beyond the current limit.
    pub saturated: u64,
    /// Records that did not decode, or lacked a value.
    pub undecodable: u64,
    /// Records refused: non-finite values, indexes that cannot belong to the run (at or
    /// below the last driven sample, or more than [`MAX_INDEX_JUMP`] ahead of it), or more
    /// samples waiting than [`MAX_PENDING`].
    pub rejected: u64,
    /// Wall time of the run (s).
    pub elapsed_s: f64,
}

/// Largest forward jump of the sample index accepted after the last driven sample: a
/// record further ahead is a forged or corrupted index, not a sample of the run.
pub const MAX_INDEX_JUMP: u64 = 1000;

/// Most samples waiting to be completed or logged at once (a flood of distinct indexes
/// cannot grow memory without bound).
pub const MAX_PENDING: usize = 1 << 16;

/// Ask rig `rig_id` for its configuration TOML and set-up (`None` when the rig does not
/// announce one), retrying until `timeout`.
pub fn query_rig(
    session: &Session,
    rig_id: &str,
    timeout: Duration,
) -> Result<(String, Option<RigSetup>), NodeError> {
    validate_rig_id(rig_id).map_err(|e| NodeError::Invalid(e.to_string()))?;
    let key = Topic::Config.key(rig_id);
    let deadline = Instant::now() + timeout;
    loop {
        let replies = session
            .get(key.clone())
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(|e| NodeError::zenoh(format!("querying {key}"), e))?;
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                let toml =
                    String::from_utf8(sample.payload().to_bytes().to_vec()).map_err(|_| {
                        NodeError::Decode {
                            key: key.clone(),
                            message: "the configuration is not UTF-8".into(),
                        }
                    })?;
                let setup = sample
                    .attachment()
                    .and_then(|a| serde_json::from_slice::<RigSetup>(&a.to_bytes()).ok());
                return Ok((toml, setup));
            }
        }
        if Instant::now() >= deadline {
            return Err(NodeError::Invalid(format!(
                "rig `{rig_id}` did not answer {key} within {:.1} s (is `flexlab rig --rig-id \
                 {rig_id}` running on the same endpoint?)",
                timeout.as_secs_f64()
            )));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// One decoded record's values.
enum Signal {
    Current(f64),
    Encoder(f64, f64),
    Aux(Vec<f64>),
}

impl Signal {
    /// Whether a measurement's values are finite (the ground truth is not judged here).
    fn is_finite(&self) -> bool {
        match self {
            Signal::Current(c) => c.is_finite(),
            Signal::Encoder(x, v) => x.is_finite() && v.is_finite(),
            Signal::Aux(_) => true,
        }
    }
}

#[derive(Debug, Default)]
struct Pending {
    time_ns: u64,
    current: Option<f64>,
    encoder: Option<(f64, f64)>,
    aux: Option<Vec<f64>>,
    /// Computed: command, saturated, pipeline output and estimate.
    done: Option<Driven>,
    /// When the first of the sample's messages arrived.
    seen: Option<Instant>,
}

/// How long a driven sample waits for its auxiliary encoders before it is logged without
/// them. The aux channel has its own subscriber queue, which can fall well behind the
/// actuator signals on a loaded machine; a count of samples is no bound for that.
const AUX_GRACE: Duration = Duration::from_secs(2);

/// The pending slot of sample `index`, stamped with when its first message arrived.
fn slot(pending: &mut BTreeMap<u64, Pending>, index: u64) -> &mut Pending {
    let p = pending.entry(index).or_default();
    p.seen.get_or_insert_with(Instant::now);
    p
}

/// What was computed for a sample: command, saturated, and the pipeline's output and
/// estimate (pipeline laws).
type Driven = (f64, bool, Option<(PipelineOutput, Vec<f64>)>);

/// Drive rig `opts.rig_id` with `law` for `opts.samples` samples, logging every frame.
pub fn run_experiment<S: ExperimentSink + ?Sized>(
    session: &Session,
    opts: &ExperimentOptions,
    mut law: ExperimentLaw,
    sink: &mut S,
    stop: &AtomicBool,
) -> Result<ExperimentReport, NodeError> {
    validate_rig_id(&opts.rig_id).map_err(|e| NodeError::Invalid(e.to_string()))?;
    let id = opts.rig_id.as_str();
    let ts_ns = (opts.ts * 1e9).round() as u64;
    let command = publisher(session, Topic::CommandCurrent.key(id))?;
    let estimate = publisher(session, Topic::ControllerEstimate.key(id))?;
    let events = publisher(session, Topic::Events.key(id))?;
    // Whatever way this function is left before its own stop (an error, an interruption,
    // a panic), the guard commands 0 A after the last answered sample.
    let mut guard = SafeStop::new(&command, &events, ts_ns);
    let log_err = NodeError::Log;
    let now_ns = crate::record::unix_time_ns;

    let (tx, rx) = sync_channel::<zenoh::sample::Sample>(1 << 14);
    let tx2 = tx.clone();
    // The aux subscriber first: a rig starts once it sees the actuator subscribers, and
    // declarations travel in order, so by then it routes the aux encoders here too.
    let aux = session
        .declare_subscriber(Topic::AuxEncoders.key(id))
        .callback(move |s| {
            let _ = tx2.send(s);
        })
        .wait()
        .map_err(|e| NodeError::zenoh("subscribing to the auxiliary encoders", e))?;
    let actuator = session
        .declare_subscriber(actuator_wildcard(id))
        .callback(move |s| {
            let _ = tx.send(s);
        })
        .wait()
        .map_err(|e| NodeError::zenoh("subscribing to the actuator keys", e))?;

    let mode = opts.name.clone();
    let mut pending: BTreeMap<u64, Pending> = BTreeMap::new();
    let mut report = ExperimentReport::default();
    let mut next_write: Option<u64> = None;
    let t0 = Instant::now();
    let mut last_rx = Instant::now();
    let mut finishing: Option<Instant> = None;

    let write_ready = |pending: &mut BTreeMap<u64, Pending>,
                       report: &mut ExperimentReport,
                       next_write: &mut Option<u64>,
                       force: bool,
                       sink: &mut S|
     -> Result<(), NodeError> {
        while let Some((&k, p)) = pending.iter().next() {
            let complete = p.done.is_some() && p.aux.is_some();
            let stale = p.seen.is_some_and(|t| t.elapsed() > AUX_GRACE);
            if !(complete || force || stale) {
                break;
            }
            let Some(p) = pending.remove(&k) else { break };
            let (Some(c), Some((pos, vel)), Some((u, sat, pipe))) = (p.current, p.encoder, p.done)
            else {
                continue; // incomplete sample: never driven, not logged
            };
            if next_write.is_some_and(|n| k < n) {
                continue;
            }
            *next_write = Some(k.saturating_add(1));
            let has_aux = p.aux.is_some();
            let frame = SensorFrame {
                actuator: ActuatorSample {
                    index: k,
                    time_ns: p.time_ns,
                    current: c,
                    position: pos,
                    velocity: vel,
                },
                aux: p.aux.unwrap_or_default(),
            };
            sink.frame(
                now_ns(),
                &frame,
                pipe.as_ref().map(|(o, e)| (o, e.as_slice())),
                (u, sat),
            )
            .map_err(log_err)?;
            report.frames_logged += 1;
            if has_aux {
                report.frames_with_aux += 1;
            }
        }
        Ok(())
    };

    let mut started = false;
    loop {
        if stop.load(Ordering::Relaxed) {
            guard.because("interrupted");
            return Err(NodeError::Invalid(format!(
                "experiment `{}` interrupted after {} samples",
                opts.name, report.samples
            )));
        }
        if let Some(f) = finishing {
            // The last frames' auxiliary encoders follow their actuator signals closely.
            let all_aux = pending
                .values()
                .all(|p| p.aux.is_some() || p.done.is_none());
            if all_aux || f.elapsed() > AUX_GRACE + Duration::from_secs(1) {
                break;
            }
        }
        let msg = match rx.recv_timeout(Duration::from_millis(2)) {
            Ok(m) => m,
            Err(RecvTimeoutError::Timeout) => {
                let silent = last_rx.elapsed();
                if finishing.is_none() {
                    if !started && silent > opts.wait_rig {
                        return Err(NodeError::Invalid(format!(
                            "no sample from rig `{id}` within {:.1} s",
                            opts.wait_rig.as_secs_f64()
                        )));
                    }
                    if started && silent > opts.silence {
                        return Err(NodeError::Invalid(format!(
                            "rig `{id}` silent for {:.1} s after sample {:?} ({} of {} samples \
                             driven)",
                            silent.as_secs_f64(),
                            report.last_index,
                            report.samples,
                            opts.samples
                        )));
                    }
                }
                continue;
            }
            Err(RecvTimeoutError::Disconnected) => {
                return Err(NodeError::Invalid("the subscribers closed".into()))
            }
        };
        last_rx = Instant::now();
        let key = msg.key_expr().as_str().to_string();
        *report.received.entry(key.clone()).or_insert(0) += 1;
        let Some((rig, topic)) = Topic::from_key(&key) else {
            continue;
        };
        if rig != id {
            continue;
        }
        let payload = msg.payload().to_bytes();
        // Hostile input is counted and skipped, never an error that would end the run:
        // records that do not decode, lack a value, carry a non-finite one, or whose index
        // cannot belong to the run.
        let record = match topic {
            Topic::ActuatorCurrent => MotorCurrent::decode(&*payload)
                .ok()
                .and_then(|m| Some((m.index, m.time_ns, Signal::Current(m.current?)))),
            Topic::ActuatorEncoder => ActuatorEncoder::decode(&*payload).ok().and_then(|m| {
                Some((
                    m.index,
                    m.time_ns,
                    Signal::Encoder(m.position?, m.velocity?),
                ))
            }),
            Topic::AuxEncoders => AuxEncoders::decode(&*payload)
                .ok()
                .map(|m| (m.index, m.time_ns, Signal::Aux(m.positions))),
            _ => continue,
        };
        let Some((index, time_ns, signal)) = record else {
            report.undecodable += 1;
            if report.undecodable == 1 {
                tracing::warn!(key, "skipping an undecodable record (counted)");
            }
            continue;
        };
        let ahead_ok = report
            .last_index
            .is_none_or(|last| index <= last.saturating_add(MAX_INDEX_JUMP));
        let plausible = ahead_ok
            && match (&signal, report.last_index) {
                (Signal::Aux(_), _) => next_write.is_none_or(|n| index >= n),
                (_, Some(last)) => index > last,
                (_, None) => true,
            };
        // A non-finite measurement is never driven (the ground truth is logged as it came).
        if !(plausible && signal.is_finite()) {
            report.rejected += 1;
            continue;
        }
        if pending.len() >= MAX_PENDING && !pending.contains_key(&index) {
            report.rejected += 1;
            continue;
        }
        let p = slot(&mut pending, index);
        match signal {
            Signal::Current(c) => {
                p.time_ns = time_ns;
                p.current = Some(c);
            }
            Signal::Encoder(x, v) => {
                p.time_ns = time_ns;
                p.encoder = Some((x, v));
            }
            Signal::Aux(positions) => {
                p.aux = Some(positions);
                write_ready(&mut pending, &mut report, &mut next_write, false, sink)?;
                continue;
            }
        }
        if finishing.is_some() || next_write.is_some_and(|n| index < n) {
            continue;
        }
        let Some(p) = pending.get_mut(&index) else {
            continue;
        };
        let (Some(c), Some((pos, vel)), None) = (p.current, p.encoder, &p.done) else {
            continue;
        };
        if report.last_index.is_some_and(|l| index <= l) {
            continue;
        }
        let s = ActuatorSample {
            index,
            time_ns: p.time_ns,
            current: c,
            position: pos,
            velocity: vel,
        };
        if !started {
            started = true;
            report.first_index = Some(index);
            law.begin(&s);
            let detail = start_detail(&opts.name, index);
            put(
                &events,
                SessionEvent::new(index, s.time_ns, "start", detail.as_str()).encode_to_vec(),
            )?;
            sink.event(now_ns(), index, s.time_ns, "start", &detail)
                .map_err(log_err)?;
        }
        let step = law.step(&s, opts.current_limit);
        if let Some(r) = step.new_target {
            let detail = target_detail(r);
            put(
                &events,
                SessionEvent::new(index, s.time_ns, "target", detail.as_str()).encode_to_vec(),
            )?;
            sink.event(now_ns(), index, s.time_ns, "target", &detail)
                .map_err(log_err)?;
        }
        let LawStep {
            command: u,
            saturated: sat,
            pipeline: pipe,
            target: target_now,
            ..
        } = step;
        put(
            &command,
            CurrentCommand::new(index, s.time_ns, u, sat).encode_to_vec(),
        )?;
        guard.answered(index);
        if let Some((out, est)) = &pipe {
            put(
                &estimate,
                ControllerEstimate::new(
                    index,
                    s.time_ns,
                    out.disturbance,
                    out.reaction_force,
                    est.clone(),
                    u,
                    mode.clone(),
                )
                .with_target(target_now)
                .encode_to_vec(),
            )?;
        }
        p.done = Some((u, sat, pipe));
        report.samples += 1;
        report.last_index = Some(index);
        report.peak_command = report.peak_command.max(u.abs());
        if sat {
            report.saturated += 1;
        }
        if report.samples >= opts.samples {
            // Hold zero from the next sample on; wait for the last frames' aux encoders.
            let next = index.saturating_add(1);
            put(
                &command,
                CurrentCommand::new(next, next.saturating_mul(ts_ns), 0.0, false).encode_to_vec(),
            )?;
            finishing = Some(Instant::now());
        }
        write_ready(&mut pending, &mut report, &mut next_write, false, sink)?;
    }
    write_ready(&mut pending, &mut report, &mut next_write, true, sink)?;
    let end = report.last_index.map_or(0, |k| k.saturating_add(1));
    let end_ns = end.saturating_mul(ts_ns);
    let detail = stop_detail(&opts.name, report.samples, end);
    put(
        &events,
        SessionEvent::new(end, end_ns, "stop", detail.as_str()).encode_to_vec(),
    )?;
    guard.disarm();
    sink.event(now_ns(), end, end_ns, "stop", &detail)
        .map_err(log_err)?;
    drop(rx);
    for s in [actuator, aux] {
        if let Err(e) = s.undeclare().wait() {
            tracing::warn!("undeclaring a subscriber: {e}");
        }
    }
    report.elapsed_s = t0.elapsed().as_secs_f64();
    Ok(report)
}

/// Run an experiment in-process on `rig` (no transport): the lockstep loop of a rig node
/// and [`run_experiment`] fused, logging exactly what [`run_experiment`] logs from a
/// lockstep `flexlab rig` (same frames, commands, estimates and events, same f64 bits).
/// Log times are `epoch_ns` plus the sample time, so the log is a pure function of the
/// rig, the law and `epoch_ns` (the reference datasets regenerate bit for bit).
pub fn run_local<S: ExperimentSink + ?Sized>(
    rig: &mut flexlab_rig::Rig,
    opts: &ExperimentOptions,
    mut law: ExperimentLaw,
    sink: &mut S,
    epoch_ns: u64,
) -> Result<ExperimentReport, NodeError> {
    let log_err = NodeError::Log;
    let ts_ns = (opts.ts * 1e9).round() as u64;
    let mut report = ExperimentReport::default();
    let mut frame = SensorFrame::default();
    for k in 0..opts.samples {
        let time_ns = k * ts_ns;
        let f = rig.frame();
        frame.actuator = ActuatorSample {
            index: k,
            time_ns,
            ..f.actuator
        };
        frame.aux.clear();
        frame.aux.extend_from_slice(&f.aux);
        let s = frame.actuator;
        let log_ns = epoch_ns + time_ns;
        if k == 0 {
            law.begin(&s);
            report.first_index = Some(k);
            sink.event(log_ns, k, time_ns, "start", &start_detail(&opts.name, k))
                .map_err(log_err)?;
        }
        let step = law.step(&s, opts.current_limit);
        if let Some(r) = step.new_target {
            sink.event(log_ns, k, time_ns, "target", &target_detail(r))
                .map_err(log_err)?;
        }
        sink.frame(
            log_ns,
            &frame,
            step.pipeline.as_ref().map(|(o, e)| (o, e.as_slice())),
            (step.command, step.saturated),
        )
        .map_err(log_err)?;
        report.samples += 1;
        report.frames_logged += 1;
        report.frames_with_aux += 1;
        report.last_index = Some(k);
        report.peak_command = report.peak_command.max(step.command.abs());
        report.saturated += u64::from(step.saturated);
        rig.step(step.command);
    }
    let end = opts.samples;
    sink.event(
        epoch_ns + end * ts_ns,
        end,
        end * ts_ns,
        "stop",
        &stop_detail(&opts.name, report.samples, end),
    )
    .map_err(log_err)?;
    Ok(report)
}

/// Everything one experiment needs besides the rig: its name, the rig set-up it needs, the
/// law, the parameters logged as `flexlab.experiment` metadata, the pipeline coefficients
/// logged as `flexlab.pipeline` (pipeline laws) and the number of samples. The CLI, the
/// demo and the datasets build experiments through it, so their logs agree.
#[derive(Debug)]
pub struct ExperimentPlan {
    /// Experiment name (`actuator`, `excite`, `regulate`, …).
    pub name: String,
    /// The rig set-up it needs.
    pub setup: flexlab_rig::RigOptions,
    /// What computes the commands.
    pub law: ExperimentLaw,
    /// `flexlab.experiment` parameters (JSON).
    pub parameters: serde_json::Value,
    /// The pipeline's exact coefficients (pipeline laws).
    pub coefficients: Option<flexlab_pipeline::PipelineCoefficients>,
    /// Samples to drive.
    pub samples: u64,
}

/// A closed-loop experiment's controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClosedLoop {
    /// Sensorless LQR to one set-point (`regulate`).
    Regulate,
    /// The PID baseline on the actuator encoder (`pid`).
    Pid,
    /// Sensorless LQR through a set-point sequence (`track`).
    Track,
}

impl ClosedLoop {
    /// The experiment name.
    pub fn name(self) -> &'static str {
        match self {
            ClosedLoop::Regulate => "regulate",
            ClosedLoop::Pid => "pid",
            ClosedLoop::Track => "track",
        }
    }

    /// The controller name logged in the parameters.
    pub fn controller(self) -> &'static str {
        match self {
            ClosedLoop::Pid => "pid",
            _ => "lqr",
        }
    }

    /// The default set-points: the target; for `track`, the target then half of it from
    /// 1.5 s.
    pub fn default_schedule(self, target: f64) -> TargetSchedule {
        match self {
            ClosedLoop::Track => TargetSchedule {
                initial: target,
                points: vec![(0.0, target), (1.5, 0.5 * target)],
            },
            _ => TargetSchedule::constant(target),
        }
    }
}

impl ExperimentPlan {
    fn samples(seconds: f64, ts: f64) -> u64 {
        (seconds / ts).round() as u64
    }

    fn finish_parameters(&mut self, ts: f64) {
        self.parameters["duration_s"] = serde_json::json!(self.samples as f64 * ts);
        self.parameters["samples"] = serde_json::json!(self.samples);
    }

    /// An open-loop-driven identification or validation experiment (PD plus excitation)
    /// for `seconds` (default: the experiment's own duration).
    pub fn driven(
        exp: &flexlab_pipeline::experiment::Experiment,
        cfg: &flexlab_model::RigConfig,
        seconds: Option<f64>,
    ) -> Self {
        let setup = exp.options();
        let driver = exp.driver(cfg);
        let parameters = serde_json::json!({
            "calibration_mass": setup.calibration_mass,
            "chain_attached": setup.chain_attached,
            "driver": driver,
        });
        let mut plan = Self {
            name: exp.name(),
            setup,
            law: ExperimentLaw::Pd(driver),
            parameters,
            coefficients: None,
            samples: Self::samples(seconds.unwrap_or_else(|| exp.duration()), cfg.ts),
        };
        plan.finish_parameters(cfg.ts);
        plan
    }

    /// A closed-loop experiment with the pipeline designed from `params` (`source` says
    /// where they came from: `params`, `rig-configuration`, …), for `seconds` (default
    /// [`REGULATION_TIME`](flexlab_pipeline::sim::REGULATION_TIME)).
    pub fn closed_loop(
        kind: ClosedLoop,
        params: flexlab_pipeline::PipelineParams,
        source: &str,
        schedule: TargetSchedule,
        ts: f64,
        seconds: Option<f64>,
    ) -> Result<Self, NodeError> {
        use flexlab_pipeline::{Design, LawKind};
        let observer = params.observer;
        let design = Design::new(params)
            .map_err(|e| NodeError::Invalid(format!("designing the pipeline: {e}")))?;
        let law = match kind {
            ClosedLoop::Pid => LawKind::Pid,
            _ => LawKind::Lqr,
        };
        let pipeline = design
            .pipeline(law, schedule.start())
            .map_err(|e| NodeError::Invalid(format!("building the pipeline: {e}")))?;
        let coefficients = pipeline.coefficients();
        let parameters = serde_json::json!({
            "calibration_mass": 0.0,
            "chain_attached": true,
            "controller": kind.controller(),
            "observer": observer.to_string(),
            "target": schedule.start(),
            "set_points": schedule.points,
            "params_source": source,
        });
        let mut plan = Self {
            name: kind.name().to_string(),
            setup: flexlab_rig::RigOptions::default(),
            law: ExperimentLaw::Pipeline {
                pipeline: Box::new(pipeline),
                targets: schedule,
            },
            parameters,
            coefficients: Some(coefficients),
            samples: Self::samples(
                seconds.unwrap_or(flexlab_pipeline::sim::REGULATION_TIME),
                ts,
            ),
        };
        plan.finish_parameters(ts);
        Ok(plan)
    }

    /// The run options on rig `rig_id` of configuration `cfg`.
    pub fn options(
        &self,
        rig_id: &str,
        cfg: &flexlab_model::RigConfig,
        wait_rig: Duration,
    ) -> ExperimentOptions {
        ExperimentOptions {
            rig_id: rig_id.to_string(),
            name: self.name.clone(),
            samples: self.samples,
            ts: cfg.ts,
            current_limit: cfg.current_limit,
            wait_rig,
            silence: Duration::from_secs(2),
        }
    }

    /// Create the session log for this experiment on rig `rig_id` (configuration `toml`).
    pub fn create_log(
        &self,
        path: &std::path::Path,
        rig_id: &str,
        toml: &str,
        info: flexlab_recorder::SessionInfo,
    ) -> Result<SessionLogSink, flexlab_recorder::WriteError> {
        let log = flexlab_replay::log::SessionLog::create(
            path,
            rig_id,
            toml,
            &self.name,
            &self.parameters.to_string(),
            self.coefficients.as_ref(),
            info,
        )?;
        Ok(SessionLogSink {
            log,
            mode: self.name.clone(),
        })
    }
}
