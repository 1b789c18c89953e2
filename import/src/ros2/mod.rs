//! ROS 2 bags (rosbag2 in MCAP): read front to back with the `mcap` crate's sans-io
//! reader (constant memory), decode the messages of the mapped topics from the `ros2msg`
//! schema text the bag carries ([`msgdef`]) and their CDR payloads ([`cdr`]), and turn
//! them into rows.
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

pub mod cdr;
pub mod msgdef;

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::Read;
use std::path::Path;

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::mapping::{Mapping, SignalSpec, Stamp, TimeBase};
use crate::source::{RawRow, Source};
use crate::ImportError;

/// A record longer than this is refused (the reader would buffer it whole).
const RECORD_LIMIT: usize = 256 << 20;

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
    file: String,
    reader: File,
    lin: LinearReader,
    eof: bool,
    stamp: Stamp,
    clock_topic: String,
    schemas: HashMap<u16, (String, String, Vec<u8>)>,
    plans: HashMap<u16, Plan>,
    /// Mapped topics, for the check at the end that each was found.
    wanted: BTreeMap<String, Vec<usize>>,
    specs: Vec<SignalSpec>,
    /// Latest value (and its stamp) of each signal.
    latest: Vec<Option<(i128, f64)>>,
    /// The clock message waiting for the bag to pass its stamp: (stamp, message number).
    pending: Option<(i128, u64)>,
    first_stamp: Option<i128>,
    period_ns: f64,
    messages: u64,
    buf: Vec<u8>,
    /// Rows ready (stamp, message number).
    ready: std::collections::VecDeque<(i128, u64, Vec<f64>)>,
}

impl Ros2Source {
    /// Open a bag; `rig_period_ns` sets how old a held-over value may be.
    pub fn open(path: &Path, mapping: &Mapping, rig_period_ns: f64) -> Result<Self, ImportError> {
        let file = path.display().to_string();
        let reader = File::open(path).map_err(|source| ImportError::Io {
            file: file.clone(),
            source,
        })?;
        let TimeBase::Stamp { stamp, topic } = &mapping.time else {
            return Err(ImportError::Format {
                file,
                what: "a ROS 2 bag's time base is `time.stamp` (log_time, publish_time, header)"
                    .into(),
            });
        };
        let mut wanted: BTreeMap<String, Vec<usize>> = BTreeMap::new();
        for (i, s) in mapping.signals.iter().enumerate() {
            wanted
                .entry(s.spec.topic.clone().unwrap_or_default())
                .or_default()
                .push(i);
        }
        wanted.entry(topic.clone()).or_default();
        Ok(Self {
            file,
            reader,
            lin: LinearReader::new_with_options(
                LinearReaderOptions::default().with_record_length_limit(RECORD_LIMIT),
            ),
            eof: false,
            stamp: *stamp,
            clock_topic: topic.clone(),
            schemas: HashMap::new(),
            plans: HashMap::new(),
            wanted,
            specs: mapping.signals.iter().map(|s| s.spec.clone()).collect(),
            latest: vec![None; mapping.signals.len()],
            pending: None,
            first_stamp: None,
            period_ns: rig_period_ns,
            messages: 0,
            buf: Vec::new(),
            ready: Default::default(),
        })
    }

    fn format_err(&self, what: String) -> ImportError {
        ImportError::Format {
            file: self.file.clone(),
            what,
        }
    }

