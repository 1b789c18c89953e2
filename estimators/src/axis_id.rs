//! Identification of a rigid axis with a known force constant (docs/method.md §4.1).
//!
//! The model of one rigid axis (no chain, no cogging) driven by a force `kf·u`, `kf`
//! known from separate tests (a data-sheet constant, with its σ):
//!
//! ```text
//! kf·u = M·q̈ + f(q̇) + c
//! symmetric:   f(q̇) = F_v·q̇ + F_c·s(q̇)
//! asymmetric:  f(q̇) = F_v+·max(q̇, 0) + F_v−·min(q̇, 0) + F_c+·max(s(q̇), 0) + F_c−·min(s(q̇), 0)
//! s(q̇) = clamp(q̇/v_0, −1, 1)                (the sign, a linear ramp inside the rest band v_0)
//! ```
//!
//! so for motion in the negative direction the Coulomb force is `−F_c−` (both `F_c±` are
//! positive magnitudes). The method is IDIM-LS, inverse dynamics with parallel filtering:
//!
//! 1. align the drive signal to the sample instants (docs/method.md §2): the second
//!    central difference of the position at `t_k` sees the mean force over
//!    `[t_{k−1}, t_{k+1})`, `F̄_k = kf·(u_{k−1} + u_k)/2` for a command held over the next
//!    interval and `kf·(u_k + u_{k+1})/2` for a measured interval current;
//! 2. low-pass the position with a zero-phase (forward–backward) Butterworth `H` at
//!    [`AxisIdConfig::cutoff_hz`] and take the central second difference for `q̈`;
//! 3. build the friction columns from a wider-band velocity `q̇_G` (the same filter at
//!    [`AxisIdConfig::velocity_cutoff_factor`]·f_c, central difference) and pass them and
//!    `F̄` through the same `H` (parallel filtering), drop the filter's edges, decimate
//!    every column by [`AxisIdConfig::decimation`];
//! 4. ordinary least squares on the column-scaled regressor, σ the batch-means sandwich
//!    of §4, the propagated σ of `kf` (every unknown scales with `kf`) and the spread over
//!    the assumed rest band `v_0/2 … 2·v_0`;
//! 5. symmetric against asymmetric friction by a Wald test on `(F_v+ − F_v−, F_c+ − F_c−)`
//!    with the sandwich covariance ([`FrictionChoice::Auto`]), or as the caller forces it.
//!
//! On moving samples `max(s, 0) − min(s, 0) = 1`: asymmetric Coulomb levels and the offset
//! are separated only by the samples inside the rest band, where the model's force is the
//! offset (docs/method.md §4.1 says what that means on a real axis with stiction).
//!
//! Pure and deterministic; every input is validated and every failure is an
//! [`AxisIdError`] naming the run, never a panic.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::filters::zero_phase::Butter2;
use crate::regression::{scaled_least_squares, LsFit};

/// What the drive signal `u_k` of sample `k` is, in time (docs/method.md §2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DriveTiming {
    /// A measured interval value: the mean over `[t_{k−1}, t_k)` (flexlab's current sensor).
    IntervalCurrent,
    /// A command held over `[t_k, t_{k+1})` (a controller's output, EMPS's `vir`).
    HeldCommand,
}

/// One recorded run of the axis.
#[derive(Debug, Clone, Copy)]
pub struct AxisRun<'a> {
    /// Name used in errors (a file or session name).
    pub name: &'a str,
    /// Encoder position per sample (m).
    pub position: &'a [f64],
    /// The force-producing drive signal per sample (a current in A, a voltage in V, …).
    pub drive: &'a [f64],
    /// When `drive` acts.
    pub timing: DriveTiming,
    /// Known force constant (N per unit of `drive`), > 0.
    pub kf: f64,
    /// One-σ of `kf` (same unit), ≥ 0. Runs with the same `kf` and σ (bit for bit) are one
    /// drive: their `kf` error is common; others are independent.
    pub kf_sigma: f64,
    /// Sampling period (s).
    pub ts: f64,
}

/// Which friction law to report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum FrictionChoice {
    /// Asymmetric when the Wald test rejects symmetry at [`AxisIdConfig::significance`].
    Auto,
    Symmetric,
    Asymmetric,
}

impl std::str::FromStr for FrictionChoice {
    type Err = String;

    /// `auto`, `symmetric` or `asymmetric` (the spelling of `flexlab identify --friction`).
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "symmetric" => Ok(Self::Symmetric),
            "asymmetric" => Ok(Self::Asymmetric),
            other => Err(format!(
                "friction `{other}`: one of auto, symmetric, asymmetric"
            )),
        }
    }
}

