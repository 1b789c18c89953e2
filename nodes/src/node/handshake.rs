//! The start handshake: before its first sample a rig (or a bridge) waits until the
//! participants it was told to expect are present, by their liveliness tokens
//! (`flexlab_schemas::presence`), not until "some subscriber" matches its keys.
//!
//! Waiting for any matching subscriber is not enough when two consumers start together: a
//! recorder's wildcard matches every key at once, so the rig would start as soon as the
//! recorder is up and a controller that matched a few milliseconds later would miss the
//! first samples. A [`Participant`] names who must be there: `recorder/<name>` or
//! `controller/<name>` (the name in the participant's token: a flexlab recorder or
//! controller uses its zenoh session id; a bridge or a controller of another language
//! chooses its own), or a role alone (`recorder`, `controller`) for "one of that role, any
//! name". Repeating a bare role asks for that many distinct participants of the role.
//!
//! The tokens are followed with history, so a participant that started before the rig is
//! seen at once; a participant that appears and vanishes before the wait ends does not count.

use std::collections::BTreeSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use flexlab_schemas::presence::{alive_wildcard, parse_token, Role};
use flexlab_schemas::validate_rig_id;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::error::NodeError;

/// A participant a rig waits for before its first sample.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Participant {
    /// Its role (a recorder or a controller; the rig is the one waiting).
    pub role: Role,
    /// Its name in its token; `None`: any one of the role.
    pub name: Option<String>,
}

impl Participant {
    /// Parse `recorder`, `controller`, `recorder/<name>`, `controller/<name>` (`*` as the
    /// name is the same as none).
    pub fn parse(s: &str) -> Result<Self, String> {
        let s = s.trim();
        let (role, name) = match s.split_once('/') {
            Some((r, n)) => (r, Some(n)),
            None => (s, None),
        };
        let role = match role {
            "recorder" => Role::Recorder,
            "controller" => Role::Controller,
            other => {
                return Err(format!(
                    "`{s}`: the role `{other}` is not one a rig waits for (recorder, controller)"
                ))
            }
        };
        let name = match name {
            None | Some("*") => None,
            Some(n) => {
                validate_rig_id(n).map_err(|e| format!("`{s}`: the name: {e}"))?;
                Some(n.to_string())
            }
        };
        Ok(Self { role, name })
    }

    /// Parse a comma-separated list (`recorder/lab1,controller`).
    pub fn parse_list(s: &str) -> Result<Vec<Self>, String> {
        s.split(',')
            .filter(|p| !p.trim().is_empty())
            .map(Self::parse)
            .collect()
    }
}

impl std::fmt::Display for Participant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.name {
            Some(n) => write!(f, "{}/{n}", self.role.word()),
            None => write!(f, "{} (any)", self.role.word()),
        }
    }
}

/// The participants `wanted` that `present` does not satisfy: every named one must be
/// present by name; each bare role needs one more participant of that role beyond the
/// named ones of that role.
pub fn missing(wanted: &[Participant], present: &BTreeSet<(Role, String)>) -> Vec<Participant> {
    let mut out = Vec::new();
    for role in [Role::Recorder, Role::Controller] {
        let named: Vec<&Participant> = wanted
            .iter()
            .filter(|p| p.role == role && p.name.is_some())
            .collect();
        for p in &named {
            if let Some(n) = &p.name {
                if !present.contains(&(role, n.clone())) {
                    out.push((*p).clone());
                }
            }
        }
        let bare = wanted
            .iter()
            .filter(|p| p.role == role && p.name.is_none())
            .count();
        let others = present
            .iter()
            .filter(|(r, n)| *r == role && !named.iter().any(|p| p.name.as_ref() == Some(n)))
            .count();
        for _ in others.min(bare)..bare {
            out.push(Participant { role, name: None });
        }
    }
    out
}

/// Who is and who was present, by `(role, name)`.
#[derive(Debug, Default)]
struct Seen {
    present: BTreeSet<(Role, String)>,
    /// Were present and left (their token withdrawn: the session closed or its link
    /// dropped), and are not back.
    departed: BTreeSet<(Role, String)>,
}

/// The recorders of a rig as their liveliness tokens say.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Recorders {
    /// Present now.
    pub present: BTreeSet<String>,
    /// Were present during the run and left, and are not back.
    pub departed: BTreeSet<String>,
}

