//! The rigid-axis identification with a known force constant (docs/method.md §4.1): an
//! independent closed-loop simulation, the measured EMPS record, and hostile inputs.

use flexlab_estimators::axis_id::{
    force_error, identify_axis, AxisIdConfig, AxisIdError, AxisIdentification, AxisRun,
    DriveTiming, Estimate, FrictionChoice, FrictionEstimate, FrictionModel,
};

// ---------------------------------------------------------------------------------------
// A small simulator of a rigid axis under EMPS's position loop, written for this test.

/// SplitMix64 uniforms in (0, 1] and Box–Muller normals.
struct Rng(u64);
impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 + f64::EPSILON
    }
    fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

#[derive(Clone, Copy)]
struct Truth {
    mass: f64,
    coulomb_pos: f64,
    coulomb_neg: f64,
    viscous_pos: f64,
    viscous_neg: f64,
    offset: f64,
}

const KF: f64 = 35.15065188248547;
const TS: f64 = 1e-3;
const KP: f64 = 160.18;
const KV: f64 = 243.45;
/// Encoder grid (EMPS's) and the Coulomb smoothing velocity of the simulated friction.
const QUANTUM: f64 = 5e-8;
const SMOOTHING: f64 = 2e-4;

impl Truth {
    fn friction(&self, v: f64) -> f64 {
        let (fc, fv) = if v >= 0.0 {
            (self.coulomb_pos, self.viscous_pos)
        } else {
            (self.coulomb_neg, self.viscous_neg)
        };
        fc * (v / SMOOTHING).tanh() + fv * v
    }
}

/// Bang-bang acceleration moves between positions, with dwells: `(position, velocity)` of
/// the reference at time `t` is not needed — the sampled reference is built directly.
fn reference(rng: &mut Rng, n: usize) -> Vec<f64> {
    let mut qg = Vec::with_capacity(n);
    let mut at = 0.0f64;
    let mut dir = 1.0;
    while qg.len() < n {
        // Dwell.
        let dwell = (0.3 + 0.4 * rng.uniform()) / TS;
        for _ in 0..dwell as usize {
            qg.push(at);
        }
        // A move of 0.08–0.2 m at 0.3–1.2 m/s², accelerating then decelerating.
        let dist = 0.08 + 0.12 * rng.uniform();
        let acc = 0.3 + 0.9 * rng.uniform();
        let half = (dist / acc).sqrt();
        let steps = (2.0 * half / TS).ceil() as usize;
        let start = at;
        for k in 1..=steps {
            let t = (k as f64 * TS).min(2.0 * half);
            let s = if t <= half {
                0.5 * acc * t * t
            } else {
                dist - 0.5 * acc * (2.0 * half - t).powi(2)
            };
            qg.push(start + dir * s);
        }
        at = start + dir * dist;
        dir = -dir;
    }
    qg.truncate(n);
    qg
}

/// `(encoder position, command)` per sample: RK4 with 10 sub-steps of
/// `M·q̈ = kf·u − f(q̇) − c + w`, `u` held over each interval, `w` a white force noise per
/// interval (0.5 N rms), the encoder `q + N(0, 2e-8)` rounded to the 5e-8 m grid, the
/// command EMPS's `vir = kp·kv·(qg − qm) − kv·q̇f` on that encoder.
fn simulate(truth: &Truth, seed: u64, n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut rng = Rng(seed);
    let qg = reference(&mut rng, n);
    let (mut q, mut v) = (0.0f64, 0.0f64);
    let (mut pos, mut cmd) = (Vec::with_capacity(n), Vec::with_capacity(n));
    let mut qf_prev = 0.0;
    let mut qm_prev = 0.0;
    let sub = 10;
    let h = TS / sub as f64;
    for (k, &target) in qg.iter().enumerate() {
        let qm = ((q + 2e-8 * rng.normal()) / QUANTUM).round() * QUANTUM;
        let qf = 0.5 * (qm + if k == 0 { qm } else { qm_prev });
        let dqf = if k == 0 { 0.0 } else { (qf - qf_prev) / TS };
        let u = KP * KV * (target - qm) - KV * dqf;
        pos.push(qm);
        cmd.push(u);
        (qm_prev, qf_prev) = (qm, qf);
        let push = KF * u - truth.offset + 0.5 * rng.normal();
        let acc = |v: f64| (push - truth.friction(v)) / truth.mass;
        for _ in 0..sub {
            let (k1q, k1v) = (v, acc(v));
            let (k2q, k2v) = (v + 0.5 * h * k1v, acc(v + 0.5 * h * k1v));
            let (k3q, k3v) = (v + 0.5 * h * k2v, acc(v + 0.5 * h * k2v));
            let (k4q, k4v) = (v + h * k3v, acc(v + h * k3v));
            q += h / 6.0 * (k1q + 2.0 * k2q + 2.0 * k3q + k4q);
            v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        }
    }
    (pos, cmd)
}

