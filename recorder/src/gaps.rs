//! Per-channel sample-index accounting: a sans-io state machine fed the sample indices of one
//! channel in arrival order.
//!
//! * In order (`k == next`): received.
//! * Ahead (`k > next`): the indices `[next, k−1]` are missing (one exact range).
//! * Behind (`k < next`) and inside a missing range: a late (out-of-order) arrival; the range
//!   shrinks or splits.
//! * Behind, not missing, and within [`GapTracker::restart_window`] of the newest index: a
//!   duplicate.
//! * Behind by more than the window, back to index 0 (with 0 already seen), or
//!   [`RESTART_RUN`] consecutive "duplicates" in sequence (`k, k+1, k+2`, the rig counting
//!   again from a lower index): the rig restarted; the duplicates of that run are
//!   re-counted as the new segment's samples. A new segment starts; a restarted rig counts from 0, so `[0, k−1]` of the new
//!   segment is missing if `k > 0`.
//!
//! The first segment's indices below its first arrival are not counted as missing (the
//! recorder may join a running rig), unless the tracker was built with
//! [`GapTracker::expecting_from`]. Everything is exact: ranges are inclusive `[first, last]`.
//!
//! The recorder also tells the tracker what the rig itself announced:
//! [`GapTracker::start_run`] (the rig's `start` event: the next arrival begins a new segment,
//! counted as a restart, not as duplicates, and indices from the announced first index on
//! are expected) and [`GapTracker::expect_last`] (the rig's `stop` event names its last
//! index: what did not arrive up to it is missing, the tail included). Every count saturates:
//! indices are whatever arrived, the ends of `u64` included.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Default [`GapTracker::restart_window`]: 10 s at 1 kHz.
pub const DEFAULT_RESTART_WINDOW: u64 = 10_000;

/// Consecutive in-sequence "duplicates" that are taken as a rig restart.
pub const RESTART_RUN: u64 = 3;

/// An inclusive range of sample indices `[first, last]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct IndexRange {
    pub first: u64,
    pub last: u64,
}

impl IndexRange {
    /// Number of indices in the range (saturating: `[0, u64::MAX]` counts `u64::MAX`).
    pub fn len(&self) -> u64 {
        self.last.saturating_sub(self.first).saturating_add(1)
    }

    /// Never true: a range holds at least one index.
    pub fn is_empty(&self) -> bool {
        false
    }
}

impl std::fmt::Display for IndexRange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.first == self.last {
            write!(f, "[{}]", self.first)
        } else {
            write!(f, "[{}, {}]", self.first, self.last)
        }
    }
}

/// What one [`GapTracker::observe`] call found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Observation {
    /// The expected next index (or the first one).
    InOrder,
    /// Ahead of the expected index: this range is now missing.
    Gap(IndexRange),
    /// A late arrival that filled (part of) a missing range.
    Late,
    /// An index already received.
    Duplicate,
    /// The rig restarted: a new segment begins at this index; `previous_last` was the
    /// highest index of the previous segment.
    Restart { previous_last: u64 },
}

/// One run of the rig between restarts, as the recorder saw it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SegmentGaps {
    /// Arrival number (0-based, over the channel) of the segment's first sample.
    pub first_arrival: u64,
    /// The first index received in the segment.
    pub first_index: u64,
    /// The highest index received in the segment.
    pub last_index: u64,
    /// Distinct indices received.
    pub received: u64,
    /// Indices still missing, as exact ranges in increasing order.
    pub missing: Vec<IndexRange>,
}

/// The gap report of one channel.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ChannelGaps {
    /// Samples fed to the tracker (every arrival, duplicates included).
    pub arrivals: u64,
    /// Distinct indices received, over all segments.
    pub received: u64,
    /// Arrivals of an index already received.
    pub duplicates: u64,
    /// Late arrivals that filled a gap.
    pub out_of_order: u64,
    /// Indices missing, over all segments.
    pub missing: u64,
    /// Rig restarts seen (segments − 1).
    pub restarts: u64,
    /// Messages kept off this channel by the recorder (unreadable, undecodable or
    /// implausible; filled in by the writer, by reason in its summary).
    #[serde(default)]
    pub quarantined: u64,
    /// Every segment, in order.
    pub segments: Vec<SegmentGaps>,
}

impl ChannelGaps {
    /// No missing index, no duplicate, no restart.
    pub fn is_clean(&self) -> bool {
        self.missing == 0 && self.duplicates == 0 && self.restarts == 0
    }

