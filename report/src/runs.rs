//! The tables and end-of-run reports of the lab commands, as text or JSON: what
//! `flexlab compare`, `replay`, `rig`, `bridge udp` and `record` print.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::{IsTerminal, Write as _};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use flexlab_nodes::bridge::udp::UdpBridgeReport;
use flexlab_nodes::record::{Ending, RecordStats};
use flexlab_nodes::{LabReport, RigNodeOptions, RigNodeReport};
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
    /// What its live view showed (`--view`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub view: Option<flexlab_replay::outputs::ViewSummary>,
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
        if j.report.summary.rigid_axis.is_some() {
            let _ = writeln!(
                o,
                "{:<w$} {:>8} {:>5} {:>5} {:>8} {:>9}   (a rigid axis: no chain; the actuator's \
                 figures below)",
                name,
                j.report.summary.frames,
                j.report.gaps.len(),
                j.report.summary.segments,
                j.report.summary.restarts,
                src
            );
        } else if j.report.summary.masses.iter().all(|m| m.samples == 0) {
            let excluded = j.report.summary.excluded_samples;
            let why = if j.report.chain_detached {
                "the chain was detached in this session".to_string()
            } else if excluded > 0 && j.report.summary.gap_restarts > 0 {
                format!("all {excluded} samples with ground truth in convergence windows")
            } else {
                "no auxiliary encoders, or shorter than --convergence".to_string()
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
        segment_rows(&mut o, &j.report.summary);
    }
    o
}

/// The gap accounting and the figures per segment of one replay, below its rows, when it
/// had a gap or a restart (docs/method.md §7.2, docs/replay.md).
fn segment_rows(o: &mut String, s: &flexlab_replay::engine::ReplaySummary) {
    use flexlab_replay::gaps::SegmentStart;
    if s.segment_figures.len() <= 1 && s.bridged_gaps == 0 {
        return;
    }
    let _ = writeln!(
        o,
        "  short gaps predicted through: {} ({} samples); long gaps restarted: {}; \
         samples excluded in convergence windows: {}",
        s.bridged_gaps, s.predicted_samples, s.gap_restarts, s.excluded_samples
    );
    if let Some(r) = &s.gap_rule {
        let _ = writeln!(
            o,
            "  (short: ≤ {} samples, a radian of the lowest mode {:.1} rad/s; after a long \
             one {} samples excluded, 3 τ of the observer, τ = {:.2} s)",
            r.short_max, r.lowest_mode, r.restart_window, r.observer_time_constant
        );
    }
    for g in &s.segment_figures {
        let start = match g.start {
            SegmentStart::Start => "start".to_string(),
            SegmentStart::Gap { missing } => format!("after a {missing}-sample gap, restarted"),
            SegmentStart::RigRestart => "rig restart".to_string(),
        };
        let _ = write!(
            o,
            "  segment {} ({start}; samples {}..={}, {} frames, {} predicted, {} excluded): ",
            g.segment,
            g.first_index,
            g.last_index,
            g.frames,
            g.predicted_samples,
            g.excluded_samples
        );
        let judged: Vec<String> = g
            .masses
            .iter()
            .filter(|m| m.samples > 0)
            .map(|m| {
                format!(
                    "mass {} max {:.3} % rms {:.3} % max {:.1} µm",
                    m.mass,
                    m.max_position_pct,
                    m.rms_position_pct,
                    1e6 * m.max_position
                )
            })
            .collect();
        if judged.is_empty() {
            let _ = writeln!(o, "nothing judged");
        } else {
            let _ = writeln!(o, "{}", judged.join("; "));
        }
    }
}

