//! `flexlab bridge udp`: a real-time target that talks UDP, put on the flexlab key space.
//!
//! The target sends one datagram per sample ([`Layout`]: by default Simulink's "UDP Send"
//! packing of little-endian doubles `[index, current, position, velocity, aux…]`). For each
//! one it accepts, the bridge publishes `…/actuator/current`, `…/actuator/encoder` and
//! (when the layout has them) `…/aux/encoders` with the target's index and
//! `time = index × Ts`; each valid command received on `…/command/current` goes back to the
//! target at once as a datagram `[index, current]`, clipped to the current limit. Like
//! `flexlab rig` it holds the rig's liveliness token, publishes and answers `…/config` (the
//! rig file's TOML, the set-up as attachment), announces `start` and `stop` (with
//! `last_index` and the final counts) on `…/events`, and drains the recorders at the end.
//!
//! Every datagram is hostile input. Refused and counted by reason ([`DatagramCounts`]):
//! a datagram from another address than the target's (another IP; once the first sample
//! was accepted, another source port), a wrong length, a non-finite value, an index that is
//! not a non-negative integer, and every index that does not continue the target's own
//! sequence ([`TargetSequence`]: a repeat, a conflicting copy, a late one, one further ahead
//! than the time since the last accepted sample allows). The sequence's window moves only
//! with accepted samples, so no forged datagram, however far ahead and however many, makes
//! the bridge refuse a genuine one. Indexes the target skipped are counted as `skipped`; a
//! skipped index that arrives afterwards is `late` (refused), so `lost = skipped − late`.
//!
//! Commands are judged exactly as the rig node judges them (`node::commands`: finite, not
//! absurd, for a plausible sample, the first for their sample). **The command watchdog runs
//! on the clock**, on its own thread, whatever arrives or does not: once armed by the first
//! valid command, when no valid command has gone to the target for
//! [`UdpBridgeOptions::command_watchdog`] (less one check, so the zero reaches the target
//! within the period), the bridge sends 0 A, then a 0 A datagram for
//! every sample it publishes and at least every half watchdog period, until valid commands
//! resume; `command-watchdog` / `command-resumed` events say so, and the report counts the
//! trips, the zero datagrams and the longest time the target went without a command
//! datagram. On every way out of the run (its sample count, an interrupt, the target falling
//! silent, an error) it sends a 0 A datagram for the sample after the last. The target must
//! still have its own watchdog: a bridge that is killed sends nothing (`docs/bridge.md`).

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use flexlab_model::RigConfig;
use flexlab_schemas::{
    validate_rig_id, ActuatorEncoder, AuxEncoders, MotorCurrent, SessionEvent, Topic,
};
use prost::Message;
use zenoh::pubsub::Publisher;
use zenoh::{Session, Wait};

use super::layout::{Layout, Refusal, SampleDatagram};
use crate::error::NodeError;
use crate::net::{publisher, put};
use crate::node::announce::{Handshake, RigAnnouncement};
use crate::node::commands::{CommandCounts, CommandGate, CommandWatchdog, Verdict};
use crate::node::drain;
use crate::node::handshake::Participant;
use crate::node::{late_window, RigSetup, DEFAULT_COMMAND_WATCHDOG, DEFAULT_DRAIN_TIMEOUT};
use flexlab_pipeline::gate::digest;
use flexlab_pipeline::sequence::{Judgement, TargetSequence};

/// How many recent samples the bridge remembers the arrival of (for the round trip).
const RECENT: usize = 4096;

/// What a UDP bridge does.
#[derive(Debug, Clone)]
pub struct UdpBridgeOptions {
    /// The rig id (`flexlab/<rig-id>/…`).
    pub rig_id: String,
    /// Where the bridge receives the target's sample datagrams.
    pub listen: SocketAddr,
    /// Where it sends the command datagrams; sample datagrams from another IP address are
    /// refused.
    pub target: SocketAddr,
    /// Stop after this many published samples (`None`: until stopped or the target stops
    /// sending).
    pub samples: Option<u64>,
    /// Before the first sample is published, wait until the actuator keys have a
    /// subscriber (at most this long).
    pub wait_subscribers: Option<Duration>,
    /// Before the first sample, wait until these participants are present.
    pub wait_for: Option<(Vec<Participant>, Duration)>,
    /// How long to wait for the target's first datagram after the handshake.
    pub wait_target: Duration,
    /// End the run when the target has sent nothing for this long after its first sample.
    pub target_timeout: Duration,
    /// Never accept a sample more than this ahead of the last accepted one, whatever the
    /// time since ([`TargetSequence`]).
    pub max_jump: u64,
    /// Send 0 A when no valid command went to the target for this long (armed by the
    /// first; `None`: never).
    pub command_watchdog: Option<Duration>,
    /// How long the end-of-run drain waits for the recorders.
    pub drain_timeout: Duration,
    /// Keep the session open at least this long after the `stop` event.
    pub linger: Duration,
    /// The rig's set-up, announced to peers.
    pub setup: RigSetup,
}

