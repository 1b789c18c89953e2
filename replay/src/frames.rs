//! Frame reassembly: an I/O-free state machine that turns interleaved per-channel records
//! (in file or arrival order) into one [`Frame`] per sample index, in index order.
//!
//! Each sample's messages (current, encoder, auxiliary encoders, command, estimate) travel
//! on separate channels and may interleave arbitrarily within a bounded window. A frame is
//! released once a record `window` samples later has been seen (or at [`FrameAssembler::finish`]).
//! A sample without both actuator signals is a **gap** and is reported as an exact index
//! range, never bridged; duplicates, non-finite values and time going backwards are
//! reported with the channel and record number. Memory is bounded by the window.
//!
//! The pending samples are a ring of slots, one per index from the first unreleased one
//! (no search, no allocation per sample). A record more than [`DENSE_LIMIT`] samples
//! beyond everything pending releases all of it and reports the run in between as a gap
//! at once; records later arriving inside that run are late.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

/// One decoded record's content, borrowed from the decoder (the assembler copies what it
/// keeps into buffers it reuses, so reassembly allocates nothing per sample).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Signal<'a> {
    /// Measured motor current (A).
    Current(f64),
    /// Actuator encoder position (m) and drive velocity (m/s).
    Encoder { position: f64, velocity: f64 },
    /// Auxiliary encoder positions (m), ground truth.
    Aux(&'a [f64]),
    /// Logged current command.
    Command { current: f64, saturated: bool },
    /// Logged controller estimate.
    Estimate(EstimateRef<'a>),
}

/// A logged controller estimate as decoded (see [`LoggedEstimate`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimateRef<'a> {
    pub disturbance: f64,
    pub reaction_force: f64,
    pub state: &'a [f64],
    pub command: f64,
    pub mode: &'a str,
    pub target: Option<f64>,
}

/// What online control logged at one sample.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LoggedEstimate {
    /// Disturbance estimate (N).
    pub disturbance: f64,
    /// Reaction-force estimate (N).
    pub reaction_force: f64,
    /// State estimate `[x0..xn, v0..vn]`.
    pub state: Vec<f64>,
    /// Command (A).
    pub command: f64,
    /// Mode string.
    pub mode: String,
    /// Set-point the law used at this sample, if logged.
    pub target: Option<f64>,
}

/// Where a record came from, for messages.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecordRef {
    /// Channel (topic key).
    pub channel: String,
    /// Record number within the file (0-based message number).
    pub record: u64,
}

impl std::fmt::Display for RecordRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "channel {}, record {}", self.channel, self.record)
    }
}

/// One sample, all its channels.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Frame {
    /// Sample index.
    pub index: u64,
    /// Sample time (ns).
    pub time_ns: u64,
    /// Measured current (A).
    pub current: f64,
    /// Encoder position (m).
    pub position: f64,
    /// Drive velocity (m/s).
    pub velocity: f64,
    /// Auxiliary encoders, if logged.
    pub aux: Option<Vec<f64>>,
    /// Logged command, if any.
    pub command: Option<(f64, bool)>,
    /// Logged estimate, if any (boxed: frames move through the release queue).
    pub estimate: Option<Box<LoggedEstimate>>,
}

/// Something wrong with the input, reported and survived.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Issue {
    /// Samples `first..=last` are missing an actuator signal (or entirely).
    Gap { first: u64, last: u64 },
    /// A second record for a sample and signal already seen (the first one is kept).
    Duplicate { index: u64, at: RecordRef },
    /// A record for a sample already released (arrived too late for the window).
    Late { index: u64, at: RecordRef },
    /// A NaN or infinite value (the record is dropped).
    NonFinite { index: u64, at: RecordRef },
    /// Sample time not increasing with the index.
    TimeBackwards {
        index: u64,
        time_ns: u64,
        previous_ns: u64,
    },
}

