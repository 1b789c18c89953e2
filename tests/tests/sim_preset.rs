//! The `sim` preset (the paper's simulation rig) with its own LQR weights
//! (`EnergyWeights::sim`): the sensorless LQR settles within its target without the 7 %
//! overshoot `lab`'s weights gave it. Its residual vibration target (≤ 5 µm) is still
//! missed (about 9 µm; docs/seeds.md): not asserted here, reported by `flexlab sim`.

use flexlab_model::RigConfig;

#[test]
fn the_sim_preset_settles_without_overshoot_on_its_own_weights() {
    let r = flexlab_pipeline::sim::run(&RigConfig::sim()).expect("sim");
    let lqr = &r.control.lqr;
    assert!(lqr.overshoot_pct <= 2.0, "{lqr:?}");
    assert!(lqr.settling_time.is_some_and(|t| t <= 0.6), "{lqr:?}");
    assert_eq!(lqr.saturated_samples, 0);
    let p = flexlab_pipeline::PipelineParams::from_truth(&RigConfig::sim());
    assert_eq!(p.weights, flexlab_controller::EnergyWeights::sim());
}
