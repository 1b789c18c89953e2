//! The zenoh configuration every flexlab node uses: loopback first, nothing discovered by
//! multicast, everything reliable and back-pressured.
//!
//! # Defaults
//!
//! - mode `peer`, `scouting/multicast/enabled = false` (no traffic off the host unless
//!   configured);
//! - the **rig listens** on [`DEFAULT_ENDPOINT`] (`tcp/127.0.0.1:7447`) and **every other
//!   command connects** to it, so `flexlab rig` and `flexlab record` find each other with no
//!   flags;
//! - a connecting node also listens on an ephemeral loopback port (`tcp/127.0.0.1:0`) and
//!   keeps gossip scouting on, so two nodes that both connect to the rig (a recorder and a
//!   controller) learn each other's address through it and talk directly (peers do not
//!   forward each other's traffic);
//! - connecting retries quickly (100 ms, backing off to 1 s) and forever, in the background:
//!   a recorder may start before the rig, and reconnects when the rig restarts.
//!
//! `--listen`, `--connect` replace the default endpoints of that side; `--zenoh-config
//! FILE` starts from a zenoh JSON5 file instead of these defaults (only explicit
//! `--listen`/`--connect` are applied on top of it).
//!
//! Publishers are declared [`reliable`](zenoh::qos::Reliability::Reliable) (zenoh's default)
//! with [`CongestionControl::Block`]: a full queue slows the publisher instead of dropping
//! samples.

use std::path::PathBuf;

use zenoh::qos::CongestionControl;
use zenoh::{Config, Session, Wait};

use crate::error::TransportError;

/// TCP port of the default rig endpoint.
pub const DEFAULT_PORT: u16 = 7447;

/// Where a rig listens and every other flexlab command connects by default.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// Listen endpoint of a connecting node: an ephemeral loopback port, so that peers that
/// meet through the rig can connect to each other.
pub const EPHEMERAL_LOOPBACK: &str = "tcp/127.0.0.1:0";

/// The congestion control of every flexlab publisher.
pub const CONGESTION_CONTROL: CongestionControl = CongestionControl::Block;

/// Which side of the default link a node is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The rig: listens on [`DEFAULT_ENDPOINT`] unless told otherwise.
    Listen,
    /// Every other command: connects to [`DEFAULT_ENDPOINT`] unless told otherwise.
    Connect,
}

/// The zenoh options of a command line (`--listen`, `--connect`, `--zenoh-config`).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ZenohOptions {
    /// Endpoints to listen on (empty: the role's default).
    pub listen: Vec<String>,
    /// Endpoints to connect to (empty: the role's default).
    pub connect: Vec<String>,
    /// A zenoh JSON5 configuration file to start from instead of flexlab's defaults.
    pub config_file: Option<PathBuf>,
}

impl ZenohOptions {
    /// Listen on `endpoint` only (a rig on a given port).
    pub fn listen_on(endpoint: impl Into<String>) -> Self {
        Self {
            listen: vec![endpoint.into()],
            ..Self::default()
        }
    }

    /// Connect to `endpoint` only.
    pub fn connect_to(endpoint: impl Into<String>) -> Self {
        Self {
            connect: vec![endpoint.into()],
            ..Self::default()
        }
    }

    /// The endpoints this node will listen on and connect to, for `role` (what
    /// [`ZenohOptions::config`] writes, when no configuration file is given).
    pub fn endpoints(&self, role: Role) -> (Vec<String>, Vec<String>) {
        let listen = if !self.listen.is_empty() {
            self.listen.clone()
        } else {
            match role {
                Role::Listen => vec![DEFAULT_ENDPOINT.to_string()],
                Role::Connect => vec![EPHEMERAL_LOOPBACK.to_string()],
            }
        };
        let connect = if !self.connect.is_empty() {
            self.connect.clone()
        } else {
            match role {
                Role::Listen => Vec::new(),
                Role::Connect => vec![DEFAULT_ENDPOINT.to_string()],
            }
        };
        (listen, connect)
    }

    /// The zenoh configuration for `role`.
    pub fn config(&self, role: Role) -> Result<Config, TransportError> {
        let mut config = match &self.config_file {
            Some(path) => Config::from_file(path).map_err(|e| TransportError::ConfigFile {
                path: path.clone(),
                message: e.to_string(),
            })?,
            None => {
                let mut c = Config::default();
                let (listen, connect) = self.endpoints(role);
                insert(&mut c, "mode", "\"peer\"")?;
                insert(&mut c, "scouting/multicast/enabled", "false")?;
                insert(&mut c, "scouting/gossip/enabled", "true")?;
                insert(&mut c, "listen/endpoints", &json_list(&listen)?)?;
                insert(&mut c, "connect/endpoints", &json_list(&connect)?)?;
                if role == Role::Connect {
                    // Do not wait the scouting delay (and warn) when the rig is not up yet:
                    // connecting goes on in the background.
                    insert(&mut c, "open/return_conditions/connect_scouted", "false")?;
                }
                insert(
                    &mut c,
                    "connect/retry",
                    "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}",
                )?;
                return Ok(c);
            }
        };
        if !self.listen.is_empty() {
            insert(&mut config, "listen/endpoints", &json_list(&self.listen)?)?;
        }
        if !self.connect.is_empty() {
            insert(&mut config, "connect/endpoints", &json_list(&self.connect)?)?;
        }
        Ok(config)
    }

