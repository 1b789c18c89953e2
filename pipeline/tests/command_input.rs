//! The state observer's input current under the command rule (docs/method.md §7, "The
//! observer's input current"): the law's own last command unless the measurement disagrees
//! beyond the tolerance, checked against a second pipeline fed that input explicitly; the
//! gain on a noisy current sensor against the rig's truth; and a pipeline rebuilt from its
//! coefficients in the middle of a run continuing bit for bit.

use flexlab_model::{ActuatorSample, RigConfig};
use flexlab_pipeline::{Design, LawKind, Pipeline, PipelineCoefficients, PipelineParams};
use flexlab_rig::{Rig, RigOptions};

fn lab_design() -> Design {
    Design::new(PipelineParams::from_truth(&RigConfig::lab())).unwrap()
}

#[test]
fn the_observer_takes_the_command_unless_the_measurement_disagrees() {
    let cfg = RigConfig::lab();
    let design = lab_design();
    let tolerance = design.params.command_input_tolerance.expect("default on");
    let mut by_command = design.pipeline(LawKind::Lqr, cfg.target).unwrap();
    let mut by_hand = design.pipeline(LawKind::Lqr, cfg.target).unwrap();
    by_hand.set_command_input(None);
    let mut rig = Rig::new(&cfg, RigOptions::default()).unwrap();
    let mut expected_fallbacks = 0;
    for k in 0..1500u64 {
        let mut s = rig.frame().actuator;
        // A drive that overrides the command for a while (say its own limit): the
        // measurement then differs by far more than the tolerance.
        let overridden = (400..410).contains(&k);
        if overridden {
            s.current += 10.0 * tolerance;
        }
        let commanded = by_command.output().command.current;
        // The input the rule should choose, given to the measured-input pipeline by hand.
        let mut fed = s;
        if (s.current - commanded).abs() <= tolerance {
            fed.current = commanded;
        } else {
            expected_fallbacks += 1;
        }
        let a = by_command.step(&s);
        let b = by_hand.step(&fed);
        for (x, y) in by_command.estimate().iter().zip(by_hand.estimate()) {
            assert_eq!(x.to_bits(), y.to_bits(), "k={k}");
        }
        assert_eq!(a.command.current.to_bits(), b.command.current.to_bits());
        rig.step(a.command.current);
    }
    assert_eq!(
        expected_fallbacks, 10,
        "only the overridden samples fall back"
    );
    assert_eq!(by_command.input_fallbacks(), 10);
    assert_eq!(by_hand.input_fallbacks(), 0);
}

#[test]
fn without_a_law_the_measured_current_is_used() {
    let design = lab_design();
    let mut off = design.pipeline(LawKind::Off, 0.0).unwrap();
    let mut measured = design.pipeline(LawKind::Off, 0.0).unwrap();
    measured.set_command_input(None);
    for k in 0..200u64 {
        let s = ActuatorSample {
            index: k,
            time_ns: k * 1_000_000,
            current: 0.3 * (k as f64 * 0.05).sin(),
            position: 0.0,
            velocity: 0.0,
        };
        off.step(&s);
        measured.step(&s);
        assert_eq!(off.estimate(), measured.estimate());
    }
    assert_eq!(off.input_fallbacks(), 0);
}

/// RMS over the last second of the true tip's distance from the target.
fn tip_residual(cfg: &RigConfig, design: &Design, command_input: bool) -> f64 {
    let mut pipe = design.pipeline(LawKind::Lqr, cfg.target).unwrap();
    if !command_input {
        pipe.set_command_input(None);
    }
    let mut rig = Rig::new(cfg, RigOptions::default()).unwrap();
    let (steps, last) = (4000, 1000);
    let n = cfg.n();
    let mut sum = 0.0;
    for k in 0..steps {
        let c = pipe.step(&rig.frame().actuator).command.current;
        rig.step(c);
        if k >= steps - last {
            sum += (rig.true_state()[n] - cfg.target).powi(2);
        }
    }
    (sum / last as f64).sqrt()
}

