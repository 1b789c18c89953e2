//! Zero-phase low-pass for offline comparison and regression (docs/method.md §6, §4.1): a
//! second-order Butterworth section run forward then backward.
//!
//! Bilinear transform with pre-warping, `K = tan(π·f_c·Ts)`, `q = 1 + √2·K + K²`:
//!
//! ```text
//! H(z) = (b0 + b1·z⁻¹ + b2·z⁻²) / (1 + a1·z⁻¹ + a2·z⁻²)
//! b0 = b2 = K²/q,  b1 = 2·b0,  a1 = 2(K² − 1)/q,  a2 = (1 − √2·K + K²)/q
//! ```
//!
//! Forward–backward gives `|H|²` with zero phase (−6 dB at `f_c`, 4th-order roll-off).
//! Each pass starts in the steady state of its first input sample, so a signal that
//! starts (or ends) at a constant level has no start-up transient. The filter is linear,
//! so filtering a difference equals the difference of the filtered signals: applying it
//! to `measured − model` is the same as applying it to both sides.

/// Coefficients of the section.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Butter2 {
    b0: f64,
    b1: f64,
    b2: f64,
    a1: f64,
    a2: f64,
}

impl Butter2 {
    /// Low-pass with corner `f_c` (Hz) at period `ts`; the caller checks
    /// `0 < f_c < 1/(2·ts)`.
    pub(crate) fn new(f_c: f64, ts: f64) -> Self {
        let k = (std::f64::consts::PI * f_c * ts).tan();
        let r2 = std::f64::consts::SQRT_2;
        let q = 1.0 + r2 * k + k * k;
        let b0 = k * k / q;
        Self {
            b0,
            b1: 2.0 * b0,
            b2: b0,
            a1: 2.0 * (k * k - 1.0) / q,
            a2: (1.0 - r2 * k + k * k) / q,
        }
    }

    /// One pass (transposed direct form II) in place, from the steady state of `x[0]`.
    fn pass<'a>(&self, x: impl Iterator<Item = &'a mut f64>) {
        let mut primed = false;
        let (mut s1, mut s2) = (0.0, 0.0);
        for v in x {
            let u = *v;
            if !primed {
                s2 = (self.b2 - self.a2) * u;
                s1 = (self.b1 - self.a1) * u + s2;
                primed = true;
            }
            let y = self.b0 * u + s1;
            s1 = self.b1 * u - self.a1 * y + s2;
            s2 = self.b2 * u - self.a2 * y;
            *v = y;
        }
    }

    /// Forward then backward, in place.
    pub(crate) fn filtfilt(&self, x: &mut [f64]) {
        self.pass(x.iter_mut());
        self.pass(x.iter_mut().rev());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passes_dc_and_has_zero_phase_and_minus_six_db_at_the_corner() {
        let ts = 1e-3;
        let f = Butter2::new(35.0, ts);
        let mut c = vec![0.7; 200];
        f.filtfilt(&mut c);
        assert!(c.iter().all(|v| (v - 0.7).abs() < 1e-12));
        for (freq, gain) in [(5.0, 1.0), (35.0, 0.5)] {
            let n = 8000;
            let mut s: Vec<f64> = (0..n)
                .map(|k| (2.0 * std::f64::consts::PI * freq * k as f64 * ts).sin())
                .collect();
            let orig = s.clone();
            f.filtfilt(&mut s);
            // Projection on sin and cos in the middle (away from the edges).
            let (mut ps, mut pc, mut e) = (0.0, 0.0, 0.0);
            for k in 2000..6000 {
                let th = 2.0 * std::f64::consts::PI * freq * k as f64 * ts;
                ps += s[k] * th.sin();
                pc += s[k] * th.cos();
                e += orig[k] * orig[k];
            }
            assert!((ps / e - gain).abs() < 2e-3, "{freq} Hz gain {}", ps / e);
            assert!((pc / e).abs() < 2e-3, "{freq} Hz phase term {}", pc / e);
        }
    }
}
