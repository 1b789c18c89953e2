//! Chain identification against the simulated rig's truth (docs/method.md §6).

use std::f64::consts::PI;
use std::time::Instant;

use flexlab_estimators::chain_id::{
    com_stiffness, measured_reaction_force, output_error_fit, output_error_fit_from,
    paper_rigid_estimate, paper_rigid_fit, simulate_reaction_force, ActuatorRecord, ChainFit,
    ChainIdError, ChainParam, OutputErrorOptions,
};
use flexlab_estimators::ActuatorParams;
use flexlab_model::{ChainModel, ChainParams, RigConfig};
use flexlab_rig::{Rig, RigOptions};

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
/// `φ_j = −π·j(j+1)/count`, scaled so its peak over `seconds` is `peak`.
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
         start k {:.1?} ({} starts)",
        fit.rms_residual,
        fit.rms_measured,
        fit.samples,
        fit.iterations,
        fit.converged,
        fit.start_stiffness,
        fit.starts_tried,
    );
    for w in &fit.warnings {
        eprintln!("{name}: warning: {w}");
    }
    for note in &fit.notes {
        eprintln!("{name}: note: {note}");
    }
    (ek, eb)
}

/// Relative error `est/truth − 1`.
fn rel(est: f64, truth: f64) -> f64 {
    est / truth - 1.0
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// Centred moving average of `2h+1` samples (a linear filter, applied to both sides).
fn moving_average(v: &[f64], h: usize) -> Vec<f64> {
    (h..v.len() - h)
        .map(|k| v[k - h..=k + h].iter().sum::<f64>() / (2 * h + 1) as f64)
        .collect()
}

/// The measured side of the output-error fit: from the actuator's balance alone (true
/// actuator parameters), `r` follows the rig's true reaction force at `t_j`; the raw
/// signal carries the encoder's second-difference noise, which a low-pass removes.
#[test]
fn measured_reaction_force_follows_the_rigs_truth() {
    let cfg = RigConfig::lab();
    let run = rich_run(&cfg, 50.0, 2.0, 0.4, 6.0);
    let r = measured_reaction_force(&run.record(), &ActuatorParams::from_rig_truth(&cfg))
        .expect("force");
    assert_eq!(r.start, 1);
    assert_eq!(r.values.len(), run.position.len() - 2);
    let truth: Vec<f64> = (0..r.values.len())
        .map(|i| run.true_force[r.start + i])
        .collect();
    let raw_err: Vec<f64> = r.values.iter().zip(&truth).map(|(a, b)| a - b).collect();
    let (rf, tf) = (moving_average(&r.values, 10), moving_average(&truth, 10));
    let err: Vec<f64> = rf.iter().zip(&tf).map(|(a, b)| a - b).collect();
    // Least-squares gain of r on the truth.
    let gain =
        rf.iter().zip(&tf).map(|(a, b)| a * b).sum::<f64>() / tf.iter().map(|b| b * b).sum::<f64>();
    eprintln!(
        "measured force: rms truth {:.4} N, raw error {:.4} N, 21-sample average error \
         {:.2e} N, gain {gain:.5}",
        rms(&truth),
        rms(&raw_err),
        rms(&err)
    );
    assert!(rms(&truth) > 0.3, "the chain must be loaded");
    assert!(
        rms(&err) < 0.01 * rms(&truth),
        "{} vs {}",
        rms(&err),
        rms(&truth)
    );
    assert!((gain - 1.0).abs() < 2e-3, "gain {gain}");
}

/// The model side: the true chain driven by the measured (quantised, piecewise-linear)
/// encoder position reproduces the rig's reaction force.
#[test]
fn simulated_force_of_the_true_chain_follows_the_rigs_truth() {
    let cfg = RigConfig::lab();
    let run = rich_run(&cfg, 50.0, 2.0, 0.4, 6.0);
    let c = &cfg.chain;
    let f = simulate_reaction_force(&c.masses, &c.stiffness, &c.damping, &run.position, cfg.ts)
        .expect("simulate");
    assert_eq!(f.values.len(), run.position.len() - 3);
    let truth: Vec<f64> = (0..f.values.len())
        .map(|i| run.true_force[f.start + i])
        .collect();
    let err: Vec<f64> = f.values.iter().zip(&truth).map(|(a, b)| a - b).collect();
    eprintln!(
        "simulated force: rms truth {:.4} N, rms error {:.2e} N",
        rms(&truth),
        rms(&err)
    );
    assert!(
        rms(&err) < 2e-3 * rms(&truth),
        "{} vs {}",
        rms(&err),
        rms(&truth)
    );
    assert_eq!(f.at(0), None);
    assert_eq!(f.at(1), Some(f.values[0]));
}

/// docs/method.md §6 on `lab`: every `k_j` within 0.5 %, every `b_j` within 5 %, and the
/// errors within a few of the reported σ.
#[test]
fn output_error_identifies_every_link_of_the_lab_chain() {
    let cfg = RigConfig::lab();
    let run = rich_run(&cfg, 50.0, 2.0, 0.4, 12.0);
    let act = ActuatorParams::from_rig_truth(&cfg);
    let t0 = Instant::now();
    let fit = output_error_fit(
        &run.record(),
        &act,
        &cfg.chain.masses,
        &OutputErrorOptions::default(),
    )
    .expect("fit");
    eprintln!("lab fit: {:.2} s", t0.elapsed().as_secs_f64());
    let (ek, eb) = report("lab", &cfg.chain, &fit);
    assert!(ek < 0.005, "stiffness error {ek}");
    assert!(eb < 0.05, "damping error {eb}");
    assert!(
        fit.converged && fit.warnings.is_empty(),
        "{:?}",
        fit.warnings
    );
    assert!(fit.notes.is_empty(), "{:?}", fit.notes);
    assert!(fit.rms_residual < 0.01 * fit.rms_measured);
    for j in 0..cfg.n() {
        let k_err = (fit.stiffness[j] - cfg.chain.stiffness[j]).abs();
        let b_err = (fit.damping[j] - cfg.chain.damping[j]).abs();
        assert!(
            k_err < 5.0 * fit.stiffness_sigma[j],
            "k_{j}: {k_err} vs σ {}",
            fit.stiffness_sigma[j]
        );
        assert!(
            b_err < 5.0 * fit.damping_sigma[j],
            "b_{j}: {b_err} vs σ {}",
            fit.damping_sigma[j]
        );
        // The white-residual σ is the smaller, over-optimistic one.
        assert!(fit.stiffness_sigma_white[j] < fit.stiffness_sigma[j]);
        assert!(fit.relative_sigma(ChainParam::Damping(j)).expect("σ") < 0.05);
    }
    assert_eq!(fit.chain_params(&cfg.chain.masses).stiffness, fit.stiffness);
    // Restarting from the result lands on the same estimate.
    let again = output_error_fit_from(
        &run.record(),
        &act,
        &cfg.chain.masses,
        &fit.stiffness,
        &fit.damping,
        &OutputErrorOptions::default(),
    )
    .expect("refit");
    for j in 0..cfg.n() {
        assert!(rel(again.stiffness[j], fit.stiffness[j]).abs() < 1e-5);
        assert!(rel(again.damping[j], fit.damping[j]).abs() < 1e-3);
    }
}

/// A non-uniform 4-mass chain (modes spread over the excitation band) is identified as
/// well, from a grid start that is far from it.
#[test]
fn output_error_identifies_a_non_uniform_four_mass_chain() {
    let mut cfg = RigConfig::lab();
    cfg.chain = ChainParams {
        masses: vec![0.12, 0.15, 0.18, 0.1],
        stiffness: vec![300.0, 220.0, 260.0, 180.0],
        damping: vec![0.25, 0.15, 0.2, 0.1],
    };
    cfg.validate("four-mass").expect("valid rig");
    let model = ChainModel::true_model(&cfg);
    let (free, clamped) = (model.free_modes_hz(), model.clamped_modes_hz());
    eprintln!("four-mass: free modes {free:.2?} Hz, clamped {clamped:.2?} Hz");
    // Sensible: every mode inside the 1–14 Hz excitation, none closer than 1.5 Hz.
    for m in [&free, &clamped] {
        assert!(m.iter().all(|f| (2.0..14.0).contains(f)), "{m:?}");
        assert!(m.windows(2).all(|w| w[1] - w[0] > 1.5), "{m:?}");
    }
    let run = rich_run(&cfg, 50.0, 2.0, 0.4, 12.0);
    let t0 = Instant::now();
    let fit = output_error_fit(
        &run.record(),
        &ActuatorParams::from_rig_truth(&cfg),
        &cfg.chain.masses,
        &OutputErrorOptions::default(),
    )
    .expect("fit");
    eprintln!("four-mass fit: {:.2} s", t0.elapsed().as_secs_f64());
    let (ek, eb) = report("four", &cfg.chain, &fit);
    assert!(ek < 0.005, "stiffness error {ek}");
    assert!(eb < 0.05, "damping error {eb}");
    assert!(fit.notes.is_empty() && fit.warnings.is_empty());
}

/// The light `sim` chain: the stiffnesses come out to well under 1 %; the damping is
/// reported with its σ, and where the data do not pin it down (a weak excitation) the
/// fit says so instead of printing a number as if it were known.
#[test]
fn sim_chain_damping_identifiability_is_reported() {
    let cfg = RigConfig::sim();
    let opts = OutputErrorOptions::default();
    for (label, peak) in [("rich", 0.1), ("weak", 0.006)] {
        let run = rich_run(&cfg, 20.0, 0.3, peak, 12.0);
        let fit = output_error_fit(
            &run.record(),
            &ActuatorParams::from_rig_truth(&cfg),
            &cfg.chain.masses,
            &opts,
        )
        .expect("fit");
        let (ek, eb) = report(&format!("sim {label}"), &cfg.chain, &fit);
        // The notes are exactly the parameters whose relative σ exceeds the threshold.
        for j in 0..cfg.n() {
            for p in [ChainParam::Stiffness(j), ChainParam::Damping(j)] {
                let rs = fit.relative_sigma(p).expect("σ");
                assert_eq!(
                    fit.is_poorly_identified(p),
                    rs.is_nan() || rs > opts.poor_relative_sigma
                );
            }
        }
        let flagged = (0..cfg.n())
            .filter(|&j| fit.is_poorly_identified(ChainParam::Damping(j)))
            .count();
        eprintln!("sim {label}: worst k error {ek:.2e}, worst b error {eb:.2e}, {flagged} damping(s) flagged");
        match label {
            "rich" => assert!(ek < 0.01, "stiffness error {ek}"),
            _ => {
                assert!(ek < 0.05, "stiffness error {ek}");
                assert!(flagged > 0, "a weak run must flag the damping");
                assert!((0..cfg.n()).all(|j| !fit.is_poorly_identified(ChainParam::Stiffness(j))));
            }
        }
    }
}

/// docs/method.md §6, flaw 1: with perfect signals (the chain's exact response to a slow
/// move, exact reaction force, no friction, noise or quantisation) the paper's estimate
/// is the centre-of-mass stiffness: 9/14 of `k` on the uniform 3-chain, not `k`.
#[test]
fn paper_estimate_on_ideal_signals_is_nine_fourteenths_of_k() {
    let cfg = RigConfig::lab();
    let (f, x, v) = ideal_rigid_move(&cfg.chain, cfg.ts, 0.02, 4.0, 5.0);
    let est = paper_rigid_fit(&f, &x, &v, &cfg.chain.masses, cfg.ts, None).expect("paper");
    let k = cfg.chain.stiffness[0];
    eprintln!(
        "paper, ideal: k {:.3} = {:.5}·k (9/14 = {:.5}), b {:.4}, cond {:.3}, peak {:.2} mN",
        est.k,
        est.k / k,
        9.0 / 14.0,
        est.b,
        est.condition_number,
        1e3 * est.peak_force
    );
    assert!((est.com_factor - 9.0 / 14.0).abs() < 1e-12);
    let want = com_stiffness(&cfg.chain.masses, &cfg.chain.stiffness).expect("k_c");
    assert!((want / k - 9.0 / 14.0).abs() < 1e-12);
    assert!(
        rel(est.k, want).abs() < 0.02,
        "k {} vs 9/14·k {want}",
        est.k
    );
    assert!(rel(est.k, k).abs() > 0.3, "the bias is real: {}", est.k / k);
    assert!(rel(est.k_first_link_if_uniform, k).abs() < 0.02);
    assert!(est.condition_number < 10.0);
    assert!(est.peak_force < 5e-3, "a slow move's force is a few mN");
    assert!(est.notes.iter().any(|n| n.contains("centre of mass")));
}

/// docs/method.md §6, flaw 2: on the simulated rig (PD tracking the same slow move,
/// reaction force from the paper's observer with friction and cogging compensated by
/// the true values) the estimate collapses, and the tool says so.
#[test]
fn paper_estimate_collapses_on_the_simulated_rig() {
    let cfg = RigConfig::lab();
    let mut rig = Rig::new(&cfg, RigOptions::default()).expect("rig");
    let (mut i, mut x, mut v, mut truth) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for s in 0..5000 {
        let a = rig.frame().actuator;
        i.push(a.current);
        x.push(a.position);
        v.push(a.velocity);
        truth.push(rig.true_reaction_force());
        let (r, _) = min_jerk(0.02, 4.0, s as f64 * cfg.ts);
        rig.step(50.0 * (r - a.position) - 2.0 * a.velocity);
        assert!(!rig.saturated());
    }
    let rec = ActuatorRecord {
        ts: cfg.ts,
        current: &i,
        position: &x,
        velocity: &v,
    };
    let est = paper_rigid_estimate(
        &rec,
        &ActuatorParams::from_rig_truth(&cfg),
        &cfg.chain.masses,
        cfg.g_reac,
    )
    .expect("paper");
    let k = cfg.chain.stiffness[0];
    let true_peak = truth.iter().fold(0.0f64, |a, f| a.max(f.abs()));
    eprintln!(
        "paper, rig: k {:.4} N/m = {:.4}·k (9/14·k expected at best), b {:.4}, cond {:.3}, \
         peak f̂ {:.2} mN vs true {:.2} mN",
        est.k,
        est.k / k,
        est.b,
        est.condition_number,
        1e3 * est.peak_force,
        1e3 * true_peak
    );
    for n in &est.notes {
        eprintln!("  note: {n}");
    }
    assert!(true_peak < 1e-2, "a slow move: {true_peak} N");
    assert!(rel(est.k, k).abs() > 0.2 && rel(est.k, 9.0 / 14.0 * k).abs() > 0.2);
    assert!(est.notes.iter().any(|n| n.contains("unreliable")));
}

/// Bad records and arguments are errors naming what is wrong, never panics.
#[test]
fn bad_inputs_are_errors() {
    let cfg = RigConfig::lab();
    let act = ActuatorParams::from_rig_truth(&cfg);
    let m = &cfg.chain.masses;
    let opts = OutputErrorOptions::default();
    let z = vec![0.0; 2000];
    let rec = |i: &'static [f64], x: &'static [f64], v: &'static [f64]| ActuatorRecord {
        ts: 1e-3,
        current: i,
        position: x,
        velocity: v,
    };
    let leak = |v: Vec<f64>| -> &'static [f64] { Box::leak(v.into_boxed_slice()) };
    let (zs, short) = (leak(z.clone()), leak(vec![0.0; 50]));
    let e = output_error_fit(&rec(zs, leak(vec![0.0; 1999]), zs), &act, m, &opts).unwrap_err();
    assert!(
        matches!(
            e,
            ChainIdError::LengthMismatch {
                what: "current",
                ..
            }
        ),
        "{e}"
    );
    let e = output_error_fit(&rec(short, short, short), &act, m, &opts).unwrap_err();
    assert!(matches!(e, ChainIdError::TooShort { .. }), "{e}");
    let mut nan = z.clone();
    nan[321] = f64::NAN;
    let e = output_error_fit(&rec(zs, leak(nan), zs), &act, m, &opts).unwrap_err();
    assert!(
        e.to_string().contains("position") && e.to_string().contains("321"),
        "{e}"
    );
    let e = output_error_fit(&rec(zs, zs, zs), &act, m, &opts).unwrap_err();
    assert!(
        matches!(e, ChainIdError::Degenerate { .. }),
        "a still run: {e}"
    );
    let bad_opts = OutputErrorOptions {
        cutoff_hz: 600.0,
        ..opts
    };
    let e = output_error_fit(&rec(zs, zs, zs), &act, m, &bad_opts).unwrap_err();
    assert!(e.to_string().contains("cutoff_hz"), "{e}");
    assert!(output_error_fit(&rec(zs, zs, zs), &act, &[], &opts).is_err());
    assert!(output_error_fit(&rec(zs, zs, zs), &act, &[0.1, -0.2], &opts).is_err());
    let bad_act = ActuatorParams {
        mass: f64::NAN,
        ..act
    };
    let e = output_error_fit(&rec(zs, zs, zs), &bad_act, m, &opts).unwrap_err();
    assert!(e.to_string().contains("actuator.mass"), "{e}");
    let bad_ts = ActuatorRecord {
        ts: -1.0,
        ..rec(zs, zs, zs)
    };
    assert!(output_error_fit(&bad_ts, &act, m, &opts).is_err());
    assert!(measured_reaction_force(&rec(short, short, &short[..49]), &act).is_err());
    assert!(simulate_reaction_force(m, &[1.0; 2], &[0.1; 3], &z, 1e-3).is_err());
    assert!(simulate_reaction_force(m, &[1.0, 1.0, -1.0], &[0.1; 3], &z, 1e-3).is_err());
    assert!(output_error_fit_from(&rec(zs, zs, zs), &act, m, &[1.0; 3], &[0.0; 3], &opts).is_err());
    assert!(paper_rigid_estimate(&rec(zs, zs, zs), &act, m, 0.0).is_err());
    let nominal = ActuatorParams::nominal(act.mass, act.kf, act.pitch);
    let e = paper_rigid_estimate(&rec(zs, zs, zs), &nominal, m, 50.0).unwrap_err();
    assert!(
        matches!(e, ChainIdError::Degenerate { .. }),
        "no motion: {e}"
    );
}

