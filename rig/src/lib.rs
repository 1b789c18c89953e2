//! The simulated rig (docs/method.md §1–§2): a linear motor driving a chain of masses
//! joined by springs and dampers, with the sensors and imperfections of the real one.
//!
//! ```text
//! (m_m + m_cal)·a0 = kf·i − f_reac − f_fric(v0) + f_ripple(x0)
//! f_reac   = k0·(x0 − x1) + b0·(v0 − v1)                 (0 when the chain is detached)
//! f_fric   = F_c·tanh(v0/v_c) + b_v·v0 + c                (smoothed Coulomb + viscous; per
//!                                                          direction and an offset c where
//!                                                          the truth gives them)
//! f_ripple = A·sin(2π·x0/p + φ)                           (cogging)
//! m_j·a_j  = k_{j−1}(x_{j−1} − x_j) + b_{j−1}(v_{j−1} − v_j) − k_j(x_j − x_{j+1}) − b_j(v_j − v_{j+1})
//! ```
//!
//! Integration: RK4 with `substeps` (≥ 10) sub-steps per sample under the held current.
//! Sensors at sample `k`: the current that flowed over `[t_{k−1}, t_k)` plus seeded
//! Gaussian noise; encoder positions quantised to the resolution; the drive velocity
//! `v_k = a_f·v_{k−1} + (1 − a_f)·(x_k − x_{k−1})/Ts` on the quantised actuator position.
//! Same configuration, seed and commands → bit-identical frames.
//!
//! # Physics the model does not have (docs/method.md §1)
//!
//! A rig file's optional `[physics]` table ([`PhysicsConfig`]) adds, each option on its own:
//!
//! ```text
//! Stribeck    f_fric = (F_c + F_s·exp(−(v/v_s)²))·tanh(v/v_c) + b_v·v
//! current     di/dt = ω·(u − i) over each interval, u the held (delayed, clipped) command:
//!             i(t_k + τ) = u + (i(t_k) − u)·e^{−ω·τ}   (exact; RK4 sees i at its stage times)
//!             sensor at t_{k+1}: the interval's mean u + (i(t_k) − u)·(1 − e^{−ω·Ts})/(ω·Ts)
//! delay       u over [t_k, t_{k+1}) = clip(command sent after sample k − d), 0 for k < d
//! hardening   every link force k_j·δ·(1 + h·δ²) + b_j·δ̇, δ = x_j − x_{j+1}
//! mount       (m_m + m_cal)·a0 = kf·i − f_reac − f_fric(v0 − v_s) + f_ripple(x0 − x_s)
//!             m_s·a_s = −kf·i + f_fric(v0 − v_s) − f_ripple(x0 − x_s) − k_s·x_s − b_s·v_s
//!             actuator encoder: x0 − x_s (its scale is on the motor's base); auxiliary
//!             encoders and the ground truth: positions against the ground
//! ```
//!
//! Without the table (or with it empty) every frame is bit for bit what it always was.

use flexlab_model::physics::{Mount, Stribeck};
use flexlab_model::{
    ActuatorSample, ConfigError, PhysicsConfig, RigConfig, SensorFrame, SimulatorConfig,
};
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
    /// `[x0, x1..xn, v0, v1..vn]`, then `[x_s, v_s]` with a compliant mount.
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
    physics: Physics,
    /// The commands still in transit (`delay_samples` of them), oldest at `delay_next`.
    delay: Vec<f64>,
    delay_next: usize,
    /// The coil's current at `t_k` (the held current without a current loop).
    actual_current: f64,
    /// The coil current's mean over the last interval (what the sensor reports).
    interval_current: f64,
}

/// The `[physics]` options in force (all `None`: the rig of docs/method.md §1).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Physics {
    stribeck: Option<Stribeck>,
    bandwidth: Option<f64>,
    hardening: Option<f64>,
    mount: Option<Mount>,
}

