//! Action–reaction state observers (docs/method.md §7, paper eqs. 15–17): estimate every
//! mass's position and velocity from the actuator's current and encoder only.
//!
//! # Model
//!
//! Chain state `s = [x0, x1..xn, v0, v1..vn]` (`N = 2(n+1)` entries), continuous model
//! `ṡ = A·s + B·i` of a [`ChainModel`] (actuator mass `m̂`, force constant `k̂f`, links
//! `k_j`, `b_j`), discretised by zero-order hold: `Φ = e^{A·Ts}`, `Γ = ∫₀^Ts e^{Aτ}dτ·B`.
//! The current *measured* at sample `k` is the current that flowed over `[t_{k−1}, t_k)`
//! (docs/method.md §2), so it is the input that carries `s_{k−1}` to `s_k`:
//!
//! ```text
//! s_k = Φ·s_{k−1} + Γ·u_k + w_k,      u_k = i_k + f_comp,k / k̂f
//! ```
//!
//! `f_comp` is the known (identified) force on the mover besides `k̂f·i` and the chain,
//! `cogging(x0) − friction(v0)`, evaluated by the caller at sample `k` (0 when not
//! compensated). `w_k` is the process noise: a white force of standard deviation
//! `σ_F = process_force_std`, held over the sample, on **each** mass, plus
//! `σ_A = actuator_force_std` on the actuator alone (the unmodelled actuator forces):
//! `W_s = Γ_F·diag(σ_F² + σ_A², σ_F², …, σ_F²)·Γ_Fᵀ`, `Γ_F` the ZOH input matrix of
//! `B_F = [0; M⁻¹]` (one column per mass). On a chain whose only disturbances act on the
//! actuator, `σ_F ≪ σ_A` is the right model: with `σ_F = σ_A` every encoder deviation
//! caused by friction is partly blamed on the chain (several % errors on `lab`).
//!
//! # Observer ("current estimator" / filter form)
//!
//! ```text
//! ẑ_k⁻ = Φ_z·ẑ_{k−1} + Γ_z·u_k
//! ẑ_k  = ẑ_k⁻ + L·(y_k − C·ẑ_k⁻)
//! ```
//!
//! so the control law at sample `k` uses an estimate that already includes `y_k`. `z` is
//! the chain state augmented with the variant's output-model states (below); the output of
//! [`StateObserver::step`] is always the chain part `ŝ_k = [x̂0..x̂n, v̂0..v̂n]`.
//! `L = P⁻Cᵀ(CP⁻Cᵀ + V)⁻¹` is the steady-state Kalman filter gain (dual DARE on
//! `(Φ_zᵀ, Cᵀ, W_z, V)`, [`flexlab_model::riccati::steady_state_kalman`]); the estimation
//! error obeys `e_k = (I − L·C)·Φ_z·e_{k−1}`, whose eigenvalues (the same as those of the
//! predictor `Φ_z − Φ_z·L·C`) the [`DesignReport`] lists, with the spectral radius `ρ` and
//! the slowest time constant `τ = −Ts / ln ρ`. A design with `ρ ≥ 1` is an error.
//!
//! # Variants
//!
//! - [`ObserverVariant::Encoder`]: `y = x0`, `V = σ_x²` (`σ_x = position_std`, the
//!   quantisation `q/√12`). No augmented state.
//! - [`ObserverVariant::Arso`] (the paper's): `y = [x0, f̂_reac]`. `f̂_reac` is compared
//!   against the RFOB-low-passed reaction force, not the raw `C_f·s`: one augmented state
//!   `φ_k = a·φ_{k−1} + (1 − a)·C_f·s_k`, `a = e^{−g_reac·Ts}`,
//!   `C_f = k0·(e_x0 − e_x1) + b0·(e_v0 − e_v1)`, and `f̂_reac,k = φ_k + noise(σ_r)`,
//!   `V = diag(σ_x², σ_r²)`. This output model ignores the drive's velocity filter and the
//!   RFOB's timing, so `f̂_reac` is *not* `LPF(C_f·s)` on a real drive: with a small `σ_r`
//!   the observer trusts a wrong equation and its estimates get worse.
//! - [`ObserverVariant::ArsoExact`]: the output model of `f̂_reac` is the RFOB as it is
//!   computed (docs/method.md §5, [`crate::rfob::ReactionForceObserver::new`], the paper form),
//!   from the drive's pseudo-differentiated *encoder reading*:
//!
//!   ```text
//!   ȳ_k  = x0_k + ε_k                               encoder reading, ε = its noise
//!   vd_k = a_f·vd_{k−1} + (1 − a_f)·(ȳ_k − ȳ_{k−1})/Ts   drive velocity, a_f = e^{−g_f·Ts}
//!   ψ_k  = a·ψ_{k−1} + (1 − a)·(k̂f·u_k + γ·m̂·vd_k)      RFOB low-pass, current of [t_{k−1}, t_k)
//!   f̂_reac,k = ψ_k − γ·m̂·vd_k,    γ = (1 − a)/(a·Ts)
//!   ```
//!
//!   Augmented state `z = [s, ε, q, vd, ψ]` with `q_k = ȳ_{k−1}`, `ε_k` a white state of
//!   variance `σ_x²`; `y = [ȳ_k, f̂_reac,k] = C·z_k` *exactly*. (With compensation the RFOB
//!   must compensate the same force as `compensation_force`, so that its input is
//!   `k̂f·u_k`; without, both are 0. `m̂`, `k̂f` are the model's.)
//!
//!   Both outputs are then noise-free functions of `z`, and `f̂_reac,k − β·ȳ_k`
//!   (`β = −a·γ·m̂·(1 − a_f)/Ts`) is a function of `ȳ_{k−1}`, `vd_{k−1}`, `ψ_{k−1}` and
//!   `u_k` only: `f̂_reac` carries no information beyond the encoder and the current, and the
//!   exact-limit filter equals the `encoder` one. `V = 0` is singular, so the design is
//!   regularised (documented choice): the encoder variance is split, a fraction
//!   `(1 − ε_r²)` into the state `ε` (the noise the drive differentiates) and `ε_r²` as
//!   measurement noise (`ε_r = EXACT_SPLIT = 1e-2`), keeping the total `σ_x²`; the `f̂_reac`
//!   channel gets `max(σ_r, EXACT_REACTION_FLOOR)`. Both perturb the exact limit by
//!   `O(ε_r)`; the tests show `arso-exact` ≈ `encoder`.
//!
//! The DARE is solved in balanced coordinates (states scaled by the square root of a first
//! solution's diagonal, outputs by `√V`), which leaves the gain unchanged and keeps the
//! quantities of very different units (µm positions, N forces) well conditioned.
//!
//! # Noise defaults and what they give on `lab`
//!
//! [`ObserverNoise::default`]: `σ_F = 0.5 mN` on every mass, `σ_A = 20 mN` more on the
//! actuator (Coulomb 50 mN, cogging 30 mN, current noise `k̂f·2 mA ≈ 8 mN` act there),
//! `σ_x = 1 µm/√12`, `σ_r = 20 mN`. With the true `lab` model: `encoder` and `arso-exact`
//! have `ρ = 0.99960`, `τ = 2.5 s` (the slowest pair is a lightly damped chain mode the
//! encoder barely corrects; docs/method.md §7's `|λ| ≈ 0.998` corresponds to `σ_F ≈ 1 mN`,
//! `σ_A ≈ 10 mN`), `arso` `ρ = 0.99947`, `τ = 1.9 s`. Smaller `σ_F` trusts the chain
//! model more: more accurate on a perfect model, slower (`τ` up to the open-loop ~7 s).
//!
//! # Online step
//!
//! [`StateObserver::step`] is deterministic and allocation-free: flat row-major `Vec<f64>`
//! coefficient arrays prepared at design time and plain loops. [`ObserverCoefficients`]
//! holds every coefficient as exact `f64`; [`StateObserver::from_coefficients`] rebuilds an
//! observer that gives bit-identical outputs from the same inputs (replay).

use std::fmt;
use std::str::FromStr;

use flexlab_model::riccati::{discrete_eigenvalues, steady_state_kalman};
use flexlab_model::zoh::zoh;
use flexlab_model::{ChainModel, LinalgError, RigConfig};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::filters::{exact_gamma, pole};

mod kernel;
use kernel::{Kernel, Parts};

/// Fraction `ε_r` of the encoder noise standard deviation that the `arso-exact` design
/// keeps as measurement noise (the rest is the state the drive differentiates), so the
/// otherwise noise-free measurement is well posed (module docs).
pub const EXACT_SPLIT: f64 = 1e-2;

