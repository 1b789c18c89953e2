//! Output-error fit of every link stiffness `k_j` and damping `b_j`
//! (docs/method.md §6, "the method that works").
//!
//! **Measured side.** From the actuator's own balance `m·a0 = kf·i − f_reac + f_par`
//! (`f_par = cogging − friction`, [`ActuatorParams::parasitic_force`]), with the hold
//! slopes `w_k = (x0_k − x0_{k−1})/Ts`:
//!
//! ```text
//! r_k = k̂f·(i_k + i_{k−1})/2 − m̂·(w_k − w_{k−1})/Ts + (f_par(mid_k) + f_par(mid_{k−1}))/2
//! mid_k = ((x0_k + x0_{k−1})/2, w_k)          (the interval's mid-point and mean velocity)
//! ```
//!
//! `i_k` is the current over `[t_{k−1}, t_k)` (docs/method.md §2), so for a pure mass under
//! piecewise-constant force the second difference is exact:
//! `m·(w_k − w_{k−1})/Ts = (F_{k−1} + F_{k−2})/2 = kf·(i_k + i_{k−1})/2`. For the smooth
//! reaction force it is exact too, as a triangle-weighted mean over `[t_{k−2}, t_k]`:
//! `r_k = tri(f_reac)(t_{k−1})` up to the error of the identified actuator, current noise
//! and encoder quantisation (the second difference of a 1 µm encoder is `√6·0.29 µm/Ts²`
//! of white noise, rising as `ω²`: hence the low-pass below).
//!
//! **Model side.** The chain (masses `1..n`, links `k_j`, `b_j`) driven by the measured
//! `x0` interpolated linearly between samples, discretised exactly (matrix exponential
//! of the augmented first-order-hold system, see `foh`), starting at rest at `x0_0`. Its
//! reaction force `f_k` at the samples is put through the same triangle weighting to
//! fourth order: `tri(f)(t_j) ≈ (f_{j−1} + 10·f_j + f_{j+1})/12`.
//!
//! **Comparison.** `d_j = r_{j+1} − tri(f)(t_j)`, `j = 1..N−3`, through one zero-phase
//! second-order Butterworth (forward–backward, corner `f_c`, default 35 Hz: above the
//! chain's modes and well below where the quantisation noise of the second difference
//! dominates). The filter is linear, so this is the same filter on both sides —
//! the consistency rule of docs/method.md §2. The edges (`edge_time`) are dropped.
//!
//! **Fit.** Minimise `Σ d_j²` over `θ = [ln k_0..ln k_{n−1}, ln b_0..ln b_{n−1}]`
//! (positivity) by Levenberg–Marquardt with a central-difference Jacobian. Lightly damped
//! modes make this cost rugged (every mismatched mode is a local minimum), so the fit is
//! staged (see `start` and `problem`):
//!
//! 1. a grid over simple chains — a geometric taper of the stiffness along the chain
//!    (`grid_tapers` up to `grid_taper_max`), the first clamped mode over
//!    `grid_first_mode_hz`, its damping ratio over `grid_damping_ratio`,
//!    stiffness-proportional damping — scored on the plain cost;
//! 2. from each of the grid's best `starts` local minima: the best chain of that shape
//!    (two parameters), then every `k_j` with proportional damping by multiple shooting
//!    on blocks of `segment_time` and `4·segment_time`, then every `k_j`, `b_j` on the
//!    plain cost;
//! 3. the start whose final residual is smallest is kept (the loop stops early once a
//!    fit leaves less than `accept_relative_residual` of the force unexplained).
//!
//! The last stage alone defines the estimate; the earlier ones only find its basin.
//!
//! **Uncertainty.** `σ` from the Newey–West sandwich on the final Jacobian (the plain
//! Gauss–Newton `s²·(JᵀJ)⁻¹` is reported too; it assumes white residuals and understates
//! σ about 4× for these low-passed residuals — see `covariance`). `σ(k_j) = k_j·σ(θ_j)`
//! (delta method on the log). Both cover noise, not model error. A parameter whose
//! relative σ exceeds `poor_relative_sigma` (30 %) is reported as poorly identified.

use std::fmt;

