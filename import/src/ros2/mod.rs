//! ROS 2 bags (rosbag2 in MCAP): read front to back through the recorder's
//! [`SessionReader`] (constant memory), decode the messages of the mapped topics from the
//! `ros2msg` schema text the bag carries ([`msgdef`]) and their CDR payloads ([`cdr`]), and
//! turn them into rows.
//!
//! The bag is read through the same guarded path as `flexlab inspect`, `replay` and
//! `recover` (`docs/import.md`, "What holds on hostile input"): the reader takes whole
//! chunk records from mcap's linear reader, checks their CRC and splits the records inside
//! itself, checking every length against the chunk before any record is parsed. mcap's own
//! descent into uncompressed chunks trusts a record's length (`UPSTREAM-mcap-linear-reader.md`
//! in this crate), so the importer never lets it read inside a chunk.
//!
//! Each ROS 2 topic is its own stream. A row is made per message of the clock topic
//! (`time.topic`, by default the current's), at its stamp (`time.stamp`); every signal
//! takes the latest value its topic published at or before that stamp. A row is released
//! once the bag has moved past its stamp (so messages of other topics with the same stamp,
//! written just after, still count). A signal whose latest value is older than half a
//! rig period is *held over*: counted per topic and reported. A signal whose topic has
//! published nothing yet leaves the row without a value (a missing value for the timing
//! policy). The bag is expected in time order (rosbag2 writes in receive order, so
//! `log_time` always is); a message stamped before the previous one on its topic is
//! counted. With `stamp = "header"`, a topic whose type has no header (`std_msgs/Float64`)
//! is stamped with its log time.
//!
//! A bag that is damaged anywhere (a chunk that fails its CRC or overruns, a record cut
//! short, a message on a channel never defined, no footer) is refused whole: an import is
//! all or nothing.

pub mod cdr;
pub mod msgdef;

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use flexlab_recorder::{AnyMessage, ForeignChannel, ForeignView, SessionReader};

use crate::mapping::{Mapping, SignalSpec, Stamp, TimeBase};
use crate::source::{RawRow, Source};
use crate::ImportError;

struct Plan {
    topic: String,
    def: msgdef::MsgDef,
    /// (signal, path) pairs read from this topic's messages.
    reads: Vec<(usize, cdr::Path)>,
    header: Option<(cdr::Path, cdr::Path)>,
    is_clock: bool,
    last_stamp: Option<i128>,
    backwards: u64,
    held: u64,
    messages: u64,
}

/// A bag being read.
pub struct Ros2Source {
    reader: SessionReader<BufReader<File>>,
    dec: Decoder,
}

/// Everything but the reader (so a message lent by the reader can be decoded in place).
struct Decoder {
    file: String,
    eof: bool,
    stamp: Stamp,
    clock_topic: String,
    /// The plan of each channel id met: `None` for a channel no signal reads.
    plans: HashMap<u16, Option<Plan>>,
    /// Mapped topics, for the check at the end that each was found.
    wanted: BTreeMap<String, Vec<usize>>,
    specs: Vec<SignalSpec>,
    /// Latest value (and its stamp) of each signal.
    latest: Vec<Option<(i128, f64)>>,
    /// The clock message waiting for the bag to pass its stamp: (stamp, message number).
    pending: Option<(i128, u64)>,
    first_stamp: Option<i128>,
    period_ns: f64,
    /// Rows ready (stamp, message number).
    ready: std::collections::VecDeque<(i128, u64, Vec<f64>)>,
}

impl Ros2Source {
    /// Open a bag; `rig_period_ns` sets how old a held-over value may be.
    pub fn open(path: &Path, mapping: &Mapping, rig_period_ns: f64) -> Result<Self, ImportError> {
        let file = path.display().to_string();
        let TimeBase::Stamp { stamp, topic } = &mapping.time else {
            return Err(ImportError::Format {
                file,
                what: "a ROS 2 bag's time base is `time.stamp` (log_time, publish_time, header)"
                    .into(),
            });
        };
        let reader = SessionReader::open(path)?.keep_foreign(true);
        let mut wanted: BTreeMap<String, Vec<usize>> = BTreeMap::new();
        for (i, s) in mapping.signals.iter().enumerate() {
            wanted
                .entry(s.spec.topic.clone().unwrap_or_default())
                .or_default()
                .push(i);
        }
        wanted.entry(topic.clone()).or_default();
        Ok(Self {
            reader,
            dec: Decoder {
                file,
                eof: false,
                stamp: *stamp,
                clock_topic: topic.clone(),
                plans: HashMap::new(),
                wanted,
                specs: mapping.signals.iter().map(|s| s.spec.clone()).collect(),
                latest: vec![None; mapping.signals.len()],
                pending: None,
                first_stamp: None,
                period_ns: rig_period_ns,
                ready: Default::default(),
            },
        })
    }

