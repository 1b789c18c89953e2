//! Actuator identification, offline, chain detached (docs/method.md §4).
//!
//! The paper regresses `d̂` on `[â, −ĩ]`; that is degenerate, because `d̂` *is*
//! `kf_n·ĩ − m_mn·â` by construction, so least squares returns `m̂ = k̂f = 0` for any data
//! ([`paper_regression`] keeps it only to show this). Here the physics is regressed:
//!
//! ```text
//! m·â_k = kf·T(i)_k − F_c·T(σ(w))_k − b_v·T(w)_k + c_s·T(sin θ)_k + c_c·T(cos θ)_k
//! w_k = (x_k − x_{k−1})/Ts      (interval velocity)      θ = 2π·(x_k + x_{k−1})/(2p)
//! ```
//!
//! `â` is the exact-DC filtered acceleration of the drive velocity and `T` the consistent
//! regressor path (interval average → drive low-pass → observer low-pass, §2): all signals
//! see the same filters and timing. The equation is homogeneous in the unknowns, so **one
//! run fixes only ratios** ([`identify_ratios`]); a second run with a known calibration mass
//! `m_cal` on the mover, `(m + m_cal)·â = …`, makes it well posed ([`identify_two_runs`]).
//!
//! `i` is the current the drive delivered as its command predicts it, where the runs
//! recorded their commands and the drive follows them ([`crate::drive_current`]): the
//! current sensor's noise then stays out of the regressor. Otherwise the measured current.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::actuator::{smoothed_sign, ActuatorParams, DEFAULT_SIGN_VELOCITY};
use crate::drive_current::{delivered_currents, CurrentRecord, CurrentSource, DeliveredCurrent};
use crate::filters::{filtered_acceleration_from_rest, RegressorPath};
use crate::regression::scaled_least_squares;

/// Errors of the actuator identification.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ActuatorIdError {
    #[error("run `{run}`: current, position and velocity have {0}, {1}, {2} samples (must be equal)", .lens.0, .lens.1, .lens.2)]
    Lengths {
        run: String,
        lens: (usize, usize, usize),
    },
    #[error("run `{run}`: {len} samples, need at least {min} after the {warmup}-sample warm-up")]
    TooShort {
        run: String,
        len: usize,
        min: usize,
        warmup: usize,
    },
    #[error("run `{run}`: sample {index} of `{field}` is {value} (not finite)")]
    NotFinite {
        run: String,
        field: &'static str,
        index: usize,
        value: f64,
    },
    #[error(
        "calibration mass must differ between the runs and be finite and ≥ 0 (got {0} and {1} kg)"
    )]
    CalibrationMass(f64, f64),
    #[error("the regression is singular: the excitation does not determine {0}")]
    Singular(String),
}

/// One recorded unloaded run.
#[derive(Debug, Clone, Copy)]
pub struct ActuatorRun<'a> {
    /// Name used in errors (a file or experiment name).
    pub name: &'a str,
    /// Measured current per sample (A), the interval current of §2.
    pub current: &'a [f64],
    /// The command sent at each sample (A, before the limit; held over the next interval),
    /// if recorded; non-finite where a sample has none.
    pub command: Option<&'a [f64]>,
    /// Encoder position per sample (m).
    pub position: &'a [f64],
    /// Drive velocity per sample (m/s).
    pub velocity: &'a [f64],
    /// Calibration mass clamped on the mover during this run (kg).
    pub calibration_mass: f64,
}

