//! The experiment's question to a rig before it starts: its configuration and set-up.
//!
//! [`query_rig`] asks the rig for its configuration TOML and its set-up ([`RigSetup`], the
//! JSON attachment of the `…/config` reply) so the caller can refuse a rig set up for
//! another experiment.

use std::time::{Duration, Instant};

use flexlab_schemas::{validate_rig_id, Topic};
use zenoh::{Session, Wait};

use crate::error::NodeError;
use crate::node::RigSetup;

/// Ask rig `rig_id` for its configuration TOML and set-up (`None` when the rig does not
/// announce one), retrying until `timeout`.
pub fn query_rig(
    session: &Session,
    rig_id: &str,
    timeout: Duration,
) -> Result<(String, Option<RigSetup>), NodeError> {
    validate_rig_id(rig_id).map_err(|e| NodeError::Invalid(e.to_string()))?;
    let key = Topic::Config.key(rig_id);
    let deadline = Instant::now() + timeout;
    loop {
        let replies = session
            .get(key.clone())
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(|e| NodeError::zenoh(format!("querying {key}"), e))?;
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                let toml =
                    String::from_utf8(sample.payload().to_bytes().to_vec()).map_err(|_| {
                        NodeError::Decode {
                            key: key.clone(),
                            message: "the configuration is not UTF-8".into(),
                        }
                    })?;
                let setup = sample
                    .attachment()
                    .and_then(|a| serde_json::from_slice::<RigSetup>(&a.to_bytes()).ok());
                return Ok((toml, setup));
            }
        }
        if Instant::now() >= deadline {
            return Err(NodeError::Invalid(format!(
                "rig `{rig_id}` did not answer {key} within {:.1} s (is `flexlab rig --rig-id \
                 {rig_id}` running on the same endpoint?)",
                timeout.as_secs_f64()
            )));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}
