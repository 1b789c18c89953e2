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
//! **Fit.** `θ = [ln k_0..ln k_{n−1}, ln b_0..ln b_{n−1}]` (positivity), minimise
//! `Σ d_j²` by Levenberg–Marquardt with a central-difference Jacobian, starting from
//! the best point of a grid over uniform chains: `k` from the first clamped mode
//! `f_1 = √(k·λ_1)/2π` (`λ_1` of the unit-stiffness clamped chain with the known
//! masses) over `grid_first_mode_hz`, and `b = 2ζ·k/ω_1` (proportional damping,
//! modal damping ratio `ζ` of the first mode) over `grid_damping_ratio`.
//!
//! **Uncertainty.** `Cov(θ) ≈ (JᵀJ)⁻¹·S·(JᵀJ)⁻¹`. The plain Gauss–Newton form,
//! `S = s²·JᵀJ` with `s² = Σd²/(m − p)`, assumes white residuals; the zero-phase filter
//! makes them strongly correlated and that form understates σ several-fold. `S` is
//! therefore the Newey–West (Bartlett lag window) estimate
//! `S = Σ_{|l|≤L} (1 − |l|/(L+1))·Σ_k d_k·d_{k+l}·J_kᵀJ_{k+l}`, `L ≈ 4/(f_c·Ts)`. Both are
//! approximations (stationary residual, lag window long enough); both are reported.
//! `σ(k_j) = k_j·σ(θ_j)` (delta method on the log). A parameter whose relative σ exceeds
//! `poor_relative_sigma` (30 %) is reported as poorly identified.

use std::fmt;

use flexlab_model::ChainParams;
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::foh::{hold_slopes, ChainFoh};
use super::lm::{levenberg_marquardt, normal_equations, sum_sq, LmOptions};
use super::zero_phase::Butter2;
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
    /// Grid points of the uniform-chain stiffness (via the first clamped mode).
    pub grid_stiffness: usize,
    /// Grid points of the uniform-chain damping (via the first mode's damping ratio).
    pub grid_damping: usize,
    /// Range of the first clamped mode spanned by the grid (Hz).
    pub grid_first_mode_hz: (f64, f64),
    /// Range of the first mode's damping ratio spanned by the grid.
    pub grid_damping_ratio: (f64, f64),
    /// Block length (s) of the first multiple-shooting stage (the second uses 4×);
    /// 0 skips them.
    pub segment_time: f64,
    /// Levenberg–Marquardt iterations at most, per stage.
    pub max_iterations: usize,
    /// Relative σ above which a parameter is reported as poorly identified.
    pub poor_relative_sigma: f64,
}

impl Default for OutputErrorOptions {
    fn default() -> Self {
        Self {
            cutoff_hz: 35.0,
            edge_time: 0.05,
            grid_stiffness: 16,
            grid_damping: 6,
            grid_first_mode_hz: (0.5, 40.0),
            grid_damping_ratio: (0.002, 0.2),
            segment_time: 0.1,
            max_iterations: 30,
            poor_relative_sigma: 0.3,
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
    /// Levenberg–Marquardt iterations used.
    pub iterations: usize,
    /// Whether LM stopped on its tolerances (false: iteration limit).
    pub converged: bool,
    /// Uniform `(k, b)` chosen by the grid search, LM's start.
    pub grid_start: (f64, f64),
    /// Parameters whose relative σ exceeds the options' threshold.
    pub notes: Vec<IdentifiabilityNote>,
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
        values: measured_unchecked(rec, act),
    })
}

