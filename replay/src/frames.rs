//! Frame reassembly: an I/O-free state machine that turns interleaved per-channel records
//! (in file or arrival order) into one [`Frame`] per sample index, in index order.
//!
//! Each sample's messages (current, encoder, auxiliary encoders, command, estimate) travel
//! on separate channels and may interleave arbitrarily within a bounded window. A frame is
//! released once a record `window` samples later has been seen (or at [`FrameAssembler::finish`]).
//! A sample without both actuator signals is a **gap** and is reported as an exact index
//! range, and no frame is made up for it (what the engine does across it:
//! [`crate::gaps`]); duplicates, conflicts, non-finite values and time going backwards
//! are reported with the channel and record number. Memory is bounded by the window.
//!
//! The samples live in a ring of slots, one per index from the first unreleased one (no
//! search, no allocation per sample): a record is copied into its sample's slot, and a
//! released frame is lent from its slot by [`FrameAssembler::next_event`] until the next
//! call — frames are never moved or copied on the hot path ([`FrameAssembler::pop`] gives
//! owned copies for callers that keep them). An adopted jump more than [`DENSE_LIMIT`]
//! samples beyond everything pending releases all of it and reports the run in between as
//! a gap at once.
//!
//! Nothing received is adopted blindly. Every record passes its channel's
//! [`SampleGate`] (the project's one gate for sample indexes, `flexlab_pipeline::gate`)
//! before it reaches a slot, judged at the record's log time. **One gate per channel**, not
//! one per rig: each channel is one publisher's stream, in order in the file, and a forged
//! record sits on one channel — its own stream's next sample is what refutes it, and
//! repeats and conflicts are per channel and index. The rig's other channels enter as the
//! gate's anchor (where a channel without a stream yet may begin) and as the support that
//! decides a conflict. A record that continues its channel (at most `window`, at least 16,
//! samples ahead of the channel's last: [`gate_limits`]) is placed; anything else is held
//! as a candidate, decided as a unit: refuted by the channel's next sample it is
//! quarantined ([`Issue::Quarantined`], counted `quarantined`), so one far-ahead sample or
//! a forged burst costs no genuine frame; a candidate of 16 samples in sequence that
//! keeps coming for 50 ms of the channel's silence is adopted (the rig really jumped: followed,
//! losing nothing; while a channel holds one, the samples from its first index on are not
//! released, up to [`HOLD_BACK_LIMIT`]). Two different records for one channel and index
//! are a conflict, decided when the sample is released: the copy whose sample time the
//! sample's other signals agree on is used, else the sample is left out as a gap — an
//! [`Issue::Conflict`] names both records and says which (docs/replay.md, "Forged and
//! conflicting records").
//! A rig restart ([`FrameAssembler::restart`], on the rig's `start` event) releases
//! everything pending and starts the index sequence afresh, so a restarted rig's samples
//! (numbered on, or from 0 again) are neither spliced onto the previous run nor late.
//! Every record pushed is accounted exactly once ([`AssemblyCounts`]); index arithmetic is
//! checked, so no index sequence can overflow it; what a gate holds is bounded (4096
//! records a channel).

use std::collections::VecDeque;

use flexlab_pipeline::gate::{GateLimits, Judgement, Refusal, SampleGate, Settled};
use serde::{Deserialize, Serialize};

/// One decoded record's content, borrowed from the decoder (the assembler copies what it
/// keeps into buffers it reuses, so reassembly allocates nothing per sample).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Signal<'a> {
    /// Measured motor current (A).
    Current(f64),
    /// Actuator encoder position (m) and drive velocity (m/s).
    Encoder { position: f64, velocity: f64 },
    /// Actuator encoder position (m) of a record without the drive velocity: the frame's
    /// `velocity` is NaN, for the replay to derive (`VelocityEstimate`, docs/method.md §2).
    Position(f64),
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
    /// Drive velocity (m/s); NaN when the encoder record carried none
    /// ([`Signal::Position`]): never a recorded value, which must be finite.
    pub velocity: f64,
    /// Auxiliary encoders, if logged.
    pub aux: Option<Vec<f64>>,
    /// Logged command, if any.
    pub command: Option<(f64, bool)>,
    /// Logged estimate, if any (boxed, so a frame stays small; its slot reuses the box from
    /// sample to sample).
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
    /// Records of one channel that did not continue its stream (a candidate the channel's
    /// [`SampleGate`] held and the stream's next sample refuted: forged or corrupted
    /// indexes): samples `first..=last`, `count` records from `at` to record `last_record`,
    /// quarantined as a unit (never framed, never a cost to the genuine samples).
    Quarantined {
        first: u64,
        last: u64,
        count: u64,
        at: RecordRef,
        last_record: u64,
    },
    /// Two different records for one channel and sample index (`first` the one placed,
    /// `second` the copy that conflicts with it): which one was used, if any. With
    /// [`Kept::Replayed`] the first one's record number is no longer known (`u64::MAX`).
    Conflict {
        index: u64,
        first: RecordRef,
        second: RecordRef,
        kept: Kept,
    },
    /// The rig restarted (its `start` event): what came before was released, and the next
    /// frame begins a new run and a new segment.
    Restart { at: RecordRef },
    /// Sample `index`, a gap, still has its logged command: the current of the interval
    /// after it (A), for the prediction across the gap (docs/method.md §7.2). It follows
    /// the sample's `Gap`; it is an input, not a problem (replay reports no line for it).
    CommandInGap { index: u64, current: f64 },
}

impl std::fmt::Display for Issue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Gap { first, last } if first == last => write!(f, "gap: sample {first} missing"),
            Self::Gap { first, last } => {
                write!(
                    f,
                    "gap: samples {first}..={last} missing ({} samples)",
                    last.saturating_sub(*first).saturating_add(1)
                )
            }
            Self::CommandInGap { index, current } => {
                write!(
                    f,
                    "sample {index} missing, its logged command ({current} A) kept"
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
            Self::Quarantined {
                first,
                last,
                count,
                at,
                last_record,
            } => {
                let samples = if first == last {
                    format!("sample {first}")
                } else {
                    format!("samples {first}..={last}")
                };
                write!(
                    f,
                    "quarantined {count} record(s) at {samples} that did not continue the \
                     channel's stream ({at}{}): not replayed",
                    if *count > 1 {
                        format!(" to {last_record}")
                    } else {
                        String::new()
                    }
                )
            }
            Self::Conflict {
                index,
                first,
                second,
                kept,
            } => {
                write!(
                    f,
                    "conflicting records for sample {index} on channel {}: ",
                    first.channel
                )?;
                if *kept == Kept::Replayed {
                    return write!(
                        f,
                        "record {} differs from the record sample {index} was already \
                         replayed with",
                        second.record
                    );
                }
                write!(f, "records {} and {}", first.record, second.record)?;
                match kept {
                    Kept::First => write!(
                        f,
                        " differ; record {} used (the rig's other channels stamp its time)",
                        first.record
                    ),
                    Kept::Second => write!(
                        f,
                        " differ; record {} used (the rig's other channels stamp its time)",
                        second.record
                    ),
                    Kept::Neither => write!(
                        f,
                        " differ and nothing tells which is the rig's: sample {index} left out \
                         (a gap)"
                    ),
                    Kept::Replayed => Ok(()),
                }
            }
            Self::Restart { at } => write!(
                f,
                "the rig restarted ({at}): a new run and segment begin, nothing spliced"
            ),
        }
    }
}

/// Which of two conflicting records a sample was replayed with ([`Issue::Conflict`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Kept {
    /// The first copy: the rig's other channels stamp its sample time, not the second's.
    First,
    /// The second copy (it replaced the first): the other channels stamp its time.
    Second,
    /// Neither: both or none agree with the other channels; the sample is a gap.
    Neither,
    /// The second copy came after the sample was replayed with the first.
    Replayed,
}

/// What the assembler releases, in index order.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A complete sample.
    Frame(Frame),
    /// An input problem (gaps come in index order with the frames).
    Issue(Issue),
}

/// A released event with the frame lent from the assembler's ring: valid until the next
/// call on the assembler, which then reuses the slot and its buffers.
#[derive(Debug, Clone, PartialEq)]
pub enum EventRef<'a> {
    /// A complete sample.
    Frame(&'a Frame),
    /// An input problem.
    Issue(Issue),
}