/// The simulated loop's bandwidth: `√(kp·kv·kf/M)` = 121 rad/s ≈ 19 Hz for M = 95 kg.
const BANDWIDTH_HZ: f64 = 20.0;

fn run<'a>(name: &'a str, position: &'a [f64], drive: &'a [f64]) -> AxisRun<'a> {
    AxisRun {
        name,
        position,
        drive,
        timing: DriveTiming::HeldCommand,
        kf: KF,
        kf_sigma: 0.0,
        ts: TS,
    }
}

fn values(id: &AxisIdentification) -> Vec<(&'static str, Estimate)> {
    let mut v = vec![("mass", id.mass)];
    match id.friction {
        FrictionEstimate::Symmetric { coulomb, viscous } => {
            v.push(("coulomb", coulomb));
            v.push(("viscous", viscous));
        }
        FrictionEstimate::Asymmetric {
            coulomb_pos,
            coulomb_neg,
            viscous_pos,
            viscous_neg,
            ..
        } => {
            v.push(("coulomb_pos", coulomb_pos));
            v.push(("coulomb_neg", coulomb_neg));
            v.push(("viscous_pos", viscous_pos));
            v.push(("viscous_neg", viscous_neg));
        }
    }
    v.push(("offset", id.offset));
    v
}

const SECONDS: usize = 25;

#[test]
fn a_simulated_asymmetric_axis_is_recovered_within_three_sigma_over_ten_seeds() {
    let truth = Truth {
        mass: 95.0,
        coulomb_pos: 22.0,
        coulomb_neg: 18.0,
        viscous_pos: 170.0,
        viscous_neg: 240.0,
        offset: -2.0,
    };
    let cfg = AxisIdConfig::for_bandwidth(BANDWIDTH_HZ);
    let mut worst = [0.0f64; 6];
    for seed in 1..=10u64 {
        let (pos, cmd) = simulate(&truth, seed, SECONDS * 1000);
        let id = identify_axis(&[run("sim", &pos, &cmd)], &cfg).unwrap();
        let test = id.test.expect("the asymmetric fit exists");
        assert_eq!(
            id.model.friction,
            FrictionModel::Asymmetric,
            "seed {seed}: W = {}",
            test.statistic
        );
        let expect = [
            truth.mass,
            truth.coulomb_pos,
            truth.coulomb_neg,
            truth.viscous_pos,
            truth.viscous_neg,
            truth.offset,
        ];
        let got = values(&id);
        let line: Vec<String> = got
            .iter()
            .zip(expect)
            .map(|((n, e), t)| {
                format!(
                    "{n} {:.3}±{:.3} ({:+.2}σ)",
                    e.value,
                    e.sigma,
                    (e.value - t) / e.sigma
                )
            })
            .collect();
        println!(
            "seed {seed}: {}; W {:.1}, cond {:.1}, residual {:.3} %",
            line.join(", "),
            test.statistic,
            id.condition_number,
            id.residual_pct
        );
        for (j, ((name, e), t)) in got.iter().zip(expect).enumerate() {
            let z = (e.value - t) / e.sigma;
            worst[j] = worst[j].max(z.abs());
            assert!(
                z.abs() <= 3.0,
                "seed {seed}: {name} {} ± {} against {t}",
                e.value,
                e.sigma
            );
        }
    }
    println!("worst |error|/σ per parameter: {worst:.2?}");
}

