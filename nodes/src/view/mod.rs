//! The live view: a rig's signals to a viewer as they arrive (`flexlab record --view`,
//! `flexlab view`), without ever slowing or costing the recording a sample.
//!
//! - The view is fed from the recorder loop ([`crate::record`]) through [`ViewTee`], a
//!   [`RecordSink`] that writes each message into the sink it wraps (the session file) and
//!   then offers it to the view. So the viewer sees exactly what the recording keeps: the
//!   sample gate's quarantined messages never reach it.
//! - The offer never blocks: [`ViewFeed::offer`] decimates, copies the payload and
//!   `try_send`s it into a bounded queue; a full queue (a viewer that cannot keep up) drops
//!   the *view's* copy and counts it ([`ViewChannel::dropped`]). The recording is untouched
//!   either way.
//! - Decimation is by sample time, per channel, and so the same for every channel of a
//!   sample: a message is shown when its sample time is at least `1 / rate` after the
//!   channel's last shown one (or earlier than it: a rig restarted), so a 1 kHz rig shown at
//!   250 Hz shows every 4th sample, on every channel the same ones. Events are never
//!   decimated.
//! - One thread ([`LiveView::start`]) decodes what is queued ([`series`]), gathers it into
//!   columns per rig and channel, and hands them to a [`ViewOutput`] (the CLI's Rerun
//!   stream) every [`ViewOptions::flush_interval`] or every [`MAX_BATCH_ROWS`] rows: a few
//!   dozen column sends a second whatever the sample rate, never one per sample.
//! - Every message offered is accounted for, per rig and channel: decimated, dropped,
//!   undecodable, or sent ([`ViewReport`]).

pub mod series;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{
    sync_channel, Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError,
};
use std::sync::Arc;
use std::time::{Duration, Instant};

use flexlab_schemas::Topic;

use crate::record::RecordSink;
use series::{events_entity, Decoded, Layout, SeriesDecoder};

/// Default [`ViewOptions::rate_hz`]: a 1 kHz rig shows every 4th sample.
pub const DEFAULT_VIEW_RATE_HZ: f64 = 250.0;

/// Default [`ViewOptions::queue`] (messages): 16 s of a 1 kHz rig's four sample channels
/// at the default rate.
pub const DEFAULT_VIEW_QUEUE: usize = 16_384;

/// Rows of one channel gathered before they are sent even if the interval has not passed.
pub const MAX_BATCH_ROWS: usize = 4096;

/// Where the view thread sends its columns (implemented over a Rerun stream by the CLI).
pub trait ViewOutput: Send {
    /// Name the series of `entity` (once, before its first values).
    fn declare(&mut self, entity: &str, label: &str) -> Result<(), String>;
    /// The values of `entity` at sample indexes `index`, sample times `time_ns`.
    fn scalars(
        &mut self,
        entity: &str,
        index: &[u64],
        time_ns: &[u64],
        values: &[f64],
    ) -> Result<(), String>;
    /// A text line of `entity` at sample `index`, time `time_ns`.
    fn text(&mut self, entity: &str, index: u64, time_ns: u64, text: &str) -> Result<(), String>;
    /// Everything sent on its way (called once, at the end).
    fn finish(&mut self) -> Result<(), String>;
}

/// What the view shows and how much it may hold.
#[derive(Debug, Clone)]
pub struct ViewOptions {
    /// The rigs, in the order of their feeds ([`LiveView::feed`]).
    pub rigs: Vec<String>,
    /// Samples shown per second and channel, by sample time (`0`: every sample).
    pub rate_hz: f64,
    /// Messages queued for the view thread; beyond it the view's copies are dropped.
    pub queue: usize,
    /// How often gathered columns are sent.
    pub flush_interval: Duration,
}

impl ViewOptions {
    /// [`DEFAULT_VIEW_RATE_HZ`], [`DEFAULT_VIEW_QUEUE`], columns sent every 50 ms.
    pub fn new(rigs: Vec<String>) -> Self {
        Self {
            rigs,
            rate_hz: DEFAULT_VIEW_RATE_HZ,
            queue: DEFAULT_VIEW_QUEUE,
            flush_interval: Duration::from_millis(50),
        }
    }

