//! Observer noise tuned from identification data (docs/method.md §7.1): never on the
//! validation session, and the tuned `reaction_std` is what the RFOB's error against the
//! truth actually is, which is what makes `arso` meet its targets on the validation run.

use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_model::{ChainParams, RigConfig};
use flexlab_pipeline::chain::identify_chain;
use flexlab_pipeline::sim::{
    identification_runs, identify_actuator_runs, run_sim, tuning_run, validate_observers,
    validate_observers_tuned, validation_run,
};
use flexlab_pipeline::tuning::{tune_observer_noise, tune_observers, TuningError, SCORE_SKIP_TIME};
use flexlab_pipeline::{LawKind, PipelineParams, Trace};

fn identified(cfg: &RigConfig) -> ([Trace; 4], PipelineParams) {
    let runs = identification_runs(cfg).unwrap();
    let [a, b, rigid, excite] = &runs;
    let act = identify_actuator_runs(cfg, a, b).unwrap();
    let chain = identify_chain(cfg, &act.params, rigid, excite).unwrap();
    let params = PipelineParams::with_models(
        cfg,
        act.params,
        ChainParams {
            masses: cfg.chain.masses.clone(),
            stiffness: chain.fit.iter().map(|l| l.stiffness.value).collect(),
            damping: chain.fit.iter().map(|l| l.damping.value).collect(),
        },
    );
    (runs, params)
}

#[test]
fn tuning_refuses_the_validation_session_and_sim_tunes_on_an_identification_run() {
    let cfg = RigConfig::lab();
    let params = PipelineParams::from_truth(&cfg);
    let validate = validation_run(&cfg).unwrap();
    assert_eq!(validate.name, "validate");
    let err = tune_observers(&params, &tuning_run(&validate)).unwrap_err();
    assert!(matches!(err, TuningError::ValidationSession(_)), "{err}");
    let err =
        tune_observer_noise(&params, ObserverVariant::Arso, &tuning_run(&validate)).unwrap_err();
    assert!(matches!(err, TuningError::ValidationSession(_)), "{err}");

    let r = run_sim(&cfg).unwrap();
    assert_eq!(r.tuning.tuned_on, "excite");
    assert!(
        r.identified_on.contains(&r.tuning.tuned_on),
        "{:?}",
        r.identified_on
    );
    assert_ne!(r.tuning.tuned_on, r.validated_on);
    // The online variant is the tuning's choice, and every variant was validated with its
    // own tuned noise.
    assert_eq!(r.best_observer, r.tuning.used);
    assert_eq!(r.control.observer, r.tuning.used);
    assert_eq!(r.tuning.variants.len(), 3);
    assert_eq!(r.observers.len(), 3);
    assert_eq!(r.observers_default_noise.len(), 3);
}

/// `LPF_greac(C_f·s)` on the true states: the quantity `arso`'s output model says `f̂_reac`
/// measures (docs/method.md §7).
fn true_filtered_reaction(cfg: &RigConfig, t: &Trace) -> Vec<f64> {
    let n = t.n;
    let dim = t.dim();
    let (k0, b0) = (cfg.chain.stiffness[0], cfg.chain.damping[0]);
    let a = (-cfg.g_reac * cfg.ts).exp();
    let mut phi = 0.0;
    (0..t.len())
        .map(|k| {
            let s = &t.truth[k * dim..(k + 1) * dim];
            let f = k0 * (s[0] - s[1]) + b0 * (s[n + 1] - s[n + 2]);
            phi = a * phi + (1.0 - a) * f;
            phi
        })
        .collect()
}

#[test]
fn tuned_reaction_std_matches_the_rfob_error_against_truth_and_arso_then_meets_its_targets() {
    let cfg = RigConfig::lab();
    let (runs, params) = identified(&cfg);
    let excite = &runs[3];
    let tuning = tune_observers(&params, &tuning_run(excite)).unwrap();
    let arso = tuning.get(ObserverVariant::Arso).unwrap();

    // The RFOB's actual error against the truth (as arso's output model sees it).
    let mut p = params.clone();
    p.observer = ObserverVariant::Arso;
    let design = flexlab_pipeline::Design::new(p).unwrap();
    let mut pipe = design.pipeline(LawKind::Off, 0.0).unwrap();
    let truth = true_filtered_reaction(&cfg, excite);
    let skip = (SCORE_SKIP_TIME / cfg.ts).round() as usize;
    let mut sq = 0.0;
    for (k, f) in truth.iter().enumerate() {
        let out = pipe.step(&excite.actuator(k));
        if k >= skip {
            sq += (out.reaction_force - f).powi(2);
        }
    }
    let actual = (sq / (truth.len() - skip) as f64).sqrt();
    let ratio = arso.noise.reaction_std / actual;
    eprintln!(
        "tuned reaction_std {} N, RFOB error against truth {actual} N (ratio {ratio})",
        arso.noise.reaction_std
    );
    assert!(
        (1.0 / 3.0..=3.0).contains(&ratio),
        "tuned reaction_std {} N vs the RFOB's error against truth {actual} N (×{ratio})",
        arso.noise.reaction_std
    );
    // The default (20 mN) is far from it: that is why arso missed.
    assert!(params.noise.reaction_std < actual / 3.0, "{actual}");

    // Judged on the validation run: arso with the tuned noise meets the observer targets
    // and beats its default-noise figure.
    let validate = validation_run(&cfg).unwrap();
    let ids: Vec<String> = runs.iter().map(|t| t.name.clone()).collect();
    let tuned = validate_observers_tuned(&cfg, &params, Some(&tuning), &validate, &ids).unwrap();
    let default = validate_observers(&cfg, &params, &validate, &ids).unwrap();
    let worst = |v: &[flexlab_pipeline::sim::ObserverReport]| {
        v.iter()
            .find(|o| o.variant == ObserverVariant::Arso)
            .map(|o| (o.errors.worst_max_pct(), o.errors.worst_rms_pct()))
            .unwrap()
    };
    let (t_max, t_rms) = worst(&tuned);
    let (d_max, _) = worst(&default);
    eprintln!("arso on validate: tuned {t_max} % max / {t_rms} % RMS, default {d_max} % max");
    assert!(
        t_max <= 1.5 && t_rms <= 0.5,
        "tuned arso {t_max} % / {t_rms} %"
    );
    assert!(t_max < d_max, "tuned {t_max} % vs default {d_max} %");
}

