//! `flexlab record --view` over loopback: a rig (`--fast`, so the recorder is loaded),
//! the recorder streaming to a Rerun gRPC server on a free port, and what each end got.
//!
//! - With the Rerun CLI of the matching version (`FLEXLAB_RERUN_BIN`, set by CI): the
//!   server saves what it receives (`rerun --save`); Rerun's own `rerun rrd print` counts
//!   the rows of every entity of that file and of the `.rrd` written beside the stream, and
//!   each equals what the recorder reports it sent for that channel; the decimation is
//!   exact (a 3000-sample run at 1 kHz shown at 250 Hz: 750 per channel, minus any the
//!   viewer could not take, counted as dropped); and the session file has every sample.
//! - `flexlab view` of another rig into the same server: the same accounting, nothing recorded.
//! - Always: against a port where nothing listens, the recording still has every sample,
//!   and the report says the viewer did not take the data.
//! - `flexlab replay --view-url`: the server receives exactly the rows of the `.rrd` the
//!   replay writes; without a server the replay's figures are the same, the rows counted
//!   as left out.

mod common;
use common::*;

use std::collections::BTreeMap;
use std::net::TcpStream;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use flexlab_nodes::net::free_loopback_port;
use flexlab_recorder::read_session;
use flexlab_schemas::Topic;

const N: u64 = 3000;

/// The rig's sample channels and the entities each is shown as.
const CHANNELS: [(Topic, &[&str]); 4] = [
    (Topic::ActuatorCurrent, &["actuator/current"]),
    (
        Topic::ActuatorEncoder,
        &["actuator/position", "actuator/velocity"],
    ),
    (
        Topic::AuxEncoders,
        &[
            "mass1/position/truth",
            "mass2/position/truth",
            "mass3/position/truth",
        ],
    ),
    (
        Topic::CommandCurrent,
        &["actuator/command", "actuator/saturated"],
    ),
];

/// Record rig `rig` (N samples, `--fast`) with `view_args`; the recorder's JSON report.
fn record_with_view(rig: &str, dir: &Path, view_args: &[&str]) -> serde_json::Value {
    let ep = endpoint();
    let out = dir.join("session.mcap");
    let rec = flexlab()
        .args([
            "record",
            "--rig-id",
            rig,
            "--json",
            "--quiet",
            "--until-stop",
        ])
        .args(["--connect", &ep, "--out"])
        .arg(&out)
        .args(view_args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning flexlab record");
    let rig_out = flexlab()
        .args(["rig", "--preset", "lab", "--rig-id", rig, "--listen", &ep])
        .args(["--fast", "--excite", "multisine", "--quiet"])
        .args(["--samples", &N.to_string(), "--wait-subscribers", "30s"])
        .output()
        .expect("running flexlab rig");
    assert!(
        rig_out.status.success(),
        "rig: {}",
        String::from_utf8_lossy(&rig_out.stderr)
    );
    let o = wait_output(rec, Duration::from_secs(120), "recorder");
    assert!(
        o.status.success(),
        "recorder ({:?}):\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    // The recording lost nothing, view or not.
    let s = read_session(&out).expect("reading the session");
    assert!(s.finished);
    for (topic, _) in CHANNELS {
        let ix: Vec<u64> = s.messages_on(topic).map(|m| m.index).collect();
        assert_eq!(ix, (0..N).collect::<Vec<_>>(), "{topic}: every sample");
    }
    serde_json::from_slice(&o.stdout).expect("the report is JSON")
}

/// The view report's entry of `rig`'s `topic`.
fn channel<'a>(report: &'a serde_json::Value, rig: &str, topic: Topic) -> &'a serde_json::Value {
    let key = topic.key(rig);
    report["view"]["channels"]
        .as_array()
        .expect("view channels")
        .iter()
        .find(|c| c["key"] == key.as_str())
        .unwrap_or_else(|| panic!("no view channel {key}: {}", report["view"]))
}