/// Smallest `f̂_reac` noise (N) the `arso-exact` design uses: its output model is exact, so a
/// zero `reaction_std` would make `V` singular (module docs).
pub const EXACT_REACTION_FLOOR: f64 = 1e-4;

/// Which outputs the observer uses and how it models `f̂_reac` (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ObserverVariant {
    /// The paper's: `y = [x0, f̂_reac]`, `f̂_reac` against `LPF_greac(C_f·ŝ)`.
    Arso,
    /// `y = x0` only.
    Encoder,
    /// `y = [x0, f̂_reac]` with the exact output model of the drive and the RFOB.
    ArsoExact,
}

impl ObserverVariant {
    /// All variants, in the order they are usually reported.
    pub const ALL: [ObserverVariant; 3] = [Self::Arso, Self::Encoder, Self::ArsoExact];

    /// The name used on the command line and in logs.
    pub fn name(self) -> &'static str {
        match self {
            Self::Arso => "arso",
            Self::Encoder => "encoder",
            Self::ArsoExact => "arso-exact",
        }
    }

    /// Number of augmented (output-model) states beyond the chain state.
    pub fn augmented_states(self) -> usize {
        match self {
            Self::Arso => 1,
            Self::Encoder => 0,
            Self::ArsoExact => 4,
        }
    }

    /// Number of measured outputs.
    pub fn outputs(self) -> usize {
        match self {
            Self::Encoder => 1,
            Self::Arso | Self::ArsoExact => 2,
        }
    }
}

impl fmt::Display for ObserverVariant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ObserverVariant {
    type Err = ObserverError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "arso" => Ok(Self::Arso),
            "encoder" => Ok(Self::Encoder),
            "arso-exact" => Ok(Self::ArsoExact),
            other => Err(ObserverError::UnknownVariant(other.to_string())),
        }
    }
}

/// Errors of the observer design and of rebuilding an observer from coefficients.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObserverError {
    /// A name that is not a variant.
    #[error("unknown observer variant `{0}` (known: arso, encoder, arso-exact)")]
    UnknownVariant(String),
    /// A design input out of range.
    #[error("invalid observer design input {what}: {why}")]
    InvalidInput {
        /// Which input.
        what: &'static str,
        /// Why it is invalid.
        why: String,
    },
    /// ZOH, Riccati or eigenvalue computation failed (e.g. an undetectable model).
    #[error("observer design: {0}")]
    Linalg(#[from] LinalgError),
    /// The error dynamics `(I − L·C)·Φ` are not asymptotically stable.
    #[error("observer error dynamics not stable: spectral radius {spectral_radius} ≥ 1")]
    Unstable {
        /// `max |λ|`.
        spectral_radius: f64,
    },
    /// The slowest error mode decays slower than the design allows.
    #[error("slowest observer error mode τ = {time_constant} s exceeds the limit {limit} s")]
    TooSlow {
        /// `τ = −Ts / ln ρ` (s).
        time_constant: f64,
        /// The limit (s).
        limit: f64,
    },
    /// Logged coefficients that do not describe an observer.
    #[error("invalid observer coefficients: {0}")]
    Coefficients(String),
}

/// Noise model of the Kalman design.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObserverNoise {
    /// Standard deviation (N) of the white force, held over each sample, on each mass
    /// (actuator and chain).
    pub process_force_std: f64,
    /// Standard deviation (N) of an additional white force on the actuator alone: the
    /// unmodelled actuator forces (friction and cogging left after compensation, current
    /// noise `k̂f·σ_i`), which the chain does not have. Variances add.
    pub actuator_force_std: f64,
    /// Standard deviation (m) of the encoder reading; `q/√12` for a quantum `q`.
    pub position_std: f64,
    /// Standard deviation (N) of `f̂_reac` about its output model (`arso`, `arso-exact`).
    pub reaction_std: f64,
}

impl ObserverNoise {
    /// Encoder quantum assumed by [`ObserverNoise::default`] (m).
    pub const DEFAULT_QUANTUM: f64 = 1e-6;

    /// Standard deviation `q/√12` of a uniform quantisation error of quantum `q`.
    pub fn quantisation_std(q: f64) -> f64 {
        q / 12f64.sqrt()
    }

    /// The defaults with the encoder quantum of a rig.
    pub fn for_rig(cfg: &RigConfig) -> Self {
        Self {
            position_std: Self::quantisation_std(cfg.encoder_resolution),
            ..Self::default()
        }
    }
}

impl Default for ObserverNoise {
    /// `process_force_std = 0.5 mN`, `actuator_force_std = 20 mN`,
    /// `position_std = 1 µm/√12`, `reaction_std = 20 mN`.
    fn default() -> Self {
        Self {
            process_force_std: 5e-4,
            actuator_force_std: 0.02,
            position_std: Self::quantisation_std(Self::DEFAULT_QUANTUM),
            reaction_std: 0.02,
        }
    }
}

/// Everything an observer design needs besides the model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObserverSpec {
    /// Which observer.
    pub variant: ObserverVariant,
    /// Sampling period `Ts` (s).
    pub ts: f64,
    /// RFOB corner `g_reac` (rad/s).
    pub g_reac: f64,
    /// Drive pseudo-differentiator corner `g_f` (rad/s).
    pub g_f: f64,
    /// Noise model of the Kalman design.
    pub noise: ObserverNoise,
    /// Reject a design whose slowest error time constant exceeds this (s); `None`: only
    /// stability (`ρ < 1`) is required.
    pub max_time_constant: Option<f64>,
}

impl ObserverSpec {
    /// The spec of a rig: its `Ts`, `g_reac`, `g_f`, and [`ObserverNoise::for_rig`].
    pub fn for_rig(cfg: &RigConfig, variant: ObserverVariant) -> Self {
        Self {
            variant,
            ts: cfg.ts,
            g_reac: cfg.g_reac,
            g_f: cfg.g_f,
            noise: ObserverNoise::for_rig(cfg),
            max_time_constant: None,
        }
    }
}

/// What the observer reads at sample `k`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ObserverInput {
    /// Measured current over `[t_{k−1}, t_k)` (A).
    pub current: f64,
    /// Encoder position `x0` at `t_k` (m).
    pub position: f64,
    /// Drive velocity at `t_k` (m/s). Not a measurement of any variant (`arso-exact`
    /// reconstructs it as a state); carried for logging and the caller's compensation.
    pub velocity: f64,
    /// RFOB output `f̂_reac` at `t_k` (N); read by `arso` and `arso-exact`.
    pub reaction_force: f64,
    /// Known force on the mover besides `k̂f·i` and the chain (N): identified
    /// `cogging − friction` at sample `k`, or 0.
    pub compensation_force: f64,
}

/// Eigenvalues of the error dynamics and what they mean.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DesignReport {
    /// Eigenvalues `[re, im]` of `(I − L·C)·Φ_z`, by decreasing modulus.
    pub eigenvalues: Vec<[f64; 2]>,
    /// `ρ = max |λ|`.
    pub spectral_radius: f64,
    /// `τ = −Ts / ln ρ` (s) of the slowest error mode.
    pub slowest_time_constant: f64,
    /// Relative residual of the dual DARE (balanced coordinates); `NaN` when rebuilt from
    /// coefficients.
    pub dare_relative_residual: f64,
}

impl DesignReport {
    fn from_error_dynamics(e: &DMatrix<f64>, ts: f64, residual: f64) -> Result<Self, LinalgError> {
        let mut eig: Vec<[f64; 2]> = discrete_eigenvalues(e)?
            .iter()
            .map(|l| [l.re, l.im])
            .collect();
        let modulus = |l: &[f64; 2]| l[0].hypot(l[1]);
        eig.sort_by(|x, y| modulus(y).total_cmp(&modulus(x)));
        let rho = eig.first().map(modulus).unwrap_or(0.0);
        let tau = if rho > 0.0 && rho < 1.0 {
            -ts / rho.ln()
        } else if rho >= 1.0 {
            f64::INFINITY
        } else {
            0.0
        };
        Ok(Self {
            eigenvalues: eig,
            spectral_radius: rho,
            slowest_time_constant: tau,
            dare_relative_residual: residual,
        })
    }
}

