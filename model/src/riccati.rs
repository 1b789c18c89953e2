//! Discrete algebraic Riccati equation, its dual (the steady-state Kalman gain) and
//! spectra of discrete-time matrices (docs/method.md §7 and §8).
//!
//! DARE on `(Φ, Γ, Q, R)`, `Q = Qᵀ ⪰ 0`, `R = Rᵀ ≻ 0`:
//!
//! ```text
//! P = ΦᵀPΦ − ΦᵀPΓ (R + ΓᵀPΓ)⁻¹ ΓᵀPΦ + Q,     K = (R + ΓᵀPΓ)⁻¹ ΓᵀPΦ
//! ```
//!
//! Solved by the structured doubling algorithm (SDA; Chu, Fan, Lin 2005):
//!
//! ```text
//! A₀ = Φ, G₀ = Γ R⁻¹ Γᵀ, H₀ = Q,   W_j = I + G_j H_j
//! A_{j+1} = A_j W_j⁻¹ A_j
//! G_{j+1} = G_j + A_j W_j⁻¹ G_j A_jᵀ
//! H_{j+1} = H_j + A_jᵀ H_j W_j⁻¹ A_j          → H_j → P quadratically
//! ```
//!
//! then `P ← ½(P + Pᵀ)` and, if the relative residual
//! `‖ΦᵀPΦ − P − ΦᵀPΓ(R+ΓᵀPΓ)⁻¹ΓᵀPΦ + Q‖_F / max(‖P‖_F, ‖Q‖_F)` exceeds `1e-12`, a few
//! Newton (Hewer / Kleinman) correction steps `Δ − A_cᵀ Δ A_c = Res(P)`,
//! `A_c = Φ − ΓK(P)`, `P ← P + Δ`, each Stein equation solved by Smith doubling.
//!
//! That relative residual compares the residual with `P` itself. When the terms of the
//! equation are much larger than `P` (a lightly damped, finely sampled chain whose
//! `ΦᵀPΦ` and `P` nearly cancel), rounding alone leaves it above `1e-12` however exact `P`
//! is. A solution is then accepted on its backward error, the residual relative to the
//! terms it is the difference of,
//! `‖Res(P)‖_F / (‖ΦᵀPΦ‖_F + ‖P‖_F + ‖ΦᵀPΓK‖_F + ‖Q‖_F)` ≤ [`DARE_BACKWARD_TOLERANCE`]
//! (the scale-aware test of LAPACK-style solvers), once the Newton steps have stopped
//! improving it. Either way the gain must stabilise `Φ − ΓK`.
//!
//! The steady-state Kalman filter is the dual DARE on `(Φᵀ, Cᵀ, W, V)`: its solution is
//! the a-priori error covariance `P⁻` of `ŝ_k⁻`, the filter gain
//! `L = P⁻Cᵀ(CP⁻Cᵀ + V)⁻¹` updates `ŝ_k = ŝ_k⁻ + L(y_k − Cŝ_k⁻)` and the predictor gain
//! is `Φ·L` (for `ŝ_{k+1}⁻ = Φŝ_k⁻ + Γu_k + ΦL(y_k − Cŝ_k⁻)`).

use nalgebra::{Complex, DMatrix};

use crate::error::{expect_finite, expect_shape, LinalgError};

/// Required relative residual of a returned DARE solution.
pub const DARE_TOLERANCE: f64 = 1e-12;
/// Accepted backward error (module docs) of a solution whose relative residual rounding
/// keeps above [`DARE_TOLERANCE`]: a few hundred units of rounding of the equation's terms.
pub const DARE_BACKWARD_TOLERANCE: f64 = 1e-13;
const SDA_MAX_ITERATIONS: usize = 100;
const NEWTON_MAX_STEPS: usize = 8;
const SMITH_MAX_ITERATIONS: usize = 80;