impl UdpBridgeOptions {
    /// Defaults for rig `rig_id` between `listen` and `target`.
    pub fn new(rig_id: impl Into<String>, listen: SocketAddr, target: SocketAddr) -> Self {
        Self {
            rig_id: rig_id.into(),
            listen,
            target,
            samples: None,
            wait_subscribers: None,
            wait_for: None,
            wait_target: Duration::from_secs(30),
            target_timeout: Duration::from_secs(1),
            max_jump: 1000,
            command_watchdog: Some(DEFAULT_COMMAND_WATCHDOG),
            drain_timeout: DEFAULT_DRAIN_TIMEOUT,
            linger: Duration::from_millis(300),
            setup: RigSetup {
                chain_attached: true,
                calibration_mass: 0.0,
            },
        }
    }
}

/// What became of the datagrams the target sent.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct DatagramCounts {
    /// Datagrams received, whatever they held.
    pub received: u64,
    /// Accepted and published.
    pub published: u64,
    /// Received before the run started (during the handshake), discarded.
    pub before_start: u64,
    /// Refused: not the layout's length.
    pub wrong_length: u64,
    /// Refused: a NaN or infinite value.
    pub non_finite: u64,
    /// Refused: an index that is not a non-negative integer, or whose time overflows.
    pub bad_index: u64,
    /// Refused: further ahead of the last accepted index than the time since allows (or
    /// than `max_jump`).
    pub ahead: u64,
    /// Refused: an index already published, the same bytes again.
    pub duplicates: u64,
    /// Refused: an index already published with different bytes (the first is kept).
    pub conflicts: u64,
    /// Refused: an index older than the last accepted one that was neither skipped nor
    /// recent enough to compare.
    pub behind: u64,
    /// Refused: a skipped index that arrived after later ones (reordered).
    pub late: u64,
    /// Refused: from another address than the target's (IP, or the source port of its
    /// first accepted sample).
    pub foreign: u64,
    /// Indexes skipped between accepted samples (lost or reordered).
    pub skipped: u64,
}

impl DatagramCounts {
    /// Skipped indexes that never arrived.
    pub fn lost(&self) -> u64 {
        self.skipped.saturating_sub(self.late)
    }

    /// Every refused datagram.
    pub fn refused(&self) -> u64 {
        [
            self.wrong_length,
            self.non_finite,
            self.bad_index,
            self.ahead,
            self.duplicates,
            self.conflicts,
            self.behind,
            self.late,
            self.foreign,
        ]
        .into_iter()
        .fold(0, u64::saturating_add)
    }

    fn count(&mut self, j: Judgement) {
        let n = match j {
            Judgement::Accept { gap } => {
                self.skipped = self.skipped.saturating_add(gap);
                return;
            }
            Judgement::Late => &mut self.late,
            Judgement::Duplicate => &mut self.duplicates,
            Judgement::Conflict => &mut self.conflicts,
            Judgement::Ahead => &mut self.ahead,
            Judgement::Behind => &mut self.behind,
        };
        *n = n.saturating_add(1);
    }
}

/// Why a bridge run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BridgeEnd {
    /// Its sample count was published.
    #[default]
    Completed,
    /// `stop` was set.
    Interrupted,
    /// The target stopped sending (for the target timeout) and no sample count was set:
    /// the target's run is over.
    TargetEnded,
    /// The target sent nothing for the target timeout before the sample count.
    TargetSilent,
}

impl BridgeEnd {
    /// `completed`, `interrupted`, `target-ended`, `target-silent`.
    pub fn word(self) -> &'static str {
        match self {
            BridgeEnd::Completed => "completed",
            BridgeEnd::Interrupted => "interrupted",
            BridgeEnd::TargetEnded => "target-ended",
            BridgeEnd::TargetSilent => "target-silent",
        }
    }
}

/// Round trip inside the bridge: a sample datagram received → its command datagram sent.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RoundTrip {
    /// Commands matched with a received sample.
    pub count: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

