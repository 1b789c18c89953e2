//! The replay engine: runs the online pipeline (same code, same coefficients) over
//! reassembled frames, compares what it computes with what online control logged (as
//! `f64` bits, `--verify`) and with the auxiliary encoders (docs/method.md §9).
//!
//! Frames must come in index order (the [`crate::frames::FrameAssembler`] guarantees it).
//! A short gap is bridged: the state observer predicts through it with the model and the
//! held input, the predicted samples counted ([`crate::gaps`], docs/method.md §7.2). A long
//! gap begins a new segment: the pipeline is rebuilt from its coefficients and restarted
//! from the measured state at the next frame, and the observer's convergence from there
//! is excluded from the figures, counted. A rig restart ([`ReplayEngine::start_run`])
//! rebuilds it as at the start of a session, even when the new run's indexes go on from
//! the old one's: two runs are never spliced into one segment. Figures are kept per
//! segment and for the session.

use flexlab_estimators::VelocityEstimate;
use flexlab_model::ActuatorSample;
use flexlab_pipeline::{Pipeline, PipelineCoefficients, PipelineOutput};
use serde::{Deserialize, Serialize};

use crate::frames::Frame;
use crate::gaps::{
    BridgedGap, GapInput, GapRule, InputSource, SegmentStart, SegmentSummary, KEPT_BRIDGES,
    KEPT_SEGMENTS,
};
use crate::rigid::{RigidAxisJudge, RigidAxisSummary};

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
    /// Samples whose velocity was judged against the reference ([`ChainReference`]).
    #[serde(default)]
    pub velocity_count: u64,
    /// Max |v_j − v̂_j| (m/s), `v_j` the reference velocity.
    #[serde(default)]
    pub velocity_max: f64,
    /// Σ (v_j − v̂_j)² (m²/s²).
    #[serde(default)]
    pub velocity_sum_sq: f64,
    /// Peak |v_j| of the reference over the whole segment, the motion before the
    /// convergence time included (m/s): the scale of the velocity percentages
    /// (docs/method.md §9).
    #[serde(default)]
    pub velocity_peak: f64,
}

impl MassAccumulator {
    /// One position error `x_j − x̂_j` (m).
    fn add_position(&mut self, e: f64) {
        self.count = self.count.saturating_add(1);
        self.max = self.max.max(e.abs());
        self.sum_sq += e * e;
    }

    /// One reference velocity `v_j` and its error `v_j − v̂_j` (m/s).
    fn add_velocity(&mut self, v: f64, e: f64) {
        self.velocity_count = self.velocity_count.saturating_add(1);
        self.velocity_max = self.velocity_max.max(e.abs());
        self.velocity_sum_sq += e * e;
        self.note_speed(v);
    }

    /// One reference velocity `v_j` (m/s) of the segment, judged or not: the peak speed
    /// the percentages refer to.
    fn note_speed(&mut self, v: f64) {
        self.velocity_peak = self.velocity_peak.max(v.abs());
    }
}

/// Reaction-force error accumulator against the reference ([`ChainReference`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ForceAccumulator {
    /// Samples judged.
    pub count: u64,
    /// Max |f − f̂| (N).
    pub max: f64,
    /// Σ (f − f̂)² (N²).
    pub sum_sq: f64,
    /// Σ f² (N²), for the error relative to the force's RMS.
    pub sum_sq_reference: f64,
}

impl ForceAccumulator {
    /// The errors so far, against a reference formed with `link` (`None` before a sample).
    fn summary(&self, link: Option<(f64, f64)>) -> Option<ReactionForceSummary> {
        (self.count > 0).then(|| {
            let rms = (self.sum_sq / self.count as f64).sqrt();
            let rms_ref = (self.sum_sq_reference / self.count as f64).sqrt();
            let (k0, b0) = link.unwrap_or((0.0, 0.0));
            ReactionForceSummary {
                samples: self.count,
                max_error: self.max,
                rms_error: rms,
                rms_reference: rms_ref,
                rms_error_pct: if rms_ref > 0.0 {
                    100.0 * rms / rms_ref
                } else {
                    0.0
                },
                k0,
                b0,
            }
        })
    }

    /// One reference force `f` and its error `f − f̂` (N).
    fn add(&mut self, f: f64, e: f64) {
        self.count = self.count.saturating_add(1);
        self.max = self.max.max(e.abs());
        self.sum_sq += e * e;
        self.sum_sq_reference += f * f;
    }
}

/// Half the span of the central difference of [`ChainReference`] (samples).
pub const REFERENCE_HALF_SPAN: usize = 2;
const SPAN: usize = 2 * REFERENCE_HALF_SPAN + 1;

/// The ground truth a replay can form beyond the positions, at one sample.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReferenceSample {
    /// Sample index (it lags the sample being replayed by [`REFERENCE_HALF_SPAN`]).
    pub index: u64,
    /// Sample time (ns).
    pub time_ns: u64,
    /// Reference velocities `v0..vn` (m/s): central differences of the actuator encoder
    /// (`v0`) and the auxiliary encoders over ±[`REFERENCE_HALF_SPAN`] samples.
    pub velocity: Vec<f64>,
    /// The estimated velocities `v̂0..v̂n` at that sample (m/s).
    pub velocity_estimate: Vec<f64>,
    /// Reference reaction force `k0·(x0 − x1) + b0·(v0 − v1)` (N, docs/method.md §1) from
    /// the encoders and the reference velocities, when the first link's `k0`, `b0` are known.
    pub reaction_force: Option<f64>,
    /// The reaction-force estimate `f̂` at that sample (N).
    pub reaction_force_estimate: f64,
    /// The reaction force the state observer's estimate implies, `k̂0·(x̂0 − x̂1) +
    /// b̂0·(v̂0 − v̂1)` with the identified first link (N, docs/method.md §9), when that link
    /// is known ([`ChainReference::with_estimate_link`]).
    pub reaction_force_state_observer: Option<f64>,
}

