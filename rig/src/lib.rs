//! The simulated rig (docs/method.md §1–§2): a linear motor driving a chain of masses
//! joined by springs and dampers, with the sensors and imperfections of the real one.
//!
//! ```text
//! (m_m + m_cal)·a0 = kf·i − f_reac − f_fric(v0) + f_ripple(x0)
//! f_reac   = k0·(x0 − x1) + b0·(v0 − v1)                 (0 when the chain is detached)
//! f_fric   = F_c·tanh(v0/v_c) + b_v·v0                    (smoothed Coulomb + viscous)
//! f_ripple = A·sin(2π·x0/p + φ)                           (cogging)
//! m_j·a_j  = k_{j−1}(x_{j−1} − x_j) + b_{j−1}(v_{j−1} − v_j) − k_j(x_j − x_{j+1}) − b_j(v_j − v_{j+1})
//! ```
//!
//! Integration: RK4 with `substeps` (≥ 10) sub-steps per sample under the held current.
//! Sensors at sample `k`: the current that flowed over `[t_{k−1}, t_k)` plus seeded
//! Gaussian noise; encoder positions quantised to the resolution; the drive velocity
//! `v_k = a_f·v_{k−1} + (1 − a_f)·(x_k − x_{k−1})/Ts` on the quantised actuator position.
//! Same configuration, seed and commands → bit-identical frames.

use flexlab_model::{ActuatorSample, ConfigError, RigConfig, SensorFrame, SimulatorConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The noise seed of experiment `experiment` on a rig whose configuration gives `seed`
/// (docs/method.md §1, "Noise per experiment"): the 64-bit FNV-1a hash of the experiment's
/// name (its UTF-8 bytes; offset basis `0xcbf2_9ce4_8422_2325`, prime `0x0100_0000_01b3`),
/// combined with the seed as `splitmix64(seed ^ splitmix64(fnv)) >> 1` (the shift keeps it a
/// TOML integer, ≤ 2⁶³ − 1, as a configuration's seed must be). Stable across platforms and
/// releases: the reference sessions depend on it.
pub fn experiment_seed(seed: u64, experiment: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in experiment.as_bytes() {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    splitmix64(seed ^ splitmix64(h)) >> 1
}

/// One step of SplitMix64 (Steele, Lea, Flood 2014): the finaliser of its output.
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// `cfg` as the rig that runs experiment `experiment`: the same configuration with the
/// simulator's seed replaced by [`experiment_seed`] (a configuration without a simulator
/// section is returned unchanged). Every in-process run of an experiment builds its rig
/// from this, so each experiment draws its own current-noise realisation.
pub fn experiment_config(cfg: &RigConfig, experiment: &str) -> RigConfig {
    let mut c = cfg.clone();
    if let Some(sim) = c.simulator.as_mut() {
        sim.seed = experiment_seed(sim.seed, experiment);
    }
    c
}

/// How the rig is set up for an experiment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigOptions {
    /// The chain is attached to the mover (false: unloaded actuator).
    pub chain_attached: bool,
    /// Calibration mass clamped on the mover (kg), 0 for none.
    pub calibration_mass: f64,
}

impl Default for RigOptions {
    fn default() -> Self {
        Self {
            chain_attached: true,
            calibration_mass: 0.0,
        }
    }
}

impl RigOptions {
    /// The unloaded actuator (chain detached), optionally with a calibration mass.
    pub fn unloaded(calibration_mass: f64) -> Self {
        Self {
            chain_attached: false,
            calibration_mass,
        }
    }
}

/// Errors building a rig.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("calibration mass {0} kg must be finite and ≥ 0")]
    CalibrationMass(f64),
}

