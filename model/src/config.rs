//! Rig configuration: the physical chain, the actuator's nominal and true values, the
//! unmodelled effects, the sensors and the observer corner frequencies
//! (docs/method.md §1 and its table of presets).
//!
//! A rig is a configuration, not a preset: any `n ≥ 1` chain with per-mass `m_j` and
//! per-link `k_j`, `b_j`. The presets [`RigConfig::lab`] and [`RigConfig::sim`] are two
//! such configurations. A configuration round-trips through TOML with exact `f64` values.

use serde::{Deserialize, Serialize};

use crate::physics::PhysicsConfig;
use crate::validate::{number, ranges, Checker};

/// Errors from building or validating a rig configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("unknown rig preset `{0}` (known: lab, sim)")]
    UnknownPreset(String),
    #[error("rig configuration {origin}: {source}")]
    Toml {
        origin: String,
        #[source]
        source: toml::de::Error,
    },
    #[error("rig configuration {origin}: {what}")]
    Invalid { origin: String, what: String },
    /// A command that simulates the rig was given a real rig's description.
    #[error(
        "rig `{name}` has no simulator section ([truth], current_noise_rms, substeps, seed): \
         it describes a real rig, and {needs} needs a simulated one (start from \
         `flexlab design --print-rig`)"
    )]
    NotSimulated { name: String, needs: String },
}

/// The flexible chain: masses `m_1..m_n`, link `j` (`j = 0..n-1`) joins mass `j`
/// (mass 0 is the actuator) to mass `j+1` with stiffness `k_j` and damping `b_j`.
///
/// Valid ([`ChainParams::check`]): `0 ≤ n ≤ 100` masses (`n = 0`: a rigid axis, the actuator
/// alone) and exactly `n` stiffness and `n` damping values; every mass in `(0, 1e4]` kg, every stiffness in `(0, 1e9]` N/m, every
/// damping in `[0, 1e6]` N·s/m. A real rig's description may leave the links out (both
/// empty: not known before identification, [`ChainParams::links_known`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChainParams {
    /// `m_1..m_n` in kg, each in `(0, 1e4]`.
    pub masses: Vec<f64>,
    /// `k_0..k_{n-1}` in N/m, each in `(0, 1e9]`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub stiffness: Vec<f64>,
    /// `b_0..b_{n-1}` in N·s/m, each in `[0, 1e6]`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub damping: Vec<f64>,
}

impl ChainParams {
    /// A uniform chain of `n` masses.
    pub fn uniform(n: usize, m: f64, k: f64, b: f64) -> Self {
        Self {
            masses: vec![m; n],
            stiffness: vec![k; n],
            damping: vec![b; n],
        }
    }

    /// Number of chain masses `n`.
    pub fn len(&self) -> usize {
        self.masses.len()
    }

    /// True when the chain has no mass: a rigid axis, the actuator alone (docs/method.md
    /// §1: the `n = 0` case of the chain model, state `[x0, v0]`).
    pub fn is_empty(&self) -> bool {
        self.masses.is_empty()
    }

    /// Whether the links' stiffness and damping are given (a real rig's description may
    /// state the masses only).
    pub fn links_known(&self) -> bool {
        !(self.stiffness.is_empty() && self.damping.is_empty())
    }

    /// Total chain mass `M_c = Σ m_j`.
    pub fn total_mass(&self) -> f64 {
        self.masses.iter().sum()
    }

    /// Check the chain's sizes and values (the ranges in the type's doc), naming the
    /// fields under `prefix` (`chain` gives `chain.stiffness[2]`).
    pub fn check(&self, prefix: &str, c: &mut Checker) {
        let n = self.masses.len();
        if n == 0 && (!self.stiffness.is_empty() || !self.damping.is_empty()) {
            // No mass and no link is a rigid axis (the actuator alone, docs/method.md §1);
            // links without masses are a chain that lost its masses.
            c.fail(format!(
                "{prefix}.masses is empty but {} stiffness and {} damping values are given \
                 (a rigid axis, the actuator alone, has none of either)",
                self.stiffness.len(),
                self.damping.len()
            ));
            return;
        } else if n > ranges::MAX_CHAIN_MASSES {
            c.fail(format!(
                "{prefix}.masses has {n} masses: at most {} are supported",
                ranges::MAX_CHAIN_MASSES
            ));
        }
        if self.stiffness.len() != n || self.damping.len() != n {
            c.fail(format!(
                "{prefix} has {n} masses but {} stiffness and {} damping values (need {n} each)",
                self.stiffness.len(),
                self.damping.len()
            ));
        }
        c.reals(&format!("{prefix}.masses"), &self.masses, ranges::MASS);
        c.reals(
            &format!("{prefix}.stiffness"),
            &self.stiffness,
            ranges::STIFFNESS,
        );
        c.reals(&format!("{prefix}.damping"), &self.damping, ranges::DAMPING);
    }
}

/// What the simulated rig really is, beyond the nominal values the controller knows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorTruth {
    /// `Δm`: true mover mass is `m_mn + Δm` (kg); `m_mn + Δm` must be in `(0, 1e4]` kg.
    pub mass_deviation: f64,
    /// `Δkf`: true force constant is `kf_n + Δkf` (N/A); `kf_n + Δkf` must be in
    /// `(0, 1000]` N/A.
    pub kf_deviation: f64,
    /// Coulomb friction level (N), smoothed over [`ActuatorTruth::coulomb_velocity`];
    /// `[0, 1e4]`.
    pub coulomb: f64,
    /// Velocity (m/s) over which the Coulomb term goes from 0 to its level (tanh);
    /// `(0, 10]`.
    pub coulomb_velocity: f64,
    /// Viscous friction (N·s/m); `[0, 1e4]`.
    pub viscous: f64,
    /// Cogging / ripple force amplitude (N); `[-1e4, 1e4]`.
    pub ripple_amplitude: f64,
    /// Magnet pitch `p` of the cogging force (m); `(0, 1]`.
    pub ripple_pitch: f64,
    /// Phase of the cogging force (rad): `f_ripple = A·sin(2π·x0/p + φ)`; `[-2π, 2π]`.
    pub ripple_phase: f64,
    /// A constant force `c` against the mover (N; an incline's weight, a cable's pull; the
    /// offset of docs/method.md §4.1): `m·a0 = … − c`; `[-1e4, 1e4]`, absent (0) by default.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub offset: f64,
    /// The Coulomb level moving backward (N), where it is not [`ActuatorTruth::coulomb`]
    /// (then the forward level); `[0, 1e4]`, absent: symmetric.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coulomb_neg: Option<f64>,
    /// The viscous coefficient moving backward (N·s/m), where it is not
    /// [`ActuatorTruth::viscous`] (then the forward one); `[0, 1e4]`, absent: symmetric.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub viscous_neg: Option<f64>,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

impl ActuatorTruth {
    /// The Coulomb level and viscous coefficient at velocity `v` (the backward ones for
    /// `v < 0` where given).
    #[inline]
    pub fn friction_at(&self, v: f64) -> (f64, f64) {
        if v < 0.0 {
            (
                self.coulomb_neg.unwrap_or(self.coulomb),
                self.viscous_neg.unwrap_or(self.viscous),
            )
        } else {
            (self.coulomb, self.viscous)
        }
    }