/// Every coefficient of an observer, exact, for the log and for replay.
///
/// Matrices are flat row-major: `phi` is `dim×dim`, `gamma` `dim`, `c` `outputs×dim`,
/// `l` `dim×outputs`. The chain estimate is `z[..2(n+1)]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObserverCoefficients {
    /// The variant (fixes the augmented-state layout and the outputs).
    pub variant: ObserverVariant,
    /// Number of chain masses `n`.
    pub n: usize,
    /// Augmented state dimension `2(n+1) + variant.augmented_states()`.
    pub dim: usize,
    /// Number of outputs.
    pub outputs: usize,
    /// Sampling period (s).
    pub ts: f64,
    /// Force constant `k̂f` (N/A) that converts `compensation_force` into current.
    pub kf: f64,
    /// `Φ_z`.
    pub phi: Vec<f64>,
    /// `Γ_z`.
    pub gamma: Vec<f64>,
    /// `C`.
    pub c: Vec<f64>,
    /// Filter gain `L`.
    pub l: Vec<f64>,
    /// Design data for the record (not used by the step): actuator mass `m̂` (kg).
    pub actuator_mass: f64,
    /// RFOB pole `a = e^{−g_reac·Ts}`.
    pub a_reac: f64,
    /// Drive pole `a_f = e^{−g_f·Ts}`.
    pub a_f: f64,
    /// RFOB `γ = (1 − a)/(a·Ts)`.
    pub rfob_gamma: f64,
    /// The noise model of the design.
    pub noise: ObserverNoise,
}

/// A designed state observer (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct StateObserver {
    variant: ObserverVariant,
    n: usize,
    chain_dim: usize,
    dim: usize,
    outputs: usize,
    ts: f64,
    kf: f64,
    phi: Vec<f64>,
    /// `Φ` column-major, for the per-sample product (same values as `phi`).
    phi_cols: Vec<f64>,
    gamma: Vec<f64>,
    c: Vec<f64>,
    l: Vec<f64>,
    /// The output is `x0` alone (`C = e_0`, one output): the fast innovation path.
    y_is_x0: bool,
    actuator_mass: f64,
    a_reac: f64,
    a_f: f64,
    rfob_gamma: f64,
    noise: ObserverNoise,
    report: DesignReport,
    /// Predicted innovation covariance `S = C·P⁻·Cᵀ + V` (`outputs×outputs`, row-major) of
    /// the design; empty when rebuilt from coefficients (not logged).
    innovation_cov: Vec<f64>,
    z: Vec<f64>,
    prior: Vec<f64>,
    /// The fixed-size update for the common dimensions (built from the fields above).
    kernel: Kernel,
}

/// Indices of the augmented states of `arso-exact` relative to the chain dimension.
const EXACT_NOISE: usize = 0;
const EXACT_PREV_READING: usize = 1;
const EXACT_DRIVE_VELOCITY: usize = 2;
const EXACT_RFOB_LPF: usize = 3;

fn invalid(what: &'static str, why: impl Into<String>) -> ObserverError {
    ObserverError::InvalidInput {
        what,
        why: why.into(),
    }
}

fn diag2(a: f64, b: f64) -> DMatrix<f64> {
    DMatrix::from_row_slice(2, 2, &[a, 0.0, 0.0, b])
}

fn flat(m: &DMatrix<f64>) -> Vec<f64> {
    let mut v = Vec::with_capacity(m.len());
    for r in 0..m.nrows() {
        for c in 0..m.ncols() {
            v.push(m[(r, c)]);
        }
    }
    v
}

/// The augmented design model `z_k = Φ_z z_{k−1} + Γ_z u_k + G·[w_k; ν_k]`,
/// `y_k = C z_k + noise(V)`.
#[derive(Debug, Clone)]
struct DesignModel {
    phi: DMatrix<f64>,
    gamma: DMatrix<f64>,
    w: DMatrix<f64>,
    c: DMatrix<f64>,
    v: DMatrix<f64>,
}

fn check_spec(model: &ChainModel, spec: &ObserverSpec) -> Result<(), ObserverError> {
    let positive = [
        ("ts", spec.ts),
        ("g_reac", spec.g_reac),
        ("g_f", spec.g_f),
        ("model.actuator_mass", model.actuator_mass),
        ("model.kf", model.kf),
        ("noise.process_force_std", spec.noise.process_force_std),
        ("noise.position_std", spec.noise.position_std),
    ];
    let a_std = spec.noise.actuator_force_std;
    if !(a_std.is_finite() && a_std >= 0.0) {
        return Err(invalid(
            "noise.actuator_force_std",
            format!("{a_std} must be finite and ≥ 0"),
        ));
    }
    for (what, v) in positive {
        if !(v.is_finite() && v > 0.0) {
            return Err(invalid(what, format!("{v} must be finite and > 0")));
        }
    }
    let r = spec.noise.reaction_std;
    match spec.variant {
        ObserverVariant::Arso if !(r.is_finite() && r > 0.0) => {
            return Err(invalid(
                "noise.reaction_std",
                format!("{r} must be finite and > 0 for arso"),
            ))
        }
        _ if !(r.is_finite() && r >= 0.0) => {
            return Err(invalid("noise.reaction_std", format!("{r} must be ≥ 0")))
        }
        _ => {}
    }
    let n = model.n();
    if n == 0 && spec.variant != ObserverVariant::Encoder {
        // A rigid axis (docs/method.md §7): no link, so no reaction force to observe.
        return Err(invalid(
            "variant",
            format!(
                "`{}` observes the reaction force of a chain; a rigid axis (no chain masses) \
                 has none: use `encoder`",
                spec.variant.name()
            ),
        ));
    }
    if model.chain.stiffness.len() != n || model.chain.damping.len() != n {
        return Err(invalid(
            "model.chain",
            format!(
                "{n} masses, {} stiffness, {} damping values (need n of each)",
                model.chain.stiffness.len(),
                model.chain.damping.len()
            ),
        ));
    }
    let all_finite = model
        .chain
        .masses
        .iter()
        .chain(&model.chain.stiffness)
        .chain(&model.chain.damping)
        .all(|x| x.is_finite());
    if !all_finite || model.chain.masses.iter().any(|&m| m <= 0.0) {
        return Err(invalid(
            "model.chain",
            "masses must be finite and > 0, links finite",
        ));
    }
    if let Some(t) = spec.max_time_constant {
        if t.is_nan() || t <= 0.0 {
            return Err(invalid("max_time_constant", format!("{t} must be > 0")));
        }
    }
    Ok(())
}

/// Build `(Φ_z, Γ_z, W_z, C, V)` of a variant (module docs).
fn design_model(model: &ChainModel, spec: &ObserverSpec) -> Result<DesignModel, ObserverError> {
    let n = model.n();
    let p = n + 1;
    let big_n = 2 * p;
    let ts = spec.ts;
    let disc = zoh(&model.a_matrix(), &model.b_matrix(), ts)?;
    // Forces on each mass: B_F = [0; M⁻¹].
    let mut b_force = DMatrix::zeros(big_n, p);
    b_force[(p, 0)] = 1.0 / model.actuator_mass;
    for j in 0..n {
        b_force[(p + 1 + j, 1 + j)] = 1.0 / model.chain.masses[j];
    }
    let gamma_force = zoh(&model.a_matrix(), &b_force, ts)?.gamma;

    let aug = spec.variant.augmented_states();
    let nz = big_n + aug;
    // Extended columns: [z_{k−1} (nz) | u_k (1) | w_k (p forces) | ν_k (1)].
    let col_u = nz;
    let col_w = nz + 1;
    let col_nu = nz + 1 + p;
    let ext = nz + p + 2;
    let mut t = DMatrix::<f64>::zeros(nz, ext);
    for i in 0..big_n {
        for j in 0..big_n {
            t[(i, j)] = disc.phi[(i, j)];
        }
        t[(i, col_u)] = disc.gamma[(i, 0)];
        for f in 0..p {
            t[(i, col_w + f)] = gamma_force[(i, f)];
        }
    }
    let sx = spec.noise.position_std;
    let a = pole(spec.g_reac, ts);
    let gm = exact_gamma(a, ts) * model.actuator_mass;
    let mut q_noise = DMatrix::<f64>::zeros(p + 1, p + 1);
    for f in 0..p {
        q_noise[(f, f)] = spec.noise.process_force_std.powi(2);
    }
    q_noise[(0, 0)] += spec.noise.actuator_force_std.powi(2);
    let cf = model.c_reaction();
    let (c, v) = match spec.variant {
        ObserverVariant::Encoder => {
            let mut c = DMatrix::zeros(1, nz);
            c[(0, 0)] = 1.0;
            (c, DMatrix::from_element(1, 1, sx * sx))
        }
        ObserverVariant::Arso => {
            // φ_k = a·φ_{k−1} + (1 − a)·C_f·s_k, s_k from the rows above.
            let phi_i = big_n;
            let mut row = t.row(0).clone_owned() * 0.0;
            for j in 0..big_n {
                if cf[j] != 0.0 {
                    row += t.row(j) * cf[j];
                }
            }
            row *= 1.0 - a;
            row[phi_i] += a;
            t.set_row(phi_i, &row);
            let mut c = DMatrix::zeros(2, nz);
            c[(0, 0)] = 1.0;
            c[(1, phi_i)] = 1.0;
            let sr = spec.noise.reaction_std;
            (c, diag2(sx * sx, sr * sr))
        }
        ObserverVariant::ArsoExact => {
            let a_f = pole(spec.g_f, ts);
            let e_i = big_n + EXACT_NOISE;
            let q_i = big_n + EXACT_PREV_READING;
            let vd_i = big_n + EXACT_DRIVE_VELOCITY;
            let psi_i = big_n + EXACT_RFOB_LPF;
            // ε_k = ν_k
            t[(e_i, col_nu)] = 1.0;
            // q_k = ȳ_{k−1} = x0_{k−1} + ε_{k−1}
            t[(q_i, 0)] = 1.0;
            t[(q_i, e_i)] = 1.0;
            // ȳ_k = x0_k + ε_k (rows of s_k and ε_k)
            let ybar = t.row(0) + t.row(e_i);
            // vd_k = a_f·vd_{k−1} + (1 − a_f)/Ts·(ȳ_k − q_k)
            let mut vd = (ybar - t.row(q_i)) * ((1.0 - a_f) / ts);
            vd[vd_i] += a_f;
            t.set_row(vd_i, &vd);
            // ψ_k = a·ψ_{k−1} + (1 − a)·(k̂f·u_k + γ·m̂·vd_k)
            let mut psi = t.row(vd_i) * gm;
            psi[col_u] += model.kf;
            psi *= 1.0 - a;
            psi[psi_i] += a;
            t.set_row(psi_i, &psi);
            let mut c = DMatrix::zeros(2, nz);
            c[(0, 0)] = 1.0;
            c[(0, e_i)] = 1.0;
            c[(1, psi_i)] = 1.0;
            c[(1, vd_i)] = -gm;
            let split = EXACT_SPLIT * EXACT_SPLIT;
            q_noise[(p, p)] = (1.0 - split) * sx * sx;
            let sr = spec.noise.reaction_std.max(EXACT_REACTION_FLOOR);
            (c, diag2(split * sx * sx, sr * sr))
        }
    };
    let phi = t.columns(0, nz).into_owned();
    let gamma = t.columns(col_u, 1).into_owned();
    let g = t.columns(col_w, p + 1).into_owned();
    let mut w = &g * q_noise * g.transpose();
    // Exact symmetry for the DARE's check.
    let wt = w.transpose();
    w = (&w + wt) * 0.5;
    Ok(DesignModel {
        phi,
        gamma,
        w,
        c,
        v,
    })
}

