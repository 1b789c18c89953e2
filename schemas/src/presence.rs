//! Who is on a rig's key space, and how a rig drains before it closes.
//!
//! These keys carry no samples: they are zenoh liveliness tokens and queryables, which a
//! subscriber to `flexlab/<rig-id>/**` never receives.
//!
//! - **Presence.** Every participant declares a liveliness token while it runs:
//!   the rig `flexlab/<rig-id>/alive/rig`, a recorder `flexlab/<rig-id>/alive/recorder/<name>`,
//!   a controller `flexlab/<rig-id>/alive/controller/<name>` ([`Role`]). zenoh withdraws a
//!   token when its session closes *or its link drops* (a process killed with `kill -9`), so
//!   a liveliness subscriber on [`alive_wildcard`] sees who joined and who vanished.
//! - **Drain.** A recorder answers `get` on `flexlab/<rig-id>/drain/<name>` with a
//!   [`DrainReply`]: the highest sample index it has received on every per-sample channel
//!   the rig publishes. At the end of a run the rig publishes its `stop` event (which names
//!   its last index), then asks [`drain_wildcard`] until every recorder that is present has
//!   received that index on every channel, or a timeout; it reports the ones that did not.

use crate::{validate_rig_id, RigIdError, KEY_PREFIX};

/// A participant's role in its liveliness token.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Role {
    /// The rig (or the bridge to a real drive).
    Rig,
    /// A recorder.
    Recorder,
    /// An online controller.
    Controller,
}

impl Role {
    /// The key segment of the role.
    pub fn word(self) -> &'static str {
        match self {
            Role::Rig => "rig",
            Role::Recorder => "recorder",
            Role::Controller => "controller",
        }
    }
}

/// `flexlab/<rig-id>/alive/rig`: the rig's liveliness token.
pub fn rig_token(rig_id: &str) -> String {
    format!("{KEY_PREFIX}/{rig_id}/alive/rig")
}

/// `flexlab/<rig-id>/alive/<role>/<name>`: a participant's liveliness token (the rig's
/// has no name: [`rig_token`]). `name` must be one key segment ([`validate_rig_id`]'s
/// rules); a zenoh session id is a good one.
pub fn participant_token(rig_id: &str, role: Role, name: &str) -> Result<String, RigIdError> {
    validate_rig_id(rig_id)?;
    if role == Role::Rig {
        return Ok(rig_token(rig_id));
    }
    validate_rig_id(name)?;
    Ok(format!(
        "{KEY_PREFIX}/{rig_id}/alive/{}/{name}",
        role.word()
    ))
}

/// `flexlab/<rig-id>/alive/**`: every participant's token.
pub fn alive_wildcard(rig_id: &str) -> String {
    format!("{KEY_PREFIX}/{rig_id}/alive/**")
}

/// The role and name of a liveliness token key (`None` for a key that is not one; the rig's
/// name is empty).
pub fn parse_token(key: &str) -> Option<(&str, Role, &str)> {
    let rest = key.strip_prefix(KEY_PREFIX)?.strip_prefix('/')?;
    let (rig_id, rest) = rest.split_once('/')?;
    let rest = rest.strip_prefix("alive/")?;
    if rest == "rig" {
        return Some((rig_id, Role::Rig, ""));
    }
    let (role, name) = rest.split_once('/')?;
    let role = match role {
        "recorder" => Role::Recorder,
        "controller" => Role::Controller,
        _ => return None,
    };
    (!name.is_empty() && !name.contains('/')).then_some((rig_id, role, name))
}

/// `flexlab/<rig-id>/drain/<name>`: where recorder `name` answers drain queries.
pub fn drain_key(rig_id: &str, name: &str) -> String {
    format!("{KEY_PREFIX}/{rig_id}/drain/{name}")
}

/// `flexlab/<rig-id>/drain/*`: what the rig asks at the end of a run.
pub fn drain_wildcard(rig_id: &str) -> String {
    format!("{KEY_PREFIX}/{rig_id}/drain/*")
}

/// A recorder's answer to a drain query: its name and, per per-sample channel (the key
/// suffix, e.g. `actuator/current`), the highest sample index it has received since the
/// rig's last `start` event (`None`: nothing on that channel yet).
///
/// Wire form (UTF-8 text, one `key=value` per line): `name=<name>`, then one
/// `<suffix>=<index>` or `<suffix>=none` line per channel.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct DrainReply {
    /// The recorder's name (the last segment of its drain key).
    pub name: String,
    /// `(channel suffix, highest index received)`.
    pub received: Vec<(String, Option<u64>)>,
}

impl DrainReply {
    /// The text form.
    pub fn encode(&self) -> String {
        let mut s = format!("name={}\n", self.name);
        for (suffix, last) in &self.received {
            match last {
                Some(k) => s.push_str(&format!("{suffix}={k}\n")),
                None => s.push_str(&format!("{suffix}=none\n")),
            }
        }
        s
    }

    /// Parse the text form; `None` when it is not one.
    pub fn decode(bytes: &[u8]) -> Option<Self> {
        let text = std::str::from_utf8(bytes).ok()?;
        let mut lines = text.lines();
        let name = lines.next()?.strip_prefix("name=")?.to_string();
        let mut received = Vec::new();
        for line in lines {
            let (suffix, value) = line.split_once('=')?;
            let last = match value {
                "none" => None,
                v => Some(v.parse::<u64>().ok()?),
            };
            received.push((suffix.to_string(), last));
        }
        Some(Self { name, received })
    }

    /// Whether every channel in `needed` has reached `last_index`.
    pub fn has_reached(&self, needed: &[&str], last_index: u64) -> bool {
        needed.iter().all(|n| {
            self.received
                .iter()
                .any(|(s, k)| s == n && k.is_some_and(|k| k >= last_index))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_parse_back() {
        assert_eq!(rig_token("lab1"), "flexlab/lab1/alive/rig");
        assert_eq!(
            parse_token("flexlab/lab1/alive/rig"),
            Some(("lab1", Role::Rig, ""))
        );
        let t = participant_token("lab1", Role::Recorder, "abc").unwrap();
        assert_eq!(t, "flexlab/lab1/alive/recorder/abc");
        assert_eq!(parse_token(&t), Some(("lab1", Role::Recorder, "abc")));
        assert!(participant_token("lab1", Role::Recorder, "a/b").is_err());
        assert_eq!(parse_token("flexlab/lab1/alive/pilot/x"), None);
        assert_eq!(parse_token("flexlab/lab1/events"), None);
    }

    #[test]
    fn drain_replies_round_trip_and_judge() {
        let r = DrainReply {
            name: "rec".into(),
            received: vec![
                ("actuator/current".into(), Some(99)),
                ("actuator/encoder".into(), Some(100)),
                ("aux/encoders".into(), None),
            ],
        };
        let back = DrainReply::decode(r.encode().as_bytes()).unwrap();
        assert_eq!(back, r);
        assert!(back.has_reached(&["actuator/encoder"], 100));
        assert!(!back.has_reached(&["actuator/current"], 100));
        assert!(!back.has_reached(&["aux/encoders"], 0));
        assert!(!back.has_reached(&["command/current"], 0));
        assert_eq!(DrainReply::decode(b"garbage"), None);
        assert_eq!(DrainReply::decode(b"name=x\nactuator/current=-1\n"), None);
    }
}
