//! A real rig described by what a lab knows — nominal actuator values, sample time,
//! current limit, encoder resolution, the chain's size and nominal values, the magnet
//! pitch; no simulator section — and sessions written by the lab's own tools (its
//! configuration in `flexlab.rig`, no drive velocity on the encoder records):
//! `identify`, `replay`, `compare` and `control` work with it; the commands that simulate
//! refuse it with exit 2, naming the missing section.
//!
//! The sessions are the reference `lab` sessions rewritten as such a lab would record
//! them. The drive velocity flexlab derives (docs/method.md §2) is the simulated drive's,
//! bit for bit, so identification gives the committed `params.toml` and the logged
//! estimates still verify.

mod common;
use common::*;

use std::path::{Path, PathBuf};
use std::process::{Output, Stdio};
use std::time::Duration;

use flexlab_recorder::{metadata, SessionInfo, SessionReader, SessionWriter};
use flexlab_schemas::{ActuatorEncoder, Topic};
use prost::Message;

/// What a lab knows of the `lab` rig.
const REAL_RIG: &str = r#"name = "bench-3"
ts = 0.001
kf_nominal = 4.3
mass_nominal = 0.222
g_dist = 50.0
g_reac = 50.0
g_f = 20.0
current_limit = 2.0
encoder_resolution = 1e-6
target = 0.015
magnet_pitch = 0.03

[chain]
masses = [0.15, 0.15, 0.15]
stiffness = [250.0, 250.0, 250.0]
damping = [0.2, 0.2, 0.2]
"#;