/// A single-mass chain on a short run: identified, and bit-for-bit repeatable.
#[test]
fn a_single_mass_chain_is_identified_deterministically() {
    let mut cfg = RigConfig::lab();
    cfg.chain = ChainParams::uniform(1, 0.3, 600.0, 0.5);
    let run = rich_run(&cfg, 50.0, 2.0, 0.4, 4.0);
    let go = || {
        output_error_fit(
            &run.record(),
            &ActuatorParams::from_rig_truth(&cfg),
            &cfg.chain.masses,
            &OutputErrorOptions::default(),
        )
        .expect("fit")
    };
    let (a, b) = (go(), go());
    let (ek, eb) = report("single", &cfg.chain, &a);
    assert!(ek < 0.005 && eb < 0.05);
    assert_eq!(a.stiffness[0].to_bits(), b.stiffness[0].to_bits());
    assert_eq!(a.damping[0].to_bits(), b.damping[0].to_bits());
    assert_eq!(
        a.stiffness_sigma[0].to_bits(),
        b.stiffness_sigma[0].to_bits()
    );
}

/// Minimum-jerk move of `d` metres over `t_move` seconds: position and velocity at `t`.
fn min_jerk(d: f64, t_move: f64, t: f64) -> (f64, f64) {
    let tau = (t / t_move).clamp(0.0, 1.0);
    let x = d * (10.0 * tau.powi(3) - 15.0 * tau.powi(4) + 6.0 * tau.powi(5));
    let v = if t < t_move {
        d / t_move * (30.0 * tau.powi(2) - 60.0 * tau.powi(3) + 30.0 * tau.powi(4))
    } else {
        0.0
    };
    (x, v)
}

