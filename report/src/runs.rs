//! The tables and end-of-run reports of the lab commands, as text or JSON: what
//! `flexlab compare`, `replay`, `rig`, `bridge udp` and `record` print.

use std::fmt::Write as _;
use std::net::SocketAddr;

use flexlab_nodes::bridge::udp::UdpBridgeReport;
use flexlab_nodes::record::{Ending, RecordStats};
use flexlab_nodes::{RigNodeOptions, RigNodeReport};
use flexlab_recorder::SessionSummary;
use flexlab_replay::compare::{Check, SessionControl};
use flexlab_replay::session::{ParamsSource, ReplayReport};
use serde::Serialize;

/// The rig node's report as the JSON of `flexlab rig --json`.
pub fn rig_node_json(
    rig_id: &str,
    opts: &RigNodeOptions,
    report: &RigNodeReport,
) -> serde_json::Value {
    serde_json::json!({
        "rig_id": rig_id,
        "pace": opts.pace.name(),
        "samples": report.samples,
        "first_index": report.first_index,
        "last_index": report.last_index,
        "overruns": report.overruns,
        "max_late_us": report.max_late_us,
        "lockstep_timeouts": report.lockstep_timeouts,
        "commands_received": report.commands_received,
        "commands_applied": report.commands_applied,
        "stale_commands": report.stale_commands,
        "duplicate_commands": report.duplicate_commands,
        "conflicting_commands": report.conflicting_commands,
        "saturated_commands": report.saturated_commands,
        "rejected_commands": {
            "total": report.rejected_commands.total(),
            "undecodable": report.rejected_commands.undecodable,
            "non_finite": report.rejected_commands.non_finite,
            "out_of_range": report.rejected_commands.out_of_range,
            "future": report.rejected_commands.future,
            "past": report.rejected_commands.past,
        },
        "watchdog_trips": report.watchdog_trips,
        "final_command": report.final_command,
        "drained": report.drained,
        "undrained": report.undrained.iter().map(|(n, had)| {
            serde_json::json!({"recorder": n, "had": had})
        }).collect::<Vec<_>>(),
        "departed_recorders": report.departed_recorders,
        "commands_after_stop": report.commands_after_stop,
        "drain_s": report.drain_s,
        "elapsed_s": report.elapsed_s,
        "unmatched": report.unmatched.iter().map(|(a, b)| [a, b]).collect::<Vec<_>>(),
        "aux_matched_samples": report.aux_matched_samples,
        "setup": flexlab_nodes::RigSetup::from(opts.setup),
        "command_latency": {
            "count": report.latency.count,
            "p50_us": report.latency.p50_us,
            "p99_us": report.latency.p99_us,
            "p999_us": report.latency.p999_us,
            "max_us": report.latency.max_us,
            "missed_deadlines": report.latency.missed_deadlines,
        },
    })
}

/// The node's report for a reader: the samples and their pace, the commands
/// by fate (without `--excite`), the drain, late commands and samples no subscriber saw.
pub fn rig_node_text(rig_id: &str, opts: &RigNodeOptions, report: &RigNodeReport) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "rig {}: {} samples [{}, {}] in {:.2} s ({}), {} overruns (max late {:.0} µs), \
         {} commands received, {} lockstep timeouts",
        rig_id,
        report.samples,
        report.first_index,
        last_index(report),
        report.elapsed_s,
        opts.pace.name(),
        report.overruns,
        report.max_late_us,
        report.commands_received,
        report.lockstep_timeouts,
    );
    if opts.excite.is_none() {
        let r = &report.rejected_commands;
        let _ = writeln!(
            o,
            "  commands: {} applied ({} beyond the limit, applied saturated), {} refused \
             ({} undecodable, {} non-finite, {} absurd, {} future, {} too old), {} \
             conflicting, {} duplicate, {} stale; watchdog zeroed the current {} times; \
             final current {} A",
            report.commands_applied,
            report.saturated_commands,
            r.total(),
            r.undecodable,
            r.non_finite,
            r.out_of_range,
            r.future,
            r.past,
            report.conflicting_commands,
            report.duplicate_commands,
            report.stale_commands,
            report.watchdog_trips,
            report.final_command,
        );
    }
    if !report.drained.is_empty() {
        let _ = writeln!(
            o,
            "  drained in {:.2} s: {}",
            report.drain_s,
            report.drained.join(" ")
        );
    }
    if report.commands_after_stop > 0 {
        let _ = writeln!(
            o,
            "  {} commands arrived after the stop event (not applied)",
            report.commands_after_stop
        );
    }
    if !report.unmatched.is_empty() {
        let ranges: Vec<String> = report
            .unmatched
            .iter()
            .map(|(a, b)| format!("[{a}, {b}]"))
            .collect();
        let _ = writeln!(
            o,
            "  {} samples published while no subscriber matched (zenoh's view, to a few \
             samples when one joins): {}",
            report.unmatched_samples(),
            ranges.join(" ")
        );
    }
    o
}

