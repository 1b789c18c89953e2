//! The scripted lab experiments over zenoh (`flexlab experiment`): the plans of
//! `flexlab_pipeline::experiment::plan` (the drivers of `flexlab sim` and the designed
//! pipelines) in the loop of a rig node, recording everything. In process the same plans run
//! through `flexlab_pipeline::experiment::lockstep`, which logs what this loop logs.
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
use flexlab_pipeline::experiment::events::{start_detail, stop_detail, target_detail};
use flexlab_pipeline::experiment::law::{ExperimentLaw, LawStep};
use flexlab_pipeline::experiment::plan::{ExperimentOptions, RunSummary};
use flexlab_pipeline::gate::digest;
use flexlab_pipeline::sequence::{Judgement, TargetSequence};
use flexlab_pipeline::sink::ExperimentSink;
use flexlab_pipeline::PipelineOutput;
use flexlab_schemas::{
    actuator_wildcard, validate_rig_id, ActuatorEncoder, AuxEncoders, ControllerEstimate,
    CurrentCommand, MotorCurrent, SessionEvent, Topic,
};
use prost::Message;
use zenoh::{Session, Wait};

use crate::error::NodeError;
use crate::net::{publisher, put};
use crate::node::RigSetup;
use crate::safe_stop::SafeStop;

/// What an experiment run over zenoh did: what it drove and logged, and what the
/// network delivered.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExperimentReport {
    /// Samples driven and frames logged (what an in-process run reports too).
    pub run: RunSummary,
    /// Records received per key.
    pub received: BTreeMap<String, u64>,
    /// Records that did not decode, or lacked a value.
    pub undecodable: u64,
    /// Records refused: non-finite values, indexes that cannot belong to the run (at or
    /// below the last driven sample, more than [`MAX_INDEX_JUMP`] ahead of it, or not
    /// continuing their channel's sequence: a repeat, or further ahead than the time since
    /// the channel's last record allows, `flexlab_pipeline::sequence`), or more samples
    /// waiting than [`MAX_PENDING`].
    pub rejected: u64,
    /// Wall time of the run (s).
    pub elapsed_s: f64,
}

impl std::ops::Deref for ExperimentReport {
    type Target = RunSummary;
    fn deref(&self) -> &RunSummary {
        &self.run
    }
}

impl std::ops::DerefMut for ExperimentReport {
    fn deref_mut(&mut self) -> &mut RunSummary {
        &mut self.run
    }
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
    // The actuator channels' own sequences: a forged record far ahead of what the time
    // since the channel's last one allows is refused and moves nothing, so it can never
    // make the loop drive it and refuse the genuine samples behind it.
    let mut current_seq = TargetSequence::new(ts_ns, MAX_INDEX_JUMP);
    let mut encoder_seq = TargetSequence::new(ts_ns, MAX_INDEX_JUMP);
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
        let in_sequence = |seq: &mut TargetSequence| {
            matches!(
                seq.judge(index, digest(&payload), last_rx),
                Judgement::Accept { .. }
            )
        };
        let plausible = ahead_ok
            && match (&signal, report.last_index) {
                (Signal::Aux(_), _) => next_write.is_none_or(|n| index >= n),
                (_, Some(last)) if index <= last => false,
                (Signal::Current(_), _) => in_sequence(&mut current_seq),
                (Signal::Encoder(..), _) => in_sequence(&mut encoder_seq),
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
            sink.started(now_ns(), index, s.time_ns, &detail)
                .map_err(log_err)?;
        }
        let step = law.step(&s, opts.current_limit);
        if let Some(r) = step.new_target {
            let detail = target_detail(r);
            put(
                &events,
                SessionEvent::new(index, s.time_ns, "target", detail.as_str()).encode_to_vec(),
            )?;
            sink.target(now_ns(), index, s.time_ns, r)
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
    sink.stopped(now_ns(), end, end_ns, &detail)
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
