//! Excitation signals for the identification and validation experiments
//! (docs/method.md §4, §6).
//!
//! [`Multisine`]: `u(t) = A·Σ_j sin(2π·f_j·t + φ_j) / peak`, with Schroeder phases
//! `φ_j = −π·j·(j+1)/N` for a low crest factor, scaled so its peak over one period is `A`.

use serde::{Deserialize, Serialize};

/// A sum of sines with Schroeder phases on a frequency grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Multisine {
    /// Frequencies (Hz).
    pub frequencies: Vec<f64>,
    /// Phases (rad).
    pub phases: Vec<f64>,
    /// Per-component amplitude after normalisation.
    pub component_amplitude: f64,
}

impl Multisine {
    /// `count` frequencies evenly spaced from `f_lo` to `f_hi` (Hz); `peak` is the largest
    /// value reached over the first `horizon` seconds (sampled at 1 kHz to normalise).
    pub fn new(f_lo: f64, f_hi: f64, count: usize, peak: f64, horizon: f64) -> Self {
        let count = count.max(1);
        let frequencies: Vec<f64> = (0..count)
            .map(|j| {
                if count == 1 {
                    f_lo
                } else {
                    f_lo + (f_hi - f_lo) * j as f64 / (count - 1) as f64
                }
            })
            .collect();
        let phases: Vec<f64> = (0..count)
            .map(|j| -std::f64::consts::PI * (j * (j + 1)) as f64 / count as f64)
            .collect();
        let mut ms = Self {
            frequencies,
            phases,
            component_amplitude: 1.0,
        };
        let samples = (horizon * 1000.0).ceil().max(1.0) as usize;
        let max = (0..samples)
            .map(|k| ms.value(k as f64 * 1e-3).abs())
            .fold(0.0, f64::max);
        ms.component_amplitude = if max > 0.0 { peak / max } else { 0.0 };
        ms
    }

    /// The signal at time `t` (s).
    #[inline]
    pub fn value(&self, t: f64) -> f64 {
        let mut s = 0.0;
        for (f, p) in self.frequencies.iter().zip(&self.phases) {
            s += (2.0 * std::f64::consts::PI * f * t + p).sin();
        }
        self.component_amplitude * s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn peak_is_normalised_and_spectrum_is_on_the_grid() {
        let ms = Multisine::new(1.0, 14.0, 14, 0.4, 10.0);
        let max = (0..10_000)
            .map(|k| ms.value(k as f64 * 1e-3).abs())
            .fold(0.0, f64::max);
        assert!((max - 0.4).abs() < 1e-12);
        // Correlate with the 5 Hz component: half the component amplitude times the cos of
        // its phase difference; with a 1 s period every grid line is orthogonal.
        let j = 4;
        let (mut c, mut s) = (0.0, 0.0);
        for k in 0..1000 {
            let t = k as f64 * 1e-3;
            let w = 2.0 * std::f64::consts::PI * ms.frequencies[j] * t;
            c += ms.value(t) * w.sin() / 1000.0;
            s += ms.value(t) * w.cos() / 1000.0;
        }
        let amp = 2.0 * (c * c + s * s).sqrt();
        assert!((amp - ms.component_amplitude).abs() < 1e-9, "{amp}");
    }
}
