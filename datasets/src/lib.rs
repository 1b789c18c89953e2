//! The reference sessions: every experiment of the method on the simulated `lab`
//! and `sim` rigs, as a lab would run them — the identification runs, identification from
//! their logs, then the closed-loop runs with the identified parameters — written as
//! self-describing zstd MCAP sessions, with a manifest (`manifest.json`): per file its
//! sha256, the experiment's parameters and the figures replay gives on it, and per rig its
//! true parameters and what identification found.
//!
//! Regeneration is bit-identical: the experiments run in process
//! ([`run_local`](flexlab_pipeline::experiment::lockstep::run_local), which logs exactly
//! what a lockstep zenoh run logs), log times are [`EPOCH_NS`] plus the sample time, and the host
//! and start time in the files are fixed. `flexlab datasets regenerate` calls [`regenerate`];
//! `flexlab datasets check` compares files and figures with the manifest.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use flexlab_model::RigConfig;
use flexlab_pipeline::experiment::lockstep::{run_local, LocalRun};
use flexlab_pipeline::experiment::plan::{ClosedLoop, ExperimentPlan};
use flexlab_pipeline::experiment::Experiment;
use flexlab_pipeline::identify::Identification;
use flexlab_recorder::SessionInfo;
use flexlab_replay::compare::{session_metrics, SessionControl};
use flexlab_replay::identify::{identify_sessions, params_toml};
use flexlab_replay::session::{replay_file, ParamsSource, ReplayOptions};
use flexlab_replay::sink::PlanLog;
use flexlab_rig::{experiment_config, Rig};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// Log time of every reference session's sample 0: 2026-01-01T00:00:00Z, ns since the
/// UNIX epoch.
pub const EPOCH_NS: u64 = 1_767_225_600_000_000_000;
/// The host name stored in the reference sessions.
pub const HOST: &str = "flexlab-datasets";
/// zstd level of the reference sessions (smaller files than the recorder's default 3).
pub const COMPRESSION_LEVEL: i32 = 15;
/// The manifest's file name, in the datasets folder.
pub const MANIFEST: &str = "manifest.json";
/// Seconds after the start before estimation errors are judged: the method's
/// ([`flexlab_pipeline::targets::CONVERGENCE_TIME`]).
pub use flexlab_pipeline::targets::CONVERGENCE_TIME;

