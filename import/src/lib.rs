//! Lab logs into flexlab sessions: CSV and Parquet tables and ROS 2 bags (rosbag2 in MCAP),
//! mapped signal by signal by a TOML mapping file ([`mapping`]), their sample timing
//! checked against the rig's period ([`timing`]), written as a session exactly like a
//! recorded one ([`session`]), so `flexlab identify`, `replay` and `compare` take it as
//! they take a recorded one. `flexlab import` is the command; `docs/import.md` the guide.
//!
//! Every source streams (constant memory): [`csv`] line by line, [`parquet`] a batch at
//! a time, [`ros2`] record by record.

pub mod csv;
pub mod mapping;
pub mod parquet;
pub mod ros2;
pub mod session;
pub mod source;
pub mod timing;

use std::collections::BTreeMap;
use std::path::Path;

use flexlab_model::RigConfig;
use flexlab_recorder::{ReadError, SessionInfo, WriteError};
use serde::Serialize;

use crate::mapping::{ExperimentSpec, Format, Mapping, MappingError, TimeBase, TimingPolicy};
use crate::session::SessionOut;
use crate::source::{RawRow, Source};
use crate::timing::{Pushed, Timing, TimingReport};

/// How many characters of a received text (a line, a field, a name) an error message
/// quotes at most (docs/import.md, "What holds on hostile input").
pub const QUOTE_CHARS: usize = 80;

/// At most [`QUOTE_CHARS`] characters of `text`, for an error message: control characters
/// shown as `\u{fffd}`, `…` marking a cut.
pub fn quote(text: &str) -> String {
    let mut out: String = text
        .chars()
        .take(QUOTE_CHARS)
        .map(|c| if c.is_control() { '\u{fffd}' } else { c })
        .collect();
    if text.chars().nth(QUOTE_CHARS).is_some() {
        out.push('…');
    }
    out
}

/// Why an import failed. Each names the file and, for bad data, the row and column.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error(transparent)]
    Mapping(#[from] MappingError),
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    /// The file is not what the mapping says (a missing column or topic, an unsupported
    /// schema).
    #[error("{file}: {what}")]
    Format { file: String, what: String },
    /// A value that is not usable.
    #[error("{file} {at}, column `{column}`: {what}")]
    Row {
        file: String,
        at: String,
        column: String,
        what: String,
    },
    /// The `reject` policy refused a row.
    #[error("{file} {at}: {what} (timing.policy = \"reject\"; `keep` or `resample` accept it and report it)")]
    Timing {
        file: String,
        at: String,
        what: String,
    },
    /// The mapping and the rig disagree.
    #[error("{what}")]
    Rig { what: String },
    #[error(transparent)]
    Write(#[from] WriteError),
    /// A bag the reader refuses (damaged, cut short, not MCAP); the error names the file
    /// and the record.
    #[error(transparent)]
    Read(#[from] ReadError),
}

/// The rig the log comes from.
#[derive(Debug, Clone)]
pub struct Rig {
    /// Its configuration TOML, stored in the session as `flexlab.rig` (a rig file's text
    /// as written, or a preset's).
    pub toml: String,
    pub config: RigConfig,
}

impl Rig {
    /// A rig file's text, validated; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ImportError> {
        let config = RigConfig::from_toml(text, origin).map_err(|e| ImportError::Rig {
            what: e.to_string(),
        })?;
        Ok(Self {
            toml: text.to_string(),
            config,
        })
    }

    /// A preset (`lab`, `sim`).
    pub fn preset(name: &str) -> Result<Self, ImportError> {
        let config = RigConfig::preset(name).map_err(|e| ImportError::Rig {
            what: e.to_string(),
        })?;
        Ok(Self {
            toml: config.to_toml(),
            config,
        })
    }
}

/// What the command line adds to the mapping.
#[derive(Debug, Clone)]
pub struct ImportOptions {
    pub rig: Rig,
    /// Overrides the mapping's `rig_id`.
    pub rig_id: Option<String>,
    /// Each key set overrides the mapping's `[experiment]` key.
    pub experiment: ExperimentSpec,
}

/// What an import did.
#[derive(Debug, Clone, Serialize)]
pub struct ImportReport {
    pub input: String,
    pub output: String,
    pub format: String,
    pub rig: String,
    pub rig_id: String,
    /// The experiment name written (`flexlab.experiment` `name`).
    pub experiment: String,
    /// The experiment parameters written (JSON).
    pub parameters: serde_json::Value,
    pub timing: TimingReport,
    /// Samples written without ground truth (a truth value missing).
    pub truth_missing: u64,
    /// The signals the log did not have and the session derives, each with how (the
    /// velocity, the current of a drive that logs only its command).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub derived: Vec<String>,
    /// Messages written to the session.
    pub messages: u64,
    /// Per-source notes (ROS 2: messages per topic, values held over).
    pub notes: Vec<String>,
}

fn format_name(f: Format) -> &'static str {
    match f {
        Format::Csv => "csv",
        Format::Parquet => "parquet",
        Format::Ros2 => "ros2",
    }
}

