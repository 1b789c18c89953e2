//! The recorder's presence on the rig's key space (`flexlab_schemas::presence`): its
//! liveliness token, and the drain queryable that tells the rig, at the end of a run, the
//! highest index this recorder holds on every per-sample channel.
//!
//! The figures come from the recorder loop, set after a message was handed to the session
//! writer, never from the zenoh callback: a sample still in the receive queue could yet be
//! lost (a recorder killed now), and the reply must not claim it.

use std::sync::atomic::{AtomicU64, Ordering};

use flexlab_schemas::presence::DrainReply;
use flexlab_schemas::Topic;

/// The per-sample channels a drain reply covers.
pub const DRAIN_TOPICS: [Topic; 5] = [
    Topic::ActuatorCurrent,
    Topic::ActuatorEncoder,
    Topic::AuxEncoders,
    Topic::CommandCurrent,
    Topic::ControllerEstimate,
];

fn slot(topic: Topic) -> Option<usize> {
    DRAIN_TOPICS.iter().position(|t| *t == topic)
}

/// Highest index written per channel since the rig's last `start` event, shared between
/// the loop (writer) and the queryable (reader). Stored as `index + 1` (0: none); an index
/// of `u64::MAX` is reported as `u64::MAX − 1`.
#[derive(Debug, Default)]
pub struct DrainState {
    next: [AtomicU64; 5],
}

impl DrainState {
    /// A new run: nothing received yet.
    pub fn reset(&self) {
        for n in &self.next {
            n.store(0, Ordering::Release);
        }
    }

    /// `index` was written on `topic`.
    #[inline]
    pub fn written(&self, topic: Topic, index: u64) {
        if let Some(i) = slot(topic) {
            let v = index.saturating_add(1);
            if self.next[i].load(Ordering::Relaxed) < v {
                self.next[i].store(v, Ordering::Release);
            }
        }
    }

    /// The highest index written on `topic` in this run.
    pub fn highest(&self, topic: Topic) -> Option<u64> {
        let i = slot(topic)?;
        self.next[i].load(Ordering::Acquire).checked_sub(1)
    }

    /// The reply to a drain query.
    pub fn reply(&self, name: &str) -> DrainReply {
        DrainReply {
            name: name.to_string(),
            received: DRAIN_TOPICS
                .iter()
                .map(|t| (t.suffix().to_string(), self.highest(*t)))
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reply_names_the_highest_written_index() {
        let d = DrainState::default();
        d.written(Topic::ActuatorCurrent, 5);
        d.written(Topic::ActuatorCurrent, 3);
        d.written(Topic::Events, 9);
        d.written(Topic::AuxEncoders, u64::MAX);
        let r = d.reply("rec");
        assert!(r.has_reached(&["actuator/current"], 5));
        assert!(!r.has_reached(&["actuator/current"], 6));
        assert!(!r.has_reached(&["actuator/encoder"], 0));
        assert_eq!(d.highest(Topic::AuxEncoders), Some(u64::MAX - 1));
        d.reset();
        assert_eq!(d.highest(Topic::ActuatorCurrent), None);
    }
}