/// The friction law that was identified.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum FrictionModel {
    Symmetric,
    Asymmetric,
}

/// Settings of the identification (docs/method.md §4.1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisIdConfig {
    /// Corner of the zero-phase Butterworth on position and force (Hz); below the Nyquist
    /// frequency of every run.
    pub cutoff_hz: f64,
    /// Keep every `decimation`-th filtered sample; 0: `⌊1/(5·f_c·Ts)⌋` (at least 1), so the
    /// decimated rate is at least five times the corner.
    pub decimation: usize,
    /// The friction columns are built from a wider-band velocity `q̇_G` (the same
    /// zero-phase Butterworth at this factor times the corner, at most 0.4/Ts) and then
    /// filtered like the force: the sign of the narrow-band velocity would switch later and
    /// slower than the filtered force does at every start and stop.
    pub velocity_cutoff_factor: f64,
    /// Half-width of the rest band `v_0` as a fraction of the largest speed `|q̇_G|` over
    /// all runs; inside it the sign regressor is the ramp `q̇_G/v_0`.
    pub rest_fraction: f64,
    /// Block length of the batch-means σ (s).
    pub sigma_block_s: f64,
    /// Symmetric, asymmetric, or chosen by the Wald test.
    pub friction: FrictionChoice,
    /// Level α of the Wald test (asymmetric when its p-value is below α).
    pub significance: f64,
}

/// The default corner as a multiple of the axis's closed-loop bandwidth
/// ([`AxisIdConfig::for_bandwidth`]).
pub const CUTOFF_PER_BANDWIDTH: f64 = 2.0;

/// Filter edges dropped at each end of a run, in periods of the corner (`⌈3/(f_c·Ts)⌉`
/// samples): the forward–backward filter starts and ends in the steady state of the end
/// sample, which a moving axis is not in.
pub const EDGE_PERIODS: f64 = 3.0;

/// The rest band's width is uncertain by this factor either way ([`Estimate::sigma_rest_band`]).
pub const REST_BAND_FACTOR: f64 = 2.0;

/// Fewest decimated rows a run must give.
pub const MIN_ROWS: usize = 20;

impl AxisIdConfig {
    /// The defaults for an axis whose position loop has a bandwidth of `bandwidth_hz`:
    /// corner [`CUTOFF_PER_BANDWIDTH`]·bandwidth, the friction columns' velocity at four times
    /// that, automatic decimation, a rest band of 0.1 % of the peak speed, σ blocks of 0.5 s, friction chosen at α = 1 %.
    pub fn for_bandwidth(bandwidth_hz: f64) -> Self {
        Self {
            cutoff_hz: CUTOFF_PER_BANDWIDTH * bandwidth_hz,
            decimation: 0,
            velocity_cutoff_factor: 4.0,
            rest_fraction: 0.001,
            sigma_block_s: 0.5,
            friction: FrictionChoice::Auto,
            significance: 0.01,
        }
    }

    /// The decimation factor used at period `ts`.
    pub fn decimation_at(&self, ts: f64) -> usize {
        if self.decimation > 0 {
            return self.decimation;
        }
        // `as` saturates (NaN gives 0): at least 1.
        (((1.0 / (5.0 * self.cutoff_hz * ts)).floor()) as usize).max(1)
    }

    fn validate(&self) -> Result<(), AxisIdError> {
        let bad = |what: String| Err(AxisIdError::Config(what));
        if !(self.cutoff_hz.is_finite() && self.cutoff_hz > 0.0) {
            return bad(format!(
                "cutoff_hz = {} (must be finite, > 0)",
                self.cutoff_hz
            ));
        }
        if !(self.velocity_cutoff_factor.is_finite() && self.velocity_cutoff_factor >= 1.0) {
            return bad(format!(
                "velocity_cutoff_factor = {} (must be finite, ≥ 1)",
                self.velocity_cutoff_factor
            ));
        }
        if !(self.rest_fraction.is_finite() && self.rest_fraction > 0.0 && self.rest_fraction < 1.0)
        {
            return bad(format!(
                "rest_fraction = {} (must be in (0, 1))",
                self.rest_fraction
            ));
        }
        if !(self.sigma_block_s.is_finite() && self.sigma_block_s > 0.0) {
            return bad(format!(
                "sigma_block_s = {} (must be finite, > 0)",
                self.sigma_block_s
            ));
        }
        if !(self.significance > 0.0 && self.significance < 1.0) {
            return bad(format!(
                "significance = {} (must be in (0, 1))",
                self.significance
            ));
        }
        Ok(())
    }
}