/// Errors of building or checking the datasets.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: {what}")]
    Invalid { file: String, what: String },
    #[error(transparent)]
    Write(#[from] flexlab_recorder::WriteError),
    #[error(transparent)]
    Plan(#[from] flexlab_pipeline::experiment::plan::PlanError),
    #[error(transparent)]
    Log(#[from] flexlab_pipeline::experiment::lockstep::LogError),
    #[error(transparent)]
    Replay(#[from] flexlab_replay::session::ReplayError),
    #[error(transparent)]
    Identify(#[from] flexlab_replay::identify::SessionIdentifyError),
    #[error(transparent)]
    Compare(#[from] flexlab_replay::compare::CompareError),
    #[error(transparent)]
    Rig(#[from] flexlab_rig::RigError),
    #[error(transparent)]
    Config(#[from] flexlab_model::ConfigError),
}

fn io(file: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        file: file.display().to_string(),
        source,
    }
}

/// The identification experiments, in the order they run: file stem and experiment.
pub fn identification_experiments() -> Vec<(&'static str, Experiment)> {
    vec![
        (
            "actuator",
            Experiment::Actuator {
                calibration_mass: 0.0,
            },
        ),
        (
            "actuator-cal",
            Experiment::Actuator {
                calibration_mass: flexlab_pipeline::sim::CALIBRATION_MASS,
            },
        ),
        ("rigid-move", Experiment::RigidMove),
        ("excite", Experiment::Excite),
    ]
}

/// The validation experiments (docs/method.md §9): recorded like the identification runs,
/// never given to identification; the observers are judged on them.
pub fn validation_experiments() -> Vec<(&'static str, Experiment)> {
    vec![("validate", Experiment::Validate)]
}

/// The closed-loop experiments, in the order they run.
pub const CLOSED_LOOP: [ClosedLoop; 3] = [ClosedLoop::Regulate, ClosedLoop::Pid, ClosedLoop::Track];

/// What replay gives on one file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Figures {
    /// Frames replayed.
    pub frames: u64,
    /// Gaps in the actuator samples.
    pub gaps: u64,
    /// Where the replayed coefficients came from (logged for closed-loop runs, the
    /// identified parameters for the chain-attached identification runs).
    pub params_source: ParamsSource,
    /// Samples compared bit for bit with the logged estimates (closed-loop runs).
    pub verified_samples: u64,
    /// The first bit difference, if any (`None`: bit-exact).
    pub first_difference: Option<String>,
    /// Per chain mass `(max, RMS)` position error, % of the step, after
    /// [`CONVERGENCE_TIME`] (chain-attached runs).
    pub position_error_pct: Vec<(f64, f64)>,
    /// The regulation figures from the auxiliary encoders (closed-loop runs).
    pub control: Option<SessionControl>,
}

/// One reference session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileEntry {
    /// Path relative to the datasets folder (`lab/excite.mcap`).
    pub file: String,
    /// sha256 of the file (hex).
    pub sha256: String,
    /// Size (bytes).
    pub bytes: u64,
    /// Experiment name.
    pub experiment: String,
    /// The experiment's parameters (the `flexlab.experiment` metadata).
    pub parameters: serde_json::Value,
    /// Samples.
    pub samples: u64,
    /// What replay gives on it.
    pub figures: Figures,
}

/// One rig's reference sessions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RigEntry {
    /// Preset name.
    pub preset: String,
    /// The rig id in the files.
    pub rig_id: String,
    /// The rig's configuration, true parameters included (exact f64).
    pub rig: RigConfig,
    /// What identification found from the identification sessions.
    pub identification: Identification,
    /// The identified parameters file, relative to the datasets folder.
    pub params_file: String,
    /// The sessions.
    pub files: Vec<FileEntry>,
}

/// The datasets' manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// How the files were made.
    pub generator: String,
    /// The rigs.
    pub rigs: Vec<RigEntry>,
}

impl Manifest {
    /// Read `dir/manifest.json`.
    pub fn load(dir: &Path) -> Result<Self, DatasetError> {
        let path = dir.join(MANIFEST);
        let text = std::fs::read_to_string(&path).map_err(io(&path))?;
        serde_json::from_str(&text).map_err(|e| DatasetError::Invalid {
            file: path.display().to_string(),
            what: e.to_string(),
        })
    }

    /// Write `dir/manifest.json` (pretty JSON, exact f64).
    pub fn save(&self, dir: &Path) -> Result<PathBuf, DatasetError> {
        let path = dir.join(MANIFEST);
        let text = serde_json::to_string_pretty(self).map_err(|e| DatasetError::Invalid {
            file: path.display().to_string(),
            what: e.to_string(),
        })?;
        std::fs::write(&path, format!("{text}\n")).map_err(io(&path))?;
        Ok(path)
    }

    /// Total size of the sessions (bytes).
    pub fn total_bytes(&self) -> u64 {
        self.rigs
            .iter()
            .flat_map(|r| &r.files)
            .map(|f| f.bytes)
            .sum()
    }
}

/// sha256 of a file, hex.
pub fn sha256_file(path: &Path) -> Result<String, DatasetError> {
    let mut f = std::fs::File::open(path).map_err(io(path))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf).map_err(io(path))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// The session info of every reference file: fixed host and start, a higher zstd level.
pub fn session_info() -> SessionInfo {
    let mut info = SessionInfo::new(HOST, EPOCH_NS);
    info.options.compression_level = COMPRESSION_LEVEL;
    info
}

/// Run `plan` in process on a fresh rig of configuration `cfg` and write it to `path`. The
/// rig draws the experiment's own noise ([`experiment_config`]`(cfg, plan.name)`,
/// docs/method.md §1) and the session stores that configuration, its seed included.
pub fn write_session(
    cfg: &RigConfig,
    rig_id: &str,
    plan: ExperimentPlan,
    path: &Path,
) -> Result<(), DatasetError> {
    let rig_cfg = experiment_config(cfg, &plan.name);
    let mut rig = Rig::new(&rig_cfg, plan.setup)?;
    let toml = rig_cfg.to_toml();
    let mut sink = plan.create_log(path, rig_id, &toml, session_info())?;
    let opts = plan.options(rig_id, cfg, std::time::Duration::ZERO);
    let run = run_local(
        &mut rig,
        &opts,
        plan.law,
        &mut sink,
        &LocalRun::at(EPOCH_NS),
    );
    let closed = sink.log.finish();
    run?;
    closed?;
    Ok(())
}

/// What replay gives on `path` (named `name` in the figures, e.g. `lab/pid.mcap`): with the logged coefficients (closed-loop runs: bit-exact
/// verification) or the identified parameters `params` (identification runs).
pub fn figures(
    path: &Path,
    name: &str,
    params: &flexlab_pipeline::PipelineParams,
    closed_loop: bool,
    chain_attached: bool,
) -> Result<Figures, DatasetError> {
    let opts = ReplayOptions {
        params: (!closed_loop).then(|| params.clone()),
        observer: None,
        convergence_time: CONVERGENCE_TIME,
        window: 64,
    };
    let r = replay_file(path, &opts, |_| {})?;
    if let Some(e) = &r.read_error {
        return Err(DatasetError::Invalid {
            file: path.display().to_string(),
            what: e.clone(),
        });
    }
    let control = if closed_loop {
        let mut c = session_metrics(path)?;
        c.file = name.to_string();
        Some(c)
    } else {
        None
    };
    Ok(Figures {
        frames: r.summary.frames,
        gaps: r.gaps.len() as u64,
        params_source: r.params_source,
        verified_samples: r.summary.verified_samples,
        first_difference: r.summary.first_difference.map(|d| d.to_string()),
        position_error_pct: if chain_attached {
            r.summary
                .masses
                .iter()
                .map(|m| (m.max_position_pct, m.rms_position_pct))
                .collect()
        } else {
            Vec::new()
        },
        control,
    })
}

/// Regenerate one rig's reference sessions into `root/<preset>/` and return its manifest
/// entry. `progress` hears each step.
pub fn regenerate(
    preset: &str,
    root: &Path,
    progress: &mut dyn FnMut(&str),
) -> Result<RigEntry, DatasetError> {
    let cfg = RigConfig::preset(preset)?;
    let rig_id = format!("ref-{preset}");
    let dir = root.join(preset);
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    // What each session is, from its plan (the file stores the same).
    struct Made {
        file: String,
        experiment: String,
        parameters: serde_json::Value,
        samples: u64,
        closed_loop: bool,
        attached: bool,
    }
    let mut made: Vec<Made> = Vec::new();
    let write = |stem: &str, plan: ExperimentPlan| -> Result<Made, DatasetError> {
        let m = Made {
            file: format!("{preset}/{stem}.mcap"),
            experiment: plan.name.clone(),
            parameters: plan.parameters.clone(),
            samples: plan.samples,
            closed_loop: plan.coefficients.is_some(),
            attached: plan.setup.chain_attached,
        };
        write_session(&cfg, &rig_id, plan, &root.join(&m.file))?;
        Ok(m)
    };

    for (stem, exp) in identification_experiments() {
        progress(&format!("{preset}: {stem}"));
        made.push(write(stem, ExperimentPlan::driven(&exp, &cfg, None))?);
    }

    progress(&format!("{preset}: identification"));
    let id_files: Vec<PathBuf> = made.iter().map(|m| root.join(&m.file)).collect();
    let id = identify_sessions(&id_files)?.identification;
    let params_file = format!("{preset}/params.toml");
    let names: Vec<String> = made.iter().map(|m| m.file.clone()).collect();
    let text = params_toml(&id, &names).map_err(|e| DatasetError::Invalid {
        file: params_file.clone(),
        what: e.to_string(),
    })?;
    let params_path = root.join(&params_file);
    std::fs::write(&params_path, text).map_err(io(&params_path))?;

    // Out of sample: recorded after identification, which never reads it.
    for (stem, exp) in validation_experiments() {
        progress(&format!("{preset}: {stem}"));
        made.push(write(stem, ExperimentPlan::driven(&exp, &cfg, None))?);
    }

    for kind in CLOSED_LOOP {
        progress(&format!("{preset}: {}", kind.name()));
        let plan = ExperimentPlan::closed_loop(
            kind,
            id.params.clone(),
            "params",
            kind.default_schedule(cfg.target),
            cfg.ts,
            None,
        )?;
        made.push(write(kind.name(), plan)?);
    }

    let mut files = Vec::new();
    for m in made {
        progress(&format!("{}: replay", m.file));
        let path = root.join(&m.file);
        files.push(FileEntry {
            sha256: sha256_file(&path)?,
            bytes: std::fs::metadata(&path).map_err(io(&path))?.len(),
            figures: figures(&path, &m.file, &id.params, m.closed_loop, m.attached)?,
            file: m.file,
            experiment: m.experiment,
            parameters: m.parameters,
            samples: m.samples,
        });
    }
    Ok(RigEntry {
        preset: preset.to_string(),
        rig_id,
        rig: cfg,
        identification: id,
        params_file,
        files,
    })
}

/// Regenerate every rig (`lab`, `sim`) into `root` and write the manifest.
pub fn regenerate_all(
    root: &Path,
    progress: &mut dyn FnMut(&str),
) -> Result<Manifest, DatasetError> {
    let rigs = ["lab", "sim"]
        .iter()
        .map(|p| regenerate(p, root, progress))
        .collect::<Result<Vec<_>, _>>()?;
    let m = Manifest {
        generator: format!(
            "flexlab datasets regenerate (flexlab {})",
            env!("CARGO_PKG_VERSION")
        ),
        rigs,
    };
    m.save(root)?;
    Ok(m)
}

/// A difference between the datasets on disk and the manifest.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Mismatch {
    /// The file.
    pub file: String,
    /// What differs.
    pub what: String,
}

/// Check the files under `root` against `manifest`: sha256, and (with `replay`) that
/// replaying each gives the manifest's figures exactly.
pub fn check(
    root: &Path,
    manifest: &Manifest,
    replay: bool,
    progress: &mut dyn FnMut(&str),
) -> Result<Vec<Mismatch>, DatasetError> {
    let mut out = Vec::new();
    for rig in &manifest.rigs {
        let params_path = root.join(&rig.params_file);
        let text = std::fs::read_to_string(&params_path).map_err(io(&params_path))?;
        let params: flexlab_pipeline::PipelineParams =
            toml_params(&text).map_err(|what| DatasetError::Invalid {
                file: params_path.display().to_string(),
                what,
            })?;
        if params != rig.identification.params {
            out.push(Mismatch {
                file: rig.params_file.clone(),
                what: "parameters differ from the manifest's identification".into(),
            });
        }
        for f in &rig.files {
            progress(&f.file);
            let path = root.join(&f.file);
            let sha = sha256_file(&path)?;
            if sha != f.sha256 {
                out.push(Mismatch {
                    file: f.file.clone(),
                    what: format!("sha256 {sha}, manifest {}", f.sha256),
                });
            }
            if replay {
                let closed_loop = f.figures.control.is_some();
                let attached = !f.figures.position_error_pct.is_empty();
                let got = figures(&path, &f.file, &params, closed_loop, attached)?;
                if got != f.figures {
                    out.push(Mismatch {
                        file: f.file.clone(),
                        what: format!(
                            "replay figures differ: got {}, manifest {}",
                            serde_json::to_string(&got).unwrap_or_default(),
                            serde_json::to_string(&f.figures).unwrap_or_default()
                        ),
                    });
                }
            }
        }
    }
    Ok(out)
}

/// Parse a `params.toml` (its comment header included).
fn toml_params(text: &str) -> Result<flexlab_pipeline::PipelineParams, String> {
    toml::from_str(text).map_err(|e: toml::de::Error| e.to_string())
}

/// The manifest entries by file, for lookups.
pub fn by_file(m: &Manifest) -> BTreeMap<&str, &FileEntry> {
    m.rigs
        .iter()
        .flat_map(|r| &r.files)
        .map(|f| (f.file.as_str(), f))
        .collect()
}
