//! Which received samples belong to the rig's own stream: one gate for every reader of
//! sample indexes (the recorder's channels, the replay's frame assembly).
//!
//! Indexes come from the wire or a file: anyone on the network can publish a sample with
//! the rig's key, any index and any payload. A rig's stream has one property no single
//! forged message can fake: **it continues**. [`SampleGate`] follows the stream it has,
//! and treats everything that does not continue it as a *candidate* stream, held aside
//! and decided as a unit:
//!
//! - a sample at `last < i ≤ last + continuity` continues the stream: it is passed at once;
//!   if a candidate was pending, the candidate is **refuted** (the genuine stream went on
//!   while it claimed to be elsewhere) and handed back whole, to be quarantined;
//! - any other index starts or extends a candidate: far ahead ([`Refusal::Ahead`] if it is
//!   refuted), or backwards — a [`Refusal::Duplicate`] (the digest of the sample passed at
//!   that index), a [`Refusal::Conflict`] (another payload for an index that had one: a
//!   forger, a second publisher, a corrupted copy; the first is kept), [`Refusal::Behind`]
//!   (older than the digests remember) — or a rig restarted from 0 whose `start` event was
//!   lost, which looks the same until it goes on. A candidate ahead of the stream extends
//!   over gaps of up to 1 000 indexes (the stream may lose samples again while held), a
//!   backwards one only in sequence; a repeat inside it is refused at once
//!   ([`Judgement::Refuse`]). A candidate that begins right after a sample
//!   of the stream is the stream's own continuation (a swapped pair) and is adopted at
//!   once. Otherwise a candidate of at least `confirm_run` samples that kept coming for
//!   `confirm_ns` (by its own arrival times; no sample of the stream came meanwhile, or it
//!   would have been refuted) is **adopted**: its held samples are handed back in order to be passed, and the stream
//!   continues from it. A candidate that is broken off by another one, or outgrows
//!   `hold_limit`, is refuted, with the reason of its first sample.
//!
//! At the end of the input a pending candidate of `confirm_run` samples is adopted (a
//! stream's tail after a loss has had no time to keep coming); a shorter one only where
//! the rig's own `stop` names its last index as the candidate's ([`SampleGate::finish_at`]).
//!
//! So a far-ahead sample, a flood of them, or a burst of in-sequence forged samples costs no
//! genuine sample: each is held until the genuine stream's next sample refutes it. A rig
//! that really jumped (a link that dropped more than `continuity` samples, a restart
//! without a `start` event) is followed after `confirm_ns`, losing nothing. What a forger
//! can still do without access control is send the stream's own next index first (its copy
//! is passed and the rig's is a conflict): counted, never silent.
//!
//! Pure and deterministic: the time (`at_ns`, a receive or log time) is passed in.

/// How many recent passed indexes the gate remembers (digests, for repeats and conflicts).
const RECENT: usize = 4096;

/// Why a sample was not passed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Further ahead than the stream's next index, and the stream went on without it.
    Ahead,
    /// An index already passed, the same digest again.
    Duplicate,
    /// An index already passed with another digest (the first is kept).
    Conflict,
    /// Backwards: at or below the last passed index, not a repeat the gate can compare.
    Behind,
}

impl Refusal {
    /// `index-ahead`, `duplicate`, `conflict`, `index-behind`.
    pub fn reason(self) -> &'static str {
        match self {
            Refusal::Ahead => "index-ahead",
            Refusal::Duplicate => "duplicate",
            Refusal::Conflict => "conflict",
            Refusal::Behind => "index-behind",
        }
    }
}

/// What the gate made of one sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Judgement {
    /// It continues the stream: pass it now.
    Pass,
    /// It belongs to a candidate stream: give it to [`SampleGate::hold`].
    Hold,
    /// Refused.
    Refuse(Refusal),
}

/// A candidate stream decided: held samples to pass (adopted) or to quarantine (refuted).
#[derive(Debug, PartialEq)]
pub enum Settled<T> {
    /// The stream continues from these, in order: pass them.
    Adopted(Vec<(u64, T)>),
    /// Not the rig's stream: quarantine them, as a unit; the reason is its first sample's.
    Refuted(Vec<(u64, T)>, Refusal),
}

