//! `flexlab experiment`: the method's experiments on a rig over zenoh, each recorded into a
//! self-describing session (issue 5); and `flexlab compare`: the LQR-vs-PID table from two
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

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context};
use clap::{Args, Subcommand};
use flexlab_model::{ChainParams, RigConfig};
use flexlab_pipeline::experiment::Experiment;
use flexlab_pipeline::metrics::{control_metrics, ControlMetrics};
use flexlab_pipeline::PipelineCoefficients;
use flexlab_recorder::{read_session, SessionInfo};
use flexlab_replay::session::{EXPERIMENT_METADATA, PIPELINE_METADATA};
use flexlab_schemas::{ActuatorEncoder, AuxEncoders, CurrentCommand};
use flexlab_transport::experiment::{run_experiment, ClosedLoop, ExperimentPlan};
use flexlab_transport::record::unix_time_ns;
use flexlab_transport::{RigOptions, RigSetup, Role};
use serde::Serialize;

use crate::control::{host_name, pipeline_params, rig_config, targets};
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
    /// The PID baseline on the same target.
    Pid {
        #[command(flatten)]
        common: Common,
        #[command(flatten)]
        law: LawArgs,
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
    /// Rig id: the key prefix is flexlab/<rig-id>/.
    #[arg(long, default_value = "lab1", value_name = "ID")]
    rig_id: String,
    /// The session file to write (MCAP).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Sample time to drive; default: the experiment's (actuator 8 s, rigid-move 6 s,
    /// excite 12 s, regulate/pid/track 3 s).
    #[arg(long, value_parser = parse_duration, value_name = "DURATION")]
    duration: Option<Duration>,
    /// How long to wait for the rig (configuration and first sample).
    #[arg(long, default_value = "30s", value_parser = parse_duration, value_name = "DURATION")]
    wait_rig: Duration,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

#[derive(Debug, Args)]
struct LawArgs {
    /// Pipeline parameters (TOML from `flexlab identify`); default: the rig's configuration
    /// (a simulated rig's truth, warned).
    #[arg(long, value_name = "FILE")]
    params: Option<PathBuf>,
    /// Set-point of the last mass (m); default: the rig configuration's target.
    #[arg(long, value_name = "M")]
    target: Option<f64>,
    /// State observer variant (overrides the parameters').
    #[arg(long, value_parser = ["arso", "encoder", "arso-exact"])]
    observer: Option<String>,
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

pub fn run(cmd: ExperimentCmd) -> anyhow::Result<ExitCode> {
    let (common, name_arg) = match &cmd.kind {
        Kind::Actuator { common, .. } => (common, "actuator"),
        Kind::RigidMove { common } => (common, "rigid-move"),
        Kind::Excite { common } => (common, "excite"),
        Kind::Regulate { common, .. } => (common, "regulate"),
        Kind::Pid { common, .. } => (common, "pid"),
        Kind::Track { common, .. } => (common, "track"),
    };
    let stop = stop_flag()?;
    let session = common
        .zenoh
        .options()
        .open(Role::Connect)
        .context("opening the zenoh session")?;
    let (toml, cfg, setup) = rig_config(&session, &common.rig_id, common.wait_rig)?;

    // The experiment: its rig set-up, law, duration, metadata.
    let seconds = common.duration.map(|d| d.as_secs_f64());
    let plan = match &cmd.kind {
        Kind::Actuator { cal_mass, .. } => {
            if !(cal_mass.is_finite() && *cal_mass >= 0.0) {
                bail!("--cal-mass {cal_mass} must be a finite mass ≥ 0 kg");
            }
            let exp = Experiment::Actuator {
                calibration_mass: *cal_mass,
            };
            ExperimentPlan::driven(&exp, &cfg, seconds)
        }
        Kind::RigidMove { .. } => ExperimentPlan::driven(&Experiment::RigidMove, &cfg, seconds),
        Kind::Excite { .. } => ExperimentPlan::driven(&Experiment::Excite, &cfg, seconds),
        Kind::Regulate { law, .. } | Kind::Pid { law, .. } | Kind::Track { law, .. } => {
            let (kind, trajectory) = match &cmd.kind {
                Kind::Pid { .. } => (ClosedLoop::Pid, None),
                Kind::Track { trajectory, .. } => (ClosedLoop::Track, trajectory.as_deref()),
                _ => (ClosedLoop::Regulate, None),
            };
            let (params, source) = pipeline_params(
                law.params.as_deref(),
                &cfg,
                &common.rig_id,
                law.observer.as_deref(),
            )?;
            let schedule = match trajectory {
                Some(_) => targets(law.target, trajectory, &cfg)?,
                None => kind.default_schedule(targets(law.target, None, &cfg)?.start()),
            };
            ExperimentPlan::closed_loop(kind, params, source, schedule, cfg.ts, seconds)?
        }
    };
    let needed = plan.setup;
    match setup {
        Some(s) if RigOptions::from(s) != needed => bail!(
            "rig `{}` is set up with {s}; experiment `{name_arg}` needs {} — restart it as \
             `{} --rig-id {}`",
            common.rig_id,
            RigSetup::from(needed),
            rig_flags(needed),
            common.rig_id
        ),
        Some(_) => {}
        None => eprintln!(
            "warning: rig `{}` does not announce its set-up; make sure it is {}",
            common.rig_id,
            RigSetup::from(needed)
        ),
    }
    let name = plan.name.clone();
    let samples = plan.samples;
    let mut sink = plan
        .create_log(
            &common.out,
            &common.rig_id,
            &toml,
            SessionInfo::new(host_name(), unix_time_ns()),
        )
        .with_context(|| format!("creating {}", common.out.display()))?;
    let opts = plan.options(&common.rig_id, &cfg, common.wait_rig);
    let law = plan.law;
    eprintln!(
        "experiment {name}: {samples} samples on rig `{}` (start it as `{} --rig-id {} \
         --samples {samples} --wait-subscribers`)",
        common.rig_id,
        rig_flags(needed),
        common.rig_id
    );
    let report = run_experiment(&session, &opts, law, &mut sink, &stop);
    let summary = sink.log.finish();
    std::thread::sleep(Duration::from_millis(50));
    if let Err(e) = zenoh::Wait::wait(session.close()) {
        tracing::warn!("closing the zenoh session: {e}");
    }
    let report = report.with_context(|| format!("experiment {name}"))?;
    summary.with_context(|| format!("closing {}", common.out.display()))?;
    if common.json {
        let v = serde_json::json!({
            "experiment": name,
            "out": common.out.display().to_string(),
            "samples": report.samples,
            "first_index": report.first_index,
            "last_index": report.last_index,
            "frames_logged": report.frames_logged,
            "frames_with_aux": report.frames_with_aux,
            "received": report.received,
            "peak_command": report.peak_command,
            "saturated": report.saturated,
            "elapsed_s": report.elapsed_s,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        eprintln!(
            "experiment {name}: {} samples in {:.2} s, {} frames logged ({} with aux encoders), \
             peak {:.3} A, {} saturated → {}",
            report.samples,
            report.elapsed_s,
            report.frames_logged,
            report.frames_with_aux,
            report.peak_command,
            report.saturated,
            common.out.display()
        );
    }
    if report.frames_logged < report.samples {
        eprintln!(
            "warning: {} driven samples were not logged",
            report.samples - report.frames_logged
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Print the LQR-vs-PID table from recorded regulation sessions, judged on their auxiliary
/// encoders (docs/method.md §9).
///
/// Settling (±2 %, staying in ≥ 0.5 s), overshoot, residual RMS and peak-to-peak of
/// `x_n − r` over the last second, and peak current / saturated samples from the logged
/// commands. The final chain energy uses the measured positions (actuator encoder and
/// auxiliary encoders) at the end, velocities differenced over the last 10 samples, on the
/// chain model of the logged parameters (the rig configuration's when the file has none).
/// Exit status 1 with `--check` when a figure misses its target (LQR: settling ≤ 0.6 s,
/// overshoot ≤ 2 %, residual RMS ≤ 5 µm, no saturation; the other sessions' residual RMS
/// ≥ 10× the first's).
#[derive(Debug, Args)]
pub struct CompareCmd {
    /// Sessions; the first is the reference (the sensorless LQR), e.g. regulate.mcap
    /// pid.mcap.
    #[arg(required = true, num_args = 2.., value_name = "SESSION")]
    files: Vec<PathBuf>,
    /// Print as JSON.
    #[arg(long)]
    json: bool,
    /// Exit with status 1 when a figure misses its target.
    #[arg(long)]
    check: bool,
}

#[derive(Debug, Clone, Serialize)]
struct Row {
    file: String,
    experiment: String,
    controller: String,
    samples: usize,
    metrics: ControlMetrics,
    energy_model: String,
}

#[derive(Debug, Clone, Serialize)]
struct Check {
    name: String,
    value: f64,
    target: String,
    pass: bool,
}

fn session_metrics(path: &Path) -> anyhow::Result<Row> {
    let s = read_session(path).with_context(|| format!("reading {}", path.display()))?;
    let file = path.display().to_string();
    let toml = s
        .rig_config()
        .with_context(|| format!("{file}: no rig configuration"))?;
    let cfg = RigConfig::from_toml(toml, &file)?;
    let exp = s.metadata(EXPERIMENT_METADATA);
    let experiment = exp.and_then(|m| m.get("name")).cloned().unwrap_or_default();
    let parameters: serde_json::Value = exp
        .and_then(|m| m.get("parameters"))
        .and_then(|p| serde_json::from_str(p).ok())
        .unwrap_or(serde_json::Value::Null);
    let coefficients: Option<PipelineCoefficients> = s
        .metadata(PIPELINE_METADATA)
        .and_then(|m| m.get("coefficients"))
        .map(|j| serde_json::from_str(j))
        .transpose()
        .with_context(|| format!("{file}: metadata {PIPELINE_METADATA}"))?;
    let target = coefficients
        .as_ref()
        .map(|c| c.target)
        .or_else(|| parameters["target"].as_f64())
        .unwrap_or(cfg.target);
    let n = cfg.n();
    let mut aux: std::collections::BTreeMap<u64, Vec<f64>> = Default::default();
    for m in s.decode_all::<AuxEncoders>()? {
        aux.entry(m.index).or_insert(m.positions);
    }
    if aux.is_empty() {
        bail!(
            "{file}: no auxiliary encoders (a `flexlab control --record` log has none: record \
             with `flexlab record` in parallel, or use `flexlab experiment regulate|pid`)"
        );
    }
    let mut x0: std::collections::BTreeMap<u64, f64> = Default::default();
    for m in s.decode_all::<ActuatorEncoder>()? {
        x0.entry(m.index).or_insert(m.position());
    }
    let mut cmd: std::collections::BTreeMap<u64, (f64, bool)> = Default::default();
    for m in s.decode_all::<CurrentCommand>()? {
        cmd.entry(m.index).or_insert((m.current(), m.saturated));
    }
    // Samples with every signal, contiguous from the first.
    let first = *aux.keys().next().unwrap_or(&0);
    let mut tip = Vec::new();
    let mut states: Vec<Vec<f64>> = Vec::new();
    let mut commands = Vec::new();
    let mut saturated = 0usize;
    for k in first.. {
        let (Some(a), Some(&p)) = (aux.get(&k), x0.get(&k)) else {
            break;
        };
        if a.len() != n {
            bail!(
                "{file}: sample {k} has {} aux encoders, the rig {n}",
                a.len()
            );
        }
        tip.push(a[n - 1]);
        let mut x = Vec::with_capacity(n + 1);
        x.push(p);
        x.extend_from_slice(a);
        states.push(x);
        if let Some(&(c, sat)) = cmd.get(&k) {
            commands.push(c);
            saturated += usize::from(sat);
        }
    }
    if tip.len() < (1.5 / cfg.ts) as usize {
        bail!("{file}: only {} contiguous samples", tip.len());
    }
    // Final energy relative to the target rest, positions measured, velocities differenced.
    let (chain, mover, energy_model): (ChainParams, f64, String) =
        match coefficients.as_ref().and_then(|c| c.params.as_ref()) {
            Some(p) => (p.chain.clone(), p.actuator.mass, "logged parameters".into()),
            None => (
                cfg.chain.clone(),
                cfg.true_mass(),
                "rig configuration".into(),
            ),
        };
    let lag = 10usize;
    let last = &states[states.len() - 1];
    let back = &states[states.len() - 1 - lag];
    let mut energy = 0.0;
    for j in 0..=n {
        let v = (last[j] - back[j]) / (lag as f64 * cfg.ts);
        let m = if j == 0 { mover } else { chain.masses[j - 1] };
        energy += 0.5 * m * v * v;
    }
    for j in 0..n {
        let dx = (last[j] - target) - (last[j + 1] - target);
        energy += 0.5 * chain.stiffness[j] * dx * dx;
    }
    let metrics = control_metrics(&tip, &commands, saturated, target, 0, cfg.ts, energy);
    let controller = parameters["controller"]
        .as_str()
        .map(str::to_string)
        .unwrap_or_else(|| experiment.clone());
    Ok(Row {
        file,
        experiment,
        controller,
        samples: tip.len(),
        metrics,
        energy_model,
    })
}

pub fn compare(cmd: CompareCmd) -> anyhow::Result<ExitCode> {
    let rows = cmd
        .files
        .iter()
        .map(|f| session_metrics(f))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let lqr = &rows[0].metrics;
    let mut checks = Vec::new();
    let mut check = |name: String, value: f64, target: &str, pass: bool| {
        checks.push(Check {
            name,
            value,
            target: target.into(),
            pass,
        })
    };
    let settle = lqr.settling_time.unwrap_or(f64::INFINITY);
    check(
        format!("{} settling time (2 %) s", rows[0].controller),
        settle,
        "≤ 0.6",
        settle <= 0.6,
    );
    check(
        format!("{} overshoot %", rows[0].controller),
        lqr.overshoot_pct,
        "≤ 2",
        lqr.overshoot_pct <= 2.0,
    );
    check(
        format!("{} residual RMS, last second, µm", rows[0].controller),
        1e6 * lqr.residual_rms,
        "≤ 5",
        lqr.residual_rms <= 5e-6,
    );
    check(
        format!("{} saturated samples", rows[0].controller),
        lqr.saturated_samples as f64,
        "= 0",
        lqr.saturated_samples == 0,
    );
    for r in &rows[1..] {
        let ratio = r.metrics.residual_rms / lqr.residual_rms.max(f64::MIN_POSITIVE);
        check(
            format!(
                "{} / {} residual vibration",
                r.controller, rows[0].controller
            ),
            ratio,
            "≥ 10",
            ratio >= 10.0,
        );
    }
    if cmd.json {
        let v = serde_json::json!({ "sessions": rows, "checks": checks });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        let mut o = String::new();
        let _ = writeln!(
            o,
            "Control, last mass to {} mm (figures from the recorded auxiliary encoders)",
            1e3 * lqr.target
        );
        let _ = writeln!(
            o,
            "  {:<11} {:>10} {:>11} {:>13} {:>13} {:>12} {:>10} {:>6}  session",
            "law",
            "settle s",
            "overshoot %",
            "resid RMS µm",
            "resid p2p µm",
            "energy J",
            "peak A",
            "sat"
        );
        for r in &rows {
            let m = &r.metrics;
            let settle = m
                .settling_time
                .map_or("never".to_string(), |s| format!("{s:.3}"));
            let _ = writeln!(
                o,
                "  {:<11} {:>10} {:>11.3} {:>13.3} {:>13.3} {:>12.3e} {:>10.3} {:>6}  {}",
                r.controller,
                settle,
                m.overshoot_pct,
                1e6 * m.residual_rms,
                1e6 * m.residual_p2p,
                m.final_energy,
                m.peak_current,
                m.saturated_samples,
                r.file
            );
        }
        let _ = writeln!(
            o,
            "  (energy: measured positions, velocities differenced over 10 samples, on the \
             chain model of the {})",
            rows[0].energy_model
        );
        let _ = writeln!(o, "\nTargets");
        for c in &checks {
            let _ = writeln!(
                o,
                "  [{}] {:<45} {:>12.4} (target {})",
                if c.pass { "pass" } else { "FAIL" },
                c.name,
                c.value,
                c.target
            );
        }
        print!("{o}");
    }
    let failed = checks.iter().filter(|c| !c.pass).count();
    if cmd.check && failed > 0 {
        eprintln!("{failed} figure(s) missed their target");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}
