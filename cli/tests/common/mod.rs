//! Helpers shared by the process-level tests of the `flexlab` command.
#![allow(dead_code)] // each test binary uses its own subset

use std::path::PathBuf;
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

use flexlab_nodes::net::{free_loopback_port, loopback_endpoint};

/// The `flexlab` binary under test, without the caller's `RUST_LOG`.
pub fn flexlab() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_flexlab"));
    c.env_remove("RUST_LOG");
    c
}

/// A loopback zenoh endpoint on a free port, so tests run side by side.
pub fn endpoint() -> String {
    loopback_endpoint(free_loopback_port().expect("a free port"))
}

/// An empty temporary folder for this test binary, process and `name`.
pub fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "flexlab-{}-{}-{name}",
        env!("CARGO_CRATE_NAME"),
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// Wait for `child` at most `limit`; kill it and panic on timeout.
pub fn wait_output(mut child: Child, limit: Duration, what: &str) -> Output {
    let t0 = Instant::now();
    loop {
        if child.try_wait().expect("try_wait").is_some() {
            return child.wait_with_output().expect("output");
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().expect("output");
            panic!(
                "{what} did not finish within {limit:?}; stderr:\n{}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}
