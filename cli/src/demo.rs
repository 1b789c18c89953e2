//! `flexlab demo`: the whole method in one command, on the embedded default — the
//! simulated `lab` rig, zenoh on loopback, files in a local folder. What it runs and writes
//! is `flexlab_report::demo`; this module parses the arguments, shows a progress bar, hands
//! the library the CLI's replay (its outputs written whole), and prints the summary.
//!
//! Exit status: 0 every figure met its target; 1 a figure missed it (the report says
//! which); 2 the demo could not run.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use clap::Args;
use flexlab_replay::engine::ReplayedSample;
use flexlab_replay::session::{ReplayOptions, ReplayReport};
use flexlab_report::error::BoxError;
use flexlab_report::{run_demo, DemoOptions, Progress, Replayer};

use crate::args::{Report, RigArgs};
use crate::outputs::{replay_with_samples, Formats};

/// Run the whole method on a simulated rig over loopback zenoh and write a report.
#[derive(Debug, Args)]
pub struct DemoCmd {
    #[command(flatten)]
    rig: RigArgs,
    /// Output folder (sessions, parameters, replays, plots, report).
    #[arg(long, short = 'o', default_value = "flexlab-demo", value_name = "DIR")]
    out: PathBuf,
    /// zenoh endpoint the simulated rigs listen on (default: a free loopback port).
    #[arg(long, value_name = "ENDPOINT")]
    listen: Option<String>,
    #[command(flatten)]
    report: Report,
    /// Keep the default observer noise, and drive the controller with the variant best on
    /// validation, instead of tuning the noise of every variant on the `excite` log and
    /// using the variant chosen there (docs/method.md §7.1), as `flexlab identify` does.
    #[arg(long)]
    no_tune_noise: bool,
}

/// The progress bar: one tick per step of the demo.
struct Bar(indicatif::ProgressBar);

impl Bar {
    fn new(steps: u64, hidden: bool) -> Self {
        let bar = if hidden {
            indicatif::ProgressBar::hidden()
        } else {
            indicatif::ProgressBar::new(steps)
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar.enable_steady_tick(Duration::from_millis(120));
        Self(bar)
    }
}

impl Progress for Bar {
    fn step(&self, what: &str) {
        self.0.set_message(what.to_string());
    }
    fn done(&self) {
        self.0.inc(1);
    }
}

/// The CLI's replay: outputs into a temporary folder, moved into place when complete.
struct CliReplay;

impl Replayer for CliReplay {
    fn replay(
        &mut self,
        file: &Path,
        opts: &ReplayOptions,
        outputs: Option<(&Path, &str)>,
        on_sample: &mut dyn FnMut(&ReplayedSample<'_>),
    ) -> Result<ReplayReport, BoxError> {
        Ok(replay_with_samples(
            file,
            opts,
            outputs,
            Formats::default(),
            on_sample,
            &mut |_| {},
        )?)
    }
}

pub fn run(cmd: DemoCmd) -> anyhow::Result<ExitCode> {
    let opts = DemoOptions {
        cfg: cmd.rig.load()?,
        out: cmd.out.clone(),
        listen: cmd.listen.clone(),
        tune_noise: !cmd.no_tune_noise,
    };
    let bar = Bar::new(8, cmd.report.quiet || cmd.report.json);
    let demo = run_demo(&opts, &mut CliReplay, &bar)?;
    bar.0.finish_and_clear();
    if cmd.report.json {
        println!("{}", serde_json::to_string_pretty(&demo.report)?);
    } else {
        print!("{}", flexlab_report::page::summary(&demo.report));
        println!("report: {}", demo.page.display());
    }
    let failed = demo.failed();
    if failed > 0 {
        eprintln!("{failed} figure(s) missed their target (see the report)");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}
