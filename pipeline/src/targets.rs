//! The method's acceptance targets, in one table (docs/method.md §9, "Targets"): every figure
//! `flexlab sim`, its seeds and physics studies, `flexlab compare`, the demo report and the
//! dataset manifest judge is held against one of [`TARGETS`], and [`Check`] is the judged
//! figure they print.
//!
//! A target is judged on the figure in SI units (or a pure number: %, a count, a ratio),
//! `figure ⋄ limit / scale` with `⋄` one of `≤`, `≥`, `=`; it is shown in the unit of its
//! text, the figure times `scale` (1 but for the residual, judged in m and shown in µm).

use serde::{Deserialize, Serialize};

/// Samples before this time after each start (s) are not judged by the estimation errors
/// (docs/method.md §9: "after a stated convergence time"): the observers' initial
/// transient, from a zero state, is over well within it.
pub const CONVERGENCE_TIME: f64 = 1.0;

/// How a figure is held against its limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Comparison {
    /// `figure ≤ limit`.
    AtMost,
    /// `figure ≥ limit`.
    AtLeast,
    /// `figure = limit`.
    Equal,
}

impl Comparison {
    /// The sign the target's text shows.
    pub fn symbol(self) -> &'static str {
        match self {
            Self::AtMost => "≤",
            Self::AtLeast => "≥",
            Self::Equal => "=",
        }
    }
}

/// One acceptance target: a limit, how a figure is held against it, and its unit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AcceptanceTarget {
    /// What is judged, as a reader sees it.
    pub figure: &'static str,
    /// The section of docs/method.md the figure comes from.
    pub section: &'static str,
    /// How the figure is held against the limit.
    pub comparison: Comparison,
    /// The limit, in the shown unit.
    pub limit: f64,
    /// The shown unit (`%`, `s`, `µm`; empty for counts and ratios).
    pub unit: &'static str,
    /// Shown unit per judged unit: the figure is judged against `limit / scale` and shown
    /// times `scale` (1e6 µm per m for the residual, else 1).
    pub scale: f64,
}

impl AcceptanceTarget {
    /// The limit in the judged unit, `limit / scale` (exact for a scale of 1 and for
    /// `5 / 1e6`: both operands are exact, so the quotient is the nearest `f64` to `5e-6`).
    pub fn bound(&self) -> f64 {
        self.limit / self.scale
    }

    /// Whether `figure` (in the judged unit) meets the target.
    pub fn met(&self, figure: f64) -> bool {
        let bound = self.bound();
        match self.comparison {
            Comparison::AtMost => figure <= bound,
            Comparison::AtLeast => figure >= bound,
            Comparison::Equal => figure == bound,
        }
    }

    /// The target as the tables and the JSON show it (`≤ 0.1`, `= 0`, `≥ 10`).
    pub fn text(&self) -> String {
        format!("{} {}", self.comparison.symbol(), self.limit)
    }

    /// `figure` (in the judged unit) named `name`, judged: shown times `scale`.
    pub fn judge(&self, name: impl Into<String>, figure: f64) -> Check {
        Check::new(name, figure * self.scale, self.text(), self.met(figure))
    }
}

/// The method's targets, one field per judged figure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Targets {
    /// |relative error| of the identified mover mass and force constant, % (docs/method.md §4).
    pub actuator_error_pct: AcceptanceTarget,
    /// Worst |relative error| of the fitted link stiffnesses `k_j`, % (docs/method.md §6).
    pub chain_stiffness_error_pct: AcceptanceTarget,
    /// Worst |relative error| of the fitted link dampings `b_j` whose truth is not 0, %
    /// (docs/method.md §6).
    pub chain_damping_error_pct: AcceptanceTarget,
    /// Worst max `|x_j − x̂_j|` over the chain masses, % of the step, on the validation run
    /// after [`CONVERGENCE_TIME`] (docs/method.md §7, judged as §9 states).
    pub observer_max_error_pct: AcceptanceTarget,
    /// Worst RMS `|x_j − x̂_j|`, % of the step, likewise (docs/method.md §7, §9).
    pub observer_rms_error_pct: AcceptanceTarget,
    /// RMS error of the reaction force the online state observer implies,
    /// `k̂0·(x̂0 − x̂1) + b̂0·(v̂0 − v̂1)`, % of the reference's RMS, on the validation run
    /// after [`CONVERGENCE_TIME`] (docs/method.md §7, §9). The reaction-force observer's
    /// `f̂` (§5) is reported beside it as context, against no target.
    pub observer_reaction_force_error_pct: AcceptanceTarget,
    /// Settling time of the sensorless LQR, ±2 % band (s) (docs/method.md §8, §9).
    pub lqr_settling_time: AcceptanceTarget,
    /// Overshoot of the sensorless LQR, % of the step (docs/method.md §8, §9).
    pub lqr_overshoot_pct: AcceptanceTarget,
    /// RMS of `x_n − r` over the last second of the sensorless LQR: judged in m, shown in µm
    /// (docs/method.md §8, §9).
    pub lqr_residual_rms: AcceptanceTarget,
    /// Samples where the sensorless LQR's command hit the current limit (docs/method.md §8).
    pub lqr_saturated_samples: AcceptanceTarget,
    /// Settling time of each tuned baseline (the PID and the shaped PIDs), ±2 % band (s):
    /// settled before the last second of the run, the window of the residual figures
    /// (docs/method.md §8, §9).
    pub baseline_settling_time: AcceptanceTarget,
    /// Each shaped PID's residual vibration (about its mean, last second) over the tuned
    /// PID's on the same rig: the shaper removes the set-point's ringing of the PID's own
    /// loop (docs/method.md §8, §9).
    pub shaper_vibration_ratio: AcceptanceTarget,
}