/// Steady-state Kalman filter gain `L` of `(Φ, C, W, V)` solved in balanced coordinates;
/// returns `(L, P⁻, relative residual)` in the original coordinates.
fn balanced_kalman(
    phi: &DMatrix<f64>,
    c: &DMatrix<f64>,
    w: &DMatrix<f64>,
    v: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>, f64), ObserverError> {
    let nz = phi.nrows();
    let ny = c.nrows();
    // Outputs scaled to unit noise; states first by √diag(W) (floored), then by √diag(P⁻)
    // of that first solution.
    let ey: Vec<f64> = (0..ny).map(|r| v[(r, r)].sqrt()).collect();
    let wmax = (0..nz).map(|i| w[(i, i)]).fold(0.0, f64::max);
    let mut dx: Vec<f64> = (0..nz)
        .map(|i| w[(i, i)].max(1e-12 * wmax).sqrt())
        .collect();
    let mut out = None;
    for _pass in 0..2 {
        // z' = D⁻¹ z: Φ' = D⁻¹ΦD, C' = E⁻¹CD, W' = D⁻¹WD⁻¹, V' = E⁻¹VE⁻¹.
        let phi_s = DMatrix::from_fn(nz, nz, |i, j| phi[(i, j)] * dx[j] / dx[i]);
        let c_s = DMatrix::from_fn(ny, nz, |r, j| c[(r, j)] * dx[j] / ey[r]);
        let mut w_s = DMatrix::from_fn(nz, nz, |i, j| w[(i, j)] / (dx[i] * dx[j]));
        let mut v_s = DMatrix::from_fn(ny, ny, |r, q| v[(r, q)] / (ey[r] * ey[q]));
        let wt = w_s.transpose();
        w_s = (&w_s + wt) * 0.5;
        let vt = v_s.transpose();
        v_s = (&v_s + vt) * 0.5;
        let kg = steady_state_kalman(&phi_s, &c_s, &w_s, &v_s)?;
        // L = D·L'·E⁻¹, P = D·P'·D.
        let l = DMatrix::from_fn(nz, ny, |i, r| kg.l_filter[(i, r)] * dx[i] / ey[r]);
        let p = DMatrix::from_fn(nz, nz, |i, j| kg.p_pred[(i, j)] * dx[i] * dx[j]);
        let next: Vec<f64> = (0..nz)
            .map(|i| {
                let d = p[(i, i)];
                if d.is_finite() && d > 0.0 {
                    d.sqrt()
                } else {
                    dx[i]
                }
            })
            .collect();
        out = Some((l, p, kg.relative_residual));
        dx = next;
    }
    out.ok_or(ObserverError::Coefficients("no Kalman pass".into()))
}

/// `prior = Γ·u + Σ_j Φ[:, j]·z_j` for any dimension (Φ column-major).
#[inline]
fn predict(phi_cols: &[f64], gamma: &[f64], z: &[f64], u: f64, prior: &mut [f64]) {
    let d = prior.len();
    for (p, &g) in prior.iter_mut().zip(gamma) {
        *p = g * u;
    }
    for (col, &zj) in phi_cols.chunks_exact(d).zip(z) {
        for (p, &a) in prior.iter_mut().zip(col) {
            *p += a * zj;
        }
    }
}

/// Whether the output matrix is the single row `e_0` (the encoder alone).
fn output_is_x0(c: &[f64], outputs: usize) -> bool {
    outputs == 1 && c.first() == Some(&1.0) && c[1..].iter().all(|&x| x == 0.0)
}

/// The columns of a row-major `d×d` matrix, one after the other.
fn columns_of(row_major: &[f64], d: usize) -> Vec<f64> {
    let mut out = vec![0.0; d * d];
    for i in 0..d {
        for j in 0..d {
            out[j * d + i] = row_major[i * d + j];
        }
    }
    out
}

impl StateObserver {
    /// Design an observer for `model` (module docs): ZOH, the variant's augmented output
    /// model, the steady-state Kalman filter gain and the error-dynamics check.
    ///
    /// Errors: invalid inputs, a DARE without stabilising solution (an undetectable model,
    /// e.g. a chain mass not connected to the actuator), error dynamics with `ρ ≥ 1`, or
    /// slower than `spec.max_time_constant`.
    pub fn design(model: &ChainModel, spec: &ObserverSpec) -> Result<Self, ObserverError> {
        check_spec(model, spec)?;
        let dm = design_model(model, spec)?;
        let (l, p_pred, residual) = balanced_kalman(&dm.phi, &dm.c, &dm.w, &dm.v)?;
        let s_cov = &dm.c * &p_pred * dm.c.transpose() + &dm.v;
        let nz = dm.phi.nrows();
        let e = (DMatrix::identity(nz, nz) - &l * &dm.c) * &dm.phi;
        let report = DesignReport::from_error_dynamics(&e, spec.ts, residual)?;
        if report.spectral_radius.is_nan() || report.spectral_radius >= 1.0 {
            return Err(ObserverError::Unstable {
                spectral_radius: report.spectral_radius,
            });
        }
        if let Some(limit) = spec.max_time_constant {
            if report.slowest_time_constant > limit {
                return Err(ObserverError::TooSlow {
                    time_constant: report.slowest_time_constant,
                    limit,
                });
            }
        }
        let a_reac = pole(spec.g_reac, spec.ts);
        let mut obs = Self {
            variant: spec.variant,
            n: model.n(),
            chain_dim: model.dim(),
            dim: nz,
            outputs: dm.c.nrows(),
            ts: spec.ts,
            kf: model.kf,
            phi: flat(&dm.phi),
            phi_cols: columns_of(&flat(&dm.phi), nz),
            gamma: flat(&dm.gamma),
            c: flat(&dm.c),
            y_is_x0: output_is_x0(&flat(&dm.c), dm.c.nrows()),
            l: flat(&l),
            actuator_mass: model.actuator_mass,
            a_reac,
            a_f: pole(spec.g_f, spec.ts),
            rfob_gamma: exact_gamma(a_reac, spec.ts),
            noise: spec.noise,
            report,
            innovation_cov: flat(&s_cov),
            z: vec![0.0; nz],
            prior: vec![0.0; nz],
            kernel: Kernel::General,
        };
        obs.build_kernel();
        obs.reset_to(0.0);
        Ok(obs)
    }

