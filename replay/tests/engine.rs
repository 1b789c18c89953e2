//! Replay of an in-process online-control run: bit-exact verification, one flipped bit
//! detected and named, and observer errors against the auxiliary encoders.

use flexlab_model::{ActuatorSample, RigConfig};
use flexlab_pipeline::{Design, LawKind, PipelineParams};
use flexlab_replay::engine::ReplayEngine;
use flexlab_replay::frames::{Frame, LoggedEstimate};
use flexlab_rig::{Rig, RigOptions};

/// What online control would log: frames with aux encoders, commands and estimates.
fn online_session(
    cfg: &RigConfig,
    samples: usize,
) -> (Vec<Frame>, flexlab_pipeline::PipelineCoefficients) {
    let (frames, coefficients, _) = online_session_measuring(cfg, samples, |_, _| {});
    (frames, coefficients)
}

/// [`online_session`] with `measure` changing what the drive reports at sample `k` before
/// the pipeline (and the log) sees it; also the online pipeline's input fallbacks.
fn online_session_measuring(
    cfg: &RigConfig,
    samples: usize,
    measure: impl Fn(u64, &mut ActuatorSample),
) -> (Vec<Frame>, flexlab_pipeline::PipelineCoefficients, u64) {
    let design = Design::new(PipelineParams::from_truth(cfg)).unwrap();
    let mut pipe = design.pipeline(LawKind::Lqr, cfg.target).unwrap();
    let coefficients = pipe.coefficients();
    let mut rig = Rig::new(cfg, RigOptions::default()).unwrap();
    let mut frames = Vec::new();
    for k in 0..samples as u64 {
        let f = rig.frame().clone();
        let mut s = f.actuator;
        measure(k, &mut s);
        let out = pipe.step(&s);
        frames.push(Frame {
            index: s.index,
            time_ns: s.time_ns,
            current: s.current,
            position: s.position,
            velocity: s.velocity,
            aux: Some(f.aux.clone()),
            command: Some((out.command.current, out.command.saturated)),
            estimate: Some(Box::new(LoggedEstimate {
                disturbance: out.disturbance,
                reaction_force: out.reaction_force,
                state: pipe.estimate().to_vec(),
                command: out.command.current,
                mode: "lqr".into(),
                target: Some(cfg.target),
            })),
        });
        rig.step(out.command.current);
    }
    (frames, coefficients, pipe.input_fallbacks())
}

#[test]
fn verify_passes_bit_for_bit_and_names_a_flipped_bit() {
    let cfg = RigConfig::lab();
    let (frames, coeff) = online_session(&cfg, 2000);
    let mut engine = ReplayEngine::new(coeff.clone(), 0.5).unwrap();
    for f in &frames {
        engine.step(f).unwrap();
    }
    let s = engine.summary(cfg.target);
    assert_eq!(s.first_difference, None);
    assert_eq!(s.verified_samples, 2000);
    assert_eq!(s.segments, 1);
    // The observer tracks the chain within the bounds during the move.
    for m in &s.masses {
        assert!(m.max_position_pct < 1.5, "{m:?}");
        assert!(m.samples == 1500);
    }

    let mut bad = frames.clone();
    let e = bad[1234].estimate.as_mut().unwrap();
    e.state[5] = f64::from_bits(e.state[5].to_bits() ^ 1);
    let mut engine = ReplayEngine::new(coeff, 0.5).unwrap();
    for f in &bad {
        engine.step(f).unwrap();
    }
    let d = engine
        .summary(cfg.target)
        .first_difference
        .expect("a difference");
    assert_eq!(d.index, 1234);
    assert_eq!(d.field, "state[5]");
    assert_eq!(d.logged.to_bits() ^ d.replayed.to_bits(), 1);
}

#[test]
fn a_gap_restarts_the_pipeline_instead_of_bridging() {
    let cfg = RigConfig::lab();
    let (frames, coeff) = online_session(&cfg, 1500);
    let mut engine = ReplayEngine::new(coeff, 0.2).unwrap();
    for f in frames.iter().filter(|f| !(700..750).contains(&f.index)) {
        engine.step(f).unwrap();
    }
    let s = engine.summary(cfg.target);
    assert_eq!(s.segments, 2);
    // After the restart the replayed estimates no longer equal the logged ones.
    let d = s
        .first_difference
        .expect("restart must differ from the online run");
    assert_eq!(d.index, 750);
}

/// Samples where the drive did not follow the command (the measured current differs by more
/// than the pipeline's tolerance) are counted by the replay as online, and the count
/// survives a gap, after which the pipeline is rebuilt.
#[test]
fn input_fallbacks_are_counted_as_online_across_a_gap() {
    let cfg = RigConfig::lab();
    let design = Design::new(PipelineParams::from_truth(&cfg)).unwrap();
    let tolerance = design.params.command_input_tolerance.expect("default on");
    // A drive that limits below the law for 10 samples.
    let (frames, coefficients, online) = online_session_measuring(&cfg, 1500, |k, s| {
        if (300..310).contains(&k) {
            s.current += 10.0 * tolerance;
        }
    });
    assert_eq!(online, 10);
    let mut engine = ReplayEngine::new(coefficients.clone(), 0.5).unwrap();
    for f in &frames {
        engine.step(f).unwrap();
    }
    assert_eq!(engine.summary(cfg.target).input_fallbacks, 10);
    // The same log with samples 600..700 lost: the fallbacks before the gap still count.
    let mut engine = ReplayEngine::new(coefficients.clone(), 0.5).unwrap();
    for f in frames.iter().filter(|f| !(600..700).contains(&f.index)) {
        engine.step(f).unwrap();
    }
    let s = engine.summary(cfg.target);
    assert_eq!(s.segments, 2);
    // The second segment alone, from a fresh engine (the same rebuild and restart).
    let mut after = ReplayEngine::new(coefficients, 0.5).unwrap();
    for f in frames.iter().filter(|f| f.index >= 700) {
        after.step(f).unwrap();
    }
    assert_eq!(
        s.input_fallbacks,
        10 + after.summary(cfg.target).input_fallbacks,
        "the first segment's 10 are kept"
    );
}
