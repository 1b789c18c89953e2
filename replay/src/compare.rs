//! Judging regulation sessions on their ground truth (docs/method.md §9): the figures of
//! `flexlab compare`, the demo report and the dataset manifest, from the recorded
//! auxiliary encoders and commands, and the targets the sensorless LQR must meet.

use std::collections::BTreeMap;
use std::path::Path;

use flexlab_model::{ChainParams, RigConfig};
use flexlab_pipeline::metrics::{control_metrics, ControlMetrics};
use flexlab_pipeline::targets::TARGETS;
use flexlab_pipeline::PipelineCoefficients;
use flexlab_recorder::{read_session, ReadError, Session};
use flexlab_schemas::{ActuatorEncoder, AuxEncoders, CurrentCommand};
use serde::{Deserialize, Serialize};

use crate::session::{foreign_note, EXPERIMENT_METADATA, PIPELINE_METADATA};

/// Errors of judging a session.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error("{file}: {what}")]
    Invalid { file: String, what: String },
}

/// One regulation session judged on its auxiliary encoders.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionControl {
    /// The file.
    pub file: String,
    /// Experiment name.
    pub experiment: String,
    /// Controller (`lqr`, `pid`), from the experiment parameters.
    pub controller: String,
    /// Contiguous samples judged.
    pub samples: usize,
    /// The figures.
    pub metrics: ControlMetrics,
    /// Which chain model the final energy uses.
    pub energy_model: String,
    /// The step judged: time (s) and the set-point before it (m). A set-point sequence is
    /// judged on its last step (settling from it, overshoot and band relative to its size).
    pub step: (f64, f64),
    /// What the reading skipped: channels that are not flexlab's (named, with counts), and
    /// figures below what the encoders resolve.
    #[serde(default)]
    pub notes: Vec<String>,
    /// The RMS the auxiliary encoders resolve: their quantisation error `q/√12` (m) — a
    /// residual or vibration below it is "below `q/√12`", not its value.
    #[serde(default)]
    pub resolution_rms: f64,
    /// The rig has no chain masses (a rigid axis, docs/method.md §10): the figures are the
    /// mover's, from its own encoder.
    #[serde(default)]
    pub rigid_axis: bool,
}

impl SessionControl {
    /// The law as the session logs it: its experiment's name when that names the law
    /// (`pid`, `pid-untuned`, …), else its controller's (`lqr`, `pid`) — for the generic
    /// names `control` (`flexlab control`), `regulate` and `track`, or none.
    pub fn law(&self) -> &str {
        match self.experiment.as_str() {
            "" | "control" | "regulate" | "track" => &self.controller,
            e => e,
        }
    }

    /// Whether the session ran the sensorless LQR (`lqr`, `lqr-finite`).
    pub fn is_lqr(&self) -> bool {
        self.controller.starts_with("lqr")
    }
}

/// A figure against its target (the same record `flexlab sim` reports).
pub use flexlab_pipeline::targets::Check;

/// Judge a recorded regulation session (docs/method.md §9) on its auxiliary encoders:
/// settling (±2 %, staying in ≥ 0.5 s), overshoot, residual RMS and peak-to-peak of
/// `x_n − r` over the last second, peak current and saturated samples from the logged
/// commands, and the final chain energy from the measured positions (actuator encoder and
/// auxiliary encoders), velocities differenced over the last 10 samples, on the chain model
/// of the logged parameters (the rig configuration's when the file has none).
pub fn session_metrics(path: &Path) -> Result<SessionControl, CompareError> {
    let s = read_session(path)?;
    let file = path.display().to_string();
    let bad = |what: String| CompareError::Invalid {
        file: file.clone(),
        what,
    };
    let meta = SessionMeta::read(&s, &file)?;
    let cfg = &meta.cfg;
    let target = meta.final_target();
    let judged = Judged::read(&s, cfg.n(), &file)?;
    if judged.tip.len() < (1.5 / cfg.ts) as usize {
        return Err(bad(format!("only {} contiguous samples", judged.tip.len())));
    }
    let (chain, mover, energy_model) = meta.energy_model();
    let energy = final_energy(&judged.states, &chain, mover, target, cfg.ts);
    let step = meta.judged_step();
    let from = ((step.0 / cfg.ts).round() as u64).saturating_sub(judged.first) as usize;
    let shifted: Vec<f64> = judged.tip[from.min(judged.tip.len())..]
        .iter()
        .map(|x| x - step.1)
        .collect();
    let mut metrics = control_metrics(
        &shifted,
        &judged.commands,
        judged.saturated,
        target - step.1,
        0,
        cfg.ts,
        energy,
    );
    metrics.target = target;
    let controller = meta.parameters["controller"]
        .as_str()
        .map(str::to_string)
        .unwrap_or_else(|| meta.experiment.clone());
    let mut notes: Vec<String> = s.foreign.iter().map(|f| foreign_note(&file, f)).collect();
    let resolution_rms = cfg.encoder_resolution / 12f64.sqrt();
    notes.extend(resolution_note(&file, &metrics, cfg.encoder_resolution));
    Ok(SessionControl {
        file,
        experiment: meta.experiment,
        controller,
        samples: judged.tip.len(),
        metrics,
        energy_model,
        step,
        notes,
        resolution_rms,
        rigid_axis: cfg.n() == 0,
    })
}

