//! PID baseline on the actuator position, current out (docs/method.md §8, Fig. 4):
//!
//! ```text
//! e_k = r − x0_k
//! I_k = I_{k−1} + e_k·Ts            (only if it does not deepen a saturation)
//! u_k = sat(kp·(b·r − x0_k) + ki·I_k − kd·v0_k)
//! ```
//! The derivative acts on a velocity of the actuator (no derivative kick on a set-point
//! step): the drive's velocity `v0` as measured, or, where the gains give a
//! `derivative_corner` `g_d`, the law's own filtered difference of the encoder,
//!
//! ```text
//! w_k = a·w_{k−1} + (1 − a)·(x0_k − x0_{k−1})/Ts,   a = exp(−g_d·Ts),   w_0 = 0
//! ```
//!
//! the drive's velocity filter `g_f` then no longer bounds the loop's speed
//! ([`crate::pid_tuning`]). With an [`InputShaper`] the law follows the shaped set-point
//! `r̃_k` in place of `r` (docs/method.md §8, "Input shapers"); before the first sample the
//! set-point is taken to be where the actuator is. `b` is the set-point weight of the proportional term: `b = 1` is the
//! textbook PID (the hand-set gains); `b = 0` (I-PD) lets the set-point in through the
//! integrator alone, so a step meets no zero of the law and the tuned loop's real poles
//! give no overshoot ([`crate::pid_tuning`]). Anti-windup by conditional integration (clamping): the integral is
//! frozen in a sample where the command with the updated integral would exceed the
//! limit and the error has the same sign as that command.
//!
//! Gains: [`PidGains::sim`] = the paper's `(kp, ki, kd) = (50, 5, 20)` (Table 1, the
//! `sim` preset). [`PidGains::lab`] = `(50, 5, 2)`: on `lab` the drive's velocity is the
//! 20 rad/s pseudo-differentiated encoder, below the first mode, and a large `kd` through
//! that lag leaves a lightly damped closed-loop pole pair, so `kd` is reduced tenfold.

use serde::{Deserialize, Serialize};

use crate::command::Command;
use crate::error::{non_negative, positive, ControllerError};
use crate::shaper::{InputShaper, ShaperDesign};

/// PID gains (A/m, A/(m·s), A·s/m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PidGains {
    /// Proportional gain.
    pub kp: f64,
    /// Integral gain.
    pub ki: f64,
    /// Derivative gain on the measured velocity.
    pub kd: f64,
    /// Set-point weight `b` of the proportional term, `[0, 1]` (module docs); 1 where a
    /// file does not give it (the gains written before it existed).
    #[serde(default = "unit_weight")]
    pub setpoint_weight: f64,
    /// Corner `g_d` (rad/s) of the law's own filtered difference of the encoder the
    /// derivative acts on (module docs); `None`: the drive's measured velocity (the gains
    /// written before it existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub derivative_corner: Option<f64>,
}

fn unit_weight() -> f64 {
    1.0
}

impl PidGains {
    /// The paper's gains for the `sim` preset: `(50, 5, 20)`.
    pub fn sim() -> Self {
        Self {
            kp: 50.0,
            ki: 5.0,
            kd: 20.0,
            setpoint_weight: 1.0,
            derivative_corner: None,
        }
    }

    /// Gains for the `lab` preset: `(50, 5, 2)` (module docs).
    pub fn lab() -> Self {
        Self {
            kp: 50.0,
            ki: 5.0,
            kd: 2.0,
            setpoint_weight: 1.0,
            derivative_corner: None,
        }
    }
}

/// The PID law with its integrator state.
#[derive(Debug, Clone, PartialEq)]
pub struct Pid {
    gains: PidGains,
    limit: f64,
    ts: f64,
    integral: f64,
    /// `a = exp(−g_d·Ts)` of the own derivative filter, `None`: the drive's velocity.
    derivative_pole: Option<f64>,
    /// `(x0_{k−1}, w_{k−1})` of the own derivative filter; `None` before the first sample.
    derivative: Option<(f64, f64)>,
    shaper: Option<InputShaper>,
}

