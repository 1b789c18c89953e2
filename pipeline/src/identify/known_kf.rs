//! Identification with a known force constant (docs/method.md §4.1): the rig file states
//! `kf_sigma`, so `kf` is the data sheet's and one unloaded actuator run identifies the
//! mass, the friction (symmetric, or per direction of motion when a Wald test rejects
//! symmetry) and a constant force offset, by inverse dynamics on zero-phase filtered
//! signals (IDIM-LS, consistent on closed-loop data). The chain, where the rig has one, is
//! identified from an `excite` run as without a known `kf` (docs/method.md §6).

use flexlab_estimators::actuator::{ActuatorParams, DirectionalFriction, NO_PITCH};
use flexlab_estimators::axis_id::{
    force_error, identify_axis, AxisIdConfig, AxisIdentification, AxisModel, AxisRun, DriveTiming,
    FrictionChoice, FrictionEstimate, FrictionModel,
};
use flexlab_model::{FrictionLaw, RigConfig};
use serde::{Deserialize, Serialize};

use super::{IdentifyError, RunKind, RunRecord};

/// How the known-`kf` identification is set up.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct AxisOptions {
    /// Which friction law to report; `None`: the rig file's `friction`, where it states
    /// one, else chosen by the Wald test ([`FrictionChoice::Auto`]).
    pub friction: Option<FrictionChoice>,
    /// Zero-phase low-pass corner (Hz); `None`: five times the rig's disturbance-observer
    /// corner `g_dist` (the bandwidth the lab tuned its drive's observer for), at most a
    /// fifth of the Nyquist frequency.
    pub cutoff_hz: Option<f64>,
}

impl AxisOptions {
    /// The estimator's settings on rig `cfg`.
    pub fn config(&self, cfg: &RigConfig) -> AxisIdConfig {
        let nyquist = 0.5 / cfg.ts;
        let cutoff = self
            .cutoff_hz
            .unwrap_or_else(|| (5.0 * cfg.g_dist / std::f64::consts::TAU).min(0.2 * nyquist));
        let mut c = AxisIdConfig::for_bandwidth(1.0);
        c.cutoff_hz = cutoff;
        c.friction = self.friction_choice(cfg);
        c
    }

    /// The friction law to report on rig `cfg`: the override, else the rig file's, else
    /// the Wald test's choice.
    pub fn friction_choice(&self, cfg: &RigConfig) -> FrictionChoice {
        self.friction.unwrap_or(match cfg.friction {
            Some(FrictionLaw::Symmetric) => FrictionChoice::Symmetric,
            Some(FrictionLaw::Asymmetric) => FrictionChoice::Asymmetric,
            None => FrictionChoice::Auto,
        })
    }

    /// Who fixed the friction law, when it is not the test's choice.
    fn friction_source(&self, cfg: &RigConfig) -> Option<String> {
        let law = |c: FrictionChoice| match c {
            FrictionChoice::Symmetric => "symmetric",
            FrictionChoice::Asymmetric => "asymmetric",
            FrictionChoice::Auto => "auto",
        };
        match (self.friction, cfg.friction) {
            (Some(FrictionChoice::Auto), None) | (None, None) => None,
            (Some(c), Some(_)) => Some(format!(
                "friction law `{}` from the caller's override (--friction), not the rig \
                 file's `friction`",
                law(c)
            )),
            (Some(c), None) => Some(format!("friction law `{}` as the caller forced it", law(c))),
            (None, Some(_)) => Some(format!(
                "friction law `{}` as the rig file states (`friction`)",
                law(self.friction_choice(cfg))
            )),
        }
    }
}

/// The force-producing signal of a run: its commands (held over the next interval) where
/// every sample has one, else its measured interval currents; and what was used.
fn drive<'a>(r: &RunRecord<'a>) -> (&'a [f64], DriveTiming, &'static str) {
    match r.command {
        Some(c) if c.len() == r.position.len() && c.iter().all(|x| x.is_finite()) => (
            c,
            DriveTiming::HeldCommand,
            "the logged commands (held over each interval)",
        ),
        _ => (
            r.current,
            DriveTiming::IntervalCurrent,
            "the measured currents",
        ),
    }
}

/// One run of the axis for the estimator, its drive acting through `kf` (± `kf_sigma`).
pub(super) fn axis_run<'a>(r: &RunRecord<'a>, ts: f64, kf: f64, kf_sigma: f64) -> AxisRun<'a> {
    let (drive, timing, _) = drive(r);
    AxisRun {
        name: r.name,
        position: r.position,
        drive,
        timing,
        kf,
        kf_sigma,
        ts,
    }
}

/// The identified axis as actuator parameters: the mass, `kf` as known, the symmetric
/// friction or the per-direction one, the offset; no cogging (docs/method.md §4.1 fits
/// none), the Coulomb sign smoothed over the rest band the fit used.
pub fn actuator_params(id: &AxisIdentification, cfg: &RigConfig) -> ActuatorParams {
    let m = &id.model;
    let directional = (m.friction == FrictionModel::Asymmetric).then_some(DirectionalFriction {
        coulomb_pos: m.coulomb_pos,
        coulomb_neg: m.coulomb_neg,
        viscous_pos: m.viscous_pos,
        viscous_neg: m.viscous_neg,
    });
    let mut a =
        ActuatorParams::nominal(m.mass, cfg.kf_nominal, cfg.magnet_pitch.unwrap_or(NO_PITCH));
    a.coulomb = 0.5 * (m.coulomb_pos + m.coulomb_neg);
    a.viscous = 0.5 * (m.viscous_pos + m.viscous_neg);
    a.offset = m.offset;
    a.directional = directional;
    if m.rest_velocity > 0.0 && m.rest_velocity.is_finite() {
        a.sign_velocity = m.rest_velocity;
    }
    a
}

