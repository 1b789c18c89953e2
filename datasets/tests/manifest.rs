//! The committed reference sessions against their manifest: regeneration is bit-identical,
//! replaying each gives the manifest's figures, and those figures meet the method's targets.

use std::path::{Path, PathBuf};

use flexlab_datasets::{check, regenerate_all, Manifest};

fn committed() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("flexlab-datasets-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

#[test]
fn regeneration_is_bit_identical_to_the_manifest() {
    let want = Manifest::load(&committed()).expect("committed manifest");
    let dir = temp_dir("regen");
    let got = regenerate_all(&dir, &mut |_| {}).expect("regenerate");
    for (g, w) in got
        .rigs
        .iter()
        .flat_map(|r| &r.files)
        .zip(want.rigs.iter().flat_map(|r| &r.files))
    {
        assert_eq!(g.file, w.file);
        assert_eq!(g.sha256, w.sha256, "{} regenerated differently", g.file);
    }
    assert_eq!(got, want);
    // And the committed files are the ones the manifest describes.
    let bad = check(&committed(), &want, false, &mut |_| {}).expect("check");
    assert!(bad.is_empty(), "{bad:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn replaying_the_committed_sessions_gives_the_manifest_figures() {
    let m = Manifest::load(&committed()).expect("committed manifest");
    let bad = check(&committed(), &m, true, &mut |_| {}).expect("check");
    assert!(bad.is_empty(), "{bad:?}");
}

#[test]
fn the_manifest_covers_every_experiment_and_meets_the_targets() {
    let m = Manifest::load(&committed()).expect("committed manifest");
    assert!(
        m.total_bytes() <= 20_000_000,
        "{} bytes of sessions",
        m.total_bytes()
    );
    for rig in &m.rigs {
        let names: Vec<&str> = rig.files.iter().map(|f| f.file.as_str()).collect();
        for stem in [
            "actuator",
            "actuator-cal",
            "rigid-move",
            "excite",
            "validate",
            "regulate",
            "pid",
            "track",
        ] {
            let f = format!("{}/{stem}.mcap", rig.preset);
            assert!(names.contains(&f.as_str()), "{f} missing: {names:?}");
        }
        // Every closed-loop session replays bit for bit with its logged coefficients.
        for f in rig.files.iter().filter(|f| f.figures.control.is_some()) {
            assert_eq!(f.figures.first_difference, None, "{}", f.file);
            assert_eq!(f.figures.verified_samples, f.figures.frames, "{}", f.file);
            assert_eq!(f.figures.frames, f.samples, "{}", f.file);
        }
        // Identification from the logs against the stored truth.
        let id = &rig.identification;
        let err = |v: f64, t: f64| 100.0 * ((v - t) / t).abs();
        let limit = if rig.preset == "lab" { 0.1 } else { 1.0 };
        assert!(
            err(id.mass.value, rig.rig.true_mass()) <= limit,
            "{}",
            rig.preset
        );
        assert!(
            err(id.kf.value, rig.rig.true_kf()) <= limit,
            "{}",
            rig.preset
        );
        for (k, t) in id.stiffness.iter().zip(&rig.rig.chain.stiffness) {
            assert!(
                err(k.value, *t) <= 1.0,
                "{}: k {} vs {t}",
                rig.preset,
                k.value
            );
        }
    }
    // The lab rig meets the control targets on its reference sessions: the LQR's, and the
    // tuned baseline's settling.
    let lab = m.rigs.iter().find(|r| r.preset == "lab").expect("lab");
    let control = |stem: &str| {
        lab.files
            .iter()
            .find(|f| f.file == format!("lab/{stem}.mcap"))
            .and_then(|f| f.figures.control.clone())
            .expect("closed-loop figures")
            .metrics
    };
    let lqr = control("regulate");
    let pid = control("pid");
    assert!(lqr.settling_time.is_some_and(|t| t <= 0.6), "{lqr:?}");
    assert!(lqr.overshoot_pct <= 2.0, "{lqr:?}");
    assert!(lqr.residual_rms <= 5e-6, "{lqr:?}");
    assert_eq!(lqr.saturated_samples, 0);
    // The tuned PID baseline settles before the last second (docs/method.md §9).
    assert!(pid.settling_time.is_some_and(|t| t <= 4.0), "{pid:?}");
    let excite = lab
        .files
        .iter()
        .find(|f| f.file == "lab/excite.mcap")
        .expect("excite");
    assert_eq!(excite.figures.position_error_pct.len(), lab.rig.n());
    for (max, rms) in &excite.figures.position_error_pct {
        assert!(*max <= 1.5 && *rms <= 0.5, "{max} {rms}");
    }
    // Out of sample (docs/method.md §9): the validation session, which identification did
    // not read, recorded with its own noise seed.
    let validate = lab
        .files
        .iter()
        .find(|f| f.file == "lab/validate.mcap")
        .expect("validate");
    assert_eq!(validate.experiment, "validate");
    assert_eq!(validate.figures.position_error_pct.len(), lab.rig.n());
    for (max, rms) in &validate.figures.position_error_pct {
        assert!(*max <= 1.5 && *rms <= 0.5, "validate: {max} {rms}");
    }
    for rig in &m.rigs {
        let params = std::fs::read_to_string(committed().join(&rig.params_file)).expect("params");
        assert!(
            !params.contains("validate"),
            "{}: identification read the validation session",
            rig.preset
        );
    }
}
