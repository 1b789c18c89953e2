//! `flexlab record`: a rig's zenoh messages into an MCAP session file.

use std::collections::BTreeMap;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use flexlab_nodes::record::{record, unix_time_ns, Ending, RecordOptions};
use flexlab_nodes::view::ViewTee;
use flexlab_nodes::{NodeError, Role};
use flexlab_recorder::{SessionInfo, SessionWriter};

use crate::args::{OutFile, Report, RigId, WaitRig};
use crate::exit::Status;
use crate::netargs::{parse_duration, stop_flag, ZenohArgs};

/// Record a rig's messages (every flexlab/<rig-id>/** key) into an MCAP file.
///
/// One channel per key, protobuf with the schema embedded, zstd chunks of ≤ 1 MiB and
/// ≤ 100 ms (--chunk-span; a killed recorder loses at most the open chunk), summary and
/// indexes at close, log time = receive time, publish time = sample
/// time; the rig configuration, recorder version, host and start time as metadata; at close
/// the per-channel counts and the gap report (missing / duplicated sample indices, rig
/// restarts), also printed. Connects to tcp/127.0.0.1:7447 unless --connect/--zenoh-config
/// say otherwise; may start before the rig. Stops after --duration, at the rig's `stop` event
/// (--until-stop), or on SIGINT/SIGTERM, and
/// closes the file properly.
///
/// Exit status: 0 nothing lost; 1 samples missing or quarantined (each counted), or the
/// file could not be written; 2 bad input (no rig within --wait-rig, an output that exists
/// without --force, a missing folder; `--wait-rig 0` waits for ever); 3 the rig vanished before its stop event; 130
/// stopped by SIGINT/SIGTERM (the file is closed and complete; use --duration or
/// --until-stop for an end with status 0).
///
/// With --view (or --view-url, --view-rrd) the signals are shown live in a Rerun viewer
/// as they are written, decimated to --view-rate, from a queue of their own: the recording
/// never waits for the viewer, and what the viewer could not take is counted in the report.
#[derive(Debug, Args)]
pub struct RecordCmd {
    #[command(flatten)]
    id: RigId,
    #[command(flatten)]
    out: OutFile,
    /// Stop after this long (e.g. 30s, 5m); default: until SIGINT/SIGTERM.
    #[arg(long, value_parser = parse_duration, value_name = "DURATION")]
    duration: Option<Duration>,
    /// Stop when the rig (or an experiment) announces the end of its run (a `stop` event
    /// that fits the samples received), after 0.5 s for the messages still in flight; or
    /// when the rig vanishes without one (exit status 3).
    #[arg(long)]
    until_stop: bool,
    #[command(flatten)]
    wait: WaitRig,
    /// Where a channel's first sample of a run may be: within this many indices of the
    /// run's announced start (or of the rig's other channels). After it, a sample that does
    /// not continue its channel's stream is held and decided as a unit: quarantined when the
    /// stream goes on without it, written when it outlives the stream's silence (docs/reliability.md).
    #[arg(long, value_name = "SAMPLES", default_value_t = flexlab_nodes::record::DEFAULT_MAX_JUMP,
          value_parser = clap::value_parser!(u64).range(1..))]
    max_jump: u64,
    #[command(flatten)]
    report: Report,
    /// zstd level of the chunks: negative = zstd's fast levels, up to 22. The default, the
    /// fast level 1, writes ≈ 3 % more than level 3 and decompresses about twice as fast.
    #[arg(long, default_value_t = flexlab_recorder::DEFAULT_ZSTD_LEVEL, value_name = "LEVEL",
          allow_negative_numbers = true,
          value_parser = clap::value_parser!(i32).range(-7..=22))]
    zstd_level: i32,
    /// Longest span of receive time in one chunk (e.g. 100ms, 1s): what a killed recorder
    /// can lose at most. Longer chunks compress and replay a little better.
    #[arg(long, value_parser = parse_duration, value_name = "DURATION", default_value = "100ms")]
    chunk_span: Duration,
    #[command(flatten)]
    view: crate::view::ViewArgs,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

