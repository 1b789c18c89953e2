//! Which received commands the rig applies, and the rig-side command watchdog.
//!
//! Anyone on the network can publish on `…/command/current`, so nothing received is
//! applied on trust. A command is **valid** when it decodes, carries a current, the current
//! is finite and not absurd (at most [`ABSURD_FACTOR`] × the rig's current limit: a value
//! beyond that is no controller's intent, and a real drive's conversion to its own units
//! could wrap), and its index is plausible for the sample `k` the rig is deciding the
//! command of: at most `k + 1` (a controller's safe stop commands the sample after its
//! last one) and at least `k − late_window` (an older command is too late to matter: the
//! watchdog would already have cut it) and the rig's first index (never a command for a
//! sample of a previous run). A valid command is then:
//!
//! - applied, when it is the first one for its index and no command for a later index was
//!   applied (a valid current beyond the limit is applied saturated, and counted);
//! - stale, when a command for a later index was applied already (dropped, counted);
//! - a duplicate, when its index already had the same command (dropped, counted);
//! - conflicting, when its index already had a *different* command (a second publisher:
//!   the first one is kept, this one is dropped and counted).
//!
//! [`CommandGate`] judges, [`CommandWatchdog`] zeroes the applied current when no valid
//! command arrived for a while (see `docs/bridge.md`, "Drive-side watchdog"). Both take
//! the time as an argument.

use std::time::{Duration, Instant};

use flexlab_schemas::CurrentCommand;
use prost::Message;

/// A current beyond this many times the rig's limit is refused as absurd (not saturated).
pub const ABSURD_FACTOR: f64 = 100.0;

/// How many recent indexes the gate remembers for duplicates and conflicts.
const SEEN: usize = 4096;

/// Why a received command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// Not a `CurrentCommand`, or one without a current.
    Undecodable,
    /// NaN or ±∞.
    NonFinite,
    /// Finite but beyond [`ABSURD_FACTOR`] × the current limit.
    OutOfRange,
    /// For a sample after `k + 1`.
    Future,
    /// For a sample before `k − late_window`.
    Past,
}

/// Commands refused, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RejectedCommands {
    /// Not a command, or without a current.
    pub undecodable: u64,
    /// NaN or infinite current.
    pub non_finite: u64,
    /// Finite current beyond [`ABSURD_FACTOR`] × the limit.
    pub out_of_range: u64,
    /// Index after the next sample.
    pub future: u64,
    /// Index older than the late window.
    pub past: u64,
}

impl RejectedCommands {
    /// Every refused command.
    pub fn total(&self) -> u64 {
        self.undecodable
            .saturating_add(self.non_finite)
            .saturating_add(self.out_of_range)
            .saturating_add(self.future)
            .saturating_add(self.past)
    }

    /// `undecodable:…,non_finite:…,out_of_range:…,future:…,past:…`.
    pub fn by_reason(&self) -> String {
        format!(
            "undecodable:{},non_finite:{},out_of_range:{},future:{},past:{}",
            self.undecodable, self.non_finite, self.out_of_range, self.future, self.past
        )
    }

    fn count(&mut self, why: Rejection) {
        let n = match why {
            Rejection::Undecodable => &mut self.undecodable,
            Rejection::NonFinite => &mut self.non_finite,
            Rejection::OutOfRange => &mut self.out_of_range,
            Rejection::Future => &mut self.future,
            Rejection::Past => &mut self.past,
        };
        *n = n.saturating_add(1);
    }
}

/// What the gate made of one received command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Apply `current` (A) from sample `index` on; `saturated`: beyond the limit (the rig
    /// clips it).
    Apply {
        index: u64,
        current: f64,
        saturated: bool,
    },
    /// Valid, but a command for a later sample was applied already.
    Stale { index: u64 },
    /// The same command again for `index`.
    Duplicate { index: u64 },
    /// A different command for an `index` that already had one (the first is kept).
    Conflicting { index: u64, kept: f64, refused: f64 },
    /// Refused.
    Rejected(Rejection),
}