/// How the gate decides (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GateLimits {
    /// A sample at most this far ahead of the last passed one continues the stream.
    pub continuity: u64,
    /// A candidate needs this many samples in sequence to be adopted.
    pub confirm_run: u64,
    /// … that kept coming for this long (ns, by their own arrival times).
    pub confirm_ns: u64,
    /// A candidate holding more than this many samples is refuted (memory bound).
    pub hold_limit: usize,
}

impl Default for GateLimits {
    /// Only the next index continues the stream (a forged sample a few indexes ahead would
    /// otherwise pass and make the genuine ones behind it refused); 16 in sequence and
    /// 50 ms to adopt a candidate (a stream that lost samples is followed that much later,
    /// losing nothing more); 65 536 held at most.
    fn default() -> Self {
        Self {
            continuity: 1,
            confirm_run: 16,
            confirm_ns: 50_000_000,
            hold_limit: 1 << 16,
        }
    }
}

/// How far past its last index a candidate still extends (a stream that lost samples
/// again while it was held).
const CANDIDATE_GAP: u64 = 1000;

#[derive(Debug)]
struct Candidate<T> {
    /// Its first and last index.
    first: u64,
    last: u64,
    /// What its first sample was to the stream (reported if it is refuted).
    why: Refusal,
    /// When its first and its last sample arrived (ns).
    since_ns: u64,
    last_at_ns: u64,
    held: Vec<(u64, T)>,
}

impl<T> Candidate<T> {
    /// Whether it holds `confirm_run` samples.
    fn long_enough(&self, limits: &GateLimits) -> bool {
        u64::try_from(self.held.len()).unwrap_or(u64::MAX) >= limits.confirm_run
    }

    /// Whether it is a stream of its own: long enough, and it kept coming for `confirm_ns`
    /// (a burst, however long, never is).
    fn confirmed(&self, limits: &GateLimits) -> bool {
        self.long_enough(limits)
            && self.last_at_ns.saturating_sub(self.since_ns) >= limits.confirm_ns
    }
}

/// One channel's gate (see the module documentation). `T` is what the caller holds per
/// sample (a payload with its stamps, a decoded record).
#[derive(Debug)]
pub struct SampleGate<T> {
    limits: GateLimits,
    last: Option<u64>,
    candidate: Option<Candidate<T>>,
    settled: Option<Settled<T>>,
    /// `(index, digest)` of recently passed samples, by `index % RECENT`.
    digests: Vec<Option<(u64, u64)>>,
    adopted: u64,
    refuted: u64,
}

impl<T> SampleGate<T> {
    /// A gate with no stream yet.
    pub fn new(limits: GateLimits) -> Self {
        Self {
            limits,
            last: None,
            candidate: None,
            settled: None,
            digests: vec![None; RECENT],
            adopted: 0,
            refuted: 0,
        }
    }

    /// The last passed index.
    pub fn last(&self) -> Option<u64> {
        self.last
    }

    /// Candidates adopted and refuted so far.
    pub fn adopted(&self) -> u64 {
        self.adopted
    }

    /// Candidates refuted so far.
    pub fn refuted(&self) -> u64 {
        self.refuted
    }

    /// The last index of a pending candidate ahead of the stream (a tail after a loss,
    /// or a forgery: undecided), if any.
    pub fn pending_ahead(&self) -> Option<u64> {
        let c = self.candidate.as_ref()?;
        (c.why == Refusal::Ahead && self.last.is_some_and(|l| c.first > l)).then_some(c.last)
    }

    /// Samples held in a pending candidate.
    pub fn holding(&self) -> usize {
        self.candidate.as_ref().map_or(0, |c| c.held.len())
    }

    /// A new run (the rig's `start` event): forget the stream; a pending candidate is
    /// refuted (collect it with [`SampleGate::settle`]).
    pub fn reset(&mut self) {
        self.refute();
        self.last = None;
        self.digests.iter_mut().for_each(|d| *d = None);
    }

