//! The drive's velocity estimate (docs/method.md §2, "Drive velocity"), for sessions that
//! do not carry it.
//!
//! The method takes the actuator's velocity from the drive: the quantised encoder position
//! pseudo-differentiated, `v_k = a_f·v_{k−1} + (1 − a_f)·(x_k − x_{k−1})/Ts` with
//! `a_f = e^{−g_f·Ts}` (`g_f` is the rig's `g_f`), starting from rest (`v_0 = 0`). Every
//! estimator downstream assumes exactly this filter and its half-sample lag (the
//! consistency rule of §2), so a session whose encoder records have no `velocity` gets
//! this one, computed from its positions — the very arithmetic of the simulated rig's
//! drive, so on a simulated session the derived velocity equals the recorded one bit for
//! bit.

use serde::{Deserialize, Serialize};

use crate::filters::PseudoDifferentiator;

/// The drive's velocity from the encoder position: a pure `step()` state machine,
/// allocation-free, time passed in as the sample sequence (docs/method.md §2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VelocityEstimate {
    diff: PseudoDifferentiator,
    g_f: f64,
}

impl VelocityEstimate {
    /// The drive's estimate with corner `g_f` (rad/s) at sampling period `ts` (s), at rest.
    pub fn new(g_f: f64, ts: f64) -> Self {
        Self {
            diff: PseudoDifferentiator::new(g_f, ts),
            g_f,
        }
    }

    /// The velocity (m/s) at the sample whose encoder position is `position` (m); the
    /// first sample after [`VelocityEstimate::new`] or [`VelocityEstimate::restart`] is at
    /// rest (0).
    #[inline]
    pub fn step(&mut self, position: f64) -> f64 {
        self.diff.step(position)
    }

    /// Forget the past: the next sample starts from rest again (after a gap or a restart
    /// of the rig, where the previous position is not the sample before).
    pub fn restart(&mut self) {
        self.diff = PseudoDifferentiator::new(self.g_f, self.diff.ts);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn follows_the_drive_recursion_from_rest() {
        let (g_f, ts): (f64, f64) = (20.0, 1e-3);
        let a = (-g_f * ts).exp();
        let mut est = VelocityEstimate::new(g_f, ts);
        let xs = [0.0, 1e-6, 3e-6, 3e-6, -2e-6, 5e-6];
        let mut v = 0.0;
        let mut prev = xs[0];
        for (k, &x) in xs.iter().enumerate() {
            if k > 0 {
                v = a * v + (1.0 - a) * (x - prev) / ts;
            }
            prev = x;
            assert_eq!(est.step(x).to_bits(), f64::to_bits(v), "sample {k}");
        }
        // A constant velocity is reached asymptotically (unit DC gain).
        let mut est = VelocityEstimate::new(g_f, ts);
        let mut last = 0.0;
        for k in 0..5000 {
            last = est.step(0.01 * k as f64 * ts);
        }
        assert!((last - 0.01).abs() < 1e-12, "{last}");
        // After a restart the next sample is at rest, whatever came before.
        est.restart();
        assert_eq!(est.step(123.0), 0.0);
        assert!(est.step(123.0 + 1e-3) > 0.0);
    }
}