    /// The larger Coulomb level and viscous coefficient of the two directions.
    pub fn friction_max(&self) -> (f64, f64) {
        (
            self.coulomb.max(self.coulomb_neg.unwrap_or(self.coulomb)),
            self.viscous.max(self.viscous_neg.unwrap_or(self.viscous)),
        )
    }
}

/// The simulated rig's own section: what only a simulator has (the true actuator and its
/// unmodelled effects, the current noise, the integration and the noise seed). A real rig's
/// description has none of it ([`RigConfig::simulator`] is `None`).
///
/// In TOML the section keeps the layout every rig file and every recorded `flexlab.rig`
/// has always had — the `[truth]` table and the top-level keys `current_noise_rms`,
/// `substeps` and `seed` — so files written before and after it read alike. All four are
/// given together, or none. The optional `[physics]` table ([`PhysicsConfig`]) belongs to
/// it too: a real rig's description may not have one.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulatorConfig {
    /// The true actuator and its unmodelled effects.
    pub truth: ActuatorTruth,
    /// RMS of the current-measurement noise (A); `[0, current_limit]`.
    pub current_noise_rms: f64,
    /// RK4 sub-steps per sample; `10..=1000`.
    pub substeps: usize,
    /// Seed of the rig's noise generator; `0..=2^63−1` (a TOML integer is a signed 64-bit
    /// one: the configuration travels as TOML).
    pub seed: u64,
    /// Physics the model does not have (docs/method.md §1): the `[physics]` table, `None`
    /// when absent (the rig exactly as it always was).
    pub physics: Option<PhysicsConfig>,
}

/// A rig: chain, actuator, sensors, limits and the pipeline's filter corners — what a lab
/// knows of its rig — and, for a simulated rig, the simulator's own section.
///
/// Every field has a range ([`RigConfig::validate`], stated on each field); unknown keys in
/// a TOML file are refused. Beyond the ranges, on a simulated rig the RK4 sub-step
/// `Ts/substeps` must resolve the fastest dynamics of the chain and the smoothed Coulomb
/// friction, and those the `[physics]` table adds (a bound on `|λ|·Ts/substeps ≤ 2.5`,
/// inside RK4's stability region; docs/method.md §1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RigFile", into = "RigFile")]
pub struct RigConfig {
    /// Human-readable name (`lab`, `sim`, or a file's own): 1 to 64 characters, no
    /// control characters.
    pub name: String,
    /// Sampling period `Ts` (s); `[1e-6, 1]`.
    pub ts: f64,
    /// Nominal force constant `kf_n` (N/A), known to the controller; `(0, 1000]`.
    pub kf_nominal: f64,
    /// Nominal mover mass `m_mn` (kg), known to the controller; `(0, 1e4]`.
    pub mass_nominal: f64,
    /// The chain: its size and masses (nominal on a real rig, true on a simulated one),
    /// stiffness and damping.
    pub chain: ChainParams,
    /// Disturbance-observer corner `g_dist` (rad/s); `(0, π/Ts]`.
    pub g_dist: f64,
    /// Reaction-force-observer corner `g_reac` (rad/s); `(0, π/Ts]`.
    pub g_reac: f64,
    /// Drive's pseudo-differentiator corner `g_f` (rad/s); `(0, π/Ts]`.
    pub g_f: f64,
    /// Current limit (A), symmetric; `(0, 1000]`.
    pub current_limit: f64,
    /// Encoder resolution (m), for the actuator and the auxiliary encoders; `(0, 0.01]`.
    pub encoder_resolution: f64,
    /// Regulation target used by the experiments (m); `[-10, 10]`.
    pub target: f64,
    /// Magnet pitch `p` of the motor's cogging (m), from its data sheet; `(0, 1]`.
    /// Optional: identification needs it (docs/method.md §4); a simulated rig without it
    /// uses its `truth.ripple_pitch`.
    pub magnet_pitch: Option<f64>,
    /// One-σ of `kf_nominal` (N/A) when the force constant is known — from a data sheet or a
    /// separate test — rather than to be identified; `[0, kf_nominal]`. With it, one
    /// actuator run identifies the mass, friction and offset (docs/method.md §4); without
    /// it, the calibration-mass protocol identifies `kf` too.
    pub kf_sigma: Option<f64>,
    /// The friction law the lab knows its axis has, when it knows it; `None`: chosen by a
    /// significance test against the symmetric law (docs/method.md §4.1). Per direction
    /// needs a known force constant (`kf_sigma`): the calibration-mass protocol identifies
    /// symmetric friction.
    pub friction: Option<FrictionLaw>,
    /// The simulator's own section; `None` for a real rig.
    pub simulator: Option<SimulatorConfig>,
}

/// A friction law a rig file may fix (docs/method.md §4.1): Coulomb and viscous friction
/// the same in both directions of motion, or per direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrictionLaw {
    /// One Coulomb level and one viscous coefficient.
    Symmetric,
    /// Coulomb and viscous friction per direction of motion.
    Asymmetric,
}

/// The TOML layout of a rig file (and of the `flexlab.rig` metadata): the simulator's
/// fields flat, each optional, as they always were.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFile {
    name: String,
    ts: f64,
    kf_nominal: f64,
    mass_nominal: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    truth: Option<ActuatorTruth>,
    chain: ChainParams,
    g_dist: f64,
    g_reac: f64,
    g_f: f64,
    current_limit: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    current_noise_rms: Option<f64>,
    encoder_resolution: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    substeps: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    seed: Option<u64>,
    target: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    magnet_pitch: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    kf_sigma: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    friction: Option<FrictionLaw>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    physics: Option<PhysicsConfig>,
}

impl TryFrom<RigFile> for RigConfig {
    type Error = String;

    fn try_from(f: RigFile) -> Result<Self, String> {
        let simulator = match (f.truth, f.current_noise_rms, f.substeps, f.seed) {
            (Some(truth), Some(current_noise_rms), Some(substeps), Some(seed)) => {
                Some(SimulatorConfig {
                    truth,
                    current_noise_rms,
                    substeps,
                    seed,
                    physics: f.physics,
                })
            }
            (None, None, None, None) if f.physics.is_some() => {
                return Err(
                    "the [physics] table describes a simulated rig's physics, but \
                     this rig has no simulator section ([truth], current_noise_rms, substeps, \
                     seed): a real rig's description has no [physics]"
                        .to_string(),
                );
            }
            (None, None, None, None) => None,
            (truth, noise, substeps, seed) => {
                let (mut has, mut lacks) = (Vec::new(), Vec::new());
                for (name, present) in [
                    ("[truth]", truth.is_some()),
                    ("current_noise_rms", noise.is_some()),
                    ("substeps", substeps.is_some()),
                    ("seed", seed.is_some()),
                ] {
                    if present {
                        has.push(name)
                    } else {
                        lacks.push(name)
                    }
                }
                return Err(format!(
                    "the simulator section is incomplete: it has {} but not {} (a simulated \
                     rig gives all four of [truth], current_noise_rms, substeps and seed; a \
                     real rig none)",
                    has.join(", "),
                    lacks.join(", ")
                ));
            }
        };
        Ok(Self {
            name: f.name,
            ts: f.ts,
            kf_nominal: f.kf_nominal,
            mass_nominal: f.mass_nominal,
            chain: f.chain,
            g_dist: f.g_dist,
            g_reac: f.g_reac,
            g_f: f.g_f,
            current_limit: f.current_limit,
            encoder_resolution: f.encoder_resolution,
            target: f.target,
            magnet_pitch: f.magnet_pitch,
            kf_sigma: f.kf_sigma,
            friction: f.friction,
            simulator,
        })
    }
}

