//! Replay of one MCAP session file, streaming (constant memory): read records with the
//! log layer's reader, decode them, reassemble frames ([`crate::frames`]), run the pipeline
//! ([`crate::engine`]) and hand every replayed sample to a sink.
//!
//! Parameters: the pipeline coefficients logged by online control (`flexlab.pipeline`
//! metadata) unless overridden by `--params`; without either, the design from the rig
//! configuration stored in the file, with a warning. The metadata is found wherever it is in
//! the file ([`SessionReader::all_metadata`]): a recorder started before the rig writes the
//! rig's configuration after the first samples.
//!
//! Foreign channels (another schema or encoding, no schema: a JSON annotation channel, a
//! ROS 2 topic) are skipped by the reader and named in the report's warnings with their
//! message counts. An encoder record without `velocity` gets the drive's estimate from
//! the encoder position ([`VelocityEstimate`], docs/method.md §2), counted
//! ([`ReplaySummary::velocity_derived`]) and stated in the warnings.
//!
//! A message that does not decode is skipped and counted, never more than it: the
//! reader skips one whose stamp is not protobuf, the decoder one whose body is not (both
//! are issues naming the channel and the message number). A rig's `start` event
//! ([`is_rig_start`]) after samples is a restart: the frames before it are released, and the next run — numbered on
//! or from 0 again — is a new segment ([`FrameAssembler::restart`],
//! [`ReplayEngine::start_run`]).

use std::path::Path;

use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_estimators::VelocityEstimate;
use flexlab_model::RigConfig;
use flexlab_pipeline::{Design, LawKind, PipelineCoefficients, PipelineParams, NUMERICS_REVISION};
use flexlab_recorder::{metadata, ForeignChannel, MessageView, ReadError, SessionReader};
use flexlab_schemas::{
    ActuatorEncoder, AuxEncoders, ControllerEstimate, CurrentCommand, MotorCurrent, SessionEvent,
    Topic,
};
use serde::{Deserialize, Serialize};

use crate::engine::{EngineError, ReplayEngine, ReplaySummary, ReplayedSample};
use crate::frames::{
    AssemblyCounts, EstimateRef, EventRef, FrameAssembler, Issue, RecordRef, Signal,
};

/// Metadata record with the online pipeline's coefficients (`coefficients`: JSON).
pub const PIPELINE_METADATA: &str = "flexlab.pipeline";
/// Metadata record naming the experiment (`name`, `parameters` JSON).
pub const EXPERIMENT_METADATA: &str = "flexlab.experiment";

/// Whether `e` is a rig's `start` event: kind `start` with a `start_index=<n>` word in its
/// detail, as the rig node sends it when a run begins. A controller's or an experiment's
/// own `start` event (`controller=…`, `experiment=…`) is not: they start on a running rig.
pub fn is_rig_start(e: &SessionEvent) -> bool {
    e.is_rig_start()
}

/// Errors that stop a replay before it produced anything useful.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error("{file}: {what}")]
    Params { file: String, what: String },
    #[error("{file}: {source}")]
    Engine {
        file: String,
        #[source]
        source: EngineError,
    },
    #[error("{file}: {what}")]
    Design { file: String, what: String },
}

/// How to replay.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Override the logged parameters (a `params.toml` from `flexlab identify`).
    pub params: Option<PipelineParams>,
    /// Override the observer variant (forces a redesign from parameters).
    pub observer: Option<ObserverVariant>,
    /// Seconds after each (re)start before errors are judged.
    pub convergence_time: f64,
    /// Reassembly window (samples).
    pub window: u64,
}

/// Where the coefficients came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ParamsSource {
    /// Logged by online control: a bit-exact verification is possible.
    Logged,
    /// `--params` or `--observer`: designed from parameters.
    Designed,
    /// The rig configuration in the file (true values of a simulated rig).
    RigConfiguration,
}

