//! What every rig side holds on the key space, whatever produces its samples (the simulated
//! rig node, a live bridge): the rig's liveliness token, the `…/config` queryable that
//! answers with the rig file (and the set-up as attachment), the followers of the
//! participants' presence, the start handshake, and the `put` of the configuration that
//! begins a run (`docs/bridge.md`).

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use flexlab_schemas::presence::rig_token;
use flexlab_schemas::Topic;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::query::Queryable;
use zenoh::{Session, Wait};

use super::handshake::{Participant, Participants};
use super::{wait_for_recorders, wait_for_subscribers, RigSetup};
use crate::error::NodeError;
use crate::net::CONGESTION_CONTROL;

/// How a rig side waits before its first sample.
#[derive(Debug, Clone, Default)]
pub struct Handshake {
    /// Until the actuator keys have a subscriber (at most this long).
    pub subscribers: Option<Duration>,
    /// Until this many recorders are present (at most this long).
    pub recorders: Option<(usize, Duration)>,
    /// Until these participants are present (at most this long).
    pub participants: Option<(Vec<Participant>, Duration)>,
}

/// The rig's presence on the key space, held for as long as the rig side runs.
pub struct RigAnnouncement {
    rig_id: String,
    toml: Arc<str>,
    /// Who is present (the handshake waits on it, the drain asks its recorders).
    pub presence: Participants,
    _token: LivelinessToken,
    _queryable: Queryable<()>,
}

impl RigAnnouncement {
    /// Declare the token and the configuration queryable of rig `rig_id` (`toml`: the rig
    /// file announced, `setup`: the set-up attached), and follow who is present.
    pub fn declare(
        session: &Session,
        rig_id: &str,
        toml: String,
        setup: &RigSetup,
    ) -> Result<Self, NodeError> {
        let token_key = rig_token(rig_id);
        let token = session
            .liveliness()
            .declare_token(token_key.clone())
            .wait()
            .map_err(|e| NodeError::zenoh(format!("declaring the token {token_key}"), e))?;
        let presence = Participants::follow(session, rig_id)?;
        let toml: Arc<str> = toml.into();
        let setup_json: Arc<str> = serde_json::to_string(setup).unwrap_or_default().into();
        let config_key = Topic::Config.key(rig_id);
        let (reply_toml, reply_setup) = (toml.clone(), setup_json);
        let queryable = session
            .declare_queryable(config_key.clone())
            .callback(move |query| {
                let key = query.key_expr().clone();
                let reply = query
                    .reply(key, reply_toml.as_bytes())
                    .attachment(reply_setup.as_bytes());
                if let Err(e) = reply.wait() {
                    tracing::warn!("answering a configuration query: {e}");
                }
            })
            .wait()
            .map_err(|e| NodeError::zenoh(format!("declaring the queryable {config_key}"), e))?;
        Ok(Self {
            rig_id: rig_id.to_string(),
            toml,
            presence,
            _token: token,
            _queryable: queryable,
        })
    }

    /// Wait as `handshake` says (the actuator publishers for the subscribers).
    pub fn handshake(
        &self,
        actuator: &[&Publisher<'_>],
        handshake: &Handshake,
        stop: &AtomicBool,
    ) -> Result<(), NodeError> {
        let id = self.rig_id.as_str();
        if let Some(timeout) = handshake.subscribers {
            // The actuator keys: every consumer needs them (a controller never subscribes
            // to the auxiliary encoders; a recorder's wildcard matches all keys at once).
            wait_for_subscribers(actuator, timeout, stop)?;
        }
        if let Some((n, timeout)) = handshake.recorders {
            wait_for_recorders(&self.presence, id, n, timeout, stop)?;
        }
        if let Some((wanted, timeout)) = &handshake.participants {
            self.presence.wait_for(id, wanted, *timeout, stop)?;
        }
        Ok(())
    }

    /// Publish the configuration: the run begins (peers waiting for it start now).
    pub fn publish_config(&self, session: &Session) -> Result<(), NodeError> {
        let config_key = Topic::Config.key(&self.rig_id);
        session
            .put(config_key.clone(), self.toml.as_bytes())
            .congestion_control(CONGESTION_CONTROL)
            .wait()
            .map_err(|e| NodeError::zenoh(format!("publishing {config_key}"), e))
    }
}
