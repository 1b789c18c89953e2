//! The baselines tuned on the identified model (docs/method.md §8, "Baselines"), checked
//! against an independent continuous-time simulation of the same loop (RK4 on the
//! continuous plant, the integrator and the derivative filter as differential equations),
//! not the sampled code the tuning runs.

use flexlab_controller::{PidGains, RigidBodyLoop};
use flexlab_estimators::ActuatorParams;
use flexlab_model::{ChainModel, ChainParams, RigConfig};
use flexlab_pipeline::baseline::{alpha_grid, tune_baselines, BaselineSpec, Baselines};
use flexlab_pipeline::design::baseline_spec;
use flexlab_pipeline::PipelineParams;
use nalgebra::{DMatrix, DVector};

fn truth(cfg: &RigConfig) -> (ActuatorParams, ChainParams) {
    let p = PipelineParams::from_truth(cfg);
    (p.actuator, p.chain)
}

/// The design spec without encoder quantisation, so the sampled loop is linear.
fn linear_spec(cfg: &RigConfig) -> BaselineSpec {
    BaselineSpec {
        encoder_resolution: 0.0,
        ..baseline_spec(cfg)
    }
}

/// The continuous closed loop `ż = A_cl·z + b_r·r`, state `[x, v, I, ζ]` with the
/// derivative filter `ζ̇ = g_d·(x0 − ζ)`, `w = g_d·(x0 − ζ)`, `İ = r − x0`,
/// `u = −kp·x0 + ki·I − kd·w` (I-PD, set-point weight 0).
fn continuous_loop(
    actuator: &ActuatorParams,
    chain: &ChainParams,
    g: &PidGains,
) -> (DMatrix<f64>, DVector<f64>) {
    let model = ChainModel::new(actuator.mass, actuator.kf, chain.clone());
    let (a, b) = (model.a_matrix(), model.b_matrix());
    let n = a.nrows();
    let gd = g.derivative_corner.expect("own derivative");
    let mut m = DMatrix::zeros(n + 2, n + 2);
    m.view_mut((0, 0), (n, n)).copy_from(&a);
    for r in 0..n {
        let br = b[(r, 0)];
        m[(r, 0)] += br * (-g.kp - g.kd * gd);
        m[(r, n)] += br * g.ki;
        m[(r, n + 1)] += br * g.kd * gd;
    }
    m[(n, 0)] = -1.0;
    m[(n + 1, 0)] = gd;
    m[(n + 1, n + 1)] = -gd;
    let mut br = DVector::zeros(n + 2);
    br[n] = 1.0;
    (m, br)
}

/// Settling time (last exit from ±2 %, the same band the metrics use) of the last mass
/// (state index `tip`) for a step `r`, RK4 at `h` over `horizon`.
fn continuous_settling(
    m: &DMatrix<f64>,
    br: &DVector<f64>,
    tip: usize,
    r: f64,
    h: f64,
    horizon: f64,
) -> f64 {
    let f = |z: &DVector<f64>| m * z + br * r;
    let mut z = DVector::zeros(m.nrows());
    let steps = (horizon / h).round() as usize;
    let mut last_out = 0.0;
    for k in 0..steps {
        let k1 = f(&z);
        let k2 = f(&(&z + &k1 * (h / 2.0)));
        let k3 = f(&(&z + &k2 * (h / 2.0)));
        let k4 = f(&(&z + &k3 * h));
        z += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        if (z[tip] - r).abs() > 0.02 * r {
            last_out = (k + 1) as f64 * h;
        }
    }
    last_out
}

