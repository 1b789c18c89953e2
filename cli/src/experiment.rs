//! `flexlab experiment`: the method's experiments on a rig over zenoh, each recorded into a
//! self-describing session; and `flexlab compare`: the LQR-vs-PID table from two
//! recorded sessions, judged on their auxiliary encoders.
//!
//! The experiment drives the rig with the drivers of `flexlab sim` (`actuator`,
//! `rigid-move`, `excite`) or with a pipeline designed from `--params` (`regulate`, `pid`,
//! `track`), and records every channel — auxiliary encoders included: it is a lab tool, not
//! the controller (`flexlab control` never reads them). The log carries `flexlab.experiment`
//! (`name`, `parameters` JSON with `calibration_mass`) so `flexlab identify` can use it, and
//! for the pipeline experiments `flexlab.pipeline` (the exact coefficients) so
//! `flexlab replay --verify` reproduces it bit for bit.
//!
//! The rig must run in lockstep with the experiment's set-up: the experiment asks the rig
//! (`get` on `…/config`) and refuses a mismatch, naming the `flexlab rig` flags to use.
//!
//! Exit status (experiment), as `flexlab control`'s: 0 completed; 1 a fault (the loop
//! failed; 0 A was still commanded); 2 bad input (an `--out` that exists without `--force`,
//! a missing folder, a rig set up otherwise); 3 watchdog (the rig silent for 2 s, or not
//! there within `--wait-rig`); 4 estimator divergence (pipeline experiments); 130
//! SIGINT/SIGTERM. Every stop commands 0 A, is announced, and the session is closed
//! complete up to the stop. Compare: 0 ok; 1 a figure
//! missed its target (`--check`); 2 bad input (a session that is not a control run).

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context};
use clap::{Args, Subcommand};
use flexlab_model::RigConfig;
use flexlab_nodes::record::unix_time_ns;
use flexlab_nodes::{run_lab, LabOptions, RigOptions, RigSetup, Role};
use flexlab_pipeline::experiment::plan::{ClosedLoop, ExperimentPlan};
use flexlab_pipeline::experiment::schedule::TargetSchedule;
use flexlab_pipeline::experiment::Experiment;
use flexlab_pipeline::PipelineParams;
use flexlab_recorder::SessionInfo;
use flexlab_replay::compare::{control_checks, session_metrics};
use flexlab_replay::sink::PlanLog;

use crate::args::{check_cal_mass, Json, LawArgs, OutFile, Report, RigId, WaitRig};
use crate::control::{host_name, load_params, pipeline_params, rig_config, targets};
use crate::netargs::{parse_duration, stop_flag, ZenohArgs};

/// Run one of the method's experiments on a rig over zenoh and record it.
#[derive(Debug, Args)]
pub struct ExperimentCmd {
    #[command(subcommand)]
    kind: Kind,
}

#[derive(Debug, Subcommand)]
enum Kind {
    /// Chain detached, PD sweep plus multi-sine (actuator identification, §4). Rig:
    /// `flexlab rig --lockstep --detached [--cal-mass KG]`.
    Actuator {
        /// Calibration mass clamped on the mover (kg); the rig must carry the same.
        #[arg(long, default_value_t = 0.0, value_name = "KG")]
        cal_mass: f64,
        #[command(flatten)]
        common: Common,
    },
    /// The paper's slow manoeuvre for its chain estimate (§6).
    RigidMove {
        #[command(flatten)]
        common: Common,
    },
    /// Closed-loop step plus a multi-sine covering the modes (chain identification and
    /// observer validation, §6–§7).
    Excite {
        #[command(flatten)]
        common: Common,
    },
    /// Sensorless LQR to the target (§8), the pipeline designed from --params.
    Regulate {
        #[command(flatten)]
        common: Common,
        #[command(flatten)]
        law: LawArgs,
    },
    /// The PID baseline on the same target (tuned on the identified model, docs/method.md
    /// §8); with --shaper, behind its ZV or ZVD set-point shaper (experiment `pid-zv`,
    /// `pid-zvd`).
    Pid {
        #[command(flatten)]
        common: Common,
        #[command(flatten)]
        law: LawArgs,
        /// The set-point shaper of the parameters' `pid_zv` or `pid_zvd`.
        #[arg(long, value_parser = ["zv", "zvd"])]
        shaper: Option<String>,
    },
    /// Sensorless LQR through a set-point sequence (--trajectory CSV `time_s,target`;
    /// default: the target, then half of it from 1.5 s).
    Track {
        #[command(flatten)]
        common: Common,
        #[command(flatten)]
        law: LawArgs,
        /// Set-point sequence CSV `time_s,target`.
        #[arg(long, value_name = "FILE")]
        trajectory: Option<PathBuf>,
    },
}