fn measured_unchecked(rec: &ActuatorRecord<'_>, act: &ActuatorParams) -> Vec<f64> {
    let (x, i, ts) = (rec.position, rec.current, rec.ts);
    let w = hold_slopes(x, ts);
    let par = |k: usize| act.parasitic_force(0.5 * (x[k] + x[k - 1]), w[k]);
    (2..x.len())
        .map(|k| {
            act.kf * 0.5 * (i[k] + i[k - 1]) - act.mass * (w[k] - w[k - 1]) / ts
                + 0.5 * (par(k) + par(k - 1))
        })
        .collect()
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

/// `(f_{j−1} + 10·f_j + f_{j+1})/12` for `j = 1..N−3`.
fn triangle(f: &[f64]) -> Vec<f64> {
    (1..f.len().saturating_sub(2))
        .map(|j| (f[j - 1] + 10.0 * f[j] + f[j + 1]) / 12.0)
        .collect()
}

/// Everything the cost needs, computed once.
struct Problem<'a> {
    masses: &'a [f64],
    x0: &'a [f64],
    w: Vec<f64>,
    ts: f64,
    /// Measured force at `t_j`, `j = 1..N−3` (aligned with [`triangle`]).
    measured: Vec<f64>,
    filter: Butter2,
    /// Compared window within the aligned series.
    lo: usize,
    hi: usize,
}

impl Problem<'_> {
    /// The filtered residual over the window; with `segment = Some(L)` (multiple
    /// shooting) each block of `L` samples has its best-fitting free response removed.
    fn residual(
        &self,
        stiffness: &[f64],
        damping: &[f64],
        segment: Option<usize>,
    ) -> Result<Vec<f64>, ChainIdError> {
        let foh = ChainFoh::new(self.masses, stiffness, damping, self.ts)?;
        let mut f = Vec::with_capacity(self.x0.len());
        foh.reaction_force(self.x0, &self.w, &mut f);
        let mut d: Vec<f64> = triangle(&f)
            .iter()
            .zip(&self.measured)
            .map(|(m, r)| r - m)
            .collect();
        self.filter.filtfilt(&mut d);
        let mut out = d[self.lo..self.hi].to_vec();
        if let Some(len) = segment {
            project_out_free_responses(&mut out, &foh.free_basis(len), len)?;
        }
        if out.iter().all(|x| x.is_finite()) {
            Ok(out)
        } else {
            Err(ChainIdError::Numerical("chain simulation"))
        }
    }

    fn residual_theta(
        &self,
        theta: &[f64],
        segment: Option<usize>,
    ) -> Result<Vec<f64>, ChainIdError> {
        let n = self.masses.len();
        let (k, b) = if theta.len() == 2 {
            (vec![theta[0].exp(); n], vec![theta[1].exp(); n])
        } else {
            (
                theta[..n].iter().map(|t| t.exp()).collect::<Vec<f64>>(),
                theta[n..].iter().map(|t| t.exp()).collect::<Vec<f64>>(),
            )
        };
        if k.iter().chain(&b).any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(ChainIdError::Numerical("parameter out of range"));
        }
        self.residual(&k, &b, segment)
    }
}

/// Multiple shooting: in each block of `len` samples (a shorter last block is dropped,
/// i.e. zeroed), remove the least-squares fit of the free-response basis — the effect of
/// an unknown chain state at the block's start — from the residual.
fn project_out_free_responses(
    r: &mut [f64],
    basis: &[Vec<f64>],
    len: usize,
) -> Result<(), ChainIdError> {
    let cols = basis.len();
    let b = DMatrix::from_fn(len, cols, |t, c| basis[c][t]);
    // Orthonormal basis of the free responses by a thin SVD (rank-revealing).
    let svd = b.svd(true, false);
    let Some(u) = svd.u else {
        return Err(ChainIdError::Numerical("free-response basis"));
    };
    let smax = svd.singular_values.max();
    let keep: Vec<usize> = (0..svd.singular_values.len())
        .filter(|&i| svd.singular_values[i] > 1e-10 * smax)
        .collect();
    let mut chunks = r.chunks_exact_mut(len);
    for block in &mut chunks {
        for &i in &keep {
            let ui = u.column(i);
            let c: f64 = ui.iter().zip(block.iter()).map(|(a, b)| a * b).sum();
            for (v, a) in block.iter_mut().zip(ui.iter()) {
                *v -= c * a;
            }
        }
    }
    for v in chunks.into_remainder() {
        *v = 0.0;
    }
    Ok(())
}

