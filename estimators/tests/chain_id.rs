//! Chain identification against the simulated rig's truth (docs/method.md §6).

use std::f64::consts::PI;
use std::time::Instant;

use flexlab_estimators::chain_id::{
    com_stiffness, measured_reaction_force, output_error_fit, paper_rigid_estimate,
    paper_rigid_fit, simulate_reaction_force, ActuatorRecord, ChainFit, ChainIdError, ChainParam,
    OutputErrorOptions,
};
use flexlab_estimators::ActuatorParams;
use flexlab_model::{ChainModel, ChainParams, RigConfig};
use flexlab_rig::{Rig, RigOptions};

/// The rig's true actuator as identified parameters (`A·sin(θ+φ) = A cosφ sinθ + A sinφ cosθ`).
fn truth_params(cfg: &RigConfig) -> ActuatorParams {
    let t = &cfg.truth;
    ActuatorParams {
        mass: cfg.true_mass(),
        kf: cfg.true_kf(),
        coulomb: t.coulomb,
        viscous: t.viscous,
        cogging_sin: t.ripple_amplitude * t.ripple_phase.cos(),
        cogging_cos: t.ripple_amplitude * t.ripple_phase.sin(),
        pitch: t.ripple_pitch,
        sign_velocity: t.coulomb_velocity,
    }
}

/// A recorded run plus the truth to judge it.
struct Run {
    ts: f64,
    current: Vec<f64>,
    position: Vec<f64>,
    velocity: Vec<f64>,
    /// True reaction force at each sample.
    true_force: Vec<f64>,
    saturated: bool,
    peak_command: f64,
}

impl Run {
    fn record(&self) -> ActuatorRecord<'_> {
        ActuatorRecord {
            ts: self.ts,
            current: &self.current,
            position: &self.position,
            velocity: &self.velocity,
        }
    }
}

/// Sum of `count` sines evenly spaced over `[f_lo, f_hi]` Hz, Schroeder phases
/// `φ_j = −π·j(j−1)/count`, scaled so its peak over `seconds` is `peak`.
fn multisine(f_lo: f64, f_hi: f64, count: usize, peak: f64, seconds: f64, ts: f64) -> Vec<f64> {
    let n = (seconds / ts).round() as usize;
    let raw: Vec<f64> = (0..n)
        .map(|k| {
            let t = k as f64 * ts;
            (0..count)
                .map(|j| {
                    let f = f_lo + (f_hi - f_lo) * j as f64 / (count - 1) as f64;
                    let phi = -PI * (j * (j + 1)) as f64 / count as f64;
                    (2.0 * PI * f * t + phi).sin()
                })
                .sum()
        })
        .collect();
    let max = raw.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    // Fade in over 0.2 s so the run starts at rest without a current step.
    raw.iter()
        .enumerate()
        .map(|(k, x)| {
            let fade = (k as f64 * ts / 0.2).min(1.0);
            peak * fade * x / max
        })
        .collect()
}

/// Closed loop `u = −kp·x0 − kd·v0 + excitation` on the drive's signals.
fn closed_loop(cfg: &RigConfig, kp: f64, kd: f64, excitation: &[f64]) -> Run {
    let mut rig = Rig::new(cfg, RigOptions::default()).expect("rig");
    let n = excitation.len();
    let mut run = Run {
        ts: cfg.ts,
        current: Vec::with_capacity(n),
        position: Vec::with_capacity(n),
        velocity: Vec::with_capacity(n),
        true_force: Vec::with_capacity(n),
        saturated: false,
        peak_command: 0.0,
    };
    for e in excitation {
        let s = rig.frame().actuator;
        run.current.push(s.current);
        run.position.push(s.position);
        run.velocity.push(s.velocity);
        run.true_force.push(rig.true_reaction_force());
        let u = -kp * s.position - kd * s.velocity + e;
        run.peak_command = run.peak_command.max(u.abs());
        rig.step(u);
        run.saturated |= rig.saturated();
    }
    run
}

