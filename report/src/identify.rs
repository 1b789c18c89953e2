//! The observer-noise tuning that follows identification, as `flexlab identify` and the demo
//! run it (docs/method.md §7.1).

use flexlab_pipeline::tuning::{tune_observers, TuningError, TuningReport, TuningRun};
use flexlab_pipeline::PipelineParams;
use std::path::Path;

use flexlab_pipeline::identify::{AxisOptions, Identification};
use flexlab_replay::identify::{identify_and_validate, SessionIdentifyError};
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

/// What `flexlab identify` failed on: reading or identifying the sessions, or tuning the
/// observer noise.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// The sessions (unreadable, no identification run, undetermined, validated in sample).
    #[error(transparent)]
    Sessions(#[from] SessionIdentifyError),
    /// The observer-noise tuning on the `excite` run.
    #[error(transparent)]
    Tuning(#[from] TuningError),
}

/// `flexlab identify` without its printing (the CLI and the Python package's `identify`):
/// actuator and chain identified from the identification runs among `files`, judged on
/// the `validate` sessions, then, with `tune`, the observer noise of every variant tuned on
/// the `excite` run and applied (docs/method.md §7.1; the tuning is in
/// `observer_tuning`). The files that are no identification experiment come back as
/// skipped (file, experiment).
pub fn identify_and_tune<P: AsRef<Path>, Q: AsRef<Path>>(
    files: &[P],
    validate: &[Q],
    opts: &AxisOptions,
    tune: bool,
) -> Result<(Identification, Vec<(String, String)>), IdentifyError> {
    let found = identify_and_validate(files, validate, opts)?;
    let mut id = found.identification;
    let tuning = if tune {
        tune_noise(found.excite.as_ref(), &id.params)?
    } else {
        None
    };
    if let Some(t) = &tuning {
        id.params = t.apply(&id.params);
    }
    id.observer_tuning = tuning;
    Ok((id, found.skipped))
}
