//! A simulated online-control session written to a file: the rig simulator and the online
//! LQR pipeline in lockstep, each sample logged through [`SessionLog`] exactly as
//! `flexlab control --record` logs a run (actuator signals, auxiliary encoders, command,
//! estimate; the pipeline's coefficients in the metadata). The replay tests, the broken-file
//! corpus, the examples and the replay benchmark make their logs with it; each varies it
//! through the fields and the per-sample hooks of [`SimulatedSession`].

use std::path::Path;

use flexlab_model::RigConfig;
use flexlab_pipeline::{Design, DesignError, LawKind, PipelineCoefficients, PipelineParams};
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
        let mut pipe = design.pipeline(LawKind::Lqr, cfg.target)?;
        let mut coefficients = pipe.coefficients();
        if let Some(tweak) = self.tweak.take() {
            tweak(&mut coefficients);
        }
        let mut log = SessionLog::create(
            path,
            &self.rig_id,
            &cfg.to_toml(),
            "regulate",
            &self.experiment_json,
            Some(&coefficients),
            self.info.clone(),
        )?;
        let mut rig = Rig::new(cfg, RigOptions::default())?;
        let ts_ns = (cfg.ts * 1e9).round() as u64;
        let mut estimate = Vec::new();
        let start = |log: &mut SessionLog, index: u64| {
            let t = index.saturating_mul(ts_ns);
            let detail = format!("rig={} pace=fast input=command/current start_index={index} chain=attached calibration_mass=0", cfg.name);
            log.event(t, index, t, "start", &detail)
        };
        // The first index of the current run, and where the run began (in samples).
        let (mut first, mut began) = (0u64, 0u64);
        if self.restart.is_some() {
            start(&mut log, 0)?;
        }
        for k in 0..samples {
            if let Some((after, start_index)) = self.restart.filter(|&(a, _)| a == k && k > 0) {
                start(&mut log, start_index)?;
                rig = Rig::new(cfg, RigOptions::default())?;
                pipe = design.pipeline(LawKind::Lqr, cfg.target)?;
                if start_index != 0 {
                    pipe.restart_at(rig.frame().actuator.position);
                }
                (first, began) = (start_index, after);
            }
            if let Some(r) = self.set_point.as_mut().and_then(|f| f(k)) {
                pipe.set_target(r);
                log.set_target(r);
            }
            let mut frame = rig.frame().clone();
            if self.restart.is_some() {
                // Numbered as the rig node numbers a run (`start_index + k`, time `index·ts`).
                frame.actuator.index = first.saturating_add(k - began);
                frame.actuator.time_ns = frame.actuator.index.saturating_mul(ts_ns);
            }
            let out = pipe.step(&frame.actuator);
            estimate.clear();
            estimate.extend_from_slice(pipe.estimate());
            if let Some(f) = self.tamper.as_mut() {
                f(k, &mut estimate);
            }
            log.sample(
                &frame,
                if self.restart.is_some() {
                    frame.actuator.time_ns
                } else {
                    k * ts_ns
                } + self.time_offset_ns,
                Some((&out, &estimate, "lqr")),
                Some((out.command.current, out.command.saturated)),
            )?;
            rig.step(out.command.current);
        }
        Ok(log.finish()?)
    }
}
