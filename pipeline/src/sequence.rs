//! Which received samples continue a sender's own sequence, for the loops that cannot hold
//! a sample back: the UDP bridge (a real-time target's datagrams) and the closed loops that
//! answer each sample at once (an experiment over zenoh). What may be held and decided
//! later is judged by [`crate::gate::SampleGate`] instead.
//!
//! A sender publishes one sample per period, its index one more than the last. Samples can
//! be lost (a gap) or reordered (a skipped index that arrives after later ones); one can
//! also be forged by anyone who can reach the receiver. [`TargetSequence`] decides which
//! samples continue the sender's sequence so that no forged one, however many, makes the
//! receiver refuse a genuine one:
//!
//! - **The window follows time, not datagrams.** An index `i` is plausible after the last
//!   accepted index `k` (received at `t_k`) when `k < i ≤ k + 1 + SLACK + ⌈1.5 (t − t_k) / Ts⌉`,
//!   capped at `max_jump`: a target that lost `n` datagrams sent the next one `≈ (n + 1)·Ts`
//!   later, so a genuine gap always fits, while a datagram far ahead of what the elapsed time
//!   allows is refused as [`Judgement::Ahead`] and moves nothing. A flood of them moves
//!   nothing either: only accepted datagrams advance the window.
//! - **Skipped indexes are remembered.** One that arrives later is [`Judgement::Late`]
//!   (refused: the samples after it were published already) and is not counted as lost.
//! - **A stream that keeps coming is followed.** The receiver's clock is its own: a stall
//!   (a loaded machine, a queue) delivers late records in a burst, and when records were
//!   also lost in it, the genuine ones after the gap can look further ahead than the
//!   elapsed time allows. A run of [`FOLLOW_RUN`] consecutive indexes, each refused as
//!   ahead with no record accepted in between, over at least [`FOLLOW_PERIODS`] sample
//!   periods of arrival time, is the sender's stream: it is accepted from there on
//!   (still within `max_jump`). A forged record, or a flood of them beside the genuine
//!   stream, never forms such a run: every genuine record accepted in between breaks it.
//! - **Repeats are told apart from conflicts.** A recent index that arrives again with the
//!   same bytes is a [`Judgement::Duplicate`]; with other bytes, a [`Judgement::Conflict`]
//!   (a forger or a second sender: the first one is kept).
//!
//! Pure and deterministic: the arrival time is passed in (ns of the receiver's monotonic
//! clock).

use std::collections::VecDeque;

/// How many indexes beyond what the elapsed time allows are still plausible (a target's
/// send jitter, a reordered pair).
pub const SLACK: u64 = 4;

/// Consecutive indexes refused as ahead, with none accepted in between, after which the
/// run is followed as the sender's stream.
pub const FOLLOW_RUN: u64 = 16;

/// The least arrival-time span of such a run, in sample periods.
pub const FOLLOW_PERIODS: u64 = 8;

/// How many recent indexes are remembered (skipped ones, and the digests of published ones).
const RECENT: usize = 4096;

/// What became of one datagram's index.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Judgement {
    /// Continues the sequence; `gap` indexes were skipped before it.
    Accept { gap: u64 },
    /// A skipped index that arrived after later ones.
    Late,
    /// An index already accepted, with the same bytes.
    Duplicate,
    /// An index already accepted, with different bytes.
    Conflict,
    /// Further ahead than the time since the last accepted datagram allows.
    Ahead,
    /// An index already accepted, too old to tell a repeat from a conflict.
    Behind,
}

/// The target's sample sequence as the bridge has accepted it (see the module doc).
#[derive(Debug)]
pub struct TargetSequence {
    ts_ns: u64,
    max_jump: u64,
    last: Option<(u64, u64)>,
    skipped: VecDeque<u64>,
    /// `(index, digest)` of recently accepted datagrams, by `index % RECENT`.
    digests: Vec<Option<(u64, u64)>>,
    /// The run of consecutive indexes refused as ahead since the last accepted one:
    /// `(last index, records, arrival of the first)`.
    ahead_run: Option<(u64, u64, u64)>,
}

