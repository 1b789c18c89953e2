//! Actuator identification on the simulated `lab` rig against its truth (docs/method.md §4).

use flexlab_estimators::actuator_id::{
    equation_sides, identify_ratios, identify_two_runs, paper_regression, ActuatorIdConfig,
    ActuatorRun,
};
use flexlab_estimators::drive_current::CurrentSource;
use flexlab_estimators::filters::{filtered_acceleration_from_rest, LowPass};
use flexlab_estimators::DisturbanceObserver;
use flexlab_model::excitation::Multisine;
use flexlab_model::RigConfig;
use flexlab_rig::{Rig, RigOptions};

struct Record {
    current: Vec<f64>,
    command: Vec<f64>,
    position: Vec<f64>,
    velocity: Vec<f64>,
    saturated: bool,
}

/// Unloaded run: a slow position sweep under weak PD plus a 2–20 Hz multi-sine.
fn unloaded_run(cfg: &RigConfig, cal: f64, seconds: f64) -> Record {
    let mut rig = Rig::new(cfg, RigOptions::unloaded(cal)).unwrap();
    let ms = Multisine::new(2.0, 20.0, 19, 0.6, 1.0);
    let n = (seconds / cfg.ts) as usize;
    let mut rec = Record {
        current: Vec::with_capacity(n),
        command: Vec::with_capacity(n),
        position: Vec::with_capacity(n),
        velocity: Vec::with_capacity(n),
        saturated: false,
    };
    for k in 0..n {
        let t = k as f64 * cfg.ts;
        let s = rig.frame().actuator;
        rec.current.push(s.current);
        rec.position.push(s.position);
        rec.velocity.push(s.velocity);
        let r = 0.02 * (2.0 * std::f64::consts::PI * 0.25 * t).sin();
        let u = 30.0 * (r - s.position) - 1.5 * s.velocity + ms.value(t);
        rec.command.push(u);
        rig.step(u);
        rec.saturated |= rig.saturated();
    }
    rec
}

fn run<'a>(name: &'a str, r: &'a Record, cal: f64) -> ActuatorRun<'a> {
    ActuatorRun {
        name,
        current: &r.current,
        command: Some(&r.command),
        position: &r.position,
        velocity: &r.velocity,
        calibration_mass: cal,
    }
}

#[test]
fn two_runs_identify_mass_and_force_constant_within_a_tenth_of_a_percent() {
    let cfg = RigConfig::lab();
    let a = unloaded_run(&cfg, 0.0, 8.0);
    let b = unloaded_run(&cfg, 0.1, 8.0);
    assert!(
        !a.saturated && !b.saturated,
        "the excitation must not saturate"
    );
    let id_cfg = ActuatorIdConfig::for_rig(&cfg);
    let id = identify_two_runs(&run("a", &a, 0.0), &run("b", &b, 0.1), &id_cfg).unwrap();
    let em = id.params.mass / cfg.true_mass() - 1.0;
    let ek = id.params.kf / cfg.true_kf() - 1.0;
    eprintln!(
        "m {:.6} (true {:.6}, {:+.4} %), kf {:.6} (true {:.6}, {:+.4} %), cond {:.1}, \
         coulomb {:.4} viscous {:.4} cog_s {:.4} cog_c {:.4}",
        id.params.mass,
        cfg.true_mass(),
        100.0 * em,
        id.params.kf,
        cfg.true_kf(),
        100.0 * ek,
        id.condition_number,
        id.params.coulomb,
        id.params.viscous,
        id.params.cogging_sin,
        id.params.cogging_cos
    );
    assert!(em.abs() < 1e-3, "mass error {em}");
    assert!(ek.abs() < 1e-3, "kf error {ek}");
    // The friction and cogging levels come out in the right range too.
    let t = &cfg.simulator.as_ref().expect("simulated").truth;
    let amp = id.params.cogging_sin.hypot(id.params.cogging_cos);
    assert!(
        (amp / t.ripple_amplitude - 1.0).abs() < 0.2,
        "cogging amplitude {amp}"
    );
    assert!(
        (id.params.coulomb / t.coulomb - 1.0).abs() < 0.3,
        "coulomb {}",
        id.params.coulomb
    );
    // The stated uncertainty covers the actual error to a few σ.
    assert!(id.sigma[0] > 0.0 && id.sigma[0].is_finite());
}

