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
//! (a recorder started later still gets it), and [`SessionEvent`](flexlab_schemas::SessionEvent)s `start` / `stop` (and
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
//! an event, and the held command kept — zero once the command watchdog has tripped);
//! `Free` — as fast as the transport takes it (publishers block when a queue is full, so
//! nothing is dropped).
//!
//! Received commands are applied only when valid ([`commands`]: finite, not absurd, for a
//! plausible sample, the first one of their sample); every other one is counted by reason
//! in the report and the `stop` event. The command watchdog
//! ([`RigNodeOptions::command_watchdog`]) applies zero current when no valid command has
//! arrived for that long (events `command-watchdog`, `command-resumed`): the drive-side
//! watchdog `docs/bridge.md` requires of every bridge.
//!
//! Presence and drain ([`drain`]): the node holds the rig's liveliness token
//! (`flexlab/<rig>/alive/rig`) while it runs and follows the recorders' tokens. After the
//! last sample it publishes its `stop` event (`last_index=<N>` in the detail), then asks
//! the recorders until every one present has received sample N on every per-sample
//! channel, or [`RigNodeOptions::drain_timeout`]; the report names the ones that did not.
//!
//! Index and time arithmetic is checked: a `start_index`, `samples` and `ts` whose sample
//! times (index × Ts in ns) do not fit in u64 are refused before anything is published.

pub mod announce;
pub mod commands;
pub mod drain;
pub mod handshake;
mod latency;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use flexlab_model::RigConfig;
use flexlab_pipeline::experiment::events::rig_start_detail;
use flexlab_rig::{Rig, RigOptions};
use flexlab_schemas::{
    validate_rig_id, ActuatorEncoder, AuxEncoders, CurrentCommand, MotorCurrent, Topic,
};
use prost::Message;
use serde::{Deserialize, Serialize};
use zenoh::pubsub::Publisher;
use zenoh::{Session, Wait};

use crate::error::NodeError;
use crate::excite::Excitation;
use crate::net::{publisher, put};
use announce::{Handshake, RigAnnouncement};
use commands::{CommandGate, CommandWatchdog, RejectedCommands, Trip, Verdict};
use handshake::Participant;
use handshake::Participants;
use latency::LatencyTracker;

/// The default [`RigNodeOptions::command_watchdog`]: 20 ms, twenty periods of the lab's
/// 1 kHz loop. Long enough not to trip on a controller's scheduling hiccup on a loaded
/// machine (the silence only counts from the first sample the controller has not answered,
/// so the rig's own lateness never trips it; lockstep waits for each command), short
/// enough that a dead controller's last command drives the motor for no more than a few
/// hundredths of a second. The controller's own actuator watchdog (5 ms by default) stops
/// it first when the rig goes silent; this one covers a controller that dies.
pub const DEFAULT_COMMAND_WATCHDOG: Duration = Duration::from_millis(20);

/// The default [`RigNodeOptions::drain_timeout`].
pub const DEFAULT_DRAIN_TIMEOUT: Duration = Duration::from_secs(10);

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
    /// Before the first sample, wait (up to the duration) until this many recorders are
    /// present (their liveliness tokens).
    pub wait_recorders: Option<(usize, Duration)>,
    /// Before the first sample, wait (up to the duration) until these participants are
    /// present by their liveliness tokens ([`handshake`]: `recorder/<name>`,
    /// `controller/<name>`, or a role alone for any one of it).
    pub wait_for: Option<(Vec<Participant>, Duration)>,
    /// Keep the session open at least this long after the `stop` event (the drain counts
    /// towards it), for peers outside the drain (a controller, a plain subscriber).
    pub linger: Duration,
    /// Without a built-in input: apply zero current when no valid command arrived for this
    /// long (armed by the first valid command; `None`: hold the last command forever).
    pub command_watchdog: Option<Duration>,
    /// How long the end-of-run drain waits for the recorders to confirm the last sample.
    pub drain_timeout: Duration,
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
            wait_recorders: None,
            wait_for: None,
            linger: Duration::from_millis(300),
            command_watchdog: Some(DEFAULT_COMMAND_WATCHDOG),
            drain_timeout: DEFAULT_DRAIN_TIMEOUT,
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
    /// Messages received on `…/command/current` up to the `stop` event, whatever they held.
    pub commands_received: u64,
    /// Messages received on `…/command/current` after the `stop` event (during the drain:
    /// not applied, not in the other counts).
    pub commands_after_stop: u64,
    /// Commands applied.
    pub commands_applied: u64,
    /// Valid commands dropped because a command for a later sample was applied already.
    pub stale_commands: u64,
    /// Repeats of a command already received (same sample, same current).
    pub duplicate_commands: u64,
    /// Different commands for a sample that already had one (the first is kept; a second
    /// publisher on the command key).
    pub conflicting_commands: u64,
    /// Applied commands beyond the current limit (applied saturated).
    pub saturated_commands: u64,
    /// Commands refused, by reason.
    pub rejected_commands: RejectedCommands,
    /// Times the command watchdog applied zero current.
    pub watchdog_trips: u64,
    /// The current (A) the rig applied over its last sample interval, after the limit
    /// (0 when the watchdog had tripped).
    pub final_command: f64,
    /// Recorders that confirmed the last sample on every channel.
    pub drained: Vec<String>,
    /// Recorders that did not within the drain timeout: `(name, what they had)`.
    pub undrained: Vec<(String, String)>,
    /// Recorders that were present during the run and left before its end.
    pub departed_recorders: Vec<String>,
    /// Time from the `stop` event to the end of the drain (s).
    pub drain_s: f64,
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
        self.unmatched
            .iter()
            .map(|(a, b)| b.saturating_sub(*a).saturating_add(1))
            .fold(0, u64::saturating_add)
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

