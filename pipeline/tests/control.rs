//! The online control state machine: same bits as the pipeline driven directly, whatever
//! the arrival order of the two actuator messages; watchdog and divergence stops.

use flexlab_model::RigConfig;
use flexlab_pipeline::control::{ControlSession, SafetyLimits, StopReason};
use flexlab_pipeline::{Design, LawKind, PipelineParams};
use flexlab_rig::{Rig, RigOptions};

#[test]
fn control_session_equals_the_pipeline_and_meets_the_move() {
    let cfg = RigConfig::lab();
    let design = Design::new(PipelineParams::from_truth(&cfg)).unwrap();
    let mut direct = design.pipeline(LawKind::Lqr, cfg.target).unwrap();
    let mut session = ControlSession::new(
        design.pipeline(LawKind::Lqr, cfg.target).unwrap(),
        SafetyLimits::default(),
        0,
    );
    let mut rig = Rig::new(&cfg, RigOptions::default()).unwrap();
    for k in 0..2000u64 {
        let s = rig.frame().actuator;
        let now = k * 1_000_000 + 50_000;
        // Alternate the arrival order of the two messages.
        let step = if k % 2 == 0 {
            assert!(session
                .on_current(s.index, s.time_ns, s.current, now)
                .is_none());
            session.on_encoder(s.index, s.time_ns, s.position, s.velocity, now)
        } else {
            assert!(session
                .on_encoder(s.index, s.time_ns, s.position, s.velocity, now)
                .is_none());
            session.on_current(s.index, s.time_ns, s.current, now)
        }
        .expect("a complete sample steps");
        let want = direct.step(&s);
        assert_eq!(step.command().to_bits(), want.command.current.to_bits());
        assert_eq!(step.index, k);
        assert!(session.on_tick(now + 100_000).is_none());
        rig.step(step.command());
    }
    assert!((rig.true_state()[3] - cfg.target).abs() < 0.02 * cfg.target);
    assert_eq!(session.steps(), 2000);
}

#[test]
fn watchdog_stops_and_commands_zero() {
    let cfg = RigConfig::lab();
    let design = Design::new(PipelineParams::from_truth(&cfg)).unwrap();
    let mut session = ControlSession::new(
        design.pipeline(LawKind::Lqr, cfg.target).unwrap(),
        SafetyLimits::default(),
        0,
    );
    let s = session.on_current(0, 0, 0.0, 100);
    assert!(s.is_none());
    let s = session.on_encoder(0, 0, 0.0, 0.0, 200).unwrap();
    assert!(s.command().abs() > 0.1, "a real command before the stop");
    assert!(session.on_tick(4_000_000).is_none());
    let r = session
        .on_tick(5_300_000)
        .cloned()
        .expect("watchdog fires after 5 ms");
    assert!(matches!(
        r,
        StopReason::Watchdog {
            last_index: Some(0),
            ..
        }
    ));
    assert_eq!(r.exit_code(), 3);
    // A late sample after the stop gets a zero command.
    session.on_current(1, 1_000_000, 0.0, 6_000_000);
    let z = session
        .on_encoder(1, 1_000_000, 0.0, 0.0, 6_000_000)
        .unwrap();
    assert_eq!(z.command(), 0.0);
}

#[test]
fn divergence_is_a_safe_stop_with_its_own_status() {
    let cfg = RigConfig::lab();
    let design = Design::new(PipelineParams::from_truth(&cfg)).unwrap();
    let mut session = ControlSession::new(
        design.pipeline(LawKind::Lqr, cfg.target).unwrap(),
        SafetyLimits::default(),
        0,
    );
    for k in 0..10u64 {
        session.on_current(k, k, 0.0, k);
        session.on_encoder(k, k, 0.0, 0.0, k);
    }
    assert!(session.stopped().is_none());
    // An encoder jump of 10 cm: the innovation bound trips.
    session.on_current(10, 10, 0.0, 10);
    let z = session.on_encoder(10, 10, 0.1, 0.0, 10).unwrap();
    assert_eq!(z.command(), 0.0);
    let r = session.stopped().unwrap();
    assert!(matches!(r, StopReason::Divergence { index: 10, .. }), "{r}");
    assert_eq!(r.exit_code(), 4);
}

/// A small seeded generator (xorshift64*) for the property tests.
struct Gen(u64);

