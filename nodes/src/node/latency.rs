//! Publish instants of the recent samples, and the latency of their commands.

use std::time::{Duration, Instant};

use super::CommandLatency;

/// Publish instants of the recent samples and the latencies of their commands.
pub(super) struct LatencyTracker {
    t0: Instant,
    ts_ns: u64,
    /// `(index, loop count k, published at, answered)` by `index % RING`.
    ring: Vec<Option<Published>>,
    latencies_ns: Vec<u64>,
    late: u64,
}

#[derive(Clone, Copy)]
struct Published {
    index: u64,
    k: u64,
    at: Instant,
    answered: bool,
}

impl LatencyTracker {
    const RING: usize = 4096;

    pub(super) fn new(t0: Instant, ts_ns: u64) -> Self {
        Self {
            t0,
            ts_ns,
            ring: vec![None; Self::RING],
            latencies_ns: Vec::with_capacity(1 << 16),
            late: 0,
        }
    }

    fn slot(index: u64) -> usize {
        (index % Self::RING as u64) as usize
    }

    /// Sample `index` (loop count `k`) is published now.
    pub(super) fn published(&mut self, index: u64, k: u64) {
        self.ring[Self::slot(index)] = Some(Published {
            index,
            k,
            at: Instant::now(),
            answered: false,
        });
    }

    /// When sample `index` was published, if it is recent.
    pub(super) fn published_at(&self, index: u64) -> Option<Instant> {
        match self.ring[Self::slot(index)] {
            Some(p) if p.index == index => Some(p.at),
            _ => None,
        }
    }

    /// The first valid command of sample `index` arrived at `at`.
    pub(super) fn arrived(&mut self, index: u64, at: Instant) {
        let slot = &mut self.ring[Self::slot(index)];
        let Some(p) = slot.as_mut() else {
            return;
        };
        if p.index != index || p.answered {
            return;
        }
        // Only the first command of a sample counts.
        p.answered = true;
        let (k, published) = (p.k, p.at);
        self.latencies_ns.push(
            u64::try_from(at.saturating_duration_since(published).as_nanos()).unwrap_or(u64::MAX),
        );
        // The deadline: sample k+1's start on the realtime schedule, or one period after
        // the publication when the node is behind that schedule (lockstep, free).
        let next = Duration::from_nanos(k.saturating_add(1).saturating_mul(self.ts_ns));
        let period = Duration::from_nanos(self.ts_ns);
        let scheduled = self.t0.checked_add(next);
        let behind = published.checked_add(period);
        let deadline = match (scheduled, behind) {
            (Some(a), Some(b)) => a.max(b),
            (Some(a), None) | (None, Some(a)) => a,
            (None, None) => return,
        };
        if at > deadline {
            self.late += 1;
        }
    }

    pub(super) fn finish(mut self, samples: u64) -> CommandLatency {
        let count = self.latencies_ns.len() as u64;
        if count == 0 {
            return CommandLatency {
                missed_deadlines: samples,
                ..CommandLatency::default()
            };
        }
        self.latencies_ns.sort_unstable();
        let q = |p: f64| {
            let i = ((count as f64 - 1.0) * p).round() as usize;
            self.latencies_ns[i.min(self.latencies_ns.len() - 1)] as f64 / 1e3
        };
        CommandLatency {
            count,
            p50_us: q(0.5),
            p99_us: q(0.99),
            p999_us: q(0.999),
            max_us: q(1.0),
            missed_deadlines: self.late.saturating_add(samples.saturating_sub(count)),
        }
    }
}
