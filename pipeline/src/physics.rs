//! `flexlab sim --physics-study`: how far the method degrades on a rig with physics its
//! model does not have (docs/method.md §1, "Physics the model does not have"; docs/physics.md
//! is this study's output).
//!
//! For the baseline rig and for each `[physics]` option at stated levels ([`levels`]), the
//! whole of `flexlab sim` ([`crate::sim::run`]) runs on each seed, and every judged figure
//! is summarised over the seeds ([`crate::seeds::summarise`]): its mean, its worst value and
//! how often it met the existing target. Two changes to the figures make the levels
//! comparable: the online observer's figures are named for their role ("the online
//! variant") rather than the variant the tuning chose on that seed, and the worst max
//! error of every observer variant on the validation run is added (the same target).
//! A run that fails (the identification refuses its data, say) is counted as missing every
//! target on that seed and its error is listed.

use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_model::{PhysicsConfig, RigConfig};
use serde::{Deserialize, Serialize};

use crate::metrics::format_figure;
use crate::rigid::run_rigid;
use crate::seeds::{figures_over, seeded, FigureOverSeeds};
use crate::sim::{run, SimReport};
use crate::targets::TARGETS;

/// One rig variant of the study: a `[physics]` table (none for the baseline).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Level {
    /// The level as a reader sees it (`F_s = F_c at v_s = 5 mm/s`).
    pub label: String,
    /// The table (`None`: the rig without one, the baseline).
    pub physics: Option<PhysicsConfig>,
}

/// One option and its levels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OptionLevels {
    /// The option (`Stribeck friction`).
    pub option: String,
    /// Its equation and what the study's levels mean physically.
    pub about: String,
    /// Its levels, mildest first.
    pub levels: Vec<Level>,
}

/// The levels of the study on `cfg` (docs/physics.md states them):
///
/// * Stribeck friction: `F_s = F_c` and `3·F_c` above the rig's Coulomb level `F_c`, at
///   `v_s = 5 mm/s` (five times the rig's Coulomb smoothing velocity on the presets);
/// * current loop: bandwidth `2π·500` rad/s (a typical drive's), `2π·100` rad/s (a slow
///   one) and `2π·30` rad/s (where it starts to cost), on the presets' 1 kHz sampling;
/// * transport delay of the command: 1, 3 and 8 samples;
/// * hardening links: `h = 1e2` and `1e3` 1/m² (the spring 1 % and 10 % stiffer at 10 mm:
///   the `excite` and `validate` runs deflect the `lab` links by up to about 9 mm);
/// * compliant motor mount: a stator of 4× the true mover mass on a mount of 80 Hz and
///   25 Hz (`√(k_s/m_s)/2π`), 2 % damping (`b_s = 2·0.02·√(k_s·m_s)`).
pub fn levels(cfg: &RigConfig) -> Vec<OptionLevels> {
    let coulomb = cfg.simulator.as_ref().map_or(0.0, |s| s.truth.coulomb);
    let two_pi = 2.0 * std::f64::consts::PI;
    let stribeck = |factor: f64| Level {
        label: format!(
            "F_s = {factor}·F_c = {} N at v_s = 5 mm/s",
            format_figure(factor * coulomb)
        ),
        physics: Some(PhysicsConfig {
            stribeck_force: Some(factor * coulomb),
            stribeck_velocity: Some(5e-3),
            ..PhysicsConfig::default()
        }),
    };
    let bandwidth = |hz: f64| Level {
        label: format!("ω = 2π·{hz} rad/s"),
        physics: Some(PhysicsConfig {
            current_bandwidth: Some(two_pi * hz),
            ..PhysicsConfig::default()
        }),
    };
    let delay = |d: u64| Level {
        label: format!(
            "{d} sample{} ({} ms)",
            if d == 1 { "" } else { "s" },
            format_figure(1e3 * d as f64 * cfg.ts)
        ),
        physics: Some(PhysicsConfig {
            delay_samples: Some(d),
            ..PhysicsConfig::default()
        }),
    };
    let hardening = |h: f64| Level {
        label: format!(
            "h = {h:e} 1/m² (+{} % at 10 mm)",
            format_figure(100.0 * h * 1e-4)
        ),
        physics: Some(PhysicsConfig {
            spring_hardening: Some(h),
            ..PhysicsConfig::default()
        }),
    };
    let mount_mass = 4.0 * cfg.true_mass();
    let mount = |hz: f64| {
        let k = mount_mass * (two_pi * hz).powi(2);
        let b = 2.0 * 0.02 * (k * mount_mass).sqrt();
        Level {
            label: format!(
                "m_s = {} kg, {hz} Hz (k_s = {} N/m, b_s = {} N·s/m)",
                format_figure(mount_mass),
                format_figure(k),
                format_figure(b)
            ),
            physics: Some(PhysicsConfig {
                mount_mass: Some(mount_mass),
                mount_stiffness: Some(k),
                mount_damping: Some(b),
                ..PhysicsConfig::default()
            }),
        }
    };
    vec![
        OptionLevels {
            option: "Stribeck friction".into(),
            about: "f_fric = (F_c + F_s·exp(−(v/v_s)²))·tanh(v/v_c) + b_v·v".into(),
            levels: vec![stribeck(1.0), stribeck(3.0)],
        },
        OptionLevels {
            option: "Current loop of finite bandwidth".into(),
            about: "di/dt = ω·(i_cmd − i); the sensor reads the actual current's interval \
                    mean"
                .into(),
            levels: vec![bandwidth(500.0), bandwidth(100.0), bandwidth(30.0)],
        },
        OptionLevels {
            option: "Transport delay of the command".into(),
            about: "the command sent after sample k is applied over [t_{k+d}, t_{k+d+1})".into(),
            levels: vec![delay(1), delay(3), delay(8)],
        },
        OptionLevels {
            // A rigid axis has no link: this option has no level there.
            option: "Hardening springs".into(),
            about: "every link's spring force k_j·δ·(1 + h·δ²)".into(),
            levels: vec![hardening(1e2), hardening(1e3)],
        },
        OptionLevels {
            option: "Compliant motor mount".into(),
            about: "the stator a mass on a spring and damper to ground, the motor force \
                    between mover and stator, the actuator encoder reading x0 − x_s"
                .into(),
            levels: vec![mount(80.0), mount(25.0)],
        },
    ]
    .into_iter()
    .filter(|o| !(cfg.chain.is_empty() && o.option == "Hardening springs"))
    .collect()
}