/// Counts of what the gate saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CommandCounts {
    /// Messages received on the command key, whatever they held.
    pub received: u64,
    /// Commands applied.
    pub applied: u64,
    /// Applied commands beyond the current limit (applied saturated).
    pub saturated: u64,
    /// Valid commands dropped because a later one was applied already.
    pub stale: u64,
    /// Repeats of a command already received.
    pub duplicate: u64,
    /// Different commands for an index that already had one.
    pub conflicting: u64,
    /// Refused commands, by reason.
    pub rejected: RejectedCommands,
}

/// Judges received commands (see the module documentation).
#[derive(Debug)]
pub struct CommandGate {
    current_limit: f64,
    late_window: u64,
    first_index: u64,
    /// `(index, current bits)` of the first valid command of recent indexes, by
    /// `index % SEEN`.
    seen: Vec<Option<(u64, u64)>>,
    /// The index of the newest applied command.
    newest: Option<u64>,
    counts: CommandCounts,
}

impl CommandGate {
    /// A gate for a rig whose current limit is `current_limit` (A) and whose first sample
    /// is `first_index`, accepting commands at most `late_window` samples old.
    pub fn new(current_limit: f64, late_window: u64, first_index: u64) -> Self {
        Self {
            current_limit,
            late_window,
            first_index,
            seen: vec![None; SEEN],
            newest: None,
            counts: CommandCounts::default(),
        }
    }

    /// The counts so far.
    pub fn counts(&self) -> CommandCounts {
        self.counts
    }

    /// The index of the newest applied command.
    pub fn newest(&self) -> Option<u64> {
        self.newest
    }

    /// The valid command already received for `index`, if the gate still remembers it.
    pub fn known(&self, index: u64) -> Option<f64> {
        match self.seen[slot(index)] {
            Some((i, bits)) if i == index => Some(f64::from_bits(bits)),
            _ => None,
        }
    }

    /// Judge the payload of one message received while the rig decides the command of
    /// sample `k`.
    pub fn judge_payload(&mut self, payload: &[u8], k: u64) -> Verdict {
        match CurrentCommand::decode(payload) {
            Ok(c) => self.judge(&c, k),
            Err(_) => {
                self.counts.received = self.counts.received.saturating_add(1);
                self.reject(Rejection::Undecodable)
            }
        }
    }

    /// Judge one decoded command received while the rig decides the command of sample `k`.
    pub fn judge(&mut self, c: &CurrentCommand, k: u64) -> Verdict {
        self.counts.received = self.counts.received.saturating_add(1);
        let Some(current) = c.current else {
            return self.reject(Rejection::Undecodable);
        };
        if !current.is_finite() {
            return self.reject(Rejection::NonFinite);
        }
        if current.abs() > ABSURD_FACTOR * self.current_limit {
            return self.reject(Rejection::OutOfRange);
        }
        let index = c.index;
        if index > k.saturating_add(1) {
            return self.reject(Rejection::Future);
        }
        if index < k.saturating_sub(self.late_window).max(self.first_index) {
            return self.reject(Rejection::Past);
        }
        let s = slot(index);
        if let Some((i, bits)) = self.seen[s] {
            if i == index {
                if bits == current.to_bits() {
                    self.counts.duplicate = self.counts.duplicate.saturating_add(1);
                    return Verdict::Duplicate { index };
                }
                self.counts.conflicting = self.counts.conflicting.saturating_add(1);
                return Verdict::Conflicting {
                    index,
                    kept: f64::from_bits(bits),
                    refused: current,
                };
            }
        }
        self.seen[s] = Some((index, current.to_bits()));
        if self.newest.is_some_and(|n| index < n) {
            self.counts.stale = self.counts.stale.saturating_add(1);
            return Verdict::Stale { index };
        }
        self.newest = Some(index);
        self.counts.applied = self.counts.applied.saturating_add(1);
        let saturated = current.abs() > self.current_limit;
        if saturated {
            self.counts.saturated = self.counts.saturated.saturating_add(1);
        }
        Verdict::Apply {
            index,
            current,
            saturated,
        }
    }

    fn reject(&mut self, why: Rejection) -> Verdict {
        self.counts.rejected.count(why);
        Verdict::Rejected(why)
    }
}

fn slot(index: u64) -> usize {
    (index % SEEN as u64) as usize
}

/// The last valid command the watchdog saw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LastCommand {
    /// Its sample index.
    pub index: u64,
    /// Its current (A).
    pub current: f64,
    /// When it arrived.
    pub at: Instant,
}

