//! Bad rig configurations, parameter files and options: every command that reads them
//! exits with status 2 and a message naming the file, the field and the value, without a
//! panic, and before it waits for anything. No rig runs in these tests: a command that
//! waited for one (`control`'s and `experiment`'s `--wait-rig` is 30 s) would run into the
//! test's own time limit and fail it.

mod common;
use common::*;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

/// The longest a refused command may run (a debug build starting up, not a 30 s wait).
const LIMIT: Duration = Duration::from_secs(20);

fn datasets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets")
}

/// Run `cmd`; it must exit with status 2 and say every one of `want` on stderr, no panic.
fn refused(mut cmd: Command, want: &[&str], what: &str) {
    let child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn flexlab");
    let out = wait_output(child, LIMIT, what);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{what}: status; stderr:\n{err}");
    assert!(!err.contains("panicked"), "{what}: panicked:\n{err}");
    for w in want {
        assert!(err.contains(w), "{what}: `{w}` not in stderr:\n{err}");
    }
}

/// The lab rig as `flexlab design --print-rig` prints it, with `key = …` (in `[section]`,
/// or at the top) replaced by `line`.
fn lab_rig(section: Option<&str>, key: &str, line: &str) -> String {
    let out = flexlab()
        .args(["design", "--preset", "lab", "--simulator"])
        .output()
        .expect("print-rig");
    assert!(out.status.success());
    replace(&String::from_utf8_lossy(&out.stdout), section, key, line)
}

/// The shipped lab `params.toml` with `key = …` replaced by `line`.
fn lab_params(section: Option<&str>, key: &str, line: &str) -> String {
    let text = std::fs::read_to_string(datasets().join("lab/params.toml")).expect("params");
    replace(&text, section, key, line)
}

fn replace(text: &str, section: Option<&str>, key: &str, line: &str) -> String {
    let mut out = String::new();
    let mut current: Option<String> = None;
    let mut done = false;
    for l in text.lines() {
        if let Some(name) = l.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            current = Some(name.to_string());
        }
        if current.as_deref() == section && l.starts_with(&format!("{key} = ")) {
            out.push_str(line);
            done = true;
        } else {
            out.push_str(l);
        }
        out.push('\n');
    }
    assert!(done, "no {key} in {section:?}");
    out
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write");
    p
}

#[test]
fn replay_refuses_params_for_another_chain_or_a_broken_chain() {
    let dir = temp_dir("replay");
    let session = datasets().join("lab/excite.mcap");
    let four = lab_params(Some("chain"), "masses", "masses = [0.15, 0.15, 0.15, 0.15]");
    let four = replace(
        &four,
        Some("chain"),
        "stiffness",
        "stiffness = [250.0, 250.0, 250.0, 250.0]",
    );
    let four = replace(
        &four,
        Some("chain"),
        "damping",
        "damping = [0.2, 0.2, 0.2, 0.2]",
    );
    let cases = [
        (
            four,
            vec!["four.toml", "chain of 4 masses", "excite.mcap has 3"],
            "four.toml",
        ),
        (
            lab_params(Some("chain"), "masses", "masses = []"),
            vec!["empty.toml", "chain.masses is empty"],
            "empty.toml",
        ),
        (
            lab_params(Some("chain"), "stiffness", "stiffness = [250.0, 250.0]"),
            vec!["short.toml", "3 masses but 2 stiffness"],
            "short.toml",
        ),
        (
            lab_params(None, "horizon_time", "horizon = 0"),
            vec!["horizon.toml", "horizon = 0 is outside 1..=100000"],
            "horizon.toml",
        ),
        (
            lab_params(None, "g_dist", "g_dist = -50.0"),
            vec!["gdist.toml", "g_dist = -50 is outside (0, "],
            "gdist.toml",
        ),
        (
            lab_params(None, "horizon_time", "horizon_time = 0.6\nhorizn = 60"),
            vec!["typo.toml", "unknown key `horizn`"],
            "typo.toml",
        ),
        (
            lab_params(Some("noise"), "position_std", "position_std = nan"),
            vec!["nan.toml", "noise.position_std = NaN"],
            "nan.toml",
        ),
    ];
    for (text, want, name) in cases {
        let p = write(&dir, name, &text);
        let mut c = flexlab();
        c.args(["replay", "--quiet", "--params"])
            .arg(&p)
            .arg(&session);
        refused(c, &want, &format!("replay --params {name}"));
    }
    // A swept value out of range is refused too.
    let mut c = flexlab();
    c.args(["replay", "--quiet", "--params"])
        .arg(datasets().join("lab/params.toml"))
        .args(["--sweep", "noise.process_force_std=1e-4,-1"])
        .arg(&session);
    refused(
        c,
        &["noise.process_force_std = -1"],
        "replay --sweep to a negative std",
    );
}

