//! `flexlab`: the lab's command line.
//!
//! One convention for every command (docs/cli.md, "Conventions"): exit statuses in
//! [`exit`] (0 ok, 1 a check failed, 2 bad input or usage — clap's own status for usage
//! errors —, 3 damaged input used in part, 130 interrupted); SIGINT/SIGTERM in
//! [`interrupt`]; outputs refused when they exist unless `--force`, in [`files`].

use std::process::ExitCode;

use anyhow::Context;
use args::{Json, RigArgs};
use clap::{Args, Parser, Subcommand};

mod args;
mod bridge;
mod completions;
mod control;
mod datasets;
mod demo;
mod exit;
mod experiment;
mod files;
mod identify;
mod import;
mod inspect;
mod interrupt;
mod netargs;
mod outputs;
mod physics;
mod record;
mod recover;
mod replay;
mod rig;
mod view;

/// Sensorless motion control of flexible systems: simulate, design, identify, validate.
#[derive(Debug, Parser)]
#[command(name = "flexlab", version, about, long_about = None)]
#[command(
    after_help = "Exit status (every command): 0 ok, 1 a check failed, 2 bad input or \
usage, 3 damaged input used in part, 130 interrupted (SIGINT/SIGTERM); `control` also 3 \
watchdog, 4 divergence. Outputs that exist are replaced only with --force."
)]
pub(crate) struct Cli {
    /// Log verbosity (error, warn, info, debug, trace); also RUST_LOG.
    #[arg(long, global = true, default_value = "warn")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The whole method in one command on a simulated rig over loopback zenoh: record the
    /// experiments, identify from the logs, validate the observers by replay, run LQR and
    /// PID online, verify replay bit for bit, and write a report (HTML, Markdown, JSON, PNG).
    Demo(demo::DemoCmd),
    /// Run the identification experiments, observer validation and LQR vs PID on the
    /// simulated rig in-process, and print every figure against the rig's truth.
    Sim(SimArgs),
    /// Print the designed model, weights, LQR gain and observer gain and eigenvalues.
    Design(DesignArgs),
    /// Run the simulated rig as a zenoh node (publishes every sample, applies commands).
    Rig(rig::RigCmd),
    /// Record a rig's zenoh messages into an MCAP session file (--view: live in Rerun too).
    Record(record::RecordCmd),
    /// Show rigs' signals live in a Rerun viewer as they arrive, recording nothing.
    View(view::ViewCmd),
    /// Rebuild an MCAP session cut short (e.g. a killed recorder): summary, indexes, report.
    Recover(recover::RecoverCmd),
    /// Rerun the pipeline on logged sessions: verify bit-exactness, judge the estimates
    /// against the auxiliary encoders, write Parquet/CSV/.rrd/PNG/metrics.
    Replay(replay::ReplayCmd),
    /// What a session file holds: channels, counts, time span, rate, gaps, configuration.
    Inspect(inspect::InspectCmd),
    /// Identify actuator and chain from identification-experiment logs; write params.toml.
    Identify(identify::IdentifyCmd),
    /// Sensorless control of a rig over zenoh (actuator keys only); safety stops with
    /// distinct exit statuses (0 completed, 3 watchdog, 4 divergence, 130 interrupted).
    Control(control::ControlCmd),
    /// Run one of the method's experiments on a rig over zenoh and record it.
    Experiment(experiment::ExperimentCmd),
    /// The LQR-vs-PID table from recorded sessions, judged on their auxiliary encoders.
    Compare(experiment::CompareCmd),
    /// Rebuild the reference sessions bit for bit, or check them against their manifest.
    Datasets(datasets::DatasetsCmd),
    /// Print a shell completion script (bash, zsh, fish, elvish, powershell).
    Completions(completions::CompletionsCmd),
    /// Write the man pages (`flexlab.1` and one per subcommand), or print `flexlab.1`.
    Man(completions::ManCmd),
    /// Import a lab log (CSV, Parquet, ROS 2 bag) into a session, mapped by a TOML file.
    Import(import::ImportCmd),
    /// Put a real rig on the key space: `bridge udp` for a real-time target's datagrams.
    Bridge(bridge::BridgeCmd),
}

