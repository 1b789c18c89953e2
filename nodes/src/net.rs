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
//!   a recorder may start before the rig, and reconnects when the rig restarts;
//! - a message blocked on a full queue waits up to [`BLOCK_WAIT_BEFORE_CLOSE_US`] (60 s)
//!   before zenoh gives up and closes the link (see *Congestion* below).
//!
//! `--listen`, `--connect` replace the default endpoints of that side; `--zenoh-config
//! FILE` starts from a zenoh JSON5 file instead of these defaults (only explicit
//! `--listen`/`--connect` are applied on top of it, and the congestion wait when the file
//! does not set it). The lab configuration in `config/zenoh/` (one file per role, with
//! user/password authentication and access control by key) is described in
//! `docs/lab-network.md`; the defaults here stay loopback-only and credential-free.
//!
//! # Congestion
//!
//! Publishers are declared [`reliable`](zenoh::qos::Reliability::Reliable) (zenoh's default)
//! with [`CongestionControl::Block`]: a full queue slows the publisher instead of dropping
//! samples. zenoh bounds that wait by
//! `transport/link/tx/queue/congestion_control/block/wait_before_close`: a message that
//! finds no free batch for that long makes zenoh log "Unable to push non droppable network
//! message … Closing transport!" and close the link, losing everything queued on it. zenoh's
//! 5 s was exceeded on a loaded machine (a recorder stalled by a competing build), so flexlab
//! sets 60 s:
//!
//! - while a message waits, the publishing thread (the rig's sample loop, a controller's
//!   command) is blocked, and so is every other publisher on that link's priority queue; a
//!   long wait delays the run, a close loses data and the recorder's file has a hole;
//! - the wait matters only for a peer whose link is up but which does not read. A peer that
//!   died is not waited for: a killed process's socket closes and a vanished machine stops
//!   sending keep-alives, so its link drops (at once, or after the 10 s lease of
//!   `transport/link/tx/lease`), and zenoh wakes the blocked publisher with an error when the
//!   link's transmit task ends. The lease is left at zenoh's 10 s so that a vanished machine
//!   is still noticed in seconds;
//! - a negative value (zenoh reads it as "forever") makes zenoh's pipeline compute
//!   `Instant::now() + Duration::MAX` and panic on the first congestion, so a file with a
//!   negative congestion wait is refused ([`check_congestion_waits`]).
//!
//! A real drive must therefore not rely on the publishing thread for its safety: its own
//! watchdog, independent of this process, zeroes the current when commands stop.

use std::path::PathBuf;

use zenoh::qos::CongestionControl;
use zenoh::{Config, Session, Wait};

use crate::error::NodeError;

/// TCP port of the default rig endpoint.
pub const DEFAULT_PORT: u16 = 7447;

/// Where a rig listens and every other flexlab command connects by default.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// Listen endpoint of a connecting node: an ephemeral loopback port, so that peers that
/// meet through the rig can connect to each other.
pub const EPHEMERAL_LOOPBACK: &str = "tcp/127.0.0.1:0";

/// The congestion control of every flexlab publisher.
pub const CONGESTION_CONTROL: CongestionControl = CongestionControl::Block;

/// The zenoh configuration key of the longest wait of a blocked message before the link is
/// closed (microseconds).
pub const WAIT_BEFORE_CLOSE_KEY: &str =
    "transport/link/tx/queue/congestion_control/block/wait_before_close";

/// flexlab's [`WAIT_BEFORE_CLOSE_KEY`]: 60 s, in microseconds (see the module doc).
pub const BLOCK_WAIT_BEFORE_CLOSE_US: i64 = 60_000_000;

/// zenoh's own default for [`WAIT_BEFORE_CLOSE_KEY`] (5 s): a configuration file that leaves
/// this value and does not name the key gets [`BLOCK_WAIT_BEFORE_CLOSE_US`] instead.
pub const ZENOH_DEFAULT_WAIT_BEFORE_CLOSE_US: i64 = 5_000_000;

