//! The unmodelled-actuator-force compensation of the state-feedback law (docs/method.md §8,
//! "Disturbance compensation") against the rig's truth: a rig whose cogging is not the one
//! the pipeline was designed with leaves a static set-point offset without it and almost
//! none with it, and the compensation is part of the logged coefficients (a pipeline rebuilt
//! from them continues bit for bit).

use flexlab_model::RigConfig;
use flexlab_pipeline::{Design, LawKind, Pipeline, PipelineParams};
use flexlab_rig::{Rig, RigOptions};

/// Mean of `x_n − r` (m) over the last second of a 5 s LQR regulation on `rig`, with the
/// pipeline designed from `design_cfg`'s truth; `compensated`: with the estimate.
fn tip_offset(rig_cfg: &RigConfig, design_cfg: &RigConfig, compensated: bool) -> f64 {
    let mut params = PipelineParams::from_truth(design_cfg);
    if !compensated {
        params.disturbance_bandwidth = None;
    }
    let design = Design::new(params).unwrap();
    let mut pipe = design.pipeline(LawKind::Lqr, rig_cfg.target).unwrap();
    let mut rig = Rig::new(rig_cfg, RigOptions::default()).unwrap();
    let n = rig_cfg.n();
    let (mut sum, mut count) = (0.0, 0);
    for k in 0..5000 {
        let s = rig.frame().actuator;
        let u = pipe.step(&s).command.current;
        rig.step(u);
        if k >= 4000 {
            sum += rig.true_state()[n] - rig_cfg.target;
            count += 1;
        }
    }
    sum / count as f64
}

#[test]
fn an_unmodelled_static_force_leaves_no_offset() {
    let design_cfg = RigConfig::lab();
    let mut rig_cfg = RigConfig::lab();
    // The rig's cogging three times what the pipeline believes: a static force error of
    // about 2·30 mN·sin(θ) at the set-point, that nothing in the model explains.
    rig_cfg.simulator.as_mut().unwrap().truth.ripple_amplitude *= 3.0;
    let without = tip_offset(&rig_cfg, &design_cfg, false);
    let with = tip_offset(&rig_cfg, &design_cfg, true);
    eprintln!(
        "offset without {:.2} µm, with {:.2} µm",
        without * 1e6,
        with * 1e6
    );
    assert!(
        without.abs() > 5e-6,
        "the error must show without: {without}"
    );
    assert!(
        with.abs() < 0.2 * without.abs(),
        "with {with} against without {without}"
    );
}

#[test]
fn the_compensation_is_in_the_coefficients() {
    let cfg = RigConfig::lab();
    let design = Design::new(PipelineParams::from_truth(&cfg)).unwrap();
    let mut pipe = design.pipeline(LawKind::Lqr, cfg.target).unwrap();
    let mut rig = Rig::new(&cfg, RigOptions::default()).unwrap();
    for _ in 0..700 {
        let u = pipe.step(&rig.frame().actuator).command.current;
        rig.step(u);
    }
    let coefficients = pipe.coefficients();
    assert!(coefficients.disturbance.is_some());
    let json = serde_json::to_string(&coefficients).unwrap();
    let mut rebuilt = Pipeline::from_coefficients(&serde_json::from_str(&json).unwrap()).unwrap();
    let mut stripped = coefficients.clone();
    stripped.disturbance = None;
    let mut without = Pipeline::from_coefficients(&stripped).unwrap();
    let mut differs = false;
    for _ in 0..1300 {
        let s = rig.frame().actuator;
        let a = pipe.step(&s).command.current;
        let b = rebuilt.step(&s).command.current;
        differs |= without.step(&s).command.current.to_bits() != a.to_bits();
        assert_eq!(a.to_bits(), b.to_bits());
        rig.step(a);
    }
    assert!(differs, "the estimate must change the command");
}