/// Reference signals from the encoders, for judging velocity and reaction-force estimates
/// (docs/method.md §9).
///
/// The rig publishes the positions of every mass (the actuator encoder and the auxiliary
/// encoders, quantised to the encoder resolution) and nothing else of its true state: the
/// velocities and the reaction force are formed here. A velocity is the central difference
/// `(x_{k+2} − x_{k−2})/(t_{k+2} − t_{k−2})`: no lag, quantisation noise `q/(√6·4·Ts)`
/// (0.1 mm/s at 1 µm and 1 ms) and a bias below 0.5 % at the `lab` rig's 11.9 Hz mode. The
/// reaction force is the first link's spring and damper (§1) on those positions and
/// velocities. The reference of sample `k` is known once sample `k + 2` has come; a gap,
/// a restart or a sample without auxiliary encoders starts it afresh.
#[derive(Debug, Clone)]
pub struct ChainReference {
    n: usize,
    link: Option<(f64, f64)>,
    /// The identified first link `(k̂0, b̂0)` of the state observer's reaction force.
    estimate_link: Option<(f64, f64)>,
    len: usize,
    last_index: u64,
    index: [u64; SPAN],
    time_ns: [u64; SPAN],
    /// `SPAN` rows of `x0..xn`.
    x: Vec<f64>,
    /// `SPAN` rows of `v̂0..v̂n`.
    v_hat: Vec<f64>,
    /// `SPAN` rows of `x̂0..x̂n`.
    x_hat: Vec<f64>,
    f_hat: [f64; SPAN],
    out: ReferenceSample,
    ready: bool,
}

impl ChainReference {
    /// For a chain of `n` masses; `link`: the first link's `(k0, b0)` (N/m, N·s/m) for the
    /// reaction force, or `None` (velocities only).
    pub fn new(n: usize, link: Option<(f64, f64)>) -> Self {
        Self {
            n,
            link: link.filter(|(k, b)| k.is_finite() && b.is_finite()),
            estimate_link: None,
            len: 0,
            last_index: 0,
            index: [0; SPAN],
            time_ns: [0; SPAN],
            x: vec![0.0; SPAN * (n + 1)],
            v_hat: vec![0.0; SPAN * (n + 1)],
            x_hat: vec![0.0; SPAN * (n + 1)],
            f_hat: [0.0; SPAN],
            out: ReferenceSample {
                velocity: vec![0.0; n + 1],
                velocity_estimate: vec![0.0; n + 1],
                ..ReferenceSample::default()
            },
            ready: false,
        }
    }

    /// The first link's `(k0, b0)` the reaction force is formed with.
    pub fn link(&self) -> Option<(f64, f64)> {
        self.link
    }

    /// Also form the reaction force the state estimate implies,
    /// `k̂0·(x̂0 − x̂1) + b̂0·(v̂0 − v̂1)`, with the identified first link `(k̂0, b̂0)` (the
    /// model the observer was designed on; `None`: not formed).
    pub fn with_estimate_link(mut self, link: Option<(f64, f64)>) -> Self {
        self.estimate_link = link.filter(|(k, b)| k.is_finite() && b.is_finite());
        self
    }

    /// The identified first link of the state observer's reaction force, if any.
    pub fn estimate_link(&self) -> Option<(f64, f64)> {
        self.estimate_link
    }

    /// Forget the history (a gap or a restart).
    pub fn reset(&mut self) {
        self.len = 0;
        self.ready = false;
    }

    /// One sample: the actuator encoder position `x0`, the auxiliary encoders `x1..xn` (if
    /// logged), the state estimate `[x̂0..x̂n, v̂0..v̂n]` and `f̂`. Returns the reference of
    /// the sample [`REFERENCE_HALF_SPAN`] earlier once it is known.
    pub fn push(
        &mut self,
        index: u64,
        time_ns: u64,
        x0: f64,
        aux: Option<&[f64]>,
        estimate: &[f64],
        f_hat: f64,
    ) -> Option<&ReferenceSample> {
        let w = self.n + 1;
        let aux = match aux {
            Some(a) if a.len() == self.n && estimate.len() == 2 * w => a,
            _ => {
                self.reset();
                return None;
            }
        };
        if self.len > 0 && self.last_index.checked_add(1) != Some(index) {
            self.reset();
        }
        self.last_index = index;
        if self.len == SPAN {
            self.index.copy_within(1.., 0);
            self.time_ns.copy_within(1.., 0);
            self.f_hat.copy_within(1.., 0);
            self.x.copy_within(w.., 0);
            self.v_hat.copy_within(w.., 0);
            self.x_hat.copy_within(w.., 0);
            self.len -= 1;
        }
        let r = self.len;
        self.index[r] = index;
        self.time_ns[r] = time_ns;
        self.f_hat[r] = f_hat;
        self.x[r * w] = x0;
        self.x[r * w + 1..(r + 1) * w].copy_from_slice(aux);
        self.v_hat[r * w..(r + 1) * w].copy_from_slice(&estimate[w..]);
        self.x_hat[r * w..(r + 1) * w].copy_from_slice(&estimate[..w]);
        self.len += 1;
        self.ready = false;
        if self.len < SPAN {
            return None;
        }
        let dt = self.time_ns[SPAN - 1].saturating_sub(self.time_ns[0]) as f64 * 1e-9;
        if dt <= 0.0 {
            return None;
        }
        let c = REFERENCE_HALF_SPAN;
        let last = (SPAN - 1) * w;
        for j in 0..w {
            self.out.velocity[j] = (self.x[last + j] - self.x[j]) / dt;
        }
        self.out
            .velocity_estimate
            .copy_from_slice(&self.v_hat[c * w..(c + 1) * w]);
        self.out.index = self.index[c];
        self.out.time_ns = self.time_ns[c];
        self.out.reaction_force_estimate = self.f_hat[c];
        self.out.reaction_force = match self.link {
            Some((k0, b0)) if self.n >= 1 => {
                let x = &self.x[c * w..];
                let v = &self.out.velocity;
                Some(k0 * (x[0] - x[1]) + b0 * (v[0] - v[1]))
            }
            _ => None,
        };
        self.out.reaction_force_state_observer = match self.estimate_link {
            Some((k0, b0)) if self.n >= 1 => {
                let x = &self.x_hat[c * w..];
                let v = &self.v_hat[c * w..];
                Some(k0 * (x[0] - x[1]) + b0 * (v[0] - v[1]))
            }
            _ => None,
        };
        self.ready = true;
        Some(&self.out)
    }