use flexlab_model::ChainParams;
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::covariance::covariances;
use super::foh::{hold_slopes, ChainFoh};
use super::lm::{sum_sq, LmOutcome};
use super::problem::{measured_force, min_record_len, triangle, Form, Problem};
use super::start::{log_space, odd_link_shapes, shapes, Grid};
use super::{check_finite, check_len, check_masses, check_ts, ActuatorRecord, ChainIdError};
use crate::actuator::ActuatorParams;

/// A force sampled at `t_k`, `k = start..start + values.len()`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampledForce {
    /// Sample index of `values[0]`.
    pub start: usize,
    /// The force (N).
    pub values: Vec<f64>,
}

impl SampledForce {
    /// The force at sample `k`, if defined there.
    pub fn at(&self, k: usize) -> Option<f64> {
        k.checked_sub(self.start)
            .and_then(|i| self.values.get(i).copied())
    }
}

/// Controls of [`output_error_fit`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OutputErrorOptions {
    /// Corner of the zero-phase comparison filter (Hz), `< 1/(2·Ts)`.
    pub cutoff_hz: f64,
    /// Time dropped at each end of the compared window (s).
    pub edge_time: f64,
    /// Grid points of the first clamped mode.
    pub grid_stiffness: usize,
    /// Grid points of the first mode's damping ratio.
    pub grid_damping: usize,
    /// Grid points of the stiffness taper along the chain (1: uniform chains only).
    pub grid_tapers: usize,
    /// Range of the first clamped mode spanned by the grid (Hz).
    pub grid_first_mode_hz: (f64, f64),
    /// Range of the first mode's damping ratio spanned by the grid.
    pub grid_damping_ratio: (f64, f64),
    /// Largest taper `k_{n−1}/k_0` of the grid (and its inverse).
    pub grid_taper_max: f64,
    /// The grid also holds uniform chains with one link this many times softer or
    /// stiffer (1: none).
    pub grid_odd_link_factor: f64,
    /// Block length (s) of the first multiple-shooting stage (the second uses 4×);
    /// 0 skips them.
    pub segment_time: f64,
    /// Length of the record's beginning the grid is scored on (s).
    pub grid_time: f64,
    /// Grid local minima to start from (the best final fit is kept).
    pub starts: usize,
    /// Stop trying further starts once a fit's RMS residual is below this fraction of
    /// the RMS measured force (local minima leave far more unexplained).
    pub accept_relative_residual: f64,
    /// Levenberg–Marquardt iterations at most, per stage.
    pub max_iterations: usize,
    /// Relative σ above which a parameter is reported as poorly identified.
    pub poor_relative_sigma: f64,
    /// Lag window of the Newey–West covariance (s).
    pub covariance_lag_time: f64,
}

impl Default for OutputErrorOptions {
    fn default() -> Self {
        Self {
            cutoff_hz: 35.0,
            edge_time: 0.05,
            grid_stiffness: 16,
            grid_damping: 6,
            grid_tapers: 5,
            grid_first_mode_hz: (0.5, 40.0),
            grid_damping_ratio: (0.002, 0.2),
            grid_taper_max: 4.0,
            grid_odd_link_factor: 3.0,
            segment_time: 0.4,
            grid_time: 5.0,
            starts: 6,
            accept_relative_residual: 0.05,
            max_iterations: 30,
            poor_relative_sigma: 0.3,
            covariance_lag_time: 0.12,
        }
    }
}

/// One identified chain parameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ChainParam {
    /// `k_j` of link `j`.
    Stiffness(usize),
    /// `b_j` of link `j`.
    Damping(usize),
}

impl fmt::Display for ChainParam {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Stiffness(j) => write!(f, "k_{j}"),
            Self::Damping(j) => write!(f, "b_{j}"),
        }
    }
}

/// A parameter the data do not pin down.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IdentifiabilityNote {
    /// Which parameter.
    pub param: ChainParam,
    /// Its estimate.
    pub value: f64,
    /// Its 1-σ relative uncertainty (may be infinite).
    pub relative_sigma: f64,
}

impl fmt::Display for IdentifiabilityNote {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} = {:.4e} is poorly identified: relative 1-σ {:.0} %",
            self.param,
            self.value,
            100.0 * self.relative_sigma
        )
    }
}

