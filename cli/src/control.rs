//! `flexlab control`: sensorless control of a rig over zenoh.
//!
//! Subscribes to `flexlab/<rig-id>/actuator/**` only — never the auxiliary encoders —,
//! runs the pipeline (the `step()` code replay runs) on every sample, publishes the command
//! on `…/command/current` and the estimate on `…/controller/estimate`. With `--record` it
//! writes its own session (actuator signals, commands, estimates, events, and the exact
//! pipeline coefficients as `flexlab.pipeline`), so `flexlab replay FILE --verify`
//! reproduces every estimate and command bit for bit. The log has no auxiliary encoders: to
//! judge against the ground truth, record in parallel with `flexlab record` or use
//! `flexlab experiment regulate|pid|track`, the lab tool that records every channel.
//!
//! Exit status: 0 completed (`--duration` reached), 1 a fault (the loop failed; 0 A was
//! still commanded), 3 watchdog (no actuator sample for
//! `--watchdog`), 4 estimator divergence, 130 interrupted (SIGINT/SIGTERM), 2 bad usage or
//! input (no rig within `--wait-rig`, a `--record` file that exists without `--force`). Every stop commands 0 A and
//! is announced on `…/events` (and in the record) with its reason.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::Args;
use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_model::RigConfig;
use flexlab_nodes::lab::{query_rig, NoSink};
use flexlab_nodes::record::unix_time_ns;
use flexlab_nodes::{run_lab, LabOptions, LabReport};
use flexlab_nodes::{RigSetup, Role};
use flexlab_pipeline::control::SafetyLimits;
use flexlab_pipeline::experiment::law::ExperimentLaw;
use flexlab_pipeline::experiment::plan::closed_loop_parameters;
use flexlab_pipeline::experiment::schedule::TargetSchedule;
use flexlab_pipeline::{Design, LawKind, PipelineParams};
use flexlab_recorder::SessionInfo;
use flexlab_replay::log::SessionLog;
use flexlab_replay::sink::SessionLogSink;

use crate::args::{Force, LawArgs, Report, RigId, WaitRig};
use crate::netargs::{parse_duration, stop_flag, ZenohArgs};

/// Run the sensorless controller on a rig over zenoh.
///
/// Reads `flexlab/<rig-id>/actuator/**` only (never the auxiliary encoders), publishes
/// `…/command/current` and `…/controller/estimate`. A --trajectory's set-point changes are
/// logged as `target` events; `replay --verify` of such a log reports a difference from the
/// first change on (replay runs at the logged start target).
#[derive(Debug, Args)]
pub struct ControlCmd {
    #[command(flatten)]
    id: RigId,
    /// The rig's description (TOML: what a lab knows of its rig; no simulator section
    /// needed, `flexlab design --print-rig`) instead of the configuration the rig publishes.
    /// Read and checked before anything waits; its `ts` and chain size must match the
    /// rig's when the rig publishes one.
    #[arg(long = "rig", alias = "rig-file", value_name = "FILE")]
    rig_file: Option<PathBuf>,
    #[command(flatten)]
    law_args: LawArgs,
    /// Set-point sequence / trajectory: CSV rows `time_s,target` (a header allowed); each
    /// target holds from its time on.
    #[arg(long, value_name = "FILE")]
    trajectory: Option<PathBuf>,
    /// Control law.
    #[arg(long, default_value = "lqr", value_parser = ["lqr", "lqr-finite", "pid", "pid-zv", "pid-zvd"])]
    controller: String,
    /// Stop (completed, exit 0) after this much sample time; default: until stopped.
    #[arg(long, value_parser = parse_duration, value_name = "DURATION")]
    duration: Option<Duration>,
    /// Write the session (MCAP) here: bit-exactly replayable with `flexlab replay --verify`.
    #[arg(long, short = 'o', alias = "out", value_name = "FILE")]
    record: Option<PathBuf>,
    #[command(flatten)]
    force: Force,
    /// Watchdog: no actuator sample for this long → command 0 A and stop (exit 3). In real
    /// time it bounds the sample period's jitter; in lockstep the rig waits for each
    /// command, so it measures the rig's silence (a debug build or a loaded machine may need
    /// a longer timeout there).
    #[arg(long, default_value = "5ms", value_parser = parse_duration, value_name = "DURATION")]
    watchdog: Duration,
    /// Wait for each actuator sample by polling (a busy core) instead of sleeping: no
    /// thread wake-up per sample, about half the median sample → command latency. For a
    /// machine with a core to spare for the loop.
    #[arg(long)]
    busy_poll: bool,
    #[command(flatten)]
    wait: WaitRig,
    /// Divergence: largest |estimated position| of any mass (m).
    #[arg(long, default_value_t = 0.5, value_name = "M")]
    max_position: f64,
    /// Divergence: largest |estimated velocity| of any mass (m/s).
    #[arg(long, default_value_t = 5.0, value_name = "M/S")]
    max_velocity: f64,
    /// Divergence: largest encoder innovation |x̂0 − x0| (m).
    #[arg(long, default_value_t = 5e-3, value_name = "M")]
    max_innovation: f64,
    #[command(flatten)]
    report: Report,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

/// This machine's name, for a session's metadata.
pub(crate) fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .ok()
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "unknown".to_string())
}