/// The congestion waits zenoh turns into deadlines (microseconds; negative means "forever"
/// to zenoh, which then overflows `Instant + Duration::MAX`).
const CONGESTION_WAIT_KEYS: [&str; 3] = [
    WAIT_BEFORE_CLOSE_KEY,
    "transport/link/tx/queue/congestion_control/drop/wait_before_drop",
    "transport/link/tx/queue/congestion_control/drop/max_wait_before_drop_fragments",
];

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
    pub fn config(&self, role: Role) -> Result<Config, NodeError> {
        let mut config = match &self.config_file {
            Some(path) => {
                let mut c = Config::from_file(path).map_err(|e| NodeError::ConfigFile {
                    path: path.clone(),
                    message: e.to_string(),
                })?;
                check_congestion_waits(&c).map_err(|message| NodeError::ConfigFile {
                    path: path.clone(),
                    message,
                })?;
                let text = std::fs::read_to_string(path).map_err(|e| NodeError::ConfigFile {
                    path: path.clone(),
                    message: e.to_string(),
                })?;
                if !sets_wait_before_close(&c, &text) {
                    tracing::debug!(
                        file = %path.display(),
                        "the zenoh configuration leaves {WAIT_BEFORE_CLOSE_KEY} at zenoh's \
                         default: using flexlab's {BLOCK_WAIT_BEFORE_CLOSE_US} µs"
                    );
                    insert(
                        &mut c,
                        WAIT_BEFORE_CLOSE_KEY,
                        &BLOCK_WAIT_BEFORE_CLOSE_US.to_string(),
                    )?;
                }
                c
            }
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
                insert(
                    &mut c,
                    WAIT_BEFORE_CLOSE_KEY,
                    &BLOCK_WAIT_BEFORE_CLOSE_US.to_string(),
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
    pub fn open(&self, role: Role) -> Result<Session, NodeError> {
        let config = self.config(role)?;
        let (listen, connect) = self.endpoints(role);
        tracing::debug!(?listen, ?connect, file = ?self.config_file, "opening zenoh session");
        zenoh::open(config)
            .wait()
            .map_err(|e| NodeError::zenoh("opening the zenoh session", e))
    }
}

/// An integer value of `config` (`None` if the key is absent or not an integer).
fn get_i64(config: &Config, key: &str) -> Option<i64> {
    config.get_json(key).ok()?.trim().parse().ok()
}

/// Refuse negative congestion waits (zenoh would panic on the first congestion, see the
/// module doc); the message names the key.
pub fn check_congestion_waits(config: &Config) -> Result<(), String> {
    for key in CONGESTION_WAIT_KEYS {
        if let Some(v) = get_i64(config, key) {
            if v < 0 {
                return Err(format!(
                    "`{key}` = {v}: a negative wait is not supported (zenoh would overflow a \
                     deadline and panic); give microseconds, e.g. {BLOCK_WAIT_BEFORE_CLOSE_US}"
                ));
            }
        }
    }
    Ok(())
}

/// Whether a configuration file chose the block wait itself: its value differs from zenoh's
/// default (set here or in an included file), or the file's text names the key (set to
/// zenoh's default on purpose). A file whose comments name the key counts as choosing it.
fn sets_wait_before_close(config: &Config, text: &str) -> bool {
    get_i64(config, WAIT_BEFORE_CLOSE_KEY) != Some(ZENOH_DEFAULT_WAIT_BEFORE_CLOSE_US)
        || text.contains("wait_before_close")
}

fn insert(config: &mut Config, key: &str, value: &str) -> Result<(), NodeError> {
    config
        .insert_json5(key, value)
        .map_err(|e| NodeError::Endpoint {
            key: key.to_string(),
            value: value.to_string(),
            message: e.to_string(),
        })
}

fn json_list(endpoints: &[String]) -> Result<String, NodeError> {
    for e in endpoints {
        if !e.contains('/') {
            return Err(NodeError::Endpoint {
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
) -> Result<zenoh::pubsub::Publisher<'a>, NodeError> {
    session
        .declare_publisher(key.clone())
        .congestion_control(CONGESTION_CONTROL)
        .wait()
        .map_err(|e| NodeError::zenoh(format!("declaring a publisher on {key}"), e))
}

/// Publish `bytes`, naming the key in the error.
pub(crate) fn put(p: &zenoh::pubsub::Publisher<'_>, bytes: Vec<u8>) -> Result<(), NodeError> {
    p.put(bytes)
        .wait()
        .map_err(|e| NodeError::zenoh(format!("publishing on {}", p.key_expr().as_str()), e))
}

/// Publish a [`flexlab_schemas::SessionEvent`] on `events` (a rig's, a bridge's or a
/// controller's `…/events` publisher).
pub(crate) fn put_event(
    events: &zenoh::pubsub::Publisher<'_>,
    index: u64,
    time_ns: u64,
    kind: &str,
    detail: impl Into<String>,
) -> Result<(), NodeError> {
    use prost::Message;
    put(
        events,
        flexlab_schemas::SessionEvent::new(index, time_ns, kind, detail).encode_to_vec(),
    )
}

/// zenoh's error text without the source locations it carries (`at
/// /…/zenoh-…/src/….rs:123.` or a bare `…/src/….rs:123`), and without the repeated
/// `zenoh:` prefix of the transport error.
pub fn clean_zenoh_message(text: &str) -> String {
    let is_location = |w: &str| {
        let w = w.trim_matches(|c: char| matches!(c, '.' | ',' | ')' | '(' | '[' | ']' | ';'));
        w.contains(".rs:") || (w.contains(".rs") && w.contains('/'))
    };
    let words: Vec<&str> = text.split_whitespace().collect();
    let mut kept: Vec<String> = Vec::with_capacity(words.len());
    for (i, w) in words.iter().enumerate() {
        if is_location(w) {
            // Keep the brackets it closes (`…/tcp.rs:61.]`).
            let closing: String = w
                .trim_end_matches('.')
                .chars()
                .rev()
                .take_while(|c| matches!(c, ')' | ']'))
                .collect();
            if let Some(last) = kept.last_mut() {
                last.push_str(&closing);
            }
            continue;
        }
        // "at <location>": the `at` goes with it.
        if *w == "at" && words.get(i + 1).is_some_and(|n| is_location(n)) {
            continue;
        }
        kept.push((*w).to_string());
    }
    let s = kept.join(" ");
    let s = s.strip_prefix("zenoh: ").unwrap_or(&s);
    let s = s.strip_prefix("opening the zenoh session: ").unwrap_or(s);
    s.trim_end_matches([' ', '.', ':']).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zenoh_messages_lose_their_source_locations() {
        // zenoh 1.10's text for a port another process listens on.
        let raw = "zenoh: opening the zenoh session: Can not create a new TCP listener bound \
                   to tcp/127.0.0.1:47123: [127.0.0.1:47123: Address already in use (os error \
                   98) at /root/.cargo/registry/src/index.crates.io-1949cf8c6b5b557f/\
                   zenoh-link-commons-1.10.2/src/tcp.rs:61.] at /root/.cargo/registry/src/\
                   index.crates.io-1949cf8c6b5b557f/zenoh-link-tcp-1.10.2/src/unicast.rs:338.";
        let clean = clean_zenoh_message(raw);
        assert_eq!(
            clean,
            "Can not create a new TCP listener bound to tcp/127.0.0.1:47123: \
             [127.0.0.1:47123: Address already in use (os error 98)]"
        );
        assert_eq!(clean_zenoh_message("plain text."), "plain text");
    }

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
    fn defaults_set_the_block_wait() {
        for role in [Role::Listen, Role::Connect] {
            let cfg = ZenohOptions::default().config(role).unwrap();
            assert_eq!(
                get_i64(&cfg, WAIT_BEFORE_CLOSE_KEY),
                Some(BLOCK_WAIT_BEFORE_CLOSE_US)
            );
        }
        // zenoh's own default is what a file that says nothing gets from zenoh.
        assert_eq!(
            get_i64(&Config::default(), WAIT_BEFORE_CLOSE_KEY),
            Some(ZENOH_DEFAULT_WAIT_BEFORE_CLOSE_US)
        );
    }

    /// A scratch zenoh file with `body`, unique per test.
    fn scratch_file(name: &str, body: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("flexlab-net-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        std::fs::write(&path, body).unwrap();
        path
    }

    fn file_options(path: PathBuf) -> ZenohOptions {
        ZenohOptions {
            config_file: Some(path),
            ..ZenohOptions::default()
        }
    }

    #[test]
    fn a_file_gets_the_block_wait_unless_it_sets_one() {
        let silent = scratch_file("silent.json5", "{ mode: \"peer\" }");
        let cfg = file_options(silent).config(Role::Connect).unwrap();
        assert_eq!(
            get_i64(&cfg, WAIT_BEFORE_CLOSE_KEY),
            Some(BLOCK_WAIT_BEFORE_CLOSE_US)
        );
        for (name, us) in [("five.json5", 5_000_000i64), ("seven.json5", 7_000_000)] {
            let body = format!(
                "{{ transport: {{ link: {{ tx: {{ queue: {{ congestion_control: \
                 {{ block: {{ wait_before_close: {us} }} }} }} }} }} }} }}"
            );
            let cfg = file_options(scratch_file(name, &body))
                .config(Role::Connect)
                .unwrap();
            assert_eq!(get_i64(&cfg, WAIT_BEFORE_CLOSE_KEY), Some(us), "{name}");
        }
    }

    #[test]
    fn a_negative_congestion_wait_is_refused() {
        for (name, section) in [
            ("close.json5", "block: { wait_before_close: -1 }"),
            ("drop.json5", "drop: { wait_before_drop: -5 }"),
        ] {
            let body = format!(
                "{{ transport: {{ link: {{ tx: {{ queue: {{ congestion_control: {{ {section} }} }} }} }} }} }}"
            );
            let e = file_options(scratch_file(name, &body))
                .config(Role::Connect)
                .unwrap_err();
            assert!(matches!(e, NodeError::ConfigFile { .. }), "{e}");
            assert!(e.to_string().contains("negative"), "{e}");
        }
    }

    /// The lab configuration shipped in `config/zenoh/`.
    fn lab_files() -> Vec<PathBuf> {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/zenoh");
        let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "json5"))
            .collect();
        files.sort();
        files
    }

    #[test]
    fn every_lab_file_parses_and_sets_the_congestion_wait() {
        let files = lab_files();
        let names: Vec<String> = files
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["controller.json5", "recorder.json5", "rig.json5"]);
        for path in &files {
            // zenoh's own reader, and the value written in the file itself (not flexlab's
            // fallback for files that do not set it).
            let cfg = Config::from_file(path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
            assert_eq!(
                get_i64(&cfg, WAIT_BEFORE_CLOSE_KEY),
                Some(BLOCK_WAIT_BEFORE_CLOSE_US),
                "{path:?}"
            );
            check_congestion_waits(&cfg).unwrap();
            assert_eq!(cfg.get_json("scouting/multicast/enabled").unwrap(), "false");
            assert_eq!(cfg.get_json("scouting/gossip/enabled").unwrap(), "false");
            let role = if path.ends_with("rig.json5") {
                assert_eq!(cfg.get_json("mode").unwrap(), "\"router\"");
                assert_eq!(cfg.get_json("access_control/enabled").unwrap(), "true");
                assert_eq!(
                    cfg.get_json("access_control/default_permission").unwrap(),
                    "\"deny\""
                );
                assert_ne!(
                    cfg.get_json("transport/auth/usrpwd/dictionary_file")
                        .unwrap(),
                    "null"
                );
                Role::Listen
            } else {
                assert_eq!(cfg.get_json("mode").unwrap(), "\"client\"");
                // Nobody can connect to a recorder or a controller.
                assert_eq!(cfg.get_json("listen/endpoints").unwrap(), "[]");
                assert_ne!(cfg.get_json("transport/auth/usrpwd/user").unwrap(), "null");
                assert_ne!(
                    cfg.get_json("transport/auth/usrpwd/password").unwrap(),
                    "null"
                );
                assert!(cfg.get_json("connect/retry").unwrap().contains("100"));
                Role::Connect
            };
            // Through flexlab's loader too.
            file_options(path.clone()).config(role).unwrap();
        }
    }

    #[test]
    fn bad_endpoint_and_missing_file_are_errors() {
        let o = ZenohOptions::connect_to("localhost");
        assert!(matches!(
            o.config(Role::Connect),
            Err(NodeError::Endpoint { .. })
        ));
        let o = ZenohOptions {
            config_file: Some("/nonexistent/zenoh.json5".into()),
            ..ZenohOptions::default()
        };
        let e = o.config(Role::Connect).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/zenoh.json5"), "{e}");
    }
}
