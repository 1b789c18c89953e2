//! The report's tables, one function per table, and what each section says before them.

use flexlab_pipeline::targets::TARGETS;

use crate::content::{DemoReport, Section};
use crate::text::{fmt, strings, subscript, Table};

pub(crate) fn targets_table(d: &DemoReport) -> Table {
    (
        "Targets".to_string(),
        strings(["", "figure", "value", "target"]),
        d.checks
            .iter()
            .map(|c| {
                vec![
                    if c.pass { "pass" } else { "FAIL" }.to_string(),
                    c.name.clone(),
                    fmt(c.value),
                    c.target.clone(),
                ]
            })
            .collect(),
    )
}

pub(crate) fn identification_table(d: &DemoReport) -> Table {
    (
        "Identified from the logs, against the simulated rig's truth".to_string(),
        strings(["parameter", "identified", "± 1σ", "truth", "error %"]),
        d.identification
            .iter()
            .map(|v| {
                vec![
                    v.name.clone(),
                    fmt(v.value),
                    fmt(v.sigma),
                    fmt(v.truth),
                    format!("{:+.4}", v.error_pct),
                ]
            })
            .collect(),
    )
}

pub(crate) fn observer_tables(d: &DemoReport) -> Vec<Table> {
    let mut obs = Vec::new();
    for o in &d.observers {
        for m in &o.masses {
            obs.push(vec![
                o.variant.to_string(),
                m.0.to_string(),
                format!("{:.4}", m.1),
                format!("{:.4}", m.2),
                format!("{:.2}", m.3),
            ]);
        }
    }
    let mut t = vec![(
        format!(
            "Position estimates on the validation log, after {} s (chosen: {})",
            d.convergence_s, d.chosen_observer
        ),
        strings([
            "observer",
            "mass",
            "max % of step",
            "RMS % of step",
            "max µm",
        ]),
        obs,
    )];
    if let Some(e) = &d.estimation {
        let mut rows: Vec<Vec<String>> = e
            .velocity
            .iter()
            .map(|v| {
                vec![
                    format!("velocity v{}", subscript(v.0)),
                    format!("{:.3} mm/s", v.1),
                    format!("{:.3} mm/s", v.2),
                    format!("{:.2} mm/s", v.3),
                    format!("{:.3} % of peak", v.4),
                    "—".into(),
                ]
            })
            .collect();
        let target = &TARGETS.observer_reaction_force_error_pct;
        if let Some(f) = e.reaction_force_state_observer {
            rows.push(vec![
                "reaction force, state observer k̂₀(x̂₀ − x̂₁) + b̂₀(v̂₀ − v̂₁)".into(),
                format!("{:.2} mN", 1e3 * f.0),
                format!("{:.2} mN", 1e3 * f.1),
                format!("{:.2} mN RMS", 1e3 * f.2),
                format!("{:.2} % of RMS", f.3),
                format!(
                    "{} ({} %)",
                    if target.met(f.3) { "pass" } else { "FAIL" },
                    target.text()
                ),
            ]);
        }
        if let Some(f) = e.reaction_force {
            rows.push(vec![
                "reaction force, RFOB f̂ (§5)".into(),
                format!("{:.2} mN", 1e3 * f.0),
                format!("{:.2} mN", 1e3 * f.1),
                format!("{:.2} mN RMS", 1e3 * f.2),
                format!("{:.2} % of RMS", f.3),
                "context: the low-frequency force (DOB-style); no target".into(),
            ]);
        }
        t.push((
            format!(
                "Velocity and reaction-force estimates ({} observer) against references from the \
                 encoders and the rig's first link, after {} s (velocities: % of the peak speed \
                 over the whole run)",
                e.observer, d.convergence_s
            ),
            strings([
                "estimate",
                "max error",
                "RMS error",
                "size",
                "RMS error, relative",
                "verdict",
            ]),
            rows,
        ));
    }
    t
}

pub(crate) fn control_table(d: &DemoReport, experiments: &[&str]) -> Table {
    let resolution = d.control.first().map_or(0.0, |c| c.resolution_rms);
    (
        format!(
            "Judged on the auxiliary encoders (an RMS below their quantisation q/√12 = {:.3} µm \
             is not resolved)",
            1e6 * resolution
        ),
        strings([
            "session",
            "controller",
            "settling s",
            "overshoot %",
            "residual RMS µm",
            "mean offset µm",
            "vibration RMS µm (about the mean)",
            "residual p2p µm",
            "final energy J",
            "peak A",
            "saturated",
        ]),
        d.control
            .iter()
            .filter(|c| experiments.contains(&c.experiment.as_str()))
            .map(|c| {
                let m = &c.metrics;
                vec![
                    c.experiment.clone(),
                    c.controller.clone(),
                    m.settling_time
                        .map_or("never".into(), |s| format!("{s:.3}")),
                    format!("{:.3}", m.overshoot_pct),
                    format!("{:.3}", 1e6 * m.residual_rms),
                    format!("{:.3}", 1e6 * m.residual_mean),
                    format!("{:.3}", 1e6 * m.vibration_rms),
                    format!("{:.3}", 1e6 * m.residual_p2p),
                    fmt(m.final_energy),
                    format!("{:.3}", m.peak_current),
                    m.saturated_samples.to_string(),
                ]
            })
            .collect(),
    )
}

