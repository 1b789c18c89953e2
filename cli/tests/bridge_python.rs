//! The Python reference bridges (`bridges/python/`, `eclipse-zenoh` + `protobuf`) against
//! the flexlab commands, as separate processes over loopback zenoh:
//!
//! (a) the Python rig bridge (`rig_bridge.py --lockstep`) ↔ `flexlab control` +
//!     `flexlab record`: the controller completes, its log verifies bit for bit
//!     (`flexlab replay --verify`), the recorder has every sample, the session replays;
//! (b) `flexlab rig --lockstep --wait-for recorder,controller/ctl` ↔ the Python
//!     controller (`controller.py`) + `flexlab record`: the rig starts only once the named
//!     controller is present, gets a command for every sample, the session replays.
//!
//! They run when `FLEXLAB_PYTHON` (or `FLEXLAB_RERUN_PYTHON`, which `.ci/run` sets to its
//! venv) names a Python with `eclipse-zenoh` and `protobuf` (tests/interop/requirements.txt),
//! and are skipped with a note otherwise.

mod common;
use common::*;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::Mutex;
use std::time::Duration;

use flexlab_recorder::read_session;
use flexlab_schemas::Topic;

static SERIAL: Mutex<()> = Mutex::new(());

/// The Python to run the bridges with, or `None` (the test is skipped, with a note).
fn python() -> Option<PathBuf> {
    let p = std::env::var_os("FLEXLAB_PYTHON").or_else(|| std::env::var_os("FLEXLAB_RERUN_PYTHON"));
    let Some(p) = p else {
        eprintln!(
            "note: skipped: set FLEXLAB_PYTHON to a Python with eclipse-zenoh and protobuf \
             (tests/interop/requirements.txt) to run the Python bridges"
        );
        return None;
    };
    let p = PathBuf::from(p);
    let check = Command::new(&p)
        .args(["-c", "import zenoh, google.protobuf"])
        .output()
        .expect("running the Python named by FLEXLAB_PYTHON");
    assert!(
        check.status.success(),
        "{} cannot import zenoh and protobuf (pip install -r tests/interop/requirements.txt): {}",
        p.display(),
        String::from_utf8_lossy(&check.stderr)
    );
    Some(p)
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../bridges/python")
        .join(name)
}

fn spawn(mut c: Command) -> Child {
    c.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning")
}

