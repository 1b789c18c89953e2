//! The recorder's live plausibility window and counters driven with arbitrary u64 index
//! sequences (seeded generator mixing 0, 1, u64::MAX, 2^63, last±1, jumps, repeats and
//! random values): no panic (the dev profile checks overflow), nothing wraps, and every
//! sample is either accepted or quarantined; a forged extreme index is never accepted in
//! the middle of a genuine run.

use flexlab_nodes::record::{Anchor, ChannelCounters, IndexWindow, Verdict, RESYNC_RUN};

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

fn index(rng: &mut Rng, last: u64) -> u64 {
    match rng.below(12) {
        0 => 0,
        1 => 1,
        2 => u64::MAX,
        3 => 1 << 63,
        4 => last.wrapping_add(1),
        5 => last.wrapping_sub(1),
        6 => last,
        7 => last.wrapping_add(rng.below(5000)),
        8 => last.wrapping_add(1 << rng.below(64)),
        9 | 10 => last.wrapping_add(1),
        _ => rng.next(),
    }
}

#[test]
fn arbitrary_sequences_are_accepted_or_quarantined_never_wrapped() {
    for seed in 1..=300u64 {
        let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
        let max_jump = [1, 10, 1000, 1_000_000, u64::MAX][(seed % 5) as usize];
        let mut w = IndexWindow::default();
        let mut c = ChannelCounters::default();
        let mut last = rng.next();
        let anchor = match seed % 3 {
            0 => None,
            1 => Some(Anchor::Start(rng.next())),
            _ => Some(Anchor::Near(rng.next())),
        };
        let n = 100 + rng.below(500);
        let mut written_max_missing = 0u64;
        for _ in 0..n {
            if rng.below(50) == 0 {
                w.reset();
            }
            last = index(&mut rng, last);
            let before = w.last();
            let v = w.judge(last, anchor, max_jump);
            match v {
                Verdict::Accept => {
                    if let Some(b) = before {
                        assert!(last.abs_diff(b) <= max_jump, "seed {seed}: {b} → {last}");
                    }
                    c.observe(last, 10, true);
                }
                Verdict::Resync => c.observe(last, 10, true),
                Verdict::Ahead | Verdict::Behind => c.quarantine(),
            }
            assert!(
                c.missing >= written_max_missing,
                "seed {seed}: missing wrapped"
            );
            written_max_missing = c.missing;
        }
        assert_eq!(
            c.received(),
            n,
            "seed {seed}: accepted + quarantined = received"
        );
        assert!(c.repeated <= c.messages, "seed {seed}");
    }
}

#[test]
fn a_forged_extreme_index_inside_a_run_is_quarantined() {
    for forged in [u64::MAX, 1 << 63, (1 << 63) + 12345, u64::MAX - 1] {
        let mut w = IndexWindow::default();
        let mut k = 0u64;
        for i in 0..10_000u64 {
            let idx = if i % 97 == 50 { forged } else { k };
            let v = w.judge(idx, Some(Anchor::Start(0)), 1_000_000);
            if idx == forged {
                assert_eq!(v, Verdict::Ahead);
            } else {
                assert_eq!(v, Verdict::Accept, "genuine {k}");
                k += 1;
            }
        }
        // Only a run of RESYNC_RUN in-sequence samples moves the window.
        for j in 0..RESYNC_RUN - 1 {
            assert_eq!(w.judge(forged - 100 + j, None, 1_000_000), Verdict::Ahead);
        }
        assert_eq!(w.judge(k, None, 1_000_000), Verdict::Accept);
    }
}
