//! The identification fits: the actuator equation's two sides on the calibration-mass run
//! (docs/method.md §4) and the measured reaction force against the identified chain's on the
//! excitation run (docs/method.md §6), with the rig's true chain as the noise floor.

use std::path::Path;

use flexlab_estimators::actuator_id::{equation_sides, ActuatorIdConfig, ActuatorRun};
use flexlab_estimators::chain_id::{
    measured_reaction_force, simulate_reaction_force, ActuatorRecord,
};
use flexlab_export::{chart_png, Panel, Series};
use flexlab_model::RigConfig;
use flexlab_pipeline::identify::Identification;
use flexlab_replay::session::RecordedRun;

use super::{figure, line, rms, WIDE};
use crate::content::{Figure, Section};
use crate::error::{other, Error, Result};

/// What the identification figures are drawn from: the identification and the two runs it
/// read that they show.
#[derive(Debug, Clone, Copy)]
pub struct IdentificationInputs<'a> {
    /// The simulated rig (its true chain: the chain fit's noise floor).
    pub cfg: &'a RigConfig,
    /// What identification found.
    pub id: &'a Identification,
    /// The actuator run with the calibration mass, as read.
    pub calibration: &'a RecordedRun,
    /// The excitation run identification read (`SessionIdentification::excite`).
    pub excite: &'a RecordedRun,
}

/// Draw both identification fits into `plots`; their figures (section
/// [`Section::Identification`]) link them relative to `out`.
pub fn identification_figures(
    inputs: &IdentificationInputs<'_>,
    plots: &Path,
    out: &Path,
) -> Result<Vec<Figure>> {
    Ok(vec![
        actuator_fit(inputs, plots, out)?,
        chain_fit(inputs, plots, out)?,
    ])
}

/// Both sides of the identified actuator equation on the calibration-mass run.
fn actuator_fit(inputs: &IdentificationInputs<'_>, plots: &Path, out: &Path) -> Result<Figure> {
    let ts = inputs.cfg.ts;
    let cal = inputs.calibration;
    let mut id_cfg = ActuatorIdConfig::for_rig(&cal.rig);
    id_cfg.pitch = cal.rig.pitch().unwrap_or(f64::NAN);
    let cal_mass = cal.parameters["calibration_mass"].as_f64().unwrap_or(0.0);
    let id = inputs.id;
    let sides = equation_sides(
        &ActuatorRun {
            name: &cal.file,
            current: &cal.current,
            command: cal.commands(),
            position: &cal.position,
            velocity: &cal.velocity,
            calibration_mass: cal_mass,
        },
        &id.params.actuator,
        // The regressor current of the second actuator run, the calibration-mass one.
        id.actuator_current.get(1).ok_or_else(|| {
            Error::Run(
                "the identification records no regressor current for the calibration run".into(),
            )
        })?,
        &id_cfg,
    )
    .map_err(other)?;
    let path = plots.join("identification_actuator.png");
    let rms_act = rms(sides.iter().map(|s| s.1 - s.2));
    let rms_inertial = rms(sides.iter().map(|s| s.1));
    chart_png(
        &path,
        WIDE,
        &[
            Panel::new(
                format!(
                    "actuator fit, run with {cal_mass} kg calibration mass: inertial vs model force"
                ),
                "time (s)",
                "force (N)",
                vec![
                    Series::from_samples(
                        "(m + m_cal)·â  (filtered acceleration)",
                        1,
                        &line(ts, &sides.iter().map(|s| (s.0, s.1)).collect::<Vec<_>>()),
                    )
                    .as_band(),
                    Series::from_samples(
                        "kf·i − friction + cogging  (identified model)",
                        0,
                        &line(ts, &sides.iter().map(|s| (s.0, s.2)).collect::<Vec<_>>()),
                    ),
                ],
            ),
            Panel::new(
                format!("equation residual (RMS {:.2} mN)", 1e3 * rms_act),
                "time (s)",
                "residual (mN)",
                vec![Series::from_samples(
                    "inertial − model",
                    2,
                    &line(
                        ts,
                        &sides
                            .iter()
                            .map(|s| (s.0, 1e3 * (s.1 - s.2)))
                            .collect::<Vec<_>>(),
                    ),
                )],
            ),
        ],
    )
    .map_err(other)?;
    Ok(figure(
        Section::Identification,
        "Actuator identification fit",
        &path,
        out,
        format!(
            "Both sides of the identified actuator equation (docs/method.md §4) on the run with \
             the {cal_mass} kg calibration mass, the inertial side as the wide light band, the \
             model on top: they agree to {:.2} mN RMS ({:.2} % of the inertial force's RMS).",
            1e3 * rms_act,
            100.0 * rms_act / rms_inertial.max(f64::MIN_POSITIVE)
        ),
    ))
}

