//! The actuator as identified: mass, force constant, friction and cogging
//! (docs/method.md §4), and the force model the observers compensate with.
//!
//! ```text
//! m·a0 = kf·i − f_reac − F_c·σ(v) − b_v·v + c_s·sin(2π·x/p) + c_c·cos(2π·x/p)
//! σ(v) = (v/v_s) / √(1 + (v/v_s)²)   (smoothed sign; v_s is part of the model, not identified)
//! ```

use serde::{Deserialize, Serialize};

/// Identified (or nominal) actuator parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActuatorParams {
    /// Mover mass `m` (kg).
    pub mass: f64,
    /// Force constant `kf` (N/A).
    pub kf: f64,
    /// Coulomb friction level `F_c` (N).
    pub coulomb: f64,
    /// Viscous friction `b_v` (N·s/m).
    pub viscous: f64,
    /// Cogging coefficient of `sin(2π·x/p)` (N).
    pub cogging_sin: f64,
    /// Cogging coefficient of `cos(2π·x/p)` (N).
    pub cogging_cos: f64,
    /// Magnet pitch `p` (m), known from the motor's data sheet.
    pub pitch: f64,
    /// Smoothing velocity `v_s` of the Coulomb sign (m/s).
    pub sign_velocity: f64,
    /// Constant force offset `c` (N) the drive supplies besides friction and inertia
    /// (docs/method.md §4.1); absent from the file when zero.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub offset: f64,
    /// Friction per direction of motion, where the identification chose the asymmetric
    /// law (docs/method.md §4.1); it then replaces `coulomb` and `viscous` in the model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub directional: Option<DirectionalFriction>,
}

/// Coulomb and viscous friction per direction of motion (an asymmetric axis,
/// docs/method.md §4.1): `F_c+·σ(v) + b_v+·v` moving forward, `F_c−·σ(v) + b_v−·v` backward.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DirectionalFriction {
    /// Coulomb level moving forward (N).
    pub coulomb_pos: f64,
    /// Coulomb level moving backward (N).
    pub coulomb_neg: f64,
    /// Viscous coefficient moving forward (N·s/m).
    pub viscous_pos: f64,
    /// Viscous coefficient moving backward (N·s/m).
    pub viscous_neg: f64,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

impl ActuatorParams {
    /// Nominal actuator: mass and force constant only, no friction or cogging.
    pub fn nominal(mass: f64, kf: f64, pitch: f64) -> Self {
        Self {
            mass,
            kf,
            coulomb: 0.0,
            viscous: 0.0,
            cogging_sin: 0.0,
            cogging_cos: 0.0,
            pitch,
            sign_velocity: DEFAULT_SIGN_VELOCITY,
            offset: 0.0,
            directional: None,
        }
    }

    /// A simulated rig's true actuator written as identified parameters (ground truth for
    /// tests and design checks): `A·sin(θ + φ) = A·cos φ·sin θ + A·sin φ·cos θ`. A real
    /// rig's description has no truth: its nominal actuator (no friction, no cogging; the
    /// stated magnet pitch, or [`NO_PITCH`] where none is stated and none is needed).
    pub fn from_rig_truth(cfg: &flexlab_model::RigConfig) -> Self {
        let Some(sim) = &cfg.simulator else {
            return Self::nominal(
                cfg.mass_nominal,
                cfg.kf_nominal,
                cfg.magnet_pitch.unwrap_or(NO_PITCH),
            );
        };
        let t = &sim.truth;
        // With per-direction friction, `coulomb` and `viscous` are the means of the two
        // directions, as identification writes them (docs/method.md §4.1).
        let (coulomb, viscous) = match (t.coulomb_neg, t.viscous_neg) {
            (None, None) => (t.coulomb, t.viscous),
            _ => {
                let (c_neg, b_neg) = t.friction_at(-1.0);
                (0.5 * (t.coulomb + c_neg), 0.5 * (t.viscous + b_neg))
            }
        };
        ActuatorParams {
            mass: cfg.true_mass(),
            kf: cfg.true_kf(),
            coulomb,
            viscous,
            cogging_sin: t.ripple_amplitude * t.ripple_phase.cos(),
            cogging_cos: t.ripple_amplitude * t.ripple_phase.sin(),
            pitch: t.ripple_pitch,
            sign_velocity: t.coulomb_velocity,
            offset: t.offset,
            // The rig's per-direction friction, where it has one (docs/method.md §4.1).
            directional: (t.coulomb_neg.is_some() || t.viscous_neg.is_some()).then(|| {
                let (coulomb_neg, viscous_neg) = t.friction_at(-1.0);
                DirectionalFriction {
                    coulomb_pos: t.coulomb,
                    coulomb_neg,
                    viscous_pos: t.viscous,
                    viscous_neg,
                }
            }),
        }
    }

    /// Smoothed sign used for the Coulomb term: the algebraic sigmoid
    /// `s/√(1 + s²)`, `s = v/v_s` (cheaper than `tanh` per sample, same shape).
    #[inline]
    pub fn sign(&self, v: f64) -> f64 {
        smoothed_sign(v, self.sign_velocity)
    }

    /// Friction force `F_c·σ(v) + b_v·v` opposing the motion (N), per direction where
    /// [`ActuatorParams::directional`] is given, plus the offset where it is not zero.
    #[inline]
    pub fn friction(&self, v: f64) -> f64 {
        let f = match &self.directional {
            None => self.coulomb * self.sign(v) + self.viscous * v,
            Some(d) if v >= 0.0 => d.coulomb_pos * self.sign(v) + d.viscous_pos * v,
            Some(d) => d.coulomb_neg * self.sign(v) + d.viscous_neg * v,
        };
        if self.offset == 0.0 {
            f
        } else {
            f + self.offset
        }
    }

    /// Cogging force at position `x` (N).
    #[inline]
    pub fn cogging(&self, x: f64) -> f64 {
        let (sin, cos) = crate::turns::sin_cos_turns(x / self.pitch);
        self.cogging_sin * sin + self.cogging_cos * cos
    }

    /// The identified force on the mover besides `kf·i` and the chain: `−friction + cogging`.
    #[inline]
    pub fn parasitic_force(&self, x: f64, v: f64) -> f64 {
        self.cogging(x) - self.friction(v)
    }
}

/// The smoothed sign `s/√(1 + s²)`, `s = v/v_s`, of the Coulomb term.
#[inline]
pub fn smoothed_sign(v: f64, sign_velocity: f64) -> f64 {
    let s = v / sign_velocity;
    s / (1.0 + s * s).sqrt()
}

/// The pitch (m) of a nominal actuator whose rig states none: any finite value will do,
/// its cogging coefficients are zero.
pub const NO_PITCH: f64 = 1.0;

/// Default Coulomb smoothing velocity (m/s).
pub const DEFAULT_SIGN_VELOCITY: f64 = 2e-3;
