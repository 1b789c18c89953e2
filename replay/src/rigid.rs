//! What replay judges on a rigid axis, a rig without chain masses (docs/method.md §10).
//!
//! A rigid axis has the actuator alone: the state observer's `[x̂0, v̂0]` and the
//! disturbance observer's `d̂` are all the pipeline estimates, and the actuator encoder is
//! the only reference. Per sample, after the convergence time:
//!
//! ```text
//! position residual   e_k = x0_k − x̂0_k            (the filter's estimate includes y_k)
//! innovation          ν_k = e_k / (1 − L0)          (x̂0_k = x̂0_k⁻ + L0·ν_k, so the one-step
//!                                                   prediction error of the encoder, exactly)
//! velocity            v_k = (x0_{k+2} − x0_{k−2})/(t_{k+2} − t_{k−2}) against v̂0_k
//!                     (engine::ChainReference with n = 0), % of the segment's peak |v|
//! disturbance         d̂_k of the DOB (§3, on the nominal actuator): mean, RMS, largest |d̂|
//! unexplained force   f̂_k of the consistent RFOB (§5) on the identified actuator with its
//!                     friction and offset compensation: with no link there is no reaction
//!                     force, so f̂ is the force the identified model does not explain
//! ```
//!
//! What needs a chain — the reaction force of a link (the state observer's `f̂_SO` and its
//! reference), the chain estimates, the vibration figures — is named in
//! [`RigidAxisSummary::not_applicable`].

use flexlab_pipeline::PipelineOutput;
use serde::{Deserialize, Serialize};

use crate::engine::{ChainReference, REFERENCE_HALF_SPAN};
use crate::frames::Frame;

/// What a replay of a rigid axis cannot judge, and why (the rig has no chain).
pub const NOT_APPLICABLE: [&str; 3] = [
    "reaction force of a link (the state observer's f̂_SO, its reference): a rigid axis has no \
     link (the RFOB's f̂ is the unexplained force above)",
    "chain estimates x̂1..x̂n, v̂1..v̂n: no chain masses",
    "vibration figures (residual vibration, chain energy): no chain to vibrate",
];

/// Error statistics of one signal: count, largest magnitude, sum of squares, sum.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Stats {
    count: u64,
    max: f64,
    sum_sq: f64,
    sum: f64,
}

impl Stats {
    fn add(&mut self, e: f64) {
        if !e.is_finite() {
            return;
        }
        self.count = self.count.saturating_add(1);
        self.max = self.max.max(e.abs());
        self.sum_sq += e * e;
        self.sum += e;
    }

    fn rms(&self) -> f64 {
        if self.count > 0 {
            (self.sum_sq / self.count as f64).sqrt()
        } else {
            0.0
        }
    }

    fn mean(&self) -> f64 {
        if self.count > 0 {
            self.sum / self.count as f64
        } else {
            0.0
        }
    }
}

/// The accumulator of [`RigidAxisSummary`], stepped by the replay engine on every frame.
#[derive(Debug, Clone)]
pub struct RigidAxisJudge {
    reference: ChainReference,
    /// The observer gain on `x0` (`L0`, the `encoder` variant's one output).
    gain: f64,
    convergence_samples: u64,
    position: Stats,
    innovation: Stats,
    velocity: Stats,
    peak_speed: f64,
    disturbance: Stats,
    unexplained: Stats,
}

impl RigidAxisJudge {
    /// For an observer whose gain on the encoder is `gain` (`L0`); errors are taken
    /// `convergence_samples` after each segment's start.
    pub fn new(gain: f64, convergence_samples: u64) -> Self {
        Self {
            reference: ChainReference::new(0, None),
            gain,
            convergence_samples,
            position: Stats::default(),
            innovation: Stats::default(),
            velocity: Stats::default(),
            peak_speed: 0.0,
            disturbance: Stats::default(),
            unexplained: Stats::default(),
        }
    }

    /// A new segment (a gap or a restart): the central difference starts afresh.
    pub fn reset(&mut self) {
        self.reference.reset();
    }

