//! The observer-noise tuning that follows identification, as `flexlab identify` and the demo
//! run it (docs/method.md §7.1).

use flexlab_pipeline::tuning::{tune_observers, TuningError, TuningReport, TuningRun};
use flexlab_pipeline::PipelineParams;
use flexlab_replay::session::RecordedRun;

/// Tune the observer noise of every variant on the `excite` run identification read;
/// `None` without one.
pub fn tune_noise(
    excite: Option<&RecordedRun>,
    params: &PipelineParams,
) -> Result<Option<TuningReport>, TuningError> {
    let Some(r) = excite else {
        return Ok(None);
    };
    let run = TuningRun {
        name: "excite",
        ts: r.rig.ts,
        current: &r.current,
        position: &r.position,
        velocity: &r.velocity,
    };
    Ok(Some(tune_observers(params, &run)?))
}
