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
//! `last_index`) on `…/events`, and drains the recorders at the end.
//!
//! Every datagram is hostile input: a wrong length, a non-finite value, an index that is
//! not a non-negative integer, a repeat, an index more than [`UdpBridgeOptions::max_jump`]
//! ahead, or a datagram from another host than the target is refused and counted by reason
//! ([`DatagramCounts`]). Indexes the target skipped are counted as `skipped`; a skipped
//! index that arrives afterwards (a reordered datagram) is counted as `late` and refused
//! (the samples after it were published already), so `lost = skipped − late` never came.
//!
//! Commands are judged exactly as the rig node judges them (`node::commands`: finite, not
//! absurd, for a plausible sample, the first for their sample). The bridge's own watchdog:
//! once armed by a valid command, when none has come for
//! [`UdpBridgeOptions::command_watchdog`] since the first unanswered sample, the bridge
//! sends 0 A command datagrams for every sample until valid commands resume, and says so
//! with `command-watchdog` / `command-resumed` events. When the bridge ends (its sample
//! count, an interrupt, or the target falling silent) it sends a 0 A datagram for the
//! sample after the last. The target must still have its own watchdog: a bridge that is
//! killed sends nothing (`docs/bridge.md`).

use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use flexlab_model::RigConfig;
use flexlab_schemas::presence::rig_token;
use flexlab_schemas::{
    validate_rig_id, ActuatorEncoder, AuxEncoders, MotorCurrent, SessionEvent, Topic,
};
use prost::Message;
use zenoh::pubsub::Publisher;
use zenoh::{Session, Wait};

use super::layout::{Layout, Refusal};
use crate::error::TransportError;
use crate::net::{publisher, put, CONGESTION_CONTROL};
use crate::node::commands::{CommandCounts, CommandGate, CommandWatchdog, Verdict};
use crate::node::drain::{self, Presence};
use crate::node::handshake::{Participant, Participants};
use crate::node::{
    wait_for_subscribers, RigSetup, DEFAULT_COMMAND_WATCHDOG, DEFAULT_DRAIN_TIMEOUT,
};

/// How many recent samples the bridge remembers (arrival instants, skipped indexes).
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
    /// Stop after this many published samples (`None`: until stopped or the target falls
    /// silent).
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
    /// Refuse a sample whose index is more than this ahead of the last accepted one.
    pub max_jump: u64,
    /// Send 0 A when no valid command came for this long (armed by the first; `None`:
    /// never).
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
    /// Refused: more than `max_jump` ahead of the last accepted index.
    pub index_jumps: u64,
    /// Refused: an index already published.
    pub duplicates: u64,
    /// Refused: a skipped index that arrived after later ones (reordered).
    pub late: u64,
    /// Refused: from another IP address than the target's.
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
            self.index_jumps,
            self.duplicates,
            self.late,
            self.foreign,
        ]
        .into_iter()
        .fold(0, u64::saturating_add)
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
    /// The target sent nothing for the target timeout.
    TargetSilent,
}