    fn channel(&mut self, ch: mcap::records::Channel) -> Result<(), ImportError> {
        let Some(signals) = self.wanted.get(&ch.topic).cloned() else {
            return Ok(());
        };
        let (name, encoding, text) = self.schemas.get(&ch.schema_id).cloned().ok_or_else(|| {
            self.format_err(format!(
                "topic `{}`: its schema {} is not in the bag",
                ch.topic, ch.schema_id
            ))
        })?;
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
        let text = String::from_utf8(text)
            .map_err(|_| self.format_err(format!("schema `{name}` is not UTF-8 text")))?;
        let def = msgdef::parse(&name, &text).map_err(|e| {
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
            Plan {
                topic: ch.topic.clone(),
                def,
                reads,
                header,
                is_clock,
                last_stamp: None,
                backwards: 0,
                held: 0,
                messages: 0,
            },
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
                        if let Some(p) = self.plans.values_mut().find(|p| p.topic == topic) {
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

    fn message(
        &mut self,
        h: &mcap::records::MessageHeader,
        data: &[u8],
    ) -> Result<(), ImportError> {
        self.messages += 1;
        let Some(plan) = self.plans.get_mut(&h.channel_id) else {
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
        let values = cdr::decode(&plan.def, data).map_err(&at)?;
        let stamp: i128 = match (self.stamp, &plan.header) {
            (Stamp::LogTime, _) => i128::from(h.log_time),
            (Stamp::PublishTime, _) => i128::from(h.publish_time),
            (Stamp::Header, Some((sec, ns))) => {
                let s = cdr::extract(&values, sec).unwrap_or(0.0) as i128;
                let n = cdr::extract(&values, ns).unwrap_or(0.0) as i128;
                s * 1_000_000_000 + n
            }
            (Stamp::Header, None) => i128::from(h.log_time),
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

    /// Read on until a row is ready or the bag ends.
    fn pump(&mut self) -> Result<(), ImportError> {
        while self.ready.is_empty() && !self.eof {
            let event = match self.lin.next_event() {
                None => {
                    self.eof = true;
                    break;
                }
                Some(Err(e)) => {
                    return Err(self.format_err(format!("not a readable MCAP file: {e}")))
                }
                Some(Ok(e)) => e,
            };
            match event {
                LinearReadEvent::ReadRequest(n) => {
                    let dst = self.lin.insert(n.min(1 << 22));
                    let got = self.reader.read(dst).map_err(|source| ImportError::Io {
                        file: self.file.clone(),
                        source,
                    })?;
                    self.lin.notify_read(got);
                }
                LinearReadEvent::Record { opcode, data } => {
                    self.buf.clear();
                    self.buf.extend_from_slice(data);
                    let buf = std::mem::take(&mut self.buf);
                    let rec = mcap::parse_record(opcode, &buf);
                    let result = match rec {
                        Err(e) => Err(self.format_err(format!("bad record: {e}"))),
                        Ok(Record::Schema { header, data }) => {
                            self.schemas.insert(
                                header.id,
                                (header.name, header.encoding, data.into_owned()),
                            );
                            Ok(())
                        }
                        Ok(Record::Channel(ch)) => self.channel(ch),
                        Ok(Record::Message { header, data }) => self.message(&header, &data),
                        Ok(_) => Ok(()),
                    };
                    self.buf = buf;
                    result?;
                }
            }
        }
        if self.eof {
            if let Some((topic, _)) = self.wanted.iter().next() {
                return Err(self.format_err(format!(
                    "no topic `{topic}` in the bag (mapping `signals.*.topic` / `time.topic`)"
                )));
            }
            self.release_before(None);
        }
        Ok(())
    }
}

impl Source for Ros2Source {
    fn next_row(&mut self, row: &mut RawRow) -> Result<bool, ImportError> {
        self.pump()?;
        let Some((t, number, values)) = self.ready.pop_front() else {
            return Ok(false);
        };
        let first = *self.first_stamp.get_or_insert(t);
        row.row = number;
        row.t_ns = (t - first) as f64;
        row.values = values;
        Ok(true)
    }

    fn first_index(&self) -> u64 {
        0
    }

    fn row_name(&self, row: u64) -> String {
        format!("message {row} on {}", self.clock_topic)
    }

    fn notes(&self) -> Vec<String> {
        let mut plans: Vec<&Plan> = self.plans.values().collect();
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
