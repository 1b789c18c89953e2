//! What is judged (docs/method.md §9): estimation errors against the auxiliary encoders,
//! identification errors against the rig's truth, and control figures on true states.

use serde::{Deserialize, Serialize};

/// Position and velocity error of one chain mass.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MassError {
    /// Mass number `j` (1..n).
    pub mass: usize,
    /// Max `|x_j − x̂_j|` (m).
    pub max_position: f64,
    /// RMS of `x_j − x̂_j` (m).
    pub rms_position: f64,
    /// Max position error as % of the step.
    pub max_position_pct: f64,
    /// RMS position error as % of the step.
    pub rms_position_pct: f64,
    /// Max velocity error as % of the peak speed of that mass over the whole run, the
    /// motion before the convergence time included (docs/method.md §9).
    pub max_velocity_pct: f64,
    /// RMS velocity error as % of the same peak speed.
    pub rms_velocity_pct: f64,
}

/// One reaction-force estimate against its reference after a convergence time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ForceError {
    /// Max `|f − f̂|` (N).
    pub max_error: f64,
    /// RMS of `f − f̂` (N).
    pub rms_error: f64,
    /// RMS of the reference `f` (N).
    pub rms_reference: f64,
    /// RMS error, % of the reference's RMS.
    pub rms_error_pct: f64,
}

/// `estimate` against `reference`, one value per sample, from sample `first` on.
pub fn force_error(reference: &[f64], estimate: &[f64], first: usize) -> ForceError {
    let samples = reference.len().min(estimate.len());
    let first = first.min(samples);
    let (mut max, mut sum_e, mut sum_f) = (0.0f64, 0.0, 0.0);
    for (f, e) in reference[first..samples]
        .iter()
        .zip(&estimate[first..samples])
    {
        let d = f - e;
        max = max.max(d.abs());
        sum_e += d * d;
        sum_f += f * f;
    }
    let count = (samples - first).max(1) as f64;
    let rms_error = (sum_e / count).sqrt();
    let rms_reference = (sum_f / count).sqrt();
    ForceError {
        max_error: max,
        rms_error,
        rms_reference,
        rms_error_pct: if rms_reference > 0.0 {
            100.0 * rms_error / rms_reference
        } else {
            0.0
        },
    }
}

/// The two reaction-force estimates of a validation run against the rig's true reaction
/// force (docs/method.md §9), after a convergence time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReactionForceErrors {
    /// Samples before this time (s) are not judged.
    pub convergence_time: f64,
    /// The identified first link `(k̂0, b̂0)` the state observer's force is formed with.
    pub identified_link: (f64, f64),
    /// The state observer's `k̂0·(x̂0 − x̂1) + b̂0·(v̂0 − v̂1)`: judged
    /// (`TARGETS.observer_reaction_force_error_pct`).
    pub state_observer: ForceError,
    /// The reaction-force observer's `f̂` (docs/method.md §5): context, no target. It is the
    /// low-frequency force (DOB-style, low-passed at `g_reac`): the chain's modes are
    /// missing from it by design.
    pub rfob: ForceError,
}

/// Estimation errors of every chain mass after a convergence time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EstimationErrors {
    /// Samples before this time (s) are not judged.
    pub convergence_time: f64,
    /// Step size the percentages refer to (m).
    pub step: f64,
    /// One entry per chain mass.
    pub masses: Vec<MassError>,
}

impl EstimationErrors {
    /// Worst max-position percentage over the masses.
    pub fn worst_max_pct(&self) -> f64 {
        self.masses
            .iter()
            .map(|m| m.max_position_pct)
            .fold(0.0, f64::max)
    }

    /// Worst RMS-position percentage over the masses.
    pub fn worst_rms_pct(&self) -> f64 {
        self.masses
            .iter()
            .map(|m| m.rms_position_pct)
            .fold(0.0, f64::max)
    }
}

