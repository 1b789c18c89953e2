//! Helpers of the import tests: a simulated session to start from, its samples, and the
//! replay figures to compare.
#![allow(dead_code)] // each test binary uses its own subset

use std::path::{Path, PathBuf};

use flexlab_import::mapping::{ExperimentSpec, Mapping};
use flexlab_import::{import, ImportError, ImportOptions, ImportReport, Rig};
use flexlab_model::RigConfig;
use flexlab_pipeline::PipelineParams;
use flexlab_recorder::read_session;
use flexlab_replay::session::{replay_file, ReplayOptions, ReplayReport};
use flexlab_replay::simulated::SimulatedSession;
use flexlab_schemas::{ActuatorEncoder, AuxEncoders, MotorCurrent};

/// An empty temporary folder for this test binary, process and `name`.
pub fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "flexlab-import-{}-{}-{name}",
        env!("CARGO_CRATE_NAME"),
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// One sample of a session: index, time, current, position, velocity, aux.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub index: u64,
    pub time_ns: u64,
    pub current: f64,
    pub position: f64,
    pub velocity: f64,
    pub aux: Vec<f64>,
}

/// A simulated online session of the `lab` rig (LQR, auxiliary encoders).
pub fn original(path: &Path, samples: u64) -> Vec<Row> {
    SimulatedSession::lab("lab1", "t")
        .write(path, samples)
        .unwrap();
    rows(path)
}

/// The samples of a session, in index order.
pub fn rows(path: &Path) -> Vec<Row> {
    let s = read_session(path).unwrap();
    let cur = s.decode_all::<MotorCurrent>().unwrap();
    let enc = s.decode_all::<ActuatorEncoder>().unwrap();
    let aux = s.decode_all::<AuxEncoders>().unwrap();
    let mut out: Vec<Row> = cur
        .iter()
        .zip(&enc)
        .map(|(c, e)| {
            assert_eq!(c.index, e.index);
            Row {
                index: c.index,
                time_ns: c.time_ns,
                current: c.current.unwrap(),
                position: e.position.unwrap(),
                velocity: e.velocity.unwrap(),
                aux: Vec::new(),
            }
        })
        .collect();
    for a in aux {
        if let Some(r) = out.iter_mut().find(|r| r.index == a.index) {
            r.aux = a.positions;
        }
    }
    out
}

/// The rig configuration stored in a session.
pub fn rig_of(path: &Path) -> Rig {
    let s = read_session(path).unwrap();
    Rig::from_toml(s.rig_config().unwrap(), "session").unwrap()
}

/// The `lab` rig's true parameters: what both replays of a comparison design from.
pub fn params() -> PipelineParams {
    PipelineParams::from_truth(&RigConfig::lab())
}

/// Replay with the same designed parameters.
pub fn replay(path: &Path) -> ReplayReport {
    let opts = ReplayOptions {
        params: Some(params()),
        convergence_time: 0.5,
        ..ReplayOptions::default()
    };
    replay_file(path, &opts, |_| {}).unwrap()
}

/// Import with a mapping text.
pub fn import_with(
    input: &Path,
    mapping: &str,
    rig: Rig,
    out: &Path,
) -> Result<ImportReport, ImportError> {
    let m = Mapping::parse(mapping, "test mapping")?;
    import(
        input,
        &m,
        &ImportOptions {
            rig,
            rig_id: None,
            experiment: ExperimentSpec::default(),
        },
        out,
    )
}