    /// The reference returned by the last [`ChainReference::push`], if it returned one.
    pub fn current(&self) -> Option<&ReferenceSample> {
        self.ready.then_some(&self.out)
    }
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
    /// The set-point the law used at this sample (m); `None` without a control law.
    pub target: Option<f64>,
    /// The controller mode: the logged one, else the replayed law (`lqr`, `lqr-finite`,
    /// `pid`, `off`).
    pub mode: &'a str,
    /// Contiguous segment (1-based): a gap or a rig restart begins the next one.
    pub segment: u64,
    /// The reference velocities and reaction force of an earlier sample, once known
    /// ([`ChainReference`]; not formed while the chain is not judged).
    pub reference: Option<&'a ReferenceSample>,
    /// The samples of a short gap just before this frame that the observer predicted
    /// through (docs/method.md §7.2), oldest first; empty without one.
    pub predicted: Predicted<'a>,
}

/// The samples predicted through a short gap: their indexes and times and the observer's
/// state estimate after each prediction (no measurement, no output of the law).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Predicted<'a> {
    /// The first predicted sample's index (the others follow it).
    pub first: u64,
    /// Each predicted sample's time (ns), interpolated between the frames around the gap.
    pub time_ns: &'a [u64],
    /// The state estimates, `2(n + 1)` per sample, concatenated.
    pub estimates: &'a [f64],
}

impl<'a> Predicted<'a> {
    /// The predicted samples: `(index, time_ns, estimate)`, oldest first.
    pub fn samples(&self) -> impl Iterator<Item = (u64, u64, &'a [f64])> + 'a {
        let dim = self
            .estimates
            .len()
            .checked_div(self.time_ns.len())
            .unwrap_or(0);
        let first = self.first;
        self.time_ns
            .iter()
            .zip(self.estimates.chunks_exact(dim.max(1)))
            .enumerate()
            .map(move |(m, (t, e))| (first.saturating_add(m as u64), *t, e))
    }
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
    /// Input fallbacks of the pipelines of earlier segments (each segment starts a new one).
    earlier_fallbacks: u64,
    reference: ChainReference,
    force: ForceAccumulator,
    /// The state observer's reaction force against the same reference.
    force_state_observer: ForceAccumulator,
    /// What a gap does ([`crate::gaps`]).
    gap_rule: GapRule,
    /// The input at the start of a gap after the last frame ([`GapInput::before`]), where
    /// it came from, and that frame's encoder position (for the drive velocity across a
    /// bridged gap).
    held: (f64, InputSource),
    last_position: f64,
    /// The sample time of the last frame (ns).
    last_time_ns: u64,
    /// The samples predicted just before the current frame ([`Predicted`]): first index,
    /// times, estimates (reserved for the longest short gap).
    predicted_first: u64,
    predicted_times: Vec<u64>,
    predicted_estimates: Vec<f64>,
    /// The logged commands of the missing samples before the next frame, `(index,
    /// current)`, in index order ([`ReplayEngine::gap_command`]; at most the longest short
    /// gap's).
    gap_commands: Vec<(u64, f64)>,
    /// The convergence window of the current segment (samples).
    window: u64,
    predicted: u64,
    bridged: u64,
    gap_restarts: u64,
    excluded: u64,
    /// The current segment's figures, and the finished segments' (the first
    /// [`KEPT_SEGMENTS`]).
    segment: SegmentAccumulator,
    finished: Vec<SegmentAccumulator>,
    /// A rigid axis (`n = 0`): the actuator's figures ([`crate::rigid`]); `None` with a chain.
    rigid: Option<RigidAxisJudge>,
}

/// The figures of the segment under way.
#[derive(Debug, Clone)]
struct SegmentAccumulator {
    number: u64,
    window: u64,
    start: SegmentStart,
    first_index: u64,
    last_index: u64,
    frames: u64,
    predicted: u64,
    bridged_gaps: u64,
    bridged: Vec<BridgedGap>,
    excluded: u64,
    masses: Vec<MassAccumulator>,
}

impl SegmentAccumulator {
    fn new(number: u64, window: u64, start: SegmentStart, first_index: u64, n: usize) -> Self {
        Self {
            number,
            window,
            start,
            first_index,
            last_index: first_index,
            frames: 0,
            predicted: 0,
            bridged_gaps: 0,
            bridged: Vec::new(),
            excluded: 0,
            masses: vec![MassAccumulator::default(); n],
        }
    }