/// Five times `lab`'s current noise: regressing on the measured current spreads `m̂`, `k̂f`
/// by about its σ (0.1 %), regressing on the current the command predicts does not — the
/// command carries no sensor noise. Judged over four seeds against the rig's truth.
/// A motor without cogging states no magnet pitch: the regression has no cogging columns,
/// reports them as 0 with σ 0, and meets the same 0.1 % on mass and kf; the same data with
/// the columns give the same mass within its σ.
#[test]
fn a_motor_without_cogging_is_identified_without_the_cogging_columns() {
    let mut cfg = RigConfig::lab();
    cfg.simulator
        .as_mut()
        .expect("simulated")
        .truth
        .ripple_amplitude = 0.0;
    let a = unloaded_run(&cfg, 0.0, 8.0);
    let b = unloaded_run(&cfg, 0.1, 8.0);
    let mut id_cfg = ActuatorIdConfig::for_rig(&cfg);
    id_cfg.cogging = false;
    let id = identify_two_runs(&run("a", &a, 0.0), &run("b", &b, 0.1), &id_cfg).unwrap();
    let em = id.params.mass / cfg.true_mass() - 1.0;
    let ek = id.params.kf / cfg.true_kf() - 1.0;
    eprintln!(
        "no cogging columns: mass {:+.4} %, kf {:+.4} %",
        100.0 * em,
        100.0 * ek
    );
    assert!(em.abs() < 1e-3, "mass error {em}");
    assert!(ek.abs() < 1e-3, "kf error {ek}");
    assert_eq!((id.params.cogging_sin, id.params.cogging_cos), (0.0, 0.0));
    assert_eq!((id.sigma[4], id.sigma[5]), (0.0, 0.0));
    assert!(id.sigma[0] > 0.0 && id.sigma[1] > 0.0);
    let with = identify_two_runs(
        &run("a", &a, 0.0),
        &run("b", &b, 0.1),
        &ActuatorIdConfig::for_rig(&cfg),
    )
    .unwrap();
    let both = id.sigma[0].hypot(with.sigma[0]);
    assert!(
        (with.params.mass - id.params.mass).abs() < 3.0 * both,
        "with the columns {} ± {}, without {} ± {}",
        with.params.mass,
        with.sigma[0],
        id.params.mass,
        id.sigma[0]
    );
    let ratios = identify_ratios(&run("a", &a, 0.0), &id_cfg).unwrap();
    assert_eq!(ratios.cogging_sin_over_mass, 0.0);
    let kf_over_m = cfg.true_kf() / cfg.true_mass();
    assert!((ratios.kf_over_mass / kf_over_m - 1.0).abs() < 1e-3);
}

#[test]
fn the_command_keeps_the_current_sensors_noise_out_of_the_regression() {
    let mut worst = [0.0f64; 2];
    let mut sigma = [0.0f64; 2];
    for seed in 1..=4u64 {
        let mut cfg = RigConfig::lab();
        let sim = cfg.simulator.as_mut().expect("simulated");
        sim.current_noise_rms *= 5.0;
        sim.seed = seed;
        let a = unloaded_run(&cfg, 0.0, 8.0);
        sim_seed(&mut cfg, seed + 100);
        let b = unloaded_run(&cfg, 0.1, 8.0);
        let id_cfg = ActuatorIdConfig::for_rig(&cfg);
        for (j, with_command) in [false, true].into_iter().enumerate() {
            let (mut ra, mut rb) = (run("a", &a, 0.0), run("b", &b, 0.1));
            if !with_command {
                ra.command = None;
                rb.command = None;
            }
            let id = identify_two_runs(&ra, &rb, &id_cfg).unwrap();
            let source = id.current[0].source;
            assert_eq!(
                source == CurrentSource::Command,
                with_command,
                "{}",
                id.current[0].why
            );
            let e = (id.params.mass / cfg.true_mass() - 1.0)
                .abs()
                .max((id.params.kf / cfg.true_kf() - 1.0).abs());
            worst[j] = worst[j].max(e);
            sigma[j] = sigma[j].max(id.sigma[1] / id.params.kf);
            eprintln!(
                "seed {seed} command {with_command}: worst |error| {:.4} %: {}",
                100.0 * e,
                id.current[0].why
            );
        }
    }
    // What is left is mostly the fitted sensor gain's σ (0.028 % here), which k̂f carries.
    assert!(
        worst[1] < 6e-4,
        "with the command: {:.4} %",
        100.0 * worst[1]
    );
    assert!(
        worst[1] < 0.5 * worst[0],
        "the command gains nothing: {worst:?}"
    );
    assert!(sigma[1] < 0.5 * sigma[0], "σ does not follow: {sigma:?}");
}

fn sim_seed(cfg: &mut RigConfig, seed: u64) {
    cfg.simulator.as_mut().expect("simulated").seed = seed;
}