/// Smallest eigenvalue `λ_1` of `M⁻¹·K` for the unit-stiffness chain clamped at the
/// actuator (`ω_1² = k·λ_1` for a uniform chain of stiffness `k`).
fn unit_clamped_lambda(masses: &[f64]) -> f64 {
    let n = masses.len();
    let mut k = DMatrix::<f64>::zeros(n, n);
    for i in 0..n {
        k[(i, i)] += 1.0;
        if i + 1 < n {
            k[(i, i)] += 1.0;
            k[(i, i + 1)] -= 1.0;
            k[(i + 1, i)] -= 1.0;
        }
    }
    for r in 0..n {
        for c in 0..n {
            k[(r, c)] /= (masses[r] * masses[c]).sqrt();
        }
    }
    k.symmetric_eigenvalues()
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
}

fn log_space(lo: f64, hi: f64, count: usize) -> Vec<f64> {
    if count <= 1 {
        return vec![(lo * hi).sqrt()];
    }
    (0..count)
        .map(|i| lo * (hi / lo).powf(i as f64 / (count - 1) as f64))
        .collect()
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
    if !(opts.segment_time.is_finite() && opts.segment_time >= 0.0) {
        return bad(
            "segment_time",
            format!("{} must be finite and ≥ 0", opts.segment_time),
        );
    }
    if !(opts.edge_time.is_finite() && opts.edge_time >= 0.0) {
        return bad(
            "edge_time",
            format!("{} must be finite and ≥ 0", opts.edge_time),
        );
    }
    let (f_lo, f_hi) = opts.grid_first_mode_hz;
    if !(f_lo.is_finite() && f_hi.is_finite() && f_lo > 0.0 && f_hi >= f_lo) {
        return bad(
            "grid_first_mode_hz",
            format!("({f_lo}, {f_hi}) must be 0 < lo ≤ hi"),
        );
    }
    let (z_lo, z_hi) = opts.grid_damping_ratio;
    if !(z_lo.is_finite() && z_hi.is_finite() && z_lo > 0.0 && z_hi >= z_lo) {
        return bad(
            "grid_damping_ratio",
            format!("({z_lo}, {z_hi}) must be 0 < lo ≤ hi"),
        );
    }
    if opts.grid_stiffness == 0 || opts.grid_damping == 0 {
        return bad("grid", "the grid needs at least one point per axis".into());
    }
    if !(opts.poor_relative_sigma.is_finite() && opts.poor_relative_sigma > 0.0) {
        return bad(
            "poor_relative_sigma",
            format!("{} must be finite and > 0", opts.poor_relative_sigma),
        );
    }
    Ok(())
}

fn lm_options(max_iterations: usize) -> LmOptions {
    LmOptions {
        max_iterations,
        fd_step: 1e-4,
        cost_tolerance: 1e-10,
        step_tolerance: 1e-7,
        max_step: 1.0,
    }
}

/// Fit every `k_j`, `b_j` of the chain with known `masses` to a recorded run (module
/// docs), starting from the best uniform chain of a grid. The run must start at rest and
/// should excite the chain richly (a multi-sine covering its modes, under closed loop,
/// unsaturated).
pub fn output_error_fit(
    rec: &ActuatorRecord<'_>,
    act: &ActuatorParams,
    masses: &[f64],
    opts: &OutputErrorOptions,
) -> Result<ChainFit, ChainIdError> {
    let problem = Problem::new(rec, act, masses, opts)?;
    let n = masses.len();
    let short = problem.segment_samples(
        std::env::var("CHAIN_ID_GRID")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(opts.segment_time),
    );
    let lambda1 = unit_clamped_lambda(masses);
    let two_pi = 2.0 * std::f64::consts::PI;
    let mut best: Option<(f64, f64, f64)> = None;
    for f1 in log_space(
        opts.grid_first_mode_hz.0,
        opts.grid_first_mode_hz.1,
        opts.grid_stiffness,
    ) {
        let omega = two_pi * f1;
        let k = omega * omega / lambda1;
        for zeta in log_space(
            opts.grid_damping_ratio.0,
            opts.grid_damping_ratio.1,
            opts.grid_damping,
        ) {
            let b = 2.0 * zeta * k / omega;
            let cost = sum_sq(&problem.residual(&vec![k; n], &vec![b; n], short)?);
            if cost.is_finite() && best.is_none_or(|(c, _, _)| cost < c) {
                best = Some((cost, k, b));
            }
        }
    }
    let Some((_, k_grid, b_grid)) = best else {
        return Err(ChainIdError::Numerical("grid search"));
    };
    // The best uniform chain near the grid point (two parameters), then every link.
    let out = levenberg_marquardt(
        |t| problem.residual_theta(t, short),
        vec![k_grid.ln(), b_grid.ln()],
        lm_options(opts.max_iterations),
    )?;
    let (k_start, b_start) = (out.theta[0].exp(), out.theta[1].exp());
    let mut fit = problem.refine(&vec![k_start; n], &vec![b_start; n], opts)?;
    fit.grid_start = (k_start, b_start);
    Ok(fit)
}

