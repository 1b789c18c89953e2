//! `flexlab import` as a user runs it: a recorded session's replay outputs (Parquet, CSV)
//! imported back replay to the same figures and the same per-sample outputs, bit for bit;
//! a ROS 2 bag written by the Python `mcap-ros2-support` writer imports and replays; a
//! log with timing defects fails `reject` with exit 2 naming the row; outputs are not
//! overwritten without `--force`.

mod common;
use common::*;

use std::path::{Path, PathBuf};

use flexlab_model::RigConfig;
use flexlab_pipeline::PipelineParams;
use flexlab_replay::simulated::SimulatedSession;

struct Setup {
    dir: PathBuf,
    orig: PathBuf,
    rig: PathBuf,
    params: PathBuf,
    /// The original's replay outputs.
    out: PathBuf,
}

/// A simulated session, its rig file, parameters to replay with, and its replay outputs.
fn setup(name: &str, samples: u64) -> Setup {
    let dir = temp_dir(name);
    let orig = dir.join("orig.mcap");
    SimulatedSession::lab("lab1", "t")
        .write(&orig, samples)
        .unwrap();
    let s = flexlab_recorder::read_session(&orig).unwrap();
    let rig = dir.join("rig.toml");
    std::fs::write(&rig, s.rig_config().unwrap()).unwrap();
    let params = dir.join("params.toml");
    let p = PipelineParams::from_truth(&RigConfig::lab());
    std::fs::write(&params, toml::to_string(&p).unwrap()).unwrap();
    let out = dir.join("orig-out");
    replay_out(&orig, &params, &out);
    Setup {
        dir,
        orig,
        rig,
        params,
        out,
    }
}

fn replay_out(session: &Path, params: &Path, out: &Path) {
    let o = flexlab()
        .args(["replay", "--quiet", "--params"])
        .arg(params)
        .arg("--out")
        .arg(out)
        .arg(session)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// The mapping of `flexlab replay --out`'s columns back to a session.
const REPLAY_COLUMNS: &str = r#"
[time]
column = "time_s"
[timing]
policy = "reject"
[experiment]
kind = "regulate"
controller = "lqr"
[signals.current]
column = "current"
[signals.position]
column = "position"
[signals.velocity]
column = "velocity"
[[signals.truth]]
column = "x1_true"
[[signals.truth]]
column = "x2_true"
[[signals.truth]]
column = "x3_true"
"#;

fn import(
    input: &Path,
    mapping: &Path,
    rig: &Path,
    out: &Path,
    extra: &[&str],
) -> std::process::Output {
    flexlab()
        .arg("import")
        .arg(input)
        .arg("--mapping")
        .arg(mapping)
        .arg("--rig")
        .arg(rig)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

/// The CSV `text` with the column named `name` removed from every row.
fn without_column(text: &str, name: &str) -> Vec<Vec<String>> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let drop = header.iter().position(|h| *h == name).expect("the column");
    std::iter::once(header.join(","))
        .chain(lines.map(str::to_string))
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| *i != drop)
                .map(|(_, f)| f.to_string())
                .collect()
        })
        .collect()
}

