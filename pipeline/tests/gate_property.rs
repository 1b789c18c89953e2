//! The sample gate driven with arbitrary u64 index sequences (a seeded generator mixing 0,
//! 1, u64::MAX, 2^63, last±1, jumps, repeats and random values, at arbitrary times): no
//! panic (the dev profile checks overflow), every sample accounted exactly once (passed,
//! refused, or held and then adopted or refuted), nothing passed twice for one index in a
//! row; and a forged extreme index inside a genuine run never passes nor costs a genuine
//! sample.

use flexlab_pipeline::gate::{GateLimits, Judgement, SampleGate, Settled};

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

#[derive(Default)]
struct Tally {
    passed: u64,
    refused: u64,
    adopted: u64,
    refuted: u64,
}

impl Tally {
    fn settled(&mut self, s: Option<Settled<u64>>) {
        match s {
            Some(Settled::Adopted(v)) => self.adopted += v.len() as u64,
            Some(Settled::Refuted(v, _)) => self.refuted += v.len() as u64,
            None => {}
        }
    }
}

#[test]
fn arbitrary_sequences_are_accounted_exactly_once() {
    for seed in 1..=300u64 {
        let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
        let limits = GateLimits {
            continuity: [1, 10, 1000, 1_000_000, u64::MAX][(seed % 5) as usize],
            confirm_run: 1 + rng.below(20),
            confirm_ns: rng.below(3).wrapping_mul(rng.next()),
            hold_limit: 1 + rng.below(100) as usize,
        };
        let mut g = SampleGate::new(limits);
        let mut t = Tally::default();
        let mut last = rng.next();
        let mut now = rng.next();
        let n = 100 + rng.below(500);
        for _ in 0..n {
            if rng.below(50) == 0 {
                g.reset();
                t.settled(g.settle());
            }
            last = index(&mut rng, last);
            let step = 1 << rng.below(40);
            now = now.wrapping_add(rng.below(step));
            let anchor = match rng.below(4) {
                0 => Some((rng.next(), rng.next())),
                1 => Some((last, last)),
                _ => None,
            };
            let before = g.last();
            match g.judge(last, rng.below(3), now, anchor) {
                Judgement::Pass => {
                    t.passed += 1;
                    assert_ne!(before, Some(last), "seed {seed}: {last} passed twice");
                }
                Judgement::Hold => g.hold(last, last),
                Judgement::Refuse(_) => t.refused += 1,
            }
            t.settled(g.settle());
        }
        t.settled(g.finish());
        assert_eq!(g.holding(), 0, "seed {seed}");
        assert_eq!(
            t.passed + t.refused + t.adopted + t.refuted,
            n,
            "seed {seed}: every sample accounted once"
        );
    }
}

#[test]
fn a_forged_extreme_index_inside_a_run_never_passes() {
    for forged in [u64::MAX, 1 << 63, (1 << 63) + 12345, u64::MAX - 1, 0] {
        let mut g = SampleGate::new(GateLimits::default());
        let mut passed = Vec::new();
        let mut refuted = 0;
        for (k, i) in (1_000u64..).zip(0..10_000u64) {
            let now = i * 1_000_000;
            // Every 97th message a forged one; every 500th a burst of 20 in sequence.
            let burst: Vec<u64> = match i % 500 {
                250 => (0..20).map(|j| forged.saturating_sub(20) + j).collect(),
                _ if i % 97 == 50 => vec![forged],
                _ => Vec::new(),
            };
            for f in burst {
                match g.judge(f, 7, now, None) {
                    Judgement::Hold => g.hold(f, f),
                    Judgement::Refuse(_) => refuted += 1,
                    Judgement::Pass => panic!("forged {f} passed"),
                }
            }
            match g.judge(k, 0, now, None) {
                Judgement::Pass => passed.push(k),
                other => panic!("genuine {k}: {other:?}"),
            }
            if let Some(s) = g.settle() {
                match s {
                    Settled::Refuted(v, _) => refuted += v.len(),
                    Settled::Adopted(v) => panic!("forged run adopted: {:?}", &v[..3]),
                }
            }
        }
        assert_eq!(passed, (1_000..11_000).collect::<Vec<_>>());
        assert!(refuted > 100, "{refuted}");
    }
}
