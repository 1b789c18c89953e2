//! The velocity and reaction-force estimates of the chosen observer on the validation log
//! (out of sample, docs/method.md §9), against references formed from the auxiliary
//! encoders and the rig's true first link (`ChainReference`: central differences for the
//! velocities, `k₀(x₀ − x₁) + b₀(v₀ − v₁)` for the reaction force, docs/method.md §1, §5):
//! the rows are gathered from the replay's samples as the demo replays the log, then judged
//! after the convergence time and drawn.

use std::path::Path;

use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_export::{chart_png, Panel, Series};
use flexlab_model::RigConfig;
use flexlab_replay::engine::{ChainReference, ReplayedSample, REFERENCE_HALF_SPAN};

use super::{rms, Samples, WIDE};
use crate::content::{relative, EstimationTruth, Figure, Section};
use crate::error::{other, Result};
use crate::text::subscript;

/// One reference sample of the validation replay: index, segment, time (s), the chain's
/// velocities v₁..vₙ from the encoders and their estimates, the reaction force from the
/// encoders, the reaction-force observer's estimate `f̂` and the state observer's
/// `k̂₀(x̂₀ − x̂₁) + b̂₀(v̂₀ − v̂₁)` (NaN without an identified first link).
pub type ReferenceRow = (u64, u64, f64, Vec<f64>, Vec<f64>, f64, f64, f64);

/// The reference rows of one replay, gathered sample by sample.
#[derive(Debug, Clone)]
pub struct EstimationRows {
    reference: ChainReference,
    /// The rig's true first link `(k₀, b₀)` the reference reaction force uses.
    link: (f64, f64),
    segment: u64,
    rows: Vec<ReferenceRow>,
}

impl EstimationRows {
    /// No rows yet, for a replay of a log of rig `cfg` (its true first link is the
    /// reference's); `identified`: the identified first link `(k̂₀, b̂₀)` the state
    /// observer's reaction force is formed with.
    pub fn new(cfg: &RigConfig, identified: Option<(f64, f64)>) -> Self {
        let link = (cfg.chain.stiffness[0], cfg.chain.damping[0]);
        Self {
            reference: ChainReference::new(cfg.n(), Some(link)).with_estimate_link(identified),
            link,
            segment: 0,
            rows: Vec::new(),
        }
    }

    /// One replayed sample; a new segment restarts the reference.
    pub fn push(&mut self, s: &ReplayedSample<'_>) {
        if s.segment != self.segment {
            self.segment = s.segment;
            self.reference.reset();
        }
        if let Some(r) = self.reference.push(
            s.frame.index,
            s.frame.time_ns,
            s.frame.position,
            s.frame.aux.as_deref(),
            s.estimate,
            s.output.reaction_force,
        ) {
            self.rows.push((
                r.index,
                self.segment,
                r.time_ns as f64 * 1e-9,
                r.velocity[1..].to_vec(),
                r.velocity_estimate[1..].to_vec(),
                r.reaction_force.unwrap_or(f64::NAN),
                r.reaction_force_estimate,
                r.reaction_force_state_observer.unwrap_or(f64::NAN),
            ));
        }
    }

    /// The rows so far.
    pub fn rows(&self) -> &[ReferenceRow] {
        &self.rows
    }
}

/// Judge the `observer`'s estimates in `rows` after `convergence` seconds from the first
/// sample, draw them into `plots`; returns the figures (section [`Section::Observers`],
/// linked relative to `out`) and the figures of merit.
pub fn estimation_figures(
    cfg: &RigConfig,
    rows: &EstimationRows,
    observer: ObserverVariant,
    convergence: f64,
    plots: &Path,
    out: &Path,
) -> Result<(Vec<Figure>, EstimationTruth)> {
    let truth = judge(cfg, rows, observer, convergence);
    let figures = vec![
        velocity_figure(cfg, rows.rows(), &truth.observer, plots, out)?,
        reaction_force_figure(rows, &truth.observer, plots, out)?,
    ];
    Ok((figures, truth))
}

/// The errors after the convergence time, per mass and of the reaction force.
fn judge(
    cfg: &RigConfig,
    rows: &EstimationRows,
    observer: ObserverVariant,
    convergence: f64,
) -> EstimationTruth {
    let (n, link) = (cfg.n(), rows.link);
    let rows = rows.rows();
    // Judged after the convergence time from the first sample of the segment.
    let t_first = rows.first().map_or(0.0, |r| r.2) - REFERENCE_HALF_SPAN as f64 * cfg.ts;
    let judged: Vec<_> = rows
        .iter()
        .filter(|r| r.2 >= t_first + convergence)
        .collect();
    // The percentages' scale: each mass's peak speed over the whole run, during the motion
    // before the convergence time included (docs/method.md §9).
    let velocity = (0..n)
        .map(|j| {
            let e = judged.iter().map(|r| 1e3 * (r.3[j] - r.4[j]));
            let max = e.clone().fold(0.0, |m: f64, x| m.max(x.abs()));
            let rms_e = rms(e);
            let peak = rows.iter().map(|r| 1e3 * r.3[j].abs()).fold(0.0, f64::max);
            (
                j + 1,
                max,
                rms_e,
                peak,
                100.0 * rms_e / peak.max(f64::MIN_POSITIVE),
            )
        })
        .collect();
    let force = |estimate: &dyn Fn(&ReferenceRow) -> f64| {
        let f_err = judged.iter().map(|r| r.5 - estimate(r));
        (!judged.is_empty() && f_err.clone().all(f64::is_finite)).then(|| {
            let rms_f = rms(judged.iter().map(|r| r.5));
            let rms_e = rms(f_err.clone());
            (
                f_err.fold(0.0, |m: f64, x| m.max(x.abs())),
                rms_e,
                rms_f,
                100.0 * rms_e / rms_f.max(f64::MIN_POSITIVE),
            )
        })
    };
    let reaction_force = force(&|r| r.6);
    let reaction_force_state_observer = force(&|r| r.7);
    EstimationTruth {
        observer: observer.to_string(),
        link,
        velocity,
        reaction_force,
        reaction_force_state_observer,
    }
}