impl EventRef<'_> {
    /// The event with the frame copied out.
    pub fn into_owned(self) -> Event {
        match self {
            Self::Frame(f) => Event::Frame(f.clone()),
            Self::Issue(i) => Event::Issue(i),
        }
    }
}

/// What a slot holds: bits of [`Slot::flags`].
mod has {
    /// Some record for the sample arrived.
    pub const SEEN: u8 = 1;
    pub const CURRENT: u8 = 2;
    pub const ENCODER: u8 = 4;
    pub const AUX: u8 = 8;
    pub const COMMAND: u8 = 16;
    pub const ESTIMATE: u8 = 32;
    /// Released as a frame, waiting to be lent.
    pub const FRAME: u8 = 64;
    /// Conflicting copies of a signal that nothing decided: released as a gap.
    pub const CONFLICT: u8 = 128;
    /// The signal bits, in the order of [`super::CHANNELS`].
    pub const SIGNALS: [u8; 5] = [CURRENT, ENCODER, AUX, COMMAND, ESTIMATE];
}

/// The per-sample channels, each with its own [`SampleGate`]: current, encoder, auxiliary
/// encoders, command, estimate.
const CHANNELS: usize = 5;

/// One sample being assembled, in place: the slot and its buffers serve sample after
/// sample, so nothing is moved or allocated per record.
#[derive(Debug, Default)]
struct Slot {
    flags: u8,
    /// Records kept in the slot (one per signal: duplicates are counted apart).
    records: u8,
    frame: Frame,
    /// Per signal (by [`has::SIGNALS`] position): the kept record's digest, sample time
    /// and record number (to tell a repeat from a conflict, and to name both).
    digest: [u64; CHANNELS],
    time: [u64; CHANNELS],
    number: [u64; CHANNELS],
    /// Buffers of the slot's earlier samples, reused.
    spare_aux: Option<Vec<f64>>,
    spare_estimate: Option<Box<LoggedEstimate>>,
    /// The second copy of a conflicting signal, decided when the sample is released.
    alt: Option<Box<Alternative>>,
}

/// A record conflicting with the one a slot holds for its signal (see
/// [`FrameAssembler::conflict`]).
#[derive(Debug)]
struct Alternative {
    ch: usize,
    time_ns: u64,
    digest: u64,
    signal: OwnedSignal,
    at: RecordRef,
    /// Yet another copy came: nothing can be decided, the sample is a gap.
    ambiguous: bool,
}

impl Slot {
    fn reset(&mut self) {
        self.flags = 0;
        self.alt = None;
        self.records = 0;
        if let Some(v) = self.frame.aux.take() {
            self.spare_aux = Some(v);
        }
        if let Some(e) = self.frame.estimate.take() {
            self.spare_estimate = Some(e);
        }
        self.frame.command = None;
    }
}

/// What became of every record pushed: after [`FrameAssembler::finish`],
/// `records = framed + incomplete + duplicates + late + non_finite + quarantined +
/// conflicts`; before, the difference is the records still pending (in a sample or held by
/// a gate: [`FrameAssembler::pending_records`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct AssemblyCounts {
    /// Records pushed.
    pub records: u64,
    /// Records released in a frame.
    pub framed: u64,
    /// Records of samples released as gaps (a sample without both actuator signals).
    pub incomplete: u64,
    /// Second records for a sample and signal.
    pub duplicates: u64,
    /// Records for a sample already released.
    pub late: u64,
    /// Records with a NaN or infinite value.
    pub non_finite: u64,
    /// Records that did not continue their channel's stream, refuted and quarantined
    /// ([`Issue::Quarantined`]): forged or corrupted indexes.
    #[serde(default)]
    pub quarantined: u64,
    /// Records conflicting with another record of their channel and index that were not
    /// used ([`Issue::Conflict`]; with [`Kept::Neither`] the kept copy is counted
    /// `incomplete`, its sample being a gap).
    #[serde(default)]
    pub conflicts: u64,
    /// Frames released.
    pub frames: u64,
    /// Rig restarts ([`FrameAssembler::restart`]).
    pub restarts: u64,
}

/// A record's signal owned, while its channel's gate holds it.
#[derive(Debug, Clone, PartialEq)]
enum OwnedSignal {
    Current(f64),
    Encoder { position: f64, velocity: f64 },
    Position(f64),
    Aux(Vec<f64>),
    Command { current: f64, saturated: bool },
    Estimate(LoggedEstimate),
}

impl OwnedSignal {
    fn new(s: &Signal<'_>) -> Self {
        match *s {
            Signal::Current(c) => Self::Current(c),
            Signal::Encoder { position, velocity } => Self::Encoder { position, velocity },
            Signal::Position(p) => Self::Position(p),
            Signal::Aux(v) => Self::Aux(v.to_vec()),
            Signal::Command { current, saturated } => Self::Command { current, saturated },
            Signal::Estimate(e) => Self::Estimate(LoggedEstimate {
                disturbance: e.disturbance,
                reaction_force: e.reaction_force,
                state: e.state.to_vec(),
                command: e.command,
                mode: e.mode.to_string(),
                target: e.target,
            }),
        }
    }

    fn signal(&self) -> Signal<'_> {
        match self {
            Self::Current(c) => Signal::Current(*c),
            Self::Encoder { position, velocity } => Signal::Encoder {
                position: *position,
                velocity: *velocity,
            },
            Self::Position(p) => Signal::Position(*p),
            Self::Aux(v) => Signal::Aux(v),
            Self::Command { current, saturated } => Signal::Command {
                current: *current,
                saturated: *saturated,
            },
            Self::Estimate(e) => Signal::Estimate(EstimateRef {
                disturbance: e.disturbance,
                reaction_force: e.reaction_force,
                state: &e.state,
                command: e.command,
                mode: &e.mode,
                target: e.target,
            }),
        }
    }
}

/// A record its channel's gate holds (a candidate stream's), until it is decided.
#[derive(Debug, Clone)]
struct Held {
    time_ns: u64,
    digest: u64,
    signal: OwnedSignal,
    at: RecordRef,
}

/// The channel of a signal: its position in [`has::SIGNALS`].
fn channel_of(s: &Signal<'_>) -> usize {
    match s {
        Signal::Current(_) => 0,
        Signal::Encoder { .. } | Signal::Position(_) => 1,
        Signal::Aux(_) => 2,
        Signal::Command { .. } => 3,
        Signal::Estimate(_) => 4,
    }
}

/// A digest of a record's content (its sample time and values, bit for bit): tells a
/// repeat from a conflicting copy. Not cryptographic: a forger who wants a conflict gets
/// one anyway by sending other values.
fn digest_of(time_ns: u64, s: &Signal<'_>) -> u64 {
    #[inline]
    fn mix(h: u64, x: u64) -> u64 {
        (h ^ x).wrapping_mul(0x9e37_79b9_7f4a_7c15).rotate_left(29)
    }
    let mut h = mix(0xcbf2_9ce4_8422_2325, time_ns);
    match s {
        Signal::Current(c) => h = mix(mix(h, 1), c.to_bits()),
        Signal::Encoder { position, velocity } => {
            h = mix(mix(mix(h, 2), position.to_bits()), velocity.to_bits());
        }
        Signal::Position(p) => h = mix(mix(h, 3), p.to_bits()),
        Signal::Aux(v) => {
            h = mix(h, 4);
            for x in v.iter() {
                h = mix(h, x.to_bits());
            }
        }
        Signal::Command { current, saturated } => {
            h = mix(mix(mix(h, 5), current.to_bits()), u64::from(*saturated));
        }
        Signal::Estimate(e) => {
            h = mix(h, 6);
            for x in [e.disturbance, e.reaction_force, e.command] {
                h = mix(h, x.to_bits());
            }
            for x in e.state {
                h = mix(h, x.to_bits());
            }
            h = mix(h, e.target.map_or(1, |t| t.to_bits() ^ 0x5555));
            h = mix(h, flexlab_pipeline::gate::digest(e.mode.as_bytes()));
        }
    }
    h
}