/// One level's figures over the seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LevelResult {
    /// The level.
    pub level: Level,
    /// Every judged figure (the checks of `flexlab sim`, normalised: module docs).
    pub figures: Vec<FigureOverSeeds>,
    /// The observer variant used online on each seed that ran.
    pub online_variants: Vec<String>,
    /// `seed: error` for each seed whose run failed.
    pub failures: Vec<String>,
}

/// One option: the baseline and its levels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OptionResult {
    /// The option.
    pub option: String,
    /// Its equation.
    pub about: String,
    /// Its levels' results.
    pub levels: Vec<LevelResult>,
}

/// The whole study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhysicsStudy {
    /// Rig name.
    pub rig: String,
    /// The seeds run.
    pub seeds: Vec<u64>,
    /// The rig without a `[physics]` table.
    pub baseline: LevelResult,
    /// Each option.
    pub options: Vec<OptionResult>,
}

/// The name the online observer's figures carry in the study (the chosen variant's name
/// replaced by the role).
const ONLINE: &str = "online variant";

/// `r`'s checks, normalised for the study: the online observer's named by role, and the
/// worst max error of every variant on the validation run added (against the online one's
/// target, [`Targets::observer_max_error_pct`](crate::targets::Targets::observer_max_error_pct)).
fn study_checks(r: &SimReport) -> SimReport {
    let mut out = r.clone();
    let best = format!("({})", r.best_observer);
    for c in &mut out.checks {
        if c.name.starts_with("observer ") {
            c.name = c.name.replacen(&best, &format!("({ONLINE})"), 1);
        }
    }
    for v in ObserverVariant::ALL {
        if let Some(o) = r.observers.iter().find(|o| o.variant == v) {
            out.checks.push(TARGETS.observer_max_error_pct.judge(
                format!(
                    "observer ({v}) worst max |x_j − x̂_j| % of step, on {}",
                    o.judged_on
                ),
                o.errors.worst_max_pct(),
            ));
        }
    }
    out
}