/// Result of [`output_error_fit`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChainFit {
    /// `k_0..k_{n−1}` (N/m).
    pub stiffness: Vec<f64>,
    /// `b_0..b_{n−1}` (N·s/m).
    pub damping: Vec<f64>,
    /// 1-σ of each `k_j` (Newey–West sandwich, see the module docs).
    pub stiffness_sigma: Vec<f64>,
    /// 1-σ of each `b_j` (Newey–West sandwich).
    pub damping_sigma: Vec<f64>,
    /// 1-σ of each `k_j` from the plain Gauss–Newton covariance `s²·(JᵀJ)⁻¹`
    /// (white-residual assumption; understates σ for these filtered residuals).
    pub stiffness_sigma_white: Vec<f64>,
    /// 1-σ of each `b_j` from the plain Gauss–Newton covariance.
    pub damping_sigma_white: Vec<f64>,
    /// Correlation matrix of `θ = [ln k, ln b]`, row-major `2n × 2n`.
    pub correlation: Vec<f64>,
    /// RMS of the filtered residual over the compared window (N).
    pub rms_residual: f64,
    /// RMS of the filtered measured reaction force over the same window (N).
    pub rms_measured: f64,
    /// Samples compared.
    pub samples: usize,
    /// Levenberg–Marquardt iterations used (all stages of the kept start).
    pub iterations: usize,
    /// Whether the last LM stage stopped on its tolerances (false: iteration limit).
    pub converged: bool,
    /// The start chain of the kept fit: `k_j` after the grid and the fit of its shape.
    pub start_stiffness: Vec<f64>,
    /// Grid starts tried (see [`OutputErrorOptions::starts`]).
    pub starts_tried: usize,
    /// Parameters whose relative σ exceeds the options' threshold.
    pub notes: Vec<IdentifiabilityNote>,
    /// Other warnings (not converged, large residual), in words.
    pub warnings: Vec<String>,
}

impl ChainFit {
    /// The identified chain with the known masses.
    pub fn chain_params(&self, masses: &[f64]) -> ChainParams {
        ChainParams {
            masses: masses.to_vec(),
            stiffness: self.stiffness.clone(),
            damping: self.damping.clone(),
        }
    }

    /// Relative 1-σ of a parameter (`None` for an index out of range).
    pub fn relative_sigma(&self, param: ChainParam) -> Option<f64> {
        match param {
            ChainParam::Stiffness(j) => Some(self.stiffness_sigma.get(j)? / self.stiffness[j]),
            ChainParam::Damping(j) => Some(self.damping_sigma.get(j)? / self.damping[j]),
        }
    }

    /// Whether a parameter was reported as poorly identified.
    pub fn is_poorly_identified(&self, param: ChainParam) -> bool {
        self.notes.iter().any(|n| n.param == param)
    }
}

pub(crate) fn check_actuator(act: &ActuatorParams) -> Result<(), ChainIdError> {
    let fields = [
        ("actuator.mass", act.mass, true),
        ("actuator.kf", act.kf, true),
        ("actuator.pitch", act.pitch, true),
        ("actuator.sign_velocity", act.sign_velocity, true),
        ("actuator.coulomb", act.coulomb, false),
        ("actuator.viscous", act.viscous, false),
        ("actuator.cogging_sin", act.cogging_sin, false),
        ("actuator.cogging_cos", act.cogging_cos, false),
    ];
    for (what, v, positive) in fields {
        if !v.is_finite() || (positive && v <= 0.0) {
            return Err(ChainIdError::InvalidArgument {
                what,
                why: format!(
                    "{v} must be finite{}",
                    if positive { " and > 0" } else { "" }
                ),
            });
        }
    }
    Ok(())
}

fn check_chain(masses: &[f64], stiffness: &[f64], damping: &[f64]) -> Result<(), ChainIdError> {
    check_masses(masses)?;
    check_len("stiffness", stiffness.len(), masses.len())?;
    check_len("damping", damping.len(), masses.len())?;
    check_finite("stiffness", stiffness)?;
    check_finite("damping", damping)?;
    if let Some(j) = stiffness.iter().position(|&k| k <= 0.0) {
        return Err(ChainIdError::InvalidArgument {
            what: "stiffness",
            why: format!("stiffness[{j}] = {} must be > 0", stiffness[j]),
        });
    }
    if let Some(j) = damping.iter().position(|&b| b < 0.0) {
        return Err(ChainIdError::InvalidArgument {
            what: "damping",
            why: format!("damping[{j}] = {} must be ≥ 0", damping[j]),
        });
    }
    Ok(())
}