pub fn run(args: RecordCmd) -> anyhow::Result<ExitCode> {
    flexlab_schemas::validate_rig_id(&args.id.rig_id)?;
    args.out.check()?;
    args.view.check(args.out.force.force)?;
    let stop = stop_flag()?;
    let zopts = args.zenoh.options();
    let session = args.zenoh.open(Role::Connect, "starting the recorder")?;
    let view = args.view.start(std::slice::from_ref(&args.id.rig_id))?;

    let mut info = SessionInfo::new(crate::control::host_name(), unix_time_ns());
    info.rig_id = Some(args.id.rig_id.clone());
    let mut extra = BTreeMap::new();
    extra.insert(
        "command".to_string(),
        std::env::args().collect::<Vec<_>>().join(" "),
    );
    let (listen, connect) = zopts.endpoints(Role::Connect);
    if let Some(f) = &zopts.config_file {
        extra.insert("zenoh_config".to_string(), f.display().to_string());
    } else {
        extra.insert("zenoh_listen".to_string(), listen.join(","));
        extra.insert("zenoh_connect".to_string(), connect.join(","));
    }
    info.extra = extra;
    info.options.compression_level = args.zstd_level;
    info.options.chunk_max_span_ns = u64::try_from(args.chunk_span.as_nanos())
        .unwrap_or(u64::MAX)
        .max(1);
    let mut writer = match SessionWriter::create(&args.out.out, info) {
        Ok(w) => w,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(1));
        }
    };

    let mut opts = RecordOptions::new(args.id.rig_id.clone());
    opts.duration = args.duration;
    opts.until_stop = args.until_stop;
    opts.max_jump = args.max_jump;
    opts.wait_rig = (!args.wait.wait_rig.is_zero()).then_some(args.wait.wait_rig);
    let where_ = if let Some(f) = &zopts.config_file {
        format!("the endpoints of {}", f.display())
    } else {
        listen
            .iter()
            .map(|l| format!("listen {l}"))
            .chain(connect.iter().cloned())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut status = flexlab_report::runs::RecordStatus::new(
        &args.out.out,
        &args.id.rig_id,
        !args.report.quiet,
        format!("waiting for rig {} on {where_}", args.id.rig_id),
    );
    let result = match view.as_ref().and_then(|v| v.feed(0)) {
        Some(feed) => {
            let mut tee = ViewTee::new(&mut writer, feed);
            record(&session, &opts, &mut tee, &stop, unix_time_ns, |s| {
                status.show(s)
            })
        }
        None => record(&session, &opts, &mut writer, &stop, unix_time_ns, |s| {
            status.show(s)
        }),
    };
    status.clear();
    let view = view.map(|v| v.finish(crate::view::VIEW_FINISH_TIMEOUT));
    if let Err(e) = zenoh::Wait::wait(session.close()) {
        tracing::warn!("closing the zenoh session: {e}");
    }
    let stats = match result {
        Ok(s) => s,
        Err(NodeError::Log(e)) => {
            eprintln!("error: writing {}: {e}", args.out.out.display());
            return Ok(ExitCode::from(1));
        }
        Err(e) => {
            // Close what was recorded, then report the transport error.
            let _ = writer.finish();
            return Err(e).context("recording");
        }
    };
    let summary = match writer.finish() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: closing {}: {e}", args.out.out.display());
            return Ok(ExitCode::from(1));
        }
    };
    if let Ending::NoRig { waited_s } = stats.ending {
        // Nothing was recorded: leave no file behind, as for any other bad input.
        let _ = std::fs::remove_file(&args.out.out);
        eprintln!(
            "error: no rig `{}` within {waited_s:.1} s on {where_}: no liveliness token {} and no message on flexlab/{}/** (is the rig running, on this endpoint, with this rig id?)",
            args.id.rig_id,
            flexlab_schemas::presence::rig_token(&args.id.rig_id),
            args.id.rig_id
        );
        return Ok(ExitCode::from(2));
    }
    let lost = flexlab_report::runs::lost_samples(&summary);
    let quarantined = stats.quarantined_total();
    if args.report.json {
        let mut v = flexlab_report::runs::record_json(&args.out.out, &stats, &summary, lost);
        if let Some(r) = &view {
            v["view"] = serde_json::to_value(r)?;
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else if !args.report.quiet {
        print!(
            "{}",
            flexlab_report::runs::record_text(&args.out.out, &stats, &summary)
        );
        if let Some(r) = &view {
            print!("{}", crate::view::view_text(r));
        }
    }
    if let Some(r) = &view {
        crate::view::warn_view(r);
    }
    let vanished =
        matches!(stats.ending, Ending::RigVanished { .. }) || stats.rig_gone_without_stop;
    if vanished {
        let after = stats
            .rig_highest
            .map_or("before any sample".to_string(), |k| {
                format!("after sample {k}")
            });
        // The run's planned end, where its `start` announced one: how many never came.
        let planned = match (stats.run_last_index(), stats.rig_highest) {
            (Some((end, true)), Some(k)) if end > k => {
                format!(
                    " (its start planned samples to {end}: up to {} more)",
                    end - k
                )
            }
            _ => String::new(),
        };
        eprintln!(
            "error: rig {} vanished {after} without a stop event; samples after it were not received{planned}",
            args.id.rig_id
        );
        return Ok(ExitCode::from(3));
    }
    if lost > 0 || quarantined > 0 {
        eprintln!(
            "warning: {lost} samples missing, {quarantined} messages quarantined (see the report)"
        );
    }
    if matches!(stats.ending, Ending::Stopped) {
        eprintln!(
            "record: interrupted after {:.1} s; {} closed and complete",
            stats.elapsed_s,
            args.out.out.display()
        );
        return Ok(Status::Interrupted.into());
    }
    if lost > 0 || quarantined > 0 {
        return Ok(Status::CheckFailed.into());
    }
    Ok(ExitCode::SUCCESS)
}