#[test]
fn a_simulated_symmetric_axis_is_found_symmetric_in_most_seeds() {
    let truth = Truth {
        mass: 95.0,
        coulomb_pos: 20.0,
        coulomb_neg: 20.0,
        viscous_pos: 205.0,
        viscous_neg: 205.0,
        offset: -3.0,
    };
    let cfg = AxisIdConfig::for_bandwidth(BANDWIDTH_HZ);
    let mut symmetric = 0;
    let seeds = 10;
    for seed in 1..=seeds {
        let (pos, cmd) = simulate(&truth, 100 + seed, SECONDS * 1000);
        let id = identify_axis(&[run("sim", &pos, &cmd)], &cfg).unwrap();
        let test = id.test.unwrap();
        println!(
            "seed {seed}: W {:.2}, p {:.3}, {:?}, mass {:.3} ± {:.3}",
            test.statistic, test.p_value, id.model.friction, id.mass.value, id.mass.sigma
        );
        if id.model.friction == FrictionModel::Symmetric {
            symmetric += 1;
            for (name, e) in values(&id) {
                let t = match name {
                    "mass" => truth.mass,
                    "coulomb" => truth.coulomb_pos,
                    "viscous" => truth.viscous_pos,
                    _ => truth.offset,
                };
                assert!(
                    (e.value - t).abs() <= 3.0 * e.sigma,
                    "seed {seed}: {name} {e:?} against {t}"
                );
            }
        }
    }
    println!("symmetric chosen in {symmetric} of {seeds} seeds");
    assert!(
        symmetric >= 8,
        "symmetric chosen in {symmetric} of {seeds} seeds"
    );
}

#[test]
fn the_force_constant_sigma_scales_every_estimate() {
    let truth = Truth {
        mass: 95.0,
        coulomb_pos: 20.0,
        coulomb_neg: 20.0,
        viscous_pos: 205.0,
        viscous_neg: 205.0,
        offset: -3.0,
    };
    let (pos, cmd) = simulate(&truth, 5, 10_000);
    let cfg = AxisIdConfig {
        friction: FrictionChoice::Symmetric,
        ..AxisIdConfig::for_bandwidth(BANDWIDTH_HZ)
    };
    let known = identify_axis(&[run("sim", &pos, &cmd)], &cfg).unwrap();
    let uncertain = identify_axis(
        &[AxisRun {
            kf_sigma: 0.01 * KF,
            ..run("sim", &pos, &cmd)
        }],
        &cfg,
    )
    .unwrap();
    for ((name, a), (_, b)) in values(&known).iter().zip(values(&uncertain)) {
        assert_eq!(a.value, b.value, "{name}");
        assert!(
            (b.sigma_kf - 0.01 * a.value.abs()).abs() <= 1e-9 * a.value.abs(),
            "{name}: {b:?}"
        );
        assert!(
            (b.sigma - a.sigma.hypot(b.sigma_kf)).abs() <= 1e-9 * b.sigma,
            "{name}"
        );
    }
}

// ---------------------------------------------------------------------------------------
// The EMPS record.

const EMPS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/emps/DATA_EMPS.csv"
);
const GTAU: f64 = 35.15065188248547;

/// `(qm, vir)` of the record, or `None` (with a note) when the file is absent.
fn emps() -> Option<(Vec<f64>, Vec<f64>)> {
    let text = match std::fs::read_to_string(EMPS) {
        Ok(t) => t,
        Err(e) => {
            println!("EMPS record not found at {EMPS} ({e}): skipped");
            return None;
        }
    };
    let mut lines = text.lines();
    assert_eq!(
        lines.next().map(str::trim),
        Some("t_s,qm_m,qg_m,vir_V,force_gtau_vir_N")
    );
    let (mut q, mut u) = (Vec::new(), Vec::new());
    for line in lines.filter(|l| !l.trim().is_empty()) {
        let f: Vec<f64> = line.split(',').map(|s| s.trim().parse().unwrap()).collect();
        assert_eq!(f.len(), 5, "{line}");
        q.push(f[1]);
        u.push(f[3]);
    }
    assert_eq!(q.len(), 24_841);
    Some((q, u))
}

