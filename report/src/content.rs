//! What the demo's report holds: every figure the demo measured ([`DemoReport`], written
//! as `report.json`), the report's sections and the links to the files it wrote.
//!
//! Numbering follows docs/method.md §1: masses `1..n` (mass 0 is the mover), links
//! `k₀..k_{n−1}` (link `j` joins mass `j` to mass `j+1`).

use std::path::{Path, PathBuf};

use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_pipeline::experiment::plan::RunSummary;
use flexlab_replay::compare::{Check, SessionControl};
use flexlab_replay::session::ReplayReport;
use serde::Serialize;

/// `path` relative to `base` (for links in the report), `/`-separated.
pub fn relative(path: &Path, base: &Path) -> String {
    path.strip_prefix(base)
        .unwrap_or(path)
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect::<Vec<_>>()
        .join("/")
}

/// What the lab loop that ran one experiment over zenoh reports of it: the samples it drove
/// and the frames it logged, and its wall time.
#[derive(Debug, Clone)]
pub struct RunTally {
    pub summary: RunSummary,
    pub elapsed_s: f64,
}

/// One recorded experiment.
#[derive(Debug, Clone, Serialize)]
pub struct ExperimentRun {
    pub name: String,
    pub file: String,
    pub samples: u64,
    pub frames_logged: u64,
    pub frames_with_aux: u64,
    pub peak_command: f64,
    pub saturated: u64,
    pub elapsed_s: f64,
}

impl ExperimentRun {
    /// The run `name` recorded into `path` (linked relative to the output folder `out`).
    pub fn new(name: &str, path: &Path, out: &Path, r: &RunTally) -> Self {
        Self {
            name: name.to_string(),
            file: relative(path, out),
            samples: r.summary.samples,
            frames_logged: r.summary.frames_logged,
            frames_with_aux: r.summary.frames_with_aux,
            peak_command: r.summary.peak_command,
            saturated: r.summary.saturated,
            elapsed_s: r.elapsed_s,
        }
    }
}

/// An identified value against the simulated rig's truth (as `flexlab sim` reports it).
pub use flexlab_pipeline::metrics::Identified as IdentifiedValue;

/// One observer variant replayed on the validation log.
#[derive(Debug, Clone, Serialize)]
pub struct ObserverRun {
    pub variant: ObserverVariant,
    pub outputs: String,
    /// Per mass: `(j, max % of step, RMS % of step, max µm)`.
    pub masses: Vec<(usize, f64, f64, f64)>,
}

impl ObserverRun {
    pub fn new(variant: ObserverVariant, stem: &str, r: &ReplayReport) -> Self {
        Self {
            variant,
            outputs: stem.to_string(),
            masses: r
                .summary
                .masses
                .iter()
                .map(|m| {
                    (
                        m.mass,
                        m.max_position_pct,
                        m.rms_position_pct,
                        1e6 * m.max_position,
                    )
                })
                .collect(),
        }
    }
    pub fn worst_max_pct(&self) -> f64 {
        self.masses.iter().map(|m| m.1).fold(0.0, f64::max)
    }
    pub fn worst_rms_pct(&self) -> f64 {
        self.masses.iter().map(|m| m.2).fold(0.0, f64::max)
    }
}

/// A closed-loop log replayed with its own coefficients.
#[derive(Debug, Clone, Serialize)]
pub struct Verified {
    pub session: String,
    pub frames: u64,
    pub verified_samples: u64,
    pub first_difference: Option<String>,
    /// Samples where the observer took the measured current instead of the command.
    pub input_fallbacks: u64,
}

impl Verified {
    pub fn new(session: &str, r: &ReplayReport) -> Self {
        Self {
            session: session.to_string(),
            frames: r.summary.frames,
            verified_samples: r.summary.verified_samples,
            first_difference: r.summary.first_difference.as_ref().map(|d| d.to_string()),
            input_fallbacks: r.summary.input_fallbacks,
        }
    }
}

/// A plot in the report.
#[derive(Debug, Clone, Serialize)]
pub struct Figure {
    /// The report section it belongs to ([`Section::key`]).
    pub section: String,
    pub title: String,
    pub file: String,
    pub caption: String,
}

/// The session of the untuned PID baseline (the hand-set gains, no feedforward): the demo
/// runs it, the report's control section lists it.
pub const PID_UNTUNED: &str = "pid-untuned";