pub(crate) use flexlab_replay::params::load_params;

/// `--rig FILE`: the rig's description, read and checked (a real rig's needs no simulator
/// section).
pub(crate) fn load_rig_file(path: &Path) -> anyhow::Result<(String, RigConfig)> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading rig description {}", path.display()))?;
    let cfg = RigConfig::from_toml(&text, &path.display().to_string())?;
    Ok((text, cfg))
}

/// The rig's configuration and set-up, asked over zenoh.
pub(crate) fn rig_config(
    session: &zenoh::Session,
    rig_id: &str,
    wait: Duration,
) -> anyhow::Result<(String, RigConfig, Option<RigSetup>)> {
    let (toml, setup) = query_rig(session, rig_id, wait)?;
    let cfg = RigConfig::from_toml(&toml, &format!("rig `{rig_id}` configuration"))?;
    Ok((toml, cfg, setup))
}

/// Parameters from `--params` (read by [`load_params`] before the rig was asked), else from
/// the rig's configuration (warned), checked against the rig's sampling period and chain;
/// `observer` overrides the variant.
pub(crate) fn pipeline_params(
    params: Option<(&Path, &PipelineParams)>,
    cfg: &RigConfig,
    rig_id: &str,
    observer: Option<&str>,
) -> anyhow::Result<(PipelineParams, &'static str)> {
    let (mut p, source) = match params {
        Some((path, p)) => {
            p.check_rig(&path.display().to_string(), cfg, &format!("rig `{rig_id}`"))?;
            (p.clone(), "params")
        }
        // A rigid axis (no chain at all) has no links to know (docs/method.md §10).
        None if !cfg.chain.links_known() && !cfg.chain.is_empty() => bail!(
            "rig `{rig_id}`'s description states no chain stiffness and damping to design from: \
             pass --params from `flexlab identify`"
        ),
        None => {
            eprintln!(
                "warning: no --params: designing from rig `{rig_id}`'s published configuration \
                 (a simulated rig's true values); pass --params from `flexlab identify` to \
                 control with identified parameters"
            );
            (PipelineParams::from_truth(cfg), "rig-configuration")
        }
    };
    if let Some(o) = observer {
        p.observer = o
            .parse::<ObserverVariant>()
            .map_err(|e| anyhow::anyhow!("--observer {o}: {e}"))?;
    }
    Ok((p, source))
}

/// Set-points from `--target` / `--trajectory`, read and checked before the rig is asked
/// (every set-point in `[-10, 10]` m); `None`: the rig configuration's target.
pub(crate) fn targets(
    target: Option<f64>,
    trajectory: Option<&Path>,
) -> anyhow::Result<Option<TargetSchedule>> {
    let position = flexlab_model::validate::ranges::POSITION;
    if let Some(t) = target {
        if !position.contains(t) {
            bail!("--target {t} is outside {position}");
        }
    }
    match trajectory {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading trajectory {}", path.display()))?;
            let s = TargetSchedule::from_csv(
                &text,
                target.unwrap_or(0.0),
                &path.display().to_string(),
            )?;
            if let Some(&(t, r)) = s.points.iter().find(|(_, r)| !position.contains(*r)) {
                bail!(
                    "{}: the set-point {r} m at {t} s is outside {position}",
                    path.display()
                );
            }
            Ok(Some(s))
        }
        None => Ok(target.map(TargetSchedule::constant)),
    }
}

/// `--max-position`, `--max-velocity`, `--max-innovation`: each finite and > 0 (a NaN
/// bound would never trip).
pub(crate) fn check_bounds(bounds: &[(&str, f64)]) -> anyhow::Result<()> {
    for &(name, v) in bounds {
        if !(v.is_finite() && v > 0.0) {
            bail!("--{name} {v} must be a finite bound > 0");
        }
    }
    Ok(())
}

