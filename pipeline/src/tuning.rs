//! Observer noise parameters chosen from identification data (docs/method.md §7.1): for
//! every observer variant, a log-spaced grid of noise models, each scored by the Gaussian
//! negative log-likelihood of the observer's innovations (one-step prediction errors of the
//! measured outputs: encoder position and, for `arso`/`arso-exact`, the RFOB reaction
//! force) with their predicted covariance `S = C·P⁻·Cᵀ + V`, replayed on an identification
//! run (`excite`). The minimum wins. By default only `reaction_std` is searched (the
//! variants with a force output; `encoder` keeps the defaults); `actuator_force_std` with
//! [`tune_observer_noise_with`] (§7.1 gives why not by default). The variant used online is the one whose encoder
//! channel is predicted best (the smallest encoder-innovation NLL), a score every variant
//! shares. Pure and deterministic: a fixed grid, a fixed order, ties to the first.
//!
//! The validation session (`validate`) is never an input: [`tune_observers`] refuses a run
//! of that name ([`TuningError::ValidationSession`]).

use flexlab_estimators::state_observer::{ObserverNoise, ObserverVariant};
use flexlab_model::ActuatorSample;
use serde::{Deserialize, Serialize};

use crate::design::{Design, DesignError, LawKind};
use crate::params::PipelineParams;

/// Name of the validation experiment: tuning on it would not be out of sample.
pub const VALIDATION_SESSION: &str = "validate";

/// Time skipped before innovations are scored (s): the steady-state gain assumes the
/// steady-state covariance, which the start from rest is not.
pub const SCORE_SKIP_TIME: f64 = 1.0;

/// Candidates of `actuator_force_std` (N): 0.63 mN … 0.2 N, half-decade steps.
pub const ACTUATOR_FORCE_GRID: [f64; 6] = [6.32e-4, 2e-3, 6.32e-3, 2e-2, 6.32e-2, 0.2];

/// Factors of the refinement around the coarse minimum: a quarter decade either side.
pub const REFINE: [f64; 3] = [0.562_341_325_190_349, 1.0, 1.778_279_410_038_923];

/// Encoder-innovation NLL differences (nats per sample) below this are ties, which go to the
/// variant with fewer outputs (`encoder`, then `arso`, then `arso-exact`): 1e-4 nats per
/// sample is about one nat over a 10 s run, no evidence for either.
pub const TIE: f64 = 1e-4;
/// Candidates of `reaction_std` (N) for `arso` and `arso-exact`: 1 mN … 10 N,
/// half-decade steps.
pub const REACTION_GRID: [f64; 9] = [1e-3, 3.16e-3, 1e-2, 3.16e-2, 0.1, 0.316, 1.0, 3.16, 10.0];

/// Errors of the tuning.
#[derive(Debug, thiserror::Error)]
pub enum TuningError {
    #[error(
        "observer noise tuning on `{0}`, the validation session: the validation would not be \
         out of sample (tune on an identification run, `excite`)"
    )]
    ValidationSession(String),
    #[error("observer noise tuning on `{name}`: {what}")]
    Run { name: String, what: String },
    #[error(
        "observer noise tuning of {variant}: no candidate noise model could be designed ({last})"
    )]
    NoCandidate {
        variant: ObserverVariant,
        last: String,
    },
}

/// The measured actuator signals of a run the noise is tuned on.
#[derive(Debug, Clone, Copy)]
pub struct TuningRun<'a> {
    /// Session (experiment) name, for the report; `validate` is refused.
    pub name: &'a str,
    /// Sampling period (s).
    pub ts: f64,
    /// Measured current per sample.
    pub current: &'a [f64],
    /// Encoder position per sample.
    pub position: &'a [f64],
    /// Drive velocity per sample.
    pub velocity: &'a [f64],
}