/// The last sample's index as printed (`-` when none was published).
pub fn last_index(report: &RigNodeReport) -> String {
    report
        .last_index
        .map_or_else(|| "-".to_string(), |l| l.to_string())
}

/// The UDP bridge's report as the JSON of `flexlab bridge udp --json`.
pub fn bridge_json(rig_id: &str, report: &UdpBridgeReport) -> serde_json::Value {
    let d = &report.datagrams;
    let c = &report.commands;
    let v = serde_json::json!({
        "rig_id": rig_id,
        "end": report.end.word(),
        "first_index": report.first_index,
        "last_index": report.last_index,
        "datagrams": {
            "received": d.received,
            "published": d.published,
            "before_start": d.before_start,
            "wrong_length": d.wrong_length,
            "non_finite": d.non_finite,
            "bad_index": d.bad_index,
            "ahead": d.ahead,
            "duplicates": d.duplicates,
            "conflicts": d.conflicts,
            "behind": d.behind,
            "late": d.late,
            "foreign": d.foreign,
            "skipped": d.skipped,
            "lost": d.lost(),
        },
        "gaps": report.gaps.iter().map(|(a, b)| [a, b]).collect::<Vec<_>>(),
        "commands": {
            "received": c.received,
            "applied": c.applied,
            "saturated": c.saturated,
            "stale": c.stale,
            "duplicate": c.duplicate,
            "conflicting": c.conflicting,
            "rejected": c.rejected.total(),
            "before_start": report.commands_before_start,
        },
        "command_datagrams": report.command_datagrams,
        "watchdog_trips": report.watchdog_trips,
        "watchdog_zero_datagrams": report.watchdog_zero_datagrams,
        "longest_command_gap_ms": report.longest_command_gap_ms,
        "unfit_commands": report.unfit_commands,
        "send_errors": report.send_errors,
        "final_command": report.final_command,
        "round_trip": {
            "count": report.round_trip.count,
            "p50_us": report.round_trip.p50_us,
            "p99_us": report.round_trip.p99_us,
            "max_us": report.round_trip.max_us,
        },
        "drained": report.drained,
        "undrained": report.undrained.iter().map(|(n, had)| {
            serde_json::json!({"recorder": n, "had": had})
        }).collect::<Vec<_>>(),
        "elapsed_s": report.elapsed_s,
    });
    v
}

/// The UDP bridge's report for a reader: `listen` the address it received on, `target`
/// the target's.
pub fn bridge_text(
    rig_id: &str,
    listen: SocketAddr,
    target: SocketAddr,
    report: &UdpBridgeReport,
) -> String {
    let mut o = String::new();
    let d = &report.datagrams;
    let idx = |i: Option<u64>| i.map_or_else(|| "-".to_string(), |i| i.to_string());
    let _ = writeln!(
        o,
        "bridge udp {}: {} ({}), {} samples [{}, {}] in {:.2} s; datagrams: {} received, \
         {} skipped ({} late, {} lost), {} refused ({} wrong length, {} non-finite, {} bad \
         index, {} ahead, {} duplicates, {} conflicts, {} behind, {} foreign), {} before \
         start",
        rig_id,
        report.end.word(),
        listen,
        d.published,
        idx(report.first_index),
        idx(report.last_index),
        report.elapsed_s,
        d.received,
        d.skipped,
        d.late,
        d.lost(),
        d.refused(),
        d.wrong_length,
        d.non_finite,
        d.bad_index,
        d.ahead,
        d.duplicates,
        d.conflicts,
        d.behind,
        d.foreign,
        d.before_start,
    );
    let _ = writeln!(
        o,
        "  commands: {} received, {} sent to {} ({} rejected), {} watchdog trips ({} zero \
         datagrams, longest {:.1} ms without a command), final {} A; round trip in the \
         bridge p50 {:.0} µs, p99 {:.0} µs",
        report.commands.received,
        report.command_datagrams,
        target,
        report.commands.rejected.total(),
        report.watchdog_trips,
        report.watchdog_zero_datagrams,
        report.longest_command_gap_ms,
        report.final_command,
        report.round_trip.p50_us,
        report.round_trip.p99_us,
    );
    o
}