/// Settings of the regression.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActuatorIdConfig {
    /// Sampling period (s).
    pub ts: f64,
    /// Drive pseudo-differentiator corner (rad/s).
    pub g_f: f64,
    /// Acceleration filter corner (rad/s), usually `g_dist`.
    pub g: f64,
    /// Magnet pitch (m).
    pub pitch: f64,
    /// Whether the regression has the cogging columns (docs/method.md §4): a motor with a
    /// stated magnet pitch. Without them `cogging_sin` and `cogging_cos` are 0, σ 0.
    #[serde(default = "with_cogging")]
    pub cogging: bool,
    /// Coulomb smoothing velocity (m/s).
    pub sign_velocity: f64,
    /// Samples skipped at the start (filter transients).
    pub warmup: usize,
    /// The drive's current limit (A): a command beyond it delivers the limit.
    #[serde(default = "unlimited")]
    pub current_limit: f64,
}

fn unlimited() -> f64 {
    f64::INFINITY
}

fn with_cogging() -> bool {
    true
}

impl ActuatorIdConfig {
    /// Settings for a rig's filters and pitch ([`RigConfig::pitch`]); a rig that states
    /// none has no cogging columns.
    ///
    /// [`RigConfig::pitch`]: flexlab_model::RigConfig::pitch
    pub fn for_rig(cfg: &flexlab_model::RigConfig) -> Self {
        Self {
            ts: cfg.ts,
            g_f: cfg.g_f,
            g: cfg.g_dist,
            pitch: cfg.pitch().unwrap_or(crate::actuator::NO_PITCH),
            cogging: cfg.pitch().is_some(),
            sign_velocity: DEFAULT_SIGN_VELOCITY,
            warmup: 200,
            current_limit: cfg.current_limit,
        }
    }
}

/// How far the true Coulomb smoothing velocity may lie from the assumed one (a factor,
/// either way): [`identify_two_runs`] adds the estimates' spread over that range to σ.
pub const SIGN_VELOCITY_FACTOR: f64 = 2.0;

/// Names of the six unknowns, in column order.
pub const UNKNOWNS: [&str; 6] = [
    "mass",
    "kf",
    "coulomb",
    "viscous",
    "cogging_sin",
    "cogging_cos",
];

/// Result of one run: only ratios to the mover mass are determined.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RatioEstimate {
    /// `kf/m` (N/A/kg).
    pub kf_over_mass: f64,
    /// `F_c/m`, `b_v/m`, `c_s/m`, `c_c/m`.
    pub coulomb_over_mass: f64,
    pub viscous_over_mass: f64,
    pub cogging_sin_over_mass: f64,
    pub cogging_cos_over_mass: f64,
    /// One-σ of `kf/m`.
    pub kf_over_mass_sigma: f64,
    /// Condition number of the column-scaled regressor.
    pub condition_number: f64,
    /// What one run can and cannot say.
    pub note: String,
    /// Where the regressor current came from.
    pub current: DeliveredCurrent,
}

/// Result of two runs: every parameter, with one-σ uncertainties.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActuatorIdentification {
    /// The identified actuator.
    pub params: ActuatorParams,
    /// One-σ of `[mass, kf, coulomb, viscous, cogging_sin, cogging_cos]`.
    pub sigma: [f64; 6],
    /// Condition number of the column-scaled stacked regressor.
    pub condition_number: f64,
    /// RMS equation residual (N).
    pub rms_residual: f64,
    /// Rows used.
    pub samples: usize,
    /// Where each run's regressor current came from (the runs in order).
    pub current: Vec<DeliveredCurrent>,
}

#[derive(Clone)]
struct Columns {
    acc: Vec<f64>,
    cols: [Vec<f64>; 5],
    /// The interval velocity `w` before the path (the Coulomb column's argument).
    w: Vec<f64>,
}

impl Columns {
    /// These columns with the Coulomb column at smoothing velocity `v_s`.
    fn with_sign_velocity(&self, v_s: f64, cfg: &ActuatorIdConfig) -> Self {
        let sgn: Vec<f64> = self.w.iter().map(|&w| smoothed_sign(w, v_s)).collect();
        let mut c = self.clone();
        c.cols[1] = regressor_path(&sgn, cfg);
        c
    }