/// What one file's replay found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayReport {
    /// The file.
    pub file: String,
    /// Experiment name from the metadata, if any.
    pub experiment: Option<String>,
    /// Where the coefficients came from.
    pub params_source: ParamsSource,
    /// Engine summary (frames, segments, verification, errors vs aux encoders).
    pub summary: ReplaySummary,
    /// Input issues (gaps, duplicates, …), first 100.
    pub issues: Vec<String>,
    /// Total number of issues.
    pub issue_count: u64,
    /// Gaps in the actuator samples (exact ranges).
    pub gaps: Vec<(u64, u64)>,
    /// Where reading stopped early (truncated or corrupt file), if it did.
    pub read_error: Option<String>,
    /// The file ends without its summary and footer (its recorder did not close it: killed,
    /// or the file was cut short), read to its last whole record: the same test as
    /// `flexlab inspect`'s "complete" ([`SessionReader::finished`]). `flexlab recover`
    /// writes a complete copy.
    #[serde(default)]
    pub incomplete: bool,
    /// Warnings (parameter source etc.).
    pub warnings: Vec<String>,
    /// The session ran with the chain detached from the mover (its experiment parameters
    /// or the rig's `start` event say so): the chain estimates were not judged against the
    /// auxiliary encoders, and [`ReplaySummary::masses`] counts no samples.
    pub chain_detached: bool,
    /// Messages skipped because they do not decode (each one an issue naming it); the
    /// rest of their chunk was replayed.
    #[serde(default)]
    pub undecodable: u64,
    /// What became of every sample record (framed, incomplete, duplicate, late, non-finite, quarantined, conflicting).
    #[serde(default)]
    pub records: AssemblyCounts,
    /// Messages on channels that are not flexlab's (each channel named in the warnings),
    /// skipped.
    #[serde(default)]
    pub foreign_messages: u64,
}

impl ReplayReport {
    /// Whether the bit-exact verification found a difference.
    pub fn verify_failed(&self) -> bool {
        self.summary.first_difference.is_some()
    }
}

/// Decodes payloads into messages it keeps and reuses, so a replay allocates nothing per
/// record once warm; the [`Signal`] borrows from it until the next record.
#[derive(Debug, Default)]
struct Decoder {
    aux: AuxEncoders,
    estimate: ControllerEstimate,
    /// The record just decoded was the rig's `start` event saying the chain is detached
    /// ([`SessionEvent::says_chain_detached`]); taken by the caller.
    chain_detached: bool,
    /// The record just decoded was a rig's `start` event ([`is_rig_start`]: a run of the
    /// rig begins); taken by the caller.
    start: bool,
    /// An encoder record without `velocity` is a [`Signal::Position`] (its velocity is
    /// derived downstream); otherwise it is undecodable.
    derive_velocity: bool,
}

/// Whether the experiment parameters (`flexlab.experiment` metadata) say the chain was
/// detached (`"chain_attached": false`, as the actuator experiments write).
fn plan_says_detached(md: &[mcap::records::Metadata]) -> bool {
    meta_value(md, EXPERIMENT_METADATA, "parameters")
        .and_then(|p| serde_json::from_str::<serde_json::Value>(p).ok())
        .and_then(|v| v.get("chain_attached").and_then(serde_json::Value::as_bool))
        == Some(false)
}

/// Stop judging the chain of a session that ran with it detached, once, saying why.
fn chain_detached(report: &mut ReplayReport, engine: &mut ReplayEngine, why: &str) {
    if report.chain_detached {
        return;
    }
    report.chain_detached = true;
    engine.set_judge_chain(false);
    report.warnings.push(format!(
        "{}: the chain was detached in this session ({why}): its chain estimates are not \
         judged against the auxiliary encoders",
        report.file
    ));
}

impl Decoder {
    #[inline]
    fn signal(&mut self, topic: Topic, payload: &[u8]) -> Result<Option<Signal<'_>>, String> {
        use flexlab_schemas::wire::WireMerge;
        use prost::Message;
        let bad = |e: flexlab_schemas::WireError| format!("undecodable payload: {e}");
        let missing = |f: &str| format!("field `{f}` missing");
        Ok(Some(match topic {
            Topic::ActuatorCurrent => {
                let mut x = MotorCurrent::default();
                x.merge_wire(payload).map_err(bad)?;
                Signal::Current(x.current.ok_or_else(|| missing("current"))?)
            }
            Topic::ActuatorEncoder => {
                let mut x = ActuatorEncoder::default();
                x.merge_wire(payload).map_err(bad)?;
                let position = x.position.ok_or_else(|| missing("position"))?;
                match x.velocity {
                    Some(velocity) => Signal::Encoder { position, velocity },
                    None if self.derive_velocity => Signal::Position(position),
                    None => return Err(missing("velocity")),
                }
            }
            Topic::AuxEncoders => {
                self.aux.clear();
                self.aux.merge_wire(payload).map_err(bad)?;
                Signal::Aux(&self.aux.positions)
            }
            Topic::CommandCurrent => {
                let mut x = CurrentCommand::default();
                x.merge_wire(payload).map_err(bad)?;
                Signal::Command {
                    current: x.current.ok_or_else(|| missing("current"))?,
                    saturated: x.saturated,
                }
            }
            Topic::ControllerEstimate => {
                self.estimate.clear();
                self.estimate.merge_wire(payload).map_err(bad)?;
                let x = &self.estimate;
                Signal::Estimate(EstimateRef {
                    disturbance: x.disturbance.ok_or_else(|| missing("disturbance"))?,
                    reaction_force: x.reaction_force.ok_or_else(|| missing("reaction_force"))?,
                    state: &x.state,
                    command: x.command.ok_or_else(|| missing("command"))?,
                    mode: &x.mode,
                    target: x.target,
                })
            }
            Topic::Events => {
                // Rare: decoded in full (the body lacks only the stamp, which is not needed).
                let e = SessionEvent::decode(payload)
                    .map_err(|e| format!("undecodable payload: {e}"))?;
                self.chain_detached = e.says_chain_detached();
                self.start = is_rig_start(&e);
                return Ok(None);
            }
            Topic::Config => return Ok(None),
        }))
    }
}