#[derive(Debug, Args)]
struct Common {
    #[command(flatten)]
    id: RigId,
    #[command(flatten)]
    out: OutFile,
    /// Sample time to drive; default: the experiment's (actuator 8 s, rigid-move 6 s,
    /// excite 12 s, regulate/pid/track 3 s).
    #[arg(long, value_parser = parse_duration, value_name = "DURATION")]
    duration: Option<Duration>,
    #[command(flatten)]
    wait: WaitRig,
    #[command(flatten)]
    report: Report,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn rig_flags(setup: RigOptions) -> String {
    let mut s = String::from("flexlab rig --lockstep");
    if !setup.chain_attached {
        s.push_str(" --detached");
    }
    if setup.calibration_mass != 0.0 {
        let _ = write!(s, " --cal-mass {}", setup.calibration_mass);
    }
    s
}

/// The law's inputs (`--params`, the set-points), read and checked before anything waits
/// for the rig.
type LawInputs = Option<(Option<PipelineParams>, Option<TargetSchedule>)>;

/// Every file and option of the experiment, checked before anything waits for the rig.
fn check(cmd: &ExperimentCmd) -> anyhow::Result<LawInputs> {
    Ok(match &cmd.kind {
        Kind::Actuator { cal_mass, .. } => {
            check_cal_mass(*cal_mass)?;
            None
        }
        Kind::Regulate { law, .. } | Kind::Pid { law, .. } | Kind::Track { law, .. } => {
            let trajectory = match &cmd.kind {
                Kind::Track { trajectory, .. } => trajectory.as_deref(),
                _ => None,
            };
            let params = law.params.as_deref().map(load_params).transpose()?;
            Some((params, targets(law.target, trajectory)?))
        }
        _ => None,
    })
}

/// The experiment's plan on rig configuration `cfg`: its rig set-up, law, duration and
/// metadata.
fn plan(
    cmd: &ExperimentCmd,
    common: &Common,
    early: &LawInputs,
    cfg: &RigConfig,
) -> anyhow::Result<ExperimentPlan> {
    let seconds = common.duration.map(|d| d.as_secs_f64());
    Ok(match &cmd.kind {
        Kind::Actuator { cal_mass, .. } => {
            let exp = Experiment::Actuator {
                calibration_mass: *cal_mass,
            };
            ExperimentPlan::driven(&exp, cfg, seconds)
        }
        Kind::RigidMove { .. } => ExperimentPlan::driven(&Experiment::RigidMove, cfg, seconds),
        Kind::Excite { .. } => ExperimentPlan::driven(&Experiment::Excite, cfg, seconds),
        Kind::Regulate { law, .. } | Kind::Pid { law, .. } | Kind::Track { law, .. } => {
            let (kind, trajectory) = match &cmd.kind {
                Kind::Pid { shaper, .. } => (
                    match shaper.as_deref() {
                        Some("zv") => ClosedLoop::PidZv,
                        Some(_) => ClosedLoop::PidZvd,
                        None => ClosedLoop::Pid,
                    },
                    None,
                ),
                Kind::Track { trajectory, .. } => (ClosedLoop::Track, trajectory.as_deref()),
                _ => (ClosedLoop::Regulate, None),
            };
            let (params, schedule) = match &early {
                Some((p, s)) => (p.as_ref(), s.clone()),
                None => (None, None),
            };
            let (params, source) = pipeline_params(
                law.params.as_deref().zip(params),
                cfg,
                &common.id.rig_id,
                law.observer.observer.as_deref(),
            )?;
            let schedule = match (trajectory, schedule) {
                (Some(_), Some(s)) => s,
                _ => kind.default_schedule(law.target.unwrap_or(cfg.target)),
            };
            ExperimentPlan::closed_loop(kind, params, source, schedule, cfg.ts, seconds)?
        }
    })
}

/// Refuse a rig set up otherwise than experiment `name_arg` needs (naming the flags to
/// restart it with); warn when the rig does not say.
fn check_setup(
    common: &Common,
    name_arg: &str,
    needed: RigOptions,
    setup: Option<RigSetup>,
) -> anyhow::Result<()> {
    match setup {
        Some(s) if RigOptions::from(s) != needed => bail!(
            "rig `{}` is set up with {s}; experiment `{name_arg}` needs {} — restart it as \
             `{} --rig-id {}`",
            common.id.rig_id,
            RigSetup::from(needed),
            rig_flags(needed),
            common.id.rig_id
        ),
        Some(_) => {}
        None => eprintln!(
            "warning: rig `{}` does not announce its set-up; make sure it is {}",
            common.id.rig_id,
            RigSetup::from(needed)
        ),
    }
    Ok(())
}

pub fn run(cmd: ExperimentCmd) -> anyhow::Result<ExitCode> {
    let (common, name_arg) = match &cmd.kind {
        Kind::Actuator { common, .. } => (common, "actuator"),
        Kind::RigidMove { common } => (common, "rigid-move"),
        Kind::Excite { common } => (common, "excite"),
        Kind::Regulate { common, .. } => (common, "regulate"),
        Kind::Pid { common, shaper, .. } => (
            common,
            match shaper.as_deref() {
                Some("zv") => "pid-zv",
                Some(_) => "pid-zvd",
                None => "pid",
            },
        ),
        Kind::Track { common, .. } => (common, "track"),
    };
    let early = check(&cmd)?;
    common.out.check()?;
    let session = common
        .zenoh
        .open(Role::Connect, "starting the experiment")?;
    let (toml, cfg, setup) = rig_config(&session, &common.id.rig_id, common.wait.wait_rig)?;
    // From here on a signal is the loop's to handle (safe stop, exit 130); while waiting
    // for the rig above, it ends the command at once.
    let stop = stop_flag()?;

    let plan = plan(&cmd, common, &early, &cfg)?;
    let needed = plan.setup;
    check_setup(common, name_arg, needed, setup)?;
    let name = plan.name.clone();
    let samples = plan.samples;
    let mut sink = plan
        .create_log(
            &common.out.out,
            &common.id.rig_id,
            &toml,
            SessionInfo::new(host_name(), unix_time_ns()),
        )
        .with_context(|| format!("creating {}", common.out.out.display()))?;
    let opts = plan.options(&common.id.rig_id, &cfg, common.wait.wait_rig);
    let law = plan.law;
    eprintln!(
        "experiment {name}: {samples} samples on rig `{}` (start it as `{} --rig-id {} \
         --samples {samples} --wait-subscribers`)",
        common.id.rig_id,
        rig_flags(needed),
        common.id.rig_id
    );
    let t0 = std::time::Instant::now();
    let clock = move || t0.elapsed().as_nanos() as u64;
    let report = run_lab(
        &session,
        &LabOptions::experiment(&opts),
        law,
        &mut sink,
        &stop,
        clock,
    );
    let summary = sink.log.finish();
    std::thread::sleep(Duration::from_millis(50));
    if let Err(e) = zenoh::Wait::wait(session.close()) {
        tracing::warn!("closing the zenoh session: {e}");
    }
    let report = match report {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: experiment {name}: {e}");
            eprintln!("stopped: fault (0 A commanded and the stop announced on the way out)");
            return Ok(ExitCode::from(1));
        }
    };
    summary.with_context(|| format!("closing {}", common.out.out.display()))?;
    let code = report.stop.exit_code();
    let (r, out) = (&common.report, &common.out.out);
    let (json, text) =
        flexlab_report::runs::experiment_report(&name, out, &report, r.json, r.quiet);
    crate::args::print_report(json, &text)?;
    Ok(ExitCode::from(code))
}