impl Physics {
    fn of(p: Option<&PhysicsConfig>) -> Self {
        p.map_or_else(Self::default, |p| Self {
            stribeck: p.stribeck(),
            bandwidth: p.current_bandwidth,
            hardening: p.spring_hardening,
            mount: p.mount(),
        })
    }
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
        let physics = Physics::of(sim.physics.as_ref());
        let delay = vec![0.0; sim.physics.as_ref().map_or(0, PhysicsConfig::delay)];
        let dim = 2 * (n + 1) + if physics.mount.is_some() { 2 } else { 0 };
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
            physics,
            delay,
            delay_next: 0,
            actual_current: 0.0,
            interval_current: 0.0,
        };
        rig.prev_position = rig.quantise(rig.encoder_position());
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

    /// True state `[x0, x1..xn, v0, v1..vn]` at `t_k` (ground truth; positions against
    /// the ground, also with a compliant mount).
    pub fn true_state(&self) -> &[f64] {
        &self.state[..2 * (self.n + 1)]
    }

    /// The stator's position and velocity `(x_s, v_s)` at `t_k` on a rig with a compliant
    /// mount (`[physics]` `mount_*`), `None` otherwise.
    pub fn mount_state(&self) -> Option<(f64, f64)> {
        let p = 2 * (self.n + 1);
        self.physics
            .mount
            .map(|_| (self.state[p], self.state[p + 1]))
    }

    /// True reaction force `k0·(x0 − x1)·(1 + h·(x0 − x1)²) + b0·(v0 − v1)` at `t_k` (`h` the
    /// `[physics]` hardening, 0 without; 0 when detached).
    pub fn true_reaction_force(&self) -> f64 {
        reaction(
            &self.cfg,
            self.opts,
            self.n,
            self.physics.hardening,
            &self.state,
        )
    }

    /// The current command (A) held over the last interval: after the limit and, with a
    /// `[physics]` delay, the one sent `delay_samples` samples earlier. With a current
    /// loop the coil's current follows it ([`Rig::true_current`]).
    pub fn applied_current(&self) -> f64 {
        self.held_current
    }

    /// The coil's current (A) at `t_k`: [`Rig::applied_current`] without a current loop,
    /// its first-order lag with one.
    pub fn true_current(&self) -> f64 {
        self.actual_current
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
        let clipped = c.clamp(-lim, lim);
        self.held_current = if self.delay.is_empty() {
            clipped
        } else {
            let due = self.delay[self.delay_next];
            self.delay[self.delay_next] = clipped;
            self.delay_next = (self.delay_next + 1) % self.delay.len();
            due
        };
        let h = self.cfg.ts / self.sim.substeps as f64;
        let start = self.actual_current;
        for s in 0..self.sim.substeps {
            self.rk4(h, s as f64 * h, start);
        }
        let u = self.held_current;
        match self.physics.bandwidth {
            None => {
                self.actual_current = u;
                self.interval_current = u;
            }
            Some(w) => {
                let x = w * self.cfg.ts;
                self.actual_current = u + (start - u) * (-x).exp();
                // The mean of u + (start − u)·e^{−ω·τ} over the interval.
                self.interval_current = u + (start - u) * (-(-x).exp_m1() / x);
            }
        }
        self.index += 1;
        self.measure();
        &self.frame
    }

    /// What the actuator encoder reads before quantisation: `x0`, or `x0 − x_s` on a
    /// compliant mount.
    fn encoder_position(&self) -> f64 {
        match self.physics.mount {
            None => self.state[0],
            Some(_) => self.state[0] - self.state[2 * (self.n + 1)],
        }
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
        let x = self.quantise(self.encoder_position());
        let ts = self.cfg.ts;
        if self.index > 0 {
            self.drive_velocity =
                self.a_f * self.drive_velocity + (1.0 - self.a_f) * (x - self.prev_position) / ts;
        }
        self.prev_position = x;
        self.frame.actuator = ActuatorSample {
            index: self.index,
            time_ns: self.index * self.ts_ns,
            current: self.interval_current + noise,
            position: x,
            velocity: self.drive_velocity,
        };
        for j in 0..self.n {
            self.frame.aux[j] = self.quantise(self.state[j + 1]);
        }
    }

    /// One RK4 sub-step of length `h` starting `t0` into the interval; `start` is the coil
    /// current at the interval's start (used with a current loop only).
    fn rk4(&mut self, h: f64, t0: f64, start: f64) {
        let dim = self.state.len();
        let p = Params {
            cfg: &self.cfg,
            truth: &self.sim.truth,
            opts: self.opts,
            n: self.n,
            mover_mass: self.mover_mass,
            kf: self.kf,
            current: self.held_current,
            physics: self.physics,
            start_current: start,
        };
        p.deriv(&self.state, &mut self.k1, t0);
        for i in 0..dim {
            self.tmp[i] = self.state[i] + 0.5 * h * self.k1[i];
        }
        p.deriv(&self.tmp, &mut self.k2, t0 + 0.5 * h);
        for i in 0..dim {
            self.tmp[i] = self.state[i] + 0.5 * h * self.k2[i];
        }
        p.deriv(&self.tmp, &mut self.k3, t0 + 0.5 * h);
        for i in 0..dim {
            self.tmp[i] = self.state[i] + h * self.k3[i];
        }
        p.deriv(&self.tmp, &mut self.k4, t0 + h);
        for i in 0..dim {
            self.state[i] +=
                h / 6.0 * (self.k1[i] + 2.0 * self.k2[i] + 2.0 * self.k3[i] + self.k4[i]);
        }
    }
}