/// What a session's metadata says about judging it: the rig, the experiment and the
/// logged coefficients.
struct SessionMeta {
    cfg: RigConfig,
    experiment: String,
    /// The experiment parameters (JSON; `Null` without).
    parameters: serde_json::Value,
    coefficients: Option<PipelineCoefficients>,
}

impl SessionMeta {
    /// The metadata of `s` (`file` its name in errors): a rig configuration is needed, the
    /// logged coefficients must parse when present.
    fn read(s: &Session, file: &str) -> Result<Self, CompareError> {
        let bad = |what: String| CompareError::Invalid {
            file: file.to_string(),
            what,
        };
        let toml = s
            .rig_config()
            .ok_or_else(|| bad("no rig configuration".into()))?;
        let cfg = RigConfig::from_toml(toml, file).map_err(|e| bad(e.to_string()))?;
        let exp = s.metadata(EXPERIMENT_METADATA);
        let experiment = exp.and_then(|m| m.get("name")).cloned().unwrap_or_default();
        let parameters: serde_json::Value = exp
            .and_then(|m| m.get("parameters"))
            .and_then(|p| serde_json::from_str(p).ok())
            .unwrap_or(serde_json::Value::Null);
        let coefficients: Option<PipelineCoefficients> = s
            .metadata(PIPELINE_METADATA)
            .and_then(|m| m.get("coefficients"))
            .map(|j| serde_json::from_str(j))
            .transpose()
            .map_err(|e| bad(format!("metadata {PIPELINE_METADATA}: {e}")))?;
        Ok(SessionMeta {
            cfg,
            experiment,
            parameters,
            coefficients,
        })
    }

    /// The set-point the session ends on (m): a sequence's last, else the logged
    /// coefficients' target, the experiment's, the rig's.
    fn final_target(&self) -> f64 {
        let target = self
            .coefficients
            .as_ref()
            .map(|c| c.target)
            .or_else(|| self.parameters["target"].as_f64())
            .unwrap_or(self.cfg.target);
        self.parameters["set_points"]
            .as_array()
            .and_then(|p| p.last())
            .and_then(|p| p[1].as_f64())
            .unwrap_or(target)
    }

    /// The chain model of the final energy, the mover's mass and the model's name: the
    /// logged parameters', else the rig configuration's (its masses alone, kinetic energy
    /// only, when it states no stiffness).
    fn energy_model(&self) -> (ChainParams, f64, String) {
        let cfg = &self.cfg;
        match self.coefficients.as_ref().and_then(|c| c.params.as_ref()) {
            Some(p) => (p.chain.clone(), p.actuator.mass, "logged parameters".into()),
            None if cfg.chain.links_known() => (
                cfg.chain.clone(),
                cfg.true_mass(),
                "rig configuration".into(),
            ),
            // A real rig described by its masses only: the kinetic energy alone.
            None => (
                ChainParams {
                    masses: cfg.chain.masses.clone(),
                    stiffness: vec![0.0; cfg.n()],
                    damping: vec![0.0; cfg.n()],
                },
                cfg.true_mass(),
                "rig configuration, kinetic only (it states no stiffness)".into(),
            ),
        }
    }

    /// The step judged: time (s) and the set-point before it (m) — the last set-point
    /// change of a sequence, else the one at 0.
    fn judged_step(&self) -> (f64, f64) {
        let mut step = (0.0, 0.0);
        if let Some(points) = self.parameters["set_points"].as_array() {
            let mut prev = self.coefficients.as_ref().map_or(0.0, |c| c.target);
            for p in points {
                if let (Some(t), Some(r)) = (p[0].as_f64(), p[1].as_f64()) {
                    if t > 0.0 && r.to_bits() != prev.to_bits() {
                        step = (t, prev);
                    }
                    prev = r;
                }
            }
        }
        step
    }
}