impl std::fmt::Display for Issue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Gap { first, last } if first == last => write!(f, "gap: sample {first} missing"),
            Self::Gap { first, last } => {
                write!(
                    f,
                    "gap: samples {first}..={last} missing ({} samples)",
                    last - first + 1
                )
            }
            Self::Duplicate { index, at } => write!(f, "duplicate sample {index} ({at})"),
            Self::Late { index, at } => write!(f, "sample {index} arrived after its window ({at})"),
            Self::NonFinite { index, at } => write!(f, "non-finite value at sample {index} ({at})"),
            Self::TimeBackwards {
                index,
                time_ns,
                previous_ns,
            } => write!(
                f,
                "time goes backwards at sample {index}: {time_ns} ns after {previous_ns} ns"
            ),
        }
    }
}

/// What the assembler releases, in index order.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A complete sample.
    Frame(Frame),
    /// An input problem (gaps come in index order with the frames).
    Issue(Issue),
}

#[derive(Debug, Default)]
struct Partial {
    /// Some record for this index arrived.
    seen: bool,
    time_ns: u64,
    current: Option<f64>,
    encoder: Option<(f64, f64)>,
    aux: Option<Vec<f64>>,
    command: Option<(f64, bool)>,
    estimate: Option<Box<LoggedEstimate>>,
}

/// The reassembly state machine.
#[derive(Debug)]
pub struct FrameAssembler {
    window: u64,
    /// Samples `base, base + 1, …` not yet released (`base` = `next` while not empty).
    slots: VecDeque<Partial>,
    base: u64,
    /// Next index to release (None before the first record).
    next: Option<u64>,
    highest: Option<u64>,
    last_time: Option<u64>,
    out: std::collections::VecDeque<Event>,
    /// Buffers of frames handed back with [`FrameAssembler::recycle`].
    spare_aux: Vec<Vec<f64>>,
    // The boxes themselves are what is recycled (a frame carries one): no allocation.
    #[allow(clippy::vec_box)]
    spare_estimates: Vec<Box<LoggedEstimate>>,
}

/// Spare buffers kept at most (a window's worth is all reassembly ever holds).
const MAX_SPARE: usize = 256;

/// Largest jump ahead (samples) bridged by empty slots; beyond it the pending samples are
/// released and the run in between reported as a gap straight away.
pub const DENSE_LIMIT: u64 = 4096;

impl FrameAssembler {
    /// An assembler releasing a sample once a record `window` samples later was seen.
    pub fn new(window: u64) -> Self {
        Self {
            window: window.max(1),
            slots: VecDeque::new(),
            base: 0,
            next: None,
            highest: None,
            last_time: None,
            out: std::collections::VecDeque::new(),
            spare_aux: Vec::new(),
            spare_estimates: Vec::new(),
        }
    }

    /// Hand a released frame back so its buffers serve the next samples (optional: a
    /// frame not handed back is simply dropped).
    pub fn recycle(&mut self, frame: Frame) {
        if let Some(mut aux) = frame.aux {
            if self.spare_aux.len() < MAX_SPARE {
                aux.clear();
                self.spare_aux.push(aux);
            }
        }
        if let Some(e) = frame.estimate {
            if self.spare_estimates.len() < MAX_SPARE {
                self.spare_estimates.push(e);
            }
        }
    }

    fn aux_buffer(&mut self, values: &[f64]) -> Vec<f64> {
        let mut v = self.spare_aux.pop().unwrap_or_default();
        v.clear();
        v.extend_from_slice(values);
        v
    }

    fn estimate_buffer(&mut self, e: &EstimateRef<'_>) -> Box<LoggedEstimate> {
        let mut out = self.spare_estimates.pop().unwrap_or_default();
        out.disturbance = e.disturbance;
        out.reaction_force = e.reaction_force;
        out.state.clear();
        out.state.extend_from_slice(e.state);
        out.command = e.command;
        out.mode.clear();
        out.mode.push_str(e.mode);
        out.target = e.target;
        out
    }

    /// Feed one record.
    pub fn push(&mut self, index: u64, time_ns: u64, signal: Signal<'_>, at: RecordRef) {
        self.push_with(index, time_ns, signal, || at)
    }