/// What a UDP bridge did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct UdpBridgeReport {
    pub end: BridgeEnd,
    /// First and last published index.
    pub first_index: Option<u64>,
    pub last_index: Option<u64>,
    pub datagrams: DatagramCounts,
    /// Index ranges `[a, b]` the target skipped (the first 100).
    pub gaps: Vec<(u64, u64)>,
    /// The command gate's counts (as the rig node's).
    pub commands: CommandCounts,
    /// Commands received before the first sample (discarded).
    pub commands_before_start: u64,
    /// Command datagrams sent (valid commands, the watchdog's zeros and the final zero).
    pub command_datagrams: u64,
    /// Of those, 0 A datagrams sent by the watchdog.
    pub watchdog_zero_datagrams: u64,
    /// Times the watchdog tripped.
    pub watchdog_trips: u64,
    /// The longest time between two command datagrams sent to the target (ms), from the
    /// first to the final zero.
    pub longest_command_gap_ms: f64,
    /// Commands whose index the layout's index field cannot hold (not sent).
    pub unfit_commands: u64,
    /// Sends that failed (the OS refused the datagram).
    pub send_errors: u64,
    /// The current of the last command datagram sent (A): 0 after the final zero.
    pub final_command: f64,
    pub round_trip: RoundTrip,
    /// Recorders that confirmed the last sample; those that did not.
    pub drained: Vec<String>,
    pub undrained: Vec<(String, String)>,
    /// Wall-clock time from the first published sample to the end (s).
    pub elapsed_s: f64,
}

/// The command side, shared between zenoh's callback, the sample loop and the watchdog.
struct Link {
    gate: Option<CommandGate>,
    watchdog: CommandWatchdog,
    /// The newest published index (the sample being decided).
    decided: u64,
    /// `(index, received at)` of recent published samples, by `index % RECENT`.
    recent: Vec<Option<(u64, Instant)>>,
    /// Events for the sample loop to publish: `(kind, detail)`.
    pending: Vec<(&'static str, String)>,
    before_start: u64,
    datagrams: u64,
    zero_datagrams: u64,
    unfit: u64,
    send_errors: u64,
    last_sent: f64,
    /// When the last command datagram went out, and the longest time between two.
    last_sent_at: Option<Instant>,
    longest_gap: Duration,
    round_trip_ns: Vec<u64>,
    /// The gate's counts, kept when the gate is closed at the end.
    final_counts: Option<CommandCounts>,
}

impl Link {
    fn new(watchdog: Option<Duration>) -> Self {
        Self {
            gate: None,
            watchdog: CommandWatchdog::new(watchdog),
            decided: 0,
            recent: vec![None; RECENT],
            pending: Vec::new(),
            before_start: 0,
            datagrams: 0,
            zero_datagrams: 0,
            unfit: 0,
            send_errors: 0,
            last_sent: 0.0,
            last_sent_at: None,
            longest_gap: Duration::ZERO,
            round_trip_ns: Vec::new(),
            final_counts: None,
        }
    }

    fn received_at(&self, index: u64) -> Option<Instant> {
        match self.recent[(index % RECENT as u64) as usize] {
            Some((i, t)) if i == index => Some(t),
            _ => None,
        }
    }

    fn arrived(&mut self, index: u64, at: Instant) {
        self.recent[(index % RECENT as u64) as usize] = Some((index, at));
    }
}

fn lock(c: &Mutex<Link>) -> std::sync::MutexGuard<'_, Link> {
    c.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The socket and layout the command datagrams go out on.
struct Sender {
    socket: UdpSocket,
    target: SocketAddr,
    layout: Layout,
}

impl Sender {
    fn send(&self, c: &mut Link, index: u64, current: f64) -> bool {
        let Some(bytes) = self.layout.encode_command(index, current) else {
            c.unfit = c.unfit.saturating_add(1);
            return false;
        };
        match self.socket.send_to(&bytes, self.target) {
            Ok(_) => {
                let now = Instant::now();
                if let Some(t) = c.last_sent_at {
                    c.longest_gap = c.longest_gap.max(now.saturating_duration_since(t));
                }
                c.last_sent_at = Some(now);
                c.datagrams = c.datagrams.saturating_add(1);
                c.last_sent = current;
                true
            }
            Err(e) => {
                if c.send_errors == 0 {
                    tracing::warn!("sending a command datagram to {}: {e}", self.target);
                }
                c.send_errors = c.send_errors.saturating_add(1);
                false
            }
        }
    }