#[derive(Debug, Args)]
struct SimArgs {
    #[command(flatten)]
    rig: RigArgs,
    #[command(flatten)]
    json: Json,
    /// Exit with status 1 if any figure misses its target (with --seeds: on any seed).
    #[arg(long)]
    check: bool,
    /// Run the method on N seeds (the rig's seed set to FIRST, FIRST+1, …) and print every
    /// figure's mean, worst and pass count and the σ coverage of every identified
    /// parameter, as Markdown (docs/seeds.md is this output).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=1000))]
    seeds: Option<u64>,
    /// The first seed of --seeds.
    #[arg(long, value_name = "FIRST", default_value_t = 1, requires = "seeds")]
    first_seed: u64,
    /// The physics degradation study (docs/physics.md is its output): the method on the rig
    /// without a [physics] table and with each option at two or three stated levels (Stribeck
    /// friction, current-loop bandwidth, command delay, hardening springs, compliant motor
    /// mount), on --seeds N seeds (default 3), as Markdown tables of every figure's mean,
    /// worst and pass count (--json: the figures; --check: exit 1 if a level misses).
    #[arg(long)]
    physics_study: bool,
    /// Design study: the disturbance compensation's corner g_d in rad/s instead of the
    /// rule's ω₁/10, or `off` (docs/method.md §8, docs/robustness.md).
    #[arg(long, value_name = "RAD_PER_S|off", value_parser = parse_bandwidth, conflicts_with = "physics_study")]
    disturbance_bandwidth: Option<Bandwidth>,
    /// Design study: the compensation learns only while the drive velocity is at most this
    /// (m/s) instead of the identified Coulomb smoothing velocity; 10 learns on every sample.
    #[arg(long, value_name = "M_PER_S", value_parser = parse_positive, conflicts_with = "physics_study")]
    disturbance_gate: Option<f64>,
}

/// `--disturbance-bandwidth`: a corner or off.
#[derive(Debug, Clone, Copy)]
struct Bandwidth(Option<f64>);

fn parse_positive(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        Ok(v) => Err(format!("{v} is not a finite positive number")),
        Err(e) => Err(format!("`{s}`: {e}")),
    }
}

fn parse_bandwidth(s: &str) -> Result<Bandwidth, String> {
    if s.eq_ignore_ascii_case("off") {
        Ok(Bandwidth(None))
    } else {
        parse_positive(s).map(|g| Bandwidth(Some(g)))
    }
}

impl SimArgs {
    fn overrides(&self) -> flexlab_pipeline::sim::DesignOverrides {
        flexlab_pipeline::sim::DesignOverrides {
            disturbance_bandwidth: self.disturbance_bandwidth.map(|b| b.0),
            disturbance_gate: self.disturbance_gate,
        }
    }
}

#[derive(Debug, Args)]
struct DesignArgs {
    #[command(flatten)]
    rig: RigArgs,
    #[command(flatten)]
    json: Json,
    /// Print a real rig's description as commented TOML (a lab's starting point for
    /// `--rig FILE`: no simulator section) and exit.
    #[arg(long, conflicts_with = "simulator")]
    print_rig: bool,
    /// Print the rig's whole configuration as TOML, the simulator's section included (the
    /// file of `flexlab rig --rig FILE`), and exit.
    #[arg(long)]
    simulator: bool,
    /// Design from these pipeline parameters (TOML, as written by `flexlab identify`)
    /// instead of the rig's truth; a rigid axis's (`masses = []`) gives the LQR of the
    /// actuator's position (docs/method.md §10).
    #[arg(long, value_name = "FILE", conflicts_with_all = ["print_rig", "simulator", "preset", "rig"])]
    params: Option<std::path::PathBuf>,
}

/// A report on stdout: as JSON with `json`, else as its `table`.
fn show_report<R: serde::Serialize>(
    report: &R,
    json: bool,
    table: fn(&R) -> String,
) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(report)?);
    } else {
        print!("{}", table(report));
    }
    Ok(())
}