    fn summary(&self, step: f64) -> SegmentSummary {
        SegmentSummary {
            segment: self.number,
            start: self.start,
            first_index: self.first_index,
            last_index: self.last_index,
            frames: self.frames,
            predicted_samples: self.predicted,
            bridged_gaps: self.bridged_gaps,
            bridged: self.bridged.clone(),
            convergence_window: self.window,
            excluded_samples: self.excluded,
            masses: mass_summaries(&self.masses, step),
        }
    }
}

/// The per-mass figures of `masses` (% of `step`, velocities % of each mass's peak).
fn mass_summaries(masses: &[MassAccumulator], step: f64) -> Vec<MassSummary> {
    masses
        .iter()
        .enumerate()
        .map(|(j, a)| {
            let rms = if a.count > 0 {
                (a.sum_sq / a.count as f64).sqrt()
            } else {
                0.0
            };
            let rms_v = if a.velocity_count > 0 {
                (a.velocity_sum_sq / a.velocity_count as f64).sqrt()
            } else {
                0.0
            };
            let of_peak = |v: f64| {
                if a.velocity_peak > 0.0 {
                    100.0 * v / a.velocity_peak
                } else {
                    0.0
                }
            };
            MassSummary {
                mass: j + 1,
                samples: a.count,
                max_position: a.max,
                rms_position: rms,
                max_position_pct: 100.0 * a.max / step,
                rms_position_pct: 100.0 * rms / step,
                velocity_samples: a.velocity_count,
                max_velocity: a.velocity_max,
                rms_velocity: rms_v,
                peak_velocity: a.velocity_peak,
                max_velocity_pct: of_peak(a.velocity_max),
                rms_velocity_pct: of_peak(rms_v),
            }
        })
        .collect()
}

/// The name of a law, as the `mode` of samples that logged none.
fn law_name(law: &flexlab_pipeline::LawCoefficients) -> &'static str {
    use flexlab_pipeline::LawCoefficients as L;
    match law {
        L::Fixed { .. } => "lqr",
        L::Scheduled { .. } => "lqr-finite",
        L::Pid { .. } => "pid",
        L::Off => "off",
    }
}