    /// Open a zenoh session for `role`.
    pub fn open(&self, role: Role) -> Result<Session, TransportError> {
        let config = self.config(role)?;
        let (listen, connect) = self.endpoints(role);
        tracing::debug!(?listen, ?connect, file = ?self.config_file, "opening zenoh session");
        zenoh::open(config)
            .wait()
            .map_err(|e| TransportError::zenoh("opening the zenoh session", e))
    }
}

fn insert(config: &mut Config, key: &str, value: &str) -> Result<(), TransportError> {
    config
        .insert_json5(key, value)
        .map_err(|e| TransportError::Endpoint {
            key: key.to_string(),
            value: value.to_string(),
            message: e.to_string(),
        })
}

fn json_list(endpoints: &[String]) -> Result<String, TransportError> {
    for e in endpoints {
        if !e.contains('/') {
            return Err(TransportError::Endpoint {
                key: "endpoint".into(),
                value: e.clone(),
                message: "an endpoint is `<proto>/<address>`, e.g. tcp/127.0.0.1:7447".into(),
            });
        }
    }
    let quoted: Vec<String> = endpoints
        .iter()
        .map(|e| format!("\"{}\"", e.replace('\\', "\\\\").replace('"', "\\\"")))
        .collect();
    Ok(format!("[{}]", quoted.join(",")))
}

/// A free loopback TCP port (bind port 0, read it, release it), for tests and benchmarks
/// that run side by side.
pub fn free_loopback_port() -> std::io::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(l.local_addr()?.port())
}

/// `tcp/127.0.0.1:<port>`.
pub fn loopback_endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// A publisher on `key` with flexlab's congestion control ([`CONGESTION_CONTROL`]: block,
/// never drop).
pub(crate) fn publisher<'a>(
    session: &'a Session,
    key: String,
) -> Result<zenoh::pubsub::Publisher<'a>, TransportError> {
    session
        .declare_publisher(key.clone())
        .congestion_control(CONGESTION_CONTROL)
        .wait()
        .map_err(|e| TransportError::zenoh(format!("declaring a publisher on {key}"), e))
}

/// Publish `bytes`, naming the key in the error.
pub(crate) fn put(p: &zenoh::pubsub::Publisher<'_>, bytes: Vec<u8>) -> Result<(), TransportError> {
    p.put(bytes)
        .wait()
        .map_err(|e| TransportError::zenoh(format!("publishing on {}", p.key_expr().as_str()), e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_pair_up() {
        let o = ZenohOptions::default();
        let (l, c) = o.endpoints(Role::Listen);
        assert_eq!(l, vec![DEFAULT_ENDPOINT.to_string()]);
        assert!(c.is_empty());
        let (l, c) = o.endpoints(Role::Connect);
        assert_eq!(l, vec![EPHEMERAL_LOOPBACK.to_string()]);
        assert_eq!(c, vec![DEFAULT_ENDPOINT.to_string()]);
        for role in [Role::Listen, Role::Connect] {
            let cfg = o.config(role).unwrap();
            assert_eq!(cfg.get_json("scouting/multicast/enabled").unwrap(), "false");
            assert_eq!(cfg.get_json("mode").unwrap(), "\"peer\"");
        }
    }

    #[test]
    fn overrides_replace_the_role_default() {
        let o = ZenohOptions {
            listen: vec!["tcp/127.0.0.1:9000".into()],
            connect: vec!["tcp/127.0.0.1:9001".into()],
            config_file: None,
        };
        let cfg = o.config(Role::Listen).unwrap();
        assert!(cfg.get_json("listen/endpoints").unwrap().contains("9000"));
        assert!(cfg.get_json("connect/endpoints").unwrap().contains("9001"));
    }

    #[test]
    fn bad_endpoint_and_missing_file_are_errors() {
        let o = ZenohOptions::connect_to("localhost");
        assert!(matches!(
            o.config(Role::Connect),
            Err(TransportError::Endpoint { .. })
        ));
        let o = ZenohOptions {
            config_file: Some("/nonexistent/zenoh.json5".into()),
            ..ZenohOptions::default()
        };
        let e = o.config(Role::Connect).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/zenoh.json5"), "{e}");
    }
}