/// Exact signals: the chain alone driven by the analytic actuator motion, RK4 with 20
/// sub-steps per sample; the true reaction force at every sample.
fn ideal_rigid_move(
    chain: &ChainParams,
    ts: f64,
    d: f64,
    t_move: f64,
    seconds: f64,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let n = chain.len();
    let (m, k, b) = (&chain.masses, &chain.stiffness, &chain.damping);
    let deriv = |z: &[f64], x0: f64, v0: f64, dz: &mut [f64]| {
        for i in 0..n {
            dz[i] = z[n + i];
            let (xl, vl) = if i == 0 {
                (x0, v0)
            } else {
                (z[i - 1], z[n + i - 1])
            };
            let left = k[i] * (xl - z[i]) + b[i] * (vl - z[n + i]);
            let right = if i + 1 < n {
                k[i + 1] * (z[i] - z[i + 1]) + b[i + 1] * (z[n + i] - z[n + i + 1])
            } else {
                0.0
            };
            dz[n + i] = (left - right) / m[i];
        }
    };
    let samples = (seconds / ts).round() as usize;
    let sub = 20;
    let h = ts / sub as f64;
    let mut z = vec![0.0; 2 * n];
    let (mut f, mut xs, mut vs) = (Vec::new(), Vec::new(), Vec::new());
    let mut k1 = vec![0.0; 2 * n];
    let mut k2 = k1.clone();
    let mut k3 = k1.clone();
    let mut k4 = k1.clone();
    let mut tmp = k1.clone();
    for s in 0..samples {
        let t = s as f64 * ts;
        let (x0, v0) = min_jerk(d, t_move, t);
        f.push(k[0] * (x0 - z[0]) + b[0] * (v0 - z[n]));
        xs.push(x0);
        vs.push(v0);
        for j in 0..sub {
            let t0 = t + j as f64 * h;
            let (xa, va) = min_jerk(d, t_move, t0);
            let (xm, vm) = min_jerk(d, t_move, t0 + 0.5 * h);
            let (xe, ve) = min_jerk(d, t_move, t0 + h);
            deriv(&z, xa, va, &mut k1);
            for i in 0..2 * n {
                tmp[i] = z[i] + 0.5 * h * k1[i];
            }
            deriv(&tmp, xm, vm, &mut k2);
            for i in 0..2 * n {
                tmp[i] = z[i] + 0.5 * h * k2[i];
            }
            deriv(&tmp, xm, vm, &mut k3);
            for i in 0..2 * n {
                tmp[i] = z[i] + h * k3[i];
            }
            deriv(&tmp, xe, ve, &mut k4);
            for i in 0..2 * n {
                z[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
    }
    (f, xs, vs)
}

/// Robustness of the start: pseudo-random chains (2–4 masses, stiffnesses 120–500 N/m in
/// any order, dampings 0.05–0.4 N·s/m; some modes above the 14 Hz excitation), each found
/// from the grid without knowing its shape.
#[test]
fn output_error_finds_random_non_uniform_chains() {
    let mut state = 12345u64;
    let mut rnd = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let t0 = Instant::now();
    for i in 0..8 {
        let n = 2 + (rnd() * 3.0) as usize;
        let masses: Vec<f64> = (0..n).map(|_| 0.08 + 0.15 * rnd()).collect();
        let stiffness: Vec<f64> = (0..n).map(|_| 120.0 + 380.0 * rnd()).collect();
        let damping: Vec<f64> = (0..n).map(|_| 0.05 + 0.35 * rnd()).collect();
        let mut cfg = RigConfig::lab();
        cfg.chain = ChainParams {
            masses,
            stiffness,
            damping,
        };
        let run = rich_run(&cfg, 50.0, 2.0, 0.4, 12.0);
        let fit = output_error_fit(
            &run.record(),
            &ActuatorParams::from_rig_truth(&cfg),
            &cfg.chain.masses,
            &OutputErrorOptions::default(),
        )
        .expect("fit");
        let modes = ChainModel::true_model(&cfg).free_modes_hz();
        eprintln!(
            "random chain {i}: {:?}, free modes {modes:.1?} Hz",
            cfg.chain
        );
        let (ek, eb) = report(&format!("random {i}"), &cfg.chain, &fit);
        assert!(ek < 0.005, "chain {i}: stiffness error {ek}");
        assert!(eb < 0.1, "chain {i}: damping error {eb}");
    }
    eprintln!("8 random chains: {:.1} s", t0.elapsed().as_secs_f64());
}