/// Errors of the axis identification; each names the run(s) and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AxisIdError {
    #[error("no runs given")]
    NoRuns,
    #[error("configuration: {0}")]
    Config(String),
    #[error("run `{run}`: position has {position} samples, drive has {drive} (must be equal)")]
    Lengths {
        run: String,
        position: usize,
        drive: usize,
    },
    #[error("run `{run}`: sample {index} of `{field}` is {value} (not finite)")]
    NotFinite {
        run: String,
        field: &'static str,
        index: usize,
        value: f64,
    },
    #[error("run `{run}`: {what}")]
    InvalidRun { run: String, what: String },
    #[error(
        "run `{run}`: {len} samples, need at least {min} (two filter edges and {MIN_ROWS} \
         decimated rows)"
    )]
    TooShort { run: String, len: usize, min: usize },
    #[error(
        "runs {runs}: the regression is singular: the excitation does not determine {unknown}"
    )]
    Singular { runs: String, unknown: String },
}

/// An identified value with its one-σ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    pub value: f64,
    /// Total one-σ: `√(σ_regression² + σ_kf² + σ_rest_band²)`.
    pub sigma: f64,
    /// The batch-means sandwich σ of the regression (docs/method.md §4, §4.1).
    pub sigma_regression: f64,
    /// The share of the force constant's σ (the estimate scales with `kf`).
    pub sigma_kf: f64,
    /// The share of the rest band's width, assumed and not identified: the spread of the
    /// estimate over `v_0/2 … 2·v_0` over √12 (as §4 treats its smoothing velocity).
    pub sigma_rest_band: f64,
}

/// The identified friction, in the law that was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum FrictionEstimate {
    /// `F_v·q̇ + F_c·s(q̇)`.
    Symmetric {
        coulomb: Estimate,
        viscous: Estimate,
    },
    /// Per direction of motion; `F_c−` is the magnitude of the Coulomb force for `q̇ < 0`.
    Asymmetric {
        coulomb_pos: Estimate,
        coulomb_neg: Estimate,
        viscous_pos: Estimate,
        viscous_neg: Estimate,
        /// `F_c+ + c`: the force at `q̇ → 0+` (viscous aside). Motion alone determines
        /// it; `F_c+` and `c` apart need samples at rest (docs/method.md §4.1).
        level_pos: Estimate,
        /// `F_c− − c`: the magnitude of the force at `q̇ → 0−`, determined by motion alone.
        level_neg: Estimate,
    },
}

/// The Wald test of symmetric friction inside the asymmetric fit:
/// `W = dᵀ·(R·C·Rᵀ)⁻¹·d`, `d = (F_v+ − F_v−, F_c+ − F_c−)`, `C` the regression's sandwich
/// covariance (a common `kf` scale can neither make nor remove an asymmetry), `χ²` with two
/// degrees of freedom under symmetry: `p = exp(−W/2)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AsymmetryTest {
    pub statistic: f64,
    pub dof: usize,
    pub p_value: f64,
    /// The level α it was judged at.
    pub level: f64,
    /// `p < α`: the data reject symmetric friction.
    pub asymmetric: bool,
}

/// The identified axis as plain numbers: what [`force_error`] evaluates. A symmetric law
/// has equal values per direction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisModel {
    pub mass: f64,
    pub coulomb_pos: f64,
    pub coulomb_neg: f64,
    pub viscous_pos: f64,
    pub viscous_neg: f64,
    pub offset: f64,
    /// Half-width of the rest band `v_0` (m/s) the sign ramp used.
    pub rest_velocity: f64,
    pub friction: FrictionModel,
}

impl AxisModel {
    /// The model's force `M·q̈ + f(q̇) + c` (N).
    pub fn force(&self, acc: f64, vel: f64) -> f64 {
        let s = ramp_sign(vel, self.rest_velocity);
        self.mass * acc
            + self.viscous_pos * vel.max(0.0)
            + self.viscous_neg * vel.min(0.0)
            + self.coulomb_pos * s.max(0.0)
            + self.coulomb_neg * s.min(0.0)
            + self.offset
    }
}

