//! The demo's report: the figures (`report.json`), one HTML page and its Markdown twin
//! with the metrics tables and the PNG plots, linking every session and export.
//!
//! Plots: the actuator identification fit (inertial force against the identified model
//! force on the calibration-mass run), the chain fit (measured reaction force against the
//! identified chain's on the excitation run), the estimates against the ground truth per
//! mass (the replay's plots), the LQR and PID responses of the last mass with their
//! commands, the residual vibration over the last second, and the set-point sequence.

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
use flexlab_pipeline::identify::Identification;
use flexlab_recorder::read_session;
use flexlab_replay::compare::{Check, SessionControl};
use flexlab_replay::session::{read_run, ReplayReport};
use flexlab_schemas::{AuxEncoders, CurrentCommand};
use flexlab_transport::experiment::ExperimentReport;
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
    pub fn new(name: &str, path: &Path, out: &Path, r: &ExperimentReport) -> Self {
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
pub use flexlab_pipeline::sim::Identified as IdentifiedValue;

/// One observer variant replayed on the excitation log.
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
}

impl Verified {
    pub fn new(session: &str, r: &ReplayReport) -> Self {
        Self {
            session: session.to_string(),
            frames: r.summary.frames,
            verified_samples: r.summary.verified_samples,
            first_difference: r.summary.first_difference.as_ref().map(|d| d.to_string()),
        }
    }
}

/// A plot in the report.
#[derive(Debug, Clone, Serialize)]
pub struct Figure {
    pub title: String,
    pub file: String,
    pub caption: String,
}

/// The files one replay wrote.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayOutput {
    pub stem: String,
    pub files: Vec<String>,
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

/// Last-mass position (m) and commands (A) of a session, by sample time (s).
type Response = (Vec<(f64, f64)>, Vec<(f64, f64)>);

fn response(path: &Path, ts: f64) -> anyhow::Result<Response> {
    let s = read_session(path).with_context(|| format!("reading {}", path.display()))?;
    let tip = s
        .decode_all::<AuxEncoders>()?
        .into_iter()
        .filter_map(|m| m.positions.last().map(|&x| (m.index as f64 * ts, x)))
        .collect();
    let cmd = s
        .decode_all::<CurrentCommand>()?
        .into_iter()
        .map(|m| (m.index as f64 * ts, m.current()))
        .collect();
    Ok((tip, cmd))
}