pub(crate) fn law_kind(name: &str) -> anyhow::Result<LawKind> {
    Ok(match name {
        "lqr" => LawKind::Lqr,
        "lqr-finite" => LawKind::LqrFinite,
        "pid" => LawKind::Pid,
        "pid-zv" => LawKind::PidZv,
        "pid-zvd" => LawKind::PidZvd,
        other => bail!("unknown controller `{other}`"),
    })
}

/// The loop failed (transport or log): it has already commanded 0 A and announced the
/// stop (`reason=fault`); say so and exit 1.
fn loop_failed(session: &zenoh::Session, e: flexlab_nodes::NodeError) -> anyhow::Result<ExitCode> {
    eprintln!("error: control loop: {e}");
    eprintln!("stopped: fault (0 A commanded and the stop announced on the way out)");
    std::thread::sleep(Duration::from_millis(50));
    if let Err(e) = zenoh::Wait::wait(session.close()) {
        tracing::warn!("closing the zenoh session: {e}");
    }
    Ok(ExitCode::from(1))
}

/// What is read and checked before anything waits for the rig.
struct Checked {
    params: Option<PipelineParams>,
    rig_file: Option<(String, RigConfig)>,
    schedule: Option<TargetSchedule>,
    law: LawKind,
}

/// Every file and option, checked before anything waits for the rig.
fn check(args: &ControlCmd) -> anyhow::Result<Checked> {
    let params = args
        .law_args
        .params
        .as_deref()
        .map(load_params)
        .transpose()?;
    let rig_file = args.rig_file.as_deref().map(load_rig_file).transpose()?;
    let schedule = targets(args.law_args.target, args.trajectory.as_deref())?;
    let law = law_kind(&args.controller)?;
    check_bounds(&[
        ("max-position", args.max_position),
        ("max-velocity", args.max_velocity),
        ("max-innovation", args.max_innovation),
    ])?;
    if let Some(path) = &args.record {
        crate::files::check_output(path, args.force.force, "--record")?;
    }
    Ok(Checked {
        params,
        rig_file,
        schedule,
        law,
    })
}

/// The rig's configuration (the one it publishes, or `--rig FILE` when it agrees on the
/// period and the chain size) and its set-up, which must have the chain attached.
fn connect_rig(
    args: &ControlCmd,
    session: &zenoh::Session,
    rig_file: Option<(String, RigConfig)>,
) -> anyhow::Result<(String, RigConfig)> {
    let (toml, cfg, setup) = rig_config(session, &args.id.rig_id, args.wait.wait_rig)?;
    let (toml, cfg) = match rig_file {
        Some((text, file)) => {
            if file.ts.to_bits() != cfg.ts.to_bits() || file.n() != cfg.n() {
                bail!(
                    "--rig: ts = {} s with {} chain masses, but rig `{}` publishes ts = {} \
                     s with {}",
                    file.ts,
                    file.n(),
                    args.id.rig_id,
                    cfg.ts,
                    cfg.n()
                );
            }
            (text, file)
        }
        None => (toml, cfg),
    };
    match setup {
        Some(s) if !s.chain_attached || s.calibration_mass != 0.0 => bail!(
            "rig `{}` is set up for an actuator experiment ({s}); the controller needs the \
             chain attached and no calibration mass",
            args.id.rig_id
        ),
        Some(_) => {}
        None => eprintln!(
            "warning: rig `{}` does not announce its set-up; assuming the chain is attached",
            args.id.rig_id
        ),
    }
    Ok((toml, cfg))
}

/// The controller's run: the law, the lab node's options and what the log records.
struct Planned {
    law: ExperimentLaw,
    opts: LabOptions,
    parameters: serde_json::Value,
    coefficients: flexlab_pipeline::PipelineCoefficients,
}

