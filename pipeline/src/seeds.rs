//! The whole simulated method over many noise seeds (docs/method.md §9, "over seeds"): every
//! judged figure's mean and worst value and how often it meets its target, and for every
//! identified parameter with an uncertainty how often the truth lies within 1σ and 2σ of the
//! estimate (the coverage; a Gaussian σ that matches the observed error covers 68 % and
//! 95 %).
//!
//! Seed `s` is the rig's simulator seed set to `s`; each experiment then draws its own noise
//! from it (§1), so the runs of one seed are as independent of another's as of each other.

use flexlab_model::RigConfig;
use serde::{Deserialize, Serialize};

use crate::metrics::format_figure;
use crate::metrics::{ControlMetrics, Identified};
use crate::sim::{run_sim_with, DesignOverrides, SimError, SimReport};
use crate::targets::Check;

/// One judged figure over the seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FigureOverSeeds {
    /// The check's name (as `flexlab sim` prints it).
    pub name: String,
    /// The target, as text.
    pub target: String,
    /// Mean over the seeds.
    pub mean: f64,
    /// The worst value: the largest for an upper bound, the smallest for a lower bound
    /// (`≥`), either way the one nearest to failing.
    pub worst: f64,
    /// Seeds on which the figure met its target.
    pub passed: usize,
}

/// One identified parameter over the seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CoverageOverSeeds {
    /// The parameter.
    pub name: String,
    /// Mean relative error (%).
    pub mean_error_pct: f64,
    /// Largest |relative error| (%).
    pub worst_error_pct: f64,
    /// Mean reported σ relative to the truth (%).
    pub mean_sigma_pct: f64,
    /// RMS of the error over the seeds divided by the RMS of the reported σ: 1 when σ
    /// matches the observed error, above 1 when σ understates it.
    pub error_over_sigma: f64,
    /// Fraction of seeds with |estimate − truth| ≤ σ.
    pub within_1_sigma: f64,
    /// Fraction of seeds with |estimate − truth| ≤ 2σ.
    pub within_2_sigma: f64,
}

/// `flexlab sim --seeds N`: the method on seeds `first..first + count`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedStudy {
    /// Rig name.
    pub rig: String,
    /// The seeds run.
    pub seeds: Vec<u64>,
    /// Every judged figure.
    pub figures: Vec<FigureOverSeeds>,
    /// Every identified parameter with an uncertainty.
    pub coverage: Vec<CoverageOverSeeds>,
    /// Every control law run, side by side (context: the targets are in `figures`).
    #[serde(default)]
    pub laws: Vec<LawOverSeeds>,
    /// The LQR's advantage over the best baseline on each seed: that baseline's residual
    /// vibration over the LQR's (context, no target: whatever its size), with its name.
    #[serde(default)]
    pub advantage: Vec<(String, f64)>,
}

/// One control law over the seeds: its figures' mean and worst (context, docs/method.md
/// §9): settling, overshoot, offset, vibration about the mean, peak current, saturation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LawOverSeeds {
    /// The law, named as its session is (`lqr`, `pid`, `pid-zv`, …).
    pub law: String,
    /// Seeds on which the last mass settled (2 % band) within the run.
    pub settled: usize,
    /// Mean and worst (largest) settling time over the seeds that settled (s).
    pub settling_time: (f64, f64),
    /// Mean and worst overshoot (%).
    pub overshoot_pct: (f64, f64),
    /// Mean and worst |mean offset| over the last second (m).
    pub offset: (f64, f64),
    /// Mean and worst vibration RMS about the mean over the last second (m).
    pub vibration_rms: (f64, f64),
    /// Mean and worst peak current (A).
    pub peak_current: (f64, f64),
    /// Saturated samples, worst seed.
    pub saturated_worst: usize,
    /// Seeds on which this law's vibration was below the tuned PID's (a shaped PID's
    /// claim; `None` for the PID itself and the LQR).
    pub below_pid: Option<usize>,
}

/// Mean and largest of `v` (`(NaN, NaN)` when empty).
fn mean_max(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    (
        v.iter().sum::<f64>() / v.len() as f64,
        v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    )
}