#[test]
fn the_tuned_pid_settles_as_the_continuous_loop_does() {
    for cfg in [RigConfig::lab(), RigConfig::sim()] {
        let (act, chain) = truth(&cfg);
        let spec = linear_spec(&cfg);
        let b = tune_baselines(&act, &chain, &spec).expect("baselines");
        let pid = &b.pid;
        let (m, br) = continuous_loop(&act, &chain, &pid.law.gains);
        let t_cont =
            continuous_settling(&m, &br, chain.masses.len(), spec.step, 1e-4, spec.horizon);
        let t_disc = pid.predicted.settling_time.expect("settles on the model");
        println!(
            "{}: α {:.3}, settling sampled {t_disc:.4} s, continuous {t_cont:.4} s",
            cfg.name, pid.alpha
        );
        // The sampled law lags the continuous one by about a sample and a half.
        assert!((t_disc - t_cont).abs() <= 0.01, "{t_disc} vs {t_cont}");
        assert!(t_disc < 1.0, "{t_disc}");
        assert!(pid.predicted.saturated_samples == 0 && pid.law.shaper.is_none());
    }
}

/// The chosen `α` is the best of the grid by the continuous loop too (within one grid step:
/// the sampled and continuous settling times differ by milliseconds).
#[test]
fn no_alpha_of_the_grid_settles_the_continuous_loop_clearly_sooner() {
    let cfg = RigConfig::lab();
    let (act, chain) = truth(&cfg);
    let spec = linear_spec(&cfg);
    let b = tune_baselines(&act, &chain, &spec).expect("baselines");
    let family = RigidBodyLoop {
        total_mass: act.mass + chain.masses.iter().sum::<f64>(),
        kf: act.kf,
        derivative_corner: b.pid.law.gains.derivative_corner.expect("own derivative"),
    };
    let chosen = {
        let (m, br) = continuous_loop(&act, &chain, &b.pid.law.gains);
        continuous_settling(&m, &br, chain.masses.len(), spec.step, 2e-4, spec.horizon)
    };
    for alpha in alpha_grid(&family) {
        let g = family.place(alpha).expect("placed").gains;
        let (m, br) = continuous_loop(&act, &chain, &g);
        if !m.complex_eigenvalues().iter().all(|l| l.re < 0.0) {
            continue;
        }
        let t = continuous_settling(&m, &br, chain.masses.len(), spec.step, 2e-4, spec.horizon);
        assert!(
            t >= chosen - 0.01,
            "α {alpha} settles at {t} s, the chosen at {chosen} s"
        );
    }
}

/// The last mass's vibration (RMS about its mean over the last second) of the continuous
/// loop driven by the set-point `r(t)`, RK4 at `h` (the set-point held over each step).
fn continuous_vibration(
    m: &DMatrix<f64>,
    br: &DVector<f64>,
    tip: usize,
    r: &dyn Fn(f64) -> f64,
    h: f64,
    horizon: f64,
) -> f64 {
    let mut z = DVector::zeros(m.nrows());
    let steps = (horizon / h).round() as usize;
    let tail = (1.0 / h).round() as usize;
    let mut last = Vec::with_capacity(tail);
    for k in 0..steps {
        let rk = r(k as f64 * h);
        let f = |z: &DVector<f64>| m * z + br * rk;
        let k1 = f(&z);
        let k2 = f(&(&z + &k1 * (h / 2.0)));
        let k3 = f(&(&z + &k2 * (h / 2.0)));
        let k4 = f(&(&z + &k3 * h));
        z += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        if k + tail >= steps {
            last.push(z[tip]);
        }
    }
    let mean = last.iter().sum::<f64>() / last.len() as f64;
    (last.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / last.len() as f64).sqrt()
}

