//! A rigid axis on the simulated rig (docs/method.md §10): `config/rigs/lab-rigid.toml` is
//! `lab`'s mover, drive and sensors without the chain. The method's `n = 0` case identifies
//! the actuator from its two unloaded runs, designs the LQR of the mover's position on it,
//! and moves the mover to the target: judged on the rig's truth against the targets of §9,
//! and the gain against an independent Riccati iteration on the identified mass.

use flexlab_model::{ChainParams, RigConfig};
use flexlab_pipeline::rigid::run_rigid;
use flexlab_pipeline::{Design, LawKind, PipelineParams};

fn lab_rigid() -> RigConfig {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/rigs/lab-rigid.toml");
    let text = std::fs::read_to_string(path).expect("config/rigs/lab-rigid.toml");
    RigConfig::from_toml(&text, path).expect("a valid rig file")
}

/// The discrete LQR gain of `ẍ = (kf/m)·u` (ZOH at `ts`), `Q = diag(q1, q2)`, `R = r`, by
/// the Riccati recursion to its fixed point, written here independently of the design.
fn double_integrator_lqr(m: f64, kf: f64, ts: f64, q1: f64, q2: f64, r: f64) -> [f64; 2] {
    let b = kf / m;
    let (g0, g1) = (b * ts * ts / 2.0, b * ts);
    let (mut p00, mut p01, mut p11) = (q1, 0.0, q2);
    let mut k = [0.0f64; 2];
    for _ in 0..1_000_000 {
        // ΓᵀP, ΓᵀPΓ, ΓᵀPΦ with Φ = [1 ts; 0 1].
        let (gp0, gp1) = (g0 * p00 + g1 * p01, g0 * p01 + g1 * p11);
        let gpg = gp0 * g0 + gp1 * g1;
        let gpf = [gp0, gp0 * ts + gp1];
        let next = [gpf[0] / (r + gpg), gpf[1] / (r + gpg)];
        // ΦᵀPΦ
        let f00 = p00;
        let f01 = p00 * ts + p01;
        let f11 = p00 * ts * ts + 2.0 * p01 * ts + p11;
        p00 = q1 + f00 - gpf[0] * next[0];
        p01 = f01 - gpf[0] * next[1];
        p11 = q2 + f11 - gpf[1] * next[1];
        let change = ((next[0] - k[0]) / next[0]).abs() + ((next[1] - k[1]) / next[1]).abs();
        k = next;
        if change < 1e-15 {
            break;
        }
    }
    k
}

#[test]
fn the_rig_file_is_lab_without_its_chain() {
    let cfg = lab_rigid();
    let mut lab = RigConfig::lab();
    lab.name = "lab-rigid".into();
    lab.chain = ChainParams::uniform(0, 0.0, 0.0, 0.0);
    assert_eq!(cfg, lab);
}

#[test]
fn the_rigid_axis_is_identified_and_moved_to_its_target_by_the_lqr() {
    let cfg = lab_rigid();
    let r = run_rigid(&cfg).expect("the rigid axis's method runs");
    // Identification (§4) within its target.
    let mass = &r.actuator.two_runs[0];
    assert_eq!(mass.name, "mass");
    assert!(
        mass.error_pct.abs() < 0.1,
        "mass error {} %",
        mass.error_pct
    );
    // Control to the target on the true mover: the targets of §9.
    for m in [&r.lqr, &r.lqr_finite] {
        let settle = m.settling_time.expect("settles");
        assert!(settle > 0.0 && settle <= 0.6, "settling {settle} s");
        assert!(m.overshoot_pct <= 2.0, "overshoot {} %", m.overshoot_pct);
        assert!(m.residual_mean.abs() < 2e-6, "offset {} m", m.residual_mean);
        assert!(m.residual_rms < 5e-6, "residual {} m", m.residual_rms);
        assert_eq!(m.saturated_samples, 0);
        assert!(m.peak_current > 0.0 && m.peak_current < cfg.current_limit);
    }
    assert!(r.checks.iter().all(|c| c.pass), "{:?}", r.checks);
    // The observer against the true mover, after convergence: below the encoder's step.
    let e = &r.observer_errors;
    assert_eq!(e.samples, 4000);
    assert!(e.rms_position < cfg.encoder_resolution, "{e:?}");
    assert!(e.rms_velocity < 1e-3 * e.peak_velocity.max(1e-3), "{e:?}");
    assert!(e.peak_velocity > 0.05, "the mover moved: {e:?}");
    // The gain: the double integrator's LQR on the identified mass and kf.
    let p = &r.actuator.params;
    let w = flexlab_controller::EnergyWeights::lab();
    let want = double_integrator_lqr(
        p.mass,
        p.kf,
        cfg.ts,
        w.tip_weight,
        w.energy_scale * p.mass,
        w.r,
    );
    assert_eq!(r.lqr_gain.len(), 2);
    for (got, want) in r.lqr_gain.iter().zip(want) {
        assert!(
            (got - want).abs() <= 1e-9 * want.abs(),
            "K {:?} against {want:?}",
            r.lqr_gain
        );
    }
    assert_eq!(r.not_applicable.len(), 4);
}

/// What needs a chain is refused on a rigid axis with a reason, not a panic: the observer
/// variants with a force output.
#[test]
fn a_rigid_axis_refuses_the_force_output_observers() {
    let cfg = lab_rigid();
    let mut params = PipelineParams::from_truth(&cfg);
    assert!(Design::new(params.clone())
        .and_then(|d| d.pipeline(LawKind::Lqr, cfg.target))
        .is_ok());
    for v in [
        flexlab_estimators::state_observer::ObserverVariant::Arso,
        flexlab_estimators::state_observer::ObserverVariant::ArsoExact,
    ] {
        params.observer = v;
        let e = Design::new(params.clone())
            .expect_err("refused")
            .to_string();
        assert!(e.contains("rigid axis"), "{e}");
    }
}