fn emps_run<'a>(name: &'a str, q: &'a [f64], u: &'a [f64]) -> AxisRun<'a> {
    AxisRun {
        kf: GTAU,
        ..run(name, q, u)
    }
}

fn print_id(label: &str, id: &AxisIdentification) {
    let v: Vec<String> = values(id)
        .iter()
        .map(|(n, e)| format!("{n} {:.3} ± {:.3}", e.value, e.sigma))
        .collect();
    println!(
        "{label}: {}; {:?} (W {:.1}), cond {:.1}, residual {:.3} %, {} rows, {} at {} Hz, \
         decimation {:?}",
        v.join(", "),
        id.model.friction,
        id.test.map_or(f64::NAN, |t| t.statistic),
        id.condition_number,
        id.residual_pct,
        id.samples,
        id.method,
        id.cutoff_hz,
        id.decimation
    );
}

/// EMPS's loop: `√(kp·kv·gtau/M)` = 121 rad/s ≈ 19 Hz at the identified 95 kg.
const EMPS_BANDWIDTH_HZ: f64 = 20.0;

#[test]
fn the_emps_record_gives_a_sane_axis_that_validates_across_its_halves() {
    let Some((q, u)) = emps() else { return };
    for friction in [FrictionChoice::Auto, FrictionChoice::Symmetric] {
        let cfg = AxisIdConfig {
            friction,
            ..AxisIdConfig::for_bandwidth(EMPS_BANDWIDTH_HZ)
        };
        let id = identify_axis(&[emps_run("DATA_EMPS", &q, &u)], &cfg).unwrap();
        print_id(&format!("EMPS {friction:?}"), &id);
        assert!((10.0..=500.0).contains(&id.mass.value), "{:?}", id.mass);
        // Positive friction: in the asymmetric law, the Coulomb levels motion determines
        // (F_c+ + c, F_c− − c); EMPS never rests, so F_c± and c apart are not determined
        // (docs/method.md §4.1) and their σ says so.
        for (name, e) in values(&id) {
            if name.starts_with("viscous") || name == "coulomb" {
                assert!(e.value > 3.0 * e.sigma, "{name} {e:?}");
            }
            assert!(e.sigma > 0.0 && e.sigma.is_finite(), "{name} {e:?}");
        }
        if let FrictionEstimate::Asymmetric {
            level_pos,
            level_neg,
            ..
        } = id.friction
        {
            println!(
                "  F_c+ + c = {:.3} ± {:.3} N, F_c− − c = {:.3} ± {:.3} N, {} rest rows",
                level_pos.value, level_pos.sigma, level_neg.value, level_neg.sigma, id.rest_rows
            );
            for e in [level_pos, level_neg] {
                assert!(e.value > 3.0 * e.sigma, "{e:?}");
            }
        }
        // Measured 2.89 % (Auto: asymmetric) and 3.92 % (symmetric) at 40 Hz.
        assert!(id.residual_pct < 5.0, "{}", id.residual_pct);
        let h = q.len() / 2;
        let halves = [(&q[..h], &u[..h]), (&q[h..], &u[h..])];
        for (i, j) in [(0, 1), (1, 0)] {
            let fit = identify_axis(&[emps_run("half", halves[i].0, halves[i].1)], &cfg).unwrap();
            let (pct, rows) = force_error(
                &fit.model,
                &emps_run("other half", halves[j].0, halves[j].1),
                &cfg,
            )
            .unwrap();
            println!(
                "  {friction:?}: identified on half {i} (residual {:.3} %), force error on half \
                 {j}: {pct:.3} % over {rows} rows; mass {:.3} ± {:.3}",
                fit.residual_pct, fit.mass.value, fit.mass.sigma
            );
            assert!(rows > 1000);
            assert!(
                pct <= 1.15 * fit.residual_pct + 0.2,
                "out of sample {pct} % against {} % in sample",
                fit.residual_pct
            );
            assert!(
                (fit.mass.value - id.mass.value).abs() <= 3.0 * fit.mass.sigma.hypot(id.mass.sigma)
            );
        }
    }
}

