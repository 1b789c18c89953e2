//! The output-error cost and its staged minimisation (docs/method.md §6; the formulation
//! is in the [`super::output_error`] module docs).
//!
//! **Cost.** `d_j = r_{j+1} − tri(f)(t_j)` through the zero-phase filter, over the window.
//!
//! **Multiple shooting.** A lightly damped chain makes the plain output-error cost
//! rugged: a model mode a little off the true one drifts out of phase over the record,
//! and every such mismatch is a local minimum. Splitting the window into blocks of `L`
//! samples and removing from each block the least-squares fit of the chain's free
//! responses (an unknown chain state at the block's start, `B(t,:) = c·Φ^t`, see
//! `foh`) bounds that drift to one block — variable projection on the block initial
//! states. The staged fit runs blocks of `L`, then `4L`, then the plain cost, each stage
//! starting where the previous ended; the last stage alone defines the estimate.
//!
//! **Parameterisations.** `Shaped(σ)`: `k_j = s·σ_j`, `b_j = β·k_j`, `θ = [ln s, ln β]`;
//! `Proportional`: `θ = [ln k_0..ln k_{n−1}, ln β]`, `b_j = β·k_j`; `Full`:
//! `θ = [ln k, ln b]`. Tying the damping to the stiffness in the early stages keeps a
//! damping from running to 0 (where its log has no gradient) while the modes are still
//! being placed. Steps leaving a wide admissible box of `k`, `b` are rejected, so a link
//! cannot run off to rigid (`k → ∞`) or detached (`k → 0`).

use nalgebra::DMatrix;

use super::foh::{hold_slopes, ChainFoh};
use super::lm::{levenberg_marquardt, sum_sq, LmOptions, LmOutcome};
use super::{ActuatorRecord, ChainIdError};
use crate::actuator::ActuatorParams;
use crate::filters::zero_phase::Butter2;

/// How `θ` maps to the chain in a stage (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Form<'s> {
    /// `k_j = e^{θ0}·shape_j`, `b_j = e^{θ1}·k_j`.
    Shaped(&'s [f64]),
    /// `k_j = e^{θ_j}`, `b_j = e^{θ_n}·k_j`.
    Proportional,
    /// `k_j = e^{θ_j}`, `b_j = e^{θ_{n+j}}`.
    Full,
}

impl Form<'_> {
    /// The chain `(k, b)` of `θ`.
    pub(crate) fn chain(self, theta: &[f64], n: usize) -> (Vec<f64>, Vec<f64>) {
        match self {
            Form::Shaped(shape) => {
                let (s, beta) = (theta[0].exp(), theta[1].exp());
                let k: Vec<f64> = shape.iter().map(|x| s * x).collect();
                let b = k.iter().map(|k| beta * k).collect();
                (k, b)
            }
            Form::Proportional => {
                let k: Vec<f64> = theta[..n].iter().map(|t| t.exp()).collect();
                let beta = theta[n].exp();
                let b = k.iter().map(|k| beta * k).collect();
                (k, b)
            }
            Form::Full => (
                theta[..n].iter().map(|t| t.exp()).collect(),
                theta[n..].iter().map(|t| t.exp()).collect(),
            ),
        }
    }

    /// The `θ` of this form closest to a chain (log-means where links are tied).
    fn theta(self, k: &[f64], b: &[f64]) -> Vec<f64> {
        let mean = |v: &mut dyn Iterator<Item = f64>| {
            let (s, c) = v.fold((0.0, 0.0), |(s, c), x| (s + x, c + 1.0));
            s / c
        };
        let ln_beta = mean(&mut b.iter().zip(k).map(|(b, k)| (b / k).ln()));
        match self {
            Form::Shaped(shape) => {
                let ln_s = mean(&mut k.iter().zip(shape).map(|(k, x)| (k / x).ln()));
                vec![ln_s, ln_beta]
            }
            Form::Proportional => k.iter().map(|x| x.ln()).chain([ln_beta]).collect(),
            Form::Full => k.iter().chain(b).map(|x| x.ln()).collect(),
        }
    }
}