    /// [`FrameAssembler::push`] with the record's reference built only if an issue needs
    /// it (the replay's hot path: no allocation per record).
    pub fn push_with(
        &mut self,
        index: u64,
        time_ns: u64,
        signal: Signal<'_>,
        at: impl FnOnce() -> RecordRef,
    ) {
        let finite = match &signal {
            Signal::Current(c) => c.is_finite(),
            Signal::Encoder { position, velocity } => position.is_finite() && velocity.is_finite(),
            Signal::Aux(v) => v.iter().all(|x| x.is_finite()),
            Signal::Command { current, .. } => current.is_finite(),
            Signal::Estimate(e) => {
                e.state.iter().all(|x| x.is_finite())
                    && e.disturbance.is_finite()
                    && e.reaction_force.is_finite()
                    && e.command.is_finite()
            }
        };
        if !finite {
            self.out
                .push_back(Event::Issue(Issue::NonFinite { index, at: at() }));
            return;
        }
        let next = match self.next {
            Some(next) if index < next => {
                self.out
                    .push_back(Event::Issue(Issue::Late { index, at: at() }));
                return;
            }
            Some(next) => next,
            None => {
                self.next = Some(index);
                index
            }
        };
        if self.slots.is_empty() {
            self.base = next;
        }
        let mut offset = index - self.base;
        let len = self.slots.len() as u64;
        if offset >= len && offset - len > DENSE_LIMIT {
            // Far ahead: everything pending is below the horizon this record sets.
            let end = self.base + len;
            self.release_below(end);
            self.out.push_back(Event::Issue(Issue::Gap {
                first: end,
                last: index - 1,
            }));
            self.next = Some(index);
            self.base = index;
            offset = 0;
        }
        while self.slots.len() as u64 <= offset {
            self.slots.push_back(Partial::default());
        }
        let Some(slot) = self.slots.get(offset as usize) else {
            return;
        };
        // Copy what the record carries into a reused buffer only if the slot is free.
        let taken = match signal {
            Signal::Current(_) => slot.current.is_some(),
            Signal::Encoder { .. } => slot.encoder.is_some(),
            Signal::Aux(_) => slot.aux.is_some(),
            Signal::Command { .. } => slot.command.is_some(),
            Signal::Estimate(_) => slot.estimate.is_some(),
        };
        let aux = match (&signal, taken) {
            (Signal::Aux(v), false) => Some(self.aux_buffer(v)),
            _ => None,
        };
        let estimate = match (&signal, taken) {
            (Signal::Estimate(e), false) => Some(self.estimate_buffer(e)),
            _ => None,
        };
        let Some(p) = self.slots.get_mut(offset as usize) else {
            return;
        };
        p.seen = true;
        p.time_ns = time_ns;
        if !taken {
            match signal {
                Signal::Current(c) => p.current = Some(c),
                Signal::Encoder { position, velocity } => p.encoder = Some((position, velocity)),
                Signal::Aux(_) => p.aux = aux,
                Signal::Command { current, saturated } => p.command = Some((current, saturated)),
                Signal::Estimate(_) => p.estimate = estimate,
            }
        }
        let dup = taken;
        if dup {
            self.out
                .push_back(Event::Issue(Issue::Duplicate { index, at: at() }));
        }
        self.highest = Some(self.highest.map_or(index, |h| h.max(index)));
        let horizon = self.highest.unwrap_or(0).saturating_sub(self.window);
        self.release_below(horizon);
    }

    /// No more input: release everything pending.
    pub fn finish(&mut self) {
        if let Some(h) = self.highest {
            self.release_below(h.saturating_add(1));
        }
    }

    /// The next released event, if any.
    pub fn pop(&mut self) -> Option<Event> {
        self.out.pop_front()
    }