/// Errors of `estimate` against `truth`, both flat `[x0..xn, v0..vn]` per sample.
pub fn estimation_errors(
    truth: &[f64],
    estimate: &[f64],
    n: usize,
    ts: f64,
    step: f64,
    convergence_time: f64,
) -> EstimationErrors {
    let dim = 2 * (n + 1);
    let samples = truth.len().min(estimate.len()) / dim;
    let first = ((convergence_time / ts).ceil() as usize).min(samples);
    let masses = (1..=n)
        .map(|j| {
            let (mut max_p, mut sum_p, mut max_v, mut sum_v, mut peak_v) =
                (0.0f64, 0.0, 0.0f64, 0.0, 0.0f64);
            // The peak speed of the whole run, the motion before convergence included.
            for k in 0..samples {
                peak_v = peak_v.max(truth[k * dim + n + 1 + j].abs());
            }
            for k in first..samples {
                let ep = truth[k * dim + j] - estimate[k * dim + j];
                let ev = truth[k * dim + n + 1 + j] - estimate[k * dim + n + 1 + j];
                max_p = max_p.max(ep.abs());
                sum_p += ep * ep;
                max_v = max_v.max(ev.abs());
                sum_v += ev * ev;
            }
            let count = (samples - first).max(1) as f64;
            let rms_p = (sum_p / count).sqrt();
            let rms_v = (sum_v / count).sqrt();
            let pv = if peak_v > 0.0 { peak_v } else { 1.0 };
            MassError {
                mass: j,
                max_position: max_p,
                rms_position: rms_p,
                max_position_pct: 100.0 * max_p / step,
                rms_position_pct: 100.0 * rms_p / step,
                max_velocity_pct: 100.0 * max_v / pv,
                rms_velocity_pct: 100.0 * rms_v / pv,
            }
        })
        .collect();
    EstimationErrors {
        convergence_time,
        step,
        masses,
    }
}

/// Control figures of a set-point move of the last mass (docs/method.md §9).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlMetrics {
    /// Target (m).
    pub target: f64,
    /// Time from the step to the last exit from the ±2 % band (s); `None` if the last mass
    /// never stays in the band for the rest of the run (at least 0.5 s).
    pub settling_time: Option<f64>,
    /// Overshoot of the last mass beyond the target, % of the target.
    pub overshoot_pct: f64,
    /// RMS of `x_n − r` over the last second (m): the vibration and the mean offset
    /// together (`residual_rms² = vibration_rms² + residual_mean²`).
    pub residual_rms: f64,
    /// Peak-to-peak of `x_n − r` over the last second (m).
    pub residual_p2p: f64,
    /// Mean of `x_n − r` over the last second (m): the static offset, reported apart from
    /// the vibration.
    #[serde(default)]
    pub residual_mean: f64,
    /// RMS of `x_n` about its own mean over the last second (m): the residual vibration
    /// alone, without the offset.
    #[serde(default)]
    pub vibration_rms: f64,
    /// Mechanical energy left at the end, on true states (J), relative to the target rest.
    pub final_energy: f64,
    /// Largest |current| commanded (A).
    pub peak_current: f64,
    /// Samples where the command hit the current limit.
    pub saturated_samples: usize,
}

impl ControlMetrics {
    /// This run's residual vibration over `other`'s, each about its own mean over the last
    /// second (docs/method.md §9: offsets are reported apart); `other`'s taken as at least
    /// the smallest positive `f64`, so a vibration of 0 gives a finite ratio.
    pub fn vibration_over(&self, other: &ControlMetrics) -> f64 {
        self.vibration_rms / other.vibration_rms.max(f64::MIN_POSITIVE)
    }
}