    /// The decimation period (ns) of `rate_hz`: 0 shows every sample.
    fn period_ns(&self) -> u64 {
        if self.rate_hz.is_finite() && self.rate_hz > 0.0 {
            // Saturating: a rate below 1e-9 Hz shows the first sample only.
            (1e9 / self.rate_hz).round() as u64
        } else {
            0
        }
    }
}

/// Counts of one rig's channel, shared by its feed and the view thread.
#[derive(Debug, Default)]
struct Counts {
    offered: AtomicU64,
    decimated: AtomicU64,
    dropped: AtomicU64,
    undecodable: AtomicU64,
    sent: AtomicU64,
}

fn add(c: &AtomicU64, n: u64) {
    c.fetch_add(n, Ordering::Relaxed);
}

/// Per rig, per channel ([`Topic::ALL`] order).
type Counters = Vec<[Counts; 7]>;

fn slot(topic: Topic) -> usize {
    Topic::ALL.iter().position(|t| *t == topic).unwrap_or(0)
}

/// A message on its way to the view thread.
struct Queued {
    rig: usize,
    topic: Topic,
    index: u64,
    time_ns: u64,
    payload: Vec<u8>,
}

/// Decimation by sample time, per channel (the module doc).
#[derive(Debug, Clone)]
pub struct Decimator {
    period_ns: u64,
    last_shown: [Option<u64>; 7],
}

impl Decimator {
    /// Shows a message per channel every `period_ns` of sample time (`0`: every message).
    pub fn new(period_ns: u64) -> Self {
        Self {
            period_ns,
            last_shown: [None; 7],
        }
    }

    /// Whether the message of `topic` at `time_ns` is shown.
    pub fn show(&mut self, topic: Topic, time_ns: u64) -> bool {
        if self.period_ns == 0 || topic == Topic::Events {
            return true;
        }
        let last = &mut self.last_shown[slot(topic)];
        match *last {
            Some(t) if time_ns >= t && time_ns - t < self.period_ns => false,
            _ => {
                *last = Some(time_ns);
                true
            }
        }
    }
}

/// One rig's way into the view: decimates and queues without ever blocking.
pub struct ViewFeed {
    tx: SyncSender<Queued>,
    rig: usize,
    decimator: Decimator,
    counters: Arc<Counters>,
}

impl std::fmt::Debug for ViewFeed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ViewFeed").field("rig", &self.rig).finish()
    }
}

impl ViewFeed {
    /// Offer one message (as written to the recording) to the view: decimated, or queued,
    /// or — the queue full or the view gone — dropped and counted. Never blocks.
    pub fn offer(&mut self, topic: Topic, index: u64, time_ns: u64, payload: &[u8]) {
        if topic == Topic::Config {
            return;
        }
        let c = &self.counters[self.rig][slot(topic)];
        add(&c.offered, 1);
        if !self.decimator.show(topic, time_ns) {
            add(&c.decimated, 1);
            return;
        }
        let msg = Queued {
            rig: self.rig,
            topic,
            index,
            time_ns,
            payload: payload.to_vec(),
        };
        match self.tx.try_send(msg) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => add(&c.dropped, 1),
        }
    }
}

/// A [`RecordSink`] that writes into `inner` and offers what was written to the view.
pub struct ViewTee<'a, S: RecordSink + ?Sized> {
    inner: &'a mut S,
    feed: ViewFeed,
}

impl<'a, S: RecordSink + ?Sized> ViewTee<'a, S> {
    /// Write into `inner`, show through `feed`.
    pub fn new(inner: &'a mut S, feed: ViewFeed) -> Self {
        Self { inner, feed }
    }
}