/// The simulated rig. [`Rig::frame`] is the sample at `t_k`; [`Rig::step`] applies a
/// current command over `[t_k, t_{k+1})` and returns the sample at `t_{k+1}`.
#[derive(Debug, Clone)]
pub struct Rig {
    cfg: RigConfig,
    /// The configuration's simulator section (a real rig's description has none).
    sim: SimulatorConfig,
    opts: RigOptions,
    n: usize,
    mover_mass: f64,
    kf: f64,
    state: Vec<f64>,
    k1: Vec<f64>,
    k2: Vec<f64>,
    k3: Vec<f64>,
    k4: Vec<f64>,
    tmp: Vec<f64>,
    rng: ChaCha8Rng,
    index: u64,
    ts_ns: u64,
    a_f: f64,
    prev_position: f64,
    drive_velocity: f64,
    held_current: f64,
    saturated: bool,
    frame: SensorFrame,
}

impl Rig {
    /// A rig at rest at the origin. The configuration must be a simulated rig's (have its
    /// simulator section: [`RigConfig::simulator`]).
    pub fn new(cfg: &RigConfig, opts: RigOptions) -> Result<Self, RigError> {
        cfg.validate(&cfg.name)?;
        let sim = cfg.simulator("the simulated rig")?.clone();
        if !(opts.calibration_mass.is_finite() && opts.calibration_mass >= 0.0) {
            return Err(RigError::CalibrationMass(opts.calibration_mass));
        }
        let n = cfg.n();
        let dim = 2 * (n + 1);
        let seed = sim.seed;
        let mut rig = Self {
            cfg: cfg.clone(),
            sim,
            opts,
            n,
            mover_mass: cfg.true_mass() + opts.calibration_mass,
            kf: cfg.true_kf(),
            state: vec![0.0; dim],
            k1: vec![0.0; dim],
            k2: vec![0.0; dim],
            k3: vec![0.0; dim],
            k4: vec![0.0; dim],
            tmp: vec![0.0; dim],
            rng: ChaCha8Rng::seed_from_u64(seed),
            index: 0,
            ts_ns: (cfg.ts * 1e9).round() as u64,
            a_f: (-cfg.g_f * cfg.ts).exp(),
            prev_position: 0.0,
            drive_velocity: 0.0,
            held_current: 0.0,
            saturated: false,
            frame: SensorFrame {
                actuator: ActuatorSample::default(),
                aux: vec![0.0; n],
            },
        };
        rig.prev_position = rig.quantise(rig.state[0]);
        rig.measure();
        Ok(rig)
    }

    /// The configuration this rig simulates.
    pub fn config(&self) -> &RigConfig {
        &self.cfg
    }

    /// The set-up options.
    pub fn options(&self) -> RigOptions {
        self.opts
    }

    /// The sample at the current instant `t_k`.
    pub fn frame(&self) -> &SensorFrame {
        &self.frame
    }

    /// Current sample index `k`.
    pub fn index(&self) -> u64 {
        self.index
    }

    /// True state `[x0, x1..xn, v0, v1..vn]` at `t_k` (ground truth).
    pub fn true_state(&self) -> &[f64] {
        &self.state
    }

    /// True reaction force `k0·(x0 − x1) + b0·(v0 − v1)` at `t_k` (0 when detached).
    pub fn true_reaction_force(&self) -> f64 {
        reaction(&self.cfg, self.opts, self.n, &self.state)
    }

    /// The current (A) actually held over the last interval, after the limit.
    pub fn applied_current(&self) -> f64 {
        self.held_current
    }

    /// Whether the last command was clipped at the current limit.
    pub fn saturated(&self) -> bool {
        self.saturated
    }

    /// Apply `command` (A, clipped to the limit; non-finite commands count as 0) over
    /// `[t_k, t_{k+1})` and return the sample at `t_{k+1}`.
    pub fn step(&mut self, command: f64) -> &SensorFrame {
        let lim = self.cfg.current_limit;
        let c = if command.is_finite() { command } else { 0.0 };
        self.saturated = c.abs() > lim;
        self.held_current = c.clamp(-lim, lim);
        let h = self.cfg.ts / self.sim.substeps as f64;
        for _ in 0..self.sim.substeps {
            self.rk4(h);
        }
        self.index += 1;
        self.measure();
        &self.frame
    }

    fn quantise(&self, x: f64) -> f64 {
        let q = self.cfg.encoder_resolution;
        (x / q).round() * q
    }