/// One law's figures over its runs (one per seed).
fn law_over(name: &str, runs: &[ControlMetrics], below_pid: Option<usize>) -> LawOverSeeds {
    let settled: Vec<f64> = runs.iter().filter_map(|m| m.settling_time).collect();
    let pick =
        |f: &dyn Fn(&ControlMetrics) -> f64| mean_max(&runs.iter().map(f).collect::<Vec<_>>());
    LawOverSeeds {
        law: name.to_string(),
        settled: settled.len(),
        settling_time: mean_max(&settled),
        overshoot_pct: pick(&|m| m.overshoot_pct),
        offset: pick(&|m| m.residual_mean.abs()),
        vibration_rms: pick(&|m| m.vibration_rms),
        peak_current: pick(&|m| m.peak_current),
        saturated_worst: runs.iter().map(|m| m.saturated_samples).max().unwrap_or(0),
        below_pid,
    }
}

/// The control laws of `reports` side by side.
fn laws(reports: &[SimReport]) -> Vec<LawOverSeeds> {
    let Some(first) = reports.first() else {
        return Vec::new();
    };
    let names: Vec<&str> = std::iter::once("lqr")
        .chain(first.control.baselines().iter().map(|(n, _)| *n))
        .collect();
    names
        .iter()
        .map(|&name| {
            let of = |r: &'_ SimReport| -> Option<ControlMetrics> {
                if name == "lqr" {
                    return Some(r.control.lqr.clone());
                }
                r.control
                    .baselines()
                    .into_iter()
                    .find(|(n, _)| *n == name)
                    .map(|(_, m)| m.clone())
            };
            let runs: Vec<_> = reports.iter().filter_map(of).collect();
            let below_pid = (name != "lqr" && name != "pid").then(|| {
                reports
                    .iter()
                    .filter(|r| {
                        of(r).is_some_and(|m| m.vibration_rms < r.control.pid.vibration_rms)
                    })
                    .count()
            });
            law_over(name, &runs, below_pid)
        })
        .collect()
}

/// The identified parameters with a reported σ, in a fixed order.
fn with_sigma(r: &SimReport) -> Vec<&Identified> {
    r.actuator
        .two_runs
        .iter()
        .chain(r.chain.fit.iter().flat_map(|l| [&l.stiffness, &l.damping]))
        .filter(|p| p.sigma > 0.0 && p.truth != 0.0)
        .collect()
}

/// `cfg` with its simulator seed set to `seed` (seed `s` of a study; unchanged for a
/// configuration without a simulator section).
pub fn seeded(cfg: &RigConfig, seed: u64) -> RigConfig {
    let mut c = cfg.clone();
    if let Some(sim) = c.simulator.as_mut() {
        sim.seed = seed;
    }
    c
}

/// Run [`crate::sim::run`] on `cfg` with each seed of `seeds` (the rig must simulate).
pub fn over_seeds(cfg: &RigConfig, seeds: &[u64]) -> Result<SeedStudy, SimError> {
    over_seeds_with(cfg, seeds, &DesignOverrides::default())
}

/// [`over_seeds`] with design choices overridden (a study of variants).
pub fn over_seeds_with(
    cfg: &RigConfig,
    seeds: &[u64],
    overrides: &DesignOverrides,
) -> Result<SeedStudy, SimError> {
    let mut reports = Vec::with_capacity(seeds.len());
    for &s in seeds {
        reports.push(run_sim_with(&seeded(cfg, s), overrides)?);
    }
    Ok(summarise(&cfg.name, seeds, &reports))
}

/// The study of `reports` (one per seed, same rig).
pub fn summarise(rig: &str, seeds: &[u64], reports: &[SimReport]) -> SeedStudy {
    let checks: Vec<&[Check]> = reports.iter().map(|r| r.checks.as_slice()).collect();
    let identified: Vec<Vec<&Identified>> = reports.iter().map(with_sigma).collect();
    SeedStudy {
        rig: rig.to_string(),
        seeds: seeds.to_vec(),
        figures: figures_over(&checks),
        coverage: coverage(&identified),
        laws: laws(reports),
        advantage: reports
            .iter()
            .filter_map(|r| r.control.best_baseline.clone())
            .collect(),
    }
}

