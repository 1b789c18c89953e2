//! `flexlab identify SESSION…`: actuator and chain identification from the logs of the
//! identification experiments (`actuator`, `actuator --cal-mass`, `excite`, optionally
//! `rigid-move`); writes `params.toml` (the pipeline parameters, exact f64) and prints the
//! values with their uncertainties and condition numbers. Refuses what the data cannot
//! determine (exit status 2, with the reason).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use flexlab_pipeline::identify::{identify, IdentifyError, RunKind, RunRecord};
use flexlab_replay::session::read_run;

#[derive(Debug, Args)]
pub struct IdentifyCmd {
    /// Session files of the identification experiments.
    #[arg(required = true, value_name = "SESSION")]
    files: Vec<PathBuf>,
    /// Where to write the parameters.
    #[arg(long, short, default_value = "params.toml", value_name = "FILE")]
    out: PathBuf,
    /// Print the identification as JSON too.
    #[arg(long)]
    json: bool,
}

fn kind_of(name: &str) -> Option<RunKind> {
    if name.starts_with("actuator") {
        Some(RunKind::Actuator)
    } else if name == "rigid-move" {
        Some(RunKind::RigidMove)
    } else if name == "excite" {
        Some(RunKind::Excite)
    } else {
        None
    }
}

pub fn run(cmd: IdentifyCmd) -> anyhow::Result<ExitCode> {
    let mut runs = Vec::new();
    for f in &cmd.files {
        let r = read_run(f)?;
        let name = r.experiment.clone().unwrap_or_default();
        let Some(kind) = kind_of(&name) else {
            eprintln!(
                "warning: {}: experiment `{name}` is not an identification experiment; skipped",
                f.display()
            );
            continue;
        };
        let cal = r.parameters["calibration_mass"].as_f64().unwrap_or(0.0);
        runs.push((kind, cal, r));
    }
    let Some((_, _, first)) = runs.first() else {
        eprintln!("error: no identification experiment among the files");
        return Ok(ExitCode::from(2));
    };
    let nominal = first.rig.clone();
    let records: Vec<RunRecord<'_>> = runs
        .iter()
        .map(|(kind, cal, r)| RunRecord {
            name: &r.file,
            kind: *kind,
            calibration_mass: *cal,
            current: &r.current,
            position: &r.position,
            velocity: &r.velocity,
        })
        .collect();
    let id = match identify(&nominal, &records) {
        Ok(id) => id,
        Err(IdentifyError::Undetermined(why)) => {
            eprintln!("error: cannot identify: {why}");
            return Ok(ExitCode::from(2));
        }
        Err(e) => return Err(e.into()),
    };
    let text = toml::to_string(&id.params).context("serialising the parameters")?;
    let header = format!(
        "# flexlab identify: pipeline parameters identified from {}\n\
         # mass {:.6e} ± {:.1e} kg, kf {:.6e} ± {:.1e} N/A, actuator condition number {:.1}\n",
        cmd.files
            .iter()
            .map(|f| f.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
        id.mass.value,
        id.mass.sigma,
        id.kf.value,
        id.kf.sigma,
        id.actuator_condition_number
    );
    std::fs::write(&cmd.out, format!("{header}{text}"))
        .with_context(|| format!("writing {}", cmd.out.display()))?;
    if cmd.json {
        println!("{}", serde_json::to_string_pretty(&id)?);
    } else {
        println!(
            "actuator: mass {:.6e} ± {:.2e} kg, kf {:.6e} ± {:.2e} N/A (condition number {:.1})",
            id.mass.value, id.mass.sigma, id.kf.value, id.kf.sigma, id.actuator_condition_number
        );
        for (j, (k, b)) in id.stiffness.iter().zip(&id.damping).enumerate() {
            println!(
                "link {j}: k = {:.5e} ± {:.1e} N/m, b = {:.4e} ± {:.1e} N·s/m",
                k.value, k.sigma, b.value, b.sigma
            );
        }
        if let Some((k, b, c)) = id.paper_estimate {
            println!("paper rigid-move estimate: k = {k:.4} N/m, b = {b:.4} N·s/m (cond {c:.1})");
        }
        for n in &id.notes {
            println!("note: {n}");
        }
        println!("wrote {}", cmd.out.display());
    }
    Ok(ExitCode::SUCCESS)
}