#[test]
fn the_command_removes_the_current_sensors_noise_from_the_estimate() {
    // The `sim` preset: 2 mA of sensor noise on a 59 g mover drives the chain estimate, and
    // the LQR feeds that estimate back into the real chain (about 9 µm of residual with the
    // measured current, true parameters). The command carries no sensor noise.
    let cfg = RigConfig::sim();
    let design = Design::new(PipelineParams::from_truth(&cfg)).unwrap();
    let measured = tip_residual(&cfg, &design, false);
    let command = tip_residual(&cfg, &design, true);
    println!("sim, true parameters: residual {measured:.3e} m measured, {command:.3e} m command");
    assert!(measured > 4e-6, "{measured}");
    assert!(command < measured / 5.0, "{command} vs {measured}");
    // Without sensor noise the two inputs are the same current: no gain to show.
    let mut quiet = cfg.clone();
    if let Some(s) = quiet.simulator.as_mut() {
        s.current_noise_rms = 0.0;
    }
    let q = Design::new(PipelineParams::from_truth(&quiet)).unwrap();
    let (qm, qc) = (
        tip_residual(&quiet, &q, false),
        tip_residual(&quiet, &q, true),
    );
    assert!((qm - qc).abs() <= 0.05 * qm.max(1e-9), "{qm} {qc}");
}

#[test]
fn a_pipeline_rebuilt_mid_run_continues_bit_for_bit() {
    let cfg = RigConfig::lab();
    let design = lab_design();
    let mut online = design.pipeline(LawKind::Lqr, cfg.target).unwrap();
    let mut rig = Rig::new(&cfg, RigOptions::default()).unwrap();
    for _ in 0..700 {
        let c = online.step(&rig.frame().actuator).command.current;
        rig.step(c);
    }
    let json = serde_json::to_string(&online.coefficients()).unwrap();
    let back: PipelineCoefficients = serde_json::from_str(&json).unwrap();
    assert_eq!(back.command_input, design.params.command_input_tolerance);
    assert_eq!(
        back.last_command.to_bits(),
        online.output().command.current.to_bits()
    );
    let mut rebuilt = Pipeline::from_coefficients(&back).unwrap();
    for k in 700..1200 {
        let s = rig.frame().actuator;
        let a = online.step(&s);
        let b = rebuilt.step(&s);
        assert_eq!(
            a.command.current.to_bits(),
            b.command.current.to_bits(),
            "k={k}"
        );
        rig.step(a.command.current);
    }
}

#[test]
fn logs_without_the_rule_keep_the_measured_current() {
    let design = lab_design();
    let c = design.pipeline(LawKind::Lqr, 0.015).unwrap().coefficients();
    let mut v = serde_json::to_value(&c).unwrap();
    let obj = v.as_object_mut().unwrap();
    obj.remove("command_input");
    obj.remove("last_command");
    let old: PipelineCoefficients = serde_json::from_value(v).unwrap();
    assert_eq!(old.command_input, None);
    assert_eq!(
        Pipeline::from_coefficients(&old).unwrap().command_input(),
        None
    );
    // And a params file without the key means the measured current too.
    let mut p = PipelineParams::from_truth(&RigConfig::lab());
    p.command_input_tolerance = None;
    let text = toml::to_string(&p).unwrap();
    assert!(!text.contains("command_input_tolerance"));
    let back = PipelineParams::from_toml(&text, "test").unwrap();
    assert_eq!(back.command_input_tolerance, None);
    // Out of range is refused, naming the key.
    p.command_input_tolerance = Some(-1.0);
    let e = PipelineParams::from_toml(&toml::to_string(&p).unwrap(), "t").unwrap_err();
    assert!(e.to_string().contains("command_input_tolerance"), "{e}");
}
