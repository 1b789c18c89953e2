//! The recorder loop (`flexlab record`): subscribe to `flexlab/<rig-id>/**` and hand every
//! message to a [`RecordSink`] (the log layer's session writer) with
//! `log_time` = receive time and `publish_time` = the sample time carried in the message.
//!
//! - Receive time is read in the zenoh callback, when the message arrives, by the clock the
//!   caller passes in; the callback pushes into a bounded queue and blocks when it is full,
//!   so a slow disk back-pressures the publisher (reliable + `CongestionControl::Block`)
//!   instead of dropping.
//! - The rig configuration comes from a `get` on `…/config` (at start and every
//!   [`CONFIG_REQUERY`], so a rig that starts or restarts later is covered) and from the
//!   `put` a rig makes when it starts; it goes to [`RecordSink::rig_config`] once per
//!   distinct text.
//! - Live counters per channel ([`ChannelCounters`]): messages, bytes, missing and repeated
//!   sample indices as seen on arrival. The authoritative gap report is the log layer's,
//!   at close.
//! - Nothing received is adopted blindly: a message whose stamp cannot be read, that does
//!   not decode as its channel's protobuf message or lacks its values (an `aux/encoders`
//!   message without one position per chain mass), is kept off the sample channels,
//!   counted by key and reason ([`RecordSink::quarantine`], [`RecordStats::quarantined`]).
//!   Each sample channel's indexes go through the one gate for sample streams
//!   (`flexlab_pipeline::gate::SampleGate`): a sample that continues the channel's stream
//!   is written; anything else (far ahead; backwards: a repeat, a conflicting copy, a rig
//!   restarted from 0 whose `start` event was lost) is held as a
//!   candidate and decided as a unit — quarantined (`index-ahead`, `duplicate`, `conflict`,
//!   `index-behind`: its first sample's reason) when the stream's next sample shows it was
//!   not the rig's, written when it keeps coming for 50 ms while the stream is silent (a
//!   rig that really jumped loses nothing). So no forged sample, however many, costs a
//!   genuine one. A `stop` event is believed only when it fits what was written, and
//!   revoked when a later sample contradicts it ([`run`]); the rig's `start` events begin
//!   new runs in the gap accounting.
//! - Presence ([`presence`]): the recorder declares its liveliness token and answers the
//!   rig's drain query; it follows the rig's token, so a rig that vanishes (killed, link
//!   lost) ends an `until_stop` recording with [`Ending::RigVanished`], and no rig within
//!   `wait_rig` gives [`Ending::NoRig`]. The rig's `stop` event names its last index: what
//!   did not arrive up to it, the tail included, is missing in the gap report.
//! - Stops when `stop` is set (SIGINT / SIGTERM in the CLI), after `duration`, at the rig's
//!   stop (`until_stop`; a controller's or an experiment's stop ends it only once the
//!   rig's samples have stopped too, so a rig running on past its controller is not cut
//!   off), when the rig vanished (`until_stop`) or when no rig appeared;
//!   messages already received are written before it returns ([`RecordStats::ending`]
//!   says which).

pub mod counters;
pub mod presence;
pub mod run;

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TryRecvError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use flexlab_schemas::presence::{drain_key, participant_token, rig_token, Role};
use flexlab_schemas::wire::WireMerge;
use flexlab_schemas::{
    peek_stamp, rig_wildcard, validate_rig_id, ActuatorEncoder, AuxEncoders, ControllerEstimate,
    CurrentCommand, MotorCurrent, SessionEvent, Stamp, Topic,
};
use prost::Message;
use zenoh::liveliness::LivelinessToken;
use zenoh::query::Queryable;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::error::NodeError;
pub use counters::ChannelCounters;
use flexlab_pipeline::gate::{digest, GateLimits, Judgement, SampleGate, Settled};
use presence::DrainState;
use run::{classify, participant_stop_plausible, rig_stop_plausible, RunEvent};

/// Default [`RecordOptions::max_jump`]: about 17 minutes at 1 kHz, far beyond any genuine
/// start of a run, far below the 2^63 of a forged index.
pub const DEFAULT_MAX_JUMP: u64 = 1_000_000;

/// Where the recorder loop writes (implemented for the log layer's session writer).
pub trait RecordSink {
    /// Write one message of `topic`.
    fn write_message(
        &mut self,
        topic: Topic,
        rig_id: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        index: u64,
        payload: &[u8],
    ) -> Result<(), String>;
    /// The rig configuration (TOML) for the file's metadata.
    fn rig_config(&mut self, toml: &str) -> Result<(), String>;
    /// Called about every [`TICK`] with the receive-time clock, so time-bounded chunks
    /// close on time even when nothing arrives.
    fn tick(&mut self, _now_ns: u64) -> Result<(), String> {
        Ok(())
    }
    /// The rig announced a new run numbered from `first` (its `start` event, called before
    /// the event is written).
    fn start_run(&mut self, _rig_id: &str, _first: Option<u64>) -> Result<(), String> {
        Ok(())
    }
    /// The rig announced `last` as the last index of its run on `topic` (its `stop` event).
    fn expect_last(&mut self, _rig_id: &str, _topic: Topic, _last: u64) -> Result<(), String> {
        Ok(())
    }
    /// A message kept off the sample channels, with why.
    fn quarantine(&mut self, _key: &str, _reason: &str, _log_time_ns: u64, _payload: &[u8]) {}
}

/// How often the recorder asks for the rig configuration again.
pub const CONFIG_REQUERY: Duration = Duration::from_secs(2);

/// Longest sleep of the loop when nothing is queued.
pub const POLL: Duration = Duration::from_millis(5);

/// How often the loop calls [`RecordSink::tick`].
pub const TICK: Duration = Duration::from_millis(10);

