//! `flexlab bridge`: live bridges between a real rig's own interface and the flexlab key
//! space (`docs/bridge.md`).

use std::net::SocketAddr;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Subcommand};
use flexlab_nodes::bridge::layout::Layout;
use flexlab_nodes::bridge::udp::{run_udp_bridge, BridgeEnd, UdpBridgeOptions};
use flexlab_nodes::Role;

use crate::args::{Report, RigId, RigSide, RunLength};
use crate::netargs::{parse_duration, stop_flag, ZenohArgs};

/// Put a real rig on the flexlab key space.
#[derive(Debug, Args)]
pub struct BridgeCmd {
    #[command(subcommand)]
    kind: BridgeKind,
}

#[derive(Debug, Subcommand)]
enum BridgeKind {
    /// A real-time target that sends one fixed-layout datagram per sample and applies the
    /// command datagrams it gets back (Simulink/dSPACE "UDP Send"/"UDP Receive").
    Udp(UdpCmd),
}

/// Bridge a UDP real-time target: each sample datagram from the target is published on
/// flexlab/<rig-id>/actuator/{current,encoder} (and …/aux/encoders when the layout has
/// them); each valid command on …/command/current goes back as a datagram. Publishes and
/// answers …/config from the rig file, start/stop events, holds the rig's liveliness token
/// and drains the recorders at the end, as `flexlab rig` does. Datagrams from another
/// address, of the wrong length, non-finite, repeated, conflicting, reordered, or further
/// ahead than the time since the last accepted sample allows are refused and counted (no
/// refused datagram makes the bridge refuse a genuine one); lost ones are counted. When no
/// valid command has gone to the target for --command-watchdog, the bridge sends 0 A on its
/// own clock, whatever arrives (event command-watchdog), until valid commands resume; on
/// every way out it sends a 0 A datagram. The run ends after --samples, on an interrupt, or
/// when the target stops sending for --target-timeout.
#[derive(Debug, Args)]
#[command(
    after_help = "Exit status: 0 ok; 1 datagrams lost or refused, the command watchdog \
    tripped, or a recorder did not confirm every sample; 2 bad input (or the transport \
    failed); 3 the target fell silent (--target-timeout) before --samples. Without \
    --samples, the target falling silent is the run's normal end. See docs/bridge.md."
)]
pub struct UdpCmd {
    #[command(flatten)]
    rig: crate::args::RigArgs,
    #[command(flatten)]
    id: RigId,
    /// Datagram layout file (TOML; default: little-endian doubles [index, current,
    /// position, velocity, aux_1…aux_n] in, [index, current] out; --print-layout shows it).
    #[arg(long, value_name = "FILE")]
    layout: Option<std::path::PathBuf>,
    /// Print the layout in use (the default, or --layout's) as TOML and exit.
    #[arg(long)]
    print_layout: bool,
    /// UDP address the bridge receives the sample datagrams on.
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:25000")]
    listen_udp: SocketAddr,
    /// UDP address of the target: command datagrams go there; sample datagrams from
    /// another IP address are refused.
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:25001")]
    target_addr: SocketAddr,
    /// Not this command's: everywhere else --target is a set-point in metres (refused,
    /// naming --target-addr).
    #[arg(long, hide = true, value_name = "ADDR")]
    target: Option<String>,
    #[command(flatten)]
    length: RunLength,
    /// How long to wait for the target's first datagram after the handshake.
    #[arg(long, default_value = "30s", value_parser = parse_duration, value_name = "DURATION")]
    wait_target: Duration,
    /// End the run when the target sent nothing for this long.
    #[arg(long, default_value = "1s", value_parser = parse_duration, value_name = "DURATION")]
    target_timeout: Duration,
    /// Never accept a datagram more than N ahead of the last accepted one (within N, a
    /// datagram is accepted only as far ahead as the time since the last accepted one
    /// allows).
    #[arg(long, default_value_t = 1000, value_name = "N")]
    max_jump: u64,
    #[command(flatten)]
    side: RigSide,
    #[command(flatten)]
    report: Report,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

pub fn run(args: BridgeCmd) -> anyhow::Result<ExitCode> {
    match args.kind {
        BridgeKind::Udp(a) => udp(a),
    }
}

fn udp(args: UdpCmd) -> anyhow::Result<ExitCode> {
    let cfg = args.rig.load()?;
    let layout = match &args.layout {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            Layout::from_toml(
                &text,
                &path.display().to_string(),
                cfg.chain.len(),
                cfg.current_limit,
            )?
        }
        None => Layout::simulink_doubles(cfg.chain.len()),
    };
    if args.print_layout {
        print!("{}", layout.to_toml());
        return Ok(ExitCode::SUCCESS);
    }
    if let Some(t) = &args.target {
        anyhow::bail!(
            "--target {t}: the target's UDP address is --target-addr (--target is a \
             set-point in metres in every other command)"
        );
    }
    let side = &args.side;
    let mut opts = UdpBridgeOptions::new(args.id.rig_id.clone(), args.listen_udp, args.target_addr);
    opts.samples = args.length.samples(cfg.ts);
    opts.wait_subscribers = side.wait_subscribers;
    opts.wait_for = side.wait_for(None);
    opts.wait_target = args.wait_target;
    opts.target_timeout = args.target_timeout;
    opts.max_jump = args.max_jump;
    opts.command_watchdog = side.command_watchdog.0;
    opts.drain_timeout = side.drain_timeout;
    opts.setup = side.setup()?;

    let stop = stop_flag()?;
    let session = args
        .zenoh
        .options()
        .open(Role::Listen)
        .context("starting the UDP bridge")?;
    let report = run_udp_bridge(&session, &cfg, &layout, &opts, &stop)
        .with_context(|| format!("UDP bridge `{}`", args.id.rig_id))?;
    if let Err(e) = zenoh::Wait::wait(session.close()) {
        tracing::warn!("closing the zenoh session: {e}");
    }
    if args.report.json {
        let v = flexlab_report::runs::bridge_json(&args.id.rig_id, &report);
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else if !args.report.quiet {
        let (id, listen, target) = (&args.id.rig_id, args.listen_udp, args.target_addr);
        eprint!(
            "{}",
            flexlab_report::runs::bridge_text(id, listen, target, &report)
        );
    }
    let d = &report.datagrams;
    Ok(ExitCode::from(if report.end == BridgeEnd::TargetSilent {
        3
    } else if d.refused() > 0
        || d.lost() > 0
        || report.watchdog_trips > 0
        || !report.undrained.is_empty()
    {
        1
    } else {
        0
    }))
}