impl BridgeEnd {
    /// `completed`, `interrupted`, `target-silent`.
    pub fn word(self) -> &'static str {
        match self {
            BridgeEnd::Completed => "completed",
            BridgeEnd::Interrupted => "interrupted",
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

/// The command side, shared between zenoh's callback and the sample loop.
struct Commands {
    gate: Option<CommandGate>,
    watchdog: CommandWatchdog,
    /// The newest published index (the sample being decided).
    decided: u64,
    /// `(index, received at)` of recent published samples.
    recent: VecDeque<(u64, Instant)>,
    pending: Vec<(&'static str, String)>,
    before_start: u64,
    datagrams: u64,
    zero_datagrams: u64,
    unfit: u64,
    send_errors: u64,
    last_sent: f64,
    round_trip_ns: Vec<u64>,
}

impl Commands {
    fn received_at(&self, index: u64) -> Option<Instant> {
        self.recent
            .iter()
            .rev()
            .find(|(i, _)| *i == index)
            .map(|(_, t)| *t)
    }
}

/// The socket and layout the command datagrams go out on.
struct Sender {
    socket: UdpSocket,
    target: SocketAddr,
    layout: Layout,
}

impl Sender {
    fn send(&self, c: &mut Commands, index: u64, current: f64) -> bool {
        let Some(bytes) = self.layout.encode_command(index, current) else {
            c.unfit = c.unfit.saturating_add(1);
            return false;
        };
        match self.socket.send_to(&bytes, self.target) {
            Ok(_) => {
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
}

fn lock(c: &Mutex<Commands>) -> std::sync::MutexGuard<'_, Commands> {
    c.lock().unwrap_or_else(PoisonError::into_inner)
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
    fn event(
        &self,
        index: u64,
        time_ns: u64,
        kind: &str,
        detail: String,
    ) -> Result<(), TransportError> {
        crate::net::put_event(&self.events, index, time_ns, kind, detail)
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
) -> Result<UdpBridgeReport, TransportError> {
    validate_rig_id(&opts.rig_id).map_err(|e| TransportError::Invalid(e.to_string()))?;
    layout
        .check("", cfg.chain.len(), cfg.current_limit)
        .map_err(|e| TransportError::Invalid(e.to_string()))?;
    let ts_ns = (cfg.ts * 1e9).round() as u64;
    let id = opts.rig_id.as_str();
    let socket = UdpSocket::bind(opts.listen)
        .map_err(|e| TransportError::Invalid(format!("binding UDP {}: {e}", opts.listen)))?;
    let out_socket = socket
        .try_clone()
        .map_err(|e| TransportError::Invalid(format!("the UDP socket: {e}")))?;
    let io = |e: std::io::Error| TransportError::Invalid(format!("the UDP socket: {e}"));

    let out = Outputs {
        current: publisher(session, Topic::ActuatorCurrent.key(id))?,
        encoder: publisher(session, Topic::ActuatorEncoder.key(id))?,
        aux: match layout.has_aux() {
            true => Some(publisher(session, Topic::AuxEncoders.key(id))?),
            false => None,
        },
        events: publisher(session, Topic::Events.key(id))?,
    };
    let token_key = rig_token(id);
    let _token = session
        .liveliness()
        .declare_token(token_key.clone())
        .wait()
        .map_err(|e| TransportError::zenoh(format!("declaring the token {token_key}"), e))?;
    let presence = Presence::follow(session, id)?;
    let participants = match &opts.wait_for {
        Some(_) => Some(Participants::follow(session, id)?),
        None => None,
    };

    let config_key = Topic::Config.key(id);
    let toml: Arc<str> = cfg.to_toml().into();
    let setup_json: Arc<str> = serde_json::to_string(&opts.setup)
        .unwrap_or_default()
        .into();
    let (reply_toml, reply_setup) = (toml.clone(), setup_json.clone());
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

    let commands = Arc::new(Mutex::new(Commands {
        gate: None,
        watchdog: CommandWatchdog::new(opts.command_watchdog),
        decided: 0,
        recent: VecDeque::with_capacity(RECENT),
        pending: Vec::new(),
        before_start: 0,
        datagrams: 0,
        zero_datagrams: 0,
        unfit: 0,
        send_errors: 0,
        last_sent: 0.0,
        round_trip_ns: Vec::new(),
    }));
    let sender = Arc::new(Sender {
        socket: out_socket,
        target: opts.target,
        layout: layout.clone(),
    });
    let limit = cfg.current_limit;
    let (c2, s2) = (commands.clone(), sender.clone());
    let _subscriber = session
        .declare_subscriber(Topic::CommandCurrent.key(id))
        .callback(move |sample| {
            let at = Instant::now();
            let mut c = lock(&c2);
            let decided = c.decided;
            let Some(gate) = c.gate.as_mut() else {
                c.before_start = c.before_start.saturating_add(1);
                return;
            };
            let verdict = gate.judge_payload(&sample.payload().to_bytes(), decided);
            if let Verdict::Apply { index, current, .. } = verdict {
                let applied = current.clamp(-limit, limit);
                if let Some(trip) = c.watchdog.valid(index, applied, at) {
                    c.pending.push((
                        "command-resumed",
                        format!(
                            "index={index} current={applied} silence_ms={} after the watchdog \
                             sent 0 A from last_index={}",
                            at.saturating_duration_since(trip.last.at).as_millis(),
                            trip.last.index
                        ),
                    ));
                }
                if s2.send(&mut c, index, applied) {
                    if let Some(rx) = c.received_at(index) {
                        let ns = Instant::now().saturating_duration_since(rx).as_nanos();
                        c.round_trip_ns.push(u64::try_from(ns).unwrap_or(u64::MAX));
                    }
                }
            }
        })
        .wait()
        .map_err(|e| TransportError::zenoh("subscribing to the command", e))?;

    // The start handshake, as the rig node's.
    if let Some(timeout) = opts.wait_subscribers {
        wait_for_subscribers(&[&out.current, &out.encoder], timeout, stop)?;
    }
    if let (Some((wanted, timeout)), Some(p)) = (&opts.wait_for, &participants) {
        p.wait_for(id, wanted, *timeout, stop)?;
    }
    let mut report = UdpBridgeReport::default();
    // What the target sent during the handshake is stale: discard it, counted.
    socket.set_nonblocking(true).map_err(io)?;
    let mut buf = vec![0u8; 65_536];
    while socket.recv_from(&mut buf).is_ok() {
        report.datagrams.received += 1;
        report.datagrams.before_start += 1;
    }
    socket.set_nonblocking(false).map_err(io)?;
    socket
        .set_read_timeout(Some(Duration::from_millis(5)))
        .map_err(io)?;

    session
        .put(config_key.clone(), toml.as_bytes())
        .congestion_control(CONGESTION_CONTROL)
        .wait()
        .map_err(|e| TransportError::zenoh(format!("publishing {config_key}"), e))?;

    let waiting_since = Instant::now();
    let mut last_rx = Instant::now();
    let mut t0: Option<Instant> = None;
    let mut last: Option<u64> = None;
    let mut skipped: VecDeque<u64> = VecDeque::new();
    let mut published: u64 = 0;
    loop {
        if stop.load(Ordering::Relaxed) {
            report.end = BridgeEnd::Interrupted;
            break;
        }
        if opts.samples.is_some_and(|n| published >= n) {
            report.end = BridgeEnd::Completed;
            break;
        }
        let (n, from) = match socket.recv_from(&mut buf) {
            Ok(x) => x,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                if last.is_some() && last_rx.elapsed() > opts.target_timeout {
                    tracing::warn!(
                        "the target sent nothing for {:?}: ending the run",
                        opts.target_timeout
                    );
                    report.end = BridgeEnd::TargetSilent;
                    break;
                }
                if last.is_none() && waiting_since.elapsed() > opts.wait_target {
                    return Err(TransportError::Invalid(format!(
                        "no sample datagram on UDP {} within {:.1} s (target {})",
                        opts.listen,
                        opts.wait_target.as_secs_f64(),
                        opts.target
                    )));
                }
                continue;
            }
            Err(e) => {
                // An ICMP "port unreachable" from a command datagram surfaces here on some
                // systems; the link is datagram-based, so it is counted, not fatal.
                tracing::debug!("receiving a datagram: {e}");
                continue;
            }
        };
        let at = Instant::now();
        let d = &mut report.datagrams;
        d.received += 1;
        if from.ip() != opts.target.ip() {
            if d.foreign == 0 {
                tracing::warn!(
                    "a datagram from {from}, not the target {}: refused",
                    opts.target
                );
            }
            d.foreign += 1;
            continue;
        }
        let s = match layout.decode_sample(&buf[..n]) {
            Ok(s) => s,
            Err(r) => {
                match r {
                    Refusal::WrongLength { .. } => d.wrong_length += 1,
                    Refusal::NonFinite => d.non_finite += 1,
                    Refusal::BadIndex => d.bad_index += 1,
                }
                continue;
            }
        };
        let Some(time_ns) = s
            .index
            .checked_mul(ts_ns)
            .filter(|t| t.checked_add(ts_ns).is_some())
        else {
            d.bad_index += 1;
            continue;
        };
        last_rx = at;
        if let Some(l) = last {
            if s.index <= l {
                if let Some(pos) = skipped.iter().position(|&i| i == s.index) {
                    skipped.remove(pos);
                    d.late += 1;
                } else {
                    d.duplicates += 1;
                }
                continue;
            }
            if s.index - l > opts.max_jump {
                d.index_jumps += 1;
                continue;
            }
            let gap = s.index - l - 1;
            if gap > 0 {
                d.skipped += gap;
                if report.gaps.len() < 100 {
                    report.gaps.push((l + 1, s.index - 1));
                }
                for i in (l + 1)..s.index {
                    if skipped.len() == RECENT {
                        skipped.pop_front();
                    }
                    skipped.push_back(i);
                }
            }
        }
        if last.is_none() {
            // The run starts at the target's first accepted index.
            report.first_index = Some(s.index);
            t0 = Some(at);
            let late_window = match opts.command_watchdog {
                None => 1000,
                Some(w) => u64::try_from(w.as_nanos().div_ceil(u128::from(ts_ns.max(1))))
                    .unwrap_or(u64::MAX)
                    .max(1),
            };
            lock(&commands).gate = Some(CommandGate::new(limit, late_window, s.index));
            out.event(
                s.index,
                time_ns,
                "start",
                format!(
                    "rig={} pace=bridge-udp input=command/current start_index={} {} \
                     calibration_mass={} target={} layout_bytes={}",
                    cfg.name,
                    s.index,
                    SessionEvent::chain_word(opts.setup.chain_attached),
                    opts.setup.calibration_mass,
                    opts.target,
                    layout.sample_len()
                ),
            )?;
        }
        // Record the arrival before publishing, so a command that comes back at once finds it.
        {
            let mut c = lock(&commands);
            if c.recent.len() == RECENT {
                c.recent.pop_front();
            }
            c.recent.push_back((s.index, at));
        }
        put(
            &out.current,
            MotorCurrent::new(s.index, time_ns, s.current).encode_to_vec(),
        )?;
        put(
            &out.encoder,
            ActuatorEncoder::new(s.index, time_ns, s.position, s.velocity).encode_to_vec(),
        )?;
        if let Some(p) = &out.aux {
            put(p, AuxEncoders::new(s.index, time_ns, s.aux).encode_to_vec())?;
        }
        last = Some(s.index);
        published += 1;
        report.datagrams.published += 1;

        // The sample being decided is this one; the watchdog's zeros.
        let (trip, pending) = {
            let mut c = lock(&commands);
            c.decided = s.index;
            let due = c.watchdog.last().and_then(|l| {
                let next = l.index.checked_add(1)?;
                (next <= s.index).then(|| c.received_at(next).unwrap_or(l.at))
            });
            let trip = c.watchdog.check(Instant::now(), due);
            if c.watchdog.tripped() && sender.send(&mut c, s.index, 0.0) {
                c.zero_datagrams += 1;
            }
            (trip, std::mem::take(&mut c.pending))
        };
        if let Some(trip) = trip {
            tracing::warn!(
                index = s.index,
                "command watchdog: no valid command for {} ms after {} A; sending 0 A",
                trip.silence.as_millis(),
                trip.last.current
            );
            out.event(
                s.index,
                time_ns,
                "command-watchdog",
                format!(
                    "last_index={} last_current={} silence_ms={}: no valid command; sending 0 A",
                    trip.last.index,
                    trip.last.current,
                    trip.silence.as_millis()
                ),
            )?;
        }
        for (kind, detail) in pending {
            out.event(s.index, time_ns, kind, detail)?;
        }
    }
    report.elapsed_s = t0.map_or(0.0, |t| t.elapsed().as_secs_f64());
    report.last_index = last;

    // Leave the target at zero: a 0 A command for the sample after the last.
    let end_index = last.map_or(0, |l| l.saturating_add(1));
    let end_time = end_index.saturating_mul(ts_ns);
    {
        let mut c = lock(&commands);
        sender.send(&mut c, end_index, 0.0);
        report.commands = c.gate.as_ref().map(|g| g.counts()).unwrap_or_default();
        // No command is sent after the end.
        c.gate = None;
    }
    fill(&mut report, &commands);
    let d = &report.datagrams;
    let last_word = last.map_or_else(|| "none".to_string(), |l| l.to_string());
    out.event(
        end_index,
        end_time,
        "stop",
        format!(
            "reason={} samples={} last_index={last_word} datagrams={} skipped={} late={} \
             lost={} duplicates={} wrong_length={} non_finite={} bad_index={} index_jumps={} \
             foreign={} before_start={} commands_applied={} watchdog_trips={} \
             watchdog_zero_datagrams={} final_command={} rejected_commands={} \
             rejected_by_reason={} conflicting_commands={}",
            report.end.word(),
            d.published,
            d.received,
            d.skipped,
            d.late,
            d.lost(),
            d.duplicates,
            d.wrong_length,
            d.non_finite,
            d.bad_index,
            d.index_jumps,
            d.foreign,
            d.before_start,
            report.commands.applied,
            report.watchdog_trips,
            report.watchdog_zero_datagrams,
            report.final_command,
            report.commands.rejected.total(),
            report.commands.rejected.by_reason(),
            report.commands.conflicting,
        ),
    )?;
    let stopped_at = Instant::now();
    let mut channels = vec![
        Topic::ActuatorCurrent.suffix(),
        Topic::ActuatorEncoder.suffix(),
    ];
    if layout.has_aux() {
        channels.push(Topic::AuxEncoders.suffix());
    }
    let outcome = drain::drain(session, id, &presence, &channels, last, opts.drain_timeout);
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

/// Copy the command side's counts into the report (the gate's counts were taken before).
fn fill(report: &mut UdpBridgeReport, commands: &Mutex<Commands>) {
    let mut c = lock(commands);
    report.commands_before_start = c.before_start;
    report.command_datagrams = c.datagrams;
    report.watchdog_zero_datagrams = c.zero_datagrams;
    report.watchdog_trips = c.watchdog.trips();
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
