//! `flexlab import`: a lab log (CSV, Parquet, ROS 2 bag) into a flexlab session, mapped by
//! a TOML file (`docs/import.md`), its timing checked, so that `identify`, `replay` and
//! `compare` take it like a recorded session.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use clap::Args;

use crate::args::{Json, OutFile};
use flexlab_import::mapping::{ExperimentSpec, Mapping, Method, TimingPolicy};
use flexlab_import::{import, ImportOptions, ImportReport, Rig};

#[derive(Debug, Args)]
pub struct ImportCmd {
    /// The lab log: a CSV or Parquet file, or a ROS 2 bag (rosbag2 in MCAP).
    input: PathBuf,
    /// The mapping file (TOML): which column/topic is which signal, units, time base,
    /// timing policy, experiment (docs/import.md).
    #[arg(long, short, value_name = "FILE")]
    mapping: PathBuf,
    #[command(flatten)]
    out: OutFile,
    /// The rig the log was taken on: its configuration file (TOML); else the mapping's
    /// `rig`, else `--preset`.
    #[arg(long = "rig", alias = "rig-file", value_name = "FILE")]
    rig: Option<PathBuf>,
    /// The rig as a preset (`lab`, `sim`).
    #[arg(long, value_parser = ["lab", "sim"], conflicts_with = "rig")]
    preset: Option<String>,
    /// The rig id the session's channels are named with (default: the mapping's, else the
    /// rig's name).
    #[arg(long, value_name = "ID")]
    rig_id: Option<String>,
    /// Experiment kind (actuator, rigid-move, excite, regulate, pid, track, …); overrides
    /// the mapping's `experiment.kind`.
    #[arg(long, value_name = "KIND")]
    experiment: Option<String>,
    /// Calibration mass on the mover (kg).
    #[arg(long, value_name = "KG")]
    cal_mass: Option<f64>,
    /// The chain was detached from the mover.
    #[arg(long, conflicts_with = "attached")]
    detached: bool,
    /// The chain was attached to the mover.
    #[arg(long)]
    attached: bool,
    /// Set-point of the last mass (m).
    #[arg(long, value_name = "M", allow_hyphen_values = true)]
    target: Option<f64>,
    /// The controller that ran (lqr, pid), for `compare`.
    #[arg(long)]
    controller: Option<String>,
    /// Override the mapping's timing policy.
    #[arg(long, value_parser = ["reject", "keep", "resample-linear", "resample-hold"])]
    timing: Option<String>,
    #[command(flatten)]
    json: Json,
}

fn rig(cmd: &ImportCmd, mapping: &Mapping) -> anyhow::Result<Rig> {
    let file = cmd.rig.clone().or_else(|| {
        if cmd.preset.is_some() {
            None
        } else {
            mapping.rig.clone()
        }
    });
    match (file, &cmd.preset) {
        (Some(path), _) => {
            let text = flexlab_import::mapping::read_bounded(&path)
                .map_err(anyhow::Error::msg)
                .with_context(|| format!("reading rig configuration {}", path.display()))?;
            Ok(Rig::from_toml(&text, &path.display().to_string())?)
        }
        (None, Some(p)) => Ok(Rig::preset(p)?),
        (None, None) => bail!(
            "which rig was the log taken on? Pass --rig FILE (its configuration, e.g. from \
             `flexlab design --print-rig`), --preset lab|sim, or set `rig` in the mapping {}",
            mapping.file
        ),
    }
}

pub fn run(cmd: ImportCmd) -> anyhow::Result<ExitCode> {
    let mut mapping = Mapping::load(&cmd.mapping)?;
    if let Some(t) = &cmd.timing {
        mapping.policy = match t.as_str() {
            "reject" => TimingPolicy::Reject,
            "keep" => TimingPolicy::Keep,
            "resample-linear" => TimingPolicy::Resample(Method::Linear),
            _ => TimingPolicy::Resample(Method::Hold),
        };
    }
    let rig = rig(&cmd, &mapping)?;
    if !cmd.input.is_file() {
        bail!("{}: no such file", cmd.input.display());
    }
    cmd.out.check()?;
    let same = std::fs::canonicalize(&cmd.out.out).ok() == std::fs::canonicalize(&cmd.input).ok();
    if same {
        bail!("{}: the output is the input", cmd.out.out.display());
    }
    let opts = ImportOptions {
        rig,
        rig_id: cmd.rig_id.clone(),
        experiment: ExperimentSpec {
            kind: cmd.experiment.clone(),
            calibration_mass: cmd.cal_mass,
            chain_attached: if cmd.detached {
                Some(false)
            } else if cmd.attached {
                Some(true)
            } else {
                None
            },
            target: cmd.target,
            controller: cmd.controller.clone(),
        },
    };
    // Written under a temporary name and moved into place when whole: a refused or
    // interrupted import leaves no session behind (nor replaces an existing one).
    let tmp = crate::files::temporary(&cmd.out.out);
    crate::interrupt::register(&tmp);
    let report = import(&cmd.input, &mapping, &opts, &tmp)
        .map_err(anyhow::Error::from)
        .and_then(|r| {
            std::fs::rename(&tmp, &cmd.out.out).with_context(|| {
                format!("moving the session into place as {}", cmd.out.out.display())
            })?;
            Ok(r)
        });
    if report.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    crate::interrupt::unregister(&tmp);
    let mut report = report?;
    report.output = cmd.out.out.display().to_string();
    if cmd.json.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", text(&report));
    }
    Ok(ExitCode::SUCCESS)
}

/// The report as the terminal shows it.
pub fn text(r: &ImportReport) -> String {
    use std::fmt::Write;
    let t = &r.timing;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "imported {} ({}) → {}: {} samples, {} messages; rig `{}` (id {}), experiment `{}`",
        r.input, r.format, r.output, t.samples, r.messages, r.rig, r.rig_id, r.experiment
    );
    let _ = writeln!(
        s,
        "timing (policy {}, period {} ms, jitter tolerance {} %): {} rows, {} missing samples, \
         {} jittered (max {:.1} µs off its slot), {} not advancing, {} without a value",
        t.policy,
        t.period_s * 1e3,
        t.jitter_tolerance * 100.0,
        t.rows,
        t.missing,
        t.jittered,
        t.max_deviation_s * 1e6,
        t.not_advancing,
        t.missing_values
    );
    if t.policy.starts_with("resample") {
        let _ = writeln!(
            s,
            "resampled onto the rig's grid: {} samples interpolated, {} of them in gaps of \
             the input",
            t.interpolated, t.filled
        );
    } else if t.missing > 0 {
        let ranges: Vec<String> = t
            .missing_ranges
            .iter()
            .take(5)
            .map(|(a, b)| format!("{a}..={b}"))
            .collect();
        let _ = writeln!(
            s,
            "missing samples stay gaps in the session (replay reports them): {}{}",
            ranges.join(", "),
            if t.missing_ranges.len() > 5 {
                ", …"
            } else {
                ""
            }
        );
    }
    for d in &t.first_defects {
        let _ = writeln!(s, "  {d}");
    }
    if r.truth_missing > 0 {
        let _ = writeln!(
            s,
            "{} samples without ground truth (a truth value missing)",
            r.truth_missing
        );
    }
    for d in &r.derived {
        let _ = writeln!(s, "derived: {d}");
    }
    for n in &r.notes {
        let _ = writeln!(s, "{n}");
    }
    s
}
