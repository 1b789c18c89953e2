//! The state observers on the full simulated `lab` rig (chain attached, friction, cogging,
//! current noise, encoder quantisation) against the rig's true state (docs/method.md §7, §9).
//!
//! Excitation: a test-local PD on the actuator (`u = kp·(r − x0) − kd·v0`, drive velocity)
//! tracking a 15 mm step at 0.2 s, plus a Schroeder-phased multi-sine of 15 frequencies
//! 1–14 Hz on the current. The observers are designed from the true chain model; the
//! compensation force is the rig's true friction and cogging at (x0, drive velocity), or 0.

use flexlab_estimators::actuator::ActuatorParams;
use flexlab_estimators::rfob::ReactionForceObserver;
use flexlab_estimators::state_observer::{
    ObserverInput, ObserverNoise, ObserverSpec, ObserverVariant, StateObserver,
};
use flexlab_model::{ChainModel, RigConfig};
use flexlab_rig::{Rig, RigOptions};

const STEP: f64 = 0.015;
const STEP_TIME: f64 = 0.2;
const DURATION: f64 = 9.0;
const CONVERGENCE: f64 = 1.0;
const KP: f64 = 50.0;
const KD: f64 = 2.0;

/// Schroeder-phased multi-sine, scaled to a given peak.
struct Multisine {
    freqs: Vec<f64>,
    phases: Vec<f64>,
    amp: f64,
}

impl Multisine {
    fn new(f_lo: f64, f_hi: f64, count: usize, peak: f64) -> Self {
        let freqs: Vec<f64> = (0..count)
            .map(|i| f_lo + (f_hi - f_lo) * i as f64 / (count - 1) as f64)
            .collect();
        let k = count as f64;
        let phases: Vec<f64> = (0..count)
            .map(|i| -std::f64::consts::PI * (i as f64) * (i as f64 + 1.0) / k)
            .collect();
        let mut ms = Self {
            freqs,
            phases,
            amp: 1.0,
        };
        let raw_peak = (0..20_000)
            .map(|i| ms.value(i as f64 * 5e-4).abs())
            .fold(0.0, f64::max);
        ms.amp = peak / raw_peak;
        ms
    }

    fn value(&self, t: f64) -> f64 {
        self.freqs
            .iter()
            .zip(&self.phases)
            .map(|(f, p)| (2.0 * std::f64::consts::PI * f * t + p).sin())
            .sum::<f64>()
            * self.amp
    }
}

/// Error statistics of one observer after the convergence time.
#[derive(Debug, Clone)]
struct Stats {
    label: String,
    max_x: Vec<f64>,
    sq_x: Vec<f64>,
    max_v: Vec<f64>,
    sq_v: Vec<f64>,
    count: usize,
}

impl Stats {
    fn new(label: String, p: usize) -> Self {
        Self {
            label,
            max_x: vec![0.0; p],
            sq_x: vec![0.0; p],
            max_v: vec![0.0; p],
            sq_v: vec![0.0; p],
            count: 0,
        }
    }

    fn add(&mut self, truth: &[f64], est: &[f64]) {
        let p = self.max_x.len();
        for j in 0..p {
            let ex = (truth[j] - est[j]).abs();
            let ev = (truth[p + j] - est[p + j]).abs();
            self.max_x[j] = self.max_x[j].max(ex);
            self.sq_x[j] += ex * ex;
            self.max_v[j] = self.max_v[j].max(ev);
            self.sq_v[j] += ev * ev;
        }
        self.count += 1;
    }

    fn rms_x(&self, j: usize) -> f64 {
        (self.sq_x[j] / self.count as f64).sqrt()
    }

    fn rms_v(&self, j: usize) -> f64 {
        (self.sq_v[j] / self.count as f64).sqrt()
    }
}

struct Observed {
    obs: StateObserver,
    compensated: bool,
    stats: Stats,
}

struct Outcome {
    runs: Vec<Observed>,
    peak_v: Vec<f64>,
    /// Largest |x̂_arso-exact − x̂_encoder| (m) per mass, per compensation setting.
    exact_vs_encoder: [f64; 2],
    max_current: f64,
    saturated: bool,
}