/// [`over_seeds`] on a rigid axis (no chain masses, docs/method.md §10): its own method on
/// each seed ([`crate::rigid::run_rigid`]), every judged figure, the actuator's coverage,
/// and the LQR as the one law.
pub fn over_seeds_rigid(cfg: &RigConfig, seeds: &[u64]) -> Result<SeedStudy, SimError> {
    let mut reports = Vec::with_capacity(seeds.len());
    for &s in seeds {
        reports.push(crate::rigid::run_rigid(&seeded(cfg, s))?);
    }
    let checks: Vec<&[Check]> = reports.iter().map(|r| r.checks.as_slice()).collect();
    let identified: Vec<Vec<&Identified>> = reports
        .iter()
        .map(|r| {
            r.actuator
                .two_runs
                .iter()
                .filter(|p| p.sigma > 0.0 && p.truth != 0.0)
                .collect()
        })
        .collect();
    let lqr: Vec<ControlMetrics> = reports.iter().map(|r| r.lqr.clone()).collect();
    Ok(SeedStudy {
        rig: cfg.name.clone(),
        seeds: seeds.to_vec(),
        figures: figures_over(&checks),
        coverage: coverage(&identified),
        laws: vec![law_over("lqr", &lqr, None)],
        advantage: Vec::new(),
    })
}

/// Every judged figure over the seeds' `checks` (the first seed's order).
pub(crate) fn figures_over(checks: &[&[Check]]) -> Vec<FigureOverSeeds> {
    let Some(first) = checks.first() else {
        return Vec::new();
    };
    first
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let values: Vec<(f64, bool)> = checks
                .iter()
                .filter_map(|r| r.get(i).filter(|x| x.name == c.name))
                .map(|x| (x.value, x.pass))
                .collect();
            let lower_bound = c.target.trim_start().starts_with('≥');
            let worst = values.iter().map(|v| v.0).fold(
                if lower_bound {
                    f64::INFINITY
                } else {
                    f64::NEG_INFINITY
                },
                |w, v| if lower_bound { w.min(v) } else { w.max(v) },
            );
            FigureOverSeeds {
                name: c.name.clone(),
                target: c.target.clone(),
                mean: values.iter().map(|v| v.0).sum::<f64>() / values.len().max(1) as f64,
                worst,
                passed: values.iter().filter(|v| v.1).count(),
            }
        })
        .collect()
}

/// The coverage of every identified parameter over the seeds (the first seed's order).
fn coverage(per_report: &[Vec<&Identified>]) -> Vec<CoverageOverSeeds> {
    let Some(first) = per_report.first() else {
        return Vec::new();
    };
    first
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let all: Vec<&Identified> = per_report
                .iter()
                .filter_map(|ps| ps.get(i).copied().filter(|q| q.name == p.name))
                .collect();
            let k = all.len().max(1) as f64;
            let err = |q: &Identified| q.value - q.truth;
            let within =
                |m: f64| all.iter().filter(|q| err(q).abs() <= m * q.sigma).count() as f64 / k;
            let rms_err = (all.iter().map(|q| err(q).powi(2)).sum::<f64>() / k).sqrt();
            let rms_sigma = (all.iter().map(|q| q.sigma.powi(2)).sum::<f64>() / k).sqrt();
            CoverageOverSeeds {
                name: p.name.clone(),
                mean_error_pct: all.iter().map(|q| q.error_pct).sum::<f64>() / k,
                worst_error_pct: all.iter().map(|q| q.error_pct.abs()).fold(0.0, f64::max),
                mean_sigma_pct: all
                    .iter()
                    .map(|q| 100.0 * q.sigma / q.truth.abs())
                    .sum::<f64>()
                    / k,
                error_over_sigma: rms_err / rms_sigma.max(f64::MIN_POSITIVE),
                within_1_sigma: within(1.0),
                within_2_sigma: within(2.0),
            }
        })
        .collect()
}

impl SeedStudy {
    /// The study as a Markdown section (what `docs/seeds.md` holds).
    pub fn markdown(&self) -> String {
        use std::fmt::Write;
        let mut o = String::new();
        let (a, b) = (
            self.seeds.first().copied().unwrap_or(0),
            self.seeds.last().copied().unwrap_or(0),
        );
        let _ = writeln!(
            o,
            "## Rig `{}`, seeds {a}–{b} ({} runs of `flexlab sim`)\n",
            self.rig,
            self.seeds.len()
        );
        let _ = writeln!(o, "| figure | target | mean | worst | met |");
        let _ = writeln!(o, "|---|---|---:|---:|---:|");
        for f in &self.figures {
            let _ = writeln!(
                o,
                "| {} | {} | {} | {} | {}/{} |",
                f.name.replace('|', "\\|"),
                f.target,
                format_figure(f.mean),
                format_figure(f.worst),
                f.passed,
                self.seeds.len()
            );
        }
        self.laws_markdown(&mut o);
        let _ = writeln!(
            o,
            "\n| parameter | mean error % | worst \\|error\\| % | mean σ % | RMS error / RMS σ | within 1σ | within 2σ |"
        );
        let _ = writeln!(o, "|---|---:|---:|---:|---:|---:|---:|");
        for c in &self.coverage {
            let _ = writeln!(
                o,
                "| {} | {:+.4} | {:.4} | {:.4} | {:.2} | {:.0} % | {:.0} % |",
                c.name,
                c.mean_error_pct,
                c.worst_error_pct,
                c.mean_sigma_pct,
                c.error_over_sigma,
                100.0 * c.within_1_sigma,
                100.0 * c.within_2_sigma
            );
        }
        o
    }