    /// Judge the sample `index` (its payload hashed to `digest`) arriving at `at_ns`. With
    /// no stream yet, `anchor` (`(first plausible, last plausible)`: the run's announced
    /// start, or where the rig's other channels are) says where the stream may begin;
    /// `None` takes the first sample. After it, call [`SampleGate::settle`].
    pub fn judge(
        &mut self,
        index: u64,
        digest: u64,
        at_ns: u64,
        anchor: Option<(u64, u64)>,
    ) -> Judgement {
        let Some(last) = self.last else {
            if anchor.is_none_or(|(lo, hi)| (lo..=hi).contains(&index)) {
                self.refute();
                self.pass(index, digest);
                return Judgement::Pass;
            }
            return self.candidate_for(index, at_ns, Refusal::Ahead);
        };
        if index > last && index - last <= self.limits.continuity {
            self.pass(index, digest);
            // A candidate that begins right after it is the stream's own continuation (a
            // pair that arrived swapped): the stream has caught up with it. Any other is
            // refuted: the stream went on without it.
            let joins = self
                .candidate
                .as_ref()
                .is_some_and(|c| c.first > index && c.first - index <= self.limits.continuity);
            if joins {
                if let Some(c) = self.candidate.take() {
                    self.adopted = self.adopted.saturating_add(1);
                    self.last = Some(c.last);
                    self.settled = Some(Settled::Adopted(c.held));
                }
            } else {
                self.refute();
            }
            return Judgement::Pass;
        }
        // Backwards (a repeat, a conflicting copy, a rig restarted from 0 whose `start`
        // event was lost) or far ahead: a candidate, as any other.
        let why = if index > last {
            Refusal::Ahead
        } else {
            match self.digests[slot(index)] {
                Some((i, d)) if i == index && d == digest => Refusal::Duplicate,
                Some((i, _)) if i == index => Refusal::Conflict,
                _ => Refusal::Behind,
            }
        };
        self.candidate_for(index, at_ns, why)
    }

    /// Hold `item` for the sample just judged [`Judgement::Hold`].
    pub fn hold(&mut self, index: u64, item: T) {
        if let Some(c) = self.candidate.as_mut() {
            c.held.push((index, item));
            if c.held.len() > self.limits.hold_limit {
                self.refute();
            }
        }
    }

    /// A candidate decided since the last call, if any: refuted by the stream, or adopted
    /// because it kept coming for `confirm_ns` while the stream was silent. Call after every
    /// [`SampleGate::judge`] (and [`SampleGate::hold`]): the decision rests on the
    /// candidate's own arrival times, so nothing changes between samples and a stall of the
    /// receiver never adopts a burst.
    pub fn settle(&mut self) -> Option<Settled<T>> {
        if let Some(s) = self.settled.take() {
            return Some(s);
        }
        if !self.candidate.as_ref()?.confirmed(&self.limits) {
            return None;
        }
        self.adopt()
    }

    /// The end of the input: a pending candidate of at least `confirm_run` samples is
    /// adopted (nothing refuted it: the tail of a stream that lost a sample shortly before
    /// its end has had no time to keep coming for `confirm_ns`), a shorter one refuted.
    pub fn finish(&mut self) -> Option<Settled<T>> {
        if let Some(s) = self.settled.take() {
            return Some(s);
        }
        if self.candidate.as_ref()?.long_enough(&self.limits) {
            self.adopt()
        } else {
            self.refute();
            self.settled.take()
        }
    }