impl From<RigConfig> for RigFile {
    fn from(c: RigConfig) -> Self {
        let sim = c.simulator;
        Self {
            name: c.name,
            ts: c.ts,
            kf_nominal: c.kf_nominal,
            mass_nominal: c.mass_nominal,
            truth: sim.as_ref().map(|s| s.truth.clone()),
            chain: c.chain,
            g_dist: c.g_dist,
            g_reac: c.g_reac,
            g_f: c.g_f,
            current_limit: c.current_limit,
            current_noise_rms: sim.as_ref().map(|s| s.current_noise_rms),
            encoder_resolution: c.encoder_resolution,
            substeps: sim.as_ref().map(|s| s.substeps),
            seed: sim.as_ref().map(|s| s.seed),
            target: c.target,
            magnet_pitch: c.magnet_pitch,
            kf_sigma: c.kf_sigma,
            friction: c.friction,
            physics: sim.and_then(|s| s.physics),
        }
    }
}

impl RigConfig {
    /// The `lab` preset (paper Table 2, docs/method.md §1).
    pub fn lab() -> Self {
        let kf_n = 4.3;
        let m_mn = 0.222;
        Self {
            name: "lab".into(),
            ts: 1e-3,
            kf_nominal: kf_n,
            mass_nominal: m_mn,
            simulator: Some(SimulatorConfig {
                truth: ActuatorTruth {
                    mass_deviation: 0.08 * m_mn,
                    kf_deviation: -0.04 * kf_n,
                    coulomb: 0.05,
                    coulomb_velocity: 1e-3,
                    viscous: 0.1,
                    ripple_amplitude: 0.03,
                    ripple_pitch: 0.030,
                    ripple_phase: 0.3,
                    offset: 0.0,
                    coulomb_neg: None,
                    viscous_neg: None,
                },
                current_noise_rms: 2e-3,
                substeps: 10,
                seed: 1,
                physics: None,
            }),
            magnet_pitch: None,
            kf_sigma: None,
            friction: None,
            chain: ChainParams::uniform(3, 0.15, 250.0, 0.2),
            g_dist: 50.0,
            g_reac: 50.0,
            g_f: 20.0,
            current_limit: 2.0,
            encoder_resolution: 1e-6,
            target: 0.015,
        }
    }

    /// The `sim` preset (paper Table 1, docs/method.md §1); friction and ripple scaled down ~8×.
    pub fn sim() -> Self {
        let kf_n = 6.43;
        let m_mn = 0.059;
        Self {
            name: "sim".into(),
            ts: 1e-3,
            kf_nominal: kf_n,
            mass_nominal: m_mn,
            simulator: Some(SimulatorConfig {
                truth: ActuatorTruth {
                    mass_deviation: 0.08 * m_mn,
                    kf_deviation: -0.04 * kf_n,
                    coulomb: 0.05 / 8.0,
                    coulomb_velocity: 1e-3,
                    viscous: 0.1 / 8.0,
                    ripple_amplitude: 0.03 / 8.0,
                    ripple_pitch: 0.030,
                    ripple_phase: 0.3,
                    offset: 0.0,
                    coulomb_neg: None,
                    viscous_neg: None,
                },
                current_noise_rms: 2e-3,
                substeps: 10,
                seed: 1,
                physics: None,
            }),
            magnet_pitch: None,
            kf_sigma: None,
            friction: None,
            chain: ChainParams::uniform(3, 0.019, 30.0, 0.03),
            g_dist: 100.0,
            g_reac: 100.0,
            g_f: 100.0,
            current_limit: 2.0,
            encoder_resolution: 1e-6,
            target: 0.015,
        }
    }

    /// A preset by name.
    pub fn preset(name: &str) -> Result<Self, ConfigError> {
        match name {
            "lab" => Ok(Self::lab()),
            "sim" => Ok(Self::sim()),
            other => Err(ConfigError::UnknownPreset(other.to_string())),
        }
    }

