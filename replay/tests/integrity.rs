//! Files stay whole on the reading side: the metadata is found wherever the recorder wrote
//! it, a rig restart is a new segment (never spliced, never late), and an undecodable
//! message costs only itself.

use std::path::{Path, PathBuf};

use flexlab_recorder::{metadata, SessionInfo, SessionReader, SessionWriter};
use flexlab_replay::session::{
    replay_file, ParamsSource, ReplayOptions, EXPERIMENT_METADATA, PIPELINE_METADATA,
};
use flexlab_replay::simulated::SimulatedSession;
use flexlab_schemas::{MotorCurrent, SessionEvent, Topic};
use prost::Message;

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("flexlab-integrity-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(format!("{name}.mcap"))
}

fn opts() -> ReplayOptions {
    ReplayOptions {
        convergence_time: 0.0,
        ..Default::default()
    }
}

/// Rewrite `src` into `dst` with every metadata record (rig configuration, experiment,
/// pipeline coefficients) written after message `after`, as a recorder started before the
/// rig and the controller records them; `extra(n, writer)` runs before message `n`.
fn rewrite_late(src: &Path, dst: &Path, after: u64, extra: impl Fn(u64, &mut SessionWriter)) {
    let mut reader = SessionReader::open(src).unwrap();
    let messages: Vec<_> = reader.by_ref().map(|m| m.unwrap()).collect();
    let md = reader.metadata().to_vec();
    let mut info = SessionInfo::new("late", 0);
    info.rig_id = Some("lab1".into());
    let mut w = SessionWriter::create(dst, info).unwrap();
    for (n, m) in messages.iter().enumerate() {
        let n = n as u64;
        extra(n, &mut w);
        if n == after {
            for r in &md {
                match r.name.as_str() {
                    metadata::RIG => w.set_rig_config(&r.metadata["toml"]).unwrap(),
                    EXPERIMENT_METADATA | PIPELINE_METADATA => {
                        w.write_raw_metadata(&r.name, r.metadata.clone()).unwrap()
                    }
                    _ => {}
                }
            }
        }
        w.write(
            m.topic(),
            "lab1",
            m.log_time_ns,
            m.time_ns,
            m.index,
            &m.payload,
        )
        .unwrap();
    }
    w.finish().unwrap();
}

/// `path` cut just before its data-end record: the file a killed recorder leaves (every
/// chunk whole, no summary).
fn without_summary(path: &Path, out: &Path) {
    let bytes = std::fs::read(path).unwrap();
    let mut pos = 8;
    while bytes[pos] != 0x0F {
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap());
        pos += 9 + len as usize;
    }
    std::fs::write(out, &bytes[..pos]).unwrap();
}

/// The rig configuration, the experiment and the online pipeline's coefficients recorded
/// after the first samples: the replay still uses the logged coefficients and verifies bit
/// for bit — from the summary's metadata index, and from a first pass when there is no
/// summary.
#[test]
fn metadata_recorded_after_the_first_samples_is_found() {
    let good = temp("late-src");
    SimulatedSession::lab("lab1", "test")
        .write(&good, 1000)
        .unwrap();
    let late = temp("late");
    rewrite_late(&good, &late, 40, |_, _| {});
    assert!(
        SessionReader::open(&late).unwrap().next().is_some(),
        "the file starts with samples"
    );
    let torn = temp("late-torn");
    without_summary(&late, &torn);
    for path in [&late, &torn] {
        let r = replay_file(path, &opts(), |_| {}).unwrap();
        assert_eq!(r.params_source, ParamsSource::Logged, "{r:?}");
        assert_eq!(r.experiment.as_deref(), Some("regulate"));
        assert_eq!(r.summary.frames, 1000);
        assert_eq!(r.summary.verified_samples, 1000);
        assert!(r.summary.first_difference.is_none(), "{r:?}");
        assert!(r.read_error.is_none(), "{:?}", r.read_error);
        // Cut short (no summary): said, as `inspect` says "complete: NO".
        assert_eq!(r.incomplete, path == &torn, "{path:?}");
    }
}