    /// The laws side by side, and the LQR's advantage (context).
    fn laws_markdown(&self, o: &mut String) {
        use std::fmt::Write;
        if self.laws.is_empty() {
            return;
        }
        let n = self.seeds.len();
        let _ = writeln!(
            o,
            "\nEvery law, last mass, 5 s runs, last second (context; mean / worst over the \
             seeds, the settling time over those that settled):\n"
        );
        let _ = writeln!(
            o,
            "| law | settled | settling s | overshoot % | \\|offset\\| µm | vibration RMS µm | \
             peak A | saturated (worst) | vibration below the PID's |"
        );
        let _ = writeln!(o, "|---|---:|---:|---:|---:|---:|---:|---:|---:|");
        let pair = |(m, w): (f64, f64), scale: f64, digits: usize| {
            if m.is_nan() {
                "—".to_string()
            } else {
                format!("{:.digits$} / {:.digits$}", m * scale, w * scale)
            }
        };
        for l in &self.laws {
            let _ = writeln!(
                o,
                "| {} | {}/{n} | {} | {} | {} | {} | {} | {} | {} |",
                l.law,
                l.settled,
                pair(l.settling_time, 1.0, 3),
                pair(l.overshoot_pct, 1.0, 2),
                pair(l.offset, 1e6, 3),
                pair(l.vibration_rms, 1e6, 3),
                pair(l.peak_current, 1.0, 3),
                l.saturated_worst,
                l.below_pid.map_or("—".to_string(), |k| format!("{k}/{n}")),
            );
        }
        if !self.advantage.is_empty() {
            let ratios: Vec<f64> = self.advantage.iter().map(|a| a.1).collect();
            let (mean, _) = mean_max(&ratios);
            let least = ratios.iter().copied().fold(f64::INFINITY, f64::min);
            let most = ratios.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let mut best: Vec<&str> = self.advantage.iter().map(|a| a.0.as_str()).collect();
            best.sort_unstable();
            best.dedup();
            let counts: Vec<String> = best
                .iter()
                .map(|b| {
                    let k = self.advantage.iter().filter(|a| a.0 == *b).count();
                    format!("{b} on {k}")
                })
                .collect();
            let _ = writeln!(
                o,
                "\nThe LQR's advantage over the best baseline (its vibration RMS over the LQR's; \
                 context, no target): mean {mean:.2}, from {least:.2} to {most:.2}; the best \
                 baseline was {}.",
                counts.join(", ")
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Coverage counted against a hand computation on made-up reports: two seeds, the
    /// truth within 1σ on one and within 2σ on the other.
    #[test]
    fn coverage_counts_the_seeds_within_one_and_two_sigma() {
        let cfg = RigConfig::lab();
        let base = crate::sim::run(&cfg).expect("sim");
        let mut a = base.clone();
        let mut b = base.clone();
        for (r, k) in [(&mut a, 0.5), (&mut b, 1.5)] {
            let p = &mut r.actuator.two_runs[0];
            p.sigma = 0.01 * p.truth.abs();
            p.value = p.truth + k * p.sigma;
            p.error_pct = 100.0 * (p.value - p.truth) / p.truth;
        }
        let s = summarise("lab", &[1, 2], &[a, b]);
        let c = &s.coverage[0];
        assert_eq!(c.name, base.actuator.two_runs[0].name);
        assert_eq!((c.within_1_sigma, c.within_2_sigma), (0.5, 1.0));
        // RMS error (√((0.5² + 1.5²)/2) σ) over RMS σ.
        assert!((c.error_over_sigma - (1.25f64).sqrt()).abs() < 1e-9);
        // Every figure counted on both seeds, and an upper bound's worst is its largest.
        assert!(s.figures.iter().all(|f| f.passed <= 2));
        let f = &s.figures[0];
        assert!(f.worst >= f.mean - 1e-12 || f.target.starts_with('≥'));
    }
}