    /// Every missing range with its segment number.
    pub fn missing_ranges(&self) -> impl Iterator<Item = (usize, IndexRange)> + '_ {
        self.segments
            .iter()
            .enumerate()
            .flat_map(|(s, seg)| seg.missing.iter().map(move |r| (s, *r)))
    }
}

#[derive(Debug, Clone)]
struct Segment {
    first_arrival: u64,
    first_index: u64,
    /// Highest index seen + 1.
    next: u64,
    received: u64,
    /// Missing ranges keyed by first index → last index.
    missing: BTreeMap<u64, u64>,
    /// The last index the rig announced for this run (its `stop` event): indices after the
    /// highest received, up to this one, are missing.
    expected_last: Option<u64>,
}

impl Segment {
    fn new(first_arrival: u64, index: u64, leading_from: Option<u64>) -> Self {
        let mut missing = BTreeMap::new();
        if let Some(from) = leading_from {
            if index > from {
                missing.insert(from, index - 1);
            }
        }
        Self {
            first_arrival,
            first_index: leading_from.map_or(index, |f| f.min(index)),
            next: index.saturating_add(1),
            received: 1,
            missing,
            expected_last: None,
        }
    }

    /// A segment announced (the rig's `start` event at `first`) in which nothing arrived.
    fn empty(first_arrival: u64, first: u64) -> Self {
        Self {
            first_arrival,
            first_index: first,
            next: first,
            received: 0,
            missing: BTreeMap::new(),
            expected_last: None,
        }
    }

    /// The tail `[next, expected_last]` that the rig announced and that did not arrive.
    fn tail(&self) -> Option<IndexRange> {
        let last = self.expected_last?;
        // `next` saturates at u64::MAX: then u64::MAX itself was received.
        if self.received > 0 && self.next == u64::MAX {
            return None;
        }
        (last >= self.next).then_some(IndexRange {
            first: self.next,
            last,
        })
    }

    fn missing_count(&self) -> u64 {
        // Saturating: a range may span all of u64 (indexes are whatever arrived).
        self.missing
            .iter()
            .map(|(f, l)| l.saturating_sub(*f).saturating_add(1))
            .chain(self.tail().map(|r| r.len()))
            .fold(0, u64::saturating_add)
    }

    /// Remove `index` from the missing ranges; true if it was missing.
    fn fill(&mut self, index: u64) -> bool {
        let Some((&first, &last)) = self.missing.range(..=index).next_back() else {
            return false;
        };
        if index > last {
            return false;
        }
        self.missing.remove(&first);
        if first < index {
            self.missing.insert(first, index - 1);
        }
        if index < last {
            self.missing.insert(index + 1, last);
        }
        true
    }

    fn report(&self) -> SegmentGaps {
        SegmentGaps {
            first_arrival: self.first_arrival,
            first_index: self.first_index,
            last_index: if self.received == 0 {
                self.first_index
            } else {
                self.next.saturating_sub(1)
            },
            received: self.received,
            missing: self
                .missing
                .iter()
                .map(|(&first, &last)| IndexRange { first, last })
                .chain(self.tail())
                .collect(),
        }
    }
}

/// Sample-index accounting of one channel (see the module doc).
#[derive(Debug, Clone)]
pub struct GapTracker {
    restart_window: u64,
    expect_first: Option<u64>,
    arrivals: u64,
    duplicates: u64,
    out_of_order: u64,
    segments: Vec<Segment>,
    sparse: bool,
    /// A run of in-sequence duplicates: (first index, next index, first arrival, length).
    dup_run: Option<(u64, u64, u64, u64)>,
    /// A run announced by the rig ([`GapTracker::start_run`]) whose first sample has not
    /// arrived yet: `Some(first index announced)`, or `Some(None)` when none was.
    pending_run: Option<Option<u64>>,
}

impl Default for GapTracker {
    fn default() -> Self {
        Self::new()
    }
}

impl GapTracker {
    /// A tracker that takes the first index it sees as the start (the recorder joined a
    /// running rig).
    pub fn new() -> Self {
        Self {
            restart_window: DEFAULT_RESTART_WINDOW,
            expect_first: None,
            arrivals: 0,
            duplicates: 0,
            out_of_order: 0,
            segments: Vec::new(),
            sparse: false,
            dup_run: None,
            pending_run: None,
        }
    }

