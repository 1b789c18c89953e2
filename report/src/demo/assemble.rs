//! The demo's results put together into the report's parts: the runs by role, the list
//! of recorded experiments, the identification notes and every figure, drawn from what the
//! steps returned.

use std::path::Path;

use flexlab_model::RigConfig;
use flexlab_pipeline::experiment::plan::ClosedLoop;
use flexlab_pipeline::targets::CONVERGENCE_TIME;
use flexlab_replay::session::read_run;

use super::identify::Identified;
use super::lab::LabRun;
use super::observers::Validated;
use super::Folders;
use crate::content::{relative, EstimationTruth, ExperimentRun, Figure, IdentifiedValue, Section};
use crate::error::{Context, Result};
use crate::figures::{
    control_figures, estimation_figures, identification_figures, ControlLogs, IdentificationInputs,
};

/// The runs of one demo, by role.
pub(super) struct Runs<'a> {
    pub identification: &'a [LabRun],
    pub validation: &'a LabRun,
    pub control: &'a [LabRun],
    /// The stem of the calibration-mass actuator run.
    pub calibration: &'a str,
}

impl Runs<'_> {
    /// The closed-loop run of `kind`.
    fn control(&self, kind: ClosedLoop) -> Result<&Path> {
        self.control
            .iter()
            .find(|r| r.stem == kind.name())
            .map(|r| r.path.as_path())
            .context(|| format!("no `{}` run", kind.name()))
    }

    fn stems(runs: &[LabRun]) -> String {
        runs.iter()
            .map(|r| r.stem.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// Every recorded experiment, in the order they ran.
pub(super) fn experiments(runs: &Runs<'_>, out: &Path) -> Vec<ExperimentRun> {
    runs.identification
        .iter()
        .chain([runs.validation])
        .chain(runs.control)
        .map(|r| ExperimentRun::new(&r.stem, &r.path, out, &r.tally))
        .collect()
}

/// Identification's own notes, the absolute errors of zero truths, and which sessions
/// each step was judged on.
pub(super) fn identification_notes(identified: &Identified, runs: &Runs<'_>) -> Vec<String> {
    identified
        .id
        .notes
        .iter()
        .cloned()
        .chain(
            identified
                .values
                .iter()
                .filter_map(IdentifiedValue::absolute_note),
        )
        .chain([format!(
            "identified on {}; observers judged on {} (out of sample); control judged on {}",
            Runs::stems(runs.identification),
            runs.validation.stem,
            Runs::stems(runs.control)
        )])
        .collect()
}

/// Every figure of the report, in its order: identification, estimation (the replay's
/// per-mass plots of the chosen observer, then velocities and reaction force), control.
pub(super) fn draw(
    cfg: &RigConfig,
    identified: &Identified,
    validated: &Validated,
    runs: &Runs<'_>,
    dirs: &Folders,
) -> Result<(Vec<Figure>, EstimationTruth)> {
    let calibration = runs
        .identification
        .iter()
        .find(|r| r.stem == runs.calibration)
        .context(|| "no calibration-mass actuator run".into())?;
    // Identification did not keep the calibration run: read again from its session.
    let calibration = read_run(&calibration.path)
        .context(|| format!("reading {}", calibration.path.display()))?;
    let excite = identified
        .excite
        .as_ref()
        .context(|| "identification read no `excite` run".into())?;
    let inputs = IdentificationInputs {
        cfg,
        id: &identified.id,
        calibration: &calibration,
        excite,
    };
    let mut figures = identification_figures(&inputs, &dirs.plots, &dirs.out)?;
    figures.extend(replay_mass_figures(cfg, validated, runs, dirs));
    let (more, truth) = estimation_figures(
        cfg,
        &validated.rows,
        validated.best,
        CONVERGENCE_TIME,
        &dirs.plots,
        &dirs.out,
    )?;
    figures.extend(more);
    let baselines = runs
        .control
        .iter()
        .filter(|r| r.stem.starts_with("pid"))
        .map(|r| (r.stem.as_str(), r.path.as_path()))
        .collect();
    let logs = ControlLogs {
        lqr: runs.control(ClosedLoop::Regulate)?,
        pid: runs.control(ClosedLoop::Pid)?,
        track: runs.control(ClosedLoop::Track)?,
        baselines,
    };
    figures.extend(control_figures(cfg, &logs, &dirs.plots, &dirs.out)?);
    Ok((figures, truth))
}

/// The replay's own plots of the validation log: estimate against ground truth per mass
/// (chosen observer).
fn replay_mass_figures(
    cfg: &RigConfig,
    validated: &Validated,
    runs: &Runs<'_>,
    dirs: &Folders,
) -> Vec<Figure> {
    let (best, stem) = (validated.best, &runs.validation.stem);
    (1..=cfg.n())
        .map(|j| Figure {
            section: Section::Observers.key().into(),
            title: format!("Estimate vs encoder, mass {j} ({best} observer)"),
            file: relative(
                &dirs.replays.join(format!("{stem}-{best}_mass{j}.png")),
                &dirs.out,
            ),
            caption: format!(
                "Position of mass {j} estimated from the motor's current and encoder only (thin \
                 line) against its auxiliary encoder (wide light band), on the validation log \
                 `{stem}` (identified on {}); below, the error truth − estimate in µm.",
                Runs::stems(runs.identification)
            ),
        })
        .collect()
}
