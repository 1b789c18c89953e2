//! What the lab node receives: its subscriptions (the actuator keys, and for an experiment
//! the auxiliary encoders), the queue between zenoh's callbacks and the loop, and the
//! decoding of each record.

use std::collections::BTreeMap;
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, TryRecvError};
use std::sync::Arc;
use std::time::Duration;

use flexlab_schemas::{actuator_wildcard, ActuatorEncoder, AuxEncoders, MotorCurrent, Topic};
use prost::Message;
use zenoh::pubsub::Subscriber;
use zenoh::{Session, Wait};

use crate::error::NodeError;

/// One received message, stamped with the loop's monotonic clock (ns) on arrival.
pub(super) struct Received {
    pub(super) at_ns: u64,
    pub(super) sample: zenoh::sample::Sample,
}

/// One decoded record.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Record {
    Current {
        index: u64,
        time_ns: u64,
        current: f64,
    },
    Encoder {
        index: u64,
        time_ns: u64,
        position: f64,
        velocity: f64,
    },
    Aux {
        index: u64,
        positions: Vec<f64>,
    },
}

/// What a message on `topic` carried: `Ok(None)` for a topic the loop does not take,
/// `Err(())` for a payload that does not decode or lacks a value.
pub(super) fn decode(topic: Topic, payload: &[u8]) -> Result<Option<Record>, ()> {
    Ok(Some(match topic {
        Topic::ActuatorCurrent => {
            let m = MotorCurrent::decode(payload).map_err(|_| ())?;
            Record::Current {
                index: m.index,
                time_ns: m.time_ns,
                current: m.current.ok_or(())?,
            }
        }
        Topic::ActuatorEncoder => {
            let m = ActuatorEncoder::decode(payload).map_err(|_| ())?;
            Record::Encoder {
                index: m.index,
                time_ns: m.time_ns,
                position: m.position.ok_or(())?,
                velocity: m.velocity.ok_or(())?,
            }
        }
        Topic::AuxEncoders => {
            let m = AuxEncoders::decode(payload).map_err(|_| ())?;
            Record::Aux {
                index: m.index,
                positions: m.positions,
            }
        }
        _ => return Ok(None),
    }))
}

/// The subscriptions and their queue.
pub(super) struct Inbox {
    rx: Receiver<Received>,
    subscribers: Vec<Subscriber<()>>,
}

impl Inbox {
    /// Subscribe to rig `id`'s actuator keys (and, with `ground_truth`, its auxiliary
    /// encoders) through a queue of `queue` messages; `clock` stamps each arrival.
    pub(super) fn open<C>(
        session: &Session,
        id: &str,
        ground_truth: bool,
        queue: usize,
        clock: Arc<C>,
    ) -> Result<Self, NodeError>
    where
        C: Fn() -> u64 + Send + Sync + 'static,
    {
        let (tx, rx) = sync_channel::<Received>(queue.max(1));
        let mut keys = Vec::new();
        // The aux subscriber first: a rig starts once it sees the actuator subscribers, and
        // declarations travel in order, so by then it routes the aux encoders here too.
        if ground_truth {
            keys.push(Topic::AuxEncoders.key(id));
        }
        keys.push(actuator_wildcard(id));
        let mut subscribers = Vec::with_capacity(keys.len());
        for key in keys {
            let (tx, clock) = (tx.clone(), clock.clone());
            let s = session
                .declare_subscriber(key.clone())
                .callback(move |sample| {
                    let at_ns = clock();
                    // Blocks when full (back-pressure); fails only after the loop has ended.
                    let _ = tx.send(Received { at_ns, sample });
                })
                .wait()
                .map_err(|e| NodeError::zenoh(format!("subscribing to {key}"), e))?;
            subscribers.push(s);
        }
        Ok(Self { rx, subscribers })
    }

    /// The next message within `timeout` (`None`: none came), by sleeping on the queue or,
    /// with `busy_poll`, by polling it.
    pub(super) fn next(
        &self,
        timeout: Duration,
        busy_poll: bool,
    ) -> Result<Option<Received>, NodeError> {
        let received = if busy_poll {
            poll_queue(&self.rx, timeout)
        } else {
            self.rx.recv_timeout(timeout)
        };
        match received {
            Ok(m) => Ok(Some(m)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(NodeError::Invalid(
                "the lab node's subscribers closed".into(),
            )),
        }
    }

    /// Count what is still queued into `received` (per key, never stepped), close the queue
    /// (a callback blocked on it returns) and stop receiving.
    pub(super) fn close(self, received: &mut BTreeMap<String, u64>) {
        while let Ok(m) = self.rx.try_recv() {
            *received
                .entry(m.sample.key_expr().as_str().to_string())
                .or_insert(0) += 1;
        }
        drop(self.rx);
        for s in self.subscribers {
            if let Err(e) = s.undeclare().wait() {
                tracing::warn!("undeclaring a subscriber: {e}");
            }
        }
    }
}

/// [`Receiver::recv_timeout`] by polling: try, yield the core (a same-priority thread —
/// zenoh's receiver under `SCHED_FIFO` — gets to run), try again, until `timeout`.
fn poll_queue<T>(rx: &Receiver<T>, timeout: Duration) -> Result<T, RecvTimeoutError> {
    let start = std::time::Instant::now();
    loop {
        match rx.try_recv() {
            Ok(m) => return Ok(m),
            Err(TryRecvError::Disconnected) => return Err(RecvTimeoutError::Disconnected),
            Err(TryRecvError::Empty) => {
                if start.elapsed() >= timeout {
                    return Err(RecvTimeoutError::Timeout);
                }
                std::thread::yield_now();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polling_the_queue_receives_times_out_and_sees_the_sender_go() {
        let (tx, rx) = sync_channel::<u32>(4);
        let sender = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            tx.send(7).expect("send");
            tx
        });
        // A message that arrives while polling.
        assert_eq!(poll_queue(&rx, Duration::from_secs(10)), Ok(7));
        let tx = sender.join().expect("sender");
        // Nothing sent: a timeout, never before the timeout elapsed.
        let t0 = std::time::Instant::now();
        assert_eq!(
            poll_queue(&rx, Duration::from_millis(30)),
            Err(RecvTimeoutError::Timeout)
        );
        assert!(t0.elapsed() >= Duration::from_millis(30));
        // A message already queued comes back at once, then the sender's end is seen.
        tx.send(8).expect("send");
        drop(tx);
        assert_eq!(poll_queue(&rx, Duration::from_secs(10)), Ok(8));
        assert_eq!(
            poll_queue(&rx, Duration::from_secs(10)),
            Err(RecvTimeoutError::Disconnected)
        );
    }

    #[test]
    fn records_decode_and_a_missing_value_does_not() {
        let c = MotorCurrent::new(3, 3_000_000, 0.5).encode_to_vec();
        assert_eq!(
            decode(Topic::ActuatorCurrent, &c),
            Ok(Some(Record::Current {
                index: 3,
                time_ns: 3_000_000,
                current: 0.5
            }))
        );
        let mut m = MotorCurrent::new(3, 3_000_000, 0.5);
        m.current = None;
        assert_eq!(decode(Topic::ActuatorCurrent, &m.encode_to_vec()), Err(()));
        assert_eq!(decode(Topic::ActuatorEncoder, &[0xff, 0xff]), Err(()));
        assert_eq!(decode(Topic::Events, &c), Ok(None));
    }
}