    /// Parse and validate a TOML configuration; `origin` names it in errors (a path).
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|source| ConfigError::Toml {
            origin: origin.to_string(),
            source,
        })?;
        cfg.validate(origin)?;
        Ok(cfg)
    }

    /// The configuration as TOML (exact f64 values: TOML floats round-trip).
    pub fn to_toml(&self) -> String {
        // Serialising a plain struct of numbers and strings cannot fail.
        toml::to_string(self).unwrap_or_default()
    }

    /// A real rig's description as TOML with a comment above every field (its meaning,
    /// unit and range, and where a lab finds the value), the optional fields it does not set
    /// shown commented out: a lab's starting point for `--rig FILE`. The simulator's section
    /// is left out; the text parses back to this rig without it.
    pub fn to_commented_toml(&self) -> String {
        let real = RigConfig {
            simulator: None,
            ..self.clone()
        };
        let plain = real.to_toml();
        let mut out = String::from(
            "# A real rig's description for flexlab (`--rig FILE`): the controller's side of the\n\
             # rig, no simulator. Every value is SI; ranges in brackets.\n",
        );
        let mut section = String::new();
        for line in plain.lines() {
            if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                section = name.to_string();
                if !out.ends_with("\n\n") {
                    out.push('\n');
                }
                if let Some(c) = rig_comment(&section) {
                    out.push_str(&format!("# {c}\n"));
                }
                out.push_str(line);
                out.push('\n');
                continue;
            }
            let key = line.split('=').next().unwrap_or("").trim();
            let path = if section.is_empty() {
                key.to_string()
            } else {
                format!("{section}.{key}")
            };
            if key == "target" && section.is_empty() {
                // The optional fields after the last required one, commented out when absent.
                out.push_str(&commented_optional(&real));
            }
            if let Some(c) = rig_comment(&path) {
                out.push_str(&format!("# {c}\n"));
            }
            out.push_str(line);
            out.push('\n');
        }
        out
    }

    /// True mover mass `m_m = m_mn + Δm` of a simulated rig; on a real rig, whose truth
    /// nobody knows, the nominal `m_mn`.
    pub fn true_mass(&self) -> f64 {
        self.mass_nominal
            + self
                .simulator
                .as_ref()
                .map_or(0.0, |s| s.truth.mass_deviation)
    }

    /// True force constant `kf = kf_n + Δkf` of a simulated rig; on a real rig the nominal
    /// `kf_n`.
    pub fn true_kf(&self) -> f64 {
        self.kf_nominal
            + self
                .simulator
                .as_ref()
                .map_or(0.0, |s| s.truth.kf_deviation)
    }

    /// Whether this describes a simulated rig (it has the simulator's section).
    pub fn is_simulated(&self) -> bool {
        self.simulator.is_some()
    }

    /// The simulator's section, or an error naming it and what needs it (`needs`: "`flexlab
    /// rig`", "the in-process simulation") for a real rig's description.
    pub fn simulator(&self, needs: &str) -> Result<&SimulatorConfig, ConfigError> {
        self.simulator
            .as_ref()
            .ok_or_else(|| ConfigError::NotSimulated {
                name: self.name.clone(),
                needs: needs.to_string(),
            })
    }

    /// The motor's magnet pitch (m): [`RigConfig::magnet_pitch`] when given, else a
    /// simulated rig's `truth.ripple_pitch`; `None` for a real rig that does not state it.
    pub fn pitch(&self) -> Option<f64> {
        self.magnet_pitch
            .or_else(|| self.simulator.as_ref().map(|s| s.truth.ripple_pitch))
    }

    /// Number of chain masses `n`.
    pub fn n(&self) -> usize {
        self.chain.len()
    }

    /// Sampling period in integer nanoseconds (`round(Ts·1e9)`), the unit of every sample
    /// time: `sample time = index · ts_ns`.
    pub fn ts_ns(&self) -> u64 {
        // A validated Ts ≤ 1 s is ≤ 1e9 ns; the cast saturates on anything else.
        (self.ts * 1e9).round() as u64
    }

    /// Check that a run numbering its samples from `start_index` can stamp them all: the
    /// time of the sample after the last one, `(start_index + samples)·ts_ns`, must fit
    /// `u64` nanoseconds. `samples = None` (until stopped) checks the first sample only.
    pub fn check_index_span(&self, start_index: u64, samples: Option<u64>) -> Result<(), String> {
        let ts_ns = self.ts_ns().max(1);
        let largest = u64::MAX / ts_ns;
        let end = start_index.checked_add(samples.unwrap_or(1));
        match end {
            Some(end) if end <= largest => Ok(()),
            _ => Err(format!(
                "start index {start_index}{}: sample times (index × {ts_ns} ns) would not fit \
                 u64 nanoseconds; at Ts = {} s the last sample index must stay below {largest}",
                samples.map_or(String::new(), |n| format!(" with {n} samples")),
                number(self.ts)
            )),
        }
    }

    /// Check every field is finite, in its range (the fields' docs), and that the sizes of
    /// the chain agree; every problem is listed, each naming its field (TOML path), value
    /// and allowed range.
    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        let mut c = Checker::new();
        self.check(&mut c);
        c.finish().map_err(|what| ConfigError::Invalid {
            origin: origin.to_string(),
            what,
        })
    }

    /// [`RigConfig::validate`]'s checks, into `c`.
    pub fn check(&self, c: &mut Checker) {
        if self.name.is_empty()
            || self.name.chars().count() > 64
            || self.name.chars().any(char::is_control)
        {
            c.fail(format!(
                "name = {:?} must be 1 to 64 characters without control characters",
                self.name
            ));
        }
        c.real("ts", self.ts, ranges::TS);
        c.real("kf_nominal", self.kf_nominal, ranges::FORCE_CONSTANT);
        c.real("mass_nominal", self.mass_nominal, ranges::MASS);
        if self.chain.links_known() || self.simulator.is_some() {
            self.chain.check("chain", c);
        } else if !self.chain.is_empty() {
            // A real rig's chain of known masses, links to be identified (none at all: a
            // rigid axis, the actuator alone).
            let masses = ChainParams {
                masses: self.chain.masses.clone(),
                stiffness: self.chain.masses.iter().map(|_| 1.0).collect(),
                damping: self.chain.masses.iter().map(|_| 0.0).collect(),
            };
            masses.check("chain", c);
        }
        let corner = ranges::corner(self.ts);
        c.real("g_dist", self.g_dist, corner);
        c.real("g_reac", self.g_reac, corner);
        c.real("g_f", self.g_f, corner);
        c.real("current_limit", self.current_limit, ranges::CURRENT_LIMIT);
        c.real(
            "encoder_resolution",
            self.encoder_resolution,
            ranges::ENCODER_RESOLUTION,
        );
        c.real("target", self.target, ranges::POSITION);
        if let Some(p) = self.magnet_pitch {
            c.real("magnet_pitch", p, ranges::PITCH);
        }
        if let Some(s) = self.kf_sigma {
            c.real(
                "kf_sigma",
                s,
                crate::validate::Range::closed(0.0, 1e3, "N/A"),
            );
            if s > self.kf_nominal {
                c.fail(format!(
                    "kf_sigma = {s} is larger than kf_nominal = {}",
                    self.kf_nominal
                ));
            }
        }
        if self.friction == Some(FrictionLaw::Asymmetric) && self.kf_sigma.is_none() {
            c.fail(
                "friction = \"asymmetric\" needs a known force constant (kf_sigma): the \
                 calibration-mass protocol (docs/method.md §4) identifies symmetric friction"
                    .to_string(),
            );
        }
        if let Some(sim) = &self.simulator {
            self.check_simulator(sim, c);
            if c.is_clean() {
                self.check_integration(sim, c);
            }
        }
    }

    /// The simulator section's checks.
    fn check_simulator(&self, sim: &SimulatorConfig, c: &mut Checker) {
        let t = &sim.truth;
        if !t.mass_deviation.is_finite() {
            c.fail(format!(
                "truth.mass_deviation = {} must be finite",
                number(t.mass_deviation)
            ));
        } else if self.mass_nominal.is_finite() {
            c.real(
                "true mover mass mass_nominal + truth.mass_deviation",
                self.true_mass(),
                ranges::MASS,
            );
        }
        if !t.kf_deviation.is_finite() {
            c.fail(format!(
                "truth.kf_deviation = {} must be finite",
                number(t.kf_deviation)
            ));
        } else if self.kf_nominal.is_finite() {
            c.real(
                "true force constant kf_nominal + truth.kf_deviation",
                self.true_kf(),
                ranges::FORCE_CONSTANT,
            );
        }
        c.real("truth.coulomb", t.coulomb, ranges::FORCE);
        c.real(
            "truth.coulomb_velocity",
            t.coulomb_velocity,
            ranges::SIGN_VELOCITY,
        );
        c.real("truth.viscous", t.viscous, ranges::VISCOUS);
        c.real("truth.offset", t.offset, ranges::SIGNED_FORCE);
        if let Some(f) = t.coulomb_neg {
            c.real("truth.coulomb_neg", f, ranges::FORCE);
        }
        if let Some(b) = t.viscous_neg {
            c.real("truth.viscous_neg", b, ranges::VISCOUS);
        }
        c.real(
            "truth.ripple_amplitude",
            t.ripple_amplitude,
            ranges::SIGNED_FORCE,
        );
        c.real("truth.ripple_pitch", t.ripple_pitch, ranges::PITCH);
        c.real("truth.ripple_phase", t.ripple_phase, ranges::PHASE);
        let noise_max = if ranges::CURRENT_LIMIT.contains(self.current_limit) {
            self.current_limit
        } else {
            1e3
        };
        c.real(
            "current_noise_rms",
            sim.current_noise_rms,
            crate::validate::Range::closed(0.0, noise_max, "A (up to current_limit)"),
        );
        c.integer(
            "substeps",
            u64::try_from(sim.substeps).unwrap_or(u64::MAX),
            10,
            1000,
            "RK4 sub-steps per sample",
        );
        c.integer("seed", sim.seed, 0, i64::MAX as u64, "");
        if let Some(p) = &sim.physics {
            p.check(c);
        }
    }

    /// The RK4 sub-step must resolve the fastest dynamics. For `λ²·M + λ·D + K` (with the
    /// friction curve's steepest slope as damping on the mover,
    /// [`PhysicsConfig::friction_slope`]: `F_c/v_c`, more with a Stribeck term), every
    /// eigenvalue has `|λ| ≤ max(ρ(M⁻¹D), √ρ(M⁻¹K))`, each spectral radius bounded by its
    /// largest Gershgorin row sum; `|λ|·h ≤ 2.5` keeps `λ·h` inside RK4's stability region.
    ///
    /// With a `[physics]` table (docs/method.md §1, "Physics the model does not have"):
    /// a compliant mount adds the stator's row (`k_s/m_s`, and the friction then damps the
    /// mover *against the stator*, `2·(b_v + slope)` on both rows, plus `b_s` on the
    /// stator's); hardening links count with their tangent stiffness `k_j·(1 + 3h·δ_j²)` at
    /// the deflection `δ_j` twice the largest motor force gives them (a step's dynamic
    /// peak), `k_j·δ_j·(1 + h·δ_j²) = 2·kf·i_max`; the current loop's bandwidth `ω` must be
    /// resolved too
    /// (`|λ| ≥ ω`: the sub-steps sample its `e^{−ω·t}`).
    fn check_integration(&self, sim: &SimulatorConfig, c: &mut Checker) {
        let n = self.chain.len();
        let off = PhysicsConfig::default();
        let phys = sim.physics.as_ref().unwrap_or(&off);
        let masses: Vec<f64> = std::iter::once(self.true_mass())
            .chain(self.chain.masses.iter().copied())
            .collect();
        let max_force = self.true_kf() * self.current_limit;
        let stiffness: Vec<f64> = self
            .chain
            .stiffness
            .iter()
            .map(|&k| k * phys.hardening_factor(phys.deflection(k, 2.0 * max_force)))
            .collect();
        let link = |v: &[f64], j: usize| if j < n { v[j] } else { 0.0 };
        // The direction with the larger friction bounds the step (the same values where
        // the friction is symmetric).
        let (coulomb, viscous) = sim.truth.friction_max();
        let slope = phys.friction_slope(coulomb, sim.truth.coulomb_velocity);
        let mount = phys.mount();
        let (mut rho_k, mut rho_d) = (0.0f64, 0.0f64);
        for (i, &m) in masses.iter().enumerate() {
            let (k_left, b_left) = if i == 0 {
                (0.0, 0.0)
            } else {
                (link(&stiffness, i - 1), link(&self.chain.damping, i - 1))
            };
            let k = 2.0 * (k_left + link(&stiffness, i));
            let mut d = 2.0 * (b_left + link(&self.chain.damping, i));
            if i == 0 {
                d += match mount {
                    None => viscous + slope,
                    Some(_) => 2.0 * (viscous + slope),
                };
            }
            rho_k = rho_k.max(k / m);
            rho_d = rho_d.max(d / m);
        }
        if let Some(s) = mount {
            rho_k = rho_k.max(s.stiffness / s.mass);
            rho_d = rho_d.max((s.damping + 2.0 * (viscous + slope)) / s.mass);
        }
        let lambda = rho_d.max(rho_k.sqrt()).max(phys.fastest_rate());
        let h = self.ts / sim.substeps as f64;
        let reach = lambda * h;
        if reach.is_nan() || reach > 2.5 {
            let need = (lambda * self.ts / 2.5).ceil();
            c.fail(format!(
                "substeps = {} too few for this rig: its fastest dynamics (|λ| up to {} 1/s, \
                 from the chain's k/m, b/m and the Coulomb slope truth.coulomb / \
                 truth.coulomb_velocity{}) need Ts/substeps ≤ 2.5/|λ|, i.e. substeps ≥ {} at \
                 Ts = {} s",
                sim.substeps,
                number(lambda),
                if phys.is_off() {
                    ""
                } else {
                    ", and the [physics] table's Stribeck slope, hardening links, mount \
                     (√(k_s/m_s), b_s/m_s) and current bandwidth"
                },
                number(need),
                number(self.ts)
            ));
        }
    }
}

