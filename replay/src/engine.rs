//! The replay engine: runs the online pipeline (same code, same coefficients) over
//! reassembled frames, compares what it computes with what online control logged (as
//! `f64` bits, `--verify`) and with the auxiliary encoders (docs/method.md §9).
//!
//! Frames must come in index order (the [`crate::frames::FrameAssembler`] guarantees it).
//! A gap is never bridged: the pipeline is rebuilt from its logged coefficients and
//! restarted at rest at the next frame's encoder position, and the segment is counted.
//! A rig restart ([`ReplayEngine::start_run`]) does the same even when the new run's
//! indexes go on from the old one's: two runs are never spliced into one segment.

use flexlab_estimators::VelocityEstimate;
use flexlab_model::ActuatorSample;
use flexlab_pipeline::{Pipeline, PipelineCoefficients, PipelineOutput};
use serde::{Deserialize, Serialize};

use crate::frames::Frame;

/// Errors of the replay engine.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error("pipeline coefficients: {0}")]
    Coefficients(#[from] flexlab_pipeline::DesignError),
    #[error("sample {index}: {what}")]
    Shape { index: u64, what: String },
}

/// The first field where a recomputed value differs from the logged one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Difference {
    /// Sample index.
    pub index: u64,
    /// Field name (`command`, `disturbance`, `reaction_force`, `state[3]`).
    pub field: String,
    /// Logged value.
    pub logged: f64,
    /// Recomputed value.
    pub replayed: f64,
}

impl std::fmt::Display for Difference {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "sample {}: {} logged {:e} (0x{:016x}), replayed {:e} (0x{:016x})",
            self.index,
            self.field,
            self.logged,
            self.logged.to_bits(),
            self.replayed,
            self.replayed.to_bits()
        )
    }
}

/// Per-mass error accumulator against the auxiliary encoders.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MassAccumulator {
    /// Samples judged.
    pub count: u64,
    /// Max |x_j − x̂_j| (m).
    pub max: f64,
    /// Σ (x_j − x̂_j)² (m²).
    pub sum_sq: f64,
}

/// One replayed sample: what was measured, recomputed and known as truth.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayedSample<'a> {
    /// The frame.
    pub frame: &'a Frame,
    /// The pipeline's output.
    pub output: PipelineOutput,
    /// The recomputed state estimate.
    pub estimate: &'a [f64],
}

/// The engine.
#[derive(Debug)]
pub struct ReplayEngine {
    coefficients: PipelineCoefficients,
    pipeline: Pipeline,
    n: usize,
    convergence_samples: u64,
    since_start: u64,
    last_index: Option<u64>,
    /// The next frame is the first of a new run of the rig (a restart).
    new_run: bool,
    restarts: u64,
    segments: u64,
    frames: u64,
    verified: u64,
    first_difference: Option<Difference>,
    masses: Vec<MassAccumulator>,
    verify: bool,
    judge_chain: bool,
    /// The drive's velocity estimate for frames whose encoder record has none (stepped on
    /// every frame, so it is current when one comes), and how many frames used it.
    velocity: Option<VelocityEstimate>,
    velocity_derived: u64,
}

impl ReplayEngine {
    /// An engine from logged coefficients; errors against the auxiliary encoders are
    /// accumulated `convergence_time` seconds after each (re)start.
    pub fn new(
        coefficients: PipelineCoefficients,
        convergence_time: f64,
    ) -> Result<Self, EngineError> {
        let pipeline = Pipeline::from_coefficients(&coefficients)?;
        let n = coefficients.observer.n;
        let convergence_samples = (convergence_time / coefficients.ts).ceil().max(0.0) as u64;
        Ok(Self {
            coefficients,
            pipeline,
            n,
            convergence_samples,
            since_start: 0,
            last_index: None,
            new_run: false,
            restarts: 0,
            segments: 0,
            frames: 0,
            verified: 0,
            first_difference: None,
            masses: vec![MassAccumulator::default(); n],
            verify: true,
            judge_chain: true,
            velocity: None,
            velocity_derived: 0,
        })
    }