/// The series of one column of `rows`.
fn series(rows: &[ReferenceRow], f: &dyn Fn(&ReferenceRow) -> f64) -> Samples {
    rows.iter().map(|r| (r.0, r.1, r.2, f(r))).collect()
}

/// Every mass's velocity estimate against its reference, one panel per mass.
fn velocity_figure(
    cfg: &RigConfig,
    rows: &[ReferenceRow],
    observer: &str,
    plots: &Path,
    out: &Path,
) -> Result<Figure> {
    let n = cfg.n();
    let series = |f: &dyn Fn(&ReferenceRow) -> f64| series(rows, f);
    let path = plots.join("estimation_velocity.png");
    let panels: Vec<Panel> = (0..n)
        .map(|j| {
            Panel::new(
                format!(
                    "mass {}: velocity v{s}, estimate vs reference ({observer} observer)",
                    j + 1,
                    s = subscript(j + 1)
                ),
                "time (s)",
                "velocity (mm/s)",
                vec![
                    Series::from_samples(
                        "reference (auxiliary encoder, central difference)",
                        1,
                        &series(&|r| 1e3 * r.3[j]),
                    )
                    .as_band(),
                    Series::from_samples("estimate", 0, &series(&|r| 1e3 * r.4[j])),
                ],
            )
        })
        .collect();
    chart_png(&path, (1400, 300 * n as u32 + 100), &panels).map_err(other)?;
    Ok(Figure {
        section: Section::Observers.key().into(),
        title: "Velocity estimates against the encoders".into(),
        file: relative(&path, out),
        caption: format!(
            "Every mass's velocity estimated from the motor's current and encoder only (thin \
             line) against the reference velocity from its auxiliary encoder (wide light band: \
             the central difference over ±{REFERENCE_HALF_SPAN} samples, lag-free, about \
             0.1 mm/s of quantisation noise). The rig publishes positions only: no truer \
             velocity exists in the log."
        ),
    })
}

/// The reaction-force estimate against its reference, and the error.
fn reaction_force_figure(
    rows: &EstimationRows,
    observer: &str,
    plots: &Path,
    out: &Path,
) -> Result<Figure> {
    let link = rows.link;
    let series = |f: &dyn Fn(&ReferenceRow) -> f64| series(rows.rows(), f);
    let path = plots.join("estimation_reaction_force.png");
    chart_png(
        &path,
        WIDE,
        &[
            Panel::new(
                format!("reaction force: estimate f̂ vs reference ({observer} observer)"),
                "time (s)",
                "force (N)",
                vec![
                    Series::from_samples(
                        "reference k₀(x₀ − x₁) + b₀(v₀ − v₁), encoders and the rig's k₀, b₀",
                        1,
                        &series(&|r| r.5),
                    )
                    .as_band(),
                    Series::from_samples("reaction-force estimate f̂ (§5)", 0, &series(&|r| r.6)),
                    Series::from_samples(
                        "state observer k̂₀(x̂₀ − x̂₁) + b̂₀(v̂₀ − v̂₁) (§9)",
                        3,
                        &series(&|r| r.7),
                    ),
                ],
            ),
            Panel::new(
                "reaction-force error (reference − estimate)",
                "time (s)",
                "error (mN)",
                vec![
                    Series::from_samples("RFOB f̂", 2, &series(&|r| 1e3 * (r.5 - r.6))),
                    Series::from_samples("state observer", 3, &series(&|r| 1e3 * (r.5 - r.7))),
                ],
            ),
        ],
    )
    .map_err(other)?;
    Ok(Figure {
        section: Section::Observers.key().into(),
        title: "Reaction-force estimate against the reference".into(),
        file: relative(&path, out),
        caption: format!(
            "The reaction-force observer's estimate f̂ (docs/method.md §5) against the first \
             link's force formed from the encoders with the rig's true k₀ = {:.4} N/m and \
             b₀ = {:.4} N·s/m (§1), and the force the state observer's estimate implies with the \
             identified first link, k̂₀(x̂₀ − x̂₁) + b̂₀(v̂₀ − v̂₁) (§9, judged). f̂ is by design the \
             force low-passed by the observer and the drive filter, the low-frequency force a \
             DOB-style compensation uses: most of its error is that lag at the chain's modes.",
            link.0, link.1
        ),
    })
}
