//! The linear actuator + chain model (docs/method.md §1, §7).
//!
//! State `s = [x0, x1..xn, v0, v1..vn]` (`2(n+1)` entries), input the motor current `i`:
//!
//! ```text
//! ṡ = A·s + B·i,   A = [0 I; −M⁻¹K  −M⁻¹D],   B = kf/m_a on the v0 row
//! M = diag(m_a, m_1..m_n),  K, D = the path-graph Laplacians of the links k_j, b_j
//! f_reac = C_f·s = k0·(x0 − x1) + b0·(v0 − v1)
//! ```
//!
//! Friction and cogging are not part of the linear model; estimators compensate them
//! as known inputs where they are identified.
//!
//! The chain is expected valid ([`ChainParams::check`]: `n ≥ 1` masses and `n` values of
//! each link parameter); the matrices are sized by the masses whatever it holds, a missing
//! link value counting as 0 and a surplus one ignored, so a bad chain gives a wrong model
//! (that the design then refuses), never a panic.

use nalgebra::{DMatrix, DVector, RowDVector};

use crate::config::{ChainParams, RigConfig};

/// Linear model of the actuator (mass `m_a`, force constant `kf`) driving a chain.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainModel {
    /// Actuator (mover) mass used by the model (kg).
    pub actuator_mass: f64,
    /// Force constant used by the model (N/A).
    pub kf: f64,
    /// The chain.
    pub chain: ChainParams,
}

impl ChainModel {
    /// Model with the given actuator values and chain.
    pub fn new(actuator_mass: f64, kf: f64, chain: ChainParams) -> Self {
        Self {
            actuator_mass,
            kf,
            chain,
        }
    }

    /// The rig's true linear model (ground truth; no estimator may use it).
    pub fn true_model(cfg: &RigConfig) -> Self {
        Self::new(cfg.true_mass(), cfg.true_kf(), cfg.chain.clone())
    }

    /// Number of chain masses `n`.
    pub fn n(&self) -> usize {
        self.chain.len()
    }

    /// State dimension `2(n+1)`.
    pub fn dim(&self) -> usize {
        2 * (self.n() + 1)
    }

    /// Mass matrix `M = diag(m_a, m_1..m_n)`.
    pub fn mass_matrix(&self) -> DMatrix<f64> {
        let n = self.n();
        let mut m = DMatrix::zeros(n + 1, n + 1);
        m[(0, 0)] = self.actuator_mass;
        for j in 0..n {
            m[(j + 1, j + 1)] = self.chain.masses[j];
        }
        m
    }

    /// The path-graph Laplacian of the `n` links (`n` = the number of masses).
    fn laplacian(&self, links: &[f64]) -> DMatrix<f64> {
        let n = self.n();
        let mut l = DMatrix::zeros(n + 1, n + 1);
        for (j, &k) in links.iter().take(n).enumerate() {
            l[(j, j)] += k;
            l[(j + 1, j + 1)] += k;
            l[(j, j + 1)] -= k;
            l[(j + 1, j)] -= k;
        }
        l
    }

    /// Stiffness matrix `K` (`½ xᵀKx` is the potential energy of the links).
    pub fn stiffness_matrix(&self) -> DMatrix<f64> {
        self.laplacian(&self.chain.stiffness)
    }

    /// Damping matrix `D` of the link dampers.
    pub fn damping_matrix(&self) -> DMatrix<f64> {
        self.laplacian(&self.chain.damping)
    }

    /// Continuous-time system matrix `A`.
    pub fn a_matrix(&self) -> DMatrix<f64> {
        let p = self.n() + 1;
        let mut a = DMatrix::zeros(2 * p, 2 * p);
        let k = self.stiffness_matrix();
        let d = self.damping_matrix();
        let masses: Vec<f64> = std::iter::once(self.actuator_mass)
            .chain(self.chain.masses.iter().copied())
            .collect();
        for r in 0..p {
            a[(r, p + r)] = 1.0;
            for c in 0..p {
                a[(p + r, c)] = -k[(r, c)] / masses[r];
                a[(p + r, p + c)] = -d[(r, c)] / masses[r];
            }
        }
        a
    }

    /// Continuous-time input matrix `B` (one column, the current).
    pub fn b_matrix(&self) -> DMatrix<f64> {
        let p = self.n() + 1;
        let mut b = DMatrix::zeros(2 * p, 1);
        b[(p, 0)] = self.kf / self.actuator_mass;
        b
    }

    /// Output row of the reaction force on the actuator, `f_reac = C_f·s`.
    pub fn c_reaction(&self) -> RowDVector<f64> {
        let p = self.n() + 1;
        let mut c = RowDVector::zeros(2 * p);
        if p < 2 {
            // No chain: no link, no reaction force.
            return c;
        }
        let k0 = self.chain.stiffness.first().copied().unwrap_or(0.0);
        let b0 = self.chain.damping.first().copied().unwrap_or(0.0);
        c[0] = k0;
        c[1] = -k0;
        c[p] = b0;
        c[p + 1] = -b0;
        c
    }

    /// Output row of the actuator position `x0`.
    pub fn c_position(&self) -> RowDVector<f64> {
        let mut c = RowDVector::zeros(self.dim());
        c[0] = 1.0;
        c
    }