/// The metadata is found wherever it is, and reading the messages afterwards is
/// unaffected.
#[test]
fn all_metadata_leaves_the_reading_position_alone() {
    let good = temp("pos-src");
    SimulatedSession::lab("lab1", "test")
        .write(&good, 300)
        .unwrap();
    let late = temp("pos");
    rewrite_late(&good, &late, 100, |_, _| {});
    let torn = temp("pos-torn");
    without_summary(&late, &torn);
    // The framing broken before the late metadata (the first chunk's length made absurd):
    // a pass front to back stops there, the summary's metadata index still finds it all.
    let broken = temp("pos-broken");
    {
        let mut bytes = std::fs::read(&late).unwrap();
        let mut pos = 8;
        while bytes[pos] != 0x06 {
            let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap());
            pos += 9 + len as usize;
        }
        bytes[pos + 1..pos + 9].copy_from_slice(&(u64::MAX / 2).to_le_bytes());
        std::fs::write(&broken, &bytes).unwrap();
        let mut reader = SessionReader::open(&broken).unwrap();
        let names: Vec<String> = reader
            .all_metadata()
            .unwrap()
            .into_iter()
            .map(|m| m.name)
            .collect();
        assert!(names.iter().any(|n| n == PIPELINE_METADATA), "{names:?}");
    }
    for path in [&late, &torn] {
        let mut reader = SessionReader::open(path).unwrap();
        let first = reader.next().unwrap().unwrap();
        let names: Vec<String> = reader
            .all_metadata()
            .unwrap()
            .into_iter()
            .map(|m| m.name)
            .collect();
        for want in [metadata::RIG, EXPERIMENT_METADATA, PIPELINE_METADATA] {
            assert!(names.iter().any(|n| n == want), "{path:?}: {names:?}");
        }
        assert!(
            reader
                .metadata()
                .iter()
                .all(|m| m.name != PIPELINE_METADATA),
            "not read yet by the front-to-back reader"
        );
        let rest = reader.by_ref().filter(|m| m.is_ok()).count();
        assert_eq!(first.number, 0);
        assert_eq!(rest + 1, 300 * 5);
    }
}

/// A restarted rig — numbered on from the first run (0..=2280 then 2281..=3999) or from 0
/// again — is two segments and one restart: nothing spliced, nothing late or duplicated,
/// and both runs verify bit for bit (each one's controller started afresh).
#[test]
fn a_restarted_rig_is_a_new_segment() {
    // A controller's or an experiment's own `start` event (on a running rig) is no restart.
    let good = temp("controller-start-src");
    SimulatedSession::lab("lab1", "test")
        .write(&good, 1000)
        .unwrap();
    let with_starts = temp("controller-start");
    rewrite_late(&good, &with_starts, 0, |n, w| {
        let detail = match n {
            500 => "controller=lqr first_sample=100 target=1.5e-2 watchdog_ms=50",
            2500 => "experiment=regulate first_sample=500",
            _ => return,
        };
        let e = SessionEvent::new(n / 5, n * 200_000, "start", detail).encode_to_vec();
        w.write(Topic::Events, "lab1", n, n * 200_000, n / 5, &e)
            .unwrap();
    });
    let r = replay_file(&with_starts, &opts(), |_| {}).unwrap();
    assert_eq!((r.summary.segments, r.summary.restarts), (1, 0), "{r:?}");
    assert!(r.summary.first_difference.is_none());

    for start_index in [2281, 0] {
        let path = temp(&format!("restart-{start_index}"));
        SimulatedSession::lab("lab1", "test")
            .restart_after(2281, start_index)
            .write(&path, 4000)
            .unwrap();
        let mut indexes = Vec::new();
        let r = replay_file(&path, &opts(), |s| indexes.push(s.frame.index)).unwrap();
        assert_eq!(r.summary.frames, 4000, "{start_index}: {:?}", r.issues);
        assert_eq!(r.summary.segments, 2, "{start_index}");
        assert_eq!(r.summary.restarts, 1, "{start_index}");
        assert_eq!(r.records.restarts, 1);
        assert_eq!((r.records.late, r.records.duplicates), (0, 0), "{r:?}");
        assert!(r.gaps.is_empty(), "{:?}", r.gaps);
        assert_eq!(r.summary.verified_samples, 4000);
        assert!(
            r.summary.first_difference.is_none(),
            "{start_index}: {:?}",
            r.summary.first_difference
        );
        let want: Vec<u64> = (0..2281).chain(start_index..start_index + 1719).collect();
        assert_eq!(indexes, want);
        assert_eq!(r.issue_count, 1, "{:?}", r.issues);
        assert!(r.issues[0].contains("the rig restarted (channel flexlab/lab1/events"));
    }
}

