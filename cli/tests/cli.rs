//! The `flexlab` command as a user runs it.

mod common;
use common::*;

/// `flexlab sim --json --rig RIG`, which must succeed, as JSON.
fn sim_json(rig: &std::path::Path) -> serde_json::Value {
    let out = flexlab()
        .args(["sim", "--json", "--rig"])
        .arg(rig)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn design_json_has_every_matrix_with_consistent_shapes() {
    let out = flexlab()
        .args(["design", "--preset", "lab", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let dim = 8;
    for key in ["phi", "q", "h"] {
        let m = v[key].as_array().unwrap();
        assert_eq!(m.len(), dim, "{key}");
        assert!(
            m.iter().all(|r| r.as_array().unwrap().len() == dim),
            "{key}"
        );
    }
    assert_eq!(v["gamma"].as_array().unwrap().len(), dim);
    assert_eq!(v["lqr_gain"].as_array().unwrap().len(), dim);
    assert!(v["lqr_relative_residual"].as_f64().unwrap() <= 1e-12);
    assert!(v["lqr_spectral_radius"].as_f64().unwrap() < 1.0);
    let rho = v["observer_spectral_radius"].as_f64().unwrap();
    assert!(rho < 1.0 && rho > 0.9);
    // Φ of the rigid mode: the x0 row sums to 1 (a uniform shift stays a shift).
    let row0: f64 = v["phi"][0].as_array().unwrap()[..4]
        .iter()
        .map(|x| x.as_f64().unwrap())
        .sum();
    assert!((row0 - 1.0).abs() < 1e-12, "{row0}");
}

/// The `lab` preset as a rig file (`flexlab design --print-rig`).
fn printed_lab_rig() -> String {
    let out = flexlab()
        .args(["design", "--preset", "lab", "--simulator"])
        .output()
        .unwrap();
    assert!(out.status.success());
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn a_rig_file_runs_and_bad_files_are_clear_errors() {
    let dir = std::env::temp_dir().join(format!("flexlab-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // Start from the printed lab rig, make it a non-uniform 4-mass chain.
    let text = printed_lab_rig()
        .replace(
            "masses = [0.15, 0.15, 0.15]",
            "masses = [0.12, 0.15, 0.18, 0.1]",
        )
        .replace(
            "stiffness = [250.0, 250.0, 250.0]",
            "stiffness = [300.0, 220.0, 260.0, 180.0]",
        )
        .replace(
            "damping = [0.2, 0.2, 0.2]",
            "damping = [0.25, 0.15, 0.2, 0.1]",
        )
        .replace("name = \"lab\"", "name = \"four\"");
    assert!(text.contains("[0.12, 0.15, 0.18, 0.1]"), "{text}");
    let rig = dir.join("four.toml");
    std::fs::write(&rig, &text).unwrap();
    let v = sim_json(&rig);
    assert_eq!(v["n"], 4);
    assert_eq!(v["chain"]["fit"].as_array().unwrap().len(), 4);

    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        text.replace("[300.0, 220.0, 260.0, 180.0]", "[300.0, 220.0]"),
    )
    .unwrap();
    let out = flexlab().args(["sim", "--rig"]).arg(&bad).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.toml") && err.contains("stiffness"),
        "{err}"
    );
    let out = flexlab()
        .args(["sim", "--rig", "/nonexistent/rig.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_rig_file_with_a_physics_table_runs_prints_back_and_refuses_bad_values() {
    let dir = std::env::temp_dir().join(format!("flexlab-cli-physics-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let lab = printed_lab_rig();
    let rig = dir.join("delayed.toml");
    std::fs::write(&rig, format!("{lab}\n[physics]\ndelay_samples = 1\n")).unwrap();
    let out = flexlab()
        .args(["design", "--simulator", "--rig"])
        .arg(&rig)
        .output()
        .unwrap();
    assert!(out.status.success());
    let printed = String::from_utf8(out.stdout).unwrap();
    assert!(
        printed.contains("[physics]\ndelay_samples = 1"),
        "{printed}"
    );
    let v = sim_json(&rig);
    assert_eq!(v["n"], 3);
    let bad = dir.join("bad-physics.toml");
    std::fs::write(&bad, format!("{lab}\n[physics]\ndelay_samples = 11\n")).unwrap();
    for args in [
        &["sim", "--rig"][..],
        &["sim", "--physics-study", "--rig"][..],
    ] {
        let out = flexlab().args(args).arg(&bad).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("bad-physics.toml")
                && err.contains("physics.delay_samples = 11 is outside 0..=10"),
            "{err}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn sim_table_reports_every_section() {
    let out = flexlab()
        .args(["sim", "--preset", "lab", "--check"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let t = String::from_utf8(out.stdout).unwrap();
    for s in [
        "Actuator identification",
        "Chain identification",
        "Observer validation",
        "arso-exact",
        "LQR",
        "PID",
        "Targets",
    ] {
        assert!(t.contains(s), "missing {s}");
    }
    assert!(!t.contains("FAIL"));
}
