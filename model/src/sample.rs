//! What the rig measures each sample (docs/method.md §2).
//!
//! Sample `k` is taken at `t_k = k·Ts`. The current measured at sample `k` is the current
//! that flowed over `[t_{k−1}, t_k)` plus measurement noise; the position is the
//! quantised encoder reading at `t_k`; the velocity is the drive's pseudo-differentiated
//! encoder position.

/// The actuator-side signals of one sample: all a controller may read.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ActuatorSample {
    /// Rig sample index `k`.
    pub index: u64,
    /// Sample time `t_k` in ns.
    pub time_ns: u64,
    /// Measured motor current over `[t_{k−1}, t_k)` (A).
    pub current: f64,
    /// Actuator encoder position `x0` (m), quantised.
    pub position: f64,
    /// Drive velocity `v0` (m/s): pseudo-differentiated quantised position.
    pub velocity: f64,
}

/// One complete sample of the rig: actuator side plus the auxiliary chain encoders
/// (ground truth only; no estimator or controller may read `aux`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SensorFrame {
    /// The actuator side.
    pub actuator: ActuatorSample,
    /// Auxiliary encoder positions of `m1..mn` (m), quantised.
    pub aux: Vec<f64>,
}
