//! The paper's chain estimate from a rigid manoeuvre (docs/method.md §6, paper
//! eqs. 11–14), kept as the paper's estimate and reported with its flaws.
//!
//! A slow manoeuvre with no energy at the chain's modes moves the chain as one body;
//! with `M_c = Σ m_j`:
//!
//! ```text
//! v̂ = ∫ f̂_reac / M_c,   x̂ = ∫ v̂          (from rest, trapezoidal)
//! η = v0 − v̂,   ζ = x0 − x̂,   G = [η ζ]    (regressors filtered like f̂_reac)
//! [b k]ᵀ = G⁺·f̂_reac                        (eq. 14)
//! ```
//!
//! **Flaw 1 — `x̂` is the centre of mass, not `x1`.** `M_c·ẍ_cm = f_reac` exactly, so `x̂`
//! is the chain's centre of mass. Quasi-statically the chain accelerates as one body at
//! `a`; link `j` carries the mass behind it, `f_j = a·S_j`, `S_j = Σ_{i>j} m_i`
//! (`S_0 = M_c`), and stretches `δ_j = a·S_j/k_j`. Then `x0 − x_i = Σ_{j<i} δ_j` and
//!
//! ```text
//! ζ = x0 − x_cm = Σ_i m_i·(x0 − x_i)/M_c = Σ_j δ_j·S_j/M_c = a·Σ_j S_j²/(k_j·M_c)
//! k_fit = f_reac/ζ = M_c² / Σ_j (S_j²/k_j)                          ([`com_stiffness`])
//! ```
//!
//! the compliance of the whole chain about its centre of mass, not the first link's
//! `k_0`. For a uniform chain `S_j = (n − j)·m`, `Σ S_j² = m²·n(n+1)(2n+1)/6`, so
//! `k_fit = 6n/((n+1)(2n+1))·k` ([`com_stiffness_factor`]): `9/14·k` for `n = 3`, even
//! with perfect signals.
//!
//! **Flaw 2 — the signal is tiny.** A slow move's reaction force is `M_c·a` (a 20 mm / 4 s
//! move: a few mN, ~20 µm deflection), below friction, cogging and observer error;
//! double-integrating `f̂_reac` turns any bias into a drift of `x̂` that swamps `ζ`.
//! On the simulated rig the fit collapses (the tests show it).

use super::{check_finite, check_len, check_masses, check_ts, ActuatorRecord, ChainIdError};
use crate::actuator::ActuatorParams;
use crate::filters::LowPass;
use crate::rfob::ReactionForceObserver;
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// The paper's estimate with what is needed to judge it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PaperChainEstimate {
    /// Fitted stiffness `k` (N/m): the centre-of-mass stiffness, not `k_0` (flaw 1).
    pub k: f64,
    /// Fitted damping `b` (N·s/m).
    pub b: f64,
    /// 2-norm condition number of the column-equilibrated regressor `[η ζ]`.
    pub condition_number: f64,
    /// `M_c²/Σ S_j²`: what the fit returns, as a fraction of `k`, for a uniform-stiffness
    /// chain with these masses and perfect signals (9/14 for a uniform 3-chain).
    pub com_factor: f64,
    /// `k / com_factor`: the first link's stiffness if the chain were uniform.
    pub k_first_link_if_uniform: f64,
    /// Peak `|f̂_reac|` of the manoeuvre (N).
    pub peak_force: f64,
    /// RMS of `f̂_reac` (N).
    pub rms_force: f64,
    /// RMS of the least-squares residual (N).
    pub rms_residual: f64,
    /// Samples used.
    pub samples: usize,
    /// The flaws that apply to this estimate, in words.
    pub notes: Vec<String>,
}

/// `M_c² / Σ_j S_j²/k_j`: the paper's quasi-static fitted stiffness with perfect signals
/// (module docs). Errors on bad lengths or non-positive values.
pub fn com_stiffness(masses: &[f64], stiffness: &[f64]) -> Result<f64, ChainIdError> {
    check_masses(masses)?;
    check_len("stiffness", stiffness.len(), masses.len())?;
    check_finite("stiffness", stiffness)?;
    if let Some(j) = stiffness.iter().position(|&k| k <= 0.0) {
        return Err(ChainIdError::InvalidArgument {
            what: "stiffness",
            why: format!("stiffness[{j}] = {} must be > 0", stiffness[j]),
        });
    }
    let total: f64 = masses.iter().sum();
    let compliance: f64 = (0..masses.len())
        .map(|j| {
            let s: f64 = masses[j..].iter().sum();
            s * s / stiffness[j]
        })
        .sum();
    Ok(total * total / compliance)
}

