//! The worked example `examples/emps/` on the measured EMPS record (the EMPS benchmark's
//! estimation record: a DC motor and ball screw, 1 kHz, closed loop, no current or
//! velocity logged, a known drive gain), run as its README writes the commands:
//!
//! - `flexlab import` maps the record with no current and no velocity, saying what it
//!   derives; `flexlab identify` with the rig's known `kf` writes `[actuator]` with mass,
//!   Coulomb, viscous friction and offset (and the per-direction values where the
//!   asymmetric law is chosen), every estimate with its σ in `--json`;
//! - identified on one half of the record and validated on the other, each way, the
//!   symmetric law's estimates agree within their σ and the predicted force error on the
//!   half not identified on stays near the in-sample residual;
//! - a validation session that was identified on is refused (exit 2);
//! - the rigid axis's pipeline (docs/method.md §10) runs on the identified parameters:
//!   `flexlab replay --params` judges the state observer against the encoder (its position
//!   residual and one-step prediction, its velocity against the encoder's central
//!   difference), the DOB and the unexplained force, and says what does not apply;
//!   `flexlab design --params` gives the LQR of the actuator's position, which equals an
//!   independent Riccati iteration on the identified mass and the continuous closed form.

mod common;
use common::*;

use std::path::{Path, PathBuf};

fn record() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/emps/DATA_EMPS.csv");
    if p.exists() {
        Some(p)
    } else {
        // CI checks the record is there before the tests (.ci/run).
        eprintln!(
            "note: {} is absent; the EMPS example is not run",
            p.display()
        );
        None
    }
}

fn example(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../examples/emps")
        .join(file)
}

/// Run flexlab with `args`; its stdout when it exits 0.
fn ok(args: &[&str]) -> String {
    let out = flexlab().args(args).output().expect("flexlab runs");
    assert!(
        out.status.success(),
        "flexlab {args:?}: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn import(csv: &Path, out: &Path) -> String {
    let mapping = example("emps.toml");
    ok(&[
        "import",
        csv.to_str().unwrap(),
        "--mapping",
        mapping.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ])
}

/// The record's header and rows `range` (1-based, header excluded) as a CSV file.
fn part(csv: &Path, rows: std::ops::Range<usize>, out: &Path) {
    let text = std::fs::read_to_string(csv).expect("the record reads");
    let mut lines = text.lines();
    let mut s = String::from(lines.next().expect("a header"));
    s.push('\n');
    for l in lines.skip(rows.start - 1).take(rows.len()) {
        s.push_str(l);
        s.push('\n');
    }
    std::fs::write(out, s).expect("a part of the record written");
}

fn value(v: &serde_json::Value, path: &[&str]) -> (f64, f64) {
    let mut x = v;
    for p in path {
        x = &x[p];
    }
    let (val, sig) = (x["value"].as_f64(), x["sigma"].as_f64());
    (
        val.unwrap_or_else(|| panic!("{path:?}: {x}")),
        sig.unwrap_or_else(|| panic!("{path:?}: {x}")),
    )
}

#[test]
fn the_emps_record_imports_identifies_and_validates_as_the_example_says() {
    let Some(csv) = record() else { return };
    let dir = temp_dir("emps");
    let session = dir.join("emps.mcap");
    let printed = import(&csv, &session);
    assert!(printed.contains("24841 rows"), "{printed}");
    assert!(printed.contains("derived: current"), "{printed}");
    assert!(printed.contains("derived: velocity"), "{printed}");

    // The whole record, the friction law chosen by the test.
    let params = dir.join("emps-params.toml");
    let json = ok(&[
        "identify",
        session.to_str().unwrap(),
        "-o",
        params.to_str().unwrap(),
        "--json",
    ]);
    let start = json.find("\n{").map_or(0, |i| i + 1);
    let v: serde_json::Value = serde_json::from_str(&json[start..]).expect("identify --json");
    let (mass, mass_sigma) = value(&v, &["axis", "mass"]);
    assert!(
        (10.0..500.0).contains(&mass) && mass_sigma > 0.0,
        "{mass} ± {mass_sigma}"
    );
    let text = std::fs::read_to_string(&params).expect("params.toml");
    let p: toml::Value = toml::from_str(&text).expect("params.toml parses");
    let a = &p["actuator"];
    for key in ["mass", "coulomb", "viscous", "offset"] {
        assert!(a[key].as_float().is_some(), "[actuator] {key}: {text}");
    }
    assert_eq!(a["mass"].as_float(), Some(mass));
    assert_eq!(a["kf"].as_float(), Some(35.15065188248547));
    if v["axis"]["friction"].get("Asymmetric").is_some() {
        let d = &a["directional"];
        for key in ["coulomb_pos", "coulomb_neg", "viscous_pos", "viscous_neg"] {
            assert!(d[key].as_float().is_some(), "[actuator.directional] {key}");
        }
        // What motion determines, the viscous asymmetry the test rejects symmetry on.
        let (vp, sp) = value(&v, &["axis", "friction", "Asymmetric", "viscous_pos"]);
        let (vn, sn) = value(&v, &["axis", "friction", "Asymmetric", "viscous_neg"]);
        assert!((vn - vp).abs() > 3.0 * (sp * sp + sn * sn).sqrt());
    }

    // Halves: identified on one, validated on the other, each way (the symmetric law).
    let (a_csv, b_csv) = (dir.join("emps-a.csv"), dir.join("emps-b.csv"));
    part(&csv, 1..12_421, &a_csv);
    part(&csv, 12_421..24_842, &b_csv);
    let (a_mcap, b_mcap) = (dir.join("emps-a.mcap"), dir.join("emps-b.mcap"));
    import(&a_csv, &a_mcap);
    import(&b_csv, &b_mcap);
    let fit = |on: &Path, check: &Path, out: &str| -> serde_json::Value {
        let json = ok(&[
            "identify",
            on.to_str().unwrap(),
            "--friction",
            "symmetric",
            "--validate",
            check.to_str().unwrap(),
            "-o",
            dir.join(out).to_str().unwrap(),
            "--json",
        ]);
        let start = json.find("\n{").map_or(0, |i| i + 1);
        serde_json::from_str(&json[start..]).expect("identify --json")
    };
    let (ia, ib) = (
        fit(&a_mcap, &b_mcap, "a.toml"),
        fit(&b_mcap, &a_mcap, "b.toml"),
    );
    for path in [
        &["axis", "mass"][..],
        &["axis", "offset"],
        &["axis", "friction", "Symmetric", "coulomb"],
        &["axis", "friction", "Symmetric", "viscous"],
    ] {
        let ((x, sx), (y, sy)) = (value(&ia, path), value(&ib, path));
        assert!(
            (x - y).abs() <= 3.0 * (sx * sx + sy * sy).sqrt(),
            "{path:?}: {x} ± {sx} on the first half, {y} ± {sy} on the second"
        );
    }
    for id in [&ia, &ib] {
        let residual = id["axis"]["residual_pct"].as_f64().expect("residual");
        let validation = id["validation"][0]["force_error_pct"]
            .as_f64()
            .expect("a validation figure");
        assert!(residual < 5.0, "in-sample residual {residual} %");
        assert!(
            validation < 1.15 * residual + 0.5,
            "force error {validation} % on the other half, {residual} % in sample"
        );
    }

    // A validation session identified on is refused.
    let out = flexlab()
        .args([
            "identify",
            a_mcap.to_str().unwrap(),
            "--validate",
            a_mcap.to_str().unwrap(),
            "-o",
            dir.join("c.toml").to_str().unwrap(),
        ])
        .output()
        .expect("flexlab runs");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("used for identification"), "{err}");
}

