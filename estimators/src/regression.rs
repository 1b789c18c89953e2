//! Linear least squares shared by the identifications (docs/method.md §4 "Uncertainty",
//! §4.1): column scaling, the condition number of the scaled regressor, and the
//! batch-means sandwich covariance for residuals that are not white.

use nalgebra::{DMatrix, DVector};

/// A least-squares solution `θ̂ = argmin ‖A·θ − b‖`.
#[derive(Debug, Clone)]
pub(crate) struct LsFit {
    pub theta: DVector<f64>,
    /// Covariance of `θ̂` in the unknowns' own units: the batch-means sandwich, or the
    /// white-noise `s²·(AᵀA)⁻¹` with too few blocks ([`scaled_least_squares`]).
    pub cov: DMatrix<f64>,
    /// `√diag(cov)`.
    pub sigma: Vec<f64>,
    /// Condition number of the column-scaled regressor.
    pub cond: f64,
    /// RMS residual `‖A·θ̂ − b‖/√rows`.
    pub rms: f64,
    pub rows: usize,
    /// Residual `A·θ̂ − b`.
    pub residual: DVector<f64>,
}

/// The regressor is singular; `column` is the unknown the weakest direction loads most
/// (when the decomposition gives one).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Singular {
    pub column: Option<usize>,
}

/// Least squares with column scaling.
///
/// σ (docs/method.md §4, "Uncertainty"): an equation residual that went through low-passes
/// is not white — neighbouring samples share their noise — and the textbook `s²·(AᵀA)⁻¹`
/// understates the error (5–8× for the actuator regression of §4 over 20 seeds). The
/// covariance is the sandwich `(AᵀA)⁻¹·S·(AᵀA)⁻¹` with `S = Σ_b g_b·g_bᵀ` the batch means
/// of the scores: `g_b = Σ_{k∈b} a_k·r_k` over consecutive blocks of `block` rows, each
/// block inside one of the stacked runs (`segments` gives their row counts; a short last
/// block is merged into the one before), times `B/(B − cols)` for `B` blocks (the scores
/// sum to zero at the solution). Blocks much longer than the residual's correlation make
/// the `g_b` nearly independent, so `S` estimates the long-run variance of the scores at
/// O(rows·cols). With `B ≤ cols` the white-noise `s²·(AᵀA)⁻¹` is returned.
///
/// Singular (smallest singular value of the scaled regressor ≤ 1e-13 of the largest, fewer
/// rows than columns, or a non-finite entry): `Err`, never a panic.
pub(crate) fn scaled_least_squares(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    segments: &[usize],
    block: usize,
) -> Result<LsFit, Singular> {
    let (rows, cols) = a.shape();
    // A non-finite entry would leave the SVD's iteration without a convergence criterion.
    if rows < cols
        || cols == 0
        || b.len() != rows
        || !a.iter().chain(b.iter()).all(|v| v.is_finite())
    {
        return Err(Singular { column: None });
    }
    let scale: Vec<f64> = (0..cols)
        .map(|c| {
            let n = a.column(c).norm();
            if n > 0.0 {
                n
            } else {
                1.0
            }
        })
        .collect();
    let mut an = a.clone();
    for (c, &sc) in scale.iter().enumerate() {
        an.column_mut(c).scale_mut(1.0 / sc);
    }
    let svd = an.clone().svd(true, true);
    let smax = svd.singular_values.max();
    let smin = svd.singular_values.min();
    if smin.is_nan() || smin <= smax * 1e-13 || !smax.is_finite() {
        let worst = svd
            .singular_values
            .iter()
            .enumerate()
            .min_by(|x, y| x.1.total_cmp(y.1))
            .map(|(i, _)| i)
            .unwrap_or(0);
        let column = svd.v_t.as_ref().map(|vt| vt.row(worst).transpose().iamax());
        return Err(Singular { column });
    }
    let z = svd.solve(b, 0.0).map_err(|_| Singular { column: None })?;
    let theta = DVector::from_fn(cols, |c, _| z[c] / scale[c]);
    let r = a * &theta - b;
    let dof = (rows.saturating_sub(cols)).max(1) as f64;
    let s2 = r.norm_squared() / dof;
    let ata = an.transpose() * &an;
    let inv = ata.try_inverse().ok_or(Singular { column: None })?;
    let scaled_cov = match batch_score_covariance(&an, &r, segments, block) {
        Some((scores, blocks)) if blocks > cols => {
            // The scores of all rows sum to zero at the solution (the normal equations), so
            // the block sums have `blocks − cols` degrees of freedom.
            &inv * scores * &inv * (blocks as f64 / (blocks - cols) as f64)
        }
        _ => &inv * s2,
    };
    let cov = DMatrix::from_fn(cols, cols, |i, j| {
        scaled_cov[(i, j)] / (scale[i] * scale[j])
    });
    let sigma = (0..cols)
        .map(|c| scaled_cov[(c, c)].max(0.0).sqrt() / scale[c])
        .collect();
    Ok(LsFit {
        theta,
        cov,
        sigma,
        cond: smax / smin,
        rms: (r.norm_squared() / rows as f64).sqrt(),
        rows,
        residual: r,
    })
}

