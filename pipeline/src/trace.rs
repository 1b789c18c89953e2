//! A recorded run of the simulated rig: what the rig measured, what it really did, and what
//! the controller commanded and estimated, one entry per sample.

use flexlab_model::ActuatorSample;
use serde::{Deserialize, Serialize};

/// Everything one in-process experiment produced, sample by sample.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Trace {
    /// Experiment name.
    pub name: String,
    /// Sampling period (s).
    pub ts: f64,
    /// Chain masses `n`.
    pub n: usize,
    /// Calibration mass on the mover during the run (kg).
    pub calibration_mass: f64,
    /// Whether the chain was attached.
    pub chain_attached: bool,
    /// Measured current per sample (A).
    pub current: Vec<f64>,
    /// Encoder position per sample (m).
    pub position: Vec<f64>,
    /// Drive velocity per sample (m/s).
    pub velocity: Vec<f64>,
    /// Auxiliary encoders, `n` per sample (ground truth only).
    pub aux: Vec<f64>,
    /// True state `[x0..xn, v0..vn]` per sample (ground truth only).
    pub truth: Vec<f64>,
    /// True reaction force per sample (N).
    pub true_reaction: Vec<f64>,
    /// Command computed at each sample (A, before the rig's limit).
    pub command: Vec<f64>,
    /// Whether the command was clipped at the current limit (by the law or the rig).
    pub saturated: Vec<bool>,
    /// State estimate per sample (flat, `2(n+1)` per sample) if the driver estimates.
    pub estimate: Vec<f64>,
    /// Reaction-force estimate per sample if the driver estimates.
    pub reaction_estimate: Vec<f64>,
}

impl Trace {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.current.len()
    }

    /// True when no sample was recorded.
    pub fn is_empty(&self) -> bool {
        self.current.is_empty()
    }

    /// State dimension `2(n+1)`.
    pub fn dim(&self) -> usize {
        2 * (self.n + 1)
    }

    /// Actuator sample `k` as the controller saw it.
    pub fn actuator(&self, k: usize) -> ActuatorSample {
        ActuatorSample {
            index: k as u64,
            time_ns: (k as f64 * self.ts * 1e9).round() as u64,
            current: self.current[k],
            position: self.position[k],
            velocity: self.velocity[k],
        }
    }

    /// True position of chain mass `j` (0 = actuator) over the run.
    pub fn true_position(&self, j: usize) -> Vec<f64> {
        let d = self.dim();
        self.truth.chunks_exact(d).map(|s| s[j]).collect()
    }

    /// Number of saturated samples.
    pub fn saturated_samples(&self) -> usize {
        self.saturated.iter().filter(|&&s| s).count()
    }
}
