//! The demo's identification step: actuator and chain identified from the identification
//! logs alone (docs/method.md §4, §6), the observer noise tuned on the excitation run
//! (§7.1) unless asked not to, `params.toml` written, and every identified value judged
//! against the simulated rig's truth.

use std::path::{Path, PathBuf};

use flexlab_model::RigConfig;
use flexlab_pipeline::identify::{Estimate, Identification};
use flexlab_pipeline::targets::TARGETS;
use flexlab_pipeline::tuning::TuningReport;
use flexlab_replay::compare::Check;
use flexlab_replay::identify::{identify_sessions, params_toml};
use flexlab_replay::session::RecordedRun;

use super::lab::LabRun;
use crate::content::{relative, IdentifiedValue};
use crate::error::{other, Context, Result};
use crate::text::subscript;

/// What the identification step found and wrote.
pub struct Identified {
    /// The identification, its parameters tuned when the noise was.
    pub id: Identification,
    /// The tuning, when the noise was tuned.
    pub tuning: Option<TuningReport>,
    /// The excitation run identification read (the chain fit's data).
    pub excite: Option<RecordedRun>,
    /// `params.toml`.
    pub params_path: PathBuf,
    /// Every identified value against the rig's truth.
    pub values: Vec<IdentifiedValue>,
    /// The identification checks, in the report's order.
    pub checks: Vec<Check>,
}

/// Identify from the sessions of `runs`, tune unless `tune` is false, write
/// `out/params.toml`, judge against `cfg`'s truth.
pub fn identify(cfg: &RigConfig, runs: &[LabRun], out: &Path, tune: bool) -> Result<Identified> {
    let files: Vec<PathBuf> = runs.iter().map(|r| r.path.clone()).collect();
    let found = identify_sessions(&files).map_err(other)?;
    let mut id = found.identification;
    let tuning = if tune {
        crate::identify::tune_noise(found.excite.as_ref(), &id.params).map_err(other)?
    } else {
        None
    };
    if let Some(t) = &tuning {
        id.params = t.apply(&id.params);
        id.observer_tuning = Some(t.clone());
    }
    let params_path = out.join("params.toml");
    let names: Vec<String> = files.iter().map(|f| relative(f, out)).collect();
    let text = params_toml(&id, &names).map_err(other)?;
    std::fs::write(&params_path, text).context(|| format!("writing {}", params_path.display()))?;
    Ok(Identified {
        values: identified_values(cfg, &id),
        checks: identification_checks(cfg, &id),
        id,
        tuning,
        excite: found.excite,
        params_path,
    })
}

fn pct_error(value: f64, truth: f64) -> f64 {
    100.0 * (value - truth) / truth
}

/// Mass, force constant and every link's stiffness and damping against the truth.
fn identified_values(cfg: &RigConfig, id: &Identification) -> Vec<IdentifiedValue> {
    let mut identified = vec![
        IdentifiedValue::new(
            "mover mass m (kg)",
            id.mass.value,
            id.mass.sigma,
            cfg.true_mass(),
        ),
        IdentifiedValue::new(
            "force constant kf (N/A)",
            id.kf.value,
            id.kf.sigma,
            cfg.true_kf(),
        ),
    ];
    for (j, (k, b)) in id.stiffness.iter().zip(&id.damping).enumerate() {
        identified.push(IdentifiedValue::new(
            format!("stiffness k{} (N/m)", subscript(j)),
            k.value,
            k.sigma,
            cfg.chain.stiffness[j],
        ));
        identified.push(IdentifiedValue::new(
            format!("damping b{} (N·s/m)", subscript(j)),
            b.value,
            b.sigma,
            cfg.chain.damping[j],
        ));
    }
    identified
}

/// The actuator's mass and force constant, and the chain fit's worst relative errors,
/// against their targets.
fn identification_checks(cfg: &RigConfig, id: &Identification) -> Vec<Check> {
    let targets = &TARGETS;
    // Relative errors of the parameters whose truth is not 0 (a zero truth has only an
    // absolute error: in the identification notes).
    let worst = |v: &[Estimate], t: &[f64]| {
        v.iter()
            .zip(t)
            .filter(|(_, &t)| t != 0.0)
            .map(|(e, &t)| pct_error(e.value, t).abs())
            .fold(0.0, f64::max)
    };
    let wk = worst(&id.stiffness, &cfg.chain.stiffness);
    let wb = worst(&id.damping, &cfg.chain.damping);
    vec![
        targets.actuator_error_pct.judge(
            "actuator mass error %",
            pct_error(id.mass.value, cfg.true_mass()).abs(),
        ),
        targets.actuator_error_pct.judge(
            "actuator kf error %",
            pct_error(id.kf.value, cfg.true_kf()).abs(),
        ),
        targets
            .chain_stiffness_error_pct
            .judge("chain fit worst kⱼ error %", wk),
        targets
            .chain_damping_error_pct
            .judge("chain fit worst bⱼ error %", wb),
    ]
}
