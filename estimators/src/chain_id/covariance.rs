//! Covariance of the output-error estimate (docs/method.md §6).
//!
//! With `J` the Jacobian of the residual `d` in `θ` at the optimum and `H = JᵀJ`:
//!
//! ```text
//! white:        Cov(θ) = s²·H⁻¹,          s² = Σ d² / (m − p)
//! Newey–West:   Cov(θ) = H⁻¹·S·H⁻¹·m/(m − p)
//!               S = Σ_{|l|≤L} (1 − |l|/(L+1))·Σ_k (d_k·J_k)ᵀ(d_{k+l}·J_{k+l})
//! ```
//!
//! The white form is the textbook Gauss–Newton covariance; it assumes uncorrelated
//! residuals. The residual here has been through a zero-phase low-pass, so neighbouring
//! samples are strongly correlated and the white form understates σ (about 4× on the
//! simulated rigs). The Newey–West sandwich with a Bartlett lag window of `L` samples
//! accounts for that. Both are approximations: they assume a stationary residual, a lag
//! window long enough, and they describe noise, not model error (friction-model or
//! timing mismatch shows up as a bias a σ does not cover).

use nalgebra::DMatrix;

use super::lm::normal_equations;

/// `(Newey–West, white)` covariances of `θ`; `None` when `JᵀJ` is singular.
pub(crate) fn covariances(
    cols: &[Vec<f64>],
    r: &[f64],
    lags: usize,
) -> (Option<DMatrix<f64>>, Option<DMatrix<f64>>) {
    let p = cols.len();
    let m = r.len();
    let (h, _) = normal_equations(cols, r);
    let Some(h_inv) = h.try_inverse() else {
        return (None, None);
    };
    let dof = m.saturating_sub(p).max(1) as f64;
    let s2 = r.iter().map(|x| x * x).sum::<f64>() / dof;
    let white = &h_inv * s2;
    let lags = lags.min(m.saturating_sub(1));
    let g: Vec<Vec<f64>> = cols
        .iter()
        .map(|c| c.iter().zip(r).map(|(j, d)| j * d).collect())
        .collect();
    let mut s = DMatrix::<f64>::zeros(p, p);
    for a in 0..p {
        for b in a..p {
            let (ga, gb) = (&g[a], &g[b]);
            let mut acc: f64 = ga.iter().zip(gb).map(|(x, y)| x * y).sum();
            for l in 1..=lags {
                let wgt = 1.0 - l as f64 / (lags + 1) as f64;
                let fwd: f64 = ga[..m - l].iter().zip(&gb[l..]).map(|(x, y)| x * y).sum();
                let bwd: f64 = gb[..m - l].iter().zip(&ga[l..]).map(|(x, y)| x * y).sum();
                acc += wgt * (fwd + bwd);
            }
            s[(a, b)] = acc;
            s[(b, a)] = acc;
        }
    }
    let hac = &h_inv * s * &h_inv * (m as f64 / dof);
    (Some(hac), Some(white))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Straight-line fit to white noise: both forms agree with the textbook variance;
    /// to low-passed noise, the white form is too small and Newey–West is not.
    #[test]
    fn newey_west_matches_white_noise_and_corrects_correlated_noise() {
        let m = 20_000;
        let mut state = 7u64;
        let mut noise = || {
            // Sum of 12 uniforms − 6: unit-variance, near Gaussian, deterministic.
            (0..12)
                .map(|_| {
                    state = state
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    (state >> 11) as f64 / (1u64 << 53) as f64
                })
                .sum::<f64>()
                - 6.0
        };
        let white: Vec<f64> = (0..m).map(|_| noise()).collect();
        // Moving average of 9: variance 1/9, correlated over 9 samples.
        let ma: Vec<f64> = (0..m)
            .map(|k| (0..9).map(|i| white[(k + i) % m]).sum::<f64>() / 9.0)
            .collect();
        let col = vec![vec![1.0; m]];
        let (hac, wh) = covariances(&col, &white, 40);
        let (hac, wh) = (hac.expect("inv")[(0, 0)], wh.expect("inv")[(0, 0)]);
        let want = 1.0 / m as f64;
        assert!((wh / want - 1.0).abs() < 0.05 && (hac / want - 1.0).abs() < 0.15);
        let (hac, wh) = covariances(&col, &ma, 40);
        let (hac, wh) = (hac.expect("inv")[(0, 0)], wh.expect("inv")[(0, 0)]);
        // The mean of an MA(9) of unit white noise has variance ≈ 1/m, not (1/9)/m.
        assert!(wh < 0.2 * want, "white form {wh} vs {want}");
        assert!(
            (hac / want - 1.0).abs() < 0.25,
            "Newey–West {hac} vs {want}"
        );
    }
}
