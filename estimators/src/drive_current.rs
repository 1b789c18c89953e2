//! The current the drive delivered, predicted from its command (docs/method.md §4, "The
//! current regressor").
//!
//! The current sensor's noise enters the actuator regression as noise on a regressor: it
//! sits in the equation residual as `kf·T(n)` and dominates the spread of `m̂`, `k̂f` on a
//! noisy sensor. The command the controller sent carries no sensor noise and does not
//! depend on it (the identification runs' controller closes its loop on the encoder), so it
//! is an instrument: the measured current is fitted on the command once over all runs of
//! the drive,
//!
//! ```text
//! i_k = γ·y_{k−d} + β·(y_{k−d} − y_{k−d−1}) + c + n_k,
//! y_k = the mean over [t_{k−1}, t_k) of a first-order current loop of time constant τ
//!       driven by u_k = sat(c_{k−1}), the command held over that interval (y = u at τ = 0)
//! ```
//!
//! (`sat` the current limit; `γ` the sensor's gain relative to the command; `d` a transport
//! delay in whole samples; `τ` the current loop's time constant; `β` a residual lag, so that
//! `d + τ − β/γ` is the drive's mean delay; `c` the sensor's offset). First the pure delay
//! (`τ = 0`, `β = 0`) of least residual over `0..=MAX_DELAY` (outliers counted at the
//! tolerance); then a current loop at every delay up to that one, `τ` on a grid of factors
//! `√2` from a quarter sample to [`LOOP_TIME_CONSTANT_MAX`] refined by golden section, kept
//! only if it lowers the residual by an F statistic above [`LOOP_SIGNIFICANCE`]²; then `β`,
//! kept only if it exceeds [`LAG_SIGNIFICANCE`] of its σ — its estimate's noise moves the
//! friction and cogging coefficients (±1 % of `F_c` on `sim`), so a drive without a lag keeps
//! `β = 0`, and where it is fitted the identification adds its effect to σ. The regression
//! then uses `î_k = γ·y_{k−d} + β·(y_{k−d} − y_{k−d−1})` (two-stage least squares), without
//! `c`: an offset of the sensor is not a force (and its estimate's noise would be one). Few
//! parameters on thousands of samples: a free impulse response of 16 taps, tried first, was
//! ill-conditioned on the smooth commands, and its noisy taps moved the viscous
//! coefficient by up to 4 % on `sim`. A sample whose measurement differs from the fit by
//! more than [`OUTLIER_SIGMAS`]·σ̂ (a command the drive did not carry out) keeps its
//! measurement and is counted; σ̂ is the sensor's white noise from the run
//! ([`current_noise_std`]). A drive the model does not describe and a run without a
//! recorded command use the measured current throughout, and [`DeliveredCurrent::why`]
//! says so. "Does not describe": the fit's RMS residual above [`MAX_RESIDUAL_RATIO`]·σ̂; or
//! its *in-band* residual — the means of [`BAND_BLOCK`] consecutive residuals, where the
//! regression's low-passes look — above [`MAX_IN_BAND_RATIO`] times the variance white
//! noise gives them (`σ̂²/BAND_BLOCK`): a model error at the excitation's frequencies
//! biases the regression while adding little to the total RMS (a 30 Hz current loop behind
//! a free 16-tap response: 1.04× the noise in RMS but 1.5× in band on `lab-noisy`, and
//! 0.12 % on `k̂f` when used); or more than [`MAX_FALLBACK_FRACTION`] of the samples
//! outliers.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// A sample further than this many σ̂ from the prediction keeps its measurement.
pub const OUTLIER_SIGMAS: f64 = 5.0;
/// The fit's RMS residual over σ̂ above which the command model is not used.
pub const MAX_RESIDUAL_RATIO: f64 = 1.1;
/// Samples per block of the in-band test: the regression's low-passes average over about
/// ten samples (`1/g` at 100 rad/s and 1 kHz).
pub const BAND_BLOCK: usize = 10;
/// The in-band residual's variance over the white noise's (`σ̂²/BAND_BLOCK` per block mean)
/// above which the command model is not used: about 6 standard deviations of the ratio over
/// the 1600 blocks of two 8 s runs.
pub const MAX_IN_BAND_RATIO: f64 = 1.2;
/// The fraction of outliers above which the command model is not used.
pub const MAX_FALLBACK_FRACTION: f64 = 0.1;
/// Passes of the fit, each without the previous pass's outliers.
const FIT_PASSES: usize = 4;
/// The longest transport delay searched (samples).
pub const MAX_DELAY: usize = 8;
/// The lag `β` is fitted only if its estimate exceeds this many of its σ.
pub const LAG_SIGNIFICANCE: f64 = 4.0;
/// The longest current-loop time constant searched (samples).
pub const LOOP_TIME_CONSTANT_MAX: f64 = 16.0;
/// A current loop is fitted only if it explains more than a pure delay by an F statistic
/// above this squared (one more parameter; its time constant chosen from a search).
pub const LOOP_SIGNIFICANCE: f64 = 5.0;

