//! The demo's report: the figures (`report.json`), one HTML page and its Markdown twin,
//! laid out as a lab reads it: the targets, then one section per experiment set —
//! identification (actuator runs and excitation), estimation (the validation log replayed
//! against the encoders), regulation (LQR against PID), the set-point sequence — each
//! with its tables, its figures and its sessions, and the links to every export.
//!
//! Plots: the actuator identification fit (inertial force against the identified model
//! force on the calibration-mass run), the chain fit (measured reaction force against the
//! identified chain's, with the rig's true chain as the noise floor), the position
//! estimates against the encoders per mass with the error in µm (the replay's plots), the
//! velocity estimates and the reaction-force estimate against references from the
//! encoders, the LQR and PID responses of the last mass overlaid with their commands, the
//! residual vibration of both on one log axis, and the set-point sequence. Ground truth is
//! the wide light band under each estimate; lines break at gaps in the data.
//!
//! Numbering follows docs/method.md: masses `1..n` (mass 0 is the mover), links
//! `k₀..k_{n−1}` (link `j` joins mass `j` to mass `j+1`).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use flexlab_estimators::actuator_id::{equation_sides, ActuatorIdConfig, ActuatorRun};
use flexlab_estimators::chain_id::{
    measured_reaction_force, simulate_reaction_force, ActuatorRecord,
};
use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_export::{chart_png, Panel, Series};
use flexlab_model::RigConfig;
use flexlab_nodes::LabReport;
use flexlab_pipeline::identify::Identification;
use flexlab_pipeline::PipelineParams;
use flexlab_recorder::read_session;
use flexlab_replay::compare::{Check, SessionControl};
use flexlab_replay::engine::{ChainReference, REFERENCE_HALF_SPAN};
use flexlab_replay::session::{read_run, replay_file, ReplayOptions, ReplayReport};
use flexlab_schemas::{AuxEncoders, ControllerEstimate, CurrentCommand};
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
    pub fn new(name: &str, path: &Path, out: &Path, r: &LabReport) -> Self {
        Self {
            name: name.to_string(),
            file: relative(path, out),
            samples: r.samples,
            frames_logged: r.frames_logged,
            frames_with_aux: r.frames_with_aux,
            peak_command: r.peak_command,
            saturated: r.saturated,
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

    fn heading(self) -> &'static str {
        match self {
            Self::Identification => "1. Identification: actuator runs and excitation",
            Self::Observers => {
                "2. Estimation: the validation log replayed against the encoders (out of sample)"
            }
            Self::Control => "3. Regulation: sensorless LQR against PID",
            Self::Track => "4. Set-point sequence (sensorless LQR)",
        }
    }

    /// The experiments recorded for this set.
    fn experiments(self) -> &'static [&'static str] {
        match self {
            Self::Identification => &["actuator", "actuator-cal", "rigid-move", "excite"],
            Self::Observers => &["validate"],
            Self::Control => &["regulate", "pid", PID_UNTUNED],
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
/// ([`ChainReference`]), after the convergence time.
#[derive(Debug, Clone, Serialize)]
pub struct EstimationTruth {
    pub observer: String,
    /// `(k0, b0)` the reference reaction force uses (the rig's true values).
    pub link: (f64, f64),
    /// Per mass: `(j, max |v − v̂| mm/s, RMS mm/s, peak |v| mm/s, RMS % of peak)`.
    pub velocity: Vec<(usize, f64, f64, f64, f64)>,
    /// `(max |f − f̂| N, RMS N, RMS of f N, RMS % of f's RMS)`.
    pub reaction_force: Option<(f64, f64, f64, f64)>,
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

const WIDE: (u32, u32) = (1400, 900);

/// Samples `(index, segment, t, value)` of a session (the logs hold one run: segment 1).
type Samples = Vec<(u64, u64, f64, f64)>;

/// A session's last-mass position (m), commands (A) and logged set-points (m).
struct Response {
    tip: Samples,
    command: Samples,
    target: Samples,
}

fn response(path: &Path, ts: f64) -> anyhow::Result<Response> {
    let s = read_session(path).with_context(|| format!("reading {}", path.display()))?;
    let tip = s
        .decode_all::<AuxEncoders>()?
        .into_iter()
        .filter_map(|m| {
            m.positions
                .last()
                .map(|&x| (m.index, 1, m.index as f64 * ts, x))
        })
        .collect();
    let command = s
        .decode_all::<CurrentCommand>()?
        .into_iter()
        .map(|m| (m.index, 1, m.index as f64 * ts, m.current()))
        .collect();
    let target = s
        .decode_all::<ControllerEstimate>()?
        .into_iter()
        .filter_map(|m| m.target.map(|r| (m.index, 1, m.index as f64 * ts, r)))
        .collect();
    Ok(Response {
        tip,
        command,
        target,
    })
}

/// `samples` with the value mapped.
fn scaled(samples: &Samples, f: impl Fn(f64) -> f64) -> Samples {
    samples
        .iter()
        .map(|&(i, s, t, v)| (i, s, t, f(v)))
        .collect()
}

fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (mut n, mut sum) = (0usize, 0.0);
    for x in v {
        n += 1;
        sum += x * x;
    }
    if n == 0 {
        0.0
    } else {
        (sum / n as f64).sqrt()
    }
}

/// One reference sample of the excitation replay: index, segment, time (s), the chain's
/// velocities v₁..vₙ from the encoders and their estimates, the reaction force from the
/// encoders and its estimate.
type ReferenceRow = (u64, u64, f64, Vec<f64>, Vec<f64>, f64, f64);

/// The upper envelope of |v| over a centred window of `half` samples either side, floored
/// at `floor` (for a log axis).
fn envelope(samples: &Samples, half: usize, floor: f64) -> Samples {
    let n = samples.len();
    (0..n)
        .map(|i| {
            let lo = i.saturating_sub(half);
            let hi = (i + half + 1).min(n);
            let m = samples[lo..hi]
                .iter()
                .map(|p| p.3.abs())
                .fold(0.0, f64::max);
            let (k, s, t, _) = samples[i];
            (k, s, t, m.max(floor))
        })
        .collect()
}

/// Draw the report's own plots into `plots` and list every figure with its section (the
/// replay's plots of the chosen observer are added by the caller).
pub fn draw_figures(
    cfg: &RigConfig,
    id: &Identification,
    sessions: &Path,
    plots: &Path,
    out: &Path,
) -> anyhow::Result<Vec<Figure>> {
    let mut figures = Vec::new();
    let ts = cfg.ts;
    let mut add = |section: Section, title: &str, path: &Path, caption: String| {
        figures.push(Figure {
            section: section.key().to_string(),
            title: title.to_string(),
            file: relative(path, out),
            caption,
        })
    };
    let t = |k: usize| k as f64 * ts;
    let line = |v: &[(usize, f64)]| -> Samples {
        v.iter().map(|&(k, y)| (k as u64, 1, t(k), y)).collect()
    };

    // Actuator identification fit, on the calibration-mass run.
    let cal = read_run(&sessions.join("actuator-cal.mcap"))?;
    let mut id_cfg = ActuatorIdConfig::for_rig(&cal.rig);
    id_cfg.pitch = cal.rig.pitch().unwrap_or(f64::NAN);
    let cal_mass = cal.parameters["calibration_mass"].as_f64().unwrap_or(0.0);
    let sides = equation_sides(
        &ActuatorRun {
            name: &cal.file,
            current: &cal.current,
            command: cal.commands(),
            position: &cal.position,
            velocity: &cal.velocity,
            calibration_mass: cal_mass,
        },
        &id.params.actuator,
        id.actuator_current.get(1).ok_or_else(|| {
            anyhow::anyhow!(
                "the identification records no regressor current for the calibration run"
            )
        })?,
        &id_cfg,
    )?;
    let path = plots.join("identification_actuator.png");
    let rms_act = rms(sides.iter().map(|s| s.1 - s.2));
    let rms_inertial = rms(sides.iter().map(|s| s.1));
    chart_png(
        &path,
        WIDE,
        &[
            Panel::new(
                format!(
                    "actuator fit, run with {cal_mass} kg calibration mass: inertial vs model force"
                ),
                "time (s)",
                "force (N)",
                vec![
                    Series::from_samples(
                        "(m + m_cal)·â  (filtered acceleration)",
                        1,
                        &line(&sides.iter().map(|s| (s.0, s.1)).collect::<Vec<_>>()),
                    )
                    .as_band(),
                    Series::from_samples(
                        "kf·i − friction + cogging  (identified model)",
                        0,
                        &line(&sides.iter().map(|s| (s.0, s.2)).collect::<Vec<_>>()),
                    ),
                ],
            ),
            Panel::new(
                format!("equation residual (RMS {:.2} mN)", 1e3 * rms_act),
                "time (s)",
                "residual (mN)",
                vec![Series::from_samples(
                    "inertial − model",
                    2,
                    &line(
                        &sides
                            .iter()
                            .map(|s| (s.0, 1e3 * (s.1 - s.2)))
                            .collect::<Vec<_>>(),
                    ),
                )],
            ),
        ],
    )?;
    add(
        Section::Identification,
        "Actuator identification fit",
        &path,
        format!(
            "Both sides of the identified actuator equation (docs/method.md §4) on the run with \
             the {cal_mass} kg calibration mass, the inertial side as the wide light band, the \
             model on top: they agree to {:.2} mN RMS ({:.2} % of the inertial force's RMS).",
            1e3 * rms_act,
            100.0 * rms_act / rms_inertial.max(f64::MIN_POSITIVE)
        ),
    );

    // Chain identification fit, on the excitation run.
    let ex = read_run(&sessions.join("excite.mcap"))?;
    let rec = ActuatorRecord {
        ts,
        current: &ex.current,
        position: &ex.position,
        velocity: &ex.velocity,
    };
    let measured = measured_reaction_force(&rec, &id.params.actuator)?;
    let model = simulate_reaction_force(
        &id.params.chain.masses,
        &id.params.chain.stiffness,
        &id.params.chain.damping,
        &ex.position,
        ts,
    )?;
    // The same comparison with the rig's true chain: the floor any fit can reach.
    let true_model = simulate_reaction_force(
        &cfg.chain.masses,
        &cfg.chain.stiffness,
        &cfg.chain.damping,
        &ex.position,
        ts,
    )?;
    let n = measured.values.len().min(model.values.len());
    let pairs: Vec<(usize, f64, f64, Option<f64>)> = (0..n)
        .filter_map(|i| {
            let k = measured.start + i;
            Some((k, measured.at(k)?, model.at(k)?, true_model.at(k)))
        })
        .collect();
    let rms_m = rms(pairs.iter().map(|p| p.1));
    let rms_r = rms(pairs.iter().map(|p| p.1 - p.2));
    let rms_true = rms(pairs.iter().filter_map(|p| Some(p.1 - p.3?)));
    let pct = |v: f64| 100.0 * v / rms_m.max(f64::MIN_POSITIVE);
    let path = plots.join("identification_chain.png");
    chart_png(
        &path,
        WIDE,
        &[
            Panel::new(
                "chain fit, excitation run: reaction force, measured vs identified chain",
                "time (s)",
                "reaction force (N)",
                vec![
                    Series::from_samples(
                        "measured (kf·i − m·a − friction − cogging)",
                        1,
                        &line(&pairs.iter().map(|p| (p.0, p.1)).collect::<Vec<_>>()),
                    )
                    .as_band(),
                    Series::from_samples(
                        "identified chain driven by the encoder",
                        0,
                        &line(&pairs.iter().map(|p| (p.0, p.2)).collect::<Vec<_>>()),
                    ),
                ],
            ),
            Panel::new(
                format!(
                    "residual measured − model: RMS {:.1} mN with the identified chain, \
                     {:.1} mN with the rig's true chain (the measurement noise floor)",
                    1e3 * rms_r,
                    1e3 * rms_true
                ),
                "time (s)",
                "residual (mN)",
                vec![
                    Series::from_samples(
                        "measured − true chain (noise floor)",
                        1,
                        &line(
                            &pairs
                                .iter()
                                .filter_map(|p| Some((p.0, 1e3 * (p.1 - p.3?))))
                                .collect::<Vec<_>>(),
                        ),
                    )
                    .as_band(),
                    Series::from_samples(
                        "measured − identified chain",
                        2,
                        &line(
                            &pairs
                                .iter()
                                .map(|p| (p.0, 1e3 * (p.1 - p.2)))
                                .collect::<Vec<_>>(),
                        ),
                    ),
                ],
            ),
        ],
    )?;
    add(
        Section::Identification,
        "Chain identification fit",
        &path,
        format!(
            "The reaction force the actuator measures (docs/method.md §6) against the identified \
             chain's, driven by the logged encoder. The residual, {:.1} mN RMS ({:.1} % of the \
             force's RMS), is not a fit error: with the rig's true chain in place of the \
             identified one it is {:.1} mN ({:.1} %). It is the measurement's own noise — the \
             1 µm encoder differentiated twice and the current noise, broadband, above the \
             chain's modes — which the fit removes with its 35 Hz zero-phase filter before \
             comparing; the parameters it finds are in the table above.",
            1e3 * rms_r,
            pct(rms_r),
            1e3 * rms_true,
            pct(rms_true)
        ),
    );

    // LQR vs PID responses and residual vibration.
    let lqr = response(&sessions.join("regulate.mcap"), ts)?;
    let pid = response(&sessions.join("pid.mcap"), ts)?;
    let r = cfg.target;
    let mm = |v: &Samples| scaled(v, |x| 1e3 * x);
    let path = plots.join("control_lqr_vs_pid.png");
    let last = cfg.n();
    chart_png(
        &path,
        WIDE,
        &[
            Panel::new(
                format!(
                    "last mass x{} to {} mm: sensorless LQR vs PID (auxiliary encoder)",
                    subscript(last),
                    1e3 * r
                ),
                "time (s)",
                "position (mm)",
                vec![
                    Series::from_samples("target", 1, &mm(&lqr.target)).as_band(),
                    Series::from_samples("sensorless LQR", 0, &mm(&lqr.tip)),
                    Series::from_samples("PID (actuator encoder)", 3, &mm(&pid.tip)),
                ],
            ),
            Panel::new(
                "motor current commands",
                "time (s)",
                "current (A)",
                vec![
                    Series::from_samples("sensorless LQR", 0, &lqr.command),
                    Series::from_samples("PID", 3, &pid.command),
                ],
            ),
        ],
    )?;
    add(
        Section::Control,
        "LQR vs PID responses",
        &path,
        "The last mass, measured by its auxiliary encoder (ground truth the controllers never \
         read), and the commanded currents."
            .into(),
    );
    // |x_n − r| over the last second, and its envelope over ±50 ms, on one log axis.
    let last_second = |v: &Samples| -> Samples {
        let t_end = v.last().map_or(0.0, |p| p.2);
        v.iter()
            .filter(|p| p.2 > t_end - 1.0)
            .map(|&(k, s, t, x)| (k, s, t, 1e6 * (x - r)))
            .collect()
    };
    let half = (0.05 / ts).round() as usize;
    let floor = 0.5e6 * cfg.encoder_resolution;
    let (pid_last, lqr_last) = (last_second(&pid.tip), last_second(&lqr.tip));
    let abs_floor = |v: &Samples| scaled(v, |x| x.abs().max(floor));
    let path = plots.join("control_residual.png");
    let span = |v: &Samples| {
        (
            v.first().map_or(0.0, |p| p.2),
            v.last().map_or(1.0, |p| p.2),
        )
    };
    let (t0, t1) = span(&lqr_last);
    chart_png(
        &path,
        WIDE,
        &[Panel::new(
            format!(
                "residual vibration over the last second, |x{} − r|: PID and sensorless LQR",
                subscript(last)
            ),
            "time (s)",
            "|x − r| (µm, log)",
            vec![
                Series::from_samples("PID |x − r|", 3, &abs_floor(&pid_last)).as_band(),
                Series::from_samples(
                    "PID envelope (±50 ms)",
                    3,
                    &envelope(&pid_last, half, floor),
                ),
                Series::from_samples("LQR |x − r|", 0, &abs_floor(&lqr_last)).as_band(),
                Series::from_samples(
                    "LQR envelope (±50 ms)",
                    0,
                    &envelope(&lqr_last, half, floor),
                ),
                Series::new(
                    format!("encoder resolution ({} µm)", 1e6 * cfg.encoder_resolution),
                    1,
                    vec![(t0, 2.0 * floor), (t1, 2.0 * floor)],
                ),
            ],
        )
        .log()],
    )?;
    add(
        Section::Control,
        "Residual vibration",
        &path,
        format!(
            "The last mass's distance from the target over the last second of each run, PID and \
             sensorless LQR on one logarithmic axis (µm): the light bands are |x{n} − r| sample \
             by sample, the lines their envelope over ±50 ms. Values below half the encoder's \
             resolution are drawn at it.",
            n = subscript(last)
        ),
    );

    // Set-point sequence.
    let trk = response(&sessions.join("track.mcap"), ts)?;
    let path = plots.join("control_track.png");
    chart_png(
        &path,
        WIDE,
        &[
            Panel::new(
                "set-point sequence (sensorless LQR): last mass",
                "time (s)",
                "position (mm)",
                vec![
                    Series::from_samples("set-point (logged)", 1, &mm(&trk.target)).as_band(),
                    Series::from_samples(
                        format!("x{} (auxiliary encoder)", subscript(last)),
                        0,
                        &mm(&trk.tip),
                    ),
                ],
            ),
            Panel::new(
                "motor current command",
                "time (s)",
                "current (A)",
                vec![Series::from_samples("command", 0, &trk.command)],
            ),
        ],
    )?;
    add(
        Section::Track,
        "Set-point sequence",
        &path,
        "Sensorless LQR to the target, then to half of it from 1.5 s (the set-point the \
         controller logged with every estimate)."
            .into(),
    );
    Ok(figures)
}

/// `j` in Unicode subscript digits (`x₃`, `k₀`).
pub fn subscript(j: usize) -> String {
    j.to_string()
        .chars()
        .map(|c| match c.to_digit(10) {
            Some(d) => char::from_u32(0x2080 + d).unwrap_or(c),
            None => c,
        })
        .collect()
}

/// Replay the validation log with the chosen observer's parameters and judge its velocity
/// and reaction-force estimates against references from the encoders and the rig's true
/// first link; draw them. Returns the figures (section [`Section::Observers`]) and the
/// figures of merit.
pub fn estimation_figures(
    cfg: &RigConfig,
    params: &PipelineParams,
    convergence: f64,
    sessions: &Path,
    plots: &Path,
    out: &Path,
) -> anyhow::Result<(Vec<Figure>, EstimationTruth)> {
    let n = cfg.n();
    let link = (cfg.chain.stiffness[0], cfg.chain.damping[0]);
    let mut reference = ChainReference::new(n, Some(link));
    // Out of sample: the validation session, which identification did not read.
    let excite = sessions.join("validate.mcap");
    let opts = ReplayOptions {
        params: Some(params.clone()),
        observer: None,
        convergence_time: convergence,
        window: 64,
    };
    let mut rows: Vec<ReferenceRow> = Vec::new();
    let mut segment = 0;
    let replayed = replay_file(&excite, &opts, |s| {
        if s.segment != segment {
            segment = s.segment;
            reference.reset();
        }
        if let Some(r) = reference.push(
            s.frame.index,
            s.frame.time_ns,
            s.frame.position,
            s.frame.aux.as_deref(),
            s.estimate,
            s.output.reaction_force,
        ) {
            rows.push((
                r.index,
                segment,
                r.time_ns as f64 * 1e-9,
                r.velocity[1..].to_vec(),
                r.velocity_estimate[1..].to_vec(),
                r.reaction_force.unwrap_or(f64::NAN),
                r.reaction_force_estimate,
            ));
        }
    })
    .with_context(|| format!("replaying {}", excite.display()))?;
    if let Some(e) = &replayed.read_error {
        anyhow::bail!("{}: {e}", excite.display());
    }
    // Judged after the convergence time from the first sample of the segment.
    let t_first = rows.first().map_or(0.0, |r| r.2) - REFERENCE_HALF_SPAN as f64 * cfg.ts;
    let judged: Vec<_> = rows
        .iter()
        .filter(|r| r.2 >= t_first + convergence)
        .collect();
    let velocity = (0..n)
        .map(|j| {
            let e = judged.iter().map(|r| 1e3 * (r.3[j] - r.4[j]));
            let max = e.clone().fold(0.0, |m: f64, x| m.max(x.abs()));
            let rms_e = rms(e);
            let peak = judged
                .iter()
                .map(|r| 1e3 * r.3[j].abs())
                .fold(0.0, f64::max);
            (
                j + 1,
                max,
                rms_e,
                peak,
                100.0 * rms_e / peak.max(f64::MIN_POSITIVE),
            )
        })
        .collect();
    let f_err = judged.iter().map(|r| r.5 - r.6);
    let reaction_force = (!judged.is_empty()).then(|| {
        let rms_f = rms(judged.iter().map(|r| r.5));
        let rms_e = rms(f_err.clone());
        (
            f_err.fold(0.0, |m: f64, x| m.max(x.abs())),
            rms_e,
            rms_f,
            100.0 * rms_e / rms_f.max(f64::MIN_POSITIVE),
        )
    });
    let observer = params.observer.to_string();
    let series = |f: &dyn Fn(&ReferenceRow) -> f64| -> Samples {
        rows.iter().map(|r| (r.0, r.1, r.2, f(r))).collect()
    };
    let mut figures = Vec::new();
    let path = plots.join("estimation_velocity.png");
    let panels: Vec<Panel> = (0..n)
        .map(|j| {
            Panel::new(
                format!(
                    "mass {}: velocity v{s}, estimate vs reference ({observer} observer)",
                    j + 1,
                    s = subscript(j + 1)
                ),
                "time (s)",
                "velocity (mm/s)",
                vec![
                    Series::from_samples(
                        "reference (auxiliary encoder, central difference)",
                        1,
                        &series(&|r| 1e3 * r.3[j]),
                    )
                    .as_band(),
                    Series::from_samples("estimate", 0, &series(&|r| 1e3 * r.4[j])),
                ],
            )
        })
        .collect();
    chart_png(&path, (1400, 300 * n as u32 + 100), &panels)?;
    figures.push(Figure {
        section: Section::Observers.key().into(),
        title: "Velocity estimates against the encoders".into(),
        file: relative(&path, out),
        caption: format!(
            "Every mass's velocity estimated from the motor's current and encoder only (thin \
             line) against the reference velocity from its auxiliary encoder (wide light band: \
             the central difference over ±{REFERENCE_HALF_SPAN} samples, lag-free, about \
             0.1 mm/s of quantisation noise). The rig publishes positions only: no truer \
             velocity exists in the log."
        ),
    });
    let path = plots.join("estimation_reaction_force.png");
    chart_png(
        &path,
        WIDE,
        &[
            Panel::new(
                format!("reaction force: estimate f̂ vs reference ({observer} observer)"),
                "time (s)",
                "force (N)",
                vec![
                    Series::from_samples(
                        "reference k₀(x₀ − x₁) + b₀(v₀ − v₁), encoders and the rig's k₀, b₀",
                        1,
                        &series(&|r| r.5),
                    )
                    .as_band(),
                    Series::from_samples("reaction-force estimate f̂ (§5)", 0, &series(&|r| r.6)),
                ],
            ),
            Panel::new(
                "reaction-force error (reference − estimate)",
                "time (s)",
                "error (mN)",
                vec![Series::from_samples(
                    "error",
                    2,
                    &series(&|r| 1e3 * (r.5 - r.6)),
                )],
            ),
        ],
    )?;
    figures.push(Figure {
        section: Section::Observers.key().into(),
        title: "Reaction-force estimate against the reference".into(),
        file: relative(&path, out),
        caption: format!(
            "The reaction-force observer's estimate f̂ (docs/method.md §5) against the first \
             link's force formed from the encoders with the rig's true k₀ = {:.4} N/m and \
             b₀ = {:.4} N·s/m (§1). f̂ is by design the force low-passed by the observer and the \
             drive filter: most of the error is that lag at the chain's modes.",
            link.0, link.1
        ),
    });
    Ok((
        figures,
        EstimationTruth {
            observer,
            link,
            velocity,
            reaction_force,
        },
    ))
}

/// A figure's value: integers (counts) without decimals, else 4 decimals or scientific.
pub fn fmt(v: f64) -> String {
    flexlab_pipeline::metrics::format_figure(v)
}

/// A table: title, header, rows.
type Table = (String, Vec<String>, Vec<Vec<String>>);

fn strings<const N: usize>(v: [&str; N]) -> Vec<String> {
    v.map(String::from).to_vec()
}

fn targets_table(d: &DemoReport) -> Table {
    (
        "Targets".to_string(),
        strings(["", "figure", "value", "target"]),
        d.checks
            .iter()
            .map(|c| {
                vec![
                    if c.pass { "pass" } else { "FAIL" }.to_string(),
                    c.name.clone(),
                    fmt(c.value),
                    c.target.clone(),
                ]
            })
            .collect(),
    )
}

fn identification_table(d: &DemoReport) -> Table {
    (
        "Identified from the logs, against the simulated rig's truth".to_string(),
        strings(["parameter", "identified", "± 1σ", "truth", "error %"]),
        d.identification
            .iter()
            .map(|v| {
                vec![
                    v.name.clone(),
                    fmt(v.value),
                    fmt(v.sigma),
                    fmt(v.truth),
                    format!("{:+.4}", v.error_pct),
                ]
            })
            .collect(),
    )
}

fn observer_tables(d: &DemoReport) -> Vec<Table> {
    let mut obs = Vec::new();
    for o in &d.observers {
        for m in &o.masses {
            obs.push(vec![
                o.variant.to_string(),
                m.0.to_string(),
                format!("{:.4}", m.1),
                format!("{:.4}", m.2),
                format!("{:.2}", m.3),
            ]);
        }
    }
    let mut t = vec![(
        format!(
            "Position estimates on the validation log, after {} s (chosen: {})",
            d.convergence_s, d.chosen_observer
        ),
        strings([
            "observer",
            "mass",
            "max % of step",
            "RMS % of step",
            "max µm",
        ]),
        obs,
    )];
    if let Some(e) = &d.estimation {
        let mut rows: Vec<Vec<String>> = e
            .velocity
            .iter()
            .map(|v| {
                vec![
                    format!("velocity v{}", subscript(v.0)),
                    format!("{:.3} mm/s", v.1),
                    format!("{:.3} mm/s", v.2),
                    format!("{:.2} mm/s", v.3),
                    format!("{:.3} % of peak", v.4),
                ]
            })
            .collect();
        if let Some(f) = e.reaction_force {
            rows.push(vec![
                "reaction force f̂".into(),
                format!("{:.2} mN", 1e3 * f.0),
                format!("{:.2} mN", 1e3 * f.1),
                format!("{:.2} mN RMS", 1e3 * f.2),
                format!("{:.2} % of RMS", f.3),
            ]);
        }
        t.push((
            format!(
                "Velocity and reaction-force estimates ({} observer) against references from the \
                 encoders, after {} s",
                e.observer, d.convergence_s
            ),
            strings([
                "estimate",
                "max error",
                "RMS error",
                "size",
                "RMS error, relative",
            ]),
            rows,
        ));
    }
    t
}

fn control_table(d: &DemoReport, experiments: &[&str]) -> Table {
    let resolution = d.control.first().map_or(0.0, |c| c.resolution_rms);
    (
        format!(
            "Judged on the auxiliary encoders (an RMS below their quantisation q/√12 = {:.3} µm \
             is not resolved)",
            1e6 * resolution
        ),
        strings([
            "session",
            "controller",
            "settling s",
            "overshoot %",
            "residual RMS µm",
            "mean offset µm",
            "vibration RMS µm (about the mean)",
            "residual p2p µm",
            "final energy J",
            "peak A",
            "saturated",
        ]),
        d.control
            .iter()
            .filter(|c| experiments.contains(&c.experiment.as_str()))
            .map(|c| {
                let m = &c.metrics;
                vec![
                    c.experiment.clone(),
                    c.controller.clone(),
                    m.settling_time
                        .map_or("never".into(), |s| format!("{s:.3}")),
                    format!("{:.3}", m.overshoot_pct),
                    format!("{:.3}", 1e6 * m.residual_rms),
                    format!("{:.3}", 1e6 * m.residual_mean),
                    format!("{:.3}", 1e6 * m.vibration_rms),
                    format!("{:.3}", 1e6 * m.residual_p2p),
                    fmt(m.final_energy),
                    format!("{:.3}", m.peak_current),
                    m.saturated_samples.to_string(),
                ]
            })
            .collect(),
    )
}

fn verified_table(d: &DemoReport, experiments: &[&str]) -> Table {
    (
        "Replayed with the logged coefficients".to_string(),
        strings([
            "session",
            "frames",
            "verified bit for bit",
            "first difference",
            "observer input: measured, not commanded",
        ]),
        d.verified
            .iter()
            .filter(|v| experiments.contains(&v.session.as_str()))
            .map(|v| {
                vec![
                    v.session.clone(),
                    v.frames.to_string(),
                    v.verified_samples.to_string(),
                    v.first_difference.clone().unwrap_or_else(|| "none".into()),
                    v.input_fallbacks.to_string(),
                ]
            })
            .collect(),
    )
}

fn sessions_table(d: &DemoReport, experiments: &[&str]) -> Table {
    (
        "Recorded sessions (zenoh, lockstep rigs)".to_string(),
        strings([
            "experiment",
            "file",
            "samples",
            "logged",
            "with aux encoders",
            "peak A",
            "wall s",
        ]),
        d.experiments
            .iter()
            .filter(|e| experiments.contains(&e.name.as_str()))
            .map(|e| {
                vec![
                    e.name.clone(),
                    e.file.clone(),
                    e.samples.to_string(),
                    e.frames_logged.to_string(),
                    e.frames_with_aux.to_string(),
                    format!("{:.3}", e.peak_command),
                    format!("{:.2}", e.elapsed_s),
                ]
            })
            .collect(),
    )
}

/// A section's tables, in reading order.
fn section_tables(d: &DemoReport, s: Section) -> Vec<Table> {
    let ex = s.experiments();
    match s {
        Section::Identification => vec![identification_table(d), sessions_table(d, ex)],
        Section::Observers => observer_tables(d),
        Section::Control | Section::Track => vec![
            control_table(d, ex),
            verified_table(d, ex),
            sessions_table(d, ex),
        ],
    }
}

/// What a section says before its tables.
fn section_intro(d: &DemoReport, s: Section) -> String {
    match s {
        Section::Identification => format!(
            "The actuator with the chain detached, alone and with the calibration mass, a rigid \
             move and a multi-sine excitation with the chain attached, recorded over zenoh; \
             actuator and chain identified from those logs alone (docs/method.md §4, §6). Links \
             are numbered as in docs/method.md §1: link j (k{j0}…k{jn}) joins mass j to mass \
             j + 1, mass 0 being the mover.",
            j0 = subscript(0),
            jn = subscript(
                d.identification
                    .iter()
                    .filter(|v| v.name.starts_with("stiffness"))
                    .count()
                    .saturating_sub(1)
            ),
        ),
        Section::Observers => format!(
            "The validation log (`validate`: its own multi-sine and noise, never read by \
             identification; docs/method.md §9) replayed with the identified parameters through \
             every observer variant (docs/method.md §7), judged against the auxiliary encoders \
             the controller never reads; the {} observer drives the controllers.",
            d.chosen_observer
        ),
        Section::Control => "Sensorless LQR (docs/method.md §8) and the PID baseline on the \
             actuator encoder, run online over zenoh with the identified parameters, then \
             replayed bit for bit from their logs."
            .to_string(),
        Section::Track => "The sensorless LQR following a sequence of set-points.".to_string(),
    }
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The first line: `code` marks the names of files and rigs (backticks in the terminal and
/// in Markdown, `<code>` in HTML).
fn intro(d: &DemoReport, code: &dyn Fn(&str) -> String) -> String {
    let passed = d.checks.iter().filter(|c| c.pass).count();
    format!(
        "Rig {} (simulated), zenoh on {}, {:.1} s. {} of {} figures meet their target. \
         Parameters identified from the logs: {}.",
        code(&d.rig),
        code(&d.endpoint),
        d.elapsed_s,
        passed,
        d.checks.len(),
        code(&d.params_file)
    )
}

fn backticks(s: &str) -> String {
    format!("`{s}`")
}

fn md_table(md: &mut String, (title, head, rows): &Table) {
    let _ = writeln!(md, "### {title}\n");
    let _ = writeln!(md, "| {} |", head.join(" | "));
    let _ = writeln!(md, "|{}|", vec!["---"; head.len()].join("|"));
    for r in rows {
        let cells: Vec<String> = r.iter().map(|c| c.replace('|', "\\|")).collect();
        let _ = writeln!(md, "| {} |", cells.join(" | "));
    }
    md.push('\n');
}

fn html_table(h: &mut String, (title, head, rows): &Table) {
    let _ = writeln!(h, "<h3>{}</h3>\n<table><tr>", esc(title));
    for c in head {
        let _ = write!(h, "<th>{}</th>", esc(c));
    }
    h.push_str("</tr>\n");
    for r in rows {
        h.push_str("<tr>");
        for c in r {
            let class = if c == "pass" || c == "FAIL" {
                format!(" class=\"{c}\"")
            } else {
                String::new()
            };
            let _ = write!(h, "<td{class}>{}</td>", esc(c));
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table>\n");
}

/// Write `report.json`, `report.md` and `report.html` into `out`; returns the HTML path.
pub fn write(d: &DemoReport, out: &Path) -> anyhow::Result<PathBuf> {
    let json = out.join("report.json");
    std::fs::write(&json, serde_json::to_string_pretty(d)?)
        .with_context(|| format!("writing {}", json.display()))?;
    let targets = targets_table(d);
    let figures_of = |s: Section| d.figures.iter().filter(move |f| f.section == s.key());

    let mut md = String::new();
    let _ = writeln!(md, "# flexlab demo report\n\n{}\n", intro(d, &backticks));
    md_table(&mut md, &targets);
    for s in Section::ALL {
        let _ = writeln!(md, "## {}\n\n{}\n", s.heading(), section_intro(d, s));
        for t in section_tables(d, s) {
            if !t.2.is_empty() {
                md_table(&mut md, &t);
            }
        }
        for f in figures_of(s) {
            let _ = writeln!(
                md,
                "### {}\n\n![{}]({})\n\n{}\n",
                f.title, f.title, f.file, f.caption
            );
        }
    }
    let _ = writeln!(md, "## Files\n");
    for e in &d.experiments {
        let _ = writeln!(md, "- session `{}`: [{}]({})", e.name, e.file, e.file);
    }
    for g in &d.replay_outputs {
        let links: Vec<String> = g.files.iter().map(|f| format!("[{f}]({f})")).collect();
        let _ = writeln!(md, "- replay `{}`: {}", g.stem, links.join(", "));
    }
    let _ = writeln!(md, "- parameters: [{}]({})", d.params_file, d.params_file);
    let _ = writeln!(md, "- figures as JSON: [report.json](report.json)");
    std::fs::write(out.join("report.md"), &md)
        .with_context(|| format!("writing {}", out.join("report.md").display()))?;

    let mut h = String::new();
    h.push_str(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <title>flexlab demo report</title>\n<style>\
         body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}\
         table{border-collapse:collapse;margin:0.5em 0 1.5em}\
         th,td{border:1px solid #ccc;padding:0.25em 0.6em;text-align:right}\
         th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}\
         .pass{color:#176f2c;font-weight:600}.FAIL{color:#b00020;font-weight:700}\
         img{max-width:100%;border:1px solid #ddd}code{background:#f5f5f5;padding:0 0.2em}\
         section{border-top:3px solid #444;margin-top:3em;padding-top:0.5em}\
         nav a{margin-right:1.2em}figure{margin:1em 0 2em}figcaption{max-width:60em}\
         @media print{section{break-before:page}}\
         </style></head><body>\n<h1>flexlab demo report</h1>\n",
    );
    let code = |s: &str| format!("<code>{}</code>", esc(s));
    let _ = writeln!(h, "<p>{}</p>", intro(d, &code));
    h.push_str("<nav>");
    for s in Section::ALL {
        let _ = write!(h, "<a href=\"#{}\">{}</a>", s.key(), esc(s.heading()));
    }
    h.push_str("<a href=\"#files\">Files</a></nav>\n");
    html_table(&mut h, &targets);
    for s in Section::ALL {
        let _ = writeln!(
            h,
            "<section id=\"{}\">\n<h2>{}</h2>\n<p>{}</p>",
            s.key(),
            esc(s.heading()),
            esc(&section_intro(d, s))
        );
        for t in section_tables(d, s) {
            if !t.2.is_empty() {
                html_table(&mut h, &t);
            }
        }
        for f in figures_of(s) {
            let _ = writeln!(
                h,
                "<figure>\n<h3>{}</h3>\n<a href=\"{f1}\"><img src=\"{f1}\" alt=\"{}\"></a>\n\
                 <figcaption>{}</figcaption>\n</figure>",
                esc(&f.title),
                esc(&f.title),
                esc(&f.caption),
                f1 = esc(&f.file)
            );
        }
        h.push_str("</section>\n");
    }
    h.push_str("<section id=\"files\">\n<h2>Files</h2>\n<ul>\n");
    for e in &d.experiments {
        let _ = writeln!(
            h,
            "<li>session <code>{}</code>: <a href=\"{f}\">{f}</a> (open in Foxglove, or \
             <code>flexlab inspect {f}</code>)</li>",
            esc(&e.name),
            f = esc(&e.file)
        );
    }
    for g in &d.replay_outputs {
        let links: Vec<String> = g
            .files
            .iter()
            .map(|f| format!("<a href=\"{0}\">{0}</a>", esc(f)))
            .collect();
        let _ = writeln!(
            h,
            "<li>replay <code>{}</code>: {}</li>",
            esc(&g.stem),
            links.join(", ")
        );
    }
    let _ = writeln!(
        h,
        "<li>parameters: <a href=\"{0}\">{0}</a></li>\n<li>figures as JSON: \
         <a href=\"report.json\">report.json</a>; this page as Markdown: \
         <a href=\"report.md\">report.md</a></li>\n</ul>\n<p>The Parquet and CSV files carry \
         the units: the CSV header as <code>name [unit]</code>, the Parquet file as the \
         metadata <code>flexlab.units</code> (a JSON object from column to unit).</p>\n\
         </section>\n</body></html>",
        esc(&d.params_file)
    );
    let html = out.join("report.html");
    std::fs::write(&html, h).with_context(|| format!("writing {}", html.display()))?;
    Ok(html)
}

/// The short summary printed at the end.
pub fn summary(d: &DemoReport) -> String {
    let mut o = String::new();
    let _ = writeln!(o, "{}", intro(d, &backticks));
    // The name column as wide as its longest name (counted in characters: `ⱼ`, `x̂`).
    let width = d
        .checks
        .iter()
        .map(|c| c.name.chars().count())
        .max()
        .unwrap_or(0);
    for c in &d.checks {
        let pad = width.saturating_sub(c.name.chars().count());
        let _ = writeln!(
            o,
            "  [{}] {}{} {:>12} (target {})",
            if c.pass { "pass" } else { "FAIL" },
            c.name,
            " ".repeat(pad),
            fmt(c.value),
            c.target
        );
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_print_without_decimals_and_subscripts_are_unicode() {
        assert_eq!(fmt(3000.0), "3000");
        assert_eq!(fmt(0.0), "0");
        assert_eq!(fmt(0.0395), "0.0395");
        assert_eq!(fmt(101.36012), "101.3601");
        assert_eq!(fmt(4.999e-10), "4.9990e-10");
        assert_eq!(subscript(0), "₀");
        assert_eq!(subscript(12), "₁₂");
    }

    #[test]
    fn the_envelope_bounds_the_values_and_respects_the_floor() {
        let s: Samples = (0..100u64)
            .map(|k| (k, 1, k as f64, (k as f64 * 0.3).sin() * 5.0))
            .collect();
        let e = envelope(&s, 5, 0.5);
        for (a, b) in s.iter().zip(&e) {
            assert!(b.3 >= a.3.abs() && b.3 >= 0.5);
        }
    }
}