/// Result of [`identify_axis`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisIdentification {
    pub model: AxisModel,
    /// Equivalent moving mass (kg).
    pub mass: Estimate,
    pub friction: FrictionEstimate,
    /// Constant force offset (N).
    pub offset: Estimate,
    /// What the caller asked for.
    pub choice: FrictionChoice,
    /// The Wald test, where the asymmetric fit exists (also when the law was forced).
    pub test: Option<AsymmetryTest>,
    /// Condition number of the column-scaled regressor of the chosen law.
    pub condition_number: f64,
    /// `100·‖F − F̂‖/‖F‖` over the rows used, `F` the filtered, decimated `kf·u`.
    pub residual_pct: f64,
    /// Rows of the regression (after edges and decimation, all runs).
    pub samples: usize,
    /// Of them, rows inside the rest band `|q̇_G| < v_0`: what separates the offset from
    /// asymmetric Coulomb levels.
    pub rest_rows: usize,
    /// `"IDIM-LS"`: inverse dynamics, parallel zero-phase filtering, least squares.
    pub method: String,
    pub cutoff_hz: f64,
    /// Decimation factor of each run, in order.
    pub decimation: Vec<usize>,
}

/// The sign regressor: `clamp(v/v_0, −1, 1)`.
fn ramp_sign(v: f64, v0: f64) -> f64 {
    if v0 > 0.0 {
        (v / v0).clamp(-1.0, 1.0)
    } else if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// One run after the linear steps: the filtered force and acceleration on the kept
/// (decimated) rows, and the wide-band velocity on every sample.
struct Prepared {
    acc: Vec<f64>,
    force: Vec<f64>,
    /// `q̇_G`, the velocity the friction columns are built from (every sample).
    vel_wide: Vec<f64>,
    /// Peak `|q̇_G|` over the rows kept (between the edges).
    peak: f64,
    /// The kept sample indices.
    rows: Vec<usize>,
    decimation: usize,
}

/// The regression's columns of one run on the kept rows, each through the same zero-phase
/// low-pass as the force: `H·q̈`, `H[max(q̇_G, 0)]`, `H[min(q̇_G, 0)]`, `H[max(s, 0)]`,
/// `H[min(s, 0)]`, and `H·F̄`.
struct Filtered {
    acc: Vec<f64>,
    vel_pos: Vec<f64>,
    vel_neg: Vec<f64>,
    sign_pos: Vec<f64>,
    sign_neg: Vec<f64>,
    force: Vec<f64>,
    decimation: usize,
}

fn edge_samples(cfg: &AxisIdConfig, ts: f64) -> usize {
    // `as` saturates: an absurdly low corner asks for more samples than any run has.
    ((EDGE_PERIODS / (cfg.cutoff_hz * ts)).ceil() as usize).max(1)
}

fn check_run(run: &AxisRun<'_>, cfg: &AxisIdConfig) -> Result<(), AxisIdError> {
    let name = || run.name.to_string();
    if run.position.len() != run.drive.len() {
        return Err(AxisIdError::Lengths {
            run: name(),
            position: run.position.len(),
            drive: run.drive.len(),
        });
    }
    let invalid = |what: String| Err(AxisIdError::InvalidRun { run: name(), what });
    if !(run.ts.is_finite() && run.ts > 0.0) {
        return invalid(format!("ts = {} (must be finite, > 0)", run.ts));
    }
    if !(run.kf.is_finite() && run.kf > 0.0) {
        return invalid(format!("kf = {} (must be finite, > 0)", run.kf));
    }
    if !(run.kf_sigma.is_finite() && run.kf_sigma >= 0.0) {
        return invalid(format!("kf_sigma = {} (must be finite, ≥ 0)", run.kf_sigma));
    }
    if cfg.cutoff_hz * run.ts >= 0.45 {
        return invalid(format!(
            "cutoff {} Hz is not below the Nyquist frequency {} Hz (× 0.9)",
            cfg.cutoff_hz,
            0.5 / run.ts
        ));
    }
    let edge = edge_samples(cfg, run.ts);
    let d = cfg.decimation_at(run.ts);
    let min = edge
        .saturating_mul(2)
        .saturating_add(d.saturating_mul(MIN_ROWS))
        .saturating_add(2);
    if run.position.len() < min {
        return Err(AxisIdError::TooShort {
            run: name(),
            len: run.position.len(),
            min,
        });
    }
    for (field, s) in [("position", run.position), ("drive", run.drive)] {
        if let Some((index, &value)) = s.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(AxisIdError::NotFinite {
                run: name(),
                field,
                index,
                value,
            });
        }
    }
    Ok(())
}

/// The corner of the wide-band velocity `q̇_G` ([`AxisIdConfig::velocity_cutoff_factor`]
/// times the corner, at most 0.4/Ts).
fn wide_cutoff(cfg: &AxisIdConfig, ts: f64) -> f64 {
    (cfg.velocity_cutoff_factor * cfg.cutoff_hz).min(0.4 / ts)
}