/// The rich identification run: PD near the origin plus a 1–14 Hz multi-sine.
fn rich_run(cfg: &RigConfig, kp: f64, kd: f64, peak: f64, seconds: f64) -> Run {
    let ex = multisine(1.0, 14.0, 20, peak, seconds, cfg.ts);
    let run = closed_loop(cfg, kp, kd, &ex);
    assert!(
        !run.saturated,
        "the excitation must not saturate (peak {})",
        run.peak_command
    );
    assert!(
        run.peak_command < 0.75 * cfg.current_limit,
        "peak {}",
        run.peak_command
    );
    run
}

fn report(name: &str, chain: &ChainParams, fit: &ChainFit) -> (f64, f64) {
    let (mut ek, mut eb) = (0.0f64, 0.0f64);
    for j in 0..chain.len() {
        let rk = fit.stiffness[j] / chain.stiffness[j] - 1.0;
        let rb = fit.damping[j] / chain.damping[j] - 1.0;
        eprintln!(
            "{name}: k_{j} {:9.4} (true {:7.2}, {:+.3} %, σ {:.3} %, white σ {:.3} %)   \
             b_{j} {:.5} (true {:.3}, {:+.2} %, σ {:.2} %, white σ {:.2} %)",
            fit.stiffness[j],
            chain.stiffness[j],
            100.0 * rk,
            100.0 * fit.stiffness_sigma[j] / fit.stiffness[j],
            100.0 * fit.stiffness_sigma_white[j] / fit.stiffness[j],
            fit.damping[j],
            chain.damping[j],
            100.0 * rb,
            100.0 * fit.damping_sigma[j] / fit.damping[j],
            100.0 * fit.damping_sigma_white[j] / fit.damping[j],
        );
        ek = ek.max(rk.abs());
        eb = eb.max(rb.abs());
    }
    eprintln!(
        "{name}: rms residual {:.3e} N of {:.3e} N, {} samples, {} iterations (converged {}), \
         start k {:.1?}",
        fit.rms_residual,
        fit.rms_measured,
        fit.samples,
        fit.iterations,
        fit.converged,
        fit.start_stiffness,
    );
    for w in &fit.warnings {
        eprintln!("{name}: warning: {w}");
    }
    for note in &fit.notes {
        eprintln!("{name}: note: {note}");
    }
    (ek, eb)
}

#[test]
fn output_error_identifies_every_link_of_the_lab_chain() {
    let cfg = RigConfig::lab();
    let run = rich_run(&cfg, 50.0, 2.0, 0.4, 12.0);
    let t0 = Instant::now();
    let fit = output_error_fit(
        &run.record(),
        &truth_params(&cfg),
        &cfg.chain.masses,
        &OutputErrorOptions::default(),
    )
    .expect("fit");
    eprintln!("lab fit took {:.2} s", t0.elapsed().as_secs_f64());
    let (ek, eb) = report("lab", &cfg.chain, &fit);
    assert!(ek < 0.01, "stiffness error {ek}");
    assert!(eb < 0.10, "damping error {eb}");
    assert!(fit.converged);
}

#[test]
fn diag_loop() {
    for (name, cfg, kp, kd, peak) in [
        ("lab", RigConfig::lab(), 50.0, 2.0, 0.4),
        ("lab", RigConfig::lab(), 20.0, 1.0, 0.4),
        ("sim", RigConfig::sim(), 20.0, 0.3, 0.1),
        ("sim", RigConfig::sim(), 10.0, 0.2, 0.1),
    ] {
        let ex = multisine(1.0, 14.0, 20, peak, 12.0, cfg.ts);
        let run = closed_loop(&cfg, kp, kd, &ex);
        let xmax = run.position.iter().fold(0.0f64, |a, x| a.max(x.abs()));
        let fmax = run.true_force.iter().fold(0.0f64, |a, x| a.max(x.abs()));
        let half = run.position.len() / 2;
        let x2 = run.position[half..]
            .iter()
            .fold(0.0f64, |a, x| a.max(x.abs()));
        eprintln!("{name} kp {kp} kd {kd}: peak cmd {:.3}, |x0| max {:.4} (2nd half {:.4}), |f| max {:.3}", run.peak_command, xmax, x2, fmax);
    }
}