/// The report's sections, one per experiment set, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Section {
    /// The actuator runs and the excitation: identification.
    Identification,
    /// The validation log replayed: the observers against the encoders (out of sample).
    Observers,
    /// Regulation: sensorless LQR against PID.
    Control,
    /// The set-point sequence.
    Track,
}

impl Section {
    pub const ALL: [Section; 4] = [
        Section::Identification,
        Section::Observers,
        Section::Control,
        Section::Track,
    ];

    /// The key figures carry.
    pub fn key(self) -> &'static str {
        match self {
            Self::Identification => "identification",
            Self::Observers => "observers",
            Self::Control => "control",
            Self::Track => "track",
        }
    }

    pub(crate) fn heading(self) -> &'static str {
        match self {
            Self::Identification => "1. Identification: actuator runs and excitation",
            Self::Observers => {
                "2. Estimation: the validation log replayed against the encoders (out of sample)"
            }
            Self::Control => "3. Regulation: sensorless LQR against the baselines",
            Self::Track => "4. Set-point sequence (sensorless LQR)",
        }
    }

    /// The experiments recorded for this set.
    pub(crate) fn experiments(self) -> &'static [&'static str] {
        match self {
            Self::Identification => &["actuator", "actuator-cal", "rigid-move", "excite"],
            Self::Observers => &["validate"],
            Self::Control => &["regulate", "pid", PID_UNTUNED, "pid-zv", "pid-zvd"],
            Self::Track => &["track"],
        }
    }
}

/// The files one replay wrote.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayOutput {
    pub stem: String,
    pub files: Vec<String>,
}

/// Velocity and reaction-force estimates of the chosen observer on the validation log,
/// against references formed from the encoders and the rig's true first link
/// (`flexlab_replay::engine::ChainReference`), after the convergence time.
#[derive(Debug, Clone, Serialize)]
pub struct EstimationTruth {
    pub observer: String,
    /// `(k0, b0)` the reference reaction force uses (the rig's true values).
    pub link: (f64, f64),
    /// Per mass: `(j, max |v − v̂| mm/s, RMS mm/s, peak |v| mm/s, RMS % of peak)`, the peak
    /// over the whole run (the motion before convergence included).
    pub velocity: Vec<(usize, f64, f64, f64, f64)>,
    /// The reaction-force observer's `f̂` (docs/method.md §5): `(max |f − f̂| N, RMS N, RMS of
    /// f N, RMS % of f's RMS)`. Context, judged against no target.
    pub reaction_force: Option<(f64, f64, f64, f64)>,
    /// The state observer's `k̂₀(x̂₀ − x̂₁) + b̂₀(v̂₀ − v̂₁)`, likewise: judged
    /// (`TARGETS.observer_reaction_force_error_pct`, docs/method.md §9).
    pub reaction_force_state_observer: Option<(f64, f64, f64, f64)>,
}

/// Everything the demo measured.
#[derive(Debug, Clone, Serialize)]
pub struct DemoReport {
    pub rig: String,
    pub endpoint: String,
    pub convergence_s: f64,
    pub elapsed_s: f64,
    pub experiments: Vec<ExperimentRun>,
    pub identification: Vec<IdentifiedValue>,
    pub identification_notes: Vec<String>,
    pub paper_estimate: Option<(f64, f64, f64)>,
    pub observers: Vec<ObserverRun>,
    pub chosen_observer: String,
    pub estimation: Option<EstimationTruth>,
    pub control: Vec<SessionControl>,
    pub verified: Vec<Verified>,
    pub checks: Vec<Check>,
    pub figures: Vec<Figure>,
    pub replay_outputs: Vec<ReplayOutput>,
    pub params_file: String,
}

/// The replay outputs in `dir`, grouped by stem.
pub fn replay_outputs(dir: &Path, out: &Path) -> Vec<ReplayOutput> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    files.sort();
    let mut groups: Vec<ReplayOutput> = Vec::new();
    for f in files {
        let name = f
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let stem = name.split(['.', '_']).next().unwrap_or(&name).to_string();
        let rel = relative(&f, out);
        match groups.iter_mut().find(|g| g.stem == stem) {
            Some(g) => g.files.push(rel),
            None => groups.push(ReplayOutput {
                stem,
                files: vec![rel],
            }),
        }
    }
    groups
}
