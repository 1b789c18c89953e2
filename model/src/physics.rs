//! Physics a simulated rig may have that the identification, observer and control model
//! does not (docs/method.md §1, "Physics the model does not have"): the optional
//! `[physics]` table of a rig file. Every option is off when its keys are absent; a rig
//! file without the table simulates exactly (bit for bit) what it always did.
//!
//! ```text
//! Stribeck friction   f_fric = (F_c + F_s·exp(−(v/v_s)²))·tanh(v/v_c) + b_v·v
//! current loop        di/dt = ω·(i_cmd − i)        (solved exactly over each interval)
//! transport delay     i_cmd over [t_k, t_{k+1}) is the command sent at sample k − d
//! hardening links     f_j = k_j·δ_j·(1 + h·δ_j²) + b_j·δ̇_j,  δ_j = x_j − x_{j+1}
//! compliant mount     m_s·a_s = −kf·i + f_fric(v0 − v_s) − f_ripple(x0 − x_s) − k_s·x_s − b_s·v_s
//! ```
//!
//! The simulator (`flexlab-rig`) states each option's equations in full; here are the keys,
//! their ranges ([`PhysicsConfig::check`]) and what the RK4 sub-step bound needs of them.

use serde::{Deserialize, Serialize};

use crate::validate::{ranges, Checker, Range};

/// Largest transport delay of the command, in samples.
pub const MAX_DELAY_SAMPLES: u64 = 10;

/// Range of the Stribeck velocity `v_s`: `(0, 10]` m/s (as the Coulomb smoothing velocity).
pub const STRIBECK_VELOCITY: Range = ranges::SIGN_VELOCITY;
/// Range of the current-loop bandwidth `ω`: `(0, 1e7]` rad/s (the RK4 sub-step must also
/// resolve it: [`PhysicsConfig::fastest_rate`]).
pub const CURRENT_BANDWIDTH: Range = Range::above(0.0, 1e7, "rad/s");
/// Range of the hardening coefficient `h`: `[0, 1e8]` 1/m² (`h·δ² = 1` at δ = 0.1 mm).
pub const SPRING_HARDENING: Range = Range::closed(0.0, 1e8, "1/m²");

/// The `[physics]` table of a simulated rig. Each field is optional; absent means the
/// effect is absent (the rig as docs/method.md §1 describes it).
///
/// * `stribeck_force` `F_s` (N, `[0, 1e4]`) and `stribeck_velocity` `v_s` (m/s, `(0, 10]`),
///   given together: static friction above the Coulomb level, decaying with speed,
///   `f_fric = (F_c + F_s·exp(−(v/v_s)²))·tanh(v/v_c) + b_v·v`. The breakaway force (the
///   friction curve's peak) is about `F_c + F_s` when `v_c ≪ v_s`.
/// * `current_bandwidth` `ω` (rad/s, `(0, 1e7]`): the drive's current loop is a first-order
///   lag, `di/dt = ω·(i_cmd − i)`; the current limit clips the command `i_cmd`, and the
///   current sensor reports the *actual* current's average over the previous interval.
/// * `delay_samples` `d` (`0..=10`): transport delay of the command: the command sent
///   after sample `k` is applied over `[t_{k+d}, t_{k+d+1})` (zero before the first one).
/// * `spring_hardening` `h` (1/m², `[0, 1e8]`): every link's spring force is
///   `k_j·δ·(1 + h·δ²)` (the damping is unchanged).
/// * `mount_mass` `m_s` (kg, `(0, 1e4]`), `mount_stiffness` `k_s` (N/m, `(0, 1e9]`),
///   given together, and `mount_damping` `b_s` (N·s/m, `[0, 1e6]`, absent = 0, only with
///   the other two): the motor's stator (with its guides, magnets and encoder scale) is a
///   mass on a spring and damper to ground; the motor force, the mover's friction and the
///   cogging act between mover and stator. The actuator encoder reads the mover relative
///   to the stator `x0 − x_s` (its scale is on the motor's base); the auxiliary encoders
///   read the chain masses against the ground.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhysicsConfig {
    /// Stribeck (static) friction above the Coulomb level `F_s` (N); `[0, 1e4]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stribeck_force: Option<f64>,
    /// Velocity over which the Stribeck friction decays `v_s` (m/s); `(0, 10]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stribeck_velocity: Option<f64>,
    /// Current-loop bandwidth `ω` (rad/s); `(0, 1e7]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub current_bandwidth: Option<f64>,
    /// Transport delay of the command (samples); `0..=10`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delay_samples: Option<u64>,
    /// Hardening of every link spring `h` (1/m²); `[0, 1e8]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spring_hardening: Option<f64>,
    /// Mass of the compliantly mounted stator `m_s` (kg); `(0, 1e4]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mount_mass: Option<f64>,
    /// Stiffness of the mount to ground `k_s` (N/m); `(0, 1e9]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mount_stiffness: Option<f64>,
    /// Damping of the mount to ground `b_s` (N·s/m); `[0, 1e6]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mount_damping: Option<f64>,
}

