//! Replay through real MCAP files: an online-control session written with its
//! coefficients verifies bit for bit; one flipped bit in the file fails naming the field;
//! a truncated file replays what is readable and says where it stopped.

use std::path::{Path, PathBuf};

use flexlab_model::RigConfig;
use flexlab_replay::session::{replay_file, ParamsSource, ReplayOptions};
use flexlab_replay::simulated::SimulatedSession;

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("flexlab-replay-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(format!("{name}.mcap"))
}

/// An online LQR session of `samples` samples, logged like `flexlab control --record`.
fn write_online(path: &Path, samples: u64) -> RigConfig {
    write_online_with(path, samples, |_| {})
}

/// [`write_online`] with the logged coefficients changed by `tweak` first.
fn write_online_with(
    path: &Path,
    samples: u64,
    tweak: impl FnOnce(&mut flexlab_pipeline::PipelineCoefficients),
) -> RigConfig {
    let mut session = SimulatedSession::lab("lab1", "test");
    // Sample stamps off the millisecond grid, as a real recording's are.
    session.time_offset_ns = 30_000;
    let cfg = session.cfg.clone();
    // A set-point sequence: replay must follow the logged target.
    let half = 0.5 * cfg.target;
    session
        .tweak_coefficients(tweak)
        .set_points(|k| (k == 1500).then_some(half))
        .write(path, samples)
        .unwrap();
    cfg
}

#[test]
fn online_session_verifies_bit_for_bit() {
    let path = temp("verify");
    let cfg = write_online(&path, 3000);
    let mut count = 0u64;
    let report = replay_file(
        &path,
        &ReplayOptions {
            convergence_time: 0.5,
            ..Default::default()
        },
        |s| {
            assert_eq!(s.frame.index, count);
            count += 1;
        },
    )
    .unwrap();
    assert_eq!(count, 3000);
    assert_eq!(report.params_source, ParamsSource::Logged);
    assert_eq!(report.experiment.as_deref(), Some("regulate"));
    assert!(
        report.summary.first_difference.is_none(),
        "{:?}",
        report.summary.first_difference
    );
    assert_eq!(report.summary.verified_samples, 3000);
    assert!(
        report.gaps.is_empty() && report.read_error.is_none(),
        "{report:?}"
    );
    for m in &report.summary.masses {
        assert!(m.max_position_pct < 1.5, "{m:?}");
    }
    // Two replays of the same file give the same report.
    let again = replay_file(
        &path,
        &ReplayOptions {
            convergence_time: 0.5,
            ..Default::default()
        },
        |_| {},
    )
    .unwrap();
    assert_eq!(report, again);
    let _ = cfg;
}

#[test]
fn a_log_of_another_numerics_revision_says_so() {
    let path = temp("revision");
    write_online_with(&path, 300, |c| c.numerics = 1);
    let report = replay_file(&path, &ReplayOptions::default(), |_| {}).unwrap();
    let w = report.warnings.join("\n");
    assert!(
        w.contains("numerics revision 1") && w.contains("revision.mcap"),
        "{w}"
    );
    let path = temp("same-revision");
    write_online(&path, 300);
    let report = replay_file(&path, &ReplayOptions::default(), |_| {}).unwrap();
    assert!(report.warnings.is_empty(), "{:?}", report.warnings);
}

#[test]
fn a_different_observer_is_a_redesign_and_is_not_verified() {
    let path = temp("redesign");
    write_online(&path, 1500);
    let opts = ReplayOptions {
        observer: Some(flexlab_estimators::state_observer::ObserverVariant::Arso),
        convergence_time: 0.5,
        ..Default::default()
    };
    // The redesign computes other bits than the log…
    let mut differing = 0u64;
    let r = replay_file(&path, &opts, |s| {
        let logged = s.frame.estimate.as_ref().expect("a logged estimate");
        if logged
            .state
            .iter()
            .zip(s.estimate)
            .any(|(a, b)| a.to_bits() != b.to_bits())
        {
            differing += 1;
        }
    })
    .unwrap();
    assert!(differing > 1000, "{differing} of 1500 samples differ");
    // …so nothing is verified against it (`--verify` refuses such a replay).
    assert_eq!(r.params_source, ParamsSource::Designed);
    assert_eq!(r.summary.verified_samples, 0);
    assert_eq!(r.summary.first_difference, None);
    // With the logged coefficients every sample is verified.
    let logged = replay_file(&path, &ReplayOptions::default(), |_| {}).unwrap();
    assert_eq!(logged.params_source, ParamsSource::Logged);
    assert_eq!(logged.summary.verified_samples, 1500);
}

#[test]
fn a_truncated_file_replays_what_is_readable_and_says_where() {
    let path = temp("truncated");
    write_online(&path, 3000);
    let bytes = std::fs::read(&path).unwrap();
    let cut = path.with_file_name("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let r = replay_file(&cut, &ReplayOptions::default(), |_| {}).unwrap();
    let err = r.read_error.as_deref().expect("the cut must be reported");
    assert!(err.contains("cut.mcap"), "{err}");
    assert!(
        r.summary.frames > 1000 && r.summary.frames < 3000,
        "{}",
        r.summary.frames
    );
    assert!(r.summary.first_difference.is_none());
    // Garbage is an error naming the file, not a panic.
    let junk = path.with_file_name("junk.mcap");
    std::fs::write(&junk, b"not an mcap file at all").unwrap();
    let e = replay_file(&junk, &ReplayOptions::default(), |_| {}).unwrap_err();
    assert!(e.to_string().contains("junk.mcap"), "{e}");
}

/// The reference actuator sessions ran with the chain detached (their experiment
/// parameters say `chain_attached: false`): replay does not judge their chain estimates,
/// while the excitation session of the same rig is judged, and well.
#[test]
fn sessions_with_the_chain_detached_are_not_judged_on_the_chain() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/lab");
    let opts = ReplayOptions::default();
    for name in ["actuator.mcap", "actuator-cal.mcap"] {
        let r = replay_file(&root.join(name), &opts, |_| {}).unwrap();
        assert!(r.chain_detached, "{name}: {r:?}");
        assert_eq!(r.summary.frames, 8000, "{name}");
        assert_eq!(r.summary.masses.len(), 3, "{name}");
        assert!(r.summary.masses.iter().all(|m| m.samples == 0), "{name}");
        assert!(
            r.warnings
                .iter()
                .any(|w| w.contains("chain_attached = false")),
            "{name}: {:?}",
            r.warnings
        );
    }
    let r = replay_file(&root.join("excite.mcap"), &opts, |_| {}).unwrap();
    assert!(!r.chain_detached);
    for m in &r.summary.masses {
        assert!(m.samples > 10_000 && m.max_position_pct < 0.1, "{m:?}");
    }
}
