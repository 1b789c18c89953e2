//! `flexlab replay` / `inspect` / `identify` as a user runs them on session files.

mod common;
use common::*;

use std::path::Path;

use flexlab_replay::simulated::SimulatedSession;

/// An online LQR session; `flip` flips the lowest bit of one logged state entry.
fn online(path: &Path, samples: u64, flip: Option<(u64, usize)>) {
    SimulatedSession::lab("lab1", "t")
        .tamper_estimates(|k, est| {
            if let Some((_, j)) = flip.filter(|&(at, _)| at == k) {
                est[j] = f64::from_bits(est[j].to_bits() ^ 1);
            }
        })
        .write(path, samples)
        .unwrap();
}

#[test]
fn verify_passes_on_an_online_log_and_names_a_flipped_bit() {
    let d = temp_dir("verify");
    let good = d.join("good.mcap");
    let bad = d.join("bad.mcap");
    online(&good, 1500, None);
    online(&bad, 1500, Some((777, 6)));
    let out = flexlab()
        .args(["replay", "--verify", "--quiet"])
        .arg(&good)
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = flexlab()
        .args(["replay", "--verify", "--quiet"])
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("sample 777") && err.contains("state[6]"),
        "{err}"
    );
}

#[test]
fn two_replays_write_identical_outputs_and_several_files_run_together() {
    let d = temp_dir("outputs");
    let a = d.join("a.mcap");
    let b = d.join("b.mcap");
    online(&a, 1200, None);
    online(&b, 800, None);
    let run = |out: &Path| {
        let o = flexlab()
            .args(["replay", "--quiet", "--out"])
            .arg(out)
            .arg(&a)
            .arg(&b)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let (o1, o2) = (d.join("o1"), d.join("o2"));
    run(&o1);
    run(&o2);
    let mut compared = 0;
    for e in std::fs::read_dir(&o1).unwrap() {
        let name = e.unwrap().file_name();
        let n = name.to_string_lossy();
        // Rerun stamps its own time-and-random ids (recording, chunks, rows) into .rrd
        // files and batches chunks asynchronously: the bytes differ, the content must not.
        // With the Rerun CLI of the matching version (`FLEXLAB_RERUN_BIN`, set by CI), its
        // own comparison judges that, ignoring the order of chunks.
        if n.ends_with(".rrd") {
            assert!(std::fs::metadata(o1.join(&name)).unwrap().len() > 1000);
            match std::env::var_os("FLEXLAB_RERUN_BIN") {
                Some(rerun) => {
                    let c = std::process::Command::new(rerun)
                        .args(["rrd", "compare", "--unordered"])
                        .arg(o1.join(&name))
                        .arg(o2.join(&name))
                        .output()
                        .expect("running rerun rrd compare");
                    assert!(
                        c.status.success(),
                        "{n}: the two replays' recordings differ:\n{}",
                        String::from_utf8_lossy(&c.stderr)
                    );
                    compared += 1;
                }
                None => eprintln!("FLEXLAB_RERUN_BIN not set: {n} not compared"),
            }
            continue;
        }
        assert_eq!(
            std::fs::read(o1.join(&name)).unwrap(),
            std::fs::read(o2.join(&name)).unwrap(),
            "{n}"
        );
        compared += 1;
    }
    for f in [
        "a.parquet",
        "a.csv",
        "a.estimates.mcap",
        "a_mass3.png",
        "b.metrics.json",
        "summary.json",
    ] {
        assert!(o1.join(f).exists(), "{f}");
    }
    assert!(compared >= 18, "{compared}");
    // The CSV has one row per sample and the expected columns.
    let csv = std::fs::read_to_string(o1.join("b.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    for c in [
        "index",
        "time",
        "current",
        "command_replayed",
        "command_logged",
        "x3_hat",
        "x3_true",
        "x3_err",
        "v3_ref",
        "reaction_force_ref",
    ] {
        // Each column named with its unit, `name [unit]`, where it has one.
        assert!(
            header
                .split(',')
                .any(|h| h == c || h.strip_prefix(c).is_some_and(|u| u.starts_with(" ["))),
            "{header}"
        );
    }
    assert_eq!(csv.lines().count(), 801);
}

#[test]
fn inspect_reports_channels_and_a_torn_file() {
    let d = temp_dir("inspect");
    let f = d.join("s.mcap");
    online(&f, 1000, None);
    let out = flexlab()
        .args(["inspect", "--json"])
        .arg(&f)
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let enc = &v["channels"]["flexlab/lab1/actuator/encoder"];
    assert_eq!(enc["messages"], 1000);
    assert!((enc["rate_hz"].as_f64().unwrap() - 1000.0).abs() < 1.0);
    assert!(v["metadata"]["flexlab.pipeline"]["coefficients"].is_string());
    let bytes = std::fs::read(&f).unwrap();
    let torn = d.join("torn.mcap");
    std::fs::write(&torn, &bytes[..bytes.len() / 2]).unwrap();
    let out = flexlab().arg("inspect").arg(&torn).output().unwrap();
    assert_eq!(out.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&out.stdout).contains("flexlab recover"));
}

/// What is not a session file at all (a folder, another kind of file) is a usage error
/// (exit 2) that says what the argument is, from `replay` and `inspect` alike — not a
/// damaged session to recover or a partial replay.
#[test]
fn a_folder_or_a_file_of_another_kind_is_a_clear_usage_error() {
    let d = temp_dir("not-sessions");
    let other = d.join("notes.txt");
    std::fs::write(&other, "not a recording\n").unwrap();
    for cmd in ["replay", "inspect"] {
        let out = flexlab().arg(cmd).arg(&d).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{cmd} folder: {err}");
        assert!(err.contains("a folder, not a session file"), "{cmd}: {err}");
        let out = flexlab().arg(cmd).arg(&other).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{cmd} text file: {err}");
        assert!(err.contains("not an MCAP file"), "{cmd}: {err}");
        assert!(!err.contains("replayed what was readable"), "{cmd}: {err}");
        assert!(
            !String::from_utf8_lossy(&out.stdout).contains("recover"),
            "{cmd}"
        );
    }
}

/// A quoted glob is expanded by flexlab itself (sorted; an error when nothing matches), and
/// a file that gives no replay leaves no outputs behind.
#[test]
fn a_quoted_glob_replays_its_matches_and_a_failed_file_leaves_no_outputs() {
    let d = temp_dir("glob");
    online(&d.join("b.mcap"), 300, None);
    online(&d.join("a.mcap"), 200, None);
    std::fs::write(d.join("notes.mcap"), "not a recording\n").unwrap();
    let pattern = d.join("[ab].mcap");
    let out = flexlab()
        .args(["replay", "--quiet", "--json", "--out"])
        .arg(d.join("out"))
        .arg(&pattern)
        .arg(d.join("notes.mcap"))
        .output()
        .unwrap();
    // Two replays and one failure: exit 3 (some files failed).
    assert_eq!(
        out.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let files: Vec<&str> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|j| j["file"].as_str().unwrap())
        .collect();
    let a = d.join("a.mcap").display().to_string();
    let b = d.join("b.mcap").display().to_string();
    assert_eq!(files, [a.as_str(), b.as_str()]);
    assert_eq!(v[0]["report"]["summary"]["frames"], 200);
    assert!(d.join("out/a.parquet").exists() && d.join("out/b.rrd").exists());
    let stray: Vec<_> = std::fs::read_dir(d.join("out"))
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("notes"))
        .collect();
    assert!(stray.is_empty(), "outputs of the failed file: {stray:?}");
    let none = flexlab()
        .args(["replay", "--quiet"])
        .arg(d.join("*.parquet"))
        .output()
        .unwrap();
    assert_eq!(none.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&none.stderr).contains("no file matches"));
}

