//! Identification from recorded runs (docs/method.md §4, §6): what `flexlab identify`
//! turns into `params.toml`. It refuses what the data cannot determine: without a known
//! force constant a single unloaded run gives only ratios; no excitation run gives no
//! chain. With a known force constant ([`known_kf`], docs/method.md §4.1) one unloaded run
//! gives the actuator, and a rig without a chain (a rigid axis) needs nothing more.

pub mod known_kf;

use flexlab_estimators::actuator_id::{
    identify_ratios, identify_two_runs, ActuatorIdConfig, ActuatorIdError, ActuatorRun,
};
use flexlab_estimators::axis_id::FrictionChoice;
use flexlab_estimators::chain_id::{
    output_error_fit, paper_rigid_estimate, ActuatorRecord, ChainIdError, OutputErrorOptions,
};
use flexlab_estimators::drive_current::DeliveredCurrent;
use flexlab_model::{ChainParams, RigConfig};
use serde::{Deserialize, Serialize};

use crate::params::PipelineParams;
pub use known_kf::AxisOptions;

/// The kind of a recorded run, from its experiment metadata.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RunKind {
    /// Unloaded actuator run.
    Actuator,
    /// The paper's slow rigid move.
    RigidMove,
    /// Closed loop + multi-sine covering the modes.
    Excite,
}

/// One recorded run's actuator-side signals.
#[derive(Debug, Clone, Copy)]
pub struct RunRecord<'a> {
    /// Name for messages (a file name).
    pub name: &'a str,
    /// Kind.
    pub kind: RunKind,
    /// Calibration mass during the run (kg).
    pub calibration_mass: f64,
    /// Measured current per sample.
    pub current: &'a [f64],
    /// The command sent at each sample (A, held over the next interval), if recorded;
    /// non-finite where a sample has none.
    pub command: Option<&'a [f64]>,
    /// Encoder position per sample.
    pub position: &'a [f64],
    /// Drive velocity per sample.
    pub velocity: &'a [f64],
}

/// Errors of the identification.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    #[error("actuator identification: {0}")]
    Actuator(#[from] ActuatorIdError),
    #[error("chain identification: {0}")]
    Chain(#[from] ChainIdError),
    #[error("{0}")]
    Undetermined(String),
}

/// A value with its one-σ uncertainty.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// Value.
    pub value: f64,
    /// One-σ.
    pub sigma: f64,
}

/// What the runs determined, with uncertainties and conditioning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Identification {
    /// The parameters a pipeline is designed from (identified actuator and chain on the
    /// rig's nominal filters and limits).
    pub params: PipelineParams,
    /// Mover mass.
    pub mass: Estimate,
    /// Force constant.
    pub kf: Estimate,
    /// Condition number of the actuator regression.
    pub actuator_condition_number: f64,
    /// Where each actuator run's regressor current came from (docs/method.md §4, "The
    /// current regressor"): the unloaded run, then the one with the calibration mass.
    #[serde(default)]
    pub actuator_current: Vec<DeliveredCurrent>,
    /// `k_j` with σ.
    pub stiffness: Vec<Estimate>,
    /// `b_j` with σ.
    pub damping: Vec<Estimate>,
    /// The paper's rigid-move estimate `(k, b, condition number)`, if a rigid move was given.
    pub paper_estimate: Option<(f64, f64, f64)>,
    /// Notes: what is poorly determined.
    pub notes: Vec<String>,
    /// The observer noise tuning applied to `params` (docs/method.md §7.1), if any:
    /// [`identify`] leaves it `None`; `flexlab identify` and `flexlab demo` fill it (unless
    /// `--no-tune-noise`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observer_tuning: Option<crate::tuning::TuningReport>,
    /// With a known force constant: the actuator fit in full (friction law and its test,
    /// offset, every estimate's σ by part, conditioning, residual; docs/method.md §4.1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub axis: Option<flexlab_estimators::axis_id::AxisIdentification>,
    /// The predicted force's error on each validation run (never one identified on).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub validation: Vec<ForceValidation>,
}

/// The identified actuator's predicted force on a run it was not identified on
/// (docs/method.md §4.1): `100·‖F − F̂‖/‖F‖`, `F = kf·u` from the run's drive signal and
/// `F̂` from the model on the run's measured motion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ForceValidation {
    /// The run (its file).
    pub run: String,
    /// Relative force error (%).
    pub force_error_pct: f64,
    /// Rows compared (after the filters' edges and decimation).
    pub rows: usize,
}