fn matching(p: &Publisher<'_>) -> Result<bool, NodeError> {
    Ok(p.matching_status()
        .wait()
        .map_err(|e| NodeError::zenoh("reading the matching status", e))?
        .matching())
}

/// Wait until each publisher has a matching subscriber, or `timeout`.
pub fn wait_for_subscribers(
    publishers: &[&Publisher<'_>],
    timeout: Duration,
    stop: &AtomicBool,
) -> Result<(), NodeError> {
    // A timeout past the end of the clock waits forever.
    let deadline = Instant::now().checked_add(timeout);
    for p in publishers {
        loop {
            if matching(p)? || stop.load(Ordering::Relaxed) {
                break;
            }
            if deadline.is_some_and(|d| Instant::now() >= d) {
                return Err(NodeError::NoSubscriber {
                    key: p.key_expr().as_str().to_string(),
                    seconds: timeout.as_secs_f64(),
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    Ok(())
}

/// The per-sample channels a rig publishes (key suffixes): what the drain asks recorders
/// to confirm.
pub fn sample_channels(built_in_input: bool) -> Vec<&'static str> {
    let mut c = vec![
        Topic::ActuatorCurrent.suffix(),
        Topic::ActuatorEncoder.suffix(),
        Topic::AuxEncoders.suffix(),
    ];
    if built_in_input {
        c.push(Topic::CommandCurrent.suffix());
    }
    c
}

/// Published sample indexes and times, checked: `index = start + k`, `time = index · Ts`.
#[derive(Debug, Clone, Copy)]
struct Timeline {
    start: u64,
    ts_ns: u64,
}

impl Timeline {
    /// Refuse a period, first index and sample count whose times do not fit in u64 (the
    /// `stop` event names the index after the last sample, so that one must fit too).
    fn new(ts: f64, start: u64, samples: Option<u64>) -> Result<Self, NodeError> {
        let ns = ts * 1e9;
        if !(ns.is_finite() && ns >= 1.0 && ns < u64::MAX as f64) {
            return Err(NodeError::Invalid(format!(
                "the sample period ts = {ts} s is not between 1 ns and 584 years"
            )));
        }
        let ts_ns = ns.round() as u64;
        let tl = Self { start, ts_ns };
        let after_last = samples.unwrap_or(1);
        if tl.at(after_last).is_none() {
            let count = match samples {
                Some(n) => format!("{n} samples"),
                None => "no sample limit".to_string(),
            };
            return Err(NodeError::Invalid(format!(
                "start index {start} with {count} at ts = {ts} s: the sample times \
                 (index × {ts_ns} ns) overflow u64; the indexes must stay at most {}",
                u64::MAX / ts_ns
            )));
        }
        Ok(tl)
    }

    /// `(index, time_ns)` of loop count `k`; `None` when it does not fit.
    fn at(&self, k: u64) -> Option<(u64, u64)> {
        let index = self.start.checked_add(k)?;
        Some((index, index.checked_mul(self.ts_ns)?))
    }
}

/// Publish a [`SessionEvent`](flexlab_schemas::SessionEvent) on `…/events`.
fn event(
    out: &Outputs<'_>,
    (index, time_ns): (u64, u64),
    kind: &str,
    detail: String,
) -> Result<(), NodeError> {
    crate::net::put_event(&out.events, index, time_ns, kind, detail)
}

/// Run the rig node on `session` until `opts.samples` are published or `stop` is set:
/// declare its outputs, presence and command input, wait for its peers, publish the
/// `start` event and the samples, then the `stop` event, and drain the recorders.
pub fn run_rig_node(
    session: &Session,
    cfg: &RigConfig,
    opts: &RigNodeOptions,
    stop: &AtomicBool,
) -> Result<RigNodeReport, NodeError> {
    validate_rig_id(&opts.rig_id).map_err(|e| NodeError::Invalid(e.to_string()))?;
    let tl = Timeline::new(cfg.ts, opts.start_index, opts.samples)?;
    let mut rig = Rig::new(cfg, opts.setup)?;
    let id = opts.rig_id.as_str();
    let out = Outputs::declare(session, id, opts.excite.is_some())?;
    // Presence and configuration, for as long as the node runs.
    let setup = RigSetup::from(opts.setup);
    let announcement = RigAnnouncement::declare(session, id, cfg.to_toml(), &setup)?;
    // Commands are stamped on arrival, in zenoh's callback, for the latency figures.
    let (command_tx, command_rx) = std::sync::mpsc::channel::<Arrived>();
    let _commands = match opts.excite {
        None => Some(subscribe_commands(session, id, command_tx)?),
        Some(_) => None,
    };
    let mut input = opts
        .excite
        .is_none()
        .then(|| CommandInput::new(&command_rx, cfg, opts, tl.ts_ns));
    let handshake = Handshake {
        subscribers: opts.wait_subscribers,
        recorders: opts.wait_recorders,
        participants: opts.wait_for.clone(),
    };
    announcement.handshake(&[&out.current, &out.encoder], &handshake, stop)?;
    announcement.publish_config(session)?;

    let node = Node {
        out,
        cfg,
        opts,
        tl,
        stop,
    };
    let mut report = RigNodeReport {
        first_index: opts.start_index,
        ..RigNodeReport::default()
    };
    node.publish_start()?;
    let t0 = Instant::now();
    let mut lat = LatencyTracker::new(t0, tl.ts_ns);
    let k = node.run_samples(&mut rig, input.as_mut(), t0, &mut lat, &mut report)?;
    report.elapsed_s = t0.elapsed().as_secs_f64();
    report.final_command = if report.samples > 0 {
        rig.applied_current()
    } else {
        0.0
    };

    // Validated: the index after the last sample has a time.
    let end = tl.at(k).unwrap_or((u64::MAX, u64::MAX));
    if let Some(input) = input.as_mut() {
        node.close_commands(input, end, &mut lat, &mut report)?;
    }
    let last_word = report
        .last_index
        .map_or_else(|| "none".to_string(), |l| l.to_string());
    event(&node.out, end, "stop", stop_detail(&report, &last_word))?;
    let stopped_at = Instant::now();

    // Drain: every recorder present confirms the last sample, or the timeout.
    drain_recorders(
        session,
        id,
        &announcement.presence,
        opts,
        &mut report,
        &last_word,
    );
    if let Some(rest) = opts.linger.checked_sub(stopped_at.elapsed()) {
        std::thread::sleep(rest);
    }
    if let Some(input) = input.as_mut() {
        commands_after_stop(input, opts, lat, &mut report);
    }
    Ok(report)
}

impl<'a> Outputs<'a> {
    /// The rig's publishers on `session` for rig `id`: the samples, the command too when
    /// the input is `built_in`, and the events.
    fn declare(session: &'a Session, id: &str, built_in: bool) -> Result<Self, NodeError> {
        Ok(Outputs {
            current: publisher(session, Topic::ActuatorCurrent.key(id))?,
            encoder: publisher(session, Topic::ActuatorEncoder.key(id))?,
            aux: publisher(session, Topic::AuxEncoders.key(id))?,
            command: if built_in {
                Some(publisher(session, Topic::CommandCurrent.key(id))?)
            } else {
                None
            },
            events: publisher(session, Topic::Events.key(id))?,
        })
    }
}

/// Subscribe to rig `id`'s commands, each sent to `tx` with the instant it arrived (in
/// zenoh's callback).
fn subscribe_commands(
    session: &Session,
    id: &str,
    tx: std::sync::mpsc::Sender<Arrived>,
) -> Result<zenoh::pubsub::Subscriber<()>, NodeError> {
    session
        .declare_subscriber(Topic::CommandCurrent.key(id))
        .callback(move |sample| {
            // Fails only after the loop has ended.
            let _ = tx.send((Instant::now(), sample));
        })
        .wait()
        .map_err(|e| NodeError::zenoh("subscribing to the command", e))
}

/// A running rig node: its outputs, configuration, options, timeline and stop flag.
struct Node<'a> {
    out: Outputs<'a>,
    cfg: &'a RigConfig,
    opts: &'a RigNodeOptions,
    tl: Timeline,
    stop: &'a AtomicBool,
}

impl Node<'_> {
    /// The `start` event at sample 0: the rig, the pace, the input, the first index and
    /// the set-up.
    fn publish_start(&self) -> Result<(), NodeError> {
        let opts = self.opts;
        // Validated: sample 0 and the one after the last fit.
        let first = self.tl.at(0).unwrap_or((u64::MAX, u64::MAX));
        event(
            &self.out,
            first,
            "start",
            rig_start_detail(
                &self.cfg.name,
                opts.pace.name(),
                opts.excite
                    .as_ref()
                    .map(|e| e.name())
                    .unwrap_or("command/current"),
                opts.start_index,
                &opts.setup,
                opts.samples,
            ),
        )
    }

    /// The sample loop from `t0`: pace, publish the frame, take the command (the built-in
    /// input's, or the controller's from `input`) and step the rig, until the sample count,
    /// `stop`, or a sample time that would overflow. The samples run.
    fn run_samples(
        &self,
        rig: &mut Rig,
        mut input: Option<&mut CommandInput<'_>>,
        t0: Instant,
        lat: &mut LatencyTracker,
        report: &mut RigNodeReport,
    ) -> Result<u64, NodeError> {
        let (opts, tl) = (self.opts, self.tl);
        let mut k: u64 = 0;
        loop {
            if self.stop.load(Ordering::Relaxed) || opts.samples.is_some_and(|n| k >= n) {
                break;
            }
            // This sample and the one after it (the stop event's) must have a time.
            let (Some(at), Some(_)) = (tl.at(k), k.checked_add(1).and_then(|n| tl.at(n))) else {
                tracing::warn!(k, "the next sample time would overflow u64: stopping");
                break;
            };
            if opts.pace == Pace::Realtime {
                pace_realtime(t0, k, tl.ts_ns, report);
            }
            lat.published(at.0, k);
            publish_frame(&self.out, rig.frame(), at.0, at.1, report)?;
            let command = match (&opts.excite, input.as_deref_mut()) {
                (Some(excite), _) => self.built_in_command(excite, k, at)?,
                (None, Some(input)) => {
                    match received_command(input, opts.pace, at, self.stop, &self.out, lat, report)?
                    {
                        Some(applied) => applied,
                        None => break,
                    }
                }
                (None, None) => 0.0,
            };
            rig.step(command);
            k += 1;
        }
        Ok(k)
    }

    /// The built-in input's command for loop count `k`, published as sample `at`'s command
    /// (marked saturated beyond the current limit).
    fn built_in_command(
        &self,
        excite: &Excitation,
        k: u64,
        (index, time_ns): (u64, u64),
    ) -> Result<f64, NodeError> {
        let u = excite.command(k, self.cfg.ts);
        if let Some(p) = &self.out.command {
            put(
                p,
                CurrentCommand::new(index, time_ns, u, u.abs() > self.cfg.current_limit)
                    .encode_to_vec(),
            )?;
        }
        Ok(u)
    }

    /// At the end of the samples: the commands still queued judged against the last
    /// sample, the run's command counts into the report, and the first conflict (another
    /// publisher on the command key) announced at `end`.
    fn close_commands(
        &self,
        input: &mut CommandInput<'_>,
        end: (u64, u64),
        lat: &mut LatencyTracker,
        report: &mut RigNodeReport,
    ) -> Result<(), NodeError> {
        input.poll(report.last_index.unwrap_or(self.opts.start_index), lat);
        input.pending.clear();
        fill_command_counts(report, input);
        if let Some((index, kept, refused)) = input.first_conflict {
            event(
                &self.out,
                end,
                "conflicting-command",
                format!(
                    "count={} first for sample {index}: kept {kept} A, refused {refused} A \
                     (another publisher on the command key)",
                    report.conflicting_commands
                ),
            )?;
        }
        Ok(())
    }
}

/// After the drain: commands that arrived while draining still count for the latency
/// figures; the counts stay those of the `stop` event (the run's), the late ones counted
/// apart.
fn commands_after_stop(
    input: &mut CommandInput<'_>,
    opts: &RigNodeOptions,
    mut lat: LatencyTracker,
    report: &mut RigNodeReport,
) {
    input.poll(report.last_index.unwrap_or(opts.start_index), &mut lat);
    report.commands_after_stop = input
        .gate
        .counts()
        .received
        .saturating_sub(report.commands_received);
    report.latency = lat.finish(report.samples);
}

/// After the `stop` event: every recorder present confirms the last sample on every
/// channel, or the drain timeout; the report names who did, who did not, who left.
fn drain_recorders(
    session: &Session,
    id: &str,
    presence: &Participants,
    opts: &RigNodeOptions,
    report: &mut RigNodeReport,
    last_word: &str,
) {
    let channels = sample_channels(opts.excite.is_some());
    let outcome = drain::drain(
        session,
        id,
        presence,
        &channels,
        report.last_index,
        opts.drain_timeout,
    );
    report.drain_s = outcome.elapsed.as_secs_f64();
    for (name, had) in &outcome.undrained {
        tracing::warn!(
            recorder = %name,
            "did not confirm sample {last_word} within {:?}: {had}",
            opts.drain_timeout
        );
    }
    report.drained = outcome.drained;
    report.undrained = outcome.undrained;
    report.departed_recorders = outcome.departed;
}

/// Real-time pacing: sleep until sample `k`'s deadline from `t0`, or count how late it is.
fn pace_realtime(t0: Instant, k: u64, ts_ns: u64, report: &mut RigNodeReport) {
    let offset = Duration::from_nanos(k.saturating_mul(ts_ns));
    let now = Instant::now();
    let deadline = t0.checked_add(offset).unwrap_or(now);
    if now < deadline {
        std::thread::sleep(deadline - now);
        return;
    }
    let late = now - deadline;
    let late_us = late.as_secs_f64() * 1e6;
    if late_us > report.max_late_us {
        report.max_late_us = late_us;
    }
    if late > Duration::from_nanos(ts_ns) {
        report.overruns += 1;
    }
}

/// Publish the rig's frame as sample `index` (current, encoder, auxiliary encoders), noting
/// first whether anyone listens, as zenoh's routing tables say just before the puts.
fn publish_frame(
    out: &Outputs<'_>,
    f: &flexlab_model::SensorFrame,
    index: u64,
    time_ns: u64,
    report: &mut RigNodeReport,
) -> Result<(), NodeError> {
    if !matching(&out.encoder)? {
        match report.unmatched.last_mut() {
            Some((_, last)) if last.checked_add(1) == Some(index) => *last = index,
            _ => report.unmatched.push((index, index)),
        }
    }
    if matching(&out.aux)? {
        report.aux_matched_samples += 1;
    }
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
    Ok(())
}

/// The command for sample `at` from the controller: waited for (lockstep) or polled, the
/// watchdog checked, its events published. `None`: `stop` was set while waiting.
fn received_command(
    input: &mut CommandInput<'_>,
    pace: Pace,
    at: (u64, u64),
    stop: &AtomicBool,
    out: &Outputs<'_>,
    lat: &mut LatencyTracker,
    report: &mut RigNodeReport,
) -> Result<Option<f64>, NodeError> {
    let index = at.0;
    let waited = match pace {
        Pace::Lockstep { timeout } => input.wait(index, timeout, stop, lat)?,
        Pace::Realtime | Pace::Free => {
            input.poll(index, lat);
            Waited::Command
        }
    };
    if let Some(trip) = input.check_watchdog(index, lat) {
        tracing::warn!(
            index,
            last_index = trip.last.index,
            "command watchdog: no valid command for {} ms after {} A; applying 0 A",
            trip.silence.as_millis(),
            trip.last.current
        );
        event(out, at, "command-watchdog", trip_detail(&trip))?;
    }
    for (kind, detail) in input.pending.drain(..) {
        event(out, at, kind, detail)?;
    }
    match waited {
        Waited::Command => {}
        Waited::Stopped => return Ok(None),
        Waited::Timeout { timeout } => {
            let applied = input.applied();
            report.lockstep_timeouts += 1;
            tracing::warn!(
                index,
                "lockstep: no command within {timeout:?}; holding {applied} A"
            );
            event(
                out,
                at,
                "lockstep-timeout",
                format!(
                    "no command for sample {index} within {} ms; held {applied} A",
                    timeout.as_millis()
                ),
            )?;
        }
    }
    Ok(Some(input.applied()))
}

/// The `stop` event's detail: the run's final counts.
fn stop_detail(report: &RigNodeReport, last_word: &str) -> String {
    format!(
        "samples={} overruns={} lockstep_timeouts={} last_index={last_word} \
         commands_applied={} watchdog_trips={} final_command={} rejected_commands={} \
         rejected_by_reason={} conflicting_commands={} duplicate_commands={} \
         stale_commands={} saturated_commands={}",
        report.samples,
        report.overruns,
        report.lockstep_timeouts,
        report.commands_applied,
        report.watchdog_trips,
        report.final_command,
        report.rejected_commands.total(),
        report.rejected_commands.by_reason(),
        report.conflicting_commands,
        report.duplicate_commands,
        report.stale_commands,
        report.saturated_commands,
    )
}

/// How many samples late a command may be: the watchdog's length in periods (an older
/// command is one the watchdog would already have cut), at least 1; 1000 without a
/// watchdog. The rig node's and the UDP bridge's command gates both use it.
pub(crate) fn late_window(watchdog: Option<Duration>, ts_ns: u64) -> u64 {
    match watchdog {
        None => 1000,
        Some(w) => u64::try_from(w.as_nanos().div_ceil(u128::from(ts_ns.max(1))))
            .unwrap_or(u64::MAX)
            .max(1),
    }
}

fn trip_detail(trip: &Trip) -> String {
    format!(
        "last_index={} last_current={} silence_ms={}: no valid command; applying 0 A",
        trip.last.index,
        trip.last.current,
        trip.silence.as_millis()
    )
}

fn fill_command_counts(report: &mut RigNodeReport, input: &CommandInput<'_>) {
    let c = input.gate.counts();
    report.commands_received = c.received;
    report.commands_applied = c.applied;
    report.stale_commands = c.stale;
    report.duplicate_commands = c.duplicate;
    report.conflicting_commands = c.conflicting;
    report.saturated_commands = c.saturated;
    report.rejected_commands = c.rejected;
    report.watchdog_trips = input.watchdog.trips();
}

/// Wait until `n` recorders of `rig_id` are present, or `timeout`.
fn wait_for_recorders(
    presence: &Participants,
    rig_id: &str,
    n: usize,
    timeout: Duration,
    stop: &AtomicBool,
) -> Result<(), NodeError> {
    let started = Instant::now();
    loop {
        let present = presence.recorders().present.len();
        if present >= n || stop.load(Ordering::Relaxed) {
            return Ok(());
        }
        if started.elapsed() >= timeout {
            return Err(NodeError::Invalid(format!(
                "{present} of {n} recorders present on {}/{rig_id}/alive/recorder/* after {:.1} s",
                flexlab_schemas::KEY_PREFIX,
                timeout.as_secs_f64()
            )));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A command sample and the instant it arrived.
type Arrived = (Instant, zenoh::sample::Sample);

/// How a lockstep wait ended.
enum Waited {
    /// A command for the sample (or the next one) was applied.
    Command,
    /// The timeout passed.
    Timeout { timeout: Duration },
    /// `stop` was set.
    Stopped,
}

/// The received commands: judged, applied, watched.
struct CommandInput<'r> {
    rx: &'r Receiver<Arrived>,
    gate: CommandGate,
    watchdog: CommandWatchdog,
    /// The newest applied command (A).
    held: f64,
    /// The first conflict: `(index, kept, refused)`.
    first_conflict: Option<(u64, f64, f64)>,
    /// Events to publish: `(kind, detail)`.
    pending: Vec<(&'static str, String)>,
}

impl<'r> CommandInput<'r> {
    /// The input of a rig `cfg` run with `opts` (sample period `ts_ns`): commands from
    /// `rx` judged by a gate ([`CommandGate`]: the current limit, how late a command may
    /// be) and watched by the command watchdog, 0 A held until the first.
    fn new(rx: &'r Receiver<Arrived>, cfg: &RigConfig, opts: &RigNodeOptions, ts_ns: u64) -> Self {
        CommandInput {
            rx,
            gate: CommandGate::new(
                cfg.current_limit,
                late_window(opts.command_watchdog, ts_ns),
                opts.start_index,
            ),
            watchdog: CommandWatchdog::new(opts.command_watchdog),
            held: 0.0,
            first_conflict: None,
            pending: Vec::new(),
        }
    }

    /// The current to apply now: the held command, or zero after a watchdog trip.
    fn applied(&self) -> f64 {
        if self.watchdog.tripped() {
            0.0
        } else {
            self.held
        }
    }

    /// Judge one received command while deciding sample `k`; the index it applied.
    fn take(&mut self, (at, sample): Arrived, k: u64, lat: &mut LatencyTracker) -> Option<u64> {
        let verdict = self.gate.judge_payload(&sample.payload().to_bytes(), k);
        match verdict {
            Verdict::Apply {
                index,
                current,
                saturated,
            } => {
                lat.arrived(index, at);
                self.held = current;
                if saturated {
                    tracing::debug!(index, current, "command beyond the current limit");
                }
                if let Some(trip) = self.watchdog.valid(index, current, at) {
                    let silence = at.saturating_duration_since(trip.last.at);
                    tracing::info!(index, "valid commands again: {current} A");
                    self.pending.push((
                        "command-resumed",
                        format!(
                            "index={index} current={current} silence_ms={} after the watchdog \
                             applied 0 A from last_index={}",
                            silence.as_millis(),
                            trip.last.index
                        ),
                    ));
                }
                Some(index)
            }
            Verdict::Stale { index } => {
                lat.arrived(index, at);
                None
            }
            Verdict::Duplicate { .. } => None,
            Verdict::Conflicting {
                index,
                kept,
                refused,
            } => {
                if self.first_conflict.is_none() {
                    tracing::warn!(
                        index,
                        "a different command for a sample that already had one (another \
                         publisher?): kept {kept} A, refused {refused} A"
                    );
                    self.first_conflict = Some((index, kept, refused));
                }
                None
            }
            Verdict::Rejected(why) => {
                if self.gate.counts().rejected.total() == 1 {
                    tracing::warn!(k, "refused a command ({why:?}); further ones are counted");
                }
                None
            }
        }
    }

    /// Judge every command received so far, deciding sample `k`.
    fn poll(&mut self, k: u64, lat: &mut LatencyTracker) {
        while let Ok(arrived) = self.rx.try_recv() {
            self.take(arrived, k, lat);
        }
    }

    /// Lockstep: wait for the command of sample `index`.
    fn wait(
        &mut self,
        index: u64,
        timeout: Duration,
        stop: &AtomicBool,
        lat: &mut LatencyTracker,
    ) -> Result<Waited, NodeError> {
        // Already answered (a valid command for this sample came with the previous one).
        if self.gate.newest().is_some_and(|n| n >= index) {
            return Ok(Waited::Command);
        }
        // A timeout past the end of the clock waits forever.
        let deadline = Instant::now().checked_add(timeout);
        loop {
            let now = Instant::now();
            if stop.load(Ordering::Relaxed) {
                return Ok(Waited::Stopped);
            }
            if deadline.is_some_and(|d| now >= d) {
                return Ok(Waited::Timeout { timeout });
            }
            let slice = deadline
                .map_or(Duration::MAX, |d| d - now)
                .min(Duration::from_millis(50));
            let arrived = match self.rx.recv_timeout(slice) {
                Ok(x) => x,
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(NodeError::Invalid("the command subscriber closed".into()))
                }
            };
            if self.take(arrived, index, lat).is_some_and(|i| i >= index) {
                return Ok(Waited::Command);
            }
        }
    }

    /// Check the watchdog after sample `published` was published.
    fn check_watchdog(&mut self, published: u64, lat: &LatencyTracker) -> Option<Trip> {
        let last = self.watchdog.last()?;
        let due = last
            .index
            .checked_add(1)
            .filter(|&next| next <= published)
            .map(|next| lat.published_at(next).unwrap_or(last.at));
        self.watchdog.check(Instant::now(), due)
    }
}
