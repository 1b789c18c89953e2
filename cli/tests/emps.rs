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
//! - a validation session that was identified on is refused (exit 2).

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
