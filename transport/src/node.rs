//! The simulated rig as a zenoh node (`flexlab rig`).
//!
//! Per sample `k` the node publishes, in this order, protobuf-encoded, each carrying the
//! sample index and the sample time in ns:
//! [`MotorCurrent`] on `…/actuator/current`, [`ActuatorEncoder`] on `…/actuator/encoder`,
//! [`AuxEncoders`] on `…/aux/encoders`; then it picks the command for `[t_k, t_{k+1})` and
//! steps the simulator. With a built-in input ([`Excitation`]) the node also publishes that
//! command as [`CurrentCommand`] on `…/command/current` (so the log holds the input);
//! without one it applies the latest command received there.
//!
//! It publishes its configuration TOML on `…/config` at start and answers `get` on that key
//! (a recorder started later still gets it), and [`SessionEvent`]s `start` / `stop` (and
//! `lockstep-timeout`) on `…/events`.
//!
//! The rig's set-up ([`RigNodeOptions::setup`]: chain attached or detached, calibration
//! mass) is part of the start event's detail and travels with every `…/config` reply as a
//! JSON attachment ([`RigSetup`]), so an experiment can refuse a rig set up for another one.
//!
//! Command latency: every command received on `…/command/current` is stamped on arrival (in
//! the zenoh callback) and compared with the instant its sample was published; the report
//! gives p50/p99/max and the commands that missed their deadline (the next sample's start).
//!
//! Pacing ([`Pace`]): `Realtime` — sample `k` at `t0 + k·Ts` on the monotonic clock
//! (absolute deadlines, no drift; a sample that starts more than one period late counts as
//! an overrun and the node catches up without skipping); `Lockstep` — sample `k+1` only
//! after the command for sample `k` arrived (or the timeout, which is counted, announced as
//! an event, and the held command kept); `Free` — as fast as the transport takes it
//! (publishers block when a queue is full, so nothing is dropped).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use flexlab_model::RigConfig;
use flexlab_rig::{Rig, RigOptions};
use flexlab_schemas::{
    validate_rig_id, ActuatorEncoder, AuxEncoders, CurrentCommand, MotorCurrent, SessionEvent,
    Topic,
};
use prost::Message;
use serde::{Deserialize, Serialize};
use zenoh::pubsub::Publisher;
use zenoh::{Session, Wait};

use crate::error::TransportError;
use crate::excite::Excitation;
use crate::net::CONGESTION_CONTROL;
use crate::net::{publisher, put};

/// How the rig paces its samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// One sample per `Ts` on the wall clock, absolute deadlines.
    Realtime,
    /// Sample `k+1` only after the command for sample `k` arrived, or `timeout` passed.
    Lockstep {
        /// How long to wait for each command.
        timeout: Duration,
    },
    /// As fast as the subscribers take the samples.
    Free,
}

impl Pace {
    /// `realtime`, `lockstep` or `free`.
    pub fn name(&self) -> &'static str {
        match self {
            Pace::Realtime => "realtime",
            Pace::Lockstep { .. } => "lockstep",
            Pace::Free => "free",
        }
    }
}

/// What a rig node does.
#[derive(Debug, Clone)]
pub struct RigNodeOptions {
    /// The rig id (`flexlab/<rig-id>/…`).
    pub rig_id: String,
    /// Pacing.
    pub pace: Pace,
    /// Built-in open-loop input; `None`: apply the commands received on `…/command/current`.
    pub excite: Option<Excitation>,
    /// Stop after this many samples (`None`: until stopped).
    pub samples: Option<u64>,
    /// Index of the first published sample (the simulator still starts at rest at its own
    /// sample 0; published index and time are offset). For resuming numbering after a
    /// restart.
    pub start_index: u64,
    /// Before the first sample, wait (up to this long) until each sample key has a matching
    /// subscriber, so no early sample is lost.
    pub wait_subscribers: Option<Duration>,
    /// After the last sample, keep the session open this long so queued messages leave.
    pub linger: Duration,
    /// How the simulated rig is set up (chain attached, calibration mass).
    pub setup: RigOptions,
}