fn text(out: &Output) -> String {
    format!(
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn json(out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or("");
    serde_json::from_str(last).unwrap_or_else(|e| panic!("not JSON ({e}): {}", text(out)))
}

/// Every sample channel of the file holds indexes `0..n`, once each.
fn assert_samples(path: &Path, n: u64) {
    let file = read_session(path).expect("the session reads back");
    for topic in [
        Topic::ActuatorCurrent,
        Topic::ActuatorEncoder,
        Topic::AuxEncoders,
    ] {
        let idx: Vec<u64> = file.messages_on(topic).map(|m| m.index).collect();
        assert_eq!(
            idx,
            (0..n).collect::<Vec<_>>(),
            "{topic:?} in {}",
            path.display()
        );
    }
}

fn replay(args: &[&str]) -> Output {
    flexlab().arg("replay").args(args).output().expect("replay")
}

#[test]
fn python_rig_bridge_with_flexlab_control_and_record() {
    let Some(py) = python() else { return };
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = temp_dir("py-rig");
    let ep = endpoint();
    let rig_toml = dir.join("rig.toml");
    let printed = flexlab()
        .args(["design", "--preset", "lab", "--simulator"])
        .output()
        .unwrap();
    std::fs::write(&rig_toml, &printed.stdout).unwrap();
    let (rec, ctl) = (dir.join("rec.mcap"), dir.join("ctl.mcap"));
    let (rec_s, ctl_s) = (rec.display().to_string(), ctl.display().to_string());

    let mut c = Command::new(&py);
    c.arg(script("rig_bridge.py")).args([
        "--rig-toml",
        &rig_toml.display().to_string(),
        "--rig-id",
        "pyr",
        "--listen",
        &ep,
        "--samples",
        "1500",
        "--lockstep",
        "--wait-for",
        "recorder,controller",
    ]);
    let rig = spawn(c);
    let mut c = flexlab();
    c.args([
        "record",
        "--rig-id",
        "pyr",
        "--connect",
        &ep,
        "--out",
        &rec_s,
        "--force",
        "--until-stop",
        "--quiet",
    ]);
    let recorder = spawn(c);
    let mut c = flexlab();
    c.args([
        "control",
        "--rig-id",
        "pyr",
        "--connect",
        &ep,
        "--duration",
        "1.5s",
        "--watchdog",
        "2s",
        "--record",
        &ctl_s,
        "--json",
    ]);
    let control = spawn(c);

    let rig = wait_output(rig, Duration::from_secs(90), "rig_bridge.py");
    let control = wait_output(control, Duration::from_secs(30), "flexlab control");
    let recorder = wait_output(recorder, Duration::from_secs(30), "flexlab record");
    assert!(rig.status.success(), "{}", text(&rig));
    let r = json(&rig);
    assert!(r["commands"]["applied"].as_u64().unwrap() >= 1500, "{r}");
    assert_eq!(r["lockstep_timeouts"], 0, "{r}");
    assert_eq!(control.status.code(), Some(0), "{}", text(&control));
    // Recorder: every sample (a controller message sent before the recorder and the
    // controller linked through the rig's gossip can be missing: exit 0 or 1).
    assert!(
        matches!(recorder.status.code(), Some(0 | 1)),
        "{}",
        text(&recorder)
    );
    assert_samples(&rec, 1500);
    let v = replay(&[&ctl_s, "--verify", "--quiet"]);
    assert_eq!(v.status.code(), Some(0), "{}", text(&v));
    let v = replay(&[&rec_s, "--quiet"]);
    assert_eq!(v.status.code(), Some(0), "{}", text(&v));
}

#[test]
fn flexlab_rig_with_the_python_controller_and_record() {
    let Some(py) = python() else { return };
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = temp_dir("py-ctl");
    let ep = endpoint();
    let rec = dir.join("rec.mcap");
    let rec_s = rec.display().to_string();

    let mut c = flexlab();
    c.args([
        "rig",
        "--rig-id",
        "pyc",
        "--listen",
        &ep,
        "--lockstep",
        "--samples",
        "1500",
        "--wait-for",
        "recorder,controller/ctl",
        "--json",
    ]);
    let rig = spawn(c);
    let mut c = flexlab();
    c.args([
        "record",
        "--rig-id",
        "pyc",
        "--connect",
        &ep,
        "--out",
        &rec_s,
        "--force",
        "--until-stop",
        "--quiet",
    ]);
    let recorder = spawn(c);
    let mut c = Command::new(&py);
    c.arg(script("controller.py")).args([
        "--rig-id",
        "pyc",
        "--connect",
        &ep,
        "--name",
        "ctl",
        "--samples",
        "1500",
    ]);
    let controller = spawn(c);

    let rig = wait_output(rig, Duration::from_secs(60), "flexlab rig");
    let controller = wait_output(controller, Duration::from_secs(30), "controller.py");
    let recorder = wait_output(recorder, Duration::from_secs(30), "flexlab record");
    assert_eq!(rig.status.code(), Some(0), "{}", text(&rig));
    let r: serde_json::Value = serde_json::from_slice(&rig.stdout).unwrap();
    assert_eq!(r["lockstep_timeouts"], 0, "{r}");
    assert!(r["commands_applied"].as_u64().unwrap() >= 1500, "{r}");
    assert_eq!(r["rejected_commands"]["total"], 0, "{r}");
    assert!(controller.status.success(), "{}", text(&controller));
    assert_eq!(json(&controller)["steps"], 1500);
    assert!(
        matches!(recorder.status.code(), Some(0 | 1)),
        "{}",
        text(&recorder)
    );
    assert_samples(&rec, 1500);
    let v = replay(&[&rec_s, "--quiet"]);
    assert_eq!(v.status.code(), Some(0), "{}", text(&v));
}