    /// Derive the velocity of frames that have none (NaN: an encoder record without
    /// `velocity`) with the drive's estimate `v` (docs/method.md §2), restarted from rest
    /// at every segment; the frames that used it are counted
    /// ([`ReplaySummary::velocity_derived`]).
    pub fn derive_missing_velocity(&mut self, v: VelocityEstimate) {
        self.velocity = Some(v);
    }

    /// Whether to compare the replayed estimates and commands with the logged ones, bit
    /// for bit (on by default). Off when the coefficients are not the logged ones (a
    /// redesign from parameters): there is nothing to verify against.
    pub fn set_verify(&mut self, verify: bool) {
        self.verify = verify;
    }

    /// Whether to judge the chain-state estimates against the auxiliary encoders (on by
    /// default). Off for a session run with the chain detached from the mover (an actuator
    /// experiment): the masses then stand still while the observer, which models the chain
    /// attached, sees the mover move them, so the comparison means nothing. Turning it off
    /// discards what was judged so far.
    pub fn set_judge_chain(&mut self, judge: bool) {
        self.judge_chain = judge;
        if !judge {
            self.masses.fill(MassAccumulator::default());
        }
    }

    /// Chain masses `n`.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The rig restarted: the next frame begins a new run — a new segment, the pipeline
    /// built afresh as at the start of a session (at rest at the frame's encoder position
    /// unless the run starts at sample 0), whatever its index. Counted as a restart once
    /// frames of the previous run were replayed.
    pub fn start_run(&mut self) {
        if self.last_index.is_some() && !self.new_run {
            self.restarts = self.restarts.saturating_add(1);
        }
        self.new_run = self.last_index.is_some();
    }

    /// Replay one frame.
    pub fn step<'a>(&'a mut self, frame: &'a Frame) -> Result<ReplayedSample<'a>, EngineError> {
        let contiguous = !self.new_run
            && self
                .last_index
                .is_some_and(|k| k.checked_add(1) == Some(frame.index));
        if !contiguous {
            if self.last_index.is_some() {
                // A gap, a restart (or the first frame after one): restart, never bridge.
                self.pipeline = Pipeline::from_coefficients(&self.coefficients)?;
            }
            if (self.last_index.is_some() && !self.new_run) || frame.index != 0 {
                self.pipeline.restart_at(frame.position);
            }
            self.new_run = false;
            self.segments = self.segments.saturating_add(1);
            self.since_start = 0;
            if let Some(v) = self.velocity.as_mut() {
                v.restart();
            }
        }
        self.last_index = Some(frame.index);
        self.frames = self.frames.saturating_add(1);
        let mut velocity = frame.velocity;
        if let Some(v) = self.velocity.as_mut() {
            let derived = v.step(frame.position);
            if velocity.is_nan() {
                velocity = derived;
                self.velocity_derived = self.velocity_derived.saturating_add(1);
            }
        }
        let sample = ActuatorSample {
            index: frame.index,
            time_ns: frame.time_ns,
            current: frame.current,
            position: frame.position,
            velocity,
        };
        if let Some(t) = frame.estimate.as_ref().and_then(|e| e.target) {
            // Follow the logged set-point (sequences, trajectories).
            self.pipeline.set_target(t);
        }
        let output = self.pipeline.step(&sample);
        let est = self.pipeline.estimate();
        if let Some(logged) = frame.estimate.as_ref().filter(|_| self.verify) {
            if logged.state.len() != est.len() {
                return Err(EngineError::Shape {
                    index: frame.index,
                    what: format!(
                        "logged state has {} entries, the pipeline {}",
                        logged.state.len(),
                        est.len()
                    ),
                });
            }
            let same = |a: f64, b: f64| a.to_bits() == b.to_bits();
            let all_same = same(logged.disturbance, output.disturbance)
                && same(logged.reaction_force, output.reaction_force)
                && same(logged.command, output.command.current)
                && logged.state.iter().zip(est).all(|(a, b)| same(*a, *b));
            if self.first_difference.is_none() && !all_same {
                // Field names are only built for the difference found (formatting one per
                // state entry and sample would cost more than the pipeline step).
                let mut diff = |field: &dyn Fn() -> String, a: f64, b: f64| {
                    if a.to_bits() != b.to_bits() && self.first_difference.is_none() {
                        self.first_difference = Some(Difference {
                            index: frame.index,
                            field: field(),
                            logged: a,
                            replayed: b,
                        });
                    }
                };
                diff(
                    &|| "disturbance".into(),
                    logged.disturbance,
                    output.disturbance,
                );
                diff(
                    &|| "reaction_force".into(),
                    logged.reaction_force,
                    output.reaction_force,
                );
                diff(&|| "command".into(), logged.command, output.command.current);
                for (j, (a, b)) in logged.state.iter().zip(est).enumerate() {
                    diff(&|| format!("state[{j}]"), *a, *b);
                }
            }
            self.verified = self.verified.saturating_add(1);
        }
        if let Some((current, _)) = frame.command.filter(|_| self.verify) {
            if self.first_difference.is_none()
                && current.to_bits() != output.command.current.to_bits()
            {
                self.first_difference = Some(Difference {
                    index: frame.index,
                    field: "command message".into(),
                    logged: current,
                    replayed: output.command.current,
                });
            }
        }
        if let Some(aux) = &frame.aux {
            if self.judge_chain
                && aux.len() == self.n
                && self.since_start >= self.convergence_samples
            {
                for (j, acc) in self.masses.iter_mut().enumerate() {
                    let e = aux[j] - est[j + 1];
                    acc.count = acc.count.saturating_add(1);
                    acc.max = acc.max.max(e.abs());
                    acc.sum_sq += e * e;
                }
            }
        }
        self.since_start = self.since_start.saturating_add(1);
        Ok(ReplayedSample {
            frame,
            output,
            estimate: self.pipeline.estimate(),
        })
    }

