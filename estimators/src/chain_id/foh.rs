//! The chain alone (masses `1..n`) driven by a prescribed actuator motion, discretised
//! exactly for a piecewise-linear `x0(t)` (docs/method.md §6).
//!
//! Chain state `z = [x1..xn, v1..vn]`. Link 0 couples mass 1 to the actuator, so
//!
//! ```text
//! ż = A_c·z + b_x·x0(t) + b_v·v0(t),   b_x = k0/m1, b_v = b0/m1 on the v1 row
//! ```
//!
//! Between samples `x0(t) = x0_k + w_{k+1}·(t − t_k)`, `v0 = w_{k+1} = (x0_{k+1} − x0_k)/Ts`
//! (first-order hold). Augmenting the state with `x0` and `w` (`ẋ0 = w`, `ẇ = 0`) makes
//! the system autonomous, so one matrix exponential is its exact transition:
//!
//! ```text
//! exp([[A_c, b_x, b_v], [0, 0, 1], [0, 0, 0]]·Ts) = [[Φ, g_x, g_w], [0, 1, Ts], [0, 0, 1]]
//! z_{k+1} = Φ·z_k + g_x·x0_k + g_w·w_{k+1}
//! ```
//!
//! The reaction force on the actuator at `t_k` is `f_k = k0·(x0_k − x1_k) + b0·(v̄0_k − v1_k)`
//! with `v̄0_k = (w_k + w_{k+1})/2` (the slope of the hold is discontinuous at `t_k`; the
//! central difference is the second-order estimate of `v0(t_k)`).

use nalgebra::DMatrix;

use super::ChainIdError;

/// Exact FOH transition of a chain with given masses, stiffnesses and dampings.
#[derive(Debug, Clone)]
pub(crate) struct ChainFoh {
    n: usize,
    /// `Φ`, row-major `2n × 2n`.
    phi: Vec<f64>,
    g_x: Vec<f64>,
    g_w: Vec<f64>,
    k0: f64,
    b0: f64,
}

impl ChainFoh {
    /// Discretise at `ts`. Lengths and positivity are the caller's (checked upstream).
    pub(crate) fn new(
        masses: &[f64],
        stiffness: &[f64],
        damping: &[f64],
        ts: f64,
    ) -> Result<Self, ChainIdError> {
        let n = masses.len();
        let d = 2 * n + 2;
        let mut a = DMatrix::<f64>::zeros(d, d);
        for i in 0..n {
            a[(i, n + i)] = 1.0;
            let m = masses[i];
            // Left link i (to mass i−1, or to the actuator for i = 0).
            let (kl, bl) = (stiffness[i], damping[i]);
            a[(n + i, i)] -= kl / m;
            a[(n + i, n + i)] -= bl / m;
            if i > 0 {
                a[(n + i, i - 1)] += kl / m;
                a[(n + i, n + i - 1)] += bl / m;
            } else {
                a[(n, 2 * n)] += kl / m;
                a[(n, 2 * n + 1)] += bl / m;
            }
            // Right link i+1 (to mass i+1), absent for the last mass.
            if i + 1 < n {
                let (kr, br) = (stiffness[i + 1], damping[i + 1]);
                a[(n + i, i)] -= kr / m;
                a[(n + i, n + i)] -= br / m;
                a[(n + i, i + 1)] += kr / m;
                a[(n + i, n + i + 1)] += br / m;
            }
        }
        a[(2 * n, 2 * n + 1)] = 1.0;
        let e = flexlab_model::expm(&(a * ts))?;
        let s = 2 * n;
        let mut phi = vec![0.0; s * s];
        let mut g_x = vec![0.0; s];
        let mut g_w = vec![0.0; s];
        for r in 0..s {
            for c in 0..s {
                phi[r * s + c] = e[(r, c)];
            }
            g_x[r] = e[(r, s)];
            g_w[r] = e[(r, s + 1)];
        }
        if phi.iter().chain(&g_x).chain(&g_w).any(|x| !x.is_finite()) {
            return Err(ChainIdError::Numerical("chain discretisation"));
        }
        Ok(Self {
            n,
            phi,
            g_x,
            g_w,
            k0: stiffness[0],
            b0: damping[0],
        })
    }