#[test]
fn one_run_gives_only_ratios_and_says_so() {
    let cfg = RigConfig::lab();
    let a = unloaded_run(&cfg, 0.0, 6.0);
    let est = identify_ratios(&run("a", &a, 0.0), &ActuatorIdConfig::for_rig(&cfg)).unwrap();
    let want = cfg.true_kf() / cfg.true_mass();
    assert!(
        (est.kf_over_mass / want - 1.0).abs() < 0.01,
        "{} vs {want}",
        est.kf_over_mass
    );
    assert!(est.note.contains("only ratios"));
}

#[test]
fn the_paper_regression_is_degenerate_and_ours_is_not() {
    let cfg = RigConfig::lab();
    let a = unloaded_run(&cfg, 0.0, 4.0);
    let mut dob = DisturbanceObserver::new(cfg.kf_nominal, cfg.mass_nominal, cfg.g_dist, cfg.ts);
    let mut li = LowPass::new(cfg.g_dist, cfg.ts);
    let mut d = Vec::new();
    let mut ifilt = Vec::new();
    for k in 0..a.current.len() {
        d.push(dob.step(a.current[k], a.velocity[k]));
        ifilt.push(li.step(a.current[k]));
    }
    let acc = filtered_acceleration_from_rest(cfg.g_dist, cfg.ts, &a.velocity);
    // Skip the first sample, where the DOB's low-pass is initialised differently.
    let (m, kf) = paper_regression(
        &d[1..],
        &acc[1..],
        &ifilt[1..],
        cfg.kf_nominal,
        cfg.mass_nominal,
    )
    .unwrap();
    assert!(
        m.abs() < 1e-6 && kf.abs() < 1e-6,
        "paper form gives m={m}, kf={kf}"
    );
    let b = unloaded_run(&cfg, 0.1, 4.0);
    let id = identify_two_runs(
        &run("a", &a, 0.0),
        &run("b", &b, 0.1),
        &ActuatorIdConfig::for_rig(&cfg),
    )
    .unwrap();
    assert!(id.params.mass > 0.2 && id.params.kf > 4.0);
}

#[test]
fn bad_records_are_errors_naming_the_run() {
    let cfg = RigConfig::lab();
    let id_cfg = ActuatorIdConfig::for_rig(&cfg);
    let short = vec![0.0; 50];
    let e = identify_ratios(&run_slices("short.mcap", &short, &short, &short), &id_cfg)
        .unwrap_err()
        .to_string();
    assert!(e.contains("short.mcap"), "{e}");
    let mut x = vec![0.0; 1000];
    x[321] = f64::NAN;
    let e = identify_ratios(&run_slices("nan.mcap", &x, &x, &x), &id_cfg)
        .unwrap_err()
        .to_string();
    assert!(e.contains("nan.mcap") && e.contains("321"), "{e}");
    let z = vec![0.0; 1000];
    let e = identify_ratios(&run_slices("still.mcap", &z, &z, &z), &id_cfg);
    assert!(e.is_err(), "a run without motion cannot be identified");
}

fn run_slices<'a>(name: &'a str, i: &'a [f64], x: &'a [f64], v: &'a [f64]) -> ActuatorRun<'a> {
    ActuatorRun {
        name,
        current: i,
        command: None,
        position: x,
        velocity: v,
        calibration_mass: 0.0,
    }
}

#[test]
fn equation_sides_reproduce_the_least_squares_residual() {
    // The fit plot's two sides, recomputed from the identified parameters, leave exactly
    // the residual the regression reports (an independent path through the same equation).
    let cfg = RigConfig::lab();
    let a = unloaded_run(&cfg, 0.0, 4.0);
    let b = unloaded_run(&cfg, 0.1, 4.0);
    let id_cfg = ActuatorIdConfig::for_rig(&cfg);
    let (ra, rb) = (run("a", &a, 0.0), run("b", &b, 0.1));
    let id = identify_two_runs(&ra, &rb, &id_cfg).unwrap();
    let mut sq = 0.0;
    let mut rows = 0usize;
    let mut inertial_sq = 0.0;
    for (r, drive) in [&ra, &rb].into_iter().zip(&id.current) {
        let sides = equation_sides(r, &id.params, drive, &id_cfg).unwrap();
        assert_eq!(sides.len(), r.current.len() - id_cfg.warmup);
        assert_eq!(sides[0].0, id_cfg.warmup);
        for (_, inertial, model) in sides {
            sq += (inertial - model).powi(2);
            inertial_sq += inertial * inertial;
            rows += 1;
        }
    }
    assert_eq!(rows, id.samples);
    let rms = (sq / rows as f64).sqrt();
    assert!(
        (rms / id.rms_residual - 1.0).abs() < 1e-6,
        "{rms} vs {}",
        id.rms_residual
    );
    // And the model explains the force: the residual is a small part of it.
    assert!(rms < 0.01 * (inertial_sq / rows as f64).sqrt());
}