    /// These columns with another regressor current.
    fn with_current(&self, current: &[f64], cfg: &ActuatorIdConfig) -> Self {
        let mut c = self.clone();
        c.cols[0] = regressor_path(current, cfg);
        c
    }
}

/// The consistent regressor path `T` of §2 on one signal.
fn regressor_path(u: &[f64], cfg: &ActuatorIdConfig) -> Vec<f64> {
    RegressorPath::apply(cfg.g_f, cfg.g, cfg.ts, u)
}

impl ActuatorRun<'_> {
    /// The run's currents for [`crate::drive_current`].
    fn current_record(&self) -> CurrentRecord<'_> {
        CurrentRecord {
            measured: self.current,
            command: self.command,
        }
    }
}

fn check(run: &ActuatorRun<'_>, cfg: &ActuatorIdConfig) -> Result<(), ActuatorIdError> {
    let lens = (run.current.len(), run.position.len(), run.velocity.len());
    if lens.0 != lens.1 || lens.1 != lens.2 {
        return Err(ActuatorIdError::Lengths {
            run: run.name.to_string(),
            lens,
        });
    }
    let min = 100;
    if lens.0 < cfg.warmup + min {
        return Err(ActuatorIdError::TooShort {
            run: run.name.to_string(),
            len: lens.0,
            min,
            warmup: cfg.warmup,
        });
    }
    for (field, s) in [
        ("current", run.current),
        ("position", run.position),
        ("velocity", run.velocity),
    ] {
        if let Some((index, &value)) = s.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(ActuatorIdError::NotFinite {
                run: run.name.to_string(),
                field,
                index,
                value,
            });
        }
    }
    Ok(())
}