    /// Rebuild an observer from logged coefficients; it gives bit-identical outputs to the
    /// one that produced them for the same inputs (after the same `reset_to`). The report
    /// is recomputed from `Φ`, `C`, `L` (its DARE residual is `NaN`).
    pub fn from_coefficients(c: &ObserverCoefficients) -> Result<Self, ObserverError> {
        let bad = |why: String| ObserverError::Coefficients(why);
        let chain_dim = 2 * (c.n + 1);
        // n = 0 (a rigid axis) only for `encoder`: the other variants observe a reaction force.
        let rigid_ok = c.n > 0 || c.variant == ObserverVariant::Encoder;
        if !rigid_ok || c.dim != chain_dim + c.variant.augmented_states() {
            return Err(bad(format!(
                "{} with n = {} needs dim {}, got {}",
                c.variant,
                c.n,
                chain_dim + c.variant.augmented_states(),
                c.dim
            )));
        }
        if c.outputs != c.variant.outputs() {
            return Err(bad(format!(
                "{} has {} outputs, got {}",
                c.variant,
                c.variant.outputs(),
                c.outputs
            )));
        }
        let (d, y) = (c.dim, c.outputs);
        for (what, v, len) in [
            ("phi", &c.phi, d * d),
            ("gamma", &c.gamma, d),
            ("c", &c.c, y * d),
            ("l", &c.l, d * y),
        ] {
            if v.len() != len {
                return Err(bad(format!("{what} has {} entries, need {len}", v.len())));
            }
            if !v.iter().all(|x| x.is_finite()) {
                return Err(bad(format!("{what} has non-finite entries")));
            }
        }
        if !(c.ts.is_finite() && c.ts > 0.0 && c.kf.is_finite() && c.kf != 0.0) {
            return Err(bad(format!("ts = {}, kf = {} invalid", c.ts, c.kf)));
        }
        let phi = DMatrix::from_row_slice(d, d, &c.phi);
        let cm = DMatrix::from_row_slice(y, d, &c.c);
        let l = DMatrix::from_row_slice(d, y, &c.l);
        let e = (DMatrix::identity(d, d) - &l * &cm) * &phi;
        let report = DesignReport::from_error_dynamics(&e, c.ts, f64::NAN)?;
        let mut obs = Self {
            variant: c.variant,
            n: c.n,
            chain_dim,
            dim: d,
            outputs: y,
            ts: c.ts,
            kf: c.kf,
            phi: c.phi.clone(),
            phi_cols: columns_of(&c.phi, d),
            gamma: c.gamma.clone(),
            c: c.c.clone(),
            y_is_x0: output_is_x0(&c.c, y),
            l: c.l.clone(),
            actuator_mass: c.actuator_mass,
            a_reac: c.a_reac,
            a_f: c.a_f,
            rfob_gamma: c.rfob_gamma,
            noise: c.noise,
            report,
            innovation_cov: Vec::new(),
            z: vec![0.0; d],
            prior: vec![0.0; d],
            kernel: Kernel::General,
        };
        obs.build_kernel();
        obs.reset_to(0.0);
        Ok(obs)
    }

    /// Every coefficient, exact (for the log).
    pub fn coefficients(&self) -> ObserverCoefficients {
        ObserverCoefficients {
            variant: self.variant,
            n: self.n,
            dim: self.dim,
            outputs: self.outputs,
            ts: self.ts,
            kf: self.kf,
            phi: self.phi.clone(),
            gamma: self.gamma.clone(),
            c: self.c.clone(),
            l: self.l.clone(),
            actuator_mass: self.actuator_mass,
            a_reac: self.a_reac,
            a_f: self.a_f,
            rfob_gamma: self.rfob_gamma,
            noise: self.noise,
        }
    }

    /// (Re)build the fixed-size kernel from the stored coefficients.
    fn build_kernel(&mut self) {
        self.kernel = Kernel::new(
            self.dim,
            &Parts {
                phi_cols: &self.phi_cols,
                gamma: &self.gamma,
                c: &self.c,
                l: &self.l,
                outputs: self.outputs,
                y_is_x0: self.y_is_x0,
            },
        );
    }

    /// Initialise at rest at `position`: every `x̂_j = position`, every `v̂_j = 0`, the
    /// low-passed reaction force 0; for `arso-exact` the previous encoder reading is
    /// `position` and the drive velocity 0 (a drive started at rest). The next
    /// [`StateObserver::step`] takes the sample after the one `position` was read at.
    pub fn reset_to(&mut self, position: f64) {
        self.z.iter_mut().for_each(|x| *x = 0.0);
        let p = self.n + 1;
        self.z[..p].iter_mut().for_each(|x| *x = position);
        if self.variant == ObserverVariant::ArsoExact {
            self.z[self.chain_dim + EXACT_PREV_READING] = position;
        }
    }

    /// One sample: `ẑ⁻ = Φ_z·ẑ + Γ_z·u`, `u = i + f_comp/k̂f`, `ẑ = ẑ⁻ + L·(y − C·ẑ⁻)`;
    /// returns the chain estimate `[x̂0..x̂n, v̂0..v̂n]`. Allocation-free.
    #[inline]
    pub fn step(&mut self, input: &ObserverInput) -> &[f64] {
        let u = input.current + input.compensation_force / self.kf;
        let y = [input.position, input.reaction_force];
        match &self.kernel {
            Kernel::Fixed8(k) => {
                if let Ok(z) = <&mut [f64; 8]>::try_from(self.z.as_mut_slice()) {
                    k.step(z, u, y);
                    return &self.z[..self.chain_dim];
                }
            }
            Kernel::Fixed9(k) => {
                if let Ok(z) = <&mut [f64; 9]>::try_from(self.z.as_mut_slice()) {
                    k.step(z, u, y);
                    return &self.z[..self.chain_dim];
                }
            }
            Kernel::Fixed12(k) => {
                if let Ok(z) = <&mut [f64; 12]>::try_from(self.z.as_mut_slice()) {
                    k.step(z, u, y);
                    return &self.z[..self.chain_dim];
                }
            }
            Kernel::General => {}
        }
        self.step_general(u, y)
    }

    /// [`StateObserver::step`] for any dimension, on the slices.
    fn step_general(&mut self, u: f64, y: [f64; 2]) -> &[f64] {
        let d = self.dim;
        // Column by column (`prior += Φ[:, j]·z_j`): the rows accumulate independently,
        // so the products pipeline instead of forming one long dependency chain per row.
        // The summation order is fixed, so the result is the same bits every time.
        predict(&self.phi_cols, &self.gamma, &self.z, u, &mut self.prior);
        if self.y_is_x0 {
            // y = x0 alone (`encoder`): the innovation is one subtraction.
            let innov = y[0] - self.prior[0];
            for ((z, &p), &l) in self.z.iter_mut().zip(&self.prior).zip(&self.l) {
                *z = p + l * innov;
            }
            return &self.z[..self.chain_dim];
        }
        let mut innov = [0.0f64; 2];
        for (r, inn) in innov.iter_mut().enumerate().take(self.outputs) {
            let row = &self.c[r * d..(r + 1) * d];
            // Two interleaved partial sums: shorter dependency chains, fixed order.
            let (mut even, mut odd) = (0.0, 0.0);
            let mut pairs = row.chunks_exact(2).zip(self.prior.chunks_exact(2));
            for (c, z) in &mut pairs {
                even += c[0] * z[0];
                odd += c[1] * z[1];
            }
            if d % 2 == 1 {
                even += row[d - 1] * self.prior[d - 1];
            }
            *inn = y[r] - (even + odd);
        }
        let ny = self.outputs;
        for i in 0..d {
            let mut acc = self.prior[i];
            for (r, inn) in innov.iter().enumerate().take(ny) {
                acc += self.l[i * ny + r] * inn;
            }
            self.z[i] = acc;
        }
        &self.z[..self.chain_dim]
    }

    /// A time update without a measurement update (docs/method.md §7.2), for a sample
    /// whose measurement is missing: `ẑ_k = ẑ_k⁻ = Φ_z·ẑ_{k−1} + Γ_z·u_k`,
    /// `u_k = current + compensation_force/k̂f`, the current assumed to have flowed over
    /// `[t_{k−1}, t_k)` (a logged or held command). The model carries the estimate one
    /// sample on; the output-model states of `arso` and `arso-exact` are carried by the
    /// same `Φ_z`. Returns the chain estimate. Allocation-free, no I/O; the arithmetic of
    /// the prediction in [`StateObserver::step`].
    pub fn predict(&mut self, current: f64, compensation_force: f64) -> &[f64] {
        let u = current + compensation_force / self.kf;
        predict(&self.phi_cols, &self.gamma, &self.z, u, &mut self.prior);
        self.z.copy_from_slice(&self.prior);
        &self.z[..self.chain_dim]
    }

