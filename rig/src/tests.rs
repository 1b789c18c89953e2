use super::*;
use flexlab_model::{ChainModel, RigConfig};
use nalgebra::{DMatrix, DVector};

/// The simulator section of a simulated rig's configuration.
pub(crate) fn sim(cfg: &mut RigConfig) -> &mut SimulatorConfig {
    cfg.simulator.as_mut().expect("a simulated rig")
}

/// No friction, cogging or noise.
pub(crate) fn ideal(mut cfg: RigConfig) -> RigConfig {
    let s = sim(&mut cfg);
    s.truth.coulomb = 0.0;
    s.truth.viscous = 0.0;
    s.truth.ripple_amplitude = 0.0;
    s.current_noise_rms = 0.0;
    cfg
}

#[test]
fn same_seed_and_commands_give_bit_identical_frames() {
    let cfg = RigConfig::lab();
    let mut a = Rig::new(&cfg, RigOptions::default()).unwrap();
    let mut b = Rig::new(&cfg, RigOptions::default()).unwrap();
    let mut other_seed = cfg.clone();
    sim(&mut other_seed).seed = 2;
    let mut c = Rig::new(&other_seed, RigOptions::default()).unwrap();
    let mut differs = false;
    for k in 0..2000 {
        let u = 0.5 * (k as f64 * 0.01).sin();
        let fa = a.step(u).clone();
        let fb = b.step(u).clone();
        let fc = c.step(u).clone();
        assert_eq!(fa.actuator.current.to_bits(), fb.actuator.current.to_bits());
        assert_eq!(
            fa.actuator.position.to_bits(),
            fb.actuator.position.to_bits()
        );
        assert_eq!(
            fa.actuator.velocity.to_bits(),
            fb.actuator.velocity.to_bits()
        );
        for (x, y) in fa.aux.iter().zip(&fb.aux) {
            assert_eq!(x.to_bits(), y.to_bits());
        }
        differs |= fa.actuator.current != fc.actuator.current;
    }
    assert!(differs, "a different seed must give different noise");
}

/// Undamped, frictionless chain under a constant force: the modal closed form.
#[test]
fn rk4_matches_the_modal_closed_form_of_the_undamped_chain() {
    let mut cfg = ideal(RigConfig::lab());
    cfg.chain.damping = vec![0.0; 3];
    let model = ChainModel::true_model(&cfg);
    let current = 0.3;
    let mut rig = Rig::new(&cfg, RigOptions::default()).unwrap();
    let steps = 500;
    for _ in 0..steps {
        rig.step(current);
    }
    let t = steps as f64 * cfg.ts;
    let m = model.mass_matrix();
    let k = model.stiffness_matrix();
    let p = m.nrows();
    let mh = DMatrix::from_fn(
        p,
        p,
        |r, c| if r == c { 1.0 / m[(r, r)].sqrt() } else { 0.0 },
    );
    let eig = (&mh * &k * &mh).symmetric_eigen();
    let mut f = DVector::zeros(p);
    f[0] = model.kf * current;
    let g = eig.eigenvectors.transpose() * (&mh * f);
    let mut eta = DVector::zeros(p);
    for i in 0..p {
        let l = eig.eigenvalues[i];
        eta[i] = if l.abs() < 1e-9 {
            0.5 * g[i] * t * t
        } else {
            g[i] / l * (1.0 - (l.sqrt() * t).cos())
        };
    }
    let x = &mh * (&eig.eigenvectors * eta);
    for j in 0..p {
        let err = (rig.true_state()[j] - x[j]).abs();
        assert!(
            err < 1e-9 * x.amax(),
            "mass {j}: {} vs {}",
            rig.true_state()[j],
            x[j]
        );
    }
}

#[test]
fn measured_current_is_the_previous_interval_clipped() {
    let cfg = ideal(RigConfig::lab());
    let mut rig = Rig::new(&cfg, RigOptions::default()).unwrap();
    assert_eq!(rig.frame().actuator.current, 0.0);
    let f = rig.step(0.7).clone();
    assert_eq!(f.actuator.current, 0.7);
    assert_eq!(f.actuator.index, 1);
    assert_eq!(f.actuator.time_ns, 1_000_000);
    let f = rig.step(5.0).clone();
    assert_eq!(f.actuator.current, cfg.current_limit);
    assert!(rig.saturated());
    let f = rig.step(f64::NAN).clone();
    assert_eq!(f.actuator.current, 0.0);
}