/// Draw the report's own plots into `plots` and list every figure (the replay's plots of
/// the chosen observer included).
pub fn draw_figures(
    cfg: &RigConfig,
    id: &Identification,
    sessions: &Path,
    plots: &Path,
    out: &Path,
) -> anyhow::Result<Vec<Figure>> {
    let mut figures = Vec::new();
    let ts = cfg.ts;
    let mut add = |title: &str, path: &Path, caption: String| {
        figures.push(Figure {
            title: title.to_string(),
            file: relative(path, out),
            caption,
        })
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
            position: &cal.position,
            velocity: &cal.velocity,
            calibration_mass: cal_mass,
        },
        &id.params.actuator,
        &id_cfg,
    )?;
    let t = |k: usize| k as f64 * ts;
    let path = plots.join("identification_actuator.png");
    let rms = (sides.iter().map(|s| (s.1 - s.2).powi(2)).sum::<f64>() / sides.len() as f64).sqrt();
    chart_png(
        &path,
        WIDE,
        &[
            Panel {
                title: format!(
                    "actuator fit, run with {cal_mass} kg calibration mass: inertial vs model force"
                ),
                x_label: "time (s)".into(),
                y_label: "force (N)".into(),
                series: vec![
                    Series::new(
                        "(m + m_cal)·â  (filtered acceleration)",
                        1,
                        sides.iter().map(|s| (t(s.0), s.1)).collect(),
                    ),
                    Series::new(
                        "kf·i − friction + cogging  (identified model)",
                        0,
                        sides.iter().map(|s| (t(s.0), s.2)).collect(),
                    ),
                ],
            },
            Panel {
                title: format!("equation residual (RMS {rms:.3e} N)"),
                x_label: "time (s)".into(),
                y_label: "residual (N)".into(),
                series: vec![Series::new(
                    "inertial − model",
                    2,
                    sides.iter().map(|s| (t(s.0), s.1 - s.2)).collect(),
                )],
            },
        ],
    )?;
    add(
        "Actuator identification fit",
        &path,
        format!(
            "Both sides of the identified actuator equation (docs/method.md §4) on the run with \
             the {cal_mass} kg calibration mass: they agree to {rms:.2e} N RMS."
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
    let n = measured.values.len().min(model.values.len());
    let pairs: Vec<(f64, f64, f64)> = (0..n)
        .filter_map(|i| {
            let k = measured.start + i;
            Some((t(k), measured.at(k)?, model.at(k)?))
        })
        .collect();
    let rms_m = (pairs.iter().map(|p| p.1 * p.1).sum::<f64>() / pairs.len().max(1) as f64).sqrt();
    let rms_r =
        (pairs.iter().map(|p| (p.1 - p.2).powi(2)).sum::<f64>() / pairs.len().max(1) as f64).sqrt();
    let path = plots.join("identification_chain.png");
    chart_png(
        &path,
        WIDE,
        &[
            Panel {
                title: "chain fit, excitation run: reaction force, measured vs identified chain"
                    .into(),
                x_label: "time (s)".into(),
                y_label: "reaction force (N)".into(),
                series: vec![
                    Series::new(
                        "measured (kf·i − m·a − friction − cogging)",
                        1,
                        pairs.iter().map(|p| (p.0, p.1)).collect(),
                    ),
                    Series::new(
                        "identified chain driven by the encoder",
                        0,
                        pairs.iter().map(|p| (p.0, p.2)).collect(),
                    ),
                ],
            },
            Panel {
                title: format!(
                    "residual (RMS {rms_r:.3e} N, {:.2} % of the force's RMS)",
                    100.0 * rms_r / rms_m.max(f64::MIN_POSITIVE)
                ),
                x_label: "time (s)".into(),
                y_label: "residual (N)".into(),
                series: vec![Series::new(
                    "measured − model",
                    2,
                    pairs.iter().map(|p| (p.0, p.1 - p.2)).collect(),
                )],
            },
        ],
    )?;
    add(
        "Chain identification fit",
        &path,
        format!(
            "The reaction force the actuator measures (§6) against the identified chain's, \
             driven by the logged encoder. The residual ({:.2} % of the force's RMS) is white: \
             the 1 µm encoder quantisation differentiated twice and the current noise; the fit \
             itself is judged on the band-limited force (docs/method.md §6).",
            100.0 * rms_r / rms_m.max(f64::MIN_POSITIVE)
        ),
    );

    // LQR vs PID responses and residual vibration.
    let (lqr_tip, lqr_cmd) = response(&sessions.join("regulate.mcap"), ts)?;
    let (pid_tip, pid_cmd) = response(&sessions.join("pid.mcap"), ts)?;
    let r = cfg.target;
    let mm = |v: &[(f64, f64)]| v.iter().map(|p| (p.0, 1e3 * p.1)).collect::<Vec<_>>();
    let end = lqr_tip.last().map_or(0.0, |p| p.0);
    let target_line = vec![(0.0, 1e3 * r), (end, 1e3 * r)];
    let path = plots.join("control_lqr_vs_pid.png");
    chart_png(
        &path,
        WIDE,
        &[
            Panel {
                title: format!(
                    "last mass x_{} to {} mm: sensorless LQR vs PID (auxiliary encoder)",
                    cfg.n(),
                    1e3 * r
                ),
                x_label: "time (s)".into(),
                y_label: "position (mm)".into(),
                series: vec![
                    Series::new("target", 1, target_line),
                    Series::new("sensorless LQR", 0, mm(&lqr_tip)),
                    Series::new("PID (actuator encoder)", 3, mm(&pid_tip)),
                ],
            },
            Panel {
                title: "motor current commands".into(),
                x_label: "time (s)".into(),
                y_label: "current (A)".into(),
                series: vec![
                    Series::new("sensorless LQR", 0, lqr_cmd),
                    Series::new("PID", 3, pid_cmd),
                ],
            },
        ],
    )?;
    add(
        "LQR vs PID responses",
        &path,
        "The last mass, measured by its auxiliary encoder (ground truth the controllers never \
         read), and the commanded currents."
            .into(),
    );
    let last = |v: &[(f64, f64)]| -> Vec<(f64, f64)> {
        let t_end = v.last().map_or(0.0, |p| p.0);
        v.iter()
            .filter(|p| p.0 > t_end - 1.0)
            .map(|p| (p.0, 1e6 * (p.1 - r)))
            .collect()
    };
    let path = plots.join("control_residual.png");
    chart_png(
        &path,
        WIDE,
        &[
            Panel {
                title: "residual vibration over the last second, x_n − r: PID".into(),
                x_label: "time (s)".into(),
                y_label: "x_n − r (µm)".into(),
                series: vec![Series::new("PID", 3, last(&pid_tip))],
            },
            Panel {
                title: "residual vibration over the last second, x_n − r: sensorless LQR".into(),
                x_label: "time (s)".into(),
                y_label: "x_n − r (µm)".into(),
                series: vec![Series::new("sensorless LQR", 0, last(&lqr_tip))],
            },
        ],
    )?;
    add(
        "Residual vibration",
        &path,
        "The last mass's deviation from the target over the last second of each run (µm; \
         note the different scales)."
            .into(),
    );

    // Set-point sequence.
    let (trk_tip, trk_cmd) = response(&sessions.join("track.mcap"), ts)?;
    let path = plots.join("control_track.png");
    let sp: Vec<(f64, f64)> = {
        let end = trk_tip.last().map_or(0.0, |p| p.0);
        vec![
            (0.0, 1e3 * r),
            (1.5 - ts, 1e3 * r),
            (1.5, 0.5e3 * r),
            (end, 0.5e3 * r),
        ]
    };
    chart_png(
        &path,
        WIDE,
        &[
            Panel {
                title: "set-point sequence (sensorless LQR): last mass".into(),
                x_label: "time (s)".into(),
                y_label: "position (mm)".into(),
                series: vec![
                    Series::new("set-point", 1, sp),
                    Series::new("x_n (auxiliary encoder)", 0, mm(&trk_tip)),
                ],
            },
            Panel {
                title: "motor current command".into(),
                x_label: "time (s)".into(),
                y_label: "current (A)".into(),
                series: vec![Series::new("command", 0, trk_cmd)],
            },
        ],
    )?;
    add(
        "Set-point sequence",
        &path,
        "Sensorless LQR to the target, then to half of it from 1.5 s.".into(),
    );
    Ok(figures)
}

fn fmt(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() >= 1e4 || v.abs() < 1e-3 {
        format!("{v:.4e}")
    } else {
        format!("{v:.4}")
    }
}

/// Markdown tables (also embedded in the HTML page).
fn tables(d: &DemoReport) -> Vec<(String, Vec<String>, Vec<Vec<String>>)> {
    let mut t = Vec::new();
    t.push((
        "Targets".to_string(),
        vec!["".into(), "figure".into(), "value".into(), "target".into()],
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
    ));
    t.push((
        "Identification (from the logs) against the simulated rig's truth".to_string(),
        ["parameter", "identified", "± 1σ", "truth", "error %"]
            .map(String::from)
            .to_vec(),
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
    ));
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
    t.push((
        format!(
            "Observers on the excitation log, after {} s (chosen: {})",
            d.convergence_s, d.chosen_observer
        ),
        [
            "observer",
            "mass",
            "max % of step",
            "RMS % of step",
            "max µm",
        ]
        .map(String::from)
        .to_vec(),
        obs,
    ));
    t.push((
        "Control, judged on the auxiliary encoders".to_string(),
        [
            "session",
            "controller",
            "settling s",
            "overshoot %",
            "residual RMS µm",
            "residual p2p µm",
            "final energy J",
            "peak A",
            "saturated",
        ]
        .map(String::from)
        .to_vec(),
        d.control
            .iter()
            .map(|c| {
                let m = &c.metrics;
                vec![
                    c.experiment.clone(),
                    c.controller.clone(),
                    m.settling_time
                        .map_or("never".into(), |s| format!("{s:.3}")),
                    format!("{:.3}", m.overshoot_pct),
                    format!("{:.3}", 1e6 * m.residual_rms),
                    format!("{:.3}", 1e6 * m.residual_p2p),
                    fmt(m.final_energy),
                    format!("{:.3}", m.peak_current),
                    m.saturated_samples.to_string(),
                ]
            })
            .collect(),
    ));
    t.push((
        "Replay of the closed-loop logs with their logged coefficients".to_string(),
        [
            "session",
            "frames",
            "verified bit for bit",
            "first difference",
        ]
        .map(String::from)
        .to_vec(),
        d.verified
            .iter()
            .map(|v| {
                vec![
                    v.session.clone(),
                    v.frames.to_string(),
                    v.verified_samples.to_string(),
                    v.first_difference.clone().unwrap_or_else(|| "none".into()),
                ]
            })
            .collect(),
    ));
    t.push((
        "Recorded sessions (zenoh, lockstep rigs)".to_string(),
        [
            "experiment",
            "file",
            "samples",
            "logged",
            "with aux encoders",
            "peak A",
            "wall s",
        ]
        .map(String::from)
        .to_vec(),
        d.experiments
            .iter()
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
    ));
    t
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn intro(d: &DemoReport) -> String {
    let passed = d.checks.iter().filter(|c| c.pass).count();
    format!(
        "Rig `{}` (simulated), zenoh on {}, {:.1} s. {} of {} figures meet their target. \
         Parameters identified from the logs: `{}`.",
        d.rig,
        d.endpoint,
        d.elapsed_s,
        passed,
        d.checks.len(),
        d.params_file
    )
}

/// Write `report.json`, `report.md` and `report.html` into `out`; returns the HTML path.
pub fn write(d: &DemoReport, out: &Path) -> anyhow::Result<PathBuf> {
    let json = out.join("report.json");
    std::fs::write(&json, serde_json::to_string_pretty(d)?)
        .with_context(|| format!("writing {}", json.display()))?;
    let tables = tables(d);

    let mut md = String::new();
    let _ = writeln!(md, "# flexlab demo report\n\n{}\n", intro(d));
    for (title, head, rows) in &tables {
        let _ = writeln!(md, "## {title}\n");
        let _ = writeln!(md, "| {} |", head.join(" | "));
        let _ = writeln!(md, "|{}|", vec!["---"; head.len()].join("|"));
        for r in rows {
            let cells: Vec<String> = r.iter().map(|c| c.replace('|', "\\|")).collect();
            let _ = writeln!(md, "| {} |", cells.join(" | "));
        }
        md.push('\n');
    }
    let _ = writeln!(md, "## Plots\n");
    for f in &d.figures {
        let _ = writeln!(
            md,
            "### {}\n\n![{}]({})\n\n{}\n",
            f.title, f.title, f.file, f.caption
        );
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
         </style></head><body>\n<h1>flexlab demo report</h1>\n",
    );
    let _ = writeln!(h, "<p>{}</p>", esc(&intro(d)));
    for (title, head, rows) in &tables {
        let _ = writeln!(h, "<h2>{}</h2>\n<table><tr>", esc(title));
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
    h.push_str("<h2>Plots</h2>\n");
    for f in &d.figures {
        let _ = writeln!(
            h,
            "<h3>{}</h3>\n<a href=\"{f1}\"><img src=\"{f1}\" alt=\"{}\"></a>\n<p>{}</p>",
            esc(&f.title),
            esc(&f.title),
            esc(&f.caption),
            f1 = esc(&f.file)
        );
    }
    h.push_str("<h2>Files</h2>\n<ul>\n");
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
         <a href=\"report.md\">report.md</a></li>\n</ul>\n</body></html>",
        esc(&d.params_file)
    );
    let html = out.join("report.html");
    std::fs::write(&html, h).with_context(|| format!("writing {}", html.display()))?;
    Ok(html)
}

/// The short summary printed at the end.
pub fn summary(d: &DemoReport) -> String {
    let mut o = String::new();
    let _ = writeln!(o, "{}", intro(d));
    for c in &d.checks {
        let _ = writeln!(
            o,
            "  [{}] {:<52} {:>12} (target {})",
            if c.pass { "pass" } else { "FAIL" },
            c.name,
            fmt(c.value),
            c.target
        );
    }
    o
}