/// The axis model of identified actuator parameters (what [`force_error`] evaluates): the
/// per-direction friction where given, the Coulomb sign over `sign_velocity`.
pub fn axis_model(a: &ActuatorParams) -> AxisModel {
    let (cp, cn, vp, vn, law) = match &a.directional {
        Some(d) => (
            d.coulomb_pos,
            d.coulomb_neg,
            d.viscous_pos,
            d.viscous_neg,
            FrictionModel::Asymmetric,
        ),
        None => (
            a.coulomb,
            a.coulomb,
            a.viscous,
            a.viscous,
            FrictionModel::Symmetric,
        ),
    };
    AxisModel {
        mass: a.mass,
        coulomb_pos: cp,
        coulomb_neg: cn,
        viscous_pos: vp,
        viscous_neg: vn,
        offset: a.offset,
        rest_velocity: a.sign_velocity,
        friction: law,
    }
}

/// The actuator identified from the unloaded actuator runs with `kf` known to `kf_sigma`,
/// and the notes saying what was used.
pub(super) fn identify_actuator(
    nominal: &RigConfig,
    runs: &[RunRecord<'_>],
    kf_sigma: f64,
    opts: &AxisOptions,
) -> Result<(AxisIdentification, Vec<String>), IdentifyError> {
    let mut notes = Vec::new();
    let mut used = Vec::new();
    for r in runs.iter().filter(|r| r.kind == RunKind::Actuator) {
        if r.calibration_mass != 0.0 {
            notes.push(format!(
                "actuator run `{}` carries a calibration mass ({} kg): with a known kf one \
                 unloaded run suffices; not used",
                r.name, r.calibration_mass
            ));
            continue;
        }
        let (_, _, what) = drive(r);
        notes.push(format!(
            "actuator run `{}`: force kf·u from {what}, kf = {} ± {} (known: the rig file's \
             kf_nominal and kf_sigma)",
            r.name, nominal.kf_nominal, kf_sigma
        ));
        used.push(axis_run(r, nominal.ts, nominal.kf_nominal, kf_sigma));
    }
    if used.is_empty() {
        return Err(IdentifyError::Undetermined(
            "no unloaded actuator run (experiment `actuator`, no calibration mass) was given"
                .into(),
        ));
    }
    let cfg = opts.config(nominal);
    let id = identify_axis(&used, &cfg).map_err(|e| IdentifyError::Undetermined(e.to_string()))?;
    notes.extend(opts.friction_source(nominal));
    notes.push(describe(&id));
    if id.rest_rows < 20 && id.model.friction == FrictionModel::Asymmetric {
        notes.push(format!(
            "only {} of {} rows are at rest: the offset and the per-direction Coulomb levels \
             are not told apart (their σ says so); the levels F_c+ + c and F_c− − c are \
             determined",
            id.rest_rows, id.samples
        ));
    }
    Ok((id, notes))
}

/// One line on the fit: method, corner, friction law and its test, conditioning, residual.
fn describe(id: &AxisIdentification) -> String {
    let chosen = match &id.friction {
        FrictionEstimate::Asymmetric { .. } => "asymmetric",
        FrictionEstimate::Symmetric { .. } => "symmetric",
    };
    let how = if id.choice == FrictionChoice::Auto {
        "chosen by"
    } else {
        "forced; for reference,"
    };
    let law =
        match &id.test {
            Some(t) => {
                format!(
            "{chosen} friction ({how} a Wald test of symmetry: W = {:.1}, {} dof, p = {:.2e} \
             against the level {}{})",
            t.statistic,
            t.dof,
            t.p_value,
            t.level,
            if t.asymmetric { ", rejected" } else { ", not rejected" }
        )
            }
            None => format!("{chosen} friction (forced)"),
        };
    format!(
        "actuator with known kf: {} at {:.1} Hz, decimated ×{}; {law}; condition number \
         {:.1}, relative residual {:.2} % over {} rows",
        id.method,
        id.cutoff_hz,
        id.decimation.first().copied().unwrap_or(1),
        id.condition_number,
        id.residual_pct,
        id.samples
    )
}

/// Validation of actuator `params` on a run not used to identify them (docs/method.md
/// §4.1): `100·‖F − F̂‖/‖F‖`, `F = kf·u` and `F̂` the model's force on the run's measured
/// motion (the cogging, where the actuator has one, is not part of `F̂`).
pub fn validate_run(
    params: &ActuatorParams,
    nominal: &RigConfig,
    run: &RunRecord<'_>,
    opts: &AxisOptions,
) -> Result<super::ForceValidation, IdentifyError> {
    let cfg = opts.config(nominal);
    let (pct, rows) = force_error(
        &axis_model(params),
        &axis_run(run, nominal.ts, params.kf, 0.0),
        &cfg,
    )
    .map_err(|e| IdentifyError::Undetermined(e.to_string()))?;
    Ok(super::ForceValidation {
        run: run.name.to_string(),
        force_error_pct: pct,
        rows,
    })
}