/// Steps 1–3 of the module doc on one (checked) run, the linear part; an overflow (finite
/// samples whose differences or filtered values are not) is an error, not a NaN in the
/// regression.
fn prepare_run(run: &AxisRun<'_>, cfg: &AxisIdConfig) -> Result<Prepared, AxisIdError> {
    let n = run.position.len();
    let ts = run.ts;
    let lp = Butter2::new(cfg.cutoff_hz, ts);
    let wide = Butter2::new(wide_cutoff(cfg, ts), ts);
    // Relative to the first sample: the filters are linear, and small numbers keep the
    // second differences' rounding small.
    let q0 = run.position[0];
    let raw: Vec<f64> = run.position.iter().map(|x| x - q0).collect();
    let mut q = raw.clone();
    lp.filtfilt(&mut q);
    let mut qw = raw;
    wide.filtfilt(&mut qw);
    let central = |x: &[f64], k: usize| {
        let (lo, hi) = (k.saturating_sub(1), (k + 1).min(n - 1));
        (x[hi] - x[lo]) / ((hi - lo).max(1) as f64 * ts)
    };
    let vel_wide: Vec<f64> = (0..n).map(|k| central(&qw, k)).collect();
    // F̄_k: the mean force over [t_{k−1}, t_{k+1}), the span the second central difference
    // at t_k sees (docs/method.md §2, §4.1); the end samples take their one neighbour.
    let u = run.drive;
    let mut force: Vec<f64> = (0..n)
        .map(|k| {
            let (a, b) = match run.timing {
                DriveTiming::HeldCommand => (u[k.saturating_sub(1)], u[k]),
                DriveTiming::IntervalCurrent => (u[k], u[(k + 1).min(n - 1)]),
            };
            run.kf * 0.5 * (a + b)
        })
        .collect();
    lp.filtfilt(&mut force);
    let edge = edge_samples(cfg, ts);
    let d = cfg.decimation_at(ts);
    let (mut acc, mut f, mut rows) = (Vec::new(), Vec::new(), Vec::new());
    let mut peak = 0.0f64;
    let mut k = edge.max(1);
    while k.saturating_add(edge) < n && k + 1 < n {
        acc.push((q[k + 1] - 2.0 * q[k] + q[k - 1]) / (ts * ts));
        f.push(force[k]);
        rows.push(k);
        k = k.saturating_add(d);
    }
    for v in &vel_wide[edge.min(n)..n.saturating_sub(edge)] {
        peak = peak.max(v.abs());
    }
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    if !(finite(&acc) && finite(&vel_wide) && finite(&f) && peak.is_finite()) {
        return Err(AxisIdError::InvalidRun {
            run: run.name.to_string(),
            what: "the filtered position or force overflows (samples too large)".into(),
        });
    }
    Ok(Prepared {
        acc,
        force: f,
        vel_wide,
        peak,
        rows,
        decimation: d,
    })
}

/// Step 3's parallel filtering of the friction columns: built from `q̇_G` on every sample,
/// then through the force's low-pass, then kept on the same rows.
fn friction_columns(p: &Prepared, v0: f64, cfg: &AxisIdConfig, ts: f64) -> Filtered {
    let lp = Butter2::new(cfg.cutoff_hz, ts);
    let column = |g: &dyn Fn(f64) -> f64| {
        let mut c: Vec<f64> = p.vel_wide.iter().map(|&v| g(v)).collect();
        lp.filtfilt(&mut c);
        p.rows.iter().map(|&k| c[k]).collect::<Vec<f64>>()
    };
    Filtered {
        acc: p.acc.clone(),
        vel_pos: column(&|v| v.max(0.0)),
        vel_neg: column(&|v| v.min(0.0)),
        sign_pos: column(&|v| ramp_sign(v, v0).max(0.0)),
        sign_neg: column(&|v| ramp_sign(v, v0).min(0.0)),
        force: p.force.clone(),
        decimation: p.decimation,
    }
}

/// Unknowns of each law, in column order.
const SYMMETRIC: [&str; 4] = ["mass", "viscous", "coulomb", "offset"];
const ASYMMETRIC: [&str; 6] = [
    "mass",
    "viscous_pos",
    "viscous_neg",
    "coulomb_pos",
    "coulomb_neg",
    "offset",
];

