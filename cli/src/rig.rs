//! `flexlab rig`: the simulated rig as a zenoh node.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{ArgGroup, Args};
use flexlab_nodes::{run_rig_node, Excitation, Pace, Participant, RigNodeOptions, Role};

use crate::args::{Report, RigId, RigSide, RunLength};
use crate::exit::Status;
use crate::netargs::{parse_duration, stop_flag, ZenohArgs};

/// Run the simulated rig as a zenoh node: publish every sample, apply the commands.
///
/// Publishes `flexlab/<rig-id>/actuator/{current,encoder}` and `…/aux/encoders` each sample,
/// `…/config` (also answered to `get`) and `…/events` (start, stop); applies the latest
/// command on `…/command/current`, or runs a built-in open-loop input (`--excite`). Listens
/// on tcp/127.0.0.1:7447 unless `--listen`/`--zenoh-config` say otherwise. Stops after
/// `--samples`/`--duration`, or on SIGINT/SIGTERM.
///
/// Received commands are applied only when valid (finite, at most 100× the current limit,
/// for the current sample, the next or a recent one, the first for their sample); the
/// others are counted by reason. With no valid command for `--command-watchdog` the rig
/// applies zero current (event `command-watchdog`). At the end it publishes its `stop`
/// event (with `last_index=N`) and waits until every recorder present confirms sample N
/// on every channel, or `--drain-timeout`.
///
/// Exit status: 0 ok; 1 a recorder did not confirm every sample (or left during the run
/// before confirming the end), or a lockstep command timed out (`--lockstep-timeout`: the
/// rig held the last command and went on); 2 bad input (or the transport failed); 130
/// SIGINT/SIGTERM (after the stop event and the drain, like any end of a run).
#[derive(Debug, Args)]
#[command(group(ArgGroup::new("pace").args(["realtime", "lockstep", "fast"])))]
#[command(
    after_help = "Exit status: 0 ok; 1 a recorder did not confirm every sample within \
    --drain-timeout (or left during the run before confirming the end), or a lockstep \
    command timed out (--lockstep-timeout); 2 bad input (or the transport failed); 130 \
    interrupted by SIGINT/SIGTERM, after the stop event and the drain."
)]
pub struct RigCmd {
    #[command(flatten)]
    rig: crate::args::RigArgs,
    #[command(flatten)]
    id: RigId,
    /// One sample per Ts on the wall clock, drift-free (the default).
    #[arg(long)]
    realtime: bool,
    /// Produce sample k+1 only after the command for sample k arrived on
    /// …/command/current (or --lockstep-timeout passed). With --excite the input runs
    /// inside the rig and nothing is awaited.
    #[arg(long)]
    lockstep: bool,
    /// As fast as the transport takes the samples: a publisher blocks while a subscriber's
    /// queue is full, so a connected subscriber loses none; samples published before a
    /// subscriber matches are not delivered to it (use --wait-subscribers / --wait-recorders,
    /// the report counts them), and zenoh closes a link blocked longer than its
    /// wait_before_close (60 s).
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
    #[command(flatten)]
    length: RunLength,
    /// Number the published samples from this index (the simulator still starts at rest).
    #[arg(long, default_value_t = 0, value_name = "INDEX")]
    start_index: u64,
    /// Before the first sample, wait until N recorders are present (their liveliness
    /// tokens), at most the --wait-subscribers timeout (30s without it).
    #[arg(long, value_name = "N")]
    wait_recorders: Option<usize>,
    /// The same as --wait-for controller: start once a controller is present.
    #[arg(long)]
    wait_controller: bool,
    #[command(flatten)]
    side: RigSide,
    /// Override the rig configuration's noise seed.
    #[arg(long)]
    seed: Option<u64>,
    #[command(flatten)]
    report: Report,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

pub fn run(args: RigCmd) -> anyhow::Result<ExitCode> {
    let cfg = rig_config(&args)?;
    let opts = node_options(&args, &cfg)?;
    let stop = stop_flag()?;
    let session = args.zenoh.open(Role::Listen, "starting the rig node")?;
    tracing::info!(rig_id = %args.id.rig_id, pace = opts.pace.name(), "rig node running");
    let report = run_rig_node(&session, &cfg, &opts, &stop)
        .with_context(|| format!("rig node `{}`", args.id.rig_id))?;
    if let Err(e) = zenoh::Wait::wait(session.close()) {
        tracing::warn!("closing the zenoh session: {e}");
    }
    if args.report.json {
        let v = flexlab_report::runs::rig_node_json(&args.id.rig_id, &opts, &report);
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else if !args.report.quiet {
        eprint!(
            "{}",
            flexlab_report::runs::rig_node_text(&args.id.rig_id, &opts, &report)
        );
    }
    let (id, side) = (&args.id.rig_id, &args.side);
    eprint!(
        "{}",
        flexlab_report::runs::rig_node_failures(
            id,
            side.drain_timeout,
            args.lockstep_timeout,
            &report
        )
    );
    if stop.load(std::sync::atomic::Ordering::SeqCst) {
        eprintln!(
            "rig {}: interrupted after {} samples; stop event published, recorders drained",
            args.id.rig_id, report.samples
        );
        return Ok(Status::Interrupted.into());
    }
    Ok(
        if report.lockstep_timeouts > 0
            || !report.undrained.is_empty()
            || !report.departed_recorders.is_empty()
        {
            Status::CheckFailed.into()
        } else {
            ExitCode::SUCCESS
        },
    )
}

/// The simulated rig's configuration: `--rig`/`--preset`, with `--seed`.
fn rig_config(args: &RigCmd) -> anyhow::Result<flexlab_model::RigConfig> {
    let mut cfg = args.rig.load()?;
    cfg.simulator("`flexlab rig`")?;
    if let (Some(seed), Some(sim)) = (args.seed, cfg.simulator.as_mut()) {
        sim.seed = seed;
        cfg.validate("--seed")?;
    }
    Ok(cfg)
}

/// The rig node's options from the arguments, checked before the rig starts: the pace,
/// the input, the sample count (`--duration` in samples of `cfg`), whom to wait for, the
/// watchdog, the drain and the mechanical set-up.
fn node_options(args: &RigCmd, cfg: &flexlab_model::RigConfig) -> anyhow::Result<RigNodeOptions> {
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
    let samples = args.length.samples(cfg.ts);
    let mut opts = RigNodeOptions::new(args.id.rig_id.clone());
    opts.pace = pace;
    opts.excite = excite;
    opts.samples = samples;
    opts.start_index = args.start_index;
    let side = &args.side;
    opts.wait_subscribers = side.wait_subscribers;
    let wait = side.wait_subscribers.unwrap_or(Duration::from_secs(30));
    opts.wait_recorders = args.wait_recorders.map(|n| (n, wait));
    let controller = match args.wait_controller {
        true => Some(Participant::parse("controller").map_err(anyhow::Error::msg)?),
        false => None,
    };
    opts.wait_for = side.wait_for(controller);
    opts.command_watchdog = side.command_watchdog.0;
    opts.drain_timeout = side.drain_timeout;
    // Every sample's time (index × Ts in ns) must fit u64.
    cfg.check_index_span(args.start_index, samples)
        .map_err(|e| anyhow::anyhow!("--start-index: {e}"))?;
    opts.setup = side.setup()?.into();
    Ok(opts)
}
