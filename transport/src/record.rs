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
//! - Stops when `stop` is set (SIGINT / SIGTERM in the CLI) or after `duration`; messages
//!   already received are written before it returns.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, TryRecvError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use flexlab_schemas::{peek_stamp, rig_wildcard, validate_rig_id, SessionEvent, Topic};
use prost::Message;
use zenoh::{Session, Wait};

use crate::error::TransportError;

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
        self.messages += 1;
        self.bytes += payload.len() as u64;
        Ok(())
    }
    fn rig_config(&mut self, _toml: &str) -> Result<(), String> {
        self.configs += 1;
        Ok(())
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
    /// Stop once the rig (or an experiment) announces the end of its run — a `stop` event
    /// on `…/events` — after [`STOP_LINGER`] for the messages still in flight.
    pub until_stop: bool,
}

/// After a `stop` event (with [`RecordOptions::until_stop`]), how long the recorder keeps
/// receiving before it closes.
pub const STOP_LINGER: Duration = Duration::from_millis(500);

/// Whether `msg` is a `stop` event of rig `rig_id`.
fn is_stop_event(msg: &Received, rig_id: &str) -> bool {
    match Topic::from_key(msg.sample.key_expr().as_str()) {
        Some((id, Topic::Events)) if id == rig_id => {
            SessionEvent::decode(&*msg.sample.payload().to_bytes()).is_ok_and(|e| e.kind == "stop")
        }
        _ => false,
    }
}

impl RecordOptions {
    /// Defaults: until stopped, 2 s for the configuration, a 65 536-message queue, status
    /// every 500 ms.
    pub fn new(rig_id: impl Into<String>) -> Self {
        Self {
            rig_id: rig_id.into(),
            duration: None,
            config_timeout: Duration::from_secs(2),
            queue: 1 << 16,
            status_interval: Duration::from_millis(500),
            until_stop: false,
        }
    }
}

/// Live counters of one channel, as messages arrive.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ChannelCounters {
    /// Messages received and written.
    pub messages: u64,
    /// Payload bytes.
    pub bytes: u64,
    /// First and last sample index seen.
    pub first_index: Option<u64>,
    pub last_index: Option<u64>,
    /// Indices skipped (`index > last + 1` adds `index − last − 1`).
    pub missing: u64,
    /// Messages whose index was not above the last one (repeats, or a rig that restarted
    /// its numbering).
    pub repeated: u64,
}

impl ChannelCounters {
    fn observe(&mut self, index: u64, bytes: usize, track_gaps: bool) {
        self.messages += 1;
        self.bytes += bytes as u64;
        if self.first_index.is_none() {
            self.first_index = Some(index);
        }
        if track_gaps {
            if let Some(last) = self.last_index {
                if index > last + 1 {
                    self.missing += index - last - 1;
                } else if index <= last {
                    self.repeated += 1;
                }
            }
        }
        self.last_index = Some(index);
    }
}

/// A snapshot of the recorder loop.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordStats {
    /// Time since the loop started (s).
    pub elapsed_s: f64,
    /// Per channel.
    pub channels: BTreeMap<Topic, ChannelCounters>,
    /// Configurations received (distinct texts).
    pub configs: u64,
    /// Messages on keys under the rig that are not flexlab topics (skipped).
    pub unknown_keys: u64,
    /// Messages whose index/time could not be read (written with index 0).
    pub undecodable: u64,
}

impl RecordStats {
    /// Messages over every channel.
    pub fn messages(&self) -> u64 {
        self.channels.values().map(|c| c.messages).sum()
    }
    /// Payload bytes over every channel.
    pub fn bytes(&self) -> u64 {
        self.channels.values().map(|c| c.bytes).sum()
    }
    /// Missing indices over every channel, as seen live.
    pub fn missing(&self) -> u64 {
        self.channels.values().map(|c| c.missing).sum()
    }
}