/// One candidate's score.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InnovationScore {
    /// Mean NLL per sample of all outputs' innovations, `½(ln det 2πS + νᵀS⁻¹ν)`.
    pub nll: f64,
    /// Mean NLL per sample of the encoder innovation alone, `½(ln 2πS₀₀ + ν₀²/S₀₀)`.
    pub encoder_nll: f64,
    /// Mean normalised innovation squared per output, `νᵀS⁻¹ν / outputs` (1 if consistent).
    pub nis: f64,
    /// RMS of the reaction-force innovation (N), 0 for `encoder`.
    pub reaction_innovation_rms: f64,
    /// Samples scored.
    pub samples: usize,
}

/// The tuned noise of one variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObserverTuning {
    /// Variant.
    pub variant: ObserverVariant,
    /// The noise model chosen (the grid point with the smallest `score.nll`).
    pub noise: ObserverNoise,
    /// Its score.
    pub score: InnovationScore,
    /// The default noise model's score on the same run, for comparison (`None` if it
    /// could not be designed).
    pub default_score: Option<InnovationScore>,
    /// The fields that were searched (the others are fixed).
    pub tuned: Vec<String>,
    /// Candidates scored.
    pub candidates: usize,
    /// Candidates whose design failed (skipped).
    pub failed: usize,
}

/// The tuning of every variant and the choice of the online one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TuningReport {
    /// The session tuned on (an identification run, never `validate`).
    pub tuned_on: String,
    /// Every variant's tuned noise.
    pub variants: Vec<ObserverTuning>,
    /// The variant used online: the smallest encoder-innovation NLL on `tuned_on`.
    pub used: ObserverVariant,
    /// Why (a sentence for the report).
    pub reason: String,
    /// The current sensor's noise estimated on `tuned_on` ([`current_noise_std`], A RMS).
    #[serde(default)]
    pub current_noise_std: Option<f64>,
    /// The tolerance of the observer's command input set from it:
    /// `COMMAND_TOLERANCE_SIGMAS·σ̂`, within `(0, current_limit]` (A).
    #[serde(default)]
    pub command_input_tolerance: Option<f64>,
}

/// The command-input tolerance in current-noise standard deviations (docs/method.md §7).
pub const COMMAND_TOLERANCE_SIGMAS: f64 = 5.0;

pub use flexlab_estimators::drive_current::current_noise_std;

impl TuningReport {
    /// The tuning of `variant`.
    pub fn get(&self, variant: ObserverVariant) -> Option<&ObserverTuning> {
        self.variants.iter().find(|t| t.variant == variant)
    }

    /// `params` with the used variant and its tuned noise.
    pub fn apply(&self, params: &PipelineParams) -> PipelineParams {
        let mut p = params.clone();
        p.observer = self.used;
        if let Some(t) = self.get(self.used) {
            p.noise = t.noise;
        }
        // Only where the command rule is on (a file that turned it off keeps it off).
        if let (Some(_), Some(t)) = (p.command_input_tolerance, self.command_input_tolerance) {
            p.command_input_tolerance = Some(t);
        }
        p
    }
}

