//! Identification from session files reads the commands the runs logged and regresses on
//! the current they predict (docs/method.md §4, "The current regressor"); a file without
//! them (a foreign log) is identified on its measured current, and says so.

use std::path::{Path, PathBuf};

use flexlab_estimators::drive_current::CurrentSource;
use flexlab_replay::identify::identify_sessions;

fn lab(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../datasets/lab")
        .join(name)
}

/// `src` copied to `dst` without its `command/current` channel (metadata kept).
fn without_commands(src: &Path, dst: &Path) {
    let buf = std::fs::read(src).expect("read the session");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(dst).expect("create the copy"),
    ))
    .expect("writer");
    for rec in mcap::read::LinearReader::new(&buf).expect("linear reader") {
        if let mcap::records::Record::Metadata(m) = rec.expect("record") {
            w.write_metadata(&m).expect("metadata");
        }
    }
    for msg in mcap::MessageStream::new(&buf).expect("messages") {
        let msg = msg.expect("message");
        if !msg.channel.topic.ends_with("command/current") {
            w.write(&msg).expect("write");
        }
    }
    w.finish().expect("finish");
}

#[test]
fn recorded_commands_drive_the_regressor_and_their_absence_is_stated() {
    let files = [
        lab("actuator.mcap"),
        lab("actuator-cal.mcap"),
        lab("excite.mcap"),
    ];
    let id = identify_sessions(&files).expect("identify").identification;
    assert_eq!(id.actuator_current.len(), 2);
    for d in &id.actuator_current {
        assert_eq!(d.source, CurrentSource::Command, "{}", d.why);
        // `lab`'s drive follows its command: the fit leaves the sensor's noise (2 mA).
        assert!(
            (d.residual_rms / d.noise_std - 1.0).abs() < 0.05,
            "{}",
            d.why
        );
        assert!(d.at_limit > 0, "the lab runs clip: {}", d.why);
    }
    assert!(
        id.notes
            .iter()
            .any(|n| n.contains("actuator run `actuator.mcap`") && n.contains("from the command")),
        "{:?}",
        id.notes
    );
    let dir = std::env::temp_dir().join(format!("flexlab-nocmd-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let stripped = [dir.join("actuator.mcap"), dir.join("actuator-cal.mcap")];
    without_commands(&files[0], &stripped[0]);
    without_commands(&files[1], &stripped[1]);
    let foreign = identify_sessions(&[stripped[0].clone(), stripped[1].clone(), files[2].clone()])
        .expect("identify without commands")
        .identification;
    for d in &foreign.actuator_current {
        assert_eq!(d.source, CurrentSource::Measured, "{}", d.why);
        assert!(d.why.contains("no command recorded"), "{}", d.why);
    }
    // The measured current carries the sensor's noise into the estimate: a larger σ.
    assert!(
        foreign.mass.sigma > 1.5 * id.mass.sigma,
        "{} vs {}",
        foreign.mass.sigma,
        id.mass.sigma
    );
    let _ = std::fs::remove_dir_all(&dir);
}