/// The rig's set-up as announced to peers (the JSON attachment of every `…/config` reply).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RigSetup {
    /// The chain is attached to the mover.
    pub chain_attached: bool,
    /// Calibration mass on the mover (kg).
    pub calibration_mass: f64,
}

impl From<RigOptions> for RigSetup {
    fn from(o: RigOptions) -> Self {
        Self {
            chain_attached: o.chain_attached,
            calibration_mass: o.calibration_mass,
        }
    }
}

impl From<RigSetup> for RigOptions {
    fn from(s: RigSetup) -> Self {
        Self {
            chain_attached: s.chain_attached,
            calibration_mass: s.calibration_mass,
        }
    }
}

impl std::fmt::Display for RigSetup {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "chain {}, calibration mass {} kg",
            if self.chain_attached {
                "attached"
            } else {
                "detached"
            },
            self.calibration_mass
        )
    }
}

/// Latency from publishing a sample to its command arriving back at the rig.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CommandLatency {
    /// Commands matched with a published sample.
    pub count: u64,
    /// Median (µs).
    pub p50_us: f64,
    /// 99th percentile (µs).
    pub p99_us: f64,
    /// 99.9th percentile (µs).
    pub p999_us: f64,
    /// Largest (µs).
    pub max_us: f64,
    /// Commands that arrived after their deadline (the start of the next sample), or
    /// samples whose command never arrived.
    pub missed_deadlines: u64,
}

impl RigNodeOptions {
    /// Defaults: rig `lab1`, realtime, no built-in input, until stopped.
    pub fn new(rig_id: impl Into<String>) -> Self {
        Self {
            rig_id: rig_id.into(),
            pace: Pace::Realtime,
            excite: None,
            samples: None,
            start_index: 0,
            wait_subscribers: None,
            linger: Duration::from_millis(300),
            setup: RigOptions::default(),
        }
    }
}

/// What a rig node did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RigNodeReport {
    /// Samples published.
    pub samples: u64,
    /// Index of the first and last published sample.
    pub first_index: u64,
    pub last_index: Option<u64>,
    /// Realtime: samples that started more than one period after their deadline.
    pub overruns: u64,
    /// Realtime: the largest lateness of a sample's start (µs).
    pub max_late_us: f64,
    /// Lockstep: commands that did not arrive within the timeout.
    pub lockstep_timeouts: u64,
    /// Commands received on `…/command/current` (and applied).
    pub commands_received: u64,
    /// Commands received that were for an earlier sample (dropped).
    pub stale_commands: u64,
    /// Wall-clock time of the sample loop (s).
    pub elapsed_s: f64,
    /// Index ranges `[first, last]` published while no subscriber matched
    /// `…/actuator/encoder` (those samples reached no one).
    pub unmatched: Vec<(u64, u64)>,
    /// Samples published while some subscriber matched `…/aux/encoders` (zenoh's view).
    pub aux_matched_samples: u64,
    /// Command latency (commands received on `…/command/current` only).
    pub latency: CommandLatency,
}

impl RigNodeReport {
    /// Samples published while no subscriber matched.
    pub fn unmatched_samples(&self) -> u64 {
        self.unmatched.iter().map(|(a, b)| b - a + 1).sum()
    }
}

/// Publishers of one rig.
struct Outputs<'a> {
    current: Publisher<'a>,
    encoder: Publisher<'a>,
    aux: Publisher<'a>,
    command: Option<Publisher<'a>>,
    events: Publisher<'a>,
}

fn matching(p: &Publisher<'_>) -> Result<bool, TransportError> {
    Ok(p.matching_status()
        .wait()
        .map_err(|e| TransportError::zenoh("reading the matching status", e))?
        .matching())
}