/// The first field of a logged estimate that differs from the replayed one as `f64` bits
/// (disturbance, reaction force, command, then the state in order), if any. Field names
/// are only built for the difference found (formatting one per state entry and sample
/// would cost more than the pipeline step).
fn estimate_difference(
    index: u64,
    logged: &crate::frames::LoggedEstimate,
    output: &PipelineOutput,
    est: &[f64],
) -> Option<Difference> {
    let same = |a: f64, b: f64| a.to_bits() == b.to_bits();
    let all_same = same(logged.disturbance, output.disturbance)
        && same(logged.reaction_force, output.reaction_force)
        && same(logged.command, output.command.current)
        && logged.state.iter().zip(est).all(|(a, b)| same(*a, *b));
    if all_same {
        return None;
    }
    let difference = |field: String, logged: f64, replayed: f64| Difference {
        index,
        field,
        logged,
        replayed,
    };
    if !same(logged.disturbance, output.disturbance) {
        return Some(difference(
            "disturbance".into(),
            logged.disturbance,
            output.disturbance,
        ));
    }
    if !same(logged.reaction_force, output.reaction_force) {
        return Some(difference(
            "reaction_force".into(),
            logged.reaction_force,
            output.reaction_force,
        ));
    }
    if !same(logged.command, output.command.current) {
        return Some(difference(
            "command".into(),
            logged.command,
            output.command.current,
        ));
    }
    let (j, (a, b)) = logged
        .state
        .iter()
        .zip(est)
        .enumerate()
        .find(|(_, (a, b))| !same(**a, **b))?;
    Some(difference(format!("state[{j}]"), *a, *b))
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
        let link = coefficients
            .params
            .as_ref()
            .and_then(|p| Some((*p.chain.stiffness.first()?, *p.chain.damping.first()?)));
        // A rigid axis's observer is `encoder`: one output, `L0` its gain on `x0`.
        let rigid = (n == 0).then(|| {
            let gain = coefficients.observer.l.first().copied().unwrap_or(0.0);
            RigidAxisJudge::new(gain, convergence_samples)
        });
        let gap_rule = GapRule::new(
            coefficients.ts,
            pipeline.lowest_mode(),
            pipeline.observer_time_constant(),
            convergence_samples,
        );
        Ok(Self {
            rigid,
            gap_rule,
            held: (0.0, InputSource::MeasuredCurrent),
            last_time_ns: 0,
            predicted_first: 0,
            predicted_times: Vec::with_capacity(gap_rule.short_max as usize),
            predicted_estimates: Vec::with_capacity(
                (gap_rule.short_max as usize).saturating_mul(2 * (n + 1)),
            ),
            gap_commands: Vec::with_capacity(gap_rule.short_max as usize),
            last_position: 0.0,
            window: convergence_samples,
            predicted: 0,
            bridged: 0,
            gap_restarts: 0,
            excluded: 0,
            segment: SegmentAccumulator::new(0, convergence_samples, SegmentStart::Start, 0, n),
            finished: Vec::new(),
            reference: ChainReference::new(n, link).with_estimate_link(link),
            force: ForceAccumulator::default(),
            force_state_observer: ForceAccumulator::default(),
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
            earlier_fallbacks: 0,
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
            self.segment.masses.fill(MassAccumulator::default());
            for s in &mut self.finished {
                s.masses.fill(MassAccumulator::default());
                s.excluded = 0;
            }
            self.segment.excluded = 0;
            self.excluded = 0;
            self.force = ForceAccumulator::default();
            self.force_state_observer = ForceAccumulator::default();
            self.reference.reset();
        }
    }

    /// The first link's `(k0, b0)` the reference reaction force is formed with (by default
    /// those of the parameters the coefficients were designed from, when logged: an
    /// identified model; a simulated rig's true values are better when known). `None`:
    /// no reference reaction force.
    pub fn set_reference_link(&mut self, link: Option<(f64, f64)>) {
        let estimate_link = self.reference.estimate_link();
        self.reference = ChainReference::new(self.n, link).with_estimate_link(estimate_link);
    }

    /// The first link's `(k0, b0)` of the reference reaction force, if any.
    pub fn reference_link(&self) -> Option<(f64, f64)> {
        self.reference.link()
    }

    /// What a gap does ([`crate::gaps`], docs/method.md §7.2).
    pub fn gap_rule(&self) -> GapRule {
        self.gap_rule
    }

    /// Replace the gap rule (a study of bridging against restarting; the default is
    /// [`GapRule::new`] on the pipeline's model and observer).
    pub fn set_gap_rule(&mut self, rule: GapRule) {
        self.gap_rule = rule;
        let g = rule.short_max as usize;
        self.predicted_times.reserve(g);
        self.gap_commands.reserve(g);
        self.predicted_estimates
            .reserve(g.saturating_mul(2 * (self.n + 1)));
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

    /// The logged command `current` (A) of sample `index`, which has no frame (its sensors
    /// are missing): the current over the interval after it, taken when the gap it is in
    /// is predicted through (docs/method.md §7.2). Kept until the next frame, at most as
    /// many as the longest short gap has samples (a longer gap restarts: its commands are
    /// of no use).
    pub fn gap_command(&mut self, index: u64, current: f64) {
        if current.is_finite() && (self.gap_commands.len() as u64) < self.gap_rule.short_max {
            self.gap_commands.push((index, current));
        }
    }

    /// Replay one frame: begin a segment where the frames are not contiguous, form the
    /// actuator sample, step the pipeline, verify it against the log, judge the chain and
    /// hand back what was computed. Allocates nothing unless a first difference is found.
    pub fn step<'a>(&'a mut self, frame: &'a Frame) -> Result<ReplayedSample<'a>, EngineError> {
        self.predicted_times.clear();
        self.predicted_estimates.clear();
        self.continue_or_begin_segment(frame)?;
        self.gap_commands.clear();
        self.frames = self.frames.saturating_add(1);
        let sample = self.actuator_sample(frame);
        if let Some(t) = frame.estimate.as_ref().and_then(|e| e.target) {
            // Follow the logged set-point (sequences, trajectories).
            self.pipeline.set_target(t);
        }
        let output = self.pipeline.step(&sample);
        if self.verify {
            self.verify_against_log(frame, &output)?;
        }
        self.judge_positions(frame);
        let judged = self.judge_reference(frame, &output);
        let rigid_judged = match self.rigid.as_mut() {
            Some(r) => r.push(self.since_start, frame, self.pipeline.estimate(), &output),
            None => false,
        };
        self.since_start = self.since_start.saturating_add(1);
        self.hold_input(frame, &output);
        let target = match self.coefficients.law {
            flexlab_pipeline::LawCoefficients::Off => None,
            _ => Some(self.pipeline.target()),
        };
        let this: &'a Self = self;
        Ok(ReplayedSample {
            frame,
            output,
            estimate: this.pipeline.estimate(),
            target,
            mode: frame
                .estimate
                .as_ref()
                .map_or(law_name(&this.coefficients.law), |e| e.mode.as_str()),
            segment: this.segments,
            reference: match (&this.rigid, judged, rigid_judged) {
                (_, true, _) => this.reference.current(),
                (Some(r), _, true) => r.reference().current(),
                _ => None,
            },
            predicted: Predicted {
                first: this.predicted_first,
                time_ns: &this.predicted_times,
                estimates: &this.predicted_estimates,
            },
        })
    }

    /// Take `frame` as the next one (docs/method.md §7.2). After a short gap, predict
    /// through it ([`ReplayEngine::bridge`]) and go on. After a long gap, a rig restart,
    /// or at the first frame, begin a new segment — the pipeline rebuilt from its
    /// coefficients after a first segment; after a long gap restarted from the measured
    /// state (every mass at the encoder position, moving at the drive velocity) with the
    /// restart's convergence window, otherwise at rest at the frame's encoder position (a
    /// run that starts at sample 0 starts where the pipeline does) with the ordinary one;
    /// the reference and velocity estimate started afresh.
    fn continue_or_begin_segment(&mut self, frame: &Frame) -> Result<(), EngineError> {
        let contiguous = !self.new_run
            && self
                .last_index
                .is_some_and(|k| k.checked_add(1) == Some(frame.index));
        // Samples missing since the last frame of this run (a gap), if any.
        let missing = match self.last_index {
            Some(k) if !contiguous && !self.new_run && frame.index > k => Some(frame.index - k - 1),
            _ => None,
        };
        if let Some(g) = missing.filter(|&g| g <= self.gap_rule.short_max) {
            self.bridge(frame, g);
        } else if !contiguous {
            if self.last_index.is_some() {
                // A long gap or a rig restart: the pipeline rebuilt from its coefficients.
                self.earlier_fallbacks = self
                    .earlier_fallbacks
                    .saturating_add(self.pipeline.input_fallbacks());
                self.pipeline = Pipeline::from_coefficients(&self.coefficients)?;
            }
            let start = match missing {
                Some(g) => {
                    // A long gap: restart from the measured state (§7.2; the drive velocity,
                    // 0 where the record has none), its convergence excluded from the figures.
                    let v = if frame.velocity.is_finite() {
                        frame.velocity
                    } else {
                        0.0
                    };
                    self.pipeline.restart_moving(frame.position, v);
                    self.gap_restarts = self.gap_restarts.saturating_add(1);
                    self.window = self.gap_rule.restart_window;
                    SegmentStart::Gap { missing: g }
                }
                None => {
                    if (self.last_index.is_some() && !self.new_run) || frame.index != 0 {
                        self.pipeline.restart_at(frame.position);
                    }
                    self.window = self.convergence_samples;
                    if self.last_index.is_some() {
                        SegmentStart::RigRestart
                    } else {
                        SegmentStart::Start
                    }
                }
            };
            self.new_run = false;
            self.begin_segment(start, frame.index);
            self.since_start = 0;
            self.reference.reset();
            if let Some(r) = self.rigid.as_mut() {
                r.reset();
            }
            if let Some(v) = self.velocity.as_mut() {
                v.restart();
            }
        }
        self.last_index = Some(frame.index);
        self.last_position = frame.position;
        self.last_time_ns = frame.time_ns;
        self.segment.last_index = frame.index;
        self.segment.frames = self.segment.frames.saturating_add(1);
        Ok(())
    }

    /// Close the segment under way (kept among the first [`KEPT_SEGMENTS`]) and begin the
    /// next at `first_index`.
    fn begin_segment(&mut self, start: SegmentStart, first_index: u64) {
        self.segments = self.segments.saturating_add(1);
        let next = SegmentAccumulator::new(self.segments, self.window, start, first_index, self.n);
        let previous = std::mem::replace(&mut self.segment, next);
        if previous.number > 0 && self.finished.len() < KEPT_SEGMENTS {
            self.finished.push(previous);
        }
    }

    /// Predict through the `g` samples missing before `frame` (a short gap, §7.2): the
    /// state observer's time update with the gap's input ([`GapInput`]), the drive's
    /// velocity estimate (where it is derived) stepped on the encoder positions
    /// interpolated linearly across the gap, the convergence clock run on; the predicted
    /// samples counted and the gap named in the segment.
    fn bridge(&mut self, frame: &Frame, g: u64) {
        let input = GapInput {
            before: self.held.0,
            source: self.held.1,
            after: frame.current,
        };
        self.predicted_first = frame.index - g;
        let (t_a, t_b) = (self.last_time_ns, frame.time_ns.max(self.last_time_ns));
        let (x_a, x_b) = (self.last_position, frame.position);
        let mut logged_commands = 0u64;
        for m in 1..=g {
            // The interval into predicted sample `a + m` follows sample `a + m − 1`: for
            // m ≥ 2 a missing sample, whose command may be logged.
            let before = frame.index - g + m - 2;
            let logged = (m >= 2)
                .then(|| self.gap_commands.iter().find(|(i, _)| *i == before))
                .flatten()
                .map(|(_, c)| *c);
            logged_commands += u64::from(logged.is_some());
            let estimate = self
                .pipeline
                .predict(logged.unwrap_or_else(|| input.at(m, g)));
            self.predicted_estimates.extend_from_slice(estimate);
            // The sample times between the frames around the gap, in proportion; the
            // drive's velocity estimate (where the record derives it) on the encoder
            // positions interpolated likewise.
            let w = m as f64 / (g as f64 + 1.0);
            self.predicted_times
                .push(t_a.saturating_add(((t_b - t_a) as f64 * w) as u64));
            if let Some(v) = self.velocity.as_mut() {
                v.step(x_a + (x_b - x_a) * w);
            }
        }
        self.since_start = self.since_start.saturating_add(g);
        self.predicted = self.predicted.saturating_add(g);
        self.bridged = self.bridged.saturating_add(1);
        let s = &mut self.segment;
        s.predicted = s.predicted.saturating_add(g);
        s.bridged_gaps = s.bridged_gaps.saturating_add(1);
        if s.bridged.len() < KEPT_BRIDGES {
            s.bridged.push(BridgedGap {
                first: frame.index - g,
                last: frame.index - 1,
                input,
                logged_commands,
            });
        }
    }

    /// The input at the start of a gap after `frame` ([`GapInput::before`]): its logged
    /// command (the current of the next interval, §2), else the replayed law's command,
    /// else its measured current.
    fn hold_input(&mut self, frame: &Frame, output: &PipelineOutput) {
        self.held = match frame.command {
            Some((c, _)) if c.is_finite() => (c, InputSource::LoggedCommand),
            _ if !matches!(
                self.coefficients.law,
                flexlab_pipeline::LawCoefficients::Off
            ) =>
            {
                (output.command.current, InputSource::LawCommand)
            }
            _ => (frame.current, InputSource::MeasuredCurrent),
        };
    }

    /// The pipeline's input of `frame`: its velocity, or where the record had none (NaN)
    /// the drive's estimate from the encoder position (docs/method.md §2), counted. The
    /// estimate is stepped on every frame so it is current when a record lacks one.
    fn actuator_sample(&mut self, frame: &Frame) -> ActuatorSample {
        let mut velocity = frame.velocity;
        if let Some(v) = self.velocity.as_mut() {
            let derived = v.step(frame.position);
            if velocity.is_nan() {
                velocity = derived;
                self.velocity_derived = self.velocity_derived.saturating_add(1);
            }
        }
        ActuatorSample {
            index: frame.index,
            time_ns: frame.time_ns,
            current: frame.current,
            position: frame.position,
            velocity,
        }
    }

    /// Compare what the pipeline computed for `frame` with what online control logged, as
    /// `f64` bits: the logged estimate (disturbance, reaction force, command, state) counts
    /// as a verified sample, and the first field that differs — there or in the logged
    /// command message — is kept ([`Difference`]). A logged state of another length is an
    /// error.
    fn verify_against_log(
        &mut self,
        frame: &Frame,
        output: &PipelineOutput,
    ) -> Result<(), EngineError> {
        let est = self.pipeline.estimate();
        if let Some(logged) = frame.estimate.as_ref() {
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
            if self.first_difference.is_none() {
                self.first_difference = estimate_difference(frame.index, logged, output, est);
            }
            self.verified = self.verified.saturating_add(1);
        }
        if let Some((current, _)) = frame.command {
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
        Ok(())
    }

    /// The position estimates `x̂1..x̂n` of `frame` against its auxiliary encoders, once the
    /// segment is past the convergence time and while the chain is judged.
    fn judge_positions(&mut self, frame: &Frame) {
        let Some(aux) = &frame.aux else {
            return;
        };
        if !self.judge_chain || aux.len() != self.n {
            return;
        }
        if self.since_start >= self.window {
            let est = self.pipeline.estimate();
            let both = self.masses.iter_mut().zip(self.segment.masses.iter_mut());
            for (j, (acc, seg)) in both.enumerate() {
                let e = aux[j] - est[j + 1];
                acc.add_position(e);
                seg.add_position(e);
            }
        } else {
            // Inside the segment's convergence window: excluded, counted.
            self.excluded = self.excluded.saturating_add(1);
            self.segment.excluded = self.segment.excluded.saturating_add(1);
        }
    }

    /// Push `frame` into the reference ([`ChainReference`]) while the chain is judged, and
    /// judge the velocity and reaction-force estimates of the sample
    /// [`REFERENCE_HALF_SPAN`] back once that sample is past the convergence time. Whether
    /// the reference gave a sample.
    fn judge_reference(&mut self, frame: &Frame, output: &PipelineOutput) -> bool {
        let judged = self.judge_chain
            && self
                .reference
                .push(
                    frame.index,
                    frame.time_ns,
                    frame.position,
                    frame.aux.as_deref(),
                    self.pipeline.estimate(),
                    output.reaction_force,
                )
                .is_some();
        let settled = self.window.saturating_add(REFERENCE_HALF_SPAN as u64);
        let Some(r) = self.reference.current().filter(|_| judged) else {
            return false;
        };
        if self.since_start >= settled {
            let both = self.masses.iter_mut().zip(self.segment.masses.iter_mut());
            for (j, (acc, seg)) in both.enumerate() {
                let v = r.velocity[j + 1];
                acc.add_velocity(v, v - r.velocity_estimate[j + 1]);
                seg.add_velocity(v, v - r.velocity_estimate[j + 1]);
            }
            if let Some(f) = r.reaction_force {
                self.force.add(f, f - r.reaction_force_estimate);
                if let Some(f_so) = r.reaction_force_state_observer {
                    self.force_state_observer.add(f, f - f_so);
                }
            }
        } else {
            // The motion before convergence sets the peak speed the percentages refer to.
            let both = self.masses.iter_mut().zip(self.segment.masses.iter_mut());
            for (j, (acc, seg)) in both.enumerate() {
                acc.note_speed(r.velocity[j + 1]);
                seg.note_speed(r.velocity[j + 1]);
            }
        }
        true
    }

    /// Summary of the replay so far.
    pub fn summary(&self, step: f64) -> ReplaySummary {
        let segment_figures = self
            .finished
            .iter()
            .chain((self.segment.number > 0).then_some(&self.segment))
            .map(|s| s.summary(step))
            .collect();
        ReplaySummary {
            frames: self.frames,
            segments: self.segments,
            restarts: self.restarts,
            verified_samples: self.verified,
            first_difference: self.first_difference.clone(),
            reaction_force: self.force.summary(self.reference.link()),
            reaction_force_state_observer: self.force_state_observer.summary(self.reference.link()),
            rigid_axis: self.rigid.as_ref().map(RigidAxisJudge::summary),
            velocity_derived: self.velocity_derived,
            input_fallbacks: self
                .earlier_fallbacks
                .saturating_add(self.pipeline.input_fallbacks()),
            masses: mass_summaries(&self.masses, step),
            gap_rule: Some(self.gap_rule),
            predicted_samples: self.predicted,
            bridged_gaps: self.bridged,
            gap_restarts: self.gap_restarts,
            excluded_samples: self.excluded,
            segment_figures,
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
    /// Samples whose velocity was judged against the reference velocity
    /// ([`ChainReference`]: central differences of the auxiliary encoder).
    #[serde(default)]
    pub velocity_samples: u64,
    /// Max |v_j − v̂_j| (m/s).
    #[serde(default)]
    pub max_velocity: f64,
    /// RMS |v_j − v̂_j| (m/s).
    #[serde(default)]
    pub rms_velocity: f64,
    /// Peak |v_j| of the reference (m/s).
    #[serde(default)]
    pub peak_velocity: f64,
    /// Max velocity error, % of the peak velocity of the segment during motion
    /// ([`MassAccumulator::velocity_peak`], docs/method.md §9).
    #[serde(default)]
    pub max_velocity_pct: f64,
    /// RMS velocity error, % of the peak velocity.
    #[serde(default)]
    pub rms_velocity_pct: f64,
}

/// The reaction-force estimate against the reference reaction force ([`ChainReference`]:
/// the first link's spring and damper on the encoders).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReactionForceSummary {
    /// Samples judged.
    pub samples: u64,
    /// Max |f − f̂| (N).
    pub max_error: f64,
    /// RMS |f − f̂| (N).
    pub rms_error: f64,
    /// RMS of the reference force (N).
    pub rms_reference: f64,
    /// RMS error, % of the reference force's RMS.
    pub rms_error_pct: f64,
    /// The first link's stiffness the reference used (N/m).
    pub k0: f64,
    /// The first link's damping the reference used (N·s/m).
    pub b0: f64,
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
    /// Samples where the measured current differed from the logged command by more than the
    /// pipeline's tolerance, so the state observer took the measurement (docs/method.md §7).
    #[serde(default)]
    pub input_fallbacks: u64,
    /// Errors per chain mass.
    pub masses: Vec<MassSummary>,
    /// The reaction-force observer's `f̂` (docs/method.md §5) against its reference, when
    /// the first link is known and the chain was judged. Context, judged against no target:
    /// `f̂` is the low-frequency force a DOB-style compensation uses, low-passed at `g_reac`
    /// by design, so the chain's modes are missing from it.
    #[serde(default)]
    pub reaction_force: Option<ReactionForceSummary>,
    /// The reaction force the state observer's estimate implies, `k̂0·(x̂0 − x̂1) +
    /// b̂0·(v̂0 − v̂1)` with the identified first link, against the same reference
    /// (docs/method.md §9).
    #[serde(default)]
    pub reaction_force_state_observer: Option<ReactionForceSummary>,
    /// What a gap did ([`crate::gaps`], docs/method.md §7.2).
    #[serde(default)]
    pub gap_rule: Option<GapRule>,
    /// Samples predicted through short gaps (no measurement, no output rows).
    #[serde(default)]
    pub predicted_samples: u64,
    /// Short gaps predicted through.
    #[serde(default)]
    pub bridged_gaps: u64,
    /// Long gaps after which the observer restarted from the measured state.
    #[serde(default)]
    pub gap_restarts: u64,
    /// Frames with ground truth inside a segment's convergence window, excluded from the
    /// figures (every segment's, the session's first included).
    #[serde(default)]
    pub excluded_samples: u64,
    /// The figures of each segment (the first [`KEPT_SEGMENTS`]); `masses` above are the
    /// session's, every segment together.
    #[serde(default)]
    pub segment_figures: Vec<SegmentSummary>,
    /// A rigid axis (no chain masses): the state observer's and the disturbance observer's
    /// figures against the actuator encoder (docs/method.md §10); absent with a chain.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rigid_axis: Option<RigidAxisSummary>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexlab_model::RigConfig;
    use flexlab_rig::{Rig, RigOptions};

    /// The references against the simulated rig's true state, which the log does not hold:
    /// velocities within the quantisation bound plus a percent of the peak, the reaction
    /// force within what that bound gives through the first link.
    #[test]
    fn references_follow_the_rigs_true_velocities_and_reaction_force() {
        let cfg = RigConfig::lab();
        let n = cfg.n();
        let mut rig = Rig::new(&cfg, RigOptions::default()).expect("rig");
        let (k0, b0) = (cfg.chain.stiffness[0], cfg.chain.damping[0]);
        let mut reference = ChainReference::new(n, Some((k0, b0)));
        let estimate = vec![0.0; 2 * (n + 1)];
        let mut truth: Vec<(Vec<f64>, f64)> = Vec::new();
        let (mut err_v, mut peak_v, mut err_f, mut peak_f, mut count) =
            (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0);
        for k in 0..3000u64 {
            let f = rig.frame().clone();
            truth.push((rig.true_state().to_vec(), rig.true_reaction_force()));
            if let Some(r) = reference.push(
                f.actuator.index,
                f.actuator.time_ns,
                f.actuator.position,
                Some(&f.aux),
                &estimate,
                0.0,
            ) {
                let (state, force) = &truth[r.index as usize];
                for j in 0..=n {
                    err_v = err_v.max((r.velocity[j] - state[n + 1 + j]).abs());
                    peak_v = peak_v.max(state[n + 1 + j].abs());
                }
                let fr = r.reaction_force.expect("the link is known");
                err_f = err_f.max((fr - force).abs());
                peak_f = peak_f.max(force.abs());
                assert_eq!(r.index + REFERENCE_HALF_SPAN as u64, f.actuator.index);
                count += 1;
            }
            let t = k as f64 * cfg.ts;
            let tau = std::f64::consts::TAU;
            rig.step(0.3 * (tau * 3.0 * t).sin() + 0.2 * (tau * 11.0 * t).sin());
        }
        assert_eq!(count, 3000 - 2 * REFERENCE_HALF_SPAN);
        let q = cfg.encoder_resolution;
        let v_bound = q / (2.0 * REFERENCE_HALF_SPAN as f64 * cfg.ts) + 0.01 * peak_v;
        assert!(peak_v > 0.01, "the chain moved: {peak_v} m/s");
        assert!(
            err_v < v_bound,
            "velocity error {err_v} m/s, bound {v_bound}"
        );
        let f_bound = k0 * q + 2.0 * b0 * v_bound + 0.01 * peak_f;
        assert!(
            err_f < f_bound,
            "force error {err_f} N, bound {f_bound} (peak {peak_f})"
        );
    }

    /// The state observer's reaction force is the identified first link on the estimate of
    /// the sample the reference is for (the centre of the span), not the latest one.
    #[test]
    fn the_state_observers_force_is_the_identified_link_on_the_centre_estimate() {
        let (k0, b0) = (250.0, 0.2);
        let mut r = ChainReference::new(1, Some((1.0, 0.0))).with_estimate_link(Some((k0, b0)));
        assert_eq!(r.estimate_link(), Some((k0, b0)));
        for k in 0..6u64 {
            // Estimate [x̂0, x̂1, v̂0, v̂1] of sample k.
            let x = k as f64;
            let est = [1e-3 * x, 0.5e-3 * x, 0.1 * x, 0.02 * x];
            if let Some(s) = r.push(k, k * 1_000_000, 0.0, Some(&[0.0]), &est, 0.0) {
                let c = (k - REFERENCE_HALF_SPAN as u64) as f64;
                let want = k0 * (1e-3 * c - 0.5e-3 * c) + b0 * (0.1 * c - 0.02 * c);
                let got = s.reaction_force_state_observer.expect("the link is known");
                assert!((got - want).abs() < 1e-12, "{got} {want}");
            }
        }
        let mut none = ChainReference::new(1, Some((1.0, 0.0)));
        for k in 0..5u64 {
            if let Some(s) = none.push(k, k * 1_000_000, 0.0, Some(&[0.0]), &[0.0; 4], 0.0) {
                assert_eq!(s.reaction_force_state_observer, None);
            }
        }
    }

    #[test]
    fn the_reference_starts_afresh_after_a_gap_and_without_aux() {
        let mut r = ChainReference::new(1, None);
        let est = [0.0; 4];
        let mut out = Vec::new();
        let push = |r: &mut ChainReference, k: u64, aux: Option<&[f64]>, out: &mut Vec<u64>| {
            if let Some(s) = r.push(k, k * 1_000_000, k as f64 * 1e-3, aux, &est, 0.0) {
                assert_eq!(s.reaction_force, None, "no link, no force");
                assert!((s.velocity[0] - 1.0).abs() < 1e-9, "{:?}", s.velocity);
                out.push(s.index);
            }
        };
        let aux = [0.0];
        for k in (0..8).chain(20..26) {
            push(&mut r, k, Some(&aux), &mut out);
        }
        // A sample without its auxiliary encoders breaks the run too.
        push(&mut r, 26, None, &mut out);
        for k in 27..32 {
            push(&mut r, k, Some(&aux), &mut out);
        }
        // Indexes at the end of u64: no overflow.
        for k in u64::MAX - 5..=u64::MAX {
            let _ = r.push(k, 0, 0.0, Some(&aux), &est, 0.0);
        }
        assert_eq!(out, vec![2, 3, 4, 5, 22, 23, 29]);
    }
}
