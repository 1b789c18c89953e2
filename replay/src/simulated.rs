//! A simulated online-control session written to a file: the rig simulator and the online
//! LQR pipeline in the in-process lockstep loop
//! ([`run_local`](flexlab_pipeline::experiment::lockstep::run_local)), each sample logged
//! through [`SessionLog`] exactly as `flexlab control --record` logs a run (actuator
//! signals, auxiliary encoders, command, estimate; the pipeline's coefficients in the
//! metadata; the rig's own `start` events of a restarted rig). The replay tests, the broken-file
//! corpus, the examples and the replay benchmark make their logs with it; each varies it
//! through the fields and the per-sample hooks of [`SimulatedSession`].

use std::path::Path;

use flexlab_model::{RigConfig, SensorFrame};
use flexlab_pipeline::experiment::law::ExperimentLaw;
use flexlab_pipeline::experiment::lockstep::{run_local, LocalRun, LogError};
use flexlab_pipeline::experiment::plan::ExperimentOptions;
use flexlab_pipeline::experiment::schedule::TargetSchedule;
use flexlab_pipeline::sink::{EventSink, ExperimentSink};
use flexlab_pipeline::{
    Design, DesignError, LawKind, PipelineCoefficients, PipelineOutput, PipelineParams,
};
use flexlab_recorder::{SessionInfo, SessionSummary, WriteError};
use flexlab_rig::{Rig, RigError, RigOptions};

use crate::log::SessionLog;