    /// Read on until a row is ready or the bag ends.
    fn pump(&mut self) -> Result<(), ImportError> {
        while self.dec.ready.is_empty() && !self.dec.eof {
            match self.reader.next_any() {
                None => self.dec.eof = true,
                Some(Err(e)) => return Err(e.into()),
                // A flexlab channel in a bag: no ROS 2 signal reads it.
                Some(Ok(AnyMessage::Flexlab(_))) => {}
                Some(Ok(AnyMessage::Foreign(m))) => self.dec.message(&m)?,
            }
            // The reader skips a message it cannot place (a channel id never defined) and
            // reads on; an import takes the bag whole or not at all.
            if let Some(e) = self.reader.bad_messages().first() {
                return Err(self.dec.format_err(format!(
                    "{} damaged message(s), the first: {}",
                    self.reader.bad_message_count(),
                    strip_file(&e.to_string(), &self.dec.file)
                )));
            }
        }
        if self.dec.eof {
            if !self.reader.finished() {
                return Err(self.dec.format_err(format!(
                    "the bag ends at byte {} without its footer: cut short (a recording that \
                     was killed; `flexlab recover` copies what it holds)",
                    self.reader.good_until()
                )));
            }
            // Mapped channels without any message are checked too.
            for ch in self.reader.foreign_channels() {
                if !self.dec.plans.contains_key(&ch.id) {
                    self.dec.plan(ch)?;
                }
            }
            if let Some((topic, _)) = self.dec.wanted.iter().next() {
                let flexlab = self.reader.channels().iter().any(|c| &c.key == topic);
                return Err(self.dec.format_err(if flexlab {
                    format!(
                        "topic `{topic}` is a flexlab channel, not a ROS 2 topic (a flexlab \
                         session needs no import)"
                    )
                } else {
                    format!(
                        "no topic `{topic}` in the bag (mapping `signals.*.topic` / `time.topic`)"
                    )
                }));
            }
            self.dec.release_before(None);
        }
        Ok(())
    }
}

/// `text` without its leading `file: ` (the error around it names the file already).
fn strip_file<'a>(text: &'a str, file: &str) -> &'a str {
    text.strip_prefix(file)
        .and_then(|t| t.strip_prefix(": "))
        .unwrap_or(text)
}

impl Decoder {
    fn format_err(&self, what: String) -> ImportError {
        ImportError::Format {
            file: self.file.clone(),
            what,
        }
    }

    /// The plan of a channel met for the first time.
    fn plan(&mut self, ch: &ForeignChannel) -> Result<(), ImportError> {
        let Some(signals) = self.wanted.get(&ch.topic).cloned() else {
            self.plans.insert(ch.id, None);
            return Ok(());
        };
        if ch.schema_id == 0 {
            return Err(self.format_err(format!(
                "topic `{}` has no schema (schema id 0): its messages cannot be decoded",
                ch.topic
            )));
        }
        if ch.schema_encoding.is_empty() && ch.schema.is_empty() {
            return Err(self.format_err(format!(
                "topic `{}`: its schema {} is not in the bag",
                ch.topic, ch.schema_id
            )));
        }
        let (name, encoding) = (&ch.schema, &ch.schema_encoding);
        if encoding != "ros2msg" {
            return Err(self.format_err(format!(
                "topic `{}` ({name}): schema encoding `{encoding}`; only `ros2msg` is read \
                 (`ros2idl` is not)",
                ch.topic
            )));
        }
        if ch.message_encoding != "cdr" {
            return Err(self.format_err(format!(
                "topic `{}`: message encoding `{}`, expected `cdr`",
                ch.topic, ch.message_encoding
            )));
        }
        let text = std::str::from_utf8(&ch.schema_data)
            .map_err(|_| self.format_err(format!("schema `{name}` is not UTF-8 text")))?;
        let def = msgdef::parse(name, text).map_err(|e| {
            self.format_err(format!("schema `{name}` of topic `{}`: {e}", ch.topic))
        })?;
        let mut reads = Vec::new();
        for i in signals {
            let s = &self.specs[i];
            let path = cdr::compile(&def, s.field.as_deref().unwrap_or(""), s.joint.as_deref())
                .map_err(|e| {
                    self.format_err(format!(
                        "topic `{}` ({name}): field `{}`: {e}",
                        ch.topic,
                        s.field.as_deref().unwrap_or("")
                    ))
                })?;
            reads.push((i, path));
        }
        let is_clock = ch.topic == self.clock_topic;
        // Types without a header (std_msgs/Float64, …) are stamped with their log time.
        let header = if self.stamp == Stamp::Header {
            match (
                cdr::compile(&def, "header.stamp.sec", None),
                cdr::compile(&def, "header.stamp.nanosec", None),
            ) {
                (Ok(a), Ok(b)) => Some((a, b)),
                _ => None,
            }
        } else {
            None
        };
        self.plans.insert(
            ch.id,
            Some(Plan {
                topic: ch.topic.clone(),
                def,
                reads,
                header,
                is_clock,
                last_stamp: None,
                backwards: 0,
                held: 0,
                messages: 0,
            }),
        );
        self.wanted.remove(&ch.topic);
        Ok(())
    }

