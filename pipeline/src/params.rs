//! The pipeline parameters ([`PipelineParams`], everything the pipeline is designed from;
//! the design rules that fill them in are [`crate::design`]'s) and the same as a file
//! (`params.toml`, written by `flexlab identify`): parsing that refuses unknown keys, the range of every field, and the agreement with the rig the
//! parameters are used on (sampling period, number of chain masses).
//!
//! Ranges (beyond being finite), shared with the rig configuration where the field is the
//! same ([`flexlab_model::validate::ranges`]):
//!
//! | field | range |
//! |---|---|
//! | `ts` | `[1e-6, 1]` s |
//! | `kf_nominal`, `actuator.kf` | `(0, 1000]` N/A |
//! | `mass_nominal`, `actuator.mass`, `chain.masses[j]` | `(0, 1e4]` kg |
//! | `g_dist`, `g_reac`, `g_f` | `(0, π/Ts]` rad/s |
//! | `current_limit` | `(0, 1000]` A |
//! | `actuator.coulomb` | `[0, 1e4]` N |
//! | `actuator.viscous` | `[0, 1e4]` N·s/m |
//! | `actuator.cogging_sin`, `actuator.cogging_cos`, `actuator.offset` | `[-1e4, 1e4]` N |
//! | `actuator.directional.coulomb_pos`, `…coulomb_neg` | `[-1e4, 1e4]` N |
//! | `actuator.directional.viscous_pos`, `…viscous_neg` | `[0, 1e4]` N·s/m |
//! | `actuator.pitch` | `(0, 1]` m |
//! | `actuator.sign_velocity` | `(0, 10]` m/s |
//! | `chain` | `1..=100` masses, as many stiffness and damping values |
//! | `chain.stiffness[j]` | `(0, 1e9]` N/m |
//! | `chain.damping[j]` | `[0, 1e6]` N·s/m |
//! | `weights.energy_scale`, `weights.tip_weight` | `[0, 1e12]` |
//! | `weights.r` | `(0, 1e12]` 1/A² |
//! | `terminal.ScaledQ` | `[0, 1e12]` |
//! | `horizon_time` | `(0, 100]` s, and `1..=100000` samples at `ts` |
//! | `horizon` (older files, instead of `horizon_time`) | `1..=100000` samples |
//! | `noise.process_force_std` | `(0, 1e4]` N |
//! | `noise.actuator_force_std` | `[0, 1e4]` N |
//! | `noise.position_std` | `(0, 0.01]` m |
//! | `noise.reaction_std` | `[0, 1e4]` N, `> 0` for the `arso` observer |
//! | `pid.kp`, `pid.ki`, `pid.kd` | `[0, 1e9]` |
//! | `pid.setpoint_weight` | `[0, 1]` (1 when absent) |
//! | `pid.derivative_corner` | `(0, π/Ts]` rad/s, or absent (the drive's velocity) |
//! | `pid_zv.gains.*`, `pid_zvd.gains.*` | as `pid.*` |
//! | `pid_zv.shaper`, `pid_zvd.shaper` | 1 to 256 impulses, amplitudes ≥ 0 summing to 1, delays increasing from 0 within 10 s |
//! | `command_input_tolerance` | `(0, current_limit]` A, or absent (measured current) |
//! | `disturbance_bandwidth` | `(0, g_reac]` rad/s, or absent (not compensated) |
//! | `disturbance_gate` | `(0, 100]` m/s, or absent (the identified `actuator.sign_velocity`) |

use flexlab_controller::{EnergyWeights, PidGains, TerminalWeight};

use crate::baseline::ShapedPid;
use flexlab_estimators::state_observer::{ObserverNoise, ObserverVariant};
use flexlab_estimators::ActuatorParams;
use flexlab_model::validate::{from_toml_listing_unknown, number, ranges, Checker, Range};
use flexlab_model::{ChainParams, RigConfig};
use serde::{Deserialize, Serialize};