/// The Stribeck term of a checked [`PhysicsConfig`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stribeck {
    /// `F_s` (N).
    pub force: f64,
    /// `v_s` (m/s).
    pub velocity: f64,
}

/// The compliant mount of a checked [`PhysicsConfig`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mount {
    /// `m_s` (kg).
    pub mass: f64,
    /// `k_s` (N/m).
    pub stiffness: f64,
    /// `b_s` (N·s/m).
    pub damping: f64,
}

impl PhysicsConfig {
    /// Whether no option is on (the table may still be present, empty).
    pub fn is_off(&self) -> bool {
        self.stribeck().is_none()
            && self.current_bandwidth.is_none()
            && self.delay() == 0
            && self.spring_hardening.is_none()
            && self.mount().is_none()
    }

    /// The Stribeck term, when both its keys are given.
    pub fn stribeck(&self) -> Option<Stribeck> {
        match (self.stribeck_force, self.stribeck_velocity) {
            (Some(force), Some(velocity)) => Some(Stribeck { force, velocity }),
            _ => None,
        }
    }

    /// The command's delay in samples (0 when absent).
    pub fn delay(&self) -> usize {
        self.delay_samples
            .map_or(0, |d| d.min(MAX_DELAY_SAMPLES) as usize)
    }

    /// The mount, when its mass and stiffness are given (damping 0 when absent).
    pub fn mount(&self) -> Option<Mount> {
        match (self.mount_mass, self.mount_stiffness) {
            (Some(mass), Some(stiffness)) => Some(Mount {
                mass,
                stiffness,
                damping: self.mount_damping.unwrap_or(0.0),
            }),
            _ => None,
        }
    }

    /// Check every key against its range (the type's doc) and the keys that go together,
    /// naming each as `physics.<key>`.
    pub fn check(&self, c: &mut Checker) {
        let pair = |c: &mut Checker, a: (&str, bool), b: (&str, bool)| {
            if a.1 != b.1 {
                let (has, lacks) = if a.1 { (a.0, b.0) } else { (b.0, a.0) };
                c.fail(format!(
                    "physics.{has} is given without physics.{lacks}: the two go together"
                ));
            }
        };
        pair(
            c,
            ("stribeck_force", self.stribeck_force.is_some()),
            ("stribeck_velocity", self.stribeck_velocity.is_some()),
        );
        pair(
            c,
            ("mount_mass", self.mount_mass.is_some()),
            ("mount_stiffness", self.mount_stiffness.is_some()),
        );
        if self.mount_damping.is_some() && self.mount_mass.is_none() {
            c.fail(
                "physics.mount_damping is given without physics.mount_mass and \
                 physics.mount_stiffness: it damps the mount they describe",
            );
        }
        if let Some(v) = self.stribeck_force {
            c.real("physics.stribeck_force", v, ranges::FORCE);
        }
        if let Some(v) = self.stribeck_velocity {
            c.real("physics.stribeck_velocity", v, STRIBECK_VELOCITY);
        }
        if let Some(v) = self.current_bandwidth {
            c.real("physics.current_bandwidth", v, CURRENT_BANDWIDTH);
        }
        if let Some(d) = self.delay_samples {
            c.integer("physics.delay_samples", d, 0, MAX_DELAY_SAMPLES, "samples");
        }
        if let Some(v) = self.spring_hardening {
            c.real("physics.spring_hardening", v, SPRING_HARDENING);
        }
        if let Some(v) = self.mount_mass {
            c.real("physics.mount_mass", v, ranges::MASS);
        }
        if let Some(v) = self.mount_stiffness {
            c.real("physics.mount_stiffness", v, ranges::STIFFNESS);
        }
        if let Some(v) = self.mount_damping {
            c.real("physics.mount_damping", v, ranges::DAMPING);
        }
    }

