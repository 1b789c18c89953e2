//! `flexlab rig`: the simulated rig as a zenoh node.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{ArgGroup, Args};
use flexlab_transport::{run_rig_node, Excitation, Pace, RigNodeOptions, Role};

use crate::netargs::{parse_duration, stop_flag, ZenohArgs};

/// Run the simulated rig as a zenoh node: publish every sample, apply the commands.
///
/// Publishes `flexlab/<rig-id>/actuator/{current,encoder}` and `…/aux/encoders` each sample,
/// `…/config` (also answered to `get`) and `…/events` (start, stop); applies the latest
/// command on `…/command/current`, or runs a built-in open-loop input (`--excite`). Listens
/// on tcp/127.0.0.1:7447 unless `--listen`/`--zenoh-config` say otherwise. Stops after
/// `--samples`/`--duration`, or on SIGINT/SIGTERM. Exit status 1 if a lockstep command
/// timed out.
#[derive(Debug, Args)]
#[command(group(ArgGroup::new("pace").args(["realtime", "lockstep", "fast"])))]
pub struct RigCmd {
    #[command(flatten)]
    rig: crate::RigArgs,
    /// Rig id: the key prefix is flexlab/<rig-id>/.
    #[arg(long, default_value = "lab1", value_name = "ID")]
    rig_id: String,
    /// One sample per Ts on the wall clock, drift-free (the default).
    #[arg(long)]
    realtime: bool,
    /// Produce sample k+1 only after the command for sample k arrived on
    /// …/command/current (or --lockstep-timeout passed). With --excite the input runs
    /// inside the rig and nothing is awaited.
    #[arg(long)]
    lockstep: bool,
    /// As fast as the subscribers take the samples (publishers block, nothing is dropped).
    #[arg(long)]
    fast: bool,
    /// How long --lockstep waits for each command; a timeout holds the last command, is
    /// counted and announced on …/events.
    #[arg(long, default_value = "1s", value_parser = parse_duration, value_name = "DURATION")]
    lockstep_timeout: Duration,
    /// Built-in open-loop current input (also published on …/command/current); without it
    /// the rig applies the commands it receives.
    #[arg(long, value_name = "INPUT", value_parser = Excitation::NAMES)]
    excite: Option<String>,
    /// Stop after this many samples.
    #[arg(long, conflicts_with = "duration", value_name = "N")]
    samples: Option<u64>,
    /// Stop after this much sample time (e.g. 30s; the same as wall time with --realtime).
    #[arg(long, value_parser = parse_duration, value_name = "DURATION")]
    duration: Option<Duration>,
    /// Number the published samples from this index (the simulator still starts at rest).
    #[arg(long, default_value_t = 0, value_name = "INDEX")]
    start_index: u64,
    /// Before the first sample, wait until a subscriber matches every sample key (at most
    /// TIMEOUT, default 30s), so no early sample is lost.
    #[arg(long, value_name = "TIMEOUT", num_args = 0..=1, default_missing_value = "30s",
          value_parser = parse_duration)]
    wait_subscribers: Option<Duration>,
    /// Detach the chain from the mover (the unloaded actuator of `flexlab experiment
    /// actuator`).
    #[arg(long)]
    detached: bool,
    /// Clamp a calibration mass (kg) on the mover (`flexlab experiment actuator --cal-mass`).
    #[arg(long, value_name = "KG", default_value_t = 0.0)]
    cal_mass: f64,
    /// Override the rig configuration's noise seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Print the final report as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// No report at the end.
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

pub fn run(args: RigCmd) -> anyhow::Result<ExitCode> {
    let mut cfg = args.rig.load()?;
    if let Some(seed) = args.seed {
        cfg.seed = seed;
        cfg.validate("--seed")?;
    }
    let pace = if args.lockstep {
        Pace::Lockstep {
            timeout: args.lockstep_timeout,
        }
    } else if args.fast {
        Pace::Free
    } else {
        Pace::Realtime
    };
    let excite = match &args.excite {
        Some(name) => Some(name.parse::<Excitation>().map_err(anyhow::Error::msg)?),
        None => None,
    };
    let samples = match (args.samples, args.duration) {
        (Some(n), _) => Some(n),
        (None, Some(d)) => Some((d.as_secs_f64() / cfg.ts).round() as u64),
        (None, None) => None,
    };
    let mut opts = RigNodeOptions::new(args.rig_id.clone());
    opts.pace = pace;
    opts.excite = excite;
    opts.samples = samples;
    opts.start_index = args.start_index;
    opts.wait_subscribers = args.wait_subscribers;
    // Checked before the rig starts: every sample's time (index × Ts in ns) must fit u64.
    cfg.check_index_span(args.start_index, samples)
        .map_err(|e| anyhow::anyhow!("--start-index: {e}"))?;
    crate::experiment::check_cal_mass(args.cal_mass)?;
    opts.setup = flexlab_transport::RigOptions {
        chain_attached: !args.detached,
        calibration_mass: args.cal_mass,
    };

    let stop = stop_flag()?;
    let session = args
        .zenoh
        .options()
        .open(Role::Listen)
        .context("starting the rig node")?;
    tracing::info!(rig_id = %args.rig_id, pace = pace.name(), "rig node running");
    let report = run_rig_node(&session, &cfg, &opts, &stop)
        .with_context(|| format!("rig node `{}`", args.rig_id))?;
    if let Err(e) = zenoh::Wait::wait(session.close()) {
        tracing::warn!("closing the zenoh session: {e}");
    }

    if args.json {
        let v = serde_json::json!({
            "rig_id": args.rig_id,
            "pace": pace.name(),
            "samples": report.samples,
            "first_index": report.first_index,
            "last_index": report.last_index,
            "overruns": report.overruns,
            "max_late_us": report.max_late_us,
            "lockstep_timeouts": report.lockstep_timeouts,
            "commands_received": report.commands_received,
            "stale_commands": report.stale_commands,
            "elapsed_s": report.elapsed_s,
            "unmatched": report.unmatched.iter().map(|(a, b)| [a, b]).collect::<Vec<_>>(),
            "aux_matched_samples": report.aux_matched_samples,
            "setup": flexlab_transport::RigSetup::from(opts.setup),
            "command_latency": {
                "count": report.latency.count,
                "p50_us": report.latency.p50_us,
                "p99_us": report.latency.p99_us,
                "p999_us": report.latency.p999_us,
                "max_us": report.latency.max_us,
                "missed_deadlines": report.latency.missed_deadlines,
            },
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else if !args.quiet {
        let last = report
            .last_index
            .map_or_else(|| "-".to_string(), |l| l.to_string());
        eprintln!(
            "rig {}: {} samples [{}, {}] in {:.2} s ({}), {} overruns (max late {:.0} µs), \
             {} commands received, {} lockstep timeouts",
            args.rig_id,
            report.samples,
            report.first_index,
            last,
            report.elapsed_s,
            pace.name(),
            report.overruns,
            report.max_late_us,
            report.commands_received,
            report.lockstep_timeouts,
        );
        if !report.unmatched.is_empty() {
            let ranges: Vec<String> = report
                .unmatched
                .iter()
                .map(|(a, b)| format!("[{a}, {b}]"))
                .collect();
            eprintln!(
                "  {} samples published while no subscriber matched (zenoh's view, to a few \
                 samples when one joins): {}",
                report.unmatched_samples(),
                ranges.join(" ")
            );
        }
    }
    Ok(if report.lockstep_timeouts > 0 {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}