impl<S: RecordSink + ?Sized> RecordSink for ViewTee<'_, S> {
    fn write_message(
        &mut self,
        topic: Topic,
        rig_id: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        index: u64,
        payload: &[u8],
    ) -> Result<(), String> {
        self.inner
            .write_message(topic, rig_id, log_time_ns, publish_time_ns, index, payload)?;
        self.feed.offer(topic, index, publish_time_ns, payload);
        Ok(())
    }
    fn rig_config(&mut self, toml: &str) -> Result<(), String> {
        self.inner.rig_config(toml)
    }
    fn tick(&mut self, now_ns: u64) -> Result<(), String> {
        self.inner.tick(now_ns)
    }
    fn start_run(&mut self, rig_id: &str, first: Option<u64>) -> Result<(), String> {
        self.inner.start_run(rig_id, first)
    }
    fn expect_last(&mut self, rig_id: &str, topic: Topic, last: u64) -> Result<(), String> {
        self.inner.expect_last(rig_id, topic, last)
    }
    fn quarantine(&mut self, key: &str, reason: &str, log_time_ns: u64, payload: &[u8]) {
        self.inner.quarantine(key, reason, log_time_ns, payload);
    }
}

/// What the view did with one rig's channel.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ViewChannel {
    /// The rig.
    pub rig: String,
    /// The channel's key.
    pub key: String,
    /// Messages offered (written to the recording, or received by `flexlab view`).
    pub offered: u64,
    /// Left out by the decimation (by design, not lost).
    pub decimated: u64,
    /// Dropped because the view's queue was full (the viewer could not keep up).
    pub dropped: u64,
    /// Not decodable as the channel's message.
    pub undecodable: u64,
    /// Handed to the output (the viewer's stream); a stream that failed or did not take
    /// them in time says so in [`ViewReport::error`].
    pub sent: u64,
    /// Samples the rig published on the channel that never reached this process (before
    /// the first received, in the gaps, after the last: `RecordStats::never_received`), as
    /// the caller counted them: `flexlab view` sets it; under `record --view` the
    /// recording's own report counts them.
    pub missed: u64,
    /// `missed` counts the tail to the last index the rig's `start` planned, because the
    /// rig vanished before a `stop` named its last one: an upper bound (the run may have
    /// ended sooner).
    #[serde(default)]
    pub missed_to_planned_end: bool,
}

/// What the view did, at its end.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ViewReport {
    /// Per rig and channel with anything offered.
    pub channels: Vec<ViewChannel>,
    /// The first error of the viewer's stream (after it nothing more was sent), or of its
    /// final flush.
    pub error: Option<String>,
}

impl ViewReport {
    /// Messages dropped over every channel.
    pub fn dropped(&self) -> u64 {
        self.channels
            .iter()
            .fold(0, |a, c| a.saturating_add(c.dropped))
    }
    /// Messages sent over every channel.
    pub fn sent(&self) -> u64 {
        self.channels
            .iter()
            .fold(0, |a, c| a.saturating_add(c.sent))
    }
}

/// The running view: its thread and the counts.
pub struct LiveView {
    tx: Option<SyncSender<Queued>>,
    closing: Arc<AtomicBool>,
    counters: Arc<Counters>,
    rigs: Vec<String>,
    period_ns: u64,
    thread: Option<std::thread::JoinHandle<Option<String>>>,
}

impl std::fmt::Debug for LiveView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveView")
            .field("rigs", &self.rigs)
            .finish()
    }
}

