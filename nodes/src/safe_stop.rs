//! The safe stop as a guard: whatever way the lab node's loop is left without its own stop
//! — a panic unwinding through it — the guard's `Drop` commands 0 A for the sample after
//! the last one answered and announces the `stop` (`reason=panic`) on `…/events`, unless
//! the loop disarmed it after stopping properly itself.
//!
//! It only publishes over zenoh (a sink or log may be what failed). A process killed
//! outright runs no destructor: the drive's own command watchdog covers that
//! (`docs/bridge.md`).

use flexlab_schemas::{CurrentCommand, SessionEvent};
use prost::Message;
use zenoh::pubsub::Publisher;

use crate::net::put;

/// Commands zero and announces the stop when dropped while armed.
pub(crate) struct SafeStop<'p, 's> {
    command: &'p Publisher<'s>,
    events: &'p Publisher<'s>,
    ts_ns: u64,
    /// The sample the zero is for (after the last answered one).
    next: u64,
    armed: bool,
}

impl<'p, 's> SafeStop<'p, 's> {
    /// An armed guard publishing on `command` and `events`; `ts_ns` turns indexes into
    /// sample times.
    pub(crate) fn new(command: &'p Publisher<'s>, events: &'p Publisher<'s>, ts_ns: u64) -> Self {
        Self {
            command,
            events,
            ts_ns,
            next: 0,
            armed: true,
        }
    }

    /// A command for sample `index` went out: the zero is for the one after it.
    pub(crate) fn answered(&mut self, index: u64) {
        self.next = index.saturating_add(1);
    }

    /// The loop stopped properly (zero commanded, stop announced): nothing left to do.
    pub(crate) fn disarm(&mut self) {
        self.armed = false;
    }
}

impl Drop for SafeStop<'_, '_> {
    fn drop(&mut self) {
        if !self.armed {
            return;
        }
        let next = self.next;
        let time_ns = next.saturating_mul(self.ts_ns);
        let zero = put(
            self.command,
            CurrentCommand::new(next, time_ns, 0.0, false).encode_to_vec(),
        );
        let detail = format!("reason=panic commanded 0 A from sample {next}: the loop ended early");
        let event = put(
            self.events,
            SessionEvent::new(next, time_ns, "stop", &detail).encode_to_vec(),
        );
        match zero.and(event) {
            Ok(()) => {
                tracing::warn!("safe stop: commanded 0 A from sample {next} (the loop panicked)")
            }
            Err(e) => tracing::error!("the safe stop could not be published: {e}"),
        }
    }
}