    /// Initialise with every mass at `position` moving at `velocity` (the chain at rest
    /// relative to the mover: no deflection, so the low-passed reaction force of `arso` is
    /// 0); for `arso-exact` the previous encoder reading is `position` and the drive
    /// velocity `velocity`. [`StateObserver::reset_to`] is `velocity = 0`. The restart of
    /// replay after a long gap (docs/method.md §7.2).
    pub fn reset_to_motion(&mut self, position: f64, velocity: f64) {
        self.reset_to(position);
        let p = self.n + 1;
        self.z[p..2 * p].iter_mut().for_each(|v| *v = velocity);
        if self.variant == ObserverVariant::ArsoExact {
            self.z[self.chain_dim + EXACT_DRIVE_VELOCITY] = velocity;
        }
    }

    /// The smallest `|s|` (rad/s) over the oscillatory eigenvalues of the chain model `Φ`
    /// (`λ = e^{s·Ts}`, `Im λ ≠ 0`): the chain's lowest free mode, which bounds how far the
    /// model may predict without a measurement (docs/method.md §7.2). `None` without an
    /// oscillatory mode or when the eigenvalues cannot be computed.
    pub fn lowest_mode(&self) -> Option<f64> {
        let (d, m) = (self.dim, self.chain_dim);
        let block = DMatrix::from_fn(m, m, |i, j| self.phi[i * d + j]);
        let eig = discrete_eigenvalues(&block).ok()?;
        eig.iter()
            .filter(|l| l.im != 0.0 && l.norm() > 0.0)
            .map(|l| l.ln().norm() / self.ts)
            .filter(|w| w.is_finite() && *w > 0.0)
            .min_by(f64::total_cmp)
    }

    /// The current chain estimate `[x̂0..x̂n, v̂0..v̂n]`.
    pub fn estimate(&self) -> &[f64] {
        &self.z[..self.chain_dim]
    }

    /// The whole augmented estimate `ẑ` (chain state, then the variant's output states).
    pub fn augmented_state(&self) -> &[f64] {
        &self.z
    }

    /// Set the whole augmented state (e.g. the logged initial state of an online run).
    pub fn set_augmented_state(&mut self, z: &[f64]) -> Result<(), ObserverError> {
        if z.len() != self.z.len() || z.iter().any(|x| !x.is_finite()) {
            return Err(ObserverError::Coefficients(format!(
                "augmented state has {} entries (need {}) or a non-finite entry",
                z.len(),
                self.z.len()
            )));
        }
        self.z.copy_from_slice(z);
        Ok(())
    }

    /// The variant.
    pub fn variant(&self) -> ObserverVariant {
        self.variant
    }

    /// The design report (eigenvalues, spectral radius, slowest time constant).
    pub fn report(&self) -> &DesignReport {
        &self.report
    }

    /// Number of chain masses `n`.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The predicted innovation covariance `S = C·P⁻·Cᵀ + V` (`outputs×outputs`) of the
    /// steady-state filter, `None` for an observer rebuilt from coefficients (they do not
    /// hold `P⁻`). Used to score noise models by the innovations' likelihood
    /// (docs/method.md §7.1).
    pub fn innovation_covariance(&self) -> Option<DMatrix<f64>> {
        (self.innovation_cov.len() == self.outputs * self.outputs)
            .then(|| DMatrix::from_row_slice(self.outputs, self.outputs, &self.innovation_cov))
    }

    /// The innovation `y_k − C·(Φ_z·ẑ_{k−1} + Γ_z·u_k)` that the next
    /// [`StateObserver::step`] with `input` would apply (entries past
    /// [`ObserverVariant::outputs`] are 0). Does not change the observer; the general loop,
    /// so not bit-for-bit the kernel's (it is a score, not an estimate).
    pub fn innovation(&self, input: &ObserverInput) -> [f64; 2] {
        let u = input.current + input.compensation_force / self.kf;
        let y = [input.position, input.reaction_force];
        let d = self.dim;
        let mut prior = vec![0.0; d];
        predict(&self.phi_cols, &self.gamma, &self.z, u, &mut prior);
        let mut innov = [0.0; 2];
        for (r, inn) in innov.iter_mut().enumerate().take(self.outputs) {
            let row = &self.c[r * d..(r + 1) * d];
            let cz: f64 = row.iter().zip(&prior).map(|(c, z)| c * z).sum();
            *inn = y[r] - cz;
        }
        innov
    }

