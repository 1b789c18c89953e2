//! `flexlab inspect` and `flexlab replay` on files that stay whole: an undecodable message
//! is counted on its channel without calling the file incomplete, and a restarted rig is a
//! restart (a new run of the accounting, a new replay segment), not duplicates.

mod common;

use std::path::PathBuf;

use common::flexlab;

fn corpus(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/corpus")
        .join(name)
}

#[test]
fn an_undecodable_message_does_not_make_a_file_incomplete() {
    let f = corpus("undecodable-message.mcap");
    let out = flexlab().arg("inspect").arg(&f).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{text}");
    assert!(text.contains("complete: yes"), "{text}");
    assert!(text.contains("skipped:  2 undecodable messages"), "{text}");
    let out = flexlab()
        .args(["inspect", "--json"])
        .arg(&f)
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let cur = &v["channels"]["flexlab/lab1/actuator/current"];
    assert_eq!(
        (cur["messages"].as_u64(), cur["undecodable"].as_u64()),
        (Some(300), Some(2))
    );
    assert_eq!(cur["missing"], 0);
    assert_eq!(cur["duplicates"], 0);
    // Replay: every sample, exit 0, the skipped messages named.
    let out = flexlab()
        .args(["replay", "--convergence", "0"])
        .arg(&f)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    assert!(
        err.contains("message 302") && err.contains("undecodable"),
        "{err}"
    );
}

#[test]
fn a_restart_is_counted_as_a_restart_not_as_duplicates() {
    let f = corpus("restart-from-zero.mcap");
    let out = flexlab()
        .args(["inspect", "--json"])
        .arg(&f)
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["restarts"], 1);
    for (key, c) in v["channels"].as_object().unwrap() {
        assert_eq!(c["duplicates"], 0, "{key}");
        assert_eq!(c["missing"], 0, "{key}");
    }
    let enc = &v["channels"]["flexlab/lab1/actuator/encoder"];
    assert!(
        (enc["rate_hz"].as_f64().unwrap() - 1000.0).abs() < 1.0,
        "{enc}"
    );
    let out = flexlab()
        .arg("replay")
        .arg("--verify")
        .arg(&f)
        .output()
        .unwrap();
    let table = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{table}");
    let header = table.lines().next().unwrap();
    assert!(
        header.contains("segs") && header.contains("restarts"),
        "{header}"
    );
    let row: Vec<&str> = table.lines().nth(1).unwrap().split_whitespace().collect();
    // session, samples, gaps, segments, restarts
    assert_eq!(&row[1..5], ["400", "0", "2", "1"], "{table}");
}