// ---------------------------------------------------------------------------------------
// Hostile inputs: errors, never panics.

fn good() -> (Vec<f64>, Vec<f64>) {
    let truth = Truth {
        mass: 95.0,
        coulomb_pos: 20.0,
        coulomb_neg: 20.0,
        viscous_pos: 205.0,
        viscous_neg: 205.0,
        offset: -3.0,
    };
    simulate(&truth, 9, 4000)
}

#[test]
fn hostile_inputs_are_errors_that_name_the_run() {
    let cfg = AxisIdConfig::for_bandwidth(BANDWIDTH_HZ);
    let (pos, cmd) = good();
    assert!(identify_axis(&[run("ok", &pos, &cmd)], &cfg).is_ok());
    assert_eq!(identify_axis(&[], &cfg), Err(AxisIdError::NoRuns));

    let err = identify_axis(&[run("empty", &[], &[])], &cfg).unwrap_err();
    assert!(
        matches!(err, AxisIdError::TooShort { ref run, len: 0, .. } if run == "empty"),
        "{err}"
    );
    let err = identify_axis(&[run("short", &pos[..50], &cmd[..50])], &cfg).unwrap_err();
    assert!(matches!(err, AxisIdError::TooShort { .. }), "{err}");
    let err = identify_axis(&[run("lens", &pos, &cmd[..10])], &cfg).unwrap_err();
    assert!(
        matches!(err, AxisIdError::Lengths { ref run, position: 4000, drive: 10 } if run == "lens"),
        "{err}"
    );
    assert!(err.to_string().contains("`lens`"));

    for (field, index) in [("position", 1234usize), ("drive", 7)] {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let (mut p, mut c) = (pos.clone(), cmd.clone());
            if field == "position" {
                p[index] = bad;
            } else {
                c[index] = bad;
            }
            let err = identify_axis(&[run("nan", &p, &c)], &cfg).unwrap_err();
            assert!(
                matches!(err, AxisIdError::NotFinite { field: f, index: i, .. } if f == field && i == index),
                "{err}"
            );
        }
    }

    let constant = vec![0.1; 4000];
    let err = identify_axis(&[run("still", &constant, &cmd)], &cfg).unwrap_err();
    assert!(
        matches!(err, AxisIdError::Singular { ref runs, .. } if runs.contains("still")),
        "{err}"
    );
    // Moving one way only: the direction's own friction is all it can say.
    let ramp: Vec<f64> = (0..4000).map(|k| k as f64 * 1e-4).collect();
    for friction in [
        FrictionChoice::Auto,
        FrictionChoice::Symmetric,
        FrictionChoice::Asymmetric,
    ] {
        let c = AxisIdConfig { friction, ..cfg };
        let err = identify_axis(&[run("one way", &ramp, &cmd)], &c).unwrap_err();
        assert!(
            matches!(err, AxisIdError::Singular { .. }),
            "{friction:?}: {err}"
        );
    }
    let zero = vec![0.0; 4000];
    assert!(identify_axis(&[run("zero", &zero, &zero)], &cfg).is_err());
    let huge: Vec<f64> = (0..4000)
        .map(|k| if k % 2 == 0 { 1e308 } else { -1e308 })
        .collect();
    assert!(identify_axis(&[run("huge", &huge, &cmd)], &cfg).is_err());
    let huge_drive = vec![1e308; 4000];
    assert!(identify_axis(&[run("huge", &pos, &huge_drive)], &cfg).is_err());

    for (what, r) in [
        (
            "kf",
            AxisRun {
                kf: f64::NAN,
                ..run("kf", &pos, &cmd)
            },
        ),
        (
            "kf",
            AxisRun {
                kf: -1.0,
                ..run("kf", &pos, &cmd)
            },
        ),
        (
            "kf_sigma",
            AxisRun {
                kf_sigma: -1.0,
                ..run("kf", &pos, &cmd)
            },
        ),
        (
            "ts",
            AxisRun {
                ts: 0.0,
                ..run("ts", &pos, &cmd)
            },
        ),
        (
            "ts",
            AxisRun {
                ts: f64::NAN,
                ..run("ts", &pos, &cmd)
            },
        ),
        (
            "cutoff",
            AxisRun {
                ts: 0.1,
                ..run("slow", &pos, &cmd)
            },
        ),
    ] {
        let err = identify_axis(&[r], &cfg).unwrap_err();
        assert!(
            matches!(err, AxisIdError::InvalidRun { what: ref w, .. } if w.contains(what)),
            "{what}: {err}"
        );
    }
    for c in [
        AxisIdConfig {
            cutoff_hz: f64::NAN,
            ..cfg
        },
        AxisIdConfig {
            cutoff_hz: 0.0,
            ..cfg
        },
        AxisIdConfig {
            rest_fraction: 0.0,
            ..cfg
        },
        AxisIdConfig {
            sigma_block_s: f64::INFINITY,
            ..cfg
        },
        AxisIdConfig {
            significance: 1.0,
            ..cfg
        },
    ] {
        assert!(matches!(
            identify_axis(&[run("ok", &pos, &cmd)], &c),
            Err(AxisIdError::Config(_))
        ));
    }
    // Absurd but valid numbers: a tiny corner needs more samples than there are, a huge
    // decimation too.
    for c in [
        AxisIdConfig {
            cutoff_hz: 1e-300,
            ..cfg
        },
        AxisIdConfig {
            decimation: usize::MAX,
            ..cfg
        },
    ] {
        let err = identify_axis(&[run("ok", &pos, &cmd)], &c).unwrap_err();
        assert!(matches!(err, AxisIdError::TooShort { .. }), "{err}");
    }
    // A second run that is bad is named.
    let err = identify_axis(
        &[run("ok", &pos, &cmd), run("second", &pos, &cmd[..5])],
        &cfg,
    )
    .unwrap_err();
    assert!(err.to_string().contains("`second`"), "{err}");

    // Validation refuses what identification refuses, and a force that is zero throughout.
    let model = identify_axis(&[run("ok", &pos, &cmd)], &cfg).unwrap().model;
    assert!(force_error(&model, &run("lens", &pos, &cmd[..3]), &cfg).is_err());
    assert!(force_error(&model, &run("empty", &[], &[]), &cfg).is_err());
    let err = force_error(&model, &run("no force", &pos, &zero), &cfg).unwrap_err();
    assert!(
        matches!(err, AxisIdError::InvalidRun { ref run, .. } if run == "no force"),
        "{err}"
    );
}