/// The online session `src` rewritten into `dst` as a recorder that let forged records
/// through writes it (every record kept, times and indexes as received), `inject(m, w)`
/// called after each genuine record `m`. Without `close`, the file is left as a killed
/// recorder leaves it: every chunk whole, no summary and no footer.
fn forged_copy(
    src: &Path,
    dst: &Path,
    close: bool,
    inject: impl Fn(&flexlab_recorder::RecordedMessage, &mut flexlab_recorder::SessionWriter),
) {
    use flexlab_recorder::{metadata, SessionInfo, SessionReader, SessionWriter};
    let mut reader = SessionReader::open(src).unwrap();
    let messages: Vec<_> = reader.by_ref().map(|m| m.unwrap()).collect();
    let md = reader.metadata().to_vec();
    let mut info = SessionInfo::new("hostile", 0);
    info.rig_id = Some("lab1".into());
    let mut w = SessionWriter::create(dst, info).unwrap();
    for r in &md {
        match r.name.as_str() {
            metadata::RIG => w.set_rig_config(&r.metadata["toml"]).unwrap(),
            "flexlab.experiment" | "flexlab.pipeline" => {
                w.write_raw_metadata(&r.name, r.metadata.clone()).unwrap()
            }
            _ => {}
        }
    }
    for m in &messages {
        w.write(
            m.topic(),
            "lab1",
            m.log_time_ns,
            m.time_ns,
            m.index,
            &m.payload,
        )
        .unwrap();
        inject(m, &mut w);
    }
    if close {
        w.finish().unwrap();
        return;
    }
    w.flush().unwrap();
    drop(w);
    // Cut before the data-end record, should the writer have written more.
    let bytes = std::fs::read(dst).unwrap();
    let mut pos = 8;
    while pos + 9 <= bytes.len() && bytes[pos] != 0x0F {
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap());
        pos += 9 + len as usize;
    }
    std::fs::write(dst, &bytes[..pos.min(bytes.len())]).unwrap();
}