/// The regressor current of each run ([`crate::drive_current`]): one drive, fitted over
/// all of them.
fn regressor_currents(
    runs: &[&ActuatorRun<'_>],
    cfg: &ActuatorIdConfig,
) -> Vec<(Vec<f64>, DeliveredCurrent)> {
    let records: Vec<CurrentRecord<'_>> = runs.iter().map(|r| r.current_record()).collect();
    delivered_currents(&records, cfg.current_limit, cfg.warmup)
}

/// `σ(k̂f)` with the command model's gain uncertainty: `k̂f` scales as `1/γ̂`.
fn kf_sigma(kf: f64, sigma: f64, current: &[DeliveredCurrent]) -> f64 {
    match current.first() {
        Some(d) if d.source == CurrentSource::Command => sigma.hypot(kf * d.gain_sigma / d.gain),
        _ => sigma,
    }
}

fn columns(run: &ActuatorRun<'_>, current: &[f64], cfg: &ActuatorIdConfig) -> Columns {
    let n = run.current.len();
    let acc = filtered_acceleration_from_rest(cfg.g, cfg.ts, run.velocity);
    let mut w = vec![0.0; n];
    let mut sgn = vec![0.0; n];
    let mut sin = vec![0.0; n];
    let mut cos = vec![0.0; n];
    for k in 0..n {
        let prev = if k == 0 {
            run.position[0]
        } else {
            run.position[k - 1]
        };
        w[k] = (run.position[k] - prev) / cfg.ts;
        sgn[k] = smoothed_sign(w[k], cfg.sign_velocity);
        // The same basis the compensation evaluates online (`ActuatorParams::cogging`).
        (sin[k], cos[k]) = crate::turns::sin_cos_turns(0.5 * (run.position[k] + prev) / cfg.pitch);
    }
    let t = |u: &[f64]| regressor_path(u, cfg);
    Columns {
        acc,
        cols: [t(current), t(&sgn), t(&w), t(&sin), t(&cos)],
        w,
    }
}

struct LsResult {
    theta: DVector<f64>,
    sigma: Vec<f64>,
    cond: f64,
    rms: f64,
    rows: usize,
}

impl LsResult {
    /// The result with the unknowns not regressed on (the cogging terms of a motor without
    /// a stated pitch, the last ones) as 0 with σ 0, up to `width` unknowns.
    fn padded(mut self, width: usize) -> Self {
        let n = self.theta.len();
        if n < width {
            self.theta = self.theta.resize_vertically(width, 0.0);
            self.sigma.resize(width, 0.0);
        }
        self
    }
}

/// Samples per block of the batch-means σ ([`least_squares`]): ten time constants of the
/// slowest filter on the regressor path (`1/min(g_f, g)`), at least 50.
fn sigma_block(cfg: &ActuatorIdConfig) -> usize {
    let slowest = cfg.g_f.min(cfg.g);
    let n = (10.0 / (slowest * cfg.ts)).ceil();
    if n.is_finite() && n >= 50.0 {
        // Saturating: an absurd corner gives one block per run, i.e. the white-noise σ.
        n as usize
    } else {
        50
    }
}

/// [`crate::regression::scaled_least_squares`] (column scaling, the batch-means sandwich
/// σ of docs/method.md §4, "Uncertainty"), a singular regressor named by its unknown.
fn least_squares(
    a: DMatrix<f64>,
    b: DVector<f64>,
    names: &[&str],
    segments: &[usize],
    block: usize,
) -> Result<LsResult, ActuatorIdError> {
    let fit = scaled_least_squares(&a, &b, segments, block).map_err(|e| {
        ActuatorIdError::Singular(
            e.column
                .and_then(|i| names.get(i))
                .map_or_else(|| "the parameters".to_string(), |s| s.to_string()),
        )
    })?;
    Ok(LsResult {
        theta: fit.theta,
        sigma: fit.sigma,
        cond: fit.cond,
        rms: fit.rms,
        rows: fit.rows,
    })
}

/// One unloaded run: the ratios of every parameter to the mover mass, and the statement
/// that one run cannot separate `m` from `kf`.
pub fn identify_ratios(
    run: &ActuatorRun<'_>,
    cfg: &ActuatorIdConfig,
) -> Result<RatioEstimate, ActuatorIdError> {
    check(run, cfg)?;
    let (current, delivered) = regressor_currents(&[run], cfg).remove(0);
    let c = columns(run, &current, cfg);
    let n = run.current.len() - cfg.warmup;
    // â = (kf/m)·T(i) − (F_c/m)·T(σ) − (b_v/m)·T(w) + (c_s/m)·T(sin) + (c_c/m)·T(cos)
    let signs = [1.0, -1.0, -1.0, 1.0, 1.0];
    let width = if cfg.cogging { 5 } else { 3 };
    let a = DMatrix::from_fn(n, width, |r, col| signs[col] * c.cols[col][r + cfg.warmup]);
    let b = DVector::from_fn(n, |r, _| c.acc[r + cfg.warmup]);
    let ls = least_squares(a, b, &UNKNOWNS[1..], &[n], sigma_block(cfg))?.padded(5);
    let m_total = run.calibration_mass;
    Ok(RatioEstimate {
        kf_over_mass: ls.theta[0],
        coulomb_over_mass: ls.theta[1],
        viscous_over_mass: ls.theta[2],
        cogging_sin_over_mass: ls.theta[3],
        cogging_cos_over_mass: ls.theta[4],
        kf_over_mass_sigma: kf_sigma(ls.theta[0], ls.sigma[0], std::slice::from_ref(&delivered)),
        condition_number: ls.cond,
        note: format!(
            "one run identifies only ratios to the moving mass (kf/m etc.){}: the \
             equation m·a = kf·i − … is homogeneous; add a run with a calibration mass",
            if m_total > 0.0 {
                " including the calibration mass"
            } else {
                ""
            }
        ),
        current: delivered,
    })
}

/// Two unloaded runs with different calibration masses: `m`, `kf`, friction and cogging.
pub fn identify_two_runs(
    a: &ActuatorRun<'_>,
    b: &ActuatorRun<'_>,
    cfg: &ActuatorIdConfig,
) -> Result<ActuatorIdentification, ActuatorIdError> {
    check(a, cfg)?;
    check(b, cfg)?;
    let (ma, mb) = (a.calibration_mass, b.calibration_mass);
    if !(ma.is_finite() && mb.is_finite() && ma >= 0.0 && mb >= 0.0) || (ma - mb).abs() < 1e-9 {
        return Err(ActuatorIdError::CalibrationMass(ma, mb));
    }
    let mut currents = regressor_currents(&[a, b], cfg);
    let (cur_b, delivered_b) = currents.remove(1);
    let (cur_a, delivered_a) = currents.remove(0);
    let current = vec![delivered_a, delivered_b];
    // The columns once; the variants below change one column each.
    let (ca, cb) = (columns(a, &cur_a, cfg), columns(b, &cur_b, cfg));
    let ls = two_run_least_squares([(a, &ca), (b, &cb)], cfg)?;
    // The smoothing velocity is assumed, not identified: its uncertainty (a factor
    // SIGN_VELOCITY_FACTOR either way) joins σ as the spread of the estimates it moves.
    let at_sign_velocity = |v_s: f64| {
        let (va, vb) = (
            ca.with_sign_velocity(v_s, cfg),
            cb.with_sign_velocity(v_s, cfg),
        );
        two_run_least_squares([(a, &va), (b, &vb)], cfg)
    };
    let low = at_sign_velocity(cfg.sign_velocity / SIGN_VELOCITY_FACTOR)?;
    let high = at_sign_velocity(cfg.sign_velocity * SIGN_VELOCITY_FACTOR)?;
    let structural = |j: usize| (high.theta[j] - low.theta[j]).abs() / 12f64.sqrt();
    // The drive model's lag, where fitted, is uncertain by σ(β): the estimates' shift when
    // `î` moves by σ(β)·Δu joins σ (docs/method.md §4, "The current regressor").
    let lag_shift = match current.first() {
        Some(d) if d.source == CurrentSource::Command && d.lag_sigma > 0.0 => {
            let moved = |run: &ActuatorRun<'_>, cur: &[f64], c: &Columns| {
                let du = d.lag_regressor(&run.current_record(), cfg.current_limit);
                let shifted: Vec<f64> = cur
                    .iter()
                    .zip(&du)
                    .map(|(i, u)| i + d.lag_sigma * u)
                    .collect();
                c.with_current(&shifted, cfg)
            };
            let (ma, mb) = (moved(a, &cur_a, &ca), moved(b, &cur_b, &cb));
            let shifted = two_run_least_squares([(a, &ma), (b, &mb)], cfg)?;
            Some(shifted.theta)
        }
        _ => None,
    };
    let lag = |j: usize| lag_shift.as_ref().map_or(0.0, |t| t[j] - ls.theta[j]);
    let sigma = |j: usize| ls.sigma[j].hypot(structural(j)).hypot(lag(j));
    let t = &ls.theta;
    Ok(ActuatorIdentification {
        params: ActuatorParams {
            mass: t[0],
            kf: t[1],
            coulomb: t[2],
            viscous: t[3],
            cogging_sin: t[4],
            cogging_cos: t[5],
            pitch: cfg.pitch,
            sign_velocity: cfg.sign_velocity,
            offset: 0.0,
            directional: None,
        },
        sigma: [
            sigma(0),
            kf_sigma(t[1], sigma(1), &current),
            sigma(2),
            sigma(3),
            sigma(4),
            sigma(5),
        ],
        condition_number: ls.cond,
        rms_residual: ls.rms,
        samples: ls.rows,
        current,
    })
}