    /// Summary of the replay so far.
    pub fn summary(&self, step: f64) -> ReplaySummary {
        ReplaySummary {
            frames: self.frames,
            segments: self.segments,
            restarts: self.restarts,
            verified_samples: self.verified,
            first_difference: self.first_difference.clone(),
            velocity_derived: self.velocity_derived,
            masses: self
                .masses
                .iter()
                .enumerate()
                .map(|(j, a)| {
                    let rms = if a.count > 0 {
                        (a.sum_sq / a.count as f64).sqrt()
                    } else {
                        0.0
                    };
                    MassSummary {
                        mass: j + 1,
                        samples: a.count,
                        max_position: a.max,
                        rms_position: rms,
                        max_position_pct: 100.0 * a.max / step,
                        rms_position_pct: 100.0 * rms / step,
                    }
                })
                .collect(),
        }
    }
}

/// Per-mass position error against the auxiliary encoders.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MassSummary {
    /// Mass `j`.
    pub mass: usize,
    /// Samples judged.
    pub samples: u64,
    /// Max error (m).
    pub max_position: f64,
    /// RMS error (m).
    pub rms_position: f64,
    /// Max error, % of the step.
    pub max_position_pct: f64,
    /// RMS error, % of the step.
    pub rms_position_pct: f64,
}

/// What a replay found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplaySummary {
    /// Frames replayed.
    pub frames: u64,
    /// Contiguous segments (1 + restarts after gaps and rig restarts).
    pub segments: u64,
    /// Rig restarts (its `start` event after samples): each began a new segment.
    #[serde(default)]
    pub restarts: u64,
    /// Samples whose logged estimate was compared.
    pub verified_samples: u64,
    /// The first bit difference, if any.
    pub first_difference: Option<Difference>,
    /// Frames whose encoder record had no `velocity`: the replay derived it from the
    /// encoder position with the drive's estimate (docs/method.md §2).
    #[serde(default)]
    pub velocity_derived: u64,
    /// Errors per chain mass.
    pub masses: Vec<MassSummary>,
}