    /// Energy weight `blockdiag(K, M)`: `½ sᵀ·W·s` is the mechanical energy of actuator
    /// and chain (potential of the links + kinetic of every mass).
    pub fn energy_weight(&self) -> DMatrix<f64> {
        let p = self.n() + 1;
        let mut w = DMatrix::zeros(2 * p, 2 * p);
        w.view_mut((0, 0), (p, p))
            .copy_from(&self.stiffness_matrix());
        w.view_mut((p, p), (p, p)).copy_from(&self.mass_matrix());
        w
    }

    /// Mechanical energy `½ vᵀMv + ½ xᵀKx` of a state.
    pub fn energy(&self, s: &DVector<f64>) -> f64 {
        let w = self.energy_weight();
        0.5 * s.dot(&(&w * s))
    }

    /// Undamped natural frequencies (Hz) of the chain with the actuator held fixed
    /// (`x0 = 0`), ascending.
    pub fn clamped_modes_hz(&self) -> Vec<f64> {
        let n = self.n();
        if n == 0 {
            return Vec::new();
        }
        let k = self.stiffness_matrix();
        let mut km = DMatrix::zeros(n, n);
        for r in 0..n {
            for c in 0..n {
                let mr = self.chain.masses[r].sqrt();
                let mc = self.chain.masses[c].sqrt();
                km[(r, c)] = k[(r + 1, c + 1)] / (mr * mc);
            }
        }
        let mut w: Vec<f64> = km
            .symmetric_eigenvalues()
            .iter()
            .map(|l| l.max(0.0).sqrt() / (2.0 * std::f64::consts::PI))
            .collect();
        w.sort_by(f64::total_cmp);
        w
    }

    /// Free-free flexible mode frequencies (Hz) of actuator + chain, ascending,
    /// without the rigid mode.
    pub fn free_modes_hz(&self) -> Vec<f64> {
        let p = self.n() + 1;
        let k = self.stiffness_matrix();
        let m = self.mass_matrix();
        let mut km = DMatrix::zeros(p, p);
        for r in 0..p {
            for c in 0..p {
                km[(r, c)] = k[(r, c)] / (m[(r, r)] * m[(c, c)]).sqrt();
            }
        }
        let mut w: Vec<f64> = km
            .symmetric_eigenvalues()
            .iter()
            .map(|l| l.max(0.0).sqrt() / (2.0 * std::f64::consts::PI))
            .collect();
        w.sort_by(f64::total_cmp);
        if !w.is_empty() {
            w.remove(0);
        }
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lab_free_modes_match_the_design_note() {
        // docs/method.md §1: lab free modes ≈ 4.5, 8.8, 11.9 Hz with the true actuator mass
        // (4.56 Hz with the nominal one); the tolerance covers both.
        let m = ChainModel::true_model(&RigConfig::lab());
        let f = m.free_modes_hz();
        assert_eq!(f.len(), 3);
        for (got, want) in f.iter().zip([4.6, 8.8, 11.9]) {
            assert!((got - want).abs() < 0.15, "{f:?}");
        }
    }

    #[test]
    fn energy_weight_gives_kinetic_plus_potential() {
        let m = ChainModel::true_model(&RigConfig::lab());
        let p = m.n() + 1;
        let mut s = DVector::zeros(2 * p);
        s[0] = 0.01; // actuator displaced 1 cm, chain at rest at 0
        s[p + 2] = 0.5; // mass 2 moving at 0.5 m/s
        let e = m.energy(&s);
        let want = 0.5 * 250.0 * 0.01f64.powi(2) + 0.5 * 0.15 * 0.25;
        assert!((e - want).abs() < 1e-15, "{e} vs {want}");
    }

    #[test]
    fn chains_of_inconsistent_sizes_give_matrices_not_panics() {
        for chain in [
            ChainParams {
                masses: vec![0.15; 3],
                stiffness: vec![250.0; 2],
                damping: vec![0.2; 4],
            },
            ChainParams::uniform(0, 0.15, 250.0, 0.2),
            ChainParams {
                masses: vec![],
                stiffness: vec![250.0],
                damping: vec![],
            },
        ] {
            let m = ChainModel::new(0.24, 4.1, chain);
            let dim = m.dim();
            assert_eq!(m.a_matrix().shape(), (dim, dim));
            assert_eq!(m.energy_weight().shape(), (dim, dim));
            assert_eq!(m.c_reaction().len(), dim);
            assert_eq!(m.free_modes_hz().len(), m.n());
            assert_eq!(m.clamped_modes_hz().len(), m.n());
        }
    }

    #[test]
    fn reaction_row_is_the_first_link_force() {
        let m = ChainModel::true_model(&RigConfig::lab());
        let p = m.n() + 1;
        let mut s = DVector::zeros(2 * p);
        s[0] = 2e-3;
        s[1] = 1e-3;
        s[p] = 0.1;
        let f = (m.c_reaction() * &s)[0];
        assert!((f - (250.0 * 1e-3 + 0.2 * 0.1)).abs() < 1e-15);
        // A·s on the v0 row is −f_reac / m_a.
        let ds = m.a_matrix() * &s;
        assert!((ds[p] + f / m.actuator_mass).abs() < 1e-12);
    }
}