fn datasets(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../datasets/lab")
        .join(name)
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// `src` as the lab's recorder would have written it: `rig_toml` as `flexlab.rig`, the
/// encoder records without `velocity`, the other metadata and messages as they were.
fn as_lab_recorded(src: &Path, dst: &Path, rig_toml: &str) {
    as_recorded(src, dst, rig_toml, true)
}

/// [`as_lab_recorded`], without the online pipeline's coefficients unless `pipeline`.
fn as_recorded(src: &Path, dst: &Path, rig_toml: &str, pipeline: bool) {
    let mut r = SessionReader::open(src).expect("open");
    let md = r.all_metadata().expect("metadata");
    let rig_id = md
        .iter()
        .find(|m| m.name == metadata::RIG)
        .and_then(|m| m.metadata.get("rig_id").cloned())
        .expect("rig id");
    let mut info = SessionInfo::new("lab-daq", 0);
    info.rig_id = Some(rig_id.clone());
    info.rig_config_toml = Some(rig_toml.to_string());
    let mut w = SessionWriter::create(dst, info).expect("create");
    for m in &md {
        if m.name == "flexlab.experiment" || (pipeline && m.name == "flexlab.pipeline") {
            w.write_raw_metadata(&m.name, m.metadata.clone())
                .expect("metadata");
        }
    }
    while let Some(m) = r.next_view() {
        let m = m.expect("message");
        let mut payload = m.payload.to_vec();
        if m.topic() == Topic::ActuatorEncoder {
            let mut e = ActuatorEncoder::decode(m.payload).expect("encoder");
            e.velocity = None;
            payload = e.encode_to_vec();
        }
        w.write(
            m.topic(),
            &rig_id,
            m.log_time_ns,
            m.time_ns,
            m.index,
            &payload,
        )
        .expect("write");
    }
    w.finish().expect("finish");
}

fn run(args: &[&str], files: &[&Path]) -> Output {
    let child = flexlab()
        .args(args)
        .args(files)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn flexlab");
    wait_output(child, Duration::from_secs(120), &args.join(" "))
}

#[test]
fn identify_replay_and_compare_run_on_a_real_rigs_sessions() {
    let dir = temp_dir("real-sessions");
    let mut runs = Vec::new();
    for name in [
        "actuator",
        "actuator-cal",
        "rigid-move",
        "excite",
        "regulate",
        "pid",
    ] {
        let dst = dir.join(format!("{name}.mcap"));
        as_lab_recorded(&datasets(&format!("{name}.mcap")), &dst, REAL_RIG);
        runs.push(dst);
    }
    // identify: the committed parameters, from the nominal values and the derived velocity.
    let params = dir.join("params.toml");
    let out = run(
        &["identify", "-o", params.to_str().expect("utf-8")],
        &[&runs[0], &runs[1], &runs[2], &runs[3]],
    );
    let (o, e) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(out.status.code(), Some(0), "identify:\n{o}\n{e}");
    assert!(
        o.contains("note:") && o.contains("encoder records had no `velocity`"),
        "{o}"
    );
    // The committed parameters are identification alone (docs/method.md §7.1); identify also
    // tunes, which sets the command-input tolerance from the current noise it estimates
    // (5σ̂, σ = 2 mA on this rig): checked apart, the rest must agree exactly.
    let body = |t: &str| -> String {
        t.lines()
            .filter(|l| !l.starts_with('#') && !l.starts_with("command_input_tolerance"))
            .collect::<Vec<_>>()
            .join("\n")
    };
    let got = std::fs::read_to_string(&params).expect("params");
    assert_tolerance_from_noise(&got);
    let want = std::fs::read_to_string(datasets("params.toml")).expect("committed params");
    assert_eq!(
        body(&got),
        body(&want),
        "identified from the real rig's sessions"
    );

    // replay: the logged pipeline, the velocity derived, bit for bit.
    let out = run(&["replay", "--verify", "--json"], &[&runs[4]]);
    let (o, e) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(out.status.code(), Some(0), "replay:\n{e}");
    assert!(
        e.contains("5000 samples identical to the log, bit for bit"),
        "{e}"
    );
    assert!(e.contains("5000 encoder records had no `velocity`"), "{e}");
    let v: serde_json::Value = serde_json::from_str(&o).expect("json");
    assert_eq!(v[0]["report"]["summary"]["velocity_derived"], 5000);

    // replay with the identified parameters.
    let out = run(
        &["replay", "--params", params.to_str().expect("utf-8")],
        &[&runs[3]],
    );
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));

    // compare: LQR against PID from the recorded auxiliary encoders.
    let out = run(&["compare", "--check"], &[&runs[4], &runs[5]]);
    let (o, e) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(out.status.code(), Some(0), "compare:\n{o}\n{e}");
    assert!(o.contains("[pass] lqr settling time"), "{o}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A motor without cogging states no magnet pitch: the calibration-mass protocol fits no
/// cogging terms and says so. The `lab` rig's sessions have 0.03 N of cogging, which such a
/// fit leaves unexplained: the mass and kf still land near the truth the simulator used.
#[test]
fn a_rig_without_a_magnet_pitch_is_identified_without_cogging_terms() {
    let no_pitch = REAL_RIG.replace("magnet_pitch = 0.03\n", "");
    let dir = temp_dir("no-pitch");
    let mut runs = Vec::new();
    for name in ["actuator", "actuator-cal", "excite"] {
        let dst = dir.join(format!("{name}.mcap"));
        as_recorded(&datasets(&format!("{name}.mcap")), &dst, &no_pitch, false);
        runs.push(dst);
    }
    let params = dir.join("params.toml");
    let out = run(
        &["identify", "--json", "-o", params.to_str().expect("utf-8")],
        &[&runs[0], &runs[1], &runs[2]],
    );
    let (o, e) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(out.status.code(), Some(0), "identify:\n{o}\n{e}");
    assert!(
        o.contains("states no magnet pitch: no cogging terms are identified"),
        "{o}"
    );
    let got = std::fs::read_to_string(&params).expect("params");
    let p: toml::Value = toml::from_str(&got).expect("params.toml parses");
    let a = &p["actuator"];
    let (mass, kf) = (
        a["mass"].as_float().expect("mass"),
        a["kf"].as_float().expect("kf"),
    );
    // The simulator's truth on `lab` (docs/method.md §1): m = 0.222·1.08, kf = 4.3·0.96.
    let (m_true, kf_true) = (0.222 * 1.08, 4.3 * 0.96);
    eprintln!(
        "no cogging terms: mass {mass} ({:+.4} %), kf {kf} ({:+.4} %)",
        100.0 * (mass / m_true - 1.0),
        100.0 * (kf / kf_true - 1.0)
    );
    assert!((mass / m_true - 1.0).abs() < 0.01, "mass {mass}");
    assert!((kf / kf_true - 1.0).abs() < 0.01, "kf {kf}");
    for key in ["cogging_sin", "cogging_cos"] {
        assert!(
            a.get(key).is_none_or(|v| v.as_float() == Some(0.0)),
            "{key}: {got}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_rig_known_by_its_chain_masses_only_is_identified() {
    let masses_only = REAL_RIG
        .replace("stiffness = [250.0, 250.0, 250.0]\n", "")
        .replace("damping = [0.2, 0.2, 0.2]\n", "");
    let dir = temp_dir("masses-only");
    let mut runs = Vec::new();
    for name in ["actuator", "actuator-cal", "excite"] {
        let dst = dir.join(format!("{name}.mcap"));
        as_recorded(
            &datasets(&format!("{name}.mcap")),
            &dst,
            &masses_only,
            false,
        );
        runs.push(dst);
    }
    let params = dir.join("params.toml");
    let out = run(
        &["identify", "-o", params.to_str().expect("utf-8")],
        &[&runs[0], &runs[1], &runs[2]],
    );
    assert_eq!(
        out.status.code(),
        Some(0),
        "identify: {}",
        text(&out.stderr)
    );
    // The committed parameters are identification alone (docs/method.md §7.1); identify also
    // tunes, which sets the command-input tolerance from the current noise it estimates
    // (5σ̂, σ = 2 mA on this rig): checked apart, the rest must agree exactly.
    let body = |t: &str| -> String {
        t.lines()
            .filter(|l| !l.starts_with('#') && !l.starts_with("command_input_tolerance"))
            .collect::<Vec<_>>()
            .join("\n")
    };
    let got = std::fs::read_to_string(&params).expect("params");
    assert_tolerance_from_noise(&got);
    let want = std::fs::read_to_string(datasets("params.toml")).expect("committed params");
    assert_eq!(body(&got), body(&want));
    // Without logged coefficients there is nothing to design from but --params.
    let out = run(&["replay"], &[&runs[2]]);
    let e = text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{e}");
    assert!(
        e.contains("states no chain stiffness and damping to design from: pass --params"),
        "{e}"
    );
    let out = run(
        &["replay", "--params", params.to_str().expect("utf-8")],
        &[&runs[2]],
    );
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_simulating_commands_refuse_a_real_rig_naming_the_missing_section() {
    let dir = temp_dir("refuse");
    let rig = dir.join("bench.toml");
    std::fs::write(&rig, REAL_RIG).expect("write");
    let rig_s = rig.to_str().expect("utf-8");
    let out_dir = dir.join("demo");
    for args in [
        vec!["rig", "--rig", rig_s, "--lockstep", "--samples", "10"],
        vec!["sim", "--rig", rig_s],
        vec!["sim", "--physics-study", "--rig", rig_s],
        vec![
            "demo",
            "--rig",
            rig_s,
            "--out",
            out_dir.to_str().expect("utf-8"),
        ],
    ] {
        let out = run(&args, &[]);
        let e = text(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {e}");
        assert!(
            e.contains(
                "rig `bench-3` has no simulator section ([truth], current_noise_rms, \
                        substeps, seed)"
            ) && !e.contains("panicked"),
            "{args:?}: {e}"
        );
    }
    assert!(
        !out_dir.join("sessions").exists(),
        "the demo started nothing"
    );
    // What does not simulate takes it: the design, and the printed description.
    let out = run(&["design", "--rig", rig_s, "--print-rig"], &[]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let printed = text(&out.stdout);
    assert!(
        !printed.contains("truth") && printed.contains("magnet_pitch = 0.03"),
        "{printed}"
    );
    let out = run(&["design", "--rig", rig_s, "--json"], &[]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn control_runs_with_a_real_rig_description() {
    let dir = temp_dir("control");
    let rig_file = dir.join("bench.toml");
    std::fs::write(&rig_file, REAL_RIG).expect("write");
    let rec = dir.join("control.mcap");
    let ep = endpoint();
    // The drive is the simulated lab rig; the controller knows only the lab's description.
    let rig = flexlab()
        .args([
            "rig", "--preset", "lab", "--rig-id", "real1", "--listen", &ep,
        ])
        .args([
            "--lockstep",
            "--samples",
            "1000",
            "--wait-subscribers",
            "30s",
            "--quiet",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig");
    let params = datasets("params.toml");
    let ctl = flexlab()
        .args(["control", "--rig-id", "real1", "--connect", &ep])
        .arg("--rig-file")
        .arg(&rig_file)
        .arg("--params")
        .arg(&params)
        .args(["--duration", "1s", "--watchdog", "2s", "--record"])
        .arg(&rec)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("control");
    let c = wait_output(ctl, Duration::from_secs(60), "flexlab control");
    let r = wait_output(rig, Duration::from_secs(20), "flexlab rig");
    assert_eq!(c.status.code(), Some(0), "control: {}", text(&c.stderr));
    assert_eq!(r.status.code(), Some(0), "rig: {}", text(&r.stderr));
    // The record carries the lab's description, and replays bit for bit.
    let s = flexlab_recorder::read_session(&rec).expect("record");
    assert_eq!(s.rig_config(), Some(REAL_RIG));
    let out = run(&["replay", "--verify"], &[&rec]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    // A description that does not match the rig is refused before the loop.
    let bad = dir.join("other.toml");
    std::fs::write(&bad, REAL_RIG.replace("ts = 0.001", "ts = 0.002")).expect("write");
    let ep = endpoint();
    let mut rig = flexlab()
        .args([
            "rig", "--preset", "lab", "--rig-id", "real2", "--listen", &ep,
        ])
        .args([
            "--lockstep",
            "--samples",
            "100",
            "--wait-subscribers",
            "10s",
            "--quiet",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig");
    let ctl = flexlab()
        .args([
            "control",
            "--rig-id",
            "real2",
            "--connect",
            &ep,
            "--rig-file",
        ])
        .arg(&bad)
        .arg("--params")
        .arg(&params)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("control");
    let c = wait_output(ctl, Duration::from_secs(60), "flexlab control");
    let e = text(&c.stderr);
    assert_eq!(c.status.code(), Some(2), "{e}");
    assert!(e.contains("--rig: ts = 0.002 s"), "{e}");
    // The rig would wait for a controller: this test's own child, ended by its id.
    let _ = rig.kill();
    let _ = rig.wait();
    let _ = std::fs::remove_dir_all(&dir);
}

/// The tuned command-input tolerance: five times the 2 mA current noise, within 5 %.
fn assert_tolerance_from_noise(params: &str) {
    let tol: f64 = params
        .lines()
        .find_map(|l| l.strip_prefix("command_input_tolerance = "))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("no command_input_tolerance in\n{params}"));
    assert!((tol / 0.01 - 1.0).abs() < 0.05, "{tol}");
}