fn regressor(runs: &[Filtered], law: FrictionModel) -> (DMatrix<f64>, DVector<f64>) {
    let rows: usize = runs.iter().map(|r| r.acc.len()).sum();
    let cols = match law {
        FrictionModel::Symmetric => 4,
        FrictionModel::Asymmetric => 6,
    };
    let mut a = DMatrix::zeros(rows, cols);
    let mut b = DVector::zeros(rows);
    let mut row = 0;
    for r in runs {
        for k in 0..r.acc.len() {
            let (acc, vp, vn, sp, sn) = (
                r.acc[k],
                r.vel_pos[k],
                r.vel_neg[k],
                r.sign_pos[k],
                r.sign_neg[k],
            );
            // The symmetric columns are the sums: the filter is linear.
            let entries: &[f64] = match law {
                FrictionModel::Symmetric => &[acc, vp + vn, sp + sn, 1.0],
                FrictionModel::Asymmetric => &[acc, vp, vn, sp, sn, 1.0],
            };
            for (c, &e) in entries.iter().enumerate() {
                a[(row, c)] = e;
            }
            b[row] = r.force[k];
            row += 1;
        }
    }
    (a, b)
}

struct LawFit {
    law: FrictionModel,
    fit: LsFit,
    /// Covariance from the force constants' σ.
    kf_cov: DMatrix<f64>,
    residual_pct: f64,
    /// Rows whose `|q̇_G|` is inside the rest band.
    rest_rows: usize,
    /// `θ(v_0·f) − θ(v_0/f)`, `f` = [`REST_BAND_FACTOR`] (zero until set).
    rest_shift: DVector<f64>,
}

