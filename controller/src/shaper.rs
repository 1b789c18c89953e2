//! Zero-vibration input shapers on the set-point (docs/method.md §8, "Input shapers").
//!
//! A lightly damped mode `ω_n`, `ζ` (damped frequency `ω_d = ω_n·√(1 − ζ²)`, half period
//! `T_d/2 = π/ω_d`) answers a set-point step with a decaying oscillation. Splitting the step
//! into impulses whose oscillations cancel leaves none, at the cost of a delay:
//!
//! - **ZV**: amplitudes `[1, K]/(1 + K)` at `[0, T_d/2]`, `K = exp(−ζπ/√(1 − ζ²))`: no
//!   residual vibration at the design mode, a delay of half a period.
//! - **ZVD**: amplitudes `[1, 2K, K²]/(1 + K)²` at `[0, T_d/2, T_d]`: also zero derivative
//!   of the residual vibration with respect to the frequency, so a modelling error of the
//!   mode costs far less, at a delay of a full period.
//!
//! A loop with several lightly damped modes gets one shaper per mode, convolved
//! ([`ShaperDesign::for_modes`]): the impulse trains' times add and their amplitudes
//! multiply, so the product cancels every design mode, at the sum of the delays.
//!
//! The modes come from the identified model's eigenvalues; the impulse times are rounded to
//! whole samples (the shaper runs once per sample; the rounding is at most `Ts/2`, 0.25 %
//! of the `lab` rig's 4.5 Hz half period at 1 kHz), impulses that fall on one sample added.

use flexlab_model::{discrete_eigenvalues, LinalgError};

use crate::error::ControllerError;
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

/// Most impulses a shaper may have: a ZVD on one mode has 3, on `m` modes up to `3^m`
/// (four modes: 81). The bound keeps the per-sample sum short.
pub const MAX_IMPULSES: usize = 256;

/// Latest last impulse a shaper may have (s): ten seconds of delay is no set-point filter.
pub const MAX_SHAPER_TIME: f64 = 10.0;

/// One lightly damped mode of a continuous system.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Mode {
    /// Natural frequency `ω_n = |λ|` (rad/s).
    pub omega_n: f64,
    /// Damping ratio `ζ = −Re λ / |λ|`.
    pub zeta: f64,
}

impl Mode {
    /// The mode of the continuous eigenvalue `re + j·im` (`im ≠ 0`).
    pub fn from_eigenvalue(re: f64, im: f64) -> Self {
        let omega_n = re.hypot(im);
        Self {
            omega_n,
            zeta: -re / omega_n,
        }
    }

    /// Damped frequency `ω_d = ω_n·√(1 − ζ²)` (rad/s).
    pub fn omega_d(&self) -> f64 {
        self.omega_n * (1.0 - self.zeta * self.zeta).max(0.0).sqrt()
    }
}

/// The oscillatory modes of the continuous system matrix `a`, lowest natural frequency
/// first: one per complex pair (the eigenvalue with `Im λ > 0`), real eigenvalues (the
/// rigid-body and friction poles) left out.
pub fn oscillatory_modes(a: &DMatrix<f64>) -> Result<Vec<Mode>, LinalgError> {
    let mut modes: Vec<Mode> = discrete_eigenvalues(a)?
        .into_iter()
        .filter(|l| l.im > 1e-9 * l.norm().max(1.0))
        .map(|l| Mode::from_eigenvalue(l.re, l.im))
        .filter(|m| m.zeta < 1.0)
        .collect();
    modes.sort_by(|x, y| x.omega_n.total_cmp(&y.omega_n));
    Ok(modes)
}

/// The lowest oscillatory mode of `a` ([`oscillatory_modes`]), if it has one.
pub fn lowest_mode(a: &DMatrix<f64>) -> Result<Option<Mode>, LinalgError> {
    Ok(oscillatory_modes(a)?.first().copied())
}

/// Which shaper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ShaperKind {
    /// Zero vibration: two impulses over half a period.
    Zv,
    /// Zero vibration and derivative: three impulses over a period.
    Zvd,
}

/// A shaper's impulses: amplitudes (summing to 1) and delays in samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShaperDesign {
    /// Which shaper.
    pub kind: ShaperKind,
    /// The modes it was designed for, one convolved shaper each (`mode`, a single table, in
    /// files written when a shaper had one mode).
    #[serde(alias = "mode", deserialize_with = "one_or_more_modes")]
    pub modes: Vec<Mode>,
    /// Impulse amplitudes, summing to 1.
    pub amplitudes: Vec<f64>,
    /// Impulse delays (samples), increasing from 0.
    pub delays: Vec<usize>,
}