/// The white noise on a measured current, from the run itself (docs/method.md §7.1): the
/// third difference `Δ³i_k = i_k − 3i_{k−1} + 3i_{k−2} − i_{k−3}` of white noise of standard
/// deviation σ has standard deviation `√20·σ`, while the drive's smooth current (multi-sines
/// below 20 Hz at 1 kHz) contributes `(2πf·Ts)³` of its amplitude, thousandths of the noise.
/// Robust to the steps and the odd outlier: `σ̂ = 1.4826·median|Δ³i| / √20`. `None` with
/// fewer than 100 samples or a non-finite current.
pub fn current_noise_std(current: &[f64]) -> Option<f64> {
    if current.len() < 100 || current.iter().any(|c| !c.is_finite()) {
        return None;
    }
    let mut d: Vec<f64> = current
        .windows(4)
        .map(|w| (w[3] - 3.0 * w[2] + 3.0 * w[1] - w[0]).abs())
        .collect();
    let mid = d.len() / 2;
    let (_, median, _) = d.select_nth_unstable_by(mid, f64::total_cmp);
    Some(1.4826 * *median / 20f64.sqrt())
}

/// One run's currents: measured, and the commands sent (`command[k]` computed at sample
/// `k`, held over `[t_k, t_{k+1})`; non-finite where none was recorded).
#[derive(Debug, Clone, Copy)]
pub struct CurrentRecord<'a> {
    /// Measured current per sample (A).
    pub measured: &'a [f64],
    /// Command per sample (A, before the limit), if the run recorded it.
    pub command: Option<&'a [f64]>,
}

/// Where a run's regressor current came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CurrentSource {
    /// `î` predicted from the command (outliers measured).
    Command,
    /// The measured current.
    Measured,
}

/// The fitted drive and what it did on one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeliveredCurrent {
    /// Where the regressor current came from.
    pub source: CurrentSource,
    /// `γ`, `β`, `c` (A) of the fit over all runs; NaN when not fitted.
    pub gain: f64,
    pub lag: f64,
    pub offset: f64,
    /// The whole-sample delay `d` of the fit (0 when not fitted).
    pub delay_samples: usize,
    /// The current loop's time constant `τ` (samples; 0: none fitted).
    #[serde(default)]
    pub time_constant: f64,
    /// The drive's mean delay `d + τ − β/γ` (samples; NaN when not fitted).
    pub mean_delay: f64,
    /// One-σ of `γ` and of `β` (0 when `β` was not fitted).
    pub gain_sigma: f64,
    pub lag_sigma: f64,
    /// RMS of `i − î` over the fit's samples (A).
    pub residual_rms: f64,
    /// The in-band residual's variance over white noise's.
    pub in_band: f64,
    /// σ̂ of the measured current (A).
    pub noise_std: f64,
    /// A sample further than this from `î` keeps its measurement (A).
    pub tolerance: f64,
    /// Samples of this run whose command exceeded the current limit.
    pub at_limit: usize,
    /// Samples of this run that kept their measurement (outliers, no command).
    pub measured_samples: usize,
    /// Samples of this run.
    pub samples: usize,
    /// One sentence for the notes.
    pub why: String,
}

/// The drive model fitted over runs.
struct Fit {
    theta: Vector3<f64>,
    delay: usize,
    tau: f64,
    gain_sigma: f64,
    lag_sigma: f64,
    rms: f64,
    in_band: f64,
    noise: f64,
    tol: f64,
}

impl Fit {
    /// `d + τ − β/γ` (samples).
    fn mean_delay(&self) -> f64 {
        self.delay as f64 + self.tau - self.theta[1] / self.theta[0]
    }
}