    /// A 0 A datagram from the watchdog for `index`.
    fn zero(&self, c: &mut Link, index: u64) {
        if self.send(c, index, 0.0) {
            c.zero_datagrams = c.zero_datagrams.saturating_add(1);
        }
    }
}

/// The command watchdog's thread: checks the link on the clock, sends the zeros, and on
/// every way out of the run (drop included) leaves the target at 0 A.
struct Watchdog {
    link: Arc<Mutex<Link>>,
    sender: Arc<Sender>,
    done: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    ended: bool,
}

impl Watchdog {
    fn start(link: Arc<Mutex<Link>>, sender: Arc<Sender>, limit: Option<Duration>) -> Self {
        let done = Arc::new(AtomicBool::new(false));
        let thread = limit.map(|limit| {
            let (link, sender, done) = (link.clone(), sender.clone(), done.clone());
            let tick = watchdog_tick(limit);
            std::thread::spawn(move || {
                while !done.load(Ordering::Relaxed) {
                    std::thread::sleep(tick);
                    watch(&mut lock(&link), &sender, limit, Instant::now());
                }
            })
        });
        Self {
            link,
            sender,
            done,
            thread,
            ended: false,
        }
    }

    /// Stop the thread and send the final 0 A for `index`; no command is sent after it.
    fn end(&mut self, index: u64) {
        self.done.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                tracing::error!("the command watchdog's thread panicked");
            }
        }
        if !self.ended {
            self.ended = true;
            let mut c = lock(&self.link);
            self.sender.send(&mut c, index, 0.0);
            c.final_counts = c.gate.take().map(|g| g.counts());
        }
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        let next = lock(&self.link).decided.saturating_add(1);
        self.end(next);
    }
}

/// How often the watchdog checks the link: ten times per period, at most every 2 ms, at
/// least every 0.2 ms.
fn watchdog_tick(limit: Duration) -> Duration {
    (limit / 10).clamp(Duration::from_micros(200), Duration::from_millis(2))
}

/// One check of the link at `now`: trip when no valid command went out for `limit`;
/// while tripped, keep a 0 A datagram going at least every half period.
fn watch(c: &mut Link, sender: &Sender, limit: Duration, now: Instant) {
    if c.gate.is_none() {
        return;
    }
    let last_valid = c.watchdog.last().map(|l| l.at);
    if let Some(trip) = c.watchdog.check(now, last_valid) {
        let index = c.decided;
        sender.zero(c, index);
        tracing::warn!(
            index,
            "command watchdog: no valid command for {} ms after {} A; sending 0 A",
            trip.silence.as_millis(),
            trip.last.current
        );
        c.pending.push((
            "command-watchdog",
            format!(
                "last_index={} last_current={} silence_ms={}: no valid command; sending 0 A",
                trip.last.index,
                trip.last.current,
                trip.silence.as_millis()
            ),
        ));
    } else if c.watchdog.tripped()
        && c.last_sent_at
            .is_none_or(|t| now.saturating_duration_since(t) >= limit / 2)
    {
        let index = c.decided;
        sender.zero(c, index);
    }
}

fn percentile(sorted: &[u64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)] as f64 / 1e3
}

struct Outputs<'a> {
    current: Publisher<'a>,
    encoder: Publisher<'a>,
    aux: Option<Publisher<'a>>,
    events: Publisher<'a>,
}

impl Outputs<'_> {
    fn event(&self, index: u64, time_ns: u64, kind: &str, detail: String) -> Result<(), NodeError> {
        crate::net::put_event(&self.events, index, time_ns, kind, detail)
    }

    fn sample(&self, s: &SampleDatagram, time_ns: u64) -> Result<(), NodeError> {
        put(
            &self.current,
            MotorCurrent::new(s.index, time_ns, s.current).encode_to_vec(),
        )?;
        put(
            &self.encoder,
            ActuatorEncoder::new(s.index, time_ns, s.position, s.velocity).encode_to_vec(),
        )?;
        if let Some(p) = &self.aux {
            put(
                p,
                AuxEncoders::new(s.index, time_ns, s.aux.clone()).encode_to_vec(),
            )?;
        }
        Ok(())
    }
}

