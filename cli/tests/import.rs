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
column = "time"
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
[signals.command]
column = "command_logged"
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
    without_columns(text, &[name])
}

/// The CSV's cells without the columns `names`.
fn without_columns(text: &str, names: &[&str]) -> Vec<Vec<String>> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let drop: Vec<usize> = names
        .iter()
        .map(|n| {
            header
                .iter()
                .position(|h| h == n || h.starts_with(&format!("{n} [")))
                .expect("the column")
        })
        .collect();
    std::iter::once(header.join(","))
        .chain(lines.map(str::to_string))
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| !drop.contains(i))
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
            t = epoch + round(float(row["time"]) * 1e9)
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
    // Every column bit for bit but the controller's `mode` (see above) and the logged
    // command, which the bag does not carry (its messages are the current, the encoder
    // and the chain positions).
    let skip = ["mode", "command_logged", "command_saturated_logged"];
    assert_eq!(
        without_columns(
            &std::fs::read_to_string(out.join("from-bag.csv")).unwrap(),
            &skip
        ),
        without_columns(
            &std::fs::read_to_string(s.out.join("orig.csv")).unwrap(),
            &skip
        )
    );
}

/// A ROS 2 bag with **uncompressed chunks** and no CRCs, written here byte by byte (the
/// MCAP specification's records; no mcap crate among this crate's dependencies):
/// `std_msgs/msg/Float64` on `/current`, `/position` and `/velocity`, one message each per
/// millisecond, 50 samples a chunk. Returns the bag and the offset of the length field of
/// the last message record of the first chunk.
fn uncompressed_bag(samples: u64) -> (Vec<u8>, usize) {
    fn record(out: &mut Vec<u8>, opcode: u8, body: &[u8]) {
        out.push(opcode);
        out.extend_from_slice(&(body.len() as u64).to_le_bytes());
        out.extend_from_slice(body);
    }
    fn string(out: &mut Vec<u8>, s: &str) {
        out.extend_from_slice(&(s.len() as u32).to_le_bytes());
        out.extend_from_slice(s.as_bytes());
    }
    const MAGIC: &[u8] = b"\x89MCAP0\r\n";
    let mut f = MAGIC.to_vec();
    let mut b = Vec::new();
    string(&mut b, "ros2");
    string(&mut b, "flexlab cli test");
    record(&mut f, 0x01, &b);
    b.clear();
    b.extend_from_slice(&1u16.to_le_bytes());
    string(&mut b, "std_msgs/msg/Float64");
    string(&mut b, "ros2msg");
    string(&mut b, "float64 data");
    record(&mut f, 0x03, &b);
    let topics = ["/current", "/position", "/velocity"];
    for (id, topic) in (1u16..).zip(topics) {
        b.clear();
        b.extend_from_slice(&id.to_le_bytes());
        b.extend_from_slice(&1u16.to_le_bytes());
        string(&mut b, topic);
        string(&mut b, "cdr");
        b.extend_from_slice(&0u32.to_le_bytes()); // no channel metadata
        record(&mut f, 0x04, &b);
    }
    let mut length_field = 0;
    for chunk_start in (0..samples).step_by(50) {
        let mut records = Vec::new();
        let ks = chunk_start..samples.min(chunk_start + 50);
        let (t0, t1) = (ks.start * 1_000_000, (ks.end - 1) * 1_000_000);
        for k in ks {
            let t = 1_767_225_600_000_000_000 + k * 1_000_000;
            for (id, scale) in (1u16..).zip([0.1, 1e-3, -1e-2]) {
                b.clear();
                b.extend_from_slice(&id.to_le_bytes());
                b.extend_from_slice(&(k as u32).to_le_bytes());
                b.extend_from_slice(&t.to_le_bytes());
                b.extend_from_slice(&t.to_le_bytes());
                b.extend_from_slice(&[0, 1, 0, 0]);
                b.extend_from_slice(&(scale * (k as f64 * 0.01).sin()).to_le_bytes());
                if chunk_start == 0 {
                    // Where this record's length will be in the file: after the chunk's
                    // record head (9 bytes) and fixed fields (40), and the records so far.
                    length_field = f.len() + 9 + 40 + records.len() + 1;
                }
                record(&mut records, 0x05, &b);
            }
        }
        let mut chunk = Vec::new();
        chunk.extend_from_slice(&(1_767_225_600_000_000_000 + t0).to_le_bytes());
        chunk.extend_from_slice(&(1_767_225_600_000_000_000 + t1).to_le_bytes());
        chunk.extend_from_slice(&(records.len() as u64).to_le_bytes());
        chunk.extend_from_slice(&0u32.to_le_bytes()); // CRC: not computed
        string(&mut chunk, ""); // uncompressed
        chunk.extend_from_slice(&(records.len() as u64).to_le_bytes());
        chunk.extend_from_slice(&records);
        record(&mut f, 0x06, &chunk);
    }
    record(&mut f, 0x0f, &0u32.to_le_bytes()); // data end
    record(&mut f, 0x02, &[0u8; 20]); // footer, no summary
    f.extend_from_slice(MAGIC);
    (f, length_field)
}