impl LiveView {
    /// Start the view thread, sending to `output`.
    pub fn start<O: ViewOutput + 'static>(output: O, opts: &ViewOptions) -> std::io::Result<Self> {
        let (tx, rx) = sync_channel::<Queued>(opts.queue.max(1));
        let counters: Arc<Counters> = Arc::new(
            opts.rigs
                .iter()
                .map(|_| std::array::from_fn(|_| Counts::default()))
                .collect(),
        );
        let closing = Arc::new(AtomicBool::new(false));
        let state = ViewThread {
            rx,
            closing: closing.clone(),
            counters: counters.clone(),
            rigs: opts.rigs.clone(),
            flush_interval: opts.flush_interval,
            output,
        };
        let thread = std::thread::Builder::new()
            .name("flexlab-view".to_string())
            .spawn(move || state.run())?;
        Ok(Self {
            tx: Some(tx),
            closing,
            counters,
            rigs: opts.rigs.clone(),
            period_ns: opts.period_ns(),
            thread: Some(thread),
        })
    }

    /// The feed of the rig `rig` (its position in [`ViewOptions::rigs`]); `None` for one
    /// not in the list.
    pub fn feed(&self, rig: usize) -> Option<ViewFeed> {
        let tx = self.tx.as_ref()?.clone();
        (rig < self.rigs.len()).then(|| ViewFeed {
            tx,
            rig,
            decimator: Decimator::new(self.period_ns),
            counters: self.counters.clone(),
        })
    }

    /// The counts so far.
    pub fn snapshot(&self) -> Vec<ViewChannel> {
        let mut out = Vec::new();
        for (r, rig) in self.rigs.iter().enumerate() {
            for (t, topic) in Topic::ALL.iter().enumerate() {
                let c = &self.counters[r][t];
                let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
                if get(&c.offered) == 0 {
                    continue;
                }
                out.push(ViewChannel {
                    rig: rig.clone(),
                    key: topic.key(rig),
                    offered: get(&c.offered),
                    decimated: get(&c.decimated),
                    dropped: get(&c.dropped),
                    undecodable: get(&c.undecodable),
                    sent: get(&c.sent),
                    missed: 0,
                    missed_to_planned_end: false,
                });
            }
        }
        out
    }

    /// Send what is still queued, finish the output, and report, waiting at most
    /// `timeout` for the thread: an output that blocks (a viewer that never connected, the
    /// SDK's queue full) is left behind with an error in the report, and the caller goes on.
    /// Feeds still alive after this find the view gone (their offers count as dropped).
    pub fn finish(mut self, timeout: Duration) -> ViewReport {
        self.tx = None;
        self.closing.store(true, Ordering::Relaxed);
        let deadline = Instant::now() + timeout;
        let error = match self.thread.take() {
            Some(t) => {
                while !t.is_finished() && Instant::now() < deadline {
                    std::thread::sleep(Duration::from_millis(5));
                }
                if t.is_finished() {
                    t.join()
                        .unwrap_or_else(|_| Some("the view thread panicked".to_string()))
                } else {
                    Some(format!(
                        "the viewer did not take the view's data within {:.0} s (not connected, or too slow); the view's last samples may be missing",
                        timeout.as_secs_f64()
                    ))
                }
            }
            None => None,
        };
        ViewReport {
            channels: self.snapshot(),
            error,
        }
    }
}

impl Drop for LiveView {
    /// Unfinished (an error path): the thread sends what is queued and ends on its own.
    fn drop(&mut self) {
        self.closing.store(true, Ordering::Relaxed);
    }
}

/// One rig's channel gathered into columns.
struct Columns {
    layout: Option<Layout>,
    entities: Vec<String>,
    index: Vec<u64>,
    time_ns: Vec<u64>,
    /// Per entity, its values.
    values: Vec<Vec<f64>>,
}

impl Columns {
    fn new() -> Self {
        Self {
            layout: None,
            entities: Vec::new(),
            index: Vec::new(),
            time_ns: Vec::new(),
            values: Vec::new(),
        }
    }
}

struct ViewThread<O> {
    rx: Receiver<Queued>,
    closing: Arc<AtomicBool>,
    counters: Arc<Counters>,
    rigs: Vec<String>,
    flush_interval: Duration,
    output: O,
}