/// The current a first-order current loop of time constant `tau` samples delivers over
/// each interval `[t_{k−1}, t_k)` (its mean there), driven by the command held over it,
/// `sat(c_{k−1})`; `tau = 0`: the held command itself. NaN where there is no command (the
/// loop's state carries over).
fn loop_response(command: Option<&[f64]>, n: usize, limit: f64, tau: f64) -> Vec<f64> {
    let command = command.unwrap_or(&[]);
    let (p, phi) = if tau > 0.0 {
        let x = 1.0 / tau;
        ((-x).exp(), -(-x).exp_m1() / x)
    } else {
        (0.0, 0.0)
    };
    let mut state = 0.0;
    (0..n)
        .map(|k| {
            let u = k
                .checked_sub(1)
                .and_then(|j| command.get(j))
                .copied()
                .filter(|c| c.is_finite())
                .map(|c| c.clamp(-limit, limit));
            match u {
                Some(u) => {
                    let y = u + (state - u) * phi;
                    state = u + (state - u) * p;
                    y
                }
                None => f64::NAN,
            }
        })
        .collect()
}

/// `(y_{k−d}, y_{k−d} − y_{k−d−1}, 1)` where both exist (`y` a [`loop_response`]).
fn regressors(series: &[f64], k: usize, d: usize) -> Option<Vector3<f64>> {
    let j = k.checked_sub(d)?;
    let u = *series.get(j)?;
    let prev = *series.get(j.checked_sub(1)?)?;
    (u.is_finite() && prev.is_finite()).then(|| Vector3::new(u, u - prev, 1.0))
}