/// A solved DARE.
#[derive(Debug, Clone, PartialEq)]
pub struct DareSolution {
    /// The stabilising solution `P = Pᵀ ⪰ 0` (n×n).
    pub p: DMatrix<f64>,
    /// The gain `K = (R + ΓᵀPΓ)⁻¹ΓᵀPΦ` (m×n); `Φ − ΓK` is stable.
    pub k: DMatrix<f64>,
    /// Relative residual (module docs) of `p`: ≤ [`DARE_TOLERANCE`], or above it only when
    /// the backward error is ≤ [`DARE_BACKWARD_TOLERANCE`].
    pub relative_residual: f64,
    /// Backward error (module docs) of `p`.
    pub backward_error: f64,
    /// SDA doubling steps plus Newton correction steps performed.
    pub iterations: usize,
}

/// A steady-state Kalman gain (dual DARE).
#[derive(Debug, Clone, PartialEq)]
pub struct KalmanGain {
    /// A-priori (predicted) error covariance `P⁻` (n×n).
    pub p_pred: DMatrix<f64>,
    /// Filter gain `L = P⁻Cᵀ(CP⁻Cᵀ + V)⁻¹` (n×p), `ŝ_k = ŝ_k⁻ + L(y_k − Cŝ_k⁻)`.
    pub l_filter: DMatrix<f64>,
    /// Predictor gain `Φ·L` (n×p).
    pub l_pred: DMatrix<f64>,
    /// Relative residual of the dual DARE.
    pub relative_residual: f64,
}

fn symmetrise(m: &mut DMatrix<f64>) {
    let n = m.nrows();
    for i in 0..n {
        for j in (i + 1)..n {
            let s = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = s;
            m[(j, i)] = s;
        }
    }
}