impl<W: std::io::Write + std::io::Seek> RecordSink for flexlab_recorder::SessionWriter<W> {
    fn write_message(
        &mut self,
        topic: Topic,
        rig_id: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        index: u64,
        payload: &[u8],
    ) -> Result<(), String> {
        self.write(topic, rig_id, log_time_ns, publish_time_ns, index, payload)
            .map_err(|e| e.to_string())
    }
    fn rig_config(&mut self, toml: &str) -> Result<(), String> {
        self.set_rig_config(toml).map_err(|e| e.to_string())
    }
    fn tick(&mut self, now_ns: u64) -> Result<(), String> {
        flexlab_recorder::SessionWriter::tick(self, now_ns)
            .map(|_| ())
            .map_err(|e| e.to_string())
    }
    fn start_run(&mut self, rig_id: &str, first: Option<u64>) -> Result<(), String> {
        flexlab_recorder::SessionWriter::start_run(self, rig_id, first).map_err(|e| e.to_string())
    }
    fn expect_last(&mut self, rig_id: &str, topic: Topic, last: u64) -> Result<(), String> {
        flexlab_recorder::SessionWriter::expect_last(self, rig_id, topic, last)
            .map_err(|e| e.to_string())
    }
    fn quarantine(&mut self, key: &str, reason: &str, log_time_ns: u64, payload: &[u8]) {
        flexlab_recorder::SessionWriter::quarantine(self, key, reason, log_time_ns, payload)
    }
}

/// A sink that only counts (benchmarks of the transport alone).
#[derive(Debug, Default, Clone)]
pub struct CountingSink {
    /// Messages written.
    pub messages: u64,
    /// Payload bytes written.
    pub bytes: u64,
    /// Configurations received.
    pub configs: u64,
    /// Messages quarantined.
    pub quarantined: u64,
}

impl RecordSink for CountingSink {
    fn write_message(
        &mut self,
        _topic: Topic,
        _rig_id: &str,
        _log_time_ns: u64,
        _publish_time_ns: u64,
        _index: u64,
        payload: &[u8],
    ) -> Result<(), String> {
        self.messages = self.messages.saturating_add(1);
        self.bytes = self.bytes.saturating_add(payload.len() as u64);
        Ok(())
    }
    fn rig_config(&mut self, _toml: &str) -> Result<(), String> {
        self.configs += 1;
        Ok(())
    }
    fn quarantine(&mut self, _key: &str, _reason: &str, _log_time_ns: u64, _payload: &[u8]) {
        self.quarantined += 1;
    }
}

/// What the recorder loop does.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// The rig to record.
    pub rig_id: String,
    /// Stop after this long (`None`: until `stop`).
    pub duration: Option<Duration>,
    /// How long a `get` on `…/config` may take.
    pub config_timeout: Duration,
    /// Receive queue between zenoh and the writer (messages).
    pub queue: usize,
    /// How often the status callback is called.
    pub status_interval: Duration,
    /// Stop once the rig (or an experiment) announces the end of its run — a plausible
    /// `stop` event on `…/events` ([`run`]) — after [`STOP_LINGER`] for the messages still
    /// in flight; or once the rig vanished without one, after `vanish_linger`
    /// ([`Ending::RigVanished`]).
    pub until_stop: bool,
    /// Where a channel's first sample of a run may be: within this many indexes of the
    /// run's announced start (or of the rig's other channels). Later samples are judged by
    /// the sample gate.
    pub max_jump: u64,
    /// Give up ([`Ending::NoRig`]) when neither the rig's liveliness token nor any message
    /// of the rig appeared within this long (`None`: wait for ever).
    pub wait_rig: Option<Duration>,
    /// How long the recorder keeps receiving after the rig's token was withdrawn without a
    /// `stop` event (with `until_stop`) before it ends.
    pub vanish_linger: Duration,
    /// Declare the recorder's liveliness token and drain queryable ([`presence`]).
    pub presence: bool,
}

/// After a `stop` event (with [`RecordOptions::until_stop`]), how long the recorder keeps
/// receiving before it closes.
pub const STOP_LINGER: Duration = Duration::from_millis(500);

/// Default [`RecordOptions::vanish_linger`].
pub const VANISH_LINGER: Duration = Duration::from_millis(500);

impl RecordOptions {
    /// Defaults: until stopped, 2 s for the configuration, a 65 536-message queue, status
    /// every 500 ms, [`DEFAULT_MAX_JUMP`], no `wait_rig`, presence declared.
    pub fn new(rig_id: impl Into<String>) -> Self {
        Self {
            rig_id: rig_id.into(),
            duration: None,
            config_timeout: Duration::from_secs(2),
            queue: 1 << 16,
            status_interval: Duration::from_millis(500),
            until_stop: false,
            max_jump: DEFAULT_MAX_JUMP,
            wait_rig: None,
            vanish_linger: VANISH_LINGER,
            presence: true,
        }
    }
}

/// Why the recorder loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Ending {
    /// `stop` was set (SIGINT / SIGTERM).
    #[default]
    Stopped,
    /// After `duration`.
    Duration,
    /// At the end of the run a plausible `stop` event announced (`until_stop`).
    RunStop,
    /// The rig's liveliness token was withdrawn without a `stop` event (`until_stop`);
    /// `after`: the highest index received from the rig in its run.
    RigVanished { after: Option<u64> },
    /// No rig token and no message of the rig within `wait_rig` (seconds).
    NoRig { waited_s: f64 },
}

/// A snapshot of the recorder loop.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordStats {
    /// Time since the loop started (s).
    pub elapsed_s: f64,
    /// Per channel (messages written; quarantined ones counted apart).
    pub channels: BTreeMap<Topic, ChannelCounters>,
    /// Configurations received (distinct texts).
    pub configs: u64,
    /// Messages on keys under the rig that are not flexlab topics (quarantined).
    pub unknown_keys: u64,
    /// Messages whose stamp could not be read or that did not decode (quarantined).
    pub undecodable: u64,
    /// Quarantined messages by reason (every key).
    pub quarantined: BTreeMap<String, u64>,
    /// `stop` events not believed ([`run`]): implausible or malformed.
    pub stops_ignored: u64,
    /// `stop` events believed, then contradicted by a later sample.
    pub stops_revoked: u64,
    /// Candidate streams the sample gates quarantined as a unit (refuted by the stream).
    pub runs_refuted: u64,
    /// Candidate streams the sample gates followed (a rig that jumped).
    pub runs_followed: u64,
    /// Rig runs begun (`start` events with `start_index=`).
    pub runs: u64,
    /// The rig's liveliness token or a message of the rig was seen.
    pub rig_seen: bool,
    /// Times the rig's liveliness token was withdrawn.
    pub rig_vanished: u64,
    /// At the end, the rig's token was withdrawn and its run had no `stop` event.
    pub rig_gone_without_stop: bool,
    /// The highest index received from the rig's channels in its current run.
    pub rig_highest: Option<u64>,
    /// The last index of the run, from the rig's believed `stop` event.
    pub rig_last_index: Option<u64>,
    /// The first index of the current run, from the rig's `start` event.
    pub run_start: Option<u64>,
    /// The samples the current run plans, from the rig's `start` event (`None`: a run
    /// until stopped, or a rig that does not say).
    pub run_planned: Option<u64>,
    /// The first sample came without a `start` event: the head of the run is unknown.
    pub joined_late: bool,
    /// The recorder's name in its liveliness token and drain key (the zenoh session id).
    pub recorder_name: String,
    /// Why the loop ended.
    pub ending: Ending,
}