/// Run the method on `cfg` with `physics` on each seed.
fn run_level(cfg: &RigConfig, level: &Level, seeds: &[u64]) -> LevelResult {
    let mut reports = Vec::with_capacity(seeds.len());
    let mut online = Vec::with_capacity(seeds.len());
    let mut failures = Vec::new();
    for &s in seeds {
        let mut c = seeded(cfg, s);
        if let Some(sim) = c.simulator.as_mut() {
            sim.physics = level.physics.clone();
        }
        // A rigid axis runs its own method (docs/method.md §10): the actuator and the LQR of
        // the mover, with the encoder observer.
        let result = c
            .validate(&c.name)
            .map_err(|e| e.to_string())
            .and_then(|()| {
                if c.chain.is_empty() {
                    run_rigid(&c)
                        .map(|r| (r.checks, r.observer.to_string()))
                        .map_err(|e| e.to_string())
                } else {
                    run(&c)
                        .map(|r| {
                            let r = study_checks(&r);
                            (r.checks, r.best_observer.to_string())
                        })
                        .map_err(|e| e.to_string())
                }
            });
        match result {
            Ok((checks, variant)) => {
                reports.push(checks);
                online.push(variant);
            }
            Err(e) => failures.push(format!("seed {s}: {e}")),
        }
    }
    // A seed whose run failed is absent from mean and worst, and counts as a miss of every
    // figure: the pass counts are out of all the seeds.
    let checks: Vec<&[crate::targets::Check]> = reports.iter().map(Vec::as_slice).collect();
    let figures = figures_over(&checks);
    LevelResult {
        level: level.clone(),
        online_variants: online,
        figures,
        failures,
    }
}

/// Run the study on `cfg` (a simulated rig, its own `[physics]` table ignored: the baseline
/// is the rig without one) over `seeds`; `progress` is told each level as it starts.
pub fn physics_study(
    cfg: &RigConfig,
    seeds: &[u64],
    mut progress: impl FnMut(&str, &str),
) -> PhysicsStudy {
    let baseline_level = Level {
        label: "baseline (no [physics])".into(),
        physics: None,
    };
    progress("baseline", &baseline_level.label);
    let baseline = run_level(cfg, &baseline_level, seeds);
    let options = levels(cfg)
        .into_iter()
        .map(|o| OptionResult {
            levels: o
                .levels
                .iter()
                .map(|l| {
                    progress(&o.option, &l.label);
                    run_level(cfg, l, seeds)
                })
                .collect(),
            option: o.option,
            about: o.about,
        })
        .collect();
    PhysicsStudy {
        rig: cfg.name.clone(),
        seeds: seeds.to_vec(),
        baseline,
        options,
    }
}

impl LevelResult {
    /// The figure named `name`, if every seed ran it.
    fn figure(&self, name: &str) -> Option<&FigureOverSeeds> {
        self.figures.iter().find(|f| f.name == name)
    }
}

impl PhysicsStudy {
    /// The figures that any level misses on some seed, per level: `(level, [figure])`.
    pub fn misses(&self) -> Vec<(String, Vec<String>)> {
        let n = self.seeds.len();
        let mut out = Vec::new();
        for (option, l) in std::iter::once((None, &self.baseline)).chain(
            self.options
                .iter()
                .flat_map(|o| o.levels.iter().map(move |l| (Some(o.option.as_str()), l))),
        ) {
            let mut missed: Vec<String> = l
                .figures
                .iter()
                .filter(|f| f.passed < n)
                .map(|f| format!("{} ({}/{n})", f.name, f.passed))
                .collect();
            if !l.failures.is_empty() {
                missed.push(format!("{} run(s) failed", l.failures.len()));
            }
            if !missed.is_empty() {
                let level = match option {
                    None => l.level.label.clone(),
                    Some(option) => format!("{option}: {}", l.level.label),
                };
                out.push((level, missed));
            }
        }
        out
    }

