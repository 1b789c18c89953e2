//! What a session file holds — channels, message counts, time span, sample rate, gaps,
//! rig configuration, experiment — like `mcap info`, plus the gap report computed from the
//! sample indices: the report of `flexlab inspect`. Streams the file (constant memory).
//!
//! A message that does not decode is counted on its channel (`undecodable`) and kept out of
//! the index accounting; it says nothing about whether the file is complete (the summary
//! does). A rig's `start` event after samples is a restart: the accounting of every channel
//! begins a new run there, so a restarted rig's samples are not duplicates.

use std::collections::BTreeMap;
use std::path::Path;

use flexlab_recorder::{
    metadata, ChannelGaps, GapTracker, ReadError, RecordedMessage, SessionReader, Topic,
};
use flexlab_schemas::{
    ActuatorEncoder, AuxEncoders, ControllerEstimate, CurrentCommand, MotorCurrent, SessionEvent,
};
use serde::Serialize;

#[derive(Debug, Default, Serialize)]
pub struct ChannelStats {
    pub schema: String,
    pub messages: u64,
    pub first_index: Option<u64>,
    pub last_index: Option<u64>,
    pub first_time_ns: Option<u64>,
    pub last_time_ns: Option<u64>,
    pub rate_hz: f64,
    pub missing: u64,
    pub duplicates: u64,
    /// Messages that do not decode (skipped, not counted in `messages`).
    pub undecodable: u64,
    pub gaps: Vec<(u64, u64)>,
    /// For the rate: the previous sample time of the current run, and the time and number
    /// of the steps forward (a restart or time going backwards is no step).
    #[serde(skip)]
    previous_ns: Option<u64>,
    #[serde(skip)]
    steps: (u64, u64),
}

#[derive(Debug, Serialize)]
pub struct Inspection {
    pub file: String,
    pub bytes: u64,
    pub finished: bool,
    pub chunks: u64,
    pub read_error: Option<String>,
    /// Rig restarts (its `start` event after samples).
    pub restarts: u64,
    /// Messages that do not decode, over all channels.
    pub undecodable: u64,
    /// The first of them, each naming its channel, message number and record.
    pub undecodable_first: Vec<String>,
    pub channels: BTreeMap<String, ChannelStats>,
    /// Channels that are not flexlab's (another schema or encoding, no schema): listed with
    /// their message counts, not read.
    pub foreign_channels: Vec<flexlab_recorder::ForeignChannel>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
}

/// Why a message does not decode as its topic's message, if it does not.
fn decode_error(m: &RecordedMessage) -> Option<String> {
    let e = match m.topic() {
        Topic::ActuatorCurrent => m.decode::<MotorCurrent>().err(),
        Topic::ActuatorEncoder => m.decode::<ActuatorEncoder>().err(),
        Topic::AuxEncoders => m.decode::<AuxEncoders>().err(),
        Topic::CommandCurrent => m.decode::<CurrentCommand>().err(),
        Topic::ControllerEstimate => m.decode::<ControllerEstimate>().err(),
        Topic::Events => m.decode::<SessionEvent>().err(),
        _ => None,
    };
    e.map(|e| e.to_string())
}

/// Index accounting per channel, run by run (a rig restart closes a run).
#[derive(Default)]
struct Runs {
    current: BTreeMap<String, GapTracker>,
    done: BTreeMap<String, Vec<ChannelGaps>>,
    /// A per-sample message arrived in the current run.
    samples: bool,
    restarts: u64,
}

impl Runs {
    fn restart(&mut self) {
        for (key, t) in std::mem::take(&mut self.current) {
            self.done.entry(key).or_default().push(t.report());
        }
        self.samples = false;
        self.restarts += 1;
    }

    fn reports(mut self) -> BTreeMap<String, Vec<ChannelGaps>> {
        for (key, t) in self.current {
            self.done.entry(key).or_default().push(t.report());
        }
        self.done
    }
}