/// Follows every participant token of a rig (`flexlab/<rig>/alive/**`) for as long as it
/// lives: the start handshake waits on it, the drain asks the recorders among it.
pub struct Participants {
    seen: Arc<Mutex<Seen>>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl Participants {
    /// Follow the participants of `rig_id` on `session` (tokens already declared included).
    pub fn follow(session: &Session, rig_id: &str) -> Result<Self, NodeError> {
        let key = alive_wildcard(rig_id);
        let seen = Arc::new(Mutex::new(Seen::default()));
        let p = seen.clone();
        let rig = rig_id.to_string();
        let subscriber = session
            .liveliness()
            .declare_subscriber(key.clone())
            .history(true)
            .callback(move |sample| {
                let Some((id, role, name)) = parse_token(sample.key_expr().as_str()) else {
                    return;
                };
                if id != rig || role == Role::Rig {
                    return;
                }
                let mut p = p.lock().unwrap_or_else(PoisonError::into_inner);
                let who = (role, name.to_string());
                match sample.kind() {
                    SampleKind::Put => {
                        p.departed.remove(&who);
                        p.present.insert(who);
                    }
                    SampleKind::Delete => {
                        if p.present.remove(&who) {
                            p.departed.insert(who);
                        }
                    }
                }
            })
            .wait()
            .map_err(|e| NodeError::zenoh(format!("following the liveliness of {key}"), e))?;
        Ok(Self {
            seen,
            _subscriber: subscriber,
        })
    }

    /// Who is present now: `(role, name)`.
    pub fn present(&self) -> BTreeSet<(Role, String)> {
        self.seen
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .present
            .clone()
    }

    /// The recorders now, and those that left.
    pub fn recorders(&self) -> Recorders {
        let seen = self.seen.lock().unwrap_or_else(PoisonError::into_inner);
        let names = |s: &BTreeSet<(Role, String)>| {
            s.iter()
                .filter(|(r, _)| *r == Role::Recorder)
                .map(|(_, n)| n.clone())
                .collect()
        };
        Recorders {
            present: names(&seen.present),
            departed: names(&seen.departed),
        }
    }

    /// Wait until every one of `wanted` is present, or `timeout` (an error naming the
    /// missing ones and who was there), or `stop`.
    pub fn wait_for(
        &self,
        rig_id: &str,
        wanted: &[Participant],
        timeout: Duration,
        stop: &AtomicBool,
    ) -> Result<(), NodeError> {
        let deadline = Instant::now().checked_add(timeout);
        loop {
            let present = self.present();
            let missing = missing(wanted, &present);
            if missing.is_empty() || stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            if deadline.is_some_and(|d| Instant::now() >= d) {
                let names = |v: Vec<String>| {
                    if v.is_empty() {
                        "nobody".to_string()
                    } else {
                        v.join(", ")
                    }
                };
                return Err(NodeError::Invalid(format!(
                    "waited {:.1} s on {}: missing {}; present: {}",
                    timeout.as_secs_f64(),
                    alive_wildcard(rig_id),
                    names(missing.iter().map(|p| p.to_string()).collect()),
                    names(
                        present
                            .iter()
                            .map(|(r, n)| format!("{}/{n}", r.word()))
                            .collect()
                    ),
                )));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set(v: &[(Role, &str)]) -> BTreeSet<(Role, String)> {
        v.iter().map(|(r, n)| (*r, n.to_string())).collect()
    }

    #[test]
    fn specs_parse_and_refuse() {
        assert_eq!(
            Participant::parse("recorder/lab1").unwrap(),
            Participant {
                role: Role::Recorder,
                name: Some("lab1".into())
            }
        );
        assert_eq!(
            Participant::parse("controller/*").unwrap(),
            Participant {
                role: Role::Controller,
                name: None
            }
        );
        assert_eq!(
            Participant::parse_list("recorder, controller/c")
                .unwrap()
                .len(),
            2
        );
        assert!(Participant::parse("rig").is_err());
        assert!(Participant::parse("viewer/x").is_err());
        assert!(Participant::parse("recorder/a/b").is_err());
        assert!(Participant::parse("recorder/").is_err());
    }

    #[test]
    fn named_and_bare_participants_are_counted_apart() {
        let wanted = Participant::parse_list("recorder/lab1,recorder,controller").unwrap();
        // Only the named recorder: the bare recorder and the controller are missing.
        let m = missing(&wanted, &set(&[(Role::Recorder, "lab1")]));
        assert_eq!(m.len(), 2, "{m:?}");
        // Another recorder satisfies the bare one, a controller of any name the other.
        let m = missing(
            &wanted,
            &set(&[
                (Role::Recorder, "lab1"),
                (Role::Recorder, "zid9"),
                (Role::Controller, "ctl"),
            ]),
        );
        assert!(m.is_empty(), "{m:?}");
        // A recorder of another name does not stand in for the named one.
        let m = missing(
            &wanted,
            &set(&[(Role::Recorder, "x"), (Role::Controller, "ctl")]),
        );
        assert_eq!(
            m,
            vec![Participant {
                role: Role::Recorder,
                name: Some("lab1".into())
            }]
        );
        // Two bare controllers need two.
        let two = Participant::parse_list("controller,controller").unwrap();
        assert_eq!(missing(&two, &set(&[(Role::Controller, "a")])).len(), 1);
        assert!(missing(
            &two,
            &set(&[(Role::Controller, "a"), (Role::Controller, "b")])
        )
        .is_empty());
        assert!(missing(&[], &BTreeSet::new()).is_empty());
    }
}