    /// One replayed frame: its encoder, the estimate `[x̂0, v̂0]` after the step, and the
    /// pipeline's output; `since_start` samples into the segment. Whether a reference
    /// velocity was formed (for the sample [`REFERENCE_HALF_SPAN`] back).
    pub fn push(
        &mut self,
        since_start: u64,
        frame: &Frame,
        estimate: &[f64],
        output: &PipelineOutput,
    ) -> bool {
        if since_start >= self.convergence_samples {
            if let Some(&x_hat) = estimate.first() {
                let e = frame.position - x_hat;
                self.position.add(e);
                let one_minus = 1.0 - self.gain;
                if one_minus > 0.0 {
                    self.innovation.add(e / one_minus);
                }
            }
            self.disturbance.add(output.disturbance);
            self.unexplained.add(output.reaction_force);
        }
        let formed = self
            .reference
            .push(
                frame.index,
                frame.time_ns,
                frame.position,
                Some(&[]),
                estimate,
                output.reaction_force,
            )
            .is_some();
        if let Some(r) = self.reference.current().filter(|_| formed) {
            let (v, v_hat) = (r.velocity[0], r.velocity_estimate[0]);
            if v.is_finite() {
                self.peak_speed = self.peak_speed.max(v.abs());
            }
            let settled = self
                .convergence_samples
                .saturating_add(REFERENCE_HALF_SPAN as u64);
            if since_start >= settled {
                self.velocity.add(v - v_hat);
            }
        }
        formed
    }

    /// The reference of the last [`RigidAxisJudge::push`] that formed one.
    pub fn reference(&self) -> &ChainReference {
        &self.reference
    }

    /// The figures so far.
    pub fn summary(&self) -> RigidAxisSummary {
        let of_peak = |v: f64| {
            if self.peak_speed > 0.0 {
                100.0 * v / self.peak_speed
            } else {
                0.0
            }
        };
        RigidAxisSummary {
            samples: self.position.count,
            observer_gain: self.gain,
            max_position: self.position.max,
            rms_position: self.position.rms(),
            max_innovation: self.innovation.max,
            rms_innovation: self.innovation.rms(),
            velocity_samples: self.velocity.count,
            max_velocity: self.velocity.max,
            rms_velocity: self.velocity.rms(),
            peak_velocity: self.peak_speed,
            max_velocity_pct: of_peak(self.velocity.max),
            rms_velocity_pct: of_peak(self.velocity.rms()),
            disturbance_samples: self.disturbance.count,
            disturbance_mean: self.disturbance.mean(),
            disturbance_rms: self.disturbance.rms(),
            disturbance_max: self.disturbance.max,
            unexplained_mean: self.unexplained.mean(),
            unexplained_rms: self.unexplained.rms(),
            unexplained_max: self.unexplained.max,
            not_applicable: NOT_APPLICABLE.iter().map(|s| s.to_string()).collect(),
        }
    }
}

/// The figures of a rigid axis's replay ([module docs](self)), after the convergence time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RigidAxisSummary {
    /// Samples whose position was judged.
    pub samples: u64,
    /// The observer's gain `L0` on the encoder.
    pub observer_gain: f64,
    /// Max |x0 − x̂0| (m).
    pub max_position: f64,
    /// RMS |x0 − x̂0| (m).
    pub rms_position: f64,
    /// Max |ν| (m), the one-step prediction error of the encoder.
    pub max_innovation: f64,
    /// RMS |ν| (m).
    pub rms_innovation: f64,
    /// Samples whose velocity was judged.
    pub velocity_samples: u64,
    /// Max |v − v̂0| (m/s), `v` the central difference of the encoder.
    pub max_velocity: f64,
    /// RMS |v − v̂0| (m/s).
    pub rms_velocity: f64,
    /// Peak |v| over the segments, before convergence included (m/s).
    pub peak_velocity: f64,
    /// Max velocity error, % of the peak velocity.
    pub max_velocity_pct: f64,
    /// RMS velocity error, % of the peak velocity.
    pub rms_velocity_pct: f64,
    /// Samples of the disturbance estimate.
    pub disturbance_samples: u64,
    /// Mean `d̂` (N).
    pub disturbance_mean: f64,
    /// RMS `d̂` (N).
    pub disturbance_rms: f64,
    /// Max |d̂| (N).
    pub disturbance_max: f64,
    /// Mean RFOB `f̂` on the identified actuator, the force it does not explain (N).
    pub unexplained_mean: f64,
    /// RMS of that force (N).
    pub unexplained_rms: f64,
    /// Max of its magnitude (N).
    pub unexplained_max: f64,
    /// What does not apply to a rigid axis, and why.
    pub not_applicable: Vec<String>,
}