/// The experiment name and parameters (JSON) of a session from the mapping and the flags.
pub fn experiment(
    mapping: &ExperimentSpec,
    flags: &ExperimentSpec,
    rig: &RigConfig,
    mapping_file: &str,
) -> Result<(String, serde_json::Value), ImportError> {
    let kind = flags
        .kind
        .clone()
        .or_else(|| mapping.kind.clone())
        .ok_or_else(|| ImportError::Rig {
            what: format!(
                "mapping {mapping_file}: `experiment.kind` missing and no --experiment: name \
                 the experiment (actuator, rigid-move, excite, regulate, pid, track, …)"
            ),
        })?;
    mapping::check_kind(&kind).map_err(|what| ImportError::Rig {
        what: format!("--experiment: {what}"),
    })?;
    let cal = flags
        .calibration_mass
        .or(mapping.calibration_mass)
        .unwrap_or(0.0);
    if !(cal.is_finite() && (0.0..=100.0).contains(&cal)) {
        return Err(ImportError::Rig {
            what: format!("--cal-mass {cal} is not a mass in [0, 100] kg"),
        });
    }
    let actuator = kind.starts_with("actuator");
    let attached = flags
        .chain_attached
        .or(mapping.chain_attached)
        .unwrap_or(!actuator);
    let target = flags.target.or(mapping.target).unwrap_or(rig.target);
    if !(target.is_finite() && target.abs() <= 10.0) {
        return Err(ImportError::Rig {
            what: format!("--target {target} is not a set-point in [-10, 10] m"),
        });
    }
    let controller = flags
        .controller
        .clone()
        .or_else(|| mapping.controller.clone());
    let name = if kind == "actuator" && cal > 0.0 {
        format!("actuator-cal{cal}")
    } else {
        kind.clone()
    };
    let mut p = serde_json::json!({
        "kind": kind,
        "calibration_mass": cal,
        "chain_attached": attached,
        "target": target,
        "imported": true,
    });
    if let Some(c) = controller {
        p["controller"] = serde_json::Value::String(c);
    }
    Ok((name, p))
}

fn check_rate(mapping: &Mapping, rig: &RigConfig) -> Result<(), ImportError> {
    let rate = match &mapping.time {
        TimeBase::Rate { rate_hz } => Some(*rate_hz),
        TimeBase::Index { rate_hz, .. } => *rate_hz,
        _ => None,
    };
    if let Some(r) = rate {
        let rig_rate = 1.0 / rig.ts;
        if (r - rig_rate).abs() > 1e-9 * rig_rate
            && !matches!(mapping.policy, TimingPolicy::Resample(_))
        {
            return Err(ImportError::Rig {
                what: format!(
                    "mapping {}: `time.rate_hz` = {r} Hz but the rig `{}` samples at {rig_rate} Hz \
                     (ts = {} s): resample it (`timing.policy = \"resample\"`) or use the rig it \
                     was logged on",
                    mapping.file, rig.name, rig.ts
                ),
            });
        }
    }
    if mapping.truth != 0 && mapping.truth != rig.n() {
        return Err(ImportError::Rig {
            what: format!(
                "mapping {}: `signals.truth` names {} chain masses, the rig `{}` has {}",
                mapping.file,
                mapping.truth,
                rig.name,
                rig.n()
            ),
        });
    }
    Ok(())
}

/// Open the source of `input` as the mapping says.
pub fn open_source(
    input: &Path,
    mapping: &Mapping,
    rig_period_ns: f64,
) -> Result<(Box<dyn Source>, Format), ImportError> {
    let format = mapping
        .format
        .or_else(|| Format::from_path(input))
        .ok_or_else(|| ImportError::Format {
            file: input.display().to_string(),
            what: "cannot tell the format from the extension: set `source.format` \
                   (csv, parquet, ros2) in the mapping"
                .into(),
        })?;
    let s: Box<dyn Source> = match format {
        Format::Csv => Box::new(csv::CsvSource::open(input, mapping, rig_period_ns)?),
        Format::Parquet => Box::new(parquet::ParquetSource::open(input, mapping, rig_period_ns)?),
        Format::Ros2 => Box::new(ros2::Ros2Source::open(input, mapping, rig_period_ns)?),
    };
    Ok((s, format))
}