/// [`output_error_fit`] without the grid: Levenberg–Marquardt from a given chain
/// (`start_stiffness`, `start_damping`, all > 0), e.g. a previous identification.
/// `grid_start` of the result is the mean of the start values.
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
    let problem = Problem::new(rec, act, masses, opts)?;
    let mut fit = problem.refine(start_stiffness, start_damping, opts)?;
    let n = masses.len() as f64;
    fit.grid_start = (
        start_stiffness.iter().sum::<f64>() / n,
        start_damping.iter().sum::<f64>() / n,
    );
    Ok(fit)
}

impl<'a> Problem<'a> {
    fn new(
        rec: &ActuatorRecord<'a>,
        act: &ActuatorParams,
        masses: &'a [f64],
        opts: &OutputErrorOptions,
    ) -> Result<Self, ChainIdError> {
        check_ts(rec.ts)?;
        check_options(opts, rec.ts)?;
        check_masses(masses)?;
        check_actuator(act)?;
        let p = 2 * masses.len();
        let edge = (opts.edge_time / rec.ts).ceil() as usize;
        rec.validate(
            20 * p + 10 + 2 * edge + 4,
            "the output-error fit (edges plus 20 samples per parameter)",
        )?;
        let big_n = rec.len();
        let mut measured = measured_unchecked(rec, act);
        measured.truncate(big_n - 3); // j = 1..N−3, aligned with the model side
        let aligned = measured.len();
        let problem = Problem {
            masses,
            x0: rec.position,
            w: hold_slopes(rec.position, rec.ts),
            ts: rec.ts,
            measured,
            filter: Butter2::new(opts.cutoff_hz, rec.ts),
            lo: edge,
            hi: aligned - edge,
        };
        if problem.rms_measured() == 0.0 {
            return Err(ChainIdError::Degenerate {
                what: "output-error fit",
                why: "the measured reaction force is zero: nothing to fit".into(),
            });
        }
        Ok(problem)
    }

    /// Block length of a multiple-shooting stage, `None` (plain output error) when
    /// `seconds` is 0 or the window holds fewer than two blocks.
    fn segment_samples(&self, seconds: f64) -> Option<usize> {
        let len = (seconds / self.ts).round() as usize;
        let p = 2 * self.masses.len();
        (len > 4 * p && 2 * len <= self.hi - self.lo).then_some(len)
    }

    fn rms_measured(&self) -> f64 {
        let mut filtered = self.measured.clone();
        self.filter.filtfilt(&mut filtered);
        let window = &filtered[self.lo..self.hi];
        (sum_sq(window) / window.len() as f64).sqrt()
    }