/// Each shaped baseline is the PID's own loop behind one shaper per lightly damped mode of
/// that loop: the design modes are the continuous closed loop's modes with `ζ < 1/√2`
/// (within 1 % in frequency and 0.01 in damping ratio), the shaper leaves each of them
/// less than 5 % of its unshaped residual, and on the continuous loop the shaped step
/// leaves less than half the PID's vibration in the last second.
#[test]
fn each_shaper_cancels_every_lightly_damped_mode_of_the_pids_own_loop() {
    let cfg = RigConfig::lab();
    let (act, chain) = truth(&cfg);
    let spec = baseline_spec(&cfg);
    let b: Baselines = tune_baselines(&act, &chain, &spec).expect("baselines");
    let (m, br) = continuous_loop(&act, &chain, &b.pid.law.gains);
    let mut ringing: Vec<(f64, f64)> = m
        .complex_eigenvalues()
        .iter()
        .filter(|l| l.im > 0.0)
        .map(|l| (l.norm(), -l.re / l.norm()))
        .filter(|(_, z)| *z < std::f64::consts::FRAC_1_SQRT_2)
        .collect();
    ringing.sort_by(|x, y| x.0.total_cmp(&y.0));
    let step = spec.step;
    let h = 1e-4;
    let unshaped = continuous_vibration(&m, &br, chain.masses.len(), &|_| step, h, spec.horizon);
    for t in [&b.zv, &b.zvd] {
        let t = t.as_ref().expect("a shaped baseline");
        assert_eq!(t.law.gains, b.pid.law.gains, "the PID's own loop");
        assert_eq!(t.alpha.to_bits(), b.pid.alpha.to_bits());
        let s = t.law.shaper.as_ref().expect("a shaper");
        assert_eq!(
            s.modes.len(),
            ringing.len(),
            "{:?} against {ringing:?}",
            s.modes
        );
        for (mode, (wn, zeta)) in s.modes.iter().zip(&ringing) {
            assert!(
                (wn - mode.omega_n).abs() <= 0.01 * wn,
                "{mode:?} against {wn}"
            );
            assert!((zeta - mode.zeta).abs() <= 0.01, "{mode:?} against {zeta}");
            let left = s.residual_vibration(
                flexlab_controller::Mode {
                    omega_n: *wn,
                    zeta: *zeta,
                },
                spec.ts,
            );
            assert!(left < 0.05, "{:?} leaves {left} of mode {wn} rad/s", s.kind);
        }
        // The shaped set-point, impulse by impulse, on the continuous loop.
        let shaped = |time: f64| -> f64 {
            s.amplitudes
                .iter()
                .zip(&s.delays)
                .filter(|(_, d)| **d as f64 * spec.ts <= time + 1e-12)
                .map(|(a, _)| a * step)
                .sum()
        };
        let v = continuous_vibration(&m, &br, chain.masses.len(), &shaped, h, spec.horizon);
        println!(
            "{:?}: {} modes, {} impulses over {} samples; continuous vibration {v:.3e} m \
             against the PID's {unshaped:.3e} m; predicted settling {:?}",
            s.kind,
            s.modes.len(),
            s.amplitudes.len(),
            s.duration(),
            t.predicted.settling_time
        );
        assert!(v < 0.5 * unshaped, "{v} against {unshaped}");
    }
}

/// A rigid axis (no chain) has baselines too: the tip is the actuator.
#[test]
fn a_rigid_axis_has_baselines() {
    let act = ActuatorParams {
        mass: 94.9,
        kf: 35.15,
        ..PipelineParams::from_truth(&RigConfig::lab()).actuator
    };
    let chain = ChainParams {
        masses: vec![],
        stiffness: vec![],
        damping: vec![],
    };
    let spec = BaselineSpec {
        ts: 1e-3,
        current_limit: 10.0,
        step: 0.1,
        horizon: 5.0,
        encoder_resolution: 0.0,
    };
    let b = tune_baselines(&act, &chain, &spec).expect("baselines");
    let (m, br) = continuous_loop(&act, &chain, &b.pid.law.gains);
    let t_cont = continuous_settling(&m, &br, 0, spec.step, 1e-4, spec.horizon);
    let t = b.pid.predicted.settling_time.expect("settles");
    println!(
        "rigid axis: α {:.3}, settling {t} s (continuous {t_cont} s), peak {} A",
        b.pid.alpha, b.pid.predicted.peak_current
    );
    assert!((t - t_cont).abs() <= 0.01, "{t} vs {t_cont}");
    assert!(b.pid.predicted.peak_current < spec.current_limit);
    // Its loop's poles are real (no mode to shape): no shaped baseline.
    assert!(b.zv.is_none() && b.zvd.is_none());
}
