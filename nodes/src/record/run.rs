//! The rig's runs as its events announce them, and which `stop` events the recorder
//! believes.
//!
//! - A rig `start` event (kind `start`, detail with `start_index=<n>`) begins a run: the
//!   gap accounting starts a new segment there and every channel's sample gate starts a new
//!   stream, its first sample expected at `n`. Experiments and controllers also publish `start` events (`experiment=…`,
//!   `controller=…`, no `start_index=`): they begin no run.
//! - A rig `stop` event names the last index of the run: `last_index=<N>` (or
//!   `last_index=none`) in its detail, or, in the older form (detail `samples=<n> …`), one
//!   past the last sample in its event index. The rig publishes it after its last sample,
//!   on the same session, so a genuine one is not below the highest index written from the
//!   rig in this run (forged samples are never written: the sample gates hold them), nor
//!   more than `max_jump` above it; a later sample above it proves it
//!   was not the rig's (it is then revoked).
//! - An experiment's or a controller's `stop` event (any other `stop`) comes right after its
//!   last command (the zero command of the safe stop is numbered like the event): it is
//!   believed when the newest command received is within one index of it (or, without any
//!   command, when the rig's newest sample is within [`PARTICIPANT_STOP_SLACK`] of it); a
//!   later command above it revokes it.

use flexlab_schemas::SessionEvent;

/// How far the rig's newest sample may be past a participant's `stop` index when no
/// command was received (samples).
pub const PARTICIPANT_STOP_SLACK: u64 = 1000;

/// What an event means for the run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RunEvent {
    /// The rig began a run at `start_index`; `publishes_command`: its input is built in,
    /// so it publishes `command/current` itself.
    RigStart {
        start_index: u64,
        publishes_command: bool,
    },
    /// The rig ended its run; `last`: its last published index (`None`: it published none).
    RigStop { last: Option<u64> },
    /// The rig's `stop` in a form that cannot be read (a malformed `last_index=`).
    BadRigStop,
    /// An experiment or controller ended its run at `index`.
    ParticipantStop { index: u64 },
    /// Anything else.
    Other,
}

/// What `ev` means for the run.
pub fn classify(ev: &SessionEvent) -> RunEvent {
    match ev.kind.as_str() {
        "start" => match ev.rig_start_index() {
            Some(start_index) => RunEvent::RigStart {
                start_index,
                publishes_command: ev
                    .detail_word("input")
                    .is_some_and(|i| i != "command/current"),
            },
            _ => RunEvent::Other,
        },
        "stop" => {
            if let Some(v) = ev.detail_word("last_index") {
                return match v {
                    "none" => RunEvent::RigStop { last: None },
                    v => v
                        .parse::<u64>()
                        .map_or(RunEvent::BadRigStop, |n| RunEvent::RigStop {
                            last: Some(n),
                        }),
                };
            }
            if ev.detail.starts_with("samples=") {
                // The older rig form: the event index is one past the last sample.
                return match ev.detail_word("samples").map(str::parse::<u64>) {
                    Some(Ok(0)) => RunEvent::RigStop { last: None },
                    Some(Ok(_)) => ev.index.checked_sub(1).map_or(RunEvent::BadRigStop, |n| {
                        RunEvent::RigStop { last: Some(n) }
                    }),
                    _ => RunEvent::BadRigStop,
                };
            }
            RunEvent::ParticipantStop { index: ev.index }
        }
        _ => RunEvent::Other,
    }
}

/// Whether a rig `stop` naming `last` is plausible: `highest` is the highest index accepted
/// from the rig's own channels in this run, `start` the run's announced first index.
pub fn rig_stop_plausible(
    last: Option<u64>,
    highest: Option<u64>,
    start: Option<u64>,
    max_jump: u64,
) -> bool {
    match (last, highest) {
        (None, None) => true,
        // It says it published nothing, but its samples arrived.
        (None, Some(_)) => false,
        (Some(n), None) => start.is_none_or(|s| n >= s),
        (Some(n), Some(h)) => n >= h && n - h <= max_jump,
    }
}

/// Whether a participant's `stop` at `index` is plausible: `command` is the highest
/// `command/current` index accepted in this run, `rig` the highest index of the rig's own
/// channels.
pub fn participant_stop_plausible(index: u64, command: Option<u64>, rig: Option<u64>) -> bool {
    match (command, rig) {
        (Some(c), _) => c.saturating_add(1) >= index && c <= index.saturating_add(1),
        (None, Some(r)) => {
            r.saturating_add(2) >= index && r <= index.saturating_add(PARTICIPANT_STOP_SLACK)
        }
        (None, None) => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(index: u64, kind: &str, detail: &str) -> SessionEvent {
        SessionEvent::new(index, 0, kind, detail)
    }

    #[test]
    fn events_are_classified() {
        let start = ev(
            7,
            "start",
            "rig=lab pace=free input=multisine start_index=7 chain=attached calibration_mass=0",
        );
        assert_eq!(
            classify(&start),
            RunEvent::RigStart {
                start_index: 7,
                publishes_command: true
            }
        );
        let start = ev(0, "start", "rig=lab input=command/current start_index=0");
        assert_eq!(
            classify(&start),
            RunEvent::RigStart {
                start_index: 0,
                publishes_command: false
            }
        );
        assert_eq!(
            classify(&ev(3, "start", "experiment=excite first_sample=3")),
            RunEvent::Other
        );
        assert_eq!(
            classify(&ev(
                1500,
                "stop",
                "samples=1500 overruns=0 lockstep_timeouts=0"
            )),
            RunEvent::RigStop { last: Some(1499) }
        );
        assert_eq!(
            classify(&ev(0, "stop", "samples=0 overruns=0")),
            RunEvent::RigStop { last: None }
        );
        assert_eq!(
            classify(&ev(0, "stop", "samples=3 overruns=0")),
            RunEvent::BadRigStop
        );
        assert_eq!(
            classify(&ev(9, "stop", "samples=9 last_index=8 drained=1")),
            RunEvent::RigStop { last: Some(8) }
        );
        assert_eq!(
            classify(&ev(9, "stop", "last_index=none")),
            RunEvent::RigStop { last: None }
        );
        assert_eq!(
            classify(&ev(9, "stop", "last_index=-1")),
            RunEvent::BadRigStop
        );
        assert_eq!(
            classify(&ev(
                300,
                "stop",
                "experiment=excite completed samples=300 commanded 0 A from sample 300"
            )),
            RunEvent::ParticipantStop { index: 300 }
        );
    }

    #[test]
    fn stops_are_judged_against_what_arrived() {
        assert!(rig_stop_plausible(Some(1499), Some(1499), Some(0), 1000));
        assert!(rig_stop_plausible(Some(1999), Some(1499), Some(0), 1000));
        // A forged stop at a third of the session.
        assert!(!rig_stop_plausible(Some(500), Some(1499), Some(0), 1000));
        assert!(!rig_stop_plausible(
            Some(u64::MAX),
            Some(1499),
            Some(0),
            1000
        ));
        assert!(!rig_stop_plausible(None, Some(3), None, 1000));
        assert!(rig_stop_plausible(None, None, None, 1000));
        assert!(participant_stop_plausible(300, Some(300), Some(305)));
        assert!(participant_stop_plausible(300, Some(299), None));
        assert!(!participant_stop_plausible(100, Some(300), Some(305)));
        assert!(!participant_stop_plausible(u64::MAX, None, Some(305)));
        assert!(!participant_stop_plausible(0, None, None));
    }
}