/// The comment of a rig file's field (dotted path) in [`RigConfig::to_commented_toml`].
fn rig_comment(path: &str) -> Option<&'static str> {
    Some(match path {
        "name" => "Name of the rig: 1 to 64 characters.",
        "ts" => "Sampling period Ts (s) of the real-time target; [1e-6, 1].",
        "kf_nominal" => {
            "Nominal force constant kf_n (N/A): the drive's data sheet; (0, 1000]. The disturbance \
             observer uses it; identification refines it (or keeps it, with kf_sigma)."
        }
        "mass_nominal" => {
            "Nominal mover mass m_mn (kg): the motor's data sheet plus what is bolted to it; \
             (0, 1e4]."
        }
        "g_dist" => "Disturbance-observer corner g_dist (rad/s); (0, pi/Ts].",
        "g_reac" => "Reaction-force-observer corner g_reac (rad/s); (0, pi/Ts].",
        "g_f" => {
            "Corner g_f (rad/s) of the drive's velocity: the pseudo-differentiator the drive (or \
             flexlab, for a log without velocity) applies to the encoder; (0, pi/Ts]."
        }
        "current_limit" => "Current limit (A) of the drive, symmetric; (0, 1000].",
        "encoder_resolution" => {
            "Encoder resolution (m), actuator and auxiliary encoders: the data sheet's count; \
             (0, 0.01]."
        }
        "target" => "Set-point of the regulation experiments (m); [-10, 10].",
        "magnet_pitch" => {
            "Magnet pitch p (m) of the motor's cogging, from its data sheet; (0, 1]. Absent: no \
             cogging terms (a ball screw, a voice coil)."
        }
        "kf_sigma" => {
            "One sigma (N/A) of kf_nominal when the force constant is known (data sheet, separate \
             test); [0, kf_nominal]. Then one actuator run identifies mass, friction and \
             offset; absent: the calibration-mass protocol identifies kf too."
        }
        "friction" => {
            "The friction law, when the lab knows it: \"symmetric\" or \"asymmetric\" (Coulomb \
             and viscous per direction of motion; needs kf_sigma). Absent: chosen by a Wald \
             test at 1 % (flexlab identify --friction overrides either)."
        }
        "chain" => {
            "The chain of masses the actuator drives, joined by springs: as many stiffness and \
             damping values as masses; masses = [] for a rigid axis (the actuator alone)."
        }
        "chain.masses" => "Masses m_1..m_n (kg), weighed; each (0, 1e4].",
        "chain.stiffness" => {
            "Link stiffnesses k_0..k_{n-1} (N/m), actuator to last mass: a first guess \
             (identification fits them); each (0, 1e9]."
        }
        "chain.damping" => "Link dampings b_0..b_{n-1} (N*s/m): a first guess; each [0, 1e6].",
        _ => return None,
    })
}