impl Pid {
    /// A PID with non-negative finite gains, a current limit (A) and period `ts` (s).
    pub fn new(gains: PidGains, current_limit: f64, ts: f64) -> Result<Self, ControllerError> {
        non_negative("kp", gains.kp)?;
        non_negative("ki", gains.ki)?;
        non_negative("kd", gains.kd)?;
        if !(0.0..=1.0).contains(&gains.setpoint_weight) {
            return Err(ControllerError::Invalid {
                what: "setpoint_weight",
                why: "must be in [0, 1]",
            });
        }
        positive("current_limit", current_limit)?;
        positive("ts", ts)?;
        let derivative_pole = match gains.derivative_corner {
            Some(g) => {
                positive("derivative_corner", g)?;
                Some((-g * ts).exp())
            }
            None => None,
        };
        Ok(Self {
            gains,
            limit: current_limit,
            ts,
            integral: 0.0,
            derivative_pole,
            derivative: None,
            shaper: None,
        })
    }

    /// The same law following the set-point through the shaper `design` (module docs);
    /// refused if the design is not one ([`ShaperDesign::check`]).
    pub fn with_shaper(mut self, design: ShaperDesign) -> Result<Self, ControllerError> {
        design.check(self.ts)?;
        self.shaper = Some(InputShaper::new(design, 0.0));
        Ok(self)
    }

    /// The set-point shaper's design, if the law has one.
    pub fn shaper(&self) -> Option<&ShaperDesign> {
        self.shaper.as_ref().map(InputShaper::design)
    }

    /// Current limit (A).
    pub fn limit(&self) -> f64 {
        self.limit
    }

    /// Sampling period (s).
    pub fn ts(&self) -> f64 {
        self.ts
    }

    /// The gains.
    pub fn gains(&self) -> PidGains {
        self.gains
    }

