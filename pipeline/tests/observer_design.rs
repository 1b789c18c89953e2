//! Every observer variant designs on every preset's true parameters and on nominal
//! parameters scaled over orders of magnitude: the Riccati solutions behind them converge
//! wherever a stabilising solution exists (docs/method.md §7, §8).

use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_model::RigConfig;
use flexlab_pipeline::{Design, PipelineParams};

#[test]
fn every_variant_designs_on_every_preset_and_scaled_noise() {
    let mut failures = Vec::new();
    for cfg in [RigConfig::lab(), RigConfig::sim()] {
        for variant in [
            ObserverVariant::Arso,
            ObserverVariant::Encoder,
            ObserverVariant::ArsoExact,
        ] {
            for scale in [1e-3, 1e-2, 0.1, 1.0, 10.0, 100.0] {
                let mut p = PipelineParams::from_truth(&cfg);
                p.observer = variant;
                p.noise.reaction_std *= scale;
                if let Err(e) = Design::new(p) {
                    failures.push(format!(
                        "{} {variant:?} reaction_std×{scale}: {e}",
                        cfg.name
                    ));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
