//! LQR position control of a rigid axis (docs/method.md §10) over loopback zenoh: `flexlab
//! rig` simulates `config/rigs/lab-rigid.toml` (`lab`'s mover without its chain) in
//! lockstep, `flexlab control` runs the `n = 0` pipeline on it (the `encoder` observer on
//! `[x0, v0]`, the LQR of the mover's position) and records; the mover ends at the target
//! within the encoder's resolution and a few µm, the record replays bit for bit, and replay
//! judges the rigid axis's observer against the encoder.

mod common;
use common::*;

use std::path::Path;
use std::process::Stdio;
use std::time::Duration;

use flexlab_recorder::read_session;
use flexlab_schemas::ActuatorEncoder;

/// `config/rigs/lab-rigid.toml`: `lab`'s mover without its chain.
fn lab_rigid() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/rigs/lab-rigid.toml")
}

/// `flexlab rig` simulating [`lab_rigid`] in lockstep as `rig_id`, listening on `ep`, with
/// `args` (its output piped).
fn lockstep_rigid_rig(rig_id: &str, ep: &str, args: &[&str]) -> std::process::Child {
    flexlab()
        .args(["rig", "--rig"])
        .arg(lab_rigid())
        .args([
            "--rig-id",
            rig_id,
            "--listen",
            ep,
            "--lockstep",
            "--wait-subscribers",
        ])
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning flexlab rig")
}

#[test]
fn a_rigid_axis_is_controlled_to_its_target_and_replays_bit_for_bit() {
    let dir = temp_dir("control-rigid");
    let rec = dir.join("rigid.mcap");
    let ep = endpoint();
    let rig = lockstep_rigid_rig("rigid1", &ep, &["--json", "--samples", "2500"]);
    let ctl = flexlab()
        .args([
            "control",
            "--rig-id",
            "rigid1",
            "--connect",
            &ep,
            "--json",
            "--duration",
            "2.5s",
            "--watchdog",
            "2s",
            "--record",
        ])
        .arg(&rec)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning flexlab control");
    let c = wait_output(ctl, Duration::from_secs(120), "flexlab control");
    let r = wait_output(rig, Duration::from_secs(30), "flexlab rig");
    assert!(
        c.status.success(),
        "control: {}",
        String::from_utf8_lossy(&c.stderr)
    );
    assert!(
        r.status.success(),
        "rig: {}",
        String::from_utf8_lossy(&r.stderr)
    );
    let cj: serde_json::Value = serde_json::from_slice(&c.stdout).expect("control --json");
    assert_eq!(cj["steps"], 2500);
    assert_eq!(cj["saturated"], 0);
    let peak = cj["peak_command"].as_f64().expect("peak command");
    assert!(peak > 0.1 && peak < 2.0, "peak {peak} A");

    // The mover at the target (15 mm): the encoder over the last second.
    let s = read_session(&rec).expect("the record");
    let enc: Vec<ActuatorEncoder> = s.decode_all().expect("encoder records");
    let tail: Vec<f64> = enc
        .iter()
        .filter(|e| e.index >= 1500)
        .filter_map(|e| e.position)
        .collect();
    assert_eq!(tail.len(), 1000);
    let mean = tail.iter().sum::<f64>() / tail.len() as f64;
    assert!((mean - 0.015).abs() < 3e-6, "mean position {mean} m");
    let worst = tail.iter().map(|x| (x - 0.015).abs()).fold(0.0, f64::max);
    assert!(
        worst <= 5e-6,
        "largest |x0 − r| over the last second {worst} m"
    );

    // Bit-exact replay, and the rigid axis's figures against the encoder.
    let v = flexlab()
        .args(["replay", "--verify", "--json"])
        .arg(&rec)
        .output()
        .expect("flexlab replay");
    assert!(
        v.status.success(),
        "replay --verify: {}",
        String::from_utf8_lossy(&v.stderr)
    );
    let err = String::from_utf8_lossy(&v.stderr);
    assert!(
        err.contains("2500 samples identical to the log, bit for bit"),
        "{err}"
    );
    let j: serde_json::Value = serde_json::from_slice(&v.stdout).expect("replay --json");
    let a = &j[0]["report"]["summary"]["rigid_axis"];
    assert_eq!(a["samples"].as_u64(), Some(1500), "{a}");
    let rms_nu = a["rms_innovation"].as_f64().expect("innovation");
    // The encoder's 1 µm step: quantisation alone is 0.29 µm RMS on a moving mover; at rest
    // the reading sits on one step, so the prediction error is below it.
    assert!(rms_nu > 0.0 && rms_nu < 1e-6, "RMS innovation {rms_nu} m");
}