/// Print the LQR-vs-PID table from recorded regulation sessions, judged on their auxiliary
/// encoders (docs/method.md §9).
///
/// Settling (±2 %, staying in ≥ 0.5 s), overshoot, residual RMS and peak-to-peak of
/// `x_n − r` over the last second, and peak current / saturated samples from the logged
/// commands. The final chain energy uses the measured positions (actuator encoder and
/// auxiliary encoders) at the end, velocities differenced over the last 10 samples, on the
/// chain model of the logged parameters (the rig configuration's when the file has none).
/// With `--check` the figures are judged and each target printed (when the first session is
/// an LQR run: settling ≤ 0.6 s, overshoot ≤ 2 %, residual RMS ≤ 5 µm, no saturation; and
/// for each other session its residual vibration ≥ 10× the first's), exit status 1 when one
/// fails; without it no target is printed and the status is 0. Each law is named as logged.
#[derive(Debug, Args)]
pub struct CompareCmd {
    /// Sessions, one or more (quoted glob patterns are expanded, sorted); the first is the
    /// reference (the sensorless LQR), e.g. regulate.mcap pid.mcap.
    #[arg(required = true, num_args = 1.., value_name = "SESSION")]
    files: Vec<PathBuf>,
    #[command(flatten)]
    json: Json,
    /// Judge the figures against their targets: print each target with pass or FAIL (in
    /// JSON, `checks`) and exit with status 1 when one fails. Without it no target is
    /// judged and the status is 0.
    #[arg(long)]
    check: bool,
}

