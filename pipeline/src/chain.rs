//! Step 2 of `flexlab sim`: chain identification on the recorded runs (docs/method.md §6),
//! reported against the rig's truth.

use flexlab_estimators::chain_id::{
    output_error_fit, paper_rigid_estimate, ActuatorRecord, ChainIdError, OutputErrorOptions,
};
use flexlab_estimators::ActuatorParams;
use flexlab_model::RigConfig;
use serde::{Deserialize, Serialize};

use crate::metrics::Identified;
use crate::targets::{Check, TARGETS};
use crate::trace::Trace;

/// Errors of the chain identification step.
pub type ChainError = ChainIdError;

/// The paper's rigid-manoeuvre estimate, with what it really measures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PaperReport {
    /// Fitted `k` (N/m).
    pub k: f64,
    /// Fitted `b` (N·s/m).
    pub b: f64,
    /// Condition number of the regression.
    pub condition_number: f64,
    /// What perfect signals would give, as a fraction of a uniform `k` (9/14 on a uniform
    /// 3-mass chain): the centre-of-mass bias.
    pub com_factor: f64,
    /// `k / k0_true`.
    pub k_over_true_k0: f64,
    /// Peak reaction force of the manoeuvre (N).
    pub peak_force: f64,
}

/// One link of the output-error fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinkReport {
    /// Link `j`.
    pub link: usize,
    /// `k_j`.
    pub stiffness: Identified,
    /// `b_j`.
    pub damping: Identified,
}

/// Chain identification results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChainReport {
    /// The paper's estimate on the rigid move.
    pub paper: PaperReport,
    /// The output-error fit on the excitation run, per link.
    pub fit: Vec<LinkReport>,
    /// RMS residual / RMS measured force of the fit.
    pub fit_relative_residual: f64,
    /// Identifiability notes (parameters with a large relative σ).
    pub notes: Vec<String>,
    /// Judged figures.
    pub checks: Vec<Check>,
}

fn record(t: &Trace) -> ActuatorRecord<'_> {
    ActuatorRecord {
        ts: t.ts,
        current: &t.current,
        position: &t.position,
        velocity: &t.velocity,
    }
}

/// Run both chain estimators with the identified actuator.
pub fn identify_chain(
    cfg: &RigConfig,
    actuator: &ActuatorParams,
    rigid: &Trace,
    excite: &Trace,
) -> Result<ChainReport, ChainError> {
    let masses = &cfg.chain.masses;
    let paper = paper_rigid_estimate(&record(rigid), actuator, masses, cfg.g_reac)?;
    let fit = output_error_fit(
        &record(excite),
        actuator,
        masses,
        &OutputErrorOptions::default(),
    )?;
    let links: Vec<LinkReport> = (0..cfg.n())
        .map(|j| LinkReport {
            link: j,
            stiffness: Identified::new(
                format!("k{j}"),
                fit.stiffness[j],
                fit.stiffness_sigma[j],
                cfg.chain.stiffness[j],
            ),
            damping: Identified::new(
                format!("b{j}"),
                fit.damping[j],
                fit.damping_sigma[j],
                cfg.chain.damping[j],
            ),
        })
        .collect();
    // Relative targets judge the parameters whose truth is not 0; the others (zero
    // damping, say) have an absolute error, stated in the notes.
    let worst = |v: &mut dyn Iterator<Item = &Identified>| {
        v.filter_map(Identified::relative_error_pct)
            .map(f64::abs)
            .fold(None, |w: Option<f64>, e| Some(w.map_or(e, |w| w.max(e))))
    };
    let worst_k = worst(&mut links.iter().map(|l| &l.stiffness));
    let worst_b = worst(&mut links.iter().map(|l| &l.damping));
    let mut checks = Vec::new();
    for (name, w, target) in [
        (
            "chain fit worst k_j error %",
            worst_k,
            &TARGETS.chain_stiffness_error_pct,
        ),
        (
            "chain fit worst b_j error %",
            worst_b,
            &TARGETS.chain_damping_error_pct,
        ),
    ] {
        if let Some(w) = w {
            checks.push(target.judge(name, w));
        }
    }
    let mut notes: Vec<String> = fit.notes.iter().map(|n| n.to_string()).collect();
    notes.extend(
        links
            .iter()
            .flat_map(|l| [&l.stiffness, &l.damping])
            .filter_map(Identified::absolute_note),
    );
    Ok(ChainReport {
        paper: PaperReport {
            k: paper.k,
            b: paper.b,
            condition_number: paper.condition_number,
            com_factor: paper.com_factor,
            k_over_true_k0: paper.k / cfg.chain.stiffness[0],
            peak_force: paper.peak_force,
        },
        fit: links,
        fit_relative_residual: fit.rms_residual / fit.rms_measured.max(f64::MIN_POSITIVE),
        notes,
        checks,
    })
}