    /// Reaction force `f_k` at every sample for the motion `x0` with hold slopes `w`
    /// (`w[k] = (x0_k − x0_{k−1})/Ts`, `w[0] = 0`), the chain at rest at `x0_0` at `t_0`.
    /// The last sample uses `v̄0 = w_{N−1}`.
    pub(crate) fn reaction_force(&self, x0: &[f64], w: &[f64], out: &mut Vec<f64>) {
        let n = self.n;
        let s = 2 * n;
        let len = x0.len();
        out.clear();
        if len == 0 {
            return;
        }
        let mut z = vec![0.0; s];
        let mut next = vec![0.0; s];
        for zi in z.iter_mut().take(n) {
            *zi = x0[0];
        }
        for k in 0..len {
            let w_next = if k + 1 < len { w[k + 1] } else { w[k] };
            let v_bar = 0.5 * (w[k] + w_next);
            out.push(self.k0 * (x0[k] - z[0]) + self.b0 * (v_bar - z[n]));
            if k + 1 == len {
                break;
            }
            for (r, nr) in next.iter_mut().enumerate() {
                let row = &self.phi[r * s..(r + 1) * s];
                let mut acc = self.g_x[r] * x0[k] + self.g_w[r] * w_next;
                for (p, zc) in row.iter().zip(&z) {
                    acc += p * zc;
                }
                *nr = acc;
            }
            std::mem::swap(&mut z, &mut next);
        }
    }
}

impl ChainFoh {
    /// Free-response basis over `len` samples: column `i`, entry `t`, is the reaction
    /// force `t` samples after a unit perturbation of chain state `i` (`x0` held):
    /// `B(t, :) = c·Φ^t`, `c = −k0·e_x1ᵀ − b0·e_v1ᵀ`.
    pub(crate) fn free_basis(&self, len: usize) -> Vec<Vec<f64>> {
        let s = 2 * self.n;
        let mut cols = vec![Vec::with_capacity(len); s];
        let mut c = vec![0.0; s];
        c[0] = -self.k0;
        c[self.n] = -self.b0;
        let mut next = vec![0.0; s];
        for _ in 0..len {
            for (col, v) in cols.iter_mut().zip(&c) {
                col.push(*v);
            }
            for (j, nj) in next.iter_mut().enumerate() {
                *nj = (0..s).map(|r| c[r] * self.phi[r * s + j]).sum();
            }
            std::mem::swap(&mut c, &mut next);
        }
        cols
    }
}

/// Hold slopes `w[k] = (x0_k − x0_{k−1})/Ts`, `w[0] = 0` (at rest before the record).
pub(crate) fn hold_slopes(x0: &[f64], ts: f64) -> Vec<f64> {
    let mut w = Vec::with_capacity(x0.len());
    if !x0.is_empty() {
        w.push(0.0);
    }
    for k in 1..x0.len() {
        w.push((x0[k] - x0[k - 1]) / ts);
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against a fine RK4 of the same chain under the same piecewise-linear input.
    #[test]
    fn foh_matches_a_fine_rk4_under_a_piecewise_linear_input() {
        let masses = [0.15, 0.12];
        let k = [250.0, 180.0];
        let b = [0.2, 0.1];
        let ts = 1e-3;
        let x0: Vec<f64> = (0..400)
            .map(|i| 1e-3 * (i as f64 * 0.05).sin() + 2e-4 * (i as f64 * 0.31).cos())
            .collect();
        let w = hold_slopes(&x0, ts);
        let foh = ChainFoh::new(&masses, &k, &b, ts).expect("discretise");
        let mut f = Vec::new();
        foh.reaction_force(&x0, &w, &mut f);
        // RK4 with 200 sub-steps per sample.
        let mut z = [x0[0], x0[0], 0.0, 0.0];
        let deriv = |z: &[f64; 4], xa: f64, va: f64| -> [f64; 4] {
            let f0 = k[0] * (xa - z[0]) + b[0] * (va - z[2]);
            let f1 = k[1] * (z[0] - z[1]) + b[1] * (z[2] - z[3]);
            [z[2], z[3], (f0 - f1) / masses[0], f1 / masses[1]]
        };
        let sub = 200;
        let h = ts / sub as f64;
        let mut max_err = 0.0f64;
        for kk in 0..x0.len() - 2 {
            let v_bar = 0.5 * (w[kk] + w[kk + 1]);
            let want = k[0] * (x0[kk] - z[0]) + b[0] * (v_bar - z[2]);
            max_err = max_err.max((f[kk] - want).abs());
            let slope = w[kk + 1];
            for j in 0..sub {
                let t0 = j as f64 * h;
                let xa = |t: f64| x0[kk] + slope * t;
                let add = |z: &[f64; 4], d: &[f64; 4], c: f64| {
                    [
                        z[0] + c * d[0],
                        z[1] + c * d[1],
                        z[2] + c * d[2],
                        z[3] + c * d[3],
                    ]
                };
                let k1 = deriv(&z, xa(t0), slope);
                let k2 = deriv(&add(&z, &k1, 0.5 * h), xa(t0 + 0.5 * h), slope);
                let k3 = deriv(&add(&z, &k2, 0.5 * h), xa(t0 + 0.5 * h), slope);
                let k4 = deriv(&add(&z, &k3, h), xa(t0 + h), slope);
                for i in 0..4 {
                    z[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
                }
            }
        }
        assert!(max_err < 1e-9, "max error {max_err} N");
    }
}