/// Read the session `file` through and report what it holds. A file that is not a
/// session at all (or cannot be read) is an error; a damaged one gives its report with
/// `read_error` set.
pub fn inspect(file: &Path) -> Result<Inspection, ReadError> {
    let bytes = std::fs::metadata(file).map(|m| m.len()).unwrap_or(0);
    let mut reader = SessionReader::open(file)?;
    let mut stats: BTreeMap<String, ChannelStats> = BTreeMap::new();
    let mut runs = Runs::default();
    let mut read_error = None;
    let mut undecodable_first = Vec::new();
    let mut undecodable = 0u64;
    for m in reader.by_ref() {
        let m = match m {
            Ok(m) => m,
            // Not a session at all (or unreadable): an error, not a damaged session.
            Err(e @ (ReadError::NotMcap { .. } | ReadError::Io { .. })) => return Err(e),
            Err(e) => {
                read_error = Some(e.to_string());
                break;
            }
        };
        let key = m.channel.key.clone();
        let s = stats.entry(key.clone()).or_default();
        if s.schema.is_empty() {
            s.schema = m.channel.schema.clone();
        }
        if let Some(e) = decode_error(&m) {
            s.undecodable += 1;
            undecodable += 1;
            if undecodable_first.len() < 20 {
                undecodable_first.push(format!(
                    "channel {key}, message {}: undecodable message, skipped: {e}",
                    m.number
                ));
            }
            continue;
        }
        s.messages += 1;
        s.first_index.get_or_insert(m.index);
        s.last_index = Some(m.index);
        s.first_time_ns.get_or_insert(m.time_ns);
        s.last_time_ns = Some(m.time_ns);
        if let Some(dt) = s.previous_ns.and_then(|p| m.time_ns.checked_sub(p)) {
            s.steps = (s.steps.0.saturating_add(dt), s.steps.1 + 1);
        }
        s.previous_ns = Some(m.time_ns);
        let per_sample = m.channel.topic.is_per_sample();
        if m.topic() == Topic::Events
            && runs.samples
            && m.decode::<SessionEvent>()
                .is_ok_and(|e| flexlab_replay::session::is_rig_start(&e))
        {
            // The rig restarted: a new run of every channel begins with its start event.
            runs.restart();
            for s in stats.values_mut() {
                s.previous_ns = None;
            }
        }
        runs.samples |= per_sample;
        let tracker = runs.current.entry(key).or_insert_with(|| {
            if per_sample {
                GapTracker::expecting_from(m.index)
            } else {
                GapTracker::sparse()
            }
        });
        tracker.observe(m.index);
    }
    // What the reader skipped (a stamp that is not protobuf, an undefined channel).
    for e in reader.bad_messages() {
        if let Some(c) = e.location().and_then(|l| l.channel.as_ref()) {
            stats.entry(c.clone()).or_default().undecodable += 1;
        }
        if undecodable_first.len() < 20 {
            undecodable_first.push(e.to_string());
        }
    }
    undecodable += reader.bad_message_count();
    let restarts = runs.restarts;
    for (key, reports) in runs.reports() {
        if let Some(s) = stats.get_mut(&key) {
            for r in &reports {
                s.missing += r.missing;
                s.duplicates += r.duplicates;
                s.gaps.extend(
                    r.segments
                        .iter()
                        .flat_map(|seg| seg.missing.iter().map(|g| (g.first, g.last))),
                );
            }
            let (span_ns, steps) = s.steps;
            if span_ns > 0 {
                s.rate_hz = steps as f64 / (span_ns as f64 * 1e-9);
            }
        }
    }
    let metadata: BTreeMap<String, BTreeMap<String, String>> = reader
        .metadata()
        .iter()
        .map(|m| (m.name.clone(), m.metadata.clone()))
        .collect();
    let info = Inspection {
        file: file.display().to_string(),
        bytes,
        finished: reader.finished(),
        chunks: reader.chunks(),
        read_error,
        restarts,
        undecodable,
        undecodable_first,
        channels: stats,
        foreign_channels: reader.foreign_channels().to_vec(),
        metadata,
    };
    Ok(info)
}