/// Design the pipeline and set the limits, the options and the logged parameters.
fn plan(args: &ControlCmd, checked: Checked, cfg: &RigConfig) -> anyhow::Result<Planned> {
    let (params, source) = pipeline_params(
        args.law_args.params.as_deref().zip(checked.params.as_ref()),
        cfg,
        &args.id.rig_id,
        args.law_args.observer.observer.as_deref(),
    )?;
    let schedule = checked
        .schedule
        .unwrap_or_else(|| TargetSchedule::constant(cfg.target));
    let observer = params.observer;
    let design = Design::new(params).context("designing the pipeline")?;
    let pipeline = design
        .pipeline(checked.law, schedule.start())
        .context("building the pipeline")?;
    let samples = args
        .duration
        .map(|d| (d.as_secs_f64() / cfg.ts).round() as u64);
    let mut limits = SafetyLimits {
        watchdog_ns: args.watchdog.as_nanos() as u64,
        max_position: args.max_position,
        max_velocity: args.max_velocity,
        max_innovation: args.max_innovation,
        ..SafetyLimits::default()
    };
    // A set-point beyond the position bound would stop at once.
    if schedule.max_abs() >= limits.max_position {
        limits.max_position = 2.0 * schedule.max_abs();
    }
    let mut opts = LabOptions::controller(args.id.rig_id.clone(), args.controller.clone());
    opts.limits = limits;
    opts.samples = samples;
    opts.wait_rig = args.wait.wait_rig;
    opts.busy_poll = args.busy_poll;
    opts.current_limit = cfg.current_limit;
    let mut parameters = closed_loop_parameters(&args.controller, observer, &schedule, source);
    parameters["trajectory"] =
        serde_json::json!(args.trajectory.as_ref().map(|p| p.display().to_string()));
    parameters["duration_s"] = serde_json::json!(samples.map(|n| n as f64 * cfg.ts));
    parameters["watchdog_ms"] = serde_json::json!(args.watchdog.as_secs_f64() * 1e3);
    parameters["busy_poll"] = serde_json::json!(args.busy_poll);
    let coefficients = pipeline.coefficients();
    let law = ExperimentLaw::Pipeline {
        pipeline: Box::new(pipeline),
        targets: schedule,
    };
    Ok(Planned {
        law,
        opts,
        parameters,
        coefficients,
    })
}

/// Run the lab node as the controller, logging into `--record` when given (the log is
/// closed whatever the loop's outcome). `Err(Ok(code))`: the loop failed and was reported.
fn run_loop(
    args: &ControlCmd,
    session: &zenoh::Session,
    toml: &str,
    planned: Planned,
    stop: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<Result<LabReport, ExitCode>> {
    let Planned {
        law,
        opts,
        parameters,
        coefficients,
    } = planned;
    let t0 = Instant::now();
    let clock = move || t0.elapsed().as_nanos() as u64;
    Ok(match &args.record {
        Some(path) => {
            let info = SessionInfo::new(host_name(), unix_time_ns());
            let log = SessionLog::create(
                path,
                &args.id.rig_id,
                toml,
                "control",
                &parameters.to_string(),
                Some(&coefficients),
                info,
            )
            .with_context(|| format!("creating {}", path.display()))?;
            let mut sink = SessionLogSink {
                log,
                mode: args.controller.clone(),
            };
            let r = run_lab(session, &opts, law, &mut sink, stop, clock);
            let closed = sink
                .log
                .finish()
                .with_context(|| format!("closing {}", path.display()));
            match (r, closed) {
                (Ok(r), Ok(_)) => Ok(r),
                (Err(e), _) => Err(loop_failed(session, e)?),
                (Ok(_), Err(e)) => return Err(e),
            }
        }
        None => match run_lab(session, &opts, law, &mut NoSink, stop, clock) {
            Ok(r) => Ok(r),
            Err(e) => Err(loop_failed(session, e)?),
        },
    })
}

pub fn run(args: ControlCmd) -> anyhow::Result<ExitCode> {
    let mut checked = check(&args)?;
    let session = args.zenoh.open(Role::Connect, "starting the controller")?;
    let (toml, cfg) = connect_rig(&args, &session, checked.rig_file.take())?;
    // From here on a signal is the loop's to handle (safe stop, exit 130); while waiting
    // for the rig above, it ends the command at once.
    let stop = stop_flag()?;
    let planned = plan(&args, checked, &cfg)?;
    let report = match run_loop(&args, &session, &toml, planned, &stop)? {
        Ok(r) => r,
        Err(code) => return Ok(code),
    };
    // Let the zero command and the stop event leave before closing.
    std::thread::sleep(Duration::from_millis(50));
    if let Err(e) = zenoh::Wait::wait(session.close()) {
        tracing::warn!("closing the zenoh session: {e}");
    }
    let run = flexlab_report::runs::ControlRun {
        rig_id: &args.id.rig_id,
        controller: &args.controller,
        record: args.record.as_deref(),
    };
    let (json, text) =
        flexlab_report::runs::control_report(&run, &report, args.report.json, args.report.quiet);
    crate::args::print_report(json, &text)?;
    Ok(ExitCode::from(report.stop.exit_code()))
}