    /// Release the pending clock row if the bag has moved past it.
    fn release_before(&mut self, stamp: Option<i128>) {
        let Some((t, number)) = self.pending else {
            return;
        };
        if stamp.is_some_and(|s| s <= t) {
            return;
        }
        self.pending = None;
        let half = (self.period_ns / 2.0) as i128;
        let mut values = Vec::with_capacity(self.latest.len());
        for (i, l) in self.latest.iter().enumerate() {
            match l {
                Some((s, v)) => {
                    if t - s > half {
                        let topic = self.specs[i].topic.as_deref().unwrap_or("");
                        if let Some(p) =
                            self.plans.values_mut().flatten().find(|p| p.topic == topic)
                        {
                            p.held += 1;
                        }
                    }
                    values.push(*v);
                }
                None => values.push(f64::NAN),
            }
        }
        self.ready.push_back((t, number, values));
    }

    fn message(&mut self, m: &ForeignView<'_>) -> Result<(), ImportError> {
        if !self.plans.contains_key(&m.channel.id) {
            self.plan(m.channel)?;
        }
        let Some(Some(plan)) = self.plans.get_mut(&m.channel.id) else {
            return Ok(());
        };
        plan.messages += 1;
        let number = plan.messages;
        let at = |what: String| ImportError::Row {
            file: self.file.clone(),
            at: format!("message {number} on {}", plan.topic),
            column: plan.topic.clone(),
            what,
        };
        let values = cdr::decode(&plan.def, m.payload).map_err(&at)?;
        let stamp: i128 = match (self.stamp, &plan.header) {
            (Stamp::LogTime, _) => i128::from(m.log_time_ns),
            (Stamp::PublishTime, _) => i128::from(m.publish_time_ns),
            (Stamp::Header, Some((sec, ns))) => {
                let s = cdr::extract(&values, sec).unwrap_or(0.0) as i128;
                let n = cdr::extract(&values, ns).unwrap_or(0.0) as i128;
                s * 1_000_000_000 + n
            }
            (Stamp::Header, None) => i128::from(m.log_time_ns),
        };
        if plan.last_stamp.is_some_and(|l| stamp < l) {
            plan.backwards += 1;
        }
        plan.last_stamp = Some(stamp);
        let is_clock = plan.is_clock;
        let reads: Vec<(usize, Option<f64>)> = plan
            .reads
            .iter()
            .map(|(i, p)| (*i, cdr::extract(&values, p)))
            .collect();
        self.release_before(Some(stamp));
        for (i, v) in reads {
            let v = v.map_or(f64::NAN, |x| self.specs[i].convert(x));
            self.latest[i] = Some((stamp, v));
        }
        if is_clock {
            // A second clock message at the same stamp: the first is released as is (the
            // timing check counts the repeat).
            if self.pending.is_some() {
                self.release_before(None);
            }
            self.pending = Some((stamp, number));
        }
        Ok(())
    }
}

impl Source for Ros2Source {
    fn next_row(&mut self, row: &mut RawRow) -> Result<bool, ImportError> {
        self.pump()?;
        let Some((t, number, values)) = self.dec.ready.pop_front() else {
            return Ok(false);
        };
        let first = *self.dec.first_stamp.get_or_insert(t);
        row.row = number;
        row.t_ns = (t - first) as f64;
        row.values = values;
        Ok(true)
    }

    fn first_index(&self) -> u64 {
        0
    }

    fn row_name(&self, row: u64) -> String {
        format!("message {row} on {}", self.dec.clock_topic)
    }

    fn notes(&self) -> Vec<String> {
        let mut plans: Vec<&Plan> = self.dec.plans.values().flatten().collect();
        plans.sort_by(|a, b| a.topic.cmp(&b.topic));
        plans
            .iter()
            .map(|p| {
                format!(
                    "{}: {} messages ({}), {} rows held its previous value, {} stamped before \
                     the previous message",
                    p.topic, p.messages, p.def.name, p.held, p.backwards
                )
            })
            .collect()
    }
}