#[test]
fn two_runs_stack_and_the_interval_current_timing_is_the_held_command_shifted() {
    let truth = Truth {
        mass: 95.0,
        coulomb_pos: 20.0,
        coulomb_neg: 20.0,
        viscous_pos: 205.0,
        viscous_neg: 205.0,
        offset: -3.0,
    };
    let (p1, c1) = simulate(&truth, 21, 12_000);
    let (p2, c2) = simulate(&truth, 22, 12_000);
    let cfg = AxisIdConfig {
        friction: FrictionChoice::Symmetric,
        ..AxisIdConfig::for_bandwidth(BANDWIDTH_HZ)
    };
    let both = identify_axis(&[run("a", &p1, &c1), run("b", &p2, &c2)], &cfg).unwrap();
    let one = identify_axis(&[run("a", &p1, &c1)], &cfg).unwrap();
    assert_eq!(both.decimation.len(), 2);
    assert!(both.samples > one.samples);
    assert!(both.mass.sigma < one.mass.sigma);
    // A held command `u_k` over [t_k, t_{k+1}) is the interval current of sample k + 1:
    // the same record written the other way gives the same estimates.
    let shifted: Vec<f64> = std::iter::once(c1[0])
        .chain(c1[..c1.len() - 1].iter().copied())
        .collect();
    let as_current = identify_axis(
        &[AxisRun {
            timing: DriveTiming::IntervalCurrent,
            ..run("a", &p1, &shifted)
        }],
        &cfg,
    )
    .unwrap();
    assert!((as_current.mass.value - one.mass.value).abs() < 1e-9 * one.mass.value);
}
