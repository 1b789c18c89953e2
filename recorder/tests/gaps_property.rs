//! The gap accounting driven with arbitrary u64 index sequences (seeded, hand-written
//! generator mixing 0, 1, u64::MAX, 2^63, last±1, jumps, repeats and random values), with
//! the rig's run announcements (`start_run`, `expect_last`) mixed in: it never panics (the
//! dev profile checks overflow), never wraps, and its counts stay consistent.

use flexlab_recorder::{ChannelGaps, GapTracker};

/// xorshift64*: small, seeded, reproducible.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
}

/// The next index: an edge value, a step from the last one, or anything.
fn index(rng: &mut Rng, last: u64) -> u64 {
    match rng.below(14) {
        0 => 0,
        1 => 1,
        2 => u64::MAX,
        3 => 1 << 63,
        4 => u64::MAX - 1,
        5 => last.wrapping_add(1),
        6 => last.wrapping_sub(1),
        7 => last,
        8 => last.wrapping_add(rng.below(1000)),
        9 => last.wrapping_sub(rng.below(20_000)),
        10 => last.wrapping_add(1 << rng.below(64)),
        11 | 12 => last.wrapping_add(1),
        _ => rng.next(),
    }
}

fn check(g: &ChannelGaps, what: &str) {
    // Every arrival is received once or counted as a duplicate.
    assert_eq!(
        g.arrivals,
        g.received.saturating_add(g.duplicates),
        "{what}: {g:?}"
    );
    assert_eq!(
        g.restarts,
        g.segments.len().saturating_sub(1) as u64,
        "{what}"
    );
    let received: u64 = g
        .segments
        .iter()
        .map(|s| s.received)
        .fold(0, u64::saturating_add);
    assert_eq!(received, g.received, "{what}");
    let mut missing = 0u64;
    for s in &g.segments {
        let mut prev: Option<u64> = None;
        for r in &s.missing {
            assert!(r.first <= r.last, "{what}: a range backwards {r:?}");
            if let Some(p) = prev {
                assert!(r.first > p, "{what}: ranges out of order or overlapping");
            }
            prev = Some(r.last);
            missing = missing.saturating_add(r.len());
        }
    }
    assert_eq!(
        missing, g.missing,
        "{what}: missing is the sum of the ranges"
    );
    assert!(g.out_of_order <= g.received, "{what}");
}

#[test]
fn arbitrary_index_sequences_keep_the_counts_consistent() {
    for seed in 1..=300u64 {
        let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
        let sparse = seed % 5 == 0;
        let mut t = match seed % 3 {
            0 => GapTracker::new(),
            1 => GapTracker::expecting_from(rng.next() >> rng.below(64)),
            _ => GapTracker::new().with_restart_window(rng.below(100_000)),
        };
        if sparse {
            t = GapTracker::sparse();
        }
        let mut last = rng.next();
        let len = 50 + rng.below(400);
        for step in 0..len {
            match rng.below(40) {
                0 => t.start_run(Some(index(&mut rng, last))),
                1 => t.start_run(None),
                2 => t.expect_last(index(&mut rng, last)),
                _ => {
                    last = index(&mut rng, last);
                    t.observe(last);
                }
            }
            if step % 16 == 0 {
                check(&t.report(), &format!("seed {seed} step {step}"));
            }
        }
        check(&t.report(), &format!("seed {seed}"));
    }
}

#[test]
fn edge_sequences_do_not_overflow() {
    let edges = [
        0,
        1,
        u64::MAX,
        1 << 63,
        u64::MAX - 1,
        (1 << 63) - 1,
        (1 << 63) + 1,
    ];
    for &a in &edges {
        for &b in &edges {
            for &c in &edges {
                let mut t = GapTracker::new();
                t.observe(a);
                t.expect_last(b);
                t.observe(c);
                t.start_run(Some(b));
                t.observe(a);
                t.expect_last(u64::MAX);
                check(&t.report(), &format!("{a} {b} {c}"));
                let mut t = GapTracker::expecting_from(a);
                t.expect_last(c);
                t.observe(b);
                check(&t.report(), &format!("from {a}: {b} {c}"));
            }
        }
    }
}
