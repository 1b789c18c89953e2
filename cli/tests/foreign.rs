//! Files flexlab did not write, through the command: a ROS 2 bag is complete and `inspect`
//! lists its channels; `recover` keeps every record of it (no "torn tail"); a session with
//! an extra JSON channel or a channel without schema replays, the channel named in a note;
//! a file of foreign channels only is no session (exit 2, the channels named).

mod common;
use common::*;

use std::path::{Path, PathBuf};

fn corpus(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/corpus")
        .join(name)
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn inspect_calls_a_ros2_bag_complete_and_lists_its_channels() {
    let out = flexlab()
        .arg("inspect")
        .arg(corpus("ros2-bag.mcap"))
        .output()
        .expect("inspect");
    let (o, e) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(out.status.code(), Some(0), "{o}\n{e}");
    assert!(o.contains("complete: yes"), "{o}");
    assert!(o.contains("foreign channels"), "{o}");
    let chatter = o
        .lines()
        .find(|l| l.starts_with("/chatter"))
        .unwrap_or_else(|| panic!("no /chatter line: {o}"));
    assert!(
        chatter.contains("std_msgs/msg/String")
            && chatter.contains("ros2msg/cdr")
            && chatter.contains(" 2000 "),
        "{chatter}"
    );
    assert!(o.contains("/rosout"), "{o}");
    let json = flexlab()
        .args(["inspect", "--json"])
        .arg(corpus("ros2-bag.mcap"))
        .output()
        .expect("inspect --json");
    let v: serde_json::Value = serde_json::from_slice(&json.stdout).expect("json");
    assert_eq!(v["finished"], true);
    assert_eq!(v["foreign_channels"][0]["messages"], 2000);
    assert_eq!(v["foreign_channels"][1]["messages"], 200);
}

#[test]
fn recover_keeps_every_record_of_a_ros2_bag() {
    let dir = temp_dir("recover-ros2");
    let out_file = dir.join("bag.mcap");
    let out = flexlab()
        .arg("recover")
        .arg(corpus("ros2-bag.mcap"))
        .arg(&out_file)
        .output()
        .expect("recover");
    let o = text(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{o}\n{}", text(&out.stderr));
    assert!(o.contains("kept 2200 messages"), "{o}");
    assert!(o.contains("read to the end"), "{o}");
    assert!(o.contains("0 bytes of torn tail"), "{o}");
    assert!(
        o.contains("kept foreign channel /chatter (2000 messages"),
        "{o}"
    );
    // The rebuilt file lists the same channels and counts.
    let again = flexlab()
        .args(["inspect", "--json"])
        .arg(&out_file)
        .output()
        .expect("inspect");
    let v: serde_json::Value = serde_json::from_slice(&again.stdout).expect("json");
    assert_eq!(v["finished"], true);
    assert_eq!(v["foreign_channels"][0]["topic"], "/chatter");
    assert_eq!(v["foreign_channels"][0]["messages"], 2000);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_extra_channel_does_not_stop_replay() {
    for (file, channel, why) in [
        ("annotation-channel.mcap", "lab/annotations", "json"),
        (
            "schemaless-channel.mcap",
            "/camera/raw",
            "no schema (schema id 0)",
        ),
    ] {
        let out = flexlab()
            .args(["replay", "--json"])
            .arg(corpus(file))
            .output()
            .expect("replay");
        let e = text(&out.stderr);
        assert_eq!(out.status.code(), Some(0), "{file}: {e}");
        assert!(
            e.contains(&format!("skipped foreign channel {channel}")) && e.contains(why),
            "{file}: {e}"
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
        assert_eq!(v[0]["report"]["summary"]["frames"], 300, "{file}");
    }
}

#[test]
fn a_file_of_foreign_channels_only_is_refused_naming_them() {
    let out = flexlab()
        .arg("replay")
        .arg(corpus("ros2-bag.mcap"))
        .output()
        .expect("replay");
    let e = text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{e}");
    assert!(
        e.contains("no flexlab samples, only foreign channels")
            && e.contains("/chatter")
            && !e.contains("panicked"),
        "{e}"
    );
}
