//! The whole method on the simulated `lab` rig, judged against the rig's truth: the
//! figures of docs/method.md §4–§9.

use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_model::RigConfig;
use flexlab_pipeline::sim::run_sim;

#[test]
fn lab_session_meets_every_target() {
    let cfg = RigConfig::lab();
    let r = run_sim(&cfg).expect("sim");
    for c in &r.checks {
        eprintln!(
            "[{}] {} = {} (target {})",
            c.pass, c.name, c.value, c.target
        );
    }
    let failed: Vec<_> = r.checks.iter().filter(|c| !c.pass).collect();
    assert!(failed.is_empty(), "missed targets: {failed:#?}");
    assert!(r.checks.len() >= 11);

    // Actuator: both values within 0.1 % (also in the checks, asserted directly here).
    for v in &r.actuator.two_runs[..2] {
        assert!(v.error_pct.abs() < 0.1, "{v:?}");
    }
    // One run: only the ratio, and it says so.
    assert!(r.actuator.one_run_note.contains("only ratios"));
    // Paper chain estimate: far from k0 on the real rig, and its perfect-signal factor is
    // the centre-of-mass 9/14.
    assert!((r.chain.paper.com_factor - 9.0 / 14.0).abs() < 1e-9);
    assert!((r.chain.paper.k_over_true_k0 - 1.0).abs() > 0.2);
    // Output-error fit: every k_j within 1 %, b_j within 10 %.
    for l in &r.chain.fit {
        assert!(l.stiffness.error_pct.abs() < 1.0 && l.damping.error_pct.abs() < 10.0);
    }
    // All three observer variants are reported; arso-exact equals encoder, arso is worse.
    assert_eq!(r.observers.len(), 3);
    let worst = |v: ObserverVariant| {
        r.observers
            .iter()
            .find(|o| o.variant == v)
            .map(|o| o.errors.worst_max_pct())
            .unwrap()
    };
    let (enc, exact, arso) = (
        worst(ObserverVariant::Encoder),
        worst(ObserverVariant::ArsoExact),
        worst(ObserverVariant::Arso),
    );
    assert!(
        (enc - exact).abs() < 1e-3 * enc.max(1e-9),
        "{enc} vs {exact}"
    );
    // The paper's arso with its reaction-force noise tuned on the excitation run
    // (docs/method.md §7.1): the tuned noise no longer trusts f̂_reac more than the
    // encoder-only observer, and the two agree within 5 % on the validation run (with the
    // default noise arso was 2 % of the step, 100× worse).
    assert!(
        (arso - enc).abs() <= 0.05 * enc,
        "tuned arso against the encoder observer: {arso} vs {enc}"
    );
    // LQR against every baseline on the same rig (docs/method.md §8): each tuned baseline
    // settles before the last second, none as soon as the LQR; the advantage is stated
    // against the least-vibrating one.
    let c = &r.control;
    let lqr_settle = c.lqr.settling_time.expect("the LQR settles");
    assert!(lqr_settle <= 0.6);
    assert_eq!(c.lqr.saturated_samples, 0);
    let baselines = c.baselines();
    assert_eq!(baselines.len(), 4, "pid, pid-untuned, pid-zv, pid-zvd");
    for (name, m) in &baselines {
        let t = m.settling_time.unwrap_or(f64::INFINITY);
        if *name != "pid-untuned" {
            assert!(t <= 4.0 && m.saturated_samples == 0, "{name}: {m:?}");
        }
        assert!(
            t > lqr_settle,
            "{name} settles at {t} s, the LQR at {lqr_settle} s"
        );
    }
    let (best, ratio) = c.best_baseline.clone().expect("a best baseline");
    let least = baselines
        .iter()
        .map(|(_, m)| m.vibration_rms)
        .fold(f64::INFINITY, f64::min);
    assert!(
        (ratio - least / c.lqr.vibration_rms).abs() <= 1e-12 * ratio,
        "{best} {ratio}"
    );
}

#[test]
fn the_session_is_deterministic() {
    let cfg = RigConfig::lab();
    let a = run_sim(&cfg).expect("sim");
    let b = run_sim(&cfg).expect("sim");
    assert_eq!(
        a.control.lqr.residual_rms.to_bits(),
        b.control.lqr.residual_rms.to_bits()
    );
    assert_eq!(a, b);
}