/// One note per actuator run (named by its file name, without the directory, so the notes
/// of the same files read the same wherever they lie): where its regressor current came
/// from, how many of its samples were commanded beyond the current limit and kept their
/// measurement.
pub fn current_notes(names: &[&str], current: &[DeliveredCurrent]) -> Vec<String> {
    names
        .iter()
        .zip(current)
        .map(|(name, d)| {
            let short = std::path::Path::new(name)
                .file_name()
                .map_or(*name, |f| f.to_str().unwrap_or(name));
            format!("actuator run `{short}`: {}", d.why)
        })
        .collect()
}

/// Identify actuator and chain from the runs. `nominal` supplies the nominal actuator, the
/// chain masses, the filter corners and the magnet pitch ([`RigConfig::pitch`]); a
/// simulated rig's truth is never read (only its `ripple_pitch` when no `magnet_pitch` is given).
pub fn identify<'a>(
    nominal: &RigConfig,
    runs: &[RunRecord<'a>],
) -> Result<Identification, IdentifyError> {
    identify_with(nominal, runs, &AxisOptions::default())
}

/// [`identify`], with the known-`kf` identification set up as `opts` say (used only when
/// the rig states `kf_sigma`).
pub fn identify_with<'a>(
    nominal: &RigConfig,
    runs: &[RunRecord<'a>],
    opts: &AxisOptions,
) -> Result<Identification, IdentifyError> {
    if let Some(kf_sigma) = nominal.kf_sigma {
        return identify_known_kf(nominal, runs, kf_sigma, opts);
    }
    if opts.friction == Some(FrictionChoice::Asymmetric) {
        return Err(IdentifyError::Undetermined(format!(
            "rig `{}` states no known force constant (kf_sigma): the calibration-mass \
             protocol (docs/method.md §4) identifies symmetric friction only, so the \
             per-direction law cannot be forced",
            nominal.name
        )));
    }
    let act: Vec<_> = runs
        .iter()
        .filter(|r| r.kind == RunKind::Actuator)
        .collect();
    fn as_run<'a>(r: &RunRecord<'a>) -> ActuatorRun<'a> {
        ActuatorRun {
            name: r.name,
            current: r.current,
            command: r.command,
            position: r.position,
            velocity: r.velocity,
            calibration_mass: r.calibration_mass,
        }
    }
    let id_cfg = ActuatorIdConfig::for_rig(nominal);
    let mut notes = Vec::new();
    if !id_cfg.cogging {
        notes.push(format!(
            "rig `{}` states no magnet pitch: no cogging terms are identified (docs/method.md \
             §4); a motor with cogging states its `magnet_pitch`",
            nominal.name
        ));
    }
    let plain = act.iter().find(|r| r.calibration_mass == 0.0);
    let loaded = act.iter().find(|r| r.calibration_mass > 0.0);
    let (Some(a), Some(b)) = (plain, loaded) else {
        let msg = match act.first() {
            Some(r) => {
                let ratios = identify_ratios(&as_run(r), &id_cfg)?;
                format!(
                    "only one kind of actuator run ({}): kf/m = {:.6} is determined, m and kf \
                     separately are not; {}",
                    r.name, ratios.kf_over_mass, ratios.note
                )
            }
            None => "no actuator run (experiment `actuator`) was given".to_string(),
        };
        return Err(IdentifyError::Undetermined(msg));
    };
    let id = identify_two_runs(&as_run(a), &as_run(b), &id_cfg)?;
    notes.extend(current_notes(&[a.name, b.name], &id.current));
    let (chain, stiffness, damping) = identify_chain(nominal, runs, &id.params, &mut notes)?;
    let paper_estimate = match runs.iter().find(|r| r.kind == RunKind::RigidMove) {
        Some(r) => {
            let rec = ActuatorRecord {
                ts: nominal.ts,
                current: r.current,
                position: r.position,
                velocity: r.velocity,
            };
            let p = paper_rigid_estimate(&rec, &id.params, &chain.masses, nominal.g_reac)?;
            notes.push(format!(
                "the paper's rigid-move estimate k = {:.4} N/m is the centre-of-mass \
                 compliance (×{:.4} of a uniform k even on perfect signals); not used",
                p.k, p.com_factor
            ));
            Some((p.k, p.b, p.condition_number))
        }
        None => None,
    };
    Ok(Identification {
        params: PipelineParams::with_models(nominal, id.params, chain),
        mass: Estimate {
            value: id.params.mass,
            sigma: id.sigma[0],
        },
        kf: Estimate {
            value: id.params.kf,
            sigma: id.sigma[1],
        },
        actuator_condition_number: id.condition_number,
        actuator_current: id.current.clone(),
        stiffness,
        damping,
        paper_estimate,
        notes,
        observer_tuning: None,
        axis: None,
        validation: Vec::new(),
    })
}

