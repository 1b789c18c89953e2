//! A session written from `docs/session-format.md` alone, by `tests/interop/write_session.py`
//! with the official Python `mcap` and `mcap-protobuf-support` packages only: `inspect`
//! reads it complete, `replay` replays and judges it (the rig's nominal description, the
//! velocity derived from the encoder).
//!
//! Runs when `FLEXLAB_INTEROP_PYTHON` (or `FLEXLAB_RERUN_PYTHON`, which `.ci/run` sets to
//! its venv's python) names a Python with `tests/interop/requirements.txt`; otherwise it
//! says so and passes.

mod common;
use common::*;

use std::path::Path;

#[test]
fn a_session_written_by_the_official_python_packages_replays() {
    let Some(python) = std::env::var_os("FLEXLAB_INTEROP_PYTHON")
        .or_else(|| std::env::var_os("FLEXLAB_RERUN_PYTHON"))
    else {
        eprintln!(
            "FLEXLAB_INTEROP_PYTHON / FLEXLAB_RERUN_PYTHON not set: the Python-written session \
             is not checked (.ci/run sets it)"
        );
        return;
    };
    let dir = temp_dir("python");
    let file = dir.join("py.mcap");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/interop/write_session.py");
    let out = std::process::Command::new(&python)
        .arg(&script)
        .arg(&file)
        .args(["--samples", "2000"])
        .output()
        .expect("running python");
    assert!(
        out.status.success(),
        "write_session.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );

    let out = flexlab()
        .arg("inspect")
        .arg(&file)
        .output()
        .expect("inspect");
    let o = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{o}");
    assert!(o.contains("complete: yes"), "{o}");
    assert!(
        o.lines()
            .any(|l| l.starts_with("flexlab/py-bench/actuator/encoder")
                && l.contains("flexlab.ActuatorEncoder")
                && l.contains(" 2000 ")),
        "{o}"
    );

    let out = flexlab()
        .args(["replay", "--json"])
        .arg(&file)
        .output()
        .expect("replay");
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{e}");
    assert!(e.contains("a real rig's nominal values"), "{e}");
    assert!(e.contains("2000 encoder records had no `velocity`"), "{e}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let r = &v[0]["report"];
    assert_eq!(r["experiment"], "regulate");
    assert_eq!(r["params_source"], "RigConfiguration");
    assert_eq!(r["summary"]["frames"], 2000);
    assert_eq!(r["summary"]["velocity_derived"], 2000);
    assert_eq!(r["gaps"].as_array().map(Vec::len), Some(0), "{r}");
    assert_eq!(r["undecodable"], 0);
    // The chain is judged against the auxiliary encoders the script recorded.
    let masses = r["summary"]["masses"].as_array().expect("masses");
    assert_eq!(masses.len(), 3);
    assert!(
        masses.iter().all(|m| m["samples"].as_u64() >= Some(500)),
        "{r}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