    fn gaussian(&mut self) -> f64 {
        // Box–Muller on the seeded ChaCha8 stream; u1 in (0, 1].
        let u1: f64 = 1.0 - self.rng.random::<f64>();
        let u2: f64 = self.rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    fn measure(&mut self) {
        let noise = self.sim.current_noise_rms * self.gaussian();
        let x = self.quantise(self.state[0]);
        let ts = self.cfg.ts;
        if self.index > 0 {
            self.drive_velocity =
                self.a_f * self.drive_velocity + (1.0 - self.a_f) * (x - self.prev_position) / ts;
        }
        self.prev_position = x;
        self.frame.actuator = ActuatorSample {
            index: self.index,
            time_ns: self.index * self.ts_ns,
            current: self.held_current + noise,
            position: x,
            velocity: self.drive_velocity,
        };
        for j in 0..self.n {
            self.frame.aux[j] = self.quantise(self.state[j + 1]);
        }
    }

    fn rk4(&mut self, h: f64) {
        let dim = self.state.len();
        let p = Params {
            cfg: &self.cfg,
            truth: &self.sim.truth,
            opts: self.opts,
            n: self.n,
            mover_mass: self.mover_mass,
            kf: self.kf,
            current: self.held_current,
        };
        p.deriv(&self.state, &mut self.k1);
        for i in 0..dim {
            self.tmp[i] = self.state[i] + 0.5 * h * self.k1[i];
        }
        p.deriv(&self.tmp, &mut self.k2);
        for i in 0..dim {
            self.tmp[i] = self.state[i] + 0.5 * h * self.k2[i];
        }
        p.deriv(&self.tmp, &mut self.k3);
        for i in 0..dim {
            self.tmp[i] = self.state[i] + h * self.k3[i];
        }
        p.deriv(&self.tmp, &mut self.k4);
        for i in 0..dim {
            self.state[i] +=
                h / 6.0 * (self.k1[i] + 2.0 * self.k2[i] + 2.0 * self.k3[i] + self.k4[i]);
        }
    }
}

fn reaction(cfg: &RigConfig, opts: RigOptions, n: usize, s: &[f64]) -> f64 {
    if !opts.chain_attached {
        return 0.0;
    }
    let p = n + 1;
    cfg.chain.stiffness[0] * (s[0] - s[1]) + cfg.chain.damping[0] * (s[p] - s[p + 1])
}

struct Params<'a> {
    cfg: &'a RigConfig,
    truth: &'a flexlab_model::ActuatorTruth,
    opts: RigOptions,
    n: usize,
    mover_mass: f64,
    kf: f64,
    current: f64,
}

impl Params<'_> {
    fn deriv(&self, s: &[f64], ds: &mut [f64]) {
        let n = self.n;
        let p = n + 1;
        let t = self.truth;
        let (x0, v0) = (s[0], s[p]);
        let fric = t.coulomb * (v0 / t.coulomb_velocity).tanh() + t.viscous * v0;
        let ripple = t.ripple_amplitude
            * (2.0 * std::f64::consts::PI * x0 / t.ripple_pitch + t.ripple_phase).sin();
        let f_reac = reaction(self.cfg, self.opts, n, s);
        ds[..p].copy_from_slice(&s[p..2 * p]);
        ds[p] = (self.kf * self.current - f_reac - fric + ripple) / self.mover_mass;
        if !self.opts.chain_attached {
            for j in 1..p {
                ds[p + j] = 0.0;
            }
            return;
        }
        let k = &self.cfg.chain.stiffness;
        let b = &self.cfg.chain.damping;
        for j in 1..p {
            let left = k[j - 1] * (s[j - 1] - s[j]) + b[j - 1] * (s[p + j - 1] - s[p + j]);
            let right = if j < n {
                k[j] * (s[j] - s[j + 1]) + b[j] * (s[p + j] - s[p + j + 1])
            } else {
                0.0
            };
            ds[p + j] = (left - right) / self.cfg.chain.masses[j - 1];
        }
    }
}

#[cfg(test)]
mod tests;