/// The reassembly state machine.
///
/// The slots live in a ring (a power-of-two `Vec`, grown when full): from `head`, first
/// `released` slots already released (frames waiting to be lent, and samples released
/// as gaps behind them), then the pending samples `next, next + 1, …` (contiguous).
#[derive(Debug)]
pub struct FrameAssembler {
    window: u64,
    ring: Vec<Slot>,
    head: usize,
    len: usize,
    released: usize,
    /// The slot at `head` was lent by [`FrameAssembler::next_event`].
    lent: bool,
    /// Index of the first pending slot (None before the first record).
    next: Option<u64>,
    highest: Option<u64>,
    last_time: Option<u64>,
    /// Issues in release order, each with the number of frames released before it (the
    /// frames themselves are the released slots at the front of the ring: no queue).
    issues: VecDeque<(u64, Issue)>,
    /// Frames released so far, and lent so far (the difference: frames waiting to be
    /// lent; the slot at `head` is one whenever there is any, or the lent one).
    released_frames: u64,
    lent_frames: u64,
    /// The sample at `u64::MAX` was released: nothing can follow in this run.
    exhausted: bool,
    /// Set while [`FrameAssembler::finish`] releases what is pending at the end of input.
    finishing: bool,
    /// One gate per channel (see the module documentation), and the first index of the
    /// candidate each holds.
    gates: Vec<SampleGate<Held>>,
    held_first: [Option<u64>; CHANNELS],
    counts: AssemblyCounts,
}

/// Largest jump ahead (samples) bridged by empty slots; beyond it the pending samples are
/// released and the run in between reported as a gap straight away (only an adopted jump
/// gets that far: the gates hold everything else).
pub const DENSE_LIMIT: u64 = 4096;

/// How far (samples) below the release horizon a channel's held candidate may keep the
/// samples from its first index on pending, so that an adopted jump on one channel does
/// not find the others' samples released as gaps: beyond it they are released anyway
/// (memory stays bounded; the candidate's samples, if adopted, are then late).
pub const HOLD_BACK_LIMIT: u64 = 4096;

/// The gates' limits for a reassembly `window` (docs/replay.md, "Forged and conflicting
/// records"): a channel's sample at most `window` (at least 16) ahead of its last continues it; a
/// candidate is adopted after 16 samples in sequence and 50 ms of the stream's silence (log
/// time); at most 4096 records held per channel.
pub fn gate_limits(window: u64) -> GateLimits {
    GateLimits {
        continuity: window.max(16),
        confirm_run: 16,
        confirm_ns: 50_000_000,
        hold_limit: 4096,
    }
}

impl FrameAssembler {
    /// An assembler releasing a sample once a record `window` samples later was seen.
    pub fn new(window: u64) -> Self {
        let window = window.max(1);
        let capacity = usize::try_from(window.saturating_add(2))
            .unwrap_or(usize::MAX)
            .clamp(16, 1 << 16)
            .next_power_of_two();
        let mut ring = Vec::with_capacity(capacity);
        ring.resize_with(capacity, Slot::default);
        Self {
            window,
            ring,
            head: 0,
            len: 0,
            released: 0,
            lent: false,
            next: None,
            highest: None,
            last_time: None,
            issues: VecDeque::new(),
            released_frames: 0,
            lent_frames: 0,
            exhausted: false,
            finishing: false,
            gates: (0..CHANNELS)
                .map(|_| SampleGate::new(gate_limits(window)))
                .collect(),
            held_first: [None; CHANNELS],
            counts: AssemblyCounts::default(),
        }
    }

    /// What became of the records so far.
    pub fn counts(&self) -> AssemblyCounts {
        self.counts
    }

    /// Records held in pending samples or by a gate (not yet released nor counted
    /// otherwise).
    pub fn pending_records(&self) -> u64 {
        let held: usize = self.gates.iter().map(SampleGate::holding).sum();
        (0..self.pending())
            .map(|i| u64::from(self.ring[self.pos(self.released + i)].records))
            .sum::<u64>()
            + held as u64
    }

    fn pos(&self, i: usize) -> usize {
        (self.head + i) & (self.ring.len() - 1)
    }

    /// Pending samples (not yet released).
    fn pending(&self) -> usize {
        self.len - self.released
    }

    /// Append a cleared slot at the end of the ring, doubling it when full.
    fn push_slot(&mut self) {
        if self.len == self.ring.len() {
            let mut ring = Vec::with_capacity(self.ring.len() * 2);
            for i in 0..self.len {
                let p = self.pos(i);
                ring.push(std::mem::take(&mut self.ring[p]));
            }
            ring.resize_with(self.ring.len() * 2, Slot::default);
            self.ring = ring;
            self.head = 0;
        }
        let p = self.pos(self.len);
        self.ring[p].reset();
        self.len += 1;
    }

    /// Drop the slot at `head` (it is cleared when [`FrameAssembler::push_slot`] reuses it).
    fn pop_slot(&mut self) {
        self.head = self.pos(1);
        self.len -= 1;
    }

    /// The lent frame is done with: its slot, and the gap samples released behind it up
    /// to the next waiting frame, are free again.
    #[inline]
    fn return_lent(&mut self) {
        if self.lent {
            self.free_lent();
        }
    }

    fn free_lent(&mut self) {
        self.lent = false;
        self.pop_slot();
        self.released -= 1;
        while self.released > 0 && self.ring[self.head].flags & has::FRAME == 0 {
            self.pop_slot();
            self.released -= 1;
        }
    }

    /// Feed one record, its log time taken to be its sample time (tests, identification).
    pub fn push(&mut self, index: u64, time_ns: u64, signal: Signal<'_>, at: RecordRef) {
        let number = at.record;
        self.push_with(index, time_ns, time_ns, number, signal, || at)
    }

    /// Feed one record: sample `index` at sample time `time_ns`, logged (received) at
    /// `log_ns`, message `number` of the file; the record's reference is built only if an
    /// issue needs it (the replay's hot path: no allocation per record). Inlined, so that
    /// the signal a decoder just built is not stored and read back wider (a store-forwarding
    /// stall).
    #[inline]
    pub fn push_with(
        &mut self,
        index: u64,
        time_ns: u64,
        log_ns: u64,
        number: u64,
        signal: Signal<'_>,
        at: impl FnOnce() -> RecordRef,
    ) {
        self.return_lent();
        let finite = match &signal {
            Signal::Current(c) => c.is_finite(),
            Signal::Encoder { position, velocity } => position.is_finite() && velocity.is_finite(),
            Signal::Position(position) => position.is_finite(),
            Signal::Aux(v) => v.iter().all(|x| x.is_finite()),
            Signal::Command { current, .. } => current.is_finite(),
            Signal::Estimate(e) => {
                e.state.iter().all(|x| x.is_finite())
                    && e.disturbance.is_finite()
                    && e.reaction_force.is_finite()
                    && e.command.is_finite()
            }
        };
        self.counts.records = self.counts.records.saturating_add(1);
        if !finite {
            self.counts.non_finite = self.counts.non_finite.saturating_add(1);
            self.issue(Issue::NonFinite { index, at: at() });
            return;
        }
        let ch = channel_of(&signal);
        let digest = digest_of(time_ns, &signal);
        let anchor = self.anchor();
        match self.gates[ch].judge(index, digest, log_ns, anchor) {
            Judgement::Hold => {
                if self.gates[ch].holding() == 0 {
                    self.held_first[ch] = Some(index);
                }
                let held = Held {
                    time_ns,
                    digest,
                    signal: OwnedSignal::new(&signal),
                    at: at(),
                };
                self.gates[ch].hold(index, held);
            }
            Judgement::Pass => self.place(index, time_ns, digest, number, signal, None, at),
            Judgement::Refuse(r) => self.place(index, time_ns, digest, number, signal, Some(r), at),
        }
        self.settle(false);
    }

    /// Where a channel without a stream may begin: around the samples the other channels
    /// placed (a forged first record elsewhere is held until the channel's own first
    /// sample refutes it); `None` before any record of the run.
    fn anchor(&self) -> Option<(u64, u64)> {
        let h = self.highest?;
        let lo = self.next.unwrap_or(h).min(h).saturating_sub(self.window);
        Some((lo, h.saturating_add(self.window)))
    }

