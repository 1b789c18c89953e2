//! Identification from session files (docs/method.md §4, §6): read the runs of the
//! identification experiments (`actuator`, `actuator` with a calibration mass, `excite`,
//! optionally `rigid-move`) and identify actuator and chain from their actuator signals.
//! What `flexlab identify`, the demo and the reference datasets call.

use std::path::Path;

use flexlab_pipeline::identify::known_kf::validate_run;
use flexlab_pipeline::identify::{
    identify_with, AxisOptions, Identification, IdentifyError, RunKind, RunRecord,
};

use crate::session::{read_run, RecordedRun, ReplayError};

/// Errors of identifying from files.
#[derive(Debug, thiserror::Error)]
pub enum SessionIdentifyError {
    #[error(transparent)]
    Read(#[from] ReplayError),
    #[error("no identification experiment among the files")]
    NoRuns,
    /// The data cannot determine the parameters (the reason says what is missing).
    #[error("cannot identify: {0}")]
    Undetermined(String),
    #[error("{0}")]
    Identify(IdentifyError),
    /// A validation session that is one of the identification sessions.
    #[error(
        "--validate {validation}: the same run as {identified}, used for identification; a \
         validation session must be another record"
    )]
    ValidatedInSample {
        validation: String,
        identified: String,
    },
}

/// The kind of identification run an experiment name is, if any.
pub fn run_kind(name: &str) -> Option<RunKind> {
    if name.starts_with("actuator") {
        Some(RunKind::Actuator)
    } else if name == "rigid-move" {
        Some(RunKind::RigidMove)
    } else if name == "excite" {
        Some(RunKind::Excite)
    } else {
        None
    }
}

/// What [`identify_sessions`] found.
#[derive(Debug, Clone)]
pub struct SessionIdentification {
    /// The identification.
    pub identification: Identification,
    /// Files that are not identification experiments (skipped), with their experiment.
    pub skipped: Vec<(String, String)>,
    /// The `excite` run identification used (the observer tuning's run, docs/method.md
    /// §7.1), as read: callers tune on it without reading the file again.
    pub excite: Option<RecordedRun>,
}

/// Identify actuator and chain from the identification runs among `files`. The nominal
/// values (chain masses, filters, pitch) come from the first run's stored configuration.
pub fn identify_sessions<P: AsRef<Path>>(
    files: &[P],
) -> Result<SessionIdentification, SessionIdentifyError> {
    identify_and_validate(files, &[] as &[P], &AxisOptions::default())
}

/// [`identify_sessions`] set up as `opts` say, then the identified actuator's predicted
/// force on each of `validate` (docs/method.md §4.1), refusing one that is the same run as
/// an identification session (the same file, or the same encoder samples bit for bit).
pub fn identify_and_validate<P: AsRef<Path>, Q: AsRef<Path>>(
    files: &[P],
    validate: &[Q],
    opts: &AxisOptions,
) -> Result<SessionIdentification, SessionIdentifyError> {
    let (mut found, identified) = identify_runs(files, opts)?;
    for v in validate {
        let run = read_run(v.as_ref())?;
        let mark = RunMark::of(&run);
        if let Some(same) = identified.iter().find(|r| r.same_run(&mark, v.as_ref())) {
            return Err(SessionIdentifyError::ValidatedInSample {
                validation: run.file.clone(),
                identified: same.file.clone(),
            });
        }
        let id = &mut found.identification;
        let nominal = &run.rig;
        let record = RunRecord {
            name: &run.file,
            kind: RunKind::Actuator,
            calibration_mass: 0.0,
            current: &run.current,
            command: run.commands(),
            position: &run.position,
            velocity: &run.velocity,
        };
        let figure = validate_run(&id.params.actuator, nominal, &record, opts)
            .map_err(SessionIdentifyError::Identify)?;
        id.validation.push(figure);
    }
    Ok(found)
}

/// What tells a run apart from another: its file and the digest of its encoder samples'
/// bits (taken as the run is read, so a validation session is checked without reading
/// the identification sessions again).
struct RunMark {
    file: String,
    samples: usize,
    digest: u64,
}

impl RunMark {
    fn of(r: &RecordedRun) -> Self {
        let bytes: Vec<u8> = r.position.iter().flat_map(|x| x.to_le_bytes()).collect();
        Self {
            file: r.file.clone(),
            samples: r.position.len(),
            digest: flexlab_pipeline::gate::digest(&bytes),
        }
    }

    /// Whether `v` (read from `path`) is this run: the same file, or the same encoder
    /// samples.
    fn same_run(&self, v: &RunMark, path: &Path) -> bool {
        let canonical = |p: &Path| std::fs::canonicalize(p).ok();
        let same_file =
            canonical(Path::new(&self.file)).is_some_and(|a| Some(a) == canonical(path));
        same_file || (self.samples == v.samples && self.digest == v.digest)
    }
}

/// Identify from `files`; also the marks of every file read (for the validation check).
fn identify_runs<P: AsRef<Path>>(
    files: &[P],
    opts: &AxisOptions,
) -> Result<(SessionIdentification, Vec<RunMark>), SessionIdentifyError> {
    let mut runs = Vec::new();
    let mut skipped = Vec::new();
    let mut notes = Vec::new();
    let mut marks = Vec::with_capacity(files.len());
    for f in files {
        let r = read_run(f.as_ref())?;
        marks.push(RunMark::of(&r));
        notes.extend(r.notes.iter().cloned());
        let name = r.experiment.clone().unwrap_or_default();
        let Some(kind) = run_kind(&name) else {
            skipped.push((r.file.clone(), name));
            continue;
        };
        let cal = r.parameters["calibration_mass"].as_f64().unwrap_or(0.0);
        runs.push((kind, cal, r));
    }
    let Some((_, _, first)) = runs.first() else {
        return Err(SessionIdentifyError::NoRuns);
    };
    let nominal = first.rig.clone();
    let records: Vec<RunRecord<'_>> = runs
        .iter()
        .map(|(kind, cal, r)| RunRecord {
            name: &r.file,
            kind: *kind,
            calibration_mass: *cal,
            current: &r.current,
            command: r.commands(),
            position: &r.position,
            velocity: &r.velocity,
        })
        .collect();
    let result = identify_with(&nominal, &records, opts);
    drop(records);
    let excite = runs
        .into_iter()
        .find(|(kind, _, _)| *kind == RunKind::Excite)
        .map(|(_, _, r)| r);
    match result {
        Ok(mut identification) => {
            // What the reading adapted (foreign channels skipped, velocities derived) comes
            // first among the notes.
            notes.append(&mut identification.notes);
            identification.notes = notes;
            Ok((
                SessionIdentification {
                    identification,
                    skipped,
                    excite,
                },
                marks,
            ))
        }
        Err(IdentifyError::Undetermined(why)) => Err(SessionIdentifyError::Undetermined(why)),
        Err(e) => Err(SessionIdentifyError::Identify(e)),
    }
}

/// `params.toml` as `flexlab identify` writes it: a comment header naming the files and
/// the actuator figures, then the pipeline parameters (exact f64).
pub fn params_toml(id: &Identification, files: &[String]) -> Result<String, toml::ser::Error> {
    let text = toml::to_string(&id.params)?;
    Ok(format!(
        "# flexlab identify: pipeline parameters identified from {}\n\
         # mass {:.6e} ± {:.1e} kg, kf {:.6e} ± {:.1e} N/A, actuator condition number {:.1}\n{text}",
        files.join(", "),
        id.mass.value,
        id.mass.sigma,
        id.kf.value,
        id.kf.sigma,
        id.actuator_condition_number
    ))
}