/// Validate the DARE data; returns `(n, m)`.
fn check_dare(
    phi: &DMatrix<f64>,
    gamma: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<(usize, usize), LinalgError> {
    let n = phi.nrows();
    let m = gamma.ncols();
    expect_shape("DARE Φ", phi, (n, n))?;
    expect_shape("DARE Γ", gamma, (n, m))?;
    expect_shape("DARE Q", q, (n, n))?;
    expect_shape("DARE R", r, (m, m))?;
    if n == 0 || m == 0 {
        return Err(LinalgError::dims("DARE Γ", (1, 1), (n, m)));
    }
    for (what, x) in [
        ("DARE Φ", phi),
        ("DARE Γ", gamma),
        ("DARE Q", q),
        ("DARE R", r),
    ] {
        expect_finite(what, x)?;
    }
    for (what, x) in [("DARE Q", q), ("DARE R", r)] {
        let asym = (x - x.transpose()).amax();
        if asym > 1e-10 * x.amax().max(f64::MIN_POSITIVE) {
            return Err(LinalgError::InvalidArgument {
                what,
                why: format!("must be symmetric (asymmetry {asym:e})"),
            });
        }
    }
    Ok((n, m))
}

/// `S = R + ΓᵀPΓ` factorised, and `K = S⁻¹ΓᵀPΦ`.
fn gain_of(
    phi: &DMatrix<f64>,
    gamma: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> Result<DMatrix<f64>, LinalgError> {
    let gtp = gamma.transpose() * p;
    let s = r + &gtp * gamma;
    let chol = s
        .cholesky()
        .ok_or(LinalgError::Singular("R + ΓᵀPΓ (not positive definite)"))?;
    Ok(chol.solve(&(gtp * phi)))
}

/// The gain `K = (R + ΓᵀPΓ)⁻¹ΓᵀPΦ` for a given `P`.
pub fn dare_gain(
    phi: &DMatrix<f64>,
    gamma: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> Result<DMatrix<f64>, LinalgError> {
    let n = phi.nrows();
    let m = gamma.ncols();
    expect_shape("DARE Φ", phi, (n, n))?;
    expect_shape("DARE Γ", gamma, (n, m))?;
    expect_shape("DARE R", r, (m, m))?;
    expect_shape("DARE P", p, (n, n))?;
    gain_of(phi, gamma, r, p)
}

/// The signed residual matrix `ΦᵀPΦ − P − ΦᵀPΓ K(P) + Q`, with the Frobenius norms of
/// its terms `ΦᵀPΦ` and `ΦᵀPΓK` (the scale of the backward error).
fn residual_terms(
    phi: &DMatrix<f64>,
    gamma: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, f64, f64), LinalgError> {
    let k = gain_of(phi, gamma, r, p)?;
    let ptp = phi.transpose() * p;
    let quad = &ptp * phi;
    let cross = (&ptp * gamma) * k;
    let mut res = &quad - p - &cross + q;
    symmetrise(&mut res);
    Ok((res, quad.norm(), cross.norm()))
}

/// The signed residual matrix `ΦᵀPΦ − P − ΦᵀPΓ K(P) + Q`.
fn residual_matrix(
    phi: &DMatrix<f64>,
    gamma: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> Result<DMatrix<f64>, LinalgError> {
    residual_terms(phi, gamma, q, r, p).map(|(res, _, _)| res)
}

/// Relative DARE residual
/// `‖ΦᵀPΦ − P − ΦᵀPΓ(R+ΓᵀPΓ)⁻¹ΓᵀPΦ + Q‖_F / max(‖P‖_F, ‖Q‖_F)`.
///
/// Returns `f64::INFINITY` when the dimensions disagree or `R + ΓᵀPΓ` is not positive
/// definite, so that any tolerance test on it fails.
pub fn dare_residual(
    phi: &DMatrix<f64>,
    gamma: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> f64 {
    if check_dare(phi, gamma, q, r).is_err() || p.shape() != phi.shape() {
        return f64::INFINITY;
    }
    match residual_matrix(phi, gamma, q, r, p) {
        Ok(res) => {
            let scale = p.norm().max(q.norm());
            if scale > 0.0 {
                res.norm() / scale
            } else {
                res.norm()
            }
        }
        Err(_) => f64::INFINITY,
    }
}

/// Backward error of a DARE solution: the residual relative to the terms of the equation,
/// `‖ΦᵀPΦ − P − ΦᵀPΓK + Q‖_F / (‖ΦᵀPΦ‖_F + ‖P‖_F + ‖ΦᵀPΓK‖_F + ‖Q‖_F)`, `K = K(P)`.
///
/// `f64::INFINITY` when the data do not fit or `R + ΓᵀPΓ` is not positive definite.
pub fn dare_backward_error(
    phi: &DMatrix<f64>,
    gamma: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> f64 {
    if check_dare(phi, gamma, q, r).is_err() || p.shape() != phi.shape() {
        return f64::INFINITY;
    }
    let Ok((res, quad, cross)) = residual_terms(phi, gamma, q, r, p) else {
        return f64::INFINITY;
    };
    let scale = quad + p.norm() + cross + q.norm();
    if scale > 0.0 {
        res.norm() / scale
    } else {
        res.norm()
    }
}

/// SDA iteration (module docs); returns `(P, doubling steps)`.
fn sda(
    phi: &DMatrix<f64>,
    gamma: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, usize), LinalgError> {
    let n = phi.nrows();
    let r_chol = r
        .clone()
        .cholesky()
        .ok_or(LinalgError::Singular("DARE R (not positive definite)"))?;
    let id = DMatrix::<f64>::identity(n, n);
    let mut a = phi.clone();
    let mut g = gamma * r_chol.solve(&gamma.transpose());
    symmetrise(&mut g);
    let mut h = q.clone();
    let mut last = f64::INFINITY;
    for it in 1..=SDA_MAX_ITERATIONS {
        let w = &id + &g * &h;
        let lu = w.lu();
        let wa = lu.solve(&a).ok_or(LinalgError::Singular("SDA I + G·H"))?;
        let wg = lu.solve(&g).ok_or(LinalgError::Singular("SDA I + G·H"))?;
        let mut h_next = &h + a.transpose() * &h * &wa;
        let mut g_next = &g + &a * wg * a.transpose();
        a = &a * wa;
        symmetrise(&mut h_next);
        symmetrise(&mut g_next);
        let scale = h_next.norm();
        if !scale.is_finite() || !g_next.iter().all(|x| x.is_finite()) {
            return Err(LinalgError::NonFinite("SDA iterate"));
        }
        let delta = (&h_next - &h).norm() / scale.max(f64::MIN_POSITIVE);
        h = h_next;
        g = g_next;
        // Converged to rounding, or stagnating at rounding level (Newton refines).
        if delta <= 4.0 * f64::EPSILON || (delta < 1e-10 && delta >= last) {
            return Ok((h, it));
        }
        last = delta;
    }
    if last < 1e-8 {
        Ok((h, SDA_MAX_ITERATIONS))
    } else {
        Err(LinalgError::NotConverged {
            what: "SDA (DARE)",
            iterations: SDA_MAX_ITERATIONS,
            measure: last,
        })
    }
}

/// Solve the Stein equation `X − AᵀXA = C` by Smith doubling
/// (`X = Σ_j (Aᵀ)^j C A^j`, `X ← X + A_kᵀ X A_k`, `A_{k+1} = A_k²`); needs `ρ(A) < 1`.
fn stein(a: &DMatrix<f64>, c: &DMatrix<f64>) -> Result<DMatrix<f64>, LinalgError> {
    let mut x = c.clone();
    let mut ak = a.clone();
    for _ in 0..SMITH_MAX_ITERATIONS {
        x = &x + ak.transpose() * &x * &ak;
        ak = &ak * &ak;
        let an = ak.norm();
        if !an.is_finite() {
            return Err(LinalgError::NonFinite("Stein doubling (unstable A_c)"));
        }
        if an < 1e-17 {
            symmetrise(&mut x);
            return Ok(x);
        }
    }
    Err(LinalgError::NotConverged {
        what: "Stein doubling",
        iterations: SMITH_MAX_ITERATIONS,
        measure: ak.norm(),
    })
}

/// Newton correction steps `Δ − A_cᵀΔA_c = Res(P)`, `P ← P + Δ` while the relative
/// residual exceeds [`DARE_TOLERANCE`] (at most `NEWTON_MAX_STEPS`); returns
/// `(P, relative residual, steps)`.
fn newton_refine(
    phi: &DMatrix<f64>,
    gamma: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    mut p: DMatrix<f64>,
) -> Result<(DMatrix<f64>, f64, usize), LinalgError> {
    let mut residual = dare_residual(phi, gamma, q, r, &p);
    let mut steps = 0;
    while residual > DARE_TOLERANCE && steps < NEWTON_MAX_STEPS {
        let k = gain_of(phi, gamma, r, &p)?;
        let ac = phi - gamma * &k;
        let res = residual_matrix(phi, gamma, q, r, &p)?;
        p += stein(&ac, &res)?;
        symmetrise(&mut p);
        residual = dare_residual(phi, gamma, q, r, &p);
        steps += 1;
    }
    Ok((p, residual, steps))
}

/// Solve the DARE (module docs) for the stabilising `P` and gain `K`.
///
/// Requires `(Φ, Γ)` stabilisable and `(Φ, Q)` detectable (no unweighted unstable mode).
///
/// Errors: bad dimensions / non-finite / non-symmetric data, `R` not positive definite,
/// no convergence, a final relative residual above [`DARE_TOLERANCE`], or a gain that
/// does not stabilise `Φ − ΓK` (the detectability condition fails).
pub fn solve_dare(
    phi: &DMatrix<f64>,
    gamma: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DareSolution, LinalgError> {
    check_dare(phi, gamma, q, r)?;
    let (mut p, mut iterations) = sda(phi, gamma, q, r)?;
    symmetrise(&mut p);
    let (p, residual, steps) = newton_refine(phi, gamma, q, r, p)?;
    iterations += steps;
    let backward_error = dare_backward_error(phi, gamma, q, r, &p);
    let accepted = residual <= DARE_TOLERANCE || backward_error <= DARE_BACKWARD_TOLERANCE;
    if residual.is_nan() || !accepted {
        return Err(LinalgError::NotConverged {
            what: "DARE (SDA + Newton refinement)",
            iterations,
            measure: residual,
        });
    }
    let k = gain_of(phi, gamma, r, &p)?;
    let rho = spectral_radius(&(phi - gamma * &k))?;
    if rho.is_nan() || rho >= 1.0 {
        return Err(LinalgError::NotStabilising {
            what: "DARE solution",
            spectral_radius: rho,
        });
    }
    Ok(DareSolution {
        p,
        k,
        relative_residual: residual,
        backward_error,
        iterations,
    })
}

/// Steady-state Kalman gain of `s_{k+1} = Φs_k + w_k`, `y_k = Cs_k + v_k`,
/// `E[wwᵀ] = W` (n×n), `E[vvᵀ] = V` (p×p), by the dual DARE (module docs).
pub fn steady_state_kalman(
    phi: &DMatrix<f64>,
    c: &DMatrix<f64>,
    w_process: &DMatrix<f64>,
    v_meas: &DMatrix<f64>,
) -> Result<KalmanGain, LinalgError> {
    let n = phi.nrows();
    expect_shape("Kalman C", c, (c.nrows(), n))?;
    let sol = solve_dare(&phi.transpose(), &c.transpose(), w_process, v_meas)?;
    let p = sol.p;
    let s = c * &p * c.transpose() + v_meas;
    let chol = s
        .cholesky()
        .ok_or(LinalgError::Singular("C P Cᵀ + V (not positive definite)"))?;
    // L = P Cᵀ S⁻¹  ⇔  Lᵀ = S⁻¹ C P  (S, P symmetric)
    let l_filter = chol.solve(&(c * &p)).transpose();
    let l_pred = phi * &l_filter;
    Ok(KalmanGain {
        p_pred: p,
        l_filter,
        l_pred,
        relative_residual: sol.relative_residual,
    })
}

/// Eigenvalues of a square real matrix (real Schur form), in the Schur order.
pub fn discrete_eigenvalues(m: &DMatrix<f64>) -> Result<Vec<Complex<f64>>, LinalgError> {
    expect_shape("eigenvalues input", m, (m.nrows(), m.nrows()))?;
    expect_finite("eigenvalues input", m)?;
    let schur = nalgebra::linalg::Schur::try_new(m.clone(), f64::EPSILON, 10_000).ok_or(
        LinalgError::NotConverged {
            what: "Schur decomposition",
            iterations: 10_000,
            measure: f64::NAN,
        },
    )?;
    Ok(schur.complex_eigenvalues().iter().copied().collect())
}

/// Spectral radius `max |λ_i|` (a discrete system is stable when it is `< 1`).
pub fn spectral_radius(m: &DMatrix<f64>) -> Result<f64, LinalgError> {
    Ok(discrete_eigenvalues(m)?
        .iter()
        .map(|l| l.norm())
        .fold(0.0, f64::max))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::zoh::zoh;
    use crate::{ChainModel, RigConfig};

    fn scalar(x: f64) -> DMatrix<f64> {
        DMatrix::from_element(1, 1, x)
    }

    /// The `lab` weights of docs/method.md §8: `Q = blockdiag(K, M) + 300·e_xn·e_xnᵀ`, `R = 0.1`.
    fn lab_weights(model: &ChainModel) -> (DMatrix<f64>, DMatrix<f64>) {
        let mut q = model.energy_weight();
        q[(model.n(), model.n())] += 300.0;
        (q, scalar(0.1))
    }

    /// Backward recursion `P ← Q + ΦᵀP(Φ − ΓK)` from `P = Q` until `K` stops changing.
    fn recursion_gain(
        phi: &DMatrix<f64>,
        gamma: &DMatrix<f64>,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
    ) -> (DMatrix<f64>, usize) {
        let mut p = q.clone();
        let mut k_old = DMatrix::zeros(1, phi.nrows());
        for it in 0..400_000 {
            let s = r + gamma.transpose() * &p * gamma;
            let k = (gamma.transpose() * &p * phi) / s[(0, 0)];
            p = q + phi.transpose() * &p * (phi - gamma * &k);
            p = (&p + p.transpose()) * 0.5;
            if (&k - &k_old).amax() <= 1e-15 * k.amax() {
                return (k, it);
            }
            k_old = k;
        }
        panic!("backward recursion did not converge");
    }

    #[test]
    fn chain_lqr_dare_residual_recursion_and_stability() {
        for cfg in [RigConfig::lab(), RigConfig::sim()] {
            let model = ChainModel::true_model(&cfg);
            let d = zoh(&model.a_matrix(), &model.b_matrix(), 1e-3).unwrap();
            let (q, r) = lab_weights(&model);
            let sol = solve_dare(&d.phi, &d.gamma, &q, &r).unwrap();
            let (k_rec, rec_steps) = recursion_gain(&d.phi, &d.gamma, &q, &r);
            let k_err = (&sol.k - &k_rec).amax() / k_rec.amax();
            let rho = spectral_radius(&(&d.phi - &d.gamma * &sol.k)).unwrap();
            println!(
                "{}: DARE residual {:.2e}, iterations {}, K vs recursion ({rec_steps} steps) \
                 {k_err:.2e}, closed-loop ρ {rho:.6}",
                cfg.name, sol.relative_residual, sol.iterations
            );
            assert!(sol.relative_residual <= 1e-12);
            // The residual is recomputed independently of the solver's bookkeeping.
            assert!(dare_residual(&d.phi, &d.gamma, &q, &r, &sol.p) <= 1e-12);
            assert!(k_err <= 1e-9, "{k_err}");
            assert!(rho < 1.0);
            // P is symmetric positive definite (Q ≻ 0 on the observable part).
            assert!(sol.p.clone().cholesky().is_some());
        }
    }

    #[test]
    fn newton_refinement_recovers_a_perturbed_solution() {
        let model = ChainModel::true_model(&RigConfig::lab());
        let d = zoh(&model.a_matrix(), &model.b_matrix(), 1e-3).unwrap();
        let (q, r) = lab_weights(&model);
        let sol = solve_dare(&d.phi, &d.gamma, &q, &r).unwrap();
        let p0 = &sol.p * (1.0 + 1e-4);
        let before = dare_residual(&d.phi, &d.gamma, &q, &r, &p0);
        let (p, after, steps) = newton_refine(&d.phi, &d.gamma, &q, &r, p0).unwrap();
        println!("Newton refinement: residual {before:.2e} -> {after:.2e} in {steps} steps");
        assert!(before > 1e-6 && after <= 1e-12 && (1..=4).contains(&steps));
        // The backward error does not accept the perturbed solution either.
        assert!(dare_backward_error(&d.phi, &d.gamma, &q, &r, &(&sol.p * (1.0 + 1e-4))) > 1e-7);
        assert!(sol.backward_error <= sol.relative_residual);
        assert!((&p - &sol.p).amax() <= 1e-10 * sol.p.amax());
    }

    #[test]
    fn scalar_dare_matches_the_closed_form_root() {
        // b²p² + (r(1−a²) − qb²)p − qr = 0, positive root.
        for (a, b, q, r) in [
            (0.9, 0.5, 2.0, 0.3),
            (1.0, 1e-3, 1.0, 0.1),
            (1.5, 2.0, 0.5, 1.0),
        ] {
            let lin: f64 = r * (1.0 - a * a) - q * b * b;
            let p_want = (-lin + (lin * lin + 4.0 * b * b * q * r).sqrt()) / (2.0 * b * b);
            let sol = solve_dare(&scalar(a), &scalar(b), &scalar(q), &scalar(r)).unwrap();
            let p = sol.p[(0, 0)];
            assert!(
                (p - p_want).abs() <= 1e-12 * p_want.max(1.0),
                "{a}: {p} vs {p_want}"
            );
            let k_want = b * p_want * a / (r + b * b * p_want);
            assert!((sol.k[(0, 0)] - k_want).abs() <= 1e-12 * k_want.abs().max(1e-300));
            assert!((a - b * sol.k[(0, 0)]).abs() < 1.0);
        }
    }

    #[test]
    fn undetectable_unstable_mode_is_an_error_not_a_wrong_answer() {
        // q = 0, a = 1.5: SDA converges to the non-stabilising root P = 0 (K = 0);
        // the solver must refuse it rather than return an unstable closed loop.
        let e = solve_dare(&scalar(1.5), &scalar(2.0), &scalar(0.0), &scalar(1.0));
        assert!(e.is_err(), "{e:?}");
        // q → 0⁺ is detectable: P → r(a²−1)/b² and a − bK → 1/a (mirror pole).
        let (a, b, r) = (1.5, 2.0, 1.0);
        let sol = solve_dare(&scalar(a), &scalar(b), &scalar(1e-9), &scalar(r)).unwrap();
        assert!((sol.p[(0, 0)] - r * (a * a - 1.0) / (b * b)).abs() < 1e-8);
        assert!((a - b * sol.k[(0, 0)] - 1.0 / a).abs() < 1e-8);
    }

    #[test]
    fn scalar_kalman_matches_the_closed_form() {
        let (a, c, w, v) = (0.95, 2.0, 0.01, 0.04);
        let lin: f64 = v * (1.0 - a * a) - w * c * c;
        let p = (-lin + (lin * lin + 4.0 * c * c * w * v).sqrt()) / (2.0 * c * c);
        let kal = steady_state_kalman(&scalar(a), &scalar(c), &scalar(w), &scalar(v)).unwrap();
        let l = p * c / (c * c * p + v);
        assert!((kal.p_pred[(0, 0)] - p).abs() < 1e-14 * p.max(1.0));
        assert!((kal.l_filter[(0, 0)] - l).abs() < 1e-13);
        assert!((kal.l_pred[(0, 0)] - a * l).abs() < 1e-13);
        // Riccati identity of the predictor: P = aPa + w − (aPc)²/(cPc + v).
        let pp = kal.p_pred[(0, 0)];
        let rhs = a * a * pp + w - (a * pp * c).powi(2) / (c * c * pp + v);
        assert!((pp - rhs).abs() < 1e-15);
    }

    #[test]
    fn chain_kalman_error_dynamics_are_stable() {
        let model = ChainModel::true_model(&RigConfig::lab());
        let d = zoh(&model.a_matrix(), &model.b_matrix(), 1e-3).unwrap();
        let c = DMatrix::from_row_slice(1, model.dim(), model.c_position().as_slice());
        // White force on each mass, σ = 0.01 N, mapped to velocities·Ts.
        let p = model.n() + 1;
        let mut w = DMatrix::zeros(model.dim(), model.dim());
        let masses = model.mass_matrix();
        for j in 0..p {
            w[(p + j, p + j)] = (0.01 * 1e-3 / masses[(j, j)]).powi(2);
        }
        let kal = steady_state_kalman(&d.phi, &c, &w, &scalar(1e-12)).unwrap();
        assert!(kal.relative_residual <= 1e-12);
        let err = &d.phi - &kal.l_pred * &c;
        assert!(spectral_radius(&err).unwrap() < 1.0);
    }

    #[test]
    fn eigenvalues_of_a_rotation_and_bad_inputs() {
        let (rho, th) = (0.9f64, 0.3f64);
        let m = DMatrix::from_row_slice(
            2,
            2,
            &[
                rho * th.cos(),
                -rho * th.sin(),
                rho * th.sin(),
                rho * th.cos(),
            ],
        );
        let ev = discrete_eigenvalues(&m).unwrap();
        assert_eq!(ev.len(), 2);
        for l in &ev {
            assert!((l.norm() - rho).abs() < 1e-14 && (l.im.abs() - rho * th.sin()).abs() < 1e-14);
        }
        assert!((spectral_radius(&m).unwrap() - rho).abs() < 1e-14);
        assert!(discrete_eigenvalues(&DMatrix::zeros(2, 3)).is_err());
        let e = solve_dare(
            &scalar(1.0),
            &DMatrix::zeros(2, 1),
            &scalar(1.0),
            &scalar(1.0),
        );
        assert!(matches!(e, Err(LinalgError::DimensionMismatch { .. })));
        let e = solve_dare(&scalar(1.0), &scalar(1.0), &scalar(1.0), &scalar(0.0));
        assert!(matches!(e, Err(LinalgError::Singular(_))));
        assert_eq!(
            dare_residual(
                &scalar(1.0),
                &scalar(1.0),
                &scalar(1.0),
                &scalar(1.0),
                &DMatrix::zeros(2, 2)
            ),
            f64::INFINITY
        );
    }
}