/// Levenberg–Marquardt settings of every stage.
pub(crate) fn lm_options(max_iterations: usize) -> LmOptions {
    LmOptions {
        max_iterations,
        fd_step: 1e-4,
        cost_tolerance: 1e-10,
        step_tolerance: 1e-7,
        max_step: 1.0,
    }
}

/// Everything the cost needs, computed once per record.
pub(crate) struct Problem<'a> {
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
    /// Admissible range of every `k_j` and `b_j`.
    pub(crate) k_box: (f64, f64),
    pub(crate) b_box: (f64, f64),
}

/// Shortest record for `n` masses and `edge` samples dropped at each end.
pub(crate) fn min_record_len(n: usize, edge: usize) -> usize {
    20 * 2 * n + 10 + 2 * edge + 4
}

/// `(f_{j−1} + 10·f_j + f_{j+1})/12` for `j = 1..N−3`.
pub(crate) fn triangle(f: &[f64]) -> Vec<f64> {
    (1..f.len().saturating_sub(2))
        .map(|j| (f[j - 1] + 10.0 * f[j] + f[j + 1]) / 12.0)
        .collect()
}

/// The measured force `r_k`, `k = 2..N−1` (at `t_{k−1}`; see the module docs of
/// [`super::output_error`]). The record is validated by the caller.
pub(crate) fn measured_force(rec: &ActuatorRecord<'_>, act: &ActuatorParams) -> Vec<f64> {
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

impl<'a> Problem<'a> {
    /// The cost for a validated record (at least `2·edge + 4` samples longer than the
    /// parameters need), the corner `cutoff_hz` and the box.
    pub(crate) fn new(
        rec: &ActuatorRecord<'a>,
        act: &ActuatorParams,
        masses: &'a [f64],
        cutoff_hz: f64,
        edge: usize,
        k_box: (f64, f64),
        b_box: (f64, f64),
    ) -> Self {
        let mut measured = measured_force(rec, act);
        measured.truncate(rec.len() - 3); // j = 1..N−3, aligned with the model side
        let aligned = measured.len();
        Problem {
            masses,
            x0: rec.position,
            w: hold_slopes(rec.position, rec.ts),
            ts: rec.ts,
            measured,
            filter: Butter2::new(cutoff_hz, rec.ts),
            lo: edge,
            hi: aligned - edge,
            k_box,
            b_box,
        }
    }

    /// Sampling period.
    pub(crate) fn ts(&self) -> f64 {
        self.ts
    }

    /// Shortest record this cost accepts (the edges plus some samples per parameter).
    pub(crate) fn min_len(&self) -> usize {
        min_record_len(self.masses.len(), self.lo)
    }

    /// The same cost (filter, edges, box) on another record of at least
    /// [`Problem::min_len`] samples, e.g. a prefix.
    pub(crate) fn with_record<'b>(
        &self,
        rec: &ActuatorRecord<'b>,
        act: &ActuatorParams,
    ) -> Problem<'b>
    where
        'a: 'b,
    {
        let mut measured = measured_force(rec, act);
        measured.truncate(rec.len() - 3);
        let aligned = measured.len();
        Problem {
            masses: self.masses,
            x0: rec.position,
            w: hold_slopes(rec.position, rec.ts),
            ts: rec.ts,
            measured,
            filter: self.filter,
            lo: self.lo,
            hi: aligned - self.lo,
            k_box: self.k_box,
            b_box: self.b_box,
        }
    }

    /// RMS of the filtered measured force over the window.
    pub(crate) fn rms_measured(&self) -> f64 {
        let mut filtered = self.measured.clone();
        self.filter.filtfilt(&mut filtered);
        let window = &filtered[self.lo..self.hi];
        (sum_sq(window) / window.len() as f64).sqrt()
    }

    /// Block length of a multiple-shooting stage; `None` (the plain output error) when
    /// `seconds` is 0 or the window holds fewer than two blocks.
    pub(crate) fn segment_samples(&self, seconds: f64) -> Option<usize> {
        let len = (seconds / self.ts).round() as usize;
        let p = 2 * self.masses.len();
        (len > 4 * p && 2 * len <= self.hi - self.lo).then_some(len)
    }

    /// The filtered residual over the window; with `segment = Some(L)` each block of
    /// `L` samples has its best-fitting free response removed (multiple shooting).
    pub(crate) fn residual(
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

    /// The residual of `θ` in a form; `Numerical` outside the admissible box (the
    /// minimiser rejects such steps).
    pub(crate) fn residual_theta(
        &self,
        theta: &[f64],
        form: Form<'_>,
        segment: Option<usize>,
    ) -> Result<Vec<f64>, ChainIdError> {
        let (k, b) = form.chain(theta, self.masses.len());
        let inside = |v: &f64, (lo, hi): (f64, f64)| v.is_finite() && *v >= lo && *v <= hi;
        if !(k.iter().all(|v| inside(v, self.k_box)) && b.iter().all(|v| inside(v, self.b_box))) {
            return Err(ChainIdError::Numerical("parameter out of range"));
        }
        self.residual(&k, &b, segment)
    }

    /// `θ` of `form` for a chain, pulled inside the admissible box.
    fn start_theta(&self, form: Form<'_>, k: &[f64], b: &[f64]) -> Vec<f64> {
        let margin = 1.01;
        let pull = |v: f64, (lo, hi): (f64, f64)| v.clamp(lo * margin, hi / margin);
        let k: Vec<f64> = k.iter().map(|&v| pull(v, self.k_box)).collect();
        let b: Vec<f64> = b.iter().map(|&v| pull(v, self.b_box)).collect();
        let mut theta = form.theta(&k, &b);
        let tied = match form {
            Form::Shaped(_) => Some(1),
            Form::Proportional => Some(k.len()),
            Form::Full => None,
        };
        if let Some(i) = tied {
            // Keep every b_j = β·k_j inside the box too.
            let (k_min, k_max) = k
                .iter()
                .fold((f64::INFINITY, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
            let lo = (self.b_box.0 * margin / k_min).ln();
            let hi = (self.b_box.1 / margin / k_max).ln();
            theta[i] = if lo <= hi {
                theta[i].clamp(lo, hi)
            } else {
                0.5 * (lo + hi)
            };
        }
        theta
    }

    /// One Levenberg–Marquardt stage from a chain; returns the stage's outcome and chain.
    pub(crate) fn stage(
        &self,
        form: Form<'_>,
        segment: Option<usize>,
        k: &[f64],
        b: &[f64],
        max_iterations: usize,
    ) -> Result<(LmOutcome, Vec<f64>, Vec<f64>), ChainIdError> {
        let out = levenberg_marquardt(
            |t| self.residual_theta(t, form, segment),
            self.start_theta(form, k, b),
            lm_options(max_iterations),
        )?;
        let (k, b) = form.chain(&out.theta, self.masses.len());
        Ok((out, k, b))
    }

    /// The staged fit from a chain (module docs): multiple shooting on blocks of
    /// `segment_time`, then `4·segment_time` (stiffness-proportional damping), then the
    /// plain output error over every `k_j`, `b_j`. Returns the last stage's outcome (in
    /// the `Full` form) and the total iterations.
    pub(crate) fn staged_fit(
        &self,
        k: &[f64],
        b: &[f64],
        segment_time: f64,
        max_iterations: usize,
    ) -> Result<(LmOutcome, usize), ChainIdError> {
        let (mut k, mut b) = (k.to_vec(), b.to_vec());
        let mut iterations = 0;
        for seconds in [segment_time, 4.0 * segment_time] {
            if let Some(len) = self.segment_samples(seconds) {
                let (out, k_new, b_new) =
                    self.stage(Form::Proportional, Some(len), &k, &b, max_iterations)?;
                iterations += out.iterations;
                k = k_new;
                b = b_new;
            }
        }
        let (out, _, _) = self.stage(Form::Full, None, &k, &b, max_iterations)?;
        iterations += out.iterations;
        Ok((out, iterations))
    }
}

/// Multiple shooting: in each block of `len` samples remove the least-squares fit of the
/// free-response basis (orthonormalised by a thin SVD) from the residual; a shorter last
/// block is zeroed (dropped).
fn project_out_free_responses(
    r: &mut [f64],
    basis: &[Vec<f64>],
    len: usize,
) -> Result<(), ChainIdError> {
    let b = DMatrix::from_fn(len, basis.len(), |t, c| basis[c][t]);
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