impl RecordStats {
    /// Samples of the rig's run that never arrived on `topic`, one of the rig's own sample
    /// channels: before the first received (from the run's announced start), in the gaps,
    /// after the last received (to the last index its `stop` names). `None` on another
    /// channel or one that received nothing.
    pub fn never_received(&self, topic: Topic) -> Option<u64> {
        if !RIG_SAMPLE_TOPICS.contains(&topic) {
            return None;
        }
        let c = self.channels.get(&topic)?;
        let (first, last) = (c.first_index?, c.last_index?);
        let head = self.run_start.map_or(0, |s| first.saturating_sub(s));
        let tail = self.rig_last_index.map_or(0, |l| l.saturating_sub(last));
        Some(c.missing.saturating_add(head).saturating_add(tail))
    }

    /// The last index of the run as far as this recorder knows it: the one the rig's `stop`
    /// named, else the last its `start` planned (`start_index + samples − 1`; the run may
    /// have ended sooner, so a tail counted to it is an upper bound), and whether it is
    /// the planned one.
    pub fn run_last_index(&self) -> Option<(u64, bool)> {
        if let Some(l) = self.rig_last_index {
            return Some((l, false));
        }
        let (start, n) = (self.run_start?, self.run_planned?);
        Some((start.checked_add(n.checked_sub(1)?)?, true))
    }

    /// [`never_received`](Self::never_received) with the tail counted to
    /// [`run_last_index`](Self::run_last_index) — the planned end where no `stop` came —
    /// and whether it was the planned end.
    pub fn never_received_to_end(&self, topic: Topic) -> Option<(u64, bool)> {
        let known = self.never_received(topic)?;
        let Some((end, planned)) = self.run_last_index().filter(|(_, p)| *p) else {
            return Some((known, false));
        };
        let last = self.channels.get(&topic)?.last_index?;
        Some((known.saturating_add(end.saturating_sub(last)), planned))
    }

    /// Messages over every channel.
    pub fn messages(&self) -> u64 {
        self.channels
            .values()
            .fold(0, |a, c| a.saturating_add(c.messages))
    }
    /// Payload bytes over every channel.
    pub fn bytes(&self) -> u64 {
        self.channels
            .values()
            .fold(0, |a, c| a.saturating_add(c.bytes))
    }
    /// Missing indices over every channel, as seen live.
    pub fn missing(&self) -> u64 {
        self.channels
            .values()
            .fold(0, |a, c| a.saturating_add(c.missing))
    }
    /// Quarantined messages over every key.
    pub fn quarantined_total(&self) -> u64 {
        self.quarantined
            .values()
            .fold(0, |a, n| a.saturating_add(*n))
    }
}

/// Whether gaps are counted on `topic` (one message per sample; events are sparse).
pub fn per_sample(topic: Topic) -> bool {
    !matches!(topic, Topic::Events | Topic::Config)
}

/// The rig's own per-sample channels (always published by a rig).
const RIG_SAMPLE_TOPICS: [Topic; 3] = [
    Topic::ActuatorCurrent,
    Topic::ActuatorEncoder,
    Topic::AuxEncoders,
];

struct Received {
    log_time_ns: u64,
    sample: zenoh::sample::Sample,
}

/// What the zenoh callbacks hand the loop, in one queue so the order is zenoh's.
enum Item {
    Message(Received),
    /// The rig's liveliness token appeared (`true`) or was withdrawn.
    Rig(bool),
}

/// Nanoseconds since the Unix epoch on the system clock (0 if the clock is before 1970).
pub fn unix_time_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// A believed `stop` event, held until the recording ends or a new run begins (a later
/// sample above it revokes it).
struct HeldStop {
    log_time_ns: u64,
    stamp: Stamp,
    payload: Vec<u8>,
    /// `Some(last)`: the rig's (`last` its last index, if any); `None`: a participant's.
    rig: Option<Option<u64>>,
}

/// A sample held by its channel's gate as part of a candidate stream.
struct HeldSample {
    log_time_ns: u64,
    stamp: Stamp,
    payload: Vec<u8>,
}

/// Decoders reused for the structural check of every sample (no allocation per message).
#[derive(Default)]
struct Decoders {
    /// Masses of the chain, from the rig's configuration (`None` until it arrives).
    chain_masses: Option<usize>,
    current: MotorCurrent,
    encoder: ActuatorEncoder,
    aux: AuxEncoders,
    command: CurrentCommand,
    estimate: ControllerEstimate,
}

impl Decoders {
    /// Whether `payload` is `topic`'s message with its values: `Err(reason)` otherwise. An
    /// `aux/encoders` message has one position per chain mass (at least one while the
    /// configuration is not known).
    fn check(&mut self, topic: Topic, payload: &[u8]) -> Result<(), &'static str> {
        fn merge<M: WireMerge + Message>(m: &mut M, p: &[u8]) -> Result<(), &'static str> {
            m.clear();
            m.merge_wire(p).map_err(|_| "decode")
        }
        let complete = match topic {
            Topic::ActuatorCurrent => {
                merge(&mut self.current, payload)?;
                self.current.current.is_some()
            }
            Topic::ActuatorEncoder => {
                merge(&mut self.encoder, payload)?;
                self.encoder.position.is_some() && self.encoder.velocity.is_some()
            }
            Topic::AuxEncoders => {
                merge(&mut self.aux, payload)?;
                let n = self.aux.positions.len();
                self.chain_masses.map_or(n > 0, |m| n == m)
            }
            Topic::CommandCurrent => {
                merge(&mut self.command, payload)?;
                self.command.current.is_some()
            }
            Topic::ControllerEstimate => {
                merge(&mut self.estimate, payload)?;
                true
            }
            Topic::Events | Topic::Config => true,
        };
        if complete {
            Ok(())
        } else {
            Err("incomplete")
        }
    }
}