/// The measured reaction force `r_{j+1} ≈ tri(f_reac)(t_j)` at `t_j`, `j = 1..N−2`
/// (module docs), from the record and the identified actuator.
pub fn measured_reaction_force(
    rec: &ActuatorRecord<'_>,
    act: &ActuatorParams,
) -> Result<SampledForce, ChainIdError> {
    rec.validate(
        4,
        "the reaction force needs a second difference of the encoder",
    )?;
    check_actuator(act)?;
    Ok(SampledForce {
        start: 1,
        values: measured_force(rec, act),
    })
}

/// The model's reaction force, triangle-weighted like the measured one
/// (`(f_{j−1} + 10·f_j + f_{j+1})/12`), at `t_j`, `j = 1..N−3`, for the chain driven by
/// the piecewise-linear `x0` from rest at `x0_0` (module docs).
pub fn simulate_reaction_force(
    masses: &[f64],
    stiffness: &[f64],
    damping: &[f64],
    x0: &[f64],
    ts: f64,
) -> Result<SampledForce, ChainIdError> {
    check_ts(ts)?;
    check_chain(masses, stiffness, damping)?;
    check_finite("position", x0)?;
    if x0.len() < 4 {
        return Err(ChainIdError::TooShort {
            got: x0.len(),
            needed: 4,
            why: "the triangle-weighted model force",
        });
    }
    let foh = ChainFoh::new(masses, stiffness, damping, ts)?;
    let w = hold_slopes(x0, ts);
    let mut f = Vec::with_capacity(x0.len());
    foh.reaction_force(x0, &w, &mut f);
    Ok(SampledForce {
        start: 1,
        values: triangle(&f),
    })
}

fn check_options(opts: &OutputErrorOptions, ts: f64) -> Result<(), ChainIdError> {
    let bad = |what: &'static str, why: String| Err(ChainIdError::InvalidArgument { what, why });
    let nyquist = 0.5 / ts;
    if !(opts.cutoff_hz.is_finite() && opts.cutoff_hz > 0.0 && opts.cutoff_hz < nyquist) {
        return bad(
            "cutoff_hz",
            format!("{} must be in (0, {nyquist}) Hz", opts.cutoff_hz),
        );
    }
    let finite_nonneg = [
        ("accept_relative_residual", opts.accept_relative_residual),
        ("grid_time", opts.grid_time),
        ("edge_time", opts.edge_time),
        ("segment_time", opts.segment_time),
        ("covariance_lag_time", opts.covariance_lag_time),
    ];
    for (what, v) in finite_nonneg {
        if !(v.is_finite() && v >= 0.0) {
            return bad(what, format!("{v} must be finite and ≥ 0"));
        }
    }
    let ranges = [
        ("grid_first_mode_hz", opts.grid_first_mode_hz),
        ("grid_damping_ratio", opts.grid_damping_ratio),
    ];
    for (what, (lo, hi)) in ranges {
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi >= lo) {
            return bad(what, format!("({lo}, {hi}) must satisfy 0 < lo ≤ hi"));
        }
    }
    for (what, v) in [
        ("grid_taper_max", opts.grid_taper_max),
        ("grid_odd_link_factor", opts.grid_odd_link_factor),
    ] {
        if !(v.is_finite() && v >= 1.0) {
            return bad(what, format!("{v} must be finite and ≥ 1"));
        }
    }
    if opts.grid_stiffness == 0 || opts.grid_damping == 0 || opts.grid_tapers == 0 {
        return bad("grid", "the grid needs at least one point per axis".into());
    }
    if opts.starts == 0 || opts.max_iterations == 0 {
        return bad(
            "starts/max_iterations",
            "need at least one start and one iteration".into(),
        );
    }
    if !(opts.poor_relative_sigma.is_finite() && opts.poor_relative_sigma > 0.0) {
        return bad(
            "poor_relative_sigma",
            format!("{} must be finite and > 0", opts.poor_relative_sigma),
        );
    }
    Ok(())
}