    /// The filter gain `L` (`dim×outputs`) as a matrix.
    pub fn gain(&self) -> DMatrix<f64> {
        DMatrix::from_row_slice(self.dim, self.outputs, &self.l)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexlab_model::config::ChainParams;

    fn lab_model() -> (RigConfig, ChainModel) {
        let cfg = RigConfig::lab();
        let m = ChainModel::true_model(&cfg);
        (cfg, m)
    }

    /// The `sim` preset's `arso-exact` design is a Riccati problem whose relative residual
    /// rounding keeps just above `1e-12` (it is accepted on its backward error,
    /// `flexlab_model::riccati`): its filter gain agrees with a second algorithm, the
    /// Kalman covariance recursion `P⁻ ← ΦP⁻Φᵀ + W − ΦP⁻Cᵀ(CP⁻Cᵀ + V)⁻¹CP⁻Φᵀ` run from
    /// `P⁻ = W` until the gain stops changing, and the error dynamics are stable.
    #[test]
    fn sim_arso_exact_gain_matches_the_covariance_recursion() {
        let cfg = RigConfig::sim();
        let model = ChainModel::true_model(&cfg);
        let spec = ObserverSpec::for_rig(&cfg, ObserverVariant::ArsoExact);
        let dm = design_model(&model, &spec).unwrap();
        let (l, _, residual) = balanced_kalman(&dm.phi, &dm.c, &dm.w, &dm.v).unwrap();
        let mut p = dm.w.clone();
        let mut l_old = DMatrix::zeros(l.nrows(), l.ncols());
        let mut steps = 0;
        let l_rec = loop {
            let s = &dm.c * &p * dm.c.transpose() + &dm.v;
            let l_k = &p * dm.c.transpose() * s.clone().try_inverse().unwrap();
            let next = &dm.phi * (&p - &l_k * &dm.c * &p) * dm.phi.transpose() + &dm.w;
            p = (&next + next.transpose()) * 0.5;
            steps += 1;
            if (&l_k - &l_old).amax() <= 1e-14 * l_k.amax() || steps == 200_000 {
                break l_k;
            }
            l_old = l_k;
        };
        let err = (&l - &l_rec).amax() / l_rec.amax();
        println!("sim arso-exact: DARE residual {residual:.2e}, L vs recursion ({steps} steps) {err:.2e}");
        assert!(steps < 200_000, "the recursion did not settle");
        assert!(err <= 1e-6, "{err}");
        assert!(StateObserver::design(&model, &spec).is_ok());
    }

    /// The time update alone carries the chain as Newton says: from rest at `p` under a
    /// held force `F = k̂f·i + f_comp` for `g` samples (`t = g·Ts`), internal spring and
    /// damper forces cancel, so the momentum is `Σ m_j·v̂_j = F·t` and the centre of mass
    /// `Σ m_j·x̂_j / M = p + F·t²/(2M)`, exactly for the ZOH model, whatever the variant.
    #[test]
    fn prediction_alone_conserves_momentum_under_a_held_force() {
        let (cfg, model) = lab_model();
        let p = 0.012;
        let (i, f_comp, g) = (0.3, -0.02, 40u32);
        let masses: Vec<f64> = std::iter::once(model.actuator_mass)
            .chain(model.chain.masses.iter().copied())
            .collect();
        let total: f64 = masses.iter().sum();
        let force = model.kf * i + f_comp;
        let t = f64::from(g) * cfg.ts;
        for variant in ObserverVariant::ALL {
            let mut obs =
                StateObserver::design(&model, &ObserverSpec::for_rig(&cfg, variant)).unwrap();
            obs.reset_to(p);
            for _ in 0..g {
                obs.predict(i, f_comp);
            }
            let est = obs.estimate();
            let w = masses.len();
            let momentum: f64 = masses.iter().zip(&est[w..]).map(|(m, v)| m * v).sum();
            let centre: f64 = masses
                .iter()
                .zip(&est[..w])
                .map(|(m, x)| m * x)
                .sum::<f64>()
                / total;
            let (mom_want, centre_want) = (force * t, p + force * t * t / (2.0 * total));
            assert!(
                (momentum - mom_want).abs() <= 1e-9 * mom_want.abs(),
                "{variant}: momentum {momentum} vs {mom_want}"
            );
            assert!(
                (centre - centre_want).abs() <= 1e-12 + 1e-9 * (centre_want - p).abs(),
                "{variant}: centre {centre} vs {centre_want}"
            );
            // The chain was not at rest relative to the mover: the held force deflects it.
            assert!((est[0] - est[w - 1]).abs() > 1e-9, "{est:?}");
        }
    }

    /// A restart in motion: every mass at the position, moving at the velocity.
    #[test]
    fn a_restart_in_motion_puts_the_chain_at_rest_relative_to_the_mover() {
        let (cfg, model) = lab_model();
        for variant in ObserverVariant::ALL {
            let mut obs =
                StateObserver::design(&model, &ObserverSpec::for_rig(&cfg, variant)).unwrap();
            obs.reset_to_motion(0.004, 0.05);
            let w = model.n() + 1;
            assert!(obs.estimate()[..w].iter().all(|&x| x == 0.004));
            assert!(obs.estimate()[w..].iter().all(|&v| v == 0.05));
        }
    }

    /// The lowest mode from `Φ` is the chain's lowest free mode: on `lab` the damping is
    /// proportional to the stiffness (`b_j/k_j` the same on every link), so each pair is
    /// `s = ω_n·(−ζ ± j√(1 − ζ²))` and `|s|` is the undamped frequency of the free modes.
    #[test]
    fn the_lowest_mode_is_the_chains_lowest_free_mode() {
        let (cfg, model) = lab_model();
        let obs =
            StateObserver::design(&model, &ObserverSpec::for_rig(&cfg, ObserverVariant::Arso))
                .unwrap();
        let want = 2.0 * std::f64::consts::PI * model.free_modes_hz()[0];
        let got = obs.lowest_mode().expect("an oscillatory mode");
        assert!((got - want).abs() <= 1e-6 * want, "{got} vs {want} rad/s");
    }

    /// A rigid axis (no chain masses, docs/method.md §10): the `encoder` filter of the double
    /// integrator `[x0, v0]` has the gain of the Kalman covariance recursion, follows an exact
    /// trajectory under a known current to rounding, forgets a wrong start, rebuilds from its
    /// coefficients bit for bit; the variants with a force output are refused.
    #[test]
    fn a_rigid_axis_has_the_double_integrators_encoder_filter() {
        let mut cfg = RigConfig::lab();
        cfg.chain = ChainParams::uniform(0, 0.0, 0.0, 0.0);
        let model = ChainModel::true_model(&cfg);
        assert_eq!(model.dim(), 2);
        let spec = ObserverSpec::for_rig(&cfg, ObserverVariant::Encoder);
        let dm = design_model(&model, &spec).unwrap();
        let (l, _, _) = balanced_kalman(&dm.phi, &dm.c, &dm.w, &dm.v).unwrap();
        let mut p = dm.w.clone();
        let mut l_old = DMatrix::zeros(2, 1);
        let l_rec = loop {
            let s = &dm.c * &p * dm.c.transpose() + &dm.v;
            let l_k = &p * dm.c.transpose() * s.clone().try_inverse().unwrap();
            let next = &dm.phi * (&p - &l_k * &dm.c * &p) * dm.phi.transpose() + &dm.w;
            p = (&next + next.transpose()) * 0.5;
            if (&l_k - &l_old).amax() <= 1e-15 * l_k.amax() {
                break l_k;
            }
            l_old = l_k;
        };
        assert!(
            (&l - &l_rec).amax() <= 1e-9 * l_rec.amax(),
            "{l} vs {l_rec}"
        );

        let mut obs = StateObserver::design(&model, &spec).unwrap();
        let mut rebuilt = StateObserver::from_coefficients(&obs.coefficients()).unwrap();
        let (m, kf, ts) = (model.actuator_mass, model.kf, cfg.ts);
        let (mut x, mut v) = (0.0f64, 0.0f64);
        for k in 0..2000 {
            // The current of the interval just ended, held over it: exact ZOH motion.
            let i = 0.2 * ((k / 200) as f64 * 1.3).sin();
            let a = kf * i / m;
            x += v * ts + a * ts * ts / 2.0;
            v += a * ts;
            let input = ObserverInput {
                current: i,
                position: x,
                velocity: v,
                reaction_force: 0.0,
                compensation_force: 0.0,
            };
            let est = obs.step(&input).to_vec();
            let again = rebuilt.step(&input);
            assert_eq!(est[0].to_bits(), again[0].to_bits());
            assert_eq!(est[1].to_bits(), again[1].to_bits());
            assert!(
                (est[0] - x).abs() < 1e-12 && (est[1] - v).abs() < 1e-9,
                "k={k}"
            );
        }
        // A wrong start is forgotten at the filter's rate.
        obs.reset_to(x + 1e-3);
        for _ in 0..1000 {
            x += v * ts;
            obs.step(&ObserverInput {
                current: 0.0,
                position: x,
                velocity: v,
                reaction_force: 0.0,
                compensation_force: 0.0,
            });
        }
        assert!((obs.estimate()[0] - x).abs() < 1e-9);
        for variant in [ObserverVariant::Arso, ObserverVariant::ArsoExact] {
            let e = StateObserver::design(&model, &ObserverSpec::for_rig(&cfg, variant))
                .expect_err("refused")
                .to_string();
            assert!(e.contains("rigid axis"), "{e}");
        }
    }

    #[test]
    fn variant_names_round_trip() {
        for v in ObserverVariant::ALL {
            assert_eq!(v.to_string().parse::<ObserverVariant>().unwrap(), v);
        }
        assert_eq!(
            "arso-exact".parse::<ObserverVariant>().unwrap(),
            ObserverVariant::ArsoExact
        );
        assert!(matches!(
            "kalman".parse::<ObserverVariant>(),
            Err(ObserverError::UnknownVariant(_))
        ));
    }

    /// Random walk `x_{k+1} = x_k + w`, `y = x + v`: `P⁻ = (q + √(q² + 4qr))/2`,
    /// `L = P⁻/(P⁻ + r)`, also through the balancing.
    #[test]
    fn scalar_gain_matches_the_closed_form() {
        for (q, r) in [(1e-14, 8.3e-14), (2.0, 0.5), (1e-3, 10.0)] {
            let phi = DMatrix::from_element(1, 1, 1.0);
            let c = DMatrix::from_element(1, 1, 1.0);
            let (l, p, _) = balanced_kalman(
                &phi,
                &c,
                &DMatrix::from_element(1, 1, q),
                &DMatrix::from_element(1, 1, r),
            )
            .unwrap();
            let p_cf = 0.5 * (q + (q * q + 4.0 * q * r).sqrt());
            let l_cf = p_cf / (p_cf + r);
            assert!((p[(0, 0)] - p_cf).abs() <= 1e-10 * p_cf, "{p} vs {p_cf}");
            assert!((l[(0, 0)] - l_cf).abs() <= 1e-10 * l_cf, "{l} vs {l_cf}");
        }
    }

    /// The lab designs satisfy the dual DARE `P = ΦPΦᵀ − ΦPCᵀ(CPCᵀ+V)⁻¹CPΦᵀ + W` in
    /// physical units (entry-wise relative to √(P_ii P_jj)) and `L = PCᵀ(CPCᵀ+V)⁻¹`.
    #[test]
    fn lab_gains_solve_the_dual_dare() {
        let (cfg, model) = lab_model();
        for variant in ObserverVariant::ALL {
            let spec = ObserverSpec::for_rig(&cfg, variant);
            let dm = design_model(&model, &spec).unwrap();
            let (l, p, res) = balanced_kalman(&dm.phi, &dm.c, &dm.w, &dm.v).unwrap();
            let s = &dm.c * &p * dm.c.transpose() + &dm.v;
            let s_inv = s.clone().try_inverse().unwrap();
            let rhs = &dm.phi * &p * dm.phi.transpose()
                - &dm.phi * &p * dm.c.transpose() * &s_inv * &dm.c * &p * dm.phi.transpose()
                + &dm.w;
            let nz = p.nrows();
            let mut worst = 0.0f64;
            for i in 0..nz {
                for j in 0..nz {
                    let scale = (p[(i, i)] * p[(j, j)]).sqrt();
                    if scale > 0.0 {
                        worst = worst.max((rhs[(i, j)] - p[(i, j)]).abs() / scale);
                    }
                }
            }
            let l_check = &p * dm.c.transpose() * &s_inv;
            let gain_err = (&l_check - &l).abs().max() / l.abs().max();
            println!("{variant}: balanced DARE residual {res:.2e}, entry-wise {worst:.2e}, gain {gain_err:.2e}");
            assert!(worst < 1e-8, "{variant}: {worst}");
            assert!(gain_err < 1e-8, "{variant}: {gain_err}");
        }
    }

    #[test]
    fn eigenvalue_report_on_lab() {
        let (cfg, model) = lab_model();
        for variant in ObserverVariant::ALL {
            let obs = StateObserver::design(&model, &ObserverSpec::for_rig(&cfg, variant)).unwrap();
            let r = obs.report();
            let top: Vec<String> = r
                .eigenvalues
                .iter()
                .take(4)
                .map(|l| format!("{:.5}{:+.5}i (|λ| {:.5})", l[0], l[1], l[0].hypot(l[1])))
                .collect();
            println!(
                "{variant}: ρ = {:.6}, τ = {:.3} s, slowest {}",
                r.spectral_radius,
                r.slowest_time_constant,
                top.join(", ")
            );
            assert_eq!(
                r.eigenvalues.len(),
                model.dim() + variant.augmented_states()
            );
            assert!(r.spectral_radius < 1.0 && r.spectral_radius > 0.99);
            let tau = -cfg.ts / r.spectral_radius.ln();
            assert_eq!(tau.to_bits(), r.slowest_time_constant.to_bits());
            assert!(r.slowest_time_constant.is_finite() && r.slowest_time_constant > 0.05);
        }
    }

    #[test]
    fn design_rejects_undetectable_unstable_and_invalid_setups() {
        let (cfg, model) = lab_model();
        let spec = ObserverSpec::for_rig(&cfg, ObserverVariant::Encoder);
        // Last mass disconnected (k = b = 0): a free double integrator nothing measures.
        let mut chain = model.chain.clone();
        chain.stiffness[2] = 0.0;
        chain.damping[2] = 0.0;
        let loose = ChainModel::new(model.actuator_mass, model.kf, chain);
        let err = StateObserver::design(&loose, &spec).unwrap_err();
        println!("undetectable: {err}");
        assert!(matches!(
            err,
            ObserverError::Linalg(_) | ObserverError::Unstable { .. }
        ));
        // Too slow for a demanded time constant.
        let strict = ObserverSpec {
            max_time_constant: Some(0.05),
            ..spec
        };
        let err = StateObserver::design(&model, &strict).unwrap_err();
        println!("too slow: {err}");
        assert!(matches!(err, ObserverError::TooSlow { .. }));
        // Invalid inputs.
        let bad_ts = ObserverSpec { ts: 0.0, ..spec };
        assert!(matches!(
            StateObserver::design(&model, &bad_ts),
            Err(ObserverError::InvalidInput { what: "ts", .. })
        ));
        let mut arso = ObserverSpec::for_rig(&cfg, ObserverVariant::Arso);
        arso.noise.reaction_std = 0.0;
        assert!(StateObserver::design(&model, &arso).is_err());
        // No chain is a rigid axis (docs/method.md §10): `encoder` only; links without masses
        // are refused.
        let empty = ChainModel::new(0.2, 4.0, ChainParams::uniform(0, 0.1, 1.0, 0.0));
        assert!(StateObserver::design(
            &empty,
            &ObserverSpec::for_rig(&cfg, ObserverVariant::Encoder)
        )
        .is_ok());
        assert!(
            StateObserver::design(&empty, &ObserverSpec::for_rig(&cfg, ObserverVariant::Arso))
                .is_err()
        );
        let lost = ChainModel::new(
            0.2,
            4.0,
            ChainParams {
                masses: vec![],
                stiffness: vec![250.0],
                damping: vec![0.2],
            },
        );
        assert!(StateObserver::design(
            &lost,
            &ObserverSpec::for_rig(&cfg, ObserverVariant::Encoder)
        )
        .is_err());
    }

    #[test]
    fn fixed_kernels_give_the_general_paths_bits() {
        // The fixed-size kernels (AVX where the processor has it, and the baseline build)
        // against the general slice code, for every variant on the 3-mass chain (8, 9 and
        // 12 states); and the general code against the textbook update in nalgebra.
        let (cfg, model) = lab_model();
        for variant in ObserverVariant::ALL {
            let designed =
                StateObserver::design(&model, &ObserverSpec::for_rig(&cfg, variant)).unwrap();
            let (fixed, avx) = designed.kernel.describe();
            assert!(fixed, "{variant}: the lab chain must use a fixed kernel");
            eprintln!("{variant}: fixed kernel, AVX {avx}");
            let mut portable = designed.clone();
            portable.kernel = designed.kernel.portable();
            let mut general = designed.clone();
            general.kernel = Kernel::General;
            let mut fast = designed.clone();
            let d = designed.dim;
            let phi = DMatrix::from_row_slice(d, d, &designed.phi);
            let gamma = DMatrix::from_row_slice(d, 1, &designed.gamma);
            let c = DMatrix::from_row_slice(designed.outputs, d, &designed.c);
            let l = DMatrix::from_row_slice(d, designed.outputs, &designed.l);
            for o in [&mut fast, &mut portable, &mut general] {
                o.reset_to(2e-3);
            }
            let mut z = DMatrix::from_column_slice(d, 1, &general.z);
            for k in 0..3000 {
                let t = k as f64 * 1e-3;
                let input = ObserverInput {
                    current: 0.4 * (13.0 * t).sin() + 0.1 * (57.0 * t).cos(),
                    position: 2e-3 + 1e-6 * ((0.01 * (7.0 * t).sin()) / 1e-6).round(),
                    velocity: 0.07 * (7.0 * t).cos(),
                    reaction_force: 0.05 * (19.0 * t).sin(),
                    compensation_force: 0.02 * (3.0 * t).cos(),
                };
                let bits = |o: &mut StateObserver| -> Vec<u64> {
                    o.step(&input);
                    o.augmented_state().iter().map(|x| x.to_bits()).collect()
                };
                let g = bits(&mut general);
                assert_eq!(bits(&mut fast), g, "{variant} k={k}: fixed kernel");
                assert_eq!(bits(&mut portable), g, "{variant} k={k}: baseline build");
                let u = input.current + input.compensation_force / designed.kf;
                let prior = &phi * &z + &gamma * u;
                let y = DMatrix::from_column_slice(
                    designed.outputs,
                    1,
                    &[input.position, input.reaction_force][..designed.outputs],
                );
                z = &prior + &l * (y - &c * &prior);
                for (i, (&gi, &zi)) in general.z.iter().zip(z.iter()).enumerate() {
                    let scale = zi.abs().max(1e-6);
                    assert!(
                        (gi - zi).abs() <= 1e-9 * scale,
                        "{variant} k={k} state {i}: {gi} vs {zi}"
                    );
                }
            }
        }
    }

    #[test]
    fn rebuild_from_coefficients_is_bit_identical() {
        let (cfg, model) = lab_model();
        for variant in ObserverVariant::ALL {
            let mut a =
                StateObserver::design(&model, &ObserverSpec::for_rig(&cfg, variant)).unwrap();
            let coef = a.coefficients();
            let mut b = StateObserver::from_coefficients(&coef).unwrap();
            assert_eq!(b.coefficients(), coef);
            a.reset_to(1e-3);
            b.reset_to(1e-3);
            for k in 0..2000 {
                let t = k as f64 * 1e-3;
                let input = ObserverInput {
                    current: 0.3 * (17.0 * t).sin() + 0.1 * (71.0 * t).cos(),
                    position: 1e-3 + 1e-6 * ((0.01 * (9.0 * t).sin()) / 1e-6).round(),
                    velocity: 0.09 * (9.0 * t).cos(),
                    reaction_force: 0.05 * (23.0 * t).sin(),
                    compensation_force: -0.05 * (0.09 * (9.0 * t).cos() / 2e-3).tanh(),
                };
                let ya: Vec<u64> = a.step(&input).iter().map(|x| x.to_bits()).collect();
                let yb: Vec<u64> = b.step(&input).iter().map(|x| x.to_bits()).collect();
                assert_eq!(ya, yb, "{variant} k={k}");
            }
            assert_eq!(
                a.report().spectral_radius.to_bits(),
                b.report().spectral_radius.to_bits()
            );
        }
        let mut broken =
            StateObserver::design(&model, &ObserverSpec::for_rig(&cfg, ObserverVariant::Arso))
                .unwrap()
                .coefficients();
        broken.l.pop();
        assert!(StateObserver::from_coefficients(&broken).is_err());
    }
}