/// The controllers a session judged by `compare` may name.
const CONTROL_LAWS: [&str; 5] = ["lqr", "lqr-finite", "pid", "pid-zv", "pid-zvd"];

pub fn compare(cmd: CompareCmd) -> anyhow::Result<ExitCode> {
    let files = crate::files::expand(&cmd.files)?;
    let rows = files
        .iter()
        .map(|f| session_metrics(f))
        .collect::<Result<Vec<_>, _>>()?;
    // Only control runs are compared: an identification experiment (or a file that names
    // no controller) has no regulation to judge.
    for r in &rows {
        if !CONTROL_LAWS.contains(&r.controller.as_str()) {
            bail!(
                "{}: not a control run (experiment `{}`, controller `{}`); compare takes the \
                 sessions of `flexlab experiment regulate|pid|track` (controller {})",
                r.file,
                r.experiment,
                r.controller,
                CONTROL_LAWS.join(", ")
            );
        }
    }
    for n in rows.iter().flat_map(|r| &r.notes) {
        eprintln!("note: {n}");
    }
    let checks = control_checks(&rows);
    // The targets are judged, printed and followed by the exit status only with --check.
    let shown = cmd.check.then_some(checks.as_slice());
    if cmd.json.json {
        let v = match shown {
            Some(c) => serde_json::json!({ "sessions": rows, "checks": c }),
            None => serde_json::json!({ "sessions": rows }),
        };
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print!("{}", flexlab_report::runs::compare_table(&rows, shown));
    }
    let failed = checks.iter().filter(|c| !c.pass).count();
    if cmd.check && failed > 0 {
        eprintln!("{failed} figure(s) missed their target");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}