/// Validate everything and build the grid and the cost.
fn setup<'a>(
    rec: &ActuatorRecord<'a>,
    act: &ActuatorParams,
    masses: &'a [f64],
    opts: &OutputErrorOptions,
) -> Result<(Grid, Problem<'a>), ChainIdError> {
    check_ts(rec.ts)?;
    check_options(opts, rec.ts)?;
    check_masses(masses)?;
    check_actuator(act)?;
    let edge = (opts.edge_time / rec.ts).ceil() as usize;
    rec.validate(
        min_record_len(masses.len(), edge),
        "the output-error fit (edges plus 20 samples per parameter)",
    )?;
    let grid = Grid::new(
        masses,
        shapes(masses.len(), opts.grid_taper_max, opts.grid_tapers),
        odd_link_shapes(masses.len(), opts.grid_odd_link_factor),
        log_space(
            opts.grid_first_mode_hz.0,
            opts.grid_first_mode_hz.1,
            opts.grid_stiffness,
        ),
        log_space(
            opts.grid_damping_ratio.0,
            opts.grid_damping_ratio.1,
            opts.grid_damping,
        ),
    );
    // Admissible box: the grid's range widened 100× each way.
    let ((k_lo, k_hi), (b_lo, b_hi)) = grid.ranges();
    let problem = Problem::new(
        rec,
        act,
        masses,
        opts.cutoff_hz,
        edge,
        (k_lo / 100.0, k_hi * 100.0),
        (b_lo / 100.0, b_hi * 100.0),
    );
    if problem.rms_measured() == 0.0 {
        return Err(ChainIdError::Degenerate {
            what: "output-error fit",
            why: "the measured reaction force is zero: nothing to fit".into(),
        });
    }
    Ok((grid, problem))
}

/// Fit every `k_j`, `b_j` of the chain with known `masses` to a recorded run (module
/// docs). The run must start at rest and should excite the chain richly (a multi-sine
/// covering its modes, under closed loop, unsaturated).
pub fn output_error_fit(
    rec: &ActuatorRecord<'_>,
    act: &ActuatorParams,
    masses: &[f64],
    opts: &OutputErrorOptions,
) -> Result<ChainFit, ChainIdError> {
    let (grid, problem) = setup(rec, act, masses, opts)?;
    let short = problem.segment_samples(opts.segment_time);
    let rms = problem.rms_measured();
    // The grid is scored on the plain cost over the first `grid_time` of the record (it
    // only ranks): with free block states a soft chain (slow free responses) absorbs too
    // much of any residual, which would bias the ranking.
    let prefix = ((opts.grid_time / rec.ts).round() as usize).max(problem.min_len());
    let starts = if prefix < rec.len() {
        let head = ActuatorRecord {
            ts: rec.ts,
            current: &rec.current[..prefix],
            position: &rec.position[..prefix],
            velocity: &rec.velocity[..prefix],
        };
        let p = problem.with_record(&head, act);
        grid.local_minima(&p, None, opts.starts)?
    } else {
        grid.local_minima(&problem, None, opts.starts)?
    };
    let mut best: Option<(LmOutcome, usize, Vec<f64>)> = None;
    let mut tried = 0;
    for (shape, k, b) in starts {
        tried += 1;
        // The best chain of this shape, then the staged fit.
        let form = Form::Shaped(&grid.shapes[shape]);
        let (first, k, b) = problem.stage(form, short, &k, &b, opts.max_iterations)?;
        let (out, iterations) =
            problem.staged_fit(&k, &b, opts.segment_time, opts.max_iterations)?;
        let cost = sum_sq(&out.residual);
        let explained =
            (cost / out.residual.len() as f64).sqrt() <= opts.accept_relative_residual * rms;
        if best
            .as_ref()
            .is_none_or(|(o, _, _)| cost < sum_sq(&o.residual))
        {
            best = Some((out, iterations + first.iterations, k));
        }
        if explained {
            break;
        }
    }
    let Some((out, iterations, start)) = best else {
        return Err(ChainIdError::Numerical("output-error fit"));
    };
    let mut fit = finish(&problem, out, iterations, start, opts);
    fit.starts_tried = tried;
    Ok(fit)
}