/// Control metrics from the true last-mass position, the commands and the final energy.
pub fn control_metrics(
    tip: &[f64],
    commands: &[f64],
    saturated_samples: usize,
    target: f64,
    step_index: usize,
    ts: f64,
    final_energy: f64,
) -> ControlMetrics {
    let n = tip.len();
    let band = 0.02 * target.abs();
    let mut last_out = None;
    for k in (step_index..n).rev() {
        if (tip[k] - target).abs() > band {
            last_out = Some(k);
            break;
        }
    }
    let settle_index = last_out.map_or(step_index, |k| k + 1);
    let min_hold = (0.5 / ts).round() as usize;
    let settling_time = if settle_index + min_hold <= n {
        Some((settle_index - step_index) as f64 * ts)
    } else {
        None
    };
    let peak = tip[step_index.min(n)..]
        .iter()
        .map(|&x| (x - target) * target.signum())
        .fold(0.0f64, f64::max);
    let last = n.saturating_sub((1.0 / ts).round() as usize);
    let tail = &tip[last..];
    let count = tail.len().max(1) as f64;
    let residual_rms = (tail.iter().map(|x| (x - target).powi(2)).sum::<f64>() / count).sqrt();
    let residual_mean = tail.iter().map(|x| x - target).sum::<f64>() / count;
    let vibration_rms = (tail
        .iter()
        .map(|x| (x - target - residual_mean).powi(2))
        .sum::<f64>()
        / count)
        .sqrt();
    let (lo, hi) = tail
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &x| {
            (lo.min(x), hi.max(x))
        });
    ControlMetrics {
        target,
        settling_time,
        overshoot_pct: 100.0 * peak / target.abs().max(f64::MIN_POSITIVE),
        residual_rms,
        residual_p2p: if tail.is_empty() { 0.0 } else { hi - lo },
        residual_mean,
        vibration_rms,
        final_energy,
        peak_current: commands.iter().fold(0.0f64, |m, c| m.max(c.abs())),
        saturated_samples,
    }
}

/// A judged figure as the tables print it: integers (counts) without decimals, else four
/// decimals, or scientific notation for very small or large values.
pub fn format_figure(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{v:.0}")
    } else if v.abs() >= 1e4 || v.abs() < 1e-3 {
        format!("{v:.4e}")
    } else {
        format!("{v:.4}")
    }
}

/// Relative error `(estimate − truth)/truth`.
pub fn relative_error(estimate: f64, truth: f64) -> f64 {
    (estimate - truth) / truth
}

/// One identified value against the truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Identified {
    /// Parameter name.
    pub name: String,
    /// Estimate.
    pub value: f64,
    /// One-σ uncertainty (0 where not computed).
    pub sigma: f64,
    /// The rig's true value.
    pub truth: f64,
    /// `(value − truth)/truth` in % — except where the truth is 0 ([`Identified::absolute`]):
    /// then no relative error exists and this is `value − truth` in the parameter's unit.
    pub error_pct: f64,
    /// `value − truth`, in the parameter's unit.
    #[serde(default)]
    pub error: f64,
    /// The truth is 0: `error_pct` holds the absolute error, and no relative target judges it.
    #[serde(default)]
    pub absolute: bool,
}

impl Identified {
    /// A named estimate with its truth. A zero truth gives an absolute error
    /// ([`Identified::absolute`]) instead of a division by zero.
    pub fn new(name: impl Into<String>, value: f64, sigma: f64, truth: f64) -> Self {
        let error = value - truth;
        let absolute = truth == 0.0;
        Self {
            name: name.into(),
            value,
            sigma,
            truth,
            error_pct: if absolute {
                error
            } else {
                100.0 * error / truth
            },
            error,
            absolute,
        }
    }

    /// The relative error in %, `None` where the truth is 0.
    pub fn relative_error_pct(&self) -> Option<f64> {
        (!self.absolute).then_some(self.error_pct)
    }

