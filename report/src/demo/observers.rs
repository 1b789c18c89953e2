//! The demo's observer validation, out of sample: the validation log (recorded with the
//! identification runs, never read by identification; docs/method.md §9) replayed through
//! every observer variant (§7) with the identified parameters, against its auxiliary
//! encoders; the variant that drives the controllers is chosen, and the reference rows of
//! the velocity and reaction-force figures are gathered from the same replays.

use std::path::Path;

use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_model::RigConfig;
use flexlab_pipeline::targets::{CONVERGENCE_TIME, TARGETS};
use flexlab_pipeline::tuning::TuningReport;
use flexlab_pipeline::PipelineParams;
use flexlab_replay::compare::Check;
use flexlab_replay::session::ReplayOptions;

use super::{replay, Replayer};
use crate::content::ObserverRun;
use crate::error::Result;
use crate::figures::EstimationRows;

/// What validation found.
pub struct Validated {
    /// Every variant on the validation log.
    pub observers: Vec<ObserverRun>,
    /// The variant that drives the controllers.
    pub best: ObserverVariant,
    /// The chosen variant's reference rows.
    pub rows: EstimationRows,
    /// The chosen variant's checks.
    pub checks: Vec<Check>,
}

/// Replay `validation` (stem `stem`) through every variant, writing each replay's outputs
/// into `replays`; `params` are the identified ones, `tuning` the noise tuning if any.
pub fn validate(
    cfg: &RigConfig,
    params: &PipelineParams,
    tuning: Option<&TuningReport>,
    (stem, validation): (&str, &Path),
    replays: &Path,
    replayer: &mut dyn Replayer,
) -> Result<Validated> {
    let mut observers = Vec::new();
    let mut rows = Vec::new();
    // The identified first link, for the state observer's reaction force (docs/method.md §9).
    let identified = params
        .chain
        .stiffness
        .first()
        .zip(params.chain.damping.first())
        .map(|(k, b)| (*k, *b));
    for variant in ObserverVariant::ALL {
        let mut p = params.clone();
        p.observer = variant;
        if let Some(t) = tuning.and_then(|t| t.get(variant)) {
            p.noise = t.noise;
        }
        let opts = ReplayOptions {
            params: Some(p),
            observer: None,
            convergence_time: CONVERGENCE_TIME,
            window: 64,
        };
        let out_stem = format!("{stem}-{variant}");
        let mut gathered = EstimationRows::new(cfg, identified);
        let r = replay(
            replayer,
            validation,
            &opts,
            Some((replays, &out_stem)),
            &mut |s| gathered.push(s),
        )?;
        observers.push(ObserverRun::new(variant, &out_stem, &r));
        rows.push((variant, gathered));
    }
    // Tuned: the variant chosen on the identification run (docs/method.md §7.1); with the
    // noise untuned: the best on validation.
    let best = match tuning {
        Some(t) => t.used,
        None => observers
            .iter()
            .min_by(|a, b| a.worst_max_pct().total_cmp(&b.worst_max_pct()))
            .map(|o| o.variant)
            .unwrap_or(ObserverVariant::Encoder),
    };
    let mut checks = Vec::new();
    if let Some(o) = observers.iter().find(|o| o.variant == best) {
        checks.push(TARGETS.observer_max_error_pct.judge(
            format!("observer ({best}) worst max |xⱼ − x̂ⱼ| % of step, on {stem}"),
            o.worst_max_pct(),
        ));
        checks.push(TARGETS.observer_rms_error_pct.judge(
            format!("observer ({best}) worst RMS |xⱼ − x̂ⱼ| % of step, on {stem}"),
            o.worst_rms_pct(),
        ));
    }
    let rows = rows
        .into_iter()
        .find(|(v, _)| *v == best)
        .map_or_else(|| EstimationRows::new(cfg, identified), |(_, r)| r);
    Ok(Validated {
        observers,
        best,
        rows,
        checks,
    })
}
