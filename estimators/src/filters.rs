//! Discrete filters every estimator shares (docs/method.md §2).
//!
//! - [`LowPass`]: `y_k = a·y_{k−1} + (1 − a)·u_k`, `a = exp(−g·Ts)`, initialised `y_{−1} = u_0`.
//! - [`PseudoDifferentiator`]: `v_k = a_f·v_{k−1} + (1 − a_f)·(x_k − x_{k−1})/Ts` (the drive's).
//! - [`FilteredAcceleration`]: `â_k = γ·(v_k − LPF_g(v)_k)` with `γ = (1 − a)/(a·Ts)`, which is
//!   exactly `â_k = a·â_{k−1} + (1 − a)·(v_k − v_{k−1})/Ts`: a constant acceleration is
//!   estimated exactly (DC gain 1), unlike `γ = g`.
//! - [`RegressorPath`]: the path a current-like signal takes so it matches the filtered
//!   acceleration of a drive velocity: half-sample average of the interval values, the
//!   pseudo-differentiator's low-pass, then the observer's low-pass.
//! - `zero_phase` (crate-internal): the forward–backward Butterworth of the offline fits
//!   (docs/method.md §4.1, §6).

use serde::{Deserialize, Serialize};

pub(crate) mod zero_phase;

/// Pole `a = exp(−g·Ts)` of a first-order low-pass with corner `g` (rad/s).
pub fn pole(g: f64, ts: f64) -> f64 {
    (-g * ts).exp()
}

/// Gain `γ = (1 − a)/(a·Ts)` that makes [`FilteredAcceleration`] exact at DC.
pub fn exact_gamma(a: f64, ts: f64) -> f64 {
    (1.0 - a) / (a * ts)
}

/// First-order low-pass `y_k = a·y_{k−1} + (1 − a)·u_k`; the first input initialises it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(from = "LowPassWire", into = "LowPassWire")]
pub struct LowPass {
    /// Pole `a`.
    a: f64,
    /// `1 − a`, once (not logged: derived from `a`).
    b: f64,
    y: f64,
    primed: bool,
}

/// What a [`LowPass`] logs (the derived `1 − a` is recomputed on reading).
#[derive(Serialize, Deserialize)]
struct LowPassWire {
    a: f64,
    y: f64,
    primed: bool,
}

impl From<LowPassWire> for LowPass {
    fn from(w: LowPassWire) -> Self {
        Self {
            a: w.a,
            b: 1.0 - w.a,
            y: w.y,
            primed: w.primed,
        }
    }
}

impl From<LowPass> for LowPassWire {
    fn from(l: LowPass) -> Self {
        Self {
            a: l.a,
            y: l.y,
            primed: l.primed,
        }
    }
}

impl LowPass {
    /// Low-pass with corner `g` (rad/s) at period `ts`.
    pub fn new(g: f64, ts: f64) -> Self {
        Self::with_pole(pole(g, ts))
    }

    /// Low-pass with pole `a` given exactly (as logged).
    pub fn with_pole(a: f64) -> Self {
        Self {
            a,
            b: 1.0 - a,
            y: 0.0,
            primed: false,
        }
    }

    /// The pole `a`.
    pub fn pole(&self) -> f64 {
        self.a
    }

    /// Filter one sample.
    #[inline]
    pub fn step(&mut self, u: f64) -> f64 {
        if !self.primed {
            self.y = u;
            self.primed = true;
        } else {
            self.y = self.a * self.y + self.b * u;
        }
        self.y
    }

    /// Last output.
    pub fn value(&self) -> f64 {
        self.y
    }

    /// Forget the past (the next input initialises the filter again).
    pub fn reset(&mut self) {
        self.primed = false;
        self.y = 0.0;
    }
}

/// Velocity by pseudo-differentiation of a position (paper eq. 31), starting from rest.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PseudoDifferentiator {
    /// Pole `a_f`.
    pub a: f64,
    /// Sampling period.
    pub ts: f64,
    prev: f64,
    v: f64,
    primed: bool,
}

impl PseudoDifferentiator {
    /// Pseudo-differentiator with corner `g_f` (rad/s).
    pub fn new(g_f: f64, ts: f64) -> Self {
        Self {
            a: pole(g_f, ts),
            ts,
            prev: 0.0,
            v: 0.0,
            primed: false,
        }
    }

    /// Differentiate one position sample.
    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        if self.primed {
            self.v = self.a * self.v + (1.0 - self.a) * (x - self.prev) / self.ts;
        }
        self.primed = true;
        self.prev = x;
        self.v
    }
}

/// Filtered acceleration `â = γ·(v − LPF_g(v))` with the exact-DC `γ`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FilteredAcceleration {
    lpf: LowPass,
    /// `γ = (1 − a)/(a·Ts)`.
    pub gamma: f64,
}

impl FilteredAcceleration {
    /// Filtered acceleration with corner `g` (rad/s).
    pub fn new(g: f64, ts: f64) -> Self {
        let lpf = LowPass::new(g, ts);
        Self {
            gamma: exact_gamma(lpf.pole(), ts),
            lpf,
        }
    }

    /// One velocity sample in, acceleration estimate out.
    #[inline]
    pub fn step(&mut self, v: f64) -> f64 {
        self.gamma * (v - self.lpf.step(v))
    }
}

