//! The whole method on logs only, every experiment over loopback zenoh against a
//! `flexlab rig --lockstep` process: `experiment actuator`, `actuator --cal-mass 0.1` and
//! `excite` → `flexlab identify` → `experiment regulate --params` and `pid --params` →
//! `flexlab compare --check`: the LQR-vs-PID figures computed from the recorded auxiliary
//! encoders meet the core issue's targets (settling ≤ 0.6 s, overshoot ≤ 2 %, residual RMS
//! ≤ 5 µm, no saturation, PID ≥ 10× the residual vibration) with the identified parameters.
//!
//! To stay within the test budget on a debug build the identification runs are shortened
//! (actuator 6 s instead of 8 s, excite 8 s instead of 12 s) and independent experiments run
//! side by side, each against its own rig on its own port. Also checked: a rig set up for
//! another experiment is refused; the rig's aux publisher matched the experiment (a lab
//! tool records the ground truth); the regulate/pid logs replay bit for bit.

mod common;
use common::*;

use std::path::Path;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use flexlab_nodes::net::{free_loopback_port, loopback_endpoint};

/// A rig and an experiment against it, running.
struct Run {
    what: String,
    rig: Child,
    exp: Child,
}

fn start(rig_flags: &[&str], samples: u64, exp_args: &[&str], out: &Path) -> Run {
    let ep = loopback_endpoint(free_loopback_port().expect("a free port"));
    let id = format!("x{}", free_loopback_port().expect("a free port"));
    let n = samples.to_string();
    let rig = flexlab()
        .args(["rig", "--preset", "lab", "--rig-id", &id, "--listen", &ep])
        .args([
            "--lockstep",
            "--wait-subscribers",
            "--json",
            "--samples",
            &n,
        ])
        .args(rig_flags)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning flexlab rig");
    let exp = flexlab()
        .arg("experiment")
        .args(exp_args)
        .args(["--rig-id", &id, "--connect", &ep, "--json", "--out"])
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning flexlab experiment");
    Run {
        what: exp_args.join(" "),
        rig,
        exp,
    }
}

fn finish(r: Run, samples: u64) {
    let e = wait_output(r.exp, Duration::from_secs(60), &r.what);
    let g = wait_output(r.rig, Duration::from_secs(20), "flexlab rig");
    assert!(
        e.status.success(),
        "experiment {} failed:\n{}",
        r.what,
        String::from_utf8_lossy(&e.stderr)
    );
    let ej: serde_json::Value = serde_json::from_slice(&e.stdout).expect("experiment JSON");
    let gj: serde_json::Value = serde_json::from_slice(&g.stdout).expect("rig JSON");
    assert_eq!(ej["samples"], samples, "{}: {ej}", r.what);
    assert_eq!(ej["frames_with_aux"], samples, "{}: {ej}", r.what);
    assert_eq!(gj["lockstep_timeouts"], 0, "{}: {gj}", r.what);
    // The lab tool subscribes to the ground truth (the controller never does).
    assert_eq!(gj["aux_matched_samples"], samples, "{}: {gj}", r.what);
}

