//! The demo's closed-loop step: sensorless LQR, the baselines (the PID tuned on the model,
//! alone and behind its ZV and ZVD set-point shapers, and the PID with its hand-set gains)
//! and a set-point sequence planned with the identified parameters (docs/method.md §8); their logs replayed with the logged coefficients and verified bit
//! for bit; LQR and PID judged on the auxiliary encoders.

use std::path::Path;

use flexlab_datasets::CLOSED_LOOP;
use flexlab_model::RigConfig;
use flexlab_pipeline::design::untuned_pid;
use flexlab_pipeline::experiment::plan::{ClosedLoop, ExperimentPlan};
use flexlab_pipeline::targets::CONVERGENCE_TIME;
use flexlab_pipeline::PipelineParams;
use flexlab_replay::compare::{control_checks, session_metrics, Check, SessionControl};
use flexlab_replay::session::{ReplayOptions, ReplayReport};

use super::lab::LabRun;
use super::{replay, Replayer};
use crate::content::PID_UNTUNED;
use crate::error::{other, Result};

/// Every closed-loop experiment, in the order they run (regulate and pid first: the
/// LQR-vs-PID checks judge those two), with the pipeline designed from `params`.
pub fn plans(cfg: &RigConfig, params: &PipelineParams) -> Result<Vec<(String, ExperimentPlan)>> {
    let mut plans = CLOSED_LOOP
        .iter()
        .map(|&kind| -> Result<_> {
            Ok((
                kind.name().to_string(),
                ExperimentPlan::closed_loop(
                    kind,
                    params.clone(),
                    "params",
                    kind.default_schedule(cfg.target),
                    cfg.ts,
                    None,
                )
                .map_err(other)?,
            ))
        })
        .collect::<Result<Vec<_>>>()?;
    // The second baseline: the PID's hand-set gains from before it was tuned on the model,
    // without feedforward (docs/method.md §8), in the table beside the tuned one.
    let mut untuned = params.clone();
    untuned.pid = untuned_pid(cfg);
    untuned.pid_feedforward = false;
    let mut untuned_plan = ExperimentPlan::closed_loop(
        ClosedLoop::Pid,
        untuned,
        "params, PID gains hand-set (untuned)",
        ClosedLoop::Pid.default_schedule(cfg.target),
        cfg.ts,
        None,
    )
    .map_err(other)?;
    untuned_plan.name = PID_UNTUNED.to_string();
    plans.push((PID_UNTUNED.to_string(), untuned_plan));
    // The tuned PID behind its ZV and ZVD set-point shapers, where the parameters have them.
    for (kind, has) in [
        (ClosedLoop::PidZv, params.pid_zv.is_some()),
        (ClosedLoop::PidZvd, params.pid_zvd.is_some()),
    ] {
        if has {
            let plan = ExperimentPlan::closed_loop(
                kind,
                params.clone(),
                "params",
                kind.default_schedule(cfg.target),
                cfg.ts,
                None,
            )
            .map_err(other)?;
            plans.push((kind.name().to_string(), plan));
        }
    }
    Ok(plans)
}

/// One closed-loop log replayed: its stem and the replay's report.
pub type Replayed = (String, ReplayReport);

/// Replay every closed-loop log with its logged coefficients (outputs into `replays`) and
/// check it bit for bit; returns each replay with its stem, and the checks.
pub fn verify(
    runs: &[LabRun],
    replays: &Path,
    replayer: &mut dyn Replayer,
) -> Result<(Vec<Replayed>, Vec<Check>)> {
    let mut verified = Vec::new();
    let mut checks = Vec::new();
    for run in runs {
        let opts = ReplayOptions {
            params: None,
            observer: None,
            convergence_time: CONVERGENCE_TIME,
            window: 64,
        };
        let r = replay(
            replayer,
            &run.path,
            &opts,
            Some((replays, &run.stem)),
            &mut |_| {},
        )?;
        let exact = r.summary.first_difference.is_none()
            && r.summary.verified_samples == r.summary.frames
            && r.summary.frames > 0;
        checks.push(Check::new(
            format!("{}: replay bit-exact, samples verified", run.stem),
            r.summary.verified_samples as f64,
            format!("= {} (all), no difference", r.summary.frames),
            exact,
        ));
        verified.push((run.stem.clone(), r));
    }
    Ok((verified, checks))
}

/// Every closed-loop session judged on its auxiliary encoders, and the checks of
/// [`control_checks`] on them all (the LQR's on regulate, the tuned baselines' settling).
pub fn judge(runs: &[LabRun]) -> Result<(Vec<SessionControl>, Vec<Check>)> {
    let control: Vec<_> = runs
        .iter()
        .map(|r| session_metrics(&r.path))
        .collect::<Result<_, _>>()
        .map_err(other)?;
    let checks = control_checks(&control);
    Ok((control, checks))
}
