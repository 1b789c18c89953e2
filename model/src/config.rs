//! Rig configuration: the physical chain, the actuator's nominal and true values, the
//! unmodelled effects, the sensors and the observer corner frequencies
//! (docs/method.md §1, MODEL.md §1 table).
//!
//! A rig is a configuration, not a preset: any `n ≥ 1` chain with per-mass `m_j` and
//! per-link `k_j`, `b_j`. The presets [`RigConfig::lab`] and [`RigConfig::sim`] are two
//! such configurations. A configuration round-trips through TOML with exact `f64` values.

use serde::{Deserialize, Serialize};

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
}

/// The flexible chain: masses `m_1..m_n`, link `j` (`j = 0..n-1`) joins mass `j`
/// (mass 0 is the actuator) to mass `j+1` with stiffness `k_j` and damping `b_j`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChainParams {
    /// `m_1..m_n` in kg.
    pub masses: Vec<f64>,
    /// `k_0..k_{n-1}` in N/m.
    pub stiffness: Vec<f64>,
    /// `b_0..b_{n-1}` in N·s/m.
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

    /// True when the chain has no mass (never valid for a rig).
    pub fn is_empty(&self) -> bool {
        self.masses.is_empty()
    }

    /// Total chain mass `M_c = Σ m_j`.
    pub fn total_mass(&self) -> f64 {
        self.masses.iter().sum()
    }
}

/// What the simulated rig really is, beyond the nominal values the controller knows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActuatorTruth {
    /// `Δm`: true mover mass is `m_mn + Δm` (kg).
    pub mass_deviation: f64,
    /// `Δkf`: true force constant is `kf_n + Δkf` (N/A).
    pub kf_deviation: f64,
    /// Coulomb friction level (N), smoothed over [`ActuatorTruth::coulomb_velocity`].
    pub coulomb: f64,
    /// Velocity (m/s) over which the Coulomb term goes from 0 to its level (tanh).
    pub coulomb_velocity: f64,
    /// Viscous friction (N·s/m).
    pub viscous: f64,
    /// Cogging / ripple force amplitude (N).
    pub ripple_amplitude: f64,
    /// Magnet pitch `p` of the cogging force (m).
    pub ripple_pitch: f64,
    /// Phase of the cogging force (rad): `f_ripple = A·sin(2π·x0/p + φ)`.
    pub ripple_phase: f64,
}

/// A complete rig: chain, actuator, sensors, limits and the pipeline's filter corners.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RigConfig {
    /// Human-readable name (`lab`, `sim`, or a file's own).
    pub name: String,
    /// Sampling period `Ts` (s).
    pub ts: f64,
    /// Nominal force constant `kf_n` (N/A), known to the controller.
    pub kf_nominal: f64,
    /// Nominal mover mass `m_mn` (kg), known to the controller.
    pub mass_nominal: f64,
    /// The true actuator and its unmodelled effects (simulator only).
    pub truth: ActuatorTruth,
    /// The chain (true values on a simulated rig).
    pub chain: ChainParams,
    /// Disturbance-observer corner `g_dist` (rad/s).
    pub g_dist: f64,
    /// Reaction-force-observer corner `g_reac` (rad/s).
    pub g_reac: f64,
    /// Drive's pseudo-differentiator corner `g_f` (rad/s).
    pub g_f: f64,
    /// Current limit (A), symmetric.
    pub current_limit: f64,
    /// RMS of the current-measurement noise (A).
    pub current_noise_rms: f64,
    /// Encoder resolution (m), for the actuator and the auxiliary encoders.
    pub encoder_resolution: f64,
    /// RK4 sub-steps per sample (≥ 10).
    pub substeps: usize,
    /// Seed of the rig's noise generator.
    pub seed: u64,
    /// Regulation target used by the experiments (m).
    pub target: f64,
}

impl RigConfig {
    /// The `lab` preset (paper Table 2, MODEL.md §1).
    pub fn lab() -> Self {
        let kf_n = 4.3;
        let m_mn = 0.222;
        Self {
            name: "lab".into(),
            ts: 1e-3,
            kf_nominal: kf_n,
            mass_nominal: m_mn,
            truth: ActuatorTruth {
                mass_deviation: 0.08 * m_mn,
                kf_deviation: -0.04 * kf_n,
                coulomb: 0.05,
                coulomb_velocity: 1e-3,
                viscous: 0.1,
                ripple_amplitude: 0.03,
                ripple_pitch: 0.030,
                ripple_phase: 0.3,
            },
            chain: ChainParams::uniform(3, 0.15, 250.0, 0.2),
            g_dist: 50.0,
            g_reac: 50.0,
            g_f: 20.0,
            current_limit: 2.0,
            current_noise_rms: 2e-3,
            encoder_resolution: 1e-6,
            substeps: 10,
            seed: 1,
            target: 0.015,
        }
    }

