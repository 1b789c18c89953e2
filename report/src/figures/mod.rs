//! The report's own plots (PNG, drawn with `flexlab-export`'s charts) and the figures that
//! list them: the identification fits ([`identification`]), the velocity and reaction-force
//! estimates on the validation log ([`estimation`]) and the closed-loop responses
//! ([`control`]). Each is drawn from what the demo's steps returned — the identification,
//! the runs it read, the replay's samples — or, for the closed-loop responses, read from the
//! sessions the demo names by path. Ground truth is the wide light band under each estimate;
//! lines break at gaps in the data.

use std::path::Path;

use crate::content::{relative, Figure, Section};

pub mod control;
pub mod estimation;
pub mod identification;

pub use control::{control_figures, ControlLogs};
pub use estimation::{estimation_figures, EstimationRows, ReferenceRow};
pub use identification::{identification_figures, IdentificationInputs};

/// The size of a two-panel plot (px).
pub(crate) const WIDE: (u32, u32) = (1400, 900);

/// Samples `(index, segment, t, value)` of a session (the logs hold one run: segment 1).
pub(crate) type Samples = Vec<(u64, u64, f64, f64)>;

/// Samples at sample indexes `k` (time `k·ts`) of a run's one segment.
pub(crate) fn line(ts: f64, v: &[(usize, f64)]) -> Samples {
    v.iter()
        .map(|&(k, y)| (k as u64, 1, k as f64 * ts, y))
        .collect()
}

/// `samples` with the value mapped.
pub(crate) fn scaled(samples: &Samples, f: impl Fn(f64) -> f64) -> Samples {
    samples
        .iter()
        .map(|&(i, s, t, v)| (i, s, t, f(v)))
        .collect()
}

/// The root mean square of `v` (0 for none).
pub(crate) fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (mut n, mut sum) = (0usize, 0.0);
    for x in v {
        n += 1;
        sum += x * x;
    }
    if n == 0 {
        0.0
    } else {
        (sum / n as f64).sqrt()
    }
}

/// The upper envelope of |v| over a centred window of `half` samples either side, floored
/// at `floor` (for a log axis).
pub(crate) fn envelope(samples: &Samples, half: usize, floor: f64) -> Samples {
    let n = samples.len();
    (0..n)
        .map(|i| {
            let lo = i.saturating_sub(half);
            let hi = (i + half + 1).min(n);
            let m = samples[lo..hi]
                .iter()
                .map(|p| p.3.abs())
                .fold(0.0, f64::max);
            let (k, s, t, _) = samples[i];
            (k, s, t, m.max(floor))
        })
        .collect()
}

/// The figure of the plot at `path` (linked relative to the output folder `out`).
pub(crate) fn figure(
    section: Section,
    title: &str,
    path: &Path,
    out: &Path,
    caption: String,
) -> Figure {
    Figure {
        section: section.key().to_string(),
        title: title.to_string(),
        file: relative(path, out),
        caption,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_envelope_bounds_the_values_and_respects_the_floor() {
        let s: Samples = (0..100u64)
            .map(|k| (k, 1, k as f64, (k as f64 * 0.3).sin() * 5.0))
            .collect();
        let e = envelope(&s, 5, 0.5);
        for (a, b) in s.iter().zip(&e) {
            assert!(b.3 >= a.3.abs() && b.3 >= 0.5);
        }
    }
}