/// A message whose payload is not protobuf, in the middle of a chunk of genuine samples:
/// skipped and counted alone, naming the channel and the message; every genuine sample
/// replays and verifies, and the file is not called damaged.
#[test]
fn an_undecodable_message_costs_only_itself() {
    let good = temp("garbage-src");
    SimulatedSession::lab("lab1", "test")
        .write(&good, 1000)
        .unwrap();
    let bad = temp("garbage");
    rewrite_late(&good, &bad, 0, |n, w| {
        let t = n * 1_000;
        if n == 2000 {
            w.write(Topic::ActuatorCurrent, "lab1", t, t, 400, &[0xff; 6])
                .unwrap();
        }
        if n == 3000 {
            // A stamp that reads, a body that does not.
            let mut buf = MotorCurrent::new(600, t, 1.0).encode_to_vec();
            buf.extend([0x1a, 0x7f]);
            w.write(Topic::ActuatorCurrent, "lab1", t, t, 600, &buf)
                .unwrap();
        }
    });
    let r = replay_file(&bad, &opts(), |_| {}).unwrap();
    assert_eq!(r.summary.frames, 1000, "{:?}", r.issues);
    assert_eq!(r.summary.segments, 1);
    assert!(r.gaps.is_empty());
    assert!(r.read_error.is_none(), "{:?}", r.read_error);
    assert_eq!(r.undecodable, 2);
    assert!(r.summary.first_difference.is_none());
    assert_eq!(r.summary.verified_samples, 1000);
    let text = r.issues.join("\n");
    assert!(
        text.contains("channel flexlab/lab1/actuator/current, message 2000")
            && text.contains("undecodable message, skipped"),
        "{text}"
    );
    assert!(
        text.contains("channel flexlab/lab1/actuator/current, record 3001: undecodable payload"),
        "{text}"
    );
}

/// A file holding two differing rig configurations (a rig restarted with another one, in
/// one recording) is replayed with the first, and the report says so; the same record
/// written twice is no warning.
#[test]
fn differing_rig_configurations_in_one_file_are_warned() {
    let good = temp("two-rigs-src");
    SimulatedSession::lab("lab1", "test")
        .write(&good, 1000)
        .unwrap();
    let toml = {
        let mut reader = SessionReader::open(&good).unwrap();
        reader
            .all_metadata()
            .unwrap()
            .iter()
            .find(|m| m.name == metadata::RIG)
            .expect("rig record")
            .metadata["toml"]
            .clone()
    };
    for (name, other) in [
        ("two-rigs-same", toml.clone()),
        (
            "two-rigs-differ",
            format!("{toml}\n# the rig restarted with another file\n"),
        ),
    ] {
        let path = temp(name);
        rewrite_late(&good, &path, 0, |n, w| {
            if n == 2500 {
                let md = [("toml".to_string(), other.clone())].into_iter().collect();
                w.write_raw_metadata(metadata::RIG, md).unwrap();
            }
        });
        let r = replay_file(&path, &opts(), |_| {}).unwrap();
        let warned: Vec<_> = r
            .warnings
            .iter()
            .filter(|w| w.contains("2 differing `flexlab.rig` records"))
            .collect();
        assert_eq!(
            warned.len(),
            usize::from(name == "two-rigs-differ"),
            "{name}: {:?}",
            r.warnings
        );
        assert_eq!(r.summary.frames, 1000, "{name}");
    }
}
