//! Command-line options shared by the zenoh commands (`rig`, `record`).

use std::path::PathBuf;
use std::time::Duration;

use clap::Args;
use flexlab_transport::ZenohOptions;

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

/// Install SIGINT / SIGTERM handlers that set the returned flag.
pub fn stop_flag() -> anyhow::Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || {
        if s.swap(true, Ordering::SeqCst) {
            // Second signal: give up at once.
            std::process::exit(130);
        }
    })
    .map_err(|e| anyhow::anyhow!("installing the SIGINT/SIGTERM handler: {e}"))?;
    Ok(stop)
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