/// Missing sample indices over the per-sample channels.
pub fn lost_samples(s: &SessionSummary) -> u64 {
    s.channels
        .iter()
        .filter(|c| c.topic != "events")
        .fold(0, |a, c| a.saturating_add(c.gaps.missing))
}

pub fn ending_word(e: &Ending) -> &'static str {
    match e {
        Ending::Stopped => "signal",
        Ending::Duration => "duration",
        Ending::RunStop => "stop-event",
        Ending::RigVanished { .. } => "rig-vanished",
        Ending::NoRig { .. } => "no-rig",
    }
}

/// The end-of-recording report: per-channel counts and the gap report.
pub fn record_text(out: &std::path::Path, stats: &RecordStats, s: &SessionSummary) -> String {
    let mut t = String::new();
    t += &format!(
        "{}: {} messages in {} chunks, {:.1} KiB, {:.1} s{}\n",
        out.display(),
        s.messages,
        s.chunks,
        s.bytes as f64 / 1024.0,
        stats.elapsed_s,
        if stats.configs == 0 {
            " (no rig configuration received)"
        } else {
            ""
        }
    );
    t += &format!(
        "{:<34} {:>9} {:>9} {:>8} {:>6} {:>8} {:>11}\n",
        "channel", "messages", "received", "missing", "dup", "restarts", "quarantined"
    );
    for c in &s.channels {
        let g = &c.gaps;
        t += &format!(
            "{:<34} {:>9} {:>9} {:>8} {:>6} {:>8} {:>11}\n",
            c.key, c.messages, g.received, g.missing, g.duplicates, g.restarts, g.quarantined
        );
        for (reason, n) in &c.quarantined {
            t += &format!("  quarantined {n}: {reason}\n");
        }
        if c.topic == "events" {
            continue;
        }
        for (i, seg) in g.segments.iter().enumerate() {
            if g.segments.len() > 1 || !seg.missing.is_empty() {
                let missing: Vec<String> = seg.missing.iter().map(|r| r.to_string()).collect();
                t += &format!(
                    "  segment {i}: indices [{}, {}], {} received{}\n",
                    seg.first_index,
                    seg.last_index,
                    seg.received,
                    if missing.is_empty() {
                        String::new()
                    } else {
                        format!(", missing {}", missing.join(" "))
                    }
                );
            }
        }
    }
    if stats.unknown_keys > 0 || stats.undecodable > 0 {
        t += &format!(
            "quarantined {} messages on unknown keys; {} that could not be read or decoded\n",
            stats.unknown_keys, stats.undecodable
        );
    }
    if let Some(n) = stats.rig_last_index {
        t += &format!("the rig's stop event names its last index {n}\n");
    }
    if stats.stops_ignored > 0 || stats.stops_revoked > 0 {
        t += &format!(
            "stop events ignored: {} implausible, {} contradicted by later samples\n",
            stats.stops_ignored, stats.stops_revoked
        );
    }
    if stats.joined_late {
        t += "joined after the start of the run: samples before the first one received are not counted\n";
    }
    t
}

/// One replay job: a file, optionally with a swept parameter value.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayJob {
    /// The session file.
    pub file: String,
    /// The swept parameter and its value.
    pub sweep: Option<(String, f64)>,
    /// What the replay found.
    pub report: ReplayReport,
}

/// The session column of one row: the file, with the swept value.
fn row_name(j: &ReplayJob) -> String {
    match &j.sweep {
        Some((p, v)) => format!("{} [{p}={v}]", j.file),
        None => j.file.clone(),
    }
}

