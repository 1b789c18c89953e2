//! `flexlab identify SESSION…`: actuator and chain identification from the logs of the
//! identification experiments (`actuator`, `actuator --cal-mass`, `excite`, optionally
//! `rigid-move`); writes `params.toml` (the pipeline parameters, exact f64) and prints the
//! values with their uncertainties and condition numbers. Refuses what the data cannot
//! determine (exit status 2, with the reason), and an `-o` file that exists unless
//! `--force`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use flexlab_replay::identify::{identify_sessions, params_toml, SessionIdentifyError};

#[derive(Debug, Args)]
pub struct IdentifyCmd {
    /// Session files of the identification experiments (or quoted glob patterns).
    #[arg(required = true, value_name = "SESSION")]
    files: Vec<PathBuf>,
    /// Where to write the parameters.
    #[arg(long, short, default_value = "params.toml", value_name = "FILE")]
    out: PathBuf,
    /// Replace --out if it exists (otherwise refused, exit 2).
    #[arg(long)]
    force: bool,
    /// Print the identification as JSON too.
    #[arg(long)]
    json: bool,
}

pub fn run(cmd: IdentifyCmd) -> anyhow::Result<ExitCode> {
    crate::files::check_output(&cmd.out, cmd.force, "-o")?;
    let files = crate::files::expand(&cmd.files)?;
    let found = match identify_sessions(&files) {
        Ok(f) => f,
        Err(e @ (SessionIdentifyError::NoRuns | SessionIdentifyError::Undetermined(_))) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(2));
        }
        Err(e) => return Err(e.into()),
    };
    for (file, name) in &found.skipped {
        eprintln!(
            "warning: {file}: experiment `{name}` is not an identification experiment; skipped"
        );
    }
    let id = found.identification;
    let names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
    let text = params_toml(&id, &names).context("serialising the parameters")?;
    crate::files::write_whole(&cmd.out, text.as_bytes())?;
    if cmd.json {
        println!("{}", serde_json::to_string_pretty(&id)?);
    } else {
        println!(
            "actuator: mass {:.6e} ± {:.2e} kg, kf {:.6e} ± {:.2e} N/A (condition number {:.1})",
            id.mass.value, id.mass.sigma, id.kf.value, id.kf.sigma, id.actuator_condition_number
        );
        // Links numbered as docs/method.md §1 and the report number them: link j (k_j,
        // b_j) joins mass j to mass j+1, mass 0 the mover.
        for (j, (k, b)) in id.stiffness.iter().zip(&id.damping).enumerate() {
            println!(
                "link {j}: k{j} = {:.5e} ± {:.1e} N/m, b{j} = {:.4e} ± {:.1e} N·s/m",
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