/// The samples judged: those with every signal (actuator encoder and auxiliary encoders),
/// contiguous from the first auxiliary sample.
struct Judged {
    /// The first sample's index.
    first: u64,
    /// The tip's position `x_n` per sample (m).
    tip: Vec<f64>,
    /// The measured positions `x0..xn` per sample (m).
    states: Vec<Vec<f64>>,
    /// The logged commands of those samples (A).
    commands: Vec<f64>,
    /// How many of them were saturated.
    saturated: usize,
}

impl Judged {
    /// The judged samples of `s`, a rig of `n` masses (the first record of a sample index
    /// counts; `file` its name in errors). An error: a record that does not decode, no
    /// auxiliary encoders, or a sample with another number of them.
    fn read(s: &Session, n: usize, file: &str) -> Result<Self, CompareError> {
        let bad = |what: String| CompareError::Invalid {
            file: file.to_string(),
            what,
        };
        let mut aux: BTreeMap<u64, Vec<f64>> = Default::default();
        for m in s.decode_all::<AuxEncoders>()? {
            aux.entry(m.index).or_insert(m.positions);
        }
        if aux.is_empty() {
            return Err(bad(
                "no auxiliary encoders (a `flexlab control --record` log has none: record \
                 with `flexlab record` in parallel, or use `flexlab experiment regulate|pid`)"
                    .into(),
            ));
        }
        let mut x0: BTreeMap<u64, f64> = Default::default();
        for m in s.decode_all::<ActuatorEncoder>()? {
            x0.entry(m.index).or_insert(m.position());
        }
        let mut cmd: BTreeMap<u64, (f64, bool)> = Default::default();
        for m in s.decode_all::<CurrentCommand>()? {
            cmd.entry(m.index).or_insert((m.current(), m.saturated));
        }
        let first = *aux.keys().next().unwrap_or(&0);
        let mut judged = Judged {
            first,
            tip: Vec::new(),
            states: Vec::new(),
            commands: Vec::new(),
            saturated: 0,
        };
        for k in first.. {
            let (Some(a), Some(&p)) = (aux.get(&k), x0.get(&k)) else {
                break;
            };
            if a.len() != n {
                return Err(bad(format!(
                    "sample {k} has {} aux encoders, the rig {n}",
                    a.len()
                )));
            }
            // The last mass; on a rigid axis (no chain masses) the mover itself.
            judged.tip.push(a.last().copied().unwrap_or(p));
            let mut x = Vec::with_capacity(n + 1);
            x.push(p);
            x.extend_from_slice(a);
            judged.states.push(x);
            if let Some(&(c, sat)) = cmd.get(&k) {
                judged.commands.push(c);
                judged.saturated += usize::from(sat);
            }
        }
        Ok(judged)
    }
}

/// The chain's final energy relative to its rest at `target` (docs/method.md §9): the
/// measured positions of the last sample of `states`, velocities differenced over the last
/// 10 samples at the sample period `ts`, on `chain` with the mover of mass `mover`.
fn final_energy(states: &[Vec<f64>], chain: &ChainParams, mover: f64, target: f64, ts: f64) -> f64 {
    let lag = 10usize;
    let last = &states[states.len() - 1];
    let back = &states[states.len() - 1 - lag];
    let n = last.len() - 1;
    let mut energy = 0.0;
    for j in 0..=n {
        let v = (last[j] - back[j]) / (lag as f64 * ts);
        let m = if j == 0 { mover } else { chain.masses[j - 1] };
        energy += 0.5 * m * v * v;
    }
    for j in 0..n {
        let dx = (last[j] - target) - (last[j + 1] - target);
        energy += 0.5 * chain.stiffness[j] * dx * dx;
    }
    energy
}

/// A note when the residual or the vibration of `metrics` is below what auxiliary encoders
/// of resolution `q` (m) resolve, `q/√12`.
fn resolution_note(file: &str, metrics: &ControlMetrics, q: f64) -> Option<String> {
    let resolution_rms = q / 12f64.sqrt();
    (metrics.residual_rms < resolution_rms || metrics.vibration_rms < resolution_rms).then(|| {
        format!(
            "{file}: the residual ({:.3} µm RMS) or the vibration ({:.3} µm RMS) is below what \
             the auxiliary encoders resolve (q/√12 = {:.3} µm at q = {} µm): it says \
             \"below {:.3} µm\", not its value; ratios against it use {:.3} µm",
            1e6 * metrics.residual_rms,
            1e6 * metrics.vibration_rms,
            1e6 * resolution_rms,
            1e6 * q,
            1e6 * resolution_rms,
            1e6 * resolution_rms,
        )
    })
}

