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
        assert_eq!(
            step.output.command.current.to_bits(),
            want.command.current.to_bits()
        );
        assert_eq!(step.index, k);
        assert!(session.on_tick(now + 100_000).is_none());
        rig.step(step.output.command.current);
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
    assert!(
        s.output.command.current.abs() > 0.1,
        "a real command before the stop"
    );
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
    assert_eq!(z.output.command.current, 0.0);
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
    assert_eq!(z.output.command.current, 0.0);
    let r = session.stopped().unwrap();
    assert!(matches!(r, StopReason::Divergence { index: 10, .. }), "{r}");
    assert_eq!(r.exit_code(), 4);
}
