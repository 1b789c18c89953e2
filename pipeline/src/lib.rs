//! The sensorless pipeline put together: the per-sample online [`online::Pipeline`], its
//! [`design`], the [`experiment`]s (their plan and the in-process lockstep loop that drives
//! the simulated rig), the [`sink`]s runs log into, the judged [`metrics`]
//! (docs/method.md §9), the in-process [`sim`] run behind `flexlab sim` (over [`seeds`],
//! and on rigs with [`physics`] the model does not have) and the [`params`] file
//! (`params.toml`: parsing, ranges, agreement with a rig); the [`baseline`]s the LQR is
//! judged against.

pub mod baseline;
pub mod chain;
pub mod coefficients;
pub mod control;
pub mod design;
pub mod disturbance;
pub mod experiment;
pub mod gate;
pub mod identify;
pub mod metrics;
pub mod online;
pub mod params;
pub mod physics;
pub mod rigid;
pub mod seeds;
pub mod sequence;
pub mod sim;
pub mod sink;
pub mod targets;
pub mod trace;
pub mod tuning;

pub use coefficients::{LawCoefficients, PipelineCoefficients, NUMERICS_REVISION};
pub use design::{Design, DesignError, LawKind};
pub use online::{ControlLaw, Pipeline, PipelineOutput};
pub use params::{ParamsError, PipelineParams};
pub use trace::Trace;