/// The targets ([`TARGETS`]) where they apply, each law named as logged
/// ([`SessionControl::law`]): the sensorless LQR's (settling time, overshoot, residual RMS,
/// saturated samples) when the first session ran it; every tuned baseline's (`pid`,
/// `pid-zv`, `pid-zvd`) settling time; and, beside a `pid` session whose vibration is at
/// least twice the encoders' `q/√12` (below that the quantisation's own RMS is most of what
/// is measured, and no reduction by a shaper could be told from it), each shaped PID's
/// vibration over the PID's, the shaped one's taken as at least `q/√12` (no session is
/// credited with less than the encoders resolve). The
/// untuned PID is judged against nothing; the LQR's advantage over the best baseline is
/// context ([`lqr_advantage`]), and so is every other vibration ratio.
pub fn control_checks(rows: &[SessionControl]) -> Vec<Check> {
    let t = &TARGETS;
    let mut checks = Vec::new();
    if let Some(first) = rows.first().filter(|f| f.is_lqr()) {
        let lqr = &first.metrics;
        checks.extend([
            t.lqr_settling_time.judge(
                format!("{} settling time (2 %) s", first.law()),
                lqr.settling_time.unwrap_or(f64::INFINITY),
            ),
            t.lqr_overshoot_pct
                .judge(format!("{} overshoot %", first.law()), lqr.overshoot_pct),
            t.lqr_residual_rms.judge(
                format!("{} residual RMS, last second, µm", first.law()),
                lqr.residual_rms,
            ),
            t.lqr_saturated_samples.judge(
                format!("{} saturated samples", first.law()),
                lqr.saturated_samples as f64,
            ),
        ]);
    }
    for r in rows.iter().filter(|r| TUNED_BASELINES.contains(&r.law())) {
        checks.push(t.baseline_settling_time.judge(
            format!("{} settling time (2 %) s", r.law()),
            r.metrics.settling_time.unwrap_or(f64::INFINITY),
        ));
    }
    let pid = rows
        .iter()
        .find(|r| r.law() == "pid")
        .filter(|p| p.metrics.vibration_rms >= SHAPER_JUDGED_ABOVE * p.resolution_rms);
    if let Some(pid) = pid {
        for r in rows.iter().filter(|r| r.law().starts_with("pid-z")) {
            checks.push(t.shaper_vibration_ratio.judge(
                format!("{} / pid residual vibration", r.law()),
                r.metrics.vibration_rms.max(r.resolution_rms) / pid.metrics.vibration_rms,
            ));
        }
    }
    checks
}

/// How far above the encoders' `q/√12` the PID's vibration must be for the shapers' claim
/// against it to be judged ([`control_checks`]).
pub const SHAPER_JUDGED_ABOVE: f64 = 2.0;

/// The tuned baselines, named as their sessions are (docs/method.md §8, "Baselines").
pub const TUNED_BASELINES: [&str; 3] = ["pid", "pid-zv", "pid-zvd"];

/// `a`'s residual vibration over `b`'s, each about its own mean (docs/method.md §9); a
/// vibration of `b` the encoders do not resolve counts as their resolution, so the ratio is
/// one the measurement supports (`true`: it did).
fn vibration_ratio(a: &SessionControl, b: &SessionControl) -> (f64, bool) {
    let floor = b.resolution_rms.max(f64::MIN_POSITIVE);
    let floored = b.metrics.vibration_rms < floor;
    (
        a.metrics.vibration_rms / b.metrics.vibration_rms.max(floor),
        floored,
    )
}

fn ratio_name(a: &str, b: &str, floored: bool) -> String {
    if floored {
        format!("{a} / {b} residual vibration ({b}'s below the encoders' q/√12, taken as it)")
    } else {
        format!("{a} / {b} residual vibration")
    }
}

/// The LQR's advantage, stated against the best baseline whatever its size (docs/method.md
/// §9): the session (not the first) with the least residual vibration, and its vibration
/// over the first session's, the LQR's.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Advantage {
    /// The best baseline, named as logged.
    pub best: String,
    /// Its residual vibration over the LQR's.
    pub ratio: f64,
    /// How the ratio reads (`pid-zvd / lqr residual vibration`, with the resolution note).
    pub name: String,
}

