//! Who records this rig, and the drain at the end of a run.
//!
//! The node follows the participants' liveliness tokens (`flexlab/<rig>/alive/…`, with
//! history, from its start) in [`Participants`], the recorders among them. After its
//! `stop` event it asks
//! `flexlab/<rig>/drain/*` every [`DRAIN_POLL`] until every recorder still present has
//! received its last sample on every per-sample channel it published, or the drain
//! timeout; the ones that did not are reported with what they had ([`drain`]).

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use flexlab_schemas::presence::{drain_wildcard, DrainReply};
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::{Session, Wait};

use super::handshake::Participants;

/// How often the drain asks the recorders.
pub const DRAIN_POLL: Duration = Duration::from_millis(20);

/// How long one drain query waits for its replies at most.
const QUERY_TIMEOUT: Duration = Duration::from_millis(500);

/// How the drain ended.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DrainOutcome {
    /// Recorders that confirmed every channel up to the last index.
    pub drained: Vec<String>,
    /// Recorders present at the end that did not: `(name, what they had)`.
    pub undrained: Vec<(String, String)>,
    /// Recorders that were present during the run and left before it ended.
    pub departed: Vec<String>,
    /// Time spent draining.
    pub elapsed: Duration,
}

/// What a recorder's last reply said, for the report.
fn had(reply: Option<&DrainReply>) -> String {
    match reply {
        None => "no drain reply".to_string(),
        Some(r) if r.received.is_empty() => "nothing received".to_string(),
        Some(r) => r
            .received
            .iter()
            .map(|(s, k)| match k {
                Some(k) => format!("{s}={k}"),
                None => format!("{s}=none"),
            })
            .collect::<Vec<_>>()
            .join(" "),
    }
}

/// Ask the recorders of `rig_id` until every present one has `last_index` on every channel
/// of `channels`, or `timeout`. `last_index: None` (nothing published): nothing to wait for.
pub fn drain(
    session: &Session,
    rig_id: &str,
    presence: &Participants,
    channels: &[&str],
    last_index: Option<u64>,
    timeout: Duration,
) -> DrainOutcome {
    let started = Instant::now();
    let deadline = started.checked_add(timeout);
    let key = drain_wildcard(rig_id);
    let mut replies: BTreeMap<String, DrainReply> = BTreeMap::new();
    let mut ever: BTreeSet<String> = BTreeSet::new();
    loop {
        let recorders = presence.recorders();
        ever.extend(recorders.present.iter().cloned());
        let reached = |name: &String, replies: &BTreeMap<String, DrainReply>| match last_index {
            None => true,
            Some(n) => replies
                .get(name)
                .is_some_and(|r| r.has_reached(channels, n)),
        };
        let waiting: Vec<&String> = recorders
            .present
            .iter()
            .filter(|n| !reached(n, &replies))
            .collect();
        let now = Instant::now();
        let timed_out = deadline.is_some_and(|d| now >= d);
        if waiting.is_empty() || timed_out {
            let departed_during: Vec<String> = ever
                .iter()
                .filter(|n| !recorders.present.contains(*n))
                .cloned()
                .collect();
            let mut undrained: Vec<(String, String)> = waiting
                .iter()
                .map(|n| ((*n).clone(), had(replies.get(*n))))
                .collect();
            // A recorder that vanished during the drain without confirming.
            for n in &departed_during {
                if !reached(n, &replies) {
                    undrained.push((
                        n.clone(),
                        format!("left during the drain; {}", had(replies.get(n))),
                    ));
                }
            }
            let drained = ever
                .iter()
                .filter(|n| reached(n, &replies))
                .cloned()
                .collect();
            let departed = recorders
                .departed
                .iter()
                .filter(|n| !ever.contains(*n))
                .cloned()
                .collect();
            return DrainOutcome {
                drained,
                undrained,
                departed,
                elapsed: started.elapsed(),
            };
        }
        let remaining = deadline.map_or(QUERY_TIMEOUT, |d| d.saturating_duration_since(now));
        ask(session, &key, remaining.min(QUERY_TIMEOUT), &mut replies);
        std::thread::sleep(DRAIN_POLL.min(remaining));
    }
}

/// One drain query: the replies, by the name in their key, into `replies`.
fn ask(
    session: &Session,
    key: &str,
    timeout: Duration,
    replies: &mut BTreeMap<String, DrainReply>,
) {
    let got = session
        .get(key)
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(timeout)
        .wait();
    let receiver = match got {
        Ok(r) => r,
        Err(e) => {
            tracing::warn!("drain query on {key}: {e}");
            return;
        }
    };
    // The channel closes when every queryable answered or the query timed out.
    let until = Instant::now() + timeout + Duration::from_millis(100);
    loop {
        let left = until.saturating_duration_since(Instant::now());
        let reply = match receiver.recv_timeout(left) {
            Ok(Some(r)) => r,
            Ok(None) | Err(_) => return,
        };
        let Ok(sample) = reply.result() else {
            continue;
        };
        // The recorder is named by its drain key's last segment (its token's name).
        let Some(name) = sample.key_expr().as_str().rsplit('/').next() else {
            continue;
        };
        match DrainReply::decode(&sample.payload().to_bytes()) {
            Some(r) if r.name == name => {
                replies.insert(name.to_string(), r);
            }
            Some(r) => tracing::warn!(
                "a drain reply on {} names another recorder ({})",
                sample.key_expr(),
                r.name
            ),
            None => tracing::warn!("undecodable drain reply on {}", sample.key_expr()),
        }
    }
}