/// `flexlab sim`: the method in process on the rig (read once): over seeds, a physics
/// study, or one run; a rigid axis (no chain masses, docs/method.md §10) runs its own
/// method (in the physics study too, without the links' option), and the options that
/// study the chain design are refused for it.
fn sim(args: SimArgs) -> anyhow::Result<ExitCode> {
    let cfg = args.rig.load()?;
    let rigid = cfg.chain.is_empty();
    if rigid && (args.disturbance_bandwidth.is_some() || args.disturbance_gate.is_some()) {
        anyhow::bail!(
            "rig `{}` is a rigid axis (no chain masses): --disturbance-bandwidth and \
             --disturbance-gate study the chain design and do not apply",
            cfg.name
        );
    }
    if args.physics_study {
        return physics::run(args);
    }
    let failed = if let Some(n) = args.seeds {
        cfg.simulator("flexlab sim --seeds")?;
        let seeds: Vec<u64> = (0..n).map(|i| args.first_seed.saturating_add(i)).collect();
        let study = if rigid {
            flexlab_pipeline::seeds::over_seeds_rigid(&cfg, &seeds)
        } else {
            flexlab_pipeline::seeds::over_seeds_with(&cfg, &seeds, &args.overrides())
        }
        .with_context(|| format!("simulating rig `{}` over {n} seeds", cfg.name))?;
        show_report(
            &study,
            args.json.json,
            flexlab_pipeline::seeds::SeedStudy::markdown,
        )?;
        let missed = study
            .figures
            .iter()
            .filter(|f| f.passed < seeds.len())
            .count();
        (missed > 0).then(|| format!("{missed} figure(s) missed their target on some seed"))
    } else {
        let simulating = || format!("simulating rig `{}`", cfg.name);
        let checks = if rigid {
            let report = flexlab_pipeline::rigid::run_rigid(&cfg).with_context(simulating)?;
            show_report(
                &report,
                args.json.json,
                flexlab_report::rigid_table::rigid_sim_report,
            )?;
            report.checks
        } else {
            let report = flexlab_pipeline::sim::run_sim_with(&cfg, &args.overrides())
                .with_context(simulating)?;
            show_report(
                &report,
                args.json.json,
                flexlab_report::sim_table::sim_report,
            )?;
            report.checks
        };
        let failed = checks.iter().filter(|c| !c.pass).count();
        (failed > 0).then(|| format!("{failed} figure(s) missed their target"))
    };
    match failed {
        Some(what) if args.check => {
            eprintln!("{what}");
            Ok(ExitCode::from(1))
        }
        _ => Ok(ExitCode::SUCCESS),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // zenoh's own warning for an endpoint it cannot listen on carries its source paths;
    // the command's error names the endpoint in words instead (unless asked for zenoh's).
    let directives = if cli.log == "warn" {
        "warn,zenoh::net::runtime::orchestrator=error".to_string()
    } else {
        cli.log.clone()
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(&directives));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    if let Err(e) = interrupt::install() {
        eprintln!("error: {}", flexlab_replay::error_chain(&e));
        return exit::Status::BadInput.into();
    }
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            let status = exit::status_of(&e);
            let word = match status {
                exit::Status::Interrupted => "interrupted",
                _ => "error",
            };
            eprintln!("{word}: {}", flexlab_replay::error_chain(&e));
            status.into()
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Demo(args) => demo::run(args),
        Command::Rig(args) => rig::run(args),
        Command::Record(args) => record::run(args),
        Command::View(args) => view::run(args),
        Command::Recover(args) => recover::run(args),
        Command::Replay(args) => replay::run(args),
        Command::Inspect(args) => inspect::run(args),
        Command::Identify(args) => identify::run(args),
        Command::Control(args) => control::run(args),
        Command::Experiment(args) => experiment::run(args),
        Command::Compare(args) => experiment::compare(args),
        Command::Datasets(args) => datasets::run(args),
        Command::Completions(args) => completions::completions(args),
        Command::Man(args) => completions::man(args),
        Command::Import(args) => import::run(args),
        Command::Bridge(args) => bridge::run(args),
        Command::Sim(args) => sim(args),
        Command::Design(args) => {
            let cfg = args.rig.load()?;
            if args.simulator {
                print!("{}", cfg.to_toml());
                return Ok(ExitCode::SUCCESS);
            }
            if args.print_rig {
                print!("{}", cfg.to_commented_toml());
                return Ok(ExitCode::SUCCESS);
            }
            let d = match &args.params {
                Some(path) => {
                    let params = control::load_params(path)?;
                    flexlab_pipeline::design::Design::new(params)
                        .with_context(|| format!("designing from {}", path.display()))?
                        .report()
                }
                None => flexlab_pipeline::design::design_from_truth(&cfg)
                    .with_context(|| format!("designing for rig `{}`", cfg.name))?,
            };
            if args.json.json {
                println!("{}", serde_json::to_string_pretty(&d)?);
            } else {
                print!("{}", flexlab_report::sim_table::design_summary(&d));
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
