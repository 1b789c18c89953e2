//! The per-sample online pipeline (docs/method.md §3, §5, §7, §8): disturbance observer,
//! reaction-force observer, state observer and control law, in that order, every sample.
//!
//! [`Pipeline::step`] is deterministic, allocation-free and does no I/O; online control and
//! replay call exactly this code with the same coefficients, so they produce the same bits.

use flexlab_controller::{Command, Pid, StateFeedback};
use flexlab_estimators::state_observer::{ObserverInput, StateObserver};
use flexlab_estimators::{ActuatorParams, DisturbanceObserver, ReactionForceObserver};
use flexlab_model::ActuatorSample;
use serde::{Deserialize, Serialize};

use crate::disturbance::ActuatorDisturbance;
use crate::params::PipelineParams;

/// The control law at the end of the pipeline.
#[derive(Debug, Clone)]
pub enum ControlLaw {
    /// Saturated state feedback on the estimated state (LQR, fixed or scheduled gain).
    StateFeedback(StateFeedback),
    /// PID baseline on the actuator encoder; `feedforward`: plus the same identified
    /// friction and cogging feedforward the state feedback gets (docs/method.md §8).
    Pid { law: Pid, feedforward: bool },
    /// No control: the command is always zero (observation only).
    Off,
}

/// What the pipeline computed at one sample (the state estimate is [`Pipeline::estimate`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PipelineOutput {
    /// Disturbance estimate `d̂` (N).
    pub disturbance: f64,
    /// Reaction-force estimate `f̂_reac` (N).
    pub reaction_force: f64,
    /// Friction/cogging compensation force fed to the observer (N).
    pub compensation_force: f64,
    /// The command for the next interval.
    pub command: Command,
}

/// DOB → RFOB → state observer → control law.
#[derive(Debug, Clone)]
pub struct Pipeline {
    pub(crate) dob: DisturbanceObserver,
    pub(crate) rfob: ReactionForceObserver,
    pub(crate) observer: StateObserver,
    pub(crate) law: ControlLaw,
    pub(crate) actuator: ActuatorParams,
    pub(crate) compensate: bool,
    pub(crate) ts: f64,
    pub(crate) params: Option<PipelineParams>,
    pub(crate) target: f64,
    /// `Some(tolerance)`: the state observer's input current is the law's own last command
    /// unless the measured current differs from it by more than `tolerance` (A)
    /// ([`Pipeline::step`]); `None`: the measured current.
    pub(crate) command_input: Option<f64>,
    /// Samples where the measured current disagreed with the command beyond the tolerance
    /// and the observer took the measurement.
    pub(crate) input_fallbacks: u64,
    pub(crate) out: PipelineOutput,
    /// For `arso-exact`: the paper-form RFOB whose output its model describes (`None`: the
    /// observer gets the reported RFOB's force, as logs written before it did).
    pub(crate) exact_rfob: Option<ReactionForceObserver>,
    /// The unmodelled actuator force, estimated and compensated with the law
    /// ([`crate::disturbance`]); `None`: not compensated.
    pub(crate) disturbance: Option<ActuatorDisturbance>,
}