    /// [`SampleGate::finish`] for a stream whose source named its last index (the rig's
    /// own `stop` event, or a participant's, which the reader believes): `end` is the range
    /// that index allows for this channel (one index for the rig's samples; a controller's
    /// estimate and command differ by one). A pending candidate ahead of the stream, in
    /// sequence and ending inside `end`, is the stream's tail after a loss shortly before
    /// its end, adopted however short. A forged burst would have to end where the stop
    /// says and fill only what the genuine stream lost (had the stream gone on, it would
    /// have refuted it). Anything else as [`SampleGate::finish`].
    pub fn finish_at(&mut self, end: Option<std::ops::RangeInclusive<u64>>) -> Option<Settled<T>> {
        if self.settled.is_none() {
            if let (Some(end), Some(c), Some(last)) = (end, self.candidate.as_ref(), self.last) {
                let span = c.last.checked_sub(c.first).and_then(|d| d.checked_add(1));
                let in_sequence = span == u64::try_from(c.held.len()).ok();
                let ends = end.contains(&c.last);
                if c.why == Refusal::Ahead && c.first > last && ends && in_sequence {
                    return self.adopt();
                }
            }
        }
        self.finish()
    }

    fn adopt(&mut self) -> Option<Settled<T>> {
        let c = self.candidate.take()?;
        self.adopted = self.adopted.saturating_add(1);
        self.last = None;
        self.digests.iter_mut().for_each(|d| *d = None);
        self.last = Some(c.last);
        // Their digests are unknown to the gate; repeats of them are judged `behind`.
        Some(Settled::Adopted(c.held))
    }

    fn candidate_for(&mut self, index: u64, at_ns: u64, why: Refusal) -> Judgement {
        let stream = self.last;
        if let Some(c) = self.candidate.as_mut() {
            // It extends the candidate: ahead of the stream, over a gap the stream may have
            // had meanwhile; backwards (a restart replaying its indexes), only in sequence.
            let ahead = stream.is_none_or(|l| c.first > l);
            let reach = if ahead { CANDIDATE_GAP } else { 1 };
            if index > c.last && index - c.last <= reach {
                c.last = index;
                c.last_at_ns = c.last_at_ns.max(at_ns);
                return Judgement::Hold;
            }
            // Inside it: a repeat, never held twice.
            if (c.first..=c.last).contains(&index) {
                return Judgement::Refuse(match why {
                    Refusal::Ahead => Refusal::Duplicate,
                    other => other,
                });
            }
            self.refute();
        }
        self.candidate = Some(Candidate {
            first: index,
            last: index,
            why,
            since_ns: at_ns,
            last_at_ns: at_ns,
            held: Vec::new(),
        });
        Judgement::Hold
    }

    fn refute(&mut self) {
        if let Some(c) = self.candidate.take() {
            self.refuted = self.refuted.saturating_add(1);
            // An undrained earlier decision is kept first (the caller settles after every
            // judgement, so at most one is pending).
            match self.settled.as_mut() {
                Some(Settled::Refuted(v, _)) => v.extend(c.held),
                _ => self.settled = Some(Settled::Refuted(c.held, c.why)),
            }
        }
    }

    fn pass(&mut self, index: u64, digest: u64) {
        self.digests[slot(index)] = Some((index, digest));
        self.last = Some(index);
    }
}

fn slot(index: u64) -> usize {
    (index % RECENT as u64) as usize
}