impl Gen {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    /// An index that mixes the edges of u64 with values near `around`.
    fn index(&mut self, around: u64) -> u64 {
        match self.below(9) {
            0 => 0,
            1 => 1,
            2 => u64::MAX,
            3 => 1 << 63,
            4 => around.wrapping_add(1),
            5 => around.wrapping_sub(1),
            6 => around.wrapping_add(self.below(3000)),
            7 => around.wrapping_sub(self.below(3000)),
            _ => self.next(),
        }
    }
    fn value(&mut self) -> f64 {
        match self.below(8) {
            0 => f64::NAN,
            1 => f64::INFINITY,
            2 => -0.0,
            3 => 1e300,
            _ => (self.below(2001) as f64 - 1000.0) * 1e-6,
        }
    }
}

/// Hostile records — stale, far-ahead (u64::MAX, 2^63, …), non-finite, repeated — mixed
/// into a genuine closed loop change nothing: every genuine sample is stepped with the
/// same bits as the pipeline driven alone, and every hostile record is counted.
#[test]
fn hostile_records_are_refused_and_counted_and_change_no_command() {
    let cfg = RigConfig::lab();
    let design = Design::new(PipelineParams::from_truth(&cfg)).unwrap();
    for seed in 1..=8u64 {
        let mut g = Gen(0x9e37_79b9_7f4a_7c15 ^ seed);
        let limits = SafetyLimits::default();
        let mut direct = design.pipeline(LawKind::Lqr, cfg.target).unwrap();
        let mut session = ControlSession::new(
            design.pipeline(LawKind::Lqr, cfg.target).unwrap(),
            limits,
            0,
        );
        let mut rig = Rig::new(&cfg, RigOptions::default()).unwrap();
        let mut hostile = 0u64;
        let mut last: Option<u64> = None;
        for k in 0..1500u64 {
            let s = rig.frame().actuator;
            let now = k * 1_000_000;
            // Before this sample's records: hostile ones that cannot belong to the run.
            for _ in 0..g.below(4) {
                let mut i = g.index(k);
                let plausible = last.is_none_or(|l| i > l && i - l <= limits.max_index_jump);
                let finite = g.below(2) == 0;
                let (c, p, v) = if finite {
                    (0.25, 0.0, 0.0)
                } else {
                    (f64::NAN, f64::INFINITY, f64::NAN)
                };
                if finite && (plausible || last.is_none()) {
                    // A finite record inside the window would be a sample of the run:
                    // make it stale instead (at or below the last stepped index).
                    match last {
                        Some(l) => i = l.saturating_sub(g.below(5)),
                        None => continue,
                    }
                }
                hostile += 1;
                if g.below(2) == 0 {
                    assert!(session.on_current(i, i, c, now).is_none());
                } else {
                    assert!(session.on_encoder(i, i, p, v, now).is_none());
                }
            }
            session.on_current(s.index, s.time_ns, s.current, now);
            // A repeat of the genuine current (identical bits): a duplicate.
            if g.below(5) == 0 {
                hostile += 1;
                assert!(session
                    .on_current(s.index, s.time_ns, s.current, now)
                    .is_none());
            }
            let step = session
                .on_encoder(s.index, s.time_ns, s.position, s.velocity, now)
                .expect("the genuine sample steps");
            let want = direct.step(&s);
            assert_eq!(
                step.command().to_bits(),
                want.command.current.to_bits(),
                "seed {seed} sample {k}"
            );
            assert_eq!(step.sample, s);
            last = Some(k);
            rig.step(step.command());
        }
        assert!(session.stopped().is_none(), "seed {seed}");
        assert_eq!(session.steps(), 1500);
        assert_eq!(session.rejected().total(), hostile, "seed {seed}");
        assert!(hostile > 500, "the generator must produce hostile records");
    }
}

