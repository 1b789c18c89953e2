//! Observer validation is out of sample (docs/method.md §9): the validation run is not an
//! identification run, its current noise and its multi-sine differ from every
//! identification run's, and the report names the sessions it identified and judged on.

use flexlab_model::RigConfig;
use flexlab_pipeline::experiment::{Experiment, PdExcitation};
use flexlab_pipeline::sim::{identification_runs, validate_observers, validation_run, SimError};
use flexlab_pipeline::{PipelineParams, Trace};

/// The current noise the rig added at each sample: measured current minus the current
/// held over the previous interval (the command, clipped at the limit).
fn noise(t: &Trace, limit: f64) -> Vec<f64> {
    (1..t.len())
        .map(|k| t.current[k] - t.command[k - 1].clamp(-limit, limit))
        .collect()
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let dot = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>();
    dot(a, b) / (dot(a, a) * dot(b, b)).sqrt()
}

fn multisine(d: &PdExcitation, ts: f64, samples: usize) -> Vec<f64> {
    let m = d.multisine.as_ref().expect("a multi-sine");
    (0..samples).map(|k| m.value(k as f64 * ts)).collect()
}

#[test]
fn validation_uses_neither_an_identification_session_nor_its_noise() {
    for cfg in [RigConfig::lab(), RigConfig::sim()] {
        let ids = identification_runs(&cfg).expect("identification runs");
        let val = validation_run(&cfg).expect("validation run");
        let limit = cfg.current_limit;
        assert_eq!(
            val.saturated_samples(),
            0,
            "{}: the validation run saturates",
            cfg.name
        );
        let nv = noise(&val, limit);
        let rms = (nv.iter().map(|x| x * x).sum::<f64>() / nv.len() as f64).sqrt();
        let want = cfg.simulator.as_ref().expect("simulated").current_noise_rms;
        assert!(
            (rms / want - 1.0).abs() < 0.1,
            "{}: the recovered noise has RMS {rms}, the rig's is {want}",
            cfg.name
        );
        for id in &ids {
            assert_ne!(
                id.name, val.name,
                "{}: validation reuses {}",
                cfg.name, id.name
            );
            let r = correlation(&noise(id, limit), &nv);
            assert!(
                r.abs() < 0.05,
                "{}: validation noise correlates {r} with {}'s",
                cfg.name,
                id.name
            );
        }
        // The excitation differs from the identification excitation's.
        let excite = Experiment::Excite.driver(&cfg);
        let validate = Experiment::Validate.driver(&cfg);
        let n = 4000;
        let r = correlation(
            &multisine(&excite, cfg.ts, n),
            &multisine(&validate, cfg.ts, n),
        );
        assert!(r.abs() < 0.2, "{}: multi-sines correlate {r}", cfg.name);
        // Validating on an identification run is refused.
        let params = PipelineParams::from_truth(&cfg);
        let names: Vec<String> = ids.iter().map(|t| t.name.clone()).collect();
        let err = validate_observers(&cfg, &params, &ids[3], &names).unwrap_err();
        assert!(
            matches!(err, SimError::InSample(ref s) if s == "excite"),
            "{err}"
        );
        let ok = validate_observers(&cfg, &params, &val, &names).expect("validation");
        for o in &ok {
            assert_eq!(o.judged_on, "validate");
            assert!(!o.identified_on.contains(&o.judged_on));
        }
    }
}

#[test]
fn the_report_names_distinct_identification_and_validation_sessions() {
    let r = flexlab_pipeline::sim::run_sim(&RigConfig::lab()).expect("sim");
    assert_eq!(
        r.identified_on,
        ["actuator", "actuator-cal0.1", "rigid-move", "excite"]
    );
    assert_eq!(r.validated_on, "validate");
    assert!(!r.identified_on.contains(&r.validated_on));
    for o in &r.observers {
        assert_eq!(o.judged_on, r.validated_on);
        assert_eq!(o.identified_on, r.identified_on);
    }
    assert!(r
        .control
        .judged_on
        .iter()
        .all(|s| !r.identified_on.contains(s)));
    assert!(r
        .checks
        .iter()
        .filter(|c| c.name.starts_with("observer"))
        .all(|c| c.name.ends_with("on validate")));
}