    /// The study as Markdown (docs/physics.md is this, with `preamble` — the command that
    /// regenerates it, the machine and the date — after the title).
    pub fn markdown(&self, preamble: &str) -> String {
        use std::fmt::Write;
        let mut o = String::new();
        let n = self.seeds.len();
        let (a, b) = (
            self.seeds.first().copied().unwrap_or(0),
            self.seeds.last().copied().unwrap_or(0),
        );
        let _ = writeln!(
            o,
            "# Physics the model does not have: the method's degradation\n\n{preamble}"
        );
        let _ = writeln!(
            o,
            "Rig `{}`, seeds {a}–{b} ({n} runs of `flexlab sim` per level). Each table: one \
             option of the rig file's `[physics]` table (docs/method.md §1) at two or three levels \
             against the baseline rig without the table. A cell is `mean / worst (met)`: the \
             mean and the worst value over the seeds (the worst is the one nearest to failing) \
             and on how many seeds the figure met its target. The online observer's figures are \
             those of the variant the tuning chose on that seed (listed under each table); the \
             worst max error of every variant on the validation run is added.\n",
            self.rig
        );
        let _ = writeln!(o, "Levels:\n");
        for opt in &self.options {
            let labels: Vec<&str> = opt.levels.iter().map(|l| l.level.label.as_str()).collect();
            let _ = writeln!(
                o,
                "* {} (`{}`): {}.",
                opt.option,
                opt.about,
                labels.join("; ")
            );
        }
        let _ = writeln!(o);
        for opt in &self.options {
            let _ = writeln!(o, "## {}\n\n`{}`\n", opt.option, opt.about);
            let cols: Vec<&LevelResult> =
                std::iter::once(&self.baseline).chain(&opt.levels).collect();
            let _ = write!(o, "| figure | target |");
            for c in &cols {
                let _ = write!(o, " {} |", c.level.label);
            }
            let _ = writeln!(o);
            let _ = write!(o, "|---|---|");
            for _ in &cols {
                let _ = write!(o, "---:|");
            }
            let _ = writeln!(o);
            // The baseline's figures, in order; a level's missing figure is a dash.
            let mut names: Vec<(&str, &str)> = self
                .baseline
                .figures
                .iter()
                .map(|f| (f.name.as_str(), f.target.as_str()))
                .collect();
            for c in &cols {
                for f in &c.figures {
                    if !names.iter().any(|(n, _)| *n == f.name) {
                        names.push((&f.name, &f.target));
                    }
                }
            }
            for (name, target) in names {
                let _ = write!(o, "| {} | {target} |", name.replace('|', "\\|"));
                for c in &cols {
                    match c.figure(name) {
                        Some(f) => {
                            let mark = if f.passed == n { "" } else { " **✗**" };
                            let _ = write!(
                                o,
                                " {} / {} ({}/{n}){mark} |",
                                format_figure(f.mean),
                                format_figure(f.worst),
                                f.passed
                            );
                        }
                        None => {
                            let _ = write!(o, " — (0/{n}) **✗** |");
                        }
                    }
                }
                let _ = writeln!(o);
            }
            let _ = write!(o, "| online variant (per seed) | |");
            for c in &cols {
                let _ = write!(o, " {} |", c.online_variants.join(", "));
            }
            let _ = writeln!(o, "\n");
            for c in &cols {
                for f in &c.failures {
                    let _ = writeln!(o, "* {}, {f}", c.level.label);
                }
            }
        }
        let _ = writeln!(o, "## What misses its target\n");
        let misses = self.misses();
        if misses.is_empty() {
            let _ = writeln!(o, "Nothing: every figure met its target on every seed.");
        }
        for (level, figs) in misses {
            let _ = writeln!(o, "* {level}: {}.", figs.join("; "));
        }
        o
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every level is a valid rig at the presets' 10 sub-steps and carries its option only.
    #[test]
    fn every_level_is_a_valid_rig_with_one_option_on() {
        for cfg in [RigConfig::lab(), RigConfig::sim()] {
            let opts = levels(&cfg);
            assert_eq!(opts.len(), 5);
            for o in &opts {
                assert!((2..=3).contains(&o.levels.len()));
                for l in &o.levels {
                    let p = l.physics.clone().expect("a table");
                    assert!(!p.is_off(), "{}", l.label);
                    let mut c = cfg.clone();
                    c.simulator.as_mut().unwrap().physics = Some(p);
                    c.validate(&l.label).expect("valid");
                }
            }
        }
        let lab = levels(&RigConfig::lab());
        // The stated levels: F_s = F_c = 0.05 N; 2π·500 rad/s; 80 Hz mount of 4× m_m.
        let p = lab[0].levels[0].physics.clone().unwrap();
        assert_eq!(p.stribeck_force, Some(0.05));
        let p = lab[1].levels[0].physics.clone().unwrap();
        assert_eq!(
            p.current_bandwidth,
            Some(2.0 * std::f64::consts::PI * 500.0)
        );
        let m = lab[4].levels[0].physics.clone().unwrap().mount().unwrap();
        let f = (m.stiffness / m.mass).sqrt() / (2.0 * std::f64::consts::PI);
        assert!(
            (f - 80.0).abs() < 1e-9 && (m.mass - 4.0 * RigConfig::lab().true_mass()).abs() < 1e-15
        );
        assert!((m.damping / (2.0 * (m.stiffness * m.mass).sqrt()) - 0.02).abs() < 1e-12);
    }

    /// The whole study on one seed (about 20 s in the dev profile): it runs every level,
    /// the baseline meets every target (as on every seed of docs/seeds.md), and each option
    /// costs what its physics says it must.
    #[test]
    fn the_study_runs_and_each_option_costs_what_its_physics_implies() {
        let cfg = RigConfig::lab();
        let mut started = Vec::new();
        let study = physics_study(&cfg, &[1], |o, l| started.push(format!("{o}: {l}")));
        let all = levels(&cfg);
        assert_eq!(
            started.len(),
            1 + all.iter().map(|o| o.levels.len()).sum::<usize>()
        );
        let b = &study.baseline;
        assert!(b.failures.is_empty() && !b.figures.is_empty());
        assert!(b.figures.iter().all(|f| f.passed == 1), "{:?}", b.figures);
        let level = |option: usize, i: usize| {
            let l = &study.options[option].levels[i];
            assert!(l.failures.is_empty(), "{:?}", l.failures);
            l
        };
        let fig = |l: &LevelResult, name: &str| l.figure(name).expect(name).mean;
        let (mass, kf) = ("actuator mass error %", "actuator kf error %");
        // A current loop or a delay leaves the unloaded runs' physics intact (the sensor
        // reads the current that flowed): the actuator keeps its 0.1 % at every level.
        for option in [1, 2] {
            for i in 0..all[option].levels.len() {
                for name in [mass, kf] {
                    let v = fig(level(option, i), name);
                    assert!(
                        TARGETS.actuator_error_pct.met(v),
                        "{}: {name} {v}",
                        all[option].levels[i].label
                    );
                }
            }
        }
        // A hardening chain is not the linear one: the fitted stiffness' error grows with h
        // and misses its 1 % at h = 1e3; the actuator, identified unloaded, is untouched.
        let k = "chain fit worst k_j error %";
        assert!(fig(b, k) < fig(level(3, 0), k) && fig(level(3, 0), k) < fig(level(3, 1), k));
        assert!(!TARGETS.chain_stiffness_error_pct.met(fig(level(3, 1), k)));
        assert_eq!(fig(level(3, 1), mass), fig(b, mass));
        // A mount moves the encoder's scale with the reaction of every unloaded run: the
        // softer mount, the larger the actuator's error, beyond 0.1 % at 25 Hz.
        for name in [mass, kf] {
            assert!(
                fig(level(4, 1), name) > fig(level(4, 0), name)
                    && !TARGETS.actuator_error_pct.met(fig(level(4, 1), name)),
                "{name}"
            );
        }
        // Stribeck friction holds the tip short of the target: the residual grows with F_s.
        let r = "LQR residual RMS, last second, µm";
        assert!(fig(b, r) < fig(level(0, 0), r) && fig(level(0, 0), r) < fig(level(0, 1), r));
        let md = study.markdown("(preamble)");
        for o in &all {
            assert!(md.contains(&format!("## {}\n", o.option)), "{}", o.option);
        }
        assert!(md.contains("(preamble)") && md.contains("## What misses its target"));
        assert!(md.contains("| LQR overshoot % | ≤ 2 |"), "{md}");
    }
}