#[test]
fn diag_seeds() {
    for preset in ["lab", "sim", "four"] {
        for seed in 1..=4u64 {
            let (mut cfg, kp, kd, peak) = match preset {
                "lab" => (RigConfig::lab(), 50.0, 2.0, 0.4),
                "sim" => (RigConfig::sim(), 20.0, 0.3, 0.1),
                _ => {
                    let mut c = RigConfig::lab();
                    c.chain = ChainParams {
                        masses: vec![0.12, 0.15, 0.18, 0.1],
                        stiffness: vec![300.0, 220.0, 260.0, 180.0],
                        damping: vec![0.25, 0.15, 0.2, 0.1],
                    };
                    (c, 50.0, 2.0, 0.4)
                }
            };
            cfg.seed = seed;
            if seed == 1 {
                let m = ChainModel::true_model(&cfg);
                eprintln!(
                    "{preset}: free modes {:?} clamped {:?}",
                    m.free_modes_hz(),
                    m.clamped_modes_hz()
                );
            }
            let run = rich_run(&cfg, kp, kd, peak, 12.0);
            let t0 = Instant::now();
            let fit = output_error_fit(
                &run.record(),
                &truth_params(&cfg),
                &cfg.chain.masses,
                &OutputErrorOptions::default(),
            )
            .expect("fit");
            eprintln!("{preset} seed {seed}: {:.2} s", t0.elapsed().as_secs_f64());
            report(&format!("{preset}#{seed}"), &cfg.chain, &fit);
        }
    }
}

#[test]
fn diag_basin() {
    use flexlab_estimators::chain_id::output_error_fit_from;
    let mut cfg = RigConfig::lab();
    cfg.chain = ChainParams {
        masses: vec![0.12, 0.15, 0.18, 0.1],
        stiffness: vec![300.0, 220.0, 260.0, 180.0],
        damping: vec![0.25, 0.15, 0.2, 0.1],
    };
    let run = rich_run(&cfg, 50.0, 2.0, 0.4, 12.0);
    let act = truth_params(&cfg);
    for (name, kk) in [
        ("truth", vec![300.0, 220.0, 260.0, 180.0]),
        ("+10%", vec![330.0, 242.0, 286.0, 198.0]),
        ("uniform 240", vec![240.0; 4]),
        ("mixed 10", vec![270.0, 242.0, 234.0, 198.0]),
    ] {
        let fit = output_error_fit_from(
            &run.record(),
            &act,
            &cfg.chain.masses,
            &kk,
            &[0.2; 4],
            &OutputErrorOptions::default(),
        )
        .expect("fit");
        report(name, &cfg.chain, &fit);
    }
}

