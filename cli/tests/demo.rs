//! `flexlab demo` end to end, as the README runs it: every figure meets its target, the
//! report links what it describes, its figures are the ones `flexlab compare` and
//! `flexlab identify` compute independently from the same sessions, and the plots exist.

mod common;

use common::{flexlab, temp_dir};

fn json(out: &std::process::Output, what: &str) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{what} failed ({:?}):\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{what}: JSON: {e}"))
}

#[test]
fn demo_runs_green_and_its_report_agrees_with_the_tools() {
    let dir = temp_dir("demo");
    let out = flexlab()
        .args(["demo", "--quiet", "--json", "--out"])
        .arg(&dir)
        .output()
        .expect("demo");
    let report = json(&out, "flexlab demo");

    let checks = report["checks"].as_array().expect("checks");
    assert!(checks.len() >= 14, "{checks:?}");
    for c in checks {
        assert_eq!(c["pass"], true, "{c}");
    }

    // The report's files.
    let html = std::fs::read_to_string(dir.join("report.html")).expect("report.html");
    let md = std::fs::read_to_string(dir.join("report.md")).expect("report.md");
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).expect("json"))
            .expect("report.json");
    assert_eq!(on_disk, report);
    for link in [
        "sessions/regulate.mcap",
        "sessions/pid.mcap",
        "sessions/excite.mcap",
        "replay/regulate.parquet",
        "replay/regulate.rrd",
        "params.toml",
    ] {
        assert!(dir.join(link).is_file(), "{link} missing");
        assert!(
            html.contains(&format!("href=\"{link}\"")),
            "{link} not linked"
        );
        assert!(md.contains(link), "{link} not in report.md");
    }
    let figures = report["figures"].as_array().expect("figures");
    assert!(figures.len() >= 5 + 3, "{figures:?}");
    for f in figures {
        let file = f["file"].as_str().expect("file");
        let bytes = std::fs::read(dir.join(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{file} is not a PNG");
        assert!(bytes.len() > 20_000, "{file}: {} bytes", bytes.len());
        assert!(
            html.contains(&format!("src=\"{file}\"")),
            "{file} not shown"
        );
    }

    // The control figures are what `flexlab compare` computes from the sessions.
    let s = |name: &str| dir.join("sessions").join(name);
    let cmp = flexlab()
        .args(["compare", "--json"])
        .arg(s("regulate.mcap"))
        .arg(s("pid.mcap"))
        .output()
        .expect("compare");
    let cmp = json(&cmp, "flexlab compare");
    for (i, row) in cmp["sessions"]
        .as_array()
        .expect("sessions")
        .iter()
        .enumerate()
    {
        assert_eq!(row["metrics"], report["control"][i]["metrics"], "{row}");
    }

    // The identification is what `flexlab identify` finds from the same logs.
    let params = dir.join("identify-params.toml");
    let id = flexlab()
        .arg("identify")
        .args([
            s("actuator.mcap"),
            s("actuator-cal.mcap"),
            s("rigid-move.mcap"),
            s("excite.mcap"),
        ])
        .arg("--json")
        .arg("--out")
        .arg(&params)
        .output()
        .expect("identify");
    let stdout = String::from_utf8_lossy(&id.stdout);
    let start = stdout.find('{').expect("identify JSON");
    let id: serde_json::Value = serde_json::from_str(&stdout[start..]).expect("identify JSON");
    assert_eq!(report["identification"][0]["value"], id["mass"]["value"]);
    assert_eq!(report["identification"][1]["value"], id["kf"]["value"]);
    let logged = std::fs::read_to_string(dir.join("params.toml")).expect("params.toml");
    let again = std::fs::read_to_string(&params).expect("identify params");
    // Same parameters, bit for bit (the header names the files differently).
    let body = |t: &str| {
        t.lines()
            .filter(|l| !l.starts_with('#'))
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert_eq!(body(&logged), body(&again));

    // The closed-loop logs verify with the standalone replay too.
    let v = flexlab()
        .args(["replay", "--verify", "--quiet"])
        .arg(s("regulate.mcap"))
        .arg(s("track.mcap"))
        .output()
        .expect("replay");
    assert!(v.status.success(), "{}", String::from_utf8_lossy(&v.stderr));
    let _ = std::fs::remove_dir_all(&dir);
}