/// The valid commands received on `…/command/current`: judged by the gate against the
/// sample being decided and sent to the target at once.
fn on_command(c: &mut Link, sender: &Sender, payload: &[u8], limit: f64) {
    let at = Instant::now();
    let decided = c.decided;
    let Some(gate) = c.gate.as_mut() else {
        c.before_start = c.before_start.saturating_add(1);
        return;
    };
    let Verdict::Apply { index, current, .. } = gate.judge_payload(payload, decided) else {
        return;
    };
    let applied = current.clamp(-limit, limit);
    if let Some(trip) = c.watchdog.valid(index, applied, at) {
        c.pending.push((
            "command-resumed",
            format!(
                "index={index} current={applied} silence_ms={} after the watchdog sent 0 A \
                 from last_index={}",
                at.saturating_duration_since(trip.last.at).as_millis(),
                trip.last.index
            ),
        ));
    }
    if sender.send(c, index, applied) {
        if let Some(rx) = c.received_at(index) {
            let ns = Instant::now().saturating_duration_since(rx).as_nanos();
            c.round_trip_ns.push(u64::try_from(ns).unwrap_or(u64::MAX));
        }
    }
}

/// Run the bridge on `session` for the rig `cfg` (its TOML is what `…/config` announces:
/// the real rig's nominal values) and the datagram `layout`, until its sample count, `stop`,
/// or the target's silence.
pub fn run_udp_bridge(
    session: &Session,
    cfg: &RigConfig,
    layout: &Layout,
    opts: &UdpBridgeOptions,
    stop: &AtomicBool,
) -> Result<UdpBridgeReport, NodeError> {
    validate_rig_id(&opts.rig_id).map_err(|e| NodeError::Invalid(e.to_string()))?;
    layout
        .check("", cfg.chain.len(), cfg.current_limit)
        .map_err(|e| NodeError::Invalid(e.to_string()))?;
    let id = opts.rig_id.as_str();
    let socket = UdpSocket::bind(opts.listen)
        .map_err(|e| NodeError::Invalid(format!("binding UDP {}: {e}", opts.listen)))?;
    let out_socket = socket
        .try_clone()
        .map_err(|e| NodeError::Invalid(format!("the UDP socket: {e}")))?;

    let out = Outputs {
        current: publisher(session, Topic::ActuatorCurrent.key(id))?,
        encoder: publisher(session, Topic::ActuatorEncoder.key(id))?,
        aux: match layout.has_aux() {
            true => Some(publisher(session, Topic::AuxEncoders.key(id))?),
            false => None,
        },
        events: publisher(session, Topic::Events.key(id))?,
    };
    let handshake = Handshake {
        subscribers: opts.wait_subscribers,
        recorders: None,
        participants: opts.wait_for.clone(),
    };
    let announcement = RigAnnouncement::declare(session, id, cfg.to_toml(), &opts.setup)?;

    // The watchdog trips one check before its period ends, so that the zero reaches the
    // target within the period.
    let trip_after = opts
        .command_watchdog
        .map(|w| w.saturating_sub(watchdog_tick(w)));
    let link = Arc::new(Mutex::new(Link::new(trip_after)));
    let sender = Arc::new(Sender {
        socket: out_socket,
        target: opts.target,
        layout: layout.clone(),
    });
    let limit = cfg.current_limit;
    let (c2, s2) = (link.clone(), sender.clone());
    let _subscriber = session
        .declare_subscriber(Topic::CommandCurrent.key(id))
        .callback(move |sample| {
            on_command(&mut lock(&c2), &s2, &sample.payload().to_bytes(), limit);
        })
        .wait()
        .map_err(|e| NodeError::zenoh("subscribing to the command", e))?;

    // The start handshake, as the rig node's; what the target sent meanwhile is stale.
    announcement.handshake(&[&out.current, &out.encoder], &handshake, stop)?;
    let mut report = UdpBridgeReport::default();
    report.datagrams.before_start = discard_stale(&socket)?;
    report.datagrams.received = report.datagrams.before_start;
    announcement.publish_config(session)?;

    // From here on the target is left at 0 A on every way out, errors included.
    let mut watchdog = Watchdog::start(link.clone(), sender.clone(), opts.command_watchdog);
    let run = Run {
        socket: &socket,
        cfg,
        layout,
        opts,
        stop,
        out: &out,
        link: &link,
        sender: &sender,
    };
    let t0 = run_samples(&run, &mut report)?;
    report.elapsed_s = t0.map_or(0.0, |t| t.elapsed().as_secs_f64());

    // Leave the target at zero: a 0 A command for the sample after the last.
    let last = report.last_index;
    let end_index = last.map_or(0, |l| l.saturating_add(1));
    watchdog.end(end_index);
    fill(&mut report, &link);
    for (kind, detail) in std::mem::take(&mut lock(&link).pending) {
        out.event(
            end_index,
            end_index.saturating_mul(ts_ns(cfg)),
            kind,
            detail,
        )?;
    }
    out.event(
        end_index,
        end_index.saturating_mul(ts_ns(cfg)),
        "stop",
        stop_detail(&report),
    )?;
    let stopped_at = Instant::now();
    let mut channels = vec![
        Topic::ActuatorCurrent.suffix(),
        Topic::ActuatorEncoder.suffix(),
    ];
    if layout.has_aux() {
        channels.push(Topic::AuxEncoders.suffix());
    }
    let outcome = drain::drain(
        session,
        id,
        &announcement.presence,
        &channels,
        last,
        opts.drain_timeout,
    );
    let last_word = last.map_or_else(|| "none".to_string(), |l| l.to_string());
    for (name, had) in &outcome.undrained {
        tracing::warn!(recorder = %name, "did not confirm sample {last_word}: {had}");
    }
    report.drained = outcome.drained;
    report.undrained = outcome.undrained;
    if let Some(rest) = opts.linger.checked_sub(stopped_at.elapsed()) {
        std::thread::sleep(rest);
    }
    Ok(report)
}

