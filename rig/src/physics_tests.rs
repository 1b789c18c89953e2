//! The `[physics]` options (docs/method.md §1, "Physics the model does not have"), each
//! against an analytic result or an independent computation.

use super::*;
use flexlab_model::{expm, riccati::discrete_eigenvalues};
use nalgebra::{DMatrix, DVector};

use crate::tests::{ideal, sim};

fn physics(cfg: &mut RigConfig) -> &mut PhysicsConfig {
    sim(cfg).physics.get_or_insert_with(PhysicsConfig::default)
}

/// FNV-1a over the bits of every frame and true state of a 3000-sample run of the `lab`
/// preset (noise, friction, cogging, chain) under a command that saturates at times.
fn run_hash(cfg: &RigConfig) -> u64 {
    let mut rig = Rig::new(cfg, RigOptions::default()).expect("rig");
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |v: f64| {
        for b in v.to_bits().to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for k in 0..3000 {
        let u = 2.5 * (k as f64 * 0.013).sin() + 0.3 * (k as f64 * 0.21).cos();
        let f = rig.step(u).clone();
        eat(f.actuator.current);
        eat(f.actuator.position);
        eat(f.actuator.velocity);
        for &x in f.aux.iter().chain(rig.true_state()) {
            eat(x);
        }
        eat(rig.true_reaction_force());
    }
    h
}

/// The hash of [`run_hash`] on the `lab` preset, computed with the simulator as it was
/// before the `[physics]` table existed: without the table (or with it empty, or with every
/// option at its "off" value) the rig must give these bits.
const LAB_HASH_BEFORE_PHYSICS: u64 = 0xe97b_2f2e_7f38_8a29;

#[test]
fn without_physics_the_rig_is_bit_identical_to_before() {
    let cfg = RigConfig::lab();
    assert_eq!(run_hash(&cfg), LAB_HASH_BEFORE_PHYSICS);
    let mut empty = cfg.clone();
    physics(&mut empty);
    assert_eq!(run_hash(&empty), LAB_HASH_BEFORE_PHYSICS);
    let mut zero_delay = cfg.clone();
    physics(&mut zero_delay).delay_samples = Some(0);
    assert_eq!(run_hash(&zero_delay), LAB_HASH_BEFORE_PHYSICS);
    // Any option on changes the bits.
    let mut on = cfg.clone();
    physics(&mut on).delay_samples = Some(1);
    assert_ne!(run_hash(&on), LAB_HASH_BEFORE_PHYSICS);
}

#[test]
fn a_delay_of_d_samples_shifts_the_whole_response_by_exactly_d_samples() {
    for d in [1usize, 3, 10] {
        let base = RigConfig::lab();
        let mut delayed = base.clone();
        physics(&mut delayed).delay_samples = Some(d as u64);
        let mut a = Rig::new(&delayed, RigOptions::default()).unwrap();
        let mut b = Rig::new(&base, RigOptions::default()).unwrap();
        let u = |k: usize| 2.4 * (k as f64 * 0.011).sin() + 0.2 * (k as f64 * 0.3).sin();
        for k in 0..1500 {
            let fa = a.step(u(k)).clone();
            // The undelayed rig gets the same commands d samples later (zeros before).
            let fb = b.step(if k >= d { u(k - d) } else { 0.0 }).clone();
            assert_eq!(a.saturated(), u(k).abs() > base.current_limit);
            for (x, y) in [
                (fa.actuator.current, fb.actuator.current),
                (fa.actuator.position, fb.actuator.position),
                (fa.actuator.velocity, fb.actuator.velocity),
                (a.applied_current(), b.applied_current()),
            ]
            .into_iter()
            .chain(
                a.true_state()
                    .iter()
                    .copied()
                    .zip(b.true_state().iter().copied()),
            ) {
                assert_eq!(x.to_bits(), y.to_bits(), "d = {d}, sample {k}");
            }
        }
        assert!(a.true_state()[3].abs() > 1e-3, "the rig must have moved");
    }
}

#[test]
fn the_current_loop_follows_a_step_as_one_minus_exp() {
    let w = 2.0 * std::f64::consts::PI * 50.0;
    let mut cfg = ideal(RigConfig::lab());
    physics(&mut cfg).current_bandwidth = Some(w);
    let mut rig = Rig::new(&cfg, RigOptions::unloaded(0.0)).unwrap();
    let (c, ts) = (0.3, cfg.ts);
    let gain = cfg.true_kf() / cfg.true_mass();
    let mut worst = 0.0f64;
    for k in 1..=200 {
        let f = rig.step(c).clone();
        let t = k as f64 * ts;
        // The coil current at t_k, and the sensor: its mean over [t_{k−1}, t_k).
        let want = c * (1.0 - (-w * t).exp());
        assert!((rig.true_current() - want).abs() < 1e-14, "k {k}");
        let t0 = t - ts;
        let mean = c * (1.0 - (-w * t0).exp() * (1.0 - (-w * ts).exp()) / (w * ts));
        assert!((f.actuator.current - mean).abs() < 1e-14, "k {k}");
        assert!(f.actuator.current < rig.applied_current());
        // x(t) = (kf·c/m)·(t²/2 − t/ω + (1 − e^{−ωt})/ω²) for a free mass.
        let x = gain * c * (t * t / 2.0 - t / w + (1.0 - (-w * t).exp()) / (w * w));
        let err = (rig.true_state()[0] - x).abs();
        worst = worst.max(err / x);
        assert!(
            err < 1e-9 * x.abs() + 1e-12,
            "k {k}: {} vs {x}",
            rig.true_state()[0]
        );
    }
    eprintln!("worst relative position error {worst:e}");
    // The limit clips the command: the coil current approaches the limit, never beyond.
    for _ in 0..200 {
        rig.step(50.0);
        assert!(rig.saturated() && rig.true_current() <= cfg.current_limit);
    }
    assert!((rig.true_current() - cfg.current_limit).abs() < 1e-9);
}

/// Root of an increasing function on `[lo, hi]` by bisection.
fn bisect(f: impl Fn(f64) -> f64, mut lo: f64, mut hi: f64) -> f64 {
    assert!(f(lo) < 0.0 && f(hi) > 0.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if f(mid) > 0.0 {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    0.5 * (lo + hi)
}

#[test]
fn hardening_links_deflect_as_k_delta_one_plus_h_delta_squared_equals_the_force() {
    let h = 1e5;
    let mut cfg = ideal(RigConfig::lab());
    cfg.chain = flexlab_model::ChainParams::uniform(1, 0.15, 250.0, 6.7);
    physics(&mut cfg).spring_hardening = Some(h);
    let mut linear = cfg.clone();
    physics(&mut linear).spring_hardening = None;
    let current = 0.5;
    let (mut rig, mut lin) = (
        Rig::new(&cfg, RigOptions::default()).unwrap(),
        Rig::new(&linear, RigOptions::default()).unwrap(),
    );
    for _ in 0..2000 {
        rig.step(current);
        lin.step(current);
    }
    // Accelerating together at a = F/(m_m + m_1), the link carries m_1·a.
    let (m_m, m_1, k) = (cfg.true_mass(), 0.15, 250.0);
    let link = m_1 * cfg.true_kf() * current / (m_m + m_1);
    let want = bisect(|d| k * d * (1.0 + h * d * d) - link, 0.0, 1.0);
    let s = rig.true_state();
    let got = s[0] - s[1];
    assert!((got / want - 1.0).abs() < 1e-6, "{got} vs {want}");
    assert!(
        h * want * want > 0.3,
        "the hardening must matter: h·δ² = {}",
        h * want * want
    );
    // The reaction force is the link's force, and the linear spring deflects F/k.
    assert!((rig.true_reaction_force() / link - 1.0).abs() < 1e-6);
    let s = lin.true_state();
    assert!(((s[0] - s[1]) / (link / k) - 1.0).abs() < 1e-6);
}

/// The Stribeck friction curve, written out on its own.
fn stribeck_curve(fc: f64, vc: f64, b: f64, fs: f64, vs: f64, v: f64) -> f64 {
    (fc + fs * (-(v / vs) * (v / vs)).exp()) * (v / vc).tanh() + b * v
}

#[test]
fn stribeck_friction_holds_a_force_below_breakaway_and_lets_go_above() {
    let (fc, vc, b, fs, vs) = (0.05, 1e-3, 0.1, 0.05, 5e-3);
    let mut cfg = ideal(RigConfig::lab());
    {
        let t = &mut sim(&mut cfg).truth;
        t.coulomb = fc;
        t.coulomb_velocity = vc;
        t.viscous = b;
    }
    let coulomb_only = cfg.clone();
    {
        let p = physics(&mut cfg);
        p.stribeck_force = Some(fs);
        p.stribeck_velocity = Some(vs);
    }
    let kf = cfg.true_kf();
    let m = cfg.true_mass();
    let curve = |v: f64| stribeck_curve(fc, vc, b, fs, vs, v);
    let v0 = cfg.n() + 1;
    // The breakaway force: the curve's peak (below F_c + F_s because of the tanh).
    let (v_peak, peak) = (1..20000)
        .map(|i| i as f64 * 1e-6)
        .map(|v| (v, curve(v)))
        .fold((0.0, 0.0), |a, x| if x.1 > a.1 { x } else { a });
    assert!(peak > fc && peak < fc + fs, "peak {peak}");

    // Between F_c and the peak: a creep at the rising branch's v*, f(v*) = F, not motion.
    let force = 0.07;
    let v_star = bisect(|v| curve(v) - force, 0.0, v_peak);
    let mut rig = Rig::new(&cfg, RigOptions::unloaded(0.0)).unwrap();
    let mut plain = Rig::new(&coulomb_only, RigOptions::unloaded(0.0)).unwrap();
    for _ in 0..3000 {
        rig.step(force / kf);
        plain.step(force / kf);
    }
    let v = rig.true_state()[v0];
    assert!((v / v_star - 1.0).abs() < 1e-6, "{v} vs {v_star}");
    assert!(v < vc, "creep {v} m/s");
    // Coulomb friction alone lets the same force run away towards (F − F_c)/b_v.
    assert!(plain.true_state()[v0] > 0.1, "{}", plain.true_state()[v0]);

    // Above F_c + F_s: breakaway; once v ≫ v_s the Stribeck term is gone and
    // m·v̇ = F − F_c − b_v·v: v(t₂) = v∞ + (v(t₁) − v∞)·e^{−b_v·(t₂ − t₁)/m}.
    let force = 0.105;
    let mut rig = Rig::new(&cfg, RigOptions::unloaded(0.0)).unwrap();
    let mut v1 = None;
    let mut k1 = 0;
    for k in 1..=3000 {
        rig.step(force / kf);
        if v1.is_none() && rig.true_state()[v0] > 12.0 * vs {
            v1 = Some(rig.true_state()[v0]);
            k1 = k;
        }
    }
    let v1 = v1.expect("breakaway");
    let v_inf = (force - fc) / b;
    let dt = (3000 - k1) as f64 * cfg.ts;
    let want = v_inf + (v1 - v_inf) * (-b * dt / m).exp();
    let got = rig.true_state()[v0];
    assert!((got / want - 1.0).abs() < 1e-9, "{got} vs {want}");
}

/// The linear model of a rig with a compliant mount, built on its own: positions
/// `[x0, x1..xn, x_s]`, the viscous friction `b_v` between mover and stator.
fn mount_model(cfg: &RigConfig, ms: f64, ks: f64, bs: f64) -> DMatrix<f64> {
    let n = cfg.n();
    let q = n + 2; // mover, chain, stator
    let bv = cfg.simulator.as_ref().unwrap().truth.viscous;
    let mut mass = vec![cfg.true_mass()];
    mass.extend_from_slice(&cfg.chain.masses);
    mass.push(ms);
    let mut kk = DMatrix::<f64>::zeros(q, q);
    let mut dd = DMatrix::<f64>::zeros(q, q);
    let spring = |m: &mut DMatrix<f64>, i: usize, j: usize, v: f64| {
        m[(i, i)] += v;
        m[(j, j)] += v;
        m[(i, j)] -= v;
        m[(j, i)] -= v;
    };
    for j in 0..n {
        spring(&mut kk, j, j + 1, cfg.chain.stiffness[j]);
        spring(&mut dd, j, j + 1, cfg.chain.damping[j]);
    }
    spring(&mut dd, 0, q - 1, bv);
    kk[(q - 1, q - 1)] += ks;
    dd[(q - 1, q - 1)] += bs;
    let mut a = DMatrix::<f64>::zeros(2 * q, 2 * q);
    for i in 0..q {
        a[(i, q + i)] = 1.0;
        for j in 0..q {
            a[(q + i, j)] = -kk[(i, j)] / mass[i];
            a[(q + i, q + j)] = -dd[(i, j)] / mass[i];
        }
    }
    a
}

#[test]
fn a_compliant_mount_rings_at_the_coupled_systems_mount_frequency() {
    let (ms, fs_hz, bs) = (1.0, 40.0, 2.0);
    let ks = ms * (2.0 * std::f64::consts::PI * fs_hz).powi(2);
    let mut cfg = ideal(RigConfig::lab());
    sim(&mut cfg).truth.viscous = 3.0;
    {
        let p = physics(&mut cfg);
        p.mount_mass = Some(ms);
        p.mount_stiffness = Some(ks);
        p.mount_damping = Some(bs);
    }
    let mut rig = Rig::new(&cfg, RigOptions::default()).unwrap();
    // A 2 A pulse of two samples, then no current: a free response.
    rig.step(2.0);
    rig.step(2.0);
    let p = 2 * (cfg.n() + 1);
    let full = |rig: &Rig| {
        let (xs, vs) = rig.mount_state().expect("mounted");
        let s = rig.true_state();
        let n = cfg.n();
        let mut v: Vec<f64> = s[..=n].to_vec();
        v.push(xs);
        v.extend_from_slice(&s[n + 1..]);
        v.push(vs);
        DVector::from_vec(v)
    };
    let s0 = full(&rig);
    assert_eq!(s0.len(), p + 2);
    // The stator took the motor's reaction: it moves against the mover.
    assert!(s0[cfg.n() + 1] < 0.0 && s0[0] > 0.0);
    let samples = 2000;
    let mut encoder = Vec::with_capacity(samples);
    for _ in 0..samples {
        let f = rig.step(0.0).clone();
        let (xs, _) = rig.mount_state().unwrap();
        // The encoder reads the mover against the stator.
        let rel = rig.true_state()[0] - xs;
        let q = cfg.encoder_resolution;
        assert_eq!(f.actuator.position, (rel / q).round() * q);
        encoder.push(f.actuator.position);
    }
    // The whole free response is the linear system's e^{A·t}·s0.
    let a = mount_model(&cfg, ms, ks, bs);
    let t = samples as f64 * cfg.ts;
    let want = expm(&(&a * t)).unwrap() * &s0;
    let got = full(&rig);
    let scale = s0.amax();
    eprintln!(
        "free response vs e^(A·t): {:e} of {scale:e}",
        (&got - &want).amax()
    );
    assert!(
        (&got - &want).amax() < 1e-6 * scale,
        "{got} vs {want} (scale {scale})"
    );
    // Its mount eigenvalue: the one nearest to √(k_s/m_s); the encoder's spectrum peaks there.
    let w_s = (ks / ms).sqrt();
    let lambda = discrete_eigenvalues(&a)
        .unwrap()
        .into_iter()
        .min_by(|x, y| {
            (x.im.abs() - w_s)
                .abs()
                .total_cmp(&(y.im.abs() - w_s).abs())
        })
        .unwrap();
    let f_mode = lambda.im.abs() / (2.0 * std::f64::consts::PI);
    assert!((f_mode / fs_hz - 1.0).abs() < 0.05, "{f_mode} Hz");
    assert!(
        (f_mode / fs_hz - 1.0).abs() > 1e-4,
        "the mode must be coupled: {f_mode} Hz"
    );
    let mean = encoder.iter().sum::<f64>() / samples as f64;
    let power = |f: f64| {
        let (mut re, mut im) = (0.0, 0.0);
        for (k, x) in encoder.iter().enumerate() {
            let hann = 0.5 - 0.5 * (2.0 * std::f64::consts::PI * k as f64 / samples as f64).cos();
            let ph = 2.0 * std::f64::consts::PI * f * k as f64 * cfg.ts;
            re += hann * (x - mean) * ph.cos();
            im += hann * (x - mean) * ph.sin();
        }
        re * re + im * im
    };
    let (mut lo, mut hi) = (0.8 * fs_hz, 1.2 * fs_hz);
    let f_peak = (0..400)
        .map(|i| lo + (hi - lo) * i as f64 / 399.0)
        .max_by(|x, y| power(*x).total_cmp(&power(*y)))
        .unwrap();
    (lo, hi) = (f_peak - 0.1, f_peak + 0.1);
    let f_peak = (0..201)
        .map(|i| lo + (hi - lo) * i as f64 / 200.0)
        .max_by(|x, y| power(*x).total_cmp(&power(*y)))
        .unwrap();
    eprintln!("mount mode {f_mode} Hz (uncoupled {fs_hz} Hz), encoder peak {f_peak} Hz");
    assert!(
        (f_peak / f_mode - 1.0).abs() < 0.005,
        "{f_peak} vs {f_mode} Hz"
    );
}