fn slot(topic: Topic) -> usize {
    Topic::ALL.iter().position(|t| *t == topic).unwrap_or(0)
}

/// The loop's state between messages.
struct Recorder<'a, S: RecordSink + ?Sized> {
    sink: &'a mut S,
    opts: &'a RecordOptions,
    stats: RecordStats,
    last_config: Option<String>,
    gates: [SampleGate<HeldSample>; 7],
    decoders: Decoders,
    drain: Arc<DrainState>,
    /// The current run's announced first index.
    run_start: Option<u64>,
    /// Highest index accepted on any per-sample channel in this run.
    run_highest: Option<u64>,
    /// Highest `command/current` index accepted in this run.
    command_highest: Option<u64>,
    /// The rig publishes `command/current` itself (built-in input).
    rig_publishes_command: bool,
    /// A rig `stop` was believed in this run.
    run_stopped: bool,
    held: Option<HeldStop>,
    /// The index of the last participant `stop` believed in this run (a controller's: its
    /// last command).
    participant_stop: Option<u64>,
    /// When a believed stop ends the recording (`until_stop`).
    stop_end: Option<Instant>,
    /// When a vanished rig ends the recording (`until_stop`).
    vanish_end: Option<Instant>,
    warned_late: bool,
    /// Whether the note that the rig runs on after a participant's stop was given.
    warned_runs_on: bool,
}