impl TargetSequence {
    /// A sequence sampled every `ts_ns` nanoseconds, never jumping more than `max_jump`.
    pub fn new(ts_ns: u64, max_jump: u64) -> Self {
        Self {
            ts_ns: ts_ns.max(1),
            max_jump,
            last: None,
            skipped: VecDeque::with_capacity(RECENT),
            digests: vec![None; RECENT],
            ahead_run: None,
        }
    }

    /// The last accepted index.
    pub fn last(&self) -> Option<u64> {
        self.last.map(|(i, _)| i)
    }

    /// How far ahead of the last accepted index a datagram arriving at `at_ns` may be.
    pub fn allowed_ahead(&self, at_ns: u64) -> u64 {
        let Some((_, t)) = self.last else {
            return u64::MAX;
        };
        let elapsed = u128::from(at_ns.saturating_sub(t));
        let by_time = (elapsed * 3).div_ceil(2 * u128::from(self.ts_ns));
        let by_time = u64::try_from(by_time).unwrap_or(u64::MAX);
        by_time.saturating_add(1 + SLACK).min(self.max_jump.max(1))
    }

    /// Judge the datagram carrying `index` (its bytes hashed to `digest`), received at
    /// `at_ns`; an accepted one becomes the last.
    pub fn judge(&mut self, index: u64, digest: u64, at_ns: u64) -> Judgement {
        let at = at_ns;
        let Some((last, _)) = self.last else {
            self.accept(index, digest, at);
            return Judgement::Accept { gap: 0 };
        };
        if index <= last {
            if let Some(pos) = self.skipped.iter().position(|&i| i == index) {
                self.skipped.remove(pos);
                // Remembered, so that another copy is a repeat of it.
                self.digests[slot(index)] = Some((index, digest));
                return Judgement::Late;
            }
            return match self.digests[slot(index)] {
                Some((i, d)) if i == index && d == digest => Judgement::Duplicate,
                Some((i, _)) if i == index => Judgement::Conflict,
                _ => Judgement::Behind,
            };
        }
        let ahead = index - last;
        if ahead > self.allowed_ahead(at) && !self.follows_run(index, ahead, at) {
            return Judgement::Ahead;
        }
        let gap = ahead - 1;
        // Remember at most the newest RECENT skipped indexes.
        let first_kept = index.saturating_sub(RECENT as u64).max(last + 1);
        for i in first_kept..index {
            if self.skipped.len() == RECENT {
                self.skipped.pop_front();
            }
            self.skipped.push_back(i);
        }
        self.accept(index, digest, at);
        Judgement::Accept { gap }
    }

    /// Whether `index`, further ahead than the elapsed time allows, completes a run of
    /// consecutive refused indexes long enough to be the sender's stream (the module doc);
    /// otherwise it extends or starts that run.
    fn follows_run(&mut self, index: u64, ahead: u64, at: u64) -> bool {
        if ahead > self.max_jump.max(1) {
            return false;
        }
        let run = match self.ahead_run {
            Some((i, n, first)) if i.checked_add(1) == Some(index) => (index, n + 1, first),
            _ => (index, 1, at),
        };
        self.ahead_run = Some(run);
        let span = at.saturating_sub(run.2);
        run.1 >= FOLLOW_RUN && span >= FOLLOW_PERIODS.saturating_mul(self.ts_ns)
    }

    fn accept(&mut self, index: u64, digest: u64, at: u64) {
        self.ahead_run = None;
        self.digests[slot(index)] = Some((index, digest));
        self.last = Some((index, at));
    }
}