    fn release_below(&mut self, end: u64) {
        let Some(mut next) = self.next else { return };
        // `slots[0]` is sample `next`.
        while next < end {
            // Skip straight over a run of samples without any record (a gap, reported
            // once the sample that ends it is released).
            let Some(pos) = self.slots.iter().position(|p| p.seen) else {
                break;
            };
            let k = next + pos as u64;
            if k >= end {
                break;
            }
            if pos > 0 {
                self.out.push_back(Event::Issue(Issue::Gap {
                    first: next,
                    last: k - 1,
                }));
                self.slots.drain(..pos);
            }
            let Some(p) = self.slots.pop_front() else {
                break;
            };
            self.emit(k, p);
            next = k + 1;
        }
        self.next = Some(next);
        self.base = next;
    }

    fn emit(&mut self, index: u64, p: Partial) {
        let (Some(current), Some((position, velocity))) = (p.current, p.encoder) else {
            self.out.push_back(Event::Issue(Issue::Gap {
                first: index,
                last: index,
            }));
            return;
        };
        if let Some(prev) = self.last_time {
            if p.time_ns <= prev {
                self.out.push_back(Event::Issue(Issue::TimeBackwards {
                    index,
                    time_ns: p.time_ns,
                    previous_ns: prev,
                }));
            }
        }
        self.last_time = Some(p.time_ns);
        self.out.push_back(Event::Frame(Frame {
            index,
            time_ns: p.time_ns,
            current,
            position,
            velocity,
            aux: p.aux,
            command: p.command,
            estimate: p.estimate,
        }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(ch: &str, r: u64) -> RecordRef {
        RecordRef {
            channel: ch.into(),
            record: r,
        }
    }

    fn drain(a: &mut FrameAssembler) -> Vec<Event> {
        std::iter::from_fn(|| a.pop()).collect()
    }

    /// The gap ranges among released events.
    fn gaps_of(ev: &[Event]) -> Vec<(u64, u64)> {
        ev.iter()
            .filter_map(|e| match e {
                Event::Issue(Issue::Gap { first, last }) => Some((*first, *last)),
                _ => None,
            })
            .collect()
    }

    /// Both actuator signals of sample `k` (current 1 A, encoder at rest at 0).
    fn push_both(a: &mut FrameAssembler, k: u64) {
        a.push(k, k, Signal::Current(1.0), at("cur", k));
        a.push(
            k,
            k,
            Signal::Encoder {
                position: 0.0,
                velocity: 0.0,
            },
            at("enc", k),
        );
    }

    #[test]
    fn interleaved_channels_become_ordered_frames() {
        let mut a = FrameAssembler::new(4);
        let mut r = 0;
        // Encoder runs 3 samples ahead of the current channel.
        for k in 0..20u64 {
            a.push(
                k,
                k * 1000,
                Signal::Encoder {
                    position: k as f64,
                    velocity: 0.5,
                },
                at("enc", r),
            );
            r += 1;
            if k >= 3 {
                let j = k - 3;
                a.push(j, j * 1000, Signal::Current(j as f64 * 0.1), at("cur", r));
                r += 1;
            }
        }
        for j in 17..20u64 {
            a.push(j, j * 1000, Signal::Current(j as f64 * 0.1), at("cur", r));
            r += 1;
        }
        a.finish();
        let ev = drain(&mut a);
        let frames: Vec<_> = ev
            .iter()
            .map(|e| match e {
                Event::Frame(f) => f,
                Event::Issue(i) => panic!("unexpected {i}"),
            })
            .collect();
        assert_eq!(frames.len(), 20);
        for (k, f) in frames.iter().enumerate() {
            assert_eq!(f.index, k as u64);
            assert_eq!(f.position, k as f64);
            assert_eq!(f.current, k as f64 * 0.1);
        }
    }

    #[test]
    fn gaps_are_exact_ranges_and_never_bridged() {
        let mut a = FrameAssembler::new(2);
        for k in (0..10u64).chain(15..20).chain(std::iter::once(22)) {
            push_both(&mut a, k);
        }
        // Sample 21 only has a current.
        a.push(21, 21, Signal::Current(1.0), at("cur", 99));
        a.finish();
        let ev = drain(&mut a);
        let gaps = gaps_of(&ev);
        assert_eq!(gaps, vec![(10, 14), (20, 20), (21, 21)]);
        let frames = ev.iter().filter(|e| matches!(e, Event::Frame(_))).count();
        assert_eq!(frames, 16);
    }

    #[test]
    fn duplicates_late_records_nan_and_time_backwards_are_reported() {
        let mut a = FrameAssembler::new(1);
        a.push(0, 10, Signal::Current(1.0), at("cur", 0));
        a.push(
            0,
            10,
            Signal::Encoder {
                position: 0.0,
                velocity: 0.0,
            },
            at("enc", 1),
        );
        a.push(0, 10, Signal::Current(2.0), at("cur", 2));
        a.push(1, 5, Signal::Current(1.0), at("cur", 3));
        a.push(
            1,
            5,
            Signal::Encoder {
                position: f64::NAN,
                velocity: 0.0,
            },
            at("enc", 4),
        );
        a.push(
            1,
            5,
            Signal::Encoder {
                position: 1.0,
                velocity: 0.0,
            },
            at("enc", 5),
        );
        a.push(5, 50, Signal::Current(1.0), at("cur", 6));
        a.push(0, 10, Signal::Current(3.0), at("cur", 7));
        a.finish();
        let ev = drain(&mut a);
        let text: Vec<String> = ev
            .iter()
            .filter_map(|e| match e {
                Event::Issue(i) => Some(i.to_string()),
                _ => None,
            })
            .collect();
        assert!(
            text.iter()
                .any(|t| t.contains("duplicate sample 0 (channel cur, record 2)")),
            "{text:?}"
        );
        assert!(text
            .iter()
            .any(|t| t.contains("non-finite value at sample 1 (channel enc, record 4)")));
        assert!(text
            .iter()
            .any(|t| t.contains("time goes backwards at sample 1")));
        assert!(text
            .iter()
            .any(|t| t.contains("sample 0 arrived after its window")));
        // The first value of a duplicate is kept.
        let f0 = ev.iter().find_map(|e| match e {
            Event::Frame(f) if f.index == 0 => Some(f.current),
            _ => None,
        });
        assert_eq!(f0, Some(1.0));
    }

    #[test]
    fn jumps_far_ahead_are_exact_gaps_without_filling_the_ring() {
        let mut a = FrameAssembler::new(64);
        for k in 0..10 {
            push_both(&mut a, k);
        }
        // A jump of a billion samples, then a record inside the skipped run.
        push_both(&mut a, 1_000_000_010);
        assert!(a.slots.len() <= 1, "the ring must not span the jump");
        a.push(500, 500, Signal::Current(1.0), at("cur", 500));
        // A jump inside the dense limit, filled in out of order within the window.
        push_both(&mut a, 1_000_000_100);
        push_both(&mut a, 1_000_000_050);
        a.finish();
        let ev = drain(&mut a);
        let gaps = gaps_of(&ev);
        assert_eq!(
            gaps,
            vec![
                (10, 1_000_000_009),
                (1_000_000_011, 1_000_000_049),
                (1_000_000_051, 1_000_000_099)
            ]
        );
        let frames: Vec<u64> = ev
            .iter()
            .filter_map(|e| match e {
                Event::Frame(f) => Some(f.index),
                _ => None,
            })
            .collect();
        let mut want: Vec<u64> = (0..10).collect();
        want.extend([1_000_000_010, 1_000_000_050, 1_000_000_100]);
        assert_eq!(frames, want);
        assert!(ev
            .iter()
            .any(|e| matches!(e, Event::Issue(Issue::Late { index: 500, .. }))));
    }

    #[test]
    fn memory_stays_bounded_by_the_window() {
        let mut a = FrameAssembler::new(16);
        for k in 0..100_000u64 {
            a.push(k, k, Signal::Current(0.0), at("cur", k));
            a.push(
                k,
                k,
                Signal::Encoder {
                    position: 0.0,
                    velocity: 0.0,
                },
                at("enc", k),
            );
            while a.pop().is_some() {}
            assert!(a.slots.len() <= 17);
        }
    }
}
