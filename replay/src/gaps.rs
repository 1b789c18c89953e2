//! What replay does across a gap in the actuator samples, and the figures it keeps per
//! segment (docs/method.md §7.2).
//!
//! A gap of at most [`GapRule::short_max`] missing samples is *bridged*: the state observer
//! predicts through it with the model and the input the log gives ([`GapInput`]), the
//! predicted samples counted, and the segment goes on. A longer gap ends the segment: the next one
//! restarts the observer from the measured state (every mass at the encoder position,
//! moving at the drive velocity: the chain at rest relative to the mover) and its first
//! [`GapRule::restart_window`] samples — the observer's convergence from that start — are
//! excluded from the figures, counted. The segment figures ([`SegmentSummary`]) and the
//! session's (every segment together) are both reported.

use serde::{Deserialize, Serialize};

use crate::engine::MassSummary;

/// The most segments a summary describes one by one (a hostile file may hold a gap every
/// other sample; the rest are counted in [`crate::engine::ReplaySummary::segments`]).
pub const KEPT_SEGMENTS: usize = 1000;

/// The most bridged gaps a segment names (all are counted).
pub const KEPT_BRIDGES: usize = 100;

/// The short gap's length in radians of the chain's lowest mode: a gap of `g` samples is
/// short when `g·Ts·ω_1 ≤ SHORT_GAP_PHASE` (docs/method.md §7.2).
pub const SHORT_GAP_PHASE: f64 = 1.0;

/// The longest gap ever predicted through, whatever the model (samples): the frame
/// assembler's dense limit, [`crate::frames::DENSE_LIMIT`] (a model with a very slow mode
/// must not make a hostile index jump cost a billion predictions).
pub const MAX_PREDICTED_GAP: u64 = crate::frames::DENSE_LIMIT;

/// The restart's convergence window in the observer's slowest error time constants
/// (docs/method.md §7.2).
pub const RESTART_TIME_CONSTANTS: f64 = 3.0;

/// How a gap is treated (docs/method.md §7.2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GapRule {
    /// The longest gap (missing samples) predicted through; a longer one restarts.
    pub short_max: u64,
    /// Samples excluded from the figures after a restart that follows a long gap.
    pub restart_window: u64,
    /// The chain model's lowest oscillatory mode `ω_1` (rad/s) the short limit was formed
    /// from (NaN: none, nothing bridged).
    pub lowest_mode: f64,
    /// The state observer's slowest error time constant `τ` (s) the window was formed from.
    pub observer_time_constant: f64,
}

impl GapRule {
    /// The rule for a pipeline of period `ts` whose model's lowest oscillatory mode is
    /// `lowest_mode` (`ω_1`, rad/s) and whose observer's slowest error time constant is
    /// `tau` (s): `short_max = ⌊SHORT_GAP_PHASE/(ω_1·Ts)⌋` (a gap over which the chain's
    /// slowest mode turns at most a radian), `restart_window = max(convergence,
    /// ⌈RESTART_TIME_CONSTANTS·τ/Ts⌉)` samples; `short_max` at most [`MAX_PREDICTED_GAP`].
    /// An unknown mode bridges nothing; an
    /// unknown or infinite `τ` keeps the ordinary convergence window.
    pub fn new(ts: f64, lowest_mode: Option<f64>, tau: f64, convergence: u64) -> Self {
        let w = lowest_mode.filter(|w| w.is_finite() && *w > 0.0);
        let short_max = match w {
            Some(w) if ts > 0.0 => {
                let g = (SHORT_GAP_PHASE / (w * ts)).floor();
                if g.is_finite() && g >= 0.0 {
                    (g.min(1e12) as u64).min(MAX_PREDICTED_GAP)
                } else {
                    0
                }
            }
            _ => 0,
        };
        let window = if tau.is_finite() && tau > 0.0 && ts > 0.0 {
            (RESTART_TIME_CONSTANTS * tau / ts).ceil().min(1e12) as u64
        } else {
            0
        };
        Self {
            short_max,
            restart_window: window.max(convergence),
            lowest_mode: w.unwrap_or(f64::NAN),
            observer_time_constant: tau,
        }
    }
}

/// How a segment began.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SegmentStart {
    /// The session's first sample.
    Start,
    /// After a long gap of `missing` samples: the observer restarted from the measured
    /// state.
    Gap { missing: u64 },
    /// After a rig restart (its `start` event): a new run.
    RigRestart,
}

