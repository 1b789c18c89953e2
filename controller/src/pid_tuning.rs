//! A PID tuned on the identified model by a stated rule (docs/method.md §8, "PID baseline
//! tuned by pole placement"), so that the LQR is compared with a PID a lab would run, not
//! with a PID that overshoots.
//!
//! # Rule
//!
//! Below the chain's first mode the actuator and chain move as one rigid body of mass
//! `M = m̂ + Σ m_j`, pushed by `k̂f·u`. The PID of [`crate::pid`] differentiates through the
//! drive's velocity, `v_d = g_f/(s + g_f)·s·x0`, so its closed loop on the rigid body has the
//! characteristic polynomial
//!
//! ```text
//! M·s⁴ + M·g_f·s³ + k̂f·(kp + kd·g_f)·s² + k̂f·(kp·g_f + ki)·s + k̂f·ki·g_f
//! ```
//!
//! The `s³` coefficient is fixed by the drive: the four poles sum to `−g_f` whatever the
//! gains. The three gains place them at `(s + α)³·(s + β)` with `β = g_f − 3α`:
//!
//! ```text
//! ki = M·α³·β / (k̂f·g_f)
//! kp = (M·(α³ + 3α²β)/k̂f − ki) / g_f
//! kd = (M·(3α² + 3αβ)/k̂f − kp) / g_f
//! ```
//!
//! `α = min(g_f/4, ω₁/SEPARATION)`: all four poles at `−g_f/4` (the placement whose slowest
//! pole is fastest, for real poles of a fixed sum), unless the chain's lowest mode `ω₁`
//! (rad/s, undamped, of the identified model) is closer than [`SEPARATION`] times the loop's
//! poles; then the rigid-body model would not hold and `α` is lowered to `ω₁/SEPARATION`.
//! The set-point weight is 0 (I-PD, [`crate::pid`]): the set-point enters through the
//! integrator alone, so the response to a step has the four real poles and only the drive
//! filter's zero at `−g_f`, and no overshoot of the rigid body comes from the law. The rule
//! knows nothing of friction: the pipeline gives the PID the same identified friction and
//! cogging feedforward as the LQR (docs/method.md §8), the integrator removes the rest. It is
//! a baseline a lab would tune, not an optimum.

use crate::error::{positive, ControllerError};
use crate::pid::PidGains;

/// The loop's poles are kept this factor below the chain's lowest mode (rad/s over rad/s).
pub const SEPARATION: f64 = 4.0;

/// What the rule is computed from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidBodyLoop {
    /// Everything that moves with the actuator below the first mode, `m̂ + Σ m_j` (kg).
    pub total_mass: f64,
    /// Force constant `k̂f` (N/A).
    pub kf: f64,
    /// Corner of the drive's velocity filter `g_f` (rad/s).
    pub g_f: f64,
    /// The chain's lowest mode `ω₁` (rad/s); `f64::INFINITY` for a rigid load.
    pub first_mode: f64,
}

/// The tuned gains and where the rule put the poles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidTuning {
    /// The gains.
    pub gains: PidGains,
    /// The triple pole `−α` (rad/s, given positive).
    pub alpha: f64,
    /// The fourth pole `−β = −(g_f − 3α)` (rad/s, given positive).
    pub beta: f64,
}

impl RigidBodyLoop {
    /// The gains of the rule (module docs). Errors on a non-positive or non-finite mass,
    /// force constant or corner, or a first mode that is not positive.
    pub fn tune(&self) -> Result<PidTuning, ControllerError> {
        positive("total_mass", self.total_mass)?;
        positive("kf", self.kf)?;
        positive("g_f", self.g_f)?;
        if self.first_mode.is_nan() || self.first_mode <= 0.0 {
            return Err(ControllerError::Invalid {
                what: "first_mode",
                why: "must be > 0 (f64::INFINITY for a rigid load)",
            });
        }
        let g = self.g_f;
        let alpha = (g / 4.0).min(self.first_mode / SEPARATION);
        let beta = g - 3.0 * alpha;
        let (m, kf) = (self.total_mass, self.kf);
        let ki = m * alpha.powi(3) * beta / (kf * g);
        let kp = (m * (alpha.powi(3) + 3.0 * alpha * alpha * beta) / kf - ki) / g;
        let kd = (m * (3.0 * alpha * alpha + 3.0 * alpha * beta) / kf - kp) / g;
        Ok(PidTuning {
            gains: PidGains {
                kp,
                ki,
                kd,
                setpoint_weight: 0.0,
            },
            alpha,
            beta,
        })
    }