pub(crate) fn verified_table(d: &DemoReport, experiments: &[&str]) -> Table {
    (
        "Replayed with the logged coefficients".to_string(),
        strings([
            "session",
            "frames",
            "verified bit for bit",
            "first difference",
            "observer input: measured, not commanded",
        ]),
        d.verified
            .iter()
            .filter(|v| experiments.contains(&v.session.as_str()))
            .map(|v| {
                vec![
                    v.session.clone(),
                    v.frames.to_string(),
                    v.verified_samples.to_string(),
                    v.first_difference.clone().unwrap_or_else(|| "none".into()),
                    v.input_fallbacks.to_string(),
                ]
            })
            .collect(),
    )
}

pub(crate) fn sessions_table(d: &DemoReport, experiments: &[&str]) -> Table {
    (
        "Recorded sessions (zenoh, lockstep rigs)".to_string(),
        strings([
            "experiment",
            "file",
            "samples",
            "logged",
            "with aux encoders",
            "peak A",
            "wall s",
        ]),
        d.experiments
            .iter()
            .filter(|e| experiments.contains(&e.name.as_str()))
            .map(|e| {
                vec![
                    e.name.clone(),
                    e.file.clone(),
                    e.samples.to_string(),
                    e.frames_logged.to_string(),
                    e.frames_with_aux.to_string(),
                    format!("{:.3}", e.peak_command),
                    format!("{:.2}", e.elapsed_s),
                ]
            })
            .collect(),
    )
}

/// A section's tables, in reading order.
pub(crate) fn section_tables(d: &DemoReport, s: Section) -> Vec<Table> {
    let ex = s.experiments();
    match s {
        Section::Identification => vec![identification_table(d), sessions_table(d, ex)],
        Section::Observers => observer_tables(d),
        Section::Control | Section::Track => vec![
            control_table(d, ex),
            verified_table(d, ex),
            sessions_table(d, ex),
        ],
    }
}

/// What a section says before its tables.
pub(crate) fn section_intro(d: &DemoReport, s: Section) -> String {
    match s {
        Section::Identification => format!(
            "The actuator with the chain detached, alone and with the calibration mass, a rigid \
             move and a multi-sine excitation with the chain attached, recorded over zenoh; \
             actuator and chain identified from those logs alone (docs/method.md §4, §6). Links \
             are numbered as in docs/method.md §1: link j (k{j0}…k{jn}) joins mass j to mass \
             j + 1, mass 0 being the mover.",
            j0 = subscript(0),
            jn = subscript(
                d.identification
                    .iter()
                    .filter(|v| v.name.starts_with("stiffness"))
                    .count()
                    .saturating_sub(1)
            ),
        ),
        Section::Observers => format!(
            "The validation log (`validate`: its own multi-sine and noise, never read by \
             identification; docs/method.md §9) replayed with the identified parameters through \
             every observer variant (docs/method.md §7), judged against the auxiliary encoders \
             the controller never reads; the {} observer drives the controllers.",
            d.chosen_observer
        ),
        Section::Control => {
            let rows: Vec<_> = d
                .control
                .iter()
                .filter(|c| s.experiments().contains(&c.experiment.as_str()))
                .cloned()
                .collect();
            let advantage =
                flexlab_replay::compare::lqr_advantage(&rows).map_or(String::new(), |a| {
                    format!(
                        " Against the best baseline, `{}`: {} = {:.2}.",
                        a.best, a.name, a.ratio
                    )
                });
            format!(
                "Sensorless LQR (docs/method.md §8) against every baseline, each designed on the \
                 identified model by the rule of docs/method.md §8 (\"Baselines\"): the PID on \
                 the actuator encoder (`pid`), the same behind its ZV and ZVD set-point shapers \
                 (`pid-zv`, `pid-zvd`), and the PID's hand-set gains (`pid-untuned`, the naive \
                 baseline). All run online over zenoh with the identified parameters, then \
                 replayed bit for bit from their logs. The residual vibration is the RMS about \
                 the mean over the last second, the offset reported apart; the LQR's advantage \
                 is stated against the best baseline, whatever it shows (context, no \
                 target).{advantage}"
            )
        }
        Section::Track => "The sensorless LQR following a sequence of set-points.".to_string(),
    }
}