/// Score one noise model: design from `params` (its observer and noise), replay `run` open
/// loop (the pipeline's DOB/RFOB/compensation as online) and accumulate the innovations
/// after [`SCORE_SKIP_TIME`].
pub fn score_noise(
    params: &PipelineParams,
    run: &TuningRun<'_>,
) -> Result<InnovationScore, DesignError> {
    let design = Design::new(params.clone())?;
    let ny = params.observer.outputs();
    let s = design
        .observer
        .innovation_covariance()
        .ok_or_else(|| DesignError::Params("observer without innovation covariance".into()))?;
    let s_inv = s
        .clone()
        .try_inverse()
        .ok_or_else(|| DesignError::Params("singular innovation covariance".into()))?;
    let ln_det = s.determinant().ln();
    let s00 = s[(0, 0)];
    let two_pi_ln = (2.0 * std::f64::consts::PI).ln();
    let mut pipe = design.pipeline(LawKind::Off, 0.0)?;
    let skip = (SCORE_SKIP_TIME / run.ts).round() as usize;
    let (mut quad, mut quad0, mut f2) = (0.0, 0.0, 0.0);
    let mut count = 0usize;
    for k in 0..run.current.len() {
        let sample = ActuatorSample {
            index: k as u64,
            time_ns: 0,
            current: run.current[k],
            position: run.position[k],
            velocity: run.velocity[k],
        };
        // The observer's input exactly as `Pipeline::step` forms it.
        let (_, _, input) = pipe.filters(&sample);
        if k >= skip {
            let nu = pipe.observer.innovation(&input);
            let mut q = 0.0;
            for r in 0..ny {
                for c in 0..ny {
                    q += nu[r] * s_inv[(r, c)] * nu[c];
                }
            }
            quad += q;
            quad0 += nu[0] * nu[0] / s00;
            if ny > 1 {
                f2 += nu[1] * nu[1];
            }
            count += 1;
        }
        pipe.observer.step(&input);
    }
    let n = count.max(1) as f64;
    Ok(InnovationScore {
        nll: 0.5 * (ny as f64 * two_pi_ln + ln_det + quad / n),
        encoder_nll: 0.5 * (two_pi_ln + s00.ln() + quad0 / n),
        nis: quad / n / ny as f64,
        reaction_innovation_rms: (f2 / n).sqrt(),
        samples: count,
    })
}

/// The candidate noise models of `variant` around `base` (module docs): `arso` and
/// `arso-exact` search `reaction_std` (their force output's noise) over [`REACTION_GRID`];
/// with `actuator` also `actuator_force_std` over [`ACTUATOR_FORCE_GRID`] (not the default:
/// docs/method.md §7.1 gives the measured reason). `process_force_std` and `position_std`
/// stay `base`'s. `encoder` without `actuator` has the one candidate `base`.
pub fn candidates(
    variant: ObserverVariant,
    base: ObserverNoise,
    actuator: bool,
) -> (Vec<ObserverNoise>, Vec<String>) {
    let force_output = variant != ObserverVariant::Encoder;
    let reaction: Vec<f64> = if force_output {
        REACTION_GRID.to_vec()
    } else {
        vec![base.reaction_std]
    };
    let act: Vec<f64> = if actuator {
        ACTUATOR_FORCE_GRID.to_vec()
    } else {
        vec![base.actuator_force_std]
    };
    let mut out = Vec::new();
    for &af in &act {
        for &r in &reaction {
            out.push(ObserverNoise {
                process_force_std: base.process_force_std,
                actuator_force_std: af,
                position_std: base.position_std,
                reaction_std: r,
            });
        }
    }
    let mut tuned = Vec::new();
    if actuator {
        tuned.push("actuator_force_std".to_string());
    }
    if force_output {
        tuned.push("reaction_std".to_string());
    }
    (out, tuned)
}

/// Tune one variant's noise on `run` (module docs).
pub fn tune_observer_noise(
    params: &PipelineParams,
    variant: ObserverVariant,
    run: &TuningRun<'_>,
) -> Result<ObserverTuning, TuningError> {
    tune_observer_noise_with(params, variant, run, false)
}

