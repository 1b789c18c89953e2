//! One message that does not decode, recorded among genuine ones (by a recorder from before
//! undecodable messages were quarantined, or a foreign writer): the reader skips and counts
//! it alone, naming its channel and place, and `recover` keeps every other record.

use std::path::PathBuf;

use flexlab_model::RigConfig;
use flexlab_recorder::{recover, SessionInfo, SessionReader, SessionWriter, Topic};
use flexlab_schemas::{ActuatorEncoder, MotorCurrent};
use prost::Message;

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("flexlab-bad-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(format!("{name}.mcap"))
}

/// 300 samples (current and encoder) in one chunk, and after sample 150 a payload on the
/// current channel whose stamp is not protobuf (message 302); the rig configuration after
/// sample 20.
fn write_with_garbage(path: &PathBuf) {
    let mut info = SessionInfo::new("t", 0);
    info.rig_id = Some("lab1".into());
    // One chunk for everything: a skipped chunk would lose all of it.
    info.options.chunk_max_span_ns = u64::MAX;
    let mut w = SessionWriter::create(path, info).unwrap();
    for k in 0..300u64 {
        let t = k * 1_000_000;
        let cur = MotorCurrent::new(k, t, 0.5).encode_to_vec();
        w.write(Topic::ActuatorCurrent, "lab1", t, t, k, &cur)
            .unwrap();
        let enc = ActuatorEncoder::new(k, t, 0.0, 0.0).encode_to_vec();
        w.write(Topic::ActuatorEncoder, "lab1", t, t, k, &enc)
            .unwrap();
        if k == 150 {
            assert!(flexlab_schemas::peek_stamp(&[0xff; 5]).is_err());
            w.write(Topic::ActuatorCurrent, "lab1", t, t, k, &[0xff; 5])
                .unwrap();
        }
        if k == 20 {
            w.set_rig_config(&RigConfig::lab().to_toml()).unwrap();
        }
    }
    w.finish().unwrap();
}

#[test]
fn the_reader_skips_one_undecodable_message_and_keeps_its_chunk() {
    let path = temp("reader");
    write_with_garbage(&path);
    let mut reader = SessionReader::open(&path).unwrap();
    let mut per_channel = [Vec::new(), Vec::new()];
    let mut numbers = Vec::new();
    for m in reader.by_ref() {
        let m = m.unwrap();
        per_channel[usize::from(m.topic() == Topic::ActuatorEncoder)].push(m.index);
        numbers.push(m.number);
    }
    let all: Vec<u64> = (0..300).collect();
    assert_eq!(per_channel[0], all);
    assert_eq!(per_channel[1], all);
    assert_eq!(reader.bad_message_count(), 1);
    let e = reader.bad_messages()[0].to_string();
    assert!(
        e.contains("channel flexlab/lab1/actuator/current, message 302, record")
            && e.contains("undecodable message, skipped"),
        "{e}"
    );
    // The skipped message keeps its number: the others keep their place in the file.
    assert!(!numbers.contains(&302) && numbers.contains(&303));
    assert!(reader.damaged().is_empty());
    assert!(reader.finished());
}

#[test]
fn recover_keeps_every_decodable_record() {
    let path = temp("recover");
    write_with_garbage(&path);
    let out = temp("recovered");
    let r = recover(&path, &out).unwrap();
    assert_eq!(r.messages(), 600);
    assert_eq!(r.skipped_messages, 1);
    assert!(r.skipped_chunks.is_empty());
    assert!(r.skipped_message_errors[0].contains("message 302"));
    let mut reader = SessionReader::open(&out).unwrap();
    assert_eq!(reader.by_ref().count(), 600);
    assert_eq!(reader.bad_message_count(), 0);
    // The late rig configuration came along.
    let md = reader.all_metadata().unwrap();
    assert!(md.iter().any(|m| m.name == "flexlab.rig"));
    let rec = md.iter().find(|m| m.name == "flexlab.recovery").unwrap();
    assert_eq!(rec.metadata["skipped_messages"], "1");
}