#[test]
fn diag_stress() {
    let chains = vec![
        (vec![0.2, 0.1], vec![400.0, 150.0], vec![0.3, 0.1]),
        (
            vec![0.1, 0.1, 0.1, 0.1, 0.1],
            vec![500.0, 400.0, 450.0, 300.0, 350.0],
            vec![0.2, 0.2, 0.1, 0.3, 0.2],
        ),
        (vec![0.3], vec![600.0], vec![0.5]),
        (
            vec![0.15, 0.15, 0.15],
            vec![150.0, 350.0, 250.0],
            vec![0.4, 0.1, 0.2],
        ),
        (
            vec![0.05, 0.2, 0.1],
            vec![200.0, 300.0, 120.0],
            vec![0.05, 0.3, 0.15],
        ),
    ];
    for (i, (m, k, b)) in chains.into_iter().enumerate() {
        let mut cfg = RigConfig::lab();
        cfg.chain = ChainParams {
            masses: m,
            stiffness: k,
            damping: b,
        };
        let model = ChainModel::true_model(&cfg);
        eprintln!("chain {i}: free modes {:?}", model.free_modes_hz());
        let ex = multisine(1.0, 14.0, 20, 0.4, 12.0, cfg.ts);
        let run = closed_loop(&cfg, 50.0, 2.0, &ex);
        eprintln!(
            "chain {i}: saturated {} peak {:.3}",
            run.saturated, run.peak_command
        );
        let t0 = Instant::now();
        let fit = output_error_fit(
            &run.record(),
            &truth_params(&cfg),
            &cfg.chain.masses,
            &OutputErrorOptions::default(),
        )
        .expect("fit");
        eprintln!("chain {i}: {:.2} s", t0.elapsed().as_secs_f64());
        report(&format!("chain{i}"), &cfg.chain, &fit);
    }
}

#[test]
fn diag_random() {
    let mut state = 12345u64;
    let mut rnd = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut fails = 0;
    for i in 0..10 {
        let n = 2 + (rnd() * 3.0) as usize;
        let m: Vec<f64> = (0..n).map(|_| 0.08 + 0.15 * rnd()).collect();
        let k: Vec<f64> = (0..n).map(|_| 120.0 + 380.0 * rnd()).collect();
        let b: Vec<f64> = (0..n).map(|_| 0.05 + 0.35 * rnd()).collect();
        let mut cfg = RigConfig::lab();
        cfg.chain = ChainParams {
            masses: m,
            stiffness: k,
            damping: b,
        };
        let model = ChainModel::true_model(&cfg);
        let ex = multisine(1.0, 14.0, 20, 0.4, 12.0, cfg.ts);
        let run = closed_loop(&cfg, 50.0, 2.0, &ex);
        let t0 = Instant::now();
        let fit = output_error_fit(
            &run.record(),
            &truth_params(&cfg),
            &cfg.chain.masses,
            &OutputErrorOptions::default(),
        )
        .expect("fit");
        let (ek, eb) = report(&format!("rnd{i}"), &cfg.chain, &fit);
        eprintln!(
            "rnd {i}: n {n} modes {:?} sat {} {:.2} s ek {ek:.2e} eb {eb:.2e}",
            model.free_modes_hz(),
            run.saturated,
            t0.elapsed().as_secs_f64()
        );
        if ek > 0.01 {
            fails += 1;
        }
    }
    eprintln!("random fails: {fails}");
}

#[test]
fn diag_one() {
    let mut state = 12345u64;
    let mut rnd = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let want: usize = std::env::var("RND").ok().and_then(|v| v.parse().ok()).unwrap_or(7);
    for i in 0..10 {
        let n = 2 + (rnd() * 3.0) as usize;
        let m: Vec<f64> = (0..n).map(|_| 0.08 + 0.15 * rnd()).collect();
        let k: Vec<f64> = (0..n).map(|_| 120.0 + 380.0 * rnd()).collect();
        let b: Vec<f64> = (0..n).map(|_| 0.05 + 0.35 * rnd()).collect();
        if i != want { continue; }
        let mut cfg = RigConfig::lab();
        cfg.chain = ChainParams { masses: m, stiffness: k, damping: b };
        eprintln!("truth {:?}", cfg.chain);
        let ex = multisine(1.0, 14.0, 20, 0.4, 12.0, cfg.ts);
        let run = closed_loop(&cfg, 50.0, 2.0, &ex);
        let fit = output_error_fit(&run.record(), &truth_params(&cfg), &cfg.chain.masses, &OutputErrorOptions::default()).expect("fit");
        report(&format!("rnd{i}"), &cfg.chain, &fit);
    }
}