/// The measured reaction force against the identified chain's, driven by the logged
/// encoder, and the residual of both the identified and the true chain.
fn chain_fit(inputs: &IdentificationInputs<'_>, plots: &Path, out: &Path) -> Result<Figure> {
    let (cfg, id, ex) = (inputs.cfg, inputs.id, inputs.excite);
    let ts = cfg.ts;
    let rec = ActuatorRecord {
        ts,
        current: &ex.current,
        position: &ex.position,
        velocity: &ex.velocity,
    };
    let measured = measured_reaction_force(&rec, &id.params.actuator).map_err(other)?;
    let model = simulate_reaction_force(
        &id.params.chain.masses,
        &id.params.chain.stiffness,
        &id.params.chain.damping,
        &ex.position,
        ts,
    )
    .map_err(other)?;
    // The same comparison with the rig's true chain: the floor any fit can reach.
    let true_model = simulate_reaction_force(
        &cfg.chain.masses,
        &cfg.chain.stiffness,
        &cfg.chain.damping,
        &ex.position,
        ts,
    )
    .map_err(other)?;
    let n = measured.values.len().min(model.values.len());
    let pairs: Vec<(usize, f64, f64, Option<f64>)> = (0..n)
        .filter_map(|i| {
            let k = measured.start + i;
            Some((k, measured.at(k)?, model.at(k)?, true_model.at(k)))
        })
        .collect();
    let rms_m = rms(pairs.iter().map(|p| p.1));
    let rms_r = rms(pairs.iter().map(|p| p.1 - p.2));
    let rms_true = rms(pairs.iter().filter_map(|p| Some(p.1 - p.3?)));
    let pct = |v: f64| 100.0 * v / rms_m.max(f64::MIN_POSITIVE);
    let path = plots.join("identification_chain.png");
    chart_png(
        &path,
        WIDE,
        &[
            Panel::new(
                "chain fit, excitation run: reaction force, measured vs identified chain",
                "time (s)",
                "reaction force (N)",
                vec![
                    Series::from_samples(
                        "measured (kf·i − m·a − friction − cogging)",
                        1,
                        &line(ts, &pairs.iter().map(|p| (p.0, p.1)).collect::<Vec<_>>()),
                    )
                    .as_band(),
                    Series::from_samples(
                        "identified chain driven by the encoder",
                        0,
                        &line(ts, &pairs.iter().map(|p| (p.0, p.2)).collect::<Vec<_>>()),
                    ),
                ],
            ),
            Panel::new(
                format!(
                    "residual measured − model: RMS {:.1} mN with the identified chain, \
                     {:.1} mN with the rig's true chain (the measurement noise floor)",
                    1e3 * rms_r,
                    1e3 * rms_true
                ),
                "time (s)",
                "residual (mN)",
                vec![
                    Series::from_samples(
                        "measured − true chain (noise floor)",
                        1,
                        &line(
                            ts,
                            &pairs
                                .iter()
                                .filter_map(|p| Some((p.0, 1e3 * (p.1 - p.3?))))
                                .collect::<Vec<_>>(),
                        ),
                    )
                    .as_band(),
                    Series::from_samples(
                        "measured − identified chain",
                        2,
                        &line(
                            ts,
                            &pairs
                                .iter()
                                .map(|p| (p.0, 1e3 * (p.1 - p.2)))
                                .collect::<Vec<_>>(),
                        ),
                    ),
                ],
            ),
        ],
    )
    .map_err(other)?;
    Ok(figure(
        Section::Identification,
        "Chain identification fit",
        &path,
        out,
        format!(
            "The reaction force the actuator measures (docs/method.md §6) against the identified \
             chain's, driven by the logged encoder. The residual, {:.1} mN RMS ({:.1} % of the \
             force's RMS), is not a fit error: with the rig's true chain in place of the \
             identified one it is {:.1} mN ({:.1} %). It is the measurement's own noise — the \
             1 µm encoder differentiated twice and the current noise, broadband, above the \
             chain's modes — which the fit removes with its 35 Hz zero-phase filter before \
             comparing; the parameters it finds are in the table above.",
            1e3 * rms_r,
            pct(rms_r),
            1e3 * rms_true,
            pct(rms_true)
        ),
    ))
}