/// A `modes` value: one mode (a table, as files with one design mode have it) or a list.
fn one_or_more_modes<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<Mode>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum OneOrMore {
        One(Mode),
        More(Vec<Mode>),
    }
    Ok(match OneOrMore::deserialize(d)? {
        OneOrMore::One(m) => vec![m],
        OneOrMore::More(v) => v,
    })
}

/// The impulses (amplitudes, times in samples, not rounded) of the `kind` shaper of one
/// `mode` at the sampling period `ts` (s).
fn impulses(kind: ShaperKind, mode: Mode, ts: f64) -> Vec<(f64, f64)> {
    let z = mode.zeta.clamp(0.0, 0.999);
    let k = (-z * std::f64::consts::PI / (1.0 - z * z).sqrt()).exp();
    let half = std::f64::consts::PI / mode.omega_d() / ts;
    match kind {
        ShaperKind::Zv => vec![(1.0 / (1.0 + k), 0.0), (k / (1.0 + k), half)],
        ShaperKind::Zvd => {
            let d = (1.0 + k) * (1.0 + k);
            vec![(1.0 / d, 0.0), (2.0 * k / d, half), (k * k / d, 2.0 * half)]
        }
    }
}

impl ShaperDesign {
    /// The `kind` shaper for `mode` at the sampling period `ts` (s).
    pub fn new(kind: ShaperKind, mode: Mode, ts: f64) -> Self {
        Self::for_modes(kind, &[mode], ts)
    }

    /// The convolution of one `kind` shaper per mode of `modes` at the sampling period `ts`
    /// (s): amplitudes multiplied, times added, then rounded to whole samples once, the
    /// impulses on one sample added (module docs). No modes: the identity (one impulse).
    pub fn for_modes(kind: ShaperKind, modes: &[Mode], ts: f64) -> Self {
        let mut train = vec![(1.0, 0.0)];
        for &mode in modes {
            let one = impulses(kind, mode, ts);
            train = train
                .iter()
                .flat_map(|&(a, t)| one.iter().map(move |&(b, u)| (a * b, t + u)))
                .collect();
        }
        let mut rounded: Vec<(usize, f64)> = train
            .into_iter()
            .map(|(a, t)| (t.round() as usize, a))
            .collect();
        rounded.sort_by_key(|&(d, _)| d);
        let mut amplitudes: Vec<f64> = Vec::with_capacity(rounded.len());
        let mut delays: Vec<usize> = Vec::with_capacity(rounded.len());
        for (d, a) in rounded {
            match delays.last() {
                Some(&last) if last == d => {
                    if let Some(sum) = amplitudes.last_mut() {
                        *sum += a;
                    }
                }
                _ => {
                    delays.push(d);
                    amplitudes.push(a);
                }
            }
        }
        Self {
            kind,
            modes: modes.to_vec(),
            amplitudes,
            delays,
        }
    }

    /// Whether the impulses make a shaper one can run at `ts` (s): 1 to [`MAX_IMPULSES`]
    /// finite, non-negative amplitudes summing to 1 (within 1e-9), delays strictly
    /// increasing from 0, the last within [`MAX_SHAPER_TIME`]. A design read from a file or
    /// a log is held to this before it runs.
    pub fn check(&self, ts: f64) -> Result<(), ControllerError> {
        let bad = |why: &'static str| {
            Err(ControllerError::Invalid {
                what: "input shaper",
                why,
            })
        };
        let n = self.amplitudes.len();
        if n == 0 || n > MAX_IMPULSES || self.delays.len() != n {
            return bad("needs 1 to 256 impulses, as many delays as amplitudes");
        }
        if self.amplitudes.iter().any(|a| !a.is_finite() || *a < 0.0) {
            return bad("amplitudes must be finite and ≥ 0");
        }
        if (self.amplitudes.iter().sum::<f64>() - 1.0).abs() > 1e-9 {
            return bad("amplitudes must sum to 1");
        }
        if self.delays[0] != 0 || self.delays.windows(2).any(|w| w[1] <= w[0]) {
            return bad("delays must start at 0 and increase");
        }
        if !(ts.is_finite() && ts > 0.0) || self.duration() as f64 * ts > MAX_SHAPER_TIME {
            return bad("the last impulse must come within 10 s");
        }
        Ok(())
    }

    /// The shaper's delay: its last impulse (samples).
    pub fn duration(&self) -> usize {
        self.delays.last().copied().unwrap_or(0)
    }

    /// Residual vibration of a mode `ω_n`, `ζ` after the shaped step, relative to the
    /// unshaped step's (1: no reduction), with the impulses at `delays·ts`.
    pub fn residual_vibration(&self, mode: Mode, ts: f64) -> f64 {
        let (wn, wd) = (mode.omega_n, mode.omega_d());
        let t_end = self.duration() as f64 * ts;
        let (mut c, mut s) = (0.0, 0.0);
        for (a, d) in self.amplitudes.iter().zip(&self.delays) {
            let t = *d as f64 * ts;
            let e = a * (-mode.zeta * wn * (t_end - t)).exp();
            c += e * (wd * t).cos();
            s += e * (wd * t).sin();
        }
        c.hypot(s)
    }
}