impl<S: RecordSink + ?Sized> Recorder<'_, S> {
    fn quarantine(
        &mut self,
        key: &str,
        topic: Option<Topic>,
        reason: &str,
        log_time_ns: u64,
        payload: &[u8],
    ) {
        let n = self
            .stats
            .quarantined
            .entry(reason.to_string())
            .or_insert(0);
        *n = n.saturating_add(1);
        if let Some(t) = topic {
            self.stats.channels.entry(t).or_default().quarantine();
        }
        if self.stats.quarantined_total() <= 3 {
            tracing::warn!(key, reason, "message kept off the sample channels");
        }
        self.sink.quarantine(key, reason, log_time_ns, payload);
    }

    fn write(
        &mut self,
        topic: Topic,
        log_time_ns: u64,
        stamp: Stamp,
        payload: &[u8],
    ) -> Result<(), NodeError> {
        self.sink
            .write_message(
                topic,
                &self.opts.rig_id,
                log_time_ns,
                stamp.time_ns,
                stamp.index,
                payload,
            )
            .map_err(NodeError::Log)?;
        self.stats.channels.entry(topic).or_default().observe(
            stamp.index,
            payload.len(),
            per_sample(topic),
        );
        Ok(())
    }

    /// Write the held `stop` event and, for the rig's, count its tail.
    fn release_held(&mut self) -> Result<(), NodeError> {
        let Some(h) = self.held.take() else {
            return Ok(());
        };
        self.write(Topic::Events, h.log_time_ns, h.stamp, &h.payload)?;
        if let Some(Some(last)) = h.rig {
            self.stats.rig_last_index = Some(last);
            let command = self.rig_publishes_command.then_some(Topic::CommandCurrent);
            for t in RIG_SAMPLE_TOPICS.into_iter().chain(command) {
                self.sink
                    .expect_last(&self.opts.rig_id, t, last)
                    .map_err(NodeError::Log)?;
            }
        }
        Ok(())
    }

    /// A sample above a held `stop` proves it was not the end of the run.
    fn check_revocation(&mut self, topic: Topic, index: u64) {
        let revoked = match &self.held {
            Some(HeldStop {
                rig: Some(last), ..
            }) => RIG_SAMPLE_TOPICS.contains(&topic) && last.is_none_or(|n| index > n),
            Some(HeldStop {
                rig: None, stamp, ..
            }) => topic == Topic::CommandCurrent && index > stamp.index,
            None => false,
        };
        if !revoked {
            // A participant's stop (a controller's, an experiment's) ends the recording
            // only once the rig has stopped publishing too: while its samples still come,
            // the linger starts again, so a rig that runs on past the controller is
            // recorded to its own stop (or until it falls silent), never cut off unseen.
            if self.held.as_ref().is_some_and(|h| h.rig.is_none())
                && RIG_SAMPLE_TOPICS.contains(&topic)
                && self.opts.until_stop
            {
                if !self.warned_runs_on {
                    self.warned_runs_on = true;
                    tracing::info!(
                        "the rig runs on after a participant's stop: recording until it stops \
                         or falls silent for {} ms",
                        STOP_LINGER.as_millis()
                    );
                }
                self.stop_end = Some(Instant::now() + STOP_LINGER);
            }
            return;
        }
        if let Some(h) = self.held.take() {
            tracing::warn!(
                index = h.stamp.index,
                "a `stop` event was contradicted by sample {index} on {topic}: not the end of the run"
            );
            self.stats.stops_revoked = self.stats.stops_revoked.saturating_add(1);
            if h.rig.is_some() {
                self.run_stopped = false;
            }
            self.stop_end = None;
            let key = Topic::Events.key(&self.opts.rig_id);
            self.quarantine(
                &key,
                Some(Topic::Events),
                "stop-contradicted",
                h.log_time_ns,
                &h.payload,
            );
        }
    }

    fn rig_liveliness(&mut self, alive: bool) {
        if alive {
            self.stats.rig_seen = true;
            self.stats.rig_gone_without_stop = false;
            self.vanish_end = None;
            return;
        }
        self.stats.rig_vanished = self.stats.rig_vanished.saturating_add(1);
        if self.run_stopped {
            return;
        }
        self.stats.rig_gone_without_stop = true;
        let after = self.stats.rig_highest;
        tracing::warn!(
            "rig {} vanished {}without a stop event",
            self.opts.rig_id,
            after.map_or(String::new(), |k| format!("after sample {k} "))
        );
        if self.opts.until_stop {
            self.vanish_end = Some(Instant::now() + self.opts.vanish_linger);
        }
    }

    fn handle(&mut self, msg: Received) -> Result<(), NodeError> {
        let key = msg.sample.key_expr().as_str();
        let payload = msg.sample.payload().to_bytes();
        let log_time_ns = msg.log_time_ns;
        let topic = match Topic::from_key(key) {
            Some((id, topic)) if id == self.opts.rig_id => topic,
            _ => {
                self.stats.unknown_keys = self.stats.unknown_keys.saturating_add(1);
                self.quarantine(key, None, "unknown-key", log_time_ns, &payload);
                return Ok(());
            }
        };
        self.stats.rig_seen = true;
        if topic == Topic::Config {
            return match std::str::from_utf8(&payload) {
                Ok(text) => self.take_config(text.to_string()),
                Err(_) => {
                    self.quarantine(key, None, "config-not-utf8", log_time_ns, &payload);
                    Ok(())
                }
            };
        }
        let stamp = match peek_stamp(&payload) {
            Ok(s) => s,
            Err(_) => {
                self.stats.undecodable = self.stats.undecodable.saturating_add(1);
                self.quarantine(key, Some(topic), "stamp", log_time_ns, &payload);
                return Ok(());
            }
        };
        if topic == Topic::Events {
            return self.event(key, log_time_ns, stamp, &payload);
        }
        if let Err(reason) = self.decoders.check(topic, &payload) {
            self.stats.undecodable = self.stats.undecodable.saturating_add(1);
            self.quarantine(key, Some(topic), reason, log_time_ns, &payload);
            return Ok(());
        }
        let gate = &mut self.gates[slot(topic)];
        let max_jump = self.opts.max_jump;
        let anchor = match (gate.last(), self.run_start) {
            (Some(_), _) => None,
            (None, Some(s)) if self.run_highest.is_none() => Some((s, s.saturating_add(max_jump))),
            (None, _) => self
                .run_highest
                .map(|h| (h.saturating_sub(max_jump), h.saturating_add(max_jump))),
        };
        match gate.judge(stamp.index, digest(&payload), log_time_ns, anchor) {
            Judgement::Pass => self.accept(topic, log_time_ns, stamp, &payload)?,
            Judgement::Hold => gate.hold(
                stamp.index,
                HeldSample {
                    log_time_ns,
                    stamp,
                    payload: payload.to_vec(),
                },
            ),
            Judgement::Refuse(r) => {
                self.quarantine(key, Some(topic), r.reason(), log_time_ns, &payload);
            }
        }
        self.settle(topic)
    }

    /// Write a sample its channel's gate passed.
    fn accept(
        &mut self,
        topic: Topic,
        log_time_ns: u64,
        stamp: Stamp,
        payload: &[u8],
    ) -> Result<(), NodeError> {
        self.write(topic, log_time_ns, stamp, payload)?;
        let index = stamp.index;
        self.drain.written(topic, index);
        self.run_highest = Some(self.run_highest.map_or(index, |h| h.max(index)));
        if RIG_SAMPLE_TOPICS.contains(&topic) {
            if self.stats.rig_highest.is_none() && self.run_start.is_none() && !self.warned_late {
                self.warned_late = true;
                self.stats.joined_late = true;
                tracing::warn!(
                    "joined after the start of the run (first sample {index}, no start event): samples before it are not counted"
                );
            }
            self.stats.rig_highest = Some(self.stats.rig_highest.map_or(index, |h| h.max(index)));
        }
        if topic == Topic::CommandCurrent {
            self.command_highest = Some(self.command_highest.map_or(index, |h| h.max(index)));
        }
        self.check_revocation(topic, index);
        Ok(())
    }

    /// What `topic`'s gate decided: an adopted candidate is written, a refuted one
    /// quarantined as a unit.
    fn settle(&mut self, topic: Topic) -> Result<(), NodeError> {
        let settled = self.gates[slot(topic)].settle();
        self.apply(topic, settled)
    }

    fn apply(
        &mut self,
        topic: Topic,
        settled: Option<Settled<HeldSample>>,
    ) -> Result<(), NodeError> {
        match settled {
            None => Ok(()),
            Some(Settled::Adopted(held)) => {
                if let (Some((first, _)), Some((last, _))) = (held.first(), held.last()) {
                    // A gap of the rig's own stream (the gap report counts it).
                    tracing::debug!(
                        "{topic}: the stream went on at {first}..={last}, away from its last \
                         index, and nothing contradicted it: following it"
                    );
                }
                self.stats.runs_followed = self.stats.runs_followed.saturating_add(1);
                for (_, h) in held {
                    self.accept(topic, h.log_time_ns, h.stamp, &h.payload)?;
                }
                Ok(())
            }
            Some(Settled::Refuted(held, why)) => {
                self.stats.runs_refuted = self.stats.runs_refuted.saturating_add(1);
                let first_ones = self.stats.runs_refuted <= 3;
                if let (Some((first, _)), Some((last, _)), true) =
                    (held.first(), held.last(), first_ones)
                {
                    tracing::warn!(
                        "{topic}: {} samples at {first}..={last} were not the rig's stream (it \
                         went on without them): quarantined",
                        held.len()
                    );
                }
                let key = topic.key(&self.opts.rig_id);
                for (_, h) in held {
                    self.quarantine(&key, Some(topic), why.reason(), h.log_time_ns, &h.payload);
                }
                Ok(())
            }
        }
    }

    /// The end of the input: every gate's pending candidate decided. Each channel ends
    /// where a believed `stop` says ([`SampleGate::finish_at`]): the rig's sample channels
    /// (and its commands, when it publishes them) at the rig's last index, a controller's
    /// command and estimate channels at its stop's index (the estimate one behind the
    /// command): a short tail after a loss just before it is the stream's.
    fn finish_gates(&mut self) -> Result<(), NodeError> {
        let rig_end = self.held.as_ref().and_then(|h| h.rig.flatten());
        let participant_end = self.participant_stop;
        let command = self.rig_publishes_command.then_some(Topic::CommandCurrent);
        for topic in Topic::ALL {
            let end = if RIG_SAMPLE_TOPICS.contains(&topic) || Some(topic) == command {
                rig_end.map(|e| e..=e)
            } else if topic == Topic::CommandCurrent || topic == Topic::ControllerEstimate {
                participant_end.map(|e| e.saturating_sub(1)..=e)
            } else {
                None
            };
            let settled = self.gates[slot(topic)].finish_at(end);
            self.apply(topic, settled)?;
        }
        Ok(())
    }

    fn event(
        &mut self,
        key: &str,
        log_time_ns: u64,
        stamp: Stamp,
        payload: &[u8],
    ) -> Result<(), NodeError> {
        let ev = match SessionEvent::decode(payload) {
            Ok(ev) => ev,
            Err(_) => {
                self.stats.undecodable = self.stats.undecodable.saturating_add(1);
                self.quarantine(key, Some(Topic::Events), "decode", log_time_ns, payload);
                return Ok(());
            }
        };
        let events = Some(Topic::Events);
        match classify(&ev) {
            RunEvent::RigStart {
                start_index,
                publishes_command,
            } => {
                self.release_held()?;
                self.stats.runs = self.stats.runs.saturating_add(1);
                self.run_start = Some(start_index);
                self.stats.run_start = Some(start_index);
                self.stats.run_planned = ev.rig_planned_samples();
                self.run_highest = None;
                self.command_highest = None;
                self.participant_stop = None;
                self.stats.rig_highest = None;
                self.run_stopped = false;
                self.rig_publishes_command = publishes_command;
                for topic in Topic::ALL {
                    self.gates[slot(topic)].reset();
                    self.settle(topic)?;
                }
                self.drain.reset();
                self.sink
                    .start_run(&self.opts.rig_id, Some(start_index))
                    .map_err(NodeError::Log)?;
                self.write(Topic::Events, log_time_ns, stamp, payload)
            }
            RunEvent::RigStop { last } => {
                if !rig_stop_plausible(
                    last,
                    self.stats.rig_highest,
                    self.run_start,
                    self.opts.max_jump,
                ) {
                    tracing::warn!(
                        "ignoring a stop event that does not fit the samples received (last_index {last:?}, highest received {:?})",
                        self.stats.rig_highest
                    );
                    self.stats.stops_ignored = self.stats.stops_ignored.saturating_add(1);
                    self.quarantine(key, events, "stop-implausible", log_time_ns, payload);
                    return Ok(());
                }
                self.release_held()?;
                self.run_stopped = true;
                self.held = Some(HeldStop {
                    log_time_ns,
                    stamp,
                    payload: payload.to_vec(),
                    rig: Some(last),
                });
                self.end_at_stop();
                Ok(())
            }
            RunEvent::BadRigStop => {
                self.stats.stops_ignored = self.stats.stops_ignored.saturating_add(1);
                self.quarantine(key, events, "stop-malformed", log_time_ns, payload);
                Ok(())
            }
            RunEvent::ParticipantStop { index } => {
                // Commands held as a tail after a loss count: the stop may name their end.
                let pending = self.gates[slot(Topic::CommandCurrent)].pending_ahead();
                let newest = self.command_highest.max(pending);
                if !participant_stop_plausible(index, newest, self.run_highest) {
                    tracing::warn!(
                        "ignoring a stop event at {index} that does not fit the commands received (newest {:?})",
                        self.command_highest
                    );
                    self.stats.stops_ignored = self.stats.stops_ignored.saturating_add(1);
                    self.quarantine(key, events, "stop-implausible", log_time_ns, payload);
                    return Ok(());
                }
                self.participant_stop = Some(index);
                if self.held.as_ref().is_some_and(|h| h.rig.is_some()) {
                    // The rig's own stop is held: this one ends nothing more.
                    return self.write(Topic::Events, log_time_ns, stamp, payload);
                }
                self.release_held()?;
                self.held = Some(HeldStop {
                    log_time_ns,
                    stamp,
                    payload: payload.to_vec(),
                    rig: None,
                });
                self.end_at_stop();
                Ok(())
            }
            RunEvent::Other => self.write(Topic::Events, log_time_ns, stamp, payload),
        }
    }

    fn end_at_stop(&mut self) {
        if self.opts.until_stop {
            let linger = Instant::now() + STOP_LINGER;
            self.stop_end = Some(self.stop_end.map_or(linger, |e| e.min(linger)));
        }
    }

    fn take_config(&mut self, text: String) -> Result<(), NodeError> {
        if self.last_config.as_deref() == Some(text.as_str()) {
            return Ok(());
        }
        // The chain's size tells a complete `aux/encoders` message; a configuration that
        // does not parse says nothing about it (it is still logged, as received).
        self.decoders.chain_masses = flexlab_model::RigConfig::from_toml(&text, "the rig's config")
            .ok()
            .map(|c| c.chain.len());
        if self.last_config.is_some() {
            tracing::warn!("the rig configuration changed during the recording");
        }
        self.sink.rig_config(&text).map_err(NodeError::Log)?;
        self.stats.configs = self.stats.configs.saturating_add(1);
        self.last_config = Some(text);
        Ok(())
    }

    /// Whether the recording ends at `now`, and why.
    fn ending(
        &self,
        now: Instant,
        stop: &AtomicBool,
        end: Option<Instant>,
        give_up: Option<Instant>,
        start: Instant,
    ) -> Option<Ending> {
        if stop.load(Ordering::Relaxed) {
            return Some(Ending::Stopped);
        }
        if end.is_some_and(|e| now >= e) {
            return Some(Ending::Duration);
        }
        if self.stop_end.is_some_and(|e| now >= e) {
            return Some(Ending::RunStop);
        }
        if self.vanish_end.is_some_and(|e| now >= e) {
            return Some(Ending::RigVanished {
                after: self.stats.rig_highest,
            });
        }
        if !self.stats.rig_seen && give_up.is_some_and(|g| now >= g) {
            return Some(Ending::NoRig {
                waited_s: start.elapsed().as_secs_f64(),
            });
        }
        None
    }

    fn item(&mut self, item: Item) -> Result<(), NodeError> {
        match item {
            Item::Message(m) => self.handle(m),
            Item::Rig(alive) => {
                self.rig_liveliness(alive);
                Ok(())
            }
        }
    }
}

