//! Which sample indices the recorder believes: a plausibility window around the last index
//! accepted on a channel, and the live per-channel counters.
//!
//! Indices come from the wire: a peer may send 0, 2^63 or `u64::MAX`. A sample more than
//! `max_jump` indices ahead of the last accepted one (or behind it, without a rig `start`
//! event announcing a new run) is not put on the sample channel: the recorder quarantines
//! it and counts it. A rig that really jumped (a restart whose `start` event was lost, a
//! link that dropped more than `max_jump` samples) is re-anchored after [`RESYNC_RUN`]
//! consecutive in-sequence samples at the new position; the ones before are counted as
//! quarantined. Every count saturates; nothing here can overflow.

/// Default plausibility window (samples): about 17 minutes at 1 kHz, far beyond any genuine
/// gap, far below the 2^63 of a forged index.
pub const DEFAULT_MAX_JUMP: u64 = 1_000_000;

/// Consecutive in-sequence implausible samples (`k, k+1, …`) after which the window
/// re-anchors at them.
pub const RESYNC_RUN: u64 = 16;

/// What [`IndexWindow::judge`] decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Plausible: write it.
    Accept,
    /// Plausible after [`RESYNC_RUN`] in-sequence samples at a far position: write it, the
    /// window moved there.
    Resync,
    /// More than `max_jump` ahead.
    Ahead,
    /// More than `max_jump` behind (or behind the announced start of the run).
    Behind,
}

impl Verdict {
    /// Whether the sample goes on its channel.
    pub fn accepted(self) -> bool {
        matches!(self, Verdict::Accept | Verdict::Resync)
    }

    /// The quarantine reason of a refused sample.
    pub fn reason(self) -> &'static str {
        match self {
            Verdict::Accept | Verdict::Resync => "accepted",
            Verdict::Ahead => "index-ahead",
            Verdict::Behind => "index-behind",
        }
    }
}

/// Where a channel with no accepted index yet in this run expects its first one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Anchor {
    /// The rig's `start` event announced this first index: `[s, s + max_jump]`.
    Start(u64),
    /// Another channel of the rig is at this index: within `max_jump` of it.
    Near(u64),
}

/// The plausibility window of one channel.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct IndexWindow {
    last: Option<u64>,
    /// In-sequence implausible samples: (next index expected, run length).
    resync: Option<(u64, u64)>,
    /// Re-anchorings so far.
    pub resyncs: u64,
}

fn near(index: u64, at: u64, max_jump: u64) -> Verdict {
    if index > at.saturating_add(max_jump) {
        Verdict::Ahead
    } else if index < at.saturating_sub(max_jump) {
        Verdict::Behind
    } else {
        Verdict::Accept
    }
}

impl IndexWindow {
    /// The last accepted index (this run).
    pub fn last(&self) -> Option<u64> {
        self.last
    }

    /// A new run: forget the last index.
    pub fn reset(&mut self) {
        self.last = None;
        self.resync = None;
    }

    /// Judge `index`; `anchor` is used while the channel has no accepted index in this run.
    pub fn judge(&mut self, index: u64, anchor: Option<Anchor>, max_jump: u64) -> Verdict {
        let verdict = match (self.last, anchor) {
            (Some(l), _) => near(index, l, max_jump),
            (None, Some(Anchor::Start(s))) => {
                if index < s {
                    Verdict::Behind
                } else if index - s > max_jump {
                    Verdict::Ahead
                } else {
                    Verdict::Accept
                }
            }
            (None, Some(Anchor::Near(h))) => near(index, h, max_jump),
            (None, None) => Verdict::Accept,
        };
        if verdict.accepted() {
            self.resync = None;
            self.last = Some(index);
            return verdict;
        }
        let len = match self.resync {
            Some((next, len)) if next == index => len.saturating_add(1),
            _ => 1,
        };
        if len >= RESYNC_RUN {
            self.resync = None;
            self.last = Some(index);
            self.resyncs = self.resyncs.saturating_add(1);
            return Verdict::Resync;
        }
        // At u64::MAX no next index exists: the run cannot continue.
        self.resync = index.checked_add(1).map(|next| (next, len));
        verdict
    }
}