/// `flexlab sim --seeds` on a rigid axis: the rigid axis's method on each seed, every
/// figure judged on every seed (`--check`), the actuator's coverage; the physics study runs
/// the same method under every option that applies to an axis without links.
#[test]
fn seeds_and_the_physics_study_run_the_rigid_axis_method() {
    let rig = lab_rigid();
    let rig = rig.to_str().expect("utf-8");
    let out = flexlab()
        .args(["sim", "--rig", rig, "--seeds", "3", "--check"])
        .output()
        .expect("flexlab sim");
    let o = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{o}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for figure in [
        "| actuator mass error % | ≤ 0.1 |",
        "| LQR settling time (2 %) s | ≤ 0.6 |",
        "| LQR residual RMS, last second, µm | ≤ 5 |",
    ] {
        let line = o
            .lines()
            .find(|l| l.starts_with(figure))
            .unwrap_or_else(|| panic!("{figure}: {o}"));
        assert!(line.ends_with("| 3/3 |"), "{line}");
    }
    assert!(
        o.contains("| lqr | 3/3 |") && o.contains("| mass | +"),
        "{o}"
    );
    let out = flexlab()
        .args(["sim", "--rig", rig, "--physics-study", "--seeds", "2"])
        .output()
        .expect("flexlab sim");
    let o = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for option in [
        "## Stribeck friction",
        "## Current loop of finite bandwidth",
        "## Transport delay of the command",
        "## Compliant motor mount",
    ] {
        assert!(o.contains(option), "{option}: {o}");
    }
    // No links, no hardening springs; no chain figures.
    assert!(
        !o.contains("Hardening springs") && !o.contains("chain fit"),
        "{o}"
    );
    // The baseline rig meets the rigid axis's targets on both seeds.
    let baseline = o
        .lines()
        .find(|l| l.starts_with("| LQR residual RMS, last second, µm | ≤ 5 |"))
        .expect("the residual row");
    assert!(baseline.contains("(2/2)"), "{baseline}");
}

/// One experiment on the lockstep rigid rig `rig_id` (its `rig_args`), logged to `out`.
fn rigid_experiment(rig_id: &str, rig_args: &[&str], experiment: &[&str], out: &Path) {
    let ep = endpoint();
    let rig = lockstep_rigid_rig(rig_id, &ep, &[&["--quiet"][..], rig_args].concat());
    let exp = flexlab()
        .arg("experiment")
        .args(experiment)
        .args(["--rig-id", rig_id, "--connect", &ep, "--out"])
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning flexlab experiment");
    let e = wait_output(exp, Duration::from_secs(120), "flexlab experiment");
    let r = wait_output(rig, Duration::from_secs(30), "flexlab rig");
    assert!(
        e.status.success(),
        "{experiment:?}: {}",
        String::from_utf8_lossy(&e.stderr)
    );
    assert!(
        r.status.success(),
        "rig: {}",
        String::from_utf8_lossy(&r.stderr)
    );
}

/// The calibration-mass protocol on a rigid axis, as a lab runs it over zenoh: two
/// actuator experiments, `identify` (no chain to identify, no `excite` run needed, said in
/// the notes), `experiment regulate --params` with what it identified, the log replayed bit
/// for bit, and `compare --check` judging the LQR on the mover (its own encoder).
#[test]
fn a_rigid_axis_is_identified_and_regulated_from_its_own_experiments() {
    let dir = temp_dir("rigid-experiments");
    let (a, b, reg) = (
        dir.join("actuator.mcap"),
        dir.join("actuator-cal.mcap"),
        dir.join("regulate.mcap"),
    );
    rigid_experiment(
        "re1",
        &["--detached", "--samples", "8000"],
        &["actuator"],
        &a,
    );
    rigid_experiment(
        "re2",
        &["--detached", "--cal-mass", "0.1", "--samples", "8000"],
        &["actuator", "--cal-mass", "0.1"],
        &b,
    );
    let params = dir.join("params.toml");
    let out = flexlab()
        .arg("identify")
        .args([&a, &b])
        .arg("-o")
        .arg(&params)
        .output()
        .expect("flexlab identify");
    let o = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "identify: {o}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(o.contains("has no chain (a rigid axis)"), "{o}");
    let p = params.to_str().expect("utf-8");
    rigid_experiment(
        "re3",
        &["--samples", "5000"],
        &["regulate", "--params", p],
        &reg,
    );
    let v = flexlab()
        .args(["replay", "--verify"])
        .arg(&reg)
        .output()
        .expect("flexlab replay");
    let e = String::from_utf8_lossy(&v.stderr);
    assert!(v.status.success(), "{e}");
    assert!(
        e.contains("5000 samples identical to the log, bit for bit"),
        "{e}"
    );
    let c = flexlab()
        .args(["compare", "--check"])
        .arg(&reg)
        .output()
        .expect("flexlab compare");
    let co = String::from_utf8_lossy(&c.stdout);
    assert_eq!(
        c.status.code(),
        Some(0),
        "{co}{}",
        String::from_utf8_lossy(&c.stderr)
    );
    assert!(
        co.contains("the mover (a rigid axis) to 15 mm (figures from its own encoder)"),
        "{co}"
    );
    assert!(co.contains("[pass] lqr settling time (2 %) s"), "{co}");
    assert!(
        co.contains("[pass] lqr residual RMS, last second, µm"),
        "{co}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `flexlab demo` on a rigid axis is refused with a sentence that names where a rigid
/// axis's method runs, before any file is written (exit 2).
#[test]
fn the_demo_refuses_a_rigid_axis_and_says_where_it_runs() {
    let rig = lab_rigid();
    let out = std::env::temp_dir().join(format!("flexlab-rigid-demo-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let o = flexlab()
        .arg("demo")
        .arg("--rig")
        .arg(&rig)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("flexlab demo");
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains("is a rigid axis") && e.contains("flexlab sim --rig"),
        "{e}"
    );
    assert!(!out.exists(), "nothing written");
}
