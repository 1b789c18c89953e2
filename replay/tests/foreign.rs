//! Sessions flexlab did not write itself: an extra channel of another encoding (a JSON
//! annotation channel) is skipped with a note and costs the replay nothing; encoder records
//! without `velocity` get the drive's estimate from the positions (docs/method.md §2) —
//! the simulated drive's own arithmetic, so a replay of such a log still verifies bit for
//! bit — counted and stated.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use flexlab_recorder::{metadata, ForeignChannel, SessionInfo, SessionReader, SessionWriter};
use flexlab_replay::session::{read_run, replay_file, ParamsSource, ReplayOptions};
use flexlab_replay::simulated::SimulatedSession;
use flexlab_schemas::{ActuatorEncoder, Topic};
use prost::Message;

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("flexlab-foreign-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Copy a flexlab session, dropping every encoder record's `velocity` when `strip`, and
/// adding a JSON annotation message every 10 samples when `annotate`.
fn rewrite(src: &Path, dst: &Path, strip: bool, annotate: bool) {
    let mut r = SessionReader::open(src).unwrap();
    let md = r.all_metadata().unwrap();
    let rig = md.iter().find(|m| m.name == metadata::RIG).unwrap();
    let rig_id = rig.metadata["rig_id"].clone();
    let mut info = SessionInfo::new("foreign-writer", 0);
    info.rig_id = Some(rig_id.clone());
    info.rig_config_toml = Some(rig.metadata["toml"].clone());
    let mut w = SessionWriter::create(dst, info).unwrap();
    for m in &md {
        if m.name.starts_with("flexlab.")
            && ![
                metadata::RIG,
                metadata::RECORDER,
                metadata::GAPS,
                metadata::SUMMARY,
            ]
            .contains(&m.name.as_str())
        {
            w.write_raw_metadata(&m.name, m.metadata.clone()).unwrap();
        }
    }
    let json = ForeignChannel {
        id: 77,
        topic: "annotations".into(),
        schema_id: 1,
        schema: "lab.Annotation".into(),
        schema_encoding: "jsonschema".into(),
        message_encoding: "json".into(),
        metadata: BTreeMap::new(),
        why: String::new(),
        messages: 0,
        schema_data: br#"{"type":"object"}"#.to_vec(),
    };
    let mut seq = 0;
    while let Some(m) = r.next_view() {
        let m = m.unwrap();
        let mut payload = m.payload.to_vec();
        if strip && m.topic() == Topic::ActuatorEncoder {
            let mut e = ActuatorEncoder::decode(m.payload).unwrap();
            e.velocity = None;
            payload = e.encode_to_vec();
        }
        w.write(
            m.topic(),
            &rig_id,
            m.log_time_ns,
            m.time_ns,
            m.index,
            &payload,
        )
        .unwrap();
        if annotate && m.topic() == Topic::ActuatorCurrent && m.index % 10 == 0 {
            w.write_foreign(&json, seq, m.log_time_ns, m.time_ns, br#"{"note":"tap"}"#)
                .unwrap();
            seq += 1;
        }
    }
    w.finish().unwrap();
}

fn online(dir: &Path, samples: u64) -> PathBuf {
    let path = dir.join("online.mcap");
    SimulatedSession::lab("lab1", "regulate")
        .write(&path, samples)
        .unwrap();
    path
}

fn opts() -> ReplayOptions {
    ReplayOptions {
        convergence_time: 0.5,
        ..Default::default()
    }
}

#[test]
fn a_json_annotation_channel_is_skipped_with_a_note() {
    let dir = temp("json");
    let src = online(&dir, 2000);
    let dst = dir.join("annotated.mcap");
    rewrite(&src, &dst, false, true);
    let plain = replay_file(&src, &opts(), |_| {}).unwrap();
    let r = replay_file(&dst, &opts(), |_| {}).expect("an extra channel does not stop replay");
    assert_eq!(r.params_source, ParamsSource::Logged);
    assert_eq!(r.summary.frames, 2000);
    assert_eq!(r.summary.verified_samples, 2000);
    assert!(r.summary.first_difference.is_none());
    assert_eq!(r.summary.masses, plain.summary.masses, "the same replay");
    assert_eq!(r.foreign_messages, 200);
    assert_eq!(r.undecodable, 0);
    let w = r.warnings.join("\n");
    assert!(
        w.contains("skipped foreign channel annotations (200 messages)") && w.contains("json"),
        "{w}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_missing_velocity_is_derived_from_the_encoder_counted_and_still_verifies() {
    let dir = temp("velocity");
    let src = online(&dir, 2000);
    let dst = dir.join("no-velocity.mcap");
    rewrite(&src, &dst, true, false);
    let r = replay_file(&dst, &opts(), |_| {}).unwrap();
    assert_eq!(r.summary.frames, 2000, "{:?}", r.issues);
    assert!(r.gaps.is_empty(), "{:?}", r.gaps);
    assert_eq!(r.summary.velocity_derived, 2000);
    // The derived velocity is the drive's, bit for bit: the logged estimates verify.
    assert_eq!(r.summary.verified_samples, 2000);
    assert!(
        r.summary.first_difference.is_none(),
        "{:?}",
        r.summary.first_difference
    );
    let w = r.warnings.join("\n");
    assert!(
        w.contains("2000 encoder records had no `velocity`") && w.contains("docs/method.md §2"),
        "{w}"
    );
    // A session with the velocity derives none.
    let plain = replay_file(&src, &opts(), |_| {}).unwrap();
    assert_eq!(plain.summary.velocity_derived, 0);

    // Identification's reading derives the same values.
    let with = read_run(&src).unwrap();
    let without = read_run(&dst).unwrap();
    assert_eq!(without.velocity_derived, 2000);
    assert_eq!(with.velocity_derived, 0);
    assert_eq!(without.velocity.len(), with.velocity.len());
    for (k, (a, b)) in with.velocity.iter().zip(&without.velocity).enumerate() {
        assert_eq!(a.to_bits(), b.to_bits(), "sample {k}: {a} vs {b}");
    }
    assert!(
        without
            .notes
            .iter()
            .any(|n| n.contains("had no `velocity`")),
        "{:?}",
        without.notes
    );
    let _ = std::fs::remove_dir_all(&dir);
}
