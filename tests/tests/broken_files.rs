//! The corpus of broken session files (`tests/corpus/`, written by
//! `cargo run -p flexlab-replay --example broken_corpus -- tests/corpus`): each one gets a
//! clear error or warning naming the file, the channel and the record — never a panic.

use std::path::PathBuf;

use flexlab_replay::session::{replay_file, ParamsSource, ReplayOptions};

fn corpus(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("corpus")
        .join(name)
}

fn opts() -> ReplayOptions {
    ReplayOptions {
        convergence_time: 0.0,
        ..Default::default()
    }
}

#[test]
fn unreadable_files_are_errors_naming_the_file() {
    for (name, says) in [
        ("empty.mcap", "truncated at byte 0"),
        ("not-mcap.mcap", "not an MCAP file"),
        (
            "unknown-schema.mcap",
            "no flexlab samples, only foreign channels: acme/thing (schema `acme.Thing` is \
             `jsonschema`, messages `json`",
        ),
        (
            "ros2-bag.mcap",
            "no flexlab samples, only foreign channels: /chatter (schema \
             `std_msgs/msg/String` is `ros2msg`, messages `cdr`",
        ),
        ("bad-parameters.mcap", "chain.stiffness[1]"),
        (
            "huge-length.mcap",
            "record 1 at byte 25: metadata name declares 4294967295 bytes, the record has 4 left",
        ),
    ] {
        let e = replay_file(&corpus(name), &opts(), |_| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains(name) && e.contains(says), "{name}: {e}");
    }
}

#[test]
fn foreign_channels_are_skipped_with_a_note() {
    for (name, channel, messages, why) in [
        (
            "annotation-channel.mcap",
            "lab/annotations",
            30,
            "schema `lab.Annotation` is `jsonschema`, messages `json`",
        ),
        (
            "schemaless-channel.mcap",
            "/camera/raw",
            10,
            "no schema (schema id 0)",
        ),
    ] {
        let r = replay_file(&corpus(name), &opts(), |_| {}).unwrap();
        assert_eq!(r.summary.frames, 300, "{name}: {:?}", r.issues);
        assert!(r.read_error.is_none() && r.gaps.is_empty(), "{name}: {r:?}");
        assert_eq!((r.foreign_messages, r.undecodable), (messages, 0), "{name}");
        let note = format!("skipped foreign channel {channel} ({messages} messages): {why}");
        assert!(
            r.warnings
                .iter()
                .any(|w| w.contains(name) && w.contains(&note)),
            "{name}: {:?}",
            r.warnings
        );
    }
}

#[test]
fn damaged_files_replay_what_is_readable_and_say_where() {
    let r = replay_file(&corpus("truncated.mcap"), &opts(), |_| {}).unwrap();
    let e = r.read_error.unwrap();
    assert!(
        e.contains("truncated.mcap") && e.contains("truncated at byte"),
        "{e}"
    );
    assert!(r.summary.frames > 100 && r.summary.frames < 400);
    assert!(
        r.summary.first_difference.is_none(),
        "what was read still verifies"
    );

    let r = replay_file(&corpus("corrupt-chunk.mcap"), &opts(), |_| {}).unwrap();
    assert!(r.issues[0].contains("bad chunk CRC") && r.issues[0].contains("corrupt-chunk.mcap"));
    assert!(
        r.issues[0].contains("flexlab/lab1/actuator/current"),
        "{}",
        r.issues[0]
    );
    assert_eq!(
        r.gaps,
        vec![(200, 219)],
        "the skipped chunk is an exact gap"
    );
    // 20 missing samples are a short gap on this rig (docs/method.md §7.2): predicted
    // through, counted, one segment.
    assert_eq!(
        r.summary.segments, 1,
        "the pipeline predicts through the gap"
    );
    assert_eq!(r.summary.bridged_gaps, 1);
    assert_eq!(r.summary.predicted_samples, 20);
    assert_eq!(r.summary.frames, 380);
}

#[test]
fn bad_values_are_warnings_naming_channel_and_record() {
    let r = replay_file(&corpus("nan.mcap"), &opts(), |_| {}).unwrap();
    let text = r.issues.join("\n");
    assert!(
        text.contains(
            "non-finite value at sample 123 (channel flexlab/lab1/actuator/encoder, record 247)"
        ),
        "{text}"
    );
    assert_eq!(r.gaps, vec![(123, 123), (200, 200)]);

    let r = replay_file(&corpus("time-backwards.mcap"), &opts(), |_| {}).unwrap();
    assert!(r
        .issues
        .iter()
        .any(|i| i.contains("time goes backwards at sample 150")));

    let r = replay_file(&corpus("duplicates-and-gap.mcap"), &opts(), |_| {}).unwrap();
    let dups = r
        .issues
        .iter()
        .filter(|i| i.contains("duplicate sample"))
        .count();
    assert_eq!(dups, 10, "5 samples × 2 channels");
    assert_eq!(r.gaps, vec![(200, 219)]);
    assert_eq!(r.summary.frames, 280);
}

#[test]
fn an_undecodable_message_costs_only_itself() {
    let r = replay_file(&corpus("undecodable-message.mcap"), &opts(), |_| {}).unwrap();
    assert_eq!(r.summary.frames, 300, "{:?}", r.issues);
    assert!(r.gaps.is_empty() && r.read_error.is_none(), "{r:?}");
    assert_eq!(r.undecodable, 2);
    let text = r.issues.join("\n");
    assert!(
        text.contains("channel flexlab/lab1/actuator/current, message 302")
            && text.contains("undecodable message, skipped"),
        "{text}"
    );
    assert!(
        text.contains("channel flexlab/lab1/actuator/current, record 403: undecodable payload"),
        "{text}"
    );
}

#[test]
fn metadata_after_the_first_samples_is_found() {
    let r = replay_file(&corpus("late-metadata.mcap"), &opts(), |_| {}).unwrap();
    assert_eq!(r.params_source, ParamsSource::RigConfiguration);
    assert_eq!(r.experiment.as_deref(), Some("late"));
    assert_eq!(r.summary.frames, 300);
}

#[test]
fn forged_indexes_far_ahead_are_quarantined_not_adopted() {
    let r = replay_file(&corpus("forged-index.mcap"), &opts(), |_| {}).unwrap();
    assert_eq!(r.summary.frames, 300);
    assert_eq!(r.summary.segments, 1);
    assert!(r.gaps.is_empty(), "{:?}", r.gaps);
    assert_eq!(r.records.quarantined, 4);
    assert!(
        r.issues[0].contains(
            "quarantined 1 record(s) at sample 9223372036854775808 that did not continue the \
             channel's stream (channel flexlab/lab1/actuator/current, record 202)"
        ),
        "{:?}",
        r.issues
    );
}

#[test]
fn a_restarted_rig_is_two_segments_never_spliced() {
    for name in ["restart-numbered-on.mcap", "restart-from-zero.mcap"] {
        let r = replay_file(&corpus(name), &opts(), |_| {}).unwrap();
        assert_eq!(r.summary.frames, 400, "{name}: {:?}", r.issues);
        assert_eq!((r.summary.segments, r.summary.restarts), (2, 1), "{name}");
        assert!(r.summary.first_difference.is_none(), "{name}");
        assert_eq!(r.issues.len(), 1, "{name}: {:?}", r.issues);
        assert!(
            r.issues[0].contains(
                "the rig restarted (channel flexlab/lab1/events, record 1001): a new run and \
                 segment begin, nothing spliced"
            ),
            "{name}: {:?}",
            r.issues
        );
    }
}