fn metrics(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn replay_outputs_imported_back_replay_to_the_same_figures() {
    let s = setup("roundtrip", 1500);
    let mapping = s.dir.join("map.toml");
    std::fs::write(&mapping, REPLAY_COLUMNS).unwrap();
    let want = metrics(&s.out.join("orig.metrics.json"));
    let want_csv = std::fs::read_to_string(s.out.join("orig.csv")).unwrap();
    assert!(want["summary"]["masses"][0]["samples"].as_u64().unwrap() > 0);
    for ext in ["parquet", "csv"] {
        let session = s.dir.join(format!("from-{ext}.mcap"));
        let o = import(
            &s.out.join(format!("orig.{ext}")),
            &mapping,
            &s.rig,
            &session,
            &[],
        );
        assert!(
            o.status.success(),
            "{ext}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(
            text.contains("1500 samples") && text.contains("0 missing samples"),
            "{text}"
        );
        let out = s.dir.join(format!("from-{ext}-out"));
        replay_out(&session, &s.params, &out);
        let got = metrics(&out.join(format!("from-{ext}.metrics.json")));
        // Bit for bit (serde_json writes every f64 in its round-trip form): both the Parquet
        // values and the CSV's shortest round-trip text read back exactly.
        assert_eq!(got["summary"], want["summary"], "{ext}");
        assert_eq!(got["gaps"], want["gaps"], "{ext}");
        assert_eq!(got["experiment"], "regulate");
        // Every column bit for bit but `mode`: the controller's mode is logged on its
        // estimate channel, which a lab log does not carry (the replay of the import names
        // its own law instead).
        let got_csv = std::fs::read_to_string(out.join(format!("from-{ext}.csv"))).unwrap();
        assert_eq!(
            without_column(&got_csv, "mode"),
            without_column(&want_csv, "mode"),
            "{ext}: the replayed samples differ"
        );
    }
    // The imported session feeds `compare` like a recorded one.
    let o = flexlab()
        .arg("compare")
        .arg(&s.orig)
        .arg(s.dir.join("from-parquet.mcap"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("from-parquet.mcap"), "{text}");
}

#[test]
fn timing_defects_fail_reject_with_exit_2_and_outputs_need_force() {
    let s = setup("reject", 300);
    let mapping = s.dir.join("map.toml");
    std::fs::write(&mapping, REPLAY_COLUMNS).unwrap();
    // Drop the rows of samples 100..=104 from the CSV (line 2 is sample 0).
    let csv = std::fs::read_to_string(s.out.join("orig.csv")).unwrap();
    let kept: Vec<&str> = csv
        .lines()
        .enumerate()
        .filter(|(i, _)| !(101..=105).contains(i))
        .map(|(_, l)| l)
        .collect();
    let gappy = s.dir.join("gappy.csv");
    std::fs::write(&gappy, kept.join("\n")).unwrap();
    let out = s.dir.join("g.mcap");
    let o = import(&gappy, &mapping, &s.rig, &out, &[]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("gappy.csv line 102") && err.contains("5 sample(s) missing"),
        "{err}"
    );
    assert!(!out.exists());
    // Resampled instead: a regular session, the filled samples said.
    let o = import(
        &gappy,
        &mapping,
        &s.rig,
        &out,
        &["--timing", "resample-linear"],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("5 samples interpolated, 5 of them in gaps"),
        "{text}"
    );
    // The output exists now: refused without --force, replaced with it.
    let o = import(&gappy, &mapping, &s.rig, &out, &["--timing", "keep"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    let o = import(
        &gappy,
        &mapping,
        &s.rig,
        &out,
        &["--timing", "keep", "--force", "--json"],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(r["timing"]["missing"], 5);
    assert_eq!(
        r["timing"]["missing_ranges"][0],
        serde_json::json!([100, 104])
    );
    // A mapping error names the file and the key, exit 2.
    std::fs::write(
        &mapping,
        REPLAY_COLUMNS.replace("policy = \"reject\"", "policy = \"drop\""),
    )
    .unwrap();
    let o = import(&gappy, &mapping, &s.rig, &s.dir.join("x.mcap"), &[]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("map.toml") && err.contains("policy"), "{err}");
}

/// Writes a rosbag2-style MCAP from the replay CSV with the official Python writer.
const WRITE_BAG: &str = r#"
import csv, sys
from mcap_ros2.writer import Writer

SEP = "\n" + "=" * 80 + "\n"
JOINT_STATE = ("std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
               "float64[] effort\n" + SEP + "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\n"
               "string frame_id\n" + SEP + "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n")
FLOAT64 = "float64 data\n"
MULTI = ("MultiArrayLayout layout\nfloat64[] data\n" + SEP + "MSG: std_msgs/MultiArrayLayout\n"
         "MultiArrayDimension[] dim\nuint32 data_offset\n" + SEP +
         "MSG: std_msgs/MultiArrayDimension\nstring label\nuint32 size\nuint32 stride\n")

src, dst = sys.argv[1], sys.argv[2]
with open(dst, "wb") as f:
    w = Writer(f)
    js = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
    f64 = w.register_msgdef("std_msgs/msg/Float64", FLOAT64)
    arr = w.register_msgdef("std_msgs/msg/Float64MultiArray", MULTI)
    epoch = 1_700_000_000 * 10**9
    with open(src) as c:
        for seq, row in enumerate(csv.DictReader(c)):
            # flexlab's CSV names each column with its unit: `current [A]` → `current`.
            row = {k.split(" [")[0]: v for k, v in row.items()}
            t = epoch + round(float(row["time_s"]) * 1e9)
            stamp = {"sec": t // 10**9, "nanosec": t % 10**9}
            w.write_message("/joint_states", js, {
                "header": {"stamp": stamp, "frame_id": "rig"},
                "name": ["mover"],
                "position": [float(row["position"])],
                "velocity": [float(row["velocity"])],
                "effort": [float(row["current"])],
            }, log_time=t, publish_time=t, sequence=seq)
            w.write_message("/motor/current", f64, {"data": float(row["current"])},
                            log_time=t, publish_time=t, sequence=seq)
            w.write_message("/chain/positions", arr, {
                "layout": {"dim": [{"label": "mass", "size": 3, "stride": 1}], "data_offset": 0},
                "data": [float(row["x%d_true" % j]) for j in (1, 2, 3)],
            }, log_time=t, publish_time=t, sequence=seq)
    w.finish()
"#;

const BAG_MAPPING: &str = r#"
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
topic = "/motor/current"
field = "data"
[signals.position]
topic = "/joint_states"
field = "position"
joint = "mover"
[signals.velocity]
topic = "/joint_states"
field = "velocity[0]"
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
fn a_bag_from_the_python_ros2_writer_imports_and_replays() {
    let Some(python) = std::env::var_os("FLEXLAB_RERUN_PYTHON") else {
        eprintln!(
            "FLEXLAB_RERUN_PYTHON not set: the Python mcap-ros2-support bag is not tested \
             (CI sets it; the Rust-written bag is tested in import/tests/ros2.rs)"
        );
        return;
    };
    let s = setup("bag", 800);
    let script = s.dir.join("write_bag.py");
    std::fs::write(&script, WRITE_BAG).unwrap();
    let bag = s.dir.join("run.mcap");
    let o = std::process::Command::new(python)
        .arg(&script)
        .arg(s.out.join("orig.csv"))
        .arg(&bag)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "the Python writer: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let mapping = s.dir.join("bag.toml");
    std::fs::write(&mapping, BAG_MAPPING).unwrap();
    let session = s.dir.join("from-bag.mcap");
    let o = import(&bag, &mapping, &s.rig, &session, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("800 samples") && text.contains("/chain/positions: 800 messages"),
        "{text}"
    );
    let out = s.dir.join("from-bag-out");
    replay_out(&session, &s.params, &out);
    let got = metrics(&out.join("from-bag.metrics.json"));
    let want = metrics(&s.out.join("orig.metrics.json"));
    assert_eq!(got["summary"], want["summary"]);
    // Every column bit for bit but the controller's `mode` (see above).
    assert_eq!(
        without_column(
            &std::fs::read_to_string(out.join("from-bag.csv")).unwrap(),
            "mode"
        ),
        without_column(
            &std::fs::read_to_string(s.out.join("orig.csv")).unwrap(),
            "mode"
        )
    );
}