/// Arbitrary u64 index sequences with arbitrary values: no panic (overflow checks are on
/// in the test profile), and every record is accounted for exactly once — answered in a
/// step (two records each), refused (by reason), dropped with an incomplete sample, or
/// still waiting for its other half.
#[test]
fn arbitrary_index_sequences_are_accounted_for_exactly_once() {
    let cfg = RigConfig::lab();
    let design = Design::new(PipelineParams::from_truth(&cfg)).unwrap();
    for seed in 1..=16u64 {
        let mut g = Gen(0xd1b5_4a32_d192_ed03 ^ seed);
        let mut session = ControlSession::new(
            design.pipeline(LawKind::Lqr, cfg.target).unwrap(),
            SafetyLimits::default(),
            0,
        );
        let (mut records, mut answered, mut around) = (0u64, 0u64, g.next());
        let mut previous: Option<u64> = None;
        for n in 0..4000u64 {
            let i = g.index(around);
            let t = g.next();
            let now = n.saturating_mul(100_000);
            let step = if g.below(2) == 0 {
                session.on_current(i, t, g.value(), now)
            } else {
                session.on_encoder(i, t, g.value(), g.value(), now)
            };
            records += 1;
            if let Some(s) = step {
                answered += 1;
                // Answered samples come in increasing index order.
                assert!(previous.is_none_or(|p| s.index > p), "seed {seed}");
                previous = Some(s.index);
            }
            if g.below(50) == 0 {
                around = g.next();
            } else if g.below(3) == 0 {
                around = around.wrapping_add(1);
            }
            session.on_tick(now);
        }
        let waiting = records - session.rejected().total() - session.dropped() - 2 * answered;
        assert!(
            waiting <= 1,
            "seed {seed}: {waiting} records unaccounted for"
        );
    }
}

/// A forged complete sample (current and encoder) 500 samples ahead — inside the index
/// jump limit, but further ahead than the 1 ms since the channel's last record allows — is
/// refused on both channels, and every genuine sample after it is still stepped with the
/// bits of the pipeline driven alone.
#[test]
fn a_forged_sample_ahead_of_time_is_refused_and_the_genuine_ones_step() {
    let cfg = RigConfig::lab();
    let design = Design::new(PipelineParams::from_truth(&cfg)).unwrap();
    let mut direct = design.pipeline(LawKind::Lqr, cfg.target).unwrap();
    let mut session = ControlSession::new(
        design.pipeline(LawKind::Lqr, cfg.target).unwrap(),
        SafetyLimits::default(),
        0,
    );
    let mut rig = Rig::new(&cfg, RigOptions::default()).unwrap();
    for k in 0..300u64 {
        let s = rig.frame().actuator;
        let now = k * 1_000_000;
        if k >= 10 && k % 10 == 0 {
            let f = k + 500;
            assert!(session.on_current(f, f * 1_000_000, 2.0, now).is_none());
            assert!(session
                .on_encoder(f, f * 1_000_000, 0.0, 0.0, now)
                .is_none());
        }
        session.on_current(s.index, s.time_ns, s.current, now);
        let step = session
            .on_encoder(s.index, s.time_ns, s.position, s.velocity, now)
            .expect("the genuine sample steps");
        assert_eq!(
            step.command().to_bits(),
            direct.step(&s).command.current.to_bits()
        );
        rig.step(step.command());
    }
    assert_eq!(session.steps(), 300);
    let r = session.rejected();
    assert_eq!(r.implausible_index, 2 * 29, "{r:?}");
    assert_eq!(r.total(), 2 * 29);
}

/// Before the first step a stray record far ahead does not hold the assembly: the rig's
/// first complete sample starts the run.
#[test]
fn a_stray_record_before_the_start_does_not_keep_the_run_from_starting() {
    let cfg = RigConfig::lab();
    let design = Design::new(PipelineParams::from_truth(&cfg)).unwrap();
    let mut session = ControlSession::new(
        design.pipeline(LawKind::Lqr, cfg.target).unwrap(),
        SafetyLimits::default(),
        0,
    )
    .waiting_for_the_rig(0, 1_000_000_000);
    assert!(session.on_current(1 << 40, 0, 0.5, 10).is_none());
    assert!(
        session.on_tick(500_000_000).is_none(),
        "still waiting for the rig"
    );
    assert!(session.on_current(0, 0, 0.0, 20).is_none());
    let step = session
        .on_encoder(0, 0, 0.0, 0.0, 30)
        .expect("sample 0 steps");
    assert_eq!(step.index, 0);
    assert_eq!(session.dropped(), 1);
    // Armed at the first step: 5 ms of silence trips it.
    assert!(session.on_tick(4_000_000).is_none());
    assert!(matches!(
        session.on_tick(5_100_000),
        Some(StopReason::Watchdog {
            last_index: Some(0),
            ..
        })
    ));
}