fn ts_ns(cfg: &RigConfig) -> u64 {
    (cfg.ts * 1e9).round() as u64
}

/// What the target sent during the handshake is stale: discard it, counted.
fn discard_stale(socket: &UdpSocket) -> Result<u64, NodeError> {
    let io = |e: std::io::Error| NodeError::Invalid(format!("the UDP socket: {e}"));
    socket.set_nonblocking(true).map_err(io)?;
    let mut buf = [0u8; 2048];
    let mut n = 0u64;
    while socket.recv_from(&mut buf).is_ok() {
        n = n.saturating_add(1);
    }
    socket.set_nonblocking(false).map_err(io)?;
    socket
        .set_read_timeout(Some(Duration::from_millis(2)))
        .map_err(io)?;
    Ok(n)
}

/// What the sample loop works with.
struct Run<'a> {
    socket: &'a UdpSocket,
    cfg: &'a RigConfig,
    layout: &'a Layout,
    opts: &'a UdpBridgeOptions,
    stop: &'a AtomicBool,
    out: &'a Outputs<'a>,
    link: &'a Mutex<Link>,
    sender: &'a Sender,
}

/// The sample loop: receive, judge, publish, until the run ends (`report.end`); returns
/// when the first sample was accepted.
fn run_samples(r: &Run<'_>, report: &mut UdpBridgeReport) -> Result<Option<Instant>, NodeError> {
    let ts_ns = ts_ns(r.cfg);
    let mut stream = Stream::new(ts_ns, r.opts.max_jump);
    let waiting_since = Instant::now();
    let mut buf = vec![0u8; 65_536];
    loop {
        r.publish_pending(ts_ns)?;
        if let Some(end) = r.ended(report) {
            report.end = end;
            break;
        }
        let (n, from) = match r.socket.recv_from(&mut buf) {
            Ok(x) => x,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                if let Some(end) = r.silent(&stream, waiting_since)? {
                    report.end = end;
                    tracing::info!(
                        "the target sent nothing for {:?}: ending the run ({})",
                        r.opts.target_timeout,
                        report.end.word()
                    );
                    break;
                }
                continue;
            }
            Err(e) => {
                // An ICMP "port unreachable" from a command datagram surfaces here on some
                // systems; the link is datagram-based, so it is not fatal.
                tracing::debug!("receiving a datagram: {e}");
                continue;
            }
        };
        let at = Instant::now();
        let first = stream.t0.is_none();
        let Some((s, time_ns)) = stream.accept(r, &buf[..n], from, at, report) else {
            continue;
        };
        if first {
            r.begin(&s, time_ns, from, report)?;
        }
        r.publish(&s, time_ns, at, report)?;
    }
    Ok(stream.t0)
}

/// The target's stream of sample datagrams as the bridge follows it.
struct Stream {
    /// The target's own sequence of indexes ([`TargetSequence`]).
    sequence: TargetSequence,
    /// The source port of the target's first accepted sample: later samples come from it.
    source: Option<SocketAddr>,
    /// When the last sample was accepted.
    last_rx: Instant,
    /// When the first sample was accepted: the run's start.
    t0: Option<Instant>,
    /// The sample period (ns): a sample's time is its index times it.
    ts_ns: u64,
    /// The origin of the arrival times the sequence is judged on (ns since it).
    epoch: Instant,
}

impl Stream {
    fn new(ts_ns: u64, max_jump: u64) -> Self {
        let now = Instant::now();
        Stream {
            sequence: TargetSequence::new(ts_ns, max_jump),
            source: None,
            last_rx: now,
            t0: None,
            ts_ns,
            epoch: now,
        }
    }