/// A watchdog trip: no valid command for `silence` after `last`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trip {
    /// The last valid command before the silence.
    pub last: LastCommand,
    /// How long the rig had waited for the next one.
    pub silence: Duration,
}

/// The rig-side command watchdog: zero current when no valid command arrived for `limit`.
///
/// Armed by the first valid command (before it the rig holds zero anyway). The silence is
/// counted from the later of the last valid command's arrival and the publication of the
/// sample after it (the first sample the controller has not answered): a rig that is itself
/// late publishing does not blame the controller for it. A trip while the held command is
/// already zero changes nothing and is not one.
#[derive(Debug, Clone)]
pub struct CommandWatchdog {
    limit: Option<Duration>,
    last: Option<LastCommand>,
    tripped: Option<Trip>,
    trips: u64,
}

impl CommandWatchdog {
    /// A watchdog with `limit` (`None`: never trips).
    pub fn new(limit: Option<Duration>) -> Self {
        Self {
            limit,
            last: None,
            tripped: None,
            trips: 0,
        }
    }

    /// A valid command was applied; returns the trip it ends, if the watchdog had tripped.
    pub fn valid(&mut self, index: u64, current: f64, at: Instant) -> Option<Trip> {
        self.last = Some(LastCommand { index, current, at });
        self.tripped.take()
    }

    /// Check at `now`; `answer_due` is when the sample after the last valid command's was
    /// published (`None` when it has not been). Returns the trip when it trips now.
    pub fn check(&mut self, now: Instant, answer_due: Option<Instant>) -> Option<Trip> {
        let (Some(limit), Some(last)) = (self.limit, self.last) else {
            return None;
        };
        if self.tripped.is_some() || last.current == 0.0 {
            return None;
        }
        let since = last.at.max(answer_due?);
        let silence = now.saturating_duration_since(since);
        if silence <= limit {
            return None;
        }
        let trip = Trip { last, silence };
        self.tripped = Some(trip);
        self.trips = self.trips.saturating_add(1);
        Some(trip)
    }

    /// Whether the rig is holding zero because of the watchdog.
    pub fn tripped(&self) -> bool {
        self.tripped.is_some()
    }

    /// The last valid command.
    pub fn last(&self) -> Option<LastCommand> {
        self.last
    }