    /// A tracker that expects the first segment to start at `first` (indices below the first
    /// arrival, from `first` on, count as missing).
    pub fn expecting_from(first: u64) -> Self {
        Self {
            expect_first: Some(first),
            ..Self::new()
        }
    }

    /// A tracker for a sparse channel (events): indices only increase, skipped indices are
    /// not missing; duplicates, late arrivals and restarts are still counted.
    pub fn sparse() -> Self {
        Self {
            sparse: true,
            ..Self::new()
        }
    }

    /// How far behind the newest index an arrival may be and still count as a duplicate
    /// rather than a rig restart.
    pub fn with_restart_window(mut self, window: u64) -> Self {
        self.restart_window = window;
        self
    }

    /// The restart window.
    pub fn restart_window(&self) -> u64 {
        self.restart_window
    }

    /// The rig announced a new run (its `start` event), numbered from `first` when the
    /// announcement says so: the next arrival begins a new segment (a restart, never
    /// duplicates), and indices from `first` up to it are missing (the recorder missed the
    /// head of the run). On a sparse channel `first` is not used for missing indices.
    pub fn start_run(&mut self, first: Option<u64>) {
        self.dup_run = None;
        // An announced run in which nothing arrived yet: keep it as an empty segment if it
        // was given an expected last index, else the newer announcement replaces it.
        self.pending_run = Some(first);
    }

    /// The rig announced the last index of its current run (its `stop` event): the indices
    /// after the highest received, up to `last`, are missing (a later arrival still fills
    /// them). A run announced with [`GapTracker::start_run`] in which nothing arrived is
    /// then missing from its first index to `last`. Ignored on sparse channels.
    pub fn expect_last(&mut self, last: u64) {
        if self.sparse {
            return;
        }
        if let Some(first) = self.pending_run {
            let first = first.or(if self.segments.is_empty() {
                self.expect_first
            } else {
                None
            });
            let Some(first) = first else {
                // Nothing says where the run began: nothing can be counted.
                return;
            };
            self.pending_run = None;
            self.segments.push(Segment::empty(self.arrivals, first));
        } else if self.segments.is_empty() {
            let Some(first) = self.expect_first else {
                return;
            };
            self.segments.push(Segment::empty(self.arrivals, first));
        }
        if let Some(seg) = self.segments.last_mut() {
            seg.expected_last = Some(seg.expected_last.map_or(last, |l| l.max(last)));
        }
    }

    /// Feed the next arrival's sample index.
    pub fn observe(&mut self, index: u64) -> Observation {
        let arrival = self.arrivals;
        self.arrivals = self.arrivals.saturating_add(1);
        let window = self.restart_window;
        let dup_run = self.dup_run.take();
        if let Some(first) = self.pending_run.take() {
            let lead = if self.sparse {
                None
            } else if self.segments.is_empty() {
                first.or(self.expect_first)
            } else {
                first
            };
            let previous_last = self.last_index();
            self.segments.push(Segment::new(arrival, index, lead));
            return match previous_last {
                Some(previous_last) => Observation::Restart { previous_last },
                None => Observation::InOrder,
            };
        }
        let Some(seg) = self.segments.last_mut() else {
            self.segments
                .push(Segment::new(arrival, index, self.expect_first));
            return Observation::InOrder;
        };
        if seg.received == 0 {
            // An announced run's first arrival (see `expect_last`).
            let from = seg.next;
            if index > from {
                seg.missing.insert(from, index - 1);
            }
            seg.first_index = from.min(index);
            seg.next = index.saturating_add(1);
            seg.received = 1;
            return Observation::InOrder;
        }
        if index == seg.next {
            seg.next = seg.next.saturating_add(1);
            seg.received += 1;
            return Observation::InOrder;
        }
        if index > seg.next {
            let range = IndexRange {
                first: seg.next,
                last: index - 1,
            };
            seg.next = index.saturating_add(1);
            seg.received += 1;
            if self.sparse {
                return Observation::InOrder;
            }
            seg.missing.insert(range.first, range.last);
            return Observation::Gap(range);
        }
        // Behind the newest index.
        if seg.fill(index) {
            seg.received += 1;
            self.out_of_order += 1;
            return Observation::Late;
        }
        let newest = seg.next - 1;
        let restarted = newest - index > window
            || (index == 0 && newest > 0 && seg.first_index == 0)
            || index < seg.first_index;
        if !restarted {
            let run = match dup_run {
                Some((first, next, at, len)) if next == index => {
                    (first, index.saturating_add(1), at, len + 1)
                }
                _ => (index, index.saturating_add(1), arrival, 1),
            };
            if run.3 < RESTART_RUN {
                self.duplicates += 1;
                self.dup_run = Some(run);
                return Observation::Duplicate;
            }
            // The run was a restarted rig counting again: re-count its earlier samples.
            let (first, next, at, len) = run;
            self.duplicates = self.duplicates.saturating_sub(len - 1);
            let mut seg = Segment::new(at, first, (!self.sparse).then_some(0));
            seg.next = next;
            seg.received = len;
            self.segments.push(seg);
            return Observation::Restart {
                previous_last: newest,
            };
        }
        // A restarted rig counts from 0.
        let lead = (!self.sparse).then_some(0);
        self.segments.push(Segment::new(arrival, index, lead));
        Observation::Restart {
            previous_last: newest,
        }
    }