#[test]
fn rig_files_out_of_range_are_refused_by_every_command_that_reads_them() {
    let dir = temp_dir("rig");
    let cases = [
        (
            "ts-huge.toml",
            lab_rig(None, "ts", "ts = 1e12"),
            "ts = 1e12 is outside [1e-6, 1] s",
        ),
        (
            "ts-tiny.toml",
            lab_rig(None, "ts", "ts = 1e-12"),
            "ts = 1e-12",
        ),
        (
            "substeps.toml",
            lab_rig(None, "substeps", "substeps = 100000000"),
            "substeps = 100000000 is outside 10..=1000",
        ),
        (
            "phase.toml",
            lab_rig(Some("truth"), "ripple_phase", "ripple_phase = nan"),
            "truth.ripple_phase = NaN",
        ),
        (
            "limit.toml",
            lab_rig(None, "current_limit", "current_limit = 1e300"),
            "current_limit = 1e300 is outside (0, 1000] A",
        ),
        (
            "gdist.toml",
            lab_rig(None, "g_dist", "g_dist = -50.0"),
            "g_dist = -50",
        ),
        (
            "unknown.toml",
            lab_rig(None, "seed", "seed = 1\nsede = 2"),
            "unknown field `sede`",
        ),
        (
            "stiff.toml",
            lab_rig(
                Some("chain"),
                "stiffness",
                "stiffness = [250.0, -250.0, 250.0]",
            ),
            "chain.stiffness[1] = -250",
        ),
    ];
    for (name, text, want) in &cases {
        let p = write(&dir, name, text);
        for cmd in ["rig", "sim", "design", "demo"] {
            let mut c = flexlab();
            c.args([cmd, "--rig"]).arg(&p);
            match cmd {
                "rig" => {
                    c.args(["--fast", "--samples", "10", "--listen", &endpoint()]);
                }
                "demo" => {
                    c.arg("--out").arg(dir.join("demo-out"));
                }
                _ => {}
            }
            refused(c, &[name, want], &format!("{cmd} --rig {name}"));
        }
    }
}

#[test]
fn a_start_index_whose_sample_times_overflow_is_refused_before_the_rig_starts() {
    for (start, samples) in [("18500000000000", "10"), ("18446744073709551615", "1")] {
        let mut c = flexlab();
        c.args(["rig", "--preset", "lab", "--fast", "--start-index", start])
            .args(["--samples", samples, "--listen", &endpoint()]);
        refused(
            c,
            &["--start-index", start, "would not fit u64 nanoseconds"],
            &format!("rig --start-index {start}"),
        );
    }
    let mut c = flexlab();
    c.args(["rig", "--preset", "lab", "--fast", "--samples", "10"])
        .args(["--seed", "18446744073709551615", "--listen", &endpoint()]);
    refused(c, &["seed = 18446744073709551615"], "rig --seed u64::MAX");
}

#[test]
fn control_and_experiment_check_their_files_before_waiting_for_the_rig() {
    let dir = temp_dir("control");
    let empty = write(
        &dir,
        "empty.toml",
        &lab_params(Some("chain"), "masses", "masses = []"),
    );
    let broken = write(&dir, "broken.toml", "ts = [");
    let typo = write(
        &dir,
        "typo.toml",
        &lab_params(Some("weights"), "r", "r = 0.1\ntip_wieght = 1.0"),
    );
    let trajectory = write(&dir, "traj.csv", "time_s,target\n0,0.01\n1,nan\n");
    let cases: Vec<(Vec<String>, Vec<String>)> = vec![
        (
            vec!["--params".into(), empty.display().to_string()],
            vec!["empty.toml".into(), "chain.masses is empty".into()],
        ),
        (
            vec!["--params".into(), broken.display().to_string()],
            vec!["broken.toml".into()],
        ),
        (
            vec!["--params".into(), typo.display().to_string()],
            vec![
                "typo.toml".into(),
                "unknown key `weights.tip_wieght`".into(),
            ],
        ),
        (
            vec!["--target".into(), "nan".into()],
            vec!["--target NaN is outside".into()],
        ),
        (
            vec![
                "--params".into(),
                dir.join("missing.toml").display().to_string(),
            ],
            vec!["reading parameters".into(), "missing.toml".into()],
        ),
    ];
    for (args, want) in &cases {
        let want: Vec<&str> = want.iter().map(String::as_str).collect();
        for cmd in [&["control"][..], &["experiment", "regulate"][..]] {
            let mut c = flexlab();
            c.args(cmd).args(args).args(["--connect", &endpoint()]);
            if cmd[0] == "experiment" {
                c.arg("--out").arg(dir.join("x.mcap"));
            }
            refused(c, &want, &format!("{cmd:?} {args:?}"));
        }
    }
    for (args, want) in [
        (
            vec!["control", "--trajectory", trajectory.to_str().unwrap_or("")],
            "traj.csv",
        ),
        (
            vec!["control", "--max-position", "nan"],
            "--max-position NaN",
        ),
        (
            vec!["control", "--max-innovation=-1"],
            "--max-innovation -1",
        ),
        (
            vec![
                "experiment",
                "track",
                "--trajectory",
                trajectory.to_str().unwrap_or(""),
            ],
            "traj.csv",
        ),
        (
            vec!["experiment", "actuator", "--cal-mass", "nan"],
            "--cal-mass NaN",
        ),
        (
            vec!["experiment", "actuator", "--cal-mass", "1e9"],
            "--cal-mass 1000000000",
        ),
    ] {
        let mut c = flexlab();
        c.args(&args).args(["--connect", &endpoint()]);
        if args[0] == "experiment" {
            c.arg("--out").arg(dir.join("x.mcap"));
        }
        refused(c, &[want], &format!("{args:?}"));
    }
    assert!(!dir.join("x.mcap").exists(), "nothing was recorded");
}