    /// Coefficients `[c4, c3, c2, c1, c0]` of the closed loop's characteristic polynomial
    /// with `gains` (module docs), highest power first.
    pub fn characteristic(&self, gains: &PidGains) -> [f64; 5] {
        let (m, kf, g) = (self.total_mass, self.kf, self.g_f);
        [
            m,
            m * g,
            kf * (gains.kp + gains.kd * g),
            kf * (gains.kp * g + gains.ki),
            kf * gains.ki * g,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lab() -> RigidBodyLoop {
        RigidBodyLoop {
            total_mass: 0.2398 + 3.0 * 0.15,
            kf: 4.128,
            g_f: 20.0,
            first_mode: f64::INFINITY,
        }
    }

    /// Evaluate the polynomial `c` (highest power first) at a real `s`.
    fn eval(c: &[f64; 5], s: f64) -> f64 {
        c.iter().fold(0.0, |acc, &a| acc * s + a)
    }

    #[test]
    fn the_closed_loop_has_its_poles_where_the_rule_puts_them() {
        for first_mode in [f64::INFINITY, 30.0, 8.0] {
            let l = RigidBodyLoop {
                first_mode,
                ..lab()
            };
            let t = l.tune().unwrap();
            let c = l.characteristic(&t.gains);
            // (s + α)³(s + β) expanded by hand, times M.
            let (a, b, m) = (t.alpha, t.beta, l.total_mass);
            let want = [
                m,
                m * (3.0 * a + b),
                m * (3.0 * a * a + 3.0 * a * b),
                m * (a.powi(3) + 3.0 * a * a * b),
                m * a.powi(3) * b,
            ];
            for (got, w) in c.iter().zip(want) {
                assert!((got - w).abs() <= 1e-12 * w.abs(), "{c:?} vs {want:?}");
            }
            // −α is a root (triple: the polynomial and its first two derivatives vanish
            // there, checked on the value), −β a root, and no gain is negative.
            let scale = eval(&c, 0.0).abs().max(1.0);
            assert!(eval(&c, -a).abs() < 1e-9 * scale);
            assert!(eval(&c, -b).abs() < 1e-9 * scale);
            assert!(t.gains.kp >= 0.0 && t.gains.ki >= 0.0 && t.gains.kd >= 0.0);
        }
    }

    #[test]
    fn a_rigid_load_puts_all_four_poles_at_a_quarter_of_the_drive_corner() {
        let t = lab().tune().unwrap();
        assert_eq!(t.alpha, 5.0);
        assert_eq!(t.beta, 5.0);
        // The closed forms for α = β = g/4: ki = M g³/(256 kf), kp = 15 M g²/(256 kf),
        // kd = 81 M g/(256 kf).
        let (m, kf, g) = (lab().total_mass, lab().kf, lab().g_f);
        let close = |x: f64, y: f64| (x - y).abs() <= 1e-12 * y;
        assert!(close(t.gains.ki, m * g.powi(3) / (256.0 * kf)), "{t:?}");
        assert!(close(t.gains.kp, 15.0 * m * g * g / (256.0 * kf)), "{t:?}");
        assert!(close(t.gains.kd, 81.0 * m * g / (256.0 * kf)), "{t:?}");
    }

    #[test]
    fn a_low_first_mode_slows_the_loop_below_it() {
        let t = RigidBodyLoop {
            first_mode: 12.0,
            ..lab()
        }
        .tune()
        .unwrap();
        assert_eq!(t.alpha, 3.0);
        assert_eq!(t.beta, 11.0);
    }

    #[test]
    fn nonsense_is_refused() {
        for bad in [
            RigidBodyLoop {
                total_mass: 0.0,
                ..lab()
            },
            RigidBodyLoop {
                kf: f64::NAN,
                ..lab()
            },
            RigidBodyLoop { g_f: -1.0, ..lab() },
            RigidBodyLoop {
                first_mode: 0.0,
                ..lab()
            },
        ] {
            assert!(bad.tune().is_err(), "{bad:?}");
        }
    }
}