/// The rig file may fix the friction law a lab knows its axis has; `--friction` overrides it.
#[test]
fn the_rig_files_friction_law_is_used_and_the_flag_overrides_it() {
    let Some(csv) = record() else { return };
    let dir = temp_dir("emps-friction");
    let rig = std::fs::read_to_string(example("emps-rig.toml")).expect("the example's rig");
    let rig = rig.replace(
        "kf_sigma = 0.0\n",
        "kf_sigma = 0.0\nfriction = \"symmetric\"\n",
    );
    std::fs::write(dir.join("emps-rig.toml"), rig).expect("rig file written");
    std::fs::copy(example("emps.toml"), dir.join("emps.toml")).expect("mapping copied");
    let session = dir.join("emps.mcap");
    ok(&[
        "import",
        csv.to_str().unwrap(),
        "--mapping",
        dir.join("emps.toml").to_str().unwrap(),
        "--out",
        session.to_str().unwrap(),
    ]);
    let identify = |extra: &[&str], out: &str| -> (String, serde_json::Value) {
        let out = dir.join(out);
        let mut args = vec![
            "identify",
            session.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let printed = ok(&args);
        let json = ok(&[&args[..], &["--json", "--force"]].concat());
        let start = json.find("\n{").map_or(0, |i| i + 1);
        (
            printed,
            serde_json::from_str(&json[start..]).expect("identify --json"),
        )
    };
    // The whole record rejects symmetry (W = 273): the file's law is used all the same.
    let (printed, v) = identify(&[], "file.toml");
    assert!(
        v["axis"]["friction"].get("Symmetric").is_some(),
        "{}",
        v["axis"]
    );
    assert!(
        printed.contains("friction law `symmetric` as the rig file states"),
        "{printed}"
    );
    let (printed, v) = identify(&["--friction", "auto"], "flag.toml");
    assert!(
        v["axis"]["friction"].get("Asymmetric").is_some(),
        "{}",
        v["axis"]
    );
    assert!(
        printed.contains("from the caller's override (--friction)"),
        "{printed}"
    );

    // The per-direction law needs a known force constant.
    let rig = std::fs::read_to_string(dir.join("emps-rig.toml")).expect("rig file");
    let bad = rig
        .replace("kf_sigma = 0.0\n", "")
        .replace("\"symmetric\"", "\"asymmetric\"");
    let bad_path = dir.join("bad-rig.toml");
    std::fs::write(&bad_path, bad).expect("rig file written");
    let out = flexlab()
        .args(["design", "--rig", bad_path.to_str().unwrap()])
        .output()
        .expect("flexlab runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("friction = \"asymmetric\" needs a known force constant"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The discrete LQR gain of the double integrator `ẍ = (kf/m)·u` sampled at `ts` (ZOH),
/// `Q = diag(q1, q2)`, `R = r`, by the Riccati recursion from `P = Q` to its fixed point:
/// written here, independent of the design's solver (docs/method.md §10).
fn double_integrator_lqr(m: f64, kf: f64, ts: f64, q1: f64, q2: f64, r: f64) -> [f64; 2] {
    let b = kf / m;
    let phi = [[1.0, ts], [0.0, 1.0]];
    let g = [b * ts * ts / 2.0, b * ts];
    let mut p = [[q1, 0.0], [0.0, q2]];
    let mut k = [0.0; 2];
    for _ in 0..1_000_000 {
        // PΓ, ΓᵀPΓ, ΓᵀPΦ
        let pg = [
            p[0][0] * g[0] + p[0][1] * g[1],
            p[1][0] * g[0] + p[1][1] * g[1],
        ];
        let gpg = g[0] * pg[0] + g[1] * pg[1];
        // (ΓᵀP)Φ: row vector
        let gp = [pg[0], pg[1]]; // P symmetric: ΓᵀP = (PΓ)ᵀ
        let gpf = [
            gp[0] * phi[0][0] + gp[1] * phi[1][0],
            gp[0] * phi[0][1] + gp[1] * phi[1][1],
        ];
        let next_k = [gpf[0] / (r + gpg), gpf[1] / (r + gpg)];
        // P' = Q + ΦᵀPΦ − (ΦᵀPΓ)·K
        let mut pf = [[0.0; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                pf[i][j] = p[i][0] * phi[0][j] + p[i][1] * phi[1][j];
            }
        }
        let mut next = [[0.0; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                let ftpf = phi[0][i] * pf[0][j] + phi[1][i] * pf[1][j];
                next[i][j] = ftpf - gpf[i] * next_k[j];
            }
        }
        next[0][0] += q1;
        next[1][1] += q2;
        next[0][1] = 0.5 * (next[0][1] + next[1][0]);
        next[1][0] = next[0][1];
        let change =
            (next_k[0] - k[0]).abs() / next_k[0].abs() + (next_k[1] - k[1]).abs() / next_k[1].abs();
        p = next;
        k = next_k;
        if change < 1e-15 {
            break;
        }
    }
    k
}

#[test]
fn the_emps_rigid_axis_replays_and_designs_on_its_identified_parameters() {
    let Some(csv) = record() else { return };
    let dir = temp_dir("emps-rigid");
    let session = dir.join("emps.mcap");
    import(&csv, &session);
    let params = dir.join("emps-params.toml");
    ok(&[
        "identify",
        session.to_str().unwrap(),
        "-o",
        params.to_str().unwrap(),
    ]);

    // Replay: the figures a rigid axis has, and what does not apply, said.
    let text = ok(&[
        "replay",
        session.to_str().unwrap(),
        "--params",
        params.to_str().unwrap(),
    ]);
    assert!(text.contains("a rigid axis: no chain"), "{text}");
    assert!(
        text.contains("does not apply: reaction force of a link"),
        "{text}"
    );
    let json = ok(&[
        "replay",
        session.to_str().unwrap(),
        "--params",
        params.to_str().unwrap(),
        "--json",
        "--quiet",
    ]);
    let v: serde_json::Value = serde_json::from_str(&json).expect("replay --json");
    let r = &v[0]["report"]["summary"]["rigid_axis"];
    let f = |key: &str| {
        r[key]
            .as_f64()
            .unwrap_or_else(|| panic!("rigid_axis.{key}: {r}"))
    };
    // 24 840 frames, 1 s of convergence: every later sample judged.
    assert_eq!(r["samples"].as_u64(), Some(24_840 - 1_000), "{r}");
    // The encoder's step is 5e-8 m: the filter's residual stays within it, its one-step
    // prediction of the encoder within a few steps (above the step's own √12 noise).
    let (l0, max_x, rms_x, max_nu, rms_nu) = (
        f("observer_gain"),
        f("max_position"),
        f("rms_position"),
        f("max_innovation"),
        f("rms_innovation"),
    );
    assert!(l0 > 0.0 && l0 < 1.0, "L0 = {l0}");
    assert!(
        max_x.is_finite() && max_x > 0.0 && max_x < 1e-7,
        "max |x0 − x̂0| {max_x} m"
    );
    assert!(rms_x > 0.0 && rms_x < 2.5e-8, "RMS |x0 − x̂0| {rms_x} m");
    assert!(
        max_nu >= max_x && max_nu < 1e-6,
        "max innovation {max_nu} m"
    );
    assert!(
        rms_nu > 5e-8 / 12f64.sqrt() && rms_nu < 2e-7,
        "RMS innovation {rms_nu} m"
    );
    // The velocity against the encoder's central difference: within 0.5 % of the peak RMS.
    let (rms_v, peak) = (f("rms_velocity"), f("peak_velocity"));
    assert!(peak > 0.1 && peak < 0.2, "peak {peak} m/s");
    assert!(
        rms_v > 0.0 && f("rms_velocity_pct") < 0.5,
        "RMS v error {rms_v} m/s"
    );
    // The identified model explains the force: what it leaves is a small part of what the
    // nominal actuator (the DOB) leaves, and has no mean to speak of.
    let (d_rms, u_rms, u_mean) = (
        f("disturbance_rms"),
        f("unexplained_rms"),
        f("unexplained_mean"),
    );
    assert!(d_rms > 10.0, "DOB RMS {d_rms} N");
    assert!(
        u_rms < 0.1 * d_rms,
        "unexplained {u_rms} N against the DOB's {d_rms} N"
    );
    assert!(u_mean.abs() < 0.2 * u_rms, "unexplained mean {u_mean} N");
    assert_eq!(r["not_applicable"].as_array().map(Vec::len), Some(3), "{r}");

    // Design: the LQR of the actuator's position on the identified mass.
    let text = ok(&["design", "--params", params.to_str().unwrap()]);
    assert!(text.contains("state: [x0, v0]"), "{text}");
    assert!(text.contains("rigid axis (no chain)"), "{text}");
    assert!(text.contains("does not apply"), "{text}");
    let json = ok(&["design", "--params", params.to_str().unwrap(), "--json"]);
    let d: serde_json::Value = serde_json::from_str(&json).expect("design --json");
    let p: toml::Value =
        toml::from_str(&std::fs::read_to_string(&params).expect("params")).expect("toml");
    let num = |v: &toml::Value| v.as_float().expect("a number");
    let (m, kf, ts) = (
        num(&p["actuator"]["mass"]),
        num(&p["actuator"]["kf"]),
        num(&p["ts"]),
    );
    let w = &p["weights"];
    let (q1, q2, r) = (
        num(&w["tip_weight"]),
        num(&w["energy_scale"]) * m,
        num(&w["r"]),
    );
    let k: Vec<f64> = d["lqr_gain"]
        .as_array()
        .expect("lqr_gain")
        .iter()
        .map(|x| x.as_f64().expect("a gain"))
        .collect();
    assert_eq!(k.len(), 2, "{k:?}");
    let expected = double_integrator_lqr(m, kf, ts, q1, q2, r);
    for (got, want) in k.iter().zip(expected) {
        assert!(
            (got - want).abs() <= 1e-9 * want.abs(),
            "K {k:?} against the Riccati iteration {expected:?}"
        );
    }
    // The continuous closed form, K = [√(q1/r), √((q2 + 2√(q1·r)/b)/r)]: O(Ts) away.
    let b = kf / m;
    let continuous = [
        (q1 / r).sqrt(),
        ((q2 + 2.0 * (q1 * r).sqrt() / b) / r).sqrt(),
    ];
    for (got, want) in k.iter().zip(continuous) {
        assert!(
            (got - want).abs() <= 0.01 * want,
            "K {k:?} against the continuous {continuous:?}"
        );
    }
    // The closed loop is stable, and an `arso` observer is refused on a rigid axis.
    let rho = d["lqr_spectral_radius"].as_f64().expect("spectral radius");
    assert!(rho < 1.0, "{rho}");
    let out = flexlab()
        .args([
            "replay",
            session.to_str().unwrap(),
            "--params",
            params.to_str().unwrap(),
            "--observer",
            "arso",
        ])
        .output()
        .expect("flexlab runs");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("rigid axis"), "{err}");
}