    /// Trips so far.
    pub fn trips(&self) -> u64 {
        self.trips
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(index: u64, current: f64) -> CurrentCommand {
        CurrentCommand::new(index, 0, current, false)
    }

    #[test]
    fn the_gate_refuses_what_is_not_a_plausible_command() {
        let mut g = CommandGate::new(2.0, 20, 0);
        let k = 100;
        assert_eq!(
            g.judge(&cmd(k, f64::NAN), k),
            Verdict::Rejected(Rejection::NonFinite)
        );
        assert_eq!(
            g.judge(&cmd(k, f64::NEG_INFINITY), k),
            Verdict::Rejected(Rejection::NonFinite)
        );
        assert_eq!(
            g.judge(&cmd(k, 1e300), k),
            Verdict::Rejected(Rejection::OutOfRange)
        );
        assert_eq!(
            g.judge(&cmd(u64::MAX, 1.0), k),
            Verdict::Rejected(Rejection::Future)
        );
        assert_eq!(
            g.judge(&cmd(k + 2, 1.0), k),
            Verdict::Rejected(Rejection::Future)
        );
        assert_eq!(
            g.judge(&cmd(k - 21, 1.0), k),
            Verdict::Rejected(Rejection::Past)
        );
        assert_eq!(
            g.judge_payload(&[0xff, 0xff, 0xff], k),
            Verdict::Rejected(Rejection::Undecodable)
        );
        let none = CurrentCommand {
            current: None,
            ..cmd(k, 0.0)
        };
        assert_eq!(g.judge(&none, k), Verdict::Rejected(Rejection::Undecodable));
        let r = g.counts().rejected;
        assert_eq!(
            (
                r.non_finite,
                r.out_of_range,
                r.future,
                r.past,
                r.undecodable
            ),
            (2, 1, 2, 1, 2)
        );
        assert_eq!(r.total(), 8);
        assert_eq!(g.counts().received, 8);
        assert_eq!(g.counts().applied, 0);
        // Nothing refused was remembered: the genuine command for k is still the first.
        assert_eq!(
            g.judge(&cmd(k, 1.5), k),
            Verdict::Apply {
                index: k,
                current: 1.5,
                saturated: false
            }
        );
    }

    #[test]
    fn the_first_command_of_an_index_is_kept() {
        let mut g = CommandGate::new(2.0, 20, 0);
        assert!(matches!(g.judge(&cmd(5, 1.0), 5), Verdict::Apply { .. }));
        assert_eq!(g.judge(&cmd(5, 1.0), 5), Verdict::Duplicate { index: 5 });
        assert_eq!(
            g.judge(&cmd(5, -2.0), 6),
            Verdict::Conflicting {
                index: 5,
                kept: 1.0,
                refused: -2.0
            }
        );
        assert_eq!(g.known(5), Some(1.0));
        // The next sample's command (a controller's safe stop) is valid, beyond the limit
        // it is applied saturated; an older one after it is stale.
        assert_eq!(
            g.judge(&cmd(7, 3.0), 6),
            Verdict::Apply {
                index: 7,
                current: 3.0,
                saturated: true
            }
        );
        assert_eq!(g.judge(&cmd(6, 0.5), 6), Verdict::Stale { index: 6 });
        let c = g.counts();
        assert_eq!(
            (c.applied, c.duplicate, c.conflicting, c.saturated, c.stale),
            (2, 1, 1, 1, 1)
        );
    }

    #[test]
    fn commands_from_before_the_first_index_are_past() {
        // A rig restarted at index 1000: a controller still answering the previous run.
        let mut g = CommandGate::new(2.0, 20, 1000);
        assert_eq!(
            g.judge(&cmd(999, 1.0), 1000),
            Verdict::Rejected(Rejection::Past)
        );
        assert!(matches!(
            g.judge(&cmd(1000, 1.0), 1000),
            Verdict::Apply { .. }
        ));
    }

    #[test]
    fn indexes_at_the_ends_of_u64_do_not_overflow() {
        for k in [0, 1, u64::MAX - 1, u64::MAX] {
            let mut g = CommandGate::new(2.0, u64::MAX, 0);
            for i in [0, 1, 1 << 63, u64::MAX - 1, u64::MAX] {
                let _ = g.judge(&cmd(i, 1.0), k);
            }
            assert_eq!(g.counts().received, 5);
        }
        let mut g = CommandGate::new(2.0, 0, 0);
        assert!(matches!(
            g.judge(&cmd(u64::MAX, 1.0), u64::MAX),
            Verdict::Apply { .. }
        ));
    }

    #[test]
    fn the_watchdog_trips_after_the_silence_and_ends_with_a_valid_command() {
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let mut w = CommandWatchdog::new(Some(ms(20)));
        // Not armed before the first valid command.
        assert_eq!(w.check(t0 + ms(1000), Some(t0)), None);
        w.valid(10, 1.9, t0);
        // Sample 11 not published yet: nothing is due.
        assert_eq!(w.check(t0 + ms(100), None), None);
        // Sample 11 published late (the rig's own delay): counted from then.
        assert_eq!(w.check(t0 + ms(100), Some(t0 + ms(90))), None);
        let trip = w.check(t0 + ms(111), Some(t0 + ms(90))).expect("a trip");
        assert_eq!(trip.last.index, 10);
        assert_eq!(trip.silence, ms(21));
        assert!(w.tripped());
        // Once per silence.
        assert_eq!(w.check(t0 + ms(500), Some(t0 + ms(90))), None);
        assert_eq!(w.trips(), 1);
        let ended = w.valid(40, 0.3, t0 + ms(600)).expect("the trip it ends");
        assert_eq!(ended.last.index, 10);
        assert!(!w.tripped());
        // Holding zero: no trip.
        w.valid(41, 0.0, t0 + ms(601));
        assert_eq!(w.check(t0 + ms(5000), Some(t0 + ms(602))), None);
        // Disabled.
        let mut off = CommandWatchdog::new(None);
        off.valid(1, 1.0, t0);
        assert_eq!(off.check(t0 + ms(1_000_000), Some(t0)), None);
    }
}