/// The chain from the `excite` run on actuator `actuator` (docs/method.md §6): links with σ;
/// none for a rig without chain masses (a rigid axis, §10), said in the notes.
fn identify_chain(
    nominal: &RigConfig,
    runs: &[RunRecord<'_>],
    actuator: &flexlab_estimators::actuator::ActuatorParams,
    notes: &mut Vec<String>,
) -> Result<(ChainParams, Vec<Estimate>, Vec<Estimate>), IdentifyError> {
    if nominal.chain.is_empty() {
        notes.push(format!(
            "rig `{}` has no chain (a rigid axis): the actuator is all there is to identify; \
             its pipeline is the n = 0 case (the `encoder` observer on [x0, v0], the LQR of \
             the actuator's position; no reaction force, chain estimates or vibration \
             figures, docs/method.md §10)",
            nominal.name
        ));
        let none = ChainParams {
            masses: Vec::new(),
            stiffness: Vec::new(),
            damping: Vec::new(),
        };
        return Ok((none, Vec::new(), Vec::new()));
    }
    let Some(excite) = runs.iter().find(|r| r.kind == RunKind::Excite) else {
        return Err(IdentifyError::Undetermined(
            "no excitation run (experiment `excite`): the chain's k_j, b_j are not determined"
                .into(),
        ));
    };
    let rec = ActuatorRecord {
        ts: nominal.ts,
        current: excite.current,
        position: excite.position,
        velocity: excite.velocity,
    };
    let masses = &nominal.chain.masses;
    let fit = output_error_fit(&rec, actuator, masses, &OutputErrorOptions::default())?;
    notes.extend(fit.notes.iter().map(|n| n.to_string()));
    let est = |v: &[f64], s: &[f64]| -> Vec<Estimate> {
        v.iter()
            .zip(s)
            .map(|(&value, &sigma)| Estimate { value, sigma })
            .collect()
    };
    let chain = ChainParams {
        masses: masses.clone(),
        stiffness: fit.stiffness.clone(),
        damping: fit.damping.clone(),
    };
    Ok((
        chain,
        est(&fit.stiffness, &fit.stiffness_sigma),
        est(&fit.damping, &fit.damping_sigma),
    ))
}

/// With `kf` known to `kf_sigma` (docs/method.md §4.1): the actuator from one unloaded
/// run, the chain (where the rig has one) from the `excite` run.
fn identify_known_kf(
    nominal: &RigConfig,
    runs: &[RunRecord<'_>],
    kf_sigma: f64,
    opts: &AxisOptions,
) -> Result<Identification, IdentifyError> {
    let (axis, mut notes) = known_kf::identify_actuator(nominal, runs, kf_sigma, opts)?;
    let actuator = known_kf::actuator_params(&axis, nominal);
    let (chain, stiffness, damping) = identify_chain(nominal, runs, &actuator, &mut notes)?;
    let est = |e: &flexlab_estimators::axis_id::Estimate| Estimate {
        value: e.value,
        sigma: e.sigma,
    };
    Ok(Identification {
        params: PipelineParams::with_models(nominal, actuator, chain),
        mass: est(&axis.mass),
        kf: Estimate {
            value: nominal.kf_nominal,
            sigma: kf_sigma,
        },
        actuator_condition_number: axis.condition_number,
        actuator_current: Vec::new(),
        stiffness,
        damping,
        paper_estimate: None,
        notes,
        observer_tuning: None,
        axis: Some(axis),
        validation: Vec::new(),
    })
}