    /// Collect what the gates decided (at the end of the input with `end`): adopted records
    /// are placed, refuted ones quarantined or placed as the repeats they are.
    fn settle(&mut self, end: bool) {
        for ch in 0..CHANNELS {
            if self.held_first[ch].is_none() {
                continue;
            }
            loop {
                let settled = if end {
                    self.gates[ch].finish()
                } else {
                    self.gates[ch].settle()
                };
                match settled {
                    Some(Settled::Adopted(held)) => self.adopt(held),
                    Some(Settled::Refuted(held, Refusal::Ahead)) => self.quarantine(held),
                    Some(Settled::Refuted(held, why)) => self.refused(held, why),
                    None => break,
                }
            }
            if self.gates[ch].holding() == 0 {
                self.held_first[ch] = None;
            }
        }
    }

    /// A candidate stream adopted (the rig really jumped, or restarted without a `start`
    /// event): its records are placed in order; one that begins behind the samples
    /// released so far begins a new run, as a restart does.
    fn adopt(&mut self, held: Vec<(u64, Held)>) {
        if let (Some(&(first, ref h)), Some(next)) = (held.first(), self.next) {
            if first < next {
                let at = h.at.clone();
                self.new_run(at);
            }
        }
        for (index, h) in held {
            self.place_held(index, h, None);
        }
    }

    /// Place a record a gate held, as if it arrived now (`refusal`: what it was refused as).
    fn place_held(&mut self, index: u64, h: Held, refusal: Option<Refusal>) {
        let number = h.at.record;
        let Held {
            time_ns,
            digest,
            signal,
            at,
        } = h;
        self.place(
            index,
            time_ns,
            digest,
            number,
            signal.signal(),
            refusal,
            || at,
        );
    }

    /// Backwards records the channel's stream went on without. A repeat, a conflicting copy
    /// or a late record within the reassembly window is placed as what it is (a conflict is
    /// then decided by the sample's other channels, never silently); one further behind is
    /// quarantined with the rest of its run.
    fn refused(&mut self, held: Vec<(u64, Held)>, why: Refusal) {
        let (next, window) = (self.next, self.window);
        let near = |index: u64| next.is_none_or(|n| index.saturating_add(window) >= n);
        let (near_ones, far): (Vec<_>, Vec<_>) = held
            .into_iter()
            .partition(|(i, _)| why != Refusal::Behind || near(*i));
        if !far.is_empty() {
            self.quarantine(far);
        }
        for (index, h) in near_ones {
            self.place_held(index, h, Some(why));
        }
    }

    /// A candidate stream refuted: its records are quarantined as a unit, one issue per
    /// channel's candidate.
    fn quarantine(&mut self, held: Vec<(u64, Held)>) {
        let (Some((first, h)), Some((last, l))) = (held.first(), held.last()) else {
            return;
        };
        let count = held.len() as u64;
        self.counts.quarantined = self.counts.quarantined.saturating_add(count);
        let (first, last) = (*first, *last);
        let (lo, hi) = (first.min(last), first.max(last));
        self.issue(Issue::Quarantined {
            first: lo,
            last: hi,
            count,
            at: h.at.clone(),
            last_record: l.at.record,
        });
    }