/// The drive's velocity estimate of a session (docs/method.md §2): the rig's `g_f` and
/// `ts` from its configuration, else from the parameters the coefficients were designed
/// from.
fn drive_velocity(rig: Option<&RigConfig>, c: &PipelineCoefficients) -> Option<(f64, f64)> {
    rig.map(|r| (r.g_f, r.ts))
        .or_else(|| c.params.as_ref().map(|p| (p.g_f, p.ts)))
}

/// The note for `n` samples whose velocity was derived.
pub fn velocity_note(file: &str, n: u64, g_f: f64, ts: f64) -> String {
    format!(
        "{file}: {n} encoder records had no `velocity`: derived from the encoder position \
         with the drive's estimate v_k = a_f·v_(k−1) + (1 − a_f)·(x_k − x_(k−1))/Ts \
         (docs/method.md §2; g_f = {g_f} rad/s, Ts = {ts} s, from rest at each segment)"
    )
}

/// One note per foreign channel the reader skipped.
pub fn foreign_notes<R: std::io::Read + std::io::Seek>(reader: &SessionReader<R>) -> Vec<String> {
    reader
        .foreign_channels()
        .iter()
        .map(|f| foreign_note(reader.file_name(), f))
        .collect()
}

/// The note for a foreign channel `f` of `file` that was skipped: its topic, its message
/// count and why flexlab does not read it.
pub fn foreign_note(file: &str, f: &ForeignChannel) -> String {
    format!(
        "{file}: skipped foreign channel {} ({} messages): {}",
        f.topic, f.messages, f.why
    )
}

/// A warning when the file holds more than one distinct record `name` (entry `key`): a rig
/// restarted with another configuration, or a controller restarted with other coefficients,
/// in one recording. The replay uses the first for every segment, and says so.
fn differing_metadata(
    file: &str,
    md: &[mcap::records::Metadata],
    name: &str,
    key: &str,
) -> Option<String> {
    let mut distinct: Vec<&String> = Vec::new();
    for v in md
        .iter()
        .filter(|m| m.name == name)
        .filter_map(|m| m.metadata.get(key))
    {
        if !distinct.contains(&v) {
            distinct.push(v);
        }
    }
    (distinct.len() > 1).then(|| {
        format!(
            "{file}: {} differing `{name}` records (a restart with another configuration?); \
             every segment is replayed with the first",
            distinct.len()
        )
    })
}

fn meta_value<'a>(md: &'a [mcap::records::Metadata], name: &str, key: &str) -> Option<&'a String> {
    md.iter()
        .find(|m| m.name == name)
        .and_then(|m| m.metadata.get(key))
}

