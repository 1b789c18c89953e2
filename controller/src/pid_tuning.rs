//! The PID baseline's pole-placement family on the identified model (docs/method.md §8,
//! "PID baseline tuned on the model"): one parameter `α` from a gentle loop to the fastest
//! the derivative filter allows, chosen by the pipeline's stated optimisation.
//!
//! # Family
//!
//! Below the chain's first mode the actuator and chain move as one rigid body of mass
//! `M = m̂ + Σ m_j`, pushed by `k̂f·u`. The PID of [`crate::pid`] differentiates the encoder
//! through a first-order filter of corner `g_d`, `w = g_d/(s + g_d)·s·x0` (its own filtered
//! difference), so its closed loop on the rigid body has the characteristic polynomial
//!
//! ```text
//! M·s⁴ + M·g_d·s³ + k̂f·(kp + kd·g_d)·s² + k̂f·(kp·g_d + ki)·s + k̂f·ki·g_d
//! ```
//!
//! The `s³` coefficient is fixed by the filter: the four poles sum to `−g_d` whatever the
//! gains. The three gains place them at `(s + α)³·(s + β)` with `β = g_d − 3α`,
//! `0 < α < g_d/3`:
//!
//! ```text
//! ki = M·α³·β / (k̂f·g_d)
//! kp = (M·(α³ + 3α²β)/k̂f − ki) / g_d
//! kd = (M·(3α² + 3αβ)/k̂f − kp) / g_d
//! ```
//!
//! The set-point weight is 0 (I-PD, [`crate::pid`]): the set-point enters through the
//! integrator alone, so a step meets no zero of the law. The family knows nothing of the
//! chain or of friction: the chain is why `α` is chosen by simulating the identified model
//! (the pipeline's `baseline` module), friction is what the identified feedforward and the
//! integrator are for.

use crate::error::{positive, ControllerError};
use crate::pid::PidGains;

/// What the family is computed from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidBodyLoop {
    /// Everything that moves with the actuator below the first mode, `m̂ + Σ m_j` (kg).
    pub total_mass: f64,
    /// Force constant `k̂f` (N/A).
    pub kf: f64,
    /// Corner `g_d` of the law's own derivative filter (rad/s).
    pub derivative_corner: f64,
}

/// The placed gains and where the poles are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidTuning {
    /// The gains (their `derivative_corner` is the loop's `g_d`).
    pub gains: PidGains,
    /// The triple pole `−α` (rad/s, given positive).
    pub alpha: f64,
    /// The fourth pole `−β = −(g_d − 3α)` (rad/s, given positive).
    pub beta: f64,
}

impl RigidBodyLoop {
    /// The largest `α` of the family, exclusive: `g_d/3` (then `β = 0`).
    pub fn alpha_bound(&self) -> f64 {
        self.derivative_corner / 3.0
    }

    /// The gains placing the triple pole at `−α` (module docs). Errors on a non-positive or
    /// non-finite mass, force constant or corner, or `α` outside `(0, g_d/3)`.
    pub fn place(&self, alpha: f64) -> Result<PidTuning, ControllerError> {
        positive("total_mass", self.total_mass)?;
        positive("kf", self.kf)?;
        positive("derivative_corner", self.derivative_corner)?;
        positive("alpha", alpha)?;
        if alpha >= self.alpha_bound() {
            return Err(ControllerError::Invalid {
                what: "alpha",
                why: "must be below a third of the derivative corner",
            });
        }
        let g = self.derivative_corner;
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
                derivative_corner: Some(g),
            },
            alpha,
            beta,
        })
    }

    /// Coefficients `[c4, c3, c2, c1, c0]` of the closed loop's characteristic polynomial
    /// with `gains` (module docs), highest power first.
    pub fn characteristic(&self, gains: &PidGains) -> [f64; 5] {
        let (m, kf, g) = (self.total_mass, self.kf, self.derivative_corner);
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
            derivative_corner: 200.0,
        }
    }

    /// Evaluate the polynomial `c` (highest power first) at a real `s`.
    fn eval(c: &[f64; 5], s: f64) -> f64 {
        c.iter().fold(0.0, |acc, &a| acc * s + a)
    }

    #[test]
    fn the_closed_loop_has_its_poles_where_the_family_puts_them() {
        for alpha in [1.0, 10.0, 50.0, 66.0] {
            let l = lab();
            let t = l.place(alpha).unwrap();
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
            // −α and −β are roots, and no gain is negative.
            // The scale of the terms at `s`: Σ|c_i|·|s|^i.
            let scale = |s: f64| c.iter().fold(0.0, |acc, &x| acc * s.abs() + x.abs());
            assert!(eval(&c, -a).abs() < 1e-12 * scale(a));
            assert!(eval(&c, -b).abs() < 1e-12 * scale(b));
            assert!(t.gains.kp >= 0.0 && t.gains.ki >= 0.0 && t.gains.kd >= 0.0);
            assert_eq!(t.gains.derivative_corner, Some(200.0));
        }
    }

    #[test]
    fn four_equal_poles_have_the_closed_forms() {
        // α = β = g/4: ki = M g³/(256 kf), kp = 15 M g²/(256 kf), kd = 81 M g/(256 kf).
        let l = lab();
        let t = l.place(50.0).unwrap();
        assert_eq!(t.beta, 50.0);
        let (m, kf, g) = (l.total_mass, l.kf, l.derivative_corner);
        let close = |x: f64, y: f64| (x - y).abs() <= 1e-12 * y;
        assert!(close(t.gains.ki, m * g.powi(3) / (256.0 * kf)), "{t:?}");
        assert!(close(t.gains.kp, 15.0 * m * g * g / (256.0 * kf)), "{t:?}");
        assert!(close(t.gains.kd, 81.0 * m * g / (256.0 * kf)), "{t:?}");
    }

    #[test]
    fn nonsense_is_refused() {
        let l = lab();
        for alpha in [0.0, -1.0, f64::NAN, l.alpha_bound(), 1e9] {
            assert!(l.place(alpha).is_err(), "{alpha}");
        }
        for bad in [
            RigidBodyLoop {
                total_mass: 0.0,
                ..lab()
            },
            RigidBodyLoop {
                kf: f64::NAN,
                ..lab()
            },
            RigidBodyLoop {
                derivative_corner: -1.0,
                ..lab()
            },
        ] {
            assert!(bad.place(1.0).is_err(), "{bad:?}");
        }
    }
}