    /// Judge one datagram `bytes` from `from`, received `at`: the sample and its time when
    /// it comes from the target, decodes by the layout, has a time and continues the
    /// target's sequence; otherwise `None`, counted by reason in the report (a skip in the
    /// sequence is a gap, the first 100 kept).
    fn accept(
        &mut self,
        r: &Run<'_>,
        bytes: &[u8],
        from: SocketAddr,
        at: Instant,
        report: &mut UdpBridgeReport,
    ) -> Option<(SampleDatagram, u64)> {
        let opts = r.opts;
        let ts_ns = self.ts_ns;
        let d = &mut report.datagrams;
        d.received = d.received.saturating_add(1);
        let from_target = from.ip() == opts.target.ip() && self.source.is_none_or(|s| s == from);
        if !from_target {
            if d.foreign == 0 {
                tracing::warn!(
                    "a datagram from {from}, not the target {} ({}): refused",
                    opts.target,
                    self.source
                        .map_or_else(|| "any port".into(), |s| format!("sending from {s}"))
                );
            }
            d.foreign = d.foreign.saturating_add(1);
            return None;
        }
        let s = match r.layout.decode_sample(bytes) {
            Ok(s) => s,
            Err(refusal) => {
                let n = match refusal {
                    Refusal::WrongLength { .. } => &mut d.wrong_length,
                    Refusal::NonFinite => &mut d.non_finite,
                    Refusal::BadIndex => &mut d.bad_index,
                };
                *n = n.saturating_add(1);
                return None;
            }
        };
        let Some(time_ns) = s
            .index
            .checked_mul(ts_ns)
            .filter(|t| t.checked_add(ts_ns).is_some())
        else {
            d.bad_index = d.bad_index.saturating_add(1);
            return None;
        };
        // Only the target's own sequence keeps the run alive.
        let previous = self.sequence.last();
        let at_ns =
            u64::try_from(at.saturating_duration_since(self.epoch).as_nanos()).unwrap_or(u64::MAX);
        let judgement = self.sequence.judge(s.index, digest(bytes), at_ns);
        d.count(judgement);
        let Judgement::Accept { gap } = judgement else {
            return None;
        };
        self.last_rx = at;
        if let (Some(l), true) = (previous, gap > 0) {
            if report.gaps.len() < 100 {
                report.gaps.push((l + 1, s.index - 1));
            }
        }
        if self.t0.is_none() {
            // The run starts at the target's first accepted index.
            self.source = Some(from);
            self.t0 = Some(at);
        }
        Some((s, time_ns))
    }
}

impl Run<'_> {
    /// Publish the events the command side left for the sample loop, at the sample being
    /// decided.
    fn publish_pending(&self, ts_ns: u64) -> Result<(), NodeError> {
        let (decided, pending) = {
            let mut c = lock(self.link);
            (c.decided, std::mem::take(&mut c.pending))
        };
        for (kind, detail) in pending {
            self.out
                .event(decided, decided.saturating_mul(ts_ns), kind, detail)?;
        }
        Ok(())
    }

    /// How the run ends before the next datagram, if it does: `stop` was set, or the sample
    /// count was published.
    fn ended(&self, report: &UdpBridgeReport) -> Option<BridgeEnd> {
        if self.stop.load(Ordering::Relaxed) {
            return Some(BridgeEnd::Interrupted);
        }
        self.opts
            .samples
            .is_some_and(|n| report.datagrams.published >= n)
            .then_some(BridgeEnd::Completed)
    }

    /// No datagram came for the socket's timeout: once the run started, it ends when the
    /// target was silent for `target_timeout` (before the sample count: silent; without
    /// one: ended); before, no sample within `wait_target` (from `waiting_since`) is an
    /// error.
    fn silent(
        &self,
        stream: &Stream,
        waiting_since: Instant,
    ) -> Result<Option<BridgeEnd>, NodeError> {
        let opts = self.opts;
        if stream.t0.is_some() && stream.last_rx.elapsed() > opts.target_timeout {
            return Ok(Some(match opts.samples {
                Some(_) => BridgeEnd::TargetSilent,
                None => BridgeEnd::TargetEnded,
            }));
        }
        if stream.t0.is_none() && waiting_since.elapsed() > opts.wait_target {
            return Err(NodeError::Invalid(format!(
                "no sample datagram on UDP {} within {:.1} s (target {})",
                opts.listen,
                opts.wait_target.as_secs_f64(),
                opts.target
            )));
        }
        Ok(None)
    }

    /// The run starts at the target's first accepted sample `s` (from `from`): the command
    /// gate opens from its index, and the `start` event goes out.
    fn begin(
        &self,
        s: &SampleDatagram,
        time_ns: u64,
        from: SocketAddr,
        report: &mut UdpBridgeReport,
    ) -> Result<(), NodeError> {
        let (cfg, opts) = (self.cfg, self.opts);
        lock(self.link).gate = Some(CommandGate::new(
            cfg.current_limit,
            late_window(opts.command_watchdog, ts_ns(cfg)),
            s.index,
        ));
        self.out.event(
            s.index,
            time_ns,
            "start",
            start_detail(cfg, self.layout, opts, s.index, from),
        )?;
        report.first_index = Some(s.index);
        Ok(())
    }

    /// Publish the accepted sample `s` (received `at`) and make it the one being decided;
    /// a tripped watchdog answers it with 0 A.
    fn publish(
        &self,
        s: &SampleDatagram,
        time_ns: u64,
        at: Instant,
        report: &mut UdpBridgeReport,
    ) -> Result<(), NodeError> {
        // Record the arrival before publishing, so a command that comes back at once finds it.
        lock(self.link).arrived(s.index, at);
        self.out.sample(s, time_ns)?;
        report.last_index = Some(s.index);
        report.datagrams.published = report.datagrams.published.saturating_add(1);
        let mut c = lock(self.link);
        c.decided = s.index;
        if c.watchdog.tripped() {
            self.sender.zero(&mut c, s.index);
        }
        Ok(())
    }
}