    /// Arrivals so far.
    pub fn arrivals(&self) -> u64 {
        self.arrivals
    }

    /// The highest index received in the current segment.
    pub fn last_index(&self) -> Option<u64> {
        self.segments
            .iter()
            .rev()
            .find(|s| s.received > 0)
            .map(|s| s.next.saturating_sub(1))
    }

    /// The report so far.
    pub fn report(&self) -> ChannelGaps {
        let segments: Vec<SegmentGaps> = self.segments.iter().map(Segment::report).collect();
        ChannelGaps {
            arrivals: self.arrivals,
            received: self
                .segments
                .iter()
                .map(|s| s.received)
                .fold(0, u64::saturating_add),
            duplicates: self.duplicates,
            out_of_order: self.out_of_order,
            missing: self
                .segments
                .iter()
                .map(Segment::missing_count)
                .fold(0, u64::saturating_add),
            restarts: self.segments.len().saturating_sub(1) as u64,
            quarantined: 0,
            segments,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feed(t: &mut GapTracker, seq: impl IntoIterator<Item = u64>) -> Vec<Observation> {
        seq.into_iter().map(|k| t.observe(k)).collect()
    }

    fn r(first: u64, last: u64) -> IndexRange {
        IndexRange { first, last }
    }

    #[test]
    fn in_order_is_clean() {
        let mut t = GapTracker::new();
        feed(&mut t, 0..1000);
        let g = t.report();
        assert!(g.is_clean());
        assert_eq!((g.arrivals, g.received, g.missing), (1000, 1000, 0));
        assert_eq!(g.segments.len(), 1);
        assert_eq!(
            (g.segments[0].first_index, g.segments[0].last_index),
            (0, 999)
        );
    }

    #[test]
    fn missing_ranges_are_exact_and_late_arrivals_split_them() {
        let mut t = GapTracker::new();
        let obs = feed(&mut t, [0, 1, 2, 6, 7, 10, 4, 11]);
        assert_eq!(obs[3], Observation::Gap(r(3, 5)));
        assert_eq!(obs[5], Observation::Gap(r(8, 9)));
        assert_eq!(obs[6], Observation::Late);
        let g = t.report();
        assert_eq!(g.segments[0].missing, vec![r(3, 3), r(5, 5), r(8, 9)]);
        assert_eq!((g.missing, g.out_of_order, g.received), (4, 1, 8));
        // Fill the edges of a range.
        feed(&mut t, [8, 9, 3]);
        let g = t.report();
        assert_eq!(g.segments[0].missing, vec![r(5, 5)]);
        assert_eq!(g.missing, 1);
        assert_eq!(g.missing_ranges().collect::<Vec<_>>(), vec![(0, r(5, 5))]);
    }

    #[test]
    fn duplicates_are_counted_not_received() {
        let mut t = GapTracker::new();
        let obs = feed(&mut t, [0, 1, 2, 2, 3, 1, 4]);
        assert_eq!(obs[3], Observation::Duplicate);
        assert_eq!(obs[5], Observation::Duplicate);
        let g = t.report();
        assert_eq!(
            (g.arrivals, g.received, g.duplicates, g.missing),
            (7, 5, 2, 0)
        );
        assert!(!g.is_clean());
    }

    #[test]
    fn restart_to_zero_starts_a_segment() {
        let mut t = GapTracker::new();
        feed(&mut t, 0..500);
        assert_eq!(t.observe(0), Observation::Restart { previous_last: 499 });
        feed(&mut t, 1..300);
        let g = t.report();
        assert_eq!(g.restarts, 1);
        assert_eq!(g.segments.len(), 2);
        assert_eq!(
            (
                g.segments[1].first_arrival,
                g.segments[1].first_index,
                g.segments[1].last_index
            ),
            (500, 0, 299)
        );
        assert_eq!((g.received, g.duplicates, g.missing), (800, 0, 0));
    }

    #[test]
    fn restart_that_lost_its_first_samples_names_the_range() {
        // Recorder joined a running rig at 5000; the rig restarts, samples 0..=6 are lost.
        let mut t = GapTracker::new();
        feed(&mut t, 5000..5400);
        assert!(matches!(
            t.observe(7),
            Observation::Restart {
                previous_last: 5399
            }
        ));
        feed(&mut t, 8..100);
        let g = t.report();
        assert_eq!(g.segments[0].missing, vec![]);
        assert_eq!(g.segments[1].missing, vec![r(0, 6)]);
        assert_eq!((g.missing, g.restarts, g.duplicates), (7, 1, 0));

        // Short first run (within the window): three in-sequence "duplicates" are a restart.
        let mut t = GapTracker::new();
        feed(&mut t, 0..300);
        let obs = feed(&mut t, [5, 6, 7, 8]);
        assert_eq!(obs[0], Observation::Duplicate);
        assert_eq!(obs[2], Observation::Restart { previous_last: 299 });
        assert_eq!(obs[3], Observation::InOrder);
        let g = t.report();
        assert_eq!(g.duplicates, 0);
        assert_eq!(g.segments[1].first_index, 0);
        assert_eq!(g.segments[1].first_arrival, 300);
        assert_eq!(g.segments[1].missing, vec![r(0, 4)]);
        assert_eq!(g.segments[1].received, 4);
        assert_eq!(g.received, 304);
    }

    #[test]
    fn far_jump_back_is_a_restart_and_expecting_from_counts_the_lead() {
        let mut t = GapTracker::new().with_restart_window(100);
        feed(&mut t, 0..1000);
        assert!(matches!(t.observe(500), Observation::Restart { .. }));
        assert_eq!(t.report().segments[1].missing, vec![r(0, 499)]);

        let mut t = GapTracker::expecting_from(0);
        feed(&mut t, 3..10);
        let g = t.report();
        assert_eq!(g.segments[0].missing, vec![r(0, 2)]);
        assert_eq!(g.segments[0].first_index, 0);
        assert_eq!(t.observe(1), Observation::Late);
    }

    #[test]
    fn sparse_channels_have_no_gaps() {
        let mut t = GapTracker::sparse();
        feed(&mut t, [0, 1000, 2000, 2000]);
        let g = t.report();
        assert_eq!((g.missing, g.duplicates, g.received), (0, 1, 3));
        assert_eq!(
            t.observe(0),
            Observation::Restart {
                previous_last: 2000
            }
        );
    }

    #[test]
    fn report_is_json() {
        let mut t = GapTracker::new();
        feed(&mut t, [0, 2, 2]);
        let json = serde_json::to_string(&t.report()).expect("json");
        let back: ChannelGaps = serde_json::from_str(&json).expect("parse");
        assert_eq!(back, t.report());
        assert!(
            json.contains("\"missing\":[{\"first\":1,\"last\":1}]"),
            "{json}"
        );
    }

    #[test]
    fn indexes_at_the_end_of_u64_saturate_instead_of_overflowing() {
        // Indexes are whatever a rig (or a damaged log) sends: the largest ones too.
        let mut t = GapTracker::new();
        feed(&mut t, [0, u64::MAX, u64::MAX, u64::MAX - 1]);
        let g = t.report();
        // 1..=MAX-1 went missing, MAX-1 then arrived late: 1..=MAX-2 still missing.
        assert_eq!(g.segments[0].missing, vec![r(1, u64::MAX - 2)]);
        assert_eq!(g.missing, u64::MAX - 2);
        assert_eq!((g.received, g.out_of_order), (4, 1));
        // A range over all of u64 counts as u64::MAX (saturated), not a wrapped 0.
        let mut t = GapTracker::expecting_from(0);
        feed(&mut t, [u64::MAX]);
        assert_eq!(t.report().missing, u64::MAX);
        let mut t = GapTracker::new();
        feed(&mut t, [0, u64::MAX, 5, u64::MAX]);
        // 1..=4 and 6..=MAX-1.
        assert_eq!(t.report().missing, 4 + (u64::MAX - 6));
    }
}
