//! Starting points of the output-error fit (docs/method.md §6): a grid over simple
//! chains, whose local minima seed the staged fit.
//!
//! A chain of the grid has a *shape* `σ` (a geometric taper along the chain,
//! `σ_j = τ^{j/(n−1) − 1/2}`, `τ` log-spaced in `[1/τ_max, τ_max]`; `τ = 1` is the
//! uniform chain), a scale `s` and stiffness-proportional damping:
//!
//! ```text
//! k_j = s·σ_j,   b_j = β·k_j,   s = ω_1²/λ_1(σ),   β = 2ζ/ω_1
//! ```
//!
//! with `λ_1(σ)` the smallest eigenvalue of `M⁻¹K(σ)` (clamped at the actuator), so the
//! grid spans the first clamped mode `f_1 = ω_1/2π` and its damping ratio `ζ` (exact for
//! proportional damping) directly.

use nalgebra::DMatrix;

use super::problem::Problem;
use super::ChainIdError;

/// Smallest eigenvalue of `M^{-1/2}·K·M^{-1/2}` of the chain clamped at the actuator.
pub(crate) fn lowest_clamped_lambda(masses: &[f64], stiffness: &[f64]) -> f64 {
    let n = masses.len();
    let mut k = DMatrix::<f64>::zeros(n, n);
    for i in 0..n {
        k[(i, i)] += stiffness[i];
        if i + 1 < n {
            let kr = stiffness[i + 1];
            k[(i, i)] += kr;
            k[(i, i + 1)] -= kr;
            k[(i + 1, i)] -= kr;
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

/// `count` values log-spaced over `[lo, hi]` (the geometric mean for `count = 1`).
pub(crate) fn log_space(lo: f64, hi: f64, count: usize) -> Vec<f64> {
    if count <= 1 {
        return vec![(lo * hi).sqrt()];
    }
    (0..count)
        .map(|i| lo * (hi / lo).powf(i as f64 / (count - 1) as f64))
        .collect()
}

/// The grid's tapered chain shapes (module docs); one (uniform) shape for `n = 1`.
pub(crate) fn shapes(n: usize, taper_max: f64, count: usize) -> Vec<Vec<f64>> {
    if n == 1 {
        return vec![vec![1.0]];
    }
    log_space(1.0 / taper_max, taper_max, count)
        .into_iter()
        .map(|tau| {
            (0..n)
                .map(|j| tau.powf(j as f64 / (n - 1) as f64 - 0.5))
                .collect()
        })
        .collect()
}

/// Uniform chains with one link `factor` times softer, then one link `factor` times
/// stiffer (`2n` shapes; none for `n = 1` or `factor = 1`).
pub(crate) fn odd_link_shapes(n: usize, factor: f64) -> Vec<Vec<f64>> {
    if n == 1 || factor == 1.0 {
        return Vec::new();
    }
    [1.0 / factor, factor]
        .iter()
        .flat_map(|&f| (0..n).map(move |j| (0..n).map(|i| if i == j { f } else { 1.0 }).collect()))
        .collect()
}

/// A start of the fit: `(shape index, k, b)`.
pub(crate) type Start = (usize, Vec<f64>, Vec<f64>);

/// The grid axes.
pub(crate) struct Grid {
    /// The shapes; the first `ordered` form an ordered axis (the tapers), the others are
    /// separate (their own 2-D grid each).
    pub shapes: Vec<Vec<f64>>,
    ordered: usize,
    pub first_mode_hz: Vec<f64>,
    pub damping_ratio: Vec<f64>,
    lambda: Vec<f64>,
}

impl Grid {
    pub(crate) fn new(
        masses: &[f64],
        tapers: Vec<Vec<f64>>,
        others: Vec<Vec<f64>>,
        first_mode_hz: Vec<f64>,
        damping_ratio: Vec<f64>,
    ) -> Self {
        let ordered = tapers.len();
        let shapes: Vec<Vec<f64>> = tapers.into_iter().chain(others).collect();
        let lambda = shapes
            .iter()
            .map(|s| lowest_clamped_lambda(masses, s))
            .collect();
        Self {
            shapes,
            ordered,
            first_mode_hz,
            damping_ratio,
            lambda,
        }
    }

    /// The chain `(k, b)` at grid index `(shape, mode, ratio)`.
    pub(crate) fn chain(&self, i: usize, j: usize, l: usize) -> (Vec<f64>, Vec<f64>) {
        let omega = 2.0 * std::f64::consts::PI * self.first_mode_hz[j];
        let s = omega * omega / self.lambda[i];
        let beta = 2.0 * self.damping_ratio[l] / omega;
        let k: Vec<f64> = self.shapes[i].iter().map(|x| s * x).collect();
        let b = k.iter().map(|k| beta * k).collect();
        (k, b)
    }

    /// Smallest and largest `k_j`, `b_j` over the grid.
    pub(crate) fn ranges(&self) -> ((f64, f64), (f64, f64)) {
        let (mut k_r, mut b_r) = ((f64::INFINITY, 0.0f64), (f64::INFINITY, 0.0f64));
        let last_j = self.first_mode_hz.len() - 1;
        let last_l = self.damping_ratio.len() - 1;
        for i in 0..self.shapes.len() {
            for (j, l) in [(0, 0), (0, last_l), (last_j, 0), (last_j, last_l)] {
                let (k, b) = self.chain(i, j, l);
                for v in &k {
                    k_r = (k_r.0.min(*v), k_r.1.max(*v));
                }
                for v in &b {
                    b_r = (b_r.0.min(*v), b_r.1.max(*v));
                }
            }
        }
        (k_r, b_r)
    }

    /// Evaluate the cost (`segment`: multiple-shooting blocks) at every grid point and
    /// return the local minima (over the 26-neighbourhood), best first, at most `count`:
    /// `(shape index, k, b)`.
    pub(crate) fn local_minima(
        &self,
        problem: &Problem<'_>,
        segment: Option<usize>,
        count: usize,
    ) -> Result<Vec<Start>, ChainIdError> {
        let (ni, nj, nl) = (
            self.shapes.len(),
            self.first_mode_hz.len(),
            self.damping_ratio.len(),
        );
        let idx = |i: usize, j: usize, l: usize| (i * nj + j) * nl + l;
        let mut cost = vec![f64::INFINITY; ni * nj * nl];
        for i in 0..ni {
            for j in 0..nj {
                for l in 0..nl {
                    let (k, b) = self.chain(i, j, l);
                    match problem.residual(&k, &b, segment) {
                        Ok(r) => cost[idx(i, j, l)] = super::lm::sum_sq(&r),
                        Err(ChainIdError::Numerical(_)) => {}
                        Err(e) => return Err(e),
                    }
                }
            }
        }
        let mut minima = Vec::new();
        for i in 0..ni {
            for j in 0..nj {
                for l in 0..nl {
                    let c = cost[idx(i, j, l)];
                    if !c.is_finite() {
                        continue;
                    }
                    let mut is_min = true;
                    let shape_range = if i < self.ordered {
                        i.saturating_sub(1)..(i + 2).min(self.ordered)
                    } else {
                        i..i + 1
                    };
                    for a in shape_range {
                        for bb in j.saturating_sub(1)..(j + 2).min(nj) {
                            for d in l.saturating_sub(1)..(l + 2).min(nl) {
                                is_min &= c <= cost[idx(a, bb, d)];
                            }
                        }
                    }
                    if is_min {
                        minima.push((c, i, j, l));
                    }
                }
            }
        }
        minima.sort_by(|a, b| a.0.total_cmp(&b.0));
        minima.truncate(count.max(1));
        Ok(minima
            .into_iter()
            .map(|(_, i, j, l)| {
                let (k, b) = self.chain(i, j, l);
                (i, k, b)
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lambda_of_a_uniform_chain_matches_the_closed_form() {
        // Uniform fixed–free chain: λ_1 = (k/m)·2(1 − cos(π/(2n+1))).
        for n in 1..6 {
            let l = lowest_clamped_lambda(&vec![0.2; n], &vec![1.0; n]);
            let want = 2.0 * (1.0 - (std::f64::consts::PI / (2 * n + 1) as f64).cos()) / 0.2;
            assert!(
                (l - want).abs() < 1e-12 * want.max(1.0),
                "n={n}: {l} vs {want}"
            );
        }
    }

    #[test]
    fn shapes_are_geometric_tapers_with_unit_geometric_mean() {
        let s = shapes(3, 4.0, 5);
        assert_eq!(s.len(), 5);
        for shape in &s {
            let gm: f64 = shape.iter().map(|x| x.ln()).sum::<f64>();
            assert!(gm.abs() < 1e-12);
        }
        assert!((s[4][2] / s[4][0] - 4.0).abs() < 1e-12);
        assert!((s[2][0] - 1.0).abs() < 1e-12 && (s[2][2] - 1.0).abs() < 1e-12);
    }
}
