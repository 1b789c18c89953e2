//! The texts of the session events a run logs: the rig's `start` (how the rig node and the
//! in-process loop announce a run of the rig, docs/method.md §1), and an experiment's own
//! `start`, `target` and `stop`. Replay and the session log parse them back
//! (`start_index=`, `chain=`, `target=`).

use flexlab_rig::RigOptions;
use flexlab_schemas::SessionEvent;

use crate::control::StopReason;

/// The rig's `start` event detail: rig `rig` (its preset name) paced by `pace`, driven by
/// `input` (`command/current`, or a built-in excitation), numbering its samples from
/// `start_index`, set up as `setup`, and — where the run has a length — the `samples` it
/// plans to publish (`samples=<n>`), so that a subscriber that loses the rig before its
/// `stop` can still count what never reached it.
pub fn rig_start_detail(
    rig: &str,
    pace: &str,
    input: &str,
    start_index: u64,
    setup: &RigOptions,
    samples: Option<u64>,
) -> String {
    let planned = samples.map_or(String::new(), |n| format!(" samples={n}"));
    format!(
        "rig={rig} pace={pace} input={input} start_index={start_index} {} calibration_mass={}{planned}",
        SessionEvent::chain_word(setup.chain_attached),
        setup.calibration_mass
    )
}

/// An experiment's `start` event detail.
pub fn start_detail(name: &str, index: u64) -> String {
    format!("experiment={name} first_sample={index}")
}

/// A `target` event's detail (parsed back by the session log and replay).
pub fn target_detail(r: f64) -> String {
    format!("target={r:e}")
}

/// An experiment's `stop` event detail: `samples` driven, 0 A from sample `end` on.
pub fn stop_detail(name: &str, samples: u64, end: u64) -> String {
    format!("experiment={name} completed samples={samples} commanded 0 A from sample {end}")
}

/// A controller's `start` event detail: law `mode` from sample `index` on, set-point
/// `target`, watchdog `watchdog_ms`.
pub fn control_start_detail(mode: &str, index: u64, target: f64, watchdog_ms: f64) -> String {
    format!("controller={mode} first_sample={index} target={target:e} watchdog_ms={watchdog_ms}")
}

/// The `stop` event detail of a closed loop stopped for `reason`, 0 A from sample `next` on
/// (its `reason=` and `exit=` are the stop's kind and exit status).
pub fn safety_stop_detail(reason: &StopReason, next: u64) -> String {
    format!(
        "reason={} exit={} commanded 0 A from sample {next}: {reason}",
        reason.kind(),
        reason.exit_code()
    )
}