/// FNV-1a over a payload: tells a repeat from a conflicting copy.
pub fn digest(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// Feed `(index, digest, at)` and collect what was passed and what quarantined.
    fn feed(g: &mut SampleGate<u64>, items: &[(u64, u64, u64)]) -> (Vec<u64>, Vec<u64>) {
        let (mut passed, mut quarantined) = (Vec::new(), Vec::new());
        for &(i, d, at) in items {
            match g.judge(i, d, at, None) {
                Judgement::Pass => passed.push(i),
                Judgement::Hold => g.hold(i, i),
                Judgement::Refuse(_) => quarantined.push(i),
            }
            match g.settle() {
                Some(Settled::Adopted(v)) => passed.extend(v.into_iter().map(|x| x.0)),
                Some(Settled::Refuted(v, _)) => quarantined.extend(v.into_iter().map(|x| x.0)),
                None => {}
            }
        }
        (passed, quarantined)
    }

    /// The tail after a sample lost just before the end: shorter than `confirm_run`, it is
    /// adopted only where the rig's stop names its last index as the tail's.
    #[test]
    fn a_short_tail_after_a_loss_is_adopted_where_the_stop_names_its_end() {
        let stream = |g: &mut SampleGate<u64>, tail: &[u64]| {
            let mut items: Vec<(u64, u64, u64)> = (0..=10).map(|k| (k, 0, k * MS)).collect();
            items.extend(tail.iter().map(|&k| (k, 0, k * MS)));
            feed(g, &items)
        };
        let tail: Vec<u64> = (12..=19).collect();
        for (end, adopted) in [
            (Some(19..=19), true),
            (Some(18..=19), true),
            (Some(25..=25), false),
            (Some(18..=18), false),
            (None, false),
        ] {
            let mut g = SampleGate::new(GateLimits::default());
            let (passed, quarantined) = stream(&mut g, &tail);
            assert_eq!(g.pending_ahead(), Some(19));
            assert_eq!(passed, (0..=10).collect::<Vec<_>>());
            assert!(quarantined.is_empty());
            match (g.finish_at(end.clone()), adopted) {
                (Some(Settled::Adopted(v)), true) => {
                    assert_eq!(v.iter().map(|x| x.0).collect::<Vec<_>>(), tail);
                    assert_eq!(g.last(), Some(19));
                }
                (Some(Settled::Refuted(v, why)), false) => {
                    assert_eq!((v.len(), why), (8, Refusal::Ahead), "{end:?}");
                }
                (other, _) => panic!(
                    "{end:?}: {:?}",
                    other.map(|s| matches!(s, Settled::Adopted(_)))
                ),
            }
        }
        // A tail with a gap of its own is not the stream's: refuted, whatever the stop says.
        let mut g = SampleGate::new(GateLimits::default());
        stream(&mut g, &[12, 13, 15, 16, 17, 18, 19]);
        assert!(matches!(
            g.finish_at(Some(19..=19)),
            Some(Settled::Refuted(..))
        ));
        // A candidate behind the stream (repeats) is never adopted by the stop.
        let mut g = SampleGate::new(GateLimits::default());
        let (_, q) = stream(&mut g, &[5, 6, 7]);
        assert!(q.is_empty());
        assert_eq!(g.pending_ahead(), None);
        assert!(!matches!(
            g.finish_at(Some(7..=7)),
            Some(Settled::Adopted(_))
        ));
    }

    #[test]
    fn one_far_ahead_sample_costs_nothing_genuine() {
        let mut g = SampleGate::new(GateLimits::default());
        let mut items: Vec<(u64, u64, u64)> = (0..100).map(|k| (k, 0, k * MS)).collect();
        items.push((100 + 100_000, 1, 100 * MS));
        items.extend((100..200).map(|k| (k, 0, k * MS)));
        let (passed, quarantined) = feed(&mut g, &items);
        assert_eq!(passed, (0..200).collect::<Vec<_>>());
        assert_eq!(quarantined, vec![100_100]);
        assert_eq!((g.adopted(), g.refuted()), (0, 1));
    }

    #[test]
    fn an_in_sequence_forged_burst_is_quarantined_as_a_unit() {
        // 16 forged samples at 2^63 in one burst between two genuine ones, then the same
        // at u64::MAX − 15 … u64::MAX.
        let mut g = SampleGate::new(GateLimits::default());
        let mut items: Vec<(u64, u64, u64)> = (0..50).map(|k| (k, 0, k * MS)).collect();
        items.extend((0..16).map(|j| ((1 << 63) + j, 1, 50 * MS)));
        items.extend((50..100).map(|k| (k, 0, k * MS)));
        items.extend((0..16).map(|j| (u64::MAX - 15 + j, 1, 100 * MS)));
        items.extend((100..150).map(|k| (k, 0, k * MS)));
        let (passed, quarantined) = feed(&mut g, &items);
        assert_eq!(passed, (0..150).collect::<Vec<_>>());
        assert_eq!(quarantined.len(), 32);
        assert_eq!(g.refuted(), 2);
    }

    #[test]
    fn a_genuine_jump_is_followed_losing_nothing() {
        // The rig restarts numbering from 0 without a start event, then jumps 5000 ahead.
        let mut g = SampleGate::new(GateLimits::default());
        let mut items: Vec<(u64, u64, u64)> = (10_000..10_100).map(|k| (k, 0, k * MS)).collect();
        let t = 10_100 * MS;
        items.extend((0..100).map(|k| (k, 0, t + k * MS)));
        let t = t + 100 * MS;
        items.extend((5_100..5_200).map(|k| (k, 0, t + (k - 5_100) * MS)));
        let (passed, quarantined) = feed(&mut g, &items);
        let expected: Vec<u64> = (10_000..10_100).chain(0..100).chain(5_100..5_200).collect();
        assert_eq!(passed, expected);
        assert!(quarantined.is_empty());
        assert_eq!(g.adopted(), 2);
    }

    #[test]
    fn a_swapped_pair_and_a_gap_while_held_lose_nothing() {
        let mut g = SampleGate::new(GateLimits::default());
        // 0..200, then 201 before 200, then 202..; 300 lost, and 350 lost while 301.. is
        // held (before it outlived the silence).
        let mut items: Vec<(u64, u64, u64)> = (0..200).map(|k| (k, 0, k * MS)).collect();
        items.push((201, 0, 200 * MS));
        items.push((200, 0, 200 * MS));
        items.extend((202..300).map(|k| (k, 0, k * MS)));
        items.extend((301..350).map(|k| (k, 0, 300 * MS + (k - 301) * MS / 10)));
        items.extend((351..500).map(|k| (k, 0, k * MS)));
        let (passed, quarantined) = feed(&mut g, &items);
        let expected: Vec<u64> = (0..500).filter(|k| *k != 300 && *k != 350).collect();
        assert_eq!(passed, expected);
        assert!(quarantined.is_empty(), "{quarantined:?}");
        assert_eq!((g.adopted(), g.refuted()), (2, 0));
    }

    #[test]
    fn repeats_conflicts_and_backwards_indexes_are_refuted_with_their_reason() {
        let mut g: SampleGate<u64> = SampleGate::new(GateLimits::default());
        for k in 0..10 {
            assert_eq!(g.judge(k, k, k * MS, None), Judgement::Pass);
        }
        // Each is held until the stream's next sample refutes it, with its reason.
        for (index, digest, why) in [
            (9, 9, Refusal::Duplicate),
            (9, 99, Refusal::Conflict),
            (3, 3, Refusal::Duplicate),
        ] {
            assert_eq!(g.judge(index, digest, 10 * MS, None), Judgement::Hold);
            g.hold(index, index);
            assert_eq!(g.settle(), None);
            let next = g.last().unwrap() + 1;
            assert_eq!(g.judge(next, next, 10 * MS, None), Judgement::Pass);
            assert_eq!(
                g.settle(),
                Some(Settled::Refuted(vec![(index, index)], why))
            );
        }
        // A repeat inside a candidate is refused at once.
        assert_eq!(g.judge(50_000, 0, 11 * MS, None), Judgement::Hold);
        g.hold(50_000, 0);
        assert_eq!(
            g.judge(50_000, 0, 11 * MS, None),
            Judgement::Refuse(Refusal::Duplicate)
        );
        // With a continuity of 4, a gap skipped by the stream and filled afterwards is
        // a candidate refuted as behind.
        let mut g: SampleGate<u64> = SampleGate::new(GateLimits {
            continuity: 4,
            ..GateLimits::default()
        });
        assert_eq!(g.judge(9, 9, 10 * MS, None), Judgement::Pass);
        assert_eq!(g.judge(12, 12, 11 * MS, None), Judgement::Pass);
        assert_eq!(g.judge(11, 11, 11 * MS, None), Judgement::Hold);
        g.hold(11, 11);
        assert_eq!(g.judge(13, 13, 12 * MS, None), Judgement::Pass);
        assert_eq!(
            g.settle(),
            Some(Settled::Refuted(vec![(11, 11)], Refusal::Behind))
        );
        // With the default, 12 after 9 is a candidate (held until it outlives the silence).
        let mut g: SampleGate<u64> = SampleGate::new(GateLimits::default());
        assert_eq!(g.judge(9, 9, 10 * MS, None), Judgement::Pass);
        assert_eq!(g.judge(12, 12, 11 * MS, None), Judgement::Hold);
    }

    #[test]
    fn a_rig_restarted_from_zero_without_its_start_event_is_followed() {
        // The same payloads again (a deterministic simulator), from index 200 on.
        let mut g = SampleGate::new(GateLimits::default());
        let mut items: Vec<(u64, u64, u64)> = (0..3000).map(|k| (k, k, k * MS)).collect();
        let t = 3500 * MS;
        items.extend((200..400).map(|k| (k, k, t + (k - 200) * MS)));
        let (passed, quarantined) = feed(&mut g, &items);
        let expected: Vec<u64> = (0..3000).chain(200..400).collect();
        assert_eq!(passed, expected);
        assert!(quarantined.is_empty());
    }

    #[test]
    fn the_anchor_decides_where_a_run_begins() {
        let mut g: SampleGate<u64> = SampleGate::new(GateLimits::default());
        // Announced start 1000: a forged 5 is held, the genuine 1000 passes and refutes it.
        assert_eq!(g.judge(5, 0, 0, Some((1000, 2000))), Judgement::Hold);
        g.hold(5, 5);
        assert_eq!(g.judge(1000, 0, MS, Some((1000, 2000))), Judgement::Pass);
        assert_eq!(
            g.settle(),
            Some(Settled::Refuted(vec![(5, 5)], Refusal::Ahead))
        );
        // A short candidate left at the end of the input is refuted; a confirmed run's
        // length is adopted.
        assert_eq!(g.judge(90_000, 0, MS, None), Judgement::Hold);
        g.hold(90_000, 90_000);
        assert_eq!(
            g.finish(),
            Some(Settled::Refuted(vec![(90_000, 90_000)], Refusal::Ahead))
        );
        // While the input goes on, a burst of 16 is not adopted, however long the receiver
        // waits; 16 that kept coming for 60 ms are.
        for k in 0..16 {
            assert_eq!(g.judge(50_000 + k, 0, MS, None), Judgement::Hold);
            g.hold(50_000 + k, k);
        }
        assert_eq!(g.settle(), None);
        assert_eq!(g.judge(50_016, 0, 2 * MS, None), Judgement::Hold);
        g.hold(50_016, 16);
        assert_eq!(g.settle(), None);
        assert_eq!(g.judge(50_017, 0, 61 * MS, None), Judgement::Hold);
        g.hold(50_017, 17);
        assert!(matches!(g.settle(), Some(Settled::Adopted(v)) if v.len() == 18));
        assert_eq!(g.last(), Some(50_017));
        // At the end of the input, 16 are adopted (a stream's tail after a lost sample).
        for k in 0..16 {
            assert_eq!(g.judge(60_000 + k, 0, 70 * MS, None), Judgement::Hold);
            g.hold(60_000 + k, k);
        }
        assert!(matches!(g.finish(), Some(Settled::Adopted(v)) if v.len() == 16));
        assert_eq!(g.last(), Some(60_015));
    }

    #[test]
    fn a_held_candidate_is_bounded() {
        let limits = GateLimits {
            hold_limit: 8,
            ..GateLimits::default()
        };
        let mut g = SampleGate::new(limits);
        let mut items: Vec<(u64, u64, u64)> = vec![(0, 0, 0)];
        // A forged run that never stops, all at t = 0 (never outlives any silence).
        items.extend((0..12).map(|j| (1_000_000 + j, 1, 0)));
        let (passed, quarantined) = feed(&mut g, &items);
        assert_eq!(passed, vec![0]);
        assert_eq!(quarantined.len(), 9, "refuted when it outgrew the bound");
        assert_eq!(g.holding(), 3);
    }
}