#[test]
fn the_grid_searches_reaction_std_for_the_force_output_variants_only() {
    use flexlab_pipeline::tuning::{candidates, ACTUATOR_FORCE_GRID, REACTION_GRID};
    let base = PipelineParams::from_truth(&RigConfig::lab()).noise;
    let (enc, tuned) = candidates(ObserverVariant::Encoder, base, false);
    assert_eq!(enc, vec![base]);
    assert!(tuned.is_empty());
    for v in [ObserverVariant::Arso, ObserverVariant::ArsoExact] {
        let (c, tuned) = candidates(v, base, false);
        assert_eq!(c.len(), REACTION_GRID.len());
        assert_eq!(tuned, vec!["reaction_std".to_string()]);
        // Only reaction_std moves; the other fields stay the base's.
        for n in &c {
            assert_eq!(n.process_force_std, base.process_force_std);
            assert_eq!(n.actuator_force_std, base.actuator_force_std);
            assert_eq!(n.position_std, base.position_std);
        }
        let (c, tuned) = candidates(v, base, true);
        assert_eq!(c.len(), REACTION_GRID.len() * ACTUATOR_FORCE_GRID.len());
        assert_eq!(tuned.len(), 2);
    }
}

#[test]
fn arso_exact_predicts_the_rfob_it_is_fed() {
    // arso-exact's output model is the paper-form RFOB fed with the observer's own input
    // (docs/method.md §7): its force innovation is then below a millinewton, not the 0.8 N RMS
    // it had when the consistent RFOB's force was compared with the paper form's model. `arso`,
    // whose model is a plain low-pass, keeps a real force innovation.
    let cfg = RigConfig::lab();
    let (runs, params) = identified(&cfg);
    let excite = &runs[3];
    let tuning = tune_observers(&params, &tuning_run(excite)).unwrap();
    let exact = tuning.get(ObserverVariant::ArsoExact).unwrap();
    let arso = tuning.get(ObserverVariant::Arso).unwrap();
    let default = exact
        .default_score
        .as_ref()
        .expect("scored with the default noise");
    println!(
        "force innovation RMS on excite: arso-exact {:.2e} N (default noise {:.2e}), arso {:.3} N",
        exact.score.reaction_innovation_rms,
        default.reaction_innovation_rms,
        arso.score.reaction_innovation_rms
    );
    assert!(default.reaction_innovation_rms < 1e-3);
    assert!(default.nis < 2.0, "{}", default.nis);
    assert!(arso.score.reaction_innovation_rms > 0.1);
}

#[test]
fn the_current_sensors_noise_is_estimated_from_the_run_and_sets_the_command_tolerance() {
    // Independent of the rig: white noise of known σ on a 0.35 A multi-sine up to 14 Hz,
    // with a 0.5 A step in it (what an excitation's current looks like at 1 kHz).
    use flexlab_pipeline::tuning::{current_noise_std, COMMAND_TOLERANCE_SIGMAS};
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut normal = || {
        let mut u = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 + 1e-16
        };
        let (u1, u2) = (u(), u());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    };
    for sigma in [0.002, 0.01] {
        let current: Vec<f64> = (0..12_000)
            .map(|k| {
                let t = k as f64 * 1e-3;
                let smooth: f64 = (1..=14)
                    .map(|f| 0.35 / 14.0 * (2.0 * std::f64::consts::PI * f as f64 * t).sin())
                    .sum();
                smooth + if k > 6000 { 0.5 } else { 0.0 } + sigma * normal()
            })
            .collect();
        let est = current_noise_std(&current).unwrap();
        assert!(
            (est / sigma - 1.0).abs() < 0.05,
            "σ {sigma}: estimated {est}"
        );
    }
    assert_eq!(current_noise_std(&[0.0; 50]), None);
    assert_eq!(current_noise_std(&[f64::NAN; 500]), None);
    // On the simulated lab rig's excite run (2 mA sensor noise) the tuning finds it and the
    // tuned parameters carry five times it as the command-input tolerance.
    let cfg = RigConfig::lab();
    let (runs, params) = identified(&cfg);
    let tuning = tune_observers(&params, &tuning_run(&runs[3])).unwrap();
    let s = tuning.current_noise_std.unwrap();
    assert!((s / 2e-3 - 1.0).abs() < 0.05, "{s}");
    let tuned = tuning.apply(&params);
    assert_eq!(
        tuned.command_input_tolerance,
        Some(COMMAND_TOLERANCE_SIGMAS * s)
    );
    // A parameter set that asks for the measured current keeps it.
    let mut measured = params.clone();
    measured.command_input_tolerance = None;
    assert_eq!(tuning.apply(&measured).command_input_tolerance, None);
}