/// Shorthand for the table below.
const fn target(
    figure: &'static str,
    section: &'static str,
    comparison: Comparison,
    limit: f64,
    unit: &'static str,
) -> AcceptanceTarget {
    AcceptanceTarget {
        figure,
        section,
        comparison,
        limit,
        unit,
        scale: 1.0,
    }
}

/// The method's acceptance targets.
pub const TARGETS: Targets = Targets {
    actuator_error_pct: target(
        "actuator mass and kf error",
        "§4",
        Comparison::AtMost,
        0.1,
        "%",
    ),
    chain_stiffness_error_pct: target(
        "chain fit worst k_j error",
        "§6",
        Comparison::AtMost,
        1.0,
        "%",
    ),
    chain_damping_error_pct: target(
        "chain fit worst b_j error",
        "§6",
        Comparison::AtMost,
        10.0,
        "%",
    ),
    observer_max_error_pct: target(
        "observer worst max |x_j − x̂_j| of the step",
        "§7",
        Comparison::AtMost,
        1.5,
        "%",
    ),
    observer_rms_error_pct: target(
        "observer worst RMS |x_j − x̂_j| of the step",
        "§7",
        Comparison::AtMost,
        0.5,
        "%",
    ),
    observer_reaction_force_error_pct: target(
        "observer reaction force RMS error of the reference's RMS",
        "§9",
        Comparison::AtMost,
        5.0,
        "%",
    ),
    lqr_settling_time: target(
        "LQR settling time (2 %)",
        "§8",
        Comparison::AtMost,
        0.6,
        "s",
    ),
    lqr_overshoot_pct: target("LQR overshoot", "§8", Comparison::AtMost, 2.0, "%"),
    lqr_residual_rms: AcceptanceTarget {
        figure: "LQR residual RMS, last second",
        section: "§8",
        comparison: Comparison::AtMost,
        limit: 5.0,
        unit: "µm",
        scale: 1e6,
    },
    lqr_saturated_samples: target("LQR saturated samples", "§8", Comparison::Equal, 0.0, ""),
    baseline_settling_time: target(
        "baseline settling time (2 %)",
        "§8",
        Comparison::AtMost,
        4.0,
        "s",
    ),
    shaper_vibration_ratio: target(
        "shaped PID / PID residual vibration",
        "§8",
        Comparison::AtMost,
        1.0,
        "",
    ),
};

impl Targets {
    /// Every target, in the order the checks of `flexlab sim` list them.
    pub fn all(&self) -> [&AcceptanceTarget; 12] {
        [
            &self.actuator_error_pct,
            &self.chain_stiffness_error_pct,
            &self.chain_damping_error_pct,
            &self.observer_max_error_pct,
            &self.observer_rms_error_pct,
            &self.observer_reaction_force_error_pct,
            &self.lqr_settling_time,
            &self.lqr_overshoot_pct,
            &self.lqr_residual_rms,
            &self.lqr_saturated_samples,
            &self.baseline_settling_time,
            &self.shaper_vibration_ratio,
        ]
    }
}

/// A judged figure and its target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Check {
    /// What is judged.
    pub name: String,
    /// The figure.
    pub value: f64,
    /// The target, as text (`≤ 0.1`).
    pub target: String,
    /// Whether the figure meets it.
    pub pass: bool,
}

impl Check {
    /// A figure `value` named `name`, judged against `target` (`pass`: whether it meets it).
    pub fn new(name: impl Into<String>, value: f64, target: impl Into<String>, pass: bool) -> Self {
        Self {
            name: name.into(),
            value,
            target: target.into(),
            pass,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The texts the reports print.
    #[test]
    fn the_texts_are_the_printed_ones() {
        let t = TARGETS;
        let texts: Vec<String> = t.all().iter().map(|t| t.text()).collect();
        assert_eq!(
            texts,
            [
                "≤ 0.1", "≤ 1", "≤ 10", "≤ 1.5", "≤ 0.5", "≤ 5", "≤ 0.6", "≤ 2", "≤ 5", "= 0",
                "≤ 4", "≤ 1"
            ]
        );
        for t in t.all() {
            assert!(t.section.starts_with('§') && !t.figure.is_empty());
        }
    }

    /// The residual is judged in metres against exactly `5e-6` and shown in µm.
    #[test]
    fn the_residual_is_judged_in_metres_and_shown_in_micrometres() {
        let r = TARGETS.lqr_residual_rms;
        assert_eq!(r.bound().to_bits(), 5e-6f64.to_bits());
        let c = r.judge("r", 4e-6);
        assert_eq!(c.value.to_bits(), (1e6 * 4e-6f64).to_bits());
        assert!(c.pass && !r.met(5.000000000000001e-6) && r.met(5e-6));
        for t in TARGETS.all() {
            if t.scale == 1.0 {
                assert_eq!(t.bound().to_bits(), t.limit.to_bits(), "{}", t.figure);
            }
        }
    }

    #[test]
    fn each_comparison_holds_its_figure_against_the_limit() {
        let t = TARGETS;
        assert!(t.actuator_error_pct.met(0.1) && !t.actuator_error_pct.met(0.1000001));
        assert!(!t.actuator_error_pct.met(f64::INFINITY));
        assert!(t.lqr_saturated_samples.met(0.0) && !t.lqr_saturated_samples.met(1.0));
        let settle = t.baseline_settling_time;
        assert!(settle.met(4.0) && !settle.met(4.001) && !settle.met(f64::INFINITY));
        assert!(!t.lqr_settling_time.met(f64::INFINITY));
    }
}