fn spec(cfg: &RigConfig, variant: ObserverVariant, noise: ObserverNoise) -> ObserverSpec {
    ObserverSpec {
        noise,
        ..ObserverSpec::for_rig(cfg, variant)
    }
}

/// Run the rig once (the PD reads only the drive, so the trajectory does not depend on the
/// observers) and feed every observer from the same samples.
fn run(designs: Vec<(String, ObserverSpec, bool)>) -> Outcome {
    let cfg = RigConfig::lab();
    let model = ChainModel::true_model(&cfg);
    let p = model.n() + 1;
    let params = ActuatorParams::from_rig_truth(&cfg);
    let mut rig = Rig::new(&cfg, RigOptions::default()).unwrap();
    let ms = Multisine::new(1.0, 14.0, 15, 0.3);
    let mut rfob = [
        ReactionForceObserver::new(params, cfg.g_reac, cfg.ts, false),
        ReactionForceObserver::new(params, cfg.g_reac, cfg.ts, true),
    ];
    let mut runs: Vec<Observed> = designs
        .into_iter()
        .map(|(label, s, compensated)| {
            let obs = StateObserver::design(&model, &s)
                .unwrap_or_else(|e| panic!("{label}: design failed: {e}"));
            Observed {
                obs,
                compensated,
                stats: Stats::new(label, p),
            }
        })
        .collect();
    let first = rig.frame().actuator;
    for r in &mut rfob {
        r.step(first.current, first.position, first.velocity);
    }
    for o in &mut runs {
        o.obs.reset_to(first.position);
    }
    let steps = (DURATION / cfg.ts).round() as usize;
    let mut peak_v = vec![0.0f64; p];
    let mut exact_vs_encoder = [0.0f64; 2];
    let (mut max_current, mut saturated) = (0.0f64, false);
    let mut sample = first;
    for k in 0..steps {
        let t = k as f64 * cfg.ts;
        let r = if t >= STEP_TIME { STEP } else { 0.0 };
        let u = KP * (r - sample.position) - KD * sample.velocity + ms.value(t);
        sample = rig.step(u).actuator;
        saturated |= rig.saturated();
        max_current = max_current.max(rig.applied_current().abs());
        let t_now = (k + 1) as f64 * cfg.ts;
        let f_hat = [
            rfob[0].step(sample.current, sample.position, sample.velocity),
            rfob[1].step(sample.current, sample.position, sample.velocity),
        ];
        let comp = params.parasitic_force(sample.position, sample.velocity);
        let truth = rig.true_state();
        let judged = t_now >= CONVERGENCE;
        for o in &mut runs {
            let c = usize::from(o.compensated);
            let input = ObserverInput {
                current: sample.current,
                position: sample.position,
                velocity: sample.velocity,
                reaction_force: f_hat[c],
                compensation_force: if o.compensated { comp } else { 0.0 },
            };
            let est = o.obs.step(&input);
            if judged {
                o.stats.add(truth, est);
            }
        }
        if judged {
            for j in 0..p {
                peak_v[j] = peak_v[j].max(truth[p + j].abs());
            }
            // Pairs designed with the same noise: the first encoder and arso-exact runs of
            // each compensation setting.
            for c in [false, true] {
                let find = |v: ObserverVariant| {
                    runs.iter()
                        .find(|o| o.compensated == c && o.obs.variant() == v)
                        .map(|o| o.obs.estimate())
                };
                if let (Some(a), Some(b)) = (
                    find(ObserverVariant::Encoder),
                    find(ObserverVariant::ArsoExact),
                ) {
                    for j in 0..p {
                        let d = (a[j] - b[j]).abs();
                        exact_vs_encoder[usize::from(c)] = exact_vs_encoder[usize::from(c)].max(d);
                    }
                }
            }
        }
    }
    Outcome {
        runs,
        peak_v,
        exact_vs_encoder,
        max_current,
        saturated,
    }
}

