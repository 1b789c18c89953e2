//! `flexlab sim` on a rigid axis, a simulated rig without chain masses (docs/method.md §10).
//!
//! The method's `n = 0` case: the actuator is identified from the two unloaded runs (§4),
//! the pipeline is designed on that actuator alone (state `[x0, v0]`, the `encoder`
//! observer, the LQR of §8 with `Q = diag(tip_weight, energy_scale·m̂)`, `R = r`), and the
//! LQR — infinite-horizon and finite-horizon — moves the actuator to the rig's target on
//! the simulated rig. Judged against the rig's truth: the identified mass and `kf` (§4), the
//! state observer's `x̂0`, `v̂0` against the true mover over the closed-loop run after the
//! convergence time, and the control figures of §9 on the mover's true position (settling,
//! overshoot, the offset and the residual over the last second). What needs a chain —
//! chain identification, the reaction-force figures, the observer variants with a force
//! output, the vibration ratio against a baseline — is listed in
//! [`RigidSimReport::not_applicable`].

use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_model::{ChainParams, RigConfig};
use serde::{Deserialize, Serialize};

use crate::design::{Design, LawKind};
use crate::metrics::ControlMetrics;
use crate::params::PipelineParams;
use crate::sim::{
    actuator_checks, identify_actuator, lqr_checks, regulate, ActuatorReport, SimError,
};
use crate::targets::{Check, CONVERGENCE_TIME};
use crate::trace::Trace;

/// What `flexlab sim` cannot judge on a rigid axis, and why.
pub const NOT_APPLICABLE: [&str; 4] = [
    "chain identification (§6): no chain masses",
    "reaction force (RFOB f̂, the state observer's f̂_SO) and the arso variants: no link",
    "chain estimates and their validation run (§9): no chain masses",
    "residual vibration of a chain, the baselines and the LQR's advantage over them: no chain to vibrate",
];

/// The state observer's errors against the true mover, after the convergence time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RigidObserverErrors {
    /// The closed-loop run judged.
    pub judged_on: String,
    /// Samples before this time (s) are not judged.
    pub convergence_time: f64,
    /// Samples judged.
    pub samples: usize,
    /// Max |x0 − x̂0| (m), `x0` the true mover position.
    pub max_position: f64,
    /// RMS |x0 − x̂0| (m).
    pub rms_position: f64,
    /// Max |v0 − v̂0| (m/s).
    pub max_velocity: f64,
    /// RMS |v0 − v̂0| (m/s).
    pub rms_velocity: f64,
    /// Peak |v0| over the whole run (m/s).
    pub peak_velocity: f64,
}

/// Everything `flexlab sim` reports on a rigid axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RigidSimReport {
    /// Rig name.
    pub rig: String,
    /// Actuator identification (§4).
    pub actuator: ActuatorReport,
    /// The observer the LQR ran with (`encoder`, the only one without a force output).
    pub observer: ObserverVariant,
    /// Infinite-horizon LQR gain `K` on `[x0, v0]` (A/m, A·s/m).
    pub lqr_gain: Vec<f64>,
    /// Eigenvalues of `Φ − ΓK` as `[re, im]`.
    pub lqr_closed_loop_eigenvalues: Vec<[f64; 2]>,
    /// Sensorless infinite-horizon LQR to the target, on the true mover.
    pub lqr: ControlMetrics,
    /// The finite-horizon LQR.
    pub lqr_finite: ControlMetrics,
    /// The state observer during the infinite-horizon run.
    pub observer_errors: RigidObserverErrors,
    /// Every judged figure against its target.
    pub checks: Vec<Check>,
    /// What does not apply to a rigid axis.
    pub not_applicable: Vec<String>,
}

/// The observer's errors on `tr` (a run whose driver estimated) against the true mover.
fn observer_errors(tr: &Trace) -> RigidObserverErrors {
    let d = tr.dim();
    let first = (CONVERGENCE_TIME / tr.ts).ceil() as usize;
    let (mut count, mut max_x, mut sum_x, mut max_v, mut sum_v, mut peak) =
        (0usize, 0.0f64, 0.0, 0.0f64, 0.0, 0.0f64);
    for (k, (truth, est)) in tr
        .truth
        .chunks_exact(d)
        .zip(tr.estimate.chunks_exact(d))
        .enumerate()
    {
        peak = peak.max(truth[1].abs());
        if k < first {
            continue;
        }
        let (ex, ev) = (truth[0] - est[0], truth[1] - est[1]);
        count += 1;
        max_x = max_x.max(ex.abs());
        max_v = max_v.max(ev.abs());
        sum_x += ex * ex;
        sum_v += ev * ev;
    }
    let rms = |s: f64| {
        if count > 0 {
            (s / count as f64).sqrt()
        } else {
            0.0
        }
    };
    RigidObserverErrors {
        judged_on: tr.name.clone(),
        convergence_time: CONVERGENCE_TIME,
        samples: count,
        max_position: max_x,
        rms_position: rms(sum_x),
        max_velocity: max_v,
        rms_velocity: rms(sum_v),
        peak_velocity: peak,
    }
}

/// Run the rigid axis's method on the simulated rig `cfg` (no chain masses).
pub fn run_rigid(cfg: &RigConfig) -> Result<RigidSimReport, SimError> {
    cfg.simulator("the in-process simulation (`flexlab sim`)")
        .map_err(|e| SimError::Rig(e.into()))?;
    let actuator = identify_actuator(cfg)?;
    let params =
        PipelineParams::with_models(cfg, actuator.params, ChainParams::uniform(0, 0.0, 0.0, 0.0));
    let design = Design::new(params)?;
    let (trace, lqr) = regulate(cfg, &design, LawKind::Lqr, "regulate")?;
    let (_, lqr_finite) = regulate(cfg, &design, LawKind::LqrFinite, "regulate-finite")?;
    let observer_errors = observer_errors(&trace);

    let mut checks = actuator_checks(&actuator);
    checks.extend(lqr_checks(&lqr));
    let report = design.report();
    Ok(RigidSimReport {
        rig: cfg.name.clone(),
        actuator,
        observer: design.params.observer,
        lqr_gain: report.lqr_gain,
        lqr_closed_loop_eigenvalues: report.lqr_closed_loop_eigenvalues,
        lqr,
        lqr_finite,
        observer_errors,
        checks,
        not_applicable: NOT_APPLICABLE.iter().map(|s| s.to_string()).collect(),
    })
}