/// Rows per entity of the data chunks (scalars and text) of an `.rrd`, by `rerun rrd print`.
fn rrd_rows(rerun: &Path, rrd: &Path) -> BTreeMap<String, u64> {
    let o = Command::new(rerun)
        .args(["rrd", "print"])
        .arg(rrd)
        .output()
        .expect("running rerun rrd print");
    assert!(
        o.status.success(),
        "rerun rrd print {}: {}",
        rrd.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    let mut rows = BTreeMap::new();
    // `Chunk(…) with 12 rows (1.4 KiB) - /v1/actuator/current - data columns: [/…@Scalars:scalars]`
    for line in String::from_utf8_lossy(&o.stdout).lines() {
        if !line.starts_with("Chunk(")
            || !(line.contains("Scalars:scalars") || line.contains("TextLog:text"))
        {
            continue;
        }
        let n: u64 = line
            .split(" with ")
            .nth(1)
            .and_then(|r| r.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no row count in {line:?}"));
        let entity = line
            .split(" - ")
            .nth(1)
            .unwrap_or_else(|| panic!("no entity in {line:?}"))
            .to_string();
        *rows.entry(entity).or_insert(0) += n;
    }
    rows
}

/// A Rerun gRPC server on a free loopback port, saving what it receives to `save`, in its
/// own process group (the `rerun` of the Python package is a wrapper around the real
/// binary); its URL once it listens.
fn rerun_server(rerun: &Path, save: &Path) -> (std::process::Child, String) {
    let port = free_loopback_port().expect("a free port");
    let server = Command::new(rerun)
        .args(["--bind", "127.0.0.1", "--port", &port.to_string(), "--save"])
        .arg(save)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .process_group(0)
        .spawn()
        .expect("spawning the Rerun server");
    let t0 = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the Rerun server did not listen on {port}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    (server, format!("rerun+http://127.0.0.1:{port}/proxy"))
}

/// The server has all that was flushed to it; SIGTERM makes it close its file.
fn stop_server(server: &mut std::process::Child) {
    let st = Command::new("kill")
        .args(["-TERM", "--", &format!("-{}", server.id())])
        .status()
        .expect("kill");
    assert!(st.success());
    let _ = server.wait();
}

fn dataset(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../datasets/lab")
        .join(name)
}

/// `flexlab replay --view-url`: the viewer receives, entity by entity, exactly the rows of
/// the `.rrd` the same replay writes into `--out`, and the figures are the replay's
/// without the view.
#[test]
fn replay_shows_every_replayed_row_in_the_viewer() {
    let Some(rerun) = std::env::var_os("FLEXLAB_RERUN_BIN") else {
        eprintln!("FLEXLAB_RERUN_BIN not set: replay --view is not checked against a Rerun server");
        return;
    };
    let rerun = Path::new(&rerun).to_path_buf();
    let dir = temp_dir("replay-view");
    let got = dir.join("received.rrd");
    let (mut server, url) = rerun_server(&rerun, &got);
    let session = dataset("validate.mcap");
    let out = dir.join("out");
    let o = flexlab()
        .args(["replay", "--json", "--view-url", &url, "--out"])
        .arg(&out)
        .arg(&session)
        .output()
        .expect("flexlab replay");
    stop_server(&mut server);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let view = &v[0]["view"];
    assert!(view["error"].is_null(), "{view}");
    assert_eq!(view["rows"], 8000, "{view}");
    assert_eq!(view["sent"], 8000, "{view}");
    assert_eq!(view["dropped"], 0, "{view}");
    let received = rrd_rows(&rerun, &got);
    let written = rrd_rows(&rerun, &out.join("validate.rrd"));
    assert_eq!(received, written, "the viewer's rows against the .rrd's");
    assert_eq!(received.get("/actuator/current"), Some(&8000));
    assert_eq!(received.get("/mass3/position/error"), Some(&8000));
    // The same figures without the view.
    let plain = flexlab()
        .args(["replay", "--json"])
        .arg(&session)
        .output()
        .expect("flexlab replay");
    let p: serde_json::Value = serde_json::from_slice(&plain.stdout).expect("JSON");
    assert_eq!(p[0]["report"], v[0]["report"]);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A viewer that is not there costs a replay nothing but its view, counted.
#[test]
fn a_replay_without_its_viewer_still_replays_and_counts_the_rows() {
    let port = free_loopback_port().expect("a free port");
    let url = format!("rerun+http://127.0.0.1:{port}/proxy");
    let session = dataset("validate.mcap");
    let o = flexlab()
        .args(["replay", "--json", "--view-url", &url])
        .arg(&session)
        .output()
        .expect("flexlab replay");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{e}");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let view = &v[0]["view"];
    assert_eq!(view["rows"], 8000, "{view}");
    let (sent, dropped) = (
        view["sent"].as_u64().unwrap(),
        view["dropped"].as_u64().unwrap(),
    );
    assert_eq!(sent + dropped, 8000, "{view}");
    assert!(!view["error"].is_null(), "{view}");
    assert!(
        e.contains("warning:") && e.contains("the live view at"),
        "{e}"
    );
    let plain = flexlab()
        .args(["replay", "--json"])
        .arg(&session)
        .output()
        .expect("flexlab replay");
    let p: serde_json::Value = serde_json::from_slice(&plain.stdout).expect("JSON");
    assert_eq!(p[0]["report"], v[0]["report"]);
}

#[test]
fn the_viewer_gets_every_channel_and_the_recording_every_sample() {
    let Some(rerun) = std::env::var_os("FLEXLAB_RERUN_BIN") else {
        eprintln!("FLEXLAB_RERUN_BIN not set: the live view is not checked against a Rerun server");
        return;
    };
    let rerun = Path::new(&rerun).to_path_buf();
    let dir = temp_dir("viewer");
    let got = dir.join("received.rrd");
    let (mut server, url) = rerun_server(&rerun, &got);
    let beside = dir.join("beside.rrd");
    let beside_arg = beside.display().to_string();
    let report = record_with_view("v1", &dir, &["--view-url", &url, "--view-rrd", &beside_arg]);
    // `flexlab view` (nothing recorded) of another rig into the same server.
    let ep = endpoint();
    let viewer = flexlab()
        .args([
            "view",
            "--rig-id",
            "v3",
            "--json",
            "--until-stop",
            "--connect",
            &ep,
        ])
        .args(["--view-url", &url])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning flexlab view");
    let rig_out = flexlab()
        .args(["rig", "--preset", "lab", "--rig-id", "v3", "--listen", &ep])
        .args(["--fast", "--excite", "multisine", "--quiet"])
        .args(["--samples", &N.to_string(), "--wait-subscribers", "30s"])
        .output()
        .expect("running flexlab rig");
    assert!(rig_out.status.success(), "rig v3");
    let o = wait_output(viewer, Duration::from_secs(120), "flexlab view");
    assert!(
        o.status.success(),
        "flexlab view ({:?}):\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    let only_view: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    stop_server(&mut server);

    assert!(
        report["view"]["error"].is_null(),
        "view error: {}",
        report["view"]["error"]
    );
    let shown = N.div_ceil(4);
    let received = rrd_rows(&rerun, &got);
    let saved = rrd_rows(&rerun, &beside);
    for (topic, entities) in CHANNELS {
        let c = channel(&report, "v1", topic);
        let (offered, decimated, dropped, sent) = (
            c["offered"].as_u64().unwrap(),
            c["decimated"].as_u64().unwrap(),
            c["dropped"].as_u64().unwrap(),
            c["sent"].as_u64().unwrap(),
        );
        assert_eq!(offered, N, "{topic}");
        assert_eq!(decimated, N - shown, "{topic}: every 4th sample shown");
        assert_eq!(
            sent + dropped,
            shown,
            "{topic}: every shown sample accounted for"
        );
        assert!(sent > 0, "{topic}");
        for e in entities {
            let path = format!("/v1/{e}");
            assert_eq!(received.get(&path), Some(&sent), "{path} at the viewer");
            assert_eq!(saved.get(&path), Some(&sent), "{path} in the .rrd beside");
        }
    }
    // The view alone: every sample offered, every shown one accounted for and received.
    let wrapped = serde_json::json!({ "view": only_view });
    assert!(wrapped["view"]["error"].is_null(), "{}", wrapped["view"]);
    for (topic, entities) in CHANNELS {
        let c = channel(&wrapped, "v3", topic);
        assert_eq!(c["offered"], N, "{topic}");
        let (dropped, sent) = (c["dropped"].as_u64().unwrap(), c["sent"].as_u64().unwrap());
        assert_eq!(sent + dropped, shown, "{topic}");
        for e in entities {
            let path = format!("/v3/{e}");
            assert_eq!(received.get(&path), Some(&sent), "{path} at the viewer");
        }
    }
    let events = channel(&report, "v1", Topic::Events);
    assert_eq!(received.get("/v1/events").copied(), events["sent"].as_u64());
    let of = |rig: &str| {
        received
            .keys()
            .filter(|k| k.starts_with(&format!("/{rig}/")))
            .count()
    };
    assert_eq!((of("v1"), of("v3")), (9, 9), "{received:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_viewer_that_is_not_there_costs_the_recording_nothing() {
    let dir = temp_dir("absent");
    // A port nobody listens on.
    let port = free_loopback_port().expect("a free port");
    let url = format!("rerun+http://127.0.0.1:{port}/proxy");
    let report = record_with_view("v2", &dir, &["--view-url", &url]);
    let e = report["view"]["error"].as_str().unwrap_or_default();
    assert!(
        !e.is_empty(),
        "the missing viewer is reported: {}",
        report["view"]
    );
    for (topic, _) in CHANNELS {
        let c = channel(&report, "v2", topic);
        assert_eq!(c["offered"], N, "{topic}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
