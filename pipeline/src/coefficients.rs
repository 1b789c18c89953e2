//! Every coefficient of a designed pipeline as exact `f64`s, for the log (docs/method.md
//! §9, replay). [`Pipeline::from_coefficients`] rebuilds a pipeline that produces the same
//! bits as the one the coefficients were taken from, without re-running any design code.
//!
//! Serialised as JSON: `serde_json` writes the shortest decimal that parses back to the
//! same `f64`, so the text is exact.

use flexlab_controller::{GainSchedule, Gains, Pid, PidGains, ShaperDesign, StateFeedback};
use flexlab_estimators::state_observer::{ObserverCoefficients, StateObserver};
use flexlab_estimators::{ActuatorParams, DisturbanceObserver, ReactionForceObserver};
use serde::{Deserialize, Serialize};

use crate::design::DesignError;
use crate::disturbance::ActuatorDisturbance;
use crate::online::{ControlLaw, Pipeline};
use crate::params::PipelineParams;

/// The control law's coefficients.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum LawCoefficients {
    /// Fixed LQR gain row.
    Fixed { gain: Vec<f64>, limit: f64 },
    /// Finite-horizon schedule `K_0..K_{N−1}` (flat) then `K_∞`.
    Scheduled {
        gains: Vec<f64>,
        infinite: Vec<f64>,
        ts: f64,
        limit: f64,
    },
    /// PID gains; `feedforward`: the friction and cogging feedforward added to its
    /// command (false in logs written before it existed, whose PID had none); `shaper`: its
    /// set-point shaper.
    Pid {
        gains: PidGains,
        limit: f64,
        ts: f64,
        #[serde(default)]
        feedforward: bool,
        /// The set-point shaper (`None`: the plain PID, as in logs before shapers existed).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        shaper: Option<ShaperDesign>,
    },
    /// No control.
    Off,
}

/// Revision of the per-sample arithmetic (the order and kind of floating-point operations
/// in `step`). Logs carry the revision that wrote them; a log of another revision replays,
/// but its `--verify` cannot match bit for bit. 1: the platform's `sin_cos` in the cogging
/// compensation (logs without the field); 2: the table-based
/// [`sin_cos_turns`](flexlab_estimators::turns::sin_cos_turns).
pub const NUMERICS_REVISION: u32 = 2;

fn legacy_numerics() -> u32 {
    1
}

/// A pipeline's complete coefficient set (and its initial filter states).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PipelineCoefficients {
    /// [`NUMERICS_REVISION`] of the build that wrote them.
    #[serde(default = "legacy_numerics")]
    pub numerics: u32,
    /// The parameters it was designed from (for people; not used to rebuild).
    pub params: Option<PipelineParams>,
    /// Disturbance observer, initial state included.
    pub dob: DisturbanceObserver,
    /// Reaction-force observer, initial state included.
    pub rfob: ReactionForceObserver,
    /// State observer matrices.
    pub observer: ObserverCoefficients,
    /// Initial augmented observer state.
    pub observer_state: Vec<f64>,
    /// Control law.
    pub law: LawCoefficients,
    /// Actuator model used for the compensation.
    pub actuator: ActuatorParams,
    /// Friction/cogging compensation on.
    pub compensate: bool,
    /// Sampling period (s).
    pub ts: f64,
    /// Set-point at the start.
    pub target: f64,
    /// The observer's input rule ([`Pipeline::set_command_input`]): `None` (the measured
    /// current) in logs written before it existed.
    #[serde(default)]
    pub command_input: Option<f64>,
    /// The last command (A), the observer's next input under the command rule.
    #[serde(default)]
    pub last_command: f64,
    /// The paper-form RFOB feeding an `arso-exact` observer, initial state included
    /// (`None`: the observer gets the reported RFOB's force, as in logs before it existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exact_rfob: Option<ReactionForceObserver>,
    /// The unmodelled-actuator-force estimate the state feedback compensates, its state
    /// included (`None`: not compensated, as in logs before it existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disturbance: Option<ActuatorDisturbance>,
}

impl Pipeline {
    /// Rebuild from logged coefficients.
    pub fn from_coefficients(c: &PipelineCoefficients) -> Result<Self, DesignError> {
        let mut observer = StateObserver::from_coefficients(&c.observer)?;
        observer.set_augmented_state(&c.observer_state)?;
        let law = match &c.law {
            LawCoefficients::Fixed { gain, limit } => {
                ControlLaw::StateFeedback(StateFeedback::fixed(gain, *limit)?)
            }
            LawCoefficients::Scheduled {
                gains,
                infinite,
                ts,
                limit,
            } => ControlLaw::StateFeedback(StateFeedback::scheduled(
                GainSchedule::from_gains(gains.clone(), infinite.clone(), *ts)?,
                *limit,
            )?),
            LawCoefficients::Pid {
                gains,
                limit,
                ts,
                feedforward,
                shaper,
            } => {
                let mut law = Pid::new(*gains, *limit, *ts)?;
                if let Some(s) = shaper {
                    law = law.with_shaper(s.clone())?;
                }
                ControlLaw::Pid {
                    law,
                    feedforward: *feedforward,
                }
            }
            LawCoefficients::Off => ControlLaw::Off,
        };
        let mut p = Pipeline::new(
            c.dob,
            c.rfob,
            observer,
            law,
            c.actuator,
            c.compensate,
            c.ts,
            c.target,
        );
        p.params = c.params.clone();
        p.command_input = c.command_input;
        p.out.command.current = c.last_command;
        p.exact_rfob = c.exact_rfob;
        p.disturbance = c.disturbance;
        Ok(p)
    }

    /// The complete coefficient set of this pipeline in its current state.
    pub fn coefficients(&self) -> PipelineCoefficients {
        let law = match &self.law {
            ControlLaw::StateFeedback(f) => match f.gains() {
                Gains::Fixed(g) => LawCoefficients::Fixed {
                    gain: g.clone(),
                    limit: f.limit(),
                },
                Gains::Scheduled(s) => LawCoefficients::Scheduled {
                    gains: s.gains_flat().to_vec(),
                    infinite: s.infinite_gain().to_vec(),
                    ts: s.ts(),
                    limit: f.limit(),
                },
            },
            ControlLaw::Pid { law, feedforward } => LawCoefficients::Pid {
                gains: law.gains(),
                limit: law.limit(),
                ts: law.ts(),
                feedforward: *feedforward,
                shaper: law.shaper().cloned(),
            },
            ControlLaw::Off => LawCoefficients::Off,
        };
        PipelineCoefficients {
            numerics: NUMERICS_REVISION,
            params: self.params.clone(),
            dob: self.dob,
            rfob: self.rfob,
            observer: self.observer.coefficients(),
            observer_state: self.observer.augmented_state().to_vec(),
            law,
            actuator: self.actuator,
            compensate: self.compensate,
            ts: self.ts,
            target: self.target,
            command_input: self.command_input,
            last_command: self.out.command.current,
            exact_rfob: self.exact_rfob,
            disturbance: self.disturbance,
        }
    }
}