/// The table of `flexlab replay`: a row per judged mass of every replay.
pub fn replay_table(jobs: &[ReplayJob]) -> String {
    // The session column as wide as its longest name (a sweep's names are long).
    let w = jobs
        .iter()
        .map(|j| row_name(j).chars().count())
        .chain([40])
        .max()
        .unwrap_or(40);
    let mut o = String::new();
    let _ = writeln!(
        o,
        "{:<w$} {:>8} {:>5} {:>5} {:>8} {:>9} {:>5} {:>10} {:>10} {:>10}",
        "session",
        "samples",
        "gaps",
        "segs",
        "restarts",
        "params",
        "mass",
        "max x %",
        "rms x %",
        "max x µm"
    );
    for j in jobs {
        let name = row_name(j);
        let src = match j.report.params_source {
            ParamsSource::Logged => "logged",
            ParamsSource::Designed => "designed",
            ParamsSource::RigConfiguration => "rig",
        };
        if j.report.summary.masses.iter().all(|m| m.samples == 0) {
            let why = if j.report.chain_detached {
                "the chain was detached in this session"
            } else {
                "no auxiliary encoders, or shorter than --convergence"
            };
            let _ = writeln!(
                o,
                "{:<w$} {:>8} {:>5} {:>5} {:>8} {:>9}   (nothing judged: {why})",
                name,
                j.report.summary.frames,
                j.report.gaps.len(),
                j.report.summary.segments,
                j.report.summary.restarts,
                src
            );
        }
        for m in j.report.summary.masses.iter().filter(|m| m.samples > 0) {
            let _ = writeln!(
                o,
                "{:<w$} {:>8} {:>5} {:>5} {:>8} {:>9} {:>5} {:>10.3} {:>10.3} {:>10.1}",
                name,
                j.report.summary.frames,
                j.report.gaps.len(),
                j.report.summary.segments,
                j.report.summary.restarts,
                src,
                m.mass,
                m.max_position_pct,
                m.rms_position_pct,
                1e6 * m.max_position
            );
        }
    }
    o
}

/// The table of `flexlab compare`: a row per session, each law named as logged; the
/// targets, each with pass or FAIL, when `checks` are given (`--check`).
pub fn compare_table(rows: &[SessionControl], checks: Option<&[Check]>) -> String {
    let mut o = String::new();
    let Some(first) = rows.first() else {
        return o;
    };
    let _ = writeln!(
        o,
        "Control, last mass to {} mm (figures from the recorded auxiliary encoders)",
        1e3 * first.metrics.target
    );
    let _ = writeln!(
        o,
        "  {:<11} {:>10} {:>11} {:>13} {:>10} {:>11} {:>13} {:>12} {:>10} {:>6}  session",
        "law",
        "settle s",
        "overshoot %",
        "resid RMS µm",
        "offset µm",
        "vib RMS µm",
        "resid p2p µm",
        "energy J",
        "peak A",
        "sat"
    );
    for r in rows {
        let m = &r.metrics;
        let settle = m
            .settling_time
            .map_or("never".to_string(), |s| format!("{s:.3}"));
        let _ = writeln!(
            o,
            "  {:<11} {:>10} {:>11.3} {:>13.3} {:>10.3} {:>11.3} {:>13.3} {:>12.3e} {:>10.3} {:>6}  {}",
            r.controller,
            settle,
            m.overshoot_pct,
            1e6 * m.residual_rms,
            1e6 * m.residual_mean,
            1e6 * m.vibration_rms,
            1e6 * m.residual_p2p,
            m.final_energy,
            m.peak_current,
            m.saturated_samples,
            r.file
        );
    }
    let _ = writeln!(
        o,
        "  (energy: measured positions, velocities differenced over 10 samples, on the \
         chain model of the {})",
        first.energy_model
    );
    let Some(checks) = checks else {
        return o;
    };
    let _ = writeln!(o, "\nTargets");
    for c in checks {
        let _ = writeln!(
            o,
            "  [{}] {:<45} {:>12} (target {})",
            if c.pass { "pass" } else { "FAIL" },
            c.name,
            crate::text::fmt(c.value),
            c.target
        );
    }
    o
}