/// Why a simulated session could not be written.
#[derive(Debug, thiserror::Error)]
pub enum SimulatedError {
    #[error(transparent)]
    Design(#[from] DesignError),
    #[error(transparent)]
    Rig(#[from] RigError),
    #[error(transparent)]
    Write(#[from] WriteError),
    #[error(transparent)]
    Log(#[from] LogError),
}

/// Changes the coefficients before they are logged.
type Tweak<'h> = Box<dyn FnOnce(&mut PipelineCoefficients) + 'h>;
/// The set-point before sample `k`, if it changes there.
type SetPoint<'h> = Box<dyn FnMut(u64) -> Option<f64> + 'h>;
/// Edits sample `k`'s logged estimate.
type Tamper<'h> = Box<dyn FnMut(u64, &mut [f64]) + 'h>;

/// A lockstep LQR session on a simulated rig (the default: `lab`, designed from its true
/// values, regulating to its target from sample 0).
pub struct SimulatedSession<'h> {
    /// The rig (and the truth the pipeline is designed from).
    pub cfg: RigConfig,
    /// The rig id of the keys (`flexlab/<rig_id>/…`).
    pub rig_id: String,
    /// The experiment parameters stored with the `regulate` experiment name (JSON).
    pub experiment_json: String,
    /// Writer settings and recorder metadata (host, chunking, compression).
    pub info: SessionInfo,
    /// Added to every sample's time stamp (ns): sample `k` is at `k·ts + offset`.
    pub time_offset_ns: u64,
    /// Changes the logged coefficients before they are written (the replay then sees
    /// coefficients other than those that ran).
    tweak: Option<Tweak<'h>>,
    /// A set-point change before sample `k` (`Some(target)`), logged and followed.
    set_point: Option<SetPoint<'h>>,
    /// Edits sample `k`'s estimate after the pipeline computed it and before it is logged
    /// (a flipped bit, say); the controller itself is unaffected.
    tamper: Option<Tamper<'h>>,
    /// A rig restart: after this many samples a new rig (and controller) starts, numbering
    /// from the given index (see [`SimulatedSession::restart_after`]).
    restart: Option<(u64, u64)>,
}

impl<'h> SimulatedSession<'h> {
    /// The `lab` rig as rig `rig_id`, recorder host `host`.
    pub fn lab(rig_id: &str, host: &str) -> Self {
        Self::new(RigConfig::lab(), rig_id, host)
    }

    /// Rig `cfg` as rig `rig_id`, recorder host `host`.
    pub fn new(cfg: RigConfig, rig_id: &str, host: &str) -> Self {
        Self {
            cfg,
            rig_id: rig_id.to_string(),
            experiment_json: r#"{"controller":"lqr"}"#.into(),
            info: SessionInfo::new(host, 0),
            time_offset_ns: 0,
            tweak: None,
            set_point: None,
            tamper: None,
            restart: None,
        }
    }

    /// A rig restarted mid-session, as the rig node does it: its `start` event
    /// (`start_index=0`) before the first sample; after `samples` samples a second `start`
    /// event (`start_index=<start_index>`), then a new rig and a new controller (at rest at
    /// the first encoder position unless the run starts at 0) numbering from `start_index`
    /// — on from the first run, or from 0 again. Sample times are `index·ts` (+ offset).
    pub fn restart_after(mut self, samples: u64, start_index: u64) -> Self {
        self.restart = Some((samples, start_index));
        self
    }

    /// Change the logged coefficients before they are written.
    pub fn tweak_coefficients(mut self, f: impl FnOnce(&mut PipelineCoefficients) + 'h) -> Self {
        self.tweak = Some(Box::new(f));
        self
    }

    /// Set-point changes: `f(k)` gives the new target before sample `k`, if any.
    pub fn set_points(mut self, f: impl FnMut(u64) -> Option<f64> + 'h) -> Self {
        self.set_point = Some(Box::new(f));
        self
    }

    /// Edit each logged estimate (`f(k, estimate)`) after it was computed.
    pub fn tamper_estimates(mut self, f: impl FnMut(u64, &mut [f64]) + 'h) -> Self {
        self.tamper = Some(Box::new(f));
        self
    }

    /// Run `samples` samples and write them to `path`.
    pub fn write(mut self, path: &Path, samples: u64) -> Result<SessionSummary, SimulatedError> {
        let cfg = &self.cfg;
        let design = Design::new(PipelineParams::from_truth(cfg))?;
        let mut coefficients = design.pipeline(LawKind::Lqr, cfg.target)?.coefficients();
        if let Some(tweak) = self.tweak.take() {
            tweak(&mut coefficients);
        }
        let log = SessionLog::create(
            path,
            &self.rig_id,
            &cfg.to_toml(),
            "regulate",
            &self.experiment_json,
            Some(&coefficients),
            self.info.clone(),
        )?;
        let ts_ns = (cfg.ts * 1e9).round() as u64;
        // The rig's runs: (first index, samples); a restart ends the first run early.
        let runs = match self.restart {
            Some((after, start_index)) if after > 0 && after < samples => {
                vec![(0, after), (start_index, samples - after)]
            }
            _ => vec![(0, samples)],
        };
        let mut sink = ControllerView {
            log,
            tamper: self.tamper.take(),
            frames: 0,
            estimate: Vec::new(),
        };
        let mut began = 0u64;
        for (start_index, n) in runs {
            // Set-point changes by sample time, exactly at the sample they were given for.
            let mut targets = TargetSchedule::constant(cfg.target);
            if let Some(f) = self.set_point.as_mut() {
                for i in 0..n {
                    if let Some(r) = f(began + i) {
                        let t = start_index.saturating_add(i).saturating_mul(ts_ns);
                        targets.points.push((t as f64 * 1e-9, r));
                    }
                }
            }
            let law = ExperimentLaw::Pipeline {
                pipeline: Box::new(design.pipeline(LawKind::Lqr, cfg.target)?),
                targets,
            };
            let opts = ExperimentOptions {
                rig_id: self.rig_id.clone(),
                name: "regulate".into(),
                samples: n,
                ts: cfg.ts,
                current_limit: cfg.current_limit,
                wait_rig: std::time::Duration::ZERO,
                silence: std::time::Duration::ZERO,
            };
            let run = LocalRun {
                epoch_ns: self.time_offset_ns,
                start_index,
                rig_start: self
                    .restart
                    .is_some()
                    .then(|| (cfg.name.clone(), RigOptions::default())),
            };
            let mut rig = Rig::new(cfg, RigOptions::default())?;
            run_local(&mut rig, &opts, law, &mut sink, &run)?;
            began += n;
        }
        Ok(sink.log.finish()?)
    }
}

/// The session log as the controller writes it: no experiment events (a set-point change
/// is carried by the estimates), estimates in mode `lqr`, each edited by the tamper hook.
struct ControllerView<'h> {
    log: SessionLog,
    tamper: Option<Tamper<'h>>,
    /// Frames logged so far (the tamper hook's sample count).
    frames: u64,
    estimate: Vec<f64>,
}

impl EventSink for ControllerView<'_> {
    fn event(
        &mut self,
        log_ns: u64,
        index: u64,
        time_ns: u64,
        kind: &str,
        detail: &str,
    ) -> Result<(), String> {
        self.log
            .event(log_ns, index, time_ns, kind, detail)
            .map_err(|e| e.to_string())
    }
}

impl ExperimentSink for ControllerView<'_> {
    fn started(&mut self, _: u64, _: u64, _: u64, _: &str) -> Result<(), String> {
        Ok(())
    }

    fn target(&mut self, _: u64, _: u64, _: u64, r: f64) -> Result<(), String> {
        self.log.set_target(r);
        Ok(())
    }

    fn stopped(&mut self, _: u64, _: u64, _: u64, _: &str) -> Result<(), String> {
        Ok(())
    }

    fn frame(
        &mut self,
        log_ns: u64,
        frame: &SensorFrame,
        pipeline: Option<(&PipelineOutput, &[f64])>,
        command: (f64, bool),
    ) -> Result<(), String> {
        let k = self.frames;
        self.frames += 1;
        let pipeline = pipeline.map(|(out, est)| {
            self.estimate.clear();
            self.estimate.extend_from_slice(est);
            if let Some(f) = self.tamper.as_mut() {
                f(k, &mut self.estimate);
            }
            (out, self.estimate.as_slice(), "lqr")
        });
        self.log
            .sample(frame, log_ns, pipeline, Some(command))
            .map_err(|e| e.to_string())
    }
}