/// Import `input` into the session `output` (created, or truncated: the caller decides
/// whether an existing file may be replaced). On failure the partial output is removed.
pub fn import(
    input: &Path,
    mapping: &Mapping,
    opts: &ImportOptions,
    output: &Path,
) -> Result<ImportReport, ImportError> {
    let rig = &opts.rig.config;
    check_rate(mapping, rig)?;
    let (name, parameters) = experiment(&mapping.experiment, &opts.experiment, rig, &mapping.file)?;
    let period_ns = rig.ts_ns() as f64;
    let (mut source, format) = open_source(input, mapping, period_ns)?;
    let rig_id = opts
        .rig_id
        .clone()
        .or_else(|| mapping.rig_id.clone())
        .unwrap_or_else(|| rig.name.clone());
    let mut info = SessionInfo::new("import", 0);
    info.rig_id = Some(rig_id.clone());
    info.rig_config_toml = Some(opts.rig.toml.clone());
    info.extra
        .insert("imported_from".into(), input.display().to_string());
    // From here on the output exists (or may): every way out but success removes it — an
    // error return, and a panic unwinding through here too (docs/import.md, "What holds on
    // hostile input").
    let mut output_guard = RemoveOnDrop {
        path: output,
        armed: true,
    };
    let mut out = SessionOut::create(
        output,
        &name,
        &parameters.to_string(),
        mapping.layout.clone(),
        info,
    )?;
    let input_name = input.display().to_string();
    let timing = run(source.as_mut(), mapping, period_ns, &mut out, &input_name)?;
    let truth_missing = out.truth_missing;
    let derived = out.derivations();
    let mut md = BTreeMap::new();
    md.insert("source".into(), input.display().to_string());
    md.insert("format".into(), format_name(format).into());
    md.insert("mapping".into(), mapping.text.clone());
    md.insert(
        "timing".into(),
        serde_json::to_string(&timing).unwrap_or_default(),
    );
    if !derived.is_empty() {
        md.insert(
            "derived".into(),
            serde_json::to_string(&derived).unwrap_or_default(),
        );
    }
    let summary = out.finish(md)?;
    output_guard.armed = false;
    Ok(ImportReport {
        input: input.display().to_string(),
        output: output.display().to_string(),
        format: format_name(format).into(),
        rig: rig.name.clone(),
        rig_id,
        experiment: name,
        parameters,
        timing,
        truth_missing,
        derived,
        messages: summary.messages,
        notes: source.notes(),
    })
}

/// Removes `path` when dropped armed: the partial output of an import that did not finish.
struct RemoveOnDrop<'a> {
    path: &'a Path,
    armed: bool,
}

impl Drop for RemoveOnDrop<'_> {
    fn drop(&mut self) {
        if self.armed {
            let _ = std::fs::remove_file(self.path);
        }
    }
}

/// Rows through the timing check into the session.
fn run(
    source: &mut dyn Source,
    mapping: &Mapping,
    period_ns: f64,
    out: &mut SessionOut,
    file: &str,
) -> Result<TimingReport, ImportError> {
    let required = mapping.layout.required();
    let names = mapping
        .signals
        .iter()
        .map(|s| {
            s.spec
                .column
                .clone()
                .or_else(|| {
                    s.spec
                        .topic
                        .clone()
                        .map(|t| format!("{t} {}", s.spec.field.as_deref().unwrap_or("")))
                })
                .unwrap_or_else(|| s.key.clone())
        })
        .collect();
    let mut timing = Timing::new(
        mapping.policy,
        period_ns,
        mapping.jitter_tolerance,
        required,
        names,
    );
    let mut row = RawRow::default();
    let mut first = true;
    // The latest time of a row so far (time since the first row, ns).
    let mut latest_t = 0.0f64;
    let mut emit = |s: &timing::Sample| out.sample(s);
    while source.next_row(&mut row)? {
        if first {
            timing.set_first_index(source.first_index());
            first = false;
        }
        let r = row.row;
        if let TimingPolicy::Resample(_) = mapping.policy {
            // Resampling writes a sample per period of a gap: a time that jumps far ahead
            // (a damaged stamp) must not turn into unbounded output (docs/import.md, "What
            // holds on hostile input").
            let periods = (row.t_ns - latest_t) / period_ns;
            if periods > timing::MAX_RESAMPLED_GAP as f64 {
                return Err(ImportError::Row {
                    file: file.to_string(),
                    at: source.row_name(r),
                    column: "(time)".into(),
                    what: format!(
                        "time jumps {:.3} s ahead of the latest row ({periods:.0} periods): \
                         resampling fills at most {} samples in a gap; `timing.policy = \
                         \"keep\"` keeps it as a gap",
                        (row.t_ns - latest_t) * 1e-9,
                        timing::MAX_RESAMPLED_GAP
                    ),
                });
            }
            if row.t_ns > latest_t {
                latest_t = row.t_ns;
            }
        }
        match timing.push(&row, || source.row_name(r), &mut emit) {
            Ok(()) => {}
            Err(Pushed::Sink(e)) => return Err(e.into()),
            Err(Pushed::Rejected(x)) => {
                return Err(ImportError::Timing {
                    file: file.to_string(),
                    at: source.row_name(x.row),
                    what: x.what,
                })
            }
        }
    }
    timing.finish(&mut emit)?;
    if timing.report.samples == 0 {
        return Err(ImportError::Rig {
            what: format!("{file}: the input gave no sample"),
        });
    }
    Ok(timing.report)
}