    /// Put a record its gate let through (or refused: `refusal`) into its sample's slot.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn place(
        &mut self,
        index: u64,
        time_ns: u64,
        digest: u64,
        number: u64,
        signal: Signal<'_>,
        refusal: Option<Refusal>,
        at: impl FnOnce() -> RecordRef,
    ) {
        let next = match self.next {
            Some(next) if index < next || self.exhausted => {
                // Released already: a repeat, a conflict or a late record, as its gate
                // remembers the channel's stream.
                match refusal {
                    Some(Refusal::Duplicate) => {
                        self.counts.duplicates = self.counts.duplicates.saturating_add(1);
                        self.issue(Issue::Duplicate { index, at: at() });
                    }
                    Some(Refusal::Conflict) => {
                        self.counts.conflicts = self.counts.conflicts.saturating_add(1);
                        let second = at();
                        let first = RecordRef {
                            channel: second.channel.clone(),
                            record: u64::MAX,
                        };
                        self.issue(Issue::Conflict {
                            index,
                            first,
                            second,
                            kept: Kept::Replayed,
                        });
                    }
                    _ => {
                        self.counts.late = self.counts.late.saturating_add(1);
                        self.issue(Issue::Late { index, at: at() });
                    }
                }
                return;
            }
            Some(next) => next,
            None => {
                self.next = Some(index);
                index
            }
        };
        // `index ≥ next` here.
        let mut offset = index - next;
        let pending = self.pending() as u64;
        if offset >= pending && offset - pending > DENSE_LIMIT {
            // Far ahead (an adopted jump): everything pending is below the horizon this
            // record sets (pending samples are `next..next + pending`, all below `index`:
            // no overflow).
            let end = next + pending;
            self.release_all();
            self.issue(Issue::Gap {
                first: end,
                last: index - 1,
            });
            self.next = Some(index);
            offset = 0;
        }
        // `offset` ≤ DENSE_LIMIT + pending here.
        let offset = offset as usize;
        while self.pending() <= offset {
            self.push_slot();
        }
        let p = self.pos(self.released + offset);
        let ch = channel_of(&signal);
        let bit = has::SIGNALS[ch];
        let slot = &mut self.ring[p];
        let taken = slot.flags & bit != 0;
        let same = slot.digest[ch] == digest;
        slot.flags |= has::SEEN | bit;
        if taken {
            if same {
                self.counts.duplicates = self.counts.duplicates.saturating_add(1);
                self.issue(Issue::Duplicate { index, at: at() });
            } else {
                self.conflict(p, ch, time_ns, digest, signal, at());
            }
        } else {
            slot.records += 1;
            Self::store(slot, ch, time_ns, digest, number, signal);
        }
        let highest = self.highest.map_or(index, |h| h.max(index));
        self.highest = Some(highest);
        self.release_below(self.horizon(highest));
    }

    /// Below which index pending samples are released: `window` below the highest, but
    /// not past a candidate a gate holds (up to [`HOLD_BACK_LIMIT`] below the horizon).
    #[inline]
    fn horizon(&self, highest: u64) -> u64 {
        let end = highest.saturating_sub(self.window);
        let next = self.next.unwrap_or(0);
        self.held_first
            .iter()
            .flatten()
            .filter(|&&f| f >= next && f < end && end - f <= HOLD_BACK_LIMIT)
            .fold(end, |e, &f| e.min(f))
    }

    /// Copy a record into its slot as the kept one of its signal.
    fn store(
        slot: &mut Slot,
        ch: usize,
        time_ns: u64,
        digest: u64,
        number: u64,
        signal: Signal<'_>,
    ) {
        slot.digest[ch] = digest;
        slot.time[ch] = time_ns;
        slot.number[ch] = number;
        slot.frame.time_ns = time_ns;
        let f = &mut slot.frame;
        match signal {
            Signal::Current(c) => f.current = c,
            Signal::Encoder { position, velocity } => {
                f.position = position;
                f.velocity = velocity;
            }
            Signal::Position(position) => {
                f.position = position;
                f.velocity = f64::NAN;
            }
            Signal::Aux(v) => {
                let mut b = slot
                    .spare_aux
                    .take()
                    .or_else(|| f.aux.take())
                    .unwrap_or_default();
                b.clear();
                b.extend_from_slice(v);
                f.aux = Some(b);
            }
            Signal::Command { current, saturated } => f.command = Some((current, saturated)),
            Signal::Estimate(e) => {
                let mut b = slot
                    .spare_estimate
                    .take()
                    .or_else(|| f.estimate.take())
                    .unwrap_or_default();
                b.disturbance = e.disturbance;
                b.reaction_force = e.reaction_force;
                b.state.clear();
                b.state.extend_from_slice(e.state);
                b.command = e.command;
                b.mode.clear();
                b.mode.push_str(e.mode);
                b.target = e.target;
                f.estimate = Some(b);
            }
        }
    }

    /// A second, different record for a signal the slot at `p` holds: kept aside until the
    /// sample is released, when [`FrameAssembler::decide`] uses the copy whose sample time
    /// the rig's other channels stamp at this index, or neither (a gap).
    fn conflict(
        &mut self,
        p: usize,
        ch: usize,
        time_ns: u64,
        digest: u64,
        signal: Signal<'_>,
        at: RecordRef,
    ) {
        self.counts.conflicts = self.counts.conflicts.saturating_add(1);
        let slot = &mut self.ring[p];
        slot.flags |= has::CONFLICT;
        match slot.alt.as_mut() {
            Some(alt) if alt.ch == ch && alt.digest == digest => {}
            Some(alt) => alt.ambiguous = true,
            None => {
                slot.alt = Some(Box::new(Alternative {
                    ch,
                    time_ns,
                    digest,
                    signal: OwnedSignal::new(&signal),
                    at,
                    ambiguous: false,
                }));
            }
        }
    }

    /// Decide the conflict of the slot at `p` (sample `index`), being released: the copy
    /// whose sample time all the other signals of the sample agree on is used; if both or
    /// neither (or more than two copies came), the sample is left out. Says which.
    fn decide(&mut self, p: usize, index: u64) -> bool {
        let slot = &mut self.ring[p];
        slot.flags &= !has::CONFLICT;
        let Some(alt) = slot.alt.take() else {
            return true;
        };
        let ch = alt.ch;
        // The sample time the other signals' records agree on, if they do.
        let mut support: Option<Option<u64>> = None;
        for (c, &b) in has::SIGNALS.iter().enumerate() {
            if c != ch && slot.flags & b != 0 {
                let t = slot.time[c];
                support = Some(match support {
                    None => Some(t),
                    Some(s) => s.filter(|&s| s == t),
                });
            }
        }
        let support = support.flatten();
        let first_ok = support == Some(slot.time[ch]);
        let second_ok = support == Some(alt.time_ns);
        let first = RecordRef {
            channel: alt.at.channel.clone(),
            record: slot.number[ch],
        };
        let kept = match (first_ok, second_ok, alt.ambiguous) {
            (true, false, false) => Kept::First,
            (false, true, false) => {
                let number = alt.at.record;
                Self::store(
                    slot,
                    ch,
                    alt.time_ns,
                    alt.digest,
                    number,
                    alt.signal.signal(),
                );
                Kept::Second
            }
            _ => Kept::Neither,
        };
        self.issue(Issue::Conflict {
            index,
            first,
            second: alt.at,
            kept,
        });
        kept != Kept::Neither
    }

    /// No more input: a candidate a gate still holds is decided (adopted if long enough,
    /// else quarantined), then everything pending is released.
    pub fn finish(&mut self) {
        self.return_lent();
        self.settle(true);
        self.finishing = true;
        self.release_all();
        self.finishing = false;
    }

    /// The rig restarted (its `start` event): release everything pending, as at the end,
    /// and take the next record as the first of a new run, whatever its index — numbered
    /// on from the last run or from 0 again; every channel's gate starts afresh. An
    /// [`Issue::Restart`] marks the place among the released events (the replay starts a
    /// new segment there). A `start` event before any record of the run was accepted is the
    /// run's own start, not a restart: nothing happens and `false` is returned.
    pub fn restart(&mut self, at: impl FnOnce() -> RecordRef) -> bool {
        if self.next.is_none() {
            return false;
        }
        self.finish();
        for g in &mut self.gates {
            g.reset();
        }
        // `finish` decided every candidate: nothing is held, nothing refuted by the reset.
        self.held_first = [None; CHANNELS];
        self.new_run(at());
        true
    }

    /// Release everything pending and begin a new run at the next record.
    fn new_run(&mut self, at: RecordRef) {
        self.finishing = true;
        self.release_all();
        self.finishing = false;
        self.next = None;
        self.highest = None;
        self.last_time = None;
        self.exhausted = false;
        self.counts.restarts = self.counts.restarts.saturating_add(1);
        self.issue(Issue::Restart { at });
    }

    /// Whether [`FrameAssembler::next_event`] has something (a cheap test for the hot
    /// loop: most records release nothing).
    #[inline]
    pub fn has_events(&self) -> bool {
        self.released_frames > self.lent_frames || !self.issues.is_empty()
    }

    /// The next released event, the frame lent until the next call (the replay's hot
    /// path: no copy, no allocation).
    #[inline]
    pub fn next_event(&mut self) -> Option<EventRef<'_>> {
        self.return_lent();
        if self
            .issues
            .front()
            .is_some_and(|(before, _)| *before == self.lent_frames)
        {
            return self.issues.pop_front().map(|(_, i)| EventRef::Issue(i));
        }
        if self.released_frames == self.lent_frames {
            return None;
        }
        self.lent = true;
        self.lent_frames += 1;
        Some(EventRef::Frame(&self.ring[self.head].frame))
    }

    /// The next released event, the frame copied out.
    pub fn pop(&mut self) -> Option<Event> {
        self.next_event().map(EventRef::into_owned)
    }

    fn issue(&mut self, issue: Issue) {
        self.issues.push_back((self.released_frames, issue));
    }

    /// Release the first pending slot, as a frame or as a gap sample.
    fn release_front(&mut self, frame: bool) {
        if frame {
            let p = self.pos(self.released);
            self.ring[p].flags |= has::FRAME;
            self.released += 1;
            self.released_frames += 1;
        } else if self.released == 0 {
            // No frame waits before it: free it now.
            self.pop_slot();
        } else {
            // Behind a waiting frame: released, not a frame (freed with that frame).
            let p = self.pos(self.released);
            self.ring[p].flags = 0;
            self.released += 1;
        }
    }

    /// Release every pending sample.
    fn release_all(&mut self) {
        self.release_until(None);
    }

    /// Release the pending samples below `end`.
    fn release_below(&mut self, end: u64) {
        self.release_until(Some(end));
    }

    /// Release the pending samples below `end` (all of them for `None`).
    fn release_until(&mut self, end: Option<u64>) {
        let Some(mut next) = self.next else { return };
        let below = |k: u64| end.is_none_or(|e| k < e);
        while below(next) && !self.exhausted {
            // Skip straight over a run of samples without any record (a gap, reported
            // once the sample that ends it is released).
            let pending = self.pending();
            let mut skip = 0;
            while skip < pending && self.ring[self.pos(self.released + skip)].flags == 0 {
                skip += 1;
            }
            if skip == pending {
                break;
            }
            // A pending slot's index is at most `u64::MAX`.
            let Some(k) = next.checked_add(skip as u64) else {
                break;
            };
            if !below(k) {
                break;
            }
            if skip > 0 {
                self.issue(Issue::Gap {
                    first: next,
                    last: k - 1,
                });
                for _ in 0..skip {
                    self.release_front(false);
                }
            }
            self.emit(k);
            match k.checked_add(1) {
                Some(n) => next = n,
                None => {
                    // The last index there is: the run cannot go on.
                    next = k;
                    self.exhausted = true;
                }
            }
        }
        self.next = Some(next);
    }

    /// Release the first pending slot, sample `index`.
    fn emit(&mut self, index: u64) {
        let p = self.pos(self.released);
        let decided = self.ring[p].flags & has::CONFLICT == 0 || self.decide(p, index);
        let flags = self.ring[p].flags;
        let records = u64::from(self.ring[p].records);
        if flags & (has::CURRENT | has::ENCODER) != has::CURRENT | has::ENCODER || !decided {
            self.counts.incomplete = self.counts.incomplete.saturating_add(records);
            // The last sample of the input holding only commands (and estimates) is the
            // controller's 0 A for the sample after the rig's last: the end of the run,
            // not a missing sample. Its records are counted (incomplete), no gap reported.
            let sensors = has::CURRENT | has::ENCODER | has::AUX;
            if self.finishing && self.pending() == 1 && flags & sensors == 0 {
                self.release_front(false);
                return;
            }
            self.issue(Issue::Gap {
                first: index,
                last: index,
            });
            if let Some((current, _)) = self.ring[p]
                .frame
                .command
                .filter(|_| flags & has::COMMAND != 0)
            {
                self.issue(Issue::CommandInGap { index, current });
            }
            self.release_front(false);
            return;
        }
        let time_ns = self.ring[p].frame.time_ns;
        if let Some(prev) = self.last_time {
            if time_ns <= prev {
                self.issue(Issue::TimeBackwards {
                    index,
                    time_ns,
                    previous_ns: prev,
                });
            }
        }
        self.last_time = Some(time_ns);
        self.ring[p].frame.index = index;
        self.counts.framed = self.counts.framed.saturating_add(records);
        self.counts.frames = self.counts.frames.saturating_add(1);
        self.release_front(true);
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
        let t = k.wrapping_mul(1_000_000);
        a.push(k, t, Signal::Current(1.0), at("cur", k));
        a.push(
            k,
            t,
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
        let mut a = FrameAssembler::new(8);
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

    /// The controller's final 0 A, a command for the sample after the rig's last, ends the
    /// input without a gap (its record counted as incomplete); a command-only sample
    /// before the end is a gap.
    #[test]
    fn the_final_command_after_the_last_sample_is_no_gap() {
        for (tail, want) in [(false, vec![]), (true, vec![(10, 10)])] {
            let mut a = FrameAssembler::new(2);
            for k in 0..10u64 {
                push_both(&mut a, k);
            }
            let zero = Signal::Command {
                current: 0.0,
                saturated: false,
            };
            a.push(10, 10, zero, at("cmd", 50));
            if tail {
                push_both(&mut a, 11);
            }
            a.finish();
            let ev = drain(&mut a);
            assert_eq!(gaps_of(&ev), want, "tail {tail}");
            assert_eq!(a.counts().incomplete, 1, "tail {tail}");
        }
    }

    /// A gap sample whose command was logged hands that command on, after its `Gap`; one
    /// with nothing logged hands on nothing.
    #[test]
    fn a_command_logged_in_a_gap_follows_the_gap() {
        let mut a = FrameAssembler::new(2);
        for k in (0..10u64).chain(12..14) {
            push_both(&mut a, k);
        }
        let cmd = Signal::Command {
            current: 0.25,
            saturated: false,
        };
        a.push(10, 10, cmd, at("cmd", 50));
        a.finish();
        let ev = drain(&mut a);
        assert_eq!(gaps_of(&ev), vec![(10, 10), (11, 11)]);
        let handed: Vec<(usize, u64, f64)> = ev
            .iter()
            .enumerate()
            .filter_map(|(i, e)| match e {
                Event::Issue(Issue::CommandInGap { index, current }) => Some((i, *index, *current)),
                _ => None,
            })
            .collect();
        assert_eq!(handed.len(), 1, "{ev:?}");
        let (i, index, current) = handed[0];
        assert_eq!((index, current), (10, 0.25));
        assert!(matches!(
            ev[i - 1],
            Event::Issue(Issue::Gap {
                first: 10,
                last: 10
            })
        ));
    }

    #[test]
    fn duplicates_late_records_nan_and_time_backwards_are_reported() {
        let mut a = FrameAssembler::new(1);
        let enc = |position: f64| Signal::Encoder {
            position,
            velocity: 0.0,
        };
        a.push(0, 10, Signal::Current(1.0), at("cur", 0));
        a.push(0, 10, enc(0.0), at("enc", 1));
        // The same record again: a duplicate.
        a.push(0, 10, Signal::Current(1.0), at("cur", 2));
        a.push(1, 5, enc(f64::NAN), at("enc", 3));
        a.push(1, 5, enc(1.0), at("enc", 4));
        a.push(1, 5, Signal::Current(1.0), at("cur", 5));
        // The encoder skips sample 2: its record for it, after sample 3, is behind.
        a.push(3, 30, enc(3.0), at("enc", 6));
        a.push(2, 20, Signal::Current(1.0), at("cur", 7));
        a.push(3, 30, Signal::Current(1.0), at("cur", 8));
        a.push(4, 40, Signal::Current(1.0), at("cur", 9));
        a.push(4, 40, enc(4.0), at("enc", 10));
        a.push(2, 20, enc(2.0), at("enc", 11));
        // Another value for sample 0, long replayed.
        a.push(0, 10, Signal::Current(3.0), at("cur", 12));
        a.finish();
        let ev = drain(&mut a);
        let text: Vec<String> = ev
            .iter()
            .filter_map(|e| match e {
                Event::Issue(i) => Some(i.to_string()),
                _ => None,
            })
            .collect();
        for want in [
            "duplicate sample 0 (channel cur, record 2)",
            "non-finite value at sample 1 (channel enc, record 3)",
            "time goes backwards at sample 1",
            "sample 2 arrived after its window (channel enc, record 11)",
            "conflicting records for sample 0 on channel cur: record 12 differs from the \
             record sample 0 was already replayed with",
        ] {
            assert!(text.iter().any(|t| t.contains(want)), "{want}: {text:?}");
        }
        // The first value of a duplicate is kept.
        let f0 = ev.iter().find_map(|e| match e {
            Event::Frame(f) if f.index == 0 => Some(f.current),
            _ => None,
        });
        assert_eq!(f0, Some(1.0));
        let c = a.counts();
        assert_eq!(
            (c.duplicates, c.non_finite, c.late, c.conflicts),
            (1, 1, 1, 1)
        );
    }

    #[test]
    fn jumps_far_ahead_are_exact_gaps_without_filling_the_ring() {
        let mut a = FrameAssembler::new(64);
        let ms = 1_000_000;
        for k in 0..10 {
            push_both(&mut a, k);
        }
        // A jump of a billion samples (the rig's numbering really jumped: 1 ms a sample,
        // nothing of the old numbering since), then a record inside the skipped run.
        let far = 1_000_000_010;
        for k in far..far + 60 {
            let t = (k - far + 10) * ms;
            a.push(k, t, Signal::Current(1.0), at("cur", k));
            let enc = Signal::Encoder {
                position: 0.0,
                velocity: 0.0,
            };
            a.push(k, t, enc, at("enc", k));
            if k == far + 55 {
                assert!(
                    a.pending() <= 64 && a.ring.len() <= 128,
                    "the ring must not span the jump"
                );
            }
        }
        a.push(500, 70 * ms, Signal::Current(1.0), at("cur", 500));
        a.finish();
        let ev = drain(&mut a);
        assert_eq!(gaps_of(&ev), vec![(10, far - 1)]);
        let frames: Vec<u64> = ev
            .iter()
            .filter_map(|e| match e {
                Event::Frame(f) => Some(f.index),
                _ => None,
            })
            .collect();
        let want: Vec<u64> = (0..10).chain(far..far + 60).collect();
        assert_eq!(frames, want);
        // Sample 500 is far behind the stream: held, and quarantined at the end.
        assert!(ev
            .iter()
            .any(|e| matches!(e, Event::Issue(Issue::Quarantined { first: 500, .. }))));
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
            assert!(a.len <= 17 && a.ring.len() <= 32);
        }
    }

    /// A small deterministic generator (xorshift64*), so the test needs no dependency.
    struct Xorshift(u64);

    impl Xorshift {
        fn below(&mut self, n: u64) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) % n
        }
    }

    /// Random sessions against a direct computation of what they must give: samples with
    /// a random subset of signals (some with none), records shuffled within half the
    /// window, drained after every record or only now and then (so released frames wait
    /// in the ring with released gap samples behind them).
    #[test]
    fn random_sessions_give_exactly_the_complete_samples_and_the_gaps() {
        for seed in 1..=40u64 {
            let mut rng = Xorshift(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15));
            let window = 1 + rng.below(12);
            let n = 300 + rng.below(300);
            // Per sample: which signals it has (bit 0 current, 1 encoder, 2 aux).
            let mut has: Vec<u64> = (0..n)
                .map(|_| match rng.below(10) {
                    0 => 0,
                    1 => rng.below(8),
                    _ => 7,
                })
                .collect();
            has[0] = 7;
            // A run without records (within what continues a channel's stream: a longer
            // one is a candidate for the gates, see the tests of jumps), and one of
            // incomplete samples.
            let run = rng.below(n - 60);
            for h in &mut has[run as usize..run as usize + 6] {
                *h = 0;
            }
            for h in &mut has[run as usize + 30..run as usize + 36] {
                *h = 1;
            }
            let last = (0..n).rev().find(|&k| has[k as usize] != 0).unwrap_or(0);
            let mut records = Vec::new();
            for k in 0..n {
                for bit in 0..3 {
                    if has[k as usize] & (1 << bit) != 0 {
                        let jitter = if k == 0 { 0 } else { rng.below(window / 2 + 1) };
                        records.push((k + jitter, k, bit));
                    }
                }
            }
            records.sort_by_key(|&(key, k, _)| (key, k));
            let value = |k: u64, bit: u64| (k * 3 + bit) as f64;
            let drain_every = 1 + rng.below(4) * rng.below(8);
            let mut a = FrameAssembler::new(window);
            let mut events = Vec::new();
            let mut take = |a: &mut FrameAssembler| {
                while let Some(e) = a.next_event() {
                    events.push(e.into_owned());
                }
            };
            for (r, &(_, k, bit)) in records.iter().enumerate() {
                let aux = [value(k, 2), -value(k, 2)];
                let signal = match bit {
                    0 => Signal::Current(value(k, 0)),
                    1 => Signal::Encoder {
                        position: value(k, 1),
                        velocity: -value(k, 1),
                    },
                    _ => Signal::Aux(&aux),
                };
                a.push(k, k * 10, signal, at("r", r as u64));
                if (r as u64).is_multiple_of(drain_every) {
                    take(&mut a);
                }
                // Pending: the window, the shuffle, and the run without records (released
                // only with the sample that ends it).
                assert!(
                    a.pending() as u64 <= window + window / 2 + 27,
                    "seed {seed}"
                );
            }
            a.finish();
            take(&mut a);
            // What the session must give, computed directly.
            let mut want = Vec::new();
            let mut k = 0;
            while k <= last {
                let h = has[k as usize];
                if h == 0 {
                    let first = k;
                    while has[k as usize] == 0 {
                        k += 1;
                    }
                    want.push(Event::Issue(Issue::Gap { first, last: k - 1 }));
                    continue;
                }
                if h & 3 != 3 {
                    want.push(Event::Issue(Issue::Gap { first: k, last: k }));
                } else {
                    want.push(Event::Frame(Frame {
                        index: k,
                        time_ns: k * 10,
                        current: value(k, 0),
                        position: value(k, 1),
                        velocity: -value(k, 1),
                        aux: (h & 4 != 0).then(|| vec![value(k, 2), -value(k, 2)]),
                        command: None,
                        estimate: None,
                    }));
                }
                k += 1;
            }
            assert_eq!(events, want, "seed {seed}, window {window}");
            assert_eq!(a.len, 0, "seed {seed}: slots left after the last event");
        }
    }

    /// One index drawn from the edge values of `u64` and around the previous one: 0, 1,
    /// `u64::MAX` (and −1), 2^63 (±1), last ± 1, repeats, small and large jumps, random.
    fn edge_index(rng: &mut Xorshift, last: u64) -> u64 {
        match rng.below(16) {
            0 => 0,
            1 => 1,
            2 => u64::MAX,
            3 => u64::MAX - 1,
            4 => 1 << 63,
            5 => (1 << 63) + 1,
            6 => (1 << 63) - 1,
            7 => last,
            8 => last.saturating_sub(1),
            9 => last.saturating_sub(rng.below(100)),
            10 => last.saturating_add(rng.below(DENSE_LIMIT * 2)),
            11 => last.saturating_add((1 << 32) + rng.below(1000)),
            12 => (rng.below(u64::MAX) << 1) ^ rng.below(2),
            _ => last.saturating_add(1),
        }
    }

    /// Seeded property test: arbitrary `u64` index sequences (edge values mixed with runs
    /// of ordinary samples, restarts now and then) never panic (overflow checks are on in
    /// the test profile), account for every record exactly once, release frames in
    /// increasing index order within a run, and never wrap a count.
    #[test]
    fn arbitrary_index_sequences_keep_every_invariant() {
        for seed in 1..=300u64 {
            let mut rng = Xorshift(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
            let window = 1 + rng.below(70);
            let mut a = FrameAssembler::new(window);
            let mut last = 0u64;
            let mut pushed = 0u64;
            let mut previous = AssemblyCounts::default();
            let mut last_frame: Option<u64> = None;
            let (mut frames, mut dups, mut late, mut nonfinite, mut quarantined, mut restarts) =
                (0u64, 0u64, 0u64, 0u64, 0u64, 0u64);
            let mut conflicts = 0u64;
            let mut take = |a: &mut FrameAssembler, last_frame: &mut Option<u64>| {
                while let Some(e) = a.next_event() {
                    match e {
                        EventRef::Frame(f) => {
                            assert!(
                                last_frame.is_none_or(|l| f.index > l),
                                "seed {seed}: frame {} after {last_frame:?}",
                                f.index
                            );
                            *last_frame = Some(f.index);
                            frames += 1;
                        }
                        EventRef::Issue(Issue::Restart { .. }) => {
                            *last_frame = None;
                            restarts += 1;
                        }
                        EventRef::Issue(Issue::Duplicate { .. }) => dups += 1,
                        EventRef::Issue(Issue::Late { .. }) => late += 1,
                        EventRef::Issue(Issue::NonFinite { .. }) => nonfinite += 1,
                        EventRef::Issue(Issue::Quarantined { count, .. }) => quarantined += count,
                        EventRef::Issue(Issue::Conflict { .. }) => conflicts += 1,
                        EventRef::Issue(i @ Issue::Gap { .. }) => {
                            let _ = i.to_string();
                        }
                        EventRef::Issue(_) => {}
                    }
                }
            };
            let n = 200 + rng.below(2000);
            for r in 0..n {
                // Mostly ordinary samples; edge values one record in eight.
                let index = if rng.below(8) == 0 {
                    edge_index(&mut rng, last)
                } else {
                    last.saturating_add(rng.below(3))
                };
                if rng.below(400) == 0 {
                    a.restart(|| at("events", r));
                }
                let value = if rng.below(50) == 0 { f64::NAN } else { 1.0 };
                let aux = [value; 3];
                let signal = match rng.below(3) {
                    0 => Signal::Current(value),
                    1 => Signal::Encoder {
                        position: value,
                        velocity: 0.0,
                    },
                    _ => Signal::Aux(&aux),
                };
                a.push(index, index.wrapping_mul(1000), signal, at("r", r));
                pushed += 1;
                last = index;
                if rng.below(3) == 0 {
                    take(&mut a, &mut last_frame);
                }
                let c = a.counts();
                assert_eq!(c.records, pushed, "seed {seed}");
                assert_eq!(
                    c.records,
                    c.framed
                        + c.incomplete
                        + c.duplicates
                        + c.late
                        + c.non_finite
                        + c.quarantined
                        + c.conflicts
                        + a.pending_records(),
                    "seed {seed}, record {r}: {c:?}"
                );
                // Counts only grow (none wraps).
                for (now, before) in [
                    (c.framed, previous.framed),
                    (c.incomplete, previous.incomplete),
                    (c.duplicates, previous.duplicates),
                    (c.late, previous.late),
                    (c.non_finite, previous.non_finite),
                    (c.quarantined, previous.quarantined),
                    (c.conflicts, previous.conflicts),
                    (c.frames, previous.frames),
                    (c.restarts, previous.restarts),
                ] {
                    assert!(now >= before, "seed {seed}: {c:?} after {previous:?}");
                }
                previous = c;
                assert!(
                    a.ring.len() <= 1 << 16,
                    "seed {seed}: ring {}",
                    a.ring.len()
                );
            }
            a.finish();
            take(&mut a, &mut last_frame);
            let c = a.counts();
            assert_eq!(a.pending_records(), 0, "seed {seed}");
            assert_eq!(
                c.records,
                c.framed
                    + c.incomplete
                    + c.duplicates
                    + c.late
                    + c.non_finite
                    + c.quarantined
                    + c.conflicts,
                "seed {seed}: {c:?}"
            );
            assert_eq!(
                (
                    c.frames,
                    c.duplicates,
                    c.late,
                    c.non_finite,
                    c.quarantined,
                    c.conflicts,
                    c.restarts
                ),
                (
                    frames,
                    dups,
                    late,
                    nonfinite,
                    quarantined,
                    conflicts,
                    restarts
                ),
                "seed {seed}: the counts are the events released"
            );
            assert!(
                c.framed >= 2 * c.frames,
                "seed {seed}: a frame has both signals"
            );
            assert_eq!(a.len, 0, "seed {seed}: slots left after the last event");
        }
    }

    #[test]
    fn the_last_index_there_is_is_released_and_nothing_follows_it() {
        let mut a = FrameAssembler::new(4);
        push_both(&mut a, u64::MAX - 1);
        push_both(&mut a, u64::MAX);
        push_both(&mut a, u64::MAX);
        a.finish();
        let ev = drain(&mut a);
        let frames: Vec<u64> = ev
            .iter()
            .filter_map(|e| match e {
                Event::Frame(f) => Some(f.index),
                _ => None,
            })
            .collect();
        assert_eq!(frames, vec![u64::MAX - 1, u64::MAX]);
        push_both(&mut a, u64::MAX);
        a.finish();
        assert!(drain(&mut a)
            .iter()
            .all(|e| matches!(e, Event::Issue(Issue::Duplicate { .. }))));
        let c = a.counts();
        assert_eq!((c.framed, c.duplicates, c.late), (4, 4, 0));
    }

    /// A forged index far ahead (2^63, `u64::MAX`) is held and quarantined when the
    /// channel's next sample refutes it: the genuine samples after it are all framed. A
    /// real jump (a run of samples in sequence that outlives the stream's silence) is
    /// followed, losing nothing.
    #[test]
    fn forged_jumps_are_quarantined_and_real_ones_followed() {
        let mut a = FrameAssembler::new(8);
        for k in 0..100 {
            push_both(&mut a, k);
            if k == 50 {
                push_both(&mut a, 1 << 63);
                a.push(u64::MAX, 0, Signal::Current(1.0), at("cur", 999));
            }
        }
        a.finish();
        let ev = drain(&mut a);
        let frames = ev.iter().filter(|e| matches!(e, Event::Frame(_))).count();
        assert_eq!(frames, 100);
        assert!(gaps_of(&ev).is_empty());
        assert_eq!(a.counts().quarantined, 3);
        let text: Vec<String> = ev
            .iter()
            .filter_map(|e| match e {
                Event::Issue(i) => Some(i.to_string()),
                _ => None,
            })
            .collect();
        assert!(
            text[0].contains(
                "quarantined 1 record(s) at sample 9223372036854775808 that did not continue \
                 the channel's stream (channel cur, record 9223372036854775808)"
            ),
            "{text:?}"
        );
        // A real jump: samples in sequence far ahead, 1 ms apart, nothing from the old
        // numbering any more: adopted once they outlived 50 ms, every one of them framed.
        let far = 10u64 << 32;
        for k in far..far + 100 {
            let t = 100_000_000 + (k - far) * 1_000_000;
            a.push(k, t, Signal::Current(1.0), at("cur", k));
            let enc = Signal::Encoder {
                position: 0.0,
                velocity: 0.0,
            };
            a.push(k, t, enc, at("enc", k));
        }
        a.finish();
        let ev = drain(&mut a);
        let frames = ev.iter().filter(|e| matches!(e, Event::Frame(_))).count();
        assert_eq!(frames, 100);
        assert_eq!(gaps_of(&ev), vec![(100, far - 1)]);
        assert_eq!(a.counts().quarantined, 3);
    }

    /// A forged burst a few hundred samples ahead (within what reassembly bridges) is
    /// quarantined too, and costs no genuine frame; its values are never replayed.
    #[test]
    fn a_forged_burst_near_ahead_costs_nothing() {
        let mut a = FrameAssembler::new(64);
        let mut frames = Vec::new();
        for k in 0..1000u64 {
            let t = k * 1_000_000;
            a.push(k, t, Signal::Current(1.0), at("cur", 2 * k));
            if k == 400 {
                for j in 0..20 {
                    a.push(k + 300 + j, t, Signal::Current(9.0), at("cur", 5000 + j));
                }
            }
            let enc = Signal::Encoder {
                position: 0.0,
                velocity: 0.0,
            };
            a.push(k, t, enc, at("enc", 2 * k + 1));
            while let Some(e) = a.pop() {
                if let Event::Frame(f) = e {
                    frames.push((f.index, f.current));
                }
            }
        }
        a.finish();
        while let Some(e) = a.pop() {
            if let Event::Frame(f) = e {
                frames.push((f.index, f.current));
            }
        }
        assert_eq!(frames.len(), 1000);
        assert!(frames
            .iter()
            .enumerate()
            .all(|(k, &(i, c))| i == k as u64 && c == 1.0));
        let c = a.counts();
        assert_eq!((c.quarantined, c.late, c.framed), (20, 0, 2000));
    }

    /// Two different records for one channel and index: the one whose time the other
    /// channels stamp is used; when nothing tells them apart, the sample is a gap. Either
    /// way an issue names both records.
    #[test]
    fn conflicting_records_are_decided_by_the_other_channels_or_left_out() {
        let mut a = FrameAssembler::new(8);
        for k in 0..30u64 {
            let t = k * 1000;
            a.push(k, t, Signal::Current(1.0), at("cur", 10 * k));
            match k {
                // A forged copy with another time stamp: the encoder's time refutes it.
                10 => a.push(k, t + 7, Signal::Current(5.0), at("cur", 10 * k + 1)),
                // A forged copy with the same stamp: nothing tells which is the rig's.
                20 => a.push(k, t, Signal::Current(5.0), at("cur", 10 * k + 1)),
                _ => {}
            }
            let enc = Signal::Encoder {
                position: 0.0,
                velocity: 0.0,
            };
            a.push(k, t, enc, at("enc", 10 * k + 2));
            // The forger's copy first, the rig's second: the rig's is used.
            if k == 25 {
                a.push(26, 26_000 + 3, Signal::Current(5.0), at("cur", 999));
            }
        }
        a.finish();
        let ev = drain(&mut a);
        let frames: Vec<(u64, f64)> = ev
            .iter()
            .filter_map(|e| match e {
                Event::Frame(f) => Some((f.index, f.current)),
                _ => None,
            })
            .collect();
        assert_eq!(frames.len(), 29, "{ev:?}");
        assert!(frames.iter().all(|&(_, c)| c == 1.0), "{frames:?}");
        assert_eq!(gaps_of(&ev), vec![(20, 20)]);
        let text: Vec<String> = ev
            .iter()
            .filter_map(|e| match e {
                Event::Issue(i @ Issue::Conflict { .. }) => Some(i.to_string()),
                _ => None,
            })
            .collect();
        assert_eq!(text.len(), 3, "{text:?}");
        assert!(
            text[0]
                .contains("sample 10 on channel cur: records 100 and 101 differ; record 100 used"),
            "{text:?}"
        );
        assert!(
            text[1]
                .contains("sample 20 on channel cur: records 200 and 201 differ and nothing tells"),
            "{text:?}"
        );
        assert!(
            text[2]
                .contains("sample 26 on channel cur: records 999 and 260 differ; record 260 used"),
            "{text:?}"
        );
        let c = a.counts();
        assert_eq!(c.conflicts, 3);
        assert_eq!(c.records, c.framed + c.incomplete + c.conflicts);
    }

    /// A rig restart releases the old run and takes the new one afresh: numbered from 0
    /// again, its samples are neither duplicates nor late.
    #[test]
    fn a_restart_starts_the_index_sequence_afresh() {
        let mut a = FrameAssembler::new(8);
        assert!(
            !a.restart(|| at("events", 0)),
            "a run's own start is no restart"
        );
        for k in 0..50 {
            push_both(&mut a, k);
        }
        assert!(a.restart(|| at("events", 100)));
        for k in 0..50 {
            push_both(&mut a, k);
        }
        a.finish();
        let ev = drain(&mut a);
        let frames = ev.iter().filter(|e| matches!(e, Event::Frame(_))).count();
        assert_eq!(frames, 100);
        let restart = ev
            .iter()
            .position(|e| matches!(e, Event::Issue(Issue::Restart { .. })))
            .unwrap();
        assert_eq!(
            restart, 50,
            "the restart comes after the first run's frames"
        );
        let c = a.counts();
        assert_eq!((c.late, c.duplicates, c.restarts), (0, 0, 1));
    }
}