/// Wait until each publisher has a matching subscriber, or `timeout`.
pub fn wait_for_subscribers(
    publishers: &[&Publisher<'_>],
    timeout: Duration,
    stop: &AtomicBool,
) -> Result<(), TransportError> {
    let deadline = Instant::now() + timeout;
    for p in publishers {
        loop {
            if matching(p)? || stop.load(Ordering::Relaxed) {
                break;
            }
            if Instant::now() >= deadline {
                return Err(TransportError::NoSubscriber {
                    key: p.key_expr().as_str().to_string(),
                    seconds: timeout.as_secs_f64(),
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    Ok(())
}

/// Run the rig node on `session` until `opts.samples` are published or `stop` is set.
pub fn run_rig_node(
    session: &Session,
    cfg: &RigConfig,
    opts: &RigNodeOptions,
    stop: &AtomicBool,
) -> Result<RigNodeReport, TransportError> {
    validate_rig_id(&opts.rig_id).map_err(|e| TransportError::Invalid(e.to_string()))?;
    let mut rig = Rig::new(cfg, opts.setup)?;
    let setup = RigSetup::from(opts.setup);
    let setup_json: Arc<str> = serde_json::to_string(&setup).unwrap_or_default().into();
    let id = opts.rig_id.as_str();
    let ts = cfg.ts;
    let ts_ns = (ts * 1e9).round() as u64;

    let out = Outputs {
        current: publisher(session, Topic::ActuatorCurrent.key(id))?,
        encoder: publisher(session, Topic::ActuatorEncoder.key(id))?,
        aux: publisher(session, Topic::AuxEncoders.key(id))?,
        command: match opts.excite {
            Some(_) => Some(publisher(session, Topic::CommandCurrent.key(id))?),
            None => None,
        },
        events: publisher(session, Topic::Events.key(id))?,
    };

    // The configuration: answered to `get` for as long as the node runs.
    let config_key = Topic::Config.key(id);
    let toml: Arc<str> = cfg.to_toml().into();
    let reply_toml = toml.clone();
    let reply_setup = setup_json.clone();
    let _queryable = session
        .declare_queryable(config_key.clone())
        .callback(move |query| {
            let key = query.key_expr().clone();
            let reply = query
                .reply(key, reply_toml.as_bytes())
                .attachment(reply_setup.as_bytes());
            if let Err(e) = reply.wait() {
                tracing::warn!("answering a configuration query: {e}");
            }
        })
        .wait()
        .map_err(|e| TransportError::zenoh(format!("declaring the queryable {config_key}"), e))?;

    // Commands are stamped on arrival, in zenoh's callback, for the latency figures.
    let (command_tx, command_rx) = std::sync::mpsc::channel::<Arrived>();
    let _commands = match opts.excite {
        None => Some(
            session
                .declare_subscriber(Topic::CommandCurrent.key(id))
                .callback(move |sample| {
                    // Fails only after the loop has ended.
                    let _ = command_tx.send((Instant::now(), sample));
                })
                .wait()
                .map_err(|e| TransportError::zenoh("subscribing to the command", e))?,
        ),
        Some(_) => None,
    };
    let commands = opts.excite.is_none().then_some(&command_rx);

    if let Some(timeout) = opts.wait_subscribers {
        // The actuator keys: every consumer needs them (a controller never subscribes to
        // the auxiliary encoders; a recorder's wildcard matches all keys at once).
        wait_for_subscribers(&[&out.current, &out.encoder], timeout, stop)?;
    }

    session
        .put(config_key.clone(), toml.as_bytes())
        .congestion_control(CONGESTION_CONTROL)
        .wait()
        .map_err(|e| TransportError::zenoh(format!("publishing {config_key}"), e))?;

    let mut report = RigNodeReport {
        first_index: opts.start_index,
        ..RigNodeReport::default()
    };
    let index_of = |k: u64| opts.start_index + k;
    put(
        &out.events,
        SessionEvent {
            index: index_of(0),
            time_ns: index_of(0) * ts_ns,
            kind: "start".into(),
            detail: format!(
                "rig={} pace={} input={} start_index={} {} calibration_mass={}",
                cfg.name,
                opts.pace.name(),
                opts.excite
                    .as_ref()
                    .map(|e| e.name())
                    .unwrap_or("command/current"),
                opts.start_index,
                SessionEvent::chain_word(setup.chain_attached),
                setup.calibration_mass
            ),
        }
        .encode_to_vec(),
    )?;

    let t0 = Instant::now();
    let mut lat = LatencyTracker::new(t0, ts_ns);
    let mut held = 0.0_f64;
    let mut k: u64 = 0;
    loop {
        if stop.load(Ordering::Relaxed) || opts.samples.is_some_and(|n| k >= n) {
            break;
        }
        if opts.pace == Pace::Realtime {
            let deadline = t0 + Duration::from_nanos(k * ts_ns);
            let now = Instant::now();
            if now < deadline {
                std::thread::sleep(deadline - now);
            } else {
                let late = now - deadline;
                let late_us = late.as_secs_f64() * 1e6;
                if late_us > report.max_late_us {
                    report.max_late_us = late_us;
                }
                if late > Duration::from_nanos(ts_ns) {
                    report.overruns += 1;
                }
            }
        }

        let index = index_of(k);
        let time_ns = index * ts_ns;
        // Whether anyone listens, as zenoh's routing tables say just before the puts.
        if !matching(&out.encoder)? {
            match report.unmatched.last_mut() {
                Some((_, last)) if *last + 1 == index => *last = index,
                _ => report.unmatched.push((index, index)),
            }
        }
        if matching(&out.aux)? {
            report.aux_matched_samples += 1;
        }
        let f = rig.frame();
        lat.published(index, k);
        put(
            &out.current,
            MotorCurrent::new(index, time_ns, f.actuator.current).encode_to_vec(),
        )?;
        put(
            &out.encoder,
            ActuatorEncoder::new(index, time_ns, f.actuator.position, f.actuator.velocity)
                .encode_to_vec(),
        )?;
        put(
            &out.aux,
            AuxEncoders::new(index, time_ns, f.aux.clone()).encode_to_vec(),
        )?;
        report.samples += 1;
        report.last_index = Some(index);

        let command = match (&opts.excite, &commands) {
            (Some(excite), _) => {
                let u = excite.command(k, ts);
                if let Some(p) = &out.command {
                    put(
                        p,
                        CurrentCommand::new(index, time_ns, u, u.abs() > cfg.current_limit)
                            .encode_to_vec(),
                    )?;
                }
                u
            }
            (None, Some(sub)) => {
                if let Pace::Lockstep { timeout } = opts.pace {
                    match wait_command(sub, index, timeout, stop, &mut report, &mut lat)? {
                        Some(u) => held = u,
                        None if stop.load(Ordering::Relaxed) => break,
                        None => {
                            report.lockstep_timeouts += 1;
                            tracing::warn!(
                                index,
                                "lockstep: no command within {timeout:?}; holding {held} A"
                            );
                            put(
                                &out.events,
                                SessionEvent {
                                    index,
                                    time_ns,
                                    kind: "lockstep-timeout".into(),
                                    detail: format!(
                                        "no command for sample {index} within {} ms; held {held} A",
                                        timeout.as_millis()
                                    ),
                                }
                                .encode_to_vec(),
                            )?;
                        }
                    }
                } else {
                    while let Ok((at, sample)) = sub.try_recv() {
                        match CurrentCommand::decode(&*sample.payload().to_bytes()) {
                            Ok(c) => {
                                report.commands_received += 1;
                                lat.arrived(c.index, at);
                                held = c.current();
                            }
                            Err(e) => tracing::warn!("undecodable command: {e}"),
                        }
                    }
                }
                held
            }
            (None, None) => held,
        };
        rig.step(command);
        k += 1;
    }
    report.elapsed_s = t0.elapsed().as_secs_f64();

    let end = index_of(k);
    put(
        &out.events,
        SessionEvent {
            index: end,
            time_ns: end * ts_ns,
            kind: "stop".into(),
            detail: format!(
                "samples={} overruns={} lockstep_timeouts={}",
                report.samples, report.overruns, report.lockstep_timeouts
            ),
        }
        .encode_to_vec(),
    )?;
    std::thread::sleep(opts.linger);
    // Commands that arrived while lingering still count for the latency figures.
    if let Some(sub) = commands {
        while let Ok((at, sample)) = sub.try_recv() {
            if let Ok(c) = CurrentCommand::decode(&*sample.payload().to_bytes()) {
                report.commands_received += 1;
                lat.arrived(c.index, at);
            }
        }
        report.latency = lat.finish(report.samples);
    }
    Ok(report)
}

/// A command sample and the instant it arrived.
type Arrived = (Instant, zenoh::sample::Sample);

/// Publish instants of the recent samples and the latencies of their commands.
struct LatencyTracker {
    t0: Instant,
    ts_ns: u64,
    /// `(index, loop count k, published at)` by `index % RING`.
    ring: Vec<Option<(u64, u64, Instant)>>,
    latencies_ns: Vec<u64>,
    late: u64,
}

impl LatencyTracker {
    const RING: usize = 4096;

    fn new(t0: Instant, ts_ns: u64) -> Self {
        Self {
            t0,
            ts_ns,
            ring: vec![None; Self::RING],
            latencies_ns: Vec::with_capacity(1 << 16),
            late: 0,
        }
    }

    fn published(&mut self, index: u64, k: u64) {
        self.ring[(index % Self::RING as u64) as usize] = Some((index, k, Instant::now()));
    }

    fn arrived(&mut self, index: u64, at: Instant) {
        let slot = &mut self.ring[(index % Self::RING as u64) as usize];
        let Some((i, k, published)) = *slot else {
            return;
        };
        if i != index {
            return;
        }
        // Only the first command of a sample counts.
        *slot = None;
        self.latencies_ns
            .push(at.saturating_duration_since(published).as_nanos() as u64);
        // The deadline: sample k+1's start on the realtime schedule, or one period after
        // the publication when the node is behind that schedule (lockstep, free).
        let scheduled = self.t0 + Duration::from_nanos((k + 1) * self.ts_ns);
        let deadline = scheduled.max(published + Duration::from_nanos(self.ts_ns));
        if at > deadline {
            self.late += 1;
        }
    }

    fn finish(mut self, samples: u64) -> CommandLatency {
        let count = self.latencies_ns.len() as u64;
        if count == 0 {
            return CommandLatency {
                missed_deadlines: samples,
                ..CommandLatency::default()
            };
        }
        self.latencies_ns.sort_unstable();
        let q = |p: f64| {
            let i = ((count as f64 - 1.0) * p).round() as usize;
            self.latencies_ns[i] as f64 / 1e3
        };
        CommandLatency {
            count,
            p50_us: q(0.5),
            p99_us: q(0.99),
            p999_us: q(0.999),
            max_us: q(1.0),
            missed_deadlines: self.late + samples.saturating_sub(count),
        }
    }
}

/// Wait for the command of sample `index`; `None` on timeout or stop.
fn wait_command(
    sub: &Receiver<Arrived>,
    index: u64,
    timeout: Duration,
    stop: &AtomicBool,
    report: &mut RigNodeReport,
    lat: &mut LatencyTracker,
) -> Result<Option<f64>, TransportError> {
    let deadline = Instant::now() + timeout;
    loop {
        let now = Instant::now();
        if now >= deadline || stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        let slice = (deadline - now).min(Duration::from_millis(50));
        let (at, sample) = match sub.recv_timeout(slice) {
            Ok(x) => x,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => {
                return Err(TransportError::Invalid(
                    "the command subscriber closed".into(),
                ))
            }
        };
        let c = match CurrentCommand::decode(&*sample.payload().to_bytes()) {
            Ok(c) => c,
            Err(e) => {
                tracing::warn!("undecodable command: {e}");
                continue;
            }
        };
        report.commands_received += 1;
        lat.arrived(c.index, at);
        if c.index == index {
            return Ok(Some(c.current()));
        }
        if c.index < index {
            report.stale_commands += 1;
            continue;
        }
        tracing::warn!(
            expected = index,
            got = c.index,
            "command for a future sample; applying it"
        );
        return Ok(Some(c.current()));
    }
}