/// The shaper running on the set-point, one sample at a time: `r̃_k = Σ A_i·r_{k−d_i}`, the
/// set-points before the first sample taken as `initial`. Its history is allocated once.
#[derive(Debug, Clone, PartialEq)]
pub struct InputShaper {
    design: ShaperDesign,
    initial: f64,
    started: bool,
    /// The last `duration + 1` set-points, a ring.
    history: Vec<f64>,
    next: usize,
}

impl InputShaper {
    /// A shaper at rest at `initial` (m).
    pub fn new(design: ShaperDesign, initial: f64) -> Self {
        let len = design.duration() + 1;
        Self {
            design,
            initial,
            started: false,
            history: vec![initial; len],
            next: 0,
        }
    }

    /// Back to rest at the initial set-point, as before the first sample.
    pub fn reset(&mut self) {
        self.history.fill(self.initial);
        self.next = 0;
        self.started = false;
    }

    /// Whether a sample has been shaped since construction or [`reset`](Self::reset).
    pub fn started(&self) -> bool {
        self.started
    }

    /// Take the set-points before the first sample to be `rest` (m): where the actuator is
    /// when the law starts. Only before the first sample; afterwards the history stands.
    pub fn start_at(&mut self, rest: f64) {
        if !self.started {
            self.history.fill(rest);
        }
    }

    /// The design.
    pub fn design(&self) -> &ShaperDesign {
        &self.design
    }