/// The recorder's liveliness token and the queryable that answers the rig's drain query
/// with what this recorder has received (held for as long as it records).
fn declare_presence(
    session: &Session,
    rig_id: &str,
    name: &str,
    drain: &Arc<DrainState>,
) -> Result<(LivelinessToken, Queryable<()>), NodeError> {
    let token_key = participant_token(rig_id, Role::Recorder, name)
        .map_err(|e| NodeError::Invalid(e.to_string()))?;
    let token = session
        .liveliness()
        .declare_token(token_key.clone())
        .wait()
        .map_err(|e| NodeError::zenoh(format!("declaring {token_key}"), e))?;
    let key = drain_key(rig_id, name);
    let (reply_drain, reply_name, reply_key) = (drain.clone(), name.to_string(), key.clone());
    let queryable = session
        .declare_queryable(key.clone())
        .callback(move |query| {
            let text = reply_drain.reply(&reply_name).encode();
            // On this recorder's own key (the query's is the rig's wildcard).
            if let Err(e) = query.reply(reply_key.clone(), text).wait() {
                tracing::warn!("answering a drain query: {e}");
            }
        })
        .wait()
        .map_err(|e| NodeError::zenoh(format!("declaring the queryable {key}"), e))?;
    Ok((token, queryable))
}