/// The optional top-level fields `rig` does not set, commented out with an example value.
fn commented_optional(rig: &RigConfig) -> String {
    let mut out = String::new();
    for (key, set, example) in [
        ("magnet_pitch", rig.magnet_pitch.is_some(), "0.03"),
        ("kf_sigma", rig.kf_sigma.is_some(), "0.05"),
        ("friction", rig.friction.is_some(), "\"asymmetric\""),
    ] {
        if !set {
            if let Some(c) = rig_comment(key) {
                out.push_str(&format!("# {c}\n# {key} = {example}\n"));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_round_trip_through_toml_bit_exactly() {
        for cfg in [RigConfig::lab(), RigConfig::sim()] {
            let text = cfg.to_toml();
            let back = RigConfig::from_toml(&text, "test").expect("parse");
            assert_eq!(back, cfg);
            assert_eq!(back.true_mass().to_bits(), cfg.true_mass().to_bits());
        }
    }

    #[test]
    fn invalid_configuration_names_the_field() {
        let mut cfg = RigConfig::lab();
        cfg.chain.stiffness[1] = -3.0;
        let err = RigConfig::from_toml(&cfg.to_toml(), "rig.toml").unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("rig.toml") && msg.contains("chain.stiffness[1]"),
            "{msg}"
        );
        let err = RigConfig::from_toml("ts = [", "broken.toml").unwrap_err();
        assert!(err.to_string().contains("broken.toml"));
    }

    /// Set one field of the lab preset's TOML to `value` (a TOML literal).
    fn lab_with(section: Option<&str>, key: &str, value: &str) -> String {
        let text = RigConfig::lab().to_toml();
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
        assert!(done, "no {key} in {section:?}");
        out
    }

    #[test]
    fn every_preset_and_its_printed_toml_is_accepted() {
        for cfg in [RigConfig::lab(), RigConfig::sim()] {
            cfg.validate("preset").unwrap();
            RigConfig::from_toml(&cfg.to_toml(), "printed").unwrap();
        }
        // A 1-mass and a stiff, non-uniform 4-mass chain still fit.
        let mut cfg = RigConfig::lab();
        cfg.chain = ChainParams::uniform(1, 0.3, 600.0, 0.5);
        cfg.validate("one").unwrap();
        cfg.chain = ChainParams {
            masses: vec![0.12, 0.15, 0.18, 0.1],
            stiffness: vec![300.0, 220.0, 260.0, 180.0],
            damping: vec![0.25, 0.15, 0.2, 0.1],
        };
        cfg.validate("four").unwrap();
    }

    #[test]
    fn each_bad_field_is_refused_with_its_path_value_and_range() {
        let cases: &[(Option<&str>, &str, &str, &str)] = &[
            (None, "ts", "1e12", "ts = 1e12 is outside [1e-6, 1] s"),
            (None, "ts", "1e-12", "ts = 1e-12 is outside [1e-6, 1] s"),
            (None, "ts", "nan", "ts = NaN"),
            (None, "ts", "0.0", "ts = 0"),
            (None, "kf_nominal", "-4.3", "kf_nominal = -4.3"),
            (None, "mass_nominal", "1e5", "mass_nominal = 1e5"),
            (None, "g_dist", "-50.0", "g_dist = -50"),
            (None, "g_reac", "inf", "g_reac = inf"),
            (None, "g_f", "5000.0", "g_f = 5000 is outside (0, 3141.59"),
            (
                None,
                "current_limit",
                "1e300",
                "current_limit = 1e300 is outside (0, 1000] A",
            ),
            (
                None,
                "current_noise_rms",
                "-0.1",
                "current_noise_rms = -0.1",
            ),
            (None, "current_noise_rms", "3.0", "current_noise_rms = 3"),
            (None, "encoder_resolution", "0.0", "encoder_resolution = 0"),
            (
                None,
                "substeps",
                "100000000",
                "substeps = 100000000 is outside 10..=1000",
            ),
            (None, "substeps", "3", "substeps = 3"),
            (None, "target", "nan", "target = NaN"),
            (None, "target", "100.0", "target = 100"),
            (None, "name", "\"\"", "name = \"\""),
            (Some("truth"), "mass_deviation", "-1.0", "true mover mass"),
            (
                Some("truth"),
                "mass_deviation",
                "nan",
                "truth.mass_deviation = NaN",
            ),
            (Some("truth"), "kf_deviation", "-5.0", "true force constant"),
            (Some("truth"), "coulomb", "-0.05", "truth.coulomb = -0.05"),
            (
                Some("truth"),
                "coulomb_velocity",
                "0.0",
                "truth.coulomb_velocity = 0",
            ),
            (Some("truth"), "viscous", "nan", "truth.viscous = NaN"),
            (
                Some("truth"),
                "ripple_amplitude",
                "1e9",
                "truth.ripple_amplitude = 1e9",
            ),
            (
                Some("truth"),
                "ripple_pitch",
                "0.0",
                "truth.ripple_pitch = 0",
            ),
            (
                Some("truth"),
                "ripple_phase",
                "nan",
                "truth.ripple_phase = NaN",
            ),
            (
                Some("truth"),
                "ripple_phase",
                "100.0",
                "truth.ripple_phase = 100",
            ),
            (
                Some("chain"),
                "masses",
                "[0.15, 0.0, 0.15]",
                "chain.masses[1] = 0 is outside (0, 1e4] kg",
            ),
            (
                Some("chain"),
                "stiffness",
                "[250.0, 250.0, nan]",
                "chain.stiffness[2] = NaN",
            ),
            (
                Some("chain"),
                "damping",
                "[0.2, -0.2, 0.2]",
                "chain.damping[1] = -0.2",
            ),
            (Some("chain"), "masses", "[]", "chain.masses is empty"),
            (
                Some("chain"),
                "stiffness",
                "[250.0, 250.0]",
                "chain has 3 masses but 2 stiffness and 3 damping values",
            ),
            // Fine ranges, but RK4 at 10 sub-steps of 1 ms cannot follow this chain.
            (
                Some("chain"),
                "stiffness",
                "[250.0, 1e8, 250.0]",
                "substeps = 10 too few",
            ),
            (
                Some("truth"),
                "coulomb_velocity",
                "1e-9",
                "substeps = 10 too few",
            ),
        ];
        for &(section, key, value, want) in cases {
            let text = lab_with(section, key, value);
            let err = RigConfig::from_toml(&text, "bad.toml")
                .expect_err(&format!("{key} = {value} accepted"))
                .to_string();
            assert!(
                err.contains("bad.toml") && err.contains(want),
                "{key} = {value}: {err}"
            );
        }
    }

    #[test]
    fn every_problem_of_a_file_is_listed() {
        let mut cfg = RigConfig::lab();
        cfg.ts = 1e12;
        cfg.simulator
            .as_mut()
            .expect("simulated")
            .truth
            .ripple_phase = f64::NAN;
        cfg.current_limit = 1e300;
        let err = cfg.validate("rig.toml").unwrap_err().to_string();
        for want in [
            "ts = 1e12",
            "truth.ripple_phase = NaN",
            "current_limit = 1e300",
        ] {
            assert!(err.contains(want), "{err}");
        }
    }

    #[test]
    fn unknown_keys_are_refused_by_name() {
        for (text, key) in [
            (
                format!("bogus = 3\n{}", RigConfig::lab().to_toml()),
                "bogus",
            ),
            (
                lab_with(Some("truth"), "ripple_phase", "0.3\nripple_phse = 0.3"),
                "ripple_phse",
            ),
            (
                lab_with(Some("chain"), "masses", "[0.15, 0.15, 0.15]\nlinks = 3"),
                "links",
            ),
        ] {
            let err = RigConfig::from_toml(&text, "extra.toml")
                .unwrap_err()
                .to_string();
            assert!(
                err.contains("extra.toml") && err.contains(&format!("unknown field `{key}`")),
                "{err}"
            );
        }
    }

    #[test]
    fn a_seed_beyond_toml_integers_is_refused() {
        let mut cfg = RigConfig::lab();
        fn seed(cfg: &mut RigConfig) -> &mut u64 {
            &mut cfg.simulator.as_mut().expect("simulated").seed
        }
        *seed(&mut cfg) = i64::MAX as u64;
        cfg.validate("x").unwrap();
        assert!(RigConfig::from_toml(&cfg.to_toml(), "x").is_ok());
        *seed(&mut cfg) = u64::MAX;
        let err = cfg.validate("x").unwrap_err().to_string();
        assert!(err.contains("seed = 18446744073709551615"), "{err}");
    }

    #[test]
    fn sample_times_of_the_index_span_must_fit_u64_nanoseconds() {
        let cfg = RigConfig::lab();
        assert_eq!(cfg.ts_ns(), 1_000_000);
        let largest = u64::MAX / 1_000_000;
        assert!(cfg.check_index_span(0, None).is_ok());
        assert!(cfg.check_index_span(0, Some(u64::MAX / 2_000_000)).is_ok());
        assert!(cfg.check_index_span(largest - 10, Some(10)).is_ok());
        for (start, n) in [
            (largest - 10, Some(11)),
            (18_500_000_000_000, Some(10)),
            (18_500_000_000_000, None),
            (u64::MAX, None),
            (1, Some(u64::MAX)),
            (1 << 63, Some(1)),
        ] {
            let err = cfg.check_index_span(start, n).unwrap_err();
            assert!(
                err.contains(&start.to_string()) && err.contains(&largest.to_string()),
                "{err}"
            );
        }
    }

    /// What a lab knows of a real rig: no simulator section.
    pub(crate) const REAL_RIG: &str = r#"
name = "bench"
ts = 0.001
kf_nominal = 4.3
mass_nominal = 0.222
g_dist = 50.0
g_reac = 50.0
g_f = 20.0
current_limit = 2.0
encoder_resolution = 1e-6
target = 0.015
magnet_pitch = 0.03

[chain]
masses = [0.15, 0.15, 0.15]
stiffness = [250.0, 250.0, 250.0]
damping = [0.2, 0.2, 0.2]
"#;

    #[test]
    fn a_real_rig_needs_no_simulator_section() {
        let cfg = RigConfig::from_toml(REAL_RIG, "real.toml").expect("a real rig reads");
        assert!(!cfg.is_simulated() && cfg.simulator.is_none());
        assert_eq!(cfg.true_mass(), cfg.mass_nominal, "no truth: the nominal");
        assert_eq!(cfg.true_kf(), cfg.kf_nominal);
        assert_eq!(cfg.pitch(), Some(0.03));
        let err = cfg.simulator("`flexlab rig`").unwrap_err().to_string();
        assert!(
            err.contains("bench") && err.contains("[truth]") && err.contains("`flexlab rig`"),
            "{err}"
        );
        // It prints without the simulator's keys and reads back the same.
        let text = cfg.to_toml();
        assert!(!text.contains("truth") && !text.contains("seed"), "{text}");
        assert_eq!(RigConfig::from_toml(&text, "again").unwrap(), cfg);
        // A simulated rig's pitch is its truth's.
        assert_eq!(RigConfig::lab().pitch(), Some(0.03));
        assert_eq!(RigConfig::lab().magnet_pitch, None);
    }

    #[test]
    fn a_real_rig_may_state_its_chain_masses_only() {
        let text = REAL_RIG
            .replace("stiffness = [250.0, 250.0, 250.0]\n", "")
            .replace("damping = [0.2, 0.2, 0.2]\n", "");
        let cfg = RigConfig::from_toml(&text, "masses.toml").expect("masses only");
        assert_eq!(cfg.n(), 3);
        assert!(!cfg.chain.links_known());
        assert_eq!(RigConfig::from_toml(&cfg.to_toml(), "again").unwrap(), cfg);
        // One of the two is still an error, and so is a simulated rig without links.
        let half = REAL_RIG.replace("damping = [0.2, 0.2, 0.2]\n", "");
        let err = RigConfig::from_toml(&half, "half.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("0 damping values"), "{err}");
        let mut sim = RigConfig::lab();
        sim.chain.stiffness.clear();
        sim.chain.damping.clear();
        assert!(sim.validate("sim").is_err());
    }

    #[test]
    fn a_partial_simulator_section_is_refused_naming_what_lacks() {
        let text = format!("{REAL_RIG}\n").replace("target = 0.015", "target = 0.015\nseed = 3");
        let err = RigConfig::from_toml(&text, "half.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("half.toml")
                && err.contains("has seed but not [truth], current_noise_rms, substeps"),
            "{err}"
        );
        let bad = REAL_RIG.replace("magnet_pitch = 0.03", "magnet_pitch = 0.0");
        let err = RigConfig::from_toml(&bad, "p.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("magnet_pitch = 0"), "{err}");
    }

    /// The `lab` preset with a `[physics]` table of `lines` (TOML `key = value` lines).
    fn lab_with_physics(lines: &str) -> String {
        format!("{}\n[physics]\n{lines}\n", RigConfig::lab().to_toml())
    }

    #[test]
    fn a_physics_table_round_trips_exactly_and_only_on_a_simulated_rig() {
        let text = lab_with_physics(
            "stribeck_force = 0.05\nstribeck_velocity = 0.005\ncurrent_bandwidth = \
             3141.592653589793\ndelay_samples = 2\nspring_hardening = 1e4\nmount_mass = 1.0\n\
             mount_stiffness = 252661.87\nmount_damping = 0.1",
        );
        let cfg = RigConfig::from_toml(&text, "phys.toml").expect("every option");
        let p = cfg.simulator.as_ref().unwrap().physics.clone().unwrap();
        assert_eq!(p.current_bandwidth, Some(std::f64::consts::PI * 1000.0));
        assert_eq!(p.delay(), 2);
        assert_eq!(p.mount().unwrap().damping, 0.1);
        assert!(!p.is_off());
        let back = RigConfig::from_toml(&cfg.to_toml(), "again").unwrap();
        assert_eq!(back, cfg);
        assert_eq!(back.to_toml(), cfg.to_toml());
        // An empty table stays an (empty) table; no table stays none, and prints no key.
        let empty = RigConfig::from_toml(&lab_with_physics(""), "empty").unwrap();
        let p = empty.simulator.as_ref().unwrap().physics.clone();
        assert_eq!(p, Some(PhysicsConfig::default()));
        assert!(p.unwrap().is_off());
        assert_eq!(RigConfig::from_toml(&empty.to_toml(), "e").unwrap(), empty);
        assert!(!RigConfig::lab().to_toml().contains("physics"));
        // On a real rig's description the table is refused, naming why.
        let real = format!("{REAL_RIG}\n[physics]\ndelay_samples = 1\n");
        let err = RigConfig::from_toml(&real, "real.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("real.toml") && err.contains("[physics]") && err.contains("no simulator"),
            "{err}"
        );
    }

    #[test]
    fn each_bad_physics_value_is_refused_naming_its_field_and_range() {
        let cases: &[(&str, &str)] = &[
            (
                "stribeck_force = -0.1\nstribeck_velocity = 0.005",
                "physics.stribeck_force = -0.1 is outside [0, 1e4] N",
            ),
            (
                "stribeck_force = 0.1\nstribeck_velocity = 0.0",
                "physics.stribeck_velocity = 0 is outside (0, 10] m/s",
            ),
            (
                "stribeck_force = 0.1",
                "physics.stribeck_force is given without physics.stribeck_velocity",
            ),
            (
                "stribeck_velocity = 0.1",
                "physics.stribeck_velocity is given without physics.stribeck_force",
            ),
            (
                "current_bandwidth = -5.0",
                "physics.current_bandwidth = -5 is outside (0, 1e7] rad/s",
            ),
            ("current_bandwidth = nan", "physics.current_bandwidth = NaN"),
            (
                "delay_samples = 11",
                "physics.delay_samples = 11 is outside 0..=10 samples",
            ),
            (
                "spring_hardening = -1.0",
                "physics.spring_hardening = -1 is outside [0, 1e8] 1/m²",
            ),
            ("spring_hardening = inf", "physics.spring_hardening = inf"),
            (
                "mount_mass = 0.0\nmount_stiffness = 1e5",
                "physics.mount_mass = 0 is outside (0, 1e4] kg",
            ),
            (
                "mount_mass = 1.0\nmount_stiffness = -1e5",
                "physics.mount_stiffness = -1e5 is outside (0, 1e9] N/m",
            ),
            (
                "mount_mass = 1.0\nmount_stiffness = 1e5\nmount_damping = -2.0",
                "physics.mount_damping = -2 is outside [0, 1e6] N·s/m",
            ),
            (
                "mount_mass = 1.0",
                "physics.mount_mass is given without physics.mount_stiffness",
            ),
            (
                "mount_damping = 1.0",
                "physics.mount_damping is given without physics.mount_mass",
            ),
            // Fine ranges, but 10 sub-steps of 0.1 ms cannot follow them (docs/method.md §1).
            ("current_bandwidth = 1e6", "substeps = 10 too few"),
            (
                "mount_mass = 0.01\nmount_stiffness = 1e8",
                "substeps = 10 too few",
            ),
            (
                "stribeck_force = 10.0\nstribeck_velocity = 1e-6",
                "substeps = 10 too few",
            ),
        ];
        for &(lines, want) in cases {
            let err = RigConfig::from_toml(&lab_with_physics(lines), "bad.toml")
                .expect_err(&format!("{lines} accepted"))
                .to_string();
            assert!(
                err.contains("bad.toml") && err.contains(want),
                "{lines}: {err}"
            );
        }
        // The levels `flexlab sim --physics-study` uses pass at the presets' 10 sub-steps.
        for lines in [
            "current_bandwidth = 628.3185307179587",
            "mount_mass = 1.0\nmount_stiffness = 24674.011002723397\nmount_damping = 6.28",
            "spring_hardening = 1e5",
            "stribeck_force = 0.15\nstribeck_velocity = 0.005",
        ] {
            RigConfig::from_toml(&lab_with_physics(lines), "ok.toml").expect(lines);
        }
    }

    #[test]
    fn a_rig_files_friction_law_reads_back_and_asymmetric_needs_a_known_kf() {
        let mut rig = RigConfig::lab();
        rig.simulator = None;
        rig.kf_sigma = Some(0.01);
        rig.friction = Some(FrictionLaw::Asymmetric);
        let text = rig.to_toml();
        assert!(text.contains("friction = \"asymmetric\""), "{text}");
        assert_eq!(RigConfig::from_toml(&text, "a.toml").expect("reads"), rig);
        let without = text.replace("kf_sigma = 0.01\n", "");
        let err = RigConfig::from_toml(&without, "b.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("b.toml") && err.contains("needs a known force constant (kf_sigma)"),
            "{err}"
        );
        let symmetric = without.replace("\"asymmetric\"", "\"symmetric\"");
        let read = RigConfig::from_toml(&symmetric, "c.toml").expect("symmetric needs no kf");
        assert_eq!(read.friction, Some(FrictionLaw::Symmetric));
        let err = RigConfig::from_toml(&without.replace("\"asymmetric\"", "\"both\""), "d.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("d.toml") && err.contains("both"), "{err}");
    }

    #[test]
    fn unknown_physics_keys_are_refused_by_name() {
        let err = RigConfig::from_toml(&lab_with_physics("delay = 1"), "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("x.toml") && err.contains("unknown field `delay`"),
            "{err}"
        );
    }

    #[test]
    fn the_presets_print_exactly_the_layout_recorded_files_hold() {
        // The `flexlab.rig` metadata of every committed session has this layout: the
        // simulator's fields flat, no new key. Older readers (which refuse unknown keys and
        // need every simulator field) read what this build writes for a simulated rig.
        let text = RigConfig::lab().to_toml();
        for key in ["current_noise_rms = ", "substeps = ", "seed = ", "[truth]"] {
            assert!(text.contains(key), "{key}: {text}");
        }
        assert!(
            !text.contains("magnet_pitch") && !text.contains("simulator"),
            "{text}"
        );
    }

    #[test]
    fn the_commented_rig_file_parses_back_to_the_real_rig() {
        for cfg in [RigConfig::lab(), RigConfig::sim()] {
            let text = cfg.to_commented_toml();
            let back = RigConfig::from_toml(&text, "the commented file").expect("parses");
            let real = RigConfig {
                simulator: None,
                ..cfg.clone()
            };
            assert_eq!(back, real, "{text}");
            // Every field has its comment, the optional ones are shown commented out.
            for key in [
                "ts",
                "kf_nominal",
                "g_f",
                "current_limit",
                "masses",
                "stiffness",
            ] {
                let at = text.find(&format!("\n{key} = ")).expect(key);
                let above = text[..at].lines().last().unwrap_or("");
                assert!(above.starts_with("# "), "{key}: {above}");
            }
            assert!(text.contains("# magnet_pitch = 0.03") && text.contains("# kf_sigma = "));
            assert!(!text.contains("truth") && !text.contains("seed"));
        }
    }
}