    /// The integrator state `I_k = Σ e·Ts` (m·s).
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// Back to rest: the integrator cleared, the derivative filter and the shaper as before
    /// the first sample.
    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.derivative = None;
        if let Some(s) = &mut self.shaper {
            s.reset();
        }
    }

    /// One sample (module docs). Errors, leaving the integrator unchanged, on a
    /// non-finite input.
    pub fn try_step(
        &mut self,
        position: f64,
        velocity: f64,
        target: f64,
    ) -> Result<Command, ControllerError> {
        if !(position.is_finite() && velocity.is_finite() && target.is_finite()) {
            return Err(ControllerError::Invalid {
                what: "PID input",
                why: "position, velocity and target must be finite",
            });
        }
        let PidGains {
            kp,
            ki,
            kd,
            setpoint_weight: b,
            ..
        } = self.gains;
        let velocity = match self.derivative_pole {
            None => velocity,
            Some(a) => {
                let w = match self.derivative {
                    None => 0.0,
                    Some((last, w)) => a * w + (1.0 - a) * ((position - last) / self.ts),
                };
                self.derivative = Some((position, w));
                w
            }
        };
        let target = match &mut self.shaper {
            None => target,
            Some(s) => {
                if !s.started() {
                    s.start_at(position);
                }
                s.step(target)
            }
        };
        let e = target - position;
        // b·r is r itself for b = 1 (bit for bit): the textbook law's arithmetic.
        let pd = kp * (b * target - position) - kd * velocity;
        let candidate = self.integral + e * self.ts;
        let u_candidate = pd + ki * candidate;
        let winds_up = u_candidate.abs() > self.limit && e * u_candidate > 0.0;
        if !winds_up {
            self.integral = candidate;
        }
        Ok(Command::saturate(pd + ki * self.integral, self.limit))
    }

    /// [`try_step`](Self::try_step), fail-safe: zero current on a non-finite input.
    pub fn step(&mut self, position: f64, velocity: f64, target: f64) -> Command {
        self.try_step(position, velocity, target)
            .unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Unit double integrator `ẍ = u + d` under ZOH at `ts` with exact velocity
    /// measurement; returns the trajectory of `x` and the final integral.
    fn simulate(gains: PidGains, ts: f64, t_end: f64, r: f64, d: f64) -> (Vec<f64>, f64) {
        let mut pid = Pid::new(gains, 1e9, ts).unwrap();
        let (mut x, mut v) = (0.0, 0.0);
        let mut xs = Vec::new();
        for _ in 0..(t_end / ts).round() as usize {
            let u = pid.step(x, v, r).current + d;
            x += v * ts + 0.5 * u * ts * ts;
            v += u * ts;
            xs.push(x);
        }
        (xs, pid.integral())
    }

    /// Closed form of `ẍ + kd ẋ + kp x = kp r` from rest (underdamped).
    fn second_order(kp: f64, kd: f64, r: f64, t: f64) -> f64 {
        let w = kp.sqrt();
        let z = kd / (2.0 * w);
        let wd = w * (1.0 - z * z).sqrt();
        r * (1.0 - (-z * w * t).exp() * ((wd * t).cos() + z * w / wd * (wd * t).sin()))
    }

    #[test]
    fn pd_on_a_double_integrator_matches_the_closed_form_to_order_ts() {
        let g = PidGains {
            kp: 100.0,
            ki: 0.0,
            kd: 10.0,
            setpoint_weight: 1.0,
            derivative_corner: None,
        }; // ω = 10 rad/s, ζ = 0.5
        let err = |ts: f64| {
            let (xs, _) = simulate(g, ts, 2.0, 1.0, 0.0);
            xs.iter()
                .enumerate()
                .map(|(k, x)| (x - second_order(100.0, 10.0, 1.0, (k + 1) as f64 * ts)).abs())
                .fold(0.0, f64::max)
        };
        let (e3, e4) = (err(1e-3), err(1e-4));
        println!("PID vs closed form: Ts=1e-3 {e3:.2e}, 1e-4 {e4:.2e}");
        assert!(e3 < 2e-2 && e4 < 2e-3, "{e3} {e4}");
        assert!(e4 < e3 / 5.0);
    }

    #[test]
    fn integral_action_cancels_a_constant_disturbance() {
        // Steady state: e = v = 0 and ki·I + d = 0, so I = −d/ki.
        let g = PidGains {
            kp: 100.0,
            ki: 50.0,
            kd: 10.0,
            setpoint_weight: 1.0,
            derivative_corner: None,
        };
        let (xs, integral) = simulate(g, 1e-3, 30.0, 0.5, 3.0);
        let x_end = xs.last().copied().unwrap_or(f64::NAN);
        assert!((x_end - 0.5).abs() < 1e-6, "{x_end}");
        assert!((integral + 3.0 / 50.0).abs() < 1e-6, "{integral}");
    }

    #[test]
    fn without_set_point_weight_a_step_enters_through_the_integrator_only() {
        // b = 0: at the first sample after a step (x = v = 0) the command is ki·e·Ts alone;
        // b = 1 adds kp·e. Both settle at the target (integral action).
        let g = PidGains {
            kp: 100.0,
            ki: 50.0,
            kd: 10.0,
            setpoint_weight: 0.0,
            derivative_corner: None,
        };
        let mut pid = Pid::new(g, 1e9, 1e-3).unwrap();
        let c = pid.step(0.0, 0.0, 0.5);
        assert_eq!(c.current, 50.0 * (0.5 * 1e-3));
        let (xs, _) = simulate(g, 1e-3, 30.0, 0.5, 0.0);
        assert!((xs.last().copied().unwrap_or(f64::NAN) - 0.5).abs() < 1e-6);
        for bad in [-0.1, 1.5, f64::NAN] {
            let g = PidGains {
                setpoint_weight: bad,
                ..g
            };
            assert!(Pid::new(g, 2.0, 1e-3).is_err(), "{bad}");
        }
    }

    #[test]
    fn integral_does_not_grow_while_saturated() {
        let mut pid = Pid::new(PidGains::sim(), 2.0, 1e-3).unwrap();
        // Unsaturated: the integral is exactly Σ e·Ts.
        for _ in 0..10 {
            let c = pid.step(0.0, 0.0, 0.01);
            assert!(!c.saturated);
        }
        assert!((pid.integral() - 10.0 * 0.01 * 1e-3).abs() < 1e-18);
        // A 1 m step saturates (kp·e = 50 A): the integral is frozen.
        let frozen = pid.integral();
        for _ in 0..1000 {
            let c = pid.step(0.0, 0.0, 1.0);
            assert_eq!(
                c,
                Command {
                    current: 2.0,
                    saturated: true
                }
            );
        }
        assert_eq!(pid.integral(), frozen);
        // Saturated but the error opposes the command (moving fast towards the target):
        // integrating unwinds, so it is allowed.
        let before = pid.integral();
        let c = pid.step(0.9, 0.5, 1.0); // e = +0.1, u = 5 − 10 + … < −2
        assert!(c.saturated && c.current == -2.0);
        assert!((pid.integral() - (before + 0.1 * 1e-3)).abs() < 1e-18);
        // Derivative on the measured velocity only: no kick from the target.
        pid.reset();
        let c = pid.step(0.0, 0.05, 0.0);
        assert!((c.current - (-20.0 * 0.05)).abs() < 1e-15);
        assert_eq!(pid.step(f64::NAN, 0.0, 0.0), Command::default());
        assert!(Pid::new(PidGains::lab(), 2.0, 0.0).is_err());
        assert_eq!(PidGains::lab().kd, 2.0);
    }

    #[test]
    fn the_own_derivative_is_the_filtered_difference_of_the_encoder() {
        // On a ramp x_k = c·k·Ts the filter gives w_k = c·(1 − a^k), a = exp(−g_d·Ts), and
        // the drive's velocity input is ignored; kd alone makes the command −kd·w_k.
        let (ts, g, c) = (1e-3, 200.0, 0.05);
        let gains = PidGains {
            kp: 0.0,
            ki: 0.0,
            kd: 3.0,
            setpoint_weight: 0.0,
            derivative_corner: Some(g),
        };
        let mut pid = Pid::new(gains, 1e9, ts).unwrap();
        let a = (-g * ts).exp();
        for k in 0..400 {
            let x = c * k as f64 * ts;
            let u = pid.step(x, 1e6, 0.0).current;
            let want = -3.0 * c * (1.0 - a.powi(k));
            assert!((u - want).abs() <= 1e-12, "k {k}: {u} vs {want}");
        }
        // Reset: the filter starts again from the next position, with w = 0.
        pid.reset();
        assert_eq!(pid.step(0.7, 0.0, 0.0).current, 0.0);
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let g = PidGains {
                derivative_corner: Some(bad),
                ..gains
            };
            assert!(Pid::new(g, 2.0, ts).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_shaped_law_follows_the_staircase_from_where_the_actuator_starts() {
        use crate::shaper::{Mode, ShaperKind};
        // P only (b = 1): u = kp·(r̃ − x). The actuator rests at 0.2 when the law starts,
        // so the set-points before the start are 0.2, and a step to 1 comes as two halves.
        let gains = PidGains {
            kp: 10.0,
            ki: 0.0,
            kd: 0.0,
            setpoint_weight: 1.0,
            derivative_corner: None,
        };
        let design = ShaperDesign {
            kind: ShaperKind::Zv,
            modes: vec![Mode {
                omega_n: 1.0,
                zeta: 0.0,
            }],
            amplitudes: vec![0.5, 0.5],
            delays: vec![0, 2],
        };
        let mut pid = Pid::new(gains, 1e9, 1e-3)
            .unwrap()
            .with_shaper(design.clone())
            .unwrap();
        assert_eq!(pid.shaper(), Some(&design));
        let u: Vec<f64> = (0..4).map(|_| pid.step(0.2, 0.0, 1.0).current).collect();
        let r = [0.6, 0.6, 1.0, 1.0];
        for (got, r) in u.iter().zip(r) {
            assert!((got - 10.0 * (r - 0.2)).abs() < 1e-12, "{u:?}");
        }
        // A design that is no shaper is refused.
        for bad in [
            ShaperDesign {
                amplitudes: vec![0.5, 0.6],
                ..design.clone()
            },
            ShaperDesign {
                delays: vec![0, 0],
                ..design.clone()
            },
            ShaperDesign {
                amplitudes: vec![f64::NAN, 1.0],
                ..design.clone()
            },
            ShaperDesign {
                delays: vec![0, 20_000_000],
                ..design.clone()
            },
            ShaperDesign {
                amplitudes: vec![],
                delays: vec![],
                ..design.clone()
            },
        ] {
            assert!(
                Pid::new(gains, 2.0, 1e-3)
                    .unwrap()
                    .with_shaper(bad.clone())
                    .is_err(),
                "{bad:?}"
            );
        }
    }
}