/// The fit at delay `d`: four passes from the drive that follows its command exactly, each
/// without the outliers of the one before; `(θ, (AᵀA)⁻¹, rows)`.
fn fit_at(
    runs: &[CurrentRecord<'_>],
    series: &[Vec<f64>],
    d: usize,
    lag: bool,
    skip: usize,
    tol: f64,
) -> Option<(Vector3<f64>, Matrix3<f64>, usize)> {
    let mut theta = Vector3::new(1.0, 0.0, 0.0);
    let mut inv = Matrix3::zeros();
    let mut rows = 0;
    for _ in 0..FIT_PASSES {
        let mut ata = Matrix3::<f64>::zeros();
        let mut atb = Vector3::<f64>::zeros();
        let mut n = 0usize;
        for (r, y) in runs.iter().zip(series) {
            for k in skip..r.measured.len() {
                let Some(mut a) = regressors(y, k, d) else {
                    continue;
                };
                if !lag {
                    a[1] = 0.0;
                }
                let i = r.measured[k];
                if (i - a.dot(&theta)).abs() > tol {
                    continue;
                }
                ata += a * a.transpose();
                atb += a * i;
                n += 1;
            }
        }
        if !lag {
            // β pinned to 0.
            ata[(1, 1)] = 1.0;
        }
        inv = ata.try_inverse()?;
        theta = inv * atb;
        rows = n;
    }
    if !lag {
        inv[(1, 1)] = 0.0;
    }
    Some((theta, inv, rows))
}

/// The residual's sum of squares over the inliers and the in-band ratio (the means of
/// [`BAND_BLOCK`] consecutive inliers against `σ̂²/BAND_BLOCK`).
fn residuals(
    runs: &[CurrentRecord<'_>],
    series: &[Vec<f64>],
    theta: &Vector3<f64>,
    d: usize,
    skip: usize,
    tol: f64,
    noise: f64,
) -> Residuals {
    let mut ss = 0.0;
    let (mut block_sq, mut blocks) = (0.0, 0usize);
    let mut candidates = 0usize;
    for (r, y) in runs.iter().zip(series) {
        let (mut sum, mut count) = (0.0, 0usize);
        for k in skip..r.measured.len() {
            let e = regressors(y, k, d).map(|a| r.measured[k] - a.dot(theta));
            candidates += usize::from(e.is_some());
            let e = e.filter(|e| e.abs() <= tol);
            match e {
                Some(e) => {
                    ss += e * e;
                    sum += e;
                    count += 1;
                    if count == BAND_BLOCK {
                        let mean = sum / BAND_BLOCK as f64;
                        block_sq += mean * mean;
                        blocks += 1;
                        (sum, count) = (0.0, 0);
                    }
                }
                None => (sum, count) = (0.0, 0),
            }
        }
    }
    let in_band = if blocks > 0 {
        block_sq / blocks as f64 * BAND_BLOCK as f64 / (noise * noise).max(f64::MIN_POSITIVE)
    } else {
        f64::INFINITY
    };
    Residuals {
        ss,
        in_band,
        candidates,
    }
}

struct Residuals {
    /// Sum of squares over the inliers.
    ss: f64,
    /// The in-band ratio.
    in_band: f64,
    /// Samples with commands (inliers and outliers).
    candidates: usize,
}

fn fit(runs: &[CurrentRecord<'_>], limit: f64, skip: usize, rounding: f64) -> Result<Fit, String> {
    let mut noise: Option<f64> = None;
    for r in runs {
        if r.command.is_none() {
            return Err("no command recorded".into());
        }
        let s = current_noise_std(r.measured)
            .ok_or("the current's noise cannot be estimated (short or not finite)")?;
        noise = Some(noise.map_or(s, |n: f64| n.max(s)));
    }
    let noise = noise.ok_or("no run")?;
    // A noise-free current agrees with its command exactly; any tolerance above rounding.
    let tol = (OUTLIER_SIGMAS * noise).max(rounding);
    // Every delay on the same samples (those with MAX_DELAY + 1 commands before them).
    let skip = skip.max(MAX_DELAY + 2);
    let series_of = |tau: f64| -> Vec<Vec<f64>> {
        runs.iter()
            .map(|r| loop_response(r.command, r.measured.len(), limit, tau))
            .collect()
    };
    // A model's score: the residual's sum of squares with outliers counted at the tolerance
    // (one that rejects samples is not favoured by fitting fewer), and its sample count.
    let score = |series: &[Vec<f64>], d: usize| -> Option<(f64, usize)> {
        let (theta, _, rows) = fit_at(runs, series, d, false, skip, tol)?;
        if rows < 100 {
            return None;
        }
        let r = residuals(runs, series, &theta, d, skip, tol, noise);
        Some((
            r.ss + r.candidates.saturating_sub(rows) as f64 * tol * tol,
            r.candidates,
        ))
    };
    // 1. The pure delay (no loop, β = 0) of least score.
    let plain = series_of(0.0);
    let mut best: Option<(f64, usize, usize)> = None;
    for d in 0..=MAX_DELAY {
        if let Some((sc, n)) = score(&plain, d) {
            if best.is_none_or(|b| sc < b.0) {
                best = Some((sc, n, d));
            }
        }
    }
    let Some((plain_score, candidates, plain_delay)) = best else {
        return Err(
            "the commands do not determine the drive (constant, missing, or no sample agrees \
             with its command)"
                .into(),
        );
    };
    // 2. A first-order current loop: its time constant on a grid (factors √2 from a quarter
    // sample to LOOP_TIME_CONSTANT_MAX) at every delay up to the pure delay's (the loop's
    // lag accounts for some of it), refined between the grid neighbours (golden section).
    let grid: Vec<f64> = (0..)
        .map(|j| 0.25 * std::f64::consts::SQRT_2.powi(j))
        .take_while(|t| *t <= LOOP_TIME_CONSTANT_MAX)
        .collect();
    let grid_series: Vec<Vec<Vec<f64>>> = grid.iter().map(|&t| series_of(t)).collect();
    // Per delay: the grid's best time constant, refined; the best over the delays.
    let mut loop_best: Option<(f64, usize, f64)> = None;
    for d in 0..=plain_delay {
        let mut at: Option<(f64, usize)> = None;
        for (i, series) in grid_series.iter().enumerate() {
            if let Some((sc, _)) = score(series, d) {
                if at.is_none_or(|b| sc < b.0) {
                    at = Some((sc, i));
                }
            }
        }
        let Some((_, i)) = at else { continue };
        let lo = grid[i.saturating_sub(1)].ln();
        let hi = grid[(i + 1).min(grid.len() - 1)].ln();
        let f = |ln_tau: f64| score(&series_of(ln_tau.exp()), d).map_or(f64::INFINITY, |s| s.0);
        let (ln_tau, sc) = golden_section(f, lo, hi, 10);
        if loop_best.is_none_or(|b| sc < b.0) {
            loop_best = Some((sc, d, ln_tau.exp()));
        }
    }
    // Kept only if it explains significantly more than the pure delay: one more parameter,
    // an F statistic above LOOP_SIGNIFICANCE².
    let (delay, tau) = match loop_best {
        Some((sc, d, tau))
            if plain_score - sc
                > LOOP_SIGNIFICANCE * LOOP_SIGNIFICANCE * sc
                    / candidates.saturating_sub(4).max(1) as f64 =>
        {
            (d, tau)
        }
        _ => (plain_delay, 0.0),
    };
    let series = series_of(tau);
    // The lag only where the data ask for it: its estimate's noise moves the friction and
    // cogging coefficients (±1 % of F_c on `sim` at 2 mA), so an insignificant β stays 0.
    // A candidate with its residual variance `s²` (three parameters).
    let candidate = |lag: bool| {
        let (theta, inv, rows) = fit_at(runs, &series, delay, lag, skip, tol)?;
        let r = residuals(runs, &series, &theta, delay, skip, tol, noise);
        let s2 = r.ss / (rows.saturating_sub(3)).max(1) as f64;
        Some((theta, inv, rows, r, s2))
    };
    let lagged = candidate(true).filter(|(t, inv, _, _, s2)| {
        t[1].abs() > LAG_SIGNIFICANCE * (s2 * inv[(1, 1)]).max(0.0).sqrt()
    });
    let Some((theta, inv, rows, r, s2)) = lagged.or_else(|| candidate(false)) else {
        return Err("the commands do not determine the drive".into());
    };
    Ok(Fit {
        theta,
        delay,
        tau,
        gain_sigma: (s2 * inv[(0, 0)]).max(0.0).sqrt(),
        lag_sigma: (s2 * inv[(1, 1)]).max(0.0).sqrt(),
        rms: (r.ss / rows as f64).sqrt(),
        in_band: r.in_band,
        noise,
        tol,
    })
}

/// The minimum of `f` on `[lo, hi]` by golden section (`iterations` steps): `(x, f(x))`.
fn golden_section(f: impl Fn(f64) -> f64, lo: f64, hi: f64, iterations: usize) -> (f64, f64) {
    let r = (5f64.sqrt() - 1.0) / 2.0;
    let (mut a, mut b) = (lo, hi);
    let mut c = b - r * (b - a);
    let mut d = a + r * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..iterations {
        if fc < fd {
            b = d;
            d = c;
            fd = fc;
            c = b - r * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + r * (b - a);
            fd = f(d);
        }
    }
    if fc < fd {
        (c, fc)
    } else {
        (d, fd)
    }
}

/// The regressor rows `(y_{k−d}, Δy_{k−d}, 1)` of `r` under a fit, at the samples that take
/// the prediction: where the rows exist and the measurement agrees with `θ·row` within
/// `tol`; `None` where the sample keeps its measurement.
fn inlier_rows(
    theta: &Vector3<f64>,
    d: usize,
    tau: f64,
    tol: f64,
    r: &CurrentRecord<'_>,
    limit: f64,
) -> Vec<Option<Vector3<f64>>> {
    let series = loop_response(r.command, r.measured.len(), limit, tau);
    (0..r.measured.len())
        .map(|k| regressors(&series, k, d).filter(|a| (r.measured[k] - a.dot(theta)).abs() <= tol))
        .collect()
}

/// The regressor current from [`inlier_rows`]: `î = θ·row` without the offset `c` where the
/// prediction is taken, the measurement elsewhere; and how many kept their measurement.
fn regressor_current(
    theta: &Vector3<f64>,
    rows: &[Option<Vector3<f64>>],
    measured: &[f64],
) -> (Vec<f64>, usize) {
    let kept = rows.iter().filter(|a| a.is_none()).count();
    let out = rows
        .iter()
        .zip(measured)
        .map(|(a, &i)| a.map_or(i, |a| a.dot(theta) - theta[2]))
        .collect();
    (out, kept)
}

/// Samples of `r` whose command (held over the interval before them) exceeded the limit.
fn at_limit(r: &CurrentRecord<'_>, limit: f64) -> usize {
    r.command.map_or(0, |c| {
        c.iter()
            .take(r.measured.len().saturating_sub(1))
            .filter(|c| c.abs() > limit)
            .count()
    })
}

/// What "agrees exactly" means for a noise-free current: 1e−9 of the largest measured
/// current (finite: the runs passed the regression's finiteness check), never 0.
fn rounding(runs: &[CurrentRecord<'_>]) -> f64 {
    let peak = runs
        .iter()
        .flat_map(|r| r.measured.iter())
        .fold(0.0f64, |m, i| m.max(i.abs()));
    (1e-9 * peak).max(f64::MIN_POSITIVE)
}

fn effective_limit(limit: f64) -> f64 {
    if limit.is_finite() && limit > 0.0 {
        limit
    } else {
        f64::INFINITY
    }
}

impl DeliveredCurrent {
    /// `(γ, β, c)`.
    fn theta(&self) -> Vector3<f64> {
        Vector3::new(self.gain, self.lag, self.offset)
    }

    /// [`inlier_rows`] of `r` under this fitted drive; all `None` on the measured current.
    fn rows(&self, r: &CurrentRecord<'_>, limit: f64) -> Vec<Option<Vector3<f64>>> {
        match self.source {
            CurrentSource::Command => inlier_rows(
                &self.theta(),
                self.delay_samples,
                self.time_constant,
                self.tolerance,
                r,
                effective_limit(limit),
            ),
            CurrentSource::Measured => vec![None; r.measured.len()],
        }
    }

    /// `y_{k−d} − y_{k−d−1}` on the samples whose regressor is the prediction, 0 elsewhere:
    /// how `î` moves per unit of `β` (for the σ the lag's uncertainty adds downstream).
    pub fn lag_regressor(&self, r: &CurrentRecord<'_>, limit: f64) -> Vec<f64> {
        self.rows(r, limit)
            .iter()
            .map(|a| a.map_or(0.0, |a| a[1]))
            .collect()
    }

    /// The regressor current of `r` under this fitted drive (the same rule as
    /// [`delivered_currents`], e.g. for one run of several the drive was fitted on).
    pub fn current(&self, r: &CurrentRecord<'_>, limit: f64) -> Vec<f64> {
        regressor_current(&self.theta(), &self.rows(r, limit), r.measured).0
    }
}

/// The regressor current of every run (same order as `runs`) and what each used: the
/// command model fitted once over all of them (one drive), else the measurement. `limit`
/// is the drive's current limit (A); the first `skip` samples (the regression's warm-up)
/// do not enter the fit.
pub fn delivered_currents(
    runs: &[CurrentRecord<'_>],
    limit: f64,
    skip: usize,
) -> Vec<(Vec<f64>, DeliveredCurrent)> {
    let limit = effective_limit(limit);
    let rounding = rounding(runs);
    let describe = |r: &CurrentRecord<'_>, source, why: String, f: Option<&Fit>, kept, at| {
        let nan = f64::NAN;
        DeliveredCurrent {
            source,
            gain: f.map_or(nan, |f| f.theta[0]),
            lag: f.map_or(nan, |f| f.theta[1]),
            offset: f.map_or(nan, |f| f.theta[2]),
            delay_samples: f.map_or(0, |f| f.delay),
            time_constant: f.map_or(0.0, |f| f.tau),
            mean_delay: f.map_or(nan, Fit::mean_delay),
            gain_sigma: f.map_or(nan, |f| f.gain_sigma),
            lag_sigma: f.map_or(nan, |f| f.lag_sigma),
            residual_rms: f.map_or(nan, |f| f.rms),
            in_band: f.map_or(nan, |f| f.in_band),
            noise_std: f.map_or(nan, |f| f.noise),
            tolerance: f.map_or(nan, |f| f.tol),
            at_limit: at,
            measured_samples: kept,
            samples: r.measured.len(),
            why,
        }
    };
    let measured = |r: &CurrentRecord<'_>, why: &str, f: Option<&Fit>| {
        let at_limit = at_limit(r, limit);
        let why = format!(
            "regressed on the measured current: {why}; {at_limit} of {} samples commanded \
             beyond the current limit",
            r.measured.len()
        );
        let d = describe(
            r,
            CurrentSource::Measured,
            why,
            f,
            r.measured.len(),
            at_limit,
        );
        (r.measured.to_vec(), d)
    };
    let f = match fit(runs, limit, skip, rounding) {
        Ok(f) => f,
        Err(why) => return runs.iter().map(|r| measured(r, &why, None)).collect(),
    };
    // Written so that a NaN anywhere refuses the model.
    let describes = f.rms <= MAX_RESIDUAL_RATIO * f.noise.max(rounding)
        && (f.in_band <= MAX_IN_BAND_RATIO || f.noise < rounding)
        && f.theta[0].abs() > 0.0;
    if !describes {
        let why = format!(
            "the command does not describe the drive (best delay {} samples: fit residual \
             {:.3e} A RMS against the sensor's noise {:.3e} A; in-band residual {:.2}× the \
             noise's)",
            f.delay, f.rms, f.noise, f.in_band
        );
        return runs.iter().map(|r| measured(r, &why, Some(&f))).collect();
    }
    let predicted: Vec<(Vec<f64>, usize, usize)> = runs
        .iter()
        .map(|r| {
            let rows = inlier_rows(&f.theta, f.delay, f.tau, f.tol, r, limit);
            let (out, kept) = regressor_current(&f.theta, &rows, r.measured);
            (out, kept, at_limit(r, limit))
        })
        .collect();
    let total: usize = runs.iter().map(|r| r.measured.len()).sum();
    let kept: usize = predicted.iter().map(|p| p.1).sum();
    if kept as f64 > MAX_FALLBACK_FRACTION * total as f64 {
        let why = format!(
            "{kept} of {total} samples differ from the command model by more than \
             {OUTLIER_SIGMAS}σ̂"
        );
        return runs.iter().map(|r| measured(r, &why, Some(&f))).collect();
    }
    predicted
        .into_iter()
        .zip(runs)
        .map(|((out, kept, at_limit), r)| {
            let why = format!(
                "regressed on the current predicted from the command (gain {:.5} ± {:.1e}, \
                 delay {} samples, current loop τ {:.2} samples, mean delay {:.2} samples, \
                 offset {:.2e} A; residual {:.3e} A RMS, sensor \
                 noise {:.3e} A, in-band residual {:.2}× the noise's); {at_limit} of {} \
                 samples commanded beyond the current limit, {kept} kept their measurement \
                 (no commands before them, or more than {OUTLIER_SIGMAS}σ̂ from the \
                 prediction)",
                f.theta[0],
                f.gain_sigma,
                f.delay,
                f.tau,
                f.mean_delay(),
                f.theta[2],
                f.rms,
                f.noise,
                f.in_band,
                r.measured.len()
            );
            let d = describe(r, CurrentSource::Command, why, Some(&f), kept, at_limit);
            (out, d)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One run through [`delivered_currents`].
    fn one(
        measured: &[f64],
        command: Option<&[f64]>,
        limit: f64,
        skip: usize,
    ) -> (Vec<f64>, DeliveredCurrent) {
        delivered_currents(&[CurrentRecord { measured, command }], limit, skip).remove(0)
    }

    /// A seeded normal stream (Box–Muller on an LCG), enough for the tests.
    struct Normal(u64);
    impl Normal {
        fn uniform(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
        fn next(&mut self) -> f64 {
            let (a, b) = (self.uniform(), self.uniform());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        }
    }

    fn commands(n: usize) -> Vec<f64> {
        (0..n)
            .map(|k| {
                let t = k as f64 * 1e-3;
                2.5 * (std::f64::consts::TAU * 1.3 * t).sin()
                    + 0.4 * (std::f64::consts::TAU * 7.1 * t).sin()
            })
            .collect()
    }

    /// A drive with gain `gain`, a `delay`-sample transport delay, offset, clipping at 2 A.
    fn drive(cmd: &[f64], gain: f64, delay: usize, offset: f64, noise: f64) -> Vec<f64> {
        let mut rng = Normal(7);
        (0..cmd.len())
            .map(|k| {
                let held = k
                    .checked_sub(1 + delay)
                    .map_or(0.0, |j| cmd[j].clamp(-2.0, 2.0));
                gain * held + offset + noise * rng.next()
            })
            .collect()
    }

    #[test]
    fn a_drive_that_follows_its_command_gives_the_noise_free_current() {
        let cmd = commands(8000);
        let meas = drive(&cmd, 1.0, 0, 0.0, 0.01);
        let truth = drive(&cmd, 1.0, 0, 0.0, 0.0);
        let out = one(&meas, Some(&cmd), 2.0, 200);
        let (cur, d) = &out;
        assert_eq!(d.source, CurrentSource::Command, "{}", d.why);
        assert!((d.gain - 1.0).abs() < 4.0 * d.gain_sigma, "{}", d.why);
        assert!(
            d.at_limit > 1000,
            "the commands clip at 2 A: {}",
            d.at_limit
        );
        assert!((d.noise_std / 0.01 - 1.0).abs() < 0.05);
        let err = |x: &[f64]| {
            let s: f64 = x[2..]
                .iter()
                .zip(&truth[2..])
                .map(|(a, b)| (a - b).powi(2))
                .sum();
            (s / (x.len() - 2) as f64).sqrt()
        };
        // The prediction's error is the fit's (three parameters on 8000 samples), far below
        // the sensor's 10 mA.
        assert!(err(cur) < 0.001, "{}", err(cur));
        assert!(err(&meas) > 0.009);
    }

    #[test]
    fn gain_offset_and_a_transport_delay_are_fitted() {
        let cmd = commands(8000);
        let meas = drive(&cmd, 0.98, 1, 0.003, 0.005);
        let out = one(&meas, Some(&cmd), 2.0, 0);
        let d = &out.1;
        // i_k = γ·u_{k−1}: d = 1, or d = 0 with β = −γ (the same model).
        assert_eq!(d.source, CurrentSource::Command, "{}", d.why);
        assert!((d.gain - 0.98).abs() < 1e-3, "{}", d.why);
        assert!((d.mean_delay - 1.0).abs() < 1e-2, "{}", d.why);
        assert!((d.offset - 0.003).abs() < 5e-4, "{}", d.why);
    }

    #[test]
    fn a_three_sample_delay_is_fitted_and_a_slow_current_loop_is_refused() {
        let cmd = commands(8000);
        let meas = drive(&cmd, 1.0, 3, 0.0, 0.005);
        let rec = |m: &'_ [f64]| one(m, Some(&cmd), 2.0, 0).1;
        let d = rec(&meas);
        assert_eq!(d.source, CurrentSource::Command, "{}", d.why);
        assert!((d.mean_delay - 3.0).abs() < 1e-2, "{}", d.why);
        // A first-order current loop of 20 ms (8 Hz): beyond the searched time constants.
        let ideal = drive(&cmd, 1.0, 0, 0.0, 0.0);
        let a = (-1.0f64 / 20.0).exp();
        let mut lagged = Vec::with_capacity(ideal.len());
        let mut y = 0.0;
        let mut noise = Normal(3);
        for &u in &ideal {
            y = a * y + (1.0 - a) * u;
            lagged.push(y + 0.005 * noise.next());
        }
        let d = rec(&lagged);
        assert_eq!(d.source, CurrentSource::Measured, "{}", d.why);
        assert!(d.why.contains("does not describe the drive"), "{}", d.why);
    }

    #[test]
    fn a_current_loop_behind_a_delay_is_fitted() {
        let cmd = commands(8000);
        // A 3-sample loop (2π·53 Hz at 1 kHz) one sample late, 5 mA of noise.
        let clean = loop_response(Some(&cmd), cmd.len(), 2.0, 3.0);
        let mut rng = Normal(11);
        let meas: Vec<f64> = (0..cmd.len())
            .map(|k| {
                let y = k.checked_sub(1).map_or(0.0, |j| clean[j]);
                (if y.is_finite() { y } else { 0.0 }) + 0.005 * rng.next()
            })
            .collect();
        let d = one(&meas, Some(&cmd), 2.0, 0).1;
        assert_eq!(d.source, CurrentSource::Command, "{}", d.why);
        assert_eq!(d.delay_samples, 1, "{}", d.why);
        assert!((d.time_constant - 3.0).abs() < 0.05, "{}", d.why);
        assert!((d.mean_delay - 4.0).abs() < 0.05, "{}", d.why);
    }

    #[test]
    fn without_a_command_or_with_a_drive_it_does_not_describe_the_measurement_is_used() {
        let cmd = commands(4000);
        let meas = drive(&cmd, 1.0, 0, 0.0, 0.01);
        let none = one(&meas, None, 2.0, 0);
        assert_eq!(none.1.source, CurrentSource::Measured);
        assert_eq!(none.0, meas);
        assert!(none.1.why.contains("no command"));
        // A drive that ignores its command half the time.
        let mut odd = meas.clone();
        for (k, v) in odd.iter_mut().enumerate() {
            if (k / 500) % 2 == 1 {
                *v = 0.3;
            }
        }
        let bad = one(&odd, Some(&cmd), 2.0, 0);
        assert_eq!(bad.1.source, CurrentSource::Measured, "{}", bad.1.why);
        assert_eq!(bad.0, odd);
    }

    #[test]
    fn without_a_stated_limit_the_tests_still_judge_and_a_noise_free_drive_is_exact() {
        let cmd = commands(4000);
        // Unclipped: no limit stated (a configuration without `current_limit`).
        let exact: Vec<f64> = (0..cmd.len())
            .map(|k| k.checked_sub(1).map_or(0.0, |j| cmd[j]))
            .collect();
        let rec = |m: &'_ [f64]| one(m, Some(&cmd), f64::INFINITY, 0);
        let (cur, d) = rec(&exact);
        assert_eq!(d.source, CurrentSource::Command, "{}", d.why);
        let worst = cur
            .iter()
            .zip(&exact)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(worst < 1e-12, "{worst}");
        let mut odd = exact.clone();
        for (k, v) in odd.iter_mut().enumerate() {
            if (k / 500) % 2 == 1 {
                *v = 0.3;
            }
        }
        let (_, d) = rec(&odd);
        assert_eq!(d.source, CurrentSource::Measured, "{}", d.why);
    }

    #[test]
    fn a_few_commands_the_drive_did_not_carry_out_keep_their_measurement() {
        let cmd = commands(8000);
        let mut meas = drive(&cmd, 1.0, 0, 0.0, 0.01);
        for k in (1000..1100).chain(5000..5020) {
            meas[k] = 0.0;
        }
        let out = one(&meas, Some(&cmd), 2.0, 0);
        let (cur, d) = &out;
        assert_eq!(d.source, CurrentSource::Command, "{}", d.why);
        assert!(
            d.measured_samples >= 60 && d.measured_samples <= 140,
            "{}",
            d.why
        );
        assert_eq!(cur[1050], 0.0);
        assert!((d.gain - 1.0).abs() < 1e-3);
    }
}