/// Everything the pipeline is designed from. Stored in logs with exact f64 values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PipelineParams {
    /// Sampling period (s).
    pub ts: f64,
    /// Nominal force constant (N/A), for the disturbance observer.
    pub kf_nominal: f64,
    /// Nominal mover mass (kg), for the disturbance observer.
    pub mass_nominal: f64,
    /// DOB corner (rad/s).
    pub g_dist: f64,
    /// RFOB corner (rad/s).
    pub g_reac: f64,
    /// Drive velocity filter corner (rad/s).
    pub g_f: f64,
    /// Current limit (A).
    pub current_limit: f64,
    /// The actuator model (identified).
    pub actuator: ActuatorParams,
    /// The chain model (masses known, links identified).
    pub chain: ChainParams,
    /// LQR weights.
    pub weights: EnergyWeights,
    /// Terminal weight of the finite-horizon law.
    pub terminal: TerminalWeight,
    /// Horizon of the finite-horizon law (s): the schedule has `round(horizon_time/ts)` gain
    /// rows ([`PipelineParams::horizon_samples`]), so it covers the same time at any sampling
    /// rate. Absent in files written before it (they give `horizon`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub horizon_time: Option<f64>,
    /// The horizon in samples, as files written before `horizon_time` gave it: read, never
    /// written by flexlab; a file gives one of the two.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub horizon: Option<usize>,
    /// State observer variant.
    pub observer: ObserverVariant,
    /// Observer noise model.
    pub noise: ObserverNoise,
    /// Compensate identified friction and cogging in the RFOB and the observer.
    pub compensate: bool,
    /// PID baseline gains: tuned on the model by [`crate::baseline`]'s rule unless set by
    /// hand.
    pub pid: PidGains,
    /// The PID baseline behind a ZV set-point shaper ([`crate::baseline`]); absent in files
    /// written before it existed (then there is no `pid-zv` law).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pid_zv: Option<ShapedPid>,
    /// The same behind a ZVD shaper.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pid_zvd: Option<ShapedPid>,
    /// Add the identified friction and cogging feedforward to the PID's command, as the
    /// LQR's (with `compensate`); false where a file does not say (the untuned baseline).
    #[serde(default)]
    pub pid_feedforward: bool,
    /// Drive the state observer with the law's own command, falling back to the measured
    /// current where the two differ by more than this (A) ([`Pipeline::set_command_input`](crate::online::Pipeline::set_command_input),
    /// docs/method.md §7); absent: the measured current (files written before it existed).
    #[serde(default)]
    pub command_input_tolerance: Option<f64>,
    /// Corner `g_d` (rad/s) of the unmodelled-actuator-force estimate the state-feedback law
    /// compensates ([`crate::disturbance`], docs/method.md §8); absent: not compensated
    /// (files written before it existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disturbance_bandwidth: Option<f64>,
    /// The estimate learns only while the drive velocity is at most this (m/s) in magnitude
    /// (docs/method.md §8); absent: the identified Coulomb smoothing velocity `v_s`. A value
    /// above any velocity of the rig (10 m/s, say) learns on every sample.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disturbance_gate: Option<f64>,
}

/// The ranges of a PID's gains under `prefix` (`pid`, `pid_zv.gains`, …).
fn check_pid(c: &mut Checker, prefix: &str, g: &PidGains, ts: f64) {
    c.real(&format!("{prefix}.kp"), g.kp, PID_GAIN);
    c.real(&format!("{prefix}.ki"), g.ki, PID_GAIN);
    c.real(&format!("{prefix}.kd"), g.kd, PID_GAIN);
    c.real(
        &format!("{prefix}.setpoint_weight"),
        g.setpoint_weight,
        SETPOINT_WEIGHT,
    );
    if let Some(corner) = g.derivative_corner {
        c.real(
            &format!("{prefix}.derivative_corner"),
            corner,
            ranges::corner(ts),
        );
    }
}

/// Longest finite horizon (samples): the schedule holds one gain row per sample.
pub const MAX_HORIZON: usize = 100_000;

const WEIGHT: Range = Range::closed(0.0, 1e12, "");
const POSITIVE_WEIGHT: Range = Range::above(0.0, 1e12, "1/A²");
const NOISE_FORCE: Range = Range::above(0.0, 1e4, "N");
const NOISE_FORCE_OR_ZERO: Range = Range::closed(0.0, 1e4, "N");
const NOISE_POSITION: Range = Range::above(0.0, 1e-2, "m");
const PID_GAIN: Range = Range::closed(0.0, 1e9, "");
const SETPOINT_WEIGHT: Range = Range::closed(0.0, 1.0, "");
const HORIZON_TIME: Range = Range::above(0.0, 100.0, "s");