/// Record `opts.rig_id` from `session` into `sink` until `stop`, the duration, or (with
/// `until_stop`) the end of the run; see the module doc.
///
/// `clock` gives the receive time (ns) stamped on each message; `on_status` is called
/// about every `opts.status_interval`.
pub fn record<S, C, F>(
    session: &Session,
    opts: &RecordOptions,
    sink: &mut S,
    stop: &AtomicBool,
    clock: C,
    mut on_status: F,
) -> Result<RecordStats, NodeError>
where
    S: RecordSink + ?Sized,
    C: Fn() -> u64 + Send + Sync + 'static,
    F: FnMut(&RecordStats),
{
    validate_rig_id(&opts.rig_id).map_err(|e| NodeError::Invalid(e.to_string()))?;
    let rig_id = opts.rig_id.as_str();
    let (tx, rx) = sync_channel::<Item>(opts.queue.max(1));
    let clock = Arc::new(clock);
    let subscriber = subscribe_rig(session, rig_id, tx.clone(), clock.clone())?;
    let alive = follow_rig(session, rig_id, tx.clone())?;
    let name = session.zid().to_string();
    let drain = Arc::new(DrainState::default());
    let presence = if opts.presence {
        Some(declare_presence(session, rig_id, &name, &drain)?)
    } else {
        None
    };

    let start = Instant::now();
    let mut rec = Recorder::new(sink, opts, name, drain);
    let config = ConfigQuery {
        session,
        key: Topic::Config.key(rig_id),
        timeout: opts.config_timeout,
        tx,
        clock,
    };
    config.ask()?;
    let ending = rec.run(&rx, &config, stop, start, &mut on_status)?;
    // Stop receiving, then write what already arrived.
    drain_after_undeclaring(&mut rec, &rx, alive, subscriber)?;
    rec.finish_gates()?;
    rec.release_held()?;
    // The recorder leaves the rig's key space: its token goes, the drain stops answering.
    drop(presence);
    rec.stats.elapsed_s = start.elapsed().as_secs_f64();
    rec.stats.ending = ending;
    Ok(rec.stats)
}

/// Subscribe to everything rig `rig_id` publishes: each message into `tx` with its receive
/// time by `clock`, read in the callback. The send blocks when the queue is full:
/// back-pressure, not loss.
fn subscribe_rig<C: Fn() -> u64 + Send + Sync + 'static>(
    session: &Session,
    rig_id: &str,
    tx: SyncSender<Item>,
    clock: Arc<C>,
) -> Result<zenoh::pubsub::Subscriber<()>, NodeError> {
    let wildcard = rig_wildcard(rig_id);
    session
        .declare_subscriber(wildcard.clone())
        .callback(move |sample| {
            let log_time_ns = clock();
            let msg = Received {
                log_time_ns,
                sample,
            };
            // Blocks when the queue is full: back-pressure, not loss. Fails only after the
            // loop has ended.
            let _ = tx.send(Item::Message(msg));
        })
        .wait()
        .map_err(|e| NodeError::zenoh(format!("subscribing to {wildcard}"), e))
}

/// Follow the rig's liveliness (history: a rig already running is reported at once), in
/// the same queue `tx` as the samples, so "vanished" comes after what it sent before.
fn follow_rig(
    session: &Session,
    rig_id: &str,
    tx: SyncSender<Item>,
) -> Result<zenoh::pubsub::Subscriber<()>, NodeError> {
    let rig_key = rig_token(rig_id);
    session
        .liveliness()
        .declare_subscriber(rig_key.clone())
        .history(true)
        .callback(move |sample| {
            let _ = tx.send(Item::Rig(sample.kind() == SampleKind::Put));
        })
        .wait()
        .map_err(|e| NodeError::zenoh(format!("following the liveliness of {rig_key}"), e))
}

/// The query for the rig's configuration, asked at start and again every
/// [`CONFIG_REQUERY`] (a rig that starts later, or restarts, answers; its own `put` may
/// have gone out before this recorder was connected). Replies go through the same queue
/// as the samples, stamped by the same clock.
struct ConfigQuery<'s, C> {
    session: &'s Session,
    key: String,
    timeout: Duration,
    tx: SyncSender<Item>,
    clock: Arc<C>,
}

impl<C: Fn() -> u64 + Send + Sync + 'static> ConfigQuery<'_, C> {
    /// Send the query (its replies come later, through the queue).
    fn ask(&self) -> Result<(), NodeError> {
        let tx = self.tx.clone();
        let clock = self.clock.clone();
        self.session
            .get(self.key.clone())
            .timeout(self.timeout)
            .callback(move |reply| {
                if let Ok(sample) = reply.result() {
                    let _ = tx.send(Item::Message(Received {
                        log_time_ns: clock(),
                        sample: sample.clone(),
                    }));
                }
            })
            .wait()
            .map_err(|e| NodeError::zenoh(format!("querying {}", self.key), e))
    }
}