impl<O: ViewOutput> ViewThread<O> {
    /// The thread's body: the first error, if any.
    fn run(mut self) -> Option<String> {
        let mut columns: Vec<Vec<Columns>> = self
            .rigs
            .iter()
            .map(|_| (0..7).map(|_| Columns::new()).collect())
            .collect();
        let mut declared = std::collections::BTreeSet::new();
        let mut decoder = SeriesDecoder::default();
        let mut values = Vec::new();
        let mut next_send = Instant::now() + self.flush_interval;
        let mut error: Option<String> = None;
        loop {
            let wait = next_send
                .saturating_duration_since(Instant::now())
                .min(Duration::from_millis(10));
            let item = match self.rx.recv_timeout(wait) {
                Ok(m) => Some(m),
                Err(RecvTimeoutError::Timeout) => {
                    if self.closing.load(Ordering::Relaxed) {
                        match self.rx.try_recv() {
                            Ok(m) => Some(m),
                            Err(TryRecvError::Empty | TryRecvError::Disconnected) => break,
                        }
                    } else {
                        None
                    }
                }
                Err(RecvTimeoutError::Disconnected) => break,
            };
            if let (Some(m), None) = (item, &error) {
                if let Err(e) = self.take(m, &mut columns, &mut declared, &mut decoder, &mut values)
                {
                    error = Some(e);
                }
            }
            if Instant::now() >= next_send {
                if error.is_none() {
                    if let Err(e) = self.send_all(&mut columns) {
                        error = Some(e);
                    }
                }
                next_send = Instant::now() + self.flush_interval;
            }
        }
        if error.is_none() {
            if let Err(e) = self.send_all(&mut columns) {
                error = Some(e);
            }
        }
        // The stream is finished even after an error: what was sent gets its chance.
        let finished = self.output.finish();
        error.or(finished.err())
    }

    /// Gather one queued message (sending its channel's columns when full or re-shaped).
    fn take(
        &mut self,
        m: Queued,
        columns: &mut [Vec<Columns>],
        declared: &mut std::collections::BTreeSet<String>,
        decoder: &mut SeriesDecoder,
        values: &mut Vec<f64>,
    ) -> Result<(), String> {
        let counts = &self.counters[m.rig][slot(m.topic)];
        let rig = self.rigs[m.rig].clone();
        let layout = match decoder.decode(m.topic, &m.payload, values) {
            Ok(Decoded::Scalars(l)) => l,
            Ok(Decoded::Text(text)) => {
                self.output
                    .text(&events_entity(&rig), m.index, m.time_ns, &text)?;
                add(&counts.sent, 1);
                return Ok(());
            }
            Err(_) => {
                add(&counts.undecodable, 1);
                return Ok(());
            }
        };
        let s = slot(m.topic);
        if columns[m.rig][s].layout != Some(layout) {
            self.send(m.rig, s, &mut columns[m.rig][s])?;
            let c = &mut columns[m.rig][s];
            let entities = layout.entities(&rig);
            for (path, label) in &entities {
                if declared.insert(path.clone()) {
                    self.output.declare(path, label)?;
                }
            }
            c.entities = entities.into_iter().map(|(p, _)| p).collect();
            c.values = c.entities.iter().map(|_| Vec::new()).collect();
            c.layout = Some(layout);
        }
        let c = &mut columns[m.rig][s];
        c.index.push(m.index);
        c.time_ns.push(m.time_ns);
        for (col, v) in c.values.iter_mut().zip(values.iter()) {
            col.push(*v);
        }
        if c.index.len() >= MAX_BATCH_ROWS {
            self.send(m.rig, s, &mut columns[m.rig][s])?;
        }
        Ok(())
    }

    /// Send one channel's gathered rows (one column send per entity).
    fn send(&mut self, rig: usize, s: usize, c: &mut Columns) -> Result<(), String> {
        let rows = c.index.len();
        if rows == 0 {
            return Ok(());
        }
        for (entity, values) in c.entities.iter().zip(c.values.iter_mut()) {
            self.output.scalars(entity, &c.index, &c.time_ns, values)?;
            values.clear();
        }
        c.index.clear();
        c.time_ns.clear();
        add(&self.counters[rig][s].sent, rows as u64);
        Ok(())
    }

    fn send_all(&mut self, columns: &mut [Vec<Columns>]) -> Result<(), String> {
        for (r, per_rig) in columns.iter_mut().enumerate() {
            for (s, c) in per_rig.iter_mut().enumerate() {
                self.send(r, s, c)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