fn coefficients(
    file: &str,
    md: &[mcap::records::Metadata],
    opts: &ReplayOptions,
    warnings: &mut Vec<String>,
) -> Result<(PipelineCoefficients, ParamsSource), ReplayError> {
    let design = |p: PipelineParams| -> Result<PipelineCoefficients, ReplayError> {
        let d = Design::new(p).map_err(|e| ReplayError::Design {
            file: file.to_string(),
            what: format!("parameters give no valid design: {e}"),
        })?;
        let law = LawKind::Off;
        Ok(d.pipeline(law, 0.0)
            .map_err(|e| ReplayError::Design {
                file: file.to_string(),
                what: e.to_string(),
            })?
            .coefficients())
    };
    let logged = meta_value(md, PIPELINE_METADATA, "coefficients");
    if opts.params.is_none() && opts.observer.is_none() {
        if let Some(json) = logged {
            let c: PipelineCoefficients =
                serde_json::from_str(json).map_err(|e| ReplayError::Params {
                    file: file.to_string(),
                    what: format!("metadata {PIPELINE_METADATA}: {e}"),
                })?;
            return Ok((c, ParamsSource::Logged));
        }
    }
    let mut params = match (&opts.params, logged) {
        (Some(p), _) => p.clone(),
        (None, Some(json)) => {
            let c: PipelineCoefficients =
                serde_json::from_str(json).map_err(|e| ReplayError::Params {
                    file: file.to_string(),
                    what: format!("metadata {PIPELINE_METADATA}: {e}"),
                })?;
            c.params.ok_or_else(|| ReplayError::Params {
                file: file.to_string(),
                what: "logged pipeline has no parameters to redesign from; pass --params".into(),
            })?
        }
        (None, None) => {
            let toml =
                meta_value(md, metadata::RIG, "toml").ok_or_else(|| ReplayError::Params {
                    file: file.to_string(),
                    what: format!(
                        "no pipeline coefficients ({PIPELINE_METADATA}) and no rig configuration \
                     ({}) in the file; pass --params",
                        metadata::RIG
                    ),
                })?;
            let cfg = RigConfig::from_toml(toml, &format!("{file} metadata {}", metadata::RIG))
                .map_err(|e| ReplayError::Params {
                    file: file.to_string(),
                    what: e.to_string(),
                })?;
            // A rigid axis (no chain at all) has no links to know (docs/method.md §10).
            if !cfg.chain.links_known() && !cfg.chain.is_empty() {
                return Err(ReplayError::Params {
                    file: file.to_string(),
                    what: format!(
                        "no pipeline coefficients ({PIPELINE_METADATA}) in the file, and rig \
                         `{}`'s description states no chain stiffness and damping to design \
                         from: pass --params from `flexlab identify`",
                        cfg.name
                    ),
                });
            }
            warnings.push(format!(
                "{file}: no logged pipeline; designed from the rig configuration in the file \
                 ({}) — pass --params from `flexlab identify` to judge identified parameters",
                if cfg.is_simulated() {
                    "a simulated rig's true values"
                } else {
                    "a real rig's nominal values"
                }
            ));
            PipelineParams::from_truth(&cfg)
        }
    };
    if let Some(v) = opts.observer {
        params.observer = v;
    }
    let source = if opts.params.is_none() && logged.is_none() {
        ParamsSource::RigConfiguration
    } else {
        ParamsSource::Designed
    };
    Ok((design(params)?, source))
}

