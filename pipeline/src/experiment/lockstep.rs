//! The in-process lockstep loop: a simulated rig and a law stepped sample by sample, no
//! transport (docs/method.md §2: the command computed from sample `k` is held over
//! `[t_k, t_{k+1})`). It logs exactly what the zenoh experiment logs from a lockstep rig
//! node (same frames, commands, estimates and events, same f64 bits); log times are the
//! run's epoch plus the sample time, so a log is a pure function of the rig, the law and
//! the epoch. `flexlab sim`, the reference datasets, the simulated sessions and the
//! experiment tests all run through [`run_local`].

use flexlab_model::{ActuatorSample, SensorFrame};
use flexlab_rig::{Rig, RigOptions};

use super::events::{rig_start_detail, start_detail, stop_detail};
use super::law::ExperimentLaw;
use super::plan::{ExperimentOptions, RunSummary};
use crate::sink::ExperimentSink;

/// The pace word of the rig's `start` event for an in-process run: the rig waits for each
/// command, as a lockstep rig node does.
pub const IN_PROCESS_PACE: &str = "lockstep";

/// The input word of the rig's `start` event for an in-process run: the law's commands.
pub const IN_PROCESS_INPUT: &str = "command/current";

/// A sink refused what the loop logged.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("writing the session: {0}")]
pub struct LogError(pub String);

/// Where an in-process run sits in time and whether it announces the rig.
#[derive(Debug, Clone, Default)]
pub struct LocalRun {
    /// Log time of sample time 0 (ns): sample `k` is logged at `epoch_ns + t_k`.
    pub epoch_ns: u64,
    /// The first sample's index (a rig run numbering from `start_index`); sample times are
    /// `index·ts`.
    pub start_index: u64,
    /// Log the rig's own `start` event before the first sample, as the rig node
    /// publishes it (rig preset name and set-up).
    pub rig_start: Option<(String, RigOptions)>,
}

impl LocalRun {
    /// A run from sample 0, logged from `epoch_ns`, without the rig's `start` event (what
    /// an experiment's own log holds).
    pub fn at(epoch_ns: u64) -> Self {
        Self {
            epoch_ns,
            ..Self::default()
        }
    }
}

/// Run `law` on `rig` for `opts.samples` samples in lockstep, logging every frame and the
/// experiment's `start`, `target` and `stop` events into `sink`.
pub fn run_local<S: ExperimentSink + ?Sized>(
    rig: &mut Rig,
    opts: &ExperimentOptions,
    mut law: ExperimentLaw,
    sink: &mut S,
    run: &LocalRun,
) -> Result<RunSummary, LogError> {
    let ts_ns = (opts.ts * 1e9).round() as u64;
    let time_of = |index: u64| index.saturating_mul(ts_ns);
    let log_of = |time_ns: u64| run.epoch_ns.saturating_add(time_ns);
    let first = run.start_index;
    let mut report = RunSummary::default();
    if let Some((name, setup)) = &run.rig_start {
        let t = time_of(first);
        // In process nothing is lost on the way: no planned length is announced.
        let detail = rig_start_detail(name, IN_PROCESS_PACE, IN_PROCESS_INPUT, first, setup, None);
        sink.event(log_of(t), first, t, "start", &detail)
            .map_err(LogError)?;
    }
    let mut frame = SensorFrame::default();
    for k in 0..opts.samples {
        let index = first.saturating_add(k);
        let time_ns = time_of(index);
        let f = rig.frame();
        frame.actuator = ActuatorSample {
            index,
            time_ns,
            ..f.actuator
        };
        frame.aux.clear();
        frame.aux.extend_from_slice(&f.aux);
        let s = frame.actuator;
        let log_ns = log_of(time_ns);
        if k == 0 {
            law.begin(&s);
            report.first_index = Some(index);
            sink.started(log_ns, index, time_ns, &start_detail(&opts.name, index))
                .map_err(LogError)?;
        }
        let step = law.step(&s, opts.current_limit);
        if let Some(r) = step.new_target {
            sink.target(log_ns, index, time_ns, r).map_err(LogError)?;
        }
        sink.measured(rig);
        sink.frame(
            log_ns,
            &frame,
            step.pipeline.as_ref().zip(law.estimate()),
            (step.command, step.saturated),
        )
        .map_err(LogError)?;
        report.samples += 1;
        report.frames_logged += 1;
        report.frames_with_aux += 1;
        report.last_index = Some(index);
        report.peak_command = report.peak_command.max(step.command.abs());
        report.saturated += u64::from(step.saturated);
        rig.step(step.command);
        sink.applied(rig);
    }
    let end = first.saturating_add(opts.samples);
    let end_ns = time_of(end);
    sink.stopped(
        log_of(end_ns),
        end,
        end_ns,
        &stop_detail(&opts.name, report.samples, end),
    )
    .map_err(LogError)?;
    Ok(report)
}
