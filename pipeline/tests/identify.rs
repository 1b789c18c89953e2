//! `identify` on recorded runs of the simulated `lab` rig: the values the issue asks for,
//! and refusals where the data cannot determine them.

use flexlab_model::RigConfig;
use flexlab_pipeline::experiment::{run_experiment, Experiment};
use flexlab_pipeline::identify::{identify, IdentifyError, RunKind, RunRecord};
use flexlab_pipeline::Trace;

fn rec(t: &Trace, kind: RunKind) -> RunRecord<'_> {
    RunRecord {
        name: &t.name,
        kind,
        calibration_mass: t.calibration_mass,
        current: &t.current,
        command: Some(&t.command),
        position: &t.position,
        velocity: &t.velocity,
    }
}

#[test]
fn identifies_from_runs_and_refuses_what_is_undetermined() {
    let cfg = RigConfig::lab();
    let a = run_experiment(
        &cfg,
        &Experiment::Actuator {
            calibration_mass: 0.0,
        },
    )
    .unwrap();
    let b = run_experiment(
        &cfg,
        &Experiment::Actuator {
            calibration_mass: 0.1,
        },
    )
    .unwrap();
    let r = run_experiment(&cfg, &Experiment::RigidMove).unwrap();
    let e = run_experiment(&cfg, &Experiment::Excite).unwrap();

    let id = identify(
        &cfg,
        &[
            rec(&a, RunKind::Actuator),
            rec(&b, RunKind::Actuator),
            rec(&r, RunKind::RigidMove),
            rec(&e, RunKind::Excite),
        ],
    )
    .unwrap();
    assert!((id.mass.value / cfg.true_mass() - 1.0).abs() < 1e-3);
    assert!((id.kf.value / cfg.true_kf() - 1.0).abs() < 1e-3);
    for (j, k) in id.stiffness.iter().enumerate() {
        assert!(
            (k.value / cfg.chain.stiffness[j] - 1.0).abs() < 0.01,
            "k{j} {k:?}"
        );
        assert!(k.sigma > 0.0);
    }
    assert!(id.paper_estimate.is_some());
    assert!(id.notes.iter().any(|n| n.contains("centre-of-mass")));
    // The identified parameters design a pipeline.
    flexlab_pipeline::Design::new(id.params.clone()).unwrap();

    let one = identify(
        &cfg,
        &[rec(&a, RunKind::Actuator), rec(&e, RunKind::Excite)],
    )
    .unwrap_err();
    assert!(
        matches!(one, IdentifyError::Undetermined(ref m) if m.contains("kf/m")),
        "{one}"
    );
    let no_chain = identify(
        &cfg,
        &[rec(&a, RunKind::Actuator), rec(&b, RunKind::Actuator)],
    )
    .unwrap_err();
    assert!(no_chain.to_string().contains("excite"), "{no_chain}");
}