/// The figures of every rigid axis among `jobs` (docs/method.md §10): the state observer's
/// position and velocity against the actuator encoder, the disturbance estimate, and what
/// does not apply. Empty when no job is a rigid axis.
pub fn rigid_axis_table(jobs: &[ReplayJob]) -> String {
    let mut o = String::new();
    for j in jobs {
        let Some(r) = &j.report.summary.rigid_axis else {
            continue;
        };
        let _ = writeln!(
            o,
            "rigid axis {}: {} samples judged after the convergence time",
            row_name(j),
            r.samples
        );
        let _ = writeln!(
            o,
            "  state observer x̂0 − x0: max {:.4} µm, RMS {:.4} µm; one-step prediction of the \
             encoder (innovation, L0 = {:.4}): max {:.3} µm, RMS {:.3} µm",
            1e6 * r.max_position,
            1e6 * r.rms_position,
            r.observer_gain,
            1e6 * r.max_innovation,
            1e6 * r.rms_innovation
        );
        let _ = writeln!(
            o,
            "  state observer v̂0 − v (central difference ±2 samples): max {:.3} mm/s, RMS {:.3} \
             mm/s ({:.3} % / {:.3} % of the peak {:.4} m/s, {} samples)",
            1e3 * r.max_velocity,
            1e3 * r.rms_velocity,
            r.max_velocity_pct,
            r.rms_velocity_pct,
            r.peak_velocity,
            r.velocity_samples
        );
        let _ = writeln!(
            o,
            "  disturbance observer d̂ (nominal actuator): mean {:.3} N, RMS {:.3} N, max |d̂| {:.3} N",
            r.disturbance_mean, r.disturbance_rms, r.disturbance_max
        );
        let _ = writeln!(
            o,
            "  unexplained force (RFOB f̂ on the identified actuator, friction and offset \
             compensated): mean {:.3} N, RMS {:.3} N, max |f̂| {:.3} N",
            r.unexplained_mean, r.unexplained_rms, r.unexplained_max
        );
        for what in &r.not_applicable {
            let _ = writeln!(o, "  does not apply: {what}");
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
    let (who, from) = match (
        rows.iter().all(|r| r.rigid_axis),
        rows.iter().any(|r| r.rigid_axis),
    ) {
        (true, _) => ("the mover (a rigid axis)", "figures from its own encoder"),
        (false, true) => (
            "last mass",
            "figures from the recorded auxiliary encoders; a rigid axis's from its own encoder",
        ),
        _ => ("last mass", "figures from the recorded auxiliary encoders"),
    };
    let _ = writeln!(
        o,
        "Control, {who} to {} mm ({from})",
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
            r.law(),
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
    if let Some(a) = flexlab_replay::compare::lqr_advantage(rows) {
        let _ = writeln!(
            o,
            "  LQR against the best baseline ({}): {} = {:.2} (context, no target)",
            a.best, a.name, a.ratio
        );
    }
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

/// What `flexlab control` ran: the rig, the law and the session it recorded.
pub struct ControlRun<'a> {
    /// The rig id.
    pub rig_id: &'a str,
    /// The control law (`lqr`, `lqr-finite`, `pid`).
    pub controller: &'a str,
    /// The session written (`--record`), if any.
    pub record: Option<&'a Path>,
}

/// The controller's report for `flexlab control`: the JSON of `--json` (`json`), else the
/// line (unless `quiet`: then nothing); then, always, the warnings and the stop.
pub fn control_report(
    run: &ControlRun<'_>,
    report: &LabReport,
    json: bool,
    quiet: bool,
) -> (Option<serde_json::Value>, String) {
    let code = report.stop.exit_code();
    let mut o = String::new();
    let mut v = None;
    if json {
        v = Some(serde_json::json!({
            "rig_id": run.rig_id,
            "controller": run.controller,
            "stop": report.stop.to_string(),
            "exit_code": code,
            "steps": report.samples,
            "first_index": report.first_index,
            "last_index": report.last_index,
            "received": report.received,
            "dropped": report.dropped,
            "undecodable": report.undecodable,
            "rejected": report.rejected,
            "peak_command": report.peak_command,
            "saturated": report.saturated,
            "target_changes": report.target_changes,
            "input_fallbacks": report.input_fallbacks,
            "safe_command": report.safe_command.map(|(k, c)| serde_json::json!({"index": k, "current": c})),
            "record": run.record.map(|p| p.display().to_string()),
        }));
    } else if !quiet {
        let _ = writeln!(
            o,
            "control {} ({}): {}; {} samples stepped [{}, {}], peak {:.3} A, {} saturated, \
             exit {code}",
            run.rig_id,
            run.controller,
            report.stop,
            report.samples,
            report.first_index.map_or("-".into(), |k| k.to_string()),
            report.last_index.map_or("-".into(), |k| k.to_string()),
            report.peak_command,
            report.saturated,
        );
    }
    let refused = report.rejected.total() + report.undecodable;
    if refused > 0 {
        let r = report.rejected;
        let _ = writeln!(
            o,
            "warning: {refused} actuator records refused (none reached the pipeline): {} \
             undecodable, {} stale, {} with an implausible index, {} non-finite, {} \
             conflicting (a second publisher on the key?), {} duplicated",
            report.undecodable,
            r.stale,
            r.implausible_index,
            r.non_finite,
            r.conflicting,
            r.duplicate
        );
    }
    if report.input_fallbacks > 0 {
        let _ = writeln!(
            o,
            "warning: on {} of {} samples the measured current differed from the command by \
             more than the tolerance: the observer took the measurement there (a drive limiting \
             below the law, or a lost command; docs/method.md §7)",
            report.input_fallbacks, report.samples
        );
    }
    if code != 0 {
        let _ = writeln!(o, "stopped: {}", report.stop);
    }
    (v, o)
}

/// The experiment's report for `flexlab experiment`: experiment `name` written to `out`,
/// the JSON of `--json` (`json`), else the line (unless `quiet`: then nothing); then,
/// always, the warnings and the stop.
pub fn experiment_report(
    name: &str,
    out: &Path,
    report: &LabReport,
    json: bool,
    quiet: bool,
) -> (Option<serde_json::Value>, String) {
    let code = report.stop.exit_code();
    let mut o = String::new();
    let mut v = None;
    if json {
        v = Some(serde_json::json!({
            "experiment": name,
            "out": out.display().to_string(),
            "samples": report.samples,
            "first_index": report.first_index,
            "last_index": report.last_index,
            "frames_logged": report.frames_logged,
            "frames_with_aux": report.frames_with_aux,
            "received": report.received,
            "peak_command": report.peak_command,
            "saturated": report.saturated,
            "undecodable": report.undecodable,
            "rejected": report.rejected,
            "aux_rejected": report.aux_rejected,
            "stop": report.stop.to_string(),
            "exit_code": code,
            "elapsed_s": report.elapsed_s,
        }));
    } else if !quiet {
        let _ = writeln!(
            o,
            "experiment {name}: {} samples in {:.2} s, {} frames logged ({} with aux encoders), \
             peak {:.3} A, {} saturated → {}",
            report.samples,
            report.elapsed_s,
            report.frames_logged,
            report.frames_with_aux,
            report.peak_command,
            report.saturated,
            out.display()
        );
    }
    if report.refused() > 0 {
        let r = report.rejected;
        let _ = writeln!(
            o,
            "warning: {} records refused and not driven: {} undecodable, {} stale, {} with an \
             implausible index, {} non-finite, {} conflicting (a second publisher on the \
             key?), {} duplicated, {} auxiliary-encoder records not of a sample still to log",
            report.refused(),
            report.undecodable,
            r.stale,
            r.implausible_index,
            r.non_finite,
            r.conflicting,
            r.duplicate,
            report.aux_rejected
        );
    }
    if report.frames_logged < report.samples {
        let _ = writeln!(
            o,
            "warning: {} driven samples were not logged",
            report.samples - report.frames_logged
        );
    }
    if code != 0 {
        let _ = writeln!(
            o,
            "experiment {name}: stopped after {} samples: {} (0 A commanded, stop announced); \
             {} is closed and holds the run up to the stop",
            report.samples,
            report.stop,
            out.display()
        );
    }
    (v, o)
}

/// The recording's report as the JSON of `flexlab record --json`: `lost` samples missing.
pub fn record_json(
    out: &Path,
    stats: &RecordStats,
    summary: &SessionSummary,
    lost: u64,
) -> serde_json::Value {
    serde_json::json!({
        "file": out.display().to_string(),
        "elapsed_s": stats.elapsed_s,
        "configs": stats.configs,
        "unknown_keys": stats.unknown_keys,
        "undecodable": stats.undecodable,
        "quarantined": stats.quarantined,
        "stops_ignored": stats.stops_ignored,
        "stops_revoked": stats.stops_revoked,
        "rig_vanished": stats.rig_vanished,
        "rig_gone_without_stop": stats.rig_gone_without_stop,
        "rig_last_index": stats.rig_last_index,
        "joined_late": stats.joined_late,
        "recorder_name": stats.recorder_name,
        "ending": ending_word(&stats.ending),
        "lost": lost,
        "summary": summary,
    })
}

/// The live status line of `flexlab record` on stderr: rate per channel, missing / repeated indices, file size.
pub struct RecordStatus {
    path: PathBuf,
    rig_id: String,
    enabled: bool,
    waiting: String,
    tty: bool,
    last: Option<(Instant, BTreeMap<flexlab_schemas::Topic, u64>)>,
    last_print: Option<Instant>,
    shown: bool,
}

impl RecordStatus {
    /// The line of recording into `path` from `rig_id` (none unless `enabled`), saying
    /// `waiting` until anything arrives.
    pub fn new(path: &Path, rig_id: &str, enabled: bool, waiting: String) -> Self {
        Self {
            path: path.to_path_buf(),
            rig_id: rig_id.to_string(),
            enabled,
            waiting,
            tty: std::io::stderr().is_terminal(),
            last: None,
            last_print: None,
            shown: false,
        }
    }

    /// Show the line for the counts `s` (at most twice a second on a terminal, every 5 s
    /// elsewhere).
    pub fn show(&mut self, s: &RecordStats) {
        if !self.enabled {
            return;
        }
        let now = Instant::now();
        // Not a terminal: one line every 5 s instead of a line redrawn twice a second.
        if !self.tty
            && self
                .last_print
                .is_some_and(|t| now.duration_since(t).as_secs() < 5)
        {
            return;
        }
        self.last_print = Some(now);
        let counts: BTreeMap<_, _> = s.channels.iter().map(|(t, c)| (*t, c.messages)).collect();
        // Rates over the time since the last line shown (the first line: since the start).
        let (t0, prev) = match &self.last {
            Some((t0, prev)) => (now.duration_since(*t0).as_secs_f64(), Some(prev)),
            None => (s.elapsed_s, None),
        };
        let dt = t0.max(1e-3);
        let parts: Vec<String> = counts
            .iter()
            .map(|(topic, n)| {
                let before = prev.and_then(|p| p.get(topic).copied()).unwrap_or(0);
                format!("{topic} {:.0}/s", n.saturating_sub(before) as f64 / dt)
            })
            .collect();
        self.last = Some((now, counts));
        let size = std::fs::metadata(&self.path).map(|m| m.len()).unwrap_or(0);
        let repeated = s
            .channels
            .values()
            .fold(0u64, |a, c| a.saturating_add(c.repeated));
        let line = format!(
            "rec {:.1}s | {} | {} msgs, missing {}, repeated {}, quarantined {} | {:.1} MiB",
            s.elapsed_s,
            // Waiting only while nothing has come: the rates as soon as data arrives.
            if s.messages() == 0 && !s.rig_seen {
                self.waiting.clone()
            } else if parts.is_empty() {
                format!("rig {} present, no sample yet", self.rig_id)
            } else {
                parts.join("  ")
            },
            s.messages(),
            s.missing(),
            repeated,
            s.quarantined_total(),
            size as f64 / (1024.0 * 1024.0)
        );
        let mut err = std::io::stderr().lock();
        if self.tty {
            let _ = write!(err, "\r\x1b[2K{line}");
        } else {
            let _ = writeln!(err, "{line}");
        }
        let _ = err.flush();
        self.shown = true;
    }

    /// Clear the line (on a terminal).
    pub fn clear(&mut self) {
        if self.enabled && self.tty && self.shown {
            let _ = write!(std::io::stderr(), "\r\x1b[2K");
        }
    }
}

/// What fails a rig node's run (exit status 1), printed even with `--quiet` or `--json`: a
/// recorder missing the tail, lockstep timeouts, a recorder that left during the run.
pub fn rig_node_failures(
    rig_id: &str,
    drain_timeout: Duration,
    lockstep_timeout: Duration,
    report: &RigNodeReport,
) -> String {
    let mut o = String::new();
    for (name, had) in &report.undrained {
        let _ = writeln!(
            o,
            "rig {}: recorder {name} did not confirm sample {} on every channel within {:.1} \
             s (it had: {had})",
            rig_id,
            last_index(report),
            drain_timeout.as_secs_f64()
        );
    }
    if report.lockstep_timeouts > 0 {
        let _ = writeln!(
            o,
            "rig {}: {} lockstep timeouts: no command within {:.3} s for those samples (the \
             last command was held); exit status 1",
            rig_id,
            report.lockstep_timeouts,
            lockstep_timeout.as_secs_f64()
        );
    }
    for name in &report.departed_recorders {
        let _ = writeln!(
            o,
            "rig {}: recorder {name} left during the run before confirming its end (killed, \
             or its disk full?): its file may lack the tail; exit status 1",
            rig_id
        );
    }
    o
}