impl Inspection {
    /// Whether the file is whole: read to its end, summary and indexes present.
    pub fn complete(&self) -> bool {
        self.read_error.is_none() && self.finished
    }

    /// The report for a reader.
    pub fn text(&self) -> String {
        text(self)
    }
}

fn text(i: &Inspection) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    let _ = writeln!(
        o,
        "file:     {} ({} bytes, {} chunks)",
        i.file, i.bytes, i.chunks
    );
    let _ = writeln!(
        o,
        "complete: {}",
        if i.finished {
            "yes (summary and indexes present)"
        } else if i.read_error.is_some() {
            "NO — reading stopped (below): run `flexlab recover`"
        } else {
            "NO — no summary (recorder killed?): run `flexlab recover`"
        }
    );
    if let Some(e) = &i.read_error {
        let _ = writeln!(o, "stops:    {e}");
    }
    if i.restarts > 0 {
        let _ = writeln!(
            o,
            "restarts: {} (the rig's start event after samples; each channel's accounting \
             begins a new run there)",
            i.restarts
        );
    }
    if i.undecodable > 0 {
        let _ = writeln!(
            o,
            "skipped:  {} undecodable messages (not counted below; the rest of the file is read)",
            i.undecodable
        );
        for e in &i.undecodable_first {
            let _ = writeln!(o, "    {e}");
        }
    }
    let start = i.channels.values().filter_map(|c| c.first_time_ns).min();
    let end = i.channels.values().filter_map(|c| c.last_time_ns).max();
    if let (Some(a), Some(b)) = (start, end) {
        let _ = writeln!(
            o,
            "span:     {:.3} s of sample time ({} ns … {} ns)",
            b.saturating_sub(a) as f64 * 1e-9,
            a,
            b
        );
    }
    let _ = writeln!(
        o,
        "\n{:<40} {:<26} {:>9} {:>10} {:>9} {:>6} {:>6}",
        "channel", "schema", "messages", "rate Hz", "missing", "dups", "undec"
    );
    for (k, c) in &i.channels {
        let _ = writeln!(
            o,
            "{:<40} {:<26} {:>9} {:>10.1} {:>9} {:>6} {:>6}",
            k, c.schema, c.messages, c.rate_hz, c.missing, c.duplicates, c.undecodable
        );
        for (a, b) in c.gaps.iter().take(20) {
            let n = b.saturating_sub(*a).saturating_add(1);
            let _ = writeln!(o, "    gap: samples {a}..={b} ({n} missing)");
        }
        if c.gaps.len() > 20 {
            let _ = writeln!(o, "    … {} more gaps", c.gaps.len() - 20);
        }
    }
    if !i.foreign_channels.is_empty() {
        let _ = writeln!(
            o,
            "\nforeign channels (not flexlab's: listed, not read; replay, identify and compare \
             skip them)"
        );
        let _ = writeln!(
            o,
            "{:<40} {:<26} {:<22} {:>9}  why",
            "channel", "schema", "encoding", "messages"
        );
        for f in &i.foreign_channels {
            let schema = if f.schema_id == 0 {
                "(none)".to_string()
            } else {
                f.schema.clone()
            };
            let encoding = if f.schema_encoding.is_empty() {
                f.message_encoding.clone()
            } else {
                format!("{}/{}", f.schema_encoding, f.message_encoding)
            };
            let _ = writeln!(
                o,
                "{:<40} {:<26} {:<22} {:>9}  {}",
                f.topic, schema, encoding, f.messages, f.why
            );
        }
    }
    for (name, md) in &i.metadata {
        let _ = writeln!(o, "\nmetadata {name}:");
        for (k, v) in md {
            if name == metadata::RIG && k == "toml" || v.len() > 200 {
                let _ = writeln!(o, "  {k}: ({} bytes; --json prints it)", v.len());
            } else {
                let _ = writeln!(o, "  {k}: {v}");
            }
        }
        if name == metadata::RIG {
            if let Some(t) = md.get("toml") {
                for line in t.lines().take(40) {
                    let _ = writeln!(o, "    {line}");
                }
            }
        }
    }
    o
}