    /// The largest slope `|∂f_fric/∂v|` of the friction curve besides the viscous term:
    /// `F_c/v_c` for smoothed Coulomb friction; with the Stribeck term
    /// `(F_c + F_s)/v_c + F_s·√(2/e)/v_s` (the tanh's slope at the peak level plus the
    /// Gaussian's steepest slope).
    pub fn friction_slope(&self, coulomb: f64, coulomb_velocity: f64) -> f64 {
        match self.stribeck() {
            None => coulomb / coulomb_velocity,
            Some(s) => {
                (coulomb + s.force) / coulomb_velocity
                    + s.force * (2.0 / std::f64::consts::E).sqrt() / s.velocity
            }
        }
    }

    /// The tangent stiffness factor `1 + 3·h·δ²` of a hardening link at deflection `δ`
    /// (1 without hardening).
    pub fn hardening_factor(&self, deflection: f64) -> f64 {
        1.0 + 3.0 * self.spring_hardening.unwrap_or(0.0) * deflection * deflection
    }

    /// The deflection `δ ≥ 0` of a link of stiffness `k` under the force `force ≥ 0`:
    /// the root of `k·δ·(1 + h·δ²) = force` (`force/k` without hardening), by bisection on
    /// `[0, force/k]` (the left side increases with `δ`).
    pub fn deflection(&self, k: f64, force: f64) -> f64 {
        let linear = force / k;
        let h = self.spring_hardening.unwrap_or(0.0);
        if h == 0.0 || !(linear.is_finite() && linear > 0.0) {
            return linear;
        }
        let (mut lo, mut hi) = (0.0, linear);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if k * mid * (1.0 + h * mid * mid) > force {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        0.5 * (lo + hi)
    }

    /// A rate (1/s) the RK4 sub-step must resolve besides the mechanical modes: the current
    /// loop's bandwidth `ω` (the sub-steps sample its exponential `e^{−ω·t}`), 0 without it.
    pub fn fastest_rate(&self) -> f64 {
        self.current_bandwidth.unwrap_or(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hardening_links_deflection_solves_its_cubic() {
        let off = PhysicsConfig::default();
        assert_eq!(off.deflection(250.0, 5.0), 0.02);
        assert_eq!(off.hardening_factor(0.02), 1.0);
        let p = PhysicsConfig {
            spring_hardening: Some(1e5),
            ..PhysicsConfig::default()
        };
        let d = p.deflection(250.0, 5.0);
        // k·δ·(1 + h·δ²) = F, and δ below the linear spring's F/k.
        assert!(
            (250.0 * d * (1.0 + 1e5 * d * d) / 5.0 - 1.0).abs() < 1e-12,
            "{d}"
        );
        assert!(d < 0.02);
        assert!((p.hardening_factor(d) - (1.0 + 3e5 * d * d)).abs() < 1e-12);
    }

    #[test]
    fn the_friction_slope_grows_with_the_stribeck_term() {
        let off = PhysicsConfig::default();
        assert_eq!(off.friction_slope(0.05, 1e-3), 50.0);
        let p = PhysicsConfig {
            stribeck_force: Some(0.05),
            stribeck_velocity: Some(5e-3),
            ..PhysicsConfig::default()
        };
        // Against a numerical derivative of the curve: the bound holds everywhere.
        let f = |v: f64| (0.05 + 0.05 * (-(v / 5e-3) * (v / 5e-3)).exp()) * (v / 1e-3).tanh();
        let steepest = (0..100_000)
            .map(|i| i as f64 * 1e-7)
            .map(|v| (f(v + 1e-9) - f(v)) / 1e-9)
            .fold(0.0f64, |a, s| a.max(s.abs()));
        let bound = p.friction_slope(0.05, 1e-3);
        assert!(
            steepest <= bound && steepest > 0.5 * bound,
            "{steepest} vs {bound}"
        );
    }
}