/// `k_fit / k` of the paper's estimate for a uniform-stiffness chain with these masses:
/// `M_c²/Σ S_j²` (`6n/((n+1)(2n+1))` for equal masses, 9/14 for `n = 3`).
pub fn com_stiffness_factor(masses: &[f64]) -> Result<f64, ChainIdError> {
    com_stiffness(masses, &vec![1.0; masses.len()])
}

/// The paper's least squares on a given reaction force (module docs): `f_reac`, `x0`,
/// `v0` sampled at `t_k`, the chain at rest at `t_0`. `regressor_corner` (rad/s) passes
/// `η`, `ζ` through the first-order low-pass `f_reac` went through (`None`: exact
/// signals, no filter).
pub fn paper_rigid_fit(
    f_reac: &[f64],
    x0: &[f64],
    v0: &[f64],
    masses: &[f64],
    ts: f64,
    regressor_corner: Option<f64>,
) -> Result<PaperChainEstimate, ChainIdError> {
    check_ts(ts)?;
    check_masses(masses)?;
    let n = f_reac.len();
    check_len("position", x0.len(), n)?;
    check_len("velocity", v0.len(), n)?;
    if n < 10 {
        return Err(ChainIdError::TooShort {
            got: n,
            needed: 10,
            why: "the paper's two-parameter least squares",
        });
    }
    check_finite("reaction force", f_reac)?;
    check_finite("position", x0)?;
    check_finite("velocity", v0)?;
    if let Some(g) = regressor_corner {
        if !(g.is_finite() && g > 0.0) {
            return Err(ChainIdError::InvalidArgument {
                what: "regressor_corner",
                why: format!("{g} rad/s must be finite and > 0"),
            });
        }
    }
    let total: f64 = masses.iter().sum();
    let com_factor = com_stiffness_factor(masses)?;

    // x̂ = ∬ f̂/M_c from rest at x0_0, trapezoidal.
    let (mut v_hat, mut x_hat) = (0.0, x0[0]);
    let mut eta = Vec::with_capacity(n);
    let mut zeta = Vec::with_capacity(n);
    let mut lpf = regressor_corner.map(|g| (LowPass::new(g, ts), LowPass::new(g, ts)));
    for k in 0..n {
        if k > 0 {
            let v_prev = v_hat;
            v_hat += 0.5 * ts * (f_reac[k] + f_reac[k - 1]) / total;
            x_hat += 0.5 * ts * (v_hat + v_prev);
        }
        let (e, z) = (v0[k] - v_hat, x0[k] - x_hat);
        match lpf.as_mut() {
            Some((le, lz)) => {
                eta.push(le.step(e));
                zeta.push(lz.step(z));
            }
            None => {
                eta.push(e);
                zeta.push(z);
            }
        }
    }

    let g = DMatrix::from_fn(n, 2, |r, c| if c == 0 { eta[r] } else { zeta[r] });
    let norms = [g.column(0).norm(), g.column(1).norm()];
    if !(norms[0] > 0.0 && norms[1] > 0.0 && norms.iter().all(|x| x.is_finite())) {
        return Err(ChainIdError::Degenerate {
            what: "paper rigid fit",
            why: "a regressor (η or ζ) is identically zero: the run has no motion".into(),
        });
    }
    let mut ge = g.clone();
    for (c, norm) in norms.iter().enumerate() {
        ge.column_mut(c).scale_mut(1.0 / norm);
    }
    let svd = ge.svd(true, true);
    let (smax, smin) = (svd.singular_values.max(), svd.singular_values.min());
    let condition_number = if smin > 0.0 {
        smax / smin
    } else {
        f64::INFINITY
    };
    if smin.is_nan() || smin <= 1e-12 * smax {
        return Err(ChainIdError::Degenerate {
            what: "paper rigid fit",
            why: format!("η and ζ are collinear (condition number {condition_number:.3e})"),
        });
    }
    let y = DVector::from_column_slice(f_reac);
    let sol = svd
        .solve(&y, 0.0)
        .map_err(|_| ChainIdError::Numerical("paper rigid fit"))?;
    let (b, k) = (sol[0] / norms[0], sol[1] / norms[1]);
    let resid = &y - &g * DVector::from_vec(vec![b, k]);
    let rms_residual = (resid.norm_squared() / n as f64).sqrt();
    let peak_force = f_reac.iter().fold(0.0f64, |a, f| a.max(f.abs()));
    let rms_force = (f_reac.iter().map(|f| f * f).sum::<f64>() / n as f64).sqrt();
    if !(k.is_finite() && b.is_finite()) {
        return Err(ChainIdError::Numerical("paper rigid fit"));
    }
    let mut notes = vec![format!(
        "x̂ = ∬f̂/M_c is the chain's centre of mass, not x1: even with perfect signals the \
         fit returns the centre-of-mass stiffness M_c²/Σ S_j²/k_j, {com_factor:.4}·k for a \
         uniform chain with these masses (9/14 for a uniform 3-chain); k/{com_factor:.4} \
         = {:.4e} N/m would be the first link's k if the chain were uniform",
        k / com_factor
    )];
    if k <= 0.0 || b < 0.0 {
        notes.push(format!(
            "non-physical estimate (k = {k:.4e}, b = {b:.4e}): the fit collapsed"
        ));
    }
    if condition_number > 1e3 {
        notes.push(format!(
            "ill-conditioned regressor: condition number {condition_number:.3e}"
        ));
    }
    Ok(PaperChainEstimate {
        k,
        b,
        condition_number,
        com_factor,
        k_first_link_if_uniform: k / com_factor,
        peak_force,
        rms_force,
        rms_residual,
        samples: n,
        notes,
    })
}