#[test]
fn current_noise_has_the_configured_rms() {
    let cfg = RigConfig::lab();
    let mut rig = Rig::new(&cfg, RigOptions::unloaded(0.0)).unwrap();
    let n = 20000;
    let mut sum2 = 0.0;
    for _ in 0..n {
        sum2 += rig.step(0.0).actuator.current.powi(2);
    }
    let rms = (sum2 / n as f64).sqrt();
    assert!(
        (rms / cfg.simulator.as_ref().expect("simulated").current_noise_rms - 1.0).abs() < 0.03,
        "rms {rms}"
    );
}

#[test]
fn encoders_are_quantised_and_drive_velocity_is_pseudo_differentiated() {
    let cfg = RigConfig::lab();
    let q = cfg.encoder_resolution;
    let a_f = (-cfg.g_f * cfg.ts).exp();
    let mut rig = Rig::new(&cfg, RigOptions::default()).unwrap();
    let mut prev = rig.frame().clone();
    for k in 0..1500 {
        let f = rig.step(0.4 * (k as f64 * 0.02).sin()).clone();
        for x in std::iter::once(f.actuator.position).chain(f.aux.iter().copied()) {
            assert!(
                ((x / q) - (x / q).round()).abs() < 1e-6,
                "{x} not on the grid"
            );
        }
        let want = a_f * prev.actuator.velocity
            + (1.0 - a_f) * (f.actuator.position - prev.actuator.position) / cfg.ts;
        assert_eq!(f.actuator.velocity.to_bits(), want.to_bits());
        prev = f;
    }
    assert!(
        prev.actuator.position.abs() > 1e-4,
        "the rig must have moved"
    );
}

#[test]
fn unloaded_actuator_accelerates_as_a_rigid_mass_and_the_chain_stays_put() {
    let cfg = ideal(RigConfig::lab());
    for cal in [0.0, 0.1] {
        let mut rig = Rig::new(&cfg, RigOptions::unloaded(cal)).unwrap();
        let steps = 200;
        for _ in 0..steps {
            rig.step(0.2);
        }
        let t = steps as f64 * cfg.ts;
        let want = 0.5 * cfg.true_kf() * 0.2 / (cfg.true_mass() + cal) * t * t;
        assert!((rig.true_state()[0] - want).abs() < 1e-12, "cal {cal}");
        assert!(rig.frame().aux.iter().all(|&x| x == 0.0));
        assert_eq!(rig.true_reaction_force(), 0.0);
    }
}

#[test]
fn invalid_options_are_errors_not_panics() {
    assert!(Rig::new(&RigConfig::lab(), RigOptions::unloaded(-1.0)).is_err());
    let mut cfg = RigConfig::lab();
    sim(&mut cfg).substeps = 3;
    assert!(Rig::new(&cfg, RigOptions::default()).is_err());
}

#[test]
fn a_real_rig_description_is_refused_naming_the_simulator_section() {
    let mut cfg = RigConfig::lab();
    cfg.simulator = None;
    let err = Rig::new(&cfg, RigOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("no simulator section ([truth]"), "{err}");
}

#[test]
fn each_experiment_draws_its_own_noise_by_a_stable_rule() {
    // The rule is part of the reference sessions: pin its values.
    assert_eq!(experiment_seed(1, "excite"), experiment_seed(1, "excite"));
    assert_ne!(experiment_seed(1, "excite"), experiment_seed(1, "validate"));
    assert_ne!(experiment_seed(1, "excite"), experiment_seed(2, "excite"));
    assert_ne!(experiment_seed(1, ""), 1);
    // FNV-1a of "" is its offset basis; of "a" the published test vector.
    assert_eq!(
        experiment_seed(0, ""),
        splitmix64(splitmix64(0xcbf2_9ce4_8422_2325)) >> 1
    );
    assert_eq!(
        experiment_seed(0, "a"),
        splitmix64(splitmix64(0xaf63_dc4c_8601_ec8c)) >> 1
    );
    assert!(experiment_seed(i64::MAX as u64, "track") <= i64::MAX as u64);
    // SplitMix64 from state 0: its first output is 0xe220a8397b1dcdaf.
    assert_eq!(splitmix64(0), 0xe220_a839_7b1d_cdaf);
    // Two experiments on one configuration: different current noise.
    let cfg = RigConfig::lab();
    let a = experiment_config(&cfg, "excite");
    let b = experiment_config(&cfg, "validate");
    assert_eq!(
        a.simulator.as_ref().unwrap().seed,
        experiment_seed(1, "excite")
    );
    let mut ra = Rig::new(&a, RigOptions::default()).unwrap();
    let mut rb = Rig::new(&b, RigOptions::default()).unwrap();
    let mut same = 0;
    for _ in 0..1000 {
        let x = ra.step(0.1).actuator.current;
        let y = rb.step(0.1).actuator.current;
        same += usize::from(x == y);
    }
    assert!(same < 10, "{same} of 1000 noisy currents equal");
    // A configuration without a simulator section is unchanged.
    let mut real = cfg.clone();
    real.simulator = None;
    assert_eq!(experiment_config(&real, "excite"), real);
}