/// The consistent regressor path `T(·)` of docs/method.md §2 for a signal whose sample `k`
/// is its value over `[t_{k−1}, t_k)` (like the measured current): `(u_k + u_{k−1})/2`,
/// then the drive's low-pass `a_f`, then the observer's low-pass `a`.
///
/// For a pure mass under piecewise-constant force `F`, `m·â_k = T(F)_k` holds exactly when
/// `â` is the [`FilteredAcceleration`] of the drive velocity; both start from rest.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RegressorPath {
    a_f: f64,
    a: f64,
    prev: f64,
    p: f64,
    q: f64,
}

impl RegressorPath {
    /// Path for a drive corner `g_f` and observer corner `g` (rad/s).
    pub fn new(g_f: f64, g: f64, ts: f64) -> Self {
        Self {
            a_f: pole(g_f, ts),
            a: pole(g, ts),
            prev: 0.0,
            p: 0.0,
            q: 0.0,
        }
    }

    /// One interval value in, the filtered regressor out.
    #[inline]
    pub fn step(&mut self, u: f64) -> f64 {
        let avg = 0.5 * (u + self.prev);
        self.prev = u;
        self.p = self.a_f * self.p + (1.0 - self.a_f) * avg;
        self.q = self.a * self.q + (1.0 - self.a) * self.p;
        self.q
    }

    /// Filter a whole signal.
    pub fn apply(g_f: f64, g: f64, ts: f64, u: &[f64]) -> Vec<f64> {
        let mut path = Self::new(g_f, g, ts);
        u.iter().map(|&x| path.step(x)).collect()
    }
}

/// The filtered acceleration of a whole drive-velocity signal, started from rest
/// (`â = a·â + (1 − a)·Δv/Ts`, the recursive form of [`FilteredAcceleration`]).
pub fn filtered_acceleration_from_rest(g: f64, ts: f64, v: &[f64]) -> Vec<f64> {
    let a = pole(g, ts);
    let mut acc = 0.0;
    let mut prev = 0.0;
    v.iter()
        .map(|&x| {
            acc = a * acc + (1.0 - a) * (x - prev) / ts;
            prev = x;
            acc
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn low_pass_matches_its_step_response() {
        let (g, ts) = (50.0, 1e-3);
        let mut f = LowPass::new(g, ts);
        f.step(0.0);
        for k in 1..=300 {
            let y = f.step(1.0);
            let want = 1.0 - (-g * ts * k as f64).exp();
            assert!((y - want).abs() < 1e-13, "k={k}: {y} vs {want}");
        }
    }

    #[test]
    fn pseudo_differentiator_of_a_ramp_converges_to_its_slope() {
        let (g, ts, slope) = (20.0, 1e-3, 0.3);
        let mut d = PseudoDifferentiator::new(g, ts);
        d.step(0.0);
        for k in 1..=500 {
            let v = d.step(slope * ts * k as f64);
            let want = slope * (1.0 - (-g * ts * k as f64).exp());
            assert!((v - want).abs() < 1e-12, "k={k}");
        }
    }

    #[test]
    fn filtered_acceleration_is_exact_for_a_constant_acceleration() {
        let (g, ts, acc) = (50.0, 1e-3, 2.5);
        let mut f = FilteredAcceleration::new(g, ts);
        let mut naive = LowPass::new(g, ts);
        let mut last = (0.0, 0.0);
        for k in 0..4000 {
            let v = acc * ts * k as f64;
            let a_hat = f.step(v);
            let a_naive = g * (v - naive.step(v));
            last = (a_hat, a_naive);
        }
        assert!((last.0 - acc).abs() < 1e-9, "exact γ gives {}", last.0);
        // γ = g has the DC gain g·Ts·a/(1 − a) = 0.975 at 50 rad/s (docs/method.md §2).
        let a = pole(g, ts);
        let dc = g * ts * a / (1.0 - a);
        assert!((last.1 / acc - dc).abs() < 1e-9 && (dc - 0.975).abs() < 1e-3);
    }

    #[test]
    fn regressor_path_matches_the_filtered_acceleration_of_a_pure_mass() {
        // Pure mass under piecewise-constant force: exact kinematics, no quantisation.
        let (ts, g_f, g, m) = (1e-3, 20.0, 50.0, 0.3);
        let forces: Vec<f64> = (0..3000)
            .map(|k| (k as f64 * 0.013).sin() + 0.4 * (k as f64 * 0.07).cos())
            .collect();
        // measured[k] = force over [t_{k−1}, t_k); measured[0] = 0.
        let mut x = 0.0;
        let mut v = 0.0;
        let mut measured = vec![0.0];
        let mut pd = PseudoDifferentiator::new(g_f, ts);
        let mut drive = vec![pd.step(0.0)];
        for f in &forces[..forces.len() - 1] {
            let a = f / m;
            x += v * ts + 0.5 * a * ts * ts;
            v += a * ts;
            measured.push(*f);
            drive.push(pd.step(x));
        }
        let acc = filtered_acceleration_from_rest(g, ts, &drive);
        let reg = RegressorPath::apply(g_f, g, ts, &measured);
        for k in 0..acc.len() {
            assert!(
                (m * acc[k] - reg[k]).abs() < 1e-9,
                "k={k}: {} vs {}",
                m * acc[k],
                reg[k]
            );
        }
    }
}