/// The paper's method on a recorded run: `f̂_reac` from the paper-form reaction-force
/// observer (docs/method.md §5, eq. 10) on the identified actuator with friction and
/// cogging compensated, corner `g_reac` (rad/s), then [`paper_rigid_fit`] with the
/// regressors through the same low-pass. Adds a note when the manoeuvre's force is not
/// well above the identified friction and cogging (flaw 2).
pub fn paper_rigid_estimate(
    rec: &ActuatorRecord<'_>,
    act: &ActuatorParams,
    masses: &[f64],
    g_reac: f64,
) -> Result<PaperChainEstimate, ChainIdError> {
    rec.validate(10, "the paper's two-parameter least squares")?;
    super::output_error::check_actuator(act)?;
    if !(g_reac.is_finite() && g_reac > 0.0) {
        return Err(ChainIdError::InvalidArgument {
            what: "g_reac",
            why: format!("{g_reac} rad/s must be finite and > 0"),
        });
    }
    let mut rfob = ReactionForceObserver::new(*act, g_reac, rec.ts, true);
    let f: Vec<f64> = (0..rec.len())
        .map(|k| rfob.step(rec.current[k], rec.position[k], rec.velocity[k]))
        .collect();
    let mut est = paper_rigid_fit(&f, rec.position, rec.velocity, masses, rec.ts, Some(g_reac))?;
    let parasitic = act.coulomb + act.cogging_sin.hypot(act.cogging_cos);
    if est.peak_force < 10.0 * parasitic {
        est.notes.push(format!(
            "the manoeuvre's reaction force (peak {:.2} mN) is not well above the friction \
             and cogging levels ({:.2} mN) nor the observer error: x̂ = ∬f̂/M_c drifts and \
             the estimate is unreliable",
            1e3 * est.peak_force,
            1e3 * parasitic
        ));
    }
    Ok(est)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn com_factor_is_nine_fourteenths_for_a_uniform_three_chain() {
        let f = com_stiffness_factor(&[0.15, 0.15, 0.15]).expect("factor");
        assert!((f - 9.0 / 14.0).abs() < 1e-15, "{f}");
        for n in 1..6 {
            let f = com_stiffness_factor(&vec![0.2; n]).expect("factor");
            let want = 6.0 * n as f64 / ((n + 1) as f64 * (2 * n + 1) as f64);
            assert!((f - want).abs() < 1e-14, "n={n}: {f} vs {want}");
        }
        assert!(com_stiffness(&[0.1], &[-1.0]).is_err());
        assert!(com_stiffness(&[0.1, 0.2], &[1.0]).is_err());
    }

    #[test]
    fn bad_inputs_are_errors() {
        let z = vec![0.0; 100];
        let m = [0.15; 3];
        assert!(matches!(
            paper_rigid_fit(&z, &z[..99], &z, &m, 1e-3, None),
            Err(ChainIdError::LengthMismatch { .. })
        ));
        assert!(matches!(
            paper_rigid_fit(&z[..5], &z[..5], &z[..5], &m, 1e-3, None),
            Err(ChainIdError::TooShort { .. })
        ));
        let mut nan = z.clone();
        nan[42] = f64::NAN;
        assert!(matches!(
            paper_rigid_fit(&nan, &z, &z, &m, 1e-3, None),
            Err(ChainIdError::NonFinite { index: 42, .. })
        ));
        assert!(matches!(
            paper_rigid_fit(&z, &z, &z, &m, 1e-3, None),
            Err(ChainIdError::Degenerate { .. })
        ));
        assert!(paper_rigid_fit(&z, &z, &z, &m, 0.0, None).is_err());
        assert!(paper_rigid_fit(&z, &z, &z, &[], 1e-3, None).is_err());
    }
}