/// Where the input at the start of a bridged gap came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InputSource {
    /// The command the log holds for the last sample before the gap, held.
    LoggedCommand,
    /// The replayed law's last command, held (the log holds no command).
    LawCommand,
    /// The last measured current, held (no command at all: a foreign log, no law).
    MeasuredCurrent,
}

/// The input a bridged gap's predictions take: the current over each missing interval.
///
/// The current over `[t_k, t_{k+1})` is the command of sample `k` (§2), so the last
/// sample `a` before the gap gives the first missing interval's current (`before`) when
/// its command is logged; the first sample `b` after it measured the current of the last
/// missing interval (`after`, its own current). The `g` missing samples `a+1..a+g` take
/// `u_m = before + (after − before)·(m − 1)/g`, `m = 1..g`, linear from one to the other
/// (`before` held where `after` is not finite).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GapInput {
    /// The current at the gap's start (A).
    pub before: f64,
    /// Where it came from.
    pub source: InputSource,
    /// The current measured after the gap (A).
    pub after: f64,
}

impl GapInput {
    /// The input of missing sample `m` (`1..=g`) of a gap of `g`.
    pub fn at(&self, m: u64, g: u64) -> f64 {
        if !self.after.is_finite() || g == 0 {
            return self.before;
        }
        let w = m.saturating_sub(1) as f64 / g as f64;
        self.before + (self.after - self.before) * w
    }
}

/// One gap predicted through.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BridgedGap {
    /// The first missing sample.
    pub first: u64,
    /// The last missing sample.
    pub last: u64,
    /// The input the predictions took.
    pub input: GapInput,
    /// Missing intervals whose current was the logged command of the sample before them
    /// (a sample whose sensors are missing but not its command), not the line of `input`.
    #[serde(default)]
    pub logged_commands: u64,
}

/// The figures of one segment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegmentSummary {
    /// The segment (1-based, as the outputs' `segment` column).
    pub segment: u64,
    /// How it began.
    pub start: SegmentStart,
    /// Its first and last replayed sample.
    pub first_index: u64,
    pub last_index: u64,
    /// Frames replayed in it.
    pub frames: u64,
    /// Samples predicted through its short gaps (no measurement; no output rows).
    pub predicted_samples: u64,
    /// Short gaps bridged in it (the first [`KEPT_BRIDGES`] named in `bridged`).
    pub bridged_gaps: u64,
    pub bridged: Vec<BridgedGap>,
    /// Its convergence window (samples from its start not judged).
    pub convergence_window: u64,
    /// Frames with ground truth inside that window, excluded from the figures.
    pub excluded_samples: u64,
    /// Errors per chain mass over the segment after its window.
    pub masses: Vec<MassSummary>,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rule's arithmetic: a radian of the lowest mode, three time constants, the caps.
    #[test]
    fn the_rule_is_a_radian_of_the_lowest_mode_and_three_time_constants() {
        let r = GapRule::new(1e-3, Some(28.0), 2.5, 1000);
        assert_eq!((r.short_max, r.restart_window), (35, 7500));
        // A fast observer keeps the ordinary convergence window.
        assert_eq!(
            GapRule::new(1e-3, Some(28.0), 0.1, 1000).restart_window,
            1000
        );
        // No oscillatory mode: nothing is predicted; an unstable or unknown τ: the window.
        let r = GapRule::new(1e-3, None, f64::INFINITY, 1000);
        assert_eq!((r.short_max, r.restart_window), (0, 1000));
        assert!(r.lowest_mode.is_nan());
        // A pathologically slow mode cannot make a gap of billions of samples "short".
        assert_eq!(
            GapRule::new(1e-3, Some(1e-12), 1.0, 0).short_max,
            MAX_PREDICTED_GAP
        );
        assert_eq!(GapRule::new(1e-3, Some(f64::NAN), 1.0, 0).short_max, 0);
    }

    /// The input of the missing samples: the logged value at the gap's start, linear to
    /// the current measured after it (which the sample after the gap itself takes).
    #[test]
    fn the_gap_input_runs_from_the_logged_command_to_the_measured_current() {
        let i = GapInput {
            before: 0.2,
            source: InputSource::LoggedCommand,
            after: 0.5,
        };
        for (m, want) in [(1, 0.2), (2, 0.3), (3, 0.4)] {
            assert!((i.at(m, 3) - want).abs() < 1e-15, "{m}: {}", i.at(m, 3));
        }
        assert_eq!(i.at(1, 1), 0.2);
        let held = GapInput {
            after: f64::NAN,
            ..i
        };
        assert!((1..=3).all(|m| held.at(m, 3) == 0.2));
    }
}
