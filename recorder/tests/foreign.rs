//! Foreign content in session files: channels flexlab did not write (a ROS 2 bag's topics,
//! a JSON annotation channel, a channel without schema) are listed with their message
//! counts and skipped; a file closed properly is complete whatever its channels; recovery
//! keeps every record that reads, foreign ones too.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use flexlab_recorder::synthetic::{self, EVENT_EVERY};
use flexlab_recorder::{
    read_session, recover, AnyMessage, ForeignChannel, SessionInfo, SessionReader, SessionWriter,
};

struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("flexlab-foreign-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("temp dir");
        Self(dir)
    }
    fn path(&self, file: &str) -> PathBuf {
        self.0.join(file)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A CDR-encoded `std_msgs/msg/String` (little-endian encapsulation header, length with the
/// terminating NUL, the bytes, padding to 4).
fn cdr_string(text: &str) -> Vec<u8> {
    let mut b = vec![0x00, 0x01, 0x00, 0x00];
    b.extend_from_slice(&(text.len() as u32 + 1).to_le_bytes());
    b.extend_from_slice(text.as_bytes());
    b.push(0);
    while b.len() % 4 != 0 {
        b.push(0);
    }
    b
}

/// A ROS 2-style bag as rosbag2's MCAP storage writes it: profile `ros2`, `ros2msg`
/// schemas, `cdr` messages, chunked, with summary and indexes. `/chatter` gets
/// `chatter` messages at 1 kHz, `/rosout` one in ten.
fn write_ros2_bag(path: &Path, chatter: u64) {
    let f = std::io::BufWriter::new(std::fs::File::create(path).expect("create"));
    let opts = mcap::WriteOptions::new()
        .profile("ros2")
        .chunk_size(Some(64 * 1024));
    let mut w = opts.create(f).expect("mcap");
    let s = w
        .add_schema("std_msgs/msg/String", "ros2msg", b"string data")
        .expect("schema");
    let log = w
        .add_schema(
            "rcl_interfaces/msg/Log",
            "ros2msg",
            b"uint8 level\nstring name\nstring msg",
        )
        .expect("schema");
    let mut md = BTreeMap::new();
    md.insert(
        "offered_qos_profiles".to_string(),
        "- history: 3".to_string(),
    );
    let a = w.add_channel(s, "/chatter", "cdr", &md).expect("channel");
    let b = w.add_channel(log, "/rosout", "cdr", &md).expect("channel");
    for k in 0..chatter {
        let t = 1_700_000_000_000_000_000 + k * 1_000_000;
        let header = |channel_id, sequence| mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(&header(a, k as u32), &cdr_string(&format!("hello {k}")))
            .expect("message");
        if k % 10 == 0 {
            w.write_to_known_channel(&header(b, (k / 10) as u32), &cdr_string("log"))
                .expect("message");
        }
    }
    let mut meta = BTreeMap::new();
    meta.insert("ros_distro".to_string(), "jazzy".to_string());
    w.write_metadata(&mcap::records::Metadata {
        name: "rosbag2".into(),
        metadata: meta,
    })
    .expect("metadata");
    w.finish().expect("finish");
}

#[test]
fn a_ros2_bag_is_complete_its_channels_listed_and_recovery_keeps_every_message() {
    let dir = TempDir::new("ros2");
    let bag = dir.path("bag.mcap");
    write_ros2_bag(&bag, 2000);

    let mut r = SessionReader::open(&bag).expect("open");
    let mut flexlab = 0;
    while let Some(m) = r.next_view() {
        m.expect("a ROS 2 bag reads without error");
        flexlab += 1;
    }
    assert_eq!(flexlab, 0, "no flexlab message in a ROS 2 bag");
    assert!(r.finished(), "summary and footer read: the bag is complete");
    let f = r.foreign_channels();
    assert_eq!(f.len(), 2, "{f:?}");
    assert_eq!((f[0].topic.as_str(), f[0].messages), ("/chatter", 2000));
    assert_eq!((f[1].topic.as_str(), f[1].messages), ("/rosout", 200));
    assert_eq!(f[0].schema, "std_msgs/msg/String");
    assert_eq!(
        (
            f[0].schema_encoding.as_str(),
            f[0].message_encoding.as_str()
        ),
        ("ros2msg", "cdr")
    );
    assert!(
        f[0].why.contains("ros2msg") && f[0].why.contains("cdr"),
        "{}",
        f[0].why
    );
    assert_eq!(r.foreign_message_count(), 2200);
    assert_eq!(r.bad_message_count(), 0, "foreign is not undecodable");

    // Recovery keeps every record that reads: nothing is "torn tail".
    let out = dir.path("recovered.mcap");
    let report = recover(&bag, &out).expect("recover");
    assert!(report.input_had_summary);
    assert!(report.stopped_by.is_none(), "{:?}", report.stopped_by);
    assert!(report.skipped_chunks.is_empty());
    assert_eq!(report.messages(), 2200);
    assert_eq!(report.foreign.len(), 2);
    // The copy holds the same messages, bytes and times.
    let original = foreign_messages(&bag);
    assert_eq!(foreign_messages(&out), original);
    assert_eq!(original.len(), 2200);
}

/// Every foreign message of a file: (topic, sequence, log time, payload).
fn foreign_messages(path: &Path) -> Vec<(String, u32, u64, Vec<u8>)> {
    let mut r = SessionReader::open(path).expect("open").keep_foreign(true);
    let mut out = Vec::new();
    while let Some(m) = r.next_any() {
        if let AnyMessage::Foreign(f) = m.expect("reads") {
            out.push((
                f.channel.topic.clone(),
                f.sequence,
                f.log_time_ns,
                f.payload.to_vec(),
            ));
        }
    }
    out
}

/// A foreign channel as a writer of another tool declares it.
fn foreign(id: u16, topic: &str, schema: Option<(&str, &str)>, encoding: &str) -> ForeignChannel {
    let (schema_id, name, schema_encoding) = match schema {
        Some((name, enc)) => (1, name.to_string(), enc.to_string()),
        None => (0, String::new(), String::new()),
    };
    ForeignChannel {
        id,
        topic: topic.into(),
        schema_id,
        schema: name,
        schema_encoding,
        message_encoding: encoding.into(),
        metadata: BTreeMap::new(),
        why: String::new(),
        messages: 0,
        schema_data: b"{\"type\":\"object\"}".to_vec(),
    }
}

/// A synthetic flexlab session of `samples` samples with one message every 10 samples on
/// `extra`, between the flexlab messages.
fn session_with(path: &Path, samples: u64, extra: &ForeignChannel) {
    let mut info = SessionInfo::new("test", 0);
    info.rig_id = Some("lab1".into());
    let mut w = SessionWriter::create(path, info).expect("create");
    for k in 0..samples {
        synthetic::write_samples(&mut w, "lab1", k..k + 1).expect("samples");
        if k % 10 == 0 {
            let t = k * synthetic::TS_NS;
            w.write_foreign(
                extra,
                (k / 10) as u32,
                t,
                t,
                br#"{"note":"operator pressed A"}"#,
            )
            .expect("foreign message");
        }
    }
    w.finish().expect("finish");
}

#[test]
fn an_annotation_channel_is_listed_and_skipped_the_session_read_whole() {
    let dir = TempDir::new("json");
    let path = dir.path("annotated.mcap");
    let json = foreign(
        900,
        "annotations",
        Some(("lab.Annotation", "jsonschema")),
        "json",
    );
    session_with(&path, 500, &json);
    let s = read_session(&path).expect("a session with an annotation channel reads");
    assert!(s.finished);
    let events = 500u64.div_ceil(EVENT_EVERY);
    assert_eq!(
        s.messages.len() as u64,
        500 * 5 + events,
        "every flexlab message"
    );
    assert_eq!(s.foreign.len(), 1);
    let f = &s.foreign[0];
    assert_eq!((f.topic.as_str(), f.messages), ("annotations", 50));
    assert!(
        f.why.contains("jsonschema") && f.why.contains("json"),
        "{}",
        f.why
    );
    // Recovery keeps both kinds.
    let report = recover(&path, dir.path("out.mcap")).expect("recover");
    assert!(report.stopped_by.is_none(), "{:?}", report.stopped_by);
    assert_eq!(report.messages(), 500 * 5 + events + 50);
    let back = read_session(dir.path("out.mcap")).expect("recovered");
    assert_eq!(back.messages.len(), s.messages.len());
    assert_eq!(back.foreign[0].messages, 50);
}

#[test]
fn a_channel_without_schema_is_listed_as_such() {
    let dir = TempDir::new("schemaless");
    let path = dir.path("schemaless.mcap");
    let raw = foreign(901, "/raw_bytes", None, "application/octet-stream");
    session_with(&path, 200, &raw);
    let mut r = SessionReader::open(&path).expect("open");
    let n = r
        .by_ref()
        .inspect(|m| assert!(m.is_ok(), "reads: {m:?}"))
        .count();
    assert_eq!(n as u64, 200 * 5 + 1);
    assert!(r.finished());
    let f = &r.foreign_channels()[0];
    assert_eq!((f.schema_id, f.messages), (0, 20));
    assert_eq!(f.why, "no schema (schema id 0)");
    let report = recover(&path, dir.path("out.mcap")).expect("recover");
    assert_eq!(report.foreign[0].messages, 20);
    assert_eq!(
        read_session(dir.path("out.mcap"))
            .expect("recovered")
            .foreign[0]
            .schema_id,
        0
    );
}
