//! A pipeline rebuilt from its logged coefficients (through JSON text) produces the same
//! bits as the original on a closed-loop run: what `replay --verify` relies on.

use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_model::RigConfig;
use flexlab_pipeline::{Design, LawKind, Pipeline, PipelineCoefficients, PipelineParams};
use flexlab_rig::{Rig, RigOptions};

#[test]
fn rebuilt_pipelines_reproduce_every_bit() {
    let cfg = RigConfig::lab();
    for (variant, law) in [
        (ObserverVariant::Encoder, LawKind::Lqr),
        (ObserverVariant::Arso, LawKind::LqrFinite),
        (ObserverVariant::ArsoExact, LawKind::Lqr),
        (ObserverVariant::Encoder, LawKind::Pid),
    ] {
        let mut p = PipelineParams::from_truth(&cfg);
        p.observer = variant;
        let design = Design::new(p).unwrap();
        let mut online = design.pipeline(law, cfg.target).unwrap();
        let json = serde_json::to_string(&online.coefficients()).unwrap();
        let back: PipelineCoefficients = serde_json::from_str(&json).unwrap();
        assert_eq!(back, online.coefficients(), "JSON must be exact");
        let mut replay = Pipeline::from_coefficients(&back).unwrap();
        let mut rig = Rig::new(&cfg, RigOptions::default()).unwrap();
        for k in 0..1500 {
            let s = rig.frame().actuator;
            let a = online.step(&s);
            let b = replay.step(&s);
            assert_eq!(
                a.command.current.to_bits(),
                b.command.current.to_bits(),
                "k={k}"
            );
            assert_eq!(a.reaction_force.to_bits(), b.reaction_force.to_bits());
            assert_eq!(a.disturbance.to_bits(), b.disturbance.to_bits());
            for (x, y) in online.estimate().iter().zip(replay.estimate()) {
                assert_eq!(x.to_bits(), y.to_bits(), "{variant} {law:?} k={k}");
            }
            rig.step(a.command.current);
        }
        assert!(
            rig.true_state()[3] > 0.01,
            "{variant} {law:?}: the rig must have moved"
        );
    }
}

#[test]
fn corrupted_coefficients_are_errors() {
    let cfg = RigConfig::lab();
    let design = Design::new(PipelineParams::from_truth(&cfg)).unwrap();
    let mut c = design.pipeline(LawKind::Lqr, 0.015).unwrap().coefficients();
    c.observer_state.pop();
    assert!(Pipeline::from_coefficients(&c).is_err());
}

#[test]
fn the_log_format_carries_the_numerics_revision_and_no_derived_values() {
    let cfg = RigConfig::lab();
    let design = Design::new(PipelineParams::from_truth(&cfg)).unwrap();
    let c = design
        .pipeline(LawKind::Lqr, cfg.target)
        .unwrap()
        .coefficients();
    let mut json: serde_json::Value = serde_json::to_value(&c).unwrap();
    assert_eq!(json["numerics"], flexlab_pipeline::NUMERICS_REVISION);
    let text = json.to_string();
    for derived in ["\"b\":", "gamma_mass", "b_f"] {
        assert!(!text.contains(derived), "{derived} must not be logged");
    }
    // A log written before the revision existed reads as revision 1, same values.
    json.as_object_mut().unwrap().remove("numerics");
    let legacy: PipelineCoefficients = serde_json::from_value(json).unwrap();
    assert_eq!(legacy.numerics, 1);
    assert_eq!(
        PipelineCoefficients {
            numerics: c.numerics,
            ..legacy
        },
        c
    );
}