    /// A note for the report where the error is absolute (truth 0), `None` otherwise.
    pub fn absolute_note(&self) -> Option<String> {
        self.absolute.then(|| {
            format!(
                "{}: the true value is 0, so its error is absolute ({:+.3e} in the parameter's \
                 unit), not a percentage, and no relative target judges it",
                self.name, self.error
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settling_overshoot_and_residual_of_a_known_response() {
        // A damped second-order step response with a known analytic overshoot.
        let (ts, wn, zeta, r) = (1e-3, 20.0f64, 0.5f64, 0.015);
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let tip: Vec<f64> = (0..3000)
            .map(|k| {
                let t = k as f64 * ts;
                r * (1.0
                    - (-zeta * wn * t).exp()
                        * ((wd * t).cos() + zeta / (1.0 - zeta * zeta).sqrt() * (wd * t).sin()))
            })
            .collect();
        let m = control_metrics(&tip, &[0.5, -1.2], 0, r, 0, ts, 0.0);
        let want_os = 100.0 * (-zeta * std::f64::consts::PI / (1.0 - zeta * zeta).sqrt()).exp();
        assert!(
            (m.overshoot_pct - want_os).abs() < 0.05,
            "{} vs {want_os}",
            m.overshoot_pct
        );
        // 2 % envelope bound: settling ≤ −ln(0.02·√(1−ζ²))/(ζ·ωn).
        let bound = -(0.02 * (1.0 - zeta * zeta).sqrt()).ln() / (zeta * wn);
        let st = m.settling_time.unwrap();
        assert!(st <= bound && st > 0.5 * bound, "{st} vs {bound}");
        assert_eq!(m.peak_current, 1.2);
        assert!(m.residual_rms < 1e-8);
    }

    #[test]
    fn never_settling_is_reported_as_none() {
        let tip: Vec<f64> = (0..2000)
            .map(|k| 0.015 + 0.001 * (k as f64 * 0.05).sin())
            .collect();
        let m = control_metrics(&tip, &[], 0, 0.015, 0, 1e-3, 0.0);
        assert!(m.settling_time.is_none());
        assert!((m.residual_p2p - 0.002).abs() < 1e-5);
    }

    /// A sine of amplitude a about an offset d over the last second: the offset is the
    /// mean, the vibration RMS a/√2 alone, and the residual RMS both together.
    #[test]
    fn the_offset_and_the_vibration_are_reported_apart() {
        let (ts, r, d, a) = (1e-3, 0.015, 3e-6, 2e-6);
        // Whole periods of 10 Hz in the last second (1000 samples).
        let tip: Vec<f64> = (0..2000)
            .map(|k| r + d + a * (2.0 * std::f64::consts::PI * 10.0 * k as f64 * ts).sin())
            .collect();
        let m = control_metrics(&tip, &[], 0, r, 0, ts, 0.0);
        assert!((m.residual_mean - d).abs() < 1e-12, "{}", m.residual_mean);
        let want_vib = a / 2f64.sqrt();
        assert!(
            (m.vibration_rms - want_vib).abs() < 1e-11,
            "{}",
            m.vibration_rms
        );
        let want_rms = (d * d + want_vib * want_vib).sqrt();
        assert!(
            (m.residual_rms - want_rms).abs() < 1e-11,
            "{}",
            m.residual_rms
        );
    }

    #[test]
    fn estimation_errors_against_a_known_offset() {
        let n = 2;
        let dim = 6;
        let mut truth = vec![0.0; dim * 100];
        let mut est = vec![0.0; dim * 100];
        for k in 0..100 {
            truth[k * dim + 2] = 0.01;
            est[k * dim + 2] = 0.01 - 1.5e-4;
            truth[k * dim + 5] = 0.1;
            est[k * dim + 5] = 0.09;
        }
        let e = estimation_errors(&truth, &est, n, 1e-3, 0.015, 0.01);
        assert!((e.masses[1].max_position_pct - 1.0).abs() < 1e-9);
        assert!((e.masses[1].rms_velocity_pct - 10.0).abs() < 1e-9);
        assert_eq!(e.masses[0].max_position, 0.0);
    }

    #[test]
    fn a_zero_truth_gives_an_absolute_error_not_a_division_by_zero() {
        let z = Identified::new("b0", 1.5e-4, 3e-4, 0.0);
        assert!(z.absolute);
        assert_eq!(z.error_pct, 1.5e-4);
        assert_eq!(z.relative_error_pct(), None);
        assert!(z.absolute_note().is_some_and(|n| n.contains("absolute")));
        let r = Identified::new("b1", 0.21, 0.0, 0.2);
        assert!(!r.absolute && r.absolute_note().is_none());
        assert!((r.error_pct - 5.0).abs() < 1e-9, "{r:?}");
        assert!((r.error - 0.01).abs() < 1e-15, "{r:?}");
        // Every number is finite: nothing becomes `null` in the JSON report.
        for v in [&z, &r] {
            assert!(v.error_pct.is_finite() && v.error.is_finite());
        }
    }
}