    /// Levenberg–Marquardt from a start chain, then σ and notes.
    fn refine(
        &self,
        start_stiffness: &[f64],
        start_damping: &[f64],
        opts: &OutputErrorOptions,
    ) -> Result<ChainFit, ChainIdError> {
        let n = self.masses.len();
        let p = 2 * n;
        let theta0: Vec<f64> = start_stiffness
            .iter()
            .chain(start_damping)
            .map(|v| v.ln())
            .collect();
        // Multiple shooting on short, then longer blocks, then the plain output error.
        let mut stages: Vec<Option<usize>> = match std::env::var("CHAIN_ID_SCHED") {
            Ok(v) => v
                .split(',')
                .map(|x| self.segment_samples(x.parse().unwrap_or(0.0)))
                .collect(),
            Err(_) => vec![
                self.segment_samples(opts.segment_time),
                self.segment_samples(4.0 * opts.segment_time),
                self.segment_samples(16.0 * opts.segment_time),
            ],
        };
        stages.push(None);
        let mut theta = theta0;
        let mut iterations = 0;
        let mut last = None;
        for segment in stages {
            let out = levenberg_marquardt(
                |t| self.residual_theta(t, segment),
                theta,
                lm_options(opts.max_iterations),
            )?;
            iterations += out.iterations;
            theta = out.theta.clone();
            if std::env::var_os("CHAIN_ID_DEBUG").is_some() {
                let v: Vec<f64> = theta.iter().map(|t| t.exp()).collect();
                eprintln!(
                    "stage {segment:?}: cost {:.4e} it {} θ {v:.4?}",
                    sum_sq(&out.residual),
                    out.iterations
                );
            }
            last = Some(out);
        }
        let Some(out) = last else {
            return Err(ChainIdError::Numerical("output-error fit"));
        };
        let stiffness: Vec<f64> = out.theta[..n].iter().map(|t| t.exp()).collect();
        let damping: Vec<f64> = out.theta[n..].iter().map(|t| t.exp()).collect();
        let m = out.residual.len();
        let (cov_hac, cov_white) = covariances(&out.jacobian, &out.residual, opts, self.ts);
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
                if !(relative_sigma <= opts.poor_relative_sigma) {
                    notes.push(IdentifiabilityNote {
                        param,
                        value,
                        relative_sigma,
                    });
                }
            }
        }
        Ok(ChainFit {
            stiffness,
            damping,
            stiffness_sigma,
            damping_sigma,
            stiffness_sigma_white,
            damping_sigma_white,
            correlation,
            rms_residual: (sum_sq(&out.residual) / m as f64).sqrt(),
            rms_measured: self.rms_measured(),
            samples: m,
            iterations,
            converged: out.converged,
            grid_start: (f64::NAN, f64::NAN),
            notes,
        })
    }
}

/// `(Newey–West, white)` covariances of `θ` (module docs); `None` when `JᵀJ` is singular.
fn covariances(
    cols: &[Vec<f64>],
    r: &[f64],
    opts: &OutputErrorOptions,
    ts: f64,
) -> (Option<DMatrix<f64>>, Option<DMatrix<f64>>) {
    let p = cols.len();
    let m = r.len();
    let (h, _) = normal_equations(cols, r);
    let Some(h_inv) = h.try_inverse() else {
        return (None, None);
    };
    let dof = (m.saturating_sub(p)).max(1) as f64;
    let s2 = sum_sq(r) / dof;
    let white = &h_inv * s2;
    // Scores g_k = d_k·J_k, then the Bartlett-weighted lagged sums.
    let lags = ((4.0 / (opts.cutoff_hz * ts)).ceil() as usize).min(m.saturating_sub(1));
    let g: Vec<Vec<f64>> = cols
        .iter()
        .map(|c| c.iter().zip(r).map(|(j, d)| j * d).collect())
        .collect();
    let mut s = DMatrix::<f64>::zeros(p, p);
    for a in 0..p {
        for b in 0..p {
            let (ga, gb) = (&g[a], &g[b]);
            let mut acc: f64 = ga.iter().zip(gb).map(|(x, y)| x * y).sum();
            for l in 1..=lags {
                let wgt = 1.0 - l as f64 / (lags + 1) as f64;
                let fwd: f64 = ga[..m - l].iter().zip(&gb[l..]).map(|(x, y)| x * y).sum();
                let bwd: f64 = gb[..m - l].iter().zip(&ga[l..]).map(|(x, y)| x * y).sum();
                acc += wgt * (fwd + bwd);
            }
            s[(a, b)] = acc;
        }
    }
    let hac = &h_inv * s * &h_inv * (m as f64 / dof);
    (Some(hac), Some(white))
}
