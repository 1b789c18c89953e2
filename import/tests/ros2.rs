//! A ROS 2 bag written here (rosbag2-style MCAP: `ros2msg` schemas, little-endian CDR
//! payloads) from a simulated session — `sensor_msgs/JointState` (position, velocity,
//! effort = the current), `std_msgs/Float64` (the command) and `std_msgs/Float64MultiArray`
//! (the chain masses' positions) — imports into a session that replays to the same
//! figures bit for bit. The Python-written bag (`mcap-ros2-support`) is in
//! `cli/tests/import.rs`.

mod common;
use common::*;

use std::collections::BTreeMap;
use std::path::Path;

use flexlab_import::ros2::msgdef::known;
use re_cdr::{CdrWriter, LittleEndian};

fn cdr(f: impl FnOnce(&mut CdrWriter<'_, LittleEndian>)) -> Vec<u8> {
    let mut body = Vec::new();
    f(&mut CdrWriter::<LittleEndian>::new(&mut body));
    let mut p = vec![0u8, 1, 0, 0];
    p.extend_from_slice(&body);
    p
}

/// Write `rows` as a bag; `skip` drops the JointState of those indexes.
fn write_bag(path: &Path, rows: &[Row], skip: &[u64]) {
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(path).unwrap(),
    ))
    .unwrap();
    let js = w
        .add_schema(
            "sensor_msgs/msg/JointState",
            "ros2msg",
            known::joint_state().as_bytes(),
        )
        .unwrap();
    let f64s = w
        .add_schema(
            "std_msgs/msg/Float64",
            "ros2msg",
            known::float64().as_bytes(),
        )
        .unwrap();
    let arr = w
        .add_schema(
            "std_msgs/msg/Float64MultiArray",
            "ros2msg",
            known::float64_multi_array().as_bytes(),
        )
        .unwrap();
    let md = BTreeMap::new();
    let c_js = w.add_channel(js, "/joint_states", "cdr", &md).unwrap();
    let c_cmd = w.add_channel(f64s, "/motor/command", "cdr", &md).unwrap();
    let c_arr = w.add_channel(arr, "/chain/positions", "cdr", &md).unwrap();
    for (seq, r) in rows.iter().enumerate() {
        let t = r.time_ns + 1_700_000_000_000_000_000;
        let head = |channel_id| mcap::records::MessageHeader {
            channel_id,
            sequence: seq as u32,
            log_time: t,
            publish_time: t,
        };
        if !skip.contains(&r.index) {
            let p = cdr(|w| {
                w.write_i32((t / 1_000_000_000) as i32);
                w.write_u32((t % 1_000_000_000) as u32);
                w.write_string("rig");
                w.write_sequence_length(2);
                w.write_string("mover");
                w.write_string("tip");
                for v in [[r.position, r.aux[2]], [r.velocity, 0.0], [r.current, 0.0]] {
                    w.write_sequence_length(2);
                    for x in v {
                        w.write_f64(x);
                    }
                }
            });
            w.write_to_known_channel(&head(c_js), &p).unwrap();
        }
        let p = cdr(|w| w.write_f64(0.0));
        w.write_to_known_channel(&head(c_cmd), &p).unwrap();
        let p = cdr(|w| {
            w.write_sequence_length(1);
            w.write_string("mass");
            w.write_u32(3);
            w.write_u32(1);
            w.write_u32(0);
            w.write_sequence_length(r.aux.len());
            for x in &r.aux {
                w.write_f64(*x);
            }
        });
        w.write_to_known_channel(&head(c_arr), &p).unwrap();
    }
    w.finish().unwrap();
}

const MAPPING: &str = r#"
[source]
format = "ros2"
[time]
stamp = "header"
topic = "/joint_states"
[timing]
policy = "reject"
[experiment]
kind = "regulate"
[signals.current]
topic = "/joint_states"
field = "effort"
joint = "mover"
[signals.position]
topic = "/joint_states"
field = "position[0]"
[signals.velocity]
topic = "/joint_states"
field = "velocity"
joint = "mover"
[signals.command]
topic = "/motor/command"
field = "data"
[[signals.truth]]
topic = "/chain/positions"
field = "data[0]"
[[signals.truth]]
topic = "/chain/positions"
field = "data[1]"
[[signals.truth]]
topic = "/chain/positions"
field = "data[2]"
"#;

#[test]
fn a_bag_imports_and_replays_to_the_same_figures() {
    let d = temp_dir("bag");
    let orig = d.join("orig.mcap");
    let rows = original(&orig, 1200);
    let bag = d.join("run.mcap");
    write_bag(&bag, &rows, &[]);
    let out = d.join("imported.mcap");
    let r = import_with(&bag, MAPPING, rig_of(&orig), &out).unwrap();
    assert_eq!(r.timing.samples, 1200);
    assert!(!r.timing.has_defects(), "{:?}", r.timing);
    // Every sample's signals came through bit for bit.
    let got = rows_of(&out);
    assert_eq!(got.len(), rows.len());
    for (a, b) in got.iter().zip(&rows) {
        assert_eq!(a, b);
    }
    let (a, b) = (replay(&orig), replay(&out));
    assert_eq!(a.summary, b.summary);
    assert!(a.summary.masses.iter().all(|m| m.samples > 0));
    assert_eq!(b.experiment.as_deref(), Some("regulate"));
}

fn rows_of(p: &Path) -> Vec<Row> {
    rows(p)
}

#[test]
fn missing_messages_in_a_bag_are_reported_and_rejected() {
    let d = temp_dir("bag-gaps");
    let orig = d.join("orig.mcap");
    let rows = original(&orig, 300);
    let bag = d.join("gappy.mcap");
    write_bag(&bag, &rows, &[100, 101, 102]);
    let out = d.join("imported.mcap");
    let e = import_with(&bag, MAPPING, rig_of(&orig), &out)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("3 sample(s) missing") && e.contains("on /joint_states"),
        "{e}"
    );
    assert!(!out.exists(), "a failed import leaves no session");
    let keep = MAPPING.replace("policy = \"reject\"", "policy = \"keep\"");
    let r = import_with(&bag, &keep, rig_of(&orig), &out).unwrap();
    assert_eq!(r.timing.missing, 3);
    assert_eq!(r.timing.missing_ranges, vec![(100, 102)]);
    let rep = replay(&out);
    assert_eq!(rep.gaps, vec![(100, 102)]);
    // A topic the bag does not have: `reject` stops at the first row without its value,
    // `keep` reads on and names the topic at the end.
    let wrong = MAPPING.replace("/motor/command", "/motor/cmd");
    let e = import_with(&bag, &wrong, rig_of(&orig), &out)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("message 1 on /joint_states: no value for `/motor/cmd data`"),
        "{e}"
    );
    let wrong = keep.replace("/motor/command", "/motor/cmd");
    let e = import_with(&bag, &wrong, rig_of(&orig), &out)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no topic `/motor/cmd` in the bag"), "{e}");
}