impl<'a, S: RecordSink + ?Sized> Recorder<'a, S> {
    /// A recorder named `name` writing into `sink`, answering drain queries from `drain`,
    /// before anything was received.
    fn new(sink: &'a mut S, opts: &'a RecordOptions, name: String, drain: Arc<DrainState>) -> Self {
        Recorder {
            sink,
            opts,
            stats: RecordStats {
                recorder_name: name,
                ..RecordStats::default()
            },
            last_config: None,
            gates: std::array::from_fn(|_| SampleGate::new(GateLimits::default())),
            decoders: Decoders::default(),
            drain,
            run_start: None,
            run_highest: None,
            command_highest: None,
            rig_publishes_command: false,
            run_stopped: false,
            held: None,
            participant_stop: None,
            stop_end: None,
            vanish_end: None,
            warned_late: false,
            warned_runs_on: false,
        }
    }

    /// The recording loop from `start` until its [`Ending`]: what is queued on `rx`
    /// handled, the sink ticked every [`TICK`], the configuration asked again every
    /// [`CONFIG_REQUERY`], the status reported every `status_interval`.
    fn run<C, F>(
        &mut self,
        rx: &Receiver<Item>,
        config: &ConfigQuery<'_, C>,
        stop: &AtomicBool,
        start: Instant,
        on_status: &mut F,
    ) -> Result<Ending, NodeError>
    where
        C: Fn() -> u64 + Send + Sync + 'static,
        F: FnMut(&RecordStats),
    {
        let opts = self.opts;
        let mut next_query = Instant::now() + CONFIG_REQUERY;
        let end = opts.duration.map(|d| start + d);
        let give_up = opts.wait_rig.map(|d| start + d);
        let mut next_status = Instant::now() + opts.status_interval;
        let mut next_tick = Instant::now() + TICK;
        loop {
            let now = Instant::now();
            if let Some(ending) = self.ending(now, stop, end, give_up, start) {
                return Ok(ending);
            }
            if now >= next_tick {
                self.sink.tick((config.clock)()).map_err(NodeError::Log)?;
                next_tick = now + TICK;
            }
            if now >= next_query {
                config.ask()?;
                next_query = now + CONFIG_REQUERY;
            }
            let mut wait = next_status.min(next_tick).saturating_duration_since(now);
            for e in [end, self.stop_end, self.vanish_end].into_iter().flatten() {
                wait = wait.min(e.saturating_duration_since(now));
            }
            if self.take_queued(rx)? == 0 {
                std::thread::sleep(wait.clamp(Duration::from_micros(100), POLL));
            }
            if Instant::now() >= next_status {
                self.stats.elapsed_s = start.elapsed().as_secs_f64();
                on_status(&self.stats);
                next_status += opts.status_interval;
                if next_status < Instant::now() {
                    next_status = Instant::now() + opts.status_interval;
                }
            }
        }
    }

    /// Handle what is queued on `rx`, at most 8192 items; how many. When the queue is
    /// empty the caller sleeps instead of blocking on it: a blocked receiver costs zenoh's
    /// receive thread a wake-up per message, which at a few thousand messages a second is
    /// most of the recorder's CPU.
    fn take_queued(&mut self, rx: &Receiver<Item>) -> Result<usize, NodeError> {
        let mut taken = 0;
        while taken < 8192 {
            match rx.try_recv() {
                Ok(item) => {
                    self.item(item)?;
                    taken += 1;
                }
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => break,
            }
        }
        Ok(taken)
    }
}

/// Undeclare the subscribers while writing what is still queued, then the rest: the
/// undeclarations run on their own thread while this one keeps draining, since a callback
/// blocked on a full queue must not hold them up.
fn drain_after_undeclaring<S: RecordSink + ?Sized>(
    rec: &mut Recorder<'_, S>,
    rx: &Receiver<Item>,
    alive: zenoh::pubsub::Subscriber<()>,
    subscriber: zenoh::pubsub::Subscriber<()>,
) -> Result<(), NodeError> {
    let undeclared = std::thread::scope(|scope| {
        let undeclare = scope.spawn(move || {
            let a = alive.undeclare().wait();
            let s = subscriber.undeclare().wait();
            a.and(s)
        });
        let mut result: Result<(), NodeError> = Ok(());
        while !undeclare.is_finished() {
            match rx.recv_timeout(Duration::from_millis(1)) {
                Ok(item) if result.is_ok() => {
                    result = rec.item(item);
                }
                _ => {}
            }
        }
        let joined = undeclare
            .join()
            .unwrap_or_else(|_| Err("the undeclaring thread panicked".into()));
        result.and(joined.map_err(|e| NodeError::zenoh("undeclaring the subscribers", e)))
    });
    undeclared?;
    while let Ok(item) = rx.try_recv() {
        rec.item(item)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What never arrived, counted to the `stop`'s last index where one came, else to the
    /// last index the `start` planned (and said to be so), else not past the last received.
    #[test]
    fn the_tail_is_counted_to_the_stop_else_to_the_planned_end() {
        let topic = Topic::ActuatorCurrent;
        let mut s = RecordStats {
            run_start: Some(100),
            run_planned: Some(1000),
            ..RecordStats::default()
        };
        let c = s.channels.entry(topic).or_default();
        for i in (100..=399).filter(|&i| i != 200) {
            c.observe(i, 8, true);
        }
        // The gap alone; then to the planned last index 1099.
        assert_eq!(s.never_received(topic), Some(1));
        assert_eq!(s.run_last_index(), Some((1099, true)));
        assert_eq!(s.never_received_to_end(topic), Some((1 + 700, true)));
        // A stop naming 499 wins over the plan.
        s.rig_last_index = Some(499);
        assert_eq!(s.never_received_to_end(topic), Some((1 + 100, false)));
        // No stop and no plan: nothing counted past the last received.
        s.rig_last_index = None;
        s.run_planned = None;
        assert_eq!(s.never_received_to_end(topic), Some((1, false)));
        // A plan that overflows the index space, or of no samples: no planned end.
        for planned in [u64::MAX, 0] {
            s.run_planned = Some(planned);
            assert_eq!(s.run_last_index(), None, "{planned}");
            assert_eq!(s.never_received_to_end(topic), Some((1, false)));
        }
    }
}