/// A link's force `k·δ + b·δ̇`, or `k·δ·(1 + h·δ²) + b·δ̇` with hardening `h`.
fn link_force(k: f64, b: f64, hardening: Option<f64>, dx: f64, dv: f64) -> f64 {
    match hardening {
        None => k * dx + b * dv,
        Some(h) => k * dx * (1.0 + h * dx * dx) + b * dv,
    }
}

fn reaction(cfg: &RigConfig, opts: RigOptions, n: usize, hardening: Option<f64>, s: &[f64]) -> f64 {
    if !opts.chain_attached || n == 0 {
        // Detached, or a rigid axis (no chain: the mover alone, docs/method.md §10).
        return 0.0;
    }
    let p = n + 1;
    link_force(
        cfg.chain.stiffness[0],
        cfg.chain.damping[0],
        hardening,
        s[0] - s[1],
        s[p] - s[p + 1],
    )
}

struct Params<'a> {
    cfg: &'a RigConfig,
    truth: &'a flexlab_model::ActuatorTruth,
    opts: RigOptions,
    n: usize,
    mover_mass: f64,
    kf: f64,
    /// The held command `u` of the interval.
    current: f64,
    physics: Physics,
    /// The coil current at the interval's start (current loop only).
    start_current: f64,
}

impl Params<'_> {
    /// The coil current `tau` into the interval: `u`, or `u + (i(t_k) − u)·e^{−ω·τ}`.
    fn current_at(&self, tau: f64) -> f64 {
        match self.physics.bandwidth {
            None => self.current,
            Some(w) => self.current + (self.start_current - self.current) * (-w * tau).exp(),
        }
    }

    /// The mover's friction at (relative) velocity `v`.
    fn friction(&self, v: f64) -> f64 {
        let t = self.truth;
        // Per direction where the truth gives the backward levels (the same values where
        // it does not: a symmetric rig's bits are those it always had).
        let (coulomb, viscous) = t.friction_at(v);
        match self.physics.stribeck {
            None => coulomb * (v / t.coulomb_velocity).tanh() + viscous * v,
            Some(s) => {
                let r = v / s.velocity;
                (coulomb + s.force * (-r * r).exp()) * (v / t.coulomb_velocity).tanh() + viscous * v
            }
        }
    }

    fn deriv(&self, s: &[f64], ds: &mut [f64], tau: f64) {
        let n = self.n;
        let p = n + 1;
        let t = self.truth;
        // Friction and cogging act between mover and stator: the ground without a mount.
        let (x0, v0) = match self.physics.mount {
            None => (s[0], s[p]),
            Some(_) => (s[0] - s[2 * p], s[p] - s[2 * p + 1]),
        };
        let fric = self.friction(v0);
        let ripple = t.ripple_amplitude
            * (2.0 * std::f64::consts::PI * x0 / t.ripple_pitch + t.ripple_phase).sin();
        let f_reac = reaction(self.cfg, self.opts, n, self.physics.hardening, s);
        let force = self.kf * self.current_at(tau);
        ds[..p].copy_from_slice(&s[p..2 * p]);
        let mover_force = force - f_reac - fric + ripple;
        // The constant force against the mover, where the truth has one.
        let mover_force = if t.offset == 0.0 {
            mover_force
        } else {
            mover_force - t.offset
        };
        ds[p] = mover_force / self.mover_mass;
        if let Some(m) = self.physics.mount {
            let (xs, vs) = (s[2 * p], s[2 * p + 1]);
            ds[2 * p] = vs;
            ds[2 * p + 1] = (-force + fric - ripple - m.stiffness * xs - m.damping * vs) / m.mass;
        }
        if !self.opts.chain_attached {
            for j in 1..p {
                ds[p + j] = 0.0;
            }
            return;
        }
        let k = &self.cfg.chain.stiffness;
        let b = &self.cfg.chain.damping;
        let hard = self.physics.hardening;
        for j in 1..p {
            let left = link_force(
                k[j - 1],
                b[j - 1],
                hard,
                s[j - 1] - s[j],
                s[p + j - 1] - s[p + j],
            );
            let right = if j < n {
                link_force(k[j], b[j], hard, s[j] - s[j + 1], s[p + j] - s[p + j + 1])
            } else {
                0.0
            };
            ds[p + j] = (left - right) / self.cfg.chain.masses[j - 1];
        }
    }
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod physics_tests;