/// Live counters of one channel, as messages arrive (the authoritative gap report is the
/// log layer's, at close).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ChannelCounters {
    /// Messages accepted and written.
    pub messages: u64,
    /// Payload bytes written.
    pub bytes: u64,
    /// First and last sample index written.
    pub first_index: Option<u64>,
    pub last_index: Option<u64>,
    /// Indices skipped (`index > last + 1` adds `index − last − 1`), saturating.
    pub missing: u64,
    /// Messages whose index was not above the last one (repeats, or a rig that restarted
    /// its numbering).
    pub repeated: u64,
    /// Messages kept off the channel (unreadable, undecodable, implausible).
    pub quarantined: u64,
}

impl ChannelCounters {
    /// A message written on the channel.
    pub fn observe(&mut self, index: u64, bytes: usize, track_gaps: bool) {
        self.messages = self.messages.saturating_add(1);
        self.bytes = self
            .bytes
            .saturating_add(u64::try_from(bytes).unwrap_or(u64::MAX));
        if self.first_index.is_none() {
            self.first_index = Some(index);
        }
        if track_gaps {
            if let Some(last) = self.last_index {
                match last.checked_add(1) {
                    Some(next) if index > next => {
                        self.missing = self.missing.saturating_add(index - next);
                    }
                    Some(next) if index == next => {}
                    _ => self.repeated = self.repeated.saturating_add(1),
                }
            }
        }
        self.last_index = Some(index);
    }

    /// A message kept off the channel.
    pub fn quarantine(&mut self) {
        self.quarantined = self.quarantined.saturating_add(1);
    }

    /// Messages received on the channel: written + quarantined.
    pub fn received(&self) -> u64 {
        self.messages.saturating_add(self.quarantined)
    }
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

    #[test]
    fn counters_at_the_end_of_u64_do_not_overflow() {
        let mut c = ChannelCounters::default();
        for i in [0, u64::MAX, u64::MAX, 0, u64::MAX - 1, u64::MAX] {
            c.observe(i, 10, true);
        }
        // MAX − 1 skipped, then MAX − 2 more: saturated, not wrapped.
        assert_eq!(c.missing, u64::MAX);
        assert_eq!(c.repeated, 2);
    }

    #[test]
    fn the_window_quarantines_far_jumps_and_resyncs_on_a_run() {
        let mut w = IndexWindow::default();
        assert_eq!(w.judge(100, None, 1000), Verdict::Accept);
        assert_eq!(w.judge(1 << 63, None, 1000), Verdict::Ahead);
        assert_eq!(w.judge(u64::MAX, None, 1000), Verdict::Ahead);
        assert_eq!(w.judge(101, None, 1000), Verdict::Accept);
        assert_eq!(w.judge(1101, None, 1000), Verdict::Accept);
        assert_eq!(w.judge(0, None, 1000), Verdict::Behind);
        // A genuine far jump: re-anchored after RESYNC_RUN in-sequence samples.
        let far = 10_000_000;
        for k in 0..RESYNC_RUN - 1 {
            assert_eq!(w.judge(far + k, None, 1000), Verdict::Ahead);
        }
        assert_eq!(w.judge(far + RESYNC_RUN - 1, None, 1000), Verdict::Resync);
        assert_eq!(w.judge(far + RESYNC_RUN, None, 1000), Verdict::Accept);
        // Anchored at the run's announced start.
        let mut w = IndexWindow::default();
        assert_eq!(w.judge(4, Some(Anchor::Start(5)), 1000), Verdict::Behind);
        assert_eq!(w.judge(2000, Some(Anchor::Start(5)), 1000), Verdict::Ahead);
        assert_eq!(w.judge(5, Some(Anchor::Start(5)), 1000), Verdict::Accept);
        let mut w = IndexWindow::default();
        assert_eq!(
            w.judge(u64::MAX, Some(Anchor::Near(7)), 1000),
            Verdict::Ahead
        );
        // u64::MAX repeated never re-anchors by overflowing.
        for _ in 0..100 {
            assert_eq!(
                w.judge(u64::MAX, Some(Anchor::Near(7)), 1000),
                Verdict::Ahead
            );
        }
    }
}