fn print_table(out: &Outcome) {
    let p = out.peak_v.len();
    println!(
        "after {CONVERGENCE} s, {DURATION} s run, step {} mm; peak |v_j| = {:?} m/s; max |i| = {:.3} A",
        STEP * 1e3,
        out.peak_v.iter().map(|v| format!("{v:.4}")).collect::<Vec<_>>(),
        out.max_current
    );
    println!(
        "{:<34} {:>5} {:>10} {:>10} {:>8} {:>8} {:>10} {:>10} {:>7} {:>7}",
        "observer",
        "mass",
        "max|ex| µm",
        "rms ex µm",
        "max %",
        "rms %",
        "max|ev|",
        "rms ev",
        "max %v",
        "rms %v"
    );
    for o in &out.runs {
        let s = &o.stats;
        for j in 0..p {
            println!(
                "{:<34} {:>5} {:>10.2} {:>10.2} {:>8.3} {:>8.3} {:>10.5} {:>10.5} {:>7.2} {:>7.2}",
                if j == 0 { s.label.as_str() } else { "" },
                if j == 0 {
                    "x0".to_string()
                } else {
                    format!("m{j}")
                },
                s.max_x[j] * 1e6,
                s.rms_x(j) * 1e6,
                100.0 * s.max_x[j] / STEP,
                100.0 * s.rms_x(j) / STEP,
                s.max_v[j],
                s.rms_v(j),
                100.0 * s.max_v[j] / out.peak_v[j],
                100.0 * s.rms_v(j) / out.peak_v[j],
            );
        }
    }
    println!(
        "max |x̂(arso-exact) − x̂(encoder)| over all masses: uncompensated {:.3e} m, compensated {:.3e} m",
        out.exact_vs_encoder[0],
        out.exact_vs_encoder[1]
    );
}

/// All three variants, with and without compensation, on one rig run; the best variant
/// meets the requirement on every chain mass, `arso-exact` equals `encoder`, and the
/// paper's `arso` trusting `f̂_reac` is worse.
#[test]
fn observers_track_the_true_chain_state_on_the_lab_rig() {
    let cfg = RigConfig::lab();
    let base = ObserverNoise::for_rig(&cfg);
    let trusting = ObserverNoise {
        reaction_std: 2e-3,
        ..base
    };
    let mut designs = Vec::new();
    for comp in [false, true] {
        let tag = if comp { "comp" } else { "no comp" };
        for v in ObserverVariant::ALL {
            designs.push((format!("{v} ({tag})"), spec(&cfg, v, base), comp));
        }
        designs.push((
            format!("arso σr=2mN ({tag})"),
            spec(&cfg, ObserverVariant::Arso, trusting),
            comp,
        ));
    }
    let out = run(designs);
    print_table(&out);
    assert!(
        !out.saturated && out.max_current < 1.9,
        "must not saturate: {}",
        out.max_current
    );
    let p = out.peak_v.len();
    let stats = |label: &str| {
        &out.runs
            .iter()
            .find(|o| o.stats.label == label)
            .unwrap_or_else(|| panic!("{label}"))
            .stats
    };
    // Requirement on the best variant (encoder, compensated and not): every chain mass.
    for label in ["encoder (comp)", "encoder (no comp)"] {
        let s = stats(label);
        for j in 1..p {
            assert!(
                s.max_x[j] <= 0.015 * STEP,
                "{label} m{j}: max {}",
                s.max_x[j]
            );
            assert!(
                s.rms_x(j) <= 0.005 * STEP,
                "{label} m{j}: rms {}",
                s.rms_x(j)
            );
        }
    }
    // arso-exact adds nothing to the encoder: the estimates agree far inside the errors.
    for (c, label) in [(0, "encoder (no comp)"), (1, "encoder (comp)")] {
        let s = stats(label);
        let scale = (1..p).map(|j| s.rms_x(j)).fold(f64::INFINITY, f64::min);
        assert!(
            out.exact_vs_encoder[c] < 0.05 * scale,
            "arso-exact vs encoder {} vs rms error {scale}",
            out.exact_vs_encoder[c]
        );
    }
    // Trusting f̂_reac through the simplified output model makes the estimates worse.
    for tag in ["no comp", "comp"] {
        let enc = stats(&format!("encoder ({tag})"));
        let arso = stats(&format!("arso σr=2mN ({tag})"));
        let worst = |s: &Stats| (1..p).map(|j| s.rms_x(j)).fold(0.0, f64::max);
        assert!(
            worst(arso) > 2.0 * worst(enc),
            "{tag}: arso {} vs encoder {}",
            worst(arso),
            worst(enc)
        );
    }
}