/// [`Advantage`] when the first session ran the LQR and another session is given.
pub fn lqr_advantage(rows: &[SessionControl]) -> Option<Advantage> {
    let first = rows.first().filter(|f| f.is_lqr())?;
    let best = rows[1..]
        .iter()
        .filter(|r| !r.is_lqr())
        .min_by(|a, b| a.metrics.vibration_rms.total_cmp(&b.metrics.vibration_rms))?;
    let (ratio, floored) = vibration_ratio(best, first);
    Some(Advantage {
        best: best.law().to_string(),
        ratio,
        name: ratio_name(best.law(), first.law(), floored),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn session(controller: &str, vibration_rms: f64) -> SessionControl {
        SessionControl {
            file: format!("{controller}.mcap"),
            experiment: controller.into(),
            controller: controller.into(),
            samples: 5000,
            metrics: ControlMetrics {
                target: 0.015,
                settling_time: Some(0.3),
                overshoot_pct: 0.5,
                residual_rms: vibration_rms,
                residual_p2p: 0.0,
                residual_mean: 0.0,
                vibration_rms,
                final_energy: 0.0,
                peak_current: 0.5,
                saturated_samples: 0,
            },
            energy_model: "rig configuration".into(),
            step: (0.0, 0.0),
            notes: Vec::new(),
            // A 10 µm encoder.
            resolution_rms: 10e-6 / 12f64.sqrt(),
            rigid_axis: false,
        }
    }

    #[test]
    fn a_vibration_below_the_encoders_resolution_counts_as_the_resolution() {
        // The LQR's tip inside one encoder bin: a vibration of 0 as measured.
        let rows = [session("lqr", 0.0), session("pid", 40e-6)];
        let a = lqr_advantage(&rows).expect("an advantage");
        // 40 µm against q/√12 = 2.887 µm, not against 0.
        assert!(
            (a.ratio - 40.0 / (10.0 / 12f64.sqrt())).abs() < 1e-9,
            "{a:?}"
        );
        assert!(a.name.contains("q/√12"), "{}", a.name);
        // Resolved vibrations are compared as measured.
        let a = lqr_advantage(&[session("lqr", 4e-6), session("pid", 40e-6)]).expect("advantage");
        assert!((a.ratio - 10.0).abs() < 1e-9);
        assert_eq!(a.name, "pid / lqr residual vibration");
    }

    #[test]
    fn the_best_baseline_is_the_least_vibrating_and_the_shapers_are_held_to_the_pid() {
        let mut zvd = session("pid", 2e-6);
        zvd.experiment = "pid-zvd".into();
        let mut untuned = session("pid", 30e-6);
        untuned.experiment = "pid-untuned".into();
        let rows = [session("lqr", 4e-6), session("pid", 40e-6), untuned, zvd];
        let a = lqr_advantage(&rows).expect("advantage");
        assert_eq!(a.best, "pid-zvd");
        assert!((a.ratio - 0.5).abs() < 1e-12, "{a:?}");
        let checks = control_checks(&rows);
        let names: Vec<&str> = checks.iter().map(|c| c.name.as_str()).collect();
        // The LQR's four, pid's and pid-zvd's settling, pid-zvd against pid; nothing on the
        // untuned PID.
        assert_eq!(checks.len(), 7, "{names:?}");
        assert_eq!(names[5], "pid-zvd settling time (2 %) s");
        assert_eq!(names[6], "pid-zvd / pid residual vibration");
        // 2 µm is below q/√12 = 2.887 µm: credited with the floor, not with 2 µm.
        assert!((checks[6].value - (10e-6 / 12f64.sqrt()) / 40e-6).abs() < 1e-12);
        assert!(checks[6].pass);
        assert!(!names.iter().any(|n| n.contains("untuned")));
        // A shaped PID that vibrates more than the PID fails its target.
        let mut loud = session("pid", 50e-6);
        loud.experiment = "pid-zv".into();
        let checks = control_checks(&[session("pid", 40e-6), loud]);
        let c = checks.last().expect("a check");
        assert_eq!(c.name, "pid-zv / pid residual vibration");
        assert!(!c.pass && (c.value - 1.25).abs() < 1e-12, "{c:?}");
        // A PID within twice what the encoders resolve (q/√12 = 2.887 µm here): the
        // shapers' claim is not judged; just above, it is.
        for (pid, judged) in [(1e-6, false), (5.7e-6, false), (5.8e-6, true)] {
            let mut zv = session("pid", 1e-6);
            zv.experiment = "pid-zv".into();
            let checks = control_checks(&[session("pid", pid), zv]);
            assert_eq!(
                checks.iter().any(|c| c.name.contains("/ pid")),
                judged,
                "{pid}: {checks:?}"
            );
        }
    }
}
