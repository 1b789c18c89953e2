//! Levenberg–Marquardt on a residual vector with a central-difference Jacobian
//! (docs/method.md §6).
//!
//! Minimise `½‖r(θ)‖²`. Each iteration solves `(JᵀJ + λ·diag(JᵀJ))·δ = −Jᵀr` (Marquardt's
//! scaling, invariant to the units of each parameter), accepts the step if the cost
//! drops (then `λ ← λ/3`), otherwise raises `λ ← 4λ` and retries. Steps are clipped to
//! `max_step` in `θ` (here log-parameters: a factor `e^max_step` at most per iteration).
//! `J` columns are `(r(θ + h·e_i) − r(θ − h·e_i)) / 2h`.

use nalgebra::{DMatrix, DVector};

use super::ChainIdError;

/// Stopping and step controls.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LmOptions {
    pub max_iterations: usize,
    /// Finite-difference step in `θ`.
    pub fd_step: f64,
    /// Stop when the relative cost decrease of an accepted step is below this.
    pub cost_tolerance: f64,
    /// Stop when the largest `|δ_i|` is below this.
    pub step_tolerance: f64,
    /// Largest `|δ_i|` per iteration.
    pub max_step: f64,
}

/// Result of the minimisation.
#[derive(Debug, Clone)]
pub(crate) struct LmOutcome {
    pub theta: Vec<f64>,
    pub residual: Vec<f64>,
    /// Jacobian columns at the final `θ`.
    pub jacobian: Vec<Vec<f64>>,
    pub iterations: usize,
    pub converged: bool,
}

pub(crate) fn sum_sq(r: &[f64]) -> f64 {
    r.iter().map(|x| x * x).sum()
}

/// Central differences; one-sided (against `r0 = r(θ)`) where one side is outside the
/// admissible region (the residual reports [`ChainIdError::Numerical`] there).
fn jacobian<F>(f: &mut F, theta: &[f64], r0: &[f64], h: f64) -> Result<Vec<Vec<f64>>, ChainIdError>
where
    F: FnMut(&[f64]) -> Result<Vec<f64>, ChainIdError>,
{
    let mut cols = Vec::with_capacity(theta.len());
    let mut t = theta.to_vec();
    let mut side = |t: &[f64]| match f(t) {
        Ok(r) => Ok(Some(r)),
        Err(ChainIdError::Numerical(_)) => Ok(None),
        Err(e) => Err(e),
    };
    for i in 0..theta.len() {
        t[i] = theta[i] + h;
        let rp = side(&t)?;
        t[i] = theta[i] - h;
        let rm = side(&t)?;
        t[i] = theta[i];
        let col: Vec<f64> = match (rp, rm) {
            (Some(p), Some(m)) => p.iter().zip(&m).map(|(a, b)| (a - b) / (2.0 * h)).collect(),
            (Some(p), None) => p.iter().zip(r0).map(|(a, b)| (a - b) / h).collect(),
            (None, Some(m)) => r0.iter().zip(&m).map(|(a, b)| (a - b) / h).collect(),
            (None, None) => return Err(ChainIdError::Numerical("finite-difference Jacobian")),
        };
        cols.push(col);
    }
    Ok(cols)
}

/// `JᵀJ` and `Jᵀr` from columns.
pub(crate) fn normal_equations(cols: &[Vec<f64>], r: &[f64]) -> (DMatrix<f64>, DVector<f64>) {
    let p = cols.len();
    let mut h = DMatrix::zeros(p, p);
    let mut g = DVector::zeros(p);
    for i in 0..p {
        g[i] = cols[i].iter().zip(r).map(|(a, b)| a * b).sum();
        for j in 0..=i {
            let v: f64 = cols[i].iter().zip(&cols[j]).map(|(a, b)| a * b).sum();
            h[(i, j)] = v;
            h[(j, i)] = v;
        }
    }
    (h, g)
}

pub(crate) fn levenberg_marquardt<F>(
    mut f: F,
    theta0: Vec<f64>,
    opts: LmOptions,
) -> Result<LmOutcome, ChainIdError>
where
    F: FnMut(&[f64]) -> Result<Vec<f64>, ChainIdError>,
{
    let p = theta0.len();
    let mut theta = theta0;
    let mut r = f(&theta)?;
    let mut cost = sum_sq(&r);
    let mut lambda = 1e-3;
    let mut iterations = 0;
    let mut converged = false;
    while iterations < opts.max_iterations {
        iterations += 1;
        let cols = jacobian(&mut f, &theta, &r, opts.fd_step)?;
        let (h, g) = normal_equations(&cols, &r);
        let dmax = (0..p).map(|i| h[(i, i)]).fold(0.0, f64::max);
        if !(dmax > 0.0 && dmax.is_finite()) {
            return Err(ChainIdError::Degenerate {
                what: "output-error fit",
                why: "the model force does not depend on the parameters (no motion?)".into(),
            });
        }
        let mut accepted = None;
        for _ in 0..12 {
            let mut a = h.clone();
            for i in 0..p {
                a[(i, i)] += lambda * h[(i, i)].max(1e-12 * dmax);
            }
            let Some(chol) = a.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let mut delta = chol.solve(&(-&g));
            let big = delta.amax();
            if big > opts.max_step {
                delta *= opts.max_step / big;
            }
            let trial: Vec<f64> = theta.iter().zip(delta.iter()).map(|(t, d)| t + d).collect();
            match f(&trial) {
                Ok(rt) => {
                    let ct = sum_sq(&rt);
                    if ct.is_finite() && ct < cost {
                        accepted = Some((trial, rt, ct, delta.amax()));
                        lambda = (lambda / 3.0).max(1e-12);
                        break;
                    }
                    lambda *= 4.0;
                }
                Err(ChainIdError::Numerical(_)) => lambda *= 4.0,
                Err(e) => return Err(e),
            }
        }
        let Some((trial, rt, ct, step)) = accepted else {
            // No step lowers the cost: a (local) minimum to the resolution of the model.
            converged = true;
            break;
        };
        let rel = (cost - ct) / cost.max(f64::MIN_POSITIVE);
        theta = trial;
        r = rt;
        cost = ct;
        if rel < opts.cost_tolerance || step < opts.step_tolerance {
            converged = true;
            break;
        }
    }
    let jacobian = jacobian(&mut f, &theta, &r, opts.fd_step)?;
    Ok(LmOutcome {
        theta,
        residual: r,
        jacobian,
        iterations,
        converged,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fits_an_exponential_decay() {
        let t: Vec<f64> = (0..50).map(|k| k as f64 * 0.1).collect();
        let data: Vec<f64> = t.iter().map(|t| 2.0 * (-0.7 * t).exp()).collect();
        let f = |th: &[f64]| -> Result<Vec<f64>, ChainIdError> {
            Ok(t.iter()
                .zip(&data)
                .map(|(t, d)| th[0].exp() * (-th[1].exp() * t).exp() - d)
                .collect())
        };
        let opts = LmOptions {
            max_iterations: 100,
            fd_step: 1e-6,
            cost_tolerance: 1e-20,
            step_tolerance: 1e-12,
            max_step: 1.0,
        };
        let out = levenberg_marquardt(f, vec![0.0, 0.0], opts).expect("fit");
        assert!((out.theta[0].exp() - 2.0).abs() < 1e-8, "{:?}", out.theta);
        assert!((out.theta[1].exp() - 0.7).abs() < 1e-8, "{:?}", out.theta);
    }
}