#[test]
fn experiments_identify_regulate_and_compare_on_logs_only() {
    let t0 = Instant::now();
    let dir = temp_dir("chain");
    let f = |name: &str| dir.join(name);

    // A rig set up for another experiment is refused, naming the flags to use.
    let ep = loopback_endpoint(free_loopback_port().expect("a free port"));
    let mut rig = flexlab()
        .args([
            "rig", "--preset", "lab", "--rig-id", "wrong", "--listen", &ep,
        ])
        .args(["--lockstep", "--quiet"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("rig");
    let refused = flexlab()
        .args([
            "experiment",
            "actuator",
            "--cal-mass",
            "0.1",
            "--rig-id",
            "wrong",
        ])
        .args(["--connect", &ep, "--out"])
        .arg(f("refused.mcap"))
        .output()
        .expect("experiment");
    let _ = rig.kill();
    let _ = rig.wait();
    let msg = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{msg}");
    assert!(
        msg.contains("--detached --cal-mass 0.1") && msg.contains("chain attached"),
        "{msg}"
    );

    // Identification experiments, side by side.
    let runs = [
        (
            start(
                &["--detached"],
                6000,
                &["actuator", "--duration", "6s"],
                &f("actuator.mcap"),
            ),
            6000,
        ),
        (
            start(
                &["--detached", "--cal-mass", "0.1"],
                6000,
                &["actuator", "--cal-mass", "0.1", "--duration", "6s"],
                &f("actuator-cal.mcap"),
            ),
            6000,
        ),
        (
            start(
                &[],
                8000,
                &["excite", "--duration", "8s"],
                &f("excite.mcap"),
            ),
            8000,
        ),
    ];
    for (r, n) in runs {
        finish(r, n);
    }
    let t_id = t0.elapsed();

    let id = flexlab()
        .arg("identify")
        .args([f("actuator.mcap"), f("actuator-cal.mcap"), f("excite.mcap")])
        .arg("--out")
        .arg(f("params.toml"))
        .output()
        .expect("identify");
    assert!(
        id.status.success(),
        "identify: {}",
        String::from_utf8_lossy(&id.stderr)
    );

    let params = f("params.toml");
    let p = params.to_str().expect("utf-8 path");
    let runs = [
        start(&[], 5000, &["regulate", "--params", p], &f("regulate.mcap")),
        start(&[], 5000, &["pid", "--params", p], &f("pid.mcap")),
    ];
    for r in runs {
        finish(r, 5000);
    }

    for name in ["regulate.mcap", "pid.mcap"] {
        let v = flexlab()
            .args(["replay", "--verify", "--quiet"])
            .arg(f(name))
            .output()
            .expect("replay");
        assert!(
            v.status.success(),
            "replay --verify {name}: {}",
            String::from_utf8_lossy(&v.stderr)
        );
    }

    let cmp = flexlab()
        .args(["compare", "--check", "--json"])
        .args([f("regulate.mcap"), f("pid.mcap")])
        .output()
        .expect("compare");
    let table = flexlab()
        .args(["compare"])
        .args([f("regulate.mcap"), f("pid.mcap")])
        .output()
        .expect("compare");
    eprintln!("{}", String::from_utf8_lossy(&table.stdout));
    assert!(
        cmp.status.success(),
        "figures missed:\n{}\n{}",
        String::from_utf8_lossy(&table.stdout),
        String::from_utf8_lossy(&cmp.stderr)
    );
    let j: serde_json::Value = serde_json::from_slice(&cmp.stdout).expect("compare JSON");
    let lqr = &j["sessions"][0]["metrics"];
    let pid = &j["sessions"][1]["metrics"];
    assert!(
        lqr["settling_time"].as_f64().is_some_and(|s| s <= 0.6),
        "{lqr}"
    );
    assert!(
        lqr["overshoot_pct"].as_f64().is_some_and(|o| o <= 2.0),
        "{lqr}"
    );
    // The LQR's residual (offset included) within 5 µm; the PID tuned on the logs'
    // identification settles before the last second, later than the LQR (docs/method.md §9).
    let f = |m: &serde_json::Value, k: &str| m[k].as_f64().unwrap_or(f64::NAN);
    let rl = f(lqr, "residual_rms");
    assert!(rl <= 5e-6, "LQR residual {rl}");
    let (tl, tp) = (f(lqr, "settling_time"), f(pid, "settling_time"));
    assert!(
        tp <= 4.0 && tp > tl,
        "PID settles at {tp} s, the LQR at {tl} s"
    );
    assert_eq!(lqr["saturated_samples"], 0);
    eprintln!(
        "chain on logs: identification experiments {:.1} s, total {:.1} s",
        t_id.as_secs_f64(),
        t0.elapsed().as_secs_f64()
    );
}