/// Replay `path`, calling `sink` for every replayed sample in index order.
pub fn replay_file(
    path: &Path,
    opts: &ReplayOptions,
    sink: impl FnMut(&ReplayedSample<'_>),
) -> Result<ReplayReport, ReplayError> {
    replay_session(SessionReader::open(path)?, opts, sink)
}

/// [`replay_file`] from any reader (a file, a buffer): what is named in errors is the
/// reader's [`SessionReader::file_name`].
pub fn replay_session<R: std::io::Read + std::io::Seek>(
    reader: SessionReader<R>,
    opts: &ReplayOptions,
    sink: impl FnMut(&ReplayedSample<'_>),
) -> Result<ReplayReport, ReplayError> {
    // A damaged chunk (bad CRC, undecodable) is skipped and reported; its samples become
    // a gap. A torn tail (a killed recorder) ends the replay with a warning.
    let mut reader = reader.skip_damaged_chunks(true);
    // The metadata wherever it is in the file (the summary's index, or a first pass).
    let all_metadata = reader.all_metadata()?;
    let mut replay = Replay::new(reader.file_name().to_string(), opts.window, sink);
    // The first message: the coefficients come from metadata written before it.
    let first = match reader.next_view() {
        None => None,
        Some(Ok(m)) => Some(m.to_owned()),
        // Nothing was replayed: the read error is the whole answer.
        Some(Err(e)) => return Err(ReplayError::Read(e)),
    };
    let engine = match first {
        None => None,
        Some(first) => {
            replay.note_skipped(&reader);
            // Everything in the file, or (if that pass found nothing) what was read so far.
            let md = if all_metadata.is_empty() {
                reader.metadata()
            } else {
                &all_metadata
            };
            let mut engine = replay.start(md, opts)?;
            replay.feed(&first.view(), &mut engine);
            replay.drain(&mut engine)?;
            replay.read_rest(&mut reader, &mut engine)?;
            Some(engine)
        }
    };
    replay.finish(&reader, engine)
}

/// How many issues a [`ReplayReport`] keeps word for word (all are counted).
const KEPT_ISSUES: usize = 100;

impl ReplayReport {
    /// The report of `file` before anything was read.
    fn empty(file: String) -> Self {
        ReplayReport {
            file,
            experiment: None,
            params_source: ParamsSource::Logged,
            summary: ReplaySummary {
                frames: 0,
                segments: 0,
                restarts: 0,
                verified_samples: 0,
                first_difference: None,
                velocity_derived: 0,
                input_fallbacks: 0,
                masses: Vec::new(),
                reaction_force: None,
                reaction_force_state_observer: None,
                gap_rule: None,
                predicted_samples: 0,
                bridged_gaps: 0,
                gap_restarts: 0,
                excluded_samples: 0,
                segment_figures: Vec::new(),
                rigid_axis: None,
            },
            issues: Vec::new(),
            issue_count: 0,
            gaps: Vec::new(),
            read_error: None,
            incomplete: false,
            warnings: Vec::new(),
            chain_detached: false,
            undecodable: 0,
            records: AssemblyCounts::default(),
            foreign_messages: 0,
        }
    }

    /// Count one issue, and keep its text (`what` of the file name) among the first
    /// [`KEPT_ISSUES`].
    fn issue(&mut self, what: impl FnOnce(&str) -> String) {
        self.issue_count += 1;
        if self.issues.len() < KEPT_ISSUES {
            let text = what(&self.file);
            self.issues.push(text);
        }
    }
}

/// One file's replay under way: the records go through the decoder into the assembler, its
/// frames through the engine into the sink, and what was found into the report.
struct Replay<F> {
    assembler: FrameAssembler,
    decoder: Decoder,
    report: ReplayReport,
    /// Messages the reader skipped as undecodable that are in the report.
    bad_seen: u64,
    /// The session's step (m): what the percentages of the summary refer to.
    step: f64,
    /// The drive's velocity estimate's `(g_f, ts)`, when missing velocities are derived.
    corner: Option<(f64, f64)>,
    sink: F,
}

impl<F: FnMut(&ReplayedSample<'_>)> Replay<F> {
    fn new(file: String, window: u64, sink: F) -> Self {
        Replay {
            assembler: FrameAssembler::new(if window == 0 { 64 } else { window }),
            decoder: Decoder::default(),
            report: ReplayReport::empty(file),
            bad_seen: 0,
            step: 0.015,
            corner: None,
            sink,
        }
    }

    /// The engine of the session from its metadata `md`: the coefficients (logged, or
    /// designed as `opts` say), the step, the experiment, the velocity derivation and
    /// whether the chain is judged, each adaptation stated in the warnings.
    fn start(
        &mut self,
        md: &[mcap::records::Metadata],
        opts: &ReplayOptions,
    ) -> Result<ReplayEngine, ReplayError> {
        let report = &mut self.report;
        let file = report.file.clone();
        for (name, key) in [(metadata::RIG, "toml"), (PIPELINE_METADATA, "coefficients")] {
            report
                .warnings
                .extend(differing_metadata(&file, md, name, key));
        }
        let (c, src) = coefficients(&file, md, opts, &mut report.warnings)?;
        report.params_source = src;
        if report.params_source == ParamsSource::Logged && c.numerics != NUMERICS_REVISION {
            report.warnings.push(format!(
                "{file}: logged by a pipeline of numerics revision {} (this build: \
                 {NUMERICS_REVISION}); the replay uses the logged coefficients, but a bit-exact \
                 verification can only match a log of the same revision",
                c.numerics
            ));
        }
        let rig =
            meta_value(md, metadata::RIG, "toml").and_then(|t| RigConfig::from_toml(t, &file).ok());
        self.corner = drive_velocity(rig.as_ref(), &c);
        self.step = session_step(&c, rig.as_ref());
        report.experiment = meta_value(md, EXPERIMENT_METADATA, "name").cloned();
        let mut e =
            ReplayEngine::new(c, opts.convergence_time).map_err(|source| ReplayError::Engine {
                file: file.clone(),
                source,
            })?;
        e.set_verify(report.params_source == ParamsSource::Logged);
        if let Some((g_f, ts)) = self.corner {
            e.derive_missing_velocity(VelocityEstimate::new(g_f, ts));
            self.decoder.derive_velocity = true;
        }
        // A rigid axis has no chain to detach: its actuator is judged whatever the plan says.
        if plan_says_detached(md) && e.n() > 0 {
            chain_detached(
                report,
                &mut e,
                "experiment parameters: chain_attached = false",
            );
        }
        Ok(e)
    }

    /// Replay the messages after the first, to the end of the file or its first read
    /// error (kept in the report: what was readable before it is replayed).
    fn read_rest<R: std::io::Read + std::io::Seek>(
        &mut self,
        reader: &mut SessionReader<R>,
        engine: &mut ReplayEngine,
    ) -> Result<(), ReplayError> {
        loop {
            match reader.next_view() {
                None => break,
                Some(Ok(m)) => self.feed(&m, engine),
                Some(Err(e)) => {
                    self.report.read_error =
                        Some(format!("{e} — replayed what was readable before it"));
                    break;
                }
            }
            self.note_skipped(reader);
            if self.assembler.has_events() {
                self.drain(engine)?;
            }
        }
        Ok(())
    }

    /// One record into the assembler (a bad payload is an issue, the record skipped). A
    /// rig's `start` event marks a restart; the one saying the chain is detached stops the
    /// chain's judging.
    fn feed(&mut self, m: &MessageView<'_>, engine: &mut ReplayEngine) {
        let at = || RecordRef {
            channel: m.channel.key.clone(),
            record: m.number,
        };
        // The stamp is in the view already: decode the rest.
        match self.decoder.signal(m.topic(), m.body) {
            Ok(Some(s)) => {
                self.assembler
                    .push_with(m.index, m.time_ns, m.log_time_ns, m.number, s, at)
            }
            // Not a sample (an event): the one place a detached chain is announced.
            Ok(None) => {
                if std::mem::take(&mut self.decoder.start) {
                    // A run begins: after samples, the rig restarted (the assembler marks
                    // the place; the engine starts a new segment there).
                    self.assembler.restart(at);
                }
                if std::mem::take(&mut self.decoder.chain_detached) {
                    chain_detached(&mut self.report, engine, "the rig's start event");
                }
            }
            Err(what) => {
                self.report.undecodable += 1;
                self.report
                    .issue(|file| format!("{file}: {}: {what} (record skipped)", at()));
            }
        }
    }

    /// The assembler's events so far: frames through the engine into the sink, issues into
    /// the report (a gap kept as its range, a restart begun in the engine).
    fn drain(&mut self, engine: &mut ReplayEngine) -> Result<(), ReplayError> {
        while let Some(ev) = self.assembler.next_event() {
            match ev {
                EventRef::Frame(f) => {
                    let s = engine.step(f).map_err(|source| ReplayError::Engine {
                        file: self.report.file.clone(),
                        source,
                    })?;
                    (self.sink)(&s);
                }
                EventRef::Issue(Issue::CommandInGap { index, current }) => {
                    engine.gap_command(index, current);
                }
                EventRef::Issue(i) => {
                    match i {
                        Issue::Gap { first, last } => self.report.gaps.push((first, last)),
                        Issue::Restart { .. } => engine.start_run(),
                        _ => {}
                    }
                    self.report.issue(|file| format!("{file}: {i}"));
                }
            }
        }
        Ok(())
    }

    /// The messages the reader skipped as undecodable since the last call, into the report
    /// (counted, each kept among the first [`KEPT_ISSUES`]).
    fn note_skipped<R: std::io::Read + std::io::Seek>(&mut self, reader: &SessionReader<R>) {
        let count = reader.bad_message_count();
        if count == self.bad_seen {
            return;
        }
        let report = &mut self.report;
        let from = usize::try_from(self.bad_seen).unwrap_or(usize::MAX);
        for e in reader.bad_messages().iter().skip(from) {
            if report.issues.len() < KEPT_ISSUES {
                report.issues.push(format!("{e} (message skipped)"));
            }
        }
        let new = count - self.bad_seen;
        report.undecodable = report.undecodable.saturating_add(new);
        report.issue_count = report.issue_count.saturating_add(new);
        self.bad_seen = count;
    }

    /// The end of the file: the assembler's last frames replayed, and the report completed
    /// with what the reader skipped (foreign channels, damaged chunks, a missing summary),
    /// the records' fate and the engine's summary. A file that gave no engine (no message)
    /// is an error naming what it holds.
    fn finish<R: std::io::Read + std::io::Seek>(
        mut self,
        reader: &SessionReader<R>,
        engine: Option<ReplayEngine>,
    ) -> Result<ReplayReport, ReplayError> {
        self.note_skipped(reader);
        let foreign = foreign_notes(reader);
        let Some(mut engine) = engine else {
            return Err(no_samples(reader, foreign.is_empty()));
        };
        self.report.foreign_messages = reader.foreign_message_count();
        self.report.warnings.extend(foreign);
        self.assembler.finish();
        self.drain(&mut engine)?;
        let mut report = self.report;
        report.records = self.assembler.counts();
        note_damaged(&mut report, reader);
        record_warnings(&mut report);
        report.summary = engine.summary(self.step);
        summary_warnings(&mut report, self.corner);
        Ok(report)
    }
}

/// The step of a session (m), which the summary's percentages refer to: the logged
/// target, else the rig's, else 15 mm.
fn session_step(c: &PipelineCoefficients, rig: Option<&RigConfig>) -> f64 {
    let rig_target = rig.map(|c| c.target);
    [c.target, rig_target.unwrap_or(0.0), 0.015]
        .into_iter()
        .find(|x| x.abs() > 0.0)
        .unwrap_or(0.015)
        .abs()
}

/// The error of a file that gave no message to replay: it holds no samples, or only
/// foreign channels (named).
fn no_samples<R: std::io::Read + std::io::Seek>(
    reader: &SessionReader<R>,
    no_foreign: bool,
) -> ReplayError {
    let what = if no_foreign {
        "the file holds no samples".to_string()
    } else {
        format!(
            "the file holds no flexlab samples, only foreign channels: {}",
            reader
                .foreign_channels()
                .iter()
                .map(|f| format!("{} ({})", f.topic, f.why))
                .collect::<Vec<_>>()
                .join("; ")
        )
    };
    ReplayError::Params {
        file: reader.file_name().to_string(),
        what,
    }
}

/// The damaged chunks the reader skipped (each an issue, first in the list; the first is
/// the read error when there is none), and a file that ends without its summary and footer
/// ([`ReplayReport::incomplete`]).
fn note_damaged<R: std::io::Read + std::io::Seek>(
    report: &mut ReplayReport,
    reader: &SessionReader<R>,
) {
    for d in reader.damaged() {
        report.issue_count += 1;
        report
            .issues
            .insert(0, format!("skipped a damaged chunk: {d}"));
        if report.read_error.is_none() {
            report.read_error = Some(format!("{d} — the chunk was skipped, the rest replayed"));
        }
    }
    if !reader.finished() && report.read_error.is_none() {
        report.incomplete = true;
        report.warnings.push(format!(
            "{}: the file is incomplete: it ends without its summary and footer (the \
             recorder did not close it: killed?, or the file was cut short); replayed to its \
             last whole record. `flexlab recover {} FIXED.mcap` writes a complete copy",
            report.file, report.file
        ));
    }
}

/// The warnings of quarantined and conflicting records ([`ReplayReport::records`]).
fn record_warnings(report: &mut ReplayReport) {
    let c = report.records;
    let file = &report.file;
    if c.quarantined > 0 {
        report.warnings.push(format!(
            "{file}: {} record(s) did not continue their channel's stream and were \
             quarantined, not replayed (forged or corrupted indexes; each named in the issues; \
             docs/replay.md, \"Forged and conflicting records\")",
            c.quarantined
        ));
    }
    if c.conflicts > 0 {
        report.warnings.push(format!(
            "{file}: {} record(s) conflict with another record of their channel and sample \
             index (two different payloads: a forger or a second publisher); each conflict is \
             an issue saying which copy was used or that the sample was left out \
             (docs/replay.md, \"Forged and conflicting records\")",
            c.conflicts
        ));
    }
}

/// The warnings of the engine's summary: velocities derived (with the estimate's `corner`,
/// `(g_f, ts)`) and input fallbacks (docs/method.md §7).
fn summary_warnings(report: &mut ReplayReport, corner: Option<(f64, f64)>) {
    let file = &report.file;
    if let (n @ 1.., Some((g_f, ts))) = (report.summary.velocity_derived, corner) {
        report.warnings.push(velocity_note(file, n, g_f, ts));
    }
    if report.summary.input_fallbacks > 0 {
        report.warnings.push(format!(
            "{file}: on {} of {} samples the measured current differed from the command by \
             more than the pipeline's tolerance; the observer took the measurement there (a \
             drive limiting below the law, or a lost command; docs/method.md §7)",
            report.summary.input_fallbacks, report.summary.frames
        ));
    }
}

/// The actuator-side signals of a recorded run, for identification.
#[derive(Debug, Clone)]
pub struct RecordedRun {
    /// The file.
    pub file: String,
    /// The rig configuration stored in the file.
    pub rig: RigConfig,
    /// Experiment name (`flexlab.experiment` metadata).
    pub experiment: Option<String>,
    /// Experiment parameters (JSON) from the metadata.
    pub parameters: serde_json::Value,
    /// Measured current per sample.
    pub current: Vec<f64>,
    /// The command logged at each sample (A, NaN where a sample has none); empty when the
    /// file logs no commands.
    pub command: Vec<f64>,
    /// Encoder position per sample.
    pub position: Vec<f64>,
    /// Drive velocity per sample (derived from the positions where the records have none).
    pub velocity: Vec<f64>,
    /// Gaps and other issues found.
    pub issues: Vec<String>,
    /// Samples whose velocity was derived from the encoder position (docs/method.md §2).
    pub velocity_derived: u64,
    /// What the reading adapted and the user should know: foreign channels skipped,
    /// velocities derived.
    pub notes: Vec<String>,
}

impl RecordedRun {
    /// The logged commands, `None` when the file logs none.
    pub fn commands(&self) -> Option<&[f64]> {
        (!self.command.is_empty()).then_some(&self.command[..])
    }
}

/// Read a run's actuator signals (current, encoder) in sample order. Identification
/// needs a contiguous record: a gap is an error naming its range.
pub fn read_run(path: &Path) -> Result<RecordedRun, ReplayError> {
    let file = path.display().to_string();
    let mut reader = SessionReader::open(path)?;
    let mut assembler = FrameAssembler::new(64);
    let mut run = RecordedRun {
        file: file.clone(),
        rig: RigConfig::lab(),
        experiment: None,
        parameters: serde_json::Value::Null,
        current: Vec::new(),
        command: Vec::new(),
        position: Vec::new(),
        velocity: Vec::new(),
        issues: Vec::new(),
        velocity_derived: 0,
        notes: Vec::new(),
    };
    let mut gaps = Vec::new();
    let mut take = |assembler: &mut FrameAssembler, run: &mut RecordedRun| {
        while let Some(ev) = assembler.next_event() {
            match ev {
                EventRef::Frame(f) => {
                    run.current.push(f.current);
                    run.command.push(f.command.map_or(f64::NAN, |c| c.0));
                    run.position.push(f.position);
                    run.velocity.push(f.velocity);
                }
                EventRef::Issue(i) => {
                    if let Issue::Gap { first, last } = i {
                        gaps.push((first, last));
                    }
                    run.issues.push(format!("{file}: {i}"));
                }
            }
        }
    };
    // A missing velocity is derived once the rig's configuration (its `g_f`) is known,
    // after the reading: the record is contiguous (a gap or restart is refused below).
    let mut decoder = Decoder {
        derive_velocity: true,
        ..Decoder::default()
    };
    while let Some(m) = reader.next_view() {
        let m = m?;
        let at = RecordRef {
            channel: m.channel.key.clone(),
            record: m.number,
        };
        match m.topic() {
            Topic::ActuatorCurrent | Topic::ActuatorEncoder | Topic::CommandCurrent => {
                match decoder.signal(m.topic(), m.body) {
                    Ok(Some(s)) => assembler.push(m.index, m.time_ns, s, at),
                    Ok(None) => {}
                    Err(what) => {
                        return Err(ReplayError::Params {
                            file,
                            what: format!("{at}: {what}"),
                        })
                    }
                }
            }
            Topic::Events => {
                let _ = decoder.signal(m.topic(), m.body);
                if std::mem::take(&mut decoder.start) && assembler.restart(|| at.clone()) {
                    return Err(ReplayError::Params {
                        file,
                        what: format!(
                            "the rig restarted ({at}): identification needs one run of the \
                             rig; split the file"
                        ),
                    });
                }
            }
            _ => {}
        }
        take(&mut assembler, &mut run);
    }
    for e in reader.bad_messages() {
        run.issues.push(format!("{e} (message skipped)"));
    }
    assembler.finish();
    take(&mut assembler, &mut run);
    if run.command.iter().all(|c| c.is_nan()) {
        run.command.clear();
    }
    let md = reader.metadata();
    let toml = meta_value(md, metadata::RIG, "toml").ok_or_else(|| ReplayError::Params {
        file: file.clone(),
        what: format!("no rig configuration ({}) in the file", metadata::RIG),
    })?;
    run.rig =
        RigConfig::from_toml(toml, &format!("{file} metadata {}", metadata::RIG)).map_err(|e| {
            ReplayError::Params {
                file: file.clone(),
                what: e.to_string(),
            }
        })?;
    run.notes = foreign_notes(&reader);
    if run.velocity.iter().any(|v| v.is_nan()) {
        let mut est = VelocityEstimate::new(run.rig.g_f, run.rig.ts);
        for (v, &x) in run.velocity.iter_mut().zip(&run.position) {
            let derived = est.step(x);
            if v.is_nan() {
                *v = derived;
                run.velocity_derived += 1;
            }
        }
        run.notes.push(velocity_note(
            &file,
            run.velocity_derived,
            run.rig.g_f,
            run.rig.ts,
        ));
    }
    run.experiment = meta_value(md, EXPERIMENT_METADATA, "name").cloned();
    run.parameters = meta_value(md, EXPERIMENT_METADATA, "parameters")
        .and_then(|p| serde_json::from_str(p).ok())
        .unwrap_or(serde_json::Value::Null);
    if let Some((a, b)) = gaps.first() {
        return Err(ReplayError::Params {
            file,
            what: format!(
                "samples {a}..={b} are missing: identification needs a contiguous record"
            ),
        });
    }
    Ok(run)
}