/// Whether gaps are counted on `topic` (one message per sample; events are sparse).
pub fn per_sample(topic: Topic) -> bool {
    !matches!(topic, Topic::Events | Topic::Config)
}

struct Received {
    log_time_ns: u64,
    sample: zenoh::sample::Sample,
}

/// Nanoseconds since the Unix epoch on the system clock (0 if the clock is before 1970).
pub fn unix_time_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// Record `opts.rig_id` from `session` into `sink` until `stop` or the duration.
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
) -> Result<RecordStats, TransportError>
where
    S: RecordSink + ?Sized,
    C: Fn() -> u64 + Send + Sync + 'static,
    F: FnMut(&RecordStats),
{
    validate_rig_id(&opts.rig_id).map_err(|e| TransportError::Invalid(e.to_string()))?;
    let rig_id = opts.rig_id.as_str();
    let (tx, rx) = sync_channel::<Received>(opts.queue.max(1));
    let tx_query = tx.clone();
    let clock = Arc::new(clock);
    let cb_clock = clock.clone();
    let wildcard = rig_wildcard(rig_id);
    let subscriber = session
        .declare_subscriber(wildcard.clone())
        .callback(move |sample| {
            let log_time_ns = cb_clock();
            let msg = Received {
                log_time_ns,
                sample,
            };
            // Blocks when the queue is full: back-pressure, not loss. Fails only after the
            // loop has ended.
            let _ = tx.send(msg);
        })
        .wait()
        .map_err(|e| TransportError::zenoh(format!("subscribing to {wildcard}"), e))?;

    let start = Instant::now();
    let mut stats = RecordStats::default();
    let mut last_config: Option<String> = None;

    // The configuration: asked for at start and again every `CONFIG_REQUERY` (a rig that
    // starts later, or restarts, answers; its own `put` may have gone out before this
    // recorder was connected). Replies go through the same queue as the samples.
    let config_key = Topic::Config.key(rig_id);
    let query_config = || -> Result<(), TransportError> {
        let tx = tx_query.clone();
        let clock = clock.clone();
        session
            .get(config_key.clone())
            .timeout(opts.config_timeout)
            .callback(move |reply| {
                if let Ok(sample) = reply.result() {
                    let _ = tx.send(Received {
                        log_time_ns: clock(),
                        sample: sample.clone(),
                    });
                }
            })
            .wait()
            .map_err(|e| TransportError::zenoh(format!("querying {config_key}"), e))
    };
    query_config()?;
    let mut next_query = Instant::now() + CONFIG_REQUERY;

    let mut end = opts.duration.map(|d| start + d);
    let mut next_status = Instant::now() + opts.status_interval;
    let mut next_tick = Instant::now() + TICK;
    loop {
        let now = Instant::now();
        if stop.load(Ordering::Relaxed) || end.is_some_and(|e| now >= e) {
            break;
        }
        if now >= next_tick {
            sink.tick(clock()).map_err(TransportError::Log)?;
            next_tick = now + TICK;
        }
        if now >= next_query {
            query_config()?;
            next_query = now + CONFIG_REQUERY;
        }
        let mut wait = next_status.min(next_tick).saturating_duration_since(now);
        if let Some(e) = end {
            wait = wait.min(e.saturating_duration_since(now));
        }
        // Drain what is queued; when the queue is empty, sleep instead of blocking on it:
        // a blocked receiver costs zenoh's receive thread a wake-up per message, which at
        // a few thousand messages a second is most of the recorder's CPU.
        let mut drained = 0;
        loop {
            match rx.try_recv() {
                Ok(msg) => {
                    if opts.until_stop && is_stop_event(&msg, rig_id) {
                        let linger = Instant::now() + STOP_LINGER;
                        end = Some(end.map_or(linger, |e| e.min(linger)));
                    }
                    handle(sink, rig_id, &mut stats, &mut last_config, msg)?;
                    drained += 1;
                    if drained == 8192 {
                        break;
                    }
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => break,
            }
        }
        if drained == 0 {
            std::thread::sleep(wait.clamp(Duration::from_micros(100), POLL));
        }
        if Instant::now() >= next_status {
            stats.elapsed_s = start.elapsed().as_secs_f64();
            on_status(&stats);
            next_status += opts.status_interval;
            if next_status < Instant::now() {
                next_status = Instant::now() + opts.status_interval;
            }
        }
    }
    // Stop receiving, then write what already arrived. The undeclaration runs on its own
    // thread while this one keeps draining: a callback blocked on a full queue must not
    // hold it up.
    let undeclared = std::thread::scope(|scope| {
        let undeclare = scope.spawn(move || subscriber.undeclare().wait());
        let mut result: Result<(), TransportError> = Ok(());
        while !undeclare.is_finished() {
            match rx.recv_timeout(Duration::from_millis(1)) {
                Ok(msg) if result.is_ok() => {
                    result = handle(sink, rig_id, &mut stats, &mut last_config, msg);
                }
                _ => {}
            }
        }
        let joined = undeclare
            .join()
            .unwrap_or_else(|_| Err("the undeclaring thread panicked".into()));
        result.and(joined.map_err(|e| TransportError::zenoh("undeclaring the subscriber", e)))
    });
    undeclared?;
    while let Ok(msg) = rx.try_recv() {
        handle(sink, rig_id, &mut stats, &mut last_config, msg)?;
    }
    stats.elapsed_s = start.elapsed().as_secs_f64();
    Ok(stats)
}

fn take_config<S: RecordSink + ?Sized>(
    sink: &mut S,
    stats: &mut RecordStats,
    last: &mut Option<String>,
    text: String,
) -> Result<(), TransportError> {
    if last.as_deref() == Some(text.as_str()) {
        return Ok(());
    }
    if last.is_some() {
        tracing::warn!("the rig configuration changed during the recording");
    }
    sink.rig_config(&text).map_err(TransportError::Log)?;
    stats.configs += 1;
    *last = Some(text);
    Ok(())
}

fn handle<S: RecordSink + ?Sized>(
    sink: &mut S,
    rig_id: &str,
    stats: &mut RecordStats,
    last_config: &mut Option<String>,
    msg: Received,
) -> Result<(), TransportError> {
    let key = msg.sample.key_expr().as_str();
    let payload = msg.sample.payload().to_bytes();
    let topic = match Topic::from_key(key) {
        Some((id, topic)) if id == rig_id => topic,
        _ => {
            stats.unknown_keys += 1;
            if stats.unknown_keys == 1 {
                tracing::warn!(key, "skipping a key that is not a flexlab topic");
            }
            return Ok(());
        }
    };
    if topic == Topic::Config {
        let text = String::from_utf8_lossy(&payload).into_owned();
        return take_config(sink, stats, last_config, text);
    }
    let stamp = match peek_stamp(&payload) {
        Ok(s) => s,
        Err(e) => {
            stats.undecodable += 1;
            tracing::warn!(key, "cannot read the sample index: {e}");
            Default::default()
        }
    };
    sink.write_message(
        topic,
        rig_id,
        msg.log_time_ns,
        stamp.time_ns,
        stamp.index,
        &payload,
    )
    .map_err(TransportError::Log)?;
    stats
        .channels
        .entry(topic)
        .or_default()
        .observe(stamp.index, payload.len(), per_sample(topic));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counters_see_gaps_and_repeats() {
        let mut c = ChannelCounters::default();
        for i in [0, 1, 2, 5, 6, 6, 3, 4] {
            c.observe(i, 10, true);
        }
        assert_eq!(c.messages, 8);
        assert_eq!(c.missing, 2);
        assert_eq!(c.repeated, 2);
        assert_eq!((c.first_index, c.last_index), (Some(0), Some(4)));
    }
}