impl Pipeline {
    /// Assemble a pipeline from designed parts. `compensate`: feed the identified friction
    /// and cogging to the state observer as a known force.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        dob: DisturbanceObserver,
        rfob: ReactionForceObserver,
        observer: StateObserver,
        law: ControlLaw,
        actuator: ActuatorParams,
        compensate: bool,
        ts: f64,
        target: f64,
    ) -> Self {
        Self {
            dob,
            rfob,
            observer,
            law,
            actuator,
            compensate,
            ts,
            params: None,
            target,
            command_input: None,
            input_fallbacks: 0,
            out: PipelineOutput::default(),
            exact_rfob: None,
            disturbance: None,
        }
    }

    /// Estimate and compensate the unmodelled actuator force ([`crate::disturbance`]), or not.
    pub fn set_disturbance(&mut self, d: Option<ActuatorDisturbance>) {
        self.disturbance = d;
    }

    /// Drive the state observer with the law's own command instead of the measured current
    /// (`Some(tolerance)`, A), or with the measurement (`None`): see [`Pipeline::step`].
    pub fn set_command_input(&mut self, tolerance: Option<f64>) {
        self.command_input = tolerance;
    }

    /// Feed the state observer the force of `rfob` (a paper-form RFOB, for `arso-exact`)
    /// instead of the reported one; `None` for the reported one.
    pub fn set_exact_rfob(&mut self, rfob: Option<ReactionForceObserver>) {
        self.exact_rfob = rfob;
    }

    /// The observer's input rule ([`Pipeline::set_command_input`]).
    pub fn command_input(&self) -> Option<f64> {
        self.command_input
    }

    /// Samples where the measured current disagreed with the command by more than the
    /// tolerance, so the observer took the measurement (0 with the measured input).
    pub fn input_fallbacks(&self) -> u64 {
        self.input_fallbacks
    }

    /// The parameters the pipeline was designed from, when known.
    pub fn params(&self) -> Option<&PipelineParams> {
        self.params.as_ref()
    }

    /// Record the parameters the pipeline was designed from (for the log).
    pub fn set_params(&mut self, params: PipelineParams) {
        self.params = Some(params);
    }

    /// Change the set-point.
    pub fn set_target(&mut self, target: f64) {
        self.target = target;
    }

    /// Sampling period the pipeline was designed for (s).
    pub fn ts(&self) -> f64 {
        self.ts
    }

    /// The set-point.
    pub fn target(&self) -> f64 {
        self.target
    }

    /// One sample in, the command for the next interval out.
    ///
    /// The state observer's input (docs/method.md §7, "The observer's input current"): the
    /// current that flowed over `[t_{k−1}, t_k)` is the command this pipeline returned at
    /// the previous sample, exactly and without the current sensor's noise, on a drive whose
    /// current loop follows its command — so with [`Pipeline::set_command_input`] and a
    /// control law, the observer takes that command, unless the measured current differs from
    /// it by more than the tolerance (a lost or overridden command, a drive that limits
    /// below the law): then the measurement, counted in [`Pipeline::input_fallbacks`]. The
    /// disturbance and reaction-force observers always take the measurement. Without a law
    /// (`Off`) the command is not this pipeline's, and the measurement is used.
    #[inline]
    pub fn step(&mut self, s: &ActuatorSample) -> PipelineOutput {
        let (disturbance, reaction_force, input) = self.filters(s);
        let compensation_force = input.compensation_force;
        let est = self.observer.step(&input);
        // Cancel the identified cogging and friction (last interval's value) and the
        // estimated unmodelled force, so a static force does not leave a set-point offset.
        let feedforward = |fb: Command, limit: f64| {
            let c = Command::saturate(fb.current - compensation_force / self.actuator.kf, limit);
            Command {
                current: c.current,
                saturated: c.saturated || fb.saturated,
            }
        };
        let command = match &mut self.law {
            ControlLaw::StateFeedback(f) => {
                let fb = f.step(est, self.target);
                if self.compensate {
                    feedforward(fb, f.limit())
                } else {
                    fb
                }
            }
            ControlLaw::Pid {
                law,
                feedforward: ff,
            } => {
                let fb = law.step(s.position, s.velocity, self.target);
                if *ff && self.compensate {
                    feedforward(fb, law.limit())
                } else {
                    fb
                }
            }
            ControlLaw::Off => Command::default(),
        };
        let out = PipelineOutput {
            disturbance,
            reaction_force,
            compensation_force,
            command,
        };
        // Returned from the local, not read back from `self.out`: the read-back of the
        // `saturated` byte just stored, as a wider word, stalled store forwarding.
        self.out = out;
        out
    }

    /// The filters before the state observer, one sample: the disturbance estimate, the
    /// reaction-force estimate (the reported one, the consistent RFOB of §5) and the state
    /// observer's input ([`Pipeline::step`]'s rules for the current; the compensation force
    /// with the estimated unmodelled force added under the state feedback, docs/method.md §8;
    /// for `arso-exact`, the force from the paper-form RFOB its output model describes, fed
    /// with the observer's own input current and compensation force, §7). Advances those
    /// filters; the state observer itself is not stepped.
    #[inline]
    pub(crate) fn filters(&mut self, s: &ActuatorSample) -> (f64, f64, ObserverInput) {
        let disturbance = self.dob.step(s.current, s.velocity);
        let reaction_force = self.rfob.step(s.current, s.position, s.velocity);
        // The consistent RFOB already evaluated the identified cogging − friction at the
        // interval's mid-point; the observer and the feedforward reuse that one value.
        let compensation_force = if self.compensate {
            self.rfob.parasitic_force()
        } else {
            0.0
        };
        let current = match self.command_input {
            Some(tolerance) if !matches!(self.law, ControlLaw::Off) => {
                let commanded = self.out.command.current;
                // A NaN measurement fails the comparison too: the observer then gets it and
                // the session's plausibility checks see it.
                if (s.current - commanded).abs() <= tolerance {
                    commanded
                } else {
                    self.input_fallbacks = self.input_fallbacks.saturating_add(1);
                    s.current
                }
            }
            _ => s.current,
        };
        // The unmodelled actuator force (from the previous estimate) joins the known ones:
        // the observer adds it to its input, the state feedback cancels it, and the
        // paper-form RFOB of `arso-exact` compensates it as well.
        let compensation_force = match (self.disturbance.as_mut(), &self.law, self.compensate) {
            (Some(d), ControlLaw::StateFeedback(_), true) => {
                compensation_force
                    + d.step(
                        current,
                        s.position,
                        s.velocity,
                        compensation_force,
                        self.observer.estimate(),
                    )
            }
            _ => compensation_force,
        };
        let observed_force = match self.exact_rfob.as_mut() {
            Some(r) => r.step_with_parasitic(current, s.velocity, compensation_force),
            None => reaction_force,
        };
        (
            disturbance,
            reaction_force,
            ObserverInput {
                current,
                position: s.position,
                velocity: s.velocity,
                reaction_force: observed_force,
                compensation_force,
            },
        )
    }

    /// Restart the state observer at rest at `position` (after a gap in replay, or when
    /// online control starts on a rig that is not at the origin).
    pub fn restart_at(&mut self, position: f64) {
        self.observer.reset_to(position);
    }

    /// A sample whose measurement is missing (replay across a short gap, docs/method.md
    /// §7.2): the state observer predicts one sample on with `current` as the current of
    /// `[t_{k−1}, t_k)` and the last compensation force, without a measurement update
    /// ([`StateObserver::predict`]). The disturbance and reaction-force observers, the
    /// estimated unmodelled force and the law are held (not stepped): the next
    /// [`Pipeline::step`] filters its sample as if it followed the last one measured.
    /// Returns the chain estimate. Allocation-free; online control never calls it.
    pub fn predict(&mut self, current: f64) -> &[f64] {
        self.observer.predict(current, self.out.compensation_force)
    }

    /// Restart the state observer with every mass at `position` moving at `velocity` (the
    /// chain at rest relative to the mover; replay after a long gap, docs/method.md §7.2).
    pub fn restart_moving(&mut self, position: f64, velocity: f64) {
        self.observer.reset_to_motion(position, velocity);
    }

    /// The chain model's lowest oscillatory mode `|s|` (rad/s, [`StateObserver::lowest_mode`]).
    pub fn lowest_mode(&self) -> Option<f64> {
        self.observer.lowest_mode()
    }

    /// The slowest time constant of the state observer's error dynamics (s, §7).
    pub fn observer_time_constant(&self) -> f64 {
        self.observer.report().slowest_time_constant
    }

    /// The state estimate `ŝ_k` of the last step.
    pub fn estimate(&self) -> &[f64] {
        self.observer.estimate()
    }

    /// The last output.
    pub fn output(&self) -> PipelineOutput {
        self.out
    }
}