/// `Σ_b g_b·g_bᵀ` of [`scaled_least_squares`] and the number of blocks (`None` with fewer
/// than 2).
pub(crate) fn batch_score_covariance(
    a: &DMatrix<f64>,
    r: &DVector<f64>,
    segments: &[usize],
    block: usize,
) -> Option<(DMatrix<f64>, usize)> {
    let cols = a.ncols();
    let block = block.max(1);
    let mut sum = DMatrix::<f64>::zeros(cols, cols);
    let mut blocks = 0usize;
    let mut start = 0usize;
    for &len in segments {
        let end = start.saturating_add(len).min(a.nrows());
        let count = ((end - start) / block).max(1);
        for i in 0..count {
            let lo = start + i * block;
            let hi = if i + 1 == count { end } else { lo + block };
            let mut g = DVector::<f64>::zeros(cols);
            for k in lo..hi {
                for c in 0..cols {
                    g[c] += a[(k, c)] * r[k];
                }
            }
            sum += &g * g.transpose();
            blocks += 1;
        }
        start = end;
    }
    (blocks >= 2).then_some((sum, blocks))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SplitMix64 uniform in (0, 1] and Box–Muller normals, for a reproducible test.
    struct Normal(u64);
    impl Normal {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 + f64::EPSILON
        }
        fn next(&mut self) -> f64 {
            let (u1, u2) = (self.uniform(), self.uniform());
            (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
        }
    }

    /// A first-order low-pass of white noise: `y_k = ρ·y_{k−1} + √(1−ρ²)·w_k` (unit variance).
    fn ar1(rng: &mut Normal, n: usize, rho: f64) -> Vec<f64> {
        let mut y = 0.0;
        let g = (1.0 - rho * rho).sqrt();
        (0..n)
            .map(|_| {
                y = rho * y + g * rng.next();
                y
            })
            .collect()
    }

    #[test]
    fn the_batch_sigma_matches_the_spread_of_estimates_on_correlated_noise() {
        // y = 2·x + e with x and e both low-passed (correlation ~50 samples, as the filtered
        // regressors are): over many realisations the spread of θ̂ is the truth the σ must
        // match. The white-noise σ understates it by about √((1+ρ²)/(1−ρ²)) ≈ 7.
        let (n, runs, rho) = (6000, 300, 0.98);
        let mut rng = Normal(7);
        let (mut estimates, mut batch, mut white) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..runs {
            let x = ar1(&mut rng, n, rho);
            let e = ar1(&mut rng, n, rho);
            let a = DMatrix::from_fn(n, 1, |r, _| x[r]);
            let b = DVector::from_fn(n, |r, _| 2.0 * x[r] + 0.5 * e[r]);
            let ls = scaled_least_squares(&a, &b, &[n], 500).unwrap();
            let ols = scaled_least_squares(&a, &b, &[n], n).unwrap();
            estimates.push(ls.theta[0]);
            batch.push(ls.sigma[0]);
            white.push(ols.sigma[0]);
        }
        let mean = estimates.iter().sum::<f64>() / runs as f64;
        let spread =
            (estimates.iter().map(|t| (t - mean).powi(2)).sum::<f64>() / (runs - 1) as f64).sqrt();
        let rms = |v: &[f64]| (v.iter().map(|s| s * s).sum::<f64>() / v.len() as f64).sqrt();
        let (b, w) = (rms(&batch) / spread, rms(&white) / spread);
        println!("σ / observed spread: batch means {b:.2}, white noise {w:.2}");
        assert!((mean - 2.0).abs() < 4.0 * spread / (runs as f64).sqrt());
        assert!((0.8..=1.25).contains(&b), "batch σ / spread = {b}");
        assert!(w < 0.3, "the white-noise σ should understate here: {w}");
    }

    #[test]
    fn blocks_stay_inside_their_run_and_need_two() {
        // Two runs of 10 rows, blocks of 4: 2 + 2 blocks (the short tails merged), so the
        // scores of run 1's last rows never share a block with run 2's first.
        let a = DMatrix::from_fn(20, 1, |_, _| 1.0);
        let r = DVector::from_fn(20, |k, _| if k < 10 { 1.0 } else { -1.0 });
        let (s, blocks) = batch_score_covariance(&a, &r, &[10, 10], 4).unwrap();
        assert_eq!(blocks, 4);
        // Blocks: 4, 6 (run 1: sums 4, 6), 4, 6 (run 2: −4, −6): Σ g² = 2·(16 + 36).
        assert_eq!(s[(0, 0)], 104.0);
        assert!(batch_score_covariance(&a, &r, &[20], 20).is_none());
    }
}