/// A forged actuator record (current, encoder) at `index`, received with `m`.
fn forge(
    w: &mut flexlab_recorder::SessionWriter,
    m: &flexlab_recorder::RecordedMessage,
    topic: flexlab_recorder::Topic,
    index: u64,
    time_ns: u64,
    value: f64,
) {
    use flexlab_schemas::{ActuatorEncoder, MotorCurrent};
    use prost::Message;
    let payload = match topic {
        flexlab_recorder::Topic::ActuatorCurrent => {
            MotorCurrent::new(index, time_ns, value).encode_to_vec()
        }
        _ => ActuatorEncoder::new(index, time_ns, value, 0.0).encode_to_vec(),
    };
    w.write(topic, "lab1", m.log_time_ns, time_ns, index, &payload)
        .unwrap();
}

/// `flexlab replay --verify --json` of `path`: exit status, report, stderr.
fn replay_json(path: &Path) -> (Option<i32>, serde_json::Value, String) {
    let out = flexlab()
        .args(["replay", "--verify", "--json", "--convergence", "0"])
        .arg(path)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {err}"));
    (out.status.code(), v[0]["report"].clone(), err)
}

const GENUINE: u64 = 2000;
const TS_NS: u64 = 1_000_000;

/// Forged records that do not continue the stream — one current far ahead, a burst of 20
/// forged samples 300 ahead with other values — are quarantined and counted, and cost no
/// genuine frame: every sample replays, bit for bit as logged (exit 0).
#[test]
fn forged_records_cost_no_genuine_frame() {
    use flexlab_recorder::Topic;
    let d = temp_dir("forged");
    let good = d.join("good.mcap");
    online(&good, GENUINE, None);
    let far = d.join("far.mcap");
    forged_copy(&good, &far, true, |m, w| {
        if m.topic() == Topic::ActuatorCurrent && m.index == 700 {
            let k = m.index + 100_000;
            forge(w, m, Topic::ActuatorCurrent, k, k * TS_NS, 0.3);
        }
    });
    let burst = d.join("burst.mcap");
    forged_copy(&good, &burst, true, |m, w| {
        if m.topic() == Topic::ActuatorEncoder && m.index == 900 {
            for j in 0..20 {
                let k = m.index + 300 + j;
                forge(w, m, Topic::ActuatorCurrent, k, k * TS_NS, 2.0);
                forge(w, m, Topic::ActuatorEncoder, k, k * TS_NS, 0.05);
            }
        }
    });
    for (file, forged) in [(&far, 1), (&burst, 40)] {
        let (status, r, err) = replay_json(file);
        assert_eq!(status, Some(0), "{file:?}: {err}");
        assert_eq!(r["summary"]["frames"], GENUINE, "{file:?}: {err}");
        assert_eq!(r["summary"]["verified_samples"], GENUINE, "{file:?}");
        assert!(r["summary"]["first_difference"].is_null(), "{file:?}");
        assert_eq!(
            r["gaps"].as_array().unwrap().len(),
            0,
            "{file:?}: {}",
            r["gaps"]
        );
        let c = &r["records"];
        assert_eq!(c["quarantined"], forged, "{file:?}: {c}");
        assert_eq!(
            (c["late"].as_u64(), c["conflicts"].as_u64()),
            (Some(0), Some(0))
        );
        let sum: u64 = [
            "framed",
            "incomplete",
            "duplicates",
            "late",
            "non_finite",
            "quarantined",
            "conflicts",
        ]
        .iter()
        .map(|k| c[*k].as_u64().unwrap())
        .sum();
        assert_eq!(c["records"].as_u64(), Some(sum), "{file:?}: {c}");
        assert!(
            err.contains("quarantined") && err.contains("flexlab/lab1/actuator/current"),
            "{file:?}: {err}"
        );
    }
}

