//! `flexlab inspect SESSION`: what a session file holds (`flexlab_report::inspect`).
//! Exit status 3 when the file is damaged or cut short.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;

use crate::args::Json;

#[derive(Debug, Args)]
pub struct InspectCmd {
    /// The session file (MCAP).
    file: PathBuf,
    #[command(flatten)]
    json: Json,
}

pub fn run(cmd: InspectCmd) -> anyhow::Result<ExitCode> {
    let info = flexlab_report::inspect::inspect(&cmd.file)?;
    if cmd.json.json {
        println!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        print!("{}", info.text());
    }
    Ok(if info.complete() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}