/// [`output_error_fit`] without the grid: the staged fit from a given chain
/// (`start_stiffness`, `start_damping`, all > 0), e.g. a previous identification.
pub fn output_error_fit_from(
    rec: &ActuatorRecord<'_>,
    act: &ActuatorParams,
    masses: &[f64],
    start_stiffness: &[f64],
    start_damping: &[f64],
    opts: &OutputErrorOptions,
) -> Result<ChainFit, ChainIdError> {
    check_chain(masses, start_stiffness, start_damping)?;
    if let Some(j) = start_damping.iter().position(|&b| b <= 0.0) {
        return Err(ChainIdError::InvalidArgument {
            what: "start_damping",
            why: format!("start_damping[{j}] = 0: the fit is log-parameterised, start > 0"),
        });
    }
    let (_, problem) = setup(rec, act, masses, opts)?;
    let (out, iterations) = problem.staged_fit(
        start_stiffness,
        start_damping,
        opts.segment_time,
        opts.max_iterations,
    )?;
    Ok(finish(
        &problem,
        out,
        iterations,
        start_stiffness.to_vec(),
        opts,
    ))
}

/// The fit from the last stage's outcome: values, σ, notes and warnings.
fn finish(
    problem: &Problem<'_>,
    out: LmOutcome,
    iterations: usize,
    start_stiffness: Vec<f64>,
    opts: &OutputErrorOptions,
) -> ChainFit {
    let n = out.theta.len() / 2;
    let p = 2 * n;
    let (stiffness, damping) = Form::Full.chain(&out.theta, n);
    let m = out.residual.len();
    let lags = (opts.covariance_lag_time / problem.ts()).round() as usize;
    let (cov_hac, cov_white) = covariances(&out.jacobian, &out.residual, lags);
    let sig = |cov: &Option<DMatrix<f64>>, i: usize| {
        cov.as_ref()
            .map_or(f64::INFINITY, |c| c[(i, i)].max(0.0).sqrt())
    };
    let stiffness_sigma: Vec<f64> = (0..n).map(|j| stiffness[j] * sig(&cov_hac, j)).collect();
    let damping_sigma: Vec<f64> = (0..n).map(|j| damping[j] * sig(&cov_hac, n + j)).collect();
    let stiffness_sigma_white = (0..n).map(|j| stiffness[j] * sig(&cov_white, j)).collect();
    let damping_sigma_white = (0..n)
        .map(|j| damping[j] * sig(&cov_white, n + j))
        .collect();
    let correlation = match &cov_hac {
        Some(c) => (0..p * p)
            .map(|idx| {
                let (r, col) = (idx / p, idx % p);
                c[(r, col)] / (c[(r, r)] * c[(col, col)]).sqrt()
            })
            .collect(),
        None => vec![f64::NAN; p * p],
    };
    let mut notes = Vec::new();
    for j in 0..n {
        for (param, value, sigma) in [
            (ChainParam::Stiffness(j), stiffness[j], stiffness_sigma[j]),
            (ChainParam::Damping(j), damping[j], damping_sigma[j]),
        ] {
            let relative_sigma = sigma / value;
            if relative_sigma.is_nan() || relative_sigma > opts.poor_relative_sigma {
                notes.push(IdentifiabilityNote {
                    param,
                    value,
                    relative_sigma,
                });
            }
        }
    }
    let rms_residual = (sum_sq(&out.residual) / m as f64).sqrt();
    let rms_measured = problem.rms_measured();
    let mut warnings = Vec::new();
    if !out.converged {
        warnings.push(format!(
            "the last stage stopped at the iteration limit ({})",
            opts.max_iterations
        ));
    }
    let relative = rms_residual / rms_measured;
    if relative > opts.accept_relative_residual {
        warnings.push(format!(
            "the fit leaves {:.1} % (RMS) of the reaction force unexplained: noise (a weak \
             excitation), a local minimum, a wrong chain structure (masses) or an \
             unmodelled effect",
            100.0 * relative
        ));
    }
    ChainFit {
        stiffness,
        damping,
        stiffness_sigma,
        damping_sigma,
        stiffness_sigma_white,
        damping_sigma_white,
        correlation,
        rms_residual,
        rms_measured,
        samples: m,
        iterations,
        converged: out.converged,
        start_stiffness,
        starts_tried: 1,
        notes,
        warnings,
    }
}