/// [`tune_observer_noise`], with `actuator`: also search `actuator_force_std`.
pub fn tune_observer_noise_with(
    params: &PipelineParams,
    variant: ObserverVariant,
    run: &TuningRun<'_>,
    actuator: bool,
) -> Result<ObserverTuning, TuningError> {
    check_run(run)?;
    let mut p = params.clone();
    p.observer = variant;
    let default_score = score_noise(&p, run).ok();
    let (coarse, tuned) = candidates(variant, params.noise, actuator);
    let mut best: Option<(ObserverNoise, InnovationScore)> = None;
    let mut failed = 0;
    let mut last = String::new();
    let mut scored = 0;
    let mut consider =
        |cands: &[ObserverNoise], best: &mut Option<(ObserverNoise, InnovationScore)>| {
            for noise in cands {
                p.noise = *noise;
                scored += 1;
                match score_noise(&p, run) {
                    Ok(s) if s.nll.is_finite() => {
                        if best.as_ref().is_none_or(|(_, b)| s.nll < b.nll) {
                            *best = Some((*noise, s));
                        }
                    }
                    Ok(s) => {
                        failed += 1;
                        last = format!("score {}", s.nll);
                    }
                    Err(e) => {
                        failed += 1;
                        last = e.to_string();
                    }
                }
            }
        };
    consider(&coarse, &mut best);
    // Refinement: quarter-decade steps around the coarse minimum, in every tuned field.
    if let Some((centre, _)) = best {
        let force_output = variant != ObserverVariant::Encoder;
        let act: &[f64] = if actuator { &REFINE } else { &REFINE[1..2] };
        let reac: &[f64] = if force_output { &REFINE } else { &REFINE[1..2] };
        let mut fine = Vec::new();
        for &da in act {
            for &dr in reac {
                if da == 1.0 && dr == 1.0 {
                    continue;
                }
                fine.push(ObserverNoise {
                    actuator_force_std: centre.actuator_force_std * da,
                    reaction_std: centre.reaction_std * dr,
                    ..centre
                });
            }
        }
        consider(&fine, &mut best);
    }
    let (noise, score) = best.ok_or(TuningError::NoCandidate { variant, last })?;
    Ok(ObserverTuning {
        variant,
        noise,
        score,
        default_score,
        tuned,
        candidates: scored,
        failed,
    })
}

fn check_run(run: &TuningRun<'_>) -> Result<(), TuningError> {
    if run.name == VALIDATION_SESSION {
        return Err(TuningError::ValidationSession(run.name.to_string()));
    }
    let n = run.current.len();
    let skip = (SCORE_SKIP_TIME / run.ts).round() as usize;
    if run.position.len() != n || run.velocity.len() != n {
        return Err(TuningError::Run {
            name: run.name.to_string(),
            what: "current, position and velocity differ in length".into(),
        });
    }
    if n <= 2 * skip {
        return Err(TuningError::Run {
            name: run.name.to_string(),
            what: format!("{n} samples: too short to score after {SCORE_SKIP_TIME} s"),
        });
    }
    Ok(())
}

/// Tune every variant on `run` and choose the online one (module docs).
pub fn tune_observers(
    params: &PipelineParams,
    run: &TuningRun<'_>,
) -> Result<TuningReport, TuningError> {
    check_run(run)?;
    let mut variants = Vec::new();
    for v in [
        ObserverVariant::Encoder,
        ObserverVariant::Arso,
        ObserverVariant::ArsoExact,
    ] {
        variants.push(tune_observer_noise(params, v, run)?);
    }
    // Strictly better by more than TIE, else the earlier (fewer outputs) stays.
    let mut used = &variants[0];
    for t in &variants[1..] {
        if t.score.encoder_nll < used.score.encoder_nll - TIE {
            used = t;
        }
    }
    let used = used.variant;
    let scores: Vec<String> = variants
        .iter()
        .map(|t| format!("{} {:.4}", t.variant, t.score.encoder_nll))
        .collect();
    let reason = format!(
        "{used}: the smallest encoder-innovation NLL on `{}` ({}; nats per sample, ties within \
         {TIE} to the variant with fewer outputs); an identification run: the validation run \
         does not choose",
        run.name,
        scores.join(", ")
    );
    let current_noise_std = current_noise_std(run.current);
    // A tolerance inside (0, limit]; the floor only guards a noise-free current (then the
    // command and the measurement agree exactly, and any positive tolerance will do).
    let command_input_tolerance = current_noise_std.map(|s| {
        (COMMAND_TOLERANCE_SIGMAS * s).clamp(1e-9 * params.current_limit, params.current_limit)
    });
    Ok(TuningReport {
        tuned_on: run.name.to_string(),
        variants,
        used,
        reason,
        current_noise_std,
        command_input_tolerance,
    })
}