    /// One sample: the set-point `r_k` in, the shaped set-point out.
    pub fn step(&mut self, target: f64) -> f64 {
        self.started = true;
        let len = self.history.len();
        self.history[self.next] = target;
        let mut out = 0.0;
        for (a, d) in self.design.amplitudes.iter().zip(&self.design.delays) {
            out += a * self.history[(self.next + len - d) % len];
        }
        self.next = (self.next + 1) % len;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lab_like() -> Mode {
        Mode {
            omega_n: std::f64::consts::TAU * 4.5,
            zeta: 0.01,
        }
    }

    #[test]
    fn amplitudes_sum_to_one_and_the_delays_are_half_periods() {
        let ts = 1e-3;
        for kind in [ShaperKind::Zv, ShaperKind::Zvd] {
            let d = ShaperDesign::new(kind, lab_like(), ts);
            assert!((d.amplitudes.iter().sum::<f64>() - 1.0).abs() < 1e-15);
            let half = (std::f64::consts::PI / lab_like().omega_d() / ts).round() as usize;
            assert_eq!(d.delays[1], half);
            assert_eq!(
                d.duration(),
                if kind == ShaperKind::Zv {
                    half
                } else {
                    2 * half
                }
            );
        }
    }

    /// No vibration left at the design mode (up to the sample rounding); ZVD is the more
    /// robust to a 10 % frequency error.
    #[test]
    fn the_design_mode_is_cancelled_and_zvd_is_robust() {
        let (ts, m) = (1e-4, lab_like());
        let zv = ShaperDesign::new(ShaperKind::Zv, m, ts);
        let zvd = ShaperDesign::new(ShaperKind::Zvd, m, ts);
        assert!(zv.residual_vibration(m, ts) < 2e-3);
        assert!(zvd.residual_vibration(m, ts) < 2e-3);
        let off = Mode {
            omega_n: 1.1 * m.omega_n,
            ..m
        };
        let (v_zv, v_zvd) = (
            zv.residual_vibration(off, ts),
            zvd.residual_vibration(off, ts),
        );
        assert!(v_zvd < 0.5 * v_zv && v_zv < 0.2, "ZV {v_zv}, ZVD {v_zvd}");
    }

    /// A shaper on two modes cancels both, and at any other mode leaves the product of its
    /// factors' residuals (the transfer of a convolution is the product of the transfers).
    #[test]
    fn a_convolved_shaper_cancels_every_design_mode() {
        let ts = 1e-6;
        let (a, b) = (
            lab_like(),
            Mode {
                omega_n: 73.7,
                zeta: 0.04,
            },
        );
        let other = Mode {
            omega_n: 50.0,
            zeta: 0.03,
        };
        for kind in [ShaperKind::Zv, ShaperKind::Zvd] {
            let both = ShaperDesign::for_modes(kind, &[a, b], ts);
            assert!(both.check(ts).is_ok());
            assert_eq!(
                both.amplitudes.len(),
                if kind == ShaperKind::Zv { 4 } else { 9 }
            );
            assert!((both.amplitudes.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            let (one_a, one_b) = (
                ShaperDesign::new(kind, a, ts),
                ShaperDesign::new(kind, b, ts),
            );
            assert_eq!(both.duration(), one_a.duration() + one_b.duration());
            for m in [a, b] {
                assert!(both.residual_vibration(m, ts) < 1e-4, "{kind:?} {m:?}");
            }
            let product = one_a.residual_vibration(other, ts) * one_b.residual_vibration(other, ts);
            let v = both.residual_vibration(other, ts);
            assert!((v / product - 1.0).abs() < 1e-3, "{v} against {product}");
        }
        // No mode: the set-point passes unchanged.
        let none = ShaperDesign::for_modes(ShaperKind::Zv, &[], ts);
        assert_eq!((none.amplitudes, none.delays), (vec![1.0], vec![0]));
    }

    /// A design written when a shaper had one mode (`mode`, a table) reads as one mode.
    #[test]
    fn a_one_mode_design_reads_as_before() {
        let text = r#"{"kind":"zv","mode":{"omega_n":73.7,"zeta":0.04},"amplitudes":[0.5,0.5],"delays":[0,43]}"#;
        let d: ShaperDesign = serde_json::from_str(text).expect("reads");
        assert_eq!(d.modes.len(), 1);
        assert_eq!(d.modes[0].omega_n, 73.7);
        let again: ShaperDesign =
            serde_json::from_str(&serde_json::to_string(&d).expect("writes")).expect("reads");
        assert_eq!(again, d);
    }

    #[test]
    fn the_running_shaper_gives_the_staircase() {
        let d = ShaperDesign {
            kind: ShaperKind::Zvd,
            modes: vec![lab_like()],
            amplitudes: vec![0.25, 0.5, 0.25],
            delays: vec![0, 2, 4],
        };
        let mut s = InputShaper::new(d, 0.0);
        let out: Vec<f64> = (0..7).map(|_| s.step(1.0)).collect();
        assert_eq!(out, [0.25, 0.25, 0.75, 0.75, 1.0, 1.0, 1.0]);
        s.reset();
        assert_eq!(s.step(2.0), 0.5);
    }

    #[test]
    fn modes_come_from_the_complex_pairs_lowest_first() {
        // A rigid body (double pole at 0) and two oscillators.
        let mut a = DMatrix::zeros(6, 6);
        a[(0, 1)] = 1.0;
        for (i, (wn, z)) in [(80.0, 0.02), (30.0, 0.05)].iter().enumerate() {
            let r = 2 + 2 * i;
            a[(r, r + 1)] = 1.0;
            a[(r + 1, r)] = -wn * wn;
            a[(r + 1, r + 1)] = -2.0 * z * wn;
        }
        let modes = oscillatory_modes(&a).expect("eigenvalues");
        assert_eq!(modes.len(), 2);
        assert!((modes[0].omega_n - 30.0).abs() < 1e-9 && (modes[0].zeta - 0.05).abs() < 1e-12);
        assert!((modes[1].omega_n - 80.0).abs() < 1e-9);
        assert_eq!(lowest_mode(&a).expect("eigenvalues"), Some(modes[0]));
    }
}
