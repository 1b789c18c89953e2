//! Command-line options shared by the zenoh commands (`rig`, `record`).

use std::path::PathBuf;
use std::time::Duration;

use clap::Args;
use flexlab_nodes::{Role, ZenohOptions};

/// zenoh endpoints. By default the rig listens on tcp/127.0.0.1:7447 and every other
/// command connects there (loopback only, no multicast scouting).
#[derive(Debug, Clone, Args)]
pub struct ZenohArgs {
    /// Listen on this zenoh endpoint instead of the default (repeatable), e.g.
    /// tcp/127.0.0.1:7448.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Connect to this zenoh endpoint instead of the default (repeatable), e.g.
    /// tcp/192.168.1.20:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Start from this zenoh JSON5 configuration file instead of flexlab's loopback defaults
    /// (--listen / --connect still apply on top).
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
}

impl ZenohArgs {
    pub fn options(&self) -> ZenohOptions {
        ZenohOptions {
            listen: self.listen.clone(),
            connect: self.connect.clone(),
            config_file: self.zenoh_config.clone(),
        }
    }

    /// Open the zenoh session for `role`; an error names the endpoints and says what is
    /// wrong in words (zenoh's own text, without the source locations it carries).
    pub fn open(&self, role: Role, what: &str) -> anyhow::Result<zenoh::Session> {
        let opts = self.options();
        opts.open(role).map_err(|e| {
            let (listen, connect) = opts.endpoints(role);
            let mut on = Vec::new();
            if let Some(f) = &opts.config_file {
                on.push(format!("the configuration {}", f.display()));
            }
            if !listen.is_empty() {
                on.push(format!("listening on {}", listen.join(", ")));
            }
            if role == Role::Connect || !self.connect.is_empty() {
                on.push(format!("connecting to {}", connect.join(", ")));
            }
            let text = flexlab_nodes::net::clean_zenoh_message(&e.to_string());
            let hint = if text.contains("in use") {
                " (another process already listens there, e.g. a rig started before: stop \
                 it or pick another --listen endpoint)"
            } else if text.contains("not available") || text.contains("Cannot assign") {
                " (not an address of this machine)"
            } else {
                ""
            };
            anyhow::anyhow!(
                "{what}: cannot open the zenoh session ({}): {text}{hint}",
                on.join(", ")
            )
        })
    }
}

/// A humantime duration (`30s`, `1m 30s`, `500ms`); a bare number is seconds.
pub fn parse_duration(s: &str) -> Result<Duration, String> {
    let t = s.trim();
    if let Ok(secs) = t.parse::<f64>() {
        if secs.is_finite() && secs >= 0.0 {
            return Ok(Duration::from_secs_f64(secs));
        }
        return Err(format!("`{s}` is not a duration ≥ 0"));
    }
    humantime::parse_duration(t)
        .map_err(|e| format!("`{s}` is not a duration ({e}); e.g. 30s, 2m, 500ms"))
}

/// The SIGINT / SIGTERM flag the command polls to stop safely (`crate::interrupt`; a
/// second signal ends the process at once).
pub fn stop_flag() -> anyhow::Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    Ok(crate::interrupt::cooperate())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations() {
        assert_eq!(parse_duration("30s").unwrap(), Duration::from_secs(30));
        assert_eq!(parse_duration("1m 30s").unwrap(), Duration::from_secs(90));
        assert_eq!(parse_duration("2.5").unwrap(), Duration::from_millis(2500));
        assert_eq!(parse_duration("250ms").unwrap(), Duration::from_millis(250));
        assert!(parse_duration("soon").is_err());
        assert!(parse_duration("-1").is_err());
    }
}