/// Errors of a parameter file or of parameters that do not fit a rig.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    /// Not TOML, or not the shape of the parameters.
    #[error("pipeline parameters {origin}: {what}")]
    Parse { origin: String, what: String },
    /// Keys the parameters do not have (a typo would otherwise be ignored).
    #[error(
        "pipeline parameters {origin}: unknown key{} {} (not a pipeline parameter: a typo?)",
        if keys.len() == 1 { "" } else { "s" },
        keys.iter().map(|k| format!("`{k}`")).collect::<Vec<_>>().join(", ")
    )]
    UnknownKeys { origin: String, keys: Vec<String> },
    /// A value out of its range, or chain sizes that disagree.
    #[error("pipeline parameters {origin}: {what}")]
    Invalid { origin: String, what: String },
    /// Valid parameters for another rig.
    #[error("pipeline parameters {origin}: {what}")]
    Mismatch {
        origin: String,
        rig: String,
        what: String,
    },
}

impl PipelineParams {
    /// Parse a `params.toml` (comments allowed) and check it: unknown keys and every value
    /// out of its range (module docs) are refused; `origin` (a path) names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ParamsError> {
        let (p, unknown): (Self, _) =
            from_toml_listing_unknown(text).map_err(|e| ParamsError::Parse {
                origin: origin.to_string(),
                what: e.to_string(),
            })?;
        if !unknown.is_empty() {
            return Err(ParamsError::UnknownKeys {
                origin: origin.to_string(),
                keys: unknown,
            });
        }
        p.validate(origin)?;
        Ok(p)
    }

    /// Check every field against its range (module docs), listing every problem.
    pub fn validate(&self, origin: &str) -> Result<(), ParamsError> {
        let mut c = Checker::new();
        self.check(&mut c);
        c.finish().map_err(|what| ParamsError::Invalid {
            origin: origin.to_string(),
            what,
        })
    }

    /// [`PipelineParams::validate`]'s checks, into `c`.
    pub fn check(&self, c: &mut Checker) {
        c.real("ts", self.ts, ranges::TS);
        c.real("kf_nominal", self.kf_nominal, ranges::FORCE_CONSTANT);
        c.real("mass_nominal", self.mass_nominal, ranges::MASS);
        let corner = ranges::corner(self.ts);
        c.real("g_dist", self.g_dist, corner);
        c.real("g_reac", self.g_reac, corner);
        c.real("g_f", self.g_f, corner);
        c.real("current_limit", self.current_limit, ranges::CURRENT_LIMIT);
        let a = &self.actuator;
        c.real("actuator.mass", a.mass, ranges::MASS);
        c.real("actuator.kf", a.kf, ranges::FORCE_CONSTANT);
        c.real("actuator.coulomb", a.coulomb, ranges::FORCE);
        c.real("actuator.viscous", a.viscous, ranges::VISCOUS);
        c.real("actuator.cogging_sin", a.cogging_sin, ranges::SIGNED_FORCE);
        c.real("actuator.cogging_cos", a.cogging_cos, ranges::SIGNED_FORCE);
        c.real("actuator.pitch", a.pitch, ranges::PITCH);
        c.real(
            "actuator.sign_velocity",
            a.sign_velocity,
            ranges::SIGN_VELOCITY,
        );
        c.real("actuator.offset", a.offset, ranges::SIGNED_FORCE);
        if let Some(d) = &a.directional {
            c.real(
                "actuator.directional.coulomb_pos",
                d.coulomb_pos,
                ranges::FORCE,
            );
            c.real(
                "actuator.directional.coulomb_neg",
                d.coulomb_neg,
                ranges::FORCE,
            );
            c.real(
                "actuator.directional.viscous_pos",
                d.viscous_pos,
                ranges::VISCOUS,
            );
            c.real(
                "actuator.directional.viscous_neg",
                d.viscous_neg,
                ranges::VISCOUS,
            );
        }
        // No chain at all — no masses, stiffness or damping — is a rigid axis, the actuator
        // alone (docs/method.md §10).
        if !self.chain.is_empty() || self.chain.links_known() {
            self.chain.check("chain", c);
        }
        let w = &self.weights;
        c.real("weights.energy_scale", w.energy_scale, WEIGHT);
        c.real("weights.tip_weight", w.tip_weight, WEIGHT);
        c.real("weights.r", w.r, POSITIVE_WEIGHT);
        if let TerminalWeight::ScaledQ(h) = self.terminal {
            c.real("terminal.ScaledQ", h, WEIGHT);
        }
        match (self.horizon_time, self.horizon) {
            (Some(_), Some(_)) => c.fail(
                "`horizon_time` (s) and `horizon` (samples, the older key) both given: give one",
            ),
            (Some(t), None) => {
                c.real("horizon_time", t, HORIZON_TIME);
                if HORIZON_TIME.contains(t) && self.ts.is_finite() && self.ts > 0.0 {
                    c.integer(
                        "horizon_time / ts",
                        u64::try_from(self.horizon_samples()).unwrap_or(u64::MAX),
                        1,
                        MAX_HORIZON as u64,
                        "samples",
                    );
                }
            }
            (None, Some(h)) => c.integer(
                "horizon",
                u64::try_from(h).unwrap_or(u64::MAX),
                1,
                MAX_HORIZON as u64,
                "samples",
            ),
            (None, None) => {}
        }
        let n = &self.noise;
        c.real("noise.process_force_std", n.process_force_std, NOISE_FORCE);
        c.real(
            "noise.actuator_force_std",
            n.actuator_force_std,
            NOISE_FORCE_OR_ZERO,
        );
        c.real("noise.position_std", n.position_std, NOISE_POSITION);
        let reaction = if self.observer == ObserverVariant::Arso {
            NOISE_FORCE
        } else {
            NOISE_FORCE_OR_ZERO
        };
        c.real("noise.reaction_std", n.reaction_std, reaction);
        check_pid(c, "pid", &self.pid, self.ts);
        for (name, law) in [("pid_zv", &self.pid_zv), ("pid_zvd", &self.pid_zvd)] {
            if let Some(law) = law {
                check_pid(c, &format!("{name}.gains"), &law.gains, self.ts);
                if let Some(s) = &law.shaper {
                    if let Err(e) = s.check(self.ts) {
                        c.fail(format!("{name}.shaper: {e}"));
                    }
                }
            }
        }
        if let Some(t) = self.command_input_tolerance {
            c.real(
                "command_input_tolerance",
                t,
                Range::above(0.0, self.current_limit.max(f64::MIN_POSITIVE), "A"),
            );
        }
        if let Some(v) = self.disturbance_gate {
            c.real("disturbance_gate", v, Range::above(0.0, 100.0, "m/s"));
        }
        if let Some(g) = self.disturbance_bandwidth {
            // Below the RFOB it is estimated from: faster, it would follow the RFOB's noise.
            c.real(
                "disturbance_bandwidth",
                g,
                Range::above(0.0, self.g_reac.max(f64::MIN_POSITIVE), "rad/s"),
            );
        }
    }

    /// Check that these parameters are for `cfg`'s rig (named `rig` in errors, e.g.
    /// ``rig `lab1` `` or `the session's rig`): the same sampling period (bit for bit) and
    /// the same number of chain masses.
    pub fn check_rig(&self, origin: &str, cfg: &RigConfig, rig: &str) -> Result<(), ParamsError> {
        let mismatch = |what: String| ParamsError::Mismatch {
            origin: origin.to_string(),
            rig: rig.to_string(),
            what,
        };
        if self.chain.len() != cfg.n() {
            return Err(mismatch(format!(
                "they model a chain of {} masses, {rig} has {}",
                self.chain.len(),
                cfg.n()
            )));
        }
        if self.ts.to_bits() != cfg.ts.to_bits() {
            return Err(mismatch(format!(
                "they are for Ts = {} s, {rig} samples at Ts = {} s",
                number(self.ts),
                number(cfg.ts)
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lab_text() -> String {
        toml::to_string(&PipelineParams::from_truth(&RigConfig::lab())).unwrap()
    }

    /// `text` with the line `key = …` of `[section]` (or the top level) set to `value`.
    fn with(text: &str, section: Option<&str>, key: &str, value: &str) -> String {
        let mut out = String::new();
        let mut current: Option<String> = None;
        let mut done = false;
        for line in text.lines() {
            if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                current = Some(name.to_string());
            }
            if current.as_deref() == section && line.starts_with(&format!("{key} = ")) {
                out.push_str(&format!("{key} = {value}\n"));
                done = true;
            } else {
                out.push_str(line);
                out.push('\n');
            }
        }
        assert!(done, "no {key} in {section:?}:\n{text}");
        out
    }

    #[test]
    fn the_parameters_of_both_presets_and_the_shipped_files_are_accepted() {
        for cfg in [RigConfig::lab(), RigConfig::sim()] {
            let p = PipelineParams::from_truth(&cfg);
            let text = toml::to_string(&p).unwrap();
            assert_eq!(PipelineParams::from_toml(&text, "t").unwrap(), p);
            p.check_rig("t", &cfg, "the rig").unwrap();
        }
        for rig in ["lab", "sim"] {
            let path = format!(
                "{}/../datasets/{rig}/params.toml",
                env!("CARGO_MANIFEST_DIR")
            );
            let text = std::fs::read_to_string(&path).unwrap();
            let p = PipelineParams::from_toml(&text, &path).unwrap();
            p.check_rig(&path, &RigConfig::preset(rig).unwrap(), rig)
                .unwrap();
        }
    }

    #[test]
    fn the_horizon_is_a_time_and_older_files_give_samples() {
        // The default covers 0.6 s at any rate: 600 rows at 1 kHz, 1200 at 2 kHz.
        let lab = PipelineParams::from_truth(&RigConfig::lab());
        assert_eq!(lab.horizon_samples(), 600);
        let mut fast = RigConfig::lab();
        fast.ts = 5e-4;
        assert_eq!(PipelineParams::from_truth(&fast).horizon_samples(), 1200);
        // A file written before `horizon_time` gives `horizon` in samples.
        let text = lab_text();
        assert!(text.contains("horizon_time = 0.6"), "{text}");
        let legacy = text.replace("horizon_time = 0.6", "horizon = 450");
        let p = PipelineParams::from_toml(&legacy, "old.toml").unwrap();
        assert_eq!((p.horizon, p.horizon_time), (Some(450), None));
        assert_eq!(p.horizon_samples(), 450);
        assert!(!toml::to_string(&lab).unwrap().contains("horizon ="));
        // Both is ambiguous; out of range in samples is refused, naming the key.
        let both = text.replace("horizon_time = 0.6", "horizon_time = 0.6\nhorizon = 450");
        let e = PipelineParams::from_toml(&both, "both.toml").unwrap_err();
        assert!(e.to_string().contains("both given"), "{e}");
        let zero = text.replace("horizon_time = 0.6", "horizon = 0");
        let e = PipelineParams::from_toml(&zero, "zero.toml").unwrap_err();
        assert!(
            e.to_string()
                .contains("horizon = 0 is outside 1..=100000 samples"),
            "{e}"
        );
        let tiny = text.replace("horizon_time = 0.6", "horizon_time = 1e-5");
        let e = PipelineParams::from_toml(&tiny, "tiny.toml").unwrap_err();
        assert!(e.to_string().contains("horizon_time / ts = 0"), "{e}");
    }

    #[test]
    fn each_bad_field_is_refused_with_its_path() {
        let text = lab_text();
        let cases: &[(Option<&str>, &str, &str, &str)] = &[
            (None, "ts", "1e12", "ts = 1e12"),
            (None, "ts", "1e-12", "ts = 1e-12"),
            (None, "kf_nominal", "0.0", "kf_nominal = 0"),
            (None, "mass_nominal", "nan", "mass_nominal = NaN"),
            (None, "g_dist", "-50.0", "g_dist = -50 is outside (0, "),
            (None, "g_reac", "inf", "g_reac = inf"),
            (None, "g_f", "1e7", "g_f = 1e7"),
            (None, "current_limit", "1e300", "current_limit = 1e300"),
            (
                None,
                "horizon_time",
                "0.0",
                "horizon_time = 0 is outside (0, 100] s",
            ),
            (None, "horizon_time", "1e9", "horizon_time = 1e9"),
            (
                None,
                "disturbance_bandwidth",
                "0.0",
                "disturbance_bandwidth = 0 is outside (0, ",
            ),
            // Above the RFOB's corner (50 rad/s) it is estimated from.
            (
                None,
                "disturbance_bandwidth",
                "60.0",
                "disturbance_bandwidth = 60",
            ),
            (None, "horizon_time", "nan", "horizon_time = NaN"),
            (Some("actuator"), "mass", "-0.2", "actuator.mass = -0.2"),
            (Some("actuator"), "kf", "nan", "actuator.kf = NaN"),
            (Some("actuator"), "coulomb", "-1.0", "actuator.coulomb = -1"),
            (Some("actuator"), "viscous", "inf", "actuator.viscous = inf"),
            (
                Some("actuator"),
                "cogging_sin",
                "1e5",
                "actuator.cogging_sin = 1e5",
            ),
            (
                Some("actuator"),
                "cogging_cos",
                "nan",
                "actuator.cogging_cos = NaN",
            ),
            (Some("actuator"), "pitch", "0.0", "actuator.pitch = 0"),
            (
                Some("actuator"),
                "sign_velocity",
                "0.0",
                "actuator.sign_velocity = 0",
            ),
            (
                Some("chain"),
                "masses",
                "[0.15, 0.15]",
                "chain has 2 masses but 3 stiffness",
            ),
            (
                Some("chain"),
                "stiffness",
                "[250.0, -1.0, 250.0]",
                "chain.stiffness[1] = -1",
            ),
            (
                Some("chain"),
                "damping",
                "[0.2, 0.2, nan]",
                "chain.damping[2] = NaN",
            ),
            (
                Some("weights"),
                "energy_scale",
                "-1.0",
                "weights.energy_scale = -1",
            ),
            (
                Some("weights"),
                "tip_weight",
                "nan",
                "weights.tip_weight = NaN",
            ),
            (Some("weights"), "r", "0.0", "weights.r = 0"),
            (
                Some("noise"),
                "process_force_std",
                "0.0",
                "noise.process_force_std = 0",
            ),
            (
                Some("noise"),
                "actuator_force_std",
                "-1.0",
                "noise.actuator_force_std = -1",
            ),
            (
                Some("noise"),
                "position_std",
                "nan",
                "noise.position_std = NaN",
            ),
            (
                Some("noise"),
                "reaction_std",
                "-0.02",
                "noise.reaction_std = -0.02",
            ),
            (Some("pid"), "kp", "-50.0", "pid.kp = -50"),
            (Some("pid"), "ki", "nan", "pid.ki = NaN"),
            (Some("pid"), "kd", "1e300", "pid.kd = 1e300"),
            (
                Some("pid"),
                "setpoint_weight",
                "1.5",
                "pid.setpoint_weight = 1.5",
            ),
        ];
        for &(section, key, value, want) in cases {
            let bad = with(&text, section, key, value);
            let err = PipelineParams::from_toml(&bad, "p.toml")
                .expect_err(&format!("{key} = {value} accepted"))
                .to_string();
            assert!(
                err.contains("p.toml") && err.contains(want),
                "{key} = {value}: {err}"
            );
        }
        // The gate, absent from the presets' files: after the bandwidth.
        for (value, want) in [
            (
                "-0.002",
                "disturbance_gate = -0.002 is outside (0, 100] m/s",
            ),
            ("inf", "disturbance_gate = inf"),
        ] {
            let bad = with(
                &text,
                None,
                "disturbance_bandwidth",
                &format!("1.8\ndisturbance_gate = {value}"),
            );
            let err = PipelineParams::from_toml(&bad, "p.toml").unwrap_err();
            assert!(err.to_string().contains(want), "{err}");
        }
        let good = with(
            &text,
            None,
            "disturbance_bandwidth",
            "1.8\ndisturbance_gate = 10.0",
        );
        let p = PipelineParams::from_toml(&good, "p.toml").expect("a gate of 10 m/s");
        assert_eq!(p.disturbance_gate, Some(10.0));
        let bad = with(&text, Some("terminal"), "ScaledQ", "nan");
        let err = PipelineParams::from_toml(&bad, "p.toml").unwrap_err();
        assert!(err.to_string().contains("terminal.ScaledQ = NaN"), "{err}");
    }

    #[test]
    fn unknown_keys_are_refused_with_their_paths() {
        let text = lab_text();
        let bad = with(&text, None, "horizon_time", "0.6\nhorizn = 5");
        let bad = with(&bad, Some("weights"), "r", "0.1\ntip_wieght = 3.0");
        let err = PipelineParams::from_toml(&bad, "p.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("p.toml") && err.contains("`horizn`, `weights.tip_wieght`"),
            "{err}"
        );
        let err = PipelineParams::from_toml("ts = [", "broken.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("broken.toml"), "{err}");
    }

    #[test]
    fn parameters_for_another_rig_are_refused_naming_both_sizes() {
        let mut p = PipelineParams::from_truth(&RigConfig::lab());
        let mut four = RigConfig::lab();
        four.chain = flexlab_model::ChainParams::uniform(4, 0.15, 250.0, 0.2);
        let err = p
            .check_rig("p.toml", &four, "the session's rig")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("chain of 3 masses, the session's rig has 4"),
            "{err}"
        );
        p.ts = 2e-3;
        let err = p
            .check_rig("p.toml", &RigConfig::lab(), "rig `lab1`")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("Ts = 0.002 s, rig `lab1` samples at Ts = 0.001 s"),
            "{err}"
        );
    }
}