/// The stacked regression of [`identify_two_runs`] on the runs' columns.
fn two_run_least_squares(
    runs: [(&ActuatorRun<'_>, &Columns); 2],
    cfg: &ActuatorIdConfig,
) -> Result<LsResult, ActuatorIdError> {
    let rows: usize = runs.iter().map(|(r, _)| r.current.len() - cfg.warmup).sum();
    let width = if cfg.cogging { 6 } else { 4 };
    let mut mat = DMatrix::zeros(rows, width);
    let mut rhs = DVector::zeros(rows);
    let mut row = 0;
    // m·â − kf·T(i) + F_c·T(σ) + b_v·T(w) − c_s·T(sin) − c_c·T(cos) = −m_cal·â
    let signs = [-1.0, 1.0, 1.0, -1.0, -1.0];
    for (run, c) in &runs {
        for k in cfg.warmup..run.current.len() {
            mat[(row, 0)] = c.acc[k];
            for col in 0..width - 1 {
                mat[(row, col + 1)] = signs[col] * c.cols[col][k];
            }
            rhs[row] = -run.calibration_mass * c.acc[k];
            row += 1;
        }
    }
    let segments: Vec<usize> = runs
        .iter()
        .map(|(r, _)| r.current.len() - cfg.warmup)
        .collect();
    Ok(least_squares(mat, rhs, &UNKNOWNS, &segments, sigma_block(cfg))?.padded(6))
}

/// Both sides of the identified equation on one run, sample by sample after the warm-up,
/// with the regressor current `drive` gives it (the identification's entry for this run,
/// [`ActuatorIdentification::current`]):
/// the inertial force `(m + m_cal)·â_k` and the model's force
/// `kf·T(i)_k − F_c·T(σ(w))_k − b_v·T(w)_k + c_s·T(sin θ)_k + c_c·T(cos θ)_k` (N), with
/// `params` (e.g. identified by [`identify_two_runs`]). What a fit plot shows: they agree
/// up to noise when the identification holds. Returns `(sample index, inertial, model)`.
pub fn equation_sides(
    run: &ActuatorRun<'_>,
    params: &ActuatorParams,
    drive: &DeliveredCurrent,
    cfg: &ActuatorIdConfig,
) -> Result<Vec<(usize, f64, f64)>, ActuatorIdError> {
    check(run, cfg)?;
    let current = drive.current(&run.current_record(), cfg.current_limit);
    let c = columns(run, &current, cfg);
    let coef = [
        params.kf,
        -params.coulomb,
        -params.viscous,
        params.cogging_sin,
        params.cogging_cos,
    ];
    Ok((cfg.warmup..run.current.len())
        .map(|k| {
            let model: f64 = (0..5).map(|i| coef[i] * c.cols[i][k]).sum();
            (k, (params.mass + run.calibration_mass) * c.acc[k], model)
        })
        .collect())
}

/// The paper's regression (eq. 9), kept to show its degeneracy: it regresses the DOB
/// output `d̂` on `[â, −ĩ]` (ĩ the low-passed current) and returns `(m̂, k̂f)` =
/// `(m_mn + Δm̂, kf_n + Δk̂f)`. Because `d̂ ≡ kf_n·ĩ − m_mn·â`, the answer is `(0, 0)` for
/// any data. Returns `None` when the two regressors are collinear.
pub fn paper_regression(
    dob: &[f64],
    acc: &[f64],
    filtered_current: &[f64],
    kf_nominal: f64,
    mass_nominal: f64,
) -> Option<(f64, f64)> {
    let n = dob.len().min(acc.len()).min(filtered_current.len());
    let f = DMatrix::from_fn(
        n,
        2,
        |r, c| if c == 0 { acc[r] } else { -filtered_current[r] },
    );
    let d = DVector::from_column_slice(&dob[..n]);
    let z = f.svd(true, true).solve(&d, 1e-14).ok()?;
    // Unloaded, d = kf_n·i − m_n·a = Δm·a − Δkf·i: coefficients (Δm, Δkf) on [â, −ĩ].
    Some((mass_nominal + z[0], kf_nominal + z[1]))
}