const UNCOMPRESSED_BAG_MAPPING: &str = r#"
[source]
format = "ros2"
[time]
stamp = "log_time"
topic = "/current"
[timing]
policy = "reject"
[experiment]
kind = "regulate"
[signals.current]
topic = "/current"
field = "data"
[signals.position]
topic = "/position"
field = "data"
[signals.velocity]
topic = "/velocity"
field = "data"
"#;

/// Names in `dir` that are not in `keep`: what a command left behind.
fn left_in(dir: &Path, keep: &[&Path]) -> Vec<PathBuf> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| !keep.contains(&p.as_path()))
        .collect()
}

#[test]
fn a_bag_with_a_changed_message_length_is_refused_with_exit_2_and_nothing_left() {
    let dir = temp_dir("bag-length");
    let mapping = dir.join("bag.toml");
    std::fs::write(&mapping, UNCOMPRESSED_BAG_MAPPING).unwrap();
    let (good, at) = uncompressed_bag(200);
    // The field found is a message record's length (22 bytes of header, 12 of payload).
    assert_eq!(good[at - 1], 0x05);
    assert_eq!(u64::from_le_bytes(good[at..at + 8].try_into().unwrap()), 34);
    let run = |bag: &Path, out: &Path| {
        flexlab()
            .arg("import")
            .arg(bag)
            .arg("--mapping")
            .arg(&mapping)
            .args(["--preset", "lab", "--out"])
            .arg(out)
            .output()
            .unwrap()
    };
    // The bag as written imports whole.
    let bag = dir.join("good.mcap");
    std::fs::write(&bag, &good).unwrap();
    let out = dir.join("good.o.mcap");
    let o = run(&bag, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("200 samples"),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    std::fs::remove_file(&out).unwrap();
    // One byte of the last message record of the first chunk changed: its length now runs
    // 256 bytes past the chunk, into the next (mcap 0.26's reader panicked on it,
    // `import/UPSTREAM-mcap-linear-reader.md`).
    let mut bad = good.clone();
    bad[at + 1] = 1;
    let bag = dir.join("bad.mcap");
    std::fs::write(&bag, &bad).unwrap();
    let out = dir.join("bad.o.mcap");
    let o = run(&bag, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(
        stderr.contains(&bag.display().to_string()) && stderr.contains("overruns the chunk"),
        "{stderr}"
    );
    let left = left_in(&dir, &[&mapping, &dir.join("good.mcap"), &bag]);
    assert!(left.is_empty(), "left behind: {left:?}");
}

/// The mapping of a replay's CSV back to an identification session: the logged command
/// (not the replayed law's, which is off) as the command, the chain's positions as truth
/// (the excitation run's). `EXPERIMENT` is the run's `[experiment]` table.
fn identification_mapping(experiment: &str, n: usize) -> String {
    let truth: String = (1..=n)
        .map(|j| format!("[[signals.truth]]\ncolumn = \"x{j}_true\"\n"))
        .collect();
    format!(
        "[time]\ncolumn = \"time\"\n[timing]\npolicy = \"reject\"\n[experiment]\n{experiment}\n\
         [signals.current]\ncolumn = \"current\"\n[signals.position]\ncolumn = \"position\"\n\
         [signals.velocity]\ncolumn = \"velocity\"\n[signals.command]\ncolumn = \"command_logged\"\n\
         {truth}"
    )
}

/// `flexlab identify --json` on `files`: the actuator's mass and force constant.
fn identified(files: &[PathBuf], out: &Path) -> (f64, f64) {
    let o = flexlab()
        .arg("identify")
        .args(files)
        .arg("--json")
        .arg("--force")
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "identify: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(&text).expect("identify --json");
    (
        v["mass"]["value"].as_f64().expect("mass"),
        v["kf"]["value"].as_f64().expect("kf"),
    )
}

#[test]
fn identification_runs_replayed_to_csv_and_imported_back_identify_the_same() {
    let dir = temp_dir("identify-roundtrip");
    let lab = Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/lab");
    let runs = [
        ("actuator", "kind = \"actuator\"\nchain_attached = false"),
        (
            "actuator-cal",
            "kind = \"actuator\"\ncalibration_mass = 0.1\nchain_attached = false",
        ),
        ("excite", "kind = \"excite\""),
    ];
    let originals: Vec<PathBuf> = runs
        .iter()
        .map(|(name, _)| lab.join(format!("{name}.mcap")))
        .collect();
    let out = dir.join("out");
    let o = flexlab()
        .args(["replay", "--quiet", "--out"])
        .arg(&out)
        .args(&originals)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = flexlab_recorder::read_session(&originals[0]).unwrap();
    let rig_text = s.rig_config().unwrap();
    let rig = dir.join("rig.toml");
    std::fs::write(&rig, rig_text).unwrap();
    let n = RigConfig::from_toml(rig_text, "rig.toml")
        .unwrap()
        .chain
        .masses
        .len();

    // The logged excitation is in the CSV beside the replayed law's (off: zero) command.
    let csv = std::fs::read_to_string(out.join("actuator.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h.split(" [").next() == Some(name))
            .unwrap_or_else(|| panic!("{name} not in {header:?}"))
    };
    let (logged, replayed, sat) = (
        col("command_logged"),
        col("command_replayed"),
        col("command_saturated_logged"),
    );
    let (mut peak, mut saturated) = (0.0f64, 0);
    for line in csv.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        peak = peak.max(f[logged].parse::<f64>().unwrap().abs());
        assert_eq!(f[replayed].parse::<f64>().unwrap(), 0.0);
        saturated += usize::from(f[sat] == "true");
    }
    assert!(
        peak > 1.0 && saturated > 0,
        "peak {peak} A, {saturated} saturated"
    );

    let mut imported = Vec::new();
    for (name, experiment) in runs {
        let mapping = dir.join(format!("{name}.toml"));
        std::fs::write(&mapping, identification_mapping(experiment, n)).unwrap();
        let session = dir.join(format!("{name}.mcap"));
        let o = import(
            &out.join(format!("{name}.csv")),
            &mapping,
            &rig,
            &session,
            &[],
        );
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        imported.push(session);
    }
    let (m0, k0) = identified(&originals, &dir.join("orig.toml"));
    let (m1, k1) = identified(&imported, &dir.join("imported.toml"));
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * a.abs().max(b.abs());
    assert!(close(m0, m1), "mass {m0} vs {m1} kg");
    assert!(close(k0, k1), "kf {k0} vs {k1} N/A");
    eprintln!(
        "mass {m0} / {m1} kg, kf {k0} / {k1} N/A (bit for bit: {})",
        m0.to_bits() == m1.to_bits() && k0.to_bits() == k1.to_bits()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The mapping of a validation run's replay CSV back to a session, missing samples kept
/// as gaps (as a lab log with dropped samples would be imported).
const KEEP_VALIDATE: &str = r#"
[time]
column = "time"
[timing]
policy = "keep"
[experiment]
kind = "validate"
[signals.current]
column = "current"
[signals.position]
column = "position"
[signals.velocity]
column = "velocity"
[signals.command]
column = "command_logged"
[[signals.truth]]
column = "x1_true"
[[signals.truth]]
column = "x2_true"
[[signals.truth]]
column = "x3_true"
"#;

/// A lab log with 3, 30 and 300 samples missing mid-move (from sample 350, 0.15 s into the
/// step, the mover at 61 mm/s), imported with `keep` and replayed on the identified
/// parameters (docs/method.md §7.2): figures per segment and for the session; the 3-sample
/// gap predicted through, within 2× the gap-free figures (max and RMS of the chain's
/// position errors against the auxiliary encoders); a gap the rule calls long restarted,
/// its convergence window excluded and counted.
#[test]
fn an_imported_log_with_missing_samples_mid_move_is_judged_per_segment() {
    let dir = temp_dir("gaps");
    let lab = Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/lab");
    let params = lab.join("params.toml");
    let reference = dir.join("reference");
    replay_out(&lab.join("validate.mcap"), &params, &reference);
    let csv = std::fs::read_to_string(reference.join("validate.csv")).unwrap();
    let mapping = dir.join("keep.toml");
    std::fs::write(&mapping, KEEP_VALIDATE).unwrap();
    let start = 350usize;
    let mut figures = Vec::new();
    let mut exports = Vec::new();
    for missing in [0usize, 3, 30, 300] {
        // Line 1 is the header, line i + 1 sample i.
        let kept: Vec<&str> = csv
            .lines()
            .enumerate()
            .filter(|(i, _)| !(start + 1..=start + missing).contains(i))
            .map(|(_, l)| l)
            .collect();
        let input = dir.join(format!("gap{missing}.csv"));
        std::fs::write(&input, kept.join("\n")).unwrap();
        let session = dir.join(format!("gap{missing}.mcap"));
        let o = flexlab()
            .arg("import")
            .arg(&input)
            .args(["--mapping"])
            .arg(&mapping)
            .args(["--preset", "lab", "--out"])
            .arg(&session)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(
            text.contains(&format!("{missing} missing samples")),
            "{text}"
        );
        let run = |json: bool| {
            let mut c = flexlab();
            c.args(["replay", "--params"]).arg(&params).arg(&session);
            if json {
                c.arg("--json");
            }
            let o = c.output().unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            o.stdout
        };
        let table = String::from_utf8(run(false)).unwrap();
        println!("{missing} samples missing from sample {start}:\n{table}");
        let jobs: serde_json::Value = serde_json::from_slice(&run(true)).unwrap();
        let s = jobs[0]["report"]["summary"].clone();
        let out = dir.join(format!("out{missing}"));
        replay_out(&session, &params, &out);
        let exported = std::fs::read_to_string(out.join(format!("gap{missing}.csv"))).unwrap();
        exports.push(exported);
        figures.push((missing, s, table));
    }
    // The exported rows: a predicted one for every sample predicted through, flagged, with
    // the observer's estimate and no measurement; none where the observer restarted.
    let cells = |text: &str| -> (Vec<String>, Vec<Vec<String>>) {
        let mut lines = text.lines();
        let header = lines
            .next()
            .unwrap()
            .split(',')
            .map(str::to_string)
            .collect();
        let rows = lines
            .map(|l| l.split(',').map(str::to_string).collect())
            .collect();
        (header, rows)
    };
    let (header, free_rows) = cells(&exports[0]);
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h == name || h.starts_with(&format!("{name} [")))
            .unwrap_or_else(|| panic!("no column {name} in {header:?}"))
    };
    let (index, predicted, current, x3) = (
        col("index"),
        col("predicted"),
        col("current"),
        col("x3_hat"),
    );
    assert!(free_rows.iter().all(|r| r[predicted] == "false"));
    for (k, missing) in [0usize, 3, 30, 300].into_iter().enumerate().skip(1) {
        let (h, rows) = cells(&exports[k]);
        assert_eq!(h, header);
        let flagged: Vec<&Vec<String>> = rows.iter().filter(|r| r[predicted] == "true").collect();
        let bridged = missing as u64 <= figures[k].1["gap_rule"]["short_max"].as_u64().unwrap();
        if !bridged {
            assert!(flagged.is_empty());
            assert_eq!(rows.len(), free_rows.len() - missing);
            continue;
        }
        assert_eq!(
            rows.len(),
            free_rows.len(),
            "{missing}: a row for every sample"
        );
        let at: Vec<u64> = flagged.iter().map(|r| r[index].parse().unwrap()).collect();
        assert_eq!(
            at,
            (start as u64..(start + missing) as u64).collect::<Vec<_>>()
        );
        let mut worst = 0f64;
        for r in &flagged {
            assert!(
                r[current].is_empty() || r[current] == "NaN",
                "{:?}",
                r[current]
            );
            let i: usize = r[index].parse().unwrap();
            let x: f64 = r[x3].parse().unwrap();
            let gap_free: f64 = free_rows[i][x3].parse().unwrap();
            worst = worst.max((x - gap_free).abs());
        }
        println!(
            "{missing} predicted rows: x̂3 within {:.3} µm of the gap-free replay's",
            1e6 * worst
        );
        // The prediction stays near the gap-free estimate (the chain's motion over a few
        // milliseconds of the model, driven by the logged commands).
        assert!(worst < 5e-6 * missing as f64, "{missing}: {worst} m");
    }
    let count = |s: &serde_json::Value, k: &str| s[k].as_u64().unwrap();
    let masses = |s: &serde_json::Value| {
        s["masses"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| {
                (
                    m["samples"].as_u64().unwrap(),
                    m["max_position"].as_f64().unwrap(),
                    m["rms_position"].as_f64().unwrap(),
                )
            })
            .collect::<Vec<_>>()
    };
    let (_, free, _) = &figures[0];
    assert_eq!(
        (count(free, "segments"), count(free, "predicted_samples")),
        (1, 0)
    );
    let short_max = free["gap_rule"]["short_max"].as_u64().unwrap();
    assert!((3..300).contains(&short_max), "{short_max}");
    let free_masses = masses(free);
    assert!(free_masses.iter().all(|m| m.0 > 0));
    for (missing, s, table) in &figures[1..] {
        let missing = *missing as u64;
        let segs = s["segment_figures"].as_array().unwrap();
        assert_eq!(segs.len() as u64, count(s, "segments"));
        let excluded: u64 = segs.iter().map(|g| count(g, "excluded_samples")).sum();
        assert_eq!(count(s, "excluded_samples"), excluded);
        assert!(table.contains("segment 1 (start;"), "{table}");
        if missing <= short_max {
            // Predicted through: one segment, the samples counted and the gap named.
            assert_eq!(count(s, "segments"), 1);
            assert_eq!(count(s, "predicted_samples"), missing);
            assert_eq!(count(s, "gap_restarts"), 0);
            let b = &segs[0]["bridged"][0];
            assert_eq!(
                (b["first"].as_u64(), b["last"].as_u64()),
                (Some(350), Some(349 + missing))
            );
            assert_eq!(b["input"]["source"], "logged-command");
            assert!(
                table.contains(&format!("through: 1 ({missing} samples)")),
                "{table}"
            );
        } else {
            // Restarted: a second segment, its convergence window excluded.
            assert_eq!(count(s, "segments"), 2);
            assert_eq!(
                (count(s, "gap_restarts"), count(s, "predicted_samples")),
                (1, 0)
            );
            let second = &segs[1];
            assert_eq!(second["start"]["gap"]["missing"].as_u64(), Some(missing));
            let window = s["gap_rule"]["restart_window"].as_u64().unwrap();
            assert_eq!(count(second, "convergence_window"), window);
            let frames = count(second, "frames");
            assert_eq!(count(second, "excluded_samples"), window.min(frames));
            assert!(
                table.contains(&format!(
                    "segment 2 (after a {missing}-sample gap, restarted;"
                )),
                "{table}"
            );
        }
    }
    let (_, three, _) = &figures[1];
    for (j, (m, f)) in masses(three).iter().zip(&free_masses).enumerate() {
        // The gap lies inside the first second's convergence window, whose clock counts
        // the predicted samples: the same samples are judged.
        assert_eq!(m.0, f.0, "mass {}", j + 1);
        assert!(
            m.1 <= 2.0 * f.1,
            "mass {}: max {} µm vs {} µm",
            j + 1,
            1e6 * m.1,
            1e6 * f.1
        );
        assert!(
            m.2 <= 2.0 * f.2,
            "mass {}: RMS {} µm vs {} µm",
            j + 1,
            1e6 * m.2,
            1e6 * f.2
        );
    }
}