/// The mover's force noise grows with the identified Coulomb friction, never below the
/// default budget (docs/method.md §7.1).
#[test]
fn the_movers_force_noise_follows_the_identified_friction() {
    use flexlab_pipeline::design::{actuator_force_budget, ACTUATOR_FORCE_PER_COULOMB};
    let lab = RigConfig::lab();
    let params = PipelineParams::from_truth(&lab);
    // lab: 0.4 × 50 mN is the default 20 mN (to rounding).
    assert!((params.noise.actuator_force_std - 0.02).abs() < 1e-15);
    let mut actuator = params.actuator;
    actuator.coulomb = 0.2;
    let budget = actuator_force_budget(&actuator);
    assert_eq!(budget, ACTUATOR_FORCE_PER_COULOMB * 0.2);
    assert!((budget - 0.08).abs() < 1e-15);
    actuator.coulomb = 0.0;
    assert_eq!(actuator_force_budget(&actuator), 0.02);
    actuator.coulomb = f64::NAN;
    assert_eq!(actuator_force_budget(&actuator), 0.02);
}

/// The estimate's corner is a decade below the identified chain's lowest clamped mode
/// (docs/method.md §8), computed here independently from the chain's clamped modes.
#[test]
fn the_corner_is_a_decade_below_the_lowest_clamped_mode() {
    use flexlab_pipeline::design::disturbance_bandwidth;
    for cfg in [RigConfig::lab(), RigConfig::sim()] {
        let params = PipelineParams::from_truth(&cfg);
        // The lowest mode of a uniform chain clamped at the mover: 2·√(k/m)·sin(π/(2(2n+1))).
        let (k, m, n) = (
            cfg.chain.stiffness[0],
            cfg.chain.masses[0],
            cfg.chain.masses.len() as f64,
        );
        let omega = 2.0 * (k / m).sqrt() * (std::f64::consts::PI / (2.0 * (2.0 * n + 1.0))).sin();
        let g = disturbance_bandwidth(&params.actuator, &params.chain, cfg.g_reac);
        assert!(
            (g - omega / 10.0).abs() < 1e-9 * omega,
            "{}: {g} vs {}",
            cfg.name,
            omega / 10.0
        );
        assert_eq!(params.disturbance_bandwidth, Some(g));
        // Never above the RFOB's corner.
        assert_eq!(
            disturbance_bandwidth(&params.actuator, &params.chain, 0.5),
            0.5
        );
    }
}

/// `flexlab sim --disturbance-bandwidth/--disturbance-gate` (a design study): the overrides
/// reach the law and nothing before it, and a value a parameter file could not hold is
/// refused naming the key.
#[test]
fn the_design_overrides_change_the_law_only_and_are_validated() {
    use flexlab_pipeline::sim::{run_sim_with, DesignOverrides};
    let cfg = RigConfig::lab();
    let rule = run_sim_with(&cfg, &DesignOverrides::default()).unwrap();
    let off = run_sim_with(
        &cfg,
        &DesignOverrides {
            disturbance_bandwidth: Some(None),
            ..DesignOverrides::default()
        },
    )
    .unwrap();
    let ungated = run_sim_with(
        &cfg,
        &DesignOverrides {
            disturbance_gate: Some(10.0),
            ..DesignOverrides::default()
        },
    )
    .unwrap();
    assert_eq!(rule.actuator.params, off.actuator.params);
    assert_eq!(rule.observers, off.observers);
    let residual = |r: &flexlab_pipeline::sim::SimReport| r.control.lqr.residual_rms;
    assert_ne!(residual(&rule), residual(&off));
    assert_ne!(residual(&rule), residual(&ungated));
    // The PID has no compensation: untouched.
    assert_eq!(rule.control.pid, off.control.pid);
    let e = run_sim_with(
        &cfg,
        &DesignOverrides {
            disturbance_bandwidth: Some(Some(500.0)),
            ..DesignOverrides::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("disturbance_bandwidth = 500"), "{e}");
}
