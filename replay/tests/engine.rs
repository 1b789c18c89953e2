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
fn a_long_gap_restarts_the_pipeline_instead_of_bridging() {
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

/// A short gap mid-move is predicted through (docs/method.md §7.2): one segment, the
/// missing samples predicted with the logged command before the gap, counted and named,
/// and the figures within 2× the gap-free replay's; a long one restarts from the measured
/// state and its convergence window is excluded, counted exactly.
#[test]
fn a_short_gap_is_predicted_through_and_a_long_one_restarts_with_its_window_excluded() {
    use flexlab_replay::gaps::{InputSource, SegmentStart};
    let cfg = RigConfig::lab();
    let (frames, coeff) = online_session(&cfg, 3000);
    let replay = |skip: std::ops::Range<u64>| {
        let mut engine = ReplayEngine::new(coeff.clone(), 0.2).unwrap();
        for f in frames.iter().filter(|f| !skip.contains(&f.index)) {
            engine.step(f).unwrap();
        }
        (engine.gap_rule(), engine.summary(cfg.target))
    };
    let (rule, whole) = replay(0..0);
    assert_eq!((whole.segments, whole.predicted_samples), (1, 0));
    assert_eq!(whole.segment_figures.len(), 1);
    assert_eq!(whole.segment_figures[0].masses, whole.masses);
    // The rule of §7.2 on the lab chain: a radian of its 4.5 Hz mode, 3 τ of the observer.
    assert_eq!(
        rule.short_max,
        (1.0 / (rule.lowest_mode * cfg.ts)).floor() as u64
    );
    assert!((30..40).contains(&rule.short_max), "{rule:?}");
    assert_eq!(
        rule.restart_window,
        (3.0 * rule.observer_time_constant / cfg.ts).ceil() as u64
    );

    let (_, short) = replay(300..303);
    assert_eq!((short.segments, short.gap_restarts), (1, 0));
    assert_eq!((short.predicted_samples, short.bridged_gaps), (3, 1));
    let seg = &short.segment_figures[0];
    assert_eq!(
        (seg.first_index, seg.last_index, seg.frames),
        (0, 2999, 2997)
    );
    let b = seg.bridged[0];
    assert_eq!((b.first, b.last), (300, 302));
    assert_eq!(b.input.source, InputSource::LoggedCommand);
    assert_eq!(b.input.before, frames[299].command.unwrap().0);
    assert_eq!(b.input.after, frames[303].current);
    // The predicted samples have no measurement to compare: the figures judge the
    // measured ones, as many as in the gap-free replay but the 3.
    for (m, w) in short.masses.iter().zip(&whole.masses) {
        assert_eq!(m.samples, w.samples - 3);
        assert!(m.max_position <= 2.0 * w.max_position, "{m:?} vs {w:?}");
        assert!(m.rms_position <= 2.0 * w.rms_position, "{m:?} vs {w:?}");
    }

    let (_, long) = replay(300..600);
    assert_eq!(
        (long.segments, long.gap_restarts, long.predicted_samples),
        (2, 1, 0)
    );
    let [first, second] = &long.segment_figures[..] else {
        panic!("two segments: {:?}", long.segment_figures);
    };
    assert_eq!(first.start, SegmentStart::Start);
    assert_eq!(second.start, SegmentStart::Gap { missing: 300 });
    assert_eq!((second.first_index, second.frames), (600, 2400));
    assert_eq!(second.convergence_window, rule.restart_window);
    // Every frame has auxiliary encoders: the excluded ones are exactly each segment's
    // frames inside its window (200 samples at the start, the restart window after).
    assert_eq!(first.excluded_samples, 200);
    assert_eq!(second.excluded_samples, rule.restart_window.min(2400));
    assert_eq!(
        long.excluded_samples,
        first.excluded_samples + second.excluded_samples
    );
    for (j, m) in long.masses.iter().enumerate() {
        let per_segment: u64 = long
            .segment_figures
            .iter()
            .map(|s| s.masses[j].samples)
            .sum();
        assert_eq!(m.samples, per_segment);
        assert_eq!(m.samples, 300 - 200 + 2400 - second.excluded_samples);
    }
}

/// A gap in the sensors whose commands were logged (docs/method.md §7.2): the prediction
/// takes each missing interval's logged current instead of the line between the gap's
/// ends, says how many, and ends nearer to what the online observer estimated with its
/// measurements than the line does.
#[test]
fn commands_logged_inside_a_gap_drive_its_prediction() {
    let cfg = RigConfig::lab();
    let (frames, coeff) = online_session(&cfg, 3000);
    let gap = 300..330u64;
    let replay = |with_commands: bool| {
        let mut engine = ReplayEngine::new(coeff.clone(), 0.2).unwrap();
        let mut end_error = f64::NAN;
        for f in &frames {
            if gap.contains(&f.index) {
                if with_commands {
                    engine.gap_command(f.index, f.command.unwrap().0);
                }
                continue;
            }
            let s = engine.step(f).unwrap();
            if let Some((index, _, estimate)) = s.predicted.samples().last() {
                // The last predicted sample against the online observer's estimate there.
                let online = &frames[index as usize].estimate.as_ref().unwrap().state;
                end_error = estimate
                    .iter()
                    .zip(online)
                    .take(cfg.n() + 1)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max);
            }
        }
        (engine.summary(cfg.target), end_error)
    };
    let (line, line_error) = replay(false);
    let (logged, logged_error) = replay(true);
    let bridged = |s: &flexlab_replay::engine::ReplaySummary| s.segment_figures[0].bridged[0];
    assert_eq!((bridged(&line).first, bridged(&line).last), (300, 329));
    assert_eq!(bridged(&line).logged_commands, 0);
    assert_eq!(bridged(&logged).logged_commands, 29);
    println!(
        "30-sample gap mid-move: last predicted positions within {:.3} µm of the online \
         estimate with the logged commands, {:.3} µm with the line between the gap's ends",
        1e6 * logged_error,
        1e6 * line_error
    );
    assert!(logged_error < line_error, "{logged_error} vs {line_error}");
    for (a, b) in logged.masses.iter().zip(&line.masses) {
        println!(
            "max |x − x̂| after: {:.3} µm with the logged commands, {:.3} µm with the line",
            1e6 * a.max_position,
            1e6 * b.max_position
        );
        assert!(a.max_position < b.max_position, "{a:?} vs {b:?}");
    }
}