    /// The `sim` preset (paper Table 1, MODEL.md §1); friction and ripple scaled down ~8×.
    pub fn sim() -> Self {
        let kf_n = 6.43;
        let m_mn = 0.059;
        Self {
            name: "sim".into(),
            ts: 1e-3,
            kf_nominal: kf_n,
            mass_nominal: m_mn,
            truth: ActuatorTruth {
                mass_deviation: 0.08 * m_mn,
                kf_deviation: -0.04 * kf_n,
                coulomb: 0.05 / 8.0,
                coulomb_velocity: 1e-3,
                viscous: 0.1 / 8.0,
                ripple_amplitude: 0.03 / 8.0,
                ripple_pitch: 0.030,
                ripple_phase: 0.3,
            },
            chain: ChainParams::uniform(3, 0.019, 30.0, 0.03),
            g_dist: 100.0,
            g_reac: 100.0,
            g_f: 100.0,
            current_limit: 2.0,
            current_noise_rms: 2e-3,
            encoder_resolution: 1e-6,
            substeps: 10,
            seed: 1,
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

    /// True mover mass `m_m = m_mn + Δm`.
    pub fn true_mass(&self) -> f64 {
        self.mass_nominal + self.truth.mass_deviation
    }

    /// True force constant `kf = kf_n + Δkf`.
    pub fn true_kf(&self) -> f64 {
        self.kf_nominal + self.truth.kf_deviation
    }

    /// Number of chain masses `n`.
    pub fn n(&self) -> usize {
        self.chain.len()
    }

    /// Check every field is physically meaningful.
    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        let bad = |what: String| ConfigError::Invalid {
            origin: origin.to_string(),
            what,
        };
        let n = self.chain.masses.len();
        if n == 0 {
            return Err(bad("chain.masses is empty: a rig needs n ≥ 1 masses".into()));
        }
        if self.chain.stiffness.len() != n || self.chain.damping.len() != n {
            return Err(bad(format!(
                "chain has {n} masses but {} stiffness and {} damping values (need {n} each)",
                self.chain.stiffness.len(),
                self.chain.damping.len()
            )));
        }
        let positive = [
            ("ts", self.ts),
            ("kf_nominal", self.kf_nominal),
            ("mass_nominal", self.mass_nominal),
            ("g_dist", self.g_dist),
            ("g_reac", self.g_reac),
            ("g_f", self.g_f),
            ("current_limit", self.current_limit),
            ("encoder_resolution", self.encoder_resolution),
            ("truth.ripple_pitch", self.truth.ripple_pitch),
            ("truth.coulomb_velocity", self.truth.coulomb_velocity),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(format!("{name} = {v} must be finite and > 0")));
            }
        }
        for (j, &m) in self.chain.masses.iter().enumerate() {
            if !(m.is_finite() && m > 0.0) {
                return Err(bad(format!(
                    "chain.masses[{j}] = {m} must be finite and > 0"
                )));
            }
        }
        for (j, &k) in self.chain.stiffness.iter().enumerate() {
            if !(k.is_finite() && k > 0.0) {
                return Err(bad(format!(
                    "chain.stiffness[{j}] = {k} must be finite and > 0"
                )));
            }
        }
        for (j, &b) in self.chain.damping.iter().enumerate() {
            if !(b.is_finite() && b >= 0.0) {
                return Err(bad(format!(
                    "chain.damping[{j}] = {b} must be finite and ≥ 0"
                )));
            }
        }
        let nonneg = [
            ("truth.coulomb", self.truth.coulomb),
            ("truth.viscous", self.truth.viscous),
            ("truth.ripple_amplitude", self.truth.ripple_amplitude.abs()),
            ("current_noise_rms", self.current_noise_rms),
        ];
        for (name, v) in nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(format!("{name} = {v} must be finite and ≥ 0")));
            }
        }
        if !(self.true_mass() > 0.0 && self.true_kf() > 0.0) {
            return Err(bad("true mass and force constant must stay > 0".into()));
        }
        if self.substeps < 10 {
            return Err(bad(format!("substeps = {} must be ≥ 10", self.substeps)));
        }
        if !self.target.is_finite() {
            return Err(bad("target must be finite".into()));
        }
        Ok(())
    }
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
}