fn run_names(runs: &[AxisRun<'_>]) -> String {
    runs.iter()
        .map(|r| format!("`{}`", r.name))
        .collect::<Vec<_>>()
        .join(", ")
}

fn fit_law(
    runs: &[AxisRun<'_>],
    prepared: &[Prepared],
    law: FrictionModel,
    v0: f64,
    cfg: &AxisIdConfig,
) -> Result<LawFit, AxisIdError> {
    let filtered: Vec<Filtered> = prepared
        .iter()
        .zip(runs)
        .map(|(p, r)| friction_columns(p, v0, cfg, r.ts))
        .collect();
    let filtered = &filtered[..];
    let names: &[&str] = match law {
        FrictionModel::Symmetric => &SYMMETRIC,
        FrictionModel::Asymmetric => &ASYMMETRIC,
    };
    let singular = |column: Option<usize>| AxisIdError::Singular {
        runs: run_names(runs),
        unknown: column
            .and_then(|i| names.get(i))
            .map_or_else(|| "the parameters".to_string(), |s| s.to_string()),
    };
    let (a, b) = regressor(filtered, law);
    let segments: Vec<usize> = filtered.iter().map(|f| f.acc.len()).collect();
    // Blocks of `sigma_block_s` in decimated rows of the first run (all runs of one axis
    // are normally sampled alike).
    let block = {
        let (ts, d) = (runs[0].ts, filtered[0].decimation as f64);
        let n = (cfg.sigma_block_s / (ts * d)).round();
        if n.is_finite() && n >= 1.0 {
            n as usize
        } else {
            1
        }
    };
    let fit = scaled_least_squares(&a, &b, &segments, block).map_err(|e| singular(e.column))?;
    // kf: every row of a run is kf·(its drive); a relative error ε of one drive's kf moves
    // θ by the least-squares solution of ε·b on that drive's rows (for one drive: ε·θ).
    let cols = a.ncols();
    let mut kf_cov = DMatrix::zeros(cols, cols);
    let mut done = vec![false; runs.len()];
    for i in 0..runs.len() {
        if done[i] {
            continue;
        }
        let key = (runs[i].kf.to_bits(), runs[i].kf_sigma.to_bits());
        let mut db = DVector::zeros(b.len());
        let mut row = 0;
        for (j, r) in runs.iter().enumerate() {
            let len = segments[j];
            if (r.kf.to_bits(), r.kf_sigma.to_bits()) == key {
                done[j] = true;
                let rel = r.kf_sigma / r.kf;
                for k in row..row + len {
                    db[k] = b[k] * rel;
                }
            }
            row += len;
        }
        if db.iter().all(|v| *v == 0.0) {
            continue;
        }
        let shift = scaled_least_squares(&a, &db, &segments, block)
            .map_err(|e| singular(e.column))?
            .theta;
        kf_cov += &shift * shift.transpose();
    }
    let bn = b.norm();
    let residual_pct = if bn > 0.0 {
        100.0 * fit.residual.norm() / bn
    } else {
        f64::INFINITY
    };
    let rest_rows = prepared
        .iter()
        .map(|p| p.rows.iter().filter(|&&k| p.vel_wide[k].abs() < v0).count())
        .sum();
    Ok(LawFit {
        law,
        fit,
        kf_cov,
        residual_pct,
        rest_rows,
        rest_shift: DVector::zeros(cols),
    })
}

/// The estimate of `Σ w_j·θ_j` (one unknown, or a sum such as `F_c+ + c`).
fn estimate(f: &LawFit, w: &[(usize, f64)]) -> Estimate {
    let quad = |m: &DMatrix<f64>| {
        let mut v = 0.0;
        for &(i, a) in w {
            for &(j, b) in w {
                v += a * b * m[(i, j)];
            }
        }
        v.max(0.0).sqrt()
    };
    let value = w.iter().map(|&(j, a)| a * f.fit.theta[j]).sum();
    let (sr, sk) = (quad(&f.fit.cov), quad(&f.kf_cov));
    let sb = w
        .iter()
        .map(|&(j, a)| a * f.rest_shift[j])
        .sum::<f64>()
        .abs()
        / 12f64.sqrt();
    Estimate {
        value,
        sigma: sr.hypot(sk).hypot(sb),
        sigma_regression: sr,
        sigma_kf: sk,
        sigma_rest_band: sb,
    }
}

fn wald(f: &LawFit, level: f64) -> Option<AsymmetryTest> {
    let t = &f.fit.theta;
    let c = &f.fit.cov;
    // R picks the differences (1 − 2) and (3 − 4) of the asymmetric unknowns.
    let d = [t[1] - t[2], t[3] - t[4]];
    let v = |i: usize, j: usize, k: usize, l: usize| c[(i, k)] - c[(i, l)] - c[(j, k)] + c[(j, l)];
    let (s11, s12, s22) = (v(1, 2, 1, 2), v(1, 2, 3, 4), v(3, 4, 3, 4));
    let det = s11 * s22 - s12 * s12;
    if !(det > 0.0 && det.is_finite()) {
        return None;
    }
    let w = (s22 * d[0] * d[0] - 2.0 * s12 * d[0] * d[1] + s11 * d[1] * d[1]) / det;
    let p = (-0.5 * w).exp();
    Some(AsymmetryTest {
        statistic: w,
        dof: 2,
        p_value: p,
        level,
        asymmetric: p < level,
    })
}

/// Identify the axis from one or more runs (docs/method.md §4.1): IDIM-LS with parallel
/// zero-phase filtering, the friction law as `cfg.friction` says.
pub fn identify_axis(
    runs: &[AxisRun<'_>],
    cfg: &AxisIdConfig,
) -> Result<AxisIdentification, AxisIdError> {
    if runs.is_empty() {
        return Err(AxisIdError::NoRuns);
    }
    cfg.validate()?;
    for r in runs {
        check_run(r, cfg)?;
    }
    let prepared = runs
        .iter()
        .map(|r| prepare_run(r, cfg))
        .collect::<Result<Vec<_>, _>>()?;
    let peak = prepared.iter().fold(0.0f64, |m, p| m.max(p.peak));
    if !(peak > 0.0 && peak.is_finite()) {
        return Err(AxisIdError::Singular {
            runs: run_names(runs),
            unknown: "mass and friction (the position does not move)".into(),
        });
    }
    let v0 = cfg.rest_fraction * peak;
    let fit = |law, v0| fit_law(runs, &prepared, law, v0, cfg);
    let asym = fit(FrictionModel::Asymmetric, v0);
    let test = asym.as_ref().ok().and_then(|f| wald(f, cfg.significance));
    let mut chosen = match cfg.friction {
        FrictionChoice::Asymmetric => asym?,
        FrictionChoice::Symmetric => fit(FrictionModel::Symmetric, v0)?,
        FrictionChoice::Auto => match asym {
            Ok(f) if test.is_some_and(|t| t.asymmetric) => f,
            _ => fit(FrictionModel::Symmetric, v0)?,
        },
    };
    // The rest band is a modelling choice: its share of σ is the estimates' spread over
    // v_0/f … v_0·f.
    let wide = fit(chosen.law, v0 * REST_BAND_FACTOR)?.fit.theta;
    let narrow = fit(chosen.law, v0 / REST_BAND_FACTOR)?.fit.theta;
    chosen.rest_shift = wide - narrow;
    let e = |j| estimate(&chosen, &[(j, 1.0)]);
    let (mass, friction, offset, model) = match chosen.law {
        FrictionModel::Symmetric => {
            let (m, fv, fc, c) = (e(0), e(1), e(2), e(3));
            (
                m,
                FrictionEstimate::Symmetric {
                    coulomb: fc,
                    viscous: fv,
                },
                c,
                AxisModel {
                    mass: m.value,
                    coulomb_pos: fc.value,
                    coulomb_neg: fc.value,
                    viscous_pos: fv.value,
                    viscous_neg: fv.value,
                    offset: c.value,
                    rest_velocity: v0,
                    friction: FrictionModel::Symmetric,
                },
            )
        }
        FrictionModel::Asymmetric => {
            let (m, fvp, fvn, fcp, fcn, c) = (e(0), e(1), e(2), e(3), e(4), e(5));
            (
                m,
                FrictionEstimate::Asymmetric {
                    coulomb_pos: fcp,
                    coulomb_neg: fcn,
                    viscous_pos: fvp,
                    viscous_neg: fvn,
                    level_pos: estimate(&chosen, &[(3, 1.0), (5, 1.0)]),
                    level_neg: estimate(&chosen, &[(4, 1.0), (5, -1.0)]),
                },
                c,
                AxisModel {
                    mass: m.value,
                    coulomb_pos: fcp.value,
                    coulomb_neg: fcn.value,
                    viscous_pos: fvp.value,
                    viscous_neg: fvn.value,
                    offset: c.value,
                    rest_velocity: v0,
                    friction: FrictionModel::Asymmetric,
                },
            )
        }
    };
    Ok(AxisIdentification {
        model,
        mass,
        friction,
        offset,
        choice: cfg.friction,
        test,
        condition_number: chosen.fit.cond,
        residual_pct: chosen.residual_pct,
        samples: chosen.fit.rows,
        rest_rows: chosen.rest_rows,
        method: "IDIM-LS".into(),
        cutoff_hz: cfg.cutoff_hz,
        decimation: prepared.iter().map(|p| p.decimation).collect(),
    })
}

/// Validation on a run the model was not identified on (docs/method.md §4.1):
/// `100·‖F − F̂‖/‖F‖` with `F` the run's filtered, decimated `kf·u` and `F̂` the model's
/// force on its measured motion, through the same filters, edges and decimation as the
/// identification (`cfg`) and the model's rest band. Returns `(percent, rows)`.
pub fn force_error(
    model: &AxisModel,
    run: &AxisRun<'_>,
    cfg: &AxisIdConfig,
) -> Result<(f64, usize), AxisIdError> {
    cfg.validate()?;
    check_run(run, cfg)?;
    let f = friction_columns(&prepare_run(run, cfg)?, model.rest_velocity, cfg, run.ts);
    let (mut num, mut den) = (0.0, 0.0);
    for k in 0..f.acc.len() {
        let fit = model.mass * f.acc[k]
            + model.viscous_pos * f.vel_pos[k]
            + model.viscous_neg * f.vel_neg[k]
            + model.coulomb_pos * f.sign_pos[k]
            + model.coulomb_neg * f.sign_neg[k]
            + model.offset;
        let e = f.force[k] - fit;
        num += e * e;
        den += f.force[k] * f.force[k];
    }
    if den <= 0.0 || !den.is_finite() || !num.is_finite() {
        return Err(AxisIdError::InvalidRun {
            run: run.name.to_string(),
            what: "the drive force is zero throughout: no relative error exists".into(),
        });
    }
    Ok((100.0 * (num / den).sqrt(), f.acc.len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pure_mass_under_a_held_piecewise_constant_force_is_exact() {
        // Exact positions of a mass under a held force: with the alignment of §2 the
        // second difference of the position is the mean force over two intervals exactly,
        // and the same filter on both sides keeps it so.
        let (ts, m, kf, n) = (1e-3, 2.5, 3.0, 6000);
        let u: Vec<f64> = (0..n)
            .map(|k| (k as f64 * 0.013).sin() + 0.5 * (k as f64 * 0.0021).cos())
            .collect();
        let (mut x, mut v) = (0.0f64, 0.0f64);
        let mut pos = Vec::with_capacity(n);
        for &uk in &u {
            pos.push(x);
            let a = kf * uk / m;
            x += v * ts + 0.5 * a * ts * ts;
            v += a * ts;
        }
        let run = AxisRun {
            name: "mass",
            position: &pos,
            drive: &u,
            timing: DriveTiming::HeldCommand,
            kf,
            kf_sigma: 0.0,
            ts,
        };
        let cfg = AxisIdConfig {
            friction: FrictionChoice::Symmetric,
            ..AxisIdConfig::for_bandwidth(10.0)
        };
        let id = identify_axis(&[run], &cfg).unwrap();
        assert!((id.mass.value - m).abs() < 1e-6 * m, "{:?}", id.mass);
        // What is left is the filters' start-up beyond the dropped edges (≈ e^(−3·2π·ζ)).
        assert!(id.residual_pct < 1e-3, "{}", id.residual_pct);
    }
}