/// A rigid axis (no chain masses, docs/method.md §10) is the mover alone: under a constant
/// current and no friction, cogging or noise it follows `x0 = kf·i·t²/(2m)` (RK4 is exact on
/// a quadratic), with no reaction force and no auxiliary encoder.
#[test]
fn a_chainless_rig_is_the_free_mover() {
    let mut cfg = ideal(RigConfig::lab());
    cfg.chain = flexlab_model::ChainParams::uniform(0, 0.0, 0.0, 0.0);
    let current = 0.3;
    let mut rig = Rig::new(&cfg, RigOptions::default()).unwrap();
    assert!(rig.frame().aux.is_empty());
    let steps = 500;
    for _ in 0..steps {
        rig.step(current);
        assert_eq!(rig.true_reaction_force(), 0.0);
    }
    let t = steps as f64 * cfg.ts;
    let a = cfg.true_kf() * current / cfg.true_mass();
    let s = rig.true_state();
    assert_eq!(s.len(), 2);
    assert!(
        (s[0] - a * t * t / 2.0).abs() < 1e-12,
        "{} vs {}",
        s[0],
        a * t * t / 2.0
    );
    assert!((s[1] - a * t).abs() < 1e-12, "{} vs {}", s[1], a * t);
    // The encoder reads it to its resolution.
    assert!((rig.frame().actuator.position - s[0]).abs() <= cfg.encoder_resolution);
}

/// The truth's constant force and per-direction viscous friction (docs/method.md §1, the
/// offset `c` of §4.1): a chainless mover under a constant current `i` and the offset `c`
/// reaches `v∞ = (kf·i − c)/b` forward and `(kf·i − c)/b−` backward along
/// `v∞·(1 − e^{−t·b/m})` (no Coulomb force, no cogging); without the keys the rig file is
/// the one it always was.
#[test]
fn the_truths_offset_and_backward_friction_act_on_the_mover() {
    let mut base = ideal(RigConfig::lab());
    base.chain = flexlab_model::ChainParams::uniform(0, 0.0, 0.0, 0.0);
    let (b_pos, b_neg, c) = (10.0, 25.0, 0.1);
    {
        let t = &mut sim(&mut base).truth;
        t.viscous = b_pos;
        t.viscous_neg = Some(b_neg);
        t.offset = c;
    }
    let text = base.to_toml();
    assert!(
        text.contains("viscous_neg = 25.0") && text.contains("offset = 0.1"),
        "{text}"
    );
    assert_eq!(RigConfig::from_toml(&text, "test").unwrap(), base);
    let lab = RigConfig::lab().to_toml();
    assert!(!lab.contains("offset") && !lab.contains("_neg"), "{lab}");
    let (m, kf) = (base.true_mass(), base.true_kf());
    for (current, b) in [(0.5, b_pos), (-0.5, b_neg)] {
        let mut rig = Rig::new(&base, RigOptions::default()).unwrap();
        let steps = 300;
        for _ in 0..steps {
            rig.step(current);
        }
        let t = steps as f64 * base.ts;
        let v_inf = (kf * current - c) / b;
        let v = v_inf * (1.0 - (-t * b / m).exp());
        let got = rig.true_state()[1];
        assert!(
            (got - v).abs() < 1e-9 * v.abs(),
            "i = {current}: {got} vs {v}"
        );
    }
}