fn start_detail(
    cfg: &RigConfig,
    layout: &Layout,
    opts: &UdpBridgeOptions,
    first: u64,
    from: SocketAddr,
) -> String {
    format!(
        "rig={} pace=bridge-udp input=command/current start_index={first} {} \
         calibration_mass={} target={} source={from} layout_bytes={}",
        cfg.name,
        SessionEvent::chain_word(opts.setup.chain_attached),
        opts.setup.calibration_mass,
        opts.target,
        layout.sample_len()
    )
}

/// The `stop` event's detail: the run's final counts (the final zero included).
fn stop_detail(report: &UdpBridgeReport) -> String {
    let d = &report.datagrams;
    let last_word = report
        .last_index
        .map_or_else(|| "none".to_string(), |l| l.to_string());
    format!(
        "reason={} samples={} last_index={last_word} datagrams={} skipped={} late={} \
         lost={} duplicates={} conflicts={} behind={} wrong_length={} non_finite={} \
         bad_index={} ahead={} foreign={} before_start={} commands_applied={} \
         command_datagrams={} watchdog_trips={} watchdog_zero_datagrams={} \
         longest_command_gap_ms={:.1} final_command={} rejected_commands={} \
         rejected_by_reason={} conflicting_commands={}",
        report.end.word(),
        d.published,
        d.received,
        d.skipped,
        d.late,
        d.lost(),
        d.duplicates,
        d.conflicts,
        d.behind,
        d.wrong_length,
        d.non_finite,
        d.bad_index,
        d.ahead,
        d.foreign,
        d.before_start,
        report.commands.applied,
        report.command_datagrams,
        report.watchdog_trips,
        report.watchdog_zero_datagrams,
        report.longest_command_gap_ms,
        report.final_command,
        report.commands.rejected.total(),
        report.commands.rejected.by_reason(),
        report.commands.conflicting,
    )
}

/// Copy the command side's counts into the report.
fn fill(report: &mut UdpBridgeReport, link: &Mutex<Link>) {
    let mut c = lock(link);
    report.commands = c
        .gate
        .as_ref()
        .map(|g| g.counts())
        .or(c.final_counts)
        .unwrap_or_default();
    report.commands_before_start = c.before_start;
    report.command_datagrams = c.datagrams;
    report.watchdog_zero_datagrams = c.zero_datagrams;
    report.watchdog_trips = c.watchdog.trips();
    report.longest_command_gap_ms = c.longest_gap.as_secs_f64() * 1e3;
    report.unfit_commands = c.unfit;
    report.send_errors = c.send_errors;
    report.final_command = c.last_sent;
    let mut rt = std::mem::take(&mut c.round_trip_ns);
    rt.sort_unstable();
    report.round_trip = RoundTrip {
        count: rt.len() as u64,
        p50_us: percentile(&rt, 0.5),
        p99_us: percentile(&rt, 0.99),
        max_us: rt.last().map_or(0.0, |&x| x as f64 / 1e3),
    };
}