/// A conflicting payload for one index (a forged copy of the current stamped like the
/// rig's): counted as a conflict, the sample left out as a gap, said with the channel and
/// both records, exit 3. Never picked silently.
#[test]
fn a_conflicting_payload_is_never_picked_silently() {
    use flexlab_recorder::Topic;
    let d = temp_dir("conflict");
    let good = d.join("good.mcap");
    online(&good, GENUINE, None);
    let bad = d.join("conflict.mcap");
    forged_copy(&good, &bad, true, |m, w| {
        if m.topic() == Topic::ActuatorCurrent && m.index == 1234 {
            forge(w, m, Topic::ActuatorCurrent, m.index, m.time_ns, 0.25);
        }
    });
    let out = flexlab()
        .args(["replay", "--json", "--convergence", "0"])
        .arg(&bad)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{err}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let r = &v[0]["report"];
    assert_eq!(r["records"]["conflicts"], 1);
    assert_eq!(r["summary"]["frames"], GENUINE - 1);
    assert_eq!(r["gaps"], serde_json::json!([[1234, 1234]]));
    assert!(
        err.contains(
            "conflicting records for sample 1234 on channel flexlab/lab1/actuator/current: records"
        ) && err.contains("sample 1234 left out (a gap)"),
        "{err}"
    );
}

/// A killed recorder's file (no summary, no footer): replayed in full, but exit 3 with a
/// warning that the file is incomplete and how to complete it — as `inspect` says
/// "complete: NO".
#[test]
fn a_file_without_summary_replays_with_status_3_and_says_so() {
    let d = temp_dir("no-summary");
    let good = d.join("good.mcap");
    online(&good, GENUINE, None);
    let cut = d.join("cut.mcap");
    forged_copy(&good, &cut, false, |_, _| {});
    let inspect = flexlab().arg("inspect").arg(&cut).output().unwrap();
    assert!(String::from_utf8_lossy(&inspect.stdout).contains("complete: NO"));
    let (status, r, err) = replay_json(&cut);
    assert_eq!(status, Some(3), "{err}");
    assert_eq!(r["incomplete"], true);
    assert_eq!(r["summary"]["verified_samples"], GENUINE, "{err}");
    assert!(
        err.contains("the file is incomplete") && err.contains("flexlab recover"),
        "{err}"
    );
    // The complete file: exit 0, no such warning.
    let (status, r, err) = replay_json(&good);
    assert_eq!(status, Some(0), "{err}");
    assert_eq!(r["incomplete"], false);
    assert!(!err.contains("incomplete"), "{err}");
}