fn slot(index: u64) -> usize {
    (index % RECENT as u64) as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    const TS: u64 = 1_000_000;

    fn ms(n: u64) -> u64 {
        n * 1_000_000
    }

    #[test]
    fn one_far_ahead_datagram_moves_nothing() {
        let t0 = 7_000_000_000u64;
        let mut s = TargetSequence::new(TS, 1000);
        for k in 0..10 {
            assert_eq!(s.judge(k, k, t0 + ms(k)), Judgement::Accept { gap: 0 });
        }
        // 999 ahead, 0.5 ms after sample 9: refused, the window stays.
        assert_eq!(
            s.judge(9 + 999, 1, t0 + ms(9) + ms(1) / 2),
            Judgement::Ahead
        );
        for k in 10..1000 {
            assert_eq!(s.judge(k, k, t0 + ms(k)), Judgement::Accept { gap: 0 });
            // A flood: one forged datagram 1000 ahead beside every genuine one.
            assert_eq!(s.judge(k + 1000, 7, t0 + ms(k)), Judgement::Ahead);
        }
        assert_eq!(s.last(), Some(999));
    }

    #[test]
    fn a_stream_after_a_stall_with_losses_is_followed() {
        let t0 = 7_000_000_000u64;
        let mut s = TargetSequence::new(TS, 1000);
        for k in 0..10 {
            s.judge(k, k, t0 + ms(k));
        }
        // 200 samples lost in a stall, then the stream arrives in a burst right after
        // sample 9 and goes on at its rate: refused until it has kept coming for
        // FOLLOW_RUN records and FOLLOW_PERIODS periods, then followed.
        let mut first_accepted = None;
        for (n, k) in (210..260u64).enumerate() {
            let at = t0 + ms(9) + 10_000 + if n < 5 { 0 } else { ms(n as u64 - 4) };
            if let Judgement::Accept { .. } = s.judge(k, k, at) {
                first_accepted.get_or_insert(k);
            }
        }
        let k = first_accepted.expect("the stream is followed");
        assert!(
            (210 + FOLLOW_RUN - 1..240).contains(&k),
            "followed from {k}"
        );
        assert_eq!(s.last(), Some(259));
    }

    #[test]
    fn a_genuine_gap_fits_the_time_it_took() {
        let t0 = 7_000_000_000u64;
        let mut s = TargetSequence::new(TS, 1000);
        s.judge(0, 0, t0);
        // 300 datagrams lost: the next arrives 301 ms later.
        assert_eq!(
            s.judge(301, 0, t0 + ms(301)),
            Judgement::Accept { gap: 300 }
        );
        // Beyond max_jump it is refused whatever the time.
        assert_eq!(s.judge(301 + 1001, 0, t0 + ms(5000)), Judgement::Ahead);
        // A reordered pair right away fits the slack.
        assert_eq!(s.judge(303, 0, t0 + ms(302)), Judgement::Accept { gap: 1 });
        assert_eq!(s.judge(302, 0, t0 + ms(302)), Judgement::Late);
        assert_eq!(s.judge(302, 0, t0 + ms(302)), Judgement::Duplicate);
        assert_eq!(s.judge(150, 0, t0 + ms(303)), Judgement::Late);
    }

    #[test]
    fn repeats_and_conflicts_are_told_apart() {
        let t0 = 7_000_000_000u64;
        let mut s = TargetSequence::new(TS, 1000);
        let a = crate::gate::digest(&[1, 2, 3]);
        let b = crate::gate::digest(&[1, 2, 4]);
        assert_ne!(a, b);
        s.judge(5, a, t0);
        assert_eq!(s.judge(5, a, t0), Judgement::Duplicate);
        assert_eq!(s.judge(5, b, t0), Judgement::Conflict);
        // Older than the digests remember: behind, neither.
        for k in 6..(6 + RECENT as u64) {
            s.judge(k, a, t0 + ms(k));
        }
        assert_eq!(s.judge(5, a, t0 + ms(10_000)), Judgement::Behind);
    }

    #[test]
    fn indexes_at_the_end_of_u64_do_not_overflow() {
        let t0 = 7_000_000_000u64;
        let mut s = TargetSequence::new(1, u64::MAX);
        s.judge(u64::MAX - 2, 0, t0);
        assert_eq!(
            s.judge(u64::MAX, 0, t0 + ms(1)),
            Judgement::Accept { gap: 1 }
        );
        assert_eq!(s.judge(u64::MAX, 0, t0 + ms(2)), Judgement::Duplicate);
        assert_eq!(s.judge(0, 0, t0 + ms(3)), Judgement::Behind);
    }
}
